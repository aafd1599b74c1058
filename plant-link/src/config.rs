//! The `[mqtt]` table and what it resolves to ([`Settings`]).
//!
//! ```toml
//! [mqtt]
//! host = "broker.plant.example"   # required: without it there is no plant link
//! port = 8883                     # default 8883 with TLS, 1883 with plain = true
//! client_id = "fdi-motor0"        # default fdi-<instance>
//! topic_prefix = "fdi"            # topics <prefix>/<instance>/{state,events,status}
//! tls_ca = "ca.pem"               # the broker's CA (PEM); TLS is the default
//! tls_cert = "client.pem"         # client certificate (PEM), with tls_key
//! tls_key = "client.key"          # its private key (PEM), not readable by others
//! username = "fdi"                # MQTT user name
//! password_file = "mqtt.pass"     # its password: the file's first line, not readable by others
//! plain = false                   # true: plain TCP without tls_ca, on purpose only
//! state_interval_ms = 1000        # the state topic at most this often (and at once on a change)
//! queue_max_events = 10000        # events kept on disk while the broker is away
//! class_names = ["fault free", …] # names of the classes; default the paper's (Table 2)
//! ```
//!
//! A relative path is relative to the directory of the last config file
//! read (as the classifier's model is). Every check that needs no network
//! is made before the process starts anything ([`Settings::resolve`],
//! then [`crate::tls`] and [`crate::credentials`] read the files).

use std::path::{Path, PathBuf};
use std::time::Duration;

use runtime::ConfigFile;
use serde::Deserialize;

/// The `[mqtt]` table as written (every key optional; unknown keys are errors).
#[derive(Debug, Clone, Default, PartialEq, Eq, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct MqttTable {
    /// Broker host name or address. Without it the plant link is off.
    pub host: Option<String>,
    /// Broker port. By default 8883 (TLS), 1883 with `plain = true`.
    pub port: Option<u16>,
    /// MQTT client id. By default `fdi-<instance>`.
    pub client_id: Option<String>,
    /// First topic level. By default `fdi`.
    pub topic_prefix: Option<String>,
    /// Plain TCP instead of TLS: must be asked for (`plain = true`) when
    /// there is no `tls_ca`. By default false.
    pub plain: Option<bool>,
    /// The CA certificate(s) that signed the broker's certificate (PEM).
    pub tls_ca: Option<PathBuf>,
    /// The client certificate (PEM, leaf first), with `tls_key`.
    pub tls_cert: Option<PathBuf>,
    /// The client certificate's private key (PEM), with `tls_cert`.
    pub tls_key: Option<PathBuf>,
    /// MQTT user name.
    pub username: Option<String>,
    /// File whose first line is the MQTT password (never on the command line).
    pub password_file: Option<PathBuf>,
    /// The state topic at most this often (ms). By default 1000.
    pub state_interval_ms: Option<u64>,
    /// Events kept in the on-disk queue at most; past it the oldest are
    /// dropped and counted. By default 10000.
    pub queue_max_events: Option<usize>,
    /// The name of each class number. By default the paper's (Table 2).
    pub class_names: Option<Vec<String>>,
}

/// Default `state_interval_ms`.
pub const DEFAULT_STATE_INTERVAL_MS: u64 = 1000;
/// Default `queue_max_events`.
pub const DEFAULT_QUEUE_MAX_EVENTS: usize = 10_000;
/// Default `topic_prefix`.
pub const DEFAULT_TOPIC_PREFIX: &str = "fdi";
/// Default port with TLS.
pub const TLS_PORT: u16 = 8883;
/// Default port with `plain = true`.
pub const PLAIN_PORT: u16 = 1883;

/// How the connection to the broker is made.
#[derive(Debug, Clone, PartialEq, Eq)]
pub enum Security {
    /// Plain TCP (`plain = true`).
    Plain,
    /// TLS, the broker checked against `ca`, with a client certificate if given.
    Tls {
        /// `tls_ca`.
        ca: PathBuf,
        /// `tls_cert` and `tls_key`.
        identity: Option<(PathBuf, PathBuf)>,
    },
}

/// The topics of one instance.
#[derive(Debug, Clone, PartialEq, Eq)]
pub struct Topics {
    /// `<prefix>/<instance>/state`: retained, the latest state.
    pub state: String,
    /// `<prefix>/<instance>/events`: one message per change.
    pub events: String,
    /// `<prefix>/<instance>/status`: retained `online`, or `offline` (the last will).
    pub status: String,
}

impl Topics {
    /// The topics of `instance` under `prefix`.
    pub fn new(prefix: &str, instance: &str) -> Self {
        let t = |leaf: &str| format!("{prefix}/{instance}/{leaf}");
        Self { state: t("state"), events: t("events"), status: t("status") }
    }
}

/// The `[mqtt]` table resolved: defaults filled in, paths absolute, every
/// combination checked.
#[derive(Debug, Clone, PartialEq)]
pub struct Settings {
    /// The instance.
    pub instance: String,
    /// Broker host.
    pub host: String,
    /// Broker port.
    pub port: u16,
    /// MQTT client id.
    pub client_id: String,
    /// The instance's topics.
    pub topics: Topics,
    /// TLS or plain.
    pub security: Security,
    /// MQTT user name, if any.
    pub username: Option<String>,
    /// The password's file, if any.
    pub password_file: Option<PathBuf>,
    /// The state topic at most this often.
    pub state_interval: Duration,
    /// Bound of the on-disk event queue.
    pub queue_max_events: usize,
    /// Class number → name.
    pub class_names: Vec<String>,
    /// The frame period (s), from `[link] period_ms`: motor time = seq × period.
    pub period_s: f64,
    /// The config file named in errors (the last one read), if any.
    pub file: Option<PathBuf>,
}

/// A `[mqtt]` table, or a file it names, that cannot be used: one line
/// naming the file and what to do.
#[derive(Debug, thiserror::Error)]
pub enum SetupError {
    /// The config files themselves (TOML, unknown table or key).
    #[error(transparent)]
    Config(#[from] runtime::ConfigError),
    /// A combination of keys that does not work.
    #[error("[mqtt] in {file}: {message}")]
    Invalid {
        /// The config file (or `the configuration` when none was read).
        file: String,
        /// What is wrong and what to set.
        message: String,
    },
    /// No `[mqtt] host`: there is nothing to connect to.
    #[error(
        "no [mqtt] host in {files}: set host = \"BROKER\" in [mqtt] to link this instance to the plant"
    )]
    NotConfigured {
        /// The files read.
        files: String,
    },
    /// A file named by a key (`tls_ca`, `tls_cert`, `tls_key`, `password_file`).
    #[error("[mqtt] {key} {path}: {message}")]
    File {
        /// The key.
        key: &'static str,
        /// The file.
        path: PathBuf,
        /// What is wrong with it and what to do.
        message: String,
    },
    /// The host name does not resolve.
    #[error("cannot resolve mqtt host {host} ({reason}); check [mqtt] host and the DNS")]
    Resolve {
        /// `[mqtt] host`.
        host: String,
        /// The resolver's message.
        reason: String,
    },
}

/// The `[mqtt]` table of `file`.
pub fn table(file: &ConfigFile) -> Result<MqttTable, runtime::ConfigError> {
    file.table("mqtt")
}

/// Whether `file` links its instance to the plant (`[mqtt] host` is set):
/// what the launcher asks before it starts a plant-link.
pub fn is_configured(file: &ConfigFile) -> Result<bool, runtime::ConfigError> {
    Ok(table(file)?.host.is_some_and(|h| !h.trim().is_empty()))
}

fn bad_topic_level(s: &str) -> bool {
    s.is_empty() || s.contains(['+', '#', '\0']) || s.starts_with('/') || s.ends_with('/')
}

impl Settings {
    /// Resolves the `[mqtt]` table of `instance` from `file`.
    pub fn resolve(instance: &str, file: &ConfigFile) -> Result<Self, SetupError> {
        let t = table(file)?;
        let last = file.files().last().map(Path::to_owned);
        let base = last.as_deref().and_then(Path::parent).map(Path::to_owned);
        let mut s = Self::from_table(instance, &t, last, base.as_deref())?;
        s.period_s = f64::from(file.period_ms()?) / 1000.0;
        Ok(s)
    }

    /// As [`Settings::resolve`], from the table itself: `file` names the
    /// config file in errors, `base` is where relative paths start.
    pub fn from_table(
        instance: &str,
        t: &MqttTable,
        file: Option<PathBuf>,
        base: Option<&Path>,
    ) -> Result<Self, SetupError> {
        let file_name = file
            .as_ref()
            .map_or_else(|| "the configuration".to_owned(), |p| p.display().to_string());
        let invalid = |message: String| SetupError::Invalid { file: file_name.clone(), message };
        let host = match t.host.as_deref().map(str::trim) {
            Some(h) if !h.is_empty() => h.to_owned(),
            _ => return Err(SetupError::NotConfigured { files: file_name.clone() }),
        };
        let path = |p: &PathBuf| -> PathBuf {
            match base {
                Some(b) if p.is_relative() => b.join(p),
                _ => std::path::absolute(p).unwrap_or_else(|_| p.clone()),
            }
        };
        let plain = t.plain.unwrap_or(false);
        let identity = match (&t.tls_cert, &t.tls_key) {
            (Some(c), Some(k)) => Some((path(c), path(k))),
            (None, None) => None,
            (Some(_), None) => {
                return Err(invalid(
                    "tls_cert needs tls_key (the certificate's private key)".into(),
                ));
            }
            (None, Some(_)) => {
                return Err(invalid("tls_key needs tls_cert (the key's certificate)".into()));
            }
        };
        let security = match (&t.tls_ca, plain) {
            (Some(_), true) => {
                return Err(invalid(
                    "plain = true and tls_ca are both set: remove one (TLS with tls_ca, or plain TCP)"
                        .into(),
                ));
            }
            (Some(ca), false) => Security::Tls { ca: path(ca), identity },
            (None, false) => {
                return Err(invalid(
                    "set tls_ca = \"CA.pem\" (the broker's CA) for TLS, or plain = true for plain TCP on purpose"
                        .into(),
                ));
            }
            (None, true) => {
                if identity.is_some() {
                    return Err(invalid(
                        "tls_cert and tls_key need TLS: set tls_ca and remove plain = true".into(),
                    ));
                }
                Security::Plain
            }
        };
        let port = t.port.unwrap_or(if plain { PLAIN_PORT } else { TLS_PORT });
        if port == 0 {
            return Err(invalid("port = 0: give the broker's port (1–65535)".into()));
        }
        let client_id = t.client_id.clone().unwrap_or_else(|| format!("fdi-{instance}"));
        if client_id.is_empty() || client_id.len() > 65_535 {
            return Err(invalid(format!("client_id {client_id:?}: give 1–65535 bytes")));
        }
        let prefix = t.topic_prefix.clone().unwrap_or_else(|| DEFAULT_TOPIC_PREFIX.to_owned());
        if bad_topic_level(&prefix) {
            return Err(invalid(format!(
                "topic_prefix {prefix:?}: give topic levels without + or # and without a leading or trailing /, e.g. \"plant/fdi\""
            )));
        }
        if t.password_file.is_some() && t.username.is_none() {
            return Err(invalid("password_file needs username".into()));
        }
        if t.username.as_deref().is_some_and(str::is_empty) {
            return Err(invalid("username is empty: give one or remove the key".into()));
        }
        let state_interval_ms = t.state_interval_ms.unwrap_or(DEFAULT_STATE_INTERVAL_MS);
        if state_interval_ms == 0 {
            return Err(invalid("state_interval_ms = 0: give ms ≥ 1, e.g. 1000".into()));
        }
        let queue_max_events = t.queue_max_events.unwrap_or(DEFAULT_QUEUE_MAX_EVENTS);
        if queue_max_events == 0 {
            return Err(invalid("queue_max_events = 0: give ≥ 1, e.g. 10000".into()));
        }
        let class_names = t.class_names.clone().unwrap_or_else(|| {
            shared::paper::CLASS_NAMES.iter().map(|s| (*s).to_owned()).collect()
        });
        Ok(Self {
            instance: instance.to_owned(),
            host,
            port,
            client_id,
            topics: Topics::new(&prefix, instance),
            security,
            username: t.username.clone(),
            password_file: t.password_file.as_ref().map(path),
            state_interval: Duration::from_millis(state_interval_ms),
            queue_max_events,
            class_names,
            period_s: f64::from(shared::protocol::DEFAULT_PERIOD_MS) / 1000.0,
            file,
        })
    }

    /// `host:port`, for messages.
    pub fn address(&self) -> String {
        if self.host.contains(':') {
            format!("[{}]:{}", self.host, self.port)
        } else {
            format!("{}:{}", self.host, self.port)
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    fn parse(text: &str) -> Result<Settings, SetupError> {
        let file = ConfigFile::parse_for(Path::new("/etc/fdi/m1.toml"), text, "m1")?;
        Settings::resolve("m1", &file)
    }

    fn err(text: &str) -> String {
        parse(text).unwrap_err().to_string()
    }

    #[test]
    fn tls_defaults_fill_in() {
        let sut = parse("[mqtt]\nhost = \"broker\"\ntls_ca = \"ca.pem\"\n").unwrap();
        assert_eq!(sut.port, TLS_PORT);
        assert_eq!(sut.client_id, "fdi-m1");
        assert_eq!(sut.topics.state, "fdi/m1/state");
        assert_eq!(sut.topics.events, "fdi/m1/events");
        assert_eq!(sut.topics.status, "fdi/m1/status");
        assert_eq!(sut.security, Security::Tls { ca: "/etc/fdi/ca.pem".into(), identity: None });
        assert_eq!(sut.state_interval, Duration::from_millis(DEFAULT_STATE_INTERVAL_MS));
        assert_eq!(sut.queue_max_events, DEFAULT_QUEUE_MAX_EVENTS);
        assert_eq!(sut.class_names[0], "fault free");
        assert_eq!(sut.period_s, 0.02);
    }

    #[test]
    fn plain_tcp_on_purpose_takes_port_1883() {
        let sut =
            parse("[mqtt]\nhost = \"b\"\nplain = true\ntopic_prefix = \"plant/a\"\n").unwrap();
        assert_eq!((sut.security, sut.port), (Security::Plain, PLAIN_PORT));
        assert_eq!(sut.topics.state, "plant/a/m1/state");
    }

    #[test]
    fn no_tls_ca_without_plain_is_one_line_naming_the_file_and_the_fix() {
        let e = err("[mqtt]\nhost = \"b\"\n");
        assert!(
            e.contains("/etc/fdi/m1.toml") && e.contains("tls_ca") && e.contains("plain = true")
        );
        assert!(!e.contains('\n'), "{e}");
    }

    #[test]
    fn unknown_key_is_named() {
        let e = err("[mqtt]\nhost = \"b\"\nplain = true\npasword_file = \"x\"\n");
        assert!(e.contains("pasword_file") && e.contains("[mqtt]"), "{e}");
    }

    #[test]
    fn no_host_is_not_configured() {
        let file = ConfigFile::parse(Path::new("x.toml"), "[mqtt]\nplain = true\n").unwrap();
        assert!(!is_configured(&file).unwrap());
        assert!(!is_configured(&ConfigFile::empty()).unwrap());
        assert!(err("[mqtt]\nplain = true\n").contains("no [mqtt] host"));
        let file = ConfigFile::parse(Path::new("x.toml"), "[mqtt]\nhost = \"b\"\n").unwrap();
        assert!(is_configured(&file).unwrap());
    }

    #[test]
    fn bad_combinations_are_refused() {
        let cases = [
            ("tls_ca = \"c\"\nplain = true", "both set"),
            ("tls_ca = \"c\"\ntls_cert = \"x\"", "tls_cert needs tls_key"),
            ("tls_ca = \"c\"\ntls_key = \"x\"", "tls_key needs tls_cert"),
            ("plain = true\ntls_cert = \"x\"\ntls_key = \"y\"", "need TLS"),
            ("plain = true\npassword_file = \"p\"", "password_file needs username"),
            ("plain = true\nstate_interval_ms = 0", "state_interval_ms"),
            ("plain = true\nqueue_max_events = 0", "queue_max_events"),
            ("plain = true\ntopic_prefix = \"a/#\"", "topic_prefix"),
            ("plain = true\ntopic_prefix = \"a/\"", "topic_prefix"),
            ("plain = true\nport = 0", "port = 0"),
        ];
        for (keys, want) in cases {
            let e = err(&format!("[mqtt]\nhost = \"b\"\n{keys}\n"));
            assert!(e.contains(want) && e.contains("/etc/fdi/m1.toml"), "{keys}: {e}");
        }
    }

    #[test]
    fn a_motor_of_a_plant_file_can_override_the_table() {
        let text = "[mqtt]\nhost = \"b\"\nplain = true\n[[motor]]\ninstance = \"m1\"\n[motor.mqtt]\nclient_id = \"pump\"\n";
        assert_eq!(parse(text).unwrap().client_id, "pump");
    }
}
