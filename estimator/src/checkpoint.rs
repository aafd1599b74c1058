//! θ̂, P and the excitation window on disk, so that a restarted estimator
//! resumes instead of spending the paper's 200 s converging again.
//!
//! The format is described on [`Checkpoint`].
//!
//! [`CheckpointWriter`] does the writing on its own thread, off the frame
//! loop (fsync can take milliseconds).

use std::fmt::Write as _;
use std::fs;
use std::io;
use std::path::{Path, PathBuf};
use std::sync::{Arc, Condvar, Mutex, PoisonError};
use std::thread::JoinHandle;

use nalgebra::{SMatrix, SVector};

use crate::rls::RlsState;

const MAGIC: &str = "fdi-estimator-checkpoint v2";
const MAGIC_PREFIX: &str = "fdi-estimator-checkpoint ";

/// The estimator's model, as a checkpoint names it: θ = [R, K_E] of
/// v̄ = R·ī + K_E·ω (SPEC §3). A checkpoint of another model is not resumed.
pub const MODEL_ID: &str = "v=R*ibar+KE*rpm";

/// The model with the thermal model: θ = [ΔR, K_E] of
/// v̄ − R_coil(T̂)·ī = ΔR·ī + K_E·ω.
pub const MODEL_ID_THERMAL: &str = "v-Rcoil(T)*ibar=dR*ibar+KE*rpm";

/// The model id of an estimator with (`thermal`) or without the thermal model.
pub const fn model_id(thermal: bool) -> &'static str {
    if thermal { MODEL_ID_THERMAL } else { MODEL_ID }
}

/// What a checkpoint is valid for: it is resumed only by a run whose
/// identity is the same (and whose λ is the checkpoint's). Anything else
/// would silently resume another motor's state, or a state the frames of
/// this run do not fit.
#[derive(Debug, Clone, PartialEq)]
pub struct Identity {
    /// The instance (`fdi/<instance>/…`).
    pub instance: String,
    /// The estimator's model ([`MODEL_ID`]).
    pub model: String,
    /// Supply voltage assumed (V) (`[motor] v_supply`).
    pub v_supply: f64,
    /// `[scaling]`: phase zero code, phase A/code, bridge A/code, PWM full
    /// scale, rpm/count.
    pub scaling: [f64; 5],
}

impl Identity {
    /// The identity of a run of `instance` with `v_supply` and `scaling`.
    pub fn new(instance: &str, v_supply: f64, scaling: &shared::Scaling) -> Self {
        Self {
            instance: instance.to_owned(),
            model: MODEL_ID.to_owned(),
            v_supply,
            scaling: [
                scaling.phase_zero_code,
                scaling.phase_amps_per_code,
                scaling.bridge_amps_per_code,
                scaling.pwm_full_scale,
                scaling.rpm_per_count,
            ],
        }
    }

    /// What differs between a checkpoint's identity (`self`) and the run's,
    /// in words; `None` if nothing.
    pub fn mismatch(&self, run: &Self) -> Option<String> {
        if self.instance != run.instance {
            Some(format!("it is of instance {}, not {}", self.instance, run.instance))
        } else if self.model != run.model {
            Some(format!("it is of model {}, not {}", self.model, run.model))
        } else if self.v_supply != run.v_supply {
            Some(format!("it assumed v_supply {} V, this run {} V", self.v_supply, run.v_supply))
        } else if self.scaling != run.scaling {
            Some(format!(
                "it was made with scaling {:?}, this run uses {:?}",
                self.scaling, run.scaling
            ))
        } else {
            None
        }
    }
}

/// A checkpoint that cannot be read or written.
#[derive(Debug, thiserror::Error)]
pub enum CheckpointError {
    /// A file operation failed.
    #[error(
        "checkpoint {path}: cannot {op} ({source}); check the directory exists and is writable"
    )]
    Io {
        /// The file (or its temporary or directory).
        path: PathBuf,
        /// What was being done.
        op: &'static str,
        /// Why.
        source: io::Error,
    },
    /// The file is not a valid checkpoint.
    #[error("checkpoint {path}: {reason}; delete it to start fresh")]
    Invalid {
        /// The file.
        path: PathBuf,
        /// What is wrong.
        reason: String,
    },
}

/// What a restarted estimator resumes from.
///
/// On disk it is a short text file, one `key values…` line each, ending
/// in an FNV-1a 64 checksum of everything before that line:
///
/// ```text
/// fdi-estimator-checkpoint v2
/// instance motor0
/// model v=R*ibar+KE*rpm
/// v_supply 2.4e1
/// scaling 5.12e2 2e-2 1e-2 2.55e2 4e0
/// params 2
/// forgetting_factor 9.999e-1
/// lifetime_updates 123456
/// last_seq 123999
/// theta 2.1819e0 4.0123e-2
/// p 1.2e-5 -3.4e-8 -3.4e-8 5.6e-10
/// window 4.1e3 9.9e5 9.9e5 2.4e8
/// winding_c 3.34e1
/// fnv1a64 8c3f0a1b2c3d4e5f
/// ```
///
/// Numbers are Rust's shortest round-trip `{:e}` form, matrices row-major,
/// `last_seq` is `none` before the first frame, `winding_c` (the thermal
/// model's T̂, °C) `none` without a thermal model; a file without the
/// `winding_c` line (written before it existed) reads as `none`. The lines after the magic
/// up to `params` are the [`Identity`] the state is valid for.
/// [`Checkpoint::save`] writes
/// a temporary file beside the target, fsyncs it, renames it over the
/// target and fsyncs the directory, so a crash at any instant leaves either
/// the old or the new complete file; [`Checkpoint::load`] checks the
/// checksum and every value, so a damaged file is refused, never half used.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Checkpoint<const N: usize> {
    /// λ the state was made with (a different λ now is allowed, and logged).
    pub forgetting_factor: f64,
    /// Sequence number of the last frame before the checkpoint.
    pub last_seq: Option<u64>,
    /// θ̂, P, window, lifetime update count.
    pub state: RlsState<N>,
    /// The thermal model's winding temperature T̂ (°C), if it has one.
    pub winding_c: Option<f64>,
}

use runtime::storage::fnv1a64;

fn write_values<'a>(out: &mut String, key: &str, values: impl Iterator<Item = &'a f64>) {
    out.push_str(key);
    for v in values {
        let _ = write!(out, " {v:e}");
    }
    out.push('\n');
}

fn row_major<const N: usize>(m: &SMatrix<f64, N, N>) -> impl Iterator<Item = &f64> {
    // nalgebra stores column-major; P and S are symmetric but the file says row-major.
    (0..N * N).map(move |k| &m[(k / N, k % N)])
}

impl<const N: usize> Checkpoint<N> {
    /// The file's text, into `out` (cleared first; reuse it to write
    /// without allocating once it has grown).
    pub fn encode_into(&self, out: &mut String, id: &Identity) {
        out.clear();
        out.push_str(MAGIC);
        out.push('\n');
        let _ = writeln!(out, "instance {}", id.instance);
        let _ = writeln!(out, "model {}", id.model);
        let _ = writeln!(out, "v_supply {:e}", id.v_supply);
        write_values(out, "scaling", id.scaling.iter());
        let _ = writeln!(out, "params {N}");
        let _ = writeln!(out, "forgetting_factor {:e}", self.forgetting_factor);
        let _ = writeln!(out, "lifetime_updates {}", self.state.lifetime_updates);
        match self.last_seq {
            Some(s) => {
                let _ = writeln!(out, "last_seq {s}");
            }
            None => out.push_str("last_seq none\n"),
        }
        write_values(out, "theta", self.state.theta.iter());
        write_values(out, "p", row_major(&self.state.p));
        write_values(out, "window", row_major(&self.state.window));
        match self.winding_c {
            Some(t) => {
                let _ = writeln!(out, "winding_c {t:e}");
            }
            None => out.push_str("winding_c none\n"),
        }
        let sum = fnv1a64(out.as_bytes());
        let _ = writeln!(out, "fnv1a64 {sum:016x}");
    }

    /// The file's text.
    pub fn encode(&self, id: &Identity) -> String {
        let mut s = String::new();
        self.encode_into(&mut s, id);
        s
    }

    /// Parses and checks a checkpoint's text; `path` only names it in errors.
    pub fn decode(path: &Path, text: &str) -> Result<(Self, Identity), CheckpointError> {
        let mut r = Reader { lines: checked_body(path, text)?.lines(), path };
        r.magic()?;
        let identity = r.identity(N)?;
        let lambda = r.one("forgetting_factor")?;
        let lambda = r.number("forgetting_factor", lambda)?;
        let updates = r.one("lifetime_updates")?;
        let lifetime_updates = updates
            .parse::<u64>()
            .map_err(|_| r.invalid(format!("`lifetime_updates`: {updates:?} is not a count")))?;
        let last_seq = match r.one("last_seq")? {
            "none" => None,
            s => Some(s.parse::<u64>().map_err(|_| r.invalid(format!("`last_seq`: {s:?}")))?),
        };
        let theta = SVector::<f64, N>::from_iterator(r.values("theta", N)?);
        let p = SMatrix::<f64, N, N>::from_row_iterator(r.values("p", N * N)?);
        let window = SMatrix::<f64, N, N>::from_row_iterator(r.values("window", N * N)?);
        let winding_c = r.winding_c()?;
        if r.lines.next().is_some() {
            return Err(r.invalid("unexpected lines after `winding_c`".into()));
        }
        let state = RlsState { theta, p, window, lifetime_updates };
        // The same checks a resume makes, so that a loaded checkpoint resumes.
        state.check().map_err(|e| r.invalid(e.to_string()))?;
        if !(lambda > 0.0 && lambda <= 1.0) {
            return Err(r.invalid(format!("forgetting factor {lambda} is outside (0, 1]")));
        }
        Ok((Self { forgetting_factor: lambda, last_seq, state, winding_c }, identity))
    }

    /// Reads `path`: `Ok(None)` if there is no such file.
    pub fn load(path: &Path) -> Result<Option<(Self, Identity)>, CheckpointError> {
        match fs::read_to_string(path) {
            Ok(text) => Self::decode(path, &text).map(Some),
            Err(e) if e.kind() == io::ErrorKind::NotFound => Ok(None),
            Err(e) if e.kind() == io::ErrorKind::InvalidData => Err(CheckpointError::Invalid {
                path: path.to_owned(),
                reason: "not UTF-8 text".into(),
            }),
            Err(source) => Err(CheckpointError::Io { path: path.to_owned(), op: "read", source }),
        }
    }

    /// Writes `path` atomically (temporary, fsync, rename, fsync directory).
    pub fn save(&self, path: &Path, id: &Identity) -> Result<(), CheckpointError> {
        let mut text = String::new();
        self.encode_into(&mut text, id);
        write_atomic(path, text.as_bytes())
    }
}

/// The text before the checksum line, if the checksum matches it.
fn checked_body<'a>(path: &Path, text: &'a str) -> Result<&'a str, CheckpointError> {
    let invalid =
        |reason: &str| CheckpointError::Invalid { path: path.to_owned(), reason: reason.into() };
    let body_end = text
        .trim_end_matches('\n')
        .rfind('\n')
        .map(|i| i + 1)
        .ok_or_else(|| invalid("too short to be a checkpoint"))?;
    let (body, sum_line) = text.split_at(body_end);
    let sum = sum_line
        .trim_end()
        .strip_prefix("fnv1a64 ")
        .and_then(|h| u64::from_str_radix(h, 16).ok())
        .ok_or_else(|| invalid("last line is not `fnv1a64 <hex>` (truncated?)"))?;
    if fnv1a64(body.as_bytes()) != sum {
        return Err(invalid("checksum does not match (damaged or edited)"));
    }
    Ok(body)
}

/// A checkpoint's lines, read in their order; every error names the file.
struct Reader<'a> {
    lines: std::str::Lines<'a>,
    path: &'a Path,
}

impl<'a> Reader<'a> {
    fn invalid(&self, reason: String) -> CheckpointError {
        CheckpointError::Invalid { path: self.path.to_owned(), reason }
    }

    /// The first line: this version's magic.
    fn magic(&mut self) -> Result<(), CheckpointError> {
        match self.lines.next() {
            Some(MAGIC) => Ok(()),
            Some(l) if l.starts_with(MAGIC_PREFIX) => Err(self.invalid(format!(
                "it is `{l}`, written by another version; this one reads `{MAGIC}`"
            ))),
            _ => Err(self.invalid(format!("first line is not `{MAGIC}`"))),
        }
    }

    /// The values of the next line, which must be `key`'s.
    fn field(&mut self, key: &str) -> Result<Vec<&'a str>, CheckpointError> {
        let line = self.lines.next().ok_or_else(|| self.invalid(format!("no `{key}` line")))?;
        let mut words = line.split(' ');
        if words.next() != Some(key) {
            return Err(self.invalid(format!("expected a `{key}` line, found `{line}`")));
        }
        Ok(words.collect())
    }

    /// The one value of the next line, `key`'s.
    fn one(&mut self, key: &str) -> Result<&'a str, CheckpointError> {
        match self.field(key)?.as_slice() {
            [w] => Ok(w),
            _ => Err(self.invalid(format!("`{key}` needs one value"))),
        }
    }

    fn number(&self, key: &str, w: &str) -> Result<f64, CheckpointError> {
        w.parse::<f64>().map_err(|_| self.invalid(format!("`{key}`: {w:?} is not a number")))
    }

    /// The `count` numbers of the next line, `key`'s.
    fn values(&mut self, key: &str, count: usize) -> Result<Vec<f64>, CheckpointError> {
        let words = self.field(key)?;
        if words.len() != count {
            return Err(self.invalid(format!("`{key}` needs {count} values, has {}", words.len())));
        }
        words.iter().map(|w| self.number(key, w)).collect()
    }

    /// The lines from `instance` to `params` (which must say `n`).
    fn identity(&mut self, n: usize) -> Result<Identity, CheckpointError> {
        let instance = self.one("instance")?.to_owned();
        let model = self.one("model")?.to_owned();
        let v_supply = self.one("v_supply")?;
        let scaling_words = self.field("scaling")?;
        let params = self.one("params")?;
        if params != n.to_string() {
            return Err(
                self.invalid(format!("made for {params} parameters, this estimator has {n}"))
            );
        }
        let v_supply = self.number("v_supply", v_supply)?;
        if scaling_words.len() != 5 {
            return Err(
                self.invalid(format!("`scaling` needs 5 values, has {}", scaling_words.len()))
            );
        }
        let mut scaling = [0.0; 5];
        for (s, w) in scaling.iter_mut().zip(&scaling_words) {
            *s = self.number("scaling", w)?;
        }
        Ok(Identity { instance, model, v_supply, scaling })
    }

    /// The `winding_c` line; a file without it (written before it existed)
    /// reads as `none`.
    fn winding_c(&mut self) -> Result<Option<f64>, CheckpointError> {
        let Some(l) = self.lines.next() else { return Ok(None) };
        match l.strip_prefix("winding_c ") {
            Some("none") => Ok(None),
            Some(w) => {
                let t = self.number("winding_c", w)?;
                if !(t > -100.0 && t < 500.0) {
                    return Err(self.invalid(format!("`winding_c` {t} °C is not a temperature")));
                }
                Ok(Some(t))
            }
            None => Err(self.invalid(format!("expected a `winding_c` line, found `{l}`"))),
        }
    }
}

pub use runtime::storage::temporary_path;

/// Writes `bytes` over `path` atomically ([`runtime::storage::write_atomic`]).
pub fn write_atomic(path: &Path, bytes: &[u8]) -> Result<(), CheckpointError> {
    runtime::storage::write_atomic(path, bytes).map_err(|(op, source)| CheckpointError::Io {
        path: path.to_owned(),
        op,
        source,
    })
}

#[derive(Debug, Default)]
struct Slot<const N: usize> {
    pending: Option<Checkpoint<N>>,
    stop: bool,
}

type Shared<const N: usize> = Arc<(Mutex<Slot<N>>, Condvar)>;

/// Writes checkpoints on a thread of its own: [`CheckpointWriter::submit`]
/// only copies the state and wakes the thread; if writes fall behind, only
/// the newest pending checkpoint is written.
#[derive(Debug)]
pub struct CheckpointWriter<const N: usize> {
    shared: Shared<N>,
    thread: Option<JoinHandle<Result<(), CheckpointError>>>,
}

impl<const N: usize> CheckpointWriter<N> {
    /// Starts the thread that writes to `path` checkpoints valid for `id`.
    pub fn spawn(path: PathBuf, id: Identity) -> io::Result<Self> {
        let shared: Shared<N> =
            Arc::new((Mutex::new(Slot { pending: None, stop: false }), Condvar::new()));
        let theirs = Arc::clone(&shared);
        let thread = std::thread::Builder::new()
            .name("checkpoint".into())
            .spawn(move || Self::write_loop(&path, &id, &theirs))?;
        Ok(Self { shared, thread: Some(thread) })
    }

    fn write_loop(path: &Path, id: &Identity, shared: &Shared<N>) -> Result<(), CheckpointError> {
        let mut text = String::with_capacity(1024);
        let mut failing = false;
        let (lock, cv) = &**shared;
        loop {
            let (cp, stop) = {
                let mut slot = lock.lock().unwrap_or_else(PoisonError::into_inner);
                while slot.pending.is_none() && !slot.stop {
                    slot = cv.wait(slot).unwrap_or_else(PoisonError::into_inner);
                }
                (slot.pending.take(), slot.stop)
            };
            if let Some(cp) = cp {
                cp.encode_into(&mut text, id);
                match write_atomic(path, text.as_bytes()) {
                    Ok(()) => {
                        if failing {
                            tracing::info!(path = %path.display(), "checkpoint written again");
                        }
                        failing = false;
                    }
                    Err(e) if stop => return Err(e),
                    Err(e) => {
                        if !failing {
                            tracing::warn!("{e}; estimating goes on, a restart would start fresh");
                        }
                        failing = true;
                    }
                }
            }
            if stop {
                return Ok(());
            }
        }
    }

    /// Hands `cp` to the writer thread (replacing one not yet written).
    pub fn submit(&self, cp: Checkpoint<N>) {
        let (lock, cv) = &*self.shared;
        lock.lock().unwrap_or_else(PoisonError::into_inner).pending = Some(cp);
        cv.notify_one();
    }

    /// Writes `last` (if any), stops the thread and returns the result of
    /// that final write.
    pub fn finish(mut self, last: Option<Checkpoint<N>>) -> Result<(), CheckpointError> {
        {
            let (lock, cv) = &*self.shared;
            let mut slot = lock.lock().unwrap_or_else(PoisonError::into_inner);
            if last.is_some() {
                slot.pending = last;
            }
            slot.stop = true;
            cv.notify_one();
        }
        match self.thread.take().map(JoinHandle::join) {
            Some(Ok(result)) => result,
            Some(Err(_)) | None => Err(CheckpointError::Invalid {
                path: PathBuf::from("<writer thread>"),
                reason: "the checkpoint writer thread panicked".into(),
            }),
        }
    }
}

impl<const N: usize> Drop for CheckpointWriter<N> {
    fn drop(&mut self) {
        if let Some(thread) = self.thread.take() {
            let (lock, cv) = &*self.shared;
            lock.lock().unwrap_or_else(PoisonError::into_inner).stop = true;
            cv.notify_one();
            let _ = thread.join();
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use nalgebra::{Matrix2, Vector2};

    fn sample() -> Checkpoint<2> {
        Checkpoint {
            forgetting_factor: 0.9999,
            last_seq: Some(12_345),
            state: RlsState {
                theta: Vector2::new(2.1819, 0.040_123_456_789),
                p: Matrix2::new(1.25e-5, -3.5e-8, -3.5e-8, 5.5e-10),
                window: Matrix2::new(4.1e3, 9.9e5, 9.9e5, 2.4e8),
                lifetime_updates: 987_654,
            },
            winding_c: Some(33.41),
        }
    }

    #[test]
    fn winding_temperature_round_trips_and_an_older_file_without_it_reads_as_none() {
        let cp = sample();
        let text = cp.encode(&id());
        assert!(text.contains("\nwinding_c 3.341e1\n"), "{text}");
        let none = Checkpoint { winding_c: None, ..cp };
        let (back, _) = Checkpoint::<2>::decode(Path::new("x"), &none.encode(&id())).unwrap();
        assert_eq!(back.winding_c, None);
        // the line dropped and the checksum made again: a file of before
        let body: String = text
            .lines()
            .filter(|l| !l.starts_with("winding_c") && !l.starts_with("fnv1a64"))
            .map(|l| format!("{l}\n"))
            .collect();
        let old = format!("{body}fnv1a64 {:016x}\n", fnv1a64(body.as_bytes()));
        let (back, _) = Checkpoint::<2>::decode(Path::new("x"), &old).unwrap();
        assert_eq!((back.winding_c, back.state), (None, cp.state));
    }

    fn id() -> Identity {
        Identity::new("motor0", 24.0, &shared::Scaling::default())
    }

    fn tmp_dir(name: &str) -> PathBuf {
        let d = std::env::temp_dir().join(format!("est-cp-{}-{name}", std::process::id()));
        let _ = fs::remove_dir_all(&d);
        fs::create_dir_all(&d).unwrap();
        d
    }

    #[test]
    fn round_trips_exactly() {
        let cp = sample();
        let text = cp.encode(&id());
        assert!(text.starts_with(MAGIC));
        assert_eq!(Checkpoint::<2>::decode(Path::new("x"), &text).unwrap(), (cp, id()));
        let fresh = Checkpoint { last_seq: None, ..cp };
        assert_eq!(Checkpoint::<2>::decode(Path::new("x"), &fresh.encode(&id())).unwrap().0, fresh);
    }

    #[test]
    fn refuses_truncated_or_edited_text() {
        let text = sample().encode(&id());
        for cut in [0, 10, text.len() / 2, text.len() - 5] {
            assert!(Checkpoint::<2>::decode(Path::new("x"), &text[..cut]).is_err(), "cut {cut}");
        }
        let edited = text.replace("2.1819e0", "2.1818e0");
        let e = Checkpoint::<2>::decode(Path::new("x"), &edited).unwrap_err().to_string();
        assert!(e.contains("checksum"), "{e}");
        assert!(Checkpoint::<3>::decode(Path::new("x"), &text).is_err());
    }

    #[test]
    fn refuses_a_p_that_is_not_positive_definite_even_with_good_checksum() {
        let mut cp = sample();
        cp.state.p = Matrix2::new(1.0, 2.0, 2.0, 1.0);
        let e = Checkpoint::<2>::decode(Path::new("x"), &cp.encode(&id())).unwrap_err().to_string();
        assert!(e.contains("positive definite"), "{e}");
    }

    #[test]
    fn save_then_load_and_missing_is_none() {
        let dir = tmp_dir("save");
        let path = dir.join("est.ckpt");
        assert!(Checkpoint::<2>::load(&path).unwrap().is_none());
        sample().save(&path, &id()).unwrap();
        assert_eq!(Checkpoint::<2>::load(&path).unwrap(), Some((sample(), id())));
        assert!(!temporary_path(&path).exists());
        fs::write(&path, b"\xff\xfe garbage").unwrap();
        assert!(matches!(Checkpoint::<2>::load(&path), Err(CheckpointError::Invalid { .. })));
        let _ = fs::remove_dir_all(dir);
    }

    #[test]
    fn writer_thread_writes_the_last_submitted() {
        let dir = tmp_dir("writer");
        let path = dir.join("est.ckpt");
        let sut = CheckpointWriter::<2>::spawn(path.clone(), id()).unwrap();
        let mut cp = sample();
        for k in 0..100 {
            cp.state.lifetime_updates = k;
            sut.submit(cp);
        }
        cp.state.lifetime_updates = 1000;
        sut.finish(Some(cp)).unwrap();
        assert_eq!(Checkpoint::<2>::load(&path).unwrap().unwrap().0.state.lifetime_updates, 1000);
        let _ = fs::remove_dir_all(dir);
    }

    #[test]
    fn names_what_differs_and_refuses_an_older_version() {
        let other = Identity { instance: "motor1".into(), ..id() };
        assert!(other.mismatch(&id()).unwrap().contains("instance motor1, not motor0"));
        let volts = Identity { v_supply: 48.0, ..id() };
        assert!(volts.mismatch(&id()).unwrap().contains("v_supply"));
        assert_eq!(id().mismatch(&id()), None);
        let v1 = sample().encode(&id()).replace(MAGIC, "fdi-estimator-checkpoint v1");
        let body_end = v1.trim_end_matches('\n').rfind('\n').unwrap() + 1;
        let body = &v1[..body_end];
        let v1 = format!("{body}fnv1a64 {:016x}\n", fnv1a64(body.as_bytes()));
        let e = Checkpoint::<2>::decode(Path::new("x"), &v1).unwrap_err().to_string();
        assert!(e.contains("another version"), "{e}");
    }

    #[test]
    fn writer_reports_a_failed_final_write() {
        let sut =
            CheckpointWriter::<2>::spawn(PathBuf::from("/nonexistent-dir/x.ckpt"), id()).unwrap();
        assert!(matches!(sut.finish(Some(sample())), Err(CheckpointError::Io { .. })));
    }
}
