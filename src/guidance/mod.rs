//! Haptic guidance (paper section 4): the library the 1 kHz haptic loop calls, over the
//! flat field block that shared memory publishes ([`crate::field::FieldView`]: cells, HF1,
//! HF2, channel flags, neighbours, path, with O(log n) point location).
//!
//! - [`primitives`]: point and segment attraction (spring, viscous, magnet fade,
//!   saturation).
//! - [`cell`]: cell guidance of section 4.1 (B_home, B_next), C-space guidance on HF2
//!   outside the channel and channel guidance on HF1 inside it.
//! - [`path`]: path guidance of section 4.2 (segment attraction).
//! - [`reaction`]: the virtual reaction force on penetration, behind a trait.
//! - [`device`]: device presets and the workspace ↔ C-space mapping, one per scene.
//! - [`arm`]: joint-space scenes rendered at the tool (Jacobian, damped least squares,
//!   the task frame the operator's device pose commands).
//! - [`safety`]: clamping, ramp-up, slew limit, finite output.
//!
//! Scenes whose C-space is a body's configuration ([`Mapping::is_body`]: a rigid part's
//! pose, the TX-90's joints) evaluate the field differently, because their cells are
//! coarse against the task (a level-2 cell of the TX-90 fixture spans 30° on every joint,
//! one of `bend_corridor_3d` 25° of pitch and a quarter of the duct's length) and the
//! operator moves the part or the tool, not a point: the HIP counts as in a better cell
//! when it lies within a tenth of a cell side of one ([`cell::settle`]: a task whose
//! joints sit where cells meet would flicker between them), cell guidance attracts into
//! the next cell across the faces that separate the HIP from it rather than to its centre
//! ([`cell::into_cell`]: only those axes are asked to move, not all six towards a
//! configuration far off the operator's way; a centre pull and the path's pull held the
//! rod of `bend_corridor_3d` still between them), and path guidance acts in the goal cell
//! only (see [`GuideParams::for_device`]), towards the part of the path inside it
//! ([`path::path_force_in_cell`]: not back to the via point the path comes from in the
//! cell before).
//!
//! [`Guide::query`] runs one tick: locate, every active level, the sum, the device mapping
//! and the limiter, without allocating. [`Guide::probe`] evaluates a single point with a
//! fresh state and the clamp only (no ramp, no slew), as `hfguide guide` prints it.

pub mod arm;
pub mod cell;
pub mod device;
pub mod mapping;
pub mod path;
pub mod primitives;
pub mod reaction;
pub mod safety;

pub use arm::{Arm, Rendered, TaskFrame, ToolWrench};
pub use cell::{CellTarget, CellTracker};
pub use device::{Device, Wrench, DEVICE_NAMES};
pub use mapping::{AxisRole, Mapping};
pub use primitives::{Effect, Vector};
pub use reaction::{BoxPenetration, Penetration, PenetrationModel};
pub use safety::{Limiter, SafetyLimits};

use crate::field::{self, FieldView, NONE};
use crate::space::MAX_DIM;
use primitives::{point_attraction, saturate};

/// Which guidance levels are switched on.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub struct Levels {
    /// C-space guidance (HF2, outside the channel).
    pub cspace: bool,
    /// Channel guidance (HF1, inside the channel).
    pub channel: bool,
    /// Path guidance (segment attraction).
    pub path: bool,
    /// Virtual reaction force on penetration.
    pub reaction: bool,
}

impl Default for Levels {
    fn default() -> Self {
        Levels {
            cspace: true,
            channel: true,
            path: true,
            reaction: true,
        }
    }
}

/// Bits of [`Forces::active`].
pub mod active {
    /// C-space guidance pushed.
    pub const CSPACE: u8 = 1;
    /// Channel guidance pushed.
    pub const CHANNEL: u8 = 2;
    /// Path guidance pushed.
    pub const PATH: u8 = 4;
    /// The reaction force pushed.
    pub const REACTION: u8 = 8;
    /// Names, in bit order.
    pub const NAMES: [(u8, &str); 4] = [
        (CSPACE, "cspace"),
        (CHANNEL, "channel"),
        (PATH, "path"),
        (REACTION, "reaction"),
    ];
}

/// Tuning of the levels (defaults from the device, [`GuideParams::for_device`]).
#[derive(Clone, Debug, PartialEq)]
pub struct GuideParams {
    /// Levels switched on.
    pub levels: Levels,
    /// Cell guidance effect (both HF levels).
    pub cell: Effect,
    /// Path guidance effect.
    pub path: Effect,
    /// Path guidance is felt within this C-space distance of the path.
    pub path_reach: f64,
    /// Reaction effect (spring on the penetration depth, damping of inward motion).
    pub reaction: Effect,
    /// Contact stiffness (N/m at the contact) of a model that gives joint torques
    /// ([`PenetrationModel::joint_torques`]).
    pub reaction_stiffness: f64,
    /// Its damping of the inward contact velocity (N·s/m).
    pub reaction_damping: f64,
}

impl GuideParams {
    /// Defaults: cell and path guidance at half the device stiffness, saturated at its
    /// continuous force; the reaction at 90% stiffness up to the peak force. Each effect
    /// caps all its axes by one norm, the unrendered ones too: on a 3-DOF device the
    /// translation pull is then weaker while the part is turned far from the next cell's
    /// orientation, which the operator turns by hand. Path guidance within 0.04 units of
    /// the path, fading over its outer half. A joint-space model's contact stiffness is
    /// that 90% seen from the device (divided by the square of the tool's metres per
    /// device metre). With the reaction on, in contact, no level pushes deeper
    /// (`Guide::no_deeper`).
    ///
    /// A body's C-space (rigid parts, joint space; [`Mapping::is_body`]): path guidance
    /// only inside the goal cell (within [`JOINT_PATH_REACH`] of the path in joint space).
    /// Elsewhere the channel's cells lead (into the next cell across the faces between,
    /// `cell::into_cell`), and the planned path is one sampled route through cells tens of
    /// degrees wide (on the TX-90 fixture it turns the wrist first) that an operator on
    /// another free route only fights; inside the goal cell HF1 is final (no gradient)
    /// while the cell may hold the obstacles around the goal (the fixture's walls, the
    /// hole's edges), so the path is the only guidance finer than the cell: the HIP is
    /// attracted to the nearest point of the path's part inside the cell
    /// (`path::path_force_in_cell`).
    pub fn for_device(device: &Device, mapping: &Mapping) -> GuideParams {
        let ratio2 = mapping.tool_ratio().powi(2);
        let rot_k = device.max_torque / 0.2;
        let cell = Effect {
            gain: mapping.gains(0.5 * device.max_stiffness, 0.5 * rot_k),
            damping: mapping.damping(0.2 * device.max_damping, 0.0),
            saturation: device.continuous_force,
            fade: 0.0,
        };
        GuideParams {
            levels: Levels::default(),
            cell,
            path: Effect { fade: 0.5, ..cell },
            path_reach: if mapping.arm().is_some() {
                JOINT_PATH_REACH
            } else {
                0.04
            },
            reaction: Effect {
                gain: mapping.gains(0.9 * device.max_stiffness, 0.9 * rot_k),
                damping: mapping.damping(0.5 * device.max_damping, 0.0),
                saturation: device.max_force,
                fade: 0.0,
            },
            reaction_stiffness: 0.9 * device.max_stiffness / ratio2,
            reaction_damping: 0.5 * device.max_damping / ratio2,
        }
    }
}

/// Path guidance reach of joint-space scenes (C-space units): most of a level-2 goal cell
/// (0.25 wide), where the operator's joints lie 0.1–0.15 from the planned path on the TX-90
/// fixture (mean over a run). Measured on the fixture, 10 seeds, careful and drifting:
/// 0.12 leaves drifting runs in contact with the fixture's walls, 0.25 slows careful ones.
pub const JOINT_PATH_REACH: f64 = 0.2;

/// The haptic interface point: a C-space configuration and its velocity.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct Hip {
    /// Unit-cube coordinates.
    pub position: Vector,
    /// C-space units per second.
    pub velocity: Vector,
}

impl Hip {
    /// At rest at `x` (first d entries used).
    pub fn at(x: &[f64]) -> Hip {
        let mut position = [0.0; MAX_DIM];
        for (p, &v) in position.iter_mut().zip(x) {
            *p = v;
        }
        Hip {
            position,
            velocity: [0.0; MAX_DIM],
        }
    }

    /// From the device pose (six stylus axes, metres and radians, and their rates) through
    /// the scene's mapping: per axis for point and rigid scenes; for a joint-space scene
    /// the commanded tool pose through inverse kinematics seeded at `last` (the previous
    /// HIP) and the joint rates of the tool's twist. Returns the HIP and
    /// the IK residual (m + rad; 0 for other scenes).
    pub fn from_device(
        mapping: &Mapping,
        position: &[f64],
        velocity: &[f64],
        last: &Hip,
    ) -> (Hip, f64) {
        let Some(arm) = mapping.arm() else {
            return (Hip::from_workspace(mapping, position, velocity), 0.0);
        };
        let d = arm.dimension();
        let tool = arm.commanded_tool(position);
        let mut hip = Hip::at(&[]);
        let residual = arm.inverse_kinematics(&tool, &last.position[..d], &mut hip.position[..d]);
        let twist = arm.tool_twist(velocity, &tool);
        arm.joint_rates(&hip.position[..d], &twist, &mut hip.velocity[..d]);
        (hip, residual)
    }

    /// From the device: workspace position and velocity per C-space axis (metres or
    /// radians, and per second), point and rigid scenes.
    pub fn from_workspace(mapping: &Mapping, position: &[f64], velocity: &[f64]) -> Hip {
        let mut hip = Hip::at(&[]);
        mapping.to_cspace(position, &mut hip.position);
        for k in 0..mapping.dimension().min(velocity.len()) {
            hip.velocity[k] = velocity[k] / mapping.scale[k];
        }
        hip
    }
}

/// HIP coordinates are clamped to this distance outside the cube (so that every distance
/// and force stays finite).
pub const HIP_LIMIT: f64 = 1e3;

/// The result of one query.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct Forces {
    /// Cell whose guidance applies: the one containing the (clamped) HIP, or in a body's
    /// C-space a better one within a tenth of its side ([`cell::settle`]).
    pub cell: u32,
    /// Cell whose centre cell guidance attracts to ([`NONE`] if none).
    pub target: u32,
    /// Path segment path guidance attracts to ([`NONE`] if none).
    pub segment: u32,
    /// Bits of [`active`] for the levels that pushed.
    pub active: u8,
    /// C-space guidance (HF2), generalised force per C-space axis.
    pub cspace: Vector,
    /// Channel guidance (HF1).
    pub channel: Vector,
    /// Path guidance.
    pub path: Vector,
    /// Reaction force.
    pub reaction: Vector,
    /// Sum of the levels (before the device mapping and the limiter).
    pub sum: Vector,
    /// What the device is commanded: force then torque, after the limiter.
    pub wrench: Wrench,
    /// The rendering of `sum` before the limiter: the device wrench, the tool wrench of a
    /// joint-space scene, what is lost, the damping in use.
    pub rendering: Rendered,
    /// The wrench as generalised forces per C-space axis (unrendered axes 0).
    pub rendered: Vector,
    /// Whether the HIP state was finite (non-finite input gives zero guidance).
    pub input_ok: bool,
}

impl Default for Forces {
    fn default() -> Self {
        Forces {
            cell: 0,
            target: NONE,
            segment: NONE,
            active: 0,
            cspace: [0.0; MAX_DIM],
            channel: [0.0; MAX_DIM],
            path: [0.0; MAX_DIM],
            reaction: [0.0; MAX_DIM],
            sum: [0.0; MAX_DIM],
            wrench: [0.0; 6],
            rendering: Rendered::default(),
            rendered: [0.0; MAX_DIM],
            input_ok: true,
        }
    }
}

impl Forces {
    /// Names of the active levels.
    pub fn active_names(&self) -> impl Iterator<Item = &'static str> + '_ {
        active::NAMES
            .iter()
            .filter(|(bit, _)| self.active & bit != 0)
            .map(|(_, name)| *name)
    }
}

/// The per-loop state: the two cell trackers, the last located cell and the limiter.
#[derive(Clone, Debug)]
pub struct GuideState {
    /// Channel guidance (HF1) tracker.
    pub hf1: CellTracker,
    /// C-space guidance (HF2) tracker.
    pub hf2: CellTracker,
    /// Last located cell (the hint for the next location).
    pub last_cell: u32,
    /// The safety limiter.
    pub limiter: Limiter,
}

impl GuideState {
    /// Forgets the trackers and the location hint (after a field swap); the limiter keeps
    /// its output so that the swap is blended.
    pub fn reset_field(&mut self) {
        self.hf1.reset();
        self.hf2.reset();
        self.last_cell = NONE;
    }
}

/// Haptic guidance for one device over fields of one scene.
#[derive(Clone, Debug)]
pub struct Guide {
    /// The device.
    pub device: Device,
    /// Workspace ↔ C-space.
    pub mapping: Mapping,
    /// Tuning.
    pub params: GuideParams,
    /// Safety limits.
    pub limits: SafetyLimits,
}

impl Guide {
    /// Guidance for `device` with `mapping` and default tuning and limits.
    pub fn new(device: Device, mapping: Mapping) -> Guide {
        let params = GuideParams::for_device(&device, &mapping);
        let limits = SafetyLimits::for_device(&device);
        Guide {
            device,
            mapping,
            params,
            limits,
        }
    }

    /// A fresh loop state (limiter at rest, ramp not started).
    pub fn state(&self) -> GuideState {
        GuideState {
            hf1: CellTracker::default(),
            hf2: CellTracker::default(),
            last_cell: NONE,
            limiter: Limiter::new(self.limits),
        }
    }

    /// One tick of guidance at `hip` over `field`. Never allocates, never panics, and the
    /// wrench is finite and within the limits whatever the input.
    pub fn query(
        &self,
        field: &FieldView,
        state: &mut GuideState,
        hip: &Hip,
        contacts: Option<&dyn PenetrationModel>,
        out: &mut Forces,
    ) {
        *out = Forces::default();
        let d = field.dimension().min(self.mapping.dimension());
        let mut x = [0.0; MAX_DIM];
        let mut v = [0.0; MAX_DIM];
        let mut ok = true;
        for k in 0..d {
            let (p, s) = (hip.position[k], hip.velocity[k]);
            ok &= p.is_finite() && s.is_finite();
            x[k] = if p.is_finite() {
                p.clamp(-HIP_LIMIT, 1.0 + HIP_LIMIT)
            } else {
                0.5
            };
            v[k] = if s.is_finite() {
                s.clamp(-HIP_LIMIT, HIP_LIMIT)
            } else {
                0.0
            };
        }
        out.input_ok = ok;
        if ok {
            self.levels(field, state, &x[..d], &v[..d], contacts, out);
        } else {
            state.reset_field();
        }
        let mut sum = [0.0; MAX_DIM];
        for k in 0..d {
            sum[k] = out.cspace[k] + out.channel[k] + out.path[k] + out.reaction[k];
        }
        out.sum = sum;
        self.mapping.render(&sum[..d], &x[..d], &mut out.rendering);
        out.wrench = state.limiter.apply(&out.rendering.wrench);
        self.mapping
            .from_device_at(&out.wrench, &x[..d], &mut out.rendered);
    }

    fn levels(
        &self,
        field: &FieldView,
        state: &mut GuideState,
        x: &[f64],
        v: &[f64],
        contacts: Option<&dyn PenetrationModel>,
        out: &mut Forces,
    ) {
        let d = x.len();
        let p = &self.params;
        let located = field.locate_near(x, state.last_cell);
        state.last_cell = located;
        // A body's C-space (a rigid part, joint space): the guidance of the better cell
        // when the HIP lies on its face.
        let body = self.mapping.is_body();
        let cell = if body {
            cell::settle(field, located, x)
        } else {
            located
        };
        out.cell = cell;
        let in_channel = field.flags(cell as usize) & field::CHANNEL != 0;
        let (tracker, other, next, bit, enabled) = if in_channel {
            (
                &mut state.hf1,
                &mut state.hf2,
                field.next_hf1(),
                active::CHANNEL,
                p.levels.channel,
            )
        } else {
            (
                &mut state.hf2,
                &mut state.hf1,
                field.next_hf2(),
                active::CSPACE,
                p.levels.cspace,
            )
        };
        other.reset();
        if enabled && body {
            tracker.reset();
            let j = next.get(cell as usize).copied().unwrap_or(NONE);
            if j != NONE {
                out.target = j;
                let f = if in_channel {
                    &mut out.channel
                } else {
                    &mut out.cspace
                };
                let mut target = [0.0; MAX_DIM];
                if in_channel && j == field.goal_cell() {
                    target[..d].copy_from_slice(&field.goal()[..d]);
                } else {
                    cell::into_cell(field, j as usize, x, &mut target);
                }
                if point_attraction(x, &target[..d], f64::INFINITY, v, &p.cell, &mut f[..d]) {
                    out.active |= bit;
                }
            }
        } else if enabled {
            let t = tracker.update(field, next, cell, x);
            if t.next != NONE {
                out.target = t.next;
                let f = if in_channel {
                    &mut out.channel
                } else {
                    &mut out.cspace
                };
                // Into the goal cell: attract to the goal itself, not the cell's centre. A
                // coarse goal cell can be far larger than the clearance at the goal (peg in
                // hole: a level-3 cell, its centre 2 mm off the axis of a hole with 1 mm
                // clearance and 3° tilted on each rotation axis, inside the plate), so its
                // centre is no place to pull the HIP to.
                let (centre, radius) = if in_channel && t.next == field.goal_cell() {
                    let (mut g, mut e) = ([0.0; MAX_DIM], [0.0; MAX_DIM]);
                    for k in 0..d {
                        g[k] = field.goal()[k];
                        e[k] = g[k] - x[k];
                    }
                    (g, t.radius.max(primitives::norm(&e[..d])))
                } else {
                    (t.centre, t.radius)
                };
                if point_attraction(x, &centre[..d], radius, v, &p.cell, &mut f[..d]) {
                    out.active |= bit;
                }
            }
        } else {
            tracker.reset();
        }
        // A body's C-space: path guidance in the goal cell only, to the path inside it (see
        // `GuideParams::for_device`).
        if p.levels.path && (!body || cell == field.goal_cell()) {
            let (f, reach) = (&mut out.path[..d], p.path_reach);
            let pulled = if body {
                path::path_force_in_cell(field, cell, x, v, reach, &p.path, f)
            } else {
                path::path_force(field, x, v, reach, &p.path, f)
            };
            if let Some(s) = pulled {
                out.segment = s as u32;
                out.active |= active::PATH;
            }
        }
        if p.levels.reaction {
            if let Some(c) = contacts {
                let normal = self.reaction(c, x, v, &mut out.reaction[..d]);
                if out.reaction[..d].iter().any(|&f| f != 0.0) {
                    out.active |= active::REACTION;
                    if let Some(n) = normal {
                        for f in [&mut out.cspace, &mut out.channel, &mut out.path] {
                            self.no_deeper(&n[..d], &mut f[..d]);
                        }
                    }
                }
            }
        }
    }

    /// Removes from guidance force `f` its push along `-n` (into the obstacle whose
    /// penetration direction is `n`), on the axes the device renders: in contact the
    /// guidance slides the HIP along the obstacle and never presses it in. A channel that
    /// turns up into a cell above a duct's ceiling otherwise pulls the part straight up
    /// into the ceiling, where the contact's friction-free normal, tilted with the part,
    /// holds it against the operator's push along the duct (`bend_corridor_3d` on the
    /// Premium: no careful run got through). The unrendered axes keep their values: on a
    /// 3-DOF device a rotation error would otherwise turn into a translation force.
    fn no_deeper(&self, n: &[f64], f: &mut [f64]) {
        let rendered = |k: usize| self.mapping.roles[k] != AxisRole::Unrendered;
        let (mut fn_, mut nn) = (0.0, 0.0);
        for k in (0..f.len()).filter(|&k| rendered(k)) {
            fn_ += f[k] * n[k];
            nn += n[k] * n[k];
        }
        if fn_ < 0.0 && nn > 0.0 && (fn_ / nn).is_finite() {
            let s = fn_ / nn;
            for k in (0..f.len()).filter(|&k| rendered(k)) {
                f[k] -= s * n[k];
            }
        }
    }

    /// The reaction force of `contacts` at `x` moving at `v`: joint torques through the
    /// levers where the model gives them and the scene is a joint-space one, else a spring
    /// on the C-space depth along the C-space direction with damping of the inward motion.
    /// Returns that direction (`None` for joint torques, or without a contact).
    fn reaction(
        &self,
        contacts: &dyn PenetrationModel,
        x: &[f64],
        v: &[f64],
        out: &mut [f64],
    ) -> Option<Vector> {
        let d = x.len();
        let p = &self.params;
        if let Some(arm) = self.mapping.arm() {
            let mut tau = [0.0; MAX_DIM];
            let hit = contacts.joint_torques(
                x,
                v,
                p.reaction_stiffness,
                p.reaction_damping,
                &mut tau[..d],
            );
            if hit.is_some() && tau[..d].iter().all(|t| t.is_finite()) {
                for k in 0..d {
                    out[k] = tau[k] / arm.lever[k];
                }
                saturate(out, p.reaction.saturation);
                return None;
            }
        }
        let pen = contacts.penetration(x)?;
        let depth = if pen.depth.is_finite() {
            pen.depth.clamp(0.0, HIP_LIMIT)
        } else {
            0.0
        };
        let n = &pen.direction;
        if n[..d].iter().all(|c| c.is_finite()) {
            let vn: f64 = (0..d).map(|k| v[k] * n[k]).sum::<f64>().min(0.0);
            for k in 0..d {
                out[k] = p.reaction.gain[k] * depth * n[k] - p.reaction.damping[k] * vn * n[k];
            }
            saturate(out, p.reaction.saturation);
            return Some(pen.direction);
        }
        None
    }

    /// The guidance at one point with a fresh state and the clamp only (no ramp, no slew):
    /// the steady force a HIP at rest at `x` feels.
    pub fn probe(
        &self,
        field: &FieldView,
        x: &[f64],
        contacts: Option<&dyn PenetrationModel>,
    ) -> Forces {
        let mut state = self.state();
        state.limiter = Limiter::new(self.limits.clamp_only());
        let mut out = Forces::default();
        self.query(field, &mut state, &Hip::at(x), contacts, &mut out);
        out
    }

    /// Guidance arrows for a 2-d field on an `n`×`n` grid, in slice coordinates (the
    /// picture's `arrows`): unit directions of the cell and path guidance, scaled to 0.8
    /// of a grid step. Points without guidance get no arrow. Empty unless d = 2.
    pub fn arrows_2d(&self, field: &FieldView, n: usize) -> Vec<([f64; 2], [f64; 2])> {
        if field.dimension() != 2 || n == 0 {
            return Vec::new();
        }
        let mut guide = self.clone();
        guide.params.levels.reaction = false;
        let step = 1.0 / n as f64;
        let mut arrows = Vec::with_capacity(n * n);
        for j in 0..n {
            for i in 0..n {
                let tail = [(i as f64 + 0.5) * step, (j as f64 + 0.5) * step];
                let f = guide.probe(field, &tail, None);
                let len = f.sum[0].hypot(f.sum[1]);
                if len > 1e-12 && len.is_finite() {
                    let s = 0.8 * step / len;
                    arrows.push((tail, [f.sum[0] * s, f.sum[1] * s]));
                }
            }
        }
        arrows
    }
}
