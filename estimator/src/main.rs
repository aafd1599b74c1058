//! `estimator`: parses the command line and hands over to
//! [`estimator::main`] (the live process) or [`estimator::replay_main`].

use std::path::PathBuf;
use std::process::ExitCode;

use clap::{Parser, Subcommand};
use runtime::process::Binary;

/// Fixed-period RLS of the motor's R and K_E (paper eq. 16–18): frames in on
/// fdi/INSTANCE/frames, one estimate per frame out on fdi/INSTANCE/estimates.
#[derive(Debug, Parser)]
#[command(name = "estimator", version, args_conflicts_with_subcommands = true)]
struct Cli {
    /// The command line of the live estimator, as `runtime::args` describes it.
    #[command(flatten)]
    a: runtime::args::EstimatorArgs,
    #[command(subcommand)]
    command: Option<Command>,
}

#[derive(Debug, Subcommand)]
enum Command {
    /// Run the same estimator offline over a CSV recording of frames.
    Replay {
        /// Frames in acquisition's CSV format (seq,t_sample_ns,ph1_a,ph2_a,ib_a,pwm,rpm).
        #[arg(long)]
        input: PathBuf,
        /// Estimates CSV to write (seq,r_ohm,ke_v_per_rpm,…).
        #[arg(long)]
        output: PathBuf,
    },
}

fn main() -> ExitCode {
    Binary::new("estimator").run(|cli: Cli| match cli.command {
        Some(Command::Replay { input, output }) => estimator::replay_main(&cli.a, &input, &output),
        None => estimator::main(&cli.a),
    })
}
