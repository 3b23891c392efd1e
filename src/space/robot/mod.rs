//! Serial robots from URDF files ([`urdf_rs`]): the kinematic chain, forward kinematics,
//! inverse kinematics by damped least squares, and the collision geometry of the links.
//!
//! Only serial chains of revolute joints (with fixed joints anywhere) are accepted; fixed
//! joints merge their child link into the moving link before them. Link geometry comes
//! from the `<collision>` elements: box, cylinder, capsule, sphere, or a mesh file
//! (relative to the URDF file).

pub mod space;

use std::path::Path;

use nalgebra::{Matrix6, Vector6};
use parry3d_f64::math::{Pose, Rotation, Vector};
use parry3d_f64::shape::SharedShape;

use crate::space::workspace::{mesh, rotation_rpy, shape, Piece};

/// A revolute joint of the chain.
#[derive(Clone, Debug)]
pub struct Joint {
    /// URDF name.
    pub name: String,
    /// Pose of the joint frame in the previous moving frame (fixed joints folded in).
    pub origin: Pose,
    /// Unit rotation axis in the joint frame.
    pub axis: Vector,
    /// Lower limit (rad).
    pub lower: f64,
    /// Upper limit (rad).
    pub upper: f64,
}

/// A serial chain with link geometry.
#[derive(Clone, Debug)]
pub struct Chain {
    /// Robot name.
    pub name: String,
    /// The revolute joints, base to tip.
    pub joints: Vec<Joint>,
    /// Geometry fixed to the base (link 0), then to each joint's frame (link i for joint
    /// i - 1), in those frames.
    pub links: Vec<Vec<Piece>>,
    /// Names of the links that carry `links[i]`.
    pub link_names: Vec<String>,
    /// Pose of the last fixed frame (the flange) in the last joint's frame.
    pub flange: Pose,
}

/// A URDF origin (metres, roll-pitch-yaw in radians) as a pose; `what` names the element
/// it belongs to in the error of a non-finite or absurd value
/// ([`shape::bad_coordinate`]).
fn urdf_pose(p: &urdf_rs::Pose, what: &str) -> Result<Pose, String> {
    for (key, v) in [("xyz", &p.xyz), ("rpy", &p.rpy)] {
        if let Some(why) = v.iter().find_map(|&x| shape::bad_coordinate(x)) {
            return Err(format!(
                "{what} origin {key} = [{} {} {}] {why}",
                v[0], v[1], v[2]
            ));
        }
    }
    Ok(Pose::from_parts(
        Vector::new(p.xyz[0], p.xyz[1], p.xyz[2]),
        rotation_rpy(p.rpy[0], p.rpy[1], p.rpy[2]),
    ))
}

fn piece_of(c: &urdf_rs::Collision, dir: &Path) -> Result<Piece, String> {
    let origin = urdf_pose(&c.origin, "collision")?;
    let y_to_z = shape::y_to_z();
    let ok = |shape: SharedShape, local: Pose| Piece {
        pose: origin * local,
        shape,
        closed_mesh: false,
        probe: Vector::ZERO,
    };
    let pos = |x: f64, what: &str| match shape::bad_length(x) {
        None => Ok(x),
        Some(why) => Err(format!("{what} {why}")),
    };
    Ok(match &c.geometry {
        urdf_rs::Geometry::Box { size } => ok(
            SharedShape::cuboid(
                pos(size[0], "box size")? / 2.0,
                pos(size[1], "box size")? / 2.0,
                pos(size[2], "box size")? / 2.0,
            ),
            Pose::IDENTITY,
        ),
        urdf_rs::Geometry::Cylinder { radius, length } => ok(
            SharedShape::cylinder(
                pos(*length, "cylinder length")? / 2.0,
                pos(*radius, "radius")?,
            ),
            y_to_z,
        ),
        urdf_rs::Geometry::Capsule { radius, length } => ok(
            SharedShape::capsule_z(
                pos(*length, "capsule length")? / 2.0,
                pos(*radius, "radius")?,
            ),
            Pose::IDENTITY,
        ),
        urdf_rs::Geometry::Sphere { radius } => {
            ok(SharedShape::ball(pos(*radius, "radius")?), Pose::IDENTITY)
        }
        urdf_rs::Geometry::Mesh { filename, scale } => {
            let s = match scale.as_ref() {
                None => 1.0,
                Some(v) if v[0] == v[1] && v[1] == v[2] && v[0].is_finite() && v[0] > 0.0 => v[0],
                Some(v) => {
                    let (a, b, c) = (v[0], v[1], v[2]);
                    let why = "a uniform positive scale is needed";
                    return Err(format!("mesh {filename:?} has scale [{a} {b} {c}]: {why}"));
                }
            };
            let m = mesh::load(&dir.join(filename), s)?;
            let mut piece = mesh::solid(&m, false)?;
            piece.pose = origin;
            piece
        }
    })
}

impl Chain {
    /// Loads a URDF file: the chain from the root link to the single leaf.
    pub fn load(path: &Path) -> Result<Chain, String> {
        if !path.exists() {
            return Err(format!("{} does not exist", path.display()));
        }
        let robot = urdf_rs::read_file(path)
            .map_err(|e| format!("URDF {} does not load: {e}", path.display()))?;
        Chain::from_urdf(&robot, path.parent().unwrap_or(Path::new(".")))
            .map_err(|e| format!("URDF {}: {e}", path.display()))
    }

    /// The chain of a parsed URDF; mesh files are resolved against `dir`.
    pub fn from_urdf(robot: &urdf_rs::Robot, dir: &Path) -> Result<Chain, String> {
        let children: std::collections::HashSet<&str> =
            robot.joints.iter().map(|j| j.child.link.as_str()).collect();
        let roots: Vec<&urdf_rs::Link> = robot
            .links
            .iter()
            .filter(|l| !children.contains(l.name.as_str()))
            .collect();
        let root = match roots.as_slice() {
            [r] => *r,
            [] => return Err("has no root link (the joints form a cycle)".into()),
            many => {
                return Err(format!(
                    "has {} root links ({}); one connected chain is needed",
                    many.len(),
                    many.iter()
                        .map(|l| l.name.as_str())
                        .collect::<Vec<_>>()
                        .join(", ")
                ))
            }
        };
        let link = |name: &str| robot.links.iter().find(|l| l.name == name);
        let geometry = |l: &urdf_rs::Link, at: Pose| -> Result<Vec<Piece>, String> {
            l.collision
                .iter()
                .map(|c| {
                    piece_of(c, dir)
                        .map(|mut p| {
                            p.pose = at * p.pose;
                            p
                        })
                        .map_err(|e| format!("link {:?}: {e}", l.name))
                })
                .collect()
        };
        let mut chain = Chain {
            name: robot.name.clone(),
            joints: Vec::new(),
            links: vec![geometry(root, Pose::IDENTITY)?],
            link_names: vec![root.name.clone()],
            flange: Pose::IDENTITY,
        };
        // `acc`: pose of the current link in the current moving frame.
        let mut acc = Pose::IDENTITY;
        let mut current = root.name.clone();
        loop {
            let next: Vec<&urdf_rs::Joint> = robot
                .joints
                .iter()
                .filter(|j| j.parent.link == current)
                .collect();
            let j = match next.as_slice() {
                [] => break,
                [j] => *j,
                many => {
                    return Err(format!(
                        "link {current:?} has {} child joints; only serial chains are supported",
                        many.len()
                    ))
                }
            };
            let child = link(&j.child.link).ok_or_else(|| {
                format!("joint {:?} names a missing link {:?}", j.name, j.child.link)
            })?;
            let origin = acc * urdf_pose(&j.origin, &format!("joint {:?}", j.name))?;
            match j.joint_type {
                urdf_rs::JointType::Fixed => {
                    acc = origin;
                    let pieces = geometry(child, acc)?;
                    if let Some(last) = chain.links.last_mut() {
                        last.extend(pieces);
                    }
                }
                urdf_rs::JointType::Revolute => {
                    let a = Vector::new(j.axis.xyz[0], j.axis.xyz[1], j.axis.xyz[2]);
                    if !(a.is_finite() && a.length() > 1e-9) {
                        return Err(format!(
                            "joint {:?} has axis [{} {} {}]: a finite nonzero axis is needed",
                            j.name, a.x, a.y, a.z
                        ));
                    }
                    let (lower, upper) = (j.limit.lower, j.limit.upper);
                    if !(lower.is_finite() && upper.is_finite() && lower < upper) {
                        return Err(format!(
                            "joint {:?} has limits [{lower}, {upper}]: an increasing range is needed",
                            j.name
                        ));
                    }
                    chain.joints.push(Joint {
                        name: j.name.clone(),
                        origin,
                        axis: a.normalize(),
                        lower,
                        upper,
                    });
                    acc = Pose::IDENTITY;
                    chain.links.push(geometry(child, acc)?);
                    chain.link_names.push(child.name.clone());
                }
                ref other => {
                    return Err(format!(
                        "joint {:?} is {other:?}; only revolute and fixed joints are supported",
                        j.name
                    ))
                }
            }
            current = child.name.clone();
        }
        if chain.joints.is_empty() {
            return Err("has no revolute joint".into());
        }
        chain.flange = acc;
        Ok(chain)
    }

    /// Number of joints.
    pub fn dof(&self) -> usize {
        self.joints.len()
    }

    /// Forward kinematics: the world pose of each link frame (link 0 = base at `base`),
    /// `q` in radians.
    pub fn link_poses(&self, base: &Pose, q: &[f64]) -> Vec<Pose> {
        let mut poses = Vec::with_capacity(self.joints.len() + 1);
        let mut t = *base;
        poses.push(t);
        for (j, &qi) in self.joints.iter().zip(q) {
            t = t * j.origin * Pose::from_rotation(Rotation::from_axis_angle(j.axis, qi));
            poses.push(t);
        }
        poses
    }

    /// The world pose of frame `tcp` (in the flange frame) at joint angles `q`, without
    /// allocating.
    pub fn tool_pose(&self, base: &Pose, tcp: &Pose, q: &[f64]) -> Pose {
        let mut t = *base;
        for (j, &qi) in self.joints.iter().zip(q) {
            t = t * j.origin * Pose::from_rotation(Rotation::from_axis_angle(j.axis, qi));
        }
        t * self.flange * *tcp
    }

    /// World poses of the link frames (`links[0]` the base, `links[i + 1]` the frame joint
    /// i turns) and each joint's world origin then axis (`joints[i]`), without allocating;
    /// entries beyond the slices' lengths are left out.
    pub fn frames(&self, base: &Pose, q: &[f64], links: &mut [Pose], joints: &mut [[f64; 6]]) {
        let mut t = *base;
        if let Some(l) = links.first_mut() {
            *l = t;
        }
        for (i, (j, &qi)) in self.joints.iter().zip(q).enumerate() {
            let frame = t * j.origin;
            if let Some(out) = joints.get_mut(i) {
                let (o, z) = (frame.translation, frame.rotation * j.axis);
                *out = [o.x, o.y, o.z, z.x, z.y, z.z];
            }
            t = frame * Pose::from_rotation(Rotation::from_axis_angle(j.axis, qi));
            if let Some(l) = links.get_mut(i + 1) {
                *l = t;
            }
        }
    }

    /// The geometric Jacobian of the point of frame `tcp` (in the flange frame) at joint
    /// angles `q`: column i (`out[i]`) is the point's linear velocity (m/s) then the
    /// angular velocity (rad/s), world frame, per rad/s of joint i — `(z_i × (p − o_i),
    /// z_i)` with z_i, o_i the joint's world axis and origin. Writes min(dof, `out.len()`)
    /// columns without allocating; returns the tool pose.
    pub fn jacobian(&self, base: &Pose, tcp: &Pose, q: &[f64], out: &mut [[f64; 6]]) -> Pose {
        let n = self.dof().min(q.len()).min(out.len());
        let mut t = *base;
        for (i, (j, &qi)) in self.joints.iter().zip(q).enumerate() {
            let frame = t * j.origin;
            if i < n {
                let (o, z) = (frame.translation, frame.rotation * j.axis);
                out[i] = [o.x, o.y, o.z, z.x, z.y, z.z];
            }
            t = frame * Pose::from_rotation(Rotation::from_axis_angle(j.axis, qi));
        }
        let tool = t * self.flange * *tcp;
        for col in out.iter_mut().take(n) {
            let o = Vector::new(col[0], col[1], col[2]);
            let z = Vector::new(col[3], col[4], col[5]);
            let v = z.cross(tool.translation - o);
            *col = [v.x, v.y, v.z, z.x, z.y, z.z];
        }
        tool
    }

    /// The world pose of the flange.
    pub fn flange_pose(&self, base: &Pose, q: &[f64]) -> Pose {
        self.link_poses(base, q).last().copied().unwrap_or(*base) * self.flange
    }

    /// Inverse kinematics by damped least squares from `seed`: joint angles (rad, within
    /// `[lo, hi]`) that put frame `tcp` (in the flange frame) at `target`. Returns the
    /// solution and its residual (position m + orientation rad). Allocates the solution
    /// and a scratch vector; [`Chain::ik_into`] is the same without allocating.
    pub fn ik(
        &self,
        base: &Pose,
        tcp: &Pose,
        target: &Pose,
        seed: &[f64],
        lo: &[f64],
        hi: &[f64],
    ) -> (Vec<f64>, f64) {
        self.allocating_ik(base, tcp, target, seed, lo, hi, false)
    }

    /// [`Chain::ik`] into `q` (at least `dof` entries) with `scratch` (as many) for the
    /// trial step, without allocating: the Jacobian is never stored (J Jᵀ and Jᵀ y are
    /// accumulated column by column from the joint frames), and the 6 × 6 system is
    /// fixed-size. Returns the residual; infinite (and `q` untouched) when a slice is
    /// shorter than the chain.
    #[allow(clippy::too_many_arguments)]
    pub fn ik_into(
        &self,
        base: &Pose,
        tcp: &Pose,
        target: &Pose,
        seed: &[f64],
        lo: &[f64],
        hi: &[f64],
        q: &mut [f64],
        scratch: &mut [f64],
    ) -> f64 {
        self.solve_ik(base, tcp, target, seed, lo, hi, q, scratch, false)
    }

    /// [`Chain::ik`] for a controller tracking `target` from the current angles `seed`
    /// every tick: it gives up once [`STALL_ITERATIONS`] iterations have not halved the
    /// error (a target it can only approach, a joint at its limit or the wrist at the
    /// singularity, would otherwise cost all 500 iterations, every tick, for the last
    /// fraction of a millimetre). The residual says how close it got.
    pub fn track(
        &self,
        base: &Pose,
        tcp: &Pose,
        target: &Pose,
        seed: &[f64],
        lo: &[f64],
        hi: &[f64],
    ) -> (Vec<f64>, f64) {
        self.allocating_ik(base, tcp, target, seed, lo, hi, true)
    }

    /// [`Chain::ik`] (or [`Chain::track`], with `stall`) into fresh vectors.
    #[allow(clippy::too_many_arguments)]
    fn allocating_ik(
        &self,
        base: &Pose,
        tcp: &Pose,
        target: &Pose,
        seed: &[f64],
        lo: &[f64],
        hi: &[f64],
        stall: bool,
    ) -> (Vec<f64>, f64) {
        let n = self.dof();
        let mut q = vec![0.0; n];
        let mut scratch = vec![0.0; n];
        let residual = self.solve_ik(base, tcp, target, seed, lo, hi, &mut q, &mut scratch, stall);
        (q, residual)
    }

    /// [`Chain::ik_into`], stopping early on a stall when `stall` says so.
    #[allow(clippy::too_many_arguments)]
    fn solve_ik(
        &self,
        base: &Pose,
        tcp: &Pose,
        target: &Pose,
        seed: &[f64],
        lo: &[f64],
        hi: &[f64],
        q: &mut [f64],
        scratch: &mut [f64],
        stall: bool,
    ) -> f64 {
        let n = self.dof();
        if [seed.len(), lo.len(), hi.len(), q.len(), scratch.len()]
            .iter()
            .any(|&l| l < n)
        {
            return f64::INFINITY;
        }
        let (q, trial) = (&mut q[..n], &mut scratch[..n]);
        for i in 0..n {
            q[i] = seed[i].clamp(lo[i], hi[i]);
        }
        let error = |q: &[f64]| -> (Vector6<f64>, Pose) {
            let tool = self.tool_pose(base, tcp, q);
            let ep = target.translation - tool.translation;
            // The shorter way round: q and -q are one rotation.
            let mut dr = target.rotation * tool.rotation.inverse();
            if dr.w < 0.0 {
                dr = -dr;
            }
            let er = dr.to_scaled_axis();
            (Vector6::new(ep.x, ep.y, ep.z, er.x, er.y, er.z), tool)
        };
        // Column i of the Jacobian at `q` with the tool at `tool`, for each joint in turn.
        let columns = |q: &[f64], tool: &Pose, f: &mut dyn FnMut(usize, Vector6<f64>)| {
            let mut t = *base;
            for (i, (j, &qi)) in self.joints.iter().zip(q).enumerate() {
                let frame = t * j.origin;
                let z = frame.rotation * j.axis;
                let v = z.cross(tool.translation - frame.translation);
                f(i, Vector6::new(v.x, v.y, v.z, z.x, z.y, z.z));
                t = frame * Pose::from_rotation(Rotation::from_axis_angle(j.axis, qi));
            }
        };
        let mut lambda = 0.05;
        let (mut e, mut tool) = error(q);
        let mut checkpoint = e.norm();
        for k in 0..500 {
            if e.norm() < 1e-10 {
                break;
            }
            if stall && k > 0 && k % STALL_ITERATIONS == 0 {
                if e.norm() > 0.5 * checkpoint {
                    break;
                }
                checkpoint = e.norm();
            }
            let mut jjt = Matrix6::identity() * (lambda * lambda);
            columns(q, &tool, &mut |_, c| jjt += c * c.transpose());
            let Some(y) = jjt.cholesky().map(|c| c.solve(&e)) else {
                break;
            };
            // dq = Jᵀ y, kept in `trial` until the step is scaled.
            let mut biggest = 0.0f64;
            columns(q, &tool, &mut |i, c| {
                trial[i] = c.dot(&y);
                biggest = biggest.max(trial[i].abs());
            });
            let scale = if biggest > 0.3 { 0.3 / biggest } else { 1.0 };
            for i in 0..n {
                trial[i] = (q[i] + scale * trial[i]).clamp(lo[i], hi[i]);
            }
            let (e2, t2) = error(trial);
            if e2.norm() < e.norm() {
                q.copy_from_slice(trial);
                e = e2;
                tool = t2;
                lambda = (lambda * 0.5).max(1e-6);
            } else {
                lambda *= 4.0;
                if lambda > 1e3 {
                    break;
                }
            }
        }
        e.norm()
    }
}

/// [`Chain::track`] gives up when this many iterations have not halved its error.
pub const STALL_ITERATIONS: usize = 10;
