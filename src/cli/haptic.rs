//! `hfguide haptic [--name NAME] [--device omni] [--operator STYLE] [--duration S]
//! [--scene SCENE]`: the haptic process. Holds the newest complete field sample of the
//! planner and reads it in place (`FieldView::from_bytes` on the sample's payload, no
//! copy), runs the guidance loop at 1 kHz in real time (OS sleep until shortly before the
//! deadline, then a spin), switches to a newer generation only between ticks, publishes the
//! device state and forces every tick (queued without allocating into an
//! [`ipc::TelemetryPort`], whose own thread publishes them), and prints tick-timing
//! statistics at exit.
//!
//! The planner gone past `--planner-timeout`: guidance fades smoothly to zero over `--fade`
//! seconds (never a jump) while the loop keeps running; the planner back: the new field is
//! picked up and guidance fades back in. The device and the operator are
//! `crate::sim`'s models ([`crate::sim::Device`] with its safety, [`crate::sim::Operator`]
//! of the chosen style), stepped once per tick; fields of more than six dimensions get no
//! simulated motion (the stylus has six axes): the HIP stays at the start.

use std::path::PathBuf;
use std::time::{Duration, Instant};

use crate::guidance::{Device, Forces, Guide, Hip, Mapping, DEVICE_NAMES};
use crate::ipc::stats::TickStats;
use crate::ipc::{self, Names, Telemetry};
use crate::scene::Scene;
use crate::sim::{Device as SimDevice, DeviceParams, Operator, OperatorParams, Style, AXES};
use crate::space::MAX_DIM;

use super::CliError;

/// Operator styles.
pub const STYLES: &[&str] = crate::sim::STYLE_NAMES;

/// Arguments of `hfguide haptic`.
#[derive(clap::Args, Debug)]
pub struct HapticArgs {
    /// Instance name of the planner to follow.
    #[arg(long, default_value = ipc::DEFAULT_NAME)]
    pub name: String,
    /// Device preset (omni, desktop, premium).
    #[arg(long, default_value = "omni")]
    pub device: String,
    /// Simulated operator style (careful, hurried, drifting).
    #[arg(long, default_value = "careful")]
    pub operator: String,
    /// Run this many seconds (default: until SIGINT/SIGTERM).
    #[arg(long)]
    pub duration: Option<f64>,
    /// The scene this process serves: fields of another scene (by scene hash) are refused.
    #[arg(long)]
    pub scene: Option<PathBuf>,
    /// Seconds without a planner heartbeat after which guidance fades out.
    #[arg(long = "planner-timeout", default_value_t = 1.0)]
    pub planner_timeout: f64,
    /// Seconds of the fade to zero (and back in).
    #[arg(long, default_value_t = 0.5)]
    pub fade: f64,
    /// Loop rate (Hz).
    #[arg(long, default_value_t = 1000.0)]
    pub rate: f64,
    /// A tick starting later than this after its deadline is counted late (µs).
    #[arg(long = "late-us", default_value_t = 1000.0)]
    pub late_us: f64,
    /// Spin this long before each deadline instead of sleeping (µs).
    #[arg(long = "spin-us", default_value_t = 200.0)]
    pub spin_us: f64,
    /// Real-time setup of the loop thread: SCHED_FIFO at --priority, mlockall, pre-faulted
    /// stack and buffers, pinned to --cpu. A step that is not permitted is skipped with a
    /// message; the exit statistics say what was granted.
    #[arg(long)]
    pub realtime: bool,
    /// SCHED_FIFO priority with --realtime (1..=99).
    #[arg(long, default_value_t = 80)]
    pub priority: i32,
    /// CPU to pin the loop to with --realtime (default: the last allowed CPU; start the
    /// planner with `serve --avoid-cpu` that CPU).
    #[arg(long)]
    pub cpu: Option<usize>,
    /// With --realtime: do not pin the loop to a CPU.
    #[arg(long = "no-pin")]
    pub no_pin: bool,
    /// With --realtime: do not lock memory.
    #[arg(long = "no-mlock")]
    pub no_mlock: bool,
    /// Print the exit statistics as one JSON object.
    #[arg(long)]
    pub json: bool,
    /// Print nothing but errors and the exit statistics.
    #[arg(long, short)]
    pub quiet: bool,
}

/// The simulated device and operator of [`crate::sim`], driven one tick at a time. The
/// operator is given the field's goal (and re-plans from where the stylus is when a new
/// generation brings a new goal); the device applies its own safety to the guidance.
struct Hand {
    dev: SimDevice,
    op: Operator,
    d: usize,
    goal: [f64; MAX_DIM],
}

impl Hand {
    fn new(
        device: &Device,
        style: Style,
        mapping: &Mapping,
        rotation: &[bool],
        start: &[f64],
        goal: &[f64],
        seed: u64,
    ) -> Hand {
        let d = mapping.dimension().min(AXES);
        let mut home = [0.0; AXES];
        let mut xw = [0.0; MAX_DIM];
        mapping.to_workspace(&start[..d], &mut xw);
        home[..d].copy_from_slice(&xw[..d]);
        let dev = SimDevice::new(device.clone(), DeviceParams::for_preset(device), &home);
        let op = Operator::new(
            style,
            OperatorParams::for_style(style),
            mapping,
            &rotation[..d],
            &start[..d],
            &goal[..d],
            seed,
        );
        let mut g = [0.0; MAX_DIM];
        g[..d].copy_from_slice(&goal[..d]);
        Hand {
            dev,
            op,
            d,
            goal: g,
        }
    }

    /// The HIP (C-space) of the stylus.
    fn hip(&self, mapping: &Mapping) -> Hip {
        let d = self.d;
        let mut hip = Hip::at(&[]);
        mapping.to_cspace(&self.dev.position[..d], &mut hip.position);
        for k in 0..d {
            hip.velocity[k] = self.dev.velocity[k] / mapping.scale[k];
        }
        hip
    }
}

fn smoothstep(x: f64) -> f64 {
    let x = x.clamp(0.0, 1.0);
    x * x * (3.0 - 2.0 * x)
}

/// Runs `hfguide haptic`.
pub fn run(args: HapticArgs) -> Result<(), CliError> {
    let names = Names::new(&args.name).map_err(CliError::input)?;
    let device = Device::by_name(&args.device).ok_or_else(|| {
        CliError::input(format!(
            "--device {:?} is not a known device (known: {})",
            args.device,
            DEVICE_NAMES.join(", ")
        ))
    })?;
    let style = Style::by_name(&args.operator).ok_or_else(|| {
        CliError::input(format!(
            "--operator {:?} is not a known style (known: {})",
            args.operator,
            STYLES.join(", ")
        ))
    })?;
    for (flag, v, lo) in [
        ("--planner-timeout", args.planner_timeout, 0.0),
        ("--fade", args.fade, 0.0),
        ("--rate", args.rate, 1.0),
        ("--late-us", args.late_us, 0.0),
        ("--spin-us", args.spin_us, 0.0),
    ] {
        if !v.is_finite() || v < lo {
            return Err(CliError::input(format!(
                "{flag} = {v} must be finite and >= {lo}"
            )));
        }
    }
    if let Some(t) = args.duration {
        if !t.is_finite() || t < 0.0 {
            return Err(CliError::input(format!("--duration = {t} must be >= 0")));
        }
    }
    let (scene, expected_hash): (Option<Scene>, Option<u64>) = match &args.scene {
        Some(path) => {
            let scene = Scene::load(path).map_err(CliError::input)?;
            let h = ipc::scene_hash(path).map_err(CliError::input)?;
            (Some(scene), Some(h))
        }
        None => (None, None),
    };
    let contacts = scene.as_ref().and_then(super::guide::penetration);
    let contacts = contacts.as_deref();

    let ipc_err = |e: ipc::IpcError| CliError::failed(e.0);
    let node = ipc::node(&names, "haptic").map_err(ipc_err)?;
    let field_service = ipc::field_service(&node, &names).map_err(ipc_err)?;
    let status_service = ipc::status_service(&node, &names).map_err(ipc_err)?;
    let field_sub = field_service
        .subscriber_builder()
        .create()
        .map_err(|e| CliError::failed(format!("cannot subscribe to the field: {e:?}")))?;
    let status_sub = status_service
        .subscriber_builder()
        .create()
        .map_err(|e| CliError::failed(format!("cannot subscribe to the status: {e:?}")))?;
    // The loop's CPU, if it will be pinned: the telemetry thread stays off it.
    let loop_cpu_planned = (args.realtime && !args.no_pin)
        .then(|| args.cpu.or_else(ipc::rt::default_loop_cpu))
        .flatten();
    let mut telemetry = ipc::TelemetryPort::start(&names, loop_cpu_planned).map_err(|e| {
        CliError::failed(format!(
            "cannot publish telemetry for {:?} (is another haptic process running with this \
             --name?): {}",
            names.name, e.0
        ))
    })?;

    let say = |text: String| {
        if !args.quiet {
            println!("{text}");
        }
    };
    say(format!(
        "haptic {:?}: {} at {} Hz, operator {}{}",
        names.name,
        device.model,
        args.rate,
        args.operator,
        match &scene {
            Some(s) => format!(", scene {}", s.name),
            None => String::new(),
        }
    ));

    let period = Duration::from_secs_f64(1.0 / args.rate);
    let dt = period.as_secs_f64();
    let spin = Duration::from_secs_f64(args.spin_us * 1e-6);
    let timeout_ns = (args.planner_timeout * 1e9) as u64;
    let fade_step = if args.fade > 0.0 { dt / args.fade } else { 1.0 };
    let mut stats = TickStats::new((args.late_us * 1e3) as u64);
    let mut hand: Option<Hand> = None;
    let mut position = [0.0; MAX_DIM];
    let mut velocity = [0.0; MAX_DIM];
    let mut held: Option<iceoryx2::sample::Sample<ipc::Svc, [u64], ipc::FieldMeta>> = None;
    let mut guide: Option<Guide> = None;
    let mut gstate = None;
    let mut forces = Forces::default();
    let mut last_status_ns = 0u64;
    let mut planner_stopped = false;
    let mut fade = 0.0f64;
    let mut refused = 0u64;
    let mut refused_from = 0u64;
    let mut switches = 0u64;
    // Field switches kept for the exit statistics (the first GENERATIONS_KEPT; the loop
    // never allocates for them).
    const GENERATIONS_KEPT: usize = 4096;
    let mut generations: Vec<(u64, u64)> = Vec::with_capacity(GENERATIONS_KEPT);
    let mut tel = Telemetry {
        magic: ipc::MAGIC,
        pid: std::process::id(),
        ..Default::default()
    };
    let mut rate_mark = (Instant::now(), 0u64);
    // Only report a fade-out after guidance was on.
    let mut faded_out_reported = true;

    // Real-time setup, last before the loop (so that mlockall covers every buffer).
    let realtime = if args.realtime {
        let config = ipc::rt::RealtimeConfig {
            priority: args.priority,
            cpu: if args.no_pin {
                None
            } else {
                args.cpu.or_else(ipc::rt::default_loop_cpu)
            },
            mlock: !args.no_mlock,
        };
        stats.prefault();
        ipc::rt::prefault_uninit(generations.spare_capacity_mut());
        let report = config.apply();
        for step in report.refused() {
            eprintln!("haptic {:?}: --realtime: {}", names.name, step.detail);
        }
        say(format!(
            "haptic {:?}: real time: {}",
            names.name,
            report
                .steps
                .iter()
                .map(|s| format!("{}{}", if s.granted { "" } else { "NOT " }, s.detail))
                .collect::<Vec<_>>()
                .join("; ")
        ));
        Some(report)
    } else {
        None
    };

    // The loop's CPU, for the hypervisor's steal time over the run (exit statistics).
    let loop_cpu = ipc::rt::pinned_cpu();
    let steal_start = ipc::rt::steal_ms(loop_cpu);
    let start = Instant::now();
    let mut schedule = ipc::rt::Schedule::new(period, spin);
    let mut tick = 0u64;
    loop {
        stats.record(schedule.wait());
        tick += 1;

        // Between ticks: the newest field sample and the planner's heartbeat.
        if let Some(sample) = ipc::newest_field(&field_sub) {
            let meta = *sample.user_header();
            let refuse = if meta.magic != ipc::MAGIC {
                Some("it is not an hfguide field sample".to_string())
            } else if let Some(h) = expected_hash.filter(|&h| h != meta.scene_hash) {
                Some(format!(
                    "it was planned for another scene (scene hash {:016x}; --scene {} has {h:016x})",
                    meta.scene_hash,
                    args.scene.as_ref().map(|p| p.display().to_string()).unwrap_or_default()
                ))
            } else if scene
                .as_ref()
                .is_some_and(|s| s.dimension != meta.dimension as usize)
            {
                Some(format!(
                    "its dimension {} is not the scene's",
                    meta.dimension
                ))
            } else {
                ipc::view(&sample)
                    .err()
                    .map(|e| format!("its field block is malformed: {e}"))
            };
            match refuse {
                Some(why) => {
                    refused += 1;
                    if refused_from != meta.serve_id {
                        refused_from = meta.serve_id;
                        eprintln!(
                            "haptic {:?}: refused field generation {} of the planner: {why}",
                            names.name, meta.generation
                        );
                    }
                }
                None => {
                    let view = ipc::view(&sample).expect("checked above");
                    let d = view.dimension();
                    if guide
                        .as_ref()
                        .is_none_or(|g: &Guide| g.mapping.dimension() != d)
                    {
                        let mapping = if meta.kind == ipc::KIND_RIGID && d == 6 {
                            Mapping::rigid(&device)
                        } else {
                            Mapping::point(&device, d)
                        };
                        let g = Guide::new(device.clone(), mapping);
                        gstate = Some(g.state());
                        guide = Some(g);
                    } else if let Some(s) = gstate.as_mut() {
                        s.reset_field();
                    }
                    let g = guide.as_ref().expect("set above");
                    let same_goal = hand
                        .as_ref()
                        .is_some_and(|h| h.d == d.min(AXES) && h.goal[..h.d] == view.goal()[..h.d]);
                    if !same_goal && d <= AXES {
                        let mut rotation = [false; MAX_DIM];
                        for (k, r) in rotation.iter_mut().enumerate().take(d) {
                            *r = matches!(
                                g.mapping.roles[k],
                                crate::guidance::AxisRole::Rotation(_)
                            );
                        }
                        // Start where the stylus is (or at the field's start the first time).
                        let mut start = [0.0; MAX_DIM];
                        match &hand {
                            Some(h) if h.d == d => {
                                start[..d].copy_from_slice(&h.hip(&g.mapping).position[..d])
                            }
                            _ => start[..d].copy_from_slice(&view.start()[..d]),
                        }
                        let seed = meta.generation ^ (std::process::id() as u64) << 20;
                        let mut h = Hand::new(
                            &device,
                            style,
                            &g.mapping,
                            &rotation[..d],
                            &start[..d],
                            view.goal(),
                            seed,
                        );
                        if let Some(old) = &hand {
                            if old.d == h.d {
                                h.dev = old.dev.clone();
                            }
                        }
                        hand = Some(h);
                    }
                    switches += 1;
                    if generations.len() < GENERATIONS_KEPT {
                        generations.push((meta.serve_id, meta.generation));
                    }
                    tel.serve_id = meta.serve_id;
                    tel.generation = meta.generation;
                    tel.dimension = d as u32;
                    held = Some(sample);
                    if !args.quiet {
                        say(format!(
                            "tick {tick}: using generation {} ({} cells, {} bytes, read in place)",
                            meta.generation, meta.cells, meta.field_bytes
                        ));
                    }
                }
            }
        }
        if let Some(st) = ipc::newest(&status_sub) {
            let st = *st.payload();
            last_status_ns = st.unix_ns;
            planner_stopped = st.state == ipc::STATE_STOPPED;
        }
        let unix = ipc::unix_ns();
        let alive = !planner_stopped && unix.saturating_sub(last_status_ns) < timeout_ns;
        let field_state = match (&held, alive) {
            (None, _) => ipc::FIELD_NONE,
            (Some(_), true) => ipc::FIELD_LIVE,
            (Some(_), false) => ipc::FIELD_STALE,
        };
        let target = if held.is_some() && alive { 1.0 } else { 0.0 };
        fade = if target > fade {
            (fade + fade_step).min(target)
        } else {
            (fade - fade_step).max(target)
        };
        let gain = smoothstep(fade);
        if held.is_some() && !alive && fade == 0.0 && !faded_out_reported {
            faded_out_reported = true;
            say(format!(
                "tick {tick}: no planner heartbeat; guidance faded out"
            ));
        }
        if alive {
            faded_out_reported = false;
        }

        // The tick.
        match (&held, &guide, gstate.as_mut()) {
            (Some(sample), Some(g), Some(state)) => {
                if let Ok(view) = ipc::view(sample) {
                    let hip = match &hand {
                        Some(h) => h.hip(&g.mapping),
                        None => Hip::at(view.start()),
                    };
                    g.query(&view, state, &hip, contacts, &mut forces);
                    let mut commanded = forces.wrench;
                    commanded.iter_mut().for_each(|w| *w *= gain);
                    match hand.as_mut() {
                        Some(h) => {
                            let f = h.op.step(&h.dev.position, &h.dev.velocity, dt);
                            let out = h.dev.step(&commanded, &f.wrench, f.mass, f.inertia, dt);
                            tel.wrench = out.output;
                        }
                        None => tel.wrench = commanded,
                    }
                    position = hip.position;
                    velocity = hip.velocity;
                    tel.cell = forces.cell;
                    tel.active = forces.active as u32;
                }
            }
            _ => tel.wrench = [0.0; 6],
        }
        tel.tick = tick;
        tel.unix_ns = unix;
        tel.gain = gain;
        tel.field_state = field_state;
        tel.force_norm =
            (tel.wrench[0].powi(2) + tel.wrench[1].powi(2) + tel.wrench[2].powi(2)).sqrt();
        tel.position = position;
        tel.velocity = velocity;
        tel.late_ticks = stats.late();
        tel.refused = refused;
        tel.lateness_max_ns = stats.max_ns();
        if tick % 100 == 0 {
            let el = rate_mark.0.elapsed().as_secs_f64();
            tel.tick_rate_hz = (tick - rate_mark.1) as f64 / el.max(1e-9);
            rate_mark = (Instant::now(), tick);
        }
        if tick % 1000 == 0 {
            tel.lateness_p50_ns = stats.quantile_ns(0.5);
            tel.lateness_p99_ns = stats.quantile_ns(0.99);
        }
        telemetry.push(&tel);

        if tick % 50 == 0 && node.wait(Duration::ZERO).is_err() {
            break;
        }
        if let Some(limit) = args.duration {
            if start.elapsed().as_secs_f64() >= limit {
                break;
            }
        }
    }

    let wall = start.elapsed().as_secs_f64();
    // Publishes what is still queued before the summary.
    let telemetry_dropped = telemetry.dropped();
    drop(telemetry);
    let steal = steal_start
        .zip(ipc::rt::steal_ms(loop_cpu))
        .map(|(a, b)| b - a);
    let steal_where = match loop_cpu {
        Some(c) => format!("CPU {c}"),
        None => "all CPUs".to_string(),
    };
    let summary = stats.summary();
    let shm = held.as_ref().map(|s| {
        let p = ipc::payload_bytes(s).as_ptr();
        (p as usize, ipc::shared_mapping_of(p))
    });
    if args.json {
        let value = serde_json::json!({
            "name": names.name,
            "ticks": summary.ticks,
            "seconds": wall,
            "rate_hz": summary.ticks as f64 / wall.max(1e-9),
            "late_ticks": summary.late_ticks,
            "late_threshold_us": summary.late_threshold_us,
            "lateness_us": {
                "p50": summary.p50_us,
                "p99": summary.p99_us,
                "p999": summary.p999_us,
                "max": summary.max_us,
                "mean": summary.mean_us,
            },
            "generation": tel.generation,
            "switches": switches,
            "telemetry_dropped": telemetry_dropped,
            "generations": generations.iter().map(|g| g.1).collect::<Vec<_>>(),
            "refused": refused,
            "field_state": ipc::field_state_name(tel.field_state),
            "gain": tel.gain,
            "payload_address": shm.as_ref().map(|s| format!("{:#x}", s.0)),
            "payload_mapping": shm.as_ref().and_then(|s| s.1.clone()),
            "steal_ms": steal,
            "steal_cpus": steal_where,
            "realtime": realtime.as_ref().map(|r| serde_json::json!({
                "granted": r.granted,
                "sched_fifo": r.sched_fifo,
                "policy": r.policy,
                "steps": r.steps,
            })),
        });
        println!("{value}");
    } else {
        println!(
            "haptic {:?}: {} ticks in {wall:.2} s ({:.1} Hz); lateness p50 {:.1} µs, p99 {:.1} µs, \
             p99.9 {:.1} µs, max {:.1} µs; {} late ticks (> {} µs); {switches} field switches, \
             last generation {}, {refused} refused",
            names.name,
            summary.ticks,
            summary.ticks as f64 / wall.max(1e-9),
            summary.p50_us,
            summary.p99_us,
            summary.p999_us,
            summary.max_us,
            summary.late_ticks,
            summary.late_threshold_us,
            tel.generation
        );
        if let Some(ms) = steal {
            println!(
                "  hypervisor steal on {steal_where} during the run: {ms:.0} ms (nothing runs \
                 on a stolen CPU, real time or not)"
            );
        }
        match &realtime {
            Some(r) => println!(
                "  real time: {} ({}){}",
                if r.granted {
                    "granted"
                } else if r.sched_fifo {
                    "partly granted"
                } else {
                    "NOT granted"
                },
                r.policy,
                r.refused()
                    .map(|s| format!("; not granted: {}", s.detail))
                    .collect::<String>()
            ),
            None => println!("  real time: not requested (normal scheduler; see --realtime)"),
        }
        if let Some((addr, mapping)) = shm {
            println!(
                "  field payload at {addr:#x}: {}",
                match mapping {
                    Some(m) => format!("inside the shared-memory mapping {m} (read in place)"),
                    None => "not in a shared mapping".to_string(),
                }
            );
        }
    }
    Ok(())
}
