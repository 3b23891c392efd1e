//! Conjugate gradients preconditioned by the diagonal incomplete Cholesky
//! factorisation DIC (D-ILU), applied with Eisenstat's trick.

use crate::eisenstat::{Diagonal, SplitCg};
use crate::pcg::breakdown;
use crate::{SolveError, SolveInfo, SolveParams, Solver, SymCsr, Watch};

const NAME: &str = "cg-dic";

/// Preconditioned CG with `M = (D̃ + L) D̃^{-1} (D̃ + L)^T`, `L` the strictly
/// lower part of `A` and `D̃_i = a_ii - Σ_{k<i} a_ik² / D̃_k`, so that `M`
/// agrees with `A` on the diagonal and off it (the incomplete factorisation
/// keeps `A`'s own off-diagonal entries and only modifies the pivots),
/// warm-started from `x`.
///
/// As a preconditioner it sits between SSOR (`D̃ = D`) and IC(0) (which also
/// modifies the off-diagonal entries); what it buys is the step cost: like
/// [`crate::CgSsor`] each CG step reads every off-diagonal entry of `A` once
/// (Eisenstat's trick, see the `eisenstat` module), counted as 1 matrix-vector
/// product, where [`crate::CgIc0`] pays about 2. Setup is one pass over the
/// lower triangle; it fails with [`SolveError::NotPositiveDefinite`] at a
/// non-positive pivot (never on the planner's M-matrices).
#[derive(Clone, Debug)]
pub struct CgDic {
    cg: SplitCg,
}

impl CgDic {
    /// DIC-preconditioned CG with `params`.
    pub fn new(params: SolveParams) -> Self {
        Self {
            cg: SplitCg::new(params),
        }
    }
}

impl Solver for CgDic {
    fn name(&self) -> &str {
        NAME
    }

    fn params(&self) -> &SolveParams {
        self.cg.params()
    }

    fn setup(&mut self, a: &SymCsr) -> Result<f64, SolveError> {
        self.cg.setup(NAME, a, Diagonal::Dic, Ok(()), |e| {
            breakdown(NAME, "diagonal incomplete Cholesky", e)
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
            Some(key) => format!("dic, n {}", key.n),
            None => String::new(),
        }
    }
}
