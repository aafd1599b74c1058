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
use super::scenario::{DriveStep, Scenario, Target};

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

/// What the drive aims at now: a linear ramp from `from` to the target,
/// begun at `t0` and `ramp_s` long (0: a step).
#[derive(Debug, Clone, Copy)]
struct Aim {
    target: Target,
    from: f64,
    t0: f64,
    ramp_s: f64,
}

impl Aim {
    /// The set-point (rpm) or base duty at motor time `t`.
    fn value(&self, t: f64) -> f64 {
        let (Target::Speed(to) | Target::Duty(to)) = self.target;
        if t >= self.t0 + self.ramp_s {
            to
        } else {
            self.from + (to - self.from) * (t - self.t0) / self.ramp_s
        }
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
    /// The drive's program (the scenario's set-points and duty steps).
    program: Vec<DriveStep>,
    /// Index in `program` of the next step to take.
    next_step: usize,
    aim: Aim,
    /// The speed set-point of the present period (`None`: open loop).
    setpoint: Option<f64>,
    duty_byte: u8,
    k: u64,
    period_s: f64,
}

impl Board {
    /// A board running `scenario` on `profile`'s motor, one frame every
    /// `period_ms`, all randomness from `seed` (same seed, same frames),
    /// encoding the frames with the profile's scaling. The motor starts
    /// turning and in the thermal steady state of the scenario's first
    /// class, as if it had been running (SPEC §5), or with its winding at
    /// ambient when the scenario says `cold_start`.
    pub fn new(profile: Profile, scenario: Scenario, seed: u64, period_ms: u8) -> Self {
        let period_s = f64::from(period_ms) / 1000.0;
        let scaling = profile.scaling;
        let ex = profile.excitation;
        let w = profile.wander;
        let (target, from) = match ex.speed_setpoint_rpm {
            Some(set) => (Target::Speed(set), set),
            None => (Target::Duty(ex.base_duty), ex.base_duty),
        };
        let mut sut = Self {
            motor: Motor::new(profile.motor, profile.thermal),
            scaling,
            rng: ChaCha8Rng::seed_from_u64(seed),
            prbs: Prbs::new(seed.wrapping_mul(0x9E37_79B9_7F4A_7C15)),
            supply: Ou::new(w.supply_rel_sigma, w.supply_tau_s, period_s),
            ambient: Ou::new(w.ambient_sigma_k, w.ambient_tau_s, period_s),
            cycle_phase: 0.0,
            base_duty: ex.base_duty,
            program: scenario.drive(profile.nominal_rpm()),
            next_step: 0,
            aim: Aim { target, from, t0: 0.0, ramp_s: 0.0 },
            setpoint: ex.speed_setpoint_rpm,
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

    /// Runs the motor in its first class under the drive's aim at t = 0
    /// until the winding temperature is its steady state: the temperature
    /// held, the mean ī² measured over 30 s, the temperature solved for,
    /// three times. From cold, one such pre-roll turns the motor up to
    /// speed with the winding held at ambient.
    fn settle(&mut self) {
        let effect = self.scenario.effect_at(0.0, &self.profile.faults);
        let frames = (30.0 / self.period_s) as u32;
        let rounds = if self.scenario.cold_start { 1 } else { 3 };
        for _ in 0..rounds {
            let mut i2 = 0.0;
            for _ in 0..frames {
                self.advance(effect, self.profile.supply_v, false);
                i2 += self.motor.state().i_a.powi(2);
                self.next_duty(0.0);
            }
            if !self.scenario.cold_start {
                let t = self
                    .motor
                    .thermal_steady_state_c(i2 / f64::from(frames), self.profile.thermal.ambient_c);
                self.motor.set_winding_c(t);
            }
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

    /// The motor (its true state).
    pub fn motor(&self) -> &Motor {
        &self.motor
    }

    /// The drive's speed set-point over the period after the last frame
    /// (rpm); `None` in open loop.
    pub fn setpoint_rpm(&self) -> Option<f64> {
        self.setpoint
    }

    /// The duty around which the PRBS switches over the period after the
    /// last frame.
    pub fn base_duty(&self) -> f64 {
        self.base_duty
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

    /// Takes the drive program's steps due by motor time `t`: each starts
    /// its ramp from where the drive is (the set-point in force, or, coming
    /// from open loop, the speed the motor has; the base duty for a duty).
    fn follow_program(&mut self, t: f64) {
        while let Some(step) = self.program.get(self.next_step).filter(|s| s.at_s <= t) {
            let from = match (self.aim.target, step.target) {
                (Target::Speed(_), Target::Speed(_)) => self.aim.value(t),
                (Target::Duty(_), Target::Speed(_)) => self.motor.state().rpm(),
                (_, Target::Duty(_)) => self.base_duty,
            };
            self.aim = Aim { target: step.target, from, t0: step.at_s, ramp_s: step.ramp_s };
            self.next_step += 1;
        }
    }

    /// The drive's speed loop (integral action on the base duty) or its
    /// open-loop duty, and the PRBS on top, set the duty of the period
    /// starting at motor time `t`.
    fn next_duty(&mut self, t: f64) {
        self.follow_program(t);
        let ex = self.profile.excitation;
        match self.aim.target {
            Target::Speed(_) => {
                let set = self.aim.value(t);
                self.setpoint = Some(set);
                // d(base)/dt = (ω_set − ω) / (ω_set · τ): relative speed error,
                // integrated (a ramp from standstill divides by at least 1 rpm).
                let err = (set - self.motor.state().rpm()) / set.max(1.0);
                self.base_duty += err * self.period_s / ex.speed_loop_tau_s;
                self.base_duty = self.base_duty.clamp(ex.amplitude, 1.0 - ex.amplitude);
            }
            Target::Duty(_) => {
                self.setpoint = None;
                self.base_duty = self.aim.value(t);
            }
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
        self.next_duty(t);
        Some(BoardSample { raw, bytes: truth.frame, truth })
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::sim::motor_file::SHIPPED;
    use crate::sim::scenario::{DUTIES, DutyStep, SetpointStep};

    fn motors() -> impl Iterator<Item = Profile> {
        SHIPPED.iter().map(|(name, _)| Profile::load(name).unwrap())
    }

    fn setpoint(at_s: f64, fraction: f64, ramp_s: f64) -> SetpointStep {
        SetpointStep { at_s, rpm: None, rpm_fraction: Some(fraction), ramp_s }
    }

    /// Means over the frames in [from, to) of the motor time.
    #[derive(Debug, Default)]
    struct Means {
        n: f64,
        i_a: f64,
        rpm: f64,
        /// R ī, with the truth's R (hot coil and added).
        ri_v: f64,
        /// d·V over the period each frame ends.
        dv_v: f64,
        setpoint: f64,
    }

    /// Runs `sut` to motor time `to`, averaging from `from`.
    fn run(sut: &mut Board, from: f64, to: f64) -> Means {
        let mut m = Means::default();
        while sut.next_index() as f64 * sut.period_s() < to - 1e-9 {
            let f = sut.next_frame().unwrap();
            if f.truth.motor_time_s < from {
                continue;
            }
            let s = *sut.motor().state();
            let duty = f64::from(f.raw.pwm) / sut.profile().scaling.pwm_full_scale;
            m.n += 1.0;
            m.i_a += s.i_a;
            m.rpm += s.rpm();
            m.ri_v += f.truth.r_ohm * s.i_a;
            m.dv_v += duty * f.truth.supply_v;
            m.setpoint += sut.setpoint_rpm().unwrap_or(f64::NAN);
        }
        let n = m.n;
        Means {
            i_a: m.i_a / n,
            rpm: m.rpm / n,
            ri_v: m.ri_v / n,
            dv_v: m.dv_v / n,
            setpoint: m.setpoint / n,
            n,
        }
    }

    fn scenario(duration_s: f64, setpoints: Vec<SetpointStep>, duty: Vec<DutyStep>) -> Scenario {
        let mut s = Scenario::constant(0, duration_s);
        s.setpoints = setpoints;
        s.duty_steps = duty;
        s
    }

    #[test]
    fn every_shipped_motor_holds_its_set_point_where_the_dc_model_balances() {
        for p in motors() {
            let set = p.excitation.speed_setpoint_rpm.unwrap();
            let m = p.motor;
            let mut sut = Board::new(p.clone(), Scenario::constant(0, 40.0), 3, 20);
            let s = run(&mut sut, 10.0, 40.0);
            assert!((s.rpm - set).abs() < 0.01 * set, "{}: {s:?}", p.name);
            // Voltage balance, paper eq. 2 on the means: d̄V = R ī + K_E n.
            let v = s.ri_v + m.ke_v_per_rpm * s.rpm;
            assert!((s.dv_v - v).abs() < 0.01 * s.dv_v, "{}: {s:?} vs {v}", p.name);
            // Torque balance: K_T ī = T_c + B ω.
            let t = m.coulomb_nm + m.viscous_nm_s * s.rpm * std::f64::consts::TAU / 60.0;
            let ti = m.kt_nm_per_a * s.i_a;
            assert!((ti - t).abs() < 0.02 * t, "{}: {ti} vs {t}", p.name);
        }
    }

    #[test]
    fn the_speed_follows_a_set_point_step_and_a_ramp() {
        for p in motors() {
            let nominal = p.nominal_rpm();
            let steps =
                vec![setpoint(0.0, 0.6, 0.0), setpoint(60.0, 1.0, 0.0), setpoint(120.0, 0.5, 60.0)];
            let mut sut = Board::new(p.clone(), scenario(200.0, steps, Vec::new()), 5, 20);
            let s = run(&mut sut, 30.0, 60.0);
            assert!((s.rpm - 0.6 * nominal).abs() < 0.015 * nominal, "{} before: {s:?}", p.name);
            let s = run(&mut sut, 90.0, 120.0);
            assert!((s.rpm - nominal).abs() < 0.015 * nominal, "{} after the step: {s:?}", p.name);
            // Along the ramp the set-point moves; the speed follows it in 5 s windows.
            run(&mut sut, 120.0, 130.0);
            for k in 0..8 {
                let from = 130.0 + 5.0 * f64::from(k);
                let s = run(&mut sut, from, from + 5.0);
                assert!(s.setpoint < nominal && s.setpoint > 0.5 * nominal, "{s:?}");
                assert!(
                    (s.rpm - s.setpoint).abs() < 0.04 * nominal,
                    "{} ramp {from} s: {s:?}",
                    p.name
                );
            }
            let s = run(&mut sut, 185.0, 200.0);
            assert_eq!(s.setpoint, 0.5 * nominal);
            assert!(
                (s.rpm - 0.5 * nominal).abs() < 0.015 * nominal,
                "{} after the ramp: {s:?}",
                p.name
            );
        }
    }

    #[test]
    fn an_open_loop_duty_step_holds_the_duty_and_a_set_point_closes_the_loop_again() {
        let p = Profile::load("pump-48v").unwrap();
        let nominal = p.nominal_rpm();
        let duty = vec![
            DutyStep { at_s: 30.0, duty: 0.5, ramp_s: 0.0 },
            DutyStep { at_s: 90.0, duty: 0.4, ramp_s: 20.0 },
        ];
        let steps = vec![setpoint(0.0, 0.8, 0.0), setpoint(150.0, 0.9, 10.0)];
        let mut sut = Board::new(p.clone(), scenario(200.0, steps, duty), 2, 20);
        run(&mut sut, 0.0, 30.1);
        assert_eq!((sut.setpoint_rpm(), sut.base_duty()), (None, 0.5));
        let s = run(&mut sut, 60.0, 90.0);
        assert!((s.dv_v / p.supply_v - 0.5).abs() < 0.005, "{s:?}");
        // Open loop, the speed is where the duty puts it (K_E n = d̄V − R ī),
        // not at the set-point before.
        let n = (s.dv_v - s.ri_v) / p.motor.ke_v_per_rpm;
        assert!(
            (s.rpm - n).abs() < 0.01 * n && (s.rpm - 0.8 * nominal).abs() > 0.05 * nominal,
            "{s:?}"
        );
        run(&mut sut, 90.0, 100.0);
        // Along the ramp from 0.5 to 0.4 begun at 90 s: the last frame, at
        // 99.98 s, set the duty of the period after it.
        let want = 0.5 - 0.1 * (99.98 - 90.0) / 20.0;
        assert!((sut.base_duty() - want).abs() < 1e-9, "{} vs {want}", sut.base_duty());
        let s = run(&mut sut, 120.0, 150.0);
        assert!(s.setpoint.is_nan() && (s.dv_v / p.supply_v - 0.4).abs() < 0.005, "{s:?}");
        let s = run(&mut sut, 175.0, 200.0);
        assert!((s.rpm - 0.9 * nominal).abs() < 0.015 * nominal, "{s:?}");
    }

    #[test]
    fn a_cold_start_begins_at_ambient_turning_and_heats_toward_the_steady_state() {
        for p in motors() {
            let mut cold = Scenario::load("commission-20min").unwrap();
            let mut sut = Board::new(p.clone(), cold.clone(), 4, 20);
            let first = sut.next_frame().unwrap().truth;
            assert_eq!(first.winding_c, p.thermal.ambient_c, "{}", p.name);
            let set = 0.8 * p.nominal_rpm();
            let rpm = sut.motor().state().rpm();
            assert!((rpm - set).abs() < 0.05 * set, "{}: {rpm} rpm, not {set}", p.name);
            if p.name == "paper" || p.thermal.tau_s > 300.0 {
                continue; // the paper's motor hardly heats; the conveyor's τ outlasts the set-point
            }
            // The rise a warm start at this set-point begins with.
            cold.cold_start = false;
            let mut warm = Board::new(p.clone(), cold.clone(), 4, 20);
            let rise = warm.next_frame().unwrap().truth.winding_c - p.thermal.ambient_c;
            assert!(rise > 15.0, "{}: {rise}", p.name);
            let mut last = first;
            // First order within the first set-point (210 s): 1 − e^{−t/τ} of the rise.
            for t in [60.0, 200.0] {
                while last.motor_time_s < t {
                    last = sut.next_frame().unwrap().truth;
                }
                let got = (last.winding_c - p.thermal.ambient_c) / rise;
                let want = 1.0 - (-t / p.thermal.tau_s).exp();
                assert!((got - want).abs() < 0.06, "{} at {t} s: {got} vs {want}", p.name);
            }
        }
    }

    #[test]
    fn the_heaviest_class_keeps_every_shipped_motor_inside_its_boards_ranges() {
        let mut duties: Vec<Scenario> =
            DUTIES.iter().map(|(n, _)| Scenario::load(n).unwrap()).collect();
        if cfg!(debug_assertions) {
            // Debug builds run the first 20 minutes of each (every set-point of the commissioning run).
            duties.iter_mut().for_each(|d| d.duration_s = d.duration_s.min(1200.0));
        }
        for p in motors() {
            for duty in &duties {
                let mut sut = Board::new(
                    p.clone(),
                    Scenario::constant(4, duty.duration_s).with_duty(duty),
                    1,
                    20,
                );
                let (mut since, mut last) = (0.0, None);
                let (mut err, mut n) = (0.0, 0);
                while let Some(f) = sut.next_frame() {
                    let r = f.raw;
                    let what =
                        format!("{} {} at {} s: {r:?}", p.name, duty.name, f.truth.motor_time_s);
                    assert!(r.ib < 1023 && r.rpm < 255 && r.pwm < 255, "{what}");
                    assert!([r.ph1, r.ph2].iter().all(|c| (1..1023).contains(c)), "{what}");
                    let t = f.truth.motor_time_s;
                    if sut.setpoint_rpm() != last {
                        (since, last) = (t, sut.setpoint_rpm());
                    }
                    // Settled on a set-point: the loop is not saturated, the speed is there.
                    if let Some(set) = last.filter(|_| t - since > 30.0) {
                        err += sut.motor().state().rpm() - set;
                        n += 1;
                        if n == 250 {
                            assert!(
                                (err / 250.0).abs() < 0.02 * set,
                                "{what}: {} rpm off {set}",
                                err / 250.0
                            );
                            (err, n) = (0.0, 0);
                        }
                    } else {
                        (err, n) = (0.0, 0);
                    }
                }
            }
        }
    }

    #[test]
    fn the_normal_duty_heats_every_new_motor_by_15_to_50_k() {
        let duty = Scenario::load("steps-5min").unwrap();
        for p in motors().filter(|p| p.name != "paper") {
            let mut sut = Board::new(p.clone(), duty.clone(), 1, 20);
            let end = if cfg!(debug_assertions) { 1200.0 } else { duty.duration_s };
            let (mut rise, mut n) = (0.0, 0.0);
            while let Some(f) = sut.next_frame().filter(|f| f.truth.motor_time_s < end) {
                rise += f.truth.winding_c - p.thermal.ambient_c;
                n += 1.0;
            }
            let rise = rise / n;
            assert!((15.0..50.0).contains(&rise), "{}: {rise} K", p.name);
        }
    }

    #[test]
    fn the_paper_profile_ignores_a_scenario_without_a_duty() {
        let mut a = Board::new(Profile::paper(), Scenario::constant(0, 20.0), 1, 20);
        let mut s = Scenario::constant(0, 20.0);
        s.setpoints.push(setpoint(0.0, 1.0, 0.0));
        let mut b = Board::new(Profile::paper(), s, 1, 20);
        while let (Some(x), Some(y)) = (a.next_frame(), b.next_frame()) {
            assert_eq!(x.bytes, y.bytes);
        }
    }
}
