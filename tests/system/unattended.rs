//! Running unattended: one owner per instance, stale diagnoses, warm
//! restarts after every kind of stop, a checkpoint that is not this
//! instance's, a full disk, and a soak of 10⁶ frames under a small disk
//! budget. Every process is real; `fdi run` supervises them.

use std::path::{Path, PathBuf};
use std::process::Command;
use std::time::Duration;

use fdi_tests::{Proc, TempDir, bin, board_sim, instance, run_to_end, watchdog};
use shared::{Diagnosis, DiagnosisState, Inlet, LinkHealth, topic};

/// The fast-mode floods (warm restarts, soak) take the two cores for
/// themselves: one at a time, so neither starves the other.
static FLOOD: std::sync::Mutex<()> = std::sync::Mutex::new(());

fn flood() -> std::sync::MutexGuard<'static, ()> {
    FLOOD.lock().unwrap_or_else(std::sync::PoisonError::into_inner)
}

/// `fdi run` on `port` for `inst`, its files in `state`.
fn fdi_run(inst: &str, port: &Path, state: &Path, extra: &[&str]) -> Proc {
    let mut cmd = Command::new(bin("fdi"));
    // The binaries are built: the launcher must not run cargo again.
    cmd.env_remove("CARGO");
    cmd.env("RUST_LOG", std::env::var("FDI_TEST_LOG").unwrap_or_else(|_| "info".into()));
    cmd.args(["run", "--screen", "off", "--instance", inst])
        .arg("--port")
        .arg(port)
        .arg("--state-dir")
        .arg(state)
        .args(extra);
    Proc::spawn("fdi run", cmd)
}

/// The pid a process wrote into its instance lock, while it holds it.
fn pid_of(inst: &str, kind: &str) -> Option<u32> {
    runtime::InstanceLock::holder(inst, kind)?.rsplit(' ').next()?.parse().ok()
}

/// Waits (with a wall-clock bound, not an assertion on time) for `what`.
fn until<T>(what: &str, limit: Duration, mut f: impl FnMut() -> Option<T>) -> T {
    let end = std::time::Instant::now() + limit;
    loop {
        if let Some(v) = f() {
            return v;
        }
        assert!(std::time::Instant::now() < end, "gave up waiting for {what}");
        std::thread::sleep(Duration::from_millis(20));
    }
}

fn vm_rss_kb(pid: u32) -> u64 {
    let s = std::fs::read_to_string(format!("/proc/{pid}/status")).unwrap_or_default();
    s.lines()
        .find(|l| l.starts_with("VmRSS:"))
        .and_then(|l| l.split_whitespace().nth(1))
        .and_then(|v| v.parse().ok())
        .unwrap_or(0)
}

/// A scenario of one class for `duration_s`.
fn constant_scenario(dir: &TempDir, class: u32, duration_s: f64) -> PathBuf {
    let p = dir.join(&format!("class{class}.toml"));
    std::fs::write(
        &p,
        format!("duration_s = {duration_s}\n[[fault]]\nat_s = 0.0\nclass = {class}\n"),
    )
    .unwrap();
    p
}

/// The files of one log family in `dir`, oldest first: rotated by index, then the current.
fn family(dir: &Path, stem: &str, ext: &str) -> Vec<(String, String)> {
    let Ok(read) = std::fs::read_dir(dir) else { return Vec::new() };
    let mut rotated: Vec<(u64, String)> = read
        .flatten()
        .filter_map(|e| {
            let n = e.file_name().to_string_lossy().into_owned();
            let idx = n.strip_prefix(&format!("{stem}."))?.strip_suffix(&format!(".{ext}"))?;
            Some((idx.parse().ok()?, n))
        })
        .collect();
    rotated.sort();
    let mut names: Vec<String> = rotated.into_iter().map(|(_, n)| n).collect();
    if dir.join(format!("{stem}.{ext}")).exists() {
        names.push(format!("{stem}.{ext}"));
    }
    // A file rotated away (or removed by the budget) between the listing and
    // the read is skipped: this run of the family is read again later.
    names
        .into_iter()
        .filter_map(|n| {
            let text = std::fs::read_to_string(dir.join(&n)).ok()?;
            Some((n, text))
        })
        .collect()
}

/// Checks every file of a CSV family: its header first, whole lines, one
/// width; returns the rows (after the headers) of all files in order.
/// `live`: the writer may be in the middle of a write(2), which a reader
/// can see half done: the last, unfinished line of the newest file is
/// skipped instead of failing (once the writers have stopped, pass false).
fn csv_rows_of(dir: &Path, stem: &str, live: bool) -> Vec<Vec<String>> {
    let mut files = family(dir, stem, "csv");
    // a file the writer has just opened, its header not yet written whole:
    // nothing in it yet
    if live && files.last().is_some_and(|(_, text)| !text.contains('\n')) {
        files.pop();
    }
    if files.is_empty() {
        return Vec::new();
    }
    let header = files.last().unwrap().1.lines().next().unwrap().to_owned();
    let width = header.split(',').count();
    let mut rows = Vec::new();
    let newest = files.len() - 1;
    for (i, (name, text)) in files.iter().enumerate() {
        assert!(text.starts_with(&format!("{header}\n")), "{name} does not start with its header");
        let text = if live && i == newest {
            &text[..text.rfind('\n').map_or(0, |k| k + 1)]
        } else {
            assert!(text.ends_with('\n'), "{name} ends in a torn line");
            text.as_str()
        };
        for (k, line) in text.lines().enumerate().skip(1) {
            let f: Vec<String> = line.split(',').map(str::to_owned).collect();
            assert_eq!(f.len(), width, "{name} line {}: {line:?}", k + 1);
            rows.push(f);
        }
    }
    rows
}

/// [`csv_rows_of`] once the writers have stopped: every line must be whole.
fn csv_rows(dir: &Path, stem: &str) -> Vec<Vec<String>> {
    csv_rows_of(dir, stem, false)
}

/// The diagnosis log's (seq, r_ohm, class, state) rows, all files in order,
/// read while it is written;
/// `heartbeats`: also the stale rows made without an estimate (sample_ns 0).
fn rows_of(dir: &Path, heartbeats: bool) -> Vec<Row> {
    let header = family(dir, "diagnosis", "csv")
        .iter()
        .rev()
        .find_map(|(_, text)| text.split_once('\n').map(|(h, _)| h.to_owned()))
        .unwrap_or_default();
    let col = |name: &str| header.split(',').position(|h| h == name);
    let (Some(state), Some(sample)) = (col("state"), col("sample_ns")) else {
        return Vec::new();
    };
    csv_rows_of(dir, "diagnosis", true)
        .into_iter()
        .filter(|f| heartbeats || f[sample] != "0")
        .map(|f| {
            (
                f[0].parse().unwrap(),
                f[2].parse().unwrap(),
                f[4].clone(),
                f[state].clone(),
                f[sample].parse().unwrap(),
            )
        })
        .collect()
}

/// (seq, r_ohm, class, state, sample_ns) of one diagnosis row.
type Row = (u64, f64, String, String, u64);

/// The diagnosis log's rows of estimates (no heartbeats).
fn diagnosis_rows(dir: &Path) -> Vec<Row> {
    rows_of(dir, false)
}

fn stop(p: &mut Proc, sig: i32) -> std::process::ExitStatus {
    p.signal(sig);
    p.wait()
}

#[test]
fn a_second_owner_is_refused_and_other_instances_run_side_by_side() {
    let _dog = watchdog("second owner", Duration::from_secs(240));
    let dir = TempDir::new("owner");
    let a = instance("owner-a");
    let b = instance("owner-b");
    let (la, lb) = (dir.join("tty-a"), dir.join("tty-b"));
    let _sa = board_sim(&la, &a, &["--scenario", "paper-2"]);
    let _sb = board_sim(&lb, &b, &["--scenario", "paper-3"]);
    let node = shared::ipc::node("owner-test").unwrap();
    let diag_a = Inlet::<Diagnosis>::open(&node, &a, topic::DIAGNOSIS).unwrap();
    let diag_b = Inlet::<Diagnosis>::open(&node, &b, topic::DIAGNOSIS).unwrap();
    let mut run_a = fdi_run(&a, &la, &dir.join("state-a"), &[]);
    let mut run_b = fdi_run(&b, &lb, &dir.join("state-b"), &[]);
    let mut seen = [0u64; 2];
    until("diagnoses from both instances", Duration::from_secs(60), || {
        for (k, inlet) in [&diag_a, &diag_b].into_iter().enumerate() {
            inlet.wait(Duration::from_millis(50)).unwrap();
            while let Some(d) = inlet.receive().unwrap() {
                if !d.is_heartbeat() {
                    seen[k] += 1;
                }
            }
        }
        (seen[0] > 20 && seen[1] > 20).then_some(())
    });

    // A second launcher of instance a: refused, one line naming it and the
    // owner; another state directory is no way around it.
    for state in ["state-a", "elsewhere"] {
        let state = dir.join(state);
        let args = ["run", "--screen", "off", "--instance", &a, "--port", la.to_str().unwrap()];
        let state_args = ["--state-dir", state.to_str().unwrap()];
        let (ok, err) = run_to_end("fdi", &[&args[..], &state_args[..]].concat());
        assert!(!ok, "a second fdi run with {} ran", state.display());
        let line = err.lines().find(|l| l.starts_with("fdi:")).unwrap_or_default().to_owned();
        assert!(line.contains(&format!("instance {a} is already running")), "{err}");
        assert!(line.contains("fdi pid"), "{err}");
    }
    // A second process of each kind, by hand: refused the same way, before it publishes.
    for (kind, args) in [
        ("estimator", vec!["--instance", a.as_str(), "--state-dir", "/tmp"]),
        ("classifier", vec!["--instance", a.as_str(), "--screen", "off", "--state-dir", "/tmp"]),
        ("acquisition", vec!["--instance", a.as_str(), "--port", la.to_str().unwrap()]),
    ] {
        let (ok, err) = run_to_end(kind, &args);
        assert!(!ok, "a second {kind} ran");
        let last = err.lines().last().unwrap_or_default();
        assert!(
            last.contains(&format!("instance {a} is already running: {kind} pid")),
            "{kind}: {err}"
        );
    }

    // Both instances still run, each with only its own diagnoses, in order.
    let mut last = [None::<u64>; 2];
    let mut more = [0u64; 2];
    until("more diagnoses from both", Duration::from_secs(60), || {
        for (k, inlet) in [&diag_a, &diag_b].into_iter().enumerate() {
            inlet.wait(Duration::from_millis(50)).unwrap();
            while let Some(d) = inlet.receive().unwrap() {
                if d.is_heartbeat() {
                    continue;
                }
                if let Some(l) = last[k] {
                    assert!(d.seq > l, "instance {k}: seq {} after {l}: two publishers?", d.seq);
                }
                last[k] = Some(d.seq);
                more[k] += 1;
            }
        }
        (more[0] > 50 && more[1] > 50).then_some(())
    });
    assert!(stop(&mut run_a, libc::SIGINT).success());
    assert!(stop(&mut run_b, libc::SIGTERM).success());
    // Each log holds its own motor: paper-2 (class 3) and paper-3 (class 4) load R̂ apart.
    let ra = diagnosis_rows(&dir.join("state-a"));
    let rb = diagnosis_rows(&dir.join("state-b"));
    let mean = |r: &[Row]| r.iter().map(|x| x.1).sum::<f64>() / r.len() as f64;
    assert!(ra.len() > 50 && rb.len() > 50);
    assert!(mean(&rb) - mean(&ra) > 0.2, "logs mixed: a {} b {}", mean(&ra), mean(&rb));
}

#[test]
fn a_diagnosis_without_fresh_estimates_is_stale_until_they_come_back() {
    let _dog = watchdog("stale", Duration::from_secs(180));
    let dir = TempDir::new("stale");
    let inst = instance("stale");
    let link = dir.join("tty");
    let _sim = board_sim(&link, &inst, &["--scenario", "paper-1"]);
    let node = shared::ipc::node("stale-test").unwrap();
    let diag = Inlet::<Diagnosis>::open(&node, &inst, topic::DIAGNOSIS).unwrap();
    let state = dir.join("state");
    let mut run = fdi_run(&inst, &link, &state, &[]);
    let next_state = |want: DiagnosisState, what: &str| {
        until(what, Duration::from_secs(60), || {
            diag.wait(Duration::from_millis(100)).unwrap();
            let mut hit = None;
            while let Some(d) = diag.receive().unwrap() {
                if d.state() == want {
                    hit = Some(*d);
                }
            }
            hit
        })
    };
    let ok = next_state(DiagnosisState::Ok, "a class reported");
    assert_eq!(ok.reported_class, 0);
    // Stop the line's process: no estimate at all for longer than stale_after_ms.
    let acq = until("acquisition's pid", Duration::from_secs(10), || pid_of(&inst, "acquisition"));
    // SAFETY: kill(2) on a process of this test's instance.
    unsafe { libc::kill(acq as i32, libc::SIGSTOP) };
    let stale = next_state(DiagnosisState::Stale, "the stale state");
    assert_eq!(stale.reported_class, shared::CLASS_NONE, "stale names no class");
    assert!(stale.is_heartbeat());
    // SAFETY: as above.
    unsafe { libc::kill(acq as i32, libc::SIGCONT) };
    let back = next_state(DiagnosisState::Ok, "the class again");
    assert_eq!(back.reported_class, 0);
    assert!(stop(&mut run, libc::SIGINT).success());
    let rows = rows_of(&state, true);
    let first_stale = rows.iter().position(|r| r.3 == "stale").expect("stale rows in the log");
    assert!(rows[first_stale..].iter().any(|r| r.3 == "ok" && r.2 == "0"), "cleared in the log");
    assert!(rows.iter().filter(|r| r.3 == "stale").all(|r| r.2 == "none"));
}

/// Waits until the diagnosis log has `n` rows sampled after `before`; returns those.
/// (Rows are picked by their sample instant: a log read while it rotates may
/// miss a file for a moment, so counts are not to be trusted.)
fn rows_after(state: &Path, before: &Row, n: usize, what: &str) -> Vec<Row> {
    let end = std::time::Instant::now() + Duration::from_secs(120);
    loop {
        let r: Vec<Row> = diagnosis_rows(state).into_iter().filter(|r| r.4 > before.4).collect();
        if r.len() >= n {
            return r;
        }
        if std::time::Instant::now() > end {
            for kind in ["acquisition", "estimator", "classifier"] {
                let log =
                    std::fs::read_to_string(state.join(format!("{kind}.log"))).unwrap_or_default();
                let tail: Vec<&str> = log.lines().rev().take(6).collect();
                eprintln!("--- {kind}.log (last lines, newest first):\n{}", tail.join("\n"));
            }
            panic!("gave up waiting for {what}");
        }
        std::thread::sleep(Duration::from_millis(20));
    }
}

#[test]
fn every_kind_of_restart_resumes_warm() {
    let _flood = flood();
    let _dog = watchdog("warm restarts", Duration::from_secs(600));
    let dir = TempDir::new("warm");
    let inst = instance("warm");
    let link = dir.join("tty");
    let state = dir.join("state");
    let scenario = constant_scenario(&dir, 1, 10_000_000.0);
    let cfg = dir.join("fdi.toml");
    // Fast mode runs ~50 000 frames a second: checkpoint often, so the last
    // one is as close in motor time as a 5 s interval is in real time.
    std::fs::write(&cfg, "[estimator]\ncheckpoint_interval_ms = 5\n").unwrap();
    let _sim = board_sim(&link, &inst, &["--fast", "--scenario", scenario.to_str().unwrap()]);
    let args = ["--lossless", "--config", cfg.to_str().unwrap()];
    let mut run = fdi_run(&inst, &link, &state, &args);
    // Converged on class 1 (+2 Ω) first: a cold start takes minutes of motor time.
    until("class 1 reported", Duration::from_secs(120), || {
        let r = diagnosis_rows(&state);
        (r.len() > 100 && r.iter().rev().take(50).all(|r| r.2 == "1" && r.3 == "ok")).then_some(())
    });
    std::thread::sleep(Duration::from_millis(500));

    let check = |variant: &str, before: &Row, after: &[Row]| {
        let first = &after[0];
        let err = (first.1 - before.1).abs() / before.1;
        assert!(
            err < 0.01,
            "{variant}: first R̂ after {} vs {} before ({:.2} %)",
            first.1,
            before.1,
            100.0 * err
        );
        let back = after.iter().take(50).position(|r| r.2 == "1");
        assert!(
            back.is_some(),
            "{variant}: class 1 not back within 50 diagnoses (1 s): {:?}",
            &after[..5]
        );
        eprintln!(
            "{variant}: R̂ {:.4} → {:.4} Ω, class back at diagnosis {}",
            before.1,
            first.1,
            back.unwrap()
        );
    };

    // The launcher stopped by SIGINT, SIGTERM and SIGKILL, then started again.
    for (variant, sig) in
        [("SIGINT", libc::SIGINT), ("SIGTERM", libc::SIGTERM), ("kill -9", libc::SIGKILL)]
    {
        let st = stop(&mut run, sig);
        if sig != libc::SIGKILL {
            assert!(st.success(), "{variant}: fdi run exited {st}");
        }
        // Its children die with it (kill -9: by PR_SET_PDEATHSIG); wait until they are gone.
        until("the old processes to be gone", Duration::from_secs(30), || {
            ["acquisition", "estimator", "classifier", "fdi"]
                .iter()
                .all(|k| pid_of(&inst, k).is_none())
                .then_some(())
        });
        let before = diagnosis_rows(&state).last().unwrap().clone();
        run = fdi_run(&inst, &link, &state, &args);
        let after = rows_after(&state, &before, 60, "diagnoses after the restart");
        check(variant, &before, &after);
    }

    // One process killed under the running launcher: it is restarted, warm.
    for kind in ["estimator", "classifier", "acquisition"] {
        let pid = until("its pid", Duration::from_secs(10), || pid_of(&inst, kind));
        // SAFETY: kill(2) on a process of this test's instance.
        unsafe { libc::kill(pid as i32, libc::SIGKILL) };
        until("it to be gone", Duration::from_secs(30), || {
            pid_of(&inst, kind).is_none_or(|p| p != pid).then_some(())
        });
        std::thread::sleep(Duration::from_millis(100));
        let before = diagnosis_rows(&state).last().unwrap().clone();
        until("it restarted", Duration::from_secs(60), || {
            pid_of(&inst, kind).filter(|&p| p != pid)
        });
        let after = rows_after(&state, &before, 60, "diagnoses after its restart");
        check(&format!("kill -9 {kind}"), &before, &after);
    }
    assert!(stop(&mut run, libc::SIGINT).success());
    let rows = csv_rows(&state, "diagnosis");
    assert!(!rows.is_empty(), "whole lines after every kind of stop");
    // the log's time axis through all of it: motor time never back, and
    // the wall clock at each sample (RFC 3339, UTC, ms) in the last column
    // (the wall clock is re-read once a second, so it may step by a few
    // µs there; an NTP step could move it further: not asserted)
    let mut last = f64::NEG_INFINITY;
    for f in rows.iter().filter(|f| !f[1].is_empty()) {
        let (t, wall) = (f[1].parse::<f64>().unwrap(), f.last().unwrap());
        assert!(t >= last, "motor_time_s {t} after {last} (seq {})", f[0]);
        let b = wall.as_bytes();
        assert!(
            b.len() == 24 && b[10] == b'T' && b[19] == b'.' && wall.ends_with('Z'),
            "time {wall:?}"
        );
        last = t;
    }
    let est_log = std::fs::read_to_string(state.join("estimator.log")).unwrap();
    assert!(est_log.matches("warm start: resumed from checkpoint").count() >= 4, "{est_log}");
    let cls_log = std::fs::read_to_string(state.join("classifier.log")).unwrap();
    assert!(cls_log.contains("warm start: class 1"), "{cls_log}");
}

#[test]
fn a_checkpoint_of_another_instance_or_a_damaged_one_starts_cold_with_a_warning() {
    let _dog = watchdog("foreign checkpoint", Duration::from_secs(120));
    let dir = TempDir::new("foreign");
    let a = instance("ckpt-a");
    let b = instance("ckpt-b");
    // Instance a leaves a checkpoint (the estimator writes one on exit).
    let sa = dir.join("a");
    let mut est =
        fdi_tests::process("estimator", &["--instance", &a, "--state-dir", sa.to_str().unwrap()]);
    until("a's lock", Duration::from_secs(10), || pid_of(&a, "estimator"));
    assert!(stop(&mut est, libc::SIGTERM).success());
    let ckpt = std::fs::read(sa.join("estimator.ckpt")).expect("a checkpoint on exit");
    let sb = dir.join("b");
    std::fs::create_dir_all(&sb).unwrap();
    for (what, bytes, want) in [
        ("another instance's", ckpt.clone(), format!("it is of instance {a}, not {b}; cold start")),
        ("a damaged", ckpt[..ckpt.len() / 2].to_vec(), "cold start".to_owned()),
        ("a garbage", b"\xff\xfe\x00junk".to_vec(), "cold start".to_owned()),
    ] {
        std::fs::write(sb.join("estimator.ckpt"), &bytes).unwrap();
        let mut cmd = Command::new(bin("estimator"));
        cmd.args(["--instance", &b, "--state-dir", sb.to_str().unwrap()]).env("RUST_LOG", "info");
        cmd.stderr(std::process::Stdio::piped());
        let mut p = Proc::spawn_keeping_stderr("estimator", cmd);
        until("b's estimator", Duration::from_secs(10), || pid_of(&b, "estimator"));
        let st = stop(&mut p, libc::SIGTERM);
        let mut err = String::new();
        use std::io::Read;
        p.child.stderr.take().unwrap().read_to_string(&mut err).unwrap();
        assert!(st.success(), "{what}: {err}");
        let warns: Vec<&str> = err.lines().filter(|l| l.contains("WARN")).collect();
        assert_eq!(warns.len(), 1, "{what}: one warning: {err}");
        assert!(warns[0].contains(&want), "{what}: {}", warns[0]);
        assert!(!err.contains("warm start"), "{what}: resumed: {err}");
    }
}

/// A small real tmpfs mounted at a directory for the life of the guard.
struct Tmpfs(PathBuf);

impl Tmpfs {
    fn mount(dir: &Path, size: &str) -> Self {
        std::fs::create_dir_all(dir).unwrap();
        let st = Command::new("mount")
            .args(["-t", "tmpfs", "-o", &format!("size={size}"), "tmpfs"])
            .arg(dir)
            .status()
            .expect("running mount");
        assert!(st.success(), "mount -t tmpfs failed: the full-disk test needs root");
        Self(dir.to_owned())
    }
}

impl Drop for Tmpfs {
    fn drop(&mut self) {
        let _ = Command::new("umount").arg("-l").arg(&self.0).status();
    }
}

#[test]
fn a_full_disk_pauses_logging_but_never_the_diagnosis() {
    let _dog = watchdog("full disk", Duration::from_secs(240));
    let dir = TempDir::new("full");
    let inst = instance("full");
    let link = dir.join("tty");
    let state = dir.join("state");
    let _fs = Tmpfs::mount(&state, "4m");
    let cfg = dir.join("fdi.toml");
    std::fs::write(&cfg, "[storage]\nmax_bytes = 2097152\nfile_bytes = 131072\n").unwrap();
    let _sim = board_sim(&link, &inst, &["--scenario", "paper-1"]);
    let node = shared::ipc::node("full-test").unwrap();
    let diag = Inlet::<Diagnosis>::open(&node, &inst, topic::DIAGNOSIS).unwrap();
    let link_in = Inlet::<LinkHealth>::open(&node, &inst, topic::LINK).unwrap();
    let mut cmd = Command::new(bin("fdi"));
    cmd.env_remove("CARGO");
    cmd.env("RUST_LOG", "info")
        .args(["run", "--screen", "off", "--instance", &inst, "--config", cfg.to_str().unwrap()])
        .arg("--port")
        .arg(&link)
        .arg("--state-dir")
        .arg(&state)
        .stderr(std::process::Stdio::piped());
    let mut run = Proc::spawn_keeping_stderr("fdi run", cmd);
    let stderr = run.child.stderr.take().unwrap();
    let said = std::sync::Arc::new(std::sync::Mutex::new(String::new()));
    let said2 = said.clone();
    std::thread::spawn(move || {
        use std::io::BufRead;
        for line in std::io::BufReader::new(stderr).lines().map_while(Result::ok) {
            said2.lock().unwrap().push_str(&(line + "\n"));
        }
    });
    let mut count = 0u64;
    let mut count_for = |secs: f64| {
        let end = std::time::Instant::now() + Duration::from_secs_f64(secs);
        let mut n = 0;
        while std::time::Instant::now() < end {
            diag.wait(Duration::from_millis(100)).unwrap();
            while let Some(d) = diag.receive().unwrap() {
                n += u64::from(!d.is_heartbeat());
            }
        }
        count += n;
        n
    };
    until("the first diagnoses", Duration::from_secs(60), || {
        diag.wait(Duration::from_millis(100)).unwrap();
        diag.receive().unwrap().map(|_| ())
    });
    assert!(count_for(2.0) > 0, "diagnoses before the disk fills");
    // Fill the disk.
    let filler = state.join("filler");
    {
        use std::io::Write;
        let mut f = std::fs::File::create(&filler).unwrap();
        let block = vec![0u8; 64 * 1024];
        while f.write_all(&block).is_ok() {}
        let _ = f.sync_all();
    }
    let during = count_for(4.0);
    assert!(during > 100, "the diagnosis went on while the disk was full ({during} in 4 s)");
    for kind in ["acquisition", "estimator", "classifier", "fdi"] {
        assert!(pid_of(&inst, kind).is_some(), "{kind} exited on a full disk");
    }
    std::fs::remove_file(&filler).unwrap();
    let freed_ns = shared::monotonic_ns();
    count_for(4.0);
    let mut frames_good = 0;
    while let Some(l) = link_in.receive().unwrap() {
        frames_good = l.frames_good;
    }
    assert!(stop(&mut run, libc::SIGINT).success());
    // The processes say it in their own logs, or (when those cannot be
    // written either) on the launcher's stderr.
    let mut said = said.lock().unwrap().clone();
    for e in std::fs::read_dir(&state).unwrap().flatten() {
        if e.file_name().to_string_lossy().contains(".log") {
            said += &std::fs::read_to_string(e.path()).unwrap_or_default();
        }
    }
    assert!(said.contains("logging paused"), "{said}");
    assert!(said.contains("logging resumed"), "{said}");
    // The diagnosis kept up with the frames (the test's subscriber attached late by < 1 s of frames).
    assert!(count + 100 >= frames_good, "{count} diagnoses for {frames_good} frames");
    // Whole lines only, and logging came back after the disk was freed.
    let rows = csv_rows(&state, "diagnosis");
    assert!(!rows.is_empty(), "no diagnosis rows");
    let header = family(&state, "diagnosis", "csv")
        .last()
        .map(|(_, t)| t.lines().next().unwrap_or_default().to_owned())
        .unwrap_or_default();
    let sample_col = header.split(',').position(|h| h == "sample_ns").expect("a sample_ns column");
    assert!(
        rows.iter().any(|r| r[sample_col].parse::<u64>().unwrap_or(0) > freed_ns),
        "no row after the disk was freed"
    );
    csv_rows(&state, "frames");
}

#[test]
fn a_million_frames_in_constant_memory_and_under_the_disk_budget() {
    const FRAMES: u64 = 1_000_000;
    const MAX_BYTES: u64 = 16 * 1024 * 1024;
    let _flood = flood();
    let _dog = watchdog("soak", Duration::from_secs(1500));
    let dir = TempDir::new("soak");
    let inst = instance("soak");
    let link = dir.join("tty");
    let state = dir.join("state");
    let cfg = dir.join("fdi.toml");
    std::fs::write(
        &cfg,
        format!("[storage]\nmax_bytes = {MAX_BYTES}\nfile_bytes = {}\n", MAX_BYTES / 16),
    )
    .unwrap();
    let scenario = constant_scenario(&dir, 0, FRAMES as f64 * 0.02);
    let mut sim = board_sim(&link, &inst, &["--fast", "--scenario", scenario.to_str().unwrap()]);
    let node = shared::ipc::node("soak-test").unwrap();
    let diag = Inlet::<Diagnosis>::open(&node, &inst, topic::DIAGNOSIS).unwrap();
    let mut run = fdi_run(&inst, &link, &state, &["--lossless", "--config", cfg.to_str().unwrap()]);
    let kinds = ["acquisition", "estimator", "classifier", "fdi"];
    let mut next_seq = 0u64;
    let mut rss_warm: Option<Vec<u64>> = None;
    let mut rss_max = vec![0u64; kinds.len()];
    let mut disk_max = 0u64;
    let du = |d: &Path| -> u64 {
        std::fs::read_dir(d)
            .unwrap()
            .flatten()
            .filter_map(|e| e.metadata().ok())
            .filter(|m| m.is_file())
            .map(|m| m.len())
            .sum()
    };
    while next_seq < FRAMES {
        diag.wait(Duration::from_millis(200)).unwrap();
        while let Some(d) = diag.receive().unwrap() {
            if d.is_heartbeat() {
                continue;
            }
            assert_eq!(d.seq, next_seq, "a diagnosis lost or out of order");
            next_seq += 1;
            if next_seq.is_multiple_of(50_000) {
                let rss: Vec<u64> =
                    kinds.iter().map(|k| pid_of(&inst, k).map_or(0, vm_rss_kb)).collect();
                if next_seq == 200_000 {
                    rss_warm = Some(rss.clone());
                }
                if next_seq > 200_000 {
                    for (m, r) in rss_max.iter_mut().zip(&rss) {
                        *m = (*m).max(*r);
                    }
                }
                disk_max = disk_max.max(du(&state));
            }
        }
    }
    let rss_end: Vec<u64> = kinds.iter().map(|k| pid_of(&inst, k).map_or(0, vm_rss_kb)).collect();
    assert!(stop(&mut run, libc::SIGINT).success());
    let _ = stop(&mut sim, libc::SIGTERM);
    let warm = rss_warm.unwrap();
    for (k, kind) in kinds.iter().enumerate() {
        let grown = rss_max[k].max(rss_end[k]).saturating_sub(warm[k]);
        eprintln!(
            "{kind}: VmRSS {} kB at 200 000 frames, at most {} kB after, {} kB at the end",
            warm[k], rss_max[k], rss_end[k]
        );
        assert!(warm[k] > 0, "{kind} not found");
        assert!(grown <= 2048, "{kind} grew by {grown} kB after warm-up");
    }
    let disk = du(&state).max(disk_max);
    eprintln!("state directory: at most {disk} bytes of a {MAX_BYTES}-byte budget");
    assert!(disk <= MAX_BYTES, "{disk} bytes on disk, budget {MAX_BYTES}");
    // Every file well formed; what the budget kept is a contiguous run ending at the last frame.
    for stem in ["frames", "diagnosis"] {
        let rows = csv_rows(&state, stem);
        assert!(!rows.is_empty(), "no {stem} rows kept");
        let seqs: Vec<u64> = rows.iter().map(|r| r[0].parse().unwrap()).collect();
        assert_eq!(*seqs.last().unwrap(), FRAMES - 1, "{stem}: the last row");
        let gaps = seqs.windows(2).filter(|w| w[1] != w[0] + 1).count();
        assert_eq!(gaps, 0, "{stem}: rows lost inside what the budget kept");
        eprintln!(
            "{stem}: kept rows {}..={} in {} files",
            seqs[0],
            FRAMES - 1,
            family(&state, stem, "csv").len()
        );
    }
    for (name, text) in family(&state, "latency", "hlog") {
        assert!(text.starts_with("#"), "{name}: no header");
        assert!(text.is_empty() || text.ends_with('\n'), "{name}: torn");
    }
}
