//! The floor under the CPU cost of a frame, alone: three processes that do
//! nothing but wake once per frame and wake the next, the shape of
//! acquisition → estimator → classifier ([`fdi::lab::floor`]). `fdi bench
//! latency --motors N` runs the same three beside the pipeline and prints
//! the ratio; this runs them on an otherwise idle machine.
//!
//! `cargo run --release --example wake_floor -- [SECONDS] [PERIOD_MS]`
//! (default 20 s at 20 ms). CPU is `/proc/<pid>/task/*/schedstat` over the
//! run after a 1 s warm-up, as the benchmark reads it.

use std::time::Duration;

use fdi::lab::floor::{self, Floor};
use fdi::orchestra::procs::Usage;

fn main() -> anyhow::Result<()> {
    let args: Vec<String> = std::env::args().collect();
    if args.get(1).map(String::as_str) == Some("floor-stage") {
        floor::stage(args[2].parse()?, args[3].parse()?);
        return Ok(());
    }
    let secs: f64 = args.get(1).map_or(Ok(20.0), |s| s.parse())?;
    let period_ms: u64 = args.get(2).map_or(Ok(20), |s| s.parse())?;
    let floor = Floor::start(&std::env::current_exe()?, Duration::from_millis(period_ms))?;
    std::thread::sleep(Duration::from_secs(1));
    let pids = floor.pids();
    let start: Vec<Option<Usage>> = pids.iter().map(|&p| Usage::of(p)).collect();
    std::thread::sleep(Duration::from_secs_f64(secs));
    let frames = secs * 1e3 / period_ms as f64;
    let mut total = 0.0;
    for (k, (&pid, a)) in pids.iter().zip(&start).enumerate() {
        let (Some(b), Some(a)) = (Usage::of(pid), a) else {
            anyhow::bail!("stage {k} stopped early");
        };
        let u = b.since(a);
        total += u.cpu_ns as f64 / frames / 1e3;
        println!(
            "stage {k}: {:.1} µs CPU and {:.2} context switches per frame",
            u.cpu_ns as f64 / frames / 1e3,
            u.switches as f64 / frames
        );
    }
    println!("the three: {total:.1} µs CPU per frame");
    floor.stop();
    Ok(())
}
