//! The acquisition loop: one serial line in, valid frames out.
//!
//! Blocks on the port (poll with a timeout up to the next deadline), never
//! spins. Each read is stamped on CLOCK_MONOTONIC; a frame's first-byte
//! stamp is the read that brought its first byte, its last-byte stamp the
//! read that completed it, and its sample instant the last byte minus the
//! frame's wire time (SPEC §2: the board samples, then sends at once).

use std::time::Duration;

use shared::{
    Command, Delivery, FRAME_LEN, Frame, FrameDecoder, LinkHealth, Outlet, RawCodes, Stamps, Topic,
    monotonic_ns, protocol::wire_time_ns, shutdown, sleep_until_ns,
};

use super::config::AcqConfig;
use super::record::Recorder;
use crate::transport::{PortOpenError, SerialTransport, Transport};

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
    Lock(#[from] shared::LockError),
}

/// Counters of a run (the last link-health report, plus totals).
#[derive(Debug, Clone, Copy, Default, PartialEq, Eq)]
pub struct AcqSummary {
    /// The last link health.
    pub health: LinkHealth,
    /// Frames published.
    pub published: u64,
}

/// Where each of the last reads started in the byte stream, and when it
/// came: enough to find the arrival of a frame's first byte.
#[derive(Debug, Clone, Copy)]
struct ReadTimes {
    ring: [(u64, u64); 16],
    next: usize,
}

impl ReadTimes {
    fn new() -> Self {
        Self { ring: [(0, 0); 16], next: 0 }
    }

    fn push(&mut self, offset: u64, t_ns: u64) {
        self.ring[self.next % 16] = (offset, t_ns);
        self.next += 1;
    }

    /// Arrival of the byte at stream `offset` (the latest read that started at or before it).
    fn arrival(&self, offset: u64) -> u64 {
        let n = self.next.min(16);
        (0..n)
            .map(|i| self.ring[(self.next - 1 - i) % 16])
            .find(|&(o, _)| o <= offset)
            .map_or(0, |(_, t)| t)
    }
}

/// Copies the decoder's counters into the link-health report.
fn report(h: &mut LinkHealth, dec: &FrameDecoder, now: u64, connected: bool) {
    let s = dec.stats();
    h.t_ns = now;
    h.frames_good = s.frames;
    h.bytes = s.bytes;
    h.bad_sot = s.sot;
    h.bad_eot = s.eot;
    h.bad_checksum = s.checksum;
    h.bad_range = s.range;
    h.connected = u8::from(connected);
}

struct Line {
    port: SerialTransport,
}

fn open(cfg: &AcqConfig) -> Result<Line, PortOpenError> {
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
    Ok(Line { port })
}

/// Runs until SIGINT / SIGTERM (or `max_frames`): token return, record
/// flushed, and the counters back.
pub fn run(cfg: &AcqConfig) -> Result<AcqSummary, AcqError> {
    // One acquisition per instance, before the port or a service is touched.
    let _lock = shared::InstanceLock::acquire(&cfg.instance, "acquisition")?;
    let node = shared::ipc::node("acquisition")?;
    let delivery = if cfg.lossless { Delivery::Lossless } else { Delivery::RealTime };
    let frames_out = Outlet::<Frame>::open(&node, &cfg.instance, Topic::Frames, delivery)?;
    let link_out =
        Outlet::<LinkHealth>::open(&node, &cfg.instance, Topic::Link, Delivery::RealTime)?;
    let recorder = match &cfg.record {
        Some(p) => Some(Recorder::open(p, cfg.storage, &cfg.state_dir, cfg.lossless)?),
        None => None,
    };
    let period_ms = cfg.link.period_ms;
    let period_ns = u64::from(period_ms) * 1_000_000;
    let tol_ns = (cfg.link.miss_tolerance_ms * 1e6) as u64;
    let wire_ns = wire_time_ns(FRAME_LEN, cfg.link.baud);
    let request = Command::request(period_ms).encode();
    let min_backoff = Duration::from_millis(cfg.link.reopen_backoff_min_ms).as_nanos() as u64;
    let max_backoff = Duration::from_millis(cfg.link.reopen_backoff_max_ms).as_nanos() as u64;

    // The first open is the engineer's: a wrong path is fatal. After that a
    // vanished port is a link fault, reopened with backoff.
    let mut line = Some(open(cfg)?);
    if cfg.wait_subscribers > 0 {
        tracing::info!(n = cfg.wait_subscribers, "waiting for subscribers before the request");
        if !frames_out.wait_for_subscribers(
            cfg.wait_subscribers,
            Duration::from_millis(300),
            Duration::from_secs(30),
        ) {
            tracing::warn!(
                n = cfg.wait_subscribers,
                have = frames_out.subscribers(),
                "subscribers did not come; starting anyway"
            );
        }
    }
    let mut h = LinkHealth::default();
    let mut dec = FrameDecoder::new();
    let mut times = ReadTimes::new();
    let mut seq = 0u64;
    let mut buf = [0u8; 512];
    let mut backoff = min_backoff;
    let mut next_open_ns = 0u64;
    let mut consecutive_misses = 0u32;
    let mut last_frame_ns = 0u64;
    let mut send_request = true;
    let mut deadline_ns = u64::MAX;
    let mut next_health_ns = monotonic_ns() + 1_000_000_000;
    // Last, from this thread: the recorder's thread is already running and
    // keeps normal priority; the ports and segments are mapped.
    for w in cfg.link.realtime.apply() {
        tracing::warn!("{w}");
    }
    let mut watchdog = shared::supervisor::Watchdog::from_env();
    shared::supervisor::ready(&format!("reading {} for fdi/{}", cfg.port, cfg.instance));
    tracing::info!(port = %cfg.port, instance = %cfg.instance, period_ms, lossless = cfg.lossless, "acquisition started");

    // The loop's errors end it, but never skip the token return below.
    let mut frame_loop = || -> Result<(), AcqError> {
        while !shutdown::requested() {
            let now = monotonic_ns();
            watchdog.tick(now);
            match line.as_mut() {
                None => {
                    if now >= next_open_ns {
                        match open(cfg) {
                            Ok(l) => {
                                h.reopens += 1;
                                tracing::info!(port = %cfg.port, "port reopened");
                                line = Some(l);
                                dec.clear();
                                backoff = min_backoff;
                                send_request = true;
                            }
                            Err(e) => {
                                tracing::debug!(error = %e, "reopen failed");
                                next_open_ns = now + backoff;
                                backoff = (backoff * 2).min(max_backoff);
                            }
                        }
                        continue;
                    }
                    let _ = sleep_until_ns(next_open_ns.min(next_health_ns));
                }
                Some(l) => {
                    if send_request {
                        send_request = false;
                        if let Err(e) = l.port.write_all(&request) {
                            tracing::warn!(error = %e, "sending the request failed");
                        }
                        // The first frame is due within two periods.
                        deadline_ns = monotonic_ns() + 2 * period_ns + tol_ns;
                        consecutive_misses = 0;
                    }
                    let wake = deadline_ns.min(next_health_ns);
                    let timeout = Duration::from_nanos(wake.saturating_sub(monotonic_ns()));
                    match l.port.read_timeout(&mut buf, timeout) {
                        Ok(0) => {}
                        Ok(n) => {
                            let t = monotonic_ns();
                            let offset = dec.stats().bytes;
                            times.push(offset, t);
                            for (i, &b) in buf[..n].iter().enumerate() {
                                let Some(raw) = dec.push(b) else { continue };
                                let last = offset + i as u64;
                                let first_ns = times.arrival(last + 1 - FRAME_LEN as u64);
                                let s = cfg.scaling.to_physical(&raw);
                                let mut f = Frame {
                                    seq,
                                    stamps: Stamps {
                                        sample_ns: t.saturating_sub(wire_ns),
                                        first_byte_ns: first_ns,
                                        last_byte_ns: t,
                                        ..Stamps::default()
                                    },
                                    raw: RawCodes::from(raw),
                                    ph1_a: s.ph1_a,
                                    ph2_a: s.ph2_a,
                                    ib_a: s.ib_a,
                                    pwm: s.pwm,
                                    rpm: s.rpm,
                                };
                                f.stamps.frame_published_ns = monotonic_ns();
                                if frames_out.send(f)? == 0 {
                                    h.publish_drops += 1;
                                }
                                if let Some(r) = &recorder {
                                    r.push(&f);
                                }
                                seq += 1;
                                last_frame_ns = t;
                                consecutive_misses = 0;
                                deadline_ns = t + period_ns + tol_ns;
                                if cfg.max_frames.is_some_and(|m| seq >= m) {
                                    shutdown::request();
                                }
                            }
                        }
                        Err(e) => {
                            if e.kind() != std::io::ErrorKind::Interrupted {
                                tracing::warn!(port = %cfg.port, error = %e, "port lost; reopening with backoff");
                                line = None;
                                next_open_ns = monotonic_ns() + backoff;
                                deadline_ns = u64::MAX;
                            }
                            continue;
                        }
                    }
                    // Slots that passed without a frame.
                    let now = monotonic_ns();
                    while now > deadline_ns {
                        h.deadline_misses += 1;
                        consecutive_misses += 1;
                        deadline_ns += period_ns;
                        if consecutive_misses.is_multiple_of(cfg.link.rerequest_after_misses) {
                            h.rerequests += 1;
                            tracing::info!(
                                misses = consecutive_misses,
                                "no frames; sending the request again"
                            );
                            send_request = true;
                            break;
                        }
                    }
                }
            }
            let now = monotonic_ns();
            if now >= next_health_ns {
                report(
                    &mut h,
                    &dec,
                    now,
                    line.is_some() && now.saturating_sub(last_frame_ns) < 1_000_000_000,
                );
                link_out.send(h)?;
                h.seq += 1;
                while next_health_ns <= now {
                    next_health_ns += 1_000_000_000;
                }
            }
        }
        Ok(())
    };
    let result = frame_loop();
    shared::supervisor::stopping();
    if let Some(l) = line.as_mut() {
        let _ = l.port.write_all(&Command::token_return(period_ms).encode());
    }
    if let Some(r) = recorder {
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
    // A last report, so the counters of a short run are seen.
    report(&mut h, &dec, monotonic_ns(), false);
    let _ = link_out.send(h);
    tracing::info!(frames = seq, ?h, "acquisition stopped");
    result?;
    Ok(AcqSummary { health: h, published: seq })
}
