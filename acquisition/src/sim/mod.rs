//! board-sim: the simulated smart network board and its motor (SPEC §5).
//!
//! - [`Board`] builds frame after frame from the [`Motor`] model under a
//!   [`Profile`] (built in, or a motor file: [`motor_file`]) and a
//!   [`Scenario`] (faults, the drive's duty, link faults).
//! - [`Link`] applies the scenario's link faults to the bytes.
//! - [`run()`] puts them on a serial line, paced in real time or as
//!   fast as the reader takes them, and publishes the truth.
//! - [`resolve`]: the settings of a run ([`SimConfig`]) from the
//!   `[board_sim]` table ([`BoardSimConfig`]) and the command line.

pub mod board;
pub mod calibration;
pub mod config;
pub mod link;
pub mod motor;
pub mod motor_file;
pub mod profile;
pub mod run;
pub mod scenario;

pub use board::{Board, BoardSample, Prbs};
pub use config::{BoardSimConfig, Line, ResolveError, SimConfig, resolve};
pub use link::{Impaired, Link, LinkAction};
pub use motor::{Motor, MotorParams, MotorState, ThermalParams};
pub use motor_file::MotorFileError;
pub use profile::{FaultEffect, N_CLASSES, Profile};
pub use run::{SimError, SimSummary, main, run};
pub use scenario::{
    DUTIES, DriveStep, DutyStep, LinkFault, LinkFaultKind, Scenario, ScenarioError, SetpointStep,
    Target,
};
