//! A real `hfguide serve` on a joint-space scene (the TX-90 fixture) followed through the
//! C API: `hfg_device_force` renders exactly the guidance of the same field in process
//! (the stylus pose through the task frame and inverse kinematics, the levels, the
//! rendering at the tool through the arm's Jacobian, the links' contact torques, the safety
//! chain), tick by tick, on a 3-DOF and a 6-DOF device.

mod common;
mod stylus;

use std::time::Duration;

use common::{root, unique, Children, Client};
use hfguide::guidance::{Device, Forces, Guide, Hip};
use hfguide::ipc::servo::device_hip;
use hfguide::scene::Scene;
use hfguide_capi as c;

#[test]
fn device_forces_of_a_served_robot_field_equal_the_in_process_guidance() {
    let scene_path = root().join("scenes/tx90_fixture.toml");
    let scene = Scene::load(&scene_path).unwrap();
    let name = unique("robot-serve");
    let mut kids = Children::new();
    kids.spawn(
        "serve",
        &["serve", scene_path.to_str().unwrap(), "--name", &name],
    );
    let local = hfguide::sim::plan_field(&scene, scene.planner.clone()).unwrap();
    let view = local.view().unwrap();
    let contacts = hfguide::cli::penetration(&scene);
    for device in ["omni", "premium"] {
        let client = Client::open(&name, Some(&scene_path), device).unwrap();
        // A late heartbeat of a loaded machine must not fade the served side alone.
        client.set_timeout(60.0);
        client.wait_for(1, Duration::from_secs(300));
        assert_eq!(client.dimension(), 6);
        let preset = Device::by_name(device).unwrap();
        let mapping = hfguide::sim::mapping::for_scene(&scene, &preset).unwrap();
        let guide = Guide::new(preset, mapping);
        let mut state = guide.state();
        // The inverse kinematics' first seed: the field's start, as the C API's.
        let mut last = Hip::at(view.start());
        let torque = device == "premium";
        // Around the start (the operator's first seconds, the ramp included), then over
        // the whole joint box (other cells, the channel, links in contact).
        let mut states = stylus::robot_states(&guide.mapping, &scene.start, 0.08, 2500, 9);
        states.extend(stylus::robot_states(
            &guide.mapping,
            &[0.5; 6],
            0.5,
            500,
            10,
        ));
        let mut felt = 0;
        for (i, (pos, rot, vel, angvel)) in states.iter().enumerate() {
            let (rot, angvel) = (torque.then_some(rot), torque.then_some(angvel));
            let (rc, f, t) = client.device(pos, rot, vel, angvel);
            let hip = device_hip(&guide.mapping, view.start(), &last, pos, vel, rot, angvel);
            last = hip;
            let mut out = Forces::default();
            guide.query(&view, &mut state, &hip, contacts.as_deref(), &mut out);
            assert_eq!(rc, c::HFG_OK, "{device}: tick {i}");
            assert_eq!(
                (f, t),
                (
                    [out.wrench[0], out.wrench[1], out.wrench[2]],
                    [out.wrench[3], out.wrench[4], out.wrench[5]]
                ),
                "{device}: tick {i} at stylus {pos:?}"
            );
            felt += (f.iter().map(|x| x * x).sum::<f64>() > 1e-6) as usize;
        }
        assert!(felt > 1000, "{device}: only {felt} ticks with a force");
    }
}
