//! The command line: clap types, turned into validated settings before any work starts.
//! One file per subcommand. Exit codes: 0 ok, 1 planning failed, 2 bad input or usage.

use std::fmt;
use std::path::{Path, PathBuf};

use clap::{Parser, Subcommand};

use crate::plan::config::{check_solver, PlannerConfig, LEVEL_LIMIT};
use crate::scene::Scene;

mod bench;
mod export;
mod guide;
mod haptic;
mod monitor;
mod plan;
mod replan;
mod serve;
mod sim;

pub use guide::penetration;

/// hfguide: harmonic-function planning and haptic guidance for teleoperated assembly.
#[derive(Parser, Debug)]
#[command(name = "hfguide", version, about)]
pub struct Cli {
    /// What to do.
    #[command(subcommand)]
    pub command: Command,
}

/// The subcommands.
#[derive(Subcommand, Debug)]
pub enum Command {
    /// Plan a scene: 2^d-tree, HF1, channel, path, HF2; writes plan.json and plan.png.
    Plan(plan::PlanArgs),
    /// Haptic guidance at one C-space point: total force, each level, what is active.
    Guide(guide::GuideArgs),
    /// Benchmark solvers on the HF1/HF2 systems of scenes; writes bench.json and an OMPL bench.log.
    Bench(bench::BenchArgs),
    /// Write the HF1/HF2 systems of a scene in Matrix Market (A, b, x).
    Export(export::ExportArgs),
    /// Plan once, then replan for each goal of a file, reusing what does not depend on it;
    /// or (--name) send a new goal to a running `hfguide serve`.
    Replan(replan::ReplanArgs),
    /// Simulate the teleoperation loop at 1 kHz: device, operator, TX-90, channel; trace, plots, summary.
    Sim(sim::SimArgs),
    /// Plan a scene and serve its field over shared memory (iceoryx2); replan on goal changes.
    Serve(serve::ServeArgs),
    /// The 1 kHz haptic loop on the served field (read in place), simulated device and operator.
    Haptic(haptic::HapticArgs),
    /// Live status of a served instance: planner, generation, goal, tick rate, late ticks, force.
    Monitor(monitor::MonitorArgs),
}

/// A failure with its exit code.
#[derive(Debug)]
pub struct CliError {
    /// 1: planning failed; 2: bad input or usage.
    pub code: u8,
    /// What to tell the user.
    pub message: String,
}

impl CliError {
    /// Bad input or usage (exit 2).
    pub fn input(message: impl fmt::Display) -> Self {
        CliError {
            code: 2,
            message: message.to_string(),
        }
    }

    /// Planning failed (exit 1).
    pub fn failed(message: impl fmt::Display) -> Self {
        CliError {
            code: 1,
            message: message.to_string(),
        }
    }
}

/// Runs the parsed command line.
pub fn run(cli: Cli) -> Result<(), CliError> {
    match cli.command {
        Command::Plan(args) => plan::run(args),
        Command::Guide(args) => guide::run(args),
        Command::Bench(args) => bench::run(args),
        Command::Export(args) => export::run(args),
        Command::Replan(args) => replan::run(args),
        Command::Sim(args) => sim::run(args),
        Command::Serve(args) => serve::run(args),
        Command::Haptic(args) => haptic::run(args),
        Command::Monitor(args) => monitor::run(args),
    }
}

/// Scene options shared by the subcommands that plan.
#[derive(clap::Args, Debug, Clone)]
pub struct PlannerOverrides {
    /// Linear solver for HF1/HF2: relaxation, sor, cholesky, ldlt, cg-jacobi, cg-ssor,
    /// cg-dic, cg-ic0, cg-amg.
    #[arg(long)]
    pub solver: Option<String>,
    /// Maximum level M (finest cells have side 2^-M); overrides the scene's (and lowers
    /// its min_level to M where that is above).
    #[arg(long = "max-level")]
    pub max_level: Option<i64>,
}

impl PlannerOverrides {
    /// Refuses the overrides beside `--plan FILE`: they say how a plan is made, and a plan
    /// read from a file is used as it is.
    pub fn refuse_with_plan(&self, plan: Option<&Path>) -> Result<(), CliError> {
        let Some(plan) = plan else {
            return Ok(());
        };
        let given: Vec<&str> = [
            self.solver.is_some().then_some("--solver"),
            self.max_level.is_some().then_some("--max-level"),
        ]
        .into_iter()
        .flatten()
        .collect();
        if given.is_empty() {
            return Ok(());
        }
        Err(CliError::input(format!(
            "{} cannot change the plan read from --plan {}: leave {} out, or plan anew \
             without --plan",
            given.join(" and "),
            plan.display(),
            if given.len() > 1 { "them" } else { "it" }
        )))
    }
}

/// Loads a scene and applies command-line overrides, validating everything.
pub fn load_scene(
    path: &Path,
    overrides: &PlannerOverrides,
) -> Result<(Scene, PlannerConfig), CliError> {
    let scene = Scene::load(path).map_err(CliError::input)?;
    let mut config = scene.planner.clone();
    if let Some(s) = &overrides.solver {
        check_solver(s).map_err(|m| CliError::input(format!("--solver {m}")))?;
        config.solver = s.clone();
    }
    if let Some(m) = overrides.max_level {
        if !(1..=LEVEL_LIMIT as i64).contains(&m) {
            return Err(CliError::input(format!(
                "--max-level = {m} is outside 1..={LEVEL_LIMIT}"
            )));
        }
        config.max_level = m as u8;
        // The coarse levels follow the finest one down (as the scene's own defaults do).
        config.min_level = config.min_level.min(config.max_level);
    }
    config
        .check_resources(scene.dimension, scene.obstacle_boundary_measure())
        .map_err(|m| CliError::input(format!("{}: {m}", path.display())))?;
    Ok((scene, config))
}

/// Checks a numeric flag: a finite number within `[lo, hi]` (`unit` after the bounds, may
/// be empty). The message names the flag and the value, and says which of the two is
/// wrong.
pub fn check_range(flag: &str, v: f64, lo: f64, hi: f64, unit: &str) -> Result<(), CliError> {
    let unit = if unit.is_empty() {
        String::new()
    } else {
        format!(" {unit}")
    };
    if !v.is_finite() {
        return Err(CliError::input(format!(
            "{flag} = {v} is not a finite number (allowed: [{lo}, {hi}]{unit})"
        )));
    }
    if !(lo..=hi).contains(&v) {
        return Err(CliError::input(format!(
            "{flag} = {v} is outside [{lo}, {hi}]{unit}"
        )));
    }
    Ok(())
}

/// The numbers of one line of a data file (goals, trajectories): separated by commas or
/// whitespace, a comma with nothing before or after it being an error (a value left out).
pub fn number_fields(line: &str) -> Result<Vec<&str>, String> {
    let commas = line.contains(',');
    let mut words = Vec::new();
    for (k, part) in line.split(',').enumerate() {
        if commas && part.trim().is_empty() {
            return Err(format!("value {} is empty (nothing between commas)", k + 1));
        }
        words.extend(part.split_whitespace());
    }
    Ok(words)
}

/// The default output directory for a scene file: `out/<file stem>`.
pub fn default_out_dir(scene: &Path) -> PathBuf {
    let stem = scene
        .file_stem()
        .map(|s| s.to_string_lossy().into_owned())
        .unwrap_or_else(|| "scene".into());
    PathBuf::from("out").join(stem)
}

/// Makes sure `dir` exists and is a directory.
pub fn prepare_out_dir(dir: &Path) -> Result<(), CliError> {
    if dir.exists() && !dir.is_dir() {
        return Err(CliError::input(format!(
            "--out {} exists and is not a directory",
            dir.display()
        )));
    }
    std::fs::create_dir_all(dir)
        .map_err(|e| CliError::input(format!("cannot create --out {}: {e}", dir.display())))
}

/// A spinner on stderr for long work; hidden when stderr is not a terminal or when quiet.
pub fn spinner(quiet: bool) -> indicatif::ProgressBar {
    if quiet {
        return indicatif::ProgressBar::hidden();
    }
    let bar = indicatif::ProgressBar::new_spinner();
    bar.enable_steady_tick(std::time::Duration::from_millis(120));
    bar
}

#[cfg(test)]
mod tests {
    use super::number_fields;

    #[test]
    fn number_fields_split_at_commas_and_whitespace_and_refuse_a_value_left_out() {
        assert_eq!(number_fields("0.1, 0.7").unwrap(), ["0.1", "0.7"]);
        assert_eq!(number_fields(" 0.1  0.7 ").unwrap(), ["0.1", "0.7"]);
        assert_eq!(number_fields("0,0.1 0.7").unwrap(), ["0", "0.1", "0.7"]);
        assert!(number_fields("").unwrap().is_empty());
        for bad in ["0.1,,0.7", "0.1,0.7,", ",0.1", "0.1, ,0.7"] {
            let e = number_fields(bad).unwrap_err();
            assert!(e.contains("empty"), "{bad:?}: {e}");
        }
    }
}
