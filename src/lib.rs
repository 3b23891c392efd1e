//! hfguide: harmonic-function path planning over a hierarchical 2^d-tree decomposition of
//! C-space, for haptic guidance of teleoperated assembly tasks (Rosell et al.).
//!
//! The pipeline: a [`scene`] file gives a C-space with a [`space::ValidityChecker`]; the
//! [`plan`] module samples it into a 2^d-tree, builds the cell graph, solves the harmonic
//! functions HF1 and HF2 with `hfguide_solvers` and finds the channel and the path;
//! [`report`] writes `plan.json`, the pictures and the benchmarks. The [`field`] module lays
//! a plan out as one flat block that [`ipc`] shares with a haptic process, where
//! [`guidance`] turns it into forces; [`sim`] simulates the device, operator and robot.
//!
//! The haptic side ([`field`]'s view, [`guidance`], [`space`]) depends on nothing of
//! planning, scene parsing or the solvers.
#![warn(missing_docs)]

pub mod cli;
pub mod field;
pub mod guidance;
pub mod ipc;
pub mod plan;
pub mod report;
pub mod rng;
pub mod scene;
pub mod sim;
pub mod space;

pub use hfguide_solvers as solvers;
