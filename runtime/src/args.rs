//! The command line of each process, as one typed description: the
//! process parses it (`#[command(flatten)]`), and the launcher, the tests
//! and the unit files' `ExecStart` build it with [`ProcessArgs::to_args`],
//! so no flag is spelled by hand twice.
//!
//! A field left at its default is not written, so the built command line
//! is the shortest one that the process parses back into the same value
//! (a test checks the round trip for every process).

use std::ffi::OsString;
use std::path::PathBuf;

use clap::Args;

/// The flags every FDI process (acquisition, estimator, classifier) takes.
#[derive(Debug, Clone, PartialEq, Eq, Args)]
pub struct Common {
    /// Instance name: services fdi/INSTANCE/….
    #[arg(long, default_value = shared::DEFAULT_INSTANCE)]
    pub instance: String,
    /// Config file (TOML), read over /etc/fdi/fdi.toml and
    /// /etc/fdi/INSTANCE.toml (later wins); a plant file's `[[motor]]` of
    /// this instance applies too.
    #[arg(long, global = true)]
    pub config: Option<PathBuf>,
    /// The instance's state directory. Default: $STATE_DIRECTORY/INSTANCE,
    /// /var/lib/fdi/INSTANCE as root, else ~/.local/state/fdi/INSTANCE.
    #[arg(long)]
    pub state_dir: Option<PathBuf>,
    /// Back-pressure instead of discarding when a subscriber is full (for
    /// board-sim --fast runs; never on a real board).
    #[arg(long)]
    pub lossless: bool,
}

impl Default for Common {
    fn default() -> Self {
        Self {
            instance: shared::DEFAULT_INSTANCE.to_owned(),
            config: None,
            state_dir: None,
            lossless: false,
        }
    }
}

impl Common {
    /// The flags of an instance.
    pub fn for_instance(instance: &str) -> Self {
        Self { instance: instance.to_owned(), ..Self::default() }
    }
}

/// `acquisition`: the serial side.
#[derive(Debug, Clone, Default, PartialEq, Eq, Args)]
pub struct AcquisitionArgs {
    /// The flags of every process.
    #[command(flatten)]
    pub common: Common,
    /// Serial device (or a board-sim --link path). Overrides `[link]` port.
    #[arg(long)]
    pub port: Option<String>,
    /// Write the decoded frames as CSV (the estimator's replay input),
    /// rotated under the instance's disk budget.
    #[arg(long)]
    pub record: Option<PathBuf>,
    /// Line rate. Overrides `[link]` baud.
    #[arg(long)]
    pub baud: Option<u32>,
    /// Frame period (ms) asked of the board. Overrides `[link]` period_ms.
    #[arg(long)]
    pub period_ms: Option<u8>,
    /// Stop after this many valid frames.
    #[arg(long)]
    pub max_frames: Option<u64>,
    /// Before the first request, wait for this many subscribers of the
    /// frames (with --lossless, so that none misses the first frames).
    #[arg(long, default_value_t = 0)]
    pub wait_subscribers: usize,
}

/// `estimator`: the RLS, live.
#[derive(Debug, Clone, Default, PartialEq, Eq, Args)]
pub struct EstimatorArgs {
    /// The flags of every process.
    #[command(flatten)]
    pub common: Common,
    /// Checkpoint file to resume from and write to (overrides `[estimator]`
    /// checkpoint; default: estimator.ckpt in the state directory).
    #[arg(long)]
    pub checkpoint: Option<PathBuf>,
    /// Checkpoint interval in ms (overrides `[estimator]` checkpoint_interval_ms).
    #[arg(long, value_parser = clap::value_parser!(u64).range(1..))]
    pub checkpoint_interval_ms: Option<u64>,
}

/// What the classifier shows on its terminal.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Default, clap::ValueEnum)]
pub enum Screen {
    /// The dashboard on a terminal, plain lines otherwise.
    #[default]
    Auto,
    /// The dashboard.
    Tui,
    /// One plain line a second.
    Plain,
    /// Nothing.
    Off,
}

/// `classifier`: the Bayes diagnosis, live.
#[derive(Debug, Clone, Default, PartialEq, Args)]
pub struct ClassifierArgs {
    /// The flags of every process.
    #[command(flatten)]
    pub common: Common,
    /// Model: `default` (the trained model), `paper` (Table 4 on R) or a model file.
    #[arg(long)]
    pub model: Option<String>,
    /// Diagnosis log (CSV), appended to; rotated files sit beside it.
    /// Default: diagnosis.csv in the state directory.
    #[arg(long)]
    pub log: Option<PathBuf>,
    /// Screen: auto (dashboard on a terminal, else plain lines), tui, plain, off.
    #[arg(long, value_enum)]
    pub screen: Option<Screen>,
    /// Consecutive estimates a new class must hold before it is reported
    /// (overrides `[classifier]` hold_estimates).
    #[arg(long)]
    pub hold: Option<u32>,
    /// Probability of the χ² bound past which an estimate is unknown
    /// (overrides `[classifier]` unknown_probability).
    #[arg(long = "unknown-p")]
    pub unknown_p: Option<f64>,
}

/// `board-sim`: the simulated board and motor.
#[derive(Debug, Clone, PartialEq, Args)]
pub struct BoardSimArgs {
    /// Create a pseudo-terminal and make this path a symbolic link to it.
    #[arg(long, conflicts_with = "port", required_unless_present = "port")]
    pub link: Option<PathBuf>,
    /// Drive a real serial device instead (19200 8N1).
    #[arg(long)]
    pub port: Option<String>,
    /// Send as fast as the reader takes frames instead of in real time.
    #[arg(long)]
    pub fast: bool,
    /// Scenario: paper-1, paper-2, paper-3 or a TOML file (overrides
    /// `[board_sim]` scenario).
    #[arg(long)]
    pub scenario: Option<String>,
    /// Motor profile: paper or ideal (overrides `[board_sim]` profile).
    #[arg(long)]
    pub profile: Option<String>,
    /// Motor: a shipped motor file's name or a motor file (overrides
    /// `[board_sim]` motor; wins over the profile).
    #[arg(long)]
    pub motor: Option<String>,
    /// Seed of all randomness, same seed, same bytes (overrides
    /// `[board_sim]` seed).
    #[arg(long)]
    pub seed: Option<u64>,
    /// Instance name: the truth goes out on fdi/INSTANCE/truth.
    #[arg(long, default_value = shared::DEFAULT_INSTANCE)]
    pub instance: String,
    /// Do not publish the truth channel.
    #[arg(long)]
    pub no_truth: bool,
    /// Seconds to wait for token return after the scenario's end.
    #[arg(long, default_value_t = 10.0)]
    pub linger: f64,
    /// Override the scenario's duration (s of motor time).
    #[arg(long)]
    pub duration: Option<f64>,
    /// A config file on top of the installed ones, the instance's own
    /// (`[board_sim]`, and `[scaling]`, which the motor's board must match).
    #[arg(long)]
    pub config: Option<PathBuf>,
}

impl Default for BoardSimArgs {
    fn default() -> Self {
        Self {
            link: None,
            port: None,
            fast: false,
            scenario: None,
            profile: None,
            motor: None,
            config: None,
            seed: None,
            instance: shared::DEFAULT_INSTANCE.into(),
            no_truth: false,
            linger: 10.0,
            duration: None,
        }
    }
}

/// Parses the command line of `binary` as `C`. `--help` and `--version`
/// print and exit 0; anything wrong prints one line (`binary: what is
/// wrong (see binary --help)`) and exits 2.
pub fn parse_or_exit<C: clap::Parser>(binary: &str) -> C {
    match C::try_parse() {
        Ok(c) => c,
        Err(e) => {
            use clap::error::ErrorKind;
            if matches!(e.kind(), ErrorKind::DisplayHelp | ErrorKind::DisplayVersion) {
                let _ = e.print();
                std::process::exit(0);
            }
            let text = e.render().to_string();
            let first = text.lines().next().unwrap_or("bad arguments");
            let first = first.strip_prefix("error: ").unwrap_or(first);
            let first = first.split_whitespace().collect::<Vec<_>>().join(" ");
            eprintln!("{binary}: {first} (see {binary} --help)");
            std::process::exit(2);
        }
    }
}

/// A process's command line, built from its typed arguments.
pub trait ProcessArgs {
    /// The binary's name.
    const BINARY: &'static str;
    /// The arguments (without the binary): only what differs from the defaults.
    fn to_args(&self) -> Vec<OsString>;
}

/// Builds an argument list flag by flag.
#[derive(Debug, Default)]
struct Line(Vec<OsString>);

impl Line {
    fn flag(&mut self, name: &str, on: bool) -> &mut Self {
        if on {
            self.0.push(format!("--{name}").into());
        }
        self
    }

    fn opt(&mut self, name: &str, v: Option<impl Into<OsString>>) -> &mut Self {
        if let Some(v) = v {
            self.0.push(format!("--{name}").into());
            self.0.push(v.into());
        }
        self
    }

    fn common(&mut self, c: &Common) -> &mut Self {
        let default = Common::default();
        self.opt("instance", (c.instance != default.instance).then(|| c.instance.clone()))
            .opt("config", c.config.clone())
            .opt("state-dir", c.state_dir.clone())
            .flag("lossless", c.lossless)
    }
}

impl ProcessArgs for AcquisitionArgs {
    const BINARY: &'static str = "acquisition";

    fn to_args(&self) -> Vec<OsString> {
        let mut l = Line::default();
        l.common(&self.common)
            .opt("port", self.port.clone())
            .opt("record", self.record.clone())
            .opt("baud", self.baud.map(|v| v.to_string()))
            .opt("period-ms", self.period_ms.map(|v| v.to_string()))
            .opt("max-frames", self.max_frames.map(|v| v.to_string()))
            .opt(
                "wait-subscribers",
                (self.wait_subscribers != 0).then(|| self.wait_subscribers.to_string()),
            );
        l.0
    }
}

impl ProcessArgs for EstimatorArgs {
    const BINARY: &'static str = "estimator";

    fn to_args(&self) -> Vec<OsString> {
        let mut l = Line::default();
        l.common(&self.common)
            .opt("checkpoint", self.checkpoint.clone())
            .opt("checkpoint-interval-ms", self.checkpoint_interval_ms.map(|v| v.to_string()));
        l.0
    }
}

impl ProcessArgs for ClassifierArgs {
    const BINARY: &'static str = "classifier";

    fn to_args(&self) -> Vec<OsString> {
        use clap::ValueEnum;
        let mut l = Line::default();
        l.common(&self.common)
            .opt("model", self.model.clone())
            .opt("log", self.log.clone())
            .opt(
                "screen",
                self.screen.and_then(|s| s.to_possible_value()).map(|v| v.get_name().to_owned()),
            )
            .opt("hold", self.hold.map(|v| v.to_string()))
            .opt("unknown-p", self.unknown_p.map(|v| v.to_string()));
        l.0
    }
}

impl ProcessArgs for BoardSimArgs {
    const BINARY: &'static str = "board-sim";

    fn to_args(&self) -> Vec<OsString> {
        let d = Self::default();
        let mut l = Line::default();
        l.opt("link", self.link.clone())
            .opt("port", self.port.clone())
            .flag("fast", self.fast)
            .opt("scenario", self.scenario.clone())
            .opt("profile", self.profile.clone())
            .opt("motor", self.motor.clone())
            .opt("seed", self.seed.map(|s| s.to_string()))
            .opt("instance", (self.instance != d.instance).then(|| self.instance.clone()))
            .flag("no-truth", self.no_truth)
            .opt("linger", (self.linger != d.linger).then(|| self.linger.to_string()))
            .opt("duration", self.duration.map(|v| v.to_string()))
            .opt("config", self.config.clone());
        l.0
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use clap::{FromArgMatches, Parser};

    /// Parses `args` as the process would.
    fn parse<T: Args + FromArgMatches>(args: &[OsString]) -> T {
        #[derive(Parser)]
        struct Cli<T: Args> {
            #[command(flatten)]
            inner: T,
        }
        let argv = std::iter::once(OsString::from("bin")).chain(args.iter().cloned());
        Cli::<T>::try_parse_from(argv).unwrap_or_else(|e| panic!("{args:?}: {e}")).inner
    }

    fn common() -> Common {
        Common {
            instance: "pump-1".into(),
            config: Some("/etc/fdi/plant.toml".into()),
            state_dir: Some("/var/lib/fdi/pump-1".into()),
            lossless: true,
        }
    }

    #[test]
    fn every_process_parses_back_what_was_built() {
        let a = AcquisitionArgs {
            common: common(),
            port: Some("/dev/ttyUSB0".into()),
            record: Some("frames.csv".into()),
            baud: Some(9600),
            period_ms: Some(10),
            max_frames: Some(5),
            wait_subscribers: 2,
        };
        assert_eq!(parse::<AcquisitionArgs>(&a.to_args()), a);
        let e = EstimatorArgs {
            common: common(),
            checkpoint: Some("x.ckpt".into()),
            checkpoint_interval_ms: Some(250),
        };
        assert_eq!(parse::<EstimatorArgs>(&e.to_args()), e);
        let c = ClassifierArgs {
            common: common(),
            model: Some("paper".into()),
            log: Some("d.csv".into()),
            screen: Some(Screen::Off),
            hold: Some(7),
            unknown_p: Some(0.99),
        };
        assert_eq!(parse::<ClassifierArgs>(&c.to_args()), c);
        let b = BoardSimArgs {
            link: Some("/tmp/tty".into()),
            fast: true,
            scenario: Some("paper-2".into()),
            motor: Some("fan-12v".into()),
            seed: Some(9),
            instance: "pump-1".into(),
            linger: 30.0,
            duration: Some(12.5),
            config: Some("/etc/x.toml".into()),
            ..BoardSimArgs::default()
        };
        assert_eq!(parse::<BoardSimArgs>(&b.to_args()), b);
    }

    #[test]
    fn defaults_are_not_written() {
        assert!(EstimatorArgs::default().to_args().is_empty());
        let a = ClassifierArgs { common: Common::for_instance("m3"), ..Default::default() };
        assert_eq!(a.to_args(), ["--instance", "m3"].map(OsString::from));
        assert_eq!(parse::<ClassifierArgs>(&[]), ClassifierArgs::default());
    }
}

/// `plant-link`: the instance's diagnoses to the plant over MQTT (its
/// `[mqtt]` table says where; nothing secret is ever on the command line).
#[derive(Debug, Clone, Default, PartialEq, Eq, Args)]
pub struct PlantLinkArgs {
    /// The flags of every process (`--lossless` changes nothing here: the
    /// plant link only subscribes).
    #[command(flatten)]
    pub common: Common,
}

impl ProcessArgs for PlantLinkArgs {
    const BINARY: &'static str = "plant-link";

    fn to_args(&self) -> Vec<OsString> {
        let mut l = Line::default();
        l.common(&self.common);
        l.0
    }
}

#[cfg(test)]
mod plant_link_tests {
    use super::*;
    use clap::Parser;

    #[derive(Parser)]
    struct Cli {
        #[command(flatten)]
        inner: PlantLinkArgs,
    }

    #[test]
    fn plant_link_parses_back_what_was_built() {
        let a = PlantLinkArgs {
            common: Common {
                instance: "pump-1".into(),
                config: Some("/etc/fdi/plant.toml".into()),
                state_dir: Some("/var/lib/fdi/pump-1".into()),
                lossless: false,
            },
        };
        let argv = std::iter::once(OsString::from("plant-link")).chain(a.to_args());
        assert_eq!(Cli::try_parse_from(argv).unwrap().inner, a);
        assert!(PlantLinkArgs::default().to_args().is_empty());
    }
}
