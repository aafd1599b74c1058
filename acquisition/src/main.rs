//! `acquisition`: the FDI-master's serial side (SPEC §2).
//!
//! ```text
//! acquisition --port /dev/ttyUSB0 [--config fdi.toml] [--instance motor0] [--record frames.csv] [--lossless]
//! ```

use std::path::PathBuf;

use acquisition::master::{AcqConfig, LinkConfig, run};
use anyhow::{Context, bail};
use clap::Parser;
use shared::Scaling;

/// Reads one smart network board over a serial line and publishes every
/// valid frame on fdi/INSTANCE/frames.
#[derive(Debug, Parser)]
#[command(name = "acquisition", version)]
struct Args {
    /// Serial device (or a board-sim --link path). Overrides `[link]` port.
    #[arg(long)]
    port: Option<String>,
    /// Config file (TOML): tables `[link]` and `[scaling]`, read over
    /// /etc/fdi/fdi.toml and /etc/fdi/INSTANCE.toml (later wins).
    #[arg(long)]
    config: Option<PathBuf>,
    /// Instance name: services fdi/INSTANCE/….
    #[arg(long, default_value = shared::DEFAULT_INSTANCE)]
    instance: String,
    /// Write the decoded frames as CSV (the estimator's replay input),
    /// rotated under the instance's disk budget.
    #[arg(long)]
    record: Option<PathBuf>,
    /// The instance's state directory. Default: $STATE_DIRECTORY/INSTANCE,
    /// /var/lib/fdi/INSTANCE as root, else ~/.local/state/fdi/INSTANCE.
    #[arg(long)]
    state_dir: Option<PathBuf>,
    /// Back-pressure instead of discarding when a subscriber is full (for
    /// board-sim --fast runs; never on a real board).
    #[arg(long)]
    lossless: bool,
    /// Line rate. Overrides `[link]` baud.
    #[arg(long)]
    baud: Option<u32>,
    /// Frame period (ms) asked of the board. Overrides `[link]` period_ms.
    #[arg(long)]
    period_ms: Option<u8>,
    /// Stop after this many valid frames.
    #[arg(long)]
    max_frames: Option<u64>,
    /// Before the first request, wait for this many subscribers of the
    /// frames (with --lossless, so that none misses the first frames).
    #[arg(long, default_value_t = 0)]
    wait_subscribers: usize,
}

fn main() {
    acquisition::init_logging();
    if let Err(e) = real_main() {
        eprintln!("acquisition: {e:#}");
        std::process::exit(1);
    }
}

fn real_main() -> anyhow::Result<()> {
    let args = Args::parse();
    shared::ipc::validate_instance(&args.instance)?;
    let file = shared::config::load_for(&args.instance, args.config.as_deref())?;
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
    let state_dir = shared::state::resolve(&args.instance, args.state_dir.as_deref())?;
    shared::shutdown::install().context("installing signal handlers")?;
    let cfg = AcqConfig {
        port,
        link,
        scaling,
        instance: args.instance,
        lossless: args.lossless,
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
