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
//!   parry's contact query (f64), the force at the depth-weighted centroid of the
//!   overlapping corners where flat faces, capsules or cylinders touch
//!   ([`ContactQuery::overlaps`]).
//! - `robot` scenes: every link piece against every obstacle piece; the contact forces
//!   give joint torques `τ = Σ J_cᵀ f_c`, and the sensor reads the tool wrench that does
//!   the same work (`J⁻ᵀ τ`, [`crate::guidance::arm`]): what a joint-torque-sensing arm
//!   would report at its tool.

use parry3d_f64::math::{Pose, Vector};

use super::contact::ContactQuery;
use super::robot::{physical, rpy_axes, ToolMap};
use crate::guidance::{BoxPenetration, Mapping, Penetration, PenetrationModel};
use crate::rng::SplitMix;
use crate::space::rigid::RigidSpace;
use crate::space::robot::space::RobotSpace;
use crate::space::workspace::Axes;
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

/// What the slave's tool or part touches. One per simulation run: the size of the largest
/// variant does not matter.
#[derive(Clone, Debug)]
#[allow(clippy::large_enum_variant)]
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
    /// A rigid part among obstacles ([`ContactModel::rigid`]).
    Rigid {
        /// Part and obstacles.
        space: Box<RigidSpace>,
        /// The contact workspace, warmed for the pairs of part and obstacle pieces.
        query: ContactQuery,
        /// Environment stiffness (N/m).
        stiffness: f64,
        /// Environment damping (N·s/m).
        damping: f64,
    },
    /// A robot's links among obstacles (joint-space scenes).
    Links {
        /// Links and obstacles.
        links: RobotPenetration,
        /// The scene's joint-space mapping (its arm maps joint torques to the tool).
        arm: Mapping,
        /// Environment stiffness (N/m).
        stiffness: f64,
        /// Environment damping (N·s/m).
        damping: f64,
    },
}

impl ContactModel {
    /// The contact of the part of `space` with its obstacles, stiffness (N/m) and damping
    /// (N·s/m).
    pub fn rigid(space: RigidSpace, stiffness: f64, damping: f64) -> ContactModel {
        let query = ContactQuery::new();
        for pc in &space.body.pieces {
            for ob in space.obstacles.pieces() {
                query.warm(&*pc.shape, &*ob.shape);
            }
        }
        ContactModel::Rigid {
            space: Box::new(space),
            query,
            stiffness,
            damping,
        }
    }

    /// The environment stiffness (N/m).
    pub fn stiffness(&self) -> f64 {
        match self {
            ContactModel::Boxes { stiffness, .. }
            | ContactModel::Rigid { stiffness, .. }
            | ContactModel::Links { stiffness, .. } => *stiffness,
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
                query,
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
                        // The pair's deepest point, then the corners of the touching faces
                        // or lines: the force acts at the corners' centroid weighted by
                        // depth (a box lying flat feels no torque about its face's centre).
                        let (mut deepest, mut weight, mut moment) = (None, 0.0, Vector::ZERO);
                        query.overlaps(&pp, &*pc.shape, &ob.pose, &*ob.shape, |hit| {
                            let at = (hit.point1 + hit.point2) * 0.5;
                            if deepest.is_none() {
                                deepest = Some((-hit.dist, -hit.normal1, at));
                            } else {
                                weight += -hit.dist;
                                moment += at * -hit.dist;
                            }
                        });
                        let Some((depth, n, point)) = deepest else {
                            continue;
                        };
                        let at = if weight > 0.0 { moment / weight } else { point };
                        let vn = v.dot(n);
                        let mag = (stiffness * depth - damping * vn.min(0.0)).max(0.0);
                        let f = n * mag;
                        c.force += f;
                        c.torque += (at - pose.translation).cross(f);
                        c.depth = c.depth.max(depth);
                    }
                }
                c
            }
            ContactModel::Links {
                links,
                arm,
                stiffness,
                damping,
            } => {
                let d = q.len().min(MAX_DIM);
                let mut tau = [0.0; MAX_DIM];
                let Some(depth) = links.joint_torques(q, qd, *stiffness, *damping, &mut tau[..d])
                else {
                    return Contact::default();
                };
                let Some(a) = arm.arm() else {
                    return Contact::default();
                };
                let (w, _) = a.tool_wrench(q, &tau[..d]);
                let w = w.wrench;
                Contact {
                    depth,
                    force: Vector::new(w[0], w[1], w[2]),
                    torque: Vector::new(w[3], w[4], w[5]),
                }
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
            rng: SplitMix::new(seed ^ 0x5e450a),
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

/// The virtual-reaction model of a rigid-part scene for [`crate::guidance`]: the C-space
/// penetration vector of the part at C-space point q, the shortest C-space step that
/// separates every contact to first order.
///
/// Each overlapping point c of a part piece with an obstacle piece
/// ([`ContactQuery::overlaps`]: the deepest point of the pair and, between flat-faced
/// shapes, capsules and cylinders, the corners of the touching faces or lines) has a
/// depth d_c (m) and a gradient of its separation with respect to q,
/// `g_c,k = n_c · ∂x/∂q_k` at the contact point x (m per C-space unit) — `span_k n_a` on a
/// translation, and on a rotation `span_k (r × n) · e_a` with r the lever arm and e_a the
/// world axis that roll, pitch or yaw turns about at q ([`rpy_axes`]: the generalised
/// torque `Jᵀ τ` of the roll/pitch/yaw parametrisation). The step δ solves `min |δ|²` subject to `g_c · δ ≥ d_c` for every
/// contact: one contact gives `δ = d g / |g|²` (depth `d / |g|` along the steepest
/// separation); a part wedged between walls, such as a peg turned in its hole, is turned
/// back rather than pushed into the opposite wall; and a contact that appears at depth 0
/// changes δ only if δ would push into it. [`Penetration`]'s depth is `|δ|` and its
/// direction `δ / |δ|`.
///
/// The quadratic programme is solved in its dual, `max Σ λ_c d_c − ½ |Σ λ_c g_c|²` over
/// λ ≥ 0, by projected Gauss–Seidel sweeps from λ = 0 (at most [`REACTION_SWEEPS`]; they
/// stop early only once a sweep changes nothing), so δ is a continuous function of the
/// contacts. A box lying flat on another is pushed straight out: its four corners balance,
/// as do the two ends of a capsule's or cylinder's touching line. A ball's one deepest
/// point is all it has. At most [`MAX_REACTION_CONTACTS`] contacts take part, the deepest.
/// Allocation-free.
#[derive(Debug)]
pub struct RigidPenetration {
    space: RigidSpace,
    query: ContactQuery,
}

impl Clone for RigidPenetration {
    /// The same model with a contact workspace of its own, warmed as [`RigidPenetration::new`] warms it.
    fn clone(&self) -> Self {
        RigidPenetration::new(self.space.clone())
    }
}

impl RigidPenetration {
    /// Over the part and obstacles of `space`.
    pub fn new(space: RigidSpace) -> RigidPenetration {
        let query = ContactQuery::new();
        for pc in &space.body.pieces {
            for ob in space.obstacles.pieces() {
                query.warm(&*pc.shape, &*ob.shape);
            }
        }
        RigidPenetration { space, query }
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
        let e = rpy_axes(x[3], x[4], x[5]);
        let mut contacts = Contacts::default();
        for pc in &self.space.body.pieces {
            let pp: Pose = pose * pc.pose;
            for ob in self.space.obstacles.pieces() {
                self.query
                    .overlaps(&pp, &*pc.shape, &ob.pose, &*ob.shape, |hit| {
                        let n = -hit.normal1;
                        let rn = ((hit.point1 + hit.point2) * 0.5 - pose.translation).cross(n);
                        let mut g = [0.0; 6];
                        for (k, &a) in axes.free.iter().enumerate() {
                            let span = axes.hi[a] - axes.lo[a];
                            g[k] = if a < 3 {
                                span * n[a]
                            } else {
                                span * rn.dot(e[a - 3])
                            };
                        }
                        contacts.push(-hit.dist, g);
                    });
            }
        }
        let delta = contacts.separating_step(d)?;
        let len = delta[..d].iter().map(|v| v * v).sum::<f64>().sqrt();
        if !(len > 0.0 && len.is_finite()) {
            return None;
        }
        let mut direction = [0.0; MAX_DIM];
        for (o, v) in direction.iter_mut().zip(&delta[..d]) {
            *o = v / len;
        }
        Some(Penetration {
            depth: len,
            direction,
        })
    }
}

/// The most contacts [`RigidPenetration`] combines (the deepest ones).
pub const MAX_REACTION_CONTACTS: usize = 16;

/// The most projected Gauss–Seidel sweeps of [`RigidPenetration`]'s separating step.
pub const REACTION_SWEEPS: usize = 64;

/// The contacts of one query: depth (m) and separation gradient (m per C-space unit).
#[derive(Clone, Copy)]
struct Contacts {
    depth: [f64; MAX_REACTION_CONTACTS],
    gradient: [[f64; 6]; MAX_REACTION_CONTACTS],
    len: usize,
}

impl Default for Contacts {
    fn default() -> Self {
        Contacts {
            depth: [0.0; MAX_REACTION_CONTACTS],
            gradient: [[0.0; 6]; MAX_REACTION_CONTACTS],
            len: 0,
        }
    }
}

impl Contacts {
    /// Adds a contact; when full, it replaces the shallowest if deeper. Contacts with a
    /// non-finite depth or gradient, or a gradient too small to separate them, are left
    /// out.
    fn push(&mut self, depth: f64, gradient: [f64; 6]) {
        let gg: f64 = gradient.iter().map(|v| v * v).sum();
        if !(depth.is_finite() && gg > 1e-24 && gg.is_finite()) {
            return;
        }
        let slot = if self.len < MAX_REACTION_CONTACTS {
            self.len += 1;
            self.len - 1
        } else {
            let (shallowest, &least) = self
                .depth
                .iter()
                .enumerate()
                .min_by(|a, b| a.1.total_cmp(b.1))
                .unwrap_or((0, &f64::INFINITY));
            if depth <= least {
                return;
            }
            shallowest
        };
        self.depth[slot] = depth;
        self.gradient[slot] = gradient;
    }

    /// The shortest step δ (first `d` axes) with `g_c · δ ≥ d_c` for every contact, by
    /// projected Gauss–Seidel on the dual; `None` without contacts.
    fn separating_step(&self, d: usize) -> Option<[f64; 6]> {
        let m = self.len;
        if m == 0 {
            return None;
        }
        let (g, depth) = (&self.gradient, &self.depth);
        let dot = |a: &[f64; 6], b: &[f64; 6]| (0..d).map(|k| a[k] * b[k]).sum::<f64>();
        let mut lambda = [0.0; MAX_REACTION_CONTACTS];
        let mut delta = [0.0; 6];
        for _ in 0..REACTION_SWEEPS {
            let mut changed = false;
            for c in 0..m {
                let next =
                    (lambda[c] + (depth[c] - dot(&g[c], &delta)) / dot(&g[c], &g[c])).max(0.0);
                let step = next - lambda[c];
                if step != 0.0 {
                    changed = true;
                    lambda[c] = next;
                    for k in 0..d {
                        delta[k] += step * g[c][k];
                    }
                }
            }
            if !changed {
                break;
            }
        }
        Some(delta)
    }
}

/// The most joints the joint-space contact models handle (fixed-size frames).
const MAX_JOINTS: usize = MAX_DIM;

/// The links of a joint-space scene against its obstacles, for the virtual reaction of
/// [`crate::guidance`] and the slave's contact: every contact c of a link piece with an
/// obstacle (parry, f64) has a depth d_c, a normal n_c out of the obstacle and a point p_c;
/// it pushes the link with `f_c = k d_c n_c − b min(v_c · n_c, 0) n_c`, and the joints
/// before that link feel `τ_j = f_c · (z_j × (p_c − o_j))` (z_j, o_j joint j's world axis
/// and origin): `τ = Σ_c J_cᵀ f_c`. Allocation-free; chains of at most [`MAX_DIM`] joints.
#[derive(Debug)]
pub struct RobotPenetration {
    space: RobotSpace,
    query: ContactQuery,
}

/// The contacts of one configuration, summed.
#[derive(Clone, Copy, Debug, Default, PartialEq)]
pub struct LinkContacts {
    /// Deepest penetration (m); 0 when free.
    pub depth: f64,
    /// Number of contacts.
    pub count: usize,
    /// Joint torques τ (N·m), every joint of the chain.
    pub torques: [f64; MAX_DIM],
    /// The deepest contact's `n · (z_j × (p − o_j))` per joint (m/rad): how fast joint j
    /// moves that contact out of the obstacle, −∂depth/∂q_j.
    pub gradient: [f64; MAX_DIM],
    /// The contacts' spring energy `Σ_c ½ k d_c²` (J): the torques are `τ = −∂E/∂q`.
    pub energy: f64,
}

impl Clone for RobotPenetration {
    /// The same model with a contact workspace of its own, warmed as [`RobotPenetration::new`] warms it.
    fn clone(&self) -> Self {
        RobotPenetration::new(self.space.clone())
    }
}

impl RobotPenetration {
    /// Over the links and obstacles of `space`.
    pub fn new(space: RobotSpace) -> RobotPenetration {
        let query = ContactQuery::new();
        for pieces in space.chain.links.iter().skip(1) {
            for pc in pieces {
                for ob in space.obstacles.pieces() {
                    query.warm(&*pc.shape, &*ob.shape);
                }
            }
        }
        RobotPenetration { space, query }
    }

    /// The space.
    pub fn space(&self) -> &RobotSpace {
        &self.space
    }

    /// The contacts at joint angles `q` (rad, every joint) moving at `qd` (rad/s), with
    /// stiffness `k` (N/m) and damping `b` (N·s/m). `None` for non-finite input or a chain
    /// of more than [`MAX_DIM`] joints.
    pub fn contacts(&self, q: &[f64], qd: &[f64], k: f64, b: f64) -> Option<LinkContacts> {
        let chain = &self.space.chain;
        let n = chain.dof();
        if n > MAX_JOINTS
            || q.len() < n
            || q[..n]
                .iter()
                .chain(&qd[..n.min(qd.len())])
                .any(|x| !x.is_finite())
        {
            return None;
        }
        let mut links = [Pose::IDENTITY; MAX_JOINTS + 1];
        let mut joints = [[0.0; 6]; MAX_JOINTS];
        chain.frames(&self.space.base, &q[..n], &mut links, &mut joints);
        let mut out = LinkContacts::default();
        for (l, pieces) in chain.links.iter().enumerate().skip(1) {
            for pc in pieces {
                let pose = links[l] * pc.pose;
                for ob in self.space.obstacles.pieces() {
                    let Some(hit) = self
                        .query
                        .contact(&pose, &*pc.shape, &ob.pose, &*ob.shape, 0.0)
                    else {
                        continue;
                    };
                    if hit.dist >= 0.0 {
                        continue;
                    }
                    let depth = -hit.dist;
                    let normal = -hit.normal1;
                    let at = (hit.point1 + hit.point2) * 0.5;
                    // Joints 0..l move link l.
                    let mut vn = 0.0;
                    let mut lever = [0.0; MAX_JOINTS];
                    for j in 0..l.min(n) {
                        let o = Vector::new(joints[j][0], joints[j][1], joints[j][2]);
                        let z = Vector::new(joints[j][3], joints[j][4], joints[j][5]);
                        lever[j] = normal.dot(z.cross(at - o));
                        vn += lever[j] * qd.get(j).copied().unwrap_or(0.0);
                    }
                    let mag = (k * depth - b * vn.min(0.0)).max(0.0);
                    for j in 0..l.min(n) {
                        out.torques[j] += mag * lever[j];
                    }
                    out.count += 1;
                    out.energy += 0.5 * k * depth * depth;
                    if depth > out.depth {
                        out.depth = depth;
                        out.gradient = lever;
                    }
                }
            }
        }
        Some(out)
    }
}

impl PenetrationModel for RobotPenetration {
    /// The deepest contact as a C-space depth and direction: `g_k = span_k n · (z × (p − o))`
    /// for C-space axis k, the depth `depth / |g|`.
    fn penetration(&self, u: &[f64]) -> Option<Penetration> {
        let axes = &self.space.axes;
        let d = axes.dimension();
        if u.len() < d || u[..d].iter().any(|x| !x.is_finite()) {
            return None;
        }
        let mut q = [0.0; MAX_JOINTS];
        joints_of(axes, u, &mut q)?;
        let c = self.contacts(&q[..self.space.chain.dof()], &[], 0.0, 0.0)?;
        if !(c.depth > 0.0) {
            return None;
        }
        let mut g = [0.0; MAX_DIM];
        for (k, &j) in axes.free.iter().enumerate() {
            g[k] = (axes.hi[j] - axes.lo[j]) * c.gradient[j];
        }
        let len = g[..d].iter().map(|v| v * v).sum::<f64>().sqrt();
        if !(len > 1e-12) {
            return None;
        }
        for v in &mut g[..d] {
            *v /= len;
        }
        Some(Penetration {
            depth: c.depth / len,
            direction: g,
        })
    }

    fn joint_torques(
        &self,
        u: &[f64],
        ud: &[f64],
        stiffness: f64,
        damping: f64,
        out: &mut [f64],
    ) -> Option<f64> {
        let axes = &self.space.axes;
        let d = axes.dimension();
        if u.len() < d || ud.len() < d {
            return None;
        }
        let n = self.space.chain.dof();
        let mut q = [0.0; MAX_JOINTS];
        joints_of(axes, u, &mut q)?;
        let mut qd = [0.0; MAX_JOINTS];
        for (k, &j) in axes.free.iter().enumerate() {
            qd[j] = ud[k] * (axes.hi[j] - axes.lo[j]);
        }
        let c = self.contacts(&q[..n], &qd[..n], stiffness, damping)?;
        if !(c.depth > 0.0) {
            return None;
        }
        for (k, &j) in axes.free.iter().enumerate().take(out.len()) {
            out[k] = c.torques[j];
        }
        Some(c.depth)
    }
}

/// Joint angles of C-space point `u` without allocating (every joint, fixed ones at their
/// value); `None` for more joints than [`MAX_DIM`].
fn joints_of(axes: &Axes, u: &[f64], q: &mut [f64; MAX_JOINTS]) -> Option<()> {
    if axes.lo.len() > MAX_JOINTS {
        return None;
    }
    for (j, o) in q.iter_mut().enumerate().take(axes.lo.len()) {
        *o = axes.lo[j];
    }
    for (k, &j) in axes.free.iter().enumerate() {
        q[j] = axes.lo[j] + u[k] * (axes.hi[j] - axes.lo[j]);
    }
    Some(())
}
