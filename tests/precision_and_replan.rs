//! The precision problem and its remedy, and replanning when the goal changes.

use std::path::Path;

use hfguide::plan::harmonic::{self, FieldKind, SmallValues};
use hfguide::plan::planner::{Hf2Start, Outcome, Planner};
use hfguide::report::bench::{run, BenchScene};
use hfguide::scene::Scene;
use hfguide::solvers::by_name;

fn scene(name: &str) -> Scene {
    Scene::load(
        &Path::new(env!("CARGO_MANIFEST_DIR"))
            .join("scenes")
            .join(name),
    )
    .unwrap()
}

#[test]
fn an_ordinary_tolerance_leaves_the_zigzag_field_flat_and_the_direct_solve_does_not() {
    let scene = scene("zigzag_2d.toml");
    let prepared = BenchScene::prepare(&scene, &scene.planner).unwrap();
    let params = scene.planner.solve_params();
    assert_eq!(params.tolerance, 1e-12);
    let hf1 = &prepared.problems[0];
    // The exact field spans ~90 orders of magnitude here.
    let direct = run(&prepared, hf1, "cholesky", &params);
    assert!(direct.valid, "{direct:?}");
    for solver in ["cg-jacobi", "cg-amg"] {
        let row = run(&prepared, hf1, solver, &params);
        assert!(row.error.is_none(), "{solver}: {:?}", row.error);
        assert!(
            row.residual <= params.tolerance,
            "{solver} did not converge: {row:?}"
        );
        assert!(
            !row.valid,
            "{solver} stopped at an ordinary tolerance yet its field is valid"
        );
    }
}

fn solved(planner: &mut Planner) -> Box<hfguide::plan::planner::Plan> {
    match planner.plan(&mut |_| {}).unwrap() {
        Outcome::Solved(plan) => plan,
        other => panic!("{other:?}"),
    }
}

#[test]
fn the_planners_iterative_field_resolves_the_zigzag_values_and_agrees_with_the_direct_one() {
    let scene = scene("zigzag_2d.toml");
    let mut config = scene.planner.clone();
    config.solver = "cg-jacobi".into();
    let mut planner = Planner::new(&scene, config);
    let plan = solved(&mut planner);
    assert_eq!(plan.stats.remedy, None);
    assert_eq!(plan.solver, "cg-jacobi");
    let graph = planner.graph();
    let start = planner.tree().locate(&scene.start);
    assert!(
        plan.hf1.values[start] > -1e-30,
        "{:e}",
        plan.hf1.values[start]
    );
    let channel = harmonic::descend(graph, &plan.hf1.values, &plan.hf1.roles, start).unwrap();
    assert_eq!(channel, plan.channel);
    harmonic::check_descent_everywhere(graph, &plan.hf2.values, &plan.hf2.roles).unwrap();
    let mut direct = Planner::new(&scene, scene.planner.clone());
    let reference = solved(&mut direct);
    assert_eq!(reference.solver, "cholesky");
    assert_eq!(reference.transparency, plan.transparency);
    for (field, ours, theirs) in [
        ("HF1", &plan.hf1.values, &reference.hf1.values),
        ("HF2", &plan.hf2.values, &reference.hf2.values),
    ] {
        // Each stage adds its solve's relative error (~1e-7) to the values below it.
        let (worst, cell) = ours
            .iter()
            .zip(theirs)
            .map(|(&h, &r)| if h == r { 0.0 } else { ((h - r) / r).abs() })
            .zip(0..)
            .fold(
                (0.0, 0),
                |best, (e, c)| if e > best.0 { (e, c) } else { best },
            );
        assert!(
            worst <= 1e-4,
            "{field} cell {cell}: {:e} vs {:e}",
            ours[cell],
            theirs[cell]
        );
    }
}

#[test]
fn the_planner_remedies_a_failed_iterative_solve_with_the_direct_solver() {
    let scene = scene("zigzag_2d.toml");
    let mut config = scene.planner.clone();
    config.solver = "cg-jacobi".into();
    config.max_iterations = 3;
    let mut planner = Planner::new(&scene, config);
    let plan = solved(&mut planner);
    let remedy = plan.stats.remedy.as_deref().expect("a remedy was needed");
    assert!(
        remedy.contains("cg-jacobi") && remedy.contains("cholesky"),
        "{remedy}"
    );
    assert_eq!(plan.solver, "cholesky");
    let graph = planner.graph();
    let start = planner.tree().locate(&scene.start);
    let channel = harmonic::descend(graph, &plan.hf1.values, &plan.hf1.roles, start).unwrap();
    assert_eq!(channel, plan.channel);
    harmonic::check_descent_everywhere(graph, &plan.hf2.values, &plan.hf2.roles).unwrap();
}

/// Equal to the solvers' accuracy: relative 1e-9 for a direct solve; an iterative solve
/// is only accurate to its absolute tolerance (the eq. 6 residual, 1e-12), so allow 1e-10.
fn close(a: &[f64], b: &[f64]) -> bool {
    a.iter()
        .zip(b)
        .all(|(x, y)| (x - y).abs() <= 1e-9 * y.abs() + 1e-10)
}

#[test]
fn a_replanned_field_equals_a_cold_solve_on_the_same_tree() {
    for (file, goals) in [
        (
            "bend_corridor.toml",
            vec![vec![0.1, 0.7], vec![0.55, 0.6], vec![0.85, 0.3]],
        ),
        (
            "window_4d.toml",
            vec![vec![0.9, 0.6, 0.6, 0.6], vec![0.2, 0.9, 0.1, 0.5]],
        ),
    ] {
        let scene = scene(file);
        let mut planner = Planner::new(&scene, scene.planner.clone());
        assert!(matches!(
            planner.plan(&mut |_| {}).unwrap(),
            Outcome::Solved(_)
        ));
        for goal in goals {
            let plan = match planner.replan(&goal, &mut |_| {}).unwrap() {
                Outcome::Solved(plan) => plan,
                other => panic!("{file} {goal:?}: {other:?}"),
            };
            assert_eq!(plan.route.path.last().unwrap(), &goal);
            assert_eq!(plan.route.path[0], scene.start);
            let graph = planner.graph();
            let tree = planner.tree();
            let n = tree.leaf_count();
            // The T the fields were solved with (mixed fine cells leak less than their
            // samples' T).
            let t = &plan.transparency;
            let mut low = vec![false; n];
            low[tree.locate(&goal)] = true;
            // A cold direct solve of the same system, by a solver set up afresh.
            let cold_solve = |kind, low: &[bool]| {
                let mut fresh = by_name("cholesky", scene.planner.solve_params()).unwrap();
                let boundary = scene.planner.boundary;
                harmonic::solve(
                    kind,
                    graph,
                    t,
                    low,
                    boundary,
                    fresh.as_mut(),
                    None,
                    None,
                    SmallValues::AsSolved,
                    None,
                )
                .unwrap()
            };
            let cold = cold_solve(FieldKind::Hf1, &low);
            assert!(
                close(&plan.hf1.values, &cold.values),
                "{file} {goal:?}: HF1 differs"
            );
            let mut in_channel = vec![false; n];
            for &c in &plan.channel {
                in_channel[c as usize] = true;
            }
            let cold2 = cold_solve(FieldKind::Hf2, &in_channel);
            assert!(
                close(&plan.hf2.values, &cold2.values),
                "{file} {goal:?}: HF2 differs"
            );
            let start = tree.locate(&scene.start);
            assert_eq!(
                harmonic::descend(graph, &plan.hf1.values, &plan.hf1.roles, start).unwrap(),
                plan.channel
            );
            harmonic::check_descent_everywhere(graph, &plan.hf2.values, &plan.hf2.roles).unwrap();
        }
    }
}

#[test]
fn a_goal_moved_within_its_cell_replans_from_the_last_fields_without_iterations() {
    // cg-dic and cholesky (the defaults above and up to 3-d).
    for file in ["window_4d.toml", "bend_corridor.toml"] {
        let scene = scene(file);
        let mut planner = Planner::new(&scene, scene.planner.clone());
        let first = solved(&mut planner);
        let moved: Vec<f64> = scene.goal.iter().map(|&x| x + 1e-4).collect();
        let cell = planner.tree().locate(&scene.goal);
        assert_eq!(
            planner.tree().locate(&moved),
            cell,
            "{file}: the test needs one cell"
        );
        let plan = match planner.replan(&moved, &mut |_| {}).unwrap() {
            Outcome::Solved(plan) => plan,
            other => panic!("{file}: {other:?}"),
        };
        // Same cells, same goal cell, same channel: the last fields solve the new systems.
        assert_eq!(plan.stats.rounds, 1, "{file}");
        assert_eq!(plan.channel, first.channel, "{file}");
        // A direct solver's HF1 is its triangular solves whatever the guess (1 iteration).
        let solver = by_name(&scene.planner.solver, scene.planner.solve_params()).unwrap();
        let hf1_iterations = usize::from(solver.is_direct());
        assert_eq!(
            plan.hf1.info.iterations, hf1_iterations,
            "{file}: {:?}",
            plan.hf1.info
        );
        assert_eq!(plan.hf2.info.iterations, 0, "{file}: {:?}", plan.hf2.info);
        assert!(plan.hf1.info.residual <= scene.planner.tolerance, "{file}");
        assert!(plan.hf2.info.residual <= scene.planner.tolerance, "{file}");
        assert!(
            close(&plan.hf1.values, &first.hf1.values),
            "{file}: HF1 differs"
        );
        assert_eq!(plan.hf2.values, first.hf2.values, "{file}: HF2 differs");
        assert_eq!(plan.route.path.last().unwrap(), &moved, "{file}");
        // A goal elsewhere gets a new channel, and HF2 is solved again (from zero).
        let far = match file {
            "window_4d.toml" => vec![0.2, 0.9, 0.1, 0.5],
            _ => vec![0.85, 0.3],
        };
        let plan = match planner.replan(&far, &mut |_| {}).unwrap() {
            Outcome::Solved(plan) => plan,
            other => panic!("{file}: {other:?}"),
        };
        assert_ne!(plan.channel, first.channel, "{file}");
        assert!(plan.hf2.info.iterations > 0, "{file}: {:?}", plan.hf2.info);
    }
}

#[test]
fn replanning_to_a_bad_goal_is_an_outcome_not_an_error() {
    let scene = scene("bend_corridor.toml");
    let mut planner = Planner::new(&scene, scene.planner.clone());
    planner.plan(&mut |_| {}).unwrap();
    for goal in [vec![0.2, 0.2], vec![1.5, 0.2], vec![0.5]] {
        match planner.replan(&goal, &mut |_| {}).unwrap() {
            Outcome::InvalidGoal(_) => {}
            other => panic!("{goal:?}: {other:?}"),
        }
    }
}

/// The fast path of HF2 (and of every field on a tree after the first): the system
/// derived from the Green's-function matrix equals the one assembled from the graph.
#[test]
fn systems_derived_from_the_green_matrix_equal_assembled_ones() {
    use hfguide::plan::system::{roles, Role, System};
    for name in ["maze_2d.toml", "two_windows_3d.toml"] {
        let s = scene(name);
        let p = BenchScene::prepare(&s, &s.planner).unwrap();
        let n = p.graph.len();
        let none = vec![false; n];
        let base = System::assemble_on_shared_pattern(
            &p.graph,
            &p.transparency,
            &roles(&p.transparency, &none),
            p.boundary,
        )
        .unwrap();
        // Low sets: one cell, the plan's HF2 low cells (its channel), every third free cell.
        let free: Vec<usize> = (0..n).filter(|&j| p.transparency[j] > -1.0).collect();
        let hf2_roles = &p.problems[1].roles;
        let sets: Vec<Vec<bool>> = vec![
            (0..n).map(|j| j == free[free.len() / 2]).collect(),
            hf2_roles.iter().map(|&r| r == Role::Low).collect(),
            (0..n).map(|j| free.contains(&j) && j % 3 == 0).collect(),
        ];
        for low in &sets {
            let r = roles(&p.transparency, low);
            let assembled =
                System::assemble_on_shared_pattern(&p.graph, &p.transparency, &r, p.boundary)
                    .unwrap();
            let derived = base.with_low_cells(&r).expect("applies");
            assert!(derived.matrix.shares_pattern_with(&base.matrix));
            assert_eq!(derived.unknowns, assembled.unknowns, "{name}");
            assert_eq!(
                derived.matrix.row_ptr(),
                assembled.matrix.row_ptr(),
                "{name}"
            );
            assert_eq!(
                derived.matrix.col_idx(),
                assembled.matrix.col_idx(),
                "{name}"
            );
            assert_eq!(derived.matrix.values(), assembled.matrix.values(), "{name}");
            for (a, b) in derived.rhs.iter().zip(&assembled.rhs) {
                assert!(
                    (a - b).abs() <= 1e-15 * b.abs().max(1.0),
                    "{name}: rhs {a} vs {b}"
                );
            }
        }
        // Each derived system written over the last one's: the same systems, to the bit.
        let mut spare = None;
        for k in [0, 1, 2, 1, 0, 2] {
            let r = roles(&p.transparency, &sets[k]);
            let fresh = base.with_low_cells(&r).expect("applies");
            let over = base.with_low_cells_over(&r, spare.take()).expect("applies");
            let bits = |v: &[f64]| v.iter().map(|x| x.to_bits()).collect::<Vec<_>>();
            assert_eq!(
                bits(over.system().matrix.values()),
                bits(fresh.matrix.values()),
                "{name}"
            );
            assert_eq!(bits(&over.system().rhs), bits(&fresh.rhs), "{name}");
            assert_eq!(over.system().unknowns, fresh.unknowns, "{name}");
            spare = Some(over);
        }
        // An opaque cell cannot be low: the derivation declines.
        let opaque = (0..n).find(|&j| p.transparency[j] <= -1.0).unwrap();
        let mut low = vec![false; n];
        low[opaque] = true;
        let mut r = roles(&p.transparency, &low);
        r[opaque] = Role::Low;
        assert!(base.with_low_cells(&r).is_none(), "{name}");
        // A base that already has low cells is not a Green's-function matrix.
        let derived = base
            .with_low_cells(&roles(&p.transparency, &sets[0]))
            .unwrap();
        assert!(derived
            .with_low_cells(&roles(&p.transparency, &sets[1]))
            .is_none());
    }
}

/// Every plan of a sequence of replans (with `solver`, or the scene's), with HF2 beside HF1
/// and the roadmap in each replan's first round or not.
fn replans(
    file: &str,
    solver: Option<&str>,
    goals: &[Vec<f64>],
    overlap: bool,
) -> Vec<hfguide::plan::planner::Plan> {
    let mut scene = scene(file);
    if let Some(solver) = solver {
        scene.planner.solver = solver.to_string();
    }
    let mut planner = Planner::new(&scene, scene.planner.clone());
    planner.set_overlap(overlap);
    let mut plans = vec![*solved(&mut planner)];
    for goal in goals {
        match planner.replan(goal, &mut |_| {}).unwrap() {
            Outcome::Solved(plan) => plans.push(*plan),
            other => panic!("{file} {goal:?}: {other:?}"),
        }
    }
    plans
}

/// A scene file, its solver (or the scene's), goals, the HF2 starts that must occur and
/// those that must not, whether a replan must refine, and whether an HF2 started from an
/// approximate HF1's channel must be stopped.
type Case<'a> = (
    &'a str,
    Option<&'a str>,
    Vec<Vec<f64>>,
    &'a [Hf2Start],
    &'a [Hf2Start],
    bool,
    bool,
);

#[test]
fn hf2_beside_hf1_and_the_roadmap_gives_the_plans_of_one_step_after_another() {
    // Replans whose first round connects (a goal in the last goal's cell, new channels)
    // and one whose first round must refine. cholesky (2-d) offers no approximate HF1:
    // HF2 starts from the solved HF1's channel. cg-dic (6-d) offers them, and its HF2
    // starts from their channels: right for the window's goals, wrong for some of the
    // others after a goal across the slab, where the HF2 started is stopped and another
    // starts. cg-amg's set-up keeps the last one's aggregates, so its HF2 never starts
    // from a channel that may be wrong.
    let window_goals = std::fs::read_to_string(
        Path::new(env!("CARGO_MANIFEST_DIR")).join("scenes/bench/window_6d_130k_goals.txt"),
    )
    .unwrap();
    let window_goals: Vec<Vec<f64>> = window_goals
        .lines()
        .filter(|l| !l.trim_start().starts_with('#') && !l.trim().is_empty())
        .map(|l| l.split(',').map(|x| x.trim().parse().unwrap()).collect())
        .collect();
    let across = vec![0.0272, 0.4632, 0.1813, 0.1324, 0.0766, 0.7575];
    let wrong_goals = vec![
        across.clone(),
        vec![0.6613, 0.4222, 0.3745, 0.5637, 0.9350, 0.6829],
        across,
        vec![0.7314, 0.7991, 0.9655, 0.8385, 0.7938, 0.8056],
    ];
    let window = "bench/window_6d_130k.toml";
    let bend_goals = vec![vec![0.1, 0.7], vec![0.1001, 0.7001], vec![0.85, 0.3]];
    use Hf2Start::*;
    let approximate = &[BesideHf1, BesideRoadmapAfterWrongChannel];
    let cases: [Case; 4] = [
        (
            "bend_corridor.toml",
            None,
            bend_goals,
            &[BesideRoadmap],
            approximate,
            false,
            false,
        ),
        (
            window,
            None,
            window_goals.clone(),
            &[BesideHf1],
            &[],
            true,
            false,
        ),
        (window, None, wrong_goals, &[BesideHf1], &[], false, true),
        (
            window,
            Some("cg-amg"),
            window_goals,
            &[BesideRoadmap],
            approximate,
            false,
            false,
        ),
    ];
    for (file, solver, goals, must, never, refines, stops) in cases {
        let case = format!("{file} {solver:?}");
        let apart = replans(file, solver, &goals, false);
        let beside = replans(file, solver, &goals, true);
        for (i, (a, b)) in apart.iter().zip(&beside).enumerate() {
            assert_eq!(a.stats.rounds, b.stats.rounds, "{case} plan {i}");
            assert_eq!(a.channel, b.channel, "{case} plan {i}");
            assert_eq!(a.route.path, b.route.path, "{case} plan {i}");
            assert_eq!(a.hf1.values, b.hf1.values, "{case} plan {i}: HF1");
            assert_eq!(a.hf2.values, b.hf2.values, "{case} plan {i}: HF2");
            assert_eq!(
                a.hf2.info.iterations, b.hf2.info.iterations,
                "{case} plan {i}"
            );
            assert_eq!(a.stats.hf2_start, Hf2Start::AfterRoadmap, "{case} plan {i}");
            assert_eq!(a.stats.hf2_stopped, 0, "{case} plan {i}");
        }
        let stopped: Vec<usize> = beside.iter().map(|p| p.stats.hf2_stopped).collect();
        assert!(
            !stops || stopped.iter().any(|&k| k > 0),
            "{case}: no HF2 stopped: {stopped:?}"
        );
        let starts: Vec<Hf2Start> = beside.iter().map(|p| p.stats.hf2_start).collect();
        for start in must {
            assert!(starts.contains(start), "{case}: no {start:?} in {starts:?}");
        }
        for start in never {
            assert!(!starts.contains(start), "{case}: {start:?} in {starts:?}");
        }
        // cg-dic: every replan to a new channel that connects in its first round started
        // HF2 from the approximate HF1's channel. (A goal moved within its cell may have
        // HF1 solved at once, from the last.)
        for (i, pair) in beside.windows(2).enumerate() {
            let [last, plan] = pair else { unreachable!() };
            let new_channel = plan.stats.rounds == 1 && plan.channel != last.channel;
            if never.is_empty() && new_channel {
                assert!(
                    approximate.contains(&plan.stats.hf2_start),
                    "{case} plan {}: {:?}",
                    i + 1,
                    plan.stats.hf2_start
                );
            }
        }
        if refines {
            assert!(
                beside.iter().skip(1).any(|p| p.stats.rounds > 1),
                "{case}: no replan refined"
            );
        }
    }
}
