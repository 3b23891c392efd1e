//! Solver benchmarks on the HF1/HF2 systems of shipped scenes (set-up outside the timed
//! part: planning and assembly happen once per scene). Each timed iteration is a full
//! `setup + solve` from scratch, and every result is checked for validity once before
//! timing starts.
//!
//! `cargo bench --bench solvers` (all scenes) or `cargo bench --bench solvers -- bend`.

use std::path::Path;

use criterion::{criterion_group, criterion_main, BenchmarkId, Criterion};

use hfguide::bench::{run, BenchScene};
use hfguide::scene::Scene;
use hfguide::solvers::{by_name, SOLVER_NAMES};

const SCENES: &[&str] = &["scenes/bend_corridor.toml", "scenes/window_4d.toml"];

fn solvers(c: &mut Criterion) {
    for path in SCENES {
        let path = Path::new(env!("CARGO_MANIFEST_DIR")).join(path);
        let scene = Scene::load(&path).expect("shipped scene loads");
        let config = scene.planner.clone();
        let prepared = BenchScene::prepare(&scene, &config).expect("shipped scene plans");
        let params = config.solve_params();
        let mut group = c.benchmark_group(format!("{}", scene.name));
        group.sample_size(10);
        for problem in &prepared.problems {
            for &name in SOLVER_NAMES {
                let row = run(&prepared, problem, name, &params);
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
