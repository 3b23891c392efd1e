//! Parser of `kind = "cspace"` scenes: obstacles given as boxes in the unit cube.

use std::path::Path;

use serde::Deserialize;

use super::{planner_config, scene_name, toml_error, Scene, SceneError, Space};
use crate::plan::config::PlannerKeys;
use crate::space::boxes::{AaBox, BoxObstacles};
use crate::space::MAX_DIM;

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

/// Parses a `kind = "cspace"` scene.
pub fn parse(text: &str, path: &Path) -> Result<Scene, SceneError> {
    let file: CSpaceFile = toml::from_str(text).map_err(|e| toml_error(&e, path))?;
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
    let planner = planner_config(&file.planner, d, path)?;
    let name = scene_name(file.name, path)?;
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
