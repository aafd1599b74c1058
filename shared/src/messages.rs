//! The iceoryx2 message types: plain `#[repr(C)]` data with no heap and a
//! fixed `#[type_name]`, so separate binaries agree on them byte for byte.
//!
//! Data flow: [`Frame`] (acquisition) → [`Estimate`] (estimator) →
//! [`Diagnosis`] (classifier); [`LinkHealth`] from acquisition once a second;
//! [`Truth`] from board-sim only, for tests and benchmarks. Each message
//! carries the [`Stamps`] of every stage it has passed (SPEC §6).

use iceoryx2::prelude::ZeroCopySend;

use crate::protocol::FRAME_LEN;

/// Most fault classes a model may have (the paper's has 5).
pub const MAX_CLASSES: usize = 8;

/// [`Diagnosis::reported_class`] when the nearest class is too far away.
pub const CLASS_UNKNOWN: i32 = -1;

/// [`Diagnosis::reported_class`] before any class has held long enough.
pub const CLASS_NONE: i32 = -2;

/// CLOCK_MONOTONIC instants in ns at each stage a message has passed; 0
/// where it has not (yet). Every process on a machine reads the same clock.
#[repr(C)]
#[derive(Debug, Clone, Copy, Default, PartialEq, Eq, ZeroCopySend)]
#[type_name("fdi::v1::Stamps")]
pub struct Stamps {
    /// When the board sampled: last byte received − frame wire time, or
    /// (board-sim) the truth channel's instant.
    pub sample_ns: u64,
    /// First byte of the frame read from the port.
    pub first_byte_ns: u64,
    /// Last byte of the frame read from the port.
    pub last_byte_ns: u64,
    /// Frame published by acquisition.
    pub frame_published_ns: u64,
    /// Frame taken from its subscriber by the estimator (ends the first
    /// iceoryx2 hop, starts the estimator's own work).
    pub frame_received_ns: u64,
    /// Estimate published by the estimator.
    pub estimate_published_ns: u64,
    /// Estimate taken from its subscriber by the classifier.
    pub estimate_received_ns: u64,
    /// Diagnosis published by the classifier.
    pub diagnosis_published_ns: u64,
}

/// A frame's raw codes as they came off the wire (paper Table 1).
#[repr(C)]
#[derive(Debug, Clone, Copy, Default, PartialEq, Eq, ZeroCopySend)]
#[type_name("fdi::v1::RawCodes")]
pub struct RawCodes {
    /// Phase 1 current code.
    pub ph1: u16,
    /// Phase 2 current code.
    pub ph2: u16,
    /// Bridge current code.
    pub ib: u16,
    /// PWM byte.
    pub pwm: u8,
    /// Speed byte.
    pub rpm: u8,
}

impl From<crate::protocol::RawFrame> for RawCodes {
    fn from(f: crate::protocol::RawFrame) -> Self {
        Self { ph1: f.ph1, ph2: f.ph2, ib: f.ib, pwm: f.pwm, rpm: f.rpm }
    }
}

impl From<RawCodes> for crate::protocol::RawFrame {
    fn from(c: RawCodes) -> Self {
        Self { ph1: c.ph1, ph2: c.ph2, ib: c.ib, pwm: c.pwm, rpm: c.rpm }
    }
}

/// The header of a frames CSV: one row per [`Frame`] (`acquisition
/// --record` writes it, `estimator replay` reads it).
pub const FRAMES_CSV_HEADER: &str = "seq,t_sample_ns,ph1_a,ph2_a,ib_a,pwm,rpm";

/// One valid data frame, decoded and stamped: `fdi/<instance>/frames`.
#[repr(C)]
#[derive(Debug, Clone, Copy, Default, PartialEq, ZeroCopySend)]
#[type_name("fdi::v1::Frame")]
pub struct Frame {
    /// Acquisition's count of valid frames, from 0; a gap downstream is a lost frame.
    pub seq: u64,
    /// Stages passed.
    pub stamps: Stamps,
    /// Codes as received.
    pub raw: RawCodes,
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

/// The estimator's counters, cumulative since it started.
#[repr(C)]
#[derive(Debug, Clone, Copy, Default, PartialEq, Eq, ZeroCopySend)]
#[type_name("fdi::v3::EstimatorCounters")]
pub struct EstimatorCounters {
    /// Frames received.
    pub frames: u64,
    /// RLS updates made.
    pub updates: u64,
    /// Frames skipped for pwm under the minimum (SPEC §3).
    pub skipped_low_pwm: u64,
    /// Frames whose update was withheld for too little excitation.
    pub skipped_low_excitation: u64,
    /// Frames missing by sequence-number gaps.
    pub lost_frames: u64,
    /// Periods in which no frame arrived by its deadline.
    pub deadline_misses: u64,
    /// Times P was reset to P0 (command or guard).
    pub covariance_resets: u64,
    /// Times P's trace was clamped to its bound.
    pub trace_clamps: u64,
    /// Abrupt changes detected on the electrical innovations (each reset P).
    pub changes_detected: u64,
    /// Abrupt changes detected on the motor current (load) channel.
    pub load_changes_detected: u64,
    /// Frames gated out because they jump further from the frames before
    /// than the motor and drive allow ([`gate::IMPLAUSIBLE`]).
    pub gated_implausible: u64,
    /// Frames gated out because their innovation lies too far out
    /// ([`gate::INNOVATION`]).
    pub gated_innovation: u64,
}

impl EstimatorCounters {
    /// Frames gated out for either reason.
    pub fn gated(&self) -> u64 {
        self.gated_implausible + self.gated_innovation
    }
}

/// Why a diagnosis's instant decision named no class ([`Diagnosis::why`]).
/// Each code has one sentence ([`why::text`]), which the log, the
/// dashboard and the plant link show alike.
pub mod why {
    /// A class was named (or nothing to say).
    pub const NONE: u8 = 0;
    /// The estimator has just detected a change; the estimate starts over.
    pub const CHANGE: u8 = 1;
    /// A feature or its variance is not known yet (converging, or not produced).
    pub const NOT_YET: u8 = 2;
    /// No class credible yet while the estimate is young.
    pub const SETTLING: u8 = 3;
    /// Farther from every class than the χ² bound: a fault the model does not know.
    pub const FAR: u8 = 4;
    /// Settled, and still no class credible: between classes.
    pub const BETWEEN: u8 = 5;
    /// The motor runs at a speed it never ran at while commissioned.
    pub const SPEED: u8 = 6;

    /// The sentence for `code` (empty for [`NONE`] and unknown codes).
    pub const fn text(code: u8) -> &'static str {
        match code {
            CHANGE => "a change was just detected",
            NOT_YET => "the features are not known yet",
            SETTLING => "no class credible while the estimate settles",
            FAR => "far from every class",
            BETWEEN => "between classes",
            SPEED => "speed outside the commissioned range",
            _ => "",
        }
    }
}

/// The size of a departure from the healthy motor, as every view writes
/// it: `ΔR +0.61 Ω ± 0.02, Δī +0.00 A ± 0.01` (a NaN part is left out).
#[derive(Debug, Clone, Copy)]
pub struct Departure<'a>(pub &'a MotorState);

impl std::fmt::Display for Departure<'_> {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        let m = self.0;
        let mut sep = "";
        if m.delta_r_ohm.is_finite() {
            write!(f, "ΔR {:+.3} Ω ± {:.3}", m.delta_r_ohm, m.delta_r_sd)?;
            sep = ", ";
        }
        if m.delta_i_a.is_finite() {
            write!(f, "{sep}Δī {:+.3} A ± {:.3}", m.delta_i_a, m.delta_i_sd)?;
        }
        Ok(())
    }
}

/// Why the estimator held a frame out of the estimate ([`Estimate::gate`]):
/// a frame that passed the protocol's checks but not the gate (most
/// likely a corruption the checksum cannot see).
pub mod gate {
    /// Used.
    pub const NONE: u8 = 0;
    /// Speed, current or duty jumped further than the motor and the drive
    /// allow within the frames since the last accepted one.
    pub const IMPLAUSIBLE: u8 = 1;
    /// The normalised innovation |z| exceeded the gate: one frame far off
    /// the model while the frames around it fit.
    pub const INNOVATION: u8 = 2;
}

/// What an estimate says of the motor, in physical units: the fields that
/// an [`Estimate`], a [`Diagnosis`] and the instance's [`Stats`] carry
/// alike, as one struct so each is declared once.
#[repr(C)]
#[derive(Debug, Clone, Copy, Default, PartialEq, ZeroCopySend)]
#[type_name("fdi::v2::MotorState")]
pub struct MotorState {
    /// R̂ (Ω) at the winding's present temperature (θ₁ · (1 + α(T̂ − 20 °C)),
    /// paper eq. 2's R).
    pub r_ohm: f64,
    /// K̂_E (V/rpm) (θ₂).
    pub ke_v_per_rpm: f64,
    /// R̂ at 20 °C with the supply's error taken out (Ω): the coil's R₂₀
    /// plus ΔR̂, normalised by K_E,nominal / K̂_E (an error in the assumed
    /// V_supply scales R̂ and K̂_E alike, and K_E is the magnet's: no fault
    /// class moves it); NaN without the thermal model.
    pub r20_norm_ohm: f64,
    /// Mean motor current Ī (A): the load at the speed set-point.
    pub i_mean_a: f64,
    /// Winding temperature T̂ of the thermal model (°C); NaN without one.
    pub winding_c: f64,
    /// CUSUM level of the electrical and the current channel, 0–1 (1: a change).
    pub change_level: [f64; 2],
    /// Frames since the last detected change on either channel
    /// (`u64::MAX` before the first): 0 on the frame that detected it.
    pub since_change: u64,
    /// ΔR̂ (Ω): the resistance beyond the healthy coil's at the present
    /// winding temperature, the supply's error taken out
    /// (`r20_norm_ohm − [motor] coil_r20_ohm`): a resistance in series, a
    /// bad joint; NaN without the thermal model.
    pub delta_r_ohm: f64,
    /// The estimate's own standard deviation of `delta_r_ohm` (Ω).
    pub delta_r_sd: f64,
    /// Δī (A): the mean motor current beyond what the healthy motor draws
    /// at this speed and acceleration (`[motor] healthy_current_*`): a load
    /// torque ΔT shows as ΔT / K_T.
    pub delta_i_a: f64,
    /// The estimate's own standard deviation of `delta_i_a` (A).
    pub delta_i_sd: f64,
    /// Mean speed over the load channel's memory (rpm): the operating point.
    pub rpm_mean: f64,
}

impl MotorState {
    /// Nothing known yet: every value NaN, no change yet.
    pub const UNKNOWN: Self = Self {
        r_ohm: f64::NAN,
        ke_v_per_rpm: f64::NAN,
        r20_norm_ohm: f64::NAN,
        i_mean_a: f64::NAN,
        winding_c: f64::NAN,
        change_level: [f64::NAN; 2],
        since_change: u64::MAX,
        delta_r_ohm: f64::NAN,
        delta_r_sd: f64::NAN,
        delta_i_a: f64::NAN,
        delta_i_sd: f64::NAN,
        rpm_mean: f64::NAN,
    };
}

/// One RLS estimate per frame: `fdi/<instance>/estimates`.
///
/// Variances are of the estimate itself (σ̂² P, from the innovations'
/// spread), not of the motor: the classifier adds them to each class's
/// covariance (the predictive density N(μᵢ, Σᵢ + P̂)), so a fresh estimate
/// after a change names no class until it has settled.
#[repr(C)]
#[derive(Debug, Clone, Copy, Default, PartialEq, ZeroCopySend)]
#[type_name("fdi::v5::Estimate")]
pub struct Estimate {
    /// The frame's sequence number.
    pub seq: u64,
    /// The frame's stamps plus `estimate_published_ns`.
    pub stamps: Stamps,
    /// The motor as this estimate sees it: R̂, K̂_E, R̂₂₀ normalised, Ī,
    /// T̂, the change detectors.
    pub motor: MotorState,
    /// Diagonal of the covariance P as the RLS keeps it (unscaled).
    pub p_diag: [f64; 2],
    /// A-priori prediction error y − φᵀθ̂ (V) (eq. 16's bracket).
    pub prediction_error_v: f64,
    /// Excitation measure of the regressors (larger: better conditioned).
    pub excitation: f64,
    /// 1 if this frame updated θ̂, 0 if it was skipped.
    pub updated: u8,
    /// Why the frame was gated out ([`gate`]), 0 if it was not.
    pub gate: u8,
    /// Padding, always 0.
    pub _pad: [u8; 6],
    /// Counters so far.
    pub counters: EstimatorCounters,
    /// R̂ referred to 20 °C by the thermal model (Ω) (θ₁); NaN without one.
    pub r20_ohm: f64,
    /// R̂ · K_E,nominal / K̂_E (Ω): the hot R̂ with the supply's error taken
    /// out (see `r20_norm_ohm`); the paper model's feature.
    pub r_norm_ohm: f64,
    /// Variance of `r_norm_ohm` (Ω²).
    pub r_norm_var: f64,
    /// Variance of `r20_norm_ohm` (Ω²).
    pub r20_norm_var: f64,
    /// Variance of `r_ohm` (Ω²).
    pub r_var: f64,
    /// Variance of `r20_ohm` (Ω²).
    pub r20_var: f64,
    /// Variance of `ke_v_per_rpm` ((V/rpm)²).
    pub ke_var: f64,
    /// Variance of `i_mean_a` (A²).
    pub i_mean_var: f64,
    /// Standard deviation of the electrical innovations σ̂ (V).
    pub noise_sd_v: f64,
}

/// One diagnosis per estimate: `fdi/<instance>/diagnosis`.
#[repr(C)]
#[derive(Debug, Clone, Copy, Default, PartialEq, ZeroCopySend)]
#[type_name("fdi::v6::Diagnosis")]
pub struct Diagnosis {
    /// The frame's sequence number.
    pub seq: u64,
    /// The estimate's stamps plus `diagnosis_published_ns`.
    pub stamps: Stamps,
    /// The motor as this estimate sees it: R̂, K̂_E, R̂₂₀ normalised, Ī,
    /// T̂, the change detectors.
    pub motor: MotorState,
    /// Classes in use in the arrays below.
    pub n_classes: u32,
    /// Class after hysteresis: 0.., [`CLASS_UNKNOWN`] or [`CLASS_NONE`].
    pub reported_class: i32,
    /// Most probable class of this estimate alone, or [`CLASS_UNKNOWN`].
    pub instant_class: i32,
    /// The [`DiagnosisState`] as its `u8` (see [`Diagnosis::state`]).
    pub state: u8,
    /// Why the instant decision named no class ([`why`]; 0 when it named one).
    pub why: u8,
    /// Padding, always 0.
    pub _pad: [u8; 2],
    /// Posterior P(ωᵢ | x), paper eq. 20.
    pub posteriors: [f64; MAX_CLASSES],
    /// Squared Mahalanobis distance r² to each class mean (under Σᵢ + P̂).
    pub mahalanobis2: [f64; MAX_CLASSES],
    /// The model's features as classified (entries past the model's
    /// dimension are NaN).
    pub features: [f64; 2],
    /// The estimate's own standard deviation of each feature (√P̂): how
    /// sure the estimate is.
    pub feature_sd: [f64; 2],
    /// Changes detected by the estimator so far (both channels).
    pub changes: u64,
    /// Frames the estimator gated out so far (both reasons).
    pub gated: u64,
    /// The line's bit-error rate as its detected errors show it
    /// ([`crate::line::LineQuality`]; 0 before the first link report).
    pub ber: f64,
    /// Frames per frame sent estimated to be altered yet pass every check
    /// of the protocol; above `[classifier] undetected_max` the state is
    /// [`DiagnosisState::Degraded`].
    pub undetected_rate: f64,
}

impl Diagnosis {
    /// The diagnosis state (an unknown value reads as [`DiagnosisState::Changing`]).
    pub fn state(&self) -> DiagnosisState {
        DiagnosisState::from_u8(self.state).unwrap_or(DiagnosisState::Changing)
    }

    /// Whether this is a heartbeat: published without an estimate (to say
    /// `stale` while none comes), so it has no stamps of a frame.
    pub fn is_heartbeat(&self) -> bool {
        self.stamps.sample_ns == 0
    }
}

/// What a diagnosis can say, next to its class. The log, the dashboard
/// and every other view show this one value; a class is named only in
/// state [`DiagnosisState::Ok`].
#[repr(u8)]
#[derive(Debug, Clone, Copy, PartialEq, Eq, Default)]
pub enum DiagnosisState {
    /// A class holds: [`Diagnosis::reported_class`] names it.
    Ok = 0,
    /// No class is credible yet: at start-up while the estimate converges,
    /// or after a detected change. The default.
    #[default]
    Changing = 1,
    /// The estimate is far from every class (a fault the model does not know).
    Unknown = 2,
    /// No updated estimate for `[classifier] stale_after_ms`: the motor is
    /// stopped, not excited, or the line is down.
    Stale = 3,
    /// The line is too poor to trust: more frames than the estimate
    /// tolerates are estimated to be altered past the protocol's checks
    /// (`[classifier] undetected_max`). Clears by itself when the line
    /// recovers.
    Degraded = 4,
}

impl DiagnosisState {
    /// Every state, in `u8` order.
    pub const ALL: [Self; 5] =
        [Self::Ok, Self::Changing, Self::Unknown, Self::Stale, Self::Degraded];

    /// The name the log, the screen and the plant see.
    pub const fn as_str(self) -> &'static str {
        match self {
            Self::Ok => "ok",
            Self::Changing => "changing",
            Self::Unknown => "unknown",
            Self::Stale => "stale",
            Self::Degraded => "degraded",
        }
    }

    /// From the `u8` of [`Diagnosis::state`].
    pub fn from_u8(v: u8) -> Option<Self> {
        Self::ALL.get(usize::from(v)).copied()
    }

    /// From its name.
    pub fn parse(s: &str) -> Option<Self> {
        Self::ALL.into_iter().find(|st| st.as_str() == s)
    }
}

/// Link health, once a second: `fdi/<instance>/link`.
#[repr(C)]
#[derive(Debug, Clone, Copy, Default, PartialEq, Eq, ZeroCopySend)]
#[type_name("fdi::v1::LinkHealth")]
pub struct LinkHealth {
    /// Report number, from 0.
    pub seq: u64,
    /// When this report was made.
    pub t_ns: u64,
    /// Valid frames decoded.
    pub frames_good: u64,
    /// Bytes read from the port.
    pub bytes: u64,
    /// Bytes dropped looking for SOT.
    pub bad_sot: u64,
    /// Candidates without EOT.
    pub bad_eot: u64,
    /// Candidates with a bad checksum.
    pub bad_checksum: u64,
    /// Candidates with a code above 1023.
    pub bad_range: u64,
    /// Frame slots that passed without a frame.
    pub deadline_misses: u64,
    /// Request commands re-sent after misses.
    pub rerequests: u64,
    /// Times the port was reopened.
    pub reopens: u64,
    /// Frames that no subscriber received: none was connected, or (real
    /// time) every subscriber's buffer was full.
    pub publish_drops: u64,
    /// 1 while the port is open and frames arrive.
    pub connected: u8,
    /// Padding, always 0.
    pub _pad: [u8; 7],
}

/// What board-sim's link did to a frame ([`Truth::link_fault`] bits).
pub mod link_fault {
    /// At least one bit was flipped.
    pub const BIT_ERROR: u32 = 1 << 0;
    /// At least one byte was dropped.
    pub const DROPPED_BYTE: u32 = 1 << 1;
    /// At least one byte was inserted.
    pub const INSERTED_BYTE: u32 = 1 << 2;
    /// The frame was not sent (silence).
    pub const SILENCE: u32 = 1 << 3;
    /// The frame was not sent (disconnected).
    pub const DISCONNECT: u32 = 1 << 4;
    /// A corruption that keeps the checksum was made on purpose (sum_keeping).
    pub const SUM_KEPT: u32 = 1 << 5;
}

/// Ground truth of one board frame (board-sim only): `fdi/<instance>/truth`.
/// The pipeline never reads it; tests and the latency benchmark do.
#[repr(C)]
#[derive(Debug, Clone, Copy, Default, PartialEq, ZeroCopySend)]
#[type_name("fdi::v1::Truth")]
pub struct Truth {
    /// Board frame index k, from 0 at the request.
    pub seq: u64,
    /// Sample instant t_k on CLOCK_MONOTONIC (ns).
    pub sample_ns: u64,
    /// Motor time of the sample (s).
    pub motor_time_s: f64,
    /// True fault class.
    pub class: u32,
    /// [`link_fault`] bits: what the link did to this frame.
    pub link_fault: u32,
    /// True R of the equivalent DC model, winding and fault resistance (Ω).
    pub r_ohm: f64,
    /// True K_E (V/rpm).
    pub ke_v_per_rpm: f64,
    /// Winding temperature (°C).
    pub winding_c: f64,
    /// True supply voltage (V) (the estimator assumes the configured one).
    pub supply_v: f64,
    /// Load torque (N·m).
    pub load_nm: f64,
    /// Frames in the whole scenario (the last has `seq == total_frames − 1`).
    pub total_frames: u64,
    /// The frame's bytes as the board built them, before any link fault.
    pub frame: [u8; FRAME_LEN],
    /// Padding, always 0.
    pub _pad: [u8; 5],
}

/// Percentiles of one latency histogram (ns); all 0 while it is empty.
#[repr(C)]
#[derive(Debug, Clone, Copy, Default, PartialEq, Eq, ZeroCopySend)]
#[type_name("fdi::v1::LatencySummary")]
pub struct LatencySummary {
    /// Values recorded.
    pub count: u64,
    /// Median.
    pub p50_ns: u64,
    /// 99th percentile.
    pub p99_ns: u64,
    /// 99.9th percentile.
    pub p999_ns: u64,
    /// Largest value.
    pub max_ns: u64,
}

/// The instance's summary, once a second from the classifier:
/// `fdi/<instance>/stats`. The classifier sees every frame's stamps, so it
/// keeps the latency histograms; `fdi top`, the dashboard and the
/// launcher's end-of-run report read this instead of every frame.
#[repr(C)]
#[derive(Debug, Clone, Copy, Default, PartialEq, ZeroCopySend)]
#[type_name("fdi::v3::Stats")]
pub struct Stats {
    /// Report number, from 0 at the classifier's start.
    pub seq: u64,
    /// When this report was made (CLOCK_MONOTONIC, ns).
    pub t_ns: u64,
    /// When the classifier started (CLOCK_MONOTONIC, ns).
    pub started_ns: u64,
    /// The classifier's process id.
    pub pid: u32,
    /// Classes of the model.
    pub n_classes: u32,
    /// The last diagnosis's reported class (see [`Diagnosis::reported_class`]).
    pub reported_class: i32,
    /// The last diagnosis's most probable class.
    pub instant_class: i32,
    /// The last diagnosis's [`DiagnosisState`] as its `u8`.
    pub state: u8,
    /// The instance's frame period (ms): `since_change` frames are
    /// `since_change × period_ms` ms (0 from a classifier that did not say).
    pub period_ms: u8,
    /// Padding, always 0.
    pub _pad: [u8; 6],
    /// Posterior of the reported class (of the most probable one while no
    /// class is reported).
    pub posterior: f64,
    /// The motor as this estimate sees it: R̂, K̂_E, R̂₂₀ normalised, Ī,
    /// T̂, the change detectors.
    pub motor: MotorState,
    /// Changes detected so far.
    pub changes: u64,
    /// The last diagnosis's frame sequence number.
    pub last_seq: u64,
    /// When the last diagnosis (not a heartbeat) was published (ns; 0: none yet).
    pub last_diagnosis_ns: u64,
    /// Diagnoses of estimates published since the start.
    pub diagnoses: u64,
    /// Estimates missing by sequence gaps.
    pub seq_gaps: u64,
    /// Diagnosis log rows written, and rows not written (disk) or dropped.
    pub log_rows: u64,
    /// Diagnosis log rows lost.
    pub log_errors: u64,
    /// The last link health from acquisition (all 0 before the first).
    pub link: LinkHealth,
    /// The estimator's counters of the last estimate.
    pub estimator: EstimatorCounters,
    /// Sample instant → diagnosis published, over the last second.
    pub e2e_last: LatencySummary,
    /// Sample instant → diagnosis published, since the start.
    pub e2e_total: LatencySummary,
    /// Diagnoses published later than one frame period after their sample, since the start.
    pub deadline_misses: u64,
    /// The line's estimated bit-error rate (see [`Diagnosis::ber`]).
    pub ber: f64,
    /// Estimated undetected frames per frame (see [`Diagnosis::undetected_rate`]).
    pub undetected_rate: f64,
}

impl Stats {
    /// The diagnosis state (an unknown value reads as [`DiagnosisState::Changing`]).
    pub fn state(&self) -> DiagnosisState {
        DiagnosisState::from_u8(self.state).unwrap_or(DiagnosisState::Changing)
    }
}
