//! acquisition: the FDI-master's side of the serial line (SPEC §2).
//!
//! [`run()`] opens the port, sends the request, decodes with the shared
//! [`shared::FrameDecoder`], stamps and publishes every valid [`shared::Frame`] on
//! `fdi/<instance>/frames`, supervises the link (deadline misses,
//! re-requests, reopening a vanished port) and reports [`shared::LinkHealth`] on
//! `fdi/<instance>/link` once a second. [`Recorder`] writes `--record`.
//!
//! - [`machine`]: the loop as a state machine ([`Acquisition`]) on any
//!   [`crate::transport::Transport`], [`Clock`] and [`Sink`];
//! - [`pacing`]: when to wake for the next frame (once per frame, not per
//!   byte, when the frames come at the period);
//! - [`run()`]: the machine on the serial port, CLOCK_MONOTONIC and iceoryx2;
//! - [`resolve`]: the settings of a run ([`AcqConfig`]) from the instance's
//!   configuration (`[link]`, [`LinkConfig`]) and command line.

pub mod config;
pub mod machine;
pub mod pacing;
pub mod record;
pub mod run;

pub use config::{AcqConfig, LinkConfig, ResolveError, resolve};
pub use machine::{AcqSummary, Acquisition, Clock, MonotonicClock, Params, Sink};
pub use record::Recorder;
pub use run::{AcqError, main, run};
