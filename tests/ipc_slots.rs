//! The field publisher's data segment has [`ipc::FIELD_SLOTS`] sample slots, and that is
//! enough: every subscriber holds as many older samples as iceoryx2 lets it
//! ([`ipc::FIELD_MAX_BORROWED`]) while the publisher goes on publishing, so that every other
//! loan finds all slots but one in use; no slot is reused while held, no publication fails
//! and iceoryx2 never maps a second segment.

use std::collections::VecDeque;

use hfguide::ipc::{self, FieldMeta, Names};
use iceoryx2::sample::Sample;

type FieldSample = Sample<ipc::Svc, [u64], FieldMeta>;

/// A field block of `bytes` bytes whose words all hold `generation`.
fn block(bytes: usize, generation: u64) -> Vec<u8> {
    let mut out = Vec::with_capacity(bytes);
    while out.len() < bytes {
        out.extend_from_slice(&generation.to_le_bytes());
    }
    out
}

/// The generation a sample claims (header) and carries (first and last payload words).
fn generations(sample: &FieldSample) -> (u64, u64, u64) {
    let words = sample.payload();
    let n = (sample.user_header().field_bytes as usize / 8).max(1);
    (sample.user_header().generation, words[0], words[n - 1])
}

#[test]
fn field_slots_suffice_with_every_subscriber_holding_its_most() {
    assert_eq!(ipc::FIELD_SLOTS, 8);
    let names = Names::new(&format!("t{}-slots", std::process::id())).unwrap();
    let node = ipc::node(&names, "test").unwrap();
    let service = ipc::field_service(&node, &names).unwrap();
    let bytes = 1 << 20;
    let publisher = ipc::FieldPublisher::new(&service, bytes).unwrap();
    let subs: Vec<_> = (0..ipc::FIELD_MAX_SUBSCRIBERS)
        .map(|_| service.subscriber_builder().create().unwrap())
        .collect();
    // One more subscriber than allowed is refused (the slot count relies on the limit).
    assert!(service.subscriber_builder().create().is_err());

    // The data segment: FIELD_SLOTS slots of the field's size (plus headers).
    let (segment, _) = publisher.prepare(bytes).unwrap();
    println!(
        "data segment {segment} bytes for a {bytes}-byte field: {:.2} slots",
        segment as f64 / bytes as f64
    );
    assert!(
        segment >= ipc::FIELD_SLOTS * bytes && segment < (ipc::FIELD_SLOTS + 1) * bytes,
        "data segment of {segment} bytes for {} slots of {bytes}",
        ipc::FIELD_SLOTS
    );

    let mut held: Vec<VecDeque<(u64, FieldSample)>> =
        (0..subs.len()).map(|_| VecDeque::new()).collect();
    let mut segment_file: Option<String> = None;
    let mut full_loans = 0;
    for g in 1..=120u64 {
        let in_use: usize = held.iter().map(|h| h.len()).sum();
        let newest_held = held.iter().flatten().any(|(h, _)| *h == g - 1);
        if g > 1 && in_use == ipc::FIELD_SLOTS - 2 && !newest_held {
            // Held samples, the history's (not held) and this loan: every slot.
            full_loans += 1;
        }
        let mut meta = FieldMeta {
            generation: g,
            ..Default::default()
        };
        publisher
            .publish_bytes(&block(bytes, g), &mut meta)
            .unwrap_or_else(|e| panic!("generation {g}: {e}"));
        // Every held sample still carries its own generation: no slot was reused.
        for (k, h) in held.iter().enumerate() {
            for (want, sample) in h {
                assert_eq!(
                    generations(sample),
                    (*want, *want, *want),
                    "subscriber {k}'s sample of generation {want} was overwritten by publication {g}"
                );
            }
        }
        // Every other generation, one subscriber (in turn) lets go of its oldest sample and
        // takes the newest; the others keep theirs.
        if g % 2 == 0 {
            let k = (g as usize / 2) % subs.len();
            if held[k].len() == ipc::FIELD_MAX_BORROWED {
                held[k].pop_front();
            }
            let sample = ipc::newest(&subs[k]).expect("the newest sample");
            assert_eq!(generations(&sample), (g, g, g));
            // Every sample lies in the same shared-memory file (each subscriber maps it).
            let file = ipc::shared_mapping_of(sample.payload().as_ptr() as *const u8)
                .expect("payload in shared memory");
            let first = segment_file.get_or_insert_with(|| file.clone());
            assert_eq!(
                &file, first,
                "generation {g} lies in another data segment: a second segment was mapped"
            );
            held[k].push_back((g, sample));
        }
    }
    assert!(
        full_loans >= 40,
        "only {full_loans} loans found every slot in use"
    );
    // Still the one segment, already faulted in.
    assert_eq!(publisher.prepare(bytes).unwrap().0, 0);
    println!(
        "{full_loans} of 120 loans found all {} slots in use; no slot reused while held",
        ipc::FIELD_SLOTS
    );
}
