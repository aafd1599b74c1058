//! Conversion between the frame's raw codes and physical units (SPEC §2).
//!
//! [`Scaling::default`] is the protocol's own scale factors; a board with
//! other ones is described in the configuration file (`[scaling]` table).

use serde::{Deserialize, Serialize};

use crate::protocol::{CODE_MAX, RawFrame};

/// Raw frame codes to physical units: the scale factors of one board, by
/// default the protocol's own. Read by acquisition; the estimator's
/// checkpoint records them (a checkpoint made under other scaling is not
/// resumed).
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize, schemars::JsonSchema)]
#[serde(default, deny_unknown_fields)]
pub struct Scaling {
    /// ADC code, phase-current code that means 0 A.
    pub phase_zero_code: f64,
    /// A per code, phase current.
    pub phase_amps_per_code: f64,
    /// A per code, bridge current i_b (code 0 = 0 A).
    pub bridge_amps_per_code: f64,
    /// PWM byte that means duty 1.
    pub pwm_full_scale: f64,
    /// rpm per speed count.
    pub rpm_per_count: f64,
}

impl Default for Scaling {
    fn default() -> Self {
        Self {
            phase_zero_code: 512.0,
            phase_amps_per_code: 0.02,
            bridge_amps_per_code: 0.01,
            pwm_full_scale: 255.0,
            rpm_per_count: 4.0,
        }
    }
}

/// One frame in physical units.
#[derive(Debug, Clone, Copy, PartialEq, Default)]
pub struct Sample {
    /// Phase 1 current (A).
    pub ph1_a: f64,
    /// Phase 2 current (A).
    pub ph2_a: f64,
    /// Bridge current i_b (A).
    pub ib_a: f64,
    /// PWM duty, 0–1.
    pub pwm: f64,
    /// Rotor speed (rpm).
    pub rpm: f64,
}

/// A scale factor that cannot describe a board.
#[derive(Debug, Clone, PartialEq, thiserror::Error)]
#[error(
    "scaling.{field} = {value} is not a finite positive number; fix the [scaling] table of the config file"
)]
pub struct ScalingError {
    /// The offending field.
    pub field: &'static str,
    /// Its value.
    pub value: f64,
}

impl Scaling {
    /// Checks that every factor is finite and positive (the zero code finite).
    pub fn validate(&self) -> Result<(), ScalingError> {
        let positive = [
            ("phase_amps_per_code", self.phase_amps_per_code),
            ("bridge_amps_per_code", self.bridge_amps_per_code),
            ("pwm_full_scale", self.pwm_full_scale),
            ("rpm_per_count", self.rpm_per_count),
        ];
        for (field, value) in positive {
            if !(value.is_finite() && value > 0.0) {
                return Err(ScalingError { field, value });
            }
        }
        if !self.phase_zero_code.is_finite() {
            return Err(ScalingError { field: "phase_zero_code", value: self.phase_zero_code });
        }
        Ok(())
    }

    /// amps = (code − 512) × 0.02, i_b = code × 0.01, duty = byte / 255, rpm = byte × 4.
    pub fn to_physical(&self, raw: &RawFrame) -> Sample {
        Sample {
            ph1_a: (f64::from(raw.ph1) - self.phase_zero_code) * self.phase_amps_per_code,
            ph2_a: (f64::from(raw.ph2) - self.phase_zero_code) * self.phase_amps_per_code,
            ib_a: f64::from(raw.ib) * self.bridge_amps_per_code,
            pwm: f64::from(raw.pwm) / self.pwm_full_scale,
            rpm: f64::from(raw.rpm) * self.rpm_per_count,
        }
    }

    /// The ADC code a board would send for a phase current: rounded, clipped to 0–1023.
    pub fn phase_code(&self, amps: f64) -> u16 {
        clip_code(amps / self.phase_amps_per_code + self.phase_zero_code)
    }

    /// The ADC code for a bridge current: rounded, clipped to 0–1023.
    pub fn bridge_code(&self, amps: f64) -> u16 {
        clip_code(amps / self.bridge_amps_per_code)
    }

    /// The PWM byte for a duty: rounded, clipped to 0–255.
    pub fn pwm_byte(&self, duty: f64) -> u8 {
        clip_byte(duty * self.pwm_full_scale)
    }

    /// The speed byte for a speed in rpm: rounded, clipped to 0–255.
    pub fn rpm_byte(&self, rpm: f64) -> u8 {
        clip_byte(rpm / self.rpm_per_count)
    }
}

fn clip_code(x: f64) -> u16 {
    x.round().clamp(0.0, f64::from(CODE_MAX)) as u16
}

fn clip_byte(x: f64) -> u8 {
    x.round().clamp(0.0, 255.0) as u8
}
