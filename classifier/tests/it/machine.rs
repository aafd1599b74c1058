//! The classifier's state machine driven in-process, step by step: no
//! iceoryx2, no threads of the test's own, times chosen by the test.

use std::path::Path;

use classifier::model::PAPER_TABLE4_R;
use classifier::{Classifier, Outputs, Settings, WarmState};
use runtime::args::{ClassifierArgs, Common, Screen};
use shared::{
    CLASS_NONE, Diagnosis, DiagnosisState, Estimate, EstimatorCounters, IpcError, LinkHealth,
    Stamps, Stats,
};

use crate::unique_instance;

const MS: u64 = 1_000_000;
const S: u64 = 1_000_000_000;

/// What the machine published.
#[derive(Debug, Default)]
struct Recorder {
    diagnoses: Vec<Diagnosis>,
    stats: Vec<Stats>,
    /// Fail every diagnosis publish.
    fail: bool,
}

impl Outputs for Recorder {
    fn diagnosis(&mut self, d: &Diagnosis) -> Result<usize, IpcError> {
        if self.fail {
            // an IpcError as iceoryx2 would give one
            return Err(shared::ipc::validate_instance("").unwrap_err());
        }
        self.diagnoses.push(*d);
        Ok(1)
    }

    fn stats(&mut self, s: &Stats) -> Result<usize, IpcError> {
        self.stats.push(*s);
        Ok(1)
    }
}

fn settings(dir: &Path, instance: &str, hold: u32) -> Settings {
    let args = ClassifierArgs {
        common: Common::for_instance(instance),
        model: Some("paper".into()),
        screen: Some(Screen::Off),
        hold: Some(hold),
        ..ClassifierArgs::default()
    };
    classifier::resolve(&runtime::ConfigFile::empty(), &args, dir).unwrap()
}

/// Estimate `seq` of R̂ `r`, sampled at `sample_ns`, through the pipeline's
/// stages 6 ms (the wire) and a little more later.
fn estimate(seq: u64, r: f64, sample_ns: u64) -> Estimate {
    Estimate {
        seq,
        stamps: Stamps {
            sample_ns,
            first_byte_ns: sample_ns + 600_000,
            last_byte_ns: sample_ns + 5_729_000,
            frame_published_ns: sample_ns + 5_800_000,
            frame_received_ns: sample_ns + 5_850_000,
            estimate_published_ns: sample_ns + 5_900_000,
            ..Stamps::default()
        },
        motor: shared::MotorState {
            r_ohm: r,
            ke_v_per_rpm: 0.0296,
            since_change: u64::MAX,
            ..Default::default()
        },
        r_norm_ohm: r,
        updated: 1,
        counters: EstimatorCounters { frames: seq + 1, updates: seq + 1, ..Default::default() },
        ..Estimate::default()
    }
}

/// The class-`c` mean of Table 4.
fn mean(c: usize) -> f64 {
    PAPER_TABLE4_R[c].0
}

#[test]
fn sequence_gaps_and_restarts_are_counted() {
    let dir = tempfile::tempdir().unwrap();
    let s = settings(dir.path(), &unique_instance(), 3);
    let t0 = shared::monotonic_ns();
    let mut sut = Classifier::new(&s, Recorder::default(), None, t0).unwrap();
    for (k, seq) in [0u64, 1, 2, 5, 6, 10, 3].into_iter().enumerate() {
        let t = t0 + k as u64 * 20 * MS;
        sut.on_estimate(&estimate(seq, mean(0), t), t + 6 * MS);
    }
    let c = sut.counters();
    assert_eq!(c.estimates, 7);
    assert_eq!(c.seq_gaps, 2 + 3, "3, 4 and 7, 8, 9 missing");
    assert_eq!(c.seq_restarts, 1, "10 → 3");
    assert_eq!(sut.outputs().diagnoses.len(), 7, "one diagnosis per estimate");
    sut.on_tick(t0 + S);
    let st = sut.last_stats().unwrap();
    assert_eq!((st.seq_gaps, st.diagnoses, st.last_seq), (5, 7, 3));
    let summary = sut.shutdown();
    assert_eq!(summary.counters.seq_gaps, 5);
    assert_eq!(summary.counters.log_rows, 7);
}

#[test]
fn no_estimates_for_the_stale_time_publish_a_stale_heartbeat() {
    let dir = tempfile::tempdir().unwrap();
    let mut s = settings(dir.path(), &unique_instance(), 1);
    s.config.stale_after_ms = 2000;
    let t0 = shared::monotonic_ns();
    let mut sut = Classifier::new(&s, Recorder::default(), None, t0).unwrap();
    sut.on_estimate(&estimate(0, mean(1), t0), t0 + 100 * MS);
    assert_eq!(sut.outputs().diagnoses[0].reported_class, 1);
    // estimates came in this second; then 1.9 s after the last one: not yet stale
    sut.on_tick(t0 + S);
    sut.on_tick(t0 + 2 * S);
    assert_eq!(sut.outputs().diagnoses.len(), 1, "no heartbeat before the stale time");
    assert_eq!(sut.last_stats().unwrap().state(), DiagnosisState::Ok);
    // 2.9 s after it
    sut.on_tick(t0 + 3 * S);
    let d = sut.outputs().diagnoses.last().copied().unwrap();
    assert_eq!(sut.outputs().diagnoses.len(), 2);
    assert!(d.is_heartbeat());
    assert_eq!((d.state(), d.reported_class, d.seq), (DiagnosisState::Stale, CLASS_NONE, 0));
    let st = sut.last_stats().unwrap();
    assert_eq!((st.state(), st.reported_class), (DiagnosisState::Stale, CLASS_NONE));
    assert_eq!(st.diagnoses, 1, "a heartbeat is not a diagnosis of an estimate");
    // each quiet second past the stale time says so again; an estimate ends it
    sut.on_tick(t0 + 4 * S);
    assert_eq!(sut.outputs().diagnoses.len(), 3);
    sut.on_estimate(&estimate(1, mean(1), t0 + 4 * S), t0 + 4 * S + 6 * MS);
    let d = sut.outputs().diagnoses.last().unwrap();
    assert_eq!((d.state(), d.reported_class), (DiagnosisState::Ok, 1), "the class is back");
    let summary = sut.shutdown();
    // the log has every diagnosis, heartbeats included
    assert_eq!(summary.counters.log_rows, 4);
}

#[test]
fn no_estimate_at_all_is_stale_after_the_stale_time_from_the_start() {
    let dir = tempfile::tempdir().unwrap();
    let s = settings(dir.path(), &unique_instance(), 1);
    let t0 = shared::monotonic_ns();
    let mut sut = Classifier::new(&s, Recorder::default(), None, t0).unwrap();
    sut.on_tick(t0 + S);
    assert!(sut.outputs().diagnoses.is_empty());
    let st = *sut.last_stats().unwrap();
    assert_eq!(
        (st.state(), st.reported_class, st.diagnoses),
        (DiagnosisState::Changing, CLASS_NONE, 0)
    );
    assert!(st.posterior.is_nan() && st.motor.r_ohm.is_nan());
    sut.on_tick(t0 + 2 * S);
    let d = sut.outputs().diagnoses[0];
    assert!(d.is_heartbeat() && d.motor.r_ohm.is_nan());
    assert_eq!(d.state(), DiagnosisState::Stale);
    assert!(sut.last_stats().unwrap().posterior.is_nan(), "no estimate: no posterior");
    sut.shutdown();
}

#[test]
fn the_warm_state_is_written_when_the_reported_class_changes() {
    let dir = tempfile::tempdir().unwrap();
    let instance = unique_instance();
    let s = settings(dir.path(), &instance, 3);
    let state = dir.path().join("classifier.state");
    let t0 = shared::monotonic_ns();
    let mut sut = Classifier::new(&s, Recorder::default(), None, t0).unwrap();
    let mut seq = 0;
    let mut feed = |sut: &mut Classifier<Recorder>, class: usize, n: usize| {
        for _ in 0..n {
            let t = t0 + seq * 20 * MS;
            sut.on_estimate(&estimate(seq, mean(class), t), t + 6 * MS);
            seq += 1;
        }
    };
    feed(&mut sut, 2, 2);
    assert_eq!(sut.outputs().diagnoses.last().unwrap().reported_class, CLASS_NONE);
    feed(&mut sut, 2, 1);
    assert_eq!(sut.outputs().diagnoses.last().unwrap().reported_class, 2);
    feed(&mut sut, 4, 3);
    assert_eq!(sut.outputs().diagnoses.last().unwrap().reported_class, 4);
    // the log thread saves it; shutdown writes everything queued
    let summary = sut.shutdown();
    assert_eq!(summary.reported_class, 4);
    let saved = WarmState::decode(&std::fs::read_to_string(&state).unwrap()).unwrap();
    assert_eq!((saved.instance(), saved.reported), (instance.as_str(), 4));

    // a restart reports it again at the first estimate that agrees
    let mut sut = Classifier::new(&s, Recorder::default(), None, t0).unwrap();
    sut.on_estimate(&estimate(100, mean(4), t0), t0 + 6 * MS);
    let d = sut.outputs().diagnoses[0];
    assert_eq!((d.state(), d.reported_class), (DiagnosisState::Ok, 4));
    sut.shutdown();
}

#[test]
fn stats_after_a_tick_carry_class_state_counts_and_latency() {
    let dir = tempfile::tempdir().unwrap();
    let s = settings(dir.path(), &unique_instance(), 5);
    let t0 = shared::monotonic_ns();
    let mut sut = Classifier::new(&s, Recorder::default(), None, t0).unwrap();
    let link = LinkHealth {
        seq: 3,
        frames_good: 123,
        bad_checksum: 2,
        connected: 1,
        ..Default::default()
    };
    sut.on_link(&link, t0);
    // 40 estimates of class 3, sampled 6 ms before now (the real clock: the
    // diagnosis is stamped when it is published)
    let n = 40u64;
    for seq in 0..n {
        let now = shared::monotonic_ns();
        sut.on_estimate(&estimate(seq, mean(3), now - 6 * MS), now);
    }
    let tick = shared::monotonic_ns();
    sut.on_tick(tick);
    let st = sut.outputs().stats[0];
    assert_eq!(st.seq, 0);
    assert_eq!(st.t_ns, tick);
    assert_eq!(st.started_ns, t0);
    assert_eq!(st.pid, std::process::id());
    assert_eq!(st.n_classes, 5);
    assert_eq!((st.reported_class, st.instant_class, st.state()), (3, 3, DiagnosisState::Ok));
    let last = *sut.outputs().diagnoses.last().unwrap();
    assert_eq!(st.posterior, last.posteriors[3]);
    assert!(st.posterior > 0.5, "{}", st.posterior);
    assert_eq!(
        (st.motor.r_ohm, st.motor.ke_v_per_rpm),
        (last.motor.r_ohm, last.motor.ke_v_per_rpm)
    );
    assert_eq!((st.diagnoses, st.seq_gaps, st.last_seq), (n, 0, n - 1));
    assert_eq!(st.last_diagnosis_ns, last.stamps.diagnosis_published_ns);
    assert_eq!(st.motor.since_change, u64::MAX);
    assert_eq!(st.link, link);
    assert_eq!(st.estimator.frames, n);
    assert_eq!(st.e2e_last.count, n);
    assert_eq!(st.e2e_total.count, n);
    assert!(st.e2e_last.p99_ns >= 6 * MS, "p99 {} ns", st.e2e_last.p99_ns);
    assert!(st.e2e_last.p50_ns <= st.e2e_last.p99_ns && st.e2e_last.p99_ns <= st.e2e_last.max_ns);
    assert_eq!(st.deadline_misses, 0, "6 ms, within one 20 ms period");

    // a changing class: the posterior is the most probable class's
    let now = shared::monotonic_ns();
    let mut e = estimate(n, mean(1), now - 6 * MS);
    e.motor.since_change = 0;
    sut.on_estimate(&e, now);
    // a quiet second: this interval is empty, the run's total is not
    let tick2 = shared::monotonic_ns().max(tick + 1);
    sut.on_tick(tick2);
    let st = sut.outputs().stats[1];
    assert_eq!(st.seq, 1);
    assert_eq!((st.reported_class, st.state()), (CLASS_NONE, DiagnosisState::Changing));
    let last = *sut.outputs().diagnoses.last().unwrap();
    let most = last.posteriors[..5].iter().copied().fold(0.0, f64::max);
    assert_eq!(st.posterior, most);
    assert_eq!(st.motor.since_change, 0);
    assert_eq!((st.e2e_last.count, st.e2e_total.count), (1, n + 1));
    sut.on_tick(tick2 + S);
    let st = sut.outputs().stats[2];
    assert_eq!((st.e2e_last, st.e2e_total.count), (shared::LatencySummary::default(), n + 1));
    sut.shutdown();

    // the intervals went to latency.hlog, one tagged histogram per stage
    let text = std::fs::read(dir.path().join("latency.hlog")).unwrap();
    let tags: Vec<String> =
        hdrhistogram::serialization::interval_log::IntervalLogIterator::new(&text)
            .filter_map(|e| match e.expect("a well-formed hlog") {
                hdrhistogram::serialization::interval_log::LogEntry::Interval(i) => {
                    i.tag().map(|t| t.as_str().to_owned())
                }
                _ => None,
            })
            .collect();
    assert!(tags.iter().any(|t| t == "end-to-end"), "{tags:?}");
    assert!(tags.iter().any(|t| t == "classifier"), "{tags:?}");
    assert!(!tags.iter().any(|t| t == "hop-diagnosis"), "the launcher's hop is not ours: {tags:?}");
}

#[test]
fn publish_errors_are_counted_and_the_log_still_gets_the_row() {
    let dir = tempfile::tempdir().unwrap();
    let s = settings(dir.path(), &unique_instance(), 1);
    let t0 = shared::monotonic_ns();
    let out = Recorder { fail: true, ..Recorder::default() };
    let mut sut = Classifier::new(&s, out, None, t0).unwrap();
    for seq in 0..5 {
        sut.on_estimate(&estimate(seq, mean(0), t0), t0 + 6 * MS);
    }
    sut.on_tick(t0 + S);
    assert_eq!(sut.last_stats().unwrap().diagnoses, 0);
    let summary = sut.shutdown();
    assert_eq!(summary.counters.publish_errors, 5);
    assert_eq!(summary.counters.log_rows, 5);
}
