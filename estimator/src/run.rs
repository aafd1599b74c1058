//! The estimator process: `fdi/<instance>/frames` in, one estimate per frame
//! out on `fdi/<instance>/estimates`, woken by the frame event with an
//! iceoryx2 [`WaitSet`] deadline of period + tolerance, so a frame that has
//! not come by then is a counted miss. No polling: the loop sleeps in the
//! WaitSet until a frame, a deadline or a signal.
//!
//! SIGINT / SIGTERM end it (within one deadline, since the handler is
//! installed without `SA_RESTART` and interrupts the wait) after a final
//! checkpoint; SIGUSR1 resets P to P0.

use std::path::PathBuf;
use std::sync::atomic::{AtomicBool, Ordering};
use std::time::Duration;

use iceoryx2::prelude::*;
use shared::{
    Delivery, Estimate, EstimatorCounters, Frame, Inlet, IpcError, Outlet, Realtime, Topic,
};

use crate::checkpoint::{Checkpoint, CheckpointError, CheckpointWriter, Identity};
use crate::config::Config;
use crate::model::{MotorEstimator, SettingsError};

/// Everything [`run`] needs; [`RunOptions::from_config`] fills it from a
/// config file, and command-line flags override fields after that.
#[derive(Debug, Clone)]
pub struct RunOptions {
    /// Instance name: services `fdi/<instance>/…`. By default, `motor0`.
    pub instance: String,
    /// Publisher back-pressure. By default, [`Delivery::RealTime`].
    pub delivery: Delivery,
    /// Estimator tables of the config file.
    pub config: Config,
    /// Checkpoint file, if any. By default, `[estimator] checkpoint`.
    pub checkpoint: Option<PathBuf>,
    /// Checkpoint interval. By default, `[estimator] checkpoint_interval_ms`.
    pub checkpoint_interval: Duration,
}

impl RunOptions {
    /// What this run's checkpoints are valid for.
    pub fn identity(&self) -> Identity {
        let mut id =
            Identity::new(&self.instance, self.config.motor.v_supply, &self.config.scaling);
        id.model = crate::checkpoint::model_id(self.config.motor.thermal_model).to_owned();
        id
    }
}

impl RunOptions {
    /// Options from the config tables, instance `motor0`, real-time delivery.
    pub fn from_config(config: Config) -> Result<Self, SettingsError> {
        config.validate()?;
        let timing = config.timing()?;
        Ok(Self {
            instance: shared::DEFAULT_INSTANCE.to_owned(),
            delivery: Delivery::RealTime,
            checkpoint: config.estimator.checkpoint.clone(),
            checkpoint_interval: timing.checkpoint_interval,
            config,
        })
    }
}

/// Why the estimator process stopped early or could not stop cleanly.
#[derive(Debug, thiserror::Error)]
pub enum RunError {
    /// Bad settings.
    #[error(transparent)]
    Settings(#[from] SettingsError),
    /// iceoryx2 could not be set up or failed.
    #[error(transparent)]
    Ipc(#[from] IpcError),
    /// The WaitSet could not be made or waited on.
    #[error(
        "iceoryx2 WaitSet: {what} failed ({detail}); check /dev/shm and the process's file limits"
    )]
    WaitSet {
        /// What was being done.
        what: &'static str,
        /// iceoryx2's error.
        detail: String,
    },
    /// A signal handler or thread could not be set up.
    #[error("cannot {what} ({source})")]
    Setup {
        /// What was being done.
        what: &'static str,
        /// Why.
        source: std::io::Error,
    },
    /// The checkpoint's directory does not exist.
    #[error("checkpoint directory {} does not exist; create it or choose another --checkpoint", .0.display())]
    CheckpointDir(PathBuf),
    /// The final checkpoint could not be written.
    #[error("{0}; the estimate of this run is not saved")]
    FinalCheckpoint(CheckpointError),
    /// Another estimator runs this instance.
    #[error(transparent)]
    Lock(#[from] shared::LockError),
}

/// What a run did.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Default)]
pub struct RunSummary {
    /// Counters at the end.
    pub counters: EstimatorCounters,
    /// Estimates that could not be published.
    pub publish_failures: u64,
    /// Whether it resumed from a checkpoint.
    pub resumed: bool,
}

static RESET_REQUESTED: AtomicBool = AtomicBool::new(false);

extern "C" fn on_sigusr1(_: libc::c_int) {
    RESET_REQUESTED.store(true, Ordering::SeqCst);
}

fn install_reset_signal() -> std::io::Result<()> {
    shared::shutdown::install_handler(libc::SIGUSR1, on_sigusr1)
}

fn apply_realtime(rt: &Realtime) {
    for warning in rt.apply() {
        tracing::warn!("{warning}");
    }
}

/// Makes the estimator and resumes it from `path` if that holds a valid
/// checkpoint for `identity` made with this run's λ. A missing file starts
/// fresh; a damaged one, or one of another instance, model, supply,
/// scaling or λ, starts fresh with one warning (it is overwritten later).
pub fn resume_or_fresh(
    config: &Config,
    path: Option<&std::path::Path>,
    identity: &Identity,
) -> Result<(MotorEstimator, bool), SettingsError> {
    let mut estimator = MotorEstimator::new(config.rls(), config.model())?;
    let Some(path) = path else {
        return Ok((estimator, false));
    };
    let cold = |why: &str| {
        tracing::warn!("checkpoint {}: {why}; cold start (it will be overwritten)", path.display());
    };
    match Checkpoint::<2>::load(path) {
        Ok(None) => {
            tracing::info!(path = %path.display(), "no checkpoint yet; starting from θ0, P0");
            Ok((estimator, false))
        }
        Err(e) => {
            tracing::warn!("{e}; cold start (it will be overwritten)");
            Ok((estimator, false))
        }
        Ok(Some((cp, found))) => {
            let lambda = config.rls().forgetting_factor;
            if let Some(why) = found.mismatch(identity) {
                cold(&why);
            } else if cp.forgetting_factor != lambda {
                cold(&format!(
                    "it was made with λ = {}, this run uses λ = {lambda}",
                    cp.forgetting_factor
                ));
            } else if let Err(e) = estimator.resume(&cp) {
                cold(&format!("refused ({e})"));
            } else {
                let theta = estimator.rls().theta();
                tracing::info!(
                    path = %path.display(),
                    r_ohm = theta[0],
                    ke_v_per_rpm = theta[1],
                    lifetime_updates = cp.state.lifetime_updates,
                    "warm start: resumed from checkpoint"
                );
                return Ok((estimator, true));
            }
            Ok((estimator, false))
        }
    }
}

/// Logs `what` at most once per interval, with how often it happened.
#[derive(Debug)]
struct Throttle {
    last_ns: u64,
    suppressed: u64,
}

const THROTTLE_NS: u64 = 10_000_000_000;
const STATS_NS: u64 = 10_000_000_000;
/// Most frames taken per wake before shutdown and checkpoints are looked at.
const BATCH: usize = shared::ipc::SUBSCRIBER_BUFFER;

impl Throttle {
    fn new() -> Self {
        Self { last_ns: 0, suppressed: 0 }
    }

    /// `Some(count since the last report)` when it is time to report.
    fn hit(&mut self, now_ns: u64, count: u64) -> Option<u64> {
        self.suppressed += count;
        if self.last_ns == 0 || now_ns.saturating_sub(self.last_ns) >= THROTTLE_NS {
            self.last_ns = now_ns;
            Some(std::mem::take(&mut self.suppressed))
        } else {
            None
        }
    }
}

fn waitset_err(what: &'static str, e: impl core::fmt::Debug) -> RunError {
    RunError::WaitSet { what, detail: format!("{e:?}") }
}

/// Runs the estimator process until SIGINT / SIGTERM or
/// [`shared::shutdown::request`]. Writes a final checkpoint and returns
/// what it did.
///
/// Subscribes `fdi/<instance>/frames` and publishes one
/// [`Estimate`] per frame on `fdi/<instance>/estimates`, with the frame's
/// stamps and `estimate_published_ns` taken right before the send. It
/// sleeps in an iceoryx2 [`WaitSet`] with a deadline of period + tolerance
/// on the frame listener: a wake without a frame is a counted deadline miss
/// (counted once the first frame has come). No polling, and nothing of its
/// own allocated per frame. SIGINT / SIGTERM interrupt the wait (the
/// handler has no `SA_RESTART`), so it stops within one deadline; SIGUSR1
/// resets P to P0. Checkpoints (if a path is set) are written on their own
/// thread every [`RunOptions::checkpoint_interval`] while the state
/// changes, and once more on exit.
pub fn run(opts: &RunOptions) -> Result<RunSummary, RunError> {
    opts.config.validate()?;
    let timing = opts.config.timing()?;
    // One estimator per instance, before anything is read or published.
    let _lock = shared::InstanceLock::acquire(&opts.instance, "estimator")?;
    shared::shutdown::install()
        .map_err(|source| RunError::Setup { what: "install the SIGINT/SIGTERM handler", source })?;
    install_reset_signal()
        .map_err(|source| RunError::Setup { what: "install the SIGUSR1 handler", source })?;

    if let Some(path) = &opts.checkpoint {
        let dir = match path.parent() {
            Some(d) if !d.as_os_str().is_empty() => d,
            _ => std::path::Path::new("."),
        };
        if !dir.is_dir() {
            return Err(RunError::CheckpointDir(dir.to_owned()));
        }
    }
    let identity = opts.identity();
    let (mut estimator, resumed) =
        resume_or_fresh(&opts.config, opts.checkpoint.as_deref(), &identity)?;
    let writer = match &opts.checkpoint {
        Some(path) => {
            Some(CheckpointWriter::<2>::spawn(path.clone(), identity).map_err(|source| {
                RunError::Setup { what: "start the checkpoint thread", source }
            })?)
        }
        None => None,
    };

    let node = shared::ipc::node("estimator")?;
    let inlet = Inlet::<Frame>::open(&node, &opts.instance, Topic::Frames)?;
    let outlet = Outlet::<Estimate>::open(&node, &opts.instance, Topic::Estimates, opts.delivery)?;
    let waitset = WaitSetBuilder::new()
        .signal_handling_mode(SignalHandlingMode::Disabled)
        .create::<ipc::Service>()
        .map_err(|e| waitset_err("create", e))?;
    let deadline = timing.period + timing.deadline_tolerance;
    let guard = waitset
        .attach_deadline(inlet.listener(), deadline)
        .map_err(|e| waitset_err("attach the frame listener", e))?;

    // Last, from this thread: the checkpoint thread is already running and
    // keeps normal priority; the ports and segments are mapped.
    apply_realtime(&opts.config.estimator.realtime);
    let mut watchdog = shared::supervisor::Watchdog::from_env();
    shared::supervisor::ready(&format!("{} → {}", inlet.name(), outlet.name()));
    tracing::info!(
        instance = %opts.instance,
        frames = inlet.name(),
        estimates = outlet.name(),
        deadline_ms = deadline.as_secs_f64() * 1e3,
        lossless = opts.delivery == Delivery::Lossless,
        checkpoint = ?opts.checkpoint,
        resumed,
        "estimator running"
    );

    let interval_ns = u64::try_from(opts.checkpoint_interval.as_nanos()).unwrap_or(u64::MAX);
    let mut next_checkpoint_ns = shared::monotonic_ns().saturating_add(interval_ns);
    let mut next_stats_ns = shared::monotonic_ns().saturating_add(STATS_NS);
    let mut checkpointed_generation = estimator.generation();
    let mut publish_failures = 0u64;
    let mut publish_throttle = Throttle::new();
    let mut loss_throttle = Throttle::new();
    let mut receive_throttle = Throttle::new();
    let mut streaming = false; // a frame has come and no deadline has passed since
    let mut seen_frame = false;
    let mut misses_in_gap = 0u64;

    let mut backlog = false; // the last batch stopped at BATCH with samples left
    while !shared::shutdown::requested() {
        let mut event = backlog;
        let mut missed = false;
        if !backlog {
            let result = waitset.wait_and_process_once(|id| {
                if id.has_event_from(&guard) {
                    event = true;
                } else if id.has_missed_deadline(&guard) {
                    missed = true;
                }
                CallbackProgression::Continue
            });
            if let Err(e) = result {
                return Err(waitset_err("wait", e));
            }
        }
        backlog = false;
        watchdog.tick(shared::monotonic_ns());
        if RESET_REQUESTED.swap(false, Ordering::SeqCst) {
            estimator.reset_covariance();
            tracing::info!("SIGUSR1: P reset to P0");
        }

        if missed && seen_frame {
            // Before the first frame there is no period to miss.
            estimator.count_deadline_miss();
            misses_in_gap += 1;
            if streaming {
                streaming = false;
                tracing::warn!(
                    deadline_ms = deadline.as_secs_f64() * 1e3,
                    "no frame by the deadline; counting deadline misses until frames come again"
                );
            }
        }

        // Look for samples on a deadline wake too: a sample published between
        // the creation of our subscriber and of our listener has no event.
        if event || missed {
            // Consume the notifications first, then every sample: a sample
            // that lands in between leaves its notification for the next wake.
            if event && let Err(e) = inlet.drain_events() {
                tracing::error!("{e}");
            }
            for taken in 1..=BATCH {
                let mut frame = match inlet.receive() {
                    Ok(Some(sample)) => *sample.payload(),
                    Ok(None) => break,
                    Err(e) => {
                        if let Some(n) = receive_throttle.hit(shared::monotonic_ns(), 1) {
                            tracing::error!(times = n, "{e}");
                        }
                        break;
                    }
                };
                frame.stamps.frame_received_ns = shared::monotonic_ns();
                let lost_before = estimator.counters().lost_frames;
                let mut estimate = estimator.on_frame(&frame);
                tracing::trace!(
                    seq = estimate.seq,
                    r_ohm = estimate.r_ohm,
                    ke_v_per_rpm = estimate.ke_v_per_rpm,
                    updated = estimate.updated,
                    "estimate"
                );
                estimate.stamps.estimate_published_ns = shared::monotonic_ns();
                if let Err(e) = outlet.send(estimate) {
                    publish_failures += 1;
                    if let Some(n) = publish_throttle.hit(estimate.stamps.estimate_published_ns, 1)
                    {
                        tracing::error!(times = n, "estimate not published: {e}");
                    }
                }
                let lost = estimate.counters.lost_frames - lost_before;
                if lost > 0
                    && let Some(n) = loss_throttle.hit(estimate.stamps.estimate_published_ns, lost)
                {
                    tracing::error!(
                        lost = n,
                        total = estimate.counters.lost_frames,
                        seq = estimate.seq,
                        "frames lost upstream (sequence gap)"
                    );
                }
                if !seen_frame {
                    seen_frame = true;
                    tracing::info!(seq = frame.seq, "first frame");
                } else if !streaming {
                    tracing::info!(seq = frame.seq, missed = misses_in_gap, "frames again");
                }
                streaming = true;
                misses_in_gap = 0;
                // Fast mode can keep the buffer full: go round the loop so that
                // shutdown and checkpoints are seen, without waiting.
                backlog = taken == BATCH;
            }
        }
        let now = shared::monotonic_ns();
        if let Some(writer) = &writer
            && now >= next_checkpoint_ns
            && estimator.generation() != checkpointed_generation
        {
            writer.submit(estimator.checkpoint());
            checkpointed_generation = estimator.generation();
            next_checkpoint_ns = now.saturating_add(interval_ns);
        }
        if now >= next_stats_ns {
            next_stats_ns = now.saturating_add(STATS_NS);
            let c = estimator.counters();
            let theta = estimator.rls().theta();
            tracing::debug!(
                frames = c.frames,
                updates = c.updates,
                skipped_low_pwm = c.skipped_low_pwm,
                skipped_low_excitation = c.skipped_low_excitation,
                lost_frames = c.lost_frames,
                deadline_misses = c.deadline_misses,
                covariance_resets = c.covariance_resets,
                trace_clamps = c.trace_clamps,
                publish_failures,
                r_ohm = theta[0],
                ke_v_per_rpm = theta[1],
                excitation = estimator.rls().excitation(),
                "stats"
            );
        }
    }

    drop(guard);
    shared::supervisor::stopping();
    let counters = *estimator.counters();
    let signal = shared::shutdown::signal();
    tracing::info!(
        signal,
        frames = counters.frames,
        updates = counters.updates,
        skipped_low_pwm = counters.skipped_low_pwm,
        skipped_low_excitation = counters.skipped_low_excitation,
        lost_frames = counters.lost_frames,
        deadline_misses = counters.deadline_misses,
        covariance_resets = counters.covariance_resets,
        trace_clamps = counters.trace_clamps,
        publish_failures,
        rejected_non_finite = estimator.rejected_non_finite(),
        "estimator stopping"
    );
    if let Some(writer) = writer {
        writer.finish(Some(estimator.checkpoint())).map_err(RunError::FinalCheckpoint)?;
        if let Some(path) = &opts.checkpoint {
            tracing::info!(path = %path.display(), "checkpoint written");
        }
    }
    Ok(RunSummary { counters, publish_failures, resumed })
}
