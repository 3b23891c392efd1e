//! Sparse symmetric positive definite solvers for hfguide's harmonic fields.
//!
//! The planner assembles `A x = b` over the cells of its tree as a
//! [`SymCsr`] and solves it with one of the [`Solver`]s, chosen by name with
//! [`by_name`]:
//!
//! - `relaxation`: Gauss-Seidel sweeps, the paper's method ([`Relaxation`]);
//! - `sor`: successive over-relaxation ([`Relaxation::sor`]);
//! - `cholesky`: sparse direct `L L^T` via faer ([`Cholesky`]);
//! - `ldlt`: sparse direct `L D L^T` via faer ([`Cholesky::ldlt`]);
//! - `cg-jacobi`: Jacobi-preconditioned conjugate gradients ([`CgJacobi`]);
//! - `cg-ssor`: CG preconditioned by symmetric Gauss-Seidel ([`CgSsor`]);
//! - `cg-dic`: CG preconditioned by diagonal incomplete Cholesky, one
//!   matrix-vector product per step ([`CgDic`]);
//! - `cg-ic0`: CG preconditioned by incomplete Cholesky IC(0) ([`CgIc0`]);
//! - `cg-amg`: CG preconditioned by a smoothed-aggregation algebraic
//!   multigrid V-cycle ([`CgAmg`]).
//!
//! All of them measure accuracy with [`SymCsr::scaled_residual`],
//! `max_j |b_j - (A x)_j| / a_jj`, and iterative ones return `Ok` only after
//! a freshly computed residual meets the tolerance. [`Solver::describe`]
//! summarises what setup built (factor size, multigrid levels).
#![warn(missing_docs)]

mod amg;
mod cg;
mod cg_dic;
mod cg_ic0;
mod cg_ssor;
mod cholesky;
mod csr;
mod eisenstat;
mod pcg;
mod relaxation;
mod solver;

pub use amg::{AmgOptions, CgAmg, LevelStats, Smoother};
pub use cg::CgJacobi;
pub use cg_dic::CgDic;
pub use cg_ic0::CgIc0;
pub use cg_ssor::CgSsor;
pub use cholesky::{Cholesky, Factorization};
pub use csr::{MatrixError, SymCsr};
pub use relaxation::Relaxation;
pub use solver::{Offer, SolveError, SolveInfo, SolveParams, Solver, Watch};

/// The solver names accepted by [`by_name`], in the order to show users.
pub const SOLVER_NAMES: &[&str] = &[
    "relaxation",
    "sor",
    "cholesky",
    "ldlt",
    "cg-jacobi",
    "cg-ssor",
    "cg-dic",
    "cg-ic0",
    "cg-amg",
];

/// Construct by name; `None` for unknown names.
pub fn by_name(name: &str, params: SolveParams) -> Option<Box<dyn Solver>> {
    Some(match name {
        "relaxation" => Box::new(Relaxation::gauss_seidel(params)),
        "sor" => Box::new(Relaxation::sor(params)),
        "cholesky" => Box::new(Cholesky::new(params)),
        "ldlt" => Box::new(Cholesky::ldlt(params)),
        "cg-jacobi" => Box::new(CgJacobi::new(params)),
        "cg-ssor" => Box::new(CgSsor::new(params)),
        "cg-dic" => Box::new(CgDic::new(params)),
        "cg-ic0" => Box::new(CgIc0::new(params)),
        "cg-amg" => Box::new(CgAmg::new(params)),
        _ => return None,
    })
}
