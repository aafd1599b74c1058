//! `run()`: the state machine of [`super::machine`] on the real serial
//! port, CLOCK_MONOTONIC and the iceoryx2 outlets (plus the recorder), until
//! SIGINT / SIGTERM or `--max-frames`, inside the process skeleton
//! ([`runtime::Process`]); [`main`] is the binary's.
//!
//! It never spins: it waits on the port (ppoll(2) with a timeout up to the
//! next deadline or report) or, once the frames come at the period, sleeps on
//! absolute time until just before the next frame's last byte
//! ([`super::pacing`]).

use std::sync::atomic::Ordering::Relaxed;
use std::time::Duration;

use iceoryx2::prelude::*;
use runtime::Process;
use runtime::args::AcquisitionArgs;
use runtime::process::StartError;
use shared::{Delivery, Frame, IpcError, LinkHealth, Outlet, topic};

use super::config::{AcqConfig, resolve};
use super::machine::{AcqSummary, Acquisition, MonotonicClock, Params, Sink};
use super::record::Recorder;
use crate::transport::{PortOpenError, SerialTransport};

/// Why acquisition stopped with an error (a link fault never does).
#[derive(Debug, thiserror::Error)]
pub enum AcqError {
    /// The port could not be opened at start-up.
    #[error(transparent)]
    Open(#[from] PortOpenError),
    /// iceoryx2 failed.
    #[error(transparent)]
    Ipc(#[from] shared::IpcError),
    /// The record file could not be opened.
    #[error(transparent)]
    Record(#[from] super::record::RecordError),
    /// The process could not start (another acquisition runs this
    /// instance, or the signals or iceoryx2 failed).
    #[error(transparent)]
    Start(#[from] StartError),
}

/// The real outputs: the frames and link-health outlets, and the record.
struct Outlets {
    frames: Outlet<Frame>,
    link: Outlet<LinkHealth>,
    recorder: Option<Recorder>,
}

impl Sink for Outlets {
    fn frame(&mut self, f: &Frame) -> Result<usize, IpcError> {
        self.frames.send(*f)
    }

    fn link_health(&mut self, h: &LinkHealth) -> Result<(), IpcError> {
        self.link.send(*h).map(drop)
    }

    fn record(&mut self, f: &Frame) {
        if let Some(r) = &self.recorder {
            r.push(f);
        }
    }
}

fn open_port(cfg: &AcqConfig) -> Result<SerialTransport, PortOpenError> {
    let port = SerialTransport::open(&cfg.port, cfg.link.baud)?;
    // the kernel's RS-485 mode only when asked for: rs485 = false touches nothing
    if let Some(want) = cfg.link.rs485() {
        port.set_rs485(&want).map_err(|e| PortOpenError {
            path: cfg.port.clone(),
            reason: format!(
                "[link] rs485 = true, but its driver refuses the kernel's RS-485 mode ({e}); a USB adapter switches the transceiver itself: set rs485 = false"
            ),
        })?;
        say_once(&RS485_SAID, 1, || {
            tracing::info!(port = %cfg.port, rts_on_send = want.rts_on_send,
                rts_after_send = want.rts_after_send,
                delay_before_send_ms = want.delay_before_send_ms,
                delay_after_send_ms = want.delay_after_send_ms, "RS-485 mode on (TIOCSRS485)");
        });
    }
    if cfg.link.low_latency
        && let Err(e) = port.set_low_latency()
    {
        if e.raw_os_error() == Some(libc::ENOTTY) {
            // Not a UART driver (a pseudo-terminal): nothing holds bytes back.
            tracing::info!(port = %cfg.port, "line has no serial driver settings (pseudo-terminal); low latency not applicable");
        } else {
            tracing::warn!(port = %cfg.port, error = %e,
                "ASYNC_LOW_LATENCY refused: a USB adapter may hold received bytes up to 16 ms");
        }
    }
    // what the adapter's own timer says, after asking for low latency
    if let Some(ms) = crate::transport::latency_timer_ms(&cfg.port) {
        say_once(&TIMER_SAID, u64::from(ms) + 1, || {
            if ms > 1 {
                tracing::warn!(port = %cfg.port, latency_timer_ms = ms,
                    "the adapter's latency timer holds received bytes up to {ms} ms; install the package's udev rule (/lib/udev/rules.d/99-fdi-rs485.rules) and re-plug it, or write 1 to its latency_timer in sysfs");
            } else {
                tracing::info!(port = %cfg.port, latency_timer_ms = ms, "the adapter's latency timer");
            }
        });
    }
    Ok(port)
}

/// What the last open said (0: nothing yet), so that a reopen says it again
/// only when it changed.
static RS485_SAID: std::sync::atomic::AtomicU64 = std::sync::atomic::AtomicU64::new(0);
static TIMER_SAID: std::sync::atomic::AtomicU64 = std::sync::atomic::AtomicU64::new(0);

fn say_once(said: &std::sync::atomic::AtomicU64, what: u64, say: impl FnOnce()) {
    if said.swap(what, std::sync::atomic::Ordering::Relaxed) != what {
        say();
    }
}

impl Outlets {
    /// The frames (lossless in fast runs) and link-health outlets of the
    /// instance, and the record if one is asked for.
    fn open(node: &Node<ipc::Service>, cfg: &AcqConfig) -> Result<Self, AcqError> {
        let delivery = if cfg.lossless { Delivery::Lossless } else { Delivery::RealTime };
        let frames = Outlet::<Frame>::open(node, &cfg.instance, topic::FRAMES, delivery)?;
        let link =
            Outlet::<LinkHealth>::open(node, &cfg.instance, topic::LINK, Delivery::RealTime)?;
        let recorder = match &cfg.record {
            Some(p) => Some(Recorder::open(p, cfg.storage, &cfg.state_dir, cfg.lossless)?),
            None => None,
        };
        Ok(Self { frames, link, recorder })
    }

    /// Waits (a bounded time) for the subscribers a lossless run asks for.
    fn wait_for_subscribers(&self, n: usize) {
        if n == 0 {
            return;
        }
        tracing::info!(n, "waiting for subscribers before the request");
        if !self.frames.wait_for_subscribers(n, Duration::from_millis(300), Duration::from_secs(30))
        {
            let have = self.frames.subscribers();
            tracing::warn!(n, have, "subscribers did not come; starting anyway");
        }
    }

    /// The record flushed and closed, and what it missed said once.
    fn finish(self) {
        let Some(r) = self.recorder else { return };
        let stats = r.stats().clone();
        r.finish();
        let not_written = stats.rows_not_written.load(Relaxed);
        let dropped = stats.rows_dropped.load(Relaxed);
        if not_written + dropped > 0 {
            tracing::warn!(
                not_written,
                dropped,
                "frame record: rows missing (disk failed or queue full)"
            );
        }
    }
}

/// Runs until SIGINT / SIGTERM (or `max_frames`): token return, record
/// flushed, and the counters back.
pub fn run(cfg: &AcqConfig) -> Result<AcqSummary, AcqError> {
    // One acquisition per instance, before the port or a service is touched.
    let mut process = Process::start("acquisition", &cfg.instance)?;
    let outlets = Outlets::open(process.node(), cfg)?;
    // The first open is the engineer's: a wrong path is fatal. After that a
    // vanished port is a link fault, reopened with backoff.
    let line = open_port(cfg)?;
    outlets.wait_for_subscribers(cfg.wait_subscribers);
    let mut acq = Acquisition::new(
        Params::from_config(cfg),
        line,
        || open_port(cfg),
        MonotonicClock,
        outlets,
    );
    // The recorder's thread is already running and keeps normal priority;
    // the ports and segments are mapped.
    process.ready(&cfg.link.realtime, &format!("reading {} for fdi/{}", cfg.port, cfg.instance));
    tracing::info!(port = %cfg.port, instance = %cfg.instance, period_ms = cfg.link.period_ms,
        lossless = cfg.lossless, "acquisition started");

    // The loop's errors end it, but never skip the token return below.
    let mut result = Ok(());
    while process.running() && !acq.finished() {
        process.tick(shared::monotonic_ns());
        if let Err(e) = acq.step() {
            result = Err(e);
            break;
        }
    }
    process.stopping();
    let (summary, outlets) = acq.shutdown();
    outlets.finish();
    result?;
    Ok(summary)
}

/// The `acquisition` binary: the instance's configuration ([`resolve`]),
/// then [`run()`].
pub fn main(args: AcquisitionArgs) -> anyhow::Result<()> {
    let instance = &args.common.instance;
    shared::ipc::validate_instance(instance)?;
    let file = runtime::config::load_for(instance, args.common.config.as_deref())?;
    let state_dir = runtime::state::resolve(instance, args.common.state_dir.as_deref())?;
    let cfg = resolve(&file, &args, &state_dir)?;
    let summary = run(&cfg)?;
    tracing::debug!(?summary, "done");
    Ok(())
}
