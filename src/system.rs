//! The whole system on one instance: board-sim (or a real board),
//! acquisition, estimator and classifier as separate processes, with the
//! launcher watching the diagnoses, the link and (in simulation) the frames
//! and the truth.
//!
//! The launcher holds constant memory however long it runs: the timeline
//! against the injected faults ([`SegmentTracker`]), the plots
//! ([`PlotData`]) and the latency histograms are computed as the data
//! streams; the join of frames with their truth keeps a fixed ring.
//! `timeline.csv` (simulation only) is streamed to disk. `fdi run`
//! supervises its processes: one that exits is started again with backoff.

use std::collections::VecDeque;
use std::fmt::Write as _;
use std::io::Write as _;
use std::path::PathBuf;
use std::time::Duration;

use shared::{
    Diagnosis, DiagnosisState, Frame, Inlet, InstanceLock, LinkHealth, RawFrame, StorageConfig,
    Topic, Truth, monotonic_ns, shutdown,
};

use shared::args::{self, AcquisitionArgs, BoardSimArgs, ClassifierArgs, EstimatorArgs};

use crate::latency::{E2E, Latency, stage_ns};
use crate::procs::{Backoff, LogSpec, Proc, Stdout, binaries_dir, usage};
use crate::report::{Record, SETTLE_S, Segment, SegmentTracker, format_segments};
use crate::stream::PlotData;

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

/// The launcher's own subscriptions and what it makes of them.
struct Observer {
    /// Frames and truth: simulation only.
    sim: Option<(Inlet<Truth>, Inlet<Frame>)>,
    diagnosis: Inlet<Diagnosis>,
    link: Inlet<LinkHealth>,
    pending: VecDeque<Truth>,
    /// Per frame seq % RING: (seq, motor time, true class, true sample instant).
    ring: Vec<Option<(u64, f64, u32, u64)>>,
    max_frame_seq: Option<u64>,
    segments: SegmentTracker,
    plot: PlotData,
    timeline: Option<std::io::BufWriter<std::fs::File>>,
    diagnoses: u64,
    last_diagnosis: Option<shared::Diagnosis>,
    last_seq: Option<u64>,
    last_state: Option<DiagnosisState>,
    latency: Latency,
    last_link: Option<LinkHealth>,
    last_truth: Option<u64>,
    /// The scenario's last frame has come through acquisition.
    last_frame_seen: bool,
    first_sample_ns: Option<u64>,
    truths_seen: u64,
    frames_seen: u64,
    frames_unmatched: u64,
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
            Some((
                Inlet::open(node, instance, Topic::Truth)?,
                Inlet::open(node, instance, Topic::Frames)?,
            ))
        } else {
            None
        };
        let timeline = match timeline {
            Some(p) => {
                let mut w = std::io::BufWriter::new(std::fs::File::create(&p)?);
                writeln!(
                    w,
                    "seq,motor_time_s,true_class,reported_class,instant_class,r_ohm,ke_v_per_rpm,e2e_us"
                )?;
                Some(w)
            }
            None => None,
        };
        Ok(Self {
            sim,
            diagnosis: Inlet::open(node, instance, Topic::Diagnosis)?,
            link: Inlet::open(node, instance, Topic::Link)?,
            pending: VecDeque::with_capacity(RING),
            ring: vec![None; RING],
            max_frame_seq: None,
            segments: SegmentTracker::new(SETTLE_S, 60.0),
            plot: PlotData::new(),
            timeline,
            diagnoses: 0,
            last_diagnosis: None,
            last_seq: None,
            last_state: None,
            latency: Latency::new(budget_ns),
            last_link: None,
            last_truth: None,
            last_frame_seen: false,
            first_sample_ns: None,
            truths_seen: 0,
            frames_seen: 0,
            frames_unmatched: 0,
        })
    }

    fn attach(&self) -> anyhow::Result<()> {
        if let Some((truth, frames)) = &self.sim {
            truth.attach()?;
            frames.attach()?;
        }
        self.diagnosis.attach()?;
        self.link.attach()?;
        Ok(())
    }

    fn take_truth(&mut self) -> anyhow::Result<()> {
        let Some((truth, _)) = &self.sim else { return Ok(()) };
        while let Some(t) = truth.receive()? {
            let t = *t;
            self.last_truth = Some(t.seq);
            if self.pending.len() == RING {
                // Truths nobody matched (frames lost on the line).
                self.pending.pop_front();
            }
            self.pending.push_back(t);
            self.truths_seen += 1;
        }
        Ok(())
    }

    /// Takes the waiting frames and joins each with its truth: the next
    /// truth with the same bytes (frames lost on the line leave truths that
    /// nobody matches).
    fn take_frames(&mut self) -> anyhow::Result<()> {
        loop {
            let Some((_, frames)) = &self.sim else { return Ok(()) };
            let Some(f) = frames.receive()? else { return Ok(()) };
            let f = *f;
            self.frames_seen += 1;
            let bytes = RawFrame::from(f.raw).encode();
            let mut found = self.pending.iter().take(256).position(|t| t.frame == bytes);
            if found.is_none() {
                // Its truth may have come after the truth queue was drained.
                self.take_truth()?;
                found = self.pending.iter().take(256).position(|t| t.frame == bytes);
            }
            let info = found.map(|i| {
                let t = self.pending[i];
                self.pending.drain(..=i);
                if t.seq + 1 == t.total_frames {
                    self.last_frame_seen = true;
                }
                (f.seq, t.motor_time_s, t.class, t.sample_ns)
            });
            if info.is_none() {
                self.frames_unmatched += 1;
            }
            self.ring[f.seq as usize % RING] = info;
            self.max_frame_seq = Some(self.max_frame_seq.map_or(f.seq, |m| m.max(f.seq)));
        }
    }

    fn truth_of(&self, seq: u64) -> Option<(f64, u32, u64)> {
        self.ring[seq as usize % RING].filter(|e| e.0 == seq).map(|e| (e.1, e.2, e.3))
    }

    /// Waits up to `wait` for a diagnosis, then takes everything waiting:
    /// truth first, then frames, then diagnoses (the order they were made in).
    fn poll(&mut self, wait: Duration) -> anyhow::Result<usize> {
        self.diagnosis.wait(wait)?;
        self.attach()?;
        self.take_truth()?;
        self.take_frames()?;
        let mut n = 0;
        while let Some(d) = self.diagnosis.receive()? {
            let now = monotonic_ns();
            let d = *d;
            self.last_state = Some(d.state());
            if d.is_heartbeat() {
                continue;
            }
            n += 1;
            if self.sim.is_some() && self.max_frame_seq.is_none_or(|m| m < d.seq) {
                // Its frame came after the frames were taken.
                self.take_truth()?;
                self.take_frames()?;
            }
            let truth = self.truth_of(d.seq);
            let sample_ns = truth.map_or(d.stamps.sample_ns, |t| t.2);
            let first = *self.first_sample_ns.get_or_insert(d.stamps.sample_ns);
            let stages = stage_ns(&d.stamps, sample_ns, now);
            if d.stamps.frame_received_ns != 0 {
                self.latency.record(&stages);
            }
            let r = Record {
                seq: d.seq,
                motor_time_s: truth
                    .map_or(d.stamps.sample_ns.saturating_sub(first) as f64 / 1e9, |t| t.0),
                true_class: truth.map_or(-1, |t| t.1 as i32),
                reported: d.reported_class,
                instant: d.instant_class,
                r_ohm: d.r_ohm,
                ke_v_per_rpm: d.ke_v_per_rpm,
                e2e_ns: stages[E2E],
            };
            self.diagnoses += 1;
            self.last_diagnosis = Some(d);
            self.last_seq = Some(d.seq);
            if self.sim.is_some() {
                self.segments.push(&r);
                self.plot.push(&r);
            }
            if let Some(w) = &mut self.timeline {
                writeln!(
                    w,
                    "{},{:.3},{},{},{},{},{},{:.1}",
                    r.seq,
                    r.motor_time_s,
                    r.true_class,
                    r.reported,
                    r.instant,
                    r.r_ohm,
                    r.ke_v_per_rpm,
                    r.e2e_ns as f64 / 1e3
                )?;
            }
        }
        while let Some(l) = self.link.receive()? {
            self.last_link = Some(*l);
        }
        Ok(n)
    }

    /// In simulation: the board has sent its last frame and its diagnosis is in.
    fn scenario_done(&self) -> bool {
        self.sim.is_some()
            && self.last_frame_seen
            && self.last_seq.is_some()
            && self.last_seq == self.max_frame_seq
    }
}

/// Fails if a process of `instance` runs already (the launcher's own lock
/// is taken by the caller): one line naming the instance and the process.
fn check_not_running(instance: &str, kinds: &[&str]) -> anyhow::Result<()> {
    for kind in kinds {
        if let Some(holder) = InstanceLock::holder(instance, kind) {
            anyhow::bail!(
                "instance {instance} is already running: {holder} holds {}; stop it first or choose another --instance",
                shared::lock::lock_path(instance, kind).display()
            );
        }
    }
    Ok(())
}

/// Runs the system until the scenario's end, `duration`, Ctrl-C, or (not
/// supervised) a process failing; stops every process cleanly; writes and
/// prints the summary.
pub fn run(opts: &RunOptions) -> anyhow::Result<RunResult> {
    let sim = matches!(opts.source, Source::Sim { .. });
    // One launcher per instance, and none while its processes run elsewhere
    // (by hand or under systemd): checked before anything starts.
    let _lock = InstanceLock::acquire(&opts.instance, "fdi")?;
    let mut kinds = vec!["acquisition", "estimator", "classifier"];
    if sim {
        kinds.push("board-sim");
    }
    check_not_running(&opts.instance, &kinds)?;
    std::fs::create_dir_all(&opts.state_dir)?;
    let dir = &opts.state_dir;
    let bins = binaries_dir(&kinds)?;
    let node = shared::ipc::node("fdi-launcher")?;
    let budget_ns = u64::from(opts.period_ms) * 1_000_000;
    let timeline = (sim && opts.plots).then(|| dir.join("timeline.csv"));
    let mut obs = Observer::open(&node, &opts.instance, budget_ns, sim, timeline)?;
    let lossless = opts.lossless || matches!(opts.source, Source::Sim { fast: true, .. });
    let common = shared::args::Common {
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
    let mut procs: Vec<Proc> = Vec::new();

    // board-sim first: acquisition opens its line at start.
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
            let mut p = Proc::start_typed(&bins, &a, Stdout::Piped, log("board-sim"))?;
            p.wait_line("ready")?;
            procs.push(p);
            // A simulated scenario starts from a fresh motor: a checkpoint or
            // warm state left in the same folder would be another motor's.
            for f in ["estimator.ckpt", "classifier.state"] {
                let _ = std::fs::remove_file(dir.join(f));
            }
            link.display().to_string()
        }
        Source::Port(p) => p.clone(),
    };
    obs.attach()?;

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
    procs.push(Proc::start_typed(&bins, &a, out, log("classifier"))?);

    let a = EstimatorArgs { common: common.clone(), ..EstimatorArgs::default() };
    procs.push(Proc::start_typed(&bins, &a, Stdout::Null, log("estimator"))?);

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
    procs.push(Proc::start_typed(&bins, &a, Stdout::Null, log("acquisition"))?);

    let start_ns = monotonic_ns();
    let mut backoff: Vec<Backoff> = procs.iter().map(|_| Backoff::started(start_ns)).collect();
    let mut last_diag_ns = start_ns;
    let mut failure: Option<String> = None;
    let mut usage_seen: Vec<(&'static str, Option<(Duration, u64)>)> = Vec::new();
    loop {
        let n = obs.poll(Duration::from_millis(50))?;
        let now = monotonic_ns();
        if n > 0 {
            last_diag_ns = now;
        }
        if shutdown::requested() || obs.scenario_done() {
            break;
        }
        // A simulated scenario whose end never shows: stop 10 s after the last diagnosis.
        if sim && obs.last_truth.is_some() && now - last_diag_ns > 10_000_000_000 {
            failure = Some("no diagnosis for 10 s; stopping (see the process logs)".into());
            break;
        }
        if opts.duration.is_some_and(|d| (now - start_ns) as f64 / 1e9 >= d) {
            break;
        }
        for (p, b) in procs.iter_mut().zip(backoff.iter_mut()) {
            if b.due_ns.is_some() {
                if b.due(now) {
                    match p.restart() {
                        Ok(()) => eprintln!("fdi: {} restarted (restart {})", p.name, p.restarts),
                        Err(e) => {
                            eprintln!("fdi: restarting {} failed ({e:#}); trying again", p.name);
                            b.retry(now);
                        }
                    }
                }
                continue;
            }
            let Some(st) = p.exited() else { continue };
            if !opts.supervise || p.name == "board-sim" {
                failure = Some(format!("{} exited ({st}); see {}", p.name, p.log_path().display()));
                break;
            }
            let delay = b.exited(now);
            eprintln!(
                "fdi: {} exited ({st}); restarting it in {:.0} s (see {})",
                p.name,
                delay.as_secs_f64(),
                p.log_path().display()
            );
        }
        if failure.is_some() {
            break;
        }
    }
    for p in &procs {
        usage_seen.push((p.name, usage(p.pid())));
    }
    // Stop in order: acquisition returns the token, then the rest.
    for name in ["acquisition", "estimator", "classifier", "board-sim"] {
        if let Some(p) = procs.iter_mut().find(|p| p.name == name) {
            let st = p.stop(Duration::from_secs(5));
            if !st.success() && failure.is_none() && !shutdown::requested() {
                failure = Some(format!("{name} stopped with {st}; see {}", p.log_path().display()));
            }
        }
    }
    let _ = obs.poll(Duration::from_millis(1));
    if let Some(mut w) = obs.timeline.take() {
        w.flush()?;
    }

    let segs = obs.segments.segments();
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
            obs.truths_seen, obs.frames_seen, obs.frames_unmatched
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
        "\nLatency (budget {} ms; wire floor {:.3} ms):",
        opts.period_ms,
        shared::protocol::FRAME_WIRE_NS as f64 / 1e6
    );
    summary += &obs.latency.table();
    let e2e = &obs.latency.total[E2E];
    if !e2e.is_empty() {
        let _ = writeln!(
            summary,
            "end-to-end p50 / wire floor = {:.3}; deadline misses (later than {} ms): {} of {}",
            e2e.value_at_quantile(0.5) as f64 / shared::protocol::FRAME_WIRE_NS as f64,
            opts.period_ms,
            obs.latency.deadline_misses,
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
    let restarts: Vec<String> = procs
        .iter()
        .filter(|p| p.restarts > 0)
        .map(|p| format!("{} {}", p.name, p.restarts))
        .collect();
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
    if sim && opts.plots {
        match crate::plots::draw_all_stream(dir, &obs.plot, &obs.latency) {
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
        latency: obs.latency,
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
