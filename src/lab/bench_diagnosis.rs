//! `fdi bench diagnosis`: how fast and how right the diagnosis is, in
//! fast mode on board-sim, measured over the whole pipeline (the same
//! processes as a demo).
//!
//! - **Transitions**: for every ordered pair of classes (a, b), a ≠ b (20
//!   for the paper's five), and every seed: the motor settled in a (board-sim
//!   starts in a's thermal steady state), b injected abruptly at
//!   [`DiagnosisBench::before_s`], the run going on for
//!   [`DiagnosisBench::after_s`]. Per run: the isolation delay (injection
//!   until b is reported for good, i.e. from the start of the run of reports
//!   of b that lasts to the end) and the diagnoses that named a wrong class
//!   (neither a nor b).
//! - **Fault free**: [`DiagnosisBench::hours`] of class 0 (the paper
//!   profile's supply and ambient wander included): false alarms (a class
//!   other than 0 reported, counted per episode) per 24 h, and the changes
//!   the estimator detected.
//!
//! Every model given is measured alike. The rows go to `bench.csv` in the
//! output folder; the table is returned as text.

use std::fmt::Write as _;
use std::path::{Path, PathBuf};

use runtime::args::Screen;

use super::demo::{Demo, DemoOptions, demo};
use super::timeline::Segment;
use crate::orchestra::run::{RunOptions, SimBoard, Source};

/// What to run.
#[derive(Debug, Clone)]
pub struct DiagnosisBench {
    /// Seeds per transition: 1, 2, …, seeds. By default, 3.
    pub seeds: u64,
    /// Hours of motor time of the fault-free run (0: none). By default, 24.
    pub hours: f64,
    /// Models (`default`, `paper` or files). By default, both built-ins.
    pub models: Vec<String>,
    /// Classes (0..classes). By default, 5.
    pub classes: u32,
    /// Motor time before the injection (s). By default, 60.
    pub before_s: f64,
    /// Motor time after it (s). By default, 120.
    pub after_s: f64,
    /// Run the transitions (false: the fault-free run only). By default, true.
    pub transitions: bool,
    /// Output folder.
    pub out: PathBuf,
    /// A config file laid under each run's own (its `[classifier] model`
    /// is set per model).
    pub config: Option<PathBuf>,
}

impl DiagnosisBench {
    /// The defaults, writing to `out`.
    pub fn new(out: PathBuf) -> Self {
        Self {
            seeds: 3,
            hours: 24.0,
            models: vec!["default".into(), "paper".into()],
            classes: 5,
            before_s: 60.0,
            after_s: 120.0,
            transitions: true,
            out,
            config: None,
        }
    }
}

/// One transition run.
#[derive(Debug, Clone, PartialEq)]
pub struct TransitionRun {
    /// Model.
    pub model: String,
    /// Class before.
    pub from: u32,
    /// Class injected.
    pub to: u32,
    /// board-sim's seed.
    pub seed: u64,
    /// Injection → right class for good (s); `None`: not by the end.
    pub isolated_s: Option<f64>,
    /// Diagnoses after the injection that named a wrong class.
    pub wrong: usize,
    /// Diagnoses after the injection.
    pub count: usize,
}

/// The fault-free run of one model.
#[derive(Debug, Clone, PartialEq)]
pub struct FaultFreeRun {
    /// Model.
    pub model: String,
    /// Motor hours.
    pub hours: f64,
    /// Episodes of a class other than 0 reported.
    pub false_alarms: usize,
    /// Diagnoses that named another class.
    pub wrong: usize,
    /// Diagnoses.
    pub count: usize,
    /// Changes the estimator detected.
    pub changes: u64,
}

/// Everything measured.
#[derive(Debug, Clone, Default)]
pub struct BenchResult {
    /// The transition runs.
    pub transitions: Vec<TransitionRun>,
    /// The fault-free runs.
    pub fault_free: Vec<FaultFreeRun>,
}

fn model_config(out: &Path, model: &str, base: Option<&Path>) -> anyhow::Result<PathBuf> {
    let mut text = String::new();
    if let Some(b) = base {
        text = std::fs::read_to_string(b)
            .map_err(|e| anyhow::anyhow!("{}: cannot read ({e})", b.display()))?;
        anyhow::ensure!(
            !text.contains("[classifier]"),
            "{}: give the model with --model, not a [classifier] table",
            b.display()
        );
        text.push('\n');
    }
    let model = if classifier::Model::is_builtin(model) {
        model.to_owned()
    } else {
        std::path::absolute(model)?.display().to_string()
    };
    let _ = writeln!(text, "[classifier]\nmodel = {model:?}");
    let path = out.join(format!("{}.toml", file_stem(&model)));
    std::fs::write(&path, text)?;
    Ok(path)
}

fn file_stem(model: &str) -> String {
    Path::new(model)
        .file_stem()
        .map_or_else(|| "model".into(), |s| s.to_string_lossy().into_owned())
}

fn one_run(
    dir: &Path,
    scenario_text: &str,
    seed: u64,
    config: &Path,
    instance: &str,
) -> anyhow::Result<Demo> {
    std::fs::create_dir_all(dir)?;
    let scenario = dir.join("scenario.toml");
    std::fs::write(&scenario, scenario_text)?;
    let sim = SimBoard {
        scenario: Some(scenario.display().to_string()),
        seed: Some(seed),
        ..SimBoard::default()
    };
    fast_run(dir, sim, config, instance, false)
}

/// One run of the lab's diagnosis benchmarks: board-sim with `sim` in fast
/// mode (lossless), `dir` its state directory, `config` handed to every
/// process, no screen, not supervised, no plots; `files`: `timeline.csv`
/// and `summary.txt` written too.
pub(super) fn fast_run(
    dir: &Path,
    sim: SimBoard,
    config: &Path,
    instance: &str,
    files: bool,
) -> anyhow::Result<Demo> {
    let opts = RunOptions {
        source: Source::Sim(SimBoard { fast: true, ..sim }),
        instance: instance.to_owned(),
        state_dir: std::path::absolute(dir)?,
        config: Some(config.to_owned()),
        storage: runtime::StorageConfig::default(),
        screen: Screen::Off,
        duration: None,
        log: None,
        period_ms: shared::protocol::DEFAULT_PERIOD_MS,
        lossless: true,
        supervise: false,
        diagnose: true,
    };
    demo(&DemoOptions { run: opts, plots: false, files })
}

fn segment_of(segs: &[Segment], class: u32, previous: i32) -> Option<&Segment> {
    segs.iter().find(|s| s.class == class as i32 && s.previous == previous)
}

/// Runs the benchmark; `progress` hears of each run as it ends.
pub fn run_bench(
    b: &DiagnosisBench,
    mut progress: impl FnMut(&str),
) -> anyhow::Result<BenchResult> {
    anyhow::ensure!(b.seeds >= 1, "--seeds must be at least 1");
    anyhow::ensure!(b.hours >= 0.0 && b.hours.is_finite(), "--hours must be ≥ 0");
    std::fs::create_dir_all(&b.out)?;
    let pid = std::process::id();
    let mut result = BenchResult::default();
    let mut k = 0u32;
    for model in &b.models {
        let config = model_config(&b.out, model, b.config.as_deref())?;
        let stem = file_stem(model);
        let classes = if b.transitions { b.classes } else { 0 };
        for from in 0..classes {
            for to in (0..classes).filter(|&c| c != from) {
                for seed in 1..=b.seeds {
                    k += 1;
                    let dir = b.out.join(format!("{stem}/{from}-{to}-s{seed}"));
                    let text = format!(
                        "duration_s = {}\n[[fault]]\nat_s = 0.0\nclass = {from}\n[[fault]]\nat_s = {}\nclass = {to}\n",
                        b.before_s + b.after_s,
                        b.before_s
                    );
                    let r = one_run(&dir, &text, seed, &config, &format!("bdiag-{pid}-{k}"))?;
                    let seg = segment_of(&r.outcome.watch.segments, to, from as i32).ok_or_else(
                        || anyhow::anyhow!("{}: no diagnoses after the injection", dir.display()),
                    )?;
                    let t = TransitionRun {
                        model: model.clone(),
                        from,
                        to,
                        seed,
                        isolated_s: seg.isolated_s,
                        wrong: seg.wrong,
                        count: seg.count,
                    };
                    progress(&format!(
                        "{model} {from}→{to} seed {seed}: isolated {} , wrong {}",
                        t.isolated_s.map_or("never".into(), |s| format!("after {s:.2} s")),
                        t.wrong
                    ));
                    result.transitions.push(t);
                }
            }
        }
        if b.hours > 0.0 {
            k += 1;
            let dir = b.out.join(format!("{stem}/fault-free"));
            let text =
                format!("duration_s = {}\n[[fault]]\nat_s = 0.0\nclass = 0\n", b.hours * 3600.0);
            let r = one_run(&dir, &text, 1, &config, &format!("bdiag-{pid}-{k}"))?;
            let seen = &r.outcome.watch;
            let seg = seen
                .segments
                .first()
                .ok_or_else(|| anyhow::anyhow!("{}: no diagnoses", dir.display()))?;
            let changes = seen.last_diagnosis.map_or(0, |d| d.changes);
            let f = FaultFreeRun {
                model: model.clone(),
                hours: b.hours,
                false_alarms: seg.wrong_episodes,
                wrong: seg.wrong,
                count: seg.count,
                changes,
            };
            progress(&format!(
                "{model} fault free {} h: {} false alarms, {} changes detected",
                b.hours, f.false_alarms, f.changes
            ));
            result.fault_free.push(f);
        }
    }
    write_csv(&b.out.join("bench.csv"), &result)?;
    Ok(result)
}

fn write_csv(path: &Path, r: &BenchResult) -> anyhow::Result<()> {
    let mut w = csv::Writer::from_path(path)?;
    w.write_record([
        "model",
        "from",
        "to",
        "seed",
        "isolated_s",
        "wrong",
        "count",
        "hours",
        "false_alarms",
        "changes",
    ])?;
    for t in &r.transitions {
        w.write_record([
            t.model.clone(),
            t.from.to_string(),
            t.to.to_string(),
            t.seed.to_string(),
            t.isolated_s.map_or(String::new(), |s| format!("{s:.3}")),
            t.wrong.to_string(),
            t.count.to_string(),
            String::new(),
            String::new(),
            String::new(),
        ])?;
    }
    for f in &r.fault_free {
        w.write_record([
            f.model.clone(),
            "0".into(),
            "0".into(),
            "1".into(),
            String::new(),
            f.wrong.to_string(),
            f.count.to_string(),
            f.hours.to_string(),
            f.false_alarms.to_string(),
            f.changes.to_string(),
        ])?;
    }
    w.flush()?;
    Ok(())
}

fn median(v: &mut [f64]) -> f64 {
    v.sort_by(f64::total_cmp);
    let n = v.len();
    if n == 0 {
        f64::NAN
    } else if n % 2 == 1 {
        v[n / 2]
    } else {
        0.5 * (v[n / 2 - 1] + v[n / 2])
    }
}

/// Median and max isolation delay of `runs` (never-isolated runs count as
/// infinite), wrong diagnoses and their total.
fn summarise(runs: &[&TransitionRun]) -> (f64, f64, usize, usize, usize) {
    let mut d: Vec<f64> = runs.iter().map(|t| t.isolated_s.unwrap_or(f64::INFINITY)).collect();
    let never = runs.iter().filter(|t| t.isolated_s.is_none()).count();
    let max = d.iter().cloned().fold(f64::NEG_INFINITY, f64::max);
    let wrong = runs.iter().map(|t| t.wrong).sum();
    let count = runs.iter().map(|t| t.count).sum();
    (median(&mut d), max, wrong, count, never)
}

/// The benchmark's tables.
pub fn format(b: &DiagnosisBench, r: &BenchResult) -> String {
    let mut s = String::new();
    let _ = writeln!(
        s,
        "Diagnosis benchmark: fast mode on board-sim (paper profile), seeds 1–{}; each run settled in a class, \
         the next injected at {} s, {} s after it; delays in motor time",
        b.seeds, b.before_s, b.after_s
    );
    for model in &b.models {
        let runs: Vec<&TransitionRun> =
            r.transitions.iter().filter(|t| &t.model == model).collect();
        if runs.is_empty() {
            continue;
        }
        let _ = writeln!(
            s,
            "\nmodel {model}: isolation delay [s], median / max over seeds (from row to column)"
        );
        let _ = write!(s, "{:>8}", "from\\to");
        for to in 0..b.classes {
            let _ = write!(s, " {to:>13}");
        }
        s.push('\n');
        for from in 0..b.classes {
            let _ = write!(s, "{from:>8}");
            for to in 0..b.classes {
                if to == from {
                    let _ = write!(s, " {:>13}", "-");
                    continue;
                }
                let cell: Vec<&TransitionRun> =
                    runs.iter().copied().filter(|t| t.from == from && t.to == to).collect();
                let (med, max, wrong, _, _) = summarise(&cell);
                let mark = if wrong > 0 { "!" } else { "" };
                let _ = write!(s, " {:>13}", format!("{}/{}{mark}", secs(med), secs(max)));
            }
            s.push('\n');
        }
        let (med, max, wrong, count, never) = summarise(&runs);
        let _ = writeln!(
            s,
            "all {} transitions × {} seeds: median {} s, max {} s; not isolated within {} s: {never}; \
             wrong class reported: {:.3} % of diagnoses after the injections ({wrong} of {count}){}",
            runs.len() as u64 / b.seeds,
            b.seeds,
            secs(med),
            secs(max),
            b.after_s,
            100.0 * wrong as f64 / count.max(1) as f64,
            if wrong > 0 { " (! marks the cells)" } else { "" }
        );
        let among: Vec<&TransitionRun> =
            runs.iter().copied().filter(|t| t.from <= 2 && t.to <= 2).collect();
        if !among.is_empty() {
            let (med, max, wrong, _, never) = summarise(&among);
            let _ = writeln!(
                s,
                "among classes 0, 1, 2 ({} transitions): median {} s, max {} s; not isolated: {never}; wrong: {wrong}",
                among.len() as u64 / b.seeds,
                secs(med),
                secs(max)
            );
        }
        for f in r.fault_free.iter().filter(|f| &f.model == model) {
            let per_day = 24.0 / f.hours;
            let _ = writeln!(
                s,
                "fault free, {} h of motor time: false alarms {} ({:.2} per 24 h; {} diagnoses of {} named another class); \
                 changes detected {} ({:.2} per 24 h)",
                f.hours,
                f.false_alarms,
                f.false_alarms as f64 * per_day,
                f.wrong,
                f.count,
                f.changes,
                f.changes as f64 * per_day
            );
        }
    }
    let _ = writeln!(s, "\nrows: {}", b.out.join("bench.csv").display());
    s
}

fn secs(v: f64) -> String {
    if v.is_finite() { format!("{v:.1}") } else { "never".into() }
}
