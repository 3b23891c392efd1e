//! Virtual reaction force when the HIP penetrates an obstacle (paper sections 2 and 5: the
//! reaction to interpenetration of the manipulated point and the corridor).
//!
//! A [`PenetrationModel`] says how deep a configuration lies inside an obstacle and in
//! which C-space direction it gets out fastest; the guidance turns that into a spring
//! force (plus damping of the inward velocity). Point scenes use [`BoxPenetration`] over
//! the scene's boxes; a 6-dof scene implements the trait with parry contacts (depth and
//! normal of each contact of the part in the world, turned into a generalised gradient
//! whose translation part is the normal and whose rotation part is the lever arm × normal,
//! and combined into the shortest C-space step that separates them all,
//! `crate::sim::RigidPenetration`): force and torque then come out of the same code. A
//! joint-space scene's links give joint torques directly
//! ([`PenetrationModel::joint_torques`]), rendered at the tool like the guidance.

use crate::space::boxes::AaBox;
use crate::space::MAX_DIM;

/// How a configuration penetrates an obstacle.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct Penetration {
    /// Depth in C-space units (> 0).
    pub depth: f64,
    /// Generalised direction out of the obstacle (unit for point scenes).
    pub direction: [f64; MAX_DIM],
}

/// Penetration of a configuration into the obstacles. Implementations must not allocate
/// (they run in the 1 kHz loop) and must answer `None` for non-finite input.
pub trait PenetrationModel: Sync {
    /// The penetration at `q` (unit-cube C-space coordinates), or `None` when free.
    fn penetration(&self, q: &[f64]) -> Option<Penetration>;

    /// A joint-space model's reaction as joint torques: `τ = Σ_c J_cᵀ f_c` over the
    /// contacts c, `f_c = stiffness · depth_c · n_c − damping · min(v_c · n_c, 0) n_c`
    /// (N/m and N·s/m at the contact), at C-space point `q` moving at `qd` (C-space units
    /// per second), written per C-space axis (N·m). Returns the deepest depth (m), or
    /// `None` when free. The default gives none: the guidance then uses
    /// [`PenetrationModel::penetration`].
    fn joint_torques(
        &self,
        q: &[f64],
        qd: &[f64],
        stiffness: f64,
        damping: f64,
        out: &mut [f64],
    ) -> Option<f64> {
        let _ = (q, qd, stiffness, damping, out);
        None
    }
}

/// Point scenes: closed boxes in C-space, and optionally the outside of the unit cube as a
/// wall (the planner's default `boundary = "obstacle"`).
///
/// Inside the boxes the way out is the shortest escape along a C-space axis into free space
/// within the cube: a ray leaves the box it starts in, and goes on through every box that
/// continues it (boxes that touch or overlap form one obstacle), so a face shared with
/// another box or lying on the cube's boundary is no way out. When no axis leads out within
/// the cube, the nearest face of the boxes holding the point is taken, as a last resort.
#[derive(Clone, Debug)]
pub struct BoxPenetration {
    dimension: usize,
    /// Boxes as flat (min, max) arrays.
    boxes: Vec<([f64; MAX_DIM], [f64; MAX_DIM])>,
    cube_walls: bool,
}

impl BoxPenetration {
    /// Over `boxes` in dimension `dimension`; `cube_walls` makes leaving the cube a
    /// penetration too.
    pub fn new(dimension: usize, boxes: &[AaBox], cube_walls: bool) -> Self {
        let d = dimension.min(MAX_DIM);
        let boxes = boxes
            .iter()
            .filter(|b| b.min.len() >= d && b.max.len() >= d)
            .map(|b| {
                let (mut lo, mut hi) = ([0.0; MAX_DIM], [0.0; MAX_DIM]);
                lo[..d].copy_from_slice(&b.min[..d]);
                hi[..d].copy_from_slice(&b.max[..d]);
                (lo, hi)
            })
            .collect();
        BoxPenetration {
            dimension: d,
            boxes,
            cube_walls,
        }
    }

    /// Whether box `(lo, hi)` holds `q` in every axis but `axis`.
    fn holds_across(
        &self,
        (lo, hi): &([f64; MAX_DIM], [f64; MAX_DIM]),
        q: &[f64],
        axis: usize,
    ) -> bool {
        (0..self.dimension).all(|k| k == axis || (lo[k] <= q[k] && q[k] <= hi[k]))
    }

    /// How far `q` (inside some box) must move along `axis` in direction `sign` to leave
    /// every box: from the box faces it reaches, through each box that continues the ray.
    /// Each pass over the boxes moves the exit on or stops, so at most one pass per box.
    fn escape(&self, q: &[f64], axis: usize, sign: f64) -> f64 {
        let mut at = q[axis];
        for _ in 0..=self.boxes.len() {
            let mut moved = false;
            for b in &self.boxes {
                let (lo, hi) = (b.0[axis], b.1[axis]);
                if !self.holds_across(b, q, axis) || at < lo || at > hi {
                    continue;
                }
                let exit = if sign > 0.0 { hi } else { lo };
                if (exit - at) * sign > 0.0 {
                    at = exit;
                    moved = true;
                }
            }
            if !moved {
                break;
            }
        }
        (at - q[axis]) * sign
    }
}

impl PenetrationModel for BoxPenetration {
    fn penetration(&self, q: &[f64]) -> Option<Penetration> {
        let d = self.dimension;
        if q.len() < d || q[..d].iter().any(|x| !x.is_finite()) {
            return None;
        }
        if self.cube_walls {
            // Outside the cube: push back along the axis that is furthest out.
            let mut depth = 0.0;
            let mut dir = [0.0; MAX_DIM];
            for k in 0..d {
                let out = if q[k] < 0.0 {
                    -q[k]
                } else if q[k] > 1.0 {
                    q[k] - 1.0
                } else {
                    0.0
                };
                if out > depth {
                    depth = out;
                    dir = [0.0; MAX_DIM];
                    dir[k] = if q[k] < 0.0 { 1.0 } else { -1.0 };
                }
            }
            if depth > 0.0 {
                return Some(Penetration {
                    depth,
                    direction: dir,
                });
            }
        }
        let inside = |(lo, hi): &([f64; MAX_DIM], [f64; MAX_DIM])| {
            (0..d).all(|k| lo[k] <= q[k] && q[k] <= hi[k])
        };
        if !self.boxes.iter().any(inside) {
            return None;
        }
        // The shortest escape along an axis that ends inside the cube.
        let mut best: Option<(f64, usize, f64)> = None;
        for k in 0..d {
            for sign in [-1.0, 1.0] {
                let t = self.escape(q, k, sign);
                let end = q[k] + sign * t;
                // t = 0: q lies on a face towards free space, and is not inside at all.
                if end > 0.0 && end < 1.0 && best.is_none_or(|(b, ..)| t < b) {
                    best = Some((t, k, sign));
                }
            }
        }
        // None leads into the cube's free space: the nearest face of the boxes holding q.
        let (depth, axis, sign) = best.unwrap_or_else(|| {
            let mut nearest = (f64::INFINITY, 0, 1.0);
            for (lo, hi) in self.boxes.iter().filter(|b| inside(b)) {
                for k in 0..d {
                    let (down, up) = (q[k] - lo[k], hi[k] - q[k]);
                    if down < nearest.0 {
                        nearest = (down, k, -1.0);
                    }
                    if up < nearest.0 {
                        nearest = (up, k, 1.0);
                    }
                }
            }
            nearest
        });
        let mut direction = [0.0; MAX_DIM];
        direction[axis] = sign;
        Some(Penetration { depth, direction }).filter(|p| p.depth > 0.0)
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn the_way_out_leads_into_free_space_within_the_cube() {
        // Two boxes touching at x = 0.5, the left one on the cube's face x = 0.
        let left = AaBox {
            min: vec![0.0, 0.2],
            max: vec![0.5, 0.6],
        };
        let right = AaBox {
            min: vec![0.5, 0.2],
            max: vec![0.9, 0.6],
        };
        let m = BoxPenetration::new(2, &[left, right], true);
        // Nearest face x = 0 is the cube's: out through y = 0.2 instead.
        let p = m.penetration(&[0.05, 0.3]).unwrap();
        assert_eq!(&p.direction[..2], &[0.0, -1.0]);
        assert!((p.depth - 0.1).abs() < 1e-12);
        // Nearest face x = 0.5 is shared with the right box: the escape runs through it
        // to x = 0.9 (0.43), farther than y = 0.6 (0.15).
        let p = m.penetration(&[0.47, 0.45]).unwrap();
        assert_eq!(&p.direction[..2], &[0.0, 1.0]);
        assert!((p.depth - 0.15).abs() < 1e-12);
        // On a free face: not inside. On the shared face: inside.
        assert!(m.penetration(&[0.3, 0.6]).is_none());
        assert!(m.penetration(&[0.5, 0.4]).is_some());
        // A thin box beside: the shortest escape runs through it.
        let thin = AaBox {
            min: vec![0.5, 0.2],
            max: vec![0.55, 0.6],
        };
        let left = AaBox {
            min: vec![0.0, 0.2],
            max: vec![0.5, 0.6],
        };
        let m = BoxPenetration::new(2, &[left, thin], true);
        let p = m.penetration(&[0.45, 0.4]).unwrap();
        assert_eq!(&p.direction[..2], &[1.0, 0.0]);
        assert!((p.depth - 0.1).abs() < 1e-12, "{p:?}");
        // A box over the whole cube: no free space, the nearest face as a last resort.
        let all = AaBox {
            min: vec![0.0, 0.0],
            max: vec![1.0, 1.0],
        };
        let m = BoxPenetration::new(2, &[all], true);
        let p = m.penetration(&[0.1, 0.5]).unwrap();
        assert_eq!(&p.direction[..2], &[-1.0, 0.0]);
    }

    #[test]
    fn inside_a_box_points_to_the_nearest_face() {
        let b = AaBox {
            min: vec![0.2, 0.2],
            max: vec![0.6, 0.4],
        };
        let m = BoxPenetration::new(2, &[b], true);
        let p = m.penetration(&[0.3, 0.35]).unwrap();
        assert!((p.depth - 0.05).abs() < 1e-12);
        assert_eq!(&p.direction[..2], &[0.0, 1.0]);
        assert!(m.penetration(&[0.1, 0.1]).is_none());
        let p = m.penetration(&[1.5, 0.5]).unwrap();
        assert_eq!(&p.direction[..2], &[-1.0, 0.0]);
        assert!(m.penetration(&[f64::NAN, 0.5]).is_none());
    }
}
