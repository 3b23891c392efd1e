//! The virtual reaction force of a 6-dof scene: the part pushed into the plate feels a
//! force (and torque) out of it, from parry's contact depth and normal.

use std::process::Command;

#[test]
fn a_peg_pressed_into_the_plate_is_pushed_back_out() {
    let scene = concat!(env!("CARGO_MANIFEST_DIR"), "/scenes/peg_in_hole.toml");
    // x at the low end of the position box (16 mm off the hole's axis), z at the bottom:
    // the peg's lower end is 8 mm deep in the plate beside the hole.
    let out = Command::new(env!("CARGO_BIN_EXE_hfguide"))
        .args(["guide", scene, "--at", "0,0.5,0,0.5,0.5,0.5", "--json"])
        .output()
        .unwrap();
    assert!(
        out.status.success(),
        "{}",
        String::from_utf8_lossy(&out.stderr)
    );
    let v: serde_json::Value = serde_json::from_slice(&out.stdout).unwrap();
    let active: Vec<&str> = v["active"]
        .as_array()
        .unwrap()
        .iter()
        .filter_map(|a| a.as_str())
        .collect();
    assert!(active.contains(&"reaction"), "{active:?}");
    let reaction: Vec<f64> = v["levels"]["reaction"]
        .as_array()
        .unwrap()
        .iter()
        .map(|x| x.as_f64().unwrap())
        .collect();
    assert!(
        reaction[2] > 0.0,
        "the plate pushes the peg up: {reaction:?}"
    );
    let force: Vec<f64> = v["force"]
        .as_array()
        .unwrap()
        .iter()
        .map(|x| x.as_f64().unwrap())
        .collect();
    let norm = force.iter().take(3).map(|f| f * f).sum::<f64>().sqrt();
    assert!(norm <= v["max_force"].as_f64().unwrap() + 1e-12);
    // Free above the plate: no reaction.
    let out = Command::new(env!("CARGO_BIN_EXE_hfguide"))
        .args(["guide", scene, "--at", "0.5,0.5,0.9,0.5,0.5,0.5", "--json"])
        .output()
        .unwrap();
    let v: serde_json::Value = serde_json::from_slice(&out.stdout).unwrap();
    assert!(!v["active"]
        .as_array()
        .unwrap()
        .iter()
        .any(|a| a == "reaction"));
}
