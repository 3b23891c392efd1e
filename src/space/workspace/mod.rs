//! The 3-d workspace of the 6-dof scene kinds (`rigid`, `robot`): solid shapes with poses,
//! the static obstacles behind a bounding-volume hierarchy (the broad phase), moving bodies,
//! and the map between a box of physical coordinates and the unit cube the planner sees.
//!
//! All geometry is f64 ([`parry3d_f64`]): f32 misreports millimetre gaps in metre units.

pub mod mesh;
pub mod shape;

use std::sync::atomic::{AtomicU64, Ordering};
use std::sync::Arc;

use parry3d_f64::bounding_volume::{Aabb, BoundingVolume};
use parry3d_f64::math::{Pose, Rotation, Vector};
use parry3d_f64::partitioning::{Bvh, BvhBuildStrategy};
use parry3d_f64::query;
use parry3d_f64::shape::SharedShape;

pub use shape::ShapeKeys;

/// One solid: a parry shape placed by `pose` in the frame of its owner (the world for an
/// obstacle, the body frame for a part, the link frame for a robot link).
#[derive(Clone)]
pub struct Piece {
    /// Pose in the owner's frame.
    pub pose: Pose,
    /// The shape.
    pub shape: SharedShape,
    /// A closed triangle mesh used as a solid: parry's mesh queries see only its surface,
    /// so containment is tested separately with `probe`.
    pub closed_mesh: bool,
    /// A point of the solid in its own frame (the origin of a primitive, a vertex of a
    /// mesh); if no surfaces meet, two solids overlap only when one holds the other's probe.
    pub probe: Vector,
}

impl std::fmt::Debug for Piece {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        f.debug_struct("Piece")
            .field("pose", &self.pose)
            .field("shape", &self.shape.shape_type())
            .field("closed_mesh", &self.closed_mesh)
            .finish()
    }
}

/// Relative slack of certified bounds: GJK distances converge from above and EPA depths
/// from below only to about 1e-13 relatively, so a distance or a depth certifies a bound
/// only when it exceeds it by this fraction more, plus [`CERTIFY_SLACK_M`].
pub const CERTIFY_SLACK_REL: f64 = 1e-9;

/// Absolute slack of certified bounds (m).
pub const CERTIFY_SLACK_M: f64 = 1e-9;

/// How two solids stand to each other for a margin: from farthest to nearest.
#[derive(Clone, Copy, Debug, PartialEq, Eq, PartialOrd, Ord)]
pub enum Clearance {
    /// Certainly farther apart than the margin.
    Beyond,
    /// Apart, but not shown farther than the margin.
    Near,
    /// Overlapping, touching, or not shown apart.
    Overlap,
}

/// Whether `x` certainly exceeds `bound` (with the slack above).
fn beyond(x: f64, bound: f64) -> bool {
    x > bound * (1.0 + CERTIFY_SLACK_REL) + CERTIFY_SLACK_M
}

impl Piece {
    /// How this piece at `pose_a` and `other` at `pose_b` stand to each other for a
    /// margin `gap` ([`Clearance`]). Beyond `gap` they stay apart under motions that move no
    /// point of one relative to the other by more than `gap`, since a surface would first
    /// have to cross the gap (this holds for a closed mesh too, whose inside is tested
    /// here). A pair parry has no distance query for counts as overlapping.
    pub fn clearance(&self, pose_a: &Pose, other: &Piece, pose_b: &Pose, gap: f64) -> Clearance {
        // A closed mesh may hold the other piece whole, far from its surface.
        if (self.closed_mesh || other.closed_mesh) && self.overlaps(pose_a, other, pose_b) {
            return Clearance::Overlap;
        }
        match query::distance(pose_a, &*self.shape, pose_b, &*other.shape) {
            Ok(d) if beyond(d.distance, gap) => Clearance::Beyond,
            Ok(d) if d.distance > 0.0 => Clearance::Near,
            _ => Clearance::Overlap,
        }
    }

    /// Whether this piece at `pose_a` certainly penetrates `other` at `pose_b` deeper than
    /// `depth`: both are convex, and the penetration depth (the shortest translation that
    /// separates them) exceeds it. Then they still overlap after motions that move no point
    /// of one relative to the other by more than `depth`: each support function of the
    /// Minkowski difference moves by at most that much, and all of them stay positive.
    pub fn penetrates_deeper(
        &self,
        pose_a: &Pose,
        other: &Piece,
        pose_b: &Pose,
        depth: f64,
    ) -> bool {
        if !(self.shape.is_convex() && other.shape.is_convex()) {
            return false;
        }
        match query::contact(pose_a, &*self.shape, pose_b, &*other.shape, 0.0) {
            // EPA reports the nearest face of a polytope inside the Minkowski difference,
            // never deeper than the true depth.
            Ok(Some(c)) => beyond(-c.dist, depth),
            _ => false,
        }
    }

    /// Balls inside the piece, in the owner's frame: an obstacle point nearer than a
    /// ball's radius to its centre lies in the piece. A cuboid gets a row of balls of
    /// its smallest half-extent along its longest axis; a ball, capsule or cylinder the
    /// balls of its inscribed radius along its axis; other shapes none.
    pub fn cores(&self) -> Vec<Core> {
        // Most balls along one axis: beyond that the row is spaced wider than the radius.
        const MOST: usize = 9;
        let s = &*self.shape;
        let (mid, axis, half, radius) = if let Some(c) = s.as_cuboid() {
            let h = c.half_extents;
            let r = h.x.min(h.y).min(h.z);
            let (axis, half) = [(Vector::X, h.x), (Vector::Y, h.y), (Vector::Z, h.z)]
                .into_iter()
                .fold((Vector::Z, 0.0), |a, b| if b.1 > a.1 { b } else { a });
            (Vector::ZERO, axis, half - r, r)
        } else if let Some(b) = s.as_ball() {
            (Vector::ZERO, Vector::Z, 0.0, b.radius)
        } else if let Some(c) = s.as_capsule() {
            let (a, b) = (c.segment.a, c.segment.b);
            let axis = (b - a).try_normalize().unwrap_or(Vector::Z);
            (0.5 * (a + b), axis, 0.5 * (b - a).length(), c.radius)
        } else if let Some(c) = s.as_cylinder() {
            let r = c.radius.min(c.half_height);
            (Vector::ZERO, Vector::Y, c.half_height - r, r)
        } else {
            return Vec::new();
        };
        if !(radius > 0.0) {
            return Vec::new();
        }
        let count = ((2.0 * half / radius).ceil() as usize + 1).min(MOST);
        (0..count)
            .map(|k| {
                let t = if count == 1 {
                    0.0
                } else {
                    -half + 2.0 * half * k as f64 / (count - 1) as f64
                };
                Core {
                    centre: self.pose.transform_point(mid + axis * t),
                    radius,
                }
            })
            .collect()
    }

    /// Farthest distance of a point of the piece from the owner frame's origin.
    pub fn reach(&self) -> f64 {
        let bs = self.shape.compute_local_bounding_sphere();
        self.pose.transform_point(bs.center).length() + bs.radius
    }

    /// Whether this piece at `pose_a` (world) overlaps `other` at `pose_b` (world).
    pub fn overlaps(&self, pose_a: &Pose, other: &Piece, pose_b: &Pose) -> bool {
        let hit = query::intersection_test(pose_a, &*self.shape, pose_b, &*other.shape)
            .map(|r| r.intersecting)
            // An unsupported pair cannot occur for the shapes built here; count it as a
            // collision rather than wave a motion through.
            .unwrap_or(true);
        if hit {
            return true;
        }
        (other.closed_mesh
            && other
                .shape
                .contains_point(pose_b, pose_a.transform_point(self.probe)))
            || (self.closed_mesh
                && self
                    .shape
                    .contains_point(pose_a, pose_b.transform_point(other.probe)))
    }
}

/// A ball inside a solid ([`Piece::cores`]).
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct Core {
    /// Centre in the owner's frame.
    pub centre: Vector,
    /// Radius (m).
    pub radius: f64,
}

/// The static obstacles with a BVH over their world bounding boxes.
#[derive(Clone)]
pub struct Obstacles {
    pieces: Vec<Piece>,
    aabbs: Vec<Aabb>,
    bvh: Option<Bvh>,
}

impl std::fmt::Debug for Obstacles {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        f.debug_struct("Obstacles")
            .field("pieces", &self.pieces)
            .finish()
    }
}

impl Obstacles {
    /// Obstacles from pieces posed in the world frame.
    pub fn new(pieces: Vec<Piece>) -> Obstacles {
        let aabbs: Vec<Aabb> = pieces
            .iter()
            .map(|p| p.shape.compute_aabb(&p.pose))
            .collect();
        let bvh = (!aabbs.is_empty()).then(|| Bvh::from_leaves(BvhBuildStrategy::Binned, &aabbs));
        Obstacles { pieces, aabbs, bvh }
    }

    /// The obstacle pieces (world poses).
    pub fn pieces(&self) -> &[Piece] {
        &self.pieces
    }

    /// Index of the first obstacle that `piece` at world pose `pose` overlaps.
    pub fn hit(&self, piece: &Piece, pose: &Pose) -> Option<usize> {
        let bvh = self.bvh.as_ref()?;
        let aabb = piece.shape.compute_aabb(pose);
        for leaf in bvh.intersect_aabb(&aabb) {
            let k = leaf as usize;
            debug_assert!(self.aabbs[k].intersects(&aabb));
            let ob = &self.pieces[k];
            if piece.overlaps(pose, ob, &ob.pose) {
                return Some(k);
            }
        }
        None
    }

    /// How `piece` at world pose `pose` stands to the obstacles for a margin `gap`: the
    /// nearest case over all of them ([`Piece::clearance`]). Obstacles whose bounding boxes
    /// are farther than `gap` are passed over unqueried.
    pub fn clearance(&self, piece: &Piece, pose: &Pose, gap: f64) -> Clearance {
        let Some(bvh) = self.bvh.as_ref() else {
            return Clearance::Beyond;
        };
        // Boxes apart by more than the grown margin on some axis are farther than `gap`.
        let margin = 2.0 * (gap * (1.0 + CERTIFY_SLACK_REL) + CERTIFY_SLACK_M);
        let aabb = piece.shape.compute_aabb(pose).loosened(margin);
        let mut worst = Clearance::Beyond;
        for leaf in bvh.intersect_aabb(&aabb) {
            let ob = &self.pieces[leaf as usize];
            worst = worst.max(piece.clearance(pose, ob, &ob.pose, gap));
            if worst == Clearance::Overlap {
                break;
            }
        }
        worst
    }

    /// Whether every point of the box `[lo, hi]` (world) is certainly nearer than `radius`
    /// to a convex obstacle: each of the box's corners is, for one obstacle (the distance
    /// to a convex set is convex, so its largest value on the box is at a corner), or
    /// else each half of the box is, splitting the longest side, at most `depth` times.
    /// Adds one to `queries` per box tested against the obstacles (as a part check counts
    /// one for the part against all of them).
    pub fn cover(
        &self,
        lo: Vector,
        hi: Vector,
        radius: f64,
        depth: u32,
        queries: &mut u64,
    ) -> bool {
        let Some(bvh) = self.bvh.as_ref() else {
            return false;
        };
        let reach = radius * (1.0 + CERTIFY_SLACK_REL) + CERTIFY_SLACK_M;
        let within = radius * (1.0 - CERTIFY_SLACK_REL) - CERTIFY_SLACK_M;
        if within <= 0.0 {
            return false;
        }
        let aabb = Aabb::new(lo, hi).loosened(reach);
        let (mut near, mut counted) = (false, false);
        for leaf in bvh.intersect_aabb(&aabb) {
            let ob = &self.pieces[leaf as usize];
            if !ob.shape.is_convex() {
                continue;
            }
            if !counted {
                *queries += 1;
                counted = true;
            }
            // The box's centre is nearest to some covering obstacle: a box whose centre no
            // obstacle comes near is not covered, whole or in halves.
            let centre = 0.5 * (lo + hi);
            if ob.shape.distance_to_point(&ob.pose, centre, true) >= within {
                continue;
            }
            near = true;
            let covered = (0..8).all(|k| {
                let corner = Vector::new(
                    if k & 1 == 0 { lo.x } else { hi.x },
                    if k & 2 == 0 { lo.y } else { hi.y },
                    if k & 4 == 0 { lo.z } else { hi.z },
                );
                ob.shape.distance_to_point(&ob.pose, corner, true) < within
            });
            if covered {
                return true;
            }
        }
        if !near || depth == 0 {
            return false;
        }
        let size = hi - lo;
        let axis = if size.x >= size.y && size.x >= size.z {
            Vector::X
        } else if size.y >= size.z {
            Vector::Y
        } else {
            Vector::Z
        };
        let cut = lo + axis * (0.5 * size.dot(axis));
        let mid_hi = hi - axis * (hi - cut).dot(axis);
        let mid_lo = lo + axis * (cut - lo).dot(axis);
        self.cover(lo, mid_hi, radius, depth - 1, queries)
            && self.cover(mid_lo, hi, radius, depth - 1, queries)
    }

    /// Whether `piece` at world pose `pose` certainly penetrates some obstacle deeper than
    /// `depth` ([`Piece::penetrates_deeper`]).
    pub fn penetrated_deeper(&self, piece: &Piece, pose: &Pose, depth: f64) -> bool {
        let Some(bvh) = self.bvh.as_ref() else {
            return false;
        };
        let aabb = piece.shape.compute_aabb(pose);
        let deep = bvh.intersect_aabb(&aabb).any(|leaf| {
            let ob = &self.pieces[leaf as usize];
            piece.penetrates_deeper(pose, ob, &ob.pose, depth)
        });
        deep
    }
}

/// A rigid body: pieces in the body frame.
#[derive(Clone, Debug)]
pub struct Body {
    /// The pieces.
    pub pieces: Vec<Piece>,
    /// Farthest distance of a body point from the body origin (r_max of the motion bound).
    pub reach: f64,
    /// Balls inside the body, in the body frame ([`Piece::cores`]).
    pub cores: Vec<Core>,
}

impl Body {
    /// A body from its pieces.
    pub fn new(pieces: Vec<Piece>) -> Body {
        let reach = pieces.iter().map(Piece::reach).fold(0.0, f64::max);
        let mut cores: Vec<Core> = pieces.iter().flat_map(Piece::cores).collect();
        // Nearest the body origin first: they move least when the body turns.
        cores.sort_by(|a, b| a.centre.length().total_cmp(&b.centre.length()));
        Body {
            pieces,
            reach,
            cores,
        }
    }
}

/// Roll, pitch, yaw (radians) to a rotation: R = Rz(yaw) · Ry(pitch) · Rx(roll), the URDF
/// convention (fixed axes x, then y, then z).
pub fn rotation_rpy(roll: f64, pitch: f64, yaw: f64) -> Rotation {
    Rotation::from_euler(parry3d_f64::glamx::EulerRot::ZYX, yaw, pitch, roll)
}

/// The inverse of [`rotation_rpy`]: (roll, pitch, yaw) in radians, pitch in [-π/2, π/2].
pub fn rpy_of(r: Rotation) -> [f64; 3] {
    let (yaw, pitch, roll) = r.to_euler(parry3d_f64::glamx::EulerRot::ZYX);
    [roll, pitch, yaw]
}

/// A box of physical coordinates mapped affinely onto the unit cube. An axis whose range
/// is a single value is fixed: it is not a C-space axis, so d = number of free axes.
#[derive(Clone, Debug, PartialEq)]
pub struct Axes {
    /// Lower ends, physical units (all axes).
    pub lo: Vec<f64>,
    /// Upper ends, physical units (all axes).
    pub hi: Vec<f64>,
    /// Indices of the free axes, in order: C-space coordinate i is axis `free[i]`.
    pub free: Vec<usize>,
}

impl Axes {
    /// Axes over `[lo, hi]`; those with lo == hi are fixed.
    pub fn new(lo: Vec<f64>, hi: Vec<f64>) -> Axes {
        let free = (0..lo.len()).filter(|&i| hi[i] > lo[i]).collect();
        Axes { lo, hi, free }
    }

    /// C-space dimension.
    pub fn dimension(&self) -> usize {
        self.free.len()
    }

    /// Physical coordinates (all axes) of unit-cube point `u`.
    pub fn physical(&self, u: &[f64]) -> Vec<f64> {
        let mut p = self.lo.clone();
        for (i, &a) in self.free.iter().enumerate() {
            p[a] = self.lo[a] + u[i] * (self.hi[a] - self.lo[a]);
        }
        p
    }

    /// Unit-cube coordinates of physical point `p` (all axes).
    pub fn unit(&self, p: &[f64]) -> Vec<f64> {
        self.free
            .iter()
            .map(|&a| (p[a] - self.lo[a]) / (self.hi[a] - self.lo[a]))
            .collect()
    }

    /// The first axis on which `p` lies outside the box, if any.
    pub fn outside(&self, p: &[f64]) -> Option<usize> {
        (0..p.len()).find(|&a| !(self.lo[a] - 1e-12..=self.hi[a] + 1e-12).contains(&p[a]))
    }
}

/// Counts configuration checks (shared between clones and threads).
#[derive(Clone, Debug, Default)]
pub struct CheckCounter(Arc<AtomicU64>);

impl CheckCounter {
    /// One more check.
    pub fn add(&self) {
        self.0.fetch_add(1, Ordering::Relaxed);
    }
    /// Checks so far.
    pub fn get(&self) -> u64 {
        self.0.load(Ordering::Relaxed)
    }
}

/// What the planner's output, the picture and the tests need of a workspace scene
/// beyond the [`crate::space::ValidityChecker`].
pub trait Workspace: Sync {
    /// Names (with units) of the physical coordinates of a configuration.
    fn physical_axes(&self) -> Vec<String>;
    /// The physical coordinates of unit-cube point `u` (metres and degrees, or degrees).
    fn physical(&self, u: &[f64]) -> Vec<f64>;
    /// Obstacles, world poses.
    fn obstacles(&self) -> &[Piece];
    /// The moving pieces at configuration `u`, with their world poses.
    fn body_at(&self, u: &[f64]) -> Vec<(Pose, Piece)>;
    /// Whether the configuration at `u` is free (counts no check).
    fn free_at(&self, u: &[f64]) -> bool;
    /// Whether the motion from `a` to `b` is free when checked so that no point of the
    /// moving body moves more than `epsilon` metres between two checks.
    fn motion_free_within(&self, a: &[f64], b: &[f64], epsilon: f64) -> bool;
    /// The planner's physical resolution ε (metres).
    fn resolution(&self) -> f64;
    /// Configuration checks made so far.
    fn checks(&self) -> u64;
}

/// Finest motion resolution ε a scene may ask for (metres).
pub const MIN_RESOLUTION: f64 = 1e-6;

/// Most checks one motion may take; a motion needing more counts as not free.
pub const MAX_STEPS: usize = 1 << 26;

/// Number of equal steps that keep a motion whose points move at most `bound` metres under
/// `epsilon` per step, or `None` when that is more than [`MAX_STEPS`] (or not finite).
pub fn steps_for(bound: f64, epsilon: f64) -> Option<usize> {
    if bound <= 0.0 {
        return Some(1);
    }
    let n = (bound / epsilon).ceil();
    if n.is_finite() && n <= MAX_STEPS as f64 {
        Some((n as usize).max(1))
    } else {
        None
    }
}

/// Visits 0..=n in an order that halves the gaps first (0, n, n/2, n/4, 3n/4, ...), so a
/// colliding motion is usually rejected after a few checks; stops when `f` returns false.
pub fn all_in_bisection_order(n: usize, mut f: impl FnMut(usize) -> bool) -> bool {
    if !f(0) || !f(n) {
        return false;
    }
    let Some(mut stride) = n.checked_next_power_of_two() else {
        return false;
    };
    while stride > 1 {
        let half = stride / 2;
        let mut k = half;
        while k < n {
            if !f(k) {
                return false;
            }
            k += stride;
        }
        stride = half;
    }
    true
}

/// Single-threaded configuration checks per second on `count` pseudo-random unit-cube
/// points (fixed seed), and the fraction of them that is free.
pub fn checks_per_second(ws: &dyn Workspace, d: usize, count: usize) -> (f64, f64) {
    let mut lcg = crate::rng::Lcg(0x2545f4914f6cdd1d);
    let points: Vec<Vec<f64>> = (0..count)
        .map(|_| (0..d).map(|_| lcg.unit()).collect())
        .collect();
    let t = std::time::Instant::now();
    let free = points.iter().filter(|u| ws.free_at(u)).count();
    let secs = t.elapsed().as_secs_f64().max(1e-9);
    (count as f64 / secs, free as f64 / count.max(1) as f64)
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn bisection_order_visits_every_index_once() {
        for n in [1usize, 2, 3, 7, 8, 9, 100] {
            let mut seen = vec![0; n + 1];
            assert!(all_in_bisection_order(n, |k| {
                seen[k] += 1;
                true
            }));
            assert!(seen.iter().all(|&c| c == 1), "n = {n}: {seen:?}");
        }
    }

    #[test]
    fn rpy_round_trips() {
        let r = rotation_rpy(0.3, -0.4, 1.2);
        let [a, b, c] = rpy_of(r);
        assert!((a - 0.3).abs() < 1e-12 && (b + 0.4).abs() < 1e-12 && (c - 1.2).abs() < 1e-12);
        // Rz(yaw) Ry(pitch) Rx(roll) applied to x.
        let v = rotation_rpy(0.0, 0.0, std::f64::consts::FRAC_PI_2) * Vector::X;
        assert!((v - Vector::Y).length() < 1e-12);
    }

    fn piece(shape: SharedShape, pose: Pose) -> Piece {
        Piece {
            pose,
            shape,
            closed_mesh: false,
            probe: Vector::ZERO,
        }
    }

    /// Points spread through a ball of radius `r` (a shell grid plus the centre).
    fn ball_points(centre: Vector, r: f64) -> Vec<Vector> {
        let mut out = vec![centre];
        for i in 0..12 {
            for j in 0..7 {
                let (a, b) = (
                    i as f64 * std::f64::consts::FRAC_PI_6,
                    j as f64 * std::f64::consts::PI / 7.0,
                );
                for f in [0.5, 0.999] {
                    let dir = Vector::new(b.sin() * a.cos(), b.sin() * a.sin(), b.cos());
                    out.push(centre + dir * (r * f));
                }
            }
        }
        out
    }

    #[test]
    fn cores_lie_inside_their_pieces() {
        let pose = Pose::from_parts(Vector::new(0.3, -0.2, 0.1), rotation_rpy(0.4, -0.7, 1.1));
        for shape in [
            SharedShape::cuboid(0.08, 0.08, 0.30),
            SharedShape::cuboid(0.5, 0.1, 0.2),
            SharedShape::ball(0.2),
            SharedShape::capsule_z(0.25, 0.05),
            SharedShape::cylinder(0.3, 0.1),
        ] {
            let pc = piece(shape, pose);
            let cores = pc.cores();
            assert!(!cores.is_empty());
            for core in cores {
                for p in ball_points(core.centre, core.radius) {
                    assert!(
                        pc.shape.contains_point(&pc.pose, p),
                        "{:?}: {p:?} of core {core:?} is outside",
                        pc.shape.shape_type()
                    );
                }
            }
        }
    }

    #[test]
    fn a_covered_box_is_within_the_radius_everywhere() {
        // An L of two slabs: their union covers boxes neither covers alone.
        let slabs = [
            piece(
                SharedShape::cuboid(0.5, 0.1, 0.05),
                Pose::from_translation(Vector::new(0.5, 0.0, 0.0)),
            ),
            piece(
                SharedShape::cuboid(0.1, 0.5, 0.05),
                Pose::from_translation(Vector::new(0.0, 0.5, 0.0)),
            ),
        ];
        let obstacles = Obstacles::new(slabs.to_vec());
        let alone: Vec<Obstacles> = slabs
            .iter()
            .map(|s| Obstacles::new(vec![s.clone()]))
            .collect();
        let r = 0.04;
        let mut covered = 0;
        let mut queries = 0;
        for i in 0..40 {
            for j in 0..40 {
                let lo = Vector::new(-0.2 + 0.03 * i as f64, -0.2 + 0.03 * j as f64, -0.06);
                let hi = lo + Vector::new(0.07, 0.05, 0.1);
                if !obstacles.cover(lo, hi, r, 3, &mut queries) {
                    continue;
                }
                covered += 1;
                for a in 0..=6 {
                    for b in 0..=6 {
                        for c in 0..=6 {
                            let t = Vector::new(a as f64, b as f64, c as f64) / 6.0;
                            let p = lo + (hi - lo) * t;
                            let nearest = obstacles
                                .pieces()
                                .iter()
                                .map(|o| o.shape.distance_to_point(&o.pose, p, true))
                                .fold(f64::INFINITY, f64::min);
                            assert!(
                                nearest < r,
                                "{p:?} of covered box {lo:?}..{hi:?} is {nearest} away"
                            );
                        }
                    }
                }
            }
        }
        assert!(covered > 50, "{covered} boxes covered");
        // A box across the corner is covered by the two slabs together, in halves, and by
        // neither alone.
        let (lo, hi) = (Vector::new(-0.08, 0.0, -0.06), Vector::new(0.3, 0.12, 0.04));
        assert!(obstacles.cover(lo, hi, r, 3, &mut queries));
        assert!(!obstacles.cover(lo, hi, r, 0, &mut queries));
        for o in &alone {
            assert!(!o.cover(lo, hi, r, 3, &mut queries));
        }
        assert!(queries > 0);
    }
}
