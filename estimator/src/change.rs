//! Change detection on the estimator's own evidence: Page's two-sided
//! CUSUM on the standardised RLS innovations (E. S. Page, "Continuous
//! inspection schemes", Biometrika 41, 1954; M. Basseville and
//! I. Nikiforov, *Detection of Abrupt Changes*, 1993, §2.2).
//!
//! Two [`Innovations`] models per estimator channel predict each
//! innovation's baseline and spread; [`ChangeDetector`] standardises the
//! innovation with them and accumulates
//!
//! ```text
//! u_t  = e_t / √(1 + φᵀPφ)            (e_t = y − φᵀθ̂_{t−1}; Var e_t = σ² (1 + φᵀPφ))
//! w_t  = (u_t − m_{t−1}) · d_t          (m: the innovations' slow baseline; d: a direction)
//! z_t  = (w_t − m'_{t−1}) / s'_{t−1}    (m', s': w's baseline and spread)
//! g⁺_t = max(0, g⁺_{t−1} + z_t − k),  g⁻_t = max(0, g⁻_{t−1} − z_t − k)
//! alarm when max(g⁺, g⁻) > h
//! ```
//!
//! d_t = 1 tests the innovations' mean. For the electrical channel the
//! caller gives d_t = (ī_t − Ī)/σ_ī, the regressor's swing about its mean,
//! which makes w the score of a change in R alone: a change ΔR shifts e by
//! ΔR·ī, and only its part ΔR·(ī − Ī) survives the product, while what
//! shifts all of v̄ alike (the supply's wander, scaling R̂ and K̂_E
//! together) drops out.
//!
//! The baseline m follows what the long-memory estimate lags behind (the
//! supply's slow wander shifts the innovations by up to a standard
//! deviation over minutes) with a time constant of a few seconds, so only a
//! change faster than that accumulates. k is about half the score of the
//! smallest class step on the paper's motor (+0.165 Ω times the current's
//! swing of about 0.5 A, over the innovations' spread of 0.057 V: about
//! 1.4 σ). h sets the false-alarm rate: Siegmund's approximation of the
//! in-control run length, ARL₀ ≈ (e^{2k(h+1.166)} − 2k(h+1.166) − 1)/(2k²),
//! is far beyond a day at the defaults for Gaussian scores, but these
//! innovations have heavier tails (kurtosis 5), so h was set from 24 h runs
//! of board-sim (`examples/change_detector.rs`; README, "Fast isolation").
//! A step of δ standard deviations is found in about (h + 1.166)/(δ − k)
//! frames.
//!
//! The spread s is learned with each sample clipped at ±4 s, so a change in
//! progress (or one bad frame) barely moves it.

use schemars::JsonSchema;
use serde::{Deserialize, Serialize};

/// How a [`ChangeDetector`] decides: the `change_*` keys of `[estimator]`
/// (flattened into [`crate::ModelSettings`]). The load channel's detector
/// takes these too, with its own threshold (`load_change_threshold`).
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize, JsonSchema)]
#[serde(default)]
pub struct DetectorSettings {
    /// σ, CUSUM threshold h on the electrical innovations; 0 turns change
    /// detection off.
    #[serde(rename = "change_threshold")]
    pub threshold: f64,
    /// σ, CUSUM drift k (both channels).
    #[serde(rename = "change_drift")]
    pub drift: f64,
    /// frames, time constant of the innovations' baseline m (both channels).
    #[serde(rename = "change_baseline_frames")]
    pub baseline_frames: f64,
    /// frames after a change without a test, while the estimate
    /// re-converges (both channels).
    #[serde(rename = "change_holdoff_frames")]
    pub holdoff_frames: u32,
    /// Time constant of the innovations' spread s (frames); not a key.
    #[serde(skip)]
    pub spread_frames: f64,
    /// Frames learned before the first test, at start; not a key.
    #[serde(skip)]
    pub warmup_frames: u32,
}

impl Default for DetectorSettings {
    fn default() -> Self {
        Self {
            // At 12, two of five 24 h fault-free runs raised one change; at
            // 15 none did, and every class step is still found within 1 s
            // (README, "Fast isolation").
            threshold: 15.0,
            // about half the smallest class step's 1.4 σ (module docs); at
            // 0.5 the same 24 h runs raised 1–2 changes a day
            drift: 0.75,
            // 5 s at 20 ms: faster than the supply's wander
            baseline_frames: 250.0,
            // 1 s at 20 ms, while the estimate re-converges
            holdoff_frames: 50,
            // 50 s
            spread_frames: 2500.0,
            warmup_frames: 250,
        }
    }
}

impl DetectorSettings {
    /// Why these settings cannot make a detector, naming the key.
    pub fn check(&self) -> Result<(), String> {
        let bad = |key: &str, v: f64, what: &str| Err(format!("{key} = {v}: {what}"));
        if !(self.drift >= 0.0 && self.drift.is_finite()) {
            return bad(
                "change_drift",
                self.drift,
                "give the CUSUM drift k ≥ 0 in standard deviations, e.g. 0.75",
            );
        }
        check_threshold("change_threshold", self.threshold)?;
        if !(self.baseline_frames >= 1.0 && self.baseline_frames.is_finite()) {
            return bad(
                "change_baseline_frames",
                self.baseline_frames,
                "give at least 1 frame, e.g. 250",
            );
        }
        if !(self.spread_frames >= 1.0 && self.spread_frames.is_finite()) {
            return bad("spread_frames", self.spread_frames, "give at least 1 frame, e.g. 2500");
        }
        Ok(())
    }
}

/// Why `h` cannot be the CUSUM threshold of key `key`.
pub(crate) fn check_threshold(key: &str, h: f64) -> Result<(), String> {
    if h >= 0.0 && h.is_finite() {
        Ok(())
    } else {
        Err(format!(
            "{key} = {h}: give the CUSUM threshold h in standard deviations, e.g. 15 (0 turns detection off)"
        ))
    }
}

/// Clip of a sample's standardised value when learning the spread.
const LEARN_CLIP: f64 = 4.0;

/// The innovations' slow baseline m and spread s (running means that
/// start as plain averages and become exponential at their time constants).
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Innovations {
    mean: f64,
    var: f64,
    n_mean: f64,
    n_var: f64,
    mean_frames: f64,
    var_frames: f64,
}

impl Innovations {
    /// Nothing learned, with time constants in frames.
    pub fn new(mean_frames: f64, var_frames: f64) -> Self {
        Self { mean: 0.0, var: 0.0, n_mean: 0.0, n_var: 0.0, mean_frames, var_frames }
    }

    /// The baseline m.
    pub fn mean(&self) -> f64 {
        self.mean
    }

    /// The spread s² (the variance of u about m): σ² of the model's noise.
    pub fn variance(&self) -> f64 {
        self.var
    }

    /// Samples in the spread so far (at most its time constant).
    pub fn samples(&self) -> f64 {
        self.n_var
    }

    /// (u − m)/s; 0 before any spread is known.
    pub fn standardise(&self, u: f64) -> f64 {
        if self.var > 0.0 { (u - self.mean) / self.var.sqrt() } else { 0.0 }
    }

    /// Learns one standardised-to-noise innovation u.
    pub fn learn(&mut self, u: f64) {
        if !u.is_finite() {
            return;
        }
        let sd = self.var.sqrt();
        let u = if self.n_var >= 2.0 && sd > 0.0 {
            self.mean + (u - self.mean).clamp(-LEARN_CLIP * sd, LEARN_CLIP * sd)
        } else {
            u
        };
        self.n_mean = (self.n_mean + 1.0).min(self.mean_frames);
        self.n_var = (self.n_var + 1.0).min(self.var_frames);
        let d = u - self.mean;
        self.mean += d / self.n_mean;
        // Welford-like: the deviation from the old and the new mean
        self.var += (d * (u - self.mean) - self.var) / self.n_var;
    }

    /// Forgets the baseline (kept: the spread), after a change.
    pub fn restart_baseline(&mut self) {
        self.mean = 0.0;
        self.n_mean = 0.0;
    }
}

/// What one innovation did to the detector.
#[derive(Debug, Clone, Copy, PartialEq, Default)]
pub struct Verdict {
    /// The standardised innovation z (0 during warm-up).
    pub z: f64,
    /// max(g⁺, g⁻) / h after this sample: 1 is the alarm.
    pub level: f64,
    /// A change was detected at this sample.
    pub alarm: bool,
}

/// Page's two-sided CUSUM over one channel's innovations (module docs).
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct ChangeDetector {
    s: DetectorSettings,
    innovations: Innovations,
    score: Innovations,
    pos: f64,
    neg: f64,
    learned: u32,
    holdoff: u32,
    since_change: u64,
    alarms: u64,
}

impl ChangeDetector {
    /// Warming up, no change seen.
    pub fn new(s: DetectorSettings) -> Self {
        Self {
            s,
            innovations: Innovations::new(s.baseline_frames, s.spread_frames),
            score: Innovations::new(s.baseline_frames, s.spread_frames),
            pos: 0.0,
            neg: 0.0,
            learned: 0,
            holdoff: 0,
            since_change: u64::MAX,
            alarms: 0,
        }
    }

    /// Takes innovation `e` whose prediction had information `info` = φᵀPφ
    /// (P as the RLS keeps it, unscaled), tested along `direction` d (1 for
    /// the mean; see the module docs). Allocates nothing.
    pub fn observe(&mut self, e: f64, info: f64, direction: f64) -> Verdict {
        let u = e / (1.0 + info.max(0.0)).sqrt();
        let w = (u - self.innovations.mean()) * direction;
        if !(u.is_finite() && w.is_finite()) {
            return Verdict { level: self.level(), ..Verdict::default() };
        }
        self.since_change = self.since_change.saturating_add(1);
        if self.learned < self.s.warmup_frames {
            self.learned += 1;
            self.learn(u, w);
            return Verdict::default();
        }
        let z = self.score.standardise(w);
        if self.holdoff > 0 {
            self.holdoff -= 1;
            self.learn(u, w);
            return Verdict { z, ..Verdict::default() };
        }
        let k = self.s.drift;
        self.pos = (self.pos + z - k).max(0.0);
        self.neg = (self.neg - z - k).max(0.0);
        let h = self.s.threshold;
        if h > 0.0 && self.pos.max(self.neg) > h {
            self.declare_change();
            return Verdict { z, level: 1.0, alarm: true };
        }
        self.learn(u, w);
        Verdict { z, level: self.level(), alarm: false }
    }

    /// The standardised innovation z = (u − m)/s of innovation `e` with
    /// information `info` against this detector's model, for the gate
    /// ([`crate::Gate`]); `None` during the warm-up, before the model
    /// knows the spread. Changes nothing.
    pub fn standardised(&self, e: f64, info: f64) -> Option<f64> {
        if self.learned < self.s.warmup_frames || self.innovations.variance() <= 0.0 {
            return None;
        }
        let u = e / (1.0 + info.max(0.0)).sqrt();
        u.is_finite().then(|| self.innovations.standardise(u))
    }

    /// A change found outside the CUSUM (a lasting run of frames beyond
    /// the gate): an alarm as the CUSUM's own.
    pub fn declare_change(&mut self) {
        self.alarms += 1;
        self.since_change = 0;
        self.pos = 0.0;
        self.neg = 0.0;
        self.holdoff = self.s.holdoff_frames;
        self.innovations.restart_baseline();
        self.score.restart_baseline();
    }

    fn learn(&mut self, u: f64, w: f64) {
        self.innovations.learn(u);
        self.score.learn(w);
    }

    /// max(g⁺, g⁻) / h now (0 with the detector off).
    pub fn level(&self) -> f64 {
        if self.s.threshold > 0.0 { self.pos.max(self.neg) / self.s.threshold } else { 0.0 }
    }

    /// The innovation model (baseline, noise variance σ²).
    pub fn innovations(&self) -> &Innovations {
        &self.innovations
    }

    /// Samples since the last alarm (`u64::MAX` before the first).
    pub fn since_change(&self) -> u64 {
        self.since_change
    }

    /// Alarms so far.
    pub fn alarms(&self) -> u64 {
        self.alarms
    }

    /// Whether the detector is still learning (warm-up or hold-off).
    pub fn learning(&self) -> bool {
        self.learned < self.s.warmup_frames || self.holdoff > 0
    }

    /// The settings.
    pub fn settings(&self) -> &DetectorSettings {
        &self.s
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use rand::SeedableRng;
    use rand_distr::{Distribution, Normal};

    fn noise(seed: u64) -> impl FnMut() -> f64 {
        let mut rng = rand_chacha::ChaCha8Rng::seed_from_u64(seed);
        let n = Normal::new(0.0, 0.1).unwrap();
        move || n.sample(&mut rng)
    }

    #[test]
    fn quiet_innovations_raise_no_alarm() {
        let mut e = noise(1);
        let mut sut = ChangeDetector::new(DetectorSettings::default());
        for _ in 0..200_000 {
            assert!(!sut.observe(e() + 0.05, 0.0, 1.0).alarm);
        }
        assert!((sut.innovations().variance().sqrt() - 0.1).abs() < 0.01);
        assert!((sut.innovations().mean() - 0.05).abs() < 0.02);
    }

    #[test]
    fn a_step_of_one_and_a_half_sigma_is_found_within_seconds_and_a_slow_drift_is_not() {
        let mut e = noise(2);
        let mut sut = ChangeDetector::new(DetectorSettings::default());
        for _ in 0..5000 {
            sut.observe(e(), 0.0, 1.0);
        }
        // a drift of one σ over 1000 s (as fast as the supply's wander)
        for k in 0..50_000 {
            assert!(!sut.observe(e() + 0.1 * k as f64 / 50_000.0, 0.0, 1.0).alarm, "drift at {k}");
        }
        let mut found = None;
        for k in 0..500 {
            if sut.observe(e() + 0.1 + 0.15, 0.0, 1.0).alarm {
                found = Some(k);
                break;
            }
        }
        let k = found.expect("a step of 1.5 σ is detected");
        assert!(k < 150, "after {k} frames");
        assert_eq!((sut.since_change(), sut.alarms()), (0, 1));
        assert!(sut.learning(), "holds off while the estimate re-converges");
    }

    #[test]
    fn a_negative_step_is_found_too_and_threshold_zero_turns_it_off() {
        let mut e = noise(3);
        let mut sut = ChangeDetector::new(DetectorSettings::default());
        let mut off =
            ChangeDetector::new(DetectorSettings { threshold: 0.0, ..Default::default() });
        for _ in 0..3000 {
            let x = e();
            sut.observe(x, 0.0, 1.0);
            off.observe(x, 0.0, 1.0);
        }
        let mut alarms = 0;
        for _ in 0..300 {
            let x = e() - 0.15;
            alarms += u32::from(sut.observe(x, 0.0, 1.0).alarm);
            assert!(!off.observe(x, 0.0, 1.0).alarm);
        }
        assert_eq!(alarms, 1);
    }

    #[test]
    fn settings_errors_name_the_key() {
        let bad = DetectorSettings { threshold: -1.0, ..Default::default() };
        assert!(bad.check().unwrap_err().starts_with("change_threshold = -1"));
    }
}
