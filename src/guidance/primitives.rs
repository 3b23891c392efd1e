//! Haptic programming primitives (paper section 4): point attraction and segment
//! attraction, built from the device libraries' effects (REFERENCE.md): a spring
//! `F = k (P - x)` capped at a saturation, a viscous term `F = -b v`, and the magnet's
//! ramp down to zero at its reach.
//!
//! Geometry (radii, distances) is in unit-cube C-space coordinates; forces are generalised
//! forces per C-space axis in newtons (or newton-metres on rotation axes): the [`Effect`]
//! carries the per-axis gains that include the workspace scale (see `device.rs`). All
//! vectors are fixed `[f64; MAX_DIM]` arrays: nothing here allocates.

use crate::space::MAX_DIM;

/// A fixed-size vector; only the first `d` entries are used.
pub type Vector = [f64; MAX_DIM];

/// Stiffness, damping and saturation of one effect.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct Effect {
    /// Spring gain per C-space axis: force per unit of C-space displacement
    /// (device stiffness × metres per unit).
    pub gain: Vector,
    /// Viscous gain per axis: force per C-space unit per second.
    pub damping: Vector,
    /// Largest force magnitude of the effect.
    pub saturation: f64,
    /// Fraction of the reach over which the force fades to zero at its edge (the magnet's
    /// ramp-down); 0 = a step at the edge.
    pub fade: f64,
}

impl Effect {
    /// An effect with zero gains (it never pushes).
    pub const ZERO: Effect = Effect {
        gain: [0.0; MAX_DIM],
        damping: [0.0; MAX_DIM],
        saturation: 0.0,
        fade: 0.0,
    };
}

/// Euclidean norm of the first `d` entries.
#[inline]
pub fn norm(v: &[f64]) -> f64 {
    v.iter().map(|x| x * x).sum::<f64>().sqrt()
}

/// Scales `v` so that its norm is at most `max` (a no-op for `max = inf`).
#[inline]
pub fn saturate(v: &mut [f64], max: f64) {
    let n = norm(v);
    if n > max && n > 0.0 {
        let s = max / n;
        v.iter_mut().for_each(|x| *x *= s);
    }
}

/// Spring `out = gain ⊙ delta`, capped at the saturation.
#[inline]
pub fn spring(delta: &[f64], e: &Effect, out: &mut [f64]) {
    for k in 0..out.len() {
        out[k] = e.gain[k] * delta[k];
    }
    saturate(out, e.saturation);
}

/// Adds the viscous term `-damping ⊙ v` to `out`.
#[inline]
pub fn viscous(v: &[f64], e: &Effect, out: &mut [f64]) {
    for k in 0..out.len() {
        out[k] -= e.damping[k] * v[k];
    }
}

/// The magnet's fade factor at distance `dist` of a region of radius `reach`.
#[inline]
pub fn fade(dist: f64, reach: f64, fade: f64) -> f64 {
    if fade <= 0.0 {
        1.0
    } else {
        ((reach - dist) / (fade * reach)).clamp(0.0, 1.0)
    }
}

/// Point attraction: a force towards `target` while `x` is within `radius` of it (spring,
/// capped, faded at the edge, plus damping, saturated again). Writes `out[..d]` and
/// returns whether the primitive is active; inactive leaves `out` zero.
#[inline]
pub fn point_attraction(
    x: &[f64],
    target: &[f64],
    radius: f64,
    v: &[f64],
    e: &Effect,
    out: &mut [f64],
) -> bool {
    let d = out.len();
    let mut delta = [0.0; MAX_DIM];
    for k in 0..d {
        delta[k] = target[k] - x[k];
    }
    let dist = norm(&delta[..d]);
    out.iter_mut().for_each(|o| *o = 0.0);
    if !(dist <= radius) {
        return false;
    }
    attract(&delta[..d], dist, radius, v, e, out);
    true
}

#[inline]
fn attract(delta: &[f64], dist: f64, reach: f64, v: &[f64], e: &Effect, out: &mut [f64]) {
    spring(delta, e, out);
    let f = fade(dist, reach, e.fade);
    out.iter_mut().for_each(|o| *o *= f);
    viscous(v, e, out);
    saturate(out, e.saturation);
}

/// Distance from `x` (at most [`MAX_DIM`] coordinates) to the segment a–b.
pub fn segment_distance(x: &[f64], a: &[f64], b: &[f64]) -> f64 {
    let mut nearest = [0.0; MAX_DIM];
    nearest_on_segment(x, a, b, &mut nearest[..x.len()])
}

/// The point of segment a–b nearest to `x` (written to `out[..d]`); returns its distance.
#[inline]
pub fn nearest_on_segment(x: &[f64], a: &[f64], b: &[f64], out: &mut [f64]) -> f64 {
    let d = out.len();
    let (mut ab2, mut t) = (0.0, 0.0);
    for k in 0..d {
        let e = b[k] - a[k];
        ab2 += e * e;
        t += (x[k] - a[k]) * e;
    }
    let t = if ab2 > 0.0 {
        (t / ab2).clamp(0.0, 1.0)
    } else {
        0.0
    };
    let mut s = 0.0;
    for k in 0..d {
        out[k] = a[k] + t * (b[k] - a[k]);
        s += (x[k] - out[k]) * (x[k] - out[k]);
    }
    s.sqrt()
}

/// Segment attraction: a force towards the nearest point of segment a–b while `x` is
/// within `distance` of it. Returns whether active; inactive leaves `out` zero.
#[inline]
pub fn segment_attraction(
    x: &[f64],
    a: &[f64],
    b: &[f64],
    distance: f64,
    v: &[f64],
    e: &Effect,
    out: &mut [f64],
) -> bool {
    let d = out.len();
    let mut p = [0.0; MAX_DIM];
    let dist = nearest_on_segment(x, a, b, &mut p[..d]);
    out.iter_mut().for_each(|o| *o = 0.0);
    if !(dist <= distance) {
        return false;
    }
    let mut delta = [0.0; MAX_DIM];
    for k in 0..d {
        delta[k] = p[k] - x[k];
    }
    attract(&delta[..d], dist, distance, v, e, out);
    true
}

#[cfg(test)]
mod tests {
    use super::*;

    fn effect(k: f64, sat: f64) -> Effect {
        Effect {
            gain: [k; MAX_DIM],
            damping: [0.0; MAX_DIM],
            saturation: sat,
            fade: 0.0,
        }
    }

    #[test]
    fn point_attraction_pulls_within_the_radius_only() {
        let e = effect(10.0, 100.0);
        let mut f = [0.0; 2];
        assert!(point_attraction(
            &[0.0, 0.0],
            &[0.3, 0.4],
            1.0,
            &[0.0; 2],
            &e,
            &mut f
        ));
        assert!((f[0] - 3.0).abs() < 1e-12 && (f[1] - 4.0).abs() < 1e-12);
        assert!(!point_attraction(
            &[0.0, 0.0],
            &[0.3, 0.4],
            0.4,
            &[0.0; 2],
            &e,
            &mut f
        ));
        assert_eq!(f, [0.0, 0.0]);
    }

    #[test]
    fn saturation_and_fade() {
        let mut e = effect(10.0, 1.0);
        let mut f = [0.0; 2];
        point_attraction(&[0.0, 0.0], &[0.3, 0.4], 1.0, &[0.0; 2], &e, &mut f);
        assert!((norm(&f) - 1.0).abs() < 1e-12);
        e.fade = 0.5;
        e.saturation = 100.0;
        // dist 0.5 of reach 0.6, fade band 0.3: factor (0.6-0.5)/0.3.
        point_attraction(&[0.0, 0.0], &[0.3, 0.4], 0.6, &[0.0; 2], &e, &mut f);
        assert!((norm(&f) - 5.0 / 3.0).abs() < 1e-12);
    }

    #[test]
    fn segment_attraction_goes_to_the_nearest_point() {
        let e = effect(1.0, 100.0);
        let mut f = [0.0; 2];
        assert!(segment_attraction(
            &[0.5, 0.2],
            &[0.0, 0.0],
            &[1.0, 0.0],
            0.3,
            &[0.0; 2],
            &e,
            &mut f
        ));
        assert!(f[0].abs() < 1e-12 && (f[1] + 0.2).abs() < 1e-12);
        assert!(!segment_attraction(
            &[1.5, 0.2],
            &[0.0, 0.0],
            &[1.0, 0.0],
            0.3,
            &[0.0; 2],
            &e,
            &mut f
        ));
    }
}
