//! Parser of `kind = "rigid"` scenes (the format is documented in [`crate::space::rigid`]).

use std::path::Path;

use parry3d_f64::math::Vector;
use serde::Deserialize;

use super::{
    invalid, motion_resolution, planner_config, scene_name, shape_error, toml_error, Scene,
    SceneError, Space,
};
use crate::plan::config::PlannerKeys;
use crate::space::rigid::{RigidSpace, AXES, DEFAULT_RESOLUTION};
use crate::space::workspace::shape::vec3;
use crate::space::workspace::{Axes, Body, Obstacles, Piece, ShapeKeys};

#[derive(Deserialize)]
#[serde(deny_unknown_fields)]
struct RigidFile {
    #[allow(dead_code)]
    kind: String,
    name: Option<String>,
    position_min: Vec<f64>,
    position_max: Vec<f64>,
    roll_deg: Vec<f64>,
    pitch_deg: Vec<f64>,
    yaw_deg: Vec<f64>,
    motion_resolution: Option<f64>,
    start: PoseKeys,
    goal: PoseKeys,
    #[serde(default)]
    planner: PlannerKeys,
    #[serde(default)]
    part: Vec<ShapeKeys>,
    #[serde(default)]
    obstacle: Vec<ShapeKeys>,
}

/// A pose in a scene file: position (m) and roll, pitch, yaw (degrees).
#[derive(Deserialize, Debug, Clone)]
#[serde(deny_unknown_fields)]
pub struct PoseKeys {
    /// Position (m).
    pub position: Vec<f64>,
    /// Roll, pitch, yaw (degrees).
    #[serde(default)]
    pub rpy_deg: Option<Vec<f64>>,
}

/// Builds the shape tables `table[k]` into pieces, naming the key on error.
pub fn build_pieces(
    keys: &[ShapeKeys],
    table: &str,
    base: &Path,
    path: &Path,
) -> Result<Vec<Piece>, SceneError> {
    keys.iter()
        .enumerate()
        .map(|(k, s)| {
            s.build(base)
                .map_err(|(field, message)| SceneError::Invalid {
                    path: path.to_path_buf(),
                    field: format!("{table}[{k}].{field}"),
                    message,
                })
        })
        .collect()
}

/// The directory that relative file names in the scene refer to.
pub fn base_dir(path: &Path) -> &Path {
    path.parent().unwrap_or(Path::new("."))
}

/// Parses a `kind = "rigid"` scene.
pub fn parse(text: &str, path: &Path) -> Result<Scene, SceneError> {
    let file: RigidFile = toml::from_str(text).map_err(|e| toml_error(&e, path))?;
    let invalid = |field: &str, message: String| invalid(path, field, message);
    let pmin = vec3("position_min", &file.position_min).map_err(shape_error(path, ""))?;
    let pmax = vec3("position_max", &file.position_max).map_err(shape_error(path, ""))?;
    for i in 0..3 {
        if pmin[i] > pmax[i] {
            return Err(invalid(
                "position_min",
                format!(
                    "[{i}] = {} is greater than position_max[{i}] = {}",
                    pmin[i], pmax[i]
                ),
            ));
        }
    }
    let mut lo = vec![pmin.x, pmin.y, pmin.z];
    let mut hi = vec![pmax.x, pmax.y, pmax.z];
    for (key, range, limit) in [
        ("roll_deg", &file.roll_deg, 180.0),
        ("pitch_deg", &file.pitch_deg, 90.0),
        ("yaw_deg", &file.yaw_deg, 180.0),
    ] {
        if range.len() != 2 || range.iter().any(|x| !x.is_finite()) {
            return Err(invalid(
                key,
                format!("= {range:?} must be [low, high] in degrees"),
            ));
        }
        if range[0] > range[1] || range[0] < -limit || range[1] > limit {
            return Err(invalid(
                key,
                format!("= {range:?} must be an increasing range within ±{limit}°"),
            ));
        }
        lo.push(range[0].to_radians());
        hi.push(range[1].to_radians());
    }
    let axes = Axes::new(lo, hi);
    if axes.dimension() == 0 {
        return Err(invalid(
            "position_min",
            "and every angle range fix all six axes: nothing to plan".into(),
        ));
    }
    let epsilon = motion_resolution(path, file.motion_resolution, DEFAULT_RESOLUTION)?;
    if file.part.is_empty() {
        return Err(invalid(
            "part",
            "is missing: give the moving part as one or more [[part]] shapes".into(),
        ));
    }
    let base = base_dir(path);
    let body = Body::new(build_pieces(&file.part, "part", base, path)?);
    let obstacles = Obstacles::new(build_pieces(&file.obstacle, "obstacle", base, path)?);
    let space = RigidSpace::new(axes, body, obstacles, epsilon);

    let mut ends = Vec::new();
    for (key, pk) in [("start", &file.start), ("goal", &file.goal)] {
        let in_key = shape_error(path, &format!("{key}."));
        let pos = vec3("position", &pk.position).map_err(&in_key)?;
        let rpy = match &pk.rpy_deg {
            Some(r) => vec3("rpy_deg", r).map_err(&in_key)?,
            None => Vector::ZERO,
        };
        let p = [
            pos.x,
            pos.y,
            pos.z,
            rpy.x.to_radians(),
            rpy.y.to_radians(),
            rpy.z.to_radians(),
        ];
        if let Some(a) = space.axes.outside(&p) {
            // Values as written in the file (degrees), not converted back.
            let given = [pos.x, pos.y, pos.z, rpy.x, rpy.y, rpy.z];
            let ranges = [
                [pmin.x, pmax.x],
                [pmin.y, pmax.y],
                [pmin.z, pmax.z],
                [file.roll_deg[0], file.roll_deg[1]],
                [file.pitch_deg[0], file.pitch_deg[1]],
                [file.yaw_deg[0], file.yaw_deg[1]],
            ];
            let field = if a < 3 {
                format!("{key}.position")
            } else {
                format!("{key}.rpy_deg")
            };
            let (value, lo, hi) = (given[a], ranges[a][0], ranges[a][1]);
            let box_name = if a < 3 {
                "the position box position_min..position_max"
            } else {
                ["roll_deg", "pitch_deg", "yaw_deg"][a - 3]
            };
            return Err(invalid(
                &field,
                format!(
                    "has {} = {value} outside {box_name} = [{lo}, {hi}]",
                    AXES[a]
                ),
            ));
        }
        if let Some(k) = space.hit(&RigidSpace::pose(&p)) {
            return Err(invalid(
                key,
                format!(
                    "= position {:?}, rpy_deg {:?}: the part collides with obstacle[{k}]",
                    pk.position,
                    [rpy.x, rpy.y, rpy.z]
                ),
            ));
        }
        ends.push(space.axes.unit(&p));
    }
    let d = space.axes.dimension();
    let planner = planner_config(&file.planner, d, path)?;
    let goal = ends.pop().unwrap_or_default();
    let start = ends.pop().unwrap_or_default();
    Ok(Scene {
        name: scene_name(file.name, path)?,
        source: path.to_path_buf(),
        dimension: d,
        start,
        goal,
        planner,
        space: Space::Rigid(Box::new(space)),
    })
}
