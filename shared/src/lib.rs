//! What every FDI process shares, and the only crate they all depend on.
//!
//! ```text
//! board ──RS-485──▶ acquisition ──Frame──▶ estimator ──Estimate──▶ classifier ──Diagnosis──▶
//! ```
//!
//! - [`protocol`]: wire protocol v1 (SPEC §2): [`Command`], [`RawFrame`], the
//!   streaming [`FrameDecoder`].
//! - [`scaling`]: raw codes ↔ physical units ([`Scaling`]).
//! - [`messages`]: the iceoryx2 message types ([`Frame`], [`Estimate`],
//!   [`Diagnosis`], [`LinkHealth`], [`Truth`]) with their [`Stamps`].
//! - [`ipc`]: service names `fdi/<instance>/…` and the [`Outlet`] / [`Inlet`]
//!   pairs every process publishes and subscribes with.
//! - [`clock`]: CLOCK_MONOTONIC in ns and absolute-time sleeps.
//! - [`shutdown`]: SIGINT / SIGTERM as a flag.
//! - [`config`]: the one TOML config file, a table per process.
//! - [`realtime`]: core pinning, SCHED_FIFO, mlockall ([`Realtime`]).
//! - [`state`]: the per-instance state directory.
//! - [`lock`]: one owner per instance and process kind ([`InstanceLock`]).
//! - [`storage`]: rotating whole-line logs under a disk budget that a full
//!   disk pauses but never stops ([`RotatingLog`], [`LogThread`]).
//! - [`supervisor`]: `READY=1` and the watchdog pings for systemd ([`supervisor::Watchdog`]).
#![warn(missing_docs)]

pub mod alloc_count;
pub mod args;
pub mod clock;
pub mod config;
pub mod hlog;
pub mod ipc;
pub mod latency;
pub mod line;
pub mod lock;
pub mod logging;
pub mod messages;
pub mod paper;
pub mod protocol;
pub mod realtime;
pub mod scaling;
pub mod shutdown;
pub mod state;
pub mod storage;
pub mod supervisor;

pub use clock::{monotonic_ns, sleep_until_ns};
pub use config::{ConfigError, ConfigFile};
pub use ipc::{DEFAULT_INSTANCE, Delivery, Inlet, IpcError, Outlet, Topic, service_name};
pub use lock::{InstanceLock, LockError};
pub use messages::{
    CLASS_NONE, CLASS_UNKNOWN, Diagnosis, DiagnosisState, Estimate, EstimatorCounters, Frame,
    LatencySummary, LinkHealth, MAX_CLASSES, RawCodes, Stamps, Stats, Truth, gate, link_fault,
};
pub use protocol::{
    BAUD, COMMAND_LEN, Command, CommandDecodeError, CommandKind, DecodeStats, FRAME_LEN,
    FRAME_WIRE_TIME, FrameDecodeError, FrameDecoder, RawFrame,
};
pub use realtime::Realtime;
pub use scaling::{Sample, Scaling, ScalingError};
pub use storage::{LogStats, LogThread, RotatingLog, StorageConfig};
