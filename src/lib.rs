//! `fdi`: the launcher of the BLDC fault-diagnosis system (the FDI-master of
//! Suh & Woo), and where its end-to-end latency is measured.
//!
//! ```text
//! board-sim ──pty──▶ acquisition ──▶ estimator ──▶ classifier ──▶ screen + diagnosis.csv
//!      └──────────── truth ───────────────────────────────┐
//!                                                  fdi (this crate): timeline, latency
//! ```
//!
//! - [`system::run`] starts every process of one instance, watches the
//!   frames, diagnoses and truth, stops everything cleanly, and writes the
//!   summary ([`report`]) and the latency histograms ([`latency`]).
//! - [`check`] tells an installer what an instance still lacks (`fdi check`).
//! - [`procs`] finds, starts and stops the process binaries.
//! - [`plots`] draws the run as PNG (the paper's Fig. 8 and 9, and the latency).
#![warn(missing_docs)]

/// The latency histograms and their `.hlog` live in `shared` (the classifier keeps them).
pub use shared::{hlog, latency};

pub mod bench;
pub mod check;
pub mod fleet;
pub mod plots;
pub mod procs;
pub mod report;
pub mod stream;
pub mod system;
pub mod top;
