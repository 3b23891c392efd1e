//! Conjugate gradients with a Jacobi (diagonal) preconditioner.

use std::time::Instant;

use crate::csr::nan_max;
use crate::solver::{check_solve_inputs, check_tolerance, non_finite, SetupKey};
use crate::{SolveError, SolveInfo, SolveParams, Solver, SymCsr};

const NAME: &str = "cg-jacobi";

/// Preconditioned conjugate gradients with `M = diag(A)`, warm-started from
/// the `x` passed to [`Solver::solve`].
///
/// The loop tracks the recursive residual; when its scaled norm
/// `max_j |r_j| / a_jj` reaches the tolerance, the true residual `b - A x` is
/// computed. If that also meets the tolerance the solve returns, otherwise the
/// true residual replaces the recursive one and the iteration restarts from
/// it (steepest-descent direction).
///
/// `iterations` counts CG steps; `matvecs` counts the initial residual, one
/// product per step, and each true-residual check (`iterations + 1` when the
/// first check succeeds).
#[derive(Clone, Debug)]
pub struct CgJacobi {
    params: SolveParams,
    setup: Option<SetupKey>,
    inv_diag: Vec<f64>,
    setup_s: f64,
}

impl CgJacobi {
    /// A Jacobi-preconditioned CG solver using `params.tolerance` and
    /// `params.max_iterations`.
    pub fn new(params: SolveParams) -> Self {
        Self {
            params,
            setup: None,
            inv_diag: Vec::new(),
            setup_s: 0.0,
        }
    }

    /// `z = M^{-1} r`; returns `(r . z, max_j |r_j| / a_jj)`.
    fn precondition(&self, r: &[f64], z: &mut [f64]) -> (f64, f64) {
        let mut rz = 0.0;
        let mut scaled = 0.0;
        for ((zi, &ri), &inv_d) in z.iter_mut().zip(r).zip(&self.inv_diag) {
            *zi = ri * inv_d;
            rz += ri * *zi;
            scaled = nan_max(scaled, zi.abs());
        }
        (rz, scaled)
    }
}

impl Solver for CgJacobi {
    fn name(&self) -> &str {
        NAME
    }

    fn setup(&mut self, a: &SymCsr) -> Result<f64, SolveError> {
        let start = Instant::now();
        self.setup = None;
        check_tolerance(NAME, &self.params)?;
        self.inv_diag = a.diag().iter().map(|d| 1.0 / d).collect();
        self.setup = Some(SetupKey::of(a));
        self.setup_s = start.elapsed().as_secs_f64();
        Ok(self.setup_s)
    }

    fn solve(&mut self, a: &SymCsr, b: &[f64], x: &mut [f64]) -> Result<SolveInfo, SolveError> {
        let start = Instant::now();
        check_solve_inputs(NAME, self.setup, a, b, x)?;
        let tolerance = self.params.tolerance;
        let n = a.n();
        let converged = |iterations: usize, residual: f64, matvecs: usize| SolveInfo {
            iterations,
            residual,
            setup_s: self.setup_s,
            solve_s: start.elapsed().as_secs_f64(),
            matvecs: matvecs as f64,
        };

        let mut r = vec![0.0; n];
        let mut residual = a.residual_into(b, x, &mut r);
        let mut matvecs = 1;
        if !residual.is_finite() {
            return Err(non_finite(NAME));
        }
        if residual <= tolerance {
            return Ok(converged(0, residual, matvecs));
        }

        let mut z = vec![0.0; n];
        let mut q = vec![0.0; n];
        let (mut rz, _) = self.precondition(&r, &mut z);
        let mut p = z.clone();
        let mut iterations = 0;
        while iterations < self.params.max_iterations {
            a.matvec(&p, &mut q);
            matvecs += 1;
            let pq = dot(&p, &q);
            if pq.is_nan() {
                return Err(non_finite(NAME));
            }
            if pq <= 0.0 {
                return Err(SolveError::NotPositiveDefinite {
                    solver: NAME.to_owned(),
                    detail: format!("p^T A p = {pq:e} at iteration {iterations}"),
                });
            }
            let alpha = rz / pq;
            for ((xi, ri), (&pi, &qi)) in x.iter_mut().zip(&mut r).zip(p.iter().zip(&q)) {
                *xi += alpha * pi;
                *ri -= alpha * qi;
            }
            iterations += 1;

            let (rz_new, recursive) = self.precondition(&r, &mut z);
            if !recursive.is_finite() {
                return Err(non_finite(NAME));
            }
            if recursive <= tolerance {
                residual = a.residual_into(b, x, &mut r);
                matvecs += 1;
                if !residual.is_finite() {
                    return Err(non_finite(NAME));
                }
                if residual <= tolerance {
                    return Ok(converged(iterations, residual, matvecs));
                }
                // Residual replacement and restart.
                (rz, _) = self.precondition(&r, &mut z);
                p.copy_from_slice(&z);
                continue;
            }
            let beta = rz_new / rz;
            rz = rz_new;
            for (pi, &zi) in p.iter_mut().zip(&z) {
                *pi = zi + beta * *pi;
            }
        }

        residual = a.residual_into(b, x, &mut r);
        if !residual.is_finite() {
            return Err(non_finite(NAME));
        }
        Err(SolveError::NoConvergence {
            solver: NAME.to_owned(),
            iterations,
            residual,
        })
    }
}

fn dot(u: &[f64], v: &[f64]) -> f64 {
    u.iter().zip(v).map(|(a, b)| a * b).sum()
}
