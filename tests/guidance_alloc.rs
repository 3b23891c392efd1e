//! Zero heap allocations per guidance query (STYLE.md: no allocation on the haptic path),
//! shown with a counting global allocator. Only the measuring thread's allocations are
//! counted (a thread-local switch), so that other threads — the test harness, rayon's
//! workers winding down after the field was built — cannot disturb the count.

mod alloc;
mod common;

use std::path::Path;

use hfguide::field::Synthetic;
use hfguide::guidance::{
    active, BoxPenetration, Device, Forces, Guide, Hip, Mapping, PenetrationModel,
};
use hfguide::rng::SplitMix;
use hfguide::scene::{Scene, Space};
use hfguide::space::MAX_DIM;

#[test]
fn a_guidance_query_allocates_nothing() {
    for d in [2usize, 3, 6] {
        let field = Synthetic {
            dimension: d,
            coarse: 2,
            fine: (14 / d).min(8) as u8,
            band: 0.04,
            random_split: 0.2,
            seed: 5,
            start: vec![0.1; d],
            goal: vec![0.9; d],
        }
        .build()
        .unwrap();
        let view = field.view().unwrap();
        let boxes = vec![hfguide::space::boxes::AaBox {
            min: vec![0.4; d],
            max: vec![0.6; d],
        }];
        let pen = BoxPenetration::new(d, &boxes, true);
        let device = Device::premium();
        let mapping = if d == 6 {
            Mapping::rigid(&device)
        } else {
            Mapping::point(&device, d)
        };
        let guide = Guide::new(device, mapping);
        let mut state = guide.state();
        let mut out = Forces::default();
        let mut rng = SplitMix(9);
        let hips: Vec<Hip> = (0..20_000)
            .map(|k| {
                let mut h = Hip::at(&[0.0; 8]);
                for i in 0..d {
                    h.position[i] = if k % 97 == 0 {
                        f64::NAN
                    } else {
                        -0.1 + 1.2 * rng.unit()
                    };
                    h.velocity[i] = rng.unit() - 0.5;
                }
                h
            })
            .collect();
        let (sum, allocations, _) = alloc::counted(|| {
            let mut sum = 0.0;
            for hip in &hips {
                guide.query(
                    &view,
                    &mut state,
                    hip,
                    Some(&pen as &dyn PenetrationModel),
                    &mut out,
                );
                sum += out.wrench[0];
            }
            sum
        });
        assert!(sum.is_finite());
        assert_eq!(
            allocations,
            0,
            "d = {d}: {} allocations in {} queries",
            allocations,
            hips.len()
        );
        println!("d = {d}: 0 allocations in {} queries", hips.len());
    }
}

/// A robot scene's tick: the stylus pose through the task frame and the master's inverse
/// kinematics (`Hip::from_device`, seeded at the last HIP), then the query with the links'
/// contact torques as the reaction. Stylus poses come from random joint configurations
/// (a third of them with a link in the table or the fixture, so that the contact path runs
/// too) plus a small random offset, with random rates.
#[test]
fn a_robot_scene_tick_with_its_inverse_kinematics_allocates_nothing() {
    let path = Path::new(env!("CARGO_MANIFEST_DIR")).join("scenes/tx90_fixture.toml");
    let scene = Scene::load(&path).unwrap();
    let Space::Robot(space) = &scene.space else {
        panic!("a robot scene");
    };
    let d = scene.dimension;
    let field = common::synthetic_field_of(&scene);
    let view = field.view().unwrap();
    let contacts = hfguide::sim::mapping::contacts(&scene);
    for device in [Device::omni(), Device::premium()] {
        let mapping = hfguide::sim::mapping::for_scene(&scene, &device).unwrap();
        let arm = mapping.arm().unwrap();
        let mut rng = SplitMix(21);
        let (mut poses, mut colliding) = (Vec::new(), 0);
        while poses.len() < 3000 {
            let u: Vec<f64> = (0..d).map(|_| rng.unit()).collect();
            let hit = space.collision(&space.joints(&u)).is_some();
            if hit && colliding * 3 >= poses.len() {
                continue;
            }
            colliding += hit as usize;
            let mut q = [0.0; MAX_DIM];
            arm.joints(&u, &mut q);
            let mut pose = [0.0; 6];
            arm.device_pose(&arm.tool_pose(&q[..arm.dof()]), &mut pose);
            let mut rate = [0.0; 6];
            for k in 0..6 {
                pose[k] += 0.002 * (rng.unit() - 0.5);
                rate[k] = 0.05 * (rng.unit() - 0.5);
            }
            poses.push((pose, rate));
        }
        let guide = Guide::new(device.clone(), mapping.clone());
        let mut state = guide.state();
        let mut out = Forces::default();
        let mut last = Hip::at(&scene.start);
        let ((sum, reacted), allocations, _) = alloc::counted(|| {
            let (mut sum, mut reacted) = (0.0, 0);
            for (pose, rate) in &poses {
                let (hip, _) = Hip::from_device(&mapping, pose, rate, &last);
                guide.query(&view, &mut state, &hip, Some(contacts.as_ref()), &mut out);
                last = hip;
                sum += out.wrench[0];
                reacted += (out.active & active::REACTION != 0) as usize;
            }
            (sum, reacted)
        });
        assert!(sum.is_finite());
        assert!(
            reacted > 100,
            "{}: only {reacted} ticks felt a link contact",
            device.name
        );
        assert_eq!(
            allocations,
            0,
            "{}: {allocations} allocations in {} ticks",
            device.name,
            poses.len()
        );
        println!(
            "{}: 0 allocations in {} robot ticks ({reacted} with contact)",
            device.name,
            poses.len()
        );
    }
}

/// The reaction model of the rigid scene at `scene` (relative to the repository).
fn rigid_reaction(scene: &str) -> hfguide::sim::RigidPenetration {
    let path = Path::new(env!("CARGO_MANIFEST_DIR")).join(scene);
    let scene = Scene::load(&path).unwrap();
    let Space::Rigid(space) = &scene.space else {
        panic!("a rigid scene");
    };
    hfguide::sim::RigidPenetration::new(space.as_ref().clone())
}

/// Asserts that `pen` answers `points` without allocating, a third or more of them in
/// contact. The model answers once before anything is counted.
fn reaction_allocates_nothing(pen: &hfguide::sim::RigidPenetration, points: &[[f64; 6]]) {
    pen.penetration(&points[0]);
    let (hits, allocations, _) = alloc::counted(|| {
        points
            .iter()
            .filter(|u| pen.penetration(&u[..]).is_some())
            .count()
    });
    assert!(
        hits * 3 >= points.len(),
        "only {hits} of {} in contact",
        points.len()
    );
    assert_eq!(
        allocations,
        0,
        "{allocations} allocations in {} queries",
        points.len()
    );
}

/// `first`, then 4999 configurations uniform in the unit cube.
fn random_after(first: [f64; 6], seed: u64) -> Vec<[f64; 6]> {
    let mut rng = SplitMix(seed);
    std::iter::once(first)
        .chain((1..5000).map(|_| std::array::from_fn(|_| rng.unit())))
        .collect()
}

/// A rigid scene's reaction (every overlapping point of the part's boxes with the plate's,
/// the faces' corners included, and the separating step) over configurations of which a
/// third or more are in contact, on a model that has answered once.
#[test]
fn a_rigid_scenes_reaction_allocates_nothing() {
    let pen = rigid_reaction("scenes/peg_se3.toml");
    let mut rng = SplitMix(33);
    let points: Vec<[f64; 6]> = (0..5000)
        .map(|k| {
            let mut u = [0.0; 6];
            for (i, x) in u.iter_mut().enumerate() {
                *x = rng.unit();
                if i == 2 {
                    // Centre heights within the part's half-length of the plate.
                    *x = 0.35 + 0.3 * *x;
                }
            }
            if k % 5 == 0 {
                // Lying flat on the plate (pitch 90°), its side face 3 mm below the plate's
                // top (z = 0.05 + 0.08 - 0.003): face to face, away from the hole.
                u = [
                    0.6 + 0.2 * rng.unit(),
                    0.2 + 0.6 * rng.unit(),
                    0.5 + (0.05 + 0.08 - 0.003) / 2.0,
                    0.5,
                    1.0,
                    0.5,
                ];
            }
            u
        })
        .collect();
    for u in points.iter().step_by(5) {
        assert!(pen.penetration(u).is_some(), "{u:?} lies flat but is free");
    }
    reaction_allocates_nothing(&pen, &points);
}

#[test]
fn a_capsules_reaction_allocates_nothing() {
    // The rod of the 3-d bend corridor, level along the horizontal duct (pitch 0), 2 mm
    // into its ceiling (z = 0.06): its line contacts go through the kept manifold.
    let pen = rigid_reaction("scenes/bend_corridor_3d.toml");
    let level = [0.5, 0.5, (0.06 - 0.01 + 0.002 - 0.02) / 0.24, 0.5, 0.9, 0.5];
    assert!(pen.penetration(&level).is_some());
    reaction_allocates_nothing(&pen, &random_after(level, 34));
}

#[test]
fn a_cylinders_reaction_allocates_nothing() {
    // Upright with its cap 3 mm in the plate (z = 0.097), and tilted every way: the cap's
    // and the side's contact features go through the kept manifold.
    let pen = rigid_reaction("tests/scenes/standing_cylinder.toml");
    let upright = [0.5, 0.5, (0.097 - 0.06) / 0.06, 0.5, 0.5, 0.5];
    assert!(pen.penetration(&upright).is_some());
    reaction_allocates_nothing(&pen, &random_after(upright, 35));
}
