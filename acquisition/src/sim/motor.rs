//! The motor behind the simulated board: the equivalent DC model of paper
//! Fig. 1 with a winding temperature, integrated finer than the frame period.
//!
//! ```text
//! L dī/dt = v̄ − R ī − K_E ω          (electrical, paper eq. 2 plus L)
//! J dω/dt = K_T ī − T_c − B ω − T_L    (mechanical)
//! C_th dT/dt = ī² R_coil − (T − T_amb)/R_th
//! R_coil = R_20 (1 + α (T − 20 °C)),  α = 0.0039 /K (copper)
//! ```
//!
//! ω is in rpm where K_E meets it (as in the paper); the mechanical equation
//! runs in rad/s. The electrical equation is integrated exactly over each
//! sub-step with ω held (its time constant L/R ≈ 3 ms is shorter than the
//! sub-step would allow for explicit Euler), the mechanical one by
//! semi-implicit Euler, the thermal one once per frame.

/// Copper's temperature coefficient of resistance (1/K) (0.39 %/K).
pub use shared::paper::COPPER_ALPHA_PER_K;

const RPM_PER_RAD_S: f64 = 60.0 / (2.0 * std::f64::consts::PI);

/// Electrical and mechanical constants of the equivalent DC motor.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct MotorParams {
    /// Equivalent winding resistance R = 2/3 (R₁+R₂+R₃) at 20 °C (Ω) (paper eq. 23).
    pub r20_ohm: f64,
    /// Back-EMF constant K_E (V/rpm) (paper eq. 24).
    pub ke_v_per_rpm: f64,
    /// Inductance L (H).
    pub l_h: f64,
    /// Torque constant K_T (N·m/A).
    pub kt_nm_per_a: f64,
    /// Rotor and rig inertia J (kg·m²).
    pub j_kgm2: f64,
    /// Coulomb friction T_c (N·m).
    pub coulomb_nm: f64,
    /// Viscous friction B (N·m per rad/s).
    pub viscous_nm_s: f64,
    /// Pole pairs (for the commutation of the phase currents).
    pub pole_pairs: u32,
}

/// The winding's thermal model.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct ThermalParams {
    /// Thermal resistance winding → ambient (K/W).
    pub r_th_k_per_w: f64,
    /// Thermal time constant R_th·C_th (s).
    pub tau_s: f64,
    /// Mean ambient temperature (°C).
    pub ambient_c: f64,
}

/// The instantaneous state of the motor.
#[derive(Debug, Clone, Copy, PartialEq, Default)]
pub struct MotorState {
    /// Average phase current ī (A).
    pub i_a: f64,
    /// Rotor speed (rad/s).
    pub omega_rad_s: f64,
    /// Electrical rotor angle (rad), wrapped to [0, 2π).
    pub theta_e: f64,
    /// Winding temperature (°C).
    pub winding_c: f64,
}

impl MotorState {
    /// Speed in rpm.
    pub fn rpm(&self) -> f64 {
        self.omega_rad_s * RPM_PER_RAD_S
    }
}

/// What drives the motor over one sub-step.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Drive {
    /// Bridge supply voltage actually present (V).
    pub supply_v: f64,
    /// PWM duty 0–1.
    pub duty: f64,
    /// Resistance added in series by a fault (Ω) (outside the winding: it does not heat the coil).
    pub added_r_ohm: f64,
    /// Load torque (N·m).
    pub load_nm: f64,
}

/// The equivalent DC motor with its winding temperature.
#[derive(Debug, Clone)]
pub struct Motor {
    p: MotorParams,
    thermal: ThermalParams,
    state: MotorState,
    /// Σ ī² h over the current frame, for the thermal step.
    i2_dt: f64,
    dt_acc: f64,
}

impl Motor {
    /// A motor at rest at ambient temperature.
    pub fn new(p: MotorParams, thermal: ThermalParams) -> Self {
        let state = MotorState { winding_c: thermal.ambient_c, ..MotorState::default() };
        Self { p, thermal, state, i2_dt: 0.0, dt_acc: 0.0 }
    }

    /// The constants.
    pub fn params(&self) -> &MotorParams {
        &self.p
    }

    /// The thermal constants.
    pub fn thermal(&self) -> &ThermalParams {
        &self.thermal
    }

    /// The present state.
    pub fn state(&self) -> &MotorState {
        &self.state
    }

    /// Sets the winding temperature (start-up in thermal steady state).
    pub fn set_winding_c(&mut self, c: f64) {
        self.state.winding_c = c;
    }

    /// Winding resistance at the present temperature.
    pub fn r_coil(&self) -> f64 {
        self.p.r20_ohm * (1.0 + COPPER_ALPHA_PER_K * (self.state.winding_c - 20.0))
    }

    /// Advances the electrical and mechanical state by `h` seconds.
    pub fn step(&mut self, drive: &Drive, h: f64) {
        let p = &self.p;
        let r = self.r_coil() + drive.added_r_ohm;
        let v = drive.duty * drive.supply_v;
        let back_emf = p.ke_v_per_rpm * self.state.rpm();
        // Electrical: exact solution of L dī/dt = v − R ī − e with e held.
        let i_inf = (v - back_emf) / r;
        let decay = (-h * r / p.l_h).exp();
        let i0 = self.state.i_a;
        let i1 = i_inf + (i0 - i_inf) * decay;
        // Mean of ī over the sub-step (for torque and heating).
        let i_mean = i_inf + (i0 - i_inf) * (1.0 - decay) * p.l_h / (r * h);
        self.state.i_a = i1;
        // Mechanical: J dω/dt = K_T ī − T_c − B ω − T_L; friction only opposes motion.
        let w = self.state.omega_rad_s;
        let drive_torque = p.kt_nm_per_a * i_mean - drive.load_nm;
        let mut w_next = w + h * (drive_torque - p.viscous_nm_s * w) / p.j_kgm2;
        let coulomb = p.coulomb_nm * h / p.j_kgm2;
        if w_next > coulomb {
            w_next -= coulomb;
        } else if w_next < -coulomb {
            w_next += coulomb;
        } else {
            w_next = 0.0; // static friction holds the rotor
        }
        // A load that hangs on the shaft cannot turn it backwards through the gear.
        self.state.omega_rad_s = w_next.max(0.0);
        let tau = std::f64::consts::TAU;
        self.state.theta_e = (self.state.theta_e
            + h * self.state.omega_rad_s * f64::from(p.pole_pairs))
        .rem_euclid(tau);
        self.i2_dt += i_mean * i_mean * h;
        self.dt_acc += h;
    }

    /// Advances the winding temperature over the steps since the last call,
    /// with the ambient temperature `ambient_c` (the heat is ī² R_coil).
    pub fn step_thermal(&mut self, ambient_c: f64) {
        if self.dt_acc <= 0.0 {
            return;
        }
        let i2 = self.i2_dt / self.dt_acc;
        let t = &self.thermal;
        let t_inf = ambient_c + t.r_th_k_per_w * i2 * self.r_coil();
        let a = (-self.dt_acc / t.tau_s).exp();
        self.state.winding_c = t_inf + (self.state.winding_c - t_inf) * a;
        self.i2_dt = 0.0;
        self.dt_acc = 0.0;
    }

    /// Forgets the heat since the last thermal step, holding the temperature.
    pub fn hold_thermal(&mut self) {
        self.i2_dt = 0.0;
        self.dt_acc = 0.0;
    }

    /// Phase 1 and 2 currents of six-step (120°) commutation at the present
    /// rotor angle: in each 60° sector one phase carries +ī, one −ī, one 0.
    pub fn phase_currents(&self) -> (f64, f64) {
        let sector = ((self.state.theta_e / (std::f64::consts::PI / 3.0)) as usize).min(5);
        // (phase 1, phase 2) sign per sector; phase 3 = −(ph1 + ph2).
        const SIGNS: [(f64, f64); 6] =
            [(1.0, -1.0), (1.0, 0.0), (0.0, 1.0), (-1.0, 1.0), (-1.0, 0.0), (0.0, -1.0)];
        let (a, b) = SIGNS[sector];
        (a * self.state.i_a, b * self.state.i_a)
    }

    /// Steady-state winding temperature for a mean ī² of `i2` (A²) at
    /// ambient `ambient_c`: T = T_amb + R_th i² R_20 (1 + α (T − 20)), solved for T.
    pub fn thermal_steady_state_c(&self, i2: f64, ambient_c: f64) -> f64 {
        let g = self.thermal.r_th_k_per_w * i2 * self.p.r20_ohm;
        (ambient_c + g * (1.0 - 20.0 * COPPER_ALPHA_PER_K)) / (1.0 - g * COPPER_ALPHA_PER_K)
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    fn sut() -> Motor {
        Motor::new(
            MotorParams {
                r20_ohm: 2.14,
                ke_v_per_rpm: 0.04,
                l_h: 6e-3,
                kt_nm_per_a: 0.175,
                j_kgm2: 3e-3,
                coulomb_nm: 0.05,
                viscous_nm_s: 1e-4,
                pole_pairs: 4,
            },
            ThermalParams { r_th_k_per_w: 5.0, tau_s: 300.0, ambient_c: 20.0 },
        )
    }

    #[test]
    fn settles_where_the_dc_model_says() {
        let mut m = sut();
        let d = Drive { supply_v: 24.0, duty: 0.5, added_r_ohm: 0.0, load_nm: 0.1 };
        for _ in 0..200_000 {
            m.step(&d, 50e-6);
        }
        let s = *m.state();
        // Torque balance: K_T ī = T_c + B ω + T_L.
        let torque = 0.175 * s.i_a;
        assert!((torque - (0.05 + 1e-4 * s.omega_rad_s + 0.1)).abs() < 1e-6, "{s:?}");
        // Voltage balance, paper eq. 2: v̄ = R ī + K_E ω.
        assert!((12.0 - (2.14 * s.i_a + 0.04 * s.rpm())).abs() < 1e-6, "{s:?}");
    }

    #[test]
    fn winding_heats_to_its_steady_state() {
        let mut m = sut();
        let d = Drive { supply_v: 24.0, duty: 0.5, added_r_ohm: 0.0, load_nm: 0.3 };
        for _ in 0..(3000 * 50) {
            for _ in 0..20 {
                m.step(&d, 1e-3);
            }
            m.step_thermal(20.0);
        }
        let i2 = m.state().i_a.powi(2);
        let expect = m.thermal_steady_state_c(i2, 20.0);
        assert!((m.state().winding_c - expect).abs() < 0.05, "{} vs {expect}", m.state().winding_c);
        assert!(m.r_coil() > 2.14);
    }

    #[test]
    fn phase_currents_follow_commutation() {
        let mut m = sut();
        m.state.i_a = 2.0;
        let mut seen = std::collections::BTreeSet::new();
        for k in 0..12 {
            m.state.theta_e = (k as f64 + 0.5) * std::f64::consts::PI / 6.0;
            let (a, b) = m.phase_currents();
            let c = -(a + b);
            // Two phases conduct ±ī, the third is off.
            let mut v = [a, b, c];
            v.sort_by(f64::total_cmp);
            assert_eq!(v, [-2.0, 0.0, 2.0]);
            seen.insert(((a * 10.0) as i64, (b * 10.0) as i64));
        }
        assert_eq!(seen.len(), 6);
    }
}
