//! The TLS client configuration (rustls with the *ring* provider; no
//! OpenSSL) from the `[mqtt]` files, each checked at start with an error
//! naming the key and the file; and the one line that names a failed
//! handshake.

use std::os::unix::fs::PermissionsExt;
use std::path::Path;
use std::sync::Arc;

use rustls::pki_types::pem::PemObject;
use rustls::pki_types::{CertificateDer, PrivateKeyDer};
use rustls::{ClientConfig, RootCertStore};

use crate::config::SetupError;

fn file_err(key: &'static str, path: &Path, message: impl Into<String>) -> SetupError {
    SetupError::File { key, path: path.to_owned(), message: message.into() }
}

/// Reads `path` for `key`: the error says whether it is missing or unreadable.
pub(crate) fn read(key: &'static str, path: &Path) -> Result<Vec<u8>, SetupError> {
    std::fs::read(path).map_err(|e| io_err(key, path, &e))
}

fn io_err(key: &'static str, path: &Path, e: &std::io::Error) -> SetupError {
    match e.kind() {
        std::io::ErrorKind::NotFound => file_err(key, path, "no such file"),
        std::io::ErrorKind::PermissionDenied => {
            file_err(key, path, "cannot read it (permission denied for this user)")
        }
        _ => file_err(key, path, format!("cannot read it ({e})")),
    }
}

/// Refuses a secret (`password_file`, `tls_key`) that every user may read.
pub(crate) fn check_private(key: &'static str, path: &Path) -> Result<(), SetupError> {
    let meta = std::fs::metadata(path).map_err(|e| io_err(key, path, &e))?;
    if meta.permissions().mode() & 0o004 != 0 {
        return Err(file_err(
            key,
            path,
            format!("is readable by every user: chmod o-r {} (a secret)", path.display()),
        ));
    }
    Ok(())
}

fn certificates(
    key: &'static str,
    path: &Path,
) -> Result<Vec<CertificateDer<'static>>, SetupError> {
    let bytes = read(key, path)?;
    let certs = CertificateDer::pem_slice_iter(&bytes)
        .collect::<Result<Vec<_>, _>>()
        .map_err(|e| file_err(key, path, format!("not a PEM file ({e})")))?;
    if certs.is_empty() {
        return Err(file_err(key, path, "no PEM certificate (BEGIN CERTIFICATE) in it"));
    }
    Ok(certs)
}

/// The client configuration: the broker's certificate must chain to a
/// certificate of `ca`; with `identity` (`tls_cert`, `tls_key`) the client
/// shows that certificate.
pub fn client_config(
    ca: &Path,
    identity: Option<(&Path, &Path)>,
) -> Result<Arc<ClientConfig>, SetupError> {
    let mut roots = RootCertStore::empty();
    for cert in certificates("tls_ca", ca)? {
        roots
            .add(cert)
            .map_err(|e| file_err("tls_ca", ca, format!("not a usable CA certificate ({e})")))?;
    }
    // *ring*: builds with a plain C compiler (aws-lc-rs, rustls's default,
    // wants a much heavier build). rustls deprecates it for lacking
    // post-quantum key exchange, which MQTT brokers do not offer yet.
    #[allow(deprecated)]
    let provider = Arc::new(rustls::crypto::ring::default_provider());
    let builder = ClientConfig::builder_with_provider(provider)
        .with_safe_default_protocol_versions()
        .map_err(|e| file_err("tls_ca", ca, format!("no TLS version available ({e})")))?
        .with_root_certificates(roots);
    let config = match identity {
        None => builder.with_no_client_auth(),
        Some((cert, key)) => {
            let chain = certificates("tls_cert", cert)?;
            check_private("tls_key", key)?;
            let bytes = read("tls_key", key)?;
            let private = PrivateKeyDer::from_pem_slice(&bytes).map_err(|e| {
                file_err(
                    "tls_key",
                    key,
                    format!("no PEM private key (BEGIN … PRIVATE KEY) in it ({e})"),
                )
            })?;
            builder.with_client_auth_cert(chain, private).map_err(|e| match e {
                rustls::Error::InconsistentKeys(_) => file_err(
                    "tls_key",
                    key,
                    format!("is not the key of tls_cert {} (they do not match)", cert.display()),
                ),
                other => file_err("tls_key", key, format!("not a usable private key ({other})")),
            })?
        }
    };
    Ok(Arc::new(config))
}

/// The rustls error inside an error of a TLS connection, if it is one.
pub(crate) fn rustls_error<'a>(
    e: &'a (dyn std::error::Error + 'static),
) -> Option<&'a rustls::Error> {
    let mut cur: Option<&(dyn std::error::Error + 'static)> = Some(e);
    while let Some(err) = cur {
        if let Some(r) = err.downcast_ref::<rustls::Error>() {
            return Some(r);
        }
        if let Some(io) = err.downcast_ref::<std::io::Error>()
            && let Some(inner) = io.get_ref()
            && let Some(r) = inner.downcast_ref::<rustls::Error>()
        {
            return Some(r);
        }
        cur = err.source();
    }
    None
}

/// What a failed handshake means, in words: one line with what to check.
pub(crate) fn describe(e: &rustls::Error, address: &str, ca: &Path) -> String {
    use rustls::{AlertDescription as A, CertificateError as C};
    match e {
        rustls::Error::InvalidCertificate(C::UnknownIssuer | C::BadSignature) => format!(
            "TLS handshake with mqtt host {address} failed: its certificate is not signed by tls_ca {}",
            ca.display()
        ),
        rustls::Error::InvalidCertificate(C::NotValidForName)
        | rustls::Error::InvalidCertificate(C::NotValidForNameContext { .. }) => format!(
            "TLS handshake with mqtt host {address} failed: its certificate is not for that name (set [mqtt] host to a name the certificate lists)"
        ),
        rustls::Error::InvalidCertificate(C::Expired | C::ExpiredContext { .. }) => {
            format!("TLS handshake with mqtt host {address} failed: its certificate has expired")
        }
        rustls::Error::InvalidCertificate(other) => {
            format!("TLS handshake with mqtt host {address} failed: bad certificate ({other:?})")
        }
        rustls::Error::AlertReceived(
            a @ (A::BadCertificate
            | A::UnknownCA
            | A::CertificateRequired
            | A::CertificateUnknown
            | A::AccessDenied
            | A::DecryptError),
        ) => format!(
            "TLS handshake with mqtt host {address} failed: the broker refused our client certificate ({a:?}); check tls_cert and tls_key"
        ),
        rustls::Error::InvalidMessage(_) | rustls::Error::InappropriateHandshakeMessage { .. } => {
            format!(
                "TLS handshake with mqtt host {address} failed: the broker does not speak TLS on that port ({e})"
            )
        }
        other => format!("TLS handshake with mqtt host {address} failed: {other}"),
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn a_missing_ca_file_is_named() {
        let dir = tempfile::tempdir().unwrap();
        let ca = dir.path().join("nope.pem");
        let e = client_config(&ca, None).unwrap_err().to_string();
        assert!(
            e.contains("tls_ca") && e.contains("nope.pem") && e.contains("no such file"),
            "{e}"
        );
    }

    #[test]
    fn a_ca_file_without_a_certificate_is_named() {
        let dir = tempfile::tempdir().unwrap();
        let ca = dir.path().join("ca.pem");
        std::fs::write(&ca, "just text\n").unwrap();
        let e = client_config(&ca, None).unwrap_err().to_string();
        assert!(e.contains("tls_ca") && e.contains("no PEM certificate"), "{e}");
        std::fs::write(&ca, "-----BEGIN CERTIFICATE-----\nnot base64!\n").unwrap();
        let e = client_config(&ca, None).unwrap_err().to_string();
        assert!(e.contains("tls_ca") && e.contains("ca.pem"), "{e}");
    }

    /// A test file, copied so that a key is private whatever the checkout did.
    fn testdata(dir: &Path, name: &str) -> std::path::PathBuf {
        let src = Path::new(env!("CARGO_MANIFEST_DIR")).join("testdata").join(name);
        let dst = dir.join(name);
        std::fs::copy(&src, &dst).unwrap();
        std::fs::set_permissions(&dst, std::fs::Permissions::from_mode(0o600)).unwrap();
        dst
    }

    #[test]
    fn a_ca_and_a_matching_client_identity_are_accepted() {
        let dir = tempfile::tempdir().unwrap();
        let ca = testdata(dir.path(), "ca.pem");
        client_config(&ca, None).unwrap();
        let (cert, key) = (testdata(dir.path(), "client.pem"), testdata(dir.path(), "client.key"));
        client_config(&ca, Some((&cert, &key))).unwrap();
    }

    #[test]
    fn a_key_of_another_certificate_is_named() {
        let dir = tempfile::tempdir().unwrap();
        let ca = testdata(dir.path(), "ca.pem");
        let (cert, key) = (testdata(dir.path(), "client.pem"), testdata(dir.path(), "other.key"));
        let e = client_config(&ca, Some((&cert, &key))).unwrap_err().to_string();
        assert!(e.contains("other.key") && e.contains("is not the key of tls_cert"), "{e}");
        // a certificate where the key should be
        let e = client_config(&ca, Some((&cert, &cert))).unwrap_err().to_string();
        assert!(e.contains("tls_key") && e.contains("no PEM private key"), "{e}");
    }

    #[test]
    fn a_world_readable_secret_is_refused() {
        let dir = tempfile::tempdir().unwrap();
        let f = dir.path().join("k");
        std::fs::write(&f, "x").unwrap();
        std::fs::set_permissions(&f, std::fs::Permissions::from_mode(0o644)).unwrap();
        let e = check_private("tls_key", &f).unwrap_err().to_string();
        assert!(e.contains("chmod o-r"), "{e}");
        std::fs::set_permissions(&f, std::fs::Permissions::from_mode(0o640)).unwrap();
        check_private("tls_key", &f).unwrap();
    }
}
