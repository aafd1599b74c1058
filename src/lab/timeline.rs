//! The diagnosis timeline against the injected faults: per segment of one
//! true class, when its class was first reported and how steadily after.

use std::collections::VecDeque;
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
    /// Delay from the start until `class` was reported for good: the start
    /// of the run of reports of `class` that lasts to the stretch's end (s).
    pub isolated_s: Option<f64>,
    /// Diagnoses (after start-up) that reported a wrong class: a class
    /// other than `class` and `previous`.
    pub wrong: usize,
    /// Times a wrong class began to be reported (false alarms).
    pub wrong_episodes: usize,
    /// Diagnoses in the stretch.
    pub count: usize,
    /// On the first segment returned by [`SegmentTracker::segments`] only:
    /// the earlier segments that were not kept (see [`MAX_CLOSED_SEGMENTS`]).
    pub dropped_before: Option<Dropped>,
}

/// Segments a [`SegmentTracker`] no longer keeps, merged into counts.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Dropped {
    /// How many segments.
    pub segments: usize,
    /// How many diagnoses they held.
    pub diagnoses: usize,
    /// Start motor time of the first of them (s).
    pub start_s: f64,
}

/// How many closed segments a [`SegmentTracker`] keeps by default; older
/// ones are merged into [`Dropped`] (so that a truth that changes forever
/// still takes bounded memory).
pub const MAX_CLOSED_SEGMENTS: usize = 1024;

/// The reported classes seen in a stretch: a bitset over −64..=63 (the
/// classes are −2, −1 and 0..), and a few other values besides.
#[derive(Debug, Clone, Copy, Default, PartialEq)]
struct ClassSet {
    bits: u128,
    /// Values outside the bitset's range, unsorted; the first `n_extra` are used.
    extra: [i32; Self::EXTRA],
    n_extra: usize,
}

impl ClassSet {
    /// Distinct values outside −64..=63 kept per stretch; more are not listed.
    const EXTRA: usize = 8;

    fn insert(&mut self, c: i32) {
        if (-64..64).contains(&c) {
            self.bits |= 1u128 << (c + 64);
        } else if !self.extra[..self.n_extra].contains(&c) && self.n_extra < Self::EXTRA {
            self.extra[self.n_extra] = c;
            self.n_extra += 1;
        }
    }

    /// The values, ascending.
    fn to_vec(self) -> Vec<i32> {
        let mut v: Vec<i32> = self.extra[..self.n_extra].to_vec();
        v.extend((0..128).filter(|&b| self.bits & (1u128 << b) != 0).map(|b| b - 64));
        v.sort_unstable();
        v
    }
}

/// The stretch being filled.
#[derive(Debug, Clone)]
struct Open {
    class: i32,
    previous: i32,
    start_s: f64,
    last_s: f64,
    /// Where the steady share starts.
    steady_from_s: f64,
    /// Where other classes start to count.
    others_from_s: f64,
    first_report_s: Option<f64>,
    steady: u64,
    steady_hits: u64,
    others: ClassSet,
    streak_from_s: Option<f64>,
    wrong: usize,
    wrong_episodes: usize,
    in_wrong: bool,
    count: usize,
}

impl Open {
    fn new(r: &Record, previous: i32, settle_s: f64, startup_s: f64) -> Self {
        let start = r.motor_time_s;
        Self {
            class: r.true_class,
            previous,
            start_s: start,
            last_s: start,
            steady_from_s: if previous < 0 { start + startup_s } else { start + settle_s },
            others_from_s: start + if previous < 0 { startup_s } else { 0.0 },
            first_report_s: None,
            steady: 0,
            steady_hits: 0,
            others: ClassSet::default(),
            streak_from_s: None,
            wrong: 0,
            wrong_episodes: 0,
            in_wrong: false,
            count: 0,
        }
    }

    fn push(&mut self, r: &Record) {
        let t = r.motor_time_s;
        self.last_s = t;
        self.count += 1;
        let hit = r.reported == self.class;
        if hit && self.first_report_s.is_none() {
            self.first_report_s = Some(t - self.start_s);
        }
        if t >= self.steady_from_s {
            self.steady += 1;
            self.steady_hits += u64::from(hit);
        }
        if t >= self.others_from_s && !hit && r.reported != self.previous {
            self.others.insert(r.reported);
        }
        if hit {
            self.streak_from_s.get_or_insert(t);
        } else {
            self.streak_from_s = None;
        }
        let wrong =
            t >= self.others_from_s && r.reported >= 0 && !hit && r.reported != self.previous;
        if wrong {
            self.wrong += 1;
            self.wrong_episodes += usize::from(!self.in_wrong);
        }
        self.in_wrong = wrong;
    }

    fn segment(&self, end_s: f64) -> Segment {
        Segment {
            class: self.class,
            previous: self.previous,
            start_s: self.start_s,
            end_s,
            first_report_s: self.first_report_s,
            steady_share: (self.steady > 0).then(|| self.steady_hits as f64 / self.steady as f64),
            others: self.others.to_vec(),
            isolated_s: self.streak_from_s.map(|t| t - self.start_s),
            wrong: self.wrong,
            wrong_episodes: self.wrong_episodes,
            count: self.count,
            dropped_before: None,
        }
    }
}

/// [`segments`] online: fed one [`Record`] at a time (in order), in memory
/// bounded by the number of segments kept, not by the number of records.
///
/// Each stretch of one true class is summarised as it goes (first report,
/// two counters for the steady share, a bitset of the other classes). At
/// most [`MAX_CLOSED_SEGMENTS`] closed segments are kept; when there are
/// more, the oldest are merged into a [`Dropped`] count, which the first
/// segment returned carries and [`format_segments`] mentions.
#[derive(Debug, Clone)]
pub struct SegmentTracker {
    settle_s: f64,
    startup_s: f64,
    max_closed: usize,
    closed: VecDeque<Segment>,
    open: Option<Open>,
    dropped: Option<Dropped>,
}

impl SegmentTracker {
    /// An empty tracker; `settle_s` and `startup_s` as in [`segments`].
    /// Keeps at most [`MAX_CLOSED_SEGMENTS`] closed segments.
    pub fn new(settle_s: f64, startup_s: f64) -> Self {
        Self::with_max_closed(settle_s, startup_s, MAX_CLOSED_SEGMENTS)
    }

    /// As [`new`](Self::new), keeping at most `max_closed` closed segments.
    pub fn with_max_closed(settle_s: f64, startup_s: f64, max_closed: usize) -> Self {
        Self {
            settle_s,
            startup_s,
            max_closed,
            closed: VecDeque::with_capacity(max_closed.min(MAX_CLOSED_SEGMENTS) + 1),
            open: None,
            dropped: None,
        }
    }

    /// Takes the next record (records must come in order).
    pub fn push(&mut self, r: &Record) {
        match &mut self.open {
            Some(o) if o.class == r.true_class => o.push(r),
            _ => {
                let previous = match self.open.take() {
                    Some(o) => {
                        self.close(o.segment(r.motor_time_s));
                        o.class
                    }
                    None => -1,
                };
                let mut o = Open::new(r, previous, self.settle_s, self.startup_s);
                o.push(r);
                self.open = Some(o);
            }
        }
    }

    fn close(&mut self, seg: Segment) {
        self.closed.push_back(seg);
        while self.closed.len() > self.max_closed {
            let Some(old) = self.closed.pop_front() else { break };
            let d = self.dropped.get_or_insert(Dropped {
                segments: 0,
                diagnoses: 0,
                start_s: old.start_s,
            });
            d.segments += 1;
            d.diagnoses += old.count;
        }
    }

    /// No record taken yet.
    pub fn is_empty(&self) -> bool {
        self.open.is_none()
    }

    /// The closed segments kept, then the open one; the same as
    /// [`segments`] of all the records pushed (but for the dropped ones).
    pub fn segments(&self) -> Vec<Segment> {
        let mut out: Vec<Segment> = self.closed.iter().cloned().collect();
        if let Some(o) = &self.open {
            out.push(o.segment(o.last_s));
        }
        if let Some(first) = out.first_mut() {
            first.dropped_before = self.dropped;
        }
        out
    }
}

/// Splits `records` (in order) into stretches of one true class. `settle_s`
/// is where the steady share starts (after the start for the first stretch
/// it is `startup_s`, the estimator's start-up). A [`SegmentTracker`] fed
/// the records, so at most [`MAX_CLOSED_SEGMENTS`] + 1 segments.
pub fn segments(records: &[Record], settle_s: f64, startup_s: f64) -> Vec<Segment> {
    let mut t = SegmentTracker::new(settle_s, startup_s);
    for r in records {
        t.push(r);
    }
    t.segments()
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
    if let Some(d) = segs.first().and_then(|g| g.dropped_before) {
        let _ = writeln!(
            s,
            "{:>10} | {:>6.1} – {:>6.1} | {} earlier segments ({} diagnoses) not kept (the last {} are)",
            "…",
            d.start_s,
            segs[0].start_s,
            d.segments,
            d.diagnoses,
            segs.len()
        );
    }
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

    /// The batch algorithm `segments` had before the tracker, kept as the reference.
    fn reference(records: &[Record], settle_s: f64, startup_s: f64) -> Vec<Segment> {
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
            let trailing = seg.iter().rev().take_while(|r| r.reported == class).count();
            let isolated_s = (trailing > 0).then(|| seg[seg.len() - trailing].motor_time_s - start);
            let others_from = start + if previous < 0 { startup_s } else { 0.0 };
            let is_wrong: Vec<bool> = seg
                .iter()
                .map(|r| {
                    r.motor_time_s >= others_from
                        && r.reported >= 0
                        && r.reported != class
                        && r.reported != previous
                })
                .collect();
            let wrong = is_wrong.iter().filter(|w| **w).count();
            let wrong_episodes = (0..is_wrong.len())
                .filter(|&k| is_wrong[k] && (k == 0 || !is_wrong[k - 1]))
                .count();
            out.push(Segment {
                class,
                previous,
                start_s: start,
                end_s: end,
                first_report_s,
                steady_share,
                others,
                isolated_s,
                wrong,
                wrong_episodes,
                count: seg.len(),
                dropped_before: None,
            });
            i = j;
        }
        out
    }

    fn tracked(records: &[Record], settle_s: f64, startup_s: f64) -> Vec<Segment> {
        let mut t = SegmentTracker::new(settle_s, startup_s);
        for r in records {
            t.push(r);
        }
        t.segments()
    }

    fn example() -> Vec<Record> {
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
        r
    }

    /// A few thousand records: truth changing at random (including unknown
    /// truth), reports mostly right, with noise over −2..=7 and odd values.
    fn random_ish(n: usize, seed: u64) -> Vec<Record> {
        let mut x = seed;
        let mut next = move || {
            x ^= x << 13;
            x ^= x >> 7;
            x ^= x << 17;
            x
        };
        let mut out = Vec::with_capacity(n);
        let mut truth = 0;
        let mut left = 0u64;
        let mut t = 0.0;
        for _ in 0..n {
            if left == 0 {
                left = 100 + next() % 900;
                let c = (next() % 7) as i32 - 1;
                truth = if c == truth { c + 1 } else { c };
            }
            left -= 1;
            let noise = next() % 100;
            let rep = match noise {
                0..=84 => truth,
                85..=96 => (next() % 10) as i32 - 2,
                97 => 1000,
                98 => -77,
                _ => shared::CLASS_NONE,
            };
            out.push(rec(t, truth, rep));
            t += 0.05 + (next() % 900) as f64 / 1000.0;
        }
        out
    }

    #[test]
    fn finds_first_report_and_steady_share() {
        let r = example();
        let s = segments(&r, 40.0, 10.0);
        assert_eq!(s.len(), 2);
        assert_eq!(s[0].first_report_s, Some(5.0));
        assert_eq!(s[0].steady_share, Some(1.0));
        assert_eq!(s[1].first_report_s, Some(30.0));
        assert_eq!(s[1].others, vec![3]);
        assert!((s[1].steady_share.unwrap() - 59.0 / 60.0).abs() < 1e-12);
        assert!(format_segments(&s, 40.0, 10.0).contains("30.0 s"));
    }

    #[test]
    fn tracker_equals_batch_on_the_example() {
        let r = example();
        assert_eq!(tracked(&r, 40.0, 10.0), reference(&r, 40.0, 10.0));
        assert_eq!(segments(&r, 40.0, 10.0), reference(&r, 40.0, 10.0));
        for n in 0..r.len() {
            assert_eq!(tracked(&r[..n], 40.0, 10.0), reference(&r[..n], 40.0, 10.0), "{n}");
        }
    }

    #[test]
    fn tracker_equals_batch_on_a_random_ish_run() {
        for seed in [1, 0x9e37_79b9_7f4a_7c15, 12345] {
            let r = random_ish(5000, seed);
            let want = reference(&r, SETTLE_S, 60.0);
            assert!(want.len() >= 8, "{} segments", want.len());
            assert!(want.iter().any(|s| s.steady_share.is_some()));
            assert!(want.iter().any(|s| s.steady_share.is_none()));
            assert!(want.iter().any(|s| s.others.contains(&1000)));
            assert_eq!(tracked(&r, SETTLE_S, 60.0), want, "seed {seed}");
            // Cut anywhere: the open segment too.
            assert_eq!(tracked(&r[..3333], SETTLE_S, 60.0), reference(&r[..3333], SETTLE_S, 60.0));
        }
    }

    #[test]
    fn keeps_a_bounded_number_of_segments_and_says_so() {
        // The truth flaps every record: one segment per record.
        let r: Vec<Record> = (0..5000i32).map(|k| rec(f64::from(k), k % 2, 0)).collect();
        let mut t = SegmentTracker::new(SETTLE_S, 60.0);
        for x in &r {
            t.push(x);
        }
        let got = t.segments();
        assert_eq!(got.len(), MAX_CLOSED_SEGMENTS + 1);
        assert!(t.closed.capacity() <= 2 * (MAX_CLOSED_SEGMENTS + 1));
        let d = got[0].dropped_before.expect("dropped");
        assert_eq!(d.segments, 5000 - MAX_CLOSED_SEGMENTS - 1);
        assert_eq!(d.diagnoses, d.segments);
        assert_eq!(d.start_s, 0.0);
        assert!(got[1..].iter().all(|s| s.dropped_before.is_none()));
        // The kept ones are the last ones, as the batch gives them.
        let want = reference(&r, SETTLE_S, 60.0);
        let mut first = got[0].clone();
        first.dropped_before = None;
        assert_eq!(first, want[want.len() - got.len()]);
        assert_eq!(got[1..], want[want.len() - got.len() + 1..]);
        let text = format_segments(&got, SETTLE_S, 60.0);
        assert!(text.contains("3975 earlier segments (3975 diagnoses) not kept"), "{text}");
        assert_eq!(text.lines().count(), 2 + MAX_CLOSED_SEGMENTS + 1);
    }

    #[test]
    fn small_cap_keeps_the_open_segment() {
        let r = random_ish(3000, 7);
        let mut t = SegmentTracker::with_max_closed(SETTLE_S, 60.0, 0);
        for x in &r {
            t.push(x);
        }
        let want = reference(&r, SETTLE_S, 60.0);
        let got = t.segments();
        assert_eq!(got.len(), 1);
        assert_eq!(got[0].dropped_before.map(|d| d.segments), Some(want.len() - 1));
        assert_eq!(got[0].dropped_before.map(|d| d.diagnoses + got[0].count), Some(r.len()));
    }
}
