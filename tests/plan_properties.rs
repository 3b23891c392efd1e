//! Properties of plans on every shipped scene, checked independently of the planner's own
//! data structures: the obstacles are read from the TOML again, the cell neighbours are
//! recomputed from the cells' bounds, and the path is re-checked densely.

mod common;

use std::collections::HashMap;
use std::path::{Path, PathBuf};

use hfguide::plan::planner::{Outcome, Planner};
use hfguide::report::plan_json::PlanRecord;
use hfguide::scene::Scene;

struct Boxes(Vec<(Vec<f64>, Vec<f64>)>);

impl Boxes {
    fn read(path: &Path) -> Boxes {
        let text = std::fs::read_to_string(path).unwrap();
        let value: toml::Table = text.parse().unwrap();
        let floats = |v: &toml::Value| -> Vec<f64> {
            v.as_array()
                .unwrap()
                .iter()
                .map(|x| x.as_float().or(x.as_integer().map(|i| i as f64)).unwrap())
                .collect()
        };
        let boxes = value
            .get("obstacle")
            .and_then(|o| o.as_array())
            .map(|list| {
                list.iter()
                    .map(|b| (floats(&b["min"]), floats(&b["max"])))
                    .collect()
            })
            .unwrap_or_default();
        Boxes(boxes)
    }

    fn hit(&self, q: &[f64]) -> bool {
        self.0.iter().any(|(lo, hi)| {
            q.iter()
                .zip(lo.iter().zip(hi))
                .all(|(&x, (&a, &b))| a <= x && x <= b)
        })
    }
}

fn plan(path: &Path, solver: &str) -> PlanRecord {
    let scene = Scene::load(path).unwrap();
    let mut config = scene.planner.clone();
    config.solver = solver.to_string();
    let mut planner = Planner::new(&scene, config);
    match planner.plan(&mut |_| {}).unwrap() {
        Outcome::Solved(plan) => PlanRecord::new(&scene, planner.tree(), &plan, false),
        other => panic!("{}: {other:?}", path.display()),
    }
}

/// Face neighbours and boundary weights recomputed from the cells' bounds alone, with a
/// hash map over (level, integer coordinates) instead of the planner's tree descent.
struct Neighbours {
    lists: Vec<Vec<(usize, f64)>>,
    boundary: Vec<f64>,
}

fn neighbours(record: &PlanRecord) -> Neighbours {
    let d = record.dimension;
    let m_max = record.max_level as i32;
    let key = |level: u8, min: &[f64]| -> (u8, Vec<u64>) {
        let scale = (1u64 << level) as f64;
        (
            level,
            min.iter().map(|&x| (x * scale).round() as u64).collect(),
        )
    };
    let index: HashMap<(u8, Vec<u64>), usize> = record
        .cells
        .iter()
        .map(|c| (key(c.level, &c.min), c.id))
        .collect();
    let weight = |finer: u8| 2f64.powi((d as i32 - 1) * (m_max - finer as i32));
    let n = record.cells.len();
    let mut lists = vec![Vec::new(); n];
    let mut boundary = vec![0.0; n];
    for c in &record.cells {
        let (level, coords) = key(c.level, &c.min);
        for axis in 0..d {
            for step in [-1i64, 1] {
                let target = coords[axis] as i64 + step;
                if target < 0 || target >= 1i64 << level {
                    boundary[c.id] += weight(level);
                    continue;
                }
                // The equal-or-larger neighbour across this face, if there is one.
                let mut probe = coords.clone();
                probe[axis] = target as u64;
                for up in 0..=level {
                    let l = level - up;
                    let k: Vec<u64> = probe.iter().map(|&p| p >> up).collect();
                    if let Some(&j) = index.get(&(l, k)) {
                        lists[c.id].push((j, weight(level)));
                        break;
                    }
                }
            }
        }
    }
    // Make symmetric: a smaller cell found its larger neighbour; add the reverse edge.
    let mut sym: Vec<Vec<(usize, f64)>> = vec![Vec::new(); n];
    for i in 0..n {
        for &(j, w) in &lists[i] {
            sym[i].push((j, w));
            if record.cells[j].level < record.cells[i].level {
                sym[j].push((i, w));
            }
        }
    }
    for l in &mut sym {
        l.sort_by_key(|e| e.0);
        l.dedup_by(|a, b| a.0 == b.0);
    }
    Neighbours {
        lists: sym,
        boundary,
    }
}

fn containing(record: &PlanRecord, q: &[f64]) -> usize {
    record
        .cells
        .iter()
        .find(|c| {
            c.min
                .iter()
                .zip(q)
                .all(|(&lo, &x)| lo <= x && (x < lo + c.size || (x == 1.0 && lo + c.size == 1.0)))
        })
        .map(|c| c.id)
        .expect("a point of the cube lies in no cell")
}

/// Eq. 4-6 with U_H = 0: H = (1 + T)/2 · Σ w h / (Σ w + boundary), where a neighbour
/// across a face the record lists as a wall counts at U_H.
fn check_equations(record: &PlanRecord, nb: &Neighbours, field: &[f64], low: &[bool], name: &str) {
    let walls: std::collections::HashSet<(usize, usize)> = record
        .walls
        .iter()
        .map(|&[i, j]| (i as usize, j as usize))
        .collect();
    for &(i, j) in &walls {
        assert!(
            i < j && nb.lists[i].iter().any(|&(k, _)| k == j),
            "{}: wall ({i}, {j}) is not a pair of face neighbours",
            record.scene
        );
    }
    let across = |i: usize, j: usize| walls.contains(&(i.min(j), i.max(j)));
    for c in &record.cells {
        let expected = if low[c.id] {
            -1.0
        } else if c.transparency <= -1.0 {
            0.0
        } else {
            let num: f64 = nb.lists[c.id]
                .iter()
                .filter(|&&(j, _)| !across(c.id, j))
                .map(|&(j, w)| w * field[j])
                .sum();
            let den: f64 = nb.lists[c.id].iter().map(|&(_, w)| w).sum::<f64>() + nb.boundary[c.id];
            0.5 * (1.0 + c.transparency) * num / den
        };
        let err = (field[c.id] - expected).abs();
        assert!(
            err <= 1e-9,
            "{}: {name} violates eq. 4-6 at cell {} by {err:e}",
            record.scene,
            c.id
        );
    }
}

fn check_plan(path: &Path, solver: &str) {
    let record = plan(path, solver);
    let scene = Scene::load(path).unwrap();
    let boxes = Boxes::read(path);
    let d = record.dimension;

    // The cells tile the unit cube.
    let volume: f64 = record.cells.iter().map(|c| c.size.powi(d as i32)).sum();
    assert!((volume - 1.0).abs() < 1e-12, "cells cover volume {volume}");
    for (k, c) in record.cells.iter().enumerate() {
        assert_eq!(c.id, k);
    }

    // The path runs exactly from start to goal and is collision-free when re-checked densely.
    assert_eq!(record.path.first().unwrap(), &scene.start);
    assert_eq!(record.path.last().unwrap(), &scene.goal);
    let step = 0.125 / (1u64 << record.max_level) as f64;
    for w in record.path.windows(2) {
        let len: f64 = w[0]
            .iter()
            .zip(&w[1])
            .map(|(a, b)| (a - b).powi(2))
            .sum::<f64>()
            .sqrt();
        let n = (len / step).ceil().max(1.0) as usize;
        for q in common::segment_points(&w[0], &w[1], n) {
            assert!(
                !boxes.hit(&q),
                "{}: path point {q:?} is inside an obstacle",
                record.scene
            );
        }
    }

    // Both fields satisfy eq. 4-6 at every cell, with independently found neighbours.
    let nb = neighbours(&record);
    let hf1: Vec<f64> = record.cells.iter().map(|c| c.hf1).collect();
    let hf2: Vec<f64> = record.cells.iter().map(|c| c.hf2).collect();
    let start_cell = containing(&record, &scene.start);
    let goal_cell = containing(&record, &scene.goal);
    let mut goal_low = vec![false; hf1.len()];
    goal_low[goal_cell] = true;
    check_equations(&record, &nb, &hf1, &goal_low, "HF1");
    let mut channel_low = vec![false; hf1.len()];
    for &c in &record.channel {
        channel_low[c as usize] = true;
    }
    check_equations(&record, &nb, &hf2, &channel_low, "HF2");

    // The channel runs from the start's cell to the goal's cell through neighbours, with
    // HF1 strictly falling.
    let channel: Vec<usize> = record.channel.iter().map(|&c| c as usize).collect();
    assert_eq!(channel[0], start_cell);
    assert_eq!(*channel.last().unwrap(), goal_cell);
    for w in channel.windows(2) {
        assert!(
            nb.lists[w[0]].iter().any(|&(j, _)| j == w[1]),
            "channel cells {} and {} are not neighbours",
            w[0],
            w[1]
        );
        assert!(
            hf1[w[1]] < hf1[w[0]],
            "HF1 does not fall from cell {} to {}",
            w[0],
            w[1]
        );
    }

    // HF2: from every cell connected to the channel through cells that are not opaque
    // (by the neighbours found here), descent falls strictly. Only opaque cells and cells
    // cut off from the channel are skipped, whatever their value.
    let connected = connected_to(&record, &nb, &channel_low);
    let mut checked = 0;
    for c in &record.cells {
        if channel_low[c.id] || !connected[c.id] {
            continue;
        }
        checked += 1;
        let lowest = nb.lists[c.id]
            .iter()
            .map(|&(j, _)| hf2[j])
            .fold(f64::INFINITY, f64::min);
        assert!(
            lowest < hf2[c.id],
            "{}: HF2 is flat at cell {} (value {:e}, lowest neighbour {lowest:e})",
            record.scene,
            c.id,
            hf2[c.id]
        );
    }
    assert!(
        checked > 0,
        "{}: no HF2 cell outside the channel",
        record.scene
    );
}

/// The cells joined to a `low` cell through cells that are not opaque (transparency
/// above -1), the `low` cells included, over the neighbour lists `nb`.
fn connected_to(record: &PlanRecord, nb: &Neighbours, low: &[bool]) -> Vec<bool> {
    let mut seen = low.to_vec();
    let mut stack: Vec<usize> = (0..seen.len()).filter(|&j| seen[j]).collect();
    while let Some(j) = stack.pop() {
        for &(i, _) in &nb.lists[j] {
            if !seen[i] && record.cells[i].transparency > -1.0 {
                seen[i] = true;
                stack.push(i);
            }
        }
    }
    seen
}

fn scenes() -> Vec<PathBuf> {
    let mut v: Vec<PathBuf> = std::fs::read_dir(concat!(env!("CARGO_MANIFEST_DIR"), "/scenes"))
        .unwrap()
        .map(|e| e.unwrap().path())
        .filter(|p| p.extension().is_some_and(|e| e == "toml"))
        // The box-obstacle checks here read C-space boxes from the TOML: only `cspace`
        // scenes have them (the workspace kinds are tested in tests/workspace_scenes.rs).
        .filter(|p| {
            let text = std::fs::read_to_string(p).unwrap();
            let table: toml::Table = text.parse().unwrap();
            table.get("kind").and_then(|k| k.as_str()) == Some("cspace")
        })
        .collect();
    v.sort();
    v
}

#[test]
fn every_shipped_scene_plans_a_valid_path_with_cholesky() {
    let all = scenes();
    assert!(all.len() >= 4);
    for path in all {
        check_plan(&path, "cholesky");
    }
}

#[test]
fn two_dimensional_scenes_plan_with_relaxation() {
    for path in scenes() {
        let scene = Scene::load(&path).unwrap();
        if scene.dimension == 2 {
            check_plan(&path, "relaxation");
        }
    }
}

#[test]
fn planning_is_deterministic() {
    for path in scenes().into_iter().take(2) {
        let a = serde_json::to_string(&plan(&path, "cholesky")).unwrap();
        let b = serde_json::to_string(&plan(&path, "cholesky")).unwrap();
        assert!(a == b, "{}: two runs differ", path.display());
    }
}
