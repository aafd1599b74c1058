//! The classifier's model: which features, and per class a mean, a
//! covariance and a prior; read from a TOML file or built in (the paper's
//! Table 4, SPEC §4).
//!
//! # Model file
//!
//! ```toml
//! # optional; the default is ["r_ohm"], or ["r_ohm", "ke_v_per_rpm"] for
//! # 2-element means. Feature names: r_ohm (or r), ke_v_per_rpm (or ke).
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
}

impl Feature {
    /// Every feature.
    pub const ALL: [Self; 6] =
        [Self::R, Self::Ke, Self::RNorm, Self::R20, Self::R20Norm, Self::IMean];

    /// Its column name in estimate CSV files and the model file.
    pub const fn column(self) -> &'static str {
        match self {
            Self::R => "r_ohm",
            Self::Ke => "ke_v_per_rpm",
            Self::RNorm => "r_norm_ohm",
            Self::R20 => "r20_ohm",
            Self::R20Norm => "r20_norm_ohm",
            Self::IMean => "i_mean_a",
        }
    }

    /// Its column or short name (`r`, `ke`, `r20`, `r20n`, `i`).
    pub fn parse(s: &str) -> Option<Self> {
        match s.trim() {
            "r_ohm" | "r" | "R" => Some(Self::R),
            "ke_v_per_rpm" | "ke" | "KE" | "K_E" => Some(Self::Ke),
            "r_norm_ohm" | "rn" => Some(Self::RNorm),
            "r20_ohm" | "r20" => Some(Self::R20),
            "r20_norm_ohm" | "r20n" => Some(Self::R20Norm),
            "i_mean_a" | "i" | "i_mean" => Some(Self::IMean),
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
    inner: Inner,
}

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
    #[serde(rename = "class", default)]
    classes: Vec<ClassEntry>,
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
        match source {
            "paper" => Ok(Self::paper()),
            "default" => Ok(Self::default_trained()),
            _ => Self::load(Path::new(source)),
        }
    }

    /// Reads and checks a model file.
    pub fn load(path: &Path) -> Result<Self, ModelError> {
        let text = std::fs::read_to_string(path)
            .map_err(|source| ModelError::Read { path: path.to_owned(), source })?;
        Self::from_toml(&text, &path.display().to_string())
    }

    /// Parses and checks a model file's text; `name` names it in errors.
    pub fn from_toml(text: &str, name: &str) -> Result<Self, ModelError> {
        let invalid = |message: String| ModelError::Invalid { model: name.to_owned(), message };
        let file: ModelFile = toml::from_str(text).map_err(|e: toml::de::Error| {
            invalid(format!(
                "{}; see the model file format in the classifier docs",
                e.to_string().split_whitespace().collect::<Vec<_>>().join(" ")
            ))
        })?;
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
            None => match file.classes.first().map(|c| c.mean.len()) {
                Some(2) => vec![Feature::R, Feature::Ke],
                _ => vec![Feature::R],
            },
        };
        let model = Self::from_entries(name, &features, &file.classes)?;
        Ok(match file.description {
            Some(d) => model.with_description(&d),
            None => model,
        })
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
}
