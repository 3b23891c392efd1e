//! System builders shared by the solver tests.
#![allow(dead_code)]

use hfguide_solvers::{Cholesky, SolveInfo, SolveParams, Solver, SymCsr};

/// Tiny deterministic generator (64-bit LCG, upper bits).
pub struct Lcg(pub u64);

impl Lcg {
    pub fn next_f64(&mut self) -> f64 {
        self.0 = self
            .0
            .wrapping_mul(6_364_136_223_846_793_005)
            .wrapping_add(1_442_695_040_888_963_407);
        (self.0 >> 11) as f64 / (1u64 << 53) as f64
    }
}

/// A planner-like system on a grid of the given shape: edge weights in
/// `[0.5, 1.5)`, a leak of `[0, 0.05)` on about half the cells, and a few
/// cells tied to the goal (potential -1) or an obstacle (potential +1) with
/// an extra diagonal weight `w` and right-hand side `-w` / `+w`.
pub fn grid_system(shape: &[usize], seed: u64) -> (SymCsr, Vec<f64>) {
    let mut rng = Lcg(seed);
    let n: usize = shape.iter().product();
    let strides: Vec<usize> = (0..shape.len())
        .map(|d| shape[..d].iter().product())
        .collect();
    let mut rows: Vec<Vec<(usize, f64)>> = vec![Vec::new(); n];
    let mut diag = vec![0.0; n];
    for i in 0..n {
        for (d, &stride) in strides.iter().enumerate() {
            if (i / stride) % shape[d] + 1 < shape[d] {
                let j = i + stride;
                let w = 0.5 + rng.next_f64();
                rows[i].push((j, -w));
                rows[j].push((i, -w));
                diag[i] += w;
                diag[j] += w;
            }
        }
    }
    let mut b = vec![0.0; n];
    for (i, d) in diag.iter_mut().enumerate() {
        if rng.next_f64() < 0.5 {
            *d += 0.05 * rng.next_f64();
        }
        let kind = rng.next_f64();
        if i == 0 || kind < 0.01 {
            let w = 1.0 + rng.next_f64();
            *d += w;
            b[i] -= w;
        } else if kind > 0.99 {
            let w = 1.0 + rng.next_f64();
            *d += w;
            b[i] += w;
        }
    }
    let (mut row_ptr, mut col_idx, mut values) = (vec![0], Vec::new(), Vec::new());
    for (i, row) in rows.iter_mut().enumerate() {
        row.push((i, diag[i]));
        row.sort_by_key(|&(j, _)| j);
        for &(j, v) in row.iter() {
            col_idx.push(j);
            values.push(v);
        }
        row_ptr.push(col_idx.len());
    }
    let a = SymCsr::try_new(n, row_ptr, col_idx, values).expect("grid system is valid");
    (a, b)
}

/// Sets `solver` up on `a` and solves `a x = b` (panics on failure: a test helper).
pub fn solve_with(solver: &mut dyn Solver, a: &SymCsr, b: &[f64], x: &mut [f64]) -> SolveInfo {
    solver.setup(a).expect("setup");
    solver.solve(a, b, x).expect("solve")
}

/// The direct solution, the reference every solver is compared with.
pub fn cholesky_solution(a: &SymCsr, b: &[f64]) -> Vec<f64> {
    let mut x = vec![0.0; a.n()];
    solve_with(&mut Cholesky::new(SolveParams::default()), a, b, &mut x);
    x
}

/// Largest absolute difference of two vectors.
pub fn max_abs_diff(u: &[f64], v: &[f64]) -> f64 {
    u.iter()
        .zip(v)
        .map(|(a, b)| (a - b).abs())
        .fold(0.0, f64::max)
}

/// Checks a solve of `a x = b` by solver `name` on system `label`: the
/// residual it reports is the fresh scaled residual of `x` and meets
/// `tolerance`, `x` is within 1e-9 of `reference`, and it did some work.
#[allow(clippy::too_many_arguments)]
pub fn check_solution(
    name: &str,
    label: &str,
    info: &SolveInfo,
    a: &SymCsr,
    b: &[f64],
    x: &[f64],
    reference: &[f64],
    tolerance: f64,
) {
    assert!(info.residual <= tolerance, "{name} on {label}: {info:?}");
    assert_eq!(info.residual, a.scaled_residual(b, x), "{name} on {label}");
    let err = max_abs_diff(x, reference);
    assert!(err <= 1e-9, "{name} on {label}: differs by {err:e}");
    assert!(
        info.iterations >= 1 && info.matvecs >= 1.0,
        "{name}: {info:?}"
    );
}

/// The symmetric matrix with the lower-triangle entries `lower` (`(i, j, v)`
/// with `j <= i`), both triangles stored.
pub fn symmetric(n: usize, lower: &[(usize, usize, f64)]) -> SymCsr {
    let mut rows: Vec<Vec<(usize, f64)>> = vec![Vec::new(); n];
    for &(i, j, v) in lower {
        rows[i].push((j, v));
        if i != j {
            rows[j].push((i, v));
        }
    }
    let (mut row_ptr, mut col_idx, mut values) = (vec![0], Vec::new(), Vec::new());
    for row in &mut rows {
        row.sort_by_key(|&(j, _)| j);
        col_idx.extend(row.iter().map(|&(j, _)| j));
        values.extend(row.iter().map(|&(_, v)| v));
        row_ptr.push(col_idx.len());
    }
    SymCsr::try_new(n, row_ptr, col_idx, values).expect("valid symmetric matrix")
}
