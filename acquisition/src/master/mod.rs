//! acquisition: the FDI-master's side of the serial line (SPEC §2).
//!
//! [`run()`] opens the port, sends the request, decodes with the shared
//! [`shared::FrameDecoder`], stamps and publishes every valid [`shared::Frame`] on
//! `fdi/<instance>/frames`, supervises the link (deadline misses,
//! re-requests, reopening a vanished port) and reports [`shared::LinkHealth`] on
//! `fdi/<instance>/link` once a second. [`Recorder`] writes `--record`.

pub mod config;
pub mod record;
pub mod run;

pub use config::{AcqConfig, LinkConfig};
pub use record::Recorder;
pub use run::{AcqError, AcqSummary, run};
