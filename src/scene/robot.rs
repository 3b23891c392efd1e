//! Parser of `kind = "robot"` scenes (the format is documented in
//! [`crate::space::robot::space`]).

use std::path::Path;

use parry3d_f64::math::Pose;
use serde::Deserialize;

use super::rigid::{base_dir, build_pieces, PoseKeys};
use super::{default_name, toml_error, Scene, SceneError, Space};
use crate::plan::config::PlannerConfig;
use crate::plan::config::PlannerKeys;
use crate::space::robot::space::{RobotSpace, DEFAULT_RESOLUTION};
use crate::space::robot::Chain;
use crate::space::workspace::shape::pose_of;
use crate::space::workspace::{Axes, Obstacles, ShapeKeys, MIN_RESOLUTION};

#[derive(Deserialize)]
#[serde(deny_unknown_fields)]
struct RobotFile {
    #[allow(dead_code)]
    kind: String,
    name: Option<String>,
    urdf: String,
    base_position: Option<Vec<f64>>,
    base_rpy_deg: Option<Vec<f64>>,
    joint_range_deg: Option<Vec<Vec<f64>>>,
    motion_resolution: Option<f64>,
    start_deg: Vec<f64>,
    goal_deg: Option<Vec<f64>>,
    goal_tool: Option<GoalTool>,
    tcp: Option<PoseKeys>,
    #[serde(default)]
    planner: PlannerKeys,
    #[serde(default)]
    tool: Vec<ShapeKeys>,
    #[serde(default)]
    obstacle: Vec<ShapeKeys>,
}

#[derive(Deserialize)]
#[serde(deny_unknown_fields)]
struct GoalTool {
    position: Vec<f64>,
    rpy_deg: Option<Vec<f64>>,
    seed_deg: Option<Vec<f64>>,
}

/// Parses a `kind = "robot"` scene.
pub fn parse(text: &str, path: &Path) -> Result<Scene, SceneError> {
    let file: RobotFile = toml::from_str(text).map_err(|e| toml_error(&e, path))?;
    let invalid = |field: &str, message: String| SceneError::Invalid {
        path: path.to_path_buf(),
        field: field.to_string(),
        message,
    };
    let shape_err = |prefix: &'static str| {
        move |(field, message): (String, String)| SceneError::Invalid {
            path: path.to_path_buf(),
            field: format!("{prefix}{field}"),
            message,
        }
    };
    let base = base_dir(path);
    let mut chain = Chain::load(&base.join(&file.urdf)).map_err(|m| invalid("urdf", m))?;
    let n = chain.dof();
    let base_pose = pose_of(file.base_position.as_deref(), file.base_rpy_deg.as_deref())
        .map_err(shape_err("base_"))?;
    let mut lo: Vec<f64> = chain.joints.iter().map(|j| j.lower).collect();
    let mut hi: Vec<f64> = chain.joints.iter().map(|j| j.upper).collect();
    if let Some(ranges) = &file.joint_range_deg {
        if ranges.len() != n {
            return Err(invalid(
                "joint_range_deg",
                format!("has {} ranges but the robot has {n} joints", ranges.len()),
            ));
        }
        for (i, r) in ranges.iter().enumerate() {
            let j = &chain.joints[i];
            let (l, u) = (j.lower.to_degrees(), j.upper.to_degrees());
            if r.len() != 2 || !(r[0] <= r[1]) || r[0] < l - 1e-9 || r[1] > u + 1e-9 {
                return Err(invalid(
                    &format!("joint_range_deg[{i}]"),
                    format!(
                        "= {r:?} must be an increasing range within the limits of {:?}, [{l:.1}, {u:.1}]°",
                        j.name
                    ),
                ));
            }
            lo[i] = r[0].to_radians().max(j.lower);
            hi[i] = r[1].to_radians().min(j.upper);
        }
    }
    let axes = Axes::new(lo, hi);
    if axes.dimension() == 0 {
        return Err(invalid(
            "joint_range_deg",
            "fixes every joint: nothing to plan".into(),
        ));
    }
    let epsilon = file.motion_resolution.unwrap_or(DEFAULT_RESOLUTION);
    if !(epsilon.is_finite() && (MIN_RESOLUTION..=1.0).contains(&epsilon)) {
        return Err(invalid(
            "motion_resolution",
            format!(
                "= {epsilon} must be a length between {MIN_RESOLUTION:e} m and 1 m (finer \
                 checks would take billions of collision queries per motion)"
            ),
        ));
    }
    let tcp = match &file.tcp {
        Some(t) => pose_of(Some(&t.position), t.rpy_deg.as_deref()).map_err(shape_err("tcp."))?,
        None => Pose::IDENTITY,
    };
    let tool = build_pieces(&file.tool, "tool", base, path)?;
    let flange = chain.flange;
    if let Some(last) = chain.links.last_mut() {
        last.extend(tool.into_iter().map(|mut p| {
            p.pose = flange * p.pose;
            p
        }));
    }
    let obstacles = Obstacles::new(build_pieces(&file.obstacle, "obstacle", base, path)?);
    let space = RobotSpace::new(chain, base_pose, axes, tcp, obstacles, epsilon);

    let joints_of = |key: &str, v: &[f64]| -> Result<Vec<f64>, SceneError> {
        if v.len() != n {
            return Err(invalid(
                key,
                format!("has {} values but the robot has {n} joints", v.len()),
            ));
        }
        let q: Vec<f64> = v.iter().map(|x| x.to_radians()).collect();
        if let Some(i) = space.axes.outside(&q) {
            let j = &space.chain.joints[i];
            let from = if file.joint_range_deg.is_some() {
                "joint_range_deg"
            } else {
                "its URDF limits"
            };
            return Err(invalid(
                &format!("{key}[{i}]"),
                format!(
                    "= {}° is outside the range of joint {:?} ({from}: [{:.1}, {:.1}]°)",
                    v[i],
                    j.name,
                    space.axes.lo[i].to_degrees(),
                    space.axes.hi[i].to_degrees()
                ),
            ));
        }
        if let Some(why) = space.collision(&q) {
            return Err(invalid(key, format!("= {v:?}: {why}")));
        }
        Ok(q)
    };
    let start = joints_of("start_deg", &file.start_deg)?;
    let goal = match (&file.goal_deg, &file.goal_tool) {
        (Some(g), None) => joints_of("goal_deg", g)?,
        (None, Some(gt)) => {
            let target = pose_of(Some(&gt.position), gt.rpy_deg.as_deref())
                .map_err(shape_err("goal_tool."))?;
            let seed = match &gt.seed_deg {
                Some(s) if s.len() == n => s.iter().map(|x| x.to_radians()).collect(),
                Some(s) => {
                    return Err(invalid(
                        "goal_tool.seed_deg",
                        format!("has {} values but the robot has {n} joints", s.len()),
                    ))
                }
                None => start.clone(),
            };
            let q = space
                .solve_ik(&target, &seed)
                .map_err(|m| invalid("goal_tool", m))?;
            let deg: Vec<f64> = q.iter().map(|x| x.to_degrees()).collect();
            joints_of("goal_tool", &deg)?
        }
        (Some(_), Some(_)) => {
            return Err(invalid(
                "goal_deg",
                "and goal_tool are both given; give one".into(),
            ))
        }
        (None, None) => {
            return Err(invalid(
                "goal_deg",
                "is missing (give goal_deg or goal_tool)".into(),
            ))
        }
    };
    let d = space.axes.dimension();
    let planner = PlannerConfig::from_keys(&file.planner, d)
        .map_err(|(field, message)| invalid(&format!("planner.{field}"), message))?;
    let (start, goal) = (space.axes.unit(&start), space.axes.unit(&goal));
    let name = file.name.unwrap_or_else(|| default_name(path));
    Ok(Scene {
        name,
        source: path.to_path_buf(),
        dimension: d,
        start,
        goal,
        planner,
        space: Space::Robot(Box::new(space)),
    })
}
