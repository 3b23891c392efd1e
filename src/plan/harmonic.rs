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
use std::sync::atomic::AtomicBool;
use std::time::Instant;

use hfguide_solvers::{MatrixError, SolveError, SolveInfo, Solver, SymCsr, Watch};
use rayon::prelude::*;

use crate::plan::graph::CellGraph;
use crate::plan::system::{
    equation_residual, equation_violation, roles, worse_of, Boundary, DerivedSystem, Role, System,
    CHECK_CHUNK, HIGH, LOW,
};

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

/// What a solve does with the exponentially small part of an iterative solution.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub enum SmallValues {
    /// Left as the solver left them: below `tolerance × max|x|` they are noise, which is
    /// harmless wherever descent does not need them.
    AsSolved,
    /// Resolved stage by stage (`resolve_decay`; direct solvers need no stages).
    Resolved,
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
    /// The goal cell is opaque (transparency -1): no field can be fixed there.
    #[error("HF1: the goal's cell {cell} is opaque (transparency -1)")]
    OpaqueGoal {
        /// The cell.
        cell: usize,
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

/// Solves the field with the given low cells and checks its equations. The system is
/// assembled on the shared pattern ([`System::assemble_on_shared_pattern`]), so a solver
/// that is set up again for the same tree reuses its symbolic analysis; or, given `base`
/// (the shared-pattern system without low cells of the same tree, e.g. [`Green::system`]),
/// derived from it by [`System::with_low_cells`] where that applies, which skips the
/// assembly's walk over the graph. `warm_start` (a field over all cells, e.g. the previous
/// one of the same system) is the initial guess of iterative solvers; when it meets the
/// solver's tolerance already it is taken as the solution, for any solver, without set-up
/// or solve (checking it costs one product with the matrix). `small` says whether the
/// iterative solvers' exponentially small values are resolved. When `stop` is set, the
/// solve ends at its next iteration with [`SolveError::Stopped`].
#[allow(clippy::too_many_arguments)]
pub fn solve(
    kind: FieldKind,
    graph: &CellGraph,
    transparency: &[f64],
    low: &[bool],
    boundary: Boundary,
    solver: &mut dyn Solver,
    warm_start: Option<&[f64]>,
    base: Option<&System>,
    small: SmallValues,
    stop: Option<&AtomicBool>,
) -> Result<Field, HarmonicError> {
    let (base, descent) = (base.map(FromBase::new), None);
    solve_checked(
        kind,
        graph,
        transparency,
        low,
        boundary,
        solver,
        warm_start,
        base,
        small,
        stop,
        descent,
    )
    .map(|(field, _)| field)
}

/// The system [`solve_checked`] derives its own from ([`System::with_low_cells_over`]).
pub struct FromBase<'a> {
    /// The shared-pattern system without low cells of the same tree ([`Green::system`]).
    pub base: &'a System,
    /// A system derived from `base` before, if any, written over for this solve and
    /// left here for the next: the matrix is then not copied.
    pub spare: Option<&'a mut Option<DerivedSystem>>,
}

impl<'a> FromBase<'a> {
    /// `base`, each solve deriving a new system from it.
    pub fn new(base: &'a System) -> Self {
        Self { base, spare: None }
    }
}

/// The cells from which steepest descent must work on a field, given its roles (those
/// connected to the low cells, say): [`solve_checked`] checks them in the pass that checks
/// the equations.
pub type DescentCells<'a> = &'a dyn Fn(&[Role]) -> Vec<bool>;

/// [`solve`], and, given `descent`, the check of [`check_descent_where`] on the cells it
/// names, in the same pass over the cells as the equations' check: the first stall in
/// cell order comes back beside the field, which satisfies its equations (an error
/// otherwise, as from [`solve`]), so that a caller can keep it as the next initial guess.
/// `base` as for [`solve`], with its spare system ([`FromBase::spare`]), if any, as the
/// storage of the derived one.
#[allow(clippy::too_many_arguments)]
pub fn solve_checked(
    kind: FieldKind,
    graph: &CellGraph,
    transparency: &[f64],
    low: &[bool],
    boundary: Boundary,
    solver: &mut dyn Solver,
    warm_start: Option<&[f64]>,
    base: Option<FromBase>,
    small: SmallValues,
    stop: Option<&AtomicBool>,
    descent: Option<DescentCells>,
) -> Result<(Field, Option<Stall>), HarmonicError> {
    let roles = roles(transparency, low);
    let (base, mut spare) = match base {
        Some(FromBase { base, spare }) => (Some(base), spare),
        None => (None, None),
    };
    let derived = base.and_then(|base| {
        base.with_low_cells_over(&roles, spare.as_deref_mut().and_then(Option::take))
    });
    let assembled;
    let system = match &derived {
        Some(derived) => derived.system(),
        None => {
            assembled = System::assemble_on_shared_pattern(graph, transparency, &roles, boundary)
                .map_err(|source| HarmonicError::Matrix {
                field: kind,
                source,
            })?;
            &assembled
        }
    };
    let solved = solve_system(
        kind,
        graph,
        transparency,
        roles,
        boundary,
        system,
        solver,
        warm_start,
        small,
        stop,
        descent,
    );
    if let (Some(spare), Some(derived)) = (spare, derived) {
        *spare = Some(derived);
    }
    solved
}

/// The part of [`solve_checked`] after its system is made.
#[allow(clippy::too_many_arguments)]
fn solve_system(
    kind: FieldKind,
    graph: &CellGraph,
    transparency: &[f64],
    roles: Vec<Role>,
    boundary: Boundary,
    system: &System,
    solver: &mut dyn Solver,
    warm_start: Option<&[f64]>,
    small: SmallValues,
    stop: Option<&AtomicBool>,
    descent: Option<DescentCells>,
) -> Result<(Field, Option<Stall>), HarmonicError> {
    let mut x: Vec<f64> = system
        .unknowns
        .iter()
        .map(|&c| match roles[c as usize] {
            Role::Low => LOW,
            _ => warm_start.map_or(0.0, |h| h[c as usize]),
        })
        .collect();
    let prepare = match warm_start {
        Some(_) => Prepare::SetupUnlessSolved,
        None => Prepare::Setup,
    };
    let mut watch = stop.map(|stop| Watch {
        stop: Some(stop),
        ..Watch::default()
    });
    let info = run_solver(
        kind,
        &system.matrix,
        &system.rhs,
        solver,
        &mut x,
        prepare,
        small,
        watch.as_mut(),
    )?;
    let connected = descent.map(|cells| cells(&roles));
    finish(
        kind,
        graph,
        transparency,
        roles,
        boundary,
        system,
        &x,
        info,
        solver.name(),
        connected.as_deref(),
    )
}

/// What [`run_solver`] does before its solve.
#[derive(Clone, Copy, Debug, PartialEq)]
enum Prepare {
    /// Nothing: the solver is set up for this matrix.
    Nothing,
    /// Sets the solver up for it.
    Setup,
    /// Sets it up, unless the initial guess meets the solver's tolerance already (the last
    /// solution of the same system, say): then that is the solution, and neither set-up
    /// nor solve runs.
    SetupUnlessSolved,
}

/// Runs `solver` on `a x = b` from the guess in `x` (prepared as `prepare` says), its
/// small values resolved as `small` says, mapping errors to `kind`; `watch` is offered
/// iterates of the solve and may stop it ([`Solver::solve_watched`]).
#[allow(clippy::too_many_arguments)]
fn run_solver(
    kind: FieldKind,
    a: &SymCsr,
    b: &[f64],
    solver: &mut dyn Solver,
    x: &mut [f64],
    prepare: Prepare,
    small: SmallValues,
    mut watch: Option<&mut Watch>,
) -> Result<SolveInfo, HarmonicError> {
    if a.n() == 0 {
        return Ok(SolveInfo {
            iterations: 0,
            residual: 0.0,
            setup_s: 0.0,
            solve_s: 0.0,
            matvecs: 0.0,
        });
    }
    let err = |source| HarmonicError::Solve {
        field: kind,
        source,
    };
    let start = Instant::now();
    let guess = match prepare {
        Prepare::SetupUnlessSolved => Some(a.scaled_residual(b, x)),
        Prepare::Nothing | Prepare::Setup => None,
    };
    let mut info = match guess {
        Some(residual) if residual <= solver.params().tolerance => SolveInfo {
            iterations: 0,
            residual,
            setup_s: 0.0,
            solve_s: start.elapsed().as_secs_f64(),
            matvecs: 1.0,
        },
        _ => {
            if prepare != Prepare::Nothing {
                solver.setup(a).map_err(err)?;
            }
            match &mut watch {
                Some(watch) => solver.solve_watched(a, b, x, watch),
                None => solver.solve(a, b, x),
            }
            .map_err(err)?
        }
    };
    // A stop that came after the solve's last iteration: its solution is not wanted either.
    if watch.is_some_and(|w| w.stopped()) {
        return Err(err(SolveError::Stopped {
            solver: solver.name().to_string(),
            iterations: info.iterations,
        }));
    }
    if small == SmallValues::Resolved && !solver.is_direct() {
        resolve_decay(a, b, x, solver, &mut info).map_err(err)?;
    }
    Ok(info)
}

/// Ratio of the largest value of one stage of [`resolve_decay`] to the largest value of
/// the stage before: the values a stage fixes are at least this fraction of its largest,
/// which a solve to the tolerance resolves to many digits.
const DECAY_STAGE: f64 = 1e-6;

/// Values below this multiple of the tolerance times the largest value of their stage are
/// not resolved by the stage's solve (its residual, and so its error, is absolute).
const RESOLVED: f64 = 1e3;

/// Most stages of [`resolve_decay`]: 48 stages of 10^-6 span more than f64's range.
const MAX_DECAY_STAGES: usize = 48;

/// Re-solves the exponentially small part of an iterative solver's solution until every
/// value is resolved.
///
/// Iterative solvers stop at an absolute residual, so values far below
/// `tolerance × max|x|` are noise (direct ones do not need this: [`Solver::is_direct`]).
/// The planner's matrices are M-matrices whose solutions decay away from their sources,
/// and the small values are what steepest descent follows far from the goal. So,
/// while some unknown is below what its stage resolved: the unknowns under
/// [`DECAY_STAGE`] of the stage's largest value are solved again on their own (the
/// principal submatrix, every larger unknown held at its value, right-hand side scaled to
/// order one), with a fresh solver of the same kind and parameters. The larger unknowns
/// keep their values: what the small ones contribute to their equations is below their own
/// resolution. Unknowns of a small region that touches no larger nonzero unknown and no
/// nonzero right-hand side are exactly zero and are set so. Adds each stage's iterations,
/// seconds and matrix-vector products (scaled by its share of the entries) to `info`, and
/// recomputes `info.residual` when a stage ran.
fn resolve_decay(
    a: &SymCsr,
    b: &[f64],
    x: &mut [f64],
    solver: &dyn Solver,
    info: &mut SolveInfo,
) -> Result<(), SolveError> {
    let n = a.n();
    let tolerance = solver.params().tolerance;
    let (row_ptr, col_idx) = (a.row_ptr(), a.col_idx());
    let mut active: Vec<usize> = (0..n).collect();
    let mut ran = false;
    for _ in 0..MAX_DECAY_STAGES {
        let scale = active.iter().map(|&i| x[i].abs()).fold(0.0, f64::max);
        if !(scale > 0.0 && scale.is_finite()) {
            break;
        }
        let resolved = RESOLVED * tolerance * scale;
        if active.iter().all(|&i| x[i].abs() >= resolved) {
            break;
        }
        let floor = DECAY_STAGE * scale;
        let mut small = vec![false; n];
        for &i in &active {
            small[i] = x[i].abs() < floor;
        }
        // The small unknowns reached from a source: a nonzero right-hand side or a larger
        // nonzero neighbour.
        let mut reached = vec![false; n];
        let mut queue: VecDeque<usize> = active
            .iter()
            .copied()
            .filter(|&i| {
                small[i]
                    && (b[i] != 0.0
                        || col_idx[row_ptr[i]..row_ptr[i + 1]]
                            .iter()
                            .any(|&j| !small[j] && x[j] != 0.0))
            })
            .collect();
        for &i in &queue {
            reached[i] = true;
        }
        while let Some(i) = queue.pop_front() {
            for &j in &col_idx[row_ptr[i]..row_ptr[i + 1]] {
                if small[j] && !reached[j] {
                    reached[j] = true;
                    queue.push_back(j);
                }
            }
        }
        let rows: Vec<usize> = active.iter().copied().filter(|&i| reached[i]).collect();
        if !rows.iter().any(|&i| x[i].abs() < resolved) {
            break;
        }
        for &i in &active {
            if small[i] && !reached[i] {
                x[i] = 0.0;
            }
        }
        let (sub, coupling) = a.principal(&rows, x);
        let rhs: Vec<f64> = rows
            .iter()
            .zip(&coupling)
            .map(|(&i, &c)| (b[i] - c) / floor)
            .collect();
        let mut y: Vec<f64> = rows.iter().map(|&i| x[i] / floor).collect();
        let mut stage = hfguide_solvers::by_name(solver.name(), solver.params().clone())
            .ok_or_else(|| SolveError::InvalidParameter {
                solver: solver.name().to_string(),
                detail: "no solver of this name for the small values".to_string(),
            })?;
        stage.setup(&sub)?;
        let done = stage.solve(&sub, &rhs, &mut y)?;
        info.iterations += done.iterations;
        info.solve_s += done.setup_s + done.solve_s;
        info.matvecs += done.matvecs * sub.nnz() as f64 / a.nnz() as f64;
        for (&i, &v) in rows.iter().zip(&y) {
            x[i] = v * floor;
        }
        ran = true;
        active = rows;
    }
    if ran {
        info.residual = a.scaled_residual(b, x);
    }
    Ok(())
}

/// Builds the field from a solution and checks eq. 4-6 at every cell, and, given
/// `descent`, descent from the cells it marks (its first stall comes back beside the
/// field).
#[allow(clippy::too_many_arguments)]
fn finish(
    kind: FieldKind,
    graph: &CellGraph,
    transparency: &[f64],
    roles: Vec<Role>,
    boundary: Boundary,
    system: &System,
    x: &[f64],
    info: SolveInfo,
    solver: &str,
    descent: Option<&[bool]>,
) -> Result<(Field, Option<Stall>), HarmonicError> {
    let values = system.field(&roles, x);
    let ((violation, cell), stall) = match descent {
        Some(connected) => {
            check_equations_and_descent(graph, transparency, &roles, boundary, &values, connected)
        }
        None => (
            equation_residual(graph, transparency, &roles, boundary, &values),
            None,
        ),
    };
    if violation > EQUATION_TOLERANCE || violation.is_nan() {
        return Err(HarmonicError::Equations {
            field: kind,
            solver: solver.to_string(),
            cell: cell.unwrap_or(0),
            violation,
        });
    }
    let field = Field {
        values,
        roles,
        info,
        unknowns: system.unknowns.len(),
        nnz: system.matrix.nnz(),
        equation_residual: violation,
    };
    Ok((field, stall))
}

/// The scaled residuals, as multiples of the square root of the tolerance, at which
/// [`Green::hf1`] offers approximate HF1s: half way in digits, and a little past. Steepest
/// descent from the start on them usually takes the channel of the solved HF1, more often
/// the later the offer: on `window_6d_130k`, in 24 of the 28 replans to random goals that
/// were offered one at 1, 27 of 29 at 0.1 (and 4 of 7 replans of another set at 10 to
/// 1000). So work that needs the channel can start at the first offer and start again
/// when the second (or the solved HF1) takes another channel; an earlier first offer is
/// wrong too often to pay for the set-up that starting again costs.
pub const EARLY_FRACTIONS: [f64; 2] = [1.0, 0.1];

/// What [`Green::hf1`] offers an approximate HF1 to: its values over all cells and their
/// roles.
pub type EarlyHf1<'a> = &'a mut dyn FnMut(&[f64], &[Role]);

/// HF1 for any goal from one set-up, by the Green's-function identity (DESIGN.md): with
/// `A` the matrix over every non-opaque cell (none fixed low), solve `A y = a_g e_g`; then
/// `H = -y / y_g` satisfies every equation of the HF1 system with goal cell g (`y_g > 0`
/// because the inverse of an irreducible M-matrix is positive). The right-hand side is
/// scaled by `a_g` so that `y_g >= 1` and the solver's residual bounds HF1's.
#[derive(Clone, Debug)]
pub struct Green {
    system: System,
    index: Vec<u32>,
}

impl Green {
    /// The shared-pattern system without low cells (the Green's-function matrix).
    pub fn system(&self) -> &System {
        &self.system
    }

    /// Assembles the Green's-function matrix and sets `solver` up on it (the expensive,
    /// goal-independent part). Returns the set-up seconds.
    pub fn new(
        graph: &CellGraph,
        transparency: &[f64],
        boundary: Boundary,
        solver: &mut dyn Solver,
    ) -> Result<(Green, f64), HarmonicError> {
        let no_goal = vec![false; graph.len()];
        let roles = roles(transparency, &no_goal);
        let system = System::assemble_on_shared_pattern(graph, transparency, &roles, boundary)
            .map_err(|source| HarmonicError::Matrix {
                field: FieldKind::Hf1,
                source,
            })?;
        let mut index = vec![u32::MAX; graph.len()];
        for (k, &c) in system.unknowns.iter().enumerate() {
            index[c as usize] = k as u32;
        }
        let mut setup_s = 0.0;
        if !system.unknowns.is_empty() {
            setup_s = solver
                .setup(&system.matrix)
                .map_err(|source| HarmonicError::Solve {
                    field: FieldKind::Hf1,
                    source,
                })?;
        }
        Ok((Green { system, index }, setup_s))
    }

    /// HF1 with goal cell `goal` (one solve with the set-up of [`Green::new`]; `small` as
    /// for [`solve`]). `early` is offered approximate HF1s on the way (their values over
    /// all cells and their roles), once the solve's estimate of its scaled residual is at
    /// most each of [`EARLY_FRACTIONS`] times the square root of the tolerance. Only
    /// iterative solvers offer them.
    #[allow(clippy::too_many_arguments)]
    pub fn hf1(
        &self,
        graph: &CellGraph,
        transparency: &[f64],
        boundary: Boundary,
        goal: usize,
        solver: &mut dyn Solver,
        warm_start: Option<&[f64]>,
        small: SmallValues,
        early: Option<EarlyHf1>,
    ) -> Result<Field, HarmonicError> {
        let kind = FieldKind::Hf1;
        let g = self.index[goal];
        if g == u32::MAX {
            return Err(HarmonicError::OpaqueGoal { cell: goal });
        }
        let g = g as usize;
        let a = &self.system.matrix;
        let diagonal = a.diag_entry(g);
        let mut b = vec![0.0; a.n()];
        b[g] = diagonal;
        let mut y = vec![0.0; a.n()];
        if let Some(h) = warm_start {
            self.warm_start(graph, goal, h, &mut y);
        }
        let mut low = vec![false; graph.len()];
        low[goal] = true;
        let roles = roles(transparency, &low);
        let mut info = match early {
            Some(early) => {
                let root = solver.params().tolerance.sqrt();
                let mut offered = 0;
                let mut offer = |y: &[f64]| {
                    let yg = y[g];
                    if yg > 0.0 && yg.is_finite() {
                        let x: Vec<f64> = y.iter().map(|&v| -v / yg).collect();
                        let mut values = self.system.field(&roles, &x);
                        values[goal] = LOW;
                        early(&values, &roles);
                    }
                    offered += 1;
                    EARLY_FRACTIONS.get(offered).map(|f| f * root)
                };
                let mut watch = Watch {
                    at: EARLY_FRACTIONS[0] * root,
                    offer: Some(&mut offer),
                    stop: None,
                };
                run_solver(
                    kind,
                    a,
                    &b,
                    solver,
                    &mut y,
                    Prepare::Nothing,
                    small,
                    Some(&mut watch),
                )
            }
            None => run_solver(kind, a, &b, solver, &mut y, Prepare::Nothing, small, None),
        }?;
        let yg = y[g];
        if !(yg > 0.0) || !yg.is_finite() {
            return Err(HarmonicError::Solve {
                field: kind,
                source: hfguide_solvers::SolveError::NotPositiveDefinite {
                    solver: solver.name().to_string(),
                    detail: format!("Green's function at the goal cell is {yg}, not positive"),
                },
            });
        }
        let x: Vec<f64> = y.iter().map(|&v| -v / yg).collect();
        info.residual /= yg;
        let (mut field, _) = finish(
            kind,
            graph,
            transparency,
            roles,
            boundary,
            &self.system,
            &x,
            info,
            solver.name(),
            None,
        )?;
        field.values[goal] = LOW;
        Ok(field)
    }
}

impl Green {
    /// The initial guess of the Green's function `y` from an HF1 field `h` of about the
    /// right shape (the previous round's, carried to the children of split cells): HF1
    /// is `H = -y / y_g`, and `y_g` follows from the goal's own row,
    /// `a_g y_g - Σ w_gi y_i = a_g`. Left at zero when that gives no positive `y_g`.
    fn warm_start(&self, graph: &CellGraph, goal: usize, h: &[f64], y: &mut [f64]) {
        let diagonal = self.system.matrix.diag_entry(self.index[goal] as usize);
        let (nb, w) = graph.neighbours(goal);
        let pull: f64 = nb
            .iter()
            .zip(w)
            .filter(|(&i, _)| self.index[i as usize] != u32::MAX)
            .map(|(&i, &wi)| wi * h[i as usize].clamp(LOW, HIGH))
            .sum();
        let yg = diagonal / (diagonal + pull);
        if !(yg.is_finite() && yg > 0.0) {
            return;
        }
        for (yk, &c) in y.iter_mut().zip(&self.system.unknowns) {
            *yk = -h[c as usize].clamp(LOW, HIGH) * yg;
        }
    }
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
    lowest_of(h, graph.neighbours(cell).0)
}

/// The cell of `cells` (sorted by id) with the lowest value of `h`, ties to the first; a
/// NaN value is never the lowest.
pub fn lowest_of(h: &[f64], cells: &[u32]) -> Option<(usize, f64)> {
    cells
        .iter()
        .map(|&i| (i as usize, h[i as usize]))
        .fold(None, |best, (i, v)| match best {
            Some((_, bv)) if bv <= v || v.is_nan() => best,
            None if v.is_nan() => None,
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

/// The connected parts of the cell graph without its opaque cells (`T <= -1`), which
/// the fields' roles do not change: a free cell is connected to the low cells
/// ([`connected_to_low`]) exactly when its part holds a low cell. Computed once per graph
/// and transparencies, it answers that for every field on them without a search.
#[derive(Clone, Debug)]
pub struct Parts {
    /// Per cell, its part; `u32::MAX` for opaque cells.
    part: Vec<u32>,
    count: usize,
}

impl Parts {
    /// The parts of `graph` without the cells whose `transparency` is `<= -1`.
    pub fn of(graph: &CellGraph, transparency: &[f64]) -> Parts {
        let mut part = vec![u32::MAX; graph.len()];
        let mut count = 0;
        let mut stack = Vec::new();
        for first in 0..graph.len() {
            if part[first] != u32::MAX || transparency[first] <= -1.0 {
                continue;
            }
            part[first] = count as u32;
            stack.push(first);
            while let Some(j) = stack.pop() {
                for &i in graph.neighbours(j).0 {
                    let i = i as usize;
                    if part[i] == u32::MAX && transparency[i] > -1.0 {
                        part[i] = count as u32;
                        stack.push(i);
                    }
                }
            }
            count += 1;
        }
        Parts { part, count }
    }

    /// [`connected_to_low`] for `roles` on the graph and transparencies of these parts;
    /// `None` when a low cell is opaque (no part holds it: search instead).
    pub fn connected_to_low(&self, roles: &[Role]) -> Option<Vec<bool>> {
        let mut has_low = vec![false; self.count];
        for (&p, r) in self.part.iter().zip(roles) {
            if *r == Role::Low {
                *has_low.get_mut(p as usize)? = true;
            }
        }
        Some(
            self.part
                .iter()
                .zip(roles)
                .map(|(&p, r)| match r {
                    Role::Low => true,
                    Role::Free => has_low[p as usize],
                    Role::High => false,
                })
                .collect(),
        )
    }
}

/// Checks that steepest descent works from every free cell connected to the low cells:
/// each has a neighbour with a strictly lower value (then descent falls strictly and ends
/// in a low cell). Returns the first cell where it does not (the cells are checked in
/// parallel chunks; the first in cell order is reported, however many threads run).
pub fn check_descent_everywhere(graph: &CellGraph, h: &[f64], roles: &[Role]) -> Result<(), Stall> {
    check_descent_where(graph, h, roles, &connected_to_low(graph, roles))
}

/// [`check_descent_everywhere`] with the cells connected to the low cells given.
pub fn check_descent_where(
    graph: &CellGraph,
    h: &[f64],
    roles: &[Role],
    connected: &[bool],
) -> Result<(), Stall> {
    let stall = (0..roles.len())
        .into_par_iter()
        .with_min_len(CHECK_CHUNK)
        .find_map_first(|j| {
            if roles[j] != Role::Free || !connected[j] {
                return None;
            }
            // Any strictly lower neighbour will do (a NaN value has none, and a NaN
            // neighbour is never lower); the lowest is needed only for the report.
            if graph.neighbours(j).0.iter().any(|&i| h[i as usize] < h[j]) {
                return None;
            }
            let lowest = lowest_neighbour(graph, h, j).map_or(f64::INFINITY, |(_, v)| v);
            Some(Stall {
                cell: j,
                value: h[j],
                lowest,
            })
        });
    match stall {
        Some(stall) => Err(stall),
        None => Ok(()),
    }
}

/// [`equation_residual`] and [`check_descent_where`] in one pass over the cells, which
/// reads each cell's neighbours once for both: the largest violation of eq. 4-6 with its
/// cell, and the first stall in cell order among the free cells `connected` marks. The
/// same answers as the two checks, however many threads run the chunks.
pub fn check_equations_and_descent(
    graph: &CellGraph,
    transparency: &[f64],
    roles: &[Role],
    boundary: Boundary,
    h: &[f64],
    connected: &[bool],
) -> ((f64, Option<usize>), Option<Stall>) {
    // Per chunk: its largest violation with its cell, and its first stall.
    type Chunk = ((f64, Option<usize>), Option<usize>);
    let chunks: Vec<Chunk> = (0..graph.len().div_ceil(CHECK_CHUNK))
        .into_par_iter()
        .map(|c| {
            let cells = c * CHECK_CHUNK..((c + 1) * CHECK_CHUNK).min(graph.len());
            cells.fold(((0.0, None), None), |(worst, stall), j| {
                let v = equation_violation(graph, transparency, roles, boundary, h, j);
                let stalls = stall.is_none()
                    && roles[j] == Role::Free
                    && connected[j]
                    && !graph.neighbours(j).0.iter().any(|&i| h[i as usize] < h[j]);
                (
                    worse_of(worst, (v, Some(j))),
                    if stalls { Some(j) } else { stall },
                )
            })
        })
        .collect();
    let (worst, stall) = chunks
        .into_iter()
        .fold(((0.0, None), None), |(worst, stall), (w, s)| {
            (worse_of(worst, w), stall.or(s))
        });
    let stall = stall.map(|j| Stall {
        cell: j,
        value: h[j],
        lowest: lowest_neighbour(graph, h, j).map_or(f64::INFINITY, |(_, v)| v),
    });
    (worst, stall)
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

#[cfg(test)]
mod tests {
    use super::*;
    use hfguide_solvers::SolveParams;

    /// A ladder of `n` rungs (2n unknowns, each leaking to a fixed neighbour at 0), the
    /// source at one end: its solution decays by about 0.3 per rung.
    fn ladder(n: usize) -> (SymCsr, Vec<f64>) {
        let id = |r: usize, s: usize| 2 * r + s;
        let mut rows: Vec<Vec<(usize, f64)>> = vec![Vec::new(); 2 * n];
        for r in 0..n {
            for s in 0..2 {
                let i = id(r, s);
                let mut links = vec![id(r, 1 - s)];
                if r > 0 {
                    links.push(id(r - 1, s));
                }
                if r + 1 < n {
                    links.push(id(r + 1, s));
                }
                rows[i].push((i, 4.0));
                rows[i].extend(links.into_iter().map(|j| (j, -1.0)));
                rows[i].sort_by_key(|e| e.0);
            }
        }
        let mut row_ptr = vec![0];
        let (mut col, mut val) = (Vec::new(), Vec::new());
        for row in rows {
            for (j, v) in row {
                col.push(j);
                val.push(v);
            }
            row_ptr.push(col.len());
        }
        let a = SymCsr::try_new(2 * n, row_ptr, col, val).unwrap();
        let mut b = vec![0.0; 2 * n];
        b[0] = 1.0;
        (a, b)
    }

    #[test]
    fn iterative_solves_resolve_values_far_below_their_tolerance() {
        let (a, b) = ladder(60);
        let params = SolveParams::default();
        let mut direct = hfguide_solvers::by_name("cholesky", params.clone()).unwrap();
        let mut exact = vec![0.0; a.n()];
        direct.setup(&a).unwrap();
        direct.solve(&a, &b, &mut exact).unwrap();
        let smallest = exact.iter().copied().fold(f64::INFINITY, f64::min);
        assert!(
            smallest > 0.0 && smallest < 1e-25,
            "smallest value {smallest:e}"
        );
        for name in ["cg-jacobi", "cg-dic", "cg-amg"] {
            let mut solver = hfguide_solvers::by_name(name, params.clone()).unwrap();
            // Alone, the solve leaves the far end at noise.
            let mut plain = vec![0.0; a.n()];
            solver.setup(&a).unwrap();
            solver.solve(&a, &b, &mut plain).unwrap();
            let worst = |x: &[f64]| {
                x.iter()
                    .zip(&exact)
                    .map(|(v, e)| ((v - e) / e).abs())
                    .fold(0.0, f64::max)
            };
            assert!(worst(&plain) > 1e-2, "{name}: the test needs no stages");
            let mut x = vec![0.0; a.n()];
            let info = run_solver(
                FieldKind::Hf1,
                &a,
                &b,
                solver.as_mut(),
                &mut x,
                Prepare::Setup,
                SmallValues::Resolved,
                None,
            )
            .unwrap();
            assert!(worst(&x) < 1e-6, "{name}: relative error {:e}", worst(&x));
            assert!(info.residual <= params.tolerance, "{name}: {info:?}");
        }
    }

    /// The cell graph of a 2-d tree split evenly to level 7: 16,384 cells, four chunks of
    /// the parallel checks.
    fn even_grid() -> CellGraph {
        use crate::plan::sampling::Sequence;
        use crate::plan::tree::Tree;
        let seq = Sequence::new(2, 7, None);
        let mut tree = Tree::new(2, 7);
        while tree.leaf_count() < 1 << 14 {
            for v in tree.leaf_nodes().to_vec() {
                tree.split(v, &seq, &[]);
            }
            tree.renumber();
        }
        CellGraph::build(&tree)
    }

    #[test]
    fn the_parallel_equation_check_reports_what_a_scan_in_cell_order_reports() {
        use crate::plan::system::equation_violation;
        let graph = even_grid();
        let n = graph.len();
        assert!(n > 3 * CHECK_CHUNK);
        let t = vec![1.0; n];
        let mut roles = vec![Role::Free; n];
        roles[0] = Role::Low;
        roles[n - 1] = Role::High;
        let boundary = Boundary::Obstacle;
        let scan = |h: &[f64]| {
            let mut worst = (0.0, None);
            for j in 0..n {
                let v = equation_violation(&graph, &t, &roles, boundary, h, j);
                if v > worst.0 || v.is_nan() {
                    worst = (v, Some(j));
                }
            }
            worst
        };
        // Equal spikes in three chunks, each violating eq. 6 by exactly 1 (its neighbours
        // by less): the first is reported.
        let mut h = vec![0.0; n];
        h[0] = LOW;
        h[n - 1] = HIGH;
        let spikes = [
            CHECK_CHUNK + 100,
            2 * CHECK_CHUNK + 200,
            3 * CHECK_CHUNK + 300,
        ];
        for j in spikes {
            h[j] = 1.0;
        }
        assert_eq!(scan(&h), (1.0, Some(spikes[0])));
        assert_eq!(
            equation_residual(&graph, &t, &roles, boundary, &h),
            scan(&h)
        );
        // The largest violation in a later chunk only: that cell.
        h[3 * CHECK_CHUNK + 5] = 10.0;
        let worst = scan(&h);
        assert_eq!(worst.1, Some(3 * CHECK_CHUNK + 5));
        assert_eq!(equation_residual(&graph, &t, &roles, boundary, &h), worst);
        // NaN in two chunks: the last.
        h[CHECK_CHUNK + 1] = f64::NAN;
        h[2 * CHECK_CHUNK + 9] = f64::NAN;
        let (v, cell) = equation_residual(&graph, &t, &roles, boundary, &h);
        assert!(v.is_nan());
        assert_eq!(cell, scan(&h).1);
    }

    #[test]
    fn the_parallel_descent_check_reports_the_first_stall_in_cell_order() {
        let graph = even_grid();
        let n = graph.len();
        let mut roles = vec![Role::Free; n];
        roles[0] = Role::Low;
        // Falls towards cell 0 along the tree's order: every free cell has a lower
        // neighbour, but at the pits made below.
        let mut h: Vec<f64> = (0..n).map(|j| -1.0 + j as f64 / n as f64).collect();
        h[0] = LOW;
        assert_eq!(check_descent_everywhere(&graph, &h, &roles), Ok(()));
        // Pits (cells below all their neighbours) in the last chunks and in the second:
        // the second's is reported.
        for j in [3 * CHECK_CHUNK + 11, 2 * CHECK_CHUNK + 3, CHECK_CHUNK + 7] {
            h[j] = -2.0;
        }
        // The first free cell in cell order whose lowest neighbour is not lower.
        let first = |h: &[f64]| {
            (0..n)
                .find(|&j| {
                    roles[j] == Role::Free
                        && !(lowest_neighbour(&graph, h, j).map_or(f64::INFINITY, |(_, v)| v)
                            < h[j])
                })
                .unwrap()
        };
        let stall = check_descent_everywhere(&graph, &h, &roles).unwrap_err();
        assert_eq!(stall.cell, first(&h));
        assert!((CHECK_CHUNK..2 * CHECK_CHUNK).contains(&stall.cell));
        // A NaN value has no lower neighbour, and a NaN neighbour is never the lower one.
        h[5] = f64::NAN;
        let stall = check_descent_everywhere(&graph, &h, &roles).unwrap_err();
        assert_eq!(stall.cell, first(&h));
        assert!(stall.cell <= 5);
        let lowest = lowest_neighbour(&graph, &h, stall.cell).map_or(f64::INFINITY, |(_, v)| v);
        assert_eq!(stall.lowest, lowest);
    }

    #[test]
    fn the_fused_equation_and_descent_check_reports_what_the_two_checks_report() {
        let graph = even_grid();
        let n = graph.len();
        let t = vec![1.0; n];
        let mut roles = vec![Role::Free; n];
        roles[0] = Role::Low;
        roles[n - 1] = Role::High;
        let boundary = Boundary::Obstacle;
        // Descent is asked for from all but the cells of the second chunk.
        let connected: Vec<bool> = (0..n)
            .map(|j| !(CHECK_CHUNK..2 * CHECK_CHUNK).contains(&j))
            .collect();
        let both = |h: &[f64]| {
            let stall = check_descent_where(&graph, h, &roles, &connected).err();
            (equation_residual(&graph, &t, &roles, boundary, h), stall)
        };
        let fused =
            |h: &[f64]| check_equations_and_descent(&graph, &t, &roles, boundary, h, &connected);
        let mut h: Vec<f64> = (0..n).map(|j| -1.0 + j as f64 / n as f64).collect();
        h[0] = LOW;
        h[n - 1] = HIGH;
        assert!(both(&h).1.is_none());
        assert_eq!(fused(&h), both(&h));
        // Pits in the second chunk (not asked for), the fourth and the third: the third's
        // is the stall; the largest violation is a spike in the fourth.
        for j in [CHECK_CHUNK + 7, 3 * CHECK_CHUNK + 11, 2 * CHECK_CHUNK + 3] {
            h[j] = -2.0;
        }
        h[3 * CHECK_CHUNK + 500] = 10.0;
        let (worst, stall) = both(&h);
        assert_eq!(stall.map(|s| s.cell), Some(2 * CHECK_CHUNK + 3));
        assert_eq!(worst.1, Some(3 * CHECK_CHUNK + 500));
        assert_eq!(fused(&h), (worst, stall));
        // NaN values: the last NaN is the worst, and a NaN cell stalls.
        h[5] = f64::NAN;
        h[2 * CHECK_CHUNK + 9] = f64::NAN;
        let (fused_worst, fused_stall) = fused(&h);
        let (worst, stall) = both(&h);
        assert!(fused_worst.0.is_nan() && worst.0.is_nan());
        assert_eq!(fused_worst.1, worst.1);
        assert_eq!(fused_stall.map(|s| s.cell), stall.map(|s| s.cell));
        assert!(fused_stall.is_some_and(|s| s.cell <= 5));
    }

    #[test]
    fn parts_answer_which_cells_connect_to_the_low_ones_as_the_search_does() {
        let graph = even_grid();
        let n = graph.len();
        let mut rng = crate::rng::SplitMix::new(5);
        // A third of the cells opaque: many parts, some without a low cell.
        let t: Vec<f64> = (0..n)
            .map(|_| match rng.next_u64() % 3 {
                0 => -1.0,
                1 => 0.25,
                _ => 1.0,
            })
            .collect();
        let parts = Parts::of(&graph, &t);
        assert!(parts.count > 10, "{} parts", parts.count);
        for trial in 0..20 {
            // 1 to 20 low cells, none opaque.
            let mut low = vec![false; n];
            for _ in 0..=trial {
                let j = (0..)
                    .map(|_| (rng.next_u64() % n as u64) as usize)
                    .find(|&j| t[j] > -1.0)
                    .unwrap();
                low[j] = true;
            }
            let roles = roles(&t, &low);
            let searched = connected_to_low(&graph, &roles);
            assert!(searched
                .iter()
                .zip(&roles)
                .any(|(&c, r)| c && *r == Role::Free));
            assert!(searched
                .iter()
                .zip(&roles)
                .any(|(&c, r)| !c && *r == Role::Free));
            assert_eq!(parts.connected_to_low(&roles), Some(searched));
        }
        // A low cell that is opaque belongs to no part: the parts cannot answer.
        let opaque = (0..n).find(|&j| t[j] <= -1.0).unwrap();
        let mut low = vec![false; n];
        low[opaque] = true;
        assert_eq!(parts.connected_to_low(&roles(&t, &low)), None);
    }
}
