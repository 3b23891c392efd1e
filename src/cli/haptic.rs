//! `hfguide haptic [--name NAME] [--device omni] [--operator STYLE] [--duration S]
//! [--scene SCENE]`: the haptic process. Follows the planner's field with an
//! [`ipc::follow::Follower`]: its reader thread validates every new generation in full
//! (checksum, layout, contents) off the tick path and offers it; the loop swaps it in between
//! ticks and reads it in place (no copy). A refused generation leaves the previous field in
//! use and is reported on stderr and in the telemetry. The loop runs the guidance of
//! [`ipc::servo::Servo`] at 1 kHz in real time (OS sleep until shortly before the deadline,
//! then a spin), publishes the device state and forces every tick (queued without
//! allocating into an [`ipc::TelemetryPort`], whose own thread publishes them), and prints
//! tick-timing statistics at exit.
//!
//! The planner gone past `--planner-timeout`: guidance fades smoothly to zero over `--fade`
//! seconds (never a jump) while the loop keeps running; the planner back: the new field is
//! picked up and guidance fades back in. The device and the operator are
//! `crate::sim`'s models ([`crate::sim::Device`] with its safety, [`crate::sim::Operator`]
//! of the chosen style), stepped once per tick; fields of more than six dimensions get no
//! simulated motion (the stylus has six axes): the HIP stays at the start. On a joint-space
//! scene the stylus commands the tool's pose as in the sim (its six task coordinates), and
//! inverse kinematics seeded by the last HIP gives the HIP's joints.
//!
//! With `--trajectory FILE` a scripted HIP takes the place of the operator and the device
//! ([`trajectory`]): the loop renders along it (the telemetry's wrench is the commanded one),
//! its clock starting at the tick that takes the first field into use, and the run ends at
//! its last row. A jump in it restarts the cell trackers where the HIP lands
//! ([`Servo::relocate`]), so that at rest there, once the ramp, the slew and the fade have
//! settled, the loop renders what `hfguide guide --at` prints for that configuration.

use std::path::PathBuf;
use std::time::{Duration, Instant};

use crate::guidance::{Device, Forces, Hip, Mapping, PenetrationModel};
use crate::ipc::follow::{Accept, Follower};
use crate::ipc::rt::RealtimeReport;
use crate::ipc::servo::{Servo, Slot};
use crate::ipc::stats::TickStats;
use crate::ipc::{self, Names, Telemetry};
use crate::scene::Scene;
use crate::sim::{Device as SimDevice, DeviceParams, Operator, OperatorParams, Style, AXES};
use crate::space::MAX_DIM;

use super::CliError;

mod trajectory;

use trajectory::{Cursor, Trajectory};

/// Operator styles.
pub const STYLES: &[&str] = crate::sim::STYLE_NAMES;

/// Highest `--rate` (Hz): a tick of 10 µs.
const MAX_RATE_HZ: f64 = 1e5;

/// Longest `--planner-timeout` and `--fade` (s); `--duration` up to a day.
const MAX_TIMEOUT_S: f64 = 3600.0;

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
    /// Replay this HIP trajectory instead of the simulated operator and device: rows `t,
    /// x_1, ..., x_d` (seconds from the first field in use, unit-cube coordinates; `#`
    /// comments). The HIP moves straight between rows; two rows at the same time are a
    /// jump. The run ends at the last row. Needs --scene.
    #[arg(long, requires = "scene")]
    pub trajectory: Option<PathBuf>,
    /// Seconds without a planner heartbeat after which guidance fades out (at least 0.1:
    /// two heartbeat periods of serve).
    #[arg(long = "planner-timeout", default_value_t = ipc::servo::DEFAULT_PLANNER_TIMEOUT_S)]
    pub planner_timeout: f64,
    /// Seconds of the fade to zero (and back in).
    #[arg(long, default_value_t = ipc::servo::DEFAULT_FADE_S)]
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
    /// Joint-space scenes: the stylus on the tool's six task coordinates
    /// ([`Mapping::task`]), and the last HIP, the seed of the next inverse kinematics
    /// ([`Hip::from_device`], as the C API's servo has it).
    tool: Option<(Mapping, Hip)>,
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
        let mut g = [0.0; MAX_DIM];
        g[..d].copy_from_slice(&goal[..d]);
        // Joint-space scenes: the device and the operator work on the tool's task
        // coordinates, start and goal those of the tool at the start and goal joints.
        let tool = mapping
            .arm()
            .map(|arm| (Mapping::task(arm), Hip::at(&start[..d])));
        let (mut task_start, mut task_goal) = ([0.0; MAX_DIM], [0.0; MAX_DIM]);
        let mut task_rotation = [false; MAX_DIM];
        let (master, rotation, start, goal) = match (&tool, mapping.arm()) {
            (Some((master, _)), Some(arm)) => {
                let mut q = [0.0; MAX_DIM];
                arm.joints(&start[..d], &mut q);
                arm.task
                    .coords(&arm.tool_pose(&q[..arm.dof()]), &mut task_start[..AXES]);
                arm.joints(&goal[..d], &mut q);
                arm.task
                    .coords(&arm.tool_pose(&q[..arm.dof()]), &mut task_goal[..AXES]);
                task_rotation[3..AXES].iter_mut().for_each(|r| *r = true);
                (master, &task_rotation[..], &task_start[..], &task_goal[..])
            }
            _ => (mapping, rotation, start, goal),
        };
        let md = master.dimension().min(AXES);
        let mut home = [0.0; AXES];
        let mut xw = [0.0; MAX_DIM];
        master.to_workspace(&start[..md], &mut xw);
        home[..md].copy_from_slice(&xw[..md]);
        let dev = SimDevice::new(device.clone(), DeviceParams::for_preset(device), &home);
        let op = Operator::new(
            style,
            OperatorParams::for_style(style),
            master,
            &rotation[..md],
            &start[..md],
            &goal[..md],
            seed,
        );
        Hand {
            dev,
            op,
            d,
            goal: g,
            tool,
        }
    }

    /// The HIP (C-space) of the stylus: on joint-space scenes the joints that put the tool
    /// where the stylus commands it, seeded by the last HIP.
    fn hip(&mut self, mapping: &Mapping) -> Hip {
        match self.tool.as_mut() {
            Some((_, last)) => {
                *last = Hip::from_device(mapping, &self.dev.position, &self.dev.velocity, last).0;
                *last
            }
            None => Hip::from_workspace(
                mapping,
                &self.dev.position[..self.d],
                &self.dev.velocity[..self.d],
            ),
        }
    }

    /// Where the HIP was last (joint-space scenes) or is (the others).
    fn position(&self, mapping: &Mapping) -> [f64; MAX_DIM] {
        match &self.tool {
            Some((_, last)) => last.position,
            None => {
                let mut x = [0.0; MAX_DIM];
                mapping.to_cspace(&self.dev.position[..self.d], &mut x);
                x
            }
        }
    }
}

/// A scripted HIP being replayed: the trajectory, where the replay stands, and the tick
/// its clock started at (the first field in use).
struct Replay {
    path: Trajectory,
    cursor: Cursor,
    start_tick: Option<u64>,
}

impl Replay {
    /// Seconds since the replay's start at `tick`, if it has started.
    fn time(&self, tick: u64, dt: f64) -> Option<f64> {
        self.start_tick
            .map(|start| tick.saturating_sub(start) as f64 * dt)
    }

    /// The HIP at `tick`, and whether the trajectory jumped since the last tick.
    fn hip(&mut self, tick: u64, dt: f64) -> Option<(Hip, bool)> {
        let t = self.time(tick, dt)?;
        Some(self.path.sample(&mut self.cursor, t))
    }

    /// Whether the replay has reached its last row at `tick`.
    fn done(&self, tick: u64, dt: f64) -> bool {
        self.time(tick, dt).is_some_and(|t| t >= self.path.end())
    }
}

/// The checked arguments.
struct Setup {
    names: Names,
    device: Device,
    style: Style,
    scene: Option<Scene>,
    accept: Accept,
    trajectory: Option<Trajectory>,
}

/// Checks the arguments and loads the scene.
fn setup(args: &HapticArgs) -> Result<Setup, CliError> {
    let names = Names::new(&args.name).map_err(CliError::input)?;
    let device = super::guide::parse_device(&args.device)?;
    let style = Style::by_name(&args.operator).ok_or_else(|| {
        CliError::input(format!(
            "--operator {:?} is not a known style (known: {})",
            args.operator,
            STYLES.join(", ")
        ))
    })?;
    let heartbeats = format!(
        " (two of serve's heartbeats, {} ms apart: guidance would fade out between them)",
        ipc::HEARTBEAT_MS
    );
    for (flag, v, lo, why) in [
        (
            "--planner-timeout",
            args.planner_timeout,
            ipc::servo::MIN_PLANNER_TIMEOUT_S,
            heartbeats.as_str(),
        ),
        ("--fade", args.fade, 0.0, ""),
        ("--rate", args.rate, 1.0, ""),
        ("--late-us", args.late_us, 0.0, ""),
        ("--spin-us", args.spin_us, 0.0, ""),
    ] {
        if !v.is_finite() || v < lo {
            return Err(CliError::input(format!(
                "{flag} = {v} must be finite and >= {lo}{why}"
            )));
        }
    }
    // Beyond these the loop is no haptic loop (ticks of 10 µs) or spins for seconds (a
    // spin longer than a tick spins through whole ticks, which is allowed).
    super::check_range("--rate", args.rate, 1.0, MAX_RATE_HZ, "Hz")?;
    super::check_range("--spin-us", args.spin_us, 0.0, 1e6, "µs")?;
    super::check_range(
        "--planner-timeout",
        args.planner_timeout,
        0.0,
        MAX_TIMEOUT_S,
        "s",
    )?;
    super::check_range("--fade", args.fade, 0.0, MAX_TIMEOUT_S, "s")?;
    if args.realtime {
        super::check_range("--priority", args.priority as f64, 1.0, 99.0, "")?;
        if let Some(cpu) = args.cpu {
            let allowed = ipc::rt::allowed_cpus();
            if !allowed.contains(&cpu) {
                return Err(CliError::input(format!(
                    "--cpu {cpu} is not among the CPUs this process may run on {allowed:?}"
                )));
            }
        }
    }
    if let Some(t) = args.duration {
        super::check_range("--duration", t, 0.0, MAX_TIMEOUT_S * 24.0, "s")?;
    }
    let mut accept = Accept::default();
    let mut trajectory = None;
    let scene = match &args.scene {
        Some(path) => {
            let scene = Scene::load(path).map_err(CliError::input)?;
            accept.scene_hash = Some(ipc::scene_hash(path).map_err(CliError::input)?);
            accept.dimension = Some(scene.dimension);
            accept.scene_label = format!("--scene {}", path.display());
            if let Some(file) = &args.trajectory {
                trajectory =
                    Some(Trajectory::load(file, scene.dimension).map_err(CliError::input)?);
            }
            Some(scene)
        }
        None => None,
    };
    Ok(Setup {
        names,
        device,
        style,
        scene,
        accept,
        trajectory,
    })
}

/// Field switches kept for the exit statistics (the first `GENERATIONS_KEPT`; the loop never
/// allocates for them).
const GENERATIONS_KEPT: usize = 4096;

/// The loop's state.
struct Loop {
    names: Names,
    style: Style,
    quiet: bool,
    period: Duration,
    servo: Servo,
    contacts: Option<Box<dyn PenetrationModel>>,
    telemetry: ipc::TelemetryPort,
    node: iceoryx2::node::Node<ipc::Svc>,
    stats: TickStats,
    hand: Option<Hand>,
    replay: Option<Replay>,
    forces: Forces,
    tel: Telemetry,
    switches: u64,
    generations: Vec<(u64, u64)>,
    rate_mark: (Instant, u64),
    /// Only report a fade-out after guidance was on.
    faded_out_reported: bool,
}

impl Loop {
    /// Opens the ports: the node (for termination requests), the follower (its reader
    /// thread kept off the loop's CPU) and the telemetry publisher.
    fn start(args: &HapticArgs, s: Setup) -> Result<Loop, CliError> {
        let ipc_err = |e: ipc::IpcError| CliError::failed(e.0);
        let node = ipc::node(&s.names, "haptic").map_err(ipc_err)?;
        // The loop's CPU, if it will be pinned: the helper threads stay off it.
        let loop_cpu_planned = (args.realtime && !args.no_pin)
            .then(|| args.cpu.or_else(ipc::rt::default_loop_cpu))
            .flatten();
        let follower = Follower::start(
            &s.names,
            "haptic-reader",
            s.accept,
            Some(format!("haptic {:?}", s.names.name)),
            loop_cpu_planned,
        )
        .map_err(ipc_err)?;
        let telemetry = ipc::TelemetryPort::start(&s.names, loop_cpu_planned).map_err(|e| {
            CliError::failed(format!(
                "cannot publish telemetry for {:?} (is another haptic process running with \
                 this --name?): {}",
                s.names.name, e.0
            ))
        })?;
        let mapping = match &s.scene {
            Some(scene) => {
                Some(crate::sim::mapping::for_scene(scene, &s.device).map_err(CliError::input)?)
            }
            None => None,
        };
        let mut servo = Servo::new(follower, s.device, mapping);
        servo.set_planner_timeout(args.planner_timeout);
        servo.set_fade(args.fade);
        let contacts = s.scene.as_ref().and_then(super::penetration);
        Ok(Loop {
            names: s.names,
            style: s.style,
            quiet: args.quiet,
            period: Duration::from_secs_f64(1.0 / args.rate),
            servo,
            contacts,
            telemetry,
            node,
            stats: TickStats::new((args.late_us * 1e3) as u64),
            hand: None,
            replay: s.trajectory.map(|path| Replay {
                path,
                cursor: Cursor::default(),
                start_tick: None,
            }),
            forces: Forces::default(),
            tel: Telemetry {
                magic: ipc::MAGIC,
                pid: std::process::id(),
                ..Default::default()
            },
            switches: 0,
            generations: Vec::with_capacity(GENERATIONS_KEPT),
            rate_mark: (Instant::now(), 0),
            faded_out_reported: true,
        })
    }

    fn say(&self, text: String) {
        if !self.quiet {
            println!("{text}");
        }
    }

    /// Real-time setup, last before the loop (so that mlockall covers every buffer).
    fn realtime(&mut self, args: &HapticArgs) -> Option<RealtimeReport> {
        if !args.realtime {
            return None;
        }
        let config = ipc::rt::RealtimeConfig {
            priority: args.priority,
            cpu: if args.no_pin {
                None
            } else {
                args.cpu.or_else(ipc::rt::default_loop_cpu)
            },
            mlock: !args.no_mlock,
        };
        self.stats.prefault();
        ipc::rt::prefault_uninit(self.generations.spare_capacity_mut());
        let report = config.apply();
        for step in report.refused() {
            eprintln!("haptic {:?}: --realtime: {}", self.names.name, step.detail);
        }
        self.say(format!(
            "haptic {:?}: real time: {}",
            self.names.name,
            report
                .steps
                .iter()
                .map(|s| format!("{}{}", if s.granted { "" } else { "NOT " }, s.detail))
                .collect::<Vec<_>>()
                .join("; ")
        ));
        Some(report)
    }

    /// After a switch to a new generation: the simulated hand follows a new goal (from where
    /// the stylus is), the telemetry and the statistics record the switch.
    fn switched(&mut self, tick: u64) {
        let (Some(g), Some(guide)) = (self.servo.generation(), self.servo.guide()) else {
            return;
        };
        let meta = *g.meta();
        let view = g.view();
        let d = view.dimension();
        if let Some(r) = self.replay.as_mut() {
            r.start_tick.get_or_insert(tick);
        }
        let same_goal = self
            .hand
            .as_ref()
            .is_some_and(|h| h.d == d.min(AXES) && h.goal[..h.d] == view.goal()[..h.d]);
        if !same_goal && d <= AXES && self.replay.is_none() {
            let mut rotation = [false; MAX_DIM];
            for (k, r) in rotation.iter_mut().enumerate().take(d) {
                *r = matches!(
                    guide.mapping.roles[k],
                    crate::guidance::AxisRole::Rotation(_)
                );
            }
            // Start where the stylus is (or at the field's start the first time).
            let mut start = [0.0; MAX_DIM];
            match &self.hand {
                Some(h) if h.d == d => start[..d].copy_from_slice(&h.position(&guide.mapping)[..d]),
                _ => start[..d].copy_from_slice(&view.start()[..d]),
            }
            let seed = meta.generation ^ (std::process::id() as u64) << 20;
            let mut h = Hand::new(
                self.servo.device(),
                self.style,
                &guide.mapping,
                &rotation[..d],
                &start[..d],
                view.goal(),
                seed,
            );
            if let Some(old) = &self.hand {
                if old.d == h.d {
                    h.dev = old.dev.clone();
                }
            }
            self.hand = Some(h);
        }
        self.switches += 1;
        if self.generations.len() < GENERATIONS_KEPT {
            self.generations.push((meta.serve_id, meta.generation));
        }
        self.tel.serve_id = meta.serve_id;
        self.tel.generation = meta.generation;
        self.tel.dimension = d as u32;
        self.say(format!(
            "tick {tick}: using generation {} ({} cells, {} bytes, validated, read in place)",
            meta.generation, meta.cells, meta.field_bytes
        ));
    }

    /// One tick: the fade, the guidance, the simulated hand, the telemetry.
    fn tick(&mut self, tick: u64) {
        let unix = ipc::unix_ns();
        let gain = self.servo.advance(unix, self.period);
        let field_state = self.servo.field_state();
        if field_state == ipc::FIELD_STALE && self.servo.gain() == 0.0 && !self.faded_out_reported {
            self.faded_out_reported = true;
            self.say(format!(
                "tick {tick}: no planner heartbeat; guidance faded out"
            ));
        }
        if field_state == ipc::FIELD_LIVE {
            self.faded_out_reported = false;
        }
        let dt = self.period.as_secs_f64();
        let mut jumped = false;
        let hip = match (
            self.replay.as_mut(),
            self.hand.as_mut(),
            self.servo.guide(),
            self.servo.generation(),
        ) {
            (Some(r), ..) => r.hip(tick, dt).map(|(hip, j)| {
                jumped = j;
                hip
            }),
            (None, Some(h), Some(guide), _) => Some(h.hip(&guide.mapping)),
            (None, None, _, Some(g)) => Some(Hip::at(g.view().start())),
            _ => None,
        };
        if jumped {
            self.servo.relocate(Slot::Device);
        }
        match hip {
            Some(hip)
                if self.servo.query(
                    Slot::Device,
                    &hip,
                    self.contacts.as_deref(),
                    &mut self.forces,
                ) =>
            {
                let commanded = self.forces.wrench;
                match self.hand.as_mut() {
                    Some(h) => {
                        let f = h.op.step(&h.dev.position, &h.dev.velocity, dt);
                        let out = h.dev.step(&commanded, &f.wrench, f.mass, f.inertia, dt);
                        self.tel.wrench = out.output;
                    }
                    None => self.tel.wrench = commanded,
                }
                self.tel.position = hip.position;
                self.tel.velocity = hip.velocity;
                self.tel.cell = self.forces.cell;
                self.tel.active = self.forces.active as u32;
            }
            _ => self.tel.wrench = [0.0; 6],
        }
        self.publish(tick, unix, gain, field_state);
    }

    /// Fills and queues this tick's telemetry.
    fn publish(&mut self, tick: u64, unix: u64, gain: f64, field_state: u32) {
        let tel = &mut self.tel;
        tel.tick = tick;
        tel.unix_ns = unix;
        tel.gain = gain;
        tel.field_state = field_state;
        tel.force_norm =
            (tel.wrench[0].powi(2) + tel.wrench[1].powi(2) + tel.wrench[2].powi(2)).sqrt();
        tel.late_ticks = self.stats.late();
        tel.refused = self.servo.follower.refused();
        tel.refused_generation = self.servo.follower.last_refused_generation();
        tel.lateness_max_ns = self.stats.max_ns();
        if tick.is_multiple_of(100) {
            let el = self.rate_mark.0.elapsed().as_secs_f64();
            tel.tick_rate_hz = (tick - self.rate_mark.1) as f64 / el.max(1e-9);
            self.rate_mark = (Instant::now(), tick);
        }
        if tick.is_multiple_of(1000) {
            tel.lateness_p50_ns = self.stats.quantile_ns(0.5);
            tel.lateness_p99_ns = self.stats.quantile_ns(0.99);
        }
        self.telemetry.push(&self.tel);
    }

    /// The loop, until `--duration` or a termination request.
    fn run(&mut self, args: &HapticArgs, spin: Duration) -> f64 {
        let start = Instant::now();
        let mut schedule = ipc::rt::Schedule::new(self.period, spin);
        let mut tick = 0u64;
        loop {
            self.stats.record(schedule.wait());
            tick += 1;
            // Between ticks: the newest validated field.
            if self.servo.update() {
                self.switched(tick);
            }
            self.tick(tick);
            if tick.is_multiple_of(50) && self.node.wait(Duration::ZERO).is_err() {
                break;
            }
            if let Some(limit) = args.duration {
                if start.elapsed().as_secs_f64() >= limit {
                    break;
                }
            }
            let dt = self.period.as_secs_f64();
            if self.replay.as_ref().is_some_and(|r| r.done(tick, dt)) {
                break;
            }
        }
        start.elapsed().as_secs_f64()
    }
}

/// Runs `hfguide haptic`.
pub fn run(args: HapticArgs) -> Result<(), CliError> {
    let s = setup(&args)?;
    let scene_note = match &s.scene {
        Some(scene) => format!(", scene {}", scene.name),
        None => String::new(),
    };
    let mut lp = Loop::start(&args, s)?;
    lp.say(format!(
        "haptic {:?}: {} at {} Hz, operator {}{scene_note}",
        lp.names.name,
        lp.servo.device().model,
        args.rate,
        args.operator,
    ));
    if let (Some(r), Some(file)) = (&lp.replay, &args.trajectory) {
        lp.say(format!(
            "haptic {:?}: replaying {} ({} rows, {} s from the first field) in place of the \
             operator and the device",
            lp.names.name,
            file.display(),
            r.path.rows(),
            r.path.end()
        ));
    }
    let realtime = lp.realtime(&args);
    // The loop's CPU, for the hypervisor's steal time over the run (exit statistics).
    let loop_cpu = ipc::rt::pinned_cpu();
    let steal_start = ipc::rt::steal_ms(loop_cpu);
    let wall = lp.run(&args, Duration::from_secs_f64(args.spin_us * 1e-6));
    let steal = steal_start
        .zip(ipc::rt::steal_ms(loop_cpu))
        .map(|(a, b)| b - a);
    let steal_where = match loop_cpu {
        Some(c) => format!("CPU {c}"),
        None => "all CPUs".to_string(),
    };
    let exit = Exit {
        wall,
        steal,
        steal_where,
        realtime,
    };
    exit.report(&args, lp);
    Ok(())
}

/// What the exit statistics add to the loop's state.
struct Exit {
    wall: f64,
    steal: Option<f64>,
    steal_where: String,
    realtime: Option<RealtimeReport>,
}

impl Exit {
    /// Prints the exit statistics (after publishing what telemetry is still queued).
    fn report(self, args: &HapticArgs, lp: Loop) {
        let Loop {
            names,
            servo,
            telemetry,
            stats,
            tel,
            switches,
            generations,
            replay,
            period,
            ..
        } = lp;
        // Whether a replay reached its last row: its clock ran from its start to the end.
        let replayed = replay.as_ref().map(|r| {
            serde_json::json!({
                "rows": r.path.rows(),
                "seconds": r.path.end(),
                "completed": r.done(tel.tick, period.as_secs_f64()),
            })
        });
        let telemetry_dropped = telemetry.dropped();
        drop(telemetry);
        let summary = stats.summary();
        let refused = servo.follower.refused();
        let shm = servo.generation().map(|g| {
            let p = g.view().as_bytes().as_ptr();
            (p as usize, ipc::shared_mapping_of(p))
        });
        let wall = self.wall;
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
                "last_refusal": servo.follower.last_refusal(),
                "field_state": ipc::field_state_name(tel.field_state),
                "gain": tel.gain,
                "payload_address": shm.as_ref().map(|s| format!("{:#x}", s.0)),
                "payload_mapping": shm.as_ref().and_then(|s| s.1.clone()),
                "trajectory": replayed,
                "steal_ms": self.steal,
                "steal_cpus": self.steal_where,
                "realtime": self.realtime.as_ref().map(|r| serde_json::json!({
                    "granted": r.granted,
                    "sched_fifo": r.sched_fifo,
                    "policy": r.policy,
                    "steps": r.steps,
                })),
            });
            println!("{value}");
            return;
        }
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
        if let Some(r) = &replayed {
            println!(
                "  trajectory: {} rows over {} s, {}",
                r["rows"],
                r["seconds"],
                if r["completed"] == true {
                    "replayed to the end"
                } else {
                    "stopped before its end"
                }
            );
        }
        if let Some(ms) = self.steal {
            println!(
                "  hypervisor steal on {} during the run: {ms:.0} ms (nothing runs \
                 on a stolen CPU, real time or not)",
                self.steal_where
            );
        }
        match &self.realtime {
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
}

#[cfg(test)]
mod tests {
    use super::*;

    /// On the TX-90 fixture the simulated hand's stylus commands the tool pose, as the
    /// sim's master does: the device starts at the start's tool pose, at every tick of a
    /// careful operator's approach the tool of the HIP's joints is where the stylus's task
    /// coordinates put it, and the HIP gets going.
    #[test]
    fn the_stylus_commands_the_tool_pose_on_a_robot_scene() {
        let path =
            std::path::Path::new(env!("CARGO_MANIFEST_DIR")).join("scenes/tx90_fixture.toml");
        let scene = Scene::load(&path).unwrap();
        let device = Device::omni();
        let mapping = crate::sim::mapping::for_scene(&scene, &device).unwrap();
        let arm = mapping.arm().expect("a joint-space mapping");
        let d = scene.dimension;
        let rotation = [false; MAX_DIM];
        let mut hand = Hand::new(
            &device,
            Style::Careful,
            &mapping,
            &rotation[..d],
            &scene.start,
            &scene.goal,
            7,
        );
        let dt = 1e-3;
        let mut q = [0.0; MAX_DIM];
        let mut moved = 0.0f64;
        for tick in 0..3000 {
            let hip = hand.hip(&mapping);
            if tick == 0 {
                // The device starts where the stylus commands the start's tool pose.
                for k in 0..d {
                    assert!((hip.position[k] - scene.start[k]).abs() < 1e-6, "{hip:?}");
                }
            }
            let want = arm.commanded_tool(&hand.dev.position);
            arm.joints(&hip.position[..d], &mut q);
            let got = arm.tool_pose(&q[..arm.dof()]);
            let error = want.inverse() * got;
            assert!(
                error.translation.length() < 1e-6
                    && error.rotation.to_scaled_axis().length() < 1e-6,
                "tick {tick}: the HIP's tool is {} m, {} rad off the stylus's",
                error.translation.length(),
                error.rotation.to_scaled_axis().length()
            );
            moved = moved.max(
                (0..d)
                    .map(|k| (hip.position[k] - scene.start[k]).abs())
                    .fold(0.0, f64::max),
            );
            let f = hand.op.step(&hand.dev.position, &hand.dev.velocity, dt);
            hand.dev.step(&[0.0; 6], &f.wrench, f.mass, f.inertia, dt);
        }
        assert!(moved > 0.02, "the HIP moved only {moved}");
    }
}
