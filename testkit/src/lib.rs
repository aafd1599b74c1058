//! What every process test of the workspace needs, in one place: a child
//! process that dies with the test ([`Proc`]), a temporary directory
//! removed after it ([`TempDir`]), unique instance names ([`unique`]), a
//! watchdog that turns a hang into a failure ([`watchdog`]), a counting
//! allocator ([`alloc_count`]), and a bounded
//! wait for a condition ([`until`]). The system tests (`fdi-tests`) and the
//! process tests of each crate use these; none spells its own.
#![warn(missing_docs)]

use std::io::BufRead;
use std::os::unix::process::CommandExt;
use std::path::{Path, PathBuf};
use std::process::{Child, Command, ExitStatus, Output, Stdio};
use std::sync::atomic::{AtomicU32, Ordering};
use std::time::{Duration, Instant};

static COUNTER: AtomicU32 = AtomicU32::new(0);

/// A fresh name: `<tag>-<pid>-<n>` (an instance name, a directory).
pub fn unique(tag: &str) -> String {
    format!("{tag}-{}-{}", std::process::id(), COUNTER.fetch_add(1, Ordering::SeqCst))
}

/// Where processes started without `--state-dir` keep their state
/// (`STATE_DIRECTORY` is set to it for every [`Proc`]): under the temp
/// dir, never `/var/lib/fdi`.
pub fn state_root() -> PathBuf {
    std::env::temp_dir().join("fdi-test-state")
}

/// A temporary directory, removed on drop.
#[derive(Debug)]
pub struct TempDir(PathBuf);

impl TempDir {
    /// Creates `/tmp/fdi-test-<tag>-<pid>-<n>`.
    pub fn new(tag: &str) -> Self {
        let p = std::env::temp_dir().join(format!("fdi-test-{}", unique(tag)));
        std::fs::create_dir_all(&p).expect("temp dir");
        Self(p)
    }

    /// A fresh directory in memory (`/dev/shm`): for a test that writes
    /// gigabytes of logs through a small disk budget, so that how fast it
    /// runs does not depend on the machine's disk.
    pub fn in_memory(tag: &str) -> Self {
        let p = Path::new("/dev/shm").join(format!("fdi-test-{}", unique(tag)));
        std::fs::create_dir_all(&p).expect("temp dir in /dev/shm");
        Self(p)
    }

    /// The directory.
    pub fn path(&self) -> &Path {
        &self.0
    }

    /// A path inside it.
    pub fn join(&self, name: &str) -> PathBuf {
        self.0.join(name)
    }
}

impl Drop for TempDir {
    fn drop(&mut self) {
        let _ = std::fs::remove_dir_all(&self.0);
    }
}

/// A child process, killed (SIGKILL) and reaped when dropped, and killed
/// by the kernel when the thread that started it ends (PR_SET_PDEATHSIG):
/// a failed or aborted test leaves no process behind.
#[derive(Debug)]
pub struct Proc {
    /// The child (its pipes can be taken).
    pub child: Child,
    /// Its name, for messages.
    pub name: String,
    status: Option<ExitStatus>,
}

impl Proc {
    /// Spawns `cmd` with stdin closed, stdout piped and stderr inherited.
    pub fn spawn(name: &str, mut cmd: Command) -> Self {
        cmd.stderr(Stdio::inherit());
        Self::spawn_keeping_stderr(name, cmd)
    }

    /// As [`Proc::spawn`], with stderr as `cmd` sets it (piped, a file).
    pub fn spawn_keeping_stderr(name: &str, mut cmd: Command) -> Self {
        cmd.stdin(Stdio::null()).stdout(Stdio::piped());
        Self::spawn_as_is(name, cmd)
    }

    /// Spawns `cmd` with its stdio as it sets them.
    pub fn spawn_as_is(name: &str, mut cmd: Command) -> Self {
        if !cmd.get_envs().any(|(k, _)| k == "STATE_DIRECTORY") {
            cmd.env("STATE_DIRECTORY", state_root());
        }
        // The machine's /etc/fdi is not the test's (unless a test sets its own).
        if !cmd.get_envs().any(|(k, _)| k == "FDI_CONFIG_DIR") {
            cmd.env("FDI_CONFIG_DIR", std::env::temp_dir().join("fdi-test-no-etc"));
        }
        // SAFETY: prctl and umask are async-signal-safe; nothing else runs
        // between fork and exec.
        unsafe {
            cmd.pre_exec(|| {
                libc::prctl(libc::PR_SET_PDEATHSIG, libc::SIGKILL);
                // iceoryx2 sets the whole process's umask to 0177 for a
                // moment while it binds a socket (another test's thread): a
                // child forked then would inherit it.
                libc::umask(0o022);
                Ok(())
            });
        }
        let child = cmd.spawn().unwrap_or_else(|e| panic!("spawning {name}: {e}"));
        Self { child, name: name.to_owned(), status: None }
    }

    /// The process id.
    pub fn pid(&self) -> i32 {
        self.child.id() as i32
    }

    /// Sends `sig` (unless it has been reaped).
    pub fn signal(&self, sig: i32) {
        if self.status.is_none() {
            // SAFETY: plain kill(2) on our own child's pid.
            unsafe { libc::kill(self.pid(), sig) };
        }
    }

    /// Reads stdout lines until one starts with `prefix`; returns it.
    pub fn wait_line(&mut self, prefix: &str) -> String {
        let out = self.child.stdout.as_mut().expect("piped stdout");
        let mut reader = std::io::BufReader::new(out);
        let mut line = String::new();
        loop {
            line.clear();
            let n = reader.read_line(&mut line).expect("reading child stdout");
            assert!(n > 0, "{} exited before printing {prefix:?}", self.name);
            if line.starts_with(prefix) {
                return line.trim_end().to_owned();
            }
        }
    }

    /// Waits for the exit status (a [`watchdog`] guards against a hang).
    pub fn wait(&mut self) -> ExitStatus {
        if let Some(s) = self.status {
            return s;
        }
        let s = self.child.wait().expect("wait");
        self.status = Some(s);
        s
    }

    /// The exit status if it has exited, without waiting.
    pub fn exited(&mut self) -> Option<ExitStatus> {
        if self.status.is_none() {
            self.status = self.child.try_wait().expect("try_wait");
        }
        self.status
    }

    /// Sends `sig`, waits up to `patience` (a bound, not a timing
    /// assertion), SIGKILL after that; returns the exit and what was left
    /// in the piped stdout and stderr.
    pub fn signal_and_wait(mut self, sig: i32, patience: Duration) -> Output {
        self.signal(sig);
        let deadline = Instant::now() + patience;
        while self.exited().is_none() {
            if Instant::now() > deadline {
                let _ = self.child.kill();
                break;
            }
            std::thread::sleep(Duration::from_millis(20));
        }
        let mut out = Vec::new();
        let mut err = Vec::new();
        use std::io::Read;
        if let Some(mut o) = self.child.stdout.take() {
            let _ = o.read_to_end(&mut out);
        }
        if let Some(mut e) = self.child.stderr.take() {
            let _ = e.read_to_end(&mut err);
        }
        let status = self.wait();
        Output { status, stdout: out, stderr: err }
    }
}

impl Drop for Proc {
    fn drop(&mut self) {
        if self.status.is_none() {
            let _ = self.child.kill();
            let _ = self.child.wait();
        }
    }
}

/// Cancels its watchdog when dropped.
#[derive(Debug)]
pub struct Watchdog(Option<std::sync::mpsc::Sender<()>>);

impl Drop for Watchdog {
    fn drop(&mut self) {
        if let Some(tx) = self.0.take() {
            let _ = tx.send(());
        }
    }
}

/// Fails the whole test binary if the returned guard lives longer than
/// `limit`: a hung test is a failure, never a hang (its children die with
/// it, by PR_SET_PDEATHSIG). Not a timing assertion.
pub fn watchdog(name: &str, limit: Duration) -> Watchdog {
    let (tx, rx) = std::sync::mpsc::channel::<()>();
    let name = name.to_owned();
    std::thread::spawn(move || {
        if let Err(std::sync::mpsc::RecvTimeoutError::Timeout) = rx.recv_timeout(limit) {
            // straight to the descriptor: a test's eprintln! is captured,
            // and the capture is lost with the process
            use std::io::Write as _;
            let _ = writeln!(
                std::io::stderr(),
                "watchdog: test {name} still running after {limit:?}; aborting"
            );
            std::process::exit(101);
        }
    });
    Watchdog(Some(tx))
}

/// Waits for `child` to exit, for at most `limit` (a bound on a hang, not
/// a timing check); past it, kills the child and fails the test.
pub fn exit_within(child: &mut Child, limit: Duration) -> ExitStatus {
    let end = Instant::now() + limit;
    loop {
        if let Some(st) = child.try_wait().expect("waiting for the child") {
            return st;
        }
        if Instant::now() > end {
            let _ = child.kill();
            let _ = child.wait();
            panic!("{child:?} did not exit within {limit:?}");
        }
        std::thread::sleep(Duration::from_millis(20));
    }
}

/// Calls `f` every `step` until it gives a value; fails the test naming
/// `what` if `limit` passes first (a bound on a hang, not a timing check).
pub fn until<T>(
    what: &str,
    limit: Duration,
    step: Duration,
    mut f: impl FnMut() -> Option<T>,
) -> T {
    let end = Instant::now() + limit;
    loop {
        if let Some(v) = f() {
            return v;
        }
        assert!(Instant::now() < end, "{what}: not within {limit:?}");
        std::thread::sleep(step);
    }
}
pub mod alloc_count;
