//! board-sim's settings: the `[board_sim]` table ([`BoardSimConfig`]), and
//! what a run needs ([`SimConfig`]), resolved from the instance's
//! configuration and board-sim's command line by [`resolve`].

use std::path::PathBuf;
use std::time::Duration;

use runtime::args::BoardSimArgs;
use runtime::config::Table;
use runtime::{ConfigError, ConfigFile};
use serde::{Deserialize, Serialize};

use super::profile::Profile;
use super::scenario::{Scenario, ScenarioError};

/// The simulated motor and what happens to it. Read by board-sim only,
/// never on a real board, from the instance's files (/etc/fdi/fdi.toml,
/// /etc/fdi/INSTANCE.toml); its flags --profile, --scenario and --seed win
/// over it.
#[derive(Debug, Clone, PartialEq, Eq, Serialize, Deserialize, schemars::JsonSchema)]
#[serde(default, deny_unknown_fields)]
pub struct BoardSimConfig {
    /// motor profile: paper or ideal.
    pub profile: String,
    /// paper-1, paper-2, paper-3 or a scenario TOML file.
    pub scenario: String,
    /// seed of all randomness (same seed, same bytes).
    pub seed: u64,
}

impl Default for BoardSimConfig {
    fn default() -> Self {
        Self { profile: "paper".into(), scenario: "paper-1".into(), seed: 1 }
    }
}

impl Table for BoardSimConfig {
    const NAME: &'static str = "board_sim";

    fn validate(&self) -> Result<(), String> {
        match Profile::by_name(&self.profile) {
            Some(_) => Ok(()),
            None => Err(format!("profile {:?} is neither paper nor ideal", self.profile)),
        }
    }
}

/// Where board-sim talks.
#[derive(Debug, Clone, PartialEq, Eq)]
pub enum Line {
    /// A pseudo-terminal whose slave is linked at this path.
    Pty(PathBuf),
    /// A real serial device.
    Port(String),
}

/// Everything a board-sim run needs ([`resolve`] makes it).
#[derive(Debug, Clone)]
pub struct SimConfig {
    /// The line.
    pub line: Line,
    /// As fast as the reader takes frames, instead of real time.
    pub fast: bool,
    /// Motor profile.
    pub profile: Profile,
    /// Scenario, its duration as asked.
    pub scenario: Scenario,
    /// Seed of all randomness.
    pub seed: u64,
    /// Instance name for the truth channel.
    pub instance: String,
    /// Publish the truth channel.
    pub publish_truth: bool,
    /// How long to wait for token return after the scenario's end.
    pub linger: Duration,
}

/// Why board-sim's settings cannot be used.
#[derive(Debug, thiserror::Error)]
pub enum ResolveError {
    /// `[board_sim]`, or a flag that maps to one of its keys.
    #[error(transparent)]
    Config(#[from] ConfigError),
    /// The scenario cannot be loaded.
    #[error(transparent)]
    Scenario(#[from] ScenarioError),
    /// A flag of its own that cannot work.
    #[error("{0}")]
    Flag(String),
}

/// The flags of `args` that map to `[board_sim]` keys, as the last layer of
/// `file`: a flag given wins over every file.
fn with_flags(file: &ConfigFile, args: &BoardSimArgs) -> ConfigFile {
    let mut file = file.clone();
    if let Some(p) = &args.profile {
        file.set_flag("board_sim", "profile", p.as_str(), "--profile");
    }
    if let Some(s) = &args.scenario {
        file.set_flag("board_sim", "scenario", s.as_str(), "--scenario");
    }
    // a seed past i64 is no TOML integer: [`resolve`] takes it as it is
    if let Some(seed) = args.seed.and_then(|s| i64::try_from(s).ok()) {
        file.set_flag("board_sim", "seed", seed, "--seed");
    }
    file
}

/// board-sim's settings: `[board_sim]` of `file` with the flags over it,
/// the scenario loaded, and the rest of `args`, each checked.
pub fn resolve(file: &ConfigFile, args: &BoardSimArgs) -> Result<SimConfig, ResolveError> {
    let mut t: BoardSimConfig = with_flags(file, args).get()?;
    if let Some(seed) = args.seed.filter(|s| i64::try_from(*s).is_err()) {
        t.seed = seed;
    }
    let profile = Profile::by_name(&t.profile)
        .ok_or_else(|| ResolveError::Flag(format!("profile {:?} is unknown", t.profile)))?;
    let mut scenario = Scenario::load(&t.scenario)?;
    if let Some(d) = args.duration {
        if !(d.is_finite() && d > 0.0) {
            return Err(ResolveError::Flag(format!(
                "--duration {d} must be a positive number of seconds"
            )));
        }
        scenario.duration_s = d;
    }
    if !(args.linger.is_finite() && args.linger >= 0.0) {
        return Err(ResolveError::Flag(format!(
            "--linger {} must be a non-negative number of seconds",
            args.linger
        )));
    }
    let line = match (&args.link, &args.port) {
        (Some(l), None) => Line::Pty(l.clone()),
        (None, Some(p)) => Line::Port(p.clone()),
        _ => {
            return Err(ResolveError::Flag(
                "give exactly one of --link <path> or --port <device>".into(),
            ));
        }
    };
    Ok(SimConfig {
        line,
        fast: args.fast,
        profile,
        scenario,
        seed: t.seed,
        instance: args.instance.clone(),
        publish_truth: !args.no_truth,
        linger: Duration::from_secs_f64(args.linger),
    })
}

#[cfg(test)]
mod tests {
    use std::path::Path;

    use super::*;

    fn args() -> BoardSimArgs {
        BoardSimArgs { link: Some("/tmp/tty".into()), ..BoardSimArgs::default() }
    }

    fn sut(text: &str, args: &BoardSimArgs) -> Result<SimConfig, String> {
        let file = ConfigFile::parse(Path::new("/etc/fdi/m1.toml"), text).unwrap();
        resolve(&file, args).map_err(|e| e.to_string())
    }

    #[test]
    fn the_file_sets_what_no_flag_changes_and_a_flag_wins() {
        let text = "[board_sim]\nprofile = \"ideal\"\nscenario = \"paper-2\"\nseed = 7\n";
        let c = sut(text, &args()).unwrap();
        assert_eq!((c.profile.name, c.scenario.name.as_str(), c.seed), ("ideal", "paper-2", 7));
        let a = BoardSimArgs { scenario: Some("paper-3".into()), seed: Some(9), ..args() };
        let c = sut(text, &a).unwrap();
        assert_eq!((c.profile.name, c.scenario.name.as_str(), c.seed), ("ideal", "paper-3", 9));
        let c = sut("", &args()).unwrap();
        assert_eq!((c.profile.name, c.scenario.name.as_str(), c.seed), ("paper", "paper-1", 1));
        let c = sut(text, &BoardSimArgs { seed: Some(u64::MAX), ..args() }).unwrap();
        assert_eq!(c.seed, u64::MAX);
        assert_eq!(c.line, Line::Pty("/tmp/tty".into()));
    }

    #[test]
    fn what_cannot_work_is_one_line_naming_it() {
        let e = sut("[board_sim]\nprofile = \"fast\"\n", &args()).unwrap_err();
        assert!(e.contains("m1.toml") && e.contains("neither paper nor ideal"), "{e}");
        let e = sut("", &BoardSimArgs { profile: Some("x".into()), ..args() }).unwrap_err();
        assert!(e.starts_with("flag --profile:"), "{e}");
        let e = sut("", &BoardSimArgs { scenario: Some("nope".into()), ..args() }).unwrap_err();
        assert!(e.contains("nope"), "{e}");
        let e = sut("", &BoardSimArgs { duration: Some(0.0), ..args() }).unwrap_err();
        assert!(e.contains("--duration"), "{e}");
        let e = sut("", &BoardSimArgs { linger: -1.0, ..args() }).unwrap_err();
        assert!(e.contains("--linger"), "{e}");
        let e = sut("", &BoardSimArgs { link: None, ..args() }).unwrap_err();
        assert!(e.contains("exactly one of"), "{e}");
        let e = sut("[board_sim]\nsed = 1\n", &args()).unwrap_err();
        assert!(e.contains("sed"), "{e}");
    }

    #[test]
    fn the_table_documents_every_key() {
        let doc = runtime::config::schema::TableDoc::of::<BoardSimConfig>();
        assert!(!doc.doc.is_empty());
        for k in &doc.keys {
            assert!(!k.doc.is_empty() && k.default.is_some(), "[board_sim] {}", k.name);
        }
    }
}
