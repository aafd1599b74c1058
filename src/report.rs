//! The diagnosis timeline against the injected faults: per segment of one
//! true class, when its class was first reported and how steadily after.

use std::fmt::Write as _;

/// One diagnosis, joined with the truth of its frame.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Record {
    /// The frame's sequence number.
    pub seq: u64,
    /// Motor time of its sample (s) (board-sim), or time since the first sample.
    pub motor_time_s: f64,
    /// True class (board-sim), or −1 when unknown.
    pub true_class: i32,
    /// Reported class (after hysteresis), [`shared::CLASS_UNKNOWN`] or [`shared::CLASS_NONE`].
    pub reported: i32,
    /// Class of this estimate alone.
    pub instant: i32,
    /// R̂ (Ω).
    pub r_ohm: f64,
    /// K̂_E (V/rpm).
    pub ke_v_per_rpm: f64,
    /// Sample → diagnosis published (ns).
    pub e2e_ns: u64,
}

/// Seconds after an injection from which the injected class must hold (issue 6: 250 s).
pub const SETTLE_S: f64 = 250.0;

/// One stretch of a single true class.
#[derive(Debug, Clone, PartialEq)]
pub struct Segment {
    /// The true class.
    pub class: i32,
    /// Class of the stretch before (−1 for the first).
    pub previous: i32,
    /// Start and end motor time (s).
    pub start_s: f64,
    /// End motor time (s).
    pub end_s: f64,
    /// Delay from the start to the first report of `class` (s).
    pub first_report_s: Option<f64>,
    /// Share of diagnoses reporting `class` from `start + settle` to the end.
    pub steady_share: Option<f64>,
    /// Classes reported in the stretch other than `class` and `previous` (after start-up).
    pub others: Vec<i32>,
    /// Diagnoses in the stretch.
    pub count: usize,
}

/// Splits `records` (in order) into stretches of one true class. `settle_s`
/// is where the steady share starts (after the start for the first stretch
/// it is `startup_s`, the estimator's start-up).
pub fn segments(records: &[Record], settle_s: f64, startup_s: f64) -> Vec<Segment> {
    let mut out: Vec<Segment> = Vec::new();
    let mut i = 0;
    while i < records.len() {
        let class = records[i].true_class;
        let mut j = i;
        while j < records.len() && records[j].true_class == class {
            j += 1;
        }
        let seg = &records[i..j];
        let start = seg[0].motor_time_s;
        let end = records.get(j).map_or(seg[seg.len() - 1].motor_time_s, |r| r.motor_time_s);
        let previous = out.last().map_or(-1, |s| s.class);
        let from = if previous < 0 { start + startup_s } else { start + settle_s };
        let first_report_s =
            seg.iter().find(|r| r.reported == class).map(|r| r.motor_time_s - start);
        let steady: Vec<&Record> = seg.iter().filter(|r| r.motor_time_s >= from).collect();
        let steady_share = (!steady.is_empty()).then(|| {
            steady.iter().filter(|r| r.reported == class).count() as f64 / steady.len() as f64
        });
        let mut others: Vec<i32> = seg
            .iter()
            .filter(|r| r.motor_time_s >= start + if previous < 0 { startup_s } else { 0.0 })
            .map(|r| r.reported)
            .filter(|&c| c != class && c != previous)
            .collect();
        others.sort_unstable();
        others.dedup();
        out.push(Segment {
            class,
            previous,
            start_s: start,
            end_s: end,
            first_report_s,
            steady_share,
            others,
            count: seg.len(),
        });
        i = j;
    }
    out
}

/// Class as text: a number, `unknown` or `none`.
pub fn class_name(c: i32) -> String {
    match c {
        shared::CLASS_UNKNOWN => "unknown".into(),
        shared::CLASS_NONE => "none".into(),
        c if c < 0 => "?".into(),
        c => c.to_string(),
    }
}

/// The timeline table.
pub fn format_segments(segs: &[Segment], settle_s: f64, startup_s: f64) -> String {
    let mut s = String::from(
        "true class | motor time [s]  | first reported after | reported share (steady part) | other classes reported\n",
    );
    for g in segs {
        let first = g.first_report_s.map_or("never".to_string(), |t| format!("{t:.1} s"));
        let from = if g.previous < 0 { startup_s } else { settle_s };
        let share = g
            .steady_share
            .map_or("-".to_string(), |p| format!("{:.2} % (from +{from:.0} s)", 100.0 * p));
        let others = if g.others.is_empty() {
            "none".to_string()
        } else {
            g.others.iter().map(|&c| class_name(c)).collect::<Vec<_>>().join(", ")
        };
        let _ = writeln!(
            s,
            "{:>10} | {:>6.1} – {:>6.1} | {first:>20} | {share:>28} | {others}",
            class_name(g.class),
            g.start_s,
            g.end_s
        );
    }
    s
}

#[cfg(test)]
mod tests {
    use super::*;

    fn rec(t: f64, truth: i32, rep: i32) -> Record {
        Record {
            seq: 0,
            motor_time_s: t,
            true_class: truth,
            reported: rep,
            instant: rep,
            r_ohm: 0.0,
            ke_v_per_rpm: 0.0,
            e2e_ns: 0,
        }
    }

    #[test]
    fn finds_first_report_and_steady_share() {
        let mut r = Vec::new();
        for k in 0..100 {
            r.push(rec(k as f64, 0, if k < 5 { shared::CLASS_NONE } else { 0 }));
        }
        for k in 100..200 {
            r.push(rec(
                k as f64,
                1,
                if k < 130 {
                    0
                } else if k == 150 {
                    3
                } else {
                    1
                },
            ));
        }
        let s = segments(&r, 40.0, 10.0);
        assert_eq!(s.len(), 2);
        assert_eq!(s[0].first_report_s, Some(5.0));
        assert_eq!(s[0].steady_share, Some(1.0));
        assert_eq!(s[1].first_report_s, Some(30.0));
        assert_eq!(s[1].others, vec![3]);
        assert!((s[1].steady_share.unwrap() - 59.0 / 60.0).abs() < 1e-12);
        assert!(format_segments(&s, 40.0, 10.0).contains("30.0 s"));
    }
}
