//! One mapping per scene: `hfguide guide --json` gives exactly what a haptic loop gets from
//! the library's scene mapping (`sim::mapping::for_scene`, the call `haptic` and the C API
//! make) and the scene's reaction model, at the same configurations — for a point scene
//! and a rigid scene, on a 3-DOF and a 6-DOF device.

use std::path::Path;
use std::process::Command;

use hfguide::field::FieldBuf;
use hfguide::guidance::{Device, Guide};
use hfguide::report::plan_json::PlanRecord;
use hfguide::scene::Scene;

fn numbers(v: &serde_json::Value) -> Vec<f64> {
    v.as_array()
        .unwrap()
        .iter()
        .map(|x| x.as_f64().unwrap())
        .collect()
}

#[test]
fn guide_json_and_the_library_mapping_agree() {
    let root = Path::new(env!("CARGO_MANIFEST_DIR")).join("scenes");
    let dir = tempfile::tempdir().unwrap();
    let cases: [(&str, &[&[f64]]); 2] = [
        (
            "bend_corridor.toml",
            &[&[0.9, 0.15], &[0.3, 0.6], &[0.55, 0.2]],
        ),
        (
            "bend_corridor_3d.toml",
            &[
                &[0.2, 0.5, 0.1, 0.5, 0.8, 0.5],
                &[0.6, 0.4, 0.5, 0.3, 0.4, 0.7],
                &[0.9, 0.5, 0.8, 0.5, 0.2, 0.5],
            ],
        ),
    ];
    for (name, points) in cases {
        let path = root.join(name);
        let out = dir.path().join(name);
        let status = Command::new(env!("CARGO_BIN_EXE_hfguide"))
            .args([
                "plan",
                path.to_str().unwrap(),
                "-q",
                "--max-level",
                "3",
                "--out",
            ])
            .arg(&out)
            .status()
            .unwrap();
        assert!(status.success());
        let plan = out.join("plan.json");
        let record: PlanRecord =
            serde_json::from_str(&std::fs::read_to_string(&plan).unwrap()).unwrap();
        let field = FieldBuf::from_record(&record).unwrap();
        let view = field.view().unwrap();
        let scene = Scene::load(&path).unwrap();
        let contacts = hfguide::sim::mapping::contacts(&scene);
        for device in [Device::omni(), Device::premium()] {
            let mapping = hfguide::sim::mapping::for_scene(&scene, &device).unwrap();
            let guide = Guide::new(device.clone(), mapping);
            for x in points {
                let at: Vec<String> = x.iter().map(|v| v.to_string()).collect();
                let run = Command::new(env!("CARGO_BIN_EXE_hfguide"))
                    .args(["guide", path.to_str().unwrap(), "--plan"])
                    .arg(&plan)
                    .args(["--at", &at.join(","), "--device", device.name, "--json"])
                    .output()
                    .unwrap();
                assert!(
                    run.status.success(),
                    "{}",
                    String::from_utf8_lossy(&run.stderr)
                );
                let v: serde_json::Value = serde_json::from_slice(&run.stdout).unwrap();
                let f = guide.probe(&view, x, Some(contacts.as_ref()));
                let d = x.len();
                for (key, mine) in [
                    ("wrench", &f.wrench[..]),
                    ("force", &f.rendered[..d]),
                    ("sum", &f.sum[..d]),
                ] {
                    let theirs = numbers(&v[key]);
                    assert_eq!(theirs.len(), mine.len(), "{key}");
                    for (a, b) in theirs.iter().zip(mine) {
                        assert!(
                            (a - b).abs() <= 1e-12 * (1.0 + b.abs()),
                            "{name} {} at {x:?}: {key} {theirs:?} vs {mine:?}",
                            device.name
                        );
                    }
                }
                // A 6-DOF device renders the rigid scene's rotations as torque.
                if d == 6 && device.has_torque() && f.sum[3..6].iter().any(|&s| s != 0.0) {
                    assert!(numbers(&v["wrench"])[3..].iter().any(|&t| t != 0.0));
                }
            }
        }
    }
}
