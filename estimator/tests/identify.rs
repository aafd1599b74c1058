//! `estimator::identify` against an independent simulation written here: a
//! DC motor with its inductance and a first-order winding temperature, a
//! supply that wanders about its nominal voltage, a drive's speed loop with
//! a PRBS on the duty, set-point changes every few minutes, and the wire's
//! quantisation (i_b 0.01 A per code, duty /255, speed in counts).

use estimator::{COPPER_ALPHA_PER_K, Given, Identified, Missing, Observation, identify};
use rand::{Rng, SeedableRng};
use rand_chacha::ChaCha8Rng;
use rand_distr::{Distribution, Normal};

const PERIOD_S: f64 = 0.02;
const SUBSTEPS: usize = 10;
const RAD_S_PER_RPM: f64 = std::f64::consts::TAU / 60.0;
const AMPS_PER_CODE: f64 = 0.01;

/// The motor and its load.
#[derive(Debug, Clone, Copy)]
struct Motor {
    r20: f64,
    /// V/rpm
    ke: f64,
    /// N·m/A
    kt: f64,
    /// kg·m²
    j: f64,
    /// N·m
    coulomb: f64,
    /// N·m per rad/s
    viscous: f64,
    /// N·m
    load: f64,
    /// H
    l_h: f64,
    /// K/W
    r_th: f64,
    tau_s: f64,
    v_supply: f64,
    /// relative sd of the supply's wander about `v_supply` (an
    /// Ornstein–Uhlenbeck process) and its correlation time (s)
    supply_wander: (f64, f64),
    ambient_c: f64,
    /// the wire's speed scale
    rpm_per_count: f64,
}

impl Motor {
    fn r_at(&self, t_c: f64) -> f64 {
        self.r20 * (1.0 + COPPER_ALPHA_PER_K * (t_c - 20.0))
    }

    /// ī the loop settles at: K_T ī = T_c + B ω + T_L.
    fn steady_current(&self, rpm: f64) -> f64 {
        (self.coulomb + self.viscous * rpm * RAD_S_PER_RPM + self.load) / self.kt
    }

    /// R₂₀ as the frames show it: a sample lags the current (v̄ − K_E ω)/R
    /// by L/R, and the acceleration is K_T (ī − ī_load)/J, so the samples
    /// satisfy v̄ = (R − ε) ī + K_E ω + ε ī_load(ω) with ε/R = τ_e/τ_m =
    /// (L/R)/(J R/(K_E K_T)): the inductance is a resistance the frames
    /// cannot tell from R.
    fn r20_seen(&self) -> f64 {
        let ke_rad = self.ke / RAD_S_PER_RPM;
        self.r20 - self.l_h * ke_rad * self.kt / (self.r20 * self.j)
    }
}

/// How the drive runs it.
#[derive(Debug, Clone)]
struct Duty {
    /// (from s, rpm) set-points of the speed loop; empty: open loop.
    setpoints: Vec<(f64, f64)>,
    /// the open loop's duty (and the loop's starting one)
    duty: f64,
    /// PRBS step either side of the base duty
    prbs: f64,
    /// integral time of the speed loop (relative speed error)
    loop_tau_s: f64,
    ib_sigma_a: f64,
    rpm_sigma: f64,
}

impl Duty {
    fn setpoint(&self, t: f64) -> Option<f64> {
        self.setpoints.iter().rev().find(|(at, _)| *at <= t).map(|(_, rpm)| *rpm)
    }
}

fn changing(rpms: &[f64], hold_s: f64, prbs: f64) -> Duty {
    Duty {
        setpoints: rpms.iter().enumerate().map(|(k, r)| (k as f64 * hold_s, *r)).collect(),
        duty: 0.5,
        prbs,
        loop_tau_s: 2.0,
        ib_sigma_a: 0.006,
        rpm_sigma: 1.0,
    }
}

/// The frames of `seconds` of `m` under `d`, the winding at `start_c`.
fn simulate(m: &Motor, d: &Duty, seconds: f64, start_c: f64, seed: u64) -> Vec<Observation> {
    let mut rng = ChaCha8Rng::seed_from_u64(seed);
    let ib_noise = Normal::new(0.0, d.ib_sigma_a).unwrap();
    let rpm_noise = Normal::new(0.0, d.rpm_sigma).unwrap();
    let unit = Normal::new(0.0, 1.0).unwrap();
    let mut temp = start_c;
    // start turning, steady: at the first set-point, or at the open loop's duty
    let r = m.r_at(temp);
    let (rpm0, mut base) = match d.setpoint(0.0) {
        Some(rpm) => (rpm, (r * m.steady_current(rpm) + m.ke * rpm) / m.v_supply),
        None => {
            // v̄ = R ī + K_E ω with K_T ī = T_c + B ω + T_L, solved for ω
            let i_per_rpm = m.steady_current(1.0) - m.steady_current(0.0);
            let v = d.duty * m.v_supply;
            ((v - r * m.steady_current(0.0)) / (r * i_per_rpm + m.ke), d.duty)
        }
    };
    let mut omega = rpm0 * RAD_S_PER_RPM;
    let mut i = m.steady_current(rpm0);
    let byte = |duty: f64| (duty * 255.0).round().clamp(0.0, 255.0);
    let mut duty = byte(base) / 255.0;
    let h = PERIOD_S / SUBSTEPS as f64;
    // the supply's relative wander, one Ornstein–Uhlenbeck step per frame
    let (sigma, corr_s) = m.supply_wander;
    let a = (-PERIOD_S / corr_s).exp();
    let mut wander = 0.0;
    let frames = (seconds / PERIOD_S).round() as u64;
    let mut out = Vec::with_capacity(frames as usize);
    for k in 0..frames {
        if k > 0 {
            wander = a * wander + sigma * (1.0 - a * a).sqrt() * unit.sample(&mut rng);
            let v = duty * m.v_supply * (1.0 + wander);
            for _ in 0..SUBSTEPS {
                let r = m.r_at(temp);
                let q = m.l_h / r;
                let accel = |i: f64| (m.kt * i - m.coulomb - m.viscous * omega - m.load) / m.j;
                // L dī/dt = v − R ī − K_E ω(t) exact over the sub-step, with ω
                // ramping at the slope ī at its start gives: ī lags the
                // current (v − K_E ω)/R by q·(K_E/R)·dω/dt, q = L/R, plus
                // the start's transient decaying with q
                let (e0, slope) = (m.ke * omega / RAD_S_PER_RPM, m.ke * accel(i) / RAD_S_PER_RPM);
                let lag = q * slope / r;
                let transient = i - (v - e0) / r - lag;
                let decay = (-h / q).exp();
                let i_mean =
                    (v - e0 - slope * h / 2.0) / r + lag + transient * q / h * (1.0 - decay);
                i = (v - e0 - slope * h) / r + lag + transient * decay;
                omega = (omega + h * accel(i_mean)).max(0.0);
                let t_inf = m.ambient_c + m.r_th * i_mean * i_mean * r;
                temp = t_inf + (temp - t_inf) * (-h / m.tau_s).exp();
            }
        }
        let rpm = omega / RAD_S_PER_RPM;
        let ib = duty * i + ib_noise.sample(&mut rng);
        let code = (ib / AMPS_PER_CODE).round().clamp(0.0, 1023.0);
        let count =
            ((rpm + rpm_noise.sample(&mut rng)) / m.rpm_per_count).round().clamp(0.0, 255.0);
        out.push(Observation {
            seq: k,
            ib_a: code * AMPS_PER_CODE,
            pwm: duty,
            rpm: count * m.rpm_per_count,
        });
        // the next period's duty: the loop's integral action, then the PRBS
        if let Some(set) = d.setpoint(k as f64 * PERIOD_S) {
            base += (set - rpm) / set * PERIOD_S / d.loop_tau_s;
            base = base.clamp(d.prbs, 1.0 - d.prbs);
        }
        let sign = if rng.random::<bool>() { 1.0 } else { -1.0 };
        duty = byte(base + sign * d.prbs) / 255.0;
    }
    out
}

fn given(m: &Motor) -> Given {
    Given {
        v_supply: m.v_supply,
        ambient_c: m.ambient_c,
        period_s: PERIOD_S,
        pwm_min: 0.05,
        start_c: None,
    }
}

/// (mean rpm, mean ī) over the last minute of each set-point's hold.
fn plateaus(obs: &[Observation], d: &Duty) -> Vec<(f64, f64)> {
    let ends: Vec<f64> = d.setpoints.iter().skip(1).map(|(at, _)| *at).collect();
    let last = obs.len() as f64 * PERIOD_S;
    ends.into_iter()
        .chain([last])
        .map(|end| {
            let from = ((end - 60.0) / PERIOD_S) as usize;
            let to = (end / PERIOD_S) as usize;
            let sel: Vec<&Observation> = obs[from..to].iter().filter(|o| o.ib_a > 0.0).collect();
            let n = sel.len() as f64;
            (
                sel.iter().map(|o| o.rpm).sum::<f64>() / n,
                sel.iter().map(|o| o.ib_a / o.pwm).sum::<f64>() / n,
            )
        })
        .collect()
}

fn rel(x: f64, truth: f64) -> f64 {
    (x - truth) / truth
}

/// The acceptance: R₂₀ and K_E within 1 %, R_th and τ within 15 %;
/// the healthy current within 3 % at each set-point; the gate's limits over
/// every step seen; each error within 4 sd of its estimate.
fn assert_identifies(name: &str, m: &Motor, d: &Duty, obs: &[Observation], id: &Identified) {
    let errs = [
        ("R20", id.r20_ohm, m.r20_seen(), 0.01),
        ("K_E", id.ke_v_per_rpm, m.ke, 0.01),
        ("R_th", id.thermal_resistance_k_per_w, m.r_th, 0.15),
        ("tau", id.thermal_tau_s, m.tau_s, 0.15),
    ];
    println!(
        "{name}: rise {:.1} K, residual {:.4} V, {} frames, T0 {:.2} ± {:.2} °C",
        id.temperature_rise_k, id.residual_sd_v, id.frames_used, id.start_c.value, id.start_c.sd
    );
    let mut bad = Vec::new();
    for (what, est, truth, tol) in errs {
        let e = rel(est.value, truth);
        println!(
            "  {what}: {:.5} ± {:.5} (truth {truth}, error {:+.3} %, {:+.1} sd)",
            est.value,
            est.sd,
            100.0 * e,
            (est.value - truth) / est.sd
        );
        if e.abs() >= tol || (est.value - truth).abs() >= 4.0 * est.sd {
            bad.push(format!("{what} {est:?} vs {truth}"));
        }
    }
    for (rpm, i) in plateaus(obs, d) {
        let model = id.healthy.at(rpm, 0.0);
        println!(
            "  at {rpm:.0} rpm: ī {i:.4} A, model {model:.4} A ({:+.2} %)",
            100.0 * rel(model, i)
        );
        assert!(rel(model, i).abs() < 0.03, "{name}: at {rpm} rpm {model} vs {i}");
    }
    // The frames sample ī at the end of each period; the torque is ī's mean
    // over it, (v̄ − K_E ω(t))/R, which differs from the sample by about
    // K_E Δω / 2R: summed over a window, the samples' slope on dω/dt is
    // J/K_T less K_E·period/2R (R taken 5 % above R₂₀ for the heat).
    let s_per_krpm = 1000.0 * (m.j * RAD_S_PER_RPM / m.kt - m.ke * PERIOD_S / (2.1 * m.r20));
    println!(
        "  healthy {:?} ± {:?} (truth i0 {:.4}, per_krpm {:.4}, s_per_krpm {s_per_krpm:.4})",
        id.healthy,
        id.healthy_sd,
        m.steady_current(0.0),
        m.steady_current(1000.0) - m.steady_current(0.0),
    );
    assert!(rel(id.healthy.s_per_krpm, s_per_krpm).abs() < 0.1, "{name}: {:?}", id.healthy);
    let mut steps = [0.0f64; 3];
    for w in obs.windows(2) {
        steps[0] = steps[0].max((w[1].rpm - w[0].rpm).abs());
        steps[1] = steps[1].max((w[1].pwm - w[0].pwm).abs());
        steps[2] = steps[2].max((w[1].ib_a - w[0].ib_a).abs());
    }
    let limits = [id.gate_rpm_step, id.gate_pwm_step, id.gate_ib_step];
    println!(
        "  gate {limits:?} over steps {steps:?}; range {:.0}–{:.0} rpm",
        id.rpm_min, id.rpm_max
    );
    for (limit, step) in limits.into_iter().zip(steps) {
        // rounding up to two digits adds at most 10 % (and drops a last bit)
        assert!(
            limit >= 1.5 * step * (1.0 - 1e-9) && limit < 1.7 * step,
            "{name}: {limit} for {step}"
        );
    }
    let (lo, hi) = d
        .setpoints
        .iter()
        .fold((f64::INFINITY, 0.0f64), |(lo, hi), (_, r)| (lo.min(*r), hi.max(*r)));
    assert!(rel(id.rpm_min, lo).abs() < 0.02 && rel(id.rpm_max, hi).abs() < 0.02, "{name}: range");
    assert!(id.missing.is_empty(), "{name}: {:?}", id.missing);
    assert!(bad.is_empty(), "{name}: {bad:?}");
}

/// A small 12 V fan motor: light, fast to heat.
fn fan() -> Motor {
    Motor {
        r20: 4.0,
        ke: 0.005,
        kt: 0.005 / RAD_S_PER_RPM,
        j: 5e-5,
        coulomb: 0.005,
        viscous: 1e-4,
        load: 0.0,
        l_h: 5e-4,
        r_th: 25.0,
        tau_s: 80.0,
        v_supply: 12.0,
        supply_wander: (0.003, 60.0),
        ambient_c: 22.0,
        rpm_per_count: 8.0,
    }
}

/// A 48 V pump motor: low resistance, high viscous load, slow to heat.
fn pump() -> Motor {
    Motor {
        r20: 0.9,
        ke: 0.05,
        kt: 0.05 / RAD_S_PER_RPM,
        j: 0.01,
        coulomb: 0.3,
        viscous: 0.02,
        load: 0.0,
        l_h: 2e-4,
        r_th: 2.0,
        tau_s: 300.0,
        v_supply: 48.0,
        supply_wander: (0.003, 60.0),
        ambient_c: 30.0,
        rpm_per_count: 4.0,
    }
}

/// The paper's motor (its K_T, as the paper gives it) under a heavier load.
fn paper_loaded() -> Motor {
    Motor {
        r20: 2.08,
        ke: 0.0295,
        kt: 0.175,
        j: 3.4e-3,
        coulomb: 0.10,
        viscous: 2e-4,
        load: 0.2,
        // less than the paper's 6 mH: its L/R of 2.9 ms, 2 % of the
        // mechanical time constant, is a resistance the frames cannot tell
        // from R (see r20_seen) that also moves R_th and K_E by a few sd
        l_h: 1e-3,
        r_th: 6.0,
        tau_s: 150.0,
        v_supply: 24.0,
        supply_wander: (0.003, 60.0),
        ambient_c: 25.0,
        rpm_per_count: 4.0,
    }
}

#[test]
fn identifies_a_small_fan_motor_from_a_cold_start() {
    let (m, d) = (fan(), changing(&[1200.0, 1800.0, 1000.0, 1500.0, 1700.0], 240.0, 0.05));
    let obs = simulate(&m, &d, 1200.0, m.ambient_c, 1);
    assert_identifies("fan", &m, &d, &obs, &identify(&obs, &given(&m)));
}

#[test]
fn identifies_a_48_v_pump_motor_from_a_cold_start() {
    let (m, d) = (pump(), changing(&[400.0, 700.0, 300.0, 600.0], 300.0, 0.03));
    let obs = simulate(&m, &d, 1200.0, m.ambient_c, 2);
    assert_identifies("pump", &m, &d, &obs, &identify(&obs, &given(&m)));
}

#[test]
fn identifies_the_paper_motor_under_a_heavier_load_from_its_start_temperature() {
    let (m, d) = (paper_loaded(), changing(&[360.0, 250.0, 500.0, 320.0, 450.0], 240.0, 0.05));
    let obs = simulate(&m, &d, 1200.0, m.ambient_c, 3);
    let id = identify(&obs, &Given { start_c: Some(m.ambient_c), ..given(&m) });
    assert_identifies("paper, loaded, cold start given", &m, &d, &obs, &id);
    assert_eq!(id.start_c.sd, 0.0);
    // the load draws nearly the same current at every speed: with the heat
    // constant, the start temperature and R_th cannot be told apart
    let id = identify(&obs, &given(&m));
    let start = id.missing.iter().find(|m| matches!(m, Missing::StartTemperature { .. }));
    let text = start.unwrap_or_else(|| panic!("{:?}", id.missing)).to_string();
    println!("{text}");
    assert!(text.contains("start from cold and give the start temperature"), "{text}");
    let r20 = m.r20_seen();
    assert!(rel(id.r20_ohm.value, r20).abs() < 4.0 * id.r20_ohm.rel_sd(), "{:?}", id.r20_ohm);
}

#[test]
fn identifies_a_warm_start() {
    let (m, d) = (pump(), changing(&[400.0, 700.0, 300.0, 600.0, 350.0, 650.0], 300.0, 0.03));
    // warm from an earlier run: the winding cools, then heats again
    let obs = simulate(&m, &d, 1800.0, 55.0, 4);
    let id = identify(&obs, &given(&m));
    assert_identifies("pump, warm start", &m, &d, &obs, &id);
    assert!((id.start_c.value - 55.0).abs() < 3.0 * id.start_c.sd, "{:?}", id.start_c);
    // taken for a cold start, the run says otherwise
    let id = identify(&obs, &Given { start_c: Some(m.ambient_c), ..given(&m) });
    let mismatch = id.missing.iter().find(|m| matches!(m, Missing::StartMismatch { .. }));
    let text = mismatch.unwrap_or_else(|| panic!("{:?}", id.missing)).to_string();
    println!("{text}");
    assert!(text.starts_with("the winding did not start at the 30.0 °C given"), "{text}");
}

fn no_heating(id: &Identified) -> &Missing {
    id.missing
        .iter()
        .find(|m| matches!(m, Missing::NoHeating { .. }))
        .unwrap_or_else(|| panic!("no NoHeating in {:?}", id.missing))
}

#[test]
fn a_motor_that_barely_heats_says_so_and_how_long_to_run() {
    // the fan with almost no load: 0.1 A, the winding rises by 1 K
    let m = Motor { viscous: 1e-5, coulomb: 0.002, ..fan() };
    let d = changing(&[1200.0, 1800.0, 1000.0, 1500.0], 150.0, 0.05);
    let obs = simulate(&m, &d, 600.0, m.ambient_c, 6);
    let id = identify(&obs, &given(&m));
    let missing = no_heating(&id);
    println!("{missing}");
    let text = missing.to_string();
    assert!(text.starts_with("no heating: the winding's temperature moved"), "{text}");
    assert!(text.contains("run at least 3 τ") || text.contains("run from cold"), "{text}");
}

#[test]
fn a_warm_steady_state_at_one_speed_is_no_heating_and_one_speed() {
    let m = paper_loaded();
    let d = changing(&[400.0], 600.0, 0.05);
    // the winding already at its steady state for this duty
    let i = m.steady_current(400.0);
    let (mut t, mut r) = (m.ambient_c, m.r20);
    for _ in 0..50 {
        t = m.ambient_c + m.r_th * i * i * r;
        r = m.r_at(t);
    }
    let obs = simulate(&m, &d, 600.0, t, 7);
    let id = identify(&obs, &given(&m));
    for m in &id.missing {
        println!("{m}");
    }
    no_heating(&id);
    let one = id.missing.iter().find(|m| matches!(m, Missing::OneSpeed { .. })).unwrap();
    assert!(one.to_string().contains("known at 400 rpm only"), "{one}");
    // the current at that one speed is still known
    assert!(rel(id.healthy.at(400.0, 0.0), i).abs() < 0.03, "{:?} vs {i}", id.healthy);
    assert_eq!(id.healthy.per_krpm, 0.0);
}

#[test]
fn one_duty_without_a_prbs_cannot_separate_r_from_ke() {
    let m = pump();
    let d = Duty { setpoints: vec![], duty: 0.6, prbs: 0.0, ..changing(&[], 0.0, 0.0) };
    let obs = simulate(&m, &d, 300.0, 70.0, 8);
    let id = identify(&obs, &given(&m));
    for m in &id.missing {
        println!("{m}");
    }
    let ex = id.missing.iter().find(|m| matches!(m, Missing::NoExcitation { .. })).unwrap();
    assert!(ex.to_string().starts_with("too little excitation: ī varied by"), "{ex}");
    assert!(id.missing.iter().any(|m| matches!(m, Missing::OneSpeed { .. })), "{:?}", id.missing);
}

#[test]
fn a_short_run_is_too_few_frames() {
    let (m, d) = (fan(), changing(&[1200.0], 60.0, 0.05));
    let obs = simulate(&m, &d, 50.0, m.ambient_c, 9);
    let id = identify(&obs, &given(&m));
    assert_eq!(id.frames_used, 2500);
    assert!(matches!(id.missing[..], [Missing::TooFewFrames { used: 2500, needed: 3000, .. }]));
    assert!(id.r20_ohm.value.is_nan() && id.gate_rpm_step > 0.0, "{id:?}");
}
