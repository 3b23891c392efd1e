//! Timings of the C API through the ABI, from a C program (`force_bench.c`, compiled here
//! with `cc -O2`), on a 6-d field of about 10^6 cells: `hfg_device_force` (median, p99.9)
//! and `hfg_update` when it takes a new generation (median). The field is planned in this
//! process (`HFG_BENCH_SCENE`, default `scenes/peg_in_hole.toml`) and published by a
//! publisher thread here as a new generation every `HFG_BENCH_PERIOD_MS` (default 400 ms,
//! longer than the reader's full validation). Baselines measured in the same run: the Rust
//! guidance called directly (`Guide::query` on the same field and device states) and
//! `hfg_update` without a new generation.
//!
//! `cargo bench -p hfguide-capi --bench capi`

use std::path::{Path, PathBuf};
use std::process::Command;
use std::sync::atomic::{AtomicBool, Ordering};
use std::sync::Arc;
use std::time::{Duration, Instant};

use hfguide::field::FieldBuf;
use hfguide::guidance::{Device, Forces, Guide, Hip};
use hfguide::ipc::{self, FieldPublisher, Names, Status};
use hfguide::plan::planner::Planner;
use hfguide::scene::Scene;

fn root() -> PathBuf {
    Path::new(env!("CARGO_MANIFEST_DIR"))
        .parent()
        .unwrap()
        .to_path_buf()
}

fn quantile(v: &mut [f64], q: f64) -> f64 {
    v.sort_by(f64::total_cmp);
    v[((v.len() - 1) as f64 * q).round() as usize]
}

/// Publishes `field` as generation 1, 2, ... every `period`, with a heartbeat, until `stop`.
fn publisher(
    names: Names,
    field: Arc<FieldBuf>,
    kind: u32,
    period: Duration,
    stop: Arc<AtomicBool>,
) {
    let node = ipc::node_without_signals(&names, "bench-serve").unwrap();
    let service = ipc::field_service(&node, &names).unwrap();
    let publisher = FieldPublisher::new(&service, field.as_bytes().len()).unwrap();
    publisher.prepare(field.as_bytes().len()).unwrap();
    let status = ipc::status_service(&node, &names)
        .unwrap()
        .publisher_builder()
        .create()
        .unwrap();
    let view = field.view().unwrap();
    let mut generation = 0;
    let mut next = Instant::now();
    let mut beats = 0;
    while !stop.load(Ordering::Acquire) {
        publisher.update_connections();
        if Instant::now() >= next {
            generation += 1;
            let meta = ipc::field_meta(1, generation, 0, kind, &view, 0.0);
            publisher.publish(&field, meta).unwrap();
            next += period;
        }
        beats += 1;
        let _ = status.send_copy(Status {
            serve_id: 1,
            generation,
            heartbeat: beats,
            unix_ns: ipc::unix_ns(),
            state: ipc::STATE_READY,
            ..Default::default()
        });
        std::thread::sleep(Duration::from_millis(20));
    }
}

fn main() {
    let scene_path =
        root().join(std::env::var("HFG_BENCH_SCENE").unwrap_or("scenes/peg_in_hole.toml".into()));
    let period = Duration::from_millis(
        std::env::var("HFG_BENCH_PERIOD_MS")
            .ok()
            .and_then(|s| s.parse().ok())
            .unwrap_or(1500),
    );
    let calls: usize = std::env::var("HFG_BENCH_CALLS")
        .ok()
        .and_then(|s| s.parse().ok())
        .unwrap_or(1_000_000);
    let scene = Scene::load(&scene_path).unwrap();
    let t = Instant::now();
    let mut planner = Planner::new(&scene, scene.planner.clone());
    let plan = planner.plan(&mut |_| {}).unwrap().into_plan().unwrap();
    let field =
        Arc::new(FieldBuf::from_plan(&scene.start, &scene.goal, planner.tree(), &plan).unwrap());
    drop(planner);
    let view = field.view().unwrap();
    let t_validate = Instant::now();
    view.validate().unwrap();
    let validate_ms = t_validate.elapsed().as_secs_f64() * 1e3;
    let t_sum = Instant::now();
    std::hint::black_box(ipc::block_checksum(view.as_bytes()));
    let checksum_ms = t_sum.elapsed().as_secs_f64() * 1e3;
    println!(
        "field: {} ({}-d), {} cells, {:.1} MB, planned in {:.1} s; validate {validate_ms:.1} ms, checksum {checksum_ms:.1} ms",
        scene.name,
        view.dimension(),
        view.len(),
        view.as_bytes().len() as f64 / 1e6,
        t.elapsed().as_secs_f64()
    );
    let kind = ipc::kind_code(&scene);

    // Baseline: the Rust guidance called directly, on the same kind of device states.
    let dev = Device::by_name("premium").unwrap();
    let meta = ipc::field_meta(1, 1, 0, kind, &view, 0.0);
    let guide = Guide::new(
        dev.clone(),
        ipc::servo::field_mapping(&dev, &meta, view.dimension()),
    );
    let mut state = guide.state();
    let mut forces = Forces::default();
    let mut rng = hfguide::rng::SplitMix::new(0x9e37);
    let mut w = [0.0f64; 6];
    let mut direct = Vec::with_capacity(calls);
    for _ in 0..calls {
        for k in 0..3 {
            w[k] = (w[k] + 2e-4 * (rng.unit() - 0.5)).clamp(-0.05, 0.05);
            w[3 + k] = 0.3 * (rng.unit() - 0.5);
        }
        let hip = Hip::from_workspace(&guide.mapping, &w, &[0.0; 6]);
        let a = Instant::now();
        guide.query(&view, &mut state, &hip, None, &mut forces);
        direct.push(a.elapsed().as_nanos() as f64);
        std::hint::black_box(&forces);
    }
    let direct_p50 = quantile(&mut direct, 0.5);
    let direct_p999 = quantile(&mut direct, 0.999);

    let names = Names::new(&format!("bench{}", std::process::id())).unwrap();
    let stop = Arc::new(AtomicBool::new(false));
    let pub_thread = {
        let (names, field, stop) = (names.clone(), Arc::clone(&field), Arc::clone(&stop));
        std::thread::spawn(move || publisher(names, field, kind, period, stop))
    };
    let exe = std::env::temp_dir().join(format!("hfg_force_bench_{}", std::process::id()));
    let lib_dir = std::env::current_exe()
        .unwrap()
        .parent()
        .unwrap()
        .parent()
        .unwrap()
        .to_path_buf();
    let cc = Command::new("cc")
        .args(["-std=c99", "-O2", "-Wall", "-Werror"])
        .arg("-I")
        .arg(root().join("include"))
        .arg(root().join("capi/benches/force_bench.c"))
        .arg("-o")
        .arg(&exe)
        // The bench profile leaves the shared library in deps/ unless a build uplifted it.
        .arg(format!("-L{}", lib_dir.join("deps").display()))
        .arg(format!("-L{}", lib_dir.display()))
        .arg("-lhfguide_capi")
        .arg(format!("-Wl,-rpath,{}", lib_dir.join("deps").display()))
        .arg(format!("-Wl,-rpath,{}", lib_dir.display()))
        .arg("-lm")
        .status()
        .unwrap();
    assert!(cc.success(), "cc force_bench.c failed");
    let seconds = (period.as_secs_f64() * 12.0).max(3.0);
    let out = Command::new(&exe)
        .args([&names.name, &calls.to_string(), &format!("{seconds}")])
        .output()
        .unwrap();
    stop.store(true, Ordering::Release);
    let _ = pub_thread.join();
    let _ = std::fs::remove_file(&exe);
    assert!(
        out.status.success(),
        "{}",
        String::from_utf8_lossy(&out.stderr)
    );
    let text = String::from_utf8_lossy(&out.stdout);
    let v: serde_json::Value = serde_json::from_str(text.lines().last().unwrap()).unwrap();
    let f = |k: &str| v[k].as_f64().unwrap_or(f64::NAN);
    println!("{v}");
    println!();
    println!(
        "| measure ({} cells, {}-d, premium) | median | p99.9 | baseline (same run) | ratio |",
        view.len(),
        view.dimension()
    );
    println!("|---|---|---|---|---|");
    println!(
        "| `hfg_device_force` from C ({} calls, {} active) | {:.0} ns | {:.0} ns | `Guide::query` direct: {direct_p50:.0} ns / {direct_p999:.0} ns | {:.2} / {:.2} |",
        f("calls"),
        f("active"),
        f("device_force_p50_ns"),
        f("device_force_p999_ns"),
        f("device_force_p50_ns") / direct_p50,
        f("device_force_p999_ns") / direct_p999,
    );
    println!(
        "| `hfg_update` taking a new generation ({} taken) | {:.0} ns | max {:.0} ns | `hfg_update` without one: {:.0} ns | {:.2} |",
        f("update_new_count"),
        f("update_new_p50_ns"),
        f("update_new_max_ns"),
        f("update_same_p50_ns"),
        f("update_new_p50_ns") / f("update_same_p50_ns"),
    );
    println!(
        "| reader thread per generation (off the tick path) | validate {validate_ms:.1} ms + checksum {checksum_ms:.1} ms | | | |"
    );
}
