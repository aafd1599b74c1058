//! The command line of the `classifier` binary ([`Cli`]) and the body of
//! each of its commands: the live classifier ([`serve`]), [`train`],
//! [`classify`] and [`watch`]. The binary's `main` parses and dispatches
//! (`runtime::process::Binary`); each body returns an `anyhow` error for
//! its one-line report (`classifier: …`).

use std::path::PathBuf;

use anyhow::{Context, Result, bail};
use clap::{Args, Parser, Subcommand, ValueEnum};
use runtime::args::{ClassifierArgs, Common, Screen};

use crate::config::{ScreenMode, resolve};
use crate::model::{Feature, Model};
use crate::train::{Priors, Trainer};

/// Gaussian Bayes fault diagnosis of a BLDC motor (paper eq. 19–22):
/// subscribes fdi/INSTANCE/estimates, publishes fdi/INSTANCE/diagnosis,
/// shows a dashboard (or plain lines) and writes a diagnosis log.
#[derive(Debug, Parser)]
#[command(name = "classifier", version)]
pub struct Cli {
    /// A subcommand; none: the live classifier.
    #[command(subcommand)]
    pub command: Option<Command>,
    /// The command line of the live classifier, as `runtime::args` describes it.
    #[command(flatten)]
    pub run: ClassifierArgs,
}

/// How `train` sets the priors (`--priors`, whose help says what each is).
#[derive(Debug, Clone, Copy, ValueEnum)]
enum PriorsArg {
    Equal,
    Frequency,
}

/// The subcommands.
#[derive(Debug, Subcommand)]
pub enum Command {
    /// Trains a model: per-class mean and covariance from labeled estimates.
    Train(TrainArgs),
    /// Shows a running instance's dashboard from its diagnosis and link
    /// topics, until q or Ctrl-C (what `fdi top` opens for a row).
    Watch(WatchArgs),
    /// Classifies a features CSV offline: posteriors per row.
    Classify(ClassifyArgs),
}

/// `classifier train`.
#[derive(Debug, Args)]
pub struct TrainArgs {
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
}

/// `classifier watch`.
#[derive(Debug, Args)]
pub struct WatchArgs {
    /// The instance to watch.
    #[arg(long, default_value = shared::DEFAULT_INSTANCE)]
    instance: String,
    /// Config file over the installed ones (for the instance's model).
    #[arg(long)]
    config: Option<PathBuf>,
}

/// `classifier classify`.
#[derive(Debug, Args)]
pub struct ClassifyArgs {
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
}

/// The live classifier of `args`' instance, until SIGINT / SIGTERM: its
/// settings resolved ([`resolve`]) before anything is logged, then its
/// logging (into the dashboard while that owns the terminal) and [`crate::run`].
pub fn serve(args: &ClassifierArgs) -> Result<()> {
    let instance = args.common.instance.as_str();
    // The instance names the files read: checked before any is.
    shared::ipc::validate_instance(instance)?;
    let file = runtime::config::load_for(instance, args.common.config.as_deref())?;
    let state_dir = runtime::state::resolve(instance, args.common.state_dir.as_deref())?;
    // Everything that can be wrong with the inputs fails here, before any log line.
    let settings = resolve(&file, args, &state_dir)?;
    let ring = crate::logging::init(settings.screen == ScreenMode::Tui);
    crate::run(settings, ring)?;
    Ok(())
}

/// `classifier watch`: the dashboard of a running instance, with the model,
/// bound and hold its configuration gives.
pub fn watch(a: &WatchArgs) -> Result<()> {
    shared::ipc::validate_instance(&a.instance)?;
    let file = runtime::config::load_for(&a.instance, a.config.as_deref())?;
    let args = ClassifierArgs {
        common: Common { config: a.config.clone(), ..Common::for_instance(&a.instance) },
        screen: Some(Screen::Tui),
        ..ClassifierArgs::default()
    };
    // A viewer keeps no state: nothing is written in this directory.
    let settings = resolve(&file, &args, &std::env::temp_dir())?;
    crate::watch::run(&settings)?;
    Ok(())
}

/// `classifier classify`: the posteriors of every row of a features CSV.
pub fn classify(a: &ClassifyArgs) -> Result<()> {
    if !(a.unknown_p > 0.0 && a.unknown_p <= 1.0) {
        bail!("--unknown-p {}: give a probability in (0, 1], e.g. 0.999", a.unknown_p);
    }
    let model = Model::open(&a.model)?;
    let bound = model.chi2_bound(a.unknown_p);
    let rows = crate::classify_file(&model, &a.input, &a.output, bound, a.hold)?;
    println!("wrote {} ({rows} rows)", a.output.display());
    Ok(())
}

/// The files to train on: each `--input` (labeled by its `class` column)
/// and each `--labeled CLASS=FILE`.
fn sources(a: &TrainArgs) -> Result<Vec<(Option<usize>, PathBuf)>> {
    let mut sources: Vec<(Option<usize>, PathBuf)> =
        a.input.iter().map(|p| (None, p.clone())).collect();
    for l in &a.labeled {
        let Some((c, f)) = l.split_once('=') else {
            bail!("--labeled {l:?}: give CLASS=FILE, e.g. 2=runs/c2/estimates.csv");
        };
        let Some(c) = c.trim().parse::<usize>().ok().filter(|c| *c < shared::MAX_CLASSES) else {
            bail!("--labeled {l:?}: {c:?} is not a class number 0–{}", shared::MAX_CLASSES - 1);
        };
        sources.push((Some(c), PathBuf::from(f)));
    }
    Ok(sources)
}

/// `classifier train`: a model from labeled estimates, written to
/// `--output`, and each class's moments on stdout.
pub fn train(a: &TrainArgs) -> Result<()> {
    let Some(features) = Feature::parse_list(&a.features) else {
        bail!("--features {:?}: give one or two of r, ke, r20, r20n, i (e.g. r20n,i)", a.features);
    };
    let priors = match a.priors {
        PriorsArg::Equal => Priors::Equal,
        PriorsArg::Frequency => Priors::Frequency,
    };
    if a.input.is_empty() && a.labeled.is_empty() {
        bail!("give the training data: --input FILE (with a class column) or --labeled CLASS=FILE");
    }
    if !(a.skip_s >= 0.0 && a.skip_s.is_finite()) {
        bail!("--skip-s {}: give the seconds to leave out, ≥ 0", a.skip_s);
    }
    let skip_rows = (a.skip_s / shared::protocol::DEFAULT_PERIOD_S).round() as u64;
    let mut trainer = Trainer::new(&features);
    for (label, path) in &sources(a)? {
        let name = path.display().to_string();
        let f = std::fs::File::open(path).with_context(|| format!("{name}: cannot open"))?;
        trainer.add(std::io::BufReader::new(f), &name, *label, skip_rows)?;
    }
    let model = trainer.model(priors)?;
    std::fs::write(&a.output, model.to_toml())
        .with_context(|| format!("{}: cannot write the model", a.output.display()))?;
    if trainer.skipped() > 0 {
        println!("left out {} row(s) whose features were not yet known", trainer.skipped());
    }
    for i in 0..model.n_classes() {
        let c = model.class(i);
        let d = model.dim();
        let covariance: Vec<&[f64]> = c.covariance[..d].iter().map(|r| &r[..d]).collect();
        println!("class {i}: mean {:?} covariance {covariance:?} prior {}", &c.mean[..d], c.prior);
    }
    println!("wrote {} ({} classes)", a.output.display(), model.n_classes());
    Ok(())
}
