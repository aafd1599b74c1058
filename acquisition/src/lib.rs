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

/// Logs to stderr through `tracing` (colour only on a terminal); `RUST_LOG`
/// filters, info by default. Levels: error = fatal or data lost, warn =
/// degraded but running, info = lifecycle, debug = periodic stats, trace =
/// per frame.
/// Under systemd the journal stamps each line, so no time is written.
pub fn init_logging() {
    let builder = tracing_subscriber::fmt()
        .with_writer(std::io::stderr)
        .with_ansi(std::io::IsTerminal::is_terminal(&std::io::stderr()))
        .with_env_filter(
            tracing_subscriber::EnvFilter::try_from_default_env().unwrap_or_else(|_| "info".into()),
        );
    if shared::supervisor::stderr_is_journal() {
        builder.without_time().init();
    } else {
        builder.init();
    }
}

pub mod master;
pub mod sim;
pub mod transport;
