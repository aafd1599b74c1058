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
//! | `[scaling]` | acquisition | raw code → physical units ([`crate::Scaling`]) |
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
    &["link", "scaling", "motor", "estimator", "classifier", "board_sim", "storage"];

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

    /// Adds one more file on top: its keys win over the ones before.
    fn push(&mut self, path: &Path, text: &str) -> Result<(), ConfigError> {
        let root: toml::Table = text.parse().map_err(|e: toml::de::Error| {
            ConfigError::Invalid { path: path.to_owned(), message: one_line(&e.to_string()) }
        })?;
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
        let default = crate::protocol::DEFAULT_PERIOD_MS;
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
            Ok(text) => c.push(path, &text)?,
            Err(e) if e.kind() == std::io::ErrorKind::NotFound && !is_explicit => {}
            Err(source) => return Err(ConfigError::Read { path: path.to_owned(), source }),
        }
    }
    Ok(c)
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::Scaling;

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

    #[test]
    fn malformed_toml_is_one_line() {
        let e = ConfigFile::parse(Path::new("x.toml"), "[link\nbaud = ").unwrap_err().to_string();
        assert!(e.starts_with("config file x.toml:"), "{e}");
        assert!(!e.contains('\n'), "{e}");
    }
}
