//! `board-sim`: the simulated smart network board and motor (SPEC §5).
//!
//! ```text
//! board-sim --link /tmp/fdi-tty [--fast] [--scenario paper-1] [--profile paper] [--seed 1]
//! board-sim --port /dev/ttyUSB1 ...
//! ```
//! Prints `ready <link> -> <device>` on stdout once the line is up.

use std::process::ExitCode;

use runtime::process::Binary;

/// The simulated smart network board: speaks wire protocol v1 on a
/// pseudo-terminal or a serial port and publishes the truth of each frame.
#[derive(Debug, clap::Parser)]
#[command(name = "board-sim", version)]
struct Cli {
    /// The command line, as `runtime::args` describes it for every user.
    #[command(flatten)]
    a: runtime::args::BoardSimArgs,
}

fn main() -> ExitCode {
    Binary::new("board-sim").run(|cli: Cli| acquisition::sim::main(cli.a))
}
