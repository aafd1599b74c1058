//! Fast isolation (issue 11), end to end in fast mode: every class
//! transition ends on the right class with no wrong class on the way, a
//! day of fault-free running raises no false alarm, a fault the model does
//! not know is reported unknown, and the log records the change state and
//! how sure the estimate is. These check what is reported, never how fast:
//! the delays are the benchmark's (`fdi bench diagnosis`, README).

use std::process::Command;
use std::time::Duration;

use fdi_tests::{Row, TempDir, bin, demo_with, stdout_of_success, watchdog};

/// One row of `bench.csv`.
#[derive(Debug, Clone)]
struct BenchRow {
    model: String,
    from: u32,
    to: u32,
    seed: u64,
    isolated: Option<f64>,
    wrong: u64,
    count: u64,
    hours: Option<f64>,
    false_alarms: Option<u64>,
}

/// Runs `fdi bench diagnosis` with `args`; returns its table and rows.
fn bench(tag: &str, args: &[&str]) -> (String, Vec<BenchRow>) {
    bench_in(TempDir::new(tag), args)
}

/// As [`bench`], in `dir`.
fn bench_in(dir: TempDir, args: &[&str]) -> (String, Vec<BenchRow>) {
    let mut cmd = Command::new(bin("fdi"));
    cmd.env_remove("CARGO").args(["bench", "diagnosis"]).args(args).arg("--out").arg(dir.path());
    let out = stdout_of_success("fdi bench diagnosis", cmd);
    let text = std::fs::read_to_string(dir.join("bench.csv")).expect("bench.csv");
    let mut lines = text.lines();
    assert_eq!(
        lines.next(),
        Some("model,from,to,seed,isolated_s,wrong,count,hours,false_alarms,changes")
    );
    let opt = |s: &str| (!s.is_empty()).then(|| s.parse::<f64>().unwrap());
    let rows = lines
        .map(|l| {
            let f: Vec<&str> = l.split(',').collect();
            BenchRow {
                model: f[0].to_owned(),
                from: f[1].parse().unwrap(),
                to: f[2].parse().unwrap(),
                seed: f[3].parse().unwrap(),
                isolated: opt(f[4]),
                wrong: f[5].parse().unwrap(),
                count: f[6].parse().unwrap(),
                hours: opt(f[7]),
                false_alarms: (!f[8].is_empty()).then(|| f[8].parse().unwrap()),
            }
        })
        .collect();
    (out, rows)
}

#[test]
fn every_transition_ends_on_the_right_class_with_no_wrong_class_on_the_way() {
    let _w = watchdog("every_transition", Duration::from_secs(900));
    let (table, rows) = bench(
        "diag-trans",
        &["--seeds", "1", "--hours", "0", "--model", "default", "--model", "paper"],
    );
    eprintln!("{table}");
    let default: Vec<&BenchRow> = rows.iter().filter(|r| r.model == "default").collect();
    assert_eq!(default.len(), 20, "all 20 transitions between the 5 classes\n{table}");
    for r in &default {
        assert!(r.count >= 6000 - 5, "{r:?}: one diagnosis per frame after the injection");
        assert!(
            r.isolated.is_some(),
            "default {}→{} (seed {}) never isolated\n{table}",
            r.from,
            r.to,
            r.seed
        );
        assert_eq!(r.wrong, 0, "default {}→{}: a wrong class was reported\n{table}", r.from, r.to);
    }
    // Table 4 on R alone tells the resistance classes apart; a load moves R
    // only by heating, over minutes (the benchmark shows it).
    let paper: Vec<&BenchRow> =
        rows.iter().filter(|r| r.model == "paper" && r.from <= 2 && r.to <= 2).collect();
    assert_eq!(paper.len(), 6);
    for r in &paper {
        assert!(r.isolated.is_some(), "paper {}→{} never isolated\n{table}", r.from, r.to);
        assert_eq!(r.wrong, 0, "paper {}→{}: a wrong class was reported\n{table}", r.from, r.to);
    }
}

#[test]
fn a_day_of_fault_free_running_raises_no_false_alarm() {
    let _w = watchdog("a_day_fault_free", Duration::from_secs(1500));
    // 4.3 million diagnoses and frames per model, logged: in memory under a
    // 64 MiB budget per run (rotated, the oldest removed), so that the
    // machine's disk does not set the pace (on a throttled disk it took
    // 14 min instead of 1).
    let dir = TempDir::in_memory("diag-day");
    let cfg = dir.join("storage.toml");
    std::fs::write(&cfg, "[storage]\nmax_bytes = 67108864\nfile_bytes = 8388608\n").unwrap();
    let cfg = cfg.display().to_string();
    let (table, rows) = bench_in(
        dir,
        &[
            "--no-transitions",
            "--hours",
            "24",
            "--model",
            "default",
            "--model",
            "paper",
            "--config",
            &cfg,
        ],
    );
    eprintln!("{table}");
    assert_eq!(rows.len(), 2, "{table}");
    for r in &rows {
        assert_eq!(r.hours, Some(24.0));
        assert_eq!(r.count, 24 * 3600 * 50, "{}: one diagnosis per frame of the day", r.model);
        assert_eq!(r.false_alarms, Some(0), "{}: false alarms in 24 h\n{table}", r.model);
        assert_eq!(r.wrong, 0, "{}\n{table}", r.model);
    }
}

fn rows_after(rows: &[Row], t: f64) -> Vec<&Row> {
    rows.iter().filter(|r| r.t >= t).collect()
}

#[test]
fn a_resistance_between_or_beyond_the_classes_is_unknown_never_a_class() {
    let _w = watchdog("unknown_faults", Duration::from_secs(300));
    let dir = TempDir::new("diag-unknown-scn");
    // +0.6 Ω, past +4 Ω: an abrupt change, found at once. +0.08 Ω, halfway
    // between fault free and +2 Ω: a step smaller than the change
    // detector's drift k, which the long memory finds as the paper's does,
    // over minutes; the class before (0) may hold meanwhile.
    for (tag, added, duration) in [("beyond", 0.6, 150), ("between", 0.08, 500)] {
        let scenario = dir.join(&format!("{tag}.toml"));
        std::fs::write(
            &scenario,
            format!(
                "duration_s = {duration}\n[[fault]]\nat_s = 0\nclass = 0\n[[fault]]\nat_s = 60\nclass = 1\nadded_r_ohm = {added}\n"
            ),
        )
        .unwrap();
        let d = demo_with("diag-unknown", scenario.to_str().unwrap(), 3, &[]);
        let states = log_column(&d.log, "state");
        let classes = log_column(&d.log, "class");
        let after: Vec<(&str, &str)> =
            states.iter().zip(&classes).skip(60 * 50).map(|(s, c)| (*s, *c)).collect();
        assert!(
            after.iter().all(|(_, c)| ["0", "unknown", "none"].contains(c)),
            "{tag}: a class was named for a fault the model does not know\n{}",
            d.summary
        );
        // the last minute: unknown throughout
        let last = &after[after.len() - 60 * 50..];
        assert!(
            last.iter().all(|(s, _)| *s == "unknown"),
            "{tag}: not unknown over the last minute\n{}",
            d.summary
        );
    }
}

fn log_column<'a>(log: &'a str, name: &str) -> Vec<&'a str> {
    let mut lines = log.lines();
    let header: Vec<&str> = lines.next().expect("header").split(',').collect();
    let k = header.iter().position(|h| *h == name).unwrap_or_else(|| panic!("no column {name}"));
    lines.map(|l| l.split(',').nth(k).unwrap_or("")).collect()
}

#[test]
fn the_log_records_the_change_and_how_sure_the_estimate_is() {
    let _w = watchdog("log_records_change", Duration::from_secs(300));
    let dir = TempDir::new("diag-log-scn");
    let scenario = dir.join("0-2.toml");
    std::fs::write(
        &scenario,
        "duration_s = 120\n[[fault]]\nat_s = 0\nclass = 0\n[[fault]]\nat_s = 60\nclass = 2\n",
    )
    .unwrap();
    let d = demo_with("diag-log", scenario.to_str().unwrap(), 4, &[]);
    let sd: Vec<f64> =
        log_column(&d.log, "x0_sd").iter().map(|v| v.parse().unwrap_or(f64::NAN)).collect();
    let since = log_column(&d.log, "since_change_s");
    let states = log_column(&d.log, "state");
    let changes = log_column(&d.log, "changes");
    // the change is found and counted, and named in the log
    let k = since.iter().position(|s| *s == "0.00").expect("a detected change in the log");
    assert!(k > 60 * 50 && k < 62 * 50, "change logged at row {k}\n{}", d.summary);
    assert_eq!(states[k], "changing", "the change ends the class at once");
    assert_eq!(changes[k - 1], "0", "no change before the injection\n{}", d.summary);
    assert_ne!(changes.last().copied(), Some("0"));
    // the estimate is unsure right after it and sharpens as it settles
    assert!(sd[k + 1] > 5.0 * sd[k - 1], "sd before {} after {}", sd[k - 1], sd[k + 1]);
    assert!(sd[sd.len() - 1] < sd[k + 50], "sd settles: {} then {}", sd[k + 50], sd[sd.len() - 1]);
    // and the timeline: class 0, then only 0, changing or 2
    let after = rows_after(&d.rows, 60.0);
    assert!(after.iter().all(|r| [0, 2, shared::CLASS_NONE].contains(&r.reported)));
    assert_eq!(d.rows.last().map(|r| r.reported), Some(2));
}
