//! `hfguide replan SCENE --goals FILE [--out DIR]`: plan once, then replan for each goal,
//! reusing everything that does not depend on the goal.

use std::path::{Path, PathBuf};
use std::time::Instant;

use serde::Serialize;

use crate::plan::planner::{Outcome, Plan, Planner, StageSeconds};
use crate::report::output::Outputs;
use crate::report::plan_json::{seconds_object, write_pretty, PlanRecord};

use super::{default_out_dir, load_scene, CliError, PlannerOverrides};

/// Arguments of `hfguide replan`: the file mode (SCENE --goals FILE) or, with `--name`,
/// a goal change sent to a running `hfguide serve`.
#[derive(clap::Args, Debug)]
#[command(
    override_usage = "hfguide replan [OPTIONS] <SCENE> --goals <GOALS>\n       \
    hfguide replan --name <NAME> --goal <GOAL> [--json] [--timeout <S>] [--haptic-timeout <S>]"
)]
pub struct ReplanArgs {
    /// Scene file (TOML); file mode.
    #[arg(required_unless_present = "name")]
    pub scene: Option<PathBuf>,
    /// Goals, one per line in unit-cube coordinates (numbers separated by spaces or
    /// commas; blank lines and `#` comments are skipped); file mode.
    #[arg(long, required_unless_present = "name")]
    pub goals: Option<PathBuf>,
    /// Send the goal to the planner serving this instance name (`hfguide serve --name`),
    /// wait until the haptic loop uses the new field and print the end-to-end latency.
    #[arg(long, conflicts_with_all = ["scene", "goals", "out"], requires = "goal")]
    pub name: Option<String>,
    /// The new goal with --name: comma-separated unit-cube coordinates.
    #[arg(long, requires = "name", allow_hyphen_values = true)]
    pub goal: Option<String>,
    /// With --name: print one JSON object (generation, latency_ms, ...).
    #[arg(long, requires = "name")]
    pub json: bool,
    /// With --name: seconds to wait for the planner's reply.
    #[arg(long, default_value_t = 600.0, requires = "name")]
    pub timeout: f64,
    /// With --name: seconds to wait, after the reply, for the haptic loop to use it.
    #[arg(long = "haptic-timeout", default_value_t = 5.0, requires = "name")]
    pub haptic_timeout: f64,
    /// Output directory [default: out/<scene file stem>-replan]: cold/plan.json,
    /// goal-001/plan.json, ..., and replan.json with the timings.
    #[arg(long)]
    pub out: Option<PathBuf>,
    #[command(flatten)]
    pub overrides: PlannerOverrides,
    /// Print nothing but the table and errors.
    #[arg(long, short)]
    pub quiet: bool,
}

/// The file mode's arguments, once checked.
struct FileArgs {
    scene: PathBuf,
    goals: PathBuf,
    out: Option<PathBuf>,
    overrides: PlannerOverrides,
    quiet: bool,
}

/// One row of the timing table (also in replan.json).
#[derive(Serialize, Debug)]
struct Row {
    label: String,
    goal: Vec<f64>,
    status: String,
    cells: usize,
    rounds: usize,
    seconds: serde_json::Map<String, serde_json::Value>,
    total_s: f64,
    ratio_to_cold: f64,
}

/// Reads the goals file: each goal with its line number; errors name the file, line and
/// value.
pub fn read_goals(path: &Path, dimension: usize) -> Result<Vec<(usize, Vec<f64>)>, CliError> {
    let text = std::fs::read_to_string(path)
        .map_err(|e| CliError::input(format!("cannot read goals file {}: {e}", path.display())))?;
    // A byte-order mark some editors write is not part of the first number.
    let text = text.strip_prefix('\u{feff}').unwrap_or(&text);
    let mut goals = Vec::new();
    for (k, line) in text.lines().enumerate() {
        let line = line.split('#').next().unwrap_or("").trim();
        if line.is_empty() {
            continue;
        }
        let mut goal = Vec::new();
        let words = super::number_fields(line)
            .map_err(|e| CliError::input(format!("{}:{}: {e}", path.display(), k + 1)))?;
        for word in words {
            let x: f64 = word.parse().map_err(|_| {
                CliError::input(format!(
                    "{}:{}: {word:?} is not a number",
                    path.display(),
                    k + 1
                ))
            })?;
            if !x.is_finite() {
                return Err(CliError::input(format!(
                    "{}:{}: {word:?} is not finite",
                    path.display(),
                    k + 1
                )));
            }
            if !(0.0..=1.0).contains(&x) {
                return Err(CliError::input(format!(
                    "{}:{}: {x} lies outside the unit cube [0, 1]",
                    path.display(),
                    k + 1
                )));
            }
            goal.push(x);
        }
        if goal.len() != dimension {
            return Err(CliError::input(format!(
                "{}:{}: the goal has {} coordinates but the scene has dimension {dimension}",
                path.display(),
                k + 1,
                goal.len()
            )));
        }
        goals.push((k + 1, goal));
    }
    if goals.is_empty() {
        return Err(CliError::input(format!("{}: no goals", path.display())));
    }
    Ok(goals)
}

/// Runs `hfguide replan`: the `--name` mode or the file mode.
pub fn run(args: ReplanArgs) -> Result<(), CliError> {
    if args.name.is_some() {
        return run_live(&args);
    }
    let (Some(scene_path), Some(goals_path)) = (args.scene.clone(), args.goals.clone()) else {
        return Err(CliError::input(
            "replan needs SCENE and --goals FILE, or --name NAME and --goal x,y,...",
        ));
    };
    let args = FileArgs {
        scene: scene_path,
        goals: goals_path,
        out: args.out,
        overrides: args.overrides,
        quiet: args.quiet,
    };
    let (scene, config) = load_scene(&args.scene, &args.overrides)?;
    let numbered = read_goals(&args.goals, scene.dimension)?;
    // Every goal in collision is named at once, so that one fix of the file suffices.
    let colliding: Vec<String> = numbered
        .iter()
        .enumerate()
        .filter(|(_, (_, g))| !scene.checker().is_free(g))
        .map(|(k, (line, g))| format!("{}:{line}: goal {} = {g:?}", args.goals.display(), k + 1))
        .collect();
    if !colliding.is_empty() {
        return Err(CliError::input(format!(
            "{} of {} goals are in collision (nothing was planned):\n  {}",
            colliding.len(),
            numbered.len(),
            colliding.join("\n  ")
        )));
    }
    let goals: Vec<Vec<f64>> = numbered.into_iter().map(|(_, g)| g).collect();
    let out = args.out.clone().unwrap_or_else(|| {
        let mut dir = default_out_dir(&args.scene).into_os_string();
        dir.push("-replan");
        PathBuf::from(dir)
    });
    if out.exists() && !out.is_dir() {
        return Err(CliError::input(format!(
            "--out {} exists and is not a directory",
            out.display()
        )));
    }
    // Each plan is written (under a temporary name) as soon as it is made, so that memory
    // does not grow with the goals; the files take their names together at the end, or
    // are removed with the directories made for them.
    let mut outputs = Outputs::new();
    outputs.dir(&out).map_err(CliError::input)?;
    // The record is encoded straight into the file (a plan.json of 10^5 cells is tens of
    // MB), on every core.
    let write = |outputs: &mut Outputs,
                 path: &Path,
                 planner: &Planner,
                 plan: &Plan|
     -> Result<(), CliError> {
        if let Some(dir) = path.parent() {
            outputs.dir(dir).map_err(CliError::input)?;
        }
        let record = PlanRecord::new(&scene, planner.tree(), plan, false);
        outputs
            .file(path, |w| write_pretty(record, w))
            .map_err(CliError::input)
    };
    let mut planner = Planner::new(&scene, config);
    let mut rows = Vec::new();
    let mut files: Vec<PathBuf> = Vec::new();
    let mut failures = 0;
    let t = Instant::now();
    let cold = planner
        .plan(&mut |_| {})
        .map_err(CliError::failed)?
        .into_plan()
        .map_err(|why| CliError::failed(format!("{}: cold plan: {why}", scene.name)))?;
    let cold_s = t.elapsed().as_secs_f64();
    let path = out.join("cold").join("plan.json");
    write(&mut outputs, &path, &planner, &cold)?;
    files.push(path);
    rows.push(row(
        "cold",
        &scene.goal,
        "solved",
        &cold.stats.seconds,
        cold.stats.cells,
        cold.stats.rounds,
        cold_s,
        cold_s,
    ));
    for (k, goal) in goals.iter().enumerate() {
        let label = format!("goal-{:03}", k + 1);
        let t = Instant::now();
        let outcome = planner
            .replan(goal, &mut |_| {})
            .map_err(CliError::failed)?;
        let s = t.elapsed().as_secs_f64();
        match outcome {
            Outcome::Solved(plan) => {
                let path = out.join(&label).join("plan.json");
                write(&mut outputs, &path, &planner, &plan)?;
                files.push(path);
                rows.push(row(
                    &label,
                    goal,
                    "solved",
                    &plan.stats.seconds,
                    plan.stats.cells,
                    plan.stats.rounds,
                    s,
                    cold_s,
                ));
            }
            other => {
                failures += 1;
                let why = other.into_plan().err().unwrap_or_default();
                eprintln!("{label} {goal:?}: {why}");
                rows.push(row(
                    &label,
                    goal,
                    &why,
                    &StageSeconds::default(),
                    planner.tree().leaf_count(),
                    0,
                    s,
                    cold_s,
                ));
            }
        }
    }
    print_table(&rows);
    let timing = serde_json::to_string_pretty(&rows)
        .map_err(|e| CliError::failed(format!("cannot encode replan.json: {e}")))?;
    let timing_path = out.join("replan.json");
    outputs
        .bytes(&timing_path, timing.as_bytes())
        .map_err(CliError::input)?;
    outputs.commit().map_err(CliError::input)?;
    remove_stale_plans(&out, &files);
    if !args.quiet {
        println!("wrote {} plans and {}", files.len(), timing_path.display());
    }
    if failures > 0 {
        return Err(CliError::failed(format!(
            "{failures} of {} goals could not be planned",
            goals.len()
        )));
    }
    Ok(())
}

#[allow(clippy::too_many_arguments)]
fn row(
    label: &str,
    goal: &[f64],
    status: &str,
    seconds: &StageSeconds,
    cells: usize,
    rounds: usize,
    total_s: f64,
    cold_s: f64,
) -> Row {
    Row {
        label: label.to_string(),
        goal: goal.to_vec(),
        status: status.to_string(),
        cells,
        rounds,
        seconds: seconds_object(seconds),
        total_s,
        ratio_to_cold: total_s / cold_s,
    }
}

/// The timing table; "tree s" is the tree's part: sampling, partition and the cell graph's
/// neighbours.
fn print_table(rows: &[Row]) {
    println!(
        "{:<9} {:>9} {:>6} {:>9} {:>9} {:>9} {:>9} {:>9} {:>7}  status",
        "plan", "cells", "rounds", "tree s", "hf1 s", "roadmap s", "hf2 s", "total s", "/cold"
    );
    for r in rows {
        let get = |k: &str| r.seconds.get(k).and_then(|v| v.as_f64()).unwrap_or(0.0);
        println!(
            "{:<9} {:>9} {:>6} {:>9.4} {:>9.4} {:>9.4} {:>9.4} {:>9.4} {:>7.3}  {}",
            r.label,
            r.cells,
            r.rounds,
            get("sampling") + get("partition") + get("neighbours"),
            get("hf1"),
            get("roadmap"),
            get("hf2"),
            r.total_s,
            r.ratio_to_cold,
            r.status
        );
    }
}

/// Shortest `--timeout` for a reply (s): a replan takes at least a round trip to the
/// planner's thread.
const MIN_TIMEOUT_S: f64 = 0.01;

/// `hfguide replan --name NAME --goal x,y,... [--json]`: sends the goal to the running
/// planner, waits for its reply and then until the haptic loop reports using the new
/// generation; prints the end-to-end latency (from sending to the haptic loop's first
/// tick on the new field). A failed replan leaves the current field in use; the reason is
/// printed and the exit code is 1, or 2 when the planner refused the goal as invalid (in
/// collision, say), as for a bad goal in a goals file.
fn run_live(args: &ReplanArgs) -> Result<(), CliError> {
    use crate::ipc::{self, Names};

    let name = args.name.as_deref().unwrap_or(ipc::DEFAULT_NAME);
    let names = Names::new(name).map_err(CliError::input)?;
    let goal_text = args
        .goal
        .as_deref()
        .ok_or_else(|| CliError::input("--name needs --goal x,y,..."))?;
    super::check_range("--timeout", args.timeout, MIN_TIMEOUT_S, 86_400.0, "s")?;
    super::check_range("--haptic-timeout", args.haptic_timeout, 0.0, 86_400.0, "s")?;
    // Checked before the planner is asked (its dimension is checked once it answers).
    let coordinates = super::guide::parse_point_of("--goal", goal_text, None)?;
    let ipc_err = |e: ipc::IpcError| CliError::failed(e.0);
    let node = ipc::node(&names, "replan").map_err(ipc_err)?;
    let (status_sub, tel_sub) = ipc::watch(&node, &names).map_err(ipc_err)?;
    let goal_service = ipc::goal_service(&node, &names).map_err(ipc_err)?;
    let client = goal_service
        .client_builder()
        .create()
        .map_err(|e| CliError::failed(format!("cannot create a goal client: {e:?}")))?;

    // The planner must be there (its heartbeat says so, and gives the dimension).
    let status = wait_for_planner(&status_sub, name, args.timeout)?;
    let d = status.dimension as usize;
    if coordinates.len() != d {
        return Err(CliError::input(format!(
            "--goal {goal_text:?} has {} coordinates but {name:?} plans in dimension {d}",
            coordinates.len()
        )));
    }
    let goal = coordinates;

    let t0 = Instant::now();
    let reply = request(&client, &status_sub, status.serve_id, &goal, args.timeout)?;
    let reply_ms = t0.elapsed().as_secs_f64() * 1e3;
    let why = ipc::get_text(&reply.reason);
    if reply.code != ipc::REPLY_OK {
        if args.json {
            println!(
                "{}",
                serde_json::json!({
                    "name": name,
                    "ok": false,
                    "busy": reply.code == ipc::REPLY_BUSY,
                    "goal": goal,
                    "generation": reply.generation,
                    "reason": why,
                    "latency_ms": reply_ms,
                    "reply_ms": reply_ms,
                    "plan_ms": reply.plan_seconds * 1e3,
                })
            );
        }
        let message = format!(
            "replan to {goal:?} failed: {why}; generation {} stays in use",
            reply.generation
        );
        return Err(if reply.code == ipc::REPLY_INVALID {
            CliError::input(message)
        } else {
            CliError::failed(message)
        });
    }
    let (used_ms, haptic_seen) = wait_for_haptic(&tel_sub, &reply, t0, args.haptic_timeout);
    print_live(args, name, &goal, &reply, reply_ms, used_ms, haptic_seen);
    if used_ms.is_none() && haptic_seen {
        return Err(CliError::failed(format!(
            "the haptic loop did not use generation {} within {} s",
            reply.generation, args.haptic_timeout
        )));
    }
    Ok(())
}

/// A planner whose last heartbeat is older than this is gone (its heartbeats come
/// [`crate::ipc::HEARTBEAT_MS`] apart).
const PLANNER_GONE_NS: u64 = 1_000_000_000;

/// A live `hfguide haptic` publishes telemetry every tick: none within this long means
/// none follows the name (a C API client publishes none).
const NO_HAPTIC_S: f64 = 0.5;

/// Waits (3 s, or `timeout` if shorter) for a fresh heartbeat of the planner of `name`.
fn wait_for_planner(
    status_sub: &iceoryx2::port::subscriber::Subscriber<crate::ipc::Svc, crate::ipc::Status, ()>,
    name: &str,
    timeout: f64,
) -> Result<crate::ipc::Status, CliError> {
    use crate::ipc;
    use std::time::Duration;
    let wait_until = Instant::now() + Duration::from_secs_f64(timeout.min(3.0));
    loop {
        if let Some(s) = ipc::newest(status_sub) {
            let s = *s.payload();
            let fresh = ipc::unix_ns().saturating_sub(s.unix_ns) < PLANNER_GONE_NS;
            if fresh && s.state != ipc::STATE_STOPPED {
                return Ok(s);
            }
        }
        if Instant::now() >= wait_until {
            return Err(CliError::failed(format!(
                "no planner is serving --name {name:?} (start `hfguide serve SCENE --name {name}`)"
            )));
        }
        std::thread::sleep(Duration::from_millis(2));
    }
}

/// Sends the goal request to the planner `serve_id` and waits for its reply (at most
/// `timeout` seconds), watching its heartbeat: a planner that stops, dies or is replaced
/// before it replies ends the wait at once.
fn request(
    client: &iceoryx2::port::client::Client<
        crate::ipc::Svc,
        crate::ipc::GoalRequest,
        (),
        crate::ipc::GoalReply,
        (),
    >,
    status_sub: &iceoryx2::port::subscriber::Subscriber<crate::ipc::Svc, crate::ipc::Status, ()>,
    serve_id: u64,
    goal: &[f64],
    timeout: f64,
) -> Result<crate::ipc::GoalReply, CliError> {
    use crate::ipc::{self, GoalRequest};
    use std::time::Duration;
    let pending = client
        .send_copy(GoalRequest::new(ipc::random_id(), goal))
        .map_err(|e| CliError::failed(format!("cannot send the goal: {e:?}")))?;
    let deadline = Instant::now() + Duration::from_secs_f64(timeout);
    let mut last_beat = ipc::unix_ns();
    loop {
        match pending.receive() {
            Ok(Some(r)) => return Ok(*r.payload()),
            Ok(None) => {}
            Err(e) => return Err(CliError::failed(format!("goal reply: {e:?}"))),
        }
        // A planner that replied and then stopped: its reply comes first.
        let replied_since = || match pending.receive() {
            Ok(Some(r)) => Some(*r.payload()),
            _ => None,
        };
        if let Some(s) = ipc::newest(status_sub) {
            let s = *s.payload();
            let gone = s.serve_id != serve_id || s.state == ipc::STATE_STOPPED;
            if gone {
                if let Some(r) = replied_since() {
                    return Ok(r);
                }
            }
            if s.serve_id != serve_id {
                return Err(CliError::failed(
                    "the planner was replaced (another `hfguide serve` under this --name) \
                     before it replied: the goal was not planned; send it again",
                ));
            }
            if s.state == ipc::STATE_STOPPED {
                return Err(CliError::failed(
                    "the planner stopped before it replied: the goal was not planned",
                ));
            }
            last_beat = last_beat.max(s.unix_ns);
        }
        if ipc::unix_ns().saturating_sub(last_beat) >= PLANNER_GONE_NS {
            if let Some(r) = replied_since() {
                return Ok(r);
            }
            return Err(CliError::failed(format!(
                "the planner's heartbeat stopped {:.1} s ago, before it replied (was it \
                 killed?): the goal was not planned",
                ipc::unix_ns().saturating_sub(last_beat) as f64 / 1e9
            )));
        }
        if Instant::now() >= deadline {
            return Err(CliError::failed(format!(
                "no reply from the planner within --timeout {timeout} s"
            )));
        }
        std::thread::sleep(Duration::from_micros(100));
    }
}

/// Waits (at most `timeout` s) for the haptic loop to tick on the reply's generation:
/// the milliseconds since `t0` when it does, and whether a haptic loop was seen at all.
fn wait_for_haptic(
    tel_sub: &iceoryx2::port::subscriber::Subscriber<crate::ipc::Svc, crate::ipc::Telemetry, ()>,
    reply: &crate::ipc::GoalReply,
    t0: Instant,
    timeout: f64,
) -> (Option<f64>, bool) {
    use crate::ipc;
    use std::time::Duration;
    let started = Instant::now();
    let deadline = started + Duration::from_secs_f64(timeout);
    let mut seen = false;
    loop {
        if let Some(t) = ipc::newest(tel_sub) {
            let t = *t.payload();
            seen |= ipc::unix_ns().saturating_sub(t.unix_ns) < 500_000_000;
            if t.serve_id == reply.serve_id && t.generation >= reply.generation {
                return (Some(t0.elapsed().as_secs_f64() * 1e3), seen);
            }
        }
        let no_haptic = !seen && started.elapsed().as_secs_f64() >= NO_HAPTIC_S;
        if no_haptic || Instant::now() >= deadline {
            return (None, seen);
        }
        std::thread::sleep(Duration::from_micros(50));
    }
}

/// The summary of a successful live replan.
fn print_live(
    args: &ReplanArgs,
    name: &str,
    goal: &[f64],
    reply: &crate::ipc::GoalReply,
    reply_ms: f64,
    used_ms: Option<f64>,
    haptic_seen: bool,
) {
    if args.json {
        println!(
            "{}",
            serde_json::json!({
                "name": name,
                "ok": true,
                "goal": goal,
                "generation": reply.generation,
                "cells": reply.cells,
                "latency_ms": used_ms.unwrap_or(reply_ms),
                "reply_ms": reply_ms,
                "plan_ms": reply.plan_seconds * 1e3,
                "haptic": used_ms.is_some(),
                "reply_to_haptic_ms": used_ms.map(|u| u - reply_ms),
            })
        );
        return;
    }
    match used_ms {
        Some(ms) => println!(
            "generation {} ({} cells) in use by the haptic loop {ms:.2} ms after the request \
             (replan {:.2} ms, reply {reply_ms:.2} ms)",
            reply.generation,
            reply.cells,
            reply.plan_seconds * 1e3
        ),
        None => println!(
            "generation {} ({} cells) published {reply_ms:.2} ms after the request (replan \
             {:.2} ms); {}",
            reply.generation,
            reply.cells,
            reply.plan_seconds * 1e3,
            if haptic_seen {
                "the haptic loop did not switch within --haptic-timeout"
            } else {
                "no haptic loop is running"
            }
        ),
    }
}

/// Removes the plans that an earlier run left in `out` and this one did not write (a goal
/// that failed now, or beyond this run's goals), so that every `goal-NNN/plan.json` is the
/// one `replan.json` describes. Only `plan.json` in directories named `goal-` and a number
/// is touched (not through a symbolic link); a directory left empty is removed.
fn remove_stale_plans(out: &Path, written: &[PathBuf]) {
    let Ok(entries) = std::fs::read_dir(out) else {
        return;
    };
    for entry in entries.flatten() {
        let name = entry.file_name().to_string_lossy().into_owned();
        let numbered = name
            .strip_prefix("goal-")
            .is_some_and(|n| !n.is_empty() && n.bytes().all(|b| b.is_ascii_digit()));
        if !numbered || !entry.file_type().is_ok_and(|t| t.is_dir()) {
            continue;
        }
        let dir = entry.path();
        let plan = dir.join("plan.json");
        if plan.is_file() && !written.contains(&plan) {
            let _ = std::fs::remove_file(&plan);
        }
        let _ = std::fs::remove_dir(&dir);
    }
}
