//! `fdi`: the launcher of the BLDC fault-diagnosis system (the FDI-master of
//! Suh & Woo), and where its end-to-end latency is measured.
//!
//! ```text
//! board-sim ──pty──▶ acquisition ──▶ estimator ──▶ classifier ──▶ screen + diagnosis.csv
//!      └──────────── truth ───────────────────────────────┐
//!                                                  fdi (this crate): timeline, latency
//! ```
//!
//! - [`system::run`] runs one instance (the demo, `fdi run --port`): in
//!   simulation it watches the frames, diagnoses and truth; it stops
//!   everything cleanly and writes the summary ([`report`]).
//! - [`fleet`] runs many (a plant file, `fdi bench latency --motors N`).
//! - [`supervise`] starts, restarts and holds back one instance's
//!   processes, the same for both.
//! - [`check`] tells an installer what an instance still lacks (`fdi check`).
//! - [`procs`] finds, starts and stops the process binaries.
//! - [`plots`] draws the run as PNG (the paper's Fig. 8 and 9, and the latency).
#![warn(missing_docs)]

/// The latency histograms and their `.hlog` live in `shared` (the classifier keeps them).
pub use runtime::{hlog, latency};

pub mod bench;
pub mod check;
pub mod fleet;
pub mod plots;
pub mod procs;
pub mod report;
pub mod stream;
pub mod supervise;
pub mod system;
pub mod top;
