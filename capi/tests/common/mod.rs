//! Helpers of the C API tests: the real `hfguide` binary and the harness the `hfguide` tests
//! use (`tests/common/harness.rs`: spawned children killed on drop, polling, field and
//! telemetry readers), an in-process field publisher for malformed fields, safe wrappers of
//! the C entry points.
#![allow(dead_code)]

use std::ffi::{c_char, CStr, CString};
use std::path::{Path, PathBuf};
use std::time::Duration;

use hfguide::field::FieldBuf;
use hfguide::ipc::{self, FieldMeta, FieldPublisher, Names, Status};
use hfguide_capi as c;

#[path = "../../../tests/common/harness.rs"]
mod harness;

pub use harness::*;

/// The repository root.
pub fn root() -> PathBuf {
    Path::new(env!("CARGO_MANIFEST_DIR"))
        .parent()
        .expect("capi/ has a parent")
        .to_path_buf()
}

/// The target directory of this build profile (where `libhfguide_capi.so` is).
pub fn profile_dir() -> PathBuf {
    let exe = std::env::current_exe().expect("test executable");
    // target/<profile>/deps/<test>
    exe.parent()
        .and_then(Path::parent)
        .expect("target/<profile>")
        .to_path_buf()
}

/// The directory holding `libhfguide_capi.so`: beside the test executable (`deps/`, where
/// `cargo test` leaves the library it builds for the tests), else the profile directory
/// (where `cargo build` copies it).
pub fn lib_dir() -> PathBuf {
    let exe = std::env::current_exe().expect("test executable");
    match exe.parent() {
        Some(deps) if deps.join("libhfguide_capi.so").exists() => deps.to_path_buf(),
        _ => profile_dir(),
    }
}

/// The `hfguide` binary of this profile. `cargo test --workspace` builds it before any test
/// runs; alone, `cargo test -p hfguide-capi` needs `cargo build -p hfguide` first (a build
/// from inside the test would wait for the build lock that the running `cargo test` holds).
pub fn hfguide_bin() -> PathBuf {
    let bin = profile_dir().join("hfguide");
    assert!(
        bin.exists(),
        "{} is missing: run `cargo build -p hfguide` (or `cargo test --workspace`)",
        bin.display()
    );
    bin
}

/// A unique instance name per test.
pub fn unique(tag: &str) -> String {
    format!("c{}-{tag}", std::process::id())
}

/// A client of the C API, closed on drop.
pub struct Client(pub *mut c::hfg_client);

impl Client {
    /// `hfg_open`: the client or the error message.
    pub fn open(name: &str, scene: Option<&Path>, device: &str) -> Result<Client, String> {
        let name = CString::new(name).unwrap();
        let scene = scene.map(|p| CString::new(p.to_str().unwrap()).unwrap());
        let device = CString::new(device).unwrap();
        let mut err = [0 as c_char; 512];
        // SAFETY: valid strings and buffer.
        let p = unsafe {
            c::hfg_open(
                name.as_ptr(),
                scene.as_ref().map_or(std::ptr::null(), |s| s.as_ptr()),
                device.as_ptr(),
                err.as_mut_ptr(),
                err.len(),
            )
        };
        if p.is_null() {
            // SAFETY: hfg_open NUL-terminates err.
            Err(unsafe { CStr::from_ptr(err.as_ptr()) }
                .to_string_lossy()
                .into_owned())
        } else {
            Ok(Client(p))
        }
    }

    pub fn update(&self) -> u64 {
        // SAFETY: a live client.
        unsafe { c::hfg_update(self.0) }
    }

    pub fn dimension(&self) -> usize {
        // SAFETY: a live client.
        unsafe { c::hfg_dimension(self.0) }
    }

    pub fn gain(&self) -> f64 {
        // SAFETY: a live client.
        unsafe { c::hfg_gain(self.0) }
    }

    pub fn set_fade(&self, s: f64) -> i32 {
        // SAFETY: a live client.
        unsafe { c::hfg_set_fade(self.0, s) }
    }

    pub fn set_timeout(&self, s: f64) -> i32 {
        // SAFETY: a live client.
        unsafe { c::hfg_set_planner_timeout(self.0, s) }
    }

    /// (refused count, last message).
    pub fn refused(&self) -> (u64, String) {
        let mut msg = [0 as c_char; 512];
        // SAFETY: a live client and a buffer of its length.
        let n = unsafe { c::hfg_refused(self.0, msg.as_mut_ptr(), msg.len()) };
        // SAFETY: NUL-terminated by hfg_refused.
        (
            n,
            unsafe { CStr::from_ptr(msg.as_ptr()) }
                .to_string_lossy()
                .into_owned(),
        )
    }

    pub fn cspace(&self, q: &[f64], dq: &[f64], out: &mut [f64]) -> i32 {
        assert!(q.len() == dq.len() && q.len() <= out.len());
        // SAFETY: slices of at least d doubles.
        unsafe { c::hfg_cspace_force(self.0, q.as_ptr(), dq.as_ptr(), q.len(), out.as_mut_ptr()) }
    }

    /// `hfg_device_force`: (code, force, torque).
    pub fn device(
        &self,
        pos: &[f64; 3],
        rot: Option<&[f64; 9]>,
        vel: &[f64; 3],
        angvel: Option<&[f64; 3]>,
    ) -> (i32, [f64; 3], [f64; 3]) {
        let (mut f, mut t) = ([0.0; 3], [0.0; 3]);
        // SAFETY: arrays of the sizes the API reads and writes.
        let rc = unsafe {
            c::hfg_device_force(
                self.0,
                pos.as_ptr(),
                rot.map_or(std::ptr::null(), |r| r.as_ptr()),
                vel.as_ptr(),
                angvel.map_or(std::ptr::null(), |w| w.as_ptr()),
                f.as_mut_ptr(),
                t.as_mut_ptr(),
            )
        };
        (rc, f, t)
    }

    /// Updates until generation `g` is in use and guidance is at full gain.
    pub fn wait_for(&self, g: u64, limit: Duration) {
        until(limit, &format!("generation {g} at full gain"), || {
            (self.update() == g && self.gain() == 1.0).then_some(())
        });
    }
}

impl Drop for Client {
    fn drop(&mut self) {
        // SAFETY: a live client, closed once.
        unsafe { c::hfg_close(self.0) }
    }
}

/// A planner stand-in in this process: publishes fields (well-formed or not) and a
/// heartbeat on instance `names`.
pub struct TestPublisher {
    _node: iceoryx2::node::Node<ipc::Svc>,
    pub field: FieldPublisher,
    status: iceoryx2::port::publisher::Publisher<ipc::Svc, Status, ()>,
    pub serve_id: u64,
    beats: u64,
}

impl TestPublisher {
    pub fn new(names: &Names) -> TestPublisher {
        let node = ipc::node(names, "test-serve").unwrap();
        let service = ipc::field_service(&node, names).unwrap();
        let field = FieldPublisher::new(&service, 1 << 16).unwrap();
        let status = ipc::status_service(&node, names)
            .unwrap()
            .publisher_builder()
            .create()
            .unwrap();
        TestPublisher {
            _node: node,
            field,
            status,
            serve_id: 0x7e57,
            beats: 0,
        }
    }

    /// Sends a heartbeat (state ready) and connects new subscribers.
    pub fn beat(&mut self) {
        self.beats += 1;
        self.field.update_connections();
        let _ = self.status.send_copy(Status {
            serve_id: self.serve_id,
            heartbeat: self.beats,
            unix_ns: ipc::unix_ns(),
            state: ipc::STATE_READY,
            ..Default::default()
        });
    }

    /// The meta of generation `g` of `field` for `scene_hash`.
    pub fn meta(&self, field: &FieldBuf, g: u64, scene_hash: u64) -> FieldMeta {
        let view = field.view().unwrap();
        ipc::field_meta(self.serve_id, g, scene_hash, ipc::KIND_CSPACE, &view, 0.0)
    }

    /// Publishes a well-formed generation.
    pub fn publish(&mut self, field: &FieldBuf, g: u64, scene_hash: u64) {
        let meta = self.meta(field, g, scene_hash);
        self.field.publish(field, meta).unwrap();
        self.beat();
    }

    /// Publishes `bytes` with `meta` exactly as given.
    pub fn publish_raw(&mut self, bytes: &[u8], meta: &FieldMeta) {
        self.field.publish_raw(bytes, meta).unwrap();
        self.beat();
    }
}
