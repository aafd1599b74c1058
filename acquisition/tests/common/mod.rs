//! A scripted line and a virtual clock for driving acquisition's state
//! machine in-process.
//!
//! Time is virtual: it moves only when the machine waits (a sleep on the
//! clock, or a wait for readable on the line), straight to what ends the
//! wait: the next scripted bytes, the timeout, the sleep's deadline (plus an
//! injected lateness, to play a late wake-up). A wait is counted as a
//! wake-up when it had to block. The script is a list of (arrival time,
//! bytes) chunks and vanishings; reads take every byte that has arrived.
//! Nothing in a wait or a read allocates, so the counting allocator can
//! check the machine's steady state.
#![allow(dead_code)]

use std::io;
use std::sync::atomic::{AtomicU64, Ordering::Relaxed};
use std::sync::{Arc, Mutex};
use std::time::Duration;

use acquisition::master::machine::{Acquisition, Clock, Params, Sink};
use acquisition::transport::{PortOpenError, Transport};
use shared::{BAUD, Frame, IpcError, LinkHealth, RawFrame, Scaling, protocol::char_time_ns};

/// One character at 19200 baud (520.833 µs).
pub const CHAR: u64 = char_time_ns(BAUD);
/// The frame period (20 ms).
pub const PERIOD: u64 = 20_000_000;
/// A frame's wire time at 19200 baud.
pub const WIRE: u64 = 5_729_166;
/// 1 ms.
pub const MS: u64 = 1_000_000;
/// 1 s.
pub const S: u64 = 1_000_000_000;

/// What the line and the clock count.
#[derive(Debug, Default)]
pub struct Counters {
    /// Sleeps on the clock (calls).
    pub sleeps: AtomicU64,
    /// Waits for readable (calls).
    pub waits: AtomicU64,
    /// Waits and sleeps that blocked: the wake-ups.
    pub wakes: AtomicU64,
    /// Waits that ended on their timeout.
    pub timeouts: AtomicU64,
    /// Reads (calls).
    pub reads: AtomicU64,
    /// Reads that returned nothing.
    pub empty_reads: AtomicU64,
}

/// A snapshot of [`Counters`].
#[derive(Debug, Default, Clone, Copy, PartialEq, Eq)]
pub struct Count {
    pub sleeps: u64,
    pub waits: u64,
    pub wakes: u64,
    pub timeouts: u64,
    pub reads: u64,
    pub empty_reads: u64,
}

impl std::ops::Sub for Count {
    type Output = Count;
    fn sub(self, o: Count) -> Count {
        Count {
            sleeps: self.sleeps - o.sleeps,
            waits: self.waits - o.waits,
            wakes: self.wakes - o.wakes,
            timeouts: self.timeouts - o.timeouts,
            reads: self.reads - o.reads,
            empty_reads: self.empty_reads - o.empty_reads,
        }
    }
}

/// Lateness (ns) of the k-th sleep's wake-up (k from 0).
pub type Lateness = fn(u64) -> u64;

/// The virtual world: now, the counters, what the machine wrote, and the
/// reopen attempts.
#[derive(Debug)]
pub struct World {
    now: AtomicU64,
    pub n: Counters,
    /// (time, bytes) of every write on any line.
    pub written: Mutex<Vec<(u64, Vec<u8>)>>,
    /// Times of the reopen attempts.
    pub open_attempts: Mutex<Vec<u64>>,
    lateness: Lateness,
    /// A signal comes at this time (once): the wait or sleep then in
    /// progress ends there with `Interrupted`.
    signal_at: AtomicU64,
}

impl World {
    /// A world starting at `t0`, sleeps waking on time.
    pub fn new(t0: u64) -> Arc<Self> {
        Self::with_lateness(t0, |_| 0)
    }

    /// A world whose k-th sleep wakes `lateness(k)` late.
    pub fn with_lateness(t0: u64, lateness: Lateness) -> Arc<Self> {
        Arc::new(Self {
            now: AtomicU64::new(t0),
            n: Counters::default(),
            written: Mutex::new(Vec::new()),
            open_attempts: Mutex::new(Vec::new()),
            lateness,
            signal_at: AtomicU64::new(u64::MAX),
        })
    }

    pub fn now(&self) -> u64 {
        self.now.load(Relaxed)
    }

    fn advance_to(&self, t: u64) {
        self.now.fetch_max(t, Relaxed);
    }

    /// A signal at `t` (SIGINT, SIGTERM): it interrupts the wait or sleep
    /// in progress then.
    pub fn signal_at(&self, t: u64) {
        self.signal_at.store(t, Relaxed);
    }

    /// Whether a wait that would end at `until` is cut short by the
    /// signal: then time is the signal's, and the signal is spent.
    fn interrupted(&self, until: u64) -> bool {
        let s = self.signal_at.load(Relaxed);
        if s >= until {
            return false;
        }
        self.n.wakes.fetch_add(1, Relaxed);
        self.advance_to(s);
        self.signal_at.store(u64::MAX, Relaxed);
        true
    }

    fn eintr() -> io::Error {
        io::Error::from(io::ErrorKind::Interrupted)
    }

    pub fn count(&self) -> Count {
        Count {
            sleeps: self.n.sleeps.load(Relaxed),
            waits: self.n.waits.load(Relaxed),
            wakes: self.n.wakes.load(Relaxed),
            timeouts: self.n.timeouts.load(Relaxed),
            reads: self.n.reads.load(Relaxed),
            empty_reads: self.n.empty_reads.load(Relaxed),
        }
    }

    /// Every write, in order.
    pub fn writes(&self) -> Vec<(u64, Vec<u8>)> {
        self.written.lock().unwrap().clone()
    }
}

/// The virtual clock.
#[derive(Debug, Clone)]
pub struct VirtualClock(pub Arc<World>);

impl Clock for VirtualClock {
    fn now_ns(&self) -> u64 {
        self.0.now()
    }

    fn sleep_until_ns(&mut self, deadline_ns: u64) -> io::Result<()> {
        let w = &self.0;
        let k = w.n.sleeps.fetch_add(1, Relaxed);
        if w.interrupted(deadline_ns) {
            return Err(World::eintr());
        }
        if deadline_ns > w.now() {
            w.n.wakes.fetch_add(1, Relaxed);
            w.advance_to(deadline_ns + (w.lateness)(k));
        }
        Ok(())
    }
}

/// One scripted event on a line.
#[derive(Debug, Clone, PartialEq, Eq)]
pub enum Ev {
    /// These bytes arrive.
    Bytes(Vec<u8>),
    /// The device vanishes (unplugged; the other side closed).
    Vanish,
}

/// A line that delivers its script on the virtual clock.
#[derive(Debug)]
pub struct ScriptedLine {
    w: Arc<World>,
    script: Vec<(u64, Ev)>,
    pos: usize,
    off: usize,
    dead: bool,
}

impl ScriptedLine {
    /// A line delivering `script` (sorted by time).
    pub fn new(w: &Arc<World>, mut script: Vec<(u64, Ev)>) -> Self {
        script.sort_by_key(|e| e.0);
        Self { w: w.clone(), script, pos: 0, off: 0, dead: false }
    }

    fn gone() -> io::Error {
        io::Error::new(io::ErrorKind::BrokenPipe, "line hung up")
    }
}

impl Transport for ScriptedLine {
    fn write_all(&mut self, bytes: &[u8]) -> io::Result<()> {
        if self.dead {
            return Err(Self::gone());
        }
        self.w.written.lock().unwrap().push((self.w.now(), bytes.to_vec()));
        Ok(())
    }

    fn wait_readable(&mut self, timeout: Duration) -> io::Result<bool> {
        let w = &self.w;
        w.n.waits.fetch_add(1, Relaxed);
        if self.dead {
            return Err(Self::gone());
        }
        let now = w.now();
        let until = now.saturating_add(timeout.as_nanos() as u64);
        let next = self.script.get(self.pos).map_or(u64::MAX, |e| e.0.max(now));
        if w.interrupted(next.min(until)) {
            return Err(World::eintr());
        }
        match self.script.get(self.pos) {
            Some((t, ev)) if *t <= until => {
                if *t > now {
                    w.n.wakes.fetch_add(1, Relaxed);
                    w.advance_to(*t);
                }
                match ev {
                    Ev::Bytes(_) => Ok(true),
                    Ev::Vanish => {
                        self.dead = true;
                        Err(Self::gone())
                    }
                }
            }
            _ => {
                if until > now {
                    w.n.wakes.fetch_add(1, Relaxed);
                    w.advance_to(until);
                }
                w.n.timeouts.fetch_add(1, Relaxed);
                Ok(false)
            }
        }
    }

    fn read_available(&mut self, buf: &mut [u8]) -> io::Result<usize> {
        let w = &self.w;
        w.n.reads.fetch_add(1, Relaxed);
        if self.dead {
            return Err(Self::gone());
        }
        let now = w.now();
        let mut n = 0;
        while n < buf.len() {
            let Some((t, ev)) = self.script.get(self.pos) else { break };
            if *t > now {
                break;
            }
            match ev {
                Ev::Bytes(b) => {
                    let take = (b.len() - self.off).min(buf.len() - n);
                    buf[n..n + take].copy_from_slice(&b[self.off..self.off + take]);
                    n += take;
                    self.off += take;
                    if self.off == b.len() {
                        self.pos += 1;
                        self.off = 0;
                    }
                }
                Ev::Vanish if n == 0 => {
                    self.dead = true;
                    return Err(Self::gone());
                }
                Ev::Vanish => break,
            }
        }
        if n == 0 {
            w.n.empty_reads.fetch_add(1, Relaxed);
        }
        Ok(n)
    }

    fn try_clone_box(&self) -> io::Result<Box<dyn Transport>> {
        Err(io::Error::new(io::ErrorKind::Unsupported, "a scripted line has one reader"))
    }
}

/// The outputs, kept.
#[derive(Debug, Default)]
pub struct Kept {
    pub frames: Vec<Frame>,
    pub health: Vec<LinkHealth>,
    pub recorded: u64,
}

impl Kept {
    /// Room for `n` frames and reports, so keeping them does not allocate.
    pub fn with_capacity(n: usize) -> Self {
        Self { frames: Vec::with_capacity(n), health: Vec::with_capacity(n), recorded: 0 }
    }
}

impl Sink for Kept {
    fn frame(&mut self, f: &Frame) -> Result<usize, IpcError> {
        self.frames.push(*f);
        Ok(1)
    }

    fn link_health(&mut self, h: &LinkHealth) -> Result<(), IpcError> {
        self.health.push(*h);
        Ok(())
    }

    fn record(&mut self, _f: &Frame) {
        self.recorded += 1;
    }
}

/// The reopen attempts' answers: the lines that appear at their times.
pub type Opener = Box<dyn FnMut() -> Result<ScriptedLine, PortOpenError> + Send>;

/// A port that comes back as `lines[i].1` from `lines[i].0` on (one each).
pub fn reopener(w: &Arc<World>, lines: Vec<(u64, ScriptedLine)>) -> Opener {
    let w = w.clone();
    let mut lines = std::collections::VecDeque::from(lines);
    Box::new(move || {
        let now = w.now();
        w.open_attempts.lock().unwrap().push(now);
        match lines.front() {
            Some((t, _)) if *t <= now => Ok(lines.pop_front().unwrap().1),
            _ => {
                Err(PortOpenError { path: "/dev/scripted".into(), reason: "no such device".into() })
            }
        }
    })
}

/// A port that never comes back.
pub fn never(w: &Arc<World>) -> Opener {
    reopener(w, Vec::new())
}

pub type Acq = Acquisition<ScriptedLine, Opener, VirtualClock, Kept>;

/// The defaults of `[link]` on the scripted port.
pub fn params() -> Params {
    Params {
        port: "/dev/scripted".into(),
        period_ms: 20,
        baud: BAUD,
        miss_tolerance_ns: 10 * MS,
        rerequest_after_misses: 25,
        reopen_backoff_min_ns: 100 * MS,
        reopen_backoff_max_ns: 2000 * MS,
        scaling: Scaling::default(),
        max_frames: None,
        report_every_frames: None,
    }
}

/// A machine on `script`, the clock at `t0`.
pub fn machine(w: &Arc<World>, script: Vec<(u64, Ev)>, open: Opener, p: Params) -> Acq {
    Acquisition::new(
        p,
        ScriptedLine::new(w, script),
        open,
        VirtualClock(w.clone()),
        Kept::with_capacity(1 << 16),
    )
}

/// Steps until `until` says so (checked before each step), at most `cap` steps.
pub fn drive(acq: &mut Acq, cap: u64, mut until: impl FnMut(&Acq) -> bool) -> u64 {
    let mut steps = 0;
    while !until(acq) {
        acq.step().expect("the sink never fails");
        steps += 1;
        assert!(steps < cap, "{steps} steps at t = {} ns: a spin?", acq.clock().0.now());
    }
    steps
}

/// Frame k's content: varied codes, with data bytes that are SOT or EOT now
/// and then (frames are found by length).
pub fn frame(k: u64) -> [u8; 11] {
    RawFrame {
        ph1: 512 + (k % 97) as u16,
        ph2: 3 + (k % 2) as u16 * 512,
        ib: (k * 37 % 1024) as u16,
        pwm: (k % 256) as u8,
        rpm: 2 + (k % 5) as u8,
    }
    .encode()
}

/// Frame k's bytes as a board sends them: sampled at `sample_ns`, byte j
/// arriving when its stop bit ends, `sample_ns + (j + 1)·CHAR`.
pub fn paced(script: &mut Vec<(u64, Ev)>, sample_ns: u64, bytes: &[u8]) {
    for (j, &b) in bytes.iter().enumerate() {
        script.push((sample_ns + (j as u64 + 1) * CHAR, Ev::Bytes(vec![b])));
    }
}

/// Frames `ks` sampled every period from `t0`, each byte paced.
pub fn paced_frames(t0: u64, ks: std::ops::Range<u64>) -> Vec<(u64, Ev)> {
    let mut s = Vec::new();
    for k in ks.clone() {
        paced(&mut s, t0 + (k - ks.start) * PERIOD, &frame(k));
    }
    s
}

/// The arrival of the last byte of a frame sampled at `sample_ns`.
pub fn last_byte(sample_ns: u64) -> u64 {
    sample_ns + 11 * CHAR
}
