//! `fdi demo`, `fdi run`, `fdi bench latency`: see README.md.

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
    /// Run the three FDI processes against a real board on a serial device.
    Run {
        /// Serial device of the board.
        #[arg(long)]
        port: String,
        /// Diagnosis log (CSV).
        #[arg(long)]
        log: PathBuf,
        /// Stop after this many seconds (default: until Ctrl-C).
        #[arg(long)]
        duration: Option<f64>,
        #[command(flatten)]
        common: Common,
    },
    /// Benchmarks.
    Bench {
        #[command(subcommand)]
        what: Bench,
    },
}

#[derive(Debug, Subcommand)]
enum Bench {
    /// End-to-end latency in real time against board-sim.
    Latency {
        /// Seconds to measure.
        #[arg(long, default_value_t = 60.0)]
        duration: f64,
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
    /// Directory for logs, records, histograms and the summary. Default: runs/INSTANCE-TIME.
    #[arg(long)]
    out: Option<PathBuf>,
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
    if let Some(cfg) = &c.config {
        shared::ConfigFile::load(cfg)?;
    }
    let secs = std::time::SystemTime::now()
        .duration_since(std::time::UNIX_EPOCH)
        .map_or(0, |d| d.as_secs());
    Ok(RunOptions {
        source,
        out: c.out.unwrap_or_else(|| PathBuf::from(format!("runs/{instance}-{secs}"))),
        instance,
        config: c.config,
        screen: screen(&c.screen, default_off)?,
        duration: None,
        log: None,
        period_ms: 20,
        plots: !c.no_plots,
    })
}

fn main() {
    if let Err(e) = real_main() {
        eprintln!("fdi: {e:#}");
        std::process::exit(1);
    }
}

fn real_main() -> anyhow::Result<()> {
    let cli = Cli::parse();
    shared::shutdown::install()?;
    let pid = std::process::id();
    match cli.cmd {
        Cmd::Demo { fast, scenario, seed, profile, common } => {
            let src = Source::Sim { scenario, seed, profile, fast };
            let opts = options(common, src, format!("demo-{pid}"), false)?;
            let r = run(&opts)?;
            print!("{}", r.summary);
        }
        Cmd::Run { port, log, duration, common } => {
            anyhow::ensure!(
                std::path::Path::new(&port).exists(),
                "serial port {port} does not exist; is the adapter plugged in and the path right?"
            );
            let mut opts =
                options(common, Source::Port(port), shared::DEFAULT_INSTANCE.into(), false)?;
            opts.log = Some(log);
            opts.duration = duration;
            let r = run(&opts)?;
            print!("{}", r.summary);
        }
        Cmd::Bench { what: Bench::Latency { duration, scenario, common } } => {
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
                r.records.len()
            );
            print!("{}", r.latency.table());
            let e2e = &r.latency.total[fdi::latency::E2E];
            if !e2e.is_empty() {
                println!(
                    "end to end / wire floor (5.729 ms): p50 {:.3}, p99 {:.3}, max {:.3}; deadline misses {} of {}",
                    e2e.value_at_quantile(0.5) as f64 / 5_729_166.0,
                    e2e.value_at_quantile(0.99) as f64 / 5_729_166.0,
                    e2e.max() as f64 / 5_729_166.0,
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
            println!("histograms: {}", opts.out.join("latency.hlog").display());
        }
    }
    Ok(())
}
