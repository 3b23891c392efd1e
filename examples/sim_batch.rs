//! The simulation experiments: guided vs unguided teleoperation over many seeds, and the
//! naive channel against wave variables under delay.
//!
//! ```text
//! cargo run --release --example sim_batch -- [--seeds 20] [--scenes bend_corridor,peg_in_hole]
//!     [--styles careful,hurried,drifting] [--guidance none,all] [--device omni]
//!     [--no-priority] [--delay-only] [--no-delay] [--out out/sim_batch]
//! ```
//! Plans each scene once, then runs every operator style × guidance (default none, all) ×
//! seed in parallel, and prints success rate, completion time (mean and median over
//! successes), collision ticks (mean), mean path deviation, the largest device force and the
//! slave's largest contact force (median and largest over seeds). The delay part runs the
//! bend corridor (careful operator, no guidance: the bilateral feedback alone) at 50, 100
//! and 200 ms, naive and wave, and writes energy_compare.png.

use std::path::{Path, PathBuf};

use rayon::prelude::*;

use hfguide::guidance::Device;
use hfguide::scene::Scene;
use hfguide::sim::run::run;
use hfguide::sim::{plan_field, plots, ChannelParams, GuidanceChoice, SimConfig, Style};

fn arg(args: &[String], name: &str) -> Option<String> {
    args.iter()
        .position(|a| a == name)
        .and_then(|i| args.get(i + 1).cloned())
}

fn main() -> Result<(), String> {
    let args: Vec<String> = std::env::args().collect();
    let seeds: u64 =
        arg(&args, "--seeds").map_or(Ok(20), |s| s.parse().map_err(|e| format!("--seeds: {e}")))?;
    let scenes = arg(&args, "--scenes").unwrap_or_else(|| "bend_corridor,peg_in_hole".into());
    let out = PathBuf::from(arg(&args, "--out").unwrap_or_else(|| "out/sim_batch".into()));
    let priority = !args.iter().any(|a| a == "--no-priority");
    let device = match arg(&args, "--device").as_deref() {
        None | Some("omni") => Device::omni(),
        Some("desktop") => Device::desktop(),
        Some("premium") => Device::premium(),
        Some(other) => return Err(format!("--device {other}: omni, desktop or premium")),
    };
    std::fs::create_dir_all(&out).map_err(|e| e.to_string())?;
    let root = Path::new(env!("CARGO_MANIFEST_DIR")).join("scenes");
    let styles: Vec<Style> = match arg(&args, "--styles") {
        None => vec![Style::Careful, Style::Hurried, Style::Drifting],
        Some(list) => list
            .split(',')
            .map(|n| Style::by_name(n).ok_or(format!("--styles: unknown style {n:?}")))
            .collect::<Result<_, _>>()?,
    };
    let guidance: Vec<GuidanceChoice> = match arg(&args, "--guidance") {
        None => vec![GuidanceChoice::None, GuidanceChoice::All],
        Some(list) => list
            .split(',')
            .map(|n| GuidanceChoice::by_name(n).ok_or(format!("--guidance: unknown level {n:?}")))
            .collect::<Result<_, _>>()?,
    };
    if !args.iter().any(|a| a == "--delay-only") {
        println!(
            "| scene | operator | guidance | success | completion s (mean, successes) | collision ticks (mean) | mean path dev | max force N | time above cont. s (mean) | completion s (median, successes) | slave contact N (median, max) |"
        );
        println!("|---|---|---|---|---|---|---|---|---|---|---|");
        for name in scenes.split(',') {
            let scene =
                Scene::load(&root.join(format!("{name}.toml"))).map_err(|e| e.to_string())?;
            let t = std::time::Instant::now();
            let field = plan_field(&scene, scene.planner.clone())?;
            eprintln!("planned {name} in {:.1} s", t.elapsed().as_secs_f64());
            let view = field.view().map_err(|e| e.to_string())?;
            for &style in &styles {
                for &g in &guidance {
                    let t = std::time::Instant::now();
                    let runs: Vec<_> = (1..=seeds)
                        .into_par_iter()
                        .map(|seed| {
                            let mut cfg = SimConfig::new(style, g, device.clone(), seed);
                            cfg.record_trace = false;
                            cfg.path_priority = priority;
                            run(&scene, &view, &cfg).map(|r| r.summary)
                        })
                        .collect::<Result<_, _>>()
                        .map_err(|e| e.to_string())?;
                    let n = runs.len() as f64;
                    let mut ok: Vec<f64> = runs
                        .iter()
                        .filter(|s| s.success)
                        .filter_map(|s| s.completion_s)
                        .collect();
                    ok.sort_by(f64::total_cmp);
                    let median = match ok.len() {
                        0 => "-".to_string(),
                        n if n % 2 == 1 => format!("{:.2}", ok[n / 2]),
                        n => format!("{:.2}", 0.5 * (ok[n / 2 - 1] + ok[n / 2])),
                    };
                    let mean = |v: &mut dyn Iterator<Item = f64>| v.sum::<f64>() / n;
                    let mut contact: Vec<f64> =
                        runs.iter().map(|s| s.max_contact_force_n).collect();
                    contact.sort_by(f64::total_cmp);
                    let contact = format!(
                        "{:.0}, {:.0}",
                        contact[contact.len() / 2],
                        contact.last().copied().unwrap_or(0.0)
                    );
                    println!(
                        "| {} | {} | {} | {}/{} | {} | {:.0} | {:.4} | {:.2} | {:.2} | {median} | {contact} |",
                        scene.name,
                        style.name(),
                        g.name(),
                        ok.len(),
                        runs.len(),
                        if ok.is_empty() {
                            "-".to_string()
                        } else {
                            format!("{:.2}", ok.iter().sum::<f64>() / ok.len() as f64)
                        },
                        mean(&mut runs.iter().map(|s| s.collisions as f64)),
                        mean(&mut runs.iter().map(|s| s.mean_path_deviation)),
                        runs.iter().map(|s| s.max_force_n).fold(0.0, f64::max),
                        mean(&mut runs.iter().map(|s| s.time_above_continuous_force_s)),
                    );
                    eprintln!("  ({:.1} s)", t.elapsed().as_secs_f64());
                }
            }
        }
    }
    if args.iter().any(|a| a == "--no-delay") {
        return Ok(());
    }
    // Delay: naive vs wave.
    let scene = Scene::load(&root.join("bend_corridor.toml")).map_err(|e| e.to_string())?;
    let field = plan_field(&scene, scene.planner.clone())?;
    let view = field.view().map_err(|e| e.to_string())?;
    println!();
    println!("| set-up | delay ms | channel | success | completion s | energy min J | energy final J | max |energy| J | max feedback N | max force N | collision ticks | max gap |");
    println!("|---|---|---|---|---|---|---|---|---|---|---|---|");
    let mut curves = Vec::new();
    // The default set-up (Omni, feedback gain 1), then a stiff one (Premium, the contact
    // felt 8× stiffer) where the naive channel's delay makes the contact active.
    for (setup, dev, gain) in [
        ("omni x1", Device::omni(), 1.0),
        ("premium x8", Device::premium(), 8.0),
    ] {
        for delay in [50.0, 100.0, 200.0] {
            for wave in [false, true] {
                let runs: Vec<_> = (1..=seeds.min(10))
                    .into_par_iter()
                    .map(|seed| {
                        let mut cfg =
                            SimConfig::new(Style::Careful, GuidanceChoice::None, dev.clone(), seed);
                        cfg.duration_s = 30.0;
                        cfg.feedback_scale = gain;
                        cfg.channel = ChannelParams {
                            delay_s: delay * 1e-3,
                            wave,
                            ..ChannelParams::default()
                        };
                        cfg.record_trace = seed == 1;
                        run(&scene, &view, &cfg)
                    })
                    .collect::<Result<_, _>>()
                    .map_err(|e| e.to_string())?;
                let n = runs.len();
                let ok: Vec<f64> = runs.iter().filter_map(|r| r.summary.completion_s).collect();
                let fold = |f: &dyn Fn(&hfguide::sim::Summary) -> f64, min: bool| {
                    runs.iter().map(|r| f(&r.summary)).fold(
                        if min {
                            f64::INFINITY
                        } else {
                            f64::NEG_INFINITY
                        },
                        if min { f64::min } else { f64::max },
                    )
                };
                println!(
                "| {setup} | {delay} | {} | {}/{n} | {} | {:.4} | {:.4} | {:.4} | {:.2} | {:.2} | {:.0} | {:.3} |",
                if wave { "wave" } else { "naive" },
                ok.len(),
                if ok.is_empty() { "-".into() } else { format!("{:.2}", ok.iter().sum::<f64>() / ok.len() as f64) },
                fold(&|s| s.channel_energy_min_j, true),
                fold(&|s| s.channel_energy_final_j, true),
                fold(&|s| s.channel_energy_max_abs_j, false),
                fold(&|s| s.max_feedback_force_n, false),
                fold(&|s| s.max_force_n, false),
                runs.iter().map(|r| r.summary.collisions as f64).sum::<f64>() / n as f64,
                fold(&|s| s.max_master_slave_gap, false),
            );
                let first = runs.into_iter().next().ok_or("no run")?;
                curves.push((
                    format!("{setup} {delay} ms {}", if wave { "wave" } else { "naive" }),
                    first,
                ));
            }
        }
    }
    let refs: Vec<(String, &hfguide::sim::SimResult)> =
        curves.iter().map(|(l, r)| (l.clone(), r)).collect();
    plots::energy(
        &out.join("energy_compare.png"),
        "bend-corridor, careful operator, no guidance, seed 1: physical energy in the channel",
        &refs,
    )?;
    println!("\nwrote {}", out.join("energy_compare.png").display());
    Ok(())
}
