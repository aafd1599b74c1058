//! The skeleton every FDI process shares, written once:
//!
//! ```text
//! Binary::run: parse (usage error: one line, exit 2) → logging → the process's run → exit code
//!   Process::start: instance name checked → instance lock → SIGINT/SIGTERM → iceoryx2 node
//!   (the process opens its ports and starts its threads)
//!   Process::ready: real time applied last → READY=1
//!   loop { one wait (crate::wait) → one step of the state machine → Process::tick (WATCHDOG=1 when due) }
//!   Process::stopping: STOPPING=1 → (final checkpoint, flush, token returned) → drop: lock released
//! ```
//!
//! A process supplies its state machine and its ports; this module supplies
//! the rest, so each binary's `main` is a few lines and each `run` is
//! wiring. Errors reach the terminal through [`one_line`], the one error
//! formatter of every binary.

use std::fmt;
use std::process::ExitCode;

use iceoryx2::prelude::*;
use shared::IpcError;

use crate::lock::{InstanceLock, LockError};
use crate::realtime::Realtime;
use crate::supervisor::{self, Watchdog};

/// An error and its causes on one line: each cause whose text the message
/// does not already hold is appended after `: `, and white space (a
/// multi-line message from toml or clap) is folded.
pub fn one_line(e: &(dyn std::error::Error + 'static)) -> String {
    let mut text = e.to_string();
    let mut source = e.source();
    while let Some(cause) = source {
        let t = cause.to_string();
        if !text.contains(&t) {
            text.push_str(": ");
            text.push_str(&t);
        }
        source = cause.source();
    }
    text.split_whitespace().collect::<Vec<_>>().join(" ")
}

/// The `main` of a binary: parses its command line, sets up logging, runs
/// it and turns the outcome into the exit code, with every failure as one
/// line `<name>: <what is wrong>` on stderr.
///
/// ```ignore
/// fn main() -> ExitCode {
///     Binary::new("estimator").run(|cli: Cli| estimator::main(cli.a))
/// }
/// ```
#[derive(Debug, Clone, Copy)]
pub struct Binary {
    name: &'static str,
    logging: bool,
}

impl Binary {
    /// The binary `name`. By default, it logs to stderr at `info` (`RUST_LOG`
    /// overrides) from before its run starts ([`crate::logging::init`]).
    pub fn new(name: &'static str) -> Self {
        Self { name, logging: true }
    }

    /// The run sets up logging itself (the classifier, whose logs go to
    /// its dashboard while that owns the terminal).
    pub fn logging_by_run(mut self) -> Self {
        self.logging = false;
        self
    }

    /// Parses `A` ([`crate::args::parse_or_exit`]: `--help` exits 0, a usage
    /// error exits 2 with one line), then runs `run`: `Ok` exits 0, an
    /// error prints `name: <one line>` and exits 1.
    pub fn run<A: clap::Parser>(self, run: impl FnOnce(A) -> anyhow::Result<()>) -> ExitCode {
        let args: A = crate::args::parse_or_exit(self.name);
        if self.logging {
            crate::logging::init("info");
        }
        self.finish(run(args))
    }

    /// The exit code of `outcome`, its error printed as [`Binary::run`] does.
    pub fn finish(self, outcome: anyhow::Result<()>) -> ExitCode {
        match outcome {
            Ok(()) => ExitCode::SUCCESS,
            Err(e) => {
                eprintln!("{}: {}", self.name, one_line(e.as_ref()));
                ExitCode::FAILURE
            }
        }
    }
}

/// Why a process could not start.
#[derive(Debug, thiserror::Error)]
pub enum StartError {
    /// Another process of the same kind runs this instance.
    #[error(transparent)]
    Lock(#[from] LockError),
    /// The instance name, or iceoryx2, failed.
    #[error(transparent)]
    Ipc(#[from] IpcError),
    /// A signal handler could not be installed.
    #[error("cannot install the SIGINT/SIGTERM handlers ({0})")]
    Signals(std::io::Error),
}

/// A running process of an instance: its lock held, its stop signals
/// installed, its iceoryx2 node made, and its systemd notifications.
/// Dropping it releases the lock.
pub struct Process {
    kind: &'static str,
    instance: String,
    watchdog: Watchdog,
    node: Node<ipc::Service>,
    _lock: InstanceLock,
}

impl fmt::Debug for Process {
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        f.debug_struct("Process")
            .field("kind", &self.kind)
            .field("instance", &self.instance)
            .finish_non_exhaustive()
    }
}

impl Process {
    /// The start of every process of kind `kind` (`acquisition`,
    /// `estimator`, …) for `instance`, in this order: the name is checked,
    /// the instance lock is taken (one process of a kind per instance,
    /// before any port exists), SIGINT / SIGTERM are installed (without
    /// `SA_RESTART`, so a blocked wait returns at once), and the iceoryx2
    /// node `kind` is made.
    pub fn start(kind: &'static str, instance: &str) -> Result<Self, StartError> {
        shared::ipc::validate_instance(instance)?;
        let lock = InstanceLock::acquire(instance, kind)?;
        shared::shutdown::install().map_err(StartError::Signals)?;
        let node = shared::ipc::node(kind)?;
        Ok(Self {
            kind,
            instance: instance.to_owned(),
            watchdog: Watchdog::from_env(),
            node,
            _lock: lock,
        })
    }

    /// The iceoryx2 node, to open the process's ports on.
    pub fn node(&self) -> &Node<ipc::Service> {
        &self.node
    }

    /// The instance name.
    pub fn instance(&self) -> &str {
        &self.instance
    }

    /// The process kind (its lock and node name).
    pub fn kind(&self) -> &'static str {
        self.kind
    }

    /// The process is set up: applies the real-time wishes of `realtime` to
    /// the calling thread, last (its other threads are started and keep
    /// normal priority; its segments are mapped), logs each refused wish
    /// once, and tells systemd `READY=1` with `status`.
    pub fn ready(&mut self, realtime: &Realtime, status: &str) {
        for warning in realtime.apply() {
            tracing::warn!("{warning}");
        }
        supervisor::ready(status);
        self.watchdog.tick(shared::monotonic_ns());
    }

    /// One turn of the loop at `now_ns`: `WATCHDOG=1` when one is due.
    pub fn tick(&mut self, now_ns: u64) {
        self.watchdog.tick(now_ns);
    }

    /// False once SIGINT or SIGTERM has come (or [`shared::shutdown::request`]).
    pub fn running(&self) -> bool {
        !shared::shutdown::requested()
    }

    /// Tells systemd `STOPPING=1`: what follows is the process's final
    /// checkpoint, flush and token return.
    pub fn stopping(&self) {
        supervisor::stopping();
    }

    /// What asked the process to stop: `SIGINT`, `SIGTERM` or `request`.
    pub fn stop_reason(&self) -> &'static str {
        match shared::shutdown::signal() {
            libc::SIGINT => "SIGINT",
            libc::SIGTERM => "SIGTERM",
            _ => "request",
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[derive(Debug)]
    struct Outer(std::io::Error);

    impl fmt::Display for Outer {
        fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
            f.write_str("cannot open x.toml")
        }
    }

    impl std::error::Error for Outer {
        fn source(&self) -> Option<&(dyn std::error::Error + 'static)> {
            Some(&self.0)
        }
    }

    #[test]
    fn one_line_appends_a_cause_the_message_lacks() {
        let sut = Outer(std::io::Error::other("no such file"));
        assert_eq!(one_line(&sut), "cannot open x.toml: no such file");
    }

    #[test]
    fn one_line_does_not_repeat_a_cause_already_said() {
        let e = anyhow::Error::new(std::io::Error::other("disk full"))
            .context("writing the log (disk full)");
        assert_eq!(one_line(e.as_ref()), "writing the log (disk full)");
    }

    #[test]
    fn one_line_folds_a_multi_line_message() {
        let e = std::io::Error::other("TOML parse error\n  |\n1 | [link\n  expected `]`");
        assert_eq!(one_line(&e), "TOML parse error | 1 | [link expected `]`");
    }

    #[test]
    fn a_failed_run_exits_non_zero_and_an_ok_one_zero() {
        let sut = Binary::new("t");
        assert_eq!(sut.finish(Ok(())), ExitCode::SUCCESS);
        assert_eq!(sut.finish(Err(anyhow::anyhow!("bad"))), ExitCode::FAILURE);
    }

    #[test]
    fn a_second_process_of_a_kind_is_refused_with_the_lock_error() {
        let instance = format!("skel-{}", std::process::id());
        let first = Process::start("skeleton-test", &instance).unwrap();
        assert_eq!(first.instance(), instance);
        let e = Process::start("skeleton-test", &instance).unwrap_err();
        assert!(matches!(e, StartError::Lock(_)), "{e}");
        drop(first);
        Process::start("skeleton-test", &instance).unwrap();
    }

    #[test]
    fn a_bad_instance_name_is_refused_before_anything_is_taken() {
        let e = Process::start("skeleton-test", "a/b").unwrap_err();
        assert!(e.to_string().contains("instance name"), "{e}");
    }
}
