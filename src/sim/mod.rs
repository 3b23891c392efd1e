//! The whole teleoperation loop, simulated (issue 6): a Phantom device, a simulated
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
//!   sensor, and the virtual-reaction model of 6-dof scenes.
//! - [`run`]: the 1 kHz loop, the trace and the summary; [`plots`]: the PNGs.
//!
//! [`Device`] and [`Operator`] are stepped one tick at a time, allocation-free, so a
//! real-time loop (the haptic process) can drive them directly.

pub mod channel;
pub mod device;
pub mod operator;
pub mod plots;
pub mod robot;
pub mod run;
pub mod sensor;

pub use channel::{Channel, ChannelParams, DelayLine, Packet};
pub use device::{Device, DeviceParams, DeviceTick, AXES};
pub use operator::{HandForce, Operator, OperatorParams, Style, STYLE_NAMES};
pub use robot::{Robot, Teleop, ToolMap};
pub use run::{plan_field, GuidanceChoice, SimConfig, SimError, SimResult, Summary, TraceRow};
pub use sensor::{Contact, ContactModel, RigidPenetration, WristSensor};

/// The servo period (s): 1 kHz.
pub const DT: f64 = 1e-3;

/// A small seeded generator (SplitMix64): deterministic per seed, no allocation.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub struct Rng(u64);

impl Rng {
    /// A generator for `seed` (streams for different seeds are unrelated).
    pub fn new(seed: u64) -> Rng {
        let mut r = Rng(seed ^ 0x9e37_79b9_7f4a_7c15);
        r.next_u64();
        r
    }

    /// The next 64 random bits.
    pub fn next_u64(&mut self) -> u64 {
        self.0 = self.0.wrapping_add(0x9e37_79b9_7f4a_7c15);
        let mut z = self.0;
        z = (z ^ (z >> 30)).wrapping_mul(0xbf58_476d_1ce4_e5b9);
        z = (z ^ (z >> 27)).wrapping_mul(0x94d0_49bb_1331_11eb);
        z ^ (z >> 31)
    }

    /// Uniform in [0, 1).
    pub fn unit(&mut self) -> f64 {
        (self.next_u64() >> 11) as f64 / (1u64 << 53) as f64
    }

    /// Uniform in [lo, hi).
    pub fn range(&mut self, lo: f64, hi: f64) -> f64 {
        lo + (hi - lo) * self.unit()
    }

    /// Standard normal (Box–Muller).
    pub fn normal(&mut self) -> f64 {
        let u1 = self.unit().max(1e-300);
        let u2 = self.unit();
        (-2.0 * u1.ln()).sqrt() * (std::f64::consts::TAU * u2).cos()
    }

    /// A generator derived from this one (for an independent sub-stream).
    pub fn fork(&mut self, salt: u64) -> Rng {
        Rng::new(self.next_u64() ^ salt.wrapping_mul(0xd6e8_feb8_6659_fd93))
    }
}

/// Euclidean norm of three entries.
#[inline]
pub(crate) fn norm3(v: &[f64]) -> f64 {
    (v[0] * v[0] + v[1] * v[1] + v[2] * v[2]).sqrt()
}
