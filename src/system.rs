//! The whole system on one instance: board-sim (or a real board),
//! acquisition, estimator and classifier as separate processes, with the
//! launcher watching the diagnosis, the frames and (in simulation) the truth.

use std::collections::VecDeque;
use std::fmt::Write as _;
use std::io::Write as _;
use std::path::{Path, PathBuf};
use std::time::Duration;

use hdrhistogram::serialization::V2DeflateSerializer;
use hdrhistogram::serialization::interval_log::{IntervalLogWriterBuilder, Tag};
use shared::{Diagnosis, Frame, Inlet, LinkHealth, RawFrame, Topic, Truth, monotonic_ns, shutdown};

use crate::latency::{E2E, Latency, stage_ns};
use crate::procs::{Proc, Stdout, binaries_dir, usage};
use crate::report::{Record, SETTLE_S, format_segments, segments};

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
    /// Directory for logs, records, histograms and the summary.
    pub out: PathBuf,
    /// Config file handed to every process.
    pub config: Option<PathBuf>,
    /// Screen.
    pub screen: Screen,
    /// Stop after this many seconds (wall time); by default at the scenario's end or Ctrl-C.
    pub duration: Option<f64>,
    /// Diagnosis log file; by default `<out>/diagnosis.csv`.
    pub log: Option<PathBuf>,
    /// Frame period (ms) (the latency budget).
    pub period_ms: u8,
    /// Draw the PNG plots at the end.
    pub plots: bool,
}

/// What a run measured.
#[derive(Debug)]
pub struct RunResult {
    /// The diagnoses joined with the truth.
    pub records: Vec<Record>,
    /// Latency histograms.
    pub latency: Latency,
    /// Last link-health report.
    pub link: Option<LinkHealth>,
    /// CPU time and peak memory per process, read just before stopping.
    pub usage: Vec<(&'static str, Option<(Duration, u64)>)>,
    /// The printed summary.
    pub summary: String,
}

/// The launcher's own subscriptions.
struct Observer {
    truth: Inlet<Truth>,
    frames: Inlet<Frame>,
    diagnosis: Inlet<Diagnosis>,
    link: Inlet<LinkHealth>,
    pending: VecDeque<Truth>,
    /// Per frame seq: (motor time, true class, true sample instant).
    frame_truth: Vec<Option<(f64, u32, u64)>>,
    records: Vec<Record>,
    latency: Latency,
    last_link: Option<LinkHealth>,
    total_frames: Option<u64>,
    last_truth: Option<u64>,
    /// The scenario's last frame has come through acquisition.
    last_frame_seen: bool,
    first_sample_ns: Option<u64>,
    sim: bool,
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
    ) -> anyhow::Result<Self> {
        Ok(Self {
            truth: Inlet::open(node, instance, Topic::Truth)?,
            frames: Inlet::open(node, instance, Topic::Frames)?,
            diagnosis: Inlet::open(node, instance, Topic::Diagnosis)?,
            link: Inlet::open(node, instance, Topic::Link)?,
            pending: VecDeque::new(),
            frame_truth: Vec::new(),
            records: Vec::new(),
            latency: Latency::new(budget_ns),
            last_link: None,
            total_frames: None,
            last_truth: None,
            last_frame_seen: false,
            first_sample_ns: None,
            sim,
            truths_seen: 0,
            frames_seen: 0,
            frames_unmatched: 0,
        })
    }

    fn attach(&self) -> anyhow::Result<()> {
        self.truth.attach()?;
        self.frames.attach()?;
        self.diagnosis.attach()?;
        self.link.attach()?;
        Ok(())
    }

    fn take_truth(&mut self) -> anyhow::Result<()> {
        while let Some(t) = self.truth.receive()? {
            let t = *t;
            self.total_frames = Some(t.total_frames);
            self.last_truth = Some(t.seq);
            self.pending.push_back(t);
            self.truths_seen += 1;
        }
        Ok(())
    }

    /// Takes the waiting frames and joins each with its truth: the next
    /// truth with the same bytes (frames lost on the line leave truths that
    /// nobody matches).
    fn take_frames(&mut self) -> anyhow::Result<()> {
        while let Some(f) = self.frames.receive()? {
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
                (t.motor_time_s, t.class, t.sample_ns)
            });
            if self.sim && info.is_none() {
                self.frames_unmatched += 1;
            }
            let seq = f.seq as usize;
            if self.frame_truth.len() <= seq {
                self.frame_truth.resize(seq + 1, None);
            }
            self.frame_truth[seq] = info;
        }
        Ok(())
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
            n += 1;
            if self.frame_truth.len() <= d.seq as usize {
                // Its frame came after the frames were taken.
                self.take_truth()?;
                self.take_frames()?;
            }
            let truth = self.frame_truth.get(d.seq as usize).copied().flatten();
            let sample_ns = truth.map_or(d.stamps.sample_ns, |t| t.2);
            let first = *self.first_sample_ns.get_or_insert(d.stamps.sample_ns);
            let stages = stage_ns(&d.stamps, sample_ns, now);
            if d.stamps.frame_received_ns != 0 {
                self.latency.record(&stages);
            }
            self.records.push(Record {
                seq: d.seq,
                motor_time_s: truth
                    .map_or(d.stamps.sample_ns.saturating_sub(first) as f64 / 1e9, |t| t.0),
                true_class: truth.map_or(-1, |t| t.1 as i32),
                reported: d.reported_class,
                instant: d.instant_class,
                r_ohm: d.r_ohm,
                ke_v_per_rpm: d.ke_v_per_rpm,
                e2e_ns: stages[E2E],
            });
        }
        while let Some(l) = self.link.receive()? {
            self.last_link = Some(*l);
        }
        Ok(n)
    }

    /// In simulation: the board has sent its last frame and its diagnosis is in.
    fn scenario_done(&self) -> bool {
        self.sim
            && self.last_frame_seen
            && self.records.last().is_some_and(|r| self.frame_truth.len() as u64 == r.seq + 1)
    }
}

fn arg(s: &str) -> String {
    s.to_owned()
}

/// Runs the system until the scenario's end, `duration`, Ctrl-C, or a
/// process failing; stops every process cleanly; writes and prints the summary.
pub fn run(opts: &RunOptions) -> anyhow::Result<RunResult> {
    std::fs::create_dir_all(&opts.out)?;
    let bins = binaries_dir()?;
    let node = shared::ipc::node("fdi-launcher")?;
    let sim = matches!(opts.source, Source::Sim { .. });
    let budget_ns = u64::from(opts.period_ms) * 1_000_000;
    let mut obs = Observer::open(&node, &opts.instance, budget_ns, sim)?;
    let lossless = matches!(opts.source, Source::Sim { fast: true, .. });
    let common = |v: &mut Vec<String>| {
        v.extend([arg("--instance"), opts.instance.clone()]);
        if let Some(c) = &opts.config {
            v.extend([arg("--config"), c.display().to_string()]);
        }
        if lossless {
            v.push(arg("--lossless"));
        }
    };
    let log = |name: &str| opts.out.join(format!("{name}.log"));
    let mut procs: Vec<Proc> = Vec::new();

    // board-sim first: acquisition opens its line at start.
    let port = match &opts.source {
        Source::Sim { scenario, seed, profile, fast } => {
            let link = opts.out.join("tty");
            let mut a = vec![
                arg("--link"),
                link.display().to_string(),
                arg("--scenario"),
                scenario.clone(),
                arg("--seed"),
                seed.to_string(),
                arg("--profile"),
                profile.clone(),
                arg("--instance"),
                opts.instance.clone(),
                arg("--linger"),
                arg("30"),
            ];
            if *fast {
                a.push(arg("--fast"));
            }
            let mut p = Proc::start(
                "board-sim",
                &bins.join("board-sim"),
                &a,
                &log("board-sim"),
                Stdout::Piped,
            )?;
            p.wait_line("ready")?;
            procs.push(p);
            link.display().to_string()
        }
        Source::Port(p) => p.clone(),
    };
    obs.attach()?;

    let diag_log = opts.log.clone().unwrap_or_else(|| opts.out.join("diagnosis.csv"));
    let mut a = vec![arg("--log"), diag_log.display().to_string(), arg("--screen")];
    a.push(arg(match opts.screen {
        Screen::Tui => "tui",
        Screen::Plain => "plain",
        Screen::Off => "off",
    }));
    common(&mut a);
    let out = if opts.screen == Screen::Off { Stdout::Log } else { Stdout::Inherit };
    procs.push(Proc::start("classifier", &bins.join("classifier"), &a, &log("classifier"), out)?);

    // A simulated scenario starts from a fresh motor: an old checkpoint in
    // the same directory would be another motor's. A real board resumes.
    let checkpoint = opts.out.join("estimator.ckpt");
    if sim && checkpoint.exists() {
        std::fs::remove_file(&checkpoint)?;
    }
    let mut a = vec![arg("--checkpoint"), checkpoint.display().to_string()];
    common(&mut a);
    procs.push(Proc::start(
        "estimator",
        &bins.join("estimator"),
        &a,
        &log("estimator"),
        Stdout::Log,
    )?);

    let mut a = vec![
        arg("--port"),
        port.clone(),
        arg("--record"),
        opts.out.join("frames.csv").display().to_string(),
    ];
    common(&mut a);
    if lossless {
        // The estimator and this launcher: both must see the first frame.
        a.extend([arg("--wait-subscribers"), arg("2")]);
    }
    procs.push(Proc::start(
        "acquisition",
        &bins.join("acquisition"),
        &a,
        &log("acquisition"),
        Stdout::Log,
    )?);

    // The .hlog: one interval a second, a tagged histogram per stage.
    let mut hlog_file = std::fs::File::create(opts.out.join("latency.hlog"))?;
    let mut serializer = V2DeflateSerializer::new();
    let mut hlog = IntervalLogWriterBuilder::new()
        .add_comment("fdi latency per stage [ns]; tags name the stages")
        .with_start_time(std::time::SystemTime::now())
        .with_base_time(std::time::SystemTime::now())
        .begin_log_with(&mut hlog_file, &mut serializer)
        .map_err(|e| anyhow::anyhow!("writing latency.hlog: {e:?}"))?;
    let tags = [
        "wire",
        "acquisition",
        "hop-frames",
        "estimator",
        "hop-estimates",
        "classifier",
        "end-to-end",
        "hop-diagnosis",
    ];

    let start_ns = monotonic_ns();
    let mut interval_start_ns = start_ns;
    let mut last_diag_ns = start_ns;
    let mut failure: Option<String> = None;
    let mut usage_seen: Vec<(&'static str, Option<(Duration, u64)>)> = Vec::new();
    loop {
        let n = obs.poll(Duration::from_millis(50))?;
        let now = monotonic_ns();
        if n > 0 {
            last_diag_ns = now;
        }
        if now - interval_start_ns >= 1_000_000_000 {
            let start = Duration::from_nanos(interval_start_ns - start_ns);
            let dur = Duration::from_nanos(now - interval_start_ns);
            for (h, tag) in obs.latency.interval.iter_mut().zip(tags) {
                if !h.is_empty() {
                    hlog.write_histogram(h, start, dur, Tag::new(tag))
                        .map_err(|e| anyhow::anyhow!("writing latency.hlog: {e:?}"))?;
                    h.reset();
                }
            }
            interval_start_ns = now;
        }
        if shutdown::requested() {
            break;
        }
        if obs.scenario_done() {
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
        if let Some((name, st)) = procs.iter_mut().find_map(|p| p.exited().map(|st| (p.name, st))) {
            failure = Some(format!("{name} exited ({st}); see {}", log(name).display()));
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
                failure = Some(format!("{name} stopped with {st}; see {}", log(name).display()));
            }
        }
    }
    let _ = obs.poll(Duration::from_millis(1));
    // The last, partial interval.
    let now = monotonic_ns();
    for (h, tag) in obs.latency.interval.iter_mut().zip(tags) {
        if !h.is_empty() {
            let start = Duration::from_nanos(interval_start_ns - start_ns);
            hlog.write_histogram(
                h,
                start,
                Duration::from_nanos(now - interval_start_ns),
                Tag::new(tag),
            )
            .map_err(|e| anyhow::anyhow!("writing latency.hlog: {e:?}"))?;
            h.reset();
        }
    }
    drop(hlog);

    let mut summary = String::new();
    if sim {
        let segs = segments(&obs.records, SETTLE_S, 60.0);
        let _ = writeln!(
            summary,
            "Diagnosis against the injected faults ({} diagnoses):",
            obs.records.len()
        );
        summary += &format_segments(&segs, SETTLE_S, 60.0);
    } else {
        let _ = writeln!(summary, "{} diagnoses", obs.records.len());
    }
    if sim {
        let _ = writeln!(
            summary,
            "(launcher saw {} truths, {} frames, {} frames without a truth: lost or altered on the line)",
            obs.truths_seen, obs.frames_seen, obs.frames_unmatched
        );
    }
    let _ = writeln!(summary, "\nLatency (budget {} ms; wire floor 5.729 ms):", opts.period_ms);
    summary += &obs.latency.table();
    let e2e = &obs.latency.total[E2E];
    if !e2e.is_empty() {
        let _ = writeln!(
            summary,
            "end-to-end p50 / wire floor = {:.3}; deadline misses (later than {} ms): {} of {}",
            e2e.value_at_quantile(0.5) as f64 / 5_729_166.0,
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
    let _ = writeln!(
        summary,
        "\nDiagnosis log: {}\nFiles in {}: timeline.csv, frames.csv, latency.hlog, summary.txt, *.log",
        diag_log.display(),
        opts.out.display()
    );
    if let Some(f) = &failure {
        let _ = writeln!(summary, "\nSTOPPED EARLY: {f}");
    }
    write_timeline(&opts.out.join("timeline.csv"), &obs.records)?;
    if opts.plots {
        match crate::plots::draw_all(&opts.out, &obs.records, &obs.latency) {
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
    }
    std::fs::write(opts.out.join("summary.txt"), &summary)?;
    let result = RunResult {
        records: obs.records,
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

/// `timeline.csv`: one row per diagnosis, joined with the truth.
pub fn write_timeline(path: &Path, records: &[Record]) -> std::io::Result<()> {
    let mut w = std::io::BufWriter::new(std::fs::File::create(path)?);
    writeln!(
        w,
        "seq,motor_time_s,true_class,reported_class,instant_class,r_ohm,ke_v_per_rpm,e2e_us"
    )?;
    for r in records {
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
    w.flush()
}
