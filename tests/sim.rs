//! The simulated teleoperation loop: determinism under a seed, passivity of the
//! wave-variable channel, IK round trips to 1e-9, and device forces within the maximum in
//! every run; plus the command's outputs and bad input.

use std::path::{Path, PathBuf};
use std::process::Command;

use hfguide::field::FieldBuf;
use hfguide::guidance::Device;
use hfguide::rng::SplitMix;
use hfguide::scene::Scene;
use hfguide::sim::channel::{Channel, ChannelParams};
use hfguide::sim::run::{run, write_trace};
use hfguide::sim::{plan_field, GuidanceChoice, Robot, SimConfig, Style, TraceRow, FORCE_LIMIT_N};
use parry3d_f64::math::{Pose, Vector};

fn scene_path(name: &str) -> PathBuf {
    Path::new(env!("CARGO_MANIFEST_DIR"))
        .join("scenes")
        .join(name)
}

/// The bend corridor planned at max level 5 (fast in the debug profile).
fn corridor() -> (Scene, FieldBuf) {
    let scene = Scene::load(&scene_path("bend_corridor.toml")).unwrap();
    let mut config = scene.planner.clone();
    config.max_level = 5;
    let field = plan_field(&scene, config).unwrap();
    (scene, field)
}

#[test]
fn runs_are_deterministic_under_a_seed() {
    let (scene, field) = corridor();
    let view = field.view().unwrap();
    let dir = tempfile::tempdir().unwrap();
    let mut texts = Vec::new();
    for k in 0..2 {
        let mut cfg = SimConfig::new(Style::Drifting, GuidanceChoice::All, Device::omni(), 7);
        cfg.duration_s = 6.0;
        cfg.channel.delay_s = 0.02;
        cfg.channel.jitter_s = 0.005;
        cfg.channel.loss = 0.02;
        cfg.channel.wave = true;
        let r = run(&scene, &view, &cfg).unwrap();
        let p = dir.path().join(format!("trace{k}.csv"));
        write_trace(&p, &r).unwrap();
        texts.push((
            serde_json::to_string(&r.summary).unwrap(),
            std::fs::read_to_string(&p).unwrap(),
        ));
    }
    assert_eq!(texts[0].0, texts[1].0);
    assert_eq!(texts[0].1, texts[1].1);
    assert!(texts[0].1.lines().count() > 1000);
    // Another seed gives another run.
    let mut cfg = SimConfig::new(Style::Drifting, GuidanceChoice::All, Device::omni(), 8);
    cfg.duration_s = 6.0;
    let other = run(&scene, &view, &cfg).unwrap();
    assert_ne!(serde_json::to_string(&other.summary).unwrap(), texts[0].0);
}

/// Drives a channel over 3 axes for `ticks` ticks in the stiff contact set-up: the master
/// moves at random velocities, the slave pushes on a stiff wall at 0 (400 N/m) plus random
/// forces. Returns the lowest energy that has gone into the channel, and its tick,
/// integrated here from what the two ports exchange with the test: at the master
/// `F_m · ẋ_m` (the force the master port returns, at the test's own velocity), at the
/// slave `F_s · ẋ_s` (the test's force, at the velocity of the positions the slave port
/// commands); the channel's own energy counter is not used.
fn lowest_port_energy(params: ChannelParams, ticks: u64) -> (f64, u64) {
    let dt = params.dt;
    let mut ch = Channel::new(params, 3, &[0.0; 3], 11);
    let mut rng = SplitMix::new(3);
    let (mut x_m, mut v_m) = ([0.0f64; 3], [0.0f64; 3]);
    let (mut f_s, mut x_s_before) = ([0.0f64; 3], [0.0f64; 3]);
    let (mut energy, mut lowest) = (0.0f64, (0.0f64, 0u64));
    for tick in 0..ticks {
        for k in 0..3 {
            v_m[k] = 0.9 * v_m[k] + 0.05 * rng.normal();
            x_m[k] += dt * v_m[k];
        }
        let f_m = ch.master(tick, &x_m, &v_m);
        let x_s = ch.slave(tick, &f_s);
        for k in 0..3 {
            let v_s = (x_s[k] - x_s_before[k]) / dt;
            energy += (f_m[k] * v_m[k] - f_s[k] * v_s) * dt;
        }
        if energy < lowest.0 {
            lowest = (energy, tick);
        }
        x_s_before = [x_s[0], x_s[1], x_s[2]];
        for k in 0..3 {
            f_s[k] = 400.0 * x_s[k].max(0.0) + 0.1 * rng.normal();
        }
    }
    lowest
}

#[test]
fn wave_channel_is_passive_under_delay_jitter_and_loss() {
    for (delay, jitter, loss) in [(0.05, 0.0, 0.0), (0.15, 0.02, 0.05), (0.2, 0.05, 0.2)] {
        let params = ChannelParams {
            delay_s: delay,
            jitter_s: jitter,
            loss,
            wave: true,
            impedance: 2.0,
            drift_gain: 0.0,
            ..ChannelParams::default()
        };
        let (lowest, tick) = lowest_port_energy(params, 60_000);
        assert!(
            lowest >= -1e-9,
            "delay {delay}: the ports took {lowest:e} J out of the channel by tick {tick}"
        );
    }
    // The same check catches the naive channel in the same set-up: it gives out energy.
    for delay in [0.05, 0.15] {
        let params = ChannelParams {
            delay_s: delay,
            wave: false,
            ..ChannelParams::default()
        };
        let (lowest, _) = lowest_port_energy(params, 60_000);
        assert!(
            lowest < -1e-2,
            "naive channel at delay {delay}: lowest energy {lowest:e} J"
        );
    }
}

/// A step the speed limits hold back keeps the tool on its straight line to the target
/// (position on the segment, orientation on the slerp between), as a controller in
/// Cartesian mode moves it, and no joint beyond its limit. Going straight to a far IK
/// solution in joint space, a wrist swinging joints 4 and 6 near the singularity turned
/// the tool off its line.
#[test]
fn a_speed_limited_step_keeps_the_tool_on_its_line() {
    let mut robot = Robot::tx90(Pose::from_translation(Vector::new(0.0, 0.0, 0.1))).unwrap();
    let dt = 1e-3;
    let mut rng = SplitMix::new(7);
    let mut limited = 0;
    for _ in 0..50 {
        // Away from the wrist singularity, where no part of a line can be followed.
        let q0: Vec<f64> = (0..6)
            .map(|i| {
                let (lo, hi) = (robot.lo[i], robot.hi[i]);
                let x = 0.5 * (lo + hi) + 0.4 * (hi - lo) * (rng.unit() - 0.5);
                if i == 4 && x.abs() < 0.3 {
                    0.6
                } else {
                    x
                }
            })
            .collect();
        let q1: Vec<f64> = q0.iter().map(|x| x + 0.6 * (rng.unit() - 0.5)).collect();
        let target = robot.chain.flange_pose(&robot.base, &q1) * robot.tcp;
        robot.q = q0.clone();
        let from = robot.tool();
        let before = robot.counts().0;
        let got = robot.step(&target, dt);
        let worst = (0..6)
            .map(|i| (robot.q[i] - q0[i]).abs() / (robot.speed[i] * dt))
            .fold(0.0, f64::max);
        assert!(
            worst <= 1.0 + 1e-9,
            "a joint beyond its speed limit: {worst}"
        );
        if robot.counts().0 == before {
            continue;
        }
        limited += 1;
        let way = target.translation - from.translation;
        let s =
            ((got.translation - from.translation).dot(way) / way.length_squared()).clamp(0.0, 1.0);
        let off = (got.translation - (from.translation + way * s)).length();
        let mut dr = from.rotation.slerp(target.rotation, s) * got.rotation.inverse();
        if dr.w < 0.0 {
            dr = -dr;
        }
        let turn = dr.to_scaled_axis().length();
        assert!(
            off < 1e-4 && turn < 1e-3,
            "off the line by {off} m and {turn} rad at s = {s}"
        );
        assert!(s > 0.0, "no progress");
    }
    assert!(
        limited > 25,
        "only {limited} of 50 steps were speed-limited"
    );
}

#[test]
fn ik_round_trips_forward_kinematics_to_1e_9() {
    let robot = Robot::tx90(Pose::from_translation(Vector::new(0.0, 0.0, 0.1))).unwrap();
    let c = &robot.chain;
    let mut rng = SplitMix::new(19);
    let mut solved = 0;
    let n = 100;
    for _ in 0..n {
        // Inside the limits (70% of each range), away from the wrist singularity.
        let q: Vec<f64> = (0..6)
            .map(|i| {
                let (lo, hi) = (robot.lo[i], robot.hi[i]);
                let mid = 0.5 * (lo + hi);
                let x = mid + 0.7 * (hi - lo) * (rng.unit() - 0.5);
                if i == 4 && x.abs() < 0.2 {
                    0.5
                } else {
                    x
                }
            })
            .collect();
        let target = c.flange_pose(&robot.base, &q) * robot.tcp;
        let seed: Vec<f64> = q.iter().map(|x| x + 0.4 * (rng.unit() - 0.5)).collect();
        let (sol, residual) = c.ik(
            &robot.base,
            &robot.tcp,
            &target,
            &seed,
            &robot.lo,
            &robot.hi,
        );
        if residual >= 1e-9 {
            continue;
        }
        solved += 1;
        // The tracking IK (which gives up on a stall) gets as far on a target it can reach.
        let (_, tracked) = c.track(
            &robot.base,
            &robot.tcp,
            &target,
            &seed,
            &robot.lo,
            &robot.hi,
        );
        assert!(tracked < 1e-9, "tracking IK stopped at {tracked}");
        let got = c.flange_pose(&robot.base, &sol) * robot.tcp;
        let dp = (got.translation - target.translation).length();
        // Rotation error from the quaternion difference (not acos: exact near zero).
        let mut dr = target.rotation * got.rotation.inverse();
        if dr.w < 0.0 {
            dr = -dr;
        }
        let da = dr.to_scaled_axis().length();
        assert!(dp < 1e-9 && da < 1e-9, "{dp} m, {da} rad");
        for i in 0..6 {
            assert!(robot.lo[i] <= sol[i] && sol[i] <= robot.hi[i]);
        }
    }
    assert!(solved >= 95, "IK reached 1e-9 on {solved} of {n} targets");
}

#[test]
fn device_force_never_exceeds_its_maximum_in_any_run() {
    let (scene, field) = corridor();
    let view = field.view().unwrap();
    let cases = [
        (
            Style::Hurried,
            GuidanceChoice::All,
            Device::omni(),
            0.0,
            false,
        ),
        (
            Style::Careful,
            GuidanceChoice::None,
            Device::desktop(),
            0.15,
            false,
        ),
        (
            Style::Drifting,
            GuidanceChoice::Path,
            Device::premium(),
            0.1,
            true,
        ),
        (
            Style::Hurried,
            GuidanceChoice::CSpace,
            Device::omni(),
            0.2,
            false,
        ),
    ];
    for (seed, (style, g, dev, delay, wave)) in cases.into_iter().enumerate() {
        let max = dev.max_force;
        let mut cfg = SimConfig::new(style, g, dev, seed as u64 + 1);
        cfg.duration_s = 8.0;
        cfg.channel.delay_s = delay;
        cfg.channel.wave = wave;
        let r = run(&scene, &view, &cfg).unwrap();
        for row in &r.trace {
            let f = (row.total[0].powi(2) + row.total[1].powi(2) + row.total[2].powi(2)).sqrt();
            assert!(f <= max + 1e-12, "{f} N > {max} N at {} s", row.t);
            assert!(row.total.iter().all(|x| x.is_finite()));
        }
        assert!(r.summary.max_force_n <= max + 1e-12);
    }
}

#[test]
fn sim_command_writes_its_outputs_and_rejects_bad_input() {
    let dir = tempfile::tempdir().unwrap();
    let scene = scene_path("bend_corridor.toml");
    let out = Command::new(env!("CARGO_BIN_EXE_hfguide"))
        .args([
            "sim",
            scene.to_str().unwrap(),
            "--max-level",
            "5",
            "--duration",
            "3",
        ])
        .args([
            "--operator",
            "hurried",
            "--delay",
            "50",
            "--wave",
            "--json",
            "--out",
        ])
        .arg(dir.path())
        .output()
        .unwrap();
    assert!(
        out.status.success(),
        "{}",
        String::from_utf8_lossy(&out.stderr)
    );
    let v: serde_json::Value = serde_json::from_slice(&out.stdout).unwrap();
    for key in [
        "success",
        "completion_s",
        "collisions",
        "max_penetration",
        "max_force_n",
        "mean_path_deviation",
        "time_above_continuous_force_s",
        "force_limited_ticks",
    ] {
        assert!(v.get(key).is_some(), "summary lacks {key}: {v}");
    }
    for f in [
        "trace.csv",
        "summary.json",
        "trajectory.png",
        "forces.png",
        "energy.png",
    ] {
        assert!(dir.path().join(f).exists(), "{f} missing");
    }
    let head = std::fs::read_to_string(dir.path().join("trace.csv")).unwrap();
    let head = head.lines().next().unwrap();
    for col in [
        "t",
        "hip_0",
        "f_path_x",
        "f_feedback_x",
        "f_total_norm",
        "active",
        "j1_deg",
        "tool_x_m",
    ] {
        assert!(head.split(',').any(|c| c == col), "trace lacks {col}");
    }
    for (args, needle) in [
        (vec!["--operator", "sleepy"], "--operator"),
        (vec!["--guidance", "some"], "--guidance"),
        (vec!["--device", "falcon"], "--device"),
        (vec!["--delay", "-5"], "--delay"),
        (vec!["--duration", "0"], "--duration"),
        (vec!["--delay", "10", "--jitter", "20"], "--jitter"),
        (vec!["--force-limit", "0"], "--force-limit"),
        (vec!["--force-limit", "NaN"], "--force-limit"),
    ] {
        let out = Command::new(env!("CARGO_BIN_EXE_hfguide"))
            .args(["sim", scene.to_str().unwrap(), "--out"])
            .arg(dir.path())
            .args(&args)
            .output()
            .unwrap();
        let err = String::from_utf8_lossy(&out.stderr);
        assert_eq!(out.status.code(), Some(2), "{args:?}: {err}");
        assert!(err.contains(needle) && !err.contains("panicked"), "{err}");
    }
    let out = Command::new(env!("CARGO_BIN_EXE_hfguide"))
        .args([
            "sim",
            scene_path("window_4d.toml").to_str().unwrap(),
            "--out",
        ])
        .arg(dir.path())
        .output()
        .unwrap();
    assert_eq!(out.status.code(), Some(2));
}

/// At 50 ms the wave channel must not fall into a growing bounce (hundreds of joules in
/// the channel for this seed), which it does when the port budgets assume the `F_m` the
/// waves ask for rather than what the device's safety renders, or the commanded `ẋ_s`
/// rather than what the speed-limited TX-90 moves. With the budgets taken on what is
/// really rendered and moved, and the matched slave, it stays bounded and succeeds.
#[test]
fn wave_channel_stays_bounded_at_50_ms_delay() {
    let (scene, field) = corridor();
    let view = field.view().unwrap();
    let dev = Device::omni();
    let max = dev.max_force;
    let mut cfg = SimConfig::new(Style::Careful, GuidanceChoice::None, dev, 1);
    cfg.duration_s = 25.0;
    cfg.record_trace = false;
    cfg.channel.delay_s = 0.05;
    cfg.channel.wave = true;
    let s = run(&scene, &view, &cfg).unwrap().summary;
    assert!(s.channel_energy_min_j >= -1e-3, "{:?}", s);
    assert!(s.channel_energy_max_abs_j <= 0.05, "{:?}", s);
    assert!(s.max_feedback_force_n <= max, "{:?}", s);
    assert!(s.max_penetration <= 0.005, "{:?}", s);
    assert!(s.max_force_n <= max + 1e-12);
}

/// On a rigid scene the operator first brings the part to an approach pose with
/// the goal's orientation (a tilted peg pushed diagonally jams on the hole's edge once the
/// device renders the contact torque), and the approach pose stays off the plate.
#[test]
fn rigid_operator_aligns_the_part_before_the_insertion() {
    use hfguide::guidance::Mapping;
    use hfguide::sim::{Operator, OperatorParams};
    let scene = Scene::load(&scene_path("peg_in_hole.toml")).unwrap();
    let mapping = Mapping::rigid(&Device::premium());
    let rotation = [false, false, false, true, true, true];
    for style in [Style::Careful, Style::Hurried, Style::Drifting] {
        for seed in 1..=5 {
            let op = Operator::new(
                style,
                OperatorParams::for_style(style),
                &mapping,
                &rotation,
                &scene.start,
                &scene.goal,
                seed,
            );
            let plan: Vec<Vec<f64>> = op.plan().map(|v| v.to_vec()).collect();
            assert_eq!(plan.last().unwrap(), &scene.goal);
            let approach = &plan[plan.len() - 2];
            for k in 3..6 {
                assert!(
                    (approach[k] - scene.goal[k]).abs() < 0.05,
                    "{style:?} seed {seed}: approach {approach:?} is not aligned"
                );
            }
            // Backed off along the insertion axis (z): the peg's bottom is above the plate.
            assert!(approach[2] > 0.125, "{style:?} seed {seed}: {approach:?}");
        }
    }
}

/// The TX-90 fixture (`kind = "robot"`), planned as shipped.
fn fixture() -> (Scene, FieldBuf) {
    let scene = Scene::load(&scene_path("tx90_fixture.toml")).unwrap();
    let field = plan_field(&scene, scene.planner.clone()).unwrap();
    (scene, field)
}

#[test]
fn robot_scenes_run_in_joint_space_with_the_tool_commanded() {
    let (scene, field) = fixture();
    let view = field.view().unwrap();
    let hfguide::scene::Space::Robot(space) = &scene.space else {
        panic!("a robot scene");
    };
    let start_distance = scene
        .start
        .iter()
        .zip(&scene.goal)
        .map(|(a, b)| (a - b) * (a - b))
        .sum::<f64>()
        .sqrt();
    let mut summaries = Vec::new();
    for (guidance, seed) in [
        (GuidanceChoice::All, 3),
        (GuidanceChoice::None, 3),
        (GuidanceChoice::All, 3),
    ] {
        let mut cfg = SimConfig::new(Style::Careful, guidance, Device::omni(), seed);
        cfg.duration_s = 8.0;
        let r = run(&scene, &view, &cfg).unwrap();
        let s = &r.summary;
        assert_eq!(s.kind, "robot");
        assert!(s.max_force_n <= s.device_max_force_n + 1e-12);
        assert_eq!(
            s.ik_failures, 0,
            "the TX-90 follows the commanded tool pose"
        );
        let dev = s.mean_joint_path_deviation_deg.unwrap();
        assert!(dev.is_finite() && dev >= 0.0);
        assert!(s.max_joint_path_deviation_deg.unwrap() >= dev);
        // The slave's C-space point is its joints' unit coordinates (the field's space).
        for row in r.trace.iter().step_by(500) {
            for k in 0..6 {
                let (lo, hi) = (space.axes.lo[k], space.axes.hi[k]);
                let u = (row.joints[k] - lo) / (hi - lo);
                assert!((u - row.slave[k]).abs() < 1e-12, "{u} vs {}", row.slave[k]);
                assert!((-1e-12..=1.0 + 1e-12).contains(&row.slave[k]));
            }
        }
        // The operator heads for the goal tool pose: the joints approach the goal's.
        assert!(
            s.final_goal_distance < start_distance,
            "{guidance:?}: {} -> {}",
            start_distance,
            s.final_goal_distance
        );
        if guidance == GuidanceChoice::All {
            assert!(r.trace.iter().any(|row| row.active != 0), "guidance acts");
        } else {
            assert!(r.trace.iter().all(|row| row.active == 0));
        }
        summaries.push(serde_json::to_string(&r.summary).unwrap());
    }
    assert_eq!(summaries[0], summaries[2], "deterministic under a seed");
    assert_ne!(summaries[0], summaries[1]);
}

/// On a device without torque (the Omni) a rigid part's rotation axes are unrendered: the
/// operator turns the part by hand while guidance leads the translation. The careful
/// operator completes the guided peg-in-hole task.
#[test]
fn a_3dof_device_guides_the_careful_operator_through_the_peg_in_hole_task() {
    let scene = Scene::load(&scene_path("peg_in_hole.toml")).unwrap();
    let field = plan_field(&scene, scene.planner.clone()).unwrap();
    let view = field.view().unwrap();
    for seed in 1..=3 {
        let cfg = SimConfig::new(Style::Careful, GuidanceChoice::All, Device::omni(), seed);
        let r = run(&scene, &view, &cfg).unwrap();
        let s = &r.summary;
        assert!(
            s.success,
            "seed {seed}: not completed in {} s, goal distance {}",
            cfg.duration_s, s.final_goal_distance
        );
    }
}

/// The deepest a rigid part may go into its 20 kN/m environment under the default force
/// limit.
const MAX_DEPTH: f64 = FORCE_LIMIT_N / 20e3 + 1e-9;

/// The rod of `bend_corridor_3d` must turn up while it moves through the duct's corner.
/// On the Premium (torque rendered) guidance gets the careful operator through, faster
/// than unguided: in contact with the duct's ceiling the channel's pull up slides the rod
/// along it rather than pressing it in. Neither run goes deeper than the slave's force
/// limit allows.
#[test]
fn guidance_takes_the_careful_operator_through_the_3d_bend_corridor_faster() {
    let scene = Scene::load(&scene_path("bend_corridor_3d.toml")).unwrap();
    let field = plan_field(&scene, scene.planner.clone()).unwrap();
    let view = field.view().unwrap();
    let completion = |guidance| {
        let mut cfg = SimConfig::new(Style::Careful, guidance, Device::premium(), 1);
        cfg.record_trace = false;
        let s = run(&scene, &view, &cfg).unwrap().summary;
        assert!(
            s.max_penetration <= MAX_DEPTH,
            "{guidance:?}: {} m deep",
            s.max_penetration
        );
        assert!(
            s.success,
            "{guidance:?}: not through (goal distance {})",
            s.final_goal_distance
        );
        s.completion_s.unwrap()
    };
    let (guided, unguided) = (
        completion(GuidanceChoice::All),
        completion(GuidanceChoice::None),
    );
    assert!(
        guided < unguided,
        "guided {guided} s, unguided {unguided} s"
    );
}

/// The Omni cannot turn the rod (no torque) and its saturated feedback lets the operator
/// push on: with no force limit the slave follows into the duct's 10 mm floor, past half of
/// it parry's contact normal points out of the far side, and the rod passes through and
/// out of the position box. Limited, no contact goes deeper than the limit allows and the
/// part stays inside the box on every tick.
#[test]
fn the_force_limit_keeps_a_pushed_part_out_of_a_thin_wall() {
    let scene = Scene::load(&scene_path("bend_corridor_3d.toml")).unwrap();
    let field = plan_field(&scene, scene.planner.clone()).unwrap();
    let view = field.view().unwrap();
    let mut cfg = SimConfig::new(Style::Drifting, GuidanceChoice::All, Device::omni(), 2);
    cfg.duration_s = 19.0;
    let outside = |r: &TraceRow| r.slave[..6].iter().any(|u| !(-1e-3..=1.001).contains(u));
    let limited = run(&scene, &view, &cfg).unwrap();
    assert!(limited.summary.max_penetration <= MAX_DEPTH);
    assert!(limited.summary.force_limited_ticks > 0);
    assert!(
        !limited.trace.iter().any(outside),
        "limited: the slave left the position box"
    );
    cfg.force_limit_n = f64::INFINITY;
    let unlimited = run(&scene, &view, &cfg).unwrap();
    assert!(unlimited.summary.max_penetration > 10.0 * MAX_DEPTH);
    let out = unlimited.trace.iter().find(|r| outside(r));
    assert!(out.is_some(), "unlimited: the slave stayed in the box");
}
