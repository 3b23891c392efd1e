//! Solver benchmarks on the HF1/HF2 systems of shipped scenes (set-up outside the timed
//! part: planning and assembly happen once per scene). Each timed iteration is a full
//! `setup + solve` from scratch, and every result is checked for validity once before
//! timing starts.
//!
//! `cargo bench --bench solvers` (all scenes) or `cargo bench --bench solvers -- bend`;
//! the 6-d scene (1.3·10^5 leaves) skips the direct solvers.

use std::path::Path;

use criterion::{criterion_group, criterion_main, BenchmarkId, Criterion};

use hfguide::report::bench::{run_with, BenchScene};
use hfguide::scene::Scene;
use hfguide::solvers::{by_name, SOLVER_NAMES};

const SCENES: &[&str] = &[
    "scenes/bend_corridor.toml",
    "scenes/window_4d.toml",
    "scenes/bench/window_6d_130k.toml",
];

/// Direct factors of 6-d systems this size take seconds each (fill-in): left to
/// `hfguide bench`, which runs them once.
fn affordable(name: &str, dimension: usize, cells: usize) -> bool {
    let direct = matches!(name, "cholesky" | "ldlt");
    !(direct && dimension > 4 && cells > 50_000)
}

fn solvers(c: &mut Criterion) {
    for path in SCENES {
        let path = Path::new(env!("CARGO_MANIFEST_DIR")).join(path);
        let scene = Scene::load(&path).expect("shipped scene loads");
        let config = scene.planner.clone();
        let prepared = BenchScene::prepare(&scene, &config).expect("shipped scene plans");
        let params = config.solve_params();
        let mut group = c.benchmark_group(scene.name.to_string());
        group.sample_size(10);
        for problem in &prepared.problems {
            let reference = prepared.reference(problem, &params);
            for &name in SOLVER_NAMES {
                if !affordable(name, scene.dimension, prepared.cells) {
                    continue;
                }
                let row = run_with(&prepared, problem, name, &params, &reference);
                assert!(
                    row.valid,
                    "{} {} with {name}: invalid field ({:?})",
                    scene.name, row.field, row.error
                );
                let a = &problem.system.matrix;
                group.bench_function(BenchmarkId::new(format!("{}", problem.field), name), |b| {
                    let mut x = vec![0.0; a.n()];
                    b.iter(|| {
                        let mut solver = by_name(name, params.clone()).expect("known solver");
                        solver.setup(a).expect("setup");
                        x.iter_mut().for_each(|v| *v = 0.0);
                        solver.solve(a, &problem.system.rhs, &mut x).expect("solve")
                    })
                });
            }
        }
        group.finish();
    }
}

criterion_group!(benches, solvers);
criterion_main!(benches);
