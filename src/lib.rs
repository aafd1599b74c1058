//! `fdi`: the launcher of the BLDC fault-diagnosis system (the FDI-master of
//! Suh & Woo), and where its end-to-end latency is measured.
//!
//! ```text
//! board-sim ──pty──▶ acquisition ──▶ estimator ──▶ classifier ──▶ screen + diagnosis.csv
//!      │                                                   └──▶ plant-link ──▶ MQTT (when [mqtt] host is set)
//!      └──────────── truth ───────────────────────────────┐
//!                                                  fdi (this crate): timeline, latency
//! ```
//!
//! The crate by concern; each uses only the ones above it:
//!
//! - [`orchestra`]: one instance plan ([`orchestra::Plan`]: acquisition,
//!   estimator, classifier, plant-link when configured, board-sim in the
//!   lab), the supervisor, running one instance (`fdi run --port`) and many
//!   (a plant file).
//! - [`lab`]: the system on board-sim, measured: the demo, the benchmarks,
//!   the truth join, the timeline, the summaries and the plots.
//! - [`ops`]: `fdi check`, `fdi config`, `fdi top`, `fdi units`.
//!
//! [`cli`] is the command line and its dispatch to these; `main.rs` only calls it.
#![warn(missing_docs)]

/// The latency histograms and their `.hlog` live in `runtime` (the classifier keeps them).
pub use runtime::{hlog, latency};

pub mod cli;
pub mod lab;
pub mod ops;
pub mod orchestra;
