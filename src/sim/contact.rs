//! parry's contact query without allocating: the EPA workspace kept between queries.
//!
//! `parry3d_f64::query::contact` builds a fresh EPA (three vectors and a heap) whenever two
//! support-mapped shapes (cylinders, capsules, boxes, convex hulls) overlap, so every tick
//! of the 1 kHz loop with a link or part in contact allocated. [`ContactQuery::contact`]
//! takes the same dispatch and the same algorithms (GJK, then EPA on overlap) with an EPA
//! that keeps its buffers, sized when the query is made by overlaps that run EPA to its
//! iteration limit. The other pairs (a ball, a half-space, a composite shape) go to
//! parry's query, which does not allocate for balls and half-spaces.
//!
//! [`ContactQuery::overlaps`] adds, for two shapes with flat faces (boxes, convex
//! polyhedra, triangles), capsules or cylinders, the other points of the contact: the
//! corners of the pair of faces or edges that touch, clipped against each other as parry's
//! contact manifolds clip them, into a manifold the query keeps.
//!
//! Each workspace is taken with an atomic flag, never a lock: a caller that finds it taken
//! (another thread querying the same model at that moment) uses a fresh one instead.

use std::cell::UnsafeCell;
use std::sync::atomic::{AtomicBool, Ordering};

use parry3d_f64::math::{Pose, Vector};
use parry3d_f64::query::epa::EPA;
use parry3d_f64::query::gjk::{self, CsoPoint, GJKResult, VoronoiSimplex};
use parry3d_f64::query::{self, Contact, ContactManifold};
use parry3d_f64::shape::{
    Ball, Capsule, ConvexPolyhedron, Cuboid, Cylinder, HalfSpace, PolygonalFeature, Shape,
    SupportMap, Triangle,
};

/// Manifold points reserved up front: two clipped quadrilaterals meet in at most eight.
const MANIFOLD_POINTS: usize = 16;

/// Contact queries with reusable EPA and manifold workspaces (see the module docs).
pub struct ContactQuery {
    busy: AtomicBool,
    epa: UnsafeCell<EPA>,
    manifold_busy: AtomicBool,
    manifold: UnsafeCell<ContactManifold<(), ()>>,
}

// SAFETY: the EPA (the manifold) in its cell is only reached by the caller that set `busy`
// (`manifold_busy`) from false to true (an acquire exchange), and released with a release
// store; no two callers hold it.
unsafe impl Sync for ContactQuery {}
// SAFETY: the EPA and the manifold are plain owned data.
unsafe impl Send for ContactQuery {}

impl Default for ContactQuery {
    fn default() -> Self {
        ContactQuery::new()
    }
}

impl Clone for ContactQuery {
    /// Workspaces of its own, sized as [`ContactQuery::new`] sizes them (not by the
    /// original's [`ContactQuery::warm`] calls).
    fn clone(&self) -> Self {
        ContactQuery::new()
    }
}

impl std::fmt::Debug for ContactQuery {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        f.write_str("ContactQuery")
    }
}

/// Releases the workspace when the query ends (or unwinds).
struct Held<'a>(&'a AtomicBool);

impl Drop for Held<'_> {
    fn drop(&mut self) {
        self.0.store(false, Ordering::Release);
    }
}

impl ContactQuery {
    /// A query whose EPA buffers are grown by deep overlaps of round shapes (see
    /// [`ContactQuery::warm`]).
    pub fn new() -> ContactQuery {
        let q = ContactQuery {
            busy: AtomicBool::new(false),
            epa: UnsafeCell::new(EPA::new()),
            manifold_busy: AtomicBool::new(false),
            manifold: UnsafeCell::new(manifold()),
        };
        let shapes: [&dyn Shape; 4] = [
            &Cylinder::new(0.5, 0.4),
            &Cylinder::new(0.05, 0.6),
            &Capsule::new_z(0.3, 0.3),
            &Cuboid::new(Vector::new(0.3, 0.2, 0.4)),
        ];
        for a in shapes {
            for b in shapes {
                q.warm(a, b);
            }
        }
        q
    }

    /// Grows the EPA buffers for the pair `a`, `b`: overlaps at many relative poses (the
    /// centres apart by up to half the smaller bounding radius, turned every way), which
    /// run EPA as long as that pair ever runs it (round shapes converge slowest: to the
    /// iteration limit, with wide silhouettes). Later overlaps of the pair then find the
    /// buffers large enough.
    pub fn warm(&self, a: &dyn Shape, b: &dyn Shape) {
        let r = 0.5
            * a.compute_local_bounding_sphere()
                .radius
                .min(b.compute_local_bounding_sphere().radius);
        for k in 0..48 {
            let t = k as f64;
            let pose = Pose::from_parts(
                Vector::new((0.7 * t).sin(), (1.3 * t).cos(), (0.3 * t).sin())
                    * (r * (k % 3) as f64 / 2.0),
                parry3d_f64::math::Rotation::from_scaled_axis(Vector::new(
                    1.9 * (0.9 * t).cos(),
                    1.7 * (0.4 * t).sin(),
                    1.5 * (1.7 * t).cos(),
                )),
            );
            let _ = self.contact(&Pose::IDENTITY, a, &pose, b, 0.0);
        }
    }

    /// The contact of `g1` at `pos1` with `g2` at `pos2` within `prediction`, as
    /// `parry3d_f64::query::contact` gives it (world frame), or `None` (apart, or a pair
    /// parry does not handle).
    pub fn contact(
        &self,
        pos1: &Pose,
        g1: &dyn Shape,
        pos2: &Pose,
        g2: &dyn Shape,
        prediction: f64,
    ) -> Option<Contact> {
        let special =
            |g: &dyn Shape| g.as_shape::<Ball>().is_some() || g.as_shape::<HalfSpace>().is_some();
        let (Some(s1), Some(s2), false) = (
            g1.as_support_map(),
            g2.as_support_map(),
            special(g1) || special(g2),
        ) else {
            return query::contact(pos1, g1, pos2, g2, prediction)
                .ok()
                .flatten();
        };
        let pos12 = pos1.inv_mul(pos2);
        let mut c = self.support_maps(&pos12, s1, s2, prediction)?;
        c.transform_by_mut(pos1, pos2);
        Some(c)
    }

    /// parry's `contact_support_map_support_map` with this query's EPA (local frame of
    /// shape 1).
    fn support_maps(
        &self,
        pos12: &Pose,
        g1: &dyn SupportMap,
        g2: &dyn SupportMap,
        prediction: f64,
    ) -> Option<Contact> {
        let mut simplex = VoronoiSimplex::new();
        let dir = pos12.translation.try_normalize().unwrap_or(Vector::X);
        simplex.reset(CsoPoint::from_shapes(pos12, g1, g2, dir));
        let (p1, p2_1, n1) =
            match gjk::closest_points(pos12, g1, g2, prediction, true, &mut simplex) {
                GJKResult::ClosestPoints(p1, p2_1, n1) => (p1, p2_1, n1),
                GJKResult::Intersection => {
                    self.with_epa(|epa| epa.closest_points(pos12, g1, g2, &simplex))?
                }
                _ => return None,
            };
        let dist = (p2_1 - p1).dot(n1);
        let point2 = pos12.inverse_transform_point(p2_1);
        let normal2 = pos12.rotation.inverse() * -n1;
        Some(Contact::new(p1, point2, n1, normal2, dist))
    }

    /// Every overlapping point of `g1` at `pos1` with `g2` at `pos2`, each passed to `each`
    /// as a contact (world frame, `dist < 0`, all with the deepest point's normal): first
    /// the deepest point of [`ContactQuery::contact`], then, when both shapes have flat
    /// faces (boxes, convex polyhedra, triangles) or are capsules or cylinders, the corners
    /// of their touching faces or edges (a capsule's: its segment, pushed out by its
    /// radius; a cylinder's: a line of its side, or a square inscribed in a cap) clipped
    /// against each other, those that overlap. A box lying flat on another gives its four
    /// corners, a capsule or a cylinder lying on a face the two ends of the touching line,
    /// a cylinder standing on its cap four points of its rim, so which corner is the
    /// deepest by a rounding error does not decide where the contact is. Balls give the
    /// deepest point alone.
    pub fn overlaps(
        &self,
        pos1: &Pose,
        g1: &dyn Shape,
        pos2: &Pose,
        g2: &dyn Shape,
        mut each: impl FnMut(&Contact),
    ) {
        let Some(deepest) = self.contact(pos1, g1, pos2, g2, 0.0) else {
            return;
        };
        if !(deepest.dist < 0.0) {
            return;
        }
        each(&deepest);
        // Shapes whose support features lie on their surfaces: flat faces and edges, a
        // capsule's segment (its surface is the segment's, pushed out by the border
        // radius), and a cylinder's: a line of its curved side, or a square inscribed in a
        // cap's rim (corners on the rim, turned to the deepest point's azimuth), whose
        // clipped corners are points of the true contact patch.
        let featured = |g: &dyn Shape| {
            g.as_shape::<Cuboid>().is_some()
                || g.as_shape::<ConvexPolyhedron>().is_some()
                || g.as_shape::<Triangle>().is_some()
                || g.as_shape::<Capsule>().is_some()
                || g.as_shape::<Cylinder>().is_some()
        };
        let (Some((pfm1, r1)), Some((pfm2, r2)), true) = (
            g1.as_polygonal_feature_map(),
            g2.as_polygonal_feature_map(),
            featured(g1) && featured(g2),
        ) else {
            return;
        };
        let pos12 = pos1.inv_mul(pos2);
        let n1 = pos1.rotation.inverse() * deepest.normal1;
        let n2 = pos12.rotation.inverse() * -n1;
        let (mut f1, mut f2) = (PolygonalFeature::default(), PolygonalFeature::default());
        pfm1.local_support_feature_toward(
            n1,
            pos1.inverse_transform_point(deepest.point1),
            &mut f1,
        );
        pfm2.local_support_feature_toward(
            n2,
            pos2.inverse_transform_point(deepest.point2),
            &mut f2,
        );
        self.with_manifold(|m| {
            m.clear();
            PolygonalFeature::contacts(&pos12, &pos12.inverse(), n1, n2, &f1, &f2, m, false);
            for pt in &m.points {
                // The features' points moved out to the surfaces (as parry's manifolds do).
                let dist = pt.dist - r1 - r2;
                if dist < 0.0 {
                    let (p1, p2) = (pt.local_p1 + n1 * r1, pt.local_p2 + n2 * r2);
                    let mut c = Contact::new(p1, p2, n1, n2, dist);
                    c.transform_by_mut(pos1, pos2);
                    each(&c);
                }
            }
        });
    }

    fn with_manifold<R>(&self, f: impl FnOnce(&mut ContactManifold<(), ()>) -> R) -> R {
        with_workspace(&self.manifold_busy, &self.manifold, manifold, f)
    }

    fn with_epa<R>(&self, f: impl FnOnce(&mut EPA) -> R) -> R {
        with_workspace(&self.busy, &self.epa, EPA::new, f)
    }
}

/// `f` on the workspace in `cell` when `busy` can be taken, else on a `fresh` one.
fn with_workspace<T, R>(
    busy: &AtomicBool,
    cell: &UnsafeCell<T>,
    fresh: impl FnOnce() -> T,
    f: impl FnOnce(&mut T) -> R,
) -> R {
    if busy
        .compare_exchange(false, true, Ordering::Acquire, Ordering::Relaxed)
        .is_ok()
    {
        let _held = Held(busy);
        // SAFETY: this caller set `busy`; nobody else reaches the cell until `_held`
        // clears it.
        f(unsafe { &mut *cell.get() })
    } else {
        f(&mut fresh())
    }
}

/// An empty manifold with room for [`MANIFOLD_POINTS`].
fn manifold() -> ContactManifold<(), ()> {
    let mut m = ContactManifold::new();
    m.points.reserve(MANIFOLD_POINTS);
    m
}

#[cfg(test)]
mod tests {
    use super::*;
    use parry3d_f64::math::Rotation;

    /// The same contacts as parry's own query, apart and overlapping, for the shapes of
    /// links, tools and obstacles.
    #[test]
    fn contacts_equal_parrys() {
        let q = ContactQuery::new();
        let shapes: [&dyn Shape; 5] = [
            &Cylinder::new(0.06, 0.02),
            &Capsule::new_z(0.1, 0.05),
            &Cuboid::new(Vector::new(0.1, 0.05, 0.02)),
            &Ball::new(0.05),
            &Cuboid::new(Vector::new(0.7, 0.7, 0.025)),
        ];
        let mut n = 0;
        for (i, a) in shapes.iter().enumerate() {
            for (j, b) in shapes.iter().enumerate() {
                for k in 0..40 {
                    let t = k as f64 * 0.37 + (i * 5 + j) as f64;
                    let p1 = Pose::from_parts(
                        Vector::new(0.02 * t.sin(), 0.03 * t.cos(), 0.01),
                        Rotation::from_scaled_axis(Vector::new(0.4 * t.cos(), 0.1, 0.2 * t.sin())),
                    );
                    let p2 = Pose::from_parts(
                        Vector::new(0.05 * (1.3 * t).cos(), 0.02, 0.08 * (0.7 * t).sin()),
                        Rotation::from_scaled_axis(Vector::new(0.1, 0.5 * t.sin(), 0.3)),
                    );
                    let ours = q.contact(&p1, *a, &p2, *b, 0.0);
                    let theirs = query::contact(&p1, *a, &p2, *b, 0.0).unwrap();
                    assert_eq!(ours, theirs, "pair {i}, {j}, pose {k}");
                    n += ours.is_some_and(|c| c.dist < 0.0) as usize;
                }
            }
        }
        assert!(n > 100, "{n} overlaps");
    }
}
