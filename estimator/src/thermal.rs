//! The winding's temperature from the current it carries, so that R̂ can be
//! referred to 20 °C: a hot coil and a coil fault both raise R, and only a
//! thermal model tells them apart.
//!
//! First-order model (the one board-sim's motor follows, and the usual
//! datasheet one: a thermal resistance R_th and a time constant τ):
//!
//! ```text
//! τ dT/dt = T_amb + R_th · ī² R_hot − T        (heat ī² R, loss (T − T_amb)/R_th)
//! R_hot   = R_20 · (1 + α (T − 20 °C)),  α = 0.0039 /K (copper)
//! ```
//!
//! integrated exactly over each frame period with the heat held. The model
//! does not see the ambient temperature's wander (1 K moves R by 0.39 %).

use schemars::JsonSchema;
use serde::{Deserialize, Serialize};

/// Copper's temperature coefficient of resistance (1/K) (0.39 %/K).
pub use shared::paper::COPPER_ALPHA_PER_K;

/// The reference temperature R̂₂₀ is referred to (°C).
pub const REFERENCE_C: f64 = 20.0;

/// The winding's thermal constants: keys of `[motor]` (flattened into
/// [`crate::MotorSettings`]).
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize, JsonSchema)]
#[serde(default)]
pub struct ThermalSettings {
    /// Ω, the healthy coil's equivalent R = 2/3 (R1+R2+R3) at 20 °C.
    pub coil_r20_ohm: f64,
    /// K/W, thermal resistance R_th, winding to ambient.
    #[serde(rename = "thermal_resistance_k_per_w")]
    pub resistance_k_per_w: f64,
    /// s, thermal time constant τ = R_th·C_th of the winding.
    #[serde(rename = "thermal_tau_s")]
    pub tau_s: f64,
    /// °C, ambient temperature.
    pub ambient_c: f64,
}

impl Default for ThermalSettings {
    fn default() -> Self {
        // board-sim's paper motor
        Self { coil_r20_ohm: 2.0793, resistance_k_per_w: 6.0, tau_s: 150.0, ambient_c: 25.0 }
    }
}

impl ThermalSettings {
    /// Why these constants cannot make a model, if they cannot.
    pub fn check(&self) -> Result<(), String> {
        if !(self.coil_r20_ohm > 0.0 && self.coil_r20_ohm.is_finite()) {
            return Err(format!(
                "coil_r20_ohm = {}: give the healthy winding's resistance at 20 °C in Ω (> 0), e.g. 2.0793",
                self.coil_r20_ohm
            ));
        }
        if !(self.resistance_k_per_w >= 0.0 && self.resistance_k_per_w.is_finite()) {
            return Err(format!(
                "thermal_resistance_k_per_w = {}: give the winding's thermal resistance in K/W (≥ 0), e.g. 6.0",
                self.resistance_k_per_w
            ));
        }
        if !(self.tau_s > 0.0 && self.tau_s.is_finite()) {
            return Err(format!(
                "thermal_tau_s = {}: give the winding's thermal time constant in seconds (> 0), e.g. 150",
                self.tau_s
            ));
        }
        if !(self.ambient_c > -60.0 && self.ambient_c < 150.0) {
            return Err(format!(
                "ambient_c = {}: give the ambient temperature in °C, e.g. 25",
                self.ambient_c
            ));
        }
        Ok(())
    }
}

/// 1 + α (T − 20 °C): R_hot / R_20 at winding temperature `t_c`.
pub fn heating_factor(t_c: f64) -> f64 {
    1.0 + COPPER_ALPHA_PER_K * (t_c - REFERENCE_C)
}

/// The winding temperature T̂, stepped once per frame.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct ThermalModel {
    s: ThermalSettings,
    t_c: f64,
}

impl ThermalModel {
    /// At ambient temperature.
    pub fn new(s: ThermalSettings) -> Self {
        Self { s, t_c: s.ambient_c }
    }

    /// T̂ (°C).
    pub fn winding_c(&self) -> f64 {
        self.t_c
    }

    /// R_hot / R_20 now.
    pub fn factor(&self) -> f64 {
        heating_factor(self.t_c)
    }

    /// The healthy coil's R at 20 °C (Ω).
    pub fn coil_r20_ohm(&self) -> f64 {
        self.s.coil_r20_ohm
    }

    /// The constants.
    pub fn settings(&self) -> &ThermalSettings {
        &self.s
    }

    /// Steady state for a mean ī² of `i2` (A²) through a coil measured at
    /// `r_hot` (Ω) at the present temperature: T = T_amb + R_th · ī² R_hot.
    pub fn steady_state_for_hot(&self, i2: f64, r_hot: f64) -> f64 {
        self.s.ambient_c + self.s.resistance_k_per_w * i2 * r_hot.max(0.0)
    }

    /// Steady state for a mean ī² of `i2` through a coil of `r20` at 20 °C:
    /// T = T_amb + R_th ī² R_20 (1 + α (T − 20)), solved for T.
    pub fn steady_state_for_r20(&self, i2: f64, r20: f64) -> f64 {
        let g = self.s.resistance_k_per_w * i2 * r20.max(0.0);
        let den = 1.0 - g * COPPER_ALPHA_PER_K;
        if den <= 0.1 {
            return self.s.ambient_c; // thermal runaway: no steady state; assume none
        }
        (self.s.ambient_c + g * (1.0 - REFERENCE_C * COPPER_ALPHA_PER_K)) / den
    }

    /// Sets T̂ (a steady state, or a restored value).
    pub fn set(&mut self, t_c: f64) {
        if t_c.is_finite() {
            self.t_c = t_c;
        }
    }

    /// Advances T̂ by `dt_s` with heat ī² R_hot = `i2` · `r_hot` held: the
    /// exact solution T(t+dt) = T∞ + (T − T∞) e^(−dt/τ).
    pub fn step(&mut self, i2: f64, r_hot: f64, dt_s: f64) {
        if !(i2.is_finite() && r_hot.is_finite() && dt_s > 0.0) {
            return;
        }
        let t_inf = self.steady_state_for_hot(i2, r_hot);
        let a = (-dt_s / self.s.tau_s).exp();
        self.t_c = t_inf + (self.t_c - t_inf) * a;
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn heats_to_its_steady_state_with_its_time_constant() {
        let mut sut = ThermalModel::new(ThermalSettings::default());
        let (i2, r) = (4.0, 2.5);
        let t_inf = 25.0 + 6.0 * i2 * r; // 85 °C
        for _ in 0..(150.0 / 0.02) as usize {
            sut.step(i2, r, 0.02);
        }
        // one time constant: 1 − 1/e of the way
        let frac = (sut.winding_c() - 25.0) / (t_inf - 25.0);
        assert!((frac - (1.0 - (-1.0f64).exp())).abs() < 1e-9, "{frac}");
        for _ in 0..(2000.0 / 0.02) as usize {
            sut.step(i2, r, 0.02);
        }
        assert!((sut.winding_c() - t_inf).abs() < 1e-3);
    }

    #[test]
    fn the_two_steady_states_agree() {
        let sut = ThermalModel::new(ThermalSettings::default());
        let (i2, r20) = (3.7, 2.08);
        let t = sut.steady_state_for_r20(i2, r20);
        let back = sut.steady_state_for_hot(i2, r20 * heating_factor(t));
        assert!((t - back).abs() < 1e-9, "{t} vs {back}");
        assert!(t > 70.0, "{t}");
    }

    #[test]
    fn bad_constants_name_the_key() {
        let bad = ThermalSettings { tau_s: 0.0, ..Default::default() };
        assert!(bad.check().unwrap_err().contains("thermal_tau_s"));
        let bad = ThermalSettings { resistance_k_per_w: f64::NAN, ..Default::default() };
        assert!(bad.check().unwrap_err().contains("thermal_resistance_k_per_w"));
    }
}
