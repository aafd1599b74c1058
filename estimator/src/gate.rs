//! The gate in front of the estimate: which frames may update it.
//!
//! The frame's 8-bit sum misses some multi-bit errors (`shared::line`), and
//! the RLS takes every frame it is given as truth. Two tests hold a frame
//! out, each one counted with its reason ([`shared::gate`]):
//!
//! - **plausibility**: speed, duty and bridge current cannot move further
//!   from the last accepted frame than the motor and the drive allow in
//!   the periods between (`[estimator] gate_rpm_step`, `gate_pwm_step`,
//!   `gate_ib_step`, per frame period). Needs no estimate, so it works
//!   from the first frame and while the estimate re-converges.
//! - **innovation**: the standardised innovation
//!   z = (u − m)/s, u = e/√(1 + φᵀPφ), against `gate_innovation` (σ). u, m
//!   and s are the change detector's own ([`crate::change`]): one model of
//!   the innovations serves both, and a gated frame teaches it nothing.
//!
//! What keeps the gate from hiding a real fault: an undetected error is
//! one frame, an abrupt change is a lasting shift. A run of
//! `gate_run_frames` consecutive gated frames is a change, not an outlier:
//! the frame that completes it is let through and, for the innovation, the
//! change is declared at once (P back to P0, as a detector alarm). A
//! smaller shift, inside the gate, is found by the CUSUM as before.

use schemars::JsonSchema;
use serde::{Deserialize, Serialize};
use shared::gate;

use crate::observation::Observation;

/// The gate's thresholds: the `gate_*` keys of `[estimator]` (flattened
/// into [`crate::ModelSettings`]); 0 turns a test off.
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize, JsonSchema)]
#[serde(default)]
pub struct GateSettings {
    /// σ, a frame whose normalised innovation |z| exceeds this is held out
    /// of the estimate; 0 turns the test off.
    #[serde(rename = "gate_innovation")]
    pub innovation: f64,
    /// rpm per frame, largest plausible speed step since the last accepted
    /// frame; 0 turns it off.
    #[serde(rename = "gate_rpm_step")]
    pub rpm_step: f64,
    /// duty per frame, largest plausible duty step; 0 turns it off.
    #[serde(rename = "gate_pwm_step")]
    pub pwm_step: f64,
    /// A per frame, largest plausible bridge-current step; 0 turns it off.
    #[serde(rename = "gate_ib_step")]
    pub ib_step: f64,
    /// frames gated in a row that make a change of the motor, not outliers.
    #[serde(rename = "gate_run_frames")]
    pub run_frames: u32,
}

impl Default for GateSettings {
    fn default() -> Self {
        Self {
            // A Gaussian innovation exceeds 6 σ once in 5·10⁸ frames, and on
            // board-sim's clean line no frame of the 45 000 of each paper
            // scenario did (the innovations' tails are heavier than
            // Gaussian); a bit error at bit 3 or above of the speed byte
            // (32 rpm, 9 σ on the paper's motor) or bit 5 of the duty byte
            // (3 V) lies far beyond it.
            innovation: 6.0,
            // the paper's motor moves at most 12 rpm between frames under its PRBS
            rpm_step: 40.0,
            // the PRBS switches the duty by 2 × 0.05, plus the speed loop's drift
            pwm_step: 0.2,
            // the paper's motor moves at most 0.67 A between frames
            ib_step: 1.5,
            // 60 ms at 20 ms; three undetected errors in a row need an
            // undetected-frame rate near 10⁻³ for a chance of 10⁻⁹ per frame
            run_frames: 3,
        }
    }
}

impl GateSettings {
    /// No gate at all (the paper's recursion takes every frame).
    pub const OFF: Self =
        Self { innovation: 0.0, rpm_step: 0.0, pwm_step: 0.0, ib_step: 0.0, run_frames: 3 };

    /// Why these settings cannot make a gate, naming the key.
    pub fn check(&self) -> Result<(), String> {
        for (key, v, eg) in [
            ("gate_innovation", self.innovation, "6 (standard deviations)"),
            ("gate_rpm_step", self.rpm_step, "40 (rpm per frame)"),
            ("gate_pwm_step", self.pwm_step, "0.2 (duty per frame)"),
            ("gate_ib_step", self.ib_step, "1.5 (A per frame)"),
        ] {
            if !(v >= 0.0 && v.is_finite()) {
                return Err(format!(
                    "{key} = {v}: give a number ≥ 0, e.g. {eg}; 0 turns the test off"
                ));
            }
        }
        if self.run_frames < 2 {
            return Err(format!(
                "gate_run_frames = {}: give at least 2 frames, e.g. 3 (one gated frame must be an outlier)",
                self.run_frames
            ));
        }
        Ok(())
    }
}

/// What the gate says of one frame.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum Verdict {
    /// Use it.
    Pass,
    /// Hold it out, for this reason ([`shared::gate`]).
    Hold(u8),
    /// It completes a run of held frames: a lasting change, use it and
    /// treat it as one (for the innovation: a change of the motor).
    Change(u8),
}

/// The gate's memory: the last accepted frame and the run of held ones.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Gate {
    s: GateSettings,
    last: Option<Observation>,
    run: u32,
}

impl Gate {
    /// Nothing seen yet.
    pub fn new(s: GateSettings) -> Self {
        Self { s, last: None, run: 0 }
    }

    /// Whether `obs` jumps too far from the last accepted frame.
    fn implausible(&self, obs: &Observation) -> bool {
        let Some(last) = self.last else { return false };
        let periods = obs.seq.saturating_sub(last.seq).max(1) as f64;
        let beyond = |step: f64, a: f64, b: f64| step > 0.0 && (a - b).abs() > step * periods;
        beyond(self.s.rpm_step, obs.rpm, last.rpm)
            || beyond(self.s.pwm_step, obs.pwm, last.pwm)
            || beyond(self.s.ib_step, obs.ib_a, last.ib_a)
    }

    /// The plausibility test of `obs` (before the estimate is consulted).
    pub fn plausibility(&mut self, obs: &Observation) -> Verdict {
        if self.implausible(obs) { self.hold(gate::IMPLAUSIBLE) } else { Verdict::Pass }
    }

    /// The innovation test of a frame whose standardised innovation is `z`
    /// (`None`: the innovations are not known yet, nothing to test).
    pub fn innovation(&mut self, z: Option<f64>) -> Verdict {
        match z {
            Some(z) if self.s.innovation > 0.0 && z.abs() > self.s.innovation => {
                self.hold(gate::INNOVATION)
            }
            _ => Verdict::Pass,
        }
    }

    fn hold(&mut self, reason: u8) -> Verdict {
        self.run += 1;
        if self.run >= self.s.run_frames { Verdict::Change(reason) } else { Verdict::Hold(reason) }
    }

    /// `obs` was taken: it is the reference of the next plausibility test,
    /// and a run of held frames ends.
    pub fn accept(&mut self, obs: &Observation) {
        self.last = Some(*obs);
        self.run = 0;
    }

    /// The settings.
    pub fn settings(&self) -> &GateSettings {
        &self.s
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    fn obs(seq: u64, rpm: f64) -> Observation {
        Observation { seq, ib_a: 0.3, pwm: 0.5, rpm }
    }

    #[test]
    fn one_jump_is_held_and_a_lasting_one_becomes_a_change() {
        let mut sut = Gate::new(GateSettings::default());
        assert_eq!(sut.plausibility(&obs(0, 360.0)), Verdict::Pass);
        sut.accept(&obs(0, 360.0));
        // bit 5 of the speed byte: +128 rpm for one frame
        assert_eq!(sut.plausibility(&obs(1, 488.0)), Verdict::Hold(gate::IMPLAUSIBLE));
        assert_eq!(sut.plausibility(&obs(2, 364.0)), Verdict::Pass, "against frame 0");
        sut.accept(&obs(2, 364.0));
        // a step that lasts: held twice, then taken as the new level
        assert_eq!(sut.plausibility(&obs(3, 600.0)), Verdict::Hold(gate::IMPLAUSIBLE));
        assert_eq!(sut.plausibility(&obs(4, 600.0)), Verdict::Hold(gate::IMPLAUSIBLE));
        assert_eq!(sut.plausibility(&obs(5, 600.0)), Verdict::Change(gate::IMPLAUSIBLE));
        sut.accept(&obs(5, 600.0));
        assert_eq!(sut.plausibility(&obs(6, 604.0)), Verdict::Pass);
    }

    #[test]
    fn the_allowed_step_grows_with_lost_frames() {
        let mut sut = Gate::new(GateSettings::default());
        sut.accept(&obs(10, 360.0));
        assert_eq!(sut.plausibility(&obs(13, 460.0)), Verdict::Pass, "3 periods: 120 rpm");
        assert_eq!(sut.plausibility(&obs(11, 460.0)), Verdict::Hold(gate::IMPLAUSIBLE));
    }

    #[test]
    fn the_innovation_test_holds_far_outliers_only() {
        let mut sut = Gate::new(GateSettings::default());
        assert_eq!(sut.innovation(None), Verdict::Pass);
        assert_eq!(sut.innovation(Some(5.9)), Verdict::Pass);
        assert_eq!(sut.innovation(Some(-6.1)), Verdict::Hold(gate::INNOVATION));
        let mut off = Gate::new(GateSettings::OFF);
        assert_eq!(off.innovation(Some(100.0)), Verdict::Pass);
        assert_eq!(off.plausibility(&obs(1, 0.0)), Verdict::Pass);
    }

    #[test]
    fn settings_errors_name_the_key() {
        let bad = GateSettings { rpm_step: -1.0, ..Default::default() };
        assert!(bad.check().unwrap_err().contains("gate_rpm_step"));
        let bad = GateSettings { run_frames: 1, ..Default::default() };
        assert!(bad.check().unwrap_err().contains("gate_run_frames"));
    }
}
