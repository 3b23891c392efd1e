//! Obstacles given directly in C-space as closed axis-aligned boxes (scene kind `cspace`).

use super::ValidityChecker;

/// A closed axis-aligned box in unit-cube coordinates.
#[derive(Clone, Debug, PartialEq)]
pub struct AaBox {
    /// Lower corner.
    pub min: Vec<f64>,
    /// Upper corner.
    pub max: Vec<f64>,
}

impl AaBox {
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
}

#[cfg(test)]
mod tests {
    use super::*;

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
