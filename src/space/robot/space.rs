//! Scene kind `robot`: a serial robot's joint space among static obstacles.
//!
//! C-space: the joint angles, each range (the URDF limits, or narrower ranges given in
//! the scene) mapped affinely onto [0, 1]; a range of a single value fixes that joint.
//! The local planner interpolates the joints linearly and checks at a physical resolution:
//! when joint j turns by δ_j, no point of the links beyond it moves more than δ_j · R_j,
//! R_j being the largest distance from joint j's origin to a point of those links (bounded
//! through the chain: the sum of the joint offsets out to link k plus link k's extent). So
//! the motion is checked at n = ⌈Σ_j |Δq_j| R_j / ε⌉ + 1 configurations.
//!
//! The base is fixed, so whatever it rests on is not a collision: links 1..n (and the
//! tool) are checked against the obstacles, and against each other for pairs that are not
//! adjacent and do not already touch at the zero configuration (their geometry overlaps by
//! design, like the allowed-collision matrix of MoveIt).
//!
//! ```toml
//! kind = "robot"
//! urdf = "robots/tx90.urdf"                  # relative to the scene file
//! base_position = [0.0, 0.0, 0.0]            # optional; base_rpy_deg too
//! joint_range_deg = [[-90, 90], ...]         # optional, within the URDF limits
//! motion_resolution = 0.005                  # ε (m)
//! start_deg = [0, 0, 90, 0, 90, 0]
//! goal_deg = [...]                           # or: goal_tool = { position, rpy_deg }
//! tcp = { position = [0, 0, 0.1] }           # tool point in the flange frame
//! [[tool]]                                   # shapes in the flange frame
//! [[obstacle]]                               # shapes in the world frame
//! ```

use std::path::Path;

use parry3d_f64::math::Pose;
use serde::Deserialize;

use crate::plan::planner::PlannerConfig;
use crate::rng::Lcg;
use crate::scene::{PlannerKeys, Scene, SceneError, Space};
use crate::space::rigid::{base_dir, build_pieces, PoseKeys};
use crate::space::workspace::shape::pose_of;
use crate::space::workspace::MIN_RESOLUTION;
use crate::space::workspace::{
    all_in_bisection_order, steps_for, Axes, CheckCounter, Obstacles, Piece, ShapeKeys, Workspace,
};
use crate::space::ValidityChecker;

use super::Chain;

/// Default ε: 5 mm.
pub const DEFAULT_RESOLUTION: f64 = 0.005;

/// A robot's joint space with its collision checker.
#[derive(Clone, Debug)]
pub struct RobotSpace {
    /// The kinematic chain; the tool is merged into its last link.
    pub chain: Chain,
    /// World pose of the base.
    pub base: Pose,
    /// Joint axes (radians).
    pub axes: Axes,
    /// Tool point in the flange frame.
    pub tcp: Pose,
    /// Static obstacles.
    pub obstacles: Obstacles,
    /// Link pairs checked for self-collision.
    pub self_pairs: Vec<(usize, usize)>,
    /// R_j: lever-arm bound of each joint (m).
    pub lever: Vec<f64>,
    /// ε (m).
    pub epsilon: f64,
    counter: CheckCounter,
}

impl RobotSpace {
    /// A space for `chain` (tool pieces already merged into its last link).
    pub fn new(
        chain: Chain,
        base: Pose,
        axes: Axes,
        tcp: Pose,
        obstacles: Obstacles,
        epsilon: f64,
    ) -> RobotSpace {
        let n = chain.dof();
        let offsets: Vec<f64> = chain
            .joints
            .iter()
            .map(|j| j.origin.translation.length())
            .collect();
        let reach: Vec<f64> = chain
            .links
            .iter()
            .map(|l| l.iter().map(Piece::reach).fold(0.0, f64::max))
            .collect();
        // Joint j (0-based) turns links j+1..=n; link k sits Σ_{i=j+1}^{k-1} offsets[i]
        // from joint j's origin.
        let lever: Vec<f64> = (0..n)
            .map(|j| {
                let mut along = 0.0;
                let mut best: f64 = 0.0;
                for k in j + 1..=n {
                    if k > j + 1 {
                        along += offsets[k - 1];
                    }
                    best = best.max(along + reach[k]);
                }
                best
            })
            .collect();
        let mut space = RobotSpace {
            chain,
            base,
            axes,
            tcp,
            obstacles,
            self_pairs: Vec::new(),
            lever,
            epsilon,
            counter: CheckCounter::default(),
        };
        let zero: Vec<f64> = (0..n)
            .map(|i| 0.0f64.clamp(space.axes.lo[i], space.axes.hi[i]))
            .collect();
        let poses = space.chain.link_poses(&space.base, &zero);
        for a in 0..=n {
            for b in a + 2..=n {
                if !space.links_touch(&poses, a, b) {
                    space.self_pairs.push((a, b));
                }
            }
        }
        space
    }

    fn links_touch(&self, poses: &[Pose], a: usize, b: usize) -> bool {
        self.chain.links[a].iter().any(|pa| {
            self.chain.links[b]
                .iter()
                .any(|pb| pa.overlaps(&(poses[a] * pa.pose), pb, &(poses[b] * pb.pose)))
        })
    }

    /// Joint angles (rad) of unit-cube point `u`.
    pub fn joints(&self, u: &[f64]) -> Vec<f64> {
        self.axes.physical(u)
    }

    /// Why joint configuration `q` (rad) collides: an obstacle or a link pair, if any.
    pub fn collision(&self, q: &[f64]) -> Option<String> {
        let poses = self.chain.link_poses(&self.base, q);
        for (k, pieces) in self.chain.links.iter().enumerate().skip(1) {
            for pc in pieces {
                if let Some(o) = self.obstacles.hit(pc, &(poses[k] * pc.pose)) {
                    return Some(format!(
                        "link {:?} collides with obstacle[{o}]",
                        self.chain.link_names[k]
                    ));
                }
            }
        }
        for &(a, b) in &self.self_pairs {
            if self.links_touch(&poses, a, b) {
                return Some(format!(
                    "links {:?} and {:?} collide",
                    self.chain.link_names[a], self.chain.link_names[b]
                ));
            }
        }
        None
    }

    /// Whether joint configuration `q` (rad) is free (counts a check).
    pub fn joints_free(&self, q: &[f64]) -> bool {
        self.counter.add();
        self.collision(q).is_none()
    }

    /// World pose of the tool point at joint angles `q` (rad).
    pub fn tool_pose(&self, q: &[f64]) -> Pose {
        self.chain.flange_pose(&self.base, q) * self.tcp
    }

    /// Upper bound on how far any link point moves from `a` to `b` (rad).
    pub fn displacement_bound(&self, a: &[f64], b: &[f64]) -> f64 {
        (0..a.len())
            .map(|j| (a[j] - b[j]).abs() * self.lever[j])
            .sum()
    }

    /// IK with restarts: a collision-free solution within the axes' ranges, closest to
    /// `seed`, or the best residual found.
    pub fn solve_ik(&self, target: &Pose, seed: &[f64]) -> Result<Vec<f64>, String> {
        let n = self.chain.dof();
        let (lo, hi) = (&self.axes.lo, &self.axes.hi);
        let mut seeds = vec![seed.to_vec()];
        let mut lcg = Lcg(0x9e3779b97f4a7c15);
        for _ in 0..24 {
            seeds.push(
                (0..n)
                    .map(|i| lo[i] + lcg.unit() * (hi[i] - lo[i]))
                    .collect(),
            );
        }
        let mut best: Option<(f64, Vec<f64>)> = None;
        let mut best_residual = f64::INFINITY;
        let mut colliding = None;
        for s in &seeds {
            let (q, residual) = self.chain.ik(&self.base, &self.tcp, target, s, lo, hi);
            best_residual = best_residual.min(residual);
            if residual > 1e-8 {
                continue;
            }
            if let Some(why) = self.collision(&q) {
                colliding = Some(why);
                continue;
            }
            let dist: f64 = q.iter().zip(seed).map(|(a, b)| (a - b).abs()).sum();
            if best.as_ref().is_none_or(|(d, _)| dist < *d) {
                best = Some((dist, q));
            }
        }
        match (best, colliding) {
            (Some((_, q)), _) => Ok(q),
            (None, Some(why)) => Err(format!(
                "every inverse-kinematics solution found collides ({why})"
            )),
            (None, None) => Err(format!(
                "no inverse-kinematics solution within the joint ranges (best residual {best_residual:.2e})"
            )),
        }
    }
}

impl ValidityChecker for RobotSpace {
    fn dimension(&self) -> usize {
        self.axes.dimension()
    }

    fn is_free(&self, q: &[f64]) -> bool {
        self.joints_free(&self.joints(q))
    }

    fn motion_free(&self, a: &[f64], b: &[f64]) -> bool {
        self.motion_free_within(a, b, self.epsilon)
    }
}

impl Workspace for RobotSpace {
    fn physical_axes(&self) -> Vec<String> {
        self.chain
            .joints
            .iter()
            .map(|j| format!("{}_deg", j.name))
            .collect()
    }

    fn physical(&self, u: &[f64]) -> Vec<f64> {
        self.joints(u).into_iter().map(f64::to_degrees).collect()
    }

    fn obstacles(&self) -> &[Piece] {
        self.obstacles.pieces()
    }

    fn body_at(&self, u: &[f64]) -> Vec<(Pose, Piece)> {
        let poses = self.chain.link_poses(&self.base, &self.joints(u));
        self.chain
            .links
            .iter()
            .enumerate()
            .flat_map(|(k, l)| {
                let at = poses[k];
                l.iter().map(move |pc| (at * pc.pose, pc.clone()))
            })
            .collect()
    }

    fn free_at(&self, u: &[f64]) -> bool {
        self.collision(&self.joints(u)).is_none()
    }

    fn motion_free_within(&self, a: &[f64], b: &[f64], epsilon: f64) -> bool {
        let (qa, qb) = (self.joints(a), self.joints(b));
        let Some(n) = steps_for(self.displacement_bound(&qa, &qb), epsilon) else {
            return false; // more checks than any motion may take: not shown free
        };
        let mut q = qa.clone();
        all_in_bisection_order(n, |k| {
            let t = k as f64 / n as f64;
            for i in 0..q.len() {
                q[i] = qa[i] + t * (qb[i] - qa[i]);
            }
            self.joints_free(&q)
        })
    }

    fn resolution(&self) -> f64 {
        self.epsilon
    }

    fn checks(&self) -> u64 {
        self.counter.get()
    }
}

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
    let file: RobotFile = toml::from_str(text).map_err(|e| SceneError::Toml {
        path: path.to_path_buf(),
        message: e.to_string().trim_end().to_string(),
    })?;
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
    let name = file.name.unwrap_or_else(|| {
        path.file_stem()
            .map(|s| s.to_string_lossy().into_owned())
            .unwrap_or_else(|| "scene".into())
    });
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
