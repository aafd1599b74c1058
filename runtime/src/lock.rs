//! One owner per instance and process kind: an exclusive `flock` on
//! `<lock dir>/fdi.<instance>.<process>.lock`, held for the life of the
//! process and released by the kernel however it ends (kill -9 included).
//!
//! The lock lives beside the shared memory it protects (`/dev/shm`, see
//! [`LOCK_DIR`]), not in the state directory: two runs of one instance with
//! different state directories would still meet on the same iceoryx2
//! services, and must still exclude each other.

use std::fs::{File, OpenOptions};
use std::io::{Read, Seek, Write};
use std::os::unix::fs::MetadataExt;
use std::path::{Path, PathBuf};

/// Where the lock files are: the directory iceoryx2 keeps its segments in,
/// so every process that can see the instance's services sees its locks.
pub const LOCK_DIR: &str = "/dev/shm";

/// The lock of another running process, or a lock that cannot be taken.
#[derive(Debug, thiserror::Error)]
pub enum LockError {
    /// Another process holds it.
    #[error(
        "instance {instance} is already running: {holder} holds {path}; stop it first or choose another --instance"
    )]
    Held {
        /// The instance.
        instance: String,
        /// Who holds it, as it wrote into the file (`<process> pid <pid>`).
        holder: String,
        /// The lock file.
        path: PathBuf,
    },
    /// The lock file cannot be opened or locked.
    #[error("lock {path}: cannot {what} ({source}); check that {LOCK_DIR} is writable")]
    Io {
        /// The lock file.
        path: PathBuf,
        /// What was being done.
        what: &'static str,
        /// Why.
        source: std::io::Error,
    },
}

/// The path of the lock of `process` on `instance`.
pub fn lock_path(instance: &str, process: &str) -> PathBuf {
    Path::new(LOCK_DIR).join(format!("fdi.{instance}.{process}.lock"))
}

/// A held lock; released (and its file removed) when dropped.
#[derive(Debug)]
pub struct InstanceLock {
    /// Held, never read: the flock lives as long as this descriptor.
    _file: File,
    path: PathBuf,
}

fn try_flock(file: &File) -> std::io::Result<bool> {
    use std::os::fd::AsRawFd;
    // SAFETY: flock on a descriptor we own.
    let rc = unsafe { libc::flock(file.as_raw_fd(), libc::LOCK_EX | libc::LOCK_NB) };
    if rc == 0 {
        return Ok(true);
    }
    let e = std::io::Error::last_os_error();
    if e.raw_os_error() == Some(libc::EWOULDBLOCK) { Ok(false) } else { Err(e) }
}

impl InstanceLock {
    /// Takes the lock of `process` on `instance` without waiting, and writes
    /// `<process> pid <pid>` into it for whoever finds it held.
    pub fn acquire(instance: &str, process: &str) -> Result<Self, LockError> {
        let path = lock_path(instance, process);
        let io = |what, source| LockError::Io { path: path.clone(), what, source };
        loop {
            let mut file = OpenOptions::new()
                .read(true)
                .write(true)
                .create(true)
                .truncate(false)
                .open(&path)
                .map_err(|e| io("open it", e))?;
            if !try_flock(&file).map_err(|e| io("lock it", e))? {
                let mut holder = String::new();
                let _ = file.read_to_string(&mut holder);
                let holder = holder.trim();
                let holder =
                    if holder.is_empty() { format!("a {process}") } else { holder.to_owned() };
                return Err(LockError::Held { instance: instance.to_owned(), holder, path });
            }
            // The holder before us may have removed the file between our open
            // and our flock: then we hold a lock nobody else can see. Retry.
            let ours = file.metadata().map_err(|e| io("stat it", e))?;
            match std::fs::metadata(&path) {
                Ok(m) if m.ino() == ours.ino() && m.dev() == ours.dev() => {}
                _ => continue,
            }
            file.set_len(0).map_err(|e| io("write it", e))?;
            file.rewind().map_err(|e| io("write it", e))?;
            write!(file, "{process} pid {}", std::process::id()).map_err(|e| io("write it", e))?;
            return Ok(Self { _file: file, path });
        }
    }

    /// Whether `process` on `instance` is held by someone now (and by whom).
    pub fn holder(instance: &str, process: &str) -> Option<String> {
        match Self::acquire(instance, process) {
            Err(LockError::Held { holder, .. }) => Some(holder),
            _ => None,
        }
    }

    /// The lock file.
    pub fn path(&self) -> &Path {
        &self.path
    }
}

impl Drop for InstanceLock {
    fn drop(&mut self) {
        // Remove while still holding it: a process that opened the old file
        // meanwhile sees it gone after its flock and retries (see acquire).
        // (The file itself closes, and the lock goes, right after.)
        let _ = std::fs::remove_file(&self.path);
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn a_second_owner_is_refused_with_the_holder_named() {
        let inst = format!("unit-lock-{}", std::process::id());
        let first = InstanceLock::acquire(&inst, "estimator").unwrap();
        let e = InstanceLock::acquire(&inst, "estimator").unwrap_err().to_string();
        assert!(e.contains(&inst) && e.contains("estimator pid"), "{e}");
        assert_eq!(
            InstanceLock::holder(&inst, "estimator"),
            Some(format!("estimator pid {}", std::process::id()))
        );
        // another process kind, or another instance, is independent
        let other = InstanceLock::acquire(&inst, "classifier").unwrap();
        drop(first);
        assert!(!lock_path(&inst, "estimator").exists());
        let again = InstanceLock::acquire(&inst, "estimator").unwrap();
        drop((other, again));
    }
}
