//! Virtual reaction force when the HIP penetrates an obstacle (paper sections 2 and 5: the
//! reaction to interpenetration of the manipulated point and the corridor).
//!
//! A [`PenetrationModel`] says how deep a configuration lies inside an obstacle and in
//! which C-space direction it gets out fastest; the guidance turns that into a spring
//! force (plus damping of the inward velocity). Point scenes use [`BoxPenetration`] over
//! the scene's boxes; a 6-dof scene can implement the trait with parry contacts (depth and
//! normal of the part in the world, turned into a generalised direction whose translation
//! part is the normal and whose rotation part is the lever arm × normal): force and torque
//! then come out of the same code. A joint-space scene's links give joint torques
//! directly ([`PenetrationModel::joint_torques`]), rendered at the tool like the guidance.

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
    /// The deepest penetration at `q` (unit-cube C-space coordinates), or `None` when free.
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
}

impl PenetrationModel for BoxPenetration {
    fn penetration(&self, q: &[f64]) -> Option<Penetration> {
        let d = self.dimension;
        if q.len() < d || q[..d].iter().any(|x| !x.is_finite()) {
            return None;
        }
        let mut best: Option<Penetration> = None;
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
                best = Some(Penetration {
                    depth,
                    direction: dir,
                });
            }
        }
        for (lo, hi) in &self.boxes {
            if !(0..d).all(|k| lo[k] <= q[k] && q[k] <= hi[k]) {
                continue;
            }
            // Inside: the nearest face is the way out.
            let (mut depth, mut axis, mut sign) = (f64::INFINITY, 0, 1.0);
            for k in 0..d {
                let (down, up) = (q[k] - lo[k], hi[k] - q[k]);
                if down < depth {
                    (depth, axis, sign) = (down, k, -1.0);
                }
                if up < depth {
                    (depth, axis, sign) = (up, k, 1.0);
                }
            }
            if best.is_none_or(|b| depth > b.depth) {
                let mut direction = [0.0; MAX_DIM];
                direction[axis] = sign;
                best = Some(Penetration { depth, direction });
            }
        }
        best.filter(|p| p.depth > 0.0)
    }
}

#[cfg(test)]
mod tests {
    use super::*;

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
