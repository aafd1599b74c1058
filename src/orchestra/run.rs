//! One instance from its start to its end: `fdi run --port`, and the lab's
//! runs on board-sim (the demo, the benchmarks).
//!
//! [`Run`] is a state machine: [`Run::start`] (the [`Plan`], the instance
//! taken, the launcher's subscriptions, the processes started), then
//! [`Run::step`] until the end rule says the run ends, then [`Run::stop`],
//! which stops the processes and returns what happened ([`Outcome`]); the
//! summary is formatted from that afterwards (`report` for a real
//! port, `lab::demo` in simulation). `fdi run` supervises its processes:
//! one that exits is started again with backoff.
//!
//! Besides the classifier's once-a-second summary and the link health, the
//! launcher watches what its [`Watch`] takes: on a real port nothing
//! ([`Ticks`]: it wakes on an absolute 250 ms tick, and the latency at the
//! end comes from the classifier's `latency.hlog`); in the lab every frame,
//! its truth and its diagnosis.

use std::path::{Path, PathBuf};
use std::time::Duration;

use runtime::StorageConfig;
use runtime::args::{BoardSimArgs, Screen};
use shared::{Inlet, LinkHealth, Stats, monotonic_ns, shutdown, topic};

use super::instance::{Claim, Instance};
use super::plan::{Board, Plan, Spec, in_stop_order};
use super::procs::{binaries_dir, usage};
use super::supervise::{Event, OnExit};
use crate::latency::Latency;

/// The launcher's iceoryx2 node, on which a [`Watch`] subscribes.
pub type Node = iceoryx2::node::Node<iceoryx2::prelude::ipc::Service>;

/// Where the frames come from.
#[derive(Debug, Clone, PartialEq)]
pub enum Source {
    /// board-sim on a pseudo-terminal.
    Sim(SimBoard),
    /// A real board (or anything speaking SPEC §2) on this device.
    Port(String),
}

/// board-sim's settings for a run; each `None` is board-sim's own
/// (`[board_sim]`).
#[derive(Debug, Clone, PartialEq, Default)]
pub struct SimBoard {
    /// Scenario name or file.
    pub scenario: Option<String>,
    /// Seed.
    pub seed: Option<u64>,
    /// Motor profile (paper, ideal).
    pub profile: Option<String>,
    /// Motor file or shipped motor's name (wins over the profile).
    pub motor: Option<String>,
    /// The scenario's duration instead of its own (s of motor time).
    pub duration_s: Option<f64>,
    /// As fast as the pipeline takes frames (lossless).
    pub fast: bool,
}

/// One run of the system.
#[derive(Debug, Clone)]
pub struct RunOptions {
    /// The frames' source.
    pub source: Source,
    /// Instance name.
    pub instance: String,
    /// The instance's state directory: checkpoint, warm state, rotated
    /// logs, `.hlog`, process logs. For a demo, its `runs/` folder.
    pub state_dir: PathBuf,
    /// Config file handed to every process.
    pub config: Option<PathBuf>,
    /// `[storage]` of the config file.
    pub storage: StorageConfig,
    /// The classifier's screen (never `Auto`: the launcher decides).
    pub screen: Screen,
    /// Stop after this many seconds (wall time); by default at the scenario's end or Ctrl-C.
    pub duration: Option<f64>,
    /// Diagnosis log file; by default `<state dir>/diagnosis.csv`.
    pub log: Option<PathBuf>,
    /// Frame period (ms) (the latency budget).
    pub period_ms: u8,
    /// Back-pressure all along the pipeline: a board that sends as fast as
    /// it is read (board-sim `--fast`). Implied by a fast simulation.
    pub lossless: bool,
    /// Restart a process that exits (`fdi run`); otherwise stop everything.
    pub supervise: bool,
    /// Run the classifier (and plant-link when configured); false: only
    /// acquisition and the estimator (`fdi commission`), whose frames the
    /// launcher reads.
    pub diagnose: bool,
}

impl RunOptions {
    /// A run of `instance` from `source` with `config` on top of the
    /// installed files (which give `[storage]` and the frame period), in
    /// `state_dir` on a real port (default: the instance's), else in the
    /// run's folder `out` (default: `runs/INSTANCE-TIME`, created). No
    /// screen, duration or log, not lossless, not supervised.
    pub fn resolve(
        instance: String,
        source: Source,
        config: Option<PathBuf>,
        out: Option<PathBuf>,
        state_dir: Option<PathBuf>,
    ) -> anyhow::Result<Self> {
        shared::ipc::validate_instance(&instance)?;
        let file = runtime::config::load_for(&instance, config.as_deref())?;
        let storage = file.storage()?;
        let period_ms = file.period_ms()?;
        let state_dir = if matches!(source, Source::Port(_)) {
            anyhow::ensure!(
                out.is_none(),
                "fdi run keeps its files in the instance's state directory; give --state-dir, not --out"
            );
            runtime::state::resolve(&instance, state_dir.as_deref())?
        } else {
            let secs = std::time::SystemTime::now()
                .duration_since(std::time::UNIX_EPOCH)
                .map_or(0, |d| d.as_secs());
            let dir = out
                .or(state_dir)
                .unwrap_or_else(|| PathBuf::from(format!("runs/{instance}-{secs}")));
            std::fs::create_dir_all(&dir)?;
            std::path::absolute(&dir)?
        };
        Ok(Self {
            source,
            instance,
            state_dir,
            config: config.map(|p| std::path::absolute(&p)).transpose()?,
            storage,
            screen: Screen::Off,
            duration: None,
            log: None,
            period_ms,
            lossless: false,
            supervise: false,
            diagnose: true,
        })
    }

    /// Whether the run is simulated (board-sim is its board).
    pub fn simulated(&self) -> bool {
        matches!(self.source, Source::Sim(_))
    }

    /// Whether the pipeline applies back-pressure (asked for, or a fast simulation).
    pub fn lossless(&self) -> bool {
        self.lossless || matches!(&self.source, Source::Sim(s) if s.fast)
    }

    /// The frame period as the latency budget (ns).
    pub fn budget_ns(&self) -> u64 {
        u64::from(self.period_ms) * 1_000_000
    }

    /// How the instance is run: the spec of its [`Plan`].
    fn spec(&self) -> Spec {
        let dir = &self.state_dir;
        let (port, board) = match &self.source {
            Source::Sim(sim) => {
                let link = dir.join("tty");
                let args = BoardSimArgs {
                    link: Some(link.clone()),
                    fast: sim.fast,
                    scenario: sim.scenario.clone(),
                    seed: sim.seed,
                    profile: sim.profile.clone(),
                    duration: sim.duration_s,
                    motor: sim.motor.clone(),
                    config: self.config.clone(),
                    instance: self.instance.clone(),
                    linger: 30.0,
                    ..BoardSimArgs::default()
                };
                // The scenario is the run: its board is never restarted.
                (link.display().to_string(), Some(Board { args, on_exit: OnExit::Fail }))
            }
            Source::Port(p) => (p.clone(), None),
        };
        Spec {
            config: self.config.clone(),
            storage: self.storage,
            board,
            lossless: self.lossless(),
            screen: self.screen,
            log: self.log.clone(),
            record_frames: true,
            // In simulation the launcher joins every frame with its truth;
            // a commissioning run identifies the motor from them.
            launcher_reads_frames: self.simulated() || !self.diagnose,
            diagnose: self.diagnose,
            on_exit: if self.supervise { OnExit::Restart } else { OnExit::Fail },
            ..Spec::new(&self.instance, dir, &port)
        }
    }
}

/// Where a simulated scenario stands, for the end rule (a real port: nowhere).
#[derive(Debug, Clone, Copy, Default, PartialEq, Eq)]
pub struct Scenario {
    /// A truth has come from board-sim (the scenario has begun).
    pub begun: bool,
    /// board-sim has sent the scenario's last frame.
    pub sent_all: bool,
    /// The scenario's last frame is diagnosed.
    pub done: bool,
}

/// What a run watches besides the classifier's summaries and the link.
pub trait Watch {
    /// Waits for what comes next, at the latest until the absolute tick
    /// `next_ns`, and takes it; returns the diagnoses taken.
    fn wait(&mut self, next_ns: u64) -> anyhow::Result<usize>;
    /// Where the simulated scenario stands.
    fn scenario(&self) -> Scenario {
        Scenario::default()
    }
    /// Takes what is left, once every process has stopped.
    fn drain(&mut self) -> anyhow::Result<()> {
        Ok(())
    }
}

/// On a real port the launcher reads no frame: it wakes on its tick.
#[derive(Debug, Clone, Copy, Default)]
pub struct Ticks;

impl Watch for Ticks {
    fn wait(&mut self, next_ns: u64) -> anyhow::Result<usize> {
        let _ = shared::sleep_until_ns(next_ns);
        Ok(0)
    }
}

/// The launcher's wake-up period on a real port (it reads only the
/// once-a-second summary).
const TICK_NS: u64 = 250_000_000;

/// A simulated scenario whose end never shows stops this long after the last diagnosis.
const SIM_SILENCE_NS: u64 = 10_000_000_000;

/// After board-sim's last frame, a run whose last frames did not come
/// through (a noisy line) ends once no diagnosis has come for this long (ns).
const SIM_DRAINED_NS: u64 = 2_000_000_000;

/// Why a run ends.
#[derive(Debug, Clone, PartialEq, Eq)]
pub enum End {
    /// Ctrl-C or SIGTERM.
    Requested,
    /// The simulated scenario's last frame is diagnosed.
    ScenarioDone,
    /// `--duration` has passed.
    Duration,
    /// A process failed (not supervised), or the simulation went silent.
    Failed(String),
}

/// What [`end_of`] looks at, once per step.
#[derive(Debug, Clone, Copy)]
struct Progress<'a> {
    now_ns: u64,
    start_ns: u64,
    scenario: Scenario,
    last_diagnosis_ns: u64,
    shutdown: bool,
    failure: Option<&'a str>,
}

/// Whether the run ends now, and why: a request first, then the
/// scenario's end, then a failure, then the duration.
fn end_of(p: &Progress<'_>, duration_s: Option<f64>) -> Option<End> {
    let silent_ns = p.now_ns.saturating_sub(p.last_diagnosis_ns);
    if p.shutdown {
        return Some(End::Requested);
    }
    if p.scenario.done {
        return Some(End::ScenarioDone);
    }
    // the last frames were lost or altered on the line: done once the
    // pipeline has drained what did come through
    if p.scenario.sent_all && silent_ns > SIM_DRAINED_NS {
        return Some(End::ScenarioDone);
    }
    if let Some(f) = p.failure {
        return Some(End::Failed(f.to_owned()));
    }
    if p.scenario.begun && silent_ns > SIM_SILENCE_NS {
        return Some(End::Failed("no diagnosis for 10 s; stopping (see the process logs)".into()));
    }
    if duration_s.is_some_and(|d| p.now_ns.saturating_sub(p.start_ns) as f64 / 1e9 >= d) {
        return Some(End::Duration);
    }
    None
}

/// The classifier's summaries and the link health, as they come.
#[derive(Debug)]
struct Summaries {
    stats: Inlet<Stats>,
    link: Inlet<LinkHealth>,
    last_stats: Option<Stats>,
    last_link: Option<LinkHealth>,
}

impl Summaries {
    fn take_stats(&mut self) -> anyhow::Result<()> {
        while let Some(s) = self.stats.receive()? {
            self.last_stats = Some(*s);
        }
        Ok(())
    }

    fn take_link(&mut self) -> anyhow::Result<()> {
        while let Some(l) = self.link.receive()? {
            self.last_link = Some(*l);
        }
        Ok(())
    }
}

/// What a run did, once its processes have stopped.
#[derive(Debug)]
pub struct Outcome<W> {
    /// Why it stopped early, if it did: a failed process (not supervised),
    /// a silent simulation, or a process that did not stop cleanly.
    pub failure: Option<String>,
    /// What the watch gathered.
    pub watch: W,
    /// The classifier's last summary.
    pub stats: Option<Stats>,
    /// The last link-health report.
    pub link: Option<LinkHealth>,
    /// CPU time and peak memory per process, read just before stopping.
    pub usage: Vec<(&'static str, Option<(Duration, u64)>)>,
    /// Restarts per process.
    pub restarts: Vec<(&'static str, u32)>,
}

impl<W> Outcome<W> {
    /// The same outcome with what the watch gathered made into `f(watch)`.
    pub fn map_watch<V>(
        self,
        f: impl FnOnce(W) -> anyhow::Result<V>,
    ) -> anyhow::Result<Outcome<V>> {
        Ok(Outcome {
            failure: self.failure,
            watch: f(self.watch)?,
            stats: self.stats,
            link: self.link,
            usage: self.usage,
            restarts: self.restarts,
        })
    }
}

/// One run of one instance, as a state machine: [`Run::start`], then
/// [`Run::step`] until it says the run ends, then [`Run::stop`].
#[derive(Debug)]
pub struct Run<'a, W> {
    opts: &'a RunOptions,
    instance: Instance,
    summaries: Summaries,
    watch: W,
    events: Vec<Event>,
    start_ns: u64,
    next_tick_ns: u64,
    last_diagnosis_ns: u64,
}

/// Prints what happened to the processes, one line each.
fn say(events: &mut Vec<Event>) {
    for e in events.drain(..) {
        eprintln!("fdi: {e}");
    }
}

impl<'a, W: Watch> Run<'a, W> {
    /// Takes the instance, opens the launcher's subscriptions (the
    /// summaries, and what `open_watch` opens on the launcher's node), then
    /// starts the processes of the plan in order.
    pub fn start(
        opts: &'a RunOptions,
        open_watch: impl FnOnce(&Node) -> anyhow::Result<W>,
    ) -> anyhow::Result<Self> {
        // A configuration a member would refuse stops the run before any
        // process starts, and leaves no run folder behind (an empty one).
        let checked = runtime::config::load_for(&opts.instance, opts.config.as_deref())
            .map_err(anyhow::Error::from)
            .and_then(|file| {
                let plan = Plan::new(&opts.spec(), &file);
                plan.check(&file).map(|()| plan)
            });
        let plan = match checked {
            Ok(plan) => plan,
            Err(e) => {
                if opts.simulated() {
                    let _ = std::fs::remove_dir(&opts.state_dir);
                }
                return Err(e);
            }
        };
        // One launcher per instance, and none while its processes run elsewhere
        // (by hand or under systemd): checked before anything starts.
        let claim = Claim::new(plan, "stop it first or choose another --instance")?;
        if opts.simulated() {
            // A simulated scenario starts from a fresh motor: a checkpoint or
            // warm state left in the same folder would be another motor's.
            for f in ["estimator.ckpt", "classifier.state"] {
                let _ = std::fs::remove_file(opts.state_dir.join(f));
            }
        }
        let bins = binaries_dir(&in_stop_order(&claim.plan().names()))?;
        let node = shared::ipc::node("fdi-launcher")?;
        let watch = open_watch(&node)?;
        let summaries = Summaries {
            stats: Inlet::open(&node, &opts.instance, topic::STATS)?,
            link: Inlet::open(&node, &opts.instance, topic::LINK)?,
            last_stats: None,
            last_link: None,
        };
        let mut events = Vec::new();
        let start_ns = monotonic_ns();
        let started = claim.start(&bins, start_ns, &mut events);
        say(&mut events);
        Ok(Self {
            opts,
            instance: started?,
            summaries,
            watch,
            events,
            start_ns,
            next_tick_ns: start_ns + TICK_NS,
            last_diagnosis_ns: start_ns,
        })
    }

    /// One step: wait for what the watch takes or the next tick, then
    /// supervise; returns why the run ends, if it does.
    pub fn step(&mut self) -> anyhow::Result<Option<End>> {
        let n = self.watch.wait(self.next_tick_ns)?;
        self.summaries.take_stats()?;
        self.summaries.take_link()?;
        let now = monotonic_ns();
        while self.next_tick_ns <= now {
            self.next_tick_ns += TICK_NS;
        }
        if n > 0 {
            self.last_diagnosis_ns = now;
        }
        self.instance.tick(now, &mut self.events);
        say(&mut self.events);
        let progress = Progress {
            now_ns: now,
            start_ns: self.start_ns,
            scenario: self.watch.scenario(),
            last_diagnosis_ns: self.last_diagnosis_ns,
            shutdown: shutdown::requested(),
            failure: self.instance.failure(),
        };
        Ok(end_of(&progress, self.opts.duration))
    }

    /// Stops every process in order (acquisition returns the token first),
    /// takes the last of what came, and returns what happened.
    pub fn stop(mut self, end: End) -> Outcome<W> {
        let mut failure = match end {
            End::Failed(f) => Some(f),
            _ => None,
        };
        let usage = self.instance.procs().map(|p| (p.name, p.pid().and_then(usage))).collect();
        for s in self.instance.stop() {
            if !s.status.success() && failure.is_none() && !shutdown::requested() {
                failure =
                    Some(format!("{} stopped with {}; see {}", s.name, s.status, s.log.display()));
            }
        }
        let _ = self.watch.drain();
        let _ = self.summaries.take_stats();
        Outcome {
            failure,
            watch: self.watch,
            stats: self.summaries.last_stats,
            link: self.summaries.last_link,
            usage,
            restarts: self.instance.restarts(),
        }
    }
}

/// Runs the system until the scenario's end, `duration`, Ctrl-C, or (not
/// supervised) a process failing; stops every process cleanly.
pub fn run<W: Watch>(
    opts: &RunOptions,
    open_watch: impl FnOnce(&Node) -> anyhow::Result<W>,
) -> anyhow::Result<Outcome<W>> {
    let mut run = Run::start(opts, open_watch)?;
    let end = loop {
        if let Some(end) = run.step()? {
            break end;
        }
    };
    Ok(run.stop(end))
}

/// What `fdi run --port` measured.
#[derive(Debug)]
pub struct PortRun {
    /// What happened.
    pub outcome: Outcome<Ticks>,
    /// The classifier's latency histograms of the whole run, from its
    /// `latency.hlog`, and its deadline misses.
    pub latency: Latency,
}

/// `fdi run --port`: the instance on a real board until `duration` or Ctrl-C.
pub fn run_port(opts: &RunOptions) -> anyhow::Result<PortRun> {
    let outcome = run(opts, |_| Ok(Ticks))?;
    let latency = classifier_latency(
        opts.budget_ns(),
        &opts.state_dir.join("latency.hlog"),
        outcome.stats.as_ref(),
    );
    Ok(PortRun { outcome, latency })
}

/// The classifier's histograms of the whole run, read back from its
/// `latency.hlog`, with the deadline misses of its last summary.
fn classifier_latency(budget_ns: u64, hlog: &Path, stats: Option<&Stats>) -> Latency {
    let mut l = Latency::new(budget_ns);
    for (h, tag) in l.total.iter_mut().zip(crate::hlog::TAGS) {
        if let Some(read) = crate::hlog::read_tag(hlog, tag, Duration::ZERO, Duration::MAX) {
            let _ = h.add(&read);
        }
    }
    l.deadline_misses = stats.map_or(0, |s| s.deadline_misses);
    l
}

#[cfg(test)]
mod tests {
    use super::*;

    const S: u64 = 1_000_000_000;

    fn progress() -> Progress<'static> {
        Progress {
            now_ns: 100 * S,
            start_ns: 0,
            scenario: Scenario::default(),
            last_diagnosis_ns: 99 * S,
            shutdown: false,
            failure: None,
        }
    }

    fn scenario(begun: bool, sent_all: bool, done: bool) -> Scenario {
        Scenario { begun, sent_all, done }
    }

    #[test]
    fn a_run_ends_for_one_reason_in_order() {
        assert_eq!(end_of(&progress(), None), None);
        assert_eq!(end_of(&progress(), Some(100.0)), Some(End::Duration));
        assert_eq!(end_of(&progress(), Some(100.5)), None);
        let p = Progress { failure: Some("estimator exited"), ..progress() };
        assert_eq!(end_of(&p, Some(1.0)), Some(End::Failed("estimator exited".into())));
        let p = Progress { scenario: scenario(false, false, true), ..p };
        assert_eq!(end_of(&p, None), Some(End::ScenarioDone));
        let p = Progress { shutdown: true, ..p };
        assert_eq!(end_of(&p, None), Some(End::Requested));
    }

    #[test]
    fn a_silent_simulation_fails_after_ten_seconds_and_a_real_port_waits() {
        let quiet = Progress { last_diagnosis_ns: 89 * S, ..progress() };
        assert_eq!(end_of(&quiet, None), None, "a real line may be silent: stale, not the end");
        let sim = Progress { scenario: scenario(true, false, false), ..quiet };
        assert!(
            matches!(end_of(&sim, None), Some(End::Failed(f)) if f.contains("no diagnosis for 10 s"))
        );
        let recent = Progress { last_diagnosis_ns: 91 * S, ..sim };
        assert_eq!(end_of(&recent, None), None);
    }

    #[test]
    fn a_scenario_whose_last_frame_was_lost_ends_once_drained() {
        let sent = Progress { scenario: scenario(true, true, false), ..progress() };
        let draining = Progress { last_diagnosis_ns: 99 * S, ..sent };
        assert_eq!(end_of(&draining, None), None, "diagnoses still coming");
        let drained = Progress { last_diagnosis_ns: 97 * S, ..sent };
        assert_eq!(end_of(&drained, None), Some(End::ScenarioDone));
    }

    #[test]
    fn a_demo_plans_its_board_and_fresh_processes_that_are_not_restarted() {
        let dir = Path::new("/tmp/run-demo");
        let opts = RunOptions {
            source: Source::Sim(SimBoard {
                scenario: Some("paper-1".into()),
                seed: Some(7),
                fast: true,
                ..SimBoard::default()
            }),
            instance: "demo-1".into(),
            state_dir: dir.to_owned(),
            config: None,
            storage: StorageConfig::default(),
            screen: Screen::Off,
            duration: None,
            log: None,
            period_ms: 20,
            lossless: false,
            supervise: false,
            diagnose: true,
        };
        let spec = opts.spec();
        assert!(spec.lossless, "a fast simulation is lossless");
        assert_eq!(spec.port, dir.join("tty").display().to_string());
        let board = spec.board.as_ref().unwrap();
        assert_eq!((board.args.seed, board.on_exit), (Some(7), OnExit::Fail));
        assert_eq!(board.args.link.as_deref(), Some(dir.join("tty").as_path()));
        assert!(spec.launcher_reads_frames && spec.record_frames);
        assert_eq!(spec.on_exit, OnExit::Fail);
        let port =
            RunOptions { source: Source::Port("/dev/ttyS0".into()), supervise: true, ..opts };
        let spec = port.spec();
        assert_eq!((spec.board, spec.lossless, spec.on_exit), (None, false, OnExit::Restart));
        assert!(!spec.launcher_reads_frames);
    }
}
