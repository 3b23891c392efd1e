//! Joint-space guidance rendered at the TX-90's tool (`kind = "robot"`): the tool wrench
//! does the joint force's work (power consistency), damped least squares keeps it finite
//! at a singular wrist, following the rendered force descends the harmonic field (on the
//! 6-DOF Premium, and on the 3-DOF Omni, whose walk keeps the tool's orientation: cell
//! guidance asks only for the joints that cross into the next cell), and the link
//! contacts' joint torques match the depth they come from. Path guidance attracts to the
//! part of the path inside the HIP's cell.

use std::path::Path;
use std::sync::OnceLock;

use hfguide::field::{FieldBuf, FieldView, CHANNEL};
use hfguide::guidance::arm::{log, LAMBDA_MAX, SIGMA_DAMPED};
use hfguide::guidance::primitives::nearest_on_segment;
use hfguide::guidance::{
    active, path, Device, Guide, Levels, Limiter, Mapping, PenetrationModel, SafetyLimits,
};
use hfguide::scene::{Scene, Space};
use hfguide::sim::RobotPenetration;
use hfguide::space::MAX_DIM;
use parry3d_f64::math::{Pose, Rotation, Vector};

fn fixture() -> Scene {
    Scene::load(&Path::new(env!("CARGO_MANIFEST_DIR")).join("scenes/tx90_fixture.toml")).unwrap()
}

fn mapping(scene: &Scene, device: &Device) -> Mapping {
    hfguide::sim::mapping::for_scene(scene, device).unwrap()
}

fn lcg(state: &mut u64) -> f64 {
    *state = state
        .wrapping_mul(6364136223846793005)
        .wrapping_add(1442695040888963407);
    (*state >> 11) as f64 / (1u64 << 53) as f64
}

/// The fixture's field, planned once for the whole file.
fn field() -> &'static FieldBuf {
    static FIELD: OnceLock<FieldBuf> = OnceLock::new();
    FIELD.get_or_init(|| {
        let scene = fixture();
        hfguide::sim::plan_field(&scene, scene.planner.clone()).unwrap()
    })
}

/// A guide for `device` on `scene` with cell guidance only (C-space and channel levels):
/// no path guidance, no reaction.
fn cell_guide(scene: &Scene, device: &Device) -> Guide {
    let mut guide = Guide::new(device.clone(), mapping(scene, device));
    guide.params.levels = Levels {
        cspace: true,
        channel: true,
        path: false,
        reaction: false,
    };
    guide
}

#[test]
fn the_tool_wrench_does_the_joint_forces_work_at_200_configurations() {
    let scene = fixture();
    let m = mapping(&scene, &Device::premium());
    let arm = m.arm().unwrap();
    let d = arm.dimension();
    assert_eq!(d, 6);
    let mut rng = 7u64;
    let (mut tested, mut tries) = (0, 0);
    while tested < 200 {
        tries += 1;
        assert!(tries < 2000, "too few non-singular configurations");
        let u: Vec<f64> = (0..d).map(|_| lcg(&mut rng)).collect();
        let fq: Vec<f64> = (0..d).map(|_| 2.0 * lcg(&mut rng) - 1.0).collect();
        let du: Vec<f64> = (0..d).map(|_| 2.0 * lcg(&mut rng) - 1.0).collect();
        let (w, _) = arm.tool_wrench(&u, &fq);
        if w.sigma_min < SIGMA_DAMPED {
            continue;
        }
        assert_eq!(w.damping, 0.0, "no damping away from singularities");
        // δx by central differences of the forward kinematics (independent of the
        // Jacobian): tool displacement and world rotation vector per unit of t.
        let h = 1e-5;
        let at = |t: f64| -> Pose {
            let ut: Vec<f64> = (0..d).map(|k| u[k] + t * du[k]).collect();
            let mut q = [0.0; MAX_DIM];
            arm.joints(&ut, &mut q);
            arm.tool_pose(&q[..arm.dof()])
        };
        let (plus, minus) = (at(h), at(-h));
        let dp = (plus.translation - minus.translation) / (2.0 * h);
        let dr = log(plus.rotation * minus.rotation.inverse()) / (2.0 * h);
        let dx = [dp.x, dp.y, dp.z, dr.x, dr.y, dr.z];
        let dq: Vec<f64> = (0..d).map(|k| arm.span(k) * du[k]).collect();
        let joint: f64 = (0..d).map(|k| fq[k] * dq[k]).sum();
        let tool: f64 = (0..6).map(|i| w.wrench[i] * dx[i]).sum();
        let scale = fq.iter().map(|x| x * x).sum::<f64>().sqrt()
            * dq.iter().map(|x| x * x).sum::<f64>().sqrt();
        assert!(
            (joint - tool).abs() <= 1e-9 * joint.abs().max(scale),
            "u = {u:?}: F_q·δq = {joint}, w·δx = {tool}"
        );
        tested += 1;
    }
}

#[test]
fn at_a_singular_wrist_the_wrench_is_damped_finite_and_within_the_device_limit() {
    let scene = fixture();
    for device in [Device::omni(), Device::premium()] {
        let m = mapping(&scene, &device);
        let arm = m.arm().unwrap();
        // Joint 5 at 0 (its range starts there): joints 4 and 6 aligned.
        let u = [0.4, 0.5, 0.5, 0.5, 0.0, 0.5];
        let mut r = hfguide::guidance::Rendered::default();
        let f = [3.0, -2.0, 1.0, 4.0, -3.0, 5.0];
        m.render(&f, &u, &mut r);
        assert!(r.sigma_min < 1e-9, "wrist aligned: σ_min = {}", r.sigma_min);
        assert!((r.damping - LAMBDA_MAX).abs() < 1e-12, "λ = {}", r.damping);
        assert!(r.wrench.iter().chain(&r.tool).all(|x| x.is_finite()));
        // |w_weighted| ≤ |F_q| / 2λ.
        let fq: f64 = (0..6)
            .map(|k| (arm.lever[k] * f[k]).powi(2))
            .sum::<f64>()
            .sqrt();
        let weighted = (0..6)
            .map(|i| {
                let x = if i < 3 { r.tool[i] } else { r.tool[i] / 0.1 };
                x * x
            })
            .sum::<f64>()
            .sqrt();
        assert!(weighted <= fq / (2.0 * LAMBDA_MAX) * (1.0 + 1e-9));
        let mut limiter = Limiter::new(SafetyLimits::for_device(&device).clamp_only());
        let out = limiter.apply(&r.wrench);
        let force = (out[0] * out[0] + out[1] * out[1] + out[2] * out[2]).sqrt();
        assert!(force <= device.max_force + 1e-12, "{force}");
        if !device.has_torque() {
            assert!(out[3..].iter().all(|&t| t == 0.0));
            assert!(r.tool_lost[3..].iter().any(|&t| t != 0.0));
        }
        // Just off the singularity the damping fades continuously.
        let near = [0.4, 0.5, 0.5, 0.5, 1e-3, 0.5];
        m.render(&f, &near, &mut r);
        assert!(r.damping > 0.0 && r.damping < LAMBDA_MAX);
    }
}

/// Walks the tool along the rendered wrench (through IK, as the operator's hand would
/// follow it) and returns (in channel, HF value) at each step, until the final cell.
fn walk(guide: &Guide, view: &FieldView, u0: &[f64], steps: usize) -> Vec<(bool, f64)> {
    let arm = guide.mapping.arm().unwrap();
    let d = arm.dimension();
    let mut u = u0.to_vec();
    let mut out = Vec::new();
    for _ in 0..steps {
        let f = guide.probe(view, &u, None);
        let cell = f.cell as usize;
        let inside = view.flags(cell) & CHANNEL != 0;
        out.push((
            inside,
            if inside {
                view.hf1()[cell]
            } else {
                view.hf2()[cell]
            },
        ));
        if f.target == hfguide::field::NONE {
            break;
        }
        let mut q = [0.0; MAX_DIM];
        arm.joints(&u, &mut q);
        let tool = arm.tool_pose(&q[..arm.dof()]);
        let w = arm.tool_wrench_of_device(&f.wrench, &tool);
        let (fv, tv) = (Vector::new(w[0], w[1], w[2]), Vector::new(w[3], w[4], w[5]));
        // Along the wrench in the metric it is chosen in (a radian counts as 0.1 m):
        // δp = s f, δθ = s m / (0.1 m)², 2 mm per step in that metric. Then
        // F_q · δq = w · δx > 0: each step does positive work against the guidance spring.
        let len = (fv.length_squared() + (tv / 0.1).length_squared()).sqrt();
        if !(len > 1e-12) {
            break;
        }
        let s = 0.002 / len;
        let target = Pose::from_parts(
            tool.translation + fv * s,
            Rotation::from_scaled_axis(tv * (s / 0.01)) * tool.rotation,
        );
        let mut next = vec![0.0; d];
        arm.inverse_kinematics(&target, &u, &mut next);
        u = next;
    }
    out
}

#[test]
fn following_the_rendered_tool_force_descends_the_field_from_20_starts() {
    let scene = fixture();
    let field = field();
    let view = field.view().unwrap();
    let Space::Robot(space) = &scene.space else {
        panic!("a robot scene");
    };
    for device in [Device::omni(), Device::premium()] {
        let guide = cell_guide(&scene, &device);
        let mut rng = 11u64;
        let mut starts = 0;
        let mut tries = 0;
        while starts < 20 {
            tries += 1;
            assert!(tries < 5000);
            let u: Vec<f64> = (0..6).map(|_| 0.1 + 0.8 * lcg(&mut rng)).collect();
            if space.collision(&space.joints(&u)).is_some() {
                continue;
            }
            let f = guide.probe(&view, &u, None);
            if f.target == hfguide::field::NONE {
                continue;
            }
            starts += 1;
            let path = walk(&guide, &view, &u, 400);
            // Downhill: the walk reaches a cell of lower HF2 outside the channel, enters
            // the channel, or reaches a cell of lower HF1 inside it.
            let first = path[0];
            let lower = |p: &(bool, f64)| match (first.0, p.0) {
                (false, true) => true,
                (a, b) if a == b => p.1 < first.1,
                _ => false,
            };
            let descended = path.iter().any(lower);
            let last = *path.last().unwrap();
            assert!(
                descended,
                "{}: from {u:?}: (in channel, HF) {first:?} -> {last:?} in {} steps",
                device.name,
                path.len()
            );
        }
    }
}

#[test]
fn link_contact_torques_are_minus_the_gradient_of_the_contact_energy() {
    let scene = fixture();
    let Space::Robot(space) = &scene.space else {
        panic!("a robot scene");
    };
    let pen = RobotPenetration::new(space.as_ref().clone());
    // Configurations of the joint ranges with a clear contact (the tool or a link in the
    // table or the fixture), 2 to 20 mm deep.
    let mut rng = 3u64;
    let mut found = Vec::new();
    for _ in 0..20000 {
        let u: Vec<f64> = (0..6).map(|_| lcg(&mut rng)).collect();
        let q = space.joints(&u);
        if pen
            .contacts(&q, &[0.0; 6], 1.0, 0.0)
            .is_some_and(|c| c.depth > 0.002 && c.depth < 0.02)
        {
            found.push(q);
            if found.len() == 5 {
                break;
            }
        }
    }
    assert_eq!(found.len(), 5, "too few configurations in contact");
    for q in found {
        energy_gradient(&pen, space, &q);
    }
}

fn energy_gradient(
    pen: &RobotPenetration,
    space: &hfguide::space::robot::space::RobotSpace,
    q: &[f64],
) {
    let q = q.to_vec();
    let k = 1000.0;
    let c = pen.contacts(&q, &[0.0; 6], k, 0.0).unwrap();
    assert!(c.count >= 1 && c.energy > 0.0);
    for j in 0..6 {
        let h = 1e-7;
        let (mut a, mut b) = (q.clone(), q.clone());
        a[j] += h;
        b[j] -= h;
        let ea = pen.contacts(&a, &[0.0; 6], k, 0.0).unwrap().energy;
        let eb = pen.contacts(&b, &[0.0; 6], k, 0.0).unwrap().energy;
        let grad = (ea - eb) / (2.0 * h);
        assert!(
            (c.torques[j] + grad).abs()
                <= 1e-4 * c.torques.iter().fold(1e-3f64, |m, t| m.max(t.abs())),
            "joint {j}: τ = {}, −∂E/∂q = {} (depth {} m, {} contacts)",
            c.torques[j],
            -grad,
            c.depth,
            c.count
        );
    }
    // Through the trait, per C-space axis: the same torques.
    let mut tau = [0.0; 6];
    let u = space.axes.unit(&q);
    pen.joint_torques(&u, &[0.0; 6], k, 0.0, &mut tau).unwrap();
    for j in 0..6 {
        assert!((tau[j] - c.torques[j]).abs() <= 1e-9 * (1.0 + c.torques[j].abs()));
    }
}

/// Cell guidance in joint space: at the fixture's start (joints 1, 4, 5 and 6 exactly where
/// level-2 cells meet) the HIP gets the channel's guidance, not HF2's pull into it; and
/// wherever cell guidance pulls, it pulls only on the joints on which the HIP lies outside
/// the next cell (the others keep the operator's values), towards that cell.
#[test]
fn joint_space_cell_guidance_moves_only_the_joints_that_cross_into_the_next_cell() {
    let scene = fixture();
    let view = field().view().unwrap();
    let device = Device::omni();
    let guide = cell_guide(&scene, &device);
    let at_start = guide.probe(&view, &scene.start, None);
    assert_ne!(
        view.flags(at_start.cell as usize) & CHANNEL,
        0,
        "{at_start:?}"
    );
    let mut rng = 5u64;
    let mut pulled = 0;
    for _ in 0..500 {
        let u: Vec<f64> = (0..6).map(|_| lcg(&mut rng)).collect();
        let f = guide.probe(&view, &u, None);
        if f.target == hfguide::field::NONE || f.target == view.goal_cell() {
            continue;
        }
        let j = f.target as usize;
        let level = if view.flags(f.cell as usize) & CHANNEL != 0 {
            &f.channel
        } else {
            &f.cspace
        };
        let mut c = [0.0; MAX_DIM];
        view.center(j, &mut c);
        let half = 0.5 * view.side(j);
        let mut crossing = 0;
        for k in 0..6 {
            let outside = (u[k] - c[k]).abs() > half;
            if outside {
                crossing += 1;
                assert!(
                    level[k] * (c[k] - u[k]) > 0.0,
                    "at {u:?}: joint {k} pulled away from cell {j}: {level:?}"
                );
            } else {
                assert_eq!(level[k], 0.0, "at {u:?}: joint {k} is inside cell {j}");
            }
        }
        assert!(
            crossing > 0,
            "at {u:?}: the next cell {j} already holds the HIP"
        );
        pulled += 1;
    }
    assert!(pulled > 100, "{pulled}");
}

/// The cosine of the angle between `a` and `b`.
fn cosine(a: &[f64], b: &[f64]) -> f64 {
    let dot: f64 = a.iter().zip(b).map(|(x, y)| x * y).sum();
    let n = |v: &[f64]| v.iter().map(|x| x * x).sum::<f64>().sqrt();
    dot / (n(a) * n(b))
}

/// Path guidance in joint space (the fixture's goal cell, the only cell where it acts)
/// attracts to the nearest point of the path's part inside the HIP's cell: the pull leads
/// to a point of the cell, so along a straight line that stays in the cell, and the
/// Premium renders it as it is (the wrench is worth a positive multiple of the pull on
/// every joint). For some of these HIPs the nearest point of the whole path lies outside
/// the cell, on the way to the via point the path comes from, which a pull to it would
/// lead back to.
#[test]
fn joint_space_path_guidance_leads_to_the_path_inside_the_goal_cell() {
    let scene = fixture();
    let view = field().view().unwrap();
    let device = Device::premium();
    let mut guide = Guide::new(device.clone(), mapping(&scene, &device));
    guide.params.levels = Levels {
        cspace: false,
        channel: false,
        path: true,
        reaction: false,
    };
    let g = view.goal_cell();
    let mut c = [0.0; MAX_DIM];
    view.center(g as usize, &mut c);
    let half = 0.5 * view.side(g as usize);
    let inside = |p: &[f64]| (0..6).all(|k| (p[k] - c[k]).abs() <= half * (1.0 + 1e-6));
    let reach = guide.params.path_reach;
    let gain = guide.params.path.gain;
    let (d, vertices, whole) = (6, view.path_vertices(), view.path());
    let mut rng = 13u64;
    let (mut pulled, mut outside) = (0, 0);
    for _ in 0..2000 {
        let u: Vec<f64> = (0..d)
            .map(|k| c[k] + half * (2.0 * lcg(&mut rng) - 1.0))
            .collect();
        let f = guide.probe(&view, &u, None);
        if f.cell != g || f.active & active::PATH == 0 || f.path[..d].iter().all(|&x| x == 0.0) {
            continue;
        }
        let mut p = [0.0; MAX_DIM];
        let (_, dist) = path::nearest_in_cell(&view, g, &u, reach, &mut p[..d]).unwrap();
        assert!(dist <= reach);
        assert!(
            inside(&p),
            "at {u:?}: the pull leads to {p:?}, outside the goal cell"
        );
        // At rest the pull is a positive multiple of gain ⊙ (p − u).
        let spring: Vec<f64> = (0..d).map(|k| gain[k] * (p[k] - u[k])).collect();
        assert!(
            cosine(&f.path[..d], &spring) > 1.0 - 1e-9,
            "at {u:?}: {:?} vs {spring:?}",
            &f.path[..d]
        );
        if f.rendering.damping == 0.0 {
            let mut worth = [0.0; MAX_DIM];
            guide
                .mapping
                .from_device_at(&f.rendering.wrench, &u, &mut worth);
            assert!(
                cosine(&worth[..d], &f.path[..d]) > 1.0 - 1e-9,
                "at {u:?}: rendered {:?} for {:?}",
                &worth[..d],
                &f.path[..d]
            );
        }
        // The nearest point of the whole path.
        let mut best = (f64::INFINITY, [0.0; MAX_DIM]);
        for s in 0..vertices - 1 {
            let mut q = [0.0; MAX_DIM];
            let a = &whole[s * d..s * d + d];
            let b = &whole[s * d + d..s * d + 2 * d];
            let dist = nearest_on_segment(&u, a, b, &mut q[..d]);
            if dist < best.0 {
                best = (dist, q);
            }
        }
        if !inside(&best.1) {
            outside += 1;
        }
        pulled += 1;
    }
    assert!(pulled > 100, "{pulled} HIPs pulled");
    assert!(
        outside > 0,
        "the whole path's nearest point always lies in the goal cell"
    );
}
