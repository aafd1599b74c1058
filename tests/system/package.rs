//! The Debian package (`tools/package.sh`, cargo-deb): every file at its
//! path with its mode, the control data and sound maintainer scripts; as
//! root, an install without systemd running, units that pass
//! `systemd-analyze verify`, and a clean purge. And the shipped
//! `/etc/fdi/fdi.toml`: every key of every table, each accepted by the
//! process that reads it once uncommented.
//!
//! dpkg's database and `/usr`, `/etc`, `/var/lib/fdi` are the machine's:
//! only [`deb_installs_without_systemd_verifies_and_purges`] touches them,
//! under [`DPKG`]. Its maintainer scripts run in a mount namespace with a
//! private `/dev/shm`, so the purge (which removes
//! `/dev/shm/fdi.iceoryx2` and the instance locks) cannot pull iceoryx2's
//! files from under the other system tests running beside it.

use std::collections::BTreeSet;
use std::io::BufRead;
use std::path::{Path, PathBuf};
use std::process::{Command, Output, Stdio};
use std::sync::{Mutex, OnceLock};
use std::time::Duration;

use fdi_tests::{Proc, TempDir, bin, instance, need, repo_root, target_dir, watchdog};

/// One test at a time changes what dpkg has installed.
static DPKG: Mutex<()> = Mutex::new(());

/// The lock `tools/need.sh` holds while apt-get runs: dpkg -i waits for it
/// instead of failing on dpkg's own lock when another test installs a tool.
const NEED_LOCK: &str = "/tmp/fdi-need.lock";

/// PATH for dpkg and the maintainer scripts (dpkg wants the sbin dirs).
const SBIN_PATH: &str = "/usr/local/sbin:/usr/local/bin:/usr/sbin:/usr/bin:/sbin:/bin";

/// Runs `cmd` to its end, umask 022: iceoryx2 sets the process's umask for
/// a moment while it binds a socket (another test's, in this process), and
/// a child forked then would inherit it (and cargo-deb, dpkg-deb -x and
/// the maintainer scripts would make files only root can read).
fn output(cmd: &mut Command) -> Output {
    use std::os::unix::process::CommandExt;
    // SAFETY: umask(2) is async-signal-safe and cannot fail.
    unsafe {
        cmd.pre_exec(|| {
            libc::umask(0o022);
            Ok(())
        });
    }
    cmd.stdin(Stdio::null()).output().unwrap_or_else(|e| panic!("running {cmd:?}: {e}"))
}

/// Runs `cmd` to its end; panics with its output unless it succeeded.
fn run(cmd: &mut Command) -> String {
    let out = output(cmd);
    assert!(
        out.status.success(),
        "{cmd:?} failed ({}):\n{}\n{}",
        out.status,
        String::from_utf8_lossy(&out.stdout),
        String::from_utf8_lossy(&out.stderr)
    );
    String::from_utf8_lossy(&out.stdout).into_owned()
}

/// The .deb, built once per test process by `tools/package.sh`: from the
/// release binaries `cargo test --release` just built (`--no-build`), or,
/// in a debug test run, after the script's own release build.
fn deb() -> &'static Path {
    static DEB: OnceLock<PathBuf> = OnceLock::new();
    DEB.get_or_init(|| {
        let mut cmd = Command::new("bash");
        cmd.arg(repo_root().join("tools/package.sh")).current_dir(repo_root());
        if target_dir().ends_with("release") {
            // Fresh release binaries, as every system test has them.
            bin("fdi");
            cmd.arg("--no-build");
        }
        let out = run(&mut cmd);
        let last = out.lines().last().unwrap_or_default().trim();
        let path = PathBuf::from(last);
        assert!(path.is_file(), "package.sh's last line is not the .deb: {out:?}");
        path
    })
}

fn version() -> &'static str {
    env!("CARGO_PKG_VERSION")
}

fn arch() -> String {
    run(Command::new("dpkg").arg("--print-architecture")).trim().to_owned()
}

/// The files of the package: path, mode as `dpkg-deb -c` shows it, and
/// the repository file it must be a copy of (none for the binaries).
const FILES: &[(&str, &str, Option<&str>)] = &[
    ("./usr/bin/fdi", "-rwxr-xr-x", None),
    ("./usr/bin/acquisition", "-rwxr-xr-x", None),
    ("./usr/bin/estimator", "-rwxr-xr-x", None),
    ("./usr/bin/classifier", "-rwxr-xr-x", None),
    ("./usr/bin/board-sim", "-rwxr-xr-x", None),
    ("./usr/bin/plant-link", "-rwxr-xr-x", None),
    (
        "./lib/systemd/system/fdi-acquisition@.service",
        "-rw-r--r--",
        Some("packaging/systemd/fdi-acquisition@.service"),
    ),
    (
        "./lib/systemd/system/fdi-estimator@.service",
        "-rw-r--r--",
        Some("packaging/systemd/fdi-estimator@.service"),
    ),
    (
        "./lib/systemd/system/fdi-classifier@.service",
        "-rw-r--r--",
        Some("packaging/systemd/fdi-classifier@.service"),
    ),
    (
        "./lib/systemd/system/fdi-plant-link@.service",
        "-rw-r--r--",
        Some("packaging/systemd/fdi-plant-link@.service"),
    ),
    ("./lib/systemd/system/fdi@.target", "-rw-r--r--", Some("packaging/systemd/fdi@.target")),
    (
        "./lib/systemd/system-generators/fdi-plant-generator",
        "-rwxr-xr-x",
        Some("packaging/systemd/fdi-plant-generator"),
    ),
    (
        "./lib/udev/rules.d/99-fdi-rs485.rules",
        "-rw-r--r--",
        Some("packaging/udev/99-fdi-rs485.rules"),
    ),
    ("./usr/lib/tmpfiles.d/fdi.conf", "-rw-r--r--", Some("packaging/tmpfiles/fdi.conf")),
    ("./etc/fdi/fdi.toml", "-rw-r--r--", Some("packaging/fdi.toml")),
    ("./usr/share/doc/fdi/README.md", "-rw-r--r--", Some("README.md")),
];

const SCRIPTS: &[&str] = &["postinst", "prerm", "postrm"];

#[test]
fn deb_holds_every_file_with_its_mode_and_sound_scripts() {
    let _w = watchdog("deb_holds_every_file", Duration::from_secs(1200));
    let deb = deb();
    let name = format!("fdi_{}_{}.deb", version(), arch());
    assert_eq!(deb.file_name().and_then(|n| n.to_str()), Some(name.as_str()), "{}", deb.display());
    assert_eq!(deb.parent(), Some(target_dir().parent().unwrap().join("debian").as_path()));

    // Paths, modes, owners.
    let listing = run(Command::new("dpkg-deb").arg("-c").arg(deb));
    for &(path, mode, _) in FILES {
        let line = listing
            .lines()
            .find(|l| l.split_whitespace().last() == Some(path))
            .unwrap_or_else(|| panic!("{path} is not in the package:\n{listing}"));
        let f: Vec<&str> = line.split_whitespace().collect();
        assert_eq!((f[0], f[1]), (mode, "0/0"), "{line}");
    }

    // The files are the repository's, the binaries run.
    let dir = TempDir::new("deb-x");
    run(Command::new("dpkg-deb").arg("-x").arg(deb).arg(dir.path()));
    for &(path, _, source) in FILES {
        let got = std::fs::read(dir.path().join(path)).unwrap();
        match source {
            Some(src) => {
                let want = std::fs::read(repo_root().join(src)).unwrap();
                assert!(got == want, "{path} in the package differs from {src}");
            }
            None => {
                let v = run(Command::new(dir.path().join(path)).arg("--version"));
                let name = Path::new(path).file_name().unwrap().to_str().unwrap();
                assert!(v.starts_with(name), "{path} --version: {v:?}");
            }
        }
    }

    // Control data: Depends, the conffile.
    let info = run(Command::new("dpkg-deb").arg("-I").arg(deb));
    let depends = info
        .lines()
        .find_map(|l| l.trim().strip_prefix("Depends:"))
        .unwrap_or_else(|| panic!("no Depends:\n{info}"));
    assert!(depends.split(',').any(|d| d.trim() == "adduser"), "Depends: {depends}");
    assert!(depends.contains("libc6"), "no $auto dependencies in Depends: {depends}");
    assert!(info.lines().any(|l| l.trim().ends_with("conffiles")), "no conffiles:\n{info}");
    assert!(info.contains(&format!("Version: {}\n", version())), "{info}");

    // Maintainer scripts: ours, executable, POSIX sh that parses.
    let ctl = TempDir::new("deb-e");
    let ctl_dir = ctl.join("DEBIAN");
    run(Command::new("dpkg-deb").arg("-e").arg(deb).arg(&ctl_dir));
    let conffiles = std::fs::read_to_string(ctl_dir.join("conffiles")).unwrap();
    assert_eq!(conffiles.lines().collect::<Vec<_>>(), ["/etc/fdi/fdi.toml"]);
    for s in SCRIPTS {
        use std::os::unix::fs::PermissionsExt;
        let path = ctl_dir.join(s);
        let text = std::fs::read_to_string(&path).unwrap_or_else(|e| panic!("{s}: {e}"));
        let mode = std::fs::metadata(&path).unwrap().permissions().mode() & 0o777;
        assert_eq!(mode, 0o755, "{s} mode {mode:o}");
        assert!(text.starts_with("#!/bin/sh\n") && text.contains("\nset -e\n"), "{s}");
        assert_eq!(
            text,
            std::fs::read_to_string(repo_root().join("packaging/debian").join(s)).unwrap()
        );
        run(Command::new("sh").arg("-n").arg(&path));
    }
}

/// `script` (sh, `set -e`) with `args` as `$1…`, as root in a mount
/// namespace whose `/dev/shm` is a fresh tmpfs (see the module docs),
/// holding [`NEED_LOCK`].
fn with_private_shm(script: &str, args: &[&str]) -> Output {
    let body = format!("mount -t tmpfs -o mode=1777 fdi-test-shm /dev/shm\n{script}");
    output(
        Command::new("flock")
            .args([NEED_LOCK, "unshare", "--mount", "--propagation", "private"])
            .args(["sh", "-ec", &body, "sh"])
            .args(args)
            .env("PATH", SBIN_PATH),
    )
}

fn all_output(out: &Output) -> String {
    format!("{}{}", String::from_utf8_lossy(&out.stdout), String::from_utf8_lossy(&out.stderr))
}

/// The files (not directories) under `dir`, however deep.
fn files_under(dir: &Path) -> Vec<PathBuf> {
    let Ok(entries) = std::fs::read_dir(dir) else { return Vec::new() };
    let mut out = Vec::new();
    for e in entries.flatten() {
        match e.file_type() {
            Ok(t) if t.is_dir() => out.extend(files_under(&e.path())),
            _ => out.push(e.path()),
        }
    }
    out
}

/// Purges the package when dropped while armed: a failed assertion
/// still leaves the machine without it.
struct PurgeOnDrop {
    armed: bool,
}

impl Drop for PurgeOnDrop {
    fn drop(&mut self) {
        if self.armed {
            let out = with_private_shm("dpkg --purge fdi", &[]);
            eprintln!("package test: purged after a failure:\n{}", all_output(&out));
        }
    }
}

#[test]
fn deb_installs_without_systemd_verifies_and_purges() {
    let _w = watchdog("deb_installs_and_purges", Duration::from_secs(1200));
    // SAFETY: geteuid has no preconditions.
    assert!(
        unsafe { libc::geteuid() } == 0,
        "this test installs the package with dpkg and needs root (CI runs as root); \
         run it as root or skip it with --skip deb_installs"
    );
    // What dpkg -i needs for the Depends (adduser) and the check of the units.
    need(&["adduser", "systemd:systemd-analyze"]);
    let deb = deb();
    let _dpkg = DPKG.lock().unwrap_or_else(std::sync::PoisonError::into_inner);
    let ours = version().to_owned();

    // Never remove someone else's installation or their diagnosis logs.
    let q =
        output(Command::new("dpkg-query").args(["-W", "-f=${db:Status-Status} ${Version}", "fdi"]));
    let status = String::from_utf8_lossy(&q.stdout).into_owned();
    if q.status.success() && !status.starts_with("not-installed") {
        let installed = status.split_whitespace().nth(1).unwrap_or_default();
        assert_eq!(
            installed, ours,
            "refusing to test: fdi {installed} ({status}) is on this machine and this test \
             would replace and purge it; purge it first (dpkg --purge fdi) if it is yours to remove"
        );
    }
    // (Empty directories, e.g. a state directory made by a root-run
    // command that wrote nothing, are no one's data.)
    let kept = files_under(Path::new("/var/lib/fdi"));
    assert!(
        kept.is_empty(),
        "refusing to test: /var/lib/fdi holds {kept:?}, which the purge would delete; \
         move it away first if it is no one's"
    );

    // Install: systemd is not PID 1 here (nor in CI), and must not need to be.
    let mut purge = PurgeOnDrop { armed: true };
    let out = with_private_shm(
        "dpkg -i \"$1\"\nstat -c '%n %U:%G %a' /dev/shm/fdi.iceoryx2 \
         /dev/shm/fdi.iceoryx2/services /dev/shm/fdi.iceoryx2/nodes",
        &[deb.to_str().unwrap()],
    );
    let said = all_output(&out);
    assert!(out.status.success(), "dpkg -i failed:\n{said}");
    assert!(said.contains(&format!("Setting up fdi ({ours})")), "{said}");
    for dir in ["fdi.iceoryx2", "fdi.iceoryx2/services", "fdi.iceoryx2/nodes"] {
        let want = format!("/dev/shm/{dir} fdi:fdi 775");
        assert!(said.lines().any(|l| l == want), "postinst did not make {want}:\n{said}");
    }

    // The user, its groups, its directory; the conffile.
    let groups = run(Command::new("id").args(["-nG", "fdi"]));
    assert!(groups.split_whitespace().any(|g| g == "dialout"), "fdi's groups: {groups}");
    let passwd = run(Command::new("getent").args(["passwd", "fdi"]));
    assert!(passwd.trim_end().ends_with(":/var/lib/fdi:/usr/sbin/nologin"), "{passwd}");
    let st = run(Command::new("stat").args(["-c", "%U:%G %a", "/var/lib/fdi"]));
    assert_eq!(st.trim(), "fdi:fdi 750");
    assert!(Path::new("/etc/fdi/fdi.toml").is_file());
    let conffiles = run(Command::new("dpkg-query").args(["-W", "-f=${Conffiles}", "fdi"]));
    assert!(conffiles.contains(" /etc/fdi/fdi.toml "), "conffiles: {conffiles:?}");

    // The units of an instance, as systemd would load them. systemd < 254
    // does not know RestartSteps= and RestartMaxDelaySec= (and says so);
    // anything else it says is a fault.
    for unit in [
        "fdi-acquisition@t0.service",
        "fdi-estimator@t0.service",
        "fdi-classifier@t0.service",
        "fdi-plant-link@t0.service",
        "fdi@t0.target",
    ] {
        let out = output(
            Command::new("systemd-analyze")
                .args(["verify", &format!("/lib/systemd/system/{unit}")])
                .env("PATH", SBIN_PATH),
        );
        let said = all_output(&out);
        assert!(out.status.success(), "systemd-analyze verify {unit} failed:\n{said}");
        let other: Vec<&str> = said
            .lines()
            .filter(|l| {
                !(l.contains("Unknown key 'RestartSteps'")
                    || l.contains("Unknown key 'RestartMaxDelaySec'"))
            })
            .collect();
        assert!(other.is_empty(), "systemd-analyze verify {unit}:\n{}", other.join("\n"));
    }

    // Purge: everything goes but the user (Debian practice).
    purge.armed = false;
    let out = with_private_shm(
        "mkdir -p /dev/shm/fdi.iceoryx2/nodes\ntouch /dev/shm/fdi.t0.estimator.lock\n\
         dpkg --purge fdi\ntest ! -e /dev/shm/fdi.iceoryx2\ntest ! -e /dev/shm/fdi.t0.estimator.lock",
        &[],
    );
    assert!(out.status.success(), "dpkg --purge fdi failed:\n{}", all_output(&out));
    for gone in
        ["/usr/bin/fdi", "/lib/systemd/system/fdi@.target", "/etc/fdi/fdi.toml", "/var/lib/fdi"]
    {
        assert!(!Path::new(gone).exists(), "{gone} is still there after the purge");
    }
    assert!(!output(Command::new("dpkg").args(["-s", "fdi"])).status.success());
    run(Command::new("id").arg("fdi"));
}

/// One line of the shipped file with its leading `# ` removed when it is
/// a `# key = value` or `# [table]` line.
fn uncomment(line: &str) -> Option<&str> {
    let rest = line.strip_prefix("# ")?;
    let key = rest.split_once(" = ").map(|(k, _)| k).unwrap_or_default();
    let is_key = !key.is_empty() && key.bytes().all(|b| b.is_ascii_alphanumeric() || b == b'_');
    let is_table =
        rest.strip_prefix('[').and_then(|r| r.split_once(']')).is_some_and(|(t, after)| {
            !t.is_empty()
                && t.bytes().all(|b| b.is_ascii_alphanumeric() || b == b'_' || b == b'.')
                && (after.trim().is_empty() || after.trim_start().starts_with('#'))
        });
    (is_key || is_table).then_some(rest)
}

/// `value   # comment` → (value, comment); no `#` inside the values here
/// but in strings.
fn split_comment(s: &str) -> (&str, &str) {
    let mut in_str = false;
    for (i, c) in s.char_indices() {
        match c {
            '"' => in_str = !in_str,
            '#' if !in_str => return (s[..i].trim(), s[i + 1..].trim()),
            _ => {}
        }
    }
    (s.trim(), "")
}

/// A table of the uncommented file: its keys with (value, comment), in order.
type Tables = Vec<(String, Vec<(String, String, String)>)>;

fn tables(text: &str) -> Tables {
    let mut out: Tables = Vec::new();
    for line in text.lines().filter(|l| !l.starts_with('#') && !l.trim().is_empty()) {
        let (body, comment) = split_comment(line);
        if let Some(t) = body.strip_prefix('[').and_then(|b| b.strip_suffix(']')) {
            out.push((t.to_owned(), Vec::new()));
        } else {
            let (k, v) =
                body.split_once(" = ").unwrap_or_else(|| panic!("not key = value: {line}"));
            let table = out.last_mut().unwrap_or_else(|| panic!("{k} outside any table"));
            table.1.push((k.to_owned(), v.to_owned(), comment.to_owned()));
        }
    }
    out
}

/// The tables of the shipped file, in order.
const SHIPPED_TABLES: &[&str] = &[
    "link",
    "link.realtime",
    "scaling",
    "motor",
    "estimator",
    "estimator.realtime",
    "classifier",
    "classifier.realtime",
    "storage",
    "mqtt",
    "board_sim",
];

#[test]
fn shipped_config_has_every_key_and_every_process_takes_it_uncommented() {
    let _w = watchdog("shipped_config", Duration::from_secs(300));
    let shipped = std::fs::read_to_string(repo_root().join("packaging/fdi.toml")).unwrap();

    // As shipped: all comments, so every table is its defaults.
    for line in shipped.lines() {
        assert!(line.is_empty() || line.starts_with('#'), "not a comment: {line:?}");
    }
    let file = runtime::ConfigFile::parse(Path::new("fdi.toml"), &shipped).unwrap();
    assert_eq!(file.get::<acquisition::master::LinkConfig>().unwrap(), Default::default());

    // It is what the installed launcher generates from the tables' own
    // structs (keys, defaults, docs: fdi's unit tests check those).
    let generated = run(Command::new(bin("fdi")).args(["config", "--defaults"]));
    assert!(generated == shipped, "packaging/fdi.toml is not `fdi config --defaults`");

    let text: String =
        shipped.lines().map(|l| format!("{}\n", uncomment(l).unwrap_or(l))).collect();
    let tables = tables(&text);

    // Every table, in order; every top-level one is one the processes know;
    // every key has its unit or meaning beside it.
    let names: Vec<&str> = tables.iter().map(|(t, _)| t.as_str()).collect();
    assert_eq!(names, SHIPPED_TABLES);
    let top: BTreeSet<&str> = names.iter().map(|t| t.split('.').next().unwrap()).collect();
    assert_eq!(top, runtime::config::TABLES.iter().copied().collect());
    for (table, keys) in &tables {
        for (k, _, comment) in keys {
            assert!(!comment.is_empty(), "[{table}] {k} has no unit or meaning");
        }
    }

    // board_sim's keys are board-sim's flags too.
    let help = run(Command::new(bin("board-sim")).arg("--help"));
    for (k, _, _) in &tables.iter().find(|(t, _)| t == "board_sim").unwrap().1 {
        assert!(help.contains(&format!("--{k} <")), "board-sim --{k}");
    }

    // Every process takes it: the tables this crate can read, by type …
    let file = runtime::ConfigFile::parse(Path::new("fdi.toml"), &text).unwrap();
    file.get::<acquisition::master::LinkConfig>().unwrap();
    file.get::<shared::Scaling>().unwrap();
    file.storage().unwrap();

    // … and each process itself, with nothing else (no /etc/fdi, its own
    // iceoryx2 root).
    let dir = TempDir::new("cfg");
    let cfg = dir.join("fdi.toml");
    std::fs::write(&cfg, &text).unwrap();
    std::fs::create_dir(dir.join("etc")).unwrap();
    let env = |cmd: &mut Command| {
        cmd.env("FDI_CONFIG_DIR", dir.join("etc"))
            .env("FDI_IPC_ROOT", dir.join("ipc"))
            .env("RUST_LOG", "info")
            .arg("--config")
            .arg(&cfg);
    };
    let inst = instance("cfg");

    // acquisition: the settings pass, then the port (which does not exist) fails.
    let mut cmd = Command::new(bin("acquisition"));
    env(&mut cmd);
    cmd.args(["--instance", &inst, "--port"]).arg(dir.join("no-such-tty"));
    cmd.arg("--state-dir").arg(dir.join("state"));
    let out = output(&mut cmd);
    let said = all_output(&out);
    assert!(said.contains("cannot open serial port"), "acquisition:\n{said}");

    // estimator: an offline replay of no frames.
    std::fs::write(dir.join("frames.csv"), "seq,t_sample_ns,ph1_a,ph2_a,ib_a,pwm,rpm\n").unwrap();
    let mut cmd = Command::new(bin("estimator"));
    cmd.arg("replay");
    env(&mut cmd);
    cmd.arg("--input").arg(dir.join("frames.csv")).arg("--output").arg(dir.join("est.csv"));
    run(&mut cmd);

    // classifier: up and logging (it then waits for estimates).
    let mut cmd = Command::new(bin("classifier"));
    env(&mut cmd);
    cmd.args(["--instance", &inst, "--screen", "off"]);
    cmd.arg("--state-dir").arg(dir.join("state")).arg("--log").arg(dir.join("d.csv"));
    cmd.stderr(Stdio::piped());
    let mut p = Proc::spawn_keeping_stderr("classifier", cmd);
    let mut said = String::new();
    let mut err = std::io::BufReader::new(p.child.stderr.take().unwrap());
    loop {
        let mut line = String::new();
        let n = err.read_line(&mut line).unwrap();
        said += &line;
        assert!(n > 0, "classifier refused the config:\n{said}");
        if line.contains("diagnosis log") {
            break;
        }
    }
    // SIGTERM, not the kill on drop: it lets go of its segments and lock.
    p.signal(libc::SIGTERM);
    assert!(p.wait().success(), "classifier did not stop cleanly on SIGTERM");
}
