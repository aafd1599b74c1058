//! [`identify`]: a motor's facts from the frames of a healthy run, with
//! their uncertainty, and what the run could not show ([`Missing`]): the
//! identification behind `fdi commission`. Offline code, not the frame
//! path: the run's [`Observation`]s and the facts that are given
//! ([`Given`]) in, an [`Identified`] out.
//!
//! Three least-squares fits:
//!
//! - **Electrical and thermal**, per frame (SPEC; [`crate::ThermalModel`]):
//!   ```text
//!   v̄ (1 + s_j) = R(T)·ī + K_E·ω,   v̄ = pwm·V_supply,   Σ_j s_j = 0
//!   R(T) = R₂₀ (1 + α (T − 20 °C)),  τ dT/dt = T_amb + R_th·ī²R(T) − T
//!   ```
//!   s_j is the bridge supply's relative gain over block j of [`GAIN_S`]:
//!   v̄ takes the supply as nominal, and its wander, a few 0.1 % of v̄, is
//!   several times as much of R ī when the back-EMF is most of v̄: it
//!   would otherwise look like heating. K_E is one constant, so each
//!   block's PRBS tells its gain from its R; Σ s_j = 0 makes the nominal
//!   supply the run's mean. A row has one gain column, so the blocks are
//!   eliminated one by one (the Schur complement of their diagonal): the
//!   fit stays O(frames) whatever the blocks.
//!   For a fixed τ the temperature is linear in the unknowns:
//!   T_k = T_amb + (T₀ − T_amb)·e_k + R_th·f_k, with e_k = e^(−t_k/τ) and
//!   f_k the first-order filter of the heat (exact per frame with the heat
//!   held), so v̄ = x₁·ī + x₂·f ī + x₃·e ī + K_E·ω − s_j v̄ is linear least
//!   squares in x₁ = R₂₀ (1 + α (T_amb − 20)), x₂ = R₂₀ α R_th,
//!   x₃ = R₂₀ α (T₀ − T_amb) (x₃ is known when [`Given::start_c`] is) and
//!   the gains. τ first minimises the residual: a log grid from 10 s to
//!   5 h, then golden section. The heat is R(T_k) times ī's mean square
//!   over the period (ī ramps from (v̄_k − K_E ω_{k−1})/R to the sample: a
//!   fast rotor's PRBS steps heat 8 % more than the samples show); R(T_k)
//!   and K_E come from an ordinary fit first, then from the previous pass.
//!   Then the estimate is by instrumental variables: ī instrumented by
//!   (v̄ − K_E ω̃)/R(T), ω by ω̃ = (ω_{k−1} + ω_{k+1})/2, which hold none of
//!   frame k's own noise and quantisation (least squares takes them as
//!   signal: with the gains only the PRBS's swings within each block are
//!   left to measure R by, and its τ is off by as much as a quarter), and
//!   τ moves by Gauss–Newton steps (∂v̂/∂τ as one more column) until the
//!   instrumental-variables estimate has none left.
//!   With the heat nearly constant, T₀ and R_th trade against each other
//!   (only the asymptote T_amb + R_th·P is seen): give `start_c` on a cold
//!   start, or vary the load.
//!   The winding's inductance is not identified, and cannot be from
//!   samples at the period's end: the sample lags (v̄ − K_E ω)/R by
//!   (L/R)(K_E/R)·dω/dt, and dω/dt = K_T (ī − ī_load(ω))/J is itself ī and
//!   ω, so the frames satisfy v̄ = (R − ε)·ī + (K_E + ε·dī_load/dω)·ω +
//!   ε·ī_load(0) exactly, ε/R = τ_e/τ_m = (L/R)/(J R/(K_E K_T)). R₂₀ is
//!   then low by τ_e/τ_m (1 % for an L/R of 1 ms and a mechanical time
//!   constant of 0.1 s): the resistance the estimator's RLS sees in the
//!   same frames.
//! - **The healthy current** ([`HealthyCurrent`]) over 1 s windows:
//!   mean ī = i₀ + i₁·ω̄/1000 + i₂·(Δω/Δt)/1000. The window's acceleration
//!   is the difference of the speeds at its ends, so the frame-to-frame
//!   steps telescope and the speed byte's quantisation counts once, and
//!   the mean current averages out the swings of the PRBS. It is fitted to
//!   the frames' ī, which is what the estimator compares with it (the
//!   samples' i₂ is J/K_T less about K_E·period/2R: a sample sees the end
//!   of each period's current, not its mean).
//! - **What the run saw**: the largest frame-to-frame steps (the gate's
//!   limits, with a margin) and the speeds held for 10 s (the operating
//!   range).
//!
//! Standard deviations: the residuals are correlated in time (the supply's
//! and the ambient's wander, a slow speed's quantisation), so σ²(ZᵀX)⁻¹
//! would flatter the fit. The covariance is the sandwich
//! (ZᵀX)⁻¹ (Σ_b s_b s_bᵀ) (ZᵀX)⁻ᵀ over [`BLOCKS`] contiguous blocks b of
//! the run (s_b = Σ_{k∈b} z_k e_k, Z the instruments with each gain
//! eliminated; Z = X for least squares): σ²(XᵀX)⁻¹ for white residuals,
//! larger as their correlation spans more of a block. τ's sd comes from
//! the same covariance with the model's derivative ∂v̂/∂τ as one more
//! column (Gauss–Newton at the optimum), R₂₀, R_th and T₀ from x by the
//! delta method. R₂₀ and K_E scale with the supply, whose run mean is
//! taken as the nominal: their sd also holds that mean's own sd, from the
//! gains' power at the lowest frequencies. They do not count the model's
//! own errors (the heat's ramp, a drifting ambient, the inductance).

use std::fmt;

use nalgebra::{DMatrix, DVector};

use crate::model::HealthyCurrent;
use crate::observation::Observation;
use crate::thermal::{COPPER_ALPHA_PER_K, heating_factor};

/// Contiguous blocks of the run the covariance is taken over (see the
/// module doc); a block is at least [`WINDOW_S`] long.
pub const BLOCKS: usize = 30;
/// s, the shortest run of usable frames that can be identified.
pub const MIN_RUN_S: f64 = 60.0;
/// K, the smallest excursion of the winding's fitted temperature from
/// which the thermal constants are taken as learned.
pub const MIN_RISE_K: f64 = 3.0;
/// Largest relative sd of R_th or τ that counts as identified.
pub const MAX_THERMAL_REL_SD: f64 = 0.2;
/// Largest relative sd of R (at the run's temperature) or K_E that counts
/// as identified: half the 1 % a commissioning must reach, so that an
/// error of 1 % is two sd.
pub const MAX_ELECTRICAL_REL_SD: f64 = 0.005;
/// s, the windows of the healthy-current fit and of the operating range.
pub const WINDOW_S: f64 = 1.0;
/// s, how long the speed must hold for a speed of the operating range.
pub const STEADY_S: f64 = 10.0;
/// Spread (max − min) of the 1 s mean speeds, relative to their mean,
/// within which the speed holds.
pub const STEADY_REL: f64 = 0.03;
/// Spread (sd) of the 1 s mean speeds, relative to their mean, below
/// which the run had one speed only.
pub const SPEED_SPREAD_REL: f64 = 0.03;
/// The gate's limits are the largest steps seen times this.
pub const GATE_MARGIN: f64 = 1.5;
/// Standard deviations by which the start temperature fitted from the run
/// may differ from the one given before that is [`Missing::StartMismatch`].
pub const START_MISMATCH_SD: f64 = 4.0;
/// s, the blocks over which the supply's relative gain is taken constant
/// (see the module doc): shorter than the supply's wander, long enough
/// for its PRBS to tell R from K_E within each.
pub const GAIN_S: f64 = 5.0;

/// s, the range of the thermal time constant searched.
const TAU_RANGE_S: (f64, f64) = (10.0, 18_000.0);
/// Points of the log grid over [`TAU_RANGE_S`] before the golden section
/// (a factor of 1.6 from one to the next).
const TAU_GRID: usize = 20;
/// Golden-section stop: the bracket's width in ln τ (0.1 %, a tenth of
/// τ's sd from a good run).
const TAU_TOLERANCE: f64 = 1e-3;
/// ln τ either side of the last optimum searched once the heat changed,
/// and the largest Gauss–Newton step of τ in ln τ.
const TAU_REFINE: f64 = 0.1;
/// Passes that recompute the heat ī²R(T_k) with the last fit's R(T_k).
const HEAT_PASSES: usize = 2;
/// Fourier frequencies (multiples of 1/run) of the supply's gains whose
/// power tells how far the run's mean supply may be from the nominal one
/// ([`supply_mean_sd`]).
const SUPPLY_FREQUENCIES: usize = 2;
/// Gauss–Newton steps at most from the least-squares τ to the
/// instrumental-variables one.
const IV_STEPS: usize = 20;
/// Columns at most: x₁, x₂, x₃, K_E and ∂v̂/∂τ.
const MAXP: usize = 5;

/// What is given, not identified.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Given {
    /// V, bridge supply voltage (`[motor] v_supply`).
    pub v_supply: f64,
    /// °C, ambient temperature (`[motor] ambient_c`).
    pub ambient_c: f64,
    /// s, the frame period (`[link] period_ms`).
    pub period_s: f64,
    /// Smallest duty for a frame to be used (`[estimator] pwm_min`).
    pub pwm_min: f64,
    /// °C, the winding's temperature at the first frame when it is known
    /// (a motor that stood still for hours: the ambient); `None` fits it.
    /// A start the run contradicts is [`Missing::StartMismatch`].
    pub start_c: Option<f64>,
}

/// A value with its standard deviation (∞ when the run could not tell).
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Uncertain {
    /// The estimate.
    pub value: f64,
    /// Its standard deviation, in the value's unit.
    pub sd: f64,
}

impl Uncertain {
    /// Nothing known.
    pub const UNKNOWN: Self = Self { value: f64::NAN, sd: f64::INFINITY };

    /// sd / |value|.
    pub fn rel_sd(&self) -> f64 {
        self.sd / self.value.abs()
    }
}

/// What could not be identified, and what to do about it; `Display` says
/// it in one sentence.
#[derive(Debug, Clone, PartialEq)]
pub enum Missing {
    /// Too few usable frames (pwm ≥ pwm_min and a bridge current): nothing
    /// else is identified.
    TooFewFrames {
        /// Usable frames.
        used: u64,
        /// Usable frames needed ([`MIN_RUN_S`]).
        needed: u64,
        /// s, the frame period.
        period_s: f64,
    },
    /// The winding did not heat enough to learn R_th and τ.
    NoHeating {
        /// K, the fitted temperature's excursion over the run.
        rise_k: f64,
        /// R_th's relative sd.
        r_th_rel_sd: f64,
        /// τ's relative sd.
        tau_rel_sd: f64,
        /// s, τ as fitted.
        tau_s: f64,
        /// s, the run's length.
        run_s: f64,
    },
    /// The current and the speed moved too little to separate R from K_E.
    NoExcitation {
        /// sd of ī about its mean, relative to the mean.
        i_rel_spread: f64,
        /// Relative sd of R at the run's temperature.
        r_rel_sd: f64,
        /// Relative sd of K_E.
        ke_rel_sd: f64,
    },
    /// R₂₀ is not known to [`MAX_ELECTRICAL_REL_SD`] though R at the run's
    /// temperature is: with the heat nearly constant, the start temperature
    /// and R_th trade against each other, and with them the temperature
    /// that R is referred from.
    StartTemperature {
        /// R₂₀'s relative sd.
        r20_rel_sd: f64,
        /// °C, the start temperature, fitted (sd 0 when given).
        start: Uncertain,
    },
    /// The start temperature given ([`Given::start_c`]) is not the one the
    /// run shows: fitted from the run instead, the winding started
    /// elsewhere, by more than [`START_MISMATCH_SD`] sd (the motor was not
    /// cold, or the ambient is not `ambient_c`).
    StartMismatch {
        /// °C, the start temperature given.
        given_c: f64,
        /// °C, the start temperature fitted from the run.
        fitted: Uncertain,
    },
    /// The speed never changed: the healthy current's speed slope is not
    /// known (it is 0 in [`Identified::healthy`], i₀ the current at `rpm`).
    OneSpeed {
        /// rpm, the run's one speed.
        rpm: f64,
    },
}

impl fmt::Display for Missing {
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        match *self {
            Self::TooFewFrames { used, needed, period_s } => write!(
                f,
                "too few frames: {used} usable ({:.1} s of motor time with pwm ≥ pwm_min and a \
                 bridge current), at least {needed} ({:.0} s) needed: is the line down or the \
                 motor stopped?",
                used as f64 * period_s,
                needed as f64 * period_s
            ),
            Self::NoHeating { rise_k, r_th_rel_sd, tau_rel_sd, tau_s, run_s } => {
                write!(
                    f,
                    "no heating: the winding's temperature moved {rise_k:.1} K over the run \
                     (R_th ± {:.0} %, τ ± {:.0} %), too little to learn its thermal constants; ",
                    100.0 * r_th_rel_sd,
                    100.0 * tau_rel_sd
                )?;
                let tau_known = tau_rel_sd < 0.5 && tau_s < TAU_RANGE_S.1 * 0.9;
                if tau_known && 3.0 * tau_s > run_s {
                    write!(
                        f,
                        "run at least 3 τ ≈ {:.0} s from cold, or at a heavier duty",
                        3.0 * tau_s
                    )
                } else if tau_known {
                    write!(
                        f,
                        "run from cold (at least 3 τ ≈ {:.0} s) or at a heavier duty",
                        3.0 * tau_s
                    )
                } else {
                    write!(
                        f,
                        "run from cold for at least 3 thermal time constants (longer than this \
                         run's {run_s:.0} s), or at a heavier duty"
                    )
                }
            }
            Self::NoExcitation { i_rel_spread, r_rel_sd, ke_rel_sd } => write!(
                f,
                "too little excitation: ī varied by {:.1} % about its mean, too little to \
                 separate R from K_E (R ± {:.2} %, K_E ± {:.2} %); run with the PRBS on the duty \
                 or at several speeds",
                100.0 * i_rel_spread,
                100.0 * r_rel_sd,
                100.0 * ke_rel_sd
            ),
            Self::StartTemperature { r20_rel_sd, start } if start.sd > 0.0 => write!(
                f,
                "R₂₀ not referred to 20 °C (± {:.1} %): the winding's start temperature \
                 ({:.1} ± {:.1} °C) and its thermal resistance cannot be told apart, the heat \
                 hardly changed; start from cold and give the start temperature, or change the \
                 load during the run",
                100.0 * r20_rel_sd,
                start.value,
                start.sd
            ),
            Self::StartTemperature { r20_rel_sd, .. } => write!(
                f,
                "R₂₀ not referred to 20 °C (± {:.1} %): the run's temperatures do not pin the \
                 winding's thermal constants; run longer, or change the load during the run",
                100.0 * r20_rel_sd
            ),
            Self::StartMismatch { given_c, fitted } => write!(
                f,
                "the winding did not start at the {given_c:.1} °C given: the run says \
                 {:.1} ± {:.1} °C; give the start temperature only when the motor stood still \
                 for hours at the ambient given, or leave it out",
                fitted.value, fitted.sd
            ),
            Self::OneSpeed { rpm } => write!(
                f,
                "only one speed: the healthy current is known at {rpm:.0} rpm only; change the \
                 speed set-point during the run to learn how it depends on speed"
            ),
        }
    }
}

/// A motor's facts as identified from a healthy run.
#[derive(Debug, Clone, PartialEq)]
pub struct Identified {
    /// Ω, the winding's resistance at 20 °C (`[motor] coil_r20_ohm`).
    pub r20_ohm: Uncertain,
    /// V/rpm, the back-EMF constant (`[motor] ke_nominal_v_per_rpm`).
    pub ke_v_per_rpm: Uncertain,
    /// K/W, winding to ambient (`[motor] thermal_resistance_k_per_w`).
    pub thermal_resistance_k_per_w: Uncertain,
    /// s, the winding's thermal time constant (`[motor] thermal_tau_s`).
    pub thermal_tau_s: Uncertain,
    /// °C, the winding's temperature at the first frame (sd 0 when given).
    pub start_c: Uncertain,
    /// K, the fitted winding temperature's excursion (max − min) over the
    /// run: what the thermal constants were learned from.
    pub temperature_rise_k: f64,
    /// The healthy mean current's model (`[motor] healthy_current_*`).
    pub healthy: HealthyCurrent,
    /// sd of `healthy`'s i₀ (A), per_krpm and s_per_krpm, in their units.
    pub healthy_sd: [f64; 3],
    /// A, the mean ī over the run's usable frames.
    pub i_healthy_a: f64,
    /// rpm, the lowest speed held for [`STEADY_S`] (the lowest 1 s mean
    /// speed if none was held).
    pub rpm_min: f64,
    /// rpm, the highest speed held for [`STEADY_S`].
    pub rpm_max: f64,
    /// rpm per frame, the largest speed step seen times [`GATE_MARGIN`],
    /// rounded up to two digits (`[estimator] gate_rpm_step`; 0, the test
    /// off, when the speed never moved).
    pub gate_rpm_step: f64,
    /// Duty per frame, likewise (`[estimator] gate_pwm_step`).
    pub gate_pwm_step: f64,
    /// A per frame, likewise (`[estimator] gate_ib_step`).
    pub gate_ib_step: f64,
    /// Frames given.
    pub frames_seen: u64,
    /// Frames used (pwm ≥ pwm_min and a bridge current).
    pub frames_used: u64,
    /// s, from the first frame to the last (by sequence number).
    pub run_s: f64,
    /// V, sd of the electrical fit's residual.
    pub residual_sd_v: f64,
    /// What the run could not show; empty when everything was identified.
    pub missing: Vec<Missing>,
}

/// Identifies the motor behind `obs`, the frames of a healthy run in the
/// order received (see the module doc). Never fails: what it could not
/// identify is in [`Identified::missing`], and its values are then NaN or
/// carry an infinite or large sd.
pub fn identify(obs: &[Observation], given: &Given) -> Identified {
    let fr = Frames::new(obs, given);
    let per_s = (WINDOW_S / given.period_s).round().max(1.0) as usize;
    let [gate_rpm_step, gate_pwm_step, gate_ib_step] = gate_steps(obs, given);
    let needed = (MIN_RUN_S / given.period_s).ceil() as u64;
    let mut out = Identified {
        r20_ohm: Uncertain::UNKNOWN,
        ke_v_per_rpm: Uncertain::UNKNOWN,
        thermal_resistance_k_per_w: Uncertain::UNKNOWN,
        thermal_tau_s: Uncertain::UNKNOWN,
        start_c: Uncertain::UNKNOWN,
        temperature_rise_k: f64::NAN,
        healthy: HealthyCurrent { i0_a: f64::NAN, per_krpm: f64::NAN, s_per_krpm: f64::NAN },
        healthy_sd: [f64::INFINITY; 3],
        i_healthy_a: fr.i_mean(),
        rpm_min: f64::NAN,
        rpm_max: f64::NAN,
        gate_rpm_step,
        gate_pwm_step,
        gate_ib_step,
        frames_seen: obs.len() as u64,
        frames_used: fr.used as u64,
        run_s: fr.t.last().copied().unwrap_or(0.0),
        residual_sd_v: f64::NAN,
        missing: Vec::new(),
    };
    if (fr.used as u64) < needed {
        out.missing.push(Missing::TooFewFrames {
            used: fr.used as u64,
            needed,
            period_s: given.period_s,
        });
        return out;
    }
    let block = per_s.max(fr.used / BLOCKS);
    if let Some(el) = electrical(&fr, given, block) {
        out.r20_ohm = el.r20;
        out.ke_v_per_rpm = el.ke;
        out.thermal_resistance_k_per_w = el.r_th;
        out.thermal_tau_s = el.tau;
        out.start_c = el.start;
        out.temperature_rise_k = el.rise_k;
        out.residual_sd_v = el.residual_sd;
        if let Some(m) = heating_missing(&el, out.run_s) {
            out.missing.push(m);
        }
        let (r_rel, ke_rel) = (el.r_run.rel_sd(), el.ke.rel_sd());
        if !(known_to(r_rel, MAX_ELECTRICAL_REL_SD) && known_to(ke_rel, MAX_ELECTRICAL_REL_SD)) {
            out.missing.push(Missing::NoExcitation {
                i_rel_spread: fr.i_rel_spread(),
                r_rel_sd: r_rel,
                ke_rel_sd: ke_rel,
            });
        } else if !known_to(el.r20.rel_sd(), MAX_ELECTRICAL_REL_SD) {
            out.missing
                .push(Missing::StartTemperature { r20_rel_sd: el.r20.rel_sd(), start: el.start });
        }
        out.missing.extend(start_mismatch(&fr, given, block));
    } else {
        out.missing.push(Missing::NoExcitation {
            i_rel_spread: fr.i_rel_spread(),
            r_rel_sd: f64::INFINITY,
            ke_rel_sd: f64::INFINITY,
        });
    }
    let win = windows(&fr, per_s);
    let (healthy, healthy_sd, one_speed) = healthy_fit(&win);
    out.healthy = healthy;
    out.healthy_sd = healthy_sd;
    out.missing.extend(one_speed);
    (out.rpm_min, out.rpm_max) = operating_range(&win, (STEADY_S / WINDOW_S) as usize);
    out
}

/// Whether a relative sd is within `limit` (not when it is NaN).
fn known_to(rel_sd: f64, limit: f64) -> bool {
    rel_sd <= limit
}

/// StartMismatch when a start temperature is given and the fit without it
/// puts the start elsewhere by more than [`START_MISMATCH_SD`] of its sd.
fn start_mismatch(fr: &Frames, given: &Given, block: usize) -> Option<Missing> {
    let given_c = given.start_c?;
    let fitted = electrical(fr, &Given { start_c: None, ..*given }, block)?.start;
    ((fitted.value - given_c).abs() > START_MISMATCH_SD * fitted.sd)
        .then_some(Missing::StartMismatch { given_c, fitted })
}

/// NoHeating when the winding's temperature barely moved or R_th or τ is
/// not known to [`MAX_THERMAL_REL_SD`].
fn heating_missing(el: &Electrical, run_s: f64) -> Option<Missing> {
    let (r_th_rel_sd, tau_rel_sd) = (el.r_th.rel_sd(), el.tau.rel_sd());
    let heated = el.rise_k >= MIN_RISE_K
        && el.r_th.value > 0.0
        && known_to(r_th_rel_sd, MAX_THERMAL_REL_SD)
        && known_to(tau_rel_sd, MAX_THERMAL_REL_SD);
    (!heated).then_some(Missing::NoHeating {
        rise_k: el.rise_k,
        r_th_rel_sd,
        tau_rel_sd,
        tau_s: el.tau.value,
        run_s,
    })
}

/// The run as columns, one entry per frame.
struct Frames {
    /// s since the first frame (by sequence number).
    t: Vec<f64>,
    /// s since the frame before.
    dt: Vec<f64>,
    /// ī = i_b/pwm (A); NaN where the frame is not usable.
    i: Vec<f64>,
    /// ω (rpm).
    w: Vec<f64>,
    /// v̄ = pwm·V_supply (V).
    v: Vec<f64>,
    /// ī² of the sample (A²): 0 without current.
    i2: Vec<f64>,
    /// ω_k − ω_{k−1} (rpm) when frame k follows k − 1, else 0.
    dw: Vec<f64>,
    /// (ω_{k−1} + ω_{k+1})/2 (rpm) when the three frames follow each other,
    /// else ω_k: the speed without frame k's own noise and quantisation.
    w_around: Vec<f64>,
    /// The frame's block of the supply's gain: ⌊t / [`GAIN_S`]⌋.
    gain: Vec<usize>,
    /// Usable frames.
    used: usize,
}

impl Frames {
    fn new(obs: &[Observation], given: &Given) -> Self {
        let n = obs.len();
        let mut fr = Self {
            t: Vec::with_capacity(n),
            dt: Vec::with_capacity(n),
            i: Vec::with_capacity(n),
            w: Vec::with_capacity(n),
            v: Vec::with_capacity(n),
            i2: Vec::with_capacity(n),
            dw: Vec::with_capacity(n),
            w_around: Vec::new(),
            gain: Vec::with_capacity(n),
            used: 0,
        };
        let mut t = 0.0;
        for (k, o) in obs.iter().enumerate() {
            // a lost frame leaves a gap in the sequence numbers; a repeated
            // or reordered one counts as one period
            let periods = if k == 0 { 0 } else { o.seq.saturating_sub(obs[k - 1].seq).max(1) };
            let dt = periods as f64 * given.period_s;
            t += dt;
            let driven = o.pwm >= given.pwm_min && o.pwm > 0.0;
            let i = o.ib_a / o.pwm;
            let usable = driven && o.ib_a > 0.0 && i.is_finite() && o.rpm.is_finite();
            fr.t.push(t);
            fr.dt.push(dt);
            fr.i.push(if usable { i } else { f64::NAN });
            fr.w.push(if o.rpm.is_finite() { o.rpm } else { 0.0 });
            fr.v.push(o.pwm * given.v_supply);
            fr.i2.push(if o.pwm > 0.0 && o.ib_a > 0.0 && i.is_finite() { i * i } else { 0.0 });
            let dw = if periods == 1 { o.rpm - obs[k - 1].rpm } else { 0.0 };
            fr.dw.push(if dw.is_finite() { dw } else { 0.0 });
            fr.gain.push((t / GAIN_S) as usize);
            fr.used += usize::from(usable);
        }
        let follows = |k: usize| fr.dt[k] == given.period_s;
        fr.w_around = (0..n)
            .map(|k| {
                let steady = k > 0 && k + 1 < n && follows(k) && follows(k + 1);
                if steady { 0.5 * (fr.w[k - 1] + fr.w[k + 1]) } else { fr.w[k] }
            })
            .collect();
        fr
    }

    fn usable(&self) -> impl Iterator<Item = f64> + '_ {
        self.i.iter().copied().filter(|i| i.is_finite())
    }

    fn i_mean(&self) -> f64 {
        self.usable().sum::<f64>() / self.used as f64
    }

    fn i_rel_spread(&self) -> f64 {
        let m = self.i_mean();
        (self.usable().map(|i| (i - m).powi(2)).sum::<f64>() / self.used as f64).sqrt() / m
    }
}

/// The thermal filter at frame k for one τ: f_k (W, the heat filtered),
/// e_k = e^(−t_k/τ), and their derivatives in τ.
#[derive(Debug, Clone, Copy)]
struct Thermal {
    f: f64,
    e: f64,
    df: f64,
    de: f64,
}

/// Walks the thermal filter of `heat` (W per frame) for `tau` over every
/// frame.
fn walk(fr: &Frames, heat: &[f64], tau: f64, mut visit: impl FnMut(usize, Thermal)) {
    let (mut f, mut df, mut e) = (0.0, 0.0, 1.0);
    let (mut last_dt, mut a) = (f64::NAN, 1.0);
    for (k, ((&dt, &t), &heat)) in fr.dt.iter().zip(&fr.t).zip(heat).enumerate() {
        if k > 0 {
            if dt != last_dt {
                a = (-dt / tau).exp();
                last_dt = dt;
            }
            let da = a * dt / (tau * tau);
            // f_k = a f_{k−1} + (1 − a) P_k: the exact first-order step with the heat held
            df = a * df + da * (f - heat);
            f = a * f + (1.0 - a) * heat;
            e *= a;
        }
        visit(k, Thermal { f, e, df, de: e * t / (tau * tau) });
    }
}

/// The electrical fit's columns: [ī, f ī, e ī, ω], or [ī (1 + k₀ e), f ī, ω]
/// when the start temperature is known (x₃ = x₁ k₀, k₀ = α (T₀ − T_amb) /
/// (1 + α (T_amb − 20))).
#[derive(Debug, Clone, Copy)]
struct Layout {
    k0: Option<f64>,
}

impl Layout {
    /// Linear parameters.
    fn p(self) -> usize {
        if self.k0.is_some() { 3 } else { 4 }
    }

    fn ke(self) -> usize {
        self.p() - 1
    }

    fn row(self, i: f64, w: f64, th: Thermal) -> [f64; MAXP] {
        match self.k0 {
            Some(k0) => [i * (1.0 + k0 * th.e), th.f * i, w, 0.0, 0.0],
            None => [i, th.f * i, th.e * i, w, 0.0],
        }
    }

    /// x₃ of `x`.
    fn x3(self, x: &DVector<f64>) -> f64 {
        match self.k0 {
            Some(k0) => x[0] * k0,
            None => x[2],
        }
    }

    /// R(T_k) = x₁ + x₂ f_k + x₃ e_k and its gradient in (x, τ).
    fn r_and_grad(self, x: &DVector<f64>, th: Thermal) -> (f64, [f64; MAXP]) {
        let x3 = self.x3(x);
        let r = x[0] + x[1] * th.f + x3 * th.e;
        let dtau = x[1] * th.df + x3 * th.de;
        let g = match self.k0 {
            Some(k0) => [1.0 + k0 * th.e, th.f, 0.0, dtau, 0.0],
            None => [1.0, th.f, th.e, 0.0, dtau],
        };
        (r, g)
    }
}

/// One block's sums for its supply-gain column c = −y: Σc², Σ x c, Σ z c
/// and Σ c y.
#[derive(Debug, Clone, Copy, Default)]
struct GainSums {
    d: f64,
    ux: [f64; MAXP],
    uz: [f64; MAXP],
    beta: f64,
}

/// The moments of a fit of `y` on up to [`MAXP`] regressors x with
/// instruments z (z = x: least squares), and, for rows given a block, one
/// more column per block: the supply's relative gain s_j, whose column is
/// −y in block j, with Σ_j s_j = 0 (the supply's mean is the nominal one).
/// A row has one gain column only, so the blocks are eliminated one by one
/// (the Schur complement of their diagonal) and the system solved is the
/// p columns' and the constraint's: O(rows·p²), whatever the blocks.
#[derive(Debug, Clone)]
struct Moments {
    p: usize,
    zx: [[f64; MAXP]; MAXP],
    zy: [f64; MAXP],
    yy: f64,
    xx: [f64; MAXP],
    zz: [f64; MAXP],
    gains: Vec<GainSums>,
}

/// A solution of [`Moments`].
#[derive(Debug, Clone)]
struct Solution {
    /// The p parameters.
    theta: DVector<f64>,
    /// Each block's gain s_j (NaN for a block without rows).
    gains: Vec<f64>,
    /// The inverse of the reduced system (p columns and the constraint's
    /// multiplier, when there are gains), for the covariance.
    inv: DMatrix<f64>,
}

impl Moments {
    fn new(p: usize) -> Self {
        Self {
            p,
            zx: [[0.0; MAXP]; MAXP],
            zy: [0.0; MAXP],
            yy: 0.0,
            xx: [0.0; MAXP],
            zz: [0.0; MAXP],
            gains: Vec::new(),
        }
    }

    fn add(&mut self, x: &[f64; MAXP], z: &[f64; MAXP], y: f64, gain: Option<usize>) {
        let p = self.p;
        for r in 0..p {
            self.zy[r] += z[r] * y;
            self.xx[r] += x[r] * x[r];
            self.zz[r] += z[r] * z[r];
            for (zx, x) in self.zx[r].iter_mut().zip(&x[..p]) {
                *zx += z[r] * x;
            }
        }
        self.yy += y * y;
        if let Some(j) = gain {
            if self.gains.len() <= j {
                self.gains.resize(j + 1, GainSums::default());
            }
            let (g, c) = (&mut self.gains[j], -y);
            g.d += c * c;
            g.beta += c * y;
            for r in 0..p {
                g.ux[r] += x[r] * c;
                g.uz[r] += z[r] * c;
            }
        }
    }

    /// The parameters; `None` when the columns cannot be separated. With
    /// gains, block j's s_j = (β_j − u_jᵀθ − λ)/D_j is eliminated into
    /// (ZᵀX − Σ u_z u_xᵀ/D) θ − (Σ u_z/D) λ = Zᵀy − Σ u_z β/D and
    /// −(Σ u_xᵀ/D) θ − (Σ 1/D) λ = −Σ β/D. Solved with the columns scaled
    /// to unit norm, so that volts, amperes and rpm meet as equals.
    fn solve(&self) -> Option<Solution> {
        let p = self.p;
        let blocks = || self.gains.iter().filter(|g| g.d > 0.0);
        let q = p + usize::from(blocks().next().is_some());
        let mut m = DMatrix::from_fn(q, q, |r, c| if r < p && c < p { self.zx[r][c] } else { 0.0 });
        let mut rhs = DVector::from_fn(q, |r, _| if r < p { self.zy[r] } else { 0.0 });
        for g in blocks() {
            for r in 0..p {
                for c in 0..p {
                    m[(r, c)] -= g.uz[r] * g.ux[c] / g.d;
                }
                m[(r, p)] -= g.uz[r] / g.d;
                m[(p, r)] -= g.ux[r] / g.d;
                rhs[r] -= g.uz[r] * g.beta / g.d;
            }
            m[(p, p)] -= 1.0 / g.d;
            rhs[p] -= g.beta / g.d;
        }
        let lambda_scale = if q > p { (-m[(p, p)]).sqrt() } else { 1.0 };
        let scale =
            |norms: &[f64; MAXP], r: usize| if r < p { norms[r].sqrt() } else { lambda_scale };
        let (sr, sc): (Vec<f64>, Vec<f64>) =
            (0..q).map(|r| (scale(&self.zz, r), scale(&self.xx, r))).unzip();
        if sr.iter().chain(&sc).any(|s| !(*s > 0.0 && s.is_finite())) {
            return None;
        }
        let scaled = DMatrix::from_fn(q, q, |r, c| m[(r, c)] / (sr[r] * sc[c]));
        let inv_s = scaled.try_inverse()?;
        let inv = DMatrix::from_fn(q, q, |r, c| inv_s[(r, c)] / (sc[r] * sr[c]));
        let sol = &inv * rhs;
        if !sol.iter().all(|x| x.is_finite()) {
            return None;
        }
        let theta = DVector::from_fn(p, |r, _| sol[r]);
        let lambda = if q > p { sol[p] } else { 0.0 };
        let gains = self
            .gains
            .iter()
            .map(|g| {
                let ux: f64 = (0..p).map(|r| g.ux[r] * theta[r]).sum();
                if g.d > 0.0 { (g.beta - ux - lambda) / g.d } else { f64::NAN }
            })
            .collect();
        Some(Solution { theta, gains, inv })
    }

    /// The residual sum of squares of a least-squares `sol` (z = x):
    /// yᵀy − θᵀXᵀy − Σ_j s_j β_j at the constrained optimum.
    fn rss(&self, sol: &Solution) -> f64 {
        let fitted: f64 = (0..self.p).map(|r| sol.theta[r] * self.zy[r]).sum();
        let gained: f64 = self
            .gains
            .iter()
            .zip(&sol.gains)
            .filter(|(g, _)| g.d > 0.0)
            .map(|(g, s)| g.beta * s)
            .sum();
        (self.yy - fitted - gained).max(0.0)
    }
}

/// A fit with its block-sandwich covariance.
#[derive(Debug, Clone)]
struct Fit {
    theta: DVector<f64>,
    cov: DMatrix<f64>,
    rss: f64,
    /// The gains s_j (empty without them; NaN for a block without rows).
    gains: Vec<f64>,
}

/// Least squares of `y` on the first `p` entries of the rows `x`, or with
/// instruments `z` the estimate (ZᵀX)⁻¹ Zᵀy, with a supply gain per block
/// of `gain` (see [`Moments`]) when given, and the covariance
/// (ZᵀX)⁻¹ (Σ_b s_b s_bᵀ) (ZᵀX)⁻ᵀ over contiguous blocks of `block` rows
/// (s_b = Σ_{k∈b} ξ_k e_k, ξ_k = z_k or, with gains, the instrument with
/// its block's gain eliminated), times B/(B − p) for B blocks.
fn robust_fit(
    x: &[[f64; MAXP]],
    z: Option<&[[f64; MAXP]]>,
    y: &[f64],
    p: usize,
    block: usize,
    gain: Option<&[usize]>,
) -> Option<Fit> {
    let z = z.unwrap_or(x);
    let mut mo = Moments::new(p);
    for (k, ((xk, zk), yk)) in x.iter().zip(z).zip(y).enumerate() {
        mo.add(xk, zk, *yk, gain.map(|g| g[k]));
    }
    let sol = mo.solve()?;
    let q = sol.inv.nrows();
    let mut meat = DMatrix::<f64>::zeros(q, q);
    let mut s = DVector::<f64>::zeros(q);
    let (mut rss, mut blocks) = (0.0, 0usize);
    let block = block.max(1);
    for (k, ((xk, zk), yk)) in x.iter().zip(z).zip(y).enumerate() {
        let mut e = yk - (0..p).map(|r| xk[r] * sol.theta[r]).sum::<f64>();
        // ξ_k = [z_k; 0] + [u_z; 1]·y_k/D_j: frame k's moment and its share
        // of its block's gain
        let mut xi = DVector::from_fn(q, |r, _| if r < p { zk[r] } else { 0.0 });
        if let Some(j) = gain.map(|g| g[k]) {
            let g = &mo.gains[j];
            e += yk * sol.gains[j];
            for r in 0..p {
                xi[r] += g.uz[r] * yk / g.d;
            }
            xi[p] = yk / g.d;
        }
        rss += e * e;
        s += xi * e;
        if (k + 1) % block == 0 || k + 1 == x.len() {
            meat += &s * s.transpose();
            s.fill(0.0);
            blocks += 1;
        }
    }
    let small_sample = blocks as f64 / blocks.saturating_sub(p).max(1) as f64;
    let cov_q = &sol.inv * meat * sol.inv.transpose() * small_sample;
    let cov = DMatrix::from_fn(p, p, |r, c| cov_q[(r, c)]);
    Some(Fit { theta: sol.theta, cov, rss, gains: sol.gains })
}

/// sd of gᵀp for the covariance `cov` of p.
fn sd_along(g: &[f64], cov: &DMatrix<f64>) -> f64 {
    let mut v = 0.0;
    for (r, gr) in g.iter().enumerate().take(cov.nrows()) {
        for (c, gc) in g.iter().enumerate().take(cov.ncols()) {
            v += gr * gc * cov[(r, c)];
        }
    }
    v.max(0.0).sqrt()
}

/// The electrical and thermal identification.
#[derive(Debug, Clone, Copy)]
struct Electrical {
    r20: Uncertain,
    ke: Uncertain,
    r_th: Uncertain,
    tau: Uncertain,
    start: Uncertain,
    /// R at the run's mean temperature: what R₂₀ would be without the
    /// thermal model.
    r_run: Uncertain,
    rise_k: f64,
    residual_sd: f64,
}

/// The least-squares moments of the electrical fit at `tau`.
fn moments_at(fr: &Frames, heat: &[f64], tau: f64, layout: Layout) -> Moments {
    let mut mo = Moments::new(layout.p());
    walk(fr, heat, tau, |k, th| {
        if fr.i[k].is_finite() {
            let row = layout.row(fr.i[k], fr.w[k], th);
            mo.add(&row, &row, fr.v[k], Some(fr.gain[k]));
        }
    });
    mo
}

fn rss_at(fr: &Frames, heat: &[f64], ln_tau: f64, layout: Layout) -> f64 {
    let mo = moments_at(fr, heat, ln_tau.exp(), layout);
    mo.solve().map_or(f64::INFINITY, |sol| mo.rss(&sol))
}

/// Golden-section minimum of `f` in [lo, hi].
fn golden(mut lo: f64, mut hi: f64, f: impl Fn(f64) -> f64) -> f64 {
    let g = (5f64.sqrt() - 1.0) / 2.0;
    let (mut x1, mut x2) = (hi - g * (hi - lo), lo + g * (hi - lo));
    let (mut f1, mut f2) = (f(x1), f(x2));
    while hi - lo > TAU_TOLERANCE {
        if f1 <= f2 {
            (hi, x2, f2) = (x2, x1, f1);
            x1 = hi - g * (hi - lo);
            f1 = f(x1);
        } else {
            (lo, x1, f1) = (x1, x2, f2);
            x2 = lo + g * (hi - lo);
            f2 = f(x2);
        }
    }
    if f1 <= f2 { x1 } else { x2 }
}

/// ln τ of the least residual near `ln_tau` (± [`TAU_REFINE`]), after the
/// heat changed a little.
fn refine_tau(fr: &Frames, heat: &[f64], layout: Layout, ln_tau: f64) -> f64 {
    let (lo, hi) = (TAU_RANGE_S.0.ln(), TAU_RANGE_S.1.ln());
    let (a, b) = ((ln_tau - TAU_REFINE).max(lo), (ln_tau + TAU_REFINE).min(hi));
    golden(a, b, |x| rss_at(fr, heat, x, layout))
}

/// ln τ of the least residual: the log grid over [`TAU_RANGE_S`], then the
/// golden section between the best point's neighbours.
fn search_tau(fr: &Frames, heat: &[f64], layout: Layout) -> f64 {
    let (lo, hi) = (TAU_RANGE_S.0.ln(), TAU_RANGE_S.1.ln());
    let step = (hi - lo) / (TAU_GRID - 1) as f64;
    let best = (0..TAU_GRID)
        .map(|j| (j, rss_at(fr, heat, lo + step * j as f64, layout)))
        .min_by(|a, b| a.1.total_cmp(&b.1))
        .map_or(0, |(j, _)| j);
    let at = |j: usize| lo + step * j as f64;
    golden(at(best.saturating_sub(1)), at((best + 1).min(TAU_GRID - 1)), |x| {
        rss_at(fr, heat, x, layout)
    })
}

/// R and K_E of the ordinary fit v̄ (1 + s_j) = R ī + K_E ω (the first
/// pass's heat).
fn ordinary(fr: &Frames) -> Option<(f64, f64)> {
    let mut mo = Moments::new(2);
    for k in 0..fr.t.len() {
        if fr.i[k].is_finite() {
            let row = [fr.i[k], fr.w[k], 0.0, 0.0, 0.0];
            mo.add(&row, &row, fr.v[k], Some(fr.gain[k]));
        }
    }
    mo.solve().map(|sol| (sol.theta[0], sol.theta[1])).filter(|(r, _)| *r > 0.0)
}

/// The heat of each frame (W): R_k times the mean of ī² over the period
/// that ends with it. ī moves within the period as the speed does, from
/// (v̄_k − K_E ω_{k−1})/R_k at its start to the sample's ī_k; as a linear
/// ramp from a to b its mean square is (a² + ab + b²)/3. With fast
/// mechanics the PRBS's current steps heat more than the samples show.
fn heat_of(fr: &Frames, r: &[f64], ke: f64) -> Vec<f64> {
    (0..fr.t.len())
        .map(|k| {
            // a fit wild enough to make R(T) ≤ 0 somewhere heats nothing there
            let r = r[k].max(0.0);
            let b = fr.i[k];
            if b.is_finite() && r > 0.0 {
                let a = b + ke * fr.dw[k] / r;
                r * (a * a + a * b + b * b) / 3.0
            } else {
                r * fr.i2[k]
            }
        })
        .collect()
}

/// R(T_k) for every frame at `tau` and the linear parameters `x`.
fn r_trajectory(fr: &Frames, heat: &[f64], tau: f64, layout: Layout, x: &DVector<f64>) -> Vec<f64> {
    let mut r = vec![0.0; fr.t.len()];
    walk(fr, heat, tau, |k, th| r[k] = layout.r_and_grad(x, th).0);
    r
}

/// The electrical and thermal fit (see the module doc); `None` when the
/// frames cannot separate the columns at all.
fn electrical(fr: &Frames, given: &Given, block: usize) -> Option<Electrical> {
    let c = heating_factor(given.ambient_c);
    let alpha = COPPER_ALPHA_PER_K;
    let layout = Layout { k0: given.start_c.map(|t0| alpha * (t0 - given.ambient_c) / c) };
    let (r0, ke0) = ordinary(fr)?;
    let mut heat = heat_of(fr, &vec![r0; fr.t.len()], ke0);
    let mut ln_tau = search_tau(fr, &heat, layout);
    for _ in 0..HEAT_PASSES {
        let x = moments_at(fr, &heat, ln_tau.exp(), layout).solve()?.theta;
        heat = heat_of(fr, &r_trajectory(fr, &heat, ln_tau.exp(), layout, &x), x[layout.ke()]);
        ln_tau = refine_tau(fr, &heat, layout, ln_tau);
    }
    let x = moments_at(fr, &heat, ln_tau.exp(), layout).solve()?.theta;
    let (tau, x) = iv_tau(fr, &heat, ln_tau, layout, x, block);
    final_fit(fr, &heat, tau, layout, &x, given, block)
}

/// τ where the instrumental-variables estimate has no Gauss–Newton step
/// left (the ∂v̂/∂τ column's coefficient is 0), from the least-squares
/// optimum `ln_tau` and its `x`; with the linear parameters there. Least
/// squares takes the samples' noise for signal, and with the gains'
/// blocks only the PRBS's swings of ī within each block are left to
/// measure R by, so its optimum τ is off (−25 % on a small motor's 80 s);
/// a τ that cannot be seen keeps the least-squares one.
fn iv_tau(
    fr: &Frames,
    heat: &[f64],
    mut ln_tau: f64,
    layout: Layout,
    mut x: DVector<f64>,
    block: usize,
) -> (f64, DVector<f64>) {
    let p = layout.p();
    let (lo, hi) = (TAU_RANGE_S.0.ln(), TAU_RANGE_S.1.ln());
    for _ in 0..IV_STEPS {
        let tau = ln_tau.exp();
        let d = design(fr, heat, tau, layout, &x);
        let Some(fit) = robust_fit(&d.x, Some(&d.z), &d.y, p + 1, block, Some(&d.gain)) else {
            break;
        };
        x = DVector::from_fn(p, |r, _| fit.theta[r]);
        let step = fit.theta[p] / tau;
        ln_tau = (ln_tau + step.clamp(-TAU_REFINE, TAU_REFINE)).clamp(lo, hi);
        if step.abs() < TAU_TOLERANCE {
            break;
        }
    }
    (ln_tau.exp(), x)
}

/// The final fit's rows at τ: the regressors x (with ∂v̂/∂τ as the last
/// column, from the last least squares `x`), the instruments z (the same
/// with ĩ = (v̄ − K_E ω̃)/R(T) for ī and ω̃ for ω), v̄, and the
/// frames' gain blocks.
struct Design {
    x: Vec<[f64; MAXP]>,
    z: Vec<[f64; MAXP]>,
    y: Vec<f64>,
    gain: Vec<usize>,
}

fn design(fr: &Frames, heat: &[f64], tau: f64, layout: Layout, x: &DVector<f64>) -> Design {
    let p = layout.p();
    let mut d = Design {
        x: Vec::with_capacity(fr.used),
        z: Vec::with_capacity(fr.used),
        y: Vec::with_capacity(fr.used),
        gain: Vec::with_capacity(fr.used),
    };
    let ke = x[layout.ke()];
    walk(fr, heat, tau, |k, th| {
        let i = fr.i[k];
        if i.is_finite() {
            let (r, g) = layout.r_and_grad(x, th);
            // the instruments hold none of frame k's own noise (its current's,
            // its speed's and their quantisation): that noise in the
            // regressors biases least squares (σ_ī²/var ī: 0.5 % of R on a
            // small motor; a 4 rpm count on a fast one, as much)
            let w = fr.w_around[k];
            let instrument = (fr.v[k] - ke * w) / r;
            let mut row = layout.row(i, fr.w[k], th);
            row[p] = g[p] * i;
            let mut z = layout.row(instrument, w, th);
            z[p] = g[p] * instrument;
            d.x.push(row);
            d.z.push(z);
            d.y.push(fr.v[k]);
            d.gain.push(fr.gain[k]);
        }
    });
    d
}

/// The estimates and their uncertainties at the optimum τ: instrumental
/// variables from the least squares `x`, the covariance with ∂v̂/∂τ as one
/// more column.
fn final_fit(
    fr: &Frames,
    heat: &[f64],
    tau: f64,
    layout: Layout,
    x: &DVector<f64>,
    given: &Given,
    block: usize,
) -> Option<Electrical> {
    let p = layout.p();
    let d = design(fr, heat, tau, layout, x);
    let gain = Some(&d.gain[..]);
    let x = robust_fit(&d.x, Some(&d.z), &d.y, p, block, gain)?;
    let with_tau = robust_fit(&d.x, Some(&d.z), &d.y, p + 1, block, gain);
    let tau_seen = with_tau.is_some();
    let fit = with_tau.unwrap_or_else(|| {
        // τ not seen at all (∂v̂/∂τ ≈ 0): the linear parameters' covariance
        // alone, τ unknown (and what depends on it only through ∂v̂/∂τ ≈ 0
        // does not inherit its infinite variance)
        let cov =
            DMatrix::from_fn(p + 1, p + 1, |r, c| if r < p && c < p { x.cov[(r, c)] } else { 0.0 });
        Fit { cov, ..x.clone() }
    });
    let (cov, x) = (&fit.cov, &x.theta);
    let (c, alpha) = (heating_factor(given.ambient_c), COPPER_ALPHA_PER_K);
    let (mut r_grad, mut r_mean) = ([0.0; MAXP], 0.0);
    let (mut t_min, mut t_max) = (f64::INFINITY, f64::NEG_INFINITY);
    walk(fr, heat, tau, |k, th| {
        let (r, g) = layout.r_and_grad(x, th);
        // R(T) = x₁/c · (1 + α (T − 20)) for the winding's temperature T
        let t = 20.0 + (r * c / x[0] - 1.0) / alpha;
        (t_min, t_max) = (t_min.min(t), t_max.max(t));
        if fr.i[k].is_finite() {
            r_mean += r / fr.used as f64;
            for (s, g) in r_grad.iter_mut().zip(g) {
                *s += g / fr.used as f64;
            }
        }
    });
    let (x1, x2, x3) = (x[0], x[1], layout.x3(x));
    let r_th = x2 * c / (alpha * x1);
    let mut g_rth = [0.0; MAXP];
    (g_rth[0], g_rth[1]) = (-r_th / x1, c / (alpha * x1));
    let start = match given.start_c {
        Some(t0) => Uncertain { value: t0, sd: 0.0 },
        None => {
            let rise0 = x3 * c / (alpha * x1);
            let mut g = [0.0; MAXP];
            (g[0], g[2]) = (-rise0 / x1, c / (alpha * x1));
            Uncertain { value: given.ambient_c + rise0, sd: sd_along(&g, cov) }
        }
    };
    let unit = |j: usize| {
        let mut g = [0.0; MAXP];
        g[j] = 1.0;
        sd_along(&g, cov)
    };
    // R and K_E scale with the supply taken as the run's mean: its sd too
    let mean_sd = supply_mean_sd(&fit.gains);
    let scaled = |value: f64, sd: f64| Uncertain { value, sd: sd.hypot(value * mean_sd) };
    Some(Electrical {
        r20: scaled(x1 / c, unit(0) / c),
        ke: scaled(x[layout.ke()], unit(layout.ke())),
        r_th: Uncertain { value: r_th, sd: sd_along(&g_rth, cov) },
        tau: Uncertain { value: tau, sd: if tau_seen { unit(p) } else { f64::INFINITY } },
        start,
        r_run: scaled(r_mean, sd_along(&r_grad, cov)),
        rise_k: t_max - t_min,
        residual_sd: (fit.rss / fr.used as f64).sqrt(),
    })
}

/// The sd of the run's mean supply about the nominal one, relative. The
/// gains have mean 0 (the nominal supply is the supply's long-run mean),
/// but the run's own mean differs from that as a mean of the wander does:
/// var = f(0)/n for the n gains, f(0) their spectral density at zero
/// frequency, the mean of their periodogram over the lowest
/// [`SUPPLY_FREQUENCIES`] (a wander slower than the run is in them; a
/// cycle that the run spans a few times, which averages out, is not).
fn supply_mean_sd(gains: &[f64]) -> f64 {
    let n = gains.len();
    if n < 2 * SUPPLY_FREQUENCIES + 1 {
        return 0.0;
    }
    let f0 = (1..=SUPPLY_FREQUENCIES)
        .map(|m| {
            let (mut re, mut im) = (0.0, 0.0);
            for (j, g) in gains.iter().enumerate() {
                // a block without rows has no gain of its own: the mean's
                let g = if g.is_finite() { *g } else { 0.0 };
                let phase = std::f64::consts::TAU * (m * j) as f64 / n as f64;
                (re, im) = (re + g * phase.cos(), im - g * phase.sin());
            }
            (re * re + im * im) / n as f64
        })
        .sum::<f64>()
        / SUPPLY_FREQUENCIES as f64;
    (f0 / n as f64).sqrt()
}

/// A window of [`WINDOW_S`]: its mean current, mean speed and acceleration.
#[derive(Debug, Clone, Copy)]
struct Window {
    i: f64,
    rpm: f64,
    rpm_per_s: f64,
}

/// Consecutive windows of `len` frames with at least half of them usable.
/// Each starts after a frame, whose speed is the window's first: the
/// acceleration (ω_end − ω_before)/Δt is the sum of the frame-to-frame
/// steps, and the mean speed is the trapezoid mean over the same span.
fn windows(fr: &Frames, len: usize) -> Vec<Window> {
    let n = fr.t.len();
    let mut out = Vec::with_capacity(n / len.max(1));
    let mut s = 1;
    while s + len <= n {
        let end = s + len - 1;
        let (mut si, mut ni, mut sw) = (0.0, 0usize, 0.0);
        for k in s..=end {
            if fr.i[k].is_finite() {
                si += fr.i[k];
                ni += 1;
            }
            sw += 0.5 * (fr.w[k - 1] + fr.w[k]) * fr.dt[k];
        }
        let span = fr.t[end] - fr.t[s - 1];
        if 2 * ni >= len && span > 0.0 {
            out.push(Window {
                i: si / ni as f64,
                rpm: sw / span,
                rpm_per_s: (fr.w[end] - fr.w[s - 1]) / span,
            });
        }
        s += len;
    }
    out
}

/// The healthy current's model over the windows, its sd, and OneSpeed when
/// the speed never moved (then the speed slope is 0 and i₀ the current at
/// that speed).
fn healthy_fit(win: &[Window]) -> (HealthyCurrent, [f64; 3], Option<Missing>) {
    let unknown = HealthyCurrent { i0_a: f64::NAN, per_krpm: f64::NAN, s_per_krpm: f64::NAN };
    if win.is_empty() {
        return (unknown, [f64::INFINITY; 3], None);
    }
    let n = win.len() as f64;
    let mean = win.iter().map(|w| w.rpm).sum::<f64>() / n;
    let sd = (win.iter().map(|w| (w.rpm - mean).powi(2)).sum::<f64>() / n).sqrt();
    let moved = sd >= SPEED_SPREAD_REL * mean.abs();
    let one_speed = !moved;
    let y: Vec<f64> = win.iter().map(|w| w.i).collect();
    let block = (win.len() / BLOCKS).max(1);
    // columns: 1, ω/1000 (unless one speed), (dω/dt)/1000; the acceleration
    // is dropped when it never moved either
    let speed_cols: &[bool] = if one_speed { &[false] } else { &[true, false] };
    for &with_speed in speed_cols {
        for with_accel in [true, false] {
            let rows: Vec<[f64; MAXP]> = win
                .iter()
                .map(|w| {
                    let mut r = [1.0, 0.0, 0.0, 0.0, 0.0];
                    let mut j = 1;
                    for (on, v) in [(with_speed, w.rpm), (with_accel, w.rpm_per_s)] {
                        if on {
                            r[j] = v / 1000.0;
                            j += 1;
                        }
                    }
                    r
                })
                .collect();
            let p = 1 + usize::from(with_speed) + usize::from(with_accel);
            let Some(fit) = robust_fit(&rows, None, &y, p, block, None) else { continue };
            let mut vals = [0.0; 3];
            let mut sds = [f64::INFINITY; 3];
            let mut j = 0;
            for (slot, on) in [(0, true), (1, with_speed), (2, with_accel)] {
                if on {
                    vals[slot] = fit.theta[j];
                    sds[slot] = fit.cov[(j, j)].max(0.0).sqrt();
                    j += 1;
                }
            }
            let healthy = HealthyCurrent { i0_a: vals[0], per_krpm: vals[1], s_per_krpm: vals[2] };
            return (healthy, sds, one_speed.then_some(Missing::OneSpeed { rpm: mean }));
        }
    }
    (unknown, [f64::INFINITY; 3], one_speed.then_some(Missing::OneSpeed { rpm: mean }))
}

/// The lowest and highest speed held for `hold` consecutive windows
/// (spread within [`STEADY_REL`]); the 1 s means' range if none was held.
fn operating_range(win: &[Window], hold: usize) -> (f64, f64) {
    let hold = hold.max(1);
    let (mut lo, mut hi) = (f64::INFINITY, f64::NEG_INFINITY);
    for run in win.windows(hold) {
        let (mut min, mut max, mut sum) = (f64::INFINITY, f64::NEG_INFINITY, 0.0);
        for w in run {
            (min, max, sum) = (min.min(w.rpm), max.max(w.rpm), sum + w.rpm);
        }
        let mean = sum / hold as f64;
        if max - min <= STEADY_REL * mean {
            (lo, hi) = (lo.min(mean), hi.max(mean));
        }
    }
    if lo > hi {
        for w in win {
            (lo, hi) = (lo.min(w.rpm), hi.max(w.rpm));
        }
    }
    if lo > hi { (f64::NAN, f64::NAN) } else { (lo, hi) }
}

/// The gate's limits: the largest step per period between consecutive
/// driven frames (pwm ≥ pwm_min, as the gate sees them) of speed, duty and
/// bridge current, times [`GATE_MARGIN`], rounded up to two digits.
fn gate_steps(obs: &[Observation], given: &Given) -> [f64; 3] {
    let mut max = [0.0f64; 3];
    let mut last: Option<&Observation> = None;
    for o in obs.iter().filter(|o| o.pwm >= given.pwm_min && o.pwm > 0.0) {
        if let Some(l) = last {
            let periods = o.seq.saturating_sub(l.seq).max(1) as f64;
            let steps = [o.rpm - l.rpm, o.pwm - l.pwm, o.ib_a - l.ib_a];
            for (m, s) in max.iter_mut().zip(steps) {
                if s.is_finite() {
                    *m = m.max(s.abs() / periods);
                }
            }
        }
        last = Some(o);
    }
    max.map(|m| round_up_2(m * GATE_MARGIN))
}

/// `x` rounded up to two significant digits (0 stays 0).
fn round_up_2(x: f64) -> f64 {
    if !(x > 0.0 && x.is_finite()) {
        return 0.0;
    }
    let unit = 10f64.powi(x.log10().floor() as i32 - 1);
    // the tolerance keeps 0.15 (15.000000000000002 units) at 0.15
    (x / unit - 1e-9).ceil() * unit
}

#[cfg(test)]
mod tests {
    use super::*;

    fn given() -> Given {
        Given { v_supply: 24.0, ambient_c: 25.0, period_s: 0.02, pwm_min: 0.05, start_c: None }
    }

    #[test]
    fn rounds_up_to_two_digits() {
        assert_eq!(round_up_2(18.0), 18.0);
        assert_eq!(round_up_2(18.1), 19.0);
        assert!((round_up_2(0.15) - 0.15).abs() < 1e-12);
        assert!((round_up_2(0.1234) - 0.13).abs() < 1e-12);
        assert_eq!(round_up_2(0.0), 0.0);
        assert_eq!(round_up_2(f64::NAN), 0.0);
    }

    #[test]
    fn gate_steps_are_per_period_with_margin() {
        let obs = [
            Observation { seq: 0, ib_a: 1.0, pwm: 0.5, rpm: 400.0 },
            Observation { seq: 1, ib_a: 1.2, pwm: 0.6, rpm: 408.0 },
            // two periods: 16 rpm is 8 per period
            Observation { seq: 3, ib_a: 1.0, pwm: 0.5, rpm: 424.0 },
            // undriven: not a step the gate sees
            Observation { seq: 4, ib_a: 0.0, pwm: 0.0, rpm: 0.0 },
        ];
        let [rpm, pwm, ib] = gate_steps(&obs, &given());
        assert_eq!(rpm, 12.0);
        assert!((pwm - 0.15).abs() < 1e-12, "{pwm}");
        assert!((ib - 0.3).abs() < 1e-12, "{ib}");
    }

    #[test]
    fn a_stopped_line_is_too_few_frames() {
        let obs: Vec<Observation> =
            (0..10_000).map(|k| Observation { seq: k, ib_a: 0.0, pwm: 0.0, rpm: 0.0 }).collect();
        let sut = identify(&obs, &given());
        assert_eq!(sut.frames_used, 0);
        assert!(sut.r20_ohm.value.is_nan());
        match &sut.missing[..] {
            [m @ Missing::TooFewFrames { used: 0, needed: 3000, .. }] => {
                assert!(m.to_string().contains("line down"), "{m}");
            }
            other => panic!("{other:?}"),
        }
    }

    /// The gains eliminated block by block solve the same constrained least
    /// squares as the dense system with one column per block.
    #[test]
    fn eliminated_gains_match_the_dense_constrained_fit() {
        let (n, p, blocks) = (48, 2, 4);
        // a deterministic, irregular design: y = 2 a + 0.5 b with gains
        let rows: Vec<([f64; MAXP], f64, usize)> = (0..n)
            .map(|k| {
                let (a, b) = (1.0 + ((k * 7) % 5) as f64 * 0.3, 3.0 + ((k * 3) % 7) as f64 * 0.2);
                let j = k * blocks / n;
                let gain = [0.01, -0.02, 0.015, -0.005][j];
                let noise = ((k * 13) % 11) as f64 * 1e-3;
                ([a, b, 0.0, 0.0, 0.0], (2.0 * a + 0.5 * b + noise) / (1.0 + gain), j)
            })
            .collect();
        let mut mo = Moments::new(p);
        for (x, y, j) in &rows {
            mo.add(x, x, *y, Some(*j));
        }
        let sol = mo.solve().unwrap();
        // KKT of min |y − X θ + s_j y|² subject to Σ s_j = 0, dense
        let q = p + blocks;
        let x = DMatrix::from_fn(n, q, |k, c| {
            let (row, y, j) = &rows[k];
            if c < p {
                row[c]
            } else if c - p == *j {
                -y
            } else {
                0.0
            }
        });
        let y = DVector::from_fn(n, |k, _| rows[k].1);
        let mut kkt = DMatrix::zeros(q + 1, q + 1);
        kkt.view_mut((0, 0), (q, q)).copy_from(&(x.transpose() * &x));
        for c in p..q {
            (kkt[(q, c)], kkt[(c, q)]) = (1.0, 1.0);
        }
        let mut rhs = DVector::zeros(q + 1);
        rhs.rows_mut(0, q).copy_from(&(x.transpose() * &y));
        let dense = kkt.lu().solve(&rhs).unwrap();
        for r in 0..p {
            assert!((sol.theta[r] - dense[r]).abs() < 1e-9, "{} vs {}", sol.theta[r], dense[r]);
        }
        for j in 0..blocks {
            assert!((sol.gains[j] - dense[p + j]).abs() < 1e-9, "{:?}", sol.gains);
        }
        let residual = &y - &x * dense.rows(0, q);
        assert!((mo.rss(&sol) - residual.norm_squared()).abs() < 1e-9);
    }

    #[test]
    fn a_cycle_the_run_spans_averages_out_of_the_supply_mean_and_a_slow_one_does_not() {
        let n = 240;
        let cycle = |m: usize| -> Vec<f64> {
            (0..n)
                .map(|j| 0.02 * (std::f64::consts::TAU * (m * j) as f64 / n as f64).sin())
                .collect()
        };
        assert!(supply_mean_sd(&cycle(3)) < 1e-12);
        // one cycle over the run: its power n A²/4 at the lowest frequency
        // only, averaged with the next one's (none)
        let expected = (n as f64 * 0.02f64.powi(2) / 4.0 / 2.0 / n as f64).sqrt();
        assert!((supply_mean_sd(&cycle(1)) - expected).abs() < 1e-12);
    }

    #[test]
    fn the_filter_and_its_derivative_agree_with_a_difference() {
        let obs: Vec<Observation> = (0..500)
            .map(|k| Observation { seq: k, ib_a: 0.5 + 0.1 * (k % 7) as f64, pwm: 0.5, rpm: 300.0 })
            .collect();
        let fr = Frames::new(&obs, &given());
        let heat: Vec<f64> = fr.i2.iter().map(|i2| i2 * 2.0).collect();
        let at = |tau: f64| {
            let mut last = None;
            walk(&fr, &heat, tau, |_, th| last = Some(th));
            last.unwrap()
        };
        let (tau, h) = (40.0, 1e-4);
        let (lo, mid, hi) = (at(tau - h), at(tau), at(tau + h));
        assert!(((hi.f - lo.f) / (2.0 * h) - mid.df).abs() < 1e-6 * mid.df.abs().max(1e-9));
        assert!(((hi.e - lo.e) / (2.0 * h) - mid.de).abs() < 1e-6 * mid.de.abs().max(1e-9));
        // e = e^(−t/τ) at t = 499 periods
        assert!((mid.e - (-499.0 * 0.02 / tau).exp()).abs() < 1e-12);
    }
}
