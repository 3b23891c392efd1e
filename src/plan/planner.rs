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

use std::collections::HashMap;
use std::sync::atomic::{AtomicBool, Ordering};
use std::sync::{Mutex, PoisonError};
use std::time::Instant;

use rayon::prelude::*;

use hfguide_solvers::{SolveError, Solver, SOLVER_NAMES};

use crate::plan::config::{PlannerConfig, Refinement};
use crate::plan::graph::CellGraph;
use crate::plan::harmonic::{
    self, EarlyHf1, Field, FieldKind, Green, HarmonicError, Parts, SmallValues,
};
use crate::plan::roadmap::{self, ChannelPath, MotionCache};
use crate::plan::sampling::Sequence;
use crate::plan::system::{Boundary, DerivedSystem, Role};
use crate::plan::tree::{Node, Tree};
use crate::scene::Scene;
use crate::space::{side, CellClass, ValidityChecker, MAX_DIM};

/// Largest tree (leaves) in d > 3 for which an invalid iterative field is re-solved with
/// the direct solver; beyond it the fill-in costs minutes and gigabytes, and the error is
/// reported instead.
pub const FALLBACK_CELLS_HIGH_D: usize = 50_000;

/// How many rings of neighbours around a channel the roadmap could not follow are
/// searched for inhomogeneous and leaky wall cells to refine at first...
const NEAR_RINGS: usize = 2;
/// ... and one more ring for each this many failed rounds.
const WIDEN_EVERY: usize = 3;

/// With [`Refinement::StuckFace`], the most leaves the rings of one failed round may add,
/// as a fraction of the leaves already there.
const RING_GROWTH: f64 = 0.1;

/// With [`Refinement::StuckFace`], the factor on a mixed cell's leak (the (1 − T)/(1 + T)
/// of eq. 4-6) for each level it is finer than the coarse level.
const LEAK_PER_LEVEL: f64 = 0.25;

/// A cell the roadmap is stuck in draws this many times its samples at a time...
const DENSIFY_STEP: u64 = 8;
/// ... while the rounds in which that did not get the roadmap past the stuck pair are fewer
/// than this many per round in which it did (plus one).
const DENSIFY_TRIES: usize = 4;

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
    /// Each refinement round, in order (they sum to about `total`).
    pub rounds: Vec<f64>,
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
    /// Geometric queries of every kind: each configuration checked (samples, the steps
    /// of checked motions, the fine re-check of the path) and each cell certification.
    pub checks: u64,
    /// Of those, the cell certifications.
    pub certification_queries: u64,
    /// Samples checked (certified cells take none).
    pub sample_checks: u64,
    /// Times a cell the roadmap was stuck in drew more samples before the round refined.
    pub densified: usize,
    /// Faces between coarse cells that geometry certified in collision, cut from the
    /// cell graph ([`CellGraph::cut`]), in the final graph.
    pub walls: usize,
    /// Seconds per stage.
    pub seconds: StageSeconds,
    /// Approximate memory of the tree and samples.
    pub tree_bytes: usize,
    /// The remedy applied when the configured solver's field failed validation.
    pub remedy: Option<String>,
    /// When the plan's HF2 was solved ([`Planner::set_overlap`]).
    pub hf2_start: Hf2Start,
    /// HF2s started beside HF1 from an approximate HF1's channel and stopped because a
    /// later approximate HF1, or the solved one, took another channel.
    pub hf2_stopped: usize,
}

/// When a plan's HF2 was solved.
#[derive(Clone, Copy, Debug, Default, PartialEq, Eq)]
pub enum Hf2Start {
    /// After the roadmap: one step after the other.
    #[default]
    AfterRoadmap,
    /// From the solved HF1's channel, beside the roadmap's first try (the first round of
    /// a replan, with a solver that offers no approximate HF1 or may not use it).
    BesideRoadmap,
    /// From the channel of an approximate HF1 that HF1's solve offered on the way, beside
    /// the rest of that solve and the roadmap's first try (the first round of a replan).
    BesideHf1,
    /// From the solved HF1's channel, beside the roadmap's first try, after the HF2 started
    /// from an approximate HF1's channel was stopped: that channel was another.
    BesideRoadmapAfterWrongChannel,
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
    /// The pairs of face neighbours (cell ids, the smaller first, sorted) whose face was
    /// cut from the cell graph as a wall: in eq. 4 each counts for the other as a
    /// neighbour at U_H.
    pub walls: Vec<[u32; 2]>,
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
/// HF2 solver's symbolic analysis, the last HF2 for a replan with the same channel) for
/// [`Planner::replan`].
pub struct Planner<'s> {
    scene: &'s Scene,
    config: PlannerConfig,
    goal: Vec<f64>,
    sequence: Sequence,
    tree: Tree,
    /// Free configurations that are samples but not part of the sequence (start, goals).
    extras: Vec<Vec<f64>>,
    /// Bumped on every split: the cell graph belongs to one version.
    structure_version: u64,
    /// Bumped whenever a transparency may have changed (samples, certified or closed
    /// cells): the solver set-ups belong to one version of both.
    values_version: u64,
    /// Leaves made since the last sampling pass.
    pending: Vec<u32>,
    graph: CellGraph,
    /// The leaf nodes of the graph's cells, by id.
    graph_leaves: Vec<u32>,
    graph_version: Option<(u64, u64)>,
    /// The versions (structure, values) at which the last coarse partition found nothing
    /// to split, and the samples and tree memory counted at those versions: a round on an
    /// unchanged tree (a replan's first) repeats neither walk over the leaves.
    partitioned: Option<(u64, u64)>,
    counted: Option<((u64, u64), usize, usize)>,
    transparency: Vec<f64>,
    /// Whether mixed finest cells count as obstacle ([`Planner::close_finest`]): not yet
    /// decided, yes, or no longer (they hold the only passage).
    mixed_finest_closed: Option<bool>,
    /// Rounds of this plan in which the roadmap failed.
    failed_rounds: usize,
    /// Failed rounds stuck inside a cell that an earlier round got stuck in.
    repeated_rounds: usize,
    /// Whether the last failed round was one of them.
    stuck_again: bool,
    /// The cells (boxes) of the recent stuck pairs.
    stuck_boxes: Vec<([f64; MAX_DIM], [f64; MAX_DIM])>,
    /// Rounds of this plan in which densifying the stuck pair got the roadmap past it, and
    /// in which it did not.
    densify_paid: usize,
    densify_wasted: usize,
    /// Per pair of tree nodes whose shared face [`Planner::cut_walls`] classified: whether
    /// geometry certified every configuration of the face in collision.
    face_walls: HashMap<(u32, u32), bool>,
    /// The pairs of `face_walls` certified in collision.
    wall_nodes: Vec<(u32, u32)>,
    /// Per tree node: whether [`Planner::cut_walls`] has classified its faces to the open
    /// cells next to it (it was open then).
    walls_scanned: Vec<bool>,
    green: Option<Green>,
    /// The parts of the graph without its opaque cells, for HF2's descent check.
    parts: Option<Parts>,
    green_solver: Option<Box<dyn Solver>>,
    hf2_solver: Option<Box<dyn Solver>>,
    /// The last HF1, over the graph's cells (carried to the children of split cells): the
    /// initial guess of the next one.
    last_hf1: Option<Vec<f64>>,
    /// The last HF2 and its channel (low cells), over the graph's cells, kept while the
    /// graph and transparencies stay: the initial guess of the next HF2 with the same
    /// channel, which it solves. For another channel it is no better a guess than zero
    /// (its residual at the old channel's cells, free now, is as large as zero's next to
    /// the new channel), so that HF2 starts from zero.
    last_hf2: Option<(Vec<bool>, Vec<f64>)>,
    /// The last HF2's system, derived from the Green's-function system: the next HF2's
    /// is written over it ([`System::with_low_cells_over`]). Dropped with the Green's
    /// function.
    hf2_spare: Option<DerivedSystem>,
    /// The local planner's results, kept across the rounds and replans of this scene.
    motion_cache: MotionCache,
    /// Whether a replan computes HF2 beside HF1 and the roadmap ([`Planner::set_overlap`]),
    /// and whether the next round does.
    overlap: bool,
    overlap_next: bool,
    stats: PlanStats,
}

impl<'s> Planner<'s> {
    /// A planner for `scene` with the given settings (usually `scene.planner`).
    pub fn new(scene: &'s Scene, mut config: PlannerConfig) -> Self {
        let d = scene.dimension;
        // Coarse cells are never split below the finest level.
        config.min_level = config.min_level.min(config.max_level);
        let mut planner = Planner {
            scene,
            goal: scene.goal.clone(),
            sequence: Sequence::new(d, config.max_level, config.jitter),
            tree: Tree::new(d, config.max_level),
            extras: Vec::new(),
            structure_version: 0,
            values_version: 0,
            partitioned: None,
            counted: None,
            pending: vec![0],
            graph: CellGraph::default(),
            graph_leaves: Vec::new(),
            graph_version: None,
            transparency: Vec::new(),
            mixed_finest_closed: None,
            failed_rounds: 0,
            repeated_rounds: 0,
            stuck_again: false,
            stuck_boxes: Vec::new(),
            densify_paid: 0,
            densify_wasted: 0,
            face_walls: HashMap::new(),
            wall_nodes: Vec::new(),
            walls_scanned: Vec::new(),
            green: None,
            parts: None,
            green_solver: None,
            hf2_solver: None,
            last_hf1: None,
            last_hf2: None,
            hf2_spare: None,
            motion_cache: MotionCache::default(),
            overlap: true,
            overlap_next: false,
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
        self.values_version += 1;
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
        self.failed_rounds = 0;
        self.repeated_rounds = 0;
        self.stuck_again = false;
        self.stuck_boxes.clear();
        self.densify_paid = 0;
        self.densify_wasted = 0;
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
        // Workspace checkers count their own queries (sample checks, motion steps and
        // re-checks alike); point scenes' are counted here, one per sample and motion.
        let counted = self.scene.workspace().map(|ws| ws.checks());
        let outcome = self.plan_loop(&mut solvers, progress);
        match (counted, self.scene.workspace()) {
            (Some(before), Some(ws)) => {
                self.stats.checks = self.stats.certification_queries + (ws.checks() - before)
            }
            _ => {
                self.stats.checks = self.stats.certification_queries
                    + self.stats.sample_checks
                    + self.stats.motion_checks as u64
            }
        }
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
    /// the HF2 solver's symbolic analysis, and the previous fields as initial guesses
    /// (HF2's only for the same channel: then a goal moved within its cell costs an
    /// iterative solver no iterations). The tree is refined only where needed (an opaque
    /// goal cell, a channel the roadmap cannot follow), incrementally.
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
            self.values_version += 1;
        }
        let id = self.tree.leaf_id_of_node(cell) as usize;
        if self.transparency.get(id).is_some_and(|&t| t <= -1.0) {
            // Counted as obstacle with the other mixed finest cells; holding the goal, it
            // must be reachable.
            self.values_version += 1;
        }
        if self.tree.nodes()[cell as usize].transparency() <= -1.0 {
            // An opaque cell cannot hold the goal: the goal is a free sample there, which
            // makes the cell mixed and lets the partition refine it.
            self.add_free_sample(goal);
        }
        self.overlap_next = self.overlap;
        let outcome = self.plan(progress);
        self.overlap_next = false;
        outcome
    }

    /// Whether the first round of a replan computes HF2 beside HF1 and the roadmap's first
    /// try (on by default). That round usually runs on the tree of the last plan, whose
    /// channel the roadmap follows at once. HF2 needs only the channel, so it starts from
    /// the channel of the first approximate HF1 that an iterative solve offers half way,
    /// and is stopped and started again when a later approximate HF1, or the solved one,
    /// takes another channel (`stats.hf2_start`, `stats.hf2_stopped`); the roadmap tries
    /// the channel as soon as HF1 has it. With a direct solver, one whose set-up depends on
    /// the last (`cg-amg`), or a pool of one thread, HF2 starts from the solved HF1's
    /// channel, beside the roadmap. An HF2 that is stopped, or whose roadmap fails, is
    /// dropped; its seconds still count in `stats.seconds.hf2`, which then overlap `hf1`'s
    /// and `roadmap`'s. Everything runs in rayon's pool, so a pool of one thread runs the
    /// steps one after the other. Off, everything runs one step after the other; the plans
    /// are the same either way.
    pub fn set_overlap(&mut self, on: bool) {
        self.overlap = on;
    }

    /// HF1 by the Green's-function identity (set up once per tree) and the channel by
    /// steepest descent from the start cell ([`Hf1Work::solve`]), adding its seconds to
    /// `stats.seconds.hf1`.
    fn hf1_and_channel(
        &mut self,
        solver: &mut dyn Solver,
        start_cell: usize,
        goal_cell: usize,
    ) -> Hf1Attempt {
        let t = Instant::now();
        let attempt = self.ensure_green(solver).and_then(|()| {
            let mut work = Hf1Work {
                graph: &self.graph,
                transparency: &self.transparency,
                boundary: self.config.boundary,
                green: self.green.as_ref().expect("set up just now"),
                last_hf1: &mut self.last_hf1,
                channel_s: &mut self.stats.seconds.channel,
            };
            work.solve(solver, start_cell, goal_cell, None)
        });
        self.stats.seconds.hf1 += t.elapsed().as_secs_f64();
        attempt
    }

    /// The Green's-function set-up of this tree ([`Green::new`] with `solver`), made when
    /// there is none.
    fn ensure_green(&mut self, solver: &mut dyn Solver) -> Result<(), HarmonicError> {
        if self.green.is_none() {
            let (green, _) = Green::new(
                &self.graph,
                &self.transparency,
                self.config.boundary,
                solver,
            )?;
            self.green = Some(green);
        }
        Ok(())
    }

    /// [`Planner::hf1_and_channel`], then the roadmap's first try, with HF2 beside them on
    /// rayon's pool: HF2 starts from the channel of the first approximate HF1 that an
    /// iterative solver offers on the way ([`Green::hf1`]), and starts again, the last one
    /// stopped, whenever a later approximate HF1 or the solved one takes another channel;
    /// without approximate HF1s it starts from the solved HF1's channel. The roadmap tries
    /// the channel as soon as HF1 has it. The HF2 of the solved HF1's channel is the HF2
    /// that channel gets one step after the other: HF2 reads nothing of HF1 but the
    /// channel, and it starts early only with a solver whose set-up depends on the matrix
    /// alone, so that a stopped HF2 changes nothing after it. A pool of one thread runs the
    /// HF2s after the rest.
    fn hf1_beside_hf2(
        &mut self,
        green_solver: &mut Box<dyn Solver>,
        hf2_solver: &mut Box<dyn Solver>,
        start_cell: usize,
        goal_cell: usize,
    ) -> (Hf1Attempt, Beside) {
        let t = Instant::now();
        if let Err(e) = self.ensure_green(green_solver.as_mut()) {
            self.stats.seconds.hf1 += t.elapsed().as_secs_f64();
            return (Err(e), Beside::default());
        }
        // HF2's matrix has the Green's-function matrix's pattern: its direct solver can
        // take that elimination order as it is.
        let order = green_solver.elimination_order();
        // The approximate HF1's channel may be wrong: HF2 starts from it only where a
        // stopped HF2 changes nothing after it (a solver whose set-up depends on the last
        // would carry the wrong channel's into the right one's) and another thread can
        // take it (on one, it would run after the roadmap anyway).
        let approximate =
            !hf2_solver.setup_depends_on_earlier() && rayon::current_num_threads() > 1;
        let leaves = self.tree.leaf_count();
        let boundary = self.config.boundary;
        let parts = &*self
            .parts
            .get_or_insert_with(|| Parts::of(&self.graph, &self.transparency));
        let (graph, transparency, green) =
            (&self.graph, &self.transparency[..], self.green.as_ref());
        let mut hf1_work = Hf1Work {
            graph,
            transparency,
            boundary,
            green: green.expect("set up above"),
            last_hf1: &mut self.last_hf1,
            channel_s: &mut self.stats.seconds.channel,
        };
        let (tree, sequence, per_cell) = (&self.tree, &self.sequence, self.config.samples_per_cell);
        let (start, goal, checker) = (&self.scene.start, &self.goal, self.scene.checker());
        let last_hf2 = &self.last_hf2;
        let cache = &mut self.motion_cache;
        let stop = AtomicBool::new(false);
        let state = Mutex::new(Hf2Worker {
            solver: Some((&mut **hf2_solver, &mut self.hf2_spare)),
            order,
            running: false,
            wanted: None,
            solved: None,
            stopped: 0,
            seconds: 0.0,
        });
        let (attempt, hf1_s, first) = rayon::scope(|scope| {
            let (state, stop) = (&state, &stop);
            // Asks for HF2 with `channel` (`early`: an approximate HF1's; `None`: none),
            // stopping the HF2 in progress when it is for another; starts the worker when
            // none runs.
            let follow = |wanted: Option<(&[u32], bool)>| {
                let mut s = state.lock().unwrap_or_else(PoisonError::into_inner);
                if s.wanted.as_ref().map(|(c, _)| c.as_slice()) == wanted.map(|(c, _)| c) {
                    return;
                }
                s.wanted = wanted.map(|(c, early)| (c.to_vec(), early));
                if s.running {
                    stop.store(true, Ordering::Relaxed);
                    return;
                }
                if s.wanted.is_none() {
                    return;
                }
                s.running = true;
                let work = Hf2Work {
                    graph,
                    transparency,
                    boundary,
                    green,
                    parts,
                };
                scope.spawn(move |_| Hf2Worker::run(state, stop, work, leaves, last_hf2));
            };
            let attempt = {
                let mut early = |channel: Vec<u32>| follow(Some((&channel, true)));
                hf1_work.solve(
                    green_solver.as_mut(),
                    start_cell,
                    goal_cell,
                    approximate.then_some(&mut early as &mut dyn FnMut(Vec<u32>)),
                )
            };
            let hf1_s = t.elapsed().as_secs_f64();
            let first = match &attempt {
                Ok(Some((_, channel))) => {
                    follow(Some((channel, false)));
                    let t = Instant::now();
                    let route = roadmap::connect(
                        tree, sequence, per_cell, channel, start, goal, checker, cache,
                    );
                    Some((route, t.elapsed().as_secs_f64()))
                }
                _ => {
                    follow(None);
                    None
                }
            };
            (attempt, hf1_s, first)
        });
        self.stats.seconds.hf1 += hf1_s;
        let worker = state.into_inner().unwrap_or_else(PoisonError::into_inner);
        self.stats.seconds.hf2 += worker.seconds;
        let stopped = worker.stopped;
        let hf2 = worker
            .solved
            .map(|(channel, early, hf2)| (channel, early, stopped, hf2));
        (attempt, Beside { first, hf2 })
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
        self.hf2_spare = None;
        self.stats.remedy = Some(format!(
            "{current} gave an invalid field ({error}); re-solved with {DIRECT}"
        ));
        true
    }

    /// The loop of the module docs, one [`Planner::round`] at a time, each round's seconds
    /// recorded.
    fn plan_loop(
        &mut self,
        solvers: &mut [Box<dyn Solver>; 2],
        progress: &mut dyn FnMut(&str),
    ) -> Result<Outcome, PlanError> {
        loop {
            let t = Instant::now();
            let step = self.round(solvers, progress);
            self.stats.seconds.rounds.push(t.elapsed().as_secs_f64());
            match step? {
                Step::Again => continue,
                Step::Done(outcome) => return Ok(outcome),
            }
        }
    }

    /// One round: sample what is new and split what is still coarse, HF1 and its channel,
    /// the roadmap in the channel; then either HF2 and the plan, or refinement where the
    /// channel needs it.
    fn round(
        &mut self,
        solvers: &mut [Box<dyn Solver>; 2],
        progress: &mut dyn FnMut(&str),
    ) -> Result<Step, PlanError> {
        let [green_solver, hf2_solver] = solvers;
        self.stats.rounds += 1;
        if self.stats.rounds > self.config.max_rounds {
            return Ok(Step::Done(Outcome::BudgetExhausted(format!(
                "no path after max_rounds = {} refinement rounds ({} cells)",
                self.config.max_rounds,
                self.tree.leaf_count()
            ))));
        }
        if let Err(budget) = self.sample_and_partition_coarse() {
            return Ok(Step::Done(Outcome::BudgetExhausted(budget)));
        }
        self.refresh_graph();
        self.stats.cells = self.tree.leaf_count();
        let versions = (self.structure_version, self.values_version);
        let (samples, tree_bytes) = match self.counted {
            Some((at, samples, bytes)) if at == versions => (samples, bytes),
            _ => (self.sample_count(), self.tree.memory_bytes()),
        };
        self.counted = Some((versions, samples, tree_bytes));
        self.stats.samples = samples;
        self.stats.tree_bytes = tree_bytes;
        progress(&format!(
            "round {}: {} cells, {} samples",
            self.stats.rounds,
            self.tree.leaf_count(),
            self.stats.samples
        ));
        let start_cell = self.tree.locate(&self.scene.start);
        let goal_cell = self.tree.locate(&self.goal);
        // In the first round of a replan, HF2 runs beside HF1 and the roadmap's first try
        // ([`Planner::hf1_beside_hf2`]).
        let (attempt, mut beside) = if std::mem::take(&mut self.overlap_next) {
            self.hf1_beside_hf2(green_solver, hf2_solver, start_cell, goal_cell)
        } else {
            let attempt = self.hf1_and_channel(green_solver.as_mut(), start_cell, goal_cell);
            (attempt, Beside::default())
        };
        let (hf1, channel) = match attempt {
            Ok(Some(found)) => found,
            Ok(None) => return self.separated(start_cell, goal_cell),
            Err(e) => {
                if self.fall_back(green_solver, hf2_solver, &e) {
                    return Ok(Step::Again);
                }
                return Err(e.into());
            }
        };
        // The HF2 made beside holds if the roadmap connects in this round (densifying
        // changes no transparency before the next round's refresh).
        let (early_hf2, stopped) = beside.hf2_for(&channel);
        self.stats.hf2_stopped += stopped;
        let route = match self.route(&channel, beside.first)? {
            Ok(route) => route,
            Err(step) => return Ok(step),
        };
        self.finish(hf1, channel, route, green_solver, hf2_solver, early_hf2)
    }

    /// The roadmap in the channel, re-checked finely for physical scenes; where it gets
    /// stuck, the stuck pair is sampled more densely and the roadmap tried again
    /// ([`Planner::densify`]) before anything is refined. `Err(step)`: no path this round,
    /// and what was refined or closed instead.
    ///
    /// `first`: the roadmap's first try and its seconds, when it was made already.
    fn route(
        &mut self,
        channel: &[u32],
        mut first: Option<RoadmapTry>,
    ) -> Result<Result<ChannelPath, Step>, PlanError> {
        // Where the roadmap first got stuck this round, whether a stuck pair has been
        // densified since, and whether that got the roadmap past where it first got stuck.
        let mut first_stuck: Option<usize> = None;
        let mut tried = false;
        let mut paid = false;
        let outcome = loop {
            let (route, seconds) = first.take().unwrap_or_else(|| {
                let t = Instant::now();
                let route = roadmap::connect(
                    &self.tree,
                    &self.sequence,
                    self.config.samples_per_cell,
                    channel,
                    &self.scene.start,
                    &self.goal,
                    self.scene.checker(),
                    &mut self.motion_cache,
                );
                (route, t.elapsed().as_secs_f64())
            });
            self.stats.seconds.roadmap += seconds;
            match route {
                Ok(route) => {
                    self.stats.motion_checks += route.checks;
                    paid |= tried;
                    // Paths of physical scenes are re-checked at a finer resolution than
                    // the planner's before anything uses them.
                    break match self.scene.recheck_path(&route.path) {
                        Ok(()) => Ok(route),
                        Err(why) => Err((0, Some(why))),
                    };
                }
                Err(failure) => {
                    self.stats.motion_checks += failure.checks;
                    let first = *first_stuck.get_or_insert(failure.frontier);
                    paid |= tried && failure.frontier > first;
                    if !self.densify(channel, failure.frontier) {
                        break Err((failure.frontier, None));
                    }
                    tried = true;
                }
            }
        };
        if tried {
            if paid {
                self.densify_paid += 1;
            } else {
                self.densify_wasted += 1;
            }
        }
        let (frontier, why) = match outcome {
            Ok(route) => return Ok(Ok(route)),
            Err(stuck) => stuck,
        };
        self.note_stuck(channel, frontier);
        match self.refine_channel(channel, frontier) {
            Ok(true) => Ok(Err(Step::Again)),
            Err(budget) => Ok(Err(Step::Done(Outcome::BudgetExhausted(budget)))),
            Ok(false) => Ok(Err(Step::Done(Outcome::Unreachable(match why {
                Some(why) => format!(
                    "the path through the channel fails its fine re-check ({why}) and the \
                     channel cannot be refined further"
                ),
                None => format!(
                    "no collision-free path through the channel of {} cells, all at the finest \
                     level max_level = {} (side 2^-{}); the passage is narrower than that \
                     resolution (raise max_level) or closed",
                    channel.len(),
                    self.config.max_level,
                    self.config.max_level
                ),
            })))),
        }
    }

    /// HF2 over the whole tree with the channel low, checked for descent everywhere, and
    /// the plan. `early`: the HF2 that [`Planner::hf1_beside_hf2`] made.
    fn finish(
        &mut self,
        hf1: Field,
        channel: Vec<u32>,
        route: ChannelPath,
        green_solver: &mut Box<dyn Solver>,
        hf2_solver: &mut Box<dyn Solver>,
        early: BesideHf2,
    ) -> Result<Step, PlanError> {
        let start = match &early {
            BesideHf2::Held(_, start) => *start,
            BesideHf2::None => Hf2Start::AfterRoadmap,
        };
        let hf2 = match early {
            BesideHf2::Held(EarlyHf2 { hf2, last }, _) => {
                self.last_hf2 = last;
                hf2
            }
            BesideHf2::None => {
                let t = Instant::now();
                let in_channel = channel_mask(self.tree.leaf_count(), &channel);
                // HF2's matrix has the Green's-function matrix's pattern: its direct solver
                // can take that elimination order as it is.
                if let Some(order) = green_solver.elimination_order() {
                    hf2_solver.suggest_order(order);
                }
                let mut work = Hf2Work {
                    graph: &self.graph,
                    transparency: &self.transparency,
                    boundary: self.config.boundary,
                    green: self.green.as_ref(),
                    parts: self
                        .parts
                        .get_or_insert_with(|| Parts::of(&self.graph, &self.transparency)),
                };
                let hf2 = work.solve(
                    hf2_solver.as_mut(),
                    &in_channel,
                    &mut self.last_hf2,
                    &mut self.hf2_spare,
                    None,
                );
                self.stats.seconds.hf2 += t.elapsed().as_secs_f64();
                hf2
            }
        };
        let hf2 = match hf2 {
            Ok(hf2) => hf2,
            Err(e) => {
                if self.fall_back(green_solver, hf2_solver, &e) {
                    return Ok(Step::Again);
                }
                return Err(e.into());
            }
        };
        self.stats.hf2_start = start;
        let walls = self.wall_pairs();
        Ok(Step::Done(Outcome::Solved(Box::new(Plan {
            hf1,
            hf2,
            channel,
            walls,
            route,
            transparency: self.transparency.clone(),
            solver: hf2_solver.name().to_string(),
            goal: self.goal.clone(),
            stats: PlanStats::default(),
        }))))
    }

    /// Start and goal lie in parts of C-space that opaque cells separate. When the mixed
    /// finest cells were being treated as obstacle, that was wrong here (the only passage
    /// runs through them): they count as mixed again. Otherwise the opaque cells that
    /// border the start's or the goal's part and are not yet at the finest level are
    /// split (their samples may all have missed a narrow passage).
    fn separated(&mut self, start_cell: usize, goal_cell: usize) -> Result<Step, PlanError> {
        if self.mixed_finest_closed == Some(true) {
            self.mixed_finest_closed = Some(false);
            self.values_version += 1;
            return Ok(Step::Again);
        }
        let max_level = self.config.max_level;
        let (tree, graph, transparency) = (&self.tree, &self.graph, &self.transparency);
        let mut seen = vec![false; tree.leaf_count()];
        let mut chosen = Vec::new();
        // Whether a border cell is opaque by its samples (not certified by geometry): then
        // a passage finer than the finest cells may have been missed.
        let mut sampled_border = false;
        for from in [start_cell, goal_cell] {
            let mut queue = std::collections::VecDeque::from([from]);
            seen[from] = true;
            while let Some(j) = queue.pop_front() {
                for &i in graph.neighbours(j).0 {
                    let i = i as usize;
                    if seen[i] {
                        continue;
                    }
                    seen[i] = true;
                    let node = tree.leaf(i);
                    if transparency[i] > -1.0 {
                        queue.push_back(i);
                        continue;
                    }
                    sampled_border |= node.certified != CellClass::Obstacle;
                    if node.level < max_level
                        && !node.closed
                        && node.certified == CellClass::Unknown
                    {
                        chosen.push(tree.leaf_nodes()[i]);
                    }
                }
            }
        }
        if chosen.is_empty() && !sampled_border {
            return Ok(Step::Done(Outcome::Unreachable(
                "the goal cannot be reached from the start: they are separated by obstacle \
                 cells that geometry certifies, so no passage exists at any resolution"
                    .to_string(),
            )));
        }
        if chosen.is_empty() {
            return Ok(Step::Done(Outcome::Unreachable(format!(
                "the goal cannot be reached from the start at max_level = {} (cells of side \
                 2^-{}): they are separated by obstacle cells at the finest resolution; a \
                 passage narrower than those cells is not resolved (raise max_level)",
                self.config.max_level, self.config.max_level
            ))));
        }
        chosen.sort_unstable();
        match self.split_nodes(&chosen) {
            Ok(_) => Ok(Step::Again),
            Err(budget) => Ok(Step::Done(Outcome::BudgetExhausted(budget))),
        }
    }

    /// Splits the given leaves (all below the finest level) after checking the cell budget
    /// against the leaves the split will make, so that the budget stops the planner
    /// before memory runs out. The children are queued for sampling.
    fn split_nodes(&mut self, chosen: &[u32]) -> Result<usize, String> {
        if chosen.is_empty() {
            return Ok(0);
        }
        let grow = chosen.len() * ((1usize << self.scene.dimension) - 1);
        let after = self.tree.leaf_count() + grow;
        if after > self.config.max_cells {
            return Err(format!(
                "the decomposition would exceed max_cells = {} leaves (splitting {} of the {} \
                 leaves makes {after}); raise max_cells or lower max_level",
                self.config.max_cells,
                chosen.len(),
                self.tree.leaf_count()
            ));
        }
        let t = Instant::now();
        let children = 1u32 << self.scene.dimension;
        for &v in chosen {
            self.tree.split(v, &self.sequence, &self.extras);
            let first = self.tree.nodes()[v as usize].first_child;
            self.pending.extend((0..children).map(|c| first + c));
        }
        self.tree.renumber();
        self.structure_version += 1;
        self.stats.seconds.partition += t.elapsed().as_secs_f64();
        Ok(chosen.len())
    }

    /// Samples the leaves made since the last call, then splits those below `min_level`
    /// and the inhomogeneous ones that are still coarse (below [`coarse_level`]), until no
    /// leaf splits: the tree every round starts from; finer cells are made only where a
    /// channel needs them. `Err`: the cell budget would be exceeded.
    fn sample_and_partition_coarse(&mut self) -> Result<(), String> {
        let coarse = coarse_level(self.scene.dimension, &self.config);
        loop {
            let versions = Some((self.structure_version, self.values_version));
            if self.pending.is_empty() && self.partitioned == versions {
                return Ok(());
            }
            self.top_up_samples();
            let threshold = self.config.split_transparency;
            let min_level = self.config.min_level;
            let chosen: Vec<u32> = self
                .tree
                .leaf_nodes()
                .iter()
                .copied()
                .filter(|&v| {
                    let node = &self.tree.nodes()[v as usize];
                    node.level < min_level
                        || (node.level < coarse && node.transparency().abs() < threshold)
                })
                .collect();
            if self.split_nodes(&chosen)? == 0 {
                self.partitioned = Some((self.structure_version, self.values_version));
                return Ok(());
            }
        }
    }

    /// Classifies the leaves made since the last call by geometry where it can certify
    /// them, and draws and classifies the samples of the others, in parallel, a bounded
    /// batch at a time so that memory stays small. A certified cell takes no samples.
    fn top_up_samples(&mut self) {
        // Leaves per parallel job, and per batch (bounding the colours held at once).
        const JOB: usize = 512;
        const BATCH: usize = 1 << 16;
        let t = Instant::now();
        let d = self.scene.dimension;
        let target = self.config.samples_per_cell;
        let mut pending = std::mem::take(&mut self.pending);
        pending.retain(|&v| self.tree.nodes()[v as usize].is_leaf());
        for batch in pending.chunks(BATCH) {
            let (tree, sequence, checker) = (&self.tree, &self.sequence, self.scene.checker());
            let jobs: Vec<Job> = batch
                .par_chunks(JOB)
                .map(|job| sample_job(tree, sequence, checker, target, d, job))
                .collect();
            for job in jobs {
                self.stats.certification_queries += job.queries;
                self.stats.sample_checks += job.colours.len() as u64;
                if !job.drawn.is_empty() || !job.certified.is_empty() {
                    self.values_version += 1;
                }
                for (v, class) in job.certified {
                    let node = self.tree.node_mut(v);
                    node.certified = class;
                }
                let mut colours = job.colours.into_iter();
                for (v, count) in job.drawn {
                    let node = self.tree.node_mut(v);
                    node.classified = true;
                    for f in colours.by_ref().take(count as usize) {
                        node.push_sample(f);
                    }
                }
            }
            for &v in batch {
                self.tree.node_mut(v).classified = true;
            }
        }
        self.stats.seconds.sampling += t.elapsed().as_secs_f64();
    }

    /// Refines where the channel needs it so that the roadmap gets another chance: the
    /// channel's mixed cells, their inhomogeneous neighbours, the two cells between which
    /// the roadmap got stuck (`frontier`: the last channel position reached from the start)
    /// and the leaky wall cells near the channel (mostly opaque but not fully), all below
    /// the finest level. When there is nothing of that left, closes instead
    /// ([`Planner::close_finest`]). `Ok(false)`: nothing left to refine or close;
    /// `Err`: the cell budget would be exceeded.
    fn refine_channel(&mut self, channel: &[u32], frontier: usize) -> Result<bool, String> {
        let nodes: Vec<u32> = channel
            .iter()
            .map(|&c| self.tree.leaf_nodes()[c as usize])
            .collect();
        let max_level = self.config.max_level;
        let threshold = self.config.split_transparency;
        let (tree, graph) = (&self.tree, &self.graph);
        let node = |v: u32| &tree.nodes()[v as usize];
        let mixed = |v: u32| node(v).transparency().abs() < 1.0;
        let stuck = [frontier, frontier + 1];
        let mut chosen: Vec<u32> = Vec::new();
        let mut near = vec![false; tree.leaf_count()];
        for (k, (&c, &v)) in channel.iter().zip(&nodes).enumerate() {
            near[c as usize] = true;
            if node(v).level < max_level && (mixed(v) || stuck.contains(&k)) {
                chosen.push(v);
            }
        }
        // Around the channel: the inhomogeneous cells, which the next channel would slide
        // into, and the leaky walls, mostly-opaque cells that still hold a free sample and
        // pass a little of the field through (far from the goal that little beats the
        // long way round, so the channel keeps cutting through them one neighbour after
        // the other). Inhomogeneous cells are taken from the first ring only in the first
        // failed rounds (or until cells are closed at the finest level); from then on the
        // channel is searching for a passage it cannot see, and the rings widen as its
        // failed rounds add up, so that the passage is found in a bounded number of rounds.
        // With the stuck-face refinement only a round stuck again where an earlier one was
        // stuck searches rings (one more for every three such rounds): a round that slid
        // on to a new place along the obstacle refines that place alone.
        let searching = self.mixed_finest_closed.is_some();
        let stuck_face = self.config.refinement == Refinement::StuckFace;
        // The failed rounds that widen the rings, and the rings searched this round.
        let (failed, rings) = if stuck_face {
            let repeated = self.repeated_rounds;
            (
                repeated,
                if self.stuck_again {
                    repeated / WIDEN_EVERY
                } else {
                    0
                },
            )
        } else {
            let failed = self.failed_rounds;
            (failed, NEAR_RINGS + failed / WIDEN_EVERY)
        };
        // With the stuck-face refinement the rings are searched outwards from the stuck
        // pair: each ring lists first the cells nearest the pair along the channel, so
        // that the budget below keeps those.
        let mut positions: Vec<usize> = (0..channel.len()).collect();
        if stuck_face {
            let from_pair = |k: usize| frontier.saturating_sub(k) + k.saturating_sub(frontier + 1);
            positions.sort_by_key(|&k| (from_pair(k), k));
        }
        let mut ring: Vec<usize> = positions.iter().map(|&k| channel[k] as usize).collect();
        let on_channel = chosen.len();
        for r in 0..rings {
            let inhomogeneous = searching || r == 0 || failed >= WIDEN_EVERY;
            let mut next = Vec::new();
            for &c in &ring {
                for &j in graph.neighbours(c).0 {
                    let j = j as usize;
                    if near[j] {
                        continue;
                    }
                    near[j] = true;
                    next.push(j);
                    let u = tree.leaf_nodes()[j];
                    let t = node(u).transparency();
                    if node(u).level < max_level
                        && t > -1.0
                        && ((inhomogeneous && t.abs() < threshold) || t <= -threshold)
                    {
                        chosen.push(u);
                    }
                }
            }
            ring = next;
        }
        // The rings of a repeated round grow like the d-th power of their radius, but one
        // stuck pair is evidence for a few cells near it, not for a shell around the whole
        // channel: the rings add at most RING_GROWTH times the leaves there are, the cells
        // of the inner rings and nearest the stuck pair first. The tree grows at most
        // geometrically over the repeated rounds, and the rounds between them, each
        // stuck somewhere new, refine where they got stuck.
        if stuck_face {
            let per_split = (1usize << self.scene.dimension) - 1;
            let budget =
                (RING_GROWTH * tree.leaf_count() as f64 / per_split as f64).ceil() as usize;
            chosen.truncate(on_channel + budget);
        }
        chosen.sort_unstable();
        chosen.dedup();
        if chosen.is_empty() {
            return Ok(self.close_finest(channel, &nodes, stuck));
        }
        let pair = self.stuck_pair(channel, frontier);
        if stuck_face {
            chosen.retain(|&v| v != pair.0 && v != pair.1);
        }
        self.split_nodes(&chosen)?;
        if stuck_face && pair.0 != pair.1 {
            self.deepen(pair.0, pair.1)?;
        }
        Ok(true)
    }

    /// Draws more samples in the channel cells between which the roadmap got stuck
    /// (`frontier`), [`DENSIFY_STEP`] times what each holds, up to what splitting it
    /// would draw (2^d children of `samples_per_cell` each); the roadmap then gets another
    /// try with the same channel. A stuck coarse cell is often one whose free part is
    /// connected but too wide for its few samples to join up, and a few thousand samples
    /// cost less than the thousands of cells its split would bring on. When the cell is
    /// split after all, its children inherit prefixes of their own subsequences, which they
    /// would have drawn anyway: densifying then leaves the tree as it would have been, and
    /// costs only the roadmap's second try and the samples of children that geometry
    /// certifies (which draw none). Not when the face between the two is certified obstacle
    /// (nothing crosses it), nor once densifying has failed [`DENSIFY_TRIES`] times as often
    /// as it has paid in this plan (in a narrow passage, more samples do not join up where
    /// the cells are too coarse to follow it).
    /// The fields of this round keep the transparencies they were solved with; the new
    /// samples count from the next. Returns whether any sample was drawn (never with
    /// `densify = false`).
    fn densify(&mut self, channel: &[u32], frontier: usize) -> bool {
        if !self.config.densify || self.densify_wasted >= DENSIFY_TRIES * (self.densify_paid + 1) {
            return false;
        }
        let d = self.scene.dimension;
        let (a, b) = self.stuck_pair(channel, frontier);
        let (flo, fhi) = self.shared_face(a, b);
        let (class, queries) = self.scene.checker().classify_cell(&flo[..d], &fhi[..d]);
        self.stats.certification_queries += queries;
        if class == CellClass::Obstacle {
            return false;
        }
        let limit = (self.config.samples_per_cell << d).max(1);
        let mut any = false;
        let pair = if a == b { vec![a] } else { vec![a, b] };
        for v in pair {
            let node = &self.tree.nodes()[v as usize];
            if node.certified != CellClass::Unknown || node.closed || node.drawn >= limit {
                continue;
            }
            let to = (node.drawn.max(1) * DENSIFY_STEP).min(limit);
            let mut colours = Vec::new();
            draw(
                &self.sequence,
                self.scene.checker(),
                d,
                node,
                to,
                &mut colours,
            );
            if colours.is_empty() {
                continue;
            }
            self.stats.sample_checks += colours.len() as u64;
            self.stats.samples += colours.len();
            self.stats.densified += 1;
            let node = self.tree.node_mut(v);
            for free in colours {
                node.push_sample(free);
            }
            any = true;
        }
        if any {
            self.values_version += 1;
        }
        any
    }

    /// The channel cells, as tree nodes, between which the roadmap got stuck (`frontier`:
    /// the last channel position it reached).
    fn stuck_pair(&self, channel: &[u32], frontier: usize) -> (u32, u32) {
        let last = channel.len() - 1;
        let node = |k: usize| self.tree.leaf_nodes()[channel[k.min(last)] as usize];
        (node(frontier), node(frontier + 1))
    }

    /// Counts a failed round, and a repeated one when the roadmap got stuck inside a cell
    /// it had got stuck in before (an earlier stuck cell overlaps this round's pair).
    fn note_stuck(&mut self, channel: &[u32], frontier: usize) {
        const REMEMBERED: usize = 256;
        self.failed_rounds += 1;
        let (a, b) = self.stuck_pair(channel, frontier);
        let d = self.scene.dimension;
        let boxes = [self.node_box(a), self.node_box(b)];
        let overlaps = |p: &([f64; MAX_DIM], [f64; MAX_DIM]),
                        q: &([f64; MAX_DIM], [f64; MAX_DIM])| {
            (0..d).all(|k| p.0[k].max(q.0[k]) < p.1[k].min(q.1[k]))
        };
        self.stuck_again = self
            .stuck_boxes
            .iter()
            .any(|old| boxes.iter().any(|new| overlaps(old, new)));
        if self.stuck_again {
            self.repeated_rounds += 1;
        }
        self.stuck_boxes.extend(boxes);
        if self.stuck_boxes.len() > REMEMBERED {
            let excess = self.stuck_boxes.len() - REMEMBERED;
            self.stuck_boxes.drain(..excess);
        }
    }

    /// The closed box of tree node `v` in the unit cube (the first d entries).
    fn node_box(&self, v: u32) -> ([f64; MAX_DIM], [f64; MAX_DIM]) {
        node_box(&self.tree, self.scene.dimension, v)
    }

    /// The box that the boxes of tree nodes `a` and `b` share (their common face, for face
    /// neighbours).
    fn shared_face(&self, a: u32, b: u32) -> ([f64; MAX_DIM], [f64; MAX_DIM]) {
        shared_face(&self.tree, self.scene.dimension, a, b)
    }

    /// [`Refinement::StuckFace`]: splits the stuck pair `a`, `b` (face neighbours), then
    /// those of their children that touch the shared face, are mixed after sampling and
    /// whose part of the face the checker does not certify obstacle (no free path can cross
    /// a face all of whose configurations collide), level after level down to the finest.
    /// `Err`: the cell budget would be exceeded.
    fn deepen(&mut self, a: u32, b: u32) -> Result<(), String> {
        let d = self.scene.dimension;
        let max_level = self.config.max_level;
        let (flo, fhi) = self.shared_face(a, b);
        let mut front = vec![a, b];
        loop {
            front.retain(|&v| {
                let n = &self.tree.nodes()[v as usize];
                n.is_leaf() && n.level < max_level
            });
            if front.is_empty() {
                break;
            }
            self.split_nodes(&front)?;
            self.top_up_samples();
            let children = 1u32 << d;
            let mut next = Vec::new();
            for &v in &front {
                let first = self.tree.nodes()[v as usize].first_child;
                for c in first..first + children {
                    let (clo, chi) = self.node_box(c);
                    let mut slo = [0.0; MAX_DIM];
                    let mut shi = [0.0; MAX_DIM];
                    let mut touches = true;
                    for k in 0..d {
                        slo[k] = clo[k].max(flo[k]);
                        shi[k] = chi[k].min(fhi[k]);
                        if slo[k] > shi[k] || (flo[k] < fhi[k] && slo[k] >= shi[k]) {
                            touches = false;
                        }
                    }
                    let t = self.tree.nodes()[c as usize].transparency();
                    if !touches || t <= -1.0 || t >= 1.0 {
                        continue;
                    }
                    let (class, q) = self.scene.checker().classify_cell(&slo[..d], &shi[..d]);
                    self.stats.certification_queries += q;
                    if class != CellClass::Obstacle {
                        next.push(c);
                    }
                }
            }
            front = next;
        }
        Ok(())
    }

    /// At the finest level, a cell the roadmap cannot cross counts as obstacle and HF1
    /// looks for another way. The first time, every mixed finest cell (but the start's and
    /// the goal's) is treated as obstacle from then on, so that channels run through free
    /// cells wherever there are free cells all the way; if that separates start and goal,
    /// the only passage runs through mixed cells and they count as mixed again
    /// ([`Planner::separated`]). After that, only what the roadmap showed impassable is
    /// closed: the channel's mixed finest cells and the pair it got stuck between (even if
    /// all their samples are free: a sliver thinner than the samples' spacing), and their
    /// mixed finest face neighbours, which the next channel would otherwise slide into one
    /// round at a time. Returns false when nothing is left to close.
    fn close_finest(&mut self, channel: &[u32], nodes: &[u32], stuck: [usize; 2]) -> bool {
        if self.mixed_finest_closed.is_none() {
            self.mixed_finest_closed = Some(true);
            self.values_version += 1;
            return true;
        }
        let max_level = self.config.max_level;
        let tree = &self.tree;
        let node = |v: u32| &tree.nodes()[v as usize];
        let mixed = |v: u32| node(v).transparency().abs() < 1.0;
        let ends = [nodes[0], nodes[nodes.len() - 1]];
        let closable = |v: u32| {
            node(v).level == max_level
                && !node(v).closed
                && node(v).certified != CellClass::Free
                && !ends.contains(&v)
        };
        let mut closing: Vec<u32> = nodes
            .iter()
            .enumerate()
            .filter(|&(k, &v)| closable(v) && (mixed(v) || stuck.contains(&k)))
            .map(|(_, &v)| v)
            .collect();
        for &c in channel {
            for &j in self.graph.neighbours(c as usize).0 {
                let v = tree.leaf_nodes()[j as usize];
                if closable(v) && mixed(v) {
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
            self.values_version += 1;
        }
        !closing.is_empty()
    }

    /// Brings the cell graph and the transparencies up to date with the tree: after splits
    /// the graph is updated around the split cells ([`CellGraph::update`]) and the last
    /// fields are carried to the children as warm starts; the solver set-ups are dropped
    /// whenever a transparency may have changed.
    fn refresh_graph(&mut self) {
        if self.graph_version == Some((self.structure_version, self.values_version)) {
            return;
        }
        let t = Instant::now();
        if self.graph_version.map(|(s, _)| s) != Some(self.structure_version) {
            if self.graph.is_empty() {
                self.graph = CellGraph::build(&self.tree);
                self.last_hf1 = None;
            } else {
                let (graph, origin) =
                    self.graph
                        .update(&self.graph_leaves, &self.tree, &self.wall_nodes);
                self.graph = graph;
                // Children of split cells start from their parent's value.
                self.last_hf1 = self
                    .last_hf1
                    .as_ref()
                    .map(|h| origin.iter().map(|&o| h[o as usize]).collect());
            }
            self.graph_leaves = self.tree.leaf_nodes().to_vec();
        }
        self.cut_walls();
        self.transparency = self.transparencies();
        self.green = None;
        self.parts = None;
        self.last_hf2 = None;
        self.hf2_spare = None;
        self.graph_version = Some((self.structure_version, self.values_version));
        self.stats.seconds.neighbours += t.elapsed().as_secs_f64();
    }

    /// Cuts from the cell graph the faces between two cells coarser than the finest level
    /// that geometry certifies in collision ([`CellGraph::cut`]): a coarse cell's eq. 5
    /// weight is large, and where a thin obstacle runs along the face between two mixed
    /// coarse cells (a plate on a cell boundary), HF1 would otherwise send its channel
    /// across the face, the roadmap find no way, and the next round try the next such
    /// pair. Only faces between two mixed cells are classified (next to a cell all of
    /// whose samples collide, the face is fixed at U_H already; next to one all of whose
    /// samples are free, a wall is rare and the query seldom pays), each once per pair of
    /// tree nodes, and finest faces, the many, never. Not with `walls = false`.
    fn cut_walls(&mut self) {
        if !self.config.walls {
            return;
        }
        let d = self.scene.dimension;
        let max_level = self.config.max_level;
        let tree = &self.tree;
        let graph = &self.graph;
        let leaf = |i: usize| tree.leaf_nodes()[i];
        let open = |v: u32| {
            let n = &tree.nodes()[v as usize];
            let t = n.transparency();
            n.level < max_level && n.certified == CellClass::Unknown && t > -1.0 && t < 1.0
        };
        let key = |i: usize, j: usize| node_pair(tree, i, j);
        // A face is classified when the later of its two cells to be open (a new leaf, or
        // an old one that more samples made mixed) is scanned: once open a leaf stays open
        // (more samples leave a mixed cell mixed) and two leaves stay face neighbours, so
        // the faces between cells scanned before were all classified then.
        let scanned = &self.walls_scanned;
        let rows: Vec<usize> = (0..graph.len())
            .into_par_iter()
            .filter(|&i| open(leaf(i)) && !scanned.get(leaf(i) as usize).copied().unwrap_or(false))
            .collect();
        let mut faces: Vec<(u32, u32)> = rows
            .par_iter()
            .flat_map_iter(|&i| {
                graph
                    .neighbours(i)
                    .0
                    .iter()
                    .filter(|&&j| open(leaf(j as usize)))
                    .map(move |&j| key(i, j as usize))
            })
            .filter(|k| !self.face_walls.contains_key(k))
            .collect();
        faces.sort_unstable();
        faces.dedup();
        let checker = self.scene.checker();
        let classified: Vec<((u32, u32), bool, u64)> = faces
            .into_par_iter()
            .map(|(a, b)| {
                let (lo, hi) = shared_face(tree, d, a, b);
                let (class, queries) = checker.classify_cell(&lo[..d], &hi[..d]);
                ((a, b), class == CellClass::Obstacle, queries)
            })
            .collect();
        let nodes = tree.nodes().len();
        self.walls_scanned.resize(nodes, false);
        for i in rows {
            self.walls_scanned[self.tree.leaf_nodes()[i] as usize] = true;
        }
        // The walls of split cells are gone (the graph update searched their partners'
        // rows again); the others stay cut, and only the new ones are cut now.
        let tree = &self.tree;
        let is_leaf = |v: u32| tree.nodes()[v as usize].is_leaf();
        self.wall_nodes.retain(|&(a, b)| is_leaf(a) && is_leaf(b));
        let mut cells = Vec::new();
        for (k, wall, queries) in classified {
            self.stats.certification_queries += queries;
            self.face_walls.insert(k, wall);
            if wall {
                self.wall_nodes.push(k);
                cells.extend([tree.leaf_id_of_node(k.0), tree.leaf_id_of_node(k.1)]);
            }
        }
        self.wall_nodes.sort_unstable();
        cells.sort_unstable();
        cells.dedup();
        let walls = &self.face_walls;
        self.graph.cut(&cells, |i, j| {
            walls.get(&node_pair(tree, i, j)).copied().unwrap_or(false)
        });
        self.stats.walls = self.wall_nodes.len();
    }

    /// The faces of the current tree cut as walls, as pairs of cell ids.
    fn wall_pairs(&self) -> Vec<[u32; 2]> {
        let tree = &self.tree;
        let is_leaf = |v: u32| tree.nodes()[v as usize].is_leaf();
        let mut pairs: Vec<[u32; 2]> = self
            .wall_nodes
            .iter()
            .filter(|&&(a, b)| is_leaf(a) && is_leaf(b))
            .map(|&(a, b)| {
                let (i, j) = (tree.leaf_id_of_node(a), tree.leaf_id_of_node(b));
                [i.min(j), i.max(j)]
            })
            .collect();
        pairs.sort_unstable();
        pairs
    }

    /// Transparency per leaf; while mixed finest cells count as obstacle, theirs is -1
    /// (but for the cells of the start and the goal). With [`Refinement::StuckFace`] the
    /// leak (1 − T)/(1 + T) of a mixed cell finer than the coarse level is multiplied by
    /// [`LEAK_PER_LEVEL`] per level finer, and the T the fields are solved with (and
    /// `plan.json` records) is the one that gives.
    fn transparencies(&self) -> Vec<f64> {
        let max_level = self.config.max_level;
        let closing = self.mixed_finest_closed == Some(true);
        let tree = &self.tree;
        let ends = [tree.locate(&self.scene.start), tree.locate(&self.goal)];
        let coarse = coarse_level(self.scene.dimension, &self.config);
        let leak = (self.config.refinement == Refinement::StuckFace).then_some(LEAK_PER_LEVEL);
        (0..tree.leaf_count())
            .into_par_iter()
            .map(|j| {
                let node = tree.leaf(j);
                let t = node.transparency();
                if closing && node.level == max_level && t.abs() < 1.0 && !ends.contains(&j) {
                    -1.0
                } else if let Some(f) = leak.filter(|_| t > -1.0 && t < 1.0 && node.level > coarse)
                {
                    let rho = (1.0 - t) / (1.0 + t) * f.powi((node.level - coarse) as i32);
                    (1.0 - rho) / (1.0 + rho)
                } else {
                    t
                }
            })
            .collect()
    }
}

/// What one round of the loop leads to.
enum Step {
    /// Refined or closed something: another round.
    Again,
    /// Finished, one way or another.
    Done(Outcome),
}

/// What one parallel sampling job found: the leaves certified by geometry (and how many
/// queries that took), and for the others the leaves that drew samples (with how many)
/// and the colours, each leaf's consecutive and in order.
struct Job {
    certified: Vec<(u32, CellClass)>,
    queries: u64,
    drawn: Vec<(u32, u32)>,
    colours: Vec<bool>,
}

/// A try of the roadmap and its seconds.
type RoadmapTry = (Result<ChannelPath, roadmap::NoConnection>, f64);

/// HF2 as [`Planner::hf1_beside_hf2`] computed it, and the last HF2 after it (the
/// planner's once the plan uses it).
struct EarlyHf2 {
    hf2: Result<Field, HarmonicError>,
    last: Option<(Vec<bool>, Vec<f64>)>,
}

/// `channel` as a mask over `n` cells.
fn channel_mask(n: usize, channel: &[u32]) -> Vec<bool> {
    let mut in_channel = vec![false; n];
    for &c in channel {
        in_channel[c as usize] = true;
    }
    in_channel
}

/// HF1 and the channel (`Ok(None)`: the start is not connected to the goal through
/// non-opaque cells at all).
type Hf1Attempt = Result<Option<(Field, Vec<u32>)>, HarmonicError>;

/// What HF1 reads and caches, borrowed apart from the rest of the planner so that HF2 can
/// run beside it.
struct Hf1Work<'a> {
    graph: &'a CellGraph,
    transparency: &'a [f64],
    boundary: Boundary,
    green: &'a Green,
    /// The last HF1, the initial guess of the next; replaced by each solve.
    last_hf1: &'a mut Option<Vec<f64>>,
    /// Where the seconds of steepest descent add up.
    channel_s: &'a mut f64,
}

impl Hf1Work<'_> {
    /// HF1 with goal cell `goal_cell` and the channel by steepest descent from
    /// `start_cell`, its small values resolved where descent needs them
    /// ([`resolved_on_stall`]). `Ok(None)`: the start is not connected to the goal through
    /// non-opaque cells at all. `early` receives the channel of the approximate HF1 that
    /// the first try's solve offers ([`Green::hf1`]), when descent from the start works
    /// on it.
    fn solve(
        &mut self,
        solver: &mut dyn Solver,
        start_cell: usize,
        goal_cell: usize,
        mut early: Option<&mut dyn FnMut(Vec<u32>)>,
    ) -> Hf1Attempt {
        let direct = solver.is_direct();
        resolved_on_stall(direct, |small| {
            self.once(solver, start_cell, goal_cell, small, early.take())
        })
    }

    /// One try of [`Hf1Work::solve`], warm-started from the last HF1.
    fn once(
        &mut self,
        solver: &mut dyn Solver,
        start_cell: usize,
        goal_cell: usize,
        small: SmallValues,
        early: Option<&mut dyn FnMut(Vec<u32>)>,
    ) -> Hf1Attempt {
        let t = Instant::now();
        let graph = self.graph;
        let mut offer = early.map(|early| {
            move |values: &[f64], roles: &[Role]| {
                if let Ok(channel) = harmonic::descend(graph, values, roles, start_cell) {
                    early(channel);
                }
            }
        });
        let mut hf1 = self.green.hf1(
            graph,
            self.transparency,
            self.boundary,
            goal_cell,
            solver,
            self.last_hf1.as_deref(),
            small,
            offer.as_mut().map(|f| f as EarlyHf1),
        )?;
        *self.last_hf1 = Some(hf1.values.clone());
        hf1.info.setup_s = t.elapsed().as_secs_f64() - hf1.info.solve_s;
        if hf1.values[start_cell] == 0.0 {
            // Structurally separated, or connected but left at zero by the solver (its
            // values there are below what it resolved: the precision problem).
            if !harmonic::connected_to_low(graph, &hf1.roles)[start_cell] {
                return Ok(None);
            }
            let lowest = harmonic::lowest_neighbour(graph, &hf1.values, start_cell)
                .map_or(f64::INFINITY, |(_, v)| v);
            let stall = harmonic::Stall {
                cell: start_cell,
                value: 0.0,
                lowest,
            };
            return Err(harmonic::flat(FieldKind::Hf1, solver.name(), stall));
        }
        let t = Instant::now();
        let channel = harmonic::descend(graph, &hf1.values, &hf1.roles, start_cell)
            .map_err(|stall| harmonic::flat(FieldKind::Hf1, solver.name(), stall))?;
        *self.channel_s += t.elapsed().as_secs_f64();
        Ok(Some((hf1, channel)))
    }
}

/// What [`Planner::hf1_beside_hf2`] made beside HF1: the roadmap's first try, and the last
/// HF2 started with the channel it was solved for.
#[derive(Default)]
struct Beside {
    first: Option<RoadmapTry>,
    /// HF2, the channel it was solved for, whether that was an approximate HF1's, and how
    /// many HF2s were stopped before it.
    hf2: Option<(Vec<u32>, bool, usize, EarlyHf2)>,
}

impl Beside {
    /// The HF2 made beside, when it was solved for `channel`, and how many were stopped.
    fn hf2_for(&mut self, channel: &[u32]) -> (BesideHf2, usize) {
        match self.hf2.take() {
            Some((solved_for, early, stopped, hf2)) if solved_for == channel => {
                let start = match (early, stopped) {
                    (true, _) => Hf2Start::BesideHf1,
                    (false, 0) => Hf2Start::BesideRoadmap,
                    (false, _) => Hf2Start::BesideRoadmapAfterWrongChannel,
                };
                (BesideHf2::Held(hf2, start), stopped)
            }
            Some((_, _, stopped, _)) => (BesideHf2::None, stopped + 1),
            None => (BesideHf2::None, 0),
        }
    }
}

/// The HF2 made beside HF1 ([`Beside::hf2_for`]).
enum BesideHf2 {
    /// Solved for the channel, and when it started.
    Held(EarlyHf2, Hf2Start),
    /// None made for the channel.
    None,
}

/// The HF2 beside HF1 ([`Planner::hf1_beside_hf2`]): one task on the planner's HF2 solver
/// that solves HF2 for the channel last asked for, stopping and starting again when asked
/// for another, until it has solved the one asked for last.
struct Hf2Worker<'a> {
    /// The planner's HF2 solver and spare system ([`Planner::hf2_spare`]), while no solve
    /// runs.
    solver: Option<(&'a mut dyn Solver, &'a mut Option<DerivedSystem>)>,
    /// The elimination order to suggest to it ([`Solver::suggest_order`]).
    order: Option<Vec<usize>>,
    /// Whether the task runs.
    running: bool,
    /// The channel asked for, and whether it is an approximate HF1's.
    wanted: Option<(Vec<u32>, bool)>,
    /// The HF2 solved for the channel asked for last, with that channel and whether it
    /// was an approximate HF1's.
    solved: Option<(Vec<u32>, bool, EarlyHf2)>,
    /// HF2s stopped, or solved for a channel no longer asked for.
    stopped: usize,
    /// Seconds of every HF2 started.
    seconds: f64,
}

impl<'a> Hf2Worker<'a> {
    /// The task: takes the channel asked for (and the solver) under the lock, solves HF2
    /// outside it with `stop` as its stop flag, and, under the lock again, keeps the HF2
    /// and ends when that channel is still the one asked for, else goes on with the new
    /// one. The flag is cleared only under the lock, as a channel is taken, so a stop
    /// asked for at any time after that stops this solve.
    fn run(
        state: &Mutex<Hf2Worker<'a>>,
        stop: &AtomicBool,
        mut work: Hf2Work<'_>,
        leaves: usize,
        last_hf2: &Option<(Vec<bool>, Vec<f64>)>,
    ) {
        let lock = || state.lock().unwrap_or_else(PoisonError::into_inner);
        let mut s = lock();
        while let Some((channel, early)) = s.wanted.clone() {
            stop.store(false, Ordering::Relaxed);
            let (Some((solver, spare)), order) = (s.solver.take(), s.order.take()) else {
                break;
            };
            drop(s);
            let t = Instant::now();
            if let Some(order) = order {
                solver.suggest_order(order);
            }
            let in_channel = channel_mask(leaves, &channel);
            let mut last = last_hf2.clone();
            let hf2 = work.solve(&mut *solver, &in_channel, &mut last, spare, Some(stop));
            let seconds = t.elapsed().as_secs_f64();
            s = lock();
            s.solver = Some((solver, spare));
            s.seconds += seconds;
            // A stopped solve is no HF2 even when its channel is asked for again (asked
            // for another and then this one back while it ran): that one is solved anew.
            let stopped = matches!(
                &hf2,
                Err(HarmonicError::Solve {
                    source: SolveError::Stopped { .. },
                    ..
                })
            );
            if !stopped && s.wanted.as_ref().map(|(c, _)| c) == Some(&channel) {
                // One solved before for a channel asked for earlier is not wanted.
                if s.solved.is_some() {
                    s.stopped += 1;
                }
                s.solved = Some((channel, early, EarlyHf2 { hf2, last }));
                break;
            }
            s.stopped += 1;
        }
        s.running = false;
    }
}

/// What HF2 reads and caches, borrowed apart from the rest of the planner so that HF2 can
/// run beside HF1 and the roadmap.
struct Hf2Work<'a> {
    graph: &'a CellGraph,
    transparency: &'a [f64],
    boundary: Boundary,
    green: Option<&'a Green>,
    parts: &'a Parts,
}

impl Hf2Work<'_> {
    /// HF2 with the channel cells `in_channel` fixed low, its small values resolved where
    /// descent needs them ([`resolved_on_stall`]). `last`: the last HF2 and its channel,
    /// replaced by each solve; `spare`: the last HF2's system, written over by the next
    /// ([`Planner::hf2_spare`]).
    fn solve(
        &mut self,
        solver: &mut dyn Solver,
        in_channel: &[bool],
        last: &mut Option<(Vec<bool>, Vec<f64>)>,
        spare: &mut Option<DerivedSystem>,
        stop: Option<&AtomicBool>,
    ) -> Result<Field, HarmonicError> {
        let direct = solver.is_direct();
        resolved_on_stall(direct, |small| {
            self.once(solver, in_channel, last, spare, small, stop)
        })
    }

    /// One try of [`Hf2Work::solve`], from the last HF2 when that had the same channel
    /// (else from zero), and its check that descent works from every cell connected to
    /// the channel.
    fn once(
        &mut self,
        solver: &mut dyn Solver,
        in_channel: &[bool],
        last: &mut Option<(Vec<bool>, Vec<f64>)>,
        spare: &mut Option<DerivedSystem>,
        small: SmallValues,
        stop: Option<&AtomicBool>,
    ) -> Result<Field, HarmonicError> {
        let warm = last
            .as_ref()
            .filter(|(channel, _)| channel.as_slice() == in_channel)
            .map(|(_, h)| h.as_slice());
        let (graph, parts) = (self.graph, self.parts);
        let connected = |roles: &[Role]| {
            parts
                .connected_to_low(roles)
                .unwrap_or_else(|| harmonic::connected_to_low(graph, roles))
        };
        let (hf2, stall) = harmonic::solve_checked(
            FieldKind::Hf2,
            graph,
            self.transparency,
            in_channel,
            self.boundary,
            solver,
            warm,
            self.green.map(|g| harmonic::FromBase {
                base: g.system(),
                spare: Some(spare),
            }),
            small,
            stop,
            Some(&connected),
        )?;
        *last = Some((in_channel.to_vec(), hf2.values.clone()));
        match stall {
            Some(stall) => Err(harmonic::flat(FieldKind::Hf2, solver.name(), stall)),
            None => Ok(hf2),
        }
    }
}

/// A field solved by `attempt`, first with an iterative solver's exponentially small
/// values as solved, and, when descent stalls on that, again with them resolved
/// ([`SmallValues::Resolved`]): `attempt` warm-starts from its last result, so the second
/// try costs little more than the stages. Direct solvers (`direct`) resolve them anyway.
fn resolved_on_stall<T>(
    direct: bool,
    mut attempt: impl FnMut(SmallValues) -> Result<T, HarmonicError>,
) -> Result<T, HarmonicError> {
    match attempt(SmallValues::AsSolved) {
        Err(HarmonicError::Flat { .. }) if !direct => attempt(SmallValues::Resolved),
        other => other,
    }
}

/// Certifies or samples the leaves `job` (see [`Job`]).
fn sample_job(
    tree: &Tree,
    sequence: &Sequence,
    checker: &dyn ValidityChecker,
    target: u64,
    d: usize,
    job: &[u32],
) -> Job {
    let mut out = Job {
        certified: Vec::new(),
        queries: 0,
        drawn: Vec::new(),
        colours: Vec::new(),
    };
    let (mut lo, mut hi) = ([0.0; MAX_DIM], [0.0; MAX_DIM]);
    for &v in job {
        let node = &tree.nodes()[v as usize];
        if node.certified != CellClass::Unknown {
            continue;
        }
        if !node.classified {
            let size = side(node.level);
            for i in 0..d {
                lo[i] = node.coords[i] as f64 * size;
                hi[i] = lo[i] + size;
            }
            let (class, queries) = checker.classify_cell(&lo[..d], &hi[..d]);
            out.queries += queries;
            if class != CellClass::Unknown {
                out.certified.push((v, class));
                continue;
            }
        }
        let before = out.colours.len();
        draw(sequence, checker, d, node, target, &mut out.colours);
        if out.colours.len() > before {
            out.drawn.push((v, (out.colours.len() - before) as u32));
        }
    }
    out
}

/// Checks the samples of `node`'s subsequence after those it holds, up to the `to`-th (or
/// the end of the subsequence), and appends their colours (true: free) to `colours`.
fn draw(
    sequence: &Sequence,
    checker: &dyn ValidityChecker,
    d: usize,
    node: &Node,
    to: u64,
    colours: &mut Vec<bool>,
) {
    let mut q = [0u32; MAX_DIM];
    let mut x = [0.0; MAX_DIM];
    let mut j = node.drawn;
    while j < to && sequence.sample_in_cell(node.level, &node.coords, j, &mut q, &mut x[..d]) {
        colours.push(checker.is_free(&x[..d]));
        j += 1;
    }
}

/// The tree nodes of cells `i` and `j`, the smaller first (the key of their face).
fn node_pair(tree: &Tree, i: usize, j: usize) -> (u32, u32) {
    let (a, b) = (tree.leaf_nodes()[i], tree.leaf_nodes()[j]);
    (a.min(b), a.max(b))
}

/// The closed box of node `v` of `tree` in the unit cube (the first `d` entries).
fn node_box(tree: &Tree, d: usize, v: u32) -> ([f64; MAX_DIM], [f64; MAX_DIM]) {
    let n = &tree.nodes()[v as usize];
    let s = side(n.level);
    let mut lo = [0.0; MAX_DIM];
    let mut hi = [0.0; MAX_DIM];
    for k in 0..d {
        lo[k] = n.coords[k] as f64 * s;
        hi[k] = lo[k] + s;
    }
    (lo, hi)
}

/// The box that the boxes of nodes `a` and `b` of `tree` share (their common face, for
/// face neighbours).
fn shared_face(tree: &Tree, d: usize, a: u32, b: u32) -> ([f64; MAX_DIM], [f64; MAX_DIM]) {
    let ((alo, ahi), (blo, bhi)) = (node_box(tree, d, a), node_box(tree, d, b));
    let mut lo = [0.0; MAX_DIM];
    let mut hi = [0.0; MAX_DIM];
    for k in 0..d {
        lo[k] = alo[k].max(blo[k]);
        hi[k] = ahi[k].min(bhi[k]);
    }
    (lo, hi)
}

/// The level up to which inhomogeneous cells are split everywhere before any channel is
/// computed: about 2^12 cells of that size fill the cube (level 6 in the plane, 4 in 3-d,
/// 2 in 6-d), never below `min_level` nor above `max_level`. Finer cells are made only
/// where a channel needs them.
pub fn coarse_level(d: usize, config: &PlannerConfig) -> u8 {
    ((12 / d.max(1)) as u8).clamp(config.min_level, config.max_level)
}

#[cfg(test)]
mod tests {
    use super::*;
    use std::path::Path;

    /// Plans, expecting a path.
    fn solved(planner: &mut Planner) -> Box<Plan> {
        match planner.plan(&mut |_| {}).unwrap() {
            Outcome::Solved(plan) => plan,
            other => panic!("{other:?}"),
        }
    }

    const BOX_3D: &str = r#"
kind = "cspace"
dimension = 3
start = [0.1, 0.5, 0.5]
goal = [0.9, 0.5, 0.5]

[planner]
max_level = 6
solver = "cg-dic"

[[obstacle]]
min = [0.4, 0.0, 0.0]
max = [0.6, 0.8, 1.0]
"#;

    /// A solver that raises its watch's stop flag in its first watched solve, as the
    /// planner does when HF1 takes another channel while HF2 runs.
    struct StopsFirstSolve {
        inner: Box<dyn Solver>,
        solves: usize,
    }

    impl Solver for StopsFirstSolve {
        fn name(&self) -> &str {
            self.inner.name()
        }
        fn params(&self) -> &hfguide_solvers::SolveParams {
            self.inner.params()
        }
        fn setup(&mut self, a: &hfguide_solvers::SymCsr) -> Result<f64, SolveError> {
            self.inner.setup(a)
        }
        fn solve(
            &mut self,
            a: &hfguide_solvers::SymCsr,
            b: &[f64],
            x: &mut [f64],
        ) -> Result<hfguide_solvers::SolveInfo, SolveError> {
            self.inner.solve(a, b, x)
        }
        fn solve_watched(
            &mut self,
            a: &hfguide_solvers::SymCsr,
            b: &[f64],
            x: &mut [f64],
            watch: &mut hfguide_solvers::Watch,
        ) -> Result<hfguide_solvers::SolveInfo, SolveError> {
            self.solves += 1;
            if let (1, Some(stop)) = (self.solves, watch.stop) {
                stop.store(true, Ordering::Relaxed);
            }
            self.inner.solve_watched(a, b, x, watch)
        }
    }

    #[test]
    fn an_hf2_stopped_while_its_channel_is_asked_for_again_is_solved_anew() {
        let scene = Scene::parse(BOX_3D, Path::new("stop.toml")).unwrap();
        let mut planner = Planner::new(&scene, scene.planner.clone());
        let plan = solved(&mut planner);
        let params = planner.config.solve_params();
        let leaves = planner.tree.leaf_count();
        let parts = Parts::of(&planner.graph, &planner.transparency);
        let work = || Hf2Work {
            graph: &planner.graph,
            transparency: &planner.transparency,
            boundary: planner.config.boundary,
            green: planner.green.as_ref(),
            parts: &parts,
        };
        // The stop comes during the solve, and the channel asked for is still the one
        // taken: another was asked for and then this one again.
        let mut stopping = StopsFirstSolve {
            inner: hfguide_solvers::by_name("cg-dic", params.clone()).unwrap(),
            solves: 0,
        };
        let mut spare = None;
        let state = Mutex::new(Hf2Worker {
            solver: Some((&mut stopping, &mut spare)),
            order: None,
            running: true,
            wanted: Some((plan.channel.clone(), false)),
            solved: None,
            stopped: 0,
            seconds: 0.0,
        });
        let stop = AtomicBool::new(false);
        Hf2Worker::run(&state, &stop, work(), leaves, &None);
        let worker = state.into_inner().unwrap();
        assert!(!worker.running);
        assert_eq!(worker.stopped, 1, "the stopped solve is counted");
        let (channel, _, early) = worker.solved.expect("an HF2 is kept");
        assert_eq!(channel, plan.channel);
        let hf2 = early
            .hf2
            .expect("solved anew, not the stopped solve's error");
        assert_eq!(stopping.solves, 2);
        // The same field as one solve without a stop.
        let mut plain = hfguide_solvers::by_name("cg-dic", params).unwrap();
        let in_channel = channel_mask(leaves, &plan.channel);
        let expected = work()
            .solve(plain.as_mut(), &in_channel, &mut None, &mut None, None)
            .unwrap();
        assert_eq!(hf2.values, expected.values);
    }

    #[test]
    fn the_motion_cache_holds_the_checkers_results_and_changes_no_route() {
        let scene = Scene::parse(BOX_3D, Path::new("cache.toml")).unwrap();
        let mut planner = Planner::new(&scene, scene.planner.clone());
        let plan = solved(&mut planner);
        // What the plan's roadmaps recorded is what the local planner says.
        let held = planner.motion_cache.segments();
        assert_eq!(held.len(), planner.motion_cache.len());
        assert!(held.iter().any(|s| s.2) && held.iter().any(|s| !s.2));
        for (a, b, free) in &held {
            assert_eq!(scene.checker().motion_free(a, b), *free, "{a:?} to {b:?}");
        }
        // The roadmap of the plan's channel from nothing, then again with what it
        // recorded: the same route, without checking an edge again.
        let connect = |cache: &mut MotionCache| {
            roadmap::connect(
                &planner.tree,
                &planner.sequence,
                planner.config.samples_per_cell,
                &plan.channel,
                &scene.start,
                &planner.goal,
                scene.checker(),
                cache,
            )
            .unwrap()
        };
        let mut cache = MotionCache::default();
        let cold = connect(&mut cache);
        let recorded = cache.len();
        assert!(recorded > 0);
        let warm = connect(&mut cache);
        assert_eq!(warm.path, cold.path);
        assert_eq!(cold.path, plan.route.path);
        assert_eq!(cache.len(), recorded, "no edge checked again");
        assert!(warm.checks < cold.checks);
    }

    #[test]
    fn a_warm_started_hf1_equals_a_cold_solve_after_a_round_of_splits() {
        let scene = Scene::parse(BOX_3D, Path::new("warm.toml")).unwrap();
        let mut planner = Planner::new(&scene, scene.planner.clone());
        let plan = solved(&mut planner);
        // Split the channel's cells as a round does; the last HF1 is carried to the
        // children of the split cells.
        let max_level = planner.config.max_level;
        let chosen: Vec<u32> = plan
            .channel
            .iter()
            .map(|&c| planner.tree.leaf_nodes()[c as usize])
            .filter(|&v| planner.tree.nodes()[v as usize].level < max_level)
            .collect();
        assert!(!chosen.is_empty());
        planner.split_nodes(&chosen).unwrap();
        planner.top_up_samples();
        planner.refresh_graph();
        let warm = planner.last_hf1.clone().unwrap();
        assert_eq!(warm.len(), planner.tree.leaf_count());
        let boundary = planner.config.boundary;
        let params = planner.config.solve_params();
        let mut solver = hfguide_solvers::by_name("cg-dic", params).unwrap();
        let (graph, t) = (&planner.graph, &planner.transparency);
        let (green, _) = Green::new(graph, t, boundary, solver.as_mut()).unwrap();
        let goal = planner.tree.locate(&scene.goal);
        let cold = green
            .hf1(
                graph,
                t,
                boundary,
                goal,
                solver.as_mut(),
                None,
                SmallValues::AsSolved,
                None,
            )
            .unwrap();
        let warmed = green
            .hf1(
                graph,
                t,
                boundary,
                goal,
                solver.as_mut(),
                Some(&warm),
                SmallValues::AsSolved,
                None,
            )
            .unwrap();
        let gap = cold
            .values
            .iter()
            .zip(&warmed.values)
            .map(|(a, b)| (a - b).abs())
            .fold(0.0, f64::max);
        assert!(gap <= 1e-9, "warm and cold HF1 differ by {gap:e}");
        assert!(warmed.equation_residual <= harmonic::EQUATION_TOLERANCE);
        // The warm start is not the answer already: the split changed the system.
        let start_gap = warm
            .iter()
            .zip(&cold.values)
            .map(|(a, b)| (a - b).abs())
            .fold(0.0, f64::max);
        assert!(
            start_gap > 1e-9,
            "the carried field already solves the new system"
        );
    }

    #[test]
    fn hf2s_direct_solver_takes_the_green_matrix_order_and_agrees_with_a_fresh_solve() {
        let text = BOX_3D.replace("solver = \"cg-dic\"", "solver = \"cholesky\"");
        let scene = Scene::parse(&text, Path::new("order.toml")).unwrap();
        let mut planner = Planner::new(&scene, scene.planner.clone());
        let plan = solved(&mut planner);
        let described = |s: &Option<Box<dyn Solver>>| s.as_ref().unwrap().describe();
        let (green, hf2) = (
            described(&planner.green_solver),
            described(&planner.hf2_solver),
        );
        assert!(green.contains("AMD ordering"), "{green}");
        assert!(
            hf2.contains("offered ordering") && hf2.contains("(0 with AMD)"),
            "{hf2}"
        );
        // The same factor size as the Green's-function matrix's AMD factor.
        let nnz = |d: &str| d.split_whitespace().nth(2).map(str::to_string);
        assert_eq!(nnz(&green), nnz(&hf2));
        // And the same field as HF2 solved afresh.
        let mut in_channel = vec![false; planner.tree.leaf_count()];
        for &c in &plan.channel {
            in_channel[c as usize] = true;
        }
        let mut fresh =
            hfguide_solvers::by_name("cholesky", planner.config.solve_params()).unwrap();
        let cold = harmonic::solve(
            FieldKind::Hf2,
            &planner.graph,
            &planner.transparency,
            &in_channel,
            planner.config.boundary,
            fresh.as_mut(),
            None,
            None,
            SmallValues::AsSolved,
            None,
        )
        .unwrap();
        let gap = cold
            .values
            .iter()
            .zip(&plan.hf2.values)
            .map(|(a, b)| (a - b).abs())
            .fold(0.0, f64::max);
        assert!(gap <= 1e-12, "HF2 differs from a fresh solve by {gap:e}");
    }

    /// A thin wall on the level-1 face x = 0.5, open only near the top.
    const WALL_2D: &str = r#"
kind = "cspace"
dimension = 2
start = [0.25, 0.25]
goal = [0.75, 0.25]

[planner]
max_level = 8

[[obstacle]]
min = [0.49, 0.0]
max = [0.51, 0.9]
"#;

    #[test]
    fn faces_cut_as_walls_collide_everywhere_and_spare_the_rounds_across_them() {
        let scene = Scene::parse(WALL_2D, Path::new("wall.toml")).unwrap();
        let mut planner = Planner::new(&scene, scene.planner.clone());
        let plan = solved(&mut planner);
        assert!(plan.stats.walls > 0);
        let mut faces = 0;
        for (&(a, b), &wall) in &planner.face_walls {
            let (n, m) = (
                &planner.tree.nodes()[a as usize],
                &planner.tree.nodes()[b as usize],
            );
            if !(wall && n.is_leaf() && m.is_leaf()) {
                continue;
            }
            faces += 1;
            let (lo, hi) = planner.shared_face(a, b);
            for k in 0..=8 {
                let t = k as f64 / 8.0;
                let p: Vec<f64> = (0..2).map(|i| lo[i] + t * (hi[i] - lo[i])).collect();
                assert!(
                    !scene.checker().is_free(&p),
                    "wall face point {p:?} is free"
                );
            }
            let (ia, ib) = (
                planner.tree.leaf_id_of_node(a),
                planner.tree.leaf_id_of_node(b),
            );
            assert!(!planner.graph.neighbours(ia as usize).0.contains(&ib));
            assert!(planner.graph.wall_weight(ia as usize) > 0.0);
        }
        assert_eq!(faces, plan.stats.walls);
        // The first channel goes round the wall; without walls HF1 first leads it across.
        assert_eq!(plan.stats.rounds, 1);
        let mut config = scene.planner.clone();
        config.walls = false;
        let mut without = Planner::new(&scene, config);
        let other = solved(&mut without);
        assert!(other.stats.rounds > 1 && other.stats.walls == 0);
    }

    /// A corridor one finest cell wide and 60 long: HF1 falls by about 0.27 per cell
    /// along it, to below 1e-30 at the start.
    const CORRIDOR_2D: &str = r#"
kind = "cspace"
dimension = 2
start = [0.01, 0.25]
goal = [0.99, 0.25]

[planner]
max_level = 6
solver = "cg-jacobi"

[[obstacle]]
min = [0.03125, 0.0]
max = [0.96875, 0.5]

[[obstacle]]
min = [0.03125, 0.515625]
max = [0.96875, 1.0]
"#;

    #[test]
    fn an_iterative_hf1_decaying_below_1e_30_is_valid_and_agrees_with_the_direct_solve() {
        let scene = Scene::parse(CORRIDOR_2D, Path::new("corridor.toml")).unwrap();
        let mut planner = Planner::new(&scene, scene.planner.clone());
        let plan = solved(&mut planner);
        assert_eq!(plan.stats.remedy, None, "the iterative field was not valid");
        assert_eq!(plan.solver, "cg-jacobi");
        let start = planner.tree.locate(&scene.start);
        assert!(plan.hf1.values[start] < 0.0 && plan.hf1.values[start] > -1e-30);
        let mut config = scene.planner.clone();
        config.solver = "cholesky".to_string();
        let mut direct = Planner::new(&scene, config);
        let reference = solved(&mut direct);
        assert_eq!(reference.transparency, plan.transparency);
        for (c, (&h, &r)) in plan
            .hf1
            .values
            .iter()
            .zip(&reference.hf1.values)
            .enumerate()
        {
            assert!(
                (h - r).abs() <= 1e-6 * r.abs(),
                "cell {c}: HF1 {h:e}, direct {r:e}"
            );
        }
    }
}
