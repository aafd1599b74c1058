//! `classifier`: parses the command line ([`classifier::cli::Cli`]) and
//! hands over to the library, one function per command.

use std::process::ExitCode;

use classifier::cli::{self, Cli, Command};
use runtime::process::Binary;

fn main() -> ExitCode {
    // The live classifier sets up its logging once its settings are known:
    // into the dashboard while that owns the terminal.
    Binary::new("classifier").logging_by_run().run(|c: Cli| match &c.command {
        None => cli::serve(&c.run),
        Some(Command::Train(a)) => cli::train(a),
        Some(Command::Watch(a)) => cli::watch(a),
        Some(Command::Classify(a)) => cli::classify(a),
    })
}
