//! `plan.json`: the written form of a plan (README, section `plan.json`).
//!
//! Coordinates are unit-cube C-space coordinates; floats are written at full precision
//! (shortest round-trip form). The file is deterministic: the same scene and settings give
//! the same bytes, so timings are only included on request.

use std::io::Write;
use std::path::{Path, PathBuf};

use serde::{Deserialize, Serialize};

use crate::plan::planner::{Plan, StageSeconds};
use crate::plan::roadmap::path_length;
use crate::plan::tree::Tree;

/// One leaf cell.
#[derive(Clone, Debug, Serialize, Deserialize, PartialEq)]
pub struct CellRecord {
    /// Leaf id (depth-first order).
    pub id: usize,
    /// Partition level m.
    pub level: u8,
    /// Lower corner.
    pub min: Vec<f64>,
    /// Side length 2^-m.
    pub size: f64,
    /// Transparency T (eq. 1).
    pub transparency: f64,
    /// HF1 value.
    pub hf1: f64,
    /// HF2 value.
    pub hf2: f64,
}

/// What the solver did for one field.
#[derive(Clone, Debug, Serialize, Deserialize, PartialEq)]
pub struct FieldReport {
    /// Unknowns of the system.
    pub unknowns: usize,
    /// Stored matrix entries.
    pub nnz: usize,
    /// Solver iterations.
    pub iterations: usize,
    /// Final scaled residual reported by the solver.
    pub residual: f64,
    /// Largest violation of eq. 4-6 over all cells.
    pub equation_residual: f64,
    /// Cost in matrix-vector-product equivalents.
    pub matvecs: f64,
}

/// Counters of the run.
#[derive(Clone, Debug, Serialize, Deserialize, PartialEq)]
pub struct StatsRecord {
    /// Samples drawn, start and goal included.
    pub samples: usize,
    /// Leaves.
    pub cells: usize,
    /// Solver name.
    pub solver: String,
    /// Seconds per stage (empty unless timings were requested).
    pub seconds: serde_json::Map<String, serde_json::Value>,
    /// Refinement rounds.
    pub rounds: usize,
    /// Local-planner checks.
    pub motion_checks: usize,
    /// Geometric queries of every kind: configurations checked (samples, the steps of
    /// checked motions, the path's fine re-check) and cell certifications.
    #[serde(default)]
    pub checks: u64,
    /// Times a cell the roadmap was stuck in drew more samples before anything was refined.
    #[serde(default)]
    pub densified: usize,
    /// Faces between coarse cells certified in collision and cut from the cell graph.
    #[serde(default)]
    pub walls: usize,
    /// Euclidean length of the path (unit-cube units).
    pub path_length: f64,
    /// HF1 solve report.
    pub hf1: FieldReport,
    /// HF2 solve report.
    pub hf2: FieldReport,
    /// The remedy applied when the configured solver's field failed validation (null if
    /// none was needed).
    #[serde(default)]
    pub remedy: Option<String>,
}

/// The whole `plan.json`.
#[derive(Clone, Debug, Serialize, Deserialize, PartialEq)]
pub struct PlanRecord {
    /// Scene name.
    pub scene: String,
    /// Scene kind.
    pub kind: String,
    /// Dimension d.
    pub dimension: usize,
    /// Maximum level M.
    pub max_level: u8,
    /// Start configuration.
    pub start: Vec<f64>,
    /// Goal configuration.
    pub goal: Vec<f64>,
    /// Every leaf once, by id.
    pub cells: Vec<CellRecord>,
    /// Cell ids from the start's cell to the goal's cell.
    pub channel: Vec<u32>,
    /// Face neighbours (cell ids, the smaller first) whose face was cut as a wall: in
    /// eq. 4 each counts for the other as a neighbour at U_H.
    #[serde(default)]
    pub walls: Vec<[u32; 2]>,
    /// Path from start to goal exactly.
    pub path: Vec<Vec<f64>>,
    /// Workspace kinds (`rigid`, `robot`): the path in scene units — x, y, z (m), roll,
    /// pitch, yaw (degrees), or joint angles (degrees) — all axes, fixed ones included.
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub path_physical: Option<Vec<Vec<f64>>>,
    /// Names of the `path_physical` columns, with units.
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub physical_axes: Option<Vec<String>>,
    /// The scene file's hash (16 hex digits, the FNV-1a hash of its canonical TOML that
    /// IPC publishes), so that a plan is matched to its scene and not only to its name.
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub scene_hash: Option<String>,
    /// Counters.
    pub stats: StatsRecord,
}

fn report(field: &crate::plan::harmonic::Field) -> FieldReport {
    FieldReport {
        unknowns: field.unknowns,
        nnz: field.nnz,
        iterations: field.info.iterations,
        residual: field.info.residual,
        equation_residual: field.equation_residual,
        matvecs: field.info.matvecs,
    }
}

/// The stage timings as a JSON object.
pub fn seconds_object(s: &StageSeconds) -> serde_json::Map<String, serde_json::Value> {
    match serde_json::to_value(s) {
        Ok(serde_json::Value::Object(map)) => map,
        _ => serde_json::Map::new(),
    }
}

impl PlanRecord {
    /// The record of `plan` over `tree`; `timings` adds the per-stage seconds.
    pub fn new(scene: &crate::scene::Scene, tree: &Tree, plan: &Plan, timings: bool) -> PlanRecord {
        let cells = (0..tree.leaf_count())
            .map(|id| CellRecord {
                id,
                level: tree.leaf(id).level,
                min: tree.cell_min(id),
                size: tree.cell_size(id),
                transparency: plan.transparency[id],
                hf1: plan.hf1.values[id],
                hf2: plan.hf2.values[id],
            })
            .collect();
        PlanRecord {
            scene: scene.name.clone(),
            kind: scene.kind().to_string(),
            dimension: scene.dimension,
            max_level: tree.max_level(),
            start: scene.start.clone(),
            goal: plan.goal.clone(),
            cells,
            channel: plan.channel.clone(),
            walls: plan.walls.clone(),
            path: plan.route.path.clone(),
            path_physical: scene
                .workspace()
                .map(|ws| plan.route.path.iter().map(|q| ws.physical(q)).collect()),
            physical_axes: scene.workspace().map(|ws| ws.physical_axes()),
            scene_hash: crate::ipc::scene_hash(&scene.source)
                .ok()
                .map(|h| format!("{h:016x}")),
            stats: StatsRecord {
                samples: plan.stats.samples,
                cells: plan.stats.cells,
                solver: plan.solver.clone(),
                seconds: if timings {
                    seconds_object(&plan.stats.seconds)
                } else {
                    serde_json::Map::new()
                },
                rounds: plan.stats.rounds,
                motion_checks: plan.stats.motion_checks,
                checks: plan.stats.checks,
                densified: plan.stats.densified,
                walls: plan.stats.walls,
                path_length: path_length(&plan.route.path),
                hf1: report(&plan.hf1),
                hf2: report(&plan.hf2),
                remedy: plan.stats.remedy.clone(),
            },
        }
    }
}

/// Writes `bytes` to `path` through a temporary file in the same directory, so that a
/// failure never leaves a half-written file behind.
pub fn write_atomically(path: &Path, bytes: &[u8]) -> std::io::Result<()> {
    let tmp = temp_path(path);
    let result = (|| {
        let mut f = std::fs::File::create(&tmp)?;
        f.write_all(bytes)?;
        f.sync_all()?;
        std::fs::rename(&tmp, path)
    })();
    if result.is_err() {
        let _ = std::fs::remove_file(&tmp);
    }
    result
}

/// A hidden temporary name beside `path`.
pub fn temp_path(path: &Path) -> PathBuf {
    let name = path
        .file_name()
        .map(|n| n.to_string_lossy().into_owned())
        .unwrap_or_default();
    path.with_file_name(format!(".{name}.{}.tmp", std::process::id()))
}
