//! The per-frame path allocates nothing: a counting global allocator that
//! counts only on a thread that asks it to.

use estimator::{ModelSettings, MotorEstimator, RlsSettings};
use shared::alloc_count::{Counting, allocations_in};

use crate::{excited, frame};

#[global_allocator]
static ALLOC: Counting = Counting;

#[test]
fn frame_to_estimate_allocates_nothing() {
    let mut sut = MotorEstimator::new(RlsSettings::default(), ModelSettings::default()).unwrap();
    // the checkpoint writer's buffer, sized as the writer thread sizes it
    let mut text = String::with_capacity(1024);
    let id = estimator::Identity::new("motor0", 24.0, &shared::Scaling::default());
    let n = allocations_in(|| {
        for seq in 0..20_000u64 {
            // gaps, low-pwm frames, a constant stretch, and a restart of the sequence
            let f = match seq {
                s if s % 101 == 0 => frame(s, 0.01, 0.0),
                s if (5_000..9_000).contains(&s) => frame(s, 0.5, 1.0),
                s if s % 13 == 0 => excited(s + 3),
                15_000 => excited(0),
                s => excited(s),
            };
            let e = sut.on_frame(&f);
            std::hint::black_box(e);
        }
        sut.reset_covariance();
        sut.checkpoint().encode_into(&mut text, &id);
    });
    assert_eq!(n, 0, "allocations on the per-frame path");
    assert!(sut.counters().updates > 10_000);
}
