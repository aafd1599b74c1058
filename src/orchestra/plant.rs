//! `fdi run --config plant.toml`: one instance per `[[motor]]` of a plant
//! file, run as a fleet ([`super::fleet`]) until Ctrl-C or `--duration`,
//! then one line per motor.

use std::path::PathBuf;

use super::fleet::{FleetOptions, Motor, MotorResult, status_line};

/// What `fdi run --config plant.toml` is given.
#[derive(Debug, Clone, Default)]
pub struct PlantFlags {
    /// The plant file (`--config`).
    pub config: Option<PathBuf>,
    /// `--instance`: refused (the plant file names its instances).
    pub instance: Option<String>,
    /// `--out`: refused (each instance keeps its files in its state directory).
    pub out: Option<PathBuf>,
    /// `--state-dir`: the plant's root, a folder per motor in it.
    pub state_dir: Option<PathBuf>,
    /// Stop after this many seconds; by default at Ctrl-C.
    pub duration: Option<f64>,
    /// Back-pressure all along each pipeline.
    pub lossless: bool,
}

/// The fleet of the plant file: each `[[motor]]` with its port and its
/// state directory.
pub fn options(flags: &PlantFlags) -> anyhow::Result<FleetOptions> {
    let Some(config) = flags.config.as_deref() else {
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
    anyhow::ensure!(flags.instance.is_none(), "a plant file names its instances; drop --instance");
    anyhow::ensure!(
        flags.out.is_none(),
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
        let dir = flags.state_dir.as_deref().map(|d| d.join(&m.instance));
        let state_dir = runtime::state::resolve(&m.instance, dir.as_deref())?;
        motors.push(Motor { instance: m.instance.clone(), port, state_dir });
    }
    let loaded = runtime::config::load_for(&motors[0].instance, Some(&config))?;
    Ok(FleetOptions {
        motors,
        config: Some(PathBuf::from(&config)),
        storage: loaded.storage()?,
        lossless: flags.lossless,
        duration: flags.duration,
        sim: None,
        bin_dir: None,
        warmup_s: 0.0,
        period_ms: loaded.period_ms()?,
        report_every_s: 60,
    })
}

/// One line per motor at the end: its status, and its restarts if any.
pub fn summary(results: &[MotorResult], now_ns: u64) -> String {
    let mut out = String::new();
    for r in results {
        out += &status_line(&r.instance, r.last.as_ref(), now_ns);
        let restarts: Vec<String> =
            r.restarts.iter().filter(|(_, n)| *n > 0).map(|(p, n)| format!("{p} {n}")).collect();
        if !restarts.is_empty() {
            out += &format!("; restarts: {}", restarts.join(", "));
        }
        out.push('\n');
    }
    out
}
