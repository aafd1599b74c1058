//! The diagnosis log: one CSV line per diagnosis, written off the
//! diagnosis path by a [`runtime::LogThread`] into a rotating
//! [`runtime::RotatingLog`].
//!
//! Columns: `seq,motor_time_s,r_ohm,ke_v_per_rpm,class,p0,…,p{n−1},latency_us,instant_class,nearest_class,min_mahalanobis2,sample_ns,state`,
//! then `r20_norm_ohm,i_mean_a,winding_c,x0,x0_sd,x1,x1_sd,since_change_s,changes,change_level`,
//! then `delta_r_ohm,delta_r_sd,delta_i_a,delta_i_sd,why`, then `time`.
//!
//! - `class`: the reported class (after hysteresis): its number, `unknown`
//!   (the nearest class is past the χ² bound), or `none` (no class is
//!   reported: see `state`). `instant_class`: this estimate's own
//!   decision, a number or `unknown`.
//! - `state`: `ok` (a class is reported), `changing` (no class has held
//!   yet), `unknown`, `stale` (no updated estimate for
//!   `[classifier] stale_after_ms`; a stale row without a frame has empty
//!   `motor_time_s`, `latency_us` and `sample_ns` 0), or `degraded`.
//! - `motor_time_s`: the motor's time, frames × period ([`MotorClock`]):
//!   0 at the log's first row, and continued from the log's last row when
//!   a run appends to it (a restart of any process), so it never goes
//!   back; in fast mode too. `sample_ns` is the absolute CLOCK_MONOTONIC
//!   sample instant, for joining with other records; `time` the wall
//!   clock at it (RFC 3339, UTC, milliseconds), for a person.
//! - `latency_us`: sample instant to diagnosis published, end to end (SPEC §6).
//! - Empty `motor_time_s` / `latency_us` where a stamp is missing (0).
//! - `delta_r_ohm`, `delta_i_a`: the size of the departure from the healthy
//!   motor whatever the class (ΔR̂ in Ω, Δī in A, [`shared::MotorState`]),
//!   `delta_r_sd`, `delta_i_sd` their standard deviations; empty where
//!   unknown.
//! - `why`: why the instant decision named no class, as a sentence
//!   ([`shared::why::text`], CSV-quoted if it needs to be); empty when it
//!   named one.
//!
//! Whole lines only, in every file, current or rotated; a torn last line
//! (power loss) is cut at open; a file with another header (another model
//! or version) is rotated out, not appended to; a full disk pauses the log
//! and counts the rows not written (see [`runtime::storage`]).

use std::path::{Path, PathBuf};
use std::sync::Arc;

use runtime::{LogStats, LogThread, RotatingLog, StorageConfig};
use shared::Diagnosis;

use crate::error::LogError;
use crate::fmt::{push_class, push_fixed, push_int, push_prob, push_r2};
use crate::warm::WarmState;

/// The header line (without newline) for a model of `n_classes` classes.
pub fn header(n_classes: usize) -> String {
    let mut h = String::from("seq,motor_time_s,r_ohm,ke_v_per_rpm,class");
    for i in 0..n_classes {
        h.push_str(&format!(",p{i}"));
    }
    h.push_str(",latency_us,instant_class,nearest_class,min_mahalanobis2,sample_ns,state");
    h.push_str(
        ",r20_norm_ohm,i_mean_a,winding_c,x0,x0_sd,x1,x1_sd,since_change_s,changes,change_level",
    );
    h.push_str(",delta_r_ohm,delta_r_sd,delta_i_a,delta_i_sd,why,time");
    h
}

/// Appends the line of `d` (with its newline) to `buf`. `motor_time_s`:
/// NaN if unknown; `period_s`: the frame period, one estimate each (for
/// `since_change_s`). Allocates nothing once `buf` has grown. The numbers go
/// through `crate::fmt::push_fixed`: the same bytes as `{:.N}`, cheaper.
pub fn format_row(
    buf: &mut Vec<u8>,
    d: &Diagnosis,
    row: RowTimes<'_>,
    n_classes: usize,
    period_s: f64,
) {
    let motor_time_s = row.motor_time_s;
    let n = n_classes.min(d.n_classes as usize);
    push_int(buf, d.seq);
    buf.push(b',');
    if motor_time_s.is_finite() {
        push_fixed(buf, motor_time_s, 3);
    }
    buf.push(b',');
    push_fixed(buf, d.motor.r_ohm, 6);
    buf.push(b',');
    push_fixed(buf, d.motor.ke_v_per_rpm, 8);
    buf.push(b',');
    push_class(buf, d.reported_class);
    for i in 0..n_classes {
        buf.push(b',');
        if i < n {
            push_prob(buf, d.posteriors[i]);
        }
    }
    buf.push(b',');
    let s = &d.stamps;
    if s.sample_ns != 0 && s.diagnosis_published_ns >= s.sample_ns {
        push_fixed(buf, (s.diagnosis_published_ns - s.sample_ns) as f64 / 1e3, 1);
    }
    let nearest = nearest(d, n);
    buf.push(b',');
    push_class(buf, d.instant_class);
    buf.push(b',');
    push_int(buf, nearest);
    buf.push(b',');
    push_r2(buf, if n > 0 { d.mahalanobis2[nearest] } else { f64::NAN });
    buf.push(b',');
    push_int(buf, s.sample_ns);
    buf.push(b',');
    buf.extend_from_slice(d.state().as_str().as_bytes());
    // the change state and how sure the estimate is (empty where unknown)
    for v in [d.motor.r20_norm_ohm, d.motor.i_mean_a, d.motor.winding_c] {
        push_num(buf, v, 5);
    }
    for k in 0..2 {
        push_num(buf, d.features[k], 6);
        push_num(buf, d.feature_sd[k], 6);
    }
    buf.push(b',');
    if d.motor.since_change != u64::MAX {
        push_fixed(buf, d.motor.since_change as f64 * period_s, 2);
    }
    buf.push(b',');
    push_int(buf, d.changes);
    buf.push(b',');
    push_fixed(buf, d.motor.change_level[0].max(d.motor.change_level[1]), 3);
    // the departure's size, whatever the class, and why no class
    let m = &d.motor;
    for v in [m.delta_r_ohm, m.delta_r_sd, m.delta_i_a, m.delta_i_sd] {
        push_num(buf, v, 6);
    }
    buf.push(b',');
    push_text(buf, shared::why::text(d.why));
    buf.push(b',');
    if let (Some(ns), Some(fmt)) = (row.wall_ns, row.format) {
        let _ = time::OffsetDateTime::from_unix_timestamp_nanos(ns)
            .map_err(|_| ())
            .and_then(|t| t.format_into(buf, fmt).map_err(|_| ()));
    }
    buf.push(b'\n');
}

/// A row's times: its motor time (NaN if unknown) and the wall clock at its
/// frame's sample (ns since the Unix epoch, UTC) with the format for it.
#[derive(Debug, Clone, Copy)]
pub struct RowTimes<'a> {
    /// s, [`MotorClock`]'s.
    pub motor_time_s: f64,
    /// ns since 1970 UTC at the sample; `None` without a sample.
    pub wall_ns: Option<i128>,
    /// [`time_format`]'s.
    pub format: Option<&'a [time::format_description::FormatItem<'a>]>,
}

impl RowTimes<'_> {
    /// A motor time and no wall clock (tests, offline tools).
    pub fn motor(motor_time_s: f64) -> Self {
        Self { motor_time_s, wall_ns: None, format: None }
    }
}

/// The `time` column's format: RFC 3339 in UTC with milliseconds,
/// `2026-12-18T16:09:07.123Z`.
pub fn time_format() -> Vec<time::format_description::FormatItem<'static>> {
    time::format_description::parse_borrowed::<1>(
        "[year]-[month]-[day]T[hour]:[minute]:[second].[subsecond digits:3]Z",
    )
    .expect("a valid format description")
}

/// CLOCK_REALTIME − CLOCK_MONOTONIC now (ns): added to a sample instant
/// (CLOCK_MONOTONIC, SPEC §6) it gives the wall clock of that instant. The
/// real-time clock is read between two monotonic reads, and the closest of
/// three such brackets kept: a thread preempted between two reads would
/// otherwise be off by the preemption.
fn wall_offset_ns() -> Option<i128> {
    use nix::time::{ClockId, clock_gettime};
    let ns = |c| {
        clock_gettime(c)
            .ok()
            .map(|t| i128::from(t.tv_sec()) * 1_000_000_000 + i128::from(t.tv_nsec()))
    };
    let mut best: Option<(i128, i128)> = None;
    for _ in 0..3 {
        let m1 = ns(ClockId::CLOCK_MONOTONIC)?;
        let r = ns(ClockId::CLOCK_REALTIME)?;
        let m2 = ns(ClockId::CLOCK_MONOTONIC)?;
        let (width, off) = (m2 - m1, r - (m1 + m2) / 2);
        if best.is_none_or(|(w, _)| width < w) {
            best = Some((width, off));
        }
    }
    best.map(|(_, off)| off)
}

/// The wall clock of sample instants: [`wall_offset_ns`] taken again once
/// a second of samples, so that the rows between agree to the nanosecond.
#[derive(Debug, Clone, Copy, Default)]
struct WallClock {
    /// (sample_ns at the last reading, the offset then).
    last: Option<(u64, i128)>,
}

impl WallClock {
    /// ns since 1970 UTC at `sample_ns`; `None` without a sample.
    fn at(&mut self, sample_ns: u64) -> Option<i128> {
        if sample_ns == 0 {
            return None;
        }
        let stale = self.last.is_none_or(|(at, _)| sample_ns.abs_diff(at) > 1_000_000_000);
        if stale && let Some(off) = wall_offset_ns() {
            self.last = Some((sample_ns, off));
        }
        self.last.map(|(_, off)| i128::from(sample_ns) + off)
    }
}

/// The log's time axis: `motor_time_s` of each row, continued across
/// restarts (module docs). Frames come one per period, so the motor time
/// of frame `seq` is the last row's plus (seq − its seq) periods; when
/// the sequence went back (acquisition restarted), the time its samples
/// are apart on CLOCK_MONOTONIC, at least one period. It never goes back.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct MotorClock {
    period_s: f64,
    /// (seq, sample_ns, motor_time_s) of the last row with a sample.
    last: Option<(u64, u64, f64)>,
}

impl MotorClock {
    /// From 0 at the first row, for frames every `period_s`.
    pub fn new(period_s: f64) -> Self {
        Self { period_s, last: None }
    }

    /// Continuing after a row of `seq`, sampled at `sample_ns`, at
    /// `motor_time_s`.
    pub fn after(period_s: f64, seq: u64, sample_ns: u64, motor_time_s: f64) -> Self {
        Self { period_s, last: Some((seq, sample_ns, motor_time_s)) }
    }

    /// The motor time of the row of frame `seq` sampled at `sample_ns`;
    /// NaN without a sample (a stale row without a frame).
    pub fn at(&mut self, seq: u64, sample_ns: u64) -> f64 {
        if sample_ns == 0 {
            return f64::NAN;
        }
        let t = match self.last {
            None => 0.0,
            Some((s, ns, t)) => {
                let periods = if seq > s {
                    (seq - s) as f64
                } else if seq == s && sample_ns == ns {
                    0.0
                } else if sample_ns > ns {
                    ((sample_ns - ns) as f64 * 1e-9 / self.period_s).round().max(1.0)
                } else {
                    1.0
                };
                t + periods * self.period_s
            }
        };
        self.last = Some((seq, sample_ns, t));
        t
    }
}

/// (seq, sample_ns, motor_time_s) of a row of this log, if it has all three.
fn row_times(row: &[u8], sample_col: usize) -> Option<(u64, u64, f64)> {
    let text = std::str::from_utf8(row).ok()?;
    let mut f = text.split(',');
    let seq = f.next()?.parse().ok()?;
    let t: f64 = f.next()?.parse().ok()?;
    let sample_ns = text.split(',').nth(sample_col)?.parse().ok()?;
    (t.is_finite() && sample_ns != 0).then_some((seq, sample_ns, t))
}

/// `text` as a CSV field: quoted, its quotes doubled, if it holds a comma,
/// a quote or a line break.
fn push_text(buf: &mut Vec<u8>, text: &str) {
    if !text.contains([',', '"', '\n', '\r']) {
        buf.extend_from_slice(text.as_bytes());
        return;
    }
    buf.push(b'"');
    for b in text.bytes() {
        if b == b'"' {
            buf.push(b'"');
        }
        buf.push(b);
    }
    buf.push(b'"');
}

fn push_num(buf: &mut Vec<u8>, v: f64, decimals: usize) {
    buf.push(b',');
    if v.is_finite() {
        push_fixed(buf, v, decimals);
    }
}

/// What the log thread is handed.
// The queue holds plain values; boxing the large variant would allocate per row.
#[allow(clippy::large_enum_variant)]
#[derive(Debug, Clone, Copy)]
pub enum LogItem {
    /// A diagnosis and its motor time (NaN if unknown; [`MotorClock`]).
    Row(Diagnosis, f64),
    /// The warm state to save (on a change of the reported class).
    Warm(WarmState),
}

/// Rows the queue to the log thread holds: 20 s of diagnoses at 20 ms.
pub const QUEUE: usize = 1024;

/// The diagnosis log: the rows go to a writer thread (see the module docs).
#[derive(Debug)]
pub struct DiagnosisLog {
    thread: LogThread<LogItem>,
    path: PathBuf,
    clock: MotorClock,
}

impl DiagnosisLog {
    /// Opens `path` (see the module docs) and starts its writer thread.
    /// `period_ms`: the instance's frame period. `lossless`: [`DiagnosisLog::append`] waits for room in the queue
    /// instead of dropping (fast runs). `warm_path`: where
    /// [`LogItem::Warm`] items are saved.
    pub fn open(
        path: &Path,
        n_classes: usize,
        period_ms: u8,
        storage: StorageConfig,
        state_dir: &Path,
        lossless: bool,
        warm_path: Option<PathBuf>,
    ) -> Result<Self, LogError> {
        let log = RotatingLog::open("diagnosis log", path, &header(n_classes), storage, state_dir)
            .map_err(LogError::Open)?;
        let path = log.path().to_owned();
        let period_s = f64::from(period_ms) / 1000.0;
        // the time axis goes on from the log's last row with a sample
        let h = header(n_classes);
        let sample_col = h.split(',').position(|c| c == "sample_ns").expect("a sample_ns column");
        let clock = match log.last_row(|r| row_times(r, sample_col).is_some()) {
            Some(r) => {
                let (seq, ns, t) = row_times(&r, sample_col).expect("kept for its times");
                MotorClock::after(period_s, seq, ns, t)
            }
            None => MotorClock::new(period_s),
        };
        let format = time_format();
        let mut wall = WallClock::default();
        let thread = LogThread::spawn(
            "diagnosis-log",
            log,
            QUEUE,
            lossless,
            move |item: &LogItem, buf: &mut Vec<u8>| match item {
                LogItem::Row(d, t) => {
                    let times = RowTimes {
                        motor_time_s: *t,
                        wall_ns: wall.at(d.stamps.sample_ns),
                        format: Some(&format),
                    };
                    format_row(buf, d, times, n_classes, period_s);
                    1
                }
                LogItem::Warm(w) => {
                    if let Some(p) = &warm_path {
                        w.save(p);
                    }
                    0
                }
            },
        )
        .map_err(|source| LogError::Io {
            path: path.clone(),
            what: "start its writer thread",
            source,
        })?;
        Ok(Self { thread, path, clock })
    }

    /// Queues one line for `d` (never waits in real time; a full queue is
    /// counted in [`LogStats::rows_dropped`]).
    pub fn append(&self, d: &Diagnosis, motor_time_s: f64) -> bool {
        self.thread.send(LogItem::Row(*d, motor_time_s))
    }

    /// The time axis as the log left it: continue it with
    /// [`MotorClock::at`] for the rows appended.
    pub fn clock(&self) -> MotorClock {
        self.clock
    }

    /// Queues the warm state to be saved.
    pub fn save_warm(&self, w: WarmState) {
        // Not a row: never dropped for a full queue in a way that matters,
        // the next change saves again.
        let _ = self.thread.send(LogItem::Warm(w));
    }

    /// The log's counters.
    pub fn stats(&self) -> &Arc<LogStats> {
        self.thread.stats()
    }

    /// The current file.
    pub fn path(&self) -> &Path {
        &self.path
    }

    /// Writes what is queued, syncs, stops the writer.
    pub fn finish(self) {
        self.thread.finish();
    }
}

fn nearest(d: &Diagnosis, n: usize) -> usize {
    let mut best = 0;
    for i in 1..n {
        if d.mahalanobis2[i] < d.mahalanobis2[best] {
            best = i;
        }
    }
    best
}

#[cfg(test)]
mod tests {
    use super::*;
    use shared::{CLASS_NONE, CLASS_UNKNOWN, DiagnosisState, Stamps};
    use std::io::Write;

    fn diagnosis(seq: u64, reported: i32) -> Diagnosis {
        let state = match reported {
            CLASS_NONE => DiagnosisState::Changing,
            CLASS_UNKNOWN => DiagnosisState::Unknown,
            _ => DiagnosisState::Ok,
        };
        let mut d = Diagnosis {
            seq,
            stamps: Stamps {
                sample_ns: 1_000_000_000 + seq * 20_000_000,
                diagnosis_published_ns: 1_000_000_000 + seq * 20_000_000 + 6_500_000,
                ..Stamps::default()
            },
            motor: shared::MotorState { r_ohm: 2.18, ke_v_per_rpm: 0.0295, ..Default::default() },
            n_classes: 5,
            reported_class: reported,
            instant_class: 0,
            state: state as u8,
            ..Diagnosis::default()
        };
        d.posteriors[..5].copy_from_slice(&[0.99, 0.01, 1e-20, 0.0, 0.0]);
        d.mahalanobis2[..5].copy_from_slice(&[0.1, 30.0, 80.0, 200.0, 300.0]);
        d
    }

    fn rows(text: &str) -> Vec<Vec<String>> {
        text.lines().map(|l| l.split(',').map(str::to_owned).collect()).collect()
    }

    fn open(path: &Path) -> DiagnosisLog {
        let dir = path.parent().unwrap();
        DiagnosisLog::open(path, 5, 20, StorageConfig::default(), dir, true, None).unwrap()
    }

    #[test]
    fn writes_header_once_and_whole_lines() {
        let dir = tempfile::tempdir().unwrap();
        let path = dir.path().join("d.csv");
        let sut = open(&path);
        sut.append(&diagnosis(0, CLASS_NONE), 0.0);
        sut.append(&diagnosis(1, 0), 0.02);
        sut.finish();
        let sut = open(&path);
        sut.append(&diagnosis(2, CLASS_UNKNOWN), f64::NAN);
        sut.finish();
        let text = std::fs::read_to_string(&path).unwrap();
        let r = rows(&text);
        assert_eq!(r.len(), 4);
        assert!(
            text.starts_with(
                "seq,motor_time_s,r_ohm,ke_v_per_rpm,class,p0,p1,p2,p3,p4,latency_us,"
            )
        );
        assert!(r.iter().all(|row| row.len() == r[0].len()));
        assert_eq!(r[1][4], "none");
        assert_eq!(r[2][4], "0");
        assert_eq!(r[3][4], "unknown");
        assert_eq!(r[2][10], "6500.0");
        assert_eq!(r[3][1], "");
        assert_eq!(r[1][7], "1.000e-20");
        assert_eq!(
            (r[1][15].as_str(), r[2][15].as_str(), r[3][15].as_str()),
            ("changing", "ok", "unknown")
        );
    }

    #[test]
    fn since_change_is_in_seconds_of_the_instances_period() {
        let mut d = diagnosis(1, 0);
        d.motor.since_change = 500;
        let column = header(5).split(',').position(|c| c == "since_change_s").unwrap();
        let since = |period_s: f64| {
            let mut buf = Vec::new();
            format_row(&mut buf, &d, RowTimes::motor(1.0), 5, period_s);
            let row = String::from_utf8(buf).unwrap();
            row.trim_end().split(',').nth(column).unwrap().to_owned()
        };
        assert_eq!(since(0.02), "10.00");
        assert_eq!(since(0.01), "5.00");
    }

    #[test]
    fn the_size_and_why_are_the_last_columns() {
        let h = header(5);
        assert!(
            h.ends_with(",change_level,delta_r_ohm,delta_r_sd,delta_i_a,delta_i_sd,why,time"),
            "appended after the columns before: {h}"
        );
        let mut d = diagnosis(3, CLASS_UNKNOWN);
        d.why = shared::why::BETWEEN;
        d.motor.delta_r_ohm = 0.61;
        d.motor.delta_r_sd = 0.02;
        d.motor.delta_i_a = -0.0004;
        d.motor.delta_i_sd = f64::NAN;
        let row = |d: &Diagnosis| {
            let mut buf = Vec::new();
            format_row(&mut buf, d, RowTimes::motor(1.0), 5, 0.02);
            let text = String::from_utf8(buf).unwrap();
            let cells: Vec<String> = text.trim_end().split(',').map(str::to_owned).collect();
            assert_eq!(cells.len(), h.split(',').count(), "{text}");
            cells[cells.len() - 6..cells.len() - 1].to_vec()
        };
        assert_eq!(row(&d), ["0.610000", "0.020000", "-0.000400", "", "between classes"]);
        d.why = shared::why::NONE;
        assert_eq!(row(&d)[4], "", "empty when a class is named");
        let mut quoted = Vec::new();
        push_text(&mut quoted, "a, \"b\"");
        assert_eq!(quoted, b"\"a, \"\"b\"\"\"");
    }

    /// The row as it was written with `write!` before [`format_row`] had
    /// its own number formatting: the bytes must not change.
    fn reference_row(buf: &mut Vec<u8>, d: &Diagnosis, motor_time_s: f64, n_classes: usize) {
        use crate::fmt::class_label;
        let n = n_classes.min(d.n_classes as usize);
        let _ = write!(buf, "{},", d.seq);
        if motor_time_s.is_finite() {
            let _ = write!(buf, "{motor_time_s:.3}");
        }
        let _ = write!(
            buf,
            ",{:.6},{:.8},{}",
            d.motor.r_ohm,
            d.motor.ke_v_per_rpm,
            class_label(d.reported_class)
        );
        for i in 0..n_classes {
            buf.push(b',');
            if i < n {
                let p = d.posteriors[i];
                let _ = if p == 0.0 || p >= 1e-4 {
                    write!(buf, "{p:.6}")
                } else {
                    write!(buf, "{p:.3e}")
                };
            }
        }
        buf.push(b',');
        let s = &d.stamps;
        if s.sample_ns != 0 && s.diagnosis_published_ns >= s.sample_ns {
            let _ = write!(buf, "{:.1}", (s.diagnosis_published_ns - s.sample_ns) as f64 / 1e3);
        }
        let nearest = nearest(d, n);
        let _ = write!(buf, ",{},{},", class_label(d.instant_class), nearest);
        let r2 = if n > 0 { d.mahalanobis2[nearest] } else { f64::NAN };
        let _ = if r2 < 1e6 { write!(buf, "{r2:.4}") } else { write!(buf, "{r2:.4e}") };
        let _ = write!(buf, ",{},{}", s.sample_ns, d.state().as_str());
        let num = |buf: &mut Vec<u8>, v: f64, decimals: usize| {
            buf.push(b',');
            if v.is_finite() {
                let _ = write!(buf, "{v:.decimals$}");
            }
        };
        for v in [d.motor.r20_norm_ohm, d.motor.i_mean_a, d.motor.winding_c] {
            num(buf, v, 5);
        }
        for k in 0..2 {
            num(buf, d.features[k], 6);
            num(buf, d.feature_sd[k], 6);
        }
        buf.push(b',');
        if d.motor.since_change != u64::MAX {
            let _ = write!(
                buf,
                "{:.2}",
                d.motor.since_change as f64 * shared::protocol::DEFAULT_PERIOD_S
            );
        }
        let _ = write!(
            buf,
            ",{},{:.3}",
            d.changes,
            d.motor.change_level[0].max(d.motor.change_level[1])
        );
        let m = &d.motor;
        for v in [m.delta_r_ohm, m.delta_r_sd, m.delta_i_a, m.delta_i_sd] {
            num(buf, v, 6);
        }
        let w = shared::why::text(d.why);
        let _ = if w.contains(',') {
            writeln!(buf, ",\"{}\",", w.replace('"', "\"\""))
        } else {
            writeln!(buf, ",{w},")
        };
    }

    fn any_f64() -> impl proptest::strategy::Strategy<Value = f64> {
        use proptest::prelude::*;
        prop_oneof![
            proptest::num::f64::ANY,
            -10.0f64..10.0,
            0.0f64..1e-3,
            Just(f64::NAN),
            Just(0.0),
            Just(-0.0),
        ]
    }

    proptest::proptest! {
        #![proptest_config(proptest::prelude::ProptestConfig::with_cases(5_000))]

        #[test]
        fn rows_are_byte_identical_to_the_write_macro_rows(
            seq in proptest::num::u64::ANY,
            t in any_f64(),
            r in any_f64(),
            ke in any_f64(),
            reported in -2i32..8,
            instant in -2i32..8,
            n_classes in 1u32..=8,
            state in 0u8..6,
            posteriors in proptest::collection::vec(any_f64(), 8),
            r2 in proptest::collection::vec(any_f64(), 8),
            rest in proptest::collection::vec(any_f64(), 14),
            why in 0u8..8,
            sample_ns in proptest::num::u64::ANY,
            latency_ns in 0u64..100_000_000,
            since_change in proptest::num::u64::ANY,
            changes in proptest::num::u64::ANY,
        ) {
            let mut d = Diagnosis {
                seq,
                motor: shared::MotorState { r_ohm: r, ke_v_per_rpm: ke, r20_norm_ohm: rest[0], i_mean_a: rest[1], winding_c: rest[2], change_level: [rest[7], rest[8]], since_change: if since_change % 3 == 0 { u64::MAX } else { since_change % 1_000_000_000 }, delta_r_ohm: rest[9], delta_r_sd: rest[10], delta_i_a: rest[11], delta_i_sd: rest[12], rpm_mean: rest[13] },
                why,
                n_classes,
                reported_class: reported,
                instant_class: instant,
                state,
                features: [rest[3], rest[4]],
                feature_sd: [rest[5], rest[6]],
                changes,
                ..Diagnosis::default()
            };
            d.posteriors.copy_from_slice(&posteriors);
            d.mahalanobis2.copy_from_slice(&r2);
            d.stamps.sample_ns = if sample_ns % 5 == 0 { 0 } else { sample_ns / 2 };
            d.stamps.diagnosis_published_ns = d.stamps.sample_ns.saturating_add(latency_ns);
            for n in [5, n_classes as usize] {
                let (mut ours, mut want) = (Vec::new(), Vec::new());
                format_row(&mut ours, &d, RowTimes::motor(t), n, shared::protocol::DEFAULT_PERIOD_S);
                reference_row(&mut want, &d, t, n);
                proptest::prop_assert_eq!(String::from_utf8_lossy(&ours), String::from_utf8_lossy(&want));
            }
        }
    }

    #[test]
    fn survives_a_torn_last_line() {
        let dir = tempfile::tempdir().unwrap();
        let path = dir.path().join("d.csv");
        let sut = open(&path);
        sut.append(&diagnosis(0, 0), 0.0);
        sut.finish();
        // a crash in the middle of a line (as a foreign writer might leave it)
        let mut f = std::fs::OpenOptions::new().append(true).open(&path).unwrap();
        f.write_all(b"1,0.020,2.18").unwrap();
        drop(f);
        let sut = open(&path);
        sut.append(&diagnosis(2, 0), 0.04);
        sut.finish();
        let text = std::fs::read_to_string(&path).unwrap();
        let r = rows(&text);
        assert_eq!(r.len(), 3);
        assert_eq!(r[1][0], "0");
        assert_eq!(r[2][0], "2");
        assert!(r.iter().all(|row| row.len() == r[0].len()));
        assert!(text.ends_with('\n'));
    }

    #[test]
    fn another_header_is_rotated_out_not_appended_to() {
        let dir = tempfile::tempdir().unwrap();
        let path = dir.path().join("d.csv");
        std::fs::write(&path, "seq,other\n1,2\n").unwrap();
        let sut = open(&path);
        sut.append(&diagnosis(0, 0), 0.0);
        sut.finish();
        assert_eq!(
            std::fs::read_to_string(dir.path().join("d.000001.csv")).unwrap(),
            "seq,other\n1,2\n"
        );
        assert!(std::fs::read_to_string(&path).unwrap().starts_with(&header(5)));
    }

    #[test]
    fn motor_time_goes_on_across_a_restart_and_never_back() {
        let mut c = MotorClock::new(0.02);
        let ns = |k: u64| 1_000_000_000 + k * 20_000_000;
        assert_eq!(c.at(5, ns(5)), 0.0);
        assert!((c.at(8, ns(8)) - 0.06).abs() < 1e-12, "a lost frame counts");
        assert!(c.at(9, 0).is_nan(), "no sample: no time, and nothing moves");
        // acquisition restarted: the sequence begins again, 2 s later
        let t = c.at(0, ns(8) + 2_000_000_000);
        assert!((t - 2.06).abs() < 1e-9, "{t}");
        // the clock went back too (a reboot): one period on
        assert!((c.at(0, 5) - 2.08).abs() < 1e-9);
    }

    #[test]
    fn a_reopened_log_continues_its_time_axis_and_writes_the_wall_clock() {
        let dir = tempfile::tempdir().unwrap();
        let path = dir.path().join("d.csv");
        let sut = open(&path);
        let mut clock = sut.clock();
        for seq in [10, 11, 12] {
            let d = diagnosis(seq, 0);
            let t = clock.at(d.seq, d.stamps.sample_ns);
            sut.append(&d, t);
        }
        // a stale row without a frame last
        let mut stale = diagnosis(13, 0);
        stale.stamps.sample_ns = 0;
        sut.append(&stale, f64::NAN);
        sut.finish();
        // the classifier restarts: the estimates go on at seq 20
        let sut = open(&path);
        let mut clock = sut.clock();
        let d = diagnosis(20, 0);
        let t = clock.at(d.seq, d.stamps.sample_ns);
        sut.append(&d, t);
        sut.finish();
        let text = std::fs::read_to_string(&path).unwrap();
        let r = rows(&text);
        let times: Vec<&str> = r[1..].iter().map(|row| row[1].as_str()).collect();
        assert_eq!(times, ["0.000", "0.020", "0.040", "", "0.200"]);
        // the wall clock at the sample: RFC 3339, UTC, milliseconds
        let time = r[1].last().unwrap();
        assert_eq!(time.len(), "2026-12-18T16:09:07.123Z".len(), "{time}");
        assert!(time.ends_with('Z') && time.as_bytes()[10] == b'T', "{time}");
        let year: i32 = time[..4].parse().unwrap();
        assert!(year >= 2024, "{time}");
        assert_eq!(r[4].last().unwrap(), "", "no sample, no time");
    }
}
