//! The classifier process: subscribe to estimates (and link health), block
//! on an iceoryx2 wait set, diagnose each estimate, publish, log, show.

use core::time::Duration;
use std::sync::{Arc, Mutex};

use iceoryx2::prelude::*;
use iceoryx2::waitset::WaitSetRunResult;
use shared::{Diagnosis, DiagnosisState, Estimate, Inlet, InstanceLock, LinkHealth, Outlet, Topic};
use tracing::{debug, error, info, trace, warn};

use crate::config::{ScreenMode, Settings};
use crate::diagnoser::Diagnoser;
use crate::diagnosis_log::DiagnosisLog;
use crate::error::RunError;
use crate::logging::LogRing;
use crate::screen::thread::{Output, ScreenThread};
use crate::screen::tui::Tui;
use crate::screen::{Counters, Monitor, class_text};
use crate::warm::{WarmState, model_identity};

/// What a run did.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub struct RunSummary {
    /// The counters at the end.
    pub counters: Counters,
    /// The reported class at the end.
    pub reported_class: i32,
}

/// Seconds between periodic statistics (debug) and gap warnings.
const STATS_EVERY_S: u64 = 10;
const SECOND_NS: u64 = 1_000_000_000;
/// Estimates diagnosed per wake before the loop looks at the shutdown flag:
/// the subscriber's buffer.
const BATCH: usize = shared::ipc::SUBSCRIBER_BUFFER;

/// The per-estimate state and its outputs.
struct Core<'a> {
    diagnoser: Diagnoser,
    class_names: Vec<String>,
    counters: Counters,
    monitor: Arc<Mutex<Monitor>>,
    outlet: &'a Outlet<Diagnosis>,
    log: DiagnosisLog,
    instance: &'a str,
    model_id: u64,
    started_ns: u64,
    last_seq: Option<u64>,
    last_reported: i32,
    last_state: DiagnosisState,
    last_error_ns: u64,
    suppressed_errors: u64,
    seconds: u64,
    gaps_reported: u64,
    stale_after_ms: u64,
    /// Estimates taken since the last tick.
    since_tick: u64,
}

impl Core<'_> {
    fn on_estimate(&mut self, e: &Estimate) {
        let c = &mut self.counters;
        c.estimates += 1;
        if let Some(last) = self.last_seq {
            if e.seq > last + 1 {
                c.seq_gaps += e.seq - last - 1;
            } else if e.seq <= last {
                c.seq_restarts += 1;
                info!("estimate sequence went back from {last} to {}: upstream restarted", e.seq);
            }
        }
        self.last_seq = Some(e.seq);
        if !(e.r_ohm.is_finite() && e.ke_v_per_rpm.is_finite()) {
            c.nonfinite += 1;
        }
        let (d, _) = self.diagnoser.diagnose(e, e.stamps.estimate_received_ns);
        self.publish(d);
    }

    /// Once a second without estimates: a `stale` heartbeat once the stale
    /// time has passed.
    fn on_quiet(&mut self, now_ns: u64) {
        if let Some(d) = self.diagnoser.heartbeat(now_ns, self.started_ns) {
            self.publish(d);
        }
    }

    /// Publishes, logs and shows `d`.
    fn publish(&mut self, mut d: Diagnosis) {
        d.stamps.diagnosis_published_ns = shared::monotonic_ns();
        match self.outlet.send(d) {
            Ok(0) => self.counters.unheard += 1,
            Ok(_) => {}
            Err(err) => {
                self.counters.publish_errors += 1;
                self.report_error(d.stamps.diagnosis_published_ns, || {
                    format!("diagnosis {} not published: {err}", d.seq)
                });
            }
        }
        let t = self.diagnoser.motor_time_s(d.stamps.sample_ns);
        self.log.append(&d, t);
        let stats = self.log.stats();
        self.counters.log_rows = stats.rows_written.load(std::sync::atomic::Ordering::Relaxed);
        self.counters.log_errors =
            stats.rows_not_written.load(std::sync::atomic::Ordering::Relaxed)
                + stats.rows_dropped.load(std::sync::atomic::Ordering::Relaxed);
        {
            let mut m = self.monitor.lock().unwrap_or_else(|e| e.into_inner());
            m.record(&d, t, self.diagnoser.hysteresis().reported_for());
            m.set_counters(self.counters);
        }
        let state = d.state();
        if state != self.last_state {
            match state {
                DiagnosisState::Stale => warn!(
                    "diagnosis stale: no updated estimate for {} ms (motor stopped, no excitation, or the line down)",
                    self.stale_after_ms
                ),
                _ if self.last_state == DiagnosisState::Stale => {
                    info!(
                        "estimates updated again at estimate {}; diagnosis {}",
                        d.seq,
                        state.as_str()
                    )
                }
                _ => {}
            }
            self.last_state = state;
        }
        if d.reported_class != self.last_reported {
            info!(
                "reported class now {} (was {}) at estimate {}, R̂ {:.4} Ω, state {}",
                class_text(&self.class_names, d.reported_class),
                class_text(&self.class_names, self.last_reported),
                d.seq,
                d.r_ohm,
                state.as_str()
            );
            self.last_reported = d.reported_class;
            // The warm state is the last class actually named (stale and
            // changing name none, and keep the class before as the prior).
            if d.reported_class != shared::CLASS_NONE {
                self.log.save_warm(WarmState::new(self.instance, self.model_id, d.reported_class));
            }
        }
        trace!(
            seq = d.seq,
            r_ohm = d.r_ohm,
            instant = d.instant_class,
            reported = d.reported_class,
            "diagnosis"
        );
    }

    /// Diagnoses the estimates waiting in the subscriber, at most [`BATCH`]
    /// (so that a lossless burst still lets the loop see a shutdown request);
    /// returns whether more may be waiting.
    fn take_estimates(&mut self, inlet: &Inlet<Estimate>) -> Result<bool, RunError> {
        for _ in 0..BATCH {
            let Some(sample) = inlet.receive()? else {
                return Ok(false);
            };
            let mut e: Estimate = *sample;
            drop(sample);
            e.stamps.estimate_received_ns = shared::monotonic_ns();
            self.since_tick += 1;
            self.on_estimate(&e);
        }
        Ok(true)
    }

    /// Takes every waiting link health report; the last one counts.
    fn take_link(&mut self, inlet: &Inlet<LinkHealth>) -> Result<(), RunError> {
        let mut last = None;
        while let Some(sample) = inlet.receive()? {
            last = Some(*sample);
        }
        if let Some(l) = last {
            self.monitor
                .lock()
                .unwrap_or_else(|e| e.into_inner())
                .record_link(&l, shared::monotonic_ns());
        }
        Ok(())
    }

    /// Once a second: every [`STATS_EVERY_S`], gap warnings and statistics.
    fn on_second(&mut self) {
        self.seconds += 1;
        if !self.seconds.is_multiple_of(STATS_EVERY_S) {
            return;
        }
        let c = self.counters;
        if c.seq_gaps > self.gaps_reported {
            warn!(
                "{} estimates missing by sequence gaps in the last {STATS_EVERY_S} s ({} in all)",
                c.seq_gaps - self.gaps_reported,
                c.seq_gaps
            );
            self.gaps_reported = c.seq_gaps;
        }
        let e = self.monitor.lock().unwrap_or_else(|e| e.into_inner()).e2e();
        debug!(
            "stats: {} estimates, {} gaps, {} unheard, {} publish errors, {} log rows, {} log errors; latency ms p50 {:.3} p99 {:.3} max {:.3}",
            c.estimates,
            c.seq_gaps,
            c.unheard,
            c.publish_errors,
            c.log_rows,
            c.log_errors,
            e.p50,
            e.p99,
            e.max
        );
    }

    /// Data lost: error, at most once a second, with the count held back.
    fn report_error(&mut self, now_ns: u64, message: impl FnOnce() -> String) {
        if now_ns.saturating_sub(self.last_error_ns) >= SECOND_NS {
            let held = std::mem::take(&mut self.suppressed_errors);
            if held > 0 {
                error!("{} ({held} more such errors in the last second)", message());
            } else {
                error!("{}", message());
            }
            self.last_error_ns = now_ns;
        } else {
            self.suppressed_errors += 1;
        }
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

fn ws_err(what: &str, e: impl core::fmt::Debug) -> RunError {
    RunError::WaitSet(format!("{what} failed ({e:?})"))
}

fn run_inner(settings: &Settings, ring: Option<LogRing>) -> Result<RunSummary, RunError> {
    let instance = settings.instance.as_str();
    // One classifier per instance, before anything is published.
    let _lock = InstanceLock::acquire(instance, "classifier")?;
    shared::shutdown::install().map_err(RunError::Signals)?;
    let model = &settings.model;
    let node = shared::ipc::node("classifier")?;
    let estimates = Inlet::<Estimate>::open(&node, instance, Topic::Estimates)?;
    let link = Inlet::<LinkHealth>::open(&node, instance, Topic::Link)?;
    let outlet = Outlet::<Diagnosis>::open(&node, instance, Topic::Diagnosis, settings.delivery)?;
    let model_id = model_identity(model);
    let warm_path = settings.state_dir.join("classifier.state");
    let prior = WarmState::resume(&warm_path, instance, model_id);
    if prior != shared::CLASS_NONE {
        info!(
            "warm start: class {} was reported before; it is reported again at the first estimate that agrees",
            crate::fmt::class_label(prior)
        );
    }
    let log = DiagnosisLog::open(
        &settings.log,
        model.n_classes(),
        settings.storage,
        &settings.state_dir,
        settings.delivery == shared::Delivery::Lossless,
        Some(warm_path),
    )?;
    info!("diagnosis log {}", log.path().display());
    let monitor = Arc::new(Mutex::new(Monitor::new(
        instance,
        model,
        settings.unknown_bound,
        settings.hold,
        settings.chart_span_s,
    )));
    let mut core = Core {
        diagnoser: Diagnoser::new(model.clone(), settings.unknown_bound, settings.hold)
            .with_staleness(settings.stale_after_ms, settings.period_ms)
            .with_credibility(settings.credible_posterior, settings.settle_ms, settings.period_ms)
            .with_prior(prior),
        class_names: (0..model.n_classes()).map(|i| model.class_name(i).to_owned()).collect(),
        counters: Counters::default(),
        monitor: monitor.clone(),
        outlet: &outlet,
        log,
        instance,
        model_id,
        started_ns: shared::monotonic_ns(),
        last_seq: None,
        last_reported: shared::CLASS_NONE,
        last_state: DiagnosisState::Changing,
        last_error_ns: 0,
        suppressed_errors: 0,
        seconds: 0,
        gaps_reported: 0,
        stale_after_ms: settings.stale_after_ms,
        since_tick: 0,
    };

    let waitset = WaitSetBuilder::new()
        .signal_handling_mode(SignalHandlingMode::Disabled)
        .create::<ipc::Service>()
        .map_err(|e| ws_err("create", e))?;
    let est_guard = waitset
        .attach_notification(estimates.listener())
        .map_err(|e| ws_err("attach estimates", e))?;
    let link_guard =
        waitset.attach_notification(link.listener()).map_err(|e| ws_err("attach link", e))?;
    let tick_guard = waitset
        .attach_interval(Duration::from_secs(1))
        .map_err(|e| ws_err("attach interval", e))?;
    // Inlet::open creates the subscriber before its listener: samples that
    // arrived in between came without a wake-up. Take them now (and once a
    // second, as a safety net against any lost notification).
    let mut more = core.take_estimates(&estimates)?;
    let output = match settings.screen {
        ScreenMode::Tui => Some(Output::Tui(Box::new(Tui::enter().map_err(RunError::Terminal)?))),
        ScreenMode::Plain => Some(Output::Plain),
        _ => None,
    };
    let screen = match output {
        Some(o) => Some(ScreenThread::spawn(o, monitor.clone(), ring).map_err(RunError::Terminal)?),
        None => None,
    };
    // Last, from this thread: the screen and log threads are already
    // running and keep normal priority on any core.
    for w in settings.realtime.apply() {
        warn!("{w}");
    }
    let mut watchdog = shared::supervisor::Watchdog::from_env();
    shared::supervisor::ready(&format!("fdi/{instance}/estimates → fdi/{instance}/diagnosis"));
    info!(
        "classifier {instance}: model {} ({} classes on {}), unknown past r² {:.3}, hold {} estimates; fdi/{instance}/estimates → fdi/{instance}/diagnosis ({:?})",
        model.name(),
        model.n_classes(),
        model.features().iter().map(|f| f.column()).collect::<Vec<_>>().join(", "),
        settings.unknown_bound,
        settings.hold,
        settings.delivery,
    );

    let mut fatal: Option<RunError> = None;
    while !shared::shutdown::requested() {
        watchdog.tick(shared::monotonic_ns());
        if more {
            // a burst left estimates waiting: take them before blocking again
            match core.take_estimates(&estimates) {
                Ok(m) => more = m,
                Err(e) => fatal = Some(e),
            }
        }
        // with estimates still waiting, only look at the other events
        let timeout = if more { Duration::ZERO } else { Duration::MAX };
        let outcome = if fatal.is_some() {
            Ok(WaitSetRunResult::AllEventsHandled)
        } else {
            waitset.wait_and_process_once_with_timeout(
                |id| {
                    let step = if id.has_event_from(&est_guard) {
                        estimates
                            .drain_events()
                            .map_err(RunError::from)
                            .and_then(|()| core.take_estimates(&estimates))
                    } else if id.has_event_from(&link_guard) {
                        link.drain_events()
                            .map_err(RunError::from)
                            .and_then(|()| core.take_link(&link))
                            .map(|()| false)
                    } else if id.has_event_from(&tick_guard) {
                        core.on_second();
                        let r =
                            core.take_link(&link).and_then(|()| core.take_estimates(&estimates));
                        if std::mem::take(&mut core.since_tick) == 0 {
                            core.on_quiet(shared::monotonic_ns());
                        }
                        r
                    } else {
                        Ok(false)
                    };
                    match step {
                        Ok(m) => {
                            more |= m;
                            CallbackProgression::Continue
                        }
                        Err(e) => {
                            fatal = Some(e);
                            CallbackProgression::Stop
                        }
                    }
                },
                timeout,
            )
        };
        let failed = match (fatal.take(), outcome) {
            (Some(e), _) => Some(e),
            (None, Err(e)) => Some(ws_err("wait", e)),
            (None, Ok(_)) => None,
        };
        if let Some(e) = failed {
            shared::supervisor::stopping();
            if let Some(s) = screen {
                s.stop(Duration::from_secs(2));
            }
            return Err(e);
        }
    }
    shared::supervisor::stopping();
    if let Some(s) = screen {
        s.stop(Duration::from_secs(2));
    }
    let stats = core.log.stats().clone();
    let c = core.counters;
    let log = core.log;
    log.finish();
    let not_written = stats.rows_not_written.load(std::sync::atomic::Ordering::Relaxed);
    let dropped = stats.rows_dropped.load(std::sync::atomic::Ordering::Relaxed);
    if not_written + dropped > 0 {
        warn!(
            "diagnosis log: {not_written} rows not written (disk), {dropped} dropped (queue full)"
        );
    }
    let c = Counters {
        log_rows: stats.rows_written.load(std::sync::atomic::Ordering::Relaxed),
        log_errors: not_written + dropped,
        ..c
    };
    info!(
        "classifier {instance} stopped ({}): {} estimates, {} missing by gaps, {} log rows, {} publish errors, {} log errors",
        match shared::shutdown::signal() {
            libc::SIGINT => "SIGINT",
            libc::SIGTERM => "SIGTERM",
            _ => "request",
        },
        c.estimates,
        c.seq_gaps,
        c.log_rows,
        c.publish_errors,
        c.log_errors
    );
    Ok(RunSummary { counters: c, reported_class: core.last_reported })
}
