//! The one configuration file (TOML) of an FDI installation.
//!
//! Each process reads its own tables from the same file and ignores the
//! others; a top-level key no process knows is an error here, so a typo in a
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

/// A parsed config file; tables are taken out with [`ConfigFile::table`].
#[derive(Debug, Clone, Default)]
pub struct ConfigFile {
    path: PathBuf,
    root: toml::Table,
}

fn one_line(s: &str) -> String {
    s.split_whitespace().collect::<Vec<_>>().join(" ")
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
        Ok(Self { path: path.to_owned(), root })
    }

    /// An empty file: every table takes its defaults.
    pub fn empty() -> Self {
        Self::default()
    }

    /// Table `name` as `T`; `T::default()` where the file has no such table.
    pub fn table<T: DeserializeOwned + Default>(&self, name: &str) -> Result<T, ConfigError> {
        match self.root.get(name) {
            None => Ok(T::default()),
            Some(v) => v.clone().try_into().map_err(|e: toml::de::Error| ConfigError::Invalid {
                path: self.path.clone(),
                message: format!("[{name}]: {}", one_line(e.message())),
            }),
        }
    }
}

impl ConfigFile {
    /// The `[storage]` table, checked ([`crate::StorageConfig::validate`]).
    pub fn storage(&self) -> Result<crate::StorageConfig, ConfigError> {
        let s: crate::StorageConfig = self.table("storage")?;
        s.validate().map_err(|e| ConfigError::Invalid {
            path: self.path.clone(),
            message: e.to_string(),
        })?;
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
                        path: self.path.clone(),
                        message: format!("[link]: {}", one_line(e.message())),
                    })?;
                Ok(p.period_ms.filter(|&p| p > 0).unwrap_or(default))
            }
        }
    }
}

/// Loads `path` if given, else an empty config.
pub fn load_optional(path: Option<&Path>) -> Result<ConfigFile, ConfigError> {
    match path {
        Some(p) => ConfigFile::load(p),
        None => Ok(ConfigFile::empty()),
    }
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
    fn malformed_toml_is_one_line() {
        let e = ConfigFile::parse(Path::new("x.toml"), "[link\nbaud = ").unwrap_err().to_string();
        assert!(e.starts_with("config file x.toml:"), "{e}");
        assert!(!e.contains('\n'), "{e}");
    }
}
