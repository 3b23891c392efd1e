//! Zero heap allocations per guidance query (STYLE.md: no allocation on the haptic path),
//! shown with a counting global allocator. Only the measuring thread's allocations are
//! counted (a thread-local switch), so that other threads — the test harness, rayon's
//! workers winding down after the field was built — cannot disturb the count.

use std::alloc::{GlobalAlloc, Layout, System};
use std::cell::Cell;
use std::sync::atomic::{AtomicUsize, Ordering};

use hfguide::field::Synthetic;
use hfguide::guidance::{BoxPenetration, Device, Forces, Guide, Hip, Mapping, PenetrationModel};
use hfguide::rng::SplitMix;

struct Counting;

static ALLOCATIONS: AtomicUsize = AtomicUsize::new(0);

thread_local! {
    /// Whether allocations on this thread are counted (const-initialised: reading it
    /// never allocates).
    static COUNTING: Cell<bool> = const { Cell::new(false) };
}

fn count() {
    if COUNTING.try_with(|c| c.get()).unwrap_or(false) {
        ALLOCATIONS.fetch_add(1, Ordering::SeqCst);
    }
}

unsafe impl GlobalAlloc for Counting {
    unsafe fn alloc(&self, layout: Layout) -> *mut u8 {
        count();
        unsafe { System.alloc(layout) }
    }
    unsafe fn dealloc(&self, ptr: *mut u8, layout: Layout) {
        unsafe { System.dealloc(ptr, layout) }
    }
    unsafe fn realloc(&self, ptr: *mut u8, layout: Layout, new_size: usize) -> *mut u8 {
        count();
        unsafe { System.realloc(ptr, layout, new_size) }
    }
}

#[global_allocator]
static GLOBAL: Counting = Counting;

#[test]
fn a_guidance_query_allocates_nothing() {
    for d in [2usize, 3, 6] {
        let field = Synthetic {
            dimension: d,
            coarse: 2,
            fine: (14 / d).min(8) as u8,
            band: 0.04,
            random_split: 0.2,
            seed: 5,
            start: vec![0.1; d],
            goal: vec![0.9; d],
        }
        .build()
        .unwrap();
        let view = field.view().unwrap();
        let boxes = vec![hfguide::space::boxes::AaBox {
            min: vec![0.4; d],
            max: vec![0.6; d],
        }];
        let pen = BoxPenetration::new(d, &boxes, true);
        let device = Device::premium();
        let mapping = if d == 6 {
            Mapping::rigid(&device)
        } else {
            Mapping::point(&device, d)
        };
        let guide = Guide::new(device, mapping);
        let mut state = guide.state();
        let mut out = Forces::default();
        let mut rng = SplitMix(9);
        let hips: Vec<Hip> = (0..20_000)
            .map(|k| {
                let mut h = Hip::at(&[0.0; 8]);
                for i in 0..d {
                    h.position[i] = if k % 97 == 0 {
                        f64::NAN
                    } else {
                        -0.1 + 1.2 * rng.unit()
                    };
                    h.velocity[i] = rng.unit() - 0.5;
                }
                h
            })
            .collect();
        let before = ALLOCATIONS.load(Ordering::SeqCst);
        COUNTING.with(|c| c.set(true));
        let mut sum = 0.0;
        for hip in &hips {
            guide.query(
                &view,
                &mut state,
                hip,
                Some(&pen as &dyn PenetrationModel),
                &mut out,
            );
            sum += out.wrench[0];
        }
        COUNTING.with(|c| c.set(false));
        let after = ALLOCATIONS.load(Ordering::SeqCst);
        assert!(sum.is_finite());
        assert_eq!(
            after - before,
            0,
            "d = {d}: {} allocations in {} queries",
            after - before,
            hips.len()
        );
        println!("d = {d}: 0 allocations in {} queries", hips.len());
    }
}
