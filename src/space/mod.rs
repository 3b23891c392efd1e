//! Configuration space: the unit cube `[0,1]^d`, and the validity checkers that tell free
//! configurations and free straight-line motions from colliding ones.
//!
//! Every scene kind maps its configurations to the unit cube and provides a
//! [`ValidityChecker`] there; the planner sees nothing else of the scene. The kinds:
//! [`boxes`] (obstacles given in C-space), [`rigid`] (a part in SE(3)) and [`robot`] (a
//! serial robot's joint space), over the 3-d geometry of [`workspace`]. Nothing here
//! depends on planning or on scene files, so the haptic side can use it alone.

pub mod boxes;
pub mod rigid;
pub mod robot;
pub mod workspace;

/// Largest supported C-space dimension.
pub const MAX_DIM: usize = 8;

/// Side length of an m-cell of the unit cube.
pub fn side(level: u8) -> f64 {
    1.0 / (1u64 << level) as f64
}

/// Finest-cell coordinates of a point (clamped into the cube; NaN goes to 0).
#[inline(always)]
pub fn finest_of_point(x: &[f64], max_level: u32, q: &mut [u32; MAX_DIM]) {
    let cells = (1u64 << max_level) as f64;
    let last = ((1u64 << max_level) - 1) as f64;
    for (k, qk) in q.iter_mut().enumerate().take(x.len().min(MAX_DIM)) {
        let c = (x[k] * cells).floor();
        // `max`/`min` map NaN to the other operand.
        *qk = c.max(0.0).min(last) as u32;
    }
}

/// What geometry can say about a whole cell without sampling it.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub enum CellClass {
    /// Every configuration of the cell is free.
    Free,
    /// Every configuration of the cell collides.
    Obstacle,
    /// Geometry cannot tell: the cell needs samples.
    Unknown,
}

/// Tells whether configurations and straight motions between them are collision-free.
/// Coordinates are unit-cube C-space coordinates.
pub trait ValidityChecker: Sync {
    /// C-space dimension.
    fn dimension(&self) -> usize;
    /// Whether configuration `q` is free.
    fn is_free(&self, q: &[f64]) -> bool;
    /// Whether the straight segment from `a` to `b` is free (the local planner).
    fn motion_free(&self, a: &[f64], b: &[f64]) -> bool;
    /// Classifies every configuration of the unit-cube box [lo, hi] at once, when geometry
    /// can certify it; returns the class and the number of geometric queries it made.
    #[allow(unused_variables)]
    fn classify_cell(&self, lo: &[f64], hi: &[f64]) -> (CellClass, u64) {
        (CellClass::Unknown, 0)
    }
}
