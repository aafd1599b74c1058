//! The command line: `replay`, and one-line fatal errors with a non-zero exit.

use std::fmt::Write as _;
use std::process::Command;

use crate::{BIN, TempDir, excited, no_heating};

fn run(args: &[&str]) -> (i32, String) {
    let out = Command::new(BIN)
        .args(args)
        .env("RUST_LOG", "error")
        .env("STATE_DIRECTORY", std::env::temp_dir().join("fdi-test-state"))
        .output()
        .unwrap();
    (out.status.code().unwrap_or(-1), String::from_utf8_lossy(&out.stderr).into_owned())
}

fn recording(rows: u64) -> String {
    let mut s = String::from("seq,t_sample_ns,ph1_a,ph2_a,ib_a,pwm,rpm\n");
    for seq in 0..rows {
        let f = excited(seq);
        let _ = writeln!(s, "{seq},{},0.12,-0.1,{},{},{}", seq * 20_000_000, f.ib_a, f.pwm, f.rpm);
    }
    s
}

#[test]
fn replay_writes_one_estimate_per_frame() {
    let dir = TempDir::new("replay");
    let (input, output) = (dir.path("frames.csv"), dir.path("estimates.csv"));
    std::fs::write(&input, recording(2000)).unwrap();
    let config = no_heating(&dir);
    let (code, stderr) = run(&[
        "replay",
        "--config",
        config.to_str().unwrap(),
        "--input",
        input.to_str().unwrap(),
        "--output",
        output.to_str().unwrap(),
    ]);
    assert_eq!(code, 0, "{stderr}");
    let text = std::fs::read_to_string(&output).unwrap();
    let mut lines = text.lines();
    assert!(lines.next().unwrap().starts_with("seq,r_ohm,ke_v_per_rpm,"));
    let rows: Vec<&str> = lines.collect();
    assert_eq!(rows.len(), 2000);
    let last: Vec<&str> = rows[1999].split(',').collect();
    assert_eq!(last[0], "1999");
    let r: f64 = last[1].parse().unwrap();
    assert!((r - crate::R).abs() < 1e-3, "{r}");
}

#[test]
fn replay_bad_number_is_one_line_naming_file_line_and_column() {
    let dir = TempDir::new("replay-bad");
    let (input, output) = (dir.path("frames.csv"), dir.path("estimates.csv"));
    let mut text = recording(10);
    text.push_str("10,0,0,0,0.5,zero point five,300\n");
    std::fs::write(&input, text).unwrap();
    let (code, stderr) =
        run(&["replay", "--input", input.to_str().unwrap(), "--output", output.to_str().unwrap()]);
    assert_ne!(code, 0);
    assert_eq!(stderr.lines().count(), 1, "{stderr}");
    assert!(stderr.starts_with("estimator: "), "{stderr}");
    assert!(stderr.contains("frames.csv: line 12: column 6 (pwm)"), "{stderr}");
}

#[test]
fn replay_missing_column_is_one_line() {
    let dir = TempDir::new("replay-col");
    let (input, output) = (dir.path("frames.csv"), dir.path("estimates.csv"));
    std::fs::write(&input, "seq,t_sample_ns,ph1_a,ph2_a,pwm,rpm\n0,0,0,0,0.5,100\n").unwrap();
    let (code, stderr) =
        run(&["replay", "--input", input.to_str().unwrap(), "--output", output.to_str().unwrap()]);
    assert_ne!(code, 0);
    assert_eq!(stderr.lines().count(), 1, "{stderr}");
    assert!(stderr.contains("line 1: no column `ib_a`"), "{stderr}");
}

#[test]
fn bad_config_is_one_line_and_exits_non_zero() {
    let dir = TempDir::new("config");
    let cfg = dir.path("fdi.toml");
    std::fs::write(&cfg, "[estimator]\nforgeting_factor = 0.99\n").unwrap();
    let (code, stderr) = run(&["--config", cfg.to_str().unwrap(), "--instance", "est-cfg-x"]);
    assert_ne!(code, 0);
    assert_eq!(stderr.lines().count(), 1, "{stderr}");
    assert!(stderr.starts_with("estimator: ") && stderr.contains("forgeting_factor"), "{stderr}");

    std::fs::write(&cfg, "[estimator]\nforgetting_factor = 1.5\n").unwrap();
    let (code, stderr) = run(&["--config", cfg.to_str().unwrap(), "--instance", "est-cfg-x"]);
    assert_ne!(code, 0);
    assert!(stderr.contains("forgetting factor 1.5"), "{stderr}");

    // the period is [link]'s: a different [estimator] one is refused, naming both
    std::fs::write(&cfg, "[link]\nperiod_ms = 20\n[estimator]\nperiod_ms = 10\n").unwrap();
    let (code, stderr) = run(&["--config", cfg.to_str().unwrap(), "--instance", "est-cfg-x"]);
    assert_ne!(code, 0);
    assert_eq!(stderr.lines().count(), 1, "{stderr}");
    assert!(
        stderr.contains("[estimator] period_ms = 10 differs from [link] period_ms = 20"),
        "{stderr}"
    );
}

#[test]
fn bad_flag_is_one_line() {
    let (code, stderr) = run(&["--no-such-flag"]);
    assert_eq!(code, 2);
    assert_eq!(stderr.lines().count(), 1, "{stderr}");
    assert!(stderr.starts_with("estimator: "), "{stderr}");
}

#[test]
fn missing_checkpoint_directory_is_fatal_at_start() {
    let (code, stderr) =
        run(&["--instance", "est-cfg-y", "--checkpoint", "/nonexistent-est-dir/x.ckpt"]);
    assert_ne!(code, 0);
    assert_eq!(stderr.lines().count(), 1, "{stderr}");
    assert!(
        stderr.contains("checkpoint directory /nonexistent-est-dir does not exist"),
        "{stderr}"
    );
}
