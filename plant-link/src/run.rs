//! The process: the skeleton every FDI process shares (instance lock,
//! signals, iceoryx2 ports, `READY=1`, a loop that blocks on the
//! diagnosis listener with a deadline and pings the watchdog), over three
//! threads:
//!
//! ```text
//! fdi/<instance>/diagnosis ─▶ main: Reporter ──try_send──▶ forwarder: EventQueue, Forwarder ──▶ rumqttc Client
//! fdi/<instance>/link      ─▶                              ▲ Up/Down/Sent/Acked
//!                                                          └── connection thread: rumqttc Connection
//! ```
//!
//! The main thread never waits on anything but its listener: records go
//! to the forwarder through a bounded channel without blocking (a full
//! channel drops the record and counts it), and the forwarder hands
//! publishes to the client without blocking. Disk writes (the queue's
//! fsync) and the network are on the other two threads.

use std::path::PathBuf;
use std::sync::mpsc::{Receiver, RecvTimeoutError, SyncSender, TrySendError};
use std::time::{Duration, SystemTime};

use rumqttc::Client;
use runtime::InstanceLock;
use shared::{Diagnosis, Inlet, LinkHealth, topic};
use tracing::{error, info, warn};

use crate::config::Settings;
use crate::connect::Connect;
use crate::forward::{Flow, Forwarder, Msg};
use crate::net::FatalSlot;
use crate::payload::after_of;
use crate::queue::{EventQueue, FILE_NAME};
use crate::report::{Output, Reporter};

/// Records in flight from the diagnosis side to the forwarder, at most.
const CHANNEL: usize = 4096;
/// How long a stop waits for `offline` to be acknowledged.
const STOP_GRACE: Duration = Duration::from_secs(2);

/// What stops the plant link.
#[derive(Debug, thiserror::Error)]
pub enum RunError {
    /// Another plant-link has the instance.
    #[error(transparent)]
    Lock(#[from] runtime::LockError),
    /// The signal handlers cannot be installed.
    #[error("cannot install the signal handlers ({0})")]
    Signals(std::io::Error),
    /// The iceoryx2 ports.
    #[error(transparent)]
    Ipc(#[from] shared::IpcError),
    /// The queue file cannot be opened.
    #[error(transparent)]
    Queue(#[from] crate::queue::QueueError),
    /// A thread could not be started.
    #[error("cannot start the {0} thread ({1})")]
    Thread(&'static str, std::io::Error),
    /// The broker refused us for good (login, certificate): one line.
    #[error("{0}")]
    Broker(String),
    /// The forwarder thread ended unexpectedly.
    #[error("the forwarder thread stopped unexpectedly; restart plant-link")]
    ForwarderGone,
}

/// Runs the plant link of `settings.instance` until SIGINT / SIGTERM or a
/// fatal failure; the event queue lives in `state_dir`.
pub fn run(
    settings: &Settings,
    connect: Connect,
    state_dir: &std::path::Path,
) -> Result<(), RunError> {
    let instance = settings.instance.as_str();
    let _lock = InstanceLock::acquire(instance, "plant-link")?;
    shared::shutdown::install().map_err(RunError::Signals)?;
    let queue_path: PathBuf = state_dir.join(FILE_NAME);
    let queue = EventQueue::open(&queue_path, settings.queue_max_events)?;
    if queue.skipped_lines() > 0 {
        warn!(
            "event queue {}: {} line(s) not understood were skipped",
            queue_path.display(),
            queue.skipped_lines()
        );
    }
    if !queue.is_empty() {
        info!(
            "event queue {}: {} event(s) from before wait for the broker",
            queue_path.display(),
            queue.len()
        );
    }
    let last = queue.last_event().and_then(after_of);
    let node = shared::ipc::node("plant-link")?;
    let diagnosis = Inlet::<Diagnosis>::open(&node, instance, topic::DIAGNOSIS)?;
    let link = Inlet::<LinkHealth>::open(&node, instance, topic::LINK)?;

    let (tx, rx) = std::sync::mpsc::sync_channel::<Msg<Client>>(CHANNEL);
    let (stop_tx, stop_rx) = std::sync::mpsc::channel::<()>();
    // Closed when the connection thread ends.
    let (net_done_tx, net_done_rx) = std::sync::mpsc::channel::<()>();
    let fatal: FatalSlot = FatalSlot::default();
    let forwarder = Forwarder::new(settings.topics.clone(), settings.class_names.clone(), queue);
    // Closed when the forwarder thread ends, however it ends.
    let (done_tx, done_rx) = std::sync::mpsc::channel::<()>();
    let fwd = std::thread::Builder::new()
        .name("plant-link-fwd".into())
        .spawn(move || {
            let _done = done_tx;
            forward(forwarder, &rx);
        })
        .map_err(|e| RunError::Thread("forwarder", e))?;
    {
        let tx = tx.clone();
        let fatal = fatal.clone();
        // Not joined: at the end it may be inside a connection attempt,
        // which the process's exit ends.
        std::thread::Builder::new()
            .name("plant-link-net".into())
            .spawn(move || {
                let _done = net_done_tx;
                crate::net::run(&connect, &tx, &stop_rx, &fatal);
            })
            .map_err(|e| RunError::Thread("connection", e))?;
    }

    let mut reporter =
        Reporter::new(settings.state_interval.as_nanos() as u64, settings.period_s, last);
    let mut side = Side { tx, dropped: 0, dropping: false };
    let mut watchdog = runtime::supervisor::Watchdog::from_env();
    runtime::supervisor::ready(&format!("fdi/{instance}/diagnosis → mqtt {}", settings.address()));
    info!(
        "plant-link {instance}: fdi/{instance}/diagnosis → mqtt {} ({}), topics {}, {}, {}; state at most every {} ms",
        settings.address(),
        match settings.security {
            crate::config::Security::Plain => "plain TCP",
            crate::config::Security::Tls { .. } => "TLS",
        },
        settings.topics.state,
        settings.topics.events,
        settings.topics.status,
        settings.state_interval.as_millis(),
    );
    let mut result = Ok(());
    // Samples published before the listener existed came without a wake-up.
    let mut more = true;
    while !shared::shutdown::requested() {
        let now = shared::monotonic_ns();
        watchdog.tick(now);
        if fwd.is_finished() {
            result = Err(RunError::ForwarderGone);
            break;
        }
        if !more {
            let timeout = reporter
                .deadline()
                .map_or(Duration::from_secs(1), |d| Duration::from_nanos(d.saturating_sub(now)))
                .min(Duration::from_secs(1));
            match diagnosis.wait(timeout) {
                Ok(_) => {}
                Err(e) => {
                    result = Err(e.into());
                    break;
                }
            }
        }
        more = false;
        // Take everything waiting, then the link, then the clock.
        let mut taken = 0;
        loop {
            match diagnosis.receive() {
                Ok(Some(d)) => {
                    let out = reporter.on_diagnosis(&d, shared::monotonic_ns(), SystemTime::now());
                    side.send(out);
                    taken += 1;
                    // Let the watchdog and the clock in during a long burst.
                    if taken == 4096 {
                        more = true;
                        break;
                    }
                }
                Ok(None) => break,
                Err(e) => {
                    result = Err(e.into());
                    break;
                }
            }
        }
        if result.is_err() {
            break;
        }
        while let Ok(Some(h)) = link.receive() {
            reporter.on_link(&h, shared::monotonic_ns());
        }
        let now = shared::monotonic_ns();
        if reporter.deadline().is_some_and(|d| d <= now) {
            side.send(reporter.on_tick(now, SystemTime::now()));
        }
    }
    if result.is_ok() {
        // What came in before the stop, and the latest state with it.
        while let Ok(Some(d)) = diagnosis.receive() {
            let out = reporter.on_diagnosis(&d, shared::monotonic_ns(), SystemTime::now());
            side.send(out);
        }
        while let Ok(Some(h)) = link.receive() {
            reporter.on_link(&h, shared::monotonic_ns());
        }
        side.send(reporter.flush(shared::monotonic_ns(), SystemTime::now()));
    }
    runtime::supervisor::stopping();
    let _ = side.tx.send(Msg::Shutdown);
    drop(side.tx);
    drop(stop_tx);
    let _ = done_rx.recv_timeout(STOP_GRACE + Duration::from_millis(500));
    if fwd.is_finished() {
        let _ = fwd.join();
    }
    // The DISCONNECT on its way out (or else the broker sends the last
    // will: `offline` all the same, only not from us).
    let _ = net_done_rx.recv_timeout(Duration::from_secs(1));
    if side.dropped > 0 {
        warn!(
            "{} record(s) were dropped on the way to the forwarder (it was too slow)",
            side.dropped
        );
    }
    if let Some(line) = fatal.lock().unwrap_or_else(std::sync::PoisonError::into_inner).take() {
        return Err(RunError::Broker(line));
    }
    result
}

/// The diagnosis side's end of the channel: never blocks.
struct Side {
    tx: SyncSender<Msg<Client>>,
    dropped: u64,
    dropping: bool,
}

impl Side {
    fn send(&mut self, out: Output) {
        let msgs = out
            .event
            .map(|e| Msg::Event(Box::new(e)))
            .into_iter()
            .chain(out.state.map(|s| Msg::State(Box::new(s))));
        for m in msgs {
            let is_event = matches!(m, Msg::Event(_));
            match self.tx.try_send(m) {
                Ok(()) => self.dropping = false,
                Err(TrySendError::Full(_)) => {
                    self.dropped += 1;
                    if is_event && !self.dropping {
                        self.dropping = true;
                        error!("the forwarder is not keeping up (disk?): an event was dropped");
                    }
                }
                Err(TrySendError::Disconnected(_)) => {}
            }
        }
    }
}

/// The forwarder thread: one message at a time until it is done (after
/// `Shutdown`, `offline` acknowledged or [`STOP_GRACE`] passed).
fn forward(mut f: Forwarder<Client>, rx: &Receiver<Msg<Client>>) {
    let mut deadline: Option<std::time::Instant> = None;
    loop {
        let msg = match deadline {
            None => match rx.recv() {
                Ok(m) => m,
                Err(_) => return,
            },
            Some(d) => {
                match rx.recv_timeout(d.saturating_duration_since(std::time::Instant::now())) {
                    Ok(m) => m,
                    Err(RecvTimeoutError::Timeout | RecvTimeoutError::Disconnected) => break,
                }
            }
        };
        let shutdown = matches!(msg, Msg::Shutdown);
        if f.step(msg) == Flow::Done {
            break;
        }
        if shutdown {
            deadline = Some(std::time::Instant::now() + STOP_GRACE);
        }
    }
    let c = f.counters();
    info!(
        "plant-link stopped: {} event(s) queued, {} acknowledged, {} sent again, {} dropped, {} waiting in {}; {} state(s), {} session(s)",
        c.events,
        c.events_acked,
        c.events_resent,
        c.events_dropped,
        f.queue().len(),
        f.queue().path().display(),
        c.states,
        c.sessions
    );
}
