//! Heap allocations of the IPC work the haptic loop does every tick, in steady state: look
//! for a new field sample and a status sample, publish the telemetry (with a reader
//! connected), poll the node every 50 ticks. Counted with a counting global allocator, on
//! the measuring thread only (as `tests/guidance_alloc.rs`).
//!
//! The telemetry goes through [`ipc::TelemetryPort`]: the loop only copies it into a ring,
//! and the port's own thread publishes it (iceoryx2 0.10 allocates 48 bytes per publisher
//! loan, on that thread, not counted here). The loop's work must allocate nothing, and the
//! reader must still get every tick's sample up to the last.

mod alloc;

use std::time::Duration;

use hfguide::ipc::{self, Names, Status, Telemetry};

#[test]
fn the_loops_ipc_per_tick_allocates_nothing() {
    let names = Names::new(&format!("t{}-alloc", std::process::id())).unwrap();
    let node = ipc::node(&names, "haptic").unwrap();
    let field_sub = ipc::field_service(&node, &names)
        .unwrap()
        .subscriber_builder()
        .create()
        .unwrap();
    let status_service = ipc::status_service(&node, &names).unwrap();
    let status_sub = status_service.subscriber_builder().create().unwrap();
    let status_pub = status_service.publisher_builder().create().unwrap();
    let mut telemetry = ipc::TelemetryPort::start(&names, None).unwrap();
    // A monitor's subscriber, so that every tick's sample is delivered somewhere.
    let monitor = ipc::node(&names, "monitor").unwrap();
    let (_, tel_sub) = ipc::watch(&monitor, &names).unwrap();

    let mut tel = Telemetry {
        magic: ipc::MAGIC,
        ..Default::default()
    };
    let mut seen = 0u64;
    let mut tick = |tel: &mut Telemetry| {
        tel.tick += 1;
        if tel.tick.is_multiple_of(50) {
            // serve's heartbeat (another process in real life: not counted).
            let counting = alloc::set_counting(false);
            status_pub
                .send_copy(Status {
                    heartbeat: tel.tick,
                    ..Default::default()
                })
                .unwrap();
            alloc::set_counting(counting);
        }
        assert!(ipc::newest(&field_sub).is_none());
        if let Some(s) = ipc::newest(&status_sub) {
            assert_eq!(s.payload().heartbeat, tel.tick);
        }
        assert!(telemetry.push(tel));
        // The loop's pace, roughly (1 kHz with the work): the port's thread keeps up.
        std::thread::sleep(Duration::from_micros(200));
        if tel.tick.is_multiple_of(50) {
            assert!(node.wait(Duration::ZERO).is_ok());
        }
    };
    // Warm-up: connections made, every queue used once.
    for _ in 0..200 {
        tick(&mut tel);
    }
    let ticks = 5_000u64;
    let ((), allocations, bytes) = alloc::counted(|| {
        for _ in 0..ticks {
            tick(&mut tel);
        }
    });
    assert_eq!(telemetry.dropped(), 0);
    // Dropping the port publishes what is queued.
    drop(telemetry);
    while let Ok(Some(t)) = tel_sub.receive() {
        seen = seen.max(t.payload().tick);
    }
    assert_eq!(seen, tel.tick, "the reader did not get the last tick");
    println!("{allocations} allocations ({bytes} bytes) in {ticks} ticks");
    assert_eq!(
        allocations, 0,
        "{allocations} allocations ({bytes} bytes) in {ticks} ticks of the loop's IPC work"
    );
}
