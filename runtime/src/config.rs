//! The configuration (TOML) of an FDI installation.
//!
//! Resolution, later wins: built-in defaults, `/etc/fdi/fdi.toml`,
//! `/etc/fdi/<instance>.toml`, `--config FILE`, then the command line
//! ([`load_for`]). Each process reads its own tables from the same files and
//! ignores the others; a top-level key no process knows is an error here, so a typo in a
//! table name is not silently ignored. Tables:
//!
//! | table | read by | what |
//! |---|---|---|
//! | `[link]` | acquisition | port, baud, period, supervision |
//! | `[scaling]` | acquisition | raw code → physical units ([`shared::Scaling`]) |
//! | `[motor]` | estimator | `v_supply` and other facts not on the wire |
//! | `[estimator]` | estimator | RLS settings, checkpoint |
//! | `[classifier]` | classifier | model, unknown bound, hysteresis, log |
//! | `[board_sim]` | board-sim | profile, scenario, seed |
//! | `[storage]` | every process that writes logs | disk budget, rotation ([`crate::StorageConfig`]) |
//!
//! Within a table, unknown keys are errors too (`#[serde(deny_unknown_fields)]`
//! on the table's struct).

use std::path::{Path, PathBuf};

use serde::de::DeserializeOwned;

/// Top-level tables a config file may hold.
pub const TABLES: &[&str] =
    &["link", "scaling", "motor", "estimator", "classifier", "board_sim", "storage", "mqtt"];

/// A config file that cannot be used, with what to fix.
#[derive(Debug, thiserror::Error)]
pub enum ConfigError {
    /// The file could not be read.
    #[error("config file {path}: cannot read it ({source})")]
    Read {
        /// The file.
        path: PathBuf,
        /// Why.
        source: std::io::Error,
    },
    /// The file is not valid TOML, or a table does not fit its schema.
    #[error("config file {path}: {message}")]
    Invalid {
        /// The file.
        path: PathBuf,
        /// toml's message, on one line.
        message: String,
    },
}

/// The configuration of one process: built-in defaults, then each file
/// that exists of `<dir>/fdi.toml`, `<dir>/<instance>.toml` ([`config_dir`],
/// by default `/etc/fdi`), then `--config FILE`; a later file's key wins
/// over an earlier one's, table by table and key by key. Tables are taken
/// out with [`ConfigFile::table`].
#[derive(Debug, Clone, Default)]
pub struct ConfigFile {
    /// The files read, first to last, each with its own tables.
    layers: Vec<(PathBuf, toml::Table)>,
    /// All layers merged.
    root: toml::Table,
    /// The motors of a plant file (`[[motor]]`), of the last file that has any.
    plant: Vec<PlantMotor>,
}

/// One `[[motor]]` of a plant file: an instance of its own, with its port.
///
/// ```toml
/// [classifier]            # plant-wide tables, as in any config file
/// credible_posterior = 0.95
///
/// [[motor]]
/// instance = "pump1"      # required: services fdi/pump1/…, its own state directory
/// port = "/dev/ttyUSB0"   # [link] port
/// model = "default"       # [classifier] model
/// log = "pump1.csv"       # [classifier] log
/// v_supply = 24.0         # any other key: this motor's [motor] table
/// [motor.estimator]       # any table of a config file: this motor's override
/// change_threshold = 15.0
/// ```
///
/// The key `motor` is the list in a plant file, so a plant-wide `[motor]`
/// table cannot be written there: a motor's facts (`v_supply`, the coil)
/// are its own, in its `[[motor]]` (or in `/etc/fdi/fdi.toml`).
#[derive(Debug, Clone, PartialEq, Eq)]
pub struct PlantMotor {
    /// The instance name.
    pub instance: String,
    /// Its serial device, if the table names one.
    pub port: Option<String>,
}

fn one_line(s: &str) -> String {
    s.split_whitespace().collect::<Vec<_>>().join(" ")
}

/// The directory of the installed configuration: `$FDI_CONFIG_DIR` if set,
/// else [`DEFAULT_CONFIG_DIR`].
pub fn config_dir() -> PathBuf {
    std::env::var_os(CONFIG_DIR_ENV)
        .filter(|v| !v.is_empty())
        .map_or_else(|| PathBuf::from(DEFAULT_CONFIG_DIR), PathBuf::from)
}

/// Where the package installs `fdi.toml` and the per-instance files.
pub const DEFAULT_CONFIG_DIR: &str = "/etc/fdi";
/// The environment variable that moves [`DEFAULT_CONFIG_DIR`] (tests, a
/// second installation).
pub const CONFIG_DIR_ENV: &str = "FDI_CONFIG_DIR";

/// Merges `over` into `base`: tables recursively, any other value replaced.
fn merge(base: &mut toml::Table, over: &toml::Table) {
    for (k, v) in over {
        match (base.get_mut(k), v) {
            (Some(toml::Value::Table(b)), toml::Value::Table(o)) => merge(b, o),
            _ => {
                base.insert(k.clone(), v.clone());
            }
        }
    }
}

impl ConfigFile {
    /// Reads and checks `path`: valid TOML whose top-level keys are all in [`TABLES`].
    pub fn load(path: &Path) -> Result<Self, ConfigError> {
        let text = std::fs::read_to_string(path)
            .map_err(|source| ConfigError::Read { path: path.to_owned(), source })?;
        Self::parse(path, &text)
    }

    /// As [`ConfigFile::load`], from text; `path` only names it in errors.
    pub fn parse(path: &Path, text: &str) -> Result<Self, ConfigError> {
        let mut c = Self::empty();
        c.push(path, text)?;
        Ok(c)
    }

    /// As [`ConfigFile::parse`], then the `[[motor]]` of `instance` on top
    /// (if the file is a plant file that lists it).
    pub fn parse_for(path: &Path, text: &str, instance: &str) -> Result<Self, ConfigError> {
        let mut c = Self::empty();
        c.push_for(path, text, Some(instance))?;
        Ok(c)
    }

    /// The motors of the plant file read last (`[[motor]]`); empty for an
    /// ordinary config file.
    pub fn plant(&self) -> &[PlantMotor] {
        &self.plant
    }

    /// Adds one more file on top: its keys win over the ones before.
    fn push(&mut self, path: &Path, text: &str) -> Result<(), ConfigError> {
        self.push_for(path, text, None)
    }

    /// As [`ConfigFile::push`]; in a plant file, the `[[motor]]` of
    /// `instance` is one more layer right after the file's own tables.
    fn push_for(
        &mut self,
        path: &Path,
        text: &str,
        instance: Option<&str>,
    ) -> Result<(), ConfigError> {
        let mut root: toml::Table = text.parse().map_err(|e: toml::de::Error| {
            ConfigError::Invalid { path: path.to_owned(), message: one_line(&e.to_string()) }
        })?;
        let mut overlay = None;
        if let Some(toml::Value::Array(motors)) = root.get("motor") {
            let invalid = |message: String| ConfigError::Invalid { path: path.to_owned(), message };
            let mut plant = Vec::with_capacity(motors.len());
            for (i, m) in motors.iter().enumerate() {
                let Some(t) = m.as_table() else {
                    return Err(invalid(format!("[[motor]] number {} is not a table", i + 1)));
                };
                let name = match t.get("instance") {
                    Some(toml::Value::String(s)) => s.clone(),
                    _ => {
                        return Err(invalid(format!(
                            "[[motor]] number {} needs instance = \"NAME\"",
                            i + 1
                        )));
                    }
                };
                shared::ipc::validate_instance(&name)
                    .map_err(|e| invalid(format!("[[motor]] number {}: {e}", i + 1)))?;
                if plant.iter().any(|p: &PlantMotor| p.instance == name) {
                    return Err(invalid(format!(
                        "[[motor]] instance {name:?} is listed twice; each motor needs its own name"
                    )));
                }
                let port = match t.get("port") {
                    None => None,
                    Some(toml::Value::String(s)) => Some(s.clone()),
                    Some(_) => {
                        return Err(invalid(format!(
                            "[[motor]] {name}: port must be a string (a device path)"
                        )));
                    }
                };
                if instance == Some(name.as_str()) {
                    overlay = Some(
                        motor_overlay(t).map_err(|m| invalid(format!("[[motor]] {name}: {m}")))?,
                    );
                }
                plant.push(PlantMotor { instance: name, port });
            }
            root.remove("motor");
            self.plant = plant;
        }
        for (key, value) in &root {
            if !TABLES.contains(&key.as_str()) {
                return Err(ConfigError::Invalid {
                    path: path.to_owned(),
                    message: format!("unknown table [{key}]; known tables: {}", TABLES.join(", ")),
                });
            }
            if !value.is_table() {
                return Err(ConfigError::Invalid {
                    path: path.to_owned(),
                    message: format!("{key} must be a table ([{key}]), not a value"),
                });
            }
        }
        merge(&mut self.root, &root);
        self.layers.push((path.to_owned(), root));
        if let Some(o) = overlay {
            merge(&mut self.root, &o);
            self.layers.push((path.to_owned(), o));
        }
        Ok(())
    }

    /// An empty configuration: every table takes its defaults.
    pub fn empty() -> Self {
        Self::default()
    }

    /// The files read, first to last.
    pub fn files(&self) -> impl Iterator<Item = &Path> {
        self.layers.iter().map(|(p, _)| p.as_path())
    }

    /// The file named in errors about the merged tables: the last one read.
    fn last_path(&self) -> PathBuf {
        self.layers.last().map(|(p, _)| p.clone()).unwrap_or_default()
    }

    /// Table `name` as `T`; `T::default()` where no file has such a table.
    /// A key `T` does not know is an error naming the file that holds it.
    pub fn table<T: DeserializeOwned + Default>(&self, name: &str) -> Result<T, ConfigError> {
        let invalid = |path: &Path, e: toml::de::Error| ConfigError::Invalid {
            path: path.to_owned(),
            message: format!("[{name}]: {}", one_line(e.message())),
        };
        // Each file's table alone first, so an error names the right file.
        for (path, root) in &self.layers {
            if let Some(v) = root.get(name) {
                v.clone().try_into::<T>().map_err(|e| invalid(path, e))?;
            }
        }
        match self.root.get(name) {
            None => Ok(T::default()),
            Some(v) => v.clone().try_into().map_err(|e| invalid(&self.last_path(), e)),
        }
    }

    /// Whether a file sets `key` in table `name`: the launcher starts
    /// plant-link for an instance only where `[mqtt] host` is set.
    pub fn has_key(&self, name: &str, key: &str) -> bool {
        self.root.get(name).and_then(|t| t.get(key)).is_some()
    }
}

/// One `[[motor]]` as the tables it overrides: `port` → `[link] port`,
/// `model` and `log` → `[classifier]`, a table of [`TABLES`] → that table,
/// any other key → `[motor]`.
fn motor_overlay(m: &toml::Table) -> Result<toml::Table, String> {
    let mut out = toml::Table::new();
    let mut put = |table: &str, key: &str, v: &toml::Value| {
        let t =
            out.entry(table.to_owned()).or_insert_with(|| toml::Value::Table(toml::Table::new()));
        if let toml::Value::Table(t) = t {
            t.insert(key.to_owned(), v.clone());
        }
    };
    for (k, v) in m {
        match k.as_str() {
            "instance" => {}
            "port" => put("link", "port", v),
            "model" | "log" => put("classifier", k, v),
            t if TABLES.contains(&t) => {
                let Some(sub) = v.as_table() else {
                    return Err(format!("{t} must be a table ([motor.{t}]), not a value"));
                };
                for (sk, sv) in sub {
                    put(t, sk, sv);
                }
            }
            other => put("motor", other, v),
        }
    }
    Ok(out)
}

impl ConfigFile {
    /// The `[storage]` table, checked ([`crate::StorageConfig::validate`]).
    pub fn storage(&self) -> Result<crate::StorageConfig, ConfigError> {
        let s: crate::StorageConfig = self.table("storage")?;
        s.validate()
            .map_err(|e| ConfigError::Invalid { path: self.last_path(), message: e.to_string() })?;
        Ok(s)
    }

    /// The frame period (ms) from `[link] period_ms` (by default 20): the
    /// one fact of acquisition's table that the other processes need.
    pub fn period_ms(&self) -> Result<u8, ConfigError> {
        #[derive(serde::Deserialize)]
        struct Period {
            period_ms: Option<u8>,
        }
        let default = shared::protocol::DEFAULT_PERIOD_MS;
        match self.root.get("link") {
            None => Ok(default),
            Some(v) => {
                let p: Period =
                    v.clone().try_into().map_err(|e: toml::de::Error| ConfigError::Invalid {
                        path: self.last_path(),
                        message: format!("[link]: {}", one_line(e.message())),
                    })?;
                Ok(p.period_ms.filter(|&p| p > 0).unwrap_or(default))
            }
        }
    }
}

/// The configuration of `instance`: `<dir>/fdi.toml` and
/// `<dir>/<instance>.toml` where they exist ([`config_dir`]), then
/// `explicit` (which must exist). A file that exists but cannot be read is
/// an error, never skipped.
pub fn load_for(instance: &str, explicit: Option<&Path>) -> Result<ConfigFile, ConfigError> {
    let dir = config_dir();
    let mut c = ConfigFile::empty();
    let installed = [dir.join("fdi.toml"), dir.join(format!("{instance}.toml"))];
    for path in installed.iter().map(PathBuf::as_path).chain(explicit) {
        let is_explicit = explicit == Some(path);
        match std::fs::read_to_string(path) {
            Ok(text) => c.push_for(path, &text, Some(instance))?,
            Err(e) if e.kind() == std::io::ErrorKind::NotFound && !is_explicit => {}
            Err(source) => return Err(ConfigError::Read { path: path.to_owned(), source }),
        }
    }
    Ok(c)
}

#[cfg(test)]
mod tests {
    use super::*;
    use shared::Scaling;

    #[test]
    fn missing_table_takes_defaults() {
        let sut = ConfigFile::parse(Path::new("x.toml"), "[link]\n").unwrap();
        assert_eq!(sut.table::<Scaling>("scaling").unwrap(), Scaling::default());
    }

    #[test]
    fn table_overrides_named_fields_only() {
        let sut =
            ConfigFile::parse(Path::new("x.toml"), "[scaling]\nrpm_per_count = 8.0\n").unwrap();
        let s: Scaling = sut.table("scaling").unwrap();
        assert_eq!(s.rpm_per_count, 8.0);
        assert_eq!(s.bridge_amps_per_code, 0.01);
    }

    #[test]
    fn unknown_table_and_key_are_named_in_the_error() {
        let e = ConfigFile::parse(Path::new("x.toml"), "[scalng]\n").unwrap_err().to_string();
        assert!(e.contains("unknown table [scalng]"), "{e}");
        let sut = ConfigFile::parse(Path::new("x.toml"), "[scaling]\nrpm = 1.0\n").unwrap();
        let e = sut.table::<Scaling>("scaling").unwrap_err().to_string();
        assert!(e.contains("[scaling]") && e.contains("rpm"), "{e}");
    }

    #[test]
    fn later_files_win_key_by_key_and_errors_name_the_file() {
        let dir = std::env::temp_dir().join(format!("fdi-config-{}", std::process::id()));
        std::fs::create_dir_all(&dir).unwrap();
        std::fs::write(
            dir.join("fdi.toml"),
            "[scaling]\nrpm_per_count = 8.0\nbridge_amps_per_code = 0.5\n",
        )
        .unwrap();
        std::fs::write(dir.join("m1.toml"), "[scaling]\nrpm_per_count = 9.0\n").unwrap();
        let explicit = dir.join("extra.toml");
        std::fs::write(&explicit, "[scaling]\nbridge_amps_per_code = 0.25\n").unwrap();
        // SAFETY: this is the only test of the crate that sets this variable.
        unsafe { std::env::set_var(CONFIG_DIR_ENV, &dir) };
        let s: Scaling = load_for("m1", None).unwrap().table("scaling").unwrap();
        assert_eq!((s.rpm_per_count, s.bridge_amps_per_code), (9.0, 0.5));
        let s: Scaling = load_for("m1", Some(&explicit)).unwrap().table("scaling").unwrap();
        assert_eq!((s.rpm_per_count, s.bridge_amps_per_code), (9.0, 0.25));
        let s: Scaling = load_for("m2", None).unwrap().table("scaling").unwrap();
        assert_eq!(s.rpm_per_count, 8.0);
        std::fs::write(dir.join("m1.toml"), "[scaling]\nrpm = 9.0\n").unwrap();
        let e = load_for("m1", None).unwrap().table::<Scaling>("scaling").unwrap_err().to_string();
        assert!(e.contains("m1.toml") && e.contains("rpm"), "{e}");
        let missing = dir.join("missing.toml");
        let e = load_for("m2", Some(&missing)).unwrap_err().to_string();
        assert!(e.contains("missing.toml") && e.contains("cannot read"), "{e}");
        unsafe { std::env::remove_var(CONFIG_DIR_ENV) };
        std::fs::remove_dir_all(&dir).unwrap();
    }

    const PLANT: &str = r#"
[scaling]
rpm_per_count = 8.0

[[motor]]
instance = "pump1"
port = "/dev/ttyUSB0"
model = "paper"
v_supply = 24.5

[[motor]]
instance = "fan2"
port = "/dev/ttyUSB1"
[motor.scaling]
rpm_per_count = 9.0
"#;

    #[test]
    fn a_plant_file_gives_each_motor_its_own_tables() {
        let p = Path::new("plant.toml");
        let all = ConfigFile::parse(p, PLANT).unwrap();
        let names: Vec<_> = all.plant().iter().map(|m| m.instance.as_str()).collect();
        assert_eq!(names, ["pump1", "fan2"]);
        assert_eq!(all.plant()[1].port.as_deref(), Some("/dev/ttyUSB1"));
        let pump = ConfigFile::parse_for(p, PLANT, "pump1").unwrap();
        let fan = ConfigFile::parse_for(p, PLANT, "fan2").unwrap();
        let rpm = |c: &ConfigFile| c.table::<Scaling>("scaling").unwrap().rpm_per_count;
        assert_eq!((rpm(&pump), rpm(&fan)), (8.0, 9.0));
        let t: toml::Table = pump.table("motor").unwrap();
        assert_eq!(t.get("v_supply").and_then(toml::Value::as_float), Some(24.5));
        let t: toml::Table = pump.table("classifier").unwrap();
        assert_eq!(t.get("model").and_then(toml::Value::as_str), Some("paper"));
        let t: toml::Table = fan.table("link").unwrap();
        assert_eq!(t.get("port").and_then(toml::Value::as_str), Some("/dev/ttyUSB1"));
        let t: toml::Table = fan.table("motor").unwrap();
        assert!(t.is_empty(), "pump1's v_supply is not fan2's");
    }

    #[test]
    fn a_plant_file_names_what_is_wrong() {
        let p = Path::new("plant.toml");
        let twice = "[[motor]]\ninstance = \"a\"\n[[motor]]\ninstance = \"a\"\n";
        let e = ConfigFile::parse(p, twice).unwrap_err().to_string();
        assert!(e.contains("plant.toml") && e.contains("listed twice"), "{e}");
        let e = ConfigFile::parse(p, "[[motor]]\nport = \"/dev/x\"\n").unwrap_err().to_string();
        assert!(e.contains("needs instance"), "{e}");
        let e = ConfigFile::parse(p, "[[motor]]\ninstance = \"a/b\"\n").unwrap_err().to_string();
        assert!(e.contains("instance name"), "{e}");
    }

    #[test]
    fn malformed_toml_is_one_line() {
        let e = ConfigFile::parse(Path::new("x.toml"), "[link\nbaud = ").unwrap_err().to_string();
        assert!(e.starts_with("config file x.toml:"), "{e}");
        assert!(!e.contains('\n'), "{e}");
    }
}
