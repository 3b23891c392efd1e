//! `hfguide bench` and `hfguide export` write what other tools read: bench.json with
//! exactly the documented keys, an OMPL benchmark log in the layout the statistics
//! script reads, and Matrix Market systems whose x solves A x = b, row by row relative
//! to the row's own terms.

mod common;

use std::path::Path;

use common::{read_json, run as hfguide, run_ok};

const SCENE: &str = concat!(env!("CARGO_MANIFEST_DIR"), "/scenes/bend_corridor.toml");

/// `hfguide bench SCENE --solvers SOLVERS EXTRA... -q` into a fresh directory, which must
/// succeed: the directory (`bench.log` and the rest) and the rows of its `bench.json`.
fn bench(
    scene: &str,
    solvers: &str,
    extra: &[&str],
) -> (tempfile::TempDir, Vec<serde_json::Value>) {
    let dir = tempfile::tempdir().unwrap();
    let out = dir.path().join("b");
    let mut args = vec![
        "bench",
        scene,
        "--solvers",
        solvers,
        "--out",
        out.to_str().unwrap(),
        "-q",
    ];
    args.extend_from_slice(extra);
    run_ok(&args);
    let rows = read_json(&out.join("bench.json"));
    (
        dir,
        rows.as_array().expect("bench.json is an array").clone(),
    )
}

/// `hfguide export SCENE --solver SOLVER --out OUT` (the scene's solver without one).
fn export(scene: &str, solver: Option<&str>, out: &Path) -> std::process::Output {
    let mut args = vec!["export", scene, "--out", out.to_str().unwrap()];
    if let Some(s) = solver {
        args.extend(["--solver", s]);
    }
    hfguide(&args)
}

#[test]
fn bench_writes_json_with_exactly_the_keys_and_a_readable_ompl_log() {
    let (dir, rows) = bench(SCENE, "relaxation,cholesky", &["--runs", "2"]);
    let out = dir.path().join("b");
    assert_eq!(rows.len(), 2 * 2 * 2, "2 fields x 2 solvers x 2 runs");
    let first = rows[0].as_object().expect("a row is an object");
    let mut keys: Vec<&str> = first.keys().map(|k| k.as_str()).collect();
    keys.sort();
    let mut expected = vec![
        "scene",
        "field",
        "cells",
        "nnz",
        "solver",
        "setup_s",
        "solve_s",
        "iterations",
        "residual",
        "matvecs",
        "valid",
        "same_channel",
    ];
    expected.sort();
    assert_eq!(keys, expected);
    assert!(rows.iter().all(|r| r["valid"] == true));
    assert!(rows.iter().all(|r| r["same_channel"] == true), "{rows:?}");

    // The OMPL log, read the way ompl_benchmark_statistics.py reads it.
    let log = std::fs::read_to_string(out.join("bench.log")).unwrap();
    let mut lines = log.lines();
    assert!(lines.next().unwrap().starts_with("hfguide version "));
    assert!(lines.next().unwrap().starts_with("Experiment "));
    assert_eq!(lines.next().unwrap(), "0 experiment properties");
    assert!(lines.next().unwrap().starts_with("Running on "));
    assert!(lines.next().unwrap().starts_with("Starting at "));
    assert_eq!(lines.next().unwrap(), "<<<|");
    for l in lines.by_ref() {
        if l.starts_with("|>>>") {
            break;
        }
    }
    let first = |l: Option<&str>| l.unwrap().split_whitespace().next().unwrap().to_string();
    let _seed: u64 = first(lines.next()).parse().unwrap();
    let _time: f64 = first(lines.next()).parse().unwrap();
    let _memory: f64 = first(lines.next()).parse().unwrap();
    let _runs: f64 = first(lines.next()).parse().unwrap();
    let _total: f64 = first(lines.next()).parse().unwrap();
    let enums: usize = first(lines.next()).parse().unwrap();
    assert_eq!(enums, 1);
    // The parser numbers an enum's names from 0.
    let status_names: Vec<&str> = lines.next().unwrap().split('|').skip(1).collect();
    assert_eq!(status_names[6], "Exact solution");
    let planners: usize = first(lines.next()).parse().unwrap();
    assert_eq!(planners, 2);
    for _ in 0..planners {
        let name = lines.next().unwrap();
        assert!(name == "relaxation" || name == "cholesky");
        let common: usize = first(lines.next()).parse().unwrap();
        for _ in 0..common {
            lines.next();
        }
        let props: usize = first(lines.next()).parse().unwrap();
        let names: Vec<String> = (0..props)
            .map(|_| lines.next().unwrap().to_string())
            .collect();
        for p in [
            "time REAL",
            "memory REAL",
            "solved BOOLEAN",
            "iterations INTEGER",
            "residual REAL",
            "valid BOOLEAN",
            "same_channel BOOLEAN",
        ] {
            assert!(names.iter().any(|n| n == p), "missing run property {p}");
        }
        let runs: usize = first(lines.next()).parse().unwrap();
        assert_eq!(runs, 4);
        let column = |p: &str| names.iter().position(|n| n == p).unwrap();
        let (solved, status, valid) = (
            column("solved BOOLEAN"),
            column("status ENUM"),
            column("valid BOOLEAN"),
        );
        for _ in 0..runs {
            let values: Vec<&str> = lines.next().unwrap().split("; ").collect();
            assert_eq!(values.len(), props + 1, "each value followed by '; '");
            for v in &values[..props] {
                assert!(v.is_empty() || v.parse::<f64>().is_ok(), "{v:?}");
            }
            // OMPL's success is an exact solution: a valid field.
            assert_eq!(values[solved], values[valid], "{name}");
            let status_name = status_names[values[status].parse::<usize>().unwrap()];
            let expected = if values[valid] == "1" {
                "Exact solution"
            } else {
                "Approximate solution"
            };
            assert_eq!(status_name, expected, "{name}: {values:?}");
        }
        assert_eq!(lines.next().unwrap(), ".");
    }
}

fn read_vector(path: &Path) -> Vec<f64> {
    let text = std::fs::read_to_string(path).unwrap();
    let mut lines = text.lines().filter(|l| !l.starts_with('%'));
    let n: usize = lines
        .next()
        .unwrap()
        .split_whitespace()
        .next()
        .unwrap()
        .parse()
        .unwrap();
    let v: Vec<f64> = lines.map(|l| l.trim().parse().unwrap()).collect();
    assert_eq!(v.len(), n);
    v
}

/// An exported system: `A` (lower-triangle entries), `b`, `x`, and the comment lines of
/// the x file.
struct Exported {
    n: usize,
    lower: Vec<(usize, usize, f64)>,
    b: Vec<f64>,
    x: Vec<f64>,
    x_comment: String,
}

fn read_exported(out: &Path, field: &str) -> Exported {
    let text = std::fs::read_to_string(out.join(format!("{field}_A.mtx"))).unwrap();
    assert!(text.starts_with("%%MatrixMarket matrix coordinate real symmetric\n"));
    let mut lines = text.lines().filter(|l| !l.starts_with('%'));
    let head: Vec<usize> = lines
        .next()
        .unwrap()
        .split_whitespace()
        .map(|w| w.parse().unwrap())
        .collect();
    let n = head[0];
    let mut lower = Vec::new();
    for l in lines {
        let w: Vec<&str> = l.split_whitespace().collect();
        let (i, j): (usize, usize) = (w[0].parse().unwrap(), w[1].parse().unwrap());
        assert!(j <= i && i <= n, "lower triangle, 1-based");
        lower.push((i - 1, j - 1, w[2].parse::<f64>().unwrap()));
    }
    assert_eq!(lower.len(), head[2]);
    let b = read_vector(&out.join(format!("{field}_b.mtx")));
    let x = read_vector(&out.join(format!("{field}_x.mtx")));
    let cells = read_vector(&out.join(format!("{field}_cells.mtx")));
    assert_eq!((b.len(), x.len(), cells.len()), (n, n, n));
    let x_text = std::fs::read_to_string(out.join(format!("{field}_x.mtx"))).unwrap();
    let x_comment = x_text
        .lines()
        .filter(|l| l.starts_with('%'))
        .collect::<Vec<_>>()
        .join("\n");
    Exported {
        n,
        lower,
        b,
        x,
        x_comment,
    }
}

impl Exported {
    /// Per row: `|b - A x|_k / a_kk` (the solvers' scaled residual) and the componentwise
    /// relative residual `|b - A x|_k / (|b_k| + Σ_j |a_kj x_j|)`, which stays meaningful
    /// where the row's values are tiny.
    fn residuals(&self) -> Vec<(f64, f64)> {
        let n = self.n;
        let (mut ax, mut scale, mut diag) = (vec![0.0; n], vec![0.0; n], vec![0.0; n]);
        for &(i, j, a) in &self.lower {
            ax[i] += a * self.x[j];
            scale[i] += (a * self.x[j]).abs();
            if i != j {
                ax[j] += a * self.x[i];
                scale[j] += (a * self.x[i]).abs();
            } else {
                diag[i] = a;
            }
        }
        (0..n)
            .map(|k| {
                let r = (self.b[k] - ax[k]).abs();
                let terms = self.b[k].abs() + scale[k];
                (r / diag[k], if terms > 0.0 { r / terms } else { r })
            })
            .collect()
    }
}

#[test]
fn exported_systems_are_symmetric_matrix_market_and_x_solves_them_row_by_row() {
    // zigzag_2d's HF1 spans ~70 orders of magnitude: an absolute residual says nothing
    // about its tiny entries, the componentwise relative one does.
    let scene = concat!(env!("CARGO_MANIFEST_DIR"), "/scenes/zigzag_2d.toml");
    let dir = tempfile::tempdir().unwrap();
    let out = dir.path().join("e");
    let o = export(scene, None, &out);
    assert!(o.status.success(), "{}", String::from_utf8_lossy(&o.stderr));
    for field in ["hf1", "hf2"] {
        let e = read_exported(&out, field);
        assert!(
            e.x_comment.contains("x: cholesky solution"),
            "{}",
            e.x_comment
        );
        let tiny = e.x.iter().map(|v| v.abs()).fold(f64::INFINITY, f64::min);
        if field == "hf1" {
            assert!(
                tiny < 1e-30,
                "{field}: no tiny entry to check (smallest {tiny:e})"
            );
        }
        for (k, (scaled, relative)) in e.residuals().into_iter().enumerate() {
            assert!(scaled <= 1e-12, "{field}: row {k} residual {scaled:e}");
            assert!(
                relative <= 1e-12,
                "{field}: row {k} (x = {:e}) relative residual {relative:e}",
                e.x[k]
            );
        }
    }
}

#[test]
fn export_writes_the_named_solvers_validated_solution_or_nothing() {
    let dir = tempfile::tempdir().unwrap();
    // A 6-d scene with an iterative solver: x solves A x = b to its tolerance.
    let scene = concat!(
        env!("CARGO_MANIFEST_DIR"),
        "/scenes/bench/window_6d_6k.toml"
    );
    let out = dir.path().join("six");
    let o = export(scene, Some("cg-jacobi"), &out);
    assert!(o.status.success(), "{}", String::from_utf8_lossy(&o.stderr));
    for field in ["hf1", "hf2"] {
        let e = read_exported(&out, field);
        assert!(
            e.x_comment.contains("x: cg-jacobi solution"),
            "{}",
            e.x_comment
        );
        let worst = e.residuals().iter().map(|r| r.0).fold(0.0, f64::max);
        assert!(
            worst <= 1e-12,
            "{field}: scaled residual {worst:e} above the tolerance"
        );
    }
    // CG stopped at the ordinary tolerance leaves zigzag_2d's HF1 invalid: exit 1,
    // nothing written.
    let zigzag = concat!(env!("CARGO_MANIFEST_DIR"), "/scenes/zigzag_2d.toml");
    let out = dir.path().join("invalid");
    let o = export(zigzag, Some("cg-jacobi"), &out);
    let err = String::from_utf8_lossy(&o.stderr);
    assert_eq!(o.status.code(), Some(1), "{err}");
    assert!(
        err.contains("HF1 from solver cg-jacobi is not a valid field"),
        "{err}"
    );
    assert!(!out.exists());
    // An unknown solver is bad input.
    let o = export(scene, Some("banana"), &out);
    let err = String::from_utf8_lossy(&o.stderr);
    assert_eq!(o.status.code(), Some(2), "{err}");
    assert!(err.contains("--solver") && err.contains("banana"), "{err}");
    assert!(!out.exists());
}

#[test]
fn replan_writes_one_plan_per_goal_ending_at_that_goal() {
    let dir = tempfile::tempdir().unwrap();
    let goals = dir.path().join("goals.txt");
    std::fs::write(&goals, "# two goals\n0.1 0.7\n0.55, 0.6\n").unwrap();
    let replan = |out: &Path| {
        let (goals, out) = (goals.to_str().unwrap(), out.to_str().unwrap());
        hfguide(&["replan", SCENE, "--goals", goals, "--out", out, "-q"])
    };
    let out = dir.path().join("r");
    let o = replan(&out);
    assert!(o.status.success(), "{}", String::from_utf8_lossy(&o.stderr));
    for (label, goal) in [("goal-001", [0.1, 0.7]), ("goal-002", [0.55, 0.6])] {
        let plan = read_json(&out.join(label).join("plan.json"));
        let last = common::numbers(plan["path"].as_array().unwrap().last().unwrap());
        assert_eq!(last, goal);
    }
    let timing = read_json(&out.join("replan.json"));
    assert_eq!(timing.as_array().unwrap().len(), 3, "cold + two goals");

    // A malformed goals file: exit 2 naming the line, nothing written.
    std::fs::write(&goals, "0.1 0.7\n0.2 banana\n").unwrap();
    let out2 = dir.path().join("r2");
    let o = replan(&out2);
    assert_eq!(o.status.code(), Some(2));
    let err = String::from_utf8_lossy(&o.stderr);
    assert!(err.contains(":2:") && err.contains("banana"), "{err}");
    assert!(!out2.exists());
}

/// The names in `dir`, sorted (hidden temporaries included).
fn names(dir: &Path) -> Vec<String> {
    let mut n: Vec<String> = std::fs::read_dir(dir)
        .unwrap()
        .map(|e| e.unwrap().file_name().to_string_lossy().into_owned())
        .collect();
    n.sort();
    n
}

/// A command whose last output file cannot be written (a directory of that name is in
/// the way) exits 2 naming it and writes none of its files.
#[test]
fn a_command_that_cannot_write_one_output_writes_none() {
    let dir = tempfile::tempdir().unwrap();
    let goals = dir.path().join("goals.txt");
    std::fs::write(&goals, "0.1 0.7\n").unwrap();
    let goals = goals.to_str().unwrap();
    let cases: [(&str, &[&str]); 4] = [
        ("hf2_x.mtx", &["export", SCENE]),
        (
            "bench.log",
            &["bench", SCENE, "--solvers", "cholesky", "-q"],
        ),
        (
            "trajectory.png",
            &["sim", SCENE, "--seed", "1", "--duration", "20"],
        ),
        ("replan.json", &["replan", SCENE, "--goals", goals, "-q"]),
    ];
    for (k, (blocked, args)) in cases.iter().enumerate() {
        let out = dir.path().join(format!("out{k}"));
        std::fs::create_dir_all(out.join(blocked)).unwrap();
        let mut all = args.to_vec();
        all.extend(["--out", out.to_str().unwrap()]);
        let o = hfguide(&all);
        let err = String::from_utf8_lossy(&o.stderr);
        assert_eq!(o.status.code(), Some(2), "{args:?}: {err}");
        assert!(
            err.contains(blocked) && !err.contains("panicked"),
            "{args:?}: {err}"
        );
        assert_eq!(names(&out), [*blocked], "{args:?} wrote something");
    }
}

/// A second replan into the same directory leaves only its own plans: a goal that now
/// fails, or one beyond its goals, has no plan.json of the earlier run.
#[test]
fn replan_removes_the_plans_an_earlier_run_left() {
    let dir = tempfile::tempdir().unwrap();
    let goals = dir.path().join("goals.txt");
    let out = dir.path().join("r");
    let replan = |text: &str| {
        std::fs::write(&goals, text).unwrap();
        let (g, o) = (goals.to_str().unwrap(), out.to_str().unwrap());
        hfguide(&["replan", SCENE, "--goals", g, "--out", o, "-q"])
    };
    assert!(replan("0.1 0.7\n0.55, 0.6\n0.12 0.68\n").status.success());
    assert_eq!(
        names(&out),
        ["cold", "goal-001", "goal-002", "goal-003", "replan.json"]
    );
    assert!(replan("0.12 0.68\n").status.success());
    assert_eq!(names(&out), ["cold", "goal-001", "replan.json"]);
    let plan = read_json(&out.join("goal-001").join("plan.json"));
    let last = common::numbers(plan["path"].as_array().unwrap().last().unwrap());
    assert_eq!(last, [0.12, 0.68], "goal-001 is this run's");
}

/// Bench rows and logs are named by scene and solver: two scenes of one name, a solver
/// named twice and a run count out of range are bad input.
#[test]
fn bench_refuses_ambiguous_rows_and_absurd_run_counts() {
    let dir = tempfile::tempdir().unwrap();
    let copy = dir.path().join("copy.toml");
    std::fs::copy(SCENE, &copy).unwrap();
    // Two names that become one log file name.
    let text = std::fs::read_to_string(SCENE).unwrap();
    let (spaced, underscored) = (
        dir.path().join("spaced.toml"),
        dir.path().join("under.toml"),
    );
    std::fs::write(
        &spaced,
        text.replace("name = \"bend-corridor\"", "name = \"bend c\""),
    )
    .unwrap();
    std::fs::write(
        &underscored,
        text.replace("name = \"bend-corridor\"", "name = \"bend_c\""),
    )
    .unwrap();
    let out = dir.path().join("b");
    let o = out.to_str().unwrap();
    let cases: [(&[&str], &[&str]); 5] = [
        (
            &[
                "bench",
                SCENE,
                copy.to_str().unwrap(),
                "--solvers",
                "cholesky",
            ],
            &["copy.toml", "named"],
        ),
        (
            &[
                "bench",
                spaced.to_str().unwrap(),
                underscored.to_str().unwrap(),
                "--solvers",
                "cholesky",
            ],
            &["under.toml", "bench-bend_c-HF1.log"],
        ),
        (
            &["bench", SCENE, "--solvers", "cholesky,cholesky"],
            &["cholesky", "twice"],
        ),
        (&["bench", SCENE, "--runs", "0"], &["--runs", "1..=1000"]),
        (&["bench", SCENE, "--runs", "1001"], &["--runs", "1..=1000"]),
    ];
    for (args, needles) in cases {
        let mut all = args.to_vec();
        all.extend(["--out", o, "-q"]);
        let r = hfguide(&all);
        let err = String::from_utf8_lossy(&r.stderr);
        assert_eq!(r.status.code(), Some(2), "{args:?}: {err}");
        assert!(needles.iter().all(|n| err.contains(n)), "{args:?}: {err}");
        assert!(!out.exists(), "{args:?} wrote {out:?}");
    }
}

/// An absurdly fine motion resolution must not overflow the step count (motions would
/// then be checked at their endpoints only and a colliding path would pass).
#[test]
fn an_absurd_motion_resolution_is_bad_input() {
    let dir = tempfile::tempdir().unwrap();
    let text = std::fs::read_to_string(concat!(
        env!("CARGO_MANIFEST_DIR"),
        "/scenes/peg_in_hole.toml"
    ))
    .unwrap();
    let text = text.replace("motion_resolution = 0.0003", "motion_resolution = 1e-300");
    assert!(text.contains("1e-300"));
    let scene = dir.path().join("peg.toml");
    std::fs::write(&scene, text).unwrap();
    let out = dir.path().join("o");
    let o = hfguide(&[
        "plan",
        scene.to_str().unwrap(),
        "--out",
        out.to_str().unwrap(),
    ]);
    assert_eq!(o.status.code(), Some(2));
    assert!(String::from_utf8_lossy(&o.stderr).contains("motion_resolution"));
    assert!(!out.exists());
}

#[test]
fn relaxation_to_valid_sweeps_on_where_the_ordinary_tolerance_leaves_an_invalid_field() {
    // zigzag_3d: Gauss-Seidel stopped at the ordinary tolerance leaves HF1 invalid (the
    // precision problem); the paper's stopping rule sweeps on until the field is valid.
    let scene = concat!(env!("CARGO_MANIFEST_DIR"), "/scenes/zigzag_3d.toml");
    let (_dir, rows) = bench(scene, "relaxation,relaxation-valid", &[]);
    let row = |field: &str, solver: &str| {
        rows.iter()
            .find(|r| r["field"] == field && r["solver"] == solver)
            .unwrap_or_else(|| panic!("no row {field} {solver}"))
            .clone()
    };
    let (plain, to_valid) = (row("HF1", "relaxation"), row("HF1", "relaxation-valid"));
    assert_eq!(plain["valid"], false, "{plain}");
    assert_eq!(to_valid["valid"], true, "{to_valid}");
    let sweeps = |r: &serde_json::Value| r["iterations"].as_u64().unwrap();
    assert!(sweeps(&to_valid) > sweeps(&plain), "{plain} vs {to_valid}");
    // Where the ordinary tolerance already gives a valid field, the two are the same.
    let (plain, to_valid) = (row("HF2", "relaxation"), row("HF2", "relaxation-valid"));
    assert_eq!(plain["valid"], true, "{plain}");
    assert_eq!(sweeps(&to_valid), sweeps(&plain));
}

#[test]
fn every_solver_is_named_in_the_help_and_in_the_unknown_solver_error() {
    let help = String::from_utf8(hfguide(&["plan", "--help"]).stdout).unwrap();
    let o = hfguide(&["bench", SCENE, "--solvers", "banana", "-q"]);
    assert_eq!(o.status.code(), Some(2));
    let error = String::from_utf8_lossy(&o.stderr).to_string();
    for &name in hfguide_solvers::SOLVER_NAMES {
        assert!(
            help.contains(name),
            "plan --help does not name {name}:\n{help}"
        );
        assert!(
            error.contains(name),
            "the error does not name {name}: {error}"
        );
    }
    assert!(error.contains("relaxation-valid"), "{error}");
}

/// The run lines of an OMPL log's planner `solver`: its property names and each run's
/// values.
fn ompl_runs(log: &str, solver: &str) -> (Vec<String>, Vec<Vec<String>>) {
    let lines: Vec<&str> = log.lines().collect();
    let at = lines.iter().position(|l| *l == solver).unwrap();
    let props: usize = lines[at + 2].split(' ').next().unwrap().parse().unwrap();
    let names = lines[at + 3..at + 3 + props]
        .iter()
        .map(|s| s.to_string())
        .collect();
    let runs: usize = lines[at + 3 + props]
        .split(' ')
        .next()
        .unwrap()
        .parse()
        .unwrap();
    let values = lines[at + 4 + props..at + 4 + props + runs]
        .iter()
        .map(|l| l.split("; ").map(|v| v.to_string()).collect())
        .collect();
    (names, values)
}

#[test]
fn ompl_logs_give_failed_runs_their_status_and_each_scene_its_own_log() {
    let dir = tempfile::tempdir().unwrap();
    // Three iterations: relaxation runs out of them, the direct solver needs one.
    let maze = std::fs::read_to_string(concat!(env!("CARGO_MANIFEST_DIR"), "/scenes/maze_2d.toml"))
        .unwrap()
        .replace("[planner]", "[planner]\nmax_iterations = 3\nseed = 7")
        .replace("name = \"maze-2d\"", "name = \"capped\"");
    let capped = dir.path().join("capped.toml");
    std::fs::write(&capped, maze).unwrap();
    let out = dir.path().join("b");
    run_ok(&[
        "bench",
        capped.to_str().unwrap(),
        SCENE,
        "--solvers",
        "relaxation,relaxation-valid,cholesky",
        "--out",
        out.to_str().unwrap(),
        "-q",
    ]);
    let log = std::fs::read_to_string(out.join("bench-capped-HF1.log")).unwrap();
    let status_names: Vec<&str> = log
        .lines()
        .find(|l| l.starts_with("status|"))
        .unwrap()
        .split('|')
        .skip(1)
        .collect();
    for (solver, expected) in [
        ("relaxation", "Timeout"),
        ("relaxation-valid", "Timeout"),
        ("cholesky", "Exact solution"),
    ] {
        let (names, runs) = ompl_runs(&log, solver);
        let column = |p: &str| names.iter().position(|n| n == p).unwrap();
        for values in runs {
            let status = status_names[values[column("status ENUM")].parse::<usize>().unwrap()];
            assert_eq!(status, expected, "{solver}: {values:?}");
            let iterations: usize = values[column("iterations INTEGER")].parse().unwrap();
            if expected == "Timeout" {
                // A failed run still reports how far it got.
                assert!(iterations >= 3, "{solver}: {values:?}");
                assert!(values[column("residual REAL")].parse::<f64>().is_ok());
                assert_eq!(values[column("solved BOOLEAN")], "0");
                let ran: f64 = values[column("solve time REAL")].parse().unwrap();
                assert!(ran > 0.0, "{solver}: the time it ran: {values:?}");
            }
        }
    }
    // A scene's log describes that scene alone, with its own seed.
    let setup: Vec<&str> = log
        .split("<<<|\n")
        .nth(1)
        .unwrap()
        .split("|>>>")
        .next()
        .unwrap()
        .lines()
        .filter(|l| l.starts_with("scene "))
        .collect();
    assert_eq!(setup.len(), 1, "{setup:?}");
    assert!(setup[0].starts_with("scene capped "), "{setup:?}");
    assert!(log.contains("\n7 is the random seed\n"));
    let other = std::fs::read_to_string(out.join("bench-bend-corridor-HF1.log")).unwrap();
    assert!(!other.contains("scene capped "));
    // One start time for every log of a bench.
    let started = |l: &str| {
        l.lines()
            .find(|l| l.starts_with("Starting at "))
            .unwrap()
            .to_string()
    };
    let all = std::fs::read_to_string(out.join("bench.log")).unwrap();
    assert_eq!(started(&log), started(&all));
    assert_eq!(started(&other), started(&all));
}
