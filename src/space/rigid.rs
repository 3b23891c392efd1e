//! Scene kind `rigid`: a moving part in SE(3) among static obstacles.
//!
//! ## C-space and its map to the unit cube
//!
//! A configuration is (x, y, z, roll, pitch, yaw): the position of the part's frame in
//! metres and its orientation R = Rz(yaw) · Ry(pitch) · Rx(roll) (fixed axes x, y, z: the
//! URDF convention). Each of the six is given a range in the scene, and maps affinely onto
//! [0, 1]; an axis whose range is a single value is fixed and is not a C-space axis, so
//! d = 6 minus the fixed axes. Orientation ranges are limited: roll and yaw within ±180°,
//! pitch within ±90°, where the roll-pitch-yaw angles of a rotation are unique (away from
//! pitch = ±90°). The cube's faces are not identified, so yaw = ±180° are two ends of a
//! range, not one angle: a task that needs a full turn should centre its yaw range.
//!
//! ## Local planner
//!
//! Between two configurations the part moves with its position interpolated linearly and
//! its orientation by slerp (the geodesic of SO(3)), both at constant rate. A point at
//! distance ≤ r_max from the part's origin then moves at most |Δp| + r_max·|Δθ| (θ the
//! geodesic angle), so the motion is checked at n = ⌈(|Δp| + r_max·|Δθ|)/ε⌉ + 1 equally
//! spaced configurations: no point of the part moves more than ε between two checks.
//!
//! ```toml
//! kind = "rigid"
//! position_min = [-0.02, -0.02, 0.0]     # box of the part origin (m)
//! position_max = [0.02, 0.02, 0.08]
//! roll_deg = [-30.0, 30.0]               # [a, a] fixes the axis
//! pitch_deg = [-30.0, 30.0]
//! yaw_deg = [0.0, 0.0]
//! motion_resolution = 0.0005             # ε (m)
//! start = { position = [0.0, 0.0, 0.06], rpy_deg = [20.0, 0.0, 0.0] }
//! goal = { position = [0.0, 0.0, 0.01], rpy_deg = [0.0, 0.0, 0.0] }
//! [[part]]                               # shapes in the part frame (workspace::shape)
//! [[obstacle]]                           # shapes in the world frame
//! ```

use std::path::Path;

use parry3d_f64::math::{Pose, Vector};
use serde::Deserialize;

use crate::plan::planner::PlannerConfig;
use crate::scene::{PlannerKeys, Scene, SceneError, Space};
use crate::space::workspace::shape::vec3;
use crate::space::workspace::MIN_RESOLUTION;
use crate::space::workspace::{
    all_in_bisection_order, rotation_rpy, steps_for, Axes, Body, CheckCounter, Obstacles, Piece,
    ShapeKeys, Workspace,
};
use crate::space::ValidityChecker;

/// Default ε: 1 mm.
pub const DEFAULT_RESOLUTION: f64 = 0.001;

/// Names of the six physical axes, in order.
pub const AXES: [&str; 6] = ["x_m", "y_m", "z_m", "roll_deg", "pitch_deg", "yaw_deg"];

/// A rigid part's C-space with its collision checker.
#[derive(Clone, Debug)]
pub struct RigidSpace {
    /// Physical axes: x, y, z (m), roll, pitch, yaw (radians).
    pub axes: Axes,
    /// The moving part, in its own frame.
    pub body: Body,
    /// Static obstacles.
    pub obstacles: Obstacles,
    /// ε: the largest displacement of a part point between two checks (m).
    pub epsilon: f64,
    counter: CheckCounter,
}

impl RigidSpace {
    /// A space over `axes`.
    pub fn new(axes: Axes, body: Body, obstacles: Obstacles, epsilon: f64) -> RigidSpace {
        RigidSpace {
            axes,
            body,
            obstacles,
            epsilon,
            counter: CheckCounter::default(),
        }
    }

    /// The pose of physical configuration `p` = (x, y, z, roll, pitch, yaw in radians).
    pub fn pose(p: &[f64]) -> Pose {
        Pose::from_parts(
            Vector::new(p[0], p[1], p[2]),
            rotation_rpy(p[3], p[4], p[5]),
        )
    }

    /// The pose of unit-cube point `u`.
    pub fn pose_at(&self, u: &[f64]) -> Pose {
        RigidSpace::pose(&self.axes.physical(u))
    }

    /// The first obstacle the part at `pose` overlaps.
    pub fn hit(&self, pose: &Pose) -> Option<usize> {
        self.body
            .pieces
            .iter()
            .find_map(|pc| self.obstacles.hit(pc, &(*pose * pc.pose)))
    }

    /// Whether the part at `pose` is free (counts a check).
    pub fn pose_free(&self, pose: &Pose) -> bool {
        self.counter.add();
        self.hit(pose).is_none()
    }

    /// Upper bound on how far any part point moves from `a` to `b` (m).
    pub fn displacement_bound(&self, a: &Pose, b: &Pose) -> f64 {
        (a.translation - b.translation).length()
            + self.body.reach * a.rotation.angle_between(b.rotation)
    }

    /// The pose a fraction `t` of the way from `a` to `b`: lerp and slerp.
    pub fn interpolate(a: &Pose, b: &Pose, t: f64) -> Pose {
        Pose::from_parts(
            a.translation.lerp(b.translation, t),
            a.rotation.slerp(b.rotation, t).normalize(),
        )
    }
}

impl ValidityChecker for RigidSpace {
    fn dimension(&self) -> usize {
        self.axes.dimension()
    }

    fn is_free(&self, q: &[f64]) -> bool {
        self.pose_free(&self.pose_at(q))
    }

    fn motion_free(&self, a: &[f64], b: &[f64]) -> bool {
        self.motion_free_within(a, b, self.epsilon)
    }
}

impl Workspace for RigidSpace {
    fn physical_axes(&self) -> Vec<String> {
        AXES.iter().map(|s| s.to_string()).collect()
    }

    fn physical(&self, u: &[f64]) -> Vec<f64> {
        let mut p = self.axes.physical(u);
        for x in &mut p[3..] {
            *x = x.to_degrees();
        }
        p
    }

    fn obstacles(&self) -> &[Piece] {
        self.obstacles.pieces()
    }

    fn body_at(&self, u: &[f64]) -> Vec<(Pose, Piece)> {
        let pose = self.pose_at(u);
        self.body
            .pieces
            .iter()
            .map(|pc| (pose * pc.pose, pc.clone()))
            .collect()
    }

    fn free_at(&self, u: &[f64]) -> bool {
        self.hit(&self.pose_at(u)).is_none()
    }

    fn motion_free_within(&self, a: &[f64], b: &[f64], epsilon: f64) -> bool {
        let (pa, pb) = (self.pose_at(a), self.pose_at(b));
        let Some(n) = steps_for(self.displacement_bound(&pa, &pb), epsilon) else {
            return false; // more checks than any motion may take: not shown free
        };
        all_in_bisection_order(n, |k| {
            self.pose_free(&RigidSpace::interpolate(&pa, &pb, k as f64 / n as f64))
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

fn default_name(path: &Path) -> String {
    path.file_stem()
        .map(|s| s.to_string_lossy().into_owned())
        .unwrap_or_else(|| "scene".into())
}

/// Parses a `kind = "rigid"` scene.
pub fn parse(text: &str, path: &Path) -> Result<Scene, SceneError> {
    let file: RigidFile = toml::from_str(text).map_err(|e| SceneError::Toml {
        path: path.to_path_buf(),
        message: e.to_string().trim_end().to_string(),
    })?;
    let invalid = |field: &str, message: String| SceneError::Invalid {
        path: path.to_path_buf(),
        field: field.to_string(),
        message,
    };
    let shape_err = |(field, message): (String, String), prefix: &str| SceneError::Invalid {
        path: path.to_path_buf(),
        field: format!("{prefix}{field}"),
        message,
    };
    let pmin = vec3("position_min", &file.position_min).map_err(|e| shape_err(e, ""))?;
    let pmax = vec3("position_max", &file.position_max).map_err(|e| shape_err(e, ""))?;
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
        let pos = vec3("position", &pk.position).map_err(|e| shape_err(e, &format!("{key}.")))?;
        let rpy = match &pk.rpy_deg {
            Some(r) => vec3("rpy_deg", r).map_err(|e| shape_err(e, &format!("{key}.")))?,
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
    let planner = PlannerConfig::from_keys(&file.planner, d)
        .map_err(|(field, message)| invalid(&format!("planner.{field}"), message))?;
    let goal = ends.pop().unwrap_or_default();
    let start = ends.pop().unwrap_or_default();
    Ok(Scene {
        name: file.name.unwrap_or_else(|| default_name(path)),
        source: path.to_path_buf(),
        dimension: d,
        start,
        goal,
        planner,
        space: Space::Rigid(Box::new(space)),
    })
}
