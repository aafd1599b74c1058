//! Bounded disk: whole-line logs that rotate, a budget per instance, and a
//! full or failing disk that pauses logging instead of stopping anything.
//!
//! - [`StorageConfig`] is the `[storage]` table: `max_bytes` (default 1 GiB)
//!   caps what an instance keeps on disk, `file_bytes` (default 64 MiB) is
//!   where each log rotates.
//! - [`RotatingLog`] writes one log (`diagnosis.csv`, `frames.csv`,
//!   `latency.hlog`, a process's `.log`). Every file it leaves, current or
//!   rotated, starts with the log's header and holds only whole lines. A
//!   full log is renamed `<stem>.<NNNNNN>.<ext>` (NNNNNN counting up) and a
//!   new one started. A write that fails (ENOSPC, EIO, …) is cut back to the
//!   last whole line, logging pauses with one warning, rows are counted as
//!   not written, and a retry a second later resumes by itself.
//! - [`Budget`] removes the oldest rotated logs of the instance until the
//!   state directory fits `max_bytes`, counting each current log at
//!   `file_bytes` (the most it can grow to before it rotates), so the
//!   directory never holds more than `max_bytes` of logs.
//! - [`LogThread`] runs a [`RotatingLog`] on its own thread, fed through a
//!   bounded queue, so formatting and disk writes stay off the frame path.
//!   A real-time sender never waits (a full queue counts a dropped row); a
//!   lossless one (fast runs) waits for room.

use std::fs::{File, OpenOptions};
use std::io::{self, Write};
use std::os::unix::fs::FileExt;
use std::path::{Path, PathBuf};
use std::sync::Arc;
use std::sync::atomic::{AtomicBool, AtomicU64, Ordering};
use std::sync::mpsc::{Receiver, SyncSender, TrySendError};
use std::thread::JoinHandle;

use serde::{Deserialize, Serialize};

/// 1 MiB.
pub const MIB: u64 = 1024 * 1024;

/// How many current logs [`StorageConfig::validate`] leaves room for: the
/// budget must hold at least this many files of `file_bytes`.
pub const MIN_FILES_IN_BUDGET: u64 = 8;

/// File endings that are logs (rotated and budgeted); other files in the
/// state directory (checkpoint, warm state) are counted at their size.
pub const LOG_EXTENSIONS: [&str; 3] = ["csv", "hlog", "log"];

/// The disk budget of an instance's logs. Read by every process that
/// writes logs; a full disk pauses a log, never a process.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize, Deserialize, schemars::JsonSchema)]
#[serde(default, deny_unknown_fields)]
pub struct StorageConfig {
    /// bytes, most the instance keeps in its state directory, logs current
    /// and rotated together (1073741824 = 1 GiB); at least 8 × file_bytes.
    pub max_bytes: u64,
    /// bytes, size at which a log is rotated (67108864 = 64 MiB); at least 4096.
    pub file_bytes: u64,
}

impl crate::config::Table for StorageConfig {
    const NAME: &'static str = "storage";

    fn validate(&self) -> Result<(), String> {
        StorageConfig::validate(self).map_err(|e| e.0)
    }
}

impl Default for StorageConfig {
    fn default() -> Self {
        Self { max_bytes: 1024 * MIB, file_bytes: 64 * MIB }
    }
}

/// A `[storage]` setting that cannot work.
#[derive(Debug, thiserror::Error)]
#[error("[storage] {0}")]
pub struct StorageConfigError(String);

impl StorageConfig {
    /// Checks the sizes: `file_bytes` ≥ 4 KiB, `max_bytes` ≥ 8 × `file_bytes`.
    pub fn validate(&self) -> Result<(), StorageConfigError> {
        if self.file_bytes < 4096 {
            return Err(StorageConfigError(format!(
                "file_bytes = {} is too small; give at least 4096",
                self.file_bytes
            )));
        }
        if self.max_bytes < MIN_FILES_IN_BUDGET.saturating_mul(self.file_bytes) {
            return Err(StorageConfigError(format!(
                "max_bytes = {} must be at least {MIN_FILES_IN_BUDGET} × file_bytes ({}), room for every log of the instance; raise max_bytes or lower file_bytes",
                self.max_bytes,
                MIN_FILES_IN_BUDGET.saturating_mul(self.file_bytes)
            )));
        }
        Ok(())
    }
}

/// Name parts of a log file: `stem.ext`, rotated `stem.NNNNNN.ext`.
#[derive(Debug, Clone, PartialEq, Eq)]
struct Family {
    stem: String,
    ext: String,
}

impl Family {
    fn of(path: &Path) -> Self {
        let name = path.file_name().map(|n| n.to_string_lossy().into_owned()).unwrap_or_default();
        match name.rsplit_once('.') {
            Some((stem, ext)) if !stem.is_empty() => {
                Self { stem: stem.to_owned(), ext: ext.to_owned() }
            }
            _ => Self { stem: name, ext: String::new() },
        }
    }

    fn current(&self) -> String {
        if self.ext.is_empty() { self.stem.clone() } else { format!("{}.{}", self.stem, self.ext) }
    }

    fn rotated(&self, index: u64) -> String {
        if self.ext.is_empty() {
            format!("{}.{index:06}", self.stem)
        } else {
            format!("{}.{index:06}.{}", self.stem, self.ext)
        }
    }

    /// The rotation index if `name` is a rotated file of this family.
    fn index_of(&self, name: &str) -> Option<u64> {
        let rest = name.strip_prefix(&self.stem)?.strip_prefix('.')?;
        let digits = if self.ext.is_empty() {
            rest
        } else {
            rest.strip_suffix(&self.ext)?.strip_suffix('.')?
        };
        rotated_index(digits)
    }
}

fn rotated_index(digits: &str) -> Option<u64> {
    (digits.len() >= 6 && digits.bytes().all(|b| b.is_ascii_digit()))
        .then(|| digits.parse().ok())
        .flatten()
}

/// `Some(index)` if `name` is a rotated log (`stem.NNNNNN.ext`, ext a log ending).
fn rotated_log(name: &str) -> Option<u64> {
    let (rest, ext) = name.rsplit_once('.')?;
    if !LOG_EXTENSIONS.contains(&ext) {
        return None;
    }
    rotated_index(rest.rsplit_once('.')?.1)
}

fn is_current_log(name: &str) -> bool {
    name.rsplit_once('.').is_some_and(|(_, ext)| LOG_EXTENSIONS.contains(&ext))
        && rotated_log(name).is_none()
}

/// The disk budget of one instance: its state directory, plus the family
/// of a log kept elsewhere (`--log /some/where.csv`).
#[derive(Debug, Clone)]
pub struct Budget {
    state_dir: PathBuf,
    outside: Option<(PathBuf, Family)>,
    config: StorageConfig,
}

struct Entry {
    path: PathBuf,
    size: u64,
    mtime: std::time::SystemTime,
    index: u64,
}

impl Budget {
    /// The budget of the instance whose state directory is `state_dir`.
    pub fn new(state_dir: &Path, config: StorageConfig) -> Self {
        Self { state_dir: state_dir.to_owned(), outside: None, config }
    }

    /// Adds the family of `log` when it lies outside the state directory.
    fn with_log(mut self, log: &Path) -> Self {
        let dir = log.parent().map(Path::to_owned).unwrap_or_default();
        if dir != self.state_dir {
            self.outside = Some((dir, Family::of(log)));
        }
        self
    }

    /// Removes the oldest rotated logs until the instance fits `max_bytes`;
    /// returns the bytes removed. Files that vanish meanwhile are skipped.
    pub fn enforce(&self) -> u64 {
        let mut charged = 0u64;
        let mut rotated: Vec<Entry> = Vec::new();
        let mut visit = |dir: &Path, keep: &dyn Fn(&str) -> bool| {
            let Ok(read) = std::fs::read_dir(dir) else { return };
            for e in read.flatten() {
                let name = e.file_name().to_string_lossy().into_owned();
                let Ok(meta) = e.metadata() else { continue };
                if !meta.is_file() || !keep(&name) {
                    continue;
                }
                let size = meta.len();
                if let Some(index) = rotated_log(&name) {
                    charged += size;
                    let mtime = meta.modified().unwrap_or(std::time::UNIX_EPOCH);
                    rotated.push(Entry { path: e.path(), size, mtime, index });
                } else if is_current_log(&name) {
                    charged += size.max(self.config.file_bytes);
                } else {
                    charged += size;
                }
            }
        };
        visit(&self.state_dir, &|_| true);
        if let Some((dir, fam)) = &self.outside {
            visit(dir, &|n| n == fam.current() || fam.index_of(n).is_some());
        }
        rotated.sort_by(|a, b| a.mtime.cmp(&b.mtime).then(a.index.cmp(&b.index)));
        let mut removed = 0;
        for r in rotated {
            if charged <= self.config.max_bytes {
                break;
            }
            match std::fs::remove_file(&r.path) {
                Ok(()) => {
                    tracing::info!(file = %r.path.display(), bytes = r.size, "disk budget: removed the oldest rotated log");
                    removed += r.size;
                    charged -= r.size;
                }
                Err(e) if e.kind() == io::ErrorKind::NotFound => charged -= r.size,
                Err(e) => {
                    tracing::warn!(file = %r.path.display(), error = %e, "disk budget: cannot remove")
                }
            }
        }
        removed
    }
}

/// Counters of one log, shared with whoever shows them.
#[derive(Debug, Default)]
pub struct LogStats {
    /// Rows written to disk.
    pub rows_written: AtomicU64,
    /// Rows not written because the disk failed (full, I/O error).
    pub rows_not_written: AtomicU64,
    /// Rows dropped because the queue to the writer was full (real time).
    pub rows_dropped: AtomicU64,
    /// Files rotated.
    pub rotations: AtomicU64,
    /// Logging is paused by a failing disk.
    pub paused: AtomicBool,
}

/// A log that cannot be opened at all (a wrong path, not a full disk).
#[derive(Debug, thiserror::Error)]
#[error("{what} {path}: cannot {op} ({source}); check the directory exists and is writable")]
pub struct LogOpenError {
    what: &'static str,
    path: PathBuf,
    op: &'static str,
    source: io::Error,
}

/// Errors a full or failing disk gives: logging pauses on them.
fn is_disk_trouble(e: &io::Error) -> bool {
    matches!(
        e.raw_os_error(),
        Some(libc::ENOSPC | libc::EDQUOT | libc::EIO | libc::EFBIG | libc::EROFS)
    )
}

/// One rotating, whole-line log file. See the module docs.
#[derive(Debug)]
pub struct RotatingLog {
    what: &'static str,
    path: PathBuf,
    family: Family,
    header: Vec<u8>,
    file: Option<File>,
    len: u64,
    config: StorageConfig,
    budget: Budget,
    stats: Arc<LogStats>,
    paused: bool,
    retry_at_ns: u64,
    missed_in_pause: u64,
}

const RETRY_NS: u64 = 1_000_000_000;

impl RotatingLog {
    /// Opens (creating) `path` for appending. `what` names the log in
    /// messages ("diagnosis log"); `header` is its first line (without
    /// newline). An existing file is repaired (a torn last line is cut) and
    /// appended to if its header is `header`; one with another header is
    /// rotated out and a new file begun. A full disk here is not an error:
    /// the log starts paused.
    pub fn open(
        what: &'static str,
        path: &Path,
        header: &str,
        config: StorageConfig,
        state_dir: &Path,
    ) -> Result<Self, LogOpenError> {
        Self::open_with(what, path, header, config, state_dir, false)
    }

    /// As [`RotatingLog::open`], but a file left by an earlier run is always
    /// rotated out (not appended to): for logs whose header is the run's own
    /// (an interval log's start time).
    pub fn open_new_file(
        what: &'static str,
        path: &Path,
        header: &str,
        config: StorageConfig,
        state_dir: &Path,
    ) -> Result<Self, LogOpenError> {
        Self::open_with(what, path, header, config, state_dir, true)
    }

    fn open_with(
        what: &'static str,
        path: &Path,
        header: &str,
        config: StorageConfig,
        state_dir: &Path,
        new_file: bool,
    ) -> Result<Self, LogOpenError> {
        let path = std::path::absolute(path).unwrap_or_else(|_| path.to_owned());
        let mut header = header.as_bytes().to_vec();
        header.push(b'\n');
        let mut sut = Self {
            what,
            family: Family::of(&path),
            budget: Budget::new(state_dir, config).with_log(&path),
            path,
            header,
            file: None,
            len: 0,
            config,
            stats: Arc::new(LogStats::default()),
            paused: false,
            retry_at_ns: 0,
            missed_in_pause: 0,
        };
        let parent = sut.path.parent().map(Path::to_owned).unwrap_or_default();
        if !parent.is_dir() {
            return Err(LogOpenError {
                what,
                path: sut.path.clone(),
                op: "open it",
                source: io::Error::new(io::ErrorKind::NotFound, "its directory does not exist"),
            });
        }
        sut.budget.enforce();
        if new_file
            && std::fs::metadata(&sut.path).is_ok_and(|m| m.len() > 0)
            && let Err(e) = sut.rotate_out()
            && !is_disk_trouble(&e)
        {
            return Err(LogOpenError { what, path: sut.path.clone(), op: "rotate it", source: e });
        }
        let opened = sut.open_current().and_then(|()| sut.write_header_if_empty());
        if let Err(e) = opened {
            if !is_disk_trouble(&e) {
                return Err(LogOpenError {
                    what,
                    path: sut.path.clone(),
                    op: "open it",
                    source: e,
                });
            }
            sut.pause(&e, shared_now());
        }
        Ok(sut)
    }

    /// The counters, for a screen or a summary.
    pub fn stats(&self) -> Arc<LogStats> {
        self.stats.clone()
    }

    /// The current file.
    pub fn path(&self) -> &Path {
        &self.path
    }

    /// The last whole row (without its newline) of this log under its
    /// header that `keep` accepts, among the last 64 KiB of rows: of the
    /// current file, or when that has none, of the newest rotated file that
    /// begins with the same header. `None` when there is none (a new log,
    /// or one begun under another header). For a writer that continues
    /// what the rows say, such as a time axis.
    pub fn last_row(&self, keep: impl Fn(&[u8]) -> bool) -> Option<Vec<u8>> {
        if let Some(row) = last_row_of(&self.path, &self.header, &keep) {
            return Some(row);
        }
        let dir = self.path.parent()?;
        let newest = std::fs::read_dir(dir)
            .ok()?
            .flatten()
            .filter_map(|e| self.family.index_of(&e.file_name().to_string_lossy()))
            .max()?;
        last_row_of(&dir.join(self.family.rotated(newest)), &self.header, &keep)
    }

    /// Opens the current file: repairs a torn tail, rotates a foreign header
    /// out, and leaves `len` at its size (0: the header goes with the next rows).
    fn open_current(&mut self) -> io::Result<()> {
        self.file = None;
        let file = OpenOptions::new().read(true).append(true).create(true).open(&self.path)?;
        let mut len = file.metadata()?.len();
        if len > 0 {
            let keep = last_newline_end(&file, len)?;
            if keep < len {
                file.set_len(keep)?;
                tracing::warn!(
                    "{} {}: cut {} bytes of a torn last line (a power loss or crash mid-line)",
                    self.what,
                    self.path.display(),
                    len - keep
                );
                len = keep;
            }
        }
        if len > 0 {
            let mut head = vec![0u8; self.header.len()];
            let same = len >= head.len() as u64
                && file.read_exact_at(&mut head, 0).is_ok()
                && head == self.header;
            if !same {
                drop(file);
                let kept = self.rotate_out()?;
                tracing::warn!(
                    "{} {}: it has another header (another version, model or run); kept as {}, starting a new file",
                    self.what,
                    self.path.display(),
                    kept.display()
                );
                return self.open_current();
            }
        }
        self.file = Some(file);
        self.len = len;
        Ok(())
    }

    /// A new file gets its header at once (else with its first rows).
    fn write_header_if_empty(&mut self) -> io::Result<()> {
        if self.len == 0
            && let Some(f) = self.file.as_mut()
        {
            if let Err(e) = f.write_all(&self.header) {
                let _ = f.set_len(0);
                return Err(e);
            }
            self.len = self.header.len() as u64;
        }
        Ok(())
    }

    /// Renames the current file to the next rotated name; returns it.
    fn rotate_out(&mut self) -> io::Result<PathBuf> {
        self.file = None;
        let dir = self.path.parent().map(Path::to_owned).unwrap_or_default();
        let mut next = 1;
        for e in std::fs::read_dir(&dir)?.flatten() {
            if let Some(i) = self.family.index_of(&e.file_name().to_string_lossy()) {
                next = next.max(i + 1);
            }
        }
        let to = dir.join(self.family.rotated(next));
        std::fs::rename(&self.path, &to)?;
        self.stats.rotations.fetch_add(1, Ordering::Relaxed);
        Ok(to)
    }

    fn pause(&mut self, e: &io::Error, now: u64) {
        if !self.paused {
            tracing::warn!(
                "{} {}: cannot write ({e}); logging paused, rows not written are counted until the disk takes them again",
                self.what,
                self.path.display()
            );
            self.paused = true;
            self.stats.paused.store(true, Ordering::Relaxed);
        }
        self.retry_at_ns = now + RETRY_NS;
    }

    fn count_missed(&mut self, rows: u64) {
        self.missed_in_pause += rows;
        self.stats.rows_not_written.fetch_add(rows, Ordering::Relaxed);
    }

    /// Appends `bytes`, which hold `rows` whole lines, all or nothing:
    /// rotates first if they would take the file past `file_bytes`; on a
    /// failed write cuts the file back and pauses (see the module docs).
    /// Returns whether they were written.
    pub fn write_rows(&mut self, bytes: &[u8], rows: u64) -> bool {
        if bytes.is_empty() {
            return true;
        }
        let now = shared_now();
        if self.paused && now < self.retry_at_ns {
            self.count_missed(rows);
            return false;
        }
        match self.try_write(bytes) {
            Ok(()) => {
                self.stats.rows_written.fetch_add(rows, Ordering::Relaxed);
                if self.paused {
                    self.paused = false;
                    self.stats.paused.store(false, Ordering::Relaxed);
                    tracing::warn!(
                        "{} {}: logging resumed; {} rows were not written while it was paused",
                        self.what,
                        self.path.display(),
                        self.missed_in_pause
                    );
                    self.missed_in_pause = 0;
                }
                true
            }
            Err(e) => {
                self.count_missed(rows);
                self.pause(&e, now);
                false
            }
        }
    }

    fn try_write(&mut self, bytes: &[u8]) -> io::Result<()> {
        if self.file.is_none() {
            self.open_current()?;
        }
        let header_len = self.header.len() as u64;
        if self.len > header_len && self.len + bytes.len() as u64 > self.config.file_bytes {
            self.rotate_out()?;
            // After the new current file exists, so that it is charged at file_bytes.
            self.open_current()?;
            self.budget.enforce();
        }
        let start = self.len;
        let Some(file) = self.file.as_mut() else { unreachable!("opened above") };
        let mut result = Ok(());
        if start == 0 {
            result = file.write_all(&self.header);
        }
        if result.is_ok() {
            result = file.write_all(bytes);
        }
        match result {
            Ok(()) => {
                self.len = start + if start == 0 { header_len } else { 0 } + bytes.len() as u64;
                Ok(())
            }
            Err(e) => {
                // Cut back to the last whole line; if even that fails, reopen
                // (which repairs the tail) before the next write.
                if file.set_len(start).is_err() {
                    self.file = None;
                }
                self.len = start;
                Err(e)
            }
        }
    }

    /// Puts the written rows on disk (fdatasync).
    pub fn sync(&self) -> io::Result<()> {
        match &self.file {
            Some(f) => f.sync_data(),
            None => Ok(()),
        }
    }
}

fn shared_now() -> u64 {
    shared::monotonic_ns()
}

/// The length of `file` up to and including its last newline (0 if none).
pub fn last_newline_end(file: &File, len: u64) -> io::Result<u64> {
    let mut chunk = vec![0u8; 64 * 1024];
    let mut end = len;
    while end > 0 {
        let start = end.saturating_sub(chunk.len() as u64);
        let part = &mut chunk[..(end - start) as usize];
        file.read_exact_at(part, start)?;
        if let Some(i) = part.iter().rposition(|&b| b == b'\n') {
            return Ok(start + i as u64 + 1);
        }
        end = start;
    }
    Ok(0)
}

/// The last whole line after `header` in the file at `path` that `keep`
/// accepts, among its last 64 KiB, if the file begins with `header`.
fn last_row_of(path: &Path, header: &[u8], keep: &dyn Fn(&[u8]) -> bool) -> Option<Vec<u8>> {
    let file = File::open(path).ok()?;
    let len = file.metadata().ok()?.len();
    let mut head = vec![0u8; header.len()];
    if len <= header.len() as u64 || file.read_exact_at(&mut head, 0).is_err() || head != header {
        return None;
    }
    let end = last_newline_end(&file, len).ok()?;
    let from = end.saturating_sub(64 * 1024).max(header.len() as u64);
    let mut tail = vec![0u8; (end - from) as usize];
    file.read_exact_at(&mut tail, from).ok()?;
    let mut lines: Vec<&[u8]> = tail.split(|&b| b == b'\n').collect();
    lines.pop(); // after the last newline: empty
    if from > header.len() as u64 && !lines.is_empty() {
        lines.remove(0); // maybe cut at `from`
    }
    lines.into_iter().rev().find(|l| keep(l)).map(<[u8]>::to_vec)
}

/// FNV-1a 64 of `bytes`: the checksum of the small state files.
pub fn fnv1a64(bytes: &[u8]) -> u64 {
    let mut h: u64 = 0xcbf2_9ce4_8422_2325;
    for &b in bytes {
        h ^= u64::from(b);
        h = h.wrapping_mul(0x0000_0100_0000_01b3);
    }
    h
}

/// `<path>.tmp`: beside the target, so that the rename stays on one file system.
pub fn temporary_path(path: &Path) -> PathBuf {
    let mut name = path.as_os_str().to_owned();
    name.push(".tmp");
    PathBuf::from(name)
}

/// Replaces `path` with `bytes` so that a crash at any instant leaves the
/// old or the new file whole: writes [`temporary_path`], fsyncs it, renames
/// it over `path`, fsyncs the directory. On error, says which step failed
/// (`op`) and removes the temporary.
pub fn write_atomic(path: &Path, bytes: &[u8]) -> Result<(), (&'static str, io::Error)> {
    let tmp = temporary_path(path);
    let result = (|| {
        let mut f = File::create(&tmp).map_err(|e| ("create the temporary of", e))?;
        f.write_all(bytes).map_err(|e| ("write", e))?;
        f.sync_all().map_err(|e| ("fsync", e))?;
        drop(f);
        std::fs::rename(&tmp, path).map_err(|e| ("rename the temporary over", e))?;
        let dir = match path.parent() {
            Some(d) if !d.as_os_str().is_empty() => d,
            _ => Path::new("."),
        };
        File::open(dir).and_then(|d| d.sync_all()).map_err(|e| ("fsync the directory of", e))
    })();
    if result.is_err() {
        let _ = std::fs::remove_file(&tmp);
    }
    result
}

/// Bytes a [`LogThread`] gathers before one write.
const BATCH_BYTES: usize = 64 * 1024;

/// How often a real-time [`LogThread`] takes what is queued: 200 ms. The
/// producer (a frame loop) never wakes it; the queue holds the rows in
/// between (10 at 20 ms a frame), so a row reaches the disk at most this
/// much later, and `kill -9` loses at most this much (a clean stop writes
/// everything).
pub const DRAIN_INTERVAL_NS: u64 = 200_000_000;

/// A [`RotatingLog`] on its own thread, fed through a bounded queue.
#[derive(Debug)]
pub struct LogThread<T: Send + 'static> {
    tx: Option<SyncSender<T>>,
    handle: Option<JoinHandle<()>>,
    stats: Arc<LogStats>,
    lossless: bool,
}

impl<T: Send + 'static> LogThread<T> {
    /// Starts the writer thread `name` on `log` with a queue of `capacity`
    /// items. `format` appends an item's line(s) to the buffer and returns
    /// how many rows it added (0 for an item that is not a row). `lossless`:
    /// [`LogThread::send`] waits for room instead of dropping.
    pub fn spawn<F>(
        name: &str,
        mut log: RotatingLog,
        capacity: usize,
        lossless: bool,
        mut format: F,
    ) -> io::Result<Self>
    where
        F: FnMut(&T, &mut Vec<u8>) -> u64 + Send + 'static,
    {
        let (tx, rx): (SyncSender<T>, Receiver<T>) = std::sync::mpsc::sync_channel(capacity);
        let stats = log.stats();
        // A batch is written whole into one file: keep it well under file_bytes.
        let batch =
            BATCH_BYTES.min(usize::try_from(log.config.file_bytes / 4).unwrap_or(BATCH_BYTES));
        let handle = std::thread::Builder::new().name(name.to_owned()).spawn(move || {
            let mut buf = Vec::with_capacity(batch + 4096);
            let mut write = |first: T, rx: &Receiver<T>, buf: &mut Vec<u8>| {
                buf.clear();
                let mut rows = format(&first, buf);
                while buf.len() < batch {
                    match rx.try_recv() {
                        Ok(item) => rows += format(&item, buf),
                        Err(_) => break,
                    }
                }
                log.write_rows(buf, rows);
            };
            if lossless {
                // A fast run: the producer may wait for room, so wake on
                // every item (no frame period to keep).
                while let Ok(first) = rx.recv() {
                    write(first, &rx, &mut buf);
                }
            } else {
                // Real time: never woken by the producer. Every
                // DRAIN_INTERVAL_NS (absolute time) take what is queued, in
                // batches; a producer's send is then a queue push only.
                let mut next = shared::monotonic_ns();
                'run: loop {
                    next += DRAIN_INTERVAL_NS;
                    let _ = shared::sleep_until_ns(next);
                    loop {
                        match rx.try_recv() {
                            Ok(first) => write(first, &rx, &mut buf),
                            Err(std::sync::mpsc::TryRecvError::Empty) => break,
                            Err(std::sync::mpsc::TryRecvError::Disconnected) => break 'run,
                        }
                    }
                    // Behind by more than a tick (a slow disk): no burst of catch-up ticks.
                    next = next.max(shared::monotonic_ns().saturating_sub(DRAIN_INTERVAL_NS));
                }
            }
            if let Err(e) = log.sync() {
                tracing::warn!("{} {}: sync at exit failed ({e})", log.what, log.path.display());
            }
        })?;
        Ok(Self { tx: Some(tx), handle: Some(handle), stats, lossless })
    }

    /// Hands `item` to the writer. Real time: never waits; a full queue
    /// drops it (counted in [`LogStats::rows_dropped`]) and returns false.
    pub fn send(&self, item: T) -> bool {
        let Some(tx) = &self.tx else { return false };
        if self.lossless {
            return tx.send(item).is_ok();
        }
        match tx.try_send(item) {
            Ok(()) => true,
            Err(TrySendError::Full(_)) | Err(TrySendError::Disconnected(_)) => {
                self.stats.rows_dropped.fetch_add(1, Ordering::Relaxed);
                false
            }
        }
    }

    /// The log's counters.
    pub fn stats(&self) -> &Arc<LogStats> {
        &self.stats
    }

    /// Writes what is queued, syncs, and stops the thread.
    pub fn finish(mut self) {
        self.stop();
    }

    fn stop(&mut self) {
        self.tx = None;
        if let Some(h) = self.handle.take() {
            let _ = h.join();
        }
    }
}

impl<T: Send + 'static> Drop for LogThread<T> {
    fn drop(&mut self) {
        self.stop();
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    fn dir(tag: &str) -> PathBuf {
        let d = std::env::temp_dir().join(format!("fdi-storage-{tag}-{}", std::process::id()));
        let _ = std::fs::remove_dir_all(&d);
        std::fs::create_dir_all(&d).unwrap();
        d
    }

    fn small() -> StorageConfig {
        StorageConfig { max_bytes: 8 * 4096, file_bytes: 4096 }
    }

    fn files(d: &Path) -> Vec<(String, String)> {
        let mut v: Vec<(String, String)> = std::fs::read_dir(d)
            .unwrap()
            .flatten()
            .map(|e| {
                (
                    e.file_name().to_string_lossy().into_owned(),
                    std::fs::read_to_string(e.path()).unwrap(),
                )
            })
            .collect();
        v.sort();
        v
    }

    #[test]
    fn defaults_validate_and_tiny_budgets_do_not() {
        assert!(StorageConfig::default().validate().is_ok());
        let e = StorageConfig { max_bytes: 4096, file_bytes: 4096 }.validate().unwrap_err();
        assert!(e.to_string().contains("max_bytes"), "{e}");
    }

    #[test]
    fn rotates_with_header_and_whole_lines_and_keeps_the_budget() {
        let d = dir("rotate");
        let mut sut =
            RotatingLog::open("test log", &d.join("a.csv"), "h1,h2", small(), &d).unwrap();
        let mut line = Vec::new();
        for k in 0..5000u64 {
            line.clear();
            writeln!(line, "{k},{}", k * 7).unwrap();
            assert!(sut.write_rows(&line, 1));
        }
        let fs = files(&d);
        assert!(fs.len() > 2, "{fs:?}");
        let total: usize = fs.iter().map(|(_, t)| t.len()).sum();
        // current file counted at file_bytes: the rest fits the budget
        assert!(total as u64 <= small().max_bytes, "{total}");
        // rotated files in index order, then the current one: one contiguous run of rows
        let mut keys = Vec::new();
        for (name, text) in
            fs.iter().filter(|(n, _)| n != "a.csv").chain(fs.iter().filter(|(n, _)| n == "a.csv"))
        {
            assert!(text.starts_with("h1,h2\n"), "{name}");
            assert!(text.ends_with('\n'), "{name}");
            assert!(text.len() as u64 <= small().file_bytes, "{name}");
            for l in text.lines().skip(1) {
                let (k, v) = l.split_once(',').unwrap();
                let k: u64 = k.parse().unwrap();
                assert_eq!(v.parse::<u64>().unwrap(), k * 7);
                keys.push(k);
            }
        }
        assert_eq!(*keys.last().unwrap(), 4999);
        assert!(keys.windows(2).all(|w| w[1] == w[0] + 1), "rows lost inside the kept files");
        std::fs::remove_dir_all(&d).unwrap();
    }

    #[test]
    fn a_torn_tail_is_cut_and_a_foreign_header_rotated_out() {
        let d = dir("repair");
        std::fs::write(d.join("a.csv"), "h\n1\n2\n3,tor").unwrap();
        let mut sut = RotatingLog::open("t", &d.join("a.csv"), "h", small(), &d).unwrap();
        sut.write_rows(b"4\n", 1);
        assert_eq!(std::fs::read_to_string(d.join("a.csv")).unwrap(), "h\n1\n2\n4\n");
        drop(sut);
        let mut sut = RotatingLog::open("t", &d.join("a.csv"), "other", small(), &d).unwrap();
        sut.write_rows(b"5\n", 1);
        assert_eq!(std::fs::read_to_string(d.join("a.000001.csv")).unwrap(), "h\n1\n2\n4\n");
        assert_eq!(std::fs::read_to_string(d.join("a.csv")).unwrap(), "other\n5\n");
        std::fs::remove_dir_all(&d).unwrap();
    }

    #[test]
    fn a_missing_directory_is_an_error_naming_the_file() {
        let e = RotatingLog::open(
            "diagnosis log",
            Path::new("/nonexistent-dir/d.csv"),
            "h",
            small(),
            Path::new("/tmp"),
        )
        .unwrap_err()
        .to_string();
        assert!(e.contains("/nonexistent-dir/d.csv") && e.contains("diagnosis log"), "{e}");
    }

    #[test]
    fn log_thread_writes_everything_sent_losslessly() {
        let d = dir("thread");
        let log = RotatingLog::open("t", &d.join("t.csv"), "n", small(), &d).unwrap();
        let sut = LogThread::spawn("t", log, 16, true, |n: &u64, buf: &mut Vec<u8>| {
            writeln!(buf, "{n}").unwrap();
            1
        })
        .unwrap();
        for n in 0..300u64 {
            assert!(sut.send(n));
        }
        let stats = sut.stats().clone();
        sut.finish();
        assert_eq!(stats.rows_written.load(Ordering::Relaxed), 300);
        let text = std::fs::read_to_string(d.join("t.csv")).unwrap();
        assert_eq!(text.lines().count(), 301);
        std::fs::remove_dir_all(&d).unwrap();
    }

    #[test]
    fn names_of_rotated_logs() {
        assert_eq!(rotated_log("diagnosis.000012.csv"), Some(12));
        assert_eq!(rotated_log("diagnosis.csv"), None);
        assert_eq!(rotated_log("estimator.ckpt"), None);
        assert!(is_current_log("latency.hlog"));
        let f = Family::of(Path::new("/x/diag.csv"));
        assert_eq!(f.index_of("diag.000003.csv"), Some(3));
        assert_eq!(f.index_of("other.000003.csv"), None);
    }
}
