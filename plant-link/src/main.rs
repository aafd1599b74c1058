//! `plant-link`: parses the command line and hands over to [`plant_link::run`].

use std::process::ExitCode;

use clap::Parser;

/// Publishes fdi/INSTANCE/diagnosis to the plant's MQTT broker ([mqtt] in
/// the configuration): the state (retained), one event per change (queued
/// on disk while the broker is away) and online/offline.
#[derive(Debug, Parser)]
#[command(name = "plant-link", version)]
struct Cli {
    /// The command line of the plant link, as `runtime::args` describes it.
    #[command(flatten)]
    a: runtime::args::PlantLinkArgs,
}

fn one_line(s: &str) -> String {
    s.split_whitespace().collect::<Vec<_>>().join(" ")
}

fn real_main(cli: Cli) -> anyhow::Result<()> {
    let common = cli.a.common;
    shared::ipc::validate_instance(&common.instance)?;
    let file = runtime::config::load_for(&common.instance, common.config.as_deref())?;
    if !plant_link::is_configured(&file)? {
        // Not an error: the unit is part of every instance's target, and an
        // instance without a broker has nothing to publish.
        let files: Vec<String> = file.files().map(|p| p.display().to_string()).collect();
        tracing::info!(
            "no [mqtt] host for instance {} (read: {}); nothing to publish, exiting",
            common.instance,
            if files.is_empty() { "no config file".to_owned() } else { files.join(", ") }
        );
        runtime::supervisor::ready("no [mqtt] host: nothing to publish");
        runtime::supervisor::stopping();
        return Ok(());
    }
    let settings = plant_link::Settings::resolve(&common.instance, &file)?;
    let state_dir = runtime::state::resolve(&common.instance, common.state_dir.as_deref())?;
    // Every file and the host name are checked before anything starts.
    let connect = plant_link::Connect::prepare(&settings)?;
    plant_link::run(&settings, connect, &state_dir)?;
    Ok(())
}

fn main() -> ExitCode {
    let cli: Cli = runtime::args::parse_or_exit("plant-link");
    runtime::logging::init("info");
    match real_main(cli) {
        Ok(()) => ExitCode::SUCCESS,
        Err(e) => {
            // Each error's Display already names its cause: `{e}`, not the chain.
            eprintln!("plant-link: {}", one_line(&e.to_string()));
            ExitCode::FAILURE
        }
    }
}
