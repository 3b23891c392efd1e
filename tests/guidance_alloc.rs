//! Zero heap allocations per guidance query (STYLE.md: no allocation on the haptic path),
//! shown with a counting global allocator. Only the measuring thread's allocations are
//! counted (a thread-local switch), so that other threads — the test harness, rayon's
//! workers winding down after the field was built — cannot disturb the count.

mod alloc;

use hfguide::field::Synthetic;
use hfguide::guidance::{BoxPenetration, Device, Forces, Guide, Hip, Mapping, PenetrationModel};
use hfguide::rng::SplitMix;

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
        let (sum, allocations, _) = alloc::counted(|| {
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
            sum
        });
        assert!(sum.is_finite());
        assert_eq!(
            allocations,
            0,
            "d = {d}: {} allocations in {} queries",
            allocations,
            hips.len()
        );
        println!("d = {d}: 0 allocations in {} queries", hips.len());
    }
}
