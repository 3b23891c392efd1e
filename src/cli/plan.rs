//! `hfguide plan SCENE [--out DIR] [--solver NAME] [--max-level M]`.

use std::path::PathBuf;

use crate::plan::planner::{Plan, Planner};
use crate::plan::roadmap::path_length;
use crate::report::plan_json::{write_atomically, write_pretty, PlanRecord};
use crate::report::render::{render_plan, PlanPicture};
use crate::scene::Scene;

use super::{default_out_dir, load_scene, prepare_out_dir, spinner, CliError, PlannerOverrides};

/// Arguments of `hfguide plan`.
#[derive(clap::Args, Debug)]
pub struct PlanArgs {
    /// Scene file (TOML).
    pub scene: PathBuf,
    /// Output directory for plan.json and plan.png [default: out/<scene file stem>].
    #[arg(long)]
    pub out: Option<PathBuf>,
    #[command(flatten)]
    pub overrides: PlannerOverrides,
    /// Include per-stage seconds in plan.json (the file is then no longer reproducible).
    #[arg(long)]
    pub timings: bool,
    /// Print nothing but errors.
    #[arg(long, short)]
    pub quiet: bool,
}

/// Runs `hfguide plan`.
pub fn run(args: PlanArgs) -> Result<(), CliError> {
    let (scene, config) = load_scene(&args.scene, &args.overrides)?;
    let out = args
        .out
        .clone()
        .unwrap_or_else(|| default_out_dir(&args.scene));
    if out.exists() && !out.is_dir() {
        return Err(CliError::input(format!(
            "--out {} exists and is not a directory",
            out.display()
        )));
    }
    let mut planner = Planner::new(&scene, config);
    let bar = spinner(args.quiet);
    bar.set_message(format!("planning {}", scene.name));
    let outcome = planner.plan(&mut |msg: &str| bar.set_message(msg.to_string()));
    bar.finish_and_clear();
    let plan = outcome
        .map_err(CliError::failed)?
        .into_plan()
        .map_err(|why| CliError::failed(format!("{}: {why}", scene.name)))?;
    // Workspace kinds: the path is re-checked at a finer physical resolution before
    // anything is written.
    scene
        .recheck_path(&plan.route.path)
        .map_err(|why| CliError::failed(format!("{}: {why}", scene.name)))?;
    prepare_out_dir(&out)?;
    write_outputs(&scene, &planner, &plan, &out, args.timings)?;
    if !args.quiet {
        print_summary(&scene, &planner, &plan, &out);
    }
    Ok(())
}

/// Writes plan.png and plan.json; on failure neither is left behind.
fn write_outputs(
    scene: &Scene,
    planner: &Planner,
    plan: &Plan,
    out: &std::path::Path,
    timings: bool,
) -> Result<(), CliError> {
    let png = out.join("plan.png");
    let json = out.join("plan.json");
    let tree = planner.tree();
    let record = PlanRecord::new(scene, tree, plan, timings);
    let mut text = Vec::new();
    write_pretty(record, &mut text)
        .map_err(|e| CliError::failed(format!("cannot encode plan.json: {e}")))?;
    draw(scene, planner, plan, &png)?;
    if let Err(e) = write_atomically(&json, &text) {
        let _ = std::fs::remove_file(&png);
        return Err(CliError::input(format!(
            "cannot write {}: {e}",
            json.display()
        )));
    }
    Ok(())
}

/// Draws the plan picture (paper Fig. 3).
pub fn draw(
    scene: &Scene,
    planner: &Planner,
    plan: &Plan,
    png: &std::path::Path,
) -> Result<(), CliError> {
    let tree = planner.tree();
    let n = tree.leaf_count();
    let levels: Vec<u8> = (0..n).map(|j| tree.leaf(j).level).collect();
    let mut in_channel = vec![false; n];
    for &c in &plan.channel {
        in_channel[c as usize] = true;
    }
    let checker = planner.checker();
    let locate = |x: &[f64]| tree.locate(x);
    let is_obstacle = |x: &[f64]| !checker.is_free(x);
    let arrows = super::guide::plan_arrows(scene, planner, plan);
    let picture = PlanPicture {
        title: &scene.name,
        dimension: scene.dimension,
        start: &scene.start,
        goal: &scene.goal,
        locate: &locate,
        cell_level: &levels,
        hf1: &plan.hf1.values,
        hf2: &plan.hf2.values,
        transparency: &plan.transparency,
        in_channel: &in_channel,
        is_obstacle: &is_obstacle,
        samples: &plan.route.vertices[2..],
        path: &plan.route.path,
        arrows: &arrows,
    };
    let Some(ws) = scene.workspace() else {
        return render_plan(&picture, png).map_err(|e| CliError::input(e.to_string()));
    };
    // Workspace kinds: the HF slice above two views of the workspace with the body at
    // several configurations along the path.
    let slice =
        crate::report::render::plan_image(&picture).map_err(|e| CliError::input(e.to_string()))?;
    let configs = crate::report::render_workspace::along(&plan.route.path, 5);
    let views = crate::report::render_workspace::render_workspace(ws, &configs);
    let img = crate::report::render_workspace::compose(&slice, &views);
    let mut bytes = Vec::new();
    img.write_to(
        &mut std::io::Cursor::new(&mut bytes),
        image::ImageFormat::Png,
    )
    .map_err(|e| CliError::failed(format!("cannot encode {}: {e}", png.display())))?;
    write_atomically(png, &bytes)
        .map_err(|e| CliError::input(format!("cannot write {}: {e}", png.display())))
}

fn print_summary(scene: &Scene, planner: &Planner, plan: &Plan, out: &std::path::Path) {
    let s = &plan.stats;
    let tree = planner.tree();
    let (lo, hi) = (0..tree.leaf_count())
        .map(|j| tree.leaf(j).level)
        .fold((u8::MAX, 0), |(lo, hi), l| (lo.min(l), hi.max(l)));
    println!(
        "{}: path found, length {:.4} ({} vertices), channel of {} cells",
        scene.name,
        path_length(&plan.route.path),
        plan.route.path.len(),
        plan.channel.len()
    );
    println!(
        "  {} cells (levels {lo}..{hi}), {} samples, {}, {}, {} ({}), {} densified, {}",
        s.cells,
        s.samples,
        counted(s.rounds as u64, "round", "rounds"),
        counted(
            s.motion_checks as u64,
            "local-planner check",
            "local-planner checks"
        ),
        counted(s.checks, "geometric check", "geometric checks"),
        counted(
            s.certification_queries,
            "cell certification",
            "cell certifications"
        ),
        counted(s.densified as u64, "stuck cell", "stuck cells"),
        counted(s.walls as u64, "wall", "walls"),
    );
    for (name, f) in [("HF1", &plan.hf1), ("HF2", &plan.hf2)] {
        println!(
            "  {name}: {} unknowns, {} nnz, {} {}, residual {:.1e}, eq. 4-6 residual {:.1e}, {:.1} matvecs",
            f.unknowns,
            f.nnz,
            plan.solver,
            counted(f.info.iterations as u64, "iteration", "iterations"),
            f.info.residual,
            f.equation_residual,
            f.info.matvecs
        );
    }
    if let Some(ws) = scene.workspace() {
        let (rate, free) = crate::space::workspace::checks_per_second(ws, scene.dimension, 20_000);
        println!(
            "  workspace: {} geometric checks while planning ({:.0}/s over the sampling and \
             roadmap stages); {rate:.0} checks/s single-threaded on random configurations \
             ({:.0}% free); motion resolution {:.2e} m, path re-checked at {:.2e} m",
            s.checks,
            s.checks as f64 / (s.seconds.sampling + s.seconds.roadmap).max(1e-9),
            100.0 * free,
            ws.resolution(),
            ws.resolution() / 4.0
        );
    }
    if let Some(remedy) = &s.remedy {
        println!("  remedy: {remedy}");
    }
    let t = &s.seconds;
    println!(
        "  seconds: sampling {:.3}, partition {:.3}, neighbours {:.3}, hf1 {:.3}, channel {:.3}, roadmap {:.3}, hf2 {:.3}, total {:.3}",
        t.sampling, t.partition, t.neighbours, t.hf1, t.channel, t.roadmap, t.hf2, t.total
    );
    let rounds: Vec<String> = t.rounds.iter().map(|r| format!("{r:.3}")).collect();
    println!("  seconds per round: {}", rounds.join(", "));
    println!(
        "  wrote {}, {}",
        out.join("plan.json").display(),
        out.join("plan.png").display()
    );
}

/// `n` and the noun for it: `1 round`, `7 rounds`.
fn counted(n: u64, one: &str, many: &str) -> String {
    format!("{n} {}", if n == 1 { one } else { many })
}
