//! The live estimator's steps driven in-process: frames from a queue,
//! outputs into vectors, a virtual clock in ns. No process, no iceoryx2,
//! no wall clock.

use std::collections::VecDeque;
use std::io::Write;
use std::sync::{Arc, Mutex, PoisonError};
use std::time::Duration;

use estimator::{
    BATCH, Batch, Checkpoint, CheckpointError, FrameSource, MotorEstimator, MotorSettings, Outputs,
    RlsSettings, Session, SessionSettings, Settings, THROTTLE_NS,
};
use shared::{Estimate, Frame, Stamps};

use crate::{excited, frame};

const MS: u64 = 1_000_000;
const INTERVAL: Duration = Duration::from_millis(100);
const DEADLINE: Duration = Duration::from_millis(30);

/// What the session handed out.
#[derive(Debug, Default)]
struct Recorder {
    published: Vec<Estimate>,
    checkpoints: Vec<Checkpoint<2>>,
    finals: Vec<Checkpoint<2>>,
    /// Publishing fails while set.
    refuse: bool,
    /// The "clock" the outlet stamps `estimate_published_ns` with.
    publish_ns: u64,
}

impl Outputs for Recorder {
    type Error = String;

    fn publish(&mut self, estimate: &mut Estimate) -> Result<(), String> {
        if self.refuse {
            return Err("no room in the outlet".into());
        }
        estimate.stamps.estimate_published_ns = self.publish_ns;
        self.published.push(*estimate);
        Ok(())
    }

    fn submit_checkpoint(&mut self, checkpoint: Checkpoint<2>) {
        self.checkpoints.push(checkpoint);
    }

    fn final_checkpoint(&mut self, checkpoint: Checkpoint<2>) -> Result<(), CheckpointError> {
        self.finals.push(checkpoint);
        Ok(())
    }
}

/// Frames waiting, then (optionally) one receive error.
#[derive(Debug, Default)]
struct Queue {
    frames: VecDeque<Frame>,
    error_after: bool,
}

impl FrameSource for Queue {
    type Error = String;

    fn receive(&mut self) -> Result<Option<Frame>, String> {
        match self.frames.pop_front() {
            Some(f) => Ok(Some(f)),
            None if std::mem::take(&mut self.error_after) => Err("the segment is gone".into()),
            None => Ok(None),
        }
    }
}

fn estimator() -> MotorEstimator {
    // the synthetic motor does not heat
    let motor = MotorSettings { thermal_model: false, ..MotorSettings::default() };
    MotorEstimator::new(Settings { motor, ..Settings::default() }).unwrap()
}

/// A session at t = 0 with checkpoints every [`INTERVAL`].
fn session() -> Session {
    let settings = SessionSettings { deadline: DEADLINE, checkpoint_interval: Some(INTERVAL) };
    Session::new(estimator(), false, settings, 0)
}

/// Runs `f` with its log lines (INFO and up) captured on this thread.
fn logs<T>(f: impl FnOnce() -> T) -> (T, String) {
    #[derive(Clone, Default)]
    struct Buf(Arc<Mutex<Vec<u8>>>);
    impl Write for Buf {
        fn write(&mut self, b: &[u8]) -> std::io::Result<usize> {
            self.0.lock().unwrap_or_else(PoisonError::into_inner).extend_from_slice(b);
            Ok(b.len())
        }
        fn flush(&mut self) -> std::io::Result<()> {
            Ok(())
        }
    }
    let buf = Buf::default();
    let writer = buf.clone();
    let subscriber = tracing_subscriber::fmt()
        .with_max_level(tracing::Level::INFO)
        .with_ansi(false)
        .without_time()
        .with_writer(move || writer.clone())
        .finish();
    let out = tracing::subscriber::with_default(subscriber, f);
    let text = String::from_utf8(buf.0.lock().unwrap_or_else(PoisonError::into_inner).clone());
    (out, text.unwrap())
}

#[test]
fn a_frame_gives_one_estimate_with_its_stamps() {
    let mut s = session();
    let mut out = Recorder { publish_ns: 12 * MS + 5, ..Recorder::default() };
    let f = Frame {
        stamps: Stamps {
            sample_ns: 3 * MS,
            last_byte_ns: 9 * MS,
            frame_published_ns: 11 * MS,
            ..Stamps::default()
        },
        ..excited(7)
    };
    let e = s.on_frame(&f, 12 * MS, &mut out);
    assert_eq!(out.published.len(), 1);
    assert_eq!(e.seq, 7);
    let expect = Stamps { frame_received_ns: 12 * MS, ..f.stamps };
    assert_eq!(out.published[0].stamps, Stamps { estimate_published_ns: 12 * MS + 5, ..expect });
    assert_eq!(e.stamps.frame_received_ns, 12 * MS);
    assert_eq!(e.counters.frames, 1);
    assert!(s.streaming());
}

#[test]
fn a_gap_in_seq_counts_lost_frames_and_logs_once_per_interval() {
    let mut s = session();
    let mut out = Recorder::default();
    let ((), text) = logs(|| {
        for (k, seq) in [0, 1, 2, 6, 7, 20, 21].into_iter().enumerate() {
            s.on_frame(&excited(seq), k as u64 * 20 * MS, &mut out);
        }
    });
    let last = out.published.last().unwrap();
    assert_eq!(last.counters.lost_frames, 3 + 12);
    assert_eq!(out.published[3].counters.lost_frames, 3, "seq 3, 4, 5 lost");
    // the second gap came within THROTTLE_NS of the first: one line
    assert_eq!(text.matches("frames lost upstream").count(), 1, "{text}");
    assert!(text.contains("lost=3"), "{text}");

    // a throttle interval after the first report (at 60 ms), the next gap
    // is logged with what was held back
    let (e, text) = logs(|| s.on_frame(&excited(30), 60 * MS + THROTTLE_NS, &mut out));
    assert_eq!(e.counters.lost_frames, 23);
    assert!(text.contains("lost=20") && text.contains("total=23"), "{text}");
}

#[test]
fn deadline_misses_count_only_after_the_first_frame() {
    let mut s = session();
    let mut out = Recorder::default();
    let ((), text) = logs(|| {
        // nothing has come yet: no period to miss
        for _ in 0..5 {
            s.on_deadline();
        }
        assert_eq!(s.estimator().counters().deadline_misses, 0);
        assert!(!s.streaming());
        let e = s.on_frame(&excited(0), 200 * MS, &mut out);
        assert_eq!(e.counters.deadline_misses, 0);
        assert!(s.streaming());

        // a gap of three deadlines, then frames again
        for _ in 0..3 {
            s.on_deadline();
        }
        assert!(!s.streaming());
        assert_eq!(s.estimator().counters().deadline_misses, 3);
        let e = s.on_frame(&excited(1), 320 * MS, &mut out);
        assert_eq!(e.counters.deadline_misses, 3, "the estimate carries the misses");
        assert!(s.streaming());
    });
    assert_eq!(text.matches("first frame").count(), 1, "{text}");
    // the gap is announced once, when it starts, and its end names its length
    assert_eq!(text.matches("no frame by the deadline").count(), 1, "{text}");
    assert!(text.contains("deadline_ms=30"), "{text}");
    assert_eq!(text.matches("frames again").count(), 1, "{text}");
    assert!(text.contains("missed=3"), "{text}");
}

#[test]
fn a_checkpoint_is_submitted_each_interval_only_if_the_state_changed() {
    let mut s = session();
    let mut out = Recorder::default();
    s.on_tick(50 * MS, &mut out);
    s.on_tick(100 * MS, &mut out);
    assert!(out.checkpoints.is_empty(), "nothing changed since the start");

    s.on_frame(&excited(0), 110 * MS, &mut out);
    s.on_tick(110 * MS, &mut out);
    assert_eq!(out.checkpoints.len(), 1, "due since 100 ms, and changed");
    assert_eq!(out.checkpoints[0].last_seq, Some(0));

    s.on_frame(&excited(1), 150 * MS, &mut out);
    s.on_tick(150 * MS, &mut out);
    assert_eq!(out.checkpoints.len(), 1, "changed, but not due until 210 ms");
    s.on_tick(210 * MS, &mut out);
    assert_eq!(out.checkpoints.len(), 2);
    assert_eq!(out.checkpoints[1].last_seq, Some(1));

    // silence: due, but nothing to save
    for t in [310, 410, 510] {
        s.on_tick(t * MS, &mut out);
    }
    assert_eq!(out.checkpoints.len(), 2);
    // the first change after it is saved at once
    s.on_frame(&excited(2), 520 * MS, &mut out);
    s.on_tick(520 * MS, &mut out);
    assert_eq!(out.checkpoints.len(), 3);
    assert_eq!(out.checkpoints[2], s.estimator().checkpoint());
}

#[test]
fn without_a_checkpoint_path_nothing_is_checkpointed() {
    let settings = SessionSettings { deadline: DEADLINE, checkpoint_interval: None };
    let mut s = Session::new(estimator(), false, settings, 0);
    let mut out = Recorder::default();
    for k in 0..100u64 {
        s.on_frame(&excited(k), k * 20 * MS, &mut out);
        s.on_tick(k * 20 * MS, &mut out);
    }
    let summary = s.shutdown(0, &mut out).unwrap();
    assert!(out.checkpoints.is_empty() && out.finals.is_empty());
    assert_eq!(summary.counters.frames, 100);
}

#[test]
fn reset_sets_p_back_to_p0_and_is_checkpointed() {
    let mut s = session();
    let mut out = Recorder::default();
    for k in 0..500u64 {
        s.on_frame(&excited(k), k * 20 * MS, &mut out);
    }
    let p0 = RlsSettings::<2>::default().p0_diag;
    let p = *s.estimator().rls().covariance();
    assert!(p[(0, 0)] < p0[0] / 10.0, "converged: {p}");
    s.on_tick(10_000 * MS, &mut out);
    let saved = out.checkpoints.len();

    s.on_reset();
    let p = *s.estimator().rls().covariance();
    assert_eq!([p[(0, 0)], p[(1, 1)], p[(0, 1)], p[(1, 0)]], [p0[0], p0[1], 0.0, 0.0]);
    assert_eq!(s.estimator().counters().covariance_resets, 1);
    let e = s.on_frame(&excited(500), 10_010 * MS, &mut out);
    assert_eq!(e.counters.covariance_resets, 1);
    // the reset is a change of state: the next due checkpoint has it
    s.on_tick(10_200 * MS, &mut out);
    assert_eq!(out.checkpoints.len(), saved + 1);
}

#[test]
fn shutdown_submits_the_final_checkpoint_and_sums_up() {
    let settings = SessionSettings { deadline: DEADLINE, checkpoint_interval: Some(INTERVAL) };
    let mut s = Session::new(estimator(), true, settings, 0);
    let mut out = Recorder::default();
    for k in 0..50u64 {
        s.on_frame(&excited(k), k * 20 * MS, &mut out);
    }
    s.on_deadline();
    out.refuse = true;
    s.on_frame(&excited(60), 2_000 * MS, &mut out);
    let expect = s.estimator().checkpoint();
    let summary = s.shutdown(15, &mut out).unwrap();
    assert_eq!(out.finals, vec![expect]);
    assert_eq!(out.finals[0].last_seq, Some(60));
    assert!(summary.resumed);
    assert_eq!(summary.publish_failures, 1);
    assert_eq!(summary.counters.frames, 51);
    assert_eq!(summary.counters.lost_frames, 10);
    assert_eq!(summary.counters.deadline_misses, 1);
}

#[test]
fn a_failed_final_checkpoint_is_returned() {
    struct Full;
    impl Outputs for Full {
        type Error = String;
        fn publish(&mut self, _: &mut Estimate) -> Result<(), String> {
            Ok(())
        }
        fn submit_checkpoint(&mut self, _: Checkpoint<2>) {}
        fn final_checkpoint(&mut self, _: Checkpoint<2>) -> Result<(), CheckpointError> {
            Err(CheckpointError::Invalid { path: "x.ckpt".into(), reason: "disk full".into() })
        }
    }
    let s = session();
    assert!(s.shutdown(2, &mut Full).is_err());
}

#[test]
fn publish_failures_are_counted_and_logged_once_per_interval() {
    let mut s = session();
    let mut out = Recorder { refuse: true, ..Recorder::default() };
    let ((), text) = logs(|| {
        for k in 0..100u64 {
            s.on_frame(&excited(k), k * 20 * MS, &mut out);
        }
    });
    assert_eq!(s.publish_failures(), 100);
    assert_eq!(text.matches("estimate not published: no room in the outlet").count(), 1, "{text}");
    assert!(text.contains("times=1"), "{text}");
    let (_, text) = logs(|| s.on_frame(&excited(100), THROTTLE_NS + 1, &mut out));
    assert!(text.contains("times=100"), "the 99 held back and this one: {text}");
    // estimating goes on regardless
    assert_eq!(s.estimator().counters().frames, 101);
}

#[test]
fn a_full_buffer_is_taken_in_batches() {
    let mut s = session();
    let mut out = Recorder::default();
    let total = BATCH + BATCH / 2;
    let mut queue = Queue { frames: (0..total as u64).map(excited).collect(), error_after: false };
    let mut t = 0;
    let mut clock = || {
        t += MS;
        t
    };
    assert_eq!(
        s.take_frames(&mut queue, &mut out, &mut clock),
        Batch { frames: BATCH, full: true }
    );
    assert_eq!(out.published.len(), BATCH);
    let rest = s.take_frames(&mut queue, &mut out, &mut clock);
    assert_eq!(rest, Batch { frames: BATCH / 2, full: false });
    assert_eq!(s.take_frames(&mut queue, &mut out, &mut clock), Batch { frames: 0, full: false });
    // every frame once, in order, each stamped when it was taken
    assert!(out.published.iter().map(|e| e.seq).eq(0..total as u64));
    assert!(
        out.published
            .iter()
            .map(|e| e.stamps.frame_received_ns)
            .eq((1..=total as u64).map(|k| k * MS))
    );
    assert_eq!(s.estimator().counters().lost_frames, 0);
}

#[test]
fn a_receive_error_ends_the_batch_and_is_logged_throttled() {
    let mut s = session();
    let mut out = Recorder::default();
    let mut queue = Queue { frames: (0..3).map(excited).collect(), error_after: true };
    let ((), text) = logs(|| {
        let b = s.take_frames(&mut queue, &mut out, || 5 * MS);
        assert_eq!(b, Batch { frames: 3, full: false });
        for _ in 0..10 {
            s.on_receive_error(6 * MS, &"the segment is gone");
        }
    });
    assert_eq!(out.published.len(), 3);
    assert_eq!(text.matches("the segment is gone").count(), 1, "{text}");
    // the low-pwm frame of the synthetic motor is counted like any other
    s.on_frame(&frame(3, 0.01, 0.0), 7 * MS, &mut out);
    assert_eq!(s.estimator().counters().skipped_low_pwm, 1);
}
