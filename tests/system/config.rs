//! `fdi config`: the effective configuration of an instance, each key with
//! the layer it came from, through the installed launcher.

use std::process::Command;

use fdi_tests::{TempDir, bin, stdout_of_success};

/// The line of `key` in `fdi config`'s output: (origin, value).
fn line<'a>(text: &'a str, key: &str) -> (&'a str, &'a str) {
    let l = text
        .lines()
        .find(|l| l.contains(&format!("  {key} = ")))
        .unwrap_or_else(|| panic!("no {key} in:\n{text}"));
    let (origin, rest) = l.split_once(&format!("  {key} = ")).unwrap();
    (origin.trim_end(), rest)
}

#[test]
fn each_key_says_which_of_the_five_layers_set_it() {
    let dir = TempDir::new("cfg-layers");
    let etc = dir.join("etc");
    std::fs::create_dir(&etc).unwrap();
    std::fs::write(
        etc.join("fdi.toml"),
        "[link]\nbaud = 9600\nperiod_ms = 10\n[storage]\nfile_bytes = 1048576\n",
    )
    .unwrap();
    std::fs::write(
        etc.join("pump1.toml"),
        "[link]\nperiod_ms = 25\n[classifier]\nhold_estimates = 7\n",
    )
    .unwrap();
    let plant = dir.join("plant.toml");
    std::fs::write(
        &plant,
        "[classifier]\nhold_estimates = 9\nsettle_ms = 5000\n\n[[motor]]\ninstance = \"pump1\"\nport = \"/dev/ttyS1\"\nv_supply = 36.0\n\n[[motor]]\ninstance = \"fan2\"\nport = \"/dev/ttyS2\"\n",
    )
    .unwrap();
    let mut cmd = Command::new(bin("fdi"));
    cmd.env("FDI_CONFIG_DIR", &etc).args(["config", "--instance", "pump1", "--config"]).arg(&plant);
    let text = stdout_of_success("fdi config", cmd);

    let machine = etc.join("fdi.toml").display().to_string();
    let own = etc.join("pump1.toml").display().to_string();
    let given = format!("--config {}", plant.display());
    let motor = format!("{} [[motor]] pump1", plant.display());
    assert_eq!(line(&text, "link.baud"), (machine.as_str(), "9600"));
    assert_eq!(line(&text, "storage.file_bytes"), (machine.as_str(), "1048576"));
    assert_eq!(line(&text, "link.period_ms"), (own.as_str(), "25"));
    assert_eq!(line(&text, "classifier.hold_estimates"), (given.as_str(), "9"));
    assert_eq!(line(&text, "classifier.settle_ms"), (given.as_str(), "5000"));
    assert_eq!(line(&text, "link.port"), (motor.as_str(), "\"/dev/ttyS1\""));
    assert_eq!(line(&text, "motor.v_supply"), (motor.as_str(), "36.0"));
    assert_eq!(line(&text, "link.miss_tolerance_ms"), ("default", "10.0"));
    assert_eq!(line(&text, "mqtt.host"), ("default", "(unset)"));

    // another motor of the same plant file: its own [[motor]], not pump1's
    let mut cmd = Command::new(bin("fdi"));
    cmd.env("FDI_CONFIG_DIR", &etc).args(["config", "--instance", "fan2", "--config"]).arg(&plant);
    let text = stdout_of_success("fdi config", cmd);
    assert_eq!(line(&text, "link.port").1, "\"/dev/ttyS2\"");
    assert_eq!(line(&text, "motor.v_supply"), ("default", "24.0"));
    assert_eq!(line(&text, "link.period_ms"), (machine.as_str(), "10"));
}

#[test]
fn a_bad_key_in_a_layer_is_one_line_naming_the_file_and_the_key() {
    let dir = TempDir::new("cfg-bad");
    let etc = dir.join("etc");
    std::fs::create_dir(&etc).unwrap();
    std::fs::write(etc.join("m1.toml"), "[estimator]\nforgeting_factor = 0.99\n").unwrap();
    let out = Command::new(bin("fdi"))
        .env("FDI_CONFIG_DIR", &etc)
        .args(["config", "--instance", "m1"])
        .output()
        .unwrap();
    assert!(!out.status.success());
    let err = String::from_utf8_lossy(&out.stderr);
    assert_eq!(err.lines().count(), 1, "{err}");
    assert!(err.contains("m1.toml") && err.contains("forgeting_factor"), "{err}");
    assert!(err.contains("`forgetting_factor`"), "names what it expected: {err}");
}

/// The launcher resolves every member's configuration before it starts any:
/// a key no process knows is one line naming the member, the file and the
/// key, a non-zero exit, and no run folder (no process was started).
#[test]
fn a_demo_with_a_misspelt_key_stops_before_any_process_starts() {
    let dir = TempDir::new("cfg-demo");
    let cfg = dir.join("bad.toml");
    std::fs::write(&cfg, "[estimator]\nforgeting_factor = 0.99\n").unwrap();
    let run = dir.join("run");
    let out = Command::new(bin("fdi"))
        .env_remove("CARGO")
        .env("FDI_CONFIG_DIR", dir.join("no-etc"))
        .args(["demo", "--fast", "--screen", "off", "--no-plots", "--instance"])
        .arg(fdi_tests::instance("cfg-demo"))
        .arg("--config")
        .arg(&cfg)
        .arg("--out")
        .arg(&run)
        .output()
        .unwrap();
    assert!(!out.status.success());
    let err = String::from_utf8_lossy(&out.stderr);
    assert_eq!(err.lines().count(), 1, "{err}");
    assert!(err.starts_with("fdi: estimator: config file "), "{err}");
    assert!(err.contains("bad.toml") && err.contains("`forgeting_factor`"), "{err}");
    assert!(!run.exists(), "no run folder left behind");
    assert!(String::from_utf8_lossy(&out.stdout).is_empty(), "no summary");
}
