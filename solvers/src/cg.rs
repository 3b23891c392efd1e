//! Conjugate gradients with a Jacobi (diagonal) preconditioner.

use crate::pcg::{Form, Pcg, Preconditioner, Run, SetUp};
use crate::{SolveError, SolveInfo, SolveParams, Solver, SymCsr, Watch};

const NAME: &str = "cg-jacobi";

/// Preconditioned conjugate gradients with `M = diag(A)`, warm-started from
/// the `x` passed to [`Solver::solve`].
///
/// The loop (the `pcg` core's explicit form) tracks the recursive residual;
/// when its scaled norm `max_j |r_j| / a_jj` reaches the tolerance, the true
/// residual `b - A x` is computed. If that also meets the tolerance the solve
/// returns, otherwise the true residual replaces the recursive one and the
/// iteration restarts from it (steepest-descent direction).
///
/// `iterations` counts CG steps; `matvecs` counts the initial residual, one
/// product per step, and each true-residual check (`iterations + 1` when the
/// first check succeeds): applying `M^{-1}` is not counted.
#[derive(Clone, Debug)]
pub struct CgJacobi {
    params: SolveParams,
    set_up: SetUp,
    pre: Jacobi,
    pcg: Pcg,
}

/// `1 / a_jj`.
#[derive(Clone, Debug, Default)]
struct Jacobi {
    inv_diag: Vec<f64>,
}

impl Preconditioner for Jacobi {
    fn apply(&mut self, _a: &SymCsr, r: &[f64], z: &mut [f64]) -> f64 {
        let mut rz = 0.0;
        for ((zi, &ri), &inv_d) in z.iter_mut().zip(r).zip(&self.inv_diag) {
            *zi = ri * inv_d;
            rz += ri * *zi;
        }
        rz
    }

    fn cost(&self) -> f64 {
        0.0
    }
}

impl CgJacobi {
    /// A Jacobi-preconditioned CG solver using `params.tolerance` and
    /// `params.max_iterations`.
    pub fn new(params: SolveParams) -> Self {
        Self {
            params,
            set_up: SetUp::default(),
            pre: Jacobi::default(),
            pcg: Pcg::default(),
        }
    }

    /// The solve, offering `watch` an iterate on the way.
    fn run(
        &mut self,
        a: &SymCsr,
        b: &[f64],
        x: &mut [f64],
        watch: Option<&mut Watch>,
    ) -> Result<SolveInfo, SolveError> {
        let run = Run::new(NAME, &self.params, self.set_up);
        self.pcg
            .solve(&run, a, b, x, Form::Explicit(&mut self.pre), watch)
    }
}

impl Solver for CgJacobi {
    fn name(&self) -> &str {
        NAME
    }

    fn params(&self) -> &SolveParams {
        &self.params
    }

    fn setup(&mut self, a: &SymCsr) -> Result<f64, SolveError> {
        let (pre, pcg) = (&mut self.pre, &mut self.pcg);
        self.set_up.run(NAME, &self.params, a, || {
            pre.inv_diag = a.diag().iter().map(|d| 1.0 / d).collect();
            pcg.prepare(a, false);
            Ok(())
        })
    }

    fn solve(&mut self, a: &SymCsr, b: &[f64], x: &mut [f64]) -> Result<SolveInfo, SolveError> {
        self.run(a, b, x, None)
    }

    fn solve_watched(
        &mut self,
        a: &SymCsr,
        b: &[f64],
        x: &mut [f64],
        watch: &mut Watch<'_>,
    ) -> Result<SolveInfo, SolveError> {
        self.run(a, b, x, Some(watch))
    }
}
