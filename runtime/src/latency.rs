//! Latency histograms per stage and end to end (SPEC §6), from the stamps a
//! diagnosis carries: hdrhistogram, ns resolution, 3 significant digits.

use hdrhistogram::Histogram;
use shared::Stamps;

/// The stages of one frame's way through the system.
pub const STAGES: [&str; 8] = [
    "wire (sample → last byte)",
    "acquisition (last byte → frame published)",
    "iceoryx2 hop frames",
    "estimator (RLS)",
    "iceoryx2 hop estimates",
    "classifier (Bayes, log)",
    "end to end (sample → diagnosis)",
    "iceoryx2 hop diagnosis (to launcher)",
];

/// Index of the end-to-end stage.
pub const E2E: usize = 6;

const MAX_NS: u64 = 60_000_000_000;

fn histogram() -> Histogram<u64> {
    Histogram::new_with_bounds(1, MAX_NS, 3).expect("valid bounds")
}

/// The stage durations of one diagnosis (ns); `sample_ns` is the true
/// sample instant (board-sim's truth) or the frame's own estimate of it.
pub fn stage_ns(s: &Stamps, sample_ns: u64, received_ns: u64) -> [u64; 8] {
    let d = |a: u64, b: u64| b.saturating_sub(a);
    [
        d(sample_ns, s.last_byte_ns),
        d(s.last_byte_ns, s.frame_published_ns),
        d(s.frame_published_ns, s.frame_received_ns),
        d(s.frame_received_ns, s.estimate_published_ns),
        d(s.estimate_published_ns, s.estimate_received_ns),
        d(s.estimate_received_ns, s.diagnosis_published_ns),
        d(sample_ns, s.diagnosis_published_ns),
        d(s.diagnosis_published_ns, received_ns),
    ]
}

/// The percentiles of `h` (all 0 when it is empty).
pub fn summary(h: &Histogram<u64>) -> shared::LatencySummary {
    if h.is_empty() {
        return shared::LatencySummary::default();
    }
    shared::LatencySummary {
        count: h.len(),
        p50_ns: h.value_at_quantile(0.5),
        p99_ns: h.value_at_quantile(0.99),
        p999_ns: h.value_at_quantile(0.999),
        max_ns: h.max(),
    }
}

/// Whole-run and current-interval histograms of every stage, and the
/// deadline misses of the end-to-end stage.
#[derive(Debug)]
pub struct Latency {
    /// Whole-run histograms, one per stage.
    pub total: Vec<Histogram<u64>>,
    /// Histograms of the current interval (for the .hlog).
    pub interval: Vec<Histogram<u64>>,
    /// Diagnoses later than `budget_ns` after their sample.
    pub deadline_misses: u64,
    /// The budget: one frame period.
    pub budget_ns: u64,
}

impl Latency {
    /// The end-to-end percentiles of the whole run.
    pub fn e2e_total(&self) -> shared::LatencySummary {
        summary(&self.total[E2E])
    }

    /// The end-to-end percentiles of the current interval.
    pub fn e2e_interval(&self) -> shared::LatencySummary {
        summary(&self.interval[E2E])
    }

    /// Empties the interval histograms (after they are written).
    pub fn reset_interval(&mut self) {
        for h in &mut self.interval {
            h.reset();
        }
    }

    /// Empty histograms with a budget of `budget_ns`.
    pub fn new(budget_ns: u64) -> Self {
        Self {
            total: (0..STAGES.len()).map(|_| histogram()).collect(),
            interval: (0..STAGES.len()).map(|_| histogram()).collect(),
            deadline_misses: 0,
            budget_ns,
        }
    }

    /// Records one diagnosis's stages: the first `stages.len()` of
    /// [`STAGES`] (the classifier has no hop to a launcher: 7).
    pub fn record(&mut self, stages: &[u64]) {
        for (i, &v) in stages.iter().enumerate().take(STAGES.len()) {
            let v = v.clamp(1, MAX_NS);
            self.total[i].saturating_record(v);
            self.interval[i].saturating_record(v);
        }
        if stages[E2E] > self.budget_ns {
            self.deadline_misses += 1;
        }
    }

    /// The percentile table, in µs.
    pub fn table(&self) -> String {
        let mut out = format!(
            "{:<44} {:>8} {:>9} {:>9} {:>9} {:>9} {:>9}\n",
            "stage [µs]", "count", "p50", "p90", "p99", "p99.9", "max"
        );
        for (name, h) in STAGES.iter().zip(&self.total) {
            if h.is_empty() {
                continue;
            }
            let q = |p: f64| h.value_at_quantile(p) as f64 / 1e3;
            out += &format!(
                "{name:<44} {:>8} {:>9.1} {:>9.1} {:>9.1} {:>9.1} {:>9.1}\n",
                h.len(),
                q(0.5),
                q(0.9),
                q(0.99),
                q(0.999),
                h.max() as f64 / 1e3
            );
        }
        out
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn stages_add_up_to_end_to_end() {
        let s = Stamps {
            sample_ns: 0,
            first_byte_ns: 600_000,
            last_byte_ns: shared::protocol::FRAME_WIRE_NS,
            frame_published_ns: 5_800_000,
            frame_received_ns: 5_900_000,
            estimate_published_ns: 5_950_000,
            estimate_received_ns: 6_050_000,
            diagnosis_published_ns: 6_100_000,
        };
        let st = stage_ns(&s, 0, 6_200_000);
        assert_eq!(st[..6].iter().sum::<u64>(), st[E2E]);
        assert_eq!(st[7], 100_000);
    }

    #[test]
    fn counts_deadline_misses_over_the_budget() {
        let mut sut = Latency::new(20_000_000);
        let mut st = [1_000; 8];
        st[E2E] = 19_000_000;
        sut.record(&st);
        st[E2E] = 21_000_000;
        sut.record(&st);
        assert_eq!(sut.deadline_misses, 1);
        assert!(sut.table().contains("end to end"));
    }
}
