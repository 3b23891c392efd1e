//! Scene files (TOML): what to plan, in which C-space, with which planner settings.
//!
//! The `kind` key selects the scene type. `cspace` gives obstacles directly in the unit
//! cube `[0,1]^d` as closed axis-aligned boxes. Other kinds (a rigid part in SE(3), a
//! robot's joint space) map their configurations to the unit cube and provide their own
//! [`ValidityChecker`]; the planner only ever sees unit-cube coordinates.

use std::path::{Path, PathBuf};

use serde::Deserialize;

pub mod cspace;
pub mod rigid;
pub mod robot;

use crate::plan::config::{PlannerConfig, PlannerKeys};
use crate::space::boxes::BoxObstacles;
use crate::space::workspace::MIN_RESOLUTION;
use crate::space::ValidityChecker;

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

    /// The (d-1)-measure of the C-obstacle boundary inside the cube, for the memory
    /// estimate of [`PlannerConfig::check_resources`]. Exact for `cspace` boxes; the
    /// boundary of a workspace scene is not known in advance, so half a unit is assumed,
    /// as for one wall across the cube.
    pub fn obstacle_boundary_measure(&self) -> f64 {
        match &self.space {
            Space::CSpace(boxes) => boxes.boxes().iter().map(|b| b.boundary_measure()).sum(),
            Space::Rigid(_) | Space::Robot(_) => 0.5,
        }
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

/// A TOML syntax or type error in `path`, with toml's multi-line message trimmed to a
/// compact one that still carries line and column.
fn toml_error(err: &toml::de::Error, path: &Path) -> SceneError {
    SceneError::Toml {
        path: path.to_path_buf(),
        message: err.to_string().trim_end().to_string(),
    }
}

/// An invalid value at `field` of the scene file `path`.
fn invalid(path: &Path, field: &str, message: String) -> SceneError {
    SceneError::Invalid {
        path: path.to_path_buf(),
        field: field.to_string(),
        message,
    }
}

/// Turns a shape error (field, message) into the scene's, its field under `prefix`.
fn shape_error<'a>(path: &'a Path, prefix: &str) -> impl Fn((String, String)) -> SceneError + 'a {
    let prefix = prefix.to_string();
    move |(field, message)| invalid(path, &format!("{prefix}{field}"), message)
}

/// The motion resolution ε (m) of a workspace scene: `given`, or `default`; checked.
fn motion_resolution(path: &Path, given: Option<f64>, default: f64) -> Result<f64, SceneError> {
    let epsilon = given.unwrap_or(default);
    if !(epsilon.is_finite() && (MIN_RESOLUTION..=1.0).contains(&epsilon)) {
        return Err(invalid(
            path,
            "motion_resolution",
            format!(
                "= {epsilon} must be a length between {MIN_RESOLUTION:e} m and 1 m (finer \
                 checks would take billions of collision queries per motion)"
            ),
        ));
    }
    Ok(epsilon)
}

/// The validated `[planner]` settings for dimension `d`.
fn planner_config(keys: &PlannerKeys, d: usize, path: &Path) -> Result<PlannerConfig, SceneError> {
    PlannerConfig::from_keys(keys, d)
        .map_err(|(field, message)| invalid(path, &format!("planner.{field}"), message))
}

/// The scene's `name`, or the file stem when the file gives none. A name labels outputs
/// (plan.json, bench logs and their file names), so it must hold more than whitespace, and
/// no line break.
fn scene_name(name: Option<String>, path: &Path) -> Result<String, SceneError> {
    match name {
        None => Ok(path
            .file_stem()
            .map(|s| s.to_string_lossy().into_owned())
            .unwrap_or_else(|| "scene".into())),
        Some(n) if n.trim().is_empty() => Err(invalid(
            path,
            "name",
            format!("= {n:?} is empty: give the scene a name, or leave the key out"),
        )),
        Some(n) if n.chars().any(char::is_control) => Err(invalid(
            path,
            "name",
            format!("= {n:?} holds a control character (a line break or tab)"),
        )),
        Some(n) => Ok(n),
    }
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
        let invalid = |field: &str, message: String| SceneError::Invalid {
            path: path.to_path_buf(),
            field: field.to_string(),
            message,
        };
        let head: KindOnly = toml::from_str(text).map_err(|e| toml_error(&e, path))?;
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
            "cspace" => cspace::parse(text, path),
            "rigid" => rigid::parse(text, path),
            "robot" => robot::parse(text, path),
            other => Err(invalid(
                "kind",
                format!(
                    "= {other:?} is not a known scene kind (known: {})",
                    KINDS.join(", ")
                ),
            )),
        }
    }
}
