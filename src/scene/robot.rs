//! Parser of `kind = "robot"` scenes (the format is documented in
//! [`crate::space::robot::space`]).

use std::path::Path;

use parry3d_f64::math::Pose;
use serde::Deserialize;

use super::rigid::{base_dir, build_pieces, PoseKeys};
use super::{
    invalid, motion_resolution, planner_config, scene_name, shape_error, toml_error, Scene,
    SceneError, Space,
};
use crate::plan::config::PlannerKeys;
use crate::space::robot::space::{RobotSpace, DEFAULT_RESOLUTION};
use crate::space::robot::Chain;
use crate::space::workspace::shape::pose_of;
use crate::space::workspace::{Axes, Obstacles, ShapeKeys};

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
    let invalid = |field: &str, message: String| invalid(path, field, message);
    let shape_err = |prefix: &'static str| shape_error(path, prefix);
    let base = base_dir(path);
    let mut chain = Chain::load(&base.join(&file.urdf)).map_err(|m| invalid("urdf", m))?;
    let _n = chain.dof();
    let base_pose = pose_of(file.base_position.as_deref(), file.base_rpy_deg.as_deref())
        .map_err(shape_err("base_"))?;
    let axes = joint_axes(file.joint_range_deg.as_deref(), &chain, path)?;
    let epsilon = motion_resolution(path, file.motion_resolution, DEFAULT_RESOLUTION)?;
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
    base_clear(&space, path)?;

    let ranged = file.joint_range_deg.is_some();
    let start = joints_of(&space, ranged, path, "start_deg", &file.start_deg)?;
    let goal = goal_joints(&file, &space, &start, path)?;
    let d = space.axes.dimension();
    let planner = planner_config(&file.planner, d, path)?;
    let (start, goal) = (space.axes.unit(&start), space.axes.unit(&goal));
    let name = scene_name(file.name, path)?;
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

/// The C-space axes: the URDF limits, narrowed by `joint_range_deg` where given.
fn joint_axes(ranges: Option<&[Vec<f64>]>, chain: &Chain, path: &Path) -> Result<Axes, SceneError> {
    let n = chain.dof();
    let mut lo: Vec<f64> = chain.joints.iter().map(|j| j.lower).collect();
    let mut hi: Vec<f64> = chain.joints.iter().map(|j| j.upper).collect();
    if let Some(ranges) = ranges {
        if ranges.len() != n {
            return Err(invalid(
                path,
                "joint_range_deg",
                format!("has {} ranges but the robot has {n} joints", ranges.len()),
            ));
        }
        for (i, r) in ranges.iter().enumerate() {
            let j = &chain.joints[i];
            let (l, u) = (j.lower.to_degrees(), j.upper.to_degrees());
            if r.len() != 2 || !(r[0] <= r[1]) || r[0] < l - 1e-9 || r[1] > u + 1e-9 {
                return Err(invalid(
                    path,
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
            path,
            "joint_range_deg",
            "fixes every joint: nothing to plan".into(),
        ));
    }
    Ok(axes)
}

/// Joint angles given in degrees at `key`, in radians, checked against the ranges and
/// for collisions; `ranged` says whether the ranges come from `joint_range_deg`.
fn joints_of(
    space: &RobotSpace,
    ranged: bool,
    path: &Path,
    key: &str,
    v: &[f64],
) -> Result<Vec<f64>, SceneError> {
    let invalid = |field: &str, message: String| invalid(path, field, message);
    let n = space.chain.dof();
    if v.len() != n {
        return Err(invalid(
            key,
            format!("has {} values but the robot has {n} joints", v.len()),
        ));
    }
    let q: Vec<f64> = v.iter().map(|x| x.to_radians()).collect();
    if let Some(i) = space.axes.outside(&q) {
        let j = &space.chain.joints[i];
        let from = if ranged {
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
}

/// The goal's joint angles: `goal_deg`, or `goal_tool` solved by inverse kinematics.
fn goal_joints(
    file: &RobotFile,
    space: &RobotSpace,
    start: &[f64],
    path: &Path,
) -> Result<Vec<f64>, SceneError> {
    let invalid = |field: &str, message: String| invalid(path, field, message);
    let ranged = file.joint_range_deg.is_some();
    let n = space.chain.dof();
    let goal = match (&file.goal_deg, &file.goal_tool) {
        (Some(g), None) => joints_of(space, ranged, path, "goal_deg", g)?,
        (None, Some(gt)) => {
            let target = pose_of(Some(&gt.position), gt.rpy_deg.as_deref())
                .map_err(shape_error(path, "goal_tool."))?;
            let seed = match &gt.seed_deg {
                Some(s) if s.len() == n => s.iter().map(|x| x.to_radians()).collect(),
                Some(s) => {
                    return Err(invalid(
                        "goal_tool.seed_deg",
                        format!("has {} values but the robot has {n} joints", s.len()),
                    ))
                }
                None => start.to_vec(),
            };
            let q = space
                .solve_ik(&target, &seed)
                .map_err(|m| invalid("goal_tool", format!("is unreachable: {m}")))?;
            let deg: Vec<f64> = q.iter().map(|x| x.to_degrees()).collect();
            joints_of(space, ranged, path, "goal_tool", &deg)?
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
    Ok(goal)
}

/// Resting contact allowed between the fixed base and an obstacle (m): the table the robot
/// stands on touches its base.
const BASE_CONTACT: f64 = 1e-4;

/// Checks once that no obstacle passes through the fixed base (link 0, never checked when
/// planning, so such an obstacle would go unnoticed); touching is allowed.
fn base_clear(space: &RobotSpace, path: &Path) -> Result<(), SceneError> {
    let Some(pieces) = space.chain.links.first() else {
        return Ok(());
    };
    for pc in pieces {
        let pose = space.base * pc.pose;
        for (o, ob) in space.obstacles.pieces().iter().enumerate() {
            let depth =
                match parry3d_f64::query::contact(&pose, &*pc.shape, &ob.pose, &*ob.shape, 0.0) {
                    Ok(Some(c)) => -c.dist,
                    Ok(None) => continue,
                    // A pair parry gives no contact for (meshes): overlap is what counts.
                    Err(_) if pc.overlaps(&pose, ob, &ob.pose) => f64::INFINITY,
                    Err(_) => continue,
                };
            if depth > BASE_CONTACT {
                let how = if depth.is_finite() {
                    format!(" ({:.1} mm deep)", depth * 1e3)
                } else {
                    String::new()
                };
                return Err(invalid(
                    path,
                    &format!("obstacle[{o}]"),
                    format!(
                        "intersects the base link {:?} of the robot{how}: the base is fixed \
                         and not checked when planning; move the obstacle or base_position",
                        space
                            .chain
                            .link_names
                            .first()
                            .map_or("base", |s| s.as_str())
                    ),
                ));
            }
        }
    }
    Ok(())
}
