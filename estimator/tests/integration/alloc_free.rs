//! The per-frame path allocates nothing: a counting global allocator that
//! counts only on a thread that asks it to.

use std::time::Duration;

use estimator::{MotorEstimator, Settings};
use fdi_testkit::alloc_count::{Counting, allocations_in};
use shared::{Estimate, Frame};

use crate::{excited, frame};

#[global_allocator]
static ALLOC: Counting = Counting;

#[test]
fn frame_to_estimate_allocates_nothing() {
    let mut sut = MotorEstimator::new(Settings::default()).unwrap();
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

/// Outputs that keep only the last of each.
#[derive(Debug, Default)]
struct Last {
    estimate: Option<Estimate>,
    checkpoint: Option<estimator::Checkpoint<2>>,
}

impl estimator::Outputs for Last {
    type Error = &'static str;

    fn publish(&mut self, estimate: &mut Estimate) -> Result<(), &'static str> {
        self.estimate = Some(*estimate);
        Ok(())
    }

    fn submit_checkpoint(&mut self, checkpoint: estimator::Checkpoint<2>) {
        self.checkpoint = Some(checkpoint);
    }

    fn final_checkpoint(
        &mut self,
        checkpoint: estimator::Checkpoint<2>,
    ) -> Result<(), estimator::CheckpointError> {
        self.checkpoint = Some(checkpoint);
        Ok(())
    }
}

/// `left` synthetic frames from `next` on, with a gap now and then.
#[derive(Debug)]
struct Synthetic {
    next: u64,
    left: usize,
}

impl estimator::FrameSource for Synthetic {
    type Error = &'static str;

    fn receive(&mut self) -> Result<Option<Frame>, &'static str> {
        if self.left == 0 {
            return Ok(None);
        }
        self.left -= 1;
        let seq = self.next;
        self.next += if seq.is_multiple_of(977) { 3 } else { 1 };
        Ok(Some(if seq.is_multiple_of(101) { frame(seq, 0.01, 0.0) } else { excited(seq) }))
    }
}

#[test]
fn the_live_steps_allocate_nothing() {
    const MS: u64 = 1_000_000;
    let est = MotorEstimator::new(Settings::default()).unwrap();
    let settings = estimator::SessionSettings {
        deadline: Duration::from_millis(30),
        checkpoint_interval: Some(Duration::from_millis(100)),
    };
    let mut s = estimator::Session::new(est, false, settings, 0);
    let mut out = Last::default();
    let mut src = Synthetic { next: 0, left: 0 };
    let mut now = 0u64;
    let n = allocations_in(|| {
        for wake in 0..20_000u64 {
            now += 20 * MS;
            match wake % 500 {
                // a gap of frames: deadlines
                100..=104 => s.on_deadline(),
                // a backlog
                300 => src.left = 2_000,
                _ => src.left = src.left.max(1),
            }
            if wake % 5_000 == 4_999 {
                s.on_reset();
            }
            let _ = s.take_frames(&mut src, &mut out, || now);
            s.on_tick(now, &mut out);
        }
    });
    assert_eq!(n, 0, "allocations in the session's steps");
    let c = s.estimator().counters();
    assert!(c.frames > 20_000 && c.deadline_misses > 0 && c.lost_frames > 0, "{c:?}");
    assert!(out.checkpoint.is_some() && out.estimate.is_some());
}

/// The iceoryx2 side of a frame as `estimator::run` does it, in-process:
/// the frame's notification consumed, the frame taken, the estimate sent
/// and notified. iceoryx2 0.10 allocates one small `Rc` per loaned sample
/// (`Publisher::loan_uninit`, on every send); nothing else on this path
/// may allocate.
#[test]
fn the_iceoryx2_frame_path_allocates_only_iceoryx2s_loan() {
    use shared::{Delivery, Inlet, Outlet, topic};
    let instance = crate::unique("alloc");
    let node = shared::ipc::node("est-alloc").unwrap();
    // the estimator's ports
    let frames = Inlet::<Frame>::open(&node, &instance, topic::FRAMES).unwrap();
    let estimates =
        Outlet::<Estimate>::open(&node, &instance, topic::ESTIMATES, Delivery::RealTime).unwrap();
    // acquisition's and the classifier's
    let acquisition =
        Outlet::<Frame>::open(&node, &instance, topic::FRAMES, Delivery::RealTime).unwrap();
    let classifier = Inlet::<Estimate>::open(&node, &instance, topic::ESTIMATES).unwrap();
    let mut sut = MotorEstimator::new(Settings::default()).unwrap();
    let estimator_side = |sut: &mut MotorEstimator| {
        frames.drain_events().unwrap();
        while let Some(sample) = frames.receive().unwrap() {
            let f = *sample.payload();
            drop(sample);
            estimates.send(sut.on_frame(&f)).unwrap();
        }
    };
    let (mut allocations, mut received) = (0, 0u64);
    for seq in 0..5_000 {
        acquisition.send(excited(seq)).unwrap();
        // the first frames connect the ports (which allocates): not counted
        let n = allocations_in(|| estimator_side(&mut sut));
        if seq >= 10 {
            allocations += n;
        }
        classifier.drain_events().unwrap();
        while let Some(e) = classifier.receive().unwrap() {
            assert_eq!(e.seq, seq);
            received += 1;
        }
    }
    assert_eq!((sut.counters().frames, received), (5_000, 5_000));
    assert!(allocations <= 4_990, "{allocations} allocations for 4990 frames");
}
