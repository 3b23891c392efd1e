//! `hfguide guide SCENE [--plan plan.json] [--device omni|desktop|premium] --at x,y,... [--json]`:
//! the haptic guidance (paper section 4) at one C-space point — the total, each level's
//! contribution, and which guidance is active — through the scene's one device mapping
//! (`crate::sim::mapping::for_scene`, the mapping `sim` and `haptic` use): by axis for
//! point and rigid scenes, at the tool through the arm's Jacobian for joint-space scenes.

use std::path::PathBuf;

use crate::field::{FieldBuf, FieldView, NONE};
use crate::guidance::{Device, Forces, Guide, Mapping, PenetrationModel, DEVICE_NAMES};
use crate::plan::planner::{Outcome, Planner};
use crate::report::plan_json::PlanRecord;
use crate::scene::Scene;

use super::{load_scene, spinner, CliError, PlannerOverrides};

/// Arguments of `hfguide guide`.
#[derive(clap::Args, Debug)]
pub struct GuideArgs {
    /// Scene file (TOML).
    pub scene: PathBuf,
    /// Use this plan.json (of the same scene) instead of planning.
    #[arg(long)]
    pub plan: Option<PathBuf>,
    /// Device preset (omni, desktop, premium).
    #[arg(long, default_value = "omni")]
    pub device: String,
    /// The C-space point, comma-separated unit-cube coordinates (e.g. 0.9,0.15).
    #[arg(long, allow_hyphen_values = true)]
    pub at: String,
    /// Print one JSON object instead of text.
    #[arg(long)]
    pub json: bool,
    #[command(flatten)]
    pub overrides: PlannerOverrides,
}

/// The device preset `--device NAME` names.
pub fn parse_device(name: &str) -> Result<Device, CliError> {
    Device::by_name(name).ok_or_else(|| {
        CliError::input(format!(
            "--device {name:?} is not a known device (known: {})",
            DEVICE_NAMES.join(", ")
        ))
    })
}

/// Parses `--at`: exactly `d` finite numbers in [0, 1].
pub fn parse_point(text: &str, d: usize) -> Result<Vec<f64>, CliError> {
    parse_point_of("--at", text, Some(d))
}

/// Parses `x,y,...` given with `flag`: numbers (none empty), finite, in the unit cube, and
/// `d` of them when `d` is given. The message names the flag and the coordinate.
pub fn parse_point_of(flag: &str, text: &str, d: Option<usize>) -> Result<Vec<f64>, CliError> {
    let parts: Vec<&str> = text.split(',').map(str::trim).collect();
    let mut x = Vec::with_capacity(parts.len());
    for (k, p) in parts.iter().enumerate() {
        if p.is_empty() {
            return Err(CliError::input(format!(
                "{flag} {text:?}: coordinate {k} is empty"
            )));
        }
        let v: f64 = p.parse().map_err(|_| {
            CliError::input(format!(
                "{flag} {text:?}: coordinate {k} = {p:?} is not a number"
            ))
        })?;
        if !v.is_finite() {
            return Err(CliError::input(format!(
                "{flag} {text:?}: coordinate {k} = {p:?} is not finite"
            )));
        }
        if !(0.0..=1.0).contains(&v) {
            return Err(CliError::input(format!(
                "{flag} {text:?}: coordinate {k} = {v} lies outside the unit cube [0, 1]"
            )));
        }
        x.push(v);
    }
    if let Some(d) = d {
        if x.len() != d {
            return Err(CliError::input(format!(
                "{flag} {text:?} has {} coordinates but the scene has dimension {d}",
                x.len()
            )));
        }
    }
    Ok(x)
}

/// Runs `hfguide guide`.
pub fn run(args: GuideArgs) -> Result<(), CliError> {
    args.overrides.refuse_with_plan(args.plan.as_deref())?;
    let (scene, config) = load_scene(&args.scene, &args.overrides)?;
    let device = parse_device(&args.device)?;
    let x = parse_point(&args.at, scene.dimension)?;
    let field = match &args.plan {
        Some(path) => load_plan(&scene, path)?,
        None => plan_field(&scene, config, args.json)?,
    };
    let view = field
        .view()
        .map_err(|e| CliError::failed(format!("field: {e}")))?;
    let mapping = crate::sim::mapping::for_scene(&scene, &device).map_err(CliError::input)?;
    let guide = Guide::new(device, mapping);
    let contacts = penetration(&scene);
    let contacts = contacts.as_deref();
    let forces = guide.probe(&view, &x, contacts);
    if args.json {
        println!("{}", json(&scene, &guide, &view, &x, &forces));
    } else {
        print_text(&scene, &guide, &view, &x, &forces);
    }
    Ok(())
}

/// The scene's reaction model ([`crate::sim::mapping::contacts`]).
pub fn penetration(scene: &Scene) -> Option<Box<dyn PenetrationModel>> {
    Some(crate::sim::mapping::contacts(scene))
}

/// Reads a plan.json and checks that it belongs to `scene`: the same name and dimension,
/// and the same scene hash (the hash IPC uses, of the scene file's canonical TOML), so
/// that an edited scene of the same name is refused.
pub fn load_plan(scene: &Scene, path: &std::path::Path) -> Result<FieldBuf, CliError> {
    let shown = path.display();
    let text = std::fs::read_to_string(path)
        .map_err(|e| CliError::input(format!("--plan {shown}: cannot read: {e}")))?;
    let record: PlanRecord = serde_json::from_str(&text)
        .map_err(|e| CliError::input(format!("--plan {shown}: not a plan.json: {e}")))?;
    if record.scene != scene.name || record.dimension != scene.dimension {
        return Err(CliError::input(format!(
            "--plan {shown} is a plan of scene {:?} (dimension {}), not of {:?} (dimension {}) \
             from {}",
            record.scene,
            record.dimension,
            scene.name,
            scene.dimension,
            scene.source.display()
        )));
    }
    let hash = crate::ipc::scene_hash(&scene.source).map_err(CliError::input)?;
    let hash = format!("{hash:016x}");
    match &record.scene_hash {
        Some(h) if *h == hash => {}
        Some(h) => {
            return Err(CliError::input(format!(
                "--plan {shown}: scene_hash {h} is not the hash of {} ({hash}): the scene was \
                 edited since it was planned; plan it again",
                scene.source.display()
            )))
        }
        None => {
            return Err(CliError::input(format!(
                "--plan {shown} records no scene_hash, so it cannot be matched to {}; plan it \
                 again",
                scene.source.display()
            )))
        }
    }
    check_route(scene, &record).map_err(|why| CliError::input(format!("--plan {shown}: {why}")))?;
    FieldBuf::from_record(&record)
        .map_err(|e| CliError::input(format!("--plan {shown}: unusable field: {e}")))
}

/// What guidance takes from a plan besides the field, checked against the scene: the start
/// is the scene's, the goal a free configuration, the channel not empty, and the path runs
/// from start to goal without collision (each segment checked as the planner checks its
/// motions, and re-checked finely for physical scenes).
fn check_route(scene: &Scene, record: &PlanRecord) -> Result<(), String> {
    if record.start != scene.start {
        return Err(format!(
            "start {:?} is not the scene's start {:?}",
            record.start, scene.start
        ));
    }
    let checker = scene.checker();
    let in_cube =
        |q: &[f64]| q.len() == scene.dimension && q.iter().all(|x| (0.0..=1.0).contains(x));
    if !in_cube(&record.goal) || !checker.is_free(&record.goal) {
        return Err(format!(
            "goal {:?} is not a free configuration of the scene",
            record.goal
        ));
    }
    if record.channel.is_empty() {
        return Err("the channel is empty".into());
    }
    let (Some(first), Some(last)) = (record.path.first(), record.path.last()) else {
        return Err("the path is empty".into());
    };
    if *first != record.start || *last != record.goal {
        return Err(format!(
            "the path runs from {first:?} to {last:?}, not from the start {:?} to the goal {:?}",
            record.start, record.goal
        ));
    }
    if let Some(k) = record.path.iter().position(|q| !in_cube(q)) {
        return Err(format!(
            "path vertex {k} {:?} lies outside the unit cube",
            record.path[k]
        ));
    }
    if let Some(k) = record
        .path
        .windows(2)
        .position(|w| !checker.motion_free(&w[0], &w[1]))
    {
        return Err(format!(
            "path segment {k} ({:?} to {:?}) collides",
            record.path[k],
            record.path[k + 1]
        ));
    }
    scene.recheck_path(&record.path)
}

/// Plans the scene and builds its field.
fn plan_field(
    scene: &Scene,
    config: crate::plan::config::PlannerConfig,
    quiet: bool,
) -> Result<FieldBuf, CliError> {
    let mut planner = Planner::new(scene, config);
    let bar = spinner(quiet);
    bar.set_message(format!("planning {}", scene.name));
    let outcome = planner.plan(&mut |msg: &str| bar.set_message(msg.to_string()));
    bar.finish_and_clear();
    let plan = match outcome.map_err(CliError::failed)? {
        Outcome::Solved(plan) => plan,
        Outcome::Unreachable(why) => {
            return Err(CliError::failed(format!(
                "{}: unreachable: {why}",
                scene.name
            )))
        }
        Outcome::InvalidGoal(why) => return Err(CliError::input(format!("{}: {why}", scene.name))),
        Outcome::BudgetExhausted(why) => {
            return Err(CliError::failed(format!(
                "{}: budget exhausted: {why}",
                scene.name
            )))
        }
    };
    field_of(scene, &planner, &plan)
        .map_err(|e| CliError::failed(format!("{}: field: {e}", scene.name)))
}

/// The field of `planner`'s `plan` of `scene`.
fn field_of(
    scene: &Scene,
    planner: &Planner,
    plan: &crate::plan::planner::Plan,
) -> Result<FieldBuf, crate::field::FieldError> {
    let (tree, graph) = (planner.tree(), planner.graph());
    FieldBuf::from_plan_with_graph(&scene.start, &scene.goal, tree, graph, plan)
}

fn vector(v: &[f64]) -> serde_json::Value {
    serde_json::Value::Array(v.iter().map(|&x| serde_json::json!(x)).collect())
}

fn id(c: u32) -> serde_json::Value {
    if c == NONE {
        serde_json::Value::Null
    } else {
        serde_json::json!(c)
    }
}

fn json(scene: &Scene, guide: &Guide, view: &FieldView, x: &[f64], f: &Forces) -> String {
    let d = scene.dimension;
    let cell = f.cell as usize;
    let r = &f.rendering;
    let value = serde_json::json!({
        "scene": scene.name,
        "at": vector(x),
        "force": vector(&f.rendered[..d]),
        "active": f.active_names().collect::<Vec<_>>(),
        "cell": f.cell,
        "cell_level": view.level(cell),
        "in_channel": view.flags(cell) & crate::field::CHANNEL != 0,
        "target": id(f.target),
        "segment": id(f.segment),
        "levels": {
            "cspace": vector(&f.cspace[..d]),
            "channel": vector(&f.channel[..d]),
            "path": vector(&f.path[..d]),
            "reaction": vector(&f.reaction[..d]),
        },
        "sum": vector(&f.sum[..d]),
        "wrench": vector(&f.wrench),
        "device": guide.device.name,
        "max_force": guide.limits.max_force,
        "translation_only": guide.mapping.translation_only(),
        "unrendered_axes": unrendered_axes(guide),
        "lost": vector(&r.lost[..d]),
        "tool_wrench": vector(&r.tool),
        "damping_active": r.damping > 0.0,
        "damping": r.damping,
        "sigma_min": if r.sigma_min.is_finite() { serde_json::json!(r.sigma_min) } else { serde_json::Value::Null },
    });
    value.to_string()
}

/// What the device does not render: the C-space axes it drops (point and rigid scenes),
/// or on a joint-space scene the tool wrench's components (a 3-DOF device: the torque).
fn unrendered_axes(guide: &Guide) -> serde_json::Value {
    if guide.mapping.arm().is_some() {
        let lost: &[&str] = if guide.mapping.translation_only() {
            &["torque_x", "torque_y", "torque_z"]
        } else {
            &[]
        };
        serde_json::json!(lost)
    } else {
        serde_json::json!(guide.mapping.unrendered().collect::<Vec<_>>())
    }
}

fn fmt(v: &[f64]) -> String {
    let parts: Vec<String> = v.iter().map(|x| format!("{x:+.4}")).collect();
    format!("[{}]", parts.join(", "))
}

fn print_text(scene: &Scene, guide: &Guide, view: &FieldView, x: &[f64], f: &Forces) {
    let d = scene.dimension;
    let cell = f.cell as usize;
    let dev = &guide.device;
    println!(
        "{} at {} on {} (max {} N{})",
        scene.name,
        fmt(x),
        dev.model,
        dev.max_force,
        if dev.has_torque() {
            format!(", {} N·m", dev.max_torque)
        } else {
            ", 3-DOF force: translation only".to_string()
        }
    );
    let unrendered: Vec<String> = guide.mapping.unrendered().map(|k| k.to_string()).collect();
    if !unrendered.is_empty() {
        println!(
            "  axes {} are not rendered by this device",
            unrendered.join(", ")
        );
    }
    if guide.mapping.arm().is_some() {
        let r = &f.rendering;
        println!(
            "  rendered at the tool: wrench {} (N, N·m){}{}",
            fmt(&r.tool),
            if guide.mapping.translation_only() {
                "; the torque is not rendered by this device"
            } else {
                ""
            },
            if r.damping > 0.0 {
                format!(
                    "; near a singularity (σ_min {:.4} m): damped least squares, λ = {:.4} m",
                    r.sigma_min, r.damping
                )
            } else {
                String::new()
            }
        );
    }
    let flags = view.flags(cell);
    let in_channel = flags & crate::field::CHANNEL != 0;
    let opaque = flags & crate::field::OPAQUE != 0;
    println!(
        "  cell {cell} (level {}{})",
        view.level(cell),
        if in_channel {
            ", in the channel"
        } else if opaque {
            ", an obstacle cell: T = -1"
        } else {
            ""
        }
    );
    let active: Vec<&str> = f.active_names().collect();
    println!(
        "  active: {}",
        if active.is_empty() {
            "none".to_string()
        } else {
            active.join(", ")
        }
    );
    // Where cell guidance pulls (as `Guide::query` chooses it).
    let target = if f.target == NONE && opaque {
        "no B_next (an obstacle cell: its HF2 is fixed at U_H = 0)".to_string()
    } else if f.target == NONE {
        "no B_next (final cell)".to_string()
    } else if in_channel && f.target == view.goal_cell() {
        format!("towards the goal (in cell {})", f.target)
    } else if guide.mapping.is_body() {
        format!("into cell {} across the faces between", f.target)
    } else {
        format!("towards the centre of cell {}", f.target)
    };
    if in_channel {
        println!(
            "  channel guidance (HF1), {target}: {} N",
            fmt(&f.channel[..d])
        );
    } else {
        println!(
            "  C-space guidance (HF2), {target}: {} N",
            fmt(&f.cspace[..d])
        );
    }
    let segment = if f.segment == NONE {
        "not near the path".to_string()
    } else {
        format!("segment {}", f.segment)
    };
    println!("  path guidance, {segment}: {} N", fmt(&f.path[..d]));
    println!("  reaction: {} N", fmt(&f.reaction[..d]));
    let total: f64 = f.wrench[..3].iter().map(|x| x * x).sum::<f64>().sqrt();
    println!(
        "  total: {} N (|F| = {total:.4} N; device maximum {} N)",
        fmt(&f.rendered[..d]),
        guide.limits.max_force
    );
}

/// Guidance arrows for the plan picture of a 2-d point scene (24 × 24 grid, Omni tuning;
/// the direction is what matters): empty for other scenes or if the field cannot be built.
pub fn plan_arrows(
    scene: &Scene,
    planner: &Planner,
    plan: &crate::plan::planner::Plan,
) -> Vec<([f64; 2], [f64; 2])> {
    if scene.dimension != 2 || scene.kind() != "cspace" {
        return Vec::new();
    }
    let Ok(field) = field_of(scene, planner, plan) else {
        return Vec::new();
    };
    let Ok(view) = field.view() else {
        return Vec::new();
    };
    let device = Device::omni();
    let guide = Guide::new(device.clone(), Mapping::point(&device, 2));
    guide.arrows_2d(&view, 24)
}
