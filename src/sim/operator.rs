//! The simulated operator: a person holding the stylus and moving it towards the goal.
//!
//! The operator knows where the task starts and ends (they see the scene) and nothing of
//! the harmonic field or the planned path. Before moving they make a plan of their own:
//! the straight line from start to goal through a few via points, each displaced by a
//! random error (their misjudgement of the scene); for a rigid part the last via point
//! is an approach pose, aligned with the goal and backed off along the insertion axis
//! ([`APPROACH`]), passed only when near. While moving:
//!
//! - **intent**: a desired velocity towards the next via point, building up with a time
//!   constant, slowing down to a proportional approach near the goal; a via point is
//!   passed when it is near, when the operator has progressed beyond it along the task, or
//!   given up after [`STALL_S`] without getting closer (it lay in an obstacle);
//! - **drift** (style `drifting`): a slowly wandering bias of the heading (an
//!   Ornstein–Uhlenbeck process);
//! - **hesitation**: pauses of random length at random times (Poisson), intent dropping to
//!   zero;
//! - **tremor**: physiological tremor near 9 Hz plus small noise, on the hand's reference;
//! - **arm impedance**: the hand pulls the stylus with `F = K (r − x) + B (v_d − v)`
//!   towards a reference r that moves with the intent and relaxes to where the stylus
//!   actually is, `ṙ = v_d + (x − r)/τ`: a force on the stylus deflects the hand (a
//!   steady force F changes the velocity by F / (K τ + B)) and the operator follows where
//!   it was led instead of fighting it.
//!
//! Axes are the stylus axes of [`super::device`], C-space axis k on stylus axis k, through
//! the device mapping: the operator plans in the unit cube and acts in metres and
//! radians. [`Operator::step`] is fixed-size and never allocates.

use super::device::AXES;
use crate::guidance::Mapping;
use crate::rng::SplitMix;
use crate::space::MAX_DIM;

/// Names accepted by [`Style::by_name`].
pub const STYLE_NAMES: &[&str] = &["careful", "hurried", "drifting"];

/// Seconds without progress after which the operator gives a via point up.
pub const STALL_S: f64 = 1.5;

/// Via points of the operator's plan, the goal included (at most).
pub const MAX_VIA: usize = 8;

/// Rigid-part tasks (some C-space axis a rotation): the operator first brings the part
/// to an approach pose — the goal's orientation, the goal's position backed off along the
/// task's dominant translation axis (the insertion axis) by this fraction of the start's
/// offset — and only then moves in. Nobody pushes a tilted peg diagonally into a hole
/// with 1 mm clearance; on a device that renders torque (Premium) the straight line jams
/// the peg on the hole's edge for good (the contact torque holds the gimbal), while a
/// 3-DOF device lets the hand turn the part through the edge unopposed.
pub const APPROACH: f64 = 0.2;

/// How the operator moves.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub enum Style {
    /// Slow, compliant, hesitates often, little tremor.
    Careful,
    /// Fast, stiff arm, little hesitation, more tremor, sloppier plan.
    Hurried,
    /// Moderate speed, loose arm, a heading that wanders.
    Drifting,
}

impl Style {
    /// The style called `name` (see [`STYLE_NAMES`]).
    pub fn by_name(name: &str) -> Option<Style> {
        match name {
            "careful" => Some(Style::Careful),
            "hurried" => Some(Style::Hurried),
            "drifting" => Some(Style::Drifting),
            _ => None,
        }
    }

    /// The style's name.
    pub fn name(self) -> &'static str {
        match self {
            Style::Careful => "careful",
            Style::Hurried => "hurried",
            Style::Drifting => "drifting",
        }
    }
}

/// The operator's parameters (see [`OperatorParams::for_style`]).
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct OperatorParams {
    /// Cruising speed, C-space units per second.
    pub speed: f64,
    /// Time constant of building up speed (s).
    pub accel_tau: f64,
    /// Within this C-space distance of the goal the approach becomes proportional.
    pub slow_radius: f64,
    /// Arm stiffness on translations (N/m).
    pub stiffness: f64,
    /// Arm damping on translations (N·s/m).
    pub damping: f64,
    /// Arm stiffness on rotations (N·m/rad).
    pub rot_stiffness: f64,
    /// Arm damping on rotations (N·m·s/rad).
    pub rot_damping: f64,
    /// Relaxation of the hand's reference to the stylus (s).
    pub adapt_tau: f64,
    /// Hand mass coupled to the stylus (kg).
    pub hand_mass: f64,
    /// Hand inertia coupled to the gimbal (kg·m²).
    pub hand_inertia: f64,
    /// Largest hand force (N).
    pub max_force: f64,
    /// Largest hand torque (N·m).
    pub max_torque: f64,
    /// Tremor amplitude on translations (m).
    pub tremor: f64,
    /// Tremor amplitude on rotations (rad).
    pub rot_tremor: f64,
    /// Tremor frequency (Hz).
    pub tremor_hz: f64,
    /// Pauses per second of moving.
    pub hesitation_rate: f64,
    /// Pause length range (s).
    pub hesitation_s: (f64, f64),
    /// Standard deviation of the via-point error (C-space units).
    pub plan_noise: f64,
    /// Number of intermediate via points.
    pub via_points: usize,
    /// Heading drift amplitude (fraction of the speed).
    pub drift: f64,
    /// Heading drift correlation time (s).
    pub drift_tau: f64,
}

impl OperatorParams {
    /// The parameters of a style.
    pub fn for_style(style: Style) -> OperatorParams {
        let base = OperatorParams {
            speed: 0.08,
            accel_tau: 0.3,
            slow_radius: 0.08,
            stiffness: 150.0,
            damping: 3.0,
            rot_stiffness: 0.3,
            rot_damping: 0.01,
            adapt_tau: 0.2,
            hand_mass: 0.3,
            hand_inertia: 2e-4,
            max_force: 8.0,
            max_torque: 0.3,
            tremor: 2e-4,
            rot_tremor: 2e-3,
            tremor_hz: 9.0,
            hesitation_rate: 0.3,
            hesitation_s: (0.2, 0.7),
            plan_noise: 0.03,
            via_points: 3,
            drift: 0.0,
            drift_tau: 1.5,
        };
        match style {
            Style::Careful => base,
            Style::Hurried => OperatorParams {
                speed: 0.2,
                accel_tau: 0.15,
                stiffness: 250.0,
                damping: 4.0,
                rot_stiffness: 0.5,
                tremor: 5e-4,
                rot_tremor: 4e-3,
                hesitation_rate: 0.05,
                hesitation_s: (0.1, 0.3),
                plan_noise: 0.06,
                ..base
            },
            Style::Drifting => OperatorParams {
                speed: 0.1,
                stiffness: 100.0,
                damping: 2.5,
                rot_stiffness: 0.2,
                tremor: 3e-4,
                hesitation_rate: 0.15,
                plan_noise: 0.05,
                drift: 0.7,
                ..base
            },
        }
    }
}

/// The hand's action on the stylus this tick.
#[derive(Clone, Copy, Debug, Default, PartialEq)]
pub struct HandForce {
    /// Force (N) on x, y, z, then torque (N·m).
    pub wrench: [f64; AXES],
    /// Hand mass coupled to the stylus (kg).
    pub mass: f64,
    /// Hand inertia coupled to the gimbal (kg·m²).
    pub inertia: f64,
    /// Whether the operator is pausing.
    pub hesitating: bool,
}

/// A simulated operator (see the module docs).
#[derive(Clone, Debug)]
pub struct Operator {
    /// Parameters.
    pub params: OperatorParams,
    /// The style.
    pub style: Style,
    d: usize,
    scale: [f64; MAX_DIM],
    offset: [f64; MAX_DIM],
    rotation: [bool; MAX_DIM],
    start: [f64; MAX_DIM],
    goal: [f64; MAX_DIM],
    via: [[f64; MAX_DIM]; MAX_VIA],
    via_count: usize,
    /// Index of the approach via point (passed only when near), or `MAX_VIA`.
    approach: usize,
    next: usize,
    reference: [f64; AXES],
    drift: [f64; MAX_DIM],
    tremor_phase: [f64; AXES],
    intent: f64,
    pause_left: f64,
    time: f64,
    best: f64,
    stalled: f64,
    rng: SplitMix,
}

impl Operator {
    /// An operator of `style` for the task `start` → `goal` (unit-cube points of the
    /// mapping's dimension), acting through `mapping`, seeded by `seed`; `rotation[k]`
    /// says that C-space axis k is a stylus rotation (else a translation).
    pub fn new(
        style: Style,
        params: OperatorParams,
        mapping: &Mapping,
        rotation: &[bool],
        start: &[f64],
        goal: &[f64],
        seed: u64,
    ) -> Operator {
        let d = mapping
            .dimension()
            .min(AXES)
            .min(start.len())
            .min(goal.len());
        let mut rng = SplitMix::new(seed ^ 0x6f70_6572_6174_6f72);
        let mut op = Operator {
            params,
            style,
            d,
            scale: mapping.scale,
            offset: mapping.offset,
            rotation: [false; MAX_DIM],
            start: [0.0; MAX_DIM],
            goal: [0.0; MAX_DIM],
            via: [[0.0; MAX_DIM]; MAX_VIA],
            via_count: 0,
            approach: MAX_VIA,
            next: 0,
            reference: [0.0; AXES],
            drift: [0.0; MAX_DIM],
            tremor_phase: [0.0; AXES],
            intent: 0.0,
            pause_left: 0.0,
            time: 0.0,
            best: f64::INFINITY,
            stalled: 0.0,
            rng: SplitMix::new(0),
        };
        for k in 0..d {
            op.start[k] = start[k];
            op.goal[k] = goal[k];
            op.rotation[k] = rotation.get(k).copied().unwrap_or(false);
        }
        // Rigid part: an approach pose before the goal (see [`APPROACH`]).
        let rigid = op.rotation[..d].iter().any(|&r| r);
        let mut end = op.goal;
        if rigid {
            let axis = (0..d).filter(|&k| !op.rotation[k]).max_by(|&a, &b| {
                let (ea, eb) = ((start[a] - goal[a]).abs(), (start[b] - goal[b]).abs());
                ea.total_cmp(&eb)
            });
            if let Some(a) = axis {
                end[a] = goal[a] + APPROACH * (start[a] - goal[a]);
            }
        }
        let n = params.via_points.min(MAX_VIA - 2);
        for i in 0..n {
            let t = (i + 1) as f64 / (n + 1) as f64;
            for k in 0..d {
                let v = start[k] + t * (end[k] - start[k]) + params.plan_noise * rng.normal();
                op.via[i][k] = v.clamp(0.0, 1.0);
            }
        }
        let mut n = n;
        if rigid {
            // The approach pose is judged more closely (the part is near and in view).
            for k in 0..d {
                op.via[n][k] = (end[k] + 0.3 * params.plan_noise * rng.normal()).clamp(0.0, 1.0);
            }
            op.approach = n;
            n += 1;
        }
        op.via[n] = op.goal;
        op.via_count = n + 1;
        for p in &mut op.tremor_phase {
            *p = rng.range(0.0, std::f64::consts::TAU);
        }
        op.rng = rng.fork(1);
        for k in 0..d {
            op.reference[k] = op.to_stylus(k, start[k]);
        }
        op
    }

    fn to_stylus(&self, k: usize, q: f64) -> f64 {
        self.offset[k] + self.scale[k] * (q - 0.5)
    }

    fn to_cspace(&self, k: usize, x: f64) -> f64 {
        0.5 + (x - self.offset[k]) / self.scale[k]
    }

    /// The via point the operator is heading for (C-space), and its index.
    pub fn target(&self) -> (usize, &[f64]) {
        (self.next, &self.via[self.next][..self.d])
    }

    /// The operator's plan: via points then the goal.
    pub fn plan(&self) -> impl Iterator<Item = &[f64]> + '_ {
        self.via[..self.via_count].iter().map(move |v| &v[..self.d])
    }

    /// Progress of C-space point `q` along the task, 0 at the start, 1 at the goal.
    fn progress(&self, q: &[f64]) -> f64 {
        let (mut num, mut den) = (0.0, 0.0);
        for k in 0..self.d {
            let e = self.goal[k] - self.start[k];
            num += (q[k] - self.start[k]) * e;
            den += e * e;
        }
        if den > 0.0 {
            num / den
        } else {
            1.0
        }
    }

    /// One tick: the hand's wrench on the stylus at `position` / `velocity` (stylus
    /// coordinates, [`AXES`] entries).
    pub fn step(&mut self, position: &[f64; AXES], velocity: &[f64; AXES], dt: f64) -> HandForce {
        let p = self.params;
        let d = self.d;
        self.time += dt;
        let mut q = [0.0; MAX_DIM];
        for k in 0..d {
            q[k] = self.to_cspace(k, position[k]);
        }
        // Pass via points.
        while self.next + 1 < self.via_count {
            let v = self.via[self.next];
            let dist = dist(&q[..d], &v[..d]);
            let near = dist < 0.5 * p.slow_radius;
            let passed = near
                || (self.next != self.approach && self.progress(&q[..d]) >= self.progress(&v[..d]));
            // Stuck (no progress towards it for a while): give the via point up.
            if passed || self.stalled > STALL_S {
                self.next += 1;
                self.best = f64::INFINITY;
                self.stalled = 0.0;
            } else {
                break;
            }
        }
        // Hesitation.
        let hesitating = self.pause_left > 0.0;
        if hesitating {
            self.pause_left -= dt;
        } else if self.rng.unit() < p.hesitation_rate * dt {
            self.pause_left = self.rng.range(p.hesitation_s.0, p.hesitation_s.1);
        }
        let want = if self.pause_left > 0.0 { 0.0 } else { 1.0 };
        self.intent += (want - self.intent) * (dt / p.accel_tau.max(dt)).min(1.0);
        // Heading towards the target, with drift.
        let target = self.via[self.next];
        let mut dir = [0.0; MAX_DIM];
        for k in 0..d {
            dir[k] = target[k] - q[k];
        }
        let to_target = dist(&dir[..d], &[0.0; MAX_DIM][..d]);
        let last = self.next + 1 == self.via_count;
        if to_target < self.best - 0.005 {
            self.best = to_target;
            self.stalled = 0.0;
        } else if !hesitating {
            self.stalled += dt;
        }
        let mut vq = [0.0; MAX_DIM];
        if to_target > 1e-12 {
            let speed = if last && to_target < p.slow_radius {
                p.speed * to_target / p.slow_radius
            } else {
                p.speed
            };
            for k in 0..d {
                vq[k] = speed * dir[k] / to_target;
            }
        }
        if p.drift > 0.0 {
            let a = (dt / p.drift_tau).min(1.0);
            // Per-axis noise 1/√d: the heading bias is `drift` of the speed in magnitude
            // whatever the dimension (unnormalised, a 6-d task drifted √3 times harder
            // than a 2-d one, faster than the intent itself).
            let s = (2.0 * a / d.max(1) as f64).sqrt();
            // Near the goal or the approach pose the operator concentrates: less drift.
            let near = if last || self.next == self.approach {
                (to_target / p.slow_radius).min(1.0)
            } else {
                1.0
            };
            for k in 0..d {
                self.drift[k] += -a * self.drift[k] + s * self.rng.normal();
                vq[k] += near * p.drift * p.speed * self.drift[k];
            }
        }
        // Arm impedance on each stylus axis.
        let mut out = HandForce {
            wrench: [0.0; AXES],
            mass: p.hand_mass,
            inertia: p.hand_inertia,
            hesitating: self.pause_left > 0.0,
        };
        let w = std::f64::consts::TAU * p.tremor_hz;
        for k in 0..d {
            let vd = self.intent * vq[k] * self.scale[k];
            let (kk, bb, amp) = if self.rotation[k] {
                (p.rot_stiffness, p.rot_damping, p.rot_tremor)
            } else {
                (p.stiffness, p.damping, p.tremor)
            };
            self.reference[k] += dt * (vd + (position[k] - self.reference[k]) / p.adapt_tau);
            let tremor =
                amp * ((w * self.time + self.tremor_phase[k]).sin() + 0.3 * self.rng.normal());
            out.wrench[k] =
                kk * (self.reference[k] + tremor - position[k]) + bb * (vd - velocity[k]);
        }
        // Axes the task does not use are held still.
        for k in d..AXES {
            let (kk, bb) = if k < 3 {
                (p.stiffness, p.damping)
            } else {
                (p.rot_stiffness, p.rot_damping)
            };
            out.wrench[k] = -kk * position[k] - bb * velocity[k];
        }
        limit3(&mut out.wrench[..3], p.max_force);
        limit3(&mut out.wrench[3..], p.max_torque);
        for x in &mut out.wrench {
            if !x.is_finite() {
                *x = 0.0;
            }
        }
        out
    }
}

fn dist(a: &[f64], b: &[f64]) -> f64 {
    a.iter()
        .zip(b)
        .map(|(x, y)| (x - y) * (x - y))
        .sum::<f64>()
        .sqrt()
}

fn limit3(v: &mut [f64], max: f64) {
    let n = super::norm3(v);
    if n > max && n > 0.0 {
        v.iter_mut().for_each(|x| *x *= max / n);
    }
}
