//! The process: the skeleton every FDI process shares
//! ([`runtime::Process`]: instance lock, signals, iceoryx2 node, `READY=1`,
//! the watchdog, `STOPPING=1`) and a loop that waits on the diagnosis
//! listener with the reporter's deadline ([`runtime::wait::Wait`]), over
//! three threads:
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

use std::path::Path;
use std::sync::mpsc::{Receiver, RecvTimeoutError, Sender, SyncSender, TrySendError};
use std::thread::JoinHandle;
use std::time::{Duration, SystemTime};

use rumqttc::Client;
use runtime::args::PlantLinkArgs;
use runtime::process::StartError;
use runtime::wait::{Wait, WaitError};
use runtime::{ConfigFile, Process, Realtime};
use shared::{Diagnosis, Inlet, IpcError, LinkHealth, topic};
use tracing::{error, info, warn};

use crate::config::{Security, Settings, resolve};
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
/// The longest wait on the listener (the watchdog and the forwarder's
/// health are looked at between waits).
const MAX_WAIT: Duration = Duration::from_secs(1);
/// Diagnoses taken in one go before the watchdog and the clock get a turn.
const BURST: usize = 4096;

/// What stops the plant link.
#[derive(Debug, thiserror::Error)]
pub enum RunError {
    /// The process could not start (another plant-link has the instance,
    /// or the signals or iceoryx2 failed).
    #[error(transparent)]
    Start(#[from] StartError),
    /// The iceoryx2 ports.
    #[error(transparent)]
    Ipc(#[from] IpcError),
    /// The wait on the diagnosis listener.
    #[error(transparent)]
    Wait(#[from] WaitError),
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

/// The `plant-link` binary: the instance's `[mqtt]` ([`resolve`]), its
/// files read ([`Connect::prepare`]), then [`run()`]. Without a host it
/// exits at once, successfully (after `READY=1` and `STOPPING=1`).
pub fn main(args: PlantLinkArgs) -> anyhow::Result<()> {
    let common = args.common;
    shared::ipc::validate_instance(&common.instance)?;
    let file = runtime::config::load_for(&common.instance, common.config.as_deref())?;
    let Some(settings) = resolve(&file, &common.instance)? else {
        not_configured(&file, &common.instance);
        return Ok(());
    };
    let state_dir = runtime::state::resolve(&common.instance, common.state_dir.as_deref())?;
    // Every file and the host name are checked before anything starts.
    let connect = Connect::prepare(&settings)?;
    run(&settings, connect, &state_dir)?;
    Ok(())
}

/// Not an error: the unit is part of every instance's target, and an
/// instance without a broker has nothing to publish.
fn not_configured(file: &ConfigFile, instance: &str) {
    let files: Vec<String> = file.files().map(|p| p.display().to_string()).collect();
    info!(
        "no [mqtt] host for instance {instance} (read: {}); nothing to publish, exiting",
        if files.is_empty() { "no config file".to_owned() } else { files.join(", ") }
    );
    runtime::supervisor::ready("no [mqtt] host: nothing to publish");
    runtime::supervisor::stopping();
}

/// Runs the plant link of `settings.instance` until SIGINT / SIGTERM or a
/// fatal failure; the event queue lives in `state_dir`.
pub fn run(settings: &Settings, connect: Connect, state_dir: &Path) -> Result<(), RunError> {
    let instance = settings.instance.as_str();
    let mut process = Process::start("plant-link", instance)?;
    let queue = open_queue(&state_dir.join(FILE_NAME), settings.queue_max_events)?;
    let last = queue.last_event().and_then(after_of);
    let diagnosis = Inlet::<Diagnosis>::open(process.node(), instance, topic::DIAGNOSIS)?;
    let link = Inlet::<LinkHealth>::open(process.node(), instance, topic::LINK)?;
    let forwarder = Forwarder::new(settings.topics.clone(), settings.class_names.clone(), queue);
    let (threads, tx) = Threads::start(forwarder, connect)?;
    let reporter =
        Reporter::new(settings.state_interval.as_nanos() as u64, settings.period_s, last);
    let mut side = Side { reporter, tx, dropped: 0, dropping: false };
    process.ready(
        &Realtime::default(),
        &format!("fdi/{instance}/diagnosis → mqtt {}", settings.address()),
    );
    log_start(settings);
    let result = serve(&mut process, &threads, &diagnosis, &link, &mut side);
    process.stopping();
    let Side { tx, dropped, .. } = side;
    let fatal = threads.stop(tx);
    if dropped > 0 {
        warn!("{dropped} record(s) were dropped on the way to the forwarder (it was too slow)");
    }
    match fatal {
        Some(line) => Err(RunError::Broker(line)),
        None => result,
    }
}

/// The event queue at `path`, and what it holds from before said once.
fn open_queue(path: &Path, max_events: usize) -> Result<EventQueue, RunError> {
    let queue = EventQueue::open(path, max_events)?;
    if queue.skipped_lines() > 0 {
        warn!(
            "event queue {}: {} line(s) not understood were skipped",
            path.display(),
            queue.skipped_lines()
        );
    }
    if !queue.is_empty() {
        info!(
            "event queue {}: {} event(s) from before wait for the broker",
            path.display(),
            queue.len()
        );
    }
    Ok(queue)
}

fn log_start(settings: &Settings) {
    let instance = &settings.instance;
    info!(
        "plant-link {instance}: fdi/{instance}/diagnosis → mqtt {} ({}), topics {}, {}, {}; state at most every {} ms",
        settings.address(),
        match settings.security {
            Security::Plain => "plain TCP",
            Security::Tls { .. } => "TLS",
        },
        settings.topics.state,
        settings.topics.events,
        settings.topics.status,
        settings.state_interval.as_millis(),
    );
}

/// The loop: one wait (a diagnosis, the reporter's deadline, at most
/// [`MAX_WAIT`]), then the diagnoses, the link and the clock, until a stop;
/// then what came before the stop, and the latest state with it.
fn serve(
    process: &mut Process,
    threads: &Threads,
    diagnosis: &Inlet<Diagnosis>,
    link: &Inlet<LinkHealth>,
    side: &mut Side,
) -> Result<(), RunError> {
    // Samples published before the listener existed came without a wake-up.
    let mut more = true;
    while process.running() {
        let now = shared::monotonic_ns();
        process.tick(now);
        if threads.forwarder.is_finished() {
            return Err(RunError::ForwarderGone);
        }
        if !more {
            let timeout = side
                .reporter
                .deadline()
                .map_or(MAX_WAIT, |d| Duration::from_nanos(d.saturating_sub(now)))
                .min(MAX_WAIT);
            let woke = Wait::on([diagnosis.listener()]).with_deadline(timeout, now).wait()?;
            if woke.any_ready() {
                diagnosis.drain_events()?;
            }
        }
        more = side.take(diagnosis, BURST)?;
        side.take_links(link);
        side.on_clock();
    }
    let _ = side.take(diagnosis, usize::MAX);
    side.take_links(link);
    let out = side.reporter.flush(shared::monotonic_ns(), SystemTime::now());
    side.send(out);
    Ok(())
}

/// The forwarder and connection threads, and how they are stopped.
struct Threads {
    forwarder: JoinHandle<()>,
    /// Closed when the forwarder thread ends, however it ends.
    forwarder_done: Receiver<()>,
    /// Closed when the connection thread ends.
    net_done: Receiver<()>,
    /// Dropped to tell the connection thread to stop.
    stop: Sender<()>,
    fatal: FatalSlot,
}

impl Threads {
    /// Starts `forwarder` and the connection thread on `connect`; returns
    /// them and the diagnosis side's end of the forwarder's channel.
    fn start(
        forwarder: Forwarder<Client>,
        connect: Connect,
    ) -> Result<(Self, SyncSender<Msg<Client>>), RunError> {
        let (tx, rx) = std::sync::mpsc::sync_channel::<Msg<Client>>(CHANNEL);
        let (stop, stop_rx) = std::sync::mpsc::channel::<()>();
        let (net_done_tx, net_done) = std::sync::mpsc::channel::<()>();
        let (done_tx, forwarder_done) = std::sync::mpsc::channel::<()>();
        let fatal = FatalSlot::default();
        let forwarder = std::thread::Builder::new()
            .name("plant-link-fwd".into())
            .spawn(move || {
                let _done = done_tx;
                forward(forwarder, &rx);
            })
            .map_err(|e| RunError::Thread("forwarder", e))?;
        let (net_tx, net_fatal) = (tx.clone(), fatal.clone());
        // Not joined: at the end it may be inside a connection attempt,
        // which the process's exit ends.
        std::thread::Builder::new()
            .name("plant-link-net".into())
            .spawn(move || {
                let _done = net_done_tx;
                crate::net::run(&connect, &net_tx, &stop_rx, &net_fatal);
            })
            .map_err(|e| RunError::Thread("connection", e))?;
        Ok((Self { forwarder, forwarder_done, net_done, stop, fatal }, tx))
    }

    /// `offline` and the queue's last writes (for at most [`STOP_GRACE`]),
    /// the DISCONNECT on its way out (or else the broker sends the last
    /// will: `offline` all the same, only not from us); the fatal failure
    /// of the connection, if there was one.
    fn stop(self, tx: SyncSender<Msg<Client>>) -> Option<String> {
        let _ = tx.send(Msg::Shutdown);
        drop(tx);
        drop(self.stop);
        let _ = self.forwarder_done.recv_timeout(STOP_GRACE + Duration::from_millis(500));
        if self.forwarder.is_finished() {
            let _ = self.forwarder.join();
        }
        let _ = self.net_done.recv_timeout(Duration::from_secs(1));
        self.fatal.lock().unwrap_or_else(std::sync::PoisonError::into_inner).take()
    }
}

/// The diagnosis side: the reporter, and its end of the channel to the
/// forwarder, which never blocks.
struct Side {
    reporter: Reporter,
    tx: SyncSender<Msg<Client>>,
    dropped: u64,
    dropping: bool,
}

impl Side {
    /// Takes up to `most` diagnoses waiting; true if more may wait.
    fn take(&mut self, diagnosis: &Inlet<Diagnosis>, most: usize) -> Result<bool, IpcError> {
        for _ in 0..most {
            let Some(d) = diagnosis.receive()? else { return Ok(false) };
            let out = self.reporter.on_diagnosis(&d, shared::monotonic_ns(), SystemTime::now());
            self.send(out);
        }
        Ok(true)
    }

    fn take_links(&mut self, link: &Inlet<LinkHealth>) {
        while let Ok(Some(h)) = link.receive() {
            self.reporter.on_link(&h, shared::monotonic_ns());
        }
    }

    /// The state at the end of an interval, or `stale`, when due.
    fn on_clock(&mut self) {
        let now = shared::monotonic_ns();
        if self.reporter.deadline().is_some_and(|d| d <= now) {
            let out = self.reporter.on_tick(now, SystemTime::now());
            self.send(out);
        }
    }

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
