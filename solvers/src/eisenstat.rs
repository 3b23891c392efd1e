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
//! one backward and one forward sweep over the strictly lower triangle (the
//! backward one column-oriented): each step reads every off-diagonal entry of
//! `A` once, where the textbook PCG step reads them twice (one product with
//! `A`, one application of `M^{-1}`). `matvecs` counts a step as 1, and each
//! conversion between `x` and `x̂` (or `r` and `r̂`) as 1/2. The sweeps are
//! sequential and memory-bound, so set-up copies the lower triangle with 32-bit
//! column indices (12 bytes per entry read instead of 16): ~20 % faster steps
//! on the 6-d benchmark systems, for ~80 bytes more per leaf.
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
    /// The strictly lower triangle of `A`, compact (32-bit columns): both
    /// sweeps read it, the backward one column-oriented, so each step streams
    /// 12 bytes per off-diagonal entry instead of the full matrix's 16.
    lower_ptr: Vec<usize>,
    lower_col: Vec<u32>,
    lower_val: Vec<f64>,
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
    /// Whether `a` is small enough for the 32-bit column indices.
    pub fn fits(name: &str, a: &SymCsr) -> Result<(), SolveError> {
        if a.n() <= u32::MAX as usize {
            Ok(())
        } else {
            Err(SolveError::InvalidParameter {
                solver: name.to_owned(),
                detail: format!("{} rows: more than 2^32 - 1", a.n()),
            })
        }
    }

    /// Copies the strictly lower triangle and computes `D̃` for `a` (which
    /// [`Self::fits`]). `Err((row, value))` at a non-positive or non-finite
    /// `D̃` entry (DIC on a matrix that is not an M-matrix).
    pub fn prepare(&mut self, a: &SymCsr, diagonal: Diagonal) -> Result<(), (usize, f64)> {
        let n = a.n();
        let (rp, ci, v, dp) = (a.row_ptr(), a.col_idx(), a.values(), a.diag_positions());
        self.lower_ptr.clear();
        self.lower_col.clear();
        self.lower_val.clear();
        self.lower_ptr.push(0);
        for i in 0..n {
            self.lower_col
                .extend(ci[rp[i]..dp[i]].iter().map(|&j| j as u32));
            self.lower_val.extend_from_slice(&v[rp[i]..dp[i]]);
            self.lower_ptr.push(self.lower_col.len());
        }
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

    /// `out = T^{-1} y`, `y_i = rhs(i)` (forward sweep, row-oriented).
    fn forward(&self, out: &mut [f64], rhs: impl Fn(usize) -> f64) {
        let (lp, lc, lv) = (&self.lower_ptr, &self.lower_col, &self.lower_val);
        for i in 0..out.len() {
            let mut s = rhs(i);
            for p in lp[i]..lp[i + 1] {
                s -= lv[p] * out[lc[p] as usize];
            }
            out[i] = s * self.inv_dt[i];
        }
    }

    /// `out = T^{-T} S y` (backward sweep, column-oriented over the rows of
    /// the lower triangle, in place).
    fn backward(&self, y: &[f64], out: &mut [f64]) {
        let (lp, lc, lv) = (&self.lower_ptr, &self.lower_col, &self.lower_val);
        for ((o, &si), &yi) in out.iter_mut().zip(&self.s).zip(y) {
            *o = si * yi;
        }
        for i in (0..out.len()).rev() {
            let ti = out[i] * self.inv_dt[i];
            out[i] = ti;
            for p in lp[i]..lp[i + 1] {
                out[lc[p] as usize] -= lv[p] * ti;
            }
        }
    }

    /// `rh = S T^{-1} r`.
    fn split_residual(&mut self) {
        let mut rh = std::mem::take(&mut self.rh);
        let r = &self.r;
        self.forward(&mut rh, |i| r[i]);
        for (o, &si) in rh.iter_mut().zip(&self.s) {
            *o *= si;
        }
        self.rh = rh;
    }

    /// `x += T^{-T} S xh`.
    fn add_correction(&mut self, x: &mut [f64]) {
        let mut e = std::mem::take(&mut self.e);
        self.backward(&self.xh, &mut e);
        for (xi, ei) in x.iter_mut().zip(&e) {
            *xi += ei;
        }
        self.e = e;
    }

    /// `qh = Â ph`; returns `ph · qh`.
    fn apply(&mut self) -> f64 {
        // t = T^{-T} S ph.
        let mut t = std::mem::take(&mut self.t);
        self.backward(&self.ph, &mut t);
        // u = T^{-1} (S ph + (D - 2 D̃) t), in qh.
        let mut qh = std::mem::take(&mut self.qh);
        {
            let (me, t) = (&*self, &t);
            me.forward(&mut qh, |i| me.s[i] * me.ph[i] + me.d_minus_2dt[i] * t[i]);
        }
        // qh = S (t + u).
        let mut pq = 0.0;
        for ((q, &ti), (&si, &pi)) in qh.iter_mut().zip(&t).zip(self.s.iter().zip(&self.ph)) {
            *q = si * (ti + *q);
            pq += pi * *q;
        }
        self.t = t;
        self.qh = qh;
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
            self.split_residual();
            matvecs += 0.5;
            self.xh.fill(0.0);
            self.ph.copy_from_slice(&self.rh);
            let mut rr = dot(&self.rh, &self.rh);
            while iterations < params.max_iterations {
                let pq = self.apply();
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
                    self.add_correction(x);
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
        self.add_correction(x);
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
