//! The `[classifier]` table ([`ClassifierConfig`]), its one resolver
//! ([`resolve`]) and the [`Settings`] a run uses.
//!
//! [`resolve`] is what the classifier's `main` calls, and what `fdi check`
//! and the launcher call to refuse an instance's classifier settings before
//! any process starts:
//!
//! ```text
//! ConfigFile (defaults, /etc/fdi/fdi.toml, /etc/fdi/<instance>.toml, --config, [[motor]])
//!   + the flags that are keys (apply_flags: --model, --log, --screen, --hold, --unknown-p, --lossless)
//!   → ConfigFile::get::<ClassifierConfig>() (unknown keys, types, ClassifierConfig's validate)
//!   → the model loaded (a commissioned one with [[classifier.fault]]), the unknown bound,
//!     the log path, [link] period_ms, [storage]
//!   → the model checked against [motor] (estimator::MotorSettings): its features
//!     produced, the coil it was commissioned with
//!   → Settings
//! ```
//!
//! A relative `model` or `log` from a config file is taken from the
//! directory of the config file read last; one from a flag, from the
//! working directory.

use std::path::{Path, PathBuf};

use runtime::args::ClassifierArgs;
use runtime::config::{Origin, Table};
use runtime::{ConfigError, ConfigFile, Realtime, StorageConfig};
use serde::{Deserialize, Serialize};
use shared::Delivery;
use shared::line::LineQualitySettings;

use crate::error::ModelError;
use crate::model::{FaultSignature, Feature, Model};

/// Where the classifier shows what it does.
#[derive(
    Debug, Clone, Copy, PartialEq, Eq, Default, Serialize, Deserialize, schemars::JsonSchema,
)]
#[serde(rename_all = "lowercase")]
pub enum ScreenMode {
    /// The dashboard if stdout is a terminal, else plain lines.
    #[default]
    Auto,
    /// The ratatui dashboard.
    Tui,
    /// One plain line a second on stdout.
    Plain,
    /// Nothing on stdout.
    Off,
}

impl ScreenMode {
    /// Auto resolved against whether stdout is a terminal.
    pub fn resolve(self) -> Self {
        match self {
            Self::Auto => {
                if std::io::IsTerminal::is_terminal(&std::io::stdout()) {
                    Self::Tui
                } else {
                    Self::Plain
                }
            }
            other => other,
        }
    }
}

/// Bayes classification, hysteresis and the diagnosis log. Read by the
/// classifier.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize, schemars::JsonSchema)]
#[serde(default, deny_unknown_fields)]
pub struct ClassifierConfig {
    /// "default" (built in, trained on board-sim's paper motor), "paper"
    /// (Table 4 on R) or a model file, relative to the directory of the
    /// config file read last.
    pub model: String,
    /// posterior a class must reach to be named, in (0, 1].
    pub credible_posterior: f64,
    /// ms after a detected change past which "no class credible" or "far
    /// from every class" means unknown (before it: changing).
    pub settle_ms: u64,
    /// p in (0, 1] of the χ² quantile bounding r² (squared Mahalanobis
    /// distance to the nearest class); past it: unknown; 1 never says
    /// unknown.
    pub unknown_probability: f64,
    /// explicit bound on r² (positive, or inf) instead of the χ² quantile
    /// of unknown_probability (13.816 for two features, 10.828 for one);
    /// the flag --unknown-p wins over it.
    #[schemars(example = 13.816)]
    pub unknown_mahalanobis2: Option<f64>,
    /// estimates in a row a new class (or unknown) must hold before it is
    /// reported, at least 1.
    pub hold_estimates: u32,
    /// diagnosis log, relative to the directory of the config file read
    /// last; none: diagnosis.csv in the instance's state directory
    /// (`/var/lib/fdi/<instance>` for the units).
    #[schemars(example = "/var/lib/fdi/motor0/diagnosis.csv")]
    pub log: Option<PathBuf>,
    /// ms without an updated estimate before the diagnosis is "stale", at
    /// least 1.
    pub stale_after_ms: u64,
    /// per frame, estimated frames that pass the checksum altered above
    /// which the diagnosis is "degraded", below 1; 0: never.
    pub undetected_max: f64,
    /// s, time constant of the line's error rates, at least 1.
    pub line_window_s: f64,
    /// auto | tui | plain | off; the unit passes --screen off.
    pub screen: ScreenMode,
    /// publish diagnoses with back-pressure (fast test runs only, never on
    /// a real board).
    pub lossless: bool,
    /// s, span of the dashboard's R̂ and K̂_E charts (10 at least).
    pub chart_span_s: u32,
    /// real time of the classifier's frame thread.
    pub realtime: Realtime,
    /// fault classes of a commissioned model (one with `[healthy]`) as
    /// departures from its healthy motor, classes 1, 2, … in order: one
    /// `[[classifier.fault]]` table each, with `name` and any of
    /// `delta_r_ohm` (Ω added in series, which does not heat) and
    /// `delta_i_a` (A of extra mean current at the same speed and
    /// acceleration); none: the paper's four classes scaled to the motor.
    pub fault: Vec<FaultSignature>,
}

impl Default for ClassifierConfig {
    fn default() -> Self {
        Self {
            model: "default".to_owned(),
            credible_posterior: 0.95,
            settle_ms: 10_000,
            unknown_probability: 0.999,
            unknown_mahalanobis2: None,
            // 1 s at the paper's 20 ms
            hold_estimates: 50,
            log: None,
            stale_after_ms: 2000,
            // After a change the estimate rests on the frames since, and the
            // gate, which tests a frame against the prediction, is weakest
            // while P is large: an undetected error among the settle time's
            // 500 frames (10 s) can then name a class. At 2·10⁻⁴ the chance
            // of one among them is under 10 %. A bit-error rate of 10⁻³ gives
            // 9·10⁻⁵ (the class is reported), 3·10⁻³ gives 6·10⁻⁴ (degraded).
            undetected_max: 2e-4,
            // the line's default window, in seconds at the default period
            line_window_s: LineQualitySettings::default().window_frames
                * shared::protocol::DEFAULT_PERIOD_S,
            screen: ScreenMode::Auto,
            lossless: false,
            chart_span_s: 600,
            realtime: Realtime::default(),
            fault: Vec::new(),
        }
    }
}

impl Table for ClassifierConfig {
    const NAME: &'static str = "classifier";

    fn validate(&self) -> Result<(), String> {
        let p = self.unknown_probability;
        if !(p > 0.0 && p <= 1.0) {
            return Err(format!("unknown_probability = {p}: must be in (0, 1], e.g. 0.999"));
        }
        if let Some(b) = self.unknown_mahalanobis2
            && (b.is_nan() || b <= 0.0)
        {
            return Err(format!(
                "unknown_mahalanobis2 = {b}: must be a positive squared distance (or inf)"
            ));
        }
        if self.stale_after_ms == 0 {
            return Err("stale_after_ms = 0: must be at least 1 ms, e.g. 2000".to_owned());
        }
        let u = self.undetected_max;
        if !(0.0..1.0).contains(&u) {
            return Err(format!(
                "undetected_max = {u}: must be a rate per frame in [0, 1), e.g. 2e-4 (0: never degraded)"
            ));
        }
        let w = self.line_window_s;
        if !(w >= 1.0 && w.is_finite()) {
            return Err(format!("line_window_s = {w}: must be at least 1 s, e.g. 60"));
        }
        if self.hold_estimates == 0 {
            return Err(
                "hold_estimates = 0: must be at least 1 (1: report every estimate's own class)"
                    .to_owned(),
            );
        }
        let c = self.credible_posterior;
        if !(c > 0.0 && c <= 1.0) {
            return Err(format!("credible_posterior = {c}: must be in (0, 1], e.g. 0.95"));
        }
        for f in &self.fault {
            f.check()?;
        }
        self.realtime
            .validate("classifier.realtime")
            .map_err(|e| format!("realtime: {}", e.message))
    }
}

/// Settings that cannot be used: the configuration (a file, a flag) or the
/// model it names.
#[derive(Debug, thiserror::Error)]
pub enum SettingsError {
    /// A table is not valid (`[classifier]`, `[link] period_ms`, `[storage]`).
    #[error(transparent)]
    Config(#[from] ConfigError),
    /// The model cannot be loaded.
    #[error(transparent)]
    Model(#[from] ModelError),
    /// The tables cannot diagnose together (a model on a feature the
    /// estimator's `[motor]` settings do not produce, fault signatures for a
    /// model of classes, a model commissioned against another coil): one
    /// line naming the keys.
    #[error("{0}")]
    Conflict(String),
}

/// Everything one run of the classifier process uses: the `[classifier]`
/// table as resolved, and what follows from it and from the other tables.
#[derive(Debug, Clone)]
pub struct Settings {
    /// `fdi/<instance>/…`.
    pub instance: String,
    /// The `[classifier]` table: every layer of the configuration, then the flags.
    pub config: ClassifierConfig,
    /// The model `config.model` names, loaded.
    pub model: Model,
    /// Bound on the nearest class's r²: `config.unknown_mahalanobis2`, or
    /// the χ² quantile of `config.unknown_probability` (always so when
    /// `--unknown-p` is given).
    pub unknown_bound: f64,
    /// The diagnosis log: `config.log` resolved, else `diagnosis.csv` in
    /// the state directory.
    pub log: PathBuf,
    /// The instance's state directory (warm state, logs).
    pub state_dir: PathBuf,
    /// `[storage]`.
    pub storage: StorageConfig,
    /// Frame period (ms), `[link] period_ms`: one estimate per period.
    pub period_ms: u8,
    /// `config.screen`, already resolved (never [`ScreenMode::Auto`]).
    pub screen: ScreenMode,
}

impl Settings {
    /// How diagnoses are published (`config.lossless`).
    pub fn delivery(&self) -> Delivery {
        if self.config.lossless { Delivery::Lossless } else { Delivery::RealTime }
    }

    /// How the line's rates are followed: `config.line_window_s` in frames
    /// of this instance's period.
    pub fn line(&self) -> LineQualitySettings {
        LineQualitySettings {
            window_frames: self.config.line_window_s * 1000.0 / f64::from(self.period_ms.max(1)),
            ..LineQualitySettings::default()
        }
    }

    /// The dashboard's chart span (s): `config.chart_span_s`, 10 at least.
    pub fn chart_span_s(&self) -> u32 {
        self.config.chart_span_s.max(10)
    }
}

/// Adds the flags of `args` that are `[classifier]` keys to `file` as its
/// last layer (`ConfigFile::set_flag`): `--model`, `--log`, `--screen`,
/// `--hold`, `--unknown-p`, and `--lossless` when given. What [`resolve`]
/// does first; for showing the effective configuration with its origins.
pub fn apply_flags(file: &mut ConfigFile, args: &ClassifierArgs) {
    const T: &str = ClassifierConfig::NAME;
    if let Some(m) = &args.model {
        file.set_flag(T, "model", m.as_str(), "--model");
    }
    if let Some(l) = &args.log {
        file.set_flag(T, "log", l.to_string_lossy().as_ref(), "--log");
    }
    if let Some(name) = args.screen.and_then(|s| clap::ValueEnum::to_possible_value(&s)) {
        file.set_flag(T, "screen", name.get_name(), "--screen");
    }
    if let Some(h) = args.hold {
        file.set_flag(T, "hold_estimates", i64::from(h), "--hold");
    }
    if let Some(p) = args.unknown_p {
        file.set_flag(T, "unknown_probability", p, "--unknown-p");
    }
    if args.common.lossless {
        file.set_flag(T, "lossless", true, "--lossless");
    }
}

/// The classifier's settings for the instance of `args`, from `file` (the
/// instance's configuration, [`runtime::config::load_for`]) and the flags
/// of `args`; `state_dir` is the instance's state directory (where the log
/// goes by default; nothing is written there). Checks every key, loads the
/// model, reads the frame period (`[link] period_ms`) and `[storage]`: all
/// that can be wrong with a classifier's inputs fails here, one line.
pub fn resolve(
    file: &ConfigFile,
    args: &ClassifierArgs,
    state_dir: &Path,
) -> Result<Settings, SettingsError> {
    let mut file = file.clone();
    apply_flags(&mut file, args);
    let config: ClassifierConfig = file.get()?;
    let from_flag =
        |key: &str| matches!(file.origin_of(&[ClassifierConfig::NAME, key]), Origin::Flag(_));
    let base = file.files().last().and_then(Path::parent);
    let from_file = |p: &Path| match base {
        Some(dir) if p.is_relative() => dir.join(p),
        _ => p.to_owned(),
    };
    let model = if from_flag("model") || Model::is_builtin(&config.model) {
        Model::open_with(&config.model, &config.fault)?
    } else {
        Model::load_with(&from_file(Path::new(&config.model)), &config.fault)?
    };
    let motor: estimator::MotorSettings = file.get()?;
    check_against_motor(&config, &model, &motor).map_err(SettingsError::Conflict)?;
    let unknown_bound = match config.unknown_mahalanobis2 {
        Some(b) if !from_flag("unknown_probability") => b,
        _ => model.chi2_bound(config.unknown_probability),
    };
    let log = match &config.log {
        Some(l) if from_flag("log") => l.clone(),
        Some(l) => from_file(l),
        None => state_dir.join("diagnosis.csv"),
    };
    Ok(Settings {
        instance: args.common.instance.clone(),
        model,
        unknown_bound,
        log,
        state_dir: state_dir.to_owned(),
        storage: file.storage()?,
        period_ms: file.period_ms()?,
        screen: config.screen.resolve(),
        config,
    })
}

/// Why `model` (named `config.model`) cannot diagnose what the estimator
/// makes with `motor`, one line naming the keys.
fn check_against_motor(
    config: &ClassifierConfig,
    model: &Model,
    motor: &estimator::MotorSettings,
) -> Result<(), String> {
    let key = format!("[classifier] model = {:?}", config.model);
    if !motor.thermal_model
        && let Some(f) = model.features().iter().find(|f| f.needs_thermal_model())
    {
        let plain: Vec<&str> = [Feature::R, Feature::RNorm, Feature::IMean, Feature::DeltaI]
            .iter()
            .map(|f| f.column())
            .collect();
        return Err(format!(
            "{key} classifies on {}, which the estimator does not produce with [motor] thermal_model = false: set thermal_model = true, or choose a model on {} (e.g. model = \"paper\")",
            f.column(),
            plain.join(" / ")
        ));
    }
    match model.healthy() {
        None if !config.fault.is_empty() => Err(format!(
            "[[classifier.fault]] is given, but {key} has its own [[class]] entries: fault signatures make the classes of a commissioned model ([healthy], fdi commission); remove them or choose a commissioned model"
        )),
        Some(h) => {
            let coil = motor.thermal.coil_r20_ohm;
            if (h.coil_r20_ohm - coil).abs() > 1e-6 * coil.abs() {
                Err(format!(
                    "{key} was commissioned with [healthy] coil_r20_ohm = {}, but [motor] coil_r20_ohm = {coil}: the model is another coil's; commission this motor again, or set [motor] coil_r20_ohm = {}",
                    h.coil_r20_ohm, h.coil_r20_ohm
                ))
            } else {
                Ok(())
            }
        }
        None => Ok(()),
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use runtime::args::Screen;

    fn args(instance: &str) -> ClassifierArgs {
        ClassifierArgs {
            common: runtime::args::Common::for_instance(instance),
            ..ClassifierArgs::default()
        }
    }

    fn file(text: &str) -> ConfigFile {
        ConfigFile::parse(Path::new("/etc/fdi/x.toml"), text).unwrap()
    }

    #[test]
    fn defaults_are_the_trained_model_and_chi2_bound() {
        let sut = resolve(&ConfigFile::empty(), &args("m"), Path::new("/s")).unwrap();
        assert_eq!(sut.instance, "m");
        assert_eq!(sut.model.name(), "default");
        assert_eq!(sut.model.dim(), 2);
        assert!((sut.unknown_bound - 13.816).abs() < 1e-3);
        assert_eq!(sut.config, ClassifierConfig::default());
        assert_eq!(sut.config.credible_posterior, 0.95);
        assert_eq!(sut.config.hold_estimates, 50);
        assert_eq!(sut.delivery(), Delivery::RealTime);
        assert_eq!(sut.log, Path::new("/s/diagnosis.csv"));
        assert_eq!(sut.config.stale_after_ms, 2000);
        assert_eq!(sut.period_ms, shared::protocol::DEFAULT_PERIOD_MS);
        assert_eq!(sut.storage, StorageConfig::default());
        assert_eq!(sut.line(), LineQualitySettings::default());
        assert_eq!(sut.chart_span_s(), 600);
    }

    #[test]
    fn keys_come_from_the_file_and_relative_paths_from_its_directory() {
        let f = file(
            "[classifier]\nhold_estimates = 7\nlog = \"d.csv\"\nscreen = \"off\"\nunknown_mahalanobis2 = 20.0\nchart_span_s = 3\n[classifier.realtime]\ncpu = 0\n",
        );
        let sut = resolve(&f, &args("m"), Path::new("/s")).unwrap();
        assert_eq!(sut.config.hold_estimates, 7);
        assert_eq!(sut.log, Path::new("/etc/fdi/d.csv"));
        assert_eq!(sut.screen, ScreenMode::Off);
        assert_eq!(sut.unknown_bound, 20.0);
        assert_eq!(sut.config.realtime.cpu, Some(0));
        assert_eq!(sut.chart_span_s(), 10);
    }

    #[test]
    fn flags_override_the_file_and_their_paths_are_the_callers() {
        let f = file(
            "[classifier]\nhold_estimates = 7\nlog = \"d.csv\"\nscreen = \"off\"\nunknown_mahalanobis2 = 20.0\n",
        );
        let a = ClassifierArgs {
            hold: Some(3),
            log: Some("here.csv".into()),
            screen: Some(Screen::Plain),
            unknown_p: Some(0.99),
            model: Some("paper".into()),
            common: runtime::args::Common { lossless: true, ..runtime::args::Common::default() },
        };
        let sut = resolve(&f, &a, Path::new("/s")).unwrap();
        assert_eq!(sut.config.hold_estimates, 3);
        assert_eq!(sut.log, Path::new("here.csv"));
        assert_eq!(sut.delivery(), Delivery::Lossless);
        assert_eq!(sut.screen, ScreenMode::Plain);
        assert_eq!(sut.model.name(), "paper");
        // --unknown-p wins over the file's explicit bound
        assert!((sut.unknown_bound - 6.635).abs() < 1e-3, "{}", sut.unknown_bound);
    }

    #[test]
    fn the_period_and_storage_come_from_their_own_tables() {
        let f = file(
            "[link]\nperiod_ms = 10\n[classifier]\nline_window_s = 30.0\n[storage]\nmax_bytes = 100000000\nfile_bytes = 1000000\n",
        );
        let sut = resolve(&f, &args("m"), Path::new("/s")).unwrap();
        assert_eq!(sut.period_ms, 10);
        assert_eq!(sut.line().window_frames, 3000.0);
        assert_eq!(sut.storage.max_bytes, 100_000_000);
        let e = resolve(&file("[storage]\nmax_bytes = 1\n"), &args("m"), Path::new("/s"))
            .unwrap_err()
            .to_string();
        assert!(e.contains("[storage]"), "{e}");
    }

    #[test]
    fn an_unknown_key_names_the_file_and_the_table() {
        let e = resolve(&file("[classifier]\nhold = 3\n"), &args("m"), Path::new("/s"))
            .unwrap_err()
            .to_string();
        assert!(e.starts_with("config file /etc/fdi/x.toml: [classifier]"), "{e}");
        assert!(e.contains("`hold`"), "{e}");
    }

    #[test]
    fn out_of_range_values_name_the_key_and_the_layer() {
        let e = resolve(&file("[classifier]\nhold_estimates = 0\n"), &args("m"), Path::new("/s"))
            .unwrap_err()
            .to_string();
        assert!(e.contains("/etc/fdi/x.toml: [classifier] hold_estimates = 0"), "{e}");
        let a = ClassifierArgs { unknown_p: Some(1.5), ..args("m") };
        let e = resolve(&ConfigFile::empty(), &a, Path::new("/s")).unwrap_err().to_string();
        assert!(e.starts_with("flag --unknown-p: [classifier] unknown_probability = 1.5"), "{e}");
        for bad in [
            "credible_posterior = 0.0",
            "stale_after_ms = 0",
            "undetected_max = 1.0",
            "line_window_s = 0.5",
            "unknown_mahalanobis2 = -1.0",
        ] {
            let e = resolve(&file(&format!("[classifier]\n{bad}\n")), &args("m"), Path::new("/s"))
                .unwrap_err()
                .to_string();
            assert!(e.contains(bad.split(" = ").next().unwrap()), "{bad}: {e}");
        }
        let e = resolve(
            &file("[classifier.realtime]\nfifo_priority = 1000\n"),
            &args("m"),
            Path::new("/s"),
        )
        .unwrap_err()
        .to_string();
        assert!(e.contains("[classifier] realtime: fifo_priority = 1000"), "{e}");
    }

    #[test]
    fn a_model_file_that_is_missing_is_named() {
        let e = resolve(
            &file("[classifier]\nmodel = \"models/m.toml\"\n"),
            &args("m"),
            Path::new("/s"),
        )
        .unwrap_err()
        .to_string();
        assert!(e.starts_with("model file /etc/fdi/models/m.toml: cannot read it"), "{e}");
    }

    #[test]
    fn the_flags_are_the_last_layer_with_their_names() {
        let mut sut = file("[classifier]\nhold_estimates = 7\n");
        let a = ClassifierArgs { hold: Some(3), screen: Some(Screen::Off), ..args("m") };
        apply_flags(&mut sut, &a);
        assert_eq!(sut.origin_of(&["classifier", "hold_estimates"]), Origin::Flag("--hold"));
        assert_eq!(sut.origin_of(&["classifier", "screen"]), Origin::Flag("--screen"));
        assert_eq!(sut.origin_of(&["classifier", "lossless"]), Origin::Default);
        let t: ClassifierConfig = sut.get().unwrap();
        assert_eq!((t.hold_estimates, t.screen), (3, ScreenMode::Off));
    }

    fn commissioned_file(dir: &Path, coil_r20_ohm: f64) -> PathBuf {
        let h = crate::model::HealthyModel {
            features: vec![Feature::DeltaR, Feature::DeltaI],
            mean: vec![0.0, 0.0],
            covariance: vec![vec![4e-4, 0.0], vec![0.0, 1e-4]],
            samples: 1000,
            coil_r20_ohm,
            i_healthy_a: 2.0,
            rpm_min: 900.0,
            rpm_max: 1500.0,
            description: None,
        };
        let path = dir.join("m1.model.toml");
        std::fs::write(&path, h.to_toml()).unwrap();
        path
    }

    fn refusal(text: &str) -> String {
        let e = resolve(&file(text), &args("m"), Path::new("/s")).unwrap_err();
        assert!(matches!(e, SettingsError::Conflict(_)), "{e:?}");
        let e = e.to_string();
        assert!(!e.contains('\n'), "one line: {e}");
        e
    }

    #[test]
    fn a_model_on_a_feature_the_estimator_does_not_produce_is_refused() {
        let e = refusal("[motor]\nthermal_model = false\n");
        assert!(
            e.starts_with("[classifier] model = \"default\" classifies on r20_norm_ohm, which the estimator does not produce with [motor] thermal_model = false: set thermal_model = true"),
            "{e}"
        );
        assert!(e.contains("model = \"paper\""), "{e}");
        // the paper's model is on R̂ normalised: fine without the thermal model
        let f = file("[motor]\nthermal_model = false\n[classifier]\nmodel = \"paper\"\n");
        assert_eq!(resolve(&f, &args("m"), Path::new("/s")).unwrap().model.name(), "paper");
    }

    #[test]
    fn fault_signatures_for_a_model_of_classes_are_refused() {
        let e = refusal("[[classifier.fault]]\nname = \"bad joint\"\ndelta_r_ohm = 0.3\n");
        assert!(
            e.starts_with("[[classifier.fault]] is given, but [classifier] model = \"default\" has its own [[class]] entries"),
            "{e}"
        );
        let e = resolve(
            &file("[[classifier.fault]]\nname = \"nothing\"\n"),
            &args("m"),
            Path::new("/s"),
        )
        .unwrap_err()
        .to_string();
        assert!(e.contains("[classifier] fault \"nothing\": give delta_r_ohm"), "{e}");
        let e = resolve(
            &file("[[classifier.fault]]\nname = \"x\"\ndelta_r = 1.0\n"),
            &args("m"),
            Path::new("/s"),
        )
        .unwrap_err()
        .to_string();
        assert!(e.contains("delta_r") && !e.contains('\n'), "{e}");
    }

    #[test]
    fn a_commissioned_model_takes_the_fault_list_and_must_fit_the_coil() {
        let dir = tempfile::tempdir().unwrap();
        let model = commissioned_file(dir.path(), 1.2);
        let m = model.display();
        let e = refusal(&format!("[classifier]\nmodel = \"{m}\"\n"));
        assert!(
            e.contains(&format!("[classifier] model = \"{m}\" was commissioned with [healthy] coil_r20_ohm = 1.2, but [motor] coil_r20_ohm = 2.0793")),
            "{e}"
        );
        let f = file(&format!(
            "[motor]\ncoil_r20_ohm = 1.2\n[classifier]\nmodel = \"{m}\"\n[[classifier.fault]]\nname = \"bad joint\"\ndelta_r_ohm = 0.3\n[[classifier.fault]]\nname = \"jam\"\ndelta_i_a = 0.5\n"
        ));
        let sut = resolve(&f, &args("m"), Path::new("/s")).unwrap();
        let names: Vec<&str> =
            (0..sut.model.n_classes()).map(|i| sut.model.class_name(i)).collect();
        assert_eq!(names, ["fault free", "bad joint", "jam"]);
        assert_eq!(sut.model.class(2).mean, [0.0, 0.5]);
        assert_eq!(sut.config.fault.len(), 2);
        // without a list: the paper's classes, scaled
        let f = file(&format!("[motor]\ncoil_r20_ohm = 1.2\n[classifier]\nmodel = \"{m}\"\n"));
        assert_eq!(resolve(&f, &args("m"), Path::new("/s")).unwrap().model.n_classes(), 5);
        // ΔR̂ needs the thermal model too
        let e = refusal(&format!(
            "[motor]\ncoil_r20_ohm = 1.2\nthermal_model = false\n[classifier]\nmodel = \"{m}\"\n"
        ));
        assert!(e.contains("classifies on delta_r_ohm"), "{e}");
    }

    #[test]
    fn no_doc_of_the_table_states_a_default() {
        let doc = runtime::config::schema::TableDoc::of::<ClassifierConfig>();
        for (key, k) in doc.flat() {
            assert!(!k.doc.is_empty(), "{key} has no doc");
            assert!(!k.doc.contains("By default"), "{key}: {}", k.doc);
            assert!(k.default.is_some() || k.example.is_some(), "{key}: no default, no example");
        }
    }
}
