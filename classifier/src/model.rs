//! The classifier's model: which features, and per class a mean, a
//! covariance and a prior; read from a TOML file or built in (the paper's
//! Table 4, SPEC §4).
//!
//! # Model file
//!
//! ```toml
//! # optional; the default is ["r_ohm"], or ["r_ohm", "ke_v_per_rpm"] for
//! # 2-element means. Feature names: r_ohm (or r), ke_v_per_rpm (or ke),
//! # r_norm_ohm, r20_ohm, r20_norm_ohm, i_mean_a, delta_r_ohm, delta_i_a.
//! features = ["r_ohm", "ke_v_per_rpm"]
//! description = "trained on bench run 7"   # optional
//!
//! # one [[class]] per class, numbered 0, 1, … in file order (at most 8)
//! [[class]]
//! name = "fault free"          # optional, for the screen
//! prior = 0.5                  # optional, for all classes or none (equal priors)
//! mean = [2.1819, 0.0295]      # d values
//! covariance = [[8.6493e-4, 0.0], [0.0, 7.6052e-9]]   # d × d, symmetric positive definite
//! samples = 20000              # optional, informational (written by `train`)
//!
//! [[class]]
//! prior = 0.5
//! mean = [2.3264, 0.0297]
//! covariance = [[6.4188e-4, 0.0], [0.0, 5.8079e-9]]
//! ```
//!
//! # Commissioned model file
//!
//! What `fdi commission` writes from a healthy run ([`HealthyModel`]):
//! instead of `[[class]]` entries, the healthy motor's distribution of the
//! features and the references its fault classes are scaled by.
//!
//! ```toml
//! # optional; the default is ["delta_r_ohm", "delta_i_a"] (["delta_r_ohm"]
//! # for a 1-element mean)
//! features = ["delta_r_ohm", "delta_i_a"]
//! description = "commissioned on motor0"   # optional
//!
//! [healthy]
//! mean = [0.0004, -0.0021]                        # d values
//! covariance = [[4.0e-5, 0.0], [0.0, 9.0e-5]]     # d × d, symmetric positive definite
//! samples = 60000                                 # estimates behind the numbers
//! coil_r20_ohm = 2.0793    # Ω, the healthy coil's R₂₀ ([motor] coil_r20_ohm when commissioned)
//! i_healthy_a = 0.6192     # A, the healthy mean current during commissioning
//! rpm_min = 300.0          # rpm, the operating range seen
//! rpm_max = 420.0
//! ```
//!
//! Its classes ([`Model::commissioned`]): class 0 is the healthy motor,
//! `fault free`, with that mean and covariance; then one class per fault
//! signature (`[[classifier.fault]]`, [`FaultSignature`]) in the order
//! given, each with the healthy covariance and mean = healthy mean + the
//! signature: `delta_r_ohm` moves the resistance features (`r_ohm`,
//! `r_norm_ohm`, `r20_ohm`, `r20_norm_ohm`, `delta_r_ohm`), `delta_i_a` the
//! current features (`i_mean_a`, `delta_i_a`); a component the model has no
//! feature for is ignored, a missing one is 0. Without a fault list the
//! classes are the paper's four scaled to this motor
//! ([`shared::paper::RELATIVE_SIGNATURES`] × (`coil_r20_ohm`,
//! `i_healthy_a`)), those that move none of the model's features left out.
//! Priors are equal. An estimate whose mean speed is outside
//! [`rpm_min`, `rpm_max`] widened by [`HealthyModel::speed_range`]'s margin
//! is `unknown`: the model has not seen the motor there.

use std::path::Path;

use serde::{Deserialize, Serialize};
use shared::MAX_CLASSES;

use crate::bayes::{ClassSpec, Classification, GaussianBayes};
use crate::error::{ClassDefect, ModelError};

/// A feature the estimator provides (a field of [`shared::Estimate`], and
/// a column of estimate CSV files and of the diagnosis log).
#[derive(Debug, Clone, Copy, PartialEq, Eq, Hash)]
pub enum Feature {
    /// R̂ at the winding's temperature \[Ω\], column `r_ohm` (the paper's).
    R,
    /// K̂_E (V/rpm), column `ke_v_per_rpm`.
    Ke,
    /// R̂ with the supply's error taken out \[Ω\], column `r_norm_ohm`.
    RNorm,
    /// R̂ referred to 20 °C \[Ω\], column `r20_ohm`.
    R20,
    /// R̂₂₀ with the supply's error taken out \[Ω\], column `r20_norm_ohm`.
    R20Norm,
    /// Mean motor current Ī (A), column `i_mean_a`: the load.
    IMean,
    /// ΔR̂, the resistance beyond the healthy coil's \[Ω\], column
    /// `delta_r_ohm` (the thermal model's).
    DeltaR,
    /// Δī, the mean current beyond the healthy motor's at this speed and
    /// acceleration (A), column `delta_i_a`.
    DeltaI,
}

impl Feature {
    /// Every feature.
    pub const ALL: [Self; 8] = [
        Self::R,
        Self::Ke,
        Self::RNorm,
        Self::R20,
        Self::R20Norm,
        Self::IMean,
        Self::DeltaR,
        Self::DeltaI,
    ];

    /// Its column name in estimate CSV files and the model file.
    pub const fn column(self) -> &'static str {
        match self {
            Self::R => "r_ohm",
            Self::Ke => "ke_v_per_rpm",
            Self::RNorm => "r_norm_ohm",
            Self::R20 => "r20_ohm",
            Self::R20Norm => "r20_norm_ohm",
            Self::IMean => "i_mean_a",
            Self::DeltaR => "delta_r_ohm",
            Self::DeltaI => "delta_i_a",
        }
    }

    /// Its column or short name (`r`, `ke`, `r20`, `r20n`, `i`, `dr`, `di`).
    pub fn parse(s: &str) -> Option<Self> {
        match s.trim() {
            "r_ohm" | "r" | "R" => Some(Self::R),
            "ke_v_per_rpm" | "ke" | "KE" | "K_E" => Some(Self::Ke),
            "r_norm_ohm" | "rn" => Some(Self::RNorm),
            "r20_ohm" | "r20" => Some(Self::R20),
            "r20_norm_ohm" | "r20n" => Some(Self::R20Norm),
            "i_mean_a" | "i" | "i_mean" => Some(Self::IMean),
            "delta_r_ohm" | "dr" => Some(Self::DeltaR),
            "delta_i_a" | "di" => Some(Self::DeltaI),
            _ => None,
        }
    }

    /// Parses a comma-separated list such as `r,ke`: one or two distinct features.
    pub fn parse_list(s: &str) -> Option<Vec<Self>> {
        let list: Option<Vec<Self>> = s.split(',').map(Self::parse).collect();
        let list = list?;
        let distinct = list.len() < 2 || list[0] != list[1];
        (!list.is_empty() && list.len() <= 2 && distinct).then_some(list)
    }

    /// The column read in its place from a CSV file that lacks this one
    /// (written before it existed): `r_ohm` for `r_norm_ohm`, `r20_ohm` for
    /// `r20_norm_ohm`.
    pub const fn fallback(self) -> Option<Self> {
        match self {
            Self::RNorm => Some(Self::R),
            Self::R20Norm => Some(Self::R20),
            _ => None,
        }
    }

    /// Its value and the estimate's variance of it in `e`.
    pub fn of(self, e: &shared::Estimate) -> (f64, f64) {
        match self {
            Self::R => (e.motor.r_ohm, e.r_var),
            Self::Ke => (e.motor.ke_v_per_rpm, e.ke_var),
            Self::RNorm => (e.r_norm_ohm, e.r_norm_var),
            Self::R20 => (e.r20_ohm, e.r20_var),
            Self::R20Norm => (e.motor.r20_norm_ohm, e.r20_norm_var),
            Self::IMean => (e.motor.i_mean_a, e.i_mean_var),
            Self::DeltaR => (e.motor.delta_r_ohm, e.motor.delta_r_sd * e.motor.delta_r_sd),
            Self::DeltaI => (e.motor.delta_i_a, e.motor.delta_i_sd * e.motor.delta_i_sd),
        }
    }

    /// Whether the estimator produces it only with `[motor] thermal_model
    /// = true` (R̂ referred to 20 °C needs the winding's temperature).
    pub const fn needs_thermal_model(self) -> bool {
        matches!(self, Self::R20 | Self::R20Norm | Self::DeltaR)
    }

    /// How far a fault of signature (`delta_r_ohm`, `delta_i_a`) moves this
    /// feature's mean: a resistance feature by ΔR (a resistance in series
    /// adds to R̂ at any temperature), a current feature by Δī, K̂_E not.
    const fn shift(self, delta_r_ohm: f64, delta_i_a: f64) -> f64 {
        match self {
            Self::Ke => 0.0,
            Self::IMean | Self::DeltaI => delta_i_a,
            Self::R | Self::RNorm | Self::R20 | Self::R20Norm | Self::DeltaR => delta_r_ohm,
        }
    }
}

/// The numbers of the paper's Table 4 on R (SPEC §4): mean \[Ω\], σ² \[Ω²\].
pub use shared::paper::TABLE4_R as PAPER_TABLE4_R;

/// The shipped default model file (see [`Model::default_trained`]).
pub const DEFAULT_MODEL: &str = include_str!("../models/default.toml");

/// The paper's class names (SPEC §4).
pub use shared::paper::CLASS_NAMES as PAPER_CLASS_NAMES;

// Built once per process and never moved on the hot path: no point boxing.
#[allow(clippy::large_enum_variant)]
#[derive(Debug, Clone, PartialEq)]
enum Inner {
    D1(GaussianBayes<1>),
    D2(GaussianBayes<2>),
}

/// One class of a model, as numbers (entries past [`Model::dim`] are 0).
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct ClassView {
    /// μ.
    pub mean: [f64; 2],
    /// Σ.
    pub covariance: [[f64; 2]; 2],
    /// P(ω).
    pub prior: f64,
}

/// A checked model of 1 or 2 features and 1 to [`MAX_CLASSES`] classes.
#[derive(Debug, Clone, PartialEq)]
pub struct Model {
    name: String,
    description: Option<String>,
    features: Vec<Feature>,
    class_names: Vec<String>,
    samples: Vec<Option<u64>>,
    healthy: Option<HealthyModel>,
    /// A commissioned model's points halfway between two of its classes
    /// ([`Model::between_points`]); empty for any other model.
    between: Vec<[f64; 2]>,
    inner: Inner,
}

/// The prior of a point halfway between two classes of a commissioned
/// model, relative to a class's ([`Model::credibility`]): a fault of a size
/// between two signatures is taken to be a hundred times less likely than
/// one of the signatures. Small enough that an estimate within its class's
/// spread is not taken for one halfway (a healthy motor at a speed its
/// commissioning did not visit reads up to ~3 σ from its mean), large
/// enough that one nearer to halfway than to a class is not named.
const BETWEEN_PRIOR_RATIO: f64 = 0.1;

/// One `[[class]]` of a model file.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct ClassEntry {
    /// Name, for the screen.
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub name: Option<String>,
    /// P(ω); all classes or none (then equal priors).
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub prior: Option<f64>,
    /// μ, one value per feature.
    pub mean: Vec<f64>,
    /// Σ, d rows of d values.
    pub covariance: Vec<Vec<f64>>,
    /// Training samples behind the numbers (informational).
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub samples: Option<u64>,
}

#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
struct ModelFile {
    #[serde(default, skip_serializing_if = "Option::is_none")]
    description: Option<String>,
    #[serde(default, skip_serializing_if = "Option::is_none")]
    features: Option<Vec<String>>,
    #[serde(rename = "class", default, skip_serializing_if = "Vec::is_empty")]
    classes: Vec<ClassEntry>,
    #[serde(default, skip_serializing_if = "Option::is_none")]
    healthy: Option<HealthyEntry>,
}

/// The `[healthy]` table of a commissioned model file.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
struct HealthyEntry {
    mean: Vec<f64>,
    covariance: Vec<Vec<f64>>,
    samples: u64,
    coil_r20_ohm: f64,
    i_healthy_a: f64,
    rpm_min: f64,
    rpm_max: f64,
}

/// One fault class as a departure from the healthy motor, in physical
/// units: a `[[classifier.fault]]` table. A commissioned model
/// ([`Model::commissioned`]) makes it a class with mean = healthy mean +
/// this signature; at least one of the two departures is given.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize, schemars::JsonSchema)]
#[serde(deny_unknown_fields)]
pub struct FaultSignature {
    /// The class's name, for the screen and the plant.
    pub name: String,
    /// Ω, resistance added in series with the winding (it does not heat
    /// with it): a bad joint, a cable.
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub delta_r_ohm: Option<f64>,
    /// A, extra mean motor current the fault draws at the same speed and
    /// acceleration: a load torque ΔT gives ΔT / K_T.
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub delta_i_a: Option<f64>,
}

impl FaultSignature {
    /// Why this signature cannot make a class, naming the key.
    pub fn check(&self) -> Result<(), String> {
        let name = &self.name;
        if name.trim().is_empty() {
            return Err("fault: name is empty; give each [[classifier.fault]] a name".to_owned());
        }
        if self.delta_r_ohm.is_none() && self.delta_i_a.is_none() {
            return Err(format!(
                "fault \"{name}\": give delta_r_ohm (Ω in series) or delta_i_a (A of extra mean current), or both"
            ));
        }
        for (key, v) in [("delta_r_ohm", self.delta_r_ohm), ("delta_i_a", self.delta_i_a)] {
            if let Some(v) = v
                && !v.is_finite()
            {
                return Err(format!("fault \"{name}\": {key} = {v}: give a finite number"));
            }
        }
        Ok(())
    }

    /// (ΔR, Δī), a missing departure 0.
    fn departures(&self) -> (f64, f64) {
        (self.delta_r_ohm.unwrap_or(0.0), self.delta_i_a.unwrap_or(0.0))
    }
}

/// Margin of the commissioned speed range, as a fraction of its span …
pub const SPEED_MARGIN_FRACTION: f64 = 0.05;
/// … and at least this (rpm): a range of a single speed still takes the
/// speed's wander at a set-point.
pub const SPEED_MARGIN_MIN_RPM: f64 = 20.0;

/// A healthy motor as commissioned: the distribution of the model's
/// features over a healthy run, and the references that scale relative
/// signatures. What `fdi commission` writes ([`HealthyModel::to_toml`]) and
/// a commissioned model file reads back ([`Model::commissioned`] makes its
/// classes).
#[derive(Debug, Clone, PartialEq)]
pub struct HealthyModel {
    /// The features (1 or 2), normally `[DeltaR, DeltaI]`.
    pub features: Vec<Feature>,
    /// μ of the healthy motor, one value per feature.
    pub mean: Vec<f64>,
    /// Σ of the healthy motor, d rows of d values.
    pub covariance: Vec<Vec<f64>>,
    /// Estimates behind the numbers.
    pub samples: u64,
    /// Ω, the healthy coil's R₂₀ (`[motor] coil_r20_ohm`): scales the
    /// paper's relative resistance changes.
    pub coil_r20_ohm: f64,
    /// A, the healthy mean current during commissioning: scales the
    /// paper's relative current changes.
    pub i_healthy_a: f64,
    /// rpm, the lowest mean speed seen while commissioning.
    pub rpm_min: f64,
    /// rpm, the highest.
    pub rpm_max: f64,
    /// The file's `description`.
    pub description: Option<String>,
}

impl HealthyModel {
    /// The commissioned model file (module docs).
    pub fn to_toml(&self) -> String {
        let file = ModelFile {
            description: self.description.clone(),
            features: Some(self.features.iter().map(|f| f.column().to_owned()).collect()),
            classes: Vec::new(),
            healthy: Some(HealthyEntry {
                mean: self.mean.clone(),
                covariance: self.covariance.clone(),
                samples: self.samples,
                coil_r20_ohm: self.coil_r20_ohm,
                i_healthy_a: self.i_healthy_a,
                rpm_min: self.rpm_min,
                rpm_max: self.rpm_max,
            }),
        };
        let body = toml::to_string(&file).expect("a healthy model serialises");
        format!(
            "# FDI classifier model, commissioned: the healthy motor; its fault classes are [[classifier.fault]] (or the paper's, scaled) added to it.\n{body}"
        )
    }

    /// The mean speeds (rpm) a diagnosis may name a class at:
    /// [`HealthyModel::rpm_min`, `rpm_max`] widened on each side by
    /// [`SPEED_MARGIN_FRACTION`] of its span, at least
    /// [`SPEED_MARGIN_MIN_RPM`].
    pub fn speed_range(&self) -> (f64, f64) {
        let margin =
            (SPEED_MARGIN_FRACTION * (self.rpm_max - self.rpm_min)).max(SPEED_MARGIN_MIN_RPM);
        (self.rpm_min - margin, self.rpm_max + margin)
    }

    fn check(&self) -> Result<(), String> {
        for (key, v) in [("coil_r20_ohm", self.coil_r20_ohm), ("i_healthy_a", self.i_healthy_a)] {
            if !(v > 0.0 && v.is_finite()) {
                return Err(format!("[healthy] {key} = {v}: must be a positive number"));
            }
        }
        let (lo, hi) = (self.rpm_min, self.rpm_max);
        if !(lo.is_finite() && hi.is_finite() && lo <= hi) {
            return Err(format!(
                "[healthy] rpm_min = {lo}, rpm_max = {hi}: give the speed range seen, rpm_min ≤ rpm_max"
            ));
        }
        Ok(())
    }

    /// The classes: the healthy one, then one per signature (module docs).
    fn entries(&self, faults: &[FaultSignature]) -> Result<Vec<ClassEntry>, String> {
        let class = |name: &str, (dr, di): (f64, f64)| ClassEntry {
            name: Some(name.to_owned()),
            prior: None,
            mean: self.mean.iter().zip(&self.features).map(|(m, f)| m + f.shift(dr, di)).collect(),
            covariance: self.covariance.clone(),
            samples: None,
        };
        let moves = |(dr, di): (f64, f64)| self.features.iter().any(|f| f.shift(dr, di) != 0.0);
        let mut entries = vec![ClassEntry {
            samples: Some(self.samples),
            ..class(PAPER_CLASS_NAMES[0], (0.0, 0.0))
        }];
        if faults.is_empty() {
            let scaled = shared::paper::RELATIVE_SIGNATURES[1..]
                .iter()
                .map(|&(r, i)| (r * self.coil_r20_ohm, i * self.i_healthy_a));
            for (name, sig) in PAPER_CLASS_NAMES[1..].iter().zip(scaled) {
                if moves(sig) {
                    entries.push(class(name, sig));
                }
            }
            return Ok(entries);
        }
        if faults.len() + 1 > MAX_CLASSES {
            return Err(format!(
                "{} [[classifier.fault]] signatures and the healthy class make {} classes, more than the {MAX_CLASSES} a model may have; give at most {}",
                faults.len(),
                faults.len() + 1,
                MAX_CLASSES - 1
            ));
        }
        for f in faults {
            f.check()?;
            if !moves(f.departures()) {
                return Err(format!(
                    "[[classifier.fault]] \"{}\" moves none of the model's features {:?}, so it cannot be told from fault free; give it a departure on one of them",
                    f.name,
                    self.features.iter().map(|f| f.column()).collect::<Vec<_>>()
                ));
            }
            entries.push(class(&f.name, f.departures()));
        }
        Ok(entries)
    }
}

impl Model {
    /// The paper's Table 4 on R alone, equal priors 0.2 (SPEC §4). The
    /// feature is R̂ at the winding's temperature with the supply's error
    /// taken out (`r_norm_ohm`): a fresh estimate after a change sees the
    /// supply as it is now, where the paper's 200 s memory averaged its
    /// wander (which is in Table 4's variances). A model file with
    /// `features = ["r_ohm"]` and these numbers is the paper's exactly.
    pub fn paper() -> Self {
        let entries: Vec<ClassEntry> = PAPER_TABLE4_R
            .iter()
            .zip(PAPER_CLASS_NAMES)
            .map(|(&(mean, var), name)| ClassEntry {
                name: Some(name.to_owned()),
                prior: Some(0.2),
                mean: vec![mean],
                covariance: vec![vec![var]],
                samples: None,
            })
            .collect();
        Self::from_entries("paper", &[Feature::RNorm], &entries)
            .expect("the paper's Table 4 is a valid model")
            .with_description(
                "paper Table 4 on R̂ (SPEC §4), R̂ normalised by K̂_E against the supply's error",
            )
    }

    /// The model trained with `classifier train` on board-sim's paper
    /// motor (`tools/train-model.sh` regenerates `classifier/models/default.toml`):
    /// R̂₂₀ normalised by K̂_E, and the mean current Ī.
    pub fn default_trained() -> Self {
        Self::from_toml(DEFAULT_MODEL, "default").expect("the shipped default model is valid")
    }

    /// Whether `source` names a built-in model (`default`, `paper`).
    pub fn is_builtin(source: &str) -> bool {
        matches!(source, "default" | "paper")
    }

    /// `paper` for [`Model::paper`], `default` for
    /// [`Model::default_trained`], else a model file ([`Model::load`]). (A
    /// file actually named `paper` is given as `./paper`.)
    pub fn open(source: &str) -> Result<Self, ModelError> {
        Self::open_with(source, &[])
    }

    /// As [`Model::open`], a commissioned file's classes made with `faults`
    /// (see [`Model::from_toml_with`]).
    pub fn open_with(source: &str, faults: &[FaultSignature]) -> Result<Self, ModelError> {
        match source {
            "paper" => Ok(Self::paper()),
            "default" => Ok(Self::default_trained()),
            _ => Self::load_with(Path::new(source), faults),
        }
    }

    /// Reads and checks a model file.
    pub fn load(path: &Path) -> Result<Self, ModelError> {
        Self::load_with(path, &[])
    }

    /// As [`Model::load`], a commissioned file's classes made with `faults`.
    pub fn load_with(path: &Path, faults: &[FaultSignature]) -> Result<Self, ModelError> {
        let text = std::fs::read_to_string(path)
            .map_err(|source| ModelError::Read { path: path.to_owned(), source })?;
        Self::from_toml_with(&text, &path.display().to_string(), faults)
    }

    /// Parses and checks a model file's text; `name` names it in errors.
    pub fn from_toml(text: &str, name: &str) -> Result<Self, ModelError> {
        Self::from_toml_with(text, name, &[])
    }

    /// As [`Model::from_toml`]; a commissioned file (`[healthy]`) gets the
    /// classes of [`Model::commissioned`] with `faults`, which a file of
    /// `[[class]]` entries ignores.
    pub fn from_toml_with(
        text: &str,
        name: &str,
        faults: &[FaultSignature],
    ) -> Result<Self, ModelError> {
        let invalid = |message: String| ModelError::Invalid { model: name.to_owned(), message };
        let file: ModelFile = toml::from_str(text).map_err(|e: toml::de::Error| {
            invalid(format!(
                "{}; see the model file format in the classifier docs",
                e.to_string().split_whitespace().collect::<Vec<_>>().join(" ")
            ))
        })?;
        let first_len = match (&file.healthy, file.classes.first()) {
            (Some(_), Some(_)) => {
                return Err(invalid(
                    "it has both [healthy] and [[class]] entries; a model is either commissioned ([healthy]) or a list of classes".to_owned(),
                ));
            }
            (Some(h), None) => Some(h.mean.len()),
            (None, c) => c.map(|c| c.mean.len()),
        };
        let features = match &file.features {
            Some(list) => {
                let parsed: Option<Vec<Feature>> = list.iter().map(|s| Feature::parse(s)).collect();
                match parsed {
                    Some(f) if !f.is_empty() && f.len() <= 2 && (f.len() < 2 || f[0] != f[1]) => f,
                    _ => {
                        let names: Vec<&str> = Feature::ALL.iter().map(|f| f.column()).collect();
                        return Err(invalid(format!(
                            "features = {list:?} is not one or two distinct of {names:?}"
                        )));
                    }
                }
            }
            None => match (file.healthy.is_some(), first_len) {
                (true, Some(1)) => vec![Feature::DeltaR],
                (true, _) => vec![Feature::DeltaR, Feature::DeltaI],
                (false, Some(2)) => vec![Feature::R, Feature::Ke],
                (false, _) => vec![Feature::R],
            },
        };
        let model = match file.healthy {
            Some(h) => {
                let healthy = HealthyModel {
                    features,
                    mean: h.mean,
                    covariance: h.covariance,
                    samples: h.samples,
                    coil_r20_ohm: h.coil_r20_ohm,
                    i_healthy_a: h.i_healthy_a,
                    rpm_min: h.rpm_min,
                    rpm_max: h.rpm_max,
                    description: file.description,
                };
                return Self::commissioned_as(name, &healthy, faults);
            }
            None => Self::from_entries(name, &features, &file.classes)?,
        };
        Ok(match file.description {
            Some(d) => model.with_description(&d),
            None => model,
        })
    }

    /// The model of a commissioned healthy motor: class 0 `fault free`
    /// (`healthy`'s mean and covariance), then one class per signature of
    /// `faults` in order, or without any the paper's four scaled to this
    /// motor (module docs); equal priors. Named `commissioned` in errors.
    pub fn commissioned(
        healthy: &HealthyModel,
        faults: &[FaultSignature],
    ) -> Result<Self, ModelError> {
        Self::commissioned_as("commissioned", healthy, faults)
    }

    fn commissioned_as(
        name: &str,
        healthy: &HealthyModel,
        faults: &[FaultSignature],
    ) -> Result<Self, ModelError> {
        let invalid = |message: String| ModelError::Invalid { model: name.to_owned(), message };
        healthy.check().map_err(invalid)?;
        if healthy.mean.len() != healthy.features.len() {
            return Err(invalid(format!(
                "[healthy] mean has {} values for {} feature(s)",
                healthy.mean.len(),
                healthy.features.len()
            )));
        }
        let entries = healthy.entries(faults).map_err(invalid)?;
        let mut model = Self::from_entries(name, &healthy.features, &entries)?;
        model.description = healthy.description.clone();
        model.healthy = Some(healthy.clone());
        model.between = model.halfway_points();
        Ok(model)
    }

    /// Builds and checks a model from classes; `name` names it in errors.
    pub fn from_entries(
        name: &str,
        features: &[Feature],
        entries: &[ClassEntry],
    ) -> Result<Self, ModelError> {
        let d = features.len();
        let invalid = |message: String| ModelError::Invalid { model: name.to_owned(), message };
        let set_err = |defect| ModelError::Classes { model: name.to_owned(), defect };
        if !(1..=2).contains(&d) {
            return Err(invalid(format!("{d} features; a model has 1 or 2")));
        }
        if entries.is_empty() {
            return Err(set_err(ClassDefect::NoClasses));
        }
        if entries.len() > MAX_CLASSES {
            return Err(set_err(ClassDefect::TooManyClasses(entries.len())));
        }
        let with_prior = entries.iter().filter(|c| c.prior.is_some()).count();
        if with_prior != 0 && with_prior != entries.len() {
            return Err(invalid(format!(
                "{with_prior} of {} classes have a prior; give every class a prior, or none for equal priors",
                entries.len()
            )));
        }
        let label = |i: usize| match &entries[i].name {
            Some(n) => format!(" (\"{n}\")"),
            None => String::new(),
        };
        for (i, c) in entries.iter().enumerate() {
            let rows_ok = c.covariance.len() == d && c.covariance.iter().all(|r| r.len() == d);
            if c.mean.len() != d || !rows_ok {
                return Err(invalid(format!(
                    "class {i}{}: mean has {} values and covariance is {}; with {d} feature(s) give {d} mean value(s) and a {d}×{d} covariance",
                    label(i),
                    c.mean.len(),
                    shape(&c.covariance),
                )));
            }
        }
        let equal = 1.0 / entries.len() as f64;
        let class_err = |(class, defect): (Option<usize>, ClassDefect)| match class {
            Some(i) => {
                ModelError::Class { model: name.to_owned(), class: i, name: label(i), defect }
            }
            None => ModelError::Classes { model: name.to_owned(), defect },
        };
        let inner = if d == 1 {
            let specs: Vec<ClassSpec<1>> = entries
                .iter()
                .map(|c| ClassSpec {
                    mean: [c.mean[0]],
                    covariance: [[c.covariance[0][0]]],
                    prior: c.prior.unwrap_or(equal),
                })
                .collect();
            Inner::D1(GaussianBayes::new(&specs).map_err(class_err)?)
        } else {
            let specs: Vec<ClassSpec<2>> = entries
                .iter()
                .map(|c| ClassSpec {
                    mean: [c.mean[0], c.mean[1]],
                    covariance: [
                        [c.covariance[0][0], c.covariance[0][1]],
                        [c.covariance[1][0], c.covariance[1][1]],
                    ],
                    prior: c.prior.unwrap_or(equal),
                })
                .collect();
            Inner::D2(GaussianBayes::new(&specs).map_err(class_err)?)
        };
        Ok(Self {
            name: name.to_owned(),
            description: None,
            features: features.to_vec(),
            class_names: (0..entries.len())
                .map(|i| entries[i].name.clone().unwrap_or_else(|| format!("class {i}")))
                .collect(),
            samples: entries.iter().map(|c| c.samples).collect(),
            healthy: None,
            between: Vec::new(),
            inner,
        })
    }

    fn with_description(mut self, d: &str) -> Self {
        self.description = Some(d.to_owned());
        self
    }

    /// The model file as given, or `paper`.
    pub fn name(&self) -> &str {
        &self.name
    }

    /// The file's `description`, if any.
    pub fn description(&self) -> Option<&str> {
        self.description.as_deref()
    }

    /// The healthy motor a commissioned model was made from; `None` for a
    /// model of `[[class]]` entries (`paper`, `default`, a trained file).
    pub fn healthy(&self) -> Option<&HealthyModel> {
        self.healthy.as_ref()
    }

    /// The mean speeds (rpm) at which a class may be named
    /// ([`HealthyModel::speed_range`]); `None`: any speed.
    pub fn speed_range(&self) -> Option<(f64, f64)> {
        self.healthy.as_ref().map(HealthyModel::speed_range)
    }

    /// Number of features d (1 or 2).
    pub fn dim(&self) -> usize {
        self.features.len()
    }

    /// The features, in the order of the means.
    pub fn features(&self) -> &[Feature] {
        &self.features
    }

    /// Number of classes.
    pub fn n_classes(&self) -> usize {
        self.class_names.len()
    }

    /// Class `i`'s name (`class i` if the file gives none).
    pub fn class_name(&self, i: usize) -> &str {
        &self.class_names[i]
    }

    /// Class `i`'s numbers.
    pub fn class(&self, i: usize) -> ClassView {
        match &self.inner {
            Inner::D1(b) => {
                let c = b.class(i);
                ClassView {
                    mean: [c.mean[0], 0.0],
                    covariance: [[c.covariance[0][0], 0.0], [0.0, 0.0]],
                    prior: c.prior,
                }
            }
            Inner::D2(b) => {
                let c = b.class(i);
                ClassView { mean: c.mean, covariance: c.covariance, prior: c.prior }
            }
        }
    }

    /// Classifies feature values `x` (in the model's feature order; entries
    /// past [`Model::dim`] ignored) with their variances `x_var` (0: exact;
    /// see [`GaussianBayes::classify_with`]).
    pub fn classify_values(&self, x: &[f64; 2], x_var: &[f64; 2]) -> Classification {
        match &self.inner {
            Inner::D1(b) => b.classify_with(&[x[0]], &[x_var[0]]),
            Inner::D2(b) => b.classify_with(x, x_var),
        }
    }

    /// The points halfway between two classes that no third class is
    /// nearer to than those two (in the healthy spread's metric, which every
    /// class of a commissioned model shares): halfway between fault free
    /// and each first signature, between the two resistances, between the
    /// two loads, and between a resistance and a load. Not halfway between
    /// fault free and the larger resistance: the smaller one is there.
    fn halfway_points(&self) -> Vec<[f64; 2]> {
        let n = self.n_classes();
        let d = self.dim();
        let r2 = |a: &[f64; 2], b: &[f64; 2]| {
            let mut delta = [0.0; 2];
            for k in 0..d {
                delta[k] = a[k] - b[k];
            }
            self.metric2(&delta)
        };
        let mut out = Vec::new();
        for j in 0..n {
            for k in j + 1..n {
                let (mj, mk) = (self.class(j).mean, self.class(k).mean);
                let m = [0.5 * (mj[0] + mk[0]), 0.5 * (mj[1] + mk[1])];
                let own = r2(&m, &mj);
                let nearer = (0..n)
                    .filter(|&l| l != j && l != k)
                    .any(|l| r2(&m, &self.class(l).mean) < 0.99 * own);
                if !nearer {
                    out.push(m);
                }
            }
        }
        out
    }

    /// (Δx)ᵀ Σ₀⁻¹ Δx in class 0's covariance (the first `dim` entries).
    fn metric2(&self, dx: &[f64; 2]) -> f64 {
        let c = self.class(0).covariance;
        if self.dim() == 1 {
            return dx[0] * dx[0] / c[0][0];
        }
        let det = c[0][0] * c[1][1] - c[0][1] * c[1][0];
        (c[1][1] * dx[0] * dx[0] - 2.0 * c[0][1] * dx[0] * dx[1] + c[0][0] * dx[1] * dx[1]) / det
    }

    /// The points halfway between classes that a commissioned model weighs
    /// as hypotheses of their own (see [`Model::credibility`]); empty for a
    /// trained or the paper's model.
    pub fn between_points(&self) -> &[[f64; 2]] {
        &self.between
    }

    /// The posterior of `c`'s MAP class when the points halfway between
    /// classes ([`Model::between_points`]) are hypotheses too, each with
    /// [`BETWEEN_PRIOR_RATIO`] of a class's prior and class 0's spread: the predictive density
    /// N(x; m, Σ₀ + diag(x_var)) as for a class (eq. 22). A fault between
    /// two signatures (one the model does not know) then does not take the
    /// nearer class's name, however uncertain the estimate, and a real
    /// class needs the estimate to be nearer to it than to its halfway
    /// points. Without halfway points, `c`'s own posterior. On the stack.
    pub fn credibility(&self, c: &Classification, x: &[f64; 2], x_var: &[f64; 2]) -> f64 {
        let map = c.map_class;
        let own = c.posteriors[map];
        if self.between.is_empty() || !c.log_evidence.is_finite() {
            return own;
        }
        let d = self.dim();
        let s = self.class(0).covariance;
        let prior = self.class(0).prior;
        // Σ₀ + diag(x_var), its determinant and the quadratic form
        let (a, b, dd) = (s[0][0] + x_var[0].max(0.0), s[0][1], s[1][1] + x_var[1].max(0.0));
        let det = if d == 1 { a } else { a * dd - b * b };
        if !(det > 0.0 && det.is_finite()) {
            return own;
        }
        let q = |m: &[f64; 2]| -> f64 {
            let (u, v) = (x[0] - m[0], x[1] - m[1]);
            if d == 1 { u * u / a } else { (dd * u * u - 2.0 * b * u * v + a * v * v) / det }
        };
        let log_norm = -(d as f64) / 2.0 * (2.0 * std::f64::consts::PI).ln() - 0.5 * det.ln()
            + (prior * BETWEEN_PRIOR_RATIO).ln();
        // ln Σ over classes and halfway points of p(x|·)P(·), by log-sum-exp
        // from the classes' own evidence
        let g_map = c.discriminants[map];
        let mut g_max = c.log_evidence.max(g_map);
        for m in &self.between {
            g_max = g_max.max(-0.5 * q(m) + log_norm);
        }
        let mut sum = (c.log_evidence - g_max).exp();
        for m in &self.between {
            sum += (-0.5 * q(m) + log_norm - g_max).exp();
        }
        (g_map - (g_max + sum.ln())).exp()
    }

    /// The model's features of `e` and their variances.
    pub fn features_of(&self, e: &shared::Estimate) -> ([f64; 2], [f64; 2]) {
        let (mut x, mut v) = ([0.0; 2], [0.0; 2]);
        for (k, f) in self.features.iter().enumerate() {
            (x[k], v[k]) = f.of(e);
        }
        (x, v)
    }

    /// Classifies an estimate as it is: the predictive density with the
    /// estimate's own variance added (see [`GaussianBayes::classify_with`]).
    pub fn classify_estimate(&self, e: &shared::Estimate) -> Classification {
        let (x, v) = self.features_of(e);
        self.classify_values(&x, &v)
    }

    /// Classifies R̂ and K̂_E taken as exact (for 1 or 2 of those
    /// features; R̂ stands for `r_norm_ohm` too).
    pub fn classify(&self, r_ohm: f64, ke_v_per_rpm: f64) -> Classification {
        let e = shared::Estimate {
            motor: shared::MotorState { r_ohm, ke_v_per_rpm, ..shared::MotorState::default() },
            r_norm_ohm: r_ohm,
            ..shared::Estimate::default()
        };
        let (x, _) = self.features_of(&e);
        self.classify_values(&x, &[0.0; 2])
    }

    /// The χ² bound on r² for `p`, with d degrees of freedom.
    pub fn chi2_bound(&self, p: f64) -> f64 {
        crate::chi2::chi2_quantile(p, self.dim() as u32)
    }

    /// The model as a model file.
    pub fn to_toml(&self) -> String {
        let d = self.dim();
        let classes = (0..self.n_classes())
            .map(|i| {
                let c = self.class(i);
                ClassEntry {
                    name: Some(self.class_names[i].clone()),
                    prior: Some(c.prior),
                    mean: c.mean[..d].to_vec(),
                    covariance: c.covariance[..d].iter().map(|r| r[..d].to_vec()).collect(),
                    samples: self.samples[i],
                }
            })
            .collect();
        let file = ModelFile {
            description: self.description.clone(),
            features: Some(self.features.iter().map(|f| f.column().to_owned()).collect()),
            classes,
            healthy: None,
        };
        let body = toml::to_string(&file).expect("a model serialises");
        format!(
            "# FDI classifier model: Gaussian class densities (paper eq. 22); classes numbered from 0 in file order.\n{body}"
        )
    }
}

fn shape(m: &[Vec<f64>]) -> String {
    let cols: Vec<String> = m.iter().map(|r| r.len().to_string()).collect();
    format!("{} row(s) of [{}] value(s)", m.len(), cols.join(", "))
}

#[cfg(test)]
mod tests {
    use super::*;
    use shared::CLASS_UNKNOWN;

    #[test]
    fn documented_example_parses() {
        let doc: String = include_str!("model.rs")
            .lines()
            .skip_while(|l| !l.starts_with("//! ```toml"))
            .skip(1)
            .take_while(|l| !l.starts_with("//! ```"))
            .map(|l| format!("{}\n", l.trim_start_matches("//!").trim_start()))
            .collect();
        let sut = Model::from_toml(&doc, "doc").unwrap();
        assert_eq!((sut.dim(), sut.n_classes()), (2, 2));
        assert_eq!(sut.class_name(0), "fault free");
        assert_eq!(sut.class_name(1), "class 1");
        assert_eq!(sut.description(), Some("trained on bench run 7"));
    }

    fn doc_block(n: usize) -> String {
        let lines: Vec<&str> = include_str!("model.rs").lines().collect();
        let start = lines.iter().enumerate().filter(|(_, l)| l.starts_with("//! ```toml")).nth(n);
        lines[start.unwrap().0 + 1..]
            .iter()
            .take_while(|l| !l.starts_with("//! ```"))
            .map(|l| format!("{}\n", l.trim_start_matches("//!").trim_start()))
            .collect()
    }

    fn healthy() -> HealthyModel {
        HealthyModel {
            features: vec![Feature::DeltaR, Feature::DeltaI],
            mean: vec![0.001, -0.002],
            covariance: vec![vec![4e-5, 1e-6], vec![1e-6, 9e-5]],
            samples: 60_000,
            coil_r20_ohm: 1.2,
            i_healthy_a: 2.0,
            rpm_min: 900.0,
            rpm_max: 1500.0,
            description: Some("commissioned on m1".to_owned()),
        }
    }

    fn fault(name: &str, dr: Option<f64>, di: Option<f64>) -> FaultSignature {
        FaultSignature { name: name.to_owned(), delta_r_ohm: dr, delta_i_a: di }
    }

    #[test]
    fn the_documented_commissioned_example_parses() {
        let sut = Model::from_toml(&doc_block(1), "doc").unwrap();
        assert_eq!(sut.features(), [Feature::DeltaR, Feature::DeltaI]);
        assert_eq!(sut.n_classes(), 5);
        assert_eq!(sut.description(), Some("commissioned on motor0"));
        let h = sut.healthy().unwrap();
        assert_eq!((h.samples, h.rpm_min, h.rpm_max), (60_000, 300.0, 420.0));
    }

    #[test]
    fn without_a_fault_list_the_classes_are_the_papers_scaled_to_the_motor() {
        let h = healthy();
        let sut = Model::commissioned(&h, &[]).unwrap();
        assert_eq!(sut.n_classes(), 5);
        let paper = PAPER_CLASS_NAMES.iter().zip(shared::paper::RELATIVE_SIGNATURES);
        for (i, (name, (r, di))) in paper.enumerate() {
            assert_eq!(sut.class_name(i), *name);
            let c = sut.class(i);
            assert!((c.mean[0] - (0.001 + r * 1.2)).abs() < 1e-12, "class {i}: {:?}", c.mean);
            assert!((c.mean[1] - (-0.002 + di * 2.0)).abs() < 1e-12, "class {i}: {:?}", c.mean);
            assert_eq!(c.covariance, [[4e-5, 1e-6], [1e-6, 9e-5]], "the healthy spread");
            assert!((c.prior - 0.2).abs() < 1e-15);
        }
        // +2 Ω on the paper's 2.0793 Ω motor is 0.165 Ω in series: 7.9 % of R₂₀
        assert!((sut.class(1).mean[0] - 0.001 - 0.165 / 2.0793 * 1.2).abs() < 1e-12);
        assert_eq!(sut.name(), "commissioned");
        assert_eq!(sut.description(), Some("commissioned on m1"));
        // on ΔR alone the load classes move nothing and are left out
        let r_only = HealthyModel {
            features: vec![Feature::DeltaR],
            mean: vec![0.0],
            covariance: vec![vec![4e-5]],
            ..healthy()
        };
        let sut = Model::commissioned(&r_only, &[]).unwrap();
        assert_eq!(sut.n_classes(), 3);
        assert_eq!(sut.class_name(2), "+4 Ω on a phase");
    }

    #[test]
    fn a_fault_list_makes_the_classes_in_its_order() {
        let faults = [
            fault("jammed bearing", None, Some(0.5)),
            fault("bad joint", Some(0.3), None),
            fault("both", Some(0.1), Some(0.2)),
        ];
        let sut = Model::commissioned(&healthy(), &faults).unwrap();
        assert_eq!(sut.n_classes(), 4);
        let names: Vec<&str> = (0..4).map(|i| sut.class_name(i)).collect();
        assert_eq!(names, ["fault free", "jammed bearing", "bad joint", "both"]);
        let means: Vec<[f64; 2]> = (0..4).map(|i| sut.class(i).mean).collect();
        let want = [[0.001, -0.002], [0.001, 0.498], [0.301, -0.002], [0.101, 0.198]];
        for (m, w) in means.iter().zip(want) {
            assert!((m[0] - w[0]).abs() < 1e-12 && (m[1] - w[1]).abs() < 1e-12, "{means:?}");
        }
        // a healthy estimate is class 0, one 0.3 Ω up class 2
        assert_eq!(sut.classify_values(&[0.0, 0.0], &[0.0; 2]).map_class, 0);
        assert_eq!(sut.classify_values(&[0.3, 0.0], &[0.0; 2]).map_class, 2);
        // on R̂₂₀ and Ī the same signatures move those features alike
        let other = HealthyModel {
            features: vec![Feature::R20Norm, Feature::IMean],
            mean: vec![1.2, 2.0],
            ..healthy()
        };
        let sut = Model::commissioned(&other, &faults).unwrap();
        assert_eq!(sut.class(3).mean, [1.3, 2.2]);
    }

    #[test]
    fn a_commissioned_file_round_trips_and_takes_the_fault_list() {
        let h = healthy();
        let text = h.to_toml();
        assert!(text.contains("[healthy]") && !text.contains("[[class]]"), "{text}");
        let sut = Model::from_toml(&text, "m.toml").unwrap();
        assert_eq!(sut.healthy(), Some(&h));
        assert_eq!(
            sut,
            Model { name: "m.toml".to_owned(), ..Model::commissioned(&h, &[]).unwrap() }
        );
        let faults = [fault("bad joint", Some(0.3), None)];
        let sut = Model::from_toml_with(&text, "m.toml", &faults).unwrap();
        assert_eq!((sut.n_classes(), sut.class_name(1)), (2, "bad joint"));
        // margin: 5 % of the 600 rpm span; a single speed still gets 20 rpm
        assert_eq!(sut.speed_range(), Some((870.0, 1530.0)));
        let one = HealthyModel { rpm_min: 360.0, rpm_max: 360.0, ..h };
        assert_eq!(one.speed_range(), (340.0, 380.0));
        assert_eq!(Model::paper().speed_range(), None);
    }

    #[test]
    fn unusable_commissioned_models_are_one_line_naming_the_key() {
        let err = |h: &HealthyModel, faults: &[FaultSignature]| {
            Model::commissioned(h, faults).unwrap_err().to_string()
        };
        let many: Vec<FaultSignature> = (0..MAX_CLASSES)
            .map(|i| fault(&format!("f{i}"), Some(0.1 * i as f64 + 0.1), None))
            .collect();
        let both = format!(
            "{}\n[[class]]\nmean = [0.0, 0.0]\ncovariance = [[1.0, 0.0], [0.0, 1.0]]\n",
            healthy().to_toml()
        );
        let cases = [
            (
                err(&healthy(), &many),
                "8 [[classifier.fault]] signatures and the healthy class make 9 classes",
            ),
            (
                err(&healthy(), &[fault("k", Some(0.0), None)]),
                "\"k\" moves none of the model's features",
            ),
            (err(&healthy(), &[fault("x", None, None)]), "fault \"x\": give delta_r_ohm"),
            (
                err(&HealthyModel { coil_r20_ohm: 0.0, ..healthy() }, &[]),
                "[healthy] coil_r20_ohm = 0",
            ),
            (err(&HealthyModel { rpm_min: 2000.0, ..healthy() }, &[]), "rpm_min ≤ rpm_max"),
            (Model::from_toml(&both, "m").unwrap_err().to_string(), "both [healthy] and [[class]]"),
        ];
        for (e, want) in cases {
            assert!(e.contains(want) && !e.contains('\n'), "{e}");
        }
    }

    #[test]
    fn departure_features_read_the_estimates_size() {
        let e = shared::Estimate {
            motor: shared::MotorState {
                delta_r_ohm: 0.61,
                delta_r_sd: 0.02,
                delta_i_a: f64::NAN,
                delta_i_sd: f64::NAN,
                ..shared::MotorState::default()
            },
            ..shared::Estimate::default()
        };
        assert_eq!(Feature::DeltaR.of(&e), (0.61, 0.02 * 0.02));
        assert!(Feature::DeltaI.of(&e).0.is_nan(), "not yet");
        assert_eq!(Feature::parse("delta_i_a"), Some(Feature::DeltaI));
        assert_eq!(Feature::parse("dr"), Some(Feature::DeltaR));
        assert_eq!(Feature::DeltaR.column(), "delta_r_ohm");
        assert!(Feature::DeltaR.needs_thermal_model() && !Feature::DeltaI.needs_thermal_model());
    }

    #[test]
    fn table4_means_get_their_own_classes() {
        let sut = Model::paper();
        let bound = sut.chi2_bound(0.999);
        for (i, &(mean, _)) in PAPER_TABLE4_R.iter().enumerate() {
            let c = sut.classify(mean, 0.03);
            assert_eq!(c.map_class, i);
            assert_eq!(c.instant_class(bound), i as i32);
            assert!(c.posteriors[i] > 0.9, "class {i}: {:?}", c.posteriors());
        }
    }

    #[test]
    fn far_off_estimate_is_unknown() {
        let sut = Model::paper();
        let bound = sut.chi2_bound(0.999);
        assert!((bound - 10.828).abs() < 1e-3);
        for r in [1.5, 2.8, 4.0] {
            assert_eq!(sut.classify(r, 0.0).instant_class(bound), CLASS_UNKNOWN, "R = {r}");
        }
    }

    #[test]
    fn round_trips_through_toml() {
        let sut = Model::paper();
        let back = Model::from_toml(&sut.to_toml(), "paper").unwrap();
        assert_eq!(back, sut);
    }

    #[test]
    fn singular_covariance_names_the_class() {
        let text = r#"
features = ["r_ohm", "ke_v_per_rpm"]
[[class]]
mean = [2.0, 0.03]
covariance = [[1e-3, 0.0], [0.0, 1e-8]]
[[class]]
name = "broken"
mean = [2.5, 0.03]
covariance = [[1e-3, 1e-6], [1e-6, 1e-9]]
"#;
        let e = Model::from_toml(text, "m.toml").unwrap_err().to_string();
        assert!(e.starts_with("model m.toml: class 1 (\"broken\"): "), "{e}");
        assert!(e.contains("not positive definite"), "{e}");
        assert!(!e.contains('\n'));
    }

    #[test]
    fn wrong_dimensions_and_partial_priors_are_errors() {
        let e = Model::from_toml("[[class]]\nmean = [1.0]\ncovariance = [[1.0, 0.0]]\n", "m")
            .unwrap_err()
            .to_string();
        assert!(e.contains("class 0"), "{e}");
        let e = Model::from_toml(
            "[[class]]\nprior = 0.5\nmean = [1.0]\ncovariance = [[1.0]]\n[[class]]\nmean = [2.0]\ncovariance = [[1.0]]\n",
            "m",
        )
        .unwrap_err()
        .to_string();
        assert!(e.contains("have a prior"), "{e}");
        let e = Model::from_toml("[[class]]\nmean = [1.0]\ncovariance = [[1.0]]\nsigma = 2\n", "m")
            .unwrap_err()
            .to_string();
        assert!(e.contains("sigma") && !e.contains('\n'), "{e}");
    }

    #[test]
    fn two_feature_model_uses_ke() {
        let text = "features = [\"r\", \"ke\"]\n[[class]]\nmean = [2.0, 0.03]\ncovariance = [[1e-3, 0.0], [0.0, 1e-8]]\n[[class]]\nmean = [2.0, 0.04]\ncovariance = [[1e-3, 0.0], [0.0, 1e-8]]\n";
        let sut = Model::from_toml(text, "m").unwrap();
        assert_eq!(sut.dim(), 2);
        assert_eq!(sut.classify(2.0, 0.0399).map_class, 1);
        assert_eq!(sut.classify(2.0, 0.0301).map_class, 0);
        assert!((sut.class(1).prior - 0.5).abs() < 1e-15);
    }

    #[test]
    fn a_commissioned_model_weighs_the_points_halfway_between_its_classes() {
        let faults = [("r1", 0.096, 0.0), ("r2", 0.192, 0.0), ("l1", 0.0, 0.5), ("l2", 0.0, 1.0)]
            .map(|(name, r, i)| FaultSignature {
                name: name.to_owned(),
                delta_r_ohm: (r != 0.0).then_some(r),
                delta_i_a: (i != 0.0).then_some(i),
            });
        let h = healthy();
        let sut = Model::commissioned(&h, &faults).unwrap();
        let (r0, i0) = (h.mean[0], h.mean[1]);
        let has = |r: f64, i: f64| {
            sut.between_points()
                .iter()
                .any(|m| (m[0] - r).abs() < 1e-12 && (m[1] - i).abs() < 1e-12)
        };
        // between neighbours along a signature, and between a resistance
        // and a load; not across a class (0 and r2 have r1 between them)
        assert!(has(r0 + 0.048, i0) && has(r0 + 0.144, i0), "{:?}", sut.between_points());
        assert!(has(r0, i0 + 0.25) && has(r0, i0 + 0.75), "{:?}", sut.between_points());
        assert!(!has(r0 + 0.096, i0) && !has(r0, i0 + 0.5), "{:?}", sut.between_points());
        let credibility = |r: f64, i: f64, var: f64| {
            let (x, v) = ([r0 + r, i0 + i], [var, var]);
            let c = sut.classify_values(&x, &v);
            (c.map_class, c.posteriors[c.map_class], sut.credibility(&c, &x, &v))
        };
        // halfway between r1 and r2: r2's own posterior is high, the
        // credibility against halfway is not
        let (class, own, cred) = credibility(0.150, 0.0, 1e-5);
        assert_eq!(class, 2);
        assert!(own > 0.95 && cred < 0.5, "posterior {own}, credibility {cred}");
        // on r2: credible either way
        let (class, own, cred) = credibility(0.192, 0.0, 1e-5);
        assert_eq!(class, 2);
        assert!(own > 0.999 && cred > 0.99, "posterior {own}, credibility {cred}");
        // a trained model has no halfway points: its own posterior
        let paper = Model::paper();
        assert!(paper.between_points().is_empty());
        let c = paper.classify(2.3264, 0.0);
        assert_eq!(paper.credibility(&c, &[2.3264, 0.0], &[0.0; 2]), c.posteriors[c.map_class]);
    }
}
