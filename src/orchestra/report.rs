//! What a run of one instance says at its end, formatted from what
//! happened ([`Outcome`]): the summary of `fdi run --port`
//! ([`port_summary`]), and the parts the lab's summary shares with it (the
//! latency, the link, the restarts, the files, an early stop).

use std::fmt::Write as _;

use shared::protocol::FRAME_WIRE_NS;

use super::run::{Outcome, PortRun, RunOptions};
use crate::latency::{E2E, Latency};

/// The latency table: the launcher's own in simulation, the classifier's
/// `latency.hlog` on a real port; then the deadline misses.
pub fn latency(s: &mut String, opts: &RunOptions, latency: &Latency) {
    let _ = writeln!(
        s,
        "\nLatency (budget {} ms; wire floor {:.3} ms{}):",
        opts.period_ms,
        FRAME_WIRE_NS as f64 / 1e6,
        if opts.simulated() { "" } else { "; from the classifier's latency.hlog of this run" }
    );
    *s += &latency.table();
    let e2e = &latency.total[E2E];
    if !e2e.is_empty() {
        let _ = writeln!(
            s,
            "end-to-end p50 / wire floor = {:.3}; deadline misses (later than {} ms): {} of {}",
            e2e.value_at_quantile(0.5) as f64 / FRAME_WIRE_NS as f64,
            opts.period_ms,
            latency.deadline_misses,
            e2e.len()
        );
    }
    if opts.lossless() {
        let _ = writeln!(
            s,
            "(fast mode: frames are not paced, so latencies are not those of a real line)"
        );
    }
}

/// The link's counters, from its last report.
pub fn link<W>(s: &mut String, outcome: &Outcome<W>) {
    if let Some(l) = &outcome.link {
        let _ = writeln!(
            s,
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
}

/// The restarts, the diagnosis log and the state directory (with `more`
/// files of the lab), and why the run stopped early.
pub fn ending<W>(s: &mut String, opts: &RunOptions, outcome: &Outcome<W>, more: &str) {
    let restarts: Vec<String> =
        outcome.restarts.iter().filter(|r| r.1 > 0).map(|(n, r)| format!("{n} {r}")).collect();
    if !restarts.is_empty() {
        let _ = writeln!(s, "Restarts: {}", restarts.join(", "));
    }
    let dir = &opts.state_dir;
    let diag_log = opts.log.clone().unwrap_or_else(|| dir.join("diagnosis.csv"));
    let _ = writeln!(
        s,
        "\nDiagnosis log: {}\nState directory {}: diagnosis.csv, frames.csv, latency.hlog (each rotated), estimator.ckpt, classifier.state, *.log{more}",
        diag_log.display(),
        dir.display(),
    );
    if let Some(f) = &outcome.failure {
        let _ = writeln!(s, "\nSTOPPED EARLY: {f}");
    }
}

/// The summary of `fdi run --port`: the diagnoses and the last state the
/// classifier reported, the latency, the link, the restarts and the files.
pub fn port_summary(opts: &RunOptions, r: &PortRun) -> String {
    let stats = r.outcome.stats.as_ref();
    let mut s = String::new();
    let _ = writeln!(
        s,
        "{} diagnoses; last state {}",
        stats.map_or(0, |s| s.diagnoses),
        stats.map_or("none", |s| s.state().as_str())
    );
    latency(&mut s, opts, &r.latency);
    link(&mut s, &r.outcome);
    ending(&mut s, opts, &r.outcome, "");
    s
}
