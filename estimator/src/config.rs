//! The estimator's tables of the one config file (`runtime::ConfigFile`):
//! `[estimator]` ([`EstimatorConfig`], with `[estimator.realtime]`) and
//! `[motor]` ([`MotorConfig`]); and `[scaling]`, whose factors a checkpoint
//! records (a checkpoint made under other scaling is not resumed).
//!
//! ```toml
//! [motor]
//! v_supply = 24.0              # V
//! thermal_model = true         # take the coil's heating out of R̂ by the winding's thermal model
//! coil_r20_ohm = 2.0793        # the healthy coil's R at 20 °C (Ω), 2/3 (R1+R2+R3)
//! thermal_resistance_k_per_w = 6.0
//! thermal_tau_s = 150.0
//! ambient_c = 25.0
//! ke_nominal_v_per_rpm = 0.0295   # the motor's K_E: R̂ is normalised to it against the supply's error
//!
//! [estimator]
//! forgetting_factor = 0.9999   # λ
//! p0_diag = [100.0, 0.01]      # P0 = diag(Ω², (V/rpm)²)
//! theta0 = [0.0, 0.0]          # θ0 = [R Ω, K_E V/rpm]
//! min_excitation = 1e-6        # 0 turns the excitation guard off
//! excitation_window = 500.0    # frames
//! min_information = 1e-9       # floor on φᵀPφ; 0 turns it off
//! # max_trace = 1000.0         # default 10 × trace(P0)
//! pwm_min = 0.05
//! period_ms = 20
//! deadline_tolerance_ms = 10   # a frame later than period + this is a miss
//! # checkpoint = "estimator.ckpt"   # relative to the state directory; default: estimator.ckpt there
//! checkpoint_interval_ms = 5000
//! change_threshold = 18.0      # CUSUM h on the electrical innovations (σ); 0: off
//! change_drift = 0.5           # CUSUM k (σ)
//! change_baseline_frames = 250 # the innovations' baseline time constant
//! change_holdoff_frames = 50   # no test while the estimate re-converges
//! load_change_threshold = 18.0 # CUSUM h on the motor current (σ); 0: off
//! load_memory_frames = 500.0   # memory of the mean current Ī
//! gate_innovation = 6.0        # hold out a frame whose innovation |z| exceeds this (σ); 0: off
//! gate_rpm_step = 40.0         # … whose speed moved more than this per frame (rpm); 0: off
//! gate_pwm_step = 0.2          # … whose duty moved more than this per frame; 0: off
//! gate_ib_step = 1.5           # … whose bridge current moved more than this per frame (A); 0: off
//! gate_run_frames = 3          # this many gated frames in a row are a change, not outliers
//!
//! [estimator.realtime]
//! # cpu = 1
//! # fifo_priority = 50
//! # mlockall = true
//! ```

use std::path::PathBuf;
use std::time::Duration;

use nalgebra::Vector2;
use runtime::{ConfigError, ConfigFile, Realtime};
use serde::{Deserialize, Serialize};

use crate::change::DetectorSettings;
use crate::gate::GateSettings;
use crate::model::{ModelSettings, SettingsError};
use crate::rls::RlsSettings;
use crate::thermal::ThermalSettings;

/// `[motor]`: facts of the motor not on the wire.
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
#[serde(default, deny_unknown_fields)]
pub struct MotorConfig {
    /// Supply voltage V_supply (V). By default, 24.
    pub v_supply: f64,
    /// Refer R̂ to 20 °C through the winding's thermal model. By default, true.
    pub thermal_model: bool,
    /// The healthy coil's equivalent R at 20 °C (Ω). By default, 2.0793.
    pub coil_r20_ohm: f64,
    /// Thermal resistance winding → ambient (K/W). By default, 6.0.
    pub thermal_resistance_k_per_w: f64,
    /// Thermal time constant (s). By default, 150.
    pub thermal_tau_s: f64,
    /// Ambient temperature (°C). By default, 25.
    pub ambient_c: f64,
    /// The motor's K_E (V/rpm), which R̂ is normalised to. By default, 0.0295.
    pub ke_nominal_v_per_rpm: f64,
}

impl Default for MotorConfig {
    fn default() -> Self {
        let t = ThermalSettings::default();
        Self {
            v_supply: ModelSettings::default().v_supply,
            thermal_model: true,
            coil_r20_ohm: t.coil_r20_ohm,
            thermal_resistance_k_per_w: t.resistance_k_per_w,
            thermal_tau_s: t.tau_s,
            ambient_c: t.ambient_c,
            ke_nominal_v_per_rpm: ModelSettings::default().ke_nominal_v_per_rpm,
        }
    }
}

/// `[estimator]`: RLS settings, period, checkpoint, real-time wishes.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(default, deny_unknown_fields)]
pub struct EstimatorConfig {
    /// Forgetting factor λ. By default, 0.9999.
    pub forgetting_factor: f64,
    /// Diagonal of P0. By default, [100, 0.01].
    pub p0_diag: [f64; 2],
    /// θ0 = [R Ω, K_E V/rpm]. By default, [0, 0].
    pub theta0: [f64; 2],
    /// Excitation below which updates are withheld. By default, 1e-6.
    pub min_excitation: f64,
    /// Excitation window (frames). By default, 500.
    pub excitation_window: f64,
    /// Floor on φᵀPφ. By default, 1e-9.
    pub min_information: f64,
    /// Bound on trace(P). By default, 10 × trace(P0).
    pub max_trace: Option<f64>,
    /// Minimum duty for a frame to be used. By default, 0.05.
    pub pwm_min: f64,
    /// Frame period (ms). By default, 20.
    pub period_ms: u64,
    /// How late a frame may be before its period counts as a miss (ms). By
    /// default, 10.
    pub deadline_tolerance_ms: u64,
    /// Checkpoint file. By default, `estimator.ckpt` in the instance's
    /// state directory.
    pub checkpoint: Option<PathBuf>,
    /// Checkpoint interval (ms). By default, 5000.
    pub checkpoint_interval_ms: u64,
    /// CUSUM threshold h on the electrical innovations (σ); 0 turns
    /// detection off. By default, 18.
    pub change_threshold: f64,
    /// CUSUM drift k (σ), both channels. By default, 0.5.
    pub change_drift: f64,
    /// Time constant of the innovations' baseline (frames). By default, 250.
    pub change_baseline_frames: f64,
    /// Frames without a test after a change. By default, 50.
    pub change_holdoff_frames: u32,
    /// CUSUM threshold h on the motor current (σ); 0 turns it off. By default, 18.
    pub load_change_threshold: f64,
    /// Memory of the mean current Ī (frames). By default, 500.
    pub load_memory_frames: f64,
    /// The innovation gate (σ); 0 turns it off. By default, 6.
    pub gate_innovation: f64,
    /// Largest speed step per frame (rpm); 0 turns it off. By default, 40.
    pub gate_rpm_step: f64,
    /// Largest duty step per frame; 0 turns it off. By default, 0.2.
    pub gate_pwm_step: f64,
    /// Largest bridge-current step per frame (A); 0 turns it off. By default, 1.5.
    pub gate_ib_step: f64,
    /// Gated frames in a row that make a change. By default, 3.
    pub gate_run_frames: u32,
    /// `[estimator.realtime]`. By default, nothing asked.
    pub realtime: Realtime,
}

impl Default for EstimatorConfig {
    fn default() -> Self {
        let rls = RlsSettings::<2>::default();
        Self {
            forgetting_factor: rls.forgetting_factor,
            p0_diag: rls.p0_diag.into(),
            theta0: rls.theta0.into(),
            min_excitation: rls.min_excitation,
            excitation_window: rls.excitation_window,
            min_information: rls.min_information,
            max_trace: rls.max_trace,
            pwm_min: ModelSettings::default().pwm_min,
            period_ms: u64::from(shared::protocol::DEFAULT_PERIOD_MS),
            deadline_tolerance_ms: 10,
            checkpoint: None,
            checkpoint_interval_ms: 5000,
            change_threshold: DetectorSettings::default().threshold,
            change_drift: DetectorSettings::default().drift,
            change_baseline_frames: DetectorSettings::default().baseline_frames,
            change_holdoff_frames: DetectorSettings::default().holdoff_frames,
            load_change_threshold: DetectorSettings::default().threshold,
            load_memory_frames: ModelSettings::default().load_memory_frames,
            gate_innovation: GateSettings::default().innovation,
            gate_rpm_step: GateSettings::default().rpm_step,
            gate_pwm_step: GateSettings::default().pwm_step,
            gate_ib_step: GateSettings::default().ib_step,
            gate_run_frames: GateSettings::default().run_frames,
            realtime: Realtime::default(),
        }
    }
}

/// Both tables, as read from a config file.
#[derive(Debug, Clone, Default, PartialEq)]
pub struct Config {
    /// `[estimator]`.
    pub estimator: EstimatorConfig,
    /// `[motor]`.
    pub motor: MotorConfig,
    /// `[scaling]` (acquisition's): only to tell whether a checkpoint fits.
    pub scaling: shared::Scaling,
}

impl Config {
    /// Takes `[estimator]` and `[motor]` out of `file` (defaults where absent).
    pub fn from_file(file: &ConfigFile) -> Result<Self, ConfigError> {
        Ok(Self {
            estimator: file.table("estimator")?,
            motor: file.table("motor")?,
            scaling: file.table("scaling")?,
        })
    }

    /// The RLS settings.
    pub fn rls(&self) -> RlsSettings<2> {
        let e = &self.estimator;
        RlsSettings {
            forgetting_factor: e.forgetting_factor,
            p0_diag: Vector2::from(e.p0_diag),
            theta0: Vector2::from(e.theta0),
            min_excitation: e.min_excitation,
            excitation_window: e.excitation_window,
            min_information: e.min_information,
            max_trace: e.max_trace,
        }
    }

    /// The process-model settings.
    pub fn model(&self) -> ModelSettings {
        let (e, m) = (&self.estimator, &self.motor);
        let change = DetectorSettings {
            drift: e.change_drift,
            threshold: e.change_threshold,
            baseline_frames: e.change_baseline_frames,
            holdoff_frames: e.change_holdoff_frames,
            ..DetectorSettings::default()
        };
        ModelSettings {
            v_supply: m.v_supply,
            pwm_min: e.pwm_min,
            period_s: e.period_ms as f64 / 1000.0,
            thermal: m.thermal_model.then_some(ThermalSettings {
                coil_r20_ohm: m.coil_r20_ohm,
                resistance_k_per_w: m.thermal_resistance_k_per_w,
                tau_s: m.thermal_tau_s,
                ambient_c: m.ambient_c,
            }),
            change,
            load_change: DetectorSettings { threshold: e.load_change_threshold, ..change },
            load_memory_frames: e.load_memory_frames,
            gate: GateSettings {
                innovation: e.gate_innovation,
                rpm_step: e.gate_rpm_step,
                pwm_step: e.gate_pwm_step,
                ib_step: e.gate_ib_step,
                run_frames: e.gate_run_frames,
            },
            ke_nominal_v_per_rpm: m.ke_nominal_v_per_rpm,
        }
    }

    /// Period, deadline tolerance and checkpoint interval.
    pub fn timing(&self) -> Result<Timing, SettingsError> {
        let e = &self.estimator;
        for (name, ms) in
            [("period_ms", e.period_ms), ("checkpoint_interval_ms", e.checkpoint_interval_ms)]
        {
            if ms == 0 {
                return Err(SettingsError::Duration(name));
            }
        }
        Ok(Timing {
            period: Duration::from_millis(e.period_ms),
            deadline_tolerance: Duration::from_millis(e.deadline_tolerance_ms),
            checkpoint_interval: Duration::from_millis(e.checkpoint_interval_ms),
        })
    }

    /// Checks every value.
    pub fn validate(&self) -> Result<(), SettingsError> {
        self.rls().validate()?;
        self.model().validate()?;
        self.timing()?;
        self.estimator
            .realtime
            .validate("estimator.realtime")
            .map_err(|e| SettingsError::Realtime(e.to_string()))?;
        Ok(())
    }
}

/// The estimator process's times.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub struct Timing {
    /// Frame period.
    pub period: Duration,
    /// Lateness allowed before a period counts as a miss.
    pub deadline_tolerance: Duration,
    /// Checkpoint interval.
    pub checkpoint_interval: Duration,
}

#[cfg(test)]
mod tests {
    use super::*;
    use std::path::Path;

    #[test]
    fn empty_file_gives_the_documented_defaults() {
        let sut = Config::from_file(&ConfigFile::empty()).unwrap();
        assert_eq!(sut.rls(), RlsSettings::default());
        assert_eq!(sut.model(), ModelSettings::default());
        assert_eq!(sut.timing().unwrap().period, Duration::from_millis(20));
        assert!(sut.estimator.checkpoint.is_none());
    }

    #[test]
    fn reads_both_tables_and_realtime() {
        let text = "[motor]\nv_supply = 12.0\n[estimator]\nforgetting_factor = 0.999\n\
                    checkpoint = \"/tmp/x.ckpt\"\n[estimator.realtime]\ncpu = 1\n";
        let file = ConfigFile::parse(Path::new("x.toml"), text).unwrap();
        let sut = Config::from_file(&file).unwrap();
        assert_eq!(sut.model().v_supply, 12.0);
        assert_eq!(sut.rls().forgetting_factor, 0.999);
        assert_eq!(sut.estimator.realtime.cpu, Some(1));
        assert_eq!(sut.estimator.checkpoint.as_deref(), Some(Path::new("/tmp/x.ckpt")));
        sut.validate().unwrap();
    }

    #[test]
    fn unknown_key_is_an_error_naming_it() {
        let file = ConfigFile::parse(Path::new("x.toml"), "[estimator]\nlambda = 0.9\n").unwrap();
        let e = Config::from_file(&file).unwrap_err().to_string();
        assert!(e.contains("lambda"), "{e}");
    }

    #[test]
    fn validate_names_the_bad_key() {
        let file = ConfigFile::parse(Path::new("x.toml"), "[estimator]\nforgetting_factor = 1.5\n")
            .unwrap();
        let e = Config::from_file(&file).unwrap().validate().unwrap_err().to_string();
        assert!(e.contains("[estimator]") && e.contains("forgetting factor"), "{e}");
        let file = ConfigFile::parse(Path::new("x.toml"), "[motor]\nv_supply = -1.0\n").unwrap();
        let e = Config::from_file(&file).unwrap().validate().unwrap_err().to_string();
        assert!(e.contains("v_supply"), "{e}");
    }
}
