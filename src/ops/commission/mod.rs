//! `fdi commission`: learn the motor an instance is attached to from a
//! healthy run in its normal duty, and write what was learned as a
//! configuration layer (the *profile*) and the model file it names.
//!
//! 1. [`plan`]: where the profile goes (never over a file without
//!    `--force`), what is given (`v_supply`, `ambient_c`, the frame period,
//!    the fault list), checked before the motor runs.
//! 2. [`record`]: the instance's acquisition and estimator against the
//!    motor (board-sim in fast mode, or the board on `--port`) until the
//!    motor has run `--duration` seconds of its own time (frames × period);
//!    every frame is kept ([`watch::CommissionWatch`]).
//! 3. [`estimator::identify`]: R₂₀, K_E, the thermal R_th and τ, the healthy
//!    current over the operating points, the gate's step limits, each with
//!    its standard deviation, and what could not be identified.
//! 4. [`profile::healthy_spread`]: the frames replayed through the
//!    estimator as the commissioned profile sets it up, for the healthy
//!    distribution of the departures (ΔR̂, Δī).
//! 5. [`profile::write`]: the model file and the profile, then both read
//!    back through the estimator's and the classifier's own resolvers.

pub mod profile;
pub mod watch;

use std::path::{Path, PathBuf};

use anyhow::Context as _;
use estimator::{Given, Identified};
use runtime::ConfigFile;

use crate::orchestra::run::{RunOptions, SimBoard, Source, run};
use watch::CommissionWatch;

/// The default motor time of a commissioning run (s): 20 minutes.
pub const DEFAULT_DURATION_S: f64 = 1200.0;

/// What `fdi commission` was asked.
#[derive(Debug, Clone)]
pub struct CommissionOptions {
    /// The instance.
    pub instance: String,
    /// The board's serial device; `None`: board-sim in fast mode.
    pub port: Option<String>,
    /// Motor time to run (s).
    pub duration_s: f64,
    /// The profile to write; by default [`default_profile`].
    pub out: Option<PathBuf>,
    /// A config file on top of the installed ones.
    pub config: Option<PathBuf>,
    /// The instance's state directory (the run's files go to `commission/` in it).
    pub state_dir: Option<PathBuf>,
    /// Back-pressure all along (a board that sends as fast as it is read).
    pub lossless: bool,
    /// Overwrite an existing profile (the old one is kept beside it).
    pub force: bool,
    /// The motor starts cold: it stood still for hours at `[motor]
    /// ambient_c` (the winding's start temperature is then given, not fitted).
    pub cold: bool,
    /// board-sim's motor, scenario and seed (without `--port`).
    pub sim: SimBoard,
}

/// The profile's path when `--out` is not given: `/etc/fdi/<instance>.toml`
/// (the instance's own layer) as root, else `<instance>.toml` beside the
/// state directory.
pub fn default_profile(instance: &str, state_dir: &Path) -> PathBuf {
    if nix::unistd::geteuid().is_root() {
        runtime::config::config_dir().join(format!("{instance}.toml"))
    } else {
        let parent = state_dir.parent().unwrap_or(state_dir);
        parent.join(format!("{instance}.toml"))
    }
}

/// Everything decided before the motor runs.
#[derive(Debug)]
pub struct Plan {
    /// The profile to write.
    pub profile: PathBuf,
    /// The model file beside it.
    pub model: PathBuf,
    /// The instance's configuration (every layer).
    pub file: ConfigFile,
    /// What is given, not identified.
    pub given: Given,
    /// The run.
    pub run: RunOptions,
    /// Frames to record.
    pub frames: usize,
}

/// Checks what `fdi commission` was asked, before the motor runs.
pub fn plan(o: &CommissionOptions) -> anyhow::Result<Plan> {
    shared::ipc::validate_instance(&o.instance)?;
    anyhow::ensure!(
        o.duration_s.is_finite() && o.duration_s >= 60.0,
        "--duration {} s: give at least 60 s of motor time (default {DEFAULT_DURATION_S} s; the winding must heat)",
        o.duration_s
    );
    let file = runtime::config::load_for(&o.instance, o.config.as_deref())?;
    let state_dir = runtime::state::resolve(&o.instance, o.state_dir.as_deref())?;
    let profile = match &o.out {
        Some(p) => std::path::absolute(p)?,
        None => default_profile(&o.instance, &state_dir),
    };
    if profile.exists() && !o.force {
        anyhow::bail!(
            "{} exists: give --force to replace it (the old file is kept as {}), or --out another file",
            profile.display(),
            profile::backup_of(&profile).display()
        );
    }
    let model = profile::model_path(&profile);
    let mut given = profile::given(&file)?;
    if o.cold {
        given.start_c = Some(given.ambient_c);
    }
    let work = state_dir.join("commission");
    std::fs::create_dir_all(&work)
        .with_context(|| format!("cannot make the run's folder {}", work.display()))?;
    let source = match &o.port {
        Some(p) => {
            anyhow::ensure!(
                Path::new(p).exists(),
                "serial port {p} does not exist; is the adapter plugged in and the path right?"
            );
            Source::Port(p.clone())
        }
        None => {
            Source::Sim(SimBoard { fast: true, duration_s: Some(o.duration_s), ..o.sim.clone() })
        }
    };
    let sim = matches!(source, Source::Sim(_));
    let mut run = RunOptions::resolve(
        o.instance.clone(),
        source,
        o.config.clone(),
        sim.then(|| work.clone()),
        (!sim).then(|| work.clone()),
    )?;
    // a fresh estimator: a checkpoint of another run is another motor's
    let _ = std::fs::remove_file(work.join(estimator::CHECKPOINT_FILE));
    run.diagnose = false;
    run.lossless = o.lossless;
    let frames = (o.duration_s / given.period_s).ceil() as usize;
    Ok(Plan { profile, model, file, given, run, frames })
}

/// Runs the motor for the plan's frames; returns them (as the estimator
/// takes them). A line that went down, or a simulation that ended early,
/// is an error saying how far it got.
pub fn record(p: &Plan) -> anyhow::Result<Vec<estimator::Observation>> {
    let opts = &p.run;
    let outcome =
        run(opts, |node| CommissionWatch::open(node, &opts.instance, p.frames, p.given.period_s))?;
    let w = outcome.watch;
    if w.observations.len() < w.needed {
        anyhow::bail!(
            "the motor ran {:.0} s of the {:.0} s asked ({} frames) before the frames stopped{}: \
             nothing written; check the line (fdi check --instance {}) and run again",
            w.motor_time_s(),
            w.needed as f64 * p.given.period_s,
            w.observations.len(),
            outcome.failure.map_or(String::new(), |f| format!(" ({f})")),
            opts.instance
        );
    }
    eprintln!("{}", w.progress());
    Ok(w.observations)
}

/// What a commissioning run learned and wrote.
#[derive(Debug)]
pub struct Commissioned {
    /// The identification.
    pub identified: Identified,
    /// The profile written.
    pub profile: PathBuf,
    /// The model file written.
    pub model: PathBuf,
    /// The summary, as printed.
    pub summary: String,
}

/// `fdi commission`: plan, record, identify, write. An identification
/// that could not identify something is an error naming it; nothing is
/// written then.
pub fn commission(o: &CommissionOptions) -> anyhow::Result<Commissioned> {
    let p = plan(o)?;
    let obs = record(&p)?;
    let identified = estimator::identify(&obs, &p.given);
    let summary = profile::summary(&identified, &p.given);
    let fatal: Vec<&estimator::Missing> =
        identified.missing.iter().filter(|m| profile::fatal(m)).collect();
    if !fatal.is_empty() {
        // the summary says what was learned; the error, in one line, what was not
        eprint!("{summary}");
        let what: Vec<&str> = fatal.iter().map(|m| profile::what(m)).collect();
        anyhow::bail!(
            "commissioning could not identify {} (see NOT identified above); nothing written",
            what.join(", ")
        );
    }
    let faults = profile::signatures(&p.file, &identified)?;
    let det = profile::detectors(&obs, &identified, &faults, &p.given);
    let spread = profile::healthy_spread(&obs, &identified, &det, &p)?;
    profile::write(&p, &identified, &det, &faults, &spread)?;
    let summary = summary + &profile::detectors_line(&det, &spread);
    Ok(Commissioned { identified, profile: p.profile, model: p.model, summary })
}
