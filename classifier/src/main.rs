//! `classifier`: parses the command line and hands over to the library.

use std::path::PathBuf;
use std::process::ExitCode;

use anyhow::{Context, Result, bail};
use clap::{Args, Parser, Subcommand, ValueEnum};

use classifier::{ClassifierConfig, Feature, Model, Overrides, Priors, ScreenMode, Settings};

/// Gaussian Bayes fault diagnosis of a BLDC motor (paper eq. 19–22):
/// subscribes fdi/INSTANCE/estimates, publishes fdi/INSTANCE/diagnosis,
/// shows a dashboard (or plain lines) and writes a diagnosis log.
#[derive(Debug, Parser)]
#[command(name = "classifier", version)]
struct Cli {
    #[command(subcommand)]
    command: Option<Command>,
    #[command(flatten)]
    run: RunArgs,
}

#[derive(Debug, Args)]
struct RunArgs {
    /// The command line of the live classifier, as `runtime::args` describes it.
    #[command(flatten)]
    a: runtime::args::ClassifierArgs,
}

fn screen_mode(s: runtime::args::Screen) -> ScreenMode {
    match s {
        runtime::args::Screen::Auto => ScreenMode::Auto,
        runtime::args::Screen::Tui => ScreenMode::Tui,
        runtime::args::Screen::Plain => ScreenMode::Plain,
        runtime::args::Screen::Off => ScreenMode::Off,
    }
}

#[derive(Debug, Clone, Copy, ValueEnum)]
enum PriorsArg {
    Equal,
    Frequency,
}

#[derive(Debug, Subcommand)]
enum Command {
    /// Trains a model: per-class mean and covariance from labeled estimates.
    Train {
        /// Estimates CSV with a `class` column (0–7) and the feature columns
        /// (repeatable).
        #[arg(long)]
        input: Vec<PathBuf>,
        /// `CLASS=FILE`: every row of estimates CSV FILE is of class CLASS
        /// (repeatable; e.g. `estimator replay` output of a run in one class).
        #[arg(long, value_name = "CLASS=FILE")]
        labeled: Vec<String>,
        /// Leave out the first S seconds (at 20 ms a row) of each file.
        #[arg(long, value_name = "S", default_value_t = 0.0)]
        skip_s: f64,
        /// Model file to write (TOML).
        #[arg(long)]
        output: PathBuf,
        /// Features, one or two of: r_ohm (r), ke_v_per_rpm (ke), r20_ohm
        /// (r20), r20_norm_ohm (r20n), i_mean_a (i); e.g. `r20n,i`.
        #[arg(long, default_value = "r")]
        features: String,
        /// Priors: equal (1/n, as the paper) or frequency (share of the rows).
        #[arg(long, value_enum, default_value = "equal")]
        priors: PriorsArg,
    },
    /// Shows a running instance's dashboard from its diagnosis and link
    /// topics, until q or Ctrl-C (what `fdi top` opens for a row).
    Watch {
        /// The instance to watch.
        #[arg(long, default_value = shared::DEFAULT_INSTANCE)]
        instance: String,
        /// Config file over the installed ones (for the instance's model).
        #[arg(long)]
        config: Option<PathBuf>,
    },
    /// Classifies a features CSV offline: posteriors per row.
    Classify {
        /// Model: `paper` or a model file.
        #[arg(long, default_value = "paper")]
        model: String,
        /// CSV with `r_ohm` (and `ke_v_per_rpm` for a 2-feature model).
        #[arg(long)]
        input: PathBuf,
        /// Posteriors CSV to write.
        #[arg(long)]
        output: PathBuf,
        /// Probability of the χ² bound past which a row is unknown.
        #[arg(long = "unknown-p", default_value_t = 0.999)]
        unknown_p: f64,
        /// Apply hysteresis over the rows and add a `reported_class` column.
        #[arg(long)]
        hold: Option<u32>,
    },
}

fn main() -> ExitCode {
    let cli = Cli::parse();
    match real_main(cli) {
        Ok(()) => ExitCode::SUCCESS,
        Err(e) => {
            let msg = format!("{e:#}");
            eprintln!("classifier: {}", msg.split_whitespace().collect::<Vec<_>>().join(" "));
            ExitCode::FAILURE
        }
    }
}

fn real_main(cli: Cli) -> Result<()> {
    match cli.command {
        None => serve(cli.run),
        Some(Command::Train { input, labeled, skip_s, output, features, priors }) => {
            let Some(features) = Feature::parse_list(&features) else {
                bail!(
                    "--features {features:?}: give one or two of r, ke, r20, r20n, i (e.g. r20n,i)"
                );
            };
            let priors = match priors {
                PriorsArg::Equal => Priors::Equal,
                PriorsArg::Frequency => Priors::Frequency,
            };
            if input.is_empty() && labeled.is_empty() {
                bail!(
                    "give the training data: --input FILE (with a class column) or --labeled CLASS=FILE"
                );
            }
            if !(skip_s >= 0.0 && skip_s.is_finite()) {
                bail!("--skip-s {skip_s}: give the seconds to leave out, ≥ 0");
            }
            let skip_rows = (skip_s / shared::protocol::DEFAULT_PERIOD_S).round() as u64;
            let mut trainer = classifier::Trainer::new(&features);
            let mut sources: Vec<(Option<usize>, PathBuf)> =
                input.into_iter().map(|p| (None, p)).collect();
            for l in &labeled {
                let Some((c, f)) = l.split_once('=') else {
                    bail!("--labeled {l:?}: give CLASS=FILE, e.g. 2=runs/c2/estimates.csv");
                };
                let Some(c) = c.trim().parse::<usize>().ok().filter(|c| *c < shared::MAX_CLASSES)
                else {
                    bail!(
                        "--labeled {l:?}: {c:?} is not a class number 0–{}",
                        shared::MAX_CLASSES - 1
                    );
                };
                sources.push((Some(c), PathBuf::from(f)));
            }
            for (label, path) in &sources {
                let name = path.display().to_string();
                let f =
                    std::fs::File::open(path).with_context(|| format!("{name}: cannot open"))?;
                trainer.add(std::io::BufReader::new(f), &name, *label, skip_rows)?;
            }
            let model = trainer.model(priors)?;
            std::fs::write(&output, model.to_toml())
                .with_context(|| format!("{}: cannot write the model", output.display()))?;
            if trainer.skipped() > 0 {
                println!("left out {} row(s) whose features were not yet known", trainer.skipped());
            }
            for i in 0..model.n_classes() {
                let c = model.class(i);
                println!(
                    "class {i}: mean {:?} covariance {:?} prior {}",
                    &c.mean[..model.dim()],
                    &c.covariance[..model.dim()]
                        .iter()
                        .map(|r| &r[..model.dim()])
                        .collect::<Vec<_>>(),
                    c.prior
                );
            }
            println!("wrote {} ({} classes)", output.display(), model.n_classes());
            Ok(())
        }
        Some(Command::Watch { instance, config }) => {
            shared::ipc::validate_instance(&instance)?;
            let file = runtime::config::load_for(&instance, config.as_deref())?;
            let table: ClassifierConfig = file.table("classifier")?;
            let config_dir = file.files().last().and_then(|p| p.parent()).map(|p| p.to_owned());
            let overrides = Overrides { screen: Some(ScreenMode::Tui), ..Overrides::default() };
            // A viewer keeps no state: nothing is written in this directory.
            let scratch = std::env::temp_dir();
            let settings =
                Settings::resolve(&instance, &table, config_dir.as_deref(), &overrides, &scratch)?;
            classifier::watch::run(&settings)?;
            Ok(())
        }
        Some(Command::Classify { model, input, output, unknown_p, hold }) => {
            if !(unknown_p > 0.0 && unknown_p <= 1.0) {
                bail!("--unknown-p {unknown_p}: give a probability in (0, 1], e.g. 0.999");
            }
            let model = Model::open(&model)?;
            let bound = model.chi2_bound(unknown_p);
            let rows = classifier::classify_file(&model, &input, &output, bound, hold)?;
            println!("wrote {} ({rows} rows)", output.display());
            Ok(())
        }
    }
}

fn serve(args: RunArgs) -> Result<()> {
    let args = args.a;
    shared::ipc::validate_instance(&args.common.instance)?;
    let file = runtime::config::load_for(&args.common.instance, args.common.config.as_deref())?;
    let table: ClassifierConfig = file.table("classifier")?;
    table.realtime.validate("classifier.realtime")?;
    // A relative model or log path is relative to the last file read.
    let config_dir = file.files().last().and_then(|p| p.parent()).map(|p| p.to_owned());
    let overrides = Overrides {
        model: args.model,
        log: args.log,
        lossless: args.common.lossless,
        screen: args.screen.map(screen_mode),
        hold: args.hold,
        unknown_probability: args.unknown_p,
    };
    let storage = file.storage()?;
    let period_ms = file.period_ms()?;
    let state_dir =
        runtime::state::resolve(&args.common.instance, args.common.state_dir.as_deref())?;
    // Everything that can be wrong with the inputs fails here, before any log line.
    let mut settings = Settings::resolve(
        &args.common.instance,
        &table,
        config_dir.as_deref(),
        &overrides,
        &state_dir,
    )?;
    settings.storage = storage;
    settings.period_ms = u64::from(period_ms);
    let ring = classifier::logging::init(settings.screen == ScreenMode::Tui);
    classifier::run(settings, ring)?;
    Ok(())
}
