//! The FDI processes as children of the launcher: found beside the
//! launcher's own executable (built by cargo if missing), started with
//! their stderr copied line by line into a rotating `<name>.log` in the
//! state directory, restarted when supervised, and stopped in order.

use std::io::{BufRead, Write};
use std::os::unix::process::CommandExt;
use std::path::{Path, PathBuf};
use std::process::{Child, ChildStderr, Command, ExitStatus, Stdio};
use std::time::Duration;

use runtime::{RotatingLog, StorageConfig};

/// Where the process binaries are: beside the launcher. Under `cargo run`
/// they are (re)built first with the launcher's profile, so a fresh clone
/// needs nothing but `cargo run --release -- demo` and a stale binary is
/// never run. Only the binaries in `needed` must exist.
pub fn binaries_dir(needed: &[&str]) -> anyhow::Result<PathBuf> {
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
        if needed.contains(&"plant-link") {
            cmd.args(["-p", "plant-link"]);
        }
        if dir.ends_with("release") {
            cmd.arg("--release");
        }
        // a fresh clone builds them all here (minutes): say so, on one line
        let t0 = std::time::Instant::now();
        eprint!(
            "fdi: building the process binaries (cargo build -p acquisition -p estimator -p classifier) … "
        );
        let st = cmd.status()?;
        eprintln!(
            "{} in {:.1} s",
            if st.success() { "done" } else { "failed" },
            t0.elapsed().as_secs_f64()
        );
        anyhow::ensure!(st.success(), "building the process binaries failed");
    }
    let missing: Vec<&str> = needed.iter().copied().filter(|b| !dir.join(b).exists()).collect();
    anyhow::ensure!(
        missing.is_empty(),
        "{} not found beside {}; install the binaries in one directory",
        missing.join(", "),
        exe.display()
    );
    Ok(dir)
}

/// How a child's stdout is connected.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum Stdout {
    /// The launcher's terminal (the classifier's dashboard).
    Inherit,
    /// Piped to the launcher (board-sim's ready line).
    Piped,
    /// Nowhere.
    Null,
}

/// Where a child's stderr goes: a rotating log in the state directory.
#[derive(Debug, Clone)]
pub struct LogSpec {
    /// The log file (`<state dir>/<name>.log`).
    pub path: PathBuf,
    /// `[storage]`.
    pub storage: StorageConfig,
    /// The state directory (the budget).
    pub state_dir: PathBuf,
}

/// A child process of the launcher. Killed if still running when dropped,
/// and by the kernel if the launcher dies (PR_SET_PDEATHSIG).
#[derive(Debug)]
pub struct Proc {
    /// Its name.
    pub name: &'static str,
    bin: PathBuf,
    args: Vec<String>,
    out: Stdout,
    log: LogSpec,
    /// `None` until it is first started ([`Proc::launch`]).
    child: Option<Child>,
    status: Option<ExitStatus>,
}

fn copy_stderr(name: &'static str, err: ChildStderr, spec: &LogSpec) -> anyhow::Result<()> {
    let header = format!("# {name} log (stderr, one line per event)");
    let mut log =
        RotatingLog::open("process log", &spec.path, &header, spec.storage, &spec.state_dir)?;
    std::thread::Builder::new().name(format!("log-{name}")).spawn(move || {
        let mut reader = std::io::BufReader::new(err);
        let mut line = Vec::with_capacity(256);
        loop {
            line.clear();
            match reader.read_until(b'\n', &mut line) {
                Ok(0) | Err(_) => break,
                Ok(_) => {
                    if line.last() != Some(&b'\n') {
                        line.push(b'\n');
                    }
                    if !log.write_rows(&line, 1) {
                        // The disk does not take it: the launcher's stderr
                        // (the journal) does, so nothing said is lost.
                        let mut err = std::io::stderr().lock();
                        let _ = write!(err, "{name}: ");
                        let _ = err.write_all(&line);
                    }
                }
            }
        }
        let _ = log.sync();
    })?;
    Ok(())
}

/// The umask the launcher started with ([`remember_umask`]).
static UMASK: std::sync::OnceLock<libc::mode_t> = std::sync::OnceLock::new();

fn read_umask() -> libc::mode_t {
    // SAFETY: umask(2) cannot fail; the old mask is put back at once.
    unsafe {
        let old = libc::umask(0o022);
        libc::umask(old);
        old
    }
}

/// Records the process's umask; call first thing in `main`, before any
/// thread or iceoryx2 port exists. iceoryx2 0.10 changes the umask of the
/// whole process for a moment while it binds an event socket, and a child
/// forked in that moment would inherit 0177 (files only their owner may
/// read); children get the recorded one instead.
pub fn remember_umask() {
    UMASK.get_or_init(read_umask);
}

fn spawn(
    name: &'static str,
    bin: &Path,
    args: &[String],
    out: Stdout,
    log: &LogSpec,
) -> anyhow::Result<Child> {
    let mut cmd = Command::new(bin);
    cmd.args(args).stdin(Stdio::null()).stderr(Stdio::piped());
    // The launcher is the children's supervisor: a systemd socket or
    // watchdog meant for it must not reach them.
    for var in ["NOTIFY_SOCKET", "WATCHDOG_USEC", "WATCHDOG_PID"] {
        cmd.env_remove(var);
    }
    match out {
        Stdout::Inherit => {
            cmd.stdin(Stdio::inherit()).stdout(Stdio::inherit());
        }
        Stdout::Piped => {
            cmd.stdout(Stdio::piped());
        }
        Stdout::Null => {
            cmd.stdout(Stdio::null());
        }
    }
    let umask = *UMASK.get_or_init(read_umask);
    // SAFETY: prctl and umask are async-signal-safe; nothing else runs
    // between fork and exec.
    unsafe {
        cmd.pre_exec(move || {
            libc::prctl(libc::PR_SET_PDEATHSIG, libc::SIGKILL);
            libc::umask(umask);
            Ok(())
        });
    }
    let mut child = cmd.spawn().map_err(|e| anyhow::anyhow!("starting {}: {e}", bin.display()))?;
    if let Some(err) = child.stderr.take() {
        copy_stderr(name, err, log)?;
    }
    Ok(child)
}

impl Proc {
    /// A process that will run `bin` with `args` once [`Proc::launch`]ed;
    /// stderr goes to the log `log`, stdout as `out` says.
    fn prepare(
        name: &'static str,
        bin: &Path,
        args: Vec<String>,
        out: Stdout,
        log: LogSpec,
    ) -> Self {
        Self { name, bin: bin.to_owned(), args, out, log, child: None, status: None }
    }

    /// The process that `args` describe, from `bins` (the typed command
    /// line of [`runtime::args`]), not started yet.
    pub fn prepare_typed<A: runtime::args::ProcessArgs>(
        bins: &Path,
        args: &A,
        out: Stdout,
        log: LogSpec,
    ) -> Self {
        let argv = args.to_args().into_iter().map(|a| a.to_string_lossy().into_owned()).collect();
        Self::prepare(A::BINARY, &bins.join(A::BINARY), argv, out, log)
    }

    /// Starts it: the first time, or again with the same arguments after
    /// it exited.
    pub fn launch(&mut self) -> anyhow::Result<()> {
        self.child = Some(spawn(self.name, &self.bin, &self.args, self.out, &self.log)?);
        self.status = None;
        Ok(())
    }

    /// Its log file.
    pub fn log_path(&self) -> &Path {
        &self.log.path
    }

    /// The process id, once started.
    pub fn pid(&self) -> Option<u32> {
        self.child.as_ref().map(Child::id)
    }

    /// Reads the child's stdout until a line starting with `prefix`.
    pub fn wait_line(&mut self, prefix: &str) -> anyhow::Result<String> {
        let out = self
            .child
            .as_mut()
            .and_then(|c| c.stdout.take())
            .ok_or_else(|| anyhow::anyhow!("{} has no stdout", self.name))?;
        let mut reader = std::io::BufReader::new(out);
        let mut line = String::new();
        loop {
            line.clear();
            if reader.read_line(&mut line)? == 0 {
                anyhow::bail!(
                    "{} exited before it was ready (see {})",
                    self.name,
                    self.log.path.display()
                );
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
            self.status = self.child.as_mut().and_then(|c| c.try_wait().ok().flatten());
        }
        self.status
    }

    /// Sends `sig`.
    pub fn signal(&self, sig: i32) {
        if let (None, Some(c)) = (self.status, &self.child) {
            // SAFETY: kill(2) on our own child.
            unsafe { libc::kill(c.id() as i32, sig) };
        }
    }

    /// SIGTERM, then up to `grace` for it to exit, then SIGKILL.
    pub fn stop(&mut self, grace: Duration) -> ExitStatus {
        use std::os::unix::process::ExitStatusExt as _;
        if self.child.is_none() {
            // Never started (its port never appeared): nothing to stop.
            return ExitStatus::from_raw(0);
        }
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
        let child = self.child.as_mut().expect("started");
        let _ = child.kill();
        let s = child.wait().expect("wait after kill");
        self.status = Some(s);
        s
    }
}

impl Drop for Proc {
    fn drop(&mut self) {
        if self.exited().is_none()
            && let Some(c) = &mut self.child
        {
            let _ = c.kill();
            let _ = c.wait();
        }
    }
}

/// CPU time (user + system), resident and peak resident memory of a
/// running process, from /proc.
pub fn usage(pid: u32) -> Option<(Duration, u64)> {
    let stat = std::fs::read_to_string(format!("/proc/{pid}/stat")).ok()?;
    // Fields after the command name (which is in parentheses and may hold spaces).
    let rest = &stat[stat.rfind(')')? + 2..];
    let f: Vec<&str> = rest.split_whitespace().collect();
    let ticks: u64 = f.get(11)?.parse::<u64>().ok()? + f.get(12)?.parse::<u64>().ok()?;
    // SAFETY: sysconf has no preconditions.
    let hz = unsafe { libc::sysconf(libc::_SC_CLK_TCK) }.max(1) as u64;
    let hwm_kb = status_kb(pid, "VmHWM:")?;
    Some((Duration::from_millis(ticks * 1000 / hz), hwm_kb * 1024))
}

/// A `kB` field of `/proc/<pid>/status` (e.g. `VmRSS:`).
fn status_kb(pid: u32, field: &str) -> Option<u64> {
    let status = std::fs::read_to_string(format!("/proc/{pid}/status")).ok()?;
    status.lines().find(|l| l.starts_with(field))?.split_whitespace().nth(1)?.parse().ok()
}

/// What a process has used so far, summed over its threads: CPU time (ns,
/// `/proc/<pid>/task/*/schedstat`), context switches (voluntary and not,
/// `/proc/<pid>/task/*/status`: every time a thread went to sleep or was
/// preempted, i.e. its wake-ups), and memory (`/proc/<pid>/status`).
#[derive(Debug, Clone, Copy, Default, PartialEq, Eq)]
pub struct Usage {
    /// CPU time on all threads (ns).
    pub cpu_ns: u64,
    /// Context switches of all threads.
    pub switches: u64,
    /// Resident memory now (bytes).
    pub rss: u64,
    /// Peak resident memory (bytes).
    pub hwm: u64,
}

impl Usage {
    /// Reads the usage of `pid`; `None` once it has exited.
    pub fn of(pid: u32) -> Option<Self> {
        let mut u = Self::default();
        for task in std::fs::read_dir(format!("/proc/{pid}/task")).ok()?.flatten() {
            let dir = task.path();
            // A thread may end between the listing and the read.
            if let Ok(s) = std::fs::read_to_string(dir.join("schedstat")) {
                u.cpu_ns += s.split_whitespace().next().and_then(|v| v.parse().ok()).unwrap_or(0);
            }
            if let Ok(s) = std::fs::read_to_string(dir.join("status")) {
                for l in s.lines() {
                    if let Some(v) = l
                        .strip_prefix("voluntary_ctxt_switches:")
                        .or_else(|| l.strip_prefix("nonvoluntary_ctxt_switches:"))
                    {
                        u.switches += v.trim().parse::<u64>().unwrap_or(0);
                    }
                }
            }
        }
        u.rss = status_kb(pid, "VmRSS:")? * 1024;
        u.hwm = status_kb(pid, "VmHWM:")? * 1024;
        Some(u)
    }

    /// What was used between `earlier` and `self` (memory: `self`'s).
    pub fn since(&self, earlier: &Self) -> Self {
        Self {
            cpu_ns: self.cpu_ns.saturating_sub(earlier.cpu_ns),
            switches: self.switches.saturating_sub(earlier.switches),
            rss: self.rss,
            hwm: self.hwm,
        }
    }
}

/// A supervised child's restart schedule: 1 s, doubling to 30 s, back to
/// 1 s once it has run for a minute.
#[derive(Debug, Clone, Copy, Default)]
pub struct Backoff {
    /// When the next start is due, if the child is down.
    pub due_ns: Option<u64>,
    delay_ns: u64,
    started_ns: u64,
}

const BACKOFF_MIN_NS: u64 = 1_000_000_000;
const BACKOFF_MAX_NS: u64 = 30_000_000_000;
const BACKOFF_RESET_NS: u64 = 60_000_000_000;

impl Backoff {
    /// A child started at `now_ns`.
    pub fn started(now_ns: u64) -> Self {
        Self { started_ns: now_ns, ..Self::default() }
    }

    /// The child exited at `now_ns`: schedules its restart and returns the delay.
    pub fn exited(&mut self, now_ns: u64) -> Duration {
        self.delay_ns = if now_ns - self.started_ns >= BACKOFF_RESET_NS || self.delay_ns == 0 {
            BACKOFF_MIN_NS
        } else {
            (self.delay_ns * 2).min(BACKOFF_MAX_NS)
        };
        self.due_ns = Some(now_ns + self.delay_ns);
        Duration::from_nanos(self.delay_ns)
    }

    /// Whether a restart is due at `now_ns` (then it counts as started).
    pub fn due(&mut self, now_ns: u64) -> bool {
        match self.due_ns {
            Some(d) if now_ns >= d => {
                self.due_ns = None;
                self.started_ns = now_ns;
                true
            }
            _ => false,
        }
    }

    /// A restart failed at `now_ns`: try again after the same delay.
    pub fn retry(&mut self, now_ns: u64) {
        self.due_ns = Some(now_ns + self.delay_ns.max(BACKOFF_MIN_NS));
    }
}

/// Sends SIGTERM to every process of `procs` that still runs, then waits
/// up to `grace` for all of them together, then SIGKILLs the rest.
/// Returns how each ended, in the order of `procs`.
pub fn stop_all(procs: &mut [&mut Proc], grace: Duration) -> Vec<ExitStatus> {
    for p in procs.iter() {
        if p.status.is_none() {
            p.signal(libc::SIGTERM);
        }
    }
    let end = shared::monotonic_ns() + grace.as_nanos() as u64;
    procs
        .iter_mut()
        .map(|p| p.stop(Duration::from_nanos(end.saturating_sub(shared::monotonic_ns()))))
        .collect()
}
