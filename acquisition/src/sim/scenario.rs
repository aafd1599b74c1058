//! Scenarios: at which motor time which fault class holds, and what the
//! link does (SPEC §5). A scenario is a TOML file or one of the paper's
//! three by name (`paper-1`, `paper-2`, `paper-3`).
//!
//! ```toml
//! duration_s = 900.0
//! [[fault]]            # class from at_s until the next entry
//! at_s = 0.0
//! class = 0
//! [[fault]]
//! at_s = 300.0
//! class = 1
//! # added_r_ohm = 0.08  # optional: this resistance (Ω) instead of the class's
//! # load_nm = 0.1       # optional: this load torque (N·m) instead of the class's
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

use std::path::Path;

use serde::Deserialize;

use super::profile::{FaultEffect, N_CLASSES};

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
    /// Fault classes over time; the first must start at 0.
    #[serde(default, rename = "fault")]
    pub faults: Vec<FaultStep>,
    /// Link faults.
    #[serde(default, rename = "link")]
    pub link: Vec<LinkFault>,
}

/// A scenario that cannot be run, with what to fix.
#[derive(Debug, thiserror::Error)]
pub enum ScenarioError {
    /// Neither a built-in name nor a readable file.
    #[error("scenario {0:?} is neither paper-1, paper-2, paper-3 nor a readable file ({1})")]
    NotFound(String, std::io::Error),
    /// Not valid TOML for a scenario.
    #[error("scenario file {0}: {1}")]
    Parse(String, String),
    /// Parsed but meaningless.
    #[error("scenario {0}: {1}")]
    Invalid(String, String),
}

impl Scenario {
    /// A built-in (`paper-1`, `paper-2`, `paper-3`) or a TOML file.
    pub fn load(name_or_path: &str) -> Result<Self, ScenarioError> {
        if let Some(s) = Self::builtin(name_or_path) {
            return Ok(s);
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
            faults: steps.iter().map(|&(at_s, class)| FaultStep::class(at_s, class)).collect(),
            link: Vec::new(),
        })
    }

    /// One class for `duration_s`.
    pub fn constant(class: u32, duration_s: f64) -> Self {
        Self {
            name: format!("class-{class}"),
            duration_s,
            faults: vec![FaultStep::class(0.0, class)],
            link: Vec::new(),
        }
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
}
