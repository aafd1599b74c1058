//! The plant link against a real broker: Mosquitto from the distribution
//! (installed by `tools/need.sh`) on a loopback port, a real subscriber
//! (`mosquitto_sub`, a persistent QoS-1 session), and the whole system
//! under `fdi demo`. The state and events carry what the diagnosis log
//! says; a broker stopped mid-run loses no event; a bad CA file, a wrong
//! password and an unknown host each stop plant-link with one line.

use std::net::TcpListener;
use std::path::{Path, PathBuf};
use std::process::{Command, Stdio};
use std::time::Duration;

use fdi_tests::{Proc, TempDir, bin, instance, need, until, watchdog};

fn need_mosquitto() {
    need(&["mosquitto:mosquitto", "mosquitto-clients:mosquitto_sub"]);
}

/// A free loopback port (the kernel's choice; bound and let go).
fn free_port() -> u16 {
    TcpListener::bind("127.0.0.1:0").unwrap().local_addr().unwrap().port()
}

/// A Mosquitto broker on 127.0.0.1:`port`, its sessions persisted in
/// `dir` so that a stop and a start keep the subscriber's session (and the
/// retained state), as a plant's broker does.
struct Broker {
    conf: PathBuf,
    port: u16,
    proc: Option<Proc>,
}

impl Broker {
    fn start(dir: &Path, port: u16, extra: &str) -> Self {
        let conf = dir.join("mosquitto.conf");
        std::fs::write(
            &conf,
            format!(
                "listener {port} 127.0.0.1\npersistence true\npersistence_location {}/\nuser root\nlog_dest file {}/mosquitto.log\n{extra}",
                dir.display(),
                dir.display()
            ),
        )
        .unwrap();
        let mut b = Self { conf, port, proc: None };
        b.up();
        b
    }

    fn up(&mut self) {
        // Its stderr (a warning about running as root, start-up errors)
        // to a file beside its log.
        let stderr = std::fs::File::create(self.conf.with_extension("stderr")).unwrap();
        let mut cmd = Command::new("mosquitto");
        cmd.arg("-c").arg(&self.conf).stdin(Stdio::null()).stdout(Stdio::null()).stderr(stderr);
        self.proc = Some(Proc::spawn_as_is("mosquitto", cmd));
        let port = self.port;
        until("the broker listening", Duration::from_secs(20), Duration::from_millis(50), || {
            std::net::TcpStream::connect(("127.0.0.1", port)).ok()
        });
    }

    /// SIGTERM: it saves its sessions and exits.
    fn down(&mut self) {
        if let Some(p) = self.proc.take() {
            let out = p.signal_and_wait(libc::SIGTERM, Duration::from_secs(10));
            assert!(out.status.success(), "mosquitto stopped with {}", out.status);
        }
    }
}

/// `mosquitto_sub` on `fdi/<inst>/#`, QoS 1, a persistent session (`-c`
/// with a fixed id), one `topic payload` line per message into `file`. It
/// reconnects by itself when the broker comes back.
fn subscriber(port: u16, inst: &str, file: &Path) -> Proc {
    let out = std::fs::File::create(file).unwrap();
    let mut cmd = Command::new("mosquitto_sub");
    cmd.args(["-h", "127.0.0.1", "-p", &port.to_string(), "-q", "1", "-c", "-v"])
        .args(["-i", &format!("test-{inst}"), "-t", &format!("fdi/{inst}/#")])
        .stdout(out)
        .stderr(Stdio::null());
    let p = Proc::spawn_as_is("mosquitto_sub", cmd);
    // Subscribed once a probe comes back through it.
    let probe = format!("fdi/{inst}/probe");
    until("the subscriber subscribed", Duration::from_secs(20), Duration::from_millis(200), || {
        let _ = Command::new("mosquitto_pub")
            .args(["-h", "127.0.0.1", "-p", &port.to_string(), "-q", "1", "-t", &probe, "-m", "x"])
            .status();
        std::fs::read_to_string(file).unwrap_or_default().contains(&probe).then_some(())
    });
    p
}

/// The messages of `file` on `fdi/<inst>/<topic>`, as JSON (text payloads as strings).
fn messages(file: &Path, inst: &str, topic: &str) -> Vec<serde_json::Value> {
    let prefix = format!("fdi/{inst}/{topic} ");
    std::fs::read_to_string(file)
        .unwrap_or_default()
        .lines()
        .filter_map(|l| l.strip_prefix(&prefix))
        .map(|p| serde_json::from_str(p).unwrap_or_else(|_| serde_json::Value::String(p.into())))
        .collect()
}

/// What the diagnosis log reports, change by change: (class if `ok`, state).
fn changes_in_log(log: &Path) -> Vec<(Option<i64>, String)> {
    let mut rdr = csv::ReaderBuilder::new().comment(Some(b'#')).from_path(log).unwrap();
    let header = rdr.headers().unwrap().clone();
    let col = |n: &str| header.iter().position(|h| h == n).unwrap();
    let (class, state) = (col("class"), col("state"));
    let mut out: Vec<(Option<i64>, String)> = Vec::new();
    for r in rdr.records() {
        let r = r.unwrap();
        let state = r[state].to_owned();
        let class = if state == "ok" { r[class].parse().ok() } else { None };
        if out.last() != Some(&(class, state.clone())) {
            out.push((class, state));
        }
    }
    out
}

fn reported(v: &serde_json::Value) -> (Option<i64>, String) {
    (v["class"].as_i64(), v["state"].as_str().unwrap_or_default().to_owned())
}

/// Events by `seq`, each once, in order; fails on a gap, a reordering or a
/// duplicate that differs from its first copy (QoS 1 may deliver twice,
/// the same message).
fn events_in_order(events: &[serde_json::Value]) -> (Vec<serde_json::Value>, usize) {
    let mut seen: std::collections::BTreeMap<u64, serde_json::Value> = Default::default();
    let mut dups = 0;
    let mut last = 0;
    for e in events {
        let seq = e["seq"].as_u64().expect("an event has a seq");
        if let Some(first) = seen.get(&seq) {
            assert_eq!(first, e, "event {seq} came twice with different content");
            dups += 1;
            continue;
        }
        assert!(seq > last, "event {seq} came after event {last}");
        last = seq;
        seen.insert(seq, e.clone());
    }
    let seqs: Vec<u64> = seen.keys().copied().collect();
    let first = seqs[0];
    assert_eq!(seqs, (first..first + seqs.len() as u64).collect::<Vec<_>>(), "no event missing");
    (seen.into_values().collect(), dups)
}

fn config(dir: &Path, port: u16, extra: &str) -> PathBuf {
    let p = dir.join("fdi.toml");
    std::fs::write(
        &p,
        format!("[mqtt]\nhost = \"127.0.0.1\"\nport = {port}\nplain = true\n{extra}"),
    )
    .unwrap();
    p
}

fn scenario(dir: &Path, text: &str) -> PathBuf {
    let p = dir.join("scenario.toml");
    std::fs::write(&p, text).unwrap();
    p
}

fn demo(inst: &str, out: &Path, scenario: &Path, config: &Path, fast: bool) -> Proc {
    let mut cmd = Command::new(bin("fdi"));
    cmd.env_remove("CARGO").env("RUST_LOG", "warn");
    cmd.args(["demo", "--screen", "off", "--no-plots", "--instance", inst])
        .arg("--scenario")
        .arg(scenario)
        .arg("--config")
        .arg(config)
        .arg("--out")
        .arg(out);
    if fast {
        cmd.arg("--fast");
    }
    Proc::spawn(&format!("fdi demo {inst}"), cmd)
}

/// The payload of every event matches the diagnosis log's changes, and the
/// retained state is the last diagnosis.
fn check_against_log(events: &[serde_json::Value], log: &Path, state: &serde_json::Value) {
    let want = changes_in_log(log);
    let got: Vec<(Option<i64>, String)> = events.iter().map(|e| reported(&e["after"])).collect();
    assert_eq!(got, want, "events against the diagnosis log's changes");
    for w in events.windows(2) {
        assert_eq!(w[1]["before"], w[0]["after"], "each event's before is the last one's after");
    }
    for e in events {
        let t = e["time"].as_str().expect("time");
        assert!(t.ends_with('Z') && t.len() >= 20 && &t[10..11] == "T", "RFC 3339 UTC: {t}");
        let after = &e["after"];
        assert_eq!(after["class"].is_null(), after["class_name"].is_null(), "{after}");
    }
    let (class, st) = want.last().unwrap();
    assert_eq!(&reported(state), &(*class, st.clone()), "retained state: {state}");
    assert!(state["class_name"].is_string() || class.is_none(), "{state}");
    let posteriors = state["posteriors"].as_array().expect("posteriors");
    assert!(!posteriors.is_empty(), "{state}");
    let sum: f64 = posteriors.iter().filter_map(|p| p.as_f64()).sum();
    assert!((sum - 1.0).abs() < 1e-6, "posteriors add up to 1: {state}");
    assert!(state["r_ohm"].as_f64().is_some_and(|r| r > 0.5 && r < 10.0), "{state}");
    assert!(state["ke_v_per_rpm"].as_f64().is_some(), "{state}");
    assert!(state["motor_time_s"].as_f64().is_some(), "{state}");
    assert!(state["link"].is_object(), "{state}");
    assert!(state["time"].as_str().is_some_and(|t| t.ends_with('Z')), "{state}");
}

#[test]
fn state_and_events_of_a_fast_demo_reach_the_plant() {
    need_mosquitto();
    let _w = watchdog("plant link fast demo", Duration::from_secs(300));
    let dir = TempDir::new("mqtt-fast");
    let port = free_port();
    let mut broker = Broker::start(dir.path(), port, "allow_anonymous true\n");
    let inst = instance("mqf");
    let file = dir.join("sub.txt");
    let sub = subscriber(port, &inst, &file);
    let s = scenario(
        dir.path(),
        "duration_s = 90\n[[fault]]\nat_s = 0.0\nclass = 0\n[[fault]]\nat_s = 30.0\nclass = 2\n[[fault]]\nat_s = 60.0\nclass = 4\n",
    );
    let cfg = config(dir.path(), port, "state_interval_ms = 200\n");
    let out = dir.join("run");
    let mut d = demo(&inst, &out, &s, &cfg, true);
    let st = d.wait();
    assert!(st.success(), "fdi demo failed: {st}");
    // The run is over; what plant-link sent is in the subscriber's file.
    until("offline after the run", Duration::from_secs(20), Duration::from_millis(200), || {
        messages(&file, &inst, "status").last().filter(|m| *m == "offline").map(drop)
    });
    let statuses = messages(&file, &inst, "status");
    assert_eq!(statuses.first().and_then(|s| s.as_str()), Some("online"), "{statuses:?}");
    let (events, _) = events_in_order(&messages(&file, &inst, "events"));
    let states = messages(&file, &inst, "state");
    assert!(states.len() >= 2, "state published as it changes: {}", states.len());
    check_against_log(&events, &out.join("diagnosis.csv"), states.last().unwrap());
    let classes: Vec<Option<i64>> = events.iter().map(|e| reported(&e["after"]).0).collect();
    for c in [0, 2, 4] {
        assert!(classes.contains(&Some(c)), "class {c} was reported: {classes:?}");
    }
    // Retained: a subscriber that comes later gets the last state at once.
    let retained = Command::new("mosquitto_sub")
        .args(["-h", "127.0.0.1", "-p", &port.to_string(), "-C", "1", "-W", "10"])
        .args(["-t", &format!("fdi/{inst}/state")])
        .output()
        .unwrap();
    let retained: serde_json::Value = serde_json::from_slice(&retained.stdout).unwrap();
    assert_eq!(&retained, states.last().unwrap());
    drop(sub);
    broker.down();
}

#[test]
fn a_broker_down_mid_run_loses_no_event_and_slows_no_diagnosis() {
    need_mosquitto();
    let _w = watchdog("plant link outage", Duration::from_secs(400));
    let dir = TempDir::new("mqtt-outage");
    let port = free_port();
    let mut broker = Broker::start(dir.path(), port, "allow_anonymous true\n");
    let inst = instance("mqo");
    let file = dir.join("sub.txt");
    let _sub = subscriber(port, &inst, &file);
    // In real time: the faults come while the broker is down.
    let s = scenario(
        dir.path(),
        "duration_s = 40\n[[fault]]\nat_s = 0.0\nclass = 0\n[[fault]]\nat_s = 12.0\nclass = 2\n[[fault]]\nat_s = 22.0\nclass = 4\n[[fault]]\nat_s = 33.0\nclass = 1\n",
    );
    let cfg = config(dir.path(), port, "");
    let out = dir.join("run");
    let mut d = demo(&inst, &out, &s, &cfg, false);
    let log = out.join("diagnosis.csv");
    // The first class reported: the plant has seen it.
    until("the first event", Duration::from_secs(60), Duration::from_millis(100), || {
        messages(&file, &inst, "events").iter().any(|e| e["after"]["state"] == "ok").then_some(())
    });
    broker.down();
    let down_ns = shared::monotonic_ns();
    let before = messages(&file, &inst, "events").len();
    let changes_at_stop = changes_in_log(&log).len();
    // Down until two more changes have been diagnosed.
    until(
        "two changes while the broker is down",
        Duration::from_secs(60),
        Duration::from_millis(200),
        || (changes_in_log(&log).len() >= changes_at_stop + 2).then_some(()),
    );
    assert_eq!(messages(&file, &inst, "events").len(), before, "nothing arrives while it is down");
    let up_ns = shared::monotonic_ns();
    broker.up();
    let st = d.wait();
    assert!(st.success(), "fdi demo failed: {st}");
    until("offline after the run", Duration::from_secs(30), Duration::from_millis(200), || {
        messages(&file, &inst, "status").last().filter(|m| *m == "offline").map(drop)
    });
    let all = messages(&file, &inst, "events");
    let (events, dups) = events_in_order(&all);
    eprintln!("{} events, {dups} delivered twice (QoS 1)", events.len());
    let states = messages(&file, &inst, "state");
    check_against_log(&events, &log, states.last().unwrap());
    assert!(events.len() > before, "the events of the outage came afterwards");
    // The diagnosis never waited for the network: every frame diagnosed, none late.
    let seqs = column(&log, "seq");
    let frames: std::collections::BTreeSet<u64> =
        seqs.iter().filter_map(|s| s.parse().ok()).collect();
    let (lo, hi) = (*frames.first().unwrap(), *frames.last().unwrap());
    assert_eq!(frames.len() as u64, hi - lo + 1, "no frame left undiagnosed");
    // The latency of the frames sampled while the broker was down, beside
    // the others: printed for the record, not asserted (a test asserts no
    // duration). That it cannot differ is by construction: plant-link is
    // one more subscriber, the classifier's publisher never waits for it.
    let sampled = column(&log, "sample_ns");
    let latency = column(&log, "latency_us");
    let (mut down, mut up) = (Vec::new(), Vec::new());
    for (t, l) in sampled.iter().zip(&latency) {
        let (Ok(t), Ok(l)) = (t.parse::<u64>(), l.parse::<f64>()) else { continue };
        if (down_ns..up_ns).contains(&t) { down.push(l) } else { up.push(l) }
    }
    assert!(!down.is_empty(), "frames were diagnosed while the broker was down");
    let q = |v: &mut Vec<f64>, p: f64| {
        v.sort_by(f64::total_cmp);
        v[((v.len() - 1) as f64 * p) as usize]
    };
    eprintln!(
        "latency µs while the broker was down: n {} p50 {:.0} p99 {:.0} max {:.0}; otherwise: n {} p50 {:.0} p99 {:.0} max {:.0}",
        down.len(),
        q(&mut down, 0.5),
        q(&mut down, 0.99),
        q(&mut down, 1.0),
        up.len(),
        q(&mut up, 0.5),
        q(&mut up, 0.99),
        q(&mut up, 1.0)
    );
    broker.down();
}

/// The column `name` of a diagnosis log's rows.
fn column(path: &Path, name: &str) -> Vec<String> {
    let mut rdr = csv::ReaderBuilder::new().comment(Some(b'#')).from_path(path).unwrap();
    let i = rdr.headers().unwrap().iter().position(|h| h == name).unwrap();
    rdr.records().map(|r| r.unwrap()[i].to_owned()).collect()
}

/// plant-link alone, to its end: (success, stderr).
fn plant_link_alone(dir: &Path, inst: &str, config: &Path) -> (bool, String) {
    let out = Command::new(bin("plant-link"))
        .args(["--instance", inst])
        .arg("--config")
        .arg(config)
        .arg("--state-dir")
        .arg(dir.join(format!("state-{inst}")))
        .env("RUST_LOG", "warn")
        .env("FDI_CONFIG_DIR", dir.join("no-etc"))
        .stdin(Stdio::null())
        .output()
        .unwrap();
    (out.status.success(), String::from_utf8_lossy(&out.stderr).into_owned())
}

#[test]
fn a_bad_ca_a_wrong_password_and_an_unknown_host_each_say_one_line() {
    need_mosquitto();
    let _w = watchdog("plant link misconfigured", Duration::from_secs(180));
    let dir = TempDir::new("mqtt-bad");
    let port = free_port();
    let passwd = dir.join("passwd");
    std::fs::write(&passwd, "").unwrap();
    let st = Command::new("mosquitto_passwd")
        .arg("-b")
        .arg(&passwd)
        .args(["plant", "right-password"])
        .status()
        .unwrap();
    assert!(st.success());
    let mut broker = Broker::start(
        dir.path(),
        port,
        &format!("allow_anonymous false\npassword_file {}\n", passwd.display()),
    );
    let secret = |name: &str, text: &str| {
        let p = dir.join(name);
        std::fs::write(&p, text).unwrap();
        std::fs::set_permissions(&p, std::os::unix::fs::PermissionsExt::from_mode(0o600)).unwrap();
        p
    };
    let wrong = secret("wrong.pass", "wrong-password\n");
    let bad_ca = dir.join("bad-ca.pem");
    std::fs::write(&bad_ca, "not a certificate\n").unwrap();
    let cases = [
        (
            "wrong password",
            format!(
                "[mqtt]\nhost = \"127.0.0.1\"\nport = {port}\nplain = true\nusername = \"plant\"\npassword_file = \"{}\"\n",
                wrong.display()
            ),
            &["127.0.0.1", "password"][..],
        ),
        (
            "bad CA file",
            format!(
                "[mqtt]\nhost = \"127.0.0.1\"\nport = {port}\ntls_ca = \"{}\"\n",
                bad_ca.display()
            ),
            &[bad_ca.to_str().unwrap()][..],
        ),
        (
            "unknown host",
            "[mqtt]\nhost = \"no-such-broker.invalid\"\nplain = true\n".to_owned(),
            &["no-such-broker.invalid"][..],
        ),
    ];
    for (k, (what, text, named)) in cases.iter().enumerate() {
        let cfg = dir.join(&format!("case{k}.toml"));
        std::fs::write(&cfg, text).unwrap();
        let inst = instance(&format!("mqb{k}"));
        let (ok, err) = plant_link_alone(dir.path(), &inst, &cfg);
        assert!(!ok, "{what}: plant-link must stop; it said:\n{err}");
        let lines: Vec<&str> = err.lines().filter(|l| !l.trim().is_empty()).collect();
        assert_eq!(lines.len(), 1, "{what}: one line, not:\n{err}");
        for n in *named {
            assert!(lines[0].contains(n), "{what}: the line names {n}: {}", lines[0]);
        }
    }
    broker.down();
}

/// The test certificates of plant-link's unit tests (a CA, a server
/// certificate for 127.0.0.1, a client certificate; valid until 2126),
/// copied with owner-only modes: plant-link refuses a key every user can read.
fn certs(dir: &Path) -> PathBuf {
    let src = fdi_tests::repo_root().join("plant-link/testdata");
    let out = dir.join("certs");
    std::fs::create_dir_all(&out).unwrap();
    for f in ["ca.pem", "server.pem", "server.key", "client.pem", "client.key"] {
        let to = out.join(f);
        std::fs::copy(src.join(f), &to).unwrap();
        std::fs::set_permissions(&to, std::os::unix::fs::PermissionsExt::from_mode(0o600)).unwrap();
    }
    out
}

#[test]
fn tls_with_a_client_certificate_connects_and_a_foreign_ca_is_refused() {
    need_mosquitto();
    let _w = watchdog("plant link tls", Duration::from_secs(180));
    let dir = TempDir::new("mqtt-tls");
    let c = certs(dir.path());
    let (port, tls_port) = (free_port(), free_port());
    // A plain listener for the test's subscriber, a TLS one that wants a
    // client certificate signed by the CA for plant-link.
    let mut broker = Broker::start(
        dir.path(),
        port,
        &format!(
            "allow_anonymous true\nlistener {tls_port} 127.0.0.1\ncafile {0}/ca.pem\ncertfile {0}/server.pem\nkeyfile {0}/server.key\nrequire_certificate true\n",
            c.display()
        ),
    );
    let inst = instance("mqt");
    let file = dir.join("sub.txt");
    let _sub = subscriber(port, &inst, &file);
    let cfg = dir.join("tls.toml");
    std::fs::write(
        &cfg,
        format!(
            "[mqtt]\nhost = \"127.0.0.1\"\nport = {tls_port}\ntls_ca = \"{0}/ca.pem\"\ntls_cert = \"{0}/client.pem\"\ntls_key = \"{0}/client.key\"\n",
            c.display()
        ),
    )
    .unwrap();
    let mut cmd = Command::new(bin("plant-link"));
    cmd.args(["--instance", &inst])
        .arg("--config")
        .arg(&cfg)
        .arg("--state-dir")
        .arg(dir.join("state"))
        .env("RUST_LOG", "warn");
    let link = Proc::spawn("plant-link", cmd);
    until("online over TLS", Duration::from_secs(30), Duration::from_millis(200), || {
        messages(&file, &inst, "status").iter().any(|m| m == "online").then_some(())
    });
    let out = link.signal_and_wait(libc::SIGTERM, Duration::from_secs(10));
    assert!(out.status.success(), "plant-link stopped with {}", out.status);
    until("offline after the stop", Duration::from_secs(20), Duration::from_millis(200), || {
        messages(&file, &inst, "status").last().filter(|m| *m == "offline").map(drop)
    });

    // A CA that did not sign the broker's certificate: one line, naming it.
    let foreign = dir.join("foreign.toml");
    std::fs::write(
        &foreign,
        format!(
            "[mqtt]\nhost = \"127.0.0.1\"\nport = {tls_port}\ntls_ca = \"{0}/client.pem\"\ntls_cert = \"{0}/client.pem\"\ntls_key = \"{0}/client.key\"\n",
            c.display()
        ),
    )
    .unwrap();
    let (ok, err) = plant_link_alone(dir.path(), &instance("mqt2"), &foreign);
    assert!(!ok, "a foreign CA must stop plant-link: {err}");
    let lines: Vec<&str> = err.lines().filter(|l| !l.trim().is_empty()).collect();
    assert_eq!(lines.len(), 1, "one line, not:\n{err}");
    assert!(lines[0].contains("client.pem"), "names the CA file: {}", lines[0]);
    broker.down();
}
