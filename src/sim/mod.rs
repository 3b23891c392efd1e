//! The whole teleoperation loop, simulated: a Phantom device, a simulated
//! operator, the Stäubli TX-90 following the commanded tool pose, a delayed channel
//! (optionally passivated with wave variables) and a wrist force sensor fed back to the
//! device — run headless at the 1 kHz servo tick, faster than real time, to measure what
//! the haptic guidance of [`crate::guidance`] buys.
//!
//! - [`device`]: device dynamics (effective mass, friction) and the device libraries'
//!   safety (clamp, ramp-up, impulse and velocity limits, temperature guard).
//! - [`operator`]: a person moving the stylus towards the goal along a noisy plan of their
//!   own, with hesitation and tremor and an arm impedance (styles careful, hurried,
//!   drifting). It never reads the field or the planned path.
//! - [`robot`]: the teleoperation mapping (scale, offset, clutch), the map from a C-space
//!   point to a tool pose, and the TX-90 following it by IK with joint limits.
//! - [`channel`]: delay, jitter and loss; naive position/force or wave variables.
//! - [`sensor`]: contact of the robot's tool or part with the workspace, the wrist force
//!   sensor, and the virtual-reaction model of 6-dof scenes; [`contact`]: parry's contact
//!   query with a reusable workspace (no allocation on overlap).
//! - [`mapping`]: the one device mapping of each scene (point, rigid, joint space at the
//!   tool), shared with `guide`, `haptic` and the C API.
//! - [`run`]: the 1 kHz loop, the trace and the summary; [`plots`]: the PNGs.
//!
//! [`Device`] and [`Operator`] are stepped one tick at a time, allocation-free, so a
//! real-time loop (the haptic process) can drive them directly.

pub mod channel;
pub mod contact;
pub mod device;
pub mod mapping;
pub mod operator;
pub mod plots;
pub mod robot;
pub mod run;
pub mod sensor;

pub use channel::{Channel, ChannelParams, DelayLine, Packet};
pub use device::{Device, DeviceParams, DeviceTick, AXES};
pub use operator::{HandForce, Operator, OperatorParams, Style, STYLE_NAMES};
pub use robot::{Robot, Teleop, ToolMap};
pub use run::{
    plan_field, GuidanceChoice, SimConfig, SimError, SimResult, Summary, TraceRow, FORCE_LIMIT_N,
};
pub use sensor::{Contact, ContactModel, RigidPenetration, RobotPenetration, WristSensor};

/// The servo period (s): 1 kHz.
pub const DT: f64 = 1e-3;

/// Euclidean norm of three entries.
#[inline]
pub(crate) fn norm3(v: &[f64]) -> f64 {
    (v[0] * v[0] + v[1] * v[1] + v[2] * v[2]).sqrt()
}
