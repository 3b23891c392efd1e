//! The slave side's kinematics: the teleoperation mapping from the HIP to the commanded
//! C-space point (scale, offset, clutch), the map from a C-space point to a tool pose in
//! the robot's frame ([`ToolMap`]), and the Stäubli TX-90 following that pose by inverse
//! kinematics (damped least squares, [`crate::space::robot::Chain::ik`]) within its joint
//! position and speed limits (REFERENCE.md).
//!
//! For `cspace` scenes the tool moves in a plane (d = 2) or a box (d = 3) in front of the
//! robot, pointing down; for `rigid` scenes the robot holds the part, and the scene's
//! frame sits in front of it; for `robot` scenes the C-space is the scene's joint space and
//! the operator's device pose commands the tool through a [`TaskFrame`].

use parry3d_f64::math::{Pose, Rotation, Vector};

use crate::guidance::arm::{right_jacobian, TaskFrame};
use crate::space::robot::space::RobotSpace;
use crate::space::robot::Chain;
use crate::space::workspace::{rotation_rpy, rpy_of, Axes};
use crate::space::MAX_DIM;

/// The TX-90 URDF (scenes/robots/tx90.urdf), compiled in.
pub const TX90_URDF: &str = include_str!("../../scenes/robots/tx90.urdf");

/// Joint speed limits of the TX-90 (deg/s, REFERENCE.md).
pub const TX90_SPEED_DEG: [f64; 6] = [400.0, 400.0, 430.0, 540.0, 475.0, 760.0];

/// Master → slave: `q_cmd = ½ + scale (q_master − ½) + offset`, with a clutch: while it is
/// pressed the command holds still and the master moves freely (indexing); on release the
/// offset absorbs the master's motion so the command continues without a jump.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct Teleop {
    /// Motion scaling (slave C-space units per master unit).
    pub scale: f64,
    /// Offset (C-space units).
    pub offset: [f64; MAX_DIM],
    held: Option<[f64; MAX_DIM]>,
    last: [f64; MAX_DIM],
}

impl Default for Teleop {
    fn default() -> Self {
        Teleop {
            scale: 1.0,
            offset: [0.0; MAX_DIM],
            held: None,
            last: [0.5; MAX_DIM],
        }
    }
}

impl Teleop {
    /// The commanded point for master point `q` (first `out.len()` axes).
    pub fn command(&mut self, q: &[f64], out: &mut [f64]) {
        if let Some(h) = self.held {
            out.copy_from_slice(&h[..out.len()]);
            return;
        }
        for k in 0..out.len() {
            out[k] = 0.5 + self.scale * (q[k] - 0.5) + self.offset[k];
            self.last[k] = out[k];
        }
    }

    /// Whether the clutch is pressed.
    pub fn clutched(&self) -> bool {
        self.held.is_some()
    }

    /// Presses the clutch: the command freezes at its last value.
    pub fn press(&mut self) {
        self.held = Some(self.last);
    }

    /// Releases the clutch with the master at `q`: re-indexes so the command is continuous.
    pub fn release(&mut self, q: &[f64]) {
        if let Some(h) = self.held.take() {
            for k in 0..q.len().min(MAX_DIM) {
                self.offset[k] = h[k] - 0.5 - self.scale * (q[k] - 0.5);
            }
        }
    }
}

/// C-space point ↔ tool (TCP) pose in the robot's base frame.
#[derive(Clone, Debug)]
pub enum ToolMap {
    /// A point scene: `p = centre + size (q − ½)` on x, y (and z), the tool pointing down.
    Plane {
        /// Dimension (1..=3).
        dimension: usize,
        /// Centre of the cube's image (m).
        centre: Vector,
        /// Metres per C-space unit.
        size: f64,
    },
    /// A rigid-part scene: the part's pose in the scene frame, the scene frame at `world`,
    /// the tool frame at `grip` in the part frame.
    Rigid {
        /// The scene's axes (physical ranges).
        axes: Axes,
        /// Scene frame in the robot frame.
        world: Pose,
        /// Tool frame in the part frame.
        grip: Pose,
    },
    /// A joint-space scene: the six task coordinates of the tool (the master's
    /// coordinates; the field lives in the joint ranges).
    Robot {
        /// Task coordinates ↔ tool pose in the robot frame.
        task: TaskFrame,
    },
}

/// Tool pointing down: the flange's z axis along −z.
fn down() -> Rotation {
    Rotation::from_rotation_x(std::f64::consts::PI)
}

impl ToolMap {
    /// The default plane for a point scene: 0.4 m per unit, centred at (0.55, 0, 0.3).
    pub fn plane(dimension: usize) -> ToolMap {
        ToolMap::Plane {
            dimension: dimension.clamp(1, 3),
            centre: Vector::new(0.55, 0.0, 0.3),
            size: 0.4,
        }
    }

    /// The default placement of a rigid scene: its frame at (0.55, 0, 0.25), the robot
    /// gripping the part `grip_height` above its frame, pointing down.
    pub fn rigid(axes: Axes, grip_height: f64) -> ToolMap {
        ToolMap::Rigid {
            axes,
            world: Pose::from_translation(Vector::new(0.55, 0.0, 0.25)),
            grip: Pose::from_parts(Vector::new(0.0, 0.0, grip_height), down()),
        }
    }

    /// C-space dimension.
    pub fn dimension(&self) -> usize {
        match self {
            ToolMap::Plane { dimension, .. } => *dimension,
            ToolMap::Rigid { axes, .. } => axes.dimension(),
            ToolMap::Robot { .. } => 6,
        }
    }

    /// The part (or tool point) pose in the scene/world frame of the contact model for
    /// C-space point `q`: for a plane, the tool point; for a rigid scene, the part.
    pub fn part_pose(&self, q: &[f64]) -> Pose {
        match self {
            ToolMap::Plane {
                dimension,
                centre,
                size,
            } => {
                let mut p = *centre;
                for k in 0..*dimension {
                    p[k] += size * (q[k] - 0.5);
                }
                Pose::from_parts(p, down())
            }
            ToolMap::Rigid { axes, .. } => {
                let mut x = [0.0; 6];
                physical(axes, q, &mut x);
                Pose::from_parts(
                    Vector::new(x[0], x[1], x[2]),
                    rotation_rpy(x[3], x[4], x[5]),
                )
            }
            ToolMap::Robot { task } => task.pose(q),
        }
    }

    /// The tool pose in the robot frame for C-space point `q`.
    pub fn tool_pose(&self, q: &[f64]) -> Pose {
        match self {
            ToolMap::Plane { .. } | ToolMap::Robot { .. } => self.part_pose(q),
            ToolMap::Rigid { world, grip, .. } => *world * self.part_pose(q) * *grip,
        }
    }

    /// The C-space point of a tool pose (the inverse of [`ToolMap::tool_pose`]; orientation
    /// is ignored for a plane).
    pub fn config(&self, tool: &Pose, out: &mut [f64]) {
        match self {
            ToolMap::Plane {
                dimension,
                centre,
                size,
            } => {
                for k in 0..(*dimension).min(out.len()) {
                    out[k] = 0.5 + (tool.translation[k] - centre[k]) / size;
                }
            }
            ToolMap::Rigid {
                axes, world, grip, ..
            } => {
                let part = world.inverse() * *tool * grip.inverse();
                let rpy = rpy_of(part.rotation);
                let x = [
                    part.translation.x,
                    part.translation.y,
                    part.translation.z,
                    rpy[0],
                    rpy[1],
                    rpy[2],
                ];
                for (i, &a) in axes.free.iter().enumerate().take(out.len()) {
                    out[i] = (x[a] - axes.lo[a]) / (axes.hi[a] - axes.lo[a]);
                }
            }
            ToolMap::Robot { task } => {
                let mut t = [0.0; 6];
                task.coords(tool, &mut t);
                let n = out.len().min(6);
                out[..n].copy_from_slice(&t[..n]);
            }
        }
    }

    /// Metres (or radians) per C-space unit on axis `k`, and whether it is a rotation.
    pub fn axis_scale(&self, k: usize) -> (f64, bool) {
        match self {
            ToolMap::Plane { size, .. } => (*size, false),
            ToolMap::Rigid { axes, .. } => {
                let a = axes.free.get(k).copied().unwrap_or(0);
                (axes.hi[a] - axes.lo[a], a >= 3)
            }
            ToolMap::Robot { task } => {
                if k < 3 {
                    (task.size, false)
                } else {
                    (task.span, true)
                }
            }
        }
    }

    /// Generalised forces per C-space axis (power-conjugate to q̇) of a force (N) and a
    /// torque (N·m, about the part origin, or the tool point) in the scene/world frame, at
    /// C-space point `q`: `G_k = F · ∂p/∂q_k` on translations and `G_k = τ · ∂ω/∂q̇_k` on
    /// rotations — for roll, pitch, yaw the world axes they turn about at `q`
    /// ([`rpy_axes`]), for a task frame the rotation vector's Jacobian.
    pub fn generalised(&self, q: &[f64], force: &Vector, torque: &Vector, out: &mut [f64]) {
        let d = self.dimension().min(out.len());
        match self {
            ToolMap::Plane { size, .. } => {
                for (k, o) in out.iter_mut().enumerate().take(d) {
                    *o = force[k] * size;
                }
            }
            ToolMap::Rigid { axes, .. } => {
                let mut x = [0.0; 6];
                physical(axes, q, &mut x);
                let e = rpy_axes(x[3], x[4], x[5]);
                for (k, o) in out.iter_mut().enumerate().take(d) {
                    let a = axes.free[k];
                    let span = axes.hi[a] - axes.lo[a];
                    *o = if a < 3 {
                        force[a] * span
                    } else {
                        torque.dot(e[a - 3]) * span
                    };
                }
            }
            ToolMap::Robot { task } => {
                let pose = task.pose(q);
                let body = pose.rotation.inverse() * *torque;
                let jr = right_jacobian(task.phi(pose.rotation));
                for (k, o) in out.iter_mut().enumerate().take(d) {
                    *o = if k < 3 {
                        force[k] * task.size
                    } else {
                        let i = k - 3;
                        (jr[0][i] * body.x + jr[1][i] * body.y + jr[2][i] * body.z) * task.span
                    };
                }
            }
        }
    }
}

/// The world axes roll, pitch and yaw turn about at (roll, pitch, yaw) for
/// `rotation_rpy` (R = R_z(yaw) R_y(pitch) R_x(roll)): ω = ṙ e_r + ṗ e_p + ẏ e_y with
/// `e_r = R_z R_y x̂`, `e_p = R_z ŷ`, `e_y = ẑ`. The generalised torque on an rpy axis is
/// `τ · e`, the columns of the parametrisation's Jacobian (Jᵀ τ).
pub fn rpy_axes(_roll: f64, pitch: f64, yaw: f64) -> [Vector; 3] {
    let (sp, cp) = pitch.sin_cos();
    let (sy, cy) = yaw.sin_cos();
    [
        Vector::new(cy * cp, sy * cp, -sp),
        Vector::new(-sy, cy, 0.0),
        Vector::new(0.0, 0.0, 1.0),
    ]
}

/// Physical coordinates (all six axes) of unit point `u`, without allocating.
pub fn physical(axes: &Axes, u: &[f64], out: &mut [f64; 6]) {
    for (a, o) in out.iter_mut().enumerate() {
        *o = axes.lo.get(a).copied().unwrap_or(0.0);
    }
    for (i, &a) in axes.free.iter().enumerate() {
        if a < 6 && i < u.len() {
            out[a] = axes.lo[a] + u[i] * (axes.hi[a] - axes.lo[a]);
        }
    }
}

/// Bisections of a speed-limited step's way along the tool's line ([`Robot::step`]): the
/// tool stops within 2^-10 of the part the speed limits allow.
const CARTESIAN_BISECTIONS: usize = 10;

/// The TX-90 following a tool pose: joint angles, limits, and what the last tick did.
#[derive(Clone, Debug)]
pub struct Robot {
    /// The chain.
    pub chain: Chain,
    /// Base pose.
    pub base: Pose,
    /// Tool point in the flange frame.
    pub tcp: Pose,
    /// Joint angles (rad).
    pub q: Vec<f64>,
    /// Joint lower limits (rad).
    pub lo: Vec<f64>,
    /// Joint upper limits (rad).
    pub hi: Vec<f64>,
    /// Joint speed limits (rad/s).
    pub speed: Vec<f64>,
    /// IK residual of the last tick (m + rad).
    pub residual: f64,
    /// Ticks with an IK residual above 1 mm.
    pub ik_failures: u64,
    /// Ticks on which a joint speed limit held a joint back.
    pub speed_limited: u64,
    /// Largest IK residual seen.
    pub max_residual: f64,
}

impl Robot {
    /// The TX-90 with the tool point `tcp` in the flange frame.
    pub fn tx90(tcp: Pose) -> Result<Robot, String> {
        let urdf = urdf_rs::read_from_string(TX90_URDF).map_err(|e| format!("TX-90 URDF: {e}"))?;
        let chain = Chain::from_urdf(&urdf, std::path::Path::new("."))?;
        let lo: Vec<f64> = chain.joints.iter().map(|j| j.lower).collect();
        let hi: Vec<f64> = chain.joints.iter().map(|j| j.upper).collect();
        let speed = TX90_SPEED_DEG.iter().map(|x| x.to_radians()).collect();
        let q = vec![0.0, 0.4, 1.6, 0.0, 1.1, 0.0];
        Ok(Robot {
            chain,
            base: Pose::IDENTITY,
            tcp,
            q,
            lo,
            hi,
            speed,
            residual: 0.0,
            ik_failures: 0,
            speed_limited: 0,
            max_residual: 0.0,
        })
    }

    /// The chain of a joint-space scene (its tool merged in) at the start `start`
    /// (C-space point), within the scene's joint ranges; TX-90 speed limits for a six-joint
    /// chain, 3 rad/s for others.
    pub fn of_space(space: &RobotSpace, start: &[f64]) -> Robot {
        let n = space.chain.dof();
        let speed = if n == 6 {
            TX90_SPEED_DEG.iter().map(|x| x.to_radians()).collect()
        } else {
            vec![3.0; n]
        };
        Robot {
            chain: space.chain.clone(),
            base: space.base,
            tcp: space.tcp,
            q: space.joints(start),
            lo: space.axes.lo.clone(),
            hi: space.axes.hi.clone(),
            speed,
            residual: 0.0,
            ik_failures: 0,
            speed_limited: 0,
            max_residual: 0.0,
        }
    }

    /// The tool pose now.
    pub fn tool(&self) -> Pose {
        self.chain.flange_pose(&self.base, &self.q) * self.tcp
    }

    /// Places the robot at `target` without speed limits (the start of a run): IK from
    /// the current angles. Returns the residual.
    pub fn place(&mut self, target: &Pose) -> f64 {
        let (q, r) = self
            .chain
            .ik(&self.base, &self.tcp, target, &self.q, &self.lo, &self.hi);
        self.q = q;
        self.residual = r;
        r
    }

    /// The largest fraction (at most 1) of the way from the current angles to `sol` that
    /// every joint can go within `dt`.
    fn speed_scale(&self, sol: &[f64], dt: f64) -> f64 {
        (0..self.q.len())
            .map(|i| {
                let dq = (sol[i] - self.q[i]).abs();
                let max = self.speed[i] * dt;
                if dq > max {
                    max / dq
                } else {
                    1.0
                }
            })
            .fold(1.0, f64::min)
    }

    /// The statistics [`Self::step`] keeps: speed-limited ticks, IK failures, the largest
    /// IK residual.
    pub fn counts(&self) -> (u64, u64, f64) {
        (self.speed_limited, self.ik_failures, self.max_residual)
    }

    /// Puts back statistics from [`Self::counts`]: a step tried and not taken is not
    /// counted.
    pub fn set_counts(&mut self, (speed_limited, ik_failures, max_residual): (u64, u64, f64)) {
        self.speed_limited = speed_limited;
        self.ik_failures = ik_failures;
        self.max_residual = max_residual;
    }

    /// One tick towards `target`, as a controller in Cartesian mode moves: IK from the
    /// current angles; when the speed limits do not allow that solution within `dt`, the
    /// tool goes the largest part of the way along the straight line to `target` (its
    /// position linear, its orientation by slerp, found by bisection) whose solution they
    /// allow (at the singularity, where no part of the line is allowed, the shortest part
    /// tried). The joints then move together to the solution, the whole step scaled down
    /// if a joint would still exceed its speed limit × `dt`, within the position limits.
    /// Going straight to a far solution, the tool would leave its line: near the wrist
    /// singularity the solution turns joints 4 and 6 far in opposite directions, and on
    /// the way the held part swings sideways through whatever is beside it. Returns the
    /// tool pose.
    pub fn step(&mut self, target: &Pose, dt: f64) -> Pose {
        let (mut sol, mut r) = self
            .chain
            .track(&self.base, &self.tcp, target, &self.q, &self.lo, &self.hi);
        if self.speed_scale(&sol, dt) < 1.0 {
            self.speed_limited += 1;
            let from = self.tool();
            let (mut lo, mut hi) = (0.0, 1.0);
            let mut found = false;
            for _ in 0..CARTESIAN_BISECTIONS {
                let s = 0.5 * (lo + hi);
                let t = Pose::from_parts(
                    from.translation.lerp(target.translation, s),
                    from.rotation.slerp(target.rotation, s),
                );
                let (sol_s, r_s) = self
                    .chain
                    .track(&self.base, &self.tcp, &t, &self.q, &self.lo, &self.hi);
                let allowed = self.speed_scale(&sol_s, dt) >= 1.0;
                if allowed {
                    lo = s;
                } else {
                    hi = s;
                }
                // Without an allowed part (at the singularity no part of the line is),
                // the shortest part tried: its joint step, scaled, strays least.
                if allowed || !found {
                    (sol, r) = (sol_s, r_s);
                }
                found |= allowed;
            }
        }
        let scale = self.speed_scale(&sol, dt);
        for i in 0..self.q.len() {
            let step = (sol[i] - self.q[i]) * scale;
            self.q[i] = (self.q[i] + step).clamp(self.lo[i], self.hi[i]);
        }
        self.residual = r;
        self.max_residual = self.max_residual.max(r);
        if r > 1e-3 {
            self.ik_failures += 1;
        }
        self.tool()
    }
}
