//! The alternating loop of the paper: when the roadmap cannot connect the channel, the
//! channel's cells are refined and HF1 recomputed, until a path is found or the
//! resolution is exhausted.

use std::path::Path;

use hfguide::planner::{Outcome, Planner};
use hfguide::scene::Scene;

const WALL: &str = r#"
kind = "cspace"
name = "wall-with-slot"
dimension = 2
start = [0.1, 0.5]
goal = [0.9, 0.5]

[planner]
max_level = 7
min_level = 1
samples_per_cell = 4
jitter = false
# Never split for inhomogeneity: only the roadmap's failures drive the refinement.
split_transparency = 0.0

[[obstacle]]
min = [0.48, 0.0]
max = [0.52, 0.7]
[[obstacle]]
min = [0.48, 0.74]
max = [0.52, 1.0]
"#;

fn inside_wall(q: &[f64]) -> bool {
    let hit = |lo: [f64; 2], hi: [f64; 2]| (0..2).all(|i| lo[i] <= q[i] && q[i] <= hi[i]);
    hit([0.48, 0.0], [0.52, 0.7]) || hit([0.48, 0.74], [0.52, 1.0])
}

#[test]
fn roadmap_failures_refine_the_channel_until_the_slot_is_found() {
    let scene = Scene::parse(WALL, Path::new("wall.toml")).unwrap();
    let mut planner = Planner::new(&scene, scene.planner.clone());
    let plan = match planner.plan(&mut |_| {}).unwrap() {
        Outcome::Solved(plan) => plan,
        other => panic!("{other:?}"),
    };
    assert!(
        plan.stats.rounds > 1,
        "solved without refinement: {} rounds",
        plan.stats.rounds
    );
    let path = &plan.route.path;
    assert_eq!(path[0], scene.start);
    assert_eq!(path[path.len() - 1], scene.goal);
    for w in path.windows(2) {
        for k in 0..=20_000 {
            let t = k as f64 / 20_000.0;
            let q = [
                w[0][0] + t * (w[1][0] - w[0][0]),
                w[0][1] + t * (w[1][1] - w[0][1]),
            ];
            assert!(!inside_wall(&q), "path point {q:?} inside the wall");
        }
    }
    // The path goes through the slot.
    assert!(
        path.iter().any(|q| q[1] > 0.7 && q[1] < 0.74)
            || path.windows(2).any(|w| {
                let t = (0.5 - w[0][0]) / (w[1][0] - w[0][0]);
                (0.0..=1.0).contains(&t) && {
                    let y = w[0][1] + t * (w[1][1] - w[0][1]);
                    y > 0.7 && y < 0.74
                }
            })
    );
}

#[test]
fn a_slot_narrower_than_the_finest_cells_is_reported_unreachable() {
    let narrow = WALL
        .replace("max_level = 7", "max_level = 4")
        .replace("min = [0.48, 0.74]", "min = [0.48, 0.705]");
    let scene = Scene::parse(&narrow, Path::new("narrow.toml")).unwrap();
    let mut planner = Planner::new(&scene, scene.planner.clone());
    match planner.plan(&mut |_| {}).unwrap() {
        Outcome::Unreachable(why) => assert!(why.contains("max_level = 4"), "{why}"),
        other => panic!("expected unreachable, got {other:?}"),
    }
}
