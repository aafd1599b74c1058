//! `fdi bench diagnosis --motor FILE … --duty FILE`: the diagnosis of any
//! motor under any duty, learned from a healthy run, measured over the
//! whole pipeline in fast mode on board-sim.
//!
//! Per motor ([`MotorBench::motors`]: a shipped motor's name or a motor
//! file, `acquisition::sim::Profile::load`):
//!
//! 1. **Commissioning**: [`crate::ops::commission::commission`] in fast mode
//!    on the `commission-20min` duty (seed 1), given `given.toml`
//!    ([`given_toml`]: the motor file's supply, ambient and `[scaling]`,
//!    and its classes 1–4 as `[[classifier.fault]]` signatures: ΔR = the
//!    class's added resistance, Δī = its load torque / K_T). Identification
//!    error: the commissioned R₂₀, K_E, R_th and τ against the motor file's
//!    own, in %. A commissioning that fails is a row with its error; the
//!    bench goes on with the next motor.
//! 2. **Transitions** ([`fault_steps`]), one run per seed under the duty
//!    ([`MotorBench::duty`], repeated by `Scenario::with_duty`), with the
//!    commissioned profile as the config: healthy, then each class k = 1…4
//!    for [`MotorBench::after_s`] with healthy between, the onsets at
//!    170 + 240·j s (off the duty's 5-minute set-point changes), then the
//!    *halfway* fault: class 1's truth with ΔR = (ΔR₁ + ΔR₂)/2. Per onset
//!    and per recovery: the isolation delay (the step until its class is
//!    reported for good, a `changing` within a set-point's own transient
//!    aside: [`isolation_delay`]) and the
//!    diagnoses naming a wrong class (neither the step's class nor the one
//!    before). For the halfway fault, over its steady part (from
//!    [`HALFWAY_SETTLE_S`] after the step to its end, read from the run's
//!    `diagnosis.csv`): the share of `unknown` and the mean ΔR̂ against the
//!    truth.
//! 3. **Fault free**: [`MotorBench::hours`] of class 0 under the duty:
//!    false alarms (episodes of a class other than 0 reported),
//!    `unknown` episodes, and the `changing` episodes after start-up
//!    (runs of `changing` in the run's `timeline.csv`, which is removed
//!    once read: a day is hundreds of MB). A `changing` episode is *long*
//!    ([`long_changing`]) unless it starts within the change's `ramp_s` +
//!    [`CHANGE_WINDOW_S`] after a set-point change (the ramp's end, where
//!    the acceleration steps, is part of the change) and lasts at most
//!    that change's `ramp_s` + [`TRANSIENT_MARGIN_S`]: the set-point's own
//!    transient. Also the
//!    diagnoses and the changes the estimator detected.
//!
//! `bench.csv` in the output folder has one row per motor and run (kind
//! `commission`, `transitions` per seed, `fault-free`), columns:
//!
//! | column | kinds | meaning |
//! |---|---|---|
//! | `motor` | all | the motor's name |
//! | `kind` | all | `commission`, `transitions` or `fault-free` |
//! | `seed` | transitions, fault-free | board-sim's seed |
//! | `error` | all | why the run failed (empty: it did not) |
//! | `r20_err_pct`, `ke_err_pct`, `rth_err_pct`, `tau_err_pct` | commission | identification error, % of the truth |
//! | `transitions` | transitions | onsets and recoveries measured |
//! | `not_isolated` | transitions | of them, not isolated by the next step |
//! | `median_delay_s`, `max_delay_s` | transitions | isolation delay over the isolated ones (s of motor time) |
//! | `wrong` | transitions, fault-free | diagnoses that named a wrong class (the halfway fault's not counted) |
//! | `halfway_truth_ohm` | transitions | the halfway fault's added resistance (Ω) |
//! | `halfway_unknown_share` | transitions | share of `unknown` in its steady part |
//! | `halfway_wrong` | transitions | diagnoses during the halfway fault naming a class other than 0 and 1 |
//! | `halfway_dr_ohm`, `halfway_dr_err_pct` | transitions | mean ΔR̂ there (Ω) and its error (% of the truth) |
//! | `hours` | fault-free | motor hours |
//! | `diagnoses` | transitions, fault-free | diagnoses received |
//! | `false_alarms` | fault-free | episodes of a class other than 0 |
//! | `unknown_episodes`, `unknown_s` | fault-free | episodes of `unknown` after start-up, and their total time (s) |
//! | `changing_episodes`, `long_changing`, `longest_changing_s` | fault-free | `changing` episodes after start-up, the long ones, the longest (s) |
//! | `changes` | fault-free | changes the estimator detected |
//!
//! Principal types: [`MotorBench`] (what to run), [`MotorResult`] (what
//! was measured), [`run_motor_bench`] and [`format`].

use std::fmt::Write as _;
use std::path::{Path, PathBuf};

use acquisition::sim::scenario::FaultStep;
use acquisition::sim::{Profile, Scenario};
use shared::DiagnosisState;

use super::bench_diagnosis::fast_run;
use super::demo::Demo;
use super::timeline::Segment;
use crate::ops::commission::{CommissionOptions, DEFAULT_DURATION_S, commission};
use crate::orchestra::run::SimBoard;

/// A `changing` episode that starts later than this after a set-point
/// change is not that change's transient (s of motor time).
pub const CHANGE_WINDOW_S: f64 = 30.0;
/// A set-point change's transient lasts at most its ramp plus this (s).
pub const TRANSIENT_MARGIN_S: f64 = 20.0;
/// The halfway fault's steady part starts this long after its onset (s).
pub const HALFWAY_SETTLE_S: f64 = 20.0;
/// The first fault's onset (s of motor time).
const FIRST_ONSET_S: f64 = 170.0;
/// Onset to onset (s), at least; longer when `after_s` needs it.
const ONSET_SPACING_S: f64 = 240.0;
/// Healthy time after each fault at least (s).
const MIN_HEALTHY_S: f64 = 60.0;

/// What to run.
#[derive(Debug, Clone)]
pub struct MotorBench {
    /// Motors: shipped names (fan-12v, pump-48v, conveyor-24v, paper) or files.
    pub motors: Vec<String>,
    /// The duty: a shipped duty's name or a scenario file. By default, `steps-5min`.
    pub duty: String,
    /// Seeds of the transition runs: 1, 2, …, seeds. By default, 3.
    pub seeds: u64,
    /// Motor hours of the fault-free run (0: none). By default, 24.
    pub hours: f64,
    /// Motor time each fault lasts (s). By default, 120.
    pub after_s: f64,
    /// Run the transitions (false: commissioning and fault free only). By default, true.
    pub transitions: bool,
    /// Output folder.
    pub out: PathBuf,
}

impl MotorBench {
    /// The defaults for `motors`, writing to `out`.
    pub fn new(motors: Vec<String>, out: PathBuf) -> Self {
        Self {
            motors,
            duty: "steps-5min".into(),
            seeds: 3,
            hours: 24.0,
            after_s: 120.0,
            transitions: true,
            out,
        }
    }
}

/// Identification error, % of the motor file's truth.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Identification {
    /// R₂₀.
    pub r20_pct: f64,
    /// K_E.
    pub ke_pct: f64,
    /// Thermal resistance R_th.
    pub rth_pct: f64,
    /// Thermal time constant τ.
    pub tau_pct: f64,
}

/// One onset or recovery of a transition run.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Transition {
    /// Class from the step on.
    pub class: u32,
    /// Class before it.
    pub previous: u32,
    /// Motor time of the step (s).
    pub at_s: f64,
    /// Step → its class reported for good (s); `None`: not by the next step.
    pub isolated_s: Option<f64>,
    /// Diagnoses naming neither class.
    pub wrong: usize,
}

/// The halfway fault of a transition run.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Halfway {
    /// Its added resistance (Ω).
    pub truth_ohm: f64,
    /// Share of `unknown` in its steady part.
    pub unknown_share: f64,
    /// Mean ΔR̂ there (Ω; NaN: none).
    pub delta_r_ohm: f64,
    /// Diagnoses naming a class other than 0 and 1.
    pub wrong: usize,
}

/// One transition run.
#[derive(Debug, Clone, PartialEq)]
pub struct TransitionsRun {
    /// board-sim's seed.
    pub seed: u64,
    /// The onsets and recoveries, in time order.
    pub transitions: Vec<Transition>,
    /// The halfway fault.
    pub halfway: Halfway,
    /// Diagnoses received.
    pub diagnoses: u64,
}

/// The fault-free run.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct FaultFree {
    /// Motor hours.
    pub hours: f64,
    /// Diagnoses received.
    pub diagnoses: u64,
    /// Diagnoses naming a class other than 0.
    pub wrong: usize,
    /// Episodes of a class other than 0.
    pub false_alarms: usize,
    /// Episodes of `unknown` after start-up.
    pub unknown_episodes: usize,
    /// Their total motor time (s).
    pub unknown_s: f64,
    /// Episodes of `changing` after start-up.
    pub changing_episodes: usize,
    /// Of them, longer than a set-point's transient ([`long_changing`]).
    pub long_changing: usize,
    /// The longest of them (s; 0: none).
    pub longest_changing_s: f64,
    /// Changes the estimator detected.
    pub changes: u64,
}

/// Everything measured on one motor; a run that failed is its error.
#[derive(Debug, Clone, PartialEq)]
pub struct MotorResult {
    /// The motor's name.
    pub motor: String,
    /// The commissioning.
    pub commission: Result<Identification, String>,
    /// The transition runs, per seed.
    pub transitions: Vec<Result<TransitionsRun, String>>,
    /// The fault-free run (`None`: not run).
    pub fault_free: Option<Result<FaultFree, String>>,
}

/// The fault list of `p`'s classes 1–4 as `[[classifier.fault]]`
/// signatures: ΔR = the class's added resistance, Δī = load / K_T.
pub fn signatures(p: &Profile) -> anyhow::Result<Vec<classifier::FaultSignature>> {
    (1..p.faults.len())
        .map(|k| {
            let f = p.faults[k];
            let dr = (f.added_r_ohm != 0.0).then_some(f.added_r_ohm);
            let di = (f.load_nm != 0.0).then(|| f.load_nm / p.motor.kt_nm_per_a);
            let name = match (dr, di) {
                (Some(r), None) => format!("resistance +{r:.3} Ω"),
                (None, Some(i)) => format!("load +{i:.3} A"),
                (Some(r), Some(i)) => format!("resistance +{r:.3} Ω, load +{i:.3} A"),
                (None, None) => anyhow::bail!(
                    "motor {}: class {k} adds neither resistance nor load, so it is no fault",
                    p.name
                ),
            };
            Ok(classifier::FaultSignature { name, delta_r_ohm: dr, delta_i_a: di })
        })
        .collect()
}

/// The commissioning's `given.toml` for `p`: `[motor] v_supply, ambient_c`,
/// the board's `[scaling]` and the fault list ([`signatures`]).
pub fn given_toml(p: &Profile) -> anyhow::Result<String> {
    let mut motor = toml::Table::new();
    motor.insert("v_supply".into(), p.supply_v.into());
    motor.insert("ambient_c".into(), p.thermal.ambient_c.into());
    let faults =
        signatures(p)?.into_iter().map(toml::Value::try_from).collect::<Result<Vec<_>, _>>()?;
    let mut cls = toml::Table::new();
    cls.insert("fault".into(), toml::Value::Array(faults));
    let mut root = toml::Table::new();
    root.insert("motor".into(), motor.into());
    root.insert("scaling".into(), toml::Value::try_from(p.scaling)?);
    root.insert("classifier".into(), cls.into());
    Ok(format!(
        "# given for commissioning motor {}: its supply, ambient, scaling and fault list\n{}",
        p.name,
        toml::to_string(&root)?
    ))
}

/// The transition run's faults on `p`: healthy, each class 1–4 for
/// `after_s` with healthy between, then the halfway fault (class 1's truth
/// with ΔR = (ΔR₁ + ΔR₂)/2) and healthy to the end. Returns the steps, the
/// halfway step's index and the scenario's duration.
pub fn fault_steps(p: &Profile, after_s: f64) -> (Vec<FaultStep>, usize, f64) {
    let spacing = ONSET_SPACING_S.max(after_s + MIN_HEALTHY_S);
    let mut steps = vec![FaultStep::class(0.0, 0)];
    let onset = |j: usize| FIRST_ONSET_S + spacing * j as f64;
    for k in 1..=4u32 {
        let at = onset(k as usize - 1);
        steps.push(FaultStep::class(at, k));
        steps.push(FaultStep::class(at + after_s, 0));
    }
    let at = onset(4);
    let halfway = 0.5 * (p.faults[1].added_r_ohm + p.faults[2].added_r_ohm);
    steps.push(FaultStep {
        added_r_ohm: Some(halfway),
        load_nm: Some(0.0),
        ..FaultStep::class(at, 1)
    });
    let index = steps.len() - 1;
    steps.push(FaultStep::class(at + after_s, 0));
    (steps, index, onset(5))
}

/// `s` as scenario TOML (what `Scenario::parse` reads back): its duration,
/// start, faults, set-points and duty steps (no link faults).
pub fn scenario_text(s: &Scenario) -> String {
    let mut t = format!("duration_s = {:?}\ncold_start = {}\n", s.duration_s, s.cold_start);
    for f in &s.faults {
        let _ = writeln!(t, "[[fault]]\nat_s = {:?}\nclass = {}", f.at_s, f.class);
        if let Some(r) = f.added_r_ohm {
            let _ = writeln!(t, "added_r_ohm = {r:?}");
        }
        if let Some(l) = f.load_nm {
            let _ = writeln!(t, "load_nm = {l:?}");
        }
    }
    for p in &s.setpoints {
        let _ = writeln!(t, "[[setpoint]]\nat_s = {:?}\nramp_s = {:?}", p.at_s, p.ramp_s);
        if let Some(r) = p.rpm {
            let _ = writeln!(t, "rpm = {r:?}");
        }
        if let Some(f) = p.rpm_fraction {
            let _ = writeln!(t, "rpm_fraction = {f:?}");
        }
    }
    for d in &s.duty_steps {
        let _ = writeln!(
            t,
            "[[duty]]\nat_s = {:?}\nduty = {:?}\nramp_s = {:?}",
            d.at_s, d.duty, d.ramp_s
        );
    }
    t
}

/// A stretch of motor time: (start, end) (s).
pub type Span = (f64, f64);

/// Runs of consecutive diagnoses in one state, fed in time order:
/// (start, end) motor times, the end being the last diagnosis in it.
/// Diagnoses before the first one out of the state (the start-up) are not
/// counted.
#[derive(Debug, Clone, Default)]
pub struct Episodes {
    started: bool,
    open: Option<Span>,
    done: Vec<Span>,
}

impl Episodes {
    /// The diagnosis at motor time `t` (s), `inside` the state or not.
    pub fn push(&mut self, t: f64, inside: bool) {
        if !inside {
            self.started = true;
            self.done.extend(self.open.take());
        } else if self.started {
            self.open = Some(self.open.map_or((t, t), |(s, _)| (s, t)));
        }
    }

    /// The episodes, the one still open at the end included.
    pub fn finish(mut self) -> Vec<Span> {
        self.done.extend(self.open.take());
        self.done
    }
}

/// How many of the `changing` `episodes` are longer than a set-point's
/// own transient: an episode is a change's transient when it starts within
/// ramp_s + [`CHANGE_WINDOW_S`] after the change (`changes`: (at_s, ramp_s)) and
/// lasts at most its ramp_s + [`TRANSIENT_MARGIN_S`]; every other is long.
pub fn long_changing(episodes: &[Span], changes: &[(f64, f64)]) -> usize {
    episodes
        .iter()
        .filter(|&&(start, end)| {
            !changes.iter().any(|&(at, ramp)| {
                (at..=at + ramp + CHANGE_WINDOW_S).contains(&start)
                    && end - start <= ramp + TRANSIENT_MARGIN_S
            })
        })
        .count()
}

fn pct(value: f64, truth: f64) -> f64 {
    100.0 * (value - truth) / truth
}

fn median(v: &mut [f64]) -> f64 {
    v.sort_by(f64::total_cmp);
    let n = v.len();
    match n {
        0 => f64::NAN,
        _ if n % 2 == 1 => v[n / 2],
        _ => 0.5 * (v[n / 2 - 1] + v[n / 2]),
    }
}

/// A motor's name as a folder name.
fn slug(name: &str) -> String {
    name.chars().map(|c| if c.is_ascii_alphanumeric() || c == '-' { c } else { '_' }).collect()
}

/// A motor given by a file path made absolute (the processes may start
/// elsewhere); a shipped name as it is.
fn motor_arg(motor: &str) -> anyhow::Result<String> {
    let shipped = Profile::by_name(motor).is_some()
        || acquisition::sim::motor_file::SHIPPED.iter().any(|(n, _)| *n == motor);
    if shipped {
        Ok(motor.to_owned())
    } else {
        Ok(std::path::absolute(motor)?.display().to_string())
    }
}

/// Commissions `p` (given as `motor`) in `dir`; returns the profile and the
/// identification error.
fn commission_motor(
    dir: &Path,
    motor: &str,
    p: &Profile,
    instance: String,
) -> anyhow::Result<(PathBuf, Identification)> {
    std::fs::create_dir_all(dir)?;
    let given = dir.join("given.toml");
    std::fs::write(&given, given_toml(p)?)?;
    let c = commission(&CommissionOptions {
        instance,
        port: None,
        duration_s: DEFAULT_DURATION_S,
        out: Some(dir.join("profile.toml")),
        config: Some(given),
        state_dir: Some(dir.join("state")),
        lossless: false,
        force: true,
        // commission-20min starts the winding at ambient (cold_start)
        cold: true,
        sim: SimBoard {
            motor: Some(motor.to_owned()),
            scenario: Some("commission-20min".into()),
            seed: Some(1),
            ..SimBoard::default()
        },
    })?;
    let id = &c.identified;
    let ident = Identification {
        r20_pct: pct(id.r20_ohm.value, p.motor.r20_ohm),
        ke_pct: pct(id.ke_v_per_rpm.value, p.motor.ke_v_per_rpm),
        rth_pct: pct(id.thermal_resistance_k_per_w.value, p.thermal.r_th_k_per_w),
        tau_pct: pct(id.thermal_tau_s.value, p.thermal.tau_s),
    };
    Ok((c.profile, ident))
}

/// One watched run of `scenario` on `motor` in `dir` with the `profile`
/// (timeline.csv written when `timeline`).
fn one_run(
    dir: &Path,
    scenario: &Scenario,
    motor: &str,
    seed: u64,
    profile: &Path,
    instance: String,
    timeline: bool,
) -> anyhow::Result<Demo> {
    std::fs::create_dir_all(dir)?;
    let path = dir.join("scenario.toml");
    std::fs::write(&path, scenario_text(scenario))?;
    let sim = SimBoard {
        scenario: Some(path.display().to_string()),
        seed: Some(seed),
        motor: Some(motor.to_owned()),
        ..SimBoard::default()
    };
    fast_run(dir, sim, profile, &instance, timeline)
}

fn column(headers: &csv::StringRecord, name: &str, file: &Path) -> anyhow::Result<usize> {
    headers
        .iter()
        .position(|h| h == name)
        .ok_or_else(|| anyhow::anyhow!("{}: no column {name}", file.display()))
}

/// The halfway fault's steady part in `diagnosis.csv` (motor time = seq ×
/// the frame period): share of `unknown` and mean ΔR̂.
fn halfway_steady(file: &Path, from_s: f64, to_s: f64) -> anyhow::Result<(f64, f64)> {
    let mut r = csv::Reader::from_path(file)
        .map_err(|e| anyhow::anyhow!("{}: cannot read ({e})", file.display()))?;
    let h = r.headers()?.clone();
    let (seq, state, dr) =
        (column(&h, "seq", file)?, column(&h, "state", file)?, column(&h, "delta_r_ohm", file)?);
    let (mut n, mut unknown, mut sum, mut n_dr) = (0u64, 0u64, 0.0, 0u64);
    for row in r.records() {
        let row = row?;
        let t = row[seq].parse::<f64>().unwrap_or(f64::NAN) * shared::protocol::DEFAULT_PERIOD_S;
        if !(from_s..to_s).contains(&t) {
            continue;
        }
        n += 1;
        unknown += u64::from(&row[state] == DiagnosisState::Unknown.as_str());
        if let Ok(v) = row[dr].parse::<f64>()
            && v.is_finite()
        {
            sum += v;
            n_dr += 1;
        }
    }
    anyhow::ensure!(n > 0, "{}: no diagnoses in {from_s}–{to_s} s", file.display());
    Ok((unknown as f64 / n as f64, if n_dr > 0 { sum / n_dr as f64 } else { f64::NAN }))
}

fn segment_at(segs: &[Segment], at_s: f64) -> Option<&Segment> {
    // a segment starts at its first diagnosed frame, within a frame or two of the step
    segs.iter().find(|s| (s.start_s - at_s).abs() < 1.0)
}

/// The isolation delay of the step at `at_s` to `class` (until `end_s`),
/// from `diagnosis.csv`: from the onset to the start of the run of reports
/// of `class` that lasts to the stretch's end, where a `changing` within a
/// set-point's or a duty step's own transient (`changes`: at, ramp; from
/// its start to ramp + [`TRANSIENT_MARGIN_S`] after) does not end the run:
/// the fault-free criterion allows exactly that transient. Unknown and any
/// other class do. `None`: not reported by the end.
fn isolation_delay(
    file: &Path,
    at_s: f64,
    end_s: f64,
    class: u32,
    changes: &[(f64, f64)],
) -> anyhow::Result<Option<f64>> {
    let mut r = csv::Reader::from_path(file)
        .map_err(|e| anyhow::anyhow!("{}: cannot read ({e})", file.display()))?;
    let h = r.headers()?.clone();
    let (seq, state, cls) =
        (column(&h, "seq", file)?, column(&h, "state", file)?, column(&h, "class", file)?);
    let in_transient = |t: f64| {
        changes.iter().any(|&(at, ramp)| (at..=at + ramp + TRANSIENT_MARGIN_S).contains(&t))
    };
    let want = class.to_string();
    let mut streak: Option<f64> = None;
    for row in r.records() {
        let row = row?;
        let t = row[seq].parse::<f64>().unwrap_or(f64::NAN) * shared::protocol::DEFAULT_PERIOD_S;
        if !(at_s..end_s).contains(&t) {
            continue;
        }
        if row[cls] == *want {
            streak.get_or_insert(t);
        } else if !(&row[state] == DiagnosisState::Changing.as_str() && in_transient(t)) {
            streak = None;
        }
    }
    Ok(streak.map(|t| t - at_s))
}

/// One transition run of seed `seed`: the steps' delays and wrong classes,
/// and the halfway fault.
fn transitions_run(
    b: &MotorBench,
    ctx: &MotorCtx,
    duty: &Scenario,
    seed: u64,
    instance: String,
) -> anyhow::Result<TransitionsRun> {
    let (steps, half, duration) = fault_steps(&ctx.profile, b.after_s);
    let faults = Scenario {
        name: "transitions".into(),
        faults: steps.clone(),
        ..Scenario::constant(0, duration)
    };
    let dir = ctx.dir.join(format!("transitions-s{seed}"));
    let scenario = faults.with_duty(duty);
    let r = one_run(&dir, &scenario, &ctx.motor, seed, &ctx.profile_file, instance, false)?;
    let segs = &r.outcome.watch.segments;
    let changes = drive_changes(&scenario);
    let log = dir.join("diagnosis.csv");
    let mut transitions = Vec::new();
    let mut halfway = None;
    for (i, w) in steps.windows(2).enumerate() {
        let (prev, step) = (w[0], w[1]);
        let seg = segment_at(segs, step.at_s).ok_or_else(|| {
            anyhow::anyhow!("{}: no diagnoses after {} s", dir.display(), step.at_s)
        })?;
        if i + 1 == half {
            let end = steps.get(half + 1).map_or(duration, |s| s.at_s);
            let (share, dr) =
                halfway_steady(&dir.join("diagnosis.csv"), step.at_s + HALFWAY_SETTLE_S, end)?;
            let truth = step.added_r_ohm.unwrap_or(f64::NAN);
            halfway = Some(Halfway {
                truth_ohm: truth,
                unknown_share: share,
                delta_r_ohm: dr,
                wrong: seg.wrong,
            });
        } else {
            let end = steps.get(i + 2).map_or(duration, |s| s.at_s);
            transitions.push(Transition {
                class: step.class,
                previous: prev.class,
                at_s: step.at_s,
                isolated_s: isolation_delay(&log, step.at_s, end, step.class, &changes)?,
                wrong: seg.wrong,
            });
        }
    }
    let halfway = halfway.ok_or_else(|| anyhow::anyhow!("no halfway step"))?;
    Ok(TransitionsRun { seed, transitions, halfway, diagnoses: r.outcome.watch.diagnoses })
}

/// The fault-free run: `hours` of class 0 under the duty.
fn fault_free_run(
    b: &MotorBench,
    ctx: &MotorCtx,
    duty: &Scenario,
    instance: String,
) -> anyhow::Result<FaultFree> {
    let scenario = Scenario::constant(0, b.hours * 3600.0).with_duty(duty);
    let dir = ctx.dir.join("fault-free");
    let r = one_run(&dir, &scenario, &ctx.motor, 1, &ctx.profile_file, instance, true)?;
    let seen = &r.outcome.watch;
    let seg =
        seen.segments.first().ok_or_else(|| anyhow::anyhow!("{}: no diagnoses", dir.display()))?;
    let timeline = dir.join("timeline.csv");
    let (changing, unknown) = state_episodes(&timeline)?;
    std::fs::remove_file(&timeline)?;
    let changes = drive_changes(&scenario);
    Ok(FaultFree {
        hours: b.hours,
        diagnoses: seen.diagnoses,
        wrong: seg.wrong,
        false_alarms: seg.wrong_episodes,
        unknown_episodes: unknown.len(),
        unknown_s: unknown.iter().fold(0.0, |sum, (s, e)| sum + e - s),
        changing_episodes: changing.len(),
        long_changing: long_changing(&changing, &changes),
        longest_changing_s: changing.iter().map(|(s, e)| e - s).fold(0.0, f64::max),
        changes: seen.last_diagnosis.map_or(0, |d| d.changes),
    })
}

/// The `changing` and the `unknown` episodes of a `timeline.csv`.
fn state_episodes(file: &Path) -> anyhow::Result<(Vec<Span>, Vec<Span>)> {
    let mut r = csv::Reader::from_path(file)
        .map_err(|e| anyhow::anyhow!("{}: cannot read ({e})", file.display()))?;
    let h = r.headers()?.clone();
    let (time, state) = (column(&h, "motor_time_s", file)?, column(&h, "state", file)?);
    let (mut changing, mut unknown) = (Episodes::default(), Episodes::default());
    let mut row = csv::StringRecord::new();
    while r.read_record(&mut row)? {
        let t = row[time].parse::<f64>().unwrap_or(f64::NAN);
        changing.push(t, &row[state] == DiagnosisState::Changing.as_str());
        unknown.push(t, &row[state] == DiagnosisState::Unknown.as_str());
    }
    Ok((changing.finish(), unknown.finish()))
}

/// The drive's changes (at_s, ramp_s): every set-point and duty step
/// after the start.
fn drive_changes(s: &Scenario) -> Vec<(f64, f64)> {
    let speeds = s.setpoints.iter().map(|p| (p.at_s, p.ramp_s));
    let duties = s.duty_steps.iter().map(|d| (d.at_s, d.ramp_s));
    speeds.chain(duties).filter(|&(at, _)| at > 0.0).collect()
}

/// A motor being measured.
struct MotorCtx {
    motor: String,
    profile: Profile,
    dir: PathBuf,
    profile_file: PathBuf,
}

/// Measures one motor; a failed run is recorded, not returned.
fn bench_motor(
    b: &MotorBench,
    motor: &str,
    duty: &Scenario,
    next_instance: &mut impl FnMut() -> String,
    progress: &mut impl FnMut(&str),
) -> anyhow::Result<MotorResult> {
    let profile = Profile::load(motor)?;
    let arg = motor_arg(motor)?;
    let name = profile.name.clone();
    let dir = b.out.join(slug(&name));
    let mut result = MotorResult {
        motor: name.clone(),
        commission: Err(String::new()),
        transitions: Vec::new(),
        fault_free: None,
    };
    let profile_file = match commission_motor(&dir, &arg, &profile, next_instance()) {
        Ok((file, id)) => {
            progress(&format!(
                "{name}: commissioned, R20 {:+.2} %, K_E {:+.2} %, R_th {:+.1} %, τ {:+.1} %",
                id.r20_pct, id.ke_pct, id.rth_pct, id.tau_pct
            ));
            result.commission = Ok(id);
            file
        }
        Err(e) => {
            progress(&format!("{name}: commissioning failed: {e:#}"));
            result.commission = Err(format!("{e:#}"));
            return Ok(result);
        }
    };
    let ctx = MotorCtx { motor: arg, profile, dir, profile_file };
    for seed in (1..=b.seeds).filter(|_| b.transitions) {
        let t = transitions_run(b, &ctx, duty, seed, next_instance()).map_err(|e| format!("{e:#}"));
        progress(&match &t {
            Ok(t) => format!(
                "{name} transitions seed {seed}: {}",
                transitions_line(std::slice::from_ref(t))
            ),
            Err(e) => format!("{name} transitions seed {seed} failed: {e}"),
        });
        result.transitions.push(t);
    }
    if b.hours > 0.0 {
        let f = fault_free_run(b, &ctx, duty, next_instance()).map_err(|e| format!("{e:#}"));
        progress(&match &f {
            Ok(f) => format!(
                "{name} fault free {} h: {} false alarms, {} long changing of {}",
                f.hours, f.false_alarms, f.long_changing, f.changing_episodes
            ),
            Err(e) => format!("{name} fault free failed: {e}"),
        });
        result.fault_free = Some(f);
    }
    Ok(result)
}

/// Runs the benchmark on every motor; `progress` hears of each run as it
/// ends. A motor that cannot be loaded, or a duty, is an error; a run
/// that fails is a row.
pub fn run_motor_bench(
    b: &MotorBench,
    mut progress: impl FnMut(&str),
) -> anyhow::Result<Vec<MotorResult>> {
    anyhow::ensure!(!b.motors.is_empty(), "give at least one --motor");
    anyhow::ensure!(b.seeds >= 1, "--seeds must be at least 1");
    anyhow::ensure!(b.hours >= 0.0 && b.hours.is_finite(), "--hours must be ≥ 0");
    anyhow::ensure!(
        b.after_s > 0.0 && b.after_s.is_finite(),
        "--after must be a positive number of seconds"
    );
    let duty = Scenario::load(&b.duty)?;
    std::fs::create_dir_all(&b.out)?;
    let pid = std::process::id();
    let mut k = 0u32;
    let mut next_instance = || {
        k += 1;
        format!("bmot-{pid}-{k}")
    };
    let mut results = Vec::new();
    for motor in &b.motors {
        results.push(bench_motor(b, motor, &duty, &mut next_instance, &mut progress)?);
    }
    write_csv(&b.out.join("bench.csv"), &results)?;
    Ok(results)
}

/// Delays of the isolated transitions, how many were not isolated, and
/// the wrong diagnoses.
fn delays(runs: &[TransitionsRun]) -> (Vec<f64>, usize, usize) {
    let all = runs.iter().flat_map(|r| &r.transitions);
    let d: Vec<f64> = all.clone().filter_map(|t| t.isolated_s).collect();
    let never = all.clone().filter(|t| t.isolated_s.is_none()).count();
    (d, never, all.map(|t| t.wrong).sum())
}

fn transitions_line(runs: &[TransitionsRun]) -> String {
    let (mut d, never, wrong) = delays(runs);
    let max = d.iter().copied().fold(f64::NAN, f64::max);
    format!(
        "isolation median {} s, max {} s, not isolated {never}, wrong {wrong}",
        secs(median(&mut d)),
        secs(max)
    )
}

const CSV_HEADER: [&str; 27] = [
    "motor",
    "kind",
    "seed",
    "error",
    "r20_err_pct",
    "ke_err_pct",
    "rth_err_pct",
    "tau_err_pct",
    "transitions",
    "not_isolated",
    "median_delay_s",
    "max_delay_s",
    "wrong",
    "halfway_truth_ohm",
    "halfway_unknown_share",
    "halfway_wrong",
    "halfway_dr_ohm",
    "halfway_dr_err_pct",
    "hours",
    "diagnoses",
    "false_alarms",
    "unknown_episodes",
    "unknown_s",
    "changing_episodes",
    "long_changing",
    "longest_changing_s",
    "changes",
];

/// A row of [`CSV_HEADER`]: the named cells filled, the others empty.
fn row(cells: &[(&str, String)]) -> Vec<String> {
    let mut r = vec![String::new(); CSV_HEADER.len()];
    for (name, value) in cells {
        if let Some(i) = CSV_HEADER.iter().position(|h| h == name) {
            r[i] = value.clone();
        }
    }
    r
}

fn num(v: f64, digits: usize) -> String {
    if v.is_finite() { format!("{v:.digits$}") } else { String::new() }
}

fn transitions_row(motor: &str, t: &TransitionsRun) -> Vec<String> {
    let (mut d, never, wrong) = delays(std::slice::from_ref(t));
    let max = d.iter().copied().fold(f64::NAN, f64::max);
    let h = t.halfway;
    row(&[
        ("motor", motor.into()),
        ("kind", "transitions".into()),
        ("seed", t.seed.to_string()),
        ("transitions", t.transitions.len().to_string()),
        ("not_isolated", never.to_string()),
        ("median_delay_s", num(median(&mut d), 3)),
        ("max_delay_s", num(max, 3)),
        ("wrong", wrong.to_string()),
        ("halfway_truth_ohm", num(h.truth_ohm, 4)),
        ("halfway_unknown_share", num(h.unknown_share, 4)),
        ("halfway_wrong", h.wrong.to_string()),
        ("halfway_dr_ohm", num(h.delta_r_ohm, 4)),
        ("halfway_dr_err_pct", num(pct(h.delta_r_ohm, h.truth_ohm), 2)),
        ("diagnoses", t.diagnoses.to_string()),
    ])
}

fn fault_free_row(motor: &str, f: &FaultFree) -> Vec<String> {
    row(&[
        ("motor", motor.into()),
        ("kind", "fault-free".into()),
        ("seed", "1".into()),
        ("wrong", f.wrong.to_string()),
        ("hours", f.hours.to_string()),
        ("diagnoses", f.diagnoses.to_string()),
        ("false_alarms", f.false_alarms.to_string()),
        ("unknown_episodes", f.unknown_episodes.to_string()),
        ("unknown_s", num(f.unknown_s, 2)),
        ("changing_episodes", f.changing_episodes.to_string()),
        ("long_changing", f.long_changing.to_string()),
        ("longest_changing_s", num(f.longest_changing_s, 2)),
        ("changes", f.changes.to_string()),
    ])
}

fn write_csv(path: &Path, results: &[MotorResult]) -> anyhow::Result<()> {
    let mut w = csv::Writer::from_path(path)?;
    w.write_record(CSV_HEADER)?;
    for m in results {
        let motor = m.motor.as_str();
        w.write_record(match &m.commission {
            Ok(id) => row(&[
                ("motor", motor.into()),
                ("kind", "commission".into()),
                ("r20_err_pct", num(id.r20_pct, 3)),
                ("ke_err_pct", num(id.ke_pct, 3)),
                ("rth_err_pct", num(id.rth_pct, 2)),
                ("tau_err_pct", num(id.tau_pct, 2)),
            ]),
            Err(e) => {
                row(&[("motor", motor.into()), ("kind", "commission".into()), ("error", e.clone())])
            }
        })?;
        for (i, t) in m.transitions.iter().enumerate() {
            w.write_record(match t {
                Ok(t) => transitions_row(motor, t),
                Err(e) => row(&[
                    ("motor", motor.into()),
                    ("kind", "transitions".into()),
                    ("seed", (i + 1).to_string()),
                    ("error", e.clone()),
                ]),
            })?;
        }
        match &m.fault_free {
            Some(Ok(f)) => w.write_record(fault_free_row(motor, f))?,
            Some(Err(e)) => w.write_record(row(&[
                ("motor", motor.into()),
                ("kind", "fault-free".into()),
                ("seed", "1".into()),
                ("error", e.clone()),
            ]))?,
            None => {}
        }
    }
    w.flush()?;
    Ok(())
}

fn secs(v: f64) -> String {
    if v.is_finite() { format!("{v:.1}") } else { "-".into() }
}

fn signed(v: f64, digits: usize) -> String {
    if v.is_finite() { format!("{v:+.digits$}") } else { "-".into() }
}

/// The table row of one motor, and its runs' errors below it.
fn format_motor(s: &mut String, m: &MotorResult) {
    let id = m.commission.as_ref().ok();
    let idv = |f: fn(&Identification) -> f64, d: usize| id.map_or("-".into(), |i| signed(f(i), d));
    let runs: Vec<TransitionsRun> =
        m.transitions.iter().filter_map(|t| t.as_ref().ok()).cloned().collect();
    let (mut d, never, wrong) = delays(&runs);
    let half_wrong: usize = runs.iter().map(|r| r.halfway.wrong).sum();
    let max = d.iter().copied().fold(f64::NAN, f64::max);
    let n = |v: f64| v.is_finite().then_some(v);
    let share = n(runs.iter().map(|r| r.halfway.unknown_share).sum::<f64>() / runs.len() as f64);
    let dr_err =
        n(runs.iter().map(|r| pct(r.halfway.delta_r_ohm, r.halfway.truth_ohm)).sum::<f64>()
            / runs.len() as f64);
    let ff = m.fault_free.as_ref().and_then(|f| f.as_ref().ok());
    let _ = writeln!(
        s,
        "{:<13} {:>7} {:>7} {:>6} {:>6} | {:>5} {:>5} {:>5} {:>5} | {:>6} {:>6} {:>5} | {:>9} {:>6} {:>8}",
        m.motor,
        idv(|i| i.r20_pct, 2),
        idv(|i| i.ke_pct, 2),
        idv(|i| i.rth_pct, 1),
        idv(|i| i.tau_pct, 1),
        if runs.is_empty() { "-".into() } else { secs(median(&mut d)) },
        secs(max),
        if runs.is_empty() { "-".into() } else { never.to_string() },
        if runs.is_empty() { "-".into() } else { wrong.to_string() },
        share.map_or("-".into(), |v| format!("{:.1}", 100.0 * v)),
        dr_err.map_or("-".into(), |v| signed(v, 1)),
        if runs.is_empty() { "-".into() } else { half_wrong.to_string() },
        ff.map_or("-".into(), |f| format!("{:.2}", f.false_alarms as f64 * 24.0 / f.hours)),
        ff.map_or("-".into(), |f| f.unknown_episodes.to_string()),
        ff.map_or("-".into(), |f| format!("{}/{}", f.long_changing, f.changing_episodes)),
    );
    let errors = std::iter::once(m.commission.as_ref().err().map(|e| ("commissioning", e)))
        .chain(m.transitions.iter().map(|t| t.as_ref().err().map(|e| ("transitions", e))))
        .chain(std::iter::once(
            m.fault_free.as_ref().and_then(|f| f.as_ref().err()).map(|e| ("fault free", e)),
        ));
    for (what, e) in errors.flatten() {
        let _ = writeln!(s, "  {what} failed: {e}");
    }
}

/// The benchmark's table: one row per motor.
pub fn format(b: &MotorBench, results: &[MotorResult]) -> String {
    let mut s = String::new();
    let _ = writeln!(
        s,
        "Diagnosis benchmark across motors: each commissioned on commission-20min (fast, seed 1), then under duty {}: \
         classes 1–4 for {} s each and the halfway fault (ΔR between classes 1 and 2), seeds 1–{}; {} h fault free. \
         Times in motor time.",
        b.duty, b.after_s, b.seeds, b.hours
    );
    let _ = writeln!(
        s,
        "{:<13} {:^29} | {:^23} | {:^19} | {:^25}",
        "motor",
        "identification error",
        "isolation (onset+recovery)",
        "halfway fault",
        "fault free"
    );
    let _ = writeln!(
        s,
        "{:<13} {:>7} {:>7} {:>6} {:>6} | {:>5} {:>5} {:>5} {:>5} | {:>6} {:>6} {:>5} | {:>9} {:>6} {:>8}",
        "",
        "R20 %",
        "K_E %",
        "R_th %",
        "τ %",
        "med s",
        "max s",
        "never",
        "wrong",
        "unk %",
        "ΔR %",
        "wrong",
        "false/24h",
        "unk",
        "long/chg"
    );
    for m in results {
        format_motor(&mut s, m);
    }
    let _ = writeln!(
        s,
        "wrong: diagnoses naming neither the step's class nor the one before (halfway: other than 0 and 1); long/chg: changing episodes longer than \
         a set-point's transient (not within its ramp + {CHANGE_WINDOW_S} s after a change, or longer than its ramp + \
         {TRANSIENT_MARGIN_S} s) / all after start-up\nrows: {}",
        b.out.join("bench.csv").display()
    );
    s
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn scenario_text_reads_back_as_the_same_scenario() {
        let p = Profile::load("pump-48v").unwrap();
        let (steps, half, duration) = fault_steps(&p, 120.0);
        let faults = Scenario { faults: steps, ..Scenario::constant(0, duration) };
        let duty = Scenario::load("steps-5min").unwrap();
        let sut = faults.with_duty(&duty);
        let back = Scenario::parse(&scenario_text(&sut), &sut.name).unwrap();
        assert_eq!(back, sut);
        assert!(!back.setpoints.is_empty());
        let h = back.faults[half];
        assert_eq!(h.class, 1);
        assert!((h.added_r_ohm.unwrap() - 0.144).abs() < 1e-12);
    }

    #[test]
    fn fault_steps_alternate_with_healthy_and_avoid_the_duty_changes() {
        let p = Profile::load("pump-48v").unwrap();
        let (sut, half, duration) = fault_steps(&p, 120.0);
        let classes: Vec<u32> = sut.iter().map(|s| s.class).collect();
        assert_eq!(classes, [0, 1, 0, 2, 0, 3, 0, 4, 0, 1, 0]);
        assert_eq!(half, 9);
        assert!(sut.last().unwrap().at_s < duration);
        // no step within 10 s of a 5-minute set-point change
        assert!(sut[1..].iter().all(|s| (s.at_s % 300.0).min(300.0 - s.at_s % 300.0) >= 10.0));
    }

    #[test]
    fn given_toml_carries_supply_scaling_and_the_motors_classes() {
        let p = Profile::load("pump-48v").unwrap();
        let sut: toml::Table = toml::from_str(&given_toml(&p).unwrap()).unwrap();
        assert_eq!(sut["motor"]["v_supply"].as_float(), Some(48.0));
        assert_eq!(sut["motor"]["ambient_c"].as_float(), Some(20.0));
        assert_eq!(sut["scaling"]["rpm_per_count"].as_float(), Some(p.scaling.rpm_per_count));
        let faults = sut["classifier"]["fault"].as_array().unwrap();
        assert_eq!(faults.len(), 4);
        assert_eq!(faults[0]["delta_r_ohm"].as_float(), Some(0.096));
        assert!(faults[0].get("delta_i_a").is_none());
        let di = faults[3]["delta_i_a"].as_float().unwrap();
        assert!((di - 1.0).abs() < 1e-9, "{di}");
    }

    #[test]
    fn episodes_skip_the_start_up_and_close_at_the_end() {
        let rows = [
            (0.0, true),
            (1.0, true),
            (2.0, false),
            (3.0, true),
            (4.0, true),
            (5.0, false),
            (6.0, true),
        ];
        let mut sut = Episodes::default();
        for (t, inside) in rows {
            sut.push(t, inside);
        }
        assert_eq!(sut.finish(), [(3.0, 4.0), (6.0, 6.0)]);
    }

    #[test]
    fn a_changing_episode_is_long_unless_it_is_a_set_point_transient() {
        let changes = [(300.0, 0.0), (600.0, 20.0)];
        let sut = [
            (305.0, 320.0), // after the step, within 20 s: its transient
            (305.0, 330.0), // 25 s > 0 + 20: long
            (610.0, 645.0), // 35 s ≤ 20 + 20: the ramp's transient
            (640.0, 650.0), // 40 s after the change, within its ramp + 30 s: its transient
            (660.0, 665.0), // 60 s after the change, past its ramp + 30 s: long
            (100.0, 101.0), // no change before: long
        ];
        assert_eq!(long_changing(&sut, &changes), 3);
        assert_eq!(long_changing(&sut[..1], &changes), 0);
    }
}
