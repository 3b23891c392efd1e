//! `hfguide haptic` against a publisher of corrupted fields: random byte flips in the block
//! header and in each section (sent with the checksum of the intact block), truncated
//! blocks, and consistently checksummed blocks whose sections contradict each other. The
//! haptic process refuses every one of more than a thousand generations with a message,
//! keeps guiding on the last good field, and never panics.

use std::path::PathBuf;
use std::process::{Command, Stdio};
use std::time::{Duration, Instant};

use hfguide::field::{section, FieldBuf, FieldView, NONE};
use hfguide::ipc::{self, FieldMeta, FieldPublisher, Names, Status, Telemetry};
use hfguide::plan::planner::Planner;
use hfguide::rng::SplitMix;
use hfguide::scene::Scene;

const BIN: &str = env!("CARGO_BIN_EXE_hfguide");

fn root() -> PathBuf {
    PathBuf::from(env!("CARGO_MANIFEST_DIR"))
}

fn field() -> FieldBuf {
    let scene = Scene::load(&root().join("scenes/bend_corridor.toml")).unwrap();
    let mut planner = Planner::new(&scene, scene.planner.clone());
    let plan = planner.plan(&mut |_| {}).unwrap().into_plan().unwrap();
    FieldBuf::from_plan(&scene.start, &scene.goal, planner.tree(), &plan).unwrap()
}

fn below(rng: &mut SplitMix, n: usize) -> usize {
    (rng.next_u64() % n.max(1) as u64) as usize
}

/// Flips 1 to 4 random bytes of `bytes[lo..hi]` (the range always ends up changed).
fn flip(bytes: &mut [u8], lo: usize, hi: usize, rng: &mut SplitMix) {
    let before = bytes[lo..hi].to_vec();
    for _ in 0..1 + below(rng, 4) {
        let i = lo + below(rng, hi - lo);
        bytes[i] ^= 1 + below(rng, 255) as u8;
    }
    if bytes[lo..hi] == before[..] {
        bytes[lo] ^= 0x80;
    }
}

/// Corruption `k` of the intact block `good`: the bytes to send and whether the checksum
/// is taken of the intact block (a corruption after the publisher summed it) or of the
/// bytes sent (a publisher that wrote an inconsistent block).
fn corrupt(good: &[u8], view: &FieldView, k: usize, rng: &mut SplitMix) -> (Vec<u8>, bool, String) {
    let mut bad = good.to_vec();
    let sections = view.header().sections;
    let elem = [4usize, 1, 1, 8, 8, 4, 4, 4, 4, 8, 8, 4];
    let kinds = 2 + section::LOOKUP + 1 + 4;
    match k % kinds {
        0 => {
            flip(&mut bad, 0, hfguide::field::HEADER_BYTES, rng);
            (bad, true, "header flip".into())
        }
        1 => {
            let n = below(rng, good.len() - 8);
            (bad[..n].to_vec(), true, format!("truncated to {n}"))
        }
        j if j - 2 <= section::LOOKUP => {
            let s = j - 2;
            let (lo, len) = (
                sections[s].offset as usize,
                sections[s].len as usize * elem[s],
            );
            if len == 0 {
                flip(&mut bad, 0, hfguide::field::HEADER_BYTES, rng);
                return (bad, true, "header flip".into());
            }
            flip(&mut bad, lo, lo + len, rng);
            (bad, true, format!("section {s} flip"))
        }
        j => {
            let n = view.len();
            let i = 1 + below(rng, n - 2);
            let put_u32 =
                |b: &mut [u8], at: usize, v: u32| b[at..at + 4].copy_from_slice(&v.to_le_bytes());
            let what = match j - (2 + section::LOOKUP + 1) {
                0 => {
                    // Two cells out of Morton order.
                    let d = view.dimension();
                    let o = sections[section::CORNERS].offset as usize;
                    let (a, b) = (o + i * d * 4, o + (i + 1) * d * 4);
                    let tmp = bad[a..a + d * 4].to_vec();
                    bad.copy_within(b..b + d * 4, a);
                    bad[b..b + d * 4].copy_from_slice(&tmp);
                    "corners swapped"
                }
                1 => {
                    // A successor that is not a neighbour of its cell.
                    let cell = (0..n).find(|&c| view.next_hf2()[c] != NONE).unwrap();
                    let far = (0..n as u32)
                        .find(|&j| j as usize != cell && !view.neighbours(cell).contains(&j))
                        .unwrap();
                    put_u32(
                        &mut bad,
                        sections[section::NEXT_HF2].offset as usize + cell * 4,
                        far,
                    );
                    "next_hf2 not a neighbour"
                }
                2 => {
                    // A neighbour list that is not symmetric.
                    let o = sections[section::NEIGHBOURS].offset as usize;
                    let j = below(rng, sections[section::NEIGHBOURS].len as usize);
                    let cur = u32::from_le_bytes(bad[o + j * 4..o + j * 4 + 4].try_into().unwrap());
                    put_u32(
                        &mut bad,
                        o + j * 4,
                        (cur + 1 + below(rng, n - 1) as u32) % n as u32,
                    );
                    "neighbour list changed"
                }
                _ => {
                    // A cell count that contradicts the section lengths.
                    let cells = std::mem::offset_of!(hfguide::field::FieldHeader, cells);
                    put_u32(&mut bad, cells, n as u32 + 1 + below(rng, 10) as u32);
                    "cell count changed"
                }
            };
            (bad, false, what.into())
        }
    }
}

#[test]
fn haptic_refuses_a_thousand_corrupted_generations_and_keeps_the_good_field() {
    let name = format!("t{}-corrupt", std::process::id());
    let names = Names::new(&name).unwrap();
    let node = ipc::node(&names, "test-serve").unwrap();
    let publisher =
        FieldPublisher::new(&ipc::field_service(&node, &names).unwrap(), 1 << 16).unwrap();
    let status = ipc::status_service(&node, &names)
        .unwrap()
        .publisher_builder()
        .create()
        .unwrap();
    let tel = ipc::telemetry_service(&node, &names)
        .unwrap()
        .subscriber_builder()
        .create()
        .unwrap();
    let mut beats = 0u64;
    let mut beat = || {
        beats += 1;
        publisher.update_connections();
        let _ = status.send_copy(Status {
            serve_id: 77,
            heartbeat: beats,
            unix_ns: ipc::unix_ns(),
            state: ipc::STATE_READY,
            ..Default::default()
        });
    };
    let dir = tempfile::tempdir().unwrap();
    let err_path = dir.path().join("haptic.err");
    let haptic = Command::new(BIN)
        .args(["haptic", "--name", &name, "--quiet", "--json"])
        .current_dir(root())
        .stdin(Stdio::null())
        .stdout(Stdio::piped())
        .stderr(std::fs::File::create(&err_path).unwrap())
        .spawn()
        .unwrap();
    let mut last: Option<Telemetry> = None;
    let mut poll = |beat: &mut dyn FnMut(), what: &str, f: &dyn Fn(&Telemetry) -> bool| {
        let t = Instant::now();
        loop {
            beat();
            if let Some(s) = ipc::newest(&tel) {
                last = Some(*s.payload());
            }
            if last.as_ref().is_some_and(f) {
                return last.unwrap();
            }
            assert!(
                t.elapsed() < Duration::from_secs(20),
                "timed out waiting for {what}"
            );
            std::thread::sleep(Duration::from_millis(1));
        }
    };

    let good_field = field();
    let view = good_field.view().unwrap();
    let good = view.as_bytes().to_vec();
    let meta = ipc::field_meta(77, 1, 0, ipc::KIND_CSPACE, &view, 0.0);
    publisher.publish(&good_field, meta).unwrap();
    poll(&mut beat, "generation 1 in use", &|t| {
        t.generation == 1 && t.gain == 1.0
    });

    let mut rng = SplitMix(0xc0ffee);
    const ROUNDS: u64 = 1200;
    for g in 0..ROUNDS {
        let (bytes, intact_sum, what) = corrupt(&good, &view, g as usize, &mut rng);
        let mut m: FieldMeta = ipc::field_meta(77, 2 + g, 0, ipc::KIND_CSPACE, &view, 0.0);
        m.checksum = ipc::block_checksum(if intact_sum { &good } else { &bytes });
        m.field_bytes = good.len() as u64;
        if !intact_sum {
            m.field_bytes = bytes.len() as u64;
        }
        publisher.publish_raw(&bytes, &m).unwrap();
        let t = poll(
            &mut beat,
            &format!("refusal of generation {} ({what})", 2 + g),
            &|t| t.refused > g,
        );
        assert_eq!(t.refused, g + 1, "generation {}: {what}", 2 + g);
        assert_eq!(t.refused_generation, 2 + g, "{what}");
        assert_eq!(t.generation, 1, "generation {} ({what}) was taken", 2 + g);
    }
    // Still guiding on the good field, at full gain.
    let t = poll(&mut beat, "guidance on the good field", &|t| {
        t.field_state == ipc::FIELD_LIVE
    });
    assert_eq!((t.generation, t.gain), (1, 1.0));
    // A good generation after all of it is taken.
    let meta = ipc::field_meta(77, 5000, 0, ipc::KIND_CSPACE, &view, 0.0);
    publisher.publish(&good_field, meta).unwrap();
    poll(&mut beat, "generation 5000", &|t| t.generation == 5000);

    // SAFETY: a plain signal to our child.
    unsafe { libc::kill(haptic.id() as i32, libc::SIGINT) };
    let out = haptic.wait_with_output().unwrap();
    let err = std::fs::read_to_string(&err_path).unwrap();
    assert!(out.status.success(), "{err}");
    assert!(!err.contains("panicked"), "{err}");
    let lines = err
        .lines()
        .filter(|l| l.contains("refused field generation"))
        .count();
    assert_eq!(lines as u64, ROUNDS, "one message per refused generation");
    let v: serde_json::Value =
        serde_json::from_str(String::from_utf8_lossy(&out.stdout).lines().last().unwrap()).unwrap();
    assert_eq!(v["refused"], ROUNDS);
    assert_eq!(v["generation"], 5000);
}
