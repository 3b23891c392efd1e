//! The process and shared-memory harness of the integration tests, shared by the `hfguide`
//! tests (`tests/common`) and the C API's (`capi/tests/common`): one-shot runs of `hfguide`
//! and their JSON, spawned children killed on drop, polling, the telemetry of a running
//! `haptic`, the field `serve` publishes, a field planned in process. The including module
//! gives `root()` (the repository root) and `hfguide_bin()` (the binary of this build).

use std::path::Path;
use std::process::{Child, Command, Output, Stdio};
use std::time::{Duration, Instant};

use hfguide::field::FieldBuf;
use hfguide::ipc::{self, FieldMeta, Names, Telemetry};
use hfguide::plan::planner::Planner;
use hfguide::scene::Scene;

use super::{hfguide_bin, root};

/// `hfguide ARGS` in the repository root, to completion.
pub fn run(args: &[&str]) -> Output {
    Command::new(hfguide_bin())
        .args(args)
        .current_dir(root())
        .output()
        .expect("run hfguide")
}

/// `hfguide ARGS`, which must succeed.
pub fn run_ok(args: &[&str]) -> Output {
    let out = run(args);
    assert!(
        out.status.success(),
        "hfguide {args:?}: {}",
        String::from_utf8_lossy(&out.stderr)
    );
    out
}

/// `hfguide ARGS`, which must succeed: its stdout as one JSON value.
pub fn run_json(args: &[&str]) -> serde_json::Value {
    let out = run_ok(args);
    serde_json::from_slice(&out.stdout).unwrap_or_else(|e| {
        panic!(
            "hfguide {args:?}: stdout is not one JSON value ({e}): {}",
            String::from_utf8_lossy(&out.stdout)
        )
    })
}

/// The JSON file at `path`.
pub fn read_json(path: &Path) -> serde_json::Value {
    let text = std::fs::read_to_string(path)
        .unwrap_or_else(|e| panic!("cannot read {}: {e}", path.display()));
    serde_json::from_str(&text).unwrap_or_else(|e| panic!("{}: {e}", path.display()))
}

/// The last line of `out`'s stdout that is a JSON object (what `--json` prints last).
pub fn last_json(out: &Output) -> serde_json::Value {
    let text = String::from_utf8_lossy(&out.stdout);
    last_json_line(&text, &String::from_utf8_lossy(&out.stderr))
}

/// The last line of `text` that is a JSON object; `stderr` goes into the panic message.
pub fn last_json_line(text: &str, stderr: &str) -> serde_json::Value {
    let line = text
        .lines()
        .rev()
        .find(|l| l.starts_with('{'))
        .unwrap_or_else(|| panic!("no JSON in stdout {text:?}, stderr {stderr:?}"));
    serde_json::from_str(line).expect("JSON")
}

/// The numbers of a JSON array.
pub fn numbers(v: &serde_json::Value) -> Vec<f64> {
    v.as_array()
        .unwrap_or_else(|| panic!("{v} is not an array"))
        .iter()
        .map(|x| x.as_f64().unwrap())
        .collect()
}

/// Polls `f` every 2 ms until it gives a value (panics with `what` after `limit`).
pub fn until<T>(limit: Duration, what: &str, mut f: impl FnMut() -> Option<T>) -> T {
    let t = Instant::now();
    loop {
        if let Some(v) = f() {
            return v;
        }
        assert!(t.elapsed() < limit, "timed out waiting for {what}");
        std::thread::sleep(Duration::from_millis(2));
    }
}

/// Kills (SIGKILL) and reaps every child on drop; their output goes to files.
pub struct Children {
    kids: Vec<(String, Child)>,
    pub dir: tempfile::TempDir,
}

impl Children {
    pub fn new() -> Children {
        Children {
            kids: Vec::new(),
            dir: tempfile::tempdir().expect("tempdir"),
        }
    }

    /// Spawns `program ARGS` in the repository root with `env` added; returns its index.
    pub fn spawn_program(
        &mut self,
        tag: &str,
        program: &Path,
        args: &[&str],
        env: &[(&str, &str)],
    ) -> usize {
        let out = std::fs::File::create(self.dir.path().join(format!("{tag}.out"))).unwrap();
        let err = std::fs::File::create(self.dir.path().join(format!("{tag}.err"))).unwrap();
        let mut cmd = Command::new(program);
        cmd.args(args)
            .current_dir(root())
            .stdin(Stdio::null())
            .stdout(out)
            .stderr(err);
        for (k, v) in env {
            cmd.env(k, v);
        }
        let child = cmd
            .spawn()
            .unwrap_or_else(|e| panic!("spawn {}: {e}", program.display()));
        self.kids.push((tag.to_string(), child));
        self.kids.len() - 1
    }

    /// Spawns `hfguide ARGS`.
    pub fn spawn(&mut self, tag: &str, args: &[&str]) -> usize {
        self.spawn_program(tag, &hfguide_bin(), args, &[])
    }

    /// Spawns `hfguide serve SCENE --name NAME --quiet EXTRA...` as `tag`.
    pub fn serve(&mut self, tag: &str, scene: &str, name: &str, extra: &[&str]) -> usize {
        let mut args = vec!["serve", scene, "--name", name, "--quiet"];
        args.extend_from_slice(extra);
        self.spawn(tag, &args)
    }

    /// Spawns `hfguide haptic --name NAME EXTRA...` as `tag`.
    pub fn haptic(&mut self, tag: &str, name: &str, extra: &[&str]) -> usize {
        let mut args = vec!["haptic", "--name", name];
        args.extend_from_slice(extra);
        self.spawn(tag, &args)
    }

    /// The process id of child `i`.
    pub fn pid(&self, i: usize) -> u32 {
        self.kids[i].1.id()
    }

    pub fn kill(&mut self, i: usize) {
        let _ = self.kids[i].1.kill();
        let _ = self.kids[i].1.wait();
    }

    /// Waits for child `i` to exit (at most `limit`): its exit code, stdout and stderr.
    pub fn wait(&mut self, i: usize, limit: Duration) -> (Option<i32>, String, String) {
        let t = Instant::now();
        loop {
            if let Ok(Some(status)) = self.kids[i].1.try_wait() {
                let tag = &self.kids[i].0;
                return (status.code(), self.read(tag, "out"), self.read(tag, "err"));
            }
            assert!(
                t.elapsed() < limit,
                "{} did not exit in {limit:?}; stderr: {}",
                self.kids[i].0,
                self.read(&self.kids[i].0, "err")
            );
            std::thread::sleep(Duration::from_millis(20));
        }
    }

    /// Waits for child `i` to exit (at most `limit`), which must exit 0: its stdout.
    pub fn finish(&mut self, i: usize, limit: Duration) -> String {
        let (code, out, err) = self.wait(i, limit);
        assert_eq!(code, Some(0), "{} failed: {err}", self.kids[i].0);
        out
    }

    /// Whether child `i` has exited.
    pub fn exited(&mut self, i: usize) -> bool {
        matches!(self.kids[i].1.try_wait(), Ok(Some(_)))
    }

    pub fn read(&self, tag: &str, ext: &str) -> String {
        std::fs::read_to_string(self.dir.path().join(format!("{tag}.{ext}"))).unwrap_or_default()
    }
}

impl Drop for Children {
    fn drop(&mut self) {
        for (_, c) in &mut self.kids {
            let _ = c.kill();
            let _ = c.wait();
        }
    }
}

/// Telemetry reader of an instance: the newest sample of the running `haptic`.
pub struct Watch {
    _node: iceoryx2::node::Node<ipc::Svc>,
    sub: iceoryx2::port::subscriber::Subscriber<ipc::Svc, Telemetry, ()>,
    last: Option<Telemetry>,
}

impl Watch {
    pub fn new(names: &Names) -> Watch {
        let node = ipc::node(names, "test").unwrap();
        let sub = ipc::telemetry_service(&node, names)
            .unwrap()
            .subscriber_builder()
            .create()
            .unwrap();
        Watch {
            _node: node,
            sub,
            last: None,
        }
    }

    /// The newest sample so far (the last one seen if none came since).
    pub fn poll(&mut self) -> Option<Telemetry> {
        if let Some(s) = ipc::newest(&self.sub) {
            self.last = Some(*s.payload());
        }
        self.last
    }
}

/// A subscriber to the field an instance's `serve` publishes.
pub struct FieldReader {
    _node: iceoryx2::node::Node<ipc::Svc>,
    sub: iceoryx2::port::subscriber::Subscriber<ipc::Svc, [u64], FieldMeta>,
}

/// A field sample in shared memory.
pub type FieldSample = iceoryx2::sample::Sample<ipc::Svc, [u64], FieldMeta>;

impl FieldReader {
    pub fn new(names: &Names) -> FieldReader {
        let node = ipc::node(names, "test").unwrap();
        let sub = ipc::field_service(&node, names)
            .unwrap()
            .subscriber_builder()
            .create()
            .unwrap();
        FieldReader { _node: node, sub }
    }

    /// The newest field sample, waiting at most `limit` for one.
    pub fn first(&self, limit: Duration) -> FieldSample {
        until(limit, "the field sample", || ipc::newest(&self.sub))
    }

    /// The sample of generation `g`, waiting at most two minutes for it.
    pub fn generation(&self, g: u64) -> FieldSample {
        until(
            Duration::from_secs(120),
            &format!("field generation {g}"),
            || ipc::newest(&self.sub).filter(|s| s.user_header().generation == g),
        )
    }
}

/// The field of `path` planned in process with the scene's own planner settings.
pub fn plan_field(path: &Path) -> FieldBuf {
    let scene = Scene::load(path).unwrap();
    let mut planner = Planner::new(&scene, scene.planner.clone());
    let plan = planner.plan(&mut |_| {}).unwrap().into_plan().unwrap();
    FieldBuf::from_plan(&scene.start, &scene.goal, planner.tree(), &plan).unwrap()
}

/// A 6-d-style synthetic field between `scene`'s start and goal (coarse level 2, a finer
/// band around the straight line): what a tick test needs of a field, without a plan.
pub fn synthetic_field_of(scene: &hfguide::scene::Scene) -> FieldBuf {
    hfguide::field::Synthetic {
        dimension: scene.dimension,
        coarse: 2,
        fine: 3,
        band: 0.1,
        random_split: 0.1,
        seed: 3,
        start: scene.start.clone(),
        goal: scene.goal.clone(),
    }
    .build()
    .expect("a synthetic field of the scene")
}
