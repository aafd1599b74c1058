//! The `[classifier]` table of the config file, the command-line overrides,
//! and the [`Settings`] a run uses.
//!
//! ```toml
//! [classifier]
//! model = "default"            # "default" (trained on board-sim), "paper" (Table 4 on R) or a model file, relative to the config file
//! credible_posterior = 0.999   # a class is named only when its posterior reaches this
//! settle_ms = 10000            # this long after a change, "no class credible" means unknown
//! unknown_probability = 0.999  # χ² quantile p for the unknown bound
//! # unknown_mahalanobis2 = 12.0  # or an explicit bound on r²
//! hold_estimates = 50          # consecutive estimates before a class is reported
//! log = "diagnosis.csv"        # diagnosis log, relative to the config file; <state dir>/diagnosis.csv by default
//! stale_after_ms = 2000        # no updated estimate for this long: state "stale"
//! undetected_max = 2e-4        # more frames per frame estimated to pass the checksum altered: state "degraded"; 0: never
//! line_window_s = 60           # time constant of the line's error rates (s)
//! screen = "auto"              # auto | tui | plain | off
//! lossless = false             # publish diagnoses with back-pressure (fast test runs)
//! chart_span_s = 600           # dashboard chart span \[s\]
//!
//! [classifier.realtime]        # runtime::Realtime
//! cpu = 1
//! ```

use std::path::{Path, PathBuf};

use runtime::{Realtime, StorageConfig};
use serde::{Deserialize, Serialize};
use shared::Delivery;

use crate::error::ModelError;
use crate::hysteresis::DEFAULT_HOLD;
use crate::model::Model;

/// Where the classifier shows what it does.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Default, Serialize, Deserialize)]
#[serde(rename_all = "lowercase")]
pub enum ScreenMode {
    /// The dashboard if stdout is a terminal, else plain lines. The default.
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

/// The `[classifier]` table. Every key is optional.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(default, deny_unknown_fields)]
pub struct ClassifierConfig {
    /// `default` (the built-in model trained on board-sim's paper motor),
    /// `paper` (the built-in Table 4 model) or a model file. By default, `default`.
    pub model: String,
    /// Posterior a class must reach to be named. By default, 0.999.
    pub credible_posterior: f64,
    /// Time after a detected change (ms) past which an estimate that names
    /// no class credibly is `unknown` rather than `changing`. By default, 10 000.
    pub settle_ms: u64,
    /// p of the χ² quantile that bounds the squared Mahalanobis distance to
    /// the nearest class; past it the estimate is "unknown". In (0, 1]; 1
    /// never says unknown. By default, 0.999 (10.828 for d = 1, 13.816 for d = 2).
    pub unknown_probability: f64,
    /// An explicit bound on r² instead of the χ² quantile. By default, none.
    pub unknown_mahalanobis2: Option<f64>,
    /// Consecutive estimates a new class (or unknown) must hold before it is
    /// reported. By default, 50 (1 s at 20 ms).
    pub hold_estimates: u32,
    /// The diagnosis log file. By default, `diagnosis.csv` in the
    /// instance's state directory.
    pub log: Option<PathBuf>,
    /// No updated estimate for this long (ms) makes the diagnosis `stale`.
    /// By default, 2000.
    pub stale_after_ms: u64,
    /// Estimated frames per frame that pass every check altered, above
    /// which the diagnosis is `degraded`; 0 never degrades. By default, 2·10⁻⁴.
    pub undetected_max: f64,
    /// Time constant over which the line's error rates are taken (s). By
    /// default, 60.
    pub line_window_s: f64,
    /// Screen mode. By default, auto.
    pub screen: ScreenMode,
    /// Publish diagnoses losslessly (back-pressure), for fast runs. By default, false.
    pub lossless: bool,
    /// Span of the dashboard's R̂ and K̂_E charts \[s\]. By default, 600.
    pub chart_span_s: u32,
    /// Core pinning, SCHED_FIFO, mlockall. By default, none.
    pub realtime: Realtime,
}

impl Default for ClassifierConfig {
    fn default() -> Self {
        Self {
            model: "default".to_owned(),
            credible_posterior: crate::diagnoser::DEFAULT_CREDIBLE_POSTERIOR,
            settle_ms: crate::diagnoser::DEFAULT_SETTLE_MS,
            unknown_probability: 0.999,
            unknown_mahalanobis2: None,
            hold_estimates: DEFAULT_HOLD,
            log: None,
            stale_after_ms: crate::diagnoser::DEFAULT_STALE_AFTER_MS,
            undetected_max: crate::diagnoser::DEFAULT_UNDETECTED_MAX,
            // the line's default window, in seconds at the default period
            line_window_s: shared::line::LineQualitySettings::default().window_frames
                * shared::protocol::DEFAULT_PERIOD_S,
            screen: ScreenMode::Auto,
            lossless: false,
            chart_span_s: 600,
            realtime: Realtime::default(),
        }
    }
}

/// Command-line values that override the config file (`None`: keep it).
#[derive(Debug, Clone, Default, PartialEq)]
pub struct Overrides {
    /// `--model`.
    pub model: Option<String>,
    /// `--log`.
    pub log: Option<PathBuf>,
    /// `--lossless` (only turns it on).
    pub lossless: bool,
    /// `--screen`.
    pub screen: Option<ScreenMode>,
    /// `--hold`.
    pub hold: Option<u32>,
    /// `--unknown-p`.
    pub unknown_probability: Option<f64>,
}

/// A setting that cannot be used.
#[derive(Debug, thiserror::Error)]
pub enum SettingsError {
    /// The model cannot be loaded.
    #[error(transparent)]
    Model(#[from] ModelError),
    /// A value out of range.
    #[error("{key} = {value}: {message}")]
    Value {
        /// The config key / flag.
        key: &'static str,
        /// The value given.
        value: String,
        /// What is allowed.
        message: &'static str,
    },
}

/// Everything one run of the classifier process uses.
#[derive(Debug, Clone)]
pub struct Settings {
    /// `fdi/<instance>/…`.
    pub instance: String,
    /// The model.
    pub model: Model,
    /// Bound on the nearest class's r².
    pub unknown_bound: f64,
    /// Hysteresis hold in estimates.
    pub hold: u32,
    /// Posterior a class must reach.
    pub credible_posterior: f64,
    /// Settle time after a change (ms).
    pub settle_ms: u64,
    /// Diagnosis log.
    pub log: PathBuf,
    /// The instance's state directory (warm state, logs).
    pub state_dir: PathBuf,
    /// `[storage]`.
    pub storage: StorageConfig,
    /// Stale time (ms).
    pub stale_after_ms: u64,
    /// Bound on estimated undetected frames per frame (0: never degraded).
    pub undetected_max: f64,
    /// How the line's rates are followed.
    pub line: shared::line::LineQualitySettings,
    /// Frame period (ms) (`[link] period_ms`): one estimate per period.
    pub period_ms: u64,
    /// How diagnoses are published.
    pub delivery: Delivery,
    /// Screen, already resolved (never [`ScreenMode::Auto`]).
    pub screen: ScreenMode,
    /// Chart span \[s\].
    pub chart_span_s: u32,
    /// Real-time wishes.
    pub realtime: Realtime,
}

impl Settings {
    /// Merges `config` and `overrides` and loads the model. Relative paths in
    /// the config file are taken relative to `config_dir`; those on the
    /// command line relative to the working directory.
    pub fn resolve(
        instance: &str,
        config: &ClassifierConfig,
        config_dir: Option<&Path>,
        overrides: &Overrides,
        state_dir: &Path,
    ) -> Result<Self, SettingsError> {
        let rel = |p: &Path| match config_dir {
            Some(dir) if p.is_relative() => dir.join(p),
            _ => p.to_owned(),
        };
        let model = match &overrides.model {
            Some(m) => Model::open(m)?,
            None if Model::is_builtin(&config.model) => Model::open(&config.model)?,
            None => Model::load(&rel(Path::new(&config.model)))?,
        };
        let p = overrides.unknown_probability.unwrap_or(config.unknown_probability);
        if !(p > 0.0 && p <= 1.0) {
            return Err(SettingsError::Value {
                key: "unknown_probability",
                value: p.to_string(),
                message: "must be in (0, 1], e.g. 0.999",
            });
        }
        let unknown_bound = match (overrides.unknown_probability, config.unknown_mahalanobis2) {
            (None, Some(b)) => {
                if b.is_nan() || b <= 0.0 {
                    return Err(SettingsError::Value {
                        key: "unknown_mahalanobis2",
                        value: b.to_string(),
                        message: "must be a positive squared distance (or inf)",
                    });
                }
                b
            }
            _ => model.chi2_bound(p),
        };
        if config.stale_after_ms == 0 {
            return Err(SettingsError::Value {
                key: "stale_after_ms",
                value: "0".to_owned(),
                message: "must be at least 1 ms, e.g. 2000",
            });
        }
        if !(config.undetected_max >= 0.0 && config.undetected_max < 1.0) {
            return Err(SettingsError::Value {
                key: "undetected_max",
                value: config.undetected_max.to_string(),
                message: "must be a rate per frame in [0, 1), e.g. 2e-4 (0: never degraded)",
            });
        }
        if !(config.line_window_s >= 1.0 && config.line_window_s.is_finite()) {
            return Err(SettingsError::Value {
                key: "line_window_s",
                value: config.line_window_s.to_string(),
                message: "must be at least 1 s, e.g. 60",
            });
        }
        let hold = overrides.hold.unwrap_or(config.hold_estimates);
        if hold == 0 {
            return Err(SettingsError::Value {
                key: "hold_estimates",
                value: "0".to_owned(),
                message: "must be at least 1 (1: report every estimate's own class)",
            });
        }
        let credible = config.credible_posterior;
        if !(credible > 0.0 && credible <= 1.0) {
            return Err(SettingsError::Value {
                key: "credible_posterior",
                value: credible.to_string(),
                message: "must be in (0, 1], e.g. 0.999",
            });
        }
        Ok(Self {
            instance: instance.to_owned(),
            model,
            unknown_bound,
            hold,
            credible_posterior: credible,
            settle_ms: config.settle_ms,
            log: overrides
                .log
                .clone()
                .or_else(|| config.log.as_deref().map(rel))
                .unwrap_or_else(|| state_dir.join("diagnosis.csv")),
            state_dir: state_dir.to_owned(),
            storage: StorageConfig::default(),
            stale_after_ms: config.stale_after_ms,
            undetected_max: config.undetected_max,
            line: shared::line::LineQualitySettings {
                window_frames: config.line_window_s * 1000.0
                    / f64::from(shared::protocol::DEFAULT_PERIOD_MS),
                ..Default::default()
            },
            period_ms: u64::from(shared::protocol::DEFAULT_PERIOD_MS),
            delivery: if overrides.lossless || config.lossless {
                Delivery::Lossless
            } else {
                Delivery::RealTime
            },
            screen: overrides.screen.unwrap_or(config.screen).resolve(),
            chart_span_s: config.chart_span_s.max(10),
            realtime: config.realtime,
        })
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn defaults_are_the_trained_model_and_chi2_bound() {
        let sut = Settings::resolve(
            "m",
            &ClassifierConfig::default(),
            None,
            &Overrides::default(),
            Path::new("/s"),
        )
        .unwrap();
        assert_eq!(sut.model.name(), "default");
        assert_eq!(sut.model.dim(), 2);
        assert!((sut.unknown_bound - 13.816).abs() < 1e-3);
        assert_eq!(sut.credible_posterior, 0.95);
        assert_eq!(sut.hold, 50);
        assert_eq!(sut.delivery, Delivery::RealTime);
        assert_eq!(sut.log, Path::new("/s/diagnosis.csv"));
        assert_eq!(sut.stale_after_ms, 2000);
    }

    #[test]
    fn flags_override_config_and_paths_are_relative_to_it() {
        let cfg = runtime::ConfigFile::parse(
            Path::new("/etc/fdi/x.toml"),
            "[classifier]\nhold_estimates = 7\nlog = \"d.csv\"\nscreen = \"off\"\nunknown_mahalanobis2 = 20.0\n[classifier.realtime]\ncpu = 0\n",
        )
        .unwrap();
        let table: ClassifierConfig = cfg.table("classifier").unwrap();
        let sut = Settings::resolve(
            "m",
            &table,
            Some(Path::new("/etc/fdi")),
            &Overrides::default(),
            Path::new("/s"),
        )
        .unwrap();
        assert_eq!(sut.hold, 7);
        assert_eq!(sut.log, Path::new("/etc/fdi/d.csv"));
        assert_eq!(sut.screen, ScreenMode::Off);
        assert_eq!(sut.unknown_bound, 20.0);
        assert_eq!(sut.realtime.cpu, Some(0));
        let o = Overrides {
            hold: Some(3),
            log: Some("here.csv".into()),
            lossless: true,
            screen: Some(ScreenMode::Plain),
            unknown_probability: Some(0.99),
            ..Overrides::default()
        };
        let sut = Settings::resolve("m", &table, Some(Path::new("/etc/fdi")), &o, Path::new("/s"))
            .unwrap();
        assert_eq!(sut.hold, 3);
        assert_eq!(sut.log, Path::new("here.csv"));
        assert_eq!(sut.delivery, Delivery::Lossless);
        assert_eq!(sut.screen, ScreenMode::Plain);
        assert!((sut.unknown_bound - 9.210).abs() < 1e-3);
    }

    #[test]
    fn unknown_key_is_an_error() {
        let cfg =
            runtime::ConfigFile::parse(Path::new("x.toml"), "[classifier]\nhold = 3\n").unwrap();
        let e = cfg.table::<ClassifierConfig>("classifier").unwrap_err().to_string();
        assert!(e.contains("hold"), "{e}");
    }

    #[test]
    fn out_of_range_values_are_errors() {
        let cfg = ClassifierConfig { hold_estimates: 0, ..ClassifierConfig::default() };
        assert!(
            Settings::resolve("m", &cfg, None, &Overrides::default(), Path::new("/s")).is_err()
        );
        let o = Overrides { unknown_probability: Some(1.5), ..Overrides::default() };
        let e = Settings::resolve("m", &ClassifierConfig::default(), None, &o, Path::new("/s"))
            .unwrap_err();
        assert!(e.to_string().starts_with("unknown_probability = 1.5"), "{e}");
    }
}
