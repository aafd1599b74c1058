//! board-sim's settings: the `[board_sim]` table ([`BoardSimConfig`]), and
//! what a run needs ([`SimConfig`]), resolved from the instance's
//! configuration and board-sim's command line by [`resolve`].

use std::path::PathBuf;
use std::time::Duration;

use runtime::args::BoardSimArgs;
use runtime::config::Table;
use runtime::{ConfigError, ConfigFile};
use serde::{Deserialize, Serialize};
use shared::Scaling;

use super::motor_file::MotorFileError;
use super::profile::Profile;
use super::scenario::{Scenario, ScenarioError};

/// The simulated motor and what happens to it. Read by board-sim only,
/// never on a real board, from the instance's files (/etc/fdi/fdi.toml,
/// /etc/fdi/INSTANCE.toml, --config); its flags --profile, --motor,
/// --scenario and --seed win over it.
#[derive(Debug, Clone, PartialEq, Eq, Serialize, Deserialize, schemars::JsonSchema)]
#[serde(default, deny_unknown_fields)]
pub struct BoardSimConfig {
    /// motor profile: paper or ideal.
    pub profile: String,
    /// motor file: a shipped motor (paper, fan-12v, pump-48v,
    /// conveyor-24v) or a motor file's path; wins over profile (not set:
    /// the profile). Its board's `[scaling]` must be the instance's.
    #[schemars(example = "fan-12v")]
    pub motor: Option<String>,
    /// paper-1, paper-2, paper-3, a shipped duty (steps-5min,
    /// commission-20min, open-loop-step) or a scenario TOML file.
    pub scenario: String,
    /// seed of all randomness (same seed, same bytes).
    pub seed: u64,
}

impl Default for BoardSimConfig {
    fn default() -> Self {
        Self { profile: "paper".into(), motor: None, scenario: "paper-1".into(), seed: 1 }
    }
}

impl Table for BoardSimConfig {
    const NAME: &'static str = "board_sim";

    fn validate(&self) -> Result<(), String> {
        if Profile::by_name(&self.profile).is_none() {
            return Err(format!("profile {:?} is neither paper nor ideal", self.profile));
        }
        match &self.motor {
            Some(m) => Profile::load(m).map(drop).map_err(|e| format!("motor = {m:?}: {e}")),
            None => Ok(()),
        }
    }
}

impl BoardSimConfig {
    /// The motor it names: `motor` when set, else `profile`.
    pub fn motor_profile(&self) -> Result<Profile, MotorFileError> {
        match &self.motor {
            Some(m) => Profile::load(m),
            None => Profile::load(&self.profile),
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
    /// The scenario cannot be loaded, or asks what the motor cannot do.
    #[error(transparent)]
    Scenario(#[from] ScenarioError),
    /// The motor file cannot be loaded.
    #[error(transparent)]
    Motor(#[from] MotorFileError),
    /// The motor's board scales its frames otherwise than the instance's
    /// `[scaling]` says: acquisition would mis-read every frame.
    #[error("{0}")]
    Scaling(String),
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
    if let Some(m) = &args.motor {
        file.set_flag("board_sim", "motor", m.as_str(), "--motor");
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

/// Refuses a motor whose board scales its frames otherwise than the
/// instance's `[scaling]`, naming the first factor that differs.
fn same_scaling(profile: &Profile, instance: &Scaling) -> Result<(), ResolveError> {
    let (m, i) = (profile.scaling, instance);
    let factors = [
        ("phase_zero_code", m.phase_zero_code, i.phase_zero_code),
        ("phase_amps_per_code", m.phase_amps_per_code, i.phase_amps_per_code),
        ("bridge_amps_per_code", m.bridge_amps_per_code, i.bridge_amps_per_code),
        ("pwm_full_scale", m.pwm_full_scale, i.pwm_full_scale),
        ("rpm_per_count", m.rpm_per_count, i.rpm_per_count),
    ];
    match factors.iter().find(|(_, a, b)| a != b) {
        None => Ok(()),
        Some((key, a, b)) => Err(ResolveError::Scaling(format!(
            "motor {}'s board scales [scaling] {key} = {a}, the instance's [scaling] says {b}: \
             put the motor's [scaling] in the instance's configuration",
            profile.name
        ))),
    }
}

/// board-sim's settings: `[board_sim]` of `file` with the flags over it,
/// the motor and the scenario loaded and checked against each other and
/// the instance's `[scaling]`, and the rest of `args`, each checked.
pub fn resolve(file: &ConfigFile, args: &BoardSimArgs) -> Result<SimConfig, ResolveError> {
    let mut t: BoardSimConfig = with_flags(file, args).get()?;
    if let Some(seed) = args.seed.filter(|s| i64::try_from(*s).is_err()) {
        t.seed = seed;
    }
    let profile = t.motor_profile()?;
    same_scaling(&profile, &file.get::<Scaling>()?)?;
    let mut scenario = Scenario::load(&t.scenario)?;
    scenario.check_motor(&profile)?;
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
        assert_eq!(
            (c.profile.name.as_str(), c.scenario.name.as_str(), c.seed),
            ("ideal", "paper-2", 7)
        );
        let a = BoardSimArgs { scenario: Some("paper-3".into()), seed: Some(9), ..args() };
        let c = sut(text, &a).unwrap();
        assert_eq!(
            (c.profile.name.as_str(), c.scenario.name.as_str(), c.seed),
            ("ideal", "paper-3", 9)
        );
        let c = sut("", &args()).unwrap();
        assert_eq!(
            (c.profile.name.as_str(), c.scenario.name.as_str(), c.seed),
            ("paper", "paper-1", 1)
        );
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
            let shown = k.default.is_some() || k.example.is_some();
            assert!(!k.doc.is_empty() && shown, "[board_sim] {}", k.name);
        }
    }

    #[test]
    fn a_motor_wins_over_the_profile_and_the_flag_over_the_file() {
        let c = sut("[board_sim]\nprofile = \"ideal\"\nmotor = \"pump-48v\"\n", &args()).unwrap();
        assert_eq!(c.profile, Profile::load("pump-48v").unwrap());
        let a = BoardSimArgs { motor: Some("conveyor-24v".into()), ..args() };
        let c = sut("[board_sim]\nmotor = \"pump-48v\"\n", &a).unwrap();
        assert_eq!(c.profile.name, "conveyor-24v");
        let c = sut("[board_sim]\nmotor = \"paper\"\n", &args()).unwrap();
        assert_eq!(c.profile, Profile::paper());
    }

    #[test]
    fn a_motor_whose_board_scales_otherwise_than_the_instance_is_refused() {
        let e = sut("[board_sim]\nmotor = \"fan-12v\"\n", &args()).unwrap_err();
        assert_eq!(
            e,
            "motor fan-12v's board scales [scaling] phase_amps_per_code = 0.004, the instance's \
             [scaling] says 0.02: put the motor's [scaling] in the instance's configuration"
        );
        let e = sut("[scaling]\nrpm_per_count = 8\n", &args()).unwrap_err();
        assert!(e.starts_with("motor paper's board scales [scaling] rpm_per_count = 4"), "{e}");
        let fan = "[board_sim]\nmotor = \"fan-12v\"\n[scaling]\nphase_amps_per_code = 0.004\n\
                   bridge_amps_per_code = 0.002\nrpm_per_count = 10\n";
        let c = sut(fan, &args()).unwrap();
        assert_eq!(c.profile.scaling.rpm_per_count, 10.0);
    }

    #[test]
    fn a_motor_that_cannot_load_or_a_duty_it_cannot_run_is_one_line() {
        let e = sut("[board_sim]\nmotor = \"/no/such/motor.toml\"\n", &args()).unwrap_err();
        assert!(e.contains("m1.toml") && e.contains("motor = \"/no/such/motor.toml\""), "{e}");
        let e = sut("", &BoardSimArgs { motor: Some("nope".into()), ..args() }).unwrap_err();
        assert!(e.starts_with("flag --motor:") && e.contains("nope"), "{e}");
        let dir = tempfile::tempdir().unwrap();
        let duty = dir.path().join("fast.toml");
        std::fs::write(&duty, "duration_s = 60\n[[setpoint]]\nat_s = 0\nrpm = 1500\n").unwrap();
        let a = BoardSimArgs { scenario: Some(duty.display().to_string()), ..args() };
        let e = sut("", &a).unwrap_err();
        assert!(e.contains("[[setpoint]] #1: 1500.0 rpm is outside what motor paper's"), "{e}");
        let e = sut("[board_sim]\nmotor = \"pump-48v\"\n", &a);
        assert!(e.is_err(), "1500 rpm is beyond the pump's 1020 rpm too");
    }
}
