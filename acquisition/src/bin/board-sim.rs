//! `board-sim`: the simulated smart network board and motor (SPEC §5).
//!
//! ```text
//! board-sim --link /tmp/fdi-tty [--fast] [--scenario paper-1] [--profile paper] [--seed 1]
//! board-sim --port /dev/ttyUSB1 ...
//! ```
//! Prints `ready <link> -> <device>` on stdout once the line is up.

use std::io::Write;
use std::time::Duration;

use acquisition::sim::{Line, Profile, Scenario, SimConfig, run};
use anyhow::{Context, bail};
use clap::Parser;

/// The simulated smart network board: speaks wire protocol v1 on a
/// pseudo-terminal or a serial port and publishes the truth of each frame.
#[derive(Debug, Parser)]
#[command(name = "board-sim", version)]
struct Args {
    /// The command line, as `runtime::args` describes it for every user.
    #[command(flatten)]
    a: runtime::args::BoardSimArgs,
}

fn main() {
    acquisition::init_logging();
    if let Err(e) = real_main() {
        eprintln!("board-sim: {e:#}");
        std::process::exit(1);
    }
}

fn real_main() -> anyhow::Result<()> {
    let args = Args::parse().a;
    shared::ipc::validate_instance(&args.instance)?;
    shared::shutdown::install().context("installing signal handlers")?;
    let Some(profile) = Profile::by_name(&args.profile) else {
        bail!("profile {:?} is neither paper nor ideal", args.profile);
    };
    let mut scenario = Scenario::load(&args.scenario)?;
    if let Some(d) = args.duration {
        if !(d.is_finite() && d > 0.0) {
            bail!("--duration {d} must be a positive number of seconds");
        }
        scenario.duration_s = d;
    }
    if !(args.linger.is_finite() && args.linger >= 0.0) {
        bail!("--linger {} must be a non-negative number of seconds", args.linger);
    }
    let line = match (args.link, args.port) {
        (Some(l), None) => Line::Pty(l),
        (None, Some(p)) => Line::Port(p),
        _ => bail!("give exactly one of --link <path> or --port <device>"),
    };
    // One board-sim per instance: a second would publish a second truth.
    let _lock = runtime::InstanceLock::acquire(&args.instance, "board-sim")?;
    let mut cfg = SimConfig::new(line);
    cfg.fast = args.fast;
    cfg.profile = profile;
    cfg.scenario = scenario;
    cfg.seed = args.seed;
    cfg.instance = args.instance;
    cfg.publish_truth = !args.no_truth;
    cfg.linger = Duration::from_secs_f64(args.linger);
    let summary = run(cfg, |name| {
        let mut out = std::io::stdout().lock();
        let _ = writeln!(out, "ready {name}");
        let _ = out.flush();
    })?;
    tracing::info!(?summary, "board-sim done");
    Ok(())
}
