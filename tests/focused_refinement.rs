//! Refinement that follows the channel: the tree is fine only where a channel needed it,
//! the fields on that uneven tree are valid, a window that only free finest cells cross
//! is found, the cell budget stops the planner before a split would exceed it, a stuck
//! coarse cell is sampled densely before it is split, and plans are reproducible to the
//! byte.

mod common;

use std::path::Path;

use hfguide::plan::config::{PlannerConfig, Refinement};
use hfguide::plan::harmonic::{check_descent_everywhere, descend};
use hfguide::plan::planner::{coarse_level, Outcome, Plan, Planner};
use hfguide::plan::system::{equation_residual, Role};
use hfguide::report::plan_json::PlanRecord;
use hfguide::scene::Scene;
use hfguide::space::MAX_DIM;

type Boxes = Vec<(Vec<f64>, Vec<f64>)>;

fn scene_text(d: usize, start: &[f64], goal: &[f64], planner: &str, boxes: &Boxes) -> String {
    let mut text = format!(
        "kind = \"cspace\"\nname = \"focused\"\ndimension = {d}\nstart = {start:?}\n\
         goal = {goal:?}\n\n[planner]\n{planner}\n"
    );
    for (lo, hi) in boxes {
        text += &format!("[[obstacle]]\nmin = {lo:?}\nmax = {hi:?}\n");
    }
    text
}

fn solve(scene: &Scene, config: PlannerConfig) -> (Planner<'_>, Box<Plan>) {
    let mut planner = Planner::new(scene, config);
    match planner.plan(&mut |_| {}).unwrap() {
        Outcome::Solved(plan) => (planner, plan),
        other => panic!("{other:?}"),
    }
}

fn inside(boxes: &Boxes, q: &[f64]) -> bool {
    boxes.iter().any(|(lo, hi)| {
        q.iter()
            .zip(lo.iter().zip(hi))
            .all(|(&x, (&a, &b))| a <= x && x <= b)
    })
}

/// The path runs from start to goal exactly, and no point of its straight segments, at a
/// spacing far below the cells', lies in an obstacle box.
fn assert_path_free(scene: &Scene, plan: &Plan, boxes: &Boxes) {
    let path = &plan.route.path;
    assert_eq!(path[0], scene.start);
    assert_eq!(path[path.len() - 1], scene.goal);
    for w in path.windows(2) {
        for q in common::segment_points(&w[0], &w[1], 20_000) {
            assert!(!inside(boxes, &q), "path point {q:?} inside an obstacle");
        }
    }
}

/// Eq. 4-6 hold for both fields over the whole (uneven) tree, steepest descent on HF1
/// leads from the start's cell to the goal's, and on HF2 from every connected free cell.
fn assert_fields_valid(scene: &Scene, planner: &Planner, plan: &Plan) {
    let (graph, t, boundary) = (
        planner.graph(),
        &plan.transparency,
        planner.config().boundary,
    );
    for field in [&plan.hf1, &plan.hf2] {
        let (violation, cell) = equation_residual(graph, t, &field.roles, boundary, &field.values);
        assert!(
            violation <= 1e-9,
            "eq. 4-6 violated by {violation:e} at {cell:?}"
        );
    }
    let tree = planner.tree();
    let start = tree.locate(&scene.start);
    let path = descend(graph, &plan.hf1.values, &plan.hf1.roles, start).unwrap();
    let last = *path.last().unwrap() as usize;
    assert_eq!(plan.hf1.roles[last], Role::Low);
    assert_eq!(last, tree.locate(planner.goal()));
    check_descent_everywhere(graph, &plan.hf2.values, &plan.hf2.roles).unwrap();
}

/// A wall with a slot between start and goal, and an obstacle in a far corner.
fn wall_and_far_box() -> Boxes {
    vec![
        (vec![0.48, 0.0], vec![0.52, 0.6]),
        (vec![0.48, 0.602], vec![0.52, 1.0]),
        (vec![0.03, 0.81], vec![0.18, 0.97]),
    ]
}

#[test]
fn far_from_the_channel_the_tree_stays_coarse_and_the_fields_are_valid() {
    let boxes = wall_and_far_box();
    let text = scene_text(2, &[0.3, 0.3], &[0.7, 0.3], "max_level = 9", &boxes);
    let scene = Scene::parse(&text, Path::new("far.toml")).unwrap();
    let (planner, plan) = solve(&scene, scene.planner.clone());
    assert_path_free(&scene, &plan, &boxes);
    assert_fields_valid(&scene, &planner, &plan);
    let tree = planner.tree();
    let coarse = coarse_level(2, planner.config());
    assert!(coarse < 9);
    let mut deepest_far = 0;
    for id in 0..tree.leaf_count() {
        let (lo, s) = (tree.cell_min(id), tree.cell_size(id));
        let level = tree.leaf(id).level;
        // Cells that meet the far box (which no channel comes near).
        if lo[0] < 0.18 && lo[0] + s > 0.03 && lo[1] < 0.97 && lo[1] + s > 0.81 {
            deepest_far = deepest_far.max(level);
        }
    }
    assert!(
        deepest_far <= coarse,
        "cells at the far box reach level {deepest_far}, beyond the coarse level {coarse}"
    );
}

/// A 6-d slab x0 in [0.4, 0.6] whose window is one level-3 cell wide in the five other
/// axes ([0.625, 0.75]^5): the slab's cells next to the window are mixed at every level,
/// and only free level-3 cells lead through it.
fn slab_window() -> Boxes {
    let mut boxes = Vec::new();
    for axis in 1..6 {
        for upper in [false, true] {
            let (mut lo, mut hi) = (
                vec![0.4, 0.0, 0.0, 0.0, 0.0, 0.0],
                vec![0.6, 1.0, 1.0, 1.0, 1.0, 1.0],
            );
            if upper {
                lo[axis] = 0.75;
            } else {
                hi[axis] = 0.625;
            }
            boxes.push((lo, hi));
        }
    }
    boxes
}

/// With either refinement: the default one slides along the slab a coarse cell per round,
/// the rings search around the channel.
#[test]
fn a_six_d_slab_window_one_finest_cell_wide_plans_at_max_level_3() {
    let boxes = slab_window();
    let start = [0.1, 0.25, 0.25, 0.25, 0.25, 0.25];
    let goal = [0.9, 0.25, 0.25, 0.25, 0.25, 0.25];
    for refinement in ["stuck-face", "rings"] {
        let planner = format!("max_level = 3\nrefinement = \"{refinement}\"");
        let text = scene_text(6, &start, &goal, &planner, &boxes);
        let scene = Scene::parse(&text, Path::new("slab.toml")).unwrap();
        slab_window_plan_crosses_the_window(&scene, &boxes);
    }
}

fn slab_window_plan_crosses_the_window(scene: &Scene, boxes: &Boxes) {
    let (planner, plan) = solve(scene, scene.planner.clone());
    assert_path_free(scene, &plan, boxes);
    assert_fields_valid(scene, &planner, &plan);
    // The path crosses the slab inside the window.
    let crossing = plan.route.path.windows(2).find_map(|w| {
        let t = (0.5 - w[0][0]) / (w[1][0] - w[0][0]);
        (0.0..=1.0).contains(&t).then(|| {
            (1..6)
                .map(|i| w[0][i] + t * (w[1][i] - w[0][i]))
                .collect::<Vec<_>>()
        })
    });
    let crossing = crossing.expect("the path crosses x0 = 0.5");
    assert!(
        crossing.iter().all(|&x| x > 0.625 && x < 0.75),
        "{crossing:?}"
    );
}

#[test]
fn the_cell_budget_stops_the_planner_before_a_split_exceeds_it() {
    let boxes = slab_window();
    let start = [0.1, 0.25, 0.25, 0.25, 0.25, 0.25];
    let goal = [0.9, 0.25, 0.25, 0.25, 0.25, 0.25];
    // Without walls the channel slides along the slab towards the window one cell a round
    // (with them, the first channel goes straight to the window and no budget runs out).
    let options = "max_level = 3\nmax_cells = 20000\nwalls = false";
    let text = scene_text(6, &start, &goal, options, &boxes);
    let scene = Scene::parse(&text, Path::new("budget.toml")).unwrap();
    let mut planner = Planner::new(&scene, scene.planner.clone());
    match planner.plan(&mut |_| {}).unwrap() {
        Outcome::BudgetExhausted(why) => assert!(why.contains("max_cells = 20000"), "{why}"),
        other => panic!("expected the cell budget to run out, got {other:?}"),
    }
    assert!(
        planner.tree().leaf_count() <= 20_000,
        "{} leaves",
        planner.tree().leaf_count()
    );
}

fn record_bytes(scene: &Scene) -> String {
    let (planner, plan) = solve(scene, scene.planner.clone());
    let record = PlanRecord::new(scene, planner.tree(), &plan, false);
    serde_json::to_string_pretty(&record).unwrap()
}

#[test]
fn plans_are_byte_identical_across_runs() {
    let boxes = wall_and_far_box();
    let text = scene_text(2, &[0.3, 0.3], &[0.7, 0.3], "max_level = 9", &boxes);
    let plane = Scene::parse(&text, Path::new("far.toml")).unwrap();
    let six = Scene::load(
        &Path::new(env!("CARGO_MANIFEST_DIR"))
            .join("scenes")
            .join("bench")
            .join("window_6d_6k.toml"),
    )
    .unwrap();
    for scene in [&plane, &six] {
        let first = record_bytes(scene);
        assert!(first.contains("\"checks\""));
        assert_eq!(first, record_bytes(scene), "{}", scene.name);
    }
}

/// With 32 or 48 samples per cell the medium peg's channel gets stuck again and again
/// where earlier rounds were stuck; the rings searched around such a round add at most a
/// tenth of the tree, so the tree grows geometrically at most and the peg still plans,
/// with valid fields and within a tenth of `max_cells`.
#[test]
fn the_medium_peg_plans_with_fewer_samples_per_cell_within_a_tenth_of_the_budget() {
    let path = Path::new(env!("CARGO_MANIFEST_DIR")).join("scenes/peg_se3.toml");
    for samples in [32, 48] {
        let mut scene = Scene::load(&path).unwrap();
        scene.planner.samples_per_cell = samples;
        scene.planner.jitter = Some(3);
        let (planner, plan) = solve(&scene, scene.planner.clone());
        assert_fields_valid(&scene, &planner, &plan);
        let leaves = planner.tree().leaf_count();
        assert!(
            leaves * 10 < scene.planner.max_cells,
            "{samples} samples per cell: {leaves} leaves"
        );
    }
}

/// The medium SE(3) peg at default settings (the stuck-face refinement): it plans, both
/// fields are valid over the whole uneven tree, and the tree holds under 1 % of the leaves
/// of the uniform tree at its finest level.
#[test]
fn the_medium_peg_plans_at_default_settings_with_valid_fields() {
    let path = Path::new(env!("CARGO_MANIFEST_DIR")).join("scenes/peg_se3.toml");
    let scene = Scene::load(&path).unwrap();
    assert_eq!(scene.planner.refinement, Refinement::StuckFace);
    assert_eq!(scene.planner, PlannerConfig::defaults(scene.dimension));
    let (planner, plan) = solve(&scene, scene.planner.clone());
    assert_fields_valid(&scene, &planner, &plan);
    let tree = planner.tree();
    let finest = (0..tree.leaf_count())
        .map(|j| tree.leaf(j).level)
        .max()
        .unwrap();
    let uniform = 2f64.powi((scene.dimension * finest as usize) as i32);
    assert!(
        (tree.leaf_count() as f64) < 0.01 * uniform,
        "{} leaves, the uniform level-{finest} tree has {uniform}",
        tree.leaf_count()
    );
}

/// The medium peg's roadmap gets stuck between coarse cells whose free parts are wide but
/// thinly sampled: at default settings those cells draw more samples before anything is
/// split, and the peg plans with under 10^6 geometric checks. Every leaf holding more
/// samples than `samples_per_cell` holds at most what its split would draw, and its
/// recorded colours are the checker's verdicts at the samples its subsequence
/// regenerates.
#[test]
fn stuck_coarse_cells_draw_more_samples_before_they_are_split() {
    let path = Path::new(env!("CARGO_MANIFEST_DIR")).join("scenes/peg_se3.toml");
    let scene = Scene::load(&path).unwrap();
    let (planner, plan) = solve(&scene, scene.planner.clone());
    assert_fields_valid(&scene, &planner, &plan);
    let stats = &plan.stats;
    assert!(stats.densified > 0, "nothing was densified");
    assert!(stats.checks <= 1_000_000, "{} checks", stats.checks);
    let tree = planner.tree();
    let per_cell = scene.planner.samples_per_cell;
    let d = scene.dimension;
    let dense: Vec<usize> = (0..tree.leaf_count())
        .filter(|&j| tree.leaf(j).drawn > per_cell)
        .collect();
    assert!(
        !dense.is_empty(),
        "no leaf holds more than {per_cell} samples"
    );
    let (mut q, mut x) = ([0u32; MAX_DIM], vec![0.0; d]);
    for &j in &dense {
        let leaf = tree.leaf(j);
        assert!(
            leaf.drawn <= per_cell << d,
            "leaf {j}: {} samples",
            leaf.drawn
        );
        assert_eq!(u64::from(leaf.free + leaf.obstacle), leaf.drawn);
        for k in 0..leaf.drawn {
            assert!(planner
                .sequence()
                .sample_in_cell(leaf.level, &leaf.coords, k, &mut q, &mut x));
            assert_eq!(
                leaf.sample_is_free(k),
                scene.checker().is_free(&x),
                "leaf {j}, sample {k}"
            );
        }
    }
}
