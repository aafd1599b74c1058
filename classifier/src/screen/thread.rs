//! The screen thread: a few times a second it takes a [`View`] of the
//! shared [`Monitor`] (holding the lock only for the copy) and draws the
//! dashboard or prints the plain line. A slow or stalled terminal (XOFF, a
//! full pipe) stalls only this thread, never the diagnosis path. SIGINT and
//! SIGTERM are blocked here, so they interrupt the main thread's wait.

use std::io::Write;
use std::sync::atomic::{AtomicBool, Ordering};
use std::sync::{Arc, Mutex};
use std::thread::JoinHandle;
use std::time::{Duration, Instant};

use nix::sys::signal::{SigSet, Signal};
use tracing::{info, warn};

use super::tui::Tui;
use super::{Monitor, View};
use crate::logging::LogRing;

/// Dashboard refresh period: 4 per second.
pub const TUI_PERIOD: Duration = Duration::from_millis(250);
/// Plain line period.
pub const PLAIN_PERIOD: Duration = Duration::from_secs(1);

/// What the screen thread draws on.
#[derive(Debug)]
pub enum Output {
    /// The dashboard, on a terminal taken over by [`Tui::enter`].
    Tui(Box<Tui>),
    /// Plain lines on stdout.
    Plain,
}

/// A running screen thread.
#[derive(Debug)]
pub struct ScreenThread {
    handle: JoinHandle<()>,
    stop: Arc<AtomicBool>,
}

fn lock(m: &Mutex<Monitor>) -> std::sync::MutexGuard<'_, Monitor> {
    m.lock().unwrap_or_else(|e| e.into_inner())
}

impl ScreenThread {
    /// Starts drawing `monitor` on `output`; `ring`: the log lines for the dashboard.
    pub fn spawn(
        output: Output,
        monitor: Arc<Mutex<Monitor>>,
        ring: Option<LogRing>,
    ) -> std::io::Result<Self> {
        let stop = Arc::new(AtomicBool::new(false));
        let stop2 = stop.clone();
        let handle = std::thread::Builder::new()
            .name("screen".to_owned())
            .spawn(move || screen_loop(output, &monitor, ring.as_ref(), &stop2))?;
        Ok(Self { handle, stop })
    }

    /// Stops the thread (restoring the terminal) and waits for it, up to
    /// `patience` — a terminal stalled for good is left behind.
    pub fn stop(self, patience: Duration) {
        self.stop.store(true, Ordering::SeqCst);
        self.handle.thread().unpark();
        let deadline = Instant::now() + patience;
        while !self.handle.is_finished() {
            if Instant::now() > deadline {
                warn!("screen thread did not stop (terminal stalled?); leaving it");
                return;
            }
            std::thread::sleep(Duration::from_millis(5));
        }
        let _ = self.handle.join();
    }
}

fn screen_loop(
    mut output: Output,
    monitor: &Mutex<Monitor>,
    ring: Option<&LogRing>,
    stop: &AtomicBool,
) {
    let mut signals = SigSet::empty();
    signals.add(Signal::SIGINT);
    signals.add(Signal::SIGTERM);
    let _ = signals.thread_block();
    let period = match output {
        Output::Tui(_) => TUI_PERIOD,
        Output::Plain => PLAIN_PERIOD,
    };
    let mut next = Instant::now();
    while !stop.load(Ordering::SeqCst) {
        let now = Instant::now();
        if now < next {
            std::thread::park_timeout(next - now);
            continue;
        }
        next += period;
        if next < now {
            next = now + period;
        }
        let view: View = lock(monitor).view(shared::monotonic_ns());
        match &mut output {
            Output::Tui(t) => {
                if t.quit_typed() {
                    info!("q typed: stopping");
                    shared::shutdown::request();
                }
                let lines = ring.map(LogRing::lines).unwrap_or_default();
                if let Err(e) = t.draw(&view, &lines) {
                    warn!("dashboard stopped, terminal failed ({e}); diagnosing on");
                    return;
                }
            }
            Output::Plain => {
                let mut out = std::io::stdout().lock();
                if writeln!(out, "{}", view.plain_line()).and_then(|_| out.flush()).is_err() {
                    warn!("stdout closed: plain status lines stopped; diagnosing on");
                    return;
                }
            }
        }
    }
}
