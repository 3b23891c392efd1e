//! The validated follower of a planner instance: what `hfguide haptic` and the C API
//! (`capi/`) use to hold the newest field.
//!
//! A reader thread of its own (with its own iceoryx2 node: the ports of [`Svc`] are not
//! `Send`) receives every new field sample, checks it fully off the tick path — the
//! sample's header, the block's checksum, the O(1) layout checks of
//! [`FieldView::from_bytes`], the user header against the view, and the O(n) contents with
//! [`FieldView::validate`] — and only then offers it to the loop. The loop takes an offered
//! generation with [`Follower::update`], which swaps two pointers: wait-free, without a lock
//! or an allocation, in well under a microsecond whatever the field's size. A refused
//! sample never reaches the loop: the previous field stays in use, the refusal is counted
//! ([`Follower::refused`]), its message is kept ([`Follower::last_refusal`]) and, when the
//! follower was started with a log prefix, printed on stderr.
//!
//! The same thread reads the planner's status (its heartbeat): [`Follower::planner_alive`]
//! says whether the planner was heard from within a timeout, and [`Fade`] turns that into
//! the smooth gain that guidance is scaled with. Only the heartbeat of the planner whose
//! field was accepted last counts: another planner under the same name (a restart, or one
//! of another scene whose fields are refused) says nothing about the field in use, until a
//! field of its own is accepted.
//!
//! A panic in the reader thread (a bug) must not free the field the loop reads: the thread
//! then leaks everything it holds, and [`Follower::planner_alive`] turns false for good, so
//! that guidance fades out on the last field.
//!
//! # Hand-over
//!
//! Every sample the thread holds is boxed in a [`Generation`] that only the thread creates
//! and frees. Two atomic pointers carry them: `offer` (thread → loop: the newest validated
//! generation not yet taken) and `retired` (loop → thread: the generation the loop stopped
//! using). The loop takes an offer only when `retired` is empty, so that it never has to
//! wait; the thread empties `retired` (dropping the sample) every millisecond. At most
//! [`FIELD_MAX_BORROWED`] samples are held: the one in use and one offered or being
//! checked; when a newer sample arrives while an offer is still untaken, the untaken offer
//! is withdrawn first.

use std::io::Write;
use std::sync::atomic::{AtomicBool, AtomicPtr, AtomicU32, AtomicU64, Ordering};
use std::sync::{Arc, Mutex};
use std::time::Duration;

use iceoryx2::prelude::*;
use iceoryx2::sample::Sample;

use super::{
    block_checksum, field_service, node_without_signals, payload_bytes, status_service, FieldMeta,
    IpcError, Names, Result, Svc, FIELD_MAX_BORROWED, FIELD_MAX_SUBSCRIBERS, KIND_ROBOT, MAGIC,
    STATE_READY, STATE_STOPPED,
};
use crate::field::FieldView;

/// How often the reader thread looks for new samples.
pub const POLL: Duration = Duration::from_millis(1);

/// What a follower accepts besides a well-formed field.
#[derive(Clone, Debug, Default)]
pub struct Accept {
    /// Scene hash the field must have (`--scene`), if any.
    pub scene_hash: Option<u64>,
    /// C-space dimension the field must have (the scene's), if any.
    pub dimension: Option<usize>,
    /// How the scene is named in messages (e.g. `--scene scenes/x.toml`).
    pub scene_label: String,
}

/// A field generation that passed every check, read in place from its shared sample.
pub struct Generation {
    meta: FieldMeta,
    /// The view over the sample's payload. `'static` stands for "as long as the reader
    /// thread holds the sample", which is at least as long as the loop uses this generation
    /// (see the module docs); it is never handed out beyond a borrow of the follower.
    view: FieldView<'static>,
}

impl Generation {
    /// The sample's user header.
    pub fn meta(&self) -> &FieldMeta {
        &self.meta
    }

    /// The field, in place in shared memory.
    pub fn view(&self) -> &FieldView<'_> {
        &self.view
    }
}

/// What the reader thread and the loop share.
struct Shared {
    offer: AtomicPtr<Generation>,
    retired: AtomicPtr<Generation>,
    stop: AtomicBool,
    /// Unix ns of the last status sample (0: none yet) of the planner of `field_serve_id`.
    status_unix_ns: AtomicU64,
    /// Serve id of the planner whose field was accepted last (0: none yet).
    field_serve_id: AtomicU64,
    /// The reader thread stopped on a panic.
    reader_failed: AtomicBool,
    /// Planner state of the last status sample.
    status_state: AtomicU32,
    refused: AtomicU64,
    /// Generation number of the last refused sample.
    refused_generation: AtomicU64,
    last_refusal: Mutex<String>,
}

/// Follows the field of one planner instance (see the module docs).
pub struct Follower {
    shared: Arc<Shared>,
    /// The generation in use (null: none yet). Owned by the reader thread.
    current: *mut Generation,
    thread: Option<std::thread::JoinHandle<()>>,
}

// SAFETY: `current` points to a generation the reader thread keeps alive until the loop
// hands it back through `retired`; the follower can move to another thread with it, as
// long as one thread at a time uses it (it is not `Sync`).
unsafe impl Send for Follower {}

impl Follower {
    /// Starts following instance `names` with a reader thread whose node has role `role`,
    /// under the normal scheduler whatever the calling thread's policy (kept off CPU
    /// `avoid_cpu` when given). `log`: a prefix for refusals printed on
    /// stderr (`None`: silent; the messages stay available through
    /// [`Follower::last_refusal`]).
    pub fn start(
        names: &Names,
        role: &str,
        accept: Accept,
        log: Option<String>,
        avoid_cpu: Option<usize>,
    ) -> Result<Follower> {
        let shared = Arc::new(Shared {
            offer: AtomicPtr::new(std::ptr::null_mut()),
            retired: AtomicPtr::new(std::ptr::null_mut()),
            stop: AtomicBool::new(false),
            status_unix_ns: AtomicU64::new(0),
            field_serve_id: AtomicU64::new(0),
            reader_failed: AtomicBool::new(false),
            status_state: AtomicU32::new(0),
            refused: AtomicU64::new(0),
            refused_generation: AtomicU64::new(0),
            last_refusal: Mutex::new(String::new()),
        });
        let (ready_tx, ready_rx) = std::sync::mpsc::channel::<Result<()>>();
        let names = names.clone();
        let role = role.to_string();
        let thread_shared = Arc::clone(&shared);
        let thread = std::thread::Builder::new()
            .name("field-reader".into())
            .spawn(move || {
                // Off the loop's real-time priority (inherited when the loop's thread
                // starts the follower): checking a large field takes tens of milliseconds.
                let _ = super::rt::normal_scheduling();
                if let Some(cpu) = avoid_cpu {
                    // Best effort: where it is refused the thread shares the loop's CPU.
                    let _ = super::rt::avoid_cpu(cpu);
                }
                let reader = match Reader::new(&names, &role, accept, log, &thread_shared) {
                    Ok(r) => {
                        let _ = ready_tx.send(Ok(()));
                        r
                    }
                    Err(e) => {
                        let _ = ready_tx.send(Err(e));
                        return;
                    }
                };
                // On a panic the reader is not dropped: the loop may still read the
                // generation in use, whose sample it holds (see the module docs).
                let mut reader = std::mem::ManuallyDrop::new(reader);
                let ran = std::panic::catch_unwind(std::panic::AssertUnwindSafe(|| reader.run()));
                match ran {
                    // SAFETY: `run` returned, so it freed every generation it made and
                    // nothing refers to the reader any more.
                    Ok(()) => unsafe { std::mem::ManuallyDrop::drop(&mut reader) },
                    Err(_) => {
                        thread_shared.reader_failed.store(true, Ordering::Release);
                        if let Ok(mut last) = thread_shared.last_refusal.lock() {
                            *last = "the field reader thread failed (a bug); guidance fades \
                                     out on the field in use"
                                .to_string();
                        }
                    }
                }
            })
            .map_err(|e| IpcError(format!("cannot start the field reader thread: {e}")))?;
        let thread = super::when_ready(thread, &ready_rx, "field reader")?;
        Ok(Follower {
            shared,
            current: std::ptr::null_mut(),
            thread: Some(thread),
        })
    }

    /// Takes the newest validated generation if one is offered: `Some` with it when the
    /// field in use changed. Wait-free, no lock, no allocation; call it between ticks.
    pub fn update(&mut self) -> Option<&Generation> {
        // The retired slot is emptied only by the reader; once seen empty it stays empty
        // until we fill it, so the old generation always has somewhere to go.
        if !self.shared.retired.load(Ordering::Acquire).is_null() {
            return None;
        }
        let new = self
            .shared
            .offer
            .swap(std::ptr::null_mut(), Ordering::AcqRel);
        if new.is_null() {
            return None;
        }
        let old = std::mem::replace(&mut self.current, new);
        self.shared.retired.store(old, Ordering::Release);
        self.current()
    }

    /// The generation in use, if any.
    pub fn current(&self) -> Option<&Generation> {
        // SAFETY: non-null `current` was offered by the reader, which frees it only after
        // it comes back through `retired` or when the reader stops (after `self.current`
        // is cleared in `Drop`).
        unsafe { self.current.as_ref() }
    }

    /// Whether the last heartbeat of the planner whose field was accepted last is younger
    /// than `timeout_ns` at `now_unix_ns`, it did not announce that it stopped, and the
    /// reader thread runs.
    pub fn planner_alive(&self, now_unix_ns: u64, timeout_ns: u64) -> bool {
        let last = self.shared.status_unix_ns.load(Ordering::Acquire);
        let stopped = self.shared.status_state.load(Ordering::Acquire) == STATE_STOPPED;
        let failed = self.shared.reader_failed.load(Ordering::Acquire);
        last != 0 && !stopped && !failed && now_unix_ns.saturating_sub(last) < timeout_ns
    }

    /// Field samples refused so far.
    pub fn refused(&self) -> u64 {
        self.shared.refused.load(Ordering::Acquire)
    }

    /// Generation number of the last refused sample (0: none).
    pub fn last_refused_generation(&self) -> u64 {
        self.shared.refused_generation.load(Ordering::Acquire)
    }

    /// The message of the last refusal (empty if none). Takes a lock the reader holds only
    /// while it writes a message: not for the tick path.
    pub fn last_refusal(&self) -> String {
        self.shared
            .last_refusal
            .lock()
            .map(|s| s.clone())
            .unwrap_or_default()
    }
}

impl Drop for Follower {
    fn drop(&mut self) {
        // The reader frees every generation it made, the one in use included.
        self.current = std::ptr::null_mut();
        self.shared.stop.store(true, Ordering::Release);
        if let Some(t) = self.thread.take() {
            let _ = t.join();
        }
    }
}

/// The reader thread's side.
struct Reader<'s> {
    shared: &'s Shared,
    accept: Accept,
    log: Option<String>,
    _node: Node<Svc>,
    field: iceoryx2::port::subscriber::Subscriber<Svc, [u64], FieldMeta>,
    status: iceoryx2::port::subscriber::Subscriber<Svc, super::Status, ()>,
    /// The last status received, whichever planner sent it.
    last_status: Option<super::Status>,
    /// Every generation made and not yet freed, with its sample.
    held: Vec<(*mut Generation, FieldSample)>,
}

/// A received field sample (held while a generation reads it in place).
type FieldSample = Sample<Svc, [u64], FieldMeta>;

impl<'s> Reader<'s> {
    fn new(
        names: &Names,
        role: &str,
        accept: Accept,
        log: Option<String>,
        shared: &'s Shared,
    ) -> Result<Reader<'s>> {
        let node = node_without_signals(names, role)?;
        let field = field_service(&node, names)?
            .subscriber_builder()
            .create()
            .map_err(|e| {
                let e = format!("{e:?}");
                let full = if e.contains("ExceedsMaxSupportedSubscribers") {
                    format!(
                        " (an instance serves at most {FIELD_MAX_SUBSCRIBERS} followers: \
                         `hfguide haptic` and C API clients together)"
                    )
                } else {
                    String::new()
                };
                IpcError(format!("cannot subscribe to the field: {e}{full}"))
            })?;
        let status = status_service(&node, names)?
            .subscriber_builder()
            .create()
            .map_err(|e| IpcError(format!("cannot subscribe to the status: {e:?}")))?;
        Ok(Reader {
            shared,
            accept,
            log,
            _node: node,
            field,
            status,
            last_status: None,
            held: Vec::with_capacity(FIELD_MAX_BORROWED + 1),
        })
    }

    fn run(&mut self) {
        while !self.shared.stop.load(Ordering::Acquire) {
            self.collect_retired();
            if let Some(st) = super::newest(&self.status) {
                let st = *st.payload();
                let owner = self.shared.field_serve_id.load(Ordering::Acquire);
                if st.magic == MAGIC {
                    self.last_status = Some(st);
                }
                if st.magic == MAGIC && (owner == 0 || st.serve_id == owner) {
                    self.shared.status_state.store(st.state, Ordering::Release);
                    self.shared
                        .status_unix_ns
                        .store(st.unix_ns, Ordering::Release);
                }
            }
            if self.field.has_samples().unwrap_or(false) && self.room() {
                if let Ok(Some(sample)) = self.field.receive() {
                    self.consider(sample);
                }
            }
            std::thread::sleep(POLL);
        }
        // The loop no longer uses any generation: free them all.
        self.shared
            .offer
            .store(std::ptr::null_mut(), Ordering::Release);
        self.shared
            .retired
            .store(std::ptr::null_mut(), Ordering::Release);
        for (g, _) in self.held.drain(..) {
            // SAFETY: made by `Box::into_raw` in `consider`, freed only here or in `free`.
            drop(unsafe { Box::from_raw(g) });
        }
    }

    fn free(&mut self, g: *mut Generation) {
        if let Some(k) = self.held.iter().position(|(h, _)| *h == g) {
            let (g, sample) = self.held.swap_remove(k);
            // SAFETY: made by `Box::into_raw` in `consider`; the loop gave it back (or never
            // took it), so nothing refers to it any more. The view goes before the sample.
            drop(unsafe { Box::from_raw(g) });
            drop(sample);
        }
    }

    fn collect_retired(&mut self) {
        let g = self
            .shared
            .retired
            .swap(std::ptr::null_mut(), Ordering::AcqRel);
        if !g.is_null() {
            self.free(g);
        }
    }

    /// Whether another sample may be received; withdraws an untaken offer to make room.
    fn room(&mut self) -> bool {
        if self.held.len() < FIELD_MAX_BORROWED {
            return true;
        }
        let g = self
            .shared
            .offer
            .swap(std::ptr::null_mut(), Ordering::AcqRel);
        if g.is_null() {
            // The loop took the offer since: its old generation comes back next round.
            return false;
        }
        self.free(g);
        true
    }

    fn consider(&mut self, sample: Sample<Svc, [u64], FieldMeta>) {
        let meta = *sample.user_header();
        let checked = check(&sample, &self.accept).map(|view| {
            // SAFETY: the view borrows the sample's payload, which stays mapped and
            // unchanged while `self.held` holds the sample; the generation is freed before
            // the sample (see `free`).
            unsafe { std::mem::transmute::<FieldView<'_>, FieldView<'static>>(view) }
        });
        match checked {
            Ok(view) => {
                if meta.serve_id != self.shared.field_serve_id.load(Ordering::Acquire) {
                    // Another planner's field: its own heartbeat counts from now on, and
                    // the field, sent ready, is its first sign of life (so a fresh field is
                    // live at once; one a dead planner left behind is stale as soon as
                    // it is older than the timeout).
                    self.shared
                        .field_serve_id
                        .store(meta.serve_id, Ordering::Release);
                    let mut sent = meta.published_unix_ns.min(super::unix_ns());
                    let mut state = STATE_READY;
                    // Its own status, when one came before the field, says more.
                    if let Some(st) = self.last_status.filter(|st| st.serve_id == meta.serve_id) {
                        sent = sent.max(st.unix_ns.min(super::unix_ns()));
                        state = st.state;
                    }
                    self.shared.status_unix_ns.store(sent, Ordering::Release);
                    self.shared.status_state.store(state, Ordering::Release);
                }
                let g = Box::into_raw(Box::new(Generation { meta, view }));
                self.held.push((g, sample));
                let old = self.shared.offer.swap(g, Ordering::AcqRel);
                if !old.is_null() {
                    self.free(old);
                }
            }
            Err(why) => {
                self.shared
                    .refused_generation
                    .store(meta.generation, Ordering::Release);
                let n = self.shared.refused.fetch_add(1, Ordering::AcqRel) + 1;
                let text = format!(
                    "refused field generation {} of planner {:016x}: {why}",
                    meta.generation, meta.serve_id
                );
                if let Some(prefix) = &self.log {
                    // Not eprintln!, which panics when stderr is a closed pipe.
                    let _ = writeln!(
                        std::io::stderr(),
                        "{prefix}: {text} ({n} refused so far; the field in use stays)"
                    );
                }
                if let Ok(mut last) = self.shared.last_refusal.lock() {
                    *last = text;
                }
            }
        }
    }
}

/// Every check of a field sample, from the cheapest: the view on success, else why not.
pub fn check<'a>(
    sample: &'a Sample<Svc, [u64], FieldMeta>,
    accept: &Accept,
) -> std::result::Result<FieldView<'a>, String> {
    let meta = sample.user_header();
    if meta.magic != MAGIC {
        return Err("it is not an hfguide field sample (wrong magic)".into());
    }
    if let Some(h) = accept.scene_hash.filter(|&h| h != meta.scene_hash) {
        return Err(format!(
            "it was planned for another scene (scene hash {:016x}; {} has {h:016x})",
            meta.scene_hash, accept.scene_label
        ));
    }
    if let Some(d) = accept.dimension.filter(|&d| d != meta.dimension as usize) {
        return Err(format!(
            "its dimension {} is not the scene's ({d})",
            meta.dimension
        ));
    }
    if meta.kind > KIND_ROBOT {
        return Err(format!("unknown scene kind {}", meta.kind));
    }
    let payload = std::mem::size_of_val(sample.payload()) as u64;
    if meta.field_bytes > payload {
        return Err(format!(
            "truncated: the sample holds {payload} bytes, its header announces {}",
            meta.field_bytes
        ));
    }
    let bytes = payload_bytes(sample);
    let sum = block_checksum(bytes);
    if sum != meta.checksum {
        return Err(format!(
            "its checksum {sum:016x} is not the announced {:016x} (the block was altered)",
            meta.checksum
        ));
    }
    let view = FieldView::from_bytes(bytes).map_err(|e| format!("malformed field block: {e}"))?;
    if view.dimension() != meta.dimension as usize || view.len() != meta.cells as usize {
        return Err(format!(
            "its header announces dimension {} and {} cells, the block has {} and {}",
            meta.dimension,
            meta.cells,
            view.dimension(),
            view.len()
        ));
    }
    view.validate().map_err(|e| format!("invalid field: {e}"))?;
    Ok(view)
}

/// The smooth fade of guidance: toward 1 while there is a field and its planner is alive,
/// toward 0 otherwise, at most 1 per `fade_s` seconds, rendered through a smoothstep so
/// that the gain never jumps.
#[derive(Clone, Copy, Debug)]
pub struct Fade {
    fade_s: f64,
    value: f64,
}

impl Fade {
    /// At 0 (faded out), fading over `fade_s` seconds (0: at once).
    pub fn new(fade_s: f64) -> Fade {
        Fade { fade_s, value: 0.0 }
    }

    /// Changes the fade time.
    pub fn set_fade_s(&mut self, fade_s: f64) {
        self.fade_s = fade_s;
    }

    /// Steps `dt` seconds toward `on` (1) or off (0); returns the gain.
    pub fn step(&mut self, on: bool, dt: f64) -> f64 {
        let target = if on { 1.0 } else { 0.0 };
        let step = if self.fade_s > 0.0 {
            dt / self.fade_s
        } else {
            1.0
        };
        self.value = if target > self.value {
            (self.value + step).min(target)
        } else {
            (self.value - step).max(target)
        };
        self.gain()
    }

    /// The fade's position (0..=1, linear in time).
    pub fn value(&self) -> f64 {
        self.value
    }

    /// The gain: smoothstep of the position.
    pub fn gain(&self) -> f64 {
        let x = self.value.clamp(0.0, 1.0);
        x * x * (3.0 - 2.0 * x)
    }
}
