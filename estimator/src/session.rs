//! The estimator process's state between two wake-ups, as named steps:
//! the process (`run`) wires iceoryx2 to them, and tests drive them
//! in-process with frames and a virtual clock.
//!
//! ```text
//!  wake ─┬─ frames ──▶ Session::take_frames ─▶ on_frame ─▶ Outputs::publish
//!        ├─ deadline ─▶ Session::on_deadline
//!        ├─ SIGUSR1 ──▶ Session::on_reset
//!        └─ always ───▶ Session::on_tick ──────────────▶ Outputs::submit_checkpoint
//!  SIGINT/SIGTERM ───▶ Session::shutdown ─────────────▶ Outputs::final_checkpoint
//! ```
//!
//! Every step takes the time from its caller (CLOCK_MONOTONIC in ns in the
//! process) and reaches the world only through [`Outputs`] and
//! [`FrameSource`]. Nothing here allocates on the frame path.

use core::fmt;
use std::time::Duration;

use shared::{Estimate, EstimatorCounters, Frame};

use crate::checkpoint::{Checkpoint, CheckpointError};
use crate::model::MotorEstimator;

/// Most frames taken per wake before shutdown and checkpoints are looked
/// at: a lossless (fast) run can keep the subscriber's buffer full.
pub const BATCH: usize = shared::ipc::SUBSCRIBER_BUFFER;

/// An error of a kind is logged at most once per this (ns), with how often
/// it happened since the last time.
pub const THROTTLE_NS: u64 = 10_000_000_000;

/// Periodic statistics (debug level) are logged once per this (ns).
pub const STATS_NS: u64 = 10_000_000_000;

/// Where a [`Session`]'s results go: estimates to the classifier,
/// checkpoints to disk.
pub trait Outputs {
    /// Why an estimate could not be published.
    type Error: fmt::Display;

    /// Publishes `estimate`, setting `stamps.estimate_published_ns` right
    /// before it leaves.
    fn publish(&mut self, estimate: &mut Estimate) -> Result<(), Self::Error>;

    /// Hands a periodic checkpoint over to be written, without waiting for
    /// the disk.
    fn submit_checkpoint(&mut self, checkpoint: Checkpoint<2>);

    /// Writes the last checkpoint of the run and waits until it is on disk.
    fn final_checkpoint(&mut self, checkpoint: Checkpoint<2>) -> Result<(), CheckpointError>;
}

/// Where frames come from.
pub trait FrameSource {
    /// Why a frame could not be taken.
    type Error: fmt::Display;

    /// The next frame waiting, if any; never blocks.
    fn receive(&mut self) -> Result<Option<Frame>, Self::Error>;
}

/// What a run did ([`Session::shutdown`]).
#[derive(Debug, Clone, Copy, PartialEq, Eq, Default)]
pub struct RunSummary {
    /// Counters at the end.
    pub counters: EstimatorCounters,
    /// Estimates that could not be published.
    pub publish_failures: u64,
    /// Whether it resumed from a checkpoint.
    pub resumed: bool,
}

/// What [`Session::new`] needs besides the estimator.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub struct SessionSettings {
    /// A wait longer than this without a frame is a deadline miss (period
    /// + tolerance); only for the log here, the caller's wait measures it.
    pub deadline: Duration,
    /// How often a changed state is checkpointed; `None`: no checkpoints
    /// at all (no path), not even a final one.
    pub checkpoint_interval: Option<Duration>,
}

/// What one [`Session::take_frames`] did.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub struct Batch {
    /// Frames taken.
    pub frames: usize,
    /// It stopped at [`BATCH`] frames: more may be waiting, so the caller
    /// should come back without waiting (after its other steps).
    pub full: bool,
}

/// Reports a kind of event at most once per [`THROTTLE_NS`], with how
/// often it happened since the last report.
#[derive(Debug, Clone, Copy, Default)]
struct Throttle {
    last_ns: Option<u64>,
    suppressed: u64,
}

impl Throttle {
    /// `Some(count since the last report)` when it is time to report.
    fn hit(&mut self, now_ns: u64, count: u64) -> Option<u64> {
        self.suppressed = self.suppressed.saturating_add(count);
        match self.last_ns {
            Some(last) if now_ns.saturating_sub(last) < THROTTLE_NS => None,
            _ => {
                self.last_ns = Some(now_ns);
                Some(std::mem::take(&mut self.suppressed))
            }
        }
    }
}

/// The live estimator between wake-ups: the [`MotorEstimator`], the
/// stream's state (first frame, streaming or in a gap), the checkpoint and
/// statistics schedules, and the throttles of the error logs.
#[derive(Debug)]
pub struct Session {
    estimator: MotorEstimator,
    resumed: bool,
    deadline: Duration,
    interval_ns: Option<u64>,
    next_checkpoint_ns: u64,
    checkpointed_generation: u64,
    next_stats_ns: u64,
    publish_failures: u64,
    publish_throttle: Throttle,
    loss_throttle: Throttle,
    receive_throttle: Throttle,
    /// A frame has come and no deadline has passed since.
    streaming: bool,
    seen_frame: bool,
    misses_in_gap: u64,
}

impl Session {
    /// A session starting at `now_ns` with `estimator` (fresh, or resumed
    /// from a checkpoint: `resumed`). The first checkpoint and statistics
    /// are due one interval after `now_ns`.
    pub fn new(
        estimator: MotorEstimator,
        resumed: bool,
        settings: SessionSettings,
        now_ns: u64,
    ) -> Self {
        let interval_ns =
            settings.checkpoint_interval.map(|d| u64::try_from(d.as_nanos()).unwrap_or(u64::MAX));
        Self {
            checkpointed_generation: estimator.generation(),
            estimator,
            resumed,
            deadline: settings.deadline,
            interval_ns,
            next_checkpoint_ns: now_ns.saturating_add(interval_ns.unwrap_or(u64::MAX)),
            next_stats_ns: now_ns.saturating_add(STATS_NS),
            publish_failures: 0,
            publish_throttle: Throttle::default(),
            loss_throttle: Throttle::default(),
            receive_throttle: Throttle::default(),
            streaming: false,
            seen_frame: false,
            misses_in_gap: 0,
        }
    }

    /// The estimator inside.
    pub fn estimator(&self) -> &MotorEstimator {
        &self.estimator
    }

    /// Estimates that could not be published so far.
    pub fn publish_failures(&self) -> u64 {
        self.publish_failures
    }

    /// Whether a frame has come and no deadline has passed since.
    pub fn streaming(&self) -> bool {
        self.streaming
    }

    /// One frame, received at `now_ns`: estimates, publishes (a failure is
    /// counted and logged, throttled), logs lost frames (a sequence gap,
    /// throttled), the first frame and the first after a gap. Returns the
    /// estimate as it was handed to `out`.
    pub fn on_frame<O: Outputs>(&mut self, frame: &Frame, now_ns: u64, out: &mut O) -> Estimate {
        let lost_before = self.estimator.counters().lost_frames;
        let mut estimate = self.estimator.on_frame(frame);
        estimate.stamps.frame_received_ns = now_ns;
        if let Err(e) = out.publish(&mut estimate) {
            self.publish_failures += 1;
            if let Some(n) = self.publish_throttle.hit(now_ns, 1) {
                tracing::error!(times = n, "estimate not published: {e}");
            }
        }
        let lost = estimate.counters.lost_frames - lost_before;
        if lost > 0
            && let Some(n) = self.loss_throttle.hit(now_ns, lost)
        {
            tracing::error!(
                lost = n,
                total = estimate.counters.lost_frames,
                seq = estimate.seq,
                "frames lost upstream (sequence gap)"
            );
        }
        if !self.seen_frame {
            self.seen_frame = true;
            tracing::info!(seq = frame.seq, "first frame");
        } else if !self.streaming {
            tracing::info!(seq = frame.seq, missed = self.misses_in_gap, "frames again");
        }
        self.streaming = true;
        self.misses_in_gap = 0;
        estimate
    }

    /// Takes the frames waiting in `source`, at most [`BATCH`], each
    /// through [`Session::on_frame`] with its time from `clock` (read
    /// right after the frame is taken). A receive error is logged
    /// (throttled) and ends the batch.
    pub fn take_frames<S: FrameSource, O: Outputs>(
        &mut self,
        source: &mut S,
        out: &mut O,
        mut clock: impl FnMut() -> u64,
    ) -> Batch {
        for taken in 0..BATCH {
            match source.receive() {
                Ok(Some(frame)) => {
                    let now = clock();
                    self.on_frame(&frame, now, out);
                }
                Ok(None) => return Batch { frames: taken, full: false },
                Err(e) => {
                    self.on_receive_error(clock(), &e);
                    return Batch { frames: taken, full: false };
                }
            }
        }
        Batch { frames: BATCH, full: true }
    }

    /// A deadline passed without a frame: a counted miss once the first
    /// frame has come (before it there is no period to miss); the first of
    /// a gap is logged.
    pub fn on_deadline(&mut self) {
        if !self.seen_frame {
            return;
        }
        self.estimator.count_deadline_miss();
        self.misses_in_gap += 1;
        if self.streaming {
            self.streaming = false;
            tracing::warn!(
                deadline_ms = self.deadline.as_secs_f64() * 1e3,
                "no frame by the deadline; counting deadline misses until frames come again"
            );
        }
    }

    /// Frames or their events could not be read: logged, throttled.
    pub fn on_receive_error(&mut self, now_ns: u64, e: &dyn fmt::Display) {
        if let Some(n) = self.receive_throttle.hit(now_ns, 1) {
            tracing::error!(times = n, "{e}");
        }
    }

    /// After every wake, at `now_ns`: a checkpoint when one is due (an
    /// interval since the last) and the state changed since the last, and
    /// the periodic statistics.
    pub fn on_tick<O: Outputs>(&mut self, now_ns: u64, out: &mut O) {
        if let Some(interval) = self.interval_ns
            && now_ns >= self.next_checkpoint_ns
            && self.estimator.generation() != self.checkpointed_generation
        {
            out.submit_checkpoint(self.estimator.checkpoint());
            self.checkpointed_generation = self.estimator.generation();
            self.next_checkpoint_ns = now_ns.saturating_add(interval);
        }
        if now_ns >= self.next_stats_ns {
            self.next_stats_ns = now_ns.saturating_add(STATS_NS);
            let c = self.estimator.counters();
            let theta = self.estimator.rls().theta();
            tracing::debug!(
                frames = c.frames,
                updates = c.updates,
                skipped_low_pwm = c.skipped_low_pwm,
                skipped_low_excitation = c.skipped_low_excitation,
                gated_implausible = c.gated_implausible,
                gated_innovation = c.gated_innovation,
                lost_frames = c.lost_frames,
                deadline_misses = c.deadline_misses,
                covariance_resets = c.covariance_resets,
                trace_clamps = c.trace_clamps,
                publish_failures = self.publish_failures,
                r_ohm = theta[0],
                ke_v_per_rpm = theta[1],
                excitation = self.estimator.rls().excitation(),
                "stats"
            );
        }
    }

    /// On command (SIGUSR1): P back to P0.
    pub fn on_reset(&mut self) {
        self.estimator.reset_covariance();
        tracing::info!("SIGUSR1: P reset to P0");
    }

    /// The end of the run (`signal`: the one that asked for it, 0 if none):
    /// logs the counters, writes the final checkpoint (if checkpoints are
    /// on) and says what the run did.
    pub fn shutdown<O: Outputs>(
        self,
        signal: i32,
        out: &mut O,
    ) -> Result<RunSummary, CheckpointError> {
        let counters = *self.estimator.counters();
        tracing::info!(
            signal,
            frames = counters.frames,
            updates = counters.updates,
            skipped_low_pwm = counters.skipped_low_pwm,
            skipped_low_excitation = counters.skipped_low_excitation,
            gated_implausible = counters.gated_implausible,
            gated_innovation = counters.gated_innovation,
            lost_frames = counters.lost_frames,
            deadline_misses = counters.deadline_misses,
            covariance_resets = counters.covariance_resets,
            trace_clamps = counters.trace_clamps,
            publish_failures = self.publish_failures,
            rejected_non_finite = self.estimator.rejected_non_finite(),
            "estimator stopping"
        );
        if self.interval_ns.is_some() {
            out.final_checkpoint(self.estimator.checkpoint())?;
        }
        Ok(RunSummary { counters, publish_failures: self.publish_failures, resumed: self.resumed })
    }
}
