//! `plant-link`: parses the command line and hands over to [`plant_link::main`].

use std::process::ExitCode;

use runtime::process::Binary;

/// Publishes fdi/INSTANCE/diagnosis to the plant's MQTT broker ([mqtt] in
/// the configuration): the state (retained), one event per change (queued
/// on disk while the broker is away) and online/offline.
#[derive(Debug, clap::Parser)]
#[command(name = "plant-link", version)]
struct Cli {
    /// The command line of the plant link, as `runtime::args` describes it.
    #[command(flatten)]
    a: runtime::args::PlantLinkArgs,
}

fn main() -> ExitCode {
    Binary::new("plant-link").run(|cli: Cli| plant_link::main(cli.a))
}
