//! One log facade (tracing) for the process, iceoryx2's own log included.
//!
//! Levels: **error** = fatal, or data lost (a diagnosis not published or
//! not logged); **warn** = degraded (a realtime wish refused, a torn log
//! line repaired, sequence gaps); **info** = lifecycle (start, stop, model,
//! upstream restarts); **debug** = periodic statistics (every 10 s);
//! **trace** = one line per estimate. Default `info`; `RUST_LOG` overrides
//! (e.g. `RUST_LOG=classifier=debug`).
//!
//! Logs go to stderr — except while the dashboard owns the terminal: then
//! they go to a [`LogRing`] that the dashboard shows, and the lines kept are
//! written to stderr when the dashboard closes.

use std::collections::VecDeque;
use std::io::Write;
use std::sync::{Arc, Mutex};

use tracing_subscriber::fmt::MakeWriter;

/// The last lines logged, for the dashboard.
#[derive(Debug, Clone)]
pub struct LogRing {
    inner: Arc<Mutex<VecDeque<String>>>,
    cap: usize,
}

impl LogRing {
    /// Keeps the last `cap` lines.
    pub fn new(cap: usize) -> Self {
        Self { inner: Arc::new(Mutex::new(VecDeque::with_capacity(cap))), cap }
    }

    fn push(&self, line: String) {
        let mut q = self.inner.lock().unwrap_or_else(|e| e.into_inner());
        if q.len() == self.cap {
            q.pop_front();
        }
        q.push_back(line);
    }

    /// A copy of the lines kept, oldest first.
    pub fn lines(&self) -> Vec<String> {
        self.inner.lock().unwrap_or_else(|e| e.into_inner()).iter().cloned().collect()
    }

    /// Writes the lines kept to stderr and forgets them.
    pub fn dump_to_stderr(&self) {
        let lines: Vec<String> =
            self.inner.lock().unwrap_or_else(|e| e.into_inner()).drain(..).collect();
        let mut err = std::io::stderr().lock();
        for l in lines {
            let _ = writeln!(err, "{l}");
        }
    }
}

/// One event's text, pushed into the ring when tracing is done writing it.
#[derive(Debug)]
pub struct RingWriter {
    ring: LogRing,
    buf: Vec<u8>,
}

impl Write for RingWriter {
    fn write(&mut self, b: &[u8]) -> std::io::Result<usize> {
        self.buf.extend_from_slice(b);
        Ok(b.len())
    }
    fn flush(&mut self) -> std::io::Result<()> {
        Ok(())
    }
}

impl Drop for RingWriter {
    fn drop(&mut self) {
        let text = String::from_utf8_lossy(&self.buf);
        for line in text.lines().filter(|l| !l.is_empty()) {
            self.ring.push(line.to_owned());
        }
    }
}

impl<'a> MakeWriter<'a> for LogRing {
    type Writer = RingWriter;
    fn make_writer(&'a self) -> Self::Writer {
        RingWriter { ring: self.clone(), buf: Vec::new() }
    }
}

struct Iceoryx2ToTracing;

impl iceoryx2_log::Log for Iceoryx2ToTracing {
    fn log(
        &self,
        level: iceoryx2_log::LogLevel,
        origin: core::fmt::Arguments,
        message: core::fmt::Arguments,
    ) {
        use iceoryx2_log::LogLevel as L;
        match level {
            L::Trace => tracing::trace!(target: "iceoryx2", "{origin}: {message}"),
            L::Debug => tracing::debug!(target: "iceoryx2", "{origin}: {message}"),
            L::Info => tracing::info!(target: "iceoryx2", "{origin}: {message}"),
            L::Warn => tracing::warn!(target: "iceoryx2", "{origin}: {message}"),
            L::Error | L::Fatal => tracing::error!(target: "iceoryx2", "{origin}: {message}"),
        }
    }
}

static BRIDGE: Iceoryx2ToTracing = Iceoryx2ToTracing;

/// Installs the subscriber: to stderr, or into a ring (returned) if
/// `to_ring`. Routes iceoryx2's log (warn and above) through tracing.
/// Call once, first thing.
pub fn init(to_ring: bool) -> Option<LogRing> {
    let ring = to_ring.then(|| LogRing::new(200));
    let ok = match &ring {
        Some(r) => runtime::logging::init_to("info", r.clone(), false),
        None => runtime::logging::init_to(
            "info",
            std::io::stderr,
            std::io::IsTerminal::is_terminal(&std::io::stderr()),
        ),
    };
    if ok {
        iceoryx2_log::set_logger(&BRIDGE);
        iceoryx2::prelude::set_log_level(iceoryx2::prelude::LogLevel::Warn);
    }
    ring
}
