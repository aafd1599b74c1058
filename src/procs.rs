//! The FDI processes as children of the launcher: found beside the
//! launcher's own executable (built by cargo if missing), started with their
//! stderr in the run directory, and stopped in order.

use std::fs::File;
use std::os::unix::process::CommandExt;
use std::path::{Path, PathBuf};
use std::process::{Child, Command, ExitStatus, Stdio};
use std::time::Duration;

/// The binaries of the system.
pub const BINARIES: [&str; 4] = ["board-sim", "acquisition", "estimator", "classifier"];

/// Where the process binaries are: beside the launcher. Under `cargo run`
/// they are (re)built first with the launcher's profile, so a fresh clone
/// needs nothing but `cargo run --release -- demo` and a stale binary is
/// never run.
pub fn binaries_dir() -> anyhow::Result<PathBuf> {
    let exe = std::env::current_exe()?;
    let dir = exe.parent().map(Path::to_owned).unwrap_or_default();
    if let Ok(cargo) = std::env::var("CARGO") {
        let mut cmd = Command::new(cargo);
        cmd.args([
            "build",
            "--quiet",
            "--bins",
            "-p",
            "acquisition",
            "-p",
            "estimator",
            "-p",
            "classifier",
        ]);
        if dir.ends_with("release") {
            cmd.arg("--release");
        }
        let st = cmd.status()?;
        anyhow::ensure!(st.success(), "building the process binaries failed");
    }
    let missing: Vec<&str> = BINARIES.iter().copied().filter(|b| !dir.join(b).exists()).collect();
    anyhow::ensure!(
        missing.is_empty(),
        "{} not found beside {}; install all five binaries in one directory",
        missing.join(", "),
        exe.display()
    );
    Ok(dir)
}

/// A child process of the launcher. Killed if still running when dropped,
/// and by the kernel if the launcher dies (PR_SET_PDEATHSIG).
#[derive(Debug)]
pub struct Proc {
    /// Its name.
    pub name: &'static str,
    child: Child,
    status: Option<ExitStatus>,
}

/// How a child's standard streams are connected.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum Stdout {
    /// The launcher's terminal (the classifier's dashboard).
    Inherit,
    /// Piped to the launcher (board-sim's ready line).
    Piped,
    /// Into the log file too.
    Log,
}

impl Proc {
    /// Starts `bin` with `args`; stderr goes to `log` (and stdout as `out` says).
    pub fn start(
        name: &'static str,
        bin: &Path,
        args: &[String],
        log: &Path,
        out: Stdout,
    ) -> anyhow::Result<Self> {
        let err = File::create(log)?;
        let mut cmd = Command::new(bin);
        cmd.args(args).stdin(Stdio::null()).stderr(err.try_clone()?);
        match out {
            Stdout::Inherit => {
                cmd.stdin(Stdio::inherit()).stdout(Stdio::inherit());
            }
            Stdout::Piped => {
                cmd.stdout(Stdio::piped());
            }
            Stdout::Log => {
                cmd.stdout(err);
            }
        }
        // SAFETY: prctl is async-signal-safe; nothing else runs between fork and exec.
        unsafe {
            cmd.pre_exec(|| {
                libc::prctl(libc::PR_SET_PDEATHSIG, libc::SIGKILL);
                Ok(())
            });
        }
        let child = cmd.spawn().map_err(|e| anyhow::anyhow!("starting {}: {e}", bin.display()))?;
        Ok(Self { name, child, status: None })
    }

    /// The process id.
    pub fn pid(&self) -> u32 {
        self.child.id()
    }

    /// Reads the child's stdout until a line starting with `prefix`.
    pub fn wait_line(&mut self, prefix: &str) -> anyhow::Result<String> {
        use std::io::BufRead;
        let out = self
            .child
            .stdout
            .take()
            .ok_or_else(|| anyhow::anyhow!("{} has no stdout", self.name))?;
        let mut reader = std::io::BufReader::new(out);
        let mut line = String::new();
        loop {
            line.clear();
            if reader.read_line(&mut line)? == 0 {
                anyhow::bail!("{} exited before it was ready (see its log)", self.name);
            }
            if line.starts_with(prefix) {
                // Keep reading (and discarding) its stdout so it never blocks on a full pipe.
                std::thread::spawn(move || {
                    let mut sink = String::new();
                    while reader.read_line(&mut sink).is_ok_and(|n| n > 0) {
                        sink.clear();
                    }
                });
                return Ok(line.trim_end().to_owned());
            }
        }
    }

    /// The exit status if it has exited.
    pub fn exited(&mut self) -> Option<ExitStatus> {
        if self.status.is_none() {
            self.status = self.child.try_wait().ok().flatten();
        }
        self.status
    }

    /// Sends `sig`.
    pub fn signal(&self, sig: i32) {
        if self.status.is_none() {
            // SAFETY: kill(2) on our own child.
            unsafe { libc::kill(self.child.id() as i32, sig) };
        }
    }

    /// SIGTERM, then up to `grace` for it to exit, then SIGKILL.
    pub fn stop(&mut self, grace: Duration) -> ExitStatus {
        if let Some(s) = self.exited() {
            return s;
        }
        self.signal(libc::SIGTERM);
        let end = shared::monotonic_ns() + grace.as_nanos() as u64;
        while shared::monotonic_ns() < end {
            if let Some(s) = self.exited() {
                return s;
            }
            std::thread::sleep(Duration::from_millis(20));
        }
        let _ = self.child.kill();
        let s = self.child.wait().expect("wait after kill");
        self.status = Some(s);
        s
    }
}

impl Drop for Proc {
    fn drop(&mut self) {
        if self.exited().is_none() {
            let _ = self.child.kill();
            let _ = self.child.wait();
        }
    }
}

/// CPU time (user + system) and peak resident memory of a running process,
/// from /proc.
pub fn usage(pid: u32) -> Option<(Duration, u64)> {
    let stat = std::fs::read_to_string(format!("/proc/{pid}/stat")).ok()?;
    // Fields after the command name (which is in parentheses and may hold spaces).
    let rest = &stat[stat.rfind(')')? + 2..];
    let f: Vec<&str> = rest.split_whitespace().collect();
    let ticks: u64 = f.get(11)?.parse::<u64>().ok()? + f.get(12)?.parse::<u64>().ok()?;
    // SAFETY: sysconf has no preconditions.
    let hz = unsafe { libc::sysconf(libc::_SC_CLK_TCK) }.max(1) as u64;
    let status = std::fs::read_to_string(format!("/proc/{pid}/status")).ok()?;
    let hwm_kb: u64 = status
        .lines()
        .find(|l| l.starts_with("VmHWM:"))?
        .split_whitespace()
        .nth(1)?
        .parse()
        .ok()?;
    Some((Duration::from_millis(ticks * 1000 / hz), hwm_kb * 1024))
}
