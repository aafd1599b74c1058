//! [`Diagnoser`]: one [`Estimate`] in, one [`Diagnosis`] out — the model,
//! the unknown bound, the hysteresis and the diagnosis state, without any I/O.
//!
//! Each estimate is classified as it is: the predictive density
//! N(μᵢ, Σᵢ + P̂) with the estimate's own variance P̂ (see
//! [`crate::GaussianBayes::classify_with`]). Its instant decision is
//!
//! - no class (`changing`) if the estimator has just detected a change
//!   ([`why::CHANGE`]), if the features or their variances (or, for a
//!   commissioned model, the mean speed) are not yet known
//!   ([`why::NOT_YET`]), or if no class's posterior reaches
//!   `[classifier] credible_posterior` while the estimate is young (less
//!   than `settle_ms` since the last change, [`why::SETTLING`]); for a
//!   commissioned model, the posterior against the points halfway between
//!   its classes too ([`Model::credibility`]);
//! - `unknown` if a commissioned model never saw the motor at this mean
//!   speed ([`Model::speed_range`], [`why::SPEED`]), or once the estimate
//!   has settled (`settle_ms` after the last change; `changing`,
//!   [`why::SETTLING`], before) if even the nearest class is farther than
//!   the χ² bound ([`why::FAR`]) or still no class is credible (it lies
//!   between classes: a fault the model does not know, [`why::BETWEEN`]);
//! - else the most probable class ([`why::NONE`]).
//!
//! [`Diagnosis::why`] says which; every diagnosis carries the estimate's
//! [`MotorState`], so the size of the departure (ΔR̂, Δī and their sd)
//! whatever the class.
//!
//! A detected change ends the reported class at once (state `changing`);
//! a class is reported once its instant decision has held `hold` times.
//!
//! The state ([`DiagnosisState`]) is `ok` while a class is reported,
//! `unknown` while "unknown" is, `changing` while no class has held yet,
//! and `stale` when no *updated* estimate has come for the stale time:
//! counted in estimates (one per frame period) while estimates come without
//! updates (motor stopped, pwm too low, too little excitation), and in
//! wall-clock time while none come at all ([`Diagnoser::heartbeat`]). A
//! stale diagnosis names no class; once updates resume, the class reported
//! before is back at the first estimate that agrees with it.
//!
//! The state is `degraded` while the line is too poor to trust
//! ([`Diagnoser::on_link`]): the link health reports' detected errors give
//! the bit-error rate, the checksum's escape probability at that rate the
//! frames altered past every check (`shared::line`), and above
//! `[classifier] undetected_max` per frame a degraded diagnosis names no
//! class. It clears when the rate falls below half of that (a hysteresis,
//! so a line near the bound does not flicker), and the class reported
//! before comes back as after `stale`. `stale` comes first: a line that
//! brings no frame is not judged on its errors.

use shared::line::{LineQuality, LineQualitySettings};
use shared::{
    CLASS_NONE, CLASS_UNKNOWN, Diagnosis, DiagnosisState, Estimate, LinkHealth, MAX_CLASSES,
    MotorState, why,
};

use crate::bayes::Classification;
use crate::config::ClassifierConfig;
use crate::hysteresis::Hysteresis;
use crate::model::Model;

/// Turns estimates into diagnoses. Allocates nothing per estimate.
#[derive(Debug, Clone)]
pub struct Diagnoser {
    model: Model,
    bound: f64,
    hysteresis: Hysteresis,
    stale_after_estimates: u64,
    stale_after_ns: u64,
    since_update: u64,
    last_estimate_ns: u64,
    stale: bool,
    credible: f64,
    settle_estimates: u64,
    /// The model's speed range (rpm), for a commissioned one.
    speed: Option<(f64, f64)>,
    line: LineQuality,
    undetected_max: f64,
    degraded: bool,
    last: Diagnosis,
}

fn state_of(reported: i32) -> DiagnosisState {
    match reported {
        CLASS_NONE => DiagnosisState::Changing,
        CLASS_UNKNOWN => DiagnosisState::Unknown,
        _ => DiagnosisState::Ok,
    }
}

impl Diagnoser {
    /// `bound`: the squared Mahalanobis distance past which an estimate is
    /// unknown; `hold`: the hysteresis in estimates. Credibility, staleness
    /// and the line as `[classifier]`'s defaults ([`ClassifierConfig`]) at
    /// the default frame period; no prior class.
    pub fn new(model: Model, bound: f64, hold: u32) -> Self {
        let d = ClassifierConfig::default();
        let period_ms = u64::from(shared::protocol::DEFAULT_PERIOD_MS);
        let sut = Self {
            speed: model.speed_range(),
            model,
            bound,
            hysteresis: Hysteresis::new(hold),
            stale_after_estimates: 0,
            stale_after_ns: 0,
            since_update: 0,
            last_estimate_ns: 0,
            stale: false,
            credible: 0.0,
            settle_estimates: 0,
            line: LineQuality::default(),
            undetected_max: 0.0,
            degraded: false,
            last: Diagnosis::default(),
        };
        sut.with_staleness(d.stale_after_ms, period_ms)
            .with_credibility(d.credible_posterior, d.settle_ms, period_ms)
            .with_line(d.undetected_max, LineQualitySettings::default())
    }

    /// A class is named only when its posterior reaches `credible`; an
    /// estimate `settle_ms` after the last change that has none is unknown.
    pub fn with_credibility(mut self, credible: f64, settle_ms: u64, period_ms: u64) -> Self {
        self.credible = credible;
        self.settle_estimates = settle_ms.div_ceil(period_ms.max(1));
        self
    }

    /// The instant decision of `c` for estimate `e`, and why it names no
    /// class (module docs).
    fn decide(
        &self,
        e: &Estimate,
        x: &[f64; 2],
        x_var: &[f64; 2],
        c: &Classification,
    ) -> (i32, u8) {
        let d = self.model.dim();
        if e.motor.since_change == 0 {
            return (CLASS_NONE, why::CHANGE);
        }
        if !x[..d].iter().chain(&x_var[..d]).all(|v| v.is_finite()) {
            return (CLASS_NONE, why::NOT_YET);
        }
        if let Some((lo, hi)) = self.speed {
            let rpm = e.motor.rpm_mean;
            if rpm.is_nan() {
                return (CLASS_NONE, why::NOT_YET);
            }
            if !(lo..=hi).contains(&rpm) {
                return (CLASS_UNKNOWN, why::SPEED);
            }
        }
        let instant = c.instant_class(self.bound);
        let young = e.motor.since_change < self.settle_estimates;
        if instant == CLASS_UNKNOWN && young {
            // a fresh estimate carries the transient that set it off (a
            // set-point step's acceleration in Δī) beyond its P̂
            (CLASS_NONE, why::SETTLING)
        } else if instant == CLASS_UNKNOWN {
            (CLASS_UNKNOWN, why::FAR)
        } else if self.model.credibility(c, x, x_var) >= self.credible {
            (instant, why::NONE)
        } else if !young {
            (CLASS_UNKNOWN, why::BETWEEN)
        } else {
            (CLASS_NONE, why::SETTLING)
        }
    }

    /// Degraded while more than `undetected_max` frames per frame are
    /// estimated to pass the protocol's checks altered (0: never), with the
    /// line's rates followed over `line`'s window.
    pub fn with_line(mut self, undetected_max: f64, line: LineQualitySettings) -> Self {
        self.undetected_max = undetected_max;
        self.line = LineQuality::new(line);
        self
    }

    /// A link health report: updates the line's rates and whether the
    /// diagnosis is degraded. Returns the new state of that when it
    /// changed (`Some(true)`: degraded from now on).
    pub fn on_link(&mut self, h: &LinkHealth) -> Option<bool> {
        self.line.on_link(h);
        let u = self.line.undetected_per_frame();
        let degraded = if self.undetected_max <= 0.0 {
            false
        } else if self.degraded {
            u > 0.5 * self.undetected_max
        } else {
            u > self.undetected_max
        };
        if degraded == self.degraded {
            return None;
        }
        self.degraded = degraded;
        if degraded {
            self.hysteresis.suspend();
        }
        Some(degraded)
    }

    /// The line's rates as the link reports show them.
    pub fn line(&self) -> &LineQuality {
        &self.line
    }

    /// Whether the line is too poor to trust now.
    pub fn is_degraded(&self) -> bool {
        self.degraded
    }

    /// Stale after `stale_after_ms` without an updated estimate, at one
    /// estimate per `period_ms`.
    pub fn with_staleness(mut self, stale_after_ms: u64, period_ms: u64) -> Self {
        self.set_staleness(stale_after_ms, period_ms);
        self
    }

    fn set_staleness(&mut self, stale_after_ms: u64, period_ms: u64) {
        self.stale_after_estimates = stale_after_ms.div_ceil(period_ms.max(1)).max(1);
        self.stale_after_ns = stale_after_ms.saturating_mul(1_000_000).max(1);
    }

    /// Starts with `prior` (the class reported before a restart) waiting to
    /// be confirmed by the first estimate (see [`Hysteresis::with_prior`]).
    pub fn with_prior(mut self, prior: i32) -> Self {
        self.hysteresis = Hysteresis::with_prior(self.hysteresis.hold(), prior);
        self
    }

    /// Classifies `e`, which arrived at `now_ns`. The diagnosis carries
    /// `e`'s seq and stamps; `stamps.diagnosis_published_ns` is left for the
    /// publisher to set.
    pub fn diagnose(&mut self, e: &Estimate, now_ns: u64) -> (Diagnosis, Classification) {
        self.last_estimate_ns = now_ns;
        if e.updated != 0 {
            self.since_update = 0;
        } else {
            self.since_update = self.since_update.saturating_add(1);
        }
        let (x, x_var) = self.model.features_of(e);
        let c = self.model.classify_values(&x, &x_var);
        let (instant, why) = self.decide(e, &x, &x_var, &c);
        let stale = self.since_update >= self.stale_after_estimates;
        let (reported, state) = if stale {
            self.enter_stale();
            (CLASS_NONE, DiagnosisState::Stale)
        } else if self.degraded {
            self.stale = false;
            (CLASS_NONE, DiagnosisState::Degraded)
        } else {
            self.stale = false;
            if e.motor.since_change == 0 {
                // a change: the class reported so far no longer holds
                self.hysteresis.suspend();
            }
            let reported = self.hysteresis.update(instant);
            (reported, state_of(reported))
        };
        let mut posteriors = [0.0; MAX_CLASSES];
        posteriors.copy_from_slice(&c.posteriors);
        let d = Diagnosis {
            seq: e.seq,
            stamps: e.stamps,
            motor: e.motor,
            n_classes: c.n_classes as u32,
            reported_class: reported,
            instant_class: instant,
            state: state as u8,
            why,
            _pad: [0; 2],
            posteriors,
            mahalanobis2: c.mahalanobis2,
            features: [x[0], if self.model.dim() > 1 { x[1] } else { f64::NAN }],
            feature_sd: [
                x_var[0].sqrt(),
                if self.model.dim() > 1 { x_var[1].sqrt() } else { f64::NAN },
            ],
            changes: e.counters.changes_detected + e.counters.load_changes_detected,
            gated: e.counters.gated(),
            ber: self.line.ber(),
            undetected_rate: self.line.undetected_per_frame(),
        };
        self.last = d;
        (d, c)
    }

    fn enter_stale(&mut self) {
        if !self.stale {
            self.stale = true;
            self.hysteresis.suspend();
        }
    }

    /// At `now_ns` with no estimate since the last call: once the stale time
    /// has passed without any estimate (from `started_ns` if none came
    /// yet), a `stale` heartbeat diagnosis to publish (no stamps of a frame,
    /// the last seq and estimate, NaN before the first); `None` while not stale.
    pub fn heartbeat(&mut self, now_ns: u64, started_ns: u64) -> Option<Diagnosis> {
        let since = if self.last_estimate_ns == 0 { started_ns } else { self.last_estimate_ns };
        if now_ns.saturating_sub(since) < self.stale_after_ns {
            return None;
        }
        self.enter_stale();
        let none_yet = self.last_estimate_ns == 0;
        Some(Diagnosis {
            stamps: shared::Stamps::default(),
            motor: if none_yet {
                MotorState { r_ohm: f64::NAN, ke_v_per_rpm: f64::NAN, ..self.last.motor }
            } else {
                self.last.motor
            },
            reported_class: CLASS_NONE,
            instant_class: CLASS_NONE,
            state: DiagnosisState::Stale as u8,
            why: why::NONE,
            n_classes: self.model.n_classes() as u32,
            ber: self.line.ber(),
            undetected_rate: self.line.undetected_per_frame(),
            ..self.last
        })
    }

    /// Whether the last diagnosis was stale.
    pub fn is_stale(&self) -> bool {
        self.stale
    }

    /// The model.
    pub fn model(&self) -> &Model {
        &self.model
    }

    /// The unknown bound on r².
    pub fn bound(&self) -> f64 {
        self.bound
    }

    /// The hysteresis state.
    pub fn hysteresis(&self) -> &Hysteresis {
        &self.hysteresis
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use shared::Stamps;

    fn estimate(seq: u64, r: f64) -> Estimate {
        Estimate {
            seq,
            stamps: Stamps { sample_ns: 5_000_000_000 + seq * 20_000_000, ..Stamps::default() },
            motor: shared::MotorState {
                r_ohm: r,
                ke_v_per_rpm: 0.0295,
                since_change: u64::MAX,
                ..Default::default()
            },
            r_norm_ohm: r,
            updated: 1,
            ..Estimate::default()
        }
    }

    #[test]
    fn copies_seq_and_stamps_and_debounces() {
        let mut sut = Diagnoser::new(Model::paper(), 10.828, 3);
        let mut reported = Vec::new();
        let mut states = Vec::new();
        for (k, r) in [2.1819, 2.1819, 2.1819, 2.3264, 2.1819, 9.0, 9.0, 9.0].iter().enumerate() {
            let e = estimate(k as u64, *r);
            let (d, _) = sut.diagnose(&e, 1);
            assert_eq!(d.seq, e.seq);
            assert_eq!(d.stamps, e.stamps);
            assert_eq!(d.n_classes, 5);
            reported.push(d.reported_class);
            states.push(d.state());
        }
        assert_eq!(reported, [CLASS_NONE, CLASS_NONE, 0, 0, 0, 0, 0, CLASS_UNKNOWN]);
        use DiagnosisState::*;
        assert_eq!(states, [Changing, Changing, Ok, Ok, Ok, Ok, Ok, Unknown]);
    }

    #[test]
    fn estimates_without_updates_go_stale_and_the_class_comes_back() {
        // stale after 100 ms at 20 ms: the 5th estimate without an update
        let mut sut = Diagnoser::new(Model::paper(), 10.828, 3).with_staleness(100, 20);
        for k in 0..3 {
            sut.diagnose(&estimate(k, 2.3264), 1);
        }
        let mut states = Vec::new();
        for k in 3..10 {
            let e = Estimate { updated: 0, ..estimate(k, 2.3264) };
            let (d, _) = sut.diagnose(&e, 1);
            states.push((d.state(), d.reported_class));
        }
        use DiagnosisState::*;
        assert_eq!(&states[..4], &[(Ok, 1); 4]);
        assert_eq!(&states[4..], &[(Stale, CLASS_NONE); 3]);
        let (d, _) = sut.diagnose(&estimate(10, 2.3264), 1);
        assert_eq!((d.state(), d.reported_class), (Ok, 1), "back at once");
    }

    #[test]
    fn no_estimates_at_all_give_a_stale_heartbeat() {
        let mut sut = Diagnoser::new(Model::paper(), 10.828, 1).with_staleness(2000, 20);
        sut.diagnose(&estimate(7, 2.4658), 1_000_000_000);
        assert!(sut.heartbeat(2_500_000_000, 0).is_none());
        let h = sut.heartbeat(3_000_000_000, 0).unwrap();
        assert!(h.is_heartbeat());
        assert_eq!((h.state(), h.reported_class, h.seq), (DiagnosisState::Stale, CLASS_NONE, 7));
        let (d, _) = sut.diagnose(&estimate(8, 2.4658), 3_100_000_000);
        assert_eq!((d.state(), d.reported_class), (DiagnosisState::Ok, 2));
    }

    fn link(t_s: u64, sent: u64, good: u64) -> LinkHealth {
        LinkHealth {
            t_ns: t_s * 1_000_000_000,
            bytes: sent * 11,
            frames_good: good,
            connected: 1,
            ..LinkHealth::default()
        }
    }

    #[test]
    fn a_poor_line_degrades_the_diagnosis_and_its_recovery_brings_the_class_back() {
        let mut sut = Diagnoser::new(Model::paper(), 10.828, 3);
        let mut seq = 0;
        let mut next = |sut: &mut Diagnoser| {
            seq += 1;
            let (d, _) = sut.diagnose(&estimate(seq, 2.3264), 1);
            (d.state(), d.reported_class)
        };
        for _ in 0..3 {
            next(&mut sut);
        }
        assert_eq!(next(&mut sut), (DiagnosisState::Ok, 1));
        // BER 1e-3 (8.4 % of frames fail): tolerated
        let (mut sent, mut good, mut t) = (0, 0, 0);
        assert_eq!(sut.on_link(&link(t, sent, good)), None);
        let mut line = |sut: &mut Diagnoser, fail: u64, secs: u64| {
            let mut changed = Vec::new();
            for _ in 0..secs {
                t += 1;
                sent += 50;
                good += 50 - fail;
                changed.extend(sut.on_link(&link(t, sent, good)));
            }
            changed
        };
        assert!(line(&mut sut, 4, 300).is_empty());
        assert_eq!(next(&mut sut), (DiagnosisState::Ok, 1));
        assert!((sut.line().ber() - 1e-3).abs() < 2e-4, "{}", sut.line().ber());
        // BER 1e-2 (29 of 50 frames fail): degraded within seconds
        let changed = line(&mut sut, 29, 10);
        assert_eq!(changed, [true]);
        let (d, _) = sut.diagnose(&estimate(100, 2.3264), 1);
        assert_eq!((d.state(), d.reported_class), (DiagnosisState::Degraded, CLASS_NONE));
        assert!(
            d.ber > 1.5e-3 && d.undetected_rate > ClassifierConfig::default().undetected_max,
            "{d:?}"
        );
        // clean again: clears by itself, and the class is back at once
        assert_eq!(line(&mut sut, 0, 600), [false]);
        assert_eq!(next(&mut sut), (DiagnosisState::Ok, 1));
        // 0 turns it off
        let mut off = Diagnoser::new(Model::paper(), 10.828, 3).with_line(0.0, Default::default());
        off.on_link(&link(0, 0, 0));
        assert_eq!(off.on_link(&link(100, 5000, 100)), None);
        assert!(!off.is_degraded());
    }

    fn commissioned() -> Model {
        let h = crate::model::HealthyModel {
            features: vec![crate::Feature::DeltaR, crate::Feature::DeltaI],
            mean: vec![0.0, 0.0],
            covariance: vec![vec![9e-4, 0.0], vec![0.0, 1e-4]],
            samples: 1000,
            coil_r20_ohm: 2.0793,
            i_healthy_a: 0.6192,
            rpm_min: 300.0,
            rpm_max: 420.0,
            description: None,
        };
        Model::commissioned(&h, &[]).unwrap()
    }

    fn departure(seq: u64, dr: f64, rpm: f64, since_change: u64) -> Estimate {
        let mut e = estimate(seq, 2.18);
        e.motor.delta_r_ohm = dr;
        e.motor.delta_r_sd = 0.005;
        e.motor.delta_i_a = 0.0;
        e.motor.delta_i_sd = 0.005;
        e.motor.rpm_mean = rpm;
        e.motor.since_change = since_change;
        e
    }

    #[test]
    fn a_speed_the_motor_was_not_commissioned_at_is_unknown() {
        let model = commissioned();
        let bound = model.chi2_bound(0.999);
        let mut sut = Diagnoser::new(model, bound, 1);
        // class 1 is +0.165 Ω in series on the paper motor
        for (rpm, want) in [(360.0, (1, why::NONE)), (300.0 - 19.0, (1, why::NONE))] {
            let (d, _) = sut.diagnose(&departure(1, 0.165, rpm, u64::MAX), 1);
            assert_eq!((d.instant_class, d.why), want, "{rpm} rpm");
        }
        // past the margin (20 rpm, more than 5 % of the 120 rpm span), either side
        for rpm in [279.0, 441.0, 3000.0] {
            let (d, _) = sut.diagnose(&departure(2, 0.165, rpm, u64::MAX), 1);
            assert_eq!((d.instant_class, d.why), (CLASS_UNKNOWN, why::SPEED), "{rpm} rpm");
            assert_eq!(d.state(), DiagnosisState::Unknown);
            assert_eq!(d.motor.delta_r_ohm, 0.165, "the size whatever the class");
        }
        let (d, _) = sut.diagnose(&departure(3, 0.165, f64::NAN, u64::MAX), 1);
        assert_eq!((d.instant_class, d.why), (CLASS_NONE, why::NOT_YET));
    }

    #[test]
    fn every_decision_without_a_class_says_why() {
        let model = commissioned();
        let bound = model.chi2_bound(0.999);
        let mut sut = Diagnoser::new(model, bound, 1).with_credibility(0.95, 10_000, 20);
        let mut why_of = |e: Estimate| {
            let (d, _) = sut.diagnose(&e, 1);
            (d.instant_class, d.why, shared::why::text(d.why))
        };
        assert_eq!(why_of(departure(0, 0.0, 360.0, 0)).1, why::CHANGE);
        assert_eq!(why_of(departure(1, f64::NAN, 360.0, 1)).1, why::NOT_YET);
        // halfway between +0.165 and +0.316 Ω: young, then settled
        let half = 0.5 * (0.165 + 0.316);
        assert_eq!(
            why_of(departure(2, half, 360.0, 10)),
            (CLASS_NONE, why::SETTLING, "no class credible while the estimate settles")
        );
        assert_eq!(
            why_of(departure(3, half, 360.0, 500)),
            (CLASS_UNKNOWN, why::BETWEEN, "between classes")
        );
        // far from every class: young (the transient that set the change
        // off may still be in it), then settled
        assert_eq!(why_of(departure(4, 5.0, 360.0, 10)).1, why::SETTLING);
        assert_eq!(
            why_of(departure(4, 5.0, 360.0, 500)),
            (CLASS_UNKNOWN, why::FAR, "far from every class")
        );
        assert_eq!(why_of(departure(5, 0.0, 360.0, 500)), (0, why::NONE, ""));
    }

    #[test]
    fn a_prior_that_the_estimate_confirms_is_reported_at_once() {
        let mut sut = Diagnoser::new(Model::paper(), 10.828, 50).with_prior(1);
        let (d, _) = sut.diagnose(&estimate(0, 2.3264), 1);
        assert_eq!((d.state(), d.reported_class), (DiagnosisState::Ok, 1));
        let mut sut = Diagnoser::new(Model::paper(), 10.828, 50).with_prior(1);
        let (d, _) = sut.diagnose(&estimate(0, 2.1819), 1);
        assert_eq!((d.state(), d.reported_class), (DiagnosisState::Changing, CLASS_NONE));
    }
}
