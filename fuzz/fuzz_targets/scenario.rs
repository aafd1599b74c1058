//! Scenario files: `acquisition::sim::Scenario::parse`. A scenario that
//! parses has a positive finite duration, starts at t = 0 with a class
//! 0–4 everywhere, and its link faults run through `Link::impair` (what
//! board-sim does to each frame) without panicking.
#![no_main]

use acquisition::sim::link::MAX_IMPAIRED;
use acquisition::sim::{Link, N_CLASSES, Scenario};
use libfuzzer_sys::fuzz_target;
use shared::RawFrame;

const PERIOD_S: f64 = 0.02;

fuzz_target!(|data: &[u8]| {
    let Ok(text) = std::str::from_utf8(data) else { return };
    let s = match Scenario::parse(text, "fuzz") {
        Ok(s) => s,
        Err(e) => {
            let _ = e.to_string();
            return;
        }
    };
    assert!(s.duration_s.is_finite() && s.duration_s > 0.0, "{}", s.duration_s);
    assert_eq!(s.faults.first().map(|f| f.at_s), Some(0.0));
    assert!(!s.name.is_empty());

    let mut times: Vec<f64> = (0..=8).map(|i| s.duration_s * f64::from(i) / 8.0).collect();
    for f in &s.faults {
        times.push(f.at_s);
    }
    for l in &s.link {
        let (from, to) = l.span(PERIOD_S);
        times.extend([from, to, from - PERIOD_S / 2.0]);
    }
    times.truncate(256);
    for &t in &times {
        assert!((s.class_at(t) as usize) < N_CLASSES, "class {} at t = {t}", s.class_at(t));
    }

    let frame = RawFrame { ph1: 600, ph2: 400, ib: 100, pwm: 128, rpm: 75 }.encode();
    let mut link = Link::new(&s, 1, PERIOD_S);
    times.sort_by(f64::total_cmp);
    for &t in times.iter().filter(|t| t.is_finite()).take(64) {
        let out = link.impair(t, &frame);
        assert!(out.len <= MAX_IMPAIRED);
        assert_eq!(out.as_slice().len(), out.len);
    }
});
