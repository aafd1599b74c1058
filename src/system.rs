//! The whole system on one instance: board-sim (or a real board),
//! acquisition, estimator and classifier as separate processes, with the
//! launcher watching the diagnoses, the link and (in simulation) the frames
//! and the truth.
//!
//! A run is a state machine ([`Run`]: start, step, shutdown) over the
//! instance's [`Supervisor`], the same one a plant's motors have. In
//! simulation (the demo) the launcher sees every frame, its truth and its
//! diagnosis, to draw the timeline against the injected faults; it holds
//! constant memory however long it runs: the timeline ([`SegmentTracker`]),
//! the plots ([`PlotData`]) and the latency histograms are computed as the
//! data streams, the join of frames with their truth ([`TruthJoin`]) keeps a
//! fixed ring, and `timeline.csv` is streamed to disk. On a real port
//! (`fdi run --port`) it reads only the classifier's once-a-second summary,
//! on an absolute 250 ms tick, and the latency table at the end comes from
//! the classifier's `latency.hlog`. `fdi run` supervises its processes: one
//! that exits is started again with backoff.

use std::collections::VecDeque;
use std::fmt::Write as _;
use std::io::Write as _;
use std::path::{Path, PathBuf};
use std::time::Duration;

use runtime::{InstanceLock, StorageConfig};
use shared::{
    Diagnosis, DiagnosisState, Frame, Inlet, LinkHealth, RawFrame, Stats, Truth, monotonic_ns,
    shutdown, topic,
};

use runtime::args::{
    self, AcquisitionArgs, BoardSimArgs, ClassifierArgs, EstimatorArgs, PlantLinkArgs,
};

use crate::latency::{E2E, Latency, stage_ns};
use crate::procs::{LogSpec, Proc, Stdout, binaries_dir, usage};
use crate::report::{Record, SETTLE_S, Segment, SegmentTracker, format_segments};
use crate::stream::PlotData;
use crate::supervise::{Event, Member, OnExit, Supervisor};

/// Where the frames come from.
#[derive(Debug, Clone, PartialEq)]
pub enum Source {
    /// board-sim on a pseudo-terminal.
    Sim {
        /// Scenario name or file.
        scenario: String,
        /// Seed.
        seed: u64,
        /// Motor profile.
        profile: String,
        /// As fast as the pipeline takes frames (lossless).
        fast: bool,
    },
    /// A real board (or anything speaking SPEC §2) on this device.
    Port(String),
}

/// What the launcher shows on the terminal while the system runs.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum Screen {
    /// The classifier's dashboard.
    Tui,
    /// The classifier's plain line a second.
    Plain,
    /// Nothing until the summary.
    Off,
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
    /// Screen.
    pub screen: Screen,
    /// Stop after this many seconds (wall time); by default at the scenario's end or Ctrl-C.
    pub duration: Option<f64>,
    /// Diagnosis log file; by default `<state dir>/diagnosis.csv`.
    pub log: Option<PathBuf>,
    /// Frame period (ms) (the latency budget).
    pub period_ms: u8,
    /// Draw the PNG plots and write `timeline.csv` (simulation).
    pub plots: bool,
    /// Back-pressure all along the pipeline: a board that sends as fast as
    /// it is read (board-sim `--fast`). Implied by a fast simulation.
    pub lossless: bool,
    /// Restart a process that exits (`fdi run`); otherwise stop everything.
    pub supervise: bool,
}

/// What a run measured.
#[derive(Debug)]
pub struct RunResult {
    /// The last diagnosis (not a heartbeat) seen.
    pub last_diagnosis: Option<shared::Diagnosis>,
    /// Diagnoses received (heartbeats not counted).
    pub diagnoses: u64,
    /// The timeline against the truth (simulation).
    pub segments: Vec<Segment>,
    /// Latency histograms.
    pub latency: Latency,
    /// Last link-health report.
    pub link: Option<LinkHealth>,
    /// CPU time and peak memory per process, read just before stopping.
    pub usage: Vec<(&'static str, Option<(Duration, u64)>)>,
    /// The printed summary.
    pub summary: String,
}

/// Frames whose truth is kept for their diagnosis: a diagnosis follows its
/// frame by at most two subscriber buffers.
const RING: usize = 4 * shared::ipc::SUBSCRIBER_BUFFER;

/// How far back a frame's truth is looked for among the pending truths.
const JOIN_DEPTH: usize = 256;

/// The launcher's wake-up period on a real port (it reads only the
/// once-a-second summary) and its longest wait for a diagnosis in
/// simulation.
const TICK_NS: u64 = 250_000_000;
const SIM_WAIT: Duration = Duration::from_millis(50);

/// A simulated scenario whose end never shows stops this long after the last diagnosis.
const SIM_SILENCE_NS: u64 = 10_000_000_000;

/// After board-sim's last frame, a run whose last frames did not come
/// through (a noisy line) ends once no diagnosis has come for this long (ns).
const SIM_DRAINED_NS: u64 = 2_000_000_000;

/// A frame joined with its truth: seq, motor time (s), true class,
/// sample instant (ns), true R (Ω).
type Joined = (u64, f64, u32, u64, f64);

/// The join of the frames acquisition published with board-sim's truth,
/// in constant memory: a frame's truth is the next pending truth with the
/// same bytes (frames lost on the line leave truths nobody matches, and a
/// frame altered on the line matches none).
#[derive(Debug)]
struct TruthJoin {
    pending: VecDeque<Truth>,
    /// Per frame seq % RING: (seq, motor time, true class, true sample instant).
    ring: Vec<Option<Joined>>,
    max_frame_seq: Option<u64>,
    /// The scenario's last frame has come through acquisition.
    last_frame_seen: bool,
    /// board-sim has sent the scenario's last frame (its truth has come).
    last_frame_sent: bool,
    last_truth: Option<u64>,
    truths: u64,
    frames: u64,
    unmatched: u64,
}

impl TruthJoin {
    fn new() -> Self {
        Self {
            pending: VecDeque::with_capacity(RING),
            ring: vec![None; RING],
            max_frame_seq: None,
            last_frame_seen: false,
            last_frame_sent: false,
            last_truth: None,
            truths: 0,
            frames: 0,
            unmatched: 0,
        }
    }

    /// Step: a truth from board-sim.
    fn truth(&mut self, t: Truth) {
        self.last_truth = Some(t.seq);
        if t.seq + 1 == t.total_frames {
            self.last_frame_sent = true;
        }
        if self.pending.len() == RING {
            // Truths nobody matched (frames lost on the line).
            self.pending.pop_front();
        }
        self.pending.push_back(t);
        self.truths += 1;
    }

    /// Step: frame `seq` with these bytes. Returns whether a pending truth
    /// matched; if not, the caller may take the truths that came since and
    /// call it again, then [`TruthJoin::unmatched`].
    fn frame(&mut self, seq: u64, bytes: &[u8; shared::protocol::FRAME_LEN]) -> bool {
        let Some(i) = self.pending.iter().take(JOIN_DEPTH).position(|t| &t.frame == bytes) else {
            return false;
        };
        let t = self.pending[i];
        self.pending.drain(..=i);
        if t.seq + 1 == t.total_frames {
            self.last_frame_seen = true;
        }
        self.ring[seq as usize % RING] = Some((seq, t.motor_time_s, t.class, t.sample_ns, t.r_ohm));
        self.seen(seq);
        true
    }

    /// Step: frame `seq` has no truth (lost or altered on the line).
    fn unmatched(&mut self, seq: u64) {
        self.ring[seq as usize % RING] = None;
        self.unmatched += 1;
        self.seen(seq);
    }

    fn seen(&mut self, seq: u64) {
        self.frames += 1;
        self.max_frame_seq = Some(self.max_frame_seq.map_or(seq, |m| m.max(seq)));
    }

    /// The truth of frame `seq`: (motor time, true class, true sample instant).
    fn truth_of(&self, seq: u64) -> Option<(f64, u32, u64, f64)> {
        self.ring[seq as usize % RING].filter(|e| e.0 == seq).map(|e| (e.1, e.2, e.3, e.4))
    }
}

/// In simulation the launcher sees every frame, its truth and its
/// diagnosis: the demo's timeline against the injected faults.
struct SimWatch {
    truth: Inlet<Truth>,
    frames: Inlet<Frame>,
    diagnosis: Inlet<Diagnosis>,
    join: TruthJoin,
    segments: SegmentTracker,
    plot: PlotData,
    timeline: Option<std::io::BufWriter<std::fs::File>>,
    latency: Latency,
    first_sample_ns: Option<u64>,
}

/// What the launcher watches: every frame in simulation; on a real port
/// only the classifier's once-a-second summary (no per-frame work).
struct Observer {
    sim: Option<SimWatch>,
    stats: Inlet<Stats>,
    link: Inlet<LinkHealth>,
    last_stats: Option<Stats>,
    diagnoses: u64,
    last_diagnosis: Option<shared::Diagnosis>,
    last_seq: Option<u64>,
    last_state: Option<DiagnosisState>,
    last_link: Option<LinkHealth>,
}

impl SimWatch {
    fn take_truth(&mut self) -> anyhow::Result<()> {
        while let Some(t) = self.truth.receive()? {
            self.join.truth(*t);
        }
        Ok(())
    }

    fn take_frames(&mut self) -> anyhow::Result<()> {
        while let Some(f) = self.frames.receive()? {
            let (seq, bytes) = (f.seq, RawFrame::from(f.raw).encode());
            drop(f);
            if !self.join.frame(seq, &bytes) {
                // Its truth may have come after the truths were taken.
                self.take_truth()?;
                if !self.join.frame(seq, &bytes) {
                    self.join.unmatched(seq);
                }
            }
        }
        Ok(())
    }
}

impl Observer {
    fn open(
        node: &iceoryx2::node::Node<iceoryx2::prelude::ipc::Service>,
        instance: &str,
        budget_ns: u64,
        sim: bool,
        timeline: Option<PathBuf>,
    ) -> anyhow::Result<Self> {
        let sim = if sim {
            let timeline = match timeline {
                Some(p) => {
                    let mut w = std::io::BufWriter::new(std::fs::File::create(&p)?);
                    writeln!(
                        w,
                        "seq,motor_time_s,true_class,reported_class,instant_class,r_ohm,ke_v_per_rpm,e2e_us,true_r_ohm,state"
                    )?;
                    Some(w)
                }
                None => None,
            };
            Some(SimWatch {
                truth: Inlet::open(node, instance, topic::TRUTH)?,
                frames: Inlet::open(node, instance, topic::FRAMES)?,
                diagnosis: Inlet::open(node, instance, topic::DIAGNOSIS)?,
                join: TruthJoin::new(),
                segments: SegmentTracker::new(SETTLE_S, 60.0),
                plot: PlotData::new(),
                timeline,
                latency: Latency::new(budget_ns),
                first_sample_ns: None,
            })
        } else {
            None
        };
        Ok(Self {
            sim,
            stats: Inlet::open(node, instance, topic::STATS)?,
            link: Inlet::open(node, instance, topic::LINK)?,
            last_stats: None,
            diagnoses: 0,
            last_diagnosis: None,
            last_seq: None,
            last_state: None,
            last_link: None,
        })
    }

    /// Step: waits for what comes next (in simulation the next diagnosis,
    /// up to [`SIM_WAIT`]; otherwise until the absolute tick `next_ns`),
    /// then takes everything waiting. Returns the diagnoses taken.
    fn wait(&mut self, next_ns: u64) -> anyhow::Result<usize> {
        let n = match &mut self.sim {
            Some(w) => {
                w.diagnosis.wait(SIM_WAIT)?;
                self.take_sim()?
            }
            None => {
                let _ = shared::sleep_until_ns(next_ns);
                0
            }
        };
        self.take_stats()?;
        while let Some(l) = self.link.receive()? {
            self.last_link = Some(*l);
        }
        Ok(n)
    }

    /// The classifier's summaries: on a real port, where the counts come from.
    fn take_stats(&mut self) -> anyhow::Result<()> {
        while let Some(s) = self.stats.receive()? {
            let s = *s;
            if self.sim.is_none() {
                self.diagnoses = s.diagnoses;
                self.last_state = Some(s.state());
            }
            self.last_stats = Some(s);
        }
        Ok(())
    }

    /// Truth first, then frames, then diagnoses (the order they were made in).
    fn take_sim(&mut self) -> anyhow::Result<usize> {
        let Some(w) = &mut self.sim else { return Ok(0) };
        for inlet in [w.truth.attach(), w.frames.attach(), w.diagnosis.attach()] {
            inlet?;
        }
        w.take_truth()?;
        w.take_frames()?;
        let mut n = 0;
        while let Some(d) = w.diagnosis.receive()? {
            let now = monotonic_ns();
            let d = *d;
            self.last_state = Some(d.state());
            if d.is_heartbeat() {
                continue;
            }
            n += 1;
            if w.join.max_frame_seq.is_none_or(|m| m < d.seq) {
                // Its frame came after the frames were taken.
                w.take_truth()?;
                w.take_frames()?;
            }
            let truth = w.join.truth_of(d.seq);
            let sample_ns = truth.map_or(d.stamps.sample_ns, |t| t.2);
            let first = *w.first_sample_ns.get_or_insert(d.stamps.sample_ns);
            let stages = stage_ns(&d.stamps, sample_ns, now);
            if d.stamps.frame_received_ns != 0 {
                w.latency.record(&stages);
            }
            let r = Record {
                seq: d.seq,
                motor_time_s: truth
                    .map_or(d.stamps.sample_ns.saturating_sub(first) as f64 / 1e9, |t| t.0),
                true_class: truth.map_or(-1, |t| t.1 as i32),
                reported: d.reported_class,
                instant: d.instant_class,
                r_ohm: d.motor.r_ohm,
                ke_v_per_rpm: d.motor.ke_v_per_rpm,
                e2e_ns: stages[E2E],
            };
            self.diagnoses += 1;
            self.last_diagnosis = Some(d);
            self.last_seq = Some(d.seq);
            // A frame without a truth (altered on the line past every check
            // of the protocol) has neither a true class nor a motor time:
            // it goes into timeline.csv (true class −1) and the count of
            // such frames, not into the timeline against the faults.
            if truth.is_some() {
                w.segments.push(&r);
                w.plot.push(&r);
            }
            if let Some(t) = &mut w.timeline {
                writeln!(
                    t,
                    "{},{:.3},{},{},{},{},{},{:.1},{},{}",
                    r.seq,
                    r.motor_time_s,
                    r.true_class,
                    r.reported,
                    r.instant,
                    r.r_ohm,
                    r.ke_v_per_rpm,
                    r.e2e_ns as f64 / 1e3,
                    truth.map_or(f64::NAN, |t| t.3),
                    d.state().as_str()
                )?;
            }
        }
        Ok(n)
    }

    /// In simulation: the board has sent its last frame and its diagnosis is in.
    fn scenario_done(&self) -> bool {
        self.sim.as_ref().is_some_and(|w| {
            w.join.last_frame_seen
                && self.last_seq.is_some()
                && self.last_seq == w.join.max_frame_seq
        })
    }

    /// The latency histograms: the launcher's own in simulation (with the
    /// hop to the launcher); otherwise the classifier's whole run, read
    /// back from its `latency.hlog`.
    fn latency(&mut self, budget_ns: u64, hlog: &Path) -> Latency {
        if let Some(w) = self.sim.take() {
            return w.latency;
        }
        let mut l = Latency::new(budget_ns);
        for (h, tag) in l.total.iter_mut().zip(crate::hlog::TAGS) {
            if let Some(read) = crate::hlog::read_tag(hlog, tag, Duration::ZERO, Duration::MAX) {
                let _ = h.add(&read);
            }
        }
        l.deadline_misses = self.last_stats.map_or(0, |s| s.deadline_misses);
        l
    }
}

/// Fails if a process of `instance` runs already (the launcher's own lock
/// is taken by the caller): one line naming the instance and the process.
fn check_not_running(instance: &str, kinds: &[&str]) -> anyhow::Result<()> {
    for kind in kinds {
        if let Some(holder) = InstanceLock::holder(instance, kind) {
            anyhow::bail!(
                "instance {instance} is already running: {holder} holds {}; stop it first or choose another --instance",
                runtime::lock::lock_path(instance, kind).display()
            );
        }
    }
    Ok(())
}

/// Why a run ends.
#[derive(Debug, Clone, PartialEq, Eq)]
enum End {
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
    /// A truth has come from board-sim (a simulated run has begun).
    sim_running: bool,
    /// board-sim has sent the scenario's last frame.
    sim_sent_all: bool,
    last_diagnosis_ns: u64,
    shutdown: bool,
    scenario_done: bool,
    failure: Option<&'a str>,
}

/// Whether the run ends now, and why: a request first, then the
/// scenario's end, then a failure, then the duration.
fn end_of(p: &Progress<'_>, duration_s: Option<f64>) -> Option<End> {
    if p.shutdown {
        return Some(End::Requested);
    }
    if p.scenario_done {
        return Some(End::ScenarioDone);
    }
    // the last frames were lost or altered on the line: done once the
    // pipeline has drained what did come through
    if p.sim_sent_all && p.now_ns.saturating_sub(p.last_diagnosis_ns) > SIM_DRAINED_NS {
        return Some(End::ScenarioDone);
    }
    if let Some(f) = p.failure {
        return Some(End::Failed(f.to_owned()));
    }
    if p.sim_running && p.now_ns.saturating_sub(p.last_diagnosis_ns) > SIM_SILENCE_NS {
        return Some(End::Failed("no diagnosis for 10 s; stopping (see the process logs)".into()));
    }
    if duration_s.is_some_and(|d| p.now_ns.saturating_sub(p.start_ns) as f64 / 1e9 >= d) {
        return Some(End::Duration);
    }
    None
}

/// One run of one instance, as a state machine: [`Run::start`], then
/// [`Run::step`] until it says the run ends, then [`Run::shutdown`].
struct Run<'a> {
    opts: &'a RunOptions,
    sup: Supervisor<Proc>,
    obs: Observer,
    events: Vec<Event>,
    start_ns: u64,
    next_tick_ns: u64,
    last_diagnosis_ns: u64,
    _lock: InstanceLock,
}

impl<'a> Run<'a> {
    /// Takes the instance, opens the launcher's subscriptions, starts the
    /// processes in order: board-sim (ready first: acquisition opens its
    /// line at start), classifier, estimator, acquisition.
    fn start(opts: &'a RunOptions) -> anyhow::Result<Self> {
        let sim = matches!(opts.source, Source::Sim { .. });
        // One launcher per instance, and none while its processes run elsewhere
        // (by hand or under systemd): checked before anything starts.
        let lock = InstanceLock::acquire(&opts.instance, "fdi")?;
        let mut kinds = vec!["acquisition", "estimator", "classifier"];
        if sim {
            kinds.push("board-sim");
        }
        // The plant link runs where the instance's configuration names a broker.
        let plant_link = runtime::config::load_for(&opts.instance, opts.config.as_deref())?
            .has_key("mqtt", "host");
        if plant_link {
            kinds.push("plant-link");
        }
        check_not_running(&opts.instance, &kinds)?;
        std::fs::create_dir_all(&opts.state_dir)?;
        let dir = &opts.state_dir;
        let bins = binaries_dir(&kinds)?;
        let node = shared::ipc::node("fdi-launcher")?;
        let budget_ns = u64::from(opts.period_ms) * 1_000_000;
        let timeline = (sim && opts.plots).then(|| dir.join("timeline.csv"));
        let obs = Observer::open(&node, &opts.instance, budget_ns, sim, timeline)?;
        let lossless = opts.lossless || matches!(opts.source, Source::Sim { fast: true, .. });
        let common = runtime::args::Common {
            instance: opts.instance.clone(),
            config: opts.config.clone(),
            state_dir: Some(dir.clone()),
            lossless,
        };
        let log = |name: &str| LogSpec {
            path: dir.join(format!("{name}.log")),
            storage: opts.storage,
            state_dir: dir.clone(),
        };
        let on_exit = if opts.supervise { OnExit::Restart } else { OnExit::Fail };
        let mut members = Vec::with_capacity(4);
        let port = match &opts.source {
            Source::Sim { scenario, seed, profile, fast } => {
                let link = dir.join("tty");
                let a = BoardSimArgs {
                    link: Some(link.clone()),
                    fast: *fast,
                    scenario: scenario.clone(),
                    seed: *seed,
                    profile: profile.clone(),
                    instance: opts.instance.clone(),
                    linger: 30.0,
                    ..BoardSimArgs::default()
                };
                let p = Proc::prepare_typed(&bins, &a, Stdout::Piped, log("board-sim"));
                // The scenario is the run: its board is never restarted.
                members.push(Member::new(p).on_exit(OnExit::Fail).ready_line("ready"));
                // A simulated scenario starts from a fresh motor: a checkpoint or
                // warm state left in the same folder would be another motor's.
                for f in ["estimator.ckpt", "classifier.state"] {
                    let _ = std::fs::remove_file(dir.join(f));
                }
                link.display().to_string()
            }
            Source::Port(p) => p.clone(),
        };
        let a = ClassifierArgs {
            common: common.clone(),
            screen: Some(match opts.screen {
                Screen::Tui => args::Screen::Tui,
                Screen::Plain => args::Screen::Plain,
                Screen::Off => args::Screen::Off,
            }),
            log: opts.log.clone(),
            ..ClassifierArgs::default()
        };
        let out = if opts.screen == Screen::Off { Stdout::Null } else { Stdout::Inherit };
        let p = Proc::prepare_typed(&bins, &a, out, log("classifier"));
        members.push(Member::new(p).on_exit(on_exit));
        let a = EstimatorArgs { common: common.clone(), ..EstimatorArgs::default() };
        let p = Proc::prepare_typed(&bins, &a, Stdout::Null, log("estimator"));
        members.push(Member::new(p).on_exit(on_exit));
        let common_link = common.clone();
        let a = AcquisitionArgs {
            common,
            port: Some(port.clone()),
            record: Some(dir.join("frames.csv")),
            // The estimator (and in simulation this launcher): all must see the first frame.
            wait_subscribers: if !lossless {
                0
            } else if sim {
                2
            } else {
                1
            },
            ..AcquisitionArgs::default()
        };
        let p = Proc::prepare_typed(&bins, &a, Stdout::Null, log("acquisition"));
        members.push(Member::new(p).on_exit(on_exit).needs(port));
        if plant_link {
            let a = PlantLinkArgs { common: common_link };
            let p = Proc::prepare_typed(&bins, &a, Stdout::Null, log("plant-link"));
            members.push(Member::new(p).on_exit(on_exit));
        }
        let mut sup = Supervisor::new(members);
        let mut events = Vec::new();
        let start_ns = monotonic_ns();
        let started = sup.start(start_ns, Path::exists, &mut events);
        say(&mut events);
        started?;
        Ok(Self {
            opts,
            sup,
            obs,
            events,
            start_ns,
            next_tick_ns: start_ns + TICK_NS,
            last_diagnosis_ns: start_ns,
            _lock: lock,
        })
    }

    /// One step: wait for diagnoses (simulation) or the next tick, then
    /// supervise; returns why the run ends, if it does.
    fn step(&mut self) -> anyhow::Result<Option<End>> {
        let n = self.obs.wait(self.next_tick_ns)?;
        let now = monotonic_ns();
        while self.next_tick_ns <= now {
            self.next_tick_ns += TICK_NS;
        }
        if n > 0 {
            self.last_diagnosis_ns = now;
        }
        self.sup.tick(now, Path::exists, &mut self.events);
        say(&mut self.events);
        let progress = Progress {
            now_ns: now,
            start_ns: self.start_ns,
            sim_running: self.obs.sim.as_ref().is_some_and(|w| w.join.last_truth.is_some()),
            sim_sent_all: self.obs.sim.as_ref().is_some_and(|w| w.join.last_frame_sent),
            last_diagnosis_ns: self.last_diagnosis_ns,
            shutdown: shutdown::requested(),
            scenario_done: self.obs.scenario_done(),
            failure: self.sup.failure(),
        };
        Ok(end_of(&progress, self.opts.duration))
    }

    /// Stops every process in order (acquisition returns the token first),
    /// takes the last diagnoses, and writes the summary.
    fn shutdown(mut self, end: End) -> anyhow::Result<RunResult> {
        let opts = self.opts;
        let sim = self.obs.sim.is_some();
        let lossless = opts.lossless || matches!(opts.source, Source::Sim { fast: true, .. });
        let dir = &opts.state_dir;
        let mut failure = match end {
            End::Failed(f) => Some(f),
            _ => None,
        };
        let usage_seen: Vec<(&'static str, Option<(Duration, u64)>)> = self
            .sup
            .members()
            .iter()
            .map(|m| (m.child.name, m.child.pid().and_then(usage)))
            .collect();
        for group in crate::fleet::STOP_ORDER {
            for m in self.sup.members_mut().iter_mut().filter(|m| group.contains(&m.child.name)) {
                let p = &mut m.child;
                let st = p.stop(Duration::from_secs(5));
                if !st.success() && failure.is_none() && !shutdown::requested() {
                    failure = Some(format!(
                        "{} stopped with {st}; see {}",
                        p.name,
                        p.log_path().display()
                    ));
                }
            }
        }
        let _ = self.obs.take_sim();
        let _ = self.obs.take_stats();
        let budget_ns = u64::from(opts.period_ms) * 1_000_000;
        let (segs, plot, counts) = match &mut self.obs.sim {
            Some(w) => {
                if let Some(mut t) = w.timeline.take() {
                    t.flush()?;
                }
                let segs = w.segments.segments();
                let plot = std::mem::take(&mut w.plot);
                (segs, Some(plot), (w.join.truths, w.join.frames, w.join.unmatched))
            }
            None => (Vec::new(), None, (0, 0, 0)),
        };
        let latency = self.obs.latency(budget_ns, &dir.join("latency.hlog"));
        let obs = &self.obs;
        let restarts: Vec<String> = self
            .sup
            .restarts()
            .into_iter()
            .filter(|r| r.1 > 0)
            .map(|(n, r)| format!("{n} {r}"))
            .collect();

        let mut summary = String::new();
        if sim {
            let _ = writeln!(
                summary,
                "Diagnosis against the injected faults ({} diagnoses):",
                obs.diagnoses
            );
            summary += &format_segments(&segs, SETTLE_S, 60.0);
            let _ = writeln!(
                summary,
                "(launcher saw {} truths, {} frames, {} frames without a truth: lost or altered on the line)",
                counts.0, counts.1, counts.2
            );
        } else {
            let _ = writeln!(
                summary,
                "{} diagnoses; last state {}",
                obs.diagnoses,
                obs.last_state.map_or("none", DiagnosisState::as_str)
            );
        }
        let _ = writeln!(
            summary,
            "\nLatency (budget {} ms; wire floor {:.3} ms{}):",
            opts.period_ms,
            shared::protocol::FRAME_WIRE_NS as f64 / 1e6,
            if sim { "" } else { "; from the classifier's latency.hlog of this run" }
        );
        summary += &latency.table();
        let e2e = &latency.total[E2E];
        if !e2e.is_empty() {
            let _ = writeln!(
                summary,
                "end-to-end p50 / wire floor = {:.3}; deadline misses (later than {} ms): {} of {}",
                e2e.value_at_quantile(0.5) as f64 / shared::protocol::FRAME_WIRE_NS as f64,
                opts.period_ms,
                latency.deadline_misses,
                e2e.len()
            );
        }
        if lossless {
            let _ = writeln!(
                summary,
                "(fast mode: frames are not paced, so latencies are not those of a real line)"
            );
        }
        if let Some(l) = &obs.last_link {
            let _ = writeln!(
                summary,
                "\nLink: {} frames good, bad sot/eot/checksum/range {}/{}/{}/{}, deadline misses {}, re-requests {}, reopens {}",
                l.frames_good,
                l.bad_sot,
                l.bad_eot,
                l.bad_checksum,
                l.bad_range,
                l.deadline_misses,
                l.rerequests,
                l.reopens
            );
        }
        if let Some(d) = obs.last_diagnosis.filter(|d| d.gated > 0 || d.ber > 0.0) {
            let _ = writeln!(
                summary,
                "Line: bit-error rate ≈ {:.1e}, so ≈ {:.1e} frames per frame pass the checksum altered{}; {} frames gated out of the estimate",
                d.ber,
                d.undetected_rate,
                if d.state() == DiagnosisState::Degraded { " (degraded at the end)" } else { "" },
                d.gated
            );
        }
        if !restarts.is_empty() {
            let _ = writeln!(summary, "Restarts: {}", restarts.join(", "));
        }
        let diag_log = opts.log.clone().unwrap_or_else(|| dir.join("diagnosis.csv"));
        let _ = writeln!(
            summary,
            "\nDiagnosis log: {}\nState directory {}: diagnosis.csv, frames.csv, latency.hlog (each rotated), estimator.ckpt, classifier.state, *.log{}",
            diag_log.display(),
            dir.display(),
            if sim && opts.plots { ", timeline.csv, summary.txt" } else { "" }
        );
        if let Some(f) = &failure {
            let _ = writeln!(summary, "\nSTOPPED EARLY: {f}");
        }
        if let (true, Some(plot)) = (opts.plots, &plot) {
            match crate::plots::draw_all_stream(dir, plot, &latency) {
                Ok(files) => {
                    let names: Vec<String> = files
                        .iter()
                        .filter_map(|f| f.file_name())
                        .map(|f| f.to_string_lossy().into_owned())
                        .collect();
                    let _ = writeln!(summary, "Plots: {}", names.join(", "));
                }
                Err(e) => {
                    let _ = writeln!(summary, "Plots: {e}");
                }
            }
            std::fs::write(dir.join("summary.txt"), &summary)?;
        }
        let result = RunResult {
            last_diagnosis: obs.last_diagnosis,
            diagnoses: obs.diagnoses,
            segments: segs,
            latency,
            link: obs.last_link,
            usage: usage_seen,
            summary,
        };
        if let Some(f) = failure {
            print!("{}", result.summary);
            anyhow::bail!(f);
        }
        Ok(result)
    }
}

/// Prints what happened to the processes, one line each.
fn say(events: &mut Vec<Event>) {
    for e in events.drain(..) {
        eprintln!("fdi: {e}");
    }
}

/// Runs the system until the scenario's end, `duration`, Ctrl-C, or (not
/// supervised) a process failing; stops every process cleanly; writes and
/// prints the summary.
pub fn run(opts: &RunOptions) -> anyhow::Result<RunResult> {
    let mut run = Run::start(opts)?;
    let end = loop {
        if let Some(end) = run.step()? {
            break end;
        }
    };
    run.shutdown(end)
}

#[cfg(test)]
mod tests {
    use super::*;

    fn truth(seq: u64, total: u64, byte: u8) -> Truth {
        let mut frame = [0u8; shared::protocol::FRAME_LEN];
        frame[1] = byte;
        Truth {
            seq,
            total_frames: total,
            motor_time_s: seq as f64 * 0.02,
            class: 2,
            sample_ns: 1000 + seq,
            r_ohm: 2.0 + seq as f64,
            frame,
            ..Truth::default()
        }
    }

    #[test]
    fn a_frame_joins_the_next_truth_with_its_bytes_and_lost_frames_leave_theirs() {
        let mut j = TruthJoin::new();
        for s in 0..4 {
            j.truth(truth(s, 4, s as u8));
        }
        // Frame 0 arrived; truth 1's frame was lost on the line; then truth 2's.
        assert!(j.frame(0, &truth(0, 4, 0).frame));
        assert!(j.frame(1, &truth(2, 4, 2).frame));
        assert_eq!(j.truth_of(0), Some((0.0, 2, 1000, 2.0)));
        assert_eq!(j.truth_of(1), Some((0.04, 2, 1002, 4.0)));
        assert!(!j.last_frame_seen);
        // A frame altered on the line matches no truth.
        assert!(!j.frame(2, &truth(9, 4, 99).frame));
        j.unmatched(2);
        assert_eq!(j.truth_of(2), None);
        assert!(j.frame(3, &truth(3, 4, 3).frame));
        assert!(j.last_frame_seen, "truth 3 is the scenario's last");
        assert_eq!((j.truths, j.frames, j.unmatched, j.max_frame_seq), (4, 4, 1, Some(3)));
        // The ring keeps only the recent frames: an old seq's slot belongs to a new one.
        let old = 3 + RING as u64;
        j.truth(truth(old, 1000, 7));
        assert!(j.frame(old, &truth(old, 1000, 7).frame));
        assert_eq!(j.truth_of(3), None);
    }

    #[test]
    fn pending_truths_are_bounded() {
        let mut j = TruthJoin::new();
        for s in 0..(3 * RING as u64) {
            j.truth(truth(s, u64::MAX, (s % 251) as u8));
        }
        assert_eq!(j.pending.len(), RING);
        assert_eq!(j.pending.front().map(|t| t.seq), Some(2 * RING as u64));
    }

    const S: u64 = 1_000_000_000;

    fn progress() -> Progress<'static> {
        Progress {
            now_ns: 100 * S,
            start_ns: 0,
            sim_running: false,
            sim_sent_all: false,
            last_diagnosis_ns: 99 * S,
            shutdown: false,
            scenario_done: false,
            failure: None,
        }
    }

    #[test]
    fn a_run_ends_for_one_reason_in_order() {
        assert_eq!(end_of(&progress(), None), None);
        assert_eq!(end_of(&progress(), Some(100.0)), Some(End::Duration));
        assert_eq!(end_of(&progress(), Some(100.5)), None);
        let p = Progress { failure: Some("estimator exited"), ..progress() };
        assert_eq!(end_of(&p, Some(1.0)), Some(End::Failed("estimator exited".into())));
        let p = Progress { scenario_done: true, ..p };
        assert_eq!(end_of(&p, None), Some(End::ScenarioDone));
        let p = Progress { shutdown: true, ..p };
        assert_eq!(end_of(&p, None), Some(End::Requested));
    }

    #[test]
    fn a_silent_simulation_fails_after_ten_seconds_and_a_real_port_waits() {
        let quiet = Progress { last_diagnosis_ns: 89 * S, ..progress() };
        assert_eq!(end_of(&quiet, None), None, "a real line may be silent: stale, not the end");
        let sim = Progress { sim_running: true, ..quiet };
        assert!(
            matches!(end_of(&sim, None), Some(End::Failed(f)) if f.contains("no diagnosis for 10 s"))
        );
        let recent = Progress { last_diagnosis_ns: 91 * S, ..sim };
        assert_eq!(end_of(&recent, None), None);
    }

    #[test]
    fn a_scenario_whose_last_frame_was_lost_ends_once_drained() {
        let sent = Progress { sim_running: true, sim_sent_all: true, ..progress() };
        let draining = Progress { last_diagnosis_ns: 99 * S, ..sent };
        assert_eq!(end_of(&draining, None), None, "diagnoses still coming");
        let drained = Progress { last_diagnosis_ns: 97 * S, ..sent };
        assert_eq!(end_of(&drained, None), Some(End::ScenarioDone));
    }
}
