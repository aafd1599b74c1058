//! The configuration (TOML) of an FDI installation: one schema, one
//! resolver.
//!
//! Resolution, later wins key by key ([`load_for`]): built-in defaults (each
//! table's `Default`, the only place a default is written), `/etc/fdi/fdi.toml`,
//! `/etc/fdi/<instance>.toml`, `--config FILE`, the `[[motor]]` of this
//! instance in a plant file, then command-line flags ([`ConfigFile::set_flag`]).
//! Every layer keeps its [`Origin`], so the value of any key can say where it
//! came from ([`ConfigFile::effective`], what `fdi config` prints).
//!
//! Each table deserialises straight into the settings struct that uses it, a
//! [`Table`] ([`ConfigFile::get`]): unknown keys are errors naming the file
//! (checked against the struct's schema, so a table may be made of several
//! structs flattened together), values are checked by [`Table::validate`].
//! [`schema`] renders the tables' keys, defaults and docs: the shipped
//! `fdi.toml` and README's key table are generated from it.
//!
//! | table | read by | what |
//! |---|---|---|
//! | `[link]` | acquisition | port, baud, period, supervision |
//! | `[scaling]` | acquisition | raw code → physical units (`shared::Scaling`) |
//! | `[motor]` | estimator | `v_supply` and other facts not on the wire |
//! | `[estimator]` | estimator | RLS settings, checkpoint |
//! | `[classifier]` | classifier | model, unknown bound, hysteresis, log |
//! | `[board_sim]` | board-sim | profile, scenario, seed |
//! | `[storage]` | every process that writes logs | disk budget, rotation ([`crate::StorageConfig`]) |
//! | `[mqtt]` | plant-link | the plant's MQTT broker |

pub mod schema;

use std::path::{Path, PathBuf};

use schemars::JsonSchema;
use serde::Serialize;
use serde::de::DeserializeOwned;

/// Top-level tables a config file may hold.
pub const TABLES: &[&str] =
    &["link", "scaling", "motor", "estimator", "classifier", "board_sim", "storage", "mqtt"];

/// A table of the configuration: the settings struct that uses it,
/// deserialised straight from `[NAME]`. Its `Default` is the only place its
/// defaults are written; its doc comments are the docs of its keys (the
/// shipped `fdi.toml` and README's key table are rendered from them by
/// [`schema`]).
pub trait Table: Serialize + DeserializeOwned + Default + JsonSchema {
    /// Its name in the file: `"link"` for `[link]`.
    const NAME: &'static str;

    /// Checks the values together. The error starts with the key and says
    /// what to give instead (`period_ms = 0: give 1–255`); the resolver
    /// adds the table and the layer that set that key (or, for a message
    /// that does not start with a key, the last layer with the table).
    fn validate(&self) -> Result<(), String> {
        Ok(())
    }
}

impl Table for shared::Scaling {
    const NAME: &'static str = "scaling";

    fn validate(&self) -> Result<(), String> {
        shared::Scaling::validate(self)
            .map_err(|e| format!("{} = {} is not a finite positive number", e.field, e.value))
    }
}

/// Where a layer of the configuration comes from.
#[derive(Debug, Clone, PartialEq, Eq)]
pub enum Origin {
    /// The table's built-in default.
    Default,
    /// `<config dir>/fdi.toml`: every instance of the machine.
    Machine(PathBuf),
    /// `<config dir>/<instance>.toml`: this instance.
    Instance(PathBuf),
    /// `--config FILE`.
    Given(PathBuf),
    /// The `[[motor]]` of this instance in a plant file.
    PlantMotor {
        /// The plant file.
        path: PathBuf,
        /// The instance.
        instance: String,
    },
    /// A command-line flag, e.g. `--baud`.
    Flag(&'static str),
}

impl Origin {
    /// The file of this layer; none for a default or a flag.
    pub fn path(&self) -> Option<&Path> {
        match self {
            Self::Machine(p) | Self::Instance(p) | Self::Given(p) => Some(p),
            Self::PlantMotor { path, .. } => Some(path),
            Self::Default | Self::Flag(_) => None,
        }
    }

    /// How an error names this layer: `config file PATH`, `flag --baud`.
    fn subject(&self) -> String {
        match self {
            Self::Default => "the built-in defaults".to_owned(),
            Self::Flag(f) => format!("flag {f}"),
            Self::PlantMotor { path, .. }
            | Self::Machine(path)
            | Self::Instance(path)
            | Self::Given(path) => {
                format!("config file {}", path.display())
            }
        }
    }
}

impl std::fmt::Display for Origin {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        match self {
            Self::Default => f.write_str("default"),
            Self::Machine(p) | Self::Instance(p) => write!(f, "{}", p.display()),
            Self::Given(p) => write!(f, "--config {}", p.display()),
            Self::PlantMotor { path, instance } => {
                write!(f, "{} [[motor]] {instance}", path.display())
            }
            Self::Flag(flag) => write!(f, "flag {flag}"),
        }
    }
}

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
    /// A value that is not in a file: a flag, or the defaults themselves.
    #[error("{subject}: {message}")]
    Other {
        /// The flag (`flag --baud`) or `the built-in defaults`.
        subject: String,
        /// What is wrong.
        message: String,
    },
}

impl ConfigError {
    fn at(origin: &Origin, message: String) -> Self {
        match origin.path() {
            Some(path) => Self::Invalid { path: path.to_owned(), message },
            None => Self::Other { subject: origin.subject(), message },
        }
    }
}

/// One key of a table as resolved: its value and where it came from.
#[derive(Debug, Clone, PartialEq)]
pub struct Setting {
    /// `table.key`, `table.sub.key` for a sub-table (`estimator.realtime.cpu`).
    pub key: String,
    /// The value; `None` for a key without a value (no default, not set).
    pub value: Option<toml::Value>,
    /// The layer that set it.
    pub origin: Origin,
}

/// The configuration of one process: built-in defaults, then each file
/// that exists of `<dir>/fdi.toml`, `<dir>/<instance>.toml` ([`config_dir`],
/// by default `/etc/fdi`), then `--config FILE` (and a plant file's
/// `[[motor]]` of the instance), then flags; a later layer's key wins
/// over an earlier one's, table by table and key by key. Tables are taken
/// out with [`ConfigFile::get`].
#[derive(Debug, Clone, Default)]
pub struct ConfigFile {
    /// The layers, first to last, each with its own tables.
    layers: Vec<(Origin, toml::Table)>,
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

/// The value at `path` (keys) in `t`, if every step is there.
fn lookup<'a>(t: &'a toml::Table, path: &[&str]) -> Option<&'a toml::Value> {
    let (first, rest) = path.split_first()?;
    let v = t.get(*first)?;
    if rest.is_empty() { Some(v) } else { lookup(v.as_table()?, rest) }
}

/// A plant file's motors, and the `[[motor]]` of the instance as tables.
type Plant = (Vec<PlantMotor>, Option<toml::Table>);

/// The plant file's motors, and the `[[motor]]` of `instance` as tables.
fn take_plant(
    root: &mut toml::Table,
    path: &Path,
    instance: Option<&str>,
) -> Result<Option<Plant>, ConfigError> {
    let Some(toml::Value::Array(motors)) = root.get("motor") else {
        return Ok(None);
    };
    let invalid = |message: String| ConfigError::Invalid { path: path.to_owned(), message };
    let mut plant = Vec::with_capacity(motors.len());
    let mut overlay = None;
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
            overlay =
                Some(motor_overlay(t).map_err(|m| invalid(format!("[[motor]] {name}: {m}")))?);
        }
        plant.push(PlantMotor { instance: name, port });
    }
    root.remove("motor");
    Ok(Some((plant, overlay)))
}

/// Checks that every top-level key of a file is a known table.
fn check_tables(root: &toml::Table, path: &Path) -> Result<(), ConfigError> {
    for (key, value) in root {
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
    Ok(())
}

impl ConfigFile {
    /// Reads and checks `path`: valid TOML whose top-level keys are all in
    /// [`TABLES`]. It is the `--config` layer ([`Origin::Given`]).
    pub fn load(path: &Path) -> Result<Self, ConfigError> {
        let text = std::fs::read_to_string(path)
            .map_err(|source| ConfigError::Read { path: path.to_owned(), source })?;
        Self::parse(path, &text)
    }

    /// As [`ConfigFile::load`], from text; `path` only names it in errors.
    pub fn parse(path: &Path, text: &str) -> Result<Self, ConfigError> {
        let mut c = Self::empty();
        c.push(Origin::Given(path.to_owned()), text, None)?;
        Ok(c)
    }

    /// As [`ConfigFile::parse`], then the `[[motor]]` of `instance` on top
    /// (if the file is a plant file that lists it).
    pub fn parse_for(path: &Path, text: &str, instance: &str) -> Result<Self, ConfigError> {
        let mut c = Self::empty();
        c.push(Origin::Given(path.to_owned()), text, Some(instance))?;
        Ok(c)
    }

    /// The motors of the plant file read last (`[[motor]]`); empty for an
    /// ordinary config file.
    pub fn plant(&self) -> &[PlantMotor] {
        &self.plant
    }

    /// Adds one more layer on top: its keys win over the ones before. In a
    /// plant file, the `[[motor]]` of `instance` is one more layer right
    /// after the file's own tables.
    pub fn push(
        &mut self,
        origin: Origin,
        text: &str,
        instance: Option<&str>,
    ) -> Result<(), ConfigError> {
        let path = origin.path().map(Path::to_owned).unwrap_or_default();
        let mut root: toml::Table = text
            .parse()
            .map_err(|e: toml::de::Error| ConfigError::at(&origin, one_line(&e.to_string())))?;
        let mut overlay = None;
        if let Some((plant, o)) = take_plant(&mut root, &path, instance)? {
            self.plant = plant;
            overlay = o.map(|o| {
                let instance = instance.unwrap_or_default().to_owned();
                (Origin::PlantMotor { path: path.clone(), instance }, o)
            });
        }
        check_tables(&root, &path)?;
        merge(&mut self.root, &root);
        self.layers.push((origin, root));
        if let Some((origin, o)) = overlay {
            merge(&mut self.root, &o);
            self.layers.push((origin, o));
        }
        Ok(())
    }

    /// A command-line flag as the last layer: `--baud 9600` sets
    /// `[link] baud`. Its value wins over every file, and an error in it
    /// names the flag.
    pub fn set_flag(
        &mut self,
        table: &str,
        key: &str,
        value: impl Into<toml::Value>,
        flag: &'static str,
    ) {
        let mut t = toml::Table::new();
        t.insert(key.to_owned(), value.into());
        let mut root = toml::Table::new();
        root.insert(table.to_owned(), toml::Value::Table(t));
        merge(&mut self.root, &root);
        self.layers.push((Origin::Flag(flag), root));
    }

    /// An empty configuration: every table takes its defaults.
    pub fn empty() -> Self {
        Self::default()
    }

    /// The files read, first to last (a plant file once).
    pub fn files(&self) -> impl Iterator<Item = &Path> {
        let mut last: Option<&Path> = None;
        self.layers.iter().filter_map(move |(o, _)| {
            let p = o.path()?;
            if last == Some(p) {
                return None;
            }
            last = Some(p);
            Some(p)
        })
    }

    /// Every layer's tables merged, a later layer's key over an earlier
    /// one's (what the processes resolve their tables from).
    pub fn merged(&self) -> &toml::Table {
        &self.root
    }

    /// The layers, first to last.
    pub fn layers(&self) -> impl Iterator<Item = &Origin> {
        self.layers.iter().map(|(o, _)| o)
    }

    /// The layer that set the key at `path` (`["estimator", "realtime", "cpu"]`)
    /// last, or [`Origin::Default`].
    pub fn origin_of(&self, path: &[&str]) -> Origin {
        self.layers
            .iter()
            .rev()
            .find(|(_, t)| lookup(t, path).is_some())
            .map_or(Origin::Default, |(o, _)| o.clone())
    }

    /// The layer named in errors about the merged table `name`: the last
    /// one that has it.
    fn last_with(&self, name: &str) -> Origin {
        self.origin_of(&[name])
    }

    /// Table `name` as `T`; `T::default()` where no file has such a table.
    /// A key `T` does not know is an error naming the file that holds it
    /// (where `T` denies unknown fields; [`ConfigFile::get`] checks every
    /// [`Table`] against its schema).
    pub fn table<T: DeserializeOwned + Default>(&self, name: &str) -> Result<T, ConfigError> {
        let invalid = |origin: &Origin, e: toml::de::Error| {
            ConfigError::at(origin, format!("[{name}]: {}", one_line(e.message())))
        };
        // Each layer's table alone first, so an error names the right file.
        for (origin, root) in &self.layers {
            if let Some(v) = root.get(name) {
                v.clone().try_into::<T>().map_err(|e| invalid(origin, e))?;
            }
        }
        match self.root.get(name) {
            None => Ok(T::default()),
            Some(v) => v.clone().try_into().map_err(|e| invalid(&self.last_with(name), e)),
        }
    }

    /// The table `T::NAME` as `T`, resolved over every layer: unknown keys
    /// (by `T`'s schema) and values of the wrong type are errors naming
    /// the layer that has them; then [`Table::validate`], whose error names
    /// the table and the last layer that set it.
    pub fn get<T: Table>(&self) -> Result<T, ConfigError> {
        let keys = schema::KeyTree::of::<T>();
        for (origin, root) in &self.layers {
            if let Some(v) = root.get(T::NAME) {
                keys.check(v, T::NAME).map_err(|m| ConfigError::at(origin, m))?;
            }
        }
        let t: T = self.table(T::NAME)?;
        t.validate().map_err(|m| {
            let key = m.split([' ', '=', ':', ',']).next().unwrap_or_default();
            let origin = match self.origin_of(&[T::NAME, key]) {
                Origin::Default => self.last_with(T::NAME),
                o => o,
            };
            ConfigError::at(&origin, format!("[{}] {m}", T::NAME))
        })?;
        Ok(t)
    }

    /// Every key of table `T` as resolved, with the layer it came from, in
    /// the schema's order: what `fdi config` prints.
    pub fn effective<T: Table>(&self) -> Result<Vec<Setting>, ConfigError> {
        let t: T = self.get()?;
        let value = toml::Value::try_from(&t).map_err(|e| {
            ConfigError::at(&Origin::Default, format!("[{}] cannot be shown ({e})", T::NAME))
        })?;
        let doc = schema::TableDoc::of::<T>();
        let mut out = Vec::new();
        self.collect(&doc, &[T::NAME], value.as_table(), &mut out);
        Ok(out)
    }

    fn collect(
        &self,
        doc: &schema::TableDoc,
        at: &[&str],
        values: Option<&toml::Table>,
        out: &mut Vec<Setting>,
    ) {
        for k in &doc.keys {
            let mut path = at.to_vec();
            path.push(&k.name);
            let value = values.and_then(|v| v.get(&k.name));
            match &k.sub {
                Some(sub) => self.collect(sub, &path, value.and_then(toml::Value::as_table), out),
                None => out.push(Setting {
                    key: path.join("."),
                    value: value.cloned(),
                    origin: self.origin_of(&path),
                }),
            }
        }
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
        self.get()
    }

    /// The frame period (ms) from `[link] period_ms` (by default
    /// `shared::protocol::DEFAULT_PERIOD_MS`): the one fact of
    /// acquisition's table that the other processes need, read here so
    /// that they need not know the whole `[link]` table.
    pub fn period_ms(&self) -> Result<u8, ConfigError> {
        #[derive(serde::Deserialize)]
        struct Period {
            period_ms: Option<u8>,
        }
        let default = shared::protocol::DEFAULT_PERIOD_MS;
        match self.root.get("link") {
            None => Ok(default),
            Some(v) => {
                let p: Period = v.clone().try_into().map_err(|e: toml::de::Error| {
                    ConfigError::at(
                        &self.last_with("link"),
                        format!("[link]: {}", one_line(e.message())),
                    )
                })?;
                Ok(p.period_ms.filter(|&p| p > 0).unwrap_or(default))
            }
        }
    }
}

/// The configuration of `instance`: `<dir>/fdi.toml` and
/// `<dir>/<instance>.toml` where they exist ([`config_dir`]), then
/// `explicit` (which must exist; a plant file adds the `[[motor]]` of
/// `instance`). A file that exists but cannot be read is an error, never
/// skipped.
pub fn load_for(instance: &str, explicit: Option<&Path>) -> Result<ConfigFile, ConfigError> {
    let dir = config_dir();
    let mut c = ConfigFile::empty();
    let layers = [
        Some(Origin::Machine(dir.join("fdi.toml"))),
        Some(Origin::Instance(dir.join(format!("{instance}.toml")))),
        explicit.map(|p| Origin::Given(p.to_owned())),
    ];
    for origin in layers.into_iter().flatten() {
        let path = origin.path().map(Path::to_owned).unwrap_or_default();
        let is_explicit = matches!(origin, Origin::Given(_));
        match std::fs::read_to_string(&path) {
            Ok(text) => c.push(origin, &text, Some(instance))?,
            Err(e) if e.kind() == std::io::ErrorKind::NotFound && !is_explicit => {}
            Err(source) => return Err(ConfigError::Read { path, source }),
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

    /// A table for the resolver's tests: one key of each kind.
    #[derive(Debug, Clone, PartialEq, Serialize, serde::Deserialize, schemars::JsonSchema)]
    #[serde(default, deny_unknown_fields)]
    struct Demo {
        /// baud.
        baud: u32,
        /// period.
        period_ms: u8,
        /// port.
        #[schemars(example = "/dev/ttyUSB0")]
        port: Option<String>,
        /// limit.
        limit: f64,
        /// last.
        last: bool,
        realtime: crate::Realtime,
    }

    impl Default for Demo {
        fn default() -> Self {
            Self {
                baud: 19200,
                period_ms: 20,
                port: None,
                limit: 1.0,
                last: false,
                realtime: crate::Realtime::default(),
            }
        }
    }

    impl Table for Demo {
        const NAME: &'static str = "link";

        fn validate(&self) -> Result<(), String> {
            if self.period_ms == 0 { Err("period_ms = 0: give 1–255".into()) } else { Ok(()) }
        }
    }

    #[test]
    fn every_key_says_which_of_the_five_layers_and_the_flags_set_it() {
        let dir = std::env::temp_dir().join(format!("fdi-layers-{}", std::process::id()));
        std::fs::create_dir_all(&dir).unwrap();
        let machine = dir.join("fdi.toml");
        let mine = dir.join("pump1.toml");
        let given = dir.join("plant.toml");
        std::fs::write(&machine, "[link]\nbaud = 9600\nperiod_ms = 10\nlimit = 2.0\n").unwrap();
        std::fs::write(&mine, "[link]\nperiod_ms = 25\nlimit = 3.0\n").unwrap();
        std::fs::write(
            &given,
            "[link]\nlimit = 4.0\n[link.realtime]\ncpu = 1\n[[motor]]\ninstance = \"pump1\"\nport = \"/dev/ttyS1\"\n[motor.link]\nlast = true\n",
        )
        .unwrap();
        let mut c = ConfigFile::empty();
        c.push(
            Origin::Machine(machine.clone()),
            &std::fs::read_to_string(&machine).unwrap(),
            Some("pump1"),
        )
        .unwrap();
        c.push(
            Origin::Instance(mine.clone()),
            &std::fs::read_to_string(&mine).unwrap(),
            Some("pump1"),
        )
        .unwrap();
        c.push(
            Origin::Given(given.clone()),
            &std::fs::read_to_string(&given).unwrap(),
            Some("pump1"),
        )
        .unwrap();
        c.set_flag("link", "baud", 38400, "--baud");
        let sut: Vec<(String, String, String)> = c
            .effective::<Demo>()
            .unwrap()
            .into_iter()
            .map(|s| {
                (s.key, s.value.map_or("(unset)".into(), |v| v.to_string()), s.origin.to_string())
            })
            .collect();
        let plant = format!("{} [[motor]] pump1", given.display());
        let want = [
            ("link.baud", "38400", "flag --baud".to_owned()),
            ("link.period_ms", "25", mine.display().to_string()),
            ("link.port", "\"/dev/ttyS1\"", plant.clone()),
            ("link.limit", "4.0", format!("--config {}", given.display())),
            ("link.last", "true", plant),
            ("link.realtime.cpu", "1", format!("--config {}", given.display())),
            ("link.realtime.fifo_priority", "(unset)", "default".to_owned()),
            ("link.realtime.mlockall", "false", "default".to_owned()),
        ];
        let want: Vec<(String, String, String)> =
            want.into_iter().map(|(k, v, o)| (k.to_owned(), v.to_owned(), o)).collect();
        assert_eq!(sut, want);
        // the machine's file set period_ms too, but lost to the instance's
        assert_eq!(c.origin_of(&["link", "period_ms"]), Origin::Instance(mine.clone()));
        let files: Vec<_> = c.files().collect();
        assert_eq!(files, [machine.as_path(), mine.as_path(), given.as_path()]);
        std::fs::remove_dir_all(&dir).unwrap();
    }

    #[test]
    fn get_names_the_layer_of_a_bad_key_a_bad_value_and_a_failed_check() {
        let c = ConfigFile::parse(Path::new("a.toml"), "[link]\nbuad = 1\n").unwrap();
        let e = c.get::<Demo>().unwrap_err().to_string();
        assert!(e.starts_with("config file a.toml: [link]: unknown field `buad`"), "{e}");
        let c = ConfigFile::parse(Path::new("a.toml"), "[link]\nperiod_ms = 0\n").unwrap();
        let e = c.get::<Demo>().unwrap_err().to_string();
        assert_eq!(e, "config file a.toml: [link] period_ms = 0: give 1–255");
        let mut c = ConfigFile::empty();
        c.set_flag("link", "baud", "fast", "--baud");
        let e = c.get::<Demo>().unwrap_err().to_string();
        assert!(e.starts_with("flag --baud: [link]:"), "{e}");
        // a failed check names the layer that set the key, not a later one
        let mut c = ConfigFile::parse(Path::new("a.toml"), "[link]\nperiod_ms = 0\n").unwrap();
        c.set_flag("link", "baud", 9600, "--baud");
        let e = c.get::<Demo>().unwrap_err().to_string();
        assert_eq!(e, "config file a.toml: [link] period_ms = 0: give 1–255");
        let c = ConfigFile::empty();
        assert_eq!(c.get::<Demo>().unwrap(), Demo::default());
    }
}
