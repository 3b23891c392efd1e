//! Path guidance (paper section 4.2): segment attraction towards the nearest segment of the
//! solution path while the HIP is within a distance of it.

use super::primitives::{nearest_on_segment, segment_attraction, Effect};
use crate::field::FieldView;
use crate::space::MAX_DIM;

/// The nearest path segment within `reach` of `x`: its index and distance. Each segment is
/// first rejected by its bounding box grown by `reach`, so a query far from the path costs
/// a few comparisons per segment.
pub fn nearest_segment(field: &FieldView, x: &[f64], reach: f64) -> Option<(usize, f64)> {
    let d = field.dimension();
    let path = field.path();
    let vertices = field.path_vertices();
    let mut best: Option<(usize, f64)> = None;
    let mut p = [0.0; MAX_DIM];
    for s in 0..vertices.saturating_sub(1) {
        let a = &path[s * d..s * d + d];
        let b = &path[s * d + d..s * d + 2 * d];
        let limit = best.map_or(reach, |(_, dist)| dist.min(reach));
        let outside = (0..d).any(|k| {
            let (lo, hi) = if a[k] <= b[k] {
                (a[k], b[k])
            } else {
                (b[k], a[k])
            };
            x[k] < lo - limit || x[k] > hi + limit
        });
        if outside {
            continue;
        }
        let dist = nearest_on_segment(x, a, b, &mut p[..d]);
        if dist <= limit && best.is_none_or(|(_, bd)| dist < bd) {
            best = Some((s, dist));
        }
    }
    if best.is_none() && vertices == 1 {
        let dist = nearest_on_segment(x, &path[..d], &path[..d], &mut p[..d]);
        if dist <= reach {
            best = Some((0, dist));
        }
    }
    best
}

/// Path guidance force at `x` (velocity `v`, C-space units per second) into `out[..d]`;
/// returns the segment it attracts to, or `None` (and zero force) away from the path.
pub fn path_force(
    field: &FieldView,
    x: &[f64],
    v: &[f64],
    reach: f64,
    effect: &Effect,
    out: &mut [f64],
) -> Option<usize> {
    let d = field.dimension();
    out.iter_mut().for_each(|o| *o = 0.0);
    let (s, _) = nearest_segment(field, x, reach)?;
    let path = field.path();
    let a = &path[s * d..s * d + d];
    let b = path.get(s * d + d..s * d + 2 * d).unwrap_or(a);
    segment_attraction(x, a, b, reach, v, effect, out).then_some(s)
}
