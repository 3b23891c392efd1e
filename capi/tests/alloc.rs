//! The C API's tick calls allocate nothing: `hfg_cspace_force`, `hfg_device_force` and
//! `hfg_update` (with and without a new generation), counted with a counting global
//! allocator on the calling thread (the client's reader thread allocates when it checks a
//! new sample; that is off the tick path and not counted). On a joint-space scene
//! `hfg_device_force` runs the master's inverse kinematics and the links' contact torques:
//! counted too.

mod common;
mod stylus;

use std::alloc::{GlobalAlloc, Layout, System};
use std::cell::Cell;
use std::time::{Duration, Instant};

use common::{root, unique, Client, TestPublisher};
use hfguide::ipc::Names;
use hfguide_capi as c;

struct Counting;

thread_local! {
    static COUNTING: Cell<bool> = const { Cell::new(false) };
    /// This thread's count: the tests run side by side, each counting its own thread.
    static ALLOCATIONS: Cell<usize> = const { Cell::new(0) };
}

fn count_one() {
    let _ = ALLOCATIONS.try_with(|n| n.set(n.get() + 1));
}

unsafe impl GlobalAlloc for Counting {
    unsafe fn alloc(&self, layout: Layout) -> *mut u8 {
        if COUNTING.try_with(|c| c.get()).unwrap_or(false) {
            count_one();
        }
        unsafe { System.alloc(layout) }
    }
    unsafe fn dealloc(&self, ptr: *mut u8, layout: Layout) {
        unsafe { System.dealloc(ptr, layout) }
    }
    unsafe fn realloc(&self, ptr: *mut u8, layout: Layout, new_size: usize) -> *mut u8 {
        if COUNTING.try_with(|c| c.get()).unwrap_or(false) {
            count_one();
        }
        unsafe { System.realloc(ptr, layout, new_size) }
    }
}

#[global_allocator]
static GLOBAL: Counting = Counting;

fn counted<T>(f: impl FnOnce() -> T) -> (T, usize) {
    let before = ALLOCATIONS.with(Cell::get);
    COUNTING.with(|c| c.set(true));
    let v = f();
    COUNTING.with(|c| c.set(false));
    (v, ALLOCATIONS.with(Cell::get) - before)
}

#[test]
fn tick_calls_allocate_nothing() {
    let name = unique("alloc");
    let names = Names::new(&name).unwrap();
    let field = common::plan_field(&root().join("scenes/bend_corridor.toml"));
    let mut publisher = TestPublisher::new(&names);
    let client = Client::open(&name, None, "premium").unwrap();
    client.set_fade(0.1);
    // The loop below sends no heartbeats (they allocate on this thread): a loaded machine
    // must not take it for a dead planner.
    client.set_timeout(60.0);
    publisher.publish(&field, 1, 0);
    common::until(Duration::from_secs(10), "generation 1", || {
        publisher.beat();
        (client.update() == 1).then_some(())
    });
    // Liveness counts only heartbeats the client's reader sees after it took the field.
    common::until(Duration::from_secs(10), "live guidance", || {
        publisher.beat();
        client.update();
        let (rc, _, _) = client.device(&[0.0, -0.01, 0.0], None, &[0.01, 0.0, 0.0], None);
        (rc == c::HFG_OK).then_some(())
    });
    // The counting allocator works on this thread.
    let (_, n) = counted(|| std::hint::black_box(vec![1u8; 10]));
    assert_eq!(n, 1);

    let mut active = 0;
    let (_, n) = counted(|| {
        for i in 0..5000 {
            let s = i as f64 / 5000.0;
            client.update();
            let (rc, _, _) = client.device(&[0.02 * s, -0.01, 0.0], None, &[0.01, 0.0, 0.0], None);
            active += (rc == c::HFG_OK) as usize;
            let mut out = [0.0; 2];
            assert!(client.cspace(&[s, 1.0 - s], &[0.1, 0.0], &mut out) >= 0);
        }
    });
    assert_eq!(n, 0, "the tick calls allocated {n} times");
    assert!(active > 1000, "{active}");

    // A new generation is swapped in without an allocation on this thread either.
    publisher.publish(&field, 2, 0);
    let t = Instant::now();
    let mut taken = false;
    while !taken && t.elapsed() < Duration::from_secs(10) {
        let (g, n) = counted(|| client.update());
        assert_eq!(n, 0, "hfg_update allocated {n} times");
        taken = g == 2;
        publisher.beat();
        std::thread::sleep(Duration::from_millis(1));
    }
    assert!(taken, "generation 2 was not taken");
    let (_, n) = counted(|| client.device(&[0.0; 3], None, &[0.0; 3], None));
    assert_eq!(n, 0);
}

/// A client of `scene_path` with `device`, following a synthetic 6-d field of the scene's
/// start and goal at generation 1 (what a test then counts is the tick's work, not the
/// plan), its fade instant and its planner timeout long (the counting loops send no
/// heartbeats: they allocate on the counting thread).
fn follow_synthetic(
    scene_path: &std::path::Path,
    device: &str,
    tag: &str,
) -> (hfguide::scene::Scene, TestPublisher, Client) {
    let scene = hfguide::scene::Scene::load(scene_path).unwrap();
    let field = common::synthetic_field_of(&scene);
    let hash = hfguide::ipc::scene_hash(scene_path).unwrap();
    let name = unique(tag);
    let mut publisher = TestPublisher::new(&Names::new(&name).unwrap());
    let client = Client::open(&name, Some(scene_path), device).unwrap();
    client.set_fade(0.0);
    client.set_timeout(60.0);
    publisher.publish(&field, 1, hash);
    common::until(Duration::from_secs(10), "generation 1", || {
        publisher.beat();
        (client.update() == 1).then_some(())
    });
    (scene, publisher, client)
}

#[test]
fn device_force_on_a_robot_scene_allocates_nothing() {
    let scene_path = root().join("scenes/tx90_fixture.toml");
    for (i, device) in ["omni", "premium"].into_iter().enumerate() {
        let (scene, _publisher, client) =
            follow_synthetic(&scene_path, device, &format!("alloc-robot-{i}"));
        let preset = hfguide::guidance::Device::by_name(device).unwrap();
        let mapping = hfguide::sim::mapping::for_scene(&scene, &preset).unwrap();
        // Around the start, and wider (links in the table, IK at the joint limits).
        let mut states = stylus::robot_states(&mapping, &scene.start, 0.1, 1500, 5);
        states.extend(stylus::robot_states(&mapping, &[0.5; 6], 0.5, 1500, 6));
        let torque = device == "premium";
        let mut active = 0;
        let (_, n) = counted(|| {
            for (pos, rot, vel, angvel) in &states {
                client.update();
                let (rc, f, t) =
                    client.device(pos, torque.then_some(rot), vel, torque.then_some(angvel));
                assert!(f.iter().chain(&t).all(|x| x.is_finite()));
                active += (rc == c::HFG_OK && f.iter().any(|&x| x != 0.0)) as usize;
            }
        });
        assert_eq!(
            n, 0,
            "{device}: hfg_device_force allocated {n} times on the TX-90"
        );
        assert!(active > 1000, "{device}: {active} ticks with a force");
    }
}

/// Device states that command the HIP to `n` random configurations of a rigid scene's
/// C-space (the whole position box and angle ranges): (HIP, device state).
fn rigid_states(
    mapping: &hfguide::guidance::Mapping,
    n: usize,
    seed: u64,
) -> Vec<(Vec<f64>, stylus::State)> {
    use hfguide::guidance::AxisRole;
    let d = mapping.dimension();
    let mut rng = hfguide::rng::SplitMix(seed);
    (0..n)
        .map(|_| {
            let u: Vec<f64> = (0..d).map(|_| rng.unit()).collect();
            let (mut pos, mut rpy) = ([0.0; 3], [0.0; 3]);
            for k in 0..d {
                let v = mapping.offset[k] + (u[k] - 0.5) * mapping.scale[k];
                match mapping.roles[k] {
                    AxisRole::Translation(a) => pos[a as usize % 3] = v,
                    AxisRole::Rotation(r) => rpy[r as usize % 3] = v,
                    AxisRole::Unrendered => {}
                }
            }
            let rot = stylus::rotation(rpy[0], rpy[1], rpy[2]);
            (u, (pos, rot, [0.01, 0.0, 0.0], [0.0, 0.1, 0.0]))
        })
        .collect()
}

/// With `scene`, a rigid scene's ticks run its contact model for the reaction force
/// (penetration queries of the part against the obstacles): allocation-free too, on
/// configurations in and out of collision.
#[test]
fn device_force_on_a_rigid_scene_with_its_contact_model_allocates_nothing() {
    let scene_path = root().join("scenes/peg_in_hole.toml");
    let (scene, _publisher, client) = follow_synthetic(&scene_path, "premium", "alloc-rigid");
    let preset = hfguide::guidance::Device::by_name("premium").unwrap();
    let mapping = hfguide::sim::mapping::for_scene(&scene, &preset).unwrap();
    let states = rigid_states(&mapping, 3000, 7);
    let colliding = states
        .iter()
        .filter(|(u, _)| !scene.checker().is_free(u))
        .count();
    assert!(
        colliding > 100,
        "{colliding} of the states collide: the contacts are exercised"
    );
    let mut active = 0;
    let (_, n) = counted(|| {
        for (_, (pos, rot, vel, angvel)) in &states {
            client.update();
            let (rc, f, t) = client.device(pos, Some(rot), vel, Some(angvel));
            assert!(f.iter().chain(&t).all(|x| x.is_finite()));
            active += (rc == c::HFG_OK) as usize;
        }
    });
    assert_eq!(n, 0, "hfg_device_force allocated {n} times on peg_in_hole");
    assert!(active > 1000, "{active} ticks with guidance");
}
