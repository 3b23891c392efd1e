//! Safety of the commanded wrench, whatever the guidance computed (DESIGN.md "Haptic
//! guidance"; REFERENCE.md, safety conventions of the device libraries):
//!
//! 1. non-finite input becomes zero (and is counted);
//! 2. force and torque are clamped to the device's maxima;
//! 3. a linear ramp-up from zero over the first `ramp_ticks` ticks;
//! 4. a slew limit: force and torque change by at most `max_step_*` per tick, which also
//!    blends every switch between guidance levels, cells or fields into a short ramp;
//! 5. a final check that the output is finite and within the maxima.
//!
//! Not done (the device side's job): the motor-temperature guard, and the libraries'
//! "engage only after the commanded force has been small" rule (the ramp starts from zero
//! anyway, so the first ticks are gentle).

use super::device::{Device, Wrench};

/// The limits.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct SafetyLimits {
    /// Largest force magnitude (N).
    pub max_force: f64,
    /// Largest torque magnitude (N·m).
    pub max_torque: f64,
    /// Largest change of the force vector per tick (N).
    pub max_step_force: f64,
    /// Largest change of the torque vector per tick (N·m).
    pub max_step_torque: f64,
    /// Ticks of the linear ramp-up at start (0: none).
    pub ramp_ticks: u32,
}

impl SafetyLimits {
    /// The device's limits: its maxima, full force reachable in 50 ticks, a 2 s ramp at the
    /// device's rate.
    pub fn for_device(device: &Device) -> SafetyLimits {
        SafetyLimits {
            max_force: device.max_force,
            max_torque: device.max_torque,
            max_step_force: device.max_force / 50.0,
            max_step_torque: device.max_torque / 50.0,
            ramp_ticks: (2.0 * device.rate_hz) as u32,
        }
    }

    /// The same maxima without ramp or slew limit: for a single probe (`hfguide guide`).
    pub fn clamp_only(self) -> SafetyLimits {
        SafetyLimits {
            max_step_force: f64::INFINITY,
            max_step_torque: f64::INFINITY,
            ramp_ticks: 0,
            ..self
        }
    }
}

/// The limiter's state across ticks.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct Limiter {
    limits: SafetyLimits,
    last: Wrench,
    ticks: u32,
    rejected: u64,
}

fn norm3(v: &[f64]) -> f64 {
    (v[0] * v[0] + v[1] * v[1] + v[2] * v[2]).sqrt()
}

/// Clamps `v` (three entries) to magnitude `max`; a non-finite or negative `max` is 0.
fn clamp3(v: &mut [f64], max: f64) {
    let max = if max.is_finite() || max == f64::INFINITY {
        max.max(0.0)
    } else {
        0.0
    };
    let n = norm3(v);
    if !n.is_finite() {
        v.iter_mut().for_each(|x| *x = 0.0);
    } else if n > max {
        let s = if n > 0.0 { max / n } else { 0.0 };
        v.iter_mut().for_each(|x| *x *= s);
    }
}

impl Limiter {
    /// A limiter at rest (output zero, ramp not started).
    pub fn new(limits: SafetyLimits) -> Limiter {
        Limiter {
            limits,
            last: [0.0; 6],
            ticks: 0,
            rejected: 0,
        }
    }

    /// The limits.
    pub fn limits(&self) -> &SafetyLimits {
        &self.limits
    }

    /// The last output.
    pub fn last(&self) -> &Wrench {
        &self.last
    }

    /// How many ticks had non-finite input.
    pub fn rejected(&self) -> u64 {
        self.rejected
    }

    /// The ramp factor of the next tick, in [0, 1].
    pub fn ramp(&self) -> f64 {
        if self.limits.ramp_ticks == 0 {
            1.0
        } else {
            (self.ticks as f64 / self.limits.ramp_ticks as f64).min(1.0)
        }
    }

    /// Restarts the ramp from the current output (e.g. after the device was re-homed).
    pub fn restart(&mut self) {
        self.ticks = 0;
    }

    /// One tick: the safe wrench for the commanded one.
    pub fn apply(&mut self, commanded: &Wrench) -> Wrench {
        let l = self.limits;
        let mut w = *commanded;
        if w.iter().any(|x| !x.is_finite()) {
            self.rejected += 1;
            w = [0.0; 6];
        }
        clamp3(&mut w[..3], l.max_force);
        clamp3(&mut w[3..], l.max_torque);
        let ramp = self.ramp();
        w.iter_mut().for_each(|x| *x *= ramp);
        self.ticks = self.ticks.saturating_add(1);
        let mut step = [0.0; 6];
        for k in 0..6 {
            step[k] = w[k] - self.last[k];
        }
        clamp3(&mut step[..3], l.max_step_force);
        clamp3(&mut step[3..], l.max_step_torque);
        let mut out = [0.0; 6];
        for k in 0..6 {
            out[k] = self.last[k] + step[k];
        }
        clamp3(&mut out[..3], l.max_force);
        clamp3(&mut out[3..], l.max_torque);
        if out.iter().any(|x| !x.is_finite()) {
            out = [0.0; 6];
        }
        self.last = out;
        out
    }
}
