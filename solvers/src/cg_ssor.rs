//! Conjugate gradients preconditioned by symmetric successive
//! over-relaxation (SSOR; symmetric Gauss-Seidel at `omega = 1`).

use std::time::Instant;

use crate::pcg::{Pcg, Preconditioner};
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
/// Applying `M^{-1}` is one forward and one backward triangular sweep over the
/// rows of `A`, reading every stored entry once: `matvecs` counts it as 1
/// (plus 1 per product with `A`, see the shared PCG loop). Stopping rule as
/// for [`crate::CgJacobi`]. Setup only stores the diagonal.
#[derive(Clone, Debug)]
pub struct CgSsor {
    params: SolveParams,
    omega: f64,
    setup: Option<SetupKey>,
    pre: Ssor,
    pcg: Pcg,
    setup_s: f64,
}

#[derive(Clone, Debug, Default)]
struct Ssor {
    omega: f64,
    inv_diag: Vec<f64>,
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
            pre: Ssor::default(),
            pcg: Pcg::default(),
            setup_s: 0.0,
        }
    }

    /// The relaxation factor used.
    pub fn omega(&self) -> f64 {
        self.omega
    }
}

impl Preconditioner for Ssor {
    fn apply(&mut self, a: &SymCsr, r: &[f64], z: &mut [f64]) {
        let (rp, ci, v, dp) = (a.row_ptr(), a.col_idx(), a.values(), a.diag_positions());
        let omega = self.omega;
        let scale = omega * (2.0 - omega);
        // Forward: (D + ωL) y = ω(2-ω) r.
        for i in 0..z.len() {
            let mut s = scale * r[i];
            for p in rp[i]..dp[i] {
                s -= omega * v[p] * z[ci[p]];
            }
            z[i] = s * self.inv_diag[i];
        }
        // Backward: (D + ωU) z = D y, in place.
        for i in (0..z.len()).rev() {
            let mut s = 0.0;
            for p in dp[i] + 1..rp[i + 1] {
                s += v[p] * z[ci[p]];
            }
            z[i] -= omega * s * self.inv_diag[i];
        }
    }

    fn cost(&self) -> f64 {
        1.0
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
        if !(self.omega > 0.0 && self.omega < 2.0) {
            return Err(SolveError::InvalidParameter {
                solver: NAME.to_owned(),
                detail: format!("omega must lie in (0, 2), got {}", self.omega),
            });
        }
        self.pre.omega = self.omega;
        self.pre.inv_diag = a.diag().iter().map(|d| 1.0 / d).collect();
        self.pcg.prepare(a);
        self.setup = Some(SetupKey::of(a));
        self.setup_s = start.elapsed().as_secs_f64();
        Ok(self.setup_s)
    }

    fn solve(&mut self, a: &SymCsr, b: &[f64], x: &mut [f64]) -> Result<SolveInfo, SolveError> {
        let start = Instant::now();
        check_solve_inputs(NAME, self.setup, a, b, x)?;
        self.pcg.solve(
            NAME,
            &self.params,
            self.setup_s,
            start,
            a,
            b,
            x,
            &mut self.pre,
        )
    }

    fn describe(&self) -> String {
        match self.setup {
            Some(key) => format!("ssor omega {}, n {}", self.omega, key.n),
            None => String::new(),
        }
    }
}
