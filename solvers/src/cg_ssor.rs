//! Conjugate gradients preconditioned by symmetric successive
//! over-relaxation (SSOR; symmetric Gauss-Seidel at `omega = 1`).

use std::time::Instant;

use crate::eisenstat::{Diagonal, Eisenstat};
use crate::solver::{check_solve_inputs, check_tolerance, SetupKey};
use crate::{SolveError, SolveInfo, SolveParams, Solver, SymCsr};

const NAME: &str = "cg-ssor";

/// Preconditioned CG with the SSOR preconditioner
/// `M = (D + ωL) D^{-1} (D + ωU) / (ω (2 - ω))`, warm-started from `x`.
///
/// `ω` is **1 (symmetric Gauss-Seidel) for [`CgSsor::new`]** — the solver
/// that [`crate::by_name`]`("cg-ssor")` returns — because
/// `SolveParams::omega` defaults to SOR's 1.5, and as a preconditioner the
/// gain from `ω > 1` is small and sensitive; [`CgSsor::with_omega`] uses
/// `params.omega`, which must lie in `(0, 2)`.
///
/// Each CG step is one backward and one forward sweep over the off-diagonal
/// entries of `A` (Eisenstat's trick, see the `eisenstat` module): `matvecs`
/// counts it as 1, where the textbook form costs 2 (a product with `A` and an
/// application of `M^{-1}`). The true scaled residual `max_j |b_j - (A x)_j| /
/// a_jj` decides convergence, as for every solver. Setup only stores the
/// diagonal.
#[derive(Clone, Debug)]
pub struct CgSsor {
    params: SolveParams,
    omega: f64,
    setup: Option<SetupKey>,
    cg: Eisenstat,
    setup_s: f64,
}

impl CgSsor {
    /// SSOR-PCG with `ω = 1` (symmetric Gauss-Seidel); `params.omega` is
    /// ignored.
    pub fn new(params: SolveParams) -> Self {
        Self::build(params, 1.0)
    }

    /// SSOR-PCG with `ω = params.omega`, checked to lie in `(0, 2)` by
    /// [`Solver::setup`].
    pub fn with_omega(params: SolveParams) -> Self {
        let omega = params.omega;
        Self::build(params, omega)
    }

    fn build(params: SolveParams, omega: f64) -> Self {
        Self {
            params,
            omega,
            setup: None,
            cg: Eisenstat::default(),
            setup_s: 0.0,
        }
    }

    /// The relaxation factor used.
    pub fn omega(&self) -> f64 {
        self.omega
    }
}

impl Solver for CgSsor {
    fn name(&self) -> &str {
        NAME
    }

    fn setup(&mut self, a: &SymCsr) -> Result<f64, SolveError> {
        let start = Instant::now();
        self.setup = None;
        check_tolerance(NAME, &self.params)?;
        Eisenstat::fits(NAME, a)?;
        if !(self.omega > 0.0 && self.omega < 2.0) {
            return Err(SolveError::InvalidParameter {
                solver: NAME.to_owned(),
                detail: format!("omega must lie in (0, 2), got {}", self.omega),
            });
        }
        self.cg
            .prepare(a, Diagonal::Ssor(self.omega))
            .map_err(|(row, d)| SolveError::NotPositiveDefinite {
                solver: NAME.to_owned(),
                detail: format!("diagonal entry {d:e} at row {row}"),
            })?;
        self.setup = Some(SetupKey::of(a));
        self.setup_s = start.elapsed().as_secs_f64();
        Ok(self.setup_s)
    }

    fn solve(&mut self, a: &SymCsr, b: &[f64], x: &mut [f64]) -> Result<SolveInfo, SolveError> {
        let start = Instant::now();
        check_solve_inputs(NAME, self.setup, a, b, x)?;
        self.cg
            .solve(NAME, &self.params, self.setup_s, start, a, b, x)
    }

    fn describe(&self) -> String {
        match self.setup {
            Some(key) => format!("ssor omega {}, n {}", self.omega, key.n),
            None => String::new(),
        }
    }
}
