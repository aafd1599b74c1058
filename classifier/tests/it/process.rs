//! The classifier as a process: estimates in over iceoryx2, diagnoses out,
//! log file, SIGTERM.

use std::process::Stdio;
use std::time::{Duration, Instant};

use shared::{
    CLASS_NONE, CLASS_UNKNOWN, Delivery, Diagnosis, Estimate, Inlet, Outlet, Stamps, topic,
};

use crate::{ChildGuard, bin, csv_rows, unique_instance};

const WATCHDOG: Duration = Duration::from_secs(60);

fn estimate(seq: u64, r: f64) -> Estimate {
    let now = shared::monotonic_ns();
    Estimate {
        seq,
        stamps: Stamps {
            sample_ns: now - 6_000_000,
            first_byte_ns: now - 5_900_000,
            last_byte_ns: now - 400_000,
            frame_published_ns: now - 300_000,
            frame_received_ns: now - 200_000,
            estimate_published_ns: now,
            estimate_received_ns: 0,
            diagnosis_published_ns: 0,
        },
        motor: shared::MotorState {
            r_ohm: r,
            ke_v_per_rpm: 0.0296,
            since_change: u64::MAX,
            delta_r_ohm: r - 2.1819,
            delta_r_sd: 0.004,
            delta_i_a: 0.0005,
            delta_i_sd: 0.01,
            ..Default::default()
        },
        r_norm_ohm: r,
        updated: 1,
        ..Estimate::default()
    }
}

#[test]
fn diagnoses_every_estimate_logs_it_and_stops_on_sigterm() {
    let instance = unique_instance();
    let dir = tempfile::tempdir().unwrap();
    let log = dir.path().join("diagnosis.csv");
    let node = shared::ipc::node("cls-test").unwrap();
    let diagnoses = Inlet::<Diagnosis>::open(&node, &instance, topic::DIAGNOSIS).unwrap();
    let estimates =
        Outlet::<Estimate>::open(&node, &instance, topic::ESTIMATES, Delivery::Lossless).unwrap();
    let mut child = ChildGuard::spawn(
        bin()
            .args(["--instance", &instance, "--screen", "off", "--lossless", "--hold", "5"])
            .args(["--model", "paper"])
            .arg("--log")
            .arg(&log)
            .stdout(Stdio::piped())
            .stderr(Stdio::piped()),
    );

    // 20 estimates at each of Table 4's means, then 10 far off.
    let mut script: Vec<f64> = Vec::new();
    for &(mean, _) in &classifier::model::PAPER_TABLE4_R {
        script.extend(std::iter::repeat_n(mean, 20));
    }
    script.extend(std::iter::repeat_n(5.0, 10));

    // The first estimate is resent until the classifier has subscribed.
    let deadline = Instant::now() + WATCHDOG;
    while estimates.send(estimate(0, script[0])).unwrap() == 0 {
        assert!(Instant::now() < deadline, "classifier never subscribed");
        std::thread::sleep(Duration::from_millis(20));
    }
    for (k, &r) in script.iter().enumerate().skip(1) {
        assert_eq!(estimates.send(estimate(k as u64, r)).unwrap(), 1);
    }

    let mut got: Vec<Diagnosis> = Vec::new();
    while got.len() < script.len() && Instant::now() < deadline {
        diagnoses.wait(Duration::from_millis(500)).unwrap();
        while let Some(s) = diagnoses.receive().unwrap() {
            got.push(*s);
        }
    }
    assert_eq!(got.len(), script.len(), "one diagnosis per estimate");
    for (k, d) in got.iter().enumerate() {
        assert_eq!(d.seq, k as u64);
        assert_eq!(d.n_classes, 5);
        let sum: f64 = d.posteriors[..5].iter().sum();
        assert!((sum - 1.0).abs() < 1e-9, "seq {k}: posteriors sum {sum}");
        assert!(d.stamps.diagnosis_published_ns >= d.stamps.estimate_published_ns);
        assert_ne!(d.stamps.sample_ns, 0);
        let class = k / 20;
        let want_instant = if class < 5 { class as i32 } else { CLASS_UNKNOWN };
        assert_eq!(d.instant_class, want_instant, "seq {k}");
        // hold 5: the previous class is reported for 4 more estimates
        let want_reported = match (class, k % 20) {
            (0, 0..=3) => CLASS_NONE,
            (c, 0..=3) => c as i32 - 1,
            (5, _) => CLASS_UNKNOWN,
            (c, _) => c as i32,
        };
        assert_eq!(d.reported_class, want_reported, "seq {k}");
        // the size of the departure whatever the class, and why none
        assert_eq!(d.motor.delta_r_ohm, script[k] - 2.1819, "seq {k}");
        let want_why = if class < 5 { shared::why::NONE } else { shared::why::FAR };
        assert_eq!(d.why, want_why, "seq {k}");
    }

    let out = child.signal_and_wait(libc::SIGTERM, WATCHDOG);
    let stderr = String::from_utf8_lossy(&out.stderr);
    assert_eq!(out.status.code(), Some(0), "stderr: {stderr}");
    assert!(stderr.contains("stopped (SIGTERM)"), "{stderr}");

    let rows = csv_rows(&log);
    assert_eq!(rows.len(), script.len() + 1, "header plus one row per diagnosis");
    let header = &rows[0];
    assert_eq!(
        header[..11].join(","),
        "seq,motor_time_s,r_ohm,ke_v_per_rpm,class,p0,p1,p2,p3,p4,latency_us"
    );
    let col = |name: &str| header.iter().position(|h| h == name).unwrap();
    for (k, row) in rows[1..].iter().enumerate() {
        assert_eq!(row.len(), header.len(), "row {k}");
        assert_eq!(row[col("seq")], k.to_string());
        let want = match got[k].reported_class {
            CLASS_NONE => "none".to_owned(),
            CLASS_UNKNOWN => "unknown".to_owned(),
            c => c.to_string(),
        };
        assert_eq!(row[col("class")], want, "row {k}");
        let r: f64 = row[col("r_ohm")].parse().unwrap();
        assert!((r - script[k]).abs() < 1e-6);
        let latency: f64 = row[col("latency_us")].parse().unwrap();
        assert!(latency >= 6000.0, "row {k}: latency {latency}");
        let t: f64 = row[col("motor_time_s")].parse().unwrap();
        assert!(t >= 0.0);
        for p in 0..5 {
            let _: f64 = row[col(&format!("p{p}"))].parse().unwrap();
        }
        let dr: f64 = row[col("delta_r_ohm")].parse().unwrap();
        assert!((dr - (script[k] - 2.1819)).abs() < 1e-6, "row {k}: {dr}");
        assert_eq!(
            [&row[col("delta_r_sd")], &row[col("delta_i_a")], &row[col("delta_i_sd")]],
            ["0.004000", "0.000500", "0.010000"],
            "row {k}"
        );
        let want_why = if k / 20 < 5 { "" } else { "far from every class" };
        assert_eq!(row[col("why")], want_why, "row {k}");
    }
    assert_eq!(
        header[header.len() - 6..].join(","),
        "delta_r_ohm,delta_r_sd,delta_i_a,delta_i_sd,why,time"
    );
}

#[test]
fn singular_model_is_one_stderr_line_naming_the_class() {
    let dir = tempfile::tempdir().unwrap();
    let model = dir.path().join("bad.toml");
    std::fs::write(
        &model,
        "[[class]]\nname = \"ok\"\nmean = [2.0]\ncovariance = [[1e-3]]\n[[class]]\nname = \"flat\"\nmean = [2.5]\ncovariance = [[0.0]]\n",
    )
    .unwrap();
    let out = bin()
        .args(["--instance", &unique_instance(), "--screen", "off", "--model"])
        .arg(&model)
        .stdin(Stdio::null())
        .output()
        .unwrap();
    assert_ne!(out.status.code(), Some(0));
    let stderr = String::from_utf8_lossy(&out.stderr);
    let lines: Vec<&str> = stderr.lines().collect();
    assert_eq!(lines.len(), 1, "{stderr}");
    assert!(lines[0].starts_with("classifier: model "), "{stderr}");
    assert!(lines[0].contains("class 1 (\"flat\")"), "{stderr}");
    assert!(lines[0].contains("not positive definite"), "{stderr}");
}

#[test]
fn plain_lines_on_stdout_and_torn_log_repaired() {
    use std::io::BufRead;
    let instance = unique_instance();
    let dir = tempfile::tempdir().unwrap();
    let log = dir.path().join("diagnosis.csv");
    let header = classifier::diagnosis_log::header(5);
    let old_row = "7,0.000,2.181900,0.02960000,0,1.000000,0.000000,0.000000,0.000000,0.000000,6000.0,0,0,0.0000,1,ok,2.06000,0.61000,33.40000,2.181900,0.002000,,,,0,0.010,0.102000,0.003000,0.000500,0.010000,,";
    std::fs::write(&log, format!("{header}\n{old_row}\n8,0.020,2.18")).unwrap();
    let node = shared::ipc::node("cls-test").unwrap();
    let estimates =
        Outlet::<Estimate>::open(&node, &instance, topic::ESTIMATES, Delivery::Lossless).unwrap();
    let mut child = ChildGuard::spawn(
        bin()
            .args(["--model", "paper"])
            .args(["--instance", &instance, "--screen", "plain", "--hold", "1", "--log"])
            .arg(&log)
            .stdout(Stdio::piped())
            .stderr(Stdio::piped()),
    );
    let stdout = child.0.as_mut().unwrap().stdout.take().unwrap();
    let (tx, rx) = std::sync::mpsc::channel();
    std::thread::spawn(move || {
        for line in std::io::BufReader::new(stdout).lines().map_while(Result::ok) {
            let _ = tx.send(line);
        }
    });
    let deadline = Instant::now() + WATCHDOG;
    while estimates.send(estimate(0, 2.1819)).unwrap() == 0 {
        assert!(Instant::now() < deadline, "classifier never subscribed");
        std::thread::sleep(Duration::from_millis(20));
    }
    estimates.send(estimate(1, 2.1819)).unwrap();
    estimates.send(estimate(2, 2.1819)).unwrap();
    let mut seen = None;
    while seen.is_none() && Instant::now() < deadline {
        if let Ok(line) = rx.recv_timeout(Duration::from_millis(200))
            && line.contains("class 0 fault free")
        {
            seen = Some(line);
        }
    }
    let line = seen.expect("a plain status line with the reported class");
    assert!(line.contains(&format!("classifier {instance}:")), "{line}");
    assert!(line.contains("p 1.000 0.000"), "{line}");

    // all three diagnosed (the line may come before the last), then stop
    while csv_rows(&log).len() < 5 && Instant::now() < deadline {
        std::thread::sleep(Duration::from_millis(20));
    }
    let out = child.signal_and_wait(libc::SIGINT, WATCHDOG);
    let stderr = String::from_utf8_lossy(&out.stderr);
    assert_eq!(out.status.code(), Some(0), "{stderr}");
    assert!(stderr.contains("torn last line"), "{stderr}");
    let rows = csv_rows(&log);
    assert_eq!(rows.len(), 5, "header, the old row, three new");
    assert_eq!(rows[1].join(","), old_row);
    assert!(rows.iter().all(|r| r.len() == rows[0].len()));
    assert_eq!(rows[4][0], "2");
}

#[test]
fn lossless_burst_loses_nothing_under_back_pressure_both_ways() {
    const N: u64 = 3_000;
    let instance = unique_instance();
    // the receiving side has its own thread and node: iceoryx2 ports stay on their thread
    let (ready_tx, ready_rx) = std::sync::mpsc::channel();
    let inst = instance.clone();
    let receiver = std::thread::spawn(move || {
        let node = shared::ipc::node("cls-test-rx").unwrap();
        let diagnoses = Inlet::<Diagnosis>::open(&node, &inst, topic::DIAGNOSIS).unwrap();
        ready_tx.send(()).unwrap();
        let deadline = Instant::now() + WATCHDOG;
        let mut seqs = Vec::new();
        while (seqs.len() as u64) < N && Instant::now() < deadline {
            diagnoses.wait(Duration::from_millis(200)).unwrap();
            while let Some(s) = diagnoses.receive().unwrap() {
                if seqs.is_empty() {
                    let _ = ready_tx.send(());
                }
                seqs.push(s.seq);
            }
        }
        seqs
    });
    ready_rx.recv().unwrap();
    let node = shared::ipc::node("cls-test").unwrap();
    let estimates =
        Outlet::<Estimate>::open(&node, &instance, topic::ESTIMATES, Delivery::Lossless).unwrap();
    let mut child = ChildGuard::spawn(
        bin()
            .args(["--instance", &instance, "--screen", "off", "--lossless"])
            .stdout(Stdio::null())
            .stderr(Stdio::piped()),
    );
    let deadline = Instant::now() + WATCHDOG;
    while estimates.send(estimate(0, 2.1819)).unwrap() == 0 {
        assert!(Instant::now() < deadline, "classifier never subscribed");
        std::thread::sleep(Duration::from_millis(20));
    }
    // iceoryx2 0.10 discards even a lossless sample when the receiver has
    // not yet connected its end and the buffer is full: burst only once the
    // first diagnosis has come back, i.e. both connections are up.
    ready_rx.recv_timeout(WATCHDOG).expect("first diagnosis");
    for k in 1..N {
        assert_eq!(estimates.send(estimate(k, 2.1819)).unwrap(), 1);
    }
    let seqs = receiver.join().unwrap();
    let out = child.signal_and_wait(libc::SIGTERM, WATCHDOG);
    let stderr = String::from_utf8_lossy(&out.stderr);
    let missing: Vec<u64> = (0..N).filter(|k| !seqs.contains(k)).collect();
    assert!(missing.is_empty(), "diagnoses missing: {missing:?}; classifier said: {stderr}");
    assert_eq!(seqs, (0..N).collect::<Vec<_>>());
    assert_eq!(out.status.code(), Some(0), "{stderr}");
}
