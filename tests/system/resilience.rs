//! kill -9 of each process in turn while the system runs in real time, and
//! bad input: each fatal error is one line that names the problem.

use std::path::Path;
use std::time::Duration;

use fdi_tests::{Proc, TempDir, board_sim, instance, process, run_to_end, watchdog};
use shared::{Diagnosis, Estimate, Inlet, topic};

struct System<'a> {
    dir: &'a TempDir,
    inst: String,
    link: std::path::PathBuf,
    procs: Vec<(&'static str, Proc)>,
}

impl System<'_> {
    fn args(&self, name: &str) -> Vec<String> {
        let d = |f: &str| self.dir.join(f).display().to_string();
        let mut a: Vec<String> = vec!["--instance".into(), self.inst.clone()];
        match name {
            "acquisition" => a.extend(["--port".into(), self.link.display().to_string()]),
            "estimator" => a.extend([
                "--checkpoint".into(),
                d("est.ckpt"),
                "--checkpoint-interval-ms".into(),
                "200".into(),
            ]),
            "classifier" => {
                a.extend(["--screen".into(), "off".into(), "--log".into(), d("diagnosis.csv")])
            }
            _ => unreachable!(),
        }
        a
    }

    fn start(&mut self, name: &'static str) {
        let p = if name == "board-sim" {
            board_sim(&self.link, &self.inst, &["--scenario", "paper-1", "--linger", "0"])
        } else {
            let a = self.args(name);
            process(name, &a.iter().map(String::as_str).collect::<Vec<_>>())
        };
        self.procs.retain(|(n, _)| *n != name);
        self.procs.push((name, p));
    }

    fn kill9(&mut self, name: &str) {
        let (_, p) = self.procs.iter_mut().find(|(n, _)| *n == name).expect("running");
        p.signal(libc::SIGKILL);
        p.wait();
    }
}

/// Waits for `n` more diagnoses; returns the last estimate seen meanwhile.
fn wait_for(
    diag: &Inlet<Diagnosis>,
    est: &Inlet<Estimate>,
    n: usize,
    what: &str,
) -> Option<Estimate> {
    let mut got = 0;
    let mut last = None;
    while got < n {
        assert!(diag.wait(Duration::from_secs(30)).unwrap(), "no diagnosis for 30 s {what}");
        while diag.receive().unwrap().is_some() {
            got += 1;
        }
        while let Some(e) = est.receive().unwrap() {
            last = Some(*e);
        }
    }
    last
}

fn first_estimate_after(est: &Inlet<Estimate>) -> Estimate {
    loop {
        assert!(est.wait(Duration::from_secs(30)).unwrap(), "no estimate for 30 s");
        if let Some(e) = est.receive().unwrap() {
            return *e;
        }
    }
}

fn assert_log_readable(path: &Path) {
    let text = std::fs::read_to_string(path).unwrap();
    assert!(text.ends_with('\n'), "diagnosis log ends in a torn line");
    let mut lines = text.lines();
    let header = lines.next().expect("header");
    let fields = header.split(',').count();
    for (i, l) in lines.enumerate() {
        assert_eq!(
            l.split(',').count(),
            fields,
            "line {} of the diagnosis log is broken: {l:?}",
            i + 2
        );
        assert_ne!(l, header, "header repeated at line {}", i + 2);
    }
}

#[test]
fn kill_9_of_each_process_then_restart_resumes_the_pipeline() {
    let _w = watchdog("kill_9_of_each_process", Duration::from_secs(240));
    let dir = TempDir::new("kill9");
    let inst = instance("kill9");
    let node = shared::ipc::node("test-kill9").unwrap();
    let diag = Inlet::<Diagnosis>::open(&node, &inst, topic::DIAGNOSIS).unwrap();
    let est = Inlet::<Estimate>::open(&node, &inst, topic::ESTIMATES).unwrap();
    let mut sys = System { dir: &dir, link: dir.join("tty"), inst, procs: Vec::new() };
    for name in ["board-sim", "classifier", "estimator", "acquisition"] {
        sys.start(name);
    }
    // 3 s of frames: the estimator has converged and checkpointed.
    let before = wait_for(&diag, &est, 150, "at start").expect("estimates");

    sys.kill9("estimator");
    while est.receive().unwrap().is_some() {}
    sys.start("estimator");
    let resumed = first_estimate_after(&est);
    assert!(
        (resumed.motor.r_ohm - before.motor.r_ohm).abs() < 0.05,
        "estimator did not resume from its checkpoint: R̂ {} before, {} after",
        before.motor.r_ohm,
        resumed.motor.r_ohm
    );
    wait_for(&diag, &est, 50, "after the estimator's restart");

    for name in ["classifier", "acquisition", "board-sim"] {
        sys.kill9(name);
        std::thread::sleep(Duration::from_millis(300));
        sys.start(name);
        wait_for(&diag, &est, 50, &format!("after {name}'s restart"));
        if name == "classifier" {
            assert_log_readable(&dir.join("diagnosis.csv"));
        }
    }
    for (_, p) in sys.procs.iter_mut().rev() {
        p.signal(libc::SIGTERM);
    }
    for (name, p) in sys.procs.iter_mut() {
        let st = p.wait();
        assert!(st.success() || *name == "board-sim", "{name} exited with {st} on SIGTERM");
    }
    assert_log_readable(&dir.join("diagnosis.csv"));
}

fn one_line(stderr: &str) -> &str {
    let lines: Vec<&str> = stderr.lines().filter(|l| !l.trim().is_empty()).collect();
    assert_eq!(lines.len(), 1, "expected one line on stderr, got:\n{stderr}");
    lines[0]
}

#[test]
fn missing_port_is_one_line_naming_it() {
    let (ok, err) = run_to_end(
        "acquisition",
        &["--port", "/dev/fdi-no-such-port", "--instance", &instance("bad")],
    );
    assert!(!ok);
    assert!(one_line(&err).contains("/dev/fdi-no-such-port"), "{err}");
    let (ok, err) = run_to_end(
        "fdi",
        &["run", "--port", "/dev/fdi-no-such-port", "--log", "/tmp/fdi-unused.csv"],
    );
    assert!(!ok);
    assert!(one_line(&err).contains("/dev/fdi-no-such-port"), "{err}");
}

#[test]
fn malformed_config_is_one_line_naming_the_file() {
    let dir = TempDir::new("badcfg");
    let cfg = dir.join("broken.toml");
    std::fs::write(&cfg, "[link\nbaud = ").unwrap();
    let c = cfg.to_str().unwrap();
    let inst = instance("badcfg");
    for (name, extra) in [
        ("acquisition", vec!["--port", "/dev/null"]),
        ("estimator", vec![]),
        ("classifier", vec!["--screen", "off"]),
    ] {
        let mut args = vec!["--config", c, "--instance", &inst];
        args.extend(extra);
        let (ok, err) = run_to_end(name, &args);
        assert!(!ok, "{name} accepted a broken config");
        assert!(one_line(&err).contains("broken.toml"), "{name}: {err}");
    }
}

#[test]
fn singular_covariance_is_one_line_naming_the_class() {
    let dir = TempDir::new("badmodel");
    let model = dir.join("model.toml");
    std::fs::write(
        &model,
        "[[class]]\nmean = [2.18]\ncovariance = [[8.6e-4]]\n[[class]]\nname = \"flat\"\nmean = [2.33]\ncovariance = [[0.0]]\n",
    )
    .unwrap();
    let (ok, err) = run_to_end(
        "classifier",
        &["--model", model.to_str().unwrap(), "--screen", "off", "--instance", &instance("badm")],
    );
    assert!(!ok);
    let line = one_line(&err);
    assert!(line.contains("class 1"), "{line}");
}
