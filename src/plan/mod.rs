//! The planner (paper section 3): the deterministic [`sampling`] sequence fills the
//! 2^d-[`tree`], whose leaves form the cell [`graph`]; the [`system`] of eq. 4-6 over it is
//! solved for the [`harmonic`] functions HF1 and HF2; the [`roadmap`] finds the path in the
//! channel; the [`planner`] loop alternates them until the path is found.

pub mod config;
pub mod graph;
pub mod harmonic;
pub mod nearest;
pub mod planner;
pub mod roadmap;
pub mod rows;
pub mod sampling;
pub mod system;
pub mod tree;

pub use config::PlannerConfig;
pub use planner::{Outcome, Plan, Planner};
