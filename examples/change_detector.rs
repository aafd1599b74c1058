//! The estimator's change detectors on board-sim, in-process and fast: the
//! tool behind the thresholds in README "Fast isolation". board-sim's
//! motor (paper profile) runs class FROM, then TO from 200 s; every frame
//! goes through the decoder's scaling and the estimator; each detected
//! change is printed with its motor time, and at the end the highest level
//! each detector reached after the first 20 s (1.0 is an alarm).
//!
//! `cargo run --release --example change_detector -- FROM TO SEED SECONDS`
//! (e.g. `0 0 1 86400`: a fault-free day). `CD_THRESHOLD` and `CD_DRIFT`
//! override h and k of both channels.
//!
//! No pseudo-terminal and no iceoryx2: this measures the detector, not the
//! system (`fdi bench diagnosis` does that).

use acquisition::sim::{Board, Profile, Scenario};
use estimator::{MotorEstimator, Observation, Settings};
use shared::Scaling;

fn arg<T: std::str::FromStr>(k: usize, default: T) -> T {
    std::env::args().nth(k).map_or(default, |s| {
        s.parse().unwrap_or_else(|_| panic!("argument {k}: {s:?} is not a number"))
    })
}

fn main() {
    let (from, to, seed, seconds): (u32, u32, u64, f64) =
        (arg(1, 0), arg(2, 1), arg(3, 1), arg(4, 400.0));
    let mut settings = Settings::default();
    let env = |var: &str| {
        std::env::var(var)
            .ok()
            .map(|v| v.parse::<f64>().unwrap_or_else(|_| panic!("{var}={v:?} is not a number")))
    };
    if let Some(h) = env("CD_THRESHOLD") {
        settings.model.change.threshold = h;
        settings.model.load_change_threshold = h;
    }
    if let Some(k) = env("CD_DRIFT") {
        // both channels' (the load detector takes the electrical one's)
        settings.model.change.drift = k;
    }
    let text = format!(
        "duration_s = {seconds}\n[[fault]]\nat_s = 0.0\nclass = {from}\n[[fault]]\nat_s = 200.0\nclass = {to}\n"
    );
    let scenario = Scenario::parse(&text, "change-detector").expect("a valid scenario");
    let mut board = Board::new(Profile::paper(), scenario, seed, 20);
    let scaling = Scaling::default();
    let mut est = MotorEstimator::new(settings).expect("valid settings");
    let mut seen = (0, 0);
    let mut highest = [0.0f64; 2];
    let mut seq = 0u64;
    while let Some(s) = board.next_frame() {
        let p = scaling.to_physical(&s.raw);
        let e = est.step(Observation { seq, ib_a: p.ib_a, pwm: p.pwm, rpm: p.rpm });
        seq += 1;
        let t = s.truth.motor_time_s;
        if t > 20.0 {
            highest[0] = highest[0].max(e.motor.change_level[0]);
            highest[1] = highest[1].max(e.motor.change_level[1]);
        }
        let now = (e.counters.changes_detected, e.counters.load_changes_detected);
        if now != seen {
            let channel = if now.0 != seen.0 { "electrical" } else { "current" };
            println!("{t:10.2} s  change on the {channel} channel (class {})", s.truth.class);
            seen = now;
        }
    }
    println!(
        "{from}→{to} seed {seed}, {seconds} s: {} electrical and {} current changes; highest level after 20 s: {:.3} / {:.3}",
        seen.0, seen.1, highest[0], highest[1]
    );
}
