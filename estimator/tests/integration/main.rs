//! Integration tests of the estimator: the real binary over iceoryx2, the
//! checkpoint under kill -9, the command line, the no-allocation claim, and
//! the live loop's steps ([`estimator::Session`]) driven in-process.
//!
//! Every test that waits on another process runs under a [`Watchdog`]: a
//! hang becomes a failure (children killed, test binary aborted), and no
//! test asserts how long anything took.

mod alloc_free;
mod cli;
mod kill9;
mod process;
mod session;

use std::fs;
use std::path::{Path, PathBuf};
use std::process::{Child, Command, ExitStatus, Stdio};
use std::sync::atomic::{AtomicU32, Ordering};
use std::sync::{Mutex, PoisonError, mpsc};
use std::time::{Duration, Instant};

use shared::Frame;

pub const BIN: &str = env!("CARGO_BIN_EXE_estimator");

/// R, K_E and V_supply of the synthetic motor.
pub const R: f64 = 2.2;
pub const KE: f64 = 0.04;
pub const V: f64 = 24.0;

static NEXT: AtomicU32 = AtomicU32::new(0);

/// `est-test-<pid>-<n>`: an instance no other test or run shares.
pub fn unique(tag: &str) -> String {
    format!("est-{tag}-{}-{}", std::process::id(), NEXT.fetch_add(1, Ordering::Relaxed))
}

/// A config without the thermal model: the synthetic motor of these tests
/// has a constant R (no heating), which is the paper's recursion alone.
pub fn no_heating(dir: &TempDir) -> PathBuf {
    let path = dir.path("no-heating.toml");
    std::fs::write(&path, "[motor]\nthermal_model = false\n").unwrap();
    path
}

/// A fresh directory under the system temp dir, removed on drop.
#[derive(Debug)]
pub struct TempDir(pub PathBuf);

impl TempDir {
    pub fn new(tag: &str) -> Self {
        let d = std::env::temp_dir().join(unique(tag));
        let _ = fs::remove_dir_all(&d);
        fs::create_dir_all(&d).unwrap();
        Self(d)
    }

    pub fn path(&self, name: &str) -> PathBuf {
        self.0.join(name)
    }
}

impl Drop for TempDir {
    fn drop(&mut self) {
        let _ = fs::remove_dir_all(&self.0);
    }
}

/// A spawned estimator, killed (SIGKILL) and reaped on drop unless it has
/// already exited; its stderr goes to a file shown on failure.
#[derive(Debug)]
pub struct Proc {
    child: Option<Child>,
    stderr: PathBuf,
}

impl Proc {
    pub fn spawn(args: &[&str], stderr: &Path) -> Self {
        let err = fs::File::create(stderr).unwrap();
        let child = Command::new(BIN)
            .env("STATE_DIRECTORY", std::env::temp_dir().join("fdi-test-state"))
            .args(args)
            .env("RUST_LOG", "info")
            .stdin(Stdio::null())
            .stdout(Stdio::null())
            .stderr(err)
            .spawn()
            .expect("spawn the estimator binary");
        CHILDREN.lock().unwrap_or_else(PoisonError::into_inner).push(child.id() as i32);
        Self { child: Some(child), stderr: stderr.to_owned() }
    }

    pub fn pid(&self) -> i32 {
        self.child.as_ref().map(|c| c.id() as i32).unwrap_or(0)
    }

    pub fn signal(&self, sig: i32) {
        // SAFETY: kill(2) on our own child's pid.
        unsafe { libc::kill(self.pid(), sig) };
    }

    pub fn stderr(&self) -> String {
        fs::read_to_string(&self.stderr).unwrap_or_default()
    }

    /// Waits for the exit (the watchdog guards against a hang).
    pub fn wait(&mut self) -> ExitStatus {
        let child = self.child.as_mut().expect("still running");
        loop {
            if let Some(status) = child.try_wait().unwrap() {
                forget_child(child.id() as i32);
                self.child = None;
                return status;
            }
            std::thread::sleep(Duration::from_millis(5));
        }
    }

    /// Whether it has exited (without waiting).
    pub fn exited(&mut self) -> Option<ExitStatus> {
        let child = self.child.as_mut()?;
        let status = child.try_wait().unwrap();
        if status.is_some() {
            forget_child(child.id() as i32);
            self.child = None;
        }
        status
    }
}

impl Drop for Proc {
    fn drop(&mut self) {
        if let Some(mut c) = self.child.take() {
            let _ = c.kill();
            let _ = c.wait();
            forget_child(c.id() as i32);
        }
    }
}

/// Pids of the estimators the tests of this binary have running: a
/// watchdog that fires kills them all, since it aborts every test at once.
static CHILDREN: Mutex<Vec<i32>> = Mutex::new(Vec::new());

fn forget_child(pid: i32) {
    CHILDREN.lock().unwrap_or_else(PoisonError::into_inner).retain(|&p| p != pid);
}

/// Fails the test binary (killing every running child first) if not
/// dropped within `limit`.
#[derive(Debug)]
pub struct Watchdog {
    cancel: Option<mpsc::Sender<()>>,
}

impl Watchdog {
    pub fn new(name: &'static str, limit: Duration) -> Self {
        let (tx, rx) = mpsc::channel::<()>();
        std::thread::spawn(move || {
            if let Err(mpsc::RecvTimeoutError::Timeout) = rx.recv_timeout(limit) {
                eprintln!("watchdog: test `{name}` still running after {limit:?}; failing it");
                for &pid in CHILDREN.lock().unwrap_or_else(PoisonError::into_inner).iter() {
                    // SAFETY: kill(2) on a child this binary spawned and has not reaped.
                    unsafe { libc::kill(pid, libc::SIGKILL) };
                }
                std::process::abort();
            }
        });
        Self { cancel: Some(tx) }
    }
}

impl Drop for Watchdog {
    fn drop(&mut self) {
        if let Some(tx) = self.cancel.take() {
            let _ = tx.send(());
        }
    }
}

/// A noise-free frame of the synthetic motor: ī and pwm given, ω from the
/// model v̄ = R·ī + K_E·ω.
pub fn frame(seq: u64, pwm: f64, ibar: f64) -> Frame {
    let rpm = (pwm * V - R * ibar) / KE;
    Frame { seq, ib_a: ibar * pwm, pwm, rpm, ..Frame::default() }
}

/// A well-excited frame sequence: duty and current vary independently.
pub fn excited(seq: u64) -> Frame {
    let pwm = 0.35 + 0.5 * ((seq * 37 % 101) as f64 / 100.0);
    let ibar = 0.5 + 2.5 * ((seq * 53 % 97) as f64 / 96.0);
    frame(seq, pwm, ibar)
}

/// Polls `f` until it returns `Some`, sleeping `step` between tries.
pub fn until<T>(
    what: &str,
    limit: Duration,
    step: Duration,
    mut f: impl FnMut() -> Option<T>,
) -> T {
    let start = Instant::now();
    loop {
        if let Some(v) = f() {
            return v;
        }
        assert!(start.elapsed() < limit, "gave up waiting for {what}");
        std::thread::sleep(step);
    }
}
