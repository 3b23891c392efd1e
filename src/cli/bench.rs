//! `hfguide bench SCENE... [--solvers a,b,...] [--runs N] [--out DIR]`.

use std::path::PathBuf;
use std::time::Instant;

use hfguide_solvers::SOLVER_NAMES;

use crate::report::bench::{bench_solver_names, run_with, BenchRow, BenchScene};
use crate::report::ompl::{date, log, Experiment};
use crate::report::output::Outputs;
use crate::scene::Scene;

use super::{load_scene, prepare_out_dir, spinner, CliError, PlannerOverrides};

/// Most `--runs`: each run is a set-up and solve of every solver on every system.
const MAX_RUNS: usize = 1000;

/// Arguments of `hfguide bench`.
#[derive(clap::Args, Debug)]
pub struct BenchArgs {
    /// Scene files (TOML).
    #[arg(required = true)]
    pub scenes: Vec<PathBuf>,
    /// Comma-separated solver names [default: all but relaxation-valid].
    #[arg(long, value_delimiter = ',')]
    pub solvers: Option<Vec<String>>,
    /// Solves per solver, field and scene (each from a fresh set-up), 1 to 1000.
    #[arg(long, default_value_t = 1)]
    pub runs: usize,
    /// Output directory for bench.json and bench.log [default: out/bench].
    #[arg(long)]
    pub out: Option<PathBuf>,
    /// Maximum level for every scene (overrides the scenes').
    #[arg(long = "max-level")]
    pub max_level: Option<i64>,
    /// Print nothing but the table and errors.
    #[arg(long, short)]
    pub quiet: bool,
}

/// Runs `hfguide bench`.
pub fn run(args: BenchArgs) -> Result<(), CliError> {
    let solvers: Vec<String> = match &args.solvers {
        Some(list) => list.iter().map(|s| s.trim().to_string()).collect(),
        None => SOLVER_NAMES.iter().map(|s| s.to_string()).collect(),
    };
    let known = bench_solver_names();
    if let Some(bad) = solvers.iter().find(|s| !known.contains(&s.as_str())) {
        return Err(CliError::input(format!(
            "--solvers: {bad:?} is not a known solver (known: {})",
            known.join(", ")
        )));
    }
    if let Some(twice) = solvers
        .iter()
        .enumerate()
        .find(|(i, s)| solvers[..*i].contains(s))
        .map(|(_, s)| s)
    {
        return Err(CliError::input(format!(
            "--solvers: {twice:?} is named twice"
        )));
    }
    if !(1..=MAX_RUNS).contains(&args.runs) {
        return Err(CliError::input(format!(
            "--runs = {} is outside 1..={MAX_RUNS}",
            args.runs
        )));
    }
    let overrides = PlannerOverrides {
        solver: None,
        max_level: args.max_level,
    };
    let mut loaded = Vec::new();
    for path in &args.scenes {
        let (scene, config) = load_scene(path, &overrides)?;
        // Rows and logs are named by the scene's name (the logs' file names by its
        // characters allowed in a file name).
        if let Some((other, _)) = loaded
            .iter()
            .find(|(o, _): &&(Scene, _)| log_stem(&o.name) == log_stem(&scene.name))
        {
            return Err(CliError::input(format!(
                "{} is named {:?} and {} {:?}: the rows and logs of a bench are named by \
                 the scene's `name` (its logs bench-{}-HF1.log, ...)",
                other.source.display(),
                other.name,
                path.display(),
                scene.name,
                log_stem(&scene.name)
            )));
        }
        loaded.push((scene, config));
    }
    let out = args
        .out
        .clone()
        .unwrap_or_else(|| PathBuf::from("out/bench"));
    if out.exists() && !out.is_dir() {
        return Err(CliError::input(format!(
            "--out {} exists and is not a directory",
            out.display()
        )));
    }
    let started = Instant::now();
    let started_at = date();
    let bar = spinner(args.quiet);
    let mut rows: Vec<BenchRow> = Vec::new();
    let mut per_problem: Vec<ProblemLog> = Vec::new();
    let mut setup = String::new();
    let mut references_failed = Vec::new();
    for (scene, config) in &loaded {
        bar.set_message(format!("planning {}", scene.name));
        let planning = Instant::now();
        let prepared = BenchScene::prepare(scene, config).map_err(CliError::failed)?;
        let planning_s = planning.elapsed().as_secs_f64();
        let seed = config.jitter.unwrap_or(0);
        let seed_text = config
            .jitter
            .map_or("no jitter".to_string(), |s| format!("seed {s}"));
        let scene_line = format!(
            "scene {} ({}): d = {}, max_level = {}, {seed_text}, {} cells, planned in {:.3} s\n",
            scene.name,
            scene.source.display(),
            scene.dimension,
            config.max_level,
            prepared.cells,
            prepared.plan_s
        );
        setup.push_str(&scene_line);
        let params = config.solve_params();
        for problem in &prepared.problems {
            bar.set_message(format!("{} {} reference", scene.name, problem.field));
            let collecting = Instant::now();
            let reference = prepared.reference(problem, &params);
            let problem_line = format!(
                "{} {}: reference channel from {}{}\n",
                scene.name,
                problem.field,
                reference.source,
                match &reference.field {
                    Ok(_) => String::new(),
                    Err(why) => format!(" failed ({why}): no row has the same channel"),
                }
            );
            setup.push_str(&problem_line);
            if let Err(why) = &reference.field {
                references_failed.push(format!(
                    "  {} {}: no reference channel: {why}",
                    scene.name, problem.field
                ));
            }
            let mut mine = Vec::new();
            for solver in &solvers {
                for k in 0..args.runs {
                    bar.set_message(format!(
                        "{} {} {solver} run {}/{}",
                        scene.name,
                        problem.field,
                        k + 1,
                        args.runs
                    ));
                    mine.push(run_with(&prepared, problem, solver, &params, &reference));
                }
            }
            per_problem.push(ProblemLog {
                name: format!("{}-{}", scene.name, problem.field),
                setup: format!("{scene_line}{problem_line}"),
                // The scene's planning is shared by its fields: each log counts it.
                seconds: planning_s + collecting.elapsed().as_secs_f64(),
                seed,
                rows: mine.clone(),
            });
            rows.extend(mine);
        }
    }
    bar.finish_and_clear();
    print_table(&rows);
    for line in &references_failed {
        eprintln!("{line}");
    }
    for r in rows.iter().filter(|r| r.error.is_some()) {
        eprintln!(
            "  {} {} {}: {}",
            r.scene,
            r.field,
            r.solver,
            r.error.as_deref().unwrap_or("")
        );
    }
    // One seed per log: the first scene's (the set-up text names each scene's).
    let seed = loaded.first().and_then(|(_, c)| c.jitter).unwrap_or(0);
    let total = started.elapsed().as_secs_f64();
    prepare_out_dir(&out)?;
    let json = serde_json::to_string_pretty(&rows)
        .map_err(|e| CliError::failed(format!("cannot encode bench.json: {e}")))?;
    let mut outputs = Outputs::new();
    let mut write = |name: &str, text: &str| {
        outputs
            .bytes(&out.join(name), text.as_bytes())
            .map_err(CliError::input)
    };
    write("bench.json", &json)?;
    let log_of = |name: &str, setup: &str, total_seconds: f64, seed: u64, rows: &[BenchRow]| {
        log(
            &Experiment {
                name,
                setup,
                started: &started_at,
                total_seconds,
                seed,
                runs: args.runs,
            },
            rows,
        )
    };
    write(
        "bench.log",
        &log_of("hfguide-solvers", &setup, total, seed, &rows),
    )?;
    for p in &per_problem {
        let file = format!("bench-{}.log", log_stem(&p.name));
        write(
            &file,
            &log_of(&p.name, &p.setup, p.seconds, p.seed, &p.rows),
        )?;
    }
    outputs.commit().map_err(CliError::input)?;
    if !args.quiet {
        println!(
            "wrote {} and {} (one OMPL experiment per scene and field: bench-<scene>-<field>.log)",
            out.join("bench.json").display(),
            out.join("bench.log").display()
        );
    }
    Ok(())
}

/// `name` with every character but ASCII letters, digits and `-` replaced by `_`: the
/// part of a log's file name.
fn log_stem(name: &str) -> String {
    name.replace(|c: char| !c.is_ascii_alphanumeric() && c != '-', "_")
}

/// One scene and field's own OMPL experiment.
struct ProblemLog {
    name: String,
    /// The set-up text: its scene and field only.
    setup: String,
    /// Seconds spent on it: its scene's planning, its reference and its runs.
    seconds: f64,
    seed: u64,
    rows: Vec<BenchRow>,
}

fn print_table(rows: &[BenchRow]) {
    println!(
        "{:<18} {:<5} {:>9} {:>10} {:<16} {:>9} {:>9} {:>7} {:>9} {:>9} {:<5} {:<12}",
        "scene",
        "field",
        "cells",
        "nnz",
        "solver",
        "setup s",
        "solve s",
        "iters",
        "residual",
        "matvecs",
        "valid",
        "same_channel"
    );
    for r in rows {
        println!(
            "{:<18} {:<5} {:>9} {:>10} {:<16} {:>9.4} {:>9.4} {:>7} {:>9.1e} {:>9.1} {:<5} {:<12}",
            r.scene,
            r.field,
            r.cells,
            r.nnz,
            r.solver,
            r.setup_s,
            r.solve_s,
            r.iterations,
            r.residual,
            r.matvecs,
            if r.valid { "yes" } else { "NO" },
            if r.same_channel { "yes" } else { "NO" }
        );
    }
}
