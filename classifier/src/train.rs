//! `classifier train`: per-class mean and covariance from labeled estimates
//! (the paper built Table 4 from over 20 000 estimates per class).

use std::io::BufRead;

use shared::MAX_CLASSES;

use crate::csvio::CsvReader;
use crate::error::{CsvError, TrainError};
use crate::model::{ClassEntry, Feature, Model};

/// How a trained model's priors are set.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Default)]
pub enum Priors {
    /// 1/n each, as the paper (0.2 for 5 classes). The default.
    #[default]
    Equal,
    /// Each class's share of the training rows.
    Frequency,
}

/// Welford accumulator of mean and scatter over up to 2 features.
#[derive(Debug, Clone, Copy, Default)]
struct Moments {
    n: u64,
    mean: [f64; 2],
    m2: [[f64; 2]; 2],
}

impl Moments {
    // Index loops read as the matrix algebra they are.
    #[allow(clippy::needless_range_loop)]
    fn push(&mut self, x: [f64; 2], d: usize) {
        self.n += 1;
        let n = self.n as f64;
        let mut delta = [0.0; 2];
        for k in 0..d {
            delta[k] = x[k] - self.mean[k];
            self.mean[k] += delta[k] / n;
        }
        for a in 0..d {
            for b in 0..d {
                self.m2[a][b] += delta[a] * (x[b] - self.mean[b]);
            }
        }
    }
}

/// Per-class moments gathered from one or more estimate CSV files.
#[derive(Debug, Clone)]
pub struct Trainer {
    features: Vec<Feature>,
    acc: [Moments; MAX_CLASSES],
    rows: u64,
    skipped: u64,
    files: Vec<String>,
}

impl Trainer {
    /// Nothing gathered yet, for `features`.
    pub fn new(features: &[Feature]) -> Self {
        Self {
            features: features.to_vec(),
            acc: [Moments::default(); MAX_CLASSES],
            rows: 0,
            skipped: 0,
            files: Vec::new(),
        }
    }

    /// Rows whose features were not all finite (the estimate not yet
    /// there), left out.
    pub fn skipped(&self) -> u64 {
        self.skipped
    }

    /// Adds the rows of a CSV with a `class` column (0–7) when `label` is
    /// `None`, or all of them as class `label`; the first `skip_rows` data
    /// rows are left out (the estimate's start).
    pub fn add<R: BufRead>(
        &mut self,
        input: R,
        file: &str,
        label: Option<usize>,
        skip_rows: u64,
    ) -> Result<(), TrainError> {
        let d = self.features.len();
        let mut csv = CsvReader::new(input, file)?;
        let class_col = match label {
            None => Some(csv.column("class")?),
            Some(_) => None,
        };
        let cols: Vec<usize> = self
            .features
            .iter()
            .map(|f| csv.column(f.column()))
            .collect::<Result<_, CsvError>>()?;
        let mut seen = 0u64;
        while csv.next_record()? {
            seen += 1;
            if seen <= skip_rows {
                continue;
            }
            let class = match (label, class_col) {
                (Some(c), _) => c,
                (None, Some(col)) => {
                    let text = csv.field(col)?;
                    match text.parse::<usize>() {
                        Ok(c) if c < MAX_CLASSES => c,
                        _ => {
                            return Err(csv
                                .error(
                                    col,
                                    format!("{text:?} is not a class number 0–{}", MAX_CLASSES - 1),
                                )
                                .into());
                        }
                    }
                }
                (None, None) => unreachable!("a class column without a label"),
            };
            let mut x = [0.0; 2];
            let mut finite = true;
            for (k, &c) in cols.iter().enumerate() {
                x[k] = csv.number(c)?;
                finite &= x[k].is_finite();
            }
            if !finite {
                self.skipped += 1;
                continue;
            }
            self.acc[class].push(x, d);
            self.rows += 1;
        }
        self.files.push(file.to_owned());
        Ok(())
    }

    /// The model: the unbiased sample covariance (n − 1) per class.
    pub fn model(&self, priors: Priors) -> Result<Model, TrainError> {
        let d = self.features.len();
        let file = self.files.join(", ");
        let acc = &self.acc;
        let rows = self.rows;
        let n_classes = acc.iter().rposition(|m| m.n > 0).map_or(0, |i| i + 1);
        if n_classes == 0 {
            return Err(TrainError::Classes {
                file: file.clone(),
                message: "no labeled rows; give at least d + 1 rows per class".to_owned(),
            });
        }
        for (i, m) in acc[..n_classes].iter().enumerate() {
            if m.n < d as u64 + 1 {
                return Err(TrainError::Classes {
                    file: file.clone(),
                    message: format!(
                        "class {i} has {} row(s); a covariance of {d} feature(s) needs at least {} (classes are numbered 0..n−1 without gaps)",
                        m.n,
                        d + 1
                    ),
                });
            }
        }
        let entries: Vec<ClassEntry> = acc[..n_classes]
            .iter()
            .map(|m| {
                let dof = (m.n - 1) as f64;
                // symmetrised against rounding in the Welford update
                let cov: Vec<Vec<f64>> = (0..d)
                    .map(|a| (0..d).map(|b| 0.5 * (m.m2[a][b] + m.m2[b][a]) / dof).collect())
                    .collect();
                ClassEntry {
                    name: None,
                    prior: Some(match priors {
                        Priors::Equal => 1.0 / n_classes as f64,
                        Priors::Frequency => m.n as f64 / rows as f64,
                    }),
                    mean: m.mean[..d].to_vec(),
                    covariance: cov,
                    samples: Some(m.n),
                }
            })
            .collect();
        Ok(Model::from_entries(&format!("trained from {file}"), &self.features, &entries)?)
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use rand::SeedableRng;
    use rand_distr::{Distribution, Normal};
    use std::fmt::Write;

    /// A model from one labeled estimates CSV: a `class` column (0–7) and
    /// the feature columns.
    fn train_from_reader<R: BufRead>(
        input: R,
        file: &str,
        features: &[Feature],
        priors: Priors,
    ) -> Result<Model, TrainError> {
        let mut t = Trainer::new(features);
        t.add(input, file, None, 0)?;
        t.model(priors)
    }

    #[test]
    fn recovers_known_gaussians() {
        let mut rng = rand_chacha::ChaCha8Rng::seed_from_u64(7);
        // (mean R, sd R, mean K_E, sd K_E, correlation)
        let truth = [(2.18, 0.03, 0.0295, 8e-5, 0.5), (2.47, 0.036, 0.0297, 7e-5, -0.3)];
        let n = 20_000;
        let mut csv = String::from("seq,class,r_ohm,ke_v_per_rpm\n");
        let z = Normal::new(0.0, 1.0).unwrap();
        for k in 0..n {
            let c = k % 2;
            let (mr, sr, mk, sk, rho) = truth[c];
            let (z1, z2): (f64, f64) = (z.sample(&mut rng), z.sample(&mut rng));
            let r = mr + sr * z1;
            let ke = mk + sk * (rho * z1 + (1.0_f64 - rho * rho).sqrt() * z2);
            writeln!(csv, "{k},{c},{r},{ke}").unwrap();
        }
        let sut =
            train_from_reader(csv.as_bytes(), "t.csv", &[Feature::R, Feature::Ke], Priors::Equal)
                .unwrap();
        assert_eq!(sut.n_classes(), 2);
        for (i, &(mr, sr, mk, sk, rho)) in truth.iter().enumerate() {
            let c = sut.class(i);
            let per = (n / 2) as f64;
            assert!((c.mean[0] - mr).abs() < 4.0 * sr / per.sqrt(), "class {i} mean R");
            assert!((c.mean[1] - mk).abs() < 4.0 * sk / per.sqrt(), "class {i} mean K_E");
            assert!((c.covariance[0][0] / (sr * sr) - 1.0).abs() < 0.05, "class {i} var R");
            assert!((c.covariance[1][1] / (sk * sk) - 1.0).abs() < 0.05, "class {i} var K_E");
            let r = c.covariance[0][1] / (c.covariance[0][0] * c.covariance[1][1]).sqrt();
            assert!((r - rho).abs() < 0.03, "class {i} correlation {r}");
            assert_eq!(c.prior, 0.5);
        }
    }

    #[test]
    fn constant_feature_is_a_singular_class_named_in_the_error() {
        let csv = "class,r_ohm,ke_v_per_rpm\n0,2.1,0.03\n0,2.2,0.031\n0,2.15,0.029\n1,2.5,0.03\n1,2.6,0.03\n1,2.7,0.03\n";
        let e =
            train_from_reader(csv.as_bytes(), "t.csv", &[Feature::R, Feature::Ke], Priors::Equal)
                .unwrap_err()
                .to_string();
        assert!(e.contains("class 1") && e.contains("not positive definite"), "{e}");
    }

    #[test]
    fn bad_label_names_line_and_column() {
        let csv = "class,r_ohm\n0,2.1\nx,2.2\n";
        let e = train_from_reader(csv.as_bytes(), "t.csv", &[Feature::R], Priors::Equal)
            .unwrap_err()
            .to_string();
        assert!(e.starts_with("t.csv:3: column class:"), "{e}");
    }

    #[test]
    fn gap_in_class_numbers_is_an_error() {
        let csv = "class,r_ohm\n0,2.1\n0,2.2\n2,2.5\n2,2.6\n";
        let e = train_from_reader(csv.as_bytes(), "t.csv", &[Feature::R], Priors::Frequency)
            .unwrap_err()
            .to_string();
        assert!(e.contains("class 1 has 0 row"), "{e}");
    }
}
