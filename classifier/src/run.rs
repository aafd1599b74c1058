//! The classifier process: [`run`] wires the state machine [`Classifier`]
//! to its ports with the runtime's skeleton ([`runtime::Process`],
//! [`runtime::wait::Wait`]).
//!
//! ```text
//! Process::start (lock, signals, node) → inlets estimates, link; outlets diagnosis, stats
//!   → Classifier::new (warm state, diagnosis log, latency.hlog) → screen thread
//!   → Process::ready (real time last, READY=1)
//!   loop { wait (estimates | link | tick 1 s on absolute time)
//!          estimates: at most BATCH → Classifier::on_estimate each
//!          link: the last report → Classifier::on_link
//!          tick: both inlets taken regardless (a lost notification), then Classifier::on_tick }
//!   → Process::stopping → screen stopped → Classifier::shutdown → the summary line
//! ```
//!
//! Nothing in the loop allocates: the wait is one `ppoll`, the samples are
//! read in place.

use std::sync::{Arc, Mutex};
use std::time::Duration;

use runtime::Process;
use runtime::wait::Wait;
use shared::{Delivery, Diagnosis, Estimate, Inlet, IpcError, LinkHealth, Outlet, Stats, topic};
use tracing::info;

use crate::config::{ScreenMode, Settings};
use crate::error::RunError;
use crate::logging::LogRing;
use crate::screen::Monitor;
use crate::screen::thread::{Output, ScreenThread};
use crate::screen::tui::Tui;
use crate::service::{Classifier, Outputs, RunSummary};

/// Estimates diagnosed per wake before the loop looks at the stop flag
/// again: the subscriber's buffer, so that a lossless burst cannot keep a
/// shutdown request waiting.
const BATCH: usize = shared::ipc::SUBSCRIBER_BUFFER;
/// The listeners' places in the wait.
const ESTIMATES: usize = 0;
const LINK: usize = 1;

/// The process's outputs: `fdi/<instance>/diagnosis` and `fdi/<instance>/stats`.
#[derive(Debug)]
struct Outlets {
    diagnosis: Outlet<Diagnosis>,
    stats: Outlet<Stats>,
}

impl Outputs for Outlets {
    fn diagnosis(&mut self, d: &Diagnosis) -> Result<usize, IpcError> {
        self.diagnosis.send(*d)
    }

    fn stats(&mut self, s: &Stats) -> Result<usize, IpcError> {
        self.stats.send(*s)
    }
}

/// The process's inputs: `fdi/<instance>/estimates` and `fdi/<instance>/link`.
#[derive(Debug)]
struct Inlets {
    estimates: Inlet<Estimate>,
    link: Inlet<LinkHealth>,
}

impl Inlets {
    /// Diagnoses the estimates waiting in the subscriber, at most [`BATCH`];
    /// returns whether more may be waiting.
    fn take_estimates<O: Outputs>(&self, core: &mut Classifier<O>) -> Result<bool, RunError> {
        for _ in 0..BATCH {
            let Some(sample) = self.estimates.receive()? else {
                return Ok(false);
            };
            core.on_estimate(&sample, shared::monotonic_ns());
        }
        Ok(true)
    }

    /// Takes every waiting link health report; the last one counts.
    fn take_link<O: Outputs>(&self, core: &mut Classifier<O>) -> Result<(), RunError> {
        let mut last = None;
        while let Some(sample) = self.link.receive()? {
            last = Some(*sample);
        }
        if let Some(l) = last {
            core.on_link(&l, shared::monotonic_ns());
        }
        Ok(())
    }
}

/// Runs the classifier process until SIGINT / SIGTERM (or `q` on the
/// dashboard). `ring`: where the logs go while the dashboard is up (from
/// [`crate::logging::init`]); its lines are written to stderr at the end.
pub fn run(settings: Settings, ring: Option<LogRing>) -> Result<RunSummary, RunError> {
    let result = run_inner(&settings, ring.clone());
    if let Some(r) = &ring {
        r.dump_to_stderr();
    }
    result
}

/// The screen's output and the monitor it draws, while a screen is on.
struct Screen {
    output: Output,
    monitor: Arc<Mutex<Monitor>>,
}

impl Screen {
    /// The screen `settings` ask for; none for [`ScreenMode::Off`].
    fn open(settings: &Settings) -> Result<Option<Self>, RunError> {
        let output = match settings.screen {
            ScreenMode::Tui => Output::Tui(Box::new(Tui::enter().map_err(RunError::Terminal)?)),
            ScreenMode::Plain => Output::Plain,
            ScreenMode::Auto | ScreenMode::Off => return Ok(None),
        };
        let monitor = Monitor::new(
            &settings.instance,
            &settings.model,
            settings.unknown_bound,
            settings.config.hold_estimates,
            settings.period_ms,
            settings.chart_span_s(),
        );
        Ok(Some(Self { output, monitor: Arc::new(Mutex::new(monitor)) }))
    }
}

fn run_inner(settings: &Settings, ring: Option<LogRing>) -> Result<RunSummary, RunError> {
    let instance = settings.instance.as_str();
    // One classifier per instance, before anything is published.
    let mut process = Process::start("classifier", instance)?;
    let node = process.node();
    let inlets = Inlets {
        estimates: Inlet::open(node, instance, topic::ESTIMATES)?,
        link: Inlet::open(node, instance, topic::LINK)?,
    };
    let outlets = Outlets {
        diagnosis: Outlet::open(node, instance, topic::DIAGNOSIS, settings.delivery())?,
        stats: Outlet::open(node, instance, topic::STATS, Delivery::RealTime)?,
    };
    let screen = Screen::open(settings)?;
    let monitor = screen.as_ref().map(|s| s.monitor.clone());
    let mut core = Classifier::new(settings, outlets, monitor, shared::monotonic_ns())?;
    let mut wait = Wait::on([inlets.estimates.listener(), inlets.link.listener()])
        .with_tick(Duration::from_secs(1), shared::monotonic_ns());
    // What is already waiting is taken before the first wait.
    let more = inlets.take_estimates(&mut core)?;
    let screen = match screen {
        Some(s) => {
            Some(ScreenThread::spawn(s.output, s.monitor, ring).map_err(RunError::Terminal)?)
        }
        None => None,
    };
    // Last: the screen and log threads are already running and keep
    // normal priority on any core.
    process.ready(
        &settings.config.realtime,
        &format!("fdi/{instance}/estimates → fdi/{instance}/diagnosis"),
    );
    let model = &settings.model;
    info!(
        "classifier {instance}: model {} ({} classes on {}), unknown past r² {:.3}, hold {} estimates; fdi/{instance}/estimates → fdi/{instance}/diagnosis ({:?}), fdi/{instance}/stats",
        model.name(),
        model.n_classes(),
        model.features().iter().map(|f| f.column()).collect::<Vec<_>>().join(", "),
        settings.unknown_bound,
        settings.config.hold_estimates,
        settings.delivery(),
    );
    if let Some((lo, hi)) = model.speed_range() {
        info!(
            "commissioned model: a class is named only at mean speeds {lo:.0}–{hi:.0} rpm (the range commissioned and its margin); elsewhere unknown"
        );
    }
    let outcome = run_loop(&mut process, &mut wait, &inlets, &mut core, more);
    process.stopping();
    if let Some(s) = screen {
        s.stop(Duration::from_secs(2));
    }
    let summary = core.shutdown();
    outcome?;
    let c = summary.counters;
    info!(
        "classifier {instance} stopped ({}): {} estimates, {} missing by gaps, {} log rows, {} publish errors, {} log errors",
        process.stop_reason(),
        c.estimates,
        c.seq_gaps,
        c.log_rows,
        c.publish_errors,
        c.log_errors
    );
    Ok(summary)
}

/// The loop, until the process is asked to stop or a port fails. `more`:
/// a batch of estimates left some waiting.
fn run_loop<O: Outputs>(
    process: &mut Process,
    wait: &mut Wait<'_, 2>,
    inlets: &Inlets,
    core: &mut Classifier<O>,
    mut more: bool,
) -> Result<(), RunError> {
    while process.running() {
        if more {
            // a burst left estimates waiting: take them before blocking again
            more = inlets.take_estimates(core)?;
        }
        // With estimates still waiting (their notifications already
        // consumed), only look at the other events and the tick.
        let woke = if more { wait.poll()? } else { wait.wait()? };
        process.tick(woke.now_ns);
        if woke.is_ready(ESTIMATES) {
            // The wait only says which listener is ready: its notification
            // (one datagram) is consumed here, once.
            inlets.estimates.drain_events()?;
            more |= inlets.take_estimates(core)?;
        }
        if woke.is_ready(LINK) {
            inlets.link.drain_events()?;
            inlets.take_link(core)?;
        }
        if woke.tick {
            // Both inlets once a second regardless: a safety net against
            // any lost notification.
            inlets.take_link(core)?;
            more |= inlets.take_estimates(core)?;
            core.on_tick(shared::monotonic_ns());
        }
    }
    Ok(())
}
