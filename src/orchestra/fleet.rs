//! Many motors on one PC: one instance per motor, each its own [`Plan`]
//! (acquisition, estimator, classifier, plant-link when its configuration
//! names a broker, and in the benchmark its own board-sim), supervised
//! together. `fdi run --config plant.toml` runs the `[[motor]]` tables of a
//! plant file (`plant`); `fdi bench latency --motors N` runs N
//! simulated motors in real time and measures what each process costs per
//! frame.
//!
//! The launcher reads no frame: each instance's classifier publishes its
//! summary once a second (`fdi/<instance>/stats`, [`shared::Stats`]) and
//! writes the latency histograms (`latency.hlog`) in the instance's state
//! directory, and that is all the launcher looks at. Its own loop wakes on
//! an absolute 250 ms schedule to supervise.

use std::path::{Path, PathBuf};
use std::time::Duration;

use hdrhistogram::Histogram;
use runtime::StorageConfig;
use runtime::args::BoardSimArgs;
use shared::{Inlet, Stats, monotonic_ns, shutdown, topic};

use super::instance::{Claim, Instance, stop_all};
use super::plan::{Board, Plan, Spec, in_stop_order};
use super::procs::{Usage, binaries_dir};
use super::run::Node;
use super::supervise::{Event, OnExit};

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
    /// Scenario of every board; by default board-sim's (`[board_sim]`).
    pub scenario: Option<String>,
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

impl FleetOptions {
    /// The spec of motor number `index`: its processes restarted when they
    /// exit, its classifier without a screen, its frames not recorded.
    fn spec(&self, motor: &Motor, index: u64) -> Spec {
        let board = self.sim.as_ref().map(|sim| Board {
            args: BoardSimArgs {
                link: Some(PathBuf::from(&motor.port)),
                fast: self.lossless,
                scenario: sim.scenario.clone(),
                seed: Some(sim.seed + index),
                instance: motor.instance.clone(),
                no_truth: true,
                // The scenario must outlast the benchmark.
                duration: self.duration.map(|d| d + 60.0),
                ..BoardSimArgs::default()
            },
            on_exit: OnExit::Leave,
        });
        Spec {
            config: self.config.clone(),
            storage: self.storage,
            board,
            lossless: self.lossless,
            ..Spec::new(&motor.instance, &motor.state_dir, &motor.port)
        }
    }
}

/// One motor's instance and what it reported.
#[derive(Debug)]
struct MotorRun {
    inst: Instance,
    stats: Inlet<Stats>,
    last: Option<Stats>,
    /// At the start and the end of the measured window: when (launcher's
    /// clock), the last summary then, and the processes' use.
    window: [Option<Snapshot>; 2],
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

/// Prints what happened to an instance's processes, one line each.
fn say(instance: &str, events: &mut Vec<Event>) {
    for e in events.drain(..) {
        eprintln!("fdi: {instance}: {e}");
    }
}

impl MotorRun {
    fn start(plan: Plan, bins: &Path, node: &Node) -> anyhow::Result<Self> {
        let claim = Claim::new(plan, "stop it first")?;
        let name = claim.plan().instance.clone();
        let stats = Inlet::open(node, &name, topic::STATS)?;
        let mut events = Vec::new();
        let started = claim.start(bins, monotonic_ns(), &mut events);
        say(&name, &mut events);
        Ok(Self { inst: started?, stats, last: None, window: [None, None] })
    }

    fn take_stats(&mut self) {
        while let Ok(Some(s)) = self.stats.receive() {
            self.last = Some(*s);
        }
    }

    fn snapshot(&self, t_ns: u64) -> Snapshot {
        let usage = self.inst.procs().map(|p| p.pid().and_then(Usage::of)).collect();
        Snapshot { t_ns, stats: self.last, usage }
    }

    /// What it did over the measured window.
    fn result(&self, period_ms: u8) -> MotorResult {
        let names: Vec<&'static str> = self.inst.procs().map(|p| p.name).collect();
        let misses = match &self.window {
            [Some(Snapshot { stats: Some(s0), .. }), Some(Snapshot { stats: Some(s1), .. })]
                if s0.started_ns == s1.started_ns =>
            {
                s1.deadline_misses.saturating_sub(s0.deadline_misses)
            }
            _ => self.last.map_or(0, |s| s.deadline_misses),
        };
        let (frames, frames_estimated, window_s, usage, e2e) = match &self.window {
            [Some(a), Some(b)] => {
                let usage = names
                    .iter()
                    .zip(a.usage.iter().zip(&b.usage))
                    .map(|(n, (x, y))| (*n, x.zip(*y).map(|(x, y)| y.since(&x))))
                    .collect();
                let window_s = b.t_ns.saturating_sub(a.t_ns) as f64 / 1e9;
                match (a.stats, b.stats) {
                    (Some(s0), Some(s1)) if s0.started_ns == s1.started_ns => {
                        let e2e = read_e2e(&self.inst.state_dir().join("latency.hlog"), &s0, &s1);
                        (s1.diagnoses.saturating_sub(s0.diagnoses), false, window_s, usage, e2e)
                    }
                    _ => {
                        let frames = (window_s * 1e3 / f64::from(period_ms)) as u64;
                        (frames, true, window_s, usage, None)
                    }
                }
            }
            _ => (0, true, 0.0, names.iter().map(|n| (*n, None)).collect(), None),
        };
        MotorResult {
            instance: self.inst.name().to_owned(),
            last: self.last,
            e2e,
            frames,
            misses,
            frames_estimated,
            window_s,
            usage,
            restarts: self.inst.restarts(),
        }
    }
}

/// The fleet while it runs: a state machine over its motors, stepped on
/// the launcher's absolute tick ([`Fleet::step`]).
#[derive(Debug)]
struct Fleet<'a> {
    opts: &'a FleetOptions,
    motors: Vec<MotorRun>,
    /// Other processes measured over the same window (the wake-up floor).
    others: &'a [u32],
    /// Their use at the window's start.
    others_start: Vec<Option<Usage>>,
    /// Their use over the window, once it closed.
    others_used: Vec<Option<Usage>>,
    start_ns: u64,
    measuring: bool,
    next_report_ns: u64,
    events: Vec<Event>,
}

impl<'a> Fleet<'a> {
    /// Plans every motor, then takes and starts them one after the other.
    fn start(opts: &'a FleetOptions, others: &'a [u32]) -> anyhow::Result<Self> {
        let mut plans = Vec::with_capacity(opts.motors.len());
        for (k, m) in opts.motors.iter().enumerate() {
            let file = runtime::config::load_for(&m.instance, opts.config.as_deref())?;
            let plan = Plan::new(&opts.spec(m, k as u64), &file);
            plan.check(&file).map_err(|e| anyhow::anyhow!("motor {}: {e}", m.instance))?;
            plans.push(plan);
        }
        let bins = match &opts.bin_dir {
            Some(d) => d.clone(),
            None => {
                let names: Vec<&str> = plans.iter().flat_map(Plan::names).collect();
                binaries_dir(&in_stop_order(&names))?
            }
        };
        let node = shared::ipc::node("fdi-fleet")?;
        let mut motors = Vec::with_capacity(plans.len());
        for plan in plans {
            motors.push(MotorRun::start(plan, &bins, &node)?);
        }
        eprintln!(
            "fdi: {} motors running: {}",
            motors.len(),
            motors.iter().map(|m| m.inst.name()).collect::<Vec<_>>().join(", ")
        );
        let start_ns = monotonic_ns();
        Ok(Self {
            opts,
            motors,
            others,
            others_start: Vec::new(),
            others_used: Vec::new(),
            start_ns,
            measuring: false,
            next_report_ns: start_ns + opts.report_every_s * 1_000_000_000,
            events: Vec::new(),
        })
    }

    /// One tick at `now`: supervise every motor, take its summaries, open
    /// the measured window when due, print the report lines when due.
    fn step(&mut self, now: u64) {
        for m in &mut self.motors {
            m.inst.tick(now, &mut self.events);
            say(m.inst.name(), &mut self.events);
            m.take_stats();
        }
        // The window opens at the first tick after the warm-up where every
        // motor has reported, so that its frame count has a start (or 5 s
        // later without: binaries that publish no summary).
        let warmup_ns = (self.opts.warmup_s.max(0.0) * 1e9) as u64;
        let since = now - self.start_ns;
        let all_reported = self.motors.iter().all(|m| m.last.is_some());
        if !self.measuring
            && since >= warmup_ns
            && (all_reported || since >= warmup_ns + 5_000_000_000)
        {
            for m in &mut self.motors {
                m.window[0] = Some(m.snapshot(now));
            }
            self.others_start = self.others.iter().map(|&p| Usage::of(p)).collect();
            self.measuring = true;
        }
        let every = self.opts.report_every_s;
        if every > 0 && now >= self.next_report_ns {
            self.next_report_ns += every * 1_000_000_000;
            for m in &self.motors {
                eprintln!("{}", status_line(m.inst.name(), m.last.as_ref(), now));
            }
        }
    }

    /// Closes the window, stops every motor's processes (acquisition
    /// first, all motors together) and returns what each did.
    fn finish(&mut self) -> Vec<MotorResult> {
        let now = monotonic_ns();
        for m in &mut self.motors {
            m.take_stats();
            if self.measuring {
                m.window[1] = Some(m.snapshot(now));
            }
        }
        if self.measuring {
            self.others_used = self
                .others
                .iter()
                .zip(&self.others_start)
                .map(|(&p, a)| Some(Usage::of(p)?.since(a.as_ref()?)))
                .collect();
        }
        stop_all(self.motors.iter_mut().map(|m| &mut m.inst));
        self.motors.iter().map(|m| m.result(self.opts.period_ms)).collect()
    }
}

/// Runs the fleet until Ctrl-C or `duration`; returns what each motor did.
pub fn run(opts: &FleetOptions) -> anyhow::Result<Vec<MotorResult>> {
    Ok(run_beside(opts, &[])?.0)
}

/// As [`run`], and measures the processes `others` over the same window as
/// the motors (their use, in their order; `None` for one that was not
/// running): what `fdi bench latency` compares the pipeline with.
pub fn run_beside(
    opts: &FleetOptions,
    others: &[u32],
) -> anyhow::Result<(Vec<MotorResult>, Vec<Option<Usage>>)> {
    anyhow::ensure!(!opts.motors.is_empty(), "no motor to run: the plant file lists no [[motor]]");
    let mut fleet = Fleet::start(opts, others)?;
    let tick = 250_000_000;
    let mut next = fleet.start_ns;
    while !shutdown::requested() {
        next += tick;
        let _ = shared::sleep_until_ns(next);
        let now = monotonic_ns();
        fleet.step(now);
        if opts.duration.is_some_and(|d| (now - fleet.start_ns) as f64 / 1e9 >= d) {
            break;
        }
    }
    let motors = fleet.finish();
    Ok((motors, fleet.others_used))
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
