//! The smart network board as a frame generator: drives the motor with the
//! PRBS-excited PWM, samples it every period, quantises like the real board
//! (10-bit ADC, 1-byte PWM, 1-byte speed) and tells the truth of each frame.
//! No I/O here: [`super::run()`] puts the frames on a line.

use rand::{Rng, SeedableRng};
use rand_chacha::ChaCha8Rng;
use rand_distr::{Distribution, StandardNormal};
use shared::{FRAME_LEN, RawFrame, Scaling, Truth};

use super::motor::{Drive, Motor};
use super::profile::{FaultEffect, Profile};
use super::scenario::Scenario;

/// A maximal-length 9-bit PRBS (x⁹ + x⁵ + 1), period 511 bits.
#[derive(Debug, Clone)]
pub struct Prbs {
    state: u16,
}

impl Prbs {
    /// Starts from a non-zero state derived from `seed`.
    pub fn new(seed: u64) -> Self {
        let s = (seed as u16 ^ (seed >> 16) as u16) & 0x1FF;
        Self { state: if s == 0 { 1 } else { s } }
    }

    /// The next bit.
    pub fn next_bit(&mut self) -> bool {
        let bit = ((self.state >> 8) ^ (self.state >> 4)) & 1;
        self.state = ((self.state << 1) | bit) & 0x1FF;
        bit == 1
    }
}

/// One frame as built by the board, before the link touches it.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct BoardSample {
    /// The frame's codes.
    pub raw: RawFrame,
    /// Its bytes on the wire.
    pub bytes: [u8; FRAME_LEN],
    /// The truth (`sample_ns` and `link_fault` are the caller's to fill).
    pub truth: Truth,
}

/// An Ornstein–Uhlenbeck process sampled once per frame.
#[derive(Debug, Clone, Copy)]
struct Ou {
    x: f64,
    a: f64,
    b: f64,
}

impl Ou {
    fn new(sigma: f64, tau_s: f64, dt: f64) -> Self {
        let a = (-dt / tau_s).exp();
        Self { x: 0.0, a, b: sigma * (1.0 - a * a).sqrt() }
    }

    fn step(&mut self, rng: &mut ChaCha8Rng) -> f64 {
        let n: f64 = StandardNormal.sample(rng);
        self.x = self.a * self.x + self.b * n;
        self.x
    }
}

/// The simulated board and its motor, frame by frame.
#[derive(Debug, Clone)]
pub struct Board {
    profile: Profile,
    scenario: Scenario,
    motor: Motor,
    scaling: Scaling,
    rng: ChaCha8Rng,
    prbs: Prbs,
    supply: Ou,
    ambient: Ou,
    /// Phase of the supply's plant cycle (rad).
    cycle_phase: f64,
    /// Duty around which the PRBS switches, moved by the speed loop.
    base_duty: f64,
    duty_byte: u8,
    k: u64,
    period_s: f64,
}

impl Board {
    /// A board running `scenario` on `profile`'s motor, one frame every
    /// `period_ms`, all randomness from `seed` (same seed, same frames). The
    /// motor starts turning and in the thermal steady state of the
    /// scenario's first class, as if it had been running (SPEC §5).
    pub fn new(profile: Profile, scenario: Scenario, seed: u64, period_ms: u8) -> Self {
        let period_s = f64::from(period_ms) / 1000.0;
        let scaling = Scaling::default();
        let ex = profile.excitation;
        let w = profile.wander;
        let mut sut = Self {
            motor: Motor::new(profile.motor, profile.thermal),
            scaling,
            rng: ChaCha8Rng::seed_from_u64(seed),
            prbs: Prbs::new(seed.wrapping_mul(0x9E37_79B9_7F4A_7C15)),
            supply: Ou::new(w.supply_rel_sigma, w.supply_tau_s, period_s),
            ambient: Ou::new(w.ambient_sigma_k, w.ambient_tau_s, period_s),
            cycle_phase: 0.0,
            base_duty: ex.base_duty,
            duty_byte: scaling.pwm_byte(ex.base_duty),
            k: 0,
            period_s,
            profile,
            scenario,
        };
        sut.cycle_phase = std::f64::consts::TAU * sut.rng.random::<f64>();
        sut.settle();
        sut
    }

    /// Runs the motor in its first class until the winding temperature is
    /// its steady state: the temperature held, the mean ī² measured over
    /// 20 s, the temperature solved for, three times.
    fn settle(&mut self) {
        let effect = self.scenario.effect_at(0.0, &self.profile.faults);
        let frames = (30.0 / self.period_s) as u32;
        for _ in 0..3 {
            let mut i2 = 0.0;
            for _ in 0..frames {
                self.advance(effect, self.profile.supply_v, false);
                i2 += self.motor.state().i_a.powi(2);
                self.next_duty();
            }
            let t = self
                .motor
                .thermal_steady_state_c(i2 / f64::from(frames), self.profile.thermal.ambient_c);
            self.motor.set_winding_c(t);
        }
    }

    /// Frames in the whole scenario.
    pub fn total_frames(&self) -> u64 {
        (self.scenario.duration_s / self.period_s).round() as u64
    }

    /// The scenario being run.
    pub fn scenario(&self) -> &Scenario {
        &self.scenario
    }

    /// The motor's profile.
    pub fn profile(&self) -> &Profile {
        &self.profile
    }

    /// Frame period (s).
    pub fn period_s(&self) -> f64 {
        self.period_s
    }

    /// Index of the next frame.
    pub fn next_index(&self) -> u64 {
        self.k
    }

    /// Integrates the motor over one period with the present duty.
    fn advance(&mut self, fault: FaultEffect, supply_v: f64, thermal: bool) {
        let drive = Drive {
            supply_v,
            duty: f64::from(self.duty_byte) / self.scaling.pwm_full_scale,
            added_r_ohm: fault.added_r_ohm,
            load_nm: fault.load_nm,
        };
        let n = self.profile.substeps;
        let h = self.period_s / f64::from(n);
        for _ in 0..n {
            self.motor.step(&drive, h);
        }
        if thermal {
            let ambient = self.profile.thermal.ambient_c + self.ambient.x;
            self.motor.step_thermal(ambient);
        } else {
            // Pre-roll: the heat is measured by the caller, the temperature held.
            self.motor.hold_thermal();
        }
    }

    /// The drive's speed loop (integral action on the base duty) and the
    /// PRBS on top of it set the duty of the next period.
    fn next_duty(&mut self) {
        let ex = self.profile.excitation;
        if let Some(set) = ex.speed_setpoint_rpm {
            // d(base)/dt = (ω_set − ω) / (ω_set · τ): relative speed error, integrated.
            let err = (set - self.motor.state().rpm()) / set;
            self.base_duty += err * self.period_s / ex.speed_loop_tau_s;
            self.base_duty = self.base_duty.clamp(ex.amplitude, 1.0 - ex.amplitude);
        }
        let bit_frames = u64::from(ex.bit_frames.max(1));
        if self.k.is_multiple_of(bit_frames) {
            let sign = if self.prbs.next_bit() { 1.0 } else { -1.0 };
            self.duty_byte = self.scaling.pwm_byte(self.base_duty + sign * ex.amplitude);
        }
    }

    /// The next frame, or `None` once the scenario's duration has passed.
    ///
    /// Frame k is the sample at t_k = k × period of the motor driven over
    /// [t_{k−1}, t_k) by the duty the frame carries; the PRBS then sets the
    /// duty for the next period.
    pub fn next_frame(&mut self) -> Option<BoardSample> {
        if self.k >= self.total_frames() {
            return None;
        }
        let t = self.k as f64 * self.period_s;
        let class = self.scenario.class_at(t);
        let w = self.profile.wander;
        let cycle = w.supply_cycle_amp
            * (std::f64::consts::TAU * t / w.supply_cycle_s + self.cycle_phase).sin();
        let supply_rel = cycle + self.supply.step(&mut self.rng);
        self.ambient.step(&mut self.rng);
        let supply_v = self.profile.supply_v * (1.0 + supply_rel);
        if self.k > 0 {
            let prev = self.scenario.effect_at(t - self.period_s, &self.profile.faults);
            self.advance(prev, supply_v, true);
        }
        let s = *self.motor.state();
        let duty = f64::from(self.duty_byte) / self.scaling.pwm_full_scale;
        let noise = self.profile.noise;
        let mut gauss = |sigma: f64| -> f64 {
            let n: f64 = StandardNormal.sample(&mut self.rng);
            sigma * n
        };
        // Power balance, paper eq. 3: i_b = pwm · ī.
        let ib = duty * s.i_a + gauss(noise.ib_sigma_a);
        let (ph1, ph2) = self.motor.phase_currents();
        let raw = RawFrame {
            ph1: self.scaling.phase_code(ph1 + gauss(noise.phase_sigma_a)),
            ph2: self.scaling.phase_code(ph2 + gauss(noise.phase_sigma_a)),
            ib: self.scaling.bridge_code(ib),
            pwm: self.duty_byte,
            rpm: self.scaling.rpm_byte(s.rpm() + gauss(noise.rpm_sigma)),
        };
        let fault = self.scenario.effect_at(t, &self.profile.faults);
        let truth = Truth {
            seq: self.k,
            sample_ns: 0,
            motor_time_s: t,
            class,
            link_fault: 0,
            r_ohm: self.motor.r_coil() + fault.added_r_ohm,
            ke_v_per_rpm: self.profile.motor.ke_v_per_rpm,
            winding_c: s.winding_c,
            supply_v,
            load_nm: fault.load_nm,
            total_frames: self.total_frames(),
            frame: raw.encode(),
            _pad: [0; 5],
        };
        self.k += 1;
        self.next_duty();
        Some(BoardSample { raw, bytes: truth.frame, truth })
    }
}
