//! The motion a rigid part's local planner checks is the straight C-space segment, the one
//! that the path, path guidance and the simulated operator follow: position and roll,
//! pitch, yaw linear. A segment whose roll-pitch-yaw line collides is rejected even where
//! the shortest rotation between its ends (slerp) is free, and segments the checker
//! accepts hold up when re-checked here independently along that line at ε/8. (Planned
//! paths of the shipped 6-dof scenes are re-checked the same way in workspace_scenes.rs.)

mod common;

use std::path::{Path, PathBuf};

use nalgebra::{Isometry3, Translation3, UnitQuaternion};
use parry3d_f64::math::{Pose, Rotation, Vector};
use parry3d_f64::query::{contact, intersection_test};

use hfguide::rng::SplitMix;
use hfguide::scene::{Scene, Space};
use hfguide::space::rigid::RigidSpace;

use common::r_max;

fn load(name: &str) -> Scene {
    let path: PathBuf = Path::new(env!("CARGO_MANIFEST_DIR"))
        .join("scenes")
        .join(name);
    Scene::load(&path).unwrap()
}

fn rigid(scene: &Scene) -> &RigidSpace {
    match &scene.space {
        Space::Rigid(s) => s,
        _ => panic!("{} is not rigid", scene.name),
    }
}

/// Pose of physical (x, y, z, roll, pitch, yaw in radians) by nalgebra: Rz Ry Rx.
fn pose_of(p: &[f64]) -> Pose {
    let iso = Isometry3::from_parts(
        Translation3::new(p[0], p[1], p[2]),
        UnitQuaternion::from_euler_angles(p[3], p[4], p[5]),
    );
    let q = iso.rotation.quaternion();
    Pose::from_parts(
        Vector::new(p[0], p[1], p[2]),
        Rotation::from_xyzw(q.i, q.j, q.k, q.w).normalize(),
    )
}

/// Whether the part at `pose` meets an obstacle: every piece against every obstacle.
fn collides(space: &RigidSpace, pose: &Pose) -> bool {
    space.body.pieces.iter().any(|pc| {
        let at = *pose * pc.pose;
        space.obstacles.pieces().iter().any(|ob| {
            intersection_test(&at, &*pc.shape, &ob.pose, &*ob.shape)
                .unwrap()
                .intersecting
        })
    })
}

/// The deepest penetration of the part at `pose` into an obstacle (0 when free); EPA's
/// depth, which is never more than the true one.
fn depth(space: &RigidSpace, pose: &Pose) -> f64 {
    let mut deepest: f64 = 0.0;
    for pc in &space.body.pieces {
        let at = *pose * pc.pose;
        for ob in space.obstacles.pieces() {
            if let Ok(Some(c)) = contact(&at, &*pc.shape, &ob.pose, &*ob.shape, 0.0) {
                deepest = deepest.max(-c.dist);
            }
        }
    }
    deepest
}

/// The configurations along the roll-pitch-yaw line from `a` to `b` (physical), stepped
/// so that no point of the part moves more than `eps` between two of them.
fn line(space: &RigidSpace, a: &[f64], b: &[f64], eps: f64) -> Vec<Vec<f64>> {
    let dp = (0..3).map(|i| (b[i] - a[i]).powi(2)).sum::<f64>().sqrt();
    let da: f64 = (3..6).map(|i| (b[i] - a[i]).abs()).sum();
    let n = (((dp + r_max(space) * da) / eps).ceil() as usize).max(1);
    (0..=n)
        .map(|k| {
            let t = k as f64 / n as f64;
            (0..6).map(|i| a[i] + t * (b[i] - a[i])).collect()
        })
        .collect()
}

/// The first colliding configuration along the roll-pitch-yaw line at `eps`.
fn first_hit_on_line(space: &RigidSpace, a: &[f64], b: &[f64], eps: f64) -> Option<Vec<f64>> {
    line(space, a, b, eps)
        .into_iter()
        .find(|p| collides(space, &pose_of(p)))
}

/// Whether the slerp between the ends of `a`–`b` (physical) collides, stepped as above
/// with the geodesic angle.
fn slerp_collides(space: &RigidSpace, a: &[f64], b: &[f64], eps: f64) -> bool {
    let (pa, pb) = (pose_of(a), pose_of(b));
    let bound = (pa.translation - pb.translation).length()
        + r_max(space) * pa.rotation.angle_between(pb.rotation);
    let n = ((bound / eps).ceil() as usize).max(1);
    (0..=n).any(|k| {
        let t = k as f64 / n as f64;
        let pose = Pose::from_parts(
            pa.translation.lerp(pb.translation, t),
            pa.rotation.slerp(pb.rotation, t).normalize(),
        );
        collides(space, &pose)
    })
}

#[test]
fn a_roll_through_the_flat_pose_is_rejected_where_slerp_would_pass() {
    let scene = load("peg_se3.toml");
    let space = rigid(&scene);
    let ws = scene.workspace().unwrap();
    let eps = space.epsilon / 8.0;
    // The peg stands in the hole, nearly upside down; rolling from -170° to +170° along
    // the C-space segment lays it flat (roll ±90°) across the plate, while the shortest
    // rotation between the two ends turns it 20° through upside down.
    let a = [0.0, 0.0, 0.0, (-170.0f64).to_radians(), 0.0, 0.0];
    let b = [0.0, 0.0, 0.0, 170.0f64.to_radians(), 0.0, 0.0];
    assert!(!collides(space, &pose_of(&a)) && !collides(space, &pose_of(&b)));
    assert!(first_hit_on_line(space, &a, &b, eps).is_some());
    assert!(!slerp_collides(space, &a, &b, eps));
    let (ua, ub) = (space.axes.unit(&a), space.axes.unit(&b));
    assert!(!ws.motion_free_within(&ua, &ub, space.epsilon));
    // The same 20° turn about upright, -10° to 10°, is free on the line and accepted.
    let c = [0.0, 0.0, 0.0, (-10.0f64).to_radians(), 0.0, 0.0];
    let d = [0.0, 0.0, 0.0, 10.0f64.to_radians(), 0.0, 0.0];
    assert!(first_hit_on_line(space, &c, &d, eps).is_none());
    assert!(ws.motion_free_within(&space.axes.unit(&c), &space.axes.unit(&d), space.epsilon));
}

/// Random segments of the SE(3) pegs: along every segment the checker accepts, re-checked
/// here on the roll-pitch-yaw line at ε/8, the part penetrates no obstacle deeper than ε/2
/// (each configuration of the line lies within ε/2 of one the checker found free, so a
/// deeper penetration of these convex pieces would have shown there); the checker rejects
/// a good share of the segments, among them some whose slerp is free.
#[test]
fn accepted_segments_are_free_along_the_cspace_line() {
    for file in ["peg_se3.toml", "bench/peg_se3_tight.toml"] {
        let scene = load(file);
        let space = rigid(&scene);
        let ws = scene.workspace().unwrap();
        let eps = space.epsilon / 8.0;
        let mut rng = SplitMix::new(7);
        let (mut accepted, mut grazing, mut rejected, mut rejected_slerp_free) = (0, 0, 0, 0);
        let mut tries = 0;
        while accepted + rejected < 400 {
            tries += 1;
            assert!(tries < 100_000, "{file}: too few free segment ends");
            // Centres near the hole; long turns.
            let mut ua: Vec<f64> = (0..6).map(|_| rng.unit()).collect();
            ua[0] = rng.range(0.35, 0.65);
            ua[1] = rng.range(0.35, 0.65);
            ua[2] = rng.range(0.4, 0.6);
            let ub: Vec<f64> = ua
                .iter()
                .enumerate()
                .map(|(k, &x)| {
                    let step = if k < 3 { 0.05 } else { 0.4 };
                    (x + rng.range(-step, step)).clamp(0.0, 1.0)
                })
                .collect();
            if !ws.free_at(&ua) || !ws.free_at(&ub) {
                continue;
            }
            let (a, b) = (space.axes.physical(&ua), space.axes.physical(&ub));
            if ws.motion_free_within(&ua, &ub, space.epsilon) {
                accepted += 1;
                let deepest = line(space, &a, &b, eps)
                    .iter()
                    .map(|p| depth(space, &pose_of(p)))
                    .fold(0.0, f64::max);
                assert!(
                    deepest <= space.epsilon / 2.0 * (1.0 + 1e-9),
                    "{file}: accepted {a:?} -> {b:?} penetrates {deepest} m"
                );
                if first_hit_on_line(space, &a, &b, eps).is_some() {
                    grazing += 1;
                }
            } else {
                rejected += 1;
                if !slerp_collides(space, &a, &b, eps) {
                    rejected_slerp_free += 1;
                }
            }
        }
        eprintln!(
            "{file}: {accepted} accepted ({grazing} grazing an obstacle between checks), \
             {rejected} rejected ({rejected_slerp_free} with a free slerp)"
        );
        assert!(
            accepted >= 40 && rejected >= 40,
            "{file}: {accepted} / {rejected}"
        );
        assert!(rejected_slerp_free > 0, "{file}");
    }
}
