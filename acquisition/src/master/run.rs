//! `run()`: the state machine of [`super::machine`] on the real serial
//! port, CLOCK_MONOTONIC and the iceoryx2 outlets (plus the recorder), until
//! SIGINT / SIGTERM or `--max-frames`.
//!
//! It never spins: it waits on the port (ppoll(2) with a timeout up to the
//! next deadline or report) or, once the frames come at the period, sleeps on
//! absolute time until just before the next frame's last byte
//! ([`super::pacing`]).

use std::time::Duration;

use shared::{Delivery, Frame, IpcError, LinkHealth, Outlet, shutdown, topic};

use super::config::AcqConfig;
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
    /// Another acquisition runs this instance.
    #[error(transparent)]
    Lock(#[from] runtime::LockError),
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

fn open(cfg: &AcqConfig) -> Result<SerialTransport, PortOpenError> {
    let port = SerialTransport::open(&cfg.port, cfg.link.baud)?;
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
    Ok(port)
}

/// Runs until SIGINT / SIGTERM (or `max_frames`): token return, record
/// flushed, and the counters back.
pub fn run(cfg: &AcqConfig) -> Result<AcqSummary, AcqError> {
    // One acquisition per instance, before the port or a service is touched.
    let _lock = runtime::InstanceLock::acquire(&cfg.instance, "acquisition")?;
    let node = shared::ipc::node("acquisition")?;
    let delivery = if cfg.lossless { Delivery::Lossless } else { Delivery::RealTime };
    let frames = Outlet::<Frame>::open(&node, &cfg.instance, topic::FRAMES, delivery)?;
    let link = Outlet::<LinkHealth>::open(&node, &cfg.instance, topic::LINK, Delivery::RealTime)?;
    let recorder = match &cfg.record {
        Some(p) => Some(Recorder::open(p, cfg.storage, &cfg.state_dir, cfg.lossless)?),
        None => None,
    };
    let period_ms = cfg.link.period_ms;

    // The first open is the engineer's: a wrong path is fatal. After that a
    // vanished port is a link fault, reopened with backoff.
    let line = open(cfg)?;
    if cfg.wait_subscribers > 0 {
        tracing::info!(n = cfg.wait_subscribers, "waiting for subscribers before the request");
        if !frames.wait_for_subscribers(
            cfg.wait_subscribers,
            Duration::from_millis(300),
            Duration::from_secs(30),
        ) {
            tracing::warn!(
                n = cfg.wait_subscribers,
                have = frames.subscribers(),
                "subscribers did not come; starting anyway"
            );
        }
    }
    let outlets = Outlets { frames, link, recorder };
    let mut acq =
        Acquisition::new(Params::from_config(cfg), line, || open(cfg), MonotonicClock, outlets);
    // Last, from this thread: the recorder's thread is already running and
    // keeps normal priority; the ports and segments are mapped.
    for w in cfg.link.realtime.apply() {
        tracing::warn!("{w}");
    }
    let mut watchdog = runtime::supervisor::Watchdog::from_env();
    runtime::supervisor::ready(&format!("reading {} for fdi/{}", cfg.port, cfg.instance));
    tracing::info!(port = %cfg.port, instance = %cfg.instance, period_ms, lossless = cfg.lossless, "acquisition started");

    // The loop's errors end it, but never skip the token return below.
    let mut result = Ok(());
    while !shutdown::requested() && !acq.finished() {
        watchdog.tick(shared::monotonic_ns());
        if let Err(e) = acq.step() {
            result = Err(e);
            break;
        }
    }
    runtime::supervisor::stopping();
    let (summary, outlets) = acq.shutdown();
    if let Some(r) = outlets.recorder {
        let stats = r.stats().clone();
        r.finish();
        let not_written = stats.rows_not_written.load(std::sync::atomic::Ordering::Relaxed);
        let dropped = stats.rows_dropped.load(std::sync::atomic::Ordering::Relaxed);
        if not_written + dropped > 0 {
            tracing::warn!(
                not_written,
                dropped,
                "frame record: rows missing (disk failed or queue full)"
            );
        }
    }
    result?;
    Ok(summary)
}
