//! `hfguide serve SCENE [--name NAME]`: the planner process. Plans the scene, publishes the
//! field block over iceoryx2 as one zero-copy sample (history 1), answers goal changes by
//! replanning with [`Planner::replan`] and publishing the next generation, and publishes
//! its status (planning, ready, failed with the reason) every 50 ms as a heartbeat.
//!
//! Planning runs in a worker thread, so the heartbeat and the goal service stay live while
//! a replan is in progress; requests are answered in order. At most
//! [`ipc::GOAL_QUEUE_LIMIT`] requests wait at once: one beyond is answered at once with
//! [`ipc::REPLY_BUSY`] and a reason saying so.

use std::collections::VecDeque;
use std::path::PathBuf;
use std::sync::mpsc;
use std::time::{Duration, Instant};

use crate::field::FieldBuf;
use crate::ipc::{self, FieldPublisher, GoalReply, Names, Status};
use crate::plan::config::PlannerConfig;
use crate::plan::planner::{Outcome, Planner};
use crate::scene::Scene;

use super::{load_scene, CliError, PlannerOverrides};

/// Arguments of `hfguide serve`.
#[derive(clap::Args, Debug)]
pub struct ServeArgs {
    /// Scene file (TOML).
    pub scene: PathBuf,
    /// Instance name: every service is `hfguide/NAME/...`.
    #[arg(long, default_value = ipc::DEFAULT_NAME)]
    pub name: String,
    #[command(flatten)]
    pub overrides: PlannerOverrides,
    /// Stop after this many seconds (default: until SIGINT/SIGTERM).
    #[arg(long)]
    pub duration: Option<f64>,
    /// Planner threads (the rayon pool): default one less than the allowed CPUs (at least
    /// one), so that a core stays free for the haptic loop.
    #[arg(long)]
    pub threads: Option<usize>,
    /// Keep every thread of the planner off this CPU (e.g. the CPU the haptic loop is
    /// pinned to with `haptic --realtime --cpu`).
    #[arg(long = "avoid-cpu")]
    pub avoid_cpu: Option<usize>,
    /// Print nothing but errors.
    #[arg(long, short)]
    pub quiet: bool,
}

/// Most `--threads` of the planner's pool per CPU the process may run on.
const MAX_THREADS_PER_CPU: usize = 4;

/// Places the planner: off `--avoid-cpu`, a rayon pool of `--threads` (before any thread
/// starts, so that every later thread inherits the affinity). Returns a line for the user.
fn place_threads(args: &ServeArgs) -> Result<String, CliError> {
    let cpus = ipc::rt::allowed_cpus();
    let mut notes = Vec::new();
    let mut usable = cpus.len();
    if let Some(cpu) = args.avoid_cpu {
        let step = ipc::rt::avoid_cpu(cpu);
        if step.granted {
            usable = ipc::rt::allowed_cpus().len();
            notes.push(step.detail);
        } else {
            eprintln!("serve: --avoid-cpu {cpu}: {}", step.detail);
            notes.push(format!("not off CPU {cpu}"));
        }
    }
    let most = MAX_THREADS_PER_CPU * cpus.len().max(1);
    let threads = match args.threads {
        Some(n) if !(1..=most).contains(&n) => {
            return Err(CliError::input(format!(
                "--threads = {n} is outside 1..={most} ({MAX_THREADS_PER_CPU} per CPU this \
                 process may run on)"
            )))
        }
        Some(n) => n,
        None if args.avoid_cpu.is_some() => usable.max(1),
        None => cpus.len().saturating_sub(1).max(1),
    };
    match rayon::ThreadPoolBuilder::new()
        .num_threads(threads)
        .thread_name(|i| format!("planner-{i}"))
        .build_global()
    {
        Ok(()) => notes.push(format!("{threads} planner thread(s)")),
        Err(e) => notes.push(format!(
            "{} planner thread(s) (the pool was already built: {e})",
            rayon::current_num_threads()
        )),
    }
    Ok(notes.join(", "))
}

type Active =
    iceoryx2::active_request::ActiveRequest<ipc::Svc, ipc::GoalRequest, (), GoalReply, ()>;

/// A planning job for the worker.
struct Job {
    request_id: u64,
    goal: Option<Vec<f64>>,
}

/// What the worker hands back.
struct Done {
    request_id: u64,
    goal: Vec<f64>,
    seconds: f64,
    result: Result<FieldBuf, (u32, String)>,
}

fn worker(
    scene: Scene,
    config: PlannerConfig,
    jobs: mpsc::Receiver<Job>,
    done: mpsc::Sender<Done>,
) {
    let mut planner = Planner::new(&scene, config);
    while let Ok(job) = jobs.recv() {
        let t = Instant::now();
        let goal = job.goal.clone().unwrap_or_else(|| scene.goal.clone());
        let outcome = match &job.goal {
            None => planner.plan(&mut |_| {}),
            Some(g) => planner.replan(g, &mut |_| {}),
        };
        let result = match outcome {
            Err(e) => Err((ipc::REPLY_FAILED, format!("planning error: {e}"))),
            Ok(Outcome::Solved(plan)) => FieldBuf::from_plan_with_graph(
                &scene.start,
                &goal,
                planner.tree(),
                planner.graph(),
                &plan,
            )
            .map_err(|e| (ipc::REPLY_FAILED, format!("field: {e}"))),
            Ok(Outcome::InvalidGoal(why)) => {
                Err((ipc::REPLY_INVALID, format!("invalid goal: {why}")))
            }
            Ok(other) => Err((
                ipc::REPLY_FAILED,
                other.into_plan().err().unwrap_or_default(),
            )),
        };
        let seconds = t.elapsed().as_secs_f64();
        if done
            .send(Done {
                request_id: job.request_id,
                goal,
                seconds,
                result,
            })
            .is_err()
        {
            return;
        }
    }
}

fn ipc_err(e: ipc::IpcError) -> CliError {
    CliError::failed(e.0)
}

/// Checks a requested goal's shape (collisions are the planner's to find).
fn check_goal(req: &ipc::GoalRequest, d: usize) -> Result<Vec<f64>, String> {
    if req.dimension as usize != d {
        return Err(format!(
            "invalid goal: it has {} coordinates but the scene has dimension {d}",
            req.dimension
        ));
    }
    let g = req.goal[..d].to_vec();
    if let Some(k) = (0..d).find(|&k| !g[k].is_finite() || !(0.0..=1.0).contains(&g[k])) {
        return Err(format!(
            "invalid goal: coordinate {k} = {} lies outside the unit cube [0, 1]",
            g[k]
        ));
    }
    Ok(g)
}

/// The serve process's ports and state between the steps of its loop.
struct Server<'a> {
    names: &'a Names,
    quiet: bool,
    serve_id: u64,
    scene_hash: u64,
    kind: u32,
    d: usize,
    publisher: FieldPublisher,
    status_pub: iceoryx2::port::publisher::Publisher<ipc::Svc, Status, ()>,
    server: iceoryx2::port::server::Server<ipc::Svc, ipc::GoalRequest, (), GoalReply, ()>,
    status: Status,
    job_tx: mpsc::Sender<Job>,
    /// Requests being planned, in order: (job id, the client's request id, the request).
    waiting: VecDeque<(u64, u64, Active)>,
    generation: u64,
    current_goal: Vec<f64>,
    next_id: u64,
    last_beat: Instant,
}

impl Server<'_> {
    fn say(&self, text: String) {
        if !self.quiet {
            println!("{text}");
        }
    }

    fn send_status(&mut self) {
        self.status.heartbeat += 1;
        self.status.unix_ns = ipc::unix_ns();
        let _ = self.status_pub.send_copy(self.status);
        self.last_beat = Instant::now();
    }

    /// Publishes a new generation's field; fills the reply and the status.
    fn publish(
        &mut self,
        done: &Done,
        field: &FieldBuf,
        reply: &mut GoalReply,
    ) -> Result<(), CliError> {
        self.generation += 1;
        let generation = self.generation;
        let view = field
            .view()
            .map_err(|e| CliError::failed(format!("field: {e}")))?;
        let meta = ipc::field_meta(
            self.serve_id,
            generation,
            self.scene_hash,
            self.kind,
            &view,
            done.seconds,
        );
        // Every sample slot of a new data segment is faulted in before the publication (so
        // that no publication writes fresh pages).
        let (touched, touch_s) = self
            .publisher
            .prepare(field.as_bytes().len())
            .map_err(ipc_err)?;
        if touched > 0 {
            self.say(format!(
                "field segment: {:.1} MB (all sample slots) faulted in in {:.1} ms",
                touched as f64 / 1e6,
                touch_s * 1e3
            ));
        }
        let t = Instant::now();
        self.publisher.publish(field, meta).map_err(ipc_err)?;
        let publish_ms = t.elapsed().as_secs_f64() * 1e3;
        reply.code = ipc::REPLY_OK;
        reply.published_unix_ns = ipc::unix_ns();
        let status = &mut self.status;
        status.state = ipc::STATE_READY;
        status.generation = generation;
        status.goal = ipc::vector(&done.goal);
        status.cells = view.len() as u32;
        status.plan_seconds = done.seconds;
        status.reason = ipc::reason("");
        if done.request_id != 0 {
            status.last_result = ipc::RESULT_OK;
        }
        self.current_goal = done.goal.clone();
        self.say(format!(
            "generation {generation}: goal {:?}, {} cells, {} bytes, planned in {:.3} s, published in {publish_ms:.2} ms",
            done.goal,
            view.len(),
            view.as_bytes().len(),
            done.seconds
        ));
        Ok(())
    }

    /// A failed plan: the reply and the status carry the reason, the field stays.
    fn failed(&mut self, done: &Done, code: u32, why: &str, reply: &mut GoalReply) {
        reply.code = code;
        reply.reason = ipc::reason(why);
        self.status.reason = ipc::reason(why);
        if self.generation == 0 {
            self.status.state = ipc::STATE_FAILED;
        } else {
            self.status.state = ipc::STATE_READY;
            self.status.goal = ipc::vector(&self.current_goal);
        }
        if done.request_id != 0 {
            self.status.last_result = ipc::RESULT_FAILED;
        }
        let kept = if self.generation == 0 {
            format!(
                "no field is published; still serving: send another goal with \
                 `hfguide replan --name {} --goal ...`",
                self.names.name
            )
        } else {
            format!("generation {} stays current", self.generation)
        };
        eprintln!(
            "{} for goal {:?} failed: {why} ({kept})",
            if done.request_id == 0 {
                "plan"
            } else {
                "replan"
            },
            done.goal,
        );
    }

    /// One result of the worker: publish or report, answer its request, send the status.
    fn finish(&mut self, done: Done) -> Result<(), CliError> {
        let mut reply = GoalReply {
            request_id: done.request_id,
            serve_id: self.serve_id,
            plan_seconds: done.seconds,
            ..Default::default()
        };
        match &done.result {
            Ok(field) => self.publish(&done, field, &mut reply)?,
            Err((code, why)) => self.failed(&done, *code, why, &mut reply),
        }
        reply.generation = self.generation;
        reply.cells = self.status.cells;
        self.status.last_request = done.request_id;
        if done.request_id != 0 {
            if let Some(pos) = self
                .waiting
                .iter()
                .position(|(id, _, _)| *id == done.request_id)
            {
                if let Some((_, client_id, active)) = self.waiting.remove(pos) {
                    reply.request_id = client_id;
                    self.status.last_request = client_id;
                    let _ = active.send_copy(reply);
                }
            }
        }
        self.send_status();
        Ok(())
    }

    /// The planner thread failed (a bug): every waiting request is answered with the
    /// reason, the status says so, and serving ends.
    fn planner_failed(&mut self, why: &str) -> CliError {
        let why = format!("the planner thread failed ({why}); serve stops");
        for (_, client_id, active) in self.waiting.drain(..) {
            let reply = GoalReply {
                request_id: client_id,
                serve_id: self.serve_id,
                generation: self.generation,
                code: ipc::REPLY_FAILED,
                cells: self.status.cells,
                reason: ipc::reason(&why),
                ..Default::default()
            };
            let _ = active.send_copy(reply);
        }
        self.status.state = ipc::STATE_FAILED;
        self.status.reason = ipc::reason(&why);
        self.send_status();
        CliError::failed(why)
    }

    /// Answers a request at once (invalid goal, queue full).
    fn refuse(&self, active: Active, req: &ipc::GoalRequest, code: u32, why: &str) {
        let reply = GoalReply {
            request_id: req.request_id,
            serve_id: self.serve_id,
            generation: self.generation,
            code,
            cells: self.status.cells,
            reason: ipc::reason(why),
            ..Default::default()
        };
        eprintln!(
            "goal request {:?}: {why}",
            &req.goal[..(req.dimension as usize).min(8)]
        );
        let _ = active.send_copy(reply);
    }

    /// New goal requests: checked, queued for the worker (up to the bound) or refused.
    fn take_requests(&mut self) {
        while let Ok(Some(active)) = self.server.receive() {
            let req = *active.payload();
            let goal = match check_goal(&req, self.d) {
                Err(why) => {
                    self.refuse(active, &req, ipc::REPLY_INVALID, &why);
                    continue;
                }
                Ok(goal) => goal,
            };
            if self.waiting.len() >= ipc::GOAL_QUEUE_LIMIT {
                let why = format!(
                    "refused: {} goal requests are already waiting (the limit); send it again \
                     once one is answered",
                    self.waiting.len()
                );
                self.refuse(active, &req, ipc::REPLY_BUSY, &why);
                continue;
            }
            let id = self.next_id;
            self.next_id += 1;
            self.say(format!("replanning for goal {goal:?}"));
            self.status.state = ipc::STATE_PLANNING;
            self.status.goal = ipc::vector(&goal);
            self.send_status();
            self.waiting.push_back((id, req.request_id, active));
            let _ = self.job_tx.send(Job {
                request_id: id,
                goal: Some(goal),
            });
        }
    }
}

/// The message of a panic's payload.
fn panic_text(payload: &(dyn std::any::Any + Send)) -> String {
    match (
        payload.downcast_ref::<&str>(),
        payload.downcast_ref::<String>(),
    ) {
        (Some(s), _) => (*s).to_string(),
        (_, Some(s)) => s.clone(),
        _ => "a panic".to_string(),
    }
}

/// Runs `hfguide serve`.
pub fn run(args: ServeArgs) -> Result<(), CliError> {
    let names = Names::new(&args.name).map_err(CliError::input)?;
    if let Some(d) = args.duration {
        super::check_range("--duration", d, 1e-3, 86_400.0 * 365.0, "s")?;
    }
    let placement = place_threads(&args)?;
    let (scene, config) = load_scene(&args.scene, &args.overrides)?;
    let scene_hash = ipc::scene_hash(&args.scene).map_err(CliError::input)?;
    let d = scene.dimension;

    let node = ipc::node(&names, "serve").map_err(ipc_err)?;
    let field_service = ipc::field_service(&node, &names).map_err(ipc_err)?;
    let status_service = ipc::status_service(&node, &names).map_err(ipc_err)?;
    let goal_service = ipc::goal_service(&node, &names).map_err(ipc_err)?;
    let publisher = FieldPublisher::new(&field_service, 1 << 16).map_err(ipc_err)?;
    let status_pub = status_service.publisher_builder().create().map_err(|e| {
        CliError::failed(format!(
            "cannot publish the status of {:?} (is another planner serving it?): {e:?}",
            names.name
        ))
    })?;
    let server = goal_service.server_builder().create().map_err(|e| {
        CliError::failed(format!(
            "cannot serve goal changes of {:?} (is another planner serving it?): {e:?}",
            names.name
        ))
    })?;
    let serve_id = ipc::random_id();
    let status = Status {
        serve_id,
        scene_hash,
        dimension: d as u32,
        pid: std::process::id(),
        goal: ipc::vector(&scene.goal),
        scene: ipc::put_text::<{ ipc::SCENE_NAME_BYTES }>(&scene.name),
        state: ipc::STATE_PLANNING,
        ..Default::default()
    };
    let (job_tx, job_rx) = mpsc::channel::<Job>();
    let (done_tx, done_rx) = mpsc::channel::<Done>();
    let mut s = Server {
        names: &names,
        quiet: args.quiet,
        serve_id,
        scene_hash,
        kind: ipc::kind_code(&scene),
        d,
        publisher,
        status_pub,
        server,
        status,
        job_tx,
        waiting: VecDeque::new(),
        generation: 0,
        current_goal: scene.goal.clone(),
        next_id: 1,
        last_beat: Instant::now(),
    };
    s.send_status();
    let planner = {
        let scene = scene.clone();
        std::thread::Builder::new()
            .name("planner".into())
            .spawn(move || worker(scene, config, job_rx, done_tx))
            .map_err(|e| CliError::failed(format!("cannot start the planner thread: {e}")))?
    };
    s.say(format!(
        "serve {:?}: planning {} (d = {d}, scene hash {scene_hash:016x}; {placement})",
        names.name, scene.name
    ));
    let _ = s.job_tx.send(Job {
        request_id: 0,
        goal: None,
    });
    let started = Instant::now();
    loop {
        if node.wait(Duration::from_millis(2)).is_err() {
            break;
        }
        if let Some(limit) = args.duration {
            if started.elapsed().as_secs_f64() >= limit {
                break;
            }
        }
        s.publisher.update_connections();
        // Results of the worker, in order.
        while let Ok(done) = done_rx.try_recv() {
            s.finish(done)?;
        }
        // The worker returns only once the job channel closes: finished now, it failed.
        if planner.is_finished() {
            let why = match planner.join() {
                Err(payload) => panic_text(payload.as_ref()),
                Ok(()) => "it stopped".to_string(),
            };
            return Err(s.planner_failed(&why));
        }
        s.take_requests();
        if s.last_beat.elapsed() >= Duration::from_millis(ipc::HEARTBEAT_MS) {
            s.send_status();
        }
    }
    s.status.state = ipc::STATE_STOPPED;
    s.send_status();
    s.say(format!(
        "serve {:?}: stopped at generation {}",
        s.names.name, s.generation
    ));
    Ok(())
}
