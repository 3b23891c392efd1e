//! The mapping between the device workspace (metres, radians) and C-space (the unit cube).
//!
//! C-space axis k has a role: a translation along device axis `a` (force), a rotation about
//! device axis `a` (torque), or unrendered. Guidance forces are computed per C-space axis
//! (generalised forces: N on translation axes, N·m on rotation axes) and the mapping hands
//! the rendered ones to the device. A 3-DOF-force device (Omni, Desktop) renders
//! translation only: rotation axes, and point-scene axes beyond the third, are unrendered,
//! and [`Mapping::translation_only`] says so.
//!
//! A joint-space scene (`kind = "robot"`) has no axis roles: its C-space axes are joint
//! ranges, and [`Mapping::robot`] renders their forces at the tool through the arm's
//! Jacobian ([`super::arm`]), which needs the configuration. [`Mapping::render`] is the one
//! call for every kind: a generalised force at a C-space point in, the device wrench and
//! what is lost out, without allocating. Which mapping a scene gets is decided in one place,
//! `crate::sim::mapping::for_scene`, for `guide`, `sim`, `haptic` and the C API alike.

use std::sync::Arc;

use super::arm::{Arm, Rendered};
use super::device::{Device, Wrench};
use super::primitives::Vector;
use crate::space::MAX_DIM;

/// What a C-space axis is on the device.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub enum AxisRole {
    /// Translation along device axis 0..3: force.
    Translation(u8),
    /// Rotation about device axis 0..3: torque.
    Rotation(u8),
    /// Not rendered by this device.
    Unrendered,
}

/// Workspace ↔ C-space: `workspace = offset + scale · (q − ½)` per axis; for a joint-space
/// scene, the arm that renders at the tool (the scale is then the device metres a unit of
/// each joint moves the tool at its lever, for the gains).
#[derive(Clone, Debug, PartialEq)]
pub struct Mapping {
    dimension: usize,
    /// Role of each C-space axis.
    pub roles: [AxisRole; MAX_DIM],
    /// Metres (translation) or radians (rotation) per C-space unit.
    pub scale: Vector,
    /// Workspace value of the cube's centre.
    pub offset: Vector,
    arm: Option<SharedArm>,
    body: bool,
}

/// An arm shared between clones of a mapping (equal when it is the same arm).
#[derive(Clone, Debug)]
struct SharedArm(Arc<Arm>);

impl PartialEq for SharedArm {
    fn eq(&self, other: &Self) -> bool {
        Arc::ptr_eq(&self.0, &other.0)
    }
}

/// Radians per C-space unit on a rotation axis of a rigid-body scene (a full turn; the
/// 6-dof scene kinds may override it).
pub const RADIANS_PER_UNIT: f64 = std::f64::consts::TAU;

impl Mapping {
    /// A point scene of dimension `d`: the first three axes are translations filling the
    /// cube inscribed in the workspace ball; further axes are unrendered.
    pub fn point(device: &Device, d: usize) -> Mapping {
        let d = d.clamp(1, MAX_DIM);
        let t = d.min(3);
        let scale = 2.0 * device.workspace_radius / (t as f64).sqrt();
        let mut roles = [AxisRole::Unrendered; MAX_DIM];
        for (k, r) in roles.iter_mut().enumerate().take(t) {
            *r = AxisRole::Translation(k as u8);
        }
        Mapping {
            dimension: d,
            roles,
            scale: [scale; MAX_DIM],
            offset: [0.0; MAX_DIM],
            arm: None,
            body: false,
        }
    }

    /// A rigid body whose C-space axis k is physical axis `free[k]` (0–2: x, y, z; 3–5:
    /// roll, pitch, yaw) spanning `lo[a]..hi[a]`: translations as for a point of as many
    /// axes, rotations 1:1 (the stylus turns as far as the part: radians per unit = the
    /// axis' span), rendered only by a device with torque.
    pub fn rigid_axes(device: &Device, free: &[usize], lo: &[f64], hi: &[f64]) -> Mapping {
        let translations = free.iter().filter(|&&a| a < 3).count().max(1);
        let mut m = Mapping::point(device, free.len());
        m.body = true;
        let t = 2.0 * device.workspace_radius / (translations.min(3) as f64).sqrt();
        for (k, &a) in free.iter().enumerate().take(MAX_DIM) {
            let span = hi.get(a).copied().unwrap_or(1.0) - lo.get(a).copied().unwrap_or(0.0);
            (m.roles[k], m.scale[k]) = if a < 3 {
                (AxisRole::Translation(a as u8), t)
            } else if device.has_torque() {
                (AxisRole::Rotation((a - 3) as u8), span)
            } else {
                (AxisRole::Unrendered, span)
            };
        }
        m
    }

    /// A joint-space scene: forces rendered at the tool through `arm`.
    pub fn robot(arm: Arm) -> Mapping {
        let d = arm.dimension().clamp(1, MAX_DIM);
        let mut scale = [1.0; MAX_DIM];
        for (k, s) in scale.iter_mut().enumerate().take(arm.dimension()) {
            *s = arm.scale(k);
        }
        Mapping {
            dimension: d,
            roles: [AxisRole::Unrendered; MAX_DIM],
            scale,
            offset: [0.0; MAX_DIM],
            arm: Some(SharedArm(Arc::new(arm))),
            body: true,
        }
    }

    /// The master side of a joint-space scene: the six task coordinates of the arm's tool
    /// ([`super::arm::TaskFrame`]) on the six stylus axes, translations then rotations
    /// (the rotations unrendered on a 3-DOF device).
    pub fn task(arm: &Arm) -> Mapping {
        let mut roles = [AxisRole::Unrendered; MAX_DIM];
        let mut scale = [1.0; MAX_DIM];
        for k in 0..6 {
            roles[k] = if k < 3 {
                AxisRole::Translation(k as u8)
            } else if arm.torque {
                AxisRole::Rotation((k - 3) as u8)
            } else {
                AxisRole::Unrendered
            };
            scale[k] = arm.device_scale[k];
        }
        Mapping {
            dimension: 6,
            roles,
            scale,
            offset: [0.0; MAX_DIM],
            arm: None,
            body: true,
        }
    }

    /// Whether C-space is a body's configuration (a rigid part's pose, an arm's joints)
    /// rather than a point's: its cells are coarse against the task (a level-2 cell spans
    /// a quarter of every angle range), and guidance evaluates them as `crate::guidance`
    /// says.
    pub fn is_body(&self) -> bool {
        self.body
    }

    /// The arm of a joint-space scene.
    pub fn arm(&self) -> Option<&Arm> {
        self.arm.as_ref().map(|a| a.0.as_ref())
    }

    /// Tool metres per device metre (1 unless the scene is a joint-space one).
    pub fn tool_ratio(&self) -> f64 {
        self.arm().map_or(1.0, Arm::ratio)
    }

    /// The device wrench of generalised force `f` (per C-space axis: newtons or newton-
    /// metres as the device feels them) at C-space point `at`, and what the device cannot
    /// render. Point and rigid scenes: by axis role ([`Mapping::to_device`]; `at` unused).
    /// Joint-space scenes: through the arm's Jacobian at `at` (see [`super::arm`]). Never
    /// allocates.
    pub fn render(&self, f: &[f64], at: &[f64], out: &mut Rendered) {
        if let Some(arm) = self.arm() {
            arm.render(f, at, out);
            return;
        }
        *out = Rendered::default();
        out.wrench = self.to_device(f);
        out.tool = out.wrench;
        for k in 0..self.dimension.min(f.len()) {
            if self.roles[k] == AxisRole::Unrendered {
                out.lost[k] = f[k];
            }
        }
    }

    /// Generalised forces per C-space axis of device wrench `w` at C-space point `at`: the
    /// inverse of [`Mapping::render`] on what is rendered.
    pub fn from_device_at(&self, w: &Wrench, at: &[f64], out: &mut Vector) {
        match self.arm() {
            Some(arm) => arm.from_device(w, at, out),
            None => self.from_device(w, out),
        }
    }

    /// A rigid body in SE(3) (d = 6: x, y, z, then three rotation axes): translations as
    /// for a 3-d point, rotations [`RADIANS_PER_UNIT`] per unit, rendered only by a device
    /// with torque.
    pub fn rigid(device: &Device) -> Mapping {
        let mut m = Mapping::point(device, 6);
        m.body = true;
        for k in 3..6 {
            m.roles[k] = if device.has_torque() {
                AxisRole::Rotation((k - 3) as u8)
            } else {
                AxisRole::Unrendered
            };
            m.scale[k] = RADIANS_PER_UNIT;
        }
        m
    }

    /// C-space dimension.
    pub fn dimension(&self) -> usize {
        self.dimension
    }

    /// Whether some C-space axis carries no force on this device (rotations on a 3-DOF
    /// device, point axes beyond the third).
    pub fn translation_only(&self) -> bool {
        if let Some(arm) = self.arm() {
            return !arm.torque;
        }
        self.roles[..self.dimension]
            .iter()
            .all(|r| !matches!(r, AxisRole::Rotation(_)))
    }

    /// The C-space axes the device does not render at all (none on a joint-space scene:
    /// every joint moves the tool; what a 3-DOF device loses there is the tool torque,
    /// [`Rendered::tool_lost`]).
    pub fn unrendered(&self) -> impl Iterator<Item = usize> + '_ {
        let joint_space = self.arm.is_some();
        (0..self.dimension).filter(move |&k| !joint_space && self.roles[k] == AxisRole::Unrendered)
    }

    /// Workspace coordinates of C-space point `q` (per C-space axis).
    pub fn to_workspace(&self, q: &[f64], out: &mut Vector) {
        for k in 0..self.dimension.min(q.len()) {
            out[k] = self.offset[k] + self.scale[k] * (q[k] - 0.5);
        }
    }

    /// C-space point of workspace coordinates `w` (per C-space axis).
    pub fn to_cspace(&self, w: &[f64], out: &mut Vector) {
        for k in 0..self.dimension.min(w.len()) {
            out[k] = 0.5 + (w[k] - self.offset[k]) / self.scale[k];
        }
    }

    /// Spring gains per C-space axis for stiffness `k` (N/m, or N·m/rad on rotation axes).
    pub fn gains(&self, translation: f64, rotation: f64) -> Vector {
        let mut g = [0.0; MAX_DIM];
        for k in 0..self.dimension {
            let stiffness = match self.roles[k] {
                AxisRole::Rotation(_) => rotation,
                _ => translation,
            };
            g[k] = stiffness * self.scale[k];
        }
        g
    }

    /// Viscous gains per C-space axis: damping `b` (N·s/m) times scale².
    pub fn damping(&self, translation: f64, rotation: f64) -> Vector {
        let mut g = [0.0; MAX_DIM];
        for k in 0..self.dimension {
            let b = match self.roles[k] {
                AxisRole::Rotation(_) => rotation,
                _ => translation,
            };
            g[k] = b * self.scale[k] * self.scale[k];
        }
        g
    }

    /// The device wrench of generalised forces per C-space axis by axis role (unrendered
    /// axes dropped). A joint-space mapping has no roles: use [`Mapping::render`].
    pub fn to_device(&self, f: &[f64]) -> Wrench {
        let mut w = [0.0; 6];
        for k in 0..self.dimension.min(f.len()) {
            match self.roles[k] {
                AxisRole::Translation(a) => w[a as usize % 3] += f[k],
                AxisRole::Rotation(a) => w[3 + a as usize % 3] += f[k],
                AxisRole::Unrendered => {}
            }
        }
        w
    }

    /// Generalised forces per C-space axis of a device wrench (the inverse of
    /// [`Mapping::to_device`] on the rendered axes; unrendered axes get 0).
    pub fn from_device(&self, w: &Wrench, out: &mut Vector) {
        for k in 0..self.dimension {
            out[k] = match self.roles[k] {
                AxisRole::Translation(a) => w[a as usize % 3],
                AxisRole::Rotation(a) => w[3 + a as usize % 3],
                AxisRole::Unrendered => 0.0,
            };
        }
    }
}
