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
//! A motion between two configurations is the straight segment of C-space: position and
//! roll, pitch, yaw all interpolated linearly, at constant rate — the segment of the unit
//! cube that the path, path guidance and the simulated operator follow. Along it the part
//! turns by at most ω = √(Δroll² + Δpitch² + Δyaw² + 2 |Δroll Δyaw| max|sin pitch|) ≤
//! |Δroll| + |Δpitch| + |Δyaw| ([`turn_bound`]), so a point at distance ≤ r_max from the
//! part's origin moves at most |Δp| + r_max ω; the motion is checked at n = ⌈that / ε⌉ + 1
//! equally spaced configurations, and no point of the part moves more than ε between two
//! checks.
//!
//! ## Cells without samples
//!
//! Every configuration of a cell is within the same bound of its centre configuration c,
//! with |Δp| the cell's position half-diagonal, the Δ angles its half-ranges and the pitch
//! over the cell's range ([`RigidSpace::cell_bound`]). So the whole cell is free when the
//! part at c is farther than the bound from every obstacle, or, whatever the cell's angles,
//! when the cell's box of positions is farther than r_max from every obstacle (no part
//! point leaves the ball of radius r_max around the part's origin,
//! [`RigidSpace::reach_clear`]); and obstacle when a convex piece at c penetrates a convex
//! obstacle deeper than it, or when one of the balls inside the part
//! ([`RigidSpace::cores_collide`]) stays nearer to a convex obstacle than its radius
//! wherever the cell puts it ([`crate::space::ValidityChecker::classify_cell`]).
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
use parry3d_f64::shape::SharedShape;

use crate::space::workspace::{
    all_in_bisection_order, rotation_rpy, steps_for, Axes, Body, CheckCounter, Clearance,
    Obstacles, Piece, Workspace,
};
use crate::space::{CellClass, ValidityChecker};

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

    /// Upper bound on how far any part point moves between physical configurations `a`
    /// and `b` (x, y, z, roll, pitch, yaw in radians), and all along the straight segment
    /// between them: |Δp| + r_max ω, with ω from [`turn_bound`] (at most r_max (|Δroll| +
    /// |Δpitch| + |Δyaw|)).
    pub fn displacement_bound(&self, a: &[f64], b: &[f64]) -> f64 {
        let d: Vec<f64> = (0..6).map(|i| (a[i] - b[i]).abs()).collect();
        let dp = (d[0] * d[0] + d[1] * d[1] + d[2] * d[2]).sqrt();
        dp + self.body.reach * turn_bound(d[3], d[4], d[5], a[4].abs().max(b[4].abs()))
    }

    /// Upper bound on how far any part point moves between the centre configuration of the
    /// physical box `[lo, hi]` and any configuration in it (m): [`Self::displacement_bound`]
    /// with the box's half-ranges, over the box's whole pitch range.
    pub fn cell_bound(&self, lo: &[f64], hi: &[f64]) -> f64 {
        let h: Vec<f64> = (0..6).map(|i| 0.5 * (hi[i] - lo[i]).abs()).collect();
        let dp = (h[0] * h[0] + h[1] * h[1] + h[2] * h[2]).sqrt();
        dp + self.body.reach * turn_bound(h[3], h[4], h[5], lo[4].abs().max(hi[4].abs()))
    }

    /// Whether the box of positions of the physical box `[lo, hi]` is farther than
    /// r_max from every obstacle: then so is the part in every configuration of it, at
    /// any orientation, since its points stay within r_max of its origin (one distance
    /// query of the box against the obstacles).
    pub fn reach_clear(&self, lo: &[f64], hi: &[f64]) -> bool {
        let half = |i: usize| 0.5 * (hi[i] - lo[i]).abs();
        let mid = |i: usize| 0.5 * (lo[i] + hi[i]);
        let positions = Piece {
            pose: Pose::IDENTITY,
            shape: SharedShape::cuboid(half(0), half(1), half(2)),
            closed_mesh: false,
            probe: Vector::ZERO,
        };
        let at = Pose::from_translation(Vector::new(mid(0), mid(1), mid(2)));
        self.obstacles.clearance(&positions, &at, self.body.reach) == Clearance::Beyond
    }

    /// Whether every configuration of the physical box `[lo, hi]` certainly collides
    /// because one of the body's inner balls ([`Body::cores`](crate::space::workspace::Body))
    /// always comes nearer to an obstacle than its radius. Across the box the ball's
    /// centre stays within |c| ω of where the centre orientation R₀ puts it (ω from
    /// [`turn_bound`] over the half-ranges), so it suffices that the position box moved by
    /// R₀ c is covered at the radius less |c| ω ([`Obstacles::cover`]). Adds the queries made.
    pub fn cores_collide(&self, lo: &[f64], hi: &[f64], queries: &mut u64) -> bool {
        // Halvings of the position box when no one obstacle covers it whole.
        const DEPTH: u32 = 3;
        let h = |i: usize| 0.5 * (hi[i] - lo[i]).abs();
        let omega = turn_bound(h(3), h(4), h(5), lo[4].abs().max(hi[4].abs()));
        let mid = |i: usize| 0.5 * (lo[i] + hi[i]);
        let r0 = rotation_rpy(mid(3), mid(4), mid(5));
        let (plo, phi) = (
            Vector::new(lo[0], lo[1], lo[2]),
            Vector::new(hi[0], hi[1], hi[2]),
        );
        self.body.cores.iter().any(|core| {
            // A ball that the turns within the box may move by more than half its radius
            // is left out: the cover it would need is rarely there, and costs queries.
            let sway = core.centre.length() * omega;
            if !(sway <= 0.5 * core.radius) {
                return false;
            }
            let radius = core.radius - sway;
            let shift = r0 * core.centre;
            self.obstacles
                .cover(plo + shift, phi + shift, radius, DEPTH, queries)
        })
    }

    /// The pose a fraction `t` of the way from physical configuration `a` to `b` along
    /// the straight C-space segment: every coordinate, the angles included, linearly.
    pub fn interpolate(a: &[f64], b: &[f64], t: f64) -> Pose {
        let mut p = [0.0; 6];
        for (i, x) in p.iter_mut().enumerate() {
            *x = a[i] + t * (b[i] - a[i]);
        }
        RigidSpace::pose(&p)
    }
}

/// Upper bound on the rotation angle (radians) of the orientation along a straight
/// segment of roll, pitch, yaw that changes them by `roll`, `pitch`, `yaw` (absolute
/// values), with |pitch| at most `max_pitch` along it. For R = Rz(yaw) Ry(pitch) Rx(roll)
/// the angular velocity is ẏ e_z + ṗ Rz e_y + ṙ Rz Ry e_x, whose three terms are
/// orthogonal except e_z · Rz Ry e_x = −sin(pitch), so |ω|² = ẏ² + ṗ² + ṙ² − 2 ẏ ṙ
/// sin(pitch); on a straight segment the rates are constant, and a point at distance r
/// from the part frame moves at most r times this angle. It never exceeds the sum of the
/// three, and near pitch 0 it is up to √3 times smaller than that sum.
pub fn turn_bound(roll: f64, pitch: f64, yaw: f64, max_pitch: f64) -> f64 {
    let s = max_pitch.min(std::f64::consts::FRAC_PI_2).sin();
    (roll * roll + pitch * pitch + yaw * yaw + 2.0 * roll * yaw * s).sqrt()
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

    /// `Free` when every piece at the centre configuration is farther from every obstacle
    /// than [`RigidSpace::cell_bound`], how far a part point can move in the cell (one distance
    /// query of the part against the obstacles), or, when it is clear of them but nearer,
    /// when the cell's positions are farther than r_max from them
    /// ([`RigidSpace::reach_clear`], one query more); otherwise, when the part at the centre
    /// overlaps an obstacle, `Obstacle` when an inner ball certainly collides throughout
    /// ([`RigidSpace::cores_collide`], a query per box it tests) or a convex piece penetrates
    /// a convex obstacle deeper than that bound (one contact query more).
    fn classify_cell(&self, lo: &[f64], hi: &[f64]) -> (CellClass, u64) {
        let (plo, phi) = (self.axes.physical(lo), self.axes.physical(hi));
        let centre: Vec<f64> = plo.iter().zip(&phi).map(|(a, b)| 0.5 * (a + b)).collect();
        let bound = self.cell_bound(&plo, &phi);
        if !bound.is_finite() {
            return (CellClass::Unknown, 0);
        }
        let pose = RigidSpace::pose(&centre);
        let placed: Vec<(Pose, &Piece)> = self
            .body
            .pieces
            .iter()
            .map(|pc| (pose * pc.pose, pc))
            .collect();
        let worst = placed
            .iter()
            .map(|(at, pc)| self.obstacles.clearance(pc, at, bound))
            .max()
            .unwrap_or(Clearance::Beyond);
        match worst {
            Clearance::Beyond => return (CellClass::Free, 1),
            // Near an obstacle but clear of it: free if no turn can bring it there.
            Clearance::Near => {
                let class = if self.reach_clear(&plo, &phi) {
                    CellClass::Free
                } else {
                    CellClass::Unknown
                };
                return (class, 2);
            }
            Clearance::Overlap => {}
        }
        let mut queries = 1;
        if self.cores_collide(&plo, &phi, &mut queries) {
            return (CellClass::Obstacle, queries);
        }
        let deep = placed
            .iter()
            .any(|(at, pc)| self.obstacles.penetrated_deeper(pc, at, bound));
        let class = if deep {
            CellClass::Obstacle
        } else {
            CellClass::Unknown
        };
        (class, queries + 1)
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
        let (pa, pb) = (self.axes.physical(a), self.axes.physical(b));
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
