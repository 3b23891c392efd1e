//! Replanning against planning from scratch, in the same run (the replan's cost as a
//! fraction of the cold plan's is what a goal change costs the operator).
//!
//! On `scenes/bench/window_6d_130k.toml`: `cold` plans the scene from scratch at its own
//! settings; `replan` times one goal change on a planner that has planned it, alternating
//! between two goals of `scenes/bench/window_6d_130k_goals.txt` whose channels the roadmap
//! follows at once (one round each: HF1 by one Green's-function solve, the roadmap, HF2);
//! `replan-within-cell` alternates between the scene's goal and that goal moved within its
//! cell (the same channel: the last fields solve both systems, and only the roadmap and the
//! fields' checks run). The goals are checked to plan in one round before timing starts.
//! `replan-sequential` is `replan` with HF1, the roadmap and HF2 one after the other instead
//! of side by side ([`Planner::set_overlap`]): what a second core saves.
//!
//! Run: `cargo bench --bench replan`.

use std::path::Path;

use criterion::{criterion_group, criterion_main, Criterion};

use hfguide::plan::planner::{Outcome, Planner};
use hfguide::scene::Scene;

const SCENE: &str = "scenes/bench/window_6d_130k.toml";
/// The scene's own goal and one beside it (unit-cube coordinates).
const GOALS: [[f64; 6]; 2] = [
    [0.9, 0.25, 0.25, 0.25, 0.25, 0.25],
    [0.8, 0.3, 0.7, 0.3, 0.6, 0.3],
];
/// The scene's own goal and that goal moved within its cell.
const WITHIN_CELL: [[f64; 6]; 2] = [
    [0.9, 0.25, 0.25, 0.25, 0.25, 0.25],
    [0.905, 0.252, 0.251, 0.251, 0.251, 0.251],
];

/// The rounds of a plan that must have succeeded.
fn solved(outcome: Outcome) -> usize {
    match outcome.into_plan() {
        Ok(plan) => plan.stats.rounds,
        Err(why) => panic!("{SCENE}: {why}"),
    }
}

fn replan(c: &mut Criterion) {
    let scene = Scene::load(&Path::new(env!("CARGO_MANIFEST_DIR")).join(SCENE))
        .expect("shipped scene loads");
    let mut group = c.benchmark_group(scene.name.to_string());
    group.sample_size(10);
    group.bench_function("cold", |b| {
        b.iter(|| {
            let mut planner = Planner::new(&scene, scene.planner.clone());
            solved(planner.plan(&mut |_| {}).expect("plans"))
        })
    });
    let mut planner = Planner::new(&scene, scene.planner.clone());
    solved(planner.plan(&mut |_| {}).expect("plans"));
    for (name, goals, overlap) in [
        ("replan", GOALS, true),
        ("replan-sequential", GOALS, false),
        ("replan-within-cell", WITHIN_CELL, true),
    ] {
        planner.set_overlap(overlap);
        for goal in goals.iter().chain(&goals) {
            let rounds = solved(planner.replan(goal, &mut |_| {}).expect("replans"));
            assert_eq!(rounds, 1, "goal {goal:?} needs refinement");
        }
        let mut next = 0;
        group.bench_function(name, |b| {
            b.iter(|| {
                next = 1 - next;
                solved(planner.replan(&goals[next], &mut |_| {}).expect("replans"))
            })
        });
    }
    group.finish();
}

criterion_group!(benches, replan);
criterion_main!(benches);
