//! The estimator: fixed-period recursive least squares of the motor's R and
//! K_E (paper eq. 16–18, SPEC §3), one estimate per frame.
//!
//! ```text
//! acquisition ──Frame──▶ [ estimator ] ──Estimate──▶ classifier
//!   fdi/<instance>/frames              fdi/<instance>/estimates
//! ```
//!
//! - [`Rls`]: RLS over `N` parameters on nalgebra static matrices, with
//!   forgetting and guards (excitation, positive definite P, bounded trace,
//!   reset), made from [`RlsSettings`] or [`RlsBuilder`].
//! - [`MotorEstimator`]: the process model v̄ = R·ī + K_E·ω around an
//!   `Rls<2>`; [`Frame`](shared::Frame) in, [`Estimate`](shared::Estimate)
//!   out, with the [`EstimatorCounters`](shared::EstimatorCounters).
//! - [`Checkpoint`] / [`CheckpointWriter`]: θ̂ and P on disk, written
//!   atomically, so a restart resumes.
//! - [`run`]: the `estimator` process (a wait on the frame event with a
//!   deadline per period) around a [`Session`], whose steps (frame,
//!   deadline, tick, reset, shutdown) tests drive in-process;
//!   [`replay_files`]: the same estimator over a CSV recording.
//! - [`Gate`]: which frames may update the estimate (plausibility and the
//!   innovation against the change detector's model), the guard against
//!   corruptions the frame's checksum cannot see.
//! - [`Config`]: the `[estimator]` and `[motor]` tables of the config file.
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
mod model;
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
pub use config::{Config, EstimatorConfig, MotorConfig, Timing};
pub use gate::{Gate, GateSettings};
pub use model::{ModelSettings, MotorEstimator, Observation, SettingsError};
pub use replay::{INPUT_HEADER, OUTPUT_HEADER, ReplayError, ReplaySummary, replay, replay_files};
pub use rls::{
    Outcome, Rls, RlsBuilder, RlsCounters, RlsSettings, RlsSettingsError, RlsState, RlsStateError,
    UpdateReport,
};
pub use run::{RunError, RunOptions, RunSummary, resume_or_fresh, run};
pub use session::{
    BATCH, Batch, FrameSource, Outputs, STATS_NS, Session, SessionSettings, THROTTLE_NS,
};
pub use thermal::{COPPER_ALPHA_PER_K, REFERENCE_C, ThermalModel, ThermalSettings, heating_factor};
