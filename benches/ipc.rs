//! Issue 7 benchmarks (`cargo bench --bench ipc`):
//!
//! 1. publishing a 2^20-cell field (2-d, level 10, [`Synthetic`]) over iceoryx2 — loan,
//!    one copy of the block into shared memory, send — and the subscriber's side: receive and
//!    view in place (no copy: the payload pointer lies in a /dev/shm mapping, and the
//!    receive time does not grow with the field);
//! 2. tick lateness of `hfguide haptic` at 1 kHz over `HFGUIDE_IPC_BENCH_SECONDS` (default
//!    60) seconds, without and with concurrent replanning (`hfguide replan --name` in a
//!    loop on a 6-d scene), under the normal scheduler and with `haptic --realtime` (serve
//!    `--avoid-cpu` the loop's CPU); `HFGUIDE_IPC_BENCH_REALTIME` = 0, 1 or both (default),
//!    `HFGUIDE_IPC_BENCH_PARTS` = publish and/or lateness (default both);
//! 3. the replan end-to-end latency (request → haptic loop ticking on the new field) on
//!    that 6-d scene (`HFGUIDE_IPC_BENCH_SCENE`, default scenes/bench/window_6d_130k.toml).

use std::process::{Command, Stdio};
use std::time::{Duration, Instant};

use hfguide::guidance::Synthetic;
use hfguide::ipc::{self, Names};

const BIN: &str = env!("CARGO_BIN_EXE_hfguide");

fn stats(v: &mut [f64]) -> (f64, f64, f64) {
    v.sort_by(|a, b| a.total_cmp(b));
    (v[0], v[v.len() / 2], v[v.len() - 1])
}

fn publish_bench() {
    let t = Instant::now();
    let field = Synthetic {
        dimension: 2,
        coarse: 10,
        fine: 10,
        band: 0.0,
        random_split: 0.0,
        seed: 1,
        start: vec![0.1, 0.1],
        goal: vec![0.9, 0.9],
    }
    .build()
    .expect("synthetic field");
    let view = field.view().unwrap();
    println!(
        "field: {} cells, {} bytes ({:.1} MB), built in {:.2} s",
        view.len(),
        field.as_bytes().len(),
        field.as_bytes().len() as f64 / 1e6,
        t.elapsed().as_secs_f64()
    );
    for prepared in [false, true] {
        publish_rounds(&field, prepared);
    }
}

/// Publishes `field` 30 times; with `prepared`, as `hfguide serve` does: the data segment
/// (every sample slot) is faulted in first ([`ipc::FieldPublisher::prepare`]).
fn publish_rounds(field: &hfguide::guidance::FieldBuf, prepared: bool) {
    let view = field.view().unwrap();
    let names = Names::new(&format!("bench-{}-{prepared}", std::process::id())).unwrap();
    let node = ipc::node(&names, "bench").unwrap();
    let service = ipc::field_service(&node, &names).unwrap();
    let publisher = ipc::FieldPublisher::new(&service, 1 << 16).unwrap();
    let sub = service.subscriber_builder().create().unwrap();
    publisher.set_prefault(prepared);
    if prepared {
        let (bytes, s) = publisher.prepare(field.as_bytes().len()).unwrap();
        println!(
            "prepare: data segment of {:.1} MB (all sample slots) faulted in in {:.1} ms, before \
             the first publication",
            bytes as f64 / 1e6,
            s * 1e3
        );
    }
    let rounds = 60;
    let (mut pub_ms, mut recv_us) = (Vec::new(), Vec::new());
    let mut first_ms = 0.0;
    for g in 0..rounds {
        let meta = ipc::field_meta(1, g + 1, 0, 0, &view, 0.0);
        let t = Instant::now();
        publisher.publish(field, meta).unwrap();
        let ms = t.elapsed().as_secs_f64() * 1e3;
        if g == 0 {
            first_ms = ms;
        } else {
            pub_ms.push(ms);
        }
        let t = Instant::now();
        let sample = ipc::newest_field(&sub).expect("sample");
        let shared = ipc::view(&sample).unwrap();
        let n = shared.len();
        recv_us.push(t.elapsed().as_secs_f64() * 1e6);
        assert_eq!(n, view.len());
        if g == 0 {
            let p = shared.as_bytes().as_ptr();
            let heap = field.as_bytes().as_ptr();
            println!(
                "subscriber payload at {p:p} in {:?} (the publisher's own buffer is at {heap:p}, \
                 in {:?})",
                ipc::shared_mapping_of(p),
                ipc::shared_mapping_of(heap)
            );
            assert!(
                ipc::shared_mapping_of(p).is_some(),
                "payload not in shared memory"
            );
            assert_eq!(shared.as_bytes(), field.as_bytes());
        }
    }
    let over: Vec<String> = pub_ms
        .iter()
        .enumerate()
        .filter(|(_, &ms)| ms >= 10.0)
        .map(|(i, ms)| format!("#{}: {ms:.1} ms", i + 2))
        .collect();
    let (lo, med, hi) = stats(&mut pub_ms);
    println!(
        "publish 2^20-cell field, {}: first {first_ms:.2} ms, then min {lo:.2} / median \
         {med:.2} / max {hi:.2} ms over {} rounds (target < 10 ms); rounds >= 10 ms: [{}]; \
         loadavg {}",
        if prepared {
            "segment prepared (as serve does)"
        } else {
            "not prepared (fresh pages at first use of each slot)"
        },
        rounds - 1,
        over.join(", "),
        std::fs::read_to_string("/proc/loadavg")
            .unwrap_or_default()
            .trim()
    );
    let (lo, med, hi) = stats(&mut recv_us);
    println!(
        "subscriber receive + FieldView::from_bytes in place: min {lo:.1} / median {med:.1} / \
         max {hi:.1} µs (a copy of {:.0} MB would take milliseconds): 0 bytes copied",
        field.as_bytes().len() as f64 / 1e6
    );
}

struct Kill(Vec<std::process::Child>);
impl Drop for Kill {
    fn drop(&mut self) {
        for c in &mut self.0 {
            let _ = c.kill();
            let _ = c.wait();
        }
    }
}

fn lateness_bench(seconds: f64, scene: &str, realtime: bool) {
    let name = format!("bench-rt-{}-{realtime}", std::process::id());
    let mut kids = Kill(Vec::new());
    // With --realtime the loop is pinned to the last CPU and the planner keeps off it.
    let cpu = hfguide::ipc::rt::default_loop_cpu()
        .unwrap_or(0)
        .to_string();
    let mut serve_args = vec!["serve", scene, "--name", &name, "--quiet"];
    let mut haptic_extra: Vec<&str> = Vec::new();
    if realtime {
        serve_args.extend(["--avoid-cpu", &cpu]);
        haptic_extra.extend(["--realtime", "--cpu", &cpu]);
    }
    println!(
        "--- haptic {}; serve {}",
        if realtime {
            format!("--realtime --cpu {cpu}")
        } else {
            "(normal scheduler)".into()
        },
        serve_args[2..].join(" ")
    );
    kids.0.push(
        Command::new(BIN)
            .args(&serve_args)
            .stdout(Stdio::null())
            .spawn()
            .unwrap(),
    );
    // Wait for the first plan.
    let t = Instant::now();
    loop {
        let out = Command::new(BIN)
            .args([
                "monitor", "--name", &name, "--once", "--json", "--wait", "0.3",
            ])
            .output()
            .unwrap();
        let text = String::from_utf8_lossy(&out.stdout);
        if text.contains("\"generation\":1") {
            break;
        }
        assert!(t.elapsed() < Duration::from_secs(300), "no plan");
        std::thread::sleep(Duration::from_millis(200));
    }
    println!(
        "{scene}: first plan ready after {:.1} s",
        t.elapsed().as_secs_f64()
    );
    let goals = [
        "0.85,0.7,0.3,0.3,0.3,0.3",
        "0.9,0.25,0.25,0.25,0.25,0.25",
        "0.8,0.3,0.7,0.3,0.6,0.3",
    ];
    for replanning in [false, true] {
        let haptic = Command::new(BIN)
            .args([
                "haptic",
                "--name",
                &name,
                "--duration",
                &seconds.to_string(),
                "--json",
                "--quiet",
            ])
            .args(&haptic_extra)
            .stdout(Stdio::piped())
            .spawn()
            .unwrap();
        let start = Instant::now();
        let mut latencies = Vec::new();
        let mut plans = Vec::new();
        let mut k = 0;
        std::thread::sleep(Duration::from_millis(500));
        while replanning && start.elapsed().as_secs_f64() < seconds - 5.0 {
            let out = Command::new(BIN)
                .args([
                    "replan",
                    "--name",
                    &name,
                    "--goal",
                    goals[k % goals.len()],
                    "--json",
                ])
                .output()
                .unwrap();
            k += 1;
            let text = String::from_utf8_lossy(&out.stdout);
            if let Some(line) = text.lines().find(|l| l.starts_with('{')) {
                let v: serde_json::Value = serde_json::from_str(line).unwrap();
                if v["ok"] == true && v["haptic"] == true {
                    latencies.push(v["latency_ms"].as_f64().unwrap());
                    plans.push(v["plan_ms"].as_f64().unwrap());
                } else {
                    println!("  replan: {line}");
                }
            }
        }
        let out = haptic.wait_with_output().unwrap();
        let text = String::from_utf8_lossy(&out.stdout);
        let line = text
            .lines()
            .rev()
            .find(|l| l.starts_with('{'))
            .unwrap_or("{}");
        let v: serde_json::Value = serde_json::from_str(line).unwrap();
        let l = &v["lateness_us"];
        let load = std::fs::read_to_string("/proc/loadavg").unwrap_or_default();
        println!(
            "tick lateness, {seconds} s at 1 kHz, {}: {} ticks, p50 {} µs, p99 {} µs, p99.9 {} \
             µs, max {} µs, {} ticks later than {} µs; {} field switches; real time {}; \
             hypervisor steal on {} {} ms; loadavg {}",
            if replanning {
                format!("with {} concurrent replans", latencies.len())
            } else {
                "no replanning".to_string()
            },
            v["ticks"],
            l["p50"],
            l["p99"],
            l["p999"],
            l["max"],
            v["late_ticks"],
            v["late_threshold_us"],
            v["switches"],
            v["realtime"]["policy"].as_str().unwrap_or("not requested"),
            v["steal_cpus"].as_str().unwrap_or("?"),
            v["steal_ms"],
            load.trim()
        );
        if replanning && !latencies.is_empty() {
            let (lo, med, hi) = stats(&mut latencies);
            let (plo, pmed, phi) = stats(&mut plans);
            println!(
                "replan end-to-end latency (request → haptic ticking on the new field), {scene}: \
                 min {lo:.1} / median {med:.1} / max {hi:.1} ms over {} replans; of which \
                 Planner::replan min {plo:.1} / median {pmed:.1} / max {phi:.1} ms",
                latencies.len()
            );
        }
    }
}

fn main() {
    if std::env::args().any(|a| a == "--list") {
        return;
    }
    ipc::quiet_logs();
    // HFGUIDE_IPC_BENCH_PARTS: publish, lateness (default both); HFGUIDE_IPC_BENCH_REALTIME:
    // 0 (normal scheduler), 1 (--realtime) or both (default).
    let parts =
        std::env::var("HFGUIDE_IPC_BENCH_PARTS").unwrap_or_else(|_| "publish,lateness".into());
    let rt = std::env::var("HFGUIDE_IPC_BENCH_REALTIME").unwrap_or_else(|_| "both".into());
    if parts.contains("publish") {
        publish_bench();
    }
    if !parts.contains("lateness") {
        return;
    }
    let seconds: f64 = std::env::var("HFGUIDE_IPC_BENCH_SECONDS")
        .ok()
        .and_then(|s| s.parse().ok())
        .unwrap_or(60.0);
    let scene = std::env::var("HFGUIDE_IPC_BENCH_SCENE")
        .unwrap_or_else(|_| "scenes/bench/window_6d_130k.toml".to_string());
    for realtime in [false, true] {
        if rt == "both" || (rt == "1") == realtime {
            lateness_bench(seconds, &scene, realtime);
        }
    }
}
