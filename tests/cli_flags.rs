//! Flag values and data lines out of range are bad input for every command: exit 2 with
//! the flag (or file and line) and the value named, no panic, nothing written, and no
//! waiting for a planner that a bad flag would only have been sent to.

mod common;

use std::time::{Duration, Instant};

use common::run;

const SCENE: &str = concat!(env!("CARGO_MANIFEST_DIR"), "/scenes/bend_corridor.toml");

/// Exit 2 within a few seconds, every needle on stderr, no panic.
fn refused(args: &[&str], needles: &[&str]) {
    let t = Instant::now();
    let out = run(args);
    let err = String::from_utf8_lossy(&out.stderr);
    assert_eq!(out.status.code(), Some(2), "{args:?}: {err}");
    assert!(!err.contains("panicked"), "{args:?}: {err}");
    for n in needles {
        assert!(err.contains(n), "{args:?}: {n:?} not in {err}");
    }
    assert!(
        t.elapsed() < Duration::from_secs(10),
        "{args:?} took {:?}",
        t.elapsed()
    );
}

#[test]
fn out_of_range_flags_are_refused_before_anything_runs() {
    let dir = tempfile::tempdir().unwrap();
    let out = dir.path().join("out");
    let o = out.to_str().unwrap();
    let name = format!("flags-{}", std::process::id());
    let cases: &[(&[&str], &[&str])] = &[
        (
            &["serve", SCENE, "--name", &name, "--duration", "nan"],
            &["--duration", "NaN", "finite"],
        ),
        (
            &["serve", SCENE, "--name", &name, "--duration", "0"],
            &["--duration", "0"],
        ),
        (
            &["serve", SCENE, "--name", &name, "--threads", "1000"],
            &["--threads", "1000"],
        ),
        (
            &["monitor", "--name", &name, "--duration", "inf"],
            &["--duration", "inf", "finite"],
        ),
        (
            &["haptic", "--name", &name, "--realtime", "--priority", "0"],
            &["--priority", "0"],
        ),
        (
            &["haptic", "--name", &name, "--realtime", "--cpu", "99999"],
            &["--cpu", "99999"],
        ),
        (
            &["haptic", "--name", &name, "--rate", "1e9"],
            &["--rate", "1000000000"],
        ),
        (
            &["haptic", "--name", &name, "--spin-us", "1e9"],
            &["--spin-us", "1000000000"],
        ),
        (
            &["sim", SCENE, "--feedback-scale", "1e4", "--out", o],
            &["--feedback-scale", "10000"],
        ),
        (
            &["replan", "--name", &name, "--goal", "nan,0.7"],
            &["--goal", "not finite"],
        ),
        (
            &["replan", "--name", &name, "--goal", "0.1,,0.7"],
            &["--goal", "empty"],
        ),
        (
            &[
                "replan",
                "--name",
                &name,
                "--goal",
                "0.1,0.7",
                "--timeout",
                "0",
            ],
            &["--timeout", "0"],
        ),
        (
            &["guide", SCENE, "--at", "0.9,,0.15"],
            &["--at", "coordinate 1 is empty"],
        ),
        (
            &[
                "guide",
                SCENE,
                "--plan",
                "p.json",
                "--max-level",
                "3",
                "--at",
                "0.9,0.15",
            ],
            &["--max-level", "--plan"],
        ),
        (
            &[
                "sim", SCENE, "--plan", "p.json", "--solver", "sor", "--out", o,
            ],
            &["--solver", "--plan"],
        ),
    ];
    for (args, needles) in cases {
        refused(args, needles);
    }
    assert!(!out.exists(), "something was written to {out:?}");
}

#[test]
fn goals_files_name_the_line_of_an_empty_value_a_non_finite_one_and_a_colliding_goal() {
    let dir = tempfile::tempdir().unwrap();
    let goals = dir.path().join("goals.txt");
    let out = dir.path().join("out");
    for (text, needles) in [
        ("0.1,,0.7\n", &["goals.txt:1", "empty"][..]),
        ("0.1 0.7\nnan 0.7\n", &["goals.txt:2", "not finite"][..]),
        (
            "# a comment\n0.1 0.7\n\n0.2 0.2\n",
            &["goals.txt:4", "collision"][..],
        ),
        // Every colliding goal is named, and a byte-order mark is no part of a number.
        (
            "\u{feff}0.1 0.7\n0.2 0.2\n0.1 0.7\n0.1 0.1\n",
            &["2 of 4 goals", "goals.txt:2: goal 2", "goals.txt:4: goal 4"][..],
        ),
    ] {
        std::fs::write(&goals, text).unwrap();
        let (g, o) = (goals.to_str().unwrap(), out.to_str().unwrap());
        refused(&["replan", SCENE, "--goals", g, "--out", o, "-q"], needles);
        assert!(!out.exists());
    }
}

#[test]
fn a_min_level_that_fills_memory_is_refused() {
    let dir = tempfile::tempdir().unwrap();
    let scene = dir.path().join("fine.toml");
    std::fs::write(
        &scene,
        "kind = \"cspace\"\ndimension = 2\nstart = [0.1, 0.1]\ngoal = [0.9, 0.9]\n\n\
         [planner]\nmax_level = 20\nmin_level = 20\nmax_cells = 9223372036854775807\n",
    )
    .unwrap();
    let out = dir.path().join("out");
    refused(
        &[
            "plan",
            scene.to_str().unwrap(),
            "--out",
            out.to_str().unwrap(),
        ],
        &["min_level = 20", "cells"],
    );
    assert!(!out.exists());
}
