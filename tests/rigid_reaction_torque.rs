//! The rigid reaction's rotation part is the generalised force of roll/pitch/yaw (Jᵀ τ of
//! the parametrisation), checked against finite differences of the penetration depth at
//! orientations far from the identity (60° on each angle), for the guidance's
//! `RigidPenetration` and the sensor's `ToolMap::generalised` alike; and with several
//! contacts, the reaction of a peg turned in a tight hole turns it back, separates it, and
//! changes continuously as the peg crosses the hole's centre line; a face lying flat in a
//! wall is pushed straight out, and the slave's contact force acts at the face's middle;
//! a capsule lying along a wall likewise.

use hfguide::guidance::PenetrationModel;
use hfguide::scene::{Scene, Space};
use hfguide::sim::robot::physical;
use hfguide::sim::{ContactModel, RigidPenetration, ToolMap};
use hfguide::space::rigid::RigidSpace;
use hfguide::space::workspace::rotation_rpy;
use parry3d_f64::math::{Pose, Vector};
use parry3d_f64::query;

/// A 40 × 20 × 60 mm box above a plate (top at z = 0), roll, pitch and yaw each in
/// [30°, 90°] (60° at the centre), the box's centre height range placing its lowest corner
/// about 5 mm into the plate at the cube's centre.
fn scene(dir: &std::path::Path) -> Scene {
    let half = [0.02, 0.01, 0.03];
    let r = rotation_rpy(60f64.to_radians(), 60f64.to_radians(), 60f64.to_radians());
    let mut low = f64::INFINITY;
    for sx in [-1.0, 1.0] {
        for sy in [-1.0, 1.0] {
            for sz in [-1.0, 1.0] {
                let v = r * Vector::new(sx * half[0], sy * half[1], sz * half[2]);
                low = low.min(v.z);
            }
        }
    }
    let z = -low - 0.005;
    let text = format!(
        r#"kind = "rigid"
name = "tilted-box"
position_min = [-0.02, -0.02, {}]
position_max = [0.02, 0.02, {}]
roll_deg = [30.0, 90.0]
pitch_deg = [30.0, 90.0]
yaw_deg = [30.0, 90.0]
motion_resolution = 0.001
start = {{ position = [0.0, 0.0, {}], rpy_deg = [60.0, 60.0, 60.0] }}
goal = {{ position = [0.0, 0.0, {}], rpy_deg = [60.0, 60.0, 60.0] }}

[[part]]
shape = "box"
half_extents = [{}, {}, {}]

[[obstacle]]
shape = "box"
half_extents = [0.5, 0.5, 0.05]
position = [0.0, 0.0, -0.05]
"#,
        z - 0.02,
        z + 0.05,
        z + 0.045,
        z + 0.04,
        half[0],
        half[1],
        half[2]
    );
    let path = dir.join("tilted.toml");
    std::fs::write(&path, text).unwrap();
    Scene::load(&path).unwrap()
}

/// The deepest penetration (m) of the part at unit point `u`, straight from parry.
fn depth(space: &RigidSpace, u: &[f64]) -> f64 {
    let mut x = [0.0; 6];
    physical(&space.axes, u, &mut x);
    let pose = RigidSpace::pose(&x);
    let mut best: f64 = 0.0;
    for pc in &space.body.pieces {
        let pp: Pose = pose * pc.pose;
        for ob in space.obstacles.pieces() {
            if let Ok(Some(hit)) = query::contact(&pp, &*pc.shape, &ob.pose, &*ob.shape, 0.0) {
                best = best.max(-hit.dist);
            }
        }
    }
    best
}

#[test]
fn the_reaction_direction_is_minus_the_depth_gradient_at_60_degrees() {
    let dir = tempfile::tempdir().unwrap();
    let scene = scene(dir.path());
    let Space::Rigid(space) = &scene.space else {
        panic!("a rigid scene");
    };
    let pen = RigidPenetration::new(space.as_ref().clone());
    let mut rng = 5u64;
    let mut next = || {
        rng = rng
            .wrapping_mul(6364136223846793005)
            .wrapping_add(1442695040888963407);
        (rng >> 11) as f64 / (1u64 << 53) as f64
    };
    for trial in 0..10 {
        // Around 60° on each angle (±6°), the position near the centre.
        let u: Vec<f64> = (0..6)
            .map(|k| {
                if k < 2 {
                    0.4 + 0.2 * next()
                } else if k == 2 {
                    0.25
                } else {
                    0.45 + 0.1 * next()
                }
            })
            .collect();
        let d0 = depth(space, &u);
        assert!(d0 > 1e-3, "trial {trial}: not in contact ({d0})");
        let p = pen.penetration(&u).unwrap();
        let h = 1e-6;
        let mut grad = [0.0; 6];
        for k in 0..6 {
            let (mut a, mut b) = (u.clone(), u.clone());
            a[k] += h;
            b[k] -= h;
            grad[k] = (depth(space, &a) - depth(space, &b)) / (2.0 * h);
        }
        let len = grad.iter().map(|g| g * g).sum::<f64>().sqrt();
        for k in 0..6 {
            assert!(
                (p.direction[k] + grad[k] / len).abs() < 1e-5,
                "trial {trial}, axis {k}: direction {:?} vs −∇depth/|∇depth| {:?}",
                &p.direction[..6],
                grad.map(|g| -g / len)
            );
        }
        assert!(
            (p.depth - d0 / len).abs() < 1e-6 * (d0 / len),
            "C-space depth {} vs {}",
            p.depth,
            d0 / len
        );
    }
}

#[test]
fn the_sensor_torque_does_the_work_of_the_rotation_at_60_degrees() {
    let dir = tempfile::tempdir().unwrap();
    let scene = scene(dir.path());
    let Space::Rigid(space) = &scene.space else {
        panic!("a rigid scene");
    };
    let map = ToolMap::rigid(space.axes.clone(), 0.03);
    let u = [0.5, 0.5, 0.5, 0.5, 0.5, 0.5];
    let force = Vector::new(0.3, -0.7, 1.1);
    let torque = Vector::new(0.05, 0.02, -0.04);
    let mut g = [0.0; 6];
    map.generalised(&u, &force, &torque, &mut g);
    // Power: Σ G_k u̇_k = F · v + τ · ω for the part's motion, by central differences.
    let du = [0.1, -0.2, 0.3, 0.4, -0.5, 0.6];
    let h = 1e-6;
    let pose = |t: f64| {
        let ut: Vec<f64> = (0..6).map(|k| u[k] + t * du[k]).collect();
        map.part_pose(&ut)
    };
    let (a, b) = (pose(h), pose(-h));
    let v = (a.translation - b.translation) / (2.0 * h);
    let dr = a.rotation * b.rotation.inverse();
    let w = hfguide::guidance::arm::log(dr) / (2.0 * h);
    let work = force.dot(v) + torque.dot(w);
    let generalised: f64 = (0..6).map(|k| g[k] * du[k]).sum();
    assert!(
        (work - generalised).abs() < 1e-8 * work.abs().max(1e-3),
        "G·u̇ = {generalised}, F·v + τ·ω = {work}"
    );
}

/// A 0.16 × 0.16 × 0.60 peg through a 0.005-clearance square hole (half-width 0.085) in a
/// 0.1-thick plate of four boxes; the peg's centre within ±0.01 of the plate's, yaw in
/// [-20°, 20°], roll and pitch in [-5°, 5°].
/// The box peg in a hole 5 mm wider than it on each side.
fn tight_hole() -> RigidSpace {
    hole_with(
        r#"shape = "box"
half_extents = [0.08, 0.08, 0.30]"#,
    )
}

/// The turned-peg scene's plate with `part` (the TOML keys of its `[[part]]`).
fn hole_with(part: &str) -> RigidSpace {
    let dir = tempfile::tempdir().unwrap();
    let h = 0.085;
    let (wide, at) = ((1.5 - h) / 2.0, h + (1.5 - h) / 2.0);
    let text = format!(
        r#"kind = "rigid"
name = "turned-peg"
position_min = [-0.01, -0.01, -0.01]
position_max = [0.01, 0.01, 0.01]
roll_deg = [-5.0, 5.0]
pitch_deg = [-5.0, 5.0]
yaw_deg = [-20.0, 20.0]
motion_resolution = 0.001
start = {{ position = [0.0, 0.0, 0.005], rpy_deg = [0.0, 0.0, 0.0] }}
goal = {{ position = [0.0, 0.0, -0.005], rpy_deg = [0.0, 0.0, 0.0] }}

[[part]]
{part}

[[obstacle]]
shape = "box"
half_extents = [{wide}, 1.5, 0.05]
position = [-{at}, 0.0, 0.0]
[[obstacle]]
shape = "box"
half_extents = [{wide}, 1.5, 0.05]
position = [{at}, 0.0, 0.0]
[[obstacle]]
shape = "box"
half_extents = [{h}, {wide}, 0.05]
position = [0.0, -{at}, 0.0]
[[obstacle]]
shape = "box"
half_extents = [{h}, {wide}, 0.05]
position = [0.0, {at}, 0.0]
"#
    );
    let path = dir.path().join("turned.toml");
    std::fs::write(&path, text).unwrap();
    let Space::Rigid(space) = Scene::load(&path).unwrap().space else {
        panic!("a rigid scene");
    };
    space.as_ref().clone()
}

/// Unit point of the turned-peg scene: centre offset (m) and yaw (degrees).
fn turned(x: f64, y: f64, yaw_deg: f64) -> [f64; 6] {
    [
        0.5 + x / 0.02,
        0.5 + y / 0.02,
        0.5,
        0.5,
        0.5,
        0.5 + yaw_deg / 40.0,
    ]
}

#[test]
fn a_peg_turned_in_a_tight_hole_is_turned_back_and_separated() {
    let space = &tight_hole();
    let pen = RigidPenetration::new(space.clone());
    for yaw in [6.0, -6.0, 12.0] {
        // Every corner of the peg is in a wall: four contacts of equal depth.
        let u = turned(0.0, 0.0, yaw);
        let d0 = depth(space, &u);
        assert!(d0 > 1e-3, "yaw {yaw}: not in contact ({d0})");
        let p = pen.penetration(&u).unwrap();
        // The way out is to turn back, not to push the peg into one wall.
        assert!(
            p.direction[5] * yaw < 0.0 && p.direction[5].abs() > 0.999,
            "yaw {yaw}: direction {:?}",
            &p.direction[..6]
        );
        // The first-order step separates the peg up to second-order terms.
        let mut v = u;
        for k in 0..6 {
            v[k] += p.depth * p.direction[k];
        }
        let d1 = depth(space, &v);
        assert!(
            d1 < 0.05 * d0,
            "yaw {yaw}: depth {d0} -> {d1} after the step"
        );
    }
}

#[test]
fn the_reaction_of_a_turned_peg_changes_continuously_across_the_hole() {
    let space = &tight_hole();
    let pen = RigidPenetration::new(space.clone());
    // The deepest contact moves from one side of the hole to the other as the peg crosses
    // the centre line; the combined step must not jump with it.
    let steps = 200;
    let mut last: Option<[f64; 6]> = None;
    for i in 0..=steps {
        let x = -0.002 + 0.004 * i as f64 / steps as f64;
        let p = pen.penetration(&turned(x, 0.0, 8.0)).unwrap();
        let step: [f64; 6] = std::array::from_fn(|k| p.depth * p.direction[k]);
        if let Some(prev) = last {
            let jump = (0..6)
                .map(|k| (step[k] - prev[k]).powi(2))
                .sum::<f64>()
                .sqrt();
            assert!(
                jump < 0.05 * p.depth,
                "x = {x}: the step jumps by {jump} (its length {})",
                p.depth
            );
        }
        last = Some(step);
    }
}

/// Turns (degrees) of a contact configuration by a rounding error either way: which corner
/// of a flat contact is the deepest flips between them, the reaction must not.
const TINY_DEG: [f64; 5] = [0.0, 1e-12, -1e-12, 1e-9, -1e-9];

/// Asserts that `pen`'s step at `at(tiny)` is, for every tiny turn, a translation along the
/// unit axis `out` (x, y, z) without rotation, the same as without the turn.
fn assert_pushed_straight(
    pen: &RigidPenetration,
    at: impl Fn(f64) -> [f64; 6],
    out: [f64; 3],
    what: &str,
) {
    let level = pen.penetration(&at(0.0)).unwrap().direction;
    for tiny in TINY_DEG {
        let p = pen.penetration(&at(tiny)).unwrap();
        let along: f64 = (0..3).map(|k| p.direction[k] * out[k]).sum();
        assert!(
            along > 0.999 && p.direction[3..6].iter().all(|r| r.abs() < 1e-4),
            "{tiny:e}°: the contact turns the {what}: {:?}",
            &p.direction[..6]
        );
        assert!(
            (0..6).all(|k| (p.direction[k] - level[k]).abs() < 1e-4),
            "{tiny:e}°: {:?} against {:?} without the turn",
            &p.direction[..6],
            &level[..6]
        );
    }
}

/// Asserts that the slave's contact at `at(tiny)` is, for every tiny turn, more than 2 mm
/// deep, pushes along `out` and acts at the middle of the touching patch (no torque about
/// the part's centre).
fn assert_felt_at_the_middle(
    model: &ContactModel,
    map: &ToolMap,
    at: impl Fn(f64) -> [f64; 6],
    out: [f64; 3],
) {
    for tiny in TINY_DEG {
        let c = model.contact(map, &at(tiny), &[0.0; 6]);
        let along = c.force.x * out[0] + c.force.y * out[1] + c.force.z * out[2];
        assert!(c.depth > 2e-3 && along > 0.0, "{tiny:e}°: {c:?}");
        assert!(
            c.torque.length() < 1e-6 * c.force.length(),
            "{tiny:e}°: torque {:?} for force {:?}",
            c.torque,
            c.force
        );
    }
}

#[test]
fn a_box_lying_flat_in_the_plate_is_pushed_straight_out() {
    // The peg's side face 3 mm into the hole's +x wall, parallel to it (x = 0.008 of the
    // ±0.01 range puts the face at 0.088 against the wall at 0.085), then turned in yaw.
    let pen = RigidPenetration::new(tight_hole());
    assert_pushed_straight(&pen, |yaw| turned(0.008, 0.0, yaw), [-1.0, 0.0, 0.0], "peg");
}

#[test]
fn the_slave_feels_a_flat_contact_at_the_face_not_at_a_corner() {
    let space = &tight_hole();
    let model = ContactModel::rigid(space.clone(), 2000.0, 0.0);
    let map = ToolMap::rigid(space.axes.clone(), 0.03);
    // The side face 3 mm into the +x wall, over the plate's thickness: the force is −x and
    // acts at the middle of the touching patch, level with the part's centre.
    let at = |yaw| turned(0.008, 0.0, yaw);
    assert_felt_at_the_middle(&model, &map, at, [-1.0, 0.0, 0.0]);
}

/// Unit point of the turned-peg scene: centre offset x (m) and roll (degrees).
fn rolled(x: f64, roll_deg: f64) -> [f64; 6] {
    [0.5 + x / 0.02, 0.5, 0.5, 0.5 + roll_deg / 10.0, 0.5, 0.5]
}

#[test]
fn a_capsule_lying_along_a_wall_is_pushed_straight_out() {
    // A capsule of the peg's width upright in the hole, its side 3 mm into the +x wall
    // along the plate's whole thickness, then rolled: which end of the touching line is
    // the deepest flips, the step must not; the slave feels it at the line's middle.
    let space = &hole_with(
        r#"shape = "capsule"
radius = 0.08
half_length = 0.25"#,
    );
    let pen = RigidPenetration::new(space.clone());
    let at = |roll| rolled(0.008, roll);
    assert_pushed_straight(&pen, at, [-1.0, 0.0, 0.0], "capsule");
    let model = ContactModel::rigid(space.clone(), 2000.0, 0.0);
    let map = ToolMap::rigid(space.axes.clone(), 0.03);
    assert_felt_at_the_middle(&model, &map, at, [-1.0, 0.0, 0.0]);
}

#[test]
fn a_cylinder_along_a_wall_or_on_its_cap_is_pushed_straight_out() {
    // Its curved side 3 mm into the hole's +x wall along the plate's thickness: a line.
    let space = hole_with(
        r#"shape = "cylinder"
radius = 0.08
half_length = 0.25"#,
    );
    let pen = RigidPenetration::new(space);
    assert_pushed_straight(
        &pen,
        |roll| rolled(0.008, roll),
        [-1.0, 0.0, 0.0],
        "cylinder",
    );
    // Standing on a plate (top at z = 0), its cap 3 mm in (z = 0.097), then rolled:
    // pushed straight up, the force at the cap's centre.
    let path = concat!(
        env!("CARGO_MANIFEST_DIR"),
        "/tests/scenes/standing_cylinder.toml"
    );
    let Space::Rigid(space) = Scene::load(std::path::Path::new(path)).unwrap().space else {
        panic!("a rigid scene");
    };
    let at = |roll_deg: f64| {
        [
            0.5,
            0.5,
            (0.097 - 0.06) / 0.06,
            0.5 + roll_deg / 120.0,
            0.5,
            0.5,
        ]
    };
    let pen = RigidPenetration::new(space.as_ref().clone());
    assert_pushed_straight(&pen, at, [0.0, 0.0, 1.0], "cylinder on its cap");
    let model = ContactModel::rigid(space.as_ref().clone(), 2000.0, 0.0);
    let map = ToolMap::rigid(space.axes.clone(), 0.03);
    assert_felt_at_the_middle(&model, &map, at, [0.0, 0.0, 1.0]);
}
