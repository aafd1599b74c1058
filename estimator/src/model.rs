//! The motor's process model (SPEC §3) around an [`Rls<2>`]: frames in,
//! [`Estimate`]s out, with the frame-level counters.
//!
//! v̄ = R·ī + K_E·ω, with v̄ = pwm·V_supply, ī = i_b / pwm and ω in rpm:
//! θ = [R, K_E], φ = [ī, ω], y = v̄ (paper eq. 1–4).

use nalgebra::Vector2;
use shared::{Estimate, EstimatorCounters, Frame};

use crate::checkpoint::Checkpoint;
use crate::rls::{Outcome, Rls, RlsSettings, RlsSettingsError, RlsStateError};

/// Facts of the motor and the frame stream that the model needs.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct ModelSettings {
    /// Supply voltage V_supply (V): v̄ = pwm·V_supply. By default, 24.
    pub v_supply: f64,
    /// Frames with a duty below this are skipped and counted (ī = i_b/pwm is
    /// meaningless near pwm = 0). By default, 0.05.
    pub pwm_min: f64,
}

impl Default for ModelSettings {
    fn default() -> Self {
        Self { v_supply: 24.0, pwm_min: 0.05 }
    }
}

/// Why [`ModelSettings`] or [`RlsSettings`] cannot make a [`MotorEstimator`].
#[derive(Debug, Clone, PartialEq, thiserror::Error)]
pub enum SettingsError {
    /// A bad supply voltage.
    #[error("[motor] v_supply = {0} V: it must be a positive number of volts, e.g. 24.0")]
    VSupply(f64),
    /// A bad pwm minimum.
    #[error("[estimator] pwm_min = {0}: it must lie in [0, 1), e.g. 0.05")]
    PwmMin(f64),
    /// Bad RLS settings.
    #[error("[estimator]: {0}")]
    Rls(#[from] RlsSettingsError),
    /// A period or interval of zero.
    #[error("[estimator] {0} must be at least 1 ms")]
    Duration(&'static str),
    /// A realtime wish no machine can grant.
    #[error("{0}")]
    Realtime(String),
}

impl ModelSettings {
    /// Checks every value.
    pub fn validate(&self) -> Result<(), SettingsError> {
        if !(self.v_supply > 0.0 && self.v_supply.is_finite()) {
            return Err(SettingsError::VSupply(self.v_supply));
        }
        if !(self.pwm_min >= 0.0 && self.pwm_min < 1.0) {
            return Err(SettingsError::PwmMin(self.pwm_min));
        }
        Ok(())
    }
}

/// One frame's worth of what the model needs (a [`Frame`] or a CSV row).
#[derive(Debug, Clone, Copy, PartialEq, Default)]
pub struct Observation {
    /// Acquisition's sequence number.
    pub seq: u64,
    /// Bridge current i_b (A).
    pub ib_a: f64,
    /// PWM duty, 0–1.
    pub pwm: f64,
    /// Rotor speed (rpm).
    pub rpm: f64,
}

impl From<&Frame> for Observation {
    fn from(f: &Frame) -> Self {
        Self { seq: f.seq, ib_a: f.ib_a, pwm: f.pwm, rpm: f.rpm }
    }
}

/// R and K_E from the frame stream: [`Rls<2>`] plus the process model,
/// sequence tracking and the published [`EstimatorCounters`].
#[derive(Debug, Clone)]
pub struct MotorEstimator {
    rls: Rls<2>,
    model: ModelSettings,
    counters: EstimatorCounters,
    next_seq: Option<u64>,
    generation: u64,
}

impl MotorEstimator {
    /// A fresh estimator at θ0, P0.
    pub fn new(rls: RlsSettings<2>, model: ModelSettings) -> Result<Self, SettingsError> {
        model.validate()?;
        Ok(Self {
            rls: Rls::new(rls)?,
            model,
            counters: EstimatorCounters::default(),
            next_seq: None,
            generation: 0,
        })
    }

    /// Processes one frame: counts it, updates θ̂ if it is usable, and says
    /// what was done. `stamps` and `estimate_published_ns` are left for the
    /// caller ([`MotorEstimator::on_frame`] copies the frame's). Allocates
    /// nothing.
    pub fn step(&mut self, obs: Observation) -> Estimate {
        self.counters.frames += 1;
        self.generation += 1;
        match self.next_seq {
            Some(next) if obs.seq > next => {
                self.counters.lost_frames =
                    self.counters.lost_frames.saturating_add(obs.seq - next);
            }
            Some(next) if obs.seq < next => {
                tracing::info!(
                    from = next - 1,
                    to = obs.seq,
                    "frame sequence went back (acquisition restarted?); counting gaps from here"
                );
            }
            _ => {}
        }
        self.next_seq = Some(obs.seq.saturating_add(1));

        let mut estimate = Estimate { seq: obs.seq, ..Estimate::default() };
        if obs.pwm.is_nan() || obs.pwm < self.model.pwm_min || obs.pwm <= 0.0 {
            self.counters.skipped_low_pwm += 1;
            estimate.excitation = self.rls.excitation();
        } else {
            let phi = Vector2::new(obs.ib_a / obs.pwm, obs.rpm);
            let y = obs.pwm * self.model.v_supply;
            let report = self.rls.update(&phi, y);
            estimate.prediction_error_v = report.prediction_error;
            estimate.excitation = report.excitation;
            estimate.updated = u8::from(report.outcome == Outcome::Updated);
            if report.outcome == Outcome::RejectedNonFinite {
                tracing::warn!(seq = obs.seq, "frame with a non-finite value not used");
            }
        }
        let rls = self.rls.counters();
        self.counters.updates = rls.updates;
        self.counters.skipped_low_excitation = rls.skipped_low_excitation;
        self.counters.covariance_resets = rls.covariance_resets;
        self.counters.trace_clamps = rls.trace_clamps;
        self.fill(&mut estimate);
        estimate
    }

    /// [`MotorEstimator::step`] on a frame, with the frame's stamps copied.
    pub fn on_frame(&mut self, frame: &Frame) -> Estimate {
        let mut estimate = self.step(Observation::from(frame));
        estimate.stamps = frame.stamps;
        estimate
    }

    fn fill(&self, e: &mut Estimate) {
        let theta = self.rls.theta();
        let p = self.rls.covariance();
        e.r_ohm = theta[0];
        e.ke_v_per_rpm = theta[1];
        e.p_diag = [p[(0, 0)], p[(1, 1)]];
        e.counters = self.counters;
    }

    /// Counts a period whose frame did not arrive by its deadline.
    pub fn count_deadline_miss(&mut self) {
        self.counters.deadline_misses += 1;
    }

    /// Sets P back to P0 (on command).
    pub fn reset_covariance(&mut self) {
        self.rls.reset_covariance();
        self.counters.covariance_resets = self.rls.counters().covariance_resets;
        self.generation += 1;
    }

    /// Counters since this estimator was made.
    pub fn counters(&self) -> &EstimatorCounters {
        &self.counters
    }

    /// Samples rejected as not finite since this estimator was made (not in
    /// [`EstimatorCounters`]).
    pub fn rejected_non_finite(&self) -> u64 {
        self.rls.counters().rejected_non_finite
    }

    /// The RLS inside.
    pub fn rls(&self) -> &Rls<2> {
        &self.rls
    }

    /// Changes each time the state does; a checkpoint is due only then.
    pub fn generation(&self) -> u64 {
        self.generation
    }

    /// The state to write to a checkpoint.
    pub fn checkpoint(&self) -> Checkpoint<2> {
        Checkpoint {
            forgetting_factor: self.rls.settings().forgetting_factor,
            last_seq: self.next_seq.map(|s| s.saturating_sub(1)),
            state: self.rls.state(),
        }
    }

    /// Resumes θ̂, P and the excitation window from `cp`. Counters start from
    /// zero, and the first frame after it opens a new sequence (no gap is
    /// counted across a restart).
    pub fn resume(&mut self, cp: &Checkpoint<2>) -> Result<(), RlsStateError> {
        self.rls.restore(&cp.state)?;
        self.generation += 1;
        Ok(())
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    fn sut() -> MotorEstimator {
        MotorEstimator::new(RlsSettings::default(), ModelSettings::default()).unwrap()
    }

    /// A consistent observation for R = 2.2 Ω, K_E = 0.04 V/rpm at 24 V.
    fn obs(seq: u64, pwm: f64, ibar: f64) -> Observation {
        let rpm = (pwm * 24.0 - 2.2 * ibar) / 0.04;
        Observation { seq, ib_a: ibar * pwm, pwm, rpm }
    }

    #[test]
    fn maps_frames_onto_the_model_and_converges() {
        let mut sut = sut();
        for k in 0..20_000u64 {
            let pwm = 0.3 + 0.6 * ((k * 37 % 101) as f64 / 100.0);
            let ibar = 0.5 + 2.5 * ((k * 53 % 97) as f64 / 96.0);
            sut.step(obs(k, pwm, ibar));
        }
        let e = sut.step(obs(20_000, 0.5, 1.0));
        assert!((e.r_ohm - 2.2).abs() < 1e-6 && (e.ke_v_per_rpm - 0.04).abs() < 1e-8, "{e:?}");
        assert_eq!(e.updated, 1);
        assert!(e.prediction_error_v.abs() < 1e-6);
        assert_eq!(e.counters.frames, 20_001);
        assert_eq!(e.p_diag, [sut.rls().covariance()[(0, 0)], sut.rls().covariance()[(1, 1)]]);
    }

    #[test]
    fn skips_and_counts_low_pwm_frames() {
        let mut sut = sut();
        let e = sut.step(Observation { seq: 0, ib_a: 0.0, pwm: 0.04, rpm: 0.0 });
        assert_eq!((e.updated, e.counters.skipped_low_pwm), (0, 1));
        let e = sut.step(Observation { seq: 1, ib_a: 0.0, pwm: f64::NAN, rpm: 0.0 });
        assert_eq!(e.counters.skipped_low_pwm, 2);
        let e = sut.step(obs(2, 0.05, 1.0));
        assert_eq!(e.counters.skipped_low_pwm, 2);
        assert_eq!(e.counters.frames, 3);
    }

    #[test]
    fn counts_sequence_gaps_as_lost_frames() {
        let mut sut = sut();
        for seq in [5, 6, 9, 10, 20] {
            sut.step(obs(seq, 0.5, 1.0));
        }
        assert_eq!(sut.counters().lost_frames, 2 + 9);
        // a restart of acquisition (seq back to 0) is not a loss
        sut.step(obs(0, 0.5, 1.0));
        sut.step(obs(1, 0.5, 1.0));
        assert_eq!(sut.counters().lost_frames, 11);
    }

    #[test]
    fn on_frame_copies_stamps_and_seq() {
        let mut sut = sut();
        let frame = Frame {
            seq: 42,
            stamps: shared::Stamps { sample_ns: 1, frame_published_ns: 4, ..Default::default() },
            ib_a: 0.5,
            pwm: 0.5,
            rpm: 100.0,
            ..Default::default()
        };
        let e = sut.on_frame(&frame);
        assert_eq!((e.seq, e.stamps), (42, frame.stamps));
        assert_eq!(e.stamps.estimate_published_ns, 0);
    }

    #[test]
    fn resumes_from_its_checkpoint() {
        let mut a = sut();
        for k in 0..500u64 {
            a.step(obs(k, 0.3 + (k % 7) as f64 * 0.1, 0.5 + (k % 5) as f64 * 0.5));
        }
        let cp = a.checkpoint();
        assert_eq!(cp.last_seq, Some(499));
        let mut b = sut();
        b.resume(&cp).unwrap();
        assert_eq!(b.rls().state(), a.rls().state());
        assert_eq!(b.counters().frames, 0);
    }

    #[test]
    fn rejects_bad_model_settings() {
        let bad = ModelSettings { v_supply: 0.0, ..Default::default() };
        assert!(MotorEstimator::new(RlsSettings::default(), bad).is_err());
        let bad = ModelSettings { pwm_min: 1.0, ..Default::default() };
        assert!(MotorEstimator::new(RlsSettings::default(), bad).is_err());
    }
}
