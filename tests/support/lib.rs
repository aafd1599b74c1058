//! Helpers for the system tests: find the built binaries, spawn them as
//! children that die with the test, unique instance names and temp dirs,
//! and a watchdog so a stuck test fails instead of hanging CI.
#![warn(missing_docs)]

pub use fdi_testkit::{Proc, TempDir, Watchdog, state_root, until, watchdog};

/// A fresh instance name: `<tag>-<pid>-<n>`.
pub fn instance(tag: &str) -> String {
    fdi_testkit::unique(tag)
}

use std::os::unix::process::CommandExt;
use std::path::{Path, PathBuf};
use std::process::{Command, Stdio};

/// The directory holding this test's build (`target/<profile>`).
pub fn target_dir() -> PathBuf {
    let exe = std::env::current_exe().expect("current exe");
    // target/<profile>/deps/system-xxxx → target/<profile>
    exe.parent().and_then(Path::parent).expect("target dir").to_owned()
}

/// Path of a workspace binary. The first call in a test process builds
/// every binary of the workspace with the test's profile (a no-op when they
/// are fresh), so a test never runs a stale or missing binary.
pub fn bin(name: &str) -> PathBuf {
    static BUILD: std::sync::Once = std::sync::Once::new();
    BUILD.call_once(|| {
        let cargo = std::env::var("CARGO").unwrap_or_else(|_| "cargo".into());
        let mut cmd = Command::new(cargo);
        cmd.args(["build", "--bins", "--workspace", "--quiet"]);
        // Not an umask caught from iceoryx2 in another test's thread (see
        // Proc::spawn_keeping_stderr): binaries only root could run.
        // SAFETY: umask is async-signal-safe.
        unsafe {
            cmd.pre_exec(|| {
                libc::umask(0o022);
                Ok(())
            });
        }
        if target_dir().ends_with("release") {
            cmd.arg("--release");
        }
        let st = cmd.status().expect("running cargo build");
        assert!(st.success(), "cargo build of the binaries failed");
    });
    let path = target_dir().join(name);
    assert!(path.exists(), "{} not built", path.display());
    path
}

/// Starts board-sim on a pseudo-terminal at `link`, waits for it to be up.
pub fn board_sim(link: &Path, instance: &str, extra: &[&str]) -> Proc {
    let mut cmd = Command::new(bin("board-sim"));
    cmd.env("RUST_LOG", std::env::var("FDI_TEST_LOG").unwrap_or_else(|_| "warn".into()));
    cmd.arg("--link").arg(link).args(["--instance", instance]).args(extra);
    let mut p = Proc::spawn("board-sim", cmd);
    p.wait_line("ready");
    p
}

/// Starts acquisition on `port` (a board-sim link), lossless, under `instance`.
pub fn acquisition(port: &Path, instance: &str, extra: &[&str]) -> Proc {
    let mut cmd = Command::new(bin("acquisition"));
    cmd.env("RUST_LOG", std::env::var("FDI_TEST_LOG").unwrap_or_else(|_| "warn".into()));
    cmd.arg("--port").arg(port).args(["--instance", instance]).args(extra);
    Proc::spawn("acquisition", cmd)
}

/// The repository's root (the tests crate's parent).
pub fn repo_root() -> PathBuf {
    Path::new(env!("CARGO_MANIFEST_DIR")).parent().expect("repository root").to_owned()
}

/// Makes sure the distribution's packages `pkgs` are installed
/// (`tools/need.sh`, apt-get as root), so a test on a fresh machine has
/// the tools it runs.
pub fn need(pkgs: &[&str]) {
    let st = Command::new("bash")
        .arg(repo_root().join("tools/need.sh"))
        .args(pkgs)
        .status()
        .expect("running tools/need.sh");
    assert!(st.success(), "tools/need.sh {} failed", pkgs.join(" "));
}

/// One row of the launcher's `timeline.csv`.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Row {
    /// Frame sequence number.
    pub seq: u64,
    /// Motor time (s).
    pub t: f64,
    /// True class, −1 if the frame had no truth.
    pub truth: i32,
    /// Reported class.
    pub reported: i32,
    /// R̂ (Ω).
    pub r_ohm: f64,
    /// The board's true R (Ω); NaN without a truth.
    pub true_r: f64,
    /// The diagnosis state.
    pub state: shared::DiagnosisState,
}

/// What `fdi demo --fast` left: its timeline, printed summary and latency log.
#[derive(Debug)]
pub struct Demo {
    /// `timeline.csv`.
    pub rows: Vec<Row>,
    /// What it printed.
    pub summary: String,
    /// `latency.hlog`.
    pub hlog: Vec<u8>,
    /// The PNG plots that were written (name, first bytes).
    pub plots: Vec<(String, Vec<u8>)>,
    /// The classifier's `diagnosis.csv`.
    pub log: String,
}

/// Runs `fdi demo --fast` on `scenario` and returns its timeline and summary.
pub fn demo_fast(tag: &str, scenario: &str, seed: u64) -> (Vec<Row>, String) {
    let d = demo(tag, scenario, seed);
    (d.rows, d.summary)
}

/// Runs `cmd` (named `what` in messages) to its end and returns its stdout;
/// fails the test if it does not succeed.
pub fn stdout_of_success(what: &str, cmd: Command) -> String {
    use std::io::Read;
    let mut p = Proc::spawn(what, cmd);
    let mut out = String::new();
    p.child.stdout.take().expect("stdout").read_to_string(&mut out).expect("reading its output");
    let st = p.wait();
    assert!(st.success(), "{what} failed ({st}):\n{out}");
    out
}

/// Runs `fdi demo --fast` on `scenario`.
pub fn demo(tag: &str, scenario: &str, seed: u64) -> Demo {
    demo_with(tag, scenario, seed, &[])
}

/// Runs `fdi demo --fast` on `scenario` with `extra` arguments (e.g. `--config`).
pub fn demo_with(tag: &str, scenario: &str, seed: u64, extra: &[&str]) -> Demo {
    let dir = TempDir::new(tag);
    let inst = instance(tag);
    let mut cmd = Command::new(bin("fdi"));
    cmd.env_remove("CARGO");
    cmd.args([
        "demo",
        "--fast",
        "--screen",
        "off",
        "--scenario",
        scenario,
        "--seed",
        &seed.to_string(),
    ])
    .args(["--instance", &inst])
    .args(extra)
    .arg("--out")
    .arg(dir.path());
    let out = stdout_of_success("fdi demo", cmd);
    let text = std::fs::read_to_string(dir.join("timeline.csv")).expect("timeline.csv");
    let rows = text
        .lines()
        .skip(1)
        .map(|l| {
            let f: Vec<&str> = l.split(',').collect();
            Row {
                seq: f[0].parse().unwrap(),
                t: f[1].parse().unwrap(),
                truth: f[2].parse().unwrap(),
                reported: f[3].parse().unwrap(),
                r_ohm: f[5].parse().unwrap(),
                true_r: f[8].parse().unwrap(),
                state: shared::DiagnosisState::parse(f[9]).expect("a diagnosis state"),
            }
        })
        .collect();
    let hlog = std::fs::read(dir.join("latency.hlog")).expect("latency.hlog");
    let plots = ["estimates.png", "classes.png", "latency.png"]
        .iter()
        .filter_map(|n| {
            std::fs::read(dir.join(n)).ok().map(|b| (n.to_string(), b[..8.min(b.len())].to_vec()))
        })
        .collect();
    let log = std::fs::read_to_string(dir.join("diagnosis.csv")).expect("diagnosis.csv");
    Demo { rows, summary: out, hlog, plots, log }
}

/// Starts `name` (a workspace binary) with `args`, logs at warn.
pub fn process(name: &str, args: &[&str]) -> Proc {
    let mut cmd = Command::new(bin(name));
    cmd.env("RUST_LOG", std::env::var("FDI_TEST_LOG").unwrap_or_else(|_| "warn".into()));
    cmd.args(args);
    Proc::spawn(name, cmd)
}

/// Runs `name` with `args` to its end; returns (success, stderr).
pub fn run_to_end(name: &str, args: &[&str]) -> (bool, String) {
    let out = Command::new(bin(name))
        .args(args)
        .env_remove("CARGO")
        .env("STATE_DIRECTORY", state_root())
        .env("RUST_LOG", "info")
        .stdin(Stdio::null())
        .output()
        .unwrap_or_else(|e| panic!("running {name}: {e}"));
    (out.status.success(), String::from_utf8_lossy(&out.stderr).into_owned())
}
