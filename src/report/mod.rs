//! What the tool writes for its users: [`plan_json`] (`plan.json`), [`render`] and
//! [`render_workspace`] (`plan.png`), the solver [`bench`](mod@bench) with its [`ompl`] benchmark
//! logs, and the [`matrix_market`] export of the systems; [`output`] writes a command's
//! files together or not at all.

pub mod bench;
pub mod matrix_market;
pub mod ompl;
pub mod output;
pub mod plan_json;
pub mod render;
pub mod render_workspace;
