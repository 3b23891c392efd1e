//! `hfguide guide` end to end: the real binary, JSON output, --plan round trip, and bad
//! input with exit code 2 and a clear message.

use std::path::{Path, PathBuf};
use std::process::{Command, Output};

fn hfguide() -> Command {
    Command::new(env!("CARGO_BIN_EXE_hfguide"))
}

fn scene(name: &str) -> PathBuf {
    Path::new(env!("CARGO_MANIFEST_DIR"))
        .join("scenes")
        .join(name)
}

fn guide(args: &[&str]) -> Output {
    hfguide()
        .arg("guide")
        .args(args)
        .output()
        .expect("run hfguide")
}

fn json(out: &Output) -> serde_json::Value {
    let text = String::from_utf8_lossy(&out.stdout);
    assert!(
        out.status.success(),
        "status {:?}: {}",
        out.status,
        String::from_utf8_lossy(&out.stderr)
    );
    assert_eq!(text.trim().lines().count(), 1, "one JSON object: {text}");
    serde_json::from_str(text.trim()).expect("valid JSON")
}

fn fails(out: &Output, needle: &str) {
    let err = String::from_utf8_lossy(&out.stderr);
    assert_eq!(out.status.code(), Some(2), "stderr: {err}");
    assert!(!err.contains("panicked"), "{err}");
    assert!(err.starts_with("error: "), "{err}");
    assert!(err.contains(needle), "stderr lacks {needle:?}: {err}");
}

#[test]
fn json_probe_and_plan_round_trip() {
    let bend = scene("bend_corridor.toml");
    let bend = bend.to_str().unwrap();
    let at_start = guide(&[bend, "--at", "0.9,0.15", "--json"]);
    let v = json(&at_start);
    let force = v["force"].as_array().unwrap();
    assert_eq!(force.len(), 2);
    assert!(force.iter().all(|f| f.as_f64().unwrap().is_finite()));
    let active: Vec<&str> = v["active"]
        .as_array()
        .unwrap()
        .iter()
        .map(|a| a.as_str().unwrap())
        .collect();
    assert!(active.contains(&"channel"), "{active:?}");
    assert!(v["cell"].as_u64().is_some());
    assert_eq!(v["translation_only"], serde_json::json!(true));

    // Plan to a directory, then probe with --plan: the same answer (planning is
    // deterministic and plan.json carries the whole field).
    let dir = tempfile::tempdir().unwrap();
    let out = dir.path().join("out");
    let status = hfguide()
        .args(["plan", bend, "-q", "--out"])
        .arg(&out)
        .status()
        .unwrap();
    assert!(status.success());
    let plan = out.join("plan.json");
    let plan = plan.to_str().unwrap();
    let again = json(&guide(&[
        bend, "--plan", plan, "--at", "0.9,0.15", "--json",
    ]));
    assert_eq!(again["force"], v["force"]);
    assert_eq!(again["cell"], v["cell"]);

    // Outside the channel, away from the path: C-space guidance, towards the channel.
    let off = json(&guide(&[
        bend,
        "--plan",
        plan,
        "--at",
        "0.98,0.02",
        "--json",
    ]));
    let active: Vec<&str> = off["active"]
        .as_array()
        .unwrap()
        .iter()
        .map(|a| a.as_str().unwrap())
        .collect();
    assert_eq!(active, ["cspace"]);
    assert_eq!(off["in_channel"], serde_json::json!(false));
    assert!(
        off["force"][1].as_f64().unwrap() > 0.0,
        "pushed up towards the channel: {off}"
    );

    // Inside an obstacle: the reaction pushes out.
    let inside = json(&guide(&[
        bend, "--plan", plan, "--at", "0.3,0.54", "--json", "--device", "desktop",
    ]));
    assert!(inside["active"]
        .as_array()
        .unwrap()
        .iter()
        .any(|a| a == "reaction"));
    assert!(inside["levels"]["reaction"][1].as_f64().unwrap() > 0.0);

    // Text output names the levels.
    let text = guide(&[bend, "--plan", plan, "--at", "0.9,0.15"]);
    assert!(text.status.success());
    let s = String::from_utf8_lossy(&text.stdout);
    assert!(s.contains("channel guidance") && s.contains("total"), "{s}");
    assert!(s.contains("towards the centre of cell"), "{s}");
    // Next to the goal's cell, channel guidance pulls to the goal itself and says so.
    let text = guide(&[bend, "--plan", plan, "--at", "0.15,0.64"]);
    let s = String::from_utf8_lossy(&text.stdout);
    assert!(s.contains("towards the goal (in cell"), "{s}");

    // Errors: wrong count, non-number, outside, unknown device, unreadable and
    // mismatched plans.
    fails(
        &guide(&[bend, "--plan", plan, "--at", "0.5"]),
        "dimension 2",
    );
    fails(
        &guide(&[bend, "--plan", plan, "--at", "0.5,abc"]),
        "not a number",
    );
    fails(
        &guide(&[bend, "--plan", plan, "--at", "0.5,1.5"]),
        "outside the unit cube",
    );
    fails(
        &guide(&[bend, "--plan", plan, "--at", "nan,0.5"]),
        "not finite",
    );
    fails(
        &guide(&[
            bend, "--plan", plan, "--at", "0.5,0.5", "--device", "falcon",
        ]),
        "falcon",
    );
    let missing = dir.path().join("missing.json");
    fails(
        &guide(&[bend, "--plan", missing.to_str().unwrap(), "--at", "0.5,0.5"]),
        "cannot read",
    );
    let garbage = dir.path().join("garbage.json");
    std::fs::write(&garbage, "{\"scene\": 3}").unwrap();
    fails(
        &guide(&[bend, "--plan", garbage.to_str().unwrap(), "--at", "0.5,0.5"]),
        "not a plan.json",
    );
    let maze = scene("maze_2d.toml");
    fails(
        &guide(&[maze.to_str().unwrap(), "--plan", plan, "--at", "0.5,0.5"]),
        "not of",
    );
}

#[test]
fn a_plan_of_an_edited_scene_of_the_same_name_is_refused() {
    let dir = tempfile::tempdir().unwrap();
    let original = std::fs::read_to_string(scene("bend_corridor.toml")).unwrap();
    let copy = dir.path().join("bend.toml");
    std::fs::write(&copy, &original).unwrap();
    let out = dir.path().join("out");
    let status = hfguide()
        .args(["plan", copy.to_str().unwrap(), "-q", "--out"])
        .arg(&out)
        .status()
        .unwrap();
    assert!(status.success());
    let plan = out.join("plan.json");
    let record: serde_json::Value =
        serde_json::from_str(&std::fs::read_to_string(&plan).unwrap()).unwrap();
    let hash = record["scene_hash"]
        .as_str()
        .expect("plan.json records scene_hash");
    assert_eq!(hash.len(), 16);
    let plan = plan.to_str().unwrap();
    // Same scene (reformatted, comments added): still accepted.
    std::fs::write(&copy, format!("# a comment\n\n{original}")).unwrap();
    json(&guide(&[
        copy.to_str().unwrap(),
        "--plan",
        plan,
        "--at",
        "0.9,0.15",
        "--json",
    ]));
    // Edited: the ceiling lowered a little, the name unchanged.
    let edited = original.replace("min = [0.0, 0.75]", "min = [0.0, 0.74]");
    assert_ne!(edited, original);
    std::fs::write(&copy, edited).unwrap();
    fails(
        &guide(&[copy.to_str().unwrap(), "--plan", plan, "--at", "0.9,0.15"]),
        "scene_hash",
    );
    // A plan without a scene hash cannot be matched.
    std::fs::write(&copy, &original).unwrap();
    let mut bare = record.clone();
    bare.as_object_mut().unwrap().remove("scene_hash");
    let bare_path = dir.path().join("bare.json");
    std::fs::write(&bare_path, bare.to_string()).unwrap();
    fails(
        &guide(&[
            copy.to_str().unwrap(),
            "--plan",
            bare_path.to_str().unwrap(),
            "--at",
            "0.9,0.15",
        ]),
        "no scene_hash",
    );
    // A path vertex outside the unit cube would pull the device out of C-space.
    let mut astray = record.clone();
    astray["path"][1] = serde_json::json!([5.0, 0.5]);
    let astray_path = dir.path().join("astray.json");
    std::fs::write(&astray_path, astray.to_string()).unwrap();
    fails(
        &guide(&[
            copy.to_str().unwrap(),
            "--plan",
            astray_path.to_str().unwrap(),
            "--at",
            "0.9,0.15",
        ]),
        "outside the unit cube",
    );
}

/// A plan whose values or route were edited is refused: guidance would follow them. Each
/// tampered copy of a valid plan of `bend_corridor` exits 2 naming what is wrong.
#[test]
fn a_plan_with_tampered_values_or_route_is_refused() {
    let dir = tempfile::tempdir().unwrap();
    let bend = scene("bend_corridor.toml");
    let out = dir.path().join("out");
    let status = hfguide()
        .args(["plan", bend.to_str().unwrap(), "-q", "--out"])
        .arg(&out)
        .status()
        .unwrap();
    assert!(status.success());
    let record: serde_json::Value =
        serde_json::from_str(&std::fs::read_to_string(out.join("plan.json")).unwrap()).unwrap();
    let n = record["cells"].as_array().unwrap().len();
    type Edit = Box<dyn Fn(&mut serde_json::Value)>;
    let edits: Vec<(&str, Edit, &str)> = vec![
        (
            "hf1",
            Box::new(move |r| r["cells"][n / 2]["hf1"] = 5.0.into()),
            "lies outside [-1, 0]",
        ),
        (
            "hf2",
            Box::new(move |r| r["cells"][n / 3]["hf2"] = (-3.0).into()),
            "lies outside [-1, 0]",
        ),
        (
            "transparency",
            Box::new(move |r| r["cells"][n / 2]["transparency"] = 7.0.into()),
            "transparency 7",
        ),
        (
            "start",
            Box::new(|r| r["start"] = serde_json::json!([0.3, 0.3])),
            "not the scene's start",
        ),
        (
            "channel",
            Box::new(|r| r["channel"] = serde_json::json!([])),
            "channel is empty",
        ),
        (
            "path",
            Box::new(|r| r["path"] = serde_json::json!([])),
            "path is empty",
        ),
        (
            // Through the lower-left obstacle [0, 0.45] x [0, 0.55].
            "collision",
            Box::new(|r| r["path"] = serde_json::json!([[0.9, 0.15], [0.2, 0.2], [0.1, 0.65]])),
            "collides",
        ),
    ];
    for (name, edit, needle) in edits {
        let mut tampered = record.clone();
        edit(&mut tampered);
        let path = dir.path().join(format!("{name}.json"));
        std::fs::write(&path, tampered.to_string()).unwrap();
        let plan = path.to_str().unwrap();
        fails(
            &guide(&[bend.to_str().unwrap(), "--plan", plan, "--at", "0.9,0.15"]),
            needle,
        );
    }
}

#[test]
fn robot_guidance_is_rendered_at_the_tool_and_damped_at_a_singular_wrist() {
    // Joint 5 at the bottom of its range (0°): the wrist is aligned, J is singular.
    let fixture = scene("tx90_fixture.toml");
    let v = json(&guide(&[
        fixture.to_str().unwrap(),
        "--at",
        "0.4,0.5,0.5,0.5,0,0.5",
        "--json",
    ]));
    assert_eq!(v["damping_active"], serde_json::json!(true), "{v}");
    assert!(v["damping"].as_f64().unwrap() > 0.0);
    assert!(v["sigma_min"].as_f64().unwrap() < 1e-9);
    let num = |key: &str| -> Vec<f64> {
        v[key]
            .as_array()
            .unwrap_or_else(|| panic!("{key}: {v}"))
            .iter()
            .map(|x| x.as_f64().unwrap())
            .collect()
    };
    let (force, wrench, tool) = (num("force"), num("wrench"), num("tool_wrench"));
    assert_eq!(force.len(), 6);
    assert_eq!(tool.len(), 6);
    assert!(force
        .iter()
        .chain(&wrench)
        .chain(&tool)
        .all(|x| x.is_finite()));
    let norm = wrench[..3].iter().map(|f| f * f).sum::<f64>().sqrt();
    assert!(norm <= v["max_force"].as_f64().unwrap() + 1e-12, "{norm}");
    // The Omni renders the tool force only: the torque is what is lost.
    assert!(wrench[3..].iter().all(|&t| t == 0.0));
    assert_eq!(
        v["unrendered_axes"],
        serde_json::json!(["torque_x", "torque_y", "torque_z"])
    );
    assert_eq!(v["translation_only"], serde_json::json!(true));
    assert_eq!(num("lost").len(), 6);
}

#[test]
fn a_point_in_an_obstacle_cell_is_reported_as_one() {
    let bend = scene("bend_corridor.toml");
    let bend = bend.to_str().unwrap();
    // (0.2, 0.2) lies in the corridor's lower-left obstacle block.
    let out = guide(&[bend, "--at", "0.2,0.2"]);
    assert!(
        out.status.success(),
        "{}",
        String::from_utf8_lossy(&out.stderr)
    );
    let text = String::from_utf8_lossy(&out.stdout);
    assert!(text.contains("an obstacle cell: T = -1"), "{text}");
    assert!(!text.contains("final cell"), "{text}");
    assert!(text.contains("reaction"), "{text}");
    // A free point in the corridor is not.
    let out = guide(&[bend, "--at", "0.9,0.15"]);
    let text = String::from_utf8_lossy(&out.stdout);
    assert!(out.status.success());
    assert!(!text.contains("obstacle cell"), "{text}");
}
