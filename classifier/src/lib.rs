//! The FDI-master's classifier: Gaussian Bayes fault diagnosis (paper
//! eq. 19–22, SPEC §4) of the estimator's R̂ (and K̂_E), on screen and in a
//! file.
//!
//! ```text
//! board ──▶ acquisition ──Frame──▶ estimator ──Estimate──▶ classifier ──Diagnosis──▶ fdi/<instance>/diagnosis
//!                 └──────────────LinkHealth─────────────────────┘  └──▶ dashboard / plain lines, diagnosis log CSV
//! ```
//!
//! The last process of the pipeline. It subscribes `fdi/<instance>/estimates`
//! and `fdi/<instance>/link`, and publishes one [`shared::Diagnosis`] per
//! estimate on `fdi/<instance>/diagnosis`, with the estimate's stamps plus
//! its own. It depends on no other process crate, only on [`shared`] (the
//! wire contract) and [`runtime`] (the process skeleton, configuration,
//! storage), and reads the `[motor]` table through [`estimator`]'s own
//! settings struct, to refuse a model on a feature the estimator does not
//! produce.
//!
//! Principal types:
//! - [`GaussianBayes`]: the classifier over `D` features, const-generic, on
//!   the stack; [`Classification`]: discriminants (eq. 22), posteriors
//!   (eq. 20, by log-sum-exp) and squared Mahalanobis distances.
//! - [`Model`]: features, classes, means, covariances, priors — from a TOML
//!   model file ([`model`] documents the format) or built in
//!   ([`Model::paper`], Table 4 on R); or commissioned
//!   ([`Model::commissioned`]): a [`HealthyModel`] (the healthy motor's
//!   features, what `fdi commission` writes) and its fault classes as
//!   departures from it ([`FaultSignature`], `[[classifier.fault]]`).
//! - [`Hysteresis`]: a class is reported only once it has held for a number
//!   of consecutive estimates; before that [`shared::CLASS_NONE`].
//! - [`Diagnoser`]: [`shared::Estimate`] → [`shared::Diagnosis`]: model,
//!   unknown bound ([`chi2_quantile`]), hysteresis.
//! - [`DiagnosisLog`]: the rotating, whole-line CSV log, written off the
//!   diagnosis path ([`diagnosis_log`] documents the columns).
//! - [`WarmState`]: the last reported class in the state directory, so a
//!   restart reports it again at once.
//! - [`Monitor`] and [`dashboard::render`]: what the screen shows.
//! - [`ClassifierConfig`]: the `[classifier]` table; [`resolve`]: the one
//!   resolver of the [`Settings`] a run uses (the configuration's layers,
//!   the flags, the model, `[link] period_ms`, `[storage]`), called by the
//!   process, `fdi check` and the launcher.
//! - [`Classifier`]: the state machine (estimates, link health, a tick a
//!   second in; diagnoses and the instance's [`shared::Stats`] out through
//!   [`Outputs`]); [`run`]: the process that feeds it.
//! - [`cli`]: the command line and the body of each command (the live
//!   classifier, `train`, `classify`, `watch`).
//! - [`Trainer`] and [`classify_file`]: what `train` and `classify` do.
#![warn(missing_docs)]

mod bayes;
mod chi2;
pub mod cli;
mod config;
mod csvio;
mod diagnoser;
pub mod diagnosis_log;
mod error;
mod fmt;
mod hysteresis;
mod latency_log;
pub mod logging;
pub mod model;
mod offline;
mod screen;
/// The terminal taken over by a full-screen view (the dashboard, `fdi top`).
pub use screen::tui::RawTerminal;
mod run;
mod service;
mod train;
mod warm;
pub mod watch;

pub use bayes::{ClassSpec, Classification, GaussianBayes};
pub use chi2::{chi2_cdf, chi2_quantile};
pub use config::{ClassifierConfig, ScreenMode, Settings, SettingsError, apply_flags, resolve};
pub use csvio::CsvReader;
pub use diagnoser::Diagnoser;
pub use diagnosis_log::{DiagnosisLog, LogItem};
pub use error::{ClassDefect, CsvError, LogError, ModelError, OfflineError, RunError, TrainError};
pub use fmt::class_label;
pub use hysteresis::Hysteresis;
pub use model::{
    ClassEntry, ClassView, FaultSignature, Feature, HealthyModel, Model, SPEED_MARGIN_FRACTION,
    SPEED_MARGIN_MIN_RPM,
};
pub use offline::{classify_file, classify_stream};
pub use run::run;
pub use screen::{Counters, History, Monitor, Percentiles, View, dashboard};
pub use service::{Classifier, Outputs, RunSummary};
pub use train::{Priors, Trainer};
pub use warm::{WarmState, model_identity};
