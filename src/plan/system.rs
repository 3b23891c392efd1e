//! Assembly of the harmonic-function equations (eq. 4-6) as a sparse SPD system.
//!
//! With U_H = 0, eq. 4 and 6 read `H_j = (1 + T_j)/2 · Σ_i w_ij H_i / deg_j`. Fixed cells
//! (the goal cells G at U_L = -1, and cells with T_j = -1 at U_H = 0) leave the unknowns;
//! multiplying row j by `2 deg_j / (1 + T_j)` gives, for the free cells F,
//!
//! ```text
//! a_j H_j - Σ_{i∈F} w_ij H_i = -Σ_{i∈G} w_ij,      a_j = 2 deg_j / (1 + T_j)
//! ```
//!
//! a symmetric, diagonally dominant M-matrix (DESIGN.md). The scaled residual
//! `|r_j| / a_j` of this system is exactly the violation of eq. 6 at cell j.

use hfguide_solvers::{MatrixError, SymCsr};
use rayon::prelude::*;

use crate::plan::graph::CellGraph;
use crate::plan::rows::{row_chunks, split_entries, split_rows};

/// Rows per parallel job when the matrix's arrays are written.
const ROWS_PER_JOB: usize = 8192;

/// The low value U_L of the goal cells.
pub const LOW: f64 = -1.0;
/// The high value U_H of obstacle cells.
pub const HIGH: f64 = 0.0;

/// What lies beyond the faces of the unit cube.
///
/// The paper's eq. 4 averages over neighbour cells only, which leaves the cube's boundary
/// insulating (Neumann): a region without obstacles then has a constant field and no
/// descent. With [`Boundary::Obstacle`] (the default, as in Connolly's harmonic planners)
/// each boundary face of a cell counts as a neighbour fixed at U_H with the eq. 5 weight
/// of the cell's own size: configurations outside the cube are unreachable.
#[derive(Clone, Copy, Debug, PartialEq, Eq, Default, serde::Serialize, serde::Deserialize)]
#[serde(rename_all = "lowercase")]
pub enum Boundary {
    /// The cube's outside is an obstacle at U_H (Dirichlet).
    #[default]
    Obstacle,
    /// The cube's faces are insulating (eq. 4 literally; Neumann).
    Free,
}

impl Boundary {
    /// Weight of cell `j`'s faces fixed at U_H in its average: those on the cube's
    /// boundary (with [`Boundary::Obstacle`]) and those cut as walls.
    pub fn weight(self, graph: &CellGraph, j: usize) -> f64 {
        let walls = graph.wall_weight(j);
        match self {
            Boundary::Obstacle => graph.boundary_weight(j) + walls,
            Boundary::Free => walls,
        }
    }
}

/// How each cell enters the system.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub enum Role {
    /// An unknown.
    Free,
    /// Fixed at [`LOW`] (goal cell of HF1, channel cell of HF2).
    Low,
    /// Fixed at [`HIGH`] (transparency -1).
    High,
}

/// The roles of all cells for a field with the given low (goal) cells.
pub fn roles(transparency: &[f64], low: &[bool]) -> Vec<Role> {
    transparency
        .iter()
        .zip(low)
        .map(|(&t, &is_low)| {
            if is_low {
                Role::Low
            } else if t <= -1.0 {
                Role::High
            } else {
                Role::Free
            }
        })
        .collect()
}

/// The linear system over the free cells.
#[derive(Clone, Debug)]
pub struct System {
    /// The SPD matrix A.
    pub matrix: SymCsr,
    /// Right-hand side b.
    pub rhs: Vec<f64>,
    /// Cell id of each unknown.
    pub unknowns: Vec<u32>,
}

impl System {
    /// Assembles the system for `graph`, transparencies and cell roles: the unknowns are
    /// the free cells (fixed cells are eliminated into the right-hand side).
    pub fn assemble(
        graph: &CellGraph,
        transparency: &[f64],
        roles: &[Role],
        boundary: Boundary,
    ) -> Result<System, MatrixError> {
        System::assemble_with(graph, transparency, roles, boundary, false)
    }

    /// The same equations on a pattern that does not depend on which cells are low: every
    /// cell that is not opaque is an unknown, a low cell's row is the identity (`H_j = -1`)
    /// and its couplings to free cells are kept as explicit zeros (their contribution
    /// moves to the right-hand side). HF1 for any goal, HF2 for any channel and the
    /// Green's-function matrix then share one sparsity pattern (the Green's-function
    /// matrix is the case without low cells), so a direct solver's symbolic analysis is
    /// done once per tree.
    pub fn assemble_on_shared_pattern(
        graph: &CellGraph,
        transparency: &[f64],
        roles: &[Role],
        boundary: Boundary,
    ) -> Result<System, MatrixError> {
        System::assemble_with(graph, transparency, roles, boundary, true)
    }

    /// The shared-pattern system for `roles`, derived from `self`, the shared-pattern
    /// system of the same graph, transparencies and boundary without low cells (the
    /// Green's-function matrix): the rows of low cells become the identity, their
    /// couplings explicit zeros, and what they contributed moves to the right-hand side.
    /// The result equals [`System::assemble_on_shared_pattern`] for `roles` (tested), is
    /// made without walking the graph again, and shares `self`'s pattern
    /// ([`SymCsr::with_fixed`]). `None` when `self` has low cells or `roles` makes
    /// another set of cells unknown (an opaque cell low, a cell's opacity changed).
    pub fn with_low_cells(&self, roles: &[Role]) -> Option<System> {
        self.with_low_cells_over(roles, None)
            .map(|derived| derived.system)
    }

    /// [`System::with_low_cells`], written over `spare` when it is one derived from
    /// `self` before (for any low cells): only the rows near the low cells of either
    /// change ([`SymCsr::refix`]), so the matrix is not copied. The same system, to the
    /// bit. `spare` is dropped when `roles` gives no derived system. `spare` must come
    /// from this `self`: a system of another base with the same pattern (made from it by
    /// [`SymCsr::with_values`]) would keep that base's values away from the low cells.
    pub fn with_low_cells_over(
        &self,
        roles: &[Role],
        spare: Option<DerivedSystem>,
    ) -> Option<DerivedSystem> {
        let n = self.unknowns.len();
        if self.rhs.iter().any(|&b| b != 0.0) {
            return None;
        }
        let mut low = vec![false; n];
        for (k, &c) in self.unknowns.iter().enumerate() {
            match roles.get(c as usize) {
                Some(Role::Low) => low[k] = true,
                Some(Role::Free) => {}
                _ => return None,
            }
        }
        let unknown_count = roles.iter().filter(|&&r| r != Role::High).count();
        if unknown_count != n {
            return None;
        }
        let spare = spare.filter(|spare| {
            spare.system.matrix.shares_pattern_with(&self.matrix)
                && spare.system.unknowns == self.unknowns
        });
        let system = match spare {
            Some(mut spare) => {
                let system = &mut spare.system;
                system
                    .matrix
                    .refix(&mut system.rhs, &self.matrix, &spare.low, &low, LOW);
                spare.system
            }
            None => {
                let (matrix, rhs) = self.matrix.with_fixed(&low, LOW);
                System {
                    matrix,
                    rhs,
                    unknowns: self.unknowns.clone(),
                }
            }
        };
        Some(DerivedSystem { system, low })
    }

    /// Both forms: `keep_low` keeps the low cells as identity rows (shared pattern).
    fn assemble_with(
        graph: &CellGraph,
        transparency: &[f64],
        roles: &[Role],
        boundary: Boundary,
        keep_low: bool,
    ) -> Result<System, MatrixError> {
        let is_unknown = |r: Role| r == Role::Free || (keep_low && r == Role::Low);
        let mut index = vec![u32::MAX; graph.len()];
        let mut unknowns = Vec::new();
        for (j, &role) in roles.iter().enumerate() {
            if is_unknown(role) {
                index[j] = unknowns.len() as u32;
                unknowns.push(j as u32);
            }
        }
        let n = unknowns.len();
        // Row lengths (the unknown neighbours and the diagonal), then the rows in parallel
        // chunks, each chunk's entries a disjoint slice.
        let mut row_ptr = Vec::with_capacity(n + 1);
        row_ptr.push(0);
        let lengths: Vec<usize> = unknowns
            .par_iter()
            .map(|&j| {
                let (nb, _) = graph.neighbours(j as usize);
                1 + nb
                    .iter()
                    .filter(|&&i| is_unknown(roles[i as usize]))
                    .count()
            })
            .collect();
        for len in lengths {
            row_ptr.push(row_ptr.last().copied().unwrap_or(0) + len);
        }
        let nnz = row_ptr[n];
        let mut col_idx = vec![0usize; nnz];
        let mut values = vec![0.0; nnz];
        let mut rhs = vec![0.0; n];
        let chunks = row_chunks(n, ROWS_PER_JOB);
        let (cs, vs, bs) = (
            split_entries(&mut col_idx, &row_ptr, &chunks),
            split_entries(&mut values, &row_ptr, &chunks),
            split_rows(&mut rhs, &chunks),
        );
        let jobs = chunks.par_iter().zip(cs).zip(vs).zip(bs);
        jobs.for_each(|(((rows, c), v), b)| {
            let first = rows.start;
            let mut at = 0;
            for (k, bi) in b.iter_mut().enumerate() {
                let row = first + k;
                let j = unknowns[row] as usize;
                let (nb, w) = graph.neighbours(j);
                let own_low = roles[j] == Role::Low;
                let diagonal = if own_low {
                    *bi = LOW;
                    1.0
                } else {
                    let degree: f64 = w.iter().sum::<f64>() + boundary.weight(graph, j);
                    2.0 * degree / (1.0 + transparency[j])
                };
                let mut placed_diagonal = false;
                for (&i, &wij) in nb.iter().zip(w) {
                    let i = i as usize;
                    if !own_low && roles[i] == Role::Low {
                        *bi += wij * LOW;
                    }
                    if !is_unknown(roles[i]) {
                        continue; // eliminated: U_H = 0 adds nothing, U_L went to the rhs
                    }
                    let col = index[i] as usize;
                    if col > row && !placed_diagonal {
                        (c[at], v[at]) = (row, diagonal);
                        at += 1;
                        placed_diagonal = true;
                    }
                    let couples = !own_low && roles[i] == Role::Free;
                    (c[at], v[at]) = (col, if couples { -wij } else { 0.0 });
                    at += 1;
                }
                if !placed_diagonal {
                    (c[at], v[at]) = (row, diagonal);
                    at += 1;
                }
            }
        });
        let matrix = SymCsr::try_new(n, row_ptr, col_idx, values)?;
        Ok(System {
            matrix,
            rhs,
            unknowns,
        })
    }

    /// The field over all cells: the solution on the unknowns, fixed values elsewhere.
    pub fn field(&self, roles: &[Role], solution: &[f64]) -> Vec<f64> {
        let mut h: Vec<f64> = roles
            .iter()
            .map(|r| match r {
                Role::Low => LOW,
                _ => HIGH,
            })
            .collect();
        for (&j, &x) in self.unknowns.iter().zip(solution) {
            h[j as usize] = x;
        }
        h
    }
}

/// A system derived from a base without low cells ([`System::with_low_cells_over`]), and
/// which of the base's unknowns it fixes low: kept, it is the next derived system's
/// storage.
#[derive(Clone, Debug)]
pub struct DerivedSystem {
    system: System,
    /// Whether each unknown is fixed low.
    low: Vec<bool>,
}

impl DerivedSystem {
    /// The system (read-only: what it holds must stay what its low cells make of the base).
    pub fn system(&self) -> &System {
        &self.system
    }
}

/// Cells per rayon task in the checks over every cell of a field.
pub(crate) const CHECK_CHUNK: usize = 4096;

/// Largest violation of eq. 4-6 over the free cells, computed from the equations
/// themselves (not from the matrix), with the cell where it occurs: the first cell of the
/// largest violation, or the last cell whose violation is NaN. The cells are checked in
/// parallel chunks; the result does not depend on how many threads run them.
pub fn equation_residual(
    graph: &CellGraph,
    transparency: &[f64],
    roles: &[Role],
    boundary: Boundary,
    h: &[f64],
) -> (f64, Option<usize>) {
    let chunks: Vec<(f64, Option<usize>)> = (0..graph.len().div_ceil(CHECK_CHUNK))
        .into_par_iter()
        .map(|c| {
            let cells = c * CHECK_CHUNK..((c + 1) * CHECK_CHUNK).min(graph.len());
            cells.fold((0.0, None), |worst, j| {
                let v = equation_violation(graph, transparency, roles, boundary, h, j);
                worse_of(worst, (v, Some(j)))
            })
        })
        .collect();
    chunks.into_iter().fold((0.0, None), worse_of)
}

/// The violation of eq. 4-6 at cell `j`: `|h_j - expected|`, where a fixed cell expects its
/// fixed value and a free cell eq. 6 of its neighbours' values.
pub(crate) fn equation_violation(
    graph: &CellGraph,
    transparency: &[f64],
    roles: &[Role],
    boundary: Boundary,
    h: &[f64],
    j: usize,
) -> f64 {
    let expected = match roles[j] {
        Role::Low => LOW,
        Role::High => HIGH,
        Role::Free => {
            // Both sums in one pass over the neighbours, each in neighbour order from -0.0
            // as `Iterator::sum` adds.
            let (nb, w) = graph.neighbours(j);
            let (mut num, mut weights) = (-0.0, -0.0);
            for (&i, &wij) in nb.iter().zip(w) {
                num += wij * h[i as usize];
                weights += wij;
            }
            // Boundary faces are neighbours at U_H = 0: they add weight, not value.
            let den = weights + boundary.weight(graph, j);
            let u = num / den;
            0.5 * (u * (1.0 + transparency[j]) + (1.0 - transparency[j]) * HIGH)
        }
    };
    (h[j] - expected).abs()
}

/// Of two (violation, cell) results in cell order, the later when it is strictly larger
/// or NaN, else the earlier: a scan's rule for the first largest value (or the last NaN),
/// associative, so that chunks scanned apart combine in order to the scan's answer.
pub(crate) fn worse_of(
    earlier: (f64, Option<usize>),
    later: (f64, Option<usize>),
) -> (f64, Option<usize>) {
    if later.1.is_some() && (later.0 > earlier.0 || later.0.is_nan()) {
        later
    } else {
        earlier
    }
}
