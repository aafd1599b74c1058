//! acquisition's steady state allocates nothing: per frame (timer mode and
//! a fast run), per report, and per record row once the formatter has grown.

mod common;

use common::*;

#[global_allocator]
static ALLOC: fdi_testkit::alloc_count::Counting = fdi_testkit::alloc_count::Counting;

const T0: u64 = 1_000 * S;

#[test]
fn the_frame_loop_allocates_nothing_in_steady_state() {
    // Real time: warm up past the timer's engagement and a report first.
    let w = World::new(T0);
    let mut acq = machine(&w, paced_frames(T0 + 5 * MS, 0..1000), never(&w), params());
    drive(&mut acq, 100_000, |a| a.published() >= 100);
    assert!(acq.pacer().engaged());
    let n = fdi_testkit::alloc_count::allocations_in(|| {
        drive(&mut acq, 100_000, |a| a.published() >= 900);
    });
    assert_eq!(n, 0, "allocations in 800 frames and 16 reports (timer mode)");
    assert!(acq.sink().health.len() >= 16);

    // A fast run: many frames per read.
    let w = World::new(T0);
    let mut script = Vec::new();
    for c in 0..200u64 {
        let mut b = Vec::new();
        for k in c * 40..(c + 1) * 40 {
            b.extend_from_slice(&frame(k));
        }
        script.push((T0 + MS + c * 10 * MS, Ev::Bytes(b)));
    }
    let mut acq = machine(&w, script, never(&w), params());
    drive(&mut acq, 100_000, |a| a.published() >= 2000);
    let n = fdi_testkit::alloc_count::allocations_in(|| {
        drive(&mut acq, 100_000, |a| a.published() >= 7000);
    });
    assert_eq!(n, 0, "allocations in 5000 frames (fast run)");
}

#[test]
fn a_record_row_allocates_nothing_once_grown() {
    let mut rows = acquisition::master::record::RowFormatter::new();
    let mut buf = Vec::with_capacity(64 * 1024);
    let f = shared::Frame { seq: u64::MAX, ph1_a: -0.1234567890123, ..Default::default() };
    rows.append(&mut buf, &f);
    buf.clear();
    let n = fdi_testkit::alloc_count::allocations_in(|| {
        for k in 0..500 {
            let f = shared::Frame { seq: k, ph1_a: k as f64 * 0.02 - 10.24, pwm: 0.5, ..f };
            rows.append(&mut buf, &f);
        }
    });
    assert_eq!(n, 0);
    assert_eq!(buf.iter().filter(|&&b| b == b'\n').count(), 500);
}
