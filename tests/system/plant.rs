//! Many motors on one PC: `fdi run --config plant.toml` runs one instance
//! per `[[motor]]`, each with its own processes and files; a missing port
//! or a killed process stays with its motor; `fdi top --plain` lists them.

use std::io::Read as _;
use std::path::Path;
use std::process::{Command, Stdio};
use std::time::Duration;

use fdi_tests::{Proc, TempDir, bin, board_sim, instance, state_root, watchdog};

/// The pid of `process` of `instance`, from its instance lock.
fn pid_of(instance: &str, process: &str) -> Option<i32> {
    let holder = runtime::InstanceLock::holder(instance, process)?;
    holder.rsplit("pid ").next()?.trim().parse().ok()
}

/// The frames a diagnosis log has diagnosed: its distinct `seq` values
/// (heartbeats repeat the last one).
fn log_rows(path: &Path) -> Vec<u64> {
    let mut seqs: Vec<u64> = column(path, "seq").iter().filter_map(|s| s.parse().ok()).collect();
    seqs.dedup();
    seqs
}

/// The column `name` of a diagnosis log's rows.
fn column(path: &Path, name: &str) -> Vec<String> {
    let text = std::fs::read_to_string(path).unwrap_or_default();
    let mut lines = text.lines().filter(|l| !l.starts_with('#'));
    let Some(header) = lines.next() else { return Vec::new() };
    let Some(i) = header.split(',').position(|c| c == name) else { return Vec::new() };
    lines.filter_map(|l| l.split(',').nth(i).map(str::to_owned)).collect()
}

/// Starts `fdi run` on `plant`, stderr piped (read at the end).
fn fdi_run(plant: &Path, state: &Path, extra: &[&str]) -> Proc {
    let mut cmd = Command::new(bin("fdi"));
    cmd.env_remove("CARGO").env("RUST_LOG", "warn");
    cmd.arg("run").arg("--config").arg(plant).arg("--state-dir").arg(state).args(extra);
    cmd.stderr(Stdio::piped());
    Proc::spawn_keeping_stderr("fdi run", cmd)
}

/// Waits (test side, in 200 ms steps) until `ok`, at most `limit`.
fn wait_for(what: &str, limit: Duration, mut ok: impl FnMut() -> bool) {
    fdi_tests::until(what, limit, Duration::from_millis(200), || ok().then_some(()));
}

fn stop(mut p: Proc) -> (std::process::ExitStatus, String, String) {
    p.signal(libc::SIGINT);
    let st = p.wait();
    let mut out = String::new();
    let mut err = String::new();
    if let Some(mut o) = p.child.stdout.take() {
        let _ = o.read_to_string(&mut out);
    }
    if let Some(mut e) = p.child.stderr.take() {
        let _ = e.read_to_string(&mut err);
    }
    (st, out, err)
}

#[test]
fn a_plant_of_simulated_motors_keeps_each_motor_to_itself() {
    let _w = watchdog("plant fast", Duration::from_secs(240));
    let dir = TempDir::new("plant");
    // Three motors, each its own fault and length, so that a log holding
    // another motor's rows would show by its class or its count.
    let motors =
        [(instance("pa"), 0u32, 60.0), (instance("pb"), 2, 80.0), (instance("pc"), 4, 100.0)];
    let mut boards = Vec::new();
    let mut plant = String::from("[classifier]\ncredible_posterior = 0.95\n");
    for (name, class, secs) in &motors {
        let scenario = dir.join(&format!("{name}.toml"));
        std::fs::write(
            &scenario,
            format!("duration_s = {secs}\n[[fault]]\nat_s = 0.0\nclass = {class}\n"),
        )
        .unwrap();
        let link = dir.join(&format!("{name}.tty"));
        let s = scenario.display().to_string();
        boards.push(board_sim(&link, name, &["--fast", "--scenario", &s, "--linger", "120"]));
        plant += &format!("\n[[motor]]\ninstance = \"{name}\"\nport = \"{}\"\n", link.display());
    }
    // A fourth motor whose adapter is not plugged in.
    let missing = instance("pd");
    plant += &format!(
        "\n[[motor]]\ninstance = \"{missing}\"\nport = \"{}\"\n",
        dir.join("none.tty").display()
    );
    let plant_file = dir.join("plant.toml");
    std::fs::write(&plant_file, plant).unwrap();
    let state = dir.join("state");

    let run = fdi_run(&plant_file, &state, &["--lossless"]);
    for (name, _, secs) in &motors {
        let rows = (*secs * 50.0) as usize;
        let log = state.join(name).join("diagnosis.csv");
        wait_for(&format!("{name}'s {rows} diagnoses"), Duration::from_secs(180), || {
            log_rows(&log).len() >= rows
        });
    }
    // fdi top finds every instance by itself, the one without a port too.
    let mut top = Command::new(bin("fdi"));
    top.args(["top", "--plain", "--count", "2"]).env("STATE_DIRECTORY", state_root());
    let out = top.output().expect("fdi top");
    assert!(out.status.success(), "{}", String::from_utf8_lossy(&out.stderr));
    let table = String::from_utf8_lossy(&out.stdout);
    for name in motors.iter().map(|m| &m.0).chain([&missing]) {
        assert!(table.lines().any(|l| l.starts_with(name.as_str())), "{name} not in\n{table}");
    }

    let (st, summary, err) = stop(run);
    assert!(st.success(), "fdi run: {st}\n{summary}\n{err}");
    assert!(
        err.contains(&missing) && err.contains("is missing"),
        "the missing port is reported:\n{err}"
    );
    for (name, class, secs) in &motors {
        let log = state.join(name).join("diagnosis.csv");
        let n = (*secs * 50.0) as u64;
        assert_eq!(log_rows(&log), (0..n).collect::<Vec<_>>(), "{name}: each own frame once");
        // The diagnoses of frames: after the scenario's end come `stale`
        // heartbeats, which name no class.
        let reported: Vec<String> = column(&log, "class")
            .into_iter()
            .zip(column(&log, "state"))
            .filter(|(_, st)| st != "stale")
            .map(|(c, _)| c)
            .collect();
        assert_eq!(reported.last().map(String::as_str), Some(class.to_string().as_str()), "{name}");
        let wrong =
            reported.iter().filter(|c| c.parse::<i32>().is_ok_and(|c| c != *class as i32)).count();
        assert_eq!(wrong, 0, "{name}: never another motor's class");
        assert!(summary.contains(name.as_str()), "{name} in the summary:\n{summary}");
    }
    // The motor without a port ran its classifier (stale, no class), and no frame.
    let idle = state.join(&missing).join("diagnosis.csv");
    assert!(column(&idle, "state").iter().all(|s| s == "stale"), "{missing}: only heartbeats");
    assert!(summary.contains(missing.as_str()), "{missing} in the summary:\n{summary}");
    drop(boards);
}

#[test]
fn a_killed_process_stays_with_its_motor() {
    let _w = watchdog("plant kill", Duration::from_secs(180));
    let dir = TempDir::new("plant-kill");
    let a = instance("ka");
    let b = instance("kb");
    let mut boards = Vec::new();
    let mut plant = String::new();
    for name in [&a, &b] {
        let link = dir.join(&format!("{name}.tty"));
        boards.push(board_sim(&link, name, &[]));
        plant += &format!("[[motor]]\ninstance = \"{name}\"\nport = \"{}\"\n\n", link.display());
    }
    let plant_file = dir.join("plant.toml");
    std::fs::write(&plant_file, plant).unwrap();
    let state = dir.join("state");
    let run = fdi_run(&plant_file, &state, &[]);
    let rows = |n: &str| log_rows(&state.join(n).join("diagnosis.csv")).len();
    wait_for("both motors diagnosing", Duration::from_secs(60), || rows(&a) > 50 && rows(&b) > 50);

    let victim = pid_of(&a, "estimator").expect("a's estimator runs");
    // SAFETY: kill(2) of a process this test's fdi started.
    unsafe { libc::kill(victim, libc::SIGKILL) };
    let b_before = rows(&b);
    // b goes on while a's estimator is down and restarted.
    wait_for("a's estimator restarted", Duration::from_secs(60), || {
        pid_of(&a, "estimator").is_some_and(|p| p != victim)
    });
    wait_for("b still diagnosing", Duration::from_secs(30), || rows(&b) > b_before + 100);
    let a_after = rows(&a);
    wait_for("a diagnosing again", Duration::from_secs(60), || rows(&a) > a_after + 50);

    let (st, summary, err) = stop(run);
    assert!(st.success(), "fdi run: {st}\n{summary}\n{err}");
    assert!(err.contains(&format!("{a}: estimator exited")), "{err}");
    assert!(!err.contains(&format!("{b}: estimator exited")), "{err}");
    assert!(summary.contains("restarts: estimator 1"), "{summary}");
    drop(boards);
}

#[test]
fn a_plant_file_without_motors_or_ports_is_refused_in_one_line() {
    let dir = TempDir::new("plant-bad");
    let f = dir.join("plant.toml");
    std::fs::write(&f, "[[motor]]\ninstance = \"x1\"\n").unwrap();
    let out = Command::new(bin("fdi")).arg("run").arg("--config").arg(&f).output().unwrap();
    assert!(!out.status.success());
    let err = String::from_utf8_lossy(&out.stderr);
    assert_eq!(err.trim().lines().count(), 1, "{err}");
    assert!(err.contains("x1") && err.contains("no port"), "{err}");
    std::fs::write(&f, "[[motor]]\ninstance = \"x1\"\nport = \"/dev/null\"\n[[motor]]\ninstance = \"x1\"\nport = \"/dev/null\"\n").unwrap();
    let out = Command::new(bin("fdi")).arg("run").arg("--config").arg(&f).output().unwrap();
    assert!(!out.status.success());
    let err = String::from_utf8_lossy(&out.stderr);
    assert!(err.contains("listed twice"), "{err}");
}

#[test]
fn the_units_of_a_plant_are_one_target_per_motor() {
    let dir = TempDir::new("plant-units");
    let f = dir.join("plant.toml");
    std::fs::write(
        &f,
        "[[motor]]\ninstance = \"pump1\"\nport = \"/dev/ttyUSB0\"\n[[motor]]\ninstance = \"fan2\"\nport = \"/dev/ttyUSB1\"\n",
    )
    .unwrap();
    let out = Command::new(bin("fdi")).arg("units").arg("--config").arg(&f).output().unwrap();
    assert!(out.status.success());
    assert_eq!(String::from_utf8_lossy(&out.stdout), "fdi@pump1.target\nfdi@fan2.target\n");
    // What the systemd generator does at boot.
    let wants = dir.join("gen/multi-user.target.wants");
    let st = Command::new(bin("fdi"))
        .arg("units")
        .arg("--config")
        .arg(&f)
        .arg("--wants-dir")
        .arg(&wants)
        .status()
        .unwrap();
    assert!(st.success());
    for m in ["pump1", "fan2"] {
        let target = std::fs::read_link(wants.join(format!("fdi@{m}.target"))).unwrap();
        assert_eq!(target, Path::new("/lib/systemd/system/fdi@.target"));
    }
    let generator = fdi_tests::repo_root().join("packaging/systemd/fdi-plant-generator");
    let st = Command::new("sh").arg("-n").arg(&generator).status().unwrap();
    assert!(st.success(), "the generator is valid sh");
}
