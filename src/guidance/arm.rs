//! Joint-space scenes (`kind = "robot"`) rendered at the tool.
//!
//! The field lives in the unit cube of the joint ranges, but the operator holds the tool:
//! the device pose commands a tool pose through a [`TaskFrame`] (six task coordinates,
//! position then rotation, on the six stylus axes), inverse kinematics gives the joint
//! angles q, and the field is evaluated at their unit coordinates u.
//!
//! The guidance, a generalised force per C-space axis, comes back the other way:
//!
//! 1. per axis, `F_u[k]` is a force in device newtons at the axis' lever `L_k = ℓ_k / ρ`
//!    (ℓ_k the tool's distance from that joint at the start, at least [`MIN_LEVER`]; ρ the
//!    tool's metres per device metre), so the joint torque is `F_q[k] = L_k F_u[k]` (N·m);
//! 2. the tool wrench solves `J(q)ᵀ w = F_q`, J the geometric Jacobian at the tool point
//!    (robot base frame) with the angular rows weighted by [`WRENCH_LENGTH`]:
//!    `w = W² J (Jᵀ W² J + λ² I)⁻¹ F_q`. With λ = 0 and six joints this is exactly
//!    `w = J⁻ᵀ F_q`, so `F_q · δq = w · δx` for every motion δx = J δq (the wrench does
//!    the same work as the joint force). Near a singularity (smallest singular value σ of
//!    W J below [`SIGMA_DAMPED`]) damped least squares: `λ² = λ_max² (1 − (σ/σ₀)²)`, so
//!    the wrench stays finite (at most |F_q| / 2λ_max) where J⁻ᵀ would blow up;
//! 3. the tool wrench reaches the device power-conjugately through the task frame: the
//!    force times the tool's metres per device metre, the torque through the rotation's
//!    Jacobian times the tool's radians per stylus radian. A 3-DOF device renders the
//!    force; the torque is lost, and [`Rendered::lost`] says what that costs per C-space
//!    axis. The device wrench is scaled down where its force would exceed the norm of the
//!    generalised force (the mapping redistributes guidance, it does not amplify it);
//!    [`Rendered::tool`] keeps the exact `J⁻ᵀ F_q`.
//!
//! Everything here is fixed-size and allocation-free except [`Arm::new`]; inverse
//! kinematics uses the chain's allocation-free damped least squares
//! ([`Chain::ik_into`]).

use parry3d_f64::math::{Pose, Rotation, Vector};

use super::device::{Device, Wrench};
use crate::space::robot::Chain;
use crate::space::MAX_DIM;

/// Length (m) weighting the angular rows of the Jacobian: a radian of tool rotation counts
/// like this many metres of tool motion when the wrench is chosen and σ is measured.
pub const WRENCH_LENGTH: f64 = 0.1;

/// Below this smallest singular value of the weighted Jacobian (m per rad) the wrench is
/// damped.
pub const SIGMA_DAMPED: f64 = 0.02;

/// The largest damping λ (m), reached at an exact singularity.
pub const LAMBDA_MAX: f64 = 0.02;

/// The shortest lever of a C-space axis (m).
pub const MIN_LEVER: f64 = 0.1;

/// The operator's task space: six unit coordinates t ↔ a tool pose in the robot's base
/// frame. `position = centre + size (t[0..3] − ½)`, `orientation = rotation ·
/// Exp(span (t[3..6] − ½))` (a rotation vector in the tool frame of the cube's centre).
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct TaskFrame {
    /// Tool position at the cube's centre (m).
    pub centre: Vector,
    /// Tool orientation at the cube's centre.
    pub rotation: Rotation,
    /// Metres per task unit.
    pub size: f64,
    /// Radians per task unit.
    pub span: f64,
}

impl TaskFrame {
    /// The frame whose cube holds both `start` and `goal` within [0.1, 0.9]: centred
    /// half-way (position, and rotation along the geodesic), at least 0.1 m and 0.5 rad per
    /// unit.
    pub fn between(start: &Pose, goal: &Pose) -> TaskFrame {
        let dp = goal.translation - start.translation;
        let phi = log(start.rotation.inverse() * goal.rotation);
        let reach = dp.abs().max_element();
        let turn = phi.abs().max_element();
        TaskFrame {
            centre: start.translation + dp * 0.5,
            rotation: start.rotation * Rotation::from_scaled_axis(phi * 0.5),
            size: (reach / 0.8).max(0.1),
            span: (turn / 0.8).max(0.5),
        }
    }

    /// The tool pose of task point `t` (six entries).
    pub fn pose(&self, t: &[f64]) -> Pose {
        let p = Vector::new(t[0] - 0.5, t[1] - 0.5, t[2] - 0.5) * self.size + self.centre;
        let phi = Vector::new(t[3] - 0.5, t[4] - 0.5, t[5] - 0.5) * self.span;
        Pose::from_parts(p, self.rotation * Rotation::from_scaled_axis(phi))
    }

    /// The rotation vector φ of a tool orientation (`orientation = rotation · Exp(φ)`).
    pub fn phi(&self, orientation: Rotation) -> Vector {
        log(self.rotation.inverse() * orientation)
    }

    /// The task point of a tool pose (the inverse of [`TaskFrame::pose`]).
    pub fn coords(&self, pose: &Pose, t: &mut [f64]) {
        let p = (pose.translation - self.centre) / self.size;
        let phi = self.phi(pose.rotation) / self.span;
        for k in 0..3 {
            t[k] = 0.5 + p[k];
            t[3 + k] = 0.5 + phi[k];
        }
    }
}

/// The rotation vector of `r`, the shorter way round (angle in [0, π]).
pub fn log(r: Rotation) -> Vector {
    let r = if r.w < 0.0 { -r } else { r };
    let v = Vector::new(r.x, r.y, r.z);
    let s = v.length();
    if s < 1e-300 {
        return Vector::ZERO;
    }
    let angle = 2.0 * s.atan2(r.w);
    v * (angle / s)
}

/// The right Jacobian of the rotation vector: `Rᵀ Ṙ = [J_r(φ) φ̇]×` for `R = R₀ Exp(φ)`,
/// rows of a 3 × 3 matrix.
pub fn right_jacobian(phi: Vector) -> [[f64; 3]; 3] {
    let t = phi.length();
    let (a, b) = if t < 1e-6 {
        (0.5 - t * t / 24.0, 1.0 / 6.0 - t * t / 120.0)
    } else {
        ((1.0 - t.cos()) / (t * t), (t - t.sin()) / (t * t * t))
    };
    let k = [
        [0.0, -phi.z, phi.y],
        [phi.z, 0.0, -phi.x],
        [-phi.y, phi.x, 0.0],
    ];
    let mut j = [[0.0; 3]; 3];
    for r in 0..3 {
        for c in 0..3 {
            let k2: f64 = (0..3).map(|i| k[r][i] * k[i][c]).sum();
            j[r][c] = if r == c { 1.0 } else { 0.0 } - a * k[r][c] + b * k2;
        }
    }
    j
}

/// A joint-space scene's rendering: the chain, the joint ranges of the C-space cube, the
/// levers, the task frame and the device scales (see the module docs).
#[derive(Clone, Debug)]
pub struct Arm {
    chain: Chain,
    base: Pose,
    tcp: Pose,
    dof: usize,
    dimension: usize,
    /// Lower end of every joint's range (rad).
    lo: [f64; MAX_DIM],
    /// Upper end of every joint's range (rad).
    hi: [f64; MAX_DIM],
    /// C-space axis k is joint `free[k]`.
    free: [usize; MAX_DIM],
    /// Lever of each C-space axis in device metres: the tool's distance from the joint at
    /// the start (at least [`MIN_LEVER`]) over the tool metres per device metre. A force of
    /// `F` newtons on axis k is the joint torque `lever[k] · F`.
    pub lever: [f64; MAX_DIM],
    /// The operator's task space.
    pub task: TaskFrame,
    /// Device metres (first three) or radians (last three) per task unit.
    pub device_scale: [f64; 6],
    /// Whether the device renders torque.
    pub torque: bool,
}

/// The tool wrench of a joint-space force.
#[derive(Clone, Copy, Debug, Default, PartialEq)]
pub struct ToolWrench {
    /// Force (N) at the tool point, then torque (N·m), robot base frame.
    pub wrench: Wrench,
    /// Damping λ used (m); 0 for the exact J⁻ᵀ.
    pub damping: f64,
    /// Smallest singular value of the weighted Jacobian (m per rad).
    pub sigma_min: f64,
}

/// What the device is asked to render for a generalised force, and what it cannot.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct Rendered {
    /// The device command: force (N) along the device axes, then torque (N·m), before the
    /// safety limiter.
    pub wrench: Wrench,
    /// Joint-space scenes: the tool wrench (force at the tool point, torque; robot base
    /// frame). Other scenes: the device command again.
    pub tool: Wrench,
    /// The part of `tool` the device does not render (a 3-DOF device: the torque).
    pub tool_lost: Wrench,
    /// Per C-space axis, the generalised force not rendered: the input minus what the
    /// rendered wrench is worth on that axis (unrendered axes lose all of theirs).
    pub lost: [f64; MAX_DIM],
    /// Damped least squares λ (m) in use; 0 when the exact J⁻ᵀ was used or the scene is
    /// not a joint-space one.
    pub damping: f64,
    /// Joint-space scenes: the smallest singular value of the weighted Jacobian (m per
    /// rad); otherwise infinite.
    pub sigma_min: f64,
}

impl Default for Rendered {
    fn default() -> Self {
        Rendered {
            wrench: [0.0; 6],
            tool: [0.0; 6],
            tool_lost: [0.0; 6],
            lost: [0.0; MAX_DIM],
            damping: 0.0,
            sigma_min: f64::INFINITY,
        }
    }
}

impl Arm {
    /// The rendering of `chain` at `base` with tool point `tcp` (flange frame), over joint
    /// ranges `lo`..`hi` (rad, every joint; a joint whose range is one value is fixed and
    /// no C-space axis), for a task from C-space point `start` to `goal`, on `device`.
    #[allow(clippy::too_many_arguments)]
    pub fn new(
        chain: Chain,
        base: Pose,
        tcp: Pose,
        lo: &[f64],
        hi: &[f64],
        start: &[f64],
        goal: &[f64],
        device: &Device,
    ) -> Result<Arm, String> {
        let dof = chain.dof();
        if dof > MAX_DIM || lo.len() != dof || hi.len() != dof {
            return Err(format!(
                "a joint-space rendering needs at most {MAX_DIM} joints with one range each \
                 ({dof} joints, {} ranges)",
                lo.len().min(hi.len())
            ));
        }
        let mut arm = Arm {
            chain,
            base,
            tcp,
            dof,
            dimension: 0,
            lo: [0.0; MAX_DIM],
            hi: [0.0; MAX_DIM],
            free: [0; MAX_DIM],
            lever: [MIN_LEVER; MAX_DIM],
            task: TaskFrame {
                centre: Vector::ZERO,
                rotation: Rotation::IDENTITY,
                size: 1.0,
                span: 1.0,
            },
            device_scale: [1.0; 6],
            torque: device.has_torque(),
        };
        for j in 0..dof {
            arm.lo[j] = lo[j];
            arm.hi[j] = hi[j];
            if hi[j] > lo[j] {
                arm.free[arm.dimension] = j;
                arm.dimension += 1;
            }
        }
        let d = arm.dimension;
        if start.len() != d || goal.len() != d {
            return Err(format!(
                "start and goal need {d} coordinates (got {} and {})",
                start.len(),
                goal.len()
            ));
        }
        let mut q = [0.0; MAX_DIM];
        arm.joints(start, &mut q);
        let start_pose = arm.tool_pose(&q[..dof]);
        let frames = arm.chain.link_poses(&arm.base, &q[..dof]);
        arm.joints(goal, &mut q);
        let goal_pose = arm.tool_pose(&q[..dof]);
        arm.task = TaskFrame::between(&start_pose, &goal_pose);
        // The task cube on the device: the cube inscribed in the workspace ball; rotations
        // at most 2 rad per unit (the task cube's [0.1, 0.9] within a ±0.8 rad gimbal).
        let t = 2.0 * device.workspace_radius / 3f64.sqrt();
        let r = arm.task.span.min(2.0);
        arm.device_scale = [t, t, t, r, r, r];
        let ratio = arm.ratio();
        for k in 0..d {
            let j = arm.free[k];
            let o = (frames[j] * arm.chain.joints[j].origin).translation;
            arm.lever[k] = (start_pose.translation - o).length().max(MIN_LEVER) / ratio;
        }
        Ok(arm)
    }

    /// Tool metres per device metre.
    pub fn ratio(&self) -> f64 {
        self.task.size / self.device_scale[0]
    }

    /// C-space dimension (free joints).
    pub fn dimension(&self) -> usize {
        self.dimension
    }

    /// Joints of the chain.
    pub fn dof(&self) -> usize {
        self.dof
    }

    /// The chain.
    pub fn chain(&self) -> &Chain {
        &self.chain
    }

    /// Radians per unit on C-space axis `k`.
    pub fn span(&self, k: usize) -> f64 {
        let j = self.free[k];
        self.hi[j] - self.lo[j]
    }

    /// Metres of tool motion per unit along C-space axis `k` at its lever: the scale the
    /// guidance gains use.
    pub fn scale(&self, k: usize) -> f64 {
        self.lever[k] * self.span(k)
    }

    /// Joint angles (rad, every joint) of C-space point `u`.
    pub fn joints(&self, u: &[f64], q: &mut [f64; MAX_DIM]) {
        q[..self.dof].copy_from_slice(&self.lo[..self.dof]);
        for k in 0..self.dimension.min(u.len()) {
            let j = self.free[k];
            q[j] = self.lo[j] + u[k] * (self.hi[j] - self.lo[j]);
        }
    }

    /// C-space point of joint angles `q` (rad, every joint).
    pub fn unit(&self, q: &[f64], u: &mut [f64]) {
        for k in 0..self.dimension.min(u.len()) {
            let j = self.free[k];
            u[k] = (q[j] - self.lo[j]) / (self.hi[j] - self.lo[j]);
        }
    }

    /// The tool pose at joint angles `q` (rad, every joint).
    pub fn tool_pose(&self, q: &[f64]) -> Pose {
        self.chain.tool_pose(&self.base, &self.tcp, q)
    }

    /// The geometric Jacobian at C-space point `u`, one column (linear m/rad, then angular
    /// 1/rad; base frame) per C-space axis. Returns the tool pose.
    pub fn jacobian(&self, u: &[f64], out: &mut [[f64; 6]; MAX_DIM]) -> Pose {
        let mut q = [0.0; MAX_DIM];
        self.joints(u, &mut q);
        let mut all = [[0.0; 6]; MAX_DIM];
        let tool = self
            .chain
            .jacobian(&self.base, &self.tcp, &q[..self.dof], &mut all);
        for k in 0..self.dimension {
            out[k] = all[self.free[k]];
        }
        tool
    }

    /// The tool wrench whose work equals that of joint torques `fq` (N·m per C-space axis)
    /// at C-space point `u` (see the module docs). Also returns the tool pose.
    pub fn tool_wrench(&self, u: &[f64], fq: &[f64]) -> (ToolWrench, Pose) {
        let d = self.dimension;
        let mut jac = [[0.0; 6]; MAX_DIM];
        let tool = self.jacobian(u, &mut jac);
        for col in jac.iter_mut().take(d) {
            for x in &mut col[3..] {
                *x *= WRENCH_LENGTH;
            }
        }
        // A = (W J)ᵀ (W J), d × d.
        let mut a = [[0.0; MAX_DIM]; MAX_DIM];
        for r in 0..d {
            for c in 0..d {
                a[r][c] = (0..6).map(|i| jac[r][i] * jac[c][i]).sum();
            }
        }
        let sigma = smallest_eigenvalue(&a, d).max(0.0).sqrt();
        let lambda2 = damping2(sigma);
        for (k, row) in a.iter_mut().enumerate().take(d) {
            row[k] += lambda2;
        }
        let mut y = [0.0; MAX_DIM];
        y[..d].copy_from_slice(&fq[..d]);
        let mut out = ToolWrench {
            wrench: [0.0; 6],
            damping: lambda2.sqrt(),
            sigma_min: sigma,
        };
        if !cholesky_solve(&mut a, d, &mut y) {
            return (out, tool);
        }
        for i in 0..6 {
            let w: f64 = (0..d).map(|k| jac[k][i] * y[k]).sum();
            out.wrench[i] = if i < 3 { w } else { w * WRENCH_LENGTH };
        }
        (out, tool)
    }

    /// Renders the generalised force `f` (N at each axis' lever) at C-space point `u`.
    pub fn render(&self, f: &[f64], u: &[f64], out: &mut Rendered) {
        *out = Rendered::default();
        let d = self.dimension.min(f.len());
        let mut fq = [0.0; MAX_DIM];
        for k in 0..d {
            fq[k] = self.lever[k] * f[k];
        }
        let (w, tool) = self.tool_wrench(u, &fq);
        out.tool = w.wrench;
        out.damping = w.damping;
        out.sigma_min = w.sigma_min;
        let mut kept = w.wrench;
        if !self.torque {
            for i in 3..6 {
                out.tool_lost[i] = kept[i];
                kept[i] = 0.0;
            }
        }
        out.wrench = self.device_wrench(&kept, &tool);
        // The Jacobian redistributes the guidance over the tool's axes but does not amplify
        // it: the device force is at most the norm of the generalised force (J⁻ᵀ can
        // multiply it several times near a singularity).
        let given = f[..d].iter().map(|x| x * x).sum::<f64>().sqrt();
        let felt = out.wrench[..3].iter().map(|x| x * x).sum::<f64>().sqrt();
        if felt > given && felt > 0.0 {
            let k = given / felt;
            out.wrench.iter_mut().for_each(|x| *x *= k);
            kept.iter_mut().for_each(|x| *x *= k);
        }
        let mut worth = [0.0; MAX_DIM];
        self.axis_forces(u, &kept, &mut worth);
        for k in 0..d {
            out.lost[k] = f[k] - worth[k];
        }
    }

    /// The device wrench of a tool wrench (power-conjugate through the task frame).
    fn device_wrench(&self, tool_wrench: &Wrench, tool: &Pose) -> Wrench {
        let mut out = [0.0; 6];
        for i in 0..3 {
            out[i] = tool_wrench[i] * self.task.size / self.device_scale[i];
        }
        if self.torque {
            let m = Vector::new(tool_wrench[3], tool_wrench[4], tool_wrench[5]);
            let body = tool.rotation.inverse() * m;
            let jr = right_jacobian(self.task.phi(tool.rotation));
            for i in 0..3 {
                let t: f64 = (0..3).map(|r| jr[r][i] * body[r]).sum();
                out[3 + i] = t * self.task.span / self.device_scale[3 + i];
            }
        }
        out
    }

    /// The tool wrench of a device wrench (the inverse of the rendering's last step; the
    /// torque is zero on a 3-DOF device), at tool pose `tool`.
    pub fn tool_wrench_of_device(&self, w: &Wrench, tool: &Pose) -> Wrench {
        let mut out = [0.0; 6];
        for i in 0..3 {
            out[i] = w[i] * self.device_scale[i] / self.task.size;
        }
        if self.torque {
            // Jrᵀ b = t  →  b = Jr⁻ᵀ t.
            let jr = right_jacobian(self.task.phi(tool.rotation));
            let mut t = [0.0; 3];
            for i in 0..3 {
                t[i] = w[3 + i] * self.device_scale[3 + i] / self.task.span;
            }
            let mut jt = [[0.0; MAX_DIM]; MAX_DIM];
            for r in 0..3 {
                for c in 0..3 {
                    jt[r][c] = jr[c][r];
                }
            }
            let mut b = [0.0; MAX_DIM];
            b[..3].copy_from_slice(&t);
            if solve_small(&mut jt, 3, &mut b) {
                let m = tool.rotation * Vector::new(b[0], b[1], b[2]);
                out[3] = m.x;
                out[4] = m.y;
                out[5] = m.z;
            }
        }
        out
    }

    /// What a tool wrench is worth on each C-space axis: `(Jᵀ w)_k / ℓ_k` (N at the
    /// lever).
    pub fn axis_forces(&self, u: &[f64], tool_wrench: &Wrench, out: &mut [f64; MAX_DIM]) {
        let mut jac = [[0.0; 6]; MAX_DIM];
        self.jacobian(u, &mut jac);
        for k in 0..self.dimension {
            let t: f64 = (0..6).map(|i| jac[k][i] * tool_wrench[i]).sum();
            out[k] = t / self.lever[k];
        }
    }

    /// Per C-space axis, what the device wrench `w` is worth at `u`.
    pub fn from_device(&self, w: &Wrench, u: &[f64], out: &mut [f64; MAX_DIM]) {
        let mut q = [0.0; MAX_DIM];
        self.joints(u, &mut q);
        let tool = self.tool_pose(&q[..self.dof]);
        let tw = self.tool_wrench_of_device(w, &tool);
        self.axis_forces(u, &tw, out);
    }

    /// The device pose (six stylus axes) that commands tool pose `tool`.
    pub fn device_pose(&self, tool: &Pose, out: &mut [f64; 6]) {
        let mut t = [0.0; 6];
        self.task.coords(tool, &mut t);
        for k in 0..6 {
            out[k] = self.device_scale[k] * (t[k] - 0.5);
        }
    }

    /// The tool pose device pose `x` (six stylus axes) commands.
    pub fn commanded_tool(&self, x: &[f64]) -> Pose {
        let mut t = [0.5; 6];
        for k in 0..6.min(x.len()) {
            t[k] = 0.5 + x[k] / self.device_scale[k];
        }
        self.task.pose(&t)
    }

    /// Joint-space velocity (C-space units per second) of a tool twist (linear m/s then
    /// angular rad/s, base frame) at C-space point `u`: the damped least-squares inverse of
    /// the Jacobian, weighted as the wrench is.
    pub fn joint_rates(&self, u: &[f64], twist: &Wrench, out: &mut [f64]) {
        let d = self.dimension;
        let mut jac = [[0.0; 6]; MAX_DIM];
        self.jacobian(u, &mut jac);
        let mut wt = *twist;
        for col in jac.iter_mut().take(d) {
            for x in &mut col[3..] {
                *x *= WRENCH_LENGTH;
            }
        }
        for x in &mut wt[3..] {
            *x *= WRENCH_LENGTH;
        }
        let mut a = [[0.0; MAX_DIM]; MAX_DIM];
        let mut b = [0.0; MAX_DIM];
        for r in 0..d {
            for c in 0..d {
                a[r][c] = (0..6).map(|i| jac[r][i] * jac[c][i]).sum();
            }
            b[r] = (0..6).map(|i| jac[r][i] * wt[i]).sum();
        }
        let sigma = smallest_eigenvalue(&a, d).max(0.0).sqrt();
        let lambda2 = damping2(sigma);
        for (k, row) in a.iter_mut().enumerate().take(d) {
            row[k] += lambda2;
        }
        if !cholesky_solve(&mut a, d, &mut b) {
            b = [0.0; MAX_DIM];
        }
        for k in 0..d.min(out.len()) {
            out[k] = b[k] / self.span(k);
        }
    }

    /// The tool twist of a device velocity `v` (six stylus axes) with the tool at `tool`.
    pub fn tool_twist(&self, v: &[f64], tool: &Pose) -> Wrench {
        let mut out = [0.0; 6];
        for i in 0..3 {
            out[i] = v.get(i).copied().unwrap_or(0.0) * self.task.size / self.device_scale[i];
        }
        let mut rate = [0.0; 3];
        for i in 0..3 {
            rate[i] =
                v.get(3 + i).copied().unwrap_or(0.0) * self.task.span / self.device_scale[3 + i];
        }
        let jr = right_jacobian(self.task.phi(tool.rotation));
        let body = Vector::new(
            (0..3).map(|c| jr[0][c] * rate[c]).sum(),
            (0..3).map(|c| jr[1][c] * rate[c]).sum(),
            (0..3).map(|c| jr[2][c] * rate[c]).sum(),
        );
        let w = tool.rotation * body;
        out[3] = w.x;
        out[4] = w.y;
        out[5] = w.z;
        out
    }

    /// Inverse kinematics without allocating: the C-space point whose tool pose is
    /// `tool`, from the joints of `seed` (a C-space point), within the joint ranges. Writes
    /// `u` and returns the residual (m + rad).
    pub fn inverse_kinematics(&self, tool: &Pose, seed: &[f64], u: &mut [f64]) -> f64 {
        let mut q = [0.0; MAX_DIM];
        self.joints(seed, &mut q);
        let (mut sol, mut scratch) = ([0.0; MAX_DIM], [0.0; MAX_DIM]);
        let r = self.chain.ik_into(
            &self.base,
            &self.tcp,
            tool,
            &q[..self.dof],
            &self.lo[..self.dof],
            &self.hi[..self.dof],
            &mut sol[..self.dof],
            &mut scratch[..self.dof],
        );
        self.unit(&sol[..self.dof], u);
        r
    }
}

/// λ² of the damped least squares for smallest singular value `sigma`.
fn damping2(sigma: f64) -> f64 {
    if sigma < SIGMA_DAMPED {
        LAMBDA_MAX * LAMBDA_MAX * (1.0 - (sigma / SIGMA_DAMPED).powi(2))
    } else {
        0.0
    }
}

/// The smallest eigenvalue of the symmetric `d` × `d` block of `a` (cyclic Jacobi, at most
/// 50 sweeps; NaN-safe: a non-finite entry gives 0).
pub fn smallest_eigenvalue(a: &[[f64; MAX_DIM]; MAX_DIM], d: usize) -> f64 {
    let mut m = *a;
    if (0..d).any(|r| (0..d).any(|c| !m[r][c].is_finite())) {
        return 0.0;
    }
    for _ in 0..50 {
        let off: f64 = (0..d)
            .flat_map(|r| (0..d).filter(move |&c| c != r).map(move |c| (r, c)))
            .map(|(r, c)| m[r][c] * m[r][c])
            .sum();
        let diag: f64 = (0..d).map(|r| m[r][r] * m[r][r]).sum();
        if off <= 1e-30 * diag.max(1e-300) {
            break;
        }
        for p in 0..d {
            for q in p + 1..d {
                if m[p][q] == 0.0 {
                    continue;
                }
                let theta = (m[q][q] - m[p][p]) / (2.0 * m[p][q]);
                let t = theta.signum() / (theta.abs() + (theta * theta + 1.0).sqrt());
                let t = if theta == 0.0 { 1.0 } else { t };
                let c = 1.0 / (t * t + 1.0).sqrt();
                let s = t * c;
                for k in 0..d {
                    let (mkp, mkq) = (m[k][p], m[k][q]);
                    m[k][p] = c * mkp - s * mkq;
                    m[k][q] = s * mkp + c * mkq;
                }
                for k in 0..d {
                    let (mpk, mqk) = (m[p][k], m[q][k]);
                    m[p][k] = c * mpk - s * mqk;
                    m[q][k] = s * mpk + c * mqk;
                }
            }
        }
    }
    (0..d).map(|r| m[r][r]).fold(f64::INFINITY, f64::min)
}

/// Solves the symmetric positive definite `d` × `d` system in place (Cholesky); false if
/// it is not positive definite.
fn cholesky_solve(a: &mut [[f64; MAX_DIM]; MAX_DIM], d: usize, b: &mut [f64; MAX_DIM]) -> bool {
    for j in 0..d {
        let mut s = a[j][j];
        for k in 0..j {
            s -= a[j][k] * a[j][k];
        }
        if !(s > 0.0) {
            return false;
        }
        a[j][j] = s.sqrt();
        for i in j + 1..d {
            let mut s = a[i][j];
            for k in 0..j {
                s -= a[i][k] * a[j][k];
            }
            a[i][j] = s / a[j][j];
        }
    }
    for i in 0..d {
        let mut s = b[i];
        for k in 0..i {
            s -= a[i][k] * b[k];
        }
        b[i] = s / a[i][i];
    }
    for i in (0..d).rev() {
        let mut s = b[i];
        for k in i + 1..d {
            s -= a[k][i] * b[k];
        }
        b[i] = s / a[i][i];
    }
    true
}

/// Solves a small general system in place (Gaussian elimination, partial pivoting); false
/// if singular.
fn solve_small(a: &mut [[f64; MAX_DIM]; MAX_DIM], d: usize, b: &mut [f64; MAX_DIM]) -> bool {
    for c in 0..d {
        let p = (c..d)
            .max_by(|&x, &y| a[x][c].abs().total_cmp(&a[y][c].abs()))
            .unwrap_or(c);
        if !(a[p][c].abs() > 1e-300) {
            return false;
        }
        a.swap(c, p);
        b.swap(c, p);
        for r in c + 1..d {
            let f = a[r][c] / a[c][c];
            for k in c..d {
                a[r][k] -= f * a[c][k];
            }
            b[r] -= f * b[c];
        }
    }
    for r in (0..d).rev() {
        let mut s = b[r];
        for k in r + 1..d {
            s -= a[r][k] * b[k];
        }
        b[r] = s / a[r][r];
    }
    true
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn the_right_jacobian_maps_rotation_vector_rates_to_body_rates() {
        let phi = Vector::new(0.7, -0.4, 1.1);
        let v = Vector::new(0.3, 0.2, -0.5);
        let h = 1e-6;
        let r0 = Rotation::from_scaled_axis(phi);
        let r1 = Rotation::from_scaled_axis(phi + v * h);
        let body = log(r0.inverse() * r1) / h;
        let j = right_jacobian(phi);
        for r in 0..3 {
            let jv = j[r][0] * v.x + j[r][1] * v.y + j[r][2] * v.z;
            assert!((jv - body[r]).abs() < 1e-6, "{r}: {jv} vs {}", body[r]);
        }
    }

    #[test]
    fn jacobi_finds_the_smallest_eigenvalue() {
        let mut a = [[0.0; MAX_DIM]; MAX_DIM];
        // Q diag(4, 1e-3, 2) Qᵀ for a rotation Q in the (0, 1) and (1, 2) planes.
        let (c, s) = (0.6f64, 0.8f64);
        let d = [4.0, 1e-3, 2.0];
        let q = [[c, -s, 0.0], [s * c, c * c, -s], [s * s, s * c, c]];
        for r in 0..3 {
            for k in 0..3 {
                a[r][k] = (0..3).map(|i| q[r][i] * d[i] * q[k][i]).sum();
            }
        }
        let m = smallest_eigenvalue(&a, 3);
        assert!((m - 1e-3).abs() < 1e-12, "{m}");
        a[0][0] = f64::NAN;
        assert_eq!(smallest_eigenvalue(&a, 3), 0.0);
    }
}
