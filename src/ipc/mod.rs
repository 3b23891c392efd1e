//! Zero-copy field sharing over iceoryx2: the planner process (`hfguide serve`)
//! publishes the flat field block of [`crate::field`] as one dynamically sized
//! shared-memory sample; the haptic process (`hfguide haptic`) holds the newest sample and
//! reads it in place with [`FieldView::from_bytes`] on the sample's payload.
//!
//! # Services of an instance `NAME` (see [`Names`])
//!
//! | service | pattern | payload | who writes | who reads |
//! |---|---|---|---|---|
//! | `hfguide/NAME/field` | publish-subscribe, history 1 | [`FieldMeta`] user header + `[u64]` (the field block) | serve (1 publisher) | haptic, tests |
//! | `hfguide/NAME/status` | publish-subscribe, history 1 | [`Status`] | serve (heartbeat every 50 ms and on change) | haptic, monitor, replan |
//! | `hfguide/NAME/goal` | request-response | [`GoalRequest`] → [`GoalReply`] | replan (client) | serve (server) |
//! | `hfguide/NAME/telemetry` | publish-subscribe, history 1 | [`Telemetry`] | haptic (every tick, from its [`TelemetryPort`] thread) | monitor, replan, tests |
//!
//! Every service name contains `NAME`, so two instances never share a port. The field
//! payload is `[u64]` so that the block is 8-byte aligned, as [`FieldView`] requires; the
//! first [`FieldMeta::field_bytes`] bytes are the block (a multiple of 8 already).
//! Subscribers never copy the block: [`payload_bytes`] reinterprets the sample's slice.
//! The publisher records a [`block_checksum`] of the block in the [`FieldMeta`]; a
//! follower ([`follow::Follower`]) checks it, the layout and the contents before it uses a
//! generation, and [`servo::Servo`] renders it (the one implementation behind `hfguide
//! haptic` and the C API).
//!
//! Dead processes: every node created here cleans up dead nodes first
//! ([`cleanup_dead_nodes`]); [`list_nodes`] reports the nodes of an instance with their
//! state.

pub mod follow;
pub mod rt;
pub mod servo;
pub mod stats;

use std::time::{SystemTime, UNIX_EPOCH};

use iceoryx2::node::NodeView;
use iceoryx2::port::publisher::Publisher;
use iceoryx2::port::subscriber::Subscriber;
use iceoryx2::prelude::*;
use iceoryx2::sample::Sample;
use iceoryx2::service::port_factory::publish_subscribe::PortFactory as PubSubFactory;
use iceoryx2::service::port_factory::request_response::PortFactory as ReqResFactory;

use crate::field::{FieldBuf, FieldError, FieldView};
use crate::space::MAX_DIM;

/// The iceoryx2 service flavour used between processes.
pub type Svc = ipc::Service;

/// Bytes of the fixed-size text fields (reasons).
pub const REASON_BYTES: usize = 200;
/// Bytes of the scene name in [`Status`].
pub const SCENE_NAME_BYTES: usize = 64;
/// Magic of every message of this module ("HFGIPC01").
pub const MAGIC: u64 = u64::from_le_bytes(*b"HFGIPC01");
/// Largest `--name` length.
pub const NAME_LIMIT: usize = 48;
/// The default instance name.
pub const DEFAULT_NAME: &str = "default";
/// Most subscribers of the field service (each costs [`FIELD_MAX_BORROWED`] sample slots of
/// the field's size in the publisher's data segment, see [`FIELD_SLOTS`]).
pub const FIELD_MAX_SUBSCRIBERS: usize = 3;
/// Field samples a subscriber may hold at once: the one in use and, during a switch, the
/// newer one (`hfguide haptic` receives the new sample before it lets go of the old one, so
/// that a refused sample leaves the old field in use).
pub const FIELD_MAX_BORROWED: usize = 2;
/// Samples in the field service's history (the newest field, for late subscribers).
pub const FIELD_HISTORY: usize = 1;
/// Field samples the publisher loans at once (the one being written).
pub const FIELD_MAX_LOANS: usize = 1;
/// Sample slots of the field publisher's data segment: the loan, the newest sample (history),
/// and what the subscribers may hold.
///
/// iceoryx2 0.10 reserves `max_subscribers * (subscriber_max_buffer_size +
/// subscriber_max_borrowed_samples) + history_size + max_loaned_samples` slots
/// (`StaticConfig::required_amount_of_samples_per_data_segment`): 3 · (1 + 2) + 1 + 1 = 11,
/// counting every subscriber's receive buffer as a slot of its own. With a buffer of one
/// sample, safe overflow and history 1, the buffers never hold a slot of their own: every
/// send pushes the new sample into every connected subscriber's buffer, overflowing (and
/// releasing) what was there, and into the history; a new subscriber gets the history's
/// sample. So whenever the publisher loans, the slots in use are at most the newest sample
/// (history and every buffer), [`FIELD_MAX_BORROWED`] older ones per subscriber (iceoryx2
/// refuses a subscriber's receive beyond that), and the loan: 1 + 3 · 2 + 1 = 8, which
/// `tests/ipc_slots.rs` reaches. The publisher is made with exactly this many
/// (`override_sample_preallocation`). Too few would not fail a loan: iceoryx2 would map a
/// second segment with more slots next to the first (with 7, the test's schedule makes it do
/// so at the first loan that needs the eighth).
pub const FIELD_SLOTS: usize =
    FIELD_MAX_LOANS + FIELD_HISTORY + FIELD_MAX_SUBSCRIBERS * FIELD_MAX_BORROWED;

/// A failure of the shared-memory layer, with a message for the user.
#[derive(Debug, Clone, thiserror::Error)]
#[error("{0}")]
pub struct IpcError(pub String);

/// Result of this module.
pub type Result<T> = std::result::Result<T, IpcError>;

fn err(context: &str, e: impl std::fmt::Debug) -> IpcError {
    IpcError(format!("{context}: {e:?}"))
}

/// Lowers iceoryx2's log level (it warns "No config file was loaded" on every start).
pub fn quiet_logs() {
    set_log_level(LogLevel::Error);
}

/// Nanoseconds since the Unix epoch.
pub fn unix_ns() -> u64 {
    SystemTime::now()
        .duration_since(UNIX_EPOCH)
        .map(|d| d.as_nanos() as u64)
        .unwrap_or(0)
}

/// Writes `text` into a fixed buffer (truncated at a character boundary, zero padded).
pub fn put_text<const N: usize>(text: &str) -> [u8; N] {
    let mut out = [0u8; N];
    let mut end = text.len().min(N);
    while !text.is_char_boundary(end) {
        end -= 1;
    }
    out[..end].copy_from_slice(&text.as_bytes()[..end]);
    out
}

/// Reads a fixed text buffer back.
pub fn get_text(bytes: &[u8]) -> String {
    let end = bytes.iter().position(|&b| b == 0).unwrap_or(bytes.len());
    String::from_utf8_lossy(&bytes[..end]).into_owned()
}

fn fill(v: &[f64]) -> [f64; MAX_DIM] {
    let mut out = [0.0; MAX_DIM];
    for (o, x) in out.iter_mut().zip(v) {
        *o = *x;
    }
    out
}

/// Checks an instance name: 1..=48 characters of `A-Z a-z 0-9 _ - .`.
pub fn check_name(name: &str) -> std::result::Result<(), String> {
    if name.is_empty() || name.len() > NAME_LIMIT {
        return Err(format!(
            "--name {name:?} must have 1 to {NAME_LIMIT} characters"
        ));
    }
    if let Some(c) = name
        .chars()
        .find(|c| !(c.is_ascii_alphanumeric() || matches!(c, '_' | '-' | '.')))
    {
        return Err(format!(
            "--name {name:?} contains {c:?}; use letters, digits, '_', '-' and '.'"
        ));
    }
    Ok(())
}

/// The service and node names of one instance.
#[derive(Clone, Debug, PartialEq, Eq)]
pub struct Names {
    /// The instance name (`--name`).
    pub name: String,
}

impl Names {
    /// Names of instance `name` (checked with [`check_name`]).
    pub fn new(name: &str) -> std::result::Result<Names, String> {
        check_name(name)?;
        Ok(Names {
            name: name.to_string(),
        })
    }

    fn service(&self, what: &str) -> Result<ServiceName> {
        ServiceName::new(&format!("hfguide/{}/{what}", self.name))
            .map_err(|e| err("service name", e))
    }

    /// `hfguide/NAME/field`.
    pub fn field(&self) -> Result<ServiceName> {
        self.service("field")
    }

    /// `hfguide/NAME/status`.
    pub fn status(&self) -> Result<ServiceName> {
        self.service("status")
    }

    /// `hfguide/NAME/goal`.
    pub fn goal(&self) -> Result<ServiceName> {
        self.service("goal")
    }

    /// `hfguide/NAME/telemetry`.
    pub fn telemetry(&self) -> Result<ServiceName> {
        self.service("telemetry")
    }

    /// Node name of a role (`serve`, `haptic`, `telemetry` — the haptic process's telemetry
    /// thread —, `haptic-reader` — its field reader —, `capi` — a C API client's reader —,
    /// `monitor`, `replan`): `hfguide-ROLE-NAME`.
    pub fn node_name(&self, role: &str) -> String {
        format!("hfguide-{role}-{}", self.name)
    }
}

/// What a field sample carries besides the block: the user header of the field service.
#[repr(C)]
#[derive(Debug, Clone, Copy, ZeroCopySend)]
#[type_name("hfguide::ipc::FieldMeta/2")]
pub struct FieldMeta {
    /// [`MAGIC`].
    pub magic: u64,
    /// Random id of the publishing serve process (generations restart with a new one).
    pub serve_id: u64,
    /// Generation: 1 for the first plan, +1 per successful replan.
    pub generation: u64,
    /// [`scene_hash`] of the scene planned.
    pub scene_hash: u64,
    /// Bytes of the field block at the start of the payload.
    pub field_bytes: u64,
    /// [`block_checksum`] of those bytes.
    pub checksum: u64,
    /// When the sample was sent (Unix ns).
    pub published_unix_ns: u64,
    /// Seconds the plan of this generation took.
    pub plan_seconds: f64,
    /// C-space dimension.
    pub dimension: u32,
    /// Scene kind: [`KIND_CSPACE`], [`KIND_RIGID`], [`KIND_ROBOT`].
    pub kind: u32,
    /// Cells of the field.
    pub cells: u32,
    /// Always [`STATE_READY`] (a published field is complete).
    pub status: u32,
    /// Goal of this generation (first `dimension` entries).
    pub goal: [f64; MAX_DIM],
    /// Start of the scene.
    pub start: [f64; MAX_DIM],
}

impl Default for FieldMeta {
    fn default() -> Self {
        FieldMeta {
            magic: MAGIC,
            serve_id: 0,
            generation: 0,
            scene_hash: 0,
            field_bytes: 0,
            checksum: 0,
            published_unix_ns: 0,
            plan_seconds: 0.0,
            dimension: 0,
            kind: 0,
            cells: 0,
            status: STATE_READY,
            goal: [0.0; MAX_DIM],
            start: [0.0; MAX_DIM],
        }
    }
}

/// Scene kind `cspace`.
pub const KIND_CSPACE: u32 = 0;
/// Scene kind `rigid`.
pub const KIND_RIGID: u32 = 1;
/// Scene kind `robot`.
pub const KIND_ROBOT: u32 = 2;

/// The kind code of a scene.
pub fn kind_code(scene: &crate::scene::Scene) -> u32 {
    match scene.kind() {
        "rigid" => KIND_RIGID,
        "robot" => KIND_ROBOT,
        _ => KIND_CSPACE,
    }
}

/// Planner state: planning.
pub const STATE_PLANNING: u32 = 0;
/// Planner state: a field is published and current.
pub const STATE_READY: u32 = 1;
/// Planner state: planning failed and there is no field.
pub const STATE_FAILED: u32 = 2;
/// Planner state: the planner is shutting down.
pub const STATE_STOPPED: u32 = 3;

/// Name of a planner state.
pub fn state_name(state: u32) -> &'static str {
    match state {
        STATE_PLANNING => "planning",
        STATE_READY => "ready",
        STATE_FAILED => "failed",
        STATE_STOPPED => "stopped",
        _ => "unknown",
    }
}

/// Result of the last goal request: none yet.
pub const RESULT_NONE: u32 = 0;
/// Result of the last goal request: a new generation.
pub const RESULT_OK: u32 = 1;
/// Result of the last goal request: failed, the current field stays.
pub const RESULT_FAILED: u32 = 2;

/// Milliseconds between two of serve's status samples (its heartbeat).
pub const HEARTBEAT_MS: u64 = 50;

/// The planner's status (published by serve every [`HEARTBEAT_MS`]: also its heartbeat).
#[repr(C)]
#[derive(Debug, Clone, Copy, ZeroCopySend)]
#[type_name("hfguide::ipc::Status/1")]
pub struct Status {
    /// [`MAGIC`].
    pub magic: u64,
    /// Serve process id (random).
    pub serve_id: u64,
    /// Current generation (0: none yet).
    pub generation: u64,
    /// Scene hash.
    pub scene_hash: u64,
    /// Heartbeat counter.
    pub heartbeat: u64,
    /// When sent (Unix ns).
    pub unix_ns: u64,
    /// Id of the last goal request answered.
    pub last_request: u64,
    /// Seconds the current generation's plan took.
    pub plan_seconds: f64,
    /// [`STATE_PLANNING`], [`STATE_READY`], [`STATE_FAILED`], [`STATE_STOPPED`].
    pub state: u32,
    /// [`RESULT_NONE`], [`RESULT_OK`], [`RESULT_FAILED`] of the last request.
    pub last_result: u32,
    /// Dimension.
    pub dimension: u32,
    /// Cells of the current field.
    pub cells: u32,
    /// Process id of serve.
    pub pid: u32,
    /// Padding.
    pub _pad: u32,
    /// Goal of the current generation (or being planned while planning).
    pub goal: [f64; MAX_DIM],
    /// Why the last plan failed (empty if it did not).
    pub reason: [u8; REASON_BYTES],
    /// Scene name.
    pub scene: [u8; SCENE_NAME_BYTES],
}

impl Default for Status {
    fn default() -> Self {
        Status {
            magic: MAGIC,
            serve_id: 0,
            generation: 0,
            scene_hash: 0,
            heartbeat: 0,
            unix_ns: 0,
            last_request: 0,
            plan_seconds: 0.0,
            state: STATE_PLANNING,
            last_result: RESULT_NONE,
            dimension: 0,
            cells: 0,
            pid: 0,
            _pad: 0,
            goal: [0.0; MAX_DIM],
            reason: [0; REASON_BYTES],
            scene: [0; SCENE_NAME_BYTES],
        }
    }
}

/// A goal change (replan client → serve).
#[repr(C)]
#[derive(Debug, Clone, Copy, Default, ZeroCopySend)]
#[type_name("hfguide::ipc::GoalRequest/1")]
pub struct GoalRequest {
    /// Chosen by the client (echoed in the reply and the status).
    pub request_id: u64,
    /// Coordinates given.
    pub dimension: u32,
    /// Padding.
    pub _pad: u32,
    /// The goal, unit-cube coordinates.
    pub goal: [f64; MAX_DIM],
}

impl GoalRequest {
    /// A request for `goal`.
    pub fn new(request_id: u64, goal: &[f64]) -> GoalRequest {
        GoalRequest {
            request_id,
            dimension: goal.len().min(MAX_DIM) as u32,
            _pad: 0,
            goal: fill(goal),
        }
    }
}

/// Reply code: the new generation is published.
pub const REPLY_OK: u32 = 0;
/// Reply code: planning failed (unreachable, budget); the current field stays.
pub const REPLY_FAILED: u32 = 1;
/// Reply code: the goal is invalid (dimension, outside the cube, in collision).
pub const REPLY_INVALID: u32 = 2;
/// Reply code: refused at once, [`GOAL_QUEUE_LIMIT`] requests are already waiting.
pub const REPLY_BUSY: u32 = 3;
/// Goal requests serve keeps waiting at once (the one being planned included).
pub const GOAL_QUEUE_LIMIT: usize = 4;

/// The answer to a [`GoalRequest`].
#[repr(C)]
#[derive(Debug, Clone, Copy, ZeroCopySend)]
#[type_name("hfguide::ipc::GoalReply/1")]
pub struct GoalReply {
    /// The request's id.
    pub request_id: u64,
    /// Serve process id.
    pub serve_id: u64,
    /// The generation now current (new on success, unchanged on failure).
    pub generation: u64,
    /// Seconds the replan took.
    pub plan_seconds: f64,
    /// When the new field was sent (Unix ns; 0 on failure).
    pub published_unix_ns: u64,
    /// [`REPLY_OK`], [`REPLY_FAILED`], [`REPLY_INVALID`].
    pub code: u32,
    /// Cells of the field now current.
    pub cells: u32,
    /// Why it failed.
    pub reason: [u8; REASON_BYTES],
}

impl Default for GoalReply {
    fn default() -> Self {
        GoalReply {
            request_id: 0,
            serve_id: 0,
            generation: 0,
            plan_seconds: 0.0,
            published_unix_ns: 0,
            code: REPLY_FAILED,
            cells: 0,
            reason: [0; REASON_BYTES],
        }
    }
}

/// Haptic field state: no field yet.
pub const FIELD_NONE: u32 = 0;
/// Haptic field state: guiding on a live planner's field.
pub const FIELD_LIVE: u32 = 1;
/// Haptic field state: the planner is gone past the timeout; guidance fades / has faded.
pub const FIELD_STALE: u32 = 2;

/// Name of a haptic field state.
pub fn field_state_name(state: u32) -> &'static str {
    match state {
        FIELD_NONE => "none",
        FIELD_LIVE => "live",
        FIELD_STALE => "stale",
        _ => "unknown",
    }
}

/// What the haptic loop publishes every tick.
#[repr(C)]
#[derive(Debug, Clone, Copy, Default, ZeroCopySend)]
#[type_name("hfguide::ipc::Telemetry/2")]
pub struct Telemetry {
    /// [`MAGIC`].
    pub magic: u64,
    /// Serve id of the field in use (0: none).
    pub serve_id: u64,
    /// Generation in use (0: none).
    pub generation: u64,
    /// Tick number.
    pub tick: u64,
    /// When sent (Unix ns).
    pub unix_ns: u64,
    /// Ticks later than the late threshold so far.
    pub late_ticks: u64,
    /// Field samples refused (another scene, checksum, layout or contents).
    pub refused: u64,
    /// Generation number of the last refused sample (0: none).
    pub refused_generation: u64,
    /// Lateness percentiles so far (ns), updated once a second.
    pub lateness_p50_ns: u64,
    /// 99th percentile.
    pub lateness_p99_ns: u64,
    /// Largest lateness so far (ns).
    pub lateness_max_ns: u64,
    /// Ticks per second over the last second.
    pub tick_rate_hz: f64,
    /// Fade factor applied to guidance (1: full, 0: faded out).
    pub gain: f64,
    /// |force| of the rendered wrench (N).
    pub force_norm: f64,
    /// The wrench sent to the device (N, N·m).
    pub wrench: [f64; 6],
    /// HIP position (unit cube).
    pub position: [f64; MAX_DIM],
    /// HIP velocity (units per second).
    pub velocity: [f64; MAX_DIM],
    /// Dimension of the field in use.
    pub dimension: u32,
    /// [`FIELD_NONE`], [`FIELD_LIVE`], [`FIELD_STALE`].
    pub field_state: u32,
    /// Cell of the HIP.
    pub cell: u32,
    /// Active guidance bits.
    pub active: u32,
    /// Haptic process id.
    pub pid: u32,
    /// Padding.
    pub _pad: u32,
}

/// A node for a role of an instance; dead nodes are cleaned up first. It handles SIGINT and
/// SIGTERM (see `Node::wait`).
pub fn node(names: &Names, role: &str) -> Result<Node<Svc>> {
    make_node(names, role, true)
}

/// A node that installs no signal handler: for helper threads, and inside other people's
/// processes (the C API), whose signals are theirs.
pub fn node_without_signals(names: &Names, role: &str) -> Result<Node<Svc>> {
    make_node(names, role, false)
}

fn make_node(names: &Names, role: &str, signals: bool) -> Result<Node<Svc>> {
    use iceoryx2::prelude::SignalHandlingMode;
    quiet_logs();
    let name = NodeName::new(&names.node_name(role)).map_err(|e| err("node name", e))?;
    let node = NodeBuilder::new()
        .name(&name)
        .signal_handling_mode(if signals {
            SignalHandlingMode::HandleTerminationRequests
        } else {
            SignalHandlingMode::Disabled
        })
        .create::<Svc>()
        .map_err(|e| err("cannot create an iceoryx2 node", e))?;
    node.try_cleanup_dead_nodes();
    Ok(node)
}

/// Removes the resources of dead nodes now: (cleaned, failed).
pub fn cleanup_dead_nodes(node: &Node<Svc>) -> (u64, u64) {
    let s = node.try_cleanup_dead_nodes();
    (s.cleanups, s.failed_cleanups)
}

/// One node as [`list_nodes`] reports it.
#[derive(Clone, Debug, PartialEq, Eq)]
pub struct NodeInfo {
    /// Node name (`hfguide-ROLE-NAME`).
    pub name: String,
    /// Whether its process is alive.
    pub alive: bool,
}

/// The nodes whose name ends with `-NAME` of instance `names` (alive and dead).
pub fn list_nodes(names: &Names) -> Result<Vec<NodeInfo>> {
    quiet_logs();
    let suffix = format!("-{}", names.name);
    let mut out = Vec::new();
    Node::<Svc>::list(Config::global_config(), |state| {
        let (details, alive) = match &state {
            NodeState::Alive(v) => (v.details().clone(), true),
            NodeState::Dead(v) => (v.details().clone(), false),
            _ => (None, false),
        };
        if let Some(d) = details {
            let n = d.name().as_str().to_string();
            if n.starts_with("hfguide-") && n.ends_with(&suffix) {
                out.push(NodeInfo { name: n, alive });
            }
        }
        CallbackProgression::Continue
    })
    .map_err(|e| err("cannot list iceoryx2 nodes", e))?;
    Ok(out)
}

/// The field service (opened or created with the same settings by every process).
pub fn field_service(
    node: &Node<Svc>,
    names: &Names,
) -> Result<PubSubFactory<Svc, [u64], FieldMeta>> {
    node.service_builder(&names.field()?)
        .publish_subscribe::<[u64]>()
        .user_header::<FieldMeta>()
        .history_size(FIELD_HISTORY)
        .subscriber_max_buffer_size(1)
        .subscriber_max_borrowed_samples(FIELD_MAX_BORROWED)
        .max_publishers(1)
        .max_subscribers(FIELD_MAX_SUBSCRIBERS)
        .enable_safe_overflow(true)
        .open_or_create()
        .map_err(|e| err("cannot open the field service", e))
}

/// The status service.
pub fn status_service(node: &Node<Svc>, names: &Names) -> Result<PubSubFactory<Svc, Status, ()>> {
    node.service_builder(&names.status()?)
        .publish_subscribe::<Status>()
        .history_size(1)
        .subscriber_max_buffer_size(1)
        .subscriber_max_borrowed_samples(1)
        .max_publishers(1)
        .max_subscribers(16)
        .enable_safe_overflow(true)
        .open_or_create()
        .map_err(|e| err("cannot open the status service", e))
}

/// The telemetry service.
pub fn telemetry_service(
    node: &Node<Svc>,
    names: &Names,
) -> Result<PubSubFactory<Svc, Telemetry, ()>> {
    node.service_builder(&names.telemetry()?)
        .publish_subscribe::<Telemetry>()
        .history_size(1)
        .subscriber_max_buffer_size(1)
        .subscriber_max_borrowed_samples(1)
        .max_publishers(1)
        .max_subscribers(16)
        .enable_safe_overflow(true)
        .open_or_create()
        .map_err(|e| err("cannot open the telemetry service", e))
}

/// The status and the telemetry subscribers of [`watch`].
pub type Watchers = (Subscriber<Svc, Status, ()>, Subscriber<Svc, Telemetry, ()>);

/// Subscribers to the status and telemetry services: what a client (`monitor`,
/// `replan --name`) watches.
pub fn watch(node: &Node<Svc>, names: &Names) -> Result<Watchers> {
    let status = status_service(node, names)?
        .subscriber_builder()
        .create()
        .map_err(|e| err("cannot subscribe to the status", e))?;
    let telemetry = telemetry_service(node, names)?
        .subscriber_builder()
        .create()
        .map_err(|e| err("cannot subscribe to telemetry", e))?;
    Ok((status, telemetry))
}

/// The goal service.
pub fn goal_service(
    node: &Node<Svc>,
    names: &Names,
) -> Result<ReqResFactory<Svc, GoalRequest, (), GoalReply, ()>> {
    node.service_builder(&names.goal()?)
        .request_response::<GoalRequest, GoalReply>()
        .max_servers(1)
        .max_clients(8)
        .max_active_requests_per_client(1)
        .max_response_buffer_size(1)
        .open_or_create()
        .map_err(|e| err("cannot open the goal service", e))
}

/// The haptic loop's telemetry publisher, on a thread of its own so that the loop allocates
/// nothing: [`TelemetryPort::push`] copies the tick's [`Telemetry`] into a preallocated
/// single-producer single-consumer ring (`rtrb`, wait-free), and the thread publishes every
/// entry on the telemetry service, each tick's sample as one sample, within about half a
/// millisecond.
///
/// Why a thread: every iceoryx2 0.10 publisher loan (`send_copy`, `loan_uninit`, `loan`)
/// makes one 48-byte heap allocation — `SampleMutUninit::new` (iceoryx2
/// `src/sample_mut_uninit.rs:327`) calls `ChunkMutSharedState::new`
/// (`src/port/details/chunk_mut_shared_state.rs:102`), which puts the loan's state into a
/// fresh `Rc` (`ipc::Service`'s `ArcThreadSafetyPolicy` is `SingleThreaded`, iceoryx2-cal
/// `src/arc_sync_policy/single_threaded.rs:69`). iceoryx2's ports of this service are not
/// `Send`, so the thread makes its own node (`hfguide-telemetry-NAME`) and publisher.
pub struct TelemetryPort {
    producer: rtrb::Producer<Telemetry>,
    stop: std::sync::Arc<std::sync::atomic::AtomicBool>,
    thread: Option<std::thread::JoinHandle<()>>,
    dropped: u64,
}

/// Ticks of telemetry the ring holds (one second at 1 kHz).
pub const TELEMETRY_RING: usize = 1024;

impl TelemetryPort {
    /// Starts the publishing thread, kept off `avoid_cpu` (the loop's CPU) when given.
    /// Fails, with iceoryx2's reason, when the node or the publisher cannot be made (the
    /// service allows one publisher: another haptic process of this instance).
    pub fn start(names: &Names, avoid_cpu: Option<usize>) -> Result<TelemetryPort> {
        use std::sync::atomic::{AtomicBool, Ordering};
        let (producer, mut consumer) = rtrb::RingBuffer::<Telemetry>::new(TELEMETRY_RING);
        let stop = std::sync::Arc::new(AtomicBool::new(false));
        let (ready_tx, ready_rx) = std::sync::mpsc::channel::<Result<()>>();
        let names = names.clone();
        let stopping = std::sync::Arc::clone(&stop);
        let thread = std::thread::Builder::new()
            .name("telemetry".into())
            .spawn(move || {
                if let Some(cpu) = avoid_cpu {
                    // Best effort: where it is refused the thread shares the loop's CPU.
                    let _ = rt::avoid_cpu(cpu);
                }
                let made = node(&names, "telemetry").and_then(|node| {
                    let publisher = telemetry_service(&node, &names)?
                        .publisher_builder()
                        .create()
                        .map_err(|e| err("cannot create the telemetry publisher", e))?;
                    Ok((node, publisher))
                });
                let (_node, publisher) = match made {
                    Ok(made) => {
                        let _ = ready_tx.send(Ok(()));
                        made
                    }
                    Err(e) => {
                        let _ = ready_tx.send(Err(e));
                        return;
                    }
                };
                loop {
                    // Read the flag first: what was pushed before it was set is drained below.
                    let stopping = stopping.load(Ordering::Acquire);
                    while let Ok(t) = consumer.pop() {
                        let _ = publisher.send_copy(t);
                    }
                    if stopping || consumer.is_abandoned() {
                        break;
                    }
                    std::thread::sleep(std::time::Duration::from_micros(500));
                }
            })
            .map_err(|e| IpcError(format!("cannot start the telemetry thread: {e}")))?;
        let thread = when_ready(thread, &ready_rx, "telemetry")?;
        Ok(TelemetryPort {
            producer,
            stop,
            thread: Some(thread),
            dropped: 0,
        })
    }

    /// Queues one tick's telemetry: wait-free and without allocating. `false` when the ring
    /// is full (the publishing thread is more than [`TELEMETRY_RING`] ticks behind) and the
    /// sample is dropped; [`Self::dropped`] counts those.
    pub fn push(&mut self, telemetry: &Telemetry) -> bool {
        let queued = self.producer.push(*telemetry).is_ok();
        self.dropped += u64::from(!queued);
        queued
    }

    /// Samples dropped because the ring was full.
    pub fn dropped(&self) -> u64 {
        self.dropped
    }
}

impl Drop for TelemetryPort {
    /// Publishes what is still queued, then stops the thread.
    fn drop(&mut self) {
        self.stop.store(true, std::sync::atomic::Ordering::Release);
        if let Some(thread) = self.thread.take() {
            let _ = thread.join();
        }
    }
}

/// What [`newest`] receives from: subscribers of fixed-size payloads and of the field's
/// `[u64]` slices alike.
pub trait Receive {
    /// The sample type.
    type Sample;
    /// One sample, or `None` when there is none (or receiving failed).
    fn next_sample(&self) -> Option<Self::Sample>;
}

impl<P: std::fmt::Debug + ZeroCopySend, H: std::fmt::Debug + ZeroCopySend> Receive
    for Subscriber<Svc, P, H>
{
    type Sample = Sample<Svc, P, H>;
    fn next_sample(&self) -> Option<Self::Sample> {
        self.receive().ok().flatten()
    }
}

impl<P: std::fmt::Debug + ZeroCopySend, H: std::fmt::Debug + ZeroCopySend> Receive
    for Subscriber<Svc, [P], H>
{
    type Sample = Sample<Svc, [P], H>;
    fn next_sample(&self) -> Option<Self::Sample> {
        self.receive().ok().flatten()
    }
}

/// The newest sample of a subscriber (drains older ones), or `None`.
pub fn newest<S: Receive>(sub: &S) -> Option<S::Sample> {
    let mut last = None;
    while let Some(s) = sub.next_sample() {
        last = Some(s);
    }
    last
}

/// The bytes of a field sample's payload, in place (no copy): the first
/// `meta.field_bytes` bytes of the `[u64]` slice.
pub fn payload_bytes(sample: &Sample<Svc, [u64], FieldMeta>) -> &[u8] {
    let words = sample.payload();
    let all = std::mem::size_of_val(words);
    let n = (sample.user_header().field_bytes as usize).min(all);
    // SAFETY: the slice of u64 covers `all` initialised bytes that live as long as the
    // sample; u8 has no alignment or validity requirement.
    unsafe { std::slice::from_raw_parts(words.as_ptr() as *const u8, n) }
}

/// Views a field sample in place.
pub fn view(
    sample: &Sample<Svc, [u64], FieldMeta>,
) -> std::result::Result<FieldView<'_>, FieldError> {
    FieldView::from_bytes(payload_bytes(sample))
}

/// The field publisher of a serve process.
///
/// Its data segment holds [`FIELD_SLOTS`] sample slots (one per sample that may be in use at
/// once: the newest one, subscriber borrows, the loan); iceoryx2 maps it fresh when
/// the field outgrows the last one. Writing a fresh slot costs a page fault and a zeroed page
/// per 4 KiB (17 ms for a 50 MB field), so [`FieldPublisher::prepare`] faults in the whole
/// segment once, when it is new, before the publication is timed.
pub struct FieldPublisher {
    publisher: Publisher<Svc, [u64], FieldMeta>,
    /// The data-segment mapping already faulted in: `[start, end)`.
    touched: std::cell::Cell<(usize, usize)>,
    /// (bytes, seconds) of the last fault-in.
    last_prefault: std::cell::Cell<Option<(usize, f64)>>,
    /// Whether new segments are faulted in (on by default; off only to measure the cost).
    prefault: std::cell::Cell<bool>,
}

impl FieldPublisher {
    /// A publisher on `service` sized for `initial_bytes` (grows by powers of two).
    pub fn new(
        service: &PubSubFactory<Svc, [u64], FieldMeta>,
        initial_bytes: usize,
    ) -> Result<FieldPublisher> {
        let publisher = service
            .publisher_builder()
            .initial_max_slice_len(initial_bytes.div_ceil(8).max(1))
            .allocation_strategy(AllocationStrategy::PowerOfTwo)
            .max_loaned_samples(FIELD_MAX_LOANS)
            .override_sample_preallocation(|worst_case| FIELD_SLOTS.min(worst_case))
            .create()
            .map_err(|e| {
                IpcError(format!(
                    "cannot publish the field (is another `hfguide serve` with this --name \
                     running?): {e:?}"
                ))
            })?;
        Ok(FieldPublisher {
            publisher,
            touched: std::cell::Cell::new((0, 0)),
            last_prefault: std::cell::Cell::new(None),
            prefault: std::cell::Cell::new(true),
        })
    }

    /// Makes sure the data segment that a field of `bytes` bytes goes to is faulted in: a
    /// loan of that size (which makes iceoryx2 allocate a larger segment if needed), then,
    /// if the segment is new, every page of it is faulted in for writing without changing
    /// it ([`rt::populate_write`]: all sample slots at once). Returns the bytes faulted in
    /// (0 when the segment was already) and the seconds it took.
    pub fn prepare(&self, bytes: usize) -> Result<(usize, f64)> {
        let sample = self
            .publisher
            .loan_slice_uninit(bytes.div_ceil(8).max(1))
            .map_err(|e| err("cannot loan a field sample", e))?;
        let addr = sample.payload().as_ptr() as usize;
        drop(sample);
        self.touch(addr)
    }

    /// Turns the fault-in of new segments off (or back on): off, the first publication
    /// into each fresh sample slot pays its page faults (for benchmarks).
    pub fn set_prefault(&self, on: bool) {
        self.prefault.set(on);
    }

    fn touch(&self, addr: usize) -> Result<(usize, f64)> {
        let (lo, hi) = self.touched.get();
        if !self.prefault.get() || (lo..hi).contains(&addr) {
            return Ok((0, 0.0));
        }
        let t = std::time::Instant::now();
        let (start, end, writable) = rt::mapping_range(addr)
            .ok_or_else(|| IpcError(format!("no mapping contains the sample at {addr:#x}")))?;
        if !writable {
            return Err(IpcError(format!(
                "the sample mapping {start:#x}-{end:#x} is not writable"
            )));
        }
        // SAFETY: `[start, end)` is the writable mapping of this process that holds the
        // sample, as /proc/self/maps reports it just now.
        let n = unsafe { rt::populate_write(start, end) }.map_err(IpcError)?;
        self.touched.set((start, end));
        let out = (n, t.elapsed().as_secs_f64());
        self.last_prefault.set(Some(out));
        Ok(out)
    }

    /// (bytes, seconds) of the last fault-in of a new data segment.
    pub fn last_prefault(&self) -> Option<(usize, f64)> {
        self.last_prefault.get()
    }

    /// Publishes `field` with `meta` (its `field_bytes` and `published_unix_ns` are set
    /// here): one loan, one copy of the block into shared memory, one send.
    pub fn publish(&self, field: &FieldBuf, mut meta: FieldMeta) -> Result<()> {
        let bytes = field.as_bytes();
        self.publish_bytes(bytes, &mut meta)
    }

    /// Connects new subscribers and hands them the history (the newest field): call this
    /// regularly between publications, or late subscribers see nothing until the next one.
    pub fn update_connections(&self) {
        use iceoryx2::port::update_connections::UpdateConnections;
        let _ = self.publisher.update_connections();
    }

    /// Publishes a block given as bytes (8-byte multiple or padded with zeros).
    pub fn publish_bytes(&self, bytes: &[u8], meta: &mut FieldMeta) -> Result<()> {
        let words = bytes.len().div_ceil(8);
        let mut sample = self
            .publisher
            .loan_slice_uninit(words)
            .map_err(|e| err("cannot loan a field sample", e))?;
        // A segment not prepared (a field larger than announced): fault it in now.
        self.touch(sample.payload().as_ptr() as usize)?;
        meta.magic = MAGIC;
        meta.field_bytes = bytes.len() as u64;
        meta.checksum = block_checksum(bytes);
        meta.published_unix_ns = unix_ns();
        *sample.user_header_mut() = *meta;
        let dst = sample.payload_mut();
        // SAFETY: `dst` has `words * 8 >= bytes.len()` bytes; the tail word is zeroed
        // before the copy so that every word is initialised.
        unsafe {
            let p = dst.as_mut_ptr() as *mut u8;
            if words > 0 {
                std::ptr::write_bytes(p.add((words - 1) * 8), 0, 8);
            }
            std::ptr::copy_nonoverlapping(bytes.as_ptr(), p, bytes.len());
        }
        // SAFETY: every word was written above.
        let sample = unsafe { sample.assume_init() };
        sample
            .send()
            .map_err(|e| err("cannot send the field sample", e))?;
        Ok(())
    }
}

impl FieldPublisher {
    /// Publishes `bytes` with `meta` exactly as given: no size, checksum or time is set.
    /// For testing followers against samples whose header and block disagree.
    pub fn publish_raw(&self, bytes: &[u8], meta: &FieldMeta) -> Result<()> {
        let words = bytes.len().div_ceil(8).max(1);
        let mut sample = self
            .publisher
            .loan_slice_uninit(words)
            .map_err(|e| err("cannot loan a field sample", e))?;
        self.touch(sample.payload().as_ptr() as usize)?;
        *sample.user_header_mut() = *meta;
        let dst = sample.payload_mut();
        // SAFETY: `dst` has `words * 8 >= bytes.len()` bytes; it is zeroed before the copy
        // so that every word is initialised.
        unsafe {
            let p = dst.as_mut_ptr() as *mut u8;
            std::ptr::write_bytes(p, 0, words * 8);
            std::ptr::copy_nonoverlapping(bytes.as_ptr(), p, bytes.len());
        }
        // SAFETY: every word was written above.
        let sample = unsafe { sample.assume_init() };
        sample
            .send()
            .map_err(|e| err("cannot send the field sample", e))?;
        Ok(())
    }
}

/// The checksum of a field block: four interleaved lanes over its 64-bit little-endian
/// words (the tail zero-padded), each step `lane = rotl(lane + w · P2, 31) · P1` (the
/// xxHash64 round), the lanes and the length folded the same way. Each step is a bijection
/// of the lane for a fixed word and of the word for a fixed lane, so a change of any single
/// word always changes the sum; at 8 bytes per step it runs at memory speed (a 134 MB
/// 10^6-cell field in some 20 ms).
pub fn block_checksum(bytes: &[u8]) -> u64 {
    const P1: u64 = 0x9E37_79B1_85EB_CA87;
    const P2: u64 = 0xC2B2_AE3D_27D4_EB4F;
    #[inline(always)]
    fn round(lane: u64, w: u64) -> u64 {
        lane.wrapping_add(w.wrapping_mul(P2))
            .rotate_left(31)
            .wrapping_mul(P1)
    }
    let mut lanes = [P1, P2, !P1, !P2];
    let mut chunks = bytes.chunks_exact(32);
    for c in &mut chunks {
        for (k, lane) in lanes.iter_mut().enumerate() {
            let mut w = [0u8; 8];
            w.copy_from_slice(&c[8 * k..8 * k + 8]);
            *lane = round(*lane, u64::from_le_bytes(w));
        }
    }
    for (k, w) in chunks.remainder().chunks(8).enumerate() {
        let mut word = [0u8; 8];
        word[..w.len()].copy_from_slice(w);
        lanes[k] = round(lanes[k], u64::from_le_bytes(word));
    }
    lanes
        .iter()
        .fold(bytes.len() as u64, |h, &lane| round(h, lane))
}

/// The shared-memory mapping (from `/proc/self/maps`) that contains `ptr`: its path, or
/// `None` if the address is not in a file-backed shared mapping (e.g. the heap).
pub fn shared_mapping_of(ptr: *const u8) -> Option<String> {
    let maps = std::fs::read_to_string("/proc/self/maps").ok()?;
    let a = ptr as usize;
    for line in maps.lines() {
        let mut it = line.split_whitespace();
        let range = it.next()?;
        let perms = it.next().unwrap_or("");
        let path = it.nth(3).unwrap_or("");
        let (lo, hi) = range.split_once('-')?;
        let (lo, hi) = (
            usize::from_str_radix(lo, 16).ok()?,
            usize::from_str_radix(hi, 16).ok()?,
        );
        if (lo..hi).contains(&a) {
            return (perms.contains('s') && path.starts_with('/')).then(|| path.to_string());
        }
    }
    None
}

/// 64-bit FNV-1a.
pub fn fnv1a(bytes: &[u8]) -> u64 {
    let mut h: u64 = 0xcbf2_9ce4_8422_2325;
    for &b in bytes {
        h ^= b as u64;
        h = h.wrapping_mul(0x0100_0000_01b3);
    }
    h
}

/// The scene hash: FNV-1a of the scene file's TOML in canonical form (keys sorted,
/// formatting and comments ignored), so that the same scene gives the same hash in every
/// process. Files the scene refers to (meshes, URDF) are not included.
pub fn scene_hash(path: &std::path::Path) -> std::result::Result<u64, String> {
    let text = std::fs::read_to_string(path)
        .map_err(|e| format!("cannot read {}: {e}", path.display()))?;
    let value: toml::Value =
        toml::from_str(&text).map_err(|e| format!("{}: {e}", path.display()))?;
    let canonical = canonical_json(&serde_json::to_value(&value).unwrap_or_default());
    Ok(fnv1a(canonical.as_bytes()))
}

fn canonical_json(v: &serde_json::Value) -> String {
    match v {
        serde_json::Value::Object(m) => {
            let mut keys: Vec<&String> = m.keys().collect();
            keys.sort();
            let parts: Vec<String> = keys
                .iter()
                .map(|k| format!("{:?}:{}", k, canonical_json(&m[*k])))
                .collect();
            format!("{{{}}}", parts.join(","))
        }
        serde_json::Value::Array(a) => {
            let parts: Vec<String> = a.iter().map(canonical_json).collect();
            format!("[{}]", parts.join(","))
        }
        other => other.to_string(),
    }
}

/// A random id for a serve process (pid, time, address entropy).
pub fn random_id() -> u64 {
    let x = unix_ns() ^ ((std::process::id() as u64) << 40);
    let local = 0u8;
    let mut s = crate::rng::SplitMix(x ^ (&local as *const u8 as u64));
    s.next_u64().max(1)
}

/// Builds the [`FieldMeta`] of a field.
pub fn field_meta(
    serve_id: u64,
    generation: u64,
    scene_hash: u64,
    kind: u32,
    field: &FieldView,
    plan_seconds: f64,
) -> FieldMeta {
    FieldMeta {
        magic: MAGIC,
        serve_id,
        generation,
        scene_hash,
        field_bytes: field.as_bytes().len() as u64,
        checksum: 0,
        published_unix_ns: 0,
        plan_seconds,
        dimension: field.dimension() as u32,
        kind,
        cells: field.len() as u32,
        status: STATE_READY,
        goal: fill(field.goal()),
        start: fill(field.start()),
    }
}

/// Fixed text of a reason, for the wire.
pub fn reason(text: &str) -> [u8; REASON_BYTES] {
    put_text::<REASON_BYTES>(text)
}

/// Fills a fixed-size vector.
pub fn vector(v: &[f64]) -> [f64; MAX_DIM] {
    fill(v)
}
/// Waits until a worker thread that opens its own iceoryx2 ports says it is ready; on its
/// error (or when it stopped without a word) joins it and returns the error.
pub(crate) fn when_ready(
    thread: std::thread::JoinHandle<()>,
    ready: &std::sync::mpsc::Receiver<Result<()>>,
    what: &str,
) -> Result<std::thread::JoinHandle<()>> {
    match ready.recv() {
        Ok(Ok(())) => Ok(thread),
        Ok(Err(e)) => {
            let _ = thread.join();
            Err(e)
        }
        Err(_) => {
            let _ = thread.join();
            Err(IpcError(format!(
                "the {what} thread stopped before it was ready"
            )))
        }
    }
}
