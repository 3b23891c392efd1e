//! The preconditioned conjugate-gradient loop shared by `cg-ssor`, `cg-ic0`
//! and `cg-amg`.

use crate::csr::nan_max;
use crate::solver::non_finite;
use crate::{SolveError, SolveInfo, SolveParams, SymCsr};

/// A symmetric positive definite preconditioner `M`, applied as
/// `z = M^{-1} r`.
pub(crate) trait Preconditioner {
    /// Overwrites `z` with `M^{-1} r` (`r` and `z` have the matrix dimension).
    fn apply(&mut self, a: &SymCsr, r: &[f64], z: &mut [f64]);

    /// Cost of one [`Self::apply`] in products with the matrix (`nnz`-weighted
    /// work relative to one `A x`).
    fn cost(&self) -> f64;
}

/// Work vectors of the PCG loop, allocated once per matrix size in `setup`.
#[derive(Clone, Debug, Default)]
pub(crate) struct Pcg {
    r: Vec<f64>,
    z: Vec<f64>,
    p: Vec<f64>,
    q: Vec<f64>,
    inv_diag: Vec<f64>,
}

impl Pcg {
    /// Sizes the work vectors for `a` and stores `1 / a_jj` for the stopping
    /// rule.
    pub fn prepare(&mut self, a: &SymCsr) {
        let n = a.n();
        for v in [&mut self.r, &mut self.z, &mut self.p, &mut self.q] {
            v.clear();
            v.resize(n, 0.0);
        }
        self.inv_diag.clear();
        let values = a.values();
        self.inv_diag
            .extend(a.diag_positions().iter().map(|&p| 1.0 / values[p]));
    }

    /// Preconditioned CG from the initial guess in `x`.
    ///
    /// The loop tracks the recursive residual; when its scaled norm
    /// `max_j |r_j| / a_jj` reaches the tolerance the true residual `b - A x`
    /// is computed. If that meets the tolerance too the solve returns,
    /// otherwise the true residual replaces the recursive one and CG restarts
    /// from it. `iterations` counts CG steps; `matvecs` counts every product
    /// with `A` (initial residual, one per step, each true-residual check)
    /// plus `pre.cost()` per preconditioner application.
    ///
    /// The caller has checked dimensions and finiteness of `b` and `x`.
    #[allow(clippy::too_many_arguments)]
    pub fn solve(
        &mut self,
        name: &str,
        params: &SolveParams,
        setup_s: f64,
        start: std::time::Instant,
        a: &SymCsr,
        b: &[f64],
        x: &mut [f64],
        pre: &mut dyn Preconditioner,
    ) -> Result<SolveInfo, SolveError> {
        let tolerance = params.tolerance;
        let pre_cost = pre.cost();
        let Self {
            r,
            z,
            p,
            q,
            inv_diag,
        } = self;
        let finish = |iterations: usize, residual: f64, matvecs: f64| SolveInfo {
            iterations,
            residual,
            setup_s,
            solve_s: start.elapsed().as_secs_f64(),
            matvecs,
        };

        let mut residual = a.residual_into(b, x, r);
        let mut matvecs = 1.0;
        if !residual.is_finite() {
            return Err(non_finite(name));
        }
        if residual <= tolerance {
            return Ok(finish(0, residual, matvecs));
        }

        pre.apply(a, r, z);
        matvecs += pre_cost;
        let mut rz = dot(r, z);
        p.copy_from_slice(z);
        let mut iterations = 0;
        while iterations < params.max_iterations {
            a.matvec(p, q);
            matvecs += 1.0;
            let pq = dot(p, q);
            if pq.is_nan() || rz.is_nan() {
                return Err(non_finite(name));
            }
            if pq <= 0.0 || rz <= 0.0 {
                return Err(SolveError::NotPositiveDefinite {
                    solver: name.to_owned(),
                    detail: if pq <= 0.0 {
                        format!("p^T A p = {pq:e} at iteration {iterations}")
                    } else {
                        format!("r^T M^-1 r = {rz:e} at iteration {iterations} (preconditioner)")
                    },
                });
            }
            let alpha = rz / pq;
            let mut recursive = 0.0_f64;
            for (((xi, ri), (&pi, &qi)), &inv_d) in x
                .iter_mut()
                .zip(r.iter_mut())
                .zip(p.iter().zip(q.iter()))
                .zip(inv_diag.iter())
            {
                *xi += alpha * pi;
                *ri -= alpha * qi;
                recursive = nan_max(recursive, ri.abs() * inv_d);
            }
            iterations += 1;
            if !recursive.is_finite() {
                return Err(non_finite(name));
            }
            if recursive <= tolerance {
                residual = a.residual_into(b, x, r);
                matvecs += 1.0;
                if !residual.is_finite() {
                    return Err(non_finite(name));
                }
                if residual <= tolerance {
                    return Ok(finish(iterations, residual, matvecs));
                }
                // Residual replacement and restart.
                pre.apply(a, r, z);
                matvecs += pre_cost;
                rz = dot(r, z);
                p.copy_from_slice(z);
                continue;
            }
            pre.apply(a, r, z);
            matvecs += pre_cost;
            let rz_new = dot(r, z);
            let beta = rz_new / rz;
            rz = rz_new;
            for (pi, &zi) in p.iter_mut().zip(z.iter()) {
                *pi = zi + beta * *pi;
            }
        }

        residual = a.residual_into(b, x, r);
        if !residual.is_finite() {
            return Err(non_finite(name));
        }
        Err(SolveError::NoConvergence {
            solver: name.to_owned(),
            iterations,
            residual,
        })
    }
}

pub(crate) fn dot(u: &[f64], v: &[f64]) -> f64 {
    u.iter().zip(v).map(|(a, b)| a * b).sum()
}
