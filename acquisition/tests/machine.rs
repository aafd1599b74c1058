//! acquisition's state machine in-process: a scripted line, a virtual
//! clock, the outputs kept. Each test checks behaviour (what is published,
//! counted, written, and how often the loop wakes), never a duration.

mod common;

use common::*;
use shared::{Command, FRAME_LEN, FrameDecoder, RawFrame};

const T0: u64 = 1_000 * S;

fn raw(f: &shared::Frame) -> [u8; 11] {
    RawFrame::from(f.raw).encode()
}

/// The frames a decoder finds in the bytes of `script`, in order.
fn decodable(script: &[(u64, Ev)]) -> Vec<[u8; 11]> {
    let mut dec = FrameDecoder::new();
    let mut out = Vec::new();
    for (_, ev) in script {
        if let Ev::Bytes(b) = ev {
            dec.feed(b, |_, f| out.push(f.encode()));
        }
    }
    out
}

fn request() -> Vec<u8> {
    Command::request(20).encode().to_vec()
}

fn token_return() -> Vec<u8> {
    Command::token_return(20).encode().to_vec()
}

#[test]
fn timer_mode_engages_at_the_period_with_two_wake_ups_per_frame() {
    let w = World::new(T0);
    let t1 = T0 + 5 * MS;
    let n = 500;
    let script = paced_frames(t1, 0..n);
    let mut acq = machine(&w, script, never(&w), params());
    drive(&mut acq, 100_000, |a| a.published() >= 10);
    assert!(acq.pacer().engaged(), "engaged after 5 regular frames");
    let (c0, h0) = (w.count(), acq.sink().health.len());
    drive(&mut acq, 100_000, |a| a.published() >= n - 10);
    let (d, reports) = (w.count() - c0, (acq.sink().health.len() - h0) as u64);
    let frames = n - 20;
    // Per frame: the timer wake and the wake for the last byte; once a
    // second, the report.
    assert!(d.wakes <= 2 * frames + reports, "{d:?} for {frames} frames, {reports} reports");
    assert_eq!(d.sleeps, frames + reports, "{d:?}");
    assert!(d.reads <= 2 * frames, "{d:?}");
    assert_eq!(d.timeouts, 0, "{d:?}");
    assert_eq!(acq.pacer().wakes().1, 0, "no timer wake came after a last byte");
    drive(&mut acq, 100_000, |a| a.published() >= n);
    let (sum, kept) = acq.shutdown();
    assert_eq!(sum.published, n);
    assert_eq!(sum.health.deadline_misses, 0);
    for (k, f) in kept.frames.iter().enumerate() {
        let sample = t1 + k as u64 * PERIOD;
        assert_eq!(f.seq, k as u64);
        assert_eq!(raw(f), frame(k as u64));
        // The last byte is stamped by the read that brought it, in both
        // modes; the sample instant is that minus the wire time.
        assert_eq!(f.stamps.last_byte_ns, last_byte(sample), "frame {k}");
        assert_eq!(f.stamps.sample_ns, last_byte(sample) - WIRE);
        // First byte: the read that brought it; in timer mode that read is
        // the timer wake, half a character before the last byte.
        if k < 5 {
            assert_eq!(f.stamps.first_byte_ns, sample + CHAR, "frame {k}");
        } else if k > 10 {
            assert_eq!(f.stamps.first_byte_ns, last_byte(sample) - CHAR / 2, "frame {k}");
        }
        assert!(f.stamps.first_byte_ns <= f.stamps.last_byte_ns);
        assert!(f.stamps.last_byte_ns <= f.stamps.frame_published_ns);
    }
    assert_eq!(kept.recorded, n);
}

#[test]
fn timer_mode_never_engages_on_back_to_back_frames() {
    // A fast run: the board writes frames as fast as they are taken, many
    // per read (40 frames every millisecond).
    let w = World::new(T0);
    let n = 4000u64;
    let mut script = Vec::new();
    for c in 0..n / 40 {
        let mut b = Vec::new();
        for k in c * 40..(c + 1) * 40 {
            b.extend_from_slice(&frame(k));
        }
        script.push((T0 + MS + c * MS, Ev::Bytes(b)));
    }
    let chunks = script.len() as u64;
    let mut acq = machine(&w, script, never(&w), params());
    drive(&mut acq, 100_000, |a| a.published() >= n);
    assert!(!acq.pacer().engaged());
    let c = w.count();
    assert_eq!(c.sleeps, 0, "no timer in a fast run: {c:?}");
    // 440 bytes a chunk, 512 a read: one read each, no more.
    assert_eq!(c.reads, chunks, "{c:?}");
    let (_, kept) = acq.shutdown();
    for (k, f) in kept.frames.iter().enumerate() {
        assert_eq!(raw(f), frame(k as u64));
        // Each frame is stamped by the read that completed it.
        let chunk = k as u64 / 40;
        assert_eq!(f.stamps.last_byte_ns, T0 + MS + chunk * MS);
    }

    // Frames back to back on the wire (a board sending continuously): one
    // every 5.73 ms, not the period.
    let w = World::new(T0);
    let mut script = Vec::new();
    for k in 0..300 {
        paced(&mut script, T0 + MS + k * WIRE, &frame(k));
    }
    let mut acq = machine(&w, script, never(&w), params());
    drive(&mut acq, 100_000, |a| a.published() >= 300);
    assert!(!acq.pacer().engaged());
    assert_eq!(w.count().sleeps, 0);
}

#[test]
fn late_timer_wakes_give_upper_bound_stamps_and_grow_the_lead() {
    // Every 50th sleep wakes 2 ms late: after the frame's last byte.
    let w = World::with_lateness(T0, |k| if k % 50 == 49 { 2 * MS } else { 0 });
    let t1 = T0 + 5 * MS;
    let n = 400;
    let mut acq = machine(&w, paced_frames(t1, 0..n), never(&w), params());
    let base = CHAR / 2;
    let mut leads = Vec::new();
    drive(&mut acq, 100_000, |a| {
        leads.push(a.pacer().lead_ns());
        a.published() >= n
    });
    let (timer_wakes, late) = acq.pacer().wakes();
    assert!(late >= 5, "late wakes {late} of {timer_wakes}");
    let max = *leads.iter().max().unwrap();
    assert!(max >= 2 * base, "the lead grew: {max}");
    assert!(*leads.last().unwrap() < max, "and shrank back");
    let (sum, kept) = acq.shutdown();
    assert_eq!(sum.published, n);
    assert_eq!(sum.health.deadline_misses, 0);
    let mut upper = 0;
    for (k, f) in kept.frames.iter().enumerate() {
        let truth = last_byte(t1 + k as u64 * PERIOD);
        // Never early; late only when the timer wake came after the byte.
        assert!(f.stamps.last_byte_ns >= truth, "frame {k}");
        if f.stamps.last_byte_ns > truth {
            upper += 1;
            assert!(f.stamps.last_byte_ns - truth <= 2 * MS, "frame {k}");
        }
        assert_eq!(f.stamps.sample_ns, f.stamps.last_byte_ns - WIRE);
    }
    assert_eq!(upper, late, "exactly the late wakes' frames carry an upper bound");
}

#[test]
fn resyncs_after_garbage_and_after_a_dropped_byte() {
    let w = World::new(T0);
    let t1 = T0 + 5 * MS;
    let n = 120u64;
    let mut script = Vec::new();
    for k in 0..n {
        let sample = t1 + k * PERIOD;
        let mut b = frame(k).to_vec();
        if k == 60 {
            b.remove(5); // a byte lost on the line
        }
        paced(&mut script, sample, &b);
        if k == 30 {
            // Noise between two frames, a stray SOT and EOT in it.
            paced(&mut script, sample + 8 * MS, &[0xAA, 0x02, 0x55, 0x03, 0xFF]);
        }
    }
    let expected = decodable(&script);
    let mut acq = machine(&w, script, never(&w), params());
    // Until just after the last frame's last byte.
    drive(&mut acq, 100_000, |a| a.clock().0.now() > t1 + (n - 1) * PERIOD + 6 * MS);
    let engaged = acq.pacer().engaged();
    let (sum, kept) = acq.shutdown();
    let got: Vec<[u8; 11]> = kept.frames.iter().map(raw).collect();
    // Exactly what the decoder finds in the stream, whatever the wake-ups.
    assert_eq!(got, expected);
    // Every intact frame is published: the garbage costs nothing, the
    // dropped byte its own frame and at most the next.
    let sent: Vec<[u8; 11]> = (0..n).map(frame).collect();
    for k in 0..n {
        if k == 60 || k == 61 {
            continue;
        }
        assert!(got.contains(&sent[k as usize]), "frame {k} lost");
    }
    assert!(!got.contains(&sent[60]));
    for (k, f) in kept.frames.iter().enumerate() {
        assert_eq!(f.seq, k as u64, "sequence numbers count what is published");
    }
    let h = sum.health;
    assert!(h.bad_sot > 0 && h.bad_eot > 0, "{h:?}");
    assert_eq!(h.bytes, n * FRAME_LEN as u64 + 5 - 1);
    assert_eq!(h.frames_good, got.len() as u64);
    // The broken frame's slot is a miss; the stream and the timer come back.
    assert_eq!(h.deadline_misses, 1, "{h:?}");
    assert!(engaged, "timer mode again after the damage");
}

#[test]
fn misses_are_counted_per_slot_and_the_request_goes_out_again_after_25() {
    let w = World::new(T0);
    let t1 = T0 + 5 * MS;
    // 50 frames, 2 s of silence, then the board goes on on its schedule.
    let mut script = paced_frames(t1, 0..50);
    let resume = t1 + 150 * PERIOD;
    script.extend(paced_frames(resume, 150..200));
    let mut acq = machine(&w, script, never(&w), params());
    drive(&mut acq, 100_000, |a| a.published() >= 100);
    let (sum, kept) = acq.shutdown();

    // The rule, slot by slot: a deadline one period (+ 10 ms) after the last
    // frame, then every period; the 25th miss in a row sends the request,
    // after which the first frame is due within two periods (+ 10 ms).
    let last = kept.frames[49].stamps.last_byte_ns;
    let first_after = kept.frames[50].stamps.last_byte_ns;
    let (mut deadline, mut misses, mut run, mut rerequests) =
        (last + PERIOD + 10 * MS, 0, 0, vec![]);
    while deadline < first_after {
        misses += 1;
        run += 1;
        if run == 25 {
            rerequests.push(deadline);
            run = 0;
            deadline += 2 * PERIOD + 10 * MS;
        } else {
            deadline += PERIOD;
        }
    }
    assert_eq!(sum.health.deadline_misses, misses);
    assert!((95..=100).contains(&misses), "2 s of silence miss about 100 slots: {misses}");
    assert_eq!(sum.health.rerequests, rerequests.len() as u64);
    assert_eq!(rerequests.len(), 3);
    let writes = w.writes();
    let requests: Vec<u64> =
        writes.iter().filter(|(_, b)| *b == request()).map(|(t, _)| *t).collect();
    assert_eq!(requests[0], T0, "the request goes out at once");
    assert_eq!(&requests[1..], rerequests.as_slice(), "and again at each 25th miss");
    assert_eq!(writes.last().unwrap().1, token_return());
    // Frames resume and are numbered on.
    assert_eq!(raw(&kept.frames[50]), frame(150));
    assert_eq!(kept.frames[50].seq, 50);
    // The silence's waits end at deadlines: one timed-out wait per miss
    // (and per report), never a spin.
    let c = w.count();
    assert!(c.timeouts <= misses + 5 + 1, "{c:?}");
}

#[test]
fn a_vanished_port_is_reopened_with_backoff() {
    let w = World::new(T0);
    let t1 = T0 + 5 * MS;
    let mut script = paced_frames(t1, 0..50);
    let t_v = t1 + 50 * PERIOD;
    script.push((t_v, Ev::Vanish));
    // The device is back 6 s later; the board sends from the request on.
    let back = t_v + 6 * S;
    let line2 = ScriptedLine::new(&w, paced_frames(t_v + 7210 * MS, 50..100));
    let open = reopener(&w, vec![(back, line2)]);
    let mut acq = machine(&w, script, open, params());
    // Seen at the next wake-up (the timer's, for frame 50).
    let mut lost = None;
    let mut states = Vec::new();
    drive(&mut acq, 100_000, |a| {
        let t = a.clock().0.now();
        if !a.connected() {
            lost.get_or_insert(t);
        }
        states.push((t, a.connected()));
        a.published() >= 100
    });
    let t_lost = lost.expect("the port was lost");
    assert!(t_lost >= t_v && t_lost < t_v + PERIOD);
    let attempts: Vec<u64> =
        w.open_attempts.lock().unwrap().iter().map(|t| (t - t_lost) / MS).collect();
    // 100 ms, then doubling, at most 2 s apart.
    assert_eq!(attempts, [100, 200, 400, 800, 1600, 3200, 5200, 7200]);
    let reopened = t_lost + 7200 * MS;
    assert!(states.iter().all(|&(t, c)| c || (t_lost..=reopened).contains(&t)));
    assert!(states.iter().all(|&(t, c)| !c || !(t_lost..reopened).contains(&t)));
    let (sum, kept) = acq.shutdown();
    assert_eq!(sum.health.reopens, 1);
    assert_eq!(sum.published, 100);
    for (k, f) in kept.frames.iter().enumerate() {
        assert_eq!(f.seq, k as u64);
        assert_eq!(raw(f), frame(k as u64));
    }
    // No slot counted while the port was away; the request again on the new line.
    assert_eq!(sum.health.deadline_misses, 0, "{:?}", sum.health);
    let writes = w.writes();
    let requests: Vec<u64> =
        writes.iter().filter(|(_, b)| *b == request()).map(|(t, _)| *t).collect();
    assert_eq!(requests, [T0, reopened]);
    assert_eq!(writes.last().unwrap().1, token_return(), "on the new line");
    // Reports went on while it was away, saying so.
    let down: Vec<_> =
        kept.health.iter().filter(|h| h.t_ns > t_lost && h.t_ns < reopened).collect();
    assert!(down.len() >= 6);
    assert!(down.iter().all(|h| h.connected == 0));
    assert!(kept.health.iter().any(|h| h.t_ns > reopened + 100 * MS && h.connected == 1));
}

#[test]
fn link_health_is_reported_once_a_second_on_absolute_ticks() {
    let w = World::new(T0);
    let t1 = T0 + 5 * MS;
    let mut acq = machine(&w, paced_frames(t1, 0..300), never(&w), params());
    drive(&mut acq, 100_000, |a| a.published() >= 300);
    let (_, kept) = acq.shutdown();
    let ticks: Vec<u64> = kept.health.iter().map(|h| h.t_ns).collect();
    // Five ticks in 6 s of frames, each on its second (the last report is shutdown's).
    assert!(ticks.len() >= 6);
    for (i, &t) in ticks[..ticks.len() - 1].iter().enumerate() {
        assert_eq!(t, T0 + (i as u64 + 1) * S, "report {i}");
        assert_eq!(kept.health[i].seq, i as u64);
        assert_eq!(kept.health[i].connected, 1);
    }
    let last = kept.health.last().unwrap();
    assert_eq!(last.frames_good, 300);
    assert_eq!(last.bytes, 300 * 11);
}

#[test]
fn a_lossless_run_reports_the_link_after_every_seconds_worth_of_frames() {
    let w = World::new(T0);
    let mut p = params();
    p.report_every_frames = Some(50);
    // 300 frames in 0.3 s: a fast run, far quicker than the second's ticks
    let script = (0..300u64)
        .map(|k| (T0 + 5 * MS + k * MS, Ev::Bytes(RawFrame::default().encode().to_vec())))
        .collect();
    let mut acq = machine(&w, script, never(&w), p);
    drive(&mut acq, 100_000, |a| a.published() >= 300);
    let (_, kept) = acq.shutdown();
    let good: Vec<u64> = kept.health.iter().map(|h| h.frames_good).collect();
    assert_eq!(&good[..6], &[50, 100, 150, 200, 250, 300], "{good:?}");
    assert!(kept.health.iter().enumerate().all(|(i, h)| h.seq == i as u64));
}

#[test]
fn shutdown_returns_the_token_and_max_frames_stops_at_exactly_n() {
    let w = World::new(T0);
    let mut p = params();
    p.max_frames = Some(7);
    // All of it in one read: the machine still stops at the 7th frame.
    let mut b = Vec::new();
    for k in 0..20 {
        b.extend_from_slice(&frame(k));
    }
    let mut acq = machine(&w, vec![(T0 + MS, Ev::Bytes(b))], never(&w), p);
    drive(&mut acq, 1000, |a| a.finished());
    let (sum, kept) = acq.shutdown();
    assert_eq!(sum.published, 7);
    assert_eq!(kept.frames.len(), 7);
    let writes: Vec<Vec<u8>> = w.writes().into_iter().map(|(_, b)| b).collect();
    assert_eq!(writes, [request(), token_return()]);

    // With the port gone there is no line to return the token on; the
    // shutdown still reports.
    let w = World::new(T0);
    let mut acq = machine(&w, vec![(T0 + MS, Ev::Vanish)], never(&w), params());
    drive(&mut acq, 1000, |a| !a.connected());
    let (sum, kept) = acq.shutdown();
    assert_eq!(sum.published, 0);
    assert_eq!(kept.health.len(), 1);
    assert_eq!(w.writes().len(), 1);
}

#[test]
fn a_signal_ends_the_wait_at_once_and_the_token_goes_back() {
    // In timer mode (a sleep on the clock) and while waiting on the line.
    for signal in [T0 + 500 * MS + 3 * MS, T0 + 500 * MS + 10 * MS + 11 * CHAR - 100_000] {
        let w = World::new(T0);
        let t1 = T0 + 10 * MS;
        let mut acq = machine(&w, paced_frames(t1, 0..100), never(&w), params());
        w.signal_at(signal);
        // The loop checks its stop flag after each step.
        drive(&mut acq, 100_000, |a| a.clock().0.now() >= signal);
        assert!(acq.pacer().engaged());
        assert_eq!(w.now(), signal, "the step ended at the signal, not at its deadline");
        let misses = acq.health().deadline_misses;
        let (sum, _) = acq.shutdown();
        assert_eq!(misses, 0);
        assert_eq!(sum.published, 25);
        let writes = w.writes();
        assert_eq!(writes.last().unwrap(), &(signal, token_return()));
    }
}

#[test]
fn a_board_clock_one_percent_off_keeps_two_wake_ups_per_frame() {
    for period in [PERIOD + PERIOD / 100, PERIOD - PERIOD / 100] {
        let w = World::new(T0);
        let t1 = T0 + 5 * MS;
        let n = 600;
        let mut script = Vec::new();
        for k in 0..n {
            paced(&mut script, t1 + k * period, &frame(k));
        }
        let mut acq = machine(&w, script, never(&w), params());
        drive(&mut acq, 100_000, |a| a.published() >= 300);
        let (c0, h0) = (w.count(), acq.sink().health.len() as u64);
        drive(&mut acq, 100_000, |a| a.published() >= n);
        let (d, reports) = (w.count() - c0, acq.sink().health.len() as u64 - h0);
        assert!(d.wakes <= 2 * 300 + reports, "period {period}: {d:?}");
        assert_eq!(acq.pacer().wakes().1, 0);
        let (sum, kept) = acq.shutdown();
        assert_eq!(sum.health.deadline_misses, 0);
        for (k, f) in kept.frames.iter().enumerate() {
            assert_eq!(f.stamps.last_byte_ns, last_byte(t1 + k as u64 * period));
        }
    }
}

#[test]
fn a_schedule_that_moves_earlier_is_measured_again_from_honest_stamps() {
    // The board's schedule jumps 8 ms earlier at frame 100 (say, a board
    // reset that kept the token): the timer wakes then find frames complete.
    let w = World::new(T0);
    let t1 = T0 + 5 * MS;
    let mut script = paced_frames(t1, 0..100);
    script.extend(paced_frames(t1 + 100 * PERIOD - 8 * MS, 100..200));
    let mut acq = machine(&w, script, never(&w), params());
    drive(&mut acq, 100_000, |a| a.published() >= 200);
    let late = acq.pacer().wakes().1;
    assert!(acq.pacer().engaged(), "engaged again on the new schedule");
    let (sum, kept) = acq.shutdown();
    assert_eq!(sum.published, 200);
    assert!((1..=3).contains(&late), "{late} upper-bound stamps");
    // After at most three upper bounds, every stamp is the byte's own.
    for (k, f) in kept.frames.iter().enumerate().skip(103) {
        let sample = t1 + k as u64 * PERIOD - 8 * MS;
        assert_eq!(f.stamps.last_byte_ns, last_byte(sample), "frame {k}");
    }
}
