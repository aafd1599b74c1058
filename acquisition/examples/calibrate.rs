//! Prints the steady-state R̂ and K̂_E per class of a board-sim profile next
//! to Table 4: the numbers behind `Profile::paper`.
//!
//! `cargo run --release -p acquisition --example calibrate -- [motor] [seconds] [seed]`
//! (a profile, a shipped motor or a motor file).

use acquisition::sim::Profile;
use acquisition::sim::calibration::{TABLE_4, run_class};

fn main() {
    let args: Vec<String> = std::env::args().collect();
    let mut profile = Profile::load(args.get(1).map_or("paper", |s| s.as_str()))
        .unwrap_or_else(|e| panic!("{e}"));
    // Tuning knobs, read from the environment when set.
    let env = |k: &str| std::env::var(k).ok().map(|v| v.parse::<f64>().expect(k));
    if let Some(v) = env("CAL_AMP") {
        profile.excitation.amplitude = v;
    }
    if let Some(v) = env("CAL_BASE") {
        profile.excitation.base_duty = v;
    }
    if let Some(v) = env("CAL_BITF") {
        profile.excitation.bit_frames = v as u32;
    }
    if let Some(v) = env("CAL_CYCLE") {
        profile.wander.supply_cycle_amp = v;
    }
    if let Some(v) = env("CAL_OU") {
        profile.wander.supply_rel_sigma = v;
    }
    if let Some(v) = env("CAL_AMB") {
        profile.wander.ambient_sigma_k = v;
    }
    if let Some(v) = env("CAL_J") {
        profile.motor.j_kgm2 = v;
    }
    if let Some(v) = env("CAL_SET") {
        profile.excitation.speed_setpoint_rpm = (v > 0.0).then_some(v);
    }
    let classes: Vec<u32> = std::env::var("CAL_CLASSES")
        .map_or(vec![0, 1, 2, 3, 4], |v| v.split(',').map(|c| c.parse().unwrap()).collect());
    let seconds: f64 = args.get(2).map_or(600.0, |s| s.parse().expect("seconds"));
    let seed: u64 = args.get(3).map_or(1, |s| s.parse().expect("seed"));
    println!(
        "profile {}, {seconds} s per class, seed {seed}, steady state from 200 s",
        profile.name
    );
    println!("class | R̂ mean  | Table 4 | diff    | R̂ var     | var/Table4 | K̂_E mean | K̂_E var");
    for class in classes {
        let s = run_class(&profile, class, seconds, 200.0, seed);
        let (m4, v4) = TABLE_4[class as usize];
        println!(
            "{class}     | {:.4} | {m4:.4}  | {:+.4} | {:.3e} | {:.3}      | {:.5}  | {:.2e}",
            s.r.mean,
            s.r.mean - m4,
            s.r.var,
            s.r.var / v4,
            s.ke.mean,
            s.ke.var
        );
    }
}
