//! The `train` and `classify` subcommands and bad input.

use std::fmt::Write;
use std::process::Stdio;

use crate::{bin, csv_rows};

#[test]
fn train_then_classify_round_trip() {
    let dir = tempfile::tempdir().unwrap();
    let labeled = dir.path().join("labeled.csv");
    let model = dir.path().join("model.toml");
    let features = dir.path().join("features.csv");
    let posteriors = dir.path().join("posteriors.csv");
    // deterministic spread around three means
    let means = [2.18, 2.47, 3.11];
    let mut text = String::from("seq,class,r_ohm,ke_v_per_rpm\n");
    for k in 0..600 {
        let c = k % 3;
        let r = means[c] + 0.02 * (((k * 7919) % 101) as f64 / 50.0 - 1.0);
        let ke = 0.0295 + 1e-4 * (((k * 104_729) % 97) as f64 / 48.0 - 1.0);
        writeln!(text, "{k},{c},{r},{ke}").unwrap();
    }
    std::fs::write(&labeled, text).unwrap();
    let out = bin()
        .args(["train", "--features", "r,ke", "--input"])
        .arg(&labeled)
        .arg("--output")
        .arg(&model)
        .output()
        .unwrap();
    assert!(out.status.success(), "{}", String::from_utf8_lossy(&out.stderr));
    let trained = classifier::Model::load(&model).unwrap();
    assert_eq!(trained.n_classes(), 3);
    assert_eq!(trained.dim(), 2);

    std::fs::write(
        &features,
        "r_ohm,ke_v_per_rpm\n2.18,0.0295\n2.47,0.0295\n3.11,0.0295\n9.0,0.0295\n",
    )
    .unwrap();
    let out = bin()
        .args(["classify", "--model"])
        .arg(&model)
        .arg("--input")
        .arg(&features)
        .arg("--output")
        .arg(&posteriors)
        .output()
        .unwrap();
    assert!(out.status.success(), "{}", String::from_utf8_lossy(&out.stderr));
    let rows = csv_rows(&posteriors);
    assert_eq!(rows[0][..4].join(","), "class,p0,p1,p2");
    let classes: Vec<&str> = rows[1..].iter().map(|r| r[0].as_str()).collect();
    assert_eq!(classes, ["0", "1", "2", "unknown"]);
}

#[test]
fn classify_with_paper_model_has_the_issue_header() {
    let dir = tempfile::tempdir().unwrap();
    let features = dir.path().join("f.csv");
    let out_csv = dir.path().join("p.csv");
    std::fs::write(&features, "seq,r_ohm\n0,2.1819\n1,3.1124\n").unwrap();
    let out = bin()
        .args(["classify", "--model", "paper", "--input"])
        .arg(&features)
        .arg("--output")
        .arg(&out_csv)
        .output()
        .unwrap();
    assert!(out.status.success());
    let rows = csv_rows(&out_csv);
    assert_eq!(rows[0][..6].join(","), "class,p0,p1,p2,p3,p4");
    assert_eq!(rows.len(), 3);
    assert_eq!(rows[2][0], "4");
}

#[test]
fn bad_input_is_one_line_naming_file_line_and_column() {
    let dir = tempfile::tempdir().unwrap();
    let features = dir.path().join("f.csv");
    std::fs::write(&features, "seq,r_ohm\n0,2.18\n1,two\n").unwrap();
    let out = bin()
        .args(["classify", "--input"])
        .arg(&features)
        .arg("--output")
        .arg(dir.path().join("p.csv"))
        .stdin(Stdio::null())
        .output()
        .unwrap();
    assert!(!out.status.success());
    let stderr = String::from_utf8_lossy(&out.stderr);
    assert_eq!(stderr.lines().count(), 1, "{stderr}");
    let want = format!(
        "classifier: {}:3: column r_ohm: \"two\" is not a finite number",
        features.display()
    );
    assert_eq!(stderr.trim_end(), want);
}

#[test]
fn unknown_config_key_is_one_line() {
    let dir = tempfile::tempdir().unwrap();
    let cfg = dir.path().join("c.toml");
    std::fs::write(&cfg, "[classifier]\nhold = 3\n").unwrap();
    let out = bin().arg("--config").arg(&cfg).stdin(Stdio::null()).output().unwrap();
    assert!(!out.status.success());
    let stderr = String::from_utf8_lossy(&out.stderr);
    assert_eq!(stderr.lines().count(), 1, "{stderr}");
    assert!(stderr.contains("[classifier]") && stderr.contains("hold"), "{stderr}");
}

#[test]
fn a_bad_flag_value_is_one_line_naming_the_flag_and_the_key() {
    let dir = tempfile::tempdir().unwrap();
    let out = bin()
        .args(["--hold", "0", "--state-dir"])
        .arg(dir.path())
        .stdin(Stdio::null())
        .output()
        .unwrap();
    assert_eq!(out.status.code(), Some(1));
    let stderr = String::from_utf8_lossy(&out.stderr);
    assert_eq!(stderr.lines().count(), 1, "{stderr}");
    assert!(
        stderr.starts_with("classifier: flag --hold: [classifier] hold_estimates = 0:"),
        "{stderr}"
    );
}

#[test]
fn a_usage_error_is_one_line_and_exit_2() {
    let out = bin().arg("--holdd").stdin(Stdio::null()).output().unwrap();
    assert_eq!(out.status.code(), Some(2));
    let stderr = String::from_utf8_lossy(&out.stderr);
    assert_eq!(stderr.lines().count(), 1, "{stderr}");
    assert!(stderr.starts_with("classifier: "), "{stderr}");
}
