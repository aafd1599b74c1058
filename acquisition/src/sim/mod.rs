//! board-sim: the simulated smart network board and its motor (SPEC §5).
//!
//! - [`Board`] builds frame after frame from the [`Motor`] model under a
//!   [`Profile`] and a [`Scenario`].
//! - [`Link`] applies the scenario's link faults to the bytes.
//! - [`run()`] puts them on a serial line, paced in real time or as
//!   fast as the reader takes them, and publishes the truth.

pub mod board;
pub mod calibration;
pub mod link;
pub mod motor;
pub mod profile;
pub mod run;
pub mod scenario;

pub use board::{Board, BoardSample, Prbs};
pub use link::{Impaired, Link, LinkAction};
pub use motor::{Motor, MotorParams, MotorState, ThermalParams};
pub use profile::{N_CLASSES, Profile};
pub use run::{Line, SimConfig, SimError, SimSummary, run};
pub use scenario::{LinkFault, LinkFaultKind, Scenario, ScenarioError};
