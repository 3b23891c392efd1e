//! `hfguide plan` on bad input, failing plans and usage errors: the exit code, a message
//! that says what is wrong and where, and nothing written. Plus a success sanity check and
//! determinism of plan.json.

use std::path::{Path, PathBuf};
use std::process::{Command, Output};

use tempfile::TempDir;

/// A valid 2-d scene the error cases are derived from.
const BASE: &str = r#"kind = "cspace"
name = "base"
dimension = 2
start = [0.9, 0.15]
goal = [0.1, 0.65]

[planner]
max_level = 5

[[obstacle]]
min = [0.0, 0.0]
max = [0.45, 0.55]

[[obstacle]]
min = [0.65, 0.35]
max = [1.0, 1.0]
"#;

/// `text` with `from` replaced by `to`; panics when `from` is absent, so that a test never
/// silently runs on the unmodified scene.
fn edit(text: &str, from: &str, to: &str) -> String {
    assert!(text.contains(from), "{from:?} not in scene text");
    text.replacen(from, to, 1)
}

/// A scene written into a fresh temporary directory, and a not-yet-existing output
/// directory inside it.
struct Case {
    dir: TempDir,
    file_name: String,
    scene: PathBuf,
    out: PathBuf,
}

impl Case {
    fn new(file_name: &str, text: &str) -> Case {
        let dir = tempfile::tempdir().expect("tempdir");
        let scene = dir.path().join(file_name);
        std::fs::write(&scene, text).expect("write scene");
        let out = dir.path().join("out");
        Case {
            dir,
            file_name: file_name.to_string(),
            scene,
            out,
        }
    }

    /// Runs `hfguide plan SCENE --out OUT -q ARGS...` in the temporary directory.
    fn plan(&self, args: &[&str]) -> Output {
        let mut cmd = hfguide();
        cmd.arg("plan")
            .arg(&self.scene)
            .arg("--out")
            .arg(&self.out)
            .arg("-q")
            .args(args);
        cmd.current_dir(self.dir.path());
        cmd.output().expect("run hfguide")
    }

    /// Nothing but the scene file (and possibly an empty `out`) is in the directory: no
    /// plan.json, no plan.png, no temporary files anywhere.
    fn assert_nothing_written(&self) {
        assert!(!self.out.join("plan.json").exists(), "plan.json written");
        assert!(!self.out.join("plan.png").exists(), "plan.png written");
        if self.out.exists() {
            let left = entries(&self.out);
            assert!(left.is_empty(), "--out directory not empty: {left:?}");
        }
        let stray: Vec<String> = entries(self.dir.path())
            .into_iter()
            .filter(|n| *n != self.file_name && n != "out")
            .collect();
        assert!(stray.is_empty(), "stray files beside the scene: {stray:?}");
    }
}

fn hfguide() -> Command {
    Command::new(env!("CARGO_BIN_EXE_hfguide"))
}

fn entries(dir: &Path) -> Vec<String> {
    let mut names: Vec<String> = std::fs::read_dir(dir)
        .expect("read_dir")
        .map(|e| {
            e.expect("dir entry")
                .file_name()
                .to_string_lossy()
                .into_owned()
        })
        .collect();
    names.sort();
    names
}

fn stderr(out: &Output) -> String {
    String::from_utf8_lossy(&out.stderr).into_owned()
}

/// Exit code `code`, an `error: ` message on stderr that contains every needle, no panic.
fn assert_fails(out: &Output, code: i32, needles: &[&str]) {
    let err = stderr(out);
    let shown = format!(
        "status {:?}\n--- stderr ---\n{err}\n--- stdout ---\n{}",
        out.status.code(),
        String::from_utf8_lossy(&out.stdout)
    );
    assert!(!err.contains("panicked"), "panicked:\n{shown}");
    assert_eq!(out.status.code(), Some(code), "wrong exit code:\n{shown}");
    if code != 0 {
        assert!(err.contains("error"), "no error message:\n{shown}");
    }
    for needle in needles {
        assert!(err.contains(needle), "stderr lacks {needle:?}:\n{shown}");
    }
}

/// Writes `text` as `file_name`, plans it with `args`, expects failure `code` with the
/// needles in the message (for bad input, exit 2, the file name is always required), and
/// that nothing was written.
fn expect_scene_error(file_name: &str, text: &str, args: &[&str], code: i32, needles: &[&str]) {
    let case = Case::new(file_name, text);
    let out = case.plan(args);
    let mut all = if code == 2 { vec![file_name] } else { vec![] };
    all.extend_from_slice(needles);
    assert_fails(&out, code, &all);
    if code == 2 {
        assert!(
            stderr(&out).starts_with("error: "),
            "message not prefixed with \"error: \":\n{}",
            stderr(&out)
        );
    }
    case.assert_nothing_written();
}

fn manifest_dir() -> PathBuf {
    PathBuf::from(env!("CARGO_MANIFEST_DIR"))
}

// ---------------------------------------------------------------------------------------
// Malformed files and kinds.

#[test]
fn malformed_toml_names_line() {
    // The unterminated array is on line 4, the last line of the file.
    let text = "kind = \"cspace\"\ndimension = 2\ngoal = [0.1, 0.65]\nstart = [0.9, ";
    expect_scene_error("malformed.toml", text, &[], 2, &["line 4"]);
}

#[test]
fn missing_kind() {
    let text = edit(BASE, "kind = \"cspace\"\n", "");
    expect_scene_error(
        "no_kind.toml",
        &text,
        &[],
        2,
        &["kind", "missing", "cspace"],
    );
}

#[test]
fn unknown_kind() {
    let text = edit(BASE, "kind = \"cspace\"", "kind = \"banana\"");
    expect_scene_error("banana.toml", &text, &[], 2, &["kind", "banana", "cspace"]);
}

#[test]
fn dimension_zero() {
    let text = edit(BASE, "dimension = 2", "dimension = 0");
    expect_scene_error("dim0.toml", &text, &[], 2, &["dimension", "= 0", "1..=8"]);
}

#[test]
fn dimension_nine() {
    let text = edit(BASE, "dimension = 2", "dimension = 9");
    expect_scene_error("dim9.toml", &text, &[], 2, &["dimension", "= 9", "1..=8"]);
}

#[test]
fn start_wrong_length() {
    let text = edit(BASE, "start = [0.9, 0.15]", "start = [0.9, 0.15, 0.5]");
    expect_scene_error(
        "start3.toml",
        &text,
        &[],
        2,
        &["start", "3 values", "dimension = 2"],
    );
}

#[test]
fn obstacle_max_wrong_length() {
    let text = edit(BASE, "max = [1.0, 1.0]", "max = [1.0, 1.0, 1.0]");
    expect_scene_error(
        "obstacle_len.toml",
        &text,
        &[],
        2,
        &["obstacle[1].max", "3 values", "dimension = 2"],
    );
}

#[test]
fn obstacle_min_greater_than_max() {
    let text = edit(BASE, "min = [0.65, 0.35]", "min = [0.65, 1.5]");
    expect_scene_error(
        "inverted.toml",
        &text,
        &[],
        2,
        &["obstacle[1]", "min[1] = 1.5", "max[1] = 1"],
    );
}

// ---------------------------------------------------------------------------------------
// Start and goal.

#[test]
fn start_outside_cube() {
    let text = edit(BASE, "start = [0.9, 0.15]", "start = [1.5, 0.15]");
    expect_scene_error(
        "outside.toml",
        &text,
        &[],
        2,
        &["start", "1.5", "unit cube"],
    );
}

#[test]
fn goal_inside_obstacle() {
    let text = edit(BASE, "goal = [0.1, 0.65]", "goal = [0.8, 0.6]");
    expect_scene_error(
        "goal_blocked.toml",
        &text,
        &[],
        2,
        &["goal", "0.8", "obstacle[1]"],
    );
}

#[test]
fn start_on_obstacle_boundary() {
    // x = 0.65 is the lower face of obstacle[1]; boxes are closed.
    let text = edit(BASE, "start = [0.9, 0.15]", "start = [0.65, 0.5]");
    expect_scene_error(
        "on_boundary.toml",
        &text,
        &[],
        2,
        &["start", "0.65", "obstacle[1]"],
    );
}

// ---------------------------------------------------------------------------------------
// Unknown keys and wrong types.

#[test]
fn unknown_top_level_key() {
    let text = edit(BASE, "name = \"base\"", "name = \"base\"\ncolour = \"red\"");
    expect_scene_error("top_key.toml", &text, &[], 2, &["colour", "line 3"]);
}

#[test]
fn unknown_planner_key() {
    let text = edit(BASE, "max_level = 5", "max_level = 5\nmax_levle = 6");
    expect_scene_error("planner_key.toml", &text, &[], 2, &["max_levle", "line 9"]);
}

#[test]
fn wrong_type_dimension() {
    let text = edit(BASE, "dimension = 2", "dimension = \"two\"");
    expect_scene_error(
        "wrong_type.toml",
        &text,
        &[],
        2,
        &["dimension", "two", "line 3"],
    );
}

// ---------------------------------------------------------------------------------------
// Solver and resolution.

#[test]
fn unknown_solver_flag() {
    let case = Case::new("solver_flag.toml", BASE);
    let out = case.plan(&["--solver", "banana"]);
    assert_fails(&out, 2, &["--solver", "banana", "relaxation", "cholesky"]);
    case.assert_nothing_written();
}

#[test]
fn unknown_solver_in_scene() {
    let text = edit(BASE, "max_level = 5", "max_level = 5\nsolver = \"banana\"");
    expect_scene_error(
        "solver_key.toml",
        &text,
        &[],
        2,
        &["planner.solver", "banana", "relaxation", "cholesky"],
    );
}

#[test]
fn max_level_flag_zero() {
    let case = Case::new("level0.toml", BASE);
    let out = case.plan(&["--max-level", "0"]);
    assert_fails(&out, 2, &["--max-level", "0", "1..=20"]);
    case.assert_nothing_written();
}

#[test]
fn max_level_flag_ninety_nine() {
    let case = Case::new("level99.toml", BASE);
    let out = case.plan(&["--max-level", "99"]);
    assert_fails(&out, 2, &["--max-level", "99", "1..=20"]);
    case.assert_nothing_written();
}

/// A `--max-level` below the scene's `min_level` (its default 3 in the plane, or one the
/// scene sets) lowers `min_level` with it: the plan runs at that resolution.
#[test]
fn max_level_flag_below_min_level_plans_at_that_level() {
    let explicit = edit(BASE, "max_level = 5", "max_level = 5\nmin_level = 4");
    for (text, level) in [(BASE, "1"), (BASE, "2"), (explicit.as_str(), "3")] {
        let case = Case::new("below_min.toml", text);
        let out = case.plan(&["--max-level", level]);
        let err = stderr(&out);
        assert!(!err.contains("panicked"), "--max-level {level}: {err}");
        match out.status.code() {
            Some(0) => {
                let plan: serde_json::Value = serde_json::from_str(
                    &std::fs::read_to_string(case.out.join("plan.json")).expect("plan.json"),
                )
                .expect("json");
                assert_eq!(plan["max_level"], level.parse::<u64>().unwrap());
            }
            Some(1) => assert!(err.contains(&format!("max_level = {level}")), "{err}"),
            code => panic!("--max-level {level}: exit {code:?}: {err}"),
        }
    }
}

#[test]
fn absurd_resolution_for_memory() {
    let text = r#"kind = "cspace"
dimension = 6
start = [0.1, 0.1, 0.1, 0.1, 0.1, 0.1]
goal = [0.9, 0.9, 0.9, 0.9, 0.9, 0.9]

[planner]
max_level = 20

[[obstacle]]
min = [0.4, 0.4, 0.4, 0.4, 0.4, 0.4]
max = [0.6, 0.6, 0.6, 0.6, 0.6, 0.6]
"#;
    expect_scene_error(
        "absurd6d.toml",
        text,
        &[],
        2,
        &["absurd", "max_level", "20"],
    );
}

// ---------------------------------------------------------------------------------------
// Invalid planner values.

#[test]
fn split_transparency_out_of_range() {
    let text = edit(
        BASE,
        "max_level = 5",
        "max_level = 5\nsplit_transparency = 1.5",
    );
    expect_scene_error(
        "split.toml",
        &text,
        &[],
        2,
        &["planner.split_transparency", "1.5"],
    );
}

#[test]
fn refinement_unknown() {
    let text = edit(
        BASE,
        "max_level = 5",
        "max_level = 5\nrefinement = \"widest\"",
    );
    expect_scene_error(
        "refinement.toml",
        &text,
        &[],
        2,
        &["planner.refinement", "widest", "stuck-face"],
    );
}

#[test]
fn samples_per_cell_zero() {
    let text = edit(BASE, "max_level = 5", "max_level = 5\nsamples_per_cell = 0");
    expect_scene_error(
        "samples.toml",
        &text,
        &[],
        2,
        &["planner.samples_per_cell", "= 0"],
    );
}

#[test]
fn tolerance_too_loose() {
    let text = edit(BASE, "max_level = 5", "max_level = 5\ntolerance = 0.1");
    expect_scene_error(
        "tolerance.toml",
        &text,
        &[],
        2,
        &["planner.tolerance", "0.1"],
    );
}

#[test]
fn boundary_unknown() {
    let text = edit(
        BASE,
        "max_level = 5",
        "max_level = 5\nboundary = \"wobbly\"",
    );
    expect_scene_error(
        "boundary.toml",
        &text,
        &[],
        2,
        &["planner.boundary", "wobbly", "obstacle", "free"],
    );
}

#[test]
fn planner_max_level_out_of_range() {
    let text = edit(BASE, "max_level = 5", "max_level = 0");
    expect_scene_error(
        "planner_level.toml",
        &text,
        &[],
        2,
        &["planner.max_level", "= 0", "1..=20"],
    );
}

// ---------------------------------------------------------------------------------------
// Files.

#[test]
fn nonexistent_scene_file() {
    let dir = tempfile::tempdir().expect("tempdir");
    let scene = dir.path().join("no_such_scene.toml");
    let out_dir = dir.path().join("out");
    let out = hfguide()
        .arg("plan")
        .arg(&scene)
        .arg("--out")
        .arg(&out_dir)
        .arg("-q")
        .current_dir(dir.path())
        .output()
        .expect("run hfguide");
    assert_fails(&out, 2, &[&scene.display().to_string()]);
    assert!(entries(dir.path()).is_empty(), "{:?}", entries(dir.path()));
}

#[test]
fn out_is_a_regular_file() {
    let case = Case::new("out_file.toml", BASE);
    std::fs::write(&case.out, "keep me").expect("write file");
    let out = case.plan(&[]);
    assert_fails(
        &out,
        2,
        &["--out", &case.out.display().to_string(), "not a directory"],
    );
    assert_eq!(std::fs::read_to_string(&case.out).unwrap(), "keep me");
    let names = entries(case.dir.path());
    assert_eq!(names, vec!["out".to_string(), "out_file.toml".to_string()]);
}

// ---------------------------------------------------------------------------------------
// Planning failures (exit 1).

#[test]
fn goal_walled_in_is_unreachable() {
    // The goal sits in a closed room of four thin walls, [0.6, 0.9]^2 with walls 0.05
    // thick; no door.
    let text = r#"kind = "cspace"
name = "walled-in"
dimension = 2
start = [0.1, 0.1]
goal = [0.75, 0.75]

[planner]
max_level = 6

[[obstacle]]        # left wall
min = [0.6, 0.6]
max = [0.65, 0.9]

[[obstacle]]        # right wall
min = [0.85, 0.6]
max = [0.9, 0.9]

[[obstacle]]        # bottom wall
min = [0.6, 0.6]
max = [0.9, 0.65]

[[obstacle]]        # top wall
min = [0.6, 0.85]
max = [0.9, 0.9]
"#;
    expect_scene_error(
        "walled_in.toml",
        text,
        &[],
        1,
        // Walls of exact boxes certify every border cell: no resolution would help.
        &[
            "walled-in",
            "unreachable",
            "no passage exists at any resolution",
        ],
    );
}

#[test]
fn cell_budget_exhausted() {
    let maze = std::fs::read_to_string(manifest_dir().join("scenes/maze_2d.toml")).unwrap();
    let text = edit(&maze, "max_level = 7", "max_level = 7\nmax_cells = 50");
    expect_scene_error(
        "budget.toml",
        &text,
        &[],
        1,
        &["maze-2d", "budget", "max_cells = 50"],
    );
}

/// The same budget failure with max_level = 5, where the up-front resource check (which
/// compares its boundary estimate against 16 * max_cells) lets the scene through, so the
/// planner's own cell budget is what stops it.
#[test]
fn cell_budget_exhausted_while_planning() {
    let maze = std::fs::read_to_string(manifest_dir().join("scenes/maze_2d.toml")).unwrap();
    let text = edit(&maze, "max_level = 7", "max_level = 5\nmax_cells = 50");
    expect_scene_error(
        "budget5.toml",
        &text,
        &[],
        1,
        &["maze-2d", "budget", "max_cells = 50"],
    );
}

// ---------------------------------------------------------------------------------------
// Usage errors.

#[test]
fn usage_no_subcommand() {
    let dir = tempfile::tempdir().expect("tempdir");
    let out = hfguide().current_dir(dir.path()).output().expect("run");
    assert_eq!(out.status.code(), Some(2), "{}", stderr(&out));
    assert!(!stderr(&out).contains("panicked"), "{}", stderr(&out));
    assert!(!stderr(&out).is_empty());
    assert!(entries(dir.path()).is_empty());
}

#[test]
fn usage_unknown_flag() {
    let case = Case::new("flag.toml", BASE);
    let out = case.plan(&["--frobnicate"]);
    assert_fails(&out, 2, &["--frobnicate"]);
    case.assert_nothing_written();
}

#[test]
fn usage_plan_without_scene() {
    let dir = tempfile::tempdir().expect("tempdir");
    let out = hfguide()
        .arg("plan")
        .current_dir(dir.path())
        .output()
        .expect("run");
    assert_fails(&out, 2, &["SCENE"]);
    assert!(entries(dir.path()).is_empty());
}

// ---------------------------------------------------------------------------------------
// Success and determinism.

fn plan_shipped(scene: &str, out: &Path, args: &[&str]) -> Output {
    hfguide()
        .arg("plan")
        .arg(manifest_dir().join("scenes").join(scene))
        .arg("--out")
        .arg(out)
        .arg("-q")
        .args(args)
        .current_dir(manifest_dir())
        .output()
        .expect("run hfguide")
}

#[test]
fn success_bend_corridor() {
    let dir = tempfile::tempdir().expect("tempdir");
    let out_dir = dir.path().join("tmp");
    let out = plan_shipped("bend_corridor.toml", &out_dir, &[]);
    assert_fails(&out, 0, &[]);
    let text = std::fs::read_to_string(out_dir.join("plan.json")).expect("plan.json");
    let json: serde_json::Value = serde_json::from_str(&text).expect("plan.json is JSON");
    for key in [
        "scene",
        "dimension",
        "max_level",
        "cells",
        "channel",
        "path",
        "stats",
    ] {
        assert!(json.get(key).is_some(), "plan.json lacks {key}");
    }
    assert_eq!(json["scene"], "bend-corridor");
    assert_eq!(json["dimension"], 2);
    assert_eq!(json["max_level"], 7);
    for key in ["samples", "cells", "solver", "seconds"] {
        assert!(json["stats"].get(key).is_some(), "stats lacks {key}");
    }
    assert!(json["cells"].as_array().is_some_and(|c| !c.is_empty()));
    assert!(json["path"].as_array().is_some_and(|p| p.len() >= 2));
    let png = std::fs::read(out_dir.join("plan.png")).expect("plan.png");
    assert!(png.starts_with(b"\x89PNG"), "plan.png is not a PNG");
    assert_eq!(
        entries(&out_dir),
        vec!["plan.json".to_string(), "plan.png".to_string()]
    );
}

fn assert_deterministic(args: &[&str]) {
    let dir = tempfile::tempdir().expect("tempdir");
    let a = dir.path().join("a");
    let b = dir.path().join("b");
    assert_fails(&plan_shipped("maze_2d.toml", &a, args), 0, &[]);
    assert_fails(&plan_shipped("maze_2d.toml", &b, args), 0, &[]);
    let ja = std::fs::read(a.join("plan.json")).unwrap();
    let jb = std::fs::read(b.join("plan.json")).unwrap();
    assert!(ja == jb, "plan.json differs between two runs of {args:?}");
    let json: serde_json::Value = serde_json::from_slice(&ja).expect("plan.json is JSON");
    if let [_, solver] = args {
        assert_eq!(
            json["stats"]["solver"], *solver,
            "the --solver flag was not used"
        );
    }
}

#[test]
fn deterministic_maze_default_solver() {
    assert_deterministic(&[]);
}

#[test]
fn deterministic_maze_relaxation() {
    assert_deterministic(&["--solver", "relaxation"]);
}

#[test]
fn empty_or_multi_line_name() {
    for (name, needle) in [
        ("\"\"", "is empty"),
        ("\"  \"", "is empty"),
        ("\"a\\nb\"", "control character"),
    ] {
        let text = edit(BASE, "name = \"base\"", &format!("name = {name}"));
        expect_scene_error("named.toml", &text, &[], 2, &["name", needle]);
    }
}
