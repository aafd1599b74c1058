//! Throughput of `estimator replay` (CSV in, CSV out) and of the bare
//! estimator: `cargo bench -p estimator --bench replay`. Prints frames/s;
//! the target is at least 1e6 frames/s for replay (issue 4).

use std::fmt::Write as _;
use std::hint::black_box;
use std::time::Instant;

use estimator::{MotorEstimator, Observation, Settings};

const FRAMES: u64 = 2_000_000;

fn observation(seq: u64) -> Observation {
    // R = 2.2 Ω, K_E = 0.04 V/rpm, 24 V, duty and current varying independently
    let pwm = 0.35 + 0.5 * ((seq * 37 % 101) as f64 / 100.0);
    let ibar = 0.5 + 2.5 * ((seq * 53 % 97) as f64 / 96.0);
    let rpm = ((pwm * 24.0 - 2.2 * ibar) / 0.04 / 4.0).round() * 4.0; // the wire's 4 rpm steps
    let ib = (ibar * pwm * 100.0).round() / 100.0; // 10 mA codes
    Observation { seq, ib_a: ib, pwm: (pwm * 255.0).round() / 255.0, rpm }
}

fn fresh() -> MotorEstimator {
    MotorEstimator::new(Settings::default()).unwrap()
}

fn report(what: &str, n: u64, secs: f64) {
    println!(
        "{what:<40} {n:>9} frames in {secs:>7.3} s = {:>6.2} M frames/s",
        n as f64 / secs / 1e6
    );
}

fn main() {
    // Bare estimator: the per-frame path without any I/O.
    let obs: Vec<Observation> = (0..FRAMES).map(observation).collect();
    let mut est = fresh();
    let start = Instant::now();
    for o in &obs {
        black_box(est.step(*o));
    }
    report("MotorEstimator::step", FRAMES, start.elapsed().as_secs_f64());

    // Replay: a recording in acquisition's format, file to file.
    let dir = std::env::temp_dir().join(format!("est-bench-{}", std::process::id()));
    std::fs::create_dir_all(&dir).unwrap();
    let (input, output) = (dir.join("frames.csv"), dir.join("estimates.csv"));
    let mut text = String::with_capacity(FRAMES as usize * 64);
    text.push_str(estimator::INPUT_HEADER);
    text.push('\n');
    for o in &obs {
        let _ = writeln!(
            text,
            "{},{},0.12,-0.1,{},{},{}",
            o.seq,
            o.seq * 20_000_000,
            o.ib_a,
            o.pwm,
            o.rpm
        );
    }
    std::fs::write(&input, &text).unwrap();
    drop(text);

    for round in 1..=3 {
        let mut est = fresh();
        let start = Instant::now();
        let summary = estimator::replay_files(&input, &output, &mut est).unwrap();
        let secs = start.elapsed().as_secs_f64();
        assert_eq!(summary.rows, FRAMES);
        report(&format!("replay_files (CSV → CSV), round {round}"), FRAMES, secs);
    }
    let _ = std::fs::remove_dir_all(&dir);
}
