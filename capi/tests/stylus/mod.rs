//! Stylus states of a joint-space scene for the C API tests: device poses that command the
//! tool poses of random joint configurations, as `hfg_device_force` takes them.
#![allow(dead_code)]

use hfguide::guidance::Mapping;
use hfguide::rng::SplitMix;
use hfguide::space::MAX_DIM;

/// One device state: position (m), row-major rotation, velocity (m/s), angular velocity.
pub type State = ([f64; 3], [f64; 9], [f64; 3], [f64; 3]);

/// Row-major R = Rz(yaw) Ry(pitch) Rx(roll).
pub fn rotation(roll: f64, pitch: f64, yaw: f64) -> [f64; 9] {
    let (sr, cr) = roll.sin_cos();
    let (sp, cp) = pitch.sin_cos();
    let (sy, cy) = yaw.sin_cos();
    [
        cy * cp,
        cy * sp * sr - sy * cr,
        cy * sp * cr + sy * sr,
        sy * cp,
        sy * sp * sr + cy * cr,
        sy * sp * cr - cy * sr,
        -sp,
        cp * sr,
        cp * cr,
    ]
}

/// `n` states of a joint-space `mapping`: the stylus pose of the tool at random joint
/// configurations within `spread` of `centre` (C-space units per axis), with small random
/// rates.
pub fn robot_states(
    mapping: &Mapping,
    centre: &[f64],
    spread: f64,
    n: usize,
    seed: u64,
) -> Vec<State> {
    let arm = mapping.arm().expect("a joint-space mapping");
    let d = arm.dimension();
    let mut rng = SplitMix(seed);
    (0..n)
        .map(|_| {
            let u: Vec<f64> = (0..d)
                .map(|k| (centre[k] + spread * (2.0 * rng.unit() - 1.0)).clamp(0.0, 1.0))
                .collect();
            let mut q = [0.0; MAX_DIM];
            arm.joints(&u, &mut q);
            let mut pose = [0.0; 6];
            arm.device_pose(&arm.tool_pose(&q[..arm.dof()]), &mut pose);
            let mut vel = [0.0; 3];
            let mut angvel = [0.0; 3];
            for k in 0..3 {
                vel[k] = 0.02 * (rng.unit() - 0.5);
                angvel[k] = 0.2 * (rng.unit() - 0.5);
            }
            (
                [pose[0], pose[1], pose[2]],
                rotation(pose[3], pose[4], pose[5]),
                vel,
                angvel,
            )
        })
        .collect()
}
