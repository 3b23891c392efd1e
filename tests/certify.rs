//! Cells classified without samples ([`ValidityChecker::classify_cell`]): on the shipped
//! scenes of every kind, a cell certified free is free at each of 1000 random
//! configurations inside it, and a cell certified obstacle collides at each of them. The
//! cells tried are random cells of several levels, half of them around a colliding
//! configuration so that obstacle cells come up in 6-d too. Also: the shipped SE(3) peg
//! scenes hold the geometry of the OMPL peer benchmark (its `--dump-scene` output, kept
//! beside them), and the rigid motion bound holds for the part's corners.

use std::path::{Path, PathBuf};

use parry3d_f64::math::Vector;

use hfguide::rng::SplitMix;
use hfguide::scene::{Scene, Space};
use hfguide::space::rigid::RigidSpace;
use hfguide::space::workspace::Piece;
use hfguide::space::{CellClass, ValidityChecker};

fn scene_path(name: &str) -> PathBuf {
    Path::new(env!("CARGO_MANIFEST_DIR"))
        .join("scenes")
        .join(name)
}

/// The dimension and the rigid space of a shipped rigid scene.
fn rigid(file: &str) -> (usize, Box<RigidSpace>) {
    let scene = Scene::load(&scene_path(file)).unwrap();
    match scene.space {
        Space::Rigid(space) => (scene.dimension, space),
        _ => panic!("{file} is not rigid"),
    }
}

/// The points `of` gives for each piece of the part, in the part frame.
fn part_points<const N: usize>(
    space: &RigidSpace,
    of: impl Fn(&Piece) -> [Vector; N],
) -> Vec<Vector> {
    space.body.pieces.iter().flat_map(of).collect()
}

/// The six unit directions ±x, ±y, ±z: towards the extreme points of a sphere.
const DIRECTIONS: [Vector; 6] = [
    Vector::X,
    Vector::Y,
    Vector::Z,
    Vector::NEG_X,
    Vector::NEG_Y,
    Vector::NEG_Z,
];

/// A random point of the unit cube.
fn point(rng: &mut SplitMix, d: usize) -> Vec<f64> {
    (0..d).map(|_| rng.unit()).collect()
}

/// The level-`level` cell holding `q`.
fn cell_of(q: &[f64], level: u32) -> (Vec<f64>, Vec<f64>) {
    let n = (1u64 << level) as f64;
    let lo: Vec<f64> = q.iter().map(|x| (x * n).floor().min(n - 1.0) / n).collect();
    let hi: Vec<f64> = lo.iter().map(|l| l + 1.0 / n).collect();
    (lo, hi)
}

struct Tally {
    free: usize,
    obstacle: usize,
    tried: usize,
    queries: u64,
}

/// Tries up to `budget` cells of `levels`, verifying each certified one at 1000 random
/// configurations, until `cap` of each class are verified.
fn verify(file: &str, levels: &[u32], budget: usize, cap: usize, seed: u64) -> Tally {
    let scene = Scene::load(&scene_path(file)).unwrap();
    let checker: &dyn ValidityChecker = scene.checker();
    let d = scene.dimension;
    let mut rng = SplitMix::new(seed);
    let mut t = Tally {
        free: 0,
        obstacle: 0,
        tried: 0,
        queries: 0,
    };
    while t.tried < budget && (t.free < cap || t.obstacle < cap) {
        t.tried += 1;
        let level = levels[t.tried % levels.len()];
        let mut q = point(&mut rng, d);
        if t.tried.is_multiple_of(2) {
            // Around a colliding configuration, when one turns up.
            for _ in 0..2000 {
                if !checker.is_free(&q) {
                    break;
                }
                q = point(&mut rng, d);
            }
        }
        let (lo, hi) = cell_of(&q, level);
        let (class, queries) = checker.classify_cell(&lo, &hi);
        t.queries += queries;
        let free = match class {
            CellClass::Unknown => continue,
            CellClass::Free if t.free < cap => true,
            CellClass::Obstacle if t.obstacle < cap => false,
            _ => continue,
        };
        assert!(queries >= 1, "{file}: a certificate without a query");
        for _ in 0..1000 {
            let x: Vec<f64> = (0..d).map(|k| rng.range(lo[k], hi[k])).collect();
            assert_eq!(
                checker.is_free(&x),
                free,
                "{file}: cell {lo:?}..{hi:?} (level {level}) certified {class:?}, but {x:?} is \
                 not"
            );
        }
        if free {
            t.free += 1;
        } else {
            t.obstacle += 1;
        }
    }
    eprintln!(
        "{file}: {} free and {} obstacle cells verified, {} cells tried, {} queries",
        t.free, t.obstacle, t.tried, t.queries
    );
    t
}

#[test]
fn certified_cspace_cells_hold() {
    for (k, file) in [
        "maze_2d.toml",
        "zigzag_2d.toml",
        "bend_corridor.toml",
        "zigzag_3d.toml",
        "two_windows_3d.toml",
        "window_4d.toml",
    ]
    .into_iter()
    .enumerate()
    {
        let t = verify(file, &[2, 3, 4, 5, 6], 4000, 20, 11 + k as u64);
        assert!(
            t.free >= 20 && t.obstacle >= 20,
            "{file}: too few certified"
        );
    }
}

#[test]
fn certified_rigid_cells_hold() {
    for (k, (file, levels)) in [
        ("peg_se3.toml", &[2u32, 3, 4, 5, 6][..]),
        ("bench/peg_se3_tight.toml", &[4, 5, 6][..]),
        ("peg_in_hole.toml", &[3, 4, 5, 6][..]),
        ("bend_corridor_3d.toml", &[3, 4, 5, 6][..]),
    ]
    .into_iter()
    .enumerate()
    {
        let t = verify(file, levels, 4000, 20, 21 + k as u64);
        assert!(
            t.free >= 20 && t.obstacle >= 20,
            "{file}: too few certified"
        );
    }
}

#[test]
fn a_coarse_cell_whose_positions_are_clear_by_the_part_radius_is_free_at_any_angles() {
    // The peg's level-2 cell with its centre 0.45 to 0.95 m above the plate (r_max of the
    // peg: 0.32 m) and roll, pitch and yaw over a quarter, an eighth and a quarter turn:
    // the part at the cell's centre is nearer to the plate than it can move in the cell,
    // but at no orientation does it reach below 0.13 m.
    let (d, space) = rigid("peg_se3.toml");
    let lo = [0.5, 0.5, 0.75, 0.25, 0.5, 0.5];
    let hi = lo.map(|x| x + 0.25);
    let (plo, phi) = (space.axes.physical(&lo), space.axes.physical(&hi));
    assert!(
        space.body.reach < plo[2] - 0.05,
        "the cell is not clear by r_max"
    );
    // Even a point at the centre position is nearer to the plate than the bound.
    let above = 0.5 * (plo[2] + phi[2]) - 0.05;
    assert!(
        space.cell_bound(&plo, &phi) > above,
        "the centre bound alone would do"
    );
    assert_eq!(space.classify_cell(&lo, &hi), (CellClass::Free, 2));
    let mut rng = SplitMix::new(41);
    for _ in 0..1000 {
        let x: Vec<f64> = (0..d).map(|k| rng.range(lo[k], hi[k])).collect();
        assert!(space.is_free(&x), "{x:?} collides");
    }
    // The cell below, whose positions reach down to the plate, is not certified.
    let down = |mut c: [f64; 6]| {
        c[2] -= 0.25;
        c
    };
    assert_eq!(
        space.classify_cell(&down(lo), &down(hi)).0,
        CellClass::Unknown
    );
}

#[test]
fn certified_robot_cells_hold() {
    let t = verify("tx90_fixture.toml", &[4, 5, 6, 7], 4000, 20, 31);
    assert!(t.free >= 20 && t.obstacle >= 20, "too few certified");
}

/// Random cells of the rigid scenes: every corner of every box piece, at random
/// configurations of the cell, stays within the cell's bound of where it is at the centre.
#[test]
fn rigid_cell_bound_holds_for_the_part_corners() {
    for file in ["peg_se3.toml", "peg_in_hole.toml"] {
        let (_, space) = rigid(file);
        let corners = part_points(&space, |pc| {
            let h = pc.shape.as_cuboid().unwrap().half_extents;
            std::array::from_fn::<_, 8, _>(|s| {
                let sign = |b: usize| if s & b == 0 { -1.0 } else { 1.0 };
                pc.pose
                    .transform_point(Vector::new(sign(1) * h.x, sign(2) * h.y, sign(4) * h.z))
            })
        });
        let mut rng = SplitMix::new(5);
        for level in 1..=6 {
            for _ in 0..50 {
                let (lo, hi) = cell_of(&point(&mut rng, 6), level);
                let (plo, phi) = (space.axes.physical(&lo), space.axes.physical(&hi));
                let c: Vec<f64> = plo.iter().zip(&phi).map(|(a, b)| 0.5 * (a + b)).collect();
                let bound = space.cell_bound(&plo, &phi);
                let at_c = RigidSpace::pose(&c);
                for _ in 0..20 {
                    let x: Vec<f64> = (0..6).map(|k| rng.range(plo[k], phi[k])).collect();
                    let at_x = RigidSpace::pose(&x);
                    for p in &corners {
                        let moved = (at_x.transform_point(*p) - at_c.transform_point(*p)).length();
                        assert!(moved <= bound * (1.0 + 1e-12), "{file}: {moved} > {bound}");
                    }
                }
            }
        }
    }
}

/// Random straight segments of the rigid scenes: the path length of every corner of the
/// part along the segment (summed over fine steps) stays within the motion bound that
/// spaces the local planner's checks.
#[test]
fn rigid_motion_bound_holds_along_segments() {
    for file in ["peg_se3.toml", "bend_corridor_3d.toml"] {
        let (d, space) = rigid(file);
        // The bounding sphere of each piece's corners: the farthest points from the frame.
        let far = part_points(&space, |pc| {
            let r = pc.shape.compute_local_bounding_sphere().radius;
            DIRECTIONS.map(|v| pc.pose.transform_point(v * r))
        });
        let mut rng = SplitMix::new(8);
        for _ in 0..300 {
            let a = space.axes.physical(&point(&mut rng, d));
            let b = space.axes.physical(&point(&mut rng, d));
            let bound = space.displacement_bound(&a, &b);
            let steps = 2000;
            let mut travelled = vec![0.0; far.len()];
            let mut prev = RigidSpace::interpolate(&a, &b, 0.0);
            for k in 1..=steps {
                let now = RigidSpace::interpolate(&a, &b, k as f64 / steps as f64);
                for (t, p) in travelled.iter_mut().zip(&far) {
                    *t += (now.transform_point(*p) - prev.transform_point(*p)).length();
                }
                prev = now;
            }
            for t in travelled {
                assert!(
                    t <= bound * (1.0 + 1e-9),
                    "{file}: {t} > {bound} from {a:?} to {b:?}"
                );
            }
        }
    }
}

/// Random cells of the TX-90 scene: points of every link (the extreme points of its
/// pieces' bounding spheres) move from the centre configuration to any configuration of
/// the cell by at most Σ_{j<k} |Δq_j| R_j, and relative to any earlier link a by at most
/// Σ_{a≤j<k} |Δq_j| R_j: the bounds behind the robot's cell classes and motion steps.
#[test]
fn robot_lever_bounds_hold() {
    let scene = Scene::load(&scene_path("tx90_fixture.toml")).unwrap();
    let Space::Robot(space) = &scene.space else {
        panic!("not a robot scene");
    };
    let n = space.chain.dof();
    let points: Vec<Vec<Vector>> = space
        .chain
        .links
        .iter()
        .map(|pieces| {
            pieces
                .iter()
                .flat_map(|pc| {
                    let bs = pc.shape.compute_local_bounding_sphere();
                    DIRECTIONS.map(|v| pc.pose.transform_point(bs.center + v * bs.radius))
                })
                .collect()
        })
        .collect();
    let mut rng = SplitMix::new(12);
    for level in 0..=6 {
        for _ in 0..40 {
            let (lo, hi) = cell_of(&point(&mut rng, n), level);
            let (qlo, qhi) = (space.joints(&lo), space.joints(&hi));
            let c: Vec<f64> = qlo.iter().zip(&qhi).map(|(a, b)| 0.5 * (a + b)).collect();
            let arm: Vec<f64> = (0..n)
                .map(|j| 0.5 * (qhi[j] - qlo[j]) * space.lever[j])
                .collect();
            let at_c = space.chain.link_poses(&space.base, &c);
            for _ in 0..20 {
                let q: Vec<f64> = (0..n).map(|j| rng.range(qlo[j], qhi[j])).collect();
                let at_q = space.chain.link_poses(&space.base, &q);
                for k in 1..=n {
                    for a in 0..k {
                        let bound: f64 = arm[a..k].iter().sum();
                        // Link k's points in link a's frame.
                        let (rc, rq) = (at_c[a].inverse() * at_c[k], at_q[a].inverse() * at_q[k]);
                        for p in &points[k] {
                            let moved = (rq.transform_point(*p) - rc.transform_point(*p)).length();
                            assert!(
                                moved <= bound * (1.0 + 1e-9) + 1e-12,
                                "link {k} relative to {a}: {moved} > {bound}"
                            );
                        }
                    }
                }
            }
        }
    }
}

#[derive(serde::Deserialize)]
struct OmplBox {
    lo: Vec<f64>,
    hi: Vec<f64>,
}

#[derive(serde::Deserialize)]
struct OmplPeg {
    half_extents: Vec<f64>,
}

#[derive(serde::Deserialize)]
struct OmplPose {
    xyz: Vec<f64>,
    axis: Vec<f64>,
    angle_deg: f64,
}

#[derive(serde::Deserialize)]
struct OmplScene {
    centre_bounds: Vec<f64>,
    obstacles_aabb: Vec<OmplBox>,
    peg: OmplPeg,
    start: OmplPose,
    goal: OmplPose,
}

/// scenes/peg_se3.toml and scenes/bench/peg_se3_tight.toml against the geometry that
/// `ompl_se3.py --scene peg --hole-half H --dump-scene` writes (kept beside them).
#[test]
fn peg_scenes_match_the_ompl_benchmark() {
    for (toml, json) in [
        ("peg_se3.toml", "bench/peg_se3.ompl.json"),
        ("bench/peg_se3_tight.toml", "bench/peg_se3_tight.ompl.json"),
    ] {
        let scene = Scene::load(&scene_path(toml)).unwrap();
        let ompl: OmplScene =
            serde_json::from_str(&std::fs::read_to_string(scene_path(json)).unwrap()).unwrap();
        let Space::Rigid(space) = &scene.space else {
            panic!("{toml} is not rigid");
        };
        let close = |a: f64, b: f64| (a - b).abs() < 1e-12;
        // Centre bounds, and all of SO(3) in roll-pitch-yaw.
        for i in 0..3 {
            assert!(close(space.axes.lo[i], ompl.centre_bounds[2 * i]), "{toml}");
            assert!(
                close(space.axes.hi[i], ompl.centre_bounds[2 * i + 1]),
                "{toml}"
            );
        }
        let pi = std::f64::consts::PI;
        for (i, half) in [(3, pi), (4, pi / 2.0), (5, pi)] {
            assert!(close(space.axes.lo[i], -half) && close(space.axes.hi[i], half));
        }
        // The peg.
        assert_eq!(space.body.pieces.len(), 1);
        let peg = &space.body.pieces[0];
        let h = peg.shape.as_cuboid().unwrap().half_extents;
        for (i, x) in [h.x, h.y, h.z].into_iter().enumerate() {
            assert!(close(x, ompl.peg.half_extents[i]), "{toml}: peg");
        }
        assert!(peg.pose.translation.length() < 1e-15);
        // The plate: the same boxes, in the same order.
        let obstacles = &space.obstacles.pieces();
        assert_eq!(obstacles.len(), ompl.obstacles_aabb.len());
        for (ob, b) in obstacles.iter().zip(&ompl.obstacles_aabb) {
            assert!(ob.shape.as_cuboid().is_some());
            let aabb = ob.shape.compute_aabb(&ob.pose);
            for i in 0..3 {
                assert!(
                    close(aabb.mins[i], b.lo[i]),
                    "{toml}: {aabb:?} vs {:?}",
                    b.lo
                );
                assert!(
                    close(aabb.maxs[i], b.hi[i]),
                    "{toml}: {aabb:?} vs {:?}",
                    b.hi
                );
            }
        }
        // Start and goal poses (OMPL: axis-angle).
        for (u, pose) in [(&scene.start, &ompl.start), (&scene.goal, &ompl.goal)] {
            let ours = space.pose_at(u);
            let axis = Vector::new(pose.axis[0], pose.axis[1], pose.axis[2]).normalize();
            let theirs =
                parry3d_f64::math::Rotation::from_axis_angle(axis, pose.angle_deg.to_radians());
            assert!(ours.rotation.angle_between(theirs) < 1e-9, "{toml}");
            for i in 0..3 {
                assert!(close(ours.translation[i], pose.xyz[i]), "{toml}");
            }
        }
    }
}

/// How much of the SE(3) pegs certifies, level by level, over uniformly random cells:
/// the share left unknown must fall as the cells shrink (the bounds shrink with them), and
/// the counts are printed (`cargo test --test certify -- --nocapture peg_se3`).
#[test]
fn peg_se3_certifies_more_as_cells_shrink() {
    for file in ["peg_se3.toml", "bench/peg_se3_tight.toml"] {
        let scene = Scene::load(&scene_path(file)).unwrap();
        let checker = scene.checker();
        let mut rng = SplitMix::new(99);
        let mut last_unknown = f64::INFINITY;
        for level in 3..=7 {
            let cells = 5000;
            let (mut free, mut obstacle, mut queries) = (0, 0, 0);
            for _ in 0..cells {
                let (lo, hi) = cell_of(&point(&mut rng, 6), level);
                let (class, q) = checker.classify_cell(&lo, &hi);
                queries += q;
                match class {
                    CellClass::Free => free += 1,
                    CellClass::Obstacle => obstacle += 1,
                    CellClass::Unknown => {}
                }
            }
            let share = |n: usize| 100.0 * n as f64 / cells as f64;
            let unknown = share(cells - free - obstacle);
            println!(
                "{file} level {level}: free {:.1} %, obstacle {:.1} %, unknown {unknown:.1} %, \
                 {:.2} queries per cell",
                share(free),
                share(obstacle),
                queries as f64 / cells as f64
            );
            assert!(unknown < last_unknown, "{file}: level {level}");
            assert!(obstacle > 0 || level < 5, "{file}: level {level}");
            last_unknown = unknown;
        }
    }
}
