//! The `[mqtt]` table ([`MqttTable`]) and what it resolves to
//! ([`Settings`], by [`resolve`]).
//!
//! ```toml
//! [mqtt]
//! host = "broker.plant.example"   # without it there is no plant link
//! tls_ca = "ca.pem"               # the broker's CA (PEM); TLS is the default
//! tls_cert = "client.pem"         # client certificate (PEM), with tls_key
//! tls_key = "client.key"          # its private key (PEM), not readable by others
//! username = "fdi"                # MQTT user name
//! password_file = "mqtt.pass"     # its password: the file's first line, not readable by others
//! ```
//!
//! A relative path is relative to the directory of the last config file
//! read (as the classifier's model is). Every check that needs no network
//! is made before the process starts anything ([`resolve`], then
//! [`crate::Connect::prepare`] reads the files).

use std::path::{Path, PathBuf};
use std::time::Duration;

use runtime::ConfigFile;
use runtime::config::Table;
use serde::{Deserialize, Serialize};

/// The plant link (MQTT). Read by plant-link only. Without a host it is off
/// (the unit exits at once); with one, the instance publishes its state,
/// events and online/offline to this broker. TLS unless plain = true.
#[derive(Debug, Clone, PartialEq, Eq, Serialize, Deserialize, schemars::JsonSchema)]
#[serde(default, deny_unknown_fields)]
pub struct MqttTable {
    /// broker host name or address; unset: no plant link.
    #[schemars(example = "broker.plant.local")]
    pub host: Option<String>,
    /// broker TCP port; unset: the standard one, 8883 with TLS, 1883 with
    /// plain = true.
    #[schemars(example = 8883)]
    pub port: Option<u16>,
    /// MQTT client id, unique on the broker; unset: fdi-INSTANCE.
    #[schemars(example = "fdi-motor0")]
    pub client_id: Option<String>,
    /// first topic level: PREFIX/INSTANCE/state, …/events, …/status.
    pub topic_prefix: String,
    /// plain TCP, only when asked for and no tls_ca is given.
    pub plain: bool,
    /// CA certificate(s), PEM, that signed the broker's certificate; TLS
    /// needs it.
    #[schemars(example = "/etc/fdi/mqtt-ca.pem")]
    pub tls_ca: Option<PathBuf>,
    /// client certificate, PEM (leaf first), with tls_key; unset: no client
    /// certificate.
    #[schemars(example = "/etc/fdi/mqtt.pem")]
    pub tls_cert: Option<PathBuf>,
    /// the client certificate's private key, PEM, with tls_cert; not
    /// readable by every user.
    #[schemars(example = "/etc/fdi/mqtt.key")]
    pub tls_key: Option<PathBuf>,
    /// MQTT user name; unset: no login.
    #[schemars(example = &"fdi")]
    pub username: Option<String>,
    /// file whose first line is the password (never on the command line);
    /// root:fdi 0640.
    #[schemars(example = "/etc/fdi/mqtt.pass")]
    pub password_file: Option<PathBuf>,
    /// ms, the state topic at most this often (at once on a change).
    pub state_interval_ms: u64,
    /// events kept on disk while the broker is away; past it the oldest are
    /// dropped and counted.
    pub queue_max_events: usize,
    /// name of each class number, as the plant sees it.
    pub class_names: Vec<String>,
}

impl Default for MqttTable {
    fn default() -> Self {
        Self {
            host: None,
            port: None,
            client_id: None,
            topic_prefix: "fdi".into(),
            plain: false,
            tls_ca: None,
            tls_cert: None,
            tls_key: None,
            username: None,
            password_file: None,
            state_interval_ms: 1000,
            queue_max_events: 10_000,
            class_names: shared::paper::CLASS_NAMES.iter().map(|s| (*s).to_owned()).collect(),
        }
    }
}

/// The standard MQTT port over TLS: `port`'s default with TLS.
pub const TLS_PORT: u16 = 8883;
/// The standard MQTT port over plain TCP: `port`'s default with `plain = true`.
pub const PLAIN_PORT: u16 = 1883;

impl MqttTable {
    /// The host, if the plant link is on: set and not blank.
    pub fn host(&self) -> Option<&str> {
        self.host.as_deref().map(str::trim).filter(|h| !h.is_empty())
    }

    /// The combinations of keys that cannot work, for a table with a host
    /// (without one the plant link is off, and the rest is not used).
    fn check(&self) -> Result<(), String> {
        match (&self.tls_cert, &self.tls_key) {
            (Some(_), None) => {
                return Err("tls_cert needs tls_key (the certificate's private key)".into());
            }
            (None, Some(_)) => return Err("tls_key needs tls_cert (the key's certificate)".into()),
            _ => {}
        }
        match (&self.tls_ca, self.plain) {
            (Some(_), true) => {
                return Err("plain = true and tls_ca are both set: remove one (TLS with tls_ca, or plain TCP)".into());
            }
            (None, false) => {
                return Err("set tls_ca = \"CA.pem\" (the broker's CA) for TLS, or plain = true for plain TCP on purpose".into());
            }
            (None, true) if self.tls_cert.is_some() => {
                return Err(
                    "tls_cert and tls_key need TLS: set tls_ca and remove plain = true".into()
                );
            }
            _ => {}
        }
        if self.port == Some(0) {
            return Err("port = 0: give the broker's port (1–65535)".into());
        }
        if let Some(id) = &self.client_id
            && (id.is_empty() || id.len() > 65_535)
        {
            return Err(format!("client_id {id:?}: give 1–65535 bytes"));
        }
        if bad_topic_level(&self.topic_prefix) {
            return Err(format!(
                "topic_prefix {:?}: give topic levels without + or # and without a leading or trailing /, e.g. \"plant/fdi\"",
                self.topic_prefix
            ));
        }
        if self.password_file.is_some() && self.username.is_none() {
            return Err("password_file needs username".into());
        }
        if self.username.as_deref().is_some_and(str::is_empty) {
            return Err("username is empty: give one or remove the key".into());
        }
        if self.state_interval_ms == 0 {
            return Err("state_interval_ms = 0: give ms ≥ 1, e.g. 1000".into());
        }
        if self.queue_max_events == 0 {
            return Err("queue_max_events = 0: give ≥ 1, e.g. 10000".into());
        }
        Ok(())
    }
}

impl Table for MqttTable {
    const NAME: &'static str = "mqtt";

    fn validate(&self) -> Result<(), String> {
        match self.host() {
            Some(_) => self.check(),
            None => Ok(()),
        }
    }
}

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
}

/// A `[mqtt]` table, or a file it names, that cannot be used: one line
/// naming the file and what to do.
#[derive(Debug, thiserror::Error)]
pub enum SetupError {
    /// The config files themselves (TOML, unknown table or key), or a
    /// combination of `[mqtt]` keys that does not work.
    #[error(transparent)]
    Config(#[from] runtime::ConfigError),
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

fn bad_topic_level(s: &str) -> bool {
    s.is_empty() || s.contains(['+', '#', '\0']) || s.starts_with('/') || s.ends_with('/')
}

/// The plant link of `instance` as `file` configures it: `None` without an
/// `[mqtt] host` (the plant link is off), else its [`Settings`], every
/// combination of keys checked. What plant-link runs on, and what `fdi
/// check` and the launcher check before any process starts; the files the
/// settings name are read by [`crate::Connect::prepare`].
pub fn resolve(file: &ConfigFile, instance: &str) -> Result<Option<Settings>, SetupError> {
    let t: MqttTable = file.get()?;
    let Some(host) = t.host() else { return Ok(None) };
    let base = file.files().last().and_then(Path::parent).map(Path::to_owned);
    let path = |p: &PathBuf| -> PathBuf {
        match &base {
            Some(b) if p.is_relative() => b.join(p),
            _ => std::path::absolute(p).unwrap_or_else(|_| p.clone()),
        }
    };
    // `MqttTable::check` has refused every other combination.
    let security = match &t.tls_ca {
        Some(ca) => Security::Tls {
            ca: path(ca),
            identity: t.tls_cert.as_ref().zip(t.tls_key.as_ref()).map(|(c, k)| (path(c), path(k))),
        },
        None => Security::Plain,
    };
    Ok(Some(Settings {
        instance: instance.to_owned(),
        host: host.to_owned(),
        port: t.port.unwrap_or(if t.plain { PLAIN_PORT } else { TLS_PORT }),
        client_id: t.client_id.clone().unwrap_or_else(|| format!("fdi-{instance}")),
        topics: Topics::new(&t.topic_prefix, instance),
        security,
        username: t.username.clone(),
        password_file: t.password_file.as_ref().map(path),
        state_interval: Duration::from_millis(t.state_interval_ms),
        queue_max_events: t.queue_max_events,
        class_names: t.class_names,
        period_s: f64::from(file.period_ms()?) / 1000.0,
    }))
}

impl Settings {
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

    fn parse(text: &str) -> Result<Option<Settings>, SetupError> {
        let file = ConfigFile::parse_for(Path::new("/etc/fdi/m1.toml"), text, "m1")?;
        resolve(&file, "m1")
    }

    fn ok(text: &str) -> Settings {
        parse(text).unwrap().expect("configured")
    }

    fn err(text: &str) -> String {
        parse(text).unwrap_err().to_string()
    }

    #[test]
    fn tls_defaults_fill_in() {
        let sut = ok("[mqtt]\nhost = \"broker\"\ntls_ca = \"ca.pem\"\n");
        assert_eq!(sut.port, TLS_PORT);
        assert_eq!(sut.client_id, "fdi-m1");
        assert_eq!(sut.topics.state, "fdi/m1/state");
        assert_eq!(sut.topics.events, "fdi/m1/events");
        assert_eq!(sut.topics.status, "fdi/m1/status");
        assert_eq!(sut.security, Security::Tls { ca: "/etc/fdi/ca.pem".into(), identity: None });
        let d = MqttTable::default();
        assert_eq!(sut.state_interval, Duration::from_millis(d.state_interval_ms));
        assert_eq!(sut.queue_max_events, d.queue_max_events);
        assert_eq!(sut.class_names[0], "fault free");
        assert_eq!(sut.period_s, 0.02);
    }

    #[test]
    fn a_client_certificate_is_found_beside_the_file() {
        let sut = ok(
            "[mqtt]\nhost = \"b\"\ntls_ca = \"ca.pem\"\ntls_cert = \"c.pem\"\ntls_key = \"/k/c.key\"\n",
        );
        let identity = Some(("/etc/fdi/c.pem".into(), "/k/c.key".into()));
        assert_eq!(sut.security, Security::Tls { ca: "/etc/fdi/ca.pem".into(), identity });
    }

    #[test]
    fn plain_tcp_on_purpose_takes_port_1883() {
        let sut = ok("[mqtt]\nhost = \"b\"\nplain = true\ntopic_prefix = \"plant/a\"\n");
        assert_eq!((sut.security, sut.port), (Security::Plain, PLAIN_PORT));
        assert_eq!(sut.topics.state, "plant/a/m1/state");
    }

    #[test]
    fn the_frame_period_is_the_links() {
        assert_eq!(
            ok("[mqtt]\nhost = \"b\"\nplain = true\n[link]\nperiod_ms = 10\n").period_s,
            0.01
        );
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
    fn no_host_is_not_configured_and_its_other_keys_are_not_checked() {
        assert!(parse("[mqtt]\nplain = true\n").unwrap().is_none());
        assert!(parse("").unwrap().is_none());
        assert!(parse("[mqtt]\nhost = \" \"\nstate_interval_ms = 0\n").unwrap().is_none());
        assert!(err("[mqtt]\nhots = \"b\"\n").contains("hots"));
    }

    #[test]
    fn bad_combinations_are_refused() {
        let cases = [
            ("tls_ca = \"c\"\nplain = true", "both set"),
            ("tls_ca = \"c\"\ntls_cert = \"x\"", "tls_cert needs tls_key"),
            ("tls_ca = \"c\"\ntls_key = \"x\"", "tls_key needs tls_cert"),
            ("plain = true\ntls_cert = \"x\"\ntls_key = \"y\"", "need TLS"),
            ("plain = true\npassword_file = \"p\"", "password_file needs username"),
            ("plain = true\nusername = \"\"", "username is empty"),
            ("plain = true\nclient_id = \"\"", "client_id"),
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
        assert_eq!(ok(text).client_id, "pump");
    }

    #[test]
    fn the_table_documents_every_key() {
        let doc = runtime::config::schema::TableDoc::of::<MqttTable>();
        assert!(!doc.doc.is_empty());
        for k in &doc.keys {
            assert!(!k.doc.is_empty(), "[mqtt] {} has no doc", k.name);
            assert!(k.default.is_some() || k.example.is_some(), "[mqtt] {}: no example", k.name);
        }
    }
}
