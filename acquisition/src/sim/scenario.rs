//! Scenarios: at which motor time which fault class holds, how the drive
//! runs the motor (its duty), and what the link does (SPEC §5). A scenario
//! is a TOML file or one of the paper's three by name (`paper-1`,
//! `paper-2`, `paper-3`) or of the shipped duties ([`DUTIES`]). A scenario
//! without faults is a *duty* (`duties/*.toml`); [`Scenario::with_duty`]
//! runs one under another's faults.
//!
//! ```toml
//! duration_s = 900.0
//! cold_start = true    # optional: the winding starts at ambient, not in its thermal steady state
//! [[fault]]            # class from at_s until the next entry
//! at_s = 0.0
//! class = 0
//! [[fault]]
//! at_s = 300.0
//! class = 1
//! # added_r_ohm = 0.08  # optional: this resistance (Ω) instead of the class's
//! # load_nm = 0.1       # optional: this load torque (N·m) instead of the class's
//! [[setpoint]]         # the drive's speed loop holds this set-point from at_s on
//! at_s = 120.0
//! rpm = 300.0          # or rpm_fraction = 0.8: a fraction of the motor's nominal speed
//! ramp_s = 20.0        # optional: reached by a linear ramp from the set-point before (0: a step)
//! [[duty]]             # open loop from at_s: the loop off, the PRBS around this duty
//! at_s = 500.0
//! duty = 0.4           # 0–1, exclusive
//! ramp_s = 5.0         # optional: a linear ramp from the duty before
//! [[link]]             # bit_errors | drop | insert | silence | disconnect | sum_keeping
//! kind = "bit_errors"
//! from_s = 100.0
//! to_s = 110.0
//! ber = 1e-3           # bit-error rate, bit_errors only
//! [[link]]
//! kind = "drop"        # drop / insert: `bytes` bytes at the frame at at_s
//! at_s = 120.0
//! bytes = 3
//! [[link]]
//! kind = "sum_keeping" # corruptions the checksum cannot see
//! from_s = 0.0
//! to_s = 600.0
//! rate = 1e-3          # probability per frame (0–1), sum_keeping only
//! ```
//!
//! Until the first `[[setpoint]]` or `[[duty]]`, the drive does what the
//! motor's profile says (its own set-point, or open loop at its base duty).
//! Each table's entries are in time order, at_s ≥ 0; a `[[setpoint]]` after
//! a `[[duty]]` turns the loop back on, its ramp starting from the speed
//! the motor then has. `rpm_fraction` is of [`Profile::nominal_rpm`], so
//! one duty suits motors of any speed.

use std::path::Path;

use serde::Deserialize;

use super::profile::{FaultEffect, N_CLASSES, Profile};

/// The shipped duties (`duties/*.toml` at the repository's root), by name.
pub const DUTIES: [(&str, &str); 3] = [
    ("steps-5min", include_str!("../../../duties/steps-5min.toml")),
    ("commission-20min", include_str!("../../../duties/commission-20min.toml")),
    ("open-loop-step", include_str!("../../../duties/open-loop-step.toml")),
];

/// A fault class taking effect at a motor time.
#[derive(Debug, Clone, Copy, PartialEq, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct FaultStep {
    /// Motor time it starts (s).
    pub at_s: f64,
    /// Class 0–4 (paper Table 2): the truth reported for it.
    pub class: u32,
    /// Resistance added in series (Ω) instead of the class's: a fault the
    /// classes do not know (between or beyond them).
    #[serde(default)]
    pub added_r_ohm: Option<f64>,
    /// Load torque (N·m) instead of the class's.
    #[serde(default)]
    pub load_nm: Option<f64>,
}

impl FaultStep {
    /// Class `class` from `at_s`, with the class's own effect.
    pub fn class(at_s: f64, class: u32) -> Self {
        Self { at_s, class, added_r_ohm: None, load_nm: None }
    }

    /// What it does to the motor, given the profile's class effects.
    pub fn effect(&self, faults: &[FaultEffect; N_CLASSES]) -> FaultEffect {
        let base = faults[(self.class as usize).min(N_CLASSES - 1)];
        FaultEffect {
            added_r_ohm: self.added_r_ohm.unwrap_or(base.added_r_ohm),
            load_nm: self.load_nm.unwrap_or(base.load_nm),
        }
    }
}

/// The drive's speed set-point from a motor time on (`[[setpoint]]`).
#[derive(Debug, Clone, Copy, PartialEq, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct SetpointStep {
    /// Motor time it starts (s).
    pub at_s: f64,
    /// Set-point (rpm); give this or `rpm_fraction`.
    #[serde(default)]
    pub rpm: Option<f64>,
    /// Set-point as a fraction of the motor's nominal speed.
    #[serde(default)]
    pub rpm_fraction: Option<f64>,
    /// Time of the linear ramp from the set-point before (s); 0: a step.
    #[serde(default)]
    pub ramp_s: f64,
}

impl SetpointStep {
    /// The set-point (rpm) on a motor whose nominal speed is `nominal_rpm`.
    pub fn rpm_on(&self, nominal_rpm: f64) -> f64 {
        match (self.rpm, self.rpm_fraction) {
            (Some(rpm), _) => rpm,
            (None, Some(f)) => f * nominal_rpm,
            (None, None) => nominal_rpm,
        }
    }
}

/// Open loop from a motor time on (`[[duty]]`): the speed loop off, the
/// PRBS switching around this duty.
#[derive(Debug, Clone, Copy, PartialEq, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct DutyStep {
    /// Motor time it starts (s).
    pub at_s: f64,
    /// Base duty, 0–1.
    pub duty: f64,
    /// Time of the linear ramp from the duty before (s); 0: a step.
    #[serde(default)]
    pub ramp_s: f64,
}

/// What the drive aims at.
#[derive(Debug, Clone, Copy, PartialEq)]
pub enum Target {
    /// A speed set-point (rpm) for the speed loop.
    Speed(f64),
    /// An open-loop base duty (0–1).
    Duty(f64),
}

/// One step of the drive's program: [`Target`] from `at_s`, reached over `ramp_s`.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct DriveStep {
    /// Motor time it starts (s).
    pub at_s: f64,
    /// What the drive aims at.
    pub target: Target,
    /// Ramp time (s); 0: a step.
    pub ramp_s: f64,
}

/// What the link does.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Deserialize)]
#[serde(rename_all = "snake_case")]
pub enum LinkFaultKind {
    /// Flip bits at a bit-error rate over an interval.
    BitErrors,
    /// Drop bytes from the frame at one instant.
    Drop,
    /// Insert random bytes into the frame at one instant.
    Insert,
    /// Send nothing over an interval (the board stays up).
    Silence,
    /// The line goes away over an interval: the pseudo-terminal is closed,
    /// and a new one is linked at the same path when it ends.
    Disconnect,
    /// Over an interval, corrupt a frame with probability `rate` so that it
    /// still passes every check of the protocol: two flips at one bit
    /// position that keep the 8-bit sum and every code ≤ 1023.
    SumKeeping,
}

/// One link fault.
#[derive(Debug, Clone, Copy, PartialEq, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct LinkFault {
    /// Kind.
    pub kind: LinkFaultKind,
    /// Interval start (s) (bit_errors, silence, disconnect).
    pub from_s: Option<f64>,
    /// Interval end (s).
    pub to_s: Option<f64>,
    /// Instant (s) (drop, insert).
    pub at_s: Option<f64>,
    /// Bit-error rate (bit_errors).
    pub ber: Option<f64>,
    /// Probability per frame of a corruption the checksum cannot see
    /// (sum_keeping).
    pub rate: Option<f64>,
    /// Bytes dropped or inserted (drop, insert). By default, 1.
    pub bytes: Option<u32>,
}

impl LinkFault {
    /// The interval [from, to) it covers; an instant covers one frame.
    pub fn span(&self, period_s: f64) -> (f64, f64) {
        match self.kind {
            LinkFaultKind::Drop | LinkFaultKind::Insert => {
                let at = self.at_s.unwrap_or(0.0);
                (at, at + period_s)
            }
            _ => (self.from_s.unwrap_or(0.0), self.to_s.unwrap_or(0.0)),
        }
    }
}

/// A whole scenario.
#[derive(Debug, Clone, PartialEq, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct Scenario {
    /// Name shown in logs (the file stem, or the built-in's name).
    #[serde(default)]
    pub name: String,
    /// Motor time at which the board stops sending (s).
    pub duration_s: f64,
    /// The winding starts at ambient temperature instead of in its thermal
    /// steady state (a commissioning run from cold).
    #[serde(default)]
    pub cold_start: bool,
    /// Fault classes over time; the first must start at 0.
    #[serde(default, rename = "fault")]
    pub faults: Vec<FaultStep>,
    /// Speed set-points over time.
    #[serde(default, rename = "setpoint")]
    pub setpoints: Vec<SetpointStep>,
    /// Open-loop duty steps over time.
    #[serde(default, rename = "duty")]
    pub duty_steps: Vec<DutyStep>,
    /// Link faults.
    #[serde(default, rename = "link")]
    pub link: Vec<LinkFault>,
}

/// A scenario that cannot be run, with what to fix.
#[derive(Debug, thiserror::Error)]
pub enum ScenarioError {
    /// Neither a built-in name nor a readable file.
    #[error(
        "scenario {0:?} is neither paper-1, paper-2, paper-3, a shipped duty (steps-5min, commission-20min, open-loop-step) nor a readable file ({1})"
    )]
    NotFound(String, std::io::Error),
    /// Not valid TOML for a scenario.
    #[error("scenario file {0}: {1}")]
    Parse(String, String),
    /// Parsed but meaningless.
    #[error("scenario {0}: {1}")]
    Invalid(String, String),
}

impl Scenario {
    /// A built-in (`paper-1`, `paper-2`, `paper-3`), a shipped duty by name
    /// ([`DUTIES`]) or a TOML file.
    pub fn load(name_or_path: &str) -> Result<Self, ScenarioError> {
        if let Some(s) = Self::builtin(name_or_path) {
            return Ok(s);
        }
        if let Some((name, text)) = DUTIES.iter().find(|(n, _)| *n == name_or_path) {
            return Self::parse(text, name);
        }
        let text = std::fs::read_to_string(name_or_path)
            .map_err(|e| ScenarioError::NotFound(name_or_path.to_owned(), e))?;
        let stem = Path::new(name_or_path)
            .file_stem()
            .map(|s| s.to_string_lossy().into_owned())
            .unwrap_or_default();
        Self::parse(&text, &stem)
    }

    /// Parses TOML text; `name` is used where the text names none.
    pub fn parse(text: &str, name: &str) -> Result<Self, ScenarioError> {
        let mut s: Self = toml::from_str(text).map_err(|e: toml::de::Error| {
            ScenarioError::Parse(name.to_owned(), e.message().replace('\n', " "))
        })?;
        if s.name.is_empty() {
            s.name = name.to_owned();
        }
        s.validate()?;
        Ok(s)
    }

    /// The paper's three scenarios (paper §5, SPEC §5), 900 s each.
    pub fn builtin(name: &str) -> Option<Self> {
        let steps: &[(f64, u32)] = match name {
            "paper-1" => &[(0.0, 0), (300.0, 1), (600.0, 2)],
            "paper-2" => &[(0.0, 3)],
            "paper-3" => &[(0.0, 4)],
            _ => return None,
        };
        Some(Self {
            name: name.to_owned(),
            duration_s: 900.0,
            cold_start: false,
            faults: steps.iter().map(|&(at_s, class)| FaultStep::class(at_s, class)).collect(),
            setpoints: Vec::new(),
            duty_steps: Vec::new(),
            link: Vec::new(),
        })
    }

    /// One class for `duration_s`.
    pub fn constant(class: u32, duration_s: f64) -> Self {
        Self {
            name: format!("class-{class}"),
            duration_s,
            cold_start: false,
            faults: vec![FaultStep::class(0.0, class)],
            setpoints: Vec::new(),
            duty_steps: Vec::new(),
            link: Vec::new(),
        }
    }

    /// This scenario's faults and link faults under `duty`'s set-points,
    /// duty steps and start (`cold_start`), over this scenario's duration:
    /// the duty repeats every `duty.duration_s` (its entries before that
    /// time), so a short duty cycle covers a long run. `duty`'s own faults
    /// and link faults are not taken.
    pub fn with_duty(&self, duty: &Scenario) -> Scenario {
        let mut out = self.clone();
        out.name = format!("{}+{}", self.name, duty.name);
        out.cold_start = duty.cold_start;
        out.setpoints.clear();
        out.duty_steps.clear();
        // A duty built without a duration runs once.
        let cycle = if duty.duration_s > 0.0 { duty.duration_s } else { f64::INFINITY };
        let mut start = 0.0;
        while start < self.duration_s {
            let within = |at_s: f64| at_s < cycle && start + at_s < self.duration_s;
            for s in duty.setpoints.iter().filter(|s| within(s.at_s)) {
                out.setpoints.push(SetpointStep { at_s: start + s.at_s, ..*s });
            }
            for d in duty.duty_steps.iter().filter(|d| within(d.at_s)) {
                out.duty_steps.push(DutyStep { at_s: start + d.at_s, ..*d });
            }
            start += cycle;
        }
        out
    }

    /// The drive's program on a motor whose nominal speed is
    /// `nominal_rpm`: the set-points and duty steps in time order.
    pub fn drive(&self, nominal_rpm: f64) -> Vec<DriveStep> {
        let speeds = self.setpoints.iter().map(|s| DriveStep {
            at_s: s.at_s,
            target: Target::Speed(s.rpm_on(nominal_rpm)),
            ramp_s: s.ramp_s,
        });
        let duties = self.duty_steps.iter().map(|d| DriveStep {
            at_s: d.at_s,
            target: Target::Duty(d.duty),
            ramp_s: d.ramp_s,
        });
        let mut steps: Vec<DriveStep> = speeds.chain(duties).collect();
        steps.sort_by(|a, b| a.at_s.total_cmp(&b.at_s));
        steps
    }

    /// Checks the set-points against `profile`'s motor: each must be a
    /// positive speed its board's speed byte can carry (255 counts).
    pub fn check_motor(&self, profile: &Profile) -> Result<(), ScenarioError> {
        let max = 255.0 * profile.scaling.rpm_per_count;
        for (i, s) in self.setpoints.iter().enumerate() {
            let rpm = s.rpm_on(profile.nominal_rpm());
            if !(rpm > 0.0 && rpm <= max) {
                return Err(self.invalid(format!(
                    "[[setpoint]] #{}: {rpm:.1} rpm is outside what motor {}'s speed byte \
                     carries (above 0, at most 255 × rpm_per_count = {max} rpm): give a speed in it",
                    i + 1,
                    profile.name
                )));
            }
        }
        Ok(())
    }

    fn invalid(&self, msg: String) -> ScenarioError {
        ScenarioError::Invalid(self.name.clone(), msg)
    }

    fn validate(&mut self) -> Result<(), ScenarioError> {
        if !(self.duration_s.is_finite() && self.duration_s > 0.0) {
            return Err(self.invalid(format!("duration_s = {} must be positive", self.duration_s)));
        }
        if self.faults.is_empty() {
            self.faults.push(FaultStep::class(0.0, 0));
        }
        self.faults.sort_by(|a, b| a.at_s.total_cmp(&b.at_s));
        if self.faults[0].at_s != 0.0 {
            return Err(self.invalid("the first [[fault]] must start at at_s = 0".into()));
        }
        for f in &self.faults {
            if f.class as usize >= N_CLASSES {
                return Err(self.invalid(format!("fault class {} is not one of 0–4", f.class)));
            }
            if f.added_r_ohm.is_some_and(|r| !(r.is_finite() && (0.0..=100.0).contains(&r))) {
                return Err(
                    self.invalid(format!("[[fault]] at {} s: added_r_ohm must be 0–100 Ω", f.at_s))
                );
            }
            if f.load_nm.is_some_and(|l| !(l.is_finite() && (0.0..=10.0).contains(&l))) {
                return Err(
                    self.invalid(format!("[[fault]] at {} s: load_nm must be 0–10 N·m", f.at_s))
                );
            }
        }
        self.validate_drive()?;
        for (i, l) in self.link.iter().enumerate() {
            let n = i + 1;
            match l.kind {
                LinkFaultKind::Drop | LinkFaultKind::Insert => {
                    if l.at_s.is_none() {
                        return Err(
                            self.invalid(format!("[[link]] #{n} ({:?}) needs at_s", l.kind))
                        );
                    }
                    if l.bytes.is_some_and(|b| b == 0 || b > 32) {
                        return Err(self.invalid(format!("[[link]] #{n}: bytes must be 1–32")));
                    }
                }
                _ => {
                    let (Some(a), Some(b)) = (l.from_s, l.to_s) else {
                        return Err(self.invalid(format!(
                            "[[link]] #{n} ({:?}) needs from_s and to_s",
                            l.kind
                        )));
                    };
                    if b <= a {
                        return Err(
                            self.invalid(format!("[[link]] #{n}: to_s must be after from_s"))
                        );
                    }
                }
            }
            if l.kind == LinkFaultKind::BitErrors
                && !l.ber.is_some_and(|r| (0.0..=0.5).contains(&r))
            {
                return Err(self.invalid(format!("[[link]] #{n}: bit_errors needs ber in 0–0.5")));
            }
            if l.kind == LinkFaultKind::SumKeeping
                && !l.rate.is_some_and(|r| (0.0..=1.0).contains(&r))
            {
                return Err(self.invalid(format!("[[link]] #{n}: sum_keeping needs rate in 0–1")));
            }
        }
        Ok(())
    }

    /// The `[[setpoint]]` and `[[duty]]` tables: times ≥ 0 and in order,
    /// one of rpm or rpm_fraction positive, duty in (0, 1), ramps ≥ 0.
    fn validate_drive(&self) -> Result<(), ScenarioError> {
        let time = |table: &str, n: usize, at_s: f64, before: Option<f64>, ramp_s: f64| {
            if !(at_s.is_finite() && at_s >= 0.0) {
                return Err(format!("[[{table}]] #{n}: at_s = {at_s}: give a motor time ≥ 0 (s)"));
            }
            if before.is_some_and(|b| at_s <= b) {
                return Err(format!(
                    "[[{table}]] #{n}: at_s = {at_s} is not after #{}'s: give the entries in time order",
                    n - 1
                ));
            }
            if !(ramp_s.is_finite() && ramp_s >= 0.0) {
                return Err(format!(
                    "[[{table}]] #{n}: ramp_s = {ramp_s}: give a ramp time ≥ 0 (s)"
                ));
            }
            Ok(())
        };
        let mut before = None;
        for (i, s) in self.setpoints.iter().enumerate() {
            let n = i + 1;
            time("setpoint", n, s.at_s, before, s.ramp_s).map_err(|m| self.invalid(m))?;
            before = Some(s.at_s);
            let (key, value) = match (s.rpm, s.rpm_fraction) {
                (Some(r), None) => ("rpm", r),
                (None, Some(f)) => ("rpm_fraction", f),
                _ => {
                    return Err(self.invalid(format!(
                        "[[setpoint]] #{n}: give one of rpm (rpm) or rpm_fraction (of the motor's nominal speed)"
                    )));
                }
            };
            if !(value.is_finite() && value > 0.0) {
                return Err(self.invalid(format!(
                    "[[setpoint]] #{n}: {key} = {value}: give a positive number"
                )));
            }
        }
        let mut before = None;
        for (i, d) in self.duty_steps.iter().enumerate() {
            let n = i + 1;
            time("duty", n, d.at_s, before, d.ramp_s).map_err(|m| self.invalid(m))?;
            before = Some(d.at_s);
            if !(d.duty > 0.0 && d.duty < 1.0) {
                return Err(self.invalid(format!(
                    "[[duty]] #{n}: duty = {}: give a duty between 0 and 1 (exclusive)",
                    d.duty
                )));
            }
            if let Some(j) = self.setpoints.iter().position(|s| s.at_s == d.at_s) {
                return Err(self.invalid(format!(
                    "[[duty]] #{n} and [[setpoint]] #{} both start at {} s: give one of them",
                    j + 1,
                    d.at_s
                )));
            }
        }
        Ok(())
    }

    /// The fault class at motor time `t`.
    pub fn class_at(&self, t: f64) -> u32 {
        self.step_at(t).map_or(0, |f| f.class)
    }

    /// The fault step in force at motor time `t`.
    pub fn step_at(&self, t: f64) -> Option<&FaultStep> {
        self.faults.iter().rev().find(|f| f.at_s <= t)
    }

    /// What the fault in force at `t` does, given the profile's class effects.
    pub fn effect_at(&self, t: f64, faults: &[FaultEffect; N_CLASSES]) -> FaultEffect {
        self.step_at(t).map_or(faults[0], |f| f.effect(faults))
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn paper_1_switches_class_at_300_and_600_s() {
        let sut = Scenario::builtin("paper-1").unwrap();
        assert_eq!(
            [0.0, 299.99, 300.0, 599.0, 600.0, 899.0].map(|t| sut.class_at(t)),
            [0, 0, 1, 1, 2, 2]
        );
    }

    #[test]
    fn parses_faults_and_link_faults() {
        let sut = Scenario::parse(
            "duration_s = 60\n[[fault]]\nat_s = 0\nclass = 3\n[[link]]\nkind = \"bit_errors\"\nfrom_s = 1\nto_s = 2\nber = 1e-3\n[[link]]\nkind = \"drop\"\nat_s = 5\nbytes = 2\n",
            "t",
        )
        .unwrap();
        assert_eq!(sut.class_at(30.0), 3);
        assert_eq!(sut.link.len(), 2);
        assert_eq!(sut.link[1].span(0.02), (5.0, 5.02));
    }

    #[test]
    fn parses_sum_keeping_with_its_rate_and_interval() {
        let sut = Scenario::parse(
            "duration_s = 900\n[[link]]\nkind = \"sum_keeping\"\nfrom_s = 0\nto_s = 600\nrate = 1e-3\n",
            "t",
        )
        .unwrap();
        assert_eq!(sut.link[0].kind, LinkFaultKind::SumKeeping);
        assert_eq!(sut.link[0].rate, Some(1e-3));
        assert_eq!(sut.link[0].span(0.02), (0.0, 600.0));
    }

    #[test]
    fn rejects_sum_keeping_without_an_interval_or_a_rate_in_0_to_1() {
        for (body, want) in [
            (
                "kind = \"sum_keeping\"\nrate = 0.1\n",
                "[[link]] #2 (SumKeeping) needs from_s and to_s",
            ),
            (
                "kind = \"sum_keeping\"\nfrom_s = 0\nto_s = 1\n",
                "[[link]] #2: sum_keeping needs rate",
            ),
            (
                "kind = \"sum_keeping\"\nfrom_s = 0\nto_s = 1\nrate = 1.5\n",
                "[[link]] #2: sum_keeping needs rate",
            ),
            (
                "kind = \"sum_keeping\"\nfrom_s = 0\nto_s = 1\nrate = -0.1\n",
                "[[link]] #2: sum_keeping needs rate",
            ),
            (
                "kind = \"sum_keeping\"\nfrom_s = 0\nto_s = 1\nrate = nan\n",
                "[[link]] #2: sum_keeping needs rate",
            ),
        ] {
            let text = format!(
                "duration_s = 60\n[[link]]\nkind = \"silence\"\nfrom_s = 1\nto_s = 2\n[[link]]\n{body}"
            );
            let e = Scenario::parse(&text, "t").unwrap_err();
            assert!(e.to_string().contains(want), "{body:?}: {e}");
        }
    }

    #[test]
    fn rejects_unknown_class_and_bad_intervals() {
        let e =
            Scenario::parse("duration_s = 60\n[[fault]]\nat_s = 0\nclass = 7\n", "t").unwrap_err();
        assert!(e.to_string().contains("class 7"), "{e}");
        let e = Scenario::parse(
            "duration_s = 60\n[[link]]\nkind = \"silence\"\nfrom_s = 5\nto_s = 1\n",
            "t",
        )
        .unwrap_err();
        assert!(e.to_string().contains("to_s"), "{e}");
        let e = Scenario::parse("duration_s = 60\nfoo = 1\n", "t").unwrap_err();
        assert!(e.to_string().contains("foo"), "{e}");
    }

    #[test]
    fn parses_set_points_duty_steps_and_a_cold_start() {
        let sut = Scenario::parse(
            "duration_s = 600\ncold_start = true\n[[setpoint]]\nat_s = 0\nrpm = 300\n[[setpoint]]\nat_s = 100\nrpm_fraction = 0.5\nramp_s = 20\n[[duty]]\nat_s = 50\nduty = 0.4\n",
            "t",
        )
        .unwrap();
        assert!(sut.cold_start);
        assert_eq!(sut.faults, [FaultStep::class(0.0, 0)]);
        let steps = sut.drive(400.0);
        let want = [
            DriveStep { at_s: 0.0, target: Target::Speed(300.0), ramp_s: 0.0 },
            DriveStep { at_s: 50.0, target: Target::Duty(0.4), ramp_s: 0.0 },
            DriveStep { at_s: 100.0, target: Target::Speed(200.0), ramp_s: 20.0 },
        ];
        assert_eq!(steps, want);
        assert!(!Scenario::builtin("paper-1").unwrap().cold_start);
    }

    #[test]
    fn a_bad_set_point_or_duty_is_one_line_naming_the_table_and_its_index() {
        for (body, want) in [
            (
                "[[setpoint]]\nat_s = -1\nrpm = 300\n",
                "[[setpoint]] #1: at_s = -1: give a motor time ≥ 0",
            ),
            (
                "[[setpoint]]\nat_s = 10\nrpm = 300\n[[setpoint]]\nat_s = 5\nrpm = 200\n",
                "[[setpoint]] #2: at_s = 5 is not after #1's",
            ),
            (
                "[[setpoint]]\nat_s = 0\nrpm = 0\n",
                "[[setpoint]] #1: rpm = 0: give a positive number",
            ),
            ("[[setpoint]]\nat_s = 0\n", "[[setpoint]] #1: give one of rpm"),
            (
                "[[setpoint]]\nat_s = 0\nrpm = 1\nrpm_fraction = 1\n",
                "[[setpoint]] #1: give one of rpm",
            ),
            ("[[setpoint]]\nat_s = 0\nrpm = 300\nramp_s = -2\n", "[[setpoint]] #1: ramp_s = -2"),
            (
                "[[duty]]\nat_s = 0\nduty = 1.0\n",
                "[[duty]] #1: duty = 1: give a duty between 0 and 1",
            ),
            ("[[duty]]\nat_s = 0\nduty = 0\n", "[[duty]] #1: duty = 0"),
            (
                "[[duty]]\nat_s = 0\nduty = 0.5\n[[duty]]\nat_s = 0\nduty = 0.4\n",
                "[[duty]] #2: at_s = 0 is not after #1's",
            ),
            (
                "[[setpoint]]\nat_s = 9\nrpm = 300\n[[duty]]\nat_s = 9\nduty = 0.4\n",
                "[[duty]] #1 and [[setpoint]] #1 both start at 9 s",
            ),
            ("[[setpoint]]\nat_s = 0\nspeed = 3\n", "speed"),
        ] {
            let e = Scenario::parse(&format!("duration_s = 60\n{body}"), "t").unwrap_err();
            let e = e.to_string();
            assert!(e.contains(want), "{body:?}: {e}");
            assert!(!e.contains('\n'), "{e}");
        }
    }

    #[test]
    fn a_set_point_beyond_the_speed_byte_is_refused_for_that_motor() {
        let sut =
            Scenario::parse("duration_s = 60\n[[setpoint]]\nat_s = 0\nrpm = 1500\n", "t").unwrap();
        let e = sut.check_motor(&Profile::paper()).unwrap_err().to_string();
        assert!(e.contains("[[setpoint]] #1: 1500.0 rpm is outside what motor paper's"), "{e}");
        assert!(e.contains("1020 rpm"), "{e}");
        sut.check_motor(&Profile::load("fan-12v").unwrap()).unwrap();
    }

    #[test]
    fn the_shipped_duties_load_by_name_and_suit_every_shipped_motor() {
        for (name, _) in DUTIES {
            let sut = Scenario::load(name).unwrap();
            assert_eq!(sut.name, name);
            assert_eq!(sut.faults, [FaultStep::class(0.0, 0)], "{name}: a duty has no faults");
            assert!(!sut.setpoints.is_empty(), "{name}");
            for (motor, _) in crate::sim::motor_file::SHIPPED {
                sut.check_motor(&Profile::load(motor).unwrap()).unwrap();
            }
        }
        let commission = Scenario::load("commission-20min").unwrap();
        assert!(commission.cold_start && commission.duration_s == 1200.0);
        let steps = Scenario::load("steps-5min").unwrap();
        assert!(steps.setpoints.windows(2).all(|w| w[1].at_s - w[0].at_s == 300.0));
        assert!(steps.setpoints.iter().any(|s| s.ramp_s > 0.0));
        assert!(!Scenario::load("open-loop-step").unwrap().duty_steps.is_empty());
    }

    #[test]
    fn with_duty_runs_the_duty_repeated_under_the_scenarios_faults() {
        let duty = Scenario::parse(
            "duration_s = 100\ncold_start = true\n[[setpoint]]\nat_s = 0\nrpm = 300\n[[duty]]\nat_s = 60\nduty = 0.4\nramp_s = 5\n[[fault]]\nat_s = 0\nclass = 4\n",
            "d",
        )
        .unwrap();
        let faults = Scenario::builtin("paper-1").unwrap();
        let sut = faults.with_duty(&duty);
        assert_eq!(sut.name, "paper-1+d");
        assert_eq!((sut.duration_s, &sut.faults, &sut.link), (900.0, &faults.faults, &faults.link));
        assert!(sut.cold_start);
        let at: Vec<f64> = sut.setpoints.iter().map(|s| s.at_s).collect();
        assert_eq!(at, (0..9).map(|k| 100.0 * f64::from(k)).collect::<Vec<_>>());
        let at: Vec<f64> = sut.duty_steps.iter().map(|d| d.at_s).collect();
        assert_eq!(at, (0..9).map(|k| 100.0 * f64::from(k) + 60.0).collect::<Vec<_>>());
        assert!(sut.duty_steps.iter().all(|d| d.duty == 0.4 && d.ramp_s == 5.0));
        // A duty without set-points leaves the motor's own.
        let plain = faults.with_duty(&Scenario::constant(0, 50.0));
        assert!(plain.setpoints.is_empty() && plain.duty_steps.is_empty() && !plain.cold_start);
    }
}
