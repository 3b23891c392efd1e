//! hfguide: harmonic-function path planning over a hierarchical 2^d-tree decomposition of
//! C-space, for haptic guidance of teleoperated assembly tasks (Rosell et al.).
//!
//! The pipeline: a [`scene`] gives a C-space and a [`cspace::ValidityChecker`]; the
//! [`planner`] samples it with the deterministic [`sampling`] sequence into a [`tree`],
//! builds the cell [`graph`], assembles the [`system`] of eq. 4-6, solves the [`harmonic`]
//! functions HF1 and HF2 with `hfguide_solvers`, finds the channel and the [`roadmap`]
//! path; [`output`] writes `plan.json` and [`render`] the picture.
#![warn(missing_docs)]

pub mod bench;
pub mod cli;
pub mod cspace;
pub mod graph;
pub mod guidance;
pub mod harmonic;
pub mod ipc;
pub mod matrix_market;
pub mod ompl;
pub mod output;
pub mod planner;
pub mod render;
pub mod render_workspace;
pub mod rigid;
pub mod roadmap;
pub mod robot;
pub mod sampling;
pub mod scene;
pub mod sim;
pub mod system;
pub mod tree;
pub mod workspace;

pub use hfguide_solvers as solvers;
