//! `fdi commission` and the diagnosis it sets up, for every shipped motor
//! unlike the paper's: commissioned from a cold healthy run whose speed
//! changes every few minutes, then diagnosed under a duty that changes
//! speed every 5 minutes, through the installed launcher and the real
//! processes (board-sim, acquisition, estimator, classifier).
//!
//! The fault list of each instance is its motor's own classes 1–4 (a
//! resistance in series, a load torque ΔT = K_T·Δī), given as
//! `[[classifier.fault]]` signatures: the diagnosis has seen no fault data.

use std::path::{Path, PathBuf};
use std::process::Command;

use acquisition::sim::Profile;
use fdi_tests::{TempDir, bin, demo_with, instance, stdout_of_success};
use shared::{CLASS_NONE, DiagnosisState};

/// The configuration a plant engineer gives: the supply and ambient, the
/// board's scaling and the fault list in physical units.
fn given(p: &Profile) -> String {
    let s = p.scaling;
    let mut t = format!(
        "[motor]\nv_supply = {:?}\nambient_c = {:?}\n\n[scaling]\nphase_zero_code = {:?}\n\
         phase_amps_per_code = {:?}\nbridge_amps_per_code = {:?}\npwm_full_scale = {:?}\n\
         rpm_per_count = {:?}\n",
        p.supply_v,
        p.thermal.ambient_c,
        s.phase_zero_code,
        s.phase_amps_per_code,
        s.bridge_amps_per_code,
        s.pwm_full_scale,
        s.rpm_per_count
    );
    for (k, f) in p.faults.iter().enumerate().skip(1) {
        t += &format!("\n[[classifier.fault]]\nname = \"class {k}\"\n");
        if f.added_r_ohm > 0.0 {
            t += &format!("delta_r_ohm = {:?}\n", f.added_r_ohm);
        }
        if f.load_nm > 0.0 {
            t += &format!("delta_i_a = {:?}\n", f.load_nm / p.motor.kt_nm_per_a);
        }
    }
    t
}

/// `fdi commission` of `motor` in fast mode; returns the profile's path.
fn commission(dir: &TempDir, motor: &str, p: &Profile) -> PathBuf {
    let etc = dir.join("etc");
    std::fs::create_dir_all(&etc).unwrap();
    let config = dir.join("given.toml");
    std::fs::write(&config, given(p)).unwrap();
    let profile = dir.join("profile.toml");
    let mut cmd = Command::new(bin("fdi"));
    cmd.env("FDI_CONFIG_DIR", &etc)
        .args(["commission", "--instance", &instance(&format!("cm-{motor}"))])
        .args(["--motor", motor, "--scenario", "commission-20min", "--seed", "1", "--cold"])
        .arg("--config")
        .arg(&config)
        .arg("--out")
        .arg(&profile)
        .arg("--state-dir")
        .arg(dir.join("state"));
    let out = stdout_of_success("fdi commission", cmd);
    assert!(out.contains("R₂₀") && out.contains(&profile.display().to_string()), "{out}");
    profile
}

/// `[motor] key` of the profile.
fn motor_key(profile: &Path, key: &str) -> f64 {
    let t: toml::Table = std::fs::read_to_string(profile).unwrap().parse().unwrap();
    t["motor"][key].as_float().unwrap_or_else(|| panic!("[motor] {key} in {}", profile.display()))
}

/// The diagnosis scenario: set-points every 5 minutes, each class of the
/// motor in turn from healthy and back, then a resistance halfway between
/// classes 1 and 2.
fn fault_scenario(p: &Profile) -> String {
    let mut s = String::from("duration_s = 1500.0\n");
    for (at, frac, ramp) in
        [(0, 1.0, 0.0), (300, 0.6, 0.0), (600, 0.8, 20.0), (900, 0.5, 0.0), (1200, 0.9, 30.0)]
    {
        s += &format!("[[setpoint]]\nat_s = {at}.0\nrpm_fraction = {frac}\nramp_s = {ramp}\n");
    }
    let half = 0.5 * (p.faults[1].added_r_ohm + p.faults[2].added_r_ohm);
    for (at, class) in [(0, 0), (170, 1), (290, 0), (410, 2), (530, 0), (650, 3), (770, 0)] {
        s += &format!("[[fault]]\nat_s = {at}.0\nclass = {class}\n");
    }
    for (at, class) in [(890, 4), (1010, 0), (1250, 0)] {
        s += &format!("[[fault]]\nat_s = {at}.0\nclass = {class}\n");
    }
    s += &format!("[[fault]]\nat_s = 1130.0\nclass = 1\nadded_r_ohm = {half:?}\n");
    s
}

/// Per transition (onset, class): seconds from the onset until the class
/// is reported for good (to the next onset).
fn isolation(rows: &[fdi_tests::Row], onsets: &[(f64, i32)], end: f64) -> Vec<f64> {
    onsets
        .iter()
        .enumerate()
        .map(|(i, &(at, class))| {
            let until = onsets.get(i + 1).map_or(end, |o| o.0);
            let seg: Vec<_> = rows.iter().filter(|r| r.t >= at && r.t < until).collect();
            // `changing` names nothing: a set-point step may bring a
            // moment of it, after which the class is back at once
            let last_other =
                seg.iter().rposition(|r| r.reported != class && r.reported != CLASS_NONE);
            match last_other {
                None => 0.0,
                Some(k) if k + 1 < seg.len() => seg[k + 1].t - at,
                Some(_) => f64::INFINITY,
            }
        })
        .collect()
}

fn median(mut v: Vec<f64>) -> f64 {
    v.sort_by(f64::total_cmp);
    v[v.len() / 2]
}

/// (motor time, state, ΔR̂) of each row of a diagnosis log (the motor
/// time from the frame's number: in fast mode the clock runs faster).
fn log_rows(log: &str) -> Vec<(f64, String, f64)> {
    let mut r = csv::Reader::from_reader(log.as_bytes());
    let h = r.headers().unwrap().clone();
    let col = |name: &str| h.iter().position(|c| c == name).unwrap_or_else(|| panic!("{name}"));
    let (seq, st, dr) = (col("seq"), col("state"), col("delta_r_ohm"));
    r.records()
        .map(|rec| {
            let rec = rec.unwrap();
            let t = rec[seq].parse::<f64>().unwrap() * 0.02;
            (t, rec[st].to_owned(), rec[dr].parse().unwrap_or(f64::NAN))
        })
        .collect()
}

/// `fdi demo --fast` of a fault-free day; its timeline streamed (a day is
/// 4.3 million rows): (rows, rows naming a fault, the longest `changing`
/// episode after the first minute, s).
fn fault_free_day(dir: &TempDir, day: &Path, motor: &str, cfg: &str) -> (usize, usize, f64) {
    use std::io::BufRead;
    let out = dir.join("day");
    let mut cmd = Command::new(bin("fdi"));
    cmd.env_remove("CARGO")
        .args(["demo", "--fast", "--screen", "off", "--no-plots", "--seed", "3"])
        .args(["--instance", &instance(&format!("day-{motor}")), "--motor", motor])
        .args(["--config", cfg, "--scenario"])
        .arg(day)
        .arg("--out")
        .arg(&out);
    stdout_of_success("fdi demo", cmd);
    let file = std::fs::File::open(out.join("timeline.csv")).unwrap();
    let (mut rows, mut alarms, mut longest, mut since) = (0, 0, 0.0f64, None::<f64>);
    for line in std::io::BufReader::new(file).lines().skip(1) {
        let line = line.unwrap();
        let f: Vec<&str> = line.split(',').collect();
        let (t, reported): (f64, i32) = (f[1].parse().unwrap(), f[3].parse().unwrap());
        rows += 1;
        alarms += usize::from(reported >= 1);
        let changing = DiagnosisState::parse(f[9]) == Some(DiagnosisState::Changing);
        match (changing && t > 60.0, since) {
            (true, None) => since = Some(t),
            (false, Some(t0)) => {
                longest = longest.max(t - t0);
                since = None;
            }
            _ => {}
        }
    }
    (rows, alarms, longest)
}

/// The whole story of one motor: commissioned, its facts within the
/// issue's bounds, the profile accepted by `fdi check`, every fault found
/// under a changing speed, the halfway resistance unknown with its size,
/// and a fault-free day without a false alarm.
fn commission_and_diagnose(motor: &str) {
    let p = Profile::load(motor).unwrap();
    let dir = TempDir::new(&format!("commission-{motor}"));
    let profile = commission(&dir, motor, &p);
    let rel = |key: &str, truth: f64| (motor_key(&profile, key) - truth).abs() / truth;
    let m = p.motor;
    for (key, truth, bound) in [
        ("coil_r20_ohm", m.r20_ohm, 0.01),
        ("ke_nominal_v_per_rpm", m.ke_v_per_rpm, 0.01),
        ("thermal_resistance_k_per_w", p.thermal.r_th_k_per_w, 0.15),
        ("thermal_tau_s", p.thermal.tau_s, 0.15),
    ] {
        let e = rel(key, truth);
        assert!(e <= bound, "{motor}: [motor] {key} off by {:.2} % of {truth}", 100.0 * e);
    }

    // fdi check accepts the profile's configuration
    let mut cmd = Command::new(bin("fdi"));
    cmd.env("FDI_CONFIG_DIR", dir.join("etc"))
        .args(["check", "--instance", &instance(&format!("ck-{motor}")), "--config"])
        .arg(&profile)
        .arg("--state-dir")
        .arg(dir.join("state"));
    let out = cmd.output().unwrap();
    let text = String::from_utf8_lossy(&out.stdout);
    assert!(text.contains("configuration:") && text.contains("read and valid"), "{text}");
    assert!(!text.lines().any(|l| l.contains("FAIL") && l.contains("configuration")), "{text}");

    // every fault of the list, from healthy and back, at changing speeds
    let scenario = dir.join("faults.toml");
    std::fs::write(&scenario, fault_scenario(&p)).unwrap();
    let cfg = profile.display().to_string();
    let d = demo_with(
        &format!("diag-{motor}"),
        &scenario.display().to_string(),
        2,
        &["--config", &cfg, "--motor", motor],
    );
    let onsets: Vec<(f64, i32)> = [
        (170.0, 1),
        (290.0, 0),
        (410.0, 2),
        (530.0, 0),
        (650.0, 3),
        (770.0, 0),
        (890.0, 4),
        (1010.0, 0),
    ]
    .to_vec();
    let delays = isolation(&d.rows, &onsets, 1130.0);
    let (med, max) = (median(delays.clone()), delays.iter().cloned().fold(0.0, f64::max));
    assert!(med <= 3.0 && max <= 10.0, "{motor}: isolation delays {delays:?} s");
    // no wrong class: within a segment only its own class, or the one
    // before it until the change is found
    let mut bounds = vec![(0.0, 0)];
    bounds.extend(&onsets);
    bounds.push((1130.0, 0));
    for (i, w) in bounds.windows(2).enumerate() {
        let (from, to) = (w[0], w[1]);
        let before = if i == 0 { 0 } else { bounds[i - 1].1 };
        for r in d.rows.iter().filter(|r| r.t >= from.0 && r.t < to.0 && r.reported >= 0) {
            assert!(
                r.reported == from.1 || r.reported == before,
                "{motor}: class {} reported at {:.2} s in class {}'s segment",
                r.reported,
                r.t,
                from.1
            );
        }
    }
    // the halfway resistance: no class named for it (fault free until the
    // change is found, then `changing` while the estimate is young); once
    // its estimate has settled (15 s) unknown, but for `changing` within
    // the set-point ramp's own transient (1200 s, 30 s ramp, + 20 s: a
    // change the detectors find there restarts the estimate), its ΔR̂
    // within 10 % of the truth on average and 20 % at worst, along the
    // ramp too
    for r in d.rows.iter().filter(|r| (1130.0..1250.0).contains(&r.t)) {
        assert!(r.reported <= 0, "{motor}: class {} reported at {:.2} s, halfway", r.reported, r.t);
    }
    let half = 0.5 * (p.faults[1].added_r_ohm + p.faults[2].added_r_ohm);
    let log = log_rows(&d.log);
    let settled: Vec<_> = log.iter().filter(|r| (1145.0..1250.0).contains(&r.0)).collect();
    for r in &settled {
        let ramp = r.1 == "changing" && r.0 >= 1200.0;
        assert!(r.1 == "unknown" || ramp, "{motor}: {} at {:.2} s, halfway", r.1, r.0);
    }
    let unknown: Vec<_> = settled.iter().filter(|r| r.1 == "unknown").collect();
    assert!(unknown.len() * 10 >= settled.len() * 8, "{motor}: {} unknown", unknown.len());
    let dr = unknown.iter().map(|r| r.2).sum::<f64>() / unknown.len() as f64;
    assert!((dr - half).abs() <= 0.1 * half, "{motor}: ΔR̂ {dr:.4} Ω for {half:.4} Ω");
    let worst = unknown.iter().map(|r| (r.2 - half).abs()).fold(0.0, f64::max);
    assert!(worst <= 0.2 * half, "{motor}: ΔR̂ off by up to {worst:.4} Ω for {half:.4} Ω");

    // a fault-free day under the duty: no false alarm, no long `changing`
    let day = dir.join("day.toml");
    let mut s = String::from("duration_s = 86400.0\n");
    let fractions = [1.0, 0.6, 0.8, 0.5, 0.9, 0.7];
    for k in 0..288 {
        let ramp = if k % 3 == 2 { 20.0 } else { 0.0 };
        s += &format!(
            "[[setpoint]]\nat_s = {}.0\nrpm_fraction = {}\nramp_s = {ramp}\n",
            300 * k,
            fractions[k % 6]
        );
    }
    std::fs::write(&day, s).unwrap();
    let (rows, alarms, longest) = fault_free_day(&dir, &day, motor, &cfg);
    assert!(rows >= 4_000_000, "{motor}: {rows} diagnoses");
    assert_eq!(alarms, 0, "{motor}: a fault named on a healthy day");
    assert!(longest <= 20.0, "{motor}: `changing` for {longest:.1} s on a healthy day");
}

#[test]
fn a_fan_motor_is_commissioned_and_diagnosed_at_changing_speeds() {
    commission_and_diagnose("fan-12v");
}

#[test]
fn a_pump_motor_is_commissioned_and_diagnosed_at_changing_speeds() {
    commission_and_diagnose("pump-48v");
}

#[test]
fn a_conveyor_motor_is_commissioned_and_diagnosed_at_changing_speeds() {
    commission_and_diagnose("conveyor-24v");
}

/// A run that cannot show the motor's thermal constants (the paper's motor,
/// warm, at one speed for 5 minutes) says what it could not identify and
/// exits non-zero, writing nothing; an existing profile is never replaced
/// without `--force`, and that is refused before the motor runs.
#[test]
fn a_commissioning_that_cannot_identify_the_motor_writes_nothing() {
    let dir = TempDir::new("commission-fails");
    let etc = dir.join("etc");
    std::fs::create_dir_all(&etc).unwrap();
    let scenario = dir.join("warm.toml");
    std::fs::write(&scenario, "duration_s = 300.0\n").unwrap();
    let profile = dir.join("profile.toml");
    let run = |extra: &[&str]| {
        let mut cmd = Command::new(bin("fdi"));
        cmd.env("FDI_CONFIG_DIR", &etc)
            .args(["commission", "--instance", &instance("cm-fail"), "--motor", "paper"])
            .args(["--duration", "300", "--scenario"])
            .arg(&scenario)
            .arg("--out")
            .arg(&profile)
            .arg("--state-dir")
            .arg(dir.join("state"))
            .args(extra);
        cmd.output().unwrap()
    };
    let out = run(&[]);
    let err = String::from_utf8_lossy(&out.stderr);
    assert!(!out.status.success(), "{err}");
    assert!(err.contains("NOT identified: no heating"), "{err}");
    assert!(err.lines().last().unwrap().contains("nothing written"), "{err}");
    assert!(!profile.exists() && !profile.with_file_name("profile.model.toml").exists());

    std::fs::write(&profile, "# mine\n").unwrap();
    let out = run(&[]);
    let err = String::from_utf8_lossy(&out.stderr);
    assert!(!out.status.success());
    assert!(err.contains("exists: give --force to replace it"), "{err}");
    assert!(!err.contains("fdi commission cm-fail"), "the motor ran: {err}");
    assert_eq!(std::fs::read_to_string(&profile).unwrap(), "# mine\n");
}

/// A configuration that cannot diagnose (the `default` model classifies on
/// R̂₂₀, which needs the thermal model) is refused by `fdi check` and by
/// the classifier at its start, each in one line naming both keys.
#[test]
fn a_model_on_a_feature_the_estimator_does_not_produce_is_refused() {
    let dir = TempDir::new("cannot-diagnose");
    let etc = dir.join("etc");
    std::fs::create_dir_all(&etc).unwrap();
    let config = dir.join("bad.toml");
    std::fs::write(&config, "[motor]\nthermal_model = false\n[classifier]\nmodel = \"default\"\n")
        .unwrap();
    let mut cmd = Command::new(bin("fdi"));
    cmd.env("FDI_CONFIG_DIR", &etc)
        .args(["check", "--instance", &instance("cannot"), "--config"])
        .arg(&config)
        .arg("--state-dir")
        .arg(dir.join("state"));
    let out = cmd.output().unwrap();
    let text = String::from_utf8_lossy(&out.stdout);
    assert!(!out.status.success(), "{text}");
    let line = text
        .lines()
        .find(|l| l.contains("FAIL") && l.contains("thermal_model = false"))
        .unwrap_or_else(|| panic!("{text}"));
    assert!(line.contains("[classifier] model") && line.contains("r20_norm_ohm"), "{line}");

    let mut cmd = Command::new(bin("classifier"));
    cmd.env("FDI_CONFIG_DIR", &etc)
        .args(["--instance", &instance("cannot"), "--screen", "off", "--config"])
        .arg(&config)
        .arg("--state-dir")
        .arg(dir.join("state"));
    let out = cmd.output().unwrap();
    let err = String::from_utf8_lossy(&out.stderr);
    assert!(!out.status.success(), "{err}");
    let last = err.lines().last().unwrap_or_default();
    assert!(last.contains("thermal_model = false") && last.contains("[classifier] model"), "{err}");
}
