//! `plan.json`: the written form of a plan (README, section `plan.json`).
//!
//! Coordinates are unit-cube C-space coordinates; floats are written at full precision
//! (shortest round-trip form). The file is deterministic: the same scene and settings give
//! the same bytes, so timings are only included on request.

use std::io::Write;
use std::path::{Path, PathBuf};

use rayon::prelude::*;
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

/// Cells encoded by one task of [`write_pretty`].
const CELLS_PER_TASK: usize = 1024;
/// Tasks in one batch of [`write_pretty`] (about 2 MB of text).
const TASKS_PER_BATCH: usize = 8;

/// Writes `record` as `serde_json::to_writer_pretty` does, byte for byte, with the cells
/// (nearly all of a large file: 10^5 cells are about 25 MB) encoded on rayon's pool in
/// batches, each while the one before it is written: two batches of text are held at a
/// time, whatever the file's size.
pub fn write_pretty(mut record: PlanRecord, out: &mut dyn Write) -> std::io::Result<()> {
    let cells = std::mem::take(&mut record.cells);
    let frame = serde_json::to_vec_pretty(&record)?;
    // The key at depth one, its array empty. A JSON string holds no raw newline, so this is
    // the record's own key whatever the scene's name.
    const EMPTY: &[u8] = b"\n  \"cells\": []";
    let at = frame
        .windows(EMPTY.len())
        .position(|w| w == EMPTY)
        .ok_or_else(|| std::io::Error::other("plan.json: no cells key in the encoded record"))?;
    if cells.is_empty() {
        return out.write_all(&frame);
    }
    let open = at + EMPTY.len() - 1;
    out.write_all(&frame[..open])?;
    let mut ready: Vec<Vec<u8>> = Vec::new();
    for (b, batch) in cells.chunks(CELLS_PER_TASK * TASKS_PER_BATCH).enumerate() {
        let mut next = Ok(Vec::new());
        let written = rayon::in_place_scope(|s| {
            s.spawn(|_| {
                next = batch
                    .par_chunks(CELLS_PER_TASK)
                    .enumerate()
                    .map(|(k, chunk)| encode_cells(chunk, b == 0 && k == 0))
                    .collect();
            });
            ready.iter().try_for_each(|text| out.write_all(text))
        });
        written?;
        ready = next?;
    }
    ready.iter().try_for_each(|text| out.write_all(text))?;
    out.write_all(b"\n  ]")?;
    out.write_all(&frame[open + 1..])
}

/// `cells` as elements of the record's `cells` array: each on a new line, indented two
/// levels, after a comma unless it is the array's `first`.
fn encode_cells(cells: &[CellRecord], first: bool) -> std::io::Result<Vec<u8>> {
    let mut text = Vec::with_capacity(cells.len() * 320);
    for (k, cell) in cells.iter().enumerate() {
        if !(first && k == 0) {
            text.push(b',');
        }
        text.extend_from_slice(b"\n    ");
        serde_json::to_writer_pretty(Indented(&mut text), cell)?;
    }
    Ok(text)
}

/// Appends what is written, two levels (four spaces) deeper after every line break.
struct Indented<'a>(&'a mut Vec<u8>);

impl Write for Indented<'_> {
    fn write(&mut self, bytes: &[u8]) -> std::io::Result<usize> {
        for (k, line) in bytes.split(|&b| b == b'\n').enumerate() {
            if k > 0 {
                self.0.extend_from_slice(b"\n    ");
            }
            self.0.extend_from_slice(line);
        }
        Ok(bytes.len())
    }

    fn flush(&mut self) -> std::io::Result<()> {
        Ok(())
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

#[cfg(test)]
mod tests {
    use super::*;

    fn field() -> FieldReport {
        FieldReport {
            unknowns: 3,
            nnz: 7,
            iterations: 2,
            residual: 1e-13,
            equation_residual: 2e-13,
            matvecs: 4.5,
        }
    }

    /// A record of `n` cells whose scene name holds what the cells' key looks like.
    fn record(n: usize) -> PlanRecord {
        let cells = (0..n)
            .map(|id| CellRecord {
                id,
                level: (id % 7) as u8,
                min: vec![id as f64 / 3.0, -0.0, 1e-300, 0.5],
                size: 0.125,
                transparency: -1.0 + id as f64 * 1e-5,
                hf1: (id as f64).sqrt() * 1e-80,
                hf2: -0.75,
            })
            .collect();
        PlanRecord {
            scene: "a\n  \"cells\": []\n  name".to_string(),
            kind: "cspace".to_string(),
            dimension: 4,
            max_level: 6,
            start: vec![0.1; 4],
            goal: vec![0.9; 4],
            cells,
            channel: vec![0, 2, 1],
            walls: vec![[0, 1]],
            path: vec![vec![0.1; 4], vec![0.9; 4]],
            path_physical: None,
            physical_axes: Some(vec!["x (m)".to_string()]),
            scene_hash: Some("0123456789abcdef".to_string()),
            stats: StatsRecord {
                samples: 10,
                cells: n,
                solver: "cg-dic".to_string(),
                seconds: serde_json::Map::new(),
                rounds: 1,
                motion_checks: 2,
                checks: 3,
                densified: 0,
                walls: 1,
                path_length: 1.6,
                hf1: field(),
                hf2: field(),
                remedy: None,
            },
        }
    }

    #[test]
    fn the_parallel_encoding_writes_what_serde_json_writes_byte_for_byte() {
        let batch = CELLS_PER_TASK * TASKS_PER_BATCH;
        for n in [
            0,
            1,
            2,
            CELLS_PER_TASK,
            CELLS_PER_TASK + 1,
            batch,
            2 * batch + 3,
        ] {
            let r = record(n);
            let expected = serde_json::to_vec_pretty(&r).unwrap();
            let mut written = Vec::new();
            write_pretty(r.clone(), &mut written).unwrap();
            assert!(written == expected, "{n} cells: the bytes differ");
            let back: PlanRecord = serde_json::from_slice(&written).unwrap();
            assert_eq!(back, r, "{n} cells");
        }
    }
}
