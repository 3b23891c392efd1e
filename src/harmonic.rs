//! Harmonic functions HF1 and HF2 (paper section 3.2): solving, validating, and the
//! solution channel by steepest descent.
//!
//! A field is *valid* only when it satisfies eq. 4-6 at every cell (to
//! [`EQUATION_TOLERANCE`]) and steepest descent works on it: from the start cell (HF1), and
//! from every cell connected to the fixed low cells (HF2), each step reaches a neighbour
//! with a strictly lower value until a low cell is reached (DESIGN.md, "What solved
//! means"). A small residual alone is not enough: far from the goal the values are
//! exponentially small and a loosely solved field goes flat there.

use std::collections::VecDeque;
use std::fmt;

use hfguide_solvers::{MatrixError, SolveError, SolveInfo, Solver};

use crate::graph::CellGraph;
use crate::system::{equation_residual, roles, Boundary, Role, System};

/// Largest violation of eq. 4-6 accepted at any cell (absolute).
pub const EQUATION_TOLERANCE: f64 = 1e-9;

/// Which of the two harmonic functions.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub enum FieldKind {
    /// Goal cell fixed low; gives the channel.
    Hf1,
    /// Channel cells fixed low; leads to the channel from anywhere.
    Hf2,
}

impl fmt::Display for FieldKind {
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        f.write_str(match self {
            FieldKind::Hf1 => "HF1",
            FieldKind::Hf2 => "HF2",
        })
    }
}

/// A solved and validated field.
#[derive(Clone, Debug)]
pub struct Field {
    /// Value per cell.
    pub values: Vec<f64>,
    /// Role of each cell in the system.
    pub roles: Vec<Role>,
    /// What the solver reported.
    pub info: SolveInfo,
    /// Number of unknowns.
    pub unknowns: usize,
    /// Stored entries of the matrix.
    pub nnz: usize,
    /// Largest violation of eq. 4-6.
    pub equation_residual: f64,
}

/// Why a field could not be produced.
#[derive(Debug, thiserror::Error)]
pub enum HarmonicError {
    /// The assembled matrix was rejected (a bug, reported rather than hidden).
    #[error("{field}: the assembled matrix is malformed: {source}")]
    Matrix {
        /// Which field.
        field: FieldKind,
        /// Details.
        source: MatrixError,
    },
    /// The solver failed.
    #[error("{field}: solver failed: {source}")]
    Solve {
        /// Which field.
        field: FieldKind,
        /// Details.
        source: SolveError,
    },
    /// The solution violates eq. 4-6.
    #[error("{field} from solver {solver} violates eq. 4-6 at cell {cell} by {violation:e} (allowed {EQUATION_TOLERANCE:e}); try --solver cholesky or a smaller tolerance")]
    Equations {
        /// Which field.
        field: FieldKind,
        /// Solver name.
        solver: String,
        /// Cell with the largest violation.
        cell: usize,
        /// The violation.
        violation: f64,
    },
    /// Steepest descent stalls: the field is flat or has a false minimum.
    #[error("{field} from solver {solver} is not a valid harmonic field: descent stalls at cell {cell} (value {value:e}, lowest neighbour {lowest:e}); the values there are below what the solve resolved — try --solver cholesky or a smaller tolerance")]
    Flat {
        /// Which field.
        field: FieldKind,
        /// Solver name.
        solver: String,
        /// Where descent stalls.
        cell: usize,
        /// The cell's value.
        value: f64,
        /// Its lowest neighbour's value.
        lowest: f64,
    },
}

/// Solves the field with the given low cells and checks its equations.
pub fn solve(
    kind: FieldKind,
    graph: &CellGraph,
    transparency: &[f64],
    low: &[bool],
    boundary: Boundary,
    solver: &mut dyn Solver,
) -> Result<Field, HarmonicError> {
    let roles = roles(transparency, low);
    let system = System::assemble(graph, transparency, &roles, boundary).map_err(|source| {
        HarmonicError::Matrix {
            field: kind,
            source,
        }
    })?;
    let mut x = vec![0.0; system.unknowns.len()];
    let mut info = SolveInfo {
        iterations: 0,
        residual: 0.0,
        setup_s: 0.0,
        solve_s: 0.0,
        matvecs: 0.0,
    };
    if !system.unknowns.is_empty() {
        solver
            .setup(&system.matrix)
            .map_err(|source| HarmonicError::Solve {
                field: kind,
                source,
            })?;
        info = solver
            .solve(&system.matrix, &system.rhs, &mut x)
            .map_err(|source| HarmonicError::Solve {
                field: kind,
                source,
            })?;
    }
    let values = system.field(&roles, &x);
    let (violation, cell) = equation_residual(graph, transparency, &roles, boundary, &values);
    if violation > EQUATION_TOLERANCE || violation.is_nan() {
        return Err(HarmonicError::Equations {
            field: kind,
            solver: solver.name().to_string(),
            cell: cell.unwrap_or(0),
            violation,
        });
    }
    Ok(Field {
        values,
        roles,
        info,
        unknowns: system.unknowns.len(),
        nnz: system.matrix.nnz(),
        equation_residual: violation,
    })
}

/// Where descent stalls: the cell, its value, and its lowest neighbour's value.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct Stall {
    /// The cell.
    pub cell: usize,
    /// Its value.
    pub value: f64,
    /// The lowest value among its neighbours (+inf without neighbours).
    pub lowest: f64,
}

/// The neighbour of `cell` with the lowest value (ties to the lowest id).
pub fn lowest_neighbour(graph: &CellGraph, h: &[f64], cell: usize) -> Option<(usize, f64)> {
    let (nb, _) = graph.neighbours(cell);
    nb.iter()
        .map(|&i| (i as usize, h[i as usize]))
        .fold(None, |best, (i, v)| match best {
            Some((_, bv)) if bv <= v => best,
            _ => Some((i, v)),
        })
}

/// Steepest descent from `from` to a low cell, values strictly falling at every step.
pub fn descend(
    graph: &CellGraph,
    h: &[f64],
    roles: &[Role],
    from: usize,
) -> Result<Vec<u32>, Stall> {
    let mut path = vec![from as u32];
    let mut cell = from;
    while roles[cell] != Role::Low {
        match lowest_neighbour(graph, h, cell) {
            Some((next, v)) if v < h[cell] => {
                path.push(next as u32);
                cell = next;
            }
            other => {
                return Err(Stall {
                    cell,
                    value: h[cell],
                    lowest: other.map_or(f64::INFINITY, |(_, v)| v),
                })
            }
        }
    }
    Ok(path)
}

/// Every free cell connected to the low cells through free cells.
pub fn connected_to_low(graph: &CellGraph, roles: &[Role]) -> Vec<bool> {
    let mut seen: Vec<bool> = roles.iter().map(|r| *r == Role::Low).collect();
    let mut queue: VecDeque<usize> = (0..roles.len()).filter(|&j| seen[j]).collect();
    while let Some(j) = queue.pop_front() {
        for &i in graph.neighbours(j).0 {
            let i = i as usize;
            if !seen[i] && roles[i] == Role::Free {
                seen[i] = true;
                queue.push_back(i);
            }
        }
    }
    seen
}

/// Checks that steepest descent works from every free cell connected to the low cells:
/// each has a neighbour with a strictly lower value (then descent falls strictly and ends
/// in a low cell). Returns the first cell where it does not.
pub fn check_descent_everywhere(graph: &CellGraph, h: &[f64], roles: &[Role]) -> Result<(), Stall> {
    let connected = connected_to_low(graph, roles);
    for j in 0..roles.len() {
        if roles[j] != Role::Free || !connected[j] {
            continue;
        }
        let lowest = lowest_neighbour(graph, h, j).map_or(f64::INFINITY, |(_, v)| v);
        if !(lowest < h[j]) {
            return Err(Stall {
                cell: j,
                value: h[j],
                lowest,
            });
        }
    }
    Ok(())
}

/// Turns a stall into the error that names field, solver and cell.
pub fn flat(kind: FieldKind, solver: &str, stall: Stall) -> HarmonicError {
    HarmonicError::Flat {
        field: kind,
        solver: solver.to_string(),
        cell: stall.cell,
        value: stall.value,
        lowest: stall.lowest,
    }
}
