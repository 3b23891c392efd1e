//! The real binaries over iceoryx2 — `serve`, `haptic`, `replan --name`,
//! `monitor`. Every test uses its own `--name` (pid + test), and a guard kills every
//! spawned process even when the test panics.

mod common;

use std::time::Duration;

use common::{
    last_json as json, plan_field, run, scene_path, unique, until, Children, FieldReader, Watch,
};
use hfguide::guidance::{Device, Guide, Mapping};
use hfguide::ipc::{self, Names, Telemetry};

#[test]
fn shared_field_equals_in_process_and_is_read_in_place() {
    let name = unique("field");
    let names = Names::new(&name).unwrap();
    let scene = scene_path("bend_corridor.toml");
    let mut kids = Children::new();
    kids.serve("serve", scene.to_str().unwrap(), &name, &[]);

    let local = plan_field(&scene);
    {
        let reader = FieldReader::new(&names);
        let sample = reader.first(Duration::from_secs(20));
        let meta = *sample.user_header();
        assert_eq!(meta.generation, 1);
        assert_eq!(meta.dimension, 2);
        assert_eq!(meta.scene_hash, ipc::scene_hash(&scene).unwrap());
        let shared = ipc::view(&sample).unwrap();
        shared.validate().unwrap();
        // Same bytes, and the payload is read where iceoryx2 put it: in shared memory.
        assert_eq!(shared.as_bytes(), local.as_bytes());
        let mapping = ipc::shared_mapping_of(shared.as_bytes().as_ptr());
        assert!(
            mapping
                .as_deref()
                .is_some_and(|m| m.starts_with("/dev/shm/")),
            "payload not in a shared mapping: {mapping:?}"
        );
        // Guidance from the shared field equals guidance in-process.
        let device = Device::omni();
        let guide = Guide::new(device.clone(), Mapping::point(&device, 2));
        let local_view = local.view().unwrap();
        for j in 0..25 {
            for i in 0..25 {
                let x = [(i as f64 + 0.5) / 25.0, (j as f64 + 0.5) / 25.0];
                let a = guide.probe(&shared, &x, None);
                let b = guide.probe(&local_view, &x, None);
                assert_eq!(a, b, "at {x:?}");
            }
        }
    }

    // A haptic process of another scene refuses the field; another --name sees nothing.
    let wrong = kids.haptic(
        "wrong",
        &name,
        &[
            "--scene",
            "scenes/maze_2d.toml",
            "--duration",
            "1.5",
            "--json",
        ],
    );
    let other_name = format!("{name}-other");
    let other = kids.haptic("other", &other_name, &["--duration", "1", "--json"]);
    let (code, out, err) = kids.wait(wrong, Duration::from_secs(20));
    assert_eq!(code, Some(0), "{err}");
    let v: serde_json::Value = serde_json::from_str(out.lines().last().unwrap()).unwrap();
    assert_eq!(v["generation"], 0, "{out}");
    assert!(v["refused"].as_u64().unwrap() >= 1, "{out}");
    assert!(
        err.contains("refused") && err.contains("another scene"),
        "{err}"
    );
    let (code, out, _) = kids.wait(other, Duration::from_secs(20));
    assert_eq!(code, Some(0));
    let v: serde_json::Value = serde_json::from_str(out.lines().last().unwrap()).unwrap();
    assert_eq!(v["generation"], 0, "{out}");
    assert_eq!(v["refused"], 0, "{out}");
}

#[test]
fn replan_round_trip_and_failed_replan_keeps_the_field() {
    let name = unique("replan");
    let names = Names::new(&name).unwrap();
    let scene = "scenes/bend_corridor.toml";
    let mut kids = Children::new();
    kids.serve("serve", scene, &name, &[]);
    let haptic = kids.haptic(
        "haptic",
        &name,
        &["--scene", scene, "--duration", "60", "--json"],
    );
    let mut watch = Watch::new(&names);
    until(Duration::from_secs(20), "haptic on generation 1", || {
        watch.poll().filter(|t| t.generation == 1)
    });

    let out = run(&["replan", "--name", &name, "--goal", "0.5,0.5", "--json"]);
    assert!(
        out.status.success(),
        "{:?}",
        String::from_utf8_lossy(&out.stderr)
    );
    let v = json(&out);
    assert_eq!(v["generation"], 2, "{v}");
    assert_eq!(v["haptic"], true, "{v}");
    let latency = v["latency_ms"].as_f64().unwrap();
    assert!(
        latency.is_finite() && latency >= v["reply_ms"].as_f64().unwrap(),
        "the haptic loop switched before the reply: {v}"
    );
    let t = watch.poll().unwrap();
    assert_eq!(t.generation, 2);

    // Goal in collision: bad input (exit 2) with the reason, generation 2 stays in use.
    let out = run(&["replan", "--name", &name, "--goal", "0.9,0.9", "--json"]);
    assert_eq!(out.status.code(), Some(2));
    let err = String::from_utf8_lossy(&out.stderr);
    assert!(err.contains("collision"), "{err}");
    let v = json(&out);
    assert_eq!(v["ok"], false);
    assert_eq!(v["generation"], 2);
    std::thread::sleep(Duration::from_millis(50));
    let t = watch.poll().unwrap();
    assert_eq!(t.generation, 2);
    assert_eq!(t.field_state, ipc::FIELD_LIVE);

    // Wrong number of coordinates: a usage error, nothing sent.
    let out = run(&["replan", "--name", &name, "--goal", "0.5,0.5,0.5"]);
    assert_eq!(out.status.code(), Some(2));

    // The monitor shows both sides.
    let out = run(&["monitor", "--name", &name, "--once", "--json"]);
    assert!(out.status.success());
    let v = json(&out);
    assert_eq!(v["planner"]["generation"], 2, "{v}");
    assert_eq!(v["planner"]["last_result"], "failed", "{v}");
    assert!(v["planner"]["reason"]
        .as_str()
        .unwrap()
        .contains("collision"));
    assert_eq!(v["haptic"]["generation"], 2, "{v}");
    assert!(v["haptic"]["tick_rate_hz"].as_f64().unwrap() > 0.0, "{v}");

    // No planner under a name: replan says so.
    let out = run(&[
        "replan",
        "--name",
        &format!("{name}-none"),
        "--goal",
        "0.5,0.5",
    ]);
    assert_eq!(out.status.code(), Some(1));
    kids.kill(haptic);
}

#[test]
fn killing_the_planner_fades_guidance_and_a_new_planner_is_picked_up() {
    let name = unique("kill");
    let names = Names::new(&name).unwrap();
    let scene = "scenes/bend_corridor.toml";
    let mut kids = Children::new();
    let serve = kids.serve("serve", scene, &name, &[]);
    let fade = [
        "--duration",
        "60",
        "--planner-timeout",
        "0.3",
        "--fade",
        "0.3",
    ];
    kids.haptic("haptic", &name, &fade);
    let mut watch = Watch::new(&names);
    let first = until(Duration::from_secs(20), "full guidance", || {
        watch.poll().filter(|t| t.generation == 1 && t.gain == 1.0)
    });

    kids.kill(serve); // SIGKILL: no goodbye.
    let mut trace = Vec::new();
    let faded = until(Duration::from_secs(5), "the fade", || {
        let t = watch.poll()?;
        if trace.last().is_none_or(|l: &Telemetry| l.tick != t.tick) {
            trace.push(t);
        }
        (t.gain == 0.0).then_some(t)
    });
    assert_eq!(faded.field_state, ipc::FIELD_STALE);
    assert_eq!(faded.serve_id, first.serve_id, "the last field stays held");
    assert!(faded.tick > first.tick + 300, "the loop kept running");
    // Smooth: between observed ticks the gain changes by at most the fade rate allows.
    for w in trace.windows(2) {
        let ticks = (w[1].tick - w[0].tick) as f64;
        let step = (w[1].gain - w[0].gain).abs();
        assert!(
            step <= ticks * 1.5 / 300.0 + 1e-9,
            "gain jumped {step} over {ticks} ticks"
        );
    }
    std::thread::sleep(Duration::from_millis(100));
    let later = watch.poll().unwrap();
    assert!(later.tick > faded.tick, "the haptic loop stopped");
    assert_eq!(later.force_norm, 0.0);

    // The dead planner's node is reported dead, or already cleaned up (iceoryx2 cleans
    // dead nodes when ports are opened or connections updated); never alive.
    let nodes = ipc::list_nodes(&names).unwrap();
    let serve_name = names.node_name("serve");
    assert!(
        !nodes.iter().any(|n| n.name == serve_name && n.alive),
        "{nodes:?}"
    );
    kids.serve("serve2", scene, &name, &[]);
    let back = until(Duration::from_secs(20), "the new planner's field", || {
        watch
            .poll()
            .filter(|t| t.serve_id != first.serve_id && t.generation == 1 && t.gain == 1.0)
    });
    assert_eq!(back.field_state, ipc::FIELD_LIVE);
    let nodes = ipc::list_nodes(&names).unwrap();
    assert!(nodes.iter().all(|n| n.alive), "dead nodes left: {nodes:?}");
}

#[test]
fn realtime_haptic_runs_and_reports_what_was_granted() {
    // Granted or not (CI may lack CAP_SYS_NICE / CAP_IPC_LOCK), the loop runs and the exit
    // statistics say which real-time steps were granted.
    let name = unique("rt");
    let haptic = |extra: &[&str]| {
        let mut args = vec!["haptic", "--name", &name];
        args.extend_from_slice(extra);
        run(&args)
    };
    let out = haptic(&[
        "--realtime",
        "--priority",
        "10",
        "--duration",
        "1",
        "--json",
    ]);
    assert!(
        out.status.success(),
        "{}",
        String::from_utf8_lossy(&out.stderr)
    );
    let v = json(&out);
    assert!(v["ticks"].as_u64().unwrap() > 0, "{v}");
    let rt = &v["realtime"];
    let fifo = rt["sched_fifo"].as_bool().expect("sched_fifo reported");
    let policy = rt["policy"].as_str().unwrap();
    assert_eq!(fifo, policy == "SCHED_FIFO 10", "{rt}");
    let steps = rt["steps"].as_array().unwrap();
    for step in ["cpu_affinity", "mlockall", "prefault_stack", "sched_fifo"] {
        let s = steps
            .iter()
            .find(|s| s["step"] == step)
            .unwrap_or_else(|| panic!("no {step} step in {rt}"));
        if s["granted"] == false {
            // A refused step is said on stderr, and the loop went on without it.
            let err = String::from_utf8_lossy(&out.stderr);
            assert!(err.contains(s["detail"].as_str().unwrap()), "{err}");
        }
    }
    eprintln!("real time granted: {fifo} ({policy}); {rt}");
    // Without --realtime there is no report; a priority outside SCHED_FIFO's range is bad
    // input (a step that is not permitted is skipped, one that cannot exist is an error).
    let out = haptic(&["--duration", "0.2", "--json"]);
    assert!(out.status.success());
    assert!(json(&out)["realtime"].is_null());
    let out = haptic(&[
        "--realtime",
        "--priority",
        "500",
        "--duration",
        "0.2",
        "--json",
    ]);
    let err = String::from_utf8_lossy(&out.stderr);
    assert_eq!(out.status.code(), Some(2), "{err}");
    assert!(err.contains("--priority = 500 is outside [1, 99]"), "{err}");
}

#[test]
fn a_planner_timeout_shorter_than_two_heartbeats_is_refused() {
    let name = unique("timeout");
    for bad in ["0", "0.05", "-1", "nan"] {
        let flag = format!("--planner-timeout={bad}");
        let out = run(&["haptic", "--name", &name, &flag, "--duration", "1"]);
        let err = String::from_utf8_lossy(&out.stderr);
        assert_eq!(out.status.code(), Some(2), "--planner-timeout {bad}: {err}");
        assert!(
            err.contains("--planner-timeout") && err.contains(">= 0.1"),
            "--planner-timeout {bad}: {err}"
        );
    }
}

/// The newest planner status of `names`, waiting for one (at most 30 s).
fn planner_status(names: &Names) -> ipc::Status {
    let node = ipc::node(names, "test-status").unwrap();
    let sub = ipc::status_service(&node, names)
        .unwrap()
        .subscriber_builder()
        .create()
        .unwrap();
    until(Duration::from_secs(30), "a planner heartbeat", || {
        ipc::newest(&sub).map(|s| *s.payload())
    })
}

#[test]
fn a_replan_whose_planner_stops_or_dies_before_replying_fails_at_once() {
    // zigzag_3d plans for seconds: the goal request waits behind the first plan.
    let scene = scene_path("zigzag_3d.toml");
    for (signal, needle) in [
        ("-INT", "stopped before it replied"),
        ("-KILL", "heartbeat stopped"),
    ] {
        let name = unique(&format!("gone{}", &signal[1..]));
        let names = Names::new(&name).unwrap();
        let mut kids = Children::new();
        // Not quiet: serve says when it queues the request.
        let serve = kids.spawn(
            "serve",
            &["serve", scene.to_str().unwrap(), "--name", &name],
        );
        let status = planner_status(&names);
        assert_eq!(
            status.state,
            ipc::STATE_PLANNING,
            "the first plan is still running"
        );
        let replan = kids.spawn(
            "replan",
            &[
                "replan",
                "--name",
                &name,
                "--goal",
                "0.9,0.9,0.1",
                "--timeout",
                "120",
            ],
        );
        until(Duration::from_secs(30), "serve queued the goal", || {
            kids.read("serve", "out")
                .contains("replanning for goal")
                .then_some(())
        });
        assert_eq!(
            planner_status(&names).state,
            ipc::STATE_PLANNING,
            "the first plan is still running"
        );
        let pid = kids.pid(serve).to_string();
        let killed = std::process::Command::new("kill")
            .args([signal, &pid])
            .status()
            .unwrap();
        assert!(killed.success());
        // Well within --timeout: the wait ends when the planner does.
        let (code, _, err) = kids.wait(replan, Duration::from_secs(20));
        assert_eq!(code, Some(1), "{signal}: {err}");
        assert!(err.contains(needle), "{signal}: {err}");
        assert!(!err.contains("--timeout"), "{signal}: {err}");
    }
}
