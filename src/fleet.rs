//! Many motors on one PC: one instance per motor, each its own three
//! processes (and, in the benchmark, its own board-sim), supervised
//! together. `fdi run --config plant.toml` runs the `[[motor]]` tables of a
//! plant file; `fdi bench latency --motors N` runs N simulated motors in
//! real time and measures what each process costs per frame.
//!
//! The launcher reads no frame: each instance's classifier publishes its
//! summary once a second (`fdi/<instance>/stats`, [`shared::Stats`]) and
//! writes the latency histograms (`latency.hlog`) in the instance's state
//! directory, and that is all the launcher looks at. Its own loop wakes on
//! an absolute 250 ms schedule to supervise.

use std::fmt::Write as _;
use std::path::{Path, PathBuf};
use std::time::Duration;

use hdrhistogram::Histogram;
use runtime::args::{
    self, AcquisitionArgs, BoardSimArgs, ClassifierArgs, Common, EstimatorArgs, PlantLinkArgs,
};
use runtime::{InstanceLock, StorageConfig};
use shared::{Inlet, Stats, monotonic_ns, shutdown, topic};

use crate::procs::{LogSpec, Proc, Stdout, Usage, binaries_dir, stop_all};
use crate::supervise::{Event, Member, OnExit, Supervisor};

/// One motor of a fleet.
#[derive(Debug, Clone, PartialEq)]
pub struct Motor {
    /// Instance name.
    pub instance: String,
    /// Its serial device. In the benchmark, board-sim's link (made by it).
    pub port: String,
    /// Its state directory.
    pub state_dir: PathBuf,
}

/// The board-sims of a benchmark: one per motor, in real time.
#[derive(Debug, Clone, PartialEq)]
pub struct SimBoards {
    /// Scenario of every board.
    pub scenario: String,
    /// Seed of the first board; motor k has seed + k.
    pub seed: u64,
}

/// A fleet run.
#[derive(Debug, Clone)]
pub struct FleetOptions {
    /// The motors.
    pub motors: Vec<Motor>,
    /// Config (plant) file handed to every process.
    pub config: Option<PathBuf>,
    /// `[storage]` for the process logs.
    pub storage: StorageConfig,
    /// Back-pressure all along each pipeline (a board-sim --fast per port).
    pub lossless: bool,
    /// Stop after this many seconds; by default at Ctrl-C.
    pub duration: Option<f64>,
    /// Simulated boards (the benchmark); `None`: the ports are real.
    pub sim: Option<SimBoards>,
    /// Where the process binaries are; by default beside the launcher.
    pub bin_dir: Option<PathBuf>,
    /// Seconds after the start that the benchmark does not measure.
    pub warmup_s: f64,
    /// Frame period (ms).
    pub period_ms: u8,
    /// Print a line per motor every this many seconds (0: never).
    pub report_every_s: u64,
}

/// One motor's processes and what it reported.
#[derive(Debug)]
struct Instance {
    motor: Motor,
    /// board-sim first in a benchmark; classifier, estimator, acquisition.
    sup: Supervisor<Proc>,
    stats: Inlet<Stats>,
    last: Option<Stats>,
    /// At the start and the end of the measured window: when (launcher's
    /// clock), the last summary then, and the processes' use.
    window: [Option<Snapshot>; 2],
    _lock: InstanceLock,
}

/// One instance at one instant of the benchmark.
#[derive(Debug, Clone)]
struct Snapshot {
    t_ns: u64,
    stats: Option<Stats>,
    usage: Vec<Option<Usage>>,
}

/// What a fleet run measured, per motor.
#[derive(Debug, Clone)]
pub struct MotorResult {
    /// Instance name.
    pub instance: String,
    /// The last summary its classifier published.
    pub last: Option<Stats>,
    /// End to end (sample → diagnosis published) over the measured window,
    /// from its `latency.hlog`.
    pub e2e: Option<Histogram<u64>>,
    /// Frames diagnosed in the measured window.
    pub frames: u64,
    /// Diagnoses later than the frame period in the measured window (the
    /// whole run's if the window has no summary at its start).
    pub misses: u64,
    /// Whether `frames` is the window over the period (binaries that
    /// publish no summary, e.g. an older build under `--bin-dir`) rather
    /// than counted.
    pub frames_estimated: bool,
    /// Length of the measured window (s).
    pub window_s: f64,
    /// Per process (name, use over the window); `None` if it was not running.
    pub usage: Vec<(&'static str, Option<Usage>)>,
    /// Restarts per process.
    pub restarts: Vec<(&'static str, u32)>,
}

/// The order processes stop in, group by group: acquisition first (it
/// returns the token), then the rest, all motors together; the plant link
/// last, after it has the final diagnosis.
pub const STOP_ORDER: [&[&str]; 3] =
    [&["acquisition"], &["estimator", "classifier"], &["board-sim", "plant-link"]];

fn log_spec(dir: &Path, name: &str, storage: StorageConfig) -> LogSpec {
    LogSpec { path: dir.join(format!("{name}.log")), storage, state_dir: dir.to_owned() }
}

/// Prints what happened to an instance's processes, one line each.
fn say(instance: &str, events: &mut Vec<Event>) {
    for e in events.drain(..) {
        eprintln!("fdi: {instance}: {e}");
    }
}

impl Instance {
    fn start(
        motor: Motor,
        opts: &FleetOptions,
        bins: &Path,
        node: &iceoryx2::node::Node<iceoryx2::prelude::ipc::Service>,
        index: u64,
    ) -> anyhow::Result<Self> {
        let lock = InstanceLock::acquire(&motor.instance, "fdi")?;
        let mut kinds = vec!["acquisition", "estimator", "classifier"];
        if opts.sim.is_some() {
            kinds.push("board-sim");
        }
        // The plant link runs where the motor's configuration names a broker.
        let plant_link = runtime::config::load_for(&motor.instance, opts.config.as_deref())?
            .has_key("mqtt", "host");
        if plant_link {
            kinds.push("plant-link");
        }
        for kind in kinds {
            if let Some(holder) = InstanceLock::holder(&motor.instance, kind) {
                anyhow::bail!(
                    "instance {} is already running: {holder} holds {}; stop it first",
                    motor.instance,
                    runtime::lock::lock_path(&motor.instance, kind).display()
                );
            }
        }
        std::fs::create_dir_all(&motor.state_dir)?;
        let stats = Inlet::open(node, &motor.instance, topic::STATS)?;
        let mut members = Vec::with_capacity(4);
        let dir = &motor.state_dir;
        if let Some(sim) = &opts.sim {
            let a = BoardSimArgs {
                link: Some(PathBuf::from(&motor.port)),
                fast: opts.lossless,
                scenario: sim.scenario.clone(),
                seed: sim.seed + index,
                instance: motor.instance.clone(),
                no_truth: true,
                // The scenario must outlast the benchmark.
                duration: opts.duration.map(|d| d + 60.0),
                ..BoardSimArgs::default()
            };
            let p = Proc::prepare_typed(
                bins,
                &a,
                Stdout::Piped,
                log_spec(dir, "board-sim", opts.storage),
            );
            members.push(Member::new(p).on_exit(OnExit::Leave).ready_line("ready"));
        }
        let common = Common {
            instance: motor.instance.clone(),
            config: opts.config.clone(),
            state_dir: Some(dir.clone()),
            lossless: opts.lossless,
        };
        let log = |name| log_spec(dir, name, opts.storage);
        let a = ClassifierArgs {
            common: common.clone(),
            screen: Some(args::Screen::Off),
            ..ClassifierArgs::default()
        };
        members.push(Member::new(Proc::prepare_typed(bins, &a, Stdout::Null, log("classifier"))));
        let a = EstimatorArgs { common: common.clone(), ..EstimatorArgs::default() };
        members.push(Member::new(Proc::prepare_typed(bins, &a, Stdout::Null, log("estimator"))));
        let common_link = common.clone();
        let a = AcquisitionArgs {
            common,
            port: Some(motor.port.clone()),
            wait_subscribers: usize::from(opts.lossless),
            ..AcquisitionArgs::default()
        };
        let p = Proc::prepare_typed(bins, &a, Stdout::Null, log("acquisition"));
        members.push(Member::new(p).needs(&motor.port));
        if plant_link {
            let a = PlantLinkArgs { common: common_link };
            members.push(Member::new(Proc::prepare_typed(
                bins,
                &a,
                Stdout::Null,
                log("plant-link"),
            )));
        }
        let mut sup = Supervisor::new(members);
        let mut events = Vec::new();
        let started = sup.start(monotonic_ns(), Path::exists, &mut events);
        say(&motor.instance, &mut events);
        started?;
        Ok(Self { motor, sup, stats, last: None, window: [None, None], _lock: lock })
    }

    fn take_stats(&mut self) {
        while let Ok(Some(s)) = self.stats.receive() {
            self.last = Some(*s);
        }
    }

    fn usage(&self) -> Vec<Option<Usage>> {
        self.sup.members().iter().map(|m| m.child.pid().and_then(Usage::of)).collect()
    }
}

/// Runs the fleet until Ctrl-C or `duration`; returns what each motor did.
pub fn run(opts: &FleetOptions) -> anyhow::Result<Vec<MotorResult>> {
    anyhow::ensure!(!opts.motors.is_empty(), "no motor to run: the plant file lists no [[motor]]");
    let mut needed = vec!["acquisition", "estimator", "classifier"];
    if opts.sim.is_some() {
        needed.push("board-sim");
    }
    for m in &opts.motors {
        if runtime::config::load_for(&m.instance, opts.config.as_deref())?.has_key("mqtt", "host") {
            needed.push("plant-link");
            break;
        }
    }
    let bins = match &opts.bin_dir {
        Some(d) => d.clone(),
        None => binaries_dir(&needed)?,
    };
    let node = shared::ipc::node("fdi-fleet")?;
    let mut fleet = Vec::with_capacity(opts.motors.len());
    for (k, m) in opts.motors.iter().enumerate() {
        let inst = Instance::start(m.clone(), opts, &bins, &node, k as u64)?;
        fleet.push(inst);
    }
    eprintln!(
        "fdi: {} motors running: {}",
        fleet.len(),
        fleet.iter().map(|i| i.motor.instance.as_str()).collect::<Vec<_>>().join(", ")
    );
    let start = monotonic_ns();
    let tick = 250_000_000;
    let mut next = start;
    let warmup_ns = (opts.warmup_s.max(0.0) * 1e9) as u64;
    let mut measuring = false;
    let mut next_report = start + opts.report_every_s * 1_000_000_000;
    let mut events = Vec::new();
    while !shutdown::requested() {
        next += tick;
        let _ = shared::sleep_until_ns(next);
        let now = monotonic_ns();
        for inst in &mut fleet {
            inst.sup.tick(now, Path::exists, &mut events);
            say(&inst.motor.instance, &mut events);
            inst.take_stats();
        }
        // The window opens at the first tick after the warm-up where every
        // motor has reported, so that its frame count has a start (or 5 s
        // later without: binaries that publish no summary).
        let all_reported = fleet.iter().all(|i| i.last.is_some());
        if !measuring
            && now - start >= warmup_ns
            && (all_reported || now - start >= warmup_ns + 5_000_000_000)
        {
            for inst in &mut fleet {
                inst.window[0] =
                    Some(Snapshot { t_ns: now, stats: inst.last, usage: inst.usage() });
            }
            measuring = true;
        }
        if opts.report_every_s > 0 && now >= next_report {
            next_report += opts.report_every_s * 1_000_000_000;
            for inst in &fleet {
                eprintln!("{}", status_line(&inst.motor.instance, inst.last.as_ref(), now));
            }
        }
        if opts.duration.is_some_and(|d| (now - start) as f64 / 1e9 >= d) {
            break;
        }
    }
    let now = monotonic_ns();
    for inst in &mut fleet {
        inst.take_stats();
        if measuring {
            inst.window[1] = Some(Snapshot { t_ns: now, stats: inst.last, usage: inst.usage() });
        }
    }
    // Acquisition first (it returns the token), then the rest, all motors together.
    for group in STOP_ORDER {
        let mut procs: Vec<&mut Proc> = fleet
            .iter_mut()
            .flat_map(|inst| inst.sup.members_mut())
            .map(|m| &mut m.child)
            .filter(|p| group.contains(&p.name))
            .collect();
        stop_all(&mut procs, Duration::from_secs(5));
    }
    let mut results = Vec::with_capacity(fleet.len());
    for inst in &fleet {
        let names: Vec<&'static str> = inst.sup.members().iter().map(|m| m.child.name).collect();
        let misses = match &inst.window {
            [Some(Snapshot { stats: Some(s0), .. }), Some(Snapshot { stats: Some(s1), .. })]
                if s0.started_ns == s1.started_ns =>
            {
                s1.deadline_misses.saturating_sub(s0.deadline_misses)
            }
            _ => inst.last.map_or(0, |s| s.deadline_misses),
        };
        let (frames, frames_estimated, window_s, usage, e2e) = match &inst.window {
            [Some(a), Some(b)] => {
                let usage = names
                    .iter()
                    .zip(a.usage.iter().zip(&b.usage))
                    .map(|(n, (x, y))| (*n, x.zip(*y).map(|(x, y)| y.since(&x))))
                    .collect();
                let window_s = b.t_ns.saturating_sub(a.t_ns) as f64 / 1e9;
                match (a.stats, b.stats) {
                    (Some(s0), Some(s1)) if s0.started_ns == s1.started_ns => {
                        let e2e = read_e2e(&inst.motor.state_dir.join("latency.hlog"), &s0, &s1);
                        (s1.diagnoses.saturating_sub(s0.diagnoses), false, window_s, usage, e2e)
                    }
                    _ => {
                        let frames = (window_s * 1e3 / f64::from(opts.period_ms)) as u64;
                        (frames, true, window_s, usage, None)
                    }
                }
            }
            _ => (0, true, 0.0, names.iter().map(|n| (*n, None)).collect(), None),
        };
        results.push(MotorResult {
            instance: inst.motor.instance.clone(),
            last: inst.last,
            e2e,
            frames,
            misses,
            frames_estimated,
            window_s,
            usage,
            restarts: inst.sup.restarts(),
        });
    }
    Ok(results)
}

/// One line about a motor: class, state, R̂, link, latency.
pub fn status_line(instance: &str, s: Option<&Stats>, now_ns: u64) -> String {
    let Some(s) = s else {
        return format!("{instance}: no summary yet (classifier starting)");
    };
    format!(
        "{instance}: state {} class {} p {:.3} R {:.3} ohm; link {} frames {} misses {}; e2e p99 {:.2} ms; {:.0} s ago",
        s.state().as_str(),
        s.reported_class,
        s.posterior,
        s.motor.r_ohm,
        if s.link.connected != 0 { "up" } else { "down" },
        s.link.frames_good,
        s.link.deadline_misses,
        s.e2e_total.p99_ns as f64 / 1e6,
        now_ns.saturating_sub(s.t_ns) as f64 / 1e9
    )
}

/// The end-to-end histogram of `hlog` over the intervals that began in
/// between the summaries `s0` and `s1`; `None` if the file cannot be read.
///
/// The classifier starts the log at its own start and times intervals
/// from it; a Stats carries both clocks (`started_ns`, `t_ns`), so the
/// window is taken relative to the classifier's start.
fn read_e2e(hlog: &Path, s0: &Stats, s1: &Stats) -> Option<Histogram<u64>> {
    if s0.started_ns != s1.started_ns {
        // The classifier restarted in the window: its log is another file.
        return None;
    }
    let from = Duration::from_nanos(s0.t_ns.saturating_sub(s0.started_ns));
    let to = Duration::from_nanos(s1.t_ns.saturating_sub(s1.started_ns));
    crate::hlog::read_tag(hlog, "end-to-end", from, to)
}

/// The benchmark's report: per motor and overall.
pub fn format_bench(results: &[MotorResult], period_ms: u8) -> String {
    let mut out = String::new();
    let names = ["acquisition", "estimator", "classifier", "board-sim"];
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
    let mut all = Histogram::<u64>::new_with_bounds(1, 60_000_000_000, 3).expect("bounds");
    let mut tot_frames = 0u64;
    let mut tot_cpu = [0u64; 4];
    let mut tot_sw = [0u64; 4];
    let mut tot_rss = 0u64;
    let mut tot_misses = 0u64;
    let mut window = 0f64;
    for r in results {
        let u = |name: &str| r.usage.iter().find(|(n, _)| *n == name).and_then(|(_, u)| *u);
        let per = |v: u64| if r.frames == 0 { f64::NAN } else { v as f64 / r.frames as f64 };
        let cpu: Vec<String> = names[..3]
            .iter()
            .map(|n| u(n).map_or("-".into(), |u| format!("{:.1}", per(u.cpu_ns) / 1e3)))
            .collect();
        let sw: Vec<String> = names[..3]
            .iter()
            .map(|n| u(n).map_or("-".into(), |u| format!("{:.2}", per(u.switches))))
            .collect();
        let rss: u64 = names[..3].iter().filter_map(|n| u(n)).map(|u| u.rss).sum();
        for (i, n) in names.iter().enumerate() {
            if let Some(u) = u(n) {
                tot_cpu[i] += u.cpu_ns;
                tot_sw[i] += u.switches;
            }
        }
        tot_rss += rss;
        tot_frames += r.frames;
        window = window.max(r.window_s);
        let misses = r.misses;
        tot_misses += misses;
        let q = |p: f64| {
            r.e2e
                .as_ref()
                .filter(|h| !h.is_empty())
                .map_or("-".to_owned(), |h| format!("{:.3}", h.value_at_quantile(p) as f64 / 1e6))
        };
        let max = r
            .e2e
            .as_ref()
            .filter(|h| !h.is_empty())
            .map_or("-".to_owned(), |h| format!("{:.3}", h.max() as f64 / 1e6));
        if let Some(h) = &r.e2e {
            let _ = all.add(h);
        }
        let _ = writeln!(
            out,
            "{:<14} {:>7} {:>8} {:>8} {:>8} {:>7} | {:>7} {:>7} {:>8} | {:>7} {:>7} {:>8} | {:>8.1}",
            r.instance,
            r.frames,
            q(0.5),
            q(0.99),
            max,
            misses,
            cpu[0],
            cpu[1],
            cpu[2],
            sw[0],
            sw[1],
            sw[2],
            rss as f64 / 1048576.0
        );
    }
    let per = |v: u64| if tot_frames == 0 { f64::NAN } else { v as f64 / tot_frames as f64 };
    let _ = writeln!(out);
    let _ = writeln!(
        out,
        "{} motors, {:.0} s measured, {} frames; end to end (sample → diagnosis published, budget {period_ms} ms): p50 {:.3} ms, p99 {:.3} ms, p99.9 {:.3} ms, max {:.3} ms; later than the budget: {}",
        results.len(),
        window,
        tot_frames,
        all.value_at_quantile(0.5) as f64 / 1e6,
        all.value_at_quantile(0.99) as f64 / 1e6,
        all.value_at_quantile(0.999) as f64 / 1e6,
        all.max() as f64 / 1e6,
        tot_misses
    );
    let fdi_cpu: u64 = tot_cpu[..3].iter().sum();
    let _ = writeln!(
        out,
        "CPU per frame: acquisition {:.1} µs, estimator {:.1} µs, classifier {:.1} µs, the three {:.1} µs (board-sim {:.1} µs); wake-ups per frame: {:.2}, {:.2}, {:.2} (board-sim {:.2})",
        per(tot_cpu[0]) / 1e3,
        per(tot_cpu[1]) / 1e3,
        per(tot_cpu[2]) / 1e3,
        per(fdi_cpu) / 1e3,
        per(tot_cpu[3]) / 1e3,
        per(tot_sw[0]),
        per(tot_sw[1]),
        per(tot_sw[2]),
        per(tot_sw[3])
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
            tot_cpu.iter().sum::<u64>() as f64 / 1e9 / window,
            tot_rss as f64 / 1048576.0
        );
    }
    out
}
