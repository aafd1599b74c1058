//! The estimator: fixed-period recursive least squares of the motor's R and
//! K_E (paper eq. 16–18, SPEC §3), one estimate per frame. One process per
//! instance, between acquisition and the classifier; it depends on the wire
//! contract (`shared`) and the runtime (`runtime`) only.
//!
//! ```text
//! acquisition ──Frame──▶ [ estimator ] ──Estimate──▶ classifier
//!   fdi/<instance>/frames              fdi/<instance>/estimates
//! ```
//!
//! - [`Rls`]: RLS over `N` parameters on nalgebra static matrices, with
//!   forgetting and guards (excitation, positive definite P, bounded trace,
//!   reset), made from [`RlsSettings`].
//! - [`MotorEstimator`]: the process model v̄ = R·ī + K_E·ω around an
//!   `Rls<2>`, with the thermal model, the load channel, the [`Gate`] and a
//!   [`ChangeDetector`] per channel; an [`Observation`] (a
//!   [`Frame`](shared::Frame)) in, an [`Estimate`](shared::Estimate) out,
//!   with the [`EstimatorCounters`](shared::EstimatorCounters). Made from
//!   [`Settings`]: [`RlsSettings`], [`ModelSettings`] (with
//!   [`DetectorSettings`] and [`GateSettings`]), [`MotorSettings`] (with
//!   [`ThermalSettings`]) and the frame period.
//! - Configuration: `[estimator]` is an [`EstimatorConfig`] and `[motor]` a
//!   [`MotorSettings`], both `runtime::config::Table`s that deserialise
//!   straight into the settings structs above; [`resolve`] makes the
//!   [`RunOptions`] of a run from the configuration and the command line
//!   (the estimator's `main`, `fdi check` and the launcher call it).
//! - [`Checkpoint`] / [`CheckpointWriter`]: θ̂ and P on disk, written
//!   atomically, so a restart resumes.
//! - [`run`]: the `estimator` process (a `runtime::Process`, one
//!   `runtime::wait::Wait` on the frame event with a deadline per period)
//!   around a [`Session`], whose steps (frame, deadline, tick, reset,
//!   shutdown) tests drive in-process; [`main`] is the binary's.
//! - [`identify`]: a motor's facts ([`Identified`]: R₂₀, K_E, the thermal
//!   constants, the healthy current, the gate's limits, with their sd, and
//!   what is [`Missing`]) from the frames of a healthy run, given
//!   [`Given`] (`fdi commission`).
//! - [`replay_files`]: the same estimator over a CSV recording
//!   (`estimator replay`, [`replay_main`]).
//!
//! Log levels (tracing, to stderr): error = fatal or data lost, warn =
//! degraded but running, info = lifecycle, debug = periodic stats. A
//! healthy frame logs nothing; what can repeat on every frame of a fault
//! (lost frames, failed publishes, receive errors) is logged at most once
//! per 10 s, with a count.
#![warn(missing_docs)]

mod change;
mod checkpoint;
mod config;
mod gate;
mod identify;
mod model;
mod observation;
mod operating;
mod replay;
mod rls;
mod run;
mod session;
mod thermal;

pub use change::{ChangeDetector, DetectorSettings, Innovations, Verdict};
pub use checkpoint::{
    Checkpoint, CheckpointError, CheckpointWriter, Identity, MODEL_ID, MODEL_ID_THERMAL,
    temporary_path, write_atomic,
};
pub use config::{CHECKPOINT_FILE, EstimatorConfig, RunOptions, resolve};
pub use gate::{Gate, GateSettings};
pub use identify::{
    BLOCKS, GAIN_S, GATE_MARGIN, Given, Identified, MAX_ELECTRICAL_REL_SD, MAX_THERMAL_REL_SD,
    MIN_RISE_K, MIN_RUN_S, Missing, SPEED_SPREAD_REL, START_MISMATCH_SD, STEADY_REL, STEADY_S,
    Uncertain, WINDOW_S, identify,
};
pub use model::{
    HealthyCurrent, ModelSettings, MotorEstimator, MotorSettings, Settings, SettingsError,
};
pub use observation::Observation;
pub use operating::{ACCEL_FRAMES, OperatingPoint, RunningMean};
pub use replay::{
    INPUT_HEADER, OUTPUT_HEADER, ReplayError, ReplaySummary, replay, replay_files, replay_main,
};
pub use rls::{
    Outcome, Rls, RlsCounters, RlsSettings, RlsSettingsError, RlsState, RlsStateError, UpdateReport,
};
pub use run::{RunError, main, resume_or_fresh, run};
pub use session::{
    BATCH, Batch, FrameSource, Outputs, RunSummary, STATS_NS, Session, SessionSettings, THROTTLE_NS,
};
pub use thermal::{COPPER_ALPHA_PER_K, REFERENCE_C, ThermalModel, ThermalSettings, heating_factor};
