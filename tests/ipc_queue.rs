//! `hfguide serve` keeps at most `ipc::GOAL_QUEUE_LIMIT` goal requests waiting: requests
//! beyond it are answered at once with `REPLY_BUSY` and a reason, the others are planned.

use std::path::PathBuf;
use std::process::{Command, Stdio};
use std::time::{Duration, Instant};

use hfguide::ipc::{self, GoalRequest, Names};

const BIN: &str = env!("CARGO_BIN_EXE_hfguide");

#[test]
fn serve_refuses_goal_requests_beyond_its_queue_with_a_reason() {
    let name = format!("t{}-queue", std::process::id());
    let names = Names::new(&name).unwrap();
    let root = PathBuf::from(env!("CARGO_MANIFEST_DIR"));
    let mut serve = Command::new(BIN)
        .args([
            "serve",
            "scenes/bend_corridor.toml",
            "--name",
            &name,
            "--quiet",
        ])
        .current_dir(&root)
        .stdin(Stdio::null())
        .stdout(Stdio::null())
        .stderr(Stdio::null())
        .spawn()
        .unwrap();
    let node = ipc::node(&names, "test").unwrap();
    let (status, _) = ipc::watch(&node, &names).unwrap();
    let t = Instant::now();
    loop {
        if ipc::newest(&status).is_some_and(|s| s.payload().generation == 1) {
            break;
        }
        assert!(t.elapsed() < Duration::from_secs(60), "no first field");
        std::thread::sleep(Duration::from_millis(5));
    }
    let service = ipc::goal_service(&node, &names).unwrap();
    let n = ipc::GOAL_QUEUE_LIMIT + 3;
    let clients: Vec<_> = (0..n)
        .map(|_| service.client_builder().create().unwrap())
        .collect();
    // All requests at once: the planner is busy with the first while the rest arrive.
    let pending: Vec<_> = clients
        .iter()
        .enumerate()
        .map(|(i, c)| {
            let goal = [0.5, 0.5];
            c.send_copy(GoalRequest::new(100 + i as u64, &goal))
                .unwrap()
        })
        .collect();
    let mut replies = vec![None; n];
    let t = Instant::now();
    while replies.iter().any(Option::is_none) {
        for (i, p) in pending.iter().enumerate() {
            if replies[i].is_none() {
                if let Ok(Some(r)) = p.receive() {
                    replies[i] = Some(*r.payload());
                }
            }
        }
        assert!(
            t.elapsed() < Duration::from_secs(120),
            "replies missing: {replies:?}"
        );
        std::thread::sleep(Duration::from_millis(1));
    }
    let replies: Vec<_> = replies.into_iter().map(Option::unwrap).collect();
    let busy: Vec<_> = replies
        .iter()
        .filter(|r| r.code == ipc::REPLY_BUSY)
        .collect();
    let ok = replies.iter().filter(|r| r.code == ipc::REPLY_OK).count();
    assert!(!busy.is_empty(), "no request was refused: {replies:?}");
    assert!(ok >= ipc::GOAL_QUEUE_LIMIT, "{ok} planned: {replies:?}");
    assert_eq!(ok + busy.len(), n, "{replies:?}");
    for r in &busy {
        let why = ipc::get_text(&r.reason);
        assert!(why.contains("already waiting"), "{why}");
    }
    let _ = serve.kill();
    let _ = serve.wait();
}
