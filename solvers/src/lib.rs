//! Sparse symmetric positive definite solvers for hfguide's harmonic fields.
//!
//! The planner assembles `A x = b` over the cells of its tree as a
//! [`SymCsr`] and solves it with one of the [`Solver`]s, chosen by name with
//! [`by_name`]:
//!
//! - `relaxation`: Gauss-Seidel sweeps, the paper's method ([`Relaxation`]);
//! - `sor`: successive over-relaxation ([`Relaxation::sor`]);
//! - `cholesky`: sparse direct `L L^T` via faer ([`Cholesky`]);
//! - `cg-jacobi`: Jacobi-preconditioned conjugate gradients ([`CgJacobi`]).
//!
//! All of them measure accuracy with [`SymCsr::scaled_residual`],
//! `max_j |b_j - (A x)_j| / a_jj`.
#![warn(missing_docs)]

mod cg;
mod cholesky;
mod csr;
mod relaxation;
mod solver;

pub use cg::CgJacobi;
pub use cholesky::Cholesky;
pub use csr::{MatrixError, SymCsr};
pub use relaxation::Relaxation;
pub use solver::{SolveError, SolveInfo, SolveParams, Solver};

/// The solver names accepted by [`by_name`], in the order to show users.
pub const SOLVER_NAMES: &[&str] = &["relaxation", "sor", "cholesky", "cg-jacobi"];

/// Construct by name; `None` for unknown names.
pub fn by_name(name: &str, params: SolveParams) -> Option<Box<dyn Solver>> {
    Some(match name {
        "relaxation" => Box::new(Relaxation::gauss_seidel(params)),
        "sor" => Box::new(Relaxation::sor(params)),
        "cholesky" => Box::new(Cholesky::new(params)),
        "cg-jacobi" => Box::new(CgJacobi::new(params)),
        _ => return None,
    })
}
