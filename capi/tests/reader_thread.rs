//! The client's reader thread checks every new field in full, tens of milliseconds for a
//! large one: opened from a servo thread pinned to one CPU at a real-time priority, it must
//! take neither (a thread inherits both from the thread that starts it). Alone in its test
//! binary, so that its is the only reader thread that starts while it runs.

mod common;

use common::{unique, Client};
use hfguide::ipc::rt;

/// The thread ids of this process's field reader threads.
fn readers() -> Vec<u32> {
    let mut tids = Vec::new();
    for entry in std::fs::read_dir("/proc/self/task").expect("/proc/self/task") {
        let path = entry.expect("task entry").path();
        let comm = std::fs::read_to_string(path.join("comm")).unwrap_or_default();
        if comm.trim() == "field-reader" {
            let tid: Option<u32> = path
                .file_name()
                .and_then(|n| n.to_str())
                .and_then(|n| n.parse().ok());
            tids.extend(tid);
        }
    }
    tids
}

/// Thread `tid`'s scheduling policy (0: `SCHED_OTHER`, 1: `SCHED_FIFO`, 2: `SCHED_RR`), its
/// real-time priority and the CPUs it may run on.
fn schedule_of(tid: u32) -> (u32, u32, Vec<usize>) {
    let stat = std::fs::read_to_string(format!("/proc/self/task/{tid}/stat")).expect("stat");
    // The fields after the command name (in parentheses, which may hold spaces): the
    // third is field 3 of proc(5), so rt_priority (40) and policy (41) are at 37 and 38.
    let rest: Vec<&str> = stat[stat.rfind(')').expect("comm") + 2..]
        .split_whitespace()
        .collect();
    let priority = rest[37].parse().expect("rt_priority");
    let policy = rest[38].parse().expect("policy");
    let status = std::fs::read_to_string(format!("/proc/self/task/{tid}/status")).expect("status");
    let list = status
        .lines()
        .find_map(|l| l.strip_prefix("Cpus_allowed_list:"))
        .expect("Cpus_allowed_list")
        .trim()
        .to_string();
    let mut cpus = Vec::new();
    for part in list.split(',') {
        match part.split_once('-') {
            Some((a, b)) => cpus.extend(a.parse::<usize>().unwrap()..=b.parse().unwrap()),
            None => cpus.push(part.parse().unwrap()),
        }
    }
    (policy, priority, cpus)
}

#[test]
fn the_reader_thread_leaves_a_pinned_real_time_opener_its_cpu_and_priority() {
    let cpus = rt::allowed_cpus();
    let servo_cpu = *cpus.last().expect("a CPU");
    std::thread::spawn(move || {
        let pinned = rt::pin_to_cpu(servo_cpu).granted;
        // Needs CAP_SYS_NICE or an RLIMIT_RTPRIO; without it the policy part checks that the
        // reader stays under the normal scheduler, which it inherits then.
        let fifo = rt::set_fifo(10);
        let before = readers();
        let client = Client::open(&unique("rt"), None, "omni").expect("opens");
        let started: Vec<u32> = readers()
            .into_iter()
            .filter(|t| !before.contains(t))
            .collect();
        assert_eq!(
            started.len(),
            1,
            "one reader thread per client: {started:?}"
        );
        let (policy, priority, allowed) = schedule_of(started[0]);
        eprintln!(
            "opener pinned to CPU {servo_cpu}: {pinned}; {}: {}; reader: policy {policy}, \
             priority {priority}, CPUs {allowed:?}",
            fifo.step, fifo.detail
        );
        assert_eq!(
            (policy, priority),
            (0, 0),
            "the reader is under the normal scheduler"
        );
        if pinned && cpus.len() > 1 {
            assert!(
                !allowed.contains(&servo_cpu) && !allowed.is_empty(),
                "the reader keeps off the opener's CPU {servo_cpu}: {allowed:?}"
            );
        }
        drop(client);
    })
    .join()
    .expect("the opener's checks pass");
}
