//! The preconditioned conjugate-gradient core of every CG solver: `cg-jacobi`,
//! `cg-ic0` and `cg-amg` run it in the explicit form, `cg-ssor` and `cg-dic` in
//! the split form (Eisenstat's trick, see the `eisenstat` module).
//!
//! **One loop, two forms.** [`Form::Explicit`] iterates on `A x = b` itself: the
//! iterate is `x`, CG's residual is `r = b - A x` (updated recursively), and
//! each step applies `z = M^{-1} r`. [`Form::Split`] iterates on a split system
//! `Â x̂ = b̂` whose spectrum is that of `M^{-1} A`: CG is unpreconditioned there
//! (`z = r̂`), the iterate is the correction `x̂` of one pass (zero at its
//! start), a pass starts by converting the true residual (`r̂ = F r`) and each
//! check converts the correction back (`x += E x̂`). Nothing else differs.
//!
//! **Stopping.** Each step gives a cheap estimate of the scaled residual
//! `max_j |b_j - (A x)_j| / a_jj`: `max_j |r_j| / a_jj` of the recursive
//! residual (explicit), or `max_j |σ_j r̂_j| / a_jj` with the split's row scales
//! `σ` (only the diagonal part of `F^{-1}`). When the estimate reaches the
//! tolerance the true residual `b - A x` is computed; if it meets the tolerance
//! too the solve returns (`Ok` only then), otherwise it replaces the recursive
//! one and CG restarts from the current `x` (residual replacement). The split
//! form's estimate is only an estimate, so after each failed check it must
//! reach a ten times smaller value before the next one.
//!
//! **Watching.** A solve may be given a [`Watch`]: the first time the estimate
//! (or the initial residual) is at most its threshold, and the solve goes on,
//! it is offered the iterate — `x` itself (explicit), or a copy of `x` with the
//! pass's correction added (split), which leaves the loop's vectors as they
//! were, so the solve is the same to the bit — and the offer sets the next
//! threshold. Each iteration first looks at the watch's stop flag.
//!
//! **Costs.** `iterations` counts CG steps; `matvecs` counts the initial
//! residual, one product per step (with `A`, or with `Â`, which reads every
//! off-diagonal entry of `A` once), each true-residual check, plus
//! [`Preconditioner::cost`] per application of `M^{-1}` (explicit) or 1/2 per
//! conversion between the split and the original variables (split).

use std::time::Instant;

use crate::solver::{check_solve_inputs, check_tolerance, non_finite, SetupKey};
use crate::{SolveError, SolveInfo, SolveParams, SymCsr, Watch};

/// A symmetric positive definite preconditioner `M` of the explicit form.
pub(crate) trait Preconditioner {
    /// Overwrites `z` with `M^{-1} r` (`r` and `z` have the matrix dimension)
    /// and returns `r · z`.
    fn apply(&mut self, a: &SymCsr, r: &[f64], z: &mut [f64]) -> f64;

    /// Cost of one [`Self::apply`] in products with the matrix (`nnz`-weighted
    /// work relative to one `A x`).
    fn cost(&self) -> f64;
}

/// A split system `Â x̂ = b̂`, `Â = F A E`, `r̂ = F r`, `x = x_0 + E x̂`, whose
/// spectrum is that of a preconditioned `M^{-1} A`.
pub(crate) trait Split {
    /// `rh = F r`.
    fn split_residual(&mut self, r: &[f64], rh: &mut [f64]);
    /// `x += E xh`.
    fn add_correction(&mut self, xh: &[f64], x: &mut [f64]);
    /// `q = Â p`; returns `p · q`.
    fn product(&mut self, p: &[f64], q: &mut [f64]) -> f64;
    /// The row scales `σ`: `|σ_j r̂_j|` estimates `|r_j|`.
    fn scales(&self) -> &[f64];
}

/// The form CG runs in: the one difference between the CG solvers' loops.
pub(crate) enum Form<'p> {
    /// CG on `A x = b` preconditioned by `M`.
    Explicit(&'p mut dyn Preconditioner),
    /// Unpreconditioned CG on a split system.
    Split(&'p mut dyn Split),
}

/// Cost of one conversion between the split and the original variables (one
/// triangular sweep over the strictly lower triangle: half a product).
const CONVERSION_COST: f64 = 0.5;

/// How much smaller the split form's estimate must get after each failed check.
const SPLIT_GUARD: f64 = 0.1;

/// The solve's context: the solver, what it was set up for, and what
/// [`SolveInfo`] reports besides the loop's numbers.
pub(crate) struct Run<'a> {
    name: &'a str,
    params: &'a SolveParams,
    setup: Option<SetupKey>,
    setup_s: f64,
    start: Instant,
}

impl<'a> Run<'a> {
    /// A solve by `name` starting now, after the setup `set_up`.
    pub fn new(name: &'a str, params: &'a SolveParams, set_up: SetUp) -> Self {
        Self {
            name,
            params,
            setup: set_up.key,
            setup_s: set_up.seconds,
            start: Instant::now(),
        }
    }

    fn info(&self, iterations: usize, residual: f64, matvecs: f64) -> SolveInfo {
        SolveInfo {
            iterations,
            residual,
            setup_s: self.setup_s,
            solve_s: self.start.elapsed().as_secs_f64(),
            matvecs,
        }
    }
}

/// Work vectors of the CG loop, allocated once per matrix size in `setup`.
#[derive(Clone, Debug, Default)]
pub(crate) struct Pcg {
    /// The true residual `b - A x`; CG's residual in the explicit form.
    r: Vec<f64>,
    /// Explicit form: `M^{-1} r`.
    z: Vec<f64>,
    /// Split form: CG's residual `r̂`.
    rh: Vec<f64>,
    /// Split form: the pass's iterate `x̂`.
    xh: Vec<f64>,
    p: Vec<f64>,
    q: Vec<f64>,
    inv_diag: Vec<f64>,
    /// The values ([`SymCsr::values_id`]) whose diagonal `inv_diag` holds.
    diagonal_of: Option<u64>,
}

impl Pcg {
    /// Sizes the work vectors for `a` in the explicit (`split == false`) or
    /// the split form and stores `1 / a_jj` for the stopping rule. A solve
    /// writes each work vector before it reads it, so a vector of the right
    /// length keeps its contents: a set-up for another matrix of the same
    /// size does not clear them. `1 / a_jj` is computed again only where `a`'s
    /// diagonal may differ from the last one's: nowhere when `a` holds the same
    /// values, in the rows [`SymCsr::refix`] wrote when it was made from them.
    pub fn prepare(&mut self, a: &SymCsr, split: bool) {
        let n = a.n();
        let size = |v: &mut Vec<f64>, len: usize| v.resize(len, 0.0);
        let (explicit_n, split_n) = if split { (0, n) } else { (n, 0) };
        size(&mut self.r, n);
        size(&mut self.p, n);
        size(&mut self.q, n);
        size(&mut self.z, explicit_n);
        size(&mut self.rh, split_n);
        size(&mut self.xh, split_n);
        let (values, diag) = (a.values(), a.diag_positions());
        let changed = self.diagonal_of.take().and_then(|id| {
            if id == a.values_id() {
                Some(&[][..])
            } else {
                a.rows_written_since(id)
            }
        });
        match changed {
            Some(rows) => {
                for &row in rows {
                    self.inv_diag[row] = 1.0 / values[diag[row]];
                }
            }
            None => {
                self.inv_diag.clear();
                self.inv_diag.extend(diag.iter().map(|&p| 1.0 / values[p]));
            }
        }
        self.diagonal_of = Some(a.values_id());
    }

    /// CG in `form` from the initial guess in `x`, after checking that `a` is
    /// the matrix of the setup (for which `self` and the form were prepared)
    /// and that `b` and `x` fit it and are finite.
    pub fn solve(
        &mut self,
        run: &Run,
        a: &SymCsr,
        b: &[f64],
        x: &mut [f64],
        mut form: Form,
        watch: Option<&mut Watch>,
    ) -> Result<SolveInfo, SolveError> {
        let (name, tolerance) = (run.name, run.params.tolerance);
        check_solve_inputs(name, run.setup, a, b, x)?;
        let mut residual = a.residual_into(b, x, &mut self.r);
        let mut matvecs = 1.0;
        if !residual.is_finite() {
            return Err(non_finite(name));
        }
        if residual <= tolerance {
            return Ok(run.info(0, residual, matvecs));
        }
        let mut unwatched = Watch::default();
        let watch = watch.unwrap_or(&mut unwatched);
        if watch.due(residual) {
            watch.take(x);
        }
        let guard_factor = match form {
            Form::Explicit(_) => 1.0,
            Form::Split(_) => SPLIT_GUARD,
        };
        let mut guard = 1.0;
        let mut iterations = 0;
        'pass: loop {
            let (mut rz, cost) = self.begin_pass(a, &mut form);
            matvecs += cost;
            while iterations < run.params.max_iterations {
                if watch.stopped() {
                    return Err(SolveError::Stopped {
                        solver: name.to_owned(),
                        iterations,
                    });
                }
                let pq = self.product(a, &mut form);
                matvecs += 1.0;
                check_curvature(name, pq, rz, iterations)?;
                let (estimate, rr) = self.step(x, rz / pq, &form);
                iterations += 1;
                if !estimate.is_finite() {
                    return Err(non_finite(name));
                }
                if estimate <= tolerance * guard {
                    matvecs += self.commit(x, &mut form);
                    residual = a.residual_into(b, x, &mut self.r);
                    matvecs += 1.0;
                    if !residual.is_finite() {
                        return Err(non_finite(name));
                    }
                    if residual <= tolerance {
                        return Ok(run.info(iterations, residual, matvecs));
                    }
                    guard *= guard_factor;
                    continue 'pass;
                }
                if watch.due(estimate) {
                    self.offer(x, &mut form, watch);
                }
                let (rz_new, cost) = self.precondition(a, &mut form, rr);
                matvecs += cost;
                self.next_direction(rz_new / rz, &form);
                rz = rz_new;
            }
            break;
        }
        // Out of iterations: hand back the last iterate.
        self.commit(x, &mut form);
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

    /// Starts a pass from the true residual in `r`: `p = z`; returns `r · z`
    /// (`r̂ · r̂` in the split form, where `x̂` restarts from zero) and the cost.
    fn begin_pass(&mut self, a: &SymCsr, form: &mut Form) -> (f64, f64) {
        match form {
            Form::Explicit(pre) => {
                let rz = pre.apply(a, &self.r, &mut self.z);
                self.p.copy_from_slice(&self.z);
                (rz, pre.cost())
            }
            Form::Split(split) => {
                split.split_residual(&self.r, &mut self.rh);
                self.xh.fill(0.0);
                self.p.copy_from_slice(&self.rh);
                (dot(&self.rh, &self.rh), CONVERSION_COST)
            }
        }
    }

    /// `q = A p` (or `Â p`); returns `p · q`.
    fn product(&mut self, a: &SymCsr, form: &mut Form) -> f64 {
        match form {
            Form::Explicit(_) => {
                a.matvec(&self.p, &mut self.q);
                dot(&self.p, &self.q)
            }
            Form::Split(split) => split.product(&self.p, &mut self.q),
        }
    }

    /// The step of length `alpha` along `p`: the iterate and CG's residual
    /// updated; returns the estimate of the scaled residual and CG's `r · r`.
    fn step(&mut self, x: &mut [f64], alpha: f64, form: &Form) -> (f64, f64) {
        let (p, q, inv_diag) = (&self.p, &self.q, &self.inv_diag);
        match form {
            Form::Explicit(_) => update(
                x,
                &mut self.r,
                p,
                q,
                alpha,
                inv_diag,
                std::iter::repeat(&1.0),
            ),
            Form::Split(split) => update(
                &mut self.xh,
                &mut self.rh,
                p,
                q,
                alpha,
                inv_diag,
                split.scales().iter(),
            ),
        }
    }

    /// `z = M^{-1} r` and `r · z` with its cost (explicit), or `r̂ · r̂` as the
    /// step left it (split: `z = r̂`, nothing to apply).
    fn precondition(&mut self, a: &SymCsr, form: &mut Form, rr: f64) -> (f64, f64) {
        match form {
            Form::Explicit(pre) => (pre.apply(a, &self.r, &mut self.z), pre.cost()),
            Form::Split(_) => (rr, 0.0),
        }
    }

    /// `p = z + beta p`.
    fn next_direction(&mut self, beta: f64, form: &Form) {
        let z = match form {
            Form::Explicit(_) => &self.z,
            Form::Split(_) => &self.rh,
        };
        for (pi, &zi) in self.p.iter_mut().zip(z) {
            *pi = zi + beta * *pi;
        }
    }

    /// Offers `watch` the current iterate: `x` (explicit), or a copy of it with the
    /// pass's correction added (split), which leaves the solve as it was.
    fn offer(&mut self, x: &[f64], form: &mut Form, watch: &mut Watch) {
        match form {
            Form::Explicit(_) => watch.take(x),
            Form::Split(split) => {
                let mut iterate = x.to_vec();
                split.add_correction(&self.xh, &mut iterate);
                watch.take(&iterate);
            }
        }
    }

    /// Brings the iterate to `x` (split: `x += E x̂`); returns the cost.
    fn commit(&mut self, x: &mut [f64], form: &mut Form) -> f64 {
        match form {
            Form::Explicit(_) => 0.0,
            Form::Split(split) => {
                split.add_correction(&self.xh, x);
                CONVERSION_COST
            }
        }
    }
}

/// The matrix a CG solver was last set up for (`None` before a successful
/// setup) and the seconds that setup took.
#[derive(Clone, Copy, Debug, Default)]
pub(crate) struct SetUp {
    /// The set-up matrix.
    pub key: Option<SetupKey>,
    /// Seconds of the last setup.
    pub seconds: f64,
}

impl SetUp {
    /// Times `build` as the setup of solver `name` for `a`: the key is
    /// cleared first and set only when the tolerance is valid and `build`
    /// succeeds; returns the seconds.
    pub fn run(
        &mut self,
        name: &str,
        params: &SolveParams,
        a: &SymCsr,
        build: impl FnOnce() -> Result<(), SolveError>,
    ) -> Result<f64, SolveError> {
        let start = Instant::now();
        self.key = None;
        check_tolerance(name, params)?;
        build()?;
        self.key = Some(SetupKey::of(a));
        self.seconds = start.elapsed().as_secs_f64();
        Ok(self.seconds)
    }
}

/// The error of an incomplete factorisation (`what`) that met the
/// non-positive pivot `pivot` at `row`.
pub(crate) fn breakdown(name: &str, what: &str, (row, pivot): (usize, f64)) -> SolveError {
    SolveError::NotPositiveDefinite {
        solver: name.to_owned(),
        detail: format!(
            "{what} broke down at row {row} (pivot {pivot:e}); \
             the matrix is not an M-matrix: use cholesky or cg-amg"
        ),
    }
}

/// `x += alpha p`, `r -= alpha q`; returns `max_j |σ_j r_j| / a_jj` (the
/// row scales `σ` from `scales`, `inv_diag` holding `1 / a_jj`) and `r · r`.
///
/// Kept out of line: inlined into [`Pcg::solve`], its accumulators were kept on the stack,
/// a store and a load in the chain of every element (about a tenth of a `cg-dic` solve of
/// `window_6d_130k`'s HF2).
#[inline(never)]
fn update<'s>(
    x: &mut [f64],
    r: &mut [f64],
    p: &[f64],
    q: &[f64],
    alpha: f64,
    inv_diag: &[f64],
    scales: impl Iterator<Item = &'s f64>,
) -> (f64, f64) {
    let mut estimate = 0.0_f64;
    let mut rr = 0.0;
    for (((xi, ri), (&pi, &qi)), (&inv_d, &si)) in x
        .iter_mut()
        .zip(r.iter_mut())
        .zip(p.iter().zip(q))
        .zip(inv_diag.iter().zip(scales))
    {
        *xi += alpha * pi;
        *ri -= alpha * qi;
        rr += *ri * *ri;
        // A plain comparison keeps the chain through `estimate` short; a NaN `r_j`
        // (the only way to a NaN term: `σ` and `1 / a_jj` are finite) makes `r · r`
        // NaN, which hands the estimate its NaN below.
        let term = (si * *ri).abs() * inv_d;
        if term > estimate {
            estimate = term;
        }
    }
    (if rr.is_nan() { f64::NAN } else { estimate }, rr)
}

/// NaN, or a direction of non-positive curvature (`p^T A p <= 0`) or a
/// preconditioner that is not positive definite (`r^T M^{-1} r <= 0`).
fn check_curvature(name: &str, pq: f64, rz: f64, iterations: usize) -> Result<(), SolveError> {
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
    Ok(())
}

pub(crate) fn dot(u: &[f64], v: &[f64]) -> f64 {
    u.iter().zip(v).map(|(a, b)| a * b).sum()
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::csr::nan_max;

    /// What [`update`] computes, with `nan_max` for the estimate.
    fn update_by_definition(
        r: &[f64],
        q: &[f64],
        alpha: f64,
        inv_diag: &[f64],
        scales: &[f64],
    ) -> (f64, f64) {
        let r: Vec<f64> = r.iter().zip(q).map(|(&ri, &qi)| ri - alpha * qi).collect();
        let rr = r.iter().map(|ri| ri * ri).fold(0.0, |a, b| a + b);
        let estimate = (0..r.len())
            .map(|j| (scales[j] * r[j]).abs() * inv_diag[j])
            .fold(0.0, nan_max);
        (estimate, rr)
    }

    #[test]
    fn the_update_gives_the_largest_term_and_a_nan_for_any_nan_residual() {
        let n = 1001;
        let wave = |k: usize, m: usize| ((k * m % 997) as f64 - 498.0) / 61.0;
        let (p, q): (Vec<f64>, Vec<f64>) = (0..n).map(|k| (wave(k, 13), wave(k, 7))).unzip();
        let r0: Vec<f64> = (0..n).map(|k| wave(k, 29)).collect();
        let inv_diag: Vec<f64> = (0..n).map(|k| 1.0 / (4.0 + (k % 5) as f64)).collect();
        let scales: Vec<f64> = (0..n).map(|k| 0.5 + (k % 3) as f64).collect();
        for bad in [None, Some(0), Some(500), Some(n - 1)] {
            let mut q = q.clone();
            if let Some(j) = bad {
                q[j] = f64::NAN;
            }
            let (mut x, mut r) = (vec![1.0; n], r0.clone());
            let (estimate, rr) = update(&mut x, &mut r, &p, &q, 0.3, &inv_diag, scales.iter());
            let (want_estimate, want_rr) = update_by_definition(&r0, &q, 0.3, &inv_diag, &scales);
            match bad {
                None => {
                    assert_eq!(estimate.to_bits(), want_estimate.to_bits());
                    assert_eq!(rr.to_bits(), want_rr.to_bits());
                }
                Some(j) => assert!(estimate.is_nan() && rr.is_nan(), "NaN at {j}: {estimate}"),
            }
        }
    }
}
