//! Everything a connection needs, read and checked once at start
//! ([`Connect::prepare`]): the password, the TLS configuration, the host's
//! address; and what a failed connection means ([`classify`]): fatal (a
//! misconfiguration that retrying cannot mend) or transient (retried with
//! backoff).

use std::net::ToSocketAddrs;
use std::time::Duration;

use rumqttc::{ConnectReturnCode, ConnectionError, LastWill, MqttOptions, QoS, Transport};

use crate::config::{Security, Settings, SetupError};

/// The keep-alive: a broker that vanished without a FIN is noticed
/// within about 1.5 × this.
pub const KEEP_ALIVE: Duration = Duration::from_secs(15);
/// Publishes in flight (sent, not yet acknowledged) at most: rumqttc's
/// window, above what the forwarder ever has outstanding.
pub const INFLIGHT: u16 = 100;
/// The payload of the status topic while connected.
pub const ONLINE: &str = "online";
/// The payload of the status topic after a clean stop, and the last will.
pub const OFFLINE: &str = "offline";

/// The connection's options, ready for each new session.
#[derive(Debug, Clone)]
pub struct Connect {
    options: MqttOptions,
    /// `host:port`, for messages.
    pub address: String,
    /// What the messages about a refused login name.
    login: String,
    /// `tls_ca`, for messages about the handshake.
    ca: Option<std::path::PathBuf>,
}

/// The password: the first line of `password_file`, which must not be
/// readable by every user.
pub fn read_password(path: &std::path::Path) -> Result<String, SetupError> {
    crate::tls::check_private("password_file", path)?;
    let bytes = crate::tls::read("password_file", path)?;
    let text = String::from_utf8(bytes).map_err(|_| SetupError::File {
        key: "password_file",
        path: path.to_owned(),
        message: "not UTF-8 text".into(),
    })?;
    let line = text.lines().next().unwrap_or_default().to_owned();
    if line.is_empty() {
        return Err(SetupError::File {
            key: "password_file",
            path: path.to_owned(),
            message: "is empty: its first line is the password".into(),
        });
    }
    Ok(line)
}

impl Connect {
    /// Reads the files `s` names and resolves its host. Any error is one line.
    pub fn prepare(s: &Settings) -> Result<Self, SetupError> {
        let mut options = MqttOptions::new(&s.client_id, &s.host, s.port);
        options
            .set_keep_alive(KEEP_ALIVE)
            .set_clean_session(true)
            .set_inflight(INFLIGHT)
            .set_last_will(LastWill::new(&s.topics.status, OFFLINE, QoS::AtLeastOnce, true));
        let mut login = format!("client_id {}", s.client_id);
        if let Some(user) = &s.username {
            let password = match &s.password_file {
                Some(p) => read_password(p)?,
                None => String::new(),
            };
            login = format!("user {user}");
            if let Some(p) = &s.password_file {
                login.push_str(&format!(", password_file {}", p.display()));
            }
            options.set_credentials(user, password);
        }
        let ca = match &s.security {
            Security::Plain => {
                options.set_transport(Transport::Tcp);
                None
            }
            Security::Tls { ca, identity } => {
                let config = crate::tls::client_config(
                    ca,
                    identity.as_ref().map(|(c, k)| (c.as_path(), k.as_path())),
                )?;
                options.set_transport(Transport::tls_with_config(
                    rumqttc::TlsConfiguration::Rustls(config),
                ));
                Some(ca.clone())
            }
        };
        resolve(&s.host, s.port)?;
        Ok(Self { options, address: s.address(), login, ca })
    }

    /// The options of a new session.
    pub fn options(&self) -> MqttOptions {
        self.options.clone()
    }
}

/// Checks that `host` resolves: "cannot resolve mqtt host X" otherwise.
pub fn resolve(host: &str, port: u16) -> Result<(), SetupError> {
    match (host, port).to_socket_addrs() {
        Ok(addrs) if addrs.len() > 0 => Ok(()),
        Ok(_) => Err(SetupError::Resolve { host: host.to_owned(), reason: "no address".into() }),
        Err(e) => Err(SetupError::Resolve { host: host.to_owned(), reason: e.to_string() }),
    }
}

/// A failed connection, in words.
#[derive(Debug, Clone, PartialEq, Eq)]
pub enum Failure {
    /// Retrying cannot help (a refused login, an untrusted certificate):
    /// the process stops with this line.
    Fatal(String),
    /// The network or the broker is away: retried with backoff. `kind`
    /// tells one failure from another, so that only a change is logged.
    Transient {
        /// A short key of the kind of failure.
        kind: &'static str,
        /// The line to log.
        line: String,
    },
}

/// What `e` means for the connection described by `c`.
pub fn classify(e: &ConnectionError, c: &Connect) -> Failure {
    let a = &c.address;
    let transient = |kind, line| Failure::Transient { kind, line };
    match e {
        ConnectionError::ConnectionRefused(code) => match code {
            ConnectReturnCode::BadUserNamePassword => Failure::Fatal(format!(
                "mqtt host {a} refused the login: bad user name or password ({}); check [mqtt] username and password_file",
                c.login
            )),
            ConnectReturnCode::NotAuthorized => Failure::Fatal(format!(
                "mqtt host {a} refused the login: not authorized, a wrong password or a user without access ({}); check [mqtt] username, password_file and the broker's users",
                c.login
            )),
            ConnectReturnCode::BadClientId => Failure::Fatal(format!(
                "mqtt host {a} refused client_id: set [mqtt] client_id to one the broker accepts ({})",
                c.login
            )),
            ConnectReturnCode::RefusedProtocolVersion => Failure::Fatal(format!(
                "mqtt host {a} refused MQTT 3.1.1: the broker must accept MQTT 3.1.1"
            )),
            ConnectReturnCode::ServiceUnavailable | ConnectReturnCode::Success => transient(
                "unavailable",
                format!("mqtt host {a} is up but refuses service for now; retrying"),
            ),
        },
        ConnectionError::NetworkTimeout => {
            transient("timeout", format!("no answer from mqtt host {a}; retrying"))
        }
        _ => {
            if let Some(r) = crate::tls::rustls_error(e) {
                let ca = c.ca.clone().unwrap_or_default();
                return Failure::Fatal(crate::tls::describe(r, a, &ca));
            }
            match io_error(e) {
                Some(io) => match io.kind() {
                    std::io::ErrorKind::ConnectionRefused => transient(
                        "refused",
                        format!(
                            "mqtt host {a} refused the connection (no broker listening?); retrying"
                        ),
                    ),
                    std::io::ErrorKind::HostUnreachable
                    | std::io::ErrorKind::NetworkUnreachable => transient(
                        "unreachable",
                        format!("mqtt host {a} is unreachable ({io}); retrying"),
                    ),
                    _ if io.to_string().contains("lookup") => transient(
                        "resolve",
                        format!("cannot resolve mqtt host {} now ({io}); retrying", host_of(a)),
                    ),
                    _ => transient(
                        "lost",
                        format!("connection to mqtt host {a} lost ({io}); reconnecting"),
                    ),
                },
                None => transient(
                    "lost",
                    format!("connection to mqtt host {a} lost ({e}); reconnecting"),
                ),
            }
        }
    }
}

fn host_of(address: &str) -> &str {
    address.rsplit_once(':').map_or(address, |(h, _)| h)
}

fn io_error(e: &ConnectionError) -> Option<&std::io::Error> {
    match e {
        ConnectionError::Io(io) => Some(io),
        ConnectionError::Tls(rumqttc::TlsError::Io(io)) => Some(io),
        _ => None,
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    /// Settings of a plain-TCP broker on 127.0.0.1 with the `[mqtt]` keys `extra`.
    fn settings(extra: &str) -> Settings {
        let text = format!("[mqtt]\nhost = \"127.0.0.1\"\nplain = true\n{extra}");
        let file = runtime::ConfigFile::parse(std::path::Path::new("x.toml"), &text).unwrap();
        crate::config::resolve(&file, "m1").unwrap().unwrap()
    }

    #[test]
    fn a_refused_login_is_fatal_and_names_the_user() {
        let c = Connect::prepare(&settings("username = \"fdi\"\n")).unwrap();
        let f = classify(
            &ConnectionError::ConnectionRefused(ConnectReturnCode::BadUserNamePassword),
            &c,
        );
        match f {
            Failure::Fatal(l) => {
                assert!(l.contains("bad user name or password") && l.contains("user fdi"), "{l}")
            }
            other => panic!("{other:?}"),
        }
    }

    #[test]
    fn a_refused_connection_is_transient() {
        let c = Connect::prepare(&settings("")).unwrap();
        let e = ConnectionError::Io(std::io::Error::from(std::io::ErrorKind::ConnectionRefused));
        assert!(matches!(classify(&e, &c), Failure::Transient { kind: "refused", .. }));
        assert!(matches!(
            classify(&ConnectionError::NetworkTimeout, &c),
            Failure::Transient { .. }
        ));
    }

    #[test]
    fn an_untrusted_certificate_is_fatal() {
        let c = Connect::prepare(&settings("")).unwrap();
        let r = rustls::Error::InvalidCertificate(rustls::CertificateError::UnknownIssuer);
        let e = ConnectionError::Tls(rumqttc::TlsError::Io(std::io::Error::new(
            std::io::ErrorKind::InvalidData,
            r,
        )));
        match classify(&e, &c) {
            Failure::Fatal(l) => assert!(l.contains("not signed by tls_ca"), "{l}"),
            other => panic!("{other:?}"),
        }
    }

    #[test]
    fn password_file_is_read_and_checked() {
        use std::os::unix::fs::PermissionsExt;
        let dir = tempfile::tempdir().unwrap();
        let p = dir.path().join("pass");
        let e = read_password(&p).unwrap_err().to_string();
        assert!(e.contains("password_file") && e.contains("no such file"), "{e}");
        std::fs::write(&p, "s3cret\nignored\n").unwrap();
        std::fs::set_permissions(&p, std::fs::Permissions::from_mode(0o644)).unwrap();
        assert!(read_password(&p).unwrap_err().to_string().contains("chmod o-r"));
        std::fs::set_permissions(&p, std::fs::Permissions::from_mode(0o600)).unwrap();
        assert_eq!(read_password(&p).unwrap(), "s3cret");
        std::fs::write(&p, "").unwrap();
        assert!(read_password(&p).unwrap_err().to_string().contains("empty"));
    }
}
