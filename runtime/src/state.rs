//! The state directory of an instance: where its checkpoint, its warm
//! state and its rotated logs live, so that nothing depends on the working
//! directory and a restart finds what the last run left.
//!
//! Resolution, first that applies:
//! 1. `--state-dir DIR` (relative paths are made absolute once, at start);
//! 2. `$STATE_DIRECTORY/<instance>` when systemd sets it (`StateDirectory=`;
//!    of a colon-separated list, the first);
//! 3. `/var/lib/fdi/<instance>` when running as root;
//! 4. `$XDG_STATE_HOME/fdi/<instance>`, by default `~/.local/state/fdi/<instance>`.

use std::path::{Path, PathBuf};

/// A state directory that cannot be used, with what to do.
#[derive(Debug, thiserror::Error)]
pub enum StateDirError {
    /// No rule gave a directory (no HOME, not root, no systemd).
    #[error(
        "no state directory for instance {instance}: set --state-dir, STATE_DIRECTORY, XDG_STATE_HOME or HOME"
    )]
    Unresolved {
        /// The instance.
        instance: String,
    },
    /// The directory cannot be created or written.
    #[error("state directory {path}: cannot {what} ({source}); give a writable --state-dir")]
    Io {
        /// The directory.
        path: PathBuf,
        /// What was being done.
        what: &'static str,
        /// Why.
        source: std::io::Error,
    },
}

/// The default state directory of `instance` (rules 2–4 above), not created.
pub fn default_dir(instance: &str) -> Result<PathBuf, StateDirError> {
    let env = |k: &str| std::env::var_os(k).filter(|v| !v.is_empty()).map(PathBuf::from);
    if let Some(dirs) = std::env::var_os("STATE_DIRECTORY").filter(|v| !v.is_empty()) {
        let first = dirs.to_string_lossy().split(':').next().unwrap_or_default().to_owned();
        if !first.is_empty() {
            return Ok(PathBuf::from(first).join(instance));
        }
    }
    // SAFETY: geteuid has no preconditions and cannot fail.
    if unsafe { libc::geteuid() } == 0 {
        return Ok(PathBuf::from("/var/lib/fdi").join(instance));
    }
    let base = env("XDG_STATE_HOME").or_else(|| env("HOME").map(|h| h.join(".local/state")));
    base.map(|b| b.join("fdi").join(instance))
        .ok_or_else(|| StateDirError::Unresolved { instance: instance.to_owned() })
}

/// The state directory of `instance`: `explicit` if given, else
/// [`default_dir`]; made absolute and created (with its parents) if missing.
pub fn resolve(instance: &str, explicit: Option<&Path>) -> Result<PathBuf, StateDirError> {
    let dir = match explicit {
        Some(p) => p.to_owned(),
        None => default_dir(instance)?,
    };
    let dir = std::path::absolute(&dir).map_err(|source| StateDirError::Io {
        path: dir.clone(),
        what: "resolve it",
        source,
    })?;
    std::fs::create_dir_all(&dir).map_err(|source| StateDirError::Io {
        path: dir.clone(),
        what: "create it",
        source,
    })?;
    if !dir.is_dir() {
        return Err(StateDirError::Io {
            path: dir,
            what: "use it",
            source: std::io::Error::new(std::io::ErrorKind::NotADirectory, "not a directory"),
        });
    }
    Ok(dir)
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn explicit_dir_is_made_absolute_and_created() {
        let base = std::env::temp_dir().join(format!("fdi-state-{}", std::process::id()));
        let sut = resolve("m", Some(&base.join("a/b"))).unwrap();
        assert!(sut.is_absolute() && sut.is_dir());
        std::fs::remove_dir_all(&base).unwrap();
    }

    #[test]
    fn a_file_in_the_way_is_an_error_naming_it() {
        let f = std::env::temp_dir().join(format!("fdi-state-file-{}", std::process::id()));
        std::fs::write(&f, "x").unwrap();
        let e = resolve("m", Some(&f)).unwrap_err().to_string();
        assert!(e.contains(&f.display().to_string()), "{e}");
        std::fs::remove_file(&f).unwrap();
    }
}
