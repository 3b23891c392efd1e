//! The 6-dof scene kinds (`rigid`, `robot`): every shipped workspace scene plans to a path
//! that an independent check in this file finds collision-free at a finer resolution than
//! the planner's, and `path_physical` agrees with the path.
//!
//! The independent check interpolates `path_physical` itself along the straight C-space
//! segment (nalgebra: position and roll, pitch, yaw linearly for the part, joints linearly
//! for the robot), bounds the displacement with its own numbers
//! (r_max from the shapes' bounding spheres, the robot's lever arms from the REFERENCE.md
//! offsets), steps at ε/8 and tests every moving piece against every obstacle with parry,
//! with no broad phase.

mod common;

use std::path::{Path, PathBuf};

use nalgebra::{Isometry3, Translation3, UnitQuaternion};
use parry3d_f64::math::{Pose, Rotation, Vector};
use parry3d_f64::query::intersection_test;

use hfguide::plan::planner::{Outcome, Planner};
use hfguide::report::plan_json::PlanRecord;
use hfguide::scene::{Scene, Space};

fn scene_path(name: &str) -> PathBuf {
    Path::new(env!("CARGO_MANIFEST_DIR"))
        .join("scenes")
        .join(name)
}

fn plan(scene: &Scene) -> PlanRecord {
    let mut planner = Planner::new(scene, scene.planner.clone());
    match planner.plan(&mut |_| {}).unwrap() {
        Outcome::Solved(plan) => PlanRecord::new(scene, planner.tree(), &plan, false),
        other => panic!("{}: {other:?}", scene.name),
    }
}

fn to_pose(iso: &Isometry3<f64>) -> Pose {
    let t = iso.translation.vector;
    let q = iso.rotation.quaternion();
    Pose::from_parts(
        Vector::new(t.x, t.y, t.z),
        Rotation::from_xyzw(q.i, q.j, q.k, q.w).normalize(),
    )
}

/// Every obstacle, brute force, against pieces given in world poses.
fn collides(scene: &Scene, pieces: &[(Pose, hfguide::space::workspace::Piece)]) -> bool {
    let ws = scene.workspace().unwrap();
    pieces.iter().any(|(pose, piece)| {
        ws.obstacles().iter().any(|ob| {
            intersection_test(pose, &*piece.shape, &ob.pose, &*ob.shape)
                .unwrap()
                .intersecting
        })
    })
}

fn rigid_pose(p: &[f64]) -> Isometry3<f64> {
    Isometry3::from_parts(
        Translation3::new(p[0], p[1], p[2]),
        UnitQuaternion::from_euler_angles(p[3].to_radians(), p[4].to_radians(), p[5].to_radians()),
    )
}

fn check_rigid(scene: &Scene, record: &PlanRecord) {
    let Space::Rigid(space) = &scene.space else {
        unreachable!()
    };
    let phys = record.path_physical.as_ref().expect("path_physical");
    let r_max = common::r_max(space);
    let eps = space.epsilon / 8.0;
    let mut checks = 0usize;
    for w in phys.windows(2) {
        // |Δp| + r_max Σ|Δangle|: the geodesic angle between Rz Ry Rx products is at most
        // the sum of the angle differences.
        let dp = (0..3)
            .map(|i| (w[1][i] - w[0][i]).powi(2))
            .sum::<f64>()
            .sqrt();
        let da: f64 = (3..6).map(|i| (w[1][i] - w[0][i]).to_radians().abs()).sum();
        let bound = dp + r_max * da;
        let n = ((bound / eps).ceil() as usize).max(1);
        for k in 0..=n {
            let t = k as f64 / n as f64;
            let p: Vec<f64> = (0..6).map(|i| w[0][i] + t * (w[1][i] - w[0][i])).collect();
            let pose = to_pose(&rigid_pose(&p));
            let pieces: Vec<_> = space
                .body
                .pieces
                .iter()
                .map(|p| (pose * p.pose, p.clone()))
                .collect();
            assert!(
                !collides(scene, &pieces),
                "{}: collision at t = {t} between {:?} and {:?}",
                scene.name,
                w[0],
                w[1]
            );
            checks += 1;
        }
    }
    assert!(checks > phys.len());
}

fn check_robot(scene: &Scene, record: &PlanRecord) {
    let Space::Robot(space) = &scene.space else {
        unreachable!()
    };
    let ws = scene.workspace().unwrap();
    let phys = record.path_physical.as_ref().expect("path_physical");
    // Lever arms from REFERENCE.md: J1..J6 to the tool tip, as sums of the offsets out
    // from each joint plus the tool (0.12 m) and a link radius (0.12 m), generously.
    let offsets = [
        0.478,
        0.05,
        (0.05f64.powi(2) + 0.425f64.powi(2)).sqrt(),
        0.0,
        0.425,
        0.1,
    ];
    let lever: Vec<f64> = (0..6)
        .map(|j| offsets[j + 1..].iter().sum::<f64>() + 0.12 + 0.12)
        .collect();
    let eps = space.epsilon / 8.0;
    for w in phys.windows(2) {
        let bound: f64 = (0..6)
            .map(|j| (w[1][j] - w[0][j]).to_radians().abs() * lever[j])
            .sum();
        let n = ((bound / eps).ceil() as usize).max(1);
        for k in 0..=n {
            let t = k as f64 / n as f64;
            let q: Vec<f64> = (0..6).map(|j| w[0][j] + t * (w[1][j] - w[0][j])).collect();
            let u = space
                .axes
                .unit(&q.iter().map(|x| x.to_radians()).collect::<Vec<_>>());
            // Links 1.. (the base never moves; it stands on the table).
            let moving: Vec<_> = ws
                .body_at(&u)
                .into_iter()
                .skip(space.chain.links[0].len())
                .collect();
            assert!(
                !collides(scene, &moving),
                "{}: collision at q = {q:?}",
                scene.name
            );
            assert!(
                ws.free_at(&u),
                "{}: self-collision at q = {q:?}",
                scene.name
            );
        }
    }
}

fn check_scene(file: &str) {
    let scene = Scene::load(&scene_path(file)).unwrap();
    assert_eq!(scene.dimension, 6, "{file}");
    let record = plan(&scene);
    let phys = record.path_physical.as_ref().unwrap();
    let ws = scene.workspace().unwrap();
    assert_eq!(phys.len(), record.path.len());
    for (q, p) in record.path.iter().zip(phys) {
        let again = ws.physical(q);
        assert!(again.iter().zip(p).all(|(a, b)| (a - b).abs() < 1e-9));
    }
    assert_eq!(record.path.first().unwrap(), &scene.start);
    assert_eq!(record.path.last().unwrap(), &scene.goal);
    // The planner's own fine re-check agrees.
    scene.recheck_path(&record.path).unwrap();
    match scene.kind() {
        "rigid" => check_rigid(&scene, &record),
        "robot" => check_robot(&scene, &record),
        other => panic!("{other}"),
    }
    // Serialised: the schema keeps its keys and adds path_physical.
    let json = serde_json::to_value(&record).unwrap();
    assert!(json.get("path_physical").is_some() && json.get("cells").is_some());
}

#[test]
fn peg_in_hole_plans_a_valid_path() {
    check_scene("peg_in_hole.toml");
}

#[test]
fn bend_corridor_3d_plans_a_valid_path() {
    check_scene("bend_corridor_3d.toml");
}

#[test]
fn the_medium_peg_plans_a_valid_path_at_default_settings() {
    check_scene("peg_se3.toml");
}

#[test]
fn tx90_fixture_plans_a_valid_path() {
    check_scene("tx90_fixture.toml");
}

#[test]
fn start_and_goal_are_given_in_physical_units() {
    let scene = Scene::load(&scene_path("peg_in_hole.toml")).unwrap();
    let ws = scene.workspace().unwrap();
    let s = ws.physical(&scene.start);
    let want = [0.010, -0.008, 0.075, 18.0, -12.0, 8.0];
    assert!(
        s.iter().zip(want).all(|(a, b)| (a - b).abs() < 1e-9),
        "{s:?}"
    );
    // The goal tool pose of the TX-90 scene is reached by the IK solution.
    let scene = Scene::load(&scene_path("tx90_fixture.toml")).unwrap();
    let Space::Robot(space) = &scene.space else {
        unreachable!()
    };
    let q = space.joints(&scene.goal);
    let tip = space.tool_pose(&q);
    assert!((tip.translation - Vector::new(0.55, 0.30, 0.05)).length() < 1e-6);
    assert!((tip.rotation * Vector::Z - Vector::new(0.0, 0.0, -1.0)).length() < 1e-6);
}

#[test]
fn motion_check_respects_the_physical_resolution() {
    // A part passing through a thin wall is caught whatever the number of unit-cube steps.
    let text = include_str!("scenes/thin_wall.toml");
    let scene = Scene::parse(text, Path::new("wall.toml")).unwrap();
    assert_eq!(scene.dimension, 4);
    let ws = scene.workspace().unwrap();
    assert!(ws.free_at(&scene.start) && ws.free_at(&scene.goal));
    assert!(!ws.motion_free_within(&scene.start, &scene.goal, 0.001));
    // Rotation alone, far from the wall: free.
    let mut turned = scene.start.clone();
    turned[3] = 1.0;
    assert!(ws.motion_free_within(&scene.start, &turned, 0.001));
}
