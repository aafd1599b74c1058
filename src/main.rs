//! `fdi demo`, `fdi run`, `fdi check`, `fdi bench latency`: see README.md.

use std::path::PathBuf;

use clap::{Parser, Subcommand};
use fdi::system::{RunOptions, Screen, Source, run};

/// BLDC motor fault diagnosis: the whole system with one command.
#[derive(Debug, Parser)]
#[command(name = "fdi", version)]
struct Cli {
    #[command(subcommand)]
    cmd: Cmd,
}

#[derive(Debug, Subcommand)]
enum Cmd {
    /// Run a scenario on board-sim: all four processes, the dashboard, then
    /// the diagnosis timeline against the injected faults and the latency.
    Demo {
        /// As fast as the pipeline takes frames (seconds instead of 15 minutes).
        #[arg(long)]
        fast: bool,
        /// paper-1, paper-2, paper-3 or a scenario TOML file.
        #[arg(long, default_value = "paper-1")]
        scenario: String,
        /// board-sim's seed.
        #[arg(long, default_value_t = 1)]
        seed: u64,
        /// Motor profile: paper or ideal.
        #[arg(long, default_value = "paper")]
        profile: String,
        #[command(flatten)]
        common: Common,
    },
    /// Run the three FDI processes against a real board on a serial device,
    /// supervised (a process that exits is restarted), until Ctrl-C. With a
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
    /// long fault-free run, in fast mode on board-sim, per model.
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
        /// Scenario for board-sim.
        #[arg(long, default_value = "paper-1")]
        scenario: String,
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
    c: Common,
    source: Source,
    default_instance: String,
    default_off: bool,
) -> anyhow::Result<RunOptions> {
    let instance = c.instance.unwrap_or(default_instance);
    shared::ipc::validate_instance(&instance)?;
    let file = runtime::config::load_for(&instance, c.config.as_deref())?;
    let storage = file.storage()?;
    let period_ms = file.period_ms()?;
    let state_dir = if matches!(source, Source::Port(_)) {
        anyhow::ensure!(
            c.out.is_none(),
            "fdi run keeps its files in the instance's state directory; give --state-dir, not --out"
        );
        runtime::state::resolve(&instance, c.state_dir.as_deref())?
    } else {
        let secs = std::time::SystemTime::now()
            .duration_since(std::time::UNIX_EPOCH)
            .map_or(0, |d| d.as_secs());
        let dir = c
            .out
            .or(c.state_dir)
            .unwrap_or_else(|| PathBuf::from(format!("runs/{instance}-{secs}")));
        std::fs::create_dir_all(&dir)?;
        std::path::absolute(&dir)?
    };
    let config = c.config.map(|p| std::path::absolute(&p)).transpose()?;
    Ok(RunOptions {
        source,
        instance,
        state_dir,
        config,
        storage,
        screen: screen(&c.screen, default_off)?,
        duration: None,
        log: None,
        period_ms,
        plots: !c.no_plots,
        lossless: false,
        supervise: false,
    })
}

/// `fdi run --config plant.toml`: one instance per `[[motor]]`.
fn run_plant(c: Common, duration: Option<f64>, lossless: bool) -> anyhow::Result<String> {
    let Some(config) = c.config.as_deref() else {
        anyhow::bail!(
            "fdi run needs --port DEV (one motor) or --config PLANT.toml with [[motor]] tables"
        );
    };
    let config = std::path::absolute(config)?;
    let file = runtime::ConfigFile::load(&config)?;
    anyhow::ensure!(
        !file.plant().is_empty(),
        "{} lists no [[motor]]; give --port DEV for one motor, or add [[motor]] tables (instance, port)",
        config.display()
    );
    anyhow::ensure!(c.instance.is_none(), "a plant file names its instances; drop --instance");
    anyhow::ensure!(
        c.out.is_none(),
        "fdi run keeps its files in each instance's state directory; give --state-dir, not --out"
    );
    let mut motors = Vec::new();
    for m in file.plant() {
        let Some(port) = m.port.clone() else {
            anyhow::bail!(
                "{}: [[motor]] {} has no port = \"/dev/…\"",
                config.display(),
                m.instance
            );
        };
        // --state-dir is the plant's root: each motor gets its own folder in it.
        let dir = c.state_dir.as_deref().map(|d| d.join(&m.instance));
        let state_dir = runtime::state::resolve(&m.instance, dir.as_deref())?;
        motors.push(fdi::fleet::Motor { instance: m.instance.clone(), port, state_dir });
    }
    let loaded = runtime::config::load_for(&motors[0].instance, Some(&config))?;
    let opts = fdi::fleet::FleetOptions {
        motors,
        config: Some(config),
        storage: loaded.storage()?,
        lossless,
        duration,
        sim: None,
        bin_dir: None,
        warmup_s: 0.0,
        period_ms: loaded.period_ms()?,
        report_every_s: 60,
    };
    let results = fdi::fleet::run(&opts)?;
    let now = shared::monotonic_ns();
    let mut out = String::new();
    for r in &results {
        out += &fdi::fleet::status_line(&r.instance, r.last.as_ref(), now);
        let restarts: Vec<String> =
            r.restarts.iter().filter(|(_, n)| *n > 0).map(|(p, n)| format!("{p} {n}")).collect();
        if !restarts.is_empty() {
            out += &format!("; restarts: {}", restarts.join(", "));
        }
        out.push('\n');
    }
    Ok(out)
}

/// `fdi bench latency --motors N`.
fn bench_motors(
    n: u32,
    duration: f64,
    warmup: f64,
    bin_dir: Option<PathBuf>,
    scenario: String,
    c: Common,
) -> anyhow::Result<String> {
    let secs = std::time::SystemTime::now()
        .duration_since(std::time::UNIX_EPOCH)
        .map_or(0, |d| d.as_secs());
    let root = c.out.unwrap_or_else(|| PathBuf::from(format!("runs/bench-latency-{n}-{secs}")));
    std::fs::create_dir_all(&root)?;
    let root = std::path::absolute(&root)?;
    let pid = std::process::id();
    let prefix = c.instance.unwrap_or_else(|| format!("bench-{pid}"));
    let motors: Vec<fdi::fleet::Motor> = (0..n)
        .map(|k| {
            let instance = format!("{prefix}-m{k}");
            let state_dir = root.join(&instance);
            fdi::fleet::Motor {
                port: state_dir.join("tty").display().to_string(),
                instance,
                state_dir,
            }
        })
        .collect();
    let file = runtime::config::load_for(&motors[0].instance, c.config.as_deref())?;
    let period_ms = file.period_ms()?;
    let opts = fdi::fleet::FleetOptions {
        motors,
        config: c.config.map(|p| std::path::absolute(&p)).transpose()?,
        storage: file.storage()?,
        lossless: false,
        duration: Some(duration),
        sim: Some(fdi::fleet::SimBoards { scenario, seed: 1 }),
        bin_dir: bin_dir.map(|d| std::path::absolute(&d)).transpose()?,
        warmup_s: warmup,
        period_ms,
        report_every_s: 0,
    };
    let results = fdi::fleet::run(&opts)?;
    let mut out = format!(
        "Latency benchmark: {n} motors, {duration} s real time ({warmup} s warm-up) against board-sim, {} cores\n",
        std::thread::available_parallelism().map_or(0, |p| p.get())
    );
    out += &fdi::fleet::format_bench(&results, period_ms);
    let report = root.join("report.txt");
    std::fs::write(&report, &out)?;
    out += &format!(
        "report and each motor's state directory (latency.hlog, logs): {}\n",
        root.display()
    );
    Ok(out)
}

fn main() {
    fdi::procs::remember_umask();
    if let Err(e) = real_main() {
        eprintln!("fdi: {e:#}");
        std::process::exit(1);
    }
}

fn real_main() -> anyhow::Result<()> {
    let cli = Cli::parse();
    // The launcher's own events (a paused log, a budget removal, a restart): warn by default.
    runtime::logging::init("warn");
    shared::shutdown::install()?;
    let pid = std::process::id();
    match cli.cmd {
        Cmd::Demo { fast, scenario, seed, profile, common } => {
            let src = Source::Sim { scenario, seed, profile, fast };
            let opts = options(common, src, format!("demo-{pid}"), false)?;
            let r = run(&opts)?;
            print!("{}", r.summary);
        }
        Cmd::Run { port: None, log, duration, lossless, common } => {
            anyhow::ensure!(
                log.is_none(),
                "--log names one motor's log; in a plant file give each [[motor]] its own log = \"FILE\""
            );
            let r = run_plant(common, duration, lossless)?;
            print!("{r}");
        }
        Cmd::Run { port: Some(port), log, duration, lossless, common } => {
            anyhow::ensure!(
                std::path::Path::new(&port).exists(),
                "serial port {port} does not exist; is the adapter plugged in and the path right?"
            );
            let mut opts =
                options(common, Source::Port(port), shared::DEFAULT_INSTANCE.into(), false)?;
            opts.log = log.map(|l| std::path::absolute(&l)).transpose()?;
            opts.duration = duration;
            opts.lossless = lossless;
            opts.supervise = true;
            let r = run(&opts)?;
            print!("{}", r.summary);
        }
        Cmd::Check { instance, config, port, user, units_dir, state_dir } => {
            let opts =
                fdi::check::CheckOptions { instance, config, port, user, units_dir, state_dir };
            let findings = fdi::check::check(&opts);
            for f in &findings {
                println!("{f}");
            }
            let failed = findings.iter().filter(|f| f.verdict == fdi::check::Verdict::Fail).count();
            if failed > 0 {
                println!("{failed} missing; fix the FAIL lines above and run fdi check again");
                std::process::exit(1);
            }
            println!("instance {}: ready to run", opts.instance);
        }
        Cmd::Bench {
            what: Bench::Diagnosis { seeds, hours, model, after, no_transitions, out, config },
        } => {
            let secs = std::time::SystemTime::now()
                .duration_since(std::time::UNIX_EPOCH)
                .map_or(0, |d| d.as_secs());
            let out = out.unwrap_or_else(|| PathBuf::from(format!("runs/bench-diagnosis-{secs}")));
            let mut b = fdi::bench::DiagnosisBench::new(std::path::absolute(&out)?);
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
            let r = fdi::bench::run_bench(&b, |line| eprintln!("{line}"))?;
            print!("{}", fdi::bench::format(&b, &r));
        }
        Cmd::Top { plain, count } => fdi::top::run(plain, count)?,
        Cmd::Units { config, wants_dir, unit_dir } => {
            let path = config.unwrap_or_else(|| runtime::config::config_dir().join("fdi.toml"));
            let file = runtime::ConfigFile::load(&path)?;
            let targets: Vec<String> =
                file.plant().iter().map(|m| format!("fdi@{}.target", m.instance)).collect();
            match wants_dir {
                None => {
                    for t in &targets {
                        println!("{t}");
                    }
                }
                Some(dir) => {
                    std::fs::create_dir_all(&dir)?;
                    let template = unit_dir.join("fdi@.target");
                    for t in &targets {
                        let link = dir.join(t);
                        if std::fs::symlink_metadata(&link).is_ok() {
                            std::fs::remove_file(&link)?;
                        }
                        std::os::unix::fs::symlink(&template, &link).map_err(|e| {
                            anyhow::anyhow!(
                                "cannot link {} → {}: {e}",
                                link.display(),
                                template.display()
                            )
                        })?;
                    }
                }
            }
        }
        Cmd::Bench {
            what: Bench::Latency { duration, motors: Some(n), warmup, bin_dir, scenario, common },
        } => {
            anyhow::ensure!(
                duration.is_finite() && duration > warmup,
                "--duration must be a number of seconds longer than --warmup ({warmup})"
            );
            anyhow::ensure!((1..=256).contains(&n), "--motors must be 1–256");
            let report = bench_motors(n, duration, warmup, bin_dir, scenario, common)?;
            print!("{report}");
        }
        Cmd::Bench { what: Bench::Latency { duration, motors: None, scenario, common, .. } } => {
            anyhow::ensure!(
                duration.is_finite() && duration > 0.0,
                "--duration must be a positive number of seconds"
            );
            let src = Source::Sim { scenario, seed: 1, profile: "paper".into(), fast: false };
            let mut opts = options(common, src, format!("bench-{pid}"), true)?;
            opts.duration = Some(duration);
            let r = run(&opts)?;
            println!(
                "Latency benchmark: {duration} s real time against board-sim, {} diagnoses",
                r.diagnoses
            );
            print!("{}", r.latency.table());
            let e2e = &r.latency.total[fdi::latency::E2E];
            if !e2e.is_empty() {
                println!(
                    "end to end / wire floor ({:.3} ms): p50 {:.3}, p99 {:.3}, max {:.3}; deadline misses {} of {}",
                    shared::protocol::FRAME_WIRE_NS as f64 / 1e6,
                    e2e.value_at_quantile(0.5) as f64 / shared::protocol::FRAME_WIRE_NS as f64,
                    e2e.value_at_quantile(0.99) as f64 / shared::protocol::FRAME_WIRE_NS as f64,
                    e2e.max() as f64 / shared::protocol::FRAME_WIRE_NS as f64,
                    r.latency.deadline_misses,
                    e2e.len()
                );
            }
            println!("{:<12} {:>12} {:>14}", "process", "CPU time [s]", "peak RSS [MiB]");
            for (name, u) in &r.usage {
                match u {
                    Some((cpu, rss)) => println!(
                        "{name:<12} {:>12.3} {:>14.1}",
                        cpu.as_secs_f64(),
                        *rss as f64 / 1048576.0
                    ),
                    None => println!("{name:<12} {:>12} {:>14}", "-", "-"),
                }
            }
            println!("histograms: {}", opts.state_dir.join("latency.hlog").display());
        }
    }
    Ok(())
}
