//! Each motor's steady state at the set-points of the shipped duties,
//! healthy and with the +2 kg-class load: currents, temperature rise (true,
//! and as the sampled ī² predicts it), and the largest codes its frames
//! carry (they must stay inside the wire format).
//!
//! `cargo run --release -p acquisition --example motors -- [motor …]`

use acquisition::sim::{Board, DUTIES, Profile, Scenario, SetpointStep};

fn main() {
    let args: Vec<String> = std::env::args().skip(1).collect();
    let names = if args.is_empty() {
        acquisition::sim::motor_file::SHIPPED.map(|(n, _)| n.to_owned()).to_vec()
    } else {
        args
    };
    for name in names {
        let p = Profile::load(&name).unwrap_or_else(|e| panic!("{e}"));
        let m = p.motor;
        println!(
            "{}: R20 {} Ω, K_E {} V/rpm, K_T {} N·m/A, J {} kg·m², τ {} s, R_th {} K/W, {} V, nominal {} rpm, rpm/count {}, A/code bridge {}",
            p.name,
            m.r20_ohm,
            m.ke_v_per_rpm,
            m.kt_nm_per_a,
            m.j_kgm2,
            p.thermal.tau_s,
            p.thermal.r_th_k_per_w,
            p.supply_v,
            p.nominal_rpm(),
            p.scaling.rpm_per_count,
            p.scaling.bridge_amps_per_code,
        );
        println!(
            "  class  rpm_set  rpm   ī_A     rms_A   ΔT_K   ΔT_sampled  max_ib  max_ph  max_rpm  max_pwm"
        );
        let mut fractions: Vec<f64> = DUTIES
            .iter()
            .flat_map(|(n, _)| Scenario::load(n).unwrap().setpoints)
            .filter_map(|s| s.rpm_fraction)
            .collect();
        fractions.sort_by(f64::total_cmp);
        fractions.dedup();
        for class in [0, 4] {
            for &f in &fractions {
                steady(&p, class, f);
            }
        }
    }
}

/// Runs `class` at `fraction` of the nominal speed, warm, and prints the last 60 s.
fn steady(p: &Profile, class: u32, fraction: f64) {
    let mut s = Scenario::constant(class, 120.0);
    s.setpoints.push(SetpointStep {
        at_s: 0.0,
        rpm: None,
        rpm_fraction: Some(fraction),
        ramp_s: 0.0,
    });
    let mut b = Board::new(p.clone(), s, 1, 20);
    let (mut n, mut i, mut i2, mut rpm, mut dt) = (0.0, 0.0, 0.0, 0.0, 0.0);
    let (mut ib, mut ph, mut sp, mut pwm) = (0u16, 0u16, 0u8, 0u8);
    while let Some(f) = b.next_frame() {
        let st = *b.motor().state();
        ib = ib.max(f.raw.ib);
        ph = ph.max(f.raw.ph1.max(f.raw.ph2)).max(1023 - f.raw.ph1.min(f.raw.ph2));
        sp = sp.max(f.raw.rpm);
        pwm = pwm.max(f.raw.pwm);
        if f.truth.motor_time_s >= 60.0 {
            n += 1.0;
            i += st.i_a;
            i2 += st.i_a * st.i_a;
            rpm += st.rpm();
            dt += st.winding_c - p.thermal.ambient_c;
        }
    }
    let (i, i2, rpm, dt) = (i / n, i2 / n, rpm / n, dt / n);
    let sampled = b.motor().thermal_steady_state_c(i2, p.thermal.ambient_c) - p.thermal.ambient_c;
    println!(
        "  {class}  {:7.0} {rpm:7.1} {i:.4} {:.4} {dt:6.1} {sampled:9.1} {ib:7} {ph:7} {sp:7} {pwm:7}",
        fraction * p.nominal_rpm(),
        i2.sqrt(),
    );
}
