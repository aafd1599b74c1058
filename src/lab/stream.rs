//! What the plots need from a run, gathered from the stream of diagnoses in
//! bounded memory ([`PlotData`]), so that a months-long run can still be
//! drawn at its end.
//!
//! - The R̂ series and the true and reported class over motor time are
//!   downsampled online into at most a fixed number of [`Bucket`]s: each
//!   bucket holds the same number of records; when the buckets are all used,
//!   neighbouring pairs are merged and the bucket width doubles. A bucket
//!   keeps its first and last motor time, the mean, min and max of R̂, and
//!   the last true and reported class.
//! - The settled estimates per true class (for the scatter of R̂ against
//!   K̂_E) are a fixed-capacity reservoir sample per class (Algorithm R with
//!   a small deterministic generator, so that a run gives the same plot each
//!   time), with the running ranges of all the settled estimates.
//! - The time span and the R̂ range the estimates plot uses.
//!
//! The memory is set by the capacities ([`PlotData::with_capacity`]), not
//! by the number of records.

use super::timeline::{Record, SETTLE_S};

/// Points of the downsampled series by default.
pub const DEFAULT_POINTS: usize = 4096;

/// Settled estimates kept per true class by default.
pub const DEFAULT_PER_CLASS: usize = 2000;

/// Reservoirs: true classes 0..`CLASSES − 1`; higher classes share the last one.
pub const CLASSES: usize = 8;

/// An estimate is settled this long (s) after the first record, while the
/// first true class holds (the estimator's start-up).
pub const STARTUP_SETTLE_S: f64 = 60.0;

/// The R̂ of the series is taken from this motor time on (s): the very first
/// estimates are the RLS's initial guess.
pub const R_SERIES_FROM_S: f64 = 1.0;

/// The R̂ range of the estimates plot is taken from this motor time on (s).
pub const R_RANGE_FROM_S: f64 = 5.0;

/// A run of consecutive records, summarised.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Bucket {
    /// Motor time of its first record (s).
    pub t_first_s: f64,
    /// Motor time of its last record (s).
    pub t_last_s: f64,
    /// Records in it.
    pub count: u64,
    /// Finite R̂ from [`R_SERIES_FROM_S`] on: how many.
    pub r_count: u64,
    /// Their sum (Ω).
    pub r_sum: f64,
    /// Their minimum (Ω) (+∞ if none).
    pub r_min: f64,
    /// Their maximum (Ω) (−∞ if none).
    pub r_max: f64,
    /// True class of its last record.
    pub true_class: i32,
    /// Reported class of its last record.
    pub reported: i32,
}

impl Bucket {
    fn new(r: &Record) -> Self {
        let mut b = Self {
            t_first_s: r.motor_time_s,
            t_last_s: r.motor_time_s,
            count: 0,
            r_count: 0,
            r_sum: 0.0,
            r_min: f64::INFINITY,
            r_max: f64::NEG_INFINITY,
            true_class: r.true_class,
            reported: r.reported,
        };
        b.add(r);
        b
    }

    fn add(&mut self, r: &Record) {
        self.t_last_s = r.motor_time_s;
        self.count += 1;
        self.true_class = r.true_class;
        self.reported = r.reported;
        if r.motor_time_s > R_SERIES_FROM_S && r.r_ohm.is_finite() {
            self.r_count += 1;
            self.r_sum += r.r_ohm;
            self.r_min = self.r_min.min(r.r_ohm);
            self.r_max = self.r_max.max(r.r_ohm);
        }
    }

    /// `self` followed by `next`.
    fn merge(&self, next: &Self) -> Self {
        Self {
            t_first_s: self.t_first_s,
            t_last_s: next.t_last_s,
            count: self.count + next.count,
            r_count: self.r_count + next.r_count,
            r_sum: self.r_sum + next.r_sum,
            r_min: self.r_min.min(next.r_min),
            r_max: self.r_max.max(next.r_max),
            true_class: next.true_class,
            reported: next.reported,
        }
    }

    /// Mean R̂ (Ω), if the bucket has any.
    pub fn r_mean(&self) -> Option<f64> {
        (self.r_count > 0).then(|| self.r_sum / self.r_count as f64)
    }

    /// Middle of its time span (s).
    pub fn t_mid_s(&self) -> f64 {
        0.5 * (self.t_first_s + self.t_last_s)
    }
}

/// The series, downsampled online to at most `cap` buckets.
#[derive(Debug, Clone)]
struct Series {
    cap: usize,
    /// Records per bucket.
    width: u64,
    /// Full buckets (fewer than `cap`, allocated once).
    full: Vec<Bucket>,
    /// The bucket being filled.
    current: Option<Bucket>,
}

impl Series {
    fn new(cap: usize) -> Self {
        // Even, so that merging pairs keeps every full bucket the same width.
        let cap = (cap.max(2) / 2) * 2;
        Self { cap, width: 1, full: Vec::with_capacity(cap), current: None }
    }

    fn push(&mut self, r: &Record) {
        let b = match &mut self.current {
            Some(b) => {
                b.add(r);
                b
            }
            None => self.current.insert(Bucket::new(r)),
        };
        if b.count < self.width {
            return;
        }
        let b = *b;
        self.current = None;
        self.full.push(b);
        if self.full.len() == self.cap {
            let n = self.cap / 2;
            for i in 0..n {
                self.full[i] = self.full[2 * i].merge(&self.full[2 * i + 1]);
            }
            self.full.truncate(n);
            self.width *= 2;
        }
    }

    fn iter(&self) -> impl Iterator<Item = &Bucket> {
        self.full.iter().chain(self.current.as_ref())
    }
}

/// One settled estimate.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Settled {
    /// Motor time (s).
    pub motor_time_s: f64,
    /// True class.
    pub true_class: i32,
    /// R̂ (Ω).
    pub r_ohm: f64,
    /// K̂_E (V/rpm).
    pub ke_v_per_rpm: f64,
}

/// A uniform sample of at most `cap` of the items offered (Algorithm R).
#[derive(Debug, Clone)]
struct Reservoir {
    cap: usize,
    seen: u64,
    items: Vec<Settled>,
}

impl Reservoir {
    fn new(cap: usize) -> Self {
        // Allocated at the first item: most classes of a run may never be seen.
        Self { cap, seen: 0, items: Vec::new() }
    }

    fn offer(&mut self, s: Settled, rng: &mut SplitMix64) {
        self.seen += 1;
        if self.items.len() < self.cap {
            if self.items.capacity() == 0 {
                self.items.reserve_exact(self.cap);
            }
            self.items.push(s);
        } else {
            let j = rng.below(self.seen);
            if let Some(slot) = self.items.get_mut(j as usize) {
                *slot = s;
            }
        }
    }
}

/// SplitMix64 (Steele, Lea & Flood): small, fast, good enough for sampling.
#[derive(Debug, Clone)]
struct SplitMix64(u64);

impl SplitMix64 {
    fn next(&mut self) -> u64 {
        self.0 = self.0.wrapping_add(0x9e37_79b9_7f4a_7c15);
        let mut z = self.0;
        z = (z ^ (z >> 30)).wrapping_mul(0xbf58_476d_1ce4_e5b9);
        z = (z ^ (z >> 27)).wrapping_mul(0x94d0_49bb_1331_11eb);
        z ^ (z >> 31)
    }

    /// Uniform in 0..n (n > 0), by the multiply-shift of Lemire (the bias,
    /// below n / 2⁶⁴, does not matter here).
    fn below(&mut self, n: u64) -> u64 {
        ((u128::from(self.next()) * u128::from(n)) >> 64) as u64
    }
}

fn widen(range: &mut Option<(f64, f64)>, v: f64) {
    if v.is_finite() {
        let (lo, hi) = range.get_or_insert((v, v));
        *lo = lo.min(v);
        *hi = hi.max(v);
    }
}

/// What the three plots need, fed one [`Record`] at a time (in order), in
/// memory bounded by its capacities.
///
/// By default, 4096 points of series ([`DEFAULT_POINTS`]) and 2000 settled
/// estimates per true class ([`DEFAULT_PER_CLASS`], [`CLASSES`] classes):
/// under 0.6 MB however long the run.
///
/// An estimate is *settled* when its true class is known (≥ 0) and has held
/// for [`STARTUP_SETTLE_S`] since the first record (first stretch) or
/// [`SETTLE_S`] since the true class last changed.
#[derive(Debug, Clone)]
pub struct PlotData {
    records: u64,
    series: Series,
    reservoirs: Vec<Reservoir>,
    rng: SplitMix64,
    /// Motor time of the first and of the last record (s).
    span: Option<(f64, f64)>,
    t_max: f64,
    /// R̂ from [`R_RANGE_FROM_S`] on.
    r_range: Option<(f64, f64)>,
    settled_r: Option<(f64, f64)>,
    settled_ke: Option<(f64, f64)>,
    /// True class of the last record, when it started, and whether it is
    /// the first stretch.
    truth: Option<(i32, f64, bool)>,
}

impl Default for PlotData {
    fn default() -> Self {
        Self::new()
    }
}

impl PlotData {
    /// Empty, with the default capacities: by default, 4096 points of series
    /// and 2000 settled estimates per true class.
    pub fn new() -> Self {
        Self::with_capacity(DEFAULT_POINTS, DEFAULT_PER_CLASS)
    }

    /// Empty, with at most `points` points of series (rounded down to an
    /// even number, at least 2) and `per_class` settled estimates per class.
    pub fn with_capacity(points: usize, per_class: usize) -> Self {
        Self {
            records: 0,
            series: Series::new(points),
            reservoirs: (0..CLASSES).map(|_| Reservoir::new(per_class)).collect(),
            rng: SplitMix64(0x5eed_fd1f_0000_0001),
            span: None,
            t_max: 1.0,
            r_range: None,
            settled_r: None,
            settled_ke: None,
            truth: None,
        }
    }

    /// A `PlotData` of all of `records`.
    pub fn from_records(records: &[Record]) -> Self {
        let mut d = Self::new();
        for r in records {
            d.push(r);
        }
        d
    }

    /// Takes the next record.
    pub fn push(&mut self, r: &Record) {
        let t = r.motor_time_s;
        self.records += 1;
        self.series.push(r);
        let first = self.span.map_or(t, |s| s.0);
        self.span = Some((first, t));
        self.t_max = self.t_max.max(t);
        if t > R_RANGE_FROM_S {
            widen(&mut self.r_range, r.r_ohm);
        }

        let (since, first_stretch) = match self.truth {
            Some((c, since, first)) if c == r.true_class => (since, first),
            prev => (t, prev.is_none()),
        };
        self.truth = Some((r.true_class, since, first_stretch));
        let need = if first_stretch { STARTUP_SETTLE_S } else { SETTLE_S };
        if r.true_class >= 0
            && t - since >= need
            && r.r_ohm.is_finite()
            && r.ke_v_per_rpm.is_finite()
        {
            widen(&mut self.settled_r, r.r_ohm);
            widen(&mut self.settled_ke, r.ke_v_per_rpm);
            let k = (r.true_class as usize).min(CLASSES - 1);
            let s = Settled {
                motor_time_s: t,
                true_class: r.true_class,
                r_ohm: r.r_ohm,
                ke_v_per_rpm: r.ke_v_per_rpm,
            };
            self.reservoirs[k].offer(s, &mut self.rng);
        }
    }

    /// Records taken.
    pub fn len(&self) -> u64 {
        self.records
    }

    /// No record taken yet.
    pub fn is_empty(&self) -> bool {
        self.records == 0
    }

    /// The downsampled series, in time order (at most the capacity).
    pub fn series(&self) -> impl Iterator<Item = &Bucket> {
        self.series.iter()
    }

    /// Records per bucket of the series now (the last one may hold fewer).
    pub fn bucket_width(&self) -> u64 {
        self.series.width
    }

    /// The sample of settled estimates of true class `class` (classes of
    /// [`CLASSES`] − 1 and above share one).
    pub fn settled(&self, class: usize) -> &[Settled] {
        &self.reservoirs[class.min(CLASSES - 1)].items
    }

    /// Every sampled settled estimate.
    pub fn all_settled(&self) -> impl Iterator<Item = &Settled> {
        self.reservoirs.iter().flat_map(|r| &r.items)
    }

    /// How many settled estimates of true class `class` there were in all.
    pub fn settled_seen(&self, class: usize) -> u64 {
        self.reservoirs[class.min(CLASSES - 1)].seen
    }

    /// Motor time of the first and the last record (s).
    pub fn span(&self) -> Option<(f64, f64)> {
        self.span
    }

    /// The largest motor time, at least 1 s (the plots' x axis).
    pub fn t_max(&self) -> f64 {
        self.t_max
    }

    /// Range of the finite R̂ from [`R_RANGE_FROM_S`] on (Ω).
    pub fn r_range(&self) -> Option<(f64, f64)> {
        self.r_range
    }

    /// Range of R̂ of all the settled estimates (Ω).
    pub fn settled_r_range(&self) -> Option<(f64, f64)> {
        self.settled_r
    }

    /// Range of K̂_E of all the settled estimates (V/rpm).
    pub fn settled_ke_range(&self) -> Option<(f64, f64)> {
        self.settled_ke
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    fn rec(t: f64, truth: i32, rep: i32, r: f64, ke: f64) -> Record {
        Record {
            seq: 0,
            motor_time_s: t,
            true_class: truth,
            reported: rep,
            instant: rep,
            r_ohm: r,
            ke_v_per_rpm: ke,
            e2e_ns: 0,
        }
    }

    /// Record `k` of a long run: 20 ms apart, the truth cycling 0, 1, 2, 0, 3
    /// every `stretch` records, R̂ and K̂_E wobbling around the class's values.
    fn long_run(k: u64, stretch: u64) -> Record {
        const CYCLE: [i32; 5] = [0, 1, 2, 0, 3];
        let truth = CYCLE[((k / stretch) % 5) as usize];
        let wobble = ((k as f64) * 0.37).sin();
        rec(
            k as f64 * 0.02,
            truth,
            if k % stretch < 1000 { 0 } else { truth },
            2.2 + 0.13 * f64::from(truth) + 0.01 * wobble,
            0.029 + 1e-5 * wobble,
        )
    }

    /// The settled rule as plots.rs had it (for a first record at t = 0).
    fn settled_reference(records: &[Record]) -> Vec<Settled> {
        let mut out = Vec::new();
        let mut since = 0.0;
        let mut last = i32::MIN;
        for r in records {
            if r.true_class != last {
                last = r.true_class;
                since = r.motor_time_s;
            }
            let need = if since == 0.0 { 60.0 } else { 250.0 };
            if r.true_class >= 0 && r.motor_time_s - since >= need {
                out.push(Settled {
                    motor_time_s: r.motor_time_s,
                    true_class: r.true_class,
                    r_ohm: r.r_ohm,
                    ke_v_per_rpm: r.ke_v_per_rpm,
                });
            }
        }
        out
    }

    #[test]
    fn a_million_records_stay_within_the_capacities() {
        const N: u64 = 1_000_000;
        const STRETCH: u64 = 50_000; // 1000 s
        let mut d = PlotData::new();
        let (mut rmin, mut rmax) = (f64::INFINITY, f64::NEG_INFINITY);
        for k in 0..N {
            let r = long_run(k, STRETCH);
            if r.motor_time_s > R_SERIES_FROM_S {
                rmin = rmin.min(r.r_ohm);
                rmax = rmax.max(r.r_ohm);
            }
            d.push(&r);
        }
        assert_eq!(d.len(), N);
        // The series: bounded, and covering the whole run.
        let series: Vec<&Bucket> = d.series().collect();
        assert!(series.len() <= DEFAULT_POINTS && series.len() > DEFAULT_POINTS / 4);
        assert!(d.series.full.capacity() <= DEFAULT_POINTS, "{}", d.series.full.capacity());
        assert_eq!(series[0].t_first_s, 0.0);
        let last = long_run(N - 1, STRETCH).motor_time_s;
        assert_eq!(series[series.len() - 1].t_last_s, last);
        assert_eq!(d.span(), Some((0.0, last)));
        assert_eq!(d.t_max(), last);
        assert_eq!(series.iter().map(|b| b.count).sum::<u64>(), N);
        assert!(series.windows(2).all(|w| w[0].t_last_s < w[1].t_first_s));
        assert!(series[..series.len() - 1].iter().all(|b| b.count == d.bucket_width()));
        assert_eq!(series.iter().map(|b| b.r_min).fold(f64::INFINITY, f64::min), rmin);
        assert_eq!(series.iter().map(|b| b.r_max).fold(f64::NEG_INFINITY, f64::max), rmax);
        // The true class of the last bucket is the last record's.
        assert_eq!(series[series.len() - 1].true_class, long_run(N - 1, STRETCH).true_class);
        // The reservoirs: bounded, and only settled estimates of their class.
        for c in 0..CLASSES {
            let s = d.settled(c);
            assert!(s.len() <= DEFAULT_PER_CLASS);
            assert!(d.reservoirs[c].items.capacity() <= DEFAULT_PER_CLASS);
            for p in s {
                assert_eq!(p.true_class as usize, c);
                let k = (p.motor_time_s / 0.02).round() as u64;
                let start = (k / STRETCH) * STRETCH;
                let need = if start == 0 { STARTUP_SETTLE_S } else { SETTLE_S };
                assert!(p.motor_time_s - start as f64 * 0.02 >= need - 1e-9, "{p:?}");
                assert_eq!(*p, {
                    let r = long_run(k, STRETCH);
                    Settled {
                        motor_time_s: r.motor_time_s,
                        true_class: r.true_class,
                        r_ohm: r.r_ohm,
                        ke_v_per_rpm: r.ke_v_per_rpm,
                    }
                });
            }
        }
        for c in 0..4 {
            assert_eq!(d.settled(c).len(), DEFAULT_PER_CLASS, "class {c}");
            assert!(d.settled_seen(c) > 10 * DEFAULT_PER_CLASS as u64);
        }
        assert!(d.settled(4).is_empty());
        // Class 0 is settled in many stretches: the sample spans them all.
        let (lo, hi) = d
            .settled(0)
            .iter()
            .fold((f64::MAX, f64::MIN), |(a, b), p| (a.min(p.motor_time_s), b.max(p.motor_time_s)));
        assert!(lo < 2000.0 && hi > 18_000.0, "{lo} .. {hi}");
        let (klo, khi) = d.settled_ke_range().unwrap();
        assert!(klo >= 0.029 - 1e-5 && khi <= 0.029 + 1e-5 && klo < khi);
    }

    #[test]
    fn a_short_run_is_kept_exactly() {
        // 3000 records over 600 s, truth 0 then 2 from 300 s: fewer than the capacities.
        let records: Vec<Record> = (0..3000)
            .map(|k| {
                let t = f64::from(k) * 0.2;
                let truth = if t < 300.0 { 0 } else { 2 };
                rec(t, truth, if k % 7 == 0 { -2 } else { truth }, 2.2 + f64::from(k) * 1e-4, 0.03)
            })
            .collect();
        let d = PlotData::from_records(&records);
        let series: Vec<&Bucket> = d.series().collect();
        assert_eq!(series.len(), records.len());
        assert_eq!(d.bucket_width(), 1);
        for (b, r) in series.iter().zip(&records) {
            assert_eq!((b.t_first_s, b.t_last_s, b.count), (r.motor_time_s, r.motor_time_s, 1));
            assert_eq!((b.true_class, b.reported), (r.true_class, r.reported));
            let want = (r.motor_time_s > R_SERIES_FROM_S).then_some(r.r_ohm);
            assert_eq!(b.r_mean(), want);
        }
        let want = settled_reference(&records);
        assert_eq!(want.len(), 3000 - 300 - 1250);
        let got: Vec<Settled> = d.all_settled().copied().collect();
        assert_eq!(got, want);
        assert_eq!(d.settled(2).len(), 1500 - 1250);
        let rs: Vec<f64> =
            records.iter().filter(|r| r.motor_time_s > 5.0).map(|r| r.r_ohm).collect();
        assert_eq!(d.r_range(), Some((rs[0], rs[rs.len() - 1])));
    }

    #[test]
    fn merging_keeps_counts_and_means() {
        let mut d = PlotData::with_capacity(8, 4);
        let records: Vec<Record> =
            (0..1001).map(|k| rec(2.0 + f64::from(k), 0, 0, f64::from(k % 10), 0.03)).collect();
        for r in &records {
            d.push(r);
        }
        let series: Vec<&Bucket> = d.series().collect();
        assert!(series.len() <= 8);
        assert_eq!(d.bucket_width(), 128);
        assert_eq!(series.iter().map(|b| b.count).sum::<u64>(), 1001);
        // Records 0..128: twelve cycles of 0..=9, then 0..=7.
        assert_eq!(series[0].r_mean(), Some((12.0 * 45.0 + 28.0) / 128.0));
        assert_eq!(series[0].r_min, 0.0);
        assert_eq!(series[0].r_max, 9.0);
        assert_eq!(series[series.len() - 1].t_last_s, 1002.0);
        assert_eq!(d.settled(0).len(), 4);
        assert_eq!(d.settled_seen(0), 1001 - 60);
    }
}
