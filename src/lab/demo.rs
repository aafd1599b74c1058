//! A watched run on board-sim: `fdi demo`, `fdi bench latency` on one
//! motor, and each run of `fdi bench diagnosis`.
//!
//! Each step either acts or reports: [`run_sim`] runs the instance with the
//! lab's [`SimWatch`] and returns what happened; [`summary`] formats it;
//! [`draw`] draws the plots; [`demo`] does the three in order and writes
//! `summary.txt`.

use std::fmt::Write as _;

use shared::DiagnosisState;

use super::plots;
use super::timeline::{SETTLE_S, format_segments};
use super::watch::{Seen, SimWatch};
use crate::orchestra::report;
use crate::orchestra::run::{Outcome, RunOptions, run};

/// A watched run and what it leaves.
#[derive(Debug, Clone)]
pub struct DemoOptions {
    /// The run (its source a simulation).
    pub run: RunOptions,
    /// Draw the PNG plots at the end.
    pub plots: bool,
    /// Write `timeline.csv` and `summary.txt` in the run's folder.
    pub files: bool,
}

/// What a watched run did, and its summary.
#[derive(Debug)]
pub struct Demo {
    /// What happened.
    pub outcome: Outcome<Seen>,
    /// The printed summary.
    pub summary: String,
}

/// Runs the simulation of `opts` to its end with the lab's watch (and
/// `timeline.csv` when `timeline`); returns what happened.
pub fn run_sim(opts: &RunOptions, timeline: bool) -> anyhow::Result<Outcome<Seen>> {
    let path = timeline.then(|| opts.state_dir.join("timeline.csv"));
    let outcome =
        run(opts, |node| SimWatch::open(node, &opts.instance, opts.budget_ns(), path.as_deref()))?;
    outcome.map_watch(SimWatch::finish)
}

/// The summary of a simulated run: the timeline against the injected
/// faults, the latency, the link and the line, the restarts and the files
/// (`timeline.csv` and `summary.txt` among them when `files`).
pub fn summary(opts: &RunOptions, o: &Outcome<Seen>, files: bool) -> String {
    let seen = &o.watch;
    let mut s = String::new();
    let _ = writeln!(s, "Diagnosis against the injected faults ({} diagnoses):", seen.diagnoses);
    s += &format_segments(&seen.segments, SETTLE_S, 60.0);
    let (truths, frames, unmatched) = seen.counts;
    let _ = writeln!(
        s,
        "(launcher saw {truths} truths, {frames} frames, {unmatched} frames without a truth: lost or altered on the line)"
    );
    report::latency(&mut s, opts, &seen.latency);
    report::link(&mut s, o);
    if let Some(d) = seen.last_diagnosis.filter(|d| d.gated > 0 || d.ber > 0.0) {
        let _ = writeln!(
            s,
            "Line: bit-error rate ≈ {:.1e}, so ≈ {:.1e} frames per frame pass the checksum altered{}; {} frames gated out of the estimate",
            d.ber,
            d.undetected_rate,
            if d.state() == DiagnosisState::Degraded { " (degraded at the end)" } else { "" },
            d.gated
        );
    }
    report::ending(&mut s, opts, o, if files { ", timeline.csv, summary.txt" } else { "" });
    s
}

/// Draws the plots of `seen` in `dir`; returns the line naming them (or
/// why there are none).
pub fn draw(dir: &std::path::Path, seen: &Seen) -> String {
    match plots::draw_all_stream(dir, &seen.plot, &seen.latency) {
        Ok(files) => {
            let names: Vec<String> = files
                .iter()
                .filter_map(|f| f.file_name())
                .map(|f| f.to_string_lossy().into_owned())
                .collect();
            format!("Plots: {}\n", names.join(", "))
        }
        Err(e) => format!("Plots: {e}\n"),
    }
}

/// Runs the simulation, formats its summary, draws the plots and writes
/// `summary.txt` as `d` asks. A run that stopped early prints its summary
/// and fails.
pub fn demo(d: &DemoOptions) -> anyhow::Result<Demo> {
    let outcome = run_sim(&d.run, d.files)?;
    let mut summary = summary(&d.run, &outcome, d.files);
    if d.plots {
        summary += &draw(&d.run.state_dir, &outcome.watch);
    }
    if d.files {
        std::fs::write(d.run.state_dir.join("summary.txt"), &summary)?;
    }
    if let Some(f) = &outcome.failure {
        print!("{summary}");
        anyhow::bail!("{f}");
    }
    Ok(Demo { outcome, summary })
}
