//! The planning module (paper section 3): alternate sampling and partitioning with HF1,
//! find the channel, refine where the roadmap cannot connect, then compute HF2.
//!
//! ```text
//! loop {
//!     sample every leaf up to `samples_per_cell`; split leaves with |T| < split_transparency
//!     HF1 (goal cell low) → channel by steepest descent from the start cell
//!     roadmap in the channel → path?  yes: HF2 (channel low), done
//!                                     no:  split the channel's cells, again
//! }
//! ```

use std::time::Instant;

use rayon::prelude::*;

use hfguide_solvers::{Solver, SOLVER_NAMES};

use crate::plan::config::PlannerConfig;
use crate::plan::graph::CellGraph;
use crate::plan::harmonic::{self, Field, FieldKind, Green, HarmonicError};
use crate::plan::roadmap::{self, ChannelPath};
use crate::plan::sampling::Sequence;
use crate::plan::tree::Tree;
use crate::scene::Scene;
use crate::space::ValidityChecker;
use crate::space::MAX_DIM;

/// Largest tree (leaves) in d > 3 for which an invalid iterative field is re-solved with
/// the direct solver; beyond it the fill-in costs minutes and gigabytes, and the error is
/// reported instead.
pub const FALLBACK_CELLS_HIGH_D: usize = 50_000;

/// How many rings of neighbours around a channel the roadmap could not follow are
/// searched for leaky wall cells.
const LEAK_RINGS: usize = 2;

/// Seconds spent per stage, summed over the refinement rounds.
#[derive(Clone, Debug, Default, PartialEq, serde::Serialize)]
pub struct StageSeconds {
    /// Drawing and classifying samples.
    pub sampling: f64,
    /// Splitting cells.
    pub partition: f64,
    /// Face neighbours and weights.
    pub neighbours: f64,
    /// HF1 assembly, solve and check.
    pub hf1: f64,
    /// Steepest descent.
    pub channel: f64,
    /// Roadmap, A*, shortcut.
    pub roadmap: f64,
    /// HF2 assembly, solve and check.
    pub hf2: f64,
    /// Everything.
    pub total: f64,
}

/// Counters of a planning run.
#[derive(Clone, Debug, Default, PartialEq)]
pub struct PlanStats {
    /// Samples drawn (plus start and goal).
    pub samples: usize,
    /// Leaves.
    pub cells: usize,
    /// Refinement rounds.
    pub rounds: usize,
    /// Local-planner checks in the roadmap.
    pub motion_checks: usize,
    /// Seconds per stage.
    pub seconds: StageSeconds,
    /// Approximate memory of the tree and samples.
    pub tree_bytes: usize,
    /// The remedy applied when the configured solver's field failed validation.
    pub remedy: Option<String>,
}

/// A solved planning problem.
#[derive(Clone, Debug)]
pub struct Plan {
    /// HF1: goal cell fixed low.
    pub hf1: Field,
    /// HF2: channel cells fixed low.
    pub hf2: Field,
    /// Cell ids from the start's cell to the goal's cell.
    pub channel: Vec<u32>,
    /// The path and the roadmap it came from.
    pub route: ChannelPath,
    /// Transparency per cell.
    pub transparency: Vec<f64>,
    /// Solver name.
    pub solver: String,
    /// The goal planned for.
    pub goal: Vec<f64>,
    /// Counters and timings.
    pub stats: PlanStats,
}

/// The outcome of planning: a status, not an error (STYLE.md).
#[derive(Clone, Debug)]
pub enum Outcome {
    /// A path was found.
    Solved(Box<Plan>),
    /// The goal cannot be reached at the maximum resolution.
    Unreachable(String),
    /// A budget (cells, rounds) ran out first.
    BudgetExhausted(String),
    /// The goal given to [`Planner::replan`] is outside the cube or in collision.
    InvalidGoal(String),
}

impl Outcome {
    /// The plan, or a one-line message saying why there is none.
    pub fn into_plan(self) -> Result<Box<Plan>, String> {
        match self {
            Outcome::Solved(plan) => Ok(plan),
            Outcome::Unreachable(why) => Err(format!("unreachable: {why}")),
            Outcome::BudgetExhausted(why) => Err(format!("budget exhausted: {why}")),
            Outcome::InvalidGoal(why) => Err(format!("invalid goal: {why}")),
        }
    }
}

/// Errors that are not outcomes: numerical breakdown or misuse.
#[derive(Debug, thiserror::Error)]
pub enum PlanError {
    /// A harmonic field could not be solved or failed its validity check.
    #[error(transparent)]
    Field(#[from] HarmonicError),
    /// The configured solver does not exist.
    #[error("unknown solver {0:?} (known: {known})", known = SOLVER_NAMES.join(", "))]
    UnknownSolver(String),
}

/// The planner over one scene. Keeps its tree, samples and cell graph, so that the caller
/// can locate points and draw the result after [`Planner::plan`], and everything that does
/// not depend on the goal (tree, samples, graph, the Green's-function set-up for HF1, the
/// HF2 solver's symbolic analysis, the last HF2 as a warm start) for [`Planner::replan`].
pub struct Planner<'s> {
    scene: &'s Scene,
    config: PlannerConfig,
    goal: Vec<f64>,
    sequence: Sequence,
    tree: Tree,
    /// Free configurations that are samples but not part of the sequence (start, goals).
    extras: Vec<Vec<f64>>,
    /// Bumped on every split; the graph and solver set-ups belong to one version.
    tree_version: u64,
    graph: CellGraph,
    graph_version: Option<u64>,
    transparency: Vec<f64>,
    green: Option<Green>,
    green_solver: Option<Box<dyn Solver>>,
    hf2_solver: Option<Box<dyn Solver>>,
    last_hf2: Option<Vec<f64>>,
    stats: PlanStats,
}

impl<'s> Planner<'s> {
    /// A planner for `scene` with the given settings (usually `scene.planner`).
    pub fn new(scene: &'s Scene, config: PlannerConfig) -> Self {
        let d = scene.dimension;
        let mut planner = Planner {
            scene,
            goal: scene.goal.clone(),
            sequence: Sequence::new(d, config.max_level, config.jitter),
            tree: Tree::new(d, config.max_level),
            extras: Vec::new(),
            tree_version: 0,
            graph: CellGraph::default(),
            graph_version: None,
            transparency: Vec::new(),
            green: None,
            green_solver: None,
            hf2_solver: None,
            last_hf2: None,
            stats: PlanStats::default(),
            config,
        };
        // Start and goal are free configurations: they are samples too, so the cells that
        // contain them are never fully opaque.
        for q in [scene.start.clone(), scene.goal.clone()] {
            planner.add_free_sample(&q);
        }
        planner
    }

    fn add_free_sample(&mut self, q: &[f64]) {
        let mut f = [0u32; MAX_DIM];
        self.tree.finest_of_point(q, &mut f);
        let node = self.tree.locate_finest(&f);
        self.tree.node_mut(node).free += 1;
        self.extras.push(q.to_vec());
        self.tree_version += 1;
    }

    /// The tree (leaf ids are those of the last plan).
    pub fn tree(&self) -> &Tree {
        &self.tree
    }

    /// The sampling sequence (regenerates any cell's samples).
    pub fn sequence(&self) -> &Sequence {
        &self.sequence
    }

    /// Samples drawn so far, start and goals included.
    pub fn sample_count(&self) -> usize {
        let leaves = self.tree.leaf_nodes();
        let drawn: u64 = leaves
            .iter()
            .map(|&v| self.tree.nodes()[v as usize].drawn)
            .sum();
        drawn as usize + self.extras.len()
    }

    /// The cell graph of the last round.
    pub fn graph(&self) -> &CellGraph {
        &self.graph
    }

    /// The scene's validity checker.
    pub fn checker(&self) -> &dyn ValidityChecker {
        self.scene.checker()
    }

    /// The goal the last plan was made for.
    pub fn goal(&self) -> &[f64] {
        &self.goal
    }

    /// The settings in use.
    pub fn config(&self) -> &PlannerConfig {
        &self.config
    }

    /// Plans; `progress` receives a one-line status after each round.
    pub fn plan(&mut self, progress: &mut dyn FnMut(&str)) -> Result<Outcome, PlanError> {
        self.stats = PlanStats::default();
        let total = Instant::now();
        let make = || {
            hfguide_solvers::by_name(&self.config.solver, self.config.solve_params())
                .ok_or_else(|| PlanError::UnknownSolver(self.config.solver.clone()))
        };
        let (green_solver, hf2_solver) = match (self.green_solver.take(), self.hf2_solver.take()) {
            (Some(a), Some(b)) => (a, b),
            _ => (make()?, make()?),
        };
        let mut solvers = [green_solver, hf2_solver];
        let outcome = self.plan_loop(&mut solvers, progress);
        let [green_solver, hf2_solver] = solvers;
        self.green_solver = Some(green_solver);
        self.hf2_solver = Some(hf2_solver);
        self.stats.seconds.total = total.elapsed().as_secs_f64();
        let outcome = outcome?;
        Ok(match outcome {
            Outcome::Solved(mut plan) => {
                plan.stats = self.stats.clone();
                Outcome::Solved(plan)
            }
            other => other,
        })
    }

    /// Plans again for a new goal, reusing everything that does not depend on it: the
    /// tree and samples, the cell graph, the Green's-function set-up (HF1 costs one solve),
    /// the HF2 solver's symbolic analysis and the previous HF2 as a warm start. The tree
    /// is refined only where needed (an opaque goal cell, a channel the roadmap cannot
    /// follow), incrementally.
    pub fn replan(
        &mut self,
        goal: &[f64],
        progress: &mut dyn FnMut(&str),
    ) -> Result<Outcome, PlanError> {
        let d = self.scene.dimension;
        if goal.len() != d {
            return Ok(Outcome::InvalidGoal(format!(
                "the goal has {} coordinates but the scene has dimension {d}",
                goal.len()
            )));
        }
        if let Some(i) = (0..d).find(|&i| !(0.0..=1.0).contains(&goal[i])) {
            return Ok(Outcome::InvalidGoal(format!(
                "goal {goal:?} lies outside the unit cube (coordinate {i} = {})",
                goal[i]
            )));
        }
        if !self.scene.checker().is_free(goal) {
            return Ok(Outcome::InvalidGoal(format!(
                "goal {goal:?} is in collision"
            )));
        }
        self.goal = goal.to_vec();
        let cell = self.tree.locate_finest(&{
            let mut f = [0u32; MAX_DIM];
            self.tree.finest_of_point(goal, &mut f);
            f
        });
        if self.tree.nodes()[cell as usize].closed {
            // Closed as impassable for an earlier channel; holding the goal, it must be
            // reachable again.
            self.tree.node_mut(cell).closed = false;
            self.tree_version += 1;
        }
        if self.tree.nodes()[cell as usize].transparency() <= -1.0 {
            // An opaque cell cannot hold the goal: the goal is a free sample there, which
            // makes the cell mixed and lets the partition refine it.
            self.add_free_sample(goal);
        }
        self.plan(progress)
    }

    /// HF1 by the Green's-function identity (set up once per tree) and the channel by
    /// steepest descent from the start cell. `Ok(None)`: the start is not connected to the
    /// goal through non-opaque cells at all.
    fn hf1_and_channel(
        &mut self,
        solver: &mut dyn Solver,
        start_cell: usize,
        goal_cell: usize,
    ) -> Result<Option<(Field, Vec<u32>)>, HarmonicError> {
        let t = Instant::now();
        let boundary = self.config.boundary;
        if self.green.is_none() {
            let (green, _) = Green::new(&self.graph, &self.transparency, boundary, solver)?;
            self.green = Some(green);
        }
        let Some(green) = self.green.as_ref() else {
            return Ok(None);
        };
        let mut hf1 = green.hf1(&self.graph, &self.transparency, boundary, goal_cell, solver)?;
        hf1.info.setup_s = t.elapsed().as_secs_f64() - hf1.info.solve_s;
        if hf1.values[start_cell] == 0.0 {
            // Structurally separated, or connected but left at zero by the solver (its
            // values there are below what it resolved: the precision problem).
            if !harmonic::connected_to_low(&self.graph, &hf1.roles)[start_cell] {
                return Ok(None);
            }
            let lowest = harmonic::lowest_neighbour(&self.graph, &hf1.values, start_cell)
                .map_or(f64::INFINITY, |(_, v)| v);
            let stall = harmonic::Stall {
                cell: start_cell,
                value: 0.0,
                lowest,
            };
            return Err(harmonic::flat(FieldKind::Hf1, solver.name(), stall));
        }
        let t = Instant::now();
        let channel = harmonic::descend(&self.graph, &hf1.values, &hf1.roles, start_cell)
            .map_err(|stall| harmonic::flat(FieldKind::Hf1, solver.name(), stall))?;
        self.stats.seconds.channel += t.elapsed().as_secs_f64();
        Ok(Some((hf1, channel)))
    }

    /// The remedy for a field that fails its validity check with an iterative solver:
    /// re-solve with the direct solver (which resolves the exponentially small values far
    /// from the goal), once. Returns whether it switched.
    fn fall_back(
        &mut self,
        green_solver: &mut Box<dyn Solver>,
        hf2_solver: &mut Box<dyn Solver>,
        error: &HarmonicError,
    ) -> bool {
        const DIRECT: &str = "cholesky";
        let current = green_solver.name().to_string();
        let numerical = matches!(
            error,
            HarmonicError::Flat { .. }
                | HarmonicError::Equations { .. }
                | HarmonicError::Solve { .. }
        );
        if !numerical || current == DIRECT || current == "ldlt" || self.stats.remedy.is_some() {
            return false;
        }
        // The direct factor fills in badly beyond 3-d: only remedy systems it can hold.
        if self.scene.dimension > 3 && self.tree.leaf_count() > FALLBACK_CELLS_HIGH_D {
            return false;
        }
        let params = self.config.solve_params();
        let (Some(a), Some(b)) = (
            hfguide_solvers::by_name(DIRECT, params.clone()),
            hfguide_solvers::by_name(DIRECT, params),
        ) else {
            return false;
        };
        *green_solver = a;
        *hf2_solver = b;
        self.green = None;
        self.last_hf2 = None;
        self.stats.remedy = Some(format!(
            "{current} gave an invalid field ({error}); re-solved with {DIRECT}"
        ));
        true
    }

    /// Rebuilds the cell graph and drops the solver set-ups when the tree has changed.
    fn refresh_graph(&mut self) {
        if self.graph_version == Some(self.tree_version) {
            return;
        }
        let t = Instant::now();
        self.graph = CellGraph::build(&self.tree);
        self.transparency = (0..self.tree.leaf_count())
            .map(|j| self.tree.leaf(j).transparency())
            .collect();
        self.green = None;
        self.last_hf2 = None;
        self.graph_version = Some(self.tree_version);
        self.stats.seconds.neighbours += t.elapsed().as_secs_f64();
    }

    /// The loop of the module docs; `solvers` are the Green's-function (HF1) and HF2
    /// solvers, kept with their set-ups across calls.
    fn plan_loop(
        &mut self,
        solvers: &mut [Box<dyn Solver>; 2],
        progress: &mut dyn FnMut(&str),
    ) -> Result<Outcome, PlanError> {
        let boundary = self.config.boundary;
        let [green_solver, hf2_solver] = solvers;
        loop {
            self.stats.rounds += 1;
            if self.stats.rounds > self.config.max_rounds {
                return Ok(Outcome::BudgetExhausted(format!(
                    "no path after max_rounds = {} refinement rounds ({} cells)",
                    self.config.max_rounds,
                    self.tree.leaf_count()
                )));
            }
            if let Some(budget) = self.sample_and_partition() {
                return Ok(Outcome::BudgetExhausted(budget));
            }
            self.refresh_graph();
            self.stats.cells = self.tree.leaf_count();
            self.stats.samples = self.sample_count();
            self.stats.tree_bytes = self.tree.memory_bytes();
            progress(&format!(
                "round {}: {} cells, {} samples",
                self.stats.rounds,
                self.tree.leaf_count(),
                self.stats.samples
            ));

            let n = self.tree.leaf_count();
            let start_cell = self.tree.locate(&self.scene.start);
            let goal_cell = self.tree.locate(&self.goal);

            let t = Instant::now();
            let attempt = self.hf1_and_channel(green_solver.as_mut(), start_cell, goal_cell);
            self.stats.seconds.hf1 += t.elapsed().as_secs_f64();
            let (hf1, channel) = match attempt {
                Ok(Some(found)) => found,
                Ok(None) => {
                    // Start and goal lie in parts of C-space that the opaque cells separate.
                    if self.split_where(|_, node| node.transparency().abs() < 1.0) == 0 {
                        return Ok(Outcome::Unreachable(format!(
                            "the goal cannot be reached from the start at max_level = {}: they \
                             are separated by obstacle cells at the finest resolution",
                            self.config.max_level
                        )));
                    }
                    continue;
                }
                Err(e) => {
                    if self.fall_back(green_solver, hf2_solver, &e) {
                        continue;
                    }
                    return Err(e.into());
                }
            };

            let t = Instant::now();
            let route = roadmap::connect(
                &self.tree,
                &self.sequence,
                &channel,
                &self.scene.start,
                &self.goal,
                self.scene.checker(),
            );
            self.stats.seconds.roadmap += t.elapsed().as_secs_f64();
            let route = match route {
                Ok(route) => {
                    self.stats.motion_checks += route.checks;
                    // Paths of physical scenes are re-checked at a finer resolution than
                    // the planner's before anything uses them.
                    if let Err(why) = self.scene.recheck_path(&route.path) {
                        if !self.refine_channel(&channel, 0) {
                            return Ok(Outcome::Unreachable(format!(
                                "the path through the channel fails its fine re-check ({why}) \
                                 and the channel cannot be refined further"
                            )));
                        }
                        continue;
                    }
                    route
                }
                Err(failure) => {
                    self.stats.motion_checks += failure.checks;
                    if !self.refine_channel(&channel, failure.frontier) {
                        return Ok(Outcome::Unreachable(format!(
                            "no collision-free path through the channel of {} cells, all at the \
                             finest level max_level = {}; the passage is narrower than the \
                             resolution (raise max_level) or closed",
                            channel.len(),
                            self.config.max_level
                        )));
                    }
                    continue;
                }
            };

            let t = Instant::now();
            let mut in_channel = vec![false; n];
            for &c in &channel {
                in_channel[c as usize] = true;
            }
            let hf2 = harmonic::solve_with_base(
                FieldKind::Hf2,
                &self.graph,
                &self.transparency,
                &in_channel,
                boundary,
                hf2_solver.as_mut(),
                self.last_hf2.as_deref(),
                self.green.as_ref().map(|g| g.system()),
            )
            .and_then(|hf2| {
                harmonic::check_descent_everywhere(&self.graph, &hf2.values, &hf2.roles)
                    .map_err(|stall| harmonic::flat(FieldKind::Hf2, hf2_solver.name(), stall))?;
                Ok(hf2)
            });
            let hf2 = match hf2 {
                Ok(hf2) => hf2,
                Err(e) => {
                    self.stats.seconds.hf2 += t.elapsed().as_secs_f64();
                    if self.fall_back(green_solver, hf2_solver, &e) {
                        continue;
                    }
                    return Err(e.into());
                }
            };
            self.last_hf2 = Some(hf2.values.clone());
            self.stats.seconds.hf2 += t.elapsed().as_secs_f64();

            return Ok(Outcome::Solved(Box::new(Plan {
                hf1,
                hf2,
                channel,
                route,
                transparency: self.transparency.clone(),
                solver: hf2_solver.name().to_string(),
                goal: self.goal.clone(),
                stats: PlanStats::default(),
            })));
        }
    }

    /// Refines the channel so that the roadmap gets another chance: splits its mixed
    /// cells, the two cells between which the roadmap got stuck (`frontier`: the last
    /// channel position reached from the start) and the leaky wall cells near the channel
    /// (mostly opaque but not fully, so left unsplit by the partition); when every channel
    /// cell is at the finest level, closes the channel's mixed cells and the stuck pair
    /// (other than the start's and the goal's) — at the maximum resolution a cell the
    /// roadmap cannot cross counts as obstacle, and HF1 looks for another way. Returns
    /// false when nothing is left to refine or close.
    fn refine_channel(&mut self, channel: &[u32], frontier: usize) -> bool {
        let nodes: Vec<u32> = channel
            .iter()
            .map(|&c| self.tree.leaf_nodes()[c as usize])
            .collect();
        let max_level = self.config.max_level;
        let tree = &self.tree;
        let node = |v: u32| &tree.nodes()[v as usize];
        let mixed = |v: u32| node(v).transparency().abs() < 1.0;
        let stuck = [frontier, frontier + 1];
        let mut chosen: Vec<u32> = nodes
            .iter()
            .enumerate()
            .filter(|&(k, &v)| node(v).level < max_level && (mixed(v) || stuck.contains(&k)))
            .map(|(_, &v)| v)
            .collect();
        // Leaky walls: mostly-opaque cells that still hold a free sample pass a little of
        // the field through, and far from the goal that little beats the long way round,
        // so the channel keeps cutting through them, one neighbour after the other.
        // Refine those within LEAK_RINGS cells of the channel at once.
        let threshold = self.config.split_transparency;
        let mut near = vec![false; tree.leaf_count()];
        let mut ring: Vec<usize> = channel.iter().map(|&c| c as usize).collect();
        for &c in &ring {
            near[c] = true;
        }
        for _ in 0..LEAK_RINGS {
            let mut next = Vec::new();
            for &c in &ring {
                for &j in self.graph.neighbours(c).0 {
                    if !near[j as usize] {
                        near[j as usize] = true;
                        next.push(j as usize);
                    }
                }
            }
            ring = next;
        }
        chosen.extend(
            (0..tree.leaf_count())
                .filter(|&j| near[j])
                .map(|j| tree.leaf_nodes()[j])
                .filter(|&v| {
                    let t = node(v).transparency();
                    node(v).level < max_level && t > -1.0 && t <= -threshold
                }),
        );
        chosen.sort_unstable();
        chosen.dedup();
        if chosen.is_empty() {
            // Close what the roadmap showed impassable: the channel's mixed finest cells and
            // the pair it got stuck between (even if all their samples are free: a sliver
            // thinner than the samples' spacing), never the start's or the goal's cell.
            // Their mixed finest face neighbours go too: the next channel would otherwise
            // slide into them one round at a time.
            let ends = [nodes[0], nodes[nodes.len() - 1]];
            let mut closing: Vec<u32> = nodes
                .iter()
                .enumerate()
                .filter(|&(k, &v)| {
                    node(v).level == max_level
                        && !node(v).closed
                        && (mixed(v) || stuck.contains(&k))
                        && !ends.contains(&v)
                })
                .map(|(_, &v)| v)
                .collect();
            for &c in channel {
                for &j in self.graph.neighbours(c as usize).0 {
                    let v = tree.leaf_nodes()[j as usize];
                    if node(v).level == max_level
                        && !node(v).closed
                        && mixed(v)
                        && !ends.contains(&v)
                    {
                        closing.push(v);
                    }
                }
            }
            closing.sort_unstable();
            closing.dedup();
            for &v in &closing {
                self.tree.node_mut(v).closed = true;
            }
            if !closing.is_empty() {
                self.tree_version += 1;
            }
            return !closing.is_empty();
        }
        let t = Instant::now();
        for v in chosen {
            self.tree.split(v, &self.sequence, &self.extras);
        }
        self.tree.renumber();
        self.tree_version += 1;
        self.stats.seconds.partition += t.elapsed().as_secs_f64();
        true
    }

    /// Splits every leaf (below the finest level) for which `pred` holds; returns how many.
    fn split_where(&mut self, pred: impl Fn(u32, &crate::plan::tree::Node) -> bool) -> usize {
        let t = Instant::now();
        let max_level = self.config.max_level;
        let chosen: Vec<u32> = self
            .tree
            .leaf_nodes()
            .iter()
            .copied()
            .filter(|&v| {
                let node = &self.tree.nodes()[v as usize];
                node.level < max_level && pred(v, node)
            })
            .collect();
        for &v in &chosen {
            self.tree.split(v, &self.sequence, &self.extras);
        }
        if !chosen.is_empty() {
            self.tree.renumber();
            self.tree_version += 1;
        }
        self.stats.seconds.partition += t.elapsed().as_secs_f64();
        chosen.len()
    }

    /// Samples every leaf up to `samples_per_cell` and splits the inhomogeneous ones, until
    /// no leaf splits. Returns a message when the cell budget runs out.
    fn sample_and_partition(&mut self) -> Option<String> {
        loop {
            self.top_up_samples();
            let threshold = self.config.split_transparency;
            let min_level = self.config.min_level;
            let split = self.split_where(|_, node| {
                node.level < min_level || node.transparency().abs() < threshold
            });
            if self.tree.leaf_count() > self.config.max_cells {
                return Some(format!(
                    "the decomposition exceeds max_cells = {} leaves ({} now); raise max_cells \
                     or lower max_level",
                    self.config.max_cells,
                    self.tree.leaf_count()
                ));
            }
            if split == 0 {
                return None;
            }
        }
    }

    /// Draws the missing samples of every leaf's subsequence and classifies them in
    /// parallel, a bounded batch at a time so that memory stays small.
    fn top_up_samples(&mut self) {
        // Leaves per parallel job, and per batch (bounding the colours held at once).
        const JOB: usize = 512;
        const BATCH: usize = 1 << 16;
        let t = Instant::now();
        let d = self.scene.dimension;
        let target = self.config.samples_per_cell;
        let leaves: Vec<u32> = self.tree.leaf_nodes().to_vec();
        for batch in leaves.chunks(BATCH) {
            // Generate and classify in parallel: per job, the leaves that drew samples (with
            // how many) and the colours, each leaf's consecutive and in index order.
            let (nodes, sequence, checker) =
                (self.tree.nodes(), &self.sequence, self.scene.checker());
            let jobs: Vec<(Vec<(u32, u32)>, Vec<bool>)> = batch
                .par_chunks(JOB)
                .map(|job| {
                    let mut q = [0u32; MAX_DIM];
                    let mut x = [0.0; MAX_DIM];
                    let (mut drawn, mut colours) = (Vec::new(), Vec::new());
                    for &v in job {
                        let node = &nodes[v as usize];
                        let before = colours.len();
                        let mut j = node.drawn;
                        while j < target
                            && sequence.sample_in_cell(
                                node.level,
                                &node.coords,
                                j,
                                &mut q,
                                &mut x[..d],
                            )
                        {
                            colours.push(checker.is_free(&x[..d]));
                            j += 1;
                        }
                        if colours.len() > before {
                            drawn.push((v, (colours.len() - before) as u32));
                        }
                    }
                    (drawn, colours)
                })
                .collect();
            if jobs.iter().any(|(drawn, _)| !drawn.is_empty()) {
                self.tree_version += 1;
            }
            for (drawn, colours) in jobs {
                let mut colours = colours.into_iter();
                for (v, count) in drawn {
                    for f in colours.by_ref().take(count as usize) {
                        self.tree.node_mut(v).push_sample(f);
                    }
                }
            }
        }
        self.stats.seconds.sampling += t.elapsed().as_secs_f64();
    }
}
