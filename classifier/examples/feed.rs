//! Feeds the classifier synthetic estimates, for trying the dashboard
//! without the rest of the pipeline:
//!
//! ```text
//! cargo run -p classifier --example feed -- <instance> [seconds per phase]
//! ```
//!
//! Every 20 ms an estimate whose R̂ wanders around one of Table 4's means,
//! phase by phase (classes 0, 1, 2, 3, 4, then an unknown R̂ of 2.9 Ω), and
//! once a second a link health report. Stops on SIGINT / SIGTERM.

use rand::SeedableRng;
use rand_distr::{Distribution, Normal};
use shared::{Delivery, Estimate, LinkHealth, Outlet, Stamps, topic};

fn main() -> Result<(), Box<dyn std::error::Error>> {
    let mut args = std::env::args().skip(1);
    let instance = args.next().unwrap_or_else(|| shared::DEFAULT_INSTANCE.to_owned());
    let phase_s: u64 = args.next().map(|s| s.parse()).transpose()?.unwrap_or(20);
    shared::shutdown::install()?;
    let node = shared::ipc::node("classifier-feed")?;
    let estimates =
        Outlet::<Estimate>::open(&node, &instance, topic::ESTIMATES, Delivery::RealTime)?;
    let link = Outlet::<LinkHealth>::open(&node, &instance, topic::LINK, Delivery::RealTime)?;
    let mut rng = rand_chacha::ChaCha8Rng::seed_from_u64(1);
    let noise = Normal::new(0.0, 1.0)?;
    let phases: Vec<(f64, f64)> = classifier::model::PAPER_TABLE4_R
        .iter()
        .map(|&(m, v)| (m, v.sqrt() / 3.0))
        .chain(std::iter::once((2.9, 0.01)))
        .collect();
    let period_ns = 20_000_000;
    let t0 = shared::monotonic_ns();
    let mut r = phases[0].0;
    let mut k = 0u64;
    while !shared::shutdown::requested() {
        let sample_ns = t0 + k * period_ns;
        let _ = shared::sleep_until_ns(sample_ns + 6_000_000);
        let (mean, sd) =
            phases[((k * period_ns / 1_000_000_000 / phase_s) as usize) % phases.len()];
        // a first-order wander towards the phase's mean, as the RLS would give
        r += 0.01 * (mean - r) + 0.1 * sd * noise.sample(&mut rng);
        let now = shared::monotonic_ns();
        estimates.send(Estimate {
            seq: k,
            stamps: Stamps {
                sample_ns,
                last_byte_ns: sample_ns + 5_729_000,
                frame_published_ns: sample_ns + 5_800_000,
                estimate_published_ns: now,
                ..Stamps::default()
            },
            motor: shared::MotorState {
                r_ohm: r,
                ke_v_per_rpm: 0.0296 + 2e-5 * noise.sample(&mut rng),
                ..Default::default()
            },
            updated: 1,
            ..Estimate::default()
        })?;
        if k.is_multiple_of(50) {
            link.send(LinkHealth {
                seq: k / 50,
                t_ns: now,
                frames_good: k + 1,
                bytes: (k + 1) * 11,
                connected: 1,
                ..LinkHealth::default()
            })?;
        }
        k += 1;
    }
    Ok(())
}
