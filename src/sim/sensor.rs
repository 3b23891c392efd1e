//! Contact of the robot's tool or part with the workspace, the wrist force sensor that
//! measures it, and the virtual-reaction model of rigid-part scenes for the guidance.
//!
//! The environment is stiff but compliant (`k_env`, with damping of the inward motion):
//! the contact wrench on the part is `k_env · depth · n − b_env (v·n) n` per contact,
//! `n` the direction out of the obstacle, and its moment about the part's origin. The
//! position-controlled robot does go `depth` into that compliance: `depth > 0` is a
//! collision tick.
//!
//! - `cspace` scenes: the tool point's C-space position against the scene's boxes (and
//!   the cube's faces), depth and normal from [`BoxPenetration`] scaled to metres.
//! - `rigid` scenes: every part piece against every obstacle piece, depth and normal from
//!   parry's contact query (f64).

use parry3d_f64::math::{Pose, Vector};
use parry3d_f64::query;

use super::robot::{physical, ToolMap};
use crate::guidance::{BoxPenetration, Penetration, PenetrationModel};
use crate::rng::SplitMix;
use crate::space::rigid::RigidSpace;
use crate::space::MAX_DIM;

/// The contact state of the part this tick.
#[derive(Clone, Copy, Debug, Default, PartialEq)]
pub struct Contact {
    /// Deepest penetration (m); 0 when free.
    pub depth: f64,
    /// Force on the part (N), scene/world frame.
    pub force: Vector,
    /// Torque on the part about its origin (N·m).
    pub torque: Vector,
}

/// What the slave's tool or part touches.
#[derive(Clone, Debug)]
pub enum ContactModel {
    /// Boxes in C-space, the tool moving over a [`ToolMap::Plane`].
    Boxes {
        /// The penetration model (cube faces as walls).
        boxes: BoxPenetration,
        /// Metres per C-space unit.
        size: f64,
        /// Environment stiffness (N/m).
        stiffness: f64,
        /// Environment damping (N·s/m).
        damping: f64,
    },
    /// A rigid part among obstacles.
    Rigid {
        /// Part and obstacles.
        space: Box<RigidSpace>,
        /// Environment stiffness (N/m).
        stiffness: f64,
        /// Environment damping (N·s/m).
        damping: f64,
    },
}

impl ContactModel {
    /// The environment stiffness (N/m).
    pub fn stiffness(&self) -> f64 {
        match self {
            ContactModel::Boxes { stiffness, .. } | ContactModel::Rigid { stiffness, .. } => {
                *stiffness
            }
        }
    }

    /// The contact at C-space point `q` (pose from `map`), moving at `qd` (C-space units
    /// per second).
    pub fn contact(&self, map: &ToolMap, q: &[f64], qd: &[f64]) -> Contact {
        match self {
            ContactModel::Boxes {
                boxes,
                size,
                stiffness,
                damping,
            } => {
                let Some(p) = boxes.penetration(q) else {
                    return Contact::default();
                };
                let depth = p.depth * size;
                let d = map.dimension();
                let vn: f64 = (0..d).map(|k| qd[k] * size * p.direction[k]).sum();
                let mag = stiffness * depth - damping * vn.min(0.0);
                let mut force = Vector::ZERO;
                for k in 0..d.min(3) {
                    force[k] = mag.max(0.0) * p.direction[k];
                }
                Contact {
                    depth,
                    force,
                    torque: Vector::ZERO,
                }
            }
            ContactModel::Rigid {
                space,
                stiffness,
                damping,
            } => {
                let pose = map.part_pose(q);
                let mut c = Contact::default();
                // Part velocity (translation only, for the damping).
                let mut v = Vector::ZERO;
                for k in 0..map.dimension() {
                    let (s, rot) = map.axis_scale(k);
                    if !rot {
                        if let ToolMap::Rigid { axes, .. } = map {
                            v[axes.free[k]] += qd[k] * s;
                        }
                    }
                }
                for pc in &space.body.pieces {
                    let pp = pose * pc.pose;
                    for ob in space.obstacles.pieces() {
                        let Ok(Some(hit)) =
                            query::contact(&pp, &*pc.shape, &ob.pose, &*ob.shape, 0.0)
                        else {
                            continue;
                        };
                        if hit.dist >= 0.0 {
                            continue;
                        }
                        let depth = -hit.dist;
                        let n = -hit.normal1;
                        let vn = v.dot(n);
                        let mag = (stiffness * depth - damping * vn.min(0.0)).max(0.0);
                        let f = n * mag;
                        let at = (hit.point1 + hit.point2) * 0.5;
                        c.force += f;
                        c.torque += (at - pose.translation).cross(f);
                        c.depth = c.depth.max(depth);
                    }
                }
                c
            }
        }
    }
}

/// A six-axis wrist force sensor: the true contact wrench plus white noise, through a
/// first-order low-pass (its bandwidth).
#[derive(Clone, Debug)]
pub struct WristSensor {
    /// Noise standard deviation on each force axis (N).
    pub noise: f64,
    /// Noise on each torque axis (N·m).
    pub torque_noise: f64,
    /// Cut-off frequency (Hz).
    pub cutoff_hz: f64,
    state: [f64; 6],
    rng: SplitMix,
}

impl WristSensor {
    /// A sensor with 0.02 N / 0.001 N·m noise and a 200 Hz bandwidth.
    pub fn new(seed: u64) -> WristSensor {
        WristSensor {
            noise: 0.02,
            torque_noise: 0.001,
            cutoff_hz: 200.0,
            state: [0.0; 6],
            rng: SplitMix::new(seed ^ 0x5e45_0a),
        }
    }

    /// One reading of `contact` after `dt`: force then torque.
    pub fn read(&mut self, contact: &Contact, dt: f64) -> [f64; 6] {
        let a = 1.0 - (-std::f64::consts::TAU * self.cutoff_hz * dt).exp();
        for k in 0..6 {
            let (truth, sigma) = if k < 3 {
                (contact.force[k], self.noise)
            } else {
                (contact.torque[k - 3], self.torque_noise)
            };
            let x = truth + sigma * self.rng.normal();
            self.state[k] += a * (x - self.state[k]);
        }
        self.state
    }
}

/// The virtual-reaction model of a rigid-part scene for [`crate::guidance`]: the deepest
/// parry contact of the part at C-space point q, as a C-space depth and direction. The
/// direction is the gradient of the separation along the contact normal with respect to
/// q: `g_k = n · ∂x/∂q_k` at the contact point x (`span_k n_a` on a translation, `span_k
/// (r × n)_a` on a rotation, r the lever arm), and the depth `depth / |g|` in C-space
/// units. Allocation-free.
#[derive(Clone, Debug)]
pub struct RigidPenetration {
    space: RigidSpace,
}

impl RigidPenetration {
    /// Over the part and obstacles of `space`.
    pub fn new(space: RigidSpace) -> RigidPenetration {
        RigidPenetration { space }
    }
}

impl PenetrationModel for RigidPenetration {
    fn penetration(&self, q: &[f64]) -> Option<Penetration> {
        let axes = &self.space.axes;
        let d = axes.dimension();
        if q.len() < d || q[..d].iter().any(|x| !x.is_finite()) {
            return None;
        }
        let mut x = [0.0; 6];
        physical(axes, q, &mut x);
        let pose = RigidSpace::pose(&x);
        let mut best: Option<(f64, Vector, Vector)> = None;
        for pc in &self.space.body.pieces {
            let pp: Pose = pose * pc.pose;
            for ob in self.space.obstacles.pieces() {
                let Ok(Some(hit)) = query::contact(&pp, &*pc.shape, &ob.pose, &*ob.shape, 0.0)
                else {
                    continue;
                };
                if hit.dist < 0.0 && best.is_none_or(|b| -hit.dist > b.0) {
                    let at = (hit.point1 + hit.point2) * 0.5;
                    best = Some((-hit.dist, -hit.normal1, at - pose.translation));
                }
            }
        }
        let (depth, n, r) = best?;
        let rn = r.cross(n);
        let mut g = [0.0; MAX_DIM];
        for (k, &a) in axes.free.iter().enumerate() {
            let span = axes.hi[a] - axes.lo[a];
            g[k] = if a < 3 { span * n[a] } else { span * rn[a - 3] };
        }
        let len = g[..d].iter().map(|v| v * v).sum::<f64>().sqrt();
        if !(len > 1e-12) || !depth.is_finite() {
            return None;
        }
        for v in &mut g[..d] {
            *v /= len;
        }
        Some(Penetration {
            depth: depth / len,
            direction: g,
        })
    }
}
