//! The TX-90 URDF against the REFERENCE.md joint table: forward kinematics computed here
//! independently (nalgebra isometries from the table's numbers) matches the loaded chain,
//! and inverse kinematics round-trips.

use std::path::Path;

use nalgebra::{Isometry3, Translation3, UnitQuaternion, Vector3};

use hfguide::space::robot::Chain;
use parry3d_f64::math::{Pose, Vector};

fn urdf() -> Chain {
    Chain::load(&Path::new(env!("CARGO_MANIFEST_DIR")).join("scenes/robots/tx90.urdf")).unwrap()
}

/// The REFERENCE.md chain: origins (m) and axes, each relative to the previous joint frame.
fn reference_flange(q: &[f64]) -> Isometry3<f64> {
    let table: [([f64; 3], Vector3<f64>); 6] = [
        ([0.0, 0.0, 0.478], Vector3::z()),
        ([0.050, 0.0, 0.0], Vector3::y()),
        ([0.0, 0.050, 0.425], Vector3::y()),
        ([0.0, 0.0, 0.0], Vector3::z()),
        ([0.0, 0.0, 0.425], Vector3::y()),
        ([0.0, 0.0, 0.100], Vector3::z()),
    ];
    let mut t = Isometry3::identity();
    for ((o, axis), &qi) in table.iter().zip(q) {
        t *= Isometry3::from_parts(
            Translation3::new(o[0], o[1], o[2]),
            UnitQuaternion::from_axis_angle(&nalgebra::Unit::new_normalize(*axis), qi),
        );
    }
    t
}

fn close(p: &Pose, r: &Isometry3<f64>) -> (f64, f64) {
    let dp = (Vector3::new(p.translation.x, p.translation.y, p.translation.z)
        - r.translation.vector)
        .norm();
    let q = UnitQuaternion::from_quaternion(nalgebra::Quaternion::new(
        p.rotation.w,
        p.rotation.x,
        p.rotation.y,
        p.rotation.z,
    ));
    (dp, q.angle_to(&r.rotation))
}

#[test]
fn chain_has_the_reference_joints_and_limits() {
    let c = urdf();
    assert_eq!(c.dof(), 6);
    let limits_deg = [
        (-180.0, 180.0),
        (-130.0, 147.5),
        (-145.0, 145.0),
        (-270.0, 270.0),
        (-115.0, 140.0),
        (-270.0, 270.0),
    ];
    for (j, (lo, hi)) in c.joints.iter().zip(limits_deg) {
        assert!((j.lower.to_degrees() - lo).abs() < 1e-4, "{} lower", j.name);
        assert!((j.upper.to_degrees() - hi).abs() < 1e-4, "{} upper", j.name);
    }
    // Zero position: the arm straight up, flange at (0.05, 0.05, 1.428).
    let f = c.flange_pose(&Pose::IDENTITY, &[0.0; 6]);
    assert!((f.translation - Vector::new(0.05, 0.05, 1.428)).length() < 1e-12);
}

#[test]
fn forward_kinematics_matches_the_reference_chain() {
    let c = urdf();
    let known: [[f64; 6]; 4] = [
        [0.0, 90.0, 0.0, 0.0, 0.0, 0.0],
        [90.0, 0.0, 90.0, 0.0, 90.0, 0.0],
        [30.0, -45.0, 120.0, 60.0, -30.0, 200.0],
        [-170.0, 140.0, -140.0, -260.0, 135.0, -260.0],
    ];
    for q in known {
        let q: Vec<f64> = q.iter().map(|x| x.to_radians()).collect();
        let (dp, dr) = close(&c.flange_pose(&Pose::IDENTITY, &q), &reference_flange(&q));
        assert!(dp < 1e-12 && dr < 1e-9, "q = {q:?}: {dp} m, {dr} rad");
    }
    // One by hand: J2 = 90° lays the arm along +x: flange at (0.05 + 0.95, 0.05, 0.478).
    let f = c.flange_pose(
        &Pose::IDENTITY,
        &[0.0, 90f64.to_radians(), 0.0, 0.0, 0.0, 0.0],
    );
    assert!((f.translation - Vector::new(1.0, 0.05, 0.478)).length() < 1e-12);
    let mut s = hfguide::rng::Lcg(7);
    for _ in 0..200 {
        let q: Vec<f64> = c
            .joints
            .iter()
            .map(|j| j.lower + s.unit() * (j.upper - j.lower))
            .collect();
        let (dp, dr) = close(&c.flange_pose(&Pose::IDENTITY, &q), &reference_flange(&q));
        assert!(dp < 1e-12 && dr < 1e-9);
    }
}

#[test]
fn inverse_kinematics_round_trips() {
    let c = urdf();
    let lo: Vec<f64> = c.joints.iter().map(|j| j.lower).collect();
    let hi: Vec<f64> = c.joints.iter().map(|j| j.upper).collect();
    let tcp = Pose::from_translation(Vector::new(0.0, 0.0, 0.12));
    let mut s = hfguide::rng::Lcg(11);
    let mut solved = 0;
    for _ in 0..50 {
        // Away from the limits and from the wrist singularity (J5 = 0).
        let q: Vec<f64> = (0..6)
            .map(|i| {
                let x = lo[i] * 0.7 + s.unit() * (hi[i] - lo[i]) * 0.7;
                if i == 4 && x.abs() < 0.2 {
                    0.5
                } else {
                    x
                }
            })
            .collect();
        let target = c.flange_pose(&Pose::IDENTITY, &q) * tcp;
        // Seed: the answer perturbed by up to ±0.3 rad per joint.
        let seed: Vec<f64> = q.iter().map(|x| x + 0.6 * (s.unit() - 0.5)).collect();
        let (sol, residual) = c.ik(&Pose::IDENTITY, &tcp, &target, &seed, &lo, &hi);
        let reached = c.flange_pose(&Pose::IDENTITY, &sol) * tcp;
        if residual < 1e-9 {
            solved += 1;
            assert!((reached.translation - target.translation).length() < 1e-8);
            // glam's angle_between is acos-based: ~1e-8 resolution near zero.
            assert!(reached.rotation.angle_between(target.rotation) < 1e-6);
            assert!(sol
                .iter()
                .zip(lo.iter().zip(&hi))
                .all(|(x, (l, h))| l <= x && x <= h));
        }
    }
    assert!(solved >= 48, "IK solved only {solved} of 50 targets");
}
