//! Integration tests of the `classifier` binary (and, in `machine`, of its
//! state machine driven in-process): a module per topic.

mod cli;
mod machine;
mod process;
mod stats;

use std::path::Path;
use std::process::{Child, Command, Stdio};
use std::sync::atomic::{AtomicU32, Ordering};
use std::time::{Duration, Instant};

/// The built binary.
pub fn bin() -> Command {
    let mut cmd = Command::new(env!("CARGO_BIN_EXE_classifier"));
    cmd.env("STATE_DIRECTORY", std::env::temp_dir().join("fdi-test-state"));
    cmd
}

/// A unique instance name for this test process.
pub fn unique_instance() -> String {
    static N: AtomicU32 = AtomicU32::new(0);
    format!("cls-test-{}-{}", std::process::id(), N.fetch_add(1, Ordering::Relaxed))
}

/// A spawned child that is killed if the test fails before it is reaped.
#[derive(Debug)]
pub struct ChildGuard(pub Option<Child>);

impl ChildGuard {
    pub fn spawn(cmd: &mut Command) -> Self {
        Self(Some(cmd.stdin(Stdio::null()).spawn().expect("spawn classifier")))
    }

    pub fn pid(&self) -> i32 {
        self.0.as_ref().expect("child").id() as i32
    }

    /// Sends `sig`, then waits up to `patience` (a watchdog, not a timing
    /// assertion) for the exit; SIGKILL after that.
    pub fn signal_and_wait(&mut self, sig: i32, patience: Duration) -> std::process::Output {
        // SAFETY: plain kill(2) on our own child's pid.
        unsafe { libc::kill(self.pid(), sig) };
        let deadline = Instant::now() + patience;
        let mut child = self.0.take().expect("child");
        while child.try_wait().expect("try_wait").is_none() {
            if Instant::now() > deadline {
                let _ = child.kill();
                break;
            }
            std::thread::sleep(Duration::from_millis(20));
        }
        child.wait_with_output().expect("wait")
    }
}

impl Drop for ChildGuard {
    fn drop(&mut self) {
        if let Some(mut c) = self.0.take() {
            let _ = c.kill();
            let _ = c.wait();
        }
    }
}

/// Rows of a CSV file as fields.
pub fn csv_rows(path: &Path) -> Vec<Vec<String>> {
    std::fs::read_to_string(path)
        .expect("read csv")
        .lines()
        .map(|l| l.split(',').map(str::to_owned).collect())
        .collect()
}
