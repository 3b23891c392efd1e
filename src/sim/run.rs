//! The 1 kHz loop: master (device, operator, guidance), channel, slave (TX-90, contact,
//! wrist sensor), with the trace and the summary of a run.
//!
//! One tick, in order:
//! 1. master: the stylus position through the device mapping and the teleoperation
//!    mapping gives the commanded point, and from it the HIP (a joint-space scene: the
//!    commanded tool pose through IK); the guidance (if any) is queried at it locally,
//!    without delay (the paper's set-up: the field lives at the master);
//! 2. the master end of the channel returns the bilateral feedback force;
//! 3. the device's safety turns guidance + feedback into the output force; the operator's
//!    hand acts; the stylus moves;
//! 4. slave: the wrist sensor reads the contact at the robot's current pose; the slave end
//!    of the channel gives the commanded C-space point; the TX-90 follows its tool pose
//!    (IK, joint speed and position limits); the new contact is evaluated.
//!
//! The run ends when the slave has stayed within the goal tolerance for the dwell time
//! (success; on a joint-space scene only without any link collision in the run) or at the
//! duration. On joint-space scenes the master's coordinates, the operator's and the
//! channel's, are the tool's task space ([`crate::guidance::TaskFrame`]), and the slave's
//! C-space point is its joints'. Everything is seeded: the same configuration gives the
//! same trace and summary, bit for bit.

use std::io::Write;
use std::path::Path;

use parry3d_f64::math::{Pose, Vector};
use serde::Serialize;

use super::channel::{Channel, ChannelParams};
use super::device::{Device, DeviceParams, DeviceTick, AXES};
use super::operator::{HandForce, Operator, OperatorParams, Style};
use super::robot::{Robot, Teleop, ToolMap};
use super::sensor::{Contact, ContactModel, RigidPenetration, RobotPenetration, WristSensor};
use super::{norm3, DT};
use crate::field::{FieldBuf, FieldView};
use crate::guidance::primitives::segment_distance;
use crate::guidance::{
    active, BoxPenetration, Device as Preset, Forces, Guide, GuideState, Hip, Levels, Mapping,
    PenetrationModel, Rendered, Wrench,
};
use crate::plan::config::PlannerConfig;
use crate::plan::planner::{Outcome, Planner};
use crate::scene::{Scene, Space};
use crate::space::robot::space::RobotSpace;
use crate::space::workspace::rpy_of;
use crate::space::MAX_DIM;

/// Which guidance the operator gets.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub enum GuidanceChoice {
    /// No guidance and no virtual reaction: only the bilateral feedback.
    None,
    /// C-space guidance (HF2) only.
    CSpace,
    /// Channel guidance (HF1) only.
    Channel,
    /// Path guidance only.
    Path,
    /// Every level and the virtual reaction.
    All,
}

/// Names accepted by [`GuidanceChoice::by_name`].
pub const GUIDANCE_NAMES: &[&str] = &["none", "cspace", "channel", "path", "all"];

impl GuidanceChoice {
    /// The choice called `name`.
    pub fn by_name(name: &str) -> Option<GuidanceChoice> {
        match name {
            "none" => Some(GuidanceChoice::None),
            "cspace" => Some(GuidanceChoice::CSpace),
            "channel" => Some(GuidanceChoice::Channel),
            "path" => Some(GuidanceChoice::Path),
            "all" => Some(GuidanceChoice::All),
            _ => None,
        }
    }

    /// Its name.
    pub fn name(self) -> &'static str {
        match self {
            GuidanceChoice::None => "none",
            GuidanceChoice::CSpace => "cspace",
            GuidanceChoice::Channel => "channel",
            GuidanceChoice::Path => "path",
            GuidanceChoice::All => "all",
        }
    }

    /// The guidance levels switched on.
    pub fn levels(self) -> Levels {
        let off = Levels {
            cspace: false,
            channel: false,
            path: false,
            reaction: false,
        };
        match self {
            GuidanceChoice::None => off,
            GuidanceChoice::CSpace => Levels {
                cspace: true,
                ..off
            },
            GuidanceChoice::Channel => Levels {
                channel: true,
                ..off
            },
            GuidanceChoice::Path => Levels { path: true, ..off },
            GuidanceChoice::All => Levels::default(),
        }
    }
}

/// One run's settings.
#[derive(Clone, Debug)]
pub struct SimConfig {
    /// Operator style.
    pub style: Style,
    /// Operator parameters (default: the style's).
    pub operator: Option<OperatorParams>,
    /// Guidance.
    pub guidance: GuidanceChoice,
    /// Device preset.
    pub device: Preset,
    /// Channel: delay, jitter, loss, wave variables.
    pub channel: ChannelParams,
    /// Seed of everything random.
    pub seed: u64,
    /// Longest simulated time (s).
    pub duration_s: f64,
    /// Goal tolerance (C-space distance; default 0.03 for point scenes, 0.06 for rigid,
    /// 0.05 for joint-space scenes).
    pub goal_tolerance: Option<f64>,
    /// Time the slave must stay within the tolerance (s).
    pub dwell_s: f64,
    /// Keep the per-tick trace.
    pub record_trace: bool,
    /// Path priority: where path guidance pulls, C-space guidance (HF2) is left out.
    /// Outside the channel but near the path the two can pull in opposite directions (HF2
    /// towards the centre of a coarse channel cell, the path towards the nearest path
    /// segment) and hold a gentle operator in a stalemate; the path is the finer guide.
    pub path_priority: bool,
    /// Multiplies the bilateral feedback gain α (1: the stiffest axis feels half the
    /// device's maximum stiffness). Larger makes the contact feel stiffer at the master —
    /// the set-up in which a delayed naive channel goes unstable.
    pub feedback_scale: f64,
    /// The slave's contact-force limit (N), on the deepest contact's elastic force
    /// (stiffness × depth): a step of the robot that would raise it above the limit is
    /// taken without its translation into the net contact force (then
    /// without its rotation too), or refused if that still raises the force past the
    /// limit (the robot holds its joints that tick), as a force-limited robot controller
    /// gives way and slides on. The environment is a stiff penalty
    /// contact; without the limit a slave pushed on through a weak device's saturated
    /// feedback would go as deep as it is pushed, and past half a thin wall parry's
    /// contact normal points out of the far side: the part would pass through.
    pub force_limit_n: f64,
}

/// The default slave contact-force limit (N): 2.5 mm deep into a rigid scene's or a
/// link's environment (20 kN/m), a quarter of the thinnest wall of the shipped scenes,
/// and well within a TX-90's payload and a wrist sensor's range.
pub const FORCE_LIMIT_N: f64 = 50.0;

impl SimConfig {
    /// Defaults: careful operator, all guidance, Omni, no delay, seed 1, 60 s.
    pub fn new(style: Style, guidance: GuidanceChoice, device: Preset, seed: u64) -> SimConfig {
        SimConfig {
            style,
            operator: None,
            guidance,
            device,
            channel: ChannelParams::default(),
            seed,
            duration_s: 60.0,
            goal_tolerance: None,
            dwell_s: 0.25,
            record_trace: true,
            path_priority: true,
            feedback_scale: 1.0,
            force_limit_n: FORCE_LIMIT_N,
        }
    }
}

/// Why a simulation could not run (bad input, not an outcome).
#[derive(Debug, thiserror::Error)]
pub enum SimError {
    /// The scene kind or dimension is not simulated.
    #[error("{0}")]
    Unsupported(String),
    /// The field does not belong to the scene.
    #[error("the field has dimension {field} but the scene has dimension {scene}")]
    FieldMismatch {
        /// Field dimension.
        field: usize,
        /// Scene dimension.
        scene: usize,
    },
    /// The TX-90 cannot be set up or reach the start.
    #[error("robot: {0}")]
    Robot(String),
    /// A setting is out of range.
    #[error("{0}")]
    Config(String),
}

/// One tick of the trace.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct TraceRow {
    /// Time (s).
    pub t: f64,
    /// HIP: the commanded C-space point at the master.
    pub hip: [f64; MAX_DIM],
    /// The slave's C-space point (from the robot's tool pose).
    pub slave: [f64; MAX_DIM],
    /// C-space guidance (device force, N; before the guidance limiter).
    pub f_cspace: [f64; 3],
    /// Channel guidance.
    pub f_channel: [f64; 3],
    /// Path guidance.
    pub f_path: [f64; 3],
    /// Virtual reaction.
    pub f_reaction: [f64; 3],
    /// Bilateral feedback from the wrist sensor through the channel.
    pub f_feedback: [f64; 3],
    /// The operator's hand.
    pub f_hand: [f64; 3],
    /// Device output after its safety: force then torque.
    pub total: [f64; 6],
    /// Bits of [`active`].
    pub active: u8,
    /// Penetration of the slave (m).
    pub penetration: f64,
    /// Robot joints (rad).
    pub joints: [f64; 6],
    /// Tool pose: x, y, z (m), roll, pitch, yaw (rad), robot frame.
    pub tool: [f64; 6],
    /// Channel energy (J).
    pub energy: f64,
}

/// What a run measured (written as `summary.json`).
#[derive(Clone, Debug, PartialEq, Serialize)]
pub struct Summary {
    /// Scene name.
    pub scene: String,
    /// Scene kind.
    pub kind: String,
    /// C-space dimension.
    pub dimension: usize,
    /// Operator style.
    pub operator: String,
    /// Guidance choice.
    pub guidance: String,
    /// Device preset.
    pub device: String,
    /// One-way delay (ms).
    pub delay_ms: f64,
    /// Jitter (ms).
    pub jitter_ms: f64,
    /// Loss probability.
    pub loss: f64,
    /// Wave variables.
    pub wave: bool,
    /// Seed.
    pub seed: u64,
    /// Duration limit (s).
    pub duration_s: f64,
    /// Ticks simulated.
    pub ticks: u64,
    /// The slave reached the goal and stayed.
    pub success: bool,
    /// When it reached it for good (s).
    pub completion_s: Option<f64>,
    /// Ticks with the slave in penetration.
    pub collisions: u64,
    /// The same in seconds.
    pub collision_s: f64,
    /// Deepest penetration (m).
    pub max_penetration: f64,
    /// Largest device output force (N).
    pub max_force_n: f64,
    /// The device's maximum (N).
    pub device_max_force_n: f64,
    /// The device's continuous force (N).
    pub continuous_force_n: f64,
    /// Time the output force was above the continuous force (s).
    pub time_above_continuous_force_s: f64,
    /// Mean C-space distance of the slave from the planned path.
    pub mean_path_deviation: f64,
    /// Largest C-space distance of the slave from the planned path.
    pub max_path_deviation: f64,
    /// Joint-space scenes: mean distance of the slave's joints from the planned path in
    /// joint space (degrees; null for other kinds).
    pub mean_joint_path_deviation_deg: Option<f64>,
    /// Joint-space scenes: the largest such distance (degrees).
    pub max_joint_path_deviation_deg: Option<f64>,
    /// Distance of the slave to the goal at the end.
    pub final_goal_distance: f64,
    /// Goal tolerance used.
    pub goal_tolerance: f64,
    /// Largest contact force at the slave (N).
    pub max_contact_force_n: f64,
    /// Largest bilateral feedback force at the device, before the device's safety (N).
    pub max_feedback_force_n: f64,
    /// Mean |device output force| (N).
    pub mean_force_n: f64,
    /// Feedback gain α (device N per generalised slave N, scaled).
    pub force_feedback_gain: f64,
    /// Channel energy at the end (J).
    pub channel_energy_final_j: f64,
    /// Lowest channel energy (J); very negative = the channel generated energy.
    pub channel_energy_min_j: f64,
    /// Largest |channel energy| (J).
    pub channel_energy_max_abs_j: f64,
    /// Largest master–slave gap (C-space units).
    pub max_master_slave_gap: f64,
    /// Packets lost (both ways).
    pub lost_packets: u64,
    /// Ticks with an IK residual above 1 mm.
    pub ik_failures: u64,
    /// Largest IK residual.
    pub max_ik_residual: f64,
    /// Ticks a joint speed limit held the robot back.
    pub speed_limited_ticks: u64,
    /// Ticks the device's velocity limit cut the force.
    pub velocity_cuts: u64,
    /// Ticks the device clamped the command.
    pub clamped_ticks: u64,
    /// Ticks the slave's contact-force limit changed or refused the robot's step
    /// ([`SimConfig::force_limit_n`]).
    pub force_limited_ticks: u64,
    /// Seconds the operator hesitated.
    pub hesitation_s: f64,
}

/// A run: its summary, trace (if recorded) and what the plots need.
#[derive(Clone, Debug)]
pub struct SimResult {
    /// The summary.
    pub summary: Summary,
    /// The per-tick trace.
    pub trace: Vec<TraceRow>,
    /// C-space dimension.
    pub dimension: usize,
    /// The planned path (C-space vertices).
    pub path: Vec<Vec<f64>>,
    /// The operator's own plan (C-space via points, the goal last).
    pub operator_plan: Vec<Vec<f64>>,
    /// The tool map (for workspace plots).
    pub tool_map: ToolMap,
}

/// Plans `scene` and builds its field (the library side of `hfguide plan`).
pub fn plan_field(scene: &Scene, config: PlannerConfig) -> Result<FieldBuf, String> {
    let mut planner = Planner::new(scene, config);
    let outcome = planner.plan(&mut |_: &str| {}).map_err(|e| e.to_string())?;
    let plan = match outcome {
        Outcome::Solved(plan) => plan,
        other => return Err(other.into_plan().err().unwrap_or_default()),
    };
    FieldBuf::from_plan_with_graph(
        &scene.start,
        &scene.goal,
        planner.tree(),
        planner.graph(),
        &plan,
    )
    .map_err(|e| format!("field: {e}"))
}

/// Contact stiffness at the slave for point scenes (N/m), rigid scenes and robot links.
const POINT_STIFFNESS: f64 = 3000.0;
const RIGID_STIFFNESS: f64 = 20000.0;
const LINK_STIFFNESS: f64 = 20000.0;

/// Path guidance reach on rigid scenes (C-space units). The guidance default (0.04) is
/// 1.3 mm or 1.9° on peg-in-hole — less than the operator's own plan error over six axes
/// (σ 0.03 per axis, about 0.07 in all) — so the path level was almost never active and
/// the coarse cell guidance did all the guiding. 0.08 keeps it active around the approach
/// and the insertion (measured: 0.04, 0.08 and 0.12; 0.12 slows the Premium down).
const RIGID_PATH_REACH: f64 = 0.08;

/// Goal tolerance of joint-space scenes (C-space units: 0.05 of each joint range in all).
const ROBOT_TOLERANCE: f64 = 0.05;

/// Wave slave anti-windup: the command leads the robot by at most this (master units).
const MAX_LEAD: f64 = 0.002;

/// What a scene kind sets up. The master side works in `master` coordinates, one per
/// stylus axis: the C-space itself for point and rigid scenes, the tool's task space
/// ([`crate::guidance::TaskFrame`]) for joint-space scenes, whose field lives in the
/// joint ranges instead.
struct Setup {
    /// Device ↔ master coordinates (the operator's and the channel's).
    mapping: Mapping,
    /// The scene's guidance mapping ([`super::mapping::for_scene`]).
    guidance: Mapping,
    /// Master dimension.
    md: usize,
    rotation: [bool; MAX_DIM],
    tool_map: ToolMap,
    contact: ContactModel,
    master_contacts: Box<dyn PenetrationModel>,
    robot: Robot,
    tolerance: f64,
    /// Path guidance reach (C-space units) where the guidance default does not fit.
    path_reach: Option<f64>,
    /// The task in master coordinates.
    start: [f64; MAX_DIM],
    goal: [f64; MAX_DIM],
}

fn setup(scene: &Scene, device: &Preset) -> Result<Setup, SimError> {
    let guidance = super::mapping::for_scene(scene, device).map_err(SimError::Unsupported)?;
    match &scene.space {
        Space::CSpace(boxes) => setup_point(scene, boxes, device, guidance),
        Space::Rigid(space) => setup_rigid(scene, space, guidance),
        Space::Robot(space) => setup_robot(scene, space, guidance),
    }
}

fn placed(tcp: Pose, tool_map: &ToolMap, scene: &Scene) -> Result<Robot, SimError> {
    let mut robot = Robot::tx90(tcp).map_err(SimError::Robot)?;
    let r0 = robot.place(&tool_map.tool_pose(&scene.start));
    if r0 > 1e-6 {
        return Err(SimError::Robot(format!(
            "the TX-90 cannot reach the start tool pose of {} (IK residual {r0:.2e})",
            scene.name
        )));
    }
    Ok(robot)
}

fn task(scene: &Scene) -> ([f64; MAX_DIM], [f64; MAX_DIM]) {
    let (mut start, mut goal) = ([0.0; MAX_DIM], [0.0; MAX_DIM]);
    start[..scene.dimension].copy_from_slice(&scene.start);
    goal[..scene.dimension].copy_from_slice(&scene.goal);
    (start, goal)
}

fn setup_point(
    scene: &Scene,
    boxes: &crate::space::boxes::BoxObstacles,
    device: &Preset,
    guidance: Mapping,
) -> Result<Setup, SimError> {
    let d = scene.dimension;
    if !(1..=3).contains(&d) {
        return Err(SimError::Unsupported(format!(
            "{}: sim drives cspace scenes of dimension 1 to 3 with a 3-d stylus; this \
             one has dimension {d}",
            scene.name
        )));
    }
    let pen = BoxPenetration::new(d, boxes.boxes(), true);
    let tool_map = ToolMap::plane(d);
    let size = match tool_map {
        ToolMap::Plane { size, .. } => size,
        _ => 0.4,
    };
    let tcp = Pose::from_translation(Vector::new(0.0, 0.0, 0.1));
    let robot = placed(tcp, &tool_map, scene)?;
    let (start, goal) = task(scene);
    Ok(Setup {
        mapping: Mapping::point(device, d),
        guidance,
        md: d,
        rotation: [false; MAX_DIM],
        tool_map,
        contact: ContactModel::Boxes {
            boxes: pen.clone(),
            size,
            stiffness: POINT_STIFFNESS,
            damping: 2.0,
        },
        master_contacts: Box::new(pen),
        robot,
        tolerance: 0.03,
        path_reach: None,
        start,
        goal,
    })
}

fn setup_rigid(
    scene: &Scene,
    space: &crate::space::rigid::RigidSpace,
    guidance: Mapping,
) -> Result<Setup, SimError> {
    let d = scene.dimension;
    if d != 6 || space.axes.free != [0, 1, 2, 3, 4, 5] {
        return Err(SimError::Unsupported(format!(
            "{}: sim drives rigid scenes with all six axes free (a 6-DOF stylus); this \
             one has {d}",
            scene.name
        )));
    }
    let mut rotation = [false; MAX_DIM];
    for r in &mut rotation[3..6] {
        *r = true;
    }
    let top = space
        .body
        .pieces
        .iter()
        .map(|p| p.shape.compute_aabb(&p.pose).maxs.z)
        .fold(0.0, f64::max);
    let tool_map = ToolMap::rigid(space.axes.clone(), top);
    let robot = placed(
        Pose::from_translation(Vector::new(0.0, 0.0, 0.05)),
        &tool_map,
        scene,
    )?;
    let (start, goal) = task(scene);
    Ok(Setup {
        mapping: guidance.clone(),
        guidance,
        md: d,
        rotation,
        tool_map,
        contact: ContactModel::rigid(space.clone(), RIGID_STIFFNESS, 10.0),
        master_contacts: Box::new(RigidPenetration::new(space.clone())),
        robot,
        tolerance: 0.06,
        path_reach: Some(RIGID_PATH_REACH),
        start,
        goal,
    })
}

fn setup_robot(scene: &Scene, space: &RobotSpace, guidance: Mapping) -> Result<Setup, SimError> {
    let Some(arm) = guidance.arm() else {
        return Err(SimError::Unsupported(format!(
            "{}: no joint-space mapping",
            scene.name
        )));
    };
    let mapping = Mapping::task(arm);
    let mut rotation = [false; MAX_DIM];
    for r in &mut rotation[3..6] {
        *r = true;
    }
    let tool_map = ToolMap::Robot { task: arm.task };
    let (mut start, mut goal) = ([0.0; MAX_DIM], [0.0; MAX_DIM]);
    let mut q = [0.0; MAX_DIM];
    arm.joints(&scene.start, &mut q);
    tool_map.config(&arm.tool_pose(&q[..arm.dof()]), &mut start[..6]);
    arm.joints(&scene.goal, &mut q);
    tool_map.config(&arm.tool_pose(&q[..arm.dof()]), &mut goal[..6]);
    let robot = Robot::of_space(space, &scene.start);
    let pen = RobotPenetration::new(space.clone());
    Ok(Setup {
        mapping,
        md: 6,
        rotation,
        tool_map,
        contact: ContactModel::Links {
            links: pen.clone(),
            arm: guidance.clone(),
            stiffness: LINK_STIFFNESS,
            damping: 10.0,
        },
        master_contacts: Box::new(pen),
        robot,
        tolerance: ROBOT_TOLERANCE,
        path_reach: None,
        guidance,
        start,
        goal,
    })
}

fn to3(w: &[f64; 6]) -> [f64; 3] {
    [w[0], w[1], w[2]]
}

fn dist(a: &[f64], b: &[f64]) -> f64 {
    a.iter()
        .zip(b)
        .map(|(x, y)| (x - y) * (x - y))
        .sum::<f64>()
        .sqrt()
}

fn check(scene: &Scene, field: &FieldView, cfg: &SimConfig) -> Result<(), SimError> {
    let d = scene.dimension;
    if field.dimension() != d {
        return Err(SimError::FieldMismatch {
            field: field.dimension(),
            scene: d,
        });
    }
    if !(cfg.duration_s.is_finite() && cfg.duration_s > 0.0) {
        return Err(SimError::Config(format!(
            "duration {} s must be positive",
            cfg.duration_s
        )));
    }
    let ch = cfg.channel;
    if !(ch.delay_s.is_finite()
        && ch.delay_s >= 0.0
        && ch.jitter_s.is_finite()
        && ch.jitter_s >= 0.0)
    {
        return Err(SimError::Config("delay and jitter must be ≥ 0".into()));
    }
    if !(0.0..1.0).contains(&ch.loss) {
        return Err(SimError::Config(format!(
            "loss {} must be in [0, 1)",
            ch.loss
        )));
    }
    // NaN fails the comparison too; infinity turns the limit off.
    if !(cfg.force_limit_n > 0.0) {
        return Err(SimError::Config(format!(
            "force limit {} N must be positive",
            cfg.force_limit_n
        )));
    }
    Ok(())
}

/// The master's state this tick: the commanded point in master coordinates and, from it,
/// the HIP in C-space.
struct Master {
    /// Commanded master point.
    cmd: [f64; MAX_DIM],
    /// Its workspace coordinates and velocity (the channel's input).
    x: [f64; MAX_DIM],
    xd: [f64; MAX_DIM],
    /// The HIP (C-space).
    hip: Hip,
}

/// One run in progress: every model and counter of the loop, stepped by named phases.
struct Sim<'a> {
    scene: &'a Scene,
    field: &'a FieldView<'a>,
    cfg: &'a SimConfig,
    s: Setup,
    d: usize,
    tol: f64,
    guided: bool,
    guide: Guide,
    guide_no_cspace: Guide,
    gstate: GuideState,
    forces: Forces,
    alpha: f64,
    dev: Device,
    op: Operator,
    channel: Channel,
    sensor: WristSensor,
    teleop: Teleop,
    path: Vec<Vec<f64>>,
    /// Joint-space scenes: the path in degrees.
    path_deg: Vec<Vec<f64>>,
    /// The HIP of the last tick (the seed of the master's IK on joint-space scenes).
    last_hip: [f64; MAX_DIM],
    /// The slave in master coordinates and in C-space, and its C-space velocity.
    slave_m: [f64; MAX_DIM],
    q_s: [f64; MAX_DIM],
    qd_s: [f64; MAX_DIM],
    contact: Contact,
    /// The robot's joints before this tick's step (the pose the force limit holds).
    held: Vec<f64>,
    trace: Vec<TraceRow>,
    sum: Summary,
    deviation_sum: f64,
    joint_deviation_sum: f64,
    force_sum: f64,
    dwell: f64,
    arrived: f64,
}

impl<'a> Sim<'a> {
    fn new(
        scene: &'a Scene,
        field: &'a FieldView<'a>,
        cfg: &'a SimConfig,
    ) -> Result<Self, SimError> {
        check(scene, field, cfg)?;
        let d = scene.dimension;
        let device = &cfg.device;
        let s = setup(scene, device)?;
        let md = s.md;
        let tol = cfg.goal_tolerance.unwrap_or(s.tolerance);
        let mut guide = Guide::new(device.clone(), s.guidance.clone());
        guide.params.levels = cfg.guidance.levels();
        if let Some(r) = s.path_reach {
            guide.params.path_reach = r;
        }
        let mut guide_no_cspace = guide.clone();
        guide_no_cspace.params.levels.cspace = false;
        let alpha = feedback_gain(&s, device, cfg.feedback_scale);
        let mut home = [0.0; AXES];
        let mut xw = [0.0; MAX_DIM];
        s.mapping.to_workspace(&s.start[..md], &mut xw);
        home[..md].copy_from_slice(&xw[..md]);
        let dev = Device::new(device.clone(), DeviceParams::for_preset(device), &home);
        let op_params = cfg
            .operator
            .unwrap_or_else(|| OperatorParams::for_style(cfg.style));
        let op = Operator::new(
            cfg.style,
            op_params,
            &s.mapping,
            &s.rotation[..md],
            &s.start[..md],
            &s.goal[..md],
            cfg.seed,
        );
        let channel = Channel::new(cfg.channel, md, &xw[..md], cfg.seed);
        let path: Vec<Vec<f64>> = field.path().chunks(d).map(|c| c.to_vec()).collect();
        let path_deg = match s.guidance.arm() {
            Some(arm) => path.iter().map(|u| arm_degrees(arm, u)).collect(),
            None => Vec::new(),
        };
        let mut slave_m = [0.0; MAX_DIM];
        s.tool_map.config(&s.robot.tool(), &mut slave_m[..md]);
        let mut q_s = [0.0; MAX_DIM];
        match s.guidance.arm() {
            Some(arm) => arm.unit(&s.robot.q, &mut q_s[..d]),
            None => q_s[..d].copy_from_slice(&slave_m[..d]),
        }
        let contact = s
            .contact
            .contact(&s.tool_map, &q_s[..d], &[0.0; MAX_DIM][..d]);
        let ticks_max = (cfg.duration_s / DT).ceil() as u64;
        let trace = Vec::with_capacity(if cfg.record_trace {
            ticks_max.min(200_000) as usize
        } else {
            0
        });
        let sum = Summary::start(scene, cfg, tol, alpha);
        let mut last_hip = [0.0; MAX_DIM];
        last_hip[..d].copy_from_slice(&scene.start);
        Ok(Sim {
            scene,
            field,
            cfg,
            d,
            tol,
            guided: cfg.guidance != GuidanceChoice::None,
            gstate: guide.state(),
            guide,
            guide_no_cspace,
            forces: Forces::default(),
            alpha,
            dev,
            op,
            channel,
            sensor: WristSensor::new(cfg.seed),
            teleop: Teleop::default(),
            path,
            path_deg,
            last_hip,
            slave_m,
            q_s,
            qd_s: [0.0; MAX_DIM],
            contact,
            held: Vec::with_capacity(s.robot.q.len()),
            trace,
            sum,
            deviation_sum: 0.0,
            joint_deviation_sum: 0.0,
            force_sum: 0.0,
            dwell: 0.0,
            arrived: 0.0,
            s,
        })
    }

    /// Master: the stylus through the device mapping and the teleoperation mapping; on
    /// joint-space scenes the commanded tool pose through IK (seeded by the last HIP).
    fn master(&mut self) -> Master {
        let (md, d) = (self.s.md, self.d);
        let mapping = &self.s.mapping;
        let mut q_dev = [0.0; MAX_DIM];
        mapping.to_cspace(&self.dev.position[..md], &mut q_dev);
        let mut m = Master {
            cmd: [0.0; MAX_DIM],
            x: [0.0; MAX_DIM],
            xd: [0.0; MAX_DIM],
            hip: Hip::at(&[]),
        };
        self.teleop.command(&q_dev[..md], &mut m.cmd[..md]);
        for k in 0..md {
            let v = if self.teleop.clutched() {
                0.0
            } else {
                self.teleop.scale * self.dev.velocity[k]
            };
            m.x[k] = mapping.offset[k] + mapping.scale[k] * (m.cmd[k] - 0.5);
            m.xd[k] = v;
            m.hip.velocity[k] = v / mapping.scale[k];
        }
        match self.s.guidance.arm() {
            Some(arm) => {
                let target = self.s.tool_map.tool_pose(&m.cmd[..md]);
                let mut u = [0.0; MAX_DIM];
                arm.inverse_kinematics(&target, &self.last_hip[..d], &mut u[..d]);
                m.hip = Hip::at(&u[..d]);
                for k in 0..d {
                    m.hip.velocity[k] = (u[k] - self.last_hip[k]) / DT;
                }
            }
            None => m.hip.position[..d].copy_from_slice(&m.cmd[..d]),
        }
        self.last_hip = m.hip.position;
        m
    }

    /// The guidance at the HIP (path priority: where path guidance pulls, C-space guidance
    /// is left out).
    fn guidance(&mut self, hip: &Hip) {
        if !self.guided {
            return;
        }
        let saved = self.gstate.clone();
        let contacts = Some(self.s.master_contacts.as_ref());
        self.guide.query(
            self.field,
            &mut self.gstate,
            hip,
            contacts,
            &mut self.forces,
        );
        let both = active::PATH | active::CSPACE;
        if self.cfg.path_priority && self.forces.active & both == both {
            self.gstate = saved;
            self.guide_no_cspace.query(
                self.field,
                &mut self.gstate,
                hip,
                contacts,
                &mut self.forces,
            );
        }
    }

    /// The device: bilateral feedback plus guidance through its safety, the hand, the
    /// stylus motion. Returns the device tick, the feedback wrench and the hand.
    fn device(&mut self, tick: u64, m: &Master) -> (DeviceTick, Wrench, HandForce) {
        let md = self.s.md;
        let f_m = self.channel.master(tick, &m.x[..md], &m.xd[..md]);
        let mut fb = [0.0; MAX_DIM];
        for k in 0..md {
            fb[k] = -f_m[k];
        }
        let fb_w = self.s.mapping.to_device(&fb[..md]);
        let mut commanded = [0.0; 6];
        for k in 0..6 {
            commanded[k] = fb_w[k]
                + if self.guided {
                    self.forces.wrench[k]
                } else {
                    0.0
                };
        }
        let hand = self.op.step(&self.dev.position, &self.dev.velocity, DT);
        if hand.hesitating {
            self.sum.hesitation_s += DT;
        }
        let out = self
            .dev
            .step(&commanded, &hand.wrench, hand.mass, hand.inertia, DT);
        // What of the feedback the device really rendered (its safety scales, clamps and
        // rate-limits the sum): the fraction of the command along the command.
        let c2: f64 = commanded.iter().map(|c| c * c).sum();
        let kept = if c2 > 0.0 {
            (commanded
                .iter()
                .zip(&out.output)
                .map(|(c, o)| c * o)
                .sum::<f64>()
                / c2)
                .clamp(0.0, 1.0)
        } else {
            1.0
        };
        let mut f_real = [0.0; MAX_DIM];
        for k in 0..md {
            f_real[k] = kept * f_m[k];
        }
        self.channel.master_rendered(&f_real[..md]);
        (out, fb_w, hand)
    }

    /// Slave: the wrist sensor, the channel, the robot following the command, the new
    /// contact. Returns the tool pose.
    fn slave(&mut self, tick: u64) -> Pose {
        let md = self.s.md;
        let reading = self.sensor.read(&self.contact, DT);
        let mut g = [0.0; MAX_DIM];
        self.s.tool_map.generalised(
            &self.slave_m[..md],
            &Vector::new(reading[0], reading[1], reading[2]),
            &Vector::new(reading[3], reading[4], reading[5]),
            &mut g[..md],
        );
        let mut f_s = [0.0; MAX_DIM];
        for k in 0..md {
            f_s[k] = -self.alpha * g[k] / self.s.mapping.scale[k];
        }
        let x_s = self.channel.slave(tick, &f_s[..md]);
        let mut q_sc = [0.0; MAX_DIM];
        self.s.mapping.to_cspace(&x_s[..md], &mut q_sc);
        let target = self.s.tool_map.tool_pose(&q_sc[..md]);
        self.held.clear();
        self.held.extend_from_slice(&self.s.robot.q);
        let (prev, before) = (self.q_s, self.pressing());
        let counts = self.s.robot.counts();
        let mut tool = self.s.robot.step(&target, DT);
        self.follow(&tool, &prev);
        if self.over_limit(before) {
            // A force-limited controller gives way along the contact force and slides on:
            // the step's translation into the contact is dropped (then its rotation too).
            // What still presses the deepest contact past the limit is refused: the robot
            // holds.
            let n = self.contact.force.normalize_or_zero();
            self.s.robot.q.copy_from_slice(&self.held);
            let from = self.s.robot.tool();
            let dp = target.translation - from.translation;
            let along = from.translation + dp - n * dp.dot(n).min(0.0);
            let mut accepted = false;
            for rotation in [target.rotation, from.rotation] {
                // Only the step taken counts in the robot's statistics.
                self.s.robot.q.copy_from_slice(&self.held);
                self.s.robot.set_counts(counts);
                tool = self.s.robot.step(&Pose::from_parts(along, rotation), DT);
                self.follow(&tool, &prev);
                if !self.over_limit(before) {
                    accepted = true;
                    break;
                }
            }
            if !accepted {
                // Held where it was last tick: `follow` finds it at rest.
                self.s.robot.q.copy_from_slice(&self.held);
                self.s.robot.set_counts(counts);
                tool = self.s.robot.tool();
                self.follow(&tool, &prev);
            }
            self.sum.force_limited_ticks += 1;
        }
        let mut x_act = [0.0; MAX_DIM];
        self.s.mapping.to_workspace(&self.slave_m[..md], &mut x_act);
        self.channel.slave_moved(&x_act[..md]);
        self.channel.anchor(&x_act[..md], MAX_LEAD);
        tool
    }

    /// The slave's coordinates, velocity (from `prev`, its C-space point of the last tick)
    /// and contact at the robot's tool pose `tool`.
    fn follow(&mut self, tool: &Pose, prev: &[f64; MAX_DIM]) {
        let (md, d) = (self.s.md, self.d);
        self.s.tool_map.config(tool, &mut self.slave_m[..md]);
        match self.s.guidance.arm() {
            Some(arm) => arm.unit(&self.s.robot.q, &mut self.q_s[..d]),
            None => self.q_s[..d].copy_from_slice(&self.slave_m[..d]),
        }
        for k in 0..d {
            self.qd_s[k] = (self.q_s[k] - prev[k]) / DT;
        }
        self.contact = self
            .s
            .contact
            .contact(&self.s.tool_map, &self.q_s[..d], &self.qd_s[..d]);
    }

    /// The deepest contact's elastic force (N): the environment's stiffness times the
    /// deepest penetration. Not the net force: a part wedged between two walls feels
    /// little net force however deep it is pressed into both.
    fn pressing(&self) -> f64 {
        self.s.contact.stiffness() * self.contact.depth
    }

    /// Whether this tick's deepest contact presses harder than the limit and than
    /// `before`, the last tick's: a step that makes it so is not taken.
    fn over_limit(&self, before: f64) -> bool {
        let force = self.pressing();
        force > self.cfg.force_limit_n && force > before
    }

    /// Whether the slave is in collision this tick: penetration of the contact model, and
    /// on joint-space scenes any link collision of the planner's checker.
    fn colliding(&self) -> bool {
        if self.contact.depth > 0.0 {
            return true;
        }
        match &self.scene.space {
            Space::Robot(space) => space.collision(&self.s.robot.q).is_some(),
            _ => false,
        }
    }

    /// The run's metrics after a tick.
    fn metrics(&mut self, m: &Master, out: &DeviceTick, fb_w: &Wrench) {
        let d = self.d;
        let device = &self.cfg.device;
        let fnorm = norm3(&out.output[..3]);
        self.sum.max_force_n = self.sum.max_force_n.max(fnorm);
        self.force_sum += fnorm;
        if fnorm > device.continuous_force {
            self.sum.time_above_continuous_force_s += DT;
        }
        self.sum.max_feedback_force_n = self.sum.max_feedback_force_n.max(norm3(&fb_w[..3]));
        if self.colliding() {
            self.sum.collisions += 1;
            self.sum.max_penetration = self.sum.max_penetration.max(self.contact.depth);
        }
        self.sum.max_contact_force_n = self
            .sum
            .max_contact_force_n
            .max(self.contact.force.length());
        let dev_path = polyline_distance(&self.q_s[..d], &self.path);
        self.deviation_sum += dev_path;
        self.sum.max_path_deviation = self.sum.max_path_deviation.max(dev_path);
        if let Some(arm) = self.s.guidance.arm() {
            let dev = polyline_distance(&arm_degrees(arm, &self.q_s[..d]), &self.path_deg);
            self.joint_deviation_sum += dev;
            let max = self.sum.max_joint_path_deviation_deg.get_or_insert(0.0);
            *max = max.max(dev);
        }
        self.sum.max_master_slave_gap = self
            .sum
            .max_master_slave_gap
            .max(dist(&m.hip.position[..d], &self.q_s[..d]));
        self.sum.channel_energy_max_abs_j = self
            .sum
            .channel_energy_max_abs_j
            .max(self.channel.energy.abs());
    }

    /// A guidance level as a device force (the level's own rendering at the HIP).
    fn level_force(&self, f: &[f64; MAX_DIM], hip: &Hip) -> [f64; 3] {
        let mut r = Rendered::default();
        self.s
            .guidance
            .render(&f[..self.d], &hip.position[..self.d], &mut r);
        to3(&r.wrench)
    }

    fn record(
        &mut self,
        t: f64,
        m: &Master,
        out: &DeviceTick,
        fb_w: &Wrench,
        hand: &HandForce,
        tool: &Pose,
    ) {
        if !self.cfg.record_trace {
            return;
        }
        let mut hand3 = [0.0; 3];
        hand3.copy_from_slice(&hand.wrench[..3]);
        let rpy = rpy_of(tool.rotation);
        let mut joints = [0.0; 6];
        for (j, q) in joints.iter_mut().zip(&self.s.robot.q) {
            *j = *q;
        }
        let f = &self.forces;
        let (fc, fch, fp, fr) = if self.guided {
            (
                self.level_force(&f.cspace, &m.hip),
                self.level_force(&f.channel, &m.hip),
                self.level_force(&f.path, &m.hip),
                self.level_force(&f.reaction, &m.hip),
            )
        } else {
            ([0.0; 3], [0.0; 3], [0.0; 3], [0.0; 3])
        };
        self.trace.push(TraceRow {
            t,
            hip: m.hip.position,
            slave: self.q_s,
            f_cspace: fc,
            f_channel: fch,
            f_path: fp,
            f_reaction: fr,
            f_feedback: to3(fb_w),
            f_hand: hand3,
            total: out.output,
            active: if self.guided { self.forces.active } else { 0 },
            penetration: self.contact.depth,
            joints,
            tool: [
                tool.translation.x,
                tool.translation.y,
                tool.translation.z,
                rpy[0],
                rpy[1],
                rpy[2],
            ],
            energy: self.channel.energy,
        });
    }

    /// Whether the run ends at time `t`: the slave has stayed within the goal tolerance for
    /// the dwell time. On joint-space scenes success also needs a run without link
    /// collisions.
    fn at_goal(&mut self, t: f64) -> bool {
        if dist(&self.q_s[..self.d], &self.scene.goal) >= self.tol {
            self.dwell = 0.0;
            return false;
        }
        if self.dwell == 0.0 {
            self.arrived = t;
        }
        self.dwell += DT;
        if self.dwell < self.cfg.dwell_s {
            return false;
        }
        self.sum.completion_s = Some(self.arrived);
        self.sum.success = !matches!(self.scene.space, Space::Robot(_)) || self.sum.collisions == 0;
        true
    }

    fn finish(mut self, tick: u64) -> SimResult {
        let d = self.d;
        let sum = &mut self.sum;
        sum.ticks = tick;
        sum.collision_s = sum.collisions as f64 * DT;
        sum.mean_path_deviation = self.deviation_sum / tick.max(1) as f64;
        if self.s.guidance.arm().is_some() {
            sum.mean_joint_path_deviation_deg = Some(self.joint_deviation_sum / tick.max(1) as f64);
        }
        sum.mean_force_n = self.force_sum / tick.max(1) as f64;
        sum.final_goal_distance = dist(&self.q_s[..d], &self.scene.goal);
        sum.channel_energy_final_j = self.channel.energy;
        sum.channel_energy_min_j = self.channel.min_energy;
        let (lf, lb) = self.channel.lost();
        sum.lost_packets = lf + lb;
        let robot = &self.s.robot;
        sum.ik_failures = robot.ik_failures;
        sum.max_ik_residual = robot.max_residual;
        sum.speed_limited_ticks = robot.speed_limited;
        sum.velocity_cuts = self.dev.stats.velocity_cuts;
        sum.clamped_ticks = self.dev.stats.clamped;
        let operator_plan = self.op.plan().map(|v| v.to_vec()).collect();
        SimResult {
            summary: self.sum,
            trace: self.trace,
            dimension: d,
            path: self.path,
            operator_plan,
            tool_map: self.s.tool_map,
        }
    }
}

/// Feedback gain: the stiffest translation axis feels half the device's stiffness.
fn feedback_gain(s: &Setup, device: &Preset, feedback_scale: f64) -> f64 {
    let mut felt = 0.0f64;
    for k in 0..s.md {
        let (sk, rot) = s.tool_map.axis_scale(k);
        if !rot {
            let m = s.mapping.scale[k];
            felt = felt.max(s.contact.stiffness() * sk * sk / (m * m));
        }
    }
    if felt > 0.0 {
        0.5 * feedback_scale.max(0.0) * device.max_stiffness / felt
    } else {
        0.0
    }
}

/// Joint angles (degrees) of C-space point `u` of an arm.
fn arm_degrees(arm: &crate::guidance::Arm, u: &[f64]) -> Vec<f64> {
    let mut q = [0.0; MAX_DIM];
    arm.joints(u, &mut q);
    q[..arm.dof()].iter().map(|x| x.to_degrees()).collect()
}

/// Distance of `q` from a polyline (from its only vertex if it has one; 0 if empty).
fn polyline_distance(q: &[f64], path: &[Vec<f64>]) -> f64 {
    let d = path
        .windows(2)
        .map(|w| segment_distance(q, &w[0], &w[1]))
        .fold(f64::INFINITY, f64::min);
    if d.is_finite() {
        d
    } else {
        path.first().map_or(0.0, |p| dist(q, p))
    }
}

impl Summary {
    /// The summary of a run about to start (counters at zero).
    fn start(scene: &Scene, cfg: &SimConfig, tol: f64, alpha: f64) -> Summary {
        let ch = cfg.channel;
        let device = &cfg.device;
        Summary {
            scene: scene.name.clone(),
            kind: scene.kind().to_string(),
            dimension: scene.dimension,
            operator: cfg.style.name().to_string(),
            guidance: cfg.guidance.name().to_string(),
            device: device.name.to_string(),
            delay_ms: ch.delay_s * 1e3,
            jitter_ms: ch.jitter_s * 1e3,
            loss: ch.loss,
            wave: ch.wave,
            seed: cfg.seed,
            duration_s: cfg.duration_s,
            ticks: 0,
            success: false,
            completion_s: None,
            collisions: 0,
            collision_s: 0.0,
            max_penetration: 0.0,
            max_force_n: 0.0,
            device_max_force_n: device.max_force,
            continuous_force_n: device.continuous_force,
            time_above_continuous_force_s: 0.0,
            mean_path_deviation: 0.0,
            max_path_deviation: 0.0,
            mean_joint_path_deviation_deg: None,
            max_joint_path_deviation_deg: None,
            final_goal_distance: 0.0,
            goal_tolerance: tol,
            max_contact_force_n: 0.0,
            max_feedback_force_n: 0.0,
            mean_force_n: 0.0,
            force_feedback_gain: alpha,
            channel_energy_final_j: 0.0,
            channel_energy_min_j: 0.0,
            channel_energy_max_abs_j: 0.0,
            max_master_slave_gap: 0.0,
            lost_packets: 0,
            ik_failures: 0,
            max_ik_residual: 0.0,
            speed_limited_ticks: 0,
            velocity_cuts: 0,
            clamped_ticks: 0,
            force_limited_ticks: 0,
            hesitation_s: 0.0,
        }
    }
}

/// Runs one simulation of `scene` over `field`.
pub fn run(scene: &Scene, field: &FieldView, cfg: &SimConfig) -> Result<SimResult, SimError> {
    let mut sim = Sim::new(scene, field, cfg)?;
    let ticks_max = (cfg.duration_s / DT).ceil() as u64;
    let mut tick = 0u64;
    while tick < ticks_max {
        let t = tick as f64 * DT;
        let m = sim.master();
        sim.guidance(&m.hip);
        let (out, fb_w, hand) = sim.device(tick, &m);
        let tool = sim.slave(tick);
        sim.metrics(&m, &out, &fb_w);
        sim.record(t, &m, &out, &fb_w, &hand, &tool);
        tick += 1;
        if sim.at_goal(t) {
            break;
        }
    }
    Ok(sim.finish(tick))
}

/// Writes the trace as CSV: time, HIP, slave point (C-space: the joints' unit coordinates
/// on a joint-space scene), each force contribution (device frame, N), the hand, the
/// output force and torque, active guidance, penetration, robot joints (deg), tool pose
/// (m, deg), channel energy.
pub fn write_trace(path: &Path, result: &SimResult) -> std::io::Result<()> {
    let d = result.dimension;
    let file = std::fs::File::create(path)?;
    let mut w = std::io::BufWriter::new(file);
    let mut head: Vec<String> = vec!["t".into()];
    head.extend((0..d).map(|k| format!("hip_{k}")));
    head.extend((0..d).map(|k| format!("slave_{k}")));
    for name in [
        "cspace", "channel", "path", "reaction", "feedback", "hand", "total",
    ] {
        for a in ["x", "y", "z"] {
            head.push(format!("f_{name}_{a}"));
        }
    }
    for a in ["x", "y", "z"] {
        head.push(format!("torque_total_{a}"));
    }
    head.push("f_total_norm".into());
    head.push("active".into());
    head.push("penetration_m".into());
    head.extend((1..=6).map(|j| format!("j{j}_deg")));
    for a in ["x_m", "y_m", "z_m", "roll_deg", "pitch_deg", "yaw_deg"] {
        head.push(format!("tool_{a}"));
    }
    head.push("channel_energy_j".into());
    writeln!(w, "{}", head.join(","))?;
    let mut line = String::with_capacity(1024);
    for r in &result.trace {
        use std::fmt::Write as _;
        line.clear();
        let _ = write!(line, "{}", r.t);
        for v in r.hip[..d].iter().chain(&r.slave[..d]) {
            let _ = write!(line, ",{v}");
        }
        for f in [
            &r.f_cspace,
            &r.f_channel,
            &r.f_path,
            &r.f_reaction,
            &r.f_feedback,
            &r.f_hand,
        ] {
            for v in f {
                let _ = write!(line, ",{v}");
            }
        }
        for v in &r.total {
            let _ = write!(line, ",{v}");
        }
        let _ = write!(line, ",{}", norm3(&r.total[..3]));
        let names: Vec<&str> = active::NAMES
            .iter()
            .filter(|(b, _)| r.active & b != 0)
            .map(|(_, n)| *n)
            .collect();
        let _ = write!(
            line,
            ",{}",
            if names.is_empty() {
                "none".to_string()
            } else {
                names.join("+")
            }
        );
        let _ = write!(line, ",{}", r.penetration);
        for v in &r.joints {
            let _ = write!(line, ",{}", v.to_degrees());
        }
        for (k, v) in r.tool.iter().enumerate() {
            let v = if k < 3 { *v } else { v.to_degrees() };
            let _ = write!(line, ",{v}");
        }
        let _ = write!(line, ",{}", r.energy);
        writeln!(w, "{line}")?;
    }
    w.flush()
}

/// The contact of a configuration, for tests: the slave contact model of `scene` at
/// C-space point `q` at rest.
pub fn contact_at(scene: &Scene, q: &[f64]) -> Result<Contact, SimError> {
    let s = setup(scene, &Preset::omni())?;
    Ok(s.contact
        .contact(&s.tool_map, q, &[0.0; MAX_DIM][..q.len()]))
}
