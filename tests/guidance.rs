//! Haptic guidance (paper section 4): the field view against the planner's own structures,
//! cell guidance that leads to the goal, and the safety properties over more than 10^6
//! random HIP states (NaN, infinite and huge ones included) on random fields.

use std::path::Path;

use hfguide::field::{FieldBuf, FieldView, Synthetic, NONE};
use hfguide::field::{CHANNEL, GOAL};
use hfguide::guidance::cell::INTO_CELL_DEPTH;
use hfguide::guidance::{BoxPenetration, Device, Forces, Guide, Hip, Mapping, PenetrationModel};
use hfguide::plan::planner::{Outcome, Planner};
use hfguide::report::plan_json::PlanRecord;
use hfguide::rng::SplitMix;
use hfguide::scene::{Scene, Space};
use hfguide::space::boxes::AaBox;

struct Planned {
    scene: Scene,
    from_plan: FieldBuf,
    /// The same field with the neighbours taken from the planner's cell graph.
    from_graph: FieldBuf,
    record: PlanRecord,
    tree_locate: Vec<(Vec<f64>, usize)>,
    graph_rows: Vec<Vec<u32>>,
}

fn plan_scene(scene: Scene) -> Option<Planned> {
    let mut planner = Planner::new(&scene, scene.planner.clone());
    let plan = match planner.plan(&mut |_| {}).unwrap() {
        Outcome::Solved(plan) => plan,
        _ => return None,
    };
    let record = PlanRecord::new(&scene, planner.tree(), &plan, false);
    let from_plan = FieldBuf::from_plan(&scene.start, &scene.goal, planner.tree(), &plan).unwrap();
    let from_graph = FieldBuf::from_plan_with_graph(
        &scene.start,
        &scene.goal,
        planner.tree(),
        planner.graph(),
        &plan,
    )
    .unwrap();
    let mut rng = SplitMix(7);
    let tree_locate = (0..2000)
        .map(|_| {
            let x: Vec<f64> = (0..scene.dimension).map(|_| rng.unit()).collect();
            let id = planner.tree().locate(&x);
            (x, id)
        })
        .collect();
    let graph_rows = (0..planner.graph().len())
        .map(|i| planner.graph().neighbours(i).0.to_vec())
        .collect();
    drop(planner);
    Some(Planned {
        scene,
        from_plan,
        from_graph,
        record,
        tree_locate,
        graph_rows,
    })
}

fn shipped(name: &str) -> Planned {
    let path = Path::new(env!("CARGO_MANIFEST_DIR"))
        .join("scenes")
        .join(name);
    plan_scene(Scene::load(&path).unwrap()).unwrap()
}

fn contacts(scene: &Scene) -> BoxPenetration {
    match &scene.space {
        Space::CSpace(b) => BoxPenetration::new(scene.dimension, b.boxes(), true),
        #[allow(unreachable_patterns)]
        _ => BoxPenetration::new(scene.dimension, &[], true),
    }
}

/// Where faces were cut as walls, the field still lists every face neighbour (the planner's
/// rows lack the cut ones), and descent over it still walks the channel.
#[test]
fn a_field_of_a_plan_with_walls_lists_every_face_neighbour() {
    let p = shipped("window_4d.toml");
    assert!(!p.record.walls.is_empty(), "window_4d plans without walls");
    let from_record = FieldBuf::from_record(&p.record).unwrap();
    assert_eq!(from_record.as_bytes(), p.from_plan.as_bytes());
    assert_eq!(p.from_graph.as_bytes(), p.from_plan.as_bytes());
    let view = p.from_plan.view().unwrap();
    view.validate().unwrap();
    for (i, row) in p.graph_rows.iter().enumerate() {
        let all = view.neighbours(i);
        assert!(row.iter().all(|j| all.contains(j)), "cell {i}");
    }
    for &[i, j] in &p.record.walls {
        assert!(view.neighbours(i as usize).contains(&j));
        assert!(!p.graph_rows[i as usize].contains(&j));
    }
    let mut c = view.start_cell();
    let mut walk = vec![c];
    while view.next_hf1()[c as usize] != NONE {
        c = view.next_hf1()[c as usize];
        walk.push(c);
    }
    assert_eq!(walk, p.record.channel);
}

#[test]
fn field_view_matches_the_planner() {
    for name in [
        "bend_corridor.toml",
        "maze_2d.toml",
        "two_windows_3d.toml",
        "bench/window_6d_6k.toml",
    ] {
        let p = shipped(name);
        // The plan.json route and the in-process routes (neighbours searched for, or taken
        // from the planner's graph) give the same bytes.
        let from_record = FieldBuf::from_record(&p.record).unwrap();
        assert_eq!(from_record.as_bytes(), p.from_plan.as_bytes(), "{name}");
        assert_eq!(p.from_graph.as_bytes(), p.from_plan.as_bytes(), "{name}");
        let view = p.from_plan.view().unwrap();
        view.validate().unwrap();
        // Depth-first leaf ids are Morton order: binary-search location agrees with the
        // tree's descent.
        for (x, id) in &p.tree_locate {
            assert_eq!(view.locate(x) as usize, *id, "{name} at {x:?}");
            assert_eq!(view.locate_near(x, 0) as usize, *id);
        }
        // Face neighbours as graph.rs finds them.
        for (i, row) in p.graph_rows.iter().enumerate() {
            assert_eq!(view.neighbours(i), &row[..], "{name} cell {i}");
        }
        // Flags and descent arrays.
        let channel: Vec<u32> = (0..view.len() as u32)
            .filter(|&i| view.flags(i as usize) & CHANNEL != 0)
            .collect();
        let mut want = p.record.channel.clone();
        want.sort();
        assert_eq!(channel, want);
        assert!(view.flags(view.goal_cell() as usize) & GOAL != 0);
        // Following next_hf1 from the start cell walks the channel.
        let mut c = view.start_cell();
        let mut walk = vec![c];
        while view.next_hf1()[c as usize] != NONE {
            c = view.next_hf1()[c as usize];
            walk.push(c);
        }
        assert_eq!(walk, p.record.channel, "{name}");
        // A copy of the bytes (as shared memory delivers them) reads the same.
        let copy = FieldBuf::from_bytes(p.from_plan.as_bytes()).unwrap();
        assert_eq!(copy.as_bytes(), p.from_plan.as_bytes());
    }
}

#[test]
fn corrupt_blocks_are_rejected_not_read() {
    let p = shipped("bend_corridor.toml");
    let bytes = p.from_plan.as_bytes();
    assert!(FieldBuf::from_bytes(&bytes[..100]).is_err());
    let mut bad = bytes.to_vec();
    bad[0] = b'X';
    assert!(FieldBuf::from_bytes(&bad).is_err());
    let mut bad = bytes.to_vec();
    bad[8] = 99; // version
    assert!(FieldBuf::from_bytes(&bad).is_err());
    let mut bad = bytes.to_vec();
    bad.truncate(bytes.len() - 8);
    assert!(FieldBuf::from_bytes(&bad).is_err());
    // A plan whose cells are out of order is refused.
    let mut record = p.record.clone();
    record.cells.swap(3, 4);
    record.cells[3].id = 3;
    record.cells[4].id = 4;
    assert!(FieldBuf::from_record(&record).is_err());
}

#[test]
fn synthetic_fields_locate_like_brute_force() {
    for d in 1..=4 {
        let field = Synthetic {
            dimension: d,
            coarse: 2,
            fine: (12 / d).min(6) as u8,
            band: 0.05,
            random_split: 0.2,
            seed: d as u64,
            start: vec![0.1; d],
            goal: vec![0.85; d],
        }
        .build()
        .unwrap();
        let view = field.view().unwrap();
        let mut rng = SplitMix(d as u64 + 100);
        for _ in 0..300 {
            let x: Vec<f64> = (0..d).map(|_| rng.unit()).collect();
            let c = view.locate(&x) as usize;
            let s = view.side(c);
            let mut centre = [0.0; 8];
            view.center(c, &mut centre);
            for k in 0..d {
                assert!(
                    (x[k] - centre[k]).abs() <= 0.5 * s + 1e-12,
                    "d={d} x={x:?} cell {c}"
                );
            }
        }
    }
}

/// Following the cell guidance alone (C-space guidance, then channel guidance) from free
/// points of the bend corridor reaches the goal cell: section 4.1's balls chain from cell
/// to cell down HF2 into the channel, then down HF1 to the goal.
#[test]
fn cell_guidance_leads_to_the_goal() {
    let p = shipped("bend_corridor.toml");
    let view = p.from_plan.view().unwrap();
    let device = Device::omni();
    let mut guide = Guide::new(device.clone(), Mapping::point(&device, 2));
    guide.params.levels.path = false;
    guide.params.levels.reaction = false;
    guide.limits = guide.limits.clamp_only();
    let checker = p.scene.checker();
    let mut rng = SplitMix(3);
    let mut starts = 0;
    while starts < 40 {
        let x0 = [rng.unit(), rng.unit()];
        let c = view.locate(&x0) as usize;
        if !checker.is_free(&x0) || view.hf2()[c] >= 0.0 {
            continue;
        }
        starts += 1;
        let mut state = guide.state();
        let mut out = Forces::default();
        let mut x = x0;
        let mut reached = false;
        for _ in 0..20_000 {
            guide.query(&view, &mut state, &Hip::at(&x), None, &mut out);
            if out.cell == view.goal_cell() {
                reached = true;
                break;
            }
            let f = [out.sum[0], out.sum[1]];
            let n = f[0].hypot(f[1]);
            assert!(
                n > 0.0,
                "no guidance at {x:?} (cell {}) from {x0:?}",
                out.cell
            );
            // Cell guidance points at the target cell's centre.
            let mut centre = [0.0; 8];
            view.center(out.target as usize, &mut centre);
            let to = [centre[0] - x[0], centre[1] - x[1]];
            assert!(f[0] * to[0] + f[1] * to[1] > 0.0);
            let step = 0.002f64.min(to[0].hypot(to[1]));
            x = [x[0] + step * f[0] / n, x[1] + step * f[1] / n];
        }
        assert!(reached, "from {x0:?} stuck at {x:?}");
    }
}

fn random_scene(rng: &mut SplitMix, k: usize) -> Option<Scene> {
    let d = 2 + k % 2;
    let mut text = format!(
        "kind = \"cspace\"\nname = \"random-{k}\"\ndimension = {d}\nstart = {:?}\ngoal = {:?}\n\n[planner]\nmax_level = {}\n",
        vec![0.05; d],
        vec![0.95; d],
        if d == 2 { 6 } else { 4 }
    );
    let mut boxes = Vec::new();
    for _ in 0..(2 + rng.next_u64() % 4) {
        let lo: Vec<f64> = (0..d).map(|_| 0.1 + 0.6 * rng.unit()).collect();
        let hi: Vec<f64> = lo.iter().map(|l| l + 0.05 + 0.2 * rng.unit()).collect();
        text += &format!("\n[[obstacle]]\nmin = {lo:?}\nmax = {hi:?}\n");
        boxes.push(AaBox { min: lo, max: hi });
    }
    Scene::parse(&text, Path::new("random.toml")).ok()
}

/// Planned random point scenes (with their contact models) and synthetic fields of several
/// dimensions.
fn random_fields(rng: &mut SplitMix) -> Vec<(FieldBuf, Option<BoxPenetration>, usize)> {
    let mut fields: Vec<(FieldBuf, Option<BoxPenetration>, usize)> = Vec::new();
    let mut k = 0;
    while fields.len() < 5 && k < 40 {
        if let Some(scene) = random_scene(rng, k) {
            if let Some(p) = plan_scene(scene) {
                let c = contacts(&p.scene);
                fields.push((p.from_plan, Some(c), p.scene.dimension));
            }
        }
        k += 1;
    }
    assert!(fields.len() >= 3, "too few random scenes planned");
    for d in [1, 2, 3, 4, 6] {
        let field = Synthetic {
            dimension: d,
            coarse: 1,
            fine: (12 / d).min(7) as u8,
            band: 0.03,
            random_split: 0.3,
            seed: 11 + d as u64,
            start: (0..d).map(|_| rng.unit()).collect(),
            goal: (0..d).map(|_| rng.unit()).collect(),
        }
        .build()
        .unwrap();
        fields.push((field, None, d));
    }
    fields
}

/// The safety contract over > 10^6 ticks: output always finite, |F| within the device
/// maximum, the change per tick within the slew bound, within the ramp at start; the
/// located cell contains the (clamped) HIP.
#[test]
fn safety_holds_for_a_million_random_hip_states() {
    let mut rng = SplitMix(2024);
    let fields = random_fields(&mut rng);
    let specials = [
        f64::NAN,
        f64::INFINITY,
        f64::NEG_INFINITY,
        1e300,
        -1e300,
        f64::MAX,
        f64::MIN_POSITIVE,
        -0.0,
        1.0,
        0.0,
    ];
    let total_ticks = 1_050_000usize;
    let per_field = total_ticks / fields.len() + 1;
    let mut ticks = 0usize;
    let mut seen = [0usize; 4];
    let mut limited = 0usize;
    for (fi, (field, pen, d)) in fields.iter().enumerate() {
        let view: FieldView = field.view().unwrap();
        let d = *d;
        for (di, device) in [Device::omni(), Device::desktop(), Device::premium()]
            .into_iter()
            .enumerate()
        {
            let mapping = if d == 6 && di == 2 {
                Mapping::rigid(&device)
            } else {
                Mapping::point(&device, d)
            };
            let body = mapping.is_body();
            let guide = Guide::new(device, mapping);
            let lim = guide.limits;
            let mut state = guide.state();
            let mut out = Forces::default();
            let mut hip = Hip::at(&vec![0.5; d]);
            let mut last = [0.0f64; 6];
            for t in 0..per_field / 3 {
                // A random walk with occasional jumps and garbage.
                let r = rng.unit();
                for k in 0..d {
                    if r < 0.02 {
                        hip.position[k] = specials[(rng.next_u64() % 10) as usize];
                    } else if r < 0.06 {
                        hip.position[k] = -0.5 + 2.0 * rng.unit();
                    } else {
                        let p = hip.position[k];
                        let p = if p.is_finite() && p.abs() < 2.0 {
                            p
                        } else {
                            rng.unit()
                        };
                        hip.position[k] = p + 0.01 * (rng.unit() - 0.5);
                    }
                    hip.velocity[k] = if r > 0.99 {
                        specials[(rng.next_u64() % 10) as usize]
                    } else {
                        rng.unit() - 0.5
                    };
                }
                let contacts = pen.as_ref().map(|c| c as &dyn PenetrationModel);
                guide.query(&view, &mut state, &hip, contacts, &mut out);
                ticks += 1;
                for (b, n) in seen.iter_mut().enumerate() {
                    *n += (out.active >> b & 1) as usize;
                }
                let w = out.wrench;
                assert!(w.iter().all(|x| x.is_finite()), "field {fi}: {w:?}");
                let f = (w[0] * w[0] + w[1] * w[1] + w[2] * w[2]).sqrt();
                let tq = (w[3] * w[3] + w[4] * w[4] + w[5] * w[5]).sqrt();
                let eps = 1e-9;
                assert!(f <= lim.max_force + eps, "force {f}");
                assert!(tq <= lim.max_torque + eps, "torque {tq}");
                let ramp = ((t + 1) as f64 / lim.ramp_ticks as f64).min(1.0);
                assert!(f <= lim.max_force * ramp + eps, "ramp at tick {t}: {f}");
                let df = ((0..3).map(|k| (w[k] - last[k]).powi(2)).sum::<f64>()).sqrt();
                let dt = ((3..6).map(|k| (w[k] - last[k]).powi(2)).sum::<f64>()).sqrt();
                assert!(df <= lim.max_step_force + eps, "jump {df}");
                assert!(dt <= lim.max_step_torque + eps, "torque jump {dt}");
                let raw = guide.mapping.to_device(&out.sum[..d]);
                if (raw[0] - w[0]).abs() + (raw[1] - w[1]).abs() > 1e-9 {
                    limited += 1;
                }
                last = w;
                for v in [out.cspace, out.channel, out.path, out.reaction, out.sum] {
                    assert!(v.iter().all(|x| x.is_finite()));
                }
                let finite = hip.position[..d].iter().all(|x| x.is_finite());
                assert_eq!(
                    out.input_ok,
                    finite && hip.velocity[..d].iter().all(|x| x.is_finite())
                );
                if out.input_ok {
                    let c = out.cell as usize;
                    assert!(c < view.len());
                    let mut centre = [0.0; 8];
                    view.center(c, &mut centre);
                    let s = view.side(c);
                    let mut x = [0.0; 8];
                    for k in 0..d {
                        x[k] = hip.position[k].clamp(0.0, 1.0 - 1e-12);
                    }
                    // A body's C-space takes the guidance of a better cell within a tenth
                    // of the located cell's side; a point's, the located cell's.
                    let located = view.locate(&x[..d]) as usize;
                    let slack = if body {
                        INTO_CELL_DEPTH * view.side(located)
                    } else {
                        0.0
                    };
                    for k in 0..d {
                        assert!((x[k] - centre[k]).abs() <= 0.5 * s + slack + 1e-9);
                    }
                    if out.target != NONE {
                        let next = if view.flags(c) & CHANNEL != 0 {
                            view.next_hf1()
                        } else {
                            view.next_hf2()
                        };
                        if body {
                            assert_eq!(out.target, next[c]);
                        } else {
                            let tracked = if view.flags(c) & CHANNEL != 0 {
                                state.hf1.current()
                            } else {
                                state.hf2.current()
                            };
                            assert_eq!(Some(out.target), tracked.map(|i| next[i as usize]));
                        }
                    }
                } else {
                    assert_eq!(out.active, 0);
                }
            }
        }
    }
    assert!(ticks >= 1_000_000, "{ticks} ticks");
    println!("{ticks} ticks; active cspace/channel/path/reaction {seen:?}; limited {limited}");
    assert!(seen.iter().all(|&n| n > 1000), "{seen:?}");
    assert!(limited > 1000);
}

#[test]
fn levels_switch_off() {
    let p = shipped("bend_corridor.toml");
    let view = p.from_plan.view().unwrap();
    let device = Device::desktop();
    let mut guide = Guide::new(device.clone(), Mapping::point(&device, 2));
    let pen = contacts(&p.scene);
    // Inside the lower-left block: the reaction pushes out.
    let f = guide.probe(&view, &[0.44, 0.3], Some(&pen));
    assert!(f.active_names().any(|n| n == "reaction"));
    assert!(f.reaction[0] > 0.0);
    guide.params.levels.reaction = false;
    let f = guide.probe(&view, &[0.44, 0.3], Some(&pen));
    assert!(!f.active_names().any(|n| n == "reaction"));
    assert_eq!(f.reaction, [0.0; 8]);
    // At the start: in the channel, on the path.
    let f = guide.probe(&view, &p.scene.start, Some(&pen));
    assert!(f.active_names().any(|n| n == "channel"));
    guide.params.levels.channel = false;
    guide.params.levels.path = false;
    let f = guide.probe(&view, &p.scene.start, Some(&pen));
    assert_eq!(f.active, 0);
    assert_eq!(f.wrench, [0.0; 6]);
}

#[test]
fn a_3dof_device_renders_translation_only() {
    let omni = Device::omni();
    let m = Mapping::rigid(&omni);
    assert!(m.translation_only());
    assert_eq!(m.unrendered().collect::<Vec<_>>(), vec![3, 4, 5]);
    let w = m.to_device(&[1.0, 2.0, 3.0, 4.0, 5.0, 6.0]);
    assert_eq!(w, [1.0, 2.0, 3.0, 0.0, 0.0, 0.0]);
    let premium = Device::premium();
    let m = Mapping::rigid(&premium);
    assert!(!m.translation_only());
    let w = m.to_device(&[1.0, 2.0, 3.0, 4.0, 5.0, 6.0]);
    assert_eq!(w, [1.0, 2.0, 3.0, 4.0, 5.0, 6.0]);
    // Workspace round trip.
    let mut ws = [0.0; 8];
    let mut back = [0.0; 8];
    let m = Mapping::point(&omni, 3);
    m.to_workspace(&[0.2, 0.5, 0.9], &mut ws);
    assert!(ws[..3].iter().all(|w| w.abs() <= omni.workspace_radius));
    m.to_cspace(&ws[..3], &mut back);
    assert!((back[0] - 0.2).abs() < 1e-12 && (back[2] - 0.9).abs() < 1e-12);
}
