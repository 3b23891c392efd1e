//! `hfguide sim SCENE [--operator careful|hurried|drifting] [--guidance none|cspace|channel|path|all]
//! [--device omni|desktop|premium] [--delay MS] [--wave] [--seed N] [--duration S] [--out DIR] [--json]`:
//! the whole teleoperation loop simulated at 1 kHz (module [`crate::sim`]) on a cspace,
//! rigid or robot scene; writes `trace.csv`, `summary.json` and the plots.

use std::path::PathBuf;

use crate::field::FieldBuf;
use crate::guidance::{Device, DEVICE_NAMES};
use crate::report::output::Outputs;
use crate::scene::Scene;
use crate::sim::run::{run as simulate, write_trace, GUIDANCE_NAMES};
use crate::sim::{plan_field, plots, ChannelParams, GuidanceChoice, SimConfig, Style, STYLE_NAMES};
use crate::sim::{SimResult, Summary};

use super::{default_out_dir, load_scene, prepare_out_dir, spinner, CliError, PlannerOverrides};

/// Arguments of `hfguide sim`.
#[derive(clap::Args, Debug)]
pub struct SimArgs {
    /// Scene file (TOML): a cspace scene of dimension ≤ 3, a rigid scene or a robot scene.
    pub scene: PathBuf,
    /// Operator style (careful, hurried, drifting).
    #[arg(long, default_value = "careful")]
    pub operator: String,
    /// Guidance (none, cspace, channel, path, all).
    #[arg(long, default_value = "all")]
    pub guidance: String,
    /// Device preset (omni, desktop, premium).
    #[arg(long, default_value = "omni")]
    pub device: String,
    /// One-way channel delay (ms).
    #[arg(long, default_value_t = 0.0, allow_hyphen_values = true)]
    pub delay: f64,
    /// Channel jitter, ± (ms).
    #[arg(long, default_value_t = 0.0, allow_hyphen_values = true)]
    pub jitter: f64,
    /// Packet loss probability.
    #[arg(long, default_value_t = 0.0, allow_hyphen_values = true)]
    pub loss: f64,
    /// Passivate the channel with wave variables.
    #[arg(long)]
    pub wave: bool,
    /// Wave impedance b (N·s/m).
    #[arg(long, default_value_t = 2.0, allow_hyphen_values = true)]
    pub impedance: f64,
    /// Multiplies the bilateral feedback gain (1: the contact feels half the device's
    /// maximum stiffness; larger: stiffer, the set-up where a delayed naive channel goes
    /// unstable), 0 to 100.
    #[arg(long, default_value_t = 1.0, allow_hyphen_values = true)]
    pub feedback_scale: f64,
    /// The slave's contact-force limit in N (on the deepest contact, stiffness × depth): a
    /// robot step that would press harder slides without its push into the contact, or
    /// is refused (`inf`: no limit).
    #[arg(long, default_value_t = crate::sim::FORCE_LIMIT_N, allow_hyphen_values = true)]
    pub force_limit: f64,
    /// Seed of the operator, sensor and channel.
    #[arg(long, default_value_t = 1)]
    pub seed: u64,
    /// Longest simulated time (s).
    #[arg(long, default_value_t = 60.0, allow_hyphen_values = true)]
    pub duration: f64,
    /// Output directory (default out/<scene>/sim).
    #[arg(long)]
    pub out: Option<PathBuf>,
    /// Use this plan.json (of the same scene) instead of planning.
    #[arg(long)]
    pub plan: Option<PathBuf>,
    /// Print the summary as one JSON object.
    #[arg(long)]
    pub json: bool,
    #[command(flatten)]
    pub overrides: PlannerOverrides,
}

fn known<T>(what: &str, value: &str, found: Option<T>, names: &[&str]) -> Result<T, CliError> {
    found.ok_or_else(|| {
        CliError::input(format!(
            "--{what} {value:?} is not known (known: {})",
            names.join(", ")
        ))
    })
}

fn range(what: &str, v: f64, lo: f64, hi: f64, unit: &str) -> Result<(), CliError> {
    super::check_range(&format!("--{what}"), v, lo, hi, unit)
}

/// Largest `--feedback-scale`: 50 times the device's maximum stiffness, far into the
/// unstable set-ups (beyond it every contact saturates the device at once).
const MAX_FEEDBACK_SCALE: f64 = 100.0;

/// The configuration of the run from the flags (everything but the scene).
fn config(args: &SimArgs) -> Result<SimConfig, CliError> {
    let style = known(
        "operator",
        &args.operator,
        Style::by_name(&args.operator),
        STYLE_NAMES,
    )?;
    let guidance = known(
        "guidance",
        &args.guidance,
        GuidanceChoice::by_name(&args.guidance),
        GUIDANCE_NAMES,
    )?;
    let device = known(
        "device",
        &args.device,
        Device::by_name(&args.device),
        DEVICE_NAMES,
    )?;
    range("delay", args.delay, 0.0, 5000.0, "ms")?;
    range("jitter", args.jitter, 0.0, 5000.0, "ms")?;
    range("loss", args.loss, 0.0, 0.99, "")?;
    range("impedance", args.impedance, 1e-3, 1e3, "N·s/m")?;
    range("duration", args.duration, 1e-3, 3600.0, "s")?;
    if args.jitter > args.delay {
        return Err(CliError::input(format!(
            "--jitter {} ms is larger than --delay {} ms",
            args.jitter, args.delay
        )));
    }
    range(
        "feedback-scale",
        args.feedback_scale,
        0.0,
        MAX_FEEDBACK_SCALE,
        "",
    )?;
    // NaN fails the comparison too.
    if !(args.force_limit > 0.0) {
        return Err(CliError::input(format!(
            "--force-limit {} N must be positive (inf: no limit)",
            args.force_limit
        )));
    }
    let mut cfg = SimConfig::new(style, guidance, device, args.seed);
    cfg.duration_s = args.duration;
    cfg.feedback_scale = args.feedback_scale;
    cfg.force_limit_n = args.force_limit;
    cfg.channel = ChannelParams {
        delay_s: args.delay * 1e-3,
        jitter_s: args.jitter * 1e-3,
        loss: args.loss,
        wave: args.wave,
        impedance: args.impedance,
        ..ChannelParams::default()
    };
    Ok(cfg)
}

/// The field: from `--plan` (checked against the scene) or planned now.
fn field(
    args: &SimArgs,
    scene: &Scene,
    config: crate::plan::config::PlannerConfig,
) -> Result<FieldBuf, CliError> {
    match &args.plan {
        Some(p) => super::guide::load_plan(scene, p),
        None => {
            let bar = spinner(args.json);
            bar.set_message(format!("planning {}", scene.name));
            let f = plan_field(scene, config)
                .map_err(|e| CliError::failed(format!("{}: {e}", scene.name)));
            bar.finish_and_clear();
            f
        }
    }
}

/// Writes `trace.csv`, `summary.json` and the plots into `out`.
fn write_outputs(
    args: &SimArgs,
    out: &std::path::Path,
    scene: &Scene,
    view: &crate::field::FieldView,
    result: &SimResult,
) -> Result<(), CliError> {
    let mut outputs = Outputs::new();
    outputs
        .made(&out.join("trace.csv"), |p| {
            write_trace(p, result).map_err(|e| e.to_string())
        })
        .map_err(CliError::input)?;
    let summary = serde_json::to_string_pretty(&result.summary)
        .map_err(|e| CliError::failed(e.to_string()))?;
    outputs
        .bytes(&out.join("summary.json"), format!("{summary}\n").as_bytes())
        .map_err(CliError::input)?;
    outputs
        .made(&out.join("trajectory.png"), |p| {
            plots::trajectory(p, scene, view, result)
        })
        .map_err(CliError::input)?;
    outputs
        .made(&out.join("forces.png"), |p| plots::forces(p, result))
        .map_err(CliError::input)?;
    if args.delay > 0.0 || args.wave {
        let label = format!(
            "{} ms, {}",
            args.delay,
            if args.wave { "wave variables" } else { "naive" }
        );
        outputs
            .made(&out.join("energy.png"), |p| {
                plots::energy(
                    p,
                    &format!("{}: energy in the channel", scene.name),
                    &[(label, result)],
                )
            })
            .map_err(CliError::input)?;
    }
    outputs.commit().map_err(CliError::input)?;
    Ok(())
}

/// Prints the summary (text or one JSON object).
fn print_summary(
    args: &SimArgs,
    s: &Summary,
    wall: f64,
    out: &std::path::Path,
) -> Result<(), CliError> {
    if args.json {
        println!(
            "{}",
            serde_json::to_string(s).map_err(|e| CliError::failed(e.to_string()))?
        );
        return Ok(());
    }
    println!(
        "{}: {} operator, guidance {}, {}{}",
        s.scene,
        s.operator,
        s.guidance,
        s.device,
        if s.delay_ms > 0.0 {
            format!(
                ", {} ms delay ({})",
                s.delay_ms,
                if s.wave { "wave variables" } else { "naive" }
            )
        } else {
            String::new()
        }
    );
    match (s.success, s.completion_s) {
        (true, Some(c)) => println!("  success at {c:.3} s"),
        (false, Some(c)) => {
            println!("  goal reached at {c:.3} s, but not a success: the links collided on the way")
        }
        _ => println!(
            "  no success within {} s (goal distance {:.4})",
            s.duration_s, s.final_goal_distance
        ),
    }
    println!(
        "  collisions: {} ticks ({:.3} s), max penetration {:.2} mm",
        s.collisions,
        s.collision_s,
        s.max_penetration * 1e3
    );
    println!(
        "  force: max {:.3} N (device max {} N), {:.3} s above continuous {:.3} N",
        s.max_force_n, s.device_max_force_n, s.time_above_continuous_force_s, s.continuous_force_n
    );
    println!("  mean path deviation {:.4}", s.mean_path_deviation);
    if let Some(dev) = s.mean_joint_path_deviation_deg {
        println!("  mean joint-space path deviation {dev:.2}°");
    }
    println!(
        "  channel energy: final {:.4} J, min {:.4} J",
        s.channel_energy_final_j, s.channel_energy_min_j
    );
    println!(
        "  {} ticks simulated in {wall:.2} s ({:.1}× real time); wrote {}",
        s.ticks,
        s.ticks as f64 * 1e-3 / wall.max(1e-9),
        out.display()
    );
    Ok(())
}

/// Runs `hfguide sim`.
pub fn run(args: SimArgs) -> Result<(), CliError> {
    let cfg = config(&args)?;
    args.overrides.refuse_with_plan(args.plan.as_deref())?;
    let (scene, config) = load_scene(&args.scene, &args.overrides)?;
    let out = args
        .out
        .clone()
        .unwrap_or_else(|| default_out_dir(&args.scene).join("sim"));
    prepare_out_dir(&out)?;
    let field = field(&args, &scene, config)?;
    let view = field
        .view()
        .map_err(|e| CliError::failed(format!("field: {e}")))?;
    let started = std::time::Instant::now();
    let result = simulate(&scene, &view, &cfg).map_err(|e| match e {
        crate::sim::SimError::Robot(_) => CliError::failed(e),
        _ => CliError::input(format!("{}: {e}", args.scene.display())),
    })?;
    let wall = started.elapsed().as_secs_f64();
    write_outputs(&args, &out, &scene, &view, &result)?;
    print_summary(&args, &result.summary, wall, &out)
}
