//! Obstacles given directly in C-space as closed axis-aligned boxes (scene kind `cspace`).

use super::{CellClass, ValidityChecker, MAX_DIM};

/// Most sub-boxes the union test of [`BoxObstacles`]' cell classification examines before
/// it leaves a cell unclassified; a few overlapping obstacle boxes need a handful.
pub const MAX_COVER_PIECES: usize = 4096;

/// A closed axis-aligned box in unit-cube coordinates.
#[derive(Clone, Debug, PartialEq)]
pub struct AaBox {
    /// Lower corner.
    pub min: Vec<f64>,
    /// Upper corner.
    pub max: Vec<f64>,
}

impl AaBox {
    /// Whether the closed box meets the interior of the box `[lo, hi]`.
    pub fn meets_interior(&self, lo: &[f64], hi: &[f64]) -> bool {
        (0..lo.len()).all(|i| self.min[i] < hi[i] && self.max[i] > lo[i])
    }

    /// Whether the closed box holds the whole closed box `[lo, hi]`.
    pub fn holds(&self, lo: &[f64], hi: &[f64]) -> bool {
        (0..lo.len()).all(|i| self.min[i] <= lo[i] && hi[i] <= self.max[i])
    }

    /// Whether the closed box contains `q`.
    pub fn contains(&self, q: &[f64]) -> bool {
        q.iter()
            .zip(self.min.iter().zip(&self.max))
            .all(|(&x, (&lo, &hi))| lo <= x && x <= hi)
    }

    /// Whether the closed segment `a`–`b` meets the closed box (slab test, exact up to
    /// rounding of the entry/exit parameters).
    pub fn meets_segment(&self, a: &[f64], b: &[f64]) -> bool {
        let (mut t0, mut t1) = (0.0f64, 1.0f64);
        for i in 0..a.len() {
            let (lo, hi) = (self.min[i], self.max[i]);
            let dir = b[i] - a[i];
            if dir == 0.0 {
                if a[i] < lo || a[i] > hi {
                    return false;
                }
                continue;
            }
            let (mut ta, mut tb) = ((lo - a[i]) / dir, (hi - a[i]) / dir);
            if ta > tb {
                std::mem::swap(&mut ta, &mut tb);
            }
            t0 = t0.max(ta);
            t1 = t1.min(tb);
            if t0 > t1 {
                return false;
            }
        }
        true
    }

    /// (d-1)-dimensional measure of the part of the box's boundary inside the unit cube.
    pub fn boundary_measure(&self) -> f64 {
        let d = self.min.len();
        let extent: Vec<f64> = (0..d)
            .map(|i| (self.max[i].min(1.0) - self.min[i].max(0.0)).max(0.0))
            .collect();
        (0..d)
            .map(|skip| {
                let faces = [self.min[skip], self.max[skip]]
                    .iter()
                    .filter(|&&x| x > 0.0 && x < 1.0)
                    .count() as f64;
                let area: f64 = (0..d).filter(|&i| i != skip).map(|i| extent[i]).product();
                faces * area
            })
            .sum()
    }
}

/// Obstacles given directly in C-space as closed boxes (scene kind `cspace`).
#[derive(Clone, Debug)]
pub struct BoxObstacles {
    dimension: usize,
    boxes: Vec<AaBox>,
}

impl BoxObstacles {
    /// A checker over `boxes` in dimension `dimension`.
    pub fn new(dimension: usize, boxes: Vec<AaBox>) -> Self {
        BoxObstacles { dimension, boxes }
    }

    /// The obstacle boxes.
    pub fn boxes(&self) -> &[AaBox] {
        &self.boxes
    }
}

impl ValidityChecker for BoxObstacles {
    fn dimension(&self) -> usize {
        self.dimension
    }

    fn is_free(&self, q: &[f64]) -> bool {
        !self.boxes.iter().any(|b| b.contains(q))
    }

    fn motion_free(&self, a: &[f64], b: &[f64]) -> bool {
        !self.boxes.iter().any(|bx| bx.meets_segment(a, b))
    }

    /// Exact: `Free` when no obstacle box meets the cell's interior (its boundary may touch
    /// one, a set of measure zero), `Obstacle` when the union of the obstacle boxes holds
    /// the whole closed cell. One query tests the cell against every box; a cell that
    /// meets some box takes a second, the union test.
    fn classify_cell(&self, lo: &[f64], hi: &[f64]) -> (CellClass, u64) {
        let meeting: Vec<&AaBox> = self
            .boxes
            .iter()
            .filter(|b| b.meets_interior(lo, hi))
            .collect();
        if meeting.is_empty() {
            return (CellClass::Free, 1);
        }
        let mut budget = MAX_COVER_PIECES;
        match covered(lo, hi, &meeting, &mut budget) {
            Some(true) => (CellClass::Obstacle, 2),
            _ => (CellClass::Unknown, 2),
        }
    }
}

/// Whether the closed box `[lo, hi]` lies in the union of the closed `boxes`, exactly:
/// take the first box that meets its interior; what of `[lo, hi]` lies outside that box is
/// at most 2d closed boxes (below and above it on each axis in turn, the axes before
/// already clipped to it), and the boxes after it must hold each of those (a box before
/// it meets no interior of `[lo, hi]`, and a closed union that holds a box's interior
/// holds the box). `budget` counts the boxes examined; `None` when it runs out.
fn covered(lo: &[f64], hi: &[f64], boxes: &[&AaBox], budget: &mut usize) -> Option<bool> {
    if *budget == 0 {
        return None;
    }
    *budget -= 1;
    let Some(k) = boxes.iter().position(|b| b.meets_interior(lo, hi)) else {
        return Some(false);
    };
    let b = boxes[k];
    if b.holds(lo, hi) {
        return Some(true);
    }
    let rest = &boxes[k + 1..];
    let d = lo.len();
    let (mut l, mut h) = ([0.0; MAX_DIM], [0.0; MAX_DIM]);
    l[..d].copy_from_slice(lo);
    h[..d].copy_from_slice(hi);
    for i in 0..d {
        if b.min[i] > l[i] {
            let mut below = h;
            below[i] = b.min[i];
            match covered(&l[..d], &below[..d], rest, budget) {
                Some(true) => {}
                other => return other,
            }
        }
        if b.max[i] < h[i] {
            let mut above = l;
            above[i] = b.max[i];
            match covered(&above[..d], &h[..d], rest, budget) {
                Some(true) => {}
                other => return other,
            }
        }
        l[i] = l[i].max(b.min[i]);
        h[i] = h[i].min(b.max[i]);
    }
    Some(true)
}

#[cfg(test)]
mod tests {
    use super::*;

    fn bx(min: &[f64], max: &[f64]) -> AaBox {
        AaBox {
            min: min.to_vec(),
            max: max.to_vec(),
        }
    }

    #[test]
    fn cells_are_classified_exactly_against_boxes() {
        let space = BoxObstacles::new(
            2,
            vec![
                bx(&[0.0, 0.0], &[0.5, 1.0]),
                bx(&[0.4, 0.0], &[1.0, 0.5]),
                bx(&[0.7, 0.7], &[0.8, 0.8]),
            ],
        );
        let class = |lo: [f64; 2], hi: [f64; 2]| space.classify_cell(&lo, &hi).0;
        // Inside one box; inside the union of two overlapping ones only.
        assert_eq!(class([0.0, 0.5], [0.25, 0.75]), CellClass::Obstacle);
        assert_eq!(class([0.25, 0.0], [0.75, 0.5]), CellClass::Obstacle);
        // Partly covered: the corner (0.75, 0.75) of [0.5, 1]^2 is in the small box, the
        // rest of that quadrant is free.
        assert_eq!(class([0.5, 0.5], [1.0, 1.0]), CellClass::Unknown);
        assert_eq!(class([0.25, 0.25], [0.75, 0.75]), CellClass::Unknown);
        // Touching a box along a face only: the open cell is free.
        assert_eq!(class([0.5, 0.5], [0.7, 0.7]), CellClass::Free);
        assert_eq!(class([0.8, 0.8], [1.0, 1.0]), CellClass::Free);
        // Three boxes that tile a cell only together, each needed.
        let tiles = BoxObstacles::new(
            2,
            vec![
                bx(&[0.0, 0.0], &[0.3, 1.0]),
                bx(&[0.3, 0.0], &[1.0, 0.6]),
                bx(&[0.2, 0.6], &[1.0, 1.0]),
            ],
        );
        assert_eq!(
            tiles.classify_cell(&[0.0, 0.0], &[1.0, 1.0]).0,
            CellClass::Obstacle
        );
        let gap = BoxObstacles::new(
            2,
            vec![
                bx(&[0.0, 0.0], &[0.3, 1.0]),
                bx(&[0.3, 0.0], &[1.0, 0.6]),
                bx(&[0.2, 0.6], &[0.99, 1.0]),
            ],
        );
        assert_eq!(
            gap.classify_cell(&[0.0, 0.0], &[1.0, 1.0]).0,
            CellClass::Unknown
        );
    }

    #[test]
    fn segment_test_agrees_with_dense_sampling() {
        let bx = AaBox {
            min: vec![0.3, 0.3],
            max: vec![0.6, 0.5],
        };
        let mut lcg = crate::rng::Lcg(12345);
        let mut next = || lcg.unit();
        for _ in 0..2000 {
            let a = [next(), next()];
            let b = [next(), next()];
            let dense = (0..=4000).any(|k| {
                let t = k as f64 / 4000.0;
                bx.contains(&[a[0] + t * (b[0] - a[0]), a[1] + t * (b[1] - a[1])])
            });
            // Dense sampling can only miss a hit, never invent one.
            if dense {
                assert!(bx.meets_segment(&a, &b));
            }
        }
        assert!(
            bx.meets_segment(&[0.0, 0.3], &[1.0, 0.3]),
            "touching the closed edge"
        );
        assert!(!bx.meets_segment(&[0.0, 0.29], &[1.0, 0.29]));
    }
}
