//! The wire contract of the FDI system: what a board, the processes of an
//! instance and any tool that reads a running instance agree on, byte for
//! byte. It holds no process machinery (that is `runtime`), so a tool that
//! only reads the services depends on this crate alone.
//!
//! ```text
//! board ──RS-485──▶ acquisition ──Frame──▶ estimator ──Estimate──▶ classifier ──Diagnosis──▶
//! ```
//!
//! - [`protocol`]: wire protocol v1: [`Command`], [`RawFrame`], the
//!   streaming [`FrameDecoder`].
//! - [`scaling`]: raw codes ↔ physical units ([`Scaling`]).
//! - [`line`]: what the frame checksum cannot see, and the line's quality.
//! - [`messages`]: the iceoryx2 message types ([`Frame`], [`Estimate`],
//!   [`Diagnosis`], [`LinkHealth`], [`Truth`], [`Stats`]) with their
//!   [`Stamps`] and the [`MotorState`] that estimates, diagnoses and
//!   summaries share.
//! - [`ipc`]: typed topics ([`Topic`], one constant per service in
//!   [`topic`]), service names `fdi/<instance>/…` and the [`Outlet`] /
//!   [`Inlet`] pairs every process publishes and subscribes with.
//! - [`paper`]: the paper's fault classes and Table 4.
//! - [`clock`]: CLOCK_MONOTONIC in ns, the one clock every stamp is on, and
//!   absolute-time sleeps.
//! - [`shutdown`]: SIGINT / SIGTERM as the process-wide stop flag that the
//!   blocking waits of [`ipc`] honour.
#![warn(missing_docs)]

pub mod clock;
pub mod ipc;
pub mod line;
pub mod messages;
pub mod paper;
pub mod protocol;
pub mod scaling;
pub mod shutdown;

pub use clock::{monotonic_ns, sleep_until_ns};
pub use ipc::{DEFAULT_INSTANCE, Delivery, Inlet, IpcError, Outlet, Topic, service_name, topic};
pub use messages::{
    CLASS_NONE, CLASS_UNKNOWN, Departure, Diagnosis, DiagnosisState, Estimate, EstimatorCounters,
    Frame, LatencySummary, LinkHealth, MAX_CLASSES, MotorState, RawCodes, Stamps, Stats, Truth,
    gate, link_fault, why,
};
pub use protocol::{
    BAUD, COMMAND_LEN, Command, CommandDecodeError, CommandKind, DecodeStats, FRAME_LEN,
    FRAME_WIRE_TIME, FrameDecodeError, FrameDecoder, RawFrame,
};
pub use scaling::{Sample, Scaling, ScalingError};
