//! The classifier's warm state: the class it reported last, saved in the
//! instance's state directory (`classifier.state`) whenever that class
//! changes, so that a restart reports it again at the first estimate that
//! agrees with it instead of after the hysteresis hold.
//!
//! ```text
//! fdi-classifier-state v1
//! instance motor0
//! model 5f0c2a9e1b7d3c44
//! reported 1
//! fnv1a64 8c3f0a1b2c3d4e5f
//! ```
//!
//! `model` is the FNV-1a 64 of the model's TOML ([`model_identity`]): a
//! state made with another model, or for another instance, is not used
//! (one warning, a cold start). Written atomically
//! ([`runtime::storage::write_atomic`]) by the log thread.

use std::fmt::Write as _;
use std::path::Path;

use runtime::storage::fnv1a64;
use shared::CLASS_NONE;

use crate::model::Model;

const MAGIC: &str = "fdi-classifier-state v1";

/// Longest instance name (see `shared::ipc::validate_instance`).
const MAX_INSTANCE: usize = 64;

/// The identity of a model: FNV-1a 64 of its TOML.
pub fn model_identity(model: &Model) -> u64 {
    fnv1a64(model.to_toml().as_bytes())
}

/// What is saved. Plain data (the instance inline), so that it can be
/// queued without allocating.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub struct WarmState {
    instance: [u8; MAX_INSTANCE],
    instance_len: u8,
    /// [`model_identity`] of the model.
    pub model: u64,
    /// The reported class (a class, `CLASS_UNKNOWN`, or `CLASS_NONE`).
    pub reported: i32,
}

impl WarmState {
    /// The state of `instance` with `model`, reporting `reported`.
    pub fn new(instance: &str, model: u64, reported: i32) -> Self {
        let mut buf = [0u8; MAX_INSTANCE];
        let n = instance.len().min(MAX_INSTANCE);
        buf[..n].copy_from_slice(&instance.as_bytes()[..n]);
        Self { instance: buf, instance_len: n as u8, model, reported }
    }

    /// The instance.
    pub fn instance(&self) -> &str {
        std::str::from_utf8(&self.instance[..usize::from(self.instance_len)]).unwrap_or("")
    }

    /// The file's text.
    pub fn encode(&self) -> String {
        let mut s = format!(
            "{MAGIC}\ninstance {}\nmodel {:016x}\nreported {}\n",
            self.instance(),
            self.model,
            self.reported
        );
        let sum = fnv1a64(s.as_bytes());
        let _ = writeln!(s, "fnv1a64 {sum:016x}");
        s
    }

    /// Parses a state file's text.
    pub fn decode(text: &str) -> Result<Self, String> {
        let body_end = text.trim_end_matches('\n').rfind('\n').map(|i| i + 1).ok_or("too short")?;
        let (body, sum_line) = text.split_at(body_end);
        let sum = sum_line
            .trim_end()
            .strip_prefix("fnv1a64 ")
            .and_then(|h| u64::from_str_radix(h, 16).ok())
            .ok_or("no checksum line (truncated?)")?;
        if fnv1a64(body.as_bytes()) != sum {
            return Err("checksum does not match (damaged or edited)".into());
        }
        let mut lines = body.lines();
        if lines.next() != Some(MAGIC) {
            return Err(format!("first line is not `{MAGIC}`"));
        }
        let mut value = |key: &str| {
            lines
                .next()
                .and_then(|l| l.strip_prefix(key))
                .and_then(|l| l.strip_prefix(' '))
                .map(str::to_owned)
                .ok_or(format!("no `{key}` line"))
        };
        let instance = value("instance")?;
        let model = u64::from_str_radix(&value("model")?, 16).map_err(|_| "bad `model`")?;
        let reported: i32 = value("reported")?.parse().map_err(|_| "bad `reported`")?;
        if instance.len() > MAX_INSTANCE {
            return Err("instance name too long".into());
        }
        Ok(Self::new(&instance, model, reported))
    }

    /// Saves it atomically at `path`; a failure is a warning (the next
    /// change tries again).
    pub fn save(&self, path: &Path) {
        if let Err((op, e)) = runtime::storage::write_atomic(path, self.encode().as_bytes()) {
            tracing::warn!(
                "classifier state {}: cannot {op} it ({e}); a restart will start cold",
                path.display()
            );
        }
    }

    /// The prior class to resume from `path` for `instance` and `model`:
    /// [`CLASS_NONE`] when there is none, with one warning when the file is
    /// there but damaged or another instance's or model's.
    pub fn resume(path: &Path, instance: &str, model: u64) -> i32 {
        let text = match std::fs::read_to_string(path) {
            Ok(t) => t,
            Err(e) if e.kind() == std::io::ErrorKind::NotFound => return CLASS_NONE,
            Err(e) => {
                tracing::warn!(
                    "classifier state {}: cannot read it ({e}); cold start",
                    path.display()
                );
                return CLASS_NONE;
            }
        };
        match Self::decode(&text) {
            Err(e) => {
                tracing::warn!("classifier state {}: {e}; cold start", path.display());
                CLASS_NONE
            }
            Ok(s) if s.instance() != instance => {
                tracing::warn!(
                    "classifier state {} is of instance {}, not {instance}; cold start",
                    path.display(),
                    s.instance()
                );
                CLASS_NONE
            }
            Ok(s) if s.model != model => {
                tracing::warn!(
                    "classifier state {} was made with another model; cold start",
                    path.display()
                );
                CLASS_NONE
            }
            Ok(s) => s.reported,
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn round_trips_and_refuses_damage() {
        let sut = WarmState::new("motor7", 0xabc, 3);
        let text = sut.encode();
        assert_eq!(WarmState::decode(&text).unwrap(), sut);
        assert!(WarmState::decode(&text.replace("reported 3", "reported 2")).is_err());
        assert!(WarmState::decode(&text[..text.len() / 2]).is_err());
    }

    #[test]
    fn resumes_only_its_own_instance_and_model() {
        let dir = tempfile::tempdir().unwrap();
        let p = dir.path().join("classifier.state");
        assert_eq!(WarmState::resume(&p, "m", 1), CLASS_NONE);
        WarmState::new("m", 1, 2).save(&p);
        assert_eq!(WarmState::resume(&p, "m", 1), 2);
        assert_eq!(WarmState::resume(&p, "other", 1), CLASS_NONE);
        assert_eq!(WarmState::resume(&p, "m", 9), CLASS_NONE);
        std::fs::write(&p, "garbage").unwrap();
        assert_eq!(WarmState::resume(&p, "m", 1), CLASS_NONE);
    }
}
