//! The runtime of every FDI process: what each one does around its own
//! state machine, written once.
//!
//! ```text
//! parse → configuration → instance lock → logging → signals → ports
//!       → real time last → READY=1 → loop { wait → step → WATCHDOG=1 }
//!       → STOPPING=1 → final checkpoint, flush → exit code
//! ```
//!
//! - [`process`]: that skeleton ([`process::main`], [`Process`]) and the
//!   one error formatter ([`one_line`]).
//! - [`wait`]: the one way a process loop sleeps: listeners, a deadline, a
//!   tick, in one `ppoll(2)` ([`wait::Wait`]).
//! - [`config`]: the layered TOML configuration, one schema of tables
//!   ([`config::Table`]), with the origin of every key.
//! - [`args`]: the command lines of the binaries, typed once.
//! - [`lock`]: one owner per instance and process kind ([`InstanceLock`]).
//! - [`logging`]: one `tracing` set-up, journal-aware.
//! - [`supervisor`]: `READY=1`, `WATCHDOG=1`, `STOPPING=1` for systemd.
//! - [`realtime`]: core pinning, SCHED_FIFO, mlockall ([`Realtime`]).
//! - [`state`]: the per-instance state directory.
//! - [`storage`]: rotating whole-line logs under a disk budget
//!   ([`RotatingLog`], [`LogThread`]).
//! - [`latency`], [`hlog`]: the latency histograms of the stamps and their
//!   HdrHistogram interval log.
#![warn(missing_docs)]

pub mod args;
pub mod config;
pub mod hlog;
pub mod latency;
pub mod lock;
pub mod logging;
pub mod process;
pub mod realtime;
pub mod state;
pub mod storage;
pub mod supervisor;
pub mod wait;

pub use config::{ConfigError, ConfigFile};
pub use lock::{InstanceLock, LockError};
pub use process::{Process, one_line};
pub use realtime::Realtime;
pub use shared::shutdown;
pub use storage::{LogStats, LogThread, RotatingLog, StorageConfig};
