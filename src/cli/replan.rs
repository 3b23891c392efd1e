//! `hfguide replan SCENE --goals FILE [--out DIR]`: plan once, then replan for each goal,
//! reusing everything that does not depend on the goal.

use std::path::{Path, PathBuf};
use std::time::Instant;

use serde::Serialize;

use crate::output::{seconds_object, write_atomically, PlanRecord};
use crate::planner::{Outcome, Planner, StageSeconds};

use super::{default_out_dir, load_scene, prepare_out_dir, CliError, PlannerOverrides};

/// Arguments of `hfguide replan`.
#[derive(clap::Args, Debug)]
pub struct ReplanArgs {
    /// Scene file (TOML).
    pub scene: PathBuf,
    /// Goals, one per line in unit-cube coordinates (numbers separated by spaces or
    /// commas; blank lines and `#` comments are skipped).
    #[arg(long)]
    pub goals: PathBuf,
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

/// Reads the goals file; errors name the file, line and value.
pub fn read_goals(path: &Path, dimension: usize) -> Result<Vec<Vec<f64>>, CliError> {
    let text = std::fs::read_to_string(path)
        .map_err(|e| CliError::input(format!("cannot read goals file {}: {e}", path.display())))?;
    let mut goals = Vec::new();
    for (k, line) in text.lines().enumerate() {
        let line = line.split('#').next().unwrap_or("").trim();
        if line.is_empty() {
            continue;
        }
        let mut goal = Vec::new();
        for word in line
            .split(|c: char| c == ',' || c.is_whitespace())
            .filter(|w| !w.is_empty())
        {
            let x: f64 = word.parse().map_err(|_| {
                CliError::input(format!(
                    "{}:{}: {word:?} is not a number",
                    path.display(),
                    k + 1
                ))
            })?;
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
        goals.push(goal);
    }
    if goals.is_empty() {
        return Err(CliError::input(format!("{}: no goals", path.display())));
    }
    Ok(goals)
}

/// Runs `hfguide replan` (file mode).
pub fn run(args: ReplanArgs) -> Result<(), CliError> {
    let (scene, config) = load_scene(&args.scene, &args.overrides)?;
    let goals = read_goals(&args.goals, scene.dimension)?;
    for (k, g) in goals.iter().enumerate() {
        if !scene.checker().is_free(g) {
            return Err(CliError::input(format!(
                "{}: goal {} = {g:?} is in collision",
                args.goals.display(),
                k + 1
            )));
        }
    }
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
    let mut planner = Planner::new(&scene, config);
    let mut rows = Vec::new();
    let mut files: Vec<(PathBuf, String)> = Vec::new();
    let mut failures = 0;
    let t = Instant::now();
    let cold = planner
        .plan(&mut |_| {})
        .map_err(CliError::failed)?
        .into_plan()
        .map_err(|why| CliError::failed(format!("{}: cold plan: {why}", scene.name)))?;
    let cold_s = t.elapsed().as_secs_f64();
    let record = |planner: &Planner, plan: &crate::planner::Plan| {
        let r = PlanRecord::new(&scene, planner.tree(), plan, false);
        serde_json::to_string_pretty(&r)
            .map_err(|e| CliError::failed(format!("cannot encode plan.json: {e}")))
    };
    files.push((out.join("cold").join("plan.json"), record(&planner, &cold)?));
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
                files.push((out.join(&label).join("plan.json"), record(&planner, &plan)?));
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
    prepare_out_dir(&out)?;
    for (path, text) in &files {
        if let Some(dir) = path.parent() {
            prepare_out_dir(dir)?;
        }
        write_atomically(path, text.as_bytes())
            .map_err(|e| CliError::input(format!("cannot write {}: {e}", path.display())))?;
    }
    let timing = serde_json::to_string_pretty(&rows)
        .map_err(|e| CliError::failed(format!("cannot encode replan.json: {e}")))?;
    let timing_path = out.join("replan.json");
    write_atomically(&timing_path, timing.as_bytes())
        .map_err(|e| CliError::input(format!("cannot write {}: {e}", timing_path.display())))?;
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

fn print_table(rows: &[Row]) {
    println!(
        "{:<9} {:>9} {:>6} {:>9} {:>9} {:>9} {:>9} {:>9} {:>7}  status",
        "plan", "cells", "rounds", "sample s", "hf1 s", "roadmap s", "hf2 s", "total s", "/cold"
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
