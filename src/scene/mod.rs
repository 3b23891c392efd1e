//! Scene files (TOML): what to plan, in which C-space, with which planner settings.
//!
//! The `kind` key selects the scene type. `cspace` gives obstacles directly in the unit
//! cube [0,1]^d as closed axis-aligned boxes. Other kinds (a rigid part in SE(3), a
//! robot's joint space) map their configurations to the unit cube and provide their own
//! [`ValidityChecker`]; the planner only ever sees unit-cube coordinates.

use std::path::{Path, PathBuf};

use serde::Deserialize;

use crate::plan::planner::PlannerConfig;
use crate::space::boxes::{AaBox, BoxObstacles};
use crate::space::ValidityChecker;
use crate::space::MAX_DIM;

/// Scene kinds this version understands.
pub const KINDS: &[&str] = &["cspace", "rigid", "robot"];

/// A scene loaded and validated.
#[derive(Clone, Debug)]
pub struct Scene {
    /// Scene name (the `name` key, or the file stem).
    pub name: String,
    /// The file it was read from (for messages).
    pub source: PathBuf,
    /// C-space dimension d.
    pub dimension: usize,
    /// Start configuration, unit-cube coordinates.
    pub start: Vec<f64>,
    /// Goal configuration, unit-cube coordinates.
    pub goal: Vec<f64>,
    /// Planner settings, defaults filled in.
    pub planner: PlannerConfig,
    /// What the C-space contains.
    pub space: Space,
}

/// The C-space contents of each scene kind.
#[derive(Clone, Debug)]
pub enum Space {
    /// `kind = "cspace"`: obstacles as boxes in the unit cube.
    CSpace(BoxObstacles),
    /// `kind = "rigid"`: a part in SE(3) among obstacles ([`crate::space::rigid`]).
    Rigid(Box<crate::space::rigid::RigidSpace>),
    /// `kind = "robot"`: a serial robot's joint space ([`crate::space::robot::space`]).
    Robot(Box<crate::space::robot::space::RobotSpace>),
}

impl Scene {
    /// The validity checker of the scene's C-space.
    pub fn checker(&self) -> &dyn ValidityChecker {
        match &self.space {
            Space::CSpace(boxes) => boxes,
            Space::Rigid(s) => s.as_ref(),
            Space::Robot(s) => s.as_ref(),
        }
    }

    /// The 3-d workspace of the `rigid` and `robot` kinds (physical units, geometry).
    pub fn workspace(&self) -> Option<&dyn crate::space::workspace::Workspace> {
        match &self.space {
            Space::CSpace(_) => None,
            Space::Rigid(s) => Some(s.as_ref()),
            Space::Robot(s) => Some(s.as_ref()),
        }
    }

    /// Re-checks a unit-cube path at a physical resolution four times finer than the
    /// planner's (workspace kinds; `cspace` paths are checked exactly by the planner).
    /// Returns the first segment that fails.
    pub fn recheck_path(&self, path: &[Vec<f64>]) -> Result<(), String> {
        let Some(ws) = self.workspace() else {
            return Ok(());
        };
        let eps = ws.resolution() / 4.0;
        for (k, w) in path.windows(2).enumerate() {
            if !ws.motion_free_within(&w[0], &w[1], eps) {
                return Err(format!(
                    "path segment {k} ({:?} to {:?}) collides when re-checked at {eps:.2e} m",
                    ws.physical(&w[0]),
                    ws.physical(&w[1])
                ));
            }
        }
        Ok(())
    }

    /// The scene kind as written in the file.
    pub fn kind(&self) -> &'static str {
        match self.space {
            Space::CSpace(_) => "cspace",
            Space::Rigid(_) => "rigid",
            Space::Robot(_) => "robot",
        }
    }
}

/// Why a scene could not be loaded. Every variant names the file.
#[derive(Debug, thiserror::Error)]
pub enum SceneError {
    /// The file could not be read.
    #[error("cannot read scene {path}: {source}")]
    Io {
        /// The file.
        path: PathBuf,
        /// The I/O error.
        source: std::io::Error,
    },
    /// The TOML is malformed or a key has the wrong type or is unknown.
    #[error("{path}: {message}")]
    Toml {
        /// The file.
        path: PathBuf,
        /// The parser's message, with line and column.
        message: String,
    },
    /// A value is out of range or inconsistent with the others.
    #[error("{path}: {field} {message}")]
    Invalid {
        /// The file.
        path: PathBuf,
        /// The offending key, e.g. `obstacle[2].min` or `planner.max_level`.
        field: String,
        /// What is wrong with it, including the value.
        message: String,
    },
}

#[derive(Deserialize)]
struct KindOnly {
    kind: Option<toml::Value>,
}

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
}

#[derive(Deserialize)]
#[serde(deny_unknown_fields)]
struct CSpaceFile {
    #[allow(dead_code)]
    kind: String,
    name: Option<String>,
    dimension: i64,
    start: Vec<f64>,
    goal: Vec<f64>,
    #[serde(default)]
    planner: PlannerKeys,
    #[serde(default)]
    obstacle: Vec<BoxFile>,
}

#[derive(Deserialize)]
#[serde(deny_unknown_fields)]
struct BoxFile {
    min: Vec<f64>,
    max: Vec<f64>,
}

/// Trims toml's multi-line message to a compact one that still carries line and column.
fn toml_message(err: &toml::de::Error) -> String {
    err.to_string().trim_end().to_string()
}

impl Scene {
    /// Reads and validates a scene file.
    pub fn load(path: &Path) -> Result<Scene, SceneError> {
        let text = std::fs::read_to_string(path).map_err(|source| SceneError::Io {
            path: path.to_path_buf(),
            source,
        })?;
        Scene::parse(&text, path)
    }

    /// Parses and validates scene text; `path` is used for messages and the default name.
    pub fn parse(text: &str, path: &Path) -> Result<Scene, SceneError> {
        let toml_err = |e: toml::de::Error| SceneError::Toml {
            path: path.to_path_buf(),
            message: toml_message(&e),
        };
        let invalid = |field: &str, message: String| SceneError::Invalid {
            path: path.to_path_buf(),
            field: field.to_string(),
            message,
        };
        let head: KindOnly = toml::from_str(text).map_err(toml_err)?;
        let kind = match head.kind {
            None => {
                return Err(invalid(
                    "kind",
                    format!("is missing (one of: {})", KINDS.join(", ")),
                ))
            }
            Some(toml::Value::String(s)) => s,
            Some(other) => return Err(invalid("kind", format!("must be a string, got {other}"))),
        };
        match kind.as_str() {
            "cspace" => {
                let file: CSpaceFile = toml::from_str(text).map_err(toml_err)?;
                Scene::from_cspace(file, path)
            }
            "rigid" => crate::space::rigid::parse(text, path),
            "robot" => crate::space::robot::space::parse(text, path),
            other => Err(invalid(
                "kind",
                format!(
                    "= {other:?} is not a known scene kind (known: {})",
                    KINDS.join(", ")
                ),
            )),
        }
    }

    fn from_cspace(file: CSpaceFile, path: &Path) -> Result<Scene, SceneError> {
        let invalid = |field: String, message: String| SceneError::Invalid {
            path: path.to_path_buf(),
            field,
            message,
        };
        if !(1..=MAX_DIM as i64).contains(&file.dimension) {
            return Err(invalid(
                "dimension".into(),
                format!("= {} is outside 1..={MAX_DIM}", file.dimension),
            ));
        }
        let d = file.dimension as usize;
        let check_len = |field: String, v: &[f64]| -> Result<(), SceneError> {
            if v.len() != d {
                return Err(invalid(
                    field,
                    format!("has {} values but dimension = {d}", v.len()),
                ));
            }
            if let Some(x) = v.iter().find(|x| !x.is_finite()) {
                return Err(invalid(field, format!("holds a non-finite value {x}")));
            }
            Ok(())
        };
        check_len("start".into(), &file.start)?;
        check_len("goal".into(), &file.goal)?;
        let mut boxes = Vec::with_capacity(file.obstacle.len());
        for (k, b) in file.obstacle.iter().enumerate() {
            check_len(format!("obstacle[{k}].min"), &b.min)?;
            check_len(format!("obstacle[{k}].max"), &b.max)?;
            if let Some(i) = (0..d).find(|&i| b.min[i] > b.max[i]) {
                return Err(invalid(
                    format!("obstacle[{k}]"),
                    format!(
                        "has min[{i}] = {} greater than max[{i}] = {}",
                        b.min[i], b.max[i]
                    ),
                ));
            }
            boxes.push(AaBox {
                min: b.min.clone(),
                max: b.max.clone(),
            });
        }
        for (field, q) in [("start", &file.start), ("goal", &file.goal)] {
            if let Some(i) = (0..d).find(|&i| !(0.0..=1.0).contains(&q[i])) {
                return Err(invalid(
                    field.into(),
                    format!(
                        "= {q:?} lies outside the unit cube (coordinate {i} = {})",
                        q[i]
                    ),
                ));
            }
            if let Some(k) = boxes.iter().position(|b| b.contains(q)) {
                return Err(invalid(
                    field.into(),
                    format!("= {q:?} lies inside obstacle[{k}] (boxes are closed)"),
                ));
            }
        }
        let planner = PlannerConfig::from_keys(&file.planner, d)
            .map_err(|(field, message)| invalid(format!("planner.{field}"), message))?;
        let name = file.name.unwrap_or_else(|| {
            path.file_stem()
                .map(|s| s.to_string_lossy().into_owned())
                .unwrap_or_else(|| "scene".into())
        });
        Ok(Scene {
            name,
            source: path.to_path_buf(),
            dimension: d,
            start: file.start,
            goal: file.goal,
            planner,
            space: Space::CSpace(BoxObstacles::new(d, boxes)),
        })
    }
}
