//! Conjugate gradients preconditioned by symmetric successive
//! over-relaxation (SSOR; symmetric Gauss-Seidel at `omega = 1`).

use crate::eisenstat::{Diagonal, SplitCg};
use crate::{SolveError, SolveInfo, SolveParams, Solver, SymCsr, Watch};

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
    omega: f64,
    cg: SplitCg,
}

impl CgSsor {
    /// SSOR-PCG with `ω = 1` (symmetric Gauss-Seidel); `params.omega` is
    /// ignored.
    pub fn new(params: SolveParams) -> Self {
        Self {
            omega: 1.0,
            cg: SplitCg::new(params),
        }
    }

    /// SSOR-PCG with `ω = params.omega`, checked to lie in `(0, 2)` by
    /// [`Solver::setup`].
    pub fn with_omega(params: SolveParams) -> Self {
        Self {
            omega: params.omega,
            cg: SplitCg::new(params),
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

    fn params(&self) -> &SolveParams {
        self.cg.params()
    }

    fn setup(&mut self, a: &SymCsr) -> Result<f64, SolveError> {
        let omega = self.omega;
        let parameters = if omega > 0.0 && omega < 2.0 {
            Ok(())
        } else {
            Err(SolveError::InvalidParameter {
                solver: NAME.to_owned(),
                detail: format!("omega must lie in (0, 2), got {omega}"),
            })
        };
        self.cg
            .setup(NAME, a, Diagonal::Ssor(omega), parameters, |(row, d)| {
                SolveError::NotPositiveDefinite {
                    solver: NAME.to_owned(),
                    detail: format!("diagonal entry {d:e} at row {row}"),
                }
            })
    }

    fn solve(&mut self, a: &SymCsr, b: &[f64], x: &mut [f64]) -> Result<SolveInfo, SolveError> {
        self.cg.solve(NAME, a, b, x, None)
    }

    fn solve_watched(
        &mut self,
        a: &SymCsr,
        b: &[f64],
        x: &mut [f64],
        watch: &mut Watch<'_>,
    ) -> Result<SolveInfo, SolveError> {
        self.cg.solve(NAME, a, b, x, Some(watch))
    }

    fn describe(&self) -> String {
        match self.cg.key() {
            Some(key) => format!("ssor omega {}, n {}", self.omega, key.n),
            None => String::new(),
        }
    }
}
