//! The command line of `fdi` (demo, run, check, config, top, units, bench)
//! and its dispatch to the library: [`crate::orchestra`], [`crate::lab`],
//! [`crate::ops`]. `main.rs` only calls [`dispatch`]. See README.md.

use std::path::PathBuf;

use crate::lab::{bench_diagnosis, bench_latency, bench_motors, demo, floor};
use crate::ops::{check, commission, units};
use crate::orchestra::run::{RunOptions, SimBoard, Source};
use crate::orchestra::{plant, report, run};
use clap::{Parser, Subcommand};
use runtime::args::Screen;

/// BLDC motor fault diagnosis: the whole system with one command.
#[derive(Debug, Parser)]
#[command(name = "fdi", version)]
pub struct Cli {
    #[command(subcommand)]
    cmd: Cmd,
}

#[derive(Debug, Subcommand)]
enum Cmd {
    /// Run a scenario on board-sim: acquisition, estimator, classifier (and
    /// plant-link when `[mqtt] host` is set) against board-sim, the
    /// dashboard, then the diagnosis timeline against the injected faults
    /// and the latency.
    Demo {
        /// As fast as the pipeline takes frames (seconds instead of 15 minutes).
        #[arg(long)]
        fast: bool,
        /// paper-1, paper-2, paper-3 or a scenario TOML file (default:
        /// board-sim's, `[board_sim]` scenario).
        #[arg(long)]
        scenario: Option<String>,
        /// board-sim's seed (default: `[board_sim]` seed).
        #[arg(long)]
        seed: Option<u64>,
        /// Motor profile: paper or ideal (default: `[board_sim]` profile).
        #[arg(long)]
        profile: Option<String>,
        /// board-sim's motor: a shipped motor (fan-12v, pump-48v,
        /// conveyor-24v, paper) or a motor file; wins over the profile
        /// (default: `[board_sim]` motor).
        #[arg(long)]
        motor: Option<String>,
        #[command(flatten)]
        common: Common,
    },
    /// Run acquisition, estimator and classifier (and plant-link when `[mqtt]
    /// host` is set) against a real board on a serial device, supervised (a
    /// process that exits is restarted), until Ctrl-C. With a
    /// plant file (`--config plant.toml` listing `[[motor]]` tables), one
    /// instance per motor.
    Run {
        /// Serial device of the board (one motor; a plant file names each motor's).
        #[arg(long)]
        port: Option<String>,
        /// Diagnosis log (CSV); rotated files sit beside it. Default:
        /// diagnosis.csv in the state directory.
        #[arg(long)]
        log: Option<PathBuf>,
        /// Stop after this many seconds (default: until Ctrl-C).
        #[arg(long)]
        duration: Option<f64>,
        /// The board sends as fast as it is read (board-sim --fast):
        /// back-pressure all along the pipeline, nothing dropped.
        #[arg(long)]
        lossless: bool,
        #[command(flatten)]
        common: Common,
    },
    /// Learn the motor an instance is attached to from a healthy run in its
    /// normal duty (acquisition and estimator against it; board-sim in fast
    /// mode without --port) and write its profile: a configuration layer
    /// with the identified facts (R₂₀, K_E, thermal R_th and τ, the healthy
    /// current, the gate's limits) and the model file of its healthy class.
    Commission {
        /// The instance.
        #[arg(long, default_value = shared::DEFAULT_INSTANCE)]
        instance: String,
        /// The board's serial device (default: board-sim, fast).
        #[arg(long)]
        port: Option<String>,
        /// Seconds of motor time to run (frames × period).
        #[arg(long, default_value_t = commission::DEFAULT_DURATION_S)]
        duration: f64,
        /// The profile to write. Default: /etc/fdi/INSTANCE.toml as root,
        /// else INSTANCE.toml beside the state directory.
        #[arg(long)]
        out: Option<PathBuf>,
        /// A config file on top of the installed ones (v_supply, ambient_c,
        /// the fault list, [scaling]).
        #[arg(long)]
        config: Option<PathBuf>,
        /// The instance's state directory (the run's files go to commission/ in it).
        #[arg(long)]
        state_dir: Option<PathBuf>,
        /// The board sends as fast as it is read: back-pressure all along.
        #[arg(long)]
        lossless: bool,
        /// Replace an existing profile (the old one is kept beside it).
        #[arg(long)]
        force: bool,
        /// The motor starts cold: it stood still for hours at `[motor]
        /// ambient_c`, so the winding's start temperature is known (a run
        /// that says otherwise fails).
        #[arg(long)]
        cold: bool,
        /// board-sim's motor: a motor file or a shipped motor's name
        /// (default: `[board_sim]`).
        #[arg(long, conflicts_with = "port")]
        motor: Option<String>,
        /// board-sim's scenario, the duty (default: `[board_sim]`).
        #[arg(long, conflicts_with = "port")]
        scenario: Option<String>,
        /// board-sim's seed (default: `[board_sim]`).
        #[arg(long, conflicts_with = "port")]
        seed: Option<u64>,
    },
    /// Check that an instance has everything it needs (port, permissions,
    /// low latency, real-time limits, state directory, shared memory,
    /// model): one line each; exit 0 only when nothing is missing.
    Check {
        /// The instance (reads /etc/fdi/fdi.toml and /etc/fdi/INSTANCE.toml).
        #[arg(long, default_value = shared::DEFAULT_INSTANCE)]
        instance: String,
        /// A config file on top of the installed ones.
        #[arg(long)]
        config: Option<PathBuf>,
        /// The serial port, if not `[link] port`.
        #[arg(long)]
        port: Option<String>,
        /// The account to check for. Default: the units' User= (fdi) when
        /// they are installed, else the caller.
        #[arg(long)]
        user: Option<String>,
        /// Where the units are. Default: /lib/systemd/system when they are there.
        #[arg(long)]
        units_dir: Option<PathBuf>,
        /// The state directory, if not the default.
        #[arg(long)]
        state_dir: Option<PathBuf>,
    },
    /// The effective configuration of an instance: every key of every
    /// table with its value and the layer it came from (default,
    /// /etc/fdi/fdi.toml, /etc/fdi/INSTANCE.toml, --config, a plant file's
    /// [[motor]]), as `git config --show-origin` does.
    Config {
        /// The instance (reads /etc/fdi/fdi.toml and /etc/fdi/INSTANCE.toml).
        #[arg(long, default_value = shared::DEFAULT_INSTANCE)]
        instance: String,
        /// A config file (or plant file) on top of the installed ones.
        #[arg(long)]
        config: Option<PathBuf>,
        /// Print the built-in defaults as a commented config file instead
        /// (what the package installs as /etc/fdi/fdi.toml).
        #[arg(long, conflicts_with_all = ["instance", "config"])]
        defaults: bool,
        /// Print README's table of keys (for the maintainers).
        #[arg(long, hide = true, conflicts_with_all = ["instance", "config", "defaults"])]
        markdown: bool,
    },
    /// One stage of the wake-up floor (`fdi bench latency` runs three).
    #[command(hide = true)]
    FloorStage {
        /// 0: wakes on time; 1, 2: wake on a byte from the stage before.
        stage: u32,
        /// The frame period (ns).
        period_ns: u64,
    },
    /// Every instance running on this machine, one row per motor, found
    /// through iceoryx2 (fdi/*/stats): class, posterior, R̂, state, link,
    /// latency. On a terminal, pick a row to open its dashboard.
    Top {
        /// Print the table once a second (for a log or a script).
        #[arg(long)]
        plain: bool,
        /// Stop after this many tables (plain).
        #[arg(long)]
        count: Option<u64>,
    },
    /// The systemd targets of a plant file: one `fdi@<instance>.target`
    /// per `[[motor]]` (for `systemctl enable --now $(fdi units)`), or, with
    /// --wants-dir, their links made there (the systemd generator does this
    /// at every boot and `systemctl daemon-reload`).
    Units {
        /// The plant file. Default: the installed one, /etc/fdi/fdi.toml.
        #[arg(long)]
        config: Option<PathBuf>,
        /// Make `DIR/fdi@<instance>.target` → the template unit for each motor.
        #[arg(long)]
        wants_dir: Option<PathBuf>,
        /// Where the template unit fdi@.target is.
        #[arg(long, default_value = "/lib/systemd/system")]
        unit_dir: PathBuf,
    },
    /// Benchmarks.
    Bench {
        #[command(subcommand)]
        what: Bench,
    },
}

#[derive(Debug, Subcommand)]
enum Bench {
    /// Isolation delay of every class transition and false alarms of a
    /// long fault-free run, in fast mode on board-sim, per model; with
    /// --motor, per motor: commissioned first, then its fault transitions,
    /// a fault halfway between two classes and a fault-free run under
    /// --duty.
    Diagnosis {
        /// Seeds per transition (1..=N).
        #[arg(long, default_value_t = 3)]
        seeds: u64,
        /// Hours of motor time of the fault-free run (0: none).
        #[arg(long, default_value_t = 24.0)]
        hours: f64,
        /// Models to measure (repeatable): default, paper or a model file.
        /// Default: default and paper.
        #[arg(long)]
        model: Vec<String>,
        /// Motor time after each injection (s).
        #[arg(long, default_value_t = 120.0)]
        after: f64,
        /// Only the fault-free run.
        #[arg(long)]
        no_transitions: bool,
        /// The benchmark's folder. Default: runs/bench-diagnosis-TIME.
        #[arg(long)]
        out: Option<PathBuf>,
        /// A config file laid under each run's (no [classifier] table: use --model).
        #[arg(long)]
        config: Option<PathBuf>,
        /// Motors to commission and measure (repeatable): a shipped motor
        /// (fan-12v, pump-48v, conveyor-24v, paper) or a motor file.
        #[arg(long, conflicts_with_all = ["model", "config"])]
        motor: Vec<String>,
        /// With --motor: the duty the motors run, a shipped duty or a scenario file.
        #[arg(long, default_value = "steps-5min", requires = "motor")]
        duty: String,
    },
    /// End-to-end latency in real time against board-sim.
    Latency {
        /// Seconds to measure.
        #[arg(long, default_value_t = 60.0)]
        duration: f64,
        /// Run this many simulated motors, each its own board-sim and
        /// instance, and report per motor and overall: latency, deadline
        /// misses, CPU and wake-ups per frame per process, memory.
        #[arg(long)]
        motors: Option<u32>,
        /// With --motors: seconds after the start not measured.
        #[arg(long, default_value_t = 10.0)]
        warmup: f64,
        /// With --motors: the process binaries to measure (default: beside fdi).
        #[arg(long)]
        bin_dir: Option<PathBuf>,
        /// Scenario for board-sim (default: `[board_sim]` scenario).
        #[arg(long)]
        scenario: Option<String>,
        #[command(flatten)]
        common: Common,
    },
}

#[derive(Debug, clap::Args)]
struct Common {
    /// Instance name (services fdi/INSTANCE/…). Default: motor0 for run, demo-PID otherwise.
    #[arg(long)]
    instance: Option<String>,
    /// demo and bench: the run's folder (its state directory too). Default: runs/INSTANCE-TIME.
    #[arg(long)]
    out: Option<PathBuf>,
    /// The instance's state directory (checkpoint, warm state, rotated
    /// logs). Default for run: $STATE_DIRECTORY/INSTANCE, /var/lib/fdi/INSTANCE
    /// as root, else ~/.local/state/fdi/INSTANCE; for demo and bench, --out.
    #[arg(long)]
    state_dir: Option<PathBuf>,
    /// Config file handed to every process.
    #[arg(long)]
    config: Option<PathBuf>,
    /// Screen: auto (dashboard on a terminal, plain lines otherwise), tui, plain, off.
    #[arg(long, default_value = "auto")]
    screen: String,
    /// Do not draw the PNG plots at the end.
    #[arg(long)]
    no_plots: bool,
}

fn screen(s: &str, default_off: bool) -> anyhow::Result<Screen> {
    use std::io::IsTerminal;
    Ok(match s {
        "auto" if default_off => Screen::Off,
        "auto" if std::io::stdout().is_terminal() => Screen::Tui,
        "auto" => Screen::Plain,
        "tui" => Screen::Tui,
        "plain" => Screen::Plain,
        "off" => Screen::Off,
        other => anyhow::bail!("--screen {other:?} is not one of auto, tui, plain, off"),
    })
}

fn options(
    c: &Common,
    source: Source,
    default_instance: String,
    default_off: bool,
) -> anyhow::Result<RunOptions> {
    let instance = c.instance.clone().unwrap_or(default_instance);
    let mut opts = RunOptions::resolve(
        instance,
        source,
        c.config.clone(),
        c.out.clone(),
        c.state_dir.clone(),
    )?;
    opts.screen = screen(&c.screen, default_off)?;
    Ok(opts)
}

/// A watched run on board-sim that writes its files and draws its plots
/// unless `--no-plots`.
fn demo_options(run: RunOptions, c: &Common) -> demo::DemoOptions {
    demo::DemoOptions { run, plots: !c.no_plots, files: true }
}

fn secs_since_epoch() -> u64 {
    std::time::SystemTime::now().duration_since(std::time::UNIX_EPOCH).map_or(0, |d| d.as_secs())
}

/// `fdi run`: one motor on `--port`, or a plant file's motors.
fn run_cmd(
    port: Option<String>,
    log: Option<PathBuf>,
    duration: Option<f64>,
    lossless: bool,
    common: Common,
) -> anyhow::Result<()> {
    let Some(port) = port else {
        anyhow::ensure!(
            log.is_none(),
            "--log names one motor's log; in a plant file give each [[motor]] its own log = \"FILE\""
        );
        let opts = plant::options(&plant::PlantFlags {
            config: common.config,
            instance: common.instance,
            out: common.out,
            state_dir: common.state_dir,
            duration,
            lossless,
        })?;
        let results = crate::orchestra::fleet::run(&opts)?;
        print!("{}", plant::summary(&results, shared::monotonic_ns()));
        return Ok(());
    };
    anyhow::ensure!(
        std::path::Path::new(&port).exists(),
        "serial port {port} does not exist; is the adapter plugged in and the path right?"
    );
    let mut opts = options(&common, Source::Port(port), shared::DEFAULT_INSTANCE.into(), false)?;
    opts.log = log.map(|l| std::path::absolute(&l)).transpose()?;
    opts.duration = duration;
    opts.lossless = lossless;
    opts.supervise = true;
    let r = run::run_port(&opts)?;
    print!("{}", report::port_summary(&opts, &r));
    if let Some(f) = r.outcome.failure {
        anyhow::bail!("{f}");
    }
    Ok(())
}

/// `fdi check`: the findings, then whether the instance is ready.
fn check_cmd(opts: check::CheckOptions) {
    let findings = check::check(&opts);
    for f in &findings {
        println!("{f}");
    }
    let failed = findings.iter().filter(|f| f.verdict == check::Verdict::Fail).count();
    if failed > 0 {
        println!("{failed} missing; fix the FAIL lines above and run fdi check again");
        std::process::exit(1);
    }
    println!("instance {}: ready to run", opts.instance);
}

/// `fdi bench …`.
fn bench_cmd(what: Bench) -> anyhow::Result<()> {
    match what {
        Bench::Diagnosis { seeds, hours, after, no_transitions, out, motor, duty, .. }
            if !motor.is_empty() =>
        {
            let out = out.unwrap_or_else(|| {
                PathBuf::from(format!("runs/bench-diagnosis-{}", secs_since_epoch()))
            });
            let mut b = bench_motors::MotorBench::new(motor, std::path::absolute(&out)?);
            b.duty = duty;
            b.seeds = seeds;
            b.hours = hours;
            b.after_s = after;
            b.transitions = !no_transitions;
            let r = bench_motors::run_motor_bench(&b, |line| eprintln!("{line}"))?;
            print!("{}", bench_motors::format(&b, &r));
        }
        Bench::Diagnosis { seeds, hours, model, after, no_transitions, out, config, .. } => {
            let out = out.unwrap_or_else(|| {
                PathBuf::from(format!("runs/bench-diagnosis-{}", secs_since_epoch()))
            });
            let mut b = bench_diagnosis::DiagnosisBench::new(std::path::absolute(&out)?);
            b.seeds = seeds;
            b.hours = hours;
            b.after_s = after;
            b.transitions = !no_transitions;
            b.config = config.map(|c| std::path::absolute(&c)).transpose()?;
            if !model.is_empty() {
                b.models = model;
            }
            anyhow::ensure!(
                after > 0.0 && after.is_finite(),
                "--after must be a positive number of seconds"
            );
            let r = bench_diagnosis::run_bench(&b, |line| eprintln!("{line}"))?;
            print!("{}", bench_diagnosis::format(&b, &r));
        }
        Bench::Latency { duration, motors: Some(n), warmup, bin_dir, scenario, common } => {
            anyhow::ensure!(
                duration.is_finite() && duration > warmup,
                "--duration must be a number of seconds longer than --warmup ({warmup})"
            );
            anyhow::ensure!((1..=256).contains(&n), "--motors must be 1–256");
            let b = bench_latency::MotorsBench {
                motors: n,
                duration_s: duration,
                warmup_s: warmup,
                bin_dir,
                scenario,
                prefix: common.instance,
                out: common.out,
                config: common.config,
            };
            print!("{}", bench_latency::motors(&b)?);
        }
        Bench::Latency { duration, motors: None, scenario, common, .. } => {
            anyhow::ensure!(
                duration.is_finite() && duration > 0.0,
                "--duration must be a positive number of seconds"
            );
            let src = Source::Sim(SimBoard { scenario, ..SimBoard::default() });
            let mut opts = options(&common, src, format!("bench-{}", std::process::id()), true)?;
            opts.duration = Some(duration);
            let hlog = opts.state_dir.join("latency.hlog");
            let d = demo::demo(&demo_options(opts, &common))?;
            print!("{}", bench_latency::single_report(duration, &d, &hlog));
        }
    }
    Ok(())
}

/// Runs the command `cli` names.
pub fn dispatch(cli: Cli) -> anyhow::Result<()> {
    if let Cmd::FloorStage { stage, period_ns } = cli.cmd {
        floor::stage(stage, period_ns);
        return Ok(());
    }
    // The launcher's own events (a paused log, a budget removal, a restart): warn by default.
    runtime::logging::init("warn");
    shared::shutdown::install()?;
    match cli.cmd {
        Cmd::Demo { fast, scenario, seed, profile, motor, common } => {
            let src =
                Source::Sim(SimBoard { scenario, seed, profile, motor, fast, duration_s: None });
            let opts = options(&common, src, format!("demo-{}", std::process::id()), false)?;
            print!("{}", demo::demo(&demo_options(opts, &common))?.summary);
        }
        Cmd::Run { port, log, duration, lossless, common } => {
            run_cmd(port, log, duration, lossless, common)?;
        }
        Cmd::Commission {
            instance,
            port,
            duration,
            out,
            config,
            state_dir,
            lossless,
            force,
            cold,
            motor,
            scenario,
            seed,
        } => {
            let sim = SimBoard { motor, scenario, seed, ..SimBoard::default() };
            let o = commission::CommissionOptions {
                instance,
                port,
                duration_s: duration,
                out,
                config,
                state_dir,
                lossless,
                force,
                cold,
                sim,
            };
            let c = commission::commission(&o)?;
            print!("{}", c.summary);
            println!(
                "profile {} (model {}); check it: fdi check --instance {} --config {}",
                c.profile.display(),
                c.model.display(),
                o.instance,
                c.profile.display()
            );
        }
        Cmd::Check { instance, config, port, user, units_dir, state_dir } => {
            check_cmd(check::CheckOptions { instance, config, port, user, units_dir, state_dir });
        }
        Cmd::Bench { what } => bench_cmd(what)?,
        Cmd::Top { plain, count } => crate::ops::top::run(plain, count)?,
        Cmd::Config { instance, config, defaults, markdown } => {
            if defaults {
                print!("{}", crate::ops::config::shipped_file());
            } else if markdown {
                print!("{}", crate::ops::config::key_table());
            } else {
                print!("{}", crate::ops::config::show(&instance, config.as_deref())?);
            }
        }
        Cmd::FloorStage { .. } => {}
        Cmd::Units { config, wants_dir, unit_dir } => {
            let path = config.unwrap_or_else(|| runtime::config::config_dir().join("fdi.toml"));
            let targets = units::targets(&path)?;
            match wants_dir {
                None => targets.iter().for_each(|t| println!("{t}")),
                Some(dir) => units::link(&targets, &dir, &unit_dir)?,
            }
        }
    }
    Ok(())
}
