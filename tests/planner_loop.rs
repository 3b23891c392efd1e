//! The alternating loop of the paper: when the roadmap cannot connect the channel, the
//! channel's cells are refined and HF1 recomputed, until a path is found or the
//! resolution is exhausted.

use std::path::Path;

use hfguide::plan::planner::{Outcome, Planner};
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
# Never split for inhomogeneity, nor densify the stuck cells: only the roadmap's failures
# drive the refinement.
split_transparency = 0.0
densify = false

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

/// The path runs from start to goal, no point of it lies in the wall, and it crosses the
/// wall through the slot.
fn assert_through_the_slot(scene: &Scene, path: &[Vec<f64>]) {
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

fn solve(scene: &Scene) -> Box<hfguide::plan::Plan> {
    let mut planner = Planner::new(scene, scene.planner.clone());
    match planner.plan(&mut |_| {}).unwrap() {
        Outcome::Solved(plan) => plan,
        other => panic!("{other:?}"),
    }
}

#[test]
fn roadmap_failures_refine_the_channel_until_the_slot_is_found() {
    let scene = Scene::parse(WALL, Path::new("wall.toml")).unwrap();
    let plan = solve(&scene);
    assert!(
        plan.stats.rounds > 1,
        "solved without refinement: {} rounds",
        plan.stats.rounds
    );
    assert_eq!(plan.stats.densified, 0);
    assert_through_the_slot(&scene, &plan.route.path);
}

/// With densifying (the default), the two coarse cells the first roadmap gets stuck
/// between draw more samples, and one of them lands in the slot: the same channel then
/// connects, in the first round, without a split.
#[test]
fn stuck_cells_that_draw_more_samples_find_the_slot_without_a_split() {
    let scene = Scene::parse(&WALL.replace("densify = false", ""), Path::new("wall.toml")).unwrap();
    let plan = solve(&scene);
    assert_eq!(plan.stats.rounds, 1);
    assert!(plan.stats.densified > 0);
    assert_eq!(plan.stats.cells, 4, "the tree was split");
    assert_through_the_slot(&scene, &plan.route.path);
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

/// Plans `text` and checks the path against `boxes` densely.
fn plans_around(text: &str, boxes: &[([f64; 2], [f64; 2])]) {
    let scene = Scene::parse(text, Path::new("regression.toml")).unwrap();
    let mut planner = Planner::new(&scene, scene.planner.clone());
    let plan = match planner.plan(&mut |_| {}).unwrap() {
        Outcome::Solved(plan) => plan,
        other => panic!("{other:?}"),
    };
    let path = &plan.route.path;
    assert_eq!(
        (&path[0], &path[path.len() - 1]),
        (&scene.start, &scene.goal)
    );
    for w in path.windows(2) {
        for k in 0..=100_000 {
            let t = k as f64 / 100_000.0;
            let q = [
                w[0][0] + t * (w[1][0] - w[0][0]),
                w[0][1] + t * (w[1][1] - w[0][1]),
            ];
            assert!(
                !boxes
                    .iter()
                    .any(|(lo, hi)| (0..2).all(|i| lo[i] <= q[i] && q[i] <= hi[i])),
                "path point {q:?} inside an obstacle"
            );
        }
    }
}

/// When the short gap is blocked by a thin bar, closing cells must
/// not also close the narrow gap that is passable.
#[test]
fn closing_a_blocked_gap_keeps_the_other_gap_open() {
    let boxes = [
        ([0.0, 0.45], [0.3, 0.55]),
        ([0.5, 0.45], [0.806, 0.55]),
        ([0.8115, 0.45], [1.0, 0.55]),
        ([0.3, 0.496], [0.5, 0.504]),
    ];
    let mut text =
        String::from("kind = \"cspace\"\ndimension = 2\nstart = [0.4, 0.2]\ngoal = [0.4, 0.8]\n");
    for (lo, hi) in &boxes {
        text += &format!("[[obstacle]]\nmin = {lo:?}\nmax = {hi:?}\n");
    }
    plans_around(&text, &boxes);
}

/// A bar thinner than the samples' spacing leaves cells that look
/// fully free; the roadmap's failure there must close them, not end in "unreachable".
#[test]
fn a_bar_thinner_than_the_sample_spacing_is_gone_around() {
    let boxes = [
        ([0.0, 0.45], [0.4, 0.55]),
        ([0.6, 0.45], [0.9, 0.55]),
        ([0.4, 0.4995], [0.6, 0.5005]),
    ];
    let mut text =
        String::from("kind = \"cspace\"\ndimension = 2\nstart = [0.5, 0.2]\ngoal = [0.5, 0.8]\n");
    for (lo, hi) in &boxes {
        text += &format!("[[obstacle]]\nmin = {lo:?}\nmax = {hi:?}\n");
    }
    plans_around(&text, &boxes);
}
