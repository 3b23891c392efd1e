//! Solver benchmarks on the HF1 and HF2 systems of real scenes.
//!
//! A scene is planned once (with its configured solver; the field is validated), then the
//! HF1 system (goal cell low) and the HF2 system (channel cells low) of the final tree are
//! handed to each solver in turn. Every solve is validated as the planner would: eq. 4-6
//! at every cell, and steepest descent (from the start cell for HF1, from every cell for
//! HF2).

use std::time::Instant;

use hfguide_solvers::{SolveParams, Solver, SOLVER_NAMES};
use serde::Serialize;

use crate::plan::config::PlannerConfig;
use crate::plan::graph::CellGraph;
use crate::plan::harmonic::{self, FieldKind, EQUATION_TOLERANCE};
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
    #[error("{scene}: no plan to benchmark: {why}")]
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
        let h = problem.system.field(&problem.roles, solution);
        let (violation, _) = equation_residual(
            &self.graph,
            &self.transparency,
            &problem.roles,
            self.boundary,
            &h,
        );
        if !(violation <= EQUATION_TOLERANCE) {
            return false;
        }
        match problem.field {
            FieldKind::Hf1 => {
                harmonic::descend(&self.graph, &h, &problem.roles, self.start_cell).is_ok()
            }
            FieldKind::Hf2 => {
                harmonic::check_descent_everywhere(&self.graph, &h, &problem.roles).is_ok()
            }
        }
    }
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
    /// Why the solve failed, if it did.
    #[serde(skip)]
    pub error: Option<String>,
    /// Peak resident memory of the process after the solve, bytes (0 if unknown).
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
            error: None,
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

/// Solves `problem` with the solver `name` (set-up from scratch) and validates the result.
pub fn run(scene: &BenchScene, problem: &Problem, name: &str, params: &SolveParams) -> BenchRow {
    if name == RELAXATION_TO_VALID {
        return relax_to_valid(scene, problem, params);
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
    let mut x = vec![0.0; a.n()];
    let result = solver.setup(a).and_then(|setup_s| {
        row.setup_s = setup_s;
        solver.solve(a, &problem.system.rhs, &mut x)
    });
    match result {
        Ok(info) => {
            row.solve_s = info.solve_s;
            row.iterations = info.iterations;
            row.residual = info.residual;
            row.matvecs = info.matvecs;
            row.valid = scene.validate(problem, &x);
        }
        Err(e) => {
            if let hfguide_solvers::SolveError::NoConvergence {
                iterations,
                residual,
                ..
            } = &e
            {
                row.iterations = *iterations;
                row.residual = *residual;
            }
            row.error = Some(e.to_string());
        }
    }
    row.memory_bytes = peak_rss_bytes().unwrap_or(0);
    row
}

/// [`RELAXATION_TO_VALID`]: relaxation to the ordinary tolerance, then further sweeps,
/// warm-started, validated every `max(10, sweeps / 8)` sweeps (so at most ~12 % more
/// sweeps than the first valid one), until the field is valid or `params.max_iterations`
/// sweeps are spent. Only the sweeps are timed, not the validity checks between them.
fn relax_to_valid(scene: &BenchScene, problem: &Problem, params: &SolveParams) -> BenchRow {
    let a = &problem.system.matrix;
    let mut row = BenchRow::unsolved(scene, problem, RELAXATION_TO_VALID);
    let mut x = vec![0.0; a.n()];
    let mut relax = hfguide_solvers::Relaxation::gauss_seidel(params.clone());
    let first = relax.setup(a).and_then(|setup_s| {
        row.setup_s = setup_s;
        relax.solve(a, &problem.system.rhs, &mut x)
    });
    let first = match first {
        Ok(first) => first,
        Err(e) => {
            row.error = Some(e.to_string());
            return row;
        }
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
    row.iterations = sweeps;
    row.matvecs = matvecs;
    row.solve_s = solve_s;
    row.residual = residual;
    row.memory_bytes = peak_rss_bytes().unwrap_or(0);
    row
}

/// Peak resident set size of this process (VmHWM), if the OS tells.
pub fn peak_rss_bytes() -> Option<u64> {
    let text = std::fs::read_to_string("/proc/self/status").ok()?;
    let line = text.lines().find(|l| l.starts_with("VmHWM:"))?;
    let kib: u64 = line.split_whitespace().nth(1)?.parse().ok()?;
    Some(kib * 1024)
}
