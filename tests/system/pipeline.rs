//! Fault injection end to end: `fdi demo --fast`, every process its own OS
//! process over a pseudo-terminal and iceoryx2, and the diagnosis timeline
//! checked against the injected faults (issue 6's criteria).

use std::time::Duration;

use fdi_tests::{Row, TempDir, demo, demo_fast, watchdog};
use hdrhistogram::serialization::Deserializer;
use hdrhistogram::serialization::interval_log::{IntervalLogIterator, LogEntry};

/// Injection instants of `paper-1` and the class before / after.
const PAPER_1: [(f64, i32, i32); 2] = [(300.0, 0, 1), (600.0, 1, 2)];

fn share(rows: &[&Row], class: i32) -> f64 {
    rows.iter().filter(|r| r.reported == class).count() as f64 / rows.len().max(1) as f64
}

fn check_paper_1(rows: &[Row], summary: &str) {
    assert_eq!(rows.len(), 45_000, "one diagnosis per frame\n{summary}");
    check_paper_1_outcome(rows, summary);
}

#[test]
fn paper_1_finds_both_resistance_faults() {
    let _w = watchdog("paper_1_finds_both_resistance_faults", Duration::from_secs(300));
    let d = demo("pipe-p1", "paper-1", 1);
    eprintln!("{}", d.summary);
    assert!(d.rows.iter().all(|r| r.truth >= 0), "every diagnosis joins a frame the board sent");
    check_paper_1(&d.rows, &d.summary);
    // The .hlog reads back as an HdrHistogram interval log: the end-to-end
    // intervals hold one value per diagnosis.
    let mut de = Deserializer::new();
    let mut e2e = 0;
    let mut tags = std::collections::BTreeSet::new();
    for entry in IntervalLogIterator::new(&d.hlog) {
        if let LogEntry::Interval(h) = entry.expect("valid interval log") {
            let tag = h.tag().expect("tagged").as_str().to_owned();
            let bytes = base64_decode(h.encoded_histogram());
            let hist: hdrhistogram::Histogram<u64> =
                de.deserialize(&mut &bytes[..]).expect("histogram");
            if tag == "end-to-end" {
                e2e += hist.len();
            }
            tags.insert(tag);
        }
    }
    assert_eq!(e2e, 45_000, "end-to-end histogram counts every diagnosis");
    // The three plots are PNG files (where the machine has a font for them).
    if std::path::Path::new("/usr/share/fonts/truetype/dejavu/DejaVuSans.ttf").exists() {
        assert_eq!(d.plots.len(), 3, "{}", d.summary);
        for (name, magic) in &d.plots {
            assert_eq!(&magic[..], b"\x89PNG\r\n\x1a\n", "{name} is not a PNG");
        }
    }
    assert!(
        tags.contains("wire") && tags.contains("estimator") && tags.contains("hop-frames"),
        "{tags:?}"
    );
}

/// Standard base64 (the interval log's encoding of each histogram).
fn base64_decode(s: &str) -> Vec<u8> {
    let val = |c: u8| match c {
        b'A'..=b'Z' => c - b'A',
        b'a'..=b'z' => c - b'a' + 26,
        b'0'..=b'9' => c - b'0' + 52,
        b'+' => 62,
        b'/' => 63,
        _ => panic!("not base64: {c}"),
    };
    let bytes: Vec<u8> = s.bytes().filter(|&c| c != b'=').collect();
    let mut out = Vec::with_capacity(bytes.len() * 3 / 4);
    for chunk in bytes.chunks(4) {
        let v: Vec<u32> = chunk.iter().map(|&c| u32::from(val(c))).collect();
        let n = v.iter().enumerate().fold(0u32, |acc, (i, &x)| acc | (x << (18 - 6 * i)));
        for i in 0..chunk.len() - 1 {
            out.push((n >> (16 - 8 * i)) as u8);
        }
    }
    out
}

#[test]
fn paper_2_and_3_find_the_load_faults() {
    let _w = watchdog("paper_2_and_3_find_the_load_faults", Duration::from_secs(300));
    for (scenario, class) in [("paper-2", 3), ("paper-3", 4)] {
        let (rows, summary) = demo_fast("pipe-load", scenario, 2);
        assert_eq!(rows.len(), 45_000, "{summary}");
        let steady: Vec<&Row> = rows.iter().filter(|r| r.t >= 60.0).collect();
        let s = share(&steady, class);
        assert!(s >= 0.99, "{scenario}: class {class} on {:.2} % after 60 s\n{summary}", 100.0 * s);
    }
}

/// paper-1 with bit errors, dropped and inserted bytes, silence and a
/// disconnect: the same diagnosis, and nothing invalid reaches the estimator.
#[test]
fn paper_1_with_link_faults_gives_the_same_diagnosis() {
    let _w =
        watchdog("paper_1_with_link_faults_gives_the_same_diagnosis", Duration::from_secs(300));
    let dir = TempDir::new("pipe-link-scn");
    let scenario = dir.join("paper-1-link.toml");
    std::fs::write(
        &scenario,
        r#"duration_s = 900
[[fault]]
at_s = 0
class = 0
[[fault]]
at_s = 300
class = 1
[[fault]]
at_s = 600
class = 2
[[link]]
kind = "bit_errors"
from_s = 100
to_s = 160
ber = 1e-3
[[link]]
kind = "drop"
at_s = 200
bytes = 3
[[link]]
kind = "insert"
at_s = 250
bytes = 7
[[link]]
kind = "silence"
from_s = 400
to_s = 402
[[link]]
kind = "disconnect"
from_s = 700
to_s = 702
[[link]]
kind = "bit_errors"
from_s = 800
to_s = 830
ber = 1e-3
"#,
    )
    .unwrap();
    let (rows, summary) = demo_fast("pipe-link", scenario.to_str().unwrap(), 1);
    eprintln!("{summary}");
    // Frames lost to the faults are missing, the rest are diagnosed.
    assert!(rows.len() > 44_000 && rows.len() < 45_000, "{} diagnoses\n{summary}", rows.len());
    // A frame that passed every check yet was not sent can only be a
    // corruption the 8-bit checksum cannot see (two cancelling bit flips).
    let unmatched: Vec<&Row> = rows.iter().filter(|r| r.truth < 0).collect();
    assert!(
        unmatched.len() <= 3,
        "frames that were never sent reached the estimator: {unmatched:?}"
    );
    // The summary's timeline against the faults holds joined frames only:
    // no segment of an unknown true class (their motor time is not known).
    assert!(
        !summary.lines().any(|l| l.trim_start().starts_with("unknown |")),
        "a segment without a truth in the summary:\n{summary}"
    );
    // The diagnosis is that of paper-1 (motor time of unmatched rows is not known).
    let joined: Vec<Row> = rows.iter().copied().filter(|r| r.truth >= 0).collect();
    check_paper_1_outcome(&joined, &summary);
}

/// Issue 6's criteria for paper-1: class 0 from the end of start-up (under
/// 60 s) until the first injection; each injected class first reported
/// within 250 s, then on at least 99 % of the frames until the next; no other
/// class than the one before and the one injected ("changing" and
/// "unknown" may come between them).
fn check_paper_1_outcome(rows: &[Row], summary: &str) {
    let start: Vec<&Row> = rows.iter().filter(|r| r.t >= 60.0 && r.t < 300.0).collect();
    assert!(
        start.iter().all(|r| r.reported == 0),
        "class 0 not held from 60 s to 300 s\n{summary}"
    );
    for (k, &(at, before, injected)) in PAPER_1.iter().enumerate() {
        let end = PAPER_1.get(k + 1).map_or(900.0, |n| n.0);
        let first = rows.iter().find(|r| r.t >= at && r.reported == injected).map(|r| r.t - at);
        assert!(
            first.is_some_and(|d| d <= 250.0),
            "class {injected} first reported after {first:?} s\n{summary}"
        );
        let steady: Vec<&Row> = rows.iter().filter(|r| r.t >= at + 250.0 && r.t < end).collect();
        assert!(share(&steady, injected) >= 0.99, "class {injected} not steady\n{summary}");
        // "changing" (none) and "unknown" are allowed on the way (issue 11)
        let allowed = [before, injected, shared::CLASS_NONE, shared::CLASS_UNKNOWN];
        assert!(
            rows.iter().filter(|r| r.t >= at && r.t < end).all(|r| allowed.contains(&r.reported)),
            "other classes reported after {at} s\n{summary}"
        );
    }
}
