//! The profile `fdi commission` writes: a configuration layer with the
//! motor's identified facts over everything the instance was given, and
//! the model file of its healthy class that the profile names.
//!
//! The profile is self-contained: it carries the tables of every layer the
//! instance was configured with (`/etc/fdi/fdi.toml`, its own file,
//! `--config`), so `fdi run --config PROFILE` alone runs the commissioned
//! motor, with, over them:
//!
//! | table | keys | from |
//! |---|---|---|
//! | `[motor]` | `coil_r20_ohm`, `ke_nominal_v_per_rpm`, `thermal_resistance_k_per_w`, `thermal_tau_s`, `healthy_current_*`, `thermal_model = true` | identified |
//! | `[motor]` | `v_supply`, `ambient_c` | given (kept as the layers said) |
//! | `[estimator]` | `gate_rpm_step`, `gate_pwm_step`, `gate_ib_step` | the steps seen |
//! | `[classifier]` | `model` (the model file, absolute), `[[classifier.fault]]` | the fault list given, else the paper's classes scaled to this motor |

use std::fmt::Write as _;
use std::path::{Path, PathBuf};

use anyhow::Context as _;
use classifier::{ClassifierConfig, FaultSignature, HealthyModel};
use estimator::{EstimatorConfig, MotorEstimator, MotorSettings, Settings};
use estimator::{Given, Identified};
use runtime::ConfigFile;
use toml::Value;

use super::Plan;

/// The model file beside `profile`: `pump1.toml` → `pump1.model.toml`.
pub fn model_path(profile: &Path) -> PathBuf {
    let stem = profile.file_stem().map_or_else(|| "profile".into(), |s| s.to_string_lossy());
    profile.with_file_name(format!("{stem}.model.toml"))
}

/// Where `--force` keeps the file it replaces.
pub fn backup_of(path: &Path) -> PathBuf {
    let name = path.file_name().map_or_else(|| "profile".into(), |s| s.to_string_lossy());
    path.with_file_name(format!("{name}.before-commission"))
}

/// What is given, not identified: `[motor] v_supply` and `ambient_c`, the
/// frame period, `[estimator] pwm_min`.
pub fn given(file: &ConfigFile) -> anyhow::Result<Given> {
    let motor: MotorSettings = file.get()?;
    let est: EstimatorConfig = file.get()?;
    Ok(Given {
        v_supply: motor.v_supply,
        ambient_c: motor.thermal.ambient_c,
        period_s: f64::from(file.period_ms()?) / 1000.0,
        pwm_min: est.model.pwm_min,
        start_c: None,
    })
}

/// The healthy class's numbers: mean and covariance of (ΔR̂, Δī) over a
/// healthy run, and how many estimates they rest on.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Spread {
    /// Mean of (ΔR̂ Ω, Δī A).
    pub mean: [f64; 2],
    /// Their covariance.
    pub covariance: [[f64; 2]; 2],
    /// Estimates behind them.
    pub samples: u64,
}

/// K, the ambient temperature's wander over days that the healthy class
/// allows for (a 20-minute run sees little of it).
const AMBIENT_WANDER_K: f64 = 1.0;

/// Seconds of a replay not counted in the healthy spread: the estimate's
/// convergence from P0 at the start.
const SPREAD_SKIP_S: f64 = 60.0;

/// Seconds between restarts of the second replay ([`healthy_spread`]):
/// after a detected change the estimate is a fresh one, which sees the
/// operating point of the moment rather than the long memory's average of
/// several, and so departs further from the mean than the continuous
/// estimate does. The healthy class must hold both.
const RESTART_S: f64 = 45.0;

/// Seconds after each restart not counted: the young estimate's own
/// variance, which the classifier adds to the class's (P̂).
const FRESH_SKIP_S: f64 = 5.0;

/// The change detectors' tuning for this motor and its fault list
/// (`[estimator] change_drift`, `change_threshold`, `load_change_threshold`,
/// `change_baseline_frames`, `load_memory_frames`).
///
/// A step of δ standard deviations in a detector's score is found in about
/// (h + 1.166)/(δ − k) frames, and the false-alarm rate is set by
/// 2k(h + 1.166) (Siegmund's approximation, `estimator::change`). The
/// defaults (k 0.75, h 15) suit the paper motor's smallest class step
/// (1.4 σ). Here δ is the smallest signature's step in each channel's
/// score: ΔR·σ_ī/σ_e on the electrical one (the innovation along the
/// current's swing σ_ī about its mean, over the innovations' σ_e) and
/// Δī/σ_l on the load one (σ_l: the spread of ī about the healthy
/// current). k is half the smaller δ (within 0.25–0.75), and h keeps the
/// defaults' 2k(h + 1.166), so the false-alarm rate stays what it was.
///
/// The detectors' baselines follow the innovations' slow wander with a
/// time constant of B frames, and the load channel's estimate follows the
/// current with its memory M: both absorb a step too, so the CUSUM of a
/// step δ peaks at about B(δ − k − k ln(δ/k)) (at k = δ/2, 0.153 B δ),
/// which must exceed h with room to spare. B is the default 250 frames, or
/// longer as a small δ needs: B ≥ 3h / (0.153 δ), and M ≥ 1.5 B (measured
/// on board-sim's pump: at B = 650 and M = 500 a step of 0.71 σ was not
/// found; at B = 900 and M = 1350 within 2 s).
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Detectors {
    /// σ, the drift k.
    pub drift: f64,
    /// σ, the threshold h of both channels.
    pub threshold: f64,
    /// frames, the baselines' time constant B.
    pub baseline_frames: f64,
    /// frames, the load channel's memory M.
    pub load_memory_frames: f64,
    /// The smallest electrical and load steps, in σ of their scores.
    pub delta: [f64; 2],
}

/// Defaults' 2k(h + 1.166): 2 · 0.75 · (15 + 1.166).
const ARL_EXPONENT: f64 = 2.0 * 0.75 * (15.0 + 1.166);

/// [`Detectors`] from the run's frames, the identification and the fault list.
pub fn detectors(
    obs: &[estimator::Observation],
    id: &Identified,
    faults: &[FaultSignature],
    given: &Given,
) -> Detectors {
    let mut swing = estimator::RunningMean::new(50.0);
    let mut op = estimator::OperatingPoint::new(500.0, given.period_s);
    let (mut n, mut s2_swing, mut s2_load) = (0.0, 0.0, 0.0);
    for o in obs.iter().filter(|o| o.pwm >= given.pwm_min && o.ib_a > 0.0) {
        let ibar = o.ib_a / o.pwm;
        let accel = op.push(o.seq, o.rpm);
        let before = swing.mean();
        swing.push(ibar);
        if before.is_finite() {
            n += 1.0;
            s2_swing += (ibar - before).powi(2);
            s2_load += (ibar - id.healthy.at(o.rpm, accel)).powi(2);
        }
    }
    let (sd_swing, sd_load) = ((s2_swing / n).sqrt(), (s2_load / n).sqrt());
    let smallest = |f: fn(&FaultSignature) -> Option<f64>| {
        faults.iter().filter_map(f).map(f64::abs).filter(|v| *v > 0.0).fold(f64::INFINITY, f64::min)
    };
    let delta = [
        smallest(|f| f.delta_r_ohm) * sd_swing / id.residual_sd_v,
        smallest(|f| f.delta_i_a) / sd_load,
    ];
    let d = delta[0].min(delta[1]);
    let drift = if d.is_finite() { (0.5 * d).clamp(0.25, 0.75) } else { 0.75 };
    let drift = round_sig(drift, 2);
    let threshold = (10.0 * (ARL_EXPONENT / (2.0 * drift) - 1.166)).round() / 10.0;
    let peak = |b: f64| b * (d - drift - drift * (d / drift).ln());
    let mut baseline_frames: f64 = 250.0;
    while d.is_finite() && peak(baseline_frames) < 3.0 * threshold && baseline_frames < 3000.0 {
        baseline_frames += 50.0;
    }
    let load_memory_frames = (1.5 * baseline_frames).max(500.0);
    Detectors { drift, threshold, baseline_frames, load_memory_frames, delta }
}

/// The estimator's settings as the profile sets it up: the instance's,
/// with the motor's facts and the gate's limits identified.
pub fn commissioned_settings(
    p: &Plan,
    id: &Identified,
    det: &Detectors,
) -> anyhow::Result<Settings> {
    let est: EstimatorConfig = p.file.get()?;
    let mut motor: MotorSettings = p.file.get()?;
    motor.thermal_model = true;
    motor.thermal.coil_r20_ohm = id.r20_ohm.value;
    motor.thermal.resistance_k_per_w = id.thermal_resistance_k_per_w.value;
    motor.thermal.tau_s = id.thermal_tau_s.value;
    motor.ke_nominal_v_per_rpm = id.ke_v_per_rpm.value;
    motor.healthy = id.healthy;
    let mut model = est.model;
    model.gate.rpm_step = id.gate_rpm_step;
    model.gate.pwm_step = id.gate_pwm_step;
    model.gate.ib_step = id.gate_ib_step;
    model.change.drift = det.drift;
    model.change.threshold = det.threshold;
    model.change.baseline_frames = det.baseline_frames;
    model.load_change_threshold = det.threshold;
    model.load_memory_frames = det.load_memory_frames;
    Ok(Settings {
        rls: est.rls,
        model,
        motor,
        period: std::time::Duration::from_secs_f64(p.given.period_s),
    })
}

/// The healthy distribution of the departures: the run's frames replayed
/// through the estimator as the profile sets it up (the same
/// [`MotorEstimator`] the estimator process runs, from the identified
/// starting temperature), over the estimates after the first
/// [`SPREAD_SKIP_S`] that the estimator updated outside a change, pooled
/// with those of the same replay restarted every [`RESTART_S`] (from
/// [`FRESH_SKIP_S`] after each restart); its
/// variance widened by [`AMBIENT_WANDER_K`] of ambient and by the
/// identification's own sd.
pub fn healthy_spread(
    obs: &[estimator::Observation],
    id: &Identified,
    det: &Detectors,
    p: &Plan,
) -> anyhow::Result<Spread> {
    let settings = commissioned_settings(p, id, det)?;
    let holdoff = u64::from(settings.model.change.holdoff_frames);
    let mut est = MotorEstimator::new(settings).context("the commissioned settings")?;
    est.start_winding_at(id.start_c.value);
    // the same replay restarted every RESTART_S, as after a detected change
    let mut fresh = MotorEstimator::new(settings).context("the commissioned settings")?;
    fresh.start_winding_at(id.start_c.value);
    let skip = (SPREAD_SKIP_S / p.given.period_s) as usize;
    let restart_every = ((RESTART_S / p.given.period_s) as usize).max(1);
    let fresh_from = (FRESH_SKIP_S / p.given.period_s) as usize;
    let (mut n, mut sum, mut sq) = (0u64, [0.0; 2], [[0.0; 2]; 2]);
    let mut add = |x: [f64; 2]| {
        n += 1;
        for i in 0..2 {
            sum[i] += x[i];
            for j in 0..2 {
                sq[i][j] += x[i] * x[j];
            }
        }
    };
    for (k, o) in obs.iter().enumerate() {
        let e = est.step(*o);
        let f = fresh.step(*o);
        if k < skip {
            continue;
        }
        let since_restart = (k - skip) % restart_every;
        if since_restart == 0 {
            fresh.restart();
        }
        let settled = |e: &shared::Estimate| {
            let x = [e.motor.delta_r_ohm, e.motor.delta_i_a];
            (e.updated != 0 && e.motor.since_change >= holdoff && x.iter().all(|v| v.is_finite()))
                .then_some(x)
        };
        if let Some(x) = settled(&e) {
            add(x);
        }
        if since_restart >= fresh_from
            && let Some(x) = settled(&f)
        {
            add(x);
        }
    }
    anyhow::ensure!(n >= 100, "only {n} settled estimates in the replay: run longer");
    let nf = n as f64;
    let mean = [sum[0] / nf, sum[1] / nf];
    let mut covariance = [[0.0; 2]; 2];
    for i in 0..2 {
        for j in 0..2 {
            covariance[i][j] = sq[i][j] / nf - mean[i] * mean[j];
        }
    }
    // What a run of minutes cannot show: the ambient's wander (the model
    // takes ambient_c as fixed; 1 K moves the coil's R by R₂₀·α), and the
    // identification's own uncertainty of R₂₀ and of the healthy current.
    let r20 = id.r20_ohm.value;
    covariance[0][0] +=
        (r20 * estimator::COPPER_ALPHA_PER_K * AMBIENT_WANDER_K).powi(2) + id.r20_ohm.sd.powi(2);
    covariance[1][1] += id.healthy_sd[0].powi(2);
    Ok(Spread { mean, covariance, samples: n })
}

/// The fault list: `[[classifier.fault]]` as the layers give it, else the
/// paper's classes 1–4 scaled to this motor (their relative change of R
/// and of the mean current on the paper's motor, `shared::paper`).
pub fn signatures(file: &ConfigFile, id: &Identified) -> anyhow::Result<Vec<FaultSignature>> {
    let given = file.get::<ClassifierConfig>()?.fault;
    if !given.is_empty() {
        return Ok(given);
    }
    let rel = shared::paper::RELATIVE_SIGNATURES;
    Ok((1..rel.len())
        .map(|k| {
            let (dr, di) = rel[k];
            FaultSignature {
                name: shared::paper::CLASS_NAMES[k].to_owned(),
                delta_r_ohm: (dr != 0.0).then(|| round_sig(dr * id.r20_ohm.value, 4)),
                delta_i_a: (di != 0.0).then(|| round_sig(di * id.i_healthy_a, 4)),
            }
        })
        .collect())
}

/// `x` to `digits` significant digits (a number a person reads and edits).
fn round_sig(x: f64, digits: i32) -> f64 {
    if x == 0.0 || !x.is_finite() {
        return x;
    }
    let scale = 10f64.powi(digits - 1 - x.abs().log10().floor() as i32);
    (x * scale).round() / scale
}

/// The profile as a table: every layer's tables merged, the commissioned
/// keys over them.
fn profile_table(
    p: &Plan,
    id: &Identified,
    det: &Detectors,
    faults: &[FaultSignature],
) -> anyhow::Result<toml::Table> {
    let mut root = p.file.merged().clone();
    // a plant file's list of motors is not this instance's [motor]
    if root.get("motor").is_some_and(|m| !m.is_table()) {
        root.remove("motor");
    }
    let table = |root: &mut toml::Table, name: &str| -> anyhow::Result<toml::Table> {
        match root.remove(name) {
            None => Ok(toml::Table::new()),
            Some(Value::Table(t)) => Ok(t),
            Some(_) => anyhow::bail!("[{name}] is not a table"),
        }
    };
    let mut motor = table(&mut root, "motor")?;
    let f = |v: f64| Value::Float(v);
    motor.insert("v_supply".into(), f(p.given.v_supply));
    motor.insert("ambient_c".into(), f(p.given.ambient_c));
    motor.insert("thermal_model".into(), Value::Boolean(true));
    motor.insert("coil_r20_ohm".into(), f(id.r20_ohm.value));
    motor.insert("ke_nominal_v_per_rpm".into(), f(id.ke_v_per_rpm.value));
    motor.insert("thermal_resistance_k_per_w".into(), f(id.thermal_resistance_k_per_w.value));
    motor.insert("thermal_tau_s".into(), f(id.thermal_tau_s.value));
    motor.insert("healthy_current_a".into(), f(id.healthy.i0_a));
    motor.insert("healthy_current_a_per_krpm".into(), f(id.healthy.per_krpm));
    motor.insert("healthy_current_a_s_per_krpm".into(), f(id.healthy.s_per_krpm));
    root.insert("motor".into(), Value::Table(motor));
    let mut est = table(&mut root, "estimator")?;
    est.insert("gate_rpm_step".into(), f(id.gate_rpm_step));
    est.insert("gate_pwm_step".into(), f(id.gate_pwm_step));
    est.insert("gate_ib_step".into(), f(id.gate_ib_step));
    est.insert("change_drift".into(), f(det.drift));
    est.insert("change_threshold".into(), f(det.threshold));
    est.insert("change_baseline_frames".into(), f(det.baseline_frames));
    est.insert("load_memory_frames".into(), f(det.load_memory_frames));
    est.insert("load_change_threshold".into(), f(det.threshold));
    root.insert("estimator".into(), Value::Table(est));
    let mut cls = table(&mut root, "classifier")?;
    let model = p.model.to_str().context("the model file's path is not UTF-8")?;
    cls.insert("model".into(), Value::String(model.to_owned()));
    let list: Vec<Value> = faults
        .iter()
        .map(|s| Value::try_from(s).map_err(anyhow::Error::from))
        .collect::<anyhow::Result<_>>()?;
    cls.insert("fault".into(), Value::Array(list));
    root.insert("classifier".into(), Value::Table(cls));
    Ok(root)
}

/// `text` with a comment after each identified key of `[motor]` and
/// `[estimator]`: its standard deviation and where it came from.
fn annotate(text: &str, id: &Identified) -> String {
    let notes: [(&str, String); 15] = [
        ("coil_r20_ohm", format!("Ω ± {:.2e}, identified", id.r20_ohm.sd)),
        ("ke_nominal_v_per_rpm", format!("V/rpm ± {:.2e}, identified", id.ke_v_per_rpm.sd)),
        (
            "thermal_resistance_k_per_w",
            format!("K/W ± {:.2e}, identified", id.thermal_resistance_k_per_w.sd),
        ),
        ("thermal_tau_s", format!("s ± {:.2e}, identified", id.thermal_tau_s.sd)),
        ("healthy_current_a", format!("A ± {:.2e}, identified", id.healthy_sd[0])),
        ("healthy_current_a_per_krpm", format!("A/krpm ± {:.2e}, identified", id.healthy_sd[1])),
        (
            "healthy_current_a_s_per_krpm",
            format!("A·s/krpm ± {:.2e}, identified", id.healthy_sd[2]),
        ),
        ("gate_rpm_step", "rpm per frame, 1.5 × the largest step seen".into()),
        ("gate_pwm_step", "duty per frame, 1.5 × the largest step seen".into()),
        ("gate_ib_step", "A per frame, 1.5 × the largest step seen".into()),
        ("change_drift", "σ, half the smallest fault's step (fdi commission)".into()),
        ("change_threshold", "σ, the default false-alarm rate at this drift".into()),
        ("change_baseline_frames", "frames, long enough for the smallest fault's step".into()),
        ("load_memory_frames", "frames, 1.5 × the baselines' time constant".into()),
        ("load_change_threshold", "σ, the default false-alarm rate at this drift".into()),
    ];
    let mut out = String::with_capacity(text.len() + 1024);
    for line in text.lines() {
        out.push_str(line);
        let key = line.split('=').next().unwrap_or("").trim();
        if let Some((_, note)) = notes.iter().find(|(k, _)| *k == key) {
            let _ = write!(out, "  # {note}");
        } else if key == "v_supply" || key == "ambient_c" {
            out.push_str("  # given, not identified");
        }
        out.push('\n');
    }
    out
}

/// Writes the model file and the profile (replacing an old profile only
/// as the plan allows, keeping it beside), then reads both back through
/// the estimator's and the classifier's resolvers, as `fdi check` does.
pub fn write(
    p: &Plan,
    id: &Identified,
    det: &Detectors,
    faults: &[FaultSignature],
    spread: &Spread,
) -> anyhow::Result<()> {
    let healthy = HealthyModel {
        features: vec![classifier::Feature::DeltaR, classifier::Feature::DeltaI],
        description: Some(format!(
            "fdi commission of instance {}: {} frames ({:.0} s) of the healthy motor",
            p.run.instance,
            id.frames_used,
            id.frames_used as f64 * p.given.period_s
        )),
        mean: spread.mean.to_vec(),
        covariance: spread.covariance.iter().map(|r| r.to_vec()).collect(),
        samples: spread.samples,
        coil_r20_ohm: id.r20_ohm.value,
        i_healthy_a: id.i_healthy_a,
        rpm_min: id.rpm_min,
        rpm_max: id.rpm_max,
    };
    let table = profile_table(p, id, det, faults)?;
    let body = annotate(&toml::to_string(&table)?, id);
    let text = format!(
        "# The profile of instance {} written by fdi commission: the motor's facts\n\
         # identified from a healthy run, over the settings it was given.\n\
         # Run it with: fdi run --instance {} --config {}\n\n{body}",
        p.run.instance,
        p.run.instance,
        p.profile.display()
    );
    if p.profile.exists() {
        let backup = backup_of(&p.profile);
        std::fs::rename(&p.profile, &backup).with_context(|| {
            format!("cannot keep {} as {}", p.profile.display(), backup.display())
        })?;
    }
    write_file(&p.model, &healthy.to_toml())?;
    write_file(&p.profile, &text)?;
    let back = runtime::config::load_for(&p.run.instance, Some(&p.profile))?;
    let dir = &p.run.state_dir;
    estimator::resolve(&back, &runtime::args::EstimatorArgs::default(), dir)
        .context("the profile written does not resolve for the estimator")?;
    classifier::resolve(&back, &runtime::args::ClassifierArgs::default(), dir)
        .context("the profile written does not resolve for the classifier")?;
    Ok(())
}

/// Writes `text` to `path` whole: a temporary file beside it, synced, renamed over.
fn write_file(path: &Path, text: &str) -> anyhow::Result<()> {
    let tmp = path.with_extension("tmp");
    std::fs::write(&tmp, text).with_context(|| format!("cannot write {}", tmp.display()))?;
    std::fs::File::open(&tmp).and_then(|f| f.sync_all())?;
    std::fs::rename(&tmp, path).with_context(|| format!("cannot write {}", path.display()))
}

/// The summary's lines of the detectors' tuning and the healthy class.
pub fn detectors_line(d: &Detectors, spread: &Spread) -> String {
    let mut s = format!(
        "  change detectors           drift {} σ, threshold {} σ, baseline {} frames, load memory {} frames \
         (smallest fault: {:.2} σ electrical, {:.2} σ load)\n",
        d.drift, d.threshold, d.baseline_frames, d.load_memory_frames, d.delta[0], d.delta[1]
    );
    if d.delta[0].min(d.delta[1]) < 0.5 {
        s += "  note: the smallest fault moves its detector's score by less than 0.5 σ: it is found \
              by the slow estimate (minutes), not by a detected change\n";
    }
    let _ = writeln!(
        s,
        "  healthy class              ΔR {:+.4} Ω ± {:.4}, Δī {:+.4} A ± {:.4} over {} estimates",
        spread.mean[0],
        spread.covariance[0][0].sqrt(),
        spread.mean[1],
        spread.covariance[1][1].sqrt(),
        spread.samples
    );
    s
}

/// Whether `m` leaves the motor unidentified (only one speed does not: the
/// healthy current is known at that speed, and another speed is unknown to
/// the diagnosis anyway).
pub fn fatal(m: &estimator::Missing) -> bool {
    !matches!(m, estimator::Missing::OneSpeed { .. })
}

/// What `m` left unidentified, in a few words (its sentence says why).
pub fn what(m: &estimator::Missing) -> &'static str {
    use estimator::Missing as M;
    match m {
        M::TooFewFrames { .. } => "anything (too few frames: line down or motor stopped)",
        M::NoHeating { .. } => "the thermal constants (no heating)",
        M::NoExcitation { .. } => "R apart from K_E (too little excitation)",
        M::StartTemperature { .. } => "R₂₀ (the start temperature)",
        M::StartMismatch { .. } => "R₂₀ (the run did not start cold)",
        M::OneSpeed { .. } => "the healthy current's speed dependence (one speed)",
    }
}

/// What was learned, how sure, and what was not: the end of `fdi commission`.
pub fn summary(id: &Identified, given: &Given) -> String {
    let mut s = String::new();
    let rel = |e: &estimator::Uncertain| 100.0 * e.sd / e.value.abs();
    let _ = writeln!(
        s,
        "Identified from {} frames ({:.0} s of motor time), given V_supply {} V and ambient {} °C:",
        id.frames_used,
        id.frames_used as f64 * given.period_s,
        given.v_supply,
        given.ambient_c
    );
    for (name, e, unit) in [
        ("R₂₀ (coil at 20 °C)", &id.r20_ohm, "Ω"),
        ("K_E", &id.ke_v_per_rpm, "V/rpm"),
        ("R_th (winding to ambient)", &id.thermal_resistance_k_per_w, "K/W"),
        ("τ (thermal)", &id.thermal_tau_s, "s"),
    ] {
        let _ =
            writeln!(s, "  {name:<26} {:>12.6} {unit} ± {:.2e} ({:.2} %)", e.value, e.sd, rel(e));
    }
    let h = &id.healthy;
    let _ = writeln!(
        s,
        "  healthy current            {:.4} A + {:.4} A/krpm · ω + {:.4} A·s/krpm · dω/dt (± {:.1e}, {:.1e}, {:.1e})",
        h.i0_a, h.per_krpm, h.s_per_krpm, id.healthy_sd[0], id.healthy_sd[1], id.healthy_sd[2]
    );
    let _ = writeln!(
        s,
        "  winding                    from {:.1} °C (± {:.1}), moved {:.1} K over the run; mean current {:.3} A",
        id.start_c.value, id.start_c.sd, id.temperature_rise_k, id.i_healthy_a
    );
    let _ = writeln!(
        s,
        "  speeds run                 {:.0}–{:.0} rpm (another speed is diagnosed as unknown)",
        id.rpm_min, id.rpm_max
    );
    let _ = writeln!(
        s,
        "  gate                       {:.0} rpm, {:.3} duty, {:.2} A per frame; residual {:.3} V",
        id.gate_rpm_step, id.gate_pwm_step, id.gate_ib_step, id.residual_sd_v
    );
    for m in &id.missing {
        let what = if fatal(m) { "NOT identified" } else { "note" };
        let _ = writeln!(s, "  {what}: {m}");
    }
    s
}
