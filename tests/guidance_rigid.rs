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
