//! Conjugate gradients preconditioned by the diagonal incomplete Cholesky
//! factorisation DIC (D-ILU), applied with Eisenstat's trick.

use std::time::Instant;

use crate::eisenstat::{Diagonal, Eisenstat};
use crate::solver::{check_solve_inputs, check_tolerance, SetupKey};
use crate::{SolveError, SolveInfo, SolveParams, Solver, SymCsr};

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
    params: SolveParams,
    setup: Option<SetupKey>,
    cg: Eisenstat,
    setup_s: f64,
}

impl CgDic {
    /// DIC-preconditioned CG with `params`.
    pub fn new(params: SolveParams) -> Self {
        Self {
            params,
            setup: None,
            cg: Eisenstat::default(),
            setup_s: 0.0,
        }
    }
}

impl Solver for CgDic {
    fn name(&self) -> &str {
        NAME
    }

    fn setup(&mut self, a: &SymCsr) -> Result<f64, SolveError> {
        let start = Instant::now();
        self.setup = None;
        check_tolerance(NAME, &self.params)?;
        Eisenstat::fits(NAME, a)?;
        self.cg.prepare(a, Diagonal::Dic).map_err(|(row, pivot)| {
            SolveError::NotPositiveDefinite {
                solver: NAME.to_owned(),
                detail: format!(
                    "diagonal incomplete Cholesky broke down at row {row} (pivot {pivot:e}); \
                     the matrix is not an M-matrix: use cholesky or cg-amg"
                ),
            }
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
            Some(key) => format!("dic, n {}", key.n),
            None => String::new(),
        }
    }
}
