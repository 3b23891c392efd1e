//! Path guidance (paper section 4.2): segment attraction towards the nearest segment of the
//! solution path while the HIP is within a distance of it.
//!
//! Rigid-part and joint-space scenes attract to the part of the path inside the HIP's cell only
//! ([`path_force_in_cell`]).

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

/// Relative margin by which [`nearest_in_cell`] grows the cell before clipping the path (a
/// path vertex or the goal on the cell's face counts as inside).
const CLIP_MARGIN: f64 = 1e-9;

/// The parameter interval `[t0, t1]` of segment a–b inside the box `lo`..`hi`
/// (Liang–Barsky), or `None` where the segment misses the box.
fn clip(a: &[f64], b: &[f64], lo: &[f64], hi: &[f64]) -> Option<(f64, f64)> {
    let (mut t0, mut t1) = (0.0f64, 1.0f64);
    for k in 0..a.len() {
        let e = b[k] - a[k];
        if e == 0.0 {
            if a[k] < lo[k] || a[k] > hi[k] {
                return None;
            }
            continue;
        }
        let (ta, tb) = ((lo[k] - a[k]) / e, (hi[k] - a[k]) / e);
        t0 = t0.max(ta.min(tb));
        t1 = t1.min(ta.max(tb));
        if t0 > t1 {
            return None;
        }
    }
    Some((t0, t1))
}

/// The nearest point to `x` of the part of the path inside cell `cell` (its box grown by
/// a relative `CLIP_MARGIN`), within `reach`: written to `point[..d]`, with the index of
/// the segment it lies on and its distance. `None` where that part is out of reach or the
/// path does not enter the cell. Every segment is clipped to the box (Liang–Barsky); no
/// allocation.
pub fn nearest_in_cell(
    field: &FieldView,
    cell: u32,
    x: &[f64],
    reach: f64,
    point: &mut [f64],
) -> Option<(usize, f64)> {
    let d = field.dimension().min(x.len()).min(point.len());
    if cell as usize >= field.len() {
        return None;
    }
    let mut c = [0.0; MAX_DIM];
    field.center(cell as usize, &mut c);
    let half = 0.5 * field.side(cell as usize) * (1.0 + CLIP_MARGIN);
    let (mut lo, mut hi) = ([0.0; MAX_DIM], [0.0; MAX_DIM]);
    for k in 0..d {
        lo[k] = c[k] - half;
        hi[k] = c[k] + half;
    }
    let path = field.path();
    let vertices = field.path_vertices();
    let mut best: Option<(usize, f64)> = None;
    let (mut p, mut q, mut near) = ([0.0; MAX_DIM], [0.0; MAX_DIM], [0.0; MAX_DIM]);
    // Segments s–(s+1); a path of one vertex is one point.
    let segments = if vertices == 0 {
        0
    } else {
        (vertices - 1).max(1)
    };
    for s in 0..segments {
        let a = &path[s * d..s * d + d];
        let b = path.get(s * d + d..s * d + 2 * d).unwrap_or(a);
        let Some((t0, t1)) = clip(a, b, &lo[..d], &hi[..d]) else {
            continue;
        };
        for k in 0..d {
            p[k] = a[k] + t0 * (b[k] - a[k]);
            q[k] = a[k] + t1 * (b[k] - a[k]);
        }
        let dist = nearest_on_segment(x, &p[..d], &q[..d], &mut near[..d]);
        if dist <= reach && best.is_none_or(|(_, bd)| dist < bd) {
            best = Some((s, dist));
            point[..d].copy_from_slice(&near[..d]);
        }
    }
    best
}

/// Path guidance in a body's C-space (a rigid part, joint space) at `x` located in cell
/// `cell` (velocity `v`) into `out[..d]`:
/// segment attraction towards the nearest point of the path's part inside the cell
/// ([`nearest_in_cell`]), faded by the HIP's distance from it within `reach`. Returns the
/// segment that point lies on, or `None` (and zero force) where that part is out of reach.
///
/// Why the cell's part only: the planned path is one sampled route through cells tens of
/// degrees wide, and near the face through which it enters the cell its nearest point is
/// the via point it came from in the previous cell (on the TX-90 fixture the goal cell is
/// entered just past a via point with the wrist turned 41°, start and goal at 0°). Pulled
/// there, the HIP leaves the cell back across that face, the previous cell's guidance
/// pulls it in again, and a device that renders torque turns the operator's wrist to and
/// fro. A point of the cell, a box, is reached along a straight line that stays in the
/// cell. The pull stays an attraction to the nearest point, with no push along the path:
/// next to the obstacles the goal cell holds, the operator sets the pace.
pub fn path_force_in_cell(
    field: &FieldView,
    cell: u32,
    x: &[f64],
    v: &[f64],
    reach: f64,
    effect: &Effect,
    out: &mut [f64],
) -> Option<usize> {
    let d = out.len().min(x.len());
    out.iter_mut().for_each(|o| *o = 0.0);
    let mut p = [0.0; MAX_DIM];
    let (s, _) = nearest_in_cell(field, cell, x, reach, &mut p[..d])?;
    segment_attraction(x, &p[..d], &p[..d], reach, v, effect, &mut out[..d]).then_some(s)
}
