//! Planner settings: the `[planner]` table of a scene file ([`PlannerKeys`]) and the
//! validated settings with their defaults ([`PlannerConfig`]).

use serde::Deserialize;

use hfguide_solvers::{SolveParams, SOLVER_NAMES};

use crate::plan::system::Boundary;

/// The `[planner]` table: every key optional.
#[derive(Deserialize, Default, Debug, Clone)]
#[serde(deny_unknown_fields)]
pub struct PlannerKeys {
    /// M: finest cells have side 2^-M.
    pub max_level: Option<i64>,
    /// Cells with |T| below this are split.
    pub split_transparency: Option<f64>,
    /// Samples drawn in each leaf before its transparency is trusted.
    pub samples_per_cell: Option<i64>,
    /// Seed of the jitter inside finest cells.
    pub seed: Option<u64>,
    /// Jitter samples inside their finest cell (true) or use cell centres (false).
    pub jitter: Option<bool>,
    /// Linear solver for HF1/HF2.
    pub solver: Option<String>,
    /// Solver tolerance on the eq. 6 residual.
    pub tolerance: Option<f64>,
    /// Iteration limit of iterative solvers.
    pub max_iterations: Option<i64>,
    /// Budget: largest number of leaves.
    pub max_cells: Option<i64>,
    /// Budget: largest number of refinement rounds.
    pub max_rounds: Option<i64>,
    /// Leaves coarser than this are always split.
    pub min_level: Option<i64>,
    /// `"obstacle"` (default) or `"free"`: what lies beyond the cube's faces.
    pub boundary: Option<String>,
    /// `"rings"` (default for d ≤ 3) or `"stuck-face"` (default above): how a round the
    /// roadmap failed refines ([`Refinement`]).
    pub refinement: Option<String>,
    /// Whether the cells the roadmap got stuck between draw more samples before a failed
    /// round refines (default true).
    pub densify: Option<bool>,
    /// Whether faces between coarse cells that geometry certifies in collision are cut
    /// from the cell graph (default true).
    pub walls: Option<bool>,
}

/// How a round whose roadmap could not follow the channel refines.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub enum Refinement {
    /// The channel's mixed cells, the pair the roadmap got stuck between and the
    /// inhomogeneous and leaky cells in rings around the channel, the rings widening with
    /// every few failed rounds. Few rounds, but in 6-d the rings soon take in much of an
    /// obstacle's boundary (the medium peg of `scenes/peg_se3.toml` exhausts `max_cells`).
    /// The default for d ≤ 3.
    Rings,
    /// The channel's mixed cells, and the stuck pair split again and again towards their
    /// shared face, down to the finest level, keeping only the children that touch the
    /// face, are mixed and whose part of the face is not certified obstacle. Only a round
    /// stuck where an earlier round was stuck searches rings, one more for every three such
    /// rounds, and the rings add at most a tenth of the leaves there are, the cells nearest
    /// the stuck pair first. The fields count a mixed cell finer than the coarse level as
    /// leaking a quarter as much per level finer, so that a refined, partly free passage is
    /// not outweighed by coarse cells nobody has looked into. The default for d > 3: each
    /// round adds few cells, so a channel that slides along a wall takes more rounds than
    /// with [`Refinement::Rings`], but the tree stays small.
    StuckFace,
}

/// Finest supported level: cells of side 2^-20.
pub const LEVEL_LIMIT: u8 = 20;

/// Planner settings (the scene's `[planner]` table with defaults filled in).
#[derive(Clone, Debug, PartialEq)]
pub struct PlannerConfig {
    /// M: finest cells have side 2^-M.
    pub max_level: u8,
    /// Leaves with |T| strictly below this are inhomogeneous (the "interval around 0" of
    /// the paper): split while coarse, and near the channel where it needs them.
    pub split_transparency: f64,
    /// Samples drawn in each leaf (while its subsequence lasts).
    pub samples_per_cell: u64,
    /// Jitter seed; `None` puts samples at the centres of the sampling grid's cells (the
    /// grid of side 2^-R, R = M + ceil(12/d), finer than the finest cells).
    pub jitter: Option<u64>,
    /// Linear solver name (see [`SOLVER_NAMES`]).
    pub solver: String,
    /// Solver tolerance on the eq. 6 residual.
    pub tolerance: f64,
    /// Iteration limit of iterative solvers.
    pub max_iterations: usize,
    /// Budget: largest number of leaves.
    pub max_cells: usize,
    /// Budget: largest number of refinement rounds.
    pub max_rounds: usize,
    /// Leaves coarser than this are split whatever their transparency.
    pub min_level: u8,
    /// What lies beyond the cube's faces.
    pub boundary: Boundary,
    /// How failed rounds refine.
    pub refinement: Refinement,
    /// Whether the pair of cells the roadmap got stuck between first draws more samples
    /// and the roadmap tries the same channel again, before a failed round refines.
    pub densify: bool,
    /// Whether faces between two cells coarser than the finest level that geometry
    /// certifies in collision are cut from the cell graph, so that the fields do not
    /// conduct through them ([`crate::plan::graph::CellGraph::cut`]).
    pub walls: bool,
}

/// Default minimum level: a few dozen cells to start from in the plane, the 2^d children
/// of the root in higher dimension.
pub fn default_min_level(d: usize) -> u8 {
    (6 / d.max(1)).clamp(1, 3) as u8
}

/// Default maximum level for dimension d: 7 in the plane, coarser in higher dimension.
pub fn default_max_level(d: usize) -> u8 {
    (24 / d.max(1)).clamp(2, 7) as u8
}

impl PlannerConfig {
    /// Defaults for dimension `d`.
    pub fn defaults(d: usize) -> Self {
        PlannerConfig {
            max_level: default_max_level(d),
            split_transparency: 0.9,
            samples_per_cell: (4u64 << d).min(64),
            jitter: Some(1),
            // Direct in the plane and in 3-d; in higher dimension the factor fills in badly
            // (measured: `hfguide bench scenes/bench/*.toml`) and CG preconditioned by
            // diagonal incomplete Cholesky wins: IC(0)'s iteration count at one matrix-vector
            // product per step and a set-up 5-20x cheaper than IC(0)'s.
            solver: if d <= 3 { "cholesky" } else { "cg-dic" }.into(),
            tolerance: 1e-12,
            max_iterations: 1_000_000,
            max_cells: 2_000_000,
            // Focused rounds are cheap (a few hundred new cells each), and a channel that
            // slides along a wall, one coarse mixed cell per round, takes a few hundred of
            // them in 6-d (the 5-d window of `scenes/bench/window_6d_130k.toml`: 225 rounds
            // with `refinement = "stuck-face"`).
            max_rounds: 1000,
            min_level: default_min_level(d),
            boundary: Boundary::Obstacle,
            // In the plane and in 3-d a split makes at most 7 cells and the rings' breadth
            // costs less than the rounds it saves (each round factorises HF1 afresh:
            // `zigzag_3d` plans in 28 rounds, 5.8 s, with the rings (25 rounds with
            // `walls = false`) and 429 rounds, 78 s, without); in 6-d a split makes 63 cells
            // of 64 samples each and the rings take in much of the C-obstacle's boundary
            // (`bend_corridor_3d`: 1.2*10^6 leaves with them, measured with `walls = false`,
            // 91,099 without; the SE(3) peg exhausts max_cells with them).
            refinement: if d <= 3 {
                Refinement::Rings
            } else {
                Refinement::StuckFace
            },
            densify: true,
            walls: true,
        }
    }

    /// Fills defaults and validates; an error names the key and says what is wrong.
    pub fn from_keys(keys: &PlannerKeys, d: usize) -> Result<Self, (String, String)> {
        let mut c = PlannerConfig::defaults(d);
        let bad = |field: &str, message: String| Err((field.to_string(), message));
        if let Some(m) = keys.max_level {
            if !(1..=LEVEL_LIMIT as i64).contains(&m) {
                return bad("max_level", format!("= {m} is outside 1..={LEVEL_LIMIT}"));
            }
            c.max_level = m as u8;
        }
        if let Some(t) = keys.split_transparency {
            if !(0.0..=1.0).contains(&t) {
                return bad("split_transparency", format!("= {t} is outside [0, 1]"));
            }
            c.split_transparency = t;
        }
        if let Some(k) = keys.samples_per_cell {
            if !(1..=1 << 16).contains(&k) {
                return bad("samples_per_cell", format!("= {k} is outside 1..=65536"));
            }
            c.samples_per_cell = k as u64;
        }
        match (keys.jitter, keys.seed) {
            (Some(false), _) => c.jitter = None,
            (_, Some(seed)) => c.jitter = Some(seed),
            _ => {}
        }
        if let Some(s) = &keys.solver {
            check_solver(s).map_err(|m| ("solver".to_string(), m))?;
            c.solver = s.clone();
        }
        if let Some(t) = keys.tolerance {
            if !(t > 0.0 && t <= 1e-9) {
                return bad("tolerance", format!("= {t} must lie in (0, 1e-9]"));
            }
            c.tolerance = t;
        }
        if let Some(k) = keys.max_iterations {
            if k < 1 {
                return bad("max_iterations", format!("= {k} must be at least 1"));
            }
            c.max_iterations = k as usize;
        }
        if let Some(k) = keys.max_cells {
            if k < 1 {
                return bad("max_cells", format!("= {k} must be at least 1"));
            }
            c.max_cells = k as usize;
        }
        if let Some(k) = keys.max_rounds {
            if k < 1 {
                return bad("max_rounds", format!("= {k} must be at least 1"));
            }
            c.max_rounds = k as usize;
        }
        if let Some(m) = keys.min_level {
            if !(0..=c.max_level as i64).contains(&m) {
                return bad(
                    "min_level",
                    format!("= {m} is outside 0..=max_level ({})", c.max_level),
                );
            }
            c.min_level = m as u8;
        }
        c.min_level = c.min_level.min(c.max_level);
        if let Some(b) = &keys.boundary {
            c.boundary = match b.as_str() {
                "obstacle" => Boundary::Obstacle,
                "free" => Boundary::Free,
                other => {
                    return bad(
                        "boundary",
                        format!("= {other:?} is neither \"obstacle\" nor \"free\""),
                    )
                }
            };
        }
        if let Some(r) = &keys.refinement {
            c.refinement = match r.as_str() {
                "rings" => Refinement::Rings,
                "stuck-face" => Refinement::StuckFace,
                other => {
                    return bad(
                        "refinement",
                        format!("= {other:?} is neither \"rings\" nor \"stuck-face\""),
                    )
                }
            };
        }
        if let Some(b) = keys.densify {
            c.densify = b;
        }
        if let Some(b) = keys.walls {
            c.walls = b;
        }
        Ok(c)
    }

    /// The solver parameters for this configuration.
    pub fn solve_params(&self) -> SolveParams {
        SolveParams {
            tolerance: self.tolerance,
            max_iterations: self.max_iterations,
            ..SolveParams::default()
        }
    }

    /// Approximate bytes one leaf costs (tree node, samples, graph, matrix, factor).
    pub fn bytes_per_cell(&self, d: usize) -> u64 {
        let node = std::mem::size_of::<crate::plan::tree::Node>() as u64 + 8;
        let samples = self.samples_per_cell.div_ceil(64) * 8;
        let graph_and_matrix = 2 * d as u64 * 3 * 16 + 64;
        node + samples + graph_and_matrix
    }

    /// Refuses resolutions that cannot fit this machine. The planner resolves the
    /// obstacle boundary to M-cells only along the channel it follows: at least a tube
    /// 2^M finest cells long, each split with its 2d face neighbours into 2^d children,
    /// and never more than the whole boundary of (d-1)-measure `boundary`. When even that
    /// needs more memory than is available, `max_level` is absurd; so is a `min_level`
    /// whose uniform split (up to `max_cells` of it) does not fit. (The `max_cells`
    /// budget is enforced while planning, as an outcome.)
    pub fn check_resources(&self, d: usize, boundary: f64) -> Result<(), String> {
        // Every cell coarser than min_level is split, whatever the scene (beyond
        // `max_cells` that is the planner's budget outcome; beyond memory, absurd).
        let forced = 2f64.powi(d as i32 * self.min_level as i32);
        let per_cell = self.bytes_per_cell(d) as f64;
        let available = available_memory_bytes().unwrap_or(u64::MAX) as f64;
        if forced.min(self.max_cells as f64) * per_cell > available {
            return Err(format!(
                "min_level = {} is absurd for this machine: it splits the cube into 2^{} = \
                 {forced:.1e} cells before any planning ({:.1} GiB at {per_cell} bytes per \
                 cell) but {:.1} GiB of memory is available; lower min_level",
                self.min_level,
                d * self.min_level as usize,
                forced * per_cell / 2f64.powi(30),
                available / 2f64.powi(30)
            ));
        }
        let m = self.max_level as i32;
        let whole = boundary * 2f64.powi((d as i32 - 1) * m);
        let tube = 2f64.powi(m) * 2f64.powi(d as i32) * (2 * d + 1) as f64;
        let estimate = whole.min(tube);
        if estimate * per_cell > available {
            return Err(format!(
                "max_level = {} is absurd for this scene in {d} dimensions: resolving a channel \
                 through the obstacle boundary to side 2^-{} needs about {:.1e} cells ({:.1} GiB \
                 at {} bytes per cell) but {:.1} GiB of memory is available; lower max_level",
                self.max_level,
                self.max_level,
                estimate,
                estimate * per_cell / 2f64.powi(30),
                per_cell,
                available / 2f64.powi(30)
            ));
        }
        Ok(())
    }
}

/// Checks a solver name against the solvers crate.
pub fn check_solver(name: &str) -> Result<(), String> {
    if SOLVER_NAMES.contains(&name) {
        Ok(())
    } else {
        Err(format!(
            "= {name:?} is not a known solver (known: {})",
            SOLVER_NAMES.join(", ")
        ))
    }
}

/// MemAvailable from /proc/meminfo, if readable.
fn available_memory_bytes() -> Option<u64> {
    let text = std::fs::read_to_string("/proc/meminfo").ok()?;
    let line = text.lines().find(|l| l.starts_with("MemAvailable:"))?;
    let kib: u64 = line.split_whitespace().nth(1)?.parse().ok()?;
    Some(kib * 1024)
}
