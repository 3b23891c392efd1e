//! The virtual reaction force of a 6-dof scene: the part pushed into the plate feels a
//! force (and torque) out of it, from parry's contact depth and normal.

mod common;

use common::{numbers, run_json};

#[test]
fn a_peg_pressed_into_the_plate_is_pushed_back_out() {
    let scene = concat!(env!("CARGO_MANIFEST_DIR"), "/scenes/peg_in_hole.toml");
    // x at the low end of the position box (16 mm off the hole's axis), z at the bottom:
    // the peg's lower end is 8 mm deep in the plate beside the hole.
    let v = run_json(&["guide", scene, "--at", "0,0.5,0,0.5,0.5,0.5", "--json"]);
    let active: Vec<&str> = v["active"]
        .as_array()
        .unwrap()
        .iter()
        .filter_map(|a| a.as_str())
        .collect();
    assert!(active.contains(&"reaction"), "{active:?}");
    let reaction = numbers(&v["levels"]["reaction"]);
    assert!(
        reaction[2] > 0.0,
        "the plate pushes the peg up: {reaction:?}"
    );
    let force = numbers(&v["force"]);
    let norm = force.iter().take(3).map(|f| f * f).sum::<f64>().sqrt();
    assert!(norm <= v["max_force"].as_f64().unwrap() + 1e-12);
    // Free above the plate: no reaction.
    let v = run_json(&["guide", scene, "--at", "0.5,0.5,0.9,0.5,0.5,0.5", "--json"]);
    assert!(!v["active"]
        .as_array()
        .unwrap()
        .iter()
        .any(|a| a == "reaction"));
}

/// In contact no guidance level pushes the part deeper: on the axes the device renders,
/// each level's force has no component into the obstacle (along minus the penetration
/// direction), so the channel's pull slides the part along the plate instead of pressing
/// it in. The reaction still pushes out.
#[test]
fn in_contact_guidance_never_pushes_deeper() {
    use hfguide::guidance::{AxisRole, Device, Guide, PenetrationModel};
    use hfguide::rng::SplitMix;
    use hfguide::scene::{Scene, Space};
    use hfguide::sim::{plan_field, RigidPenetration};

    let path = concat!(env!("CARGO_MANIFEST_DIR"), "/scenes/peg_in_hole.toml");
    let scene = Scene::load(std::path::Path::new(path)).unwrap();
    let field = plan_field(&scene, scene.planner.clone()).unwrap();
    let view = field.view().unwrap();
    let Space::Rigid(space) = &scene.space else {
        panic!("a rigid scene");
    };
    let pen = RigidPenetration::new(space.as_ref().clone());
    let mut rng = SplitMix(5);
    for device in [Device::omni(), Device::premium()] {
        let mapping = hfguide::sim::mapping::for_scene(&scene, &device).unwrap();
        let guide = Guide::new(device.clone(), mapping);
        let (mut contacts, mut pulled) = (0, 0);
        for _ in 0..3000 {
            // The lower third of the position box: the peg's end at or in the plate.
            let mut x = [0.0; 6];
            for (k, v) in x.iter_mut().enumerate() {
                *v = if k == 2 {
                    0.35 * rng.unit()
                } else {
                    rng.unit()
                };
            }
            let Some(p) = pen.penetration(&x) else {
                continue;
            };
            let f = guide.probe(&view, &x, Some(&pen));
            contacts += 1;
            let n = &p.direction;
            let along = |v: &[f64; 8]| -> f64 {
                (0..6)
                    .filter(|&k| guide.mapping.roles[k] != AxisRole::Unrendered)
                    .map(|k| v[k] * n[k])
                    .sum()
            };
            for (name, level) in [
                ("cspace", &f.cspace),
                ("channel", &f.channel),
                ("path", &f.path),
            ] {
                let size = level.iter().map(|v| v * v).sum::<f64>().sqrt();
                pulled += (size > 0.0) as usize;
                assert!(
                    along(level) >= -1e-9 * size.max(1.0),
                    "{} at {x:?}: {name} pushes into the plate ({} along the normal {:?})",
                    device.name,
                    along(level),
                    &n[..6]
                );
            }
            assert!(
                along(&f.reaction) > 0.0,
                "{}: the reaction pushes out",
                device.name
            );
        }
        assert!(
            contacts > 300 && pulled > 300,
            "{contacts} contacts, {pulled} pulls"
        );
    }
}
