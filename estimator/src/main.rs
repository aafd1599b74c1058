//! `estimator`: parses the command line and hands over to
//! [`estimator::run`] or [`estimator::replay_files`].

use std::path::PathBuf;
use std::process::ExitCode;
use std::time::{Duration, Instant};

use clap::{Parser, Subcommand};
use shared::Delivery;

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

fn load_config(
    instance: &str,
    path: Option<&std::path::Path>,
) -> anyhow::Result<estimator::Config> {
    let file = runtime::config::load_for(instance, path)?;
    Ok(estimator::Config::from_file(&file)?)
}

fn real_main(cli: Cli) -> anyhow::Result<()> {
    let config = load_config(&cli.a.common.instance, cli.a.common.config.as_deref())?;
    match cli.command {
        Some(Command::Replay { input, output }) => {
            config.validate()?;
            let mut est = estimator::MotorEstimator::new(config.rls(), config.model())?;
            let start = Instant::now();
            let summary = estimator::replay_files(&input, &output, &mut est)?;
            let secs = start.elapsed().as_secs_f64();
            let c = summary.counters;
            tracing::info!(
                rows = summary.rows,
                updates = c.updates,
                skipped_low_pwm = c.skipped_low_pwm,
                skipped_low_excitation = c.skipped_low_excitation,
                lost_frames = c.lost_frames,
                covariance_resets = c.covariance_resets,
                trace_clamps = c.trace_clamps,
                seconds = secs,
                frames_per_s = summary.rows as f64 / secs.max(1e-9),
                "replay done"
            );
            Ok(())
        }
        None => {
            shared::ipc::validate_instance(&cli.a.common.instance)?;
            let mut opts = estimator::RunOptions::from_config(config)?;
            opts.instance = cli.a.common.instance;
            if cli.a.common.lossless {
                opts.delivery = Delivery::Lossless;
            }
            // A path on the command line is the caller's (relative to the
            // working directory); one in the config file, or the default,
            // lives in the state directory, so the unit's working
            // directory `/` plays no part.
            opts.checkpoint = match cli.a.checkpoint {
                Some(path) => Some(std::path::absolute(&path)?),
                None => {
                    let dir =
                        runtime::state::resolve(&opts.instance, cli.a.common.state_dir.as_deref())?;
                    Some(match opts.checkpoint.take() {
                        Some(p) => dir.join(p),
                        None => dir.join("estimator.ckpt"),
                    })
                }
            };
            if let Some(ms) = cli.a.checkpoint_interval_ms {
                opts.checkpoint_interval = Duration::from_millis(ms);
            }
            estimator::run(&opts)?;
            Ok(())
        }
    }
}

fn init_logging() {
    runtime::logging::init("info");
}

fn one_line(s: &str) -> String {
    s.split_whitespace().collect::<Vec<_>>().join(" ")
}

fn main() -> ExitCode {
    let cli: Cli = runtime::args::parse_or_exit("estimator");
    init_logging();
    match real_main(cli) {
        Ok(()) => ExitCode::SUCCESS,
        Err(e) => {
            // Each error's Display already names its cause: `{e}`, not the chain.
            eprintln!("estimator: {}", one_line(&e.to_string()));
            ExitCode::FAILURE
        }
    }
}
