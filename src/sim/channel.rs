//! The communication channel between master and slave: delay, jitter and loss, carrying
//! either the naive signals (master position forward, slave force back) or wave variables
//! (Niemeyer & Slotine; REFERENCE.md).
//!
//! Signals are per C-space axis in master units (the device's metres and radians; forces
//! in N and N·m), so power is `F · ẋ` on both sides.
//!
//! **Wave variables** with impedance b: the master sends `u_m = √(2b) ẋ_m − v_m` and
//! feels `F_m = b ẋ_m − √(2b) v_m`; the slave receives `u_s`, moves at
//! `ẋ_s = (√(2b) u_s − F_s)/b` and sends `v_s = u_s − √(2/b) F_s`. Each port's power is
//! exactly `½(|in|² − |out|²)`, so the channel's energy
//! `E = ∫ (F_m·ẋ_m − F_s·ẋ_s) dt` equals the wave energy sent minus the wave energy
//! delivered, in each direction. A constant delay delivers at most what was sent; jitter,
//! loss and the receiver's hold of the last sample could deliver more, so each packet
//! carries the sender's cumulative wave energy and the receiver scales a wave down when
//! delivering it would exceed that budget. Hence the wave energy delivered never exceeds
//! the wave energy sent, for any delay, jitter and loss.
//!
//! **Port passivity.** The wave transform assumes that the master *renders* `F_m` and that
//! the slave *moves* at `ẋ_s`. Neither holds here: the device's safety clamps the force to
//! a few newtons and limits its rate of change, and the TX-90 is held back by its joint
//! speed limits (and the anchor). The gap is energy out of nothing — a termination that
//! is active as far as the waves are concerned: with the feedback clamped, the master
//! reflects every wave instead of absorbing it, and the slave, commanded at 20 m/s away
//! from a wall it cannot leave that fast, sends back the reflection of energy the
//! environment never returned (measured: 39 J "absorbed" at the master against −2.6 J
//! physically, 727 J "returned" by the slave against 0.9 J physically, 50 ms, bend
//! corridor). So each port also keeps a physical budget: the run reports what was really
//! rendered ([`Channel::master_rendered`]) and how the robot really moved
//! ([`Channel::slave_moved`]), and a port never sends more wave energy than it has
//! received plus what it physically took in (master: `½∫u² ≤ ½∫v² + ∫F_rendered·ẋ_m`;
//! slave: `½∫v² ≤ ½∫u² − ∫F_s·ẋ_robot`). With both ports reported, the channel's energy
//! is the physical one, `E = ∫ F_rendered·ẋ_m − ∫ F_s·ẋ_robot ≥ 0` (to one tick): the
//! channel is passive with respect to what really happens at its ends. Without the
//! reports the ideal rendering and motion are assumed.
//!
//! **Naive**: the slave is commanded the delayed master position and the master renders
//! the delayed slave force; `E` is computed the same way and is not bounded below.

use crate::rng::SplitMix;
use crate::space::MAX_DIM;

/// What travels in one packet.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct Packet {
    /// The signal (position, force or wave), per axis.
    pub value: [f64; MAX_DIM],
    /// A second signal (the master position, for the wave channel's drift correction).
    pub aux: [f64; MAX_DIM],
    /// The sender's cumulative wave energy up to and including this packet (J).
    pub energy: f64,
}

impl Packet {
    /// A zero packet.
    pub const ZERO: Packet = Packet {
        value: [0.0; MAX_DIM],
        aux: [0.0; MAX_DIM],
        energy: 0.0,
    };
}

/// A one-way link: each packet arrives `delay ± jitter` ticks later in order (a late packet
/// holds back the ones behind it), or is lost. The receiver holds the newest packet.
/// Fixed capacity, allocated once.
#[derive(Clone, Debug)]
pub struct DelayLine {
    queue: Vec<(u64, Packet)>,
    head: usize,
    len: usize,
    delay: u64,
    jitter: u64,
    loss: f64,
    last_arrival: u64,
    held: Packet,
    rng: SplitMix,
    /// Packets lost so far.
    pub lost: u64,
}

impl DelayLine {
    /// A link with `delay` and `jitter` in ticks and loss probability `loss`, holding
    /// `initial` until the first packet arrives.
    pub fn new(delay: u64, jitter: u64, loss: f64, initial: Packet, seed: u64) -> DelayLine {
        let cap = (delay + jitter + 2) as usize * 2 + 4;
        DelayLine {
            queue: vec![(0, Packet::ZERO); cap],
            head: 0,
            len: 0,
            delay,
            jitter,
            loss: loss.clamp(0.0, 1.0),
            last_arrival: 0,
            held: initial,
            rng: SplitMix::new(seed),
            lost: 0,
        }
    }

    /// Sends a packet at tick `now`.
    pub fn send(&mut self, now: u64, p: Packet) {
        if self.loss > 0.0 && self.rng.unit() < self.loss {
            self.lost += 1;
            return;
        }
        let j = if self.jitter > 0 {
            (self.rng.unit() * (2 * self.jitter + 1) as f64) as u64
        } else {
            self.jitter
        };
        let arrival = (now + self.delay + j).saturating_sub(self.jitter);
        let arrival = arrival.max(self.last_arrival).max(now);
        self.last_arrival = arrival;
        if self.len == self.queue.len() {
            // Full (cannot happen with the capacity chosen): drop the oldest.
            self.head = (self.head + 1) % self.queue.len();
            self.len -= 1;
            self.lost += 1;
        }
        let tail = (self.head + self.len) % self.queue.len();
        self.queue[tail] = (arrival, p);
        self.len += 1;
    }

    /// The newest packet that has arrived by tick `now` (held if none new), and whether a
    /// new one arrived.
    pub fn receive(&mut self, now: u64) -> (Packet, bool) {
        let mut fresh = false;
        while self.len > 0 && self.queue[self.head].0 <= now {
            self.held = self.queue[self.head].1;
            self.head = (self.head + 1) % self.queue.len();
            self.len -= 1;
            fresh = true;
        }
        (self.held, fresh)
    }
}

/// Channel settings.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct ChannelParams {
    /// One-way delay (s).
    pub delay_s: f64,
    /// Jitter, ± (s).
    pub jitter_s: f64,
    /// Packet loss probability.
    pub loss: f64,
    /// Wave variables (true) or the naive channel.
    pub wave: bool,
    /// Wave impedance b (N·s/m in master units).
    pub impedance: f64,
    /// Wave channel: the slave's command is pulled towards the delayed master position at
    /// this rate (1/s) against position drift; 0 keeps the channel strictly passive.
    pub drift_gain: f64,
    /// Wave channel: damping of the slave's matched termination, as a fraction of b
    /// (1: impedance-matched — the slave absorbs an incoming wave instead of reflecting
    /// it; 0: the textbook slave `ẋ_s = (√(2b) u_s − F_s)/b`, which reflects every wave
    /// in free space).
    pub slave_matching: f64,
    /// Servo period (s).
    pub dt: f64,
}

impl Default for ChannelParams {
    fn default() -> Self {
        ChannelParams {
            delay_s: 0.0,
            jitter_s: 0.0,
            loss: 0.0,
            wave: false,
            impedance: 2.0,
            drift_gain: 0.5,
            slave_matching: 1.0,
            dt: super::DT,
        }
    }
}

/// Both ends of the channel, stepped once per tick: [`Channel::master`] then
/// [`Channel::slave`].
#[derive(Clone, Debug)]
pub struct Channel {
    /// Settings.
    pub params: ChannelParams,
    d: usize,
    forward: DelayLine,
    backward: DelayLine,
    sent_forward: f64,
    sent_backward: f64,
    delivered_forward: f64,
    delivered_backward: f64,
    /// Slave command (master units), integrated in wave mode.
    slave_position: [f64; MAX_DIM],
    last_slave_command: [f64; MAX_DIM],
    /// Energy in the channel, ∫ (F_m·ẋ_m − F_s·ẋ_s) dt (J).
    pub energy: f64,
    /// The lowest energy seen (J).
    pub min_energy: f64,
    /// The slave velocity of the last tick (master units).
    pub slave_velocity: [f64; MAX_DIM],
    /// The master's velocity of this tick (for [`Channel::master_rendered`]).
    master_velocity: [f64; MAX_DIM],
    /// The force the master port assumed rendered this tick.
    master_force: [f64; MAX_DIM],
    /// The slave's force of this tick (for [`Channel::slave_moved`]).
    slave_force: [f64; MAX_DIM],
    /// The robot's last reported position (master units).
    slave_actual: [f64; MAX_DIM],
    /// Physical energy into the channel at the master, ∫ F·ẋ_m dt (J).
    pub master_work: f64,
    /// Physical energy out of the channel at the slave, ∫ F_s·ẋ_s dt (J).
    pub slave_work: f64,
}

impl Channel {
    /// A channel over `d` axes, master and slave at `home` (master units), seeded.
    pub fn new(params: ChannelParams, d: usize, home: &[f64], seed: u64) -> Channel {
        let dt = params.dt.max(1e-9);
        let ticks = |s: f64| (s.max(0.0) / dt).round() as u64;
        let mut pos = [0.0; MAX_DIM];
        pos[..d].copy_from_slice(&home[..d]);
        let initial_fwd = if params.wave {
            Packet {
                aux: pos,
                ..Packet::ZERO
            }
        } else {
            Packet {
                value: pos,
                ..Packet::ZERO
            }
        };
        let (delay, jitter) = (ticks(params.delay_s), ticks(params.jitter_s));
        Channel {
            params,
            d,
            forward: DelayLine::new(delay, jitter, params.loss, initial_fwd, seed ^ 0xf0),
            backward: DelayLine::new(delay, jitter, params.loss, Packet::ZERO, seed ^ 0xba),
            sent_forward: 0.0,
            sent_backward: 0.0,
            delivered_forward: 0.0,
            delivered_backward: 0.0,
            slave_position: pos,
            last_slave_command: pos,
            energy: 0.0,
            min_energy: 0.0,
            slave_velocity: [0.0; MAX_DIM],
            master_velocity: [0.0; MAX_DIM],
            master_force: [0.0; MAX_DIM],
            slave_force: [0.0; MAX_DIM],
            slave_actual: pos,
            master_work: 0.0,
            slave_work: 0.0,
        }
    }

    /// Anti-windup of the wave slave: keeps the slave's integrated command within
    /// `max_lead` (master units, per axis) of where the robot actually is, so that a robot
    /// held back (joint speed limits, a stiff contact) does not leave the command running
    /// away. Does nothing for the naive channel (its command is the master position).
    pub fn anchor(&mut self, actual: &[f64], max_lead: f64) {
        if !self.params.wave {
            return;
        }
        for k in 0..self.d.min(actual.len()) {
            let lo = actual[k] - max_lead;
            let hi = actual[k] + max_lead;
            self.slave_position[k] = self.slave_position[k].clamp(lo, hi);
        }
    }

    /// Packets lost (forward, backward).
    pub fn lost(&self) -> (u64, u64) {
        (self.forward.lost, self.backward.lost)
    }

    fn half_sq(v: &[f64]) -> f64 {
        0.5 * v.iter().map(|x| x * x).sum::<f64>()
    }

    /// Scales `w` so that delivering it keeps the delivered energy within `budget`.
    fn limit_wave(w: &mut [f64], delivered: &mut f64, budget: f64, dt: f64) {
        let e = Channel::half_sq(w) * dt;
        let room = (budget - *delivered).max(0.0);
        if e > room {
            let s = if e > 0.0 { (room / e).sqrt() } else { 0.0 };
            w.iter_mut().for_each(|x| *x *= s);
            *delivered += Channel::half_sq(w) * dt;
        } else {
            *delivered += e;
        }
    }

    /// The master end at tick `now`, master at position `x_m` moving at `xd_m`: returns
    /// `F_m`, the force the master exerts into the channel (render `−F_m` on the device).
    pub fn master(&mut self, now: u64, x_m: &[f64], xd_m: &[f64]) -> [f64; MAX_DIM] {
        let d = self.d;
        let dt = self.params.dt;
        let (pkt, _) = self.backward.receive(now);
        let mut f = [0.0; MAX_DIM];
        if self.params.wave {
            let b = self.params.impedance;
            let r = (2.0 * b).sqrt();
            let mut v = [0.0; MAX_DIM];
            v[..d].copy_from_slice(&pkt.value[..d]);
            Channel::limit_wave(&mut v[..d], &mut self.delivered_backward, pkt.energy, dt);
            let mut u = Packet::ZERO;
            for k in 0..d {
                f[k] = b * xd_m[k] - r * v[k];
                u.value[k] = r * xd_m[k] - v[k];
                u.aux[k] = x_m[k];
            }
            // Port budget: what came in as waves plus the physical work taken in (this
            // tick's assumed ideal; corrected by `master_rendered`).
            let work: f64 = (0..d).map(|k| f[k] * xd_m[k]).sum::<f64>() * dt;
            let budget = self.delivered_backward + self.master_work + work;
            Channel::limit_wave(&mut u.value[..d], &mut self.sent_forward, budget, dt);
            u.energy = self.sent_forward;
            self.forward.send(now, u);
        } else {
            f[..d].copy_from_slice(&pkt.value[..d]);
            let mut p = Packet::ZERO;
            p.value[..d].copy_from_slice(&x_m[..d]);
            self.forward.send(now, p);
        }
        let power: f64 = (0..d).map(|k| f[k] * xd_m[k]).sum();
        self.master_work += power * dt;
        self.energy += power * dt;
        self.master_velocity[..d].copy_from_slice(&xd_m[..d]);
        self.master_force = f;
        f
    }

    /// Reports the force the master actually exerted on the channel this tick (the
    /// negative of the feedback the device really rendered, after its safety), when it
    /// differs from the `F_m` that [`Channel::master`] returned: the port's work and the
    /// channel's energy are corrected to the physical ones, and the budget of the master's
    /// next waves with them.
    pub fn master_rendered(&mut self, f: &[f64]) {
        let d = self.d.min(f.len());
        let dw: f64 = (0..d)
            .map(|k| (f[k] - self.master_force[k]) * self.master_velocity[k])
            .sum::<f64>()
            * self.params.dt;
        self.master_work += dw;
        self.energy += dw;
        self.master_force[..d].copy_from_slice(&f[..d]);
        self.min_energy = self.min_energy.min(self.energy);
    }

    /// Reports where the robot actually is after this tick (master units), when it does
    /// not follow the command exactly: the slave's work is taken at the robot's real
    /// velocity, and the budget of the slave's next waves with it.
    pub fn slave_moved(&mut self, actual: &[f64]) {
        let d = self.d.min(actual.len());
        let dt = self.params.dt;
        let mut dw = 0.0;
        for k in 0..d {
            let real = (actual[k] - self.slave_actual[k]) / dt;
            dw += self.slave_force[k] * (real - self.slave_velocity[k]) * dt;
            self.slave_actual[k] = actual[k];
        }
        self.slave_work += dw;
        self.energy -= dw;
        self.min_energy = self.min_energy.min(self.energy);
    }

    /// The slave end at tick `now` with `f_s`, the force the slave exerts on its
    /// environment (master units): returns the slave's commanded position (master units).
    pub fn slave(&mut self, now: u64, f_s: &[f64]) -> [f64; MAX_DIM] {
        let d = self.d;
        let dt = self.params.dt;
        let (pkt, _) = self.forward.receive(now);
        let mut xd = [0.0; MAX_DIM];
        if self.params.wave {
            let b = self.params.impedance;
            let r = (2.0 * b).sqrt();
            let mut u = [0.0; MAX_DIM];
            u[..d].copy_from_slice(&pkt.value[..d]);
            Channel::limit_wave(&mut u[..d], &mut self.delivered_forward, pkt.energy, dt);
            // The slave port's force is the environment's plus a matching damper
            // `b_s ẋ_s`: `ẋ_s = (√(2b) u_s − F_s)/(b + b_s)`,
            // `v_s = u_s − √(2/b) (F_s + b_s ẋ_s)`; with `b_s = b` a free slave reflects
            // nothing (v_s = 0) and follows ẋ_m delayed exactly.
            let bs = self.params.slave_matching.max(0.0) * b;
            let mut v = Packet::ZERO;
            for k in 0..d {
                xd[k] = (r * u[k] - f_s[k]) / (b + bs);
                v.value[k] = u[k] - (2.0 / b).sqrt() * (f_s[k] + bs * xd[k]);
            }
            // Port budget: the waves received less the physical work done and the
            // damper's dissipation (this tick's assumed at the commanded velocity;
            // corrected by `slave_moved`).
            let work: f64 = (0..d).map(|k| (f_s[k] + bs * xd[k]) * xd[k]).sum::<f64>() * dt;
            let budget = self.delivered_forward - self.slave_work - work;
            Channel::limit_wave(&mut v.value[..d], &mut self.sent_backward, budget, dt);
            v.energy = self.sent_backward;
            self.backward.send(now, v);
            // The drift correction moves the slave outside the wave transform: only while
            // the port has energy to spare.
            let spare = budget - self.sent_backward > 0.0;
            let g = if spare { self.params.drift_gain } else { 0.0 };
            for k in 0..d {
                self.slave_position[k] += dt * (xd[k] + g * (pkt.aux[k] - self.slave_position[k]));
            }
        } else {
            self.slave_position[..d].copy_from_slice(&pkt.value[..d]);
            for k in 0..d {
                xd[k] = (self.slave_position[k] - self.last_slave_command[k]) / dt;
            }
            let mut p = Packet::ZERO;
            p.value[..d].copy_from_slice(&f_s[..d]);
            self.backward.send(now, p);
        }
        self.last_slave_command = self.slave_position;
        self.slave_velocity = xd;
        let bs = if self.params.wave {
            self.params.slave_matching.max(0.0) * self.params.impedance
        } else {
            0.0
        };
        let power: f64 = (0..d).map(|k| (f_s[k] + bs * xd[k]) * xd[k]).sum();
        self.slave_work += power * dt;
        self.slave_force[..d].copy_from_slice(&f_s[..d]);
        self.energy -= power * dt;
        self.min_energy = self.min_energy.min(self.energy);
        self.slave_position
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn delay_line_delays_in_order() {
        let mut l = DelayLine::new(5, 2, 0.0, Packet::ZERO, 3);
        let mut last = -1.0;
        for t in 0..200u64 {
            let mut p = Packet::ZERO;
            p.value[0] = t as f64;
            l.send(t, p);
            let (r, _) = l.receive(t);
            assert!(r.value[0] >= last);
            if t >= 8 {
                assert!(r.value[0] >= (t - 7) as f64 && r.value[0] <= (t - 3) as f64);
            }
            last = r.value[0];
        }
    }
}
