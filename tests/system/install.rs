//! The installed system: each unit's `ExecStart` run as systemd would run
//! it (its environment, `NOTIFY_SOCKET` on a test socket, working directory
//! `/`) tells READY=1, pings the watchdog from its loop and stops pinging
//! when stopped; the real-time set-up reaches a CPU outside the affinity
//! mask for the frame thread only; acquisition's waits never spin; and
//! `fdi check` names each missing piece.
//!
//! The only differences from a real installation: `/usr/bin/` is the
//! build's directory, `/var/lib` and `/etc/fdi` are temporary directories
//! (`STATE_DIRECTORY`, `FDI_CONFIG_DIR`), and the processes run as root.

use std::collections::HashMap;
use std::os::unix::net::UnixDatagram;
use std::os::unix::process::CommandExt;
use std::path::{Path, PathBuf};
use std::process::{Command, Stdio};
use std::sync::{Arc, Mutex};
use std::time::{Duration, Instant};

use fdi_tests::{Proc, TempDir, board_sim, instance, need, repo_root, target_dir, watchdog};

/// The `[Service]` settings of a unit file that decide how it is started.
#[derive(Debug)]
struct Unit {
    exec_start: Vec<String>,
    environment: Vec<(String, String)>,
    watchdog: Duration,
    state_directory: Option<String>,
    working_directory: String,
}

fn read_unit(name: &str) -> Unit {
    let path = repo_root().join("packaging/systemd").join(name);
    let text = std::fs::read_to_string(&path)
        .unwrap_or_else(|e| panic!("reading {}: {e}", path.display()));
    let mut keys: HashMap<String, Vec<String>> = HashMap::new();
    let mut section = String::new();
    for line in text.lines().map(str::trim) {
        if line.starts_with('[') {
            section = line.to_owned();
        } else if section == "[Service]"
            && !line.starts_with('#')
            && let Some((k, v)) = line.split_once('=')
        {
            keys.entry(k.trim().to_owned()).or_default().push(v.trim().to_owned());
        }
    }
    let one = |k: &str| keys.get(k).and_then(|v| v.last().cloned());
    let exec = one("ExecStart").unwrap_or_else(|| panic!("{name}: no ExecStart"));
    let environment = keys
        .get("Environment")
        .into_iter()
        .flatten()
        .flat_map(|v| v.split_whitespace())
        .filter_map(|kv| kv.trim_matches('"').split_once('='))
        .map(|(k, v)| (k.to_owned(), v.to_owned()))
        .collect();
    let wd = one("WatchdogSec").unwrap_or_else(|| panic!("{name}: no WatchdogSec"));
    let secs: f64 = wd.trim_end_matches('s').parse().expect("WatchdogSec in seconds");
    assert_eq!(one("Type").as_deref(), Some("notify"), "{name}: Type=notify");
    Unit {
        exec_start: exec.split_whitespace().map(str::to_owned).collect(),
        environment,
        watchdog: Duration::from_secs_f64(secs),
        state_directory: one("StateDirectory"),
        working_directory: one("WorkingDirectory").unwrap_or_else(|| "/".into()),
    }
}

/// The unit's command for `instance`, as systemd would start it.
fn unit_command(unit: &Unit, instance: &str, root: &Path, socket: &Path) -> Command {
    let argv: Vec<String> = unit.exec_start.iter().map(|a| a.replace("%i", instance)).collect();
    let exe = argv[0].strip_prefix("/usr/bin/").expect("ExecStart runs a binary in /usr/bin");
    // systemd sets WATCHDOG_PID to the main process's pid: a shell that
    // exports its own pid and execs the binary keeps that pid.
    let mut cmd = Command::new("/bin/sh");
    cmd.args(["-c", "WATCHDOG_PID=$$ exec \"$0\" \"$@\""])
        .arg(target_dir().join(exe))
        .args(&argv[1..]);
    cmd.env_clear()
        .env("PATH", "/usr/local/sbin:/usr/local/bin:/usr/sbin:/usr/bin:/sbin:/bin")
        .env("NOTIFY_SOCKET", socket)
        .env("WATCHDOG_USEC", unit.watchdog.as_micros().to_string())
        .env("FDI_CONFIG_DIR", root.join("etc/fdi"))
        .current_dir(&unit.working_directory);
    for (k, v) in &unit.environment {
        cmd.env(k, v);
    }
    if let Some(d) = &unit.state_directory {
        cmd.env("STATE_DIRECTORY", root.join("var/lib").join(d));
    }
    cmd.stdin(Stdio::null()).stdout(Stdio::null());
    // SAFETY: prctl is async-signal-safe; nothing else runs between fork and exec.
    unsafe {
        cmd.pre_exec(|| {
            libc::prctl(libc::PR_SET_PDEATHSIG, libc::SIGKILL);
            Ok(())
        });
    }
    cmd
}

/// The datagrams a process sent to its `NOTIFY_SOCKET`, with when.
type Log = Arc<Mutex<Vec<(Instant, String)>>>;

fn listen(socket: &Path) -> Log {
    let sock = UnixDatagram::bind(socket).expect("binding the notify socket");
    sock.set_read_timeout(Some(Duration::from_millis(200))).unwrap();
    let log: Log = Arc::default();
    let out = log.clone();
    std::thread::spawn(move || {
        let mut buf = [0u8; 4096];
        loop {
            match sock.recv(&mut buf) {
                Ok(n) => out
                    .lock()
                    .unwrap()
                    .push((Instant::now(), String::from_utf8_lossy(&buf[..n]).into_owned())),
                Err(e) if e.kind() == std::io::ErrorKind::WouldBlock => {}
                Err(e) if e.kind() == std::io::ErrorKind::TimedOut => {}
                Err(_) => return,
            }
            if Arc::strong_count(&out) == 1 {
                return;
            }
        }
    });
    log
}

fn has(msg: &str, line: &str) -> bool {
    msg.lines().any(|l| l == line)
}

#[test]
fn each_unit_tells_ready_pings_its_watchdog_and_stops_pinging_when_stopped() {
    let _wd = watchdog("units_notify", Duration::from_secs(120));
    let dir = TempDir::new("units");
    let inst = instance("unit");
    let root = dir.path();
    std::fs::create_dir_all(root.join("etc/fdi")).unwrap();
    let link = dir.join("tty");
    std::fs::write(
        root.join(format!("etc/fdi/{inst}.toml")),
        format!("[link]\nport = \"{}\"\n", link.display()),
    )
    .unwrap();
    let _sim = board_sim(&link, &inst, &["--no-truth"]);
    let names = ["fdi-acquisition@.service", "fdi-estimator@.service", "fdi-classifier@.service"];
    let mut running = Vec::new();
    for name in names {
        let unit = read_unit(name);
        let socket = dir.join(&format!("{name}.notify"));
        let log = listen(&socket);
        let mut cmd = unit_command(&unit, &inst, root, &socket);
        let stderr = dir.join(&format!("{name}.stderr"));
        let file = std::fs::File::create(&stderr).unwrap();
        // As the journal's stream: systemd names it in JOURNAL_STREAM.
        let meta = std::os::unix::fs::MetadataExt::dev(&file.metadata().unwrap());
        let ino = std::os::unix::fs::MetadataExt::ino(&file.metadata().unwrap());
        cmd.env("JOURNAL_STREAM", format!("{meta}:{ino}"));
        cmd.stderr(file);
        let child = Proc::spawn_keeping_stderr(name, cmd);
        running.push((name, unit, log, child, stderr));
    }
    // READY=1 from each, before any ping.
    let ready_by = Instant::now() + Duration::from_secs(30);
    for (name, _, log, _, stderr) in &running {
        while !log.lock().unwrap().iter().any(|(_, m)| has(m, "READY=1")) {
            assert!(
                Instant::now() < ready_by,
                "{name} never sent READY=1; its stderr: {}",
                std::fs::read_to_string(stderr).unwrap_or_default()
            );
            std::thread::sleep(Duration::from_millis(50));
        }
        let first = log.lock().unwrap()[0].1.clone();
        assert!(has(&first, "READY=1"), "{name}: first notification {first:?}");
    }
    // Running: pings at least every WatchdogSec (promised: every half of it).
    let window = running[0].1.watchdog * 2 + Duration::from_secs(1);
    std::thread::sleep(window);
    for (_, _, _, p, _) in &running {
        p.signal(libc::SIGSTOP);
    }
    let stopped_at = Instant::now();
    std::thread::sleep(running[0].1.watchdog + Duration::from_secs(1));
    for (_, _, _, p, _) in &running {
        p.signal(libc::SIGCONT);
        p.signal(libc::SIGTERM);
    }
    for (name, unit, log, p, stderr) in &mut running {
        // Bounded, so a process that does not stop is named, not a hang.
        let by = Instant::now() + Duration::from_secs(30);
        let status = loop {
            if let Some(st) = p.child.try_wait().unwrap() {
                break st;
            }
            assert!(
                Instant::now() < by,
                "{name} did not exit within 30 s of SIGTERM; stderr: {}",
                std::fs::read_to_string(&*stderr).unwrap_or_default()
            );
            std::thread::sleep(Duration::from_millis(50));
        };
        let err = std::fs::read_to_string(&*stderr).unwrap_or_default();
        assert!(status.success(), "{name} exited with {status}; stderr: {err}");
        assert!(!err.contains('\u{1b}'), "{name}: ANSI codes in its journal output: {err:?}");
        // The journal stamps each line: no time of its own (2026-12-15T…).
        let stamped = |l: &str| l.len() > 10 && l.as_bytes()[4] == b'-' && l.as_bytes()[10] == b'T';
        assert!(
            !err.is_empty() && !err.lines().any(stamped),
            "{name}: timestamps in the journal: {err}"
        );
        std::thread::sleep(Duration::from_millis(300));
        let log = log.lock().unwrap();
        let ready = log.iter().find(|(_, m)| has(m, "READY=1")).unwrap().0;
        let pings: Vec<Instant> =
            log.iter().filter(|(_, m)| has(m, "WATCHDOG=1")).map(|(t, _)| *t).collect();
        // Before the stop: no gap between READY and the pings as long as
        // WatchdogSec (systemd would have killed the process).
        let mut last = ready;
        let mut before = 0;
        for &t in pings.iter().filter(|&&t| t < stopped_at) {
            assert!(
                t - last < unit.watchdog,
                "{name}: {:?} without a ping while running (WatchdogSec {:?})",
                t - last,
                unit.watchdog
            );
            last = t;
            before += 1;
        }
        assert!(
            before >= 2,
            "{name}: {before} pings in {window:?} (WatchdogSec {:?})",
            unit.watchdog
        );
        // Stopped: not one ping (a datagram already on its way is allowed 200 ms).
        let during: Vec<_> = pings
            .iter()
            .filter(|&&t| t > stopped_at + Duration::from_millis(200))
            .filter(|&&t| t < stopped_at + unit.watchdog)
            .collect();
        assert!(during.is_empty(), "{name}: {} pings while stopped by SIGSTOP", during.len());
        assert!(log.iter().any(|(_, m)| has(m, "STOPPING=1")), "{name}: no STOPPING=1 on SIGTERM");
    }
}

/// Thread ids, scheduling policy, rt priority and allowed CPUs of `pid`.
fn threads(pid: u32) -> Vec<(u32, String, u32, String)> {
    let mut out = Vec::new();
    let Ok(tasks) = std::fs::read_dir(format!("/proc/{pid}/task")) else { return out };
    for t in tasks.filter_map(Result::ok) {
        let tid: u32 = t.file_name().to_string_lossy().parse().unwrap();
        let stat = std::fs::read_to_string(t.path().join("stat")).unwrap_or_default();
        // Fields after the ")" of comm: state is field 3; policy is field 41.
        let Some(rest) = stat.rsplit_once(')').map(|(_, r)| r) else { continue };
        let f: Vec<&str> = rest.split_whitespace().collect();
        if f.len() < 39 {
            continue;
        }
        let policy: u32 = f[38].parse().unwrap_or(99);
        let comm = std::fs::read_to_string(t.path().join("comm")).unwrap_or_default();
        let status = std::fs::read_to_string(t.path().join("status")).unwrap_or_default();
        let cpus = status
            .lines()
            .find_map(|l| l.strip_prefix("Cpus_allowed_list:"))
            .unwrap_or("")
            .trim()
            .to_owned();
        out.push((tid, comm.trim().to_owned(), policy, cpus));
    }
    out
}

#[test]
fn the_frame_thread_alone_is_realtime_and_pinned_outside_the_affinity_mask() {
    let online = runtime::realtime::online_cpus();
    if online.len() < 2 {
        eprintln!("one CPU online: no CPU outside the mask to reach; nothing to check here");
        return;
    }
    // SAFETY: geteuid has no preconditions.
    assert_eq!(unsafe { libc::geteuid() }, 0, "SCHED_FIFO needs root (CI runs as root)");
    let _wd = watchdog("realtime", Duration::from_secs(90));
    let (inside, outside) = (online[0], *online.last().unwrap());
    let dir = TempDir::new("rt");
    let inst = instance("rt");
    let link = dir.join("tty");
    let config = dir.join("rt.toml");
    let rt = format!("cpu = {outside}\nfifo_priority = 10\nmlockall = true\n");
    std::fs::write(
        &config,
        format!("[link.realtime]\n{rt}[estimator.realtime]\n{rt}[classifier.realtime]\n{rt}"),
    )
    .unwrap();
    let _sim = board_sim(&link, &inst, &["--no-truth"]);
    let record = dir.join("frames.csv");
    let state = dir.join("state");
    let runs: [(&str, Vec<String>); 3] = [
        (
            "acquisition",
            vec![
                "--port".into(),
                link.display().to_string(),
                "--record".into(),
                record.display().to_string(),
            ],
        ),
        ("estimator", vec![]),
        // plain: a screen thread too.
        ("classifier", vec!["--screen".into(), "plain".into()]),
    ];
    let mut procs = Vec::new();
    for (name, extra) in runs {
        let mut cmd = Command::new(fdi_tests::bin(name));
        cmd.args(["--instance", &inst, "--config"])
            .arg(&config)
            .arg("--state-dir")
            .arg(&state)
            .args(&extra)
            .env("RUST_LOG", "warn");
        // Start confined to one CPU, as a cpuset or taskset would.
        // SAFETY: sched_setaffinity is async-signal-safe; the set is on the stack.
        unsafe {
            cmd.pre_exec(move || {
                let mut set: libc::cpu_set_t = std::mem::zeroed();
                libc::CPU_SET(inside, &mut set);
                libc::sched_setaffinity(0, std::mem::size_of::<libc::cpu_set_t>(), &set);
                Ok(())
            });
        }
        procs.push((name, Proc::spawn(name, cmd)));
    }
    for (name, p) in &procs {
        let pid = p.child.id();
        let by = Instant::now() + Duration::from_secs(30);
        // The set-up is done once the main thread is SCHED_FIFO (policy 1).
        let ts = loop {
            let ts = threads(pid);
            if ts.iter().any(|t| t.0 == pid && t.2 == 1) {
                break ts;
            }
            assert!(Instant::now() < by, "{name}: main thread never became SCHED_FIFO: {ts:?}");
            std::thread::sleep(Duration::from_millis(50));
        };
        assert!(ts.len() >= 2, "{name}: expected helper threads, found {ts:?}");
        for (tid, comm, policy, cpus) in &ts {
            if *tid == pid {
                assert_eq!(cpus, &outside.to_string(), "{name}: frame thread pinned to {cpus}");
            } else {
                assert_eq!(*policy, 0, "{name}: thread {comm} is not SCHED_OTHER: {ts:?}");
                assert_eq!(cpus, &inside.to_string(), "{name}: thread {comm} moved to {cpus}");
            }
        }
        let status = std::fs::read_to_string(format!("/proc/{pid}/status")).unwrap();
        let locked = status.lines().find_map(|l| l.strip_prefix("VmLck:")).unwrap_or("0 kB");
        assert!(!locked.trim().starts_with("0 "), "{name}: mlockall did not lock ({locked})");
    }
}

#[test]
fn acquisition_never_spins_while_it_waits() {
    need(&["strace"]);
    let _wd = watchdog("no_spin", Duration::from_secs(90));
    let dir = TempDir::new("spin");
    let inst = instance("spin");
    let link = dir.join("tty");
    let sim = board_sim(&link, &inst, &["--no-truth"]);
    let trace = dir.join("trace");
    let err = dir.join("stderr");
    let mut cmd = Command::new("strace");
    cmd.args(["-f", "-qq", "-e", "trace=ppoll,poll", "-o"])
        .arg(&trace)
        .arg(fdi_tests::bin("acquisition"))
        .arg("--port")
        .arg(&link)
        .args(["--instance", &inst])
        .env("RUST_LOG", "info")
        .stderr(std::fs::File::create(&err).unwrap());
    let mut acq = Proc::spawn_keeping_stderr("acquisition", cmd);
    // Frames for 3 s, silence for 2 s (deadline misses, a re-request), frames again.
    std::thread::sleep(Duration::from_secs(3));
    sim.signal(libc::SIGSTOP);
    std::thread::sleep(Duration::from_secs(2));
    sim.signal(libc::SIGCONT);
    std::thread::sleep(Duration::from_secs(2));
    // SIGINT reaches acquisition through strace's process group? Signal it directly.
    let text = std::fs::read_to_string(&trace).unwrap_or_default();
    let pid: i32 = text
        .lines()
        .next()
        .and_then(|l| l.split_whitespace().next())
        .and_then(|p| p.parse().ok())
        .expect("strace output names the pid");
    // SAFETY: plain kill(2) on the traced child.
    unsafe { libc::kill(pid, libc::SIGTERM) };
    assert!(acq.wait().success(), "acquisition under strace failed");
    let text = std::fs::read_to_string(&trace).unwrap();
    let log = std::fs::read_to_string(&err).unwrap();
    let stopped = log.lines().find(|l| l.contains("acquisition stopped")).expect("final line");
    let field = |k: &str| -> u64 {
        let i = stopped.find(k).unwrap_or_else(|| panic!("{k} in {stopped}")) + k.len();
        stopped[i..]
            .split(|c: char| !c.is_ascii_digit())
            .find(|s| !s.is_empty())
            .unwrap()
            .parse()
            .unwrap()
    };
    let (misses, reports, rerequests) =
        (field("deadline_misses: "), field("seq: "), field("rerequests: "));
    assert!(misses > 0, "the silence must have made deadline misses: {stopped}");
    // Our waits are ppoll with a NULL signal mask (serialport's own read has `[]`).
    let waits: Vec<&str> =
        text.lines().filter(|l| l.contains("ppoll(") && l.contains("NULL, 8)")).collect();
    let timed_out = waits.iter().filter(|l| l.contains("= 0 (Timeout)")).count() as u64;
    let zero = waits.iter().filter(|l| l.contains("{tv_sec=0, tv_nsec=0}")).count() as u64;
    // Each timed-out wait ends at a deadline, a health report or a re-request;
    // a spin would be thousands of them.
    let bound = misses + reports + rerequests + 4;
    assert!(
        timed_out <= bound,
        "{timed_out} waits timed out for {misses} deadline misses, {reports} health reports, {rerequests} re-requests: a spin ({zero} with zero timeout)"
    );
    // (std's start-up check of fds 0–2 is a poll(2) without events.)
    assert!(
        !text.lines().any(|l| l.contains(" poll(") && l.contains("POLLIN")),
        "a wait with poll(2), whose timeout is whole milliseconds, is left"
    );
    eprintln!(
        "{timed_out} timed-out waits ({zero} with zero timeout) for {misses} deadline misses, {reports} reports, {rerequests} re-requests"
    );
}

/// `fdi check` for `inst` with `config_dir` as /etc/fdi: (success, FAIL lines, all output).
fn fdi_check(
    inst: &str,
    config_dir: &Path,
    args: &[&str],
    env: &[(&str, &Path)],
    confine: Option<(u64, u64)>,
) -> (bool, Vec<String>, String) {
    let mut cmd = Command::new(fdi_tests::bin("fdi"));
    cmd.args(["check", "--instance", inst]).args(args).env("FDI_CONFIG_DIR", config_dir);
    for (k, v) in env {
        cmd.env(k, v);
    }
    if let Some((rtprio, memlock)) = confine {
        // As an unprivileged account: without CAP_SYS_NICE and CAP_IPC_LOCK
        // (dropped from the bounding set, so exec does not give them back),
        // with these limits (lowered: raising them needs CAP_SYS_RESOURCE).
        // SAFETY: prctl and setrlimit are async-signal-safe; plain data.
        unsafe {
            cmd.pre_exec(move || {
                libc::prctl(libc::PR_CAPBSET_DROP, 23, 0, 0, 0);
                libc::prctl(libc::PR_CAPBSET_DROP, 14, 0, 0, 0);
                let rt = libc::rlimit { rlim_cur: rtprio, rlim_max: rtprio };
                libc::setrlimit(libc::RLIMIT_RTPRIO, &rt);
                let ml = libc::rlimit { rlim_cur: memlock, rlim_max: memlock };
                libc::setrlimit(libc::RLIMIT_MEMLOCK, &ml);
                Ok(())
            });
        }
    }
    let out = cmd.output().expect("running fdi check");
    let text = String::from_utf8_lossy(&out.stdout).into_owned();
    let fails = text.lines().filter(|l| l.starts_with("FAIL")).map(str::to_owned).collect();
    (out.status.success(), fails, text)
}

/// A read-only tmpfs at `dir`, unmounted on drop.
struct ReadOnlyMount(PathBuf);

impl ReadOnlyMount {
    fn new(dir: PathBuf) -> Self {
        std::fs::create_dir_all(&dir).unwrap();
        let st = Command::new("mount")
            .args(["-t", "tmpfs", "-o", "ro,size=1m", "tmpfs"])
            .arg(&dir)
            .status()
            .unwrap();
        assert!(st.success(), "mounting a read-only tmpfs (needs root)");
        Self(dir)
    }
}

impl Drop for ReadOnlyMount {
    fn drop(&mut self) {
        let _ = Command::new("umount").arg(&self.0).status();
    }
}

#[test]
fn fdi_check_names_each_missing_piece() {
    // SAFETY: geteuid has no preconditions.
    assert_eq!(
        unsafe { libc::geteuid() },
        0,
        "this test mounts a tmpfs: it needs root (CI runs as root)"
    );
    let _wd = watchdog("fdi_check", Duration::from_secs(120));
    let dir = TempDir::new("check");
    let inst = instance("check");
    let etc = dir.join("etc");
    std::fs::create_dir_all(&etc).unwrap();
    let link = dir.join("tty");
    let _sim = board_sim(&link, &inst, &["--no-truth"]);
    let state = dir.join("state");
    // Everything world-writable, so that only the piece removed is missing
    // even for another account.
    let shm = dir.join("shm");
    for d in [&state, &shm] {
        std::fs::create_dir_all(d).unwrap();
        std::fs::set_permissions(d, std::os::unix::fs::PermissionsExt::from_mode(0o777)).unwrap();
    }
    std::fs::set_permissions(dir.path(), std::os::unix::fs::PermissionsExt::from_mode(0o755))
        .unwrap();
    let base = format!(
        "[link]\nport = \"{}\"\n[estimator.realtime]\nfifo_priority = 50\nmlockall = true\n",
        link.display()
    );
    let write = |extra: &str| {
        std::fs::write(etc.join(format!("{inst}.toml")), format!("{base}{extra}")).unwrap()
    };
    write("");
    let no_units = dir.join("no-units");
    std::fs::create_dir_all(&no_units).unwrap();
    let state_s = state.display().to_string();
    let units_s = no_units.display().to_string();
    let args = ["--state-dir", &state_s, "--units-dir", &units_s, "--user", "root"];
    let env_ok: [(&str, &Path); 1] = [("FDI_IPC_ROOT", &shm)];
    // Root with its capabilities may; the same without CAP_SYS_NICE and
    // CAP_IPC_LOCK and with an account's usual limits may not.
    let allowed = None;
    let refused = Some((0, 8 << 20));

    // Everything there: exit 0, no FAIL.
    let (ok, fails, text) = fdi_check(&inst, &etc, &args, &env_ok, allowed);
    assert!(ok && fails.is_empty(), "baseline must pass:\n{text}");
    assert!(text.contains("opens exclusively") && text.contains("model default: loads"), "{text}");

    // Fails, and every FAIL line is about the piece removed.
    let expect_only =
        |what: &str, (ok, fails, text): (bool, Vec<String>, String), needles: &[&str]| {
            assert!(!ok, "{what}: fdi check exited 0:\n{text}");
            for f in &fails {
                assert!(
                    needles.iter().any(|n| f.contains(n)),
                    "{what}: an unrelated FAIL line {f:?}:\n{text}"
                );
            }
            for n in needles {
                assert!(
                    fails.iter().any(|f| f.contains(n)),
                    "{what}: no FAIL line says {n:?}:\n{text}"
                );
            }
        };

    // The port is missing.
    let missing = dir.join("no-such-tty").display().to_string();
    let mut a = args.to_vec();
    a.extend(["--port", &missing]);
    expect_only("port missing", fdi_check(&inst, &etc, &a, &env_ok, allowed), &["does not exist"]);

    // Another program holds the port (an acquisition of another instance).
    let other = instance("holder");
    let mut holder = fdi_tests::acquisition(&link, &other, &[]);
    let held = loop {
        let r = fdi_check(&inst, &etc, &args, &env_ok, allowed);
        if !r.0 || holder.child.try_wait().unwrap().is_some() {
            break r;
        }
        std::thread::sleep(Duration::from_millis(100));
    };
    expect_only("port held", held, &["holds it open exclusively"]);
    drop(holder);

    // The account may not use the port (the pty is root's, mode 0600).
    let a = ["--state-dir", &state_s, "--units-dir", &units_s, "--user", "nobody"];
    let (ok, fails, text) = fdi_check(&inst, &etc, &a, &env_ok, allowed);
    assert!(!ok, "{text}");
    assert!(fails.iter().any(|f| f.contains("user nobody may not read and write")), "{text}");
    assert!(
        !fails.iter().any(|f| f.contains("state directory") || f.contains("shared memory")),
        "{text}"
    );

    // The limits refuse the real-time wishes.
    expect_only("real-time limits", fdi_check(&inst, &etc, &args, &env_ok, refused), &["RLIMIT_"]);
    let (_, fails, text) = fdi_check(&inst, &etc, &args, &env_ok, refused);
    assert!(fails.iter().any(|f| f.contains("LimitRTPRIO=50")), "{text}");
    assert!(fails.iter().any(|f| f.contains("LimitMEMLOCK=infinity")), "{text}");

    // The state directory is on a read-only file system.
    let ro = ReadOnlyMount::new(dir.join("ro"));
    let ro_s = ro.0.join("state").display().to_string();
    let ro_dir = ro.0.display().to_string();
    let a = ["--state-dir", &ro_dir, "--units-dir", &units_s, "--user", "root"];
    expect_only(
        "read-only state",
        fdi_check(&inst, &etc, &a, &env_ok, allowed),
        &["state directory"],
    );
    let a = ["--state-dir", &ro_s, "--units-dir", &units_s, "--user", "root"];
    expect_only(
        "state below read-only",
        fdi_check(&inst, &etc, &a, &env_ok, allowed),
        &["state directory"],
    );

    // The shared-memory root cannot be made.
    let bad_root = ro.0.join("iceoryx2");
    let env_bad: [(&str, &Path); 1] = [("FDI_IPC_ROOT", &bad_root)];
    expect_only(
        "shm root",
        fdi_check(&inst, &etc, &args, &env_bad, allowed),
        &["shared memory root"],
    );

    // The model file does not load.
    write(&format!("[classifier]\nmodel = \"{}\"\n", dir.join("missing-model.toml").display()));
    expect_only("model", fdi_check(&inst, &etc, &args, &env_ok, allowed), &["model"]);

    // A setting no process accepts.
    write("[estimator]\nforgetting_factor = 2.0\n");
    expect_only("config", fdi_check(&inst, &etc, &args, &env_ok, allowed), &["configuration"]);
    let path = etc.join(format!("{inst}.toml"));
    let port_only = format!("[link]\nport = \"{}\"\n", link.display());
    std::fs::write(&path, format!("{port_only}[estimator.realtime]\nfifo_priority = 120\n"))
        .unwrap();
    let (ok, _, text) = fdi_check(&inst, &etc, &args, &env_ok, allowed);
    assert!(!ok && text.contains("outside SCHED_FIFO's range"), "{text}");

    // The process binaries are not beside fdi.
    let lonely = dir.join("lonely");
    std::fs::create_dir_all(&lonely).unwrap();
    std::fs::copy(fdi_tests::bin("fdi"), lonely.join("fdi")).unwrap();
    write("");
    let out = Command::new(lonely.join("fdi"))
        .args(["check", "--instance", &inst])
        .args(args)
        .env("FDI_CONFIG_DIR", &etc)
        .env("FDI_IPC_ROOT", &shm)
        .output()
        .unwrap();
    let text = String::from_utf8_lossy(&out.stdout).into_owned();
    let fails = text.lines().filter(|l| l.starts_with("FAIL")).map(str::to_owned).collect();
    expect_only(
        "binaries",
        (out.status.success(), fails, text),
        &["binaries: acquisition, estimator, classifier missing"],
    );

    // Back to the baseline: all there again.
    write("");
    let (ok, _, text) = fdi_check(&inst, &etc, &args, &env_ok, allowed);
    assert!(ok, "{text}");
}

#[test]
fn fdi_run_needs_no_terminal_no_working_directory_and_no_board_sim() {
    let _wd = watchdog("headless", Duration::from_secs(90));
    let dir = TempDir::new("headless");
    let inst = instance("headless");
    let link = dir.join("tty");
    let _sim = board_sim(&link, &inst, &["--no-truth"]);
    // An installation: the launcher and the three FDI processes, no board-sim.
    let usr_bin = dir.join("bin");
    std::fs::create_dir_all(&usr_bin).unwrap();
    for b in ["fdi", "acquisition", "estimator", "classifier"] {
        std::fs::copy(fdi_tests::bin(b), usr_bin.join(b)).unwrap();
    }
    let state = dir.join("state");
    let err = dir.join("stderr");
    let mut cmd = Command::new(usr_bin.join("fdi"));
    cmd.args(["run", "--instance", &inst, "--duration", "4", "--port"])
        .arg(&link)
        .arg("--state-dir")
        .arg(&state)
        .env_remove("CARGO")
        .env("RUST_LOG", "info")
        .current_dir("/")
        .stderr(std::fs::File::create(&err).unwrap());
    // stdin null, stdout a pipe, stderr a file: no terminal anywhere.
    let mut run = Proc::spawn_keeping_stderr("fdi run", cmd);
    let status = run.wait();
    let log = std::fs::read_to_string(&err).unwrap();
    assert!(status.success(), "fdi run from / failed ({status}): {log}");
    assert!(!log.contains('\u{1b}'), "colour codes without a terminal: {log:?}");
    let rows = std::fs::read_to_string(state.join("diagnosis.csv")).unwrap();
    assert!(rows.lines().count() > 10, "few diagnoses in the state directory: {rows}");
    for name in ["acquisition.log", "estimator.log", "classifier.log"] {
        let text = std::fs::read_to_string(state.join(name)).unwrap_or_default();
        assert!(!text.contains('\u{1b}'), "{name}: colour codes: {text:?}");
    }
}
