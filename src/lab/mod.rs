//! The lab: the system run on board-sim and measured.
//!
//! - [`demo`]: a watched run on board-sim (`fdi demo`), its summary and
//!   its files; its watch ([`watch`]) joins every frame with its truth
//!   ([`truth`]) and streams the timeline ([`timeline`], `timeline.csv`)
//!   and the plot data ([`stream`]) in bounded memory.
//! - [`plots`]: the PNG plots (the paper's Fig. 8 and 9, and the latency).
//! - [`bench_diagnosis`]: isolation delays and false alarms, per model.
//! - [`bench_motors`]: the same across motors, each commissioned first,
//!   under a duty with set-point changes.
//! - [`bench_latency`]: what the pipeline costs per frame, one motor or N,
//!   beside the machine's own floor ([`floor`]).
//!
//! The lab runs the instances through [`crate::orchestra`], with the same
//! plan as a real motor plus its board-sim.

pub mod bench_diagnosis;
pub mod bench_latency;
pub mod bench_motors;
pub mod demo;
pub mod floor;
pub mod plots;
pub mod stream;
pub mod timeline;
pub mod truth;
pub mod watch;
