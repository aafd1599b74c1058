//! The plant-link binary as systemd runs it, without a broker: its
//! `NOTIFY_SOCKET` on a test socket, its own iceoryx2 root and no /etc/fdi.
//!
//! - Without `[mqtt] host` it says `READY=1` and `STOPPING=1` and exits 0.
//! - With a host that is away it runs (READY, the watchdog pinged from its
//!   loop) until SIGTERM, then says `STOPPING=1` and exits 0.

use std::os::unix::net::UnixDatagram;
use std::path::Path;
use std::process::{Command, Stdio};
use std::time::{Duration, Instant};

/// The notify socket of one process.
struct Notify(UnixDatagram);

impl Notify {
    fn bind(path: &Path) -> Self {
        let sock = UnixDatagram::bind(path).unwrap();
        sock.set_read_timeout(Some(Duration::from_millis(100))).unwrap();
        Self(sock)
    }

    /// Datagrams until one has the line `want`, for at most `limit`.
    fn wait_for(&self, want: &str, limit: Duration) -> bool {
        let end = Instant::now() + limit;
        let mut buf = [0u8; 4096];
        while Instant::now() < end {
            if let Ok(n) = self.0.recv(&mut buf)
                && String::from_utf8_lossy(&buf[..n]).lines().any(|l| l == want)
            {
                return true;
            }
        }
        false
    }
}

fn plant_link(dir: &Path, config: &str, notify: &Path) -> Command {
    let cfg = dir.join("plant.toml");
    std::fs::write(&cfg, config).unwrap();
    // systemd sets WATCHDOG_PID to the main process's pid: a shell that
    // exports its own pid and execs the binary keeps that pid.
    let mut cmd = Command::new("/bin/sh");
    cmd.args(["-c", "WATCHDOG_PID=$$ exec \"$0\" \"$@\"", env!("CARGO_BIN_EXE_plant-link")])
        .args(["--instance", &format!("pl-test-{}", std::process::id())])
        .arg("--config")
        .arg(&cfg)
        .arg("--state-dir")
        .arg(dir.join("state"))
        .env("FDI_CONFIG_DIR", dir.join("no-etc"))
        .env("FDI_IPC_ROOT", dir.join("ipc"))
        .env("NOTIFY_SOCKET", notify)
        .env("WATCHDOG_USEC", "400000")
        .env("RUST_LOG", "warn")
        .stdin(Stdio::null())
        .stdout(Stdio::null())
        .stderr(Stdio::piped());
    cmd
}

#[test]
fn without_a_host_it_is_ready_stops_and_exits_0() {
    let dir = tempfile::tempdir().unwrap();
    let socket = dir.path().join("notify");
    let notify = Notify::bind(&socket);
    let mut child = plant_link(dir.path(), "[mqtt]\nplain = true\n", &socket).spawn().unwrap();
    let st = fdi_testkit::exit_within(&mut child, Duration::from_secs(30));
    assert!(st.success(), "{st}");
    assert!(notify.wait_for("READY=1", Duration::from_secs(1)));
    assert!(notify.wait_for("STOPPING=1", Duration::from_secs(1)));
}

#[test]
fn with_the_broker_away_it_runs_until_sigterm_and_stops_cleanly() {
    let dir = tempfile::tempdir().unwrap();
    let socket = dir.path().join("notify");
    let notify = Notify::bind(&socket);
    // A port nothing listens on: every attempt is refused, and retried.
    let port = std::net::TcpListener::bind("127.0.0.1:0").unwrap().local_addr().unwrap().port();
    let config = format!("[mqtt]\nhost = \"127.0.0.1\"\nport = {port}\nplain = true\n");
    let mut child = plant_link(dir.path(), &config, &socket).spawn().unwrap();
    assert!(notify.wait_for("READY=1", Duration::from_secs(30)), "no READY=1");
    // The first ping comes with READY=1; the next ones from the loop, which
    // wakes at least once a second and pings when one is due.
    for _ in 0..3 {
        assert!(notify.wait_for("WATCHDOG=1", Duration::from_secs(5)), "no WATCHDOG=1");
    }
    assert_eq!(child.try_wait().unwrap(), None, "plant-link stopped by itself");
    // SAFETY: kill(2) on our own child's pid.
    unsafe { libc::kill(child.id() as libc::pid_t, libc::SIGTERM) };
    assert!(notify.wait_for("STOPPING=1", Duration::from_secs(10)), "no STOPPING=1");
    let st = fdi_testkit::exit_within(&mut child, Duration::from_secs(30));
    let mut err = String::new();
    std::io::Read::read_to_string(&mut child.stderr.take().unwrap(), &mut err).unwrap();
    assert!(st.success(), "{st}: {err}");
}
