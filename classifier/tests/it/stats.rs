//! The classifier process publishes the instance's summary once a second
//! on `fdi/<instance>/stats` and keeps `latency.hlog` in its state directory.

use std::process::Stdio;
use std::time::{Duration, Instant};

use shared::{Delivery, DiagnosisState, Estimate, Inlet, Outlet, Stamps, Stats, topic};

use crate::{ChildGuard, bin, unique_instance};

const WATCHDOG: Duration = Duration::from_secs(60);

fn estimate(seq: u64, r: f64) -> Estimate {
    let now = shared::monotonic_ns();
    Estimate {
        seq,
        stamps: Stamps {
            sample_ns: now - 6_000_000,
            last_byte_ns: now - 300_000,
            frame_published_ns: now - 250_000,
            frame_received_ns: now - 200_000,
            estimate_published_ns: now,
            ..Stamps::default()
        },
        motor: shared::MotorState {
            r_ohm: r,
            ke_v_per_rpm: 0.0296,
            since_change: u64::MAX,
            ..Default::default()
        },
        r_norm_ohm: r,
        updated: 1,
        ..Estimate::default()
    }
}

#[test]
fn stats_come_once_a_second_with_the_class_and_the_latency() {
    let instance = unique_instance();
    let dir = tempfile::tempdir().unwrap();
    let node = shared::ipc::node("cls-test").unwrap();
    let stats = Inlet::<Stats>::open(&node, &instance, topic::STATS).unwrap();
    let estimates =
        Outlet::<Estimate>::open(&node, &instance, topic::ESTIMATES, Delivery::Lossless).unwrap();
    let mut child = ChildGuard::spawn(
        bin()
            .args(["--instance", &instance, "--screen", "off", "--hold", "3", "--model", "paper"])
            .arg("--state-dir")
            .arg(dir.path())
            .stdout(Stdio::null())
            .stderr(Stdio::piped()),
    );
    let deadline = Instant::now() + WATCHDOG;
    while estimates.send(estimate(0, 2.4658)).unwrap() == 0 {
        assert!(Instant::now() < deadline, "classifier never subscribed");
        std::thread::sleep(Duration::from_millis(20));
    }
    for k in 1..10 {
        assert_eq!(estimates.send(estimate(k, 2.4658)).unwrap(), 1);
    }
    // the first report that has them all (earlier ones may have fewer)
    let mut got: Option<Stats> = None;
    while got.is_none() && Instant::now() < deadline {
        stats.wait(Duration::from_millis(500)).unwrap();
        while let Some(s) = stats.receive().unwrap() {
            if s.diagnoses == 10 {
                got = Some(*s);
            }
        }
    }
    let s = got.expect("a stats report with the 10 diagnoses");
    assert_eq!(s.pid, child.pid() as u32);
    assert_eq!((s.reported_class, s.state()), (2, DiagnosisState::Ok));
    assert_eq!((s.last_seq, s.seq_gaps, s.n_classes), (9, 0, 5));
    assert_eq!(s.e2e_total.count, 10);
    assert!(s.e2e_total.p99_ns >= 6_000_000, "{:?}", s.e2e_total);
    assert!(s.posterior > 0.5);
    let out = child.signal_and_wait(libc::SIGTERM, WATCHDOG);
    assert_eq!(out.status.code(), Some(0), "{}", String::from_utf8_lossy(&out.stderr));
    let hlog = std::fs::read_to_string(dir.path().join("latency.hlog")).unwrap();
    assert!(hlog.contains("Tag=end-to-end,"), "{hlog}");
}
