//! `acquisition`: the FDI-master's serial side (SPEC §2).
//!
//! ```text
//! acquisition --port /dev/ttyUSB0 [--config fdi.toml] [--instance motor0] [--record frames.csv] [--lossless]
//! ```

use std::process::ExitCode;

use runtime::process::Binary;

/// Reads one smart network board over a serial line and publishes every
/// valid frame on fdi/INSTANCE/frames.
#[derive(Debug, clap::Parser)]
#[command(name = "acquisition", version)]
struct Cli {
    /// The command line, as `runtime::args` describes it for every user.
    #[command(flatten)]
    a: runtime::args::AcquisitionArgs,
}

fn main() -> ExitCode {
    Binary::new("acquisition").run(|cli: Cli| acquisition::master::main(cli.a))
}
