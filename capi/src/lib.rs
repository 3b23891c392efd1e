//! The C ABI of the haptic side of hfguide (`include/hfguide.h`): a servo loop in C or C++
//! (an OpenHaptics scheduler callback, a CHAI3D haptic thread) follows the field of a
//! `hfguide serve` instance in shared memory and reads it in place, with the guidance, the
//! device mapping and the safety chain of `hfguide haptic` — the same
//! [`hfguide::ipc::servo::Servo`] (one implementation for both).
//!
//! Every entry point catches panics (none crosses the ABI: a caught one returns
//! [`HFG_EINTERNAL`] and marks the client unusable), checks its pointers (NULL, misaligned,
//! not a live client) and returns a code. `hfg_cspace_force` and `hfg_device_force`
//! neither allocate nor take a lock; `hfg_update` swaps two pointers (the new generation was
//! validated by the client's reader thread beforehand).
//!
//! Threads: a client is used by one thread at a time (the servo thread); distinct clients
//! are independent; `hfg_version` may be called from any thread.
#![allow(non_camel_case_types)]

use std::ffi::{c_char, c_int, CStr};
use std::panic::{catch_unwind, AssertUnwindSafe};
use std::path::Path;
use std::time::{Duration, Instant};

use hfguide::guidance::{Device, Forces, Hip, PenetrationModel, DEVICE_NAMES};
use hfguide::ipc::follow::{Accept, Follower};
use hfguide::ipc::servo::{device_hip, Servo, Slot, MIN_PLANNER_TIMEOUT_S};
use hfguide::ipc::{self, Names};
use hfguide::space::MAX_DIM;

/// Guidance is active: the output was written.
pub const HFG_OK: c_int = 0;
/// Nothing to render (no field yet, or faded out): the output is zero.
pub const HFG_IDLE: c_int = 1;
/// A required pointer is NULL.
pub const HFG_ENULL: c_int = -1;
/// `d` is not the dimension of the field in use.
pub const HFG_EDIM: c_int = -2;
/// A coordinate or rate is not finite.
pub const HFG_ENONFINITE: c_int = -3;
/// The client pointer is not a live client (closed, or not made by `hfg_open`).
pub const HFG_ECLIENT: c_int = -4;
/// A pointer is not aligned for `double`.
pub const HFG_EALIGN: c_int = -5;
/// An argument is out of range (a time below its least or above an hour, a rotation
/// matrix that is not one).
pub const HFG_ERANGE: c_int = -6;
/// An internal error was caught; the client is unusable (close it).
pub const HFG_EINTERNAL: c_int = -7;

/// `hfg_field_state`: no field yet.
pub const HFG_FIELD_NONE: c_int = ipc::FIELD_NONE as c_int;
/// `hfg_field_state`: guiding on a live planner's field.
pub const HFG_FIELD_LIVE: c_int = ipc::FIELD_LIVE as c_int;
/// `hfg_field_state`: the planner stopped past the timeout; guidance fades out.
pub const HFG_FIELD_STALE: c_int = ipc::FIELD_STALE as c_int;

const MAGIC: u64 = u64::from_le_bytes(*b"HFGCAPI1");

/// A follower of one planner instance (opaque to C). `magic` comes first (`repr(C)`), so
/// that a pointer can be checked by reading one word before anything else of it is used.
#[repr(C)]
pub struct hfg_client {
    magic: u64,
    poisoned: bool,
    servo: Servo,
    contacts: Option<Box<dyn PenetrationModel>>,
    last_advance: Option<Instant>,
    /// The last device HIP (the inverse kinematics' seed of a joint-space scene; before
    /// the first, the field's start, as `hfguide haptic` seeds it).
    last_hip: Option<Hip>,
    /// Fields taken by `hfg_update` so far.
    fields_taken: u64,
}

impl hfg_client {
    /// Steps the fade by the time since the last step (at most 0.1 s at once).
    fn advance(&mut self) {
        let now = Instant::now();
        let dt = self
            .last_advance
            .map_or(Duration::ZERO, |t| now.saturating_duration_since(t))
            .min(Duration::from_millis(100));
        self.last_advance = Some(now);
        self.servo.advance(ipc::unix_ns(), dt);
    }

    fn generation(&self) -> u64 {
        self.servo.generation().map_or(0, |g| g.meta().generation)
    }
}

fn write_err(err: *mut c_char, len: usize, text: &str) {
    if err.is_null() || len == 0 {
        return;
    }
    // Cut at a character boundary, so that the message stays UTF-8.
    let mut n = text.len().min(len - 1);
    while !text.is_char_boundary(n) {
        n -= 1;
    }
    // SAFETY: the caller gives `len` writable bytes at `err`.
    unsafe {
        std::ptr::copy_nonoverlapping(text.as_ptr(), err as *mut u8, n);
        *err.add(n) = 0;
    }
}

fn text_arg(p: *const c_char, what: &str) -> Result<Option<String>, String> {
    if p.is_null() {
        return Ok(None);
    }
    // SAFETY: the caller passes a NUL-terminated string.
    let s = unsafe { CStr::from_ptr(p) };
    s.to_str()
        .map(|s| Some(s.to_string()))
        .map_err(|_| format!("{what} is not UTF-8"))
}

fn open(
    name: *const c_char,
    scene: *const c_char,
    device: *const c_char,
) -> Result<hfg_client, String> {
    let name = text_arg(name, "name")?.ok_or("name is NULL")?;
    let names = Names::new(&name).map_err(|e| e.replace("--name", "name"))?;
    let device_name = text_arg(device, "device")?.ok_or("device is NULL")?;
    let device = Device::by_name(&device_name).ok_or_else(|| {
        format!(
            "device {device_name:?} is not a known device (known: {})",
            DEVICE_NAMES.join(", ")
        )
    })?;
    let mut accept = Accept::default();
    let mut contacts = None;
    let mut mapping = None;
    if let Some(path) = text_arg(scene, "scene")? {
        let path = Path::new(&path);
        let s = hfguide::scene::Scene::load(path).map_err(|e| e.to_string())?;
        accept.scene_hash = Some(ipc::scene_hash(path)?);
        accept.dimension = Some(s.dimension);
        accept.scene_label = format!("scene {}", path.display());
        contacts = hfguide::cli::penetration(&s);
        mapping = Some(hfguide::sim::mapping::for_scene(&s, &device)?);
    }
    // A caller pinned to one CPU of the process's (a servo thread) keeps that CPU to
    // itself: the reader thread, which checks every new field in full, runs on the others.
    let follower = Follower::start(
        &names,
        "capi",
        accept,
        Some("hfguide".into()),
        ipc::rt::pinned_within_process(),
    )
    .map_err(|e| e.0)?;
    Ok(hfg_client {
        magic: MAGIC,
        poisoned: false,
        servo: Servo::new(follower, device, mapping),
        contacts,
        last_advance: None,
        last_hip: None,
        fields_taken: 0,
    })
}

/// Follows instance `name`; see `include/hfguide.h`.
///
/// # Safety
/// `name` and `device` are NUL-terminated strings or NULL, `scene` too; `err` points to
/// `err_len` writable bytes or is NULL.
#[no_mangle]
pub unsafe extern "C" fn hfg_open(
    name: *const c_char,
    scene: *const c_char,
    device: *const c_char,
    err: *mut c_char,
    err_len: usize,
) -> *mut hfg_client {
    match catch_unwind(|| open(name, scene, device)) {
        Ok(Ok(c)) => {
            write_err(err, err_len, "");
            Box::into_raw(Box::new(c))
        }
        Ok(Err(why)) => {
            write_err(err, err_len, &why);
            std::ptr::null_mut()
        }
        Err(_) => {
            write_err(err, err_len, "internal error while opening the client");
            std::ptr::null_mut()
        }
    }
}

/// The client behind `c`, or the code to return.
///
/// # Safety
/// `c` is NULL or a pointer from `hfg_open`.
unsafe fn client<'a>(c: *mut hfg_client) -> Result<&'a mut hfg_client, c_int> {
    if c.is_null() {
        return Err(HFG_ENULL);
    }
    if !(c as usize).is_multiple_of(std::mem::align_of::<hfg_client>()) {
        return Err(HFG_ECLIENT);
    }
    // SAFETY: the caller passes a pointer from `hfg_open`; its first word, the magic, tells
    // a live client from a closed one (cleared on close) or a pointer to something else, and
    // is read before any reference to the client is made.
    if unsafe { std::ptr::read(c as *const u64) } != MAGIC {
        return Err(HFG_ECLIENT);
    }
    // SAFETY: a live client (checked above).
    let c = unsafe { &mut *c };
    if c.poisoned {
        return Err(HFG_EINTERNAL);
    }
    Ok(c)
}

/// Runs `f` on the client, catching panics (which poison it).
unsafe fn with_client<T>(
    c: *mut hfg_client,
    fail: impl Fn(c_int) -> T,
    f: impl FnOnce(&mut hfg_client) -> T,
) -> T {
    // SAFETY: as `client`.
    let cl = match unsafe { client(c) } {
        Ok(cl) => cl,
        Err(code) => return fail(code),
    };
    let cl_ptr: *mut hfg_client = cl;
    match catch_unwind(AssertUnwindSafe(|| f(cl))) {
        Ok(v) => v,
        Err(_) => {
            // SAFETY: the same live client; the closure's borrow ended with the unwind.
            unsafe { (*cl_ptr).poisoned = true };
            fail(HFG_EINTERNAL)
        }
    }
}

/// Takes the newest validated generation; returns the generation in use (0: none). A
/// restarted planner numbers its generations from 1 again, so the generation alone does
/// not tell that the field changed: [`hfg_fields_taken`] does.
///
/// # Safety
/// `c` is NULL or a pointer from `hfg_open`.
#[no_mangle]
pub unsafe extern "C" fn hfg_update(c: *mut hfg_client) -> u64 {
    // SAFETY: forwarded.
    unsafe {
        with_client(
            c,
            |_| 0,
            |cl| {
                if cl.servo.update() {
                    cl.fields_taken += 1;
                }
                cl.advance();
                cl.generation()
            },
        )
    }
}

/// Fields `hfg_update` has taken so far: it changes exactly when the field in use does,
/// whichever planner sent it (a restarted one numbers its generations from 1 again).
///
/// # Safety
/// `c` is NULL or a pointer from `hfg_open`.
#[no_mangle]
pub unsafe extern "C" fn hfg_fields_taken(c: *const hfg_client) -> u64 {
    // SAFETY: forwarded; nothing is written.
    unsafe { with_client(c as *mut hfg_client, |_| 0, |cl| cl.fields_taken) }
}

/// The state of the last tick call: `HFG_FIELD_NONE` (no field yet: nothing published
/// under the name, or nothing accepted), `HFG_FIELD_LIVE` (the planner's heartbeat is
/// current) or `HFG_FIELD_STALE` (it stopped; guidance fades). Negative on a bad client.
///
/// # Safety
/// `c` is NULL or a pointer from `hfg_open`.
#[no_mangle]
pub unsafe extern "C" fn hfg_field_state(c: *const hfg_client) -> c_int {
    // SAFETY: forwarded; nothing is written.
    unsafe {
        with_client(
            c as *mut hfg_client,
            |e| e,
            |cl| cl.servo.field_state() as c_int,
        )
    }
}

/// Dimension of the field in use (0: none).
///
/// # Safety
/// `c` is NULL or a pointer from `hfg_open`.
#[no_mangle]
pub unsafe extern "C" fn hfg_dimension(c: *const hfg_client) -> usize {
    // SAFETY: forwarded; nothing is written.
    unsafe {
        with_client(
            c as *mut hfg_client,
            |_| 0,
            |cl| cl.servo.generation().map_or(0, |g| g.view().dimension()),
        )
    }
}

fn aligned<T>(p: *const T) -> Result<(), c_int> {
    if p.is_null() {
        Err(HFG_ENULL)
    } else if !(p as usize).is_multiple_of(std::mem::align_of::<f64>()) {
        Err(HFG_EALIGN)
    } else {
        Ok(())
    }
}

fn code(r: Result<c_int, c_int>) -> c_int {
    r.unwrap_or_else(|e| e)
}

/// The rendered result: active when there is a field and the gain is above 0.
fn rendered(cl: &hfg_client, queried: bool) -> c_int {
    if queried && cl.servo.gain() > 0.0 {
        HFG_OK
    } else {
        HFG_IDLE
    }
}

/// C-space guidance at `q` moving at `dq` (d values each) into `out` (d values).
///
/// # Safety
/// `c` is NULL or a pointer from `hfg_open`; `q`, `dq` and `out` are NULL or point to `d`
/// doubles.
#[no_mangle]
pub unsafe extern "C" fn hfg_cspace_force(
    c: *mut hfg_client,
    q: *const f64,
    dq: *const f64,
    d: usize,
    out: *mut f64,
) -> c_int {
    // SAFETY: forwarded; `out` is zeroed on an error when it is usable.
    let rc = unsafe {
        with_client(
            c,
            |e| e,
            |cl| {
                code((|| {
                    aligned(q)?;
                    aligned(dq)?;
                    aligned(out)?;
                    let dim = cl.servo.generation().map_or(0, |g| g.view().dimension());
                    // Without a field `d` cannot be checked against a dimension yet, only
                    // against the largest one.
                    if (dim == 0 && d > MAX_DIM) || (dim != 0 && d != dim) {
                        return Err(HFG_EDIM);
                    }
                    let (q, dq) = (
                        std::slice::from_raw_parts(q, d),
                        std::slice::from_raw_parts(dq, d),
                    );
                    if q.iter().chain(dq).any(|x| !x.is_finite()) {
                        return Err(HFG_ENONFINITE);
                    }
                    if dim == 0 {
                        // No field: nothing to render.
                        std::ptr::write_bytes(out, 0, d);
                        return Ok(HFG_IDLE);
                    }
                    let mut hip = Hip::at(q);
                    hip.velocity[..d].copy_from_slice(dq);
                    cl.advance();
                    let mut forces = Forces::default();
                    let queried =
                        cl.servo
                            .query(Slot::CSpace, &hip, cl.contacts.as_deref(), &mut forces);
                    let gain = cl.servo.gain();
                    let out = std::slice::from_raw_parts_mut(out, d);
                    for k in 0..d {
                        out[k] = if queried { forces.sum[k] * gain } else { 0.0 };
                    }
                    Ok(rendered(cl, queried))
                })())
            },
        )
    };
    if rc < 0 && aligned(out).is_ok() && d <= MAX_DIM {
        // SAFETY: `out` points to `d` doubles (the caller's contract), d at most MAX_DIM.
        unsafe { std::ptr::write_bytes(out, 0, d) };
    }
    rc
}

/// The device's wrench at a device state; see `include/hfguide.h`.
///
/// # Safety
/// `c` is NULL or a pointer from `hfg_open`; `pos`, `vel`, `force`, `torque` are NULL or
/// point to 3 doubles, `rot9` is NULL or points to 9, `angvel3` is NULL or points to 3.
#[no_mangle]
pub unsafe extern "C" fn hfg_device_force(
    c: *mut hfg_client,
    pos: *const f64,
    rot9: *const f64,
    vel: *const f64,
    angvel3: *const f64,
    force: *mut f64,
    torque: *mut f64,
) -> c_int {
    // SAFETY: forwarded; the outputs are zeroed on an error where they are usable.
    let rc = unsafe {
        with_client(
            c,
            |e| e,
            |cl| {
                code((|| {
                    aligned(pos)?;
                    aligned(vel)?;
                    aligned(force)?;
                    aligned(torque)?;
                    for p in [rot9, angvel3] {
                        if !p.is_null() {
                            aligned(p)?;
                        }
                    }
                    // The state is copied before the outputs are written: they may share
                    // memory with it.
                    let (pos, vel) = (*(pos as *const [f64; 3]), *(vel as *const [f64; 3]));
                    let (pos, vel) = (&pos, &vel);
                    let rot = (!rot9.is_null()).then(|| *(rot9 as *const [f64; 9]));
                    let angvel = (!angvel3.is_null()).then(|| *(angvel3 as *const [f64; 3]));
                    let rot = rot.as_ref();
                    let angvel = angvel.as_ref();
                    std::ptr::write_bytes(force, 0, 3);
                    std::ptr::write_bytes(torque, 0, 3);
                    let finite = pos.iter().chain(vel).all(|x| x.is_finite())
                        && rot.is_none_or(|r| r.iter().all(|x| x.is_finite()))
                        && angvel.is_none_or(|w| w.iter().all(|x| x.is_finite()));
                    if !finite {
                        return Err(HFG_ENONFINITE);
                    }
                    if rot.is_some_and(|r| !is_rotation(r)) {
                        return Err(HFG_ERANGE);
                    }
                    cl.advance();
                    let hip = match (cl.servo.generation(), cl.servo.guide()) {
                        (Some(g), Some(guide)) => device_hip(
                            &guide.mapping,
                            g.view().start(),
                            &cl.last_hip.unwrap_or_else(|| Hip::at(g.view().start())),
                            pos,
                            vel,
                            rot,
                            angvel,
                        ),
                        _ => return Ok(HFG_IDLE),
                    };
                    cl.last_hip = Some(hip);
                    let mut forces = Forces::default();
                    let queried =
                        cl.servo
                            .query(Slot::Device, &hip, cl.contacts.as_deref(), &mut forces);
                    if queried {
                        std::ptr::copy_nonoverlapping(forces.wrench.as_ptr(), force, 3);
                        std::ptr::copy_nonoverlapping(forces.wrench.as_ptr().add(3), torque, 3);
                    }
                    Ok(rendered(cl, queried))
                })())
            },
        )
    };
    if rc < 0 {
        for p in [force, torque] {
            if aligned(p).is_ok() {
                // SAFETY: `p` points to 3 doubles (the caller's contract).
                unsafe { std::ptr::write_bytes(p, 0, 3) };
            }
        }
    }
    rc
}

/// Largest deviation of `R^T R` from the identity, entry by entry, of a rotation matrix a
/// device reports (its encoders' rotation, computed in single precision at worst).
const ROTATION_SLACK: f64 = 1e-3;

/// Whether the row-major `r` is a rotation: orthonormal within [`ROTATION_SLACK`] and not
/// a reflection.
fn is_rotation(r: &[f64; 9]) -> bool {
    for i in 0..3 {
        for j in 0..3 {
            let dot: f64 = (0..3).map(|k| r[3 * k + i] * r[3 * k + j]).sum();
            let want = if i == j { 1.0 } else { 0.0 };
            if (dot - want).abs() > ROTATION_SLACK {
                return false;
            }
        }
    }
    let det = r[0] * (r[4] * r[8] - r[5] * r[7]) - r[1] * (r[3] * r[8] - r[5] * r[6])
        + r[2] * (r[3] * r[7] - r[4] * r[6]);
    det > 0.0
}

/// Sets the planner timeout (seconds, finite, at least
/// [`MIN_PLANNER_TIMEOUT_S`] = 0.1, two of serve's heartbeat periods):
/// after this long without a heartbeat guidance fades out. Default 1 s, as `hfguide
/// haptic`.
///
/// # Safety
/// `c` is NULL or a pointer from `hfg_open`.
#[no_mangle]
pub unsafe extern "C" fn hfg_set_planner_timeout(c: *mut hfg_client, seconds: f64) -> c_int {
    // SAFETY: forwarded.
    unsafe {
        set_seconds(
            c,
            seconds,
            MIN_PLANNER_TIMEOUT_S,
            Servo::set_planner_timeout,
        )
    }
}

/// Sets the fade time (seconds, finite, >= 0; 0: at once). Default 0.5 s.
///
/// # Safety
/// `c` is NULL or a pointer from `hfg_open`.
#[no_mangle]
pub unsafe extern "C" fn hfg_set_fade(c: *mut hfg_client, seconds: f64) -> c_int {
    // SAFETY: forwarded.
    unsafe { set_seconds(c, seconds, 0.0, Servo::set_fade) }
}

/// Longest planner timeout and fade (s), as `hfguide haptic` allows: beyond an hour the
/// fade on planner loss, a safety feature, would be off in effect.
const MAX_SECONDS: f64 = 3600.0;

/// Sets a duration of the client's servo: `seconds` must be finite, >= `min` and at most
/// [`MAX_SECONDS`].
///
/// # Safety
/// `c` is NULL or a pointer from `hfg_open`.
unsafe fn set_seconds(
    c: *mut hfg_client,
    seconds: f64,
    min: f64,
    set: fn(&mut Servo, f64),
) -> c_int {
    // SAFETY: forwarded.
    unsafe {
        with_client(
            c,
            |e| e,
            |cl| {
                if !seconds.is_finite() || seconds < min || seconds > MAX_SECONDS {
                    return HFG_ERANGE;
                }
                set(&mut cl.servo, seconds);
                HFG_OK
            },
        )
    }
}

/// The gain guidance is scaled with now (0..=1: the fade).
///
/// # Safety
/// `c` is NULL or a pointer from `hfg_open`.
#[no_mangle]
pub unsafe extern "C" fn hfg_gain(c: *const hfg_client) -> f64 {
    // SAFETY: forwarded.
    unsafe { with_client(c as *mut hfg_client, |_| 0.0, |cl| cl.servo.gain()) }
}

/// Field samples refused so far; the last refusal's message goes to `msg` (`msg_len`
/// bytes, NUL-terminated; may be NULL). Not for the tick path (takes a lock).
///
/// # Safety
/// `c` is NULL or a pointer from `hfg_open`; `msg` points to `msg_len` writable bytes or is
/// NULL.
#[no_mangle]
pub unsafe extern "C" fn hfg_refused(
    c: *const hfg_client,
    msg: *mut c_char,
    msg_len: usize,
) -> u64 {
    // SAFETY: forwarded.
    unsafe {
        with_client(
            c as *mut hfg_client,
            |_| 0,
            |cl| {
                write_err(msg, msg_len, &cl.servo.follower.last_refusal());
                cl.servo.follower.refused()
            },
        )
    }
}

/// Closes a client (NULL: nothing). The pointer is invalid afterwards.
///
/// # Safety
/// `c` is NULL or a pointer from `hfg_open`, not used by another thread during the call.
#[no_mangle]
pub unsafe extern "C" fn hfg_close(c: *mut hfg_client) {
    let _ = catch_unwind(AssertUnwindSafe(|| {
        // SAFETY: as `client`; a poisoned client is closed as well.
        if c.is_null() || !(c as usize).is_multiple_of(std::mem::align_of::<hfg_client>()) {
            return;
        }
        unsafe {
            if std::ptr::read(c as *const u64) != MAGIC {
                return;
            }
            (*c).magic = 0;
            drop(Box::from_raw(c));
        }
    }));
}

/// The library's version (static, NUL-terminated).
#[no_mangle]
pub extern "C" fn hfg_version() -> *const c_char {
    concat!(env!("CARGO_PKG_VERSION"), "\0").as_ptr() as *const c_char
}
