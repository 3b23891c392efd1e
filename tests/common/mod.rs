//! Helpers of the integration tests that run the real `hfguide` binary: where it and the
//! scenes are, and the process and shared-memory harness of [`harness`].
#![allow(dead_code)]

use std::path::PathBuf;

use hfguide::space::rigid::RigidSpace;

mod harness;

// Not every test uses the harness.
#[allow(unused_imports)]
pub use harness::*;

/// The `hfguide` binary of this build.
pub const BIN: &str = env!("CARGO_BIN_EXE_hfguide");

/// The repository root.
pub fn root() -> PathBuf {
    PathBuf::from(env!("CARGO_MANIFEST_DIR"))
}

/// The `hfguide` binary of this build.
pub fn hfguide_bin() -> PathBuf {
    PathBuf::from(BIN)
}

/// A shipped scene, `scenes/NAME`.
pub fn scene_path(name: &str) -> PathBuf {
    root().join("scenes").join(name)
}

/// A unique instance name per test process and tag.
pub fn unique(tag: &str) -> String {
    format!("t{}-{tag}", std::process::id())
}

/// The `n + 1` evenly spaced points of the straight segment from `a` to `b`, ends included.
pub fn segment_points<'a>(
    a: &'a [f64],
    b: &'a [f64],
    n: usize,
) -> impl Iterator<Item = Vec<f64>> + 'a {
    (0..=n).map(move |k| {
        let t = k as f64 / n as f64;
        a.iter().zip(b).map(|(x, y)| x + t * (y - x)).collect()
    })
}

/// r_max of a rigid part from its pieces' bounding spheres, computed here: how far a point
/// of the part lies from the part frame at most.
pub fn r_max(space: &RigidSpace) -> f64 {
    space
        .body
        .pieces
        .iter()
        .map(|p| {
            let bs = p.shape.compute_local_bounding_sphere();
            p.pose.transform_point(bs.center).length() + bs.radius
        })
        .fold(0.0, f64::max)
}
