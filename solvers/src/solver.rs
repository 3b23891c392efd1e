//! The [`Solver`] trait, its parameters, results and errors, and the checks
//! every solver shares.

use std::fmt;
use std::sync::atomic::{AtomicBool, Ordering};

use crate::SymCsr;

/// Parameters shared by all solvers.
#[derive(Clone, Debug)]
pub struct SolveParams {
    /// Target for the scaled residual `max_j |b_j - (A x)_j| / a_jj`.
    /// Iterative solvers stop as soon as they reach it; the Cholesky solver
    /// uses it to decide whether iterative refinement is needed.
    pub tolerance: f64,
    /// Most iterations (sweeps for relaxation and SOR, CG steps for CG)
    /// before an iterative solver gives up with [`SolveError::NoConvergence`].
    pub max_iterations: usize,
    /// Over-relaxation factor of SOR, in `(0, 2)`; ignored by the others.
    pub omega: f64,
}

impl Default for SolveParams {
    /// Tolerance `1e-13`, `1_000_000` iterations, `omega = 1.5`.
    fn default() -> Self {
        Self {
            tolerance: 1e-13,
            max_iterations: 1_000_000,
            omega: 1.5,
        }
    }
}

/// What a successful solve did and cost.
#[derive(Clone, Debug, PartialEq)]
pub struct SolveInfo {
    /// Iterations performed (sweeps, CG steps, or `1 +` refinement steps for
    /// Cholesky).
    pub iterations: usize,
    /// Scaled residual of the returned `x`, computed fresh from `A`, `b`, `x`.
    pub residual: f64,
    /// Seconds spent by the last [`Solver::setup`].
    pub setup_s: f64,
    /// Seconds spent in this [`Solver::solve`].
    pub solve_s: f64,
    /// Cost of this solve in matrix-vector-product equivalents (see each
    /// solver's documentation for how it is counted).
    pub matvecs: f64,
}

/// Why a solver failed.
#[derive(Debug, Clone, PartialEq)]
pub enum SolveError {
    /// The iteration limit was reached before the tolerance.
    NoConvergence {
        /// The solver's name.
        solver: String,
        /// Iterations performed.
        iterations: usize,
        /// Scaled residual of the last iterate (left in `x`).
        residual: f64,
    },
    /// The matrix turned out not to be positive definite.
    NotPositiveDefinite {
        /// The solver's name.
        solver: String,
        /// Where or how it was detected.
        detail: String,
    },
    /// A vector or matrix has the wrong dimension.
    DimensionMismatch {
        /// The solver's name.
        solver: String,
        /// The dimension expected.
        expected: usize,
        /// The dimension given.
        got: usize,
    },
    /// `solve` was called without a successful `setup` for this matrix
    /// pattern.
    NotSetUp {
        /// The solver's name.
        solver: String,
    },
    /// NaN or infinity appeared in `b`, `x`, or during the solve.
    NonFinite {
        /// The solver's name.
        solver: String,
    },
    /// A parameter is out of range (e.g. SOR's `omega` outside `(0, 2)`, or
    /// a negative or NaN tolerance).
    InvalidParameter {
        /// The solver's name.
        solver: String,
        /// Which parameter and why.
        detail: String,
    },
    /// The linear-algebra backend failed for a reason other than the matrix
    /// (e.g. it could not allocate its workspace).
    Backend {
        /// The solver's name.
        solver: String,
        /// The backend's message.
        detail: String,
    },
    /// The caller stopped the solve ([`Watch::stop`]): its solution was no longer wanted.
    Stopped {
        /// The solver's name.
        solver: String,
        /// Iterations performed.
        iterations: usize,
    },
}

impl fmt::Display for SolveError {
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        match self {
            Self::NoConvergence {
                solver,
                iterations,
                residual,
            } => write!(
                f,
                "{solver}: no convergence after {iterations} iterations (scaled residual {residual:e})"
            ),
            Self::NotPositiveDefinite { solver, detail } => {
                write!(f, "{solver}: matrix is not positive definite: {detail}")
            }
            Self::DimensionMismatch {
                solver,
                expected,
                got,
            } => write!(f, "{solver}: dimension mismatch: expected {expected}, got {got}"),
            Self::NotSetUp { solver } => {
                write!(f, "{solver}: solve called before setup for this matrix")
            }
            Self::NonFinite { solver } => write!(f, "{solver}: NaN or infinity encountered"),
            Self::InvalidParameter { solver, detail } => {
                write!(f, "{solver}: invalid parameter: {detail}")
            }
            Self::Backend { solver, detail } => write!(f, "{solver}: backend failure: {detail}"),
            Self::Stopped { solver, iterations } => {
                write!(f, "{solver}: stopped by the caller after {iterations} iterations")
            }
        }
    }
}

impl std::error::Error for SolveError {}

/// What a [`Watch`] hands iterates to: it returns the threshold of the next offer.
pub type Offer<'a> = dyn FnMut(&[f64]) -> Option<f64> + 'a;

/// Intermediate iterates wanted during a solve ([`Solver::solve_watched`]), for work
/// that can start from an approximate solution while the solve goes on, and a flag that
/// stops a solve whose solution is no longer wanted.
#[derive(Default)]
pub struct Watch<'a> {
    /// The estimate of the scaled residual at or below which the next iterate is offered.
    pub at: f64,
    /// Receives the iterate, and returns the threshold of the next offer (`None`: no
    /// more). Computing the iterate (the CG solvers in split form convert their
    /// correction) is not counted in the solve's `matvecs`. `None`: no offers.
    pub offer: Option<&'a mut Offer<'a>>,
    /// When set, the solve returns [`SolveError::Stopped`] at its next iteration (solvers
    /// that do not iterate look at it once, before they start).
    pub stop: Option<&'a AtomicBool>,
}

impl Watch<'_> {
    /// Whether [`Watch::stop`] is set.
    pub fn stopped(&self) -> bool {
        self.stop.is_some_and(|s| s.load(Ordering::Relaxed))
    }

    /// Whether an iterate is due at the estimate `estimate`.
    pub fn due(&self, estimate: f64) -> bool {
        self.offer.is_some() && estimate <= self.at
    }

    /// Offers `iterate` and takes the next threshold.
    pub fn take(&mut self, iterate: &[f64]) {
        if let Some(offer) = self.offer.as_mut() {
            match offer(iterate) {
                Some(next) => self.at = next,
                None => self.offer = None,
            }
        }
    }
}

/// A solver for symmetric positive definite systems `A x = b`.
pub trait Solver: Send {
    /// The solver's name, as accepted by [`crate::by_name`].
    fn name(&self) -> &str;

    /// The parameters it was made with ([`crate::by_name`] with this name and these
    /// parameters makes a solver that behaves the same, not set up).
    fn params(&self) -> &SolveParams;

    /// Whether it solves by a factorisation's triangular solves (and not by iterating to
    /// an absolute residual). On the planner's M-matrices, whose factors have off-diagonal
    /// entries of one sign, those solves add terms of one sign and so resolve even the
    /// exponentially small entries of a solution to their own relative precision.
    fn is_direct(&self) -> bool {
        false
    }

    /// Whether what a [`Solver::setup`] builds depends on the set-ups before it, and not
    /// only on the matrix (beyond a symbolic analysis, which depends only on the pattern):
    /// then solving a system the caller may drop changes later solutions.
    fn setup_depends_on_earlier(&self) -> bool {
        false
    }

    /// Analyse + factor (or build preconditioner) for `a`. Returns seconds
    /// spent. Reuses the symbolic analysis when `a.pattern_fingerprint()`
    /// equals the previous one (only numeric work is redone).
    fn setup(&mut self, a: &SymCsr) -> Result<f64, SolveError>;

    /// Solve `a x = b`. `x` holds the initial guess on entry (iterative
    /// solvers use it as a warm start; direct solvers ignore it). Must be
    /// called after `setup` with the same matrix. Stops when the scaled
    /// residual `<= params.tolerance` (iterative), else
    /// [`SolveError::NoConvergence`] after `max_iterations`. The returned
    /// `info.setup_s` is the last setup's seconds.
    fn solve(&mut self, a: &SymCsr, b: &[f64], x: &mut [f64]) -> Result<SolveInfo, SolveError>;

    /// [`Solver::solve`], offering `watch` iterates on the way: at the first point where
    /// the solver's estimate of the scaled residual is at most [`Watch::at`] and the solve
    /// has not finished yet, and then at each threshold the offer returns; and stopping
    /// with [`SolveError::Stopped`] at the first iteration that finds [`Watch::stop`] set.
    /// The solution is the same as [`Solver::solve`]'s, to the bit. Solvers without
    /// intermediate iterates (direct ones, relaxation) offer none: the default looks at
    /// the stop flag once, then only solves.
    fn solve_watched(
        &mut self,
        a: &SymCsr,
        b: &[f64],
        x: &mut [f64],
        watch: &mut Watch<'_>,
    ) -> Result<SolveInfo, SolveError> {
        if watch.stopped() {
            return Err(SolveError::Stopped {
                solver: self.name().to_string(),
                iterations: 0,
            });
        }
        self.solve(a, b, x)
    }

    /// A one-line, human-readable summary of what the last successful
    /// [`Solver::setup`] built: the factor size for direct solvers and
    /// incomplete factorizations, the levels and operator complexity for
    /// multigrid. Empty when there is nothing to report (or before setup).
    fn describe(&self) -> String {
        String::new()
    }

    /// The elimination order of the last successful [`Solver::setup`]: the row of the
    /// matrix eliminated at each step (direct solvers; `None` for the others, which
    /// have none).
    fn elimination_order(&self) -> Option<Vec<usize>> {
        None
    }

    /// Offers an elimination order for the next setup that needs a symbolic analysis
    /// (a matrix with a new pattern): `order[k]` is the row eliminated at step `k`. A
    /// direct solver uses it instead of computing a fill-reducing ordering when it is a
    /// permutation of the new matrix's rows and its factor, relative to the matrix, is
    /// not much larger than the last fill-reducing ordering's (or, before the solver
    /// has ordered anything, the first offer's); otherwise it orders afresh. The offer
    /// lasts for the next setup only. Solvers without an ordering ignore it.
    fn suggest_order(&mut self, _order: Vec<usize>) {}
}

/// What a solver remembers about the matrix it was last set up for.
#[derive(Clone, Copy, Debug, PartialEq)]
pub(crate) struct SetupKey {
    pub n: usize,
    pub nnz: usize,
    pub fingerprint: u64,
}

impl SetupKey {
    pub fn of(a: &SymCsr) -> Self {
        Self {
            n: a.n(),
            nnz: a.nnz(),
            fingerprint: a.pattern_fingerprint(),
        }
    }
}

/// Checks that `a` matches the set-up matrix and that `b` and `x` have its
/// dimension and are finite.
pub(crate) fn check_solve_inputs(
    solver: &str,
    setup: Option<SetupKey>,
    a: &SymCsr,
    b: &[f64],
    x: &[f64],
) -> Result<(), SolveError> {
    let key = setup.ok_or_else(|| not_set_up(solver))?;
    if key.n != a.n() {
        return Err(dimension_mismatch(solver, key.n, a.n()));
    }
    if key != SetupKey::of(a) {
        return Err(not_set_up(solver));
    }
    for v in [b, x] {
        if v.len() != a.n() {
            return Err(dimension_mismatch(solver, a.n(), v.len()));
        }
    }
    if !all_finite(b) || !all_finite(x) {
        return Err(non_finite(solver));
    }
    Ok(())
}

/// Rejects a NaN or negative tolerance.
pub(crate) fn check_tolerance(solver: &str, params: &SolveParams) -> Result<(), SolveError> {
    if params.tolerance >= 0.0 {
        Ok(())
    } else {
        Err(SolveError::InvalidParameter {
            solver: solver.to_owned(),
            detail: format!("tolerance must be >= 0, got {}", params.tolerance),
        })
    }
}

pub(crate) fn all_finite(v: &[f64]) -> bool {
    v.iter().all(|x| x.is_finite())
}

pub(crate) fn non_finite(solver: &str) -> SolveError {
    SolveError::NonFinite {
        solver: solver.to_owned(),
    }
}

pub(crate) fn not_set_up(solver: &str) -> SolveError {
    SolveError::NotSetUp {
        solver: solver.to_owned(),
    }
}

pub(crate) fn dimension_mismatch(solver: &str, expected: usize, got: usize) -> SolveError {
    SolveError::DimensionMismatch {
        solver: solver.to_owned(),
        expected,
        got,
    }
}
