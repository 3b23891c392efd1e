//! The per-tick guidance of a followed field: what `hfguide haptic` and the C API do every
//! tick, in one place. A [`Servo`] holds a [`Follower`], the [`Guide`] of the field in use
//! (rebuilt when a generation of another dimension or kind arrives, else its trackers are
//! reset and its limiter kept, so that a switch is blended), the fade on planner loss and
//! the planner timeout.
//!
//! Device states enter through [`device_hip`]: position (m), orientation and their rates in
//! the device frame, mapped to C-space with the field's [`Mapping`] ([`field_mapping`]).

use std::time::Duration;

use super::follow::{Fade, Follower, Generation};
use super::{FieldMeta, FIELD_LIVE, FIELD_NONE, FIELD_STALE, KIND_RIGID};
use crate::guidance::{
    AxisRole, Device, Forces, Guide, GuideState, Hip, Mapping, PenetrationModel,
};

/// Default seconds without a planner heartbeat after which guidance fades out.
pub const DEFAULT_PLANNER_TIMEOUT_S: f64 = 1.0;
/// Shortest planner timeout (seconds): two heartbeat periods. A live planner's heartbeats
/// arrive [`super::HEARTBEAT_MS`] apart (later when its host is busy), so a shorter timeout
/// would fade guidance out between two of them, and a zero one would never let it on.
pub const MIN_PLANNER_TIMEOUT_S: f64 = 2.0 * super::HEARTBEAT_MS as f64 / 1e3;
/// Default seconds of the fade out (and back in).
pub const DEFAULT_FADE_S: f64 = 0.5;

/// The device mapping of a field of dimension `d` of scene kind `meta.kind` when its scene
/// is not known: a rigid body for a 6-d rigid scene, a point otherwise. With the scene,
/// [`Servo::new`] is given its mapping (`crate::sim::mapping::for_scene`), the one `guide`
/// and `sim` use.
pub fn field_mapping(device: &Device, meta: &FieldMeta, d: usize) -> Mapping {
    if meta.kind == KIND_RIGID && d == 6 {
        Mapping::rigid(device)
    } else {
        Mapping::point(device, d)
    }
}

/// Roll, pitch, yaw (radians) of a row-major rotation matrix R = Rz(yaw)·Ry(pitch)·Rx(roll),
/// the convention of the rigid scenes.
pub fn rpy_of(r: &[f64; 9]) -> [f64; 3] {
    let pitch = (-r[6]).clamp(-1.0, 1.0).asin();
    [r[7].atan2(r[8]), pitch, r[3].atan2(r[0])]
}

/// Roll, pitch, yaw rates of angular velocity `w` (fixed axes, rad/s) at angles `rpy`.
/// Near pitch = ±90° (where the rates are not defined) cos(pitch) is bounded away from 0.
pub fn rpy_rates(rpy: &[f64; 3], w: &[f64; 3]) -> [f64; 3] {
    let (sp, cp) = rpy[1].sin_cos();
    let (sy, cy) = rpy[2].sin_cos();
    let cp = if cp.abs() < 1e-6 {
        1e-6f64.copysign(cp)
    } else {
        cp
    };
    let roll = (cy * w[0] + sy * w[1]) / cp;
    let pitch = -sy * w[0] + cy * w[1];
    let yaw = w[2] + sp * roll;
    [roll, pitch, yaw]
}

/// The HIP of a device state: translation axes from `pos`/`vel` (m, m/s), rotation axes
/// from `rot` (row-major 3×3) and `angvel` (rad/s) as roll, pitch, yaw, each C-space axis
/// by its role in `mapping`. Axes the state does not give (unrendered axes; rotations
/// without `rot`) stay at `hold` (the field's start) at rest. A joint-space mapping goes
/// through [`Hip::from_device`] (inverse kinematics of the stylus pose, seeded at `last`).
pub fn device_hip(
    mapping: &Mapping,
    hold: &[f64],
    last: &Hip,
    pos: &[f64; 3],
    vel: &[f64; 3],
    rot: Option<&[f64; 9]>,
    angvel: Option<&[f64; 3]>,
) -> Hip {
    let rpy = rot.map(rpy_of);
    let rates = match (&rpy, angvel) {
        (Some(a), Some(w)) => rpy_rates(a, w),
        _ => [0.0; 3],
    };
    if mapping.arm().is_some() {
        let a = rpy.unwrap_or([0.0; 3]);
        let pose = [pos[0], pos[1], pos[2], a[0], a[1], a[2]];
        let twist = [vel[0], vel[1], vel[2], rates[0], rates[1], rates[2]];
        return Hip::from_device(mapping, &pose, &twist, last).0;
    }
    let mut hip = Hip::at(hold);
    for k in 0..mapping.dimension() {
        let (value, rate) = match mapping.roles[k] {
            AxisRole::Translation(a) => (Some(pos[a as usize % 3]), vel[a as usize % 3]),
            AxisRole::Rotation(r) => (rpy.map(|a| a[r as usize % 3]), rates[r as usize % 3]),
            AxisRole::Unrendered => (None, 0.0),
        };
        if let Some(v) = value {
            hip.position[k] = 0.5 + (v - mapping.offset[k]) / mapping.scale[k];
            hip.velocity[k] = rate / mapping.scale[k];
        }
    }
    hip
}

/// Which loop state a query uses: the device's, or a separate one for C-space queries (so
/// that the two kinds of query never disturb each other's trackers and limiter).
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub enum Slot {
    /// Device queries (`hfguide haptic`, `hfg_device_force`).
    Device = 0,
    /// C-space queries (`hfg_cspace_force`).
    CSpace = 1,
}

/// The guidance of a followed field (see the module docs).
pub struct Servo {
    /// The follower.
    pub follower: Follower,
    device: Device,
    scene_mapping: Option<Mapping>,
    guide: Option<Guide>,
    states: [Option<GuideState>; 2],
    fade: Fade,
    timeout_ns: u64,
    gain: f64,
    field_state: u32,
}

impl Servo {
    /// Guidance for `device` on the fields of `follower`, with the default timeout and fade.
    /// `scene_mapping`: the scene's mapping, used for fields of its dimension (the follower
    /// refuses fields of other scenes when it knows the scene).
    pub fn new(follower: Follower, device: Device, scene_mapping: Option<Mapping>) -> Servo {
        Servo {
            follower,
            device,
            scene_mapping,
            guide: None,
            states: [None, None],
            fade: Fade::new(DEFAULT_FADE_S),
            timeout_ns: (DEFAULT_PLANNER_TIMEOUT_S * 1e9) as u64,
            gain: 0.0,
            field_state: FIELD_NONE,
        }
    }

    /// Seconds without a heartbeat after which guidance fades out (finite, at least
    /// [`MIN_PLANNER_TIMEOUT_S`]: the callers check it).
    pub fn set_planner_timeout(&mut self, seconds: f64) {
        self.timeout_ns = (seconds * 1e9) as u64;
    }

    /// Seconds of the fade (finite, >= 0; 0: at once).
    pub fn set_fade(&mut self, seconds: f64) {
        self.fade.set_fade_s(seconds);
    }

    /// The device.
    pub fn device(&self) -> &Device {
        &self.device
    }

    /// Takes the newest validated generation: `true` when the field in use changed. A field
    /// of the same mapping keeps the guide and the limiters' output (the switch is blended
    /// by the slew limit); another mapping gets a fresh guide. No allocation.
    pub fn update(&mut self) -> bool {
        let Some(g) = self.follower.update() else {
            return false;
        };
        let d = g.view().dimension();
        let mapping = match &self.scene_mapping {
            Some(m) if m.dimension() == d => m.clone(),
            _ => field_mapping(&self.device, g.meta(), d),
        };
        if self
            .guide
            .as_ref()
            .is_none_or(|guide| guide.mapping != mapping)
        {
            let guide = Guide::new(self.device.clone(), mapping);
            self.states = [Some(guide.state()), Some(guide.state())];
            self.guide = Some(guide);
        } else {
            for s in self.states.iter_mut().flatten() {
                s.reset_field();
            }
        }
        true
    }

    /// The generation in use.
    pub fn generation(&self) -> Option<&Generation> {
        self.follower.current()
    }

    /// The guide of the field in use.
    pub fn guide(&self) -> Option<&Guide> {
        self.guide.as_ref()
    }

    /// Steps the fade by `dt` at `now_unix_ns`: toward full guidance while there is a field
    /// and the planner is alive, toward zero otherwise. Returns the gain.
    pub fn advance(&mut self, now_unix_ns: u64, dt: Duration) -> f64 {
        let has = self.follower.current().is_some();
        let alive = has && self.follower.planner_alive(now_unix_ns, self.timeout_ns);
        self.field_state = match (has, alive) {
            (false, _) => FIELD_NONE,
            (true, true) => FIELD_LIVE,
            (true, false) => FIELD_STALE,
        };
        self.gain = self.fade.step(alive, dt.as_secs_f64());
        self.gain
    }

    /// The gain of the last [`Servo::advance`].
    pub fn gain(&self) -> f64 {
        self.gain
    }

    /// [`FIELD_NONE`], [`FIELD_LIVE`] or [`FIELD_STALE`] as of the last advance.
    pub fn field_state(&self) -> u32 {
        self.field_state
    }

    /// Forgets the cell trackers and the location hint of loop state `slot`: for a HIP placed
    /// anew rather than moved (a jump of a scripted trajectory), so that the next query
    /// starts at the cell where the HIP is, as a fresh state does. The limiter keeps its
    /// output (the change of force is slew-limited as any other).
    pub fn relocate(&mut self, slot: Slot) {
        if let Some(state) = self.states[slot as usize].as_mut() {
            state.reset_field();
        }
    }

    /// One query at `hip` on the field in use with loop state `slot`, the wrench scaled by
    /// the gain: `false` (and `out` untouched) when there is no field yet.
    pub fn query(
        &mut self,
        slot: Slot,
        hip: &Hip,
        contacts: Option<&dyn PenetrationModel>,
        out: &mut Forces,
    ) -> bool {
        let (Some(g), Some(guide), Some(state)) = (
            self.follower.current(),
            self.guide.as_ref(),
            self.states[slot as usize].as_mut(),
        ) else {
            return false;
        };
        guide.query(g.view(), state, hip, contacts, out);
        let gain = self.gain;
        out.wrench.iter_mut().for_each(|w| *w *= gain);
        true
    }
}
