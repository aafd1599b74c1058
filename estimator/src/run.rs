//! The estimator process: `fdi/<instance>/frames` in, one estimate per frame
//! out on `fdi/<instance>/estimates`, woken by the frame event with a
//! deadline of period + tolerance, so a frame that has not come by then is
//! a counted miss. No polling: the loop sleeps in one `ppoll(2)`
//! ([`runtime::wait::Wait`]) on the frame listener's socket until a frame,
//! a deadline or a signal.
//!
//! [`run`] is only the wiring: the skeleton (lock, signals, node, real time
//! last, READY, watchdog, STOPPING) is [`runtime::Process`]'s, the steps
//! (frame, deadline, tick, reset, shutdown) are [`Session`]'s, with iceoryx2
//! and the checkpoint thread behind its [`Outputs`] and [`FrameSource`].
//! [`main`] is the binary's: configuration, [`resolve`](crate::resolve), run.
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

use runtime::Process;
use runtime::args::EstimatorArgs;
use runtime::process::StartError;
use runtime::wait::{Wait, WaitError, Woke};
use shared::{Delivery, Estimate, Frame, Inlet, IpcError, Outlet, topic};

use crate::checkpoint::{Checkpoint, CheckpointError, CheckpointWriter, Identity};
use crate::config::{RunOptions, resolve};
use crate::model::{MotorEstimator, Settings, SettingsError};
use crate::session::{FrameSource, Outputs, RunSummary, Session, SessionSettings};

/// Why the estimator process stopped early or could not stop cleanly.
#[derive(Debug, thiserror::Error)]
pub enum RunError {
    /// Bad settings.
    #[error(transparent)]
    Settings(#[from] SettingsError),
    /// Another estimator runs this instance, or the process could not start.
    #[error(transparent)]
    Start(#[from] StartError),
    /// iceoryx2 could not be set up or failed.
    #[error(transparent)]
    Ipc(#[from] IpcError),
    /// The frame listener could not be waited on.
    #[error(transparent)]
    Wait(#[from] WaitError),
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
}

static RESET_REQUESTED: AtomicBool = AtomicBool::new(false);

extern "C" fn on_sigusr1(_: libc::c_int) {
    RESET_REQUESTED.store(true, Ordering::SeqCst);
}

/// Makes the estimator and resumes it from `path` if that holds a valid
/// checkpoint for `identity` made with this run's λ. A missing file starts
/// fresh; a damaged one, or one of another instance, model, supply,
/// scaling or λ, starts fresh with one warning (it is overwritten later).
pub fn resume_or_fresh(
    settings: &Settings,
    path: Option<&Path>,
    identity: &Identity,
) -> Result<(MotorEstimator, bool), SettingsError> {
    let mut estimator = MotorEstimator::new(*settings)?;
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
            let lambda = settings.rls.forgetting_factor;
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

/// The `estimator` process of the command line `args`: its configuration
/// ([`runtime::config::load_for`]), its state directory, [`resolve`], then
/// [`run`].
pub fn main(args: &EstimatorArgs) -> anyhow::Result<()> {
    shared::ipc::validate_instance(&args.common.instance)?;
    let file = runtime::config::load_for(&args.common.instance, args.common.config.as_deref())?;
    let state_dir =
        runtime::state::resolve(&args.common.instance, args.common.state_dir.as_deref())?;
    run(&resolve(&file, args, &state_dir)?)?;
    Ok(())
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
    opts.settings.validate()?;
    // One estimator per instance, before anything is read or published.
    let mut process = Process::start("estimator", &opts.instance)?;
    shared::shutdown::install_handler(libc::SIGUSR1, on_sigusr1)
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
        resume_or_fresh(&opts.settings, opts.checkpoint.as_deref(), &identity)?;
    let writer = match &opts.checkpoint {
        Some(path) => {
            Some(CheckpointWriter::<2>::spawn(path.clone(), identity).map_err(|source| {
                RunError::Setup { what: "start the checkpoint thread", source }
            })?)
        }
        None => None,
    };

    let inlet = Inlet::<Frame>::open(process.node(), &opts.instance, topic::FRAMES)?;
    let outlet =
        Outlet::<Estimate>::open(process.node(), &opts.instance, topic::ESTIMATES, opts.delivery)?;
    let deadline = opts.deadline();
    let mut wait = Wait::on([inlet.listener()]).with_deadline(deadline, shared::monotonic_ns());
    // Last, from this thread: the checkpoint thread is already running and
    // keeps normal priority; the ports and segments are mapped.
    process.ready(&opts.realtime, &format!("{} → {}", inlet.name(), outlet.name()));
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
    let session = Session::new(estimator, resumed, settings, shared::monotonic_ns());
    let mut out = Live { outlet: &outlet, writer, path: opts.checkpoint.as_deref() };
    serve(&mut process, &mut wait, &inlet, session, &mut out)
}

/// The loop: one wait, then the session's steps for what woke it, until a
/// stop is asked; then the session's shutdown (the final checkpoint).
fn serve(
    process: &mut Process,
    wait: &mut Wait<'_, 1>,
    inlet: &Inlet<Frame>,
    mut session: Session,
    out: &mut Live<'_>,
) -> Result<RunSummary, RunError> {
    let mut frames = Frames(inlet);
    let mut backlog = false; // the last batch stopped at BATCH
    while process.running() {
        let woke = if backlog {
            // frames are flowing: no deadline passes while they are taken
            let now_ns = shared::monotonic_ns();
            wait.restart_deadline(now_ns);
            Woke { ready: 1, now_ns, ..Woke::default() }
        } else {
            wait.wait()?
        };
        process.tick(woke.now_ns);
        if RESET_REQUESTED.load(Ordering::Relaxed) && RESET_REQUESTED.swap(false, Ordering::SeqCst)
        {
            session.on_reset();
        }
        if woke.deadline {
            session.on_deadline();
        }
        // Look for samples on a deadline wake too: a sample published between
        // the creation of our subscriber and of our listener has no event.
        backlog = false;
        if !woke.interrupted {
            // Consume the notifications first, then every sample: a sample
            // that lands in between leaves its notification for the next wake.
            if woke.is_ready(0)
                && let Err(e) = inlet.drain_events()
            {
                session.on_receive_error(woke.now_ns, &e);
            }
            backlog = session.take_frames(&mut frames, out, shared::monotonic_ns).full;
        }
        session.on_tick(shared::monotonic_ns(), out);
    }

    process.stopping();
    session.shutdown(shared::shutdown::signal(), out).map_err(RunError::FinalCheckpoint)
}
