//! Gauss-Seidel relaxation (the paper's method) and successive
//! over-relaxation (SOR).

use std::time::Instant;

use crate::csr::nan_max;
use crate::solver::{check_solve_inputs, check_tolerance, non_finite, SetupKey};
use crate::{SolveError, SolveInfo, SolveParams, Solver, SymCsr};

/// The true scaled residual is evaluated at least every this many sweeps.
const CHECK_EVERY: usize = 10;

/// In-place Gauss-Seidel sweeps, optionally over-relaxed (SOR).
///
/// Each sweep visits the rows in order and sets
/// `x_i += omega * (b_i - (A x)_i) / a_ii` using the freshest values of `x`;
/// `omega = 1` is plain Gauss-Seidel ("relaxation").
///
/// Stopping is decided on the true scaled residual, evaluated before the first
/// sweep, every 10 sweeps, whenever a sweep's largest scaled update drops to
/// the tolerance, and after the last allowed sweep.
///
/// `SolveInfo::matvecs` counts one per sweep plus one per residual evaluation;
/// `iterations` counts sweeps.
#[derive(Clone, Debug)]
pub struct Relaxation {
    name: &'static str,
    params: SolveParams,
    /// Whether `params.omega` is used (SOR) rather than 1 (Gauss-Seidel).
    over_relaxed: bool,
    setup: Option<SetupKey>,
    inv_diag: Vec<f64>,
    setup_s: f64,
}

impl Relaxation {
    /// Plain Gauss-Seidel relaxation, named `"relaxation"`; `params.omega` is
    /// ignored.
    pub fn gauss_seidel(params: SolveParams) -> Self {
        Self::new("relaxation", params, false)
    }

    /// Successive over-relaxation with `omega = params.omega`, named `"sor"`.
    /// `omega` must lie in `(0, 2)`; [`Solver::setup`] rejects other values
    /// with [`SolveError::InvalidParameter`].
    pub fn sor(params: SolveParams) -> Self {
        Self::new("sor", params, true)
    }

    fn new(name: &'static str, params: SolveParams, over_relaxed: bool) -> Self {
        Self {
            name,
            params,
            over_relaxed,
            setup: None,
            inv_diag: Vec::new(),
            setup_s: 0.0,
        }
    }

    /// The relaxation factor actually used.
    pub fn omega(&self) -> f64 {
        if self.over_relaxed {
            self.params.omega
        } else {
            1.0
        }
    }

    fn check_params(&self) -> Result<(), SolveError> {
        check_tolerance(self.name, &self.params)?;
        let omega = self.omega();
        if omega > 0.0 && omega < 2.0 {
            Ok(())
        } else {
            Err(SolveError::InvalidParameter {
                solver: self.name.to_owned(),
                detail: format!("omega must lie in (0, 2), got {omega}"),
            })
        }
    }

    /// One sweep in place; returns the largest scaled residual
    /// `|b_i - (A x)_i| / a_ii` seen just before each row's update.
    fn sweep(&self, a: &SymCsr, b: &[f64], x: &mut [f64], omega: f64) -> f64 {
        let mut largest = 0.0_f64;
        for (i, &inv_d) in self.inv_diag.iter().enumerate() {
            let r = (b[i] - a.row_dot(i, x)) * inv_d;
            x[i] += omega * r;
            largest = nan_max(largest, r.abs());
        }
        largest
    }
}

impl Solver for Relaxation {
    fn name(&self) -> &str {
        self.name
    }

    fn params(&self) -> &SolveParams {
        &self.params
    }

    fn setup(&mut self, a: &SymCsr) -> Result<f64, SolveError> {
        let start = Instant::now();
        self.setup = None;
        self.check_params()?;
        self.inv_diag = a.diag().iter().map(|d| 1.0 / d).collect();
        self.setup = Some(SetupKey::of(a));
        self.setup_s = start.elapsed().as_secs_f64();
        Ok(self.setup_s)
    }

    fn solve(&mut self, a: &SymCsr, b: &[f64], x: &mut [f64]) -> Result<SolveInfo, SolveError> {
        let start = Instant::now();
        check_solve_inputs(self.name, self.setup, a, b, x)?;
        let (tolerance, max_sweeps, omega) = (
            self.params.tolerance,
            self.params.max_iterations,
            self.omega(),
        );

        let mut residual = a.scaled_residual(b, x);
        let mut evaluations = 1;
        let mut sweeps = 0;
        loop {
            if !residual.is_finite() {
                return Err(non_finite(self.name));
            }
            if residual <= tolerance {
                return Ok(SolveInfo {
                    iterations: sweeps,
                    residual,
                    setup_s: self.setup_s,
                    solve_s: start.elapsed().as_secs_f64(),
                    matvecs: (sweeps + evaluations) as f64,
                });
            }
            if sweeps == max_sweeps {
                return Err(SolveError::NoConvergence {
                    solver: self.name.to_owned(),
                    iterations: sweeps,
                    residual,
                });
            }
            // Sweep until a true residual evaluation is due.
            loop {
                let update = self.sweep(a, b, x, omega);
                sweeps += 1;
                if !update.is_finite() {
                    return Err(non_finite(self.name));
                }
                if sweeps % CHECK_EVERY == 0 || update <= tolerance || sweeps == max_sweeps {
                    break;
                }
            }
            residual = a.scaled_residual(b, x);
            evaluations += 1;
        }
    }
}
