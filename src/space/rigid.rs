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

use parry3d_f64::math::{Pose, Vector};

use crate::space::workspace::{
    all_in_bisection_order, rotation_rpy, steps_for, Axes, Body, CheckCounter, Obstacles, Piece,
    Workspace,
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
