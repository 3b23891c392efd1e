//! The simulated Phantom: stylus dynamics and the safety behaviour of the device
//! libraries.
//!
//! The stylus has six sensed axes: translation x, y, z (m) and gimbal rotation about x, y,
//! z (rad); force is rendered on the translations, torque only by a 6-DOF preset. Each
//! translation obeys `(m + m_hand) a = F_hand + F_out − b v − F_c tanh(v / v_c)`: the
//! device's effective mass and friction (viscous and Coulomb, smoothed) driven by the
//! operator's hand and the output force; rotations likewise with an inertia. The tip
//! stays inside the workspace ball (a hard stop: the outward velocity is removed), the
//! gimbal within ±[`DeviceParams::gimbal_limit`].
//!
//! [`Device::safe_output`] is the device side's safety, applied to whatever the
//! application commands (guidance plus bilateral feedback), in this order:
//! 1. non-finite commands become zero (and are counted);
//! 2. force and torque are clamped to the current maximum — the peak force, shrunk
//!    towards the continuous force by the motor-temperature guard when the windings are
//!    "hot" (a heat integral of |F|² above the continuous force);
//! 3. forces engage only after the command has been small for a few ticks, then ramp up
//!    linearly;
//! 4. above the velocity limit the output is cut (the libraries' velocity error) and the
//!    ramp restarts;
//! 5. an impulse limit: the output changes by at most `max_step_force` per tick;
//! 6. a final clamp and finiteness check: the output never exceeds the device's maximum.
//!
//! Everything is fixed-size: [`Device::step`] never allocates.

use super::norm3;
use crate::guidance::{Device as Preset, Wrench};

/// Number of sensed stylus axes.
pub const AXES: usize = 6;

/// Dynamics and safety settings of one device.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct DeviceParams {
    /// Effective mass at the tip (kg).
    pub mass: f64,
    /// Effective gimbal inertia (kg·m²).
    pub inertia: f64,
    /// Viscous friction (N·s/m).
    pub viscous: f64,
    /// Coulomb friction (N).
    pub coulomb: f64,
    /// Rotational viscous friction (N·m·s/rad).
    pub rot_viscous: f64,
    /// Rotational Coulomb friction (N·m).
    pub rot_coulomb: f64,
    /// Velocity below which Coulomb friction is smoothed (m/s).
    pub stiction_velocity: f64,
    /// Gimbal range, ± (rad).
    pub gimbal_limit: f64,
    /// Above this tip speed forces are cut (m/s).
    pub velocity_limit: f64,
    /// Largest change of the output force per tick (N).
    pub max_step_force: f64,
    /// Largest change of the output torque per tick (N·m).
    pub max_step_torque: f64,
    /// Ramp-up duration once engaged (ticks).
    pub ramp_ticks: u32,
    /// Ticks the command must stay small before forces engage.
    pub engage_ticks: u32,
    /// "Small" for engaging: this fraction of the maximum force.
    pub engage_fraction: f64,
    /// Seconds at peak force until the temperature guard starts shrinking the clamp.
    pub thermal_time_s: f64,
}

impl DeviceParams {
    /// Settings for a preset: tip masses and friction of the Phantom class (Omni about
    /// 45 g and 0.04 N, the larger arms about 75 g), a 1 m/s velocity limit, a 1 s ramp,
    /// full force reachable in 20 ticks, and 10 s at peak force before the guard acts.
    pub fn for_preset(p: &Preset) -> DeviceParams {
        let (mass, coulomb) = match p.name {
            "omni" => (0.045, 0.04),
            "desktop" => (0.075, 0.06),
            _ => (0.075, 0.04),
        };
        DeviceParams {
            mass,
            inertia: 2e-5,
            viscous: 0.02,
            coulomb,
            rot_viscous: 1e-4,
            rot_coulomb: 2e-4,
            stiction_velocity: 0.005,
            gimbal_limit: 1.2,
            velocity_limit: 1.0,
            max_step_force: p.max_force / 20.0,
            max_step_torque: p.max_torque / 20.0,
            ramp_ticks: p.rate_hz as u32,
            engage_ticks: 10,
            engage_fraction: 0.1,
            thermal_time_s: 10.0,
        }
    }
}

/// What one tick of safety did.
#[derive(Clone, Copy, Debug, Default, PartialEq)]
pub struct DeviceTick {
    /// The wrench actually output: force (N) then torque (N·m).
    pub output: Wrench,
    /// The force clamp in effect this tick (N).
    pub force_limit: f64,
    /// The command was larger than the clamp.
    pub clamped: bool,
    /// The velocity limit cut the output.
    pub velocity_cut: bool,
    /// Forces have engaged (past the engage rule).
    pub engaged: bool,
}

/// Counters over a run.
#[derive(Clone, Copy, Debug, Default, PartialEq)]
pub struct DeviceStats {
    /// Ticks with a non-finite command.
    pub rejected: u64,
    /// Ticks the command was clamped.
    pub clamped: u64,
    /// Ticks the velocity limit cut the output.
    pub velocity_cuts: u64,
    /// Ticks the tip was held at the workspace limit.
    pub at_workspace_limit: u64,
    /// Largest output force magnitude (N).
    pub max_force: f64,
}

/// A simulated device: stylus state plus the safety state. Step it once per tick with
/// [`Device::step`] (or [`Device::safe_output`] then [`Device::integrate`]).
#[derive(Clone, Debug, PartialEq)]
pub struct Device {
    /// The preset's limits.
    pub preset: Preset,
    /// Dynamics and safety settings.
    pub params: DeviceParams,
    /// Stylus position: x, y, z (m), then rotations (rad).
    pub position: [f64; AXES],
    /// Stylus velocity.
    pub velocity: [f64; AXES],
    /// Counters.
    pub stats: DeviceStats,
    last: Wrench,
    engaged: bool,
    quiet: u32,
    ramp: u32,
    heat: f64,
}

fn clamp3(v: &mut [f64], max: f64) -> bool {
    let n = norm3(v);
    if !n.is_finite() {
        v.iter_mut().for_each(|x| *x = 0.0);
        return true;
    }
    if n > max {
        let s = if n > 0.0 { max.max(0.0) / n } else { 0.0 };
        v.iter_mut().for_each(|x| *x *= s);
        return true;
    }
    false
}

impl Device {
    /// A device at rest at `home` (stylus coordinates), forces not engaged.
    pub fn new(preset: Preset, params: DeviceParams, home: &[f64; AXES]) -> Device {
        let mut d = Device {
            preset,
            params,
            position: *home,
            velocity: [0.0; AXES],
            stats: DeviceStats::default(),
            last: [0.0; 6],
            engaged: false,
            quiet: 0,
            ramp: 0,
            heat: 0.0,
        };
        d.enforce_limits();
        d
    }

    /// The last output wrench.
    pub fn output(&self) -> &Wrench {
        &self.last
    }

    /// The force clamp now: the peak force, shrinking linearly to the continuous force as
    /// the heat integral goes from 1 to 2.
    pub fn force_limit(&self) -> f64 {
        let p = &self.preset;
        let hot = (self.heat - 1.0).clamp(0.0, 1.0);
        p.max_force - (p.max_force - p.continuous_force) * hot
    }

    /// Safety on a commanded wrench: the wrench to output this tick (never above the
    /// device's maximum, always finite). Updates the safety state; call once per tick.
    pub fn safe_output(&mut self, commanded: &Wrench, dt: f64) -> DeviceTick {
        let p = self.params;
        let limit = self.force_limit();
        let mut w = *commanded;
        if w.iter().any(|x| !x.is_finite()) {
            self.stats.rejected += 1;
            w = [0.0; 6];
        }
        let mut clamped = clamp3(&mut w[..3], limit);
        clamped |= clamp3(&mut w[3..], self.preset.max_torque);
        if clamped {
            self.stats.clamped += 1;
        }
        // Engage rule and ramp.
        if !self.engaged {
            if norm3(&w[..3]) <= p.engage_fraction * self.preset.max_force {
                self.quiet += 1;
            } else {
                self.quiet = 0;
            }
            if self.quiet >= p.engage_ticks {
                self.engaged = true;
                self.ramp = 0;
            }
        }
        let ramp = if !self.engaged {
            0.0
        } else if p.ramp_ticks == 0 {
            1.0
        } else {
            (self.ramp as f64 / p.ramp_ticks as f64).min(1.0)
        };
        if self.engaged {
            self.ramp = self.ramp.saturating_add(1);
        }
        w.iter_mut().for_each(|x| *x *= ramp);
        // Velocity limit: cut and start over.
        let velocity_cut = norm3(&self.velocity[..3]) > p.velocity_limit;
        if velocity_cut {
            self.stats.velocity_cuts += 1;
            w = [0.0; 6];
            self.engaged = false;
            self.quiet = 0;
        }
        // Impulse limit.
        let mut step = [0.0; 6];
        for k in 0..6 {
            step[k] = w[k] - self.last[k];
        }
        clamp3(&mut step[..3], p.max_step_force);
        clamp3(&mut step[3..], p.max_step_torque);
        let mut out = [0.0; 6];
        for k in 0..6 {
            out[k] = self.last[k] + step[k];
        }
        clamp3(&mut out[..3], limit);
        clamp3(&mut out[3..], self.preset.max_torque);
        if out.iter().any(|x| !x.is_finite()) {
            out = [0.0; 6];
        }
        // Temperature guard: heat grows with |F|² above the continuous force.
        let (fmax, fc) = (self.preset.max_force, self.preset.continuous_force);
        let f2 = norm3(&out[..3]).powi(2);
        let span = (fmax * fmax - fc * fc).max(1e-12) * p.thermal_time_s.max(1e-9);
        if dt.is_finite() && dt > 0.0 {
            self.heat = (self.heat + dt * (f2 - fc * fc) / span).clamp(0.0, 2.0);
        }
        self.last = out;
        let f = norm3(&out[..3]);
        if f > self.stats.max_force {
            self.stats.max_force = f;
        }
        DeviceTick {
            output: out,
            force_limit: limit,
            clamped,
            velocity_cut,
            engaged: self.engaged,
        }
    }

    /// Advances the stylus by `dt` under the hand wrench `hand` (a hand of mass
    /// `hand_mass` and inertia `hand_inertia` holding it) and the output `out`.
    pub fn integrate(
        &mut self,
        hand: &Wrench,
        hand_mass: f64,
        hand_inertia: f64,
        out: &Wrench,
        dt: f64,
    ) {
        let p = self.params;
        if !(dt.is_finite() && dt > 0.0) {
            return;
        }
        let m = p.mass + hand_mass.max(0.0);
        let inertia = p.inertia + hand_inertia.max(0.0);
        for k in 0..AXES {
            let (mass, b, c) = if k < 3 {
                (m, p.viscous, p.coulomb)
            } else {
                (inertia, p.rot_viscous, p.rot_coulomb)
            };
            let v = self.velocity[k];
            let h = if hand[k].is_finite() { hand[k] } else { 0.0 };
            let f = h + out[k] - b * v - c * (v / p.stiction_velocity).tanh();
            // Semi-implicit Euler, with the viscous term implicit for robustness.
            let v_new = (v + dt * (f + b * v) / mass) / (1.0 + dt * b / mass);
            self.velocity[k] = if v_new.is_finite() { v_new } else { 0.0 };
            self.position[k] += dt * self.velocity[k];
        }
        self.enforce_limits();
    }

    /// One tick: safety on `commanded`, then the dynamics under `hand` and the output.
    pub fn step(
        &mut self,
        commanded: &Wrench,
        hand: &Wrench,
        hand_mass: f64,
        hand_inertia: f64,
        dt: f64,
    ) -> DeviceTick {
        let tick = self.safe_output(commanded, dt);
        self.integrate(hand, hand_mass, hand_inertia, &tick.output, dt);
        tick
    }

    fn enforce_limits(&mut self) {
        let r = self.preset.workspace_radius;
        let n = norm3(&self.position[..3]);
        if !n.is_finite() {
            self.position = [0.0; AXES];
            self.velocity = [0.0; AXES];
            return;
        }
        if n > r {
            self.stats.at_workspace_limit += 1;
            let s = r / n;
            let mut radial = 0.0;
            for k in 0..3 {
                self.position[k] *= s;
                radial += self.velocity[k] * self.position[k] / r;
            }
            if radial > 0.0 {
                for k in 0..3 {
                    self.velocity[k] -= radial * self.position[k] / r;
                }
            }
        }
        let g = self.params.gimbal_limit;
        for k in 3..AXES {
            if !self.position[k].is_finite() {
                self.position[k] = 0.0;
                self.velocity[k] = 0.0;
            }
            if self.position[k].abs() > g {
                self.position[k] = self.position[k].clamp(-g, g);
                if self.velocity[k] * self.position[k] > 0.0 {
                    self.velocity[k] = 0.0;
                }
            }
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::rng::SplitMix;

    #[test]
    fn output_never_exceeds_the_maximum_whatever_the_command() {
        for preset in [Preset::omni(), Preset::desktop(), Preset::premium()] {
            let params = DeviceParams::for_preset(&preset);
            let mut dev = Device::new(preset.clone(), params, &[0.0; AXES]);
            let mut rng = SplitMix::new(5);
            for i in 0..20_000 {
                let mut w = [0.0; 6];
                for x in &mut w {
                    *x = rng.normal() * 10f64.powf(rng.range(-2.0, 3.0));
                }
                if i % 97 == 0 {
                    w[i % 6] = f64::NAN;
                }
                if i % 89 == 0 {
                    w[0] = f64::INFINITY;
                }
                let hand = [rng.normal(), rng.normal(), rng.normal(), 0.0, 0.0, 0.0];
                let t = dev.step(&w, &hand, 0.3, 1e-4, 1e-3);
                assert!(t.output.iter().all(|x| x.is_finite()));
                assert!(norm3(&t.output[..3]) <= preset.max_force + 1e-12);
                assert!(norm3(&t.output[3..]) <= preset.max_torque + 1e-12);
                assert!(norm3(&dev.position[..3]) <= preset.workspace_radius + 1e-12);
            }
        }
    }

    #[test]
    fn forces_ramp_up_after_engaging() {
        let preset = Preset::omni();
        let params = DeviceParams::for_preset(&preset);
        let mut dev = Device::new(preset, params, &[0.0; AXES]);
        let w = [2.0, 0.0, 0.0, 0.0, 0.0, 0.0];
        // A large command at start does not engage.
        for _ in 0..50 {
            assert_eq!(dev.safe_output(&w, 1e-3).output[0], 0.0);
        }
        for _ in 0..20 {
            dev.safe_output(&[0.0; 6], 1e-3);
        }
        let mut last = 0.0;
        for _ in 0..500 {
            let f = dev.safe_output(&w, 1e-3).output[0];
            assert!(f >= last - 1e-15 && f - last <= params.max_step_force + 1e-12);
            last = f;
        }
        assert!(last > 0.5 && last < 2.0, "{last}");
    }
}
