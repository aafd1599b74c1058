//! Acquisition as a state machine: the line, the clock and the outputs are
//! passed in, so a test drives it with a scripted line and a virtual clock
//! exactly as [`super::run()`] drives it with a serial port, CLOCK_MONOTONIC
//! and iceoryx2.
//!
//! [`Acquisition::step`] is one wake-up of the loop: it waits (on the line,
//! or on the clock when the frames come at the period, see
//! [`super::pacing`]), reads what has arrived and hands it to the named
//! steps:
//!
//! | step | when |
//! |---|---|
//! | [`Acquisition::on_bytes`] | bytes read after a wait for readable: decode, stamp, publish |
//! | [`Acquisition::on_timer_wake`] | bytes read at the timer wake (a stamp there is an upper bound) |
//! | [`Acquisition::on_deadline`] | a frame slot passed without a frame: a miss; every N, the request again |
//! | [`Acquisition::on_tick`] | once a second: the link-health report |
//! | [`Acquisition::on_port_lost`] | the line failed: close it, reopen with backoff |
//! | [`Acquisition::on_reopened`] / [`Acquisition::on_reopen_failed`] | a reopen attempt's outcome |
//! | [`Acquisition::shutdown`] | the token return and the last report |
//!
//! Stamps: a frame's last byte is stamped with the read that completed it,
//! its sample instant is that minus the frame's wire time (SPEC §2: the
//! board samples, then sends at once), and its first byte with the read that
//! brought the first byte. In timer mode that read is the timer wake, which
//! brings the first ten bytes at once: the first-byte stamp is then an upper
//! bound (nothing downstream uses it), while the last byte still comes by
//! its own wait for readable. Nothing in a step allocates.

use std::io;
use std::time::Duration;

use shared::{
    Command, FRAME_LEN, Frame, FrameDecoder, IpcError, LinkHealth, RawCodes, Scaling, Stamps,
    protocol::{char_time_ns, wire_time_ns},
};

use super::config::AcqConfig;
use super::pacing::{Pacer, Plan};
use crate::transport::{PortOpenError, Transport};

/// The time source: now, and an absolute sleep on the same clock.
pub trait Clock {
    /// Now (ns), CLOCK_MONOTONIC for the real clock.
    fn now_ns(&self) -> u64;
    /// Sleeps until the clock reads `deadline_ns` (at once for one past).
    /// A signal ends it early with [`io::ErrorKind::Interrupted`].
    fn sleep_until_ns(&mut self, deadline_ns: u64) -> io::Result<()>;
}

/// CLOCK_MONOTONIC, with clock_nanosleep(TIMER_ABSTIME).
#[derive(Debug, Clone, Copy, Default)]
pub struct MonotonicClock;

impl Clock for MonotonicClock {
    fn now_ns(&self) -> u64 {
        shared::monotonic_ns()
    }

    fn sleep_until_ns(&mut self, deadline_ns: u64) -> io::Result<()> {
        shared::sleep_until_ns(deadline_ns)
    }
}

/// Where acquisition's outputs go: the frames, the link health and the
/// record (iceoryx2 and the recorder in [`super::run()`]).
pub trait Sink {
    /// Publishes a frame; returns how many subscribers received it.
    fn frame(&mut self, f: &Frame) -> Result<usize, IpcError>;
    /// Publishes a link-health report.
    fn link_health(&mut self, h: &LinkHealth) -> Result<(), IpcError>;
    /// Hands a published frame to the record (if any). Never waits in real time.
    fn record(&mut self, _f: &Frame) {}
}

/// The settings the state machine runs on.
#[derive(Debug, Clone, PartialEq)]
pub struct Params {
    /// The port's name, for the log.
    pub port: String,
    /// Frame period asked of the board (ms).
    pub period_ms: u8,
    /// Line rate.
    pub baud: u32,
    /// How late after its slot a frame may end before the slot is a miss (ns).
    pub miss_tolerance_ns: u64,
    /// Consecutive misses after which the request goes out again.
    pub rerequest_after_misses: u32,
    /// First wait before reopening a vanished port (ns); doubles per failure.
    pub reopen_backoff_min_ns: u64,
    /// Longest wait between reopen attempts (ns).
    pub reopen_backoff_max_ns: u64,
    /// Raw codes → physical units.
    pub scaling: Scaling,
    /// Stop after this many frames.
    pub max_frames: Option<u64>,
    /// Report the link health after this many frames too, not only once a
    /// second: a fast (lossless) run takes a second's worth of frames in a
    /// few ms, and the line's error rates are judged per report.
    pub report_every_frames: Option<u64>,
}

impl Params {
    /// The settings of `cfg`.
    pub fn from_config(cfg: &AcqConfig) -> Self {
        Self {
            port: cfg.port.clone(),
            period_ms: cfg.link.period_ms,
            baud: cfg.link.baud,
            miss_tolerance_ns: (cfg.link.miss_tolerance_ms * 1e6) as u64,
            rerequest_after_misses: cfg.link.rerequest_after_misses,
            reopen_backoff_min_ns: Duration::from_millis(cfg.link.reopen_backoff_min_ms).as_nanos()
                as u64,
            reopen_backoff_max_ns: Duration::from_millis(cfg.link.reopen_backoff_max_ms).as_nanos()
                as u64,
            scaling: cfg.scaling,
            max_frames: cfg.max_frames,
            report_every_frames: cfg
                .lossless
                .then(|| 1000 / u64::from(cfg.link.period_ms.max(1)))
                .map(|n| n.max(1)),
        }
    }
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

/// Bytes taken from the line in one read.
const READ_BUF: usize = 512;

/// The acquisition loop's state, on line `T` (reopened with `O`), clock
/// `C`, outputs `S`.
#[derive(Debug)]
pub struct Acquisition<T, O, C, S> {
    line: Option<T>,
    open: O,
    clock: C,
    sink: S,
    p: Params,
    period_ns: u64,
    wire_ns: u64,
    request: [u8; shared::COMMAND_LEN],
    dec: FrameDecoder,
    times: ReadTimes,
    health: LinkHealth,
    seq: u64,
    backoff_ns: u64,
    next_open_ns: u64,
    consecutive_misses: u32,
    last_frame_ns: u64,
    request_pending: bool,
    deadline_ns: u64,
    next_health_ns: u64,
    /// `seq` at the last link-health report.
    reported_seq: u64,
    pacer: Pacer,
    finished: bool,
}

impl<T, O, C, S> Acquisition<T, O, C, S>
where
    T: Transport,
    O: FnMut() -> Result<T, PortOpenError>,
    C: Clock,
    S: Sink,
{
    /// A machine on the open `line`; `open` reopens the port after it
    /// vanished. The request goes out at the first [`Acquisition::step`];
    /// the first report comes a second from now.
    pub fn new(p: Params, line: T, open: O, clock: C, sink: S) -> Self {
        let period_ns = u64::from(p.period_ms) * 1_000_000;
        let now = clock.now_ns();
        Self {
            line: Some(line),
            open,
            wire_ns: wire_time_ns(FRAME_LEN, p.baud),
            request: Command::request(p.period_ms).encode(),
            pacer: Pacer::new(period_ns, char_time_ns(p.baud)),
            backoff_ns: p.reopen_backoff_min_ns,
            period_ns,
            dec: FrameDecoder::new(),
            times: ReadTimes::new(),
            health: LinkHealth::default(),
            seq: 0,
            next_open_ns: 0,
            consecutive_misses: 0,
            last_frame_ns: 0,
            request_pending: true,
            deadline_ns: u64::MAX,
            next_health_ns: now + 1_000_000_000,
            reported_seq: 0,
            finished: false,
            clock,
            sink,
            p,
        }
    }

    /// One wake-up of the loop: wait for what is next (bytes, the timer,
    /// a deadline, the report, a reopen), then handle it. A signal ends
    /// the wait early.
    pub fn step(&mut self) -> Result<(), IpcError> {
        let now = self.clock.now_ns();
        if self.line.is_none() {
            if now >= self.next_open_ns {
                match (self.open)() {
                    Ok(l) => self.on_reopened(l, now),
                    Err(e) => self.on_reopen_failed(now, &e),
                }
                return Ok(());
            }
            let _ = self.clock.sleep_until_ns(self.next_open_ns.min(self.next_health_ns));
            return self.on_tick(self.clock.now_ns());
        }
        let now = if self.request_pending {
            self.send_request();
            self.clock.now_ns()
        } else {
            now
        };
        let mut buf = [0u8; READ_BUF];
        match self.pacer.plan() {
            Plan::SleepUntil(t) => {
                let t = t.min(self.deadline_ns);
                let wake = t.min(self.next_health_ns);
                if wake > now {
                    let _ = self.clock.sleep_until_ns(wake);
                }
                if self.clock.now_ns() >= t {
                    // Woken on time, not for the report or by a signal.
                    if let Some(n) = self.read(&mut buf) {
                        self.on_timer_wake(&buf[..n], self.clock.now_ns())?;
                    }
                }
            }
            Plan::Wait => {
                let wake = self.deadline_ns.min(self.next_health_ns);
                let timeout = Duration::from_nanos(wake.saturating_sub(now));
                let ready = self.line.as_mut().map(|l| l.wait_readable(timeout));
                match ready {
                    Some(Ok(true)) => {
                        if let Some(n) = self.read(&mut buf) {
                            self.on_bytes(&buf[..n], self.clock.now_ns())?;
                        }
                    }
                    Some(Err(e)) if e.kind() != io::ErrorKind::Interrupted => {
                        self.on_port_lost(self.clock.now_ns(), &e);
                    }
                    _ => {}
                }
            }
        }
        if self.line.is_some() {
            self.on_deadline(self.clock.now_ns());
        }
        self.on_tick(self.clock.now_ns())
    }

    /// Reads what has arrived; `None` if nothing could be read (the port is
    /// then lost, or a signal came).
    fn read(&mut self, buf: &mut [u8]) -> Option<usize> {
        let r = self.line.as_mut()?.read_available(buf);
        match r {
            Ok(n) => Some(n),
            Err(e) if e.kind() == io::ErrorKind::Interrupted => None,
            Err(e) => {
                self.on_port_lost(self.clock.now_ns(), &e);
                None
            }
        }
    }

    fn send_request(&mut self) {
        self.request_pending = false;
        if let Some(l) = self.line.as_mut()
            && let Err(e) = l.write_all(&self.request)
        {
            tracing::warn!(error = %e, "sending the request failed");
        }
        // The first frame is due within two periods.
        self.deadline_ns = self.clock.now_ns() + 2 * self.period_ns + self.p.miss_tolerance_ns;
        self.consecutive_misses = 0;
        self.pacer.disengage();
    }

    /// Bytes read at `now` after a wait for readable: decoded, and each
    /// frame they complete stamped (last byte `now`) and published.
    pub fn on_bytes(&mut self, bytes: &[u8], now: u64) -> Result<(), IpcError> {
        self.decode(bytes, now, true).map(drop)
    }

    /// Bytes read at `now` at the timer wake (see [`super::pacing`]): as
    /// [`Acquisition::on_bytes`], but a frame they complete had its last
    /// byte at or before `now`, so the pacer wakes earlier next time.
    pub fn on_timer_wake(&mut self, bytes: &[u8], now: u64) -> Result<(), IpcError> {
        let completed = self.decode(bytes, now, false)?;
        self.pacer.after_timer_wake(completed);
        Ok(())
    }

    fn decode(&mut self, bytes: &[u8], now: u64, honest: bool) -> Result<bool, IpcError> {
        let offset = self.dec.stats().bytes;
        self.times.push(offset, now);
        let mut completed = false;
        for (i, &b) in bytes.iter().enumerate() {
            let Some(raw) = self.dec.push(b) else { continue };
            completed = true;
            let last = offset + i as u64;
            let s = self.p.scaling.to_physical(&raw);
            let mut f = Frame {
                seq: self.seq,
                stamps: Stamps {
                    sample_ns: now.saturating_sub(self.wire_ns),
                    first_byte_ns: self.times.arrival(last + 1 - FRAME_LEN as u64),
                    last_byte_ns: now,
                    ..Stamps::default()
                },
                raw: RawCodes::from(raw),
                ph1_a: s.ph1_a,
                ph2_a: s.ph2_a,
                ib_a: s.ib_a,
                pwm: s.pwm,
                rpm: s.rpm,
            };
            f.stamps.frame_published_ns = self.clock.now_ns();
            if self.sink.frame(&f)? == 0 {
                self.health.publish_drops += 1;
            }
            self.sink.record(&f);
            self.seq += 1;
            self.last_frame_ns = now;
            self.consecutive_misses = 0;
            self.deadline_ns = now + self.period_ns + self.p.miss_tolerance_ns;
            self.pacer.on_frame(now, honest);
            if self.p.report_every_frames.is_some_and(|n| self.seq - self.reported_seq >= n) {
                self.report_health(now)?;
            }
            if self.p.max_frames.is_some_and(|m| self.seq >= m) {
                self.finished = true;
                break;
            }
        }
        Ok(completed)
    }

    /// Counts the frame slots that passed by `now` without a frame, and
    /// asks for the request again after every `rerequest_after_misses`.
    pub fn on_deadline(&mut self, now: u64) {
        while now >= self.deadline_ns {
            self.health.deadline_misses += 1;
            self.consecutive_misses += 1;
            self.deadline_ns += self.period_ns;
            self.pacer.disengage();
            if self.consecutive_misses.is_multiple_of(self.p.rerequest_after_misses) {
                self.health.rerequests += 1;
                tracing::info!(
                    misses = self.consecutive_misses,
                    "no frames; sending the request again"
                );
                self.request_pending = true;
                break;
            }
        }
    }

    /// Publishes the link-health report of `now`.
    fn report_health(&mut self, now: u64) -> Result<(), IpcError> {
        let connected =
            self.line.is_some() && now.saturating_sub(self.last_frame_ns) < 1_000_000_000;
        report(&mut self.health, &self.dec, now, connected);
        self.sink.link_health(&self.health)?;
        self.health.seq += 1;
        self.reported_seq = self.seq;
        Ok(())
    }

    /// Once a second (absolute ticks): the link-health report.
    pub fn on_tick(&mut self, now: u64) -> Result<(), IpcError> {
        if now < self.next_health_ns {
            return Ok(());
        }
        self.report_health(now)?;
        while self.next_health_ns <= now {
            self.next_health_ns += 1_000_000_000;
        }
        let (timer_wakes, late_wakes) = self.pacer.wakes();
        tracing::debug!(
            engaged = self.pacer.engaged(),
            lead_us = self.pacer.lead_ns() / 1000,
            timer_wakes,
            late_wakes,
            "pacing"
        );
        Ok(())
    }

    /// The line failed at `now`: it is closed, and reopened from
    /// `reopen_backoff_min_ms` on, doubling up to `reopen_backoff_max_ms`.
    pub fn on_port_lost(&mut self, now: u64, e: &io::Error) {
        tracing::warn!(port = %self.p.port, error = %e, "port lost; reopening with backoff");
        self.line = None;
        self.next_open_ns = now + self.backoff_ns;
        self.deadline_ns = u64::MAX;
        self.pacer.disengage();
    }

    /// The port is open again at `now`: a fresh decoder, the request again.
    pub fn on_reopened(&mut self, line: T, _now: u64) {
        self.health.reopens += 1;
        tracing::info!(port = %self.p.port, "port reopened");
        self.line = Some(line);
        self.dec.clear();
        self.backoff_ns = self.p.reopen_backoff_min_ns;
        self.request_pending = true;
    }

    /// A reopen attempt at `now` failed: the next after the backoff, doubled.
    pub fn on_reopen_failed(&mut self, now: u64, e: &PortOpenError) {
        tracing::debug!(error = %e, "reopen failed");
        self.next_open_ns = now + self.backoff_ns;
        self.backoff_ns = (self.backoff_ns * 2).min(self.p.reopen_backoff_max_ns);
    }

    /// True once `max_frames` frames are published.
    pub fn finished(&self) -> bool {
        self.finished
    }

    /// Whether the line is open now.
    pub fn connected(&self) -> bool {
        self.line.is_some()
    }

    /// Frames published so far.
    pub fn published(&self) -> u64 {
        self.seq
    }

    /// The link-health counters so far (copied from the decoder at each report).
    pub fn health(&self) -> &LinkHealth {
        &self.health
    }

    /// The wake-up scheduler.
    pub fn pacer(&self) -> &Pacer {
        &self.pacer
    }

    /// The outputs.
    pub fn sink(&self) -> &S {
        &self.sink
    }

    /// The clock.
    pub fn clock(&self) -> &C {
        &self.clock
    }

    /// Stops: the token goes back to the board (if the line is open), a
    /// last report goes out so the counters of a short run are seen, and
    /// the counters and the outputs come back.
    pub fn shutdown(mut self) -> (AcqSummary, S) {
        if let Some(l) = self.line.as_mut() {
            let _ = l.write_all(&Command::token_return(self.p.period_ms).encode());
        }
        report(&mut self.health, &self.dec, self.clock.now_ns(), false);
        let _ = self.sink.link_health(&self.health);
        let h = self.health;
        // Timer wakes, and those that came after their frame's last byte
        // (its stamp then an upper bound).
        let (timer_wakes, late_wakes) = self.pacer.wakes();
        tracing::info!(frames = self.seq, timer_wakes, late_wakes, ?h, "acquisition stopped");
        (AcqSummary { health: h, published: self.seq }, self.sink)
    }
}
