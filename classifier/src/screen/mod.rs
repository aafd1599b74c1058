//! What the classifier shows: the [`Monitor`] collects the facts (last
//! diagnosis, history, link health, latency histograms, counters) without
//! allocating per estimate; a [`View`] is a snapshot of them, taken a few
//! times a second by the screen thread ([`thread`]), which [`dashboard`]
//! draws with ratatui and [`View::plain_line`] says in one line for a
//! non-terminal. Drawing never holds up the diagnosis path.

pub mod dashboard;
pub mod thread;
pub mod tui;

use std::collections::VecDeque;

use hdrhistogram::Histogram;
use shared::{CLASS_NONE, CLASS_UNKNOWN, Departure, Diagnosis, DiagnosisState, LinkHealth, why};

use crate::model::{Feature, Model};

/// Counters of one run.
#[derive(Debug, Clone, Copy, Default, PartialEq, Eq)]
pub struct Counters {
    /// Estimates received (= diagnoses made).
    pub estimates: u64,
    /// Estimates missing by gaps in their sequence numbers.
    pub seq_gaps: u64,
    /// Times the sequence number went back (an upstream restart).
    pub seq_restarts: u64,
    /// Estimates with a non-finite R̂ or K̂_E (diagnosed unknown).
    pub nonfinite: u64,
    /// Diagnoses that could not be published.
    pub publish_errors: u64,
    /// Diagnoses published with no subscriber to receive them.
    pub unheard: u64,
    /// Log lines that could not be written (as of the last tick, and at the end).
    pub log_errors: u64,
    /// Log lines written (as of the last tick, and at the end).
    pub log_rows: u64,
}

/// Per-second means of R̂ and K̂_E over the chart span, in a ring that
/// never grows after construction.
#[derive(Debug, Clone)]
pub struct History {
    cap: usize,
    points: VecDeque<[f64; 3]>,
    bucket: i64,
    sum: [f64; 2],
    n: u32,
    latest_t: f64,
}

impl History {
    /// A history of `span_s` one-second points.
    pub fn new(span_s: u32) -> Self {
        let cap = span_s.max(1) as usize;
        Self {
            cap,
            points: VecDeque::with_capacity(cap),
            bucket: 0,
            sum: [0.0; 2],
            n: 0,
            latest_t: f64::NAN,
        }
    }

    /// Adds an estimate at motor time `t` \[s\].
    pub fn push(&mut self, t: f64, r: f64, ke: f64) {
        if !(t.is_finite() && r.is_finite() && ke.is_finite()) {
            return;
        }
        let k = t.floor() as i64;
        if self.n > 0 && k != self.bucket {
            self.close_bucket();
        }
        self.bucket = k;
        self.sum[0] += r;
        self.sum[1] += ke;
        self.n += 1;
        self.latest_t = t;
    }

    fn close_bucket(&mut self) {
        if self.points.len() == self.cap {
            self.points.pop_front();
        }
        let n = self.n as f64;
        self.points.push_back([self.bucket as f64 + 0.5, self.sum[0] / n, self.sum[1] / n]);
        self.sum = [0.0; 2];
        self.n = 0;
    }

    /// (seconds before the latest estimate, value) of feature `k` (0: R̂,
    /// 1: K̂_E), oldest first, including the bucket still filling.
    pub fn series(&self, k: usize) -> Vec<(f64, f64)> {
        let now = self.latest_t;
        let mut v: Vec<(f64, f64)> =
            self.points.iter().map(|p| (p[0] - now, p[1 + k])).filter(|p| p.0 <= 0.0).collect();
        if self.n > 0 {
            v.push((0.0, self.sum[k] / self.n as f64));
        }
        v
    }

    /// The span \[s\].
    pub fn span_s(&self) -> f64 {
        self.cap as f64
    }
}

/// Everything the screen shows, updated per estimate without allocating
/// (by the classifier only while a screen is on).
#[derive(Debug)]
pub struct Monitor {
    instance: String,
    model_name: String,
    features: Vec<Feature>,
    class_names: Vec<String>,
    class_means: Vec<[f64; 2]>,
    bound: f64,
    hold: u32,
    period_s: f64,
    last: Option<Diagnosis>,
    last_motor_time_s: f64,
    reported_for: u64,
    counters: Counters,
    link: Option<LinkHealth>,
    link_at_ns: u64,
    e2e: Histogram<u64>,
    own: Histogram<u64>,
    history: History,
    started_ns: u64,
}

/// Latency percentiles \[ms\].
#[derive(Debug, Clone, Copy, PartialEq, Default)]
pub struct Percentiles {
    /// Samples.
    pub count: u64,
    /// Median.
    pub p50: f64,
    /// 90th.
    pub p90: f64,
    /// 99th.
    pub p99: f64,
    /// 99.9th.
    pub p999: f64,
    /// Largest.
    pub max: f64,
}

fn histogram() -> Histogram<u64> {
    // 1 µs to 100 s in ns, 3 significant digits (SPEC §6); allocated once.
    Histogram::new_with_bounds(1_000, 100_000_000_000, 3).expect("valid histogram bounds")
}

fn percentiles(h: &Histogram<u64>) -> Percentiles {
    let ms = |v: u64| v as f64 / 1e6;
    Percentiles {
        count: h.len(),
        p50: ms(h.value_at_quantile(0.5)),
        p90: ms(h.value_at_quantile(0.9)),
        p99: ms(h.value_at_quantile(0.99)),
        p999: ms(h.value_at_quantile(0.999)),
        max: ms(h.max()),
    }
}

impl Monitor {
    /// A monitor for `model` on `instance`, whose frame period (one
    /// estimate each) is `period_ms`.
    pub fn new(
        instance: &str,
        model: &Model,
        bound: f64,
        hold: u32,
        period_ms: u8,
        span_s: u32,
    ) -> Self {
        let features = model.features().to_vec();
        let class_means = (0..model.n_classes())
            .map(|i| {
                let c = model.class(i);
                let mut m = [f64::NAN; 2];
                m[..features.len()].copy_from_slice(&c.mean[..features.len()]);
                m
            })
            .collect();
        Self {
            instance: instance.to_owned(),
            model_name: model.name().to_owned(),
            class_names: (0..model.n_classes()).map(|i| model.class_name(i).to_owned()).collect(),
            features,
            class_means,
            bound,
            hold,
            period_s: f64::from(period_ms) / 1000.0,
            last: None,
            last_motor_time_s: f64::NAN,
            reported_for: 0,
            counters: Counters::default(),
            link: None,
            link_at_ns: 0,
            e2e: histogram(),
            own: histogram(),
            history: History::new(span_s),
            started_ns: shared::monotonic_ns(),
        }
    }

    /// Records a published diagnosis; `motor_time_s` NaN if unknown,
    /// `reported_for` the estimates since the reported class changed.
    pub fn record(&mut self, d: &Diagnosis, motor_time_s: f64, reported_for: u64) {
        let s = &d.stamps;
        if s.sample_ns != 0 && s.diagnosis_published_ns > s.sample_ns {
            self.e2e.saturating_record(s.diagnosis_published_ns - s.sample_ns);
        }
        if s.estimate_published_ns != 0 && s.diagnosis_published_ns > s.estimate_published_ns {
            self.own.saturating_record(s.diagnosis_published_ns - s.estimate_published_ns);
        }
        let t = if motor_time_s.is_finite() {
            motor_time_s
        } else {
            shared::monotonic_ns().saturating_sub(self.started_ns) as f64 / 1e9
        };
        // the charts: the model's features (K̂_E beside a single one)
        let second = if self.features.len() > 1 { d.features[1] } else { d.motor.ke_v_per_rpm };
        self.history.push(t, d.features[0], second);
        self.last = Some(*d);
        self.last_motor_time_s = motor_time_s;
        self.reported_for = reported_for;
    }

    /// Records a link health report received at `now_ns`.
    pub fn record_link(&mut self, l: &LinkHealth, now_ns: u64) {
        self.link = Some(*l);
        self.link_at_ns = now_ns;
    }

    /// The counters, to update.
    pub fn counters_mut(&mut self) -> &mut Counters {
        &mut self.counters
    }

    /// The counters.
    pub fn counters(&self) -> &Counters {
        &self.counters
    }

    /// The last diagnosis.
    pub fn last(&self) -> Option<&Diagnosis> {
        self.last.as_ref()
    }

    /// End-to-end latency, sample instant → diagnosis published.
    pub fn e2e(&self) -> Percentiles {
        percentiles(&self.e2e)
    }

    /// The classifier's own latency, estimate published → diagnosis published.
    pub fn own(&self) -> Percentiles {
        percentiles(&self.own)
    }

    /// Sets the counters shown.
    pub fn set_counters(&mut self, c: Counters) {
        self.counters = c;
    }

    /// A snapshot for drawing, at `now_ns`.
    pub fn view(&self, now_ns: u64) -> View {
        let link_state = match &self.link {
            None => "no report",
            Some(_) if now_ns.saturating_sub(self.link_at_ns) > 3_000_000_000 => "stale",
            Some(l) if l.connected != 0 => "up",
            Some(_) => "DOWN",
        };
        View {
            instance: self.instance.clone(),
            model_name: self.model_name.clone(),
            features: self.features.iter().map(|f| f.column()).collect(),
            class_names: self.class_names.clone(),
            class_means: self.class_means.clone(),
            charted: [
                self.features[0].column(),
                self.features.get(1).map_or(Feature::Ke.column(), |f| f.column()),
            ],
            bound: self.bound,
            hold: self.hold,
            period_s: self.period_s,
            last: self.last,
            last_motor_time_s: self.last_motor_time_s,
            reported_for: self.reported_for,
            counters: self.counters,
            link: self.link,
            link_age_s: now_ns.saturating_sub(self.link_at_ns) as f64 / 1e9,
            link_state,
            e2e: self.e2e(),
            own: self.own(),
            series: [self.history.series(0), self.history.series(1)],
            span_s: self.history.span_s(),
        }
    }
}

/// What the screen shows at one instant: a copy, so that drawing holds no lock.
#[derive(Debug, Clone, PartialEq)]
pub struct View {
    /// Instance name.
    pub instance: String,
    /// Model name (`paper` or its file).
    pub model_name: String,
    /// Feature columns.
    pub features: Vec<&'static str>,
    /// Class names.
    pub class_names: Vec<String>,
    /// Class means of the two charted features (NaN where the model has none).
    pub class_means: Vec<[f64; 2]>,
    /// The two charted features: the model's, K̂_E beside a single one.
    pub charted: [&'static str; 2],
    /// Unknown bound on r².
    pub bound: f64,
    /// Hysteresis hold.
    pub hold: u32,
    /// The frame period \[s\]: one estimate each.
    pub period_s: f64,
    /// The last diagnosis.
    pub last: Option<Diagnosis>,
    /// Its motor time \[s\], NaN if unknown.
    pub last_motor_time_s: f64,
    /// Estimates since the reported class changed.
    pub reported_for: u64,
    /// Counters.
    pub counters: Counters,
    /// The last link health report.
    pub link: Option<LinkHealth>,
    /// Its age \[s\].
    pub link_age_s: f64,
    /// `up`, `DOWN`, `stale` or `no report`.
    pub link_state: &'static str,
    /// End-to-end latency.
    pub e2e: Percentiles,
    /// The classifier's own latency.
    pub own: Percentiles,
    /// (s before now, value) of the charted features.
    pub series: [Vec<(f64, f64)>; 2],
    /// Chart span \[s\].
    pub span_s: f64,
}

impl View {
    /// Class `c` in words: `2 +4 Ω on a phase`, `unknown fault`, `none yet`.
    pub fn class_text(&self, c: i32) -> String {
        class_text(&self.class_names, c)
    }

    /// One line with the facts of the dashboard, for a non-terminal.
    pub fn plain_line(&self) -> String {
        use std::fmt::Write;
        let mut s = format!("classifier {}:", self.instance);
        match &self.last {
            None => s.push_str(" no estimates yet"),
            Some(d) => {
                let _ = write!(
                    s,
                    " class {} | state {} | {} | instant {} | p",
                    self.class_text(d.reported_class),
                    d.state().as_str(),
                    size_text(d),
                    crate::fmt::class_label(d.instant_class)
                );
                let n = d.n_classes as usize;
                for p in &d.posteriors[..n] {
                    let _ = write!(s, " {p:.3}");
                }
                let r2 = d.mahalanobis2[..n].iter().cloned().fold(f64::INFINITY, f64::min);
                let _ = write!(
                    s,
                    " | R {:.4} Ω K_E {:.6} V/rpm r2min {:.2} | {}",
                    d.motor.r_ohm,
                    d.motor.ke_v_per_rpm,
                    r2,
                    change_text(d, self.period_s)
                );
                if self.last_motor_time_s.is_finite() {
                    let _ = write!(s, " t {:.1} s", self.last_motor_time_s);
                }
            }
        }
        let e = &self.e2e;
        if e.count == 0 {
            s.push_str(" | latency n/a");
        } else {
            let _ = write!(s, " | latency ms p50 {:.2} p99 {:.2} max {:.2}", e.p50, e.p99, e.max);
        }
        let _ = write!(s, " | link {}", self.link_state);
        if let Some(l) = &self.link {
            let bad = l.bad_sot + l.bad_eot + l.bad_checksum + l.bad_range;
            let _ = write!(s, " frames {} bad {} misses {}", l.frames_good, bad, l.deadline_misses);
        }
        let c = &self.counters;
        let _ = write!(s, " | estimates {} gaps {}", c.estimates, c.seq_gaps);
        if c.publish_errors + c.log_errors > 0 {
            let _ = write!(s, " publish errors {} log errors {}", c.publish_errors, c.log_errors);
        }
        s
    }
}

/// The change state and how sure the estimate is, in words: `change 12.3 s
/// ago (#3), level 0.05/0.01 | sd 0.0021 0.0150 | I 0.62 A T 33 °C`, at one
/// estimate per `period_s`.
pub fn change_text(d: &Diagnosis, period_s: f64) -> String {
    let since = if d.motor.since_change == u64::MAX {
        "no change yet".to_owned()
    } else {
        format!("change {:.1} s ago (#{})", d.motor.since_change as f64 * period_s, d.changes)
    };
    let mut s = format!(
        "{since}, level {:.2}/{:.2} | sd {:.4}",
        d.motor.change_level[0], d.motor.change_level[1], d.feature_sd[0]
    );
    if d.feature_sd[1].is_finite() {
        s.push_str(&format!(" {:.4}", d.feature_sd[1]));
    }
    s.push_str(&format!(" | I {:.3} A T {:.1} °C", d.motor.i_mean_a, d.motor.winding_c));
    s
}

/// The size of the departure from the healthy motor, and why the instant
/// decision named no class: `ΔR +0.165 Ω ± 0.004, Δī +0.001 A ± 0.010`, or
/// for an `unknown` diagnosis `unknown: ΔR +0.610 Ω ± 0.020 (between
/// classes)` ([`shared::Departure`], [`shared::why::text`]).
pub fn size_text(d: &Diagnosis) -> String {
    let mut s = Departure(&d.motor).to_string();
    if s.is_empty() {
        s.push_str("ΔR, Δī not known");
    }
    if d.state() == DiagnosisState::Unknown {
        s.insert_str(0, "unknown: ");
    }
    let w = why::text(d.why);
    if !w.is_empty() {
        s.push_str(" (");
        s.push_str(w);
        s.push(')');
    }
    s
}

/// Class `c` in words, from the class names.
pub fn class_text(names: &[String], c: i32) -> String {
    match c {
        CLASS_UNKNOWN => "unknown fault".to_owned(),
        CLASS_NONE => "none yet".to_owned(),
        c => match names.get(c as usize) {
            Some(n) => format!("{c} {n}"),
            None => format!("{c}"),
        },
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn history_keeps_its_span_of_one_second_means() {
        let mut sut = History::new(3);
        for k in 0..500 {
            let t = k as f64 * 0.02;
            sut.push(t, 2.0 + t.floor(), 0.03);
        }
        let s = sut.series(0);
        // buckets 6, 7, 8 closed, bucket 9 filling
        assert_eq!(s.len(), 4);
        assert_eq!(s[0].1, 8.0);
        assert_eq!(s[3], (0.0, 11.0));
        assert!(sut.points.capacity() >= 3 && sut.points.len() == 3);
    }

    #[test]
    fn plain_line_names_class_and_posteriors() {
        let model = Model::paper();
        let mut sut = Monitor::new("motor0", &model, 10.828, 50, 20, 60);
        let mut d = Diagnosis {
            n_classes: 5,
            reported_class: 3,
            instant_class: 3,
            motor: shared::MotorState { r_ohm: 2.592, ..Default::default() },
            ..Diagnosis::default()
        };
        d.posteriors[3] = 0.97;
        d.posteriors[2] = 0.03;
        sut.record(&d, 12.0, 100);
        let line = sut.view(shared::monotonic_ns()).plain_line();
        assert!(line.contains("class 3 +1 kg load | state ok"), "{line}");
        assert!(line.contains("p 0.000 0.000 0.030 0.970 0.000"), "{line}");
        assert!(line.contains("link no report"), "{line}");
        assert!(
            line.contains("state ok | ΔR +0.000 Ω ± 0.000, Δī +0.000 A ± 0.000 | instant 3"),
            "{line}"
        );
    }

    #[test]
    fn an_unknown_says_how_far_and_why() {
        let mut d = Diagnosis {
            n_classes: 5,
            reported_class: CLASS_UNKNOWN,
            instant_class: CLASS_UNKNOWN,
            state: DiagnosisState::Unknown as u8,
            why: why::BETWEEN,
            motor: shared::MotorState {
                delta_r_ohm: 0.6104,
                delta_r_sd: 0.0201,
                ..shared::MotorState::UNKNOWN
            },
            ..Diagnosis::default()
        };
        assert_eq!(size_text(&d), "unknown: ΔR +0.610 Ω ± 0.020 (between classes)");
        d.state = DiagnosisState::Ok as u8;
        d.why = why::NONE;
        d.motor.delta_i_a = 0.0;
        d.motor.delta_i_sd = 0.01;
        assert_eq!(size_text(&d), "ΔR +0.610 Ω ± 0.020, Δī +0.000 A ± 0.010");
        let unknown = Diagnosis { motor: shared::MotorState::UNKNOWN, ..d };
        assert_eq!(size_text(&unknown), "ΔR, Δī not known");
        let mut sut = Monitor::new("motor0", &Model::paper(), 10.828, 50, 20, 60);
        sut.record(&d, 1.0, 1);
        let line = sut.view(shared::monotonic_ns()).plain_line();
        assert!(line.contains("| ΔR +0.610 Ω ± 0.020, Δī +0.000 A ± 0.010 |"), "{line}");
    }
}
