//! The two binaries on a pseudo-terminal, as systemd and the launcher run
//! them: board-sim in real time, and acquisition with its `NOTIFY_SOCKET` on a
//! test socket, each with its own iceoryx2 root and no /etc/fdi.
//!
//! - acquisition says `READY=1`, takes `--max-frames`, says `STOPPING=1`
//!   and exits 0; board-sim, idle after the token return, stops on SIGTERM
//!   and exits 0.
//! - A second board-sim or acquisition of the instance is refused (the
//!   instance lock of the process skeleton) with one line.

use std::io::{BufRead, BufReader, Read};
use std::os::unix::net::UnixDatagram;
use std::path::Path;
use std::process::{Child, Command, Stdio};
use std::time::Duration;

fn command(bin: &str, dir: &Path) -> Command {
    let mut cmd = Command::new(bin);
    cmd.env("FDI_CONFIG_DIR", dir.join("no-etc"))
        .env("FDI_IPC_ROOT", dir.join("ipc"))
        .env("RUST_LOG", "warn")
        .stdin(Stdio::null())
        .stdout(Stdio::piped())
        .stderr(Stdio::piped());
    cmd
}

fn stderr_of(child: &mut Child) -> String {
    let mut err = String::new();
    child.stderr.take().unwrap().read_to_string(&mut err).unwrap();
    err
}

fn notifications(sock: &UnixDatagram) -> Vec<String> {
    sock.set_nonblocking(true).unwrap();
    let mut buf = [0u8; 4096];
    let mut out = Vec::new();
    while let Ok(n) = sock.recv(&mut buf) {
        out.extend(String::from_utf8_lossy(&buf[..n]).lines().map(str::to_owned));
    }
    out
}

#[test]
fn acquisition_reads_a_board_sim_within_the_process_skeleton() {
    let dir = tempfile::tempdir().unwrap();
    let d = dir.path();
    let link = d.join("tty");
    let inst = format!("acq-test-{}", std::process::id());
    let mut sim = command(env!("CARGO_BIN_EXE_board-sim"), d)
        .arg("--link")
        .arg(&link)
        .args(["--instance", &inst, "--no-truth"])
        .spawn()
        .unwrap();
    let mut line = String::new();
    BufReader::new(sim.stdout.take().unwrap()).read_line(&mut line).unwrap();
    assert!(line.starts_with("ready "), "{line:?}");

    let second = command(env!("CARGO_BIN_EXE_board-sim"), d)
        .arg("--link")
        .arg(d.join("tty2"))
        .args(["--instance", &inst])
        .output()
        .unwrap();
    let err = String::from_utf8_lossy(&second.stderr);
    assert!(!second.status.success() && err.lines().count() == 1, "{err}");
    assert!(err.starts_with("board-sim: "), "{err}");

    let socket = d.join("notify");
    let notify = UnixDatagram::bind(&socket).unwrap();
    let mut acq = command(env!("CARGO_BIN_EXE_acquisition"), d)
        .arg("--port")
        .arg(&link)
        .args(["--instance", &inst, "--max-frames", "50"])
        .arg("--state-dir")
        .arg(d.join("state"))
        .env("NOTIFY_SOCKET", &socket)
        .spawn()
        .unwrap();
    let st = fdi_testkit::exit_within(&mut acq, Duration::from_secs(60));
    assert!(st.success(), "{st}: {}", stderr_of(&mut acq));
    let said = notifications(&notify);
    let ready = said.iter().position(|l| l == "READY=1").expect("READY=1");
    let stopping = said.iter().position(|l| l == "STOPPING=1").expect("STOPPING=1");
    assert!(ready < stopping, "{said:?}");

    // SAFETY: kill(2) on our own child's pid.
    unsafe { libc::kill(sim.id() as libc::pid_t, libc::SIGTERM) };
    let st = fdi_testkit::exit_within(&mut sim, Duration::from_secs(30));
    assert!(st.success(), "{st}: {}", stderr_of(&mut sim));
}

#[test]
fn a_port_nowhere_in_the_configuration_is_one_line() {
    let dir = tempfile::tempdir().unwrap();
    let out = command(env!("CARGO_BIN_EXE_acquisition"), dir.path())
        .args(["--instance", &format!("acq-noport-{}", std::process::id())])
        .arg("--state-dir")
        .arg(dir.path().join("state"))
        .output()
        .unwrap();
    assert_eq!(out.status.code(), Some(1));
    let err = String::from_utf8_lossy(&out.stderr);
    assert_eq!(
        err.trim_end(),
        "acquisition: no serial port: give --port <device> or set port in the [link] table"
    );
}
