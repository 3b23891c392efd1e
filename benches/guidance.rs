//! Guidance query cost (paper section 4; issue: median < 1 µs, p99.9 < 10 µs on a field of
//! ≥ 10^6 cells, zero allocations — the latter in tests/guidance_alloc.rs).
//!
//! Fields are built synthetically outside the timed part: a 2-d field of ~1.1·10^6 cells
//! (levels 10–11) and a 6-d field of ~1.3·10^6 cells (levels 3–4), each with a channel,
//! a path and box obstacles. Two HIP workloads: a smooth trajectory (what a 1 kHz loop
//! sees: the cell is found next to the last one) and uniformly random points (every query
//! a full binary search, the trackers re-locating). After criterion, a plain timing loop
//! over 10^6 single queries reports median, p99, p99.9 and max, which criterion does not.
//!
//! The `render` group times the device mapping alone (`Mapping::render`) on the TX-90
//! fixture's joint space (Jacobian, smallest singular value, damped least squares, task
//! frame) against a 6-d point mapping, as a ratio in the same run.
//!
//! Run: `cargo bench --bench guidance` (add `-- --quick` for a short criterion run).

use std::hint::black_box;
use std::time::Instant;

use criterion::Criterion;
use hfguide::field::{FieldBuf, FieldView, Synthetic};
use hfguide::guidance::{
    BoxPenetration, Device, Forces, Guide, Hip, Mapping, PenetrationModel, Rendered,
};
use hfguide::rng::SplitMix;
use hfguide::space::boxes::AaBox;

struct Case {
    name: String,
    field: FieldBuf,
    guide: Guide,
    pen: BoxPenetration,
    trajectory: Vec<Hip>,
    random: Vec<Hip>,
}

fn case(d: usize) -> Case {
    let (coarse, fine, band, split) = if d == 2 {
        (10, 11, 0.02, 0.0)
    } else {
        (3, 4, 0.12, 0.05)
    };
    let t = Instant::now();
    let field = Synthetic {
        dimension: d,
        coarse,
        fine,
        band,
        random_split: split,
        seed: 1,
        start: vec![0.1; d],
        goal: vec![0.9; d],
    }
    .build()
    .expect("synthetic field");
    let view = field.view().expect("view");
    assert!(view.len() >= 1_000_000, "{} cells", view.len());
    eprintln!(
        "{d}-d field: {} cells, {} adjacencies, {:.1} MB, built in {:.1} s",
        view.len(),
        view.header().adjacency,
        view.as_bytes().len() as f64 / 1e6,
        t.elapsed().as_secs_f64()
    );
    let boxes: Vec<AaBox> = (0..4)
        .map(|k| {
            let lo = 0.15 + 0.18 * k as f64;
            AaBox {
                min: vec![lo; d],
                max: vec![lo + 0.05; d],
            }
        })
        .collect();
    let pen = BoxPenetration::new(d, &boxes, true);
    let device = Device::premium();
    let mapping = if d == 6 {
        Mapping::rigid(&device)
    } else {
        Mapping::point(&device, d)
    };
    let guide = Guide::new(device, mapping);
    let mut rng = SplitMix(42);
    let n = 1 << 16;
    // A smooth walk: ~1 mm per tick at the Omni's scale, reflecting at the cube's faces.
    let mut x: Vec<f64> = vec![0.5; d];
    let mut v: Vec<f64> = (0..d).map(|_| rng.unit() - 0.5).collect();
    let mut trajectory = Vec::with_capacity(n);
    for _ in 0..n {
        for k in 0..d {
            v[k] = 0.98 * v[k] + 0.02 * (rng.unit() - 0.5);
            x[k] += 0.004 * v[k];
            if !(0.0..=1.0).contains(&x[k]) {
                v[k] = -v[k];
                x[k] = x[k].clamp(0.0, 1.0);
            }
        }
        let mut h = Hip::at(&x);
        h.velocity[..d].copy_from_slice(&v);
        trajectory.push(h);
    }
    let random = (0..n)
        .map(|_| {
            let p: Vec<f64> = (0..d).map(|_| rng.unit()).collect();
            Hip::at(&p)
        })
        .collect();
    Case {
        name: format!("{d}d-{}", view.len()),
        field,
        guide,
        pen,
        trajectory,
        random,
    }
}

fn check(view: &FieldView, hip: &Hip, out: &Forces) {
    let d = view.dimension();
    assert!(out.wrench.iter().all(|w| w.is_finite()));
    let c = out.cell as usize;
    let mut centre = [0.0; 8];
    view.center(c, &mut centre);
    for k in 0..d {
        let x = hip.position[k].clamp(0.0, 1.0 - 1e-12);
        assert!((x - centre[k]).abs() <= 0.5 * view.side(c) + 1e-12);
    }
}

fn percentiles(label: &str, c: &Case, hips: &[Hip]) {
    let view = c.field.view().expect("view");
    let mut state = c.guide.state();
    let mut out = Forces::default();
    let pen = &c.pen as &dyn PenetrationModel;
    let runs = 1_000_000;
    let mut ns = Vec::with_capacity(runs);
    // Warm-up.
    for h in hips.iter().take(10_000) {
        c.guide.query(&view, &mut state, h, Some(pen), &mut out);
    }
    let overhead = {
        let mut o = Vec::with_capacity(10_000);
        for _ in 0..10_000 {
            let t = Instant::now();
            o.push(t.elapsed().as_nanos() as u64);
        }
        o.sort_unstable();
        o[o.len() / 2]
    };
    for k in 0..runs {
        let h = &hips[k % hips.len()];
        let t = Instant::now();
        c.guide
            .query(&view, &mut state, black_box(h), Some(pen), &mut out);
        let e = t.elapsed().as_nanos() as u64;
        black_box(&out);
        ns.push(e);
        if k % 4096 == 0 {
            check(&view, h, &out);
        }
    }
    ns.sort_unstable();
    let q = |p: f64| ns[((ns.len() as f64 * p) as usize).min(ns.len() - 1)];
    println!(
        "{:<28} own loop, {runs} queries: median {} ns, p99 {} ns, p99.9 {} ns, max {} ns (timer overhead ~{overhead} ns, included)",
        format!("{}/{label}", c.name),
        q(0.5),
        q(0.99),
        q(0.999),
        ns[ns.len() - 1]
    );
}

/// `Mapping::render` on the TX-90 fixture against a 6-d point mapping.
fn render(criterion: &mut Criterion) {
    let path = concat!(env!("CARGO_MANIFEST_DIR"), "/scenes/tx90_fixture.toml");
    let scene = hfguide::scene::Scene::load(std::path::Path::new(path)).expect("fixture");
    let device = Device::premium();
    let robot = hfguide::sim::mapping::for_scene(&scene, &device).expect("mapping");
    let point = Mapping::point(&device, 6);
    let mut rng = SplitMix::new(3);
    let samples: Vec<([f64; 6], [f64; 6])> = (0..64)
        .map(|_| {
            let mut at = [0.0; 6];
            let mut f = [0.0; 6];
            for k in 0..6 {
                at[k] = rng.unit();
                f[k] = rng.range(-1.0, 1.0);
            }
            (at, f)
        })
        .collect();
    let mut group = criterion.benchmark_group("render");
    for (label, mapping) in [("point-6d", &point), ("robot-tx90", &robot)] {
        let mut out = Rendered::default();
        let mut k = 0usize;
        group.bench_function(label, |b| {
            b.iter(|| {
                let (at, f) = &samples[k & 63];
                k += 1;
                mapping.render(black_box(f), black_box(at), &mut out);
                black_box(out.wrench[0])
            })
        });
    }
    group.finish();
}

fn main() {
    let cases = [case(2), case(6)];
    let mut criterion = Criterion::default().configure_from_args();
    render(&mut criterion);
    for c in &cases {
        let view = c.field.view().expect("view");
        let pen = &c.pen as &dyn PenetrationModel;
        let mut group = criterion.benchmark_group(format!("guidance/{}", c.name));
        for (label, hips) in [("trajectory", &c.trajectory), ("random", &c.random)] {
            let mut state = c.guide.state();
            let mut out = Forces::default();
            let mut k = 0usize;
            group.bench_function(format!("query/{label}"), |b| {
                b.iter(|| {
                    let h = &hips[k & (hips.len() - 1)];
                    k += 1;
                    c.guide
                        .query(&view, &mut state, black_box(h), Some(pen), &mut out);
                    black_box(out.wrench[0])
                })
            });
            // A filtered run (`-- render`) never calls the closure: nothing to check.
            if k > 0 {
                check(&view, &hips[(k - 1) & (hips.len() - 1)], &out);
            }
        }
        let mut k = 0usize;
        group.bench_function("locate/random", |b| {
            b.iter(|| {
                let h = &c.random[k & (c.random.len() - 1)];
                k += 1;
                black_box(view.locate(black_box(&h.position[..view.dimension()])))
            })
        });
        group.finish();
    }
    criterion.final_summary();
    for c in &cases {
        percentiles("trajectory", c, &c.trajectory);
        percentiles("random", c, &c.random);
    }
}
