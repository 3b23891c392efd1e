//! Shared-memory benchmarks (`cargo bench --bench ipc`):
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
//!    that 6-d scene (`HFGUIDE_IPC_BENCH_SCENE`, default scenes/bench/window_6d_130k.toml);
//! 4. with 2, in the same run and with the same settings, a baseline: a loop that does
//!    nothing per tick but wake on the same 1 ms deadlines with the same
//!    [`ipc::rt::Schedule`] (and spin), with the haptic loop's real-time setup
//!    ([`ipc::rt::RealtimeConfig`]: pinned to the same CPU, mlockall, SCHED_FIFO at the same
//!    priority, timer slack) under `--realtime`, and none without. It is this bench binary
//!    run again as a child process ([`BASELINE_ENV`]), before and after the haptic run
//!    without replanning and once more under the same replanning load as the haptic run with
//!    replans, so that late ticks the baseline shows too come from the machine (the
//!    hypervisor, the kernel), not from the haptic loop. Each window reports ticks,
//!    lateness p50 / p99 / p99.9 / max, ticks later than 1 ms and the hypervisor's steal time
//!    (`/proc/stat`, [`ipc::rt::steal_ms`]) on the loop's CPU during the loop and on all CPUs
//!    around the process; a table compares the windows.

use std::process::{Command, Stdio};
use std::time::{Duration, Instant};

use hfguide::field::Synthetic;
use hfguide::ipc::stats::TickStats;
use hfguide::ipc::{self, Names};

const BIN: &str = env!("CARGO_BIN_EXE_hfguide");

/// Set (to `SECONDS:REALTIME:CPU`), this bench binary runs the baseline loop and prints its
/// statistics as one JSON line instead of benchmarking.
const BASELINE_ENV: &str = "HFGUIDE_IPC_BENCH_BASELINE_CHILD";

/// Loop settings given to `hfguide haptic` and used by the baseline loop alike.
const RATE_HZ: f64 = 1000.0;
const SPIN_US: f64 = 200.0;
const LATE_US: f64 = 1000.0;
const PRIORITY: i32 = 80;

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
fn publish_rounds(field: &hfguide::field::FieldBuf, prepared: bool) {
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
        let sample = ipc::newest(&sub).expect("sample");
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

/// The baseline loop (in the child process): the haptic loop's schedule — the same
/// real-time setup, [`ipc::rt::Schedule`] with the same spin, the same lateness
/// statistics and catch-up rule — with nothing done per tick. Prints one JSON line.
fn baseline_child(spec: &str) {
    let parts: Vec<&str> = spec.split(':').collect();
    let seconds: f64 = parts[0].parse().expect("seconds");
    let realtime = parts[1] == "1";
    let cpu: usize = parts[2].parse().expect("cpu");
    let period = Duration::from_secs_f64(1.0 / RATE_HZ);
    let spin = Duration::from_secs_f64(SPIN_US * 1e-6);
    let mut stats = TickStats::new((LATE_US * 1e3) as u64);
    // As `hfguide haptic --realtime --cpu CPU`: buffers pre-faulted, then the setup, last.
    let report = realtime.then(|| {
        stats.prefault();
        let report = ipc::rt::RealtimeConfig {
            priority: PRIORITY,
            cpu: Some(cpu),
            mlock: true,
        }
        .apply();
        for step in report.refused() {
            eprintln!("baseline: --realtime: {}", step.detail);
        }
        report
    });
    let loop_cpu = ipc::rt::pinned_cpu();
    let steal_start = ipc::rt::steal_ms(loop_cpu);
    let start = Instant::now();
    let mut schedule = ipc::rt::Schedule::new(period, spin);
    loop {
        stats.record(schedule.wait());
        if start.elapsed().as_secs_f64() >= seconds {
            break;
        }
    }
    let wall = start.elapsed().as_secs_f64();
    let steal = steal_start
        .zip(ipc::rt::steal_ms(loop_cpu))
        .map(|(a, b)| b - a);
    let m = stats.summary();
    let value = serde_json::json!({
        "ticks": m.ticks,
        "seconds": wall,
        "late_ticks": m.late_ticks,
        "late_threshold_us": m.late_threshold_us,
        "lateness_us": {
            "p50": m.p50_us, "p99": m.p99_us, "p999": m.p999_us, "max": m.max_us,
            "mean": m.mean_us,
        },
        "steal_ms": steal,
        "steal_cpus": match loop_cpu {
            Some(c) => format!("CPU {c}"),
            None => "all CPUs".to_string(),
        },
        "realtime": report.map(|r| serde_json::json!({
            "granted": r.granted, "sched_fifo": r.sched_fifo, "policy": r.policy,
            "steps": r.steps,
        })),
    });
    println!("{value}");
}

/// One measured window: its label, the loop's exit statistics (JSON) and the steal time on
/// all CPUs around the process (ms).
struct Window {
    label: String,
    v: serde_json::Value,
    steal_all_ms: Option<f64>,
}

/// The last JSON line of a child's stdout.
fn last_json(out: &std::process::Output) -> serde_json::Value {
    let text = String::from_utf8_lossy(&out.stdout);
    let line = text
        .lines()
        .rev()
        .find(|l| l.starts_with('{'))
        .unwrap_or_else(|| {
            panic!(
                "no statistics from the loop (stdout {text:?}, stderr {:?})",
                String::from_utf8_lossy(&out.stderr)
            )
        });
    serde_json::from_str(line).unwrap()
}

/// Runs the baseline loop for `seconds` in a child process (this binary again); with
/// `replan`, replans of that instance run meanwhile as during the haptic run with replans.
fn baseline(seconds: f64, realtime: bool, cpu: &str, label: &str, replan: Option<&str>) -> Window {
    let steal0 = ipc::rt::steal_ms(None);
    let child = Command::new(std::env::current_exe().unwrap())
        .env(
            BASELINE_ENV,
            format!("{seconds}:{}:{cpu}", if realtime { 1 } else { 0 }),
        )
        .stdout(Stdio::piped())
        .stderr(Stdio::inherit())
        .spawn()
        .unwrap();
    let replans = replan.map(|name| replan_loop(name, seconds, Instant::now(), false).0.len());
    let out = child.wait_with_output().unwrap();
    let steal_all_ms = steal0.zip(ipc::rt::steal_ms(None)).map(|(a, b)| b - a);
    let w = Window {
        label: match replans {
            Some(n) => format!("{label}, {n} concurrent replans"),
            None => label.to_string(),
        },
        v: last_json(&out),
        steal_all_ms,
    };
    print_window(seconds, &w, "");
    w
}

/// Replans instance `name` in a loop (cycling through three goals of the 6-d scene) until 5
/// s before `seconds` after `start`: the end-to-end latencies and the plan times (ms) of the
/// replans that the haptic loop picked up (`haptic`), or, without a haptic loop, of every
/// successful one (`replan` then does not wait for a haptic loop to switch).
fn replan_loop(name: &str, seconds: f64, start: Instant, haptic: bool) -> (Vec<f64>, Vec<f64>) {
    let goals = [
        "0.85,0.7,0.3,0.3,0.3,0.3",
        "0.9,0.25,0.25,0.25,0.25,0.25",
        "0.8,0.3,0.7,0.3,0.6,0.3",
    ];
    let mut latencies = Vec::new();
    let mut plans = Vec::new();
    let mut k = 0;
    std::thread::sleep(Duration::from_millis(500));
    while start.elapsed().as_secs_f64() < seconds - 5.0 {
        let out = Command::new(BIN)
            .args([
                "replan",
                "--name",
                name,
                "--goal",
                goals[k % goals.len()],
                "--json",
            ])
            .args(if haptic {
                &[][..]
            } else {
                &["--haptic-timeout", "0"][..]
            })
            .output()
            .unwrap();
        k += 1;
        let text = String::from_utf8_lossy(&out.stdout);
        if let Some(line) = text.lines().find(|l| l.starts_with('{')) {
            let v: serde_json::Value = serde_json::from_str(line).unwrap();
            if v["ok"] == true && (v["haptic"] == true || !haptic) {
                latencies.push(v["latency_ms"].as_f64().unwrap());
                plans.push(v["plan_ms"].as_f64().unwrap());
            } else {
                println!("  replan: {line}");
            }
        }
    }
    (latencies, plans)
}

/// One line per window, in the format of the haptic runs.
fn print_window(seconds: f64, w: &Window, extra: &str) {
    let v = &w.v;
    let l = &v["lateness_us"];
    let load = std::fs::read_to_string("/proc/loadavg").unwrap_or_default();
    println!(
        "tick lateness, {seconds} s at 1 kHz, {}: {} ticks, p50 {} µs, p99 {} µs, p99.9 {} µs, \
         max {} µs, {} ticks later than {} µs;{extra} real time {}; hypervisor steal on {} {} \
         ms (all CPUs: {}); loadavg {}",
        w.label,
        v["ticks"],
        l["p50"],
        l["p99"],
        l["p999"],
        l["max"],
        v["late_ticks"],
        v["late_threshold_us"],
        v["realtime"]["policy"].as_str().unwrap_or("not requested"),
        v["steal_cpus"].as_str().unwrap_or("?"),
        v["steal_ms"],
        w.steal_all_ms
            .map(|s| format!("{s:.0} ms"))
            .unwrap_or_else(|| "?".into()),
        load.trim()
    );
}

/// The windows side by side.
fn print_table(windows: &[Window], mode: &str) {
    let steal_cpus = windows
        .first()
        .and_then(|w| w.v["steal_cpus"].as_str())
        .unwrap_or("loop CPU")
        .to_string();
    println!(
        "summary, {mode} (period 1 ms, sleep_until with {SPIN_US} µs spin; late: > {LATE_US} \
         µs):"
    );
    println!(
        "  {:<38} {:>7} {:>8} {:>8} {:>9} {:>10} {:>6} {:>15} {:>14}",
        "window",
        "ticks",
        "p50 µs",
        "p99 µs",
        "p99.9 µs",
        "max µs",
        "late",
        format!("steal {steal_cpus}"),
        "steal all CPUs"
    );
    let f = |x: &serde_json::Value| x.as_f64().map_or("?".into(), |x| format!("{x:.1}"));
    for w in windows {
        let l = &w.v["lateness_us"];
        println!(
            "  {:<38} {:>7} {:>8} {:>8} {:>9} {:>10} {:>6} {:>12} ms {:>11} ms",
            w.label,
            w.v["ticks"].to_string(),
            f(&l["p50"]),
            f(&l["p99"]),
            f(&l["p999"]),
            f(&l["max"]),
            w.v["late_ticks"].to_string(),
            w.v["steal_ms"]
                .as_f64()
                .map_or("?".into(), |x| format!("{x:.0}")),
            w.steal_all_ms.map_or("?".into(), |x| format!("{x:.0}")),
        );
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
    let (rate, spin, late, priority) = (
        RATE_HZ.to_string(),
        SPIN_US.to_string(),
        LATE_US.to_string(),
        PRIORITY.to_string(),
    );
    let mut haptic_extra: Vec<&str> = vec!["--rate", &rate, "--spin-us", &spin, "--late-us", &late];
    if realtime {
        serve_args.extend(["--avoid-cpu", &cpu]);
        haptic_extra.extend(["--realtime", "--cpu", &cpu, "--priority", &priority]);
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
    let mut windows = vec![baseline(
        seconds,
        realtime,
        &cpu,
        "baseline loop (before)",
        None,
    )];
    for replanning in [false, true] {
        let steal0 = ipc::rt::steal_ms(None);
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
        let (mut latencies, mut plans) = if replanning {
            replan_loop(&name, seconds, Instant::now(), true)
        } else {
            (Vec::new(), Vec::new())
        };
        let out = haptic.wait_with_output().unwrap();
        let steal_all_ms = steal0.zip(ipc::rt::steal_ms(None)).map(|(a, b)| b - a);
        let v = last_json(&out);
        let w = Window {
            label: if replanning {
                format!("haptic, {} concurrent replans", latencies.len())
            } else {
                "haptic, no replanning".to_string()
            },
            steal_all_ms,
            v,
        };
        print_window(
            seconds,
            &w,
            &format!(" {} field switches;", w.v["switches"]),
        );
        windows.push(w);
        if !replanning {
            windows.push(baseline(
                seconds,
                realtime,
                &cpu,
                "baseline loop (after)",
                None,
            ));
        }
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
    // The baseline under the same replanning load (the planner on the other CPU).
    windows.push(baseline(
        seconds,
        realtime,
        &cpu,
        "baseline loop",
        Some(&name),
    ));
    print_table(
        &windows,
        &if realtime {
            format!("--realtime --cpu {cpu}")
        } else {
            "normal scheduler".to_string()
        },
    );
}

fn main() {
    if let Ok(spec) = std::env::var(BASELINE_ENV) {
        baseline_child(&spec);
        return;
    }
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
