//! The estimator's tables of the one configuration (`runtime::ConfigFile`),
//! and [`resolve`], the one way from a configuration and a command line to
//! the [`RunOptions`] of a run.
//!
//! Each table deserialises straight into the settings structs the model
//! uses, so each default is written once, in the struct that uses it:
//!
//! | table | struct | made of |
//! |---|---|---|
//! | `[motor]` | [`MotorSettings`] | [`ThermalSettings`](crate::ThermalSettings) flattened |
//! | `[estimator]` | [`EstimatorConfig`] | [`RlsSettings`] and [`ModelSettings`] (itself [`DetectorSettings`](crate::DetectorSettings) and [`GateSettings`](crate::GateSettings)) flattened, the process's keys, `[estimator.realtime]` |
//!
//! The frame period is `[link] period_ms` ([`ConfigFile::period_ms`]);
//! `[estimator] period_ms`, which once repeated it, is accepted only when
//! it says the same. `[scaling]` is read for the checkpoint's identity (a
//! checkpoint made under other scaling is not resumed).

use std::path::{Path, PathBuf};
use std::time::Duration;

use runtime::args::EstimatorArgs;
use runtime::config::{Origin, Table};
use runtime::{ConfigError, ConfigFile, Realtime};
use schemars::JsonSchema;
use serde::{Deserialize, Serialize};
use shared::{Delivery, Scaling};

use crate::checkpoint::{Identity, model_id};
use crate::model::{ModelSettings, MotorSettings, Settings};
use crate::rls::RlsSettings;

/// The checkpoint's file name in the state directory when
/// `[estimator] checkpoint` does not name one.
pub const CHECKPOINT_FILE: &str = "estimator.ckpt";

/// Recursive least squares of θ = [ΔR, K_E] (θ = [R, K_E] without the
/// thermal model), change detection and the mean current. Read by the
/// estimator.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize, JsonSchema)]
#[serde(default)]
pub struct EstimatorConfig {
    /// The recursion.
    #[serde(flatten)]
    pub rls: RlsSettings<2>,
    /// How the model takes frames: duty floor, change detection, the load
    /// channel, the gate.
    #[serde(flatten)]
    pub model: ModelSettings,
    /// ms, the frame period, once a copy of `[link] period_ms`: accepted only
    /// equal to it; leave it out.
    #[schemars(example = 20)]
    pub period_ms: Option<u64>,
    /// ms, how late after its period a frame may come before the period
    /// counts as a deadline miss.
    pub deadline_tolerance_ms: u64,
    /// checkpoint file, relative to the instance's state directory
    /// (not set: estimator.ckpt there).
    #[schemars(example = "/var/lib/fdi/motor0/estimator.ckpt")]
    pub checkpoint: Option<PathBuf>,
    /// ms, how often a changed estimate is checkpointed.
    pub checkpoint_interval_ms: u64,
    /// Real time of the estimator's frame thread (see `[link.realtime]`).
    pub realtime: Realtime,
}

impl Default for EstimatorConfig {
    fn default() -> Self {
        Self {
            rls: RlsSettings::default(),
            model: ModelSettings::default(),
            period_ms: None,
            // half a period at 20 ms: the board's jitter is far below it
            deadline_tolerance_ms: 10,
            checkpoint: None,
            // the state moves little in 5 s at λ = 0.9999, and the disk is not worn
            checkpoint_interval_ms: 5000,
            realtime: Realtime::default(),
        }
    }
}

impl Table for EstimatorConfig {
    const NAME: &'static str = "estimator";

    fn validate(&self) -> Result<(), String> {
        self.rls.validate().map_err(|e| e.to_string())?;
        self.model.check()?;
        if self.checkpoint_interval_ms == 0 {
            return Err("checkpoint_interval_ms = 0: give at least 1 ms, e.g. 5000".into());
        }
        self.realtime.validate("estimator.realtime").map_err(|e| format!("realtime.{}", e.message))
    }
}

impl Table for MotorSettings {
    const NAME: &'static str = "motor";

    fn validate(&self) -> Result<(), String> {
        self.check()
    }
}

/// Everything the estimator process runs with: [`resolve`] makes it from the
/// configuration and the command line, checked.
#[derive(Debug, Clone, PartialEq)]
pub struct RunOptions {
    /// Instance name: services `fdi/<instance>/…`.
    pub instance: String,
    /// Publisher back-pressure (`--lossless`: [`Delivery::Lossless`]).
    pub delivery: Delivery,
    /// What the estimator is made from (its period is `[link] period_ms`).
    pub settings: Settings,
    /// `[scaling]`: only to tell whether a checkpoint fits.
    pub scaling: Scaling,
    /// A frame later than its period by more than this is a deadline miss
    /// (`[estimator] deadline_tolerance_ms`).
    pub deadline_tolerance: Duration,
    /// Checkpoint file, if any (`--checkpoint`, else `[estimator]
    /// checkpoint` in the state directory, else [`CHECKPOINT_FILE`] there).
    pub checkpoint: Option<PathBuf>,
    /// How often a changed state is checkpointed (`--checkpoint-interval-ms`,
    /// else `[estimator] checkpoint_interval_ms`).
    pub checkpoint_interval: Duration,
    /// `[estimator.realtime]`.
    pub realtime: Realtime,
}

impl RunOptions {
    /// What this run's checkpoints are valid for.
    pub fn identity(&self) -> Identity {
        let mut id = Identity::new(&self.instance, self.settings.motor.v_supply, &self.scaling);
        id.model = model_id(self.settings.motor.thermal_model).to_owned();
        id
    }

    /// A wait longer than this without a frame is a deadline miss: the
    /// period and its tolerance.
    pub fn deadline(&self) -> Duration {
        self.settings.period + self.deadline_tolerance
    }
}

/// The error of a value `origin` set.
fn at(origin: Origin, message: String) -> ConfigError {
    match origin.path() {
        Some(path) => ConfigError::Invalid { path: path.to_owned(), message },
        None => ConfigError::Other { subject: origin.to_string(), message },
    }
}

/// The command line's flags that are keys, as the configuration's last layer.
fn set_flags(file: &mut ConfigFile, args: &EstimatorArgs) -> Result<(), ConfigError> {
    if let Some(path) = &args.checkpoint {
        // The caller's path, relative to the working directory: made
        // absolute, it wins over the state directory it is joined to.
        let flag = || Origin::Flag("--checkpoint");
        let path = std::path::absolute(path)
            .map_err(|e| at(flag(), format!("{}: {e}", path.display())))?;
        let text =
            path.to_str().ok_or_else(|| at(flag(), format!("{} is not UTF-8", path.display())))?;
        file.set_flag("estimator", "checkpoint", text, "--checkpoint");
    }
    if let Some(ms) = args.checkpoint_interval_ms {
        let ms = i64::try_from(ms).unwrap_or(i64::MAX);
        file.set_flag("estimator", "checkpoint_interval_ms", ms, "--checkpoint-interval-ms");
    }
    Ok(())
}

/// The frame period: `[link] period_ms`, with `[estimator] period_ms`
/// accepted only when it says the same.
fn period(file: &ConfigFile, table: &EstimatorConfig) -> Result<Duration, ConfigError> {
    let link = file.period_ms()?;
    match table.period_ms {
        Some(ms) if ms != u64::from(link) => Err(at(
            file.origin_of(&["estimator", "period_ms"]),
            format!(
                "[estimator] period_ms = {ms} differs from [link] period_ms = {link}; remove [estimator] period_ms (the period is [link] period_ms)"
            ),
        )),
        _ => Ok(Duration::from_millis(u64::from(link))),
    }
}

/// The estimator's settings of an instance, as its process would run with
/// them: `[estimator]`, `[motor]`, `[scaling]` and `[link] period_ms` of
/// `file`, with the flags of `args` over them, and the checkpoint in
/// `state_dir` (the instance's state directory, `runtime::state::resolve`;
/// only joined to here, never touched). Every value is checked: the
/// estimator's `main`, `fdi check` and the launcher call this before
/// anything starts, and an error names the file or flag and the key.
pub fn resolve(
    file: &ConfigFile,
    args: &EstimatorArgs,
    state_dir: &Path,
) -> Result<RunOptions, ConfigError> {
    let mut file = file.clone();
    set_flags(&mut file, args)?;
    let table: EstimatorConfig = file.get()?;
    let settings = Settings {
        rls: table.rls,
        model: table.model,
        motor: file.get()?,
        period: period(&file, &table)?,
    };
    let checkpoint =
        state_dir.join(table.checkpoint.as_deref().unwrap_or(CHECKPOINT_FILE.as_ref()));
    Ok(RunOptions {
        instance: args.common.instance.clone(),
        delivery: if args.common.lossless { Delivery::Lossless } else { Delivery::RealTime },
        settings,
        scaling: file.get()?,
        deadline_tolerance: Duration::from_millis(table.deadline_tolerance_ms),
        checkpoint: Some(checkpoint),
        checkpoint_interval: Duration::from_millis(table.checkpoint_interval_ms),
        realtime: table.realtime,
    })
}

#[cfg(test)]
mod tests {
    use super::*;
    use runtime::args::Common;
    use runtime::config::schema::TableDoc;

    fn file(text: &str) -> ConfigFile {
        ConfigFile::parse(Path::new("x.toml"), text).unwrap()
    }

    fn args() -> EstimatorArgs {
        EstimatorArgs { common: Common::for_instance("pump1"), ..EstimatorArgs::default() }
    }

    fn sut(text: &str) -> Result<RunOptions, String> {
        resolve(&file(text), &args(), Path::new("/state/pump1")).map_err(|e| e.to_string())
    }

    #[test]
    fn an_empty_file_gives_the_defaults_of_the_structs() {
        let o = sut("").unwrap();
        assert_eq!(o.settings, Settings::default());
        assert_eq!(o.scaling, Scaling::default());
        assert_eq!(o.deadline(), Duration::from_millis(30));
        assert_eq!(o.checkpoint_interval, Duration::from_millis(5000));
        assert_eq!(o.checkpoint.as_deref(), Some(Path::new("/state/pump1/estimator.ckpt")));
        assert_eq!((o.instance.as_str(), o.delivery), ("pump1", Delivery::RealTime));
        assert_eq!(o.realtime, Realtime::default());
    }

    /// Every key of `[motor]` and `[estimator]` as the shipped file and
    /// README name them, each off its default.
    const EVERY_KEY: &str = r#"
[motor]
v_supply = 12.0
thermal_model = false
coil_r20_ohm = 2.5
thermal_resistance_k_per_w = 7.0
thermal_tau_s = 151.0
ambient_c = 30.0
ke_nominal_v_per_rpm = 0.03
healthy_current_a = 0.4
healthy_current_a_per_krpm = 0.2
healthy_current_a_s_per_krpm = 1.5

[estimator]
forgetting_factor = 0.999
p0_diag = [10.0, 0.02]
theta0 = [1.0, 0.01]
min_excitation = 1e-5
excitation_window = 400.0
min_information = 1e-8
max_trace = 500.0
pwm_min = 0.1
period_ms = 20
deadline_tolerance_ms = 5
checkpoint = "e.ckpt"
checkpoint_interval_ms = 1000
change_threshold = 18.0
change_drift = 0.5
change_baseline_frames = 200.0
change_holdoff_frames = 40
load_change_threshold = 16.0
load_memory_frames = 600.0
gate_innovation = 7.0
gate_rpm_step = 41
gate_pwm_step = 0.3
gate_ib_step = 1.6
gate_run_frames = 4

[estimator.realtime]
cpu = 1
"#;

    #[test]
    fn every_key_of_today_lands_in_the_field_that_uses_it() {
        let o = sut(EVERY_KEY).unwrap();
        let (r, m, motor) = (o.settings.rls, o.settings.model, o.settings.motor);
        assert_eq!(
            (r.forgetting_factor, r.p0_diag.into(), r.theta0.into()),
            (0.999, [10.0, 0.02], [1.0, 0.01])
        );
        assert_eq!((r.min_excitation, r.excitation_window, r.min_information), (1e-5, 400.0, 1e-8));
        assert_eq!(r.max_trace, Some(500.0));
        assert_eq!((m.pwm_min, m.load_change_threshold, m.load_memory_frames), (0.1, 16.0, 600.0));
        let c = m.change;
        assert_eq!(
            (c.threshold, c.drift, c.baseline_frames, c.holdoff_frames),
            (18.0, 0.5, 200.0, 40)
        );
        // not keys: their defaults
        let d = crate::DetectorSettings::default();
        assert_eq!((c.spread_frames, c.warmup_frames), (d.spread_frames, d.warmup_frames));
        let g = m.gate;
        assert_eq!(
            (g.innovation, g.rpm_step, g.pwm_step, g.ib_step, g.run_frames),
            (7.0, 41.0, 0.3, 1.6, 4)
        );
        assert_eq!(
            (motor.v_supply, motor.thermal_model, motor.ke_nominal_v_per_rpm),
            (12.0, false, 0.03)
        );
        let t = motor.thermal;
        assert_eq!(
            (t.coil_r20_ohm, t.resistance_k_per_w, t.tau_s, t.ambient_c),
            (2.5, 7.0, 151.0, 30.0)
        );
        let h = motor.healthy;
        assert_eq!((h.i0_a, h.per_krpm, h.s_per_krpm), (0.4, 0.2, 1.5));
        assert_eq!(o.deadline(), Duration::from_millis(25));
        assert_eq!(o.checkpoint.as_deref(), Some(Path::new("/state/pump1/e.ckpt")));
        assert_eq!(o.checkpoint_interval, Duration::from_millis(1000));
        assert_eq!(o.realtime.cpu, Some(1));
    }

    #[test]
    fn the_tables_have_exactly_the_keys_of_today() {
        let keys = |doc: TableDoc| -> Vec<String> {
            doc.flat().into_iter().map(|(k, _)| k).collect::<Vec<_>>()
        };
        let motor = keys(TableDoc::of::<MotorSettings>());
        assert_eq!(
            motor,
            [
                "v_supply",
                "thermal_model",
                "coil_r20_ohm",
                "thermal_resistance_k_per_w",
                "thermal_tau_s",
                "ambient_c",
                "ke_nominal_v_per_rpm",
                "healthy_current_a",
                "healthy_current_a_per_krpm",
                "healthy_current_a_s_per_krpm"
            ]
        );
        let mut estimator = keys(TableDoc::of::<EstimatorConfig>());
        let mut want: Vec<String> = file(EVERY_KEY)
            .table::<toml::Table>("estimator")
            .unwrap()
            .iter()
            .flat_map(|(k, v)| match v.as_table() {
                Some(sub) => sub.keys().map(|s| format!("{k}.{s}")).collect(),
                None => vec![k.clone()],
            })
            .collect();
        want.extend(["realtime.fifo_priority".to_owned(), "realtime.mlockall".to_owned()]);
        estimator.sort();
        want.sort();
        assert_eq!(estimator, want);
        for doc in [TableDoc::of::<MotorSettings>(), TableDoc::of::<EstimatorConfig>()] {
            for (k, d) in doc.flat() {
                assert!(!d.doc.is_empty(), "[{}] {k} has no doc", doc.name);
                assert!(!d.doc.contains("By default"), "[{}] {k} states its default", doc.name);
                assert!(d.default.is_some() || d.example.is_some(), "[{}] {k}", doc.name);
            }
        }
    }

    #[test]
    fn an_unknown_key_is_an_error_naming_it_and_the_file() {
        let e = sut("[estimator]\nlambda = 0.9\n").unwrap_err();
        assert!(e.starts_with("config file x.toml: [estimator]: unknown field `lambda`"), "{e}");
        let e = sut("[motor]\nthermal_tau = 9.0\n").unwrap_err();
        assert!(e.contains("[motor]: unknown field `thermal_tau`"), "{e}");
        // a field's own name, where its key is another
        let e = sut("[estimator]\nrpm_step = 9.0\n").unwrap_err();
        assert!(e.contains("unknown field `rpm_step`"), "{e}");
    }

    #[test]
    fn a_bad_value_names_the_table_and_the_key() {
        let e = sut("[estimator]\nforgetting_factor = 1.5\n").unwrap_err();
        assert!(e.contains("[estimator] forgetting factor 1.5"), "{e}");
        let e = sut("[motor]\nv_supply = -1.0\n").unwrap_err();
        assert!(e.contains("[motor] v_supply = -1"), "{e}");
        let e = sut("[estimator]\ngate_rpm_step = -1.0\n").unwrap_err();
        assert!(e.contains("[estimator] gate_rpm_step = -1"), "{e}");
        let e = sut("[estimator]\ncheckpoint_interval_ms = 0\n").unwrap_err();
        assert!(e.contains("[estimator] checkpoint_interval_ms = 0"), "{e}");
        let e = sut("[motor]\nthermal_tau_s = 0.0\n").unwrap_err();
        assert!(e.contains("[motor] thermal_tau_s = 0"), "{e}");
        // without the thermal model its constants are not used
        sut("[motor]\nthermal_model = false\nthermal_tau_s = 0.0\n").unwrap();
        let e = sut("[estimator.realtime]\nfifo_priority = 500\n").unwrap_err();
        assert!(e.contains("[estimator] realtime.fifo_priority = 500"), "{e}");
        let e = sut("[estimator]\np0_diag = [1.0]\n").unwrap_err();
        assert!(
            e.ends_with("[estimator]: invalid length 1, expected an array of 2 numbers"),
            "{e}"
        );
    }

    #[test]
    fn the_period_is_links_and_an_equal_estimator_period_is_accepted() {
        let o = sut("[link]\nperiod_ms = 10\n").unwrap();
        assert_eq!(o.settings.period, Duration::from_millis(10));
        assert_eq!(o.deadline(), Duration::from_millis(20));
        let o = sut("[link]\nperiod_ms = 10\n[estimator]\nperiod_ms = 10\n").unwrap();
        assert_eq!(o.settings.period, Duration::from_millis(10));
        let o = sut("[estimator]\nperiod_ms = 20\n").unwrap();
        assert_eq!(o.settings.period, Duration::from_millis(20));
    }

    #[test]
    fn a_different_estimator_period_is_one_line_naming_both_keys() {
        let e = sut("[link]\nperiod_ms = 20\n[estimator]\nperiod_ms = 10\n").unwrap_err();
        assert_eq!(
            e,
            "config file x.toml: [estimator] period_ms = 10 differs from [link] period_ms = 20; \
             remove [estimator] period_ms (the period is [link] period_ms)"
        );
        // against [link]'s default too
        let e = sut("[estimator]\nperiod_ms = 40\n").unwrap_err();
        assert!(e.contains("period_ms = 40 differs from [link] period_ms = 20"), "{e}");
    }

    #[test]
    fn flags_override_the_file() {
        let f =
            file("[estimator]\ncheckpoint = \"/elsewhere/e.ckpt\"\ncheckpoint_interval_ms = 9\n");
        let a = EstimatorArgs {
            common: Common { lossless: true, ..Common::for_instance("m2") },
            checkpoint: Some("/flag/x.ckpt".into()),
            checkpoint_interval_ms: Some(250),
        };
        let o = resolve(&f, &a, Path::new("/state/m2")).unwrap();
        assert_eq!(o.checkpoint.as_deref(), Some(Path::new("/flag/x.ckpt")));
        assert_eq!(o.checkpoint_interval, Duration::from_millis(250));
        assert_eq!((o.instance.as_str(), o.delivery), ("m2", Delivery::Lossless));
        // a relative --checkpoint is the caller's, not the state directory's
        let a = EstimatorArgs { checkpoint: Some("rel.ckpt".into()), ..args() };
        let o = resolve(&f, &a, Path::new("/state/m2")).unwrap();
        let cwd = std::env::current_dir().unwrap();
        assert_eq!(o.checkpoint, Some(cwd.join("rel.ckpt")));
        // the file's absolute path wins over the state directory
        let o = resolve(&f, &args(), Path::new("/state/m2")).unwrap();
        assert_eq!(o.checkpoint.as_deref(), Some(Path::new("/elsewhere/e.ckpt")));
        // the caller's file is left as it was
        assert_eq!(
            f.origin_of(&["estimator", "checkpoint_interval_ms"]),
            Origin::Given("x.toml".into())
        );
    }

    #[test]
    fn fdi_config_shows_each_flattened_key_with_its_origin() {
        let mut f = file("[estimator]\ngate_rpm_step = 41.0\n[estimator.realtime]\ncpu = 1\n");
        f.set_flag("estimator", "checkpoint_interval_ms", 250, "--checkpoint-interval-ms");
        let sut = f.effective::<EstimatorConfig>().unwrap();
        let find = |key: &str| sut.iter().find(|s| s.key == key).unwrap_or_else(|| panic!("{key}"));
        let s = find("estimator.gate_rpm_step");
        assert_eq!(
            (s.value.clone(), s.origin.to_string()),
            (Some(41.0.into()), "--config x.toml".into())
        );
        let s = find("estimator.checkpoint_interval_ms");
        assert_eq!(s.origin.to_string(), "flag --checkpoint-interval-ms");
        let s = find("estimator.change_threshold");
        assert_eq!((s.value.clone(), s.origin.clone()), (Some(15.0.into()), Origin::Default));
        assert_eq!(find("estimator.max_trace").value, None);
        assert_eq!(find("estimator.realtime.cpu").value, Some(1.into()));
        let motor = ConfigFile::empty().effective::<MotorSettings>().unwrap();
        assert_eq!(motor.len(), 10);
        assert!(motor.iter().any(|s| s.key == "motor.thermal_tau_s"));
    }

    #[test]
    fn the_identity_names_the_model_the_run_uses() {
        let o = sut("").unwrap();
        assert_eq!(o.identity().model, crate::MODEL_ID_THERMAL);
        assert_eq!(o.identity().instance, "pump1");
        let o = sut("[motor]\nthermal_model = false\nv_supply = 12.0\n").unwrap();
        assert_eq!((o.identity().model.as_str(), o.identity().v_supply), (crate::MODEL_ID, 12.0));
    }
}
