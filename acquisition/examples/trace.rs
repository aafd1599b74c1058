//! Prints truth and the EWLS estimate every 10 s for one class (diagnostics).
//! `cargo run --release -p acquisition --example trace -- <class> [seconds] [seed] [motor]`
//! (a profile, a shipped motor or a motor file).
use acquisition::sim::calibration::Ewls;
use acquisition::sim::{Board, Profile, Scenario};

fn main() {
    let a: Vec<String> = std::env::args().collect();
    let class: u32 = a.get(1).map_or(0, |s| s.parse().unwrap());
    let secs: f64 = a.get(2).map_or(600.0, |s| s.parse().unwrap());
    let seed: u64 = a.get(3).map_or(1, |s| s.parse().unwrap());
    let profile = Profile::load(a.get(4).map_or("paper", |s| s)).unwrap_or_else(|e| panic!("{e}"));
    let v = profile.supply_v;
    let sc = profile.scaling;
    let mut b = Board::new(profile, Scenario::constant(class, secs), seed, 20);
    let mut e = Ewls::new(0.9999);
    let mut min_ib = f64::MAX;
    println!("t_s  R_true  R_hat  KE_hat  T_wind  V  ib_min  rpm  pwm");
    while let Some(f) = b.next_frame() {
        let s = sc.to_physical(&f.raw);
        min_ib = min_ib.min(s.ib_a);
        e.add_frame(s.ib_a, s.pwm, s.rpm, v);
        if f.truth.seq % 500 == 0 {
            let th = e.theta().unwrap_or([0.0; 2]);
            println!(
                "{:5.0} {:.4} {:.4} {:.5} {:6.1} {:5.2} {:.2} {:4.0} {:.3}",
                f.truth.motor_time_s,
                f.truth.r_ohm,
                th[0],
                th[1],
                f.truth.winding_c,
                f.truth.supply_v,
                min_ib,
                s.rpm,
                s.pwm
            );
            min_ib = f64::MAX;
        }
    }
}
