//! The motor's process model (SPEC §3) around an [`Rls<2>`]: frames in,
//! [`Estimate`]s out, with the frame-level counters.
//!
//! Two channels, each an RLS with a [`ChangeDetector`] on its innovations,
//! and a third for the size of a resistance fault:
//!
//! - **electrical**: v̄ = R·ī + K_E·ω (paper eq. 1–4), with v̄ = pwm·V_supply,
//!   ī = i_b / pwm and ω in rpm. With the thermal model (the default) R is
//!   written R_coil(T̂) + ΔR: the coil's configured resistance at the
//!   winding temperature T̂, R_coil(T̂) = R₂₀,coil·(1 + α(T̂ − 20 °C)), plus an
//!   excess ΔR that does not heat with it (a bad joint, a cable, the paper's
//!   resistor on a phase). The known part moves to the left:
//!   y = v̄ − R_coil(T̂)·ī, θ = [ΔR, K_E], φ = [ī, ω]; so the estimate stays
//!   put while the winding heats or cools, and only a change of the motor
//!   itself moves it. Without it, y = v̄, θ = [R, K_E].
//! - **load**: the mean motor current Ī, the RLS of y = ī on φ = 1 with a
//!   memory of `[estimator] load_memory_frames`. At a speed set-point the
//!   drive's loop makes the mean current carry the load torque
//!   (J dω/dt = K_T ī − T_c − B ω − T_L averages to K_T Ī = T_c + B ω + T_L),
//!   so a load shows in Ī within a mechanical time constant, where it moves
//!   R̂ only by heating, over minutes. Beside it, the same RLS of the
//!   excess current y = ī − ī_healthy(ω, dω/dt) ([`HealthyCurrent`], with
//!   the speed and acceleration of [`OperatingPoint`]) gives Δī, which a
//!   change of speed or a ramp does not move: its innovations are the ones
//!   the load channel's detector tests.
//! - **swing**: ΔR from the PWM's swing of the current alone. Between two
//!   consecutive frames taken, with y' = y − K_E,nominal·ω,
//!   Δy' = ΔR·Δī (an RLS on φ = Δī, with the electrical channel's λ), so
//!   whatever is the same in both frames drops out: the supply's wander,
//!   the winding temperature's error, a speed reading's bias at this
//!   operating point. The electrical channel's θ̂ slides along its
//!   collinear direction (ΔR̂·ī = −ΔK̂_E·ω) as the operating point and the
//!   supply move (on board-sim's healthy fan over an hour of set-point
//!   steps: K̂_E ±0.7 %, R̂ −0.073…+0.061 Ω off the truth); the swing's
//!   ΔR̂ stayed within −0.024…+0.010 Ω there. It is `delta_r_ohm` of every estimate (with the thermal
//!   model; NaN without), its sd from its innovations' spread. A gap in the
//!   frames taken (a frame held out, not driven, or lost) starts the
//!   differences over.
//!
//! When a channel's detector fires, its estimate re-converges from the
//! frames after the change (in about a second), then goes on with the long
//! memory (λ) and the paper's precision. The load and the swing channels'
//! P are reset to P0. The electrical channel's gets P0's uncertainty on R
//! added, and on K_E only a part in a hundred of K̂_E ([`Rls::reopen`]):
//! the faults it is there for (a resistance, a load) do not change the
//! back-EMF constant, and at one steady speed ī and ω are both nearly
//! constant, so a whole reset would share the step between R̂ and K̂_E by
//! P0 (far wider on K_E·ω than on R·ī) and leave the split to the next
//! change of speed. The part in a hundred lets K̂_E take up what differs
//! between operating points instead of R̂. A command's reset
//! ([`MotorEstimator::reset_covariance`]) is still the whole P0.
//!
//! A [`MotorEstimator`] is made from [`Settings`]: [`MotorSettings`] (the
//! `[motor]` table), [`ModelSettings`] and [`RlsSettings`] (keys of
//! `[estimator]`, deserialised straight from it) and the frame period.

use std::time::Duration;

use nalgebra::{Vector1, Vector2};
use schemars::JsonSchema;
use serde::{Deserialize, Serialize};
use shared::{Estimate, EstimatorCounters, Frame, gate};

use crate::change::{ChangeDetector, DetectorSettings, Innovations, check_threshold};
use crate::checkpoint::Checkpoint;
use crate::gate::{Gate, GateSettings, Verdict};
use crate::observation::Observation;
use crate::operating::OperatingPoint;
use crate::rls::{Outcome, Rls, RlsSettings, RlsSettingsError, RlsStateError, UpdateReport};
use crate::thermal::{ThermalModel, ThermalSettings};

/// The relative standard deviation of K_E that a detected change reopens
/// (see the module docs): the K_E that fits one operating point differs
/// from another's without any fault (on board-sim's fan, K̂_E moved by
/// ±0.7 % over an hour of set-point steps), and the supply's wander scales
/// it by ±0.3 %.
const REOPEN_KE_REL: f64 = 0.01;

/// Usable frames over which the winding's starting temperature is taken as
/// the steady state of their mean ī² (the motor is assumed to have been
/// running at this load; board-sim starts that way). 3 s.
const THERMAL_START_FRAMES: u32 = 150;

/// How the first [`THERMAL_START_FRAMES`] are taken.
#[derive(Debug, Clone, Copy, PartialEq)]
enum ThermalStart {
    /// T̂ is the steady state of the mean ī² so far.
    Starting { i2_sum: f64, n: u32 },
    /// T̂ runs on its own.
    Done,
}

/// Facts of the motor not on the wire. Read by the estimator.
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize, JsonSchema)]
#[serde(default)]
pub struct MotorSettings {
    /// V, supply voltage V_supply: v̄ = pwm·V_supply.
    pub v_supply: f64,
    /// take the coil's heating out of R̂ with the winding's thermal model
    /// (false: R̂ is the hot R, and r20_ohm, winding_c are NaN).
    pub thermal_model: bool,
    /// The winding's thermal constants (used with `thermal_model`).
    #[serde(flatten)]
    pub thermal: ThermalSettings,
    /// V/rpm, the motor's K_E, which R̂ is normalised to against the
    /// supply's error (R̂ · K_E,nominal / K̂_E).
    pub ke_nominal_v_per_rpm: f64,
    /// The current the healthy motor draws (`healthy_current_*`), against
    /// which Δī is measured.
    #[serde(flatten)]
    pub healthy: HealthyCurrent,
}

/// The mean current of the healthy motor at an operating point: keys of
/// `[motor]` (flattened into [`MotorSettings`]). At a steady speed the
/// drive's loop makes K_T ī carry friction and acceleration (J dω/dt =
/// K_T ī − T_c − B ω − T_L), so the healthy motor's mean current is
/// linear in the speed ω and the acceleration dω/dt:
///
/// ```text
/// ī_healthy(ω, dω/dt) = i₀ + i₁ · ω/1000 + i₂ · (dω/dt)/1000
///                       (i₀ = T_c/K_T, i₁ = B/K_T, i₂ = J/K_T; ω in rpm)
/// ```
///
/// and a load torque T_L adds T_L/K_T to it at any speed: Δī = Ī − ī_healthy.
/// `fdi commission` fits i₀, i₁, i₂ over the operating points of a healthy run.
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize, JsonSchema)]
#[serde(default)]
pub struct HealthyCurrent {
    /// A, the healthy motor's mean current at standstill with no
    /// acceleration (Coulomb friction over K_T): i₀.
    #[serde(rename = "healthy_current_a")]
    pub i0_a: f64,
    /// A per 1000 rpm, how the healthy mean current rises with speed
    /// (viscous friction over K_T): i₁.
    #[serde(rename = "healthy_current_a_per_krpm")]
    pub per_krpm: f64,
    /// A per 1000 rpm/s, the current that accelerating draws (inertia
    /// over K_T): i₂.
    #[serde(rename = "healthy_current_a_s_per_krpm")]
    pub s_per_krpm: f64,
}

impl Default for HealthyCurrent {
    fn default() -> Self {
        // board-sim's paper motor: T_c 0.10 N·m, B 2e-4 N·m·s, J 3.4e-3
        // kg·m², K_T 0.175 N·m/A (0.619 A at its 360 rpm)
        Self { i0_a: 0.576, per_krpm: 0.120, s_per_krpm: 2.03 }
    }
}

impl HealthyCurrent {
    /// ī_healthy at `rpm` and `rpm_per_s` (A).
    pub fn at(&self, rpm: f64, rpm_per_s: f64) -> f64 {
        self.i0_a + self.per_krpm * rpm / 1000.0 + self.s_per_krpm * rpm_per_s / 1000.0
    }

    /// Why these cannot make a model, naming the key.
    pub fn check(&self) -> Result<(), String> {
        for (key, v) in [
            ("healthy_current_a", self.i0_a),
            ("healthy_current_a_per_krpm", self.per_krpm),
            ("healthy_current_a_s_per_krpm", self.s_per_krpm),
        ] {
            if !v.is_finite() {
                return Err(format!(
                    "{key} = {v}: give a finite number (fdi commission identifies it)"
                ));
            }
        }
        Ok(())
    }
}

impl Default for MotorSettings {
    fn default() -> Self {
        // board-sim's paper motor
        Self {
            v_supply: 24.0,
            thermal_model: true,
            thermal: ThermalSettings::default(),
            ke_nominal_v_per_rpm: 0.0295,
            healthy: HealthyCurrent::default(),
        }
    }
}

impl MotorSettings {
    /// Why these facts cannot make a model, naming the key.
    pub fn check(&self) -> Result<(), String> {
        if !(self.v_supply > 0.0 && self.v_supply.is_finite()) {
            return Err(format!(
                "v_supply = {} V: it must be a positive number of volts, e.g. 24.0",
                self.v_supply
            ));
        }
        if self.thermal_model {
            self.thermal.check()?;
        }
        if !(self.ke_nominal_v_per_rpm > 0.0 && self.ke_nominal_v_per_rpm.is_finite()) {
            return Err(format!(
                "ke_nominal_v_per_rpm = {}: give the motor's back-EMF constant in V/rpm (> 0), e.g. 0.0295",
                self.ke_nominal_v_per_rpm
            ));
        }
        self.healthy.check()
    }
}

/// How the model takes frames: the keys of `[estimator]` besides the RLS's
/// and the process's (flattened into [`crate::EstimatorConfig`]).
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize, JsonSchema)]
#[serde(default)]
pub struct ModelSettings {
    /// duty 0–1, smallest duty for a frame to be used (ī = i_b/pwm is
    /// meaningless near pwm = 0; the others are skipped and counted).
    pub pwm_min: f64,
    /// Change detection on the electrical innovations (`change_*`).
    #[serde(flatten)]
    pub change: DetectorSettings,
    /// σ, CUSUM threshold h on the motor current; 0 turns it off.
    pub load_change_threshold: f64,
    /// frames, memory of the mean motor current Ī: λ = 1 − 1/this.
    pub load_memory_frames: f64,
    /// Which frames may update the estimate (`gate_*`).
    #[serde(flatten)]
    pub gate: GateSettings,
}

impl Default for ModelSettings {
    fn default() -> Self {
        let change = DetectorSettings::default();
        Self {
            pwm_min: 0.05,
            // the same false-alarm rate as the electrical channel's
            load_change_threshold: change.threshold,
            change,
            // 10 s at 20 ms
            load_memory_frames: 500.0,
            gate: GateSettings::default(),
        }
    }
}

impl ModelSettings {
    /// Why these settings cannot make a model, naming the key.
    pub fn check(&self) -> Result<(), String> {
        if !(self.pwm_min >= 0.0 && self.pwm_min < 1.0) {
            return Err(format!("pwm_min = {}: it must lie in [0, 1), e.g. 0.05", self.pwm_min));
        }
        self.change.check()?;
        check_threshold("load_change_threshold", self.load_change_threshold)?;
        if !(self.load_memory_frames >= 1.0 && self.load_memory_frames.is_finite()) {
            return Err(format!(
                "load_memory_frames = {}: give at least 1 frame, e.g. 500",
                self.load_memory_frames
            ));
        }
        self.gate.check()
    }

    /// The load channel's detector: the electrical one's, with its own threshold.
    fn load_change(&self) -> DetectorSettings {
        DetectorSettings { threshold: self.load_change_threshold, ..self.change }
    }
}

/// Everything a [`MotorEstimator`] is made from, each part as its table
/// gives it ([`crate::resolve`] reads them).
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Settings {
    /// The recursion: `[estimator]`'s RLS keys.
    pub rls: RlsSettings<2>,
    /// How frames are taken: `[estimator]`'s model keys.
    pub model: ModelSettings,
    /// The motor: `[motor]`.
    pub motor: MotorSettings,
    /// The frame period (`[link] period_ms`), the thermal model's time step.
    pub period: Duration,
}

impl Default for Settings {
    fn default() -> Self {
        Self {
            rls: RlsSettings::default(),
            model: ModelSettings::default(),
            motor: MotorSettings::default(),
            period: Duration::from_millis(u64::from(shared::protocol::DEFAULT_PERIOD_MS)),
        }
    }
}

impl Settings {
    /// Checks every value; the error names the table and the key.
    pub fn validate(&self) -> Result<(), SettingsError> {
        self.rls.validate()?;
        self.model.check().map_err(SettingsError::Estimator)?;
        self.motor.check().map_err(SettingsError::Motor)
    }
}

/// Why [`Settings`] cannot make a [`MotorEstimator`].
#[derive(Debug, Clone, PartialEq, thiserror::Error)]
pub enum SettingsError {
    /// A bad key of `[estimator]`; the text names it.
    #[error("[estimator] {0}")]
    Estimator(String),
    /// A bad key of `[motor]`; the text names it.
    #[error("[motor] {0}")]
    Motor(String),
    /// Bad RLS settings.
    #[error("[estimator] {0}")]
    Rls(#[from] RlsSettingsError),
}

/// R and K_E from the frame stream: [`Rls<2>`] plus the process model,
/// the thermal model, the load channel, change detection, sequence
/// tracking and the published [`EstimatorCounters`].
#[derive(Debug, Clone)]
pub struct MotorEstimator {
    rls: Rls<2>,
    load: Rls<1>,
    /// Δī: the RLS of ī − ī_healthy(ω, dω/dt), with the load's memory.
    excess: Rls<1>,
    /// ΔR from the swing: the RLS of Δy' on Δī between consecutive frames
    /// taken (module docs), with its innovations' spread.
    swing: Rls<1>,
    swing_noise: Innovations,
    /// (seq, ī, y') of the last frame taken, while consecutive frames are.
    swing_prev: Option<(u64, f64, f64)>,
    operating: OperatingPoint,
    settings: Settings,
    thermal: Option<ThermalModel>,
    thermal_start: ThermalStart,
    electrical_change: ChangeDetector,
    load_change: ChangeDetector,
    gate: Gate,
    /// ī of the last frame taken (the gated frames' heat).
    last_ibar: f64,
    counters: EstimatorCounters,
    next_seq: Option<u64>,
    generation: u64,
}

impl MotorEstimator {
    /// A fresh estimator at θ0, P0.
    pub fn new(settings: Settings) -> Result<Self, SettingsError> {
        settings.validate()?;
        let (model, motor) = (&settings.model, &settings.motor);
        let load = RlsSettings::<1> {
            forgetting_factor: 1.0 - 1.0 / model.load_memory_frames,
            p0_diag: Vector1::new(100.0),
            ..RlsSettings::unguarded()
        };
        Ok(Self {
            rls: Rls::new(settings.rls)?,
            load: Rls::new(load)?,
            excess: Rls::new(load)?,
            swing: Rls::new(RlsSettings::<1> {
                forgetting_factor: settings.rls.forgetting_factor,
                p0_diag: Vector1::new(settings.rls.p0_diag[0]),
                ..RlsSettings::unguarded()
            })?,
            swing_noise: Innovations::new(model.change.baseline_frames, model.change.spread_frames),
            swing_prev: None,
            operating: OperatingPoint::new(model.load_memory_frames, settings.period.as_secs_f64()),
            thermal: motor.thermal_model.then(|| ThermalModel::new(motor.thermal)),
            thermal_start: ThermalStart::Starting { i2_sum: 0.0, n: 0 },
            electrical_change: ChangeDetector::new(model.change),
            load_change: ChangeDetector::new(model.load_change()),
            gate: Gate::new(model.gate),
            last_ibar: 0.0,
            settings,
            counters: EstimatorCounters::default(),
            next_seq: None,
            generation: 0,
        })
    }

    /// The settings it was made from.
    pub fn settings(&self) -> &Settings {
        &self.settings
    }

    /// R_coil(T̂): the coil's resistance at the winding's temperature (0
    /// without the thermal model, when θ₁ is the whole R).
    /// What a detected load change does to the estimates, on demand: the
    /// load channels start over from P0, and the electrical estimate's R
    /// too (so that it does not mix the two loads: the frames' small biases
    /// differ between them; K_E as `reopen_electrical` says). θ̂ stays. The
    /// change detectors are not told. `fdi commission` restarts a replay
    /// of the healthy run this way, for the spread of a fresh estimate.
    pub fn restart(&mut self) {
        self.load.reset_covariance();
        self.excess.reset_covariance();
        self.reopen_electrical();
    }

    /// A detected change's reset of the electrical channel: P0's
    /// uncertainty on R (ΔR) added, and on K_E a standard deviation of
    /// `REOPEN_KE_REL` of K̂_E (module docs). P is the covariance over the
    /// innovations' variance σ² (Cov θ̂ = σ²P), so that one is added as
    /// (rel·K̂_E)²/σ²; until σ² is known, P0's.
    fn reopen_electrical(&mut self) {
        let p0 = self.rls.p0_diag();
        let ke = self.rls.theta()[1];
        let ke =
            if ke.is_finite() && ke > 0.0 { ke } else { self.settings.motor.ke_nominal_v_per_rpm };
        let sigma2 = known_variance(self.electrical_change.innovations());
        // (never more than P0's: innovations near 0 would make it endless)
        let add_ke = if sigma2.is_finite() && sigma2 > 0.0 {
            ((REOPEN_KE_REL * ke).powi(2) / sigma2).min(p0[1])
        } else {
            p0[1]
        };
        self.rls.reopen(&Vector2::new(p0[0], add_ke));
        self.swing.reset_covariance();
    }

    fn coil_hot(&self) -> f64 {
        self.thermal.as_ref().map_or(0.0, |t| t.coil_r20_ohm() * t.factor())
    }

    /// Steps the thermal model over `frames` periods with the current `ibar`
    /// (the coil's own heat, ī² R_coil(T̂)).
    fn step_thermal(&mut self, ibar: f64, frames: u64) {
        let coil = self.coil_hot();
        let dt_s = self.settings.period.as_secs_f64() * frames as f64;
        let Some(t) = self.thermal.as_mut() else { return };
        match &mut self.thermal_start {
            ThermalStart::Starting { i2_sum, n } => {
                *i2_sum += ibar * ibar;
                *n += 1;
                t.set(t.steady_state_for_r20(*i2_sum / f64::from(*n), t.coil_r20_ohm()));
                if *n >= THERMAL_START_FRAMES {
                    self.thermal_start = ThermalStart::Done;
                }
            }
            ThermalStart::Done => t.step(ibar * ibar, coil, dt_s),
        }
    }

    /// Counts the frames lost before `seq`; returns the periods since the
    /// last frame (1 without a gap).
    fn track_sequence(&mut self, seq: u64) -> u64 {
        let mut periods = 1;
        match self.next_seq {
            Some(next) if seq > next => {
                self.counters.lost_frames = self.counters.lost_frames.saturating_add(seq - next);
                periods += (seq - next).min(1_000_000);
            }
            Some(next) if seq < next => {
                tracing::info!(
                    from = next - 1,
                    to = seq,
                    "frame sequence went back (acquisition restarted?); counting gaps from here"
                );
            }
            _ => {}
        }
        self.next_seq = Some(seq.saturating_add(1));
        periods
    }

    /// Processes one frame: counts it, updates θ̂ and Ī if it is usable,
    /// tests both for a change, steps the thermal model, and says what was
    /// done. `stamps` and `estimate_published_ns` are left for the caller
    /// ([`MotorEstimator::on_frame`] copies the frame's). Allocates nothing.
    pub fn step(&mut self, obs: Observation) -> Estimate {
        self.counters.frames += 1;
        self.generation += 1;
        let periods = self.track_sequence(obs.seq);
        let mut estimate = Estimate { seq: obs.seq, ..Estimate::default() };
        if obs.pwm.is_nan() || obs.pwm < self.settings.model.pwm_min || obs.pwm <= 0.0 {
            self.counters.skipped_low_pwm += 1;
            estimate.excitation = self.rls.excitation();
            self.swing_prev = None;
            // not driven: no current, the winding cools
            if self.thermal_start == ThermalStart::Done {
                self.step_thermal(0.0, periods);
            }
        } else if !self.step_driven(&obs, periods, &mut estimate) {
            self.fill(&mut estimate);
            return estimate;
        }
        let rls = self.rls.counters();
        self.counters.updates = rls.updates;
        self.counters.skipped_low_excitation = rls.skipped_low_excitation;
        self.counters.covariance_resets = rls.covariance_resets;
        self.counters.trace_clamps = rls.trace_clamps;
        self.fill(&mut estimate);
        estimate
    }

    /// A driven frame: the gate, then the update of both channels and their
    /// change tests. False when the gate held the frame out.
    fn step_driven(&mut self, obs: &Observation, periods: u64, estimate: &mut Estimate) -> bool {
        let ibar = obs.ib_a / obs.pwm;
        let phi = Vector2::new(ibar, obs.rpm);
        let y = obs.pwm * self.settings.motor.v_supply - self.coil_hot() * ibar;
        // The gate (crate::gate): plausibility against the frames before,
        // then the innovation against the electrical detector's model of it.
        let (e, info) = self.rls.innovation(&phi, y);
        // A current at the sensor's floor is censored (see below): the
        // detector's model does not cover it, and it is not tested.
        let verdict = match self.gate.plausibility(obs) {
            Verdict::Pass if obs.ib_a > 0.0 => {
                self.gate.innovation(self.electrical_change.standardised(e, info))
            }
            other => other,
        };
        if let Verdict::Hold(reason) = verdict {
            match reason {
                gate::IMPLAUSIBLE => self.counters.gated_implausible += 1,
                _ => self.counters.gated_innovation += 1,
            }
            estimate.gate = reason;
            self.swing_prev = None;
            estimate.prediction_error_v = e;
            estimate.excitation = self.rls.excitation();
            // the winding heats on with the current of the last frame taken
            self.step_thermal(self.last_ibar, periods);
            return false;
        }
        self.gate.accept(obs);
        self.last_ibar = ibar;
        if verdict == Verdict::Change(gate::INNOVATION) {
            // frames beyond the gate for run_frames in a row: the motor
            // changed; the estimate starts over from this frame on
            self.reopen_electrical();
            self.electrical_change.declare_change();
            self.counters.changes_detected += 1;
        }
        let report = self.rls.update(&phi, y);
        estimate.prediction_error_v = report.prediction_error;
        estimate.excitation = report.excitation;
        estimate.updated = u8::from(report.outcome == Outcome::Updated);
        if report.outcome == Outcome::RejectedNonFinite {
            tracing::warn!(seq = obs.seq, "frame with a non-finite value not used");
        } else {
            self.test_and_learn(obs, ibar, &report);
            self.step_swing(obs.seq, ibar, y - self.settings.motor.ke_nominal_v_per_rpm * obs.rpm);
            self.step_thermal(ibar, periods);
        }
        true
    }

    /// The swing channel on a frame taken: y' = v̄ − R_coil(T̂)·ī −
    /// K_E,nominal·ω, and between consecutive frames Δy' = ΔR·Δī (module
    /// docs). A gap in the frames taken starts the differences over.
    fn step_swing(&mut self, seq: u64, ibar: f64, y: f64) {
        let prev = self.swing_prev.replace((seq, ibar, y));
        let Some((p_seq, p_ibar, p_y)) = prev else { return };
        if p_seq.checked_add(1) != Some(seq) {
            return;
        }
        let (di, dy) = (ibar - p_ibar, y - p_y);
        let r = self.swing.update(&Vector1::new(di), dy);
        if r.outcome == Outcome::Updated {
            // Var e = σ²(1 + φᵀPφ): the noise's σ² from e²/(1 + φᵀPφ)
            self.swing_noise.learn(r.prediction_error / (1.0 + r.information).sqrt());
        }
    }

    /// The change tests of a frame taken (`report`: its electrical update),
    /// and the load channel's update.
    fn test_and_learn(&mut self, obs: &Observation, ibar: f64, report: &UpdateReport) {
        // The electrical test looks at the innovation along the current's
        // swing about its mean, e·(ī − Ī)/σ_ī: an R change shifts e by ΔR·ī,
        // so this keeps its signature ΔR·(ī − Ī) and drops what moves all
        // of v̄ alike (the supply's wander, K_E). A bridge current at the
        // sensor's floor (it reads no negative current) is censored: no
        // evidence either way.
        let i_sd = self.load_change.innovations().variance().sqrt();
        if report.outcome == Outcome::Updated && obs.ib_a > 0.0 && i_sd > 0.0 {
            let swing = (ibar - self.load.theta()[0]) / i_sd;
            let change = &mut self.electrical_change;
            if change.observe(report.prediction_error, report.information, swing).alarm {
                self.reopen_electrical();
                self.counters.changes_detected += 1;
            }
        }
        self.load.update(&Vector1::new(1.0), ibar);
        // the excess over the healthy motor at this speed and acceleration
        let accel = self.operating.push(obs.seq, obs.rpm);
        let healthy = self.settings.motor.healthy.at(obs.rpm, accel);
        let excess = self.excess.update(&Vector1::new(1.0), ibar - healthy);
        if excess.outcome == Outcome::Updated
            && self.load_change.observe(excess.prediction_error, excess.information, 1.0).alarm
        {
            self.restart();
            self.counters.load_changes_detected += 1;
        }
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
        let coil = self.coil_hot();
        e.motor.r_ohm = coil + theta[0];
        e.motor.ke_v_per_rpm = theta[1];
        e.p_diag = [p[(0, 0)], p[(1, 1)]];
        e.counters = self.counters;
        // Cov θ̂ = σ² P for the noise variance σ² of the innovations (not
        // known until a few have been seen: NaN, "not yet" to the classifier)
        let sigma2 = known_variance(self.electrical_change.innovations());
        e.r_var = sigma2 * p[(0, 0)];
        e.ke_var = sigma2 * p[(1, 1)];
        // the supply's error scales R̂ and K̂_E alike: R̂ · K_E,nominal / K̂_E,
        // its variance to first order in both
        let ke = theta[1];
        let norm = self.settings.motor.ke_nominal_v_per_rpm / ke;
        e.r_norm_ohm = e.motor.r_ohm * norm;
        e.r_norm_var =
            norm * norm * (e.r_var + e.motor.r_ohm * e.motor.r_ohm * e.ke_var / (ke * ke));
        // at 20 °C: the coil's R₂₀ plus the excess (which does not heat);
        // none until the winding's starting temperature is known
        match (&self.thermal, self.thermal_start) {
            (Some(t), ThermalStart::Done) => {
                let r20 = t.coil_r20_ohm();
                e.r20_ohm = r20 + theta[0];
                e.r20_var = e.r_var;
                e.motor.r20_norm_ohm = r20 + (e.r_norm_ohm - coil);
                e.r20_norm_var = e.r_norm_var;
                e.motor.winding_c = t.winding_c();
                // against the healthy coil at T̂, from the swing (module docs)
                e.motor.delta_r_ohm = self.swing.theta()[0];
                e.motor.delta_r_sd =
                    (known_variance(&self.swing_noise) * self.swing.covariance()[(0, 0)]).sqrt();
            }
            _ => {
                e.r20_ohm = f64::NAN;
                e.r20_var = f64::NAN;
                e.motor.r20_norm_ohm = f64::NAN;
                e.r20_norm_var = f64::NAN;
                e.motor.winding_c = f64::NAN;
                e.motor.delta_r_ohm = f64::NAN;
                e.motor.delta_r_sd = f64::NAN;
            }
        }
        e.motor.i_mean_a = self.load.theta()[0];
        let i_noise = known_variance(self.load_change.innovations());
        e.i_mean_var = i_noise * self.load.covariance()[(0, 0)];
        e.motor.delta_i_a = self.excess.theta()[0];
        e.motor.delta_i_sd = (i_noise * self.excess.covariance()[(0, 0)]).sqrt();
        e.motor.rpm_mean = self.operating.rpm_mean();
        e.noise_sd_v = sigma2.sqrt();
        e.motor.change_level = [self.electrical_change.level(), self.load_change.level()];
        e.motor.since_change =
            self.electrical_change.since_change().min(self.load_change.since_change());
    }

    /// Starts the winding at `t_c` (°C) instead of the steady state of the
    /// first frames' current: a run known to start cold, or at a
    /// temperature measured or identified (`fdi commission` replays a cold
    /// start). No effect without the thermal model.
    pub fn start_winding_at(&mut self, t_c: f64) {
        if let Some(t) = self.thermal.as_mut() {
            t.set(t_c);
            self.thermal_start = ThermalStart::Done;
        }
    }

    /// Counts a period whose frame did not arrive by its deadline.
    pub fn count_deadline_miss(&mut self) {
        self.counters.deadline_misses += 1;
    }

    /// Sets P back to P0 (on command).
    pub fn reset_covariance(&mut self) {
        self.rls.reset_covariance();
        self.load.reset_covariance();
        self.excess.reset_covariance();
        self.swing.reset_covariance();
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
            // during the start too: θ₁ was fitted against this T̂
            winding_c: self.thermal.as_ref().map(ThermalModel::winding_c),
        }
    }

    /// Resumes θ̂, P, the excitation window and the winding temperature from `cp`. Counters start from
    /// zero, and the first frame after it opens a new sequence (no gap is
    /// counted across a restart).
    pub fn resume(&mut self, cp: &Checkpoint<2>) -> Result<(), RlsStateError> {
        self.rls.restore(&cp.state)?;
        // the winding as it was; without it, the start takes the steady
        // state of the first frames' current as on a fresh start
        if let (Some(t), Some(c)) = (self.thermal.as_mut(), cp.winding_c) {
            t.set(c);
            self.thermal_start = ThermalStart::Done;
        }
        self.generation += 1;
        Ok(())
    }
}

/// Innovations seen before their variance counts as known.
const MIN_INNOVATIONS: f64 = 10.0;

/// The innovations' variance σ², or NaN while fewer than [`MIN_INNOVATIONS`] are in it.
fn known_variance(i: &crate::change::Innovations) -> f64 {
    if i.samples() >= MIN_INNOVATIONS { i.variance() } else { f64::NAN }
}

#[cfg(test)]
mod tests {
    use super::*;

    /// The paper's recursion alone: synthetic frames have no heating.
    fn sut() -> MotorEstimator {
        let model = ModelSettings { gate: GateSettings::OFF, ..ModelSettings::default() };
        MotorEstimator::new(Settings { model, motor: no_heating(), ..Settings::default() }).unwrap()
    }

    fn no_heating() -> MotorSettings {
        MotorSettings { thermal_model: false, ..MotorSettings::default() }
    }

    /// Frames of a motor of R₂₀ 2.0 Ω (+`added` Ω in series) and K_E 0.04
    /// V/rpm at `rpm` and about 0.5 A at every speed (a fan's current
    /// barely changes between its operating points), whose speed reading is
    /// off by `bias` rpm there (a quantised reading's mean at one operating
    /// point); the duty switching by ±0.005 as a PRBS does, 1 mA of noise on
    /// the bridge current, the supply wandering by ±0.3 %.
    fn biased_frame(
        rng: &mut rand_chacha::ChaCha8Rng,
        k: u64,
        rpm: f64,
        bias: f64,
        added: f64,
    ) -> Observation {
        use rand_distr::{Distribution, Normal};
        let base = (0.04 * rpm + 2.0 * 0.5) / 24.0;
        let pwm = base + if (k * 7919) % 13 < 6 { -0.005 } else { 0.005 };
        // the supply wanders by ±0.3 % over two minutes
        let supply = 24.0 * (1.0 + 0.003 * (std::f64::consts::TAU * k as f64 / 6_000.0).sin());
        let ibar = (pwm * supply - 0.04 * rpm) / (2.0 + added);
        let ib = ibar * pwm + Normal::new(0.0, 0.001).unwrap().sample(rng);
        Observation { seq: k, ib_a: ib, pwm, rpm: rpm + bias }
    }

    #[test]
    fn the_swing_sizes_a_resistance_step_that_a_speed_bias_moves_the_electrical_estimate_off() {
        use rand::SeedableRng;
        let thermal = ThermalSettings {
            coil_r20_ohm: 2.0,
            resistance_k_per_w: 1e-9,
            ambient_c: 20.0,
            ..ThermalSettings::default()
        };
        let motor =
            MotorSettings { thermal, ke_nominal_v_per_rpm: 0.04, ..MotorSettings::default() };
        let model = ModelSettings { gate: GateSettings::OFF, ..ModelSettings::default() };
        let mut sut =
            MotorEstimator::new(Settings { model, motor, ..Settings::default() }).unwrap();
        sut.start_winding_at(20.0);
        let mut rng = rand_chacha::ChaCha8Rng::seed_from_u64(9);
        let mut k = 0;
        let mut run = |sut: &mut MotorEstimator, frames: u64, rpm: f64, bias: f64, added: f64| {
            let mut e = Estimate::default();
            for _ in 0..frames {
                e = sut.step(biased_frame(&mut rng, k, rpm, bias, added));
                k += 1;
            }
            e
        };
        // 100 s at 300 rpm read 3 rpm high, then 100 s at 200 rpm read 3 rpm low
        run(&mut sut, 5_000, 300.0, 3.0, 0.0);
        let e = run(&mut sut, 5_000, 200.0, -3.0, 0.0);
        let electrical = e.motor.r_ohm - 2.0;
        assert!(electrical.abs() > 0.04, "the speed bias moves R̂ by {electrical:+.4} Ω");
        assert!(e.motor.delta_r_ohm.abs() < 0.01, "healthy ΔR̂ {:+.4} Ω", e.motor.delta_r_ohm);
        // +0.2 Ω in series: ΔR̂ within 5 % of it, and its sd says how sure
        let e = run(&mut sut, 3_000, 200.0, -3.0, 0.2);
        assert!(sut.counters().changes_detected >= 1, "the step is a change");
        let (dr, sd) = (e.motor.delta_r_ohm, e.motor.delta_r_sd);
        assert!((dr - 0.2).abs() < 0.01, "ΔR̂ {dr:+.4} Ω for +0.2 Ω");
        assert!(sd > 0.0 && sd < 0.01 && (dr - 0.2).abs() < 4.0 * sd + 0.002, "ΔR̂ sd {sd}");
    }

    #[test]
    fn reopening_adds_to_the_diagonal_and_keeps_the_estimate() {
        let mut sut =
            MotorEstimator::new(Settings { motor: no_heating(), ..Settings::default() }).unwrap();
        for k in 0..2_000 {
            sut.step(obs(k, if k % 3 == 0 { 0.48 } else { 0.52 }, 0.8 + 0.01 * (k % 7) as f64));
        }
        let (theta, p) = (*sut.rls.theta(), *sut.rls.covariance());
        sut.restart();
        let q = sut.rls.covariance();
        assert_eq!(*sut.rls.theta(), theta);
        assert_eq!(q[(0, 0)], p[(0, 0)] + sut.rls.p0_diag()[0]);
        assert_eq!(q[(0, 1)], p[(0, 1)], "the cross term stays");
        assert!(q[(1, 1)] > p[(1, 1)] && q[(1, 1)] <= p[(1, 1)] + sut.rls.p0_diag()[1]);
    }

    /// With the gate: frames of R = 2.2 Ω, K_E = 0.04 V/rpm and 0.1 V of
    /// noise on v̄, the duty switching by 0.04 as a PRBS does.
    fn gated_run(frames: u64) -> (MotorEstimator, impl FnMut(u64, f64) -> Observation) {
        use rand::SeedableRng;
        use rand_distr::{Distribution, Normal};
        let mut sut =
            MotorEstimator::new(Settings { motor: no_heating(), ..Settings::default() }).unwrap();
        let mut rng = rand_chacha::ChaCha8Rng::seed_from_u64(5);
        let noise = Normal::new(0.0, 0.1).unwrap();
        let mut frame = move |k: u64, r: f64| {
            let pwm = if (k * 7919) % 13 < 6 { 0.48 } else { 0.52 };
            let ibar = 0.8 + 0.4 * (pwm - 0.5) * 10.0 + 0.02 * (k % 5) as f64;
            let v = pwm * 24.0 + noise.sample(&mut rng);
            Observation { seq: k, ib_a: ibar * pwm, pwm, rpm: (v - r * ibar) / 0.04 }
        };
        for k in 0..frames {
            sut.step(frame(k, 2.2));
        }
        (sut, frame)
    }

    #[test]
    fn one_corrupted_frame_is_held_out_and_counted_with_its_reason() {
        let (mut sut, mut frame) = gated_run(5000);
        let theta = *sut.rls().theta();
        // bit 5 of the speed byte (+128 rpm): implausible
        let mut f = frame(5000, 2.2);
        f.rpm += 128.0;
        let e = sut.step(f);
        assert_eq!((e.gate, e.updated), (gate::IMPLAUSIBLE, 0));
        assert_eq!(*sut.rls().theta(), theta, "the estimate did not move");
        // bit 3 of the speed byte (+32 rpm, 1.3 V): plausible, but 13 σ off
        let mut f = frame(5001, 2.2);
        f.rpm += 32.0;
        let e = sut.step(f);
        assert_eq!((e.gate, e.updated), (gate::INNOVATION, 0));
        assert_eq!(*sut.rls().theta(), theta);
        let e = sut.step(frame(5002, 2.2));
        assert_eq!((e.gate, e.updated), (gate::NONE, 1));
        let c = sut.counters();
        assert_eq!((c.gated_implausible, c.gated_innovation, c.changes_detected), (1, 1, 0));
    }

    #[test]
    fn a_lasting_step_beyond_the_gate_is_a_change_not_outliers() {
        let (mut sut, mut frame) = gated_run(5000);
        // R + 2 Ω: 1.6 V, far beyond the gate, on every frame from now on
        let gates: Vec<u8> = (5000..5003).map(|k| sut.step(frame(k, 4.2)).gate).collect();
        assert_eq!(gates, [gate::INNOVATION, gate::INNOVATION, gate::NONE]);
        assert_eq!(sut.counters().changes_detected, 1, "declared at the third");
        for k in 5003..5300 {
            let e = sut.step(frame(k, 4.2));
            assert_eq!(e.gate, gate::NONE, "frame {k} after the change");
        }
        let r = sut.rls().theta()[0];
        assert!((r - 4.2).abs() < 0.1, "re-converged to {r}");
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
        assert!(
            (e.motor.r_ohm - 2.2).abs() < 1e-6 && (e.motor.ke_v_per_rpm - 0.04).abs() < 1e-8,
            "{e:?}"
        );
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
        let motor = MotorSettings { v_supply: 0.0, ..Default::default() };
        let e = MotorEstimator::new(Settings { motor, ..Settings::default() }).unwrap_err();
        assert!(e.to_string().starts_with("[motor] v_supply = 0 V"), "{e}");
        let model = ModelSettings { pwm_min: 1.0, ..Default::default() };
        let e = MotorEstimator::new(Settings { model, ..Settings::default() }).unwrap_err();
        assert!(e.to_string().starts_with("[estimator] pwm_min = 1"), "{e}");
        let model = ModelSettings { load_change_threshold: -1.0, ..Default::default() };
        let e = MotorEstimator::new(Settings { model, ..Settings::default() }).unwrap_err();
        assert!(e.to_string().starts_with("[estimator] load_change_threshold = -1"), "{e}");
        // the thermal constants matter only with the thermal model
        let thermal = ThermalSettings { tau_s: 0.0, ..Default::default() };
        let motor = MotorSettings { thermal, ..no_heating() };
        MotorEstimator::new(Settings { motor, ..Settings::default() }).unwrap();
        let motor = MotorSettings { thermal, ..Default::default() };
        assert!(MotorEstimator::new(Settings { motor, ..Settings::default() }).is_err());
    }
}
