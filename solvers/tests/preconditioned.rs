//! The preconditioned CG solvers (`cg-ssor`, `cg-dic`, `cg-ic0`, `cg-amg`) and
//! `ldlt`: agreement with Cholesky, non-convergence, warm starts, multigrid
//! scaling, hierarchy reuse, Eisenstat's trick against textbook PCG, and
//! (ignored) a timing table at n = 10^6.

mod common;

use common::{check_solution, cholesky_solution, grid_system, max_abs_diff, solve_with};
use hfguide_solvers::{
    by_name, AmgOptions, CgAmg, CgIc0, CgSsor, Cholesky, Factorization, Smoother, SolveError,
    SolveParams, Solver, SymCsr, SOLVER_NAMES,
};

const NEW_SOLVERS: &[&str] = &["ldlt", "cg-ssor", "cg-dic", "cg-ic0", "cg-amg"];

fn systems() -> Vec<(&'static str, SymCsr, Vec<f64>)> {
    let (a2, b2) = grid_system(&[20, 20], 1);
    let (a3, b3) = grid_system(&[8, 8, 8], 2);
    let (a4, b4) = grid_system(&[60, 50], 3);
    vec![
        ("2-d 20x20", a2, b2),
        ("3-d 8x8x8", a3, b3),
        ("2-d 60x50", a4, b4),
    ]
}

/// AMG that really builds levels on the small test systems.
fn small_amg(params: SolveParams) -> CgAmg {
    CgAmg::with_options(
        params,
        AmgOptions {
            max_coarse: 10,
            ..AmgOptions::default()
        },
    )
}

/// Every new solver, plus AMG variants with a deep hierarchy.
fn new_solvers(params: &SolveParams) -> Vec<Box<dyn Solver>> {
    let mut v: Vec<Box<dyn Solver>> = NEW_SOLVERS
        .iter()
        .map(|&name| by_name(name, params.clone()).expect("known name"))
        .collect();
    v.push(Box::new(small_amg(params.clone())));
    v.push(Box::new(CgAmg::with_options(
        params.clone(),
        AmgOptions {
            max_coarse: 10,
            smoother: Smoother::Jacobi,
            sweeps: 2,
            ..AmgOptions::default()
        },
    )));
    v.push(Box::new(CgSsor::with_omega(SolveParams {
        omega: 1.4,
        ..params.clone()
    })));
    v
}

#[test]
fn new_solvers_agree_with_cholesky() {
    let params = SolveParams::default();
    for (label, a, b) in systems() {
        let reference = cholesky_solution(&a, &b);
        for mut solver in new_solvers(&params) {
            let mut x = vec![0.0; a.n()];
            let info = solve_with(solver.as_mut(), &a, &b, &mut x);
            let name = solver.name().to_owned();
            check_solution(
                &name,
                label,
                &info,
                &a,
                &b,
                &x,
                &reference,
                params.tolerance,
            );
            assert!(!solver.describe().is_empty(), "{name}");
        }
    }
}

#[test]
fn amg_builds_a_real_hierarchy_on_small_systems() {
    for (label, a, b) in systems() {
        let mut amg = small_amg(SolveParams::default());
        let mut x = vec![0.0; a.n()];
        let info = solve_with(&mut amg, &a, &b, &mut x);
        let levels = amg.levels();
        eprintln!("{label}: {} | {info:?}", amg.describe());
        assert!(levels.len() >= 3, "{label}: {levels:?}");
        assert_eq!(levels[0].rows, a.n());
        assert!(levels.windows(2).all(|w| w[1].rows < w[0].rows));
        let oc = amg.operator_complexity();
        assert!(
            (1.0..2.5).contains(&oc),
            "{label}: operator complexity {oc}"
        );
        assert!(amg.cycle_cost() > 1.0 && amg.cycle_cost() < 10.0);
        // Cost accounting: 1 + one V-cycle and one matvec per step (and the
        // final check), at least.
        assert!(info.matvecs >= 1.0 + info.iterations as f64 * (1.0 + amg.cycle_cost()) - 1e-9);
    }
}

#[test]
fn new_solvers_report_no_convergence() {
    let (a, b) = grid_system(&[64, 64], 4);
    let params = SolveParams {
        tolerance: 1e-15,
        max_iterations: 2,
        ..SolveParams::default()
    };
    for name in ["cg-ssor", "cg-dic", "cg-ic0", "cg-amg"] {
        let mut solver = by_name(name, params.clone()).unwrap();
        solver.setup(&a).unwrap();
        let mut x = vec![0.0; a.n()];
        match solver.solve(&a, &b, &mut x) {
            Err(SolveError::NoConvergence {
                solver: who,
                iterations,
                residual,
            }) => {
                assert_eq!(who, name);
                assert_eq!(iterations, 2);
                assert_eq!(residual, a.scaled_residual(&b, &x));
                assert!(residual > 1e-15);
            }
            other => panic!("{name}: expected NoConvergence, got {other:?}"),
        }
    }
}

#[test]
fn warm_start_from_the_solution_converges_at_once() {
    let params = SolveParams::default();
    for (label, a, b) in systems() {
        let reference = cholesky_solution(&a, &b);
        for mut solver in new_solvers(&params) {
            let mut x = reference.clone();
            let info = solve_with(solver.as_mut(), &a, &b, &mut x);
            assert!(
                info.iterations <= 1,
                "{} on {label}: {info:?}",
                solver.name()
            );
            assert!(info.residual <= params.tolerance);
        }
    }
}

#[test]
fn non_spd_matrices_are_rejected() {
    let a = SymCsr::try_new(2, vec![0, 2, 4], vec![0, 1, 0, 1], vec![1.0, 2.0, 2.0, 1.0]).unwrap();
    let b = [1.0, -1.0];
    for name in ["ldlt", "cg-dic", "cg-ic0", "cg-amg"] {
        let mut solver = by_name(name, SolveParams::default()).unwrap();
        let err = solver.setup(&a).unwrap_err();
        assert!(
            matches!(&err, SolveError::NotPositiveDefinite { solver, .. } if solver == name),
            "{name}: {err:?}"
        );
        let mut x = vec![0.0; 2];
        assert!(matches!(
            solver.solve(&a, &b, &mut x),
            Err(SolveError::NotSetUp { .. })
        ));
    }
    let mut ssor = CgSsor::new(SolveParams::default());
    ssor.setup(&a).unwrap();
    let mut x = vec![0.0; 2];
    assert!(matches!(
        ssor.solve(&a, &b, &mut x),
        Err(SolveError::NotPositiveDefinite { .. })
    ));
    // Out-of-range omega for the explicit-omega variant.
    let mut bad = CgSsor::with_omega(SolveParams {
        omega: 2.0,
        ..SolveParams::default()
    });
    assert!(matches!(
        bad.setup(&a),
        Err(SolveError::InvalidParameter { .. })
    ));
}

#[test]
fn ldlt_matches_cholesky_and_reuses_its_analysis() {
    let (a1, b) = grid_system(&[30, 30], 1);
    let (a2, _) = grid_system(&[30, 30], 77);
    let mut ldlt = Cholesky::ldlt(SolveParams::default());
    assert_eq!(ldlt.factorization(), Factorization::Ldlt);
    assert_eq!(ldlt.name(), "ldlt");
    for a in [&a1, &a2] {
        let mut x = vec![0.0; a.n()];
        let info = solve_with(&mut ldlt, a, &b, &mut x);
        assert!(info.residual < 1e-12, "{info:?}");
        assert!(max_abs_diff(&x, &cholesky_solution(a, &b)) < 1e-12);
    }
    assert_eq!(ldlt.symbolic_analyses(), 1);
    let chol_nnz = {
        let mut c = Cholesky::new(SolveParams::default());
        c.setup(&a1).unwrap();
        c.factor_nnz()
    };
    assert_eq!(ldlt.factor_nnz(), chol_nnz);
    assert!(
        ldlt.describe().starts_with("ldlt: nnz(L)"),
        "{}",
        ldlt.describe()
    );
}

#[test]
fn amg_rebuilds_numerically_for_new_values() {
    let (a1, b) = grid_system(&[80, 80], 1);
    let (a2, _) = grid_system(&[80, 80], 99); // same pattern, other values
    let mut amg = CgAmg::new(SolveParams::default());
    let mut x1 = vec![0.0; a1.n()];
    let first = solve_with(&mut amg, &a1, &b, &mut x1);
    let levels = amg.levels();
    let mut x2 = vec![0.0; a2.n()];
    let second = solve_with(&mut amg, &a2, &b, &mut x2);
    assert_eq!(amg.full_builds(), 1, "the aggregates are reused");
    assert_eq!(amg.levels(), levels, "same sizes and patterns");
    assert!(max_abs_diff(&x2, &cholesky_solution(&a2, &b)) < 1e-9);
    assert!(
        second.iterations <= first.iterations + 3,
        "{first:?} vs {second:?}"
    );
    // Another pattern: a full rebuild.
    let (a3, b3) = grid_system(&[70, 90], 1);
    let mut x3 = vec![0.0; a3.n()];
    solve_with(&mut amg, &a3, &b3, &mut x3);
    assert_eq!(amg.full_builds(), 2);
}

#[test]
fn ic0_factor_has_the_pattern_of_the_lower_triangle() {
    let (a, b) = grid_system(&[30, 30], 5);
    let mut ic = CgIc0::new(SolveParams::default());
    let mut x = vec![0.0; a.n()];
    let ic_info = solve_with(&mut ic, &a, &b, &mut x);
    assert_eq!(ic.factor_nnz(), Some((a.nnz() + a.n()) / 2));
    let mut jac = by_name("cg-jacobi", SolveParams::default()).unwrap();
    let mut y = vec![0.0; a.n()];
    let jac_info = solve_with(jac.as_mut(), &a, &b, &mut y);
    assert!(
        ic_info.iterations < jac_info.iterations,
        "ic0 {ic_info:?} vs jacobi {jac_info:?}"
    );
}

/// Tolerance giving a `reduction`-fold smaller scaled residual than `x = 0`.
fn relative_tolerance(a: &SymCsr, b: &[f64], reduction: f64) -> f64 {
    a.scaled_residual(b, &vec![0.0; a.n()]) * reduction
}

#[test]
fn amg_iterations_stay_nearly_flat_as_the_grid_grows() {
    let mut rows = Vec::new();
    for side in [64, 128, 256, 512] {
        let (a, b) = grid_system(&[side, side], 11);
        let params = SolveParams {
            tolerance: relative_tolerance(&a, &b, 1e-10),
            ..SolveParams::default()
        };
        let mut amg = CgAmg::new(params);
        let mut x = vec![0.0; a.n()];
        let info = solve_with(&mut amg, &a, &b, &mut x);
        rows.push((side, a.n(), info, amg.describe()));
    }
    eprintln!("AMG-PCG on 2-d grid Laplacian + leak, scaled residual reduced 1e-10 from x = 0:");
    eprintln!(
        "{:>9} {:>8} {:>6} {:>8} {:>9} {:>9}  hierarchy",
        "grid", "n", "iters", "matvecs", "setup s", "solve s"
    );
    for (side, n, info, describe) in &rows {
        eprintln!(
            "{:>9} {:>8} {:>6} {:>8.1} {:>9.4} {:>9.4}  {describe}",
            format!("{side}x{side}"),
            n,
            info.iterations,
            info.matvecs,
            info.setup_s,
            info.solve_s
        );
    }
    let first = rows[0].2.iterations as f64;
    let last = rows[rows.len() - 1].2.iterations as f64;
    assert!(
        last <= 1.5 * first + 1.0,
        "iterations grew from {first} to {last}"
    );
}

/// Timing table for a 10^6-unknown 2-d system (run with
/// `cargo test -p hfguide-solvers --release -- --ignored --nocapture`).
#[test]
#[ignore = "timing table: about a minute in release mode"]
fn timing_table_at_one_million_unknowns() {
    let side = 1000;
    let (a, b) = grid_system(&[side, side], 21);
    let reduction = 1e-10;
    let tolerance = relative_tolerance(&a, &b, reduction);
    eprintln!(
        "2-d {side}x{side} grid Laplacian + leak: n = {}, nnz = {}, {} rayon threads; \
         tolerance = {tolerance:.3e} (1e-10 x the scaled residual of x = 0)",
        a.n(),
        a.nnz(),
        rayon::current_num_threads()
    );
    eprintln!(
        "{:<10} {:>8} {:>8} {:>6} {:>8} {:>10}  describe",
        "solver", "setup s", "solve s", "iters", "matvecs", "residual"
    );
    let reference = {
        let mut x = vec![0.0; a.n()];
        solve_with(&mut Cholesky::new(SolveParams::default()), &a, &b, &mut x);
        x
    };
    // Every solver but the relaxations (thousands of sweeps at this size).
    let names = SOLVER_NAMES
        .iter()
        .filter(|&&n| n != "relaxation" && n != "sor");
    for &name in names {
        let params = SolveParams {
            tolerance,
            max_iterations: 100_000,
            ..SolveParams::default()
        };
        let mut solver = by_name(name, params).unwrap();
        let mut x = vec![0.0; a.n()];
        let setup = solver.setup(&a).expect("setup");
        let info = solver.solve(&a, &b, &mut x).expect("solve");
        eprintln!(
            "{:<10} {:>8.3} {:>8.3} {:>6} {:>8.1} {:>10.2e}  {} | max |x - x_chol| = {:.1e}",
            name,
            setup,
            info.solve_s,
            info.iterations,
            info.matvecs,
            info.residual,
            solver.describe(),
            max_abs_diff(&x, &reference)
        );
        if name == "cg-amg" {
            // Replanning-style reuse: numeric rebuild and a warm start.
            let rebuild = solver.setup(&a).expect("rebuild");
            let mut warm = x.clone();
            let warm_info = solver.solve(&a, &b, &mut warm).expect("warm");
            eprintln!(
                "{:<10} {:>8.3} {:>8.3} {:>6} {:>8.1} {:>10.2e}  (numeric rebuild + warm start)",
                "cg-amg*",
                rebuild,
                warm_info.solve_s,
                warm_info.iterations,
                warm_info.matvecs,
                warm_info.residual
            );
        }
    }
    for smoother in [Smoother::GaussSeidel, Smoother::Jacobi] {
        for sweeps in [1, 2] {
            let params = SolveParams {
                tolerance,
                ..SolveParams::default()
            };
            let mut amg = CgAmg::with_options(
                params,
                AmgOptions {
                    smoother,
                    sweeps,
                    ..AmgOptions::default()
                },
            );
            let mut x = vec![0.0; a.n()];
            let setup = amg.setup(&a).expect("setup");
            let info = amg.solve(&a, &b, &mut x).expect("solve");
            eprintln!(
                "amg {:?}x{sweeps}: setup {setup:.3} s, solve {:.3} s, {} iterations, {:.1} matvecs (V-cycle {:.2})",
                smoother,
                info.solve_s,
                info.iterations,
                info.matvecs,
                amg.cycle_cost()
            );
        }
    }
}

/// Textbook PCG with `M = (D̃ + L) D̃^{-1} (D̃ + L)^T` applied by explicit
/// triangular solves and a separate product with `A`: the number of steps until
/// the scaled residual `max_j |r_j| / a_jj` of the recursive residual reaches
/// `tolerance`, from `x = 0`.
fn textbook_steps(a: &SymCsr, b: &[f64], dt: &[f64], tolerance: f64) -> usize {
    let n = a.n();
    let (rp, ci, v, dp) = (a.row_ptr(), a.col_idx(), a.values(), a.diag_positions());
    let apply = |r: &[f64]| {
        // (D̃ + L) y = r, then (D̃ + L)^T z = D̃ y.
        let mut y = vec![0.0; n];
        for i in 0..n {
            let s: f64 = (rp[i]..dp[i]).map(|p| v[p] * y[ci[p]]).sum();
            y[i] = (r[i] - s) / dt[i];
        }
        let mut z = vec![0.0; n];
        for i in (0..n).rev() {
            let s: f64 = (dp[i] + 1..rp[i + 1]).map(|p| v[p] * z[ci[p]]).sum();
            z[i] = (dt[i] * y[i] - s) / dt[i];
        }
        z
    };
    let scaled = |r: &[f64]| (0..n).map(|i| r[i].abs() / v[dp[i]]).fold(0.0, f64::max);
    let mut r = b.to_vec();
    let mut z = apply(&r);
    let mut p = z.clone();
    let mut rz: f64 = r.iter().zip(&z).map(|(a, b)| a * b).sum();
    let mut q = vec![0.0; n];
    for step in 1..10_000 {
        a.matvec(&p, &mut q);
        let alpha = rz / p.iter().zip(&q).map(|(a, b)| a * b).sum::<f64>();
        for i in 0..n {
            r[i] -= alpha * q[i];
        }
        if scaled(&r) <= tolerance {
            return step;
        }
        z = apply(&r);
        let rz_new: f64 = r.iter().zip(&z).map(|(a, b)| a * b).sum();
        for i in 0..n {
            p[i] = z[i] + rz_new / rz * p[i];
        }
        rz = rz_new;
    }
    panic!("textbook PCG did not converge");
}

#[test]
fn eisenstat_steps_match_textbook_pcg_at_one_matvec_each() {
    for (label, a, b) in systems() {
        let (v, dp, rp, ci) = (a.values(), a.diag_positions(), a.row_ptr(), a.col_idx());
        let d: Vec<f64> = dp.iter().map(|&p| v[p]).collect();
        let mut dic = vec![0.0; a.n()];
        for i in 0..a.n() {
            dic[i] = d[i]
                - (rp[i]..dp[i])
                    .map(|p| v[p] * v[p] / dic[ci[p]])
                    .sum::<f64>();
        }
        let tolerance = 1e-10;
        let params = SolveParams {
            tolerance,
            ..SolveParams::default()
        };
        for (name, dt) in [("cg-ssor", &d), ("cg-dic", &dic)] {
            let expected = textbook_steps(&a, &b, dt, tolerance);
            let mut solver = by_name(name, params.clone()).unwrap();
            let mut x = vec![0.0; a.n()];
            let info = solve_with(solver.as_mut(), &a, &b, &mut x);
            // The split form stops on an estimate of the same residual, then
            // checks the true one: a step or two either way.
            assert!(
                info.iterations + 2 >= expected && info.iterations <= expected + 2,
                "{name} on {label}: {} steps, textbook PCG {expected}",
                info.iterations
            );
            // One matvec per step, plus the initial residual, the conversions
            // and the final check (a restart adds 2 more).
            assert!(
                info.matvecs <= info.iterations as f64 + 4.0 + 1e-9,
                "{name} on {label}: {info:?}"
            );
            assert!(max_abs_diff(&x, &cholesky_solution(&a, &b)) < 1e-7);
        }
        // DIC keeps A's diagonal: it is at least as good as SSOR here.
        let mut ssor = by_name("cg-ssor", params.clone()).unwrap();
        let mut dicsolver = by_name("cg-dic", params.clone()).unwrap();
        let mut x = vec![0.0; a.n()];
        let s = solve_with(ssor.as_mut(), &a, &b, &mut x);
        x.fill(0.0);
        let t = solve_with(dicsolver.as_mut(), &a, &b, &mut x);
        assert!(
            t.iterations <= s.iterations,
            "{label}: dic {t:?} vs ssor {s:?}"
        );
    }
}

#[test]
fn amg_falls_back_to_plain_aggregation_where_smoothing_fills_in() {
    // A 6-d grid: every aggregate touches dozens of others, and the smoothed Galerkin
    // operator would have more entries than the fine one. The hierarchy stays light
    // and still solves; the 2-d grid keeps smoothed aggregation's fast convergence.
    let (a6, b6) = grid_system(&[5, 5, 5, 5, 5, 5], 11);
    let mut amg = small_amg(SolveParams::default());
    let mut x = vec![0.0; a6.n()];
    let info = solve_with(&mut amg, &a6, &b6, &mut x);
    let levels = amg.levels();
    assert!(levels.len() >= 2, "{levels:?}");
    assert!(
        levels[1].nnz < levels[0].nnz,
        "the first coarse operator outgrew the fine one: {levels:?}"
    );
    assert!(
        amg.operator_complexity() < 1.5,
        "{}",
        amg.operator_complexity()
    );
    assert!(
        info.residual <= SolveParams::default().tolerance,
        "{info:?}"
    );
    assert!(info.iterations <= 25, "{info:?}");
    let mut unsmoothed = CgAmg::with_options(
        SolveParams::default(),
        AmgOptions {
            max_coarse: 10,
            prolongator_damping: 0.0,
            ..AmgOptions::default()
        },
    );
    let (a2, b2) = grid_system(&[128, 128], 12);
    let mut smoothed = small_amg(SolveParams::default());
    let mut y = vec![0.0; a2.n()];
    let s = solve_with(&mut smoothed, &a2, &b2, &mut y);
    y.fill(0.0);
    let u = solve_with(&mut unsmoothed, &a2, &b2, &mut y);
    assert!(s.iterations < u.iterations, "smoothed {s:?} vs plain {u:?}");
}
