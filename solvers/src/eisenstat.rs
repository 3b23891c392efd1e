//! Conjugate gradients with a preconditioner of the form
//! `M = (D̃ + L) D̃^{-1} (D̃ + L)^T`, where `L` is the strictly lower part of
//! `A` and `D̃` a positive diagonal, applied with Eisenstat's trick.
//!
//! SSOR (`D̃ = D / ω`) and the diagonal incomplete Cholesky factorisation DIC
//! (`D̃` chosen so that `diag(M) = diag(A)`) both have this form. Writing
//! `T = D̃ + L`, CG runs on the split system
//!
//! ```text
//! Â x̂ = b̂,   Â = S T^{-1} A T^{-T} S,   S = D̃^{1/2},   x = T^{-T} S x̂,
//! ```
//!
//! whose spectrum is that of `M^{-1} A`. Because `A = T + T^T + (D - 2 D̃)`,
//!
//! ```text
//! Â v = S (t + T^{-1} (S v + (D - 2 D̃) t)),   t = T^{-T} S v,
//! ```
//!
//! one backward sweep over the strictly upper entries and one forward sweep
//! over the strictly lower ones: each step reads every off-diagonal entry of
//! `A` once, where the textbook PCG step reads them twice (one product with
//! `A`, one application of `M^{-1}`). `matvecs` counts a step as 1, and each
//! conversion between `x` and `x̂` (or `r` and `r̂`) as 1/2.
//!
//! Stopping: the split residual `r̂ = S T^{-1} r` gives the cheap estimate
//! `max_j |S_j r̂_j| / a_jj` of the scaled residual (its diagonal part). When
//! the estimate reaches the tolerance the iterate is converted back and the
//! true residual `b - A x` computed; if that misses the tolerance, CG
//! restarts from the new `x` (residual replacement) and the estimate must
//! reach a ten times smaller value before the next check.

use crate::csr::nan_max;
use crate::pcg::dot;
use crate::solver::non_finite;
use crate::{SolveError, SolveInfo, SolveParams, SymCsr};

/// How `D̃` is chosen.
#[derive(Clone, Copy, Debug, PartialEq)]
pub(crate) enum Diagonal {
    /// SSOR: `D̃ = D / ω`.
    Ssor(f64),
    /// DIC: `D̃_i = a_ii - Σ_{k<i} a_ik² / D̃_k`.
    Dic,
}

/// `D̃`, `S = D̃^{1/2}` and the work vectors, sized in [`Self::prepare`].
#[derive(Clone, Debug, Default)]
pub(crate) struct Eisenstat {
    inv_dt: Vec<f64>,
    /// `a_ii - 2 D̃_i`.
    d_minus_2dt: Vec<f64>,
    s: Vec<f64>,
    inv_diag: Vec<f64>,
    r: Vec<f64>,
    e: Vec<f64>,
    rh: Vec<f64>,
    ph: Vec<f64>,
    qh: Vec<f64>,
    xh: Vec<f64>,
    t: Vec<f64>,
}

impl Eisenstat {
    /// Computes `D̃` for `a`. `Err((row, value))` at a non-positive or
    /// non-finite `D̃` entry (DIC on a matrix that is not an M-matrix).
    pub fn prepare(&mut self, a: &SymCsr, diagonal: Diagonal) -> Result<(), (usize, f64)> {
        let n = a.n();
        let (rp, ci, v, dp) = (a.row_ptr(), a.col_idx(), a.values(), a.diag_positions());
        self.inv_dt.clear();
        self.d_minus_2dt.clear();
        self.s.clear();
        self.inv_diag.clear();
        for i in 0..n {
            let aii = v[dp[i]];
            let dt = match diagonal {
                Diagonal::Ssor(omega) => aii / omega,
                Diagonal::Dic => {
                    aii - (rp[i]..dp[i])
                        .map(|p| v[p] * v[p] * self.inv_dt[ci[p]])
                        .sum::<f64>()
                }
            };
            // NaN fails the comparison too.
            if !(dt > 0.0 && dt.is_finite()) {
                return Err((i, dt));
            }
            self.inv_dt.push(1.0 / dt);
            self.d_minus_2dt.push(aii - 2.0 * dt);
            self.s.push(dt.sqrt());
            self.inv_diag.push(1.0 / aii);
        }
        for w in [
            &mut self.r,
            &mut self.e,
            &mut self.rh,
            &mut self.ph,
            &mut self.qh,
            &mut self.xh,
            &mut self.t,
        ] {
            w.clear();
            w.resize(n, 0.0);
        }
        Ok(())
    }

    /// `out = S T^{-1} y` (forward sweep over the strictly lower entries).
    fn forward(&self, a: &SymCsr, y: &[f64], out: &mut [f64]) {
        let (rp, ci, v, dp) = (a.row_ptr(), a.col_idx(), a.values(), a.diag_positions());
        // out holds T^{-1} y first, then is scaled.
        for i in 0..y.len() {
            let mut s = y[i];
            for p in rp[i]..dp[i] {
                s -= v[p] * out[ci[p]];
            }
            out[i] = s * self.inv_dt[i];
        }
        for (o, &si) in out.iter_mut().zip(&self.s) {
            *o *= si;
        }
    }

    /// `out = T^{-T} S y` (backward sweep over the strictly upper entries).
    fn backward(&self, a: &SymCsr, y: &[f64], out: &mut [f64]) {
        let (rp, ci, v, dp) = (a.row_ptr(), a.col_idx(), a.values(), a.diag_positions());
        for i in (0..y.len()).rev() {
            let mut s = self.s[i] * y[i];
            for p in dp[i] + 1..rp[i + 1] {
                s -= v[p] * out[ci[p]];
            }
            out[i] = s * self.inv_dt[i];
        }
    }

    /// `qh = Â ph`; returns `ph · qh`.
    fn apply(a: &SymCsr, me: &mut Self) -> f64 {
        let (rp, ci, v, dp) = (a.row_ptr(), a.col_idx(), a.values(), a.diag_positions());
        let n = me.ph.len();
        // t = T^{-T} S ph.
        {
            let (ph, t) = (&me.ph, &mut me.t);
            for i in (0..n).rev() {
                let mut s = me.s[i] * ph[i];
                for p in dp[i] + 1..rp[i + 1] {
                    s -= v[p] * t[ci[p]];
                }
                t[i] = s * me.inv_dt[i];
            }
        }
        // u = T^{-1} (S ph + (D - 2 D̃) t), kept in qh; then qh = S (t + u).
        let (ph, t, qh) = (&me.ph, &me.t, &mut me.qh);
        for i in 0..n {
            let mut s = me.s[i] * ph[i] + me.d_minus_2dt[i] * t[i];
            for p in rp[i]..dp[i] {
                s -= v[p] * qh[ci[p]];
            }
            qh[i] = s * me.inv_dt[i];
        }
        // qh = S (t + u), written into t (each entry is read before it is
        // overwritten), then swapped into place.
        let mut pq = 0.0;
        for i in 0..n {
            let q = me.s[i] * (me.t[i] + me.qh[i]);
            pq += me.ph[i] * q;
            me.t[i] = q;
        }
        std::mem::swap(&mut me.t, &mut me.qh);
        pq
    }

    /// CG on the split system from the initial guess in `x`; same contract as
    /// the shared PCG loop (`Ok` only after a fresh true residual meets the
    /// tolerance).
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
    ) -> Result<SolveInfo, SolveError> {
        let tolerance = params.tolerance;
        let finish = |iterations: usize, residual: f64, matvecs: f64| SolveInfo {
            iterations,
            residual,
            setup_s,
            solve_s: start.elapsed().as_secs_f64(),
            matvecs,
        };
        let mut residual = a.residual_into(b, x, &mut self.r);
        let mut matvecs = 1.0;
        if !residual.is_finite() {
            return Err(non_finite(name));
        }
        if residual <= tolerance {
            return Ok(finish(0, residual, matvecs));
        }
        let mut guard = 1.0;
        let mut iterations = 0;
        // Each pass solves A e = r for the correction e, x̂ = 0 at its start.
        'restart: loop {
            let mut rh = std::mem::take(&mut self.rh);
            self.forward(a, &self.r, &mut rh);
            self.rh = rh;
            matvecs += 0.5;
            self.xh.fill(0.0);
            self.ph.copy_from_slice(&self.rh);
            let mut rr = dot(&self.rh, &self.rh);
            while iterations < params.max_iterations {
                let pq = Self::apply(a, self);
                matvecs += 1.0;
                if pq.is_nan() || rr.is_nan() {
                    return Err(non_finite(name));
                }
                if pq <= 0.0 {
                    return Err(SolveError::NotPositiveDefinite {
                        solver: name.to_owned(),
                        detail: format!("p^T A p = {pq:e} at iteration {iterations}"),
                    });
                }
                let alpha = rr / pq;
                let mut estimate = 0.0_f64;
                let mut rr_new = 0.0;
                for i in 0..self.rh.len() {
                    self.xh[i] += alpha * self.ph[i];
                    let ri = self.rh[i] - alpha * self.qh[i];
                    self.rh[i] = ri;
                    rr_new += ri * ri;
                    estimate = nan_max(estimate, (self.s[i] * ri).abs() * self.inv_diag[i]);
                }
                iterations += 1;
                if !estimate.is_finite() {
                    return Err(non_finite(name));
                }
                if estimate <= tolerance * guard {
                    let mut e = std::mem::take(&mut self.e);
                    self.backward(a, &self.xh, &mut e);
                    for (xi, ei) in x.iter_mut().zip(&e) {
                        *xi += ei;
                    }
                    self.e = e;
                    residual = a.residual_into(b, x, &mut self.r);
                    matvecs += 1.5;
                    if !residual.is_finite() {
                        return Err(non_finite(name));
                    }
                    if residual <= tolerance {
                        return Ok(finish(iterations, residual, matvecs));
                    }
                    guard *= 0.1;
                    continue 'restart;
                }
                let beta = rr_new / rr;
                rr = rr_new;
                for (p, &r) in self.ph.iter_mut().zip(&self.rh) {
                    *p = r + beta * *p;
                }
            }
            break;
        }
        // Out of iterations: hand back the best x.
        let mut e = std::mem::take(&mut self.e);
        self.backward(a, &self.xh, &mut e);
        for (xi, ei) in x.iter_mut().zip(&e) {
            *xi += ei;
        }
        self.e = e;
        residual = a.residual_into(b, x, &mut self.r);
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
