//! `acquisition`: the FDI-master's serial side (SPEC §2).
//!
//! ```text
//! acquisition --port /dev/ttyUSB0 [--config fdi.toml] [--instance motor0] [--record frames.csv] [--lossless]
//! ```

use acquisition::master::{AcqConfig, LinkConfig, run};
use anyhow::{Context, bail};
use clap::Parser;
use shared::Scaling;

/// Reads one smart network board over a serial line and publishes every
/// valid frame on fdi/INSTANCE/frames.
#[derive(Debug, Parser)]
#[command(name = "acquisition", version)]
struct Args {
    /// The command line, as `runtime::args` describes it for every user.
    #[command(flatten)]
    a: runtime::args::AcquisitionArgs,
}

fn main() {
    acquisition::init_logging();
    if let Err(e) = real_main() {
        eprintln!("acquisition: {e:#}");
        std::process::exit(1);
    }
}

fn real_main() -> anyhow::Result<()> {
    let args = Args::parse().a;
    shared::ipc::validate_instance(&args.common.instance)?;
    let file = runtime::config::load_for(&args.common.instance, args.common.config.as_deref())?;
    let mut link: LinkConfig = file.table("link")?;
    let scaling: Scaling = file.table("scaling")?;
    scaling.validate()?;
    if let Some(b) = args.baud {
        link.baud = b;
    }
    if let Some(p) = args.period_ms {
        link.period_ms = p;
    }
    link.validate()?;
    let Some(port) = args.port.or_else(|| link.port.clone()) else {
        bail!("no serial port: give --port <device> or set port in the [link] table");
    };
    let storage = file.storage()?;
    let state_dir =
        runtime::state::resolve(&args.common.instance, args.common.state_dir.as_deref())?;
    shared::shutdown::install().context("installing signal handlers")?;
    let cfg = AcqConfig {
        port,
        link,
        scaling,
        instance: args.common.instance,
        lossless: args.common.lossless,
        record: args.record,
        state_dir,
        storage,
        max_frames: args.max_frames,
        wait_subscribers: args.wait_subscribers,
    };
    let summary = run(&cfg)?;
    tracing::debug!(?summary, "done");
    Ok(())
}
