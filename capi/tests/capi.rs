//! The C API against real `hfguide serve` processes and an in-process publisher of
//! malformed fields: its forces equal the Rust guidance's, it follows replans, fades on
//! planner loss and back, refuses bad fields and bad arguments.

mod common;
mod stylus;

use std::path::Path;
use std::time::{Duration, Instant};

use common::{root, unique, until, Children, Client, FieldReader, TestPublisher};
use hfguide::guidance::{AxisRole, Device, Forces, Guide, Hip};
use hfguide::ipc::servo::{device_hip, field_mapping};
use hfguide::ipc::{self, Names};
use hfguide_capi as c;

/// A small deterministic generator of test states.
struct Lcg(u64);

impl Lcg {
    fn next(&mut self) -> f64 {
        self.0 = self
            .0
            .wrapping_mul(6364136223846793005)
            .wrapping_add(1442695040888963407);
        (self.0 >> 11) as f64 / (1u64 << 53) as f64
    }
}

/// Angular velocity (fixed axes) of roll, pitch, yaw rates at `rpy`.
fn omega(rpy: &[f64; 3], rates: &[f64; 3]) -> [f64; 3] {
    let (sp, cp) = rpy[1].sin_cos();
    let (sy, cy) = rpy[2].sin_cos();
    [
        cy * cp * rates[0] - sy * rates[1],
        sy * cp * rates[0] + cy * rates[1],
        -sp * rates[0] + rates[2],
    ]
}

fn close(a: &[f64], b: &[f64]) -> bool {
    a.iter()
        .zip(b)
        .all(|(x, y)| (x - y).abs() <= 1e-9 * (1.0 + y.abs()))
}

/// Serves `scene`, follows it through the C API with `device`, and compares every force of
/// a random walk of device states and C-space configurations with the Rust guidance on the
/// same field.
fn forces_match(scene: &str, device: &str) {
    let name = unique(&format!("eq-{}", device));
    let name = format!(
        "{name}-{}",
        Path::new(scene).file_stem().unwrap().to_string_lossy()
    );
    let names = Names::new(&name).unwrap();
    let mut kids = Children::new();
    kids.serve("serve", scene, &name, &[]);
    let reader = FieldReader::new(&names);
    let client = Client::open(&name, Some(&root().join(scene)), device).unwrap();
    assert_eq!(client.set_fade(0.0), c::HFG_OK);
    client.wait_for(1, Duration::from_secs(120));
    let sample = reader.generation(1);
    let view = ipc::view(&sample).unwrap();
    let d = view.dimension();
    assert_eq!(client.dimension(), d);

    let dev = Device::by_name(device).unwrap();
    let scene_file = hfguide::scene::Scene::load(&root().join(scene)).unwrap();
    // The scene's one mapping, as guide and sim use it.
    let mapping = hfguide::sim::mapping::for_scene(&scene_file, &dev).unwrap();
    let guide = Guide::new(dev, mapping);
    let contacts = hfguide::cli::penetration(&scene_file);
    let mut device_state = guide.state();
    let mut cspace_state = guide.state();
    let m = &guide.mapping;
    let mut rng = Lcg(0x5eed ^ d as u64);
    let mut active = 0;
    let mut last_hip = Hip::at(view.start());
    for step in 0..400 {
        // A device state inside the workspace: position, orientation and their rates.
        let pos: [f64; 3] = std::array::from_fn(|_| 0.06 * (rng.next() - 0.5));
        let vel: [f64; 3] = std::array::from_fn(|_| 0.05 * (rng.next() - 0.5));
        let rpy: [f64; 3] = std::array::from_fn(|_| 2.0 * (rng.next() - 0.5));
        let rates: [f64; 3] = std::array::from_fn(|_| rng.next() - 0.5);
        let (rot, angvel) = (
            stylus::rotation(rpy[0], rpy[1], rpy[2]),
            omega(&rpy, &rates),
        );
        // The HIP per axis role; axes the device does not drive stay at the start.
        let mut hip = Hip::at(view.start());
        for k in 0..d {
            let (value, rate) = match m.roles[k] {
                AxisRole::Translation(a) => (pos[a as usize], vel[a as usize]),
                AxisRole::Rotation(r) => (rpy[r as usize], rates[r as usize]),
                AxisRole::Unrendered => continue,
            };
            hip.position[k] = 0.5 + (value - m.offset[k]) / m.scale[k];
            hip.velocity[k] = rate / m.scale[k];
        }
        let (rot, angvel) = (Some(rot), Some(angvel));
        // The HIP the C API computes from the device state agrees with the one built here
        // from the roles; the guidance is compared at the C API's, bit for bit the same
        // input (the reaction of a face-to-face contact is not continuous in the last
        // bits of the pose: which point of the face parry reports may change).
        let served = device_hip(
            m,
            view.start(),
            &last_hip,
            &pos,
            &vel,
            rot.as_ref(),
            angvel.as_ref(),
        );
        last_hip = served;
        assert!(
            close(&served.position[..d], &hip.position[..d])
                && close(&served.velocity[..d], &hip.velocity[..d]),
            "step {step}: device_hip {:?} vs {:?}",
            &served.position[..d],
            &hip.position[..d]
        );
        let mut want = Forces::default();
        guide.query(
            &view,
            &mut device_state,
            &served,
            contacts.as_deref(),
            &mut want,
        );
        let (rc, f, t) = client.device(&pos, rot.as_ref(), &vel, angvel.as_ref());
        assert!(rc == c::HFG_OK || rc == c::HFG_IDLE, "step {step}: {rc}");
        assert!(
            close(&f, &want.wrench[..3]) && close(&t, &want.wrench[3..]),
            "step {step} at {:?}: C {f:?} {t:?}, Rust {:?}",
            &hip.position[..d],
            want.wrench
        );
        active += (want.wrench.iter().any(|x| *x != 0.0)) as usize;

        // A C-space configuration.
        let q: Vec<f64> = (0..d).map(|_| rng.next()).collect();
        let dq: Vec<f64> = (0..d).map(|_| 0.1 * (rng.next() - 0.5)).collect();
        let mut hq = Hip::at(&q);
        hq.velocity[..d].copy_from_slice(&dq);
        let mut want = Forces::default();
        guide.query(
            &view,
            &mut cspace_state,
            &hq,
            contacts.as_deref(),
            &mut want,
        );
        let mut out = vec![f64::NAN; d];
        let rc = client.cspace(&q, &dq, &mut out);
        assert!(rc == c::HFG_OK || rc == c::HFG_IDLE, "step {step}: {rc}");
        assert!(
            close(&out, &want.sum[..d]),
            "step {step} at {q:?}: C {out:?}, Rust {:?}",
            &want.sum[..d]
        );
    }
    assert!(
        active > 100,
        "only {active} of 400 device states had guidance"
    );
}

fn dev_of(name: &str) -> Device {
    Device::by_name(name).unwrap()
}

#[test]
fn forces_equal_the_rust_guidance_on_a_2d_field() {
    forces_match("scenes/bend_corridor.toml", "omni");
}

#[test]
fn forces_equal_the_rust_guidance_on_a_3d_field() {
    forces_match("scenes/two_windows_3d.toml", "desktop");
}

#[test]
fn forces_equal_the_rust_guidance_on_6d_point_and_rigid_fields() {
    forces_match("scenes/bench/window_6d_6k.toml", "premium");
    forces_match("scenes/bend_corridor_3d.toml", "premium");
}

#[test]
fn a_replans_generation_is_taken_at_the_next_update_after_it_is_validated() {
    let name = unique("replan");
    let names = Names::new(&name).unwrap();
    let scene = "scenes/bend_corridor.toml";
    let mut kids = Children::new();
    kids.serve("serve", scene, &name, &[]);
    let reader = FieldReader::new(&names);
    let client = Client::open(&name, None, "omni").unwrap();
    client.set_fade(0.0);
    client.wait_for(1, Duration::from_secs(60));
    common::run_ok(&["replan", "--name", &name, "--goal", "0.5,0.5", "--json"]);
    let sample = reader.generation(2);
    until(Duration::from_secs(10), "generation 2", || {
        (client.update() == 2).then_some(())
    });
    // The new field is the one rendered: a C-space query equals the probe of generation 2.
    let view = ipc::view(&sample).unwrap();
    let meta = *sample.user_header();
    let guide = Guide::new(dev_of("omni"), field_mapping(&dev_of("omni"), &meta, 2));
    let q = [0.3, 0.2];
    let want = guide.probe(&view, &q, None);
    let mut out = [0.0; 2];
    assert_eq!(client.cspace(&q, &[0.0, 0.0], &mut out), c::HFG_OK);
    assert!(
        close(&out, &want.sum[..2]),
        "{out:?} vs {:?}",
        &want.sum[..2]
    );
    assert_eq!(view.goal(), &[0.5, 0.5]);
}

#[test]
fn killing_serve_fades_guidance_out_and_a_new_serve_fades_it_back_in() {
    let name = unique("kill");
    let scene = "scenes/bend_corridor.toml";
    let mut kids = Children::new();
    let serve = kids.serve("serve", scene, &name, &[]);
    let client = Client::open(&name, None, "omni").unwrap();
    assert_eq!(client.set_timeout(0.3), c::HFG_OK);
    assert_eq!(client.set_fade(0.2), c::HFG_OK);
    client.wait_for(1, Duration::from_secs(60));
    let pos = [0.01, -0.01, 0.0];
    let v = [0.0; 3];
    kids.kill(serve);
    let killed = Instant::now();
    let mut last_gain = 1.0;
    let mut first_drop = None;
    until(Duration::from_secs(10), "the fade to zero", || {
        client.update();
        let (rc, f, _) = client.device(&pos, None, &v, None);
        let g = client.gain();
        assert!(
            g <= last_gain + 1e-12,
            "the gain rose from {last_gain} to {g} while fading"
        );
        if g < 1.0 && first_drop.is_none() {
            first_drop = Some(killed.elapsed());
        }
        last_gain = g;
        std::thread::sleep(Duration::from_millis(1));
        (g == 0.0).then(|| {
            assert_eq!(rc, c::HFG_IDLE);
            assert_eq!(f, [0.0; 3]);
        })
    });
    // Guidance stayed full while the last heartbeat was younger than the timeout (0.3 s):
    // the kill comes at most one heartbeat period (50 ms) and the serve loop's scheduling
    // delay on a loaded machine after the last heartbeat, so allow 100 ms for both.
    assert!(
        first_drop.unwrap() >= Duration::from_millis(200),
        "{first_drop:?}"
    );
    // The last field stays in use.
    assert_eq!(client.update(), 1);
    kids.serve("serve2", scene, &name, &[]);
    let mut seen_between = false;
    until(
        Duration::from_secs(60),
        "full guidance from the new planner",
        || {
            client.update();
            let (rc, _, _) = client.device(&pos, None, &v, None);
            let g = client.gain();
            seen_between |= g > 0.0 && g < 1.0;
            std::thread::sleep(Duration::from_millis(1));
            (g == 1.0 && rc == c::HFG_OK).then_some(())
        },
    );
    assert!(seen_between, "the gain jumped back instead of fading in");
}

#[test]
fn a_planner_of_another_scene_under_the_same_name_does_not_revive_the_dead_ones_field() {
    let name = unique("other");
    let scene = root().join("scenes/bend_corridor.toml");
    let mut kids = Children::new();
    let serve = kids.serve("serve", "scenes/bend_corridor.toml", &name, &[]);
    let client = Client::open(&name, Some(&scene), "omni").unwrap();
    assert_eq!(client.set_timeout(0.3), c::HFG_OK);
    assert_eq!(client.set_fade(0.1), c::HFG_OK);
    client.wait_for(1, Duration::from_secs(60));
    let pos = [0.01, -0.01, 0.0];
    let v = [0.0; 3];
    kids.kill(serve);
    until(Duration::from_secs(10), "the fade to zero", || {
        client.update();
        client.device(&pos, None, &v, None);
        std::thread::sleep(Duration::from_millis(1));
        (client.gain() == 0.0).then_some(())
    });
    // A live planner under the name, of another scene: its heartbeats say nothing about
    // the dead planner's field, and its own fields are refused.
    kids.serve("serve2", "scenes/zigzag_2d.toml", &name, &[]);
    until(
        Duration::from_secs(60),
        "the other scene's field refused",
        || {
            client.update();
            (client.refused().0 > 0).then_some(())
        },
    );
    let watch = Instant::now();
    while watch.elapsed() < Duration::from_secs(1) {
        client.update();
        let (rc, f, _) = client.device(&pos, None, &v, None);
        assert_eq!(
            client.gain(),
            0.0,
            "guidance came back on the dead planner's field"
        );
        assert_eq!((rc, f), (c::HFG_IDLE, [0.0; 3]));
        std::thread::sleep(Duration::from_millis(2));
    }
    assert_eq!(
        client.update(),
        1,
        "the dead planner's field stays in use, faded out"
    );
}

/// Flips `n` bytes of `bytes[lo..hi]`.
fn flip(bytes: &mut [u8], lo: usize, hi: usize, n: usize, rng: &mut Lcg) {
    for _ in 0..n {
        let i = lo + ((rng.next() * (hi - lo) as f64) as usize).min(hi - lo - 1);
        bytes[i] ^= 1 + (rng.next() * 255.0) as u8;
    }
}

#[test]
fn corrupted_and_foreign_fields_are_refused_with_a_message() {
    let name = unique("refuse");
    let names = Names::new(&name).unwrap();
    let scene = root().join("scenes/bend_corridor.toml");
    let hash = ipc::scene_hash(&scene).unwrap();
    let field = common::plan_field(&scene);
    let mut publisher = TestPublisher::new(&names);
    let client = Client::open(&name, Some(&scene), "omni").unwrap();
    client.set_fade(0.0);
    let keep_beating = |p: &mut TestPublisher, c: &Client, n: u64| {
        until(Duration::from_secs(10), &format!("refusal {n}"), || {
            p.beat();
            c.update();
            (c.refused().0 >= n).then(|| c.refused().1)
        })
    };
    publisher.publish(&field, 1, hash);
    until(Duration::from_secs(10), "generation 1", || {
        publisher.beat();
        (client.update() == 1).then_some(())
    });
    let good = field.as_bytes().to_vec();
    let mut rng = Lcg(7);

    // A byte flipped in a section after the checksum was taken.
    let mut bad = good.clone();
    let len = bad.len();
    flip(&mut bad, 300, len, 1, &mut rng);
    let meta = publisher.meta(&field, 2, hash);
    let mut m = meta;
    m.checksum = ipc::block_checksum(&good);
    m.field_bytes = bad.len() as u64;
    publisher.publish_raw(&bad, &m);
    let why = keep_beating(&mut publisher, &client, 1);
    assert!(
        why.contains("generation 2") && why.contains("checksum"),
        "{why}"
    );

    // Another scene's field.
    publisher.publish(&field, 3, hash ^ 1);
    let why = keep_beating(&mut publisher, &client, 2);
    assert!(why.contains("another scene"), "{why}");

    // Inconsistent contents with a matching checksum: two cells out of Morton order.
    let view = field.view().unwrap();
    let s = view.header().sections[hfguide::field::section::CORNERS];
    let (o, dbytes) = (s.offset as usize, 2 * 4);
    let mut bad = good.clone();
    let (a, b) = (o + dbytes, o + 2 * dbytes);
    let tmp: Vec<u8> = bad[a..a + dbytes].to_vec();
    bad.copy_within(b..b + dbytes, a);
    bad[b..b + dbytes].copy_from_slice(&tmp);
    let mut m = publisher.meta(&field, 4, hash);
    m.checksum = ipc::block_checksum(&bad);
    m.field_bytes = bad.len() as u64;
    publisher.publish_raw(&bad, &m);
    let why = keep_beating(&mut publisher, &client, 3);
    assert!(why.contains("invalid field"), "{why}");

    // Truncated: the header announces more than the sample holds.
    let mut m = publisher.meta(&field, 5, hash);
    m.checksum = ipc::block_checksum(&good);
    m.field_bytes = good.len() as u64;
    publisher.publish_raw(&good[..good.len() / 2], &m);
    let why = keep_beating(&mut publisher, &client, 4);
    assert!(why.contains("truncated"), "{why}");

    // Through all of it the first generation stayed in use, and a good one is taken.
    assert_eq!(client.update(), 1);
    publisher.publish(&field, 6, hash);
    until(Duration::from_secs(10), "generation 6", || {
        publisher.beat();
        (client.update() == 6).then_some(())
    });
    assert_eq!(client.refused().0, 4);
}

#[test]
fn bad_arguments_give_negative_codes() {
    use std::ptr::{null, null_mut};
    // hfg_open refusals carry a message.
    let e = Client::open("bad name!", None, "omni").err().unwrap();
    assert!(e.contains("name"), "{e}");
    let e = Client::open("ok", None, "phantom").err().unwrap();
    assert!(e.contains("phantom") && e.contains("omni"), "{e}");
    let e = Client::open("ok", Some(Path::new("/nonexistent.toml")), "omni")
        .err()
        .unwrap();
    assert!(e.contains("nonexistent"), "{e}");
    // SAFETY: every call below is given NULL or valid pointers.
    unsafe {
        let mut err = [0i8; 4];
        assert!(c::hfg_open(null(), null(), null(), err.as_mut_ptr(), err.len()).is_null());
        assert_eq!(err[3], 0, "err is NUL-terminated");
        // A message cut short stays UTF-8: "device \"é\" is not ..." cut inside the é.
        let dev = std::ffi::CString::new("é").unwrap();
        let name = std::ffi::CString::new("ok").unwrap();
        let mut err = [0 as std::os::raw::c_char; 10];
        assert!(c::hfg_open(name.as_ptr(), null(), dev.as_ptr(), err.as_mut_ptr(), 10).is_null());
        let cut = std::ffi::CStr::from_ptr(err.as_ptr());
        assert_eq!(cut.to_str(), Ok("device \""), "{cut:?}");
        assert!(c::hfg_open(null(), null(), null(), null_mut(), 0).is_null());
        let (q, mut out) = ([0.5; 2], [0.0; 2]);
        assert_eq!(c::hfg_update(null_mut()), 0);
        assert_eq!(c::hfg_dimension(null()), 0);
        assert_eq!(
            c::hfg_cspace_force(null_mut(), q.as_ptr(), q.as_ptr(), 2, out.as_mut_ptr()),
            c::HFG_ENULL
        );
        // Not a client: a buffer of the right alignment with other contents.
        let mut fake = vec![0u64; 4096];
        let fake = fake.as_mut_ptr() as *mut c::hfg_client;
        assert_eq!(
            c::hfg_cspace_force(fake, q.as_ptr(), q.as_ptr(), 2, out.as_mut_ptr()),
            c::HFG_ECLIENT
        );
        assert_eq!(c::hfg_set_fade(fake, 1.0), c::HFG_ECLIENT);
        c::hfg_close(fake); // ignored
        c::hfg_close(null_mut());
        assert!(!c::hfg_version().is_null());
    }
}

#[test]
fn bad_arguments_on_a_live_client_give_negative_codes() {
    use std::ptr::{null, null_mut};
    let name = unique("args");
    let names = Names::new(&name).unwrap();
    let field = common::plan_field(&root().join("scenes/bend_corridor.toml"));
    let mut publisher = TestPublisher::new(&names);
    let client = Client::open(&name, None, "omni").unwrap();
    // No field yet: nothing to render, not an error; but bad input is bad already.
    let mut out = [1.0; 2];
    assert_eq!(
        client.cspace(&[0.5, 0.5], &[0.0, 0.0], &mut out),
        c::HFG_IDLE
    );
    assert_eq!(out, [0.0; 2]);
    assert_eq!(
        client.cspace(&[f64::NAN, 0.5], &[0.0, 0.0], &mut out),
        c::HFG_ENONFINITE
    );
    let (wide, mut out9) = ([0.5; 9], [1.0; 9]);
    assert_eq!(
        client.cspace(&wide, &[0.0; 9], &mut out9),
        c::HFG_EDIM,
        "no field has 9 dimensions"
    );
    publisher.publish(&field, 1, 0);
    until(Duration::from_secs(10), "generation 1", || {
        publisher.beat();
        (client.update() == 1).then_some(())
    });
    let p = client.0;
    // SAFETY: valid pointers except where NULL or misaligned on purpose (never read then).
    unsafe {
        let (q, dq, mut out) = ([0.5f64; 3], [0.0f64; 3], [0.0f64; 3]);
        assert_eq!(
            c::hfg_cspace_force(p, q.as_ptr(), dq.as_ptr(), 3, out.as_mut_ptr()),
            c::HFG_EDIM
        );
        assert_eq!(
            c::hfg_cspace_force(p, null(), dq.as_ptr(), 2, out.as_mut_ptr()),
            c::HFG_ENULL
        );
        assert_eq!(
            c::hfg_cspace_force(p, q.as_ptr(), dq.as_ptr(), 2, null_mut()),
            c::HFG_ENULL
        );
        let nan = [f64::NAN, 0.5];
        assert_eq!(
            c::hfg_cspace_force(p, nan.as_ptr(), dq.as_ptr(), 2, out.as_mut_ptr()),
            c::HFG_ENONFINITE
        );
        let inf = [0.5, f64::INFINITY];
        assert_eq!(
            c::hfg_cspace_force(p, q.as_ptr(), inf.as_ptr(), 2, out.as_mut_ptr()),
            c::HFG_ENONFINITE
        );
        let bytes = [0u8; 64];
        let odd = bytes.as_ptr().add(1) as *const f64;
        assert_eq!(
            c::hfg_cspace_force(p, odd, dq.as_ptr(), 2, out.as_mut_ptr()),
            c::HFG_EALIGN
        );
        let (mut f, mut t) = ([0.0; 3], [0.0; 3]);
        assert_eq!(
            c::hfg_device_force(
                p,
                null(),
                null(),
                dq.as_ptr(),
                null(),
                f.as_mut_ptr(),
                t.as_mut_ptr()
            ),
            c::HFG_ENULL
        );
        assert_eq!(
            c::hfg_device_force(
                p,
                q.as_ptr(),
                null(),
                dq.as_ptr(),
                null(),
                f.as_mut_ptr(),
                null_mut()
            ),
            c::HFG_ENULL
        );
        let nanpos = [f64::NAN, 0.0, 0.0];
        assert_eq!(
            c::hfg_device_force(
                p,
                nanpos.as_ptr(),
                null(),
                dq.as_ptr(),
                null(),
                f.as_mut_ptr(),
                t.as_mut_ptr()
            ),
            c::HFG_ENONFINITE
        );
        let rot = [f64::NAN; 9];
        assert_eq!(
            c::hfg_device_force(
                p,
                q.as_ptr(),
                rot.as_ptr(),
                dq.as_ptr(),
                null(),
                f.as_mut_ptr(),
                t.as_mut_ptr()
            ),
            c::HFG_ENONFINITE
        );
        assert_eq!(
            c::hfg_device_force(
                p,
                q.as_ptr(),
                null(),
                dq.as_ptr(),
                odd,
                f.as_mut_ptr(),
                t.as_mut_ptr()
            ),
            c::HFG_EALIGN
        );
        assert_eq!(c::hfg_set_planner_timeout(p, -1.0), c::HFG_ERANGE);
        // Shorter than two heartbeat periods, guidance would fade out between heartbeats
        // (at 0, never come on).
        assert_eq!(c::hfg_set_planner_timeout(p, 0.0), c::HFG_ERANGE);
        assert_eq!(c::hfg_set_planner_timeout(p, 0.099), c::HFG_ERANGE);
        assert_eq!(c::hfg_set_planner_timeout(p, 0.1), c::HFG_OK);
        assert_eq!(c::hfg_set_planner_timeout(p, 1.0), c::HFG_OK);
        assert_eq!(c::hfg_set_fade(p, 0.0), c::HFG_OK);
        assert_eq!(c::hfg_set_fade(p, 0.5), c::HFG_OK);
        assert_eq!(c::hfg_set_fade(p, f64::NAN), c::HFG_ERANGE);
        // The client still works after all of it.
        assert!(c::hfg_cspace_force(p, q.as_ptr(), dq.as_ptr(), 2, out.as_mut_ptr()) >= 0);
    }
    // The outputs may be the inputs' memory: the force at pos, written over pos. The safety
    // chain's slew limit changes the force from tick to tick until it settles.
    let (pos, v) = ([0.01, -0.02, 0.0], [0.0; 3]);
    let mut last = [f64::NAN; 3];
    let f = until(Duration::from_secs(10), "a settled force", || {
        publisher.beat();
        client.update();
        let (rc, f, _) = client.device(&pos, None, &v, None);
        let settled = rc == c::HFG_OK && client.gain() == 1.0 && f == last;
        last = f;
        settled.then_some(f)
    });
    assert!(f.iter().any(|&x| x != 0.0), "{f:?}");
    let (mut shared, mut t) = (pos, [0.0; 3]);
    let at = shared.as_mut_ptr();
    // SAFETY: a live client; `at` points to 3 doubles, read as pos and written as force.
    let rc = unsafe { c::hfg_device_force(p, at, null(), v.as_ptr(), null(), at, t.as_mut_ptr()) };
    assert_eq!(rc, c::HFG_OK);
    assert_eq!(shared, f, "the force at pos, not at the origin");
}

/// On an error every usable output is zeroed (a loop that sends it whatever the code
/// sends no stale force); a matrix that is not a rotation is out of range; the field's
/// state and the count of fields taken tell a new field from the same generation number
/// of a restarted planner.
#[test]
fn errors_zero_the_outputs_and_a_changed_field_is_counted() {
    use std::ptr::null;
    let name = unique("zero");
    let names = Names::new(&name).unwrap();
    let field = common::plan_field(&root().join("scenes/bend_corridor.toml"));
    let client = Client::open(&name, None, "omni").unwrap();
    let p = client.0;
    client.update();
    // SAFETY: a live client.
    assert_eq!(unsafe { c::hfg_field_state(p) }, c::HFG_FIELD_NONE);
    assert_eq!(unsafe { c::hfg_fields_taken(p) }, 0);
    let mut publisher = TestPublisher::new(&names);
    publisher.publish(&field, 1, 0);
    // Live once the field is taken and the planner's heartbeat is seen.
    until(Duration::from_secs(10), "generation 1, live", || {
        publisher.beat();
        // SAFETY: a live client.
        (client.update() == 1 && unsafe { c::hfg_field_state(p) } == c::HFG_FIELD_LIVE)
            .then_some(())
    });
    // SAFETY: a live client.
    assert_eq!(unsafe { c::hfg_fields_taken(p) }, 1);
    // SAFETY: valid pointers except the NULL ones on purpose.
    unsafe {
        let (q, nan, mut out) = ([0.5f64; 2], [f64::NAN; 2], [42.0f64; 2]);
        let rc = c::hfg_cspace_force(p, nan.as_ptr(), q.as_ptr(), 2, out.as_mut_ptr());
        assert_eq!((rc, out), (c::HFG_ENONFINITE, [0.0; 2]));
        out = [42.0; 2];
        let rc = c::hfg_cspace_force(p, q.as_ptr(), q.as_ptr(), 3, out.as_mut_ptr());
        assert_eq!(rc, c::HFG_EDIM);
        assert_eq!(
            out, [0.0; 2],
            "the first d = 3 doubles would be zeroed: 2 checked"
        );
        let (v, mut f, mut t) = ([0.0f64; 3], [42.0f64; 3], [42.0f64; 3]);
        let rc = c::hfg_device_force(
            p,
            null(),
            null(),
            v.as_ptr(),
            null(),
            f.as_mut_ptr(),
            t.as_mut_ptr(),
        );
        assert_eq!((rc, f, t), (c::HFG_ENULL, [0.0; 3], [0.0; 3]));
        // Not rotations: zero, scaled, a reflection, sheared.
        let mut id = [0.0f64; 9];
        id[0] = 1.0;
        id[4] = 1.0;
        id[8] = 1.0;
        let scaled = id.map(|x| 2.0 * x);
        let mut reflection = id;
        reflection[8] = -1.0;
        let mut sheared = id;
        sheared[1] = 0.1;
        for bad in [[0.0; 9], scaled, reflection, sheared] {
            (f, t) = ([42.0; 3], [42.0; 3]);
            let rc = c::hfg_device_force(
                p,
                v.as_ptr(),
                bad.as_ptr(),
                v.as_ptr(),
                v.as_ptr(),
                f.as_mut_ptr(),
                t.as_mut_ptr(),
            );
            assert_eq!((rc, f, t), (c::HFG_ERANGE, [0.0; 3], [0.0; 3]), "{bad:?}");
        }
        let rc = c::hfg_device_force(
            p,
            v.as_ptr(),
            id.as_ptr(),
            v.as_ptr(),
            v.as_ptr(),
            f.as_mut_ptr(),
            t.as_mut_ptr(),
        );
        assert!(rc >= 0, "the identity is a rotation: {rc}");
        assert_eq!(c::hfg_set_planner_timeout(p, 3600.0), c::HFG_OK);
        assert_eq!(c::hfg_set_planner_timeout(p, 3601.0), c::HFG_ERANGE);
        assert_eq!(c::hfg_set_fade(p, 1e300), c::HFG_ERANGE);
        assert_eq!(c::hfg_set_planner_timeout(p, 1.0), c::HFG_OK);
    }
    // A restarted planner: generation 1 again, a field of its own. The generation does not
    // change; the count does.
    drop(publisher);
    let mut restarted = TestPublisher::new(&names);
    let other = common::plan_field(&root().join("scenes/zigzag_2d.toml"));
    restarted.publish(&other, 1, 0);
    until(
        Duration::from_secs(10),
        "the restarted planner's field",
        || {
            restarted.beat();
            client.update();
            // SAFETY: a live client.
            (unsafe { c::hfg_fields_taken(p) } == 2).then_some(())
        },
    );
    assert_eq!(client.update(), 1, "the same generation number");
}

/// A fresh field is live from the tick that takes it, before the planner's next heartbeat;
/// without heartbeats it goes stale once it is older than the planner timeout.
#[test]
fn a_fresh_field_is_live_at_once_and_stale_without_heartbeats() {
    let name = unique("fresh");
    let names = Names::new(&name).unwrap();
    let field = common::plan_field(&root().join("scenes/bend_corridor.toml"));
    let client = Client::open(&name, None, "omni").unwrap();
    let p = client.0;
    // SAFETY: a live client.
    assert_eq!(unsafe { c::hfg_set_planner_timeout(p, 5.0) }, c::HFG_OK);
    // The field alone: no heartbeat follows it.
    let publisher = TestPublisher::new(&names);
    let meta = publisher.meta(&field, 1, 0);
    publisher.field.publish(&field, meta).unwrap();
    until(Duration::from_secs(5), "the field taken", || {
        publisher.field.update_connections();
        client.update();
        // SAFETY: a live client.
        (unsafe { c::hfg_fields_taken(p) } == 1).then_some(())
    });
    // SAFETY: a live client.
    assert_eq!(unsafe { c::hfg_field_state(p) }, c::HFG_FIELD_LIVE);
    // Older than the planner timeout, with no heartbeat since: stale.
    // SAFETY: a live client.
    assert_eq!(unsafe { c::hfg_set_planner_timeout(p, 0.1) }, c::HFG_OK);
    let t = Instant::now();
    until(Duration::from_secs(10), "stale without heartbeats", || {
        client.update();
        // SAFETY: a live client.
        (unsafe { c::hfg_field_state(p) } == c::HFG_FIELD_STALE).then_some(())
    });
    assert!(t.elapsed() < Duration::from_secs(5));
}
