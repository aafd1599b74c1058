//! The estimator process: `fdi/<instance>/frames` in, one estimate per frame
//! out on `fdi/<instance>/estimates`, woken by the frame event with a
//! deadline of period + tolerance, so a frame that has not come by then is
//! a counted miss. No polling: the loop sleeps in one `ppoll(2)` on the
//! frame listener's socket until a frame, a deadline or a signal.
//!
//! [`run`] is only the wiring: the steps (frame, deadline, tick, reset,
//! shutdown) are [`Session`]'s, with iceoryx2 and the checkpoint thread
//! behind its [`Outputs`] and [`FrameSource`].
//!
//! A frame costs three system calls: the `ppoll` that wakes on it, the
//! `recvfrom` that consumes its notification, and the `sendto` that
//! notifies the classifier of the estimate. The frame and the estimate
//! themselves go through shared memory.
//!
//! SIGINT / SIGTERM end it (within one deadline, since the handler is
//! installed without `SA_RESTART` and interrupts the wait) after a final
//! checkpoint; SIGUSR1 resets P to P0.

use std::path::{Path, PathBuf};
use std::sync::atomic::{AtomicBool, Ordering};
use std::time::Duration;

use iceoryx2::prelude::*;
use runtime::Realtime;
use shared::{Delivery, Estimate, EstimatorCounters, Frame, Inlet, IpcError, Outlet, topic};

use crate::checkpoint::{Checkpoint, CheckpointError, CheckpointWriter, Identity};
use crate::config::Config;
use crate::model::{MotorEstimator, SettingsError};
use crate::session::{FrameSource, Outputs, Session, SessionSettings};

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
    /// The frame listener could not be waited on.
    #[error(
        "waiting for frames: {what} failed ({detail}); check /dev/shm and the process's file limits"
    )]
    Wait {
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
    Lock(#[from] runtime::LockError),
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
    path: Option<&Path>,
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

fn wait_err(what: &'static str, e: impl core::fmt::Display) -> RunError {
    RunError::Wait { what, detail: e.to_string() }
}

/// The estimator's side of iceoryx2 for a [`Session`]: estimates to the
/// outlet, checkpoints to the writer thread.
struct Live<'a> {
    outlet: &'a Outlet<Estimate>,
    writer: Option<CheckpointWriter<2>>,
    path: Option<&'a Path>,
}

impl Outputs for Live<'_> {
    type Error = IpcError;

    fn publish(&mut self, estimate: &mut Estimate) -> Result<(), IpcError> {
        estimate.stamps.estimate_published_ns = shared::monotonic_ns();
        self.outlet.send(*estimate).map(drop)
    }

    fn submit_checkpoint(&mut self, checkpoint: Checkpoint<2>) {
        if let Some(writer) = &self.writer {
            writer.submit(checkpoint);
        }
    }

    fn final_checkpoint(&mut self, checkpoint: Checkpoint<2>) -> Result<(), CheckpointError> {
        if let Some(writer) = self.writer.take() {
            writer.finish(Some(checkpoint))?;
            if let Some(path) = self.path {
                tracing::info!(path = %path.display(), "checkpoint written");
            }
        }
        Ok(())
    }
}

/// Frames from the inlet, copied out of shared memory (the sample is
/// returned at once).
struct Frames<'a>(&'a Inlet<Frame>);

impl FrameSource for Frames<'_> {
    type Error = IpcError;

    fn receive(&mut self) -> Result<Option<Frame>, IpcError> {
        Ok(self.0.receive()?.map(|sample| *sample.payload()))
    }
}

/// Why the frame wait returned.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
enum Woke {
    /// The frame listener has a notification.
    Event,
    /// The deadline passed without one.
    Deadline,
    /// A signal interrupted the wait.
    Interrupted,
}

/// Blocks on the frame listener's socket with a deadline of period +
/// tolerance that restarts at every notification: one `ppoll(2)` per wake.
///
/// It is what an iceoryx2 WaitSet with the listener attached as a deadline
/// does, without the WaitSet's costs on every wake: its `fcntl(F_GETFD)`
/// on each ready descriptor, two heap allocations and its deadline queue.
/// The notification is left for [`Inlet::drain_events`] to consume, as with
/// the WaitSet (the socket stays readable until then).
struct FrameWait<'a> {
    _listener: &'a iceoryx2::port::listener::Listener<ipc::Service>,
    fd: libc::c_int,
    deadline_ns: u64,
    next_deadline_ns: u64,
}

impl<'a> FrameWait<'a> {
    fn new(
        listener: &'a iceoryx2::port::listener::Listener<ipc::Service>,
        deadline: Duration,
    ) -> Self {
        // SAFETY: the descriptor belongs to `listener`, which this borrows
        // for as long as the descriptor is used.
        let fd = unsafe { listener.file_descriptor().native_handle() };
        let deadline_ns = u64::try_from(deadline.as_nanos()).unwrap_or(u64::MAX);
        Self {
            _listener: listener,
            fd,
            deadline_ns,
            next_deadline_ns: shared::monotonic_ns().saturating_add(deadline_ns),
        }
    }

    /// The deadline starts again from `now_ns`.
    fn restart(&mut self, now_ns: u64) {
        self.next_deadline_ns = now_ns.saturating_add(self.deadline_ns);
    }

    /// Waits; returns why, and the time of the wake (ns).
    fn wait(&mut self) -> Result<(Woke, u64), RunError> {
        let left = self.next_deadline_ns.saturating_sub(shared::monotonic_ns());
        let timeout = libc::timespec {
            tv_sec: (left / 1_000_000_000) as libc::time_t,
            tv_nsec: (left % 1_000_000_000) as libc::c_long,
        };
        let mut pfd = libc::pollfd { fd: self.fd, events: libc::POLLIN, revents: 0 };
        // SAFETY: one valid pollfd, a valid timespec, no signal mask.
        let rc = unsafe { libc::ppoll(&mut pfd, 1, &timeout, std::ptr::null()) };
        let now = shared::monotonic_ns();
        if rc > 0 {
            // anything but "readable" (an error, a hang-up, a closed
            // descriptor) would wake it at once, forever: give up instead
            if pfd.revents != libc::POLLIN {
                return Err(wait_err("ppoll", format_args!("revents {:#x}", pfd.revents)));
            }
            self.restart(now);
            Ok((Woke::Event, now))
        } else if rc == 0 {
            // one miss per wake, the next a deadline later
            self.next_deadline_ns = self.next_deadline_ns.saturating_add(self.deadline_ns);
            if self.next_deadline_ns <= now {
                self.restart(now);
            }
            Ok((Woke::Deadline, now))
        } else {
            let e = std::io::Error::last_os_error();
            if e.kind() == std::io::ErrorKind::Interrupted {
                Ok((Woke::Interrupted, now))
            } else {
                Err(wait_err("ppoll", e))
            }
        }
    }
}

/// Runs the estimator process until SIGINT / SIGTERM or
/// [`shared::shutdown::request`]. Writes a final checkpoint and returns
/// what it did.
///
/// Subscribes `fdi/<instance>/frames` and publishes one
/// [`Estimate`] per frame on `fdi/<instance>/estimates`, with the frame's
/// stamps and `estimate_published_ns` taken right before the send. It
/// sleeps on the frame listener with a deadline of period + tolerance: a
/// wake without a frame is a counted deadline miss (counted once the first
/// frame has come). No polling, and nothing allocated per frame. SIGINT /
/// SIGTERM interrupt the wait (the handler has no `SA_RESTART`), so it
/// stops within one deadline; SIGUSR1 resets P to P0. Checkpoints (if a
/// path is set) are written on their own thread every
/// [`RunOptions::checkpoint_interval`] while the state changes, and once
/// more on exit. The steps themselves are [`Session`]'s.
pub fn run(opts: &RunOptions) -> Result<RunSummary, RunError> {
    opts.config.validate()?;
    let timing = opts.config.timing()?;
    // One estimator per instance, before anything is read or published.
    let _lock = runtime::InstanceLock::acquire(&opts.instance, "estimator")?;
    shared::shutdown::install()
        .map_err(|source| RunError::Setup { what: "install the SIGINT/SIGTERM handler", source })?;
    install_reset_signal()
        .map_err(|source| RunError::Setup { what: "install the SIGUSR1 handler", source })?;

    if let Some(path) = &opts.checkpoint {
        let dir = match path.parent() {
            Some(d) if !d.as_os_str().is_empty() => d,
            _ => Path::new("."),
        };
        if !dir.is_dir() {
            return Err(RunError::CheckpointDir(dir.to_owned()));
        }
    }
    let identity = opts.identity();
    let (estimator, resumed) =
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
    let inlet = Inlet::<Frame>::open(&node, &opts.instance, topic::FRAMES)?;
    let outlet = Outlet::<Estimate>::open(&node, &opts.instance, topic::ESTIMATES, opts.delivery)?;
    let deadline = timing.period + timing.deadline_tolerance;
    let mut wait = FrameWait::new(inlet.listener(), deadline);

    // Last, from this thread: the checkpoint thread is already running and
    // keeps normal priority; the ports and segments are mapped.
    apply_realtime(&opts.config.estimator.realtime);
    let mut watchdog = runtime::supervisor::Watchdog::from_env();
    runtime::supervisor::ready(&format!("{} → {}", inlet.name(), outlet.name()));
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

    let settings = SessionSettings {
        deadline,
        checkpoint_interval: opts.checkpoint.as_ref().map(|_| opts.checkpoint_interval),
    };
    let mut session = Session::new(estimator, resumed, settings, shared::monotonic_ns());
    let mut out = Live { outlet: &outlet, writer, path: opts.checkpoint.as_deref() };
    let mut frames = Frames(&inlet);
    let mut backlog = false; // the last batch stopped at BATCH
    while !shared::shutdown::requested() {
        let (woke, now) = if backlog {
            // frames are flowing: no deadline passes while they are taken
            let now = shared::monotonic_ns();
            wait.restart(now);
            (Woke::Event, now)
        } else {
            wait.wait()?
        };
        watchdog.tick(now);
        if RESET_REQUESTED.load(Ordering::Relaxed) && RESET_REQUESTED.swap(false, Ordering::SeqCst)
        {
            session.on_reset();
        }
        if woke == Woke::Deadline {
            session.on_deadline();
        }
        // Look for samples on a deadline wake too: a sample published between
        // the creation of our subscriber and of our listener has no event.
        backlog = false;
        if woke != Woke::Interrupted {
            // Consume the notifications first, then every sample: a sample
            // that lands in between leaves its notification for the next wake.
            if woke == Woke::Event
                && let Err(e) = inlet.drain_events()
            {
                session.on_receive_error(now, &e);
            }
            backlog = session.take_frames(&mut frames, &mut out, shared::monotonic_ns).full;
        }
        session.on_tick(shared::monotonic_ns(), &mut out);
    }

    runtime::supervisor::stopping();
    session.shutdown(shared::shutdown::signal(), &mut out).map_err(RunError::FinalCheckpoint)
}
