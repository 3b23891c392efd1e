//! Cell guidance (paper section 4.1): point attraction along the cells of steepest descent
//! of a harmonic function — HF2 outside the channel (C-space guidance), HF1 inside it
//! (channel guidance).
//!
//! For cell i with side s_i: B_home(i) is the ball of radius s_i/2 at its centre; B_next(i)
//! is the ball at the centre of the neighbour j with the lowest value, of radius
//! r_ij = d_ij + s_i/2 (d_ij the distance between centres), so it contains B_home(i).
//! Starting in cell i the HIP is attracted to the centre of B_next(i) while inside it;
//! once it enters B_home(j) the target moves on to B_next(j). Final cells (channel cells
//! for HF2, the goal cell for HF1) have no B_next.
//!
//! Two pragmatic additions, both for robustness at 1 kHz:
//! - *re-location*: when the HIP leaves B_next(i) (it jumped, or was pushed away) the
//!   tracker restarts at the cell that contains it;
//! - the balls leave the corners of a cell uncovered (B_home is inscribed); while the HIP
//!   is inside the tracked cell i itself the attraction to B_next(i) stays on.

use super::primitives::{norm, Vector};
use crate::field::{FieldView, CHANNEL, NONE};
use crate::space::MAX_DIM;

/// At most this many B_home entries are followed in one tick.
pub const MAX_ADVANCE: usize = 8;

/// The state of one cell-guidance level: the cell i whose B_next is active.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub struct CellTracker {
    current: u32,
}

impl Default for CellTracker {
    fn default() -> Self {
        CellTracker { current: NONE }
    }
}

/// Where cell guidance attracts the HIP this tick.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct CellTarget {
    /// The tracked cell i.
    pub cell: u32,
    /// Its lowest neighbour j (centre of B_next(i)); [`NONE`] in a final cell.
    pub next: u32,
    /// Centre of B_next(i) (the centre of j).
    pub centre: Vector,
    /// Radius within which the attraction is felt (r_ij, or infinite while the HIP is in
    /// cell i itself).
    pub radius: f64,
    /// Whether the tracker restarted at the located cell this tick.
    pub relocated: bool,
}

impl CellTracker {
    /// Forgets the tracked cell (the next update starts at the located cell).
    pub fn reset(&mut self) {
        self.current = NONE;
    }

    /// The tracked cell, if any.
    pub fn current(&self) -> Option<u32> {
        (self.current != NONE).then_some(self.current)
    }

    /// Advances the state for HIP position `x` (inside or clamped to the cube) located in
    /// cell `located`, following the lowest neighbours `next` (HF1 or HF2).
    pub fn update(
        &mut self,
        field: &FieldView,
        next: &[u32],
        located: u32,
        x: &[f64],
    ) -> CellTarget {
        let d = field.dimension();
        let n = field.len();
        let mut relocated = false;
        if self.current as usize >= n {
            self.current = located;
            relocated = true;
        }
        let mut centre = [0.0; MAX_DIM];
        let mut own = [0.0; MAX_DIM];
        for attempt in 0..2 {
            // Follow B_home entries: while the HIP is inside B_home(j), move on to j.
            let mut j = NONE;
            for _ in 0..MAX_ADVANCE {
                j = next.get(self.current as usize).copied().unwrap_or(NONE);
                if j as usize >= n {
                    j = NONE;
                    break;
                }
                field.center(j as usize, &mut centre);
                if distance(x, &centre, d) <= 0.5 * field.side(j as usize) {
                    self.current = j;
                } else {
                    break;
                }
            }
            let i = self.current as usize;
            if j == NONE {
                if self.current != located && attempt == 0 {
                    self.current = located;
                    relocated = true;
                    continue;
                }
                return CellTarget {
                    cell: self.current,
                    next: NONE,
                    centre,
                    radius: 0.0,
                    relocated,
                };
            }
            field.center(i, &mut own);
            let r = distance(&own, &centre, d) + 0.5 * field.side(i);
            let dist = distance(x, &centre, d);
            if dist <= r || self.current == located {
                return CellTarget {
                    cell: self.current,
                    next: j,
                    centre,
                    radius: if dist <= r { r } else { f64::INFINITY },
                    relocated,
                };
            }
            // Outside B_next(i) and outside cell i: the HIP jumped; restart where it is.
            self.current = located;
            relocated = true;
        }
        CellTarget {
            cell: self.current,
            next: NONE,
            centre,
            radius: 0.0,
            relocated,
        }
    }
}

/// Depth (fraction of its side) to which [`into_cell`] aims inside the next cell, and the
/// distance (fraction of the side of the cell at hand) within which [`settle`] counts the
/// HIP as in a better neighbour.
pub const INTO_CELL_DEPTH: f64 = 0.1;

/// The point of cell `j` nearest to `x`, moved [`INTO_CELL_DEPTH`] of the side inside on
/// the axes on which `x` lies outside the cell: where cell guidance in a body's C-space
/// (a rigid part, joint space) attracts to (see [`crate::guidance`]). Only the axes that
/// separate `x` from `j` are asked to move; the others keep the operator's values.
pub fn into_cell(field: &FieldView, j: usize, x: &[f64], out: &mut [f64; MAX_DIM]) {
    let d = field.dimension().min(x.len());
    let mut c = [0.0; MAX_DIM];
    field.center(j, &mut c);
    let half = 0.5 * field.side(j);
    let depth = INTO_CELL_DEPTH * field.side(j);
    for k in 0..d {
        let (lo, hi) = (c[k] - half, c[k] + half);
        out[k] = if x[k] < lo {
            lo + depth
        } else if x[k] > hi {
            hi - depth
        } else {
            x[k]
        };
    }
}

/// Faces of the located cell within reach that [`settle`] looks across (the nearest
/// ones; 2^this cells at most are located).
pub const SETTLE_FACES: usize = 4;

/// The cell whose guidance applies at `x`, located in `cell`: the best of the cells within
/// [`INTO_CELL_DEPTH`] of `cell`'s side from `x` — across the faces of `cell` that close,
/// and their edges and corners — a channel cell before any other, then the lowest HF1 in
/// the channel or HF2 outside. A HIP that lies on a face between cells (a task whose start
/// and goal have a joint at a value where cells meet, as the TX-90 fixture's wrist at 0°)
/// then gets the guidance of the better side instead of flickering between them, and is
/// not pushed across a face it already touches. No allocation: at most 2^[`SETTLE_FACES`]
/// locations.
pub fn settle(field: &FieldView, cell: u32, x: &[f64]) -> u32 {
    let n = field.len();
    let d = field.dimension().min(x.len());
    if cell as usize >= n {
        return cell;
    }
    let side = field.side(cell as usize);
    let reach = INTO_CELL_DEPTH * side;
    let mut c = [0.0; MAX_DIM];
    field.center(cell as usize, &mut c);
    // The near faces, nearest first: axis and the coordinate just across.
    let mut faces = [(0usize, 0.0f64, f64::INFINITY); MAX_DIM];
    let mut m = 0;
    for k in 0..d {
        let gap = 0.5 * side - (x[k] - c[k]).abs();
        let across = if x[k] >= c[k] {
            c[k] + 0.5 * side * (1.0 + 1e-9)
        } else {
            c[k] - 0.5 * side * (1.0 + 1e-9)
        };
        if gap < reach && (0.0..=1.0).contains(&across) {
            faces[m] = (k, across, gap);
            m += 1;
        }
    }
    faces[..m].sort_unstable_by(|a, b| a.2.total_cmp(&b.2));
    let m = m.min(SETTLE_FACES);
    let key = |i: usize| {
        let inside = field.flags(i) & CHANNEL != 0;
        let value = if inside {
            field.hf1()[i]
        } else {
            field.hf2()[i]
        };
        (!inside, value)
    };
    let mut best = (cell, key(cell as usize));
    let mut p = [0.0; MAX_DIM];
    for mask in 1u32..(1 << m) {
        p[..d].copy_from_slice(&x[..d]);
        for (b, &(k, across, _)) in faces[..m].iter().enumerate() {
            if mask & (1 << b) != 0 {
                p[k] = across;
            }
        }
        let j = field.locate_near(&p[..d], cell);
        if j as usize >= n {
            continue;
        }
        let k = key(j as usize);
        // Lexicographic: a channel cell first, then the lower value (NaN never wins).
        if k < best.1 {
            best = (j, k);
        }
    }
    best.0
}

#[inline]
fn distance(a: &[f64], b: &[f64], d: usize) -> f64 {
    let mut v = [0.0; MAX_DIM];
    for k in 0..d {
        v[k] = a[k] - b[k];
    }
    norm(&v[..d])
}
