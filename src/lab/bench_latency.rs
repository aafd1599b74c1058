//! `fdi bench latency`: what the pipeline costs against board-sim in real
//! time. On one motor, a watched run ([`super::demo`]) and the launcher's
//! own histograms ([`single_report`]); with `--motors N`, a fleet of N
//! simulated motors ([`motors`]) and per motor what each process costs per
//! frame ([`format_bench`]), beside the machine's own floor, measured over
//! the same window under the same load ([`format_floor`]).

use std::fmt::Write as _;
use std::path::PathBuf;

use hdrhistogram::Histogram;
use shared::protocol::FRAME_WIRE_NS;

use super::demo::Demo;
use super::floor::Floor;
use crate::latency::E2E;
use crate::orchestra::fleet::{self, FleetOptions, Motor, MotorResult, SimBoards};
use crate::orchestra::plan::{ACQUISITION, BOARD_SIM, CLASSIFIER, ESTIMATOR};
use crate::orchestra::procs::Usage;

/// The processes of the report's columns: the frame path (acquisition,
/// estimator, classifier), then board-sim.
const NAMES: [&str; 4] = [ACQUISITION, ESTIMATOR, CLASSIFIER, BOARD_SIM];

/// The report of one motor's benchmark of `duration_s`: the launcher's
/// latency table, end to end against the wire floor, each process's CPU
/// time and peak memory, and where the histograms are.
pub fn single_report(duration_s: f64, d: &Demo, hlog: &std::path::Path) -> String {
    let seen = &d.outcome.watch;
    let mut s = format!(
        "Latency benchmark: {duration_s} s real time against board-sim, {} diagnoses\n",
        seen.diagnoses
    );
    s += &seen.latency.table();
    let e2e = &seen.latency.total[E2E];
    if !e2e.is_empty() {
        let _ = writeln!(
            s,
            "end to end / wire floor ({:.3} ms): p50 {:.3}, p99 {:.3}, max {:.3}; deadline misses {} of {}",
            FRAME_WIRE_NS as f64 / 1e6,
            e2e.value_at_quantile(0.5) as f64 / FRAME_WIRE_NS as f64,
            e2e.value_at_quantile(0.99) as f64 / FRAME_WIRE_NS as f64,
            e2e.max() as f64 / FRAME_WIRE_NS as f64,
            seen.latency.deadline_misses,
            e2e.len()
        );
    }
    let _ = writeln!(s, "{:<12} {:>12} {:>14}", "process", "CPU time [s]", "peak RSS [MiB]");
    for (name, u) in &d.outcome.usage {
        let _ = match u {
            Some((cpu, rss)) => writeln!(
                s,
                "{name:<12} {:>12.3} {:>14.1}",
                cpu.as_secs_f64(),
                *rss as f64 / 1048576.0
            ),
            None => writeln!(s, "{name:<12} {:>12} {:>14}", "-", "-"),
        };
    }
    let _ = writeln!(s, "histograms: {}", hlog.display());
    s
}

/// What `fdi bench latency --motors N` is asked.
#[derive(Debug, Clone)]
pub struct MotorsBench {
    /// Motors.
    pub motors: u32,
    /// Seconds of real time.
    pub duration_s: f64,
    /// Seconds not measured at the start.
    pub warmup_s: f64,
    /// The process binaries to measure; by default beside the launcher.
    pub bin_dir: Option<PathBuf>,
    /// board-sim's scenario; by default its own.
    pub scenario: Option<String>,
    /// Instances are `PREFIX-m<k>`; by default `bench-<pid>`.
    pub prefix: Option<String>,
    /// The run's folder; by default `runs/bench-latency-N-TIME`.
    pub out: Option<PathBuf>,
    /// Config file handed to every process.
    pub config: Option<PathBuf>,
}

/// Runs the benchmark of `b` with the machine's wake-up floor beside it
/// ([`super::floor`]), writes its report as `report.txt` in its folder and
/// returns it.
pub fn motors(b: &MotorsBench) -> anyhow::Result<String> {
    let (root, opts) = fleet_options(b)?;
    let period = std::time::Duration::from_millis(u64::from(opts.period_ms));
    let floor = Floor::start(&std::env::current_exe()?, period)?;
    let (results, floor_use) = fleet::run_beside(&opts, &floor.pids())?;
    floor.stop();
    let mut out = format!(
        "Latency benchmark: {} motors, {} s real time ({} s warm-up) against board-sim, {} cores\n",
        b.motors,
        b.duration_s,
        b.warmup_s,
        std::thread::available_parallelism().map_or(0, |p| p.get())
    );
    out += &format_bench(&results, opts.period_ms);
    out += &format_floor(&results, &floor_use, opts.period_ms);
    std::fs::write(root.join("report.txt"), &out)?;
    out += &format!(
        "report and each motor's state directory (latency.hlog, logs): {}\n",
        root.display()
    );
    Ok(out)
}

/// The benchmark's folder and its fleet: N motors on board-sims in real
/// time, each with its state directory in the folder.
fn fleet_options(b: &MotorsBench) -> anyhow::Result<(PathBuf, FleetOptions)> {
    let secs = std::time::SystemTime::now()
        .duration_since(std::time::UNIX_EPOCH)
        .map_or(0, |d| d.as_secs());
    let n = b.motors;
    let root =
        b.out.clone().unwrap_or_else(|| PathBuf::from(format!("runs/bench-latency-{n}-{secs}")));
    std::fs::create_dir_all(&root)?;
    let root = std::path::absolute(&root)?;
    let prefix = b.prefix.clone().unwrap_or_else(|| format!("bench-{}", std::process::id()));
    let motors: Vec<Motor> = (0..n)
        .map(|k| {
            let instance = format!("{prefix}-m{k}");
            let state_dir = root.join(&instance);
            Motor { port: state_dir.join("tty").display().to_string(), instance, state_dir }
        })
        .collect();
    let file = runtime::config::load_for(&motors[0].instance, b.config.as_deref())?;
    let opts = FleetOptions {
        motors,
        config: b.config.as_ref().map(std::path::absolute).transpose()?,
        storage: file.storage()?,
        lossless: false,
        duration: Some(b.duration_s),
        sim: Some(SimBoards {
            scenario: b.scenario.clone(),
            seed: acquisition::sim::BoardSimConfig::default().seed,
        }),
        bin_dir: b.bin_dir.as_ref().map(std::path::absolute).transpose()?,
        warmup_s: b.warmup_s,
        period_ms: file.period_ms()?,
        report_every_s: 0,
    };
    Ok((root, opts))
}

/// The sums over every motor of the report.
#[derive(Debug)]
struct Totals {
    e2e: Histogram<u64>,
    frames: u64,
    cpu_ns: [u64; 4],
    switches: [u64; 4],
    rss: u64,
    misses: u64,
    window_s: f64,
}

/// The benchmark's report: per motor and overall.
pub fn format_bench(results: &[MotorResult], period_ms: u8) -> String {
    let mut out = String::new();
    let _ = writeln!(
        out,
        "{:<14} {:>7} {:>8} {:>8} {:>8} {:>7} | {:>24} | {:>24} | {:>8}",
        "motor",
        "frames",
        "e2e p50",
        "p99",
        "max [ms]",
        "misses",
        "CPU µs/frame acq est cls",
        "wake-ups/frame acq est cls",
        "RSS MiB"
    );
    let mut t = Totals {
        e2e: Histogram::<u64>::new_with_bounds(1, 60_000_000_000, 3).expect("bounds"),
        frames: 0,
        cpu_ns: [0; 4],
        switches: [0; 4],
        rss: 0,
        misses: 0,
        window_s: 0.0,
    };
    for r in results {
        out += &motor_row(r, &mut t);
    }
    out += &overall(results, &t, period_ms);
    out
}

/// One motor's row; adds it to the totals.
fn motor_row(r: &MotorResult, t: &mut Totals) -> String {
    let u = |name: &str| r.usage.iter().find(|(n, _)| *n == name).and_then(|(_, u)| *u);
    let per = |v: u64| if r.frames == 0 { f64::NAN } else { v as f64 / r.frames as f64 };
    let fdi = &NAMES[..3];
    let cpu: Vec<String> = fdi
        .iter()
        .map(|n| u(n).map_or("-".into(), |u| format!("{:.1}", per(u.cpu_ns) / 1e3)))
        .collect();
    let sw: Vec<String> = fdi
        .iter()
        .map(|n| u(n).map_or("-".into(), |u| format!("{:.2}", per(u.switches))))
        .collect();
    let rss: u64 = fdi.iter().filter_map(|n| u(n)).map(|u| u.rss).sum();
    for (i, n) in NAMES.iter().enumerate() {
        if let Some(u) = u(n) {
            t.cpu_ns[i] += u.cpu_ns;
            t.switches[i] += u.switches;
        }
    }
    t.rss += rss;
    t.frames += r.frames;
    t.window_s = t.window_s.max(r.window_s);
    t.misses += r.misses;
    let e2e = r.e2e.as_ref().filter(|h| !h.is_empty());
    let ms = |v: Option<u64>| v.map_or("-".to_owned(), |v| format!("{:.3}", v as f64 / 1e6));
    if let Some(h) = &r.e2e {
        let _ = t.e2e.add(h);
    }
    format!(
        "{:<14} {:>7} {:>8} {:>8} {:>8} {:>7} | {:>7} {:>7} {:>8} | {:>7} {:>7} {:>8} | {:>8.1}\n",
        r.instance,
        r.frames,
        ms(e2e.map(|h| h.value_at_quantile(0.5))),
        ms(e2e.map(|h| h.value_at_quantile(0.99))),
        ms(e2e.map(Histogram::max)),
        r.misses,
        cpu[0],
        cpu[1],
        cpu[2],
        sw[0],
        sw[1],
        sw[2],
        rss as f64 / 1048576.0
    )
}

/// The lines over all motors: end to end, CPU and wake-ups per frame, cores and memory.
fn overall(results: &[MotorResult], t: &Totals, period_ms: u8) -> String {
    let mut out = String::new();
    let per = |v: u64| if t.frames == 0 { f64::NAN } else { v as f64 / t.frames as f64 };
    let (all, window) = (&t.e2e, t.window_s);
    let _ = writeln!(out);
    let _ = writeln!(
        out,
        "{} motors, {:.0} s measured, {} frames; end to end (sample → diagnosis published, budget {period_ms} ms): p50 {:.3} ms, p99 {:.3} ms, p99.9 {:.3} ms, max {:.3} ms; later than the budget: {}",
        results.len(),
        window,
        t.frames,
        all.value_at_quantile(0.5) as f64 / 1e6,
        all.value_at_quantile(0.99) as f64 / 1e6,
        all.value_at_quantile(0.999) as f64 / 1e6,
        all.max() as f64 / 1e6,
        t.misses
    );
    let (cpu, sw) = (&t.cpu_ns, &t.switches);
    let fdi_cpu: u64 = cpu[..3].iter().sum();
    let _ = writeln!(
        out,
        "CPU per frame: acquisition {:.1} µs, estimator {:.1} µs, classifier {:.1} µs, the three {:.1} µs (board-sim {:.1} µs); wake-ups per frame: {:.2}, {:.2}, {:.2} (board-sim {:.2})",
        per(cpu[0]) / 1e3,
        per(cpu[1]) / 1e3,
        per(cpu[2]) / 1e3,
        per(fdi_cpu) / 1e3,
        per(cpu[3]) / 1e3,
        per(sw[0]),
        per(sw[1]),
        per(sw[2]),
        per(sw[3])
    );
    if results.iter().any(|r| r.frames_estimated) {
        let _ = writeln!(
            out,
            "(frames of a motor without summaries are its window over the period: those binaries publish no fdi/<instance>/stats)"
        );
    }
    if window > 0.0 {
        let _ = writeln!(
            out,
            "CPU of the FDI processes: {:.3} cores ({:.1} % of one); with the board-sims {:.3} cores; FDI memory {:.1} MiB resident",
            fdi_cpu as f64 / 1e9 / window,
            fdi_cpu as f64 / 1e9 / window * 100.0,
            cpu.iter().sum::<u64>() as f64 / 1e9 / window,
            t.rss as f64 / 1048576.0
        );
    }
    out
}

/// The floor's line: what its three stages cost per frame over the same
/// window, and the pipeline's cost per frame as a multiple of it.
pub fn format_floor(results: &[MotorResult], floor: &[Option<Usage>], period_ms: u8) -> String {
    let window_s = results.iter().map(|r| r.window_s).fold(0.0, f64::max);
    let floor_frames = window_s * 1e3 / f64::from(period_ms);
    let stages: Option<Vec<Usage>> = floor.iter().copied().collect();
    let Some(stages) = stages.filter(|s| s.len() == 3 && floor_frames >= 1.0) else {
        return "floor: not measured (a stage did not run through the window)\n".to_owned();
    };
    let per = |v: u64| v as f64 / floor_frames;
    let floor_ns: f64 = stages.iter().map(|u| per(u.cpu_ns)).sum();
    let frames: u64 = results.iter().map(|r| r.frames).sum();
    let fdi = &NAMES[..3];
    let pipeline_ns: u64 = results
        .iter()
        .flat_map(|r| r.usage.iter().filter(|(n, _)| fdi.contains(n)))
        .filter_map(|(_, u)| u.map(|u| u.cpu_ns))
        .sum();
    let pipeline = if frames == 0 { f64::NAN } else { pipeline_ns as f64 / frames as f64 };
    format!(
        "floor (three processes that only wake each other once per frame, beside the run): {:.1} + {:.1} + {:.1} = {:.1} µs CPU per frame, {:.2} / {:.2} / {:.2} wake-ups; the three FDI processes: {:.1} µs per frame = {:.2} × the floor\n",
        per(stages[0].cpu_ns) / 1e3,
        per(stages[1].cpu_ns) / 1e3,
        per(stages[2].cpu_ns) / 1e3,
        floor_ns / 1e3,
        per(stages[0].switches),
        per(stages[1].switches),
        per(stages[2].switches),
        pipeline / 1e3,
        pipeline / floor_ns
    )
}
