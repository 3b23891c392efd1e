//! `hfguide guide --json` and a running `hfguide haptic` render the same wrench at the same
//! configurations. A real `serve` publishes the scene's field over shared memory; `haptic
//! --scene S --trajectory F` holds its HIP at rest at each configuration, reached by a jump
//! (so its cell trackers restart where it lands, as the fresh state of a probe does), long
//! after the 2 s ramp-up and the fade-in are over and for many times the ticks the slew
//! limit needs; its telemetry there is compared with `guide --plan --at` of the same
//! configuration on the same field (the `plan` of the scene with the same settings, its
//! bytes checked against the published ones): a point scene on the Omni, a 6-d rigid scene
//! on the Omni (translation only) and on the Premium (torque rendered).

mod common;

use std::collections::BTreeMap;
use std::fmt::Write as _;
use std::time::Duration;

use common::{numbers, run_json, scene_path, unique, Children, FieldReader, Watch};
use hfguide::field::FieldBuf;
use hfguide::guidance::active;
use hfguide::ipc::{self, Names};
use hfguide::report::plan_json::PlanRecord;

/// Seconds the HIP rests at the warm-up configuration: past the limiter's ramp (2 s at
/// 1 kHz) and the fade-in (0.5 s).
const WARM_UP_S: f64 = 3.0;
/// Seconds it rests at each compared configuration.
const HOLD_S: f64 = 0.6;
/// Ticks after a configuration is first seen before its telemetry counts as settled: the
/// slew limit (a change of force of up to twice the device's maximum takes 100 ticks).
const SETTLE_TICKS: u64 = 150;
/// Agreement: |haptic − guide| <= TOL (1 + |guide|), N and N·m.
const TOL: f64 = 1e-12;

fn bits(names: &serde_json::Value) -> u32 {
    names
        .as_array()
        .unwrap()
        .iter()
        .map(|n| {
            let (bit, _) = active::NAMES
                .iter()
                .find(|(_, name)| n == name)
                .unwrap_or_else(|| panic!("unknown level {n}"));
            *bit as u32
        })
        .sum()
}

fn coords(x: &[f64]) -> String {
    x.iter()
        .map(|v| v.to_string())
        .collect::<Vec<_>>()
        .join(",")
}

/// Plans `scene` with `overrides`, serves it, and runs `haptic` on `device` along a
/// trajectory that rests at `warm_up` and then at each of `points`; asserts that its
/// settled telemetry at each point equals `guide --json` there.
fn haptic_agrees_with_guide(
    scene: &str,
    overrides: &[&str],
    device: &str,
    warm_up: &[f64],
    points: &[&[f64]],
) {
    let path = scene_path(scene);
    let path = path.to_str().unwrap();
    let mut kids = Children::new();
    let dir = kids.dir.path().to_path_buf();
    let plan_dir = dir.join("plan");
    let mut args = vec!["plan", path, "-q", "--out", plan_dir.to_str().unwrap()];
    args.extend_from_slice(overrides);
    let out = common::run(&args);
    assert!(
        out.status.success(),
        "{}",
        String::from_utf8_lossy(&out.stderr)
    );
    let plan = plan_dir.join("plan.json");
    let plan = plan.to_str().unwrap();
    let expected: Vec<serde_json::Value> = points
        .iter()
        .map(|x| {
            run_json(&[
                "guide",
                path,
                "--plan",
                plan,
                "--device",
                device,
                "--at",
                &coords(x),
                "--json",
            ])
        })
        .collect();

    let name = unique(&format!(
        "guide-{device}-{}",
        scene.trim_end_matches(".toml")
    ));
    let names = Names::new(&name).unwrap();
    kids.serve("serve", path, &name, overrides);
    // The field haptic follows is the one guide read: the same bytes.
    let reader = FieldReader::new(&names);
    let sample = reader.first(Duration::from_secs(120));
    let record: PlanRecord = serde_json::from_str(&std::fs::read_to_string(plan).unwrap()).unwrap();
    let planned = FieldBuf::from_record(&record).unwrap();
    assert_eq!(
        ipc::view(&sample).unwrap().as_bytes(),
        planned.view().unwrap().as_bytes(),
        "serve published another field than plan.json holds"
    );
    drop(sample);

    let mut text = String::from("# t, x: warm up, then rest at each configuration\n");
    let mut t = 0.0;
    let mut row = |t: f64, x: &[f64]| writeln!(text, "{t}, {}", coords(x)).unwrap();
    row(t, warm_up);
    t += WARM_UP_S;
    row(t, warm_up);
    for x in points {
        row(t, x);
        t += HOLD_S;
        row(t, x);
    }
    let trajectory = dir.join("trajectory.csv");
    std::fs::write(&trajectory, text).unwrap();
    let mut watch = Watch::new(&names);
    let replay = [
        "--scene",
        path,
        "--device",
        device,
        "--trajectory",
        trajectory.to_str().unwrap(),
        "--duration",
        "120",
        "--json",
    ];
    let haptic = kids.haptic("haptic", &name, &replay);
    // Every settled sample seen at each point, by tick.
    let d = warm_up.len();
    let mut first_seen: Vec<Option<u64>> = vec![None; points.len()];
    let mut settled: Vec<BTreeMap<u64, ipc::Telemetry>> = vec![BTreeMap::new(); points.len()];
    while !kids.exited(haptic) {
        if let Some(tel) = watch.poll() {
            if let Some(i) = points.iter().position(|x| tel.position[..d] == x[..]) {
                let first = *first_seen[i].get_or_insert(tel.tick);
                if tel.tick >= first + SETTLE_TICKS {
                    settled[i].insert(tel.tick, tel);
                }
            }
        }
        std::thread::sleep(Duration::from_millis(1));
    }
    let out = kids.finish(haptic, Duration::from_secs(10));
    let exit = common::last_json_line(&out, "");
    assert_eq!(exit["trajectory"]["completed"], true, "{exit}");
    assert_eq!(exit["refused"], 0, "{exit}");

    for (i, x) in points.iter().enumerate() {
        let g = &expected[i];
        let wrench = numbers(&g["wrench"]);
        assert!(
            !settled[i].is_empty(),
            "{scene} {device} at {x:?}: no telemetry {SETTLE_TICKS} ticks into the rest \
             (first seen at tick {:?})",
            first_seen[i]
        );
        for tel in settled[i].values() {
            let at = format!("{scene} {device} at {x:?}, tick {}", tel.tick);
            assert_eq!((tel.gain, tel.field_state), (1.0, ipc::FIELD_LIVE), "{at}");
            assert_eq!(tel.velocity[..d], vec![0.0; d][..], "{at}: not at rest");
            assert_eq!(
                u64::from(tel.cell),
                g["cell"].as_u64().unwrap(),
                "{at}: cell"
            );
            assert_eq!(
                tel.active,
                bits(&g["active"]),
                "{at}: active {}",
                g["active"]
            );
            for k in 0..6 {
                assert!(
                    (tel.wrench[k] - wrench[k]).abs() <= TOL * (1.0 + wrench[k].abs()),
                    "{at}: haptic wrench {:?}, guide {wrench:?}",
                    tel.wrench
                );
            }
        }
        eprintln!(
            "{scene} {device} at {x:?}: {} settled ticks agree, wrench {wrench:?}, active {}",
            settled[i].len(),
            g["active"]
        );
    }
    // Guidance was not zero everywhere: the comparison saw forces.
    assert!(
        expected
            .iter()
            .any(|g| numbers(&g["wrench"]).iter().any(|&w| w != 0.0)),
        "{scene}: no force at any point"
    );
}

#[test]
fn haptic_renders_what_guide_prints_on_a_point_scene() {
    haptic_agrees_with_guide(
        "bend_corridor.toml",
        &[],
        "omni",
        &[0.85, 0.9],
        &[
            &[0.9, 0.15],
            &[0.3, 0.6],
            &[0.55, 0.2],
            &[0.2, 0.3],
            &[0.12, 0.63],
        ],
    );
}

const RIGID_POINTS: [&[f64]; 4] = [
    &[0.2, 0.5, 0.1, 0.5, 0.8, 0.5],
    &[0.6, 0.4, 0.5, 0.3, 0.4, 0.7],
    &[0.9, 0.5, 0.8, 0.5, 0.2, 0.5],
    &[0.5, 0.5, 0.5, 0.5, 0.5, 0.5],
];

#[test]
fn haptic_renders_what_guide_prints_on_a_rigid_scene_with_a_3dof_device() {
    haptic_agrees_with_guide(
        "bend_corridor_3d.toml",
        &["--max-level", "3"],
        "omni",
        &[0.1, 0.1, 0.1, 0.5, 0.5, 0.5],
        &RIGID_POINTS,
    );
}

#[test]
fn haptic_renders_what_guide_prints_on_a_rigid_scene_with_a_6dof_device() {
    haptic_agrees_with_guide(
        "bend_corridor_3d.toml",
        &["--max-level", "3"],
        "premium",
        &[0.1, 0.1, 0.1, 0.5, 0.5, 0.5],
        &RIGID_POINTS,
    );
}

#[test]
fn a_trajectory_needs_its_scene_and_rows_of_the_scenes_dimension() {
    let name = unique("trajectory-input");
    let dir = tempfile::tempdir().unwrap();
    let file = dir.path().join("t.csv");
    let file = file.to_str().unwrap();
    std::fs::write(file, "0, 0.5, 0.5\n1, 0.5\n").unwrap();
    // Without --scene the dimension is not known: a usage error.
    let out = common::run(&["haptic", "--name", &name, "--trajectory", file]);
    assert_eq!(out.status.code(), Some(2));
    // A row of the wrong length: bad input, naming the file and the line.
    let scene = scene_path("bend_corridor.toml");
    let args = [
        "haptic",
        "--name",
        &name,
        "--scene",
        scene.to_str().unwrap(),
        "--trajectory",
        file,
    ];
    let out = common::run(&args);
    let err = String::from_utf8_lossy(&out.stderr);
    assert_eq!(out.status.code(), Some(2), "{err}");
    assert!(
        err.contains(file) && err.contains("line 2: 2 numbers"),
        "{err}"
    );
}
