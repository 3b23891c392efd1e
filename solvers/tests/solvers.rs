//! Behaviour of every solver on systems shaped like the planner's: weighted
//! grid Laplacians with a leak diagonal and Dirichlet-like "goal" and
//! "obstacle" rows.

use hfguide_solvers::{
    by_name, CgJacobi, Cholesky, Relaxation, SolveError, SolveParams, Solver, SymCsr, Watch,
    SOLVER_NAMES,
};

mod common;

use std::sync::atomic::{AtomicBool, Ordering};
use std::time::Instant;

use common::{
    check_solution, cholesky_solution, grid_system, max_abs_diff, solve_with, symmetric, Lcg,
};

fn systems() -> Vec<(&'static str, SymCsr, Vec<f64>)> {
    let (a2, b2) = grid_system(&[20, 20], 1);
    let (a3, b3) = grid_system(&[8, 8, 8], 2);
    vec![("2-d 20x20", a2, b2), ("3-d 8x8x8", a3, b3)]
}

#[test]
fn every_solver_agrees_with_cholesky_and_reports_its_own_times() {
    let params = SolveParams::default();
    for (label, a, b) in systems() {
        let reference = cholesky_solution(&a, &b);
        for &name in SOLVER_NAMES {
            let mut solver = by_name(name, params.clone()).expect("known name");
            let mut x = vec![0.0; a.n()];
            let clock = Instant::now();
            let setup_s = solver.setup(&a).expect("setup");
            let setup_wall = clock.elapsed().as_secs_f64();
            let clock = Instant::now();
            let info = solver.solve(&a, &b, &mut x).expect("solve");
            let solve_wall = clock.elapsed().as_secs_f64();
            check_solution(name, label, &info, &a, &b, &x, &reference, params.tolerance);
            // The times are this setup's and this solve's, measured inside the calls.
            assert_eq!(info.setup_s, setup_s, "{name} on {label}");
            assert!(
                setup_s > 0.0 && setup_s <= setup_wall,
                "{name} on {label}: setup {setup_s} s, measured around it {setup_wall} s"
            );
            assert!(
                info.solve_s > 0.0 && info.solve_s <= solve_wall,
                "{name} on {label}: solve {} s, measured around it {solve_wall} s",
                info.solve_s
            );
        }
    }
}

#[test]
fn cholesky_solves_the_equations() {
    for (label, a, b) in systems() {
        let mut chol = Cholesky::new(SolveParams::default());
        let mut x = vec![f64::MAX; a.n()]; // ignored initial guess
        let info = solve_with(&mut chol, &a, &b, &mut x);
        let residual = a.scaled_residual(&b, &x);
        assert!(residual < 1e-12, "{label}: {residual:e}");
        assert_eq!(info.residual, residual);
        assert!((1..=4).contains(&info.iterations), "{info:?}");
        // The grid's factor fills in: more than A's lower triangle, less than dense.
        let nnz_l = chol.factor_nnz().expect("set up");
        let (lower, n) = ((a.nnz() + a.n()) / 2, a.n());
        assert!(
            nnz_l > lower && nnz_l < n * (n + 1) / 2,
            "{label}: nnz(L) = {nnz_l}"
        );
    }
}

/// A tridiagonal system (a path: no ordering that eliminates end cells first
/// fills in, so `nnz(L) = 2n - 1`) and a dense one (`nnz(L) = n(n+1)/2` under
/// any ordering), with the factor size each must have.
fn systems_of_known_fill() -> Vec<(&'static str, SymCsr, Vec<f64>, usize)> {
    let n = 300;
    let mut path = Vec::new();
    for i in 0..n {
        path.push((i, i, 2.0 + 0.01 * (i % 7) as f64));
        if i > 0 {
            path.push((i, i - 1, -1.0));
        }
    }
    let m = 40;
    let mut dense = Vec::new();
    for i in 0..m {
        dense.push((i, i, m as f64 + 1.0));
        for j in 0..i {
            dense.push((i, j, -1.0 + 0.001 * ((i * j) % 5) as f64));
        }
    }
    let rhs = |k: usize| {
        (0..k)
            .map(|i| if i % 3 == 0 { -1.0 } else { 0.0 })
            .collect()
    };
    vec![
        ("tridiagonal", symmetric(n, &path), rhs(n), 2 * n - 1),
        ("dense", symmetric(m, &dense), rhs(m), m * (m + 1) / 2),
    ]
}

#[test]
fn cholesky_counts_the_factor_and_the_cost_of_its_solves() {
    for (label, a, b, nnz_l) in systems_of_known_fill() {
        for tolerance in [1e-13, 0.0] {
            let mut chol = Cholesky::new(SolveParams {
                tolerance,
                ..SolveParams::default()
            });
            let mut x = vec![0.0; a.n()];
            let info = solve_with(&mut chol, &a, &b, &mut x);
            assert_eq!(chol.factor_nnz(), Some(nnz_l), "{label}");
            assert!(
                chol.describe().contains(&format!("nnz(L) {nnz_l}")),
                "{label}"
            );
            // Documented cost: per solve (the first and each refinement step) two
            // triangular solves reading nnz(L) entries each, in units of nnz(A),
            // plus one residual.
            let per_solve = 2.0 * nnz_l as f64 / a.nnz() as f64 + 1.0;
            let expected = info.iterations as f64 * per_solve;
            assert!(
                (info.matvecs - expected).abs() <= 1e-9 * expected,
                "{label}, tolerance {tolerance}: {info:?}, expected {expected} matvecs"
            );
            if tolerance == 0.0 {
                assert!(
                    info.iterations >= 2,
                    "{label}: refinement was tried: {info:?}"
                );
            }
        }
    }
}

#[test]
fn cholesky_refines_until_the_residual_stops_improving() {
    let (a, b) = grid_system(&[20, 20], 1);
    let mut plain = vec![0.0; a.n()];
    let unrefined = solve_with(
        &mut Cholesky::new(SolveParams::default()),
        &a,
        &b,
        &mut plain,
    );
    assert_eq!(
        unrefined.iterations, 1,
        "already below 1e-13 without refinement"
    );

    let exact = SolveParams {
        tolerance: 0.0,
        ..SolveParams::default()
    };
    let mut x = vec![0.0; a.n()];
    let refined = solve_with(&mut Cholesky::new(exact), &a, &b, &mut x);
    assert!((2..=4).contains(&refined.iterations), "{refined:?}");
    assert!(refined.residual <= unrefined.residual);
    assert_eq!(refined.residual, a.scaled_residual(&b, &x));
}

#[test]
fn cholesky_reuses_symbolic_analysis_for_the_same_pattern() {
    let (a1, b) = grid_system(&[20, 20], 1);
    let (a2, _) = grid_system(&[20, 20], 99); // same pattern, other values
    assert_eq!(a1.pattern_fingerprint(), a2.pattern_fingerprint());
    assert_ne!(a1.values(), a2.values());

    let mut chol = Cholesky::new(SolveParams::default());
    let mut x1 = vec![0.0; a1.n()];
    solve_with(&mut chol, &a1, &b, &mut x1);
    let mut x2 = vec![0.0; a2.n()];
    solve_with(&mut chol, &a2, &b, &mut x2);
    assert_eq!(chol.symbolic_analyses(), 1);
    assert!(a2.scaled_residual(&b, &x2) < 1e-12);
    assert!(
        max_abs_diff(&x1, &x2) > 1e-3,
        "new values must change the answer"
    );
    let fresh = cholesky_solution(&a2, &b);
    assert!(max_abs_diff(&x2, &fresh) < 1e-12);

    // A different pattern needs a new analysis, and the old factor is gone.
    let (a3, b3) = grid_system(&[8, 8, 8], 2);
    let mut x3 = vec![0.0; a3.n()];
    solve_with(&mut chol, &a3, &b3, &mut x3);
    assert_eq!(chol.symbolic_analyses(), 2);
    assert!(matches!(
        chol.solve(&a1, &b, &mut x1),
        Err(SolveError::DimensionMismatch {
            expected: 512,
            got: 400,
            ..
        })
    ));
}

/// `a` plus couplings of weight `w` between rows `i` and `i + offset` for every
/// `step`-th row (the diagonal grows by `w` on both ends, so the matrix stays SPD).
fn with_extra_couplings(a: &SymCsr, offset: usize, step: usize, w: f64) -> SymCsr {
    let n = a.n();
    let (rp, ci, v) = (a.row_ptr(), a.col_idx(), a.values());
    let mut extra_diag = vec![0.0; n];
    let mut lower = Vec::new();
    for i in (0..n - offset).step_by(step) {
        lower.push((i + offset, i, -w));
        extra_diag[i] += w;
        extra_diag[i + offset] += w;
    }
    for row in 0..n {
        for p in rp[row]..rp[row + 1] {
            let col = ci[p];
            if col < row {
                lower.push((row, col, v[p]));
            } else if col == row {
                lower.push((row, row, v[p] + extra_diag[row]));
            }
        }
    }
    symmetric(n, &lower)
}

/// A pseudo-random permutation of `0..n`.
fn shuffled(n: usize, seed: u64) -> Vec<usize> {
    let mut rng = Lcg(seed);
    let mut order: Vec<usize> = (0..n).collect();
    for i in (1..n).rev() {
        let j = (rng.next_f64() * (i + 1) as f64) as usize;
        order.swap(i, j);
    }
    order
}

/// The factor's entries per entry of `a`'s lower triangle.
fn fill(chol: &Cholesky, a: &SymCsr) -> f64 {
    chol.factor_nnz().unwrap() as f64 / ((a.nnz() + a.n()) / 2) as f64
}

#[test]
fn cholesky_uses_an_offered_order_when_its_fill_is_close_to_amds() {
    let (a1, b) = grid_system(&[20, 20], 1);
    let mut chol = Cholesky::new(SolveParams::default());
    let mut x = vec![0.0; a1.n()];
    solve_with(&mut chol, &a1, &b, &mut x);
    assert_eq!((chol.symbolic_analyses(), chol.amd_orderings()), (1, 1));
    let order = chol
        .elimination_order()
        .expect("a direct solver has an order");
    let mut sorted = order.clone();
    sorted.sort_unstable();
    assert_eq!(sorted, (0..a1.n()).collect::<Vec<_>>());
    let amd_fill = fill(&chol, &a1);

    // A new pattern (a few more couplings): the offered order of the old one is used,
    // and the solution is the fresh factorization's.
    let a2 = with_extra_couplings(&a1, 21, 37, 0.01);
    assert_ne!(a1.pattern_fingerprint(), a2.pattern_fingerprint());
    chol.suggest_order(order.clone());
    solve_with(&mut chol, &a2, &b, &mut x);
    assert_eq!((chol.symbolic_analyses(), chol.amd_orderings()), (2, 1));
    assert_eq!(chol.elimination_order().unwrap(), order);
    assert!(a2.scaled_residual(&b, &x) < 1e-12);
    assert!(max_abs_diff(&x, &cholesky_solution(&a2, &b)) < 1e-12);
    assert!(fill(&chol, &a2) <= 1.25 * amd_fill);
    assert!(
        chol.describe().contains("offered ordering"),
        "{}",
        chol.describe()
    );

    // The AMD order re-offered for its own pattern's neighbour reproduces its fill
    // (the order is read and offered in the same convention).
    let mut fresh = Cholesky::new(SolveParams::default());
    solve_with(&mut fresh, &a2, &b, &mut x);
    let mut offered = Cholesky::new(SolveParams::default());
    solve_with(&mut offered, &a1, &b, &mut x);
    offered.suggest_order(fresh.elimination_order().unwrap());
    solve_with(&mut offered, &a2, &b, &mut x);
    assert_eq!(offered.amd_orderings(), 1);
    assert_eq!(offered.factor_nnz(), fresh.factor_nnz());

    // Before a solver has ordered anything it takes the first offer as it is (here
    // the AMD order of another solver on the same pattern), and later offers are held
    // to that offer's fill.
    let mut second = Cholesky::new(SolveParams::default());
    second.suggest_order(fresh.elimination_order().unwrap());
    solve_with(&mut second, &a2, &b, &mut x);
    assert_eq!((second.symbolic_analyses(), second.amd_orderings()), (1, 0));
    assert_eq!(second.factor_nnz(), fresh.factor_nnz());
    assert!(max_abs_diff(&x, &cholesky_solution(&a2, &b)) < 1e-12);
    let a3 = with_extra_couplings(&a1, 2, 53, 0.01);
    second.suggest_order(shuffled(a3.n(), 11));
    solve_with(&mut second, &a3, &b, &mut x);
    assert_eq!(second.amd_orderings(), 1, "{}", second.describe());
}

#[test]
fn cholesky_orders_afresh_when_an_offer_fills_in_or_is_no_permutation() {
    let (a1, b) = grid_system(&[8, 8, 8], 2);
    let a2 = with_extra_couplings(&a1, 9, 31, 0.01);
    let n = a1.n();
    let mut chol = Cholesky::new(SolveParams::default());
    let mut x = vec![0.0; n];
    solve_with(&mut chol, &a1, &b, &mut x);
    let amd_fill = fill(&chol, &a1);

    // A shuffled order fills the factor in far beyond AMD's: refused.
    chol.suggest_order(shuffled(n, 5));
    solve_with(&mut chol, &a2, &b, &mut x);
    assert_eq!((chol.symbolic_analyses(), chol.amd_orderings()), (2, 2));
    assert!(fill(&chol, &a2) <= 1.25 * amd_fill);
    assert!(a2.scaled_residual(&b, &x) < 1e-12);

    // Wrong length, a repeated row, a row out of range: refused.
    let a3 = with_extra_couplings(&a1, 17, 29, 0.01);
    let a4 = with_extra_couplings(&a1, 3, 41, 0.01);
    let a5 = with_extra_couplings(&a1, 5, 43, 0.01);
    let order = chol.elimination_order().unwrap();
    let mut repeated = order.clone();
    repeated[1] = repeated[0];
    let mut out_of_range = order.clone();
    out_of_range[0] = n;
    for (k, (a, offer)) in [
        (&a3, order[..n - 1].to_vec()),
        (&a4, repeated),
        (&a5, out_of_range),
    ]
    .into_iter()
    .enumerate()
    {
        chol.suggest_order(offer);
        solve_with(&mut chol, a, &b, &mut x);
        assert_eq!(chol.amd_orderings(), 3 + k);
        assert!(a.scaled_residual(&b, &x) < 1e-12);
    }

    // Iterative solvers have no order and ignore offers.
    let mut cg = CgJacobi::new(SolveParams::default());
    cg.suggest_order((0..n).collect());
    solve_with(&mut cg, &a1, &b, &mut x);
    assert!(cg.elimination_order().is_none());
}

#[test]
fn relaxation_reports_no_convergence_after_max_iterations() {
    let (a, b) = grid_system(&[20, 20], 1);
    let params = SolveParams {
        tolerance: 1e-15,
        max_iterations: 3,
        ..SolveParams::default()
    };
    for mut solver in [
        Relaxation::gauss_seidel(params.clone()),
        Relaxation::sor(params.clone()),
    ] {
        solver.setup(&a).unwrap();
        let mut x = vec![0.0; a.n()];
        match solver.solve(&a, &b, &mut x) {
            Err(SolveError::NoConvergence {
                solver: name,
                iterations,
                residual,
            }) => {
                assert_eq!(name, solver.name());
                assert_eq!(iterations, 3);
                assert_eq!(residual, a.scaled_residual(&b, &x));
                assert!(residual > 1e-15);
            }
            other => panic!("expected NoConvergence, got {other:?}"),
        }
    }
    let mut cg = CgJacobi::new(params);
    cg.setup(&a).unwrap();
    let mut x = vec![0.0; a.n()];
    let err = cg.solve(&a, &b, &mut x).unwrap_err();
    assert!(
        matches!(err, SolveError::NoConvergence { iterations: 3, .. }),
        "{err:?}"
    );
    assert!(err.to_string().contains("cg-jacobi"), "{err}");
}

#[test]
fn sor_beats_gauss_seidel_on_a_grid() {
    let (a, b) = grid_system(&[20, 20], 1);
    let sweeps = |mut s: Relaxation| {
        let mut x = vec![0.0; a.n()];
        solve_with(&mut s, &a, &b, &mut x).iterations
    };
    let gs = sweeps(Relaxation::gauss_seidel(SolveParams::default()));
    let sor = sweeps(Relaxation::sor(SolveParams::default()));
    assert!(sor < gs, "sor {sor} sweeps, gauss-seidel {gs}");
}

#[test]
fn sor_rejects_omega_outside_0_2() {
    let (a, _) = grid_system(&[4, 4], 1);
    for omega in [0.0, 2.0, -1.0, f64::NAN] {
        let mut sor = Relaxation::sor(SolveParams {
            omega,
            ..SolveParams::default()
        });
        assert!(
            matches!(sor.setup(&a), Err(SolveError::InvalidParameter { .. })),
            "omega {omega}"
        );
    }
    // Plain relaxation ignores omega.
    let mut gs = Relaxation::gauss_seidel(SolveParams {
        omega: 7.0,
        ..SolveParams::default()
    });
    assert!(gs.setup(&a).is_ok());
}

#[test]
fn non_spd_matrix_is_rejected() {
    let a = SymCsr::try_new(2, vec![0, 2, 4], vec![0, 1, 0, 1], vec![1.0, 2.0, 2.0, 1.0]).unwrap();
    let mut chol = Cholesky::new(SolveParams::default());
    let err = chol.setup(&a).unwrap_err();
    assert!(
        matches!(&err, SolveError::NotPositiveDefinite { solver, .. } if solver == "cholesky"),
        "{err:?}"
    );
    // No factor, so no solve.
    let mut x = vec![0.0; 2];
    assert!(matches!(
        chol.solve(&a, &[1.0, -1.0], &mut x),
        Err(SolveError::NotSetUp { .. })
    ));

    // CG meets a direction of negative curvature: (1, -1).
    let mut cg = CgJacobi::new(SolveParams::default());
    cg.setup(&a).unwrap();
    assert!(matches!(
        cg.solve(&a, &[1.0, -1.0], &mut x),
        Err(SolveError::NotPositiveDefinite { .. })
    ));
}

#[test]
fn cg_warm_started_from_the_solution_converges_at_once() {
    for (label, a, b) in systems() {
        let mut x = cholesky_solution(&a, &b);
        let mut cg = CgJacobi::new(SolveParams::default());
        let info = solve_with(&mut cg, &a, &b, &mut x);
        assert!(info.iterations <= 1, "{label}: {info:?}");
        assert!(info.residual <= 1e-13);

        // Relaxation too, and a cold start takes many more steps.
        let mut gs = Relaxation::gauss_seidel(SolveParams::default());
        let warm = solve_with(&mut gs, &a, &b, &mut x).iterations;
        let mut cold = vec![0.0; a.n()];
        let cold = solve_with(&mut cg, &a, &b, &mut cold).iterations;
        assert!(warm <= 1, "{label}: {warm} sweeps");
        assert!(cold > 10, "{label}: {cold} CG steps");
    }
}

#[test]
fn bad_inputs_are_errors_not_panics() {
    let (a, b) = grid_system(&[5, 5], 3);
    let n = a.n();
    for &name in SOLVER_NAMES {
        let mut solver = by_name(name, SolveParams::default()).unwrap();
        assert_eq!(solver.name(), name);
        let mut x = vec![0.0; n];
        assert!(
            matches!(
                solver.solve(&a, &b, &mut x),
                Err(SolveError::NotSetUp { .. })
            ),
            "{name}"
        );
        solver.setup(&a).unwrap();

        let mut short = vec![0.0; n - 1];
        assert!(matches!(
            solver.solve(&a, &b, &mut short),
            Err(SolveError::DimensionMismatch { expected, got, .. }) if expected == n && got == n - 1
        ));
        assert!(matches!(
            solver.solve(&a, &b[1..], &mut x),
            Err(SolveError::DimensionMismatch { .. })
        ));

        let mut bad_b = b.clone();
        bad_b[7] = f64::NAN;
        assert!(
            matches!(
                solver.solve(&a, &bad_b, &mut x),
                Err(SolveError::NonFinite { .. })
            ),
            "{name}: NaN in b"
        );
        let mut bad_x = vec![0.0; n];
        bad_x[3] = f64::INFINITY;
        assert!(
            matches!(
                solver.solve(&a, &b, &mut bad_x),
                Err(SolveError::NonFinite { .. })
            ),
            "{name}: inf in x"
        );

        // A matrix with another pattern was not set up.
        let (other, other_b) = grid_system(&[25], 3);
        assert!(
            matches!(
                solver.solve(&other, &other_b, &mut x),
                Err(SolveError::NotSetUp { .. })
            ),
            "{name}"
        );

        let negative_tolerance = SolveParams {
            tolerance: -1.0,
            ..SolveParams::default()
        };
        let mut solver = by_name(name, negative_tolerance).unwrap();
        assert!(matches!(
            solver.setup(&a),
            Err(SolveError::InvalidParameter { .. })
        ));
    }
    assert!(by_name("multigrid", SolveParams::default()).is_none());
}

#[test]
fn empty_system_is_solved_trivially() {
    let a = SymCsr::try_new(0, vec![0], vec![], vec![]).unwrap();
    for &name in SOLVER_NAMES {
        let mut solver = by_name(name, SolveParams::default()).unwrap();
        let info = solve_with(solver.as_mut(), &a, &[], &mut []);
        assert_eq!(info.residual, 0.0, "{name}");
    }
}

#[test]
fn large_systems_use_the_parallel_kernels_consistently() {
    // 40 000 rows: above the threshold for row-parallel products.
    let (a, b) = grid_system(&[200, 200], 5);
    let mut rng = Lcg(7);
    let x: Vec<f64> = (0..a.n()).map(|_| rng.next_f64() - 0.5).collect();
    let mut y = vec![0.0; a.n()];
    a.matvec(&x, &mut y);
    let diag = a.diag();
    let mut scaled = 0.0_f64;
    for i in 0..a.n() {
        let range = a.row_ptr()[i]..a.row_ptr()[i + 1];
        let yi: f64 = a.col_idx()[range.clone()]
            .iter()
            .zip(&a.values()[range])
            .map(|(&j, &v)| v * x[j])
            .sum();
        assert_eq!(y[i], yi, "row {i}");
        scaled = scaled.max((b[i] - yi).abs() / diag[i]);
    }
    assert_eq!(a.scaled_residual(&b, &x), scaled);
    let mut x_nan = x.clone();
    x_nan[30_000] = f64::NAN;
    assert!(a.scaled_residual(&b, &x_nan).is_nan());

    let reference = cholesky_solution(&a, &b);
    let mut cg = CgJacobi::new(SolveParams::default());
    let mut x = vec![0.0; a.n()];
    let info = solve_with(&mut cg, &a, &b, &mut x);
    assert!(info.residual <= 1e-13);
    assert!(max_abs_diff(&x, &reference) <= 1e-9);
}

#[test]
fn solvers_are_send() {
    fn assert_send<T: Send>() {}
    assert_send::<Box<dyn Solver>>();
    assert_send::<Cholesky>();
}

/// `with_fixed` by its definition, over every entry: fixed rows become the identity's,
/// couplings to fixed unknowns zeros, and their contributions (in row order) the
/// right-hand side.
fn with_fixed_by_definition(a: &SymCsr, fixed: &[bool], value: f64) -> (Vec<f64>, Vec<f64>) {
    let (rp, ci, dp) = (a.row_ptr(), a.col_idx(), a.diag_positions());
    let mut values = a.values().to_vec();
    let mut rhs = vec![0.0; a.n()];
    for row in 0..a.n() {
        for q in rp[row]..rp[row + 1] {
            if fixed[row] {
                values[q] = if q == dp[row] { 1.0 } else { 0.0 };
            } else if fixed[ci[q]] {
                rhs[row] += -values[q] * value;
                values[q] = 0.0;
            }
        }
        if fixed[row] {
            rhs[row] = value;
        }
    }
    (values, rhs)
}

#[test]
fn fixing_unknowns_changes_exactly_what_the_definition_changes() {
    let (a, _) = grid_system(&[9, 8, 7], 23);
    let mut rng = Lcg(5);
    for (share, value) in [
        (0.0, -1.0),
        (0.01, -1.0),
        (0.1, 0.5),
        (0.5, -1.0),
        (1.0, -1.0),
    ] {
        let mut fixed: Vec<bool> = (0..a.n()).map(|_| rng.next_f64() < share).collect();
        // A block of consecutive fixed rows too, as a channel of cells gives.
        for f in &mut fixed[100..140] {
            *f |= share > 0.0;
        }
        let (matrix, rhs) = a.with_fixed(&fixed, value);
        let (values, expected) = with_fixed_by_definition(&a, &fixed, value);
        assert!(matrix.shares_pattern_with(&a));
        assert_eq!(matrix.values(), &values[..], "share {share}");
        assert_eq!(rhs, expected, "share {share}");
    }
}

/// `a` with every off-diagonal entry scaled by `factor`: the same pattern.
fn with_couplings_scaled(a: &SymCsr, factor: f64) -> SymCsr {
    let (rp, ci, dp) = (a.row_ptr(), a.col_idx(), a.diag_positions());
    let mut values = a.values().to_vec();
    for row in 0..a.n() {
        for q in rp[row]..rp[row + 1] {
            if q != dp[row] {
                values[q] *= factor;
            }
        }
    }
    SymCsr::try_new(a.n(), rp.to_vec(), ci.to_vec(), values).expect("same pattern")
}

#[test]
fn a_solver_set_up_again_on_the_same_pattern_solves_as_a_fresh_one_to_the_bit() {
    let (a, b) = grid_system(&[9, 8, 7], 31);
    let n = a.n();
    let mut rng = Lcg(11);
    // Channels of consecutive fixed rows that move, some scattered rows, none, the first
    // again, and a matrix of the same pattern on which the incomplete factorisations
    // break down, followed by a valid one.
    let mut cases: Vec<(String, SymCsr)> = Vec::new();
    for (k, (first, len)) in [(100, 40), (120, 40), (300, 60), (0, 0), (100, 40)]
        .into_iter()
        .enumerate()
    {
        let mut fixed = vec![false; n];
        for f in &mut fixed[first..first + len] {
            *f = true;
        }
        for f in fixed.iter_mut() {
            *f |= k % 2 == 1 && rng.next_f64() < 0.02;
        }
        cases.push((
            format!("channel {first}+{len}"),
            a.with_fixed(&fixed, -1.0).0,
        ));
    }
    cases.push(("couplings x 10".into(), with_couplings_scaled(&a, 10.0)));
    cases.push(("couplings x 0.5".into(), with_couplings_scaled(&a, 0.5)));
    let params = SolveParams::default();
    for &name in SOLVER_NAMES {
        let mut reused = by_name(name, params.clone()).expect("known name");
        if reused.setup_depends_on_earlier() {
            continue;
        }
        for (label, m) in &cases {
            let mut fresh = by_name(name, params.clone()).expect("known name");
            let (fresh_setup, reused_setup) = (fresh.setup(m), reused.setup(m));
            assert_eq!(
                fresh_setup.is_ok(),
                reused_setup.is_ok(),
                "{name}, {label}: {fresh_setup:?} against {reused_setup:?}"
            );
            if fresh_setup.is_err() {
                continue;
            }
            let (mut x_fresh, mut x_reused) = (vec![0.0; n], vec![0.0; n]);
            let fresh_solve = fresh.solve(m, &b, &mut x_fresh);
            let reused_solve = reused.solve(m, &b, &mut x_reused);
            match (fresh_solve, reused_solve) {
                (Ok(f), Ok(r)) => assert_eq!(f.iterations, r.iterations, "{name}, {label}"),
                (f, r) => assert_eq!(format!("{f:?}"), format!("{r:?}"), "{name}, {label}"),
            }
            let differs = (0..n).find(|&i| x_fresh[i].to_bits() != x_reused[i].to_bits());
            assert_eq!(differs, None, "{name}, {label}: first unknown that differs");
        }
    }
    let mut dic = by_name("cg-dic", params).expect("known name");
    assert!(
        dic.setup(&cases[5].1).is_err(),
        "DIC must break down on the couplings scaled by 10"
    );
}

#[test]
fn a_solver_set_up_again_after_in_place_refixes_solves_as_a_fresh_one_to_the_bit() {
    let (base, _) = grid_system(&[9, 8, 7], 37);
    let n = base.n();
    let channel = |first: usize, len: usize| {
        let mut fixed = vec![false; n];
        fixed[first..first + len].iter_mut().for_each(|f| *f = true);
        fixed
    };
    let params = SolveParams::default();
    for &name in SOLVER_NAMES {
        let mut reused = by_name(name, params.clone()).expect("known name");
        if reused.setup_depends_on_earlier() {
            continue;
        }
        // One matrix, written over in place for each channel, as the planner's HF2 is.
        let mut was = channel(100, 40);
        let (mut m, mut rhs) = base.with_fixed(&was, -1.0);
        reused.setup(&m).expect("set-up");
        for (first, len) in [(120, 40), (300, 60), (0, 0), (100, 40), (7, 1)] {
            let fixed = channel(first, len);
            m.refix(&mut rhs, &base, &was, &fixed, -1.0);
            was = fixed;
            let mut fresh = by_name(name, params.clone()).expect("known name");
            fresh.setup(&m).expect("set-up");
            reused.setup(&m).expect("set-up");
            let (mut x_fresh, mut x_reused) = (vec![0.0; n], vec![0.0; n]);
            let f = fresh.solve(&m, &rhs, &mut x_fresh).expect("solve");
            let r = reused.solve(&m, &rhs, &mut x_reused).expect("solve");
            assert_eq!(f.iterations, r.iterations, "{name}, channel {first}+{len}");
            let differs = (0..n).find(|&i| x_fresh[i].to_bits() != x_reused[i].to_bits());
            assert_eq!(
                differs, None,
                "{name}, channel {first}+{len}: first unknown that differs"
            );
        }
    }
}

/// What solver `name` hands back from zero when allowed `iterations` iterations (the
/// iterate it stopped at, converged or not).
fn capped_solution(
    name: &str,
    params: &SolveParams,
    a: &SymCsr,
    b: &[f64],
    iterations: usize,
) -> Vec<f64> {
    let mut capped = by_name(
        name,
        SolveParams {
            max_iterations: iterations,
            ..params.clone()
        },
    )
    .expect("known name");
    capped.setup(a).expect("setup");
    let mut x = vec![0.0; a.n()];
    let _ = capped.solve(a, b, &mut x);
    x
}

#[test]
fn a_watched_solve_offers_an_iterate_at_each_threshold_and_the_same_solution() {
    let params = SolveParams::default();
    let thresholds = [1e-4, 1e-7];
    for (label, a, b) in systems() {
        for &name in SOLVER_NAMES {
            let mut plain = by_name(name, params.clone()).expect("known name");
            let mut expected = vec![0.0; a.n()];
            plain.setup(&a).expect("setup");
            let plain_info = plain.solve(&a, &b, &mut expected).expect("solve");

            let mut watched = by_name(name, params.clone()).expect("known name");
            watched.setup(&a).expect("setup");
            let mut offers: Vec<Vec<f64>> = Vec::new();
            let mut x = vec![0.0; a.n()];
            let info = {
                let mut offer = |x: &[f64]| {
                    offers.push(x.to_vec());
                    thresholds.get(offers.len()).copied()
                };
                let mut watch = Watch {
                    at: thresholds[0],
                    offer: Some(&mut offer),
                    stop: None,
                };
                watched
                    .solve_watched(&a, &b, &mut x, &mut watch)
                    .expect("solve")
            };
            assert_eq!(
                x, expected,
                "{name} on {label}: not the plain solve's solution"
            );
            assert_eq!(info.iterations, plain_info.iterations, "{name} on {label}");
            assert_eq!(info.matvecs, plain_info.matvecs, "{name} on {label}");
            if watched.is_direct() || name == "relaxation" || name == "sor" {
                assert!(offers.is_empty(), "{name} on {label}: offered an iterate");
                continue;
            }
            assert_eq!(
                offers.len(),
                2,
                "{name} on {label}: {} offers",
                offers.len()
            );
            let mut last_stop: Option<usize> = None;
            for (offered, threshold) in offers.iter().zip(thresholds) {
                // An iterate of the solve: well short of the tolerance, and near the
                // threshold (the split form's estimate is only an estimate).
                let residual = a.scaled_residual(&b, offered);
                assert!(
                    residual > params.tolerance && residual < threshold * 1e2,
                    "{name} on {label}: offered an iterate of residual {residual:e} at \
                     {threshold:e}"
                );
                // It is the iterate itself: what the solve hands back when stopped there,
                // later than the one before.
                let stopped_at = (0..info.iterations)
                    .find(|&k| capped_solution(name, &params, &a, &b, k) == *offered);
                let Some(k) = stopped_at else {
                    panic!(
                        "{name} on {label}: the offer at {threshold:e} is no iterate of the solve"
                    );
                };
                assert!(
                    last_stop.is_none_or(|last| k > last),
                    "{name} on {label}: offer after {k} iterations, the one before after \
                     {last_stop:?}"
                );
                last_stop = Some(k);
            }
        }
    }
}

#[test]
fn a_solve_whose_stop_flag_is_set_stops_at_its_next_iteration() {
    let params = SolveParams::default();
    for (label, a, b) in systems() {
        for &name in SOLVER_NAMES {
            // Set before the solve: no solver starts.
            let mut solver = by_name(name, params.clone()).expect("known name");
            solver.setup(&a).expect("setup");
            let stop = AtomicBool::new(true);
            let mut x = vec![0.0; a.n()];
            let mut watch = Watch {
                stop: Some(&stop),
                ..Watch::default()
            };
            match solver.solve_watched(&a, &b, &mut x, &mut watch) {
                Err(SolveError::Stopped { iterations: 0, .. }) => {}
                other => panic!("{name} on {label}: {other:?}"),
            }
            if solver.is_direct() || name == "relaxation" || name == "sor" {
                continue;
            }
            // Set by an offer on the way: the solve stops before its next step, where the
            // offered iterate was (the iterations of the offer's threshold).
            let stop = AtomicBool::new(false);
            let mut x = vec![0.0; a.n()];
            let result = {
                let mut offer = |_: &[f64]| {
                    stop.store(true, Ordering::Relaxed);
                    None
                };
                let mut watch = Watch {
                    at: 1e-5,
                    offer: Some(&mut offer),
                    stop: Some(&stop),
                };
                solver.solve_watched(&a, &b, &mut x, &mut watch)
            };
            let Err(SolveError::Stopped { iterations, .. }) = result else {
                panic!("{name} on {label}: not stopped: {result:?}");
            };
            let y = capped_solution(name, &params, &a, &b, iterations);
            let residual = a.scaled_residual(&b, &y);
            assert!(
                iterations > 0 && residual > params.tolerance && residual < 1e-5 * 1e2,
                "{name} on {label}: stopped after {iterations} iterations, residual {residual:e}"
            );
        }
    }
}
