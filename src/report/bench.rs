//! Solver benchmarks on the HF1 and HF2 systems of real scenes.
//!
//! A scene is planned once (with its configured solver; the field is validated), then the
//! HF1 system (goal cell low) and the HF2 system (channel cells low) of the final tree are
//! handed to each solver in turn. Every solve is validated as the planner would: eq. 4-6
//! at every cell, and steepest descent (from the start cell for HF1, from every cell for
//! HF2).
//!
//! A valid field is then compared with a reference solution of the same system
//! ([`BenchScene::reference`]: a direct factor where one is affordable, else a re-solve
//! at a much tighter tolerance): its [`Channel`] (HF1: the descent from the start cell;
//! HF2: every cell's descent successor) must be a steepest-descent channel of the
//! reference field, each step to the neighbour the reference finds lowest or to one
//! whose reference value ties with it ([`Reference::agrees`]). Two solvers with the same
//! channel give the user the same guidance.

use std::time::Instant;

use hfguide_solvers::{SolveInfo, SolveParams, Solver, SOLVER_NAMES};
use rayon::prelude::*;
use serde::Serialize;

use crate::plan::config::PlannerConfig;
use crate::plan::graph::CellGraph;
use crate::plan::harmonic::{self, FieldKind, Stall, EQUATION_TOLERANCE};
use crate::plan::planner::{PlanError, Planner};
use crate::plan::system::{equation_residual, roles, Boundary, Role, System};
use crate::scene::Scene;

/// One linear system to benchmark.
pub struct Problem {
    /// Which field.
    pub field: FieldKind,
    /// Cell roles.
    pub roles: Vec<Role>,
    /// The assembled system.
    pub system: System,
}

/// A planned scene with its two systems.
pub struct BenchScene {
    /// Scene name.
    pub name: String,
    /// Leaves of the tree.
    pub cells: usize,
    /// Dimension of the C-space.
    pub dimension: usize,
    /// The cell graph.
    pub graph: CellGraph,
    /// Transparency per cell.
    pub transparency: Vec<f64>,
    /// The cell containing the start.
    pub start_cell: usize,
    /// What lies beyond the cube.
    pub boundary: Boundary,
    /// HF1 and HF2.
    pub problems: Vec<Problem>,
    /// Seconds the planning took.
    pub plan_s: f64,
}

/// Why a scene could not be prepared for benchmarking.
#[derive(Debug, thiserror::Error)]
pub enum BenchError {
    /// Planning failed numerically.
    #[error(transparent)]
    Plan(#[from] PlanError),
    /// Planning ended without a path.
    #[error("{scene}: no plan (to benchmark or export): {why}")]
    NoPlan {
        /// Scene name.
        scene: String,
        /// The outcome.
        why: String,
    },
    /// Assembly failed.
    #[error("{scene}: {source}")]
    Matrix {
        /// Scene name.
        scene: String,
        /// Details.
        source: hfguide_solvers::MatrixError,
    },
}

impl BenchScene {
    /// Plans `scene` (with `config`) and assembles its HF1 and HF2 systems.
    pub fn prepare(scene: &Scene, config: &PlannerConfig) -> Result<BenchScene, BenchError> {
        let t = Instant::now();
        let mut planner = Planner::new(scene, config.clone());
        let plan = planner
            .plan(&mut |_| {})?
            .into_plan()
            .map_err(|why| BenchError::NoPlan {
                scene: scene.name.clone(),
                why,
            })?;
        let plan_s = t.elapsed().as_secs_f64();
        let tree = planner.tree();
        let graph = planner.graph().clone();
        let n = tree.leaf_count();
        let start_cell = tree.locate(&scene.start);
        let goal_cell = tree.locate(&scene.goal);
        let mut goal = vec![false; n];
        goal[goal_cell] = true;
        let mut channel = vec![false; n];
        for &c in &plan.channel {
            channel[c as usize] = true;
        }
        let mut problems = Vec::new();
        for (field, low) in [(FieldKind::Hf1, goal), (FieldKind::Hf2, channel)] {
            let roles = roles(&plan.transparency, &low);
            let system = System::assemble(&graph, &plan.transparency, &roles, config.boundary)
                .map_err(|source| BenchError::Matrix {
                    scene: scene.name.clone(),
                    source,
                })?;
            problems.push(Problem {
                field,
                roles,
                system,
            });
        }
        Ok(BenchScene {
            name: scene.name.clone(),
            cells: n,
            dimension: scene.dimension,
            graph,
            transparency: plan.transparency.clone(),
            start_cell,
            boundary: config.boundary,
            problems,
            plan_s,
        })
    }

    /// Whether `solution` of `problem` is a valid field (eq. 4-6 and descent).
    pub fn validate(&self, problem: &Problem, solution: &[f64]) -> bool {
        self.check(problem, solution).is_ok()
    }

    /// The channel of `solution` of `problem` if it is a valid field (eq. 4-6 at every
    /// cell, then steepest descent: from the start cell for HF1, from every free cell
    /// joined to the low cells for HF2), else why it is not.
    pub fn check(&self, problem: &Problem, solution: &[f64]) -> Result<Channel, Invalid> {
        self.field_and_channel(problem, solution)
            .map(|(_, channel)| channel)
    }

    /// [`Self::check`], with the field over all cells.
    fn field_and_channel(
        &self,
        problem: &Problem,
        solution: &[f64],
    ) -> Result<(Vec<f64>, Channel), Invalid> {
        let h = problem.system.field(&problem.roles, solution);
        let (violation, cell) = equation_residual(
            &self.graph,
            &self.transparency,
            &problem.roles,
            self.boundary,
            &h,
        );
        if !(violation <= EQUATION_TOLERANCE) {
            return Err(Invalid::Equations {
                cell: cell.unwrap_or(0),
                violation,
            });
        }
        let roles = &problem.roles;
        let channel = match problem.field {
            FieldKind::Hf1 => harmonic::descend(&self.graph, &h, roles, self.start_cell)
                .map(Channel::Path)
                .map_err(Invalid::Descent)?,
            FieldKind::Hf2 => {
                harmonic::check_descent_everywhere(&self.graph, &h, roles)
                    .map_err(Invalid::Descent)?;
                Channel::Successors(successors(&self.graph, &h, roles))
            }
        };
        Ok((h, channel))
    }

    /// The reference channel of `problem` for solves with `params`: from the direct
    /// factor (`cholesky`) up to [`DIRECT_REFERENCE_MAX_DIMENSION`], else (or when the
    /// factor fails) from [`ITERATIVE_REFERENCE`] at the tolerance
    /// `params.tolerance ·` [`REFERENCE_TIGHTENING`]. The reference must be valid itself.
    pub fn reference(&self, problem: &Problem, params: &SolveParams) -> Reference {
        let mut failures = Vec::new();
        if self.dimension <= DIRECT_REFERENCE_MAX_DIMENSION {
            match self.solve_and_check(problem, "cholesky", params) {
                Ok(field) => {
                    return Reference {
                        source: "cholesky".into(),
                        field: Ok(field),
                        tie_absolute: 0.0,
                    }
                }
                Err(why) => failures.push(format!("cholesky: {why}")),
            }
        }
        let tight = SolveParams {
            tolerance: params.tolerance * REFERENCE_TIGHTENING,
            ..params.clone()
        };
        let source = format!("{ITERATIVE_REFERENCE} at tolerance {:e}", tight.tolerance);
        let field = self
            .solve_and_check(problem, ITERATIVE_REFERENCE, &tight)
            .map_err(|why| {
                failures.push(format!("{source}: {why}"));
                failures.join("; ")
            });
        Reference {
            source,
            field,
            tie_absolute: TIE_TOLERANCES * tight.tolerance,
        }
    }

    /// Solves `problem` with solver `name` from zero and checks the field; returns it
    /// over all cells.
    fn solve_and_check(
        &self,
        problem: &Problem,
        name: &str,
        params: &SolveParams,
    ) -> Result<Vec<f64>, String> {
        let mut solver = hfguide_solvers::by_name(name, params.clone())
            .ok_or_else(|| format!("no solver {name:?}"))?;
        let a = &problem.system.matrix;
        let mut x = vec![0.0; a.n()];
        solver
            .setup(a)
            .and_then(|_| solver.solve(a, &problem.system.rhs, &mut x))
            .map_err(|e| e.to_string())?;
        self.field_and_channel(problem, &x)
            .map(|(h, _)| h)
            .map_err(|why| format!("not a valid field: {why}"))
    }
}

/// The dimensions up to which [`BenchScene::reference`] takes the direct factor: the
/// sparse Cholesky factor fills in little there, and far more above (seconds of set-up at
/// 10^5 leaves in 6-d, more memory than the machine has at 10^6).
pub const DIRECT_REFERENCE_MAX_DIMENSION: usize = 3;

/// The iterative solver of the reference above [`DIRECT_REFERENCE_MAX_DIMENSION`].
pub const ITERATIVE_REFERENCE: &str = "cg-dic";

/// How much tighter than the benchmark's tolerance the iterative reference is solved.
pub const REFERENCE_TIGHTENING: f64 = 1e-3;

/// Two reference values tie when they differ by at most this fraction of the larger
/// (plus, for an iterative reference, [`TIE_TOLERANCES`] times its tolerance): what
/// rounding leaves between cells that are symmetric in the scene, far below the accuracy
/// of a benchmarked solve.
pub const TIE_RELATIVE: f64 = 1e-12;

/// An iterative reference's values are known to about its tolerance (in the units of
/// the scaled residual), not relatively: ties within this many tolerances.
pub const TIE_TOLERANCES: f64 = 10.0;

/// A valid field's channel: the discrete result that guidance follows on it.
#[derive(Clone, Debug, PartialEq, Eq)]
pub enum Channel {
    /// HF1: the cells of steepest descent from the start cell to the goal cell (the
    /// planner's channel, which channel guidance follows).
    Path(Vec<u32>),
    /// HF2: the steepest-descent successor of each free cell joined to the low cells
    /// (where C-space guidance leads from it); [`NO_SUCCESSOR`] for the other cells.
    Successors(Vec<u32>),
}

/// [`Channel::Successors`] of a cell without one (low, opaque, or cut off).
pub const NO_SUCCESSOR: u32 = u32::MAX;

/// Why a solution is not a valid field.
#[derive(Clone, Debug, PartialEq, thiserror::Error)]
pub enum Invalid {
    /// Eq. 4-6 fails at a cell.
    #[error("eq. 4-6 violated at cell {cell} by {violation:e} (allowed {EQUATION_TOLERANCE:e})")]
    Equations {
        /// The cell with the largest violation.
        cell: usize,
        /// The violation.
        violation: f64,
    },
    /// Steepest descent stalls.
    #[error("steepest descent stalls at cell {} (value {:e}, lowest neighbour {:e})", .0.cell, .0.value, .0.lowest)]
    Descent(Stall),
}

/// The reference a benchmark compares channels with.
#[derive(Clone, Debug)]
pub struct Reference {
    /// Where it came from: `cholesky`, or the iterative solver and its tolerance.
    pub source: String,
    /// The reference field over all cells (valid), or why none could be computed.
    pub field: Result<Vec<f64>, String>,
    /// The absolute part of the tie margin (0 for the direct factor).
    tie_absolute: f64,
}

impl Reference {
    /// Whether `channel` is a steepest-descent channel of the reference field on `graph`:
    /// each of its steps `c -> n` goes to a neighbour whose reference value is the lowest
    /// around `c`, or ties with it (within [`TIE_RELATIVE`] of it, plus the absolute
    /// margin of an iterative reference). Without a reference: `false`.
    pub fn agrees(&self, graph: &CellGraph, channel: &Channel) -> bool {
        let Ok(h) = &self.field else {
            return false;
        };
        let steepest = |c: usize, n: usize| {
            let lowest = harmonic::lowest_neighbour(graph, h, c).map_or(f64::INFINITY, |(_, v)| v);
            let (a, b) = (h[n], lowest);
            a - b <= TIE_RELATIVE * a.abs().max(b.abs()) + self.tie_absolute
        };
        match channel {
            Channel::Path(path) => path
                .windows(2)
                .all(|w| steepest(w[0] as usize, w[1] as usize)),
            Channel::Successors(next) => next
                .par_iter()
                .enumerate()
                .all(|(c, &n)| n == NO_SUCCESSOR || steepest(c, n as usize)),
        }
    }
}

/// The steepest-descent successor of each free cell joined to the low cells of `roles`.
fn successors(graph: &CellGraph, h: &[f64], roles: &[Role]) -> Vec<u32> {
    let connected = harmonic::connected_to_low(graph, roles);
    (0..roles.len())
        .into_par_iter()
        .map(|j| {
            if roles[j] != Role::Free || !connected[j] {
                return NO_SUCCESSOR;
            }
            harmonic::lowest_neighbour(graph, h, j).map_or(NO_SUCCESSOR, |(i, _)| i as u32)
        })
        .collect()
}

/// One benchmark measurement (the keys of `bench.json`).
#[derive(Clone, Debug, Serialize, PartialEq)]
pub struct BenchRow {
    /// Scene name.
    pub scene: String,
    /// "HF1" or "HF2".
    pub field: String,
    /// Leaves of the tree.
    pub cells: usize,
    /// Stored entries of the matrix.
    pub nnz: usize,
    /// Solver name.
    pub solver: String,
    /// Setup seconds (analysis, factorisation, preconditioner).
    pub setup_s: f64,
    /// Solve seconds.
    pub solve_s: f64,
    /// Iterations.
    pub iterations: usize,
    /// Final scaled residual (eq. 6 violation).
    pub residual: f64,
    /// Cost in matrix-vector-product equivalents.
    pub matvecs: f64,
    /// Whether the field passed the validity check.
    pub valid: bool,
    /// Whether the field is valid and its channel a channel of the reference field
    /// ([`Reference::agrees`]).
    pub same_channel: bool,
    /// Why the solve failed, if it did.
    #[serde(skip)]
    pub error: Option<String>,
    /// Whether the solve failed by running out of iterations (`max_iterations`).
    #[serde(skip)]
    pub out_of_iterations: bool,
    /// How far the process's peak resident memory rose above its resident memory at the
    /// start of the set-up and solve, bytes (0 if the OS does not tell).
    #[serde(skip)]
    pub memory_bytes: u64,
}

impl BenchRow {
    /// The row of `solver` on `problem` before it runs: nothing measured, not valid.
    fn unsolved(scene: &BenchScene, problem: &Problem, solver: &str) -> BenchRow {
        BenchRow {
            scene: scene.name.clone(),
            field: problem.field.to_string(),
            cells: scene.cells,
            nnz: problem.system.matrix.nnz(),
            solver: solver.to_string(),
            setup_s: 0.0,
            solve_s: 0.0,
            iterations: 0,
            residual: f64::NAN,
            matvecs: 0.0,
            valid: false,
            same_channel: false,
            error: None,
            out_of_iterations: false,
            memory_bytes: 0,
        }
    }
}

/// The paper's relaxation with the paper's stopping rule: Gauss-Seidel sweeps "until a
/// channel is found" — until the field passes the same validity check as every other
/// solver's (eq. 4-6 and descent). Where an ordinary residual tolerance already gives a
/// valid field this is `relaxation`; where it does not (the precision problem) the sweeps
/// go on. This is the baseline of "faster than relaxation to the same valid channel".
pub const RELAXATION_TO_VALID: &str = "relaxation-valid";

/// Every name `hfguide bench` accepts: the solvers of `hfguide_solvers`, then
/// [`RELAXATION_TO_VALID`].
pub fn bench_solver_names() -> Vec<&'static str> {
    let mut names = SOLVER_NAMES.to_vec();
    names.push(RELAXATION_TO_VALID);
    names
}

/// Solves `problem` with the solver `name` (set-up from scratch), validates the result
/// and compares its channel with the reference's ([`BenchScene::reference`], computed
/// here: to bench several solvers on one problem, compute it once and use [`run_with`]).
pub fn run(scene: &BenchScene, problem: &Problem, name: &str, params: &SolveParams) -> BenchRow {
    run_with(
        scene,
        problem,
        name,
        params,
        &scene.reference(problem, params),
    )
}

/// [`run`] against a given `reference` (of `problem`, for `params`).
pub fn run_with(
    scene: &BenchScene,
    problem: &Problem,
    name: &str,
    params: &SolveParams,
    reference: &Reference,
) -> BenchRow {
    if name == RELAXATION_TO_VALID {
        return relax_to_valid(scene, problem, params, reference);
    }
    let mut row = BenchRow::unsolved(scene, problem, name);
    let Some(mut solver) = hfguide_solvers::by_name(name, params.clone()) else {
        row.error = Some(format!(
            "unknown solver {name:?} (known: {})",
            SOLVER_NAMES.join(", ")
        ));
        return row;
    };
    let a = &problem.system.matrix;
    let memory = MemoryGrowth::start();
    let mut x = vec![0.0; a.n()];
    if let Some(info) = first_solve(solver.as_mut(), problem, &mut x, &mut row, &memory) {
        row.solve_s = info.solve_s;
        row.iterations = info.iterations;
        row.residual = info.residual;
        row.matvecs = info.matvecs;
        // The rise during the set-up and solve, before the checks allocate.
        row.memory_bytes = memory.bytes();
        judge(&mut row, scene, problem, &x, reference);
    }
    row
}

/// Sets `solver` up for `problem` and solves from `x`, recording the set-up seconds in
/// `row`. A failure is recorded whole (how far the solve got, the seconds it ran, why, and
/// the memory) and gives `None`: a failed solve reports no time of its own, so the time it
/// ran is measured here.
fn first_solve(
    solver: &mut dyn Solver,
    problem: &Problem,
    x: &mut [f64],
    row: &mut BenchRow,
    memory: &MemoryGrowth,
) -> Option<SolveInfo> {
    let a = &problem.system.matrix;
    let mut ran = 0.0;
    let result = solver.setup(a).and_then(|setup_s| {
        row.setup_s = setup_s;
        let t = Instant::now();
        let solved = solver.solve(a, &problem.system.rhs, x);
        ran = t.elapsed().as_secs_f64();
        solved
    });
    let e = match result {
        Ok(info) => return Some(info),
        Err(e) => e,
    };
    if let hfguide_solvers::SolveError::NoConvergence {
        iterations,
        residual,
        ..
    } = &e
    {
        row.iterations = *iterations;
        row.residual = *residual;
        row.out_of_iterations = true;
    }
    row.solve_s = ran;
    row.error = Some(e.to_string());
    row.memory_bytes = memory.bytes();
    None
}

/// [`RELAXATION_TO_VALID`]: relaxation to the ordinary tolerance, then further sweeps,
/// warm-started, validated every `max(10, sweeps / 8)` sweeps (so at most ~12 % more
/// sweeps than the first valid one), until the field is valid or `params.max_iterations`
/// sweeps are spent. Only the sweeps are timed, not the validity checks between them.
fn relax_to_valid(
    scene: &BenchScene,
    problem: &Problem,
    params: &SolveParams,
    reference: &Reference,
) -> BenchRow {
    let a = &problem.system.matrix;
    let mut row = BenchRow::unsolved(scene, problem, RELAXATION_TO_VALID);
    let memory = MemoryGrowth::start();
    let mut x = vec![0.0; a.n()];
    let mut relax = hfguide_solvers::Relaxation::gauss_seidel(params.clone());
    let Some(first) = first_solve(&mut relax, problem, &mut x, &mut row, &memory) else {
        return row;
    };
    row.valid = scene.validate(problem, &x);
    let (mut sweeps, mut matvecs, mut solve_s) = (first.iterations, first.matvecs, first.solve_s);
    let mut residual = first.residual;
    let mut chunk_params = params.clone();
    chunk_params.tolerance = 0.0;
    while !row.valid {
        if sweeps >= params.max_iterations {
            row.error = Some(format!(
                "the field is still not valid after {sweeps} sweeps (max_iterations)"
            ));
            row.out_of_iterations = true;
            break;
        }
        let chunk = (sweeps / 8).max(10).min(params.max_iterations - sweeps);
        chunk_params.max_iterations = chunk;
        let mut more = hfguide_solvers::Relaxation::gauss_seidel(chunk_params.clone());
        let t = Instant::now();
        let result = more
            .setup(a)
            .and_then(|_| more.solve(a, &problem.system.rhs, &mut x));
        solve_s += t.elapsed().as_secs_f64();
        match result {
            Err(hfguide_solvers::SolveError::NoConvergence { residual: r, .. }) => {
                residual = r;
                sweeps += chunk;
                // One sweep each, one residual evaluation per 10 sweeps and at the end.
                matvecs += chunk as f64 + (chunk / 10 + 1) as f64;
            }
            Ok(info) => {
                residual = info.residual;
                sweeps += info.iterations;
                matvecs += info.matvecs;
            }
            Err(e) => {
                row.error = Some(e.to_string());
                break;
            }
        }
        row.valid = scene.validate(problem, &x);
    }
    if row.valid {
        judge(&mut row, scene, problem, &x, reference);
    }
    row.iterations = sweeps;
    row.matvecs = matvecs;
    row.solve_s = solve_s;
    row.residual = residual;
    row.memory_bytes = memory.bytes();
    row
}

/// Sets `row.valid` and `row.same_channel` for the solution `x`.
fn judge(
    row: &mut BenchRow,
    scene: &BenchScene,
    problem: &Problem,
    x: &[f64],
    reference: &Reference,
) {
    let channel = scene.check(problem, x);
    row.valid = channel.is_ok();
    row.same_channel = channel.is_ok_and(|c| reference.agrees(&scene.graph, &c));
}

/// How far this process's peak resident memory rises during one run: the peak is reset
/// to the resident memory at the start (Linux's `/proc/self/clear_refs`), and read after.
struct MemoryGrowth {
    /// The resident memory at the start, if the peak could be reset.
    start: Option<u64>,
}

impl MemoryGrowth {
    fn start() -> Self {
        let reset = std::fs::write("/proc/self/clear_refs", "5").is_ok();
        MemoryGrowth {
            start: reset.then(|| status_bytes("VmRSS:")).flatten(),
        }
    }

    /// The growth so far, bytes (0 if unknown).
    fn bytes(&self) -> u64 {
        match (self.start, status_bytes("VmHWM:")) {
            (Some(start), Some(peak)) => peak.saturating_sub(start),
            _ => 0,
        }
    }
}

/// A size line of `/proc/self/status` (`VmHWM:`, `VmRSS:`), bytes.
fn status_bytes(key: &str) -> Option<u64> {
    let text = std::fs::read_to_string("/proc/self/status").ok()?;
    let line = text.lines().find(|l| l.starts_with(key))?;
    let kib: u64 = line.split_whitespace().nth(1)?.parse().ok()?;
    Some(kib * 1024)
}
