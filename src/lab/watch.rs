//! What the launcher watches in simulation ([`SimWatch`], the lab's
//! [`Watch`]): every frame, its truth and its diagnosis, so that the run can
//! be set against the injected faults. It holds constant memory however
//! long it runs: the timeline ([`SegmentTracker`]), the plots
//! ([`PlotData`]) and the latency histograms are computed as the data
//! streams, the join of frames with their truth ([`TruthJoin`]) keeps a
//! fixed ring, and `timeline.csv` is streamed to disk.

use std::fs::File;
use std::io::{BufWriter, Write as _};
use std::path::Path;
use std::time::Duration;

use shared::{Diagnosis, Frame, Inlet, RawFrame, Truth, monotonic_ns, topic};

use super::stream::PlotData;
use super::timeline::{Record, SETTLE_S, Segment, SegmentTracker};
use super::truth::TruthJoin;
use crate::latency::{E2E, Latency, stage_ns};
use crate::orchestra::run::{Node, Scenario, Watch};

/// The launcher's longest wait for a diagnosis in simulation.
const SIM_WAIT: Duration = Duration::from_millis(50);

/// The header of `timeline.csv`.
const TIMELINE_HEADER: &str = "seq,motor_time_s,true_class,reported_class,instant_class,r_ohm,ke_v_per_rpm,e2e_us,true_r_ohm,state";

/// In simulation the launcher sees every frame, its truth and its
/// diagnosis: the demo's timeline against the injected faults.
#[derive(Debug)]
pub struct SimWatch {
    truth: Inlet<Truth>,
    frames: Inlet<Frame>,
    diagnosis: Inlet<Diagnosis>,
    join: TruthJoin,
    segments: SegmentTracker,
    plot: PlotData,
    timeline: Option<BufWriter<File>>,
    latency: Latency,
    first_sample_ns: Option<u64>,
    diagnoses: u64,
    last_diagnosis: Option<Diagnosis>,
    last_seq: Option<u64>,
}

/// What a simulated run showed, once its processes have stopped.
#[derive(Debug)]
pub struct Seen {
    /// Diagnoses received (heartbeats not counted).
    pub diagnoses: u64,
    /// The last diagnosis (not a heartbeat).
    pub last_diagnosis: Option<Diagnosis>,
    /// The timeline against the truth.
    pub segments: Vec<Segment>,
    /// What the plots draw.
    pub plot: PlotData,
    /// The launcher's latency histograms (with the hop to the launcher).
    pub latency: Latency,
    /// Truths, frames and frames without a truth the launcher saw.
    pub counts: (u64, u64, u64),
}

impl SimWatch {
    /// Subscribes to the truth, the frames and the diagnoses of `instance`;
    /// streams the rows to `timeline` (a file) when given.
    pub fn open(
        node: &Node,
        instance: &str,
        budget_ns: u64,
        timeline: Option<&Path>,
    ) -> anyhow::Result<Self> {
        let timeline = match timeline {
            Some(p) => {
                let mut w = BufWriter::new(File::create(p)?);
                writeln!(w, "{TIMELINE_HEADER}")?;
                Some(w)
            }
            None => None,
        };
        Ok(Self {
            truth: Inlet::open(node, instance, topic::TRUTH)?,
            frames: Inlet::open(node, instance, topic::FRAMES)?,
            diagnosis: Inlet::open(node, instance, topic::DIAGNOSIS)?,
            join: TruthJoin::new(),
            segments: SegmentTracker::new(SETTLE_S, 60.0),
            plot: PlotData::new(),
            timeline,
            latency: Latency::new(budget_ns),
            first_sample_ns: None,
            diagnoses: 0,
            last_diagnosis: None,
            last_seq: None,
        })
    }

    /// Flushes `timeline.csv`; returns what was seen.
    pub fn finish(mut self) -> anyhow::Result<Seen> {
        if let Some(mut t) = self.timeline.take() {
            t.flush()?;
        }
        let j = &self.join;
        Ok(Seen {
            diagnoses: self.diagnoses,
            last_diagnosis: self.last_diagnosis,
            segments: self.segments.segments(),
            plot: self.plot,
            latency: self.latency,
            counts: (j.truths, j.frames, j.unmatched),
        })
    }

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

    /// Truth first, then frames, then diagnoses (the order they were made in).
    fn take(&mut self) -> anyhow::Result<usize> {
        for inlet in [self.truth.attach(), self.frames.attach(), self.diagnosis.attach()] {
            inlet?;
        }
        self.take_truth()?;
        self.take_frames()?;
        let mut n = 0;
        while let Some(d) = self.diagnosis.receive()? {
            let now = monotonic_ns();
            let d = *d;
            if d.is_heartbeat() {
                continue;
            }
            n += 1;
            if self.join.max_frame_seq.is_none_or(|m| m < d.seq) {
                // Its frame came after the frames were taken.
                self.take_truth()?;
                self.take_frames()?;
            }
            self.diagnosed(&d, now)?;
        }
        Ok(n)
    }

    /// One diagnosis, received at `now`: joined with its frame's truth,
    /// into the latency, the timeline, the plots and `timeline.csv`.
    fn diagnosed(&mut self, d: &Diagnosis, now: u64) -> anyhow::Result<()> {
        let truth = self.join.truth_of(d.seq);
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
            r_ohm: d.motor.r_ohm,
            ke_v_per_rpm: d.motor.ke_v_per_rpm,
            e2e_ns: stages[E2E],
        };
        self.diagnoses += 1;
        self.last_diagnosis = Some(*d);
        self.last_seq = Some(d.seq);
        // A frame without a truth (altered on the line past every check
        // of the protocol) has neither a true class nor a motor time:
        // it goes into timeline.csv (true class −1) and the count of
        // such frames, not into the timeline against the faults.
        if truth.is_some() {
            self.segments.push(&r);
            self.plot.push(&r);
        }
        if let Some(t) = &mut self.timeline {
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
        Ok(())
    }
}

impl Watch for SimWatch {
    fn wait(&mut self, _next_ns: u64) -> anyhow::Result<usize> {
        self.diagnosis.wait(SIM_WAIT)?;
        self.take()
    }

    fn scenario(&self) -> Scenario {
        let j = &self.join;
        Scenario {
            begun: j.last_truth.is_some(),
            sent_all: j.last_frame_sent,
            // The board has sent its last frame and its diagnosis is in.
            done: j.last_frame_seen && self.last_seq.is_some() && self.last_seq == j.max_frame_seq,
        }
    }

    fn drain(&mut self) -> anyhow::Result<()> {
        self.take().map(drop)
    }
}
