//! Helpers of the integration tests that run the real `hfguide` binary: spawned children
//! killed on drop, one-shot runs with their JSON, polling, the telemetry of a running
//! `haptic`, the field `serve` publishes, a field planned in process.
#![allow(dead_code)]

use std::path::{Path, PathBuf};
use std::process::{Child, Command, Output, Stdio};
use std::time::{Duration, Instant};

use hfguide::field::FieldBuf;
use hfguide::ipc::{self, FieldMeta, Names, Telemetry};
use hfguide::plan::planner::Planner;
use hfguide::scene::Scene;

/// The `hfguide` binary of this build.
pub const BIN: &str = env!("CARGO_BIN_EXE_hfguide");

/// The repository root.
pub fn root() -> PathBuf {
    PathBuf::from(env!("CARGO_MANIFEST_DIR"))
}

/// A shipped scene, `scenes/NAME`.
pub fn scene_path(name: &str) -> PathBuf {
    root().join("scenes").join(name)
}

/// A unique instance name per test process and tag.
pub fn unique(tag: &str) -> String {
    format!("t{}-{tag}", std::process::id())
}

/// `hfguide ARGS` in the repository root, to completion.
pub fn run(args: &[&str]) -> Output {
    Command::new(BIN)
        .args(args)
        .current_dir(root())
        .output()
        .expect("run hfguide")
}

/// `hfguide ARGS`, which must succeed: its stdout as one JSON value.
pub fn run_json(args: &[&str]) -> serde_json::Value {
    let out = run(args);
    assert!(
        out.status.success(),
        "hfguide {args:?}: {}",
        String::from_utf8_lossy(&out.stderr)
    );
    serde_json::from_slice(&out.stdout).unwrap_or_else(|e| {
        panic!(
            "hfguide {args:?}: stdout is not one JSON value ({e}): {}",
            String::from_utf8_lossy(&out.stdout)
        )
    })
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

/// Polls `f` every 5 ms until it gives a value (panics with `what` after `limit`).
pub fn until<T>(limit: Duration, what: &str, mut f: impl FnMut() -> Option<T>) -> T {
    let t = Instant::now();
    loop {
        if let Some(v) = f() {
            return v;
        }
        assert!(t.elapsed() < limit, "timed out waiting for {what}");
        std::thread::sleep(Duration::from_millis(5));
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

    /// Spawns `hfguide ARGS` in the repository root; returns its index.
    pub fn spawn(&mut self, tag: &str, args: &[&str]) -> usize {
        let out = std::fs::File::create(self.dir.path().join(format!("{tag}.out"))).unwrap();
        let err = std::fs::File::create(self.dir.path().join(format!("{tag}.err"))).unwrap();
        let child = Command::new(BIN)
            .args(args)
            .current_dir(root())
            .stdin(Stdio::null())
            .stdout(out)
            .stderr(err)
            .spawn()
            .expect("spawn hfguide");
        self.kids.push((tag.to_string(), child));
        self.kids.len() - 1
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
}

/// The field of `path` planned in process with the scene's own planner settings.
pub fn planned_field(path: &Path) -> FieldBuf {
    let scene = Scene::load(path).unwrap();
    let mut planner = Planner::new(&scene, scene.planner.clone());
    let plan = planner.plan(&mut |_| {}).unwrap().into_plan().unwrap();
    FieldBuf::from_plan(&scene.start, &scene.goal, planner.tree(), &plan).unwrap()
}
