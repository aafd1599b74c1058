//! The classifier's state machine, [`Classifier`]: it turns estimates,
//! link health reports and a once-a-second tick into diagnoses, the
//! instance's [`Stats`], the diagnosis log and `latency.hlog`.
//! The process (`run.rs`) feeds it from its ports.
//!
//! The machine does no I/O of its own beyond its logs: what it publishes
//! goes through [`Outputs`] (iceoryx2 outlets in the process, a recorder in
//! tests), and every step takes the time it happens at, so that tests
//! drive it in-process, step by step.
//!
//! The frame path ([`Classifier::on_estimate`]) is Bayes, one publish, and
//! plain stores: the log row is formatted on the log thread, the latency
//! histograms are written to disk on their own thread, and the dashboard's
//! [`Monitor`] is updated only while a screen is on. Nothing is allocated
//! per estimate (`tests/alloc.rs`).

use std::sync::atomic::Ordering;
use std::sync::{Arc, Mutex};

use runtime::latency::Latency;
use shared::{
    CLASS_NONE, Delivery, Diagnosis, DiagnosisState, Estimate, EstimatorCounters, IpcError,
    LatencySummary, LinkHealth, MAX_CLASSES, Stats,
};
use tracing::{debug, error, info, trace, warn};

use crate::config::Settings;
use crate::diagnoser::Diagnoser;
use crate::diagnosis_log::{DiagnosisLog, MotorClock};
use crate::error::RunError;
use crate::latency_log::LatencyLog;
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
/// Stages the classifier records: all of [`runtime::latency::STAGES`] but the
/// last (the hop to a launcher, which only the launcher sees).
const STAGES: usize = runtime::latency::STAGES.len() - 1;

/// Where the classifier's messages go.
pub trait Outputs {
    /// Publishes a diagnosis; returns how many subscribers received it.
    fn diagnosis(&mut self, d: &Diagnosis) -> Result<usize, IpcError>;
    /// Publishes the once-a-second summary; returns how many subscribers received it.
    fn stats(&mut self, s: &Stats) -> Result<usize, IpcError>;
}

/// The classifier as a state machine: one step per estimate
/// ([`Classifier::on_estimate`]), per link health report
/// ([`Classifier::on_link`]) and per second ([`Classifier::on_tick`]), then
/// [`Classifier::shutdown`]. See the module docs.
#[derive(Debug)]
pub struct Classifier<O: Outputs> {
    out: O,
    diagnoser: Diagnoser,
    class_names: Vec<String>,
    counters: Counters,
    /// Only while a screen is on.
    monitor: Option<Arc<Mutex<Monitor>>>,
    log: DiagnosisLog,
    /// The log's time axis, continued from its last row.
    clock: MotorClock,
    latency: Latency,
    hlog: Option<LatencyLog>,
    instance: String,
    model_id: u64,
    started_ns: u64,
    /// Frame period (ms), for the summary.
    period_ms: u8,
    pid: u32,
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
    /// The last diagnosis published (a heartbeat included).
    last: Option<Diagnosis>,
    /// When the last diagnosis of an estimate was published.
    last_diagnosis_ns: u64,
    /// Diagnoses of estimates published.
    published: u64,
    link: LinkHealth,
    estimator: EstimatorCounters,
    stats_seq: u64,
    interval_start_ns: u64,
    /// The last [`Stats`] published.
    last_stats: Option<Stats>,
}

impl<O: Outputs> Classifier<O> {
    /// A classifier for `settings`, started at `now_ns`, publishing on
    /// `out`: resumes the warm state, opens the diagnosis log and
    /// `<state_dir>/latency.hlog` (a failure of the latter is a warning).
    /// `monitor`: the dashboard's, while a screen is on.
    pub fn new(
        settings: &Settings,
        out: O,
        monitor: Option<Arc<Mutex<Monitor>>>,
        now_ns: u64,
    ) -> Result<Self, RunError> {
        let instance = settings.instance.as_str();
        let model = &settings.model;
        let model_id = model_identity(model);
        let warm_path = settings.state_dir.join("classifier.state");
        let prior = WarmState::resume(&warm_path, instance, model_id);
        if prior != CLASS_NONE {
            info!(
                "warm start: class {} was reported before; it is reported again at the first estimate that agrees",
                crate::fmt::class_label(prior)
            );
        }
        let log = DiagnosisLog::open(
            &settings.log,
            model.n_classes(),
            settings.period_ms,
            settings.storage,
            &settings.state_dir,
            settings.delivery() == Delivery::Lossless,
            Some(warm_path),
        )?;
        info!("diagnosis log {}", log.path().display());
        let period_ms = u64::from(settings.period_ms);
        let latency = Latency::new(period_ms * 1_000_000);
        let hlog_path = settings.state_dir.join("latency.hlog");
        let hlog = match LatencyLog::open(
            &hlog_path,
            settings.storage,
            &settings.state_dir,
            &latency.interval,
            now_ns,
        ) {
            Ok(h) => Some(h),
            Err(e) => {
                warn!("{e}; latency histograms are not saved (the stats topic still has them)");
                None
            }
        };
        let c = &settings.config;
        Ok(Self {
            out,
            diagnoser: Diagnoser::new(model.clone(), settings.unknown_bound, c.hold_estimates)
                .with_staleness(c.stale_after_ms, period_ms)
                .with_credibility(c.credible_posterior, c.settle_ms, period_ms)
                .with_line(c.undetected_max, settings.line())
                .with_prior(prior),
            class_names: (0..model.n_classes()).map(|i| model.class_name(i).to_owned()).collect(),
            counters: Counters::default(),
            monitor,
            clock: log.clock(),
            log,
            latency,
            hlog,
            instance: instance.to_owned(),
            model_id,
            started_ns: now_ns,
            period_ms: settings.period_ms,
            pid: std::process::id(),
            last_seq: None,
            last_reported: CLASS_NONE,
            last_state: DiagnosisState::Changing,
            last_error_ns: 0,
            suppressed_errors: 0,
            seconds: 0,
            gaps_reported: 0,
            stale_after_ms: c.stale_after_ms,
            since_tick: 0,
            last: None,
            last_diagnosis_ns: 0,
            published: 0,
            link: LinkHealth::default(),
            estimator: EstimatorCounters::default(),
            stats_seq: 0,
            interval_start_ns: now_ns,
            last_stats: None,
        })
    }

    /// Estimate `e`, received at `now_ns` (its `estimate_received_ns`):
    /// counts its sequence, diagnoses, publishes, logs, records the latency.
    pub fn on_estimate(&mut self, e: &Estimate, now_ns: u64) {
        self.since_tick += 1;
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
        if !(e.motor.r_ohm.is_finite() && e.motor.ke_v_per_rpm.is_finite()) {
            c.nonfinite += 1;
        }
        self.estimator = e.counters;
        let (mut d, _) = self.diagnoser.diagnose(e, now_ns);
        d.stamps.estimate_received_ns = now_ns;
        self.publish(d);
    }

    /// A link health report, received at `now_ns`.
    pub fn on_link(&mut self, l: &LinkHealth, now_ns: u64) {
        self.link = *l;
        if let Some(degraded) = self.diagnoser.on_link(l) {
            let line = self.diagnoser.line();
            if degraded {
                warn!(
                    ber = line.ber(),
                    undetected_per_frame = line.undetected_per_frame(),
                    "diagnosis degraded: the line is too poor to trust (an estimated {:.1e} frames per frame pass the checksum altered, above undetected_max); check the RS-485 cabling, shield and termination",
                    line.undetected_per_frame()
                );
            } else {
                info!(
                    ber = line.ber(),
                    undetected_per_frame = line.undetected_per_frame(),
                    "line recovered: diagnosis no longer degraded"
                );
            }
        }
        if let Some(m) = &self.monitor {
            m.lock().unwrap_or_else(|e| e.into_inner()).record_link(l, now_ns);
        }
    }

    /// Once a second, at `now_ns`: a `stale` heartbeat if no estimate came
    /// since the last tick and the stale time has passed; the interval's
    /// latency histograms to `latency.hlog`; the [`Stats`]; every
    /// `STATS_EVERY_S`, gap warnings and statistics.
    pub fn on_tick(&mut self, now_ns: u64) {
        if std::mem::take(&mut self.since_tick) == 0
            && let Some(d) = self.diagnoser.heartbeat(now_ns, self.started_ns)
        {
            self.publish(d);
        }
        self.refresh_log_counters();
        if let Some(m) = &self.monitor {
            m.lock().unwrap_or_else(|e| e.into_inner()).set_counters(self.counters);
        }
        let s = self.stats(now_ns);
        match &mut self.hlog {
            Some(h) => {
                h.write(&mut self.latency.interval, self.interval_start_ns, now_ns);
            }
            None => self.latency.reset_interval(),
        }
        self.interval_start_ns = now_ns;
        self.stats_seq += 1;
        if let Err(err) = self.out.stats(&s) {
            self.report_error(now_ns, || format!("stats {} not published: {err}", s.seq));
        }
        self.last_stats = Some(s);
        self.seconds += 1;
        if self.seconds.is_multiple_of(STATS_EVERY_S) {
            self.every_ten_seconds(&s);
        }
    }

    /// The [`Stats`] at `now_ns` (see [`Stats`] for the fields).
    fn stats(&self, now_ns: u64) -> Stats {
        let c = &self.counters;
        let mut s = Stats {
            seq: self.stats_seq,
            t_ns: now_ns,
            started_ns: self.started_ns,
            pid: self.pid,
            n_classes: self.class_names.len() as u32,
            reported_class: CLASS_NONE,
            instant_class: CLASS_NONE,
            state: DiagnosisState::Changing as u8,
            period_ms: self.period_ms,
            posterior: f64::NAN,
            motor: shared::MotorState::UNKNOWN,
            last_diagnosis_ns: self.last_diagnosis_ns,
            diagnoses: self.published,
            seq_gaps: c.seq_gaps,
            log_rows: c.log_rows,
            log_errors: c.log_errors,
            link: self.link,
            estimator: self.estimator,
            e2e_last: self.latency.e2e_interval(),
            e2e_total: self.latency.e2e_total(),
            deadline_misses: self.latency.deadline_misses,
            ber: self.diagnoser.line().ber(),
            undetected_rate: self.diagnoser.line().undetected_per_frame(),
            ..Stats::default()
        };
        if let Some(d) = &self.last {
            s.reported_class = d.reported_class;
            s.instant_class = d.instant_class;
            s.state = d.state;
            // the estimate's view of the motor, the departure's size with it
            s.motor = d.motor;
            s.changes = d.changes;
            s.last_seq = d.seq;
            if self.published > 0 {
                s.posterior = posterior(d);
            }
        }
        s
    }

    /// The last [`Stats`] published.
    pub fn last_stats(&self) -> Option<&Stats> {
        self.last_stats.as_ref()
    }

    /// The counters so far.
    pub fn counters(&self) -> Counters {
        self.counters
    }

    /// The outputs.
    pub fn outputs(&self) -> &O {
        &self.out
    }

    /// The outputs, to take what they hold (tests).
    pub fn outputs_mut(&mut self) -> &mut O {
        &mut self.out
    }

    /// Writes the last interval's histograms and every queued log row, stops
    /// the writer threads; the counters at the end.
    pub fn shutdown(mut self) -> RunSummary {
        if let Some(mut h) = self.hlog.take() {
            let now = shared::monotonic_ns().max(self.interval_start_ns);
            if self.latency.interval.iter().any(|h| !h.is_empty()) {
                h.write(&mut self.latency.interval, self.interval_start_ns, now);
            }
            if h.skipped() > 0 {
                warn!("latency log: {} intervals not written (its writer was behind)", h.skipped());
            }
            h.finish();
        }
        let stats = self.log.stats().clone();
        self.log.finish();
        let not_written = stats.rows_not_written.load(Ordering::Relaxed);
        let dropped = stats.rows_dropped.load(Ordering::Relaxed);
        if not_written + dropped > 0 {
            warn!(
                "diagnosis log: {not_written} rows not written (disk), {dropped} dropped (queue full)"
            );
        }
        let counters = Counters {
            log_rows: stats.rows_written.load(Ordering::Relaxed),
            log_errors: not_written + dropped,
            ..self.counters
        };
        RunSummary { counters, reported_class: self.last_reported }
    }

    fn refresh_log_counters(&mut self) {
        let stats = self.log.stats();
        self.counters.log_rows = stats.rows_written.load(Ordering::Relaxed);
        self.counters.log_errors = stats.rows_not_written.load(Ordering::Relaxed)
            + stats.rows_dropped.load(Ordering::Relaxed);
    }

    /// Publishes, logs, records and shows `d`.
    fn publish(&mut self, mut d: Diagnosis) {
        d.stamps.diagnosis_published_ns = shared::monotonic_ns();
        let sent = self.out.diagnosis(&d);
        let heartbeat = d.is_heartbeat();
        match sent {
            Ok(n) => {
                if n == 0 {
                    self.counters.unheard += 1;
                }
                if !heartbeat {
                    self.published += 1;
                }
            }
            Err(err) => {
                self.counters.publish_errors += 1;
                self.report_error(d.stamps.diagnosis_published_ns, || {
                    format!("diagnosis {} not published: {err}", d.seq)
                });
            }
        }
        if !heartbeat {
            // Recorded after the send, so as not to delay it; the stamp is the same.
            let stages = runtime::latency::stage_ns(&d.stamps, d.stamps.sample_ns, 0);
            self.latency.record(&stages[..STAGES]);
            self.last_diagnosis_ns = d.stamps.diagnosis_published_ns;
        }
        let t = self.clock.at(d.seq, d.stamps.sample_ns);
        self.log.append(&d, t);
        if let Some(m) = &self.monitor {
            let mut m = m.lock().unwrap_or_else(|e| e.into_inner());
            m.record(&d, t, self.diagnoser.hysteresis().reported_for());
            m.set_counters(self.counters);
        }
        self.last = Some(d);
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
                "reported class now {} (was {}) at estimate {}, R̂ {:.4} Ω, state {}, {}",
                class_text(&self.class_names, d.reported_class),
                class_text(&self.class_names, self.last_reported),
                d.seq,
                d.motor.r_ohm,
                state.as_str(),
                crate::screen::size_text(&d)
            );
            self.last_reported = d.reported_class;
            // The warm state is the last class actually named (stale and
            // changing name none, and keep the class before as the prior).
            if d.reported_class != CLASS_NONE {
                self.log.save_warm(WarmState::new(&self.instance, self.model_id, d.reported_class));
            }
        }
        trace!(
            seq = d.seq,
            r_ohm = d.motor.r_ohm,
            instant = d.instant_class,
            reported = d.reported_class,
            "diagnosis"
        );
    }

    /// Every [`STATS_EVERY_S`]: gap warnings and statistics.
    fn every_ten_seconds(&mut self, s: &Stats) {
        let c = self.counters;
        if c.seq_gaps > self.gaps_reported {
            warn!(
                "{} estimates missing by sequence gaps in the last {STATS_EVERY_S} s ({} in all)",
                c.seq_gaps - self.gaps_reported,
                c.seq_gaps
            );
            self.gaps_reported = c.seq_gaps;
        }
        let ms = |v: u64| v as f64 / 1e6;
        let e: &LatencySummary = &s.e2e_total;
        debug!(
            "stats: {} estimates, {} gaps, {} unheard, {} publish errors, {} log rows, {} log errors; latency ms p50 {:.3} p99 {:.3} max {:.3}; {} deadline misses",
            c.estimates,
            c.seq_gaps,
            c.unheard,
            c.publish_errors,
            c.log_rows,
            c.log_errors,
            ms(e.p50_ns),
            ms(e.p99_ns),
            ms(e.max_ns),
            s.deadline_misses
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

/// The posterior of the reported class, or of the most probable class
/// while none is reported.
fn posterior(d: &Diagnosis) -> f64 {
    let n = (d.n_classes as usize).min(MAX_CLASSES);
    match usize::try_from(d.reported_class) {
        Ok(c) if c < n => d.posteriors[c],
        _ => d.posteriors[..n].iter().copied().fold(f64::NAN, f64::max),
    }
}
