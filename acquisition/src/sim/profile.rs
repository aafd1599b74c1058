//! Motor profiles of board-sim (SPEC §5): `paper`, calibrated to the paper's
//! Table 4, `ideal`, the textbook constants of Table 3, and any motor a
//! motor file describes ([`super::motor_file`]).

use shared::Scaling;
use shared::paper::RELATIVE_SIGNATURES;

use super::motor::{MotorParams, ThermalParams};

/// rpm per rad/s.
const RPM_PER_RAD_S: f64 = 60.0 / std::f64::consts::TAU;

/// Number of fault classes (paper Table 2).
pub use shared::paper::N_CLASSES;

/// What a fault class does to the motor.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct FaultEffect {
    /// Resistance added in series with the equivalent winding (Ω).
    pub added_r_ohm: f64,
    /// Load torque on the shaft (N·m).
    pub load_nm: f64,
}

/// PRBS excitation of the PWM duty (paper §5) on top of the drive's slow
/// speed loop: the drive holds a speed set-point, as a servo drive does
/// (which is why a fault hides behind feedback), by moving the duty around
/// which the PRBS switches.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Excitation {
    /// Duty around which the PRBS switches at start-up (the speed loop moves it).
    pub base_duty: f64,
    /// Speed set-point of the drive's loop (rpm); `None`: open loop at `base_duty`.
    pub speed_setpoint_rpm: Option<f64>,
    /// Time constant of the speed loop (integral action) (s).
    pub speed_loop_tau_s: f64,
    /// Duty step either side of the base.
    pub amplitude: f64,
    /// Frames per PRBS bit.
    pub bit_frames: u32,
}

/// Slow wander that no frame shows: it is what spreads the steady-state
/// estimates as in Table 4 (white noise averages out over the RLS memory).
///
/// The supply sags and recovers with a plant cycle (another load on the
/// same 24 V rail) and wanders at random besides; the estimator, which
/// assumes the nominal supply, sees θ̂ scaled by V_nominal / V_true. A
/// cycle's share of the spread averages out over whole cycles, while a
/// random wander's mean over a window is as uncertain as its spread (the RLS
/// memory of 200 s is most of any window), so most of the spread is the cycle.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Wander {
    /// Relative amplitude of the supply's plant cycle.
    pub supply_cycle_amp: f64,
    /// Period of the plant cycle (s).
    pub supply_cycle_s: f64,
    /// Relative standard deviation of the bridge supply voltage.
    pub supply_rel_sigma: f64,
    /// Correlation time of the supply wander (s).
    pub supply_tau_s: f64,
    /// Standard deviation of the ambient temperature (K).
    pub ambient_sigma_k: f64,
    /// Correlation time of the ambient wander (s).
    pub ambient_tau_s: f64,
}

/// White measurement noise before quantisation.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Noise {
    /// Bridge-current noise (A).
    pub ib_sigma_a: f64,
    /// Phase-current noise (A).
    pub phase_sigma_a: f64,
    /// Speed noise (rpm).
    pub rpm_sigma: f64,
}

/// Everything board-sim needs to know about the motor and its rig.
#[derive(Debug, Clone, PartialEq)]
pub struct Profile {
    /// `paper`, `ideal`, or the motor file's name.
    pub name: String,
    /// Electrical and mechanical constants.
    pub motor: MotorParams,
    /// Winding thermal model.
    pub thermal: ThermalParams,
    /// Nominal bridge supply voltage (V) (the estimator's configured V_supply).
    pub supply_v: f64,
    /// PWM excitation.
    pub excitation: Excitation,
    /// Slow wander.
    pub wander: Wander,
    /// Measurement noise.
    pub noise: Noise,
    /// Effect of each fault class 0–4 (paper Table 2).
    pub faults: [FaultEffect; N_CLASSES],
    /// Integration sub-steps per frame period.
    pub substeps: u32,
    /// The board's sensor scaling: how it encodes the frames (SPEC §2).
    pub scaling: Scaling,
}

impl Profile {
    /// The profile named `name`: `paper` or `ideal`.
    pub fn by_name(name: &str) -> Option<Self> {
        match name {
            "paper" => Some(Self::paper()),
            "ideal" => Some(Self::ideal()),
            _ => None,
        }
    }

    /// Calibrated so that the RLS estimates of R per class land on Table 4's
    /// means with a spread between a tenth of Table 4's variance and Table
    /// 4's own (SPEC §5). The fault effects are what the paper measured, not
    /// what the nameplate predicts: its +2 Ω on one phase moved R̂ by only
    /// 0.14 Ω, and its loads raised R̂ by heating the winding. The constants
    /// here come from `cargo run --release -p acquisition --example calibrate`.
    pub fn paper() -> Self {
        Self {
            name: "paper".into(),
            motor: MotorParams {
                r20_ohm: 2.0793,
                ke_v_per_rpm: 0.0295,
                l_h: 6e-3,
                kt_nm_per_a: 0.175,
                j_kgm2: 3.4e-3,
                coulomb_nm: 0.10,
                viscous_nm_s: 2e-4,
                pole_pairs: 4,
            },
            thermal: ThermalParams { r_th_k_per_w: 6.0, tau_s: 150.0, ambient_c: 25.0 },
            supply_v: 24.0,
            excitation: Excitation {
                base_duty: 0.5,
                speed_setpoint_rpm: Some(360.0),
                speed_loop_tau_s: 5.0,
                amplitude: 0.05,
                bit_frames: 1,
            },
            wander: Wander {
                supply_cycle_amp: 0.025,
                supply_cycle_s: 400.0,
                supply_rel_sigma: 0.004,
                supply_tau_s: 60.0,
                ambient_sigma_k: 1.0,
                ambient_tau_s: 300.0,
            },
            noise: Noise { ib_sigma_a: 0.006, phase_sigma_a: 0.02, rpm_sigma: 1.0 },
            faults: [
                FaultEffect { added_r_ohm: 0.0, load_nm: 0.0 },
                FaultEffect { added_r_ohm: 0.165, load_nm: 0.0 },
                FaultEffect { added_r_ohm: 0.316, load_nm: 0.0 },
                FaultEffect { added_r_ohm: 0.0, load_nm: 0.2318 },
                FaultEffect { added_r_ohm: 0.0, load_nm: 0.3405 },
            ],
            substeps: 40,
            scaling: Scaling::default(),
        }
    }

    /// The textbook motor of paper Table 3 (R = 2.14 Ω at 20 °C, K_E = 0.04
    /// V/rpm, L = 6 mH, K_T = 0.175 N·m/A) with faults as physics gives them:
    /// +2 Ω on one phase adds 2/3 · 2 Ω to R = 2/3 (R₁+R₂+R₃) (paper eq. 23),
    /// a mass m on a 10 mm pulley adds m·g·0.01 m of torque. No wander.
    pub fn ideal() -> Self {
        let g = 9.80665;
        let pulley_m = 0.01;
        // The rig (inertia, friction, drive, sensors) is the paper profile's.
        let rig = Self::paper();
        Self {
            name: "ideal".into(),
            motor: MotorParams { r20_ohm: 2.14, ke_v_per_rpm: 0.04, ..rig.motor },
            thermal: ThermalParams { ambient_c: 20.0, ..rig.thermal },
            wander: Wander {
                supply_cycle_amp: 0.0,
                supply_rel_sigma: 0.0,
                ambient_sigma_k: 0.0,
                ..rig.wander
            },
            faults: [
                FaultEffect { added_r_ohm: 0.0, load_nm: 0.0 },
                FaultEffect { added_r_ohm: 2.0 * 2.0 / 3.0, load_nm: 0.0 },
                FaultEffect { added_r_ohm: 4.0 * 2.0 / 3.0, load_nm: 0.0 },
                FaultEffect { added_r_ohm: 0.0, load_nm: 1.0 * g * pulley_m },
                FaultEffect { added_r_ohm: 0.0, load_nm: 2.0 * g * pulley_m },
            ],
            ..rig
        }
    }

    /// The drive's nominal speed (rpm): its speed set-point, or in open loop
    /// the DC model's unloaded speed at the base duty with R₂₀, from
    /// d·V = R ī + K_E n and K_T ī = T_c + B ω (ω = n / 9.549). What a
    /// scenario's `rpm_fraction` is a fraction of.
    pub fn nominal_rpm(&self) -> f64 {
        if let Some(set) = self.excitation.speed_setpoint_rpm {
            return set;
        }
        let m = &self.motor;
        let v = self.excitation.base_duty * self.supply_v;
        let rpm = (v - m.r20_ohm * m.coulomb_nm / m.kt_nm_per_a)
            / (m.ke_v_per_rpm + m.r20_ohm * m.viscous_nm_s / (RPM_PER_RAD_S * m.kt_nm_per_a));
        rpm.max(0.0)
    }

    /// The paper's classes scaled to this motor ([`RELATIVE_SIGNATURES`]),
    /// what a motor file without `[[fault]]` tables gets: class c adds
    /// ΔR = rel_r(c) · R₂₀ in series and a load torque
    /// T_L = rel_i(c) · (T_c + B ω_nom), i.e. rel_i(c) · K_T · ī_healthy
    /// at the nominal speed ([`Self::nominal_rpm`]), so that the load draws
    /// rel_i(c) times the healthy current there more.
    pub fn scaled_faults(&self) -> [FaultEffect; N_CLASSES] {
        let m = &self.motor;
        let omega = self.nominal_rpm() / RPM_PER_RAD_S;
        let healthy_torque = m.coulomb_nm + m.viscous_nm_s * omega;
        RELATIVE_SIGNATURES.map(|(rel_r, rel_i)| FaultEffect {
            added_r_ohm: rel_r * m.r20_ohm,
            load_nm: rel_i * healthy_torque,
        })
    }
}
