//! The serial side of the FDI-master, and the board it talks to.
//!
//! ```text
//! board-sim ──pty / RS-485──▶ acquisition ──fdi/<instance>/frames──▶ estimator
//! ```
//!
//! - [`master`]: acquisition, the FDI-master's serial side.
//! - [`sim`]: board-sim, the simulated smart network board and motor.
//! - [`transport`]: the serial line behind the [`transport::Transport`] trait.
#![warn(missing_docs)]

pub mod master;
pub mod sim;
pub mod transport;
