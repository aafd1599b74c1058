//! The per-frame path allocates nothing: a counting global allocator that
//! counts only on a thread that asks it to.

use std::alloc::{GlobalAlloc, Layout, System};
use std::cell::Cell;

use estimator::{ModelSettings, MotorEstimator, RlsSettings};

use crate::{excited, frame};

struct Counting;

thread_local! {
    static COUNTING: Cell<bool> = const { Cell::new(false) };
    static COUNT: Cell<u64> = const { Cell::new(0) };
}

// SAFETY: forwards to the system allocator; the thread-locals are const
// initialised without destructors, so touching them never allocates.
unsafe impl GlobalAlloc for Counting {
    unsafe fn alloc(&self, layout: Layout) -> *mut u8 {
        if COUNTING.with(Cell::get) {
            COUNT.with(|c| c.set(c.get() + 1));
        }
        // SAFETY: same contract as ours.
        unsafe { System.alloc(layout) }
    }

    unsafe fn dealloc(&self, ptr: *mut u8, layout: Layout) {
        // SAFETY: same contract as ours.
        unsafe { System.dealloc(ptr, layout) }
    }

    unsafe fn realloc(&self, ptr: *mut u8, layout: Layout, new_size: usize) -> *mut u8 {
        if COUNTING.with(Cell::get) {
            COUNT.with(|c| c.set(c.get() + 1));
        }
        // SAFETY: same contract as ours.
        unsafe { System.realloc(ptr, layout, new_size) }
    }
}

#[global_allocator]
static ALLOC: Counting = Counting;

fn allocations_in(f: impl FnOnce()) -> u64 {
    COUNT.with(|c| c.set(0));
    COUNTING.with(|c| c.set(true));
    f();
    COUNTING.with(|c| c.set(false));
    COUNT.with(Cell::get)
}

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
