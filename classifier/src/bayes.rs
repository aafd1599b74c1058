//! The Gaussian Bayes classifier of paper eq. 19–22 over `D` features, in
//! log space, on the stack: nothing is allocated per classification.

use nalgebra::{SMatrix, SVector};
use shared::MAX_CLASSES;

use crate::error::ClassDefect;

/// ln 2π.
const LN_2PI: f64 = 1.837_877_066_409_345_5;

/// Smallest accepted ratio of a Cholesky pivot² to its variance, i.e. 1 − ρ²
/// of a feature against the ones before it: below it Σ is singular in
/// floating point even if Cholesky happens to succeed.
const MIN_PIVOT_RATIO: f64 = 1e-12;

/// Relative tolerance of the symmetry check Σᵢⱼ = Σⱼᵢ.
const SYMMETRY_TOLERANCE: f64 = 1e-9;

/// One class as given: mean, covariance and prior, in feature order.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct ClassSpec<const D: usize> {
    /// μᵢ.
    pub mean: [f64; D],
    /// Σᵢ, row-major; must be symmetric positive definite.
    pub covariance: [[f64; D]; D],
    /// P(ωᵢ), in (0, 1].
    pub prior: f64,
}

/// A class checked and prepared for eq. 22.
#[derive(Debug, Clone, Copy, PartialEq)]
struct Prepared<const D: usize> {
    mean: SVector<f64, D>,
    /// L⁻¹ where Σ = LLᵀ, so that r² = ‖L⁻¹(x − μ)‖².
    chol_inv: SMatrix<f64, D, D>,
    /// −(d/2) ln 2π − ½ ln|Σ| + ln P(ω): eq. 22 without the quadratic term.
    log_norm: f64,
    log_det: f64,
    spec: ClassSpec<D>,
}

/// Gaussian Bayes classifier over `D` features with up to
/// [`MAX_CLASSES`] classes (paper eq. 19–22).
///
/// Built once with [`GaussianBayes::new`], which checks every class;
/// [`GaussianBayes::classify`] then works on the stack only.
#[derive(Debug, Clone, PartialEq)]
pub struct GaussianBayes<const D: usize> {
    n: usize,
    classes: [Option<Prepared<D>>; MAX_CLASSES],
}

/// Everything eq. 19–22 say about one feature vector.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Classification {
    /// Classes in use; entries at and past this index are 0.
    pub n_classes: usize,
    /// gᵢ(x), eq. 22.
    pub discriminants: [f64; MAX_CLASSES],
    /// P(ωᵢ | x), eq. 20, by log-sum-exp over the gᵢ. All 0 if the feature
    /// vector is not finite (then no class has a finite density).
    pub posteriors: [f64; MAX_CLASSES],
    /// Squared Mahalanobis distance r² to each class mean.
    pub mahalanobis2: [f64; MAX_CLASSES],
    /// ln Σⱼ p(x|ωⱼ)P(ωⱼ), the log of eq. 20's denominator.
    pub log_evidence: f64,
    /// The class of the largest discriminant (eq. 19).
    pub map_class: usize,
    /// The class of the smallest r².
    pub nearest_class: usize,
}

impl Classification {
    /// r² to the nearest class mean.
    pub fn min_mahalanobis2(&self) -> f64 {
        self.mahalanobis2[self.nearest_class]
    }

    /// The decision of this feature vector alone: the MAP class, or
    /// [`shared::CLASS_UNKNOWN`] when even the nearest class is farther than
    /// `bound` (a squared Mahalanobis distance) or the input is not finite.
    pub fn instant_class(&self, bound: f64) -> i32 {
        let r2 = self.min_mahalanobis2();
        if !self.log_evidence.is_finite() || r2.is_nan() || r2 > bound {
            shared::CLASS_UNKNOWN
        } else {
            self.map_class as i32
        }
    }

    /// The posteriors in use.
    pub fn posteriors(&self) -> &[f64] {
        &self.posteriors[..self.n_classes]
    }
}

impl<const D: usize> GaussianBayes<D> {
    /// Checks and prepares `classes`: 1 to [`MAX_CLASSES`] of them, every
    /// number finite, every covariance symmetric positive definite, every
    /// prior in (0, 1] and the priors summing to 1 within 1e-6.
    pub fn new(classes: &[ClassSpec<D>]) -> Result<Self, (Option<usize>, ClassDefect)> {
        if classes.is_empty() {
            return Err((None, ClassDefect::NoClasses));
        }
        if classes.len() > MAX_CLASSES {
            return Err((None, ClassDefect::TooManyClasses(classes.len())));
        }
        let mut prepared = [None; MAX_CLASSES];
        let mut prior_sum = 0.0;
        for (i, spec) in classes.iter().enumerate() {
            prepared[i] = Some(prepare(spec).map_err(|d| (Some(i), d))?);
            prior_sum += spec.prior;
        }
        if (prior_sum - 1.0).abs() > 1e-6 {
            return Err((None, ClassDefect::PriorSum(prior_sum)));
        }
        Ok(Self { n: classes.len(), classes: prepared })
    }

    /// Number of classes.
    pub fn n_classes(&self) -> usize {
        self.n
    }

    /// Class `i` as given.
    ///
    /// # Panics
    /// If `i` is not below [`GaussianBayes::n_classes`].
    pub fn class(&self, i: usize) -> &ClassSpec<D> {
        &self.prepared(i).spec
    }

    /// ln |Σᵢ|.
    pub fn log_det(&self, i: usize) -> f64 {
        self.prepared(i).log_det
    }

    fn prepared(&self, i: usize) -> &Prepared<D> {
        assert!(i < self.n, "class {i} out of range 0..{}", self.n);
        self.classes[i].as_ref().expect("classes below n are prepared")
    }

    /// r² = (x − μᵢ)ᵀ Σᵢ⁻¹ (x − μᵢ).
    pub fn mahalanobis2(&self, i: usize, x: &[f64; D]) -> f64 {
        let c = self.prepared(i);
        let y = c.chol_inv * (SVector::<f64, D>::from_column_slice(x) - c.mean);
        y.norm_squared()
    }

    /// gᵢ(x), eq. 22.
    pub fn discriminant(&self, i: usize, x: &[f64; D]) -> f64 {
        -0.5 * self.mahalanobis2(i, x) + self.prepared(i).log_norm
    }

    /// Discriminants, posteriors and distances of `x` to every class.
    pub fn classify(&self, x: &[f64; D]) -> Classification {
        self.classify_with(x, &[0.0; D])
    }

    /// As [`GaussianBayes::classify`] for an estimate `x` that is itself
    /// uncertain, with variance `x_var` per feature: the predictive density
    /// p(x | ωᵢ) = N(x; μᵢ, Σᵢ + diag(x_var)) replaces N(x; μᵢ, Σᵢ) in eq. 22
    /// (and in r²). A wide estimate gives every class nearly the same
    /// density, so the posterior is flat until the estimate has settled.
    /// With `x_var` all 0 it is eq. 22 exactly. On the stack only.
    pub fn classify_with(&self, x: &[f64; D], x_var: &[f64; D]) -> Classification {
        let widen = x_var.iter().any(|v| *v > 0.0);
        let extra = SMatrix::<f64, D, D>::from_fn(|r, c| {
            if r == c && x_var[r] > 0.0 && x_var[r].is_finite() { x_var[r] } else { 0.0 }
        });
        let unknown_var = x_var.iter().any(|v| !v.is_finite() || *v < 0.0);
        let mut out = Classification {
            n_classes: self.n,
            discriminants: [0.0; MAX_CLASSES],
            posteriors: [0.0; MAX_CLASSES],
            mahalanobis2: [0.0; MAX_CLASSES],
            log_evidence: f64::NAN,
            map_class: 0,
            nearest_class: 0,
        };
        let mut g_max = f64::NEG_INFINITY;
        if unknown_var {
            return out; // an estimate of unknown spread has no density
        }
        let xv = SVector::<f64, D>::from_column_slice(x);
        for (i, c) in self.classes[..self.n].iter().enumerate() {
            let c = c.as_ref().expect("classes below n are prepared");
            let (r2, log_norm) = if widen {
                let cov = SMatrix::<f64, D, D>::from_fn(|r, k| c.spec.covariance[r][k]) + extra;
                match cov.cholesky() {
                    Some(chol) => {
                        let l = chol.l();
                        let y = l
                            .solve_lower_triangular(&(xv - c.mean))
                            .unwrap_or_else(|| SVector::repeat(f64::NAN));
                        let log_det: f64 = (0..D).map(|r| 2.0 * l[(r, r)].ln()).sum();
                        let log_norm =
                            -(D as f64) / 2.0 * LN_2PI - 0.5 * log_det + c.spec.prior.ln();
                        (y.norm_squared(), log_norm)
                    }
                    None => (f64::NAN, f64::NAN),
                }
            } else {
                ((c.chol_inv * (xv - c.mean)).norm_squared(), c.log_norm)
            };
            // eq. 22
            let g = -0.5 * r2 + log_norm;
            out.mahalanobis2[i] = r2;
            out.discriminants[i] = g;
            // eq. 19 (ties go to the lower class number)
            if g > g_max {
                g_max = g;
                out.map_class = i;
            }
            if r2 < out.mahalanobis2[out.nearest_class] {
                out.nearest_class = i;
            }
        }
        if !g_max.is_finite() {
            return out;
        }
        // eq. 20 by log-sum-exp: shift by the largest gᵢ so the largest term is 1.
        let sum: f64 = out.discriminants[..self.n].iter().map(|g| (g - g_max).exp()).sum();
        let log_evidence = g_max + sum.ln();
        out.log_evidence = log_evidence;
        for i in 0..self.n {
            out.posteriors[i] = (out.discriminants[i] - log_evidence).exp();
        }
        out
    }
}

fn prepare<const D: usize>(spec: &ClassSpec<D>) -> Result<Prepared<D>, ClassDefect> {
    if !spec.mean.iter().all(|v| v.is_finite()) {
        return Err(ClassDefect::NotFinite("mean"));
    }
    if !spec.covariance.iter().flatten().all(|v| v.is_finite()) {
        return Err(ClassDefect::NotFinite("covariance"));
    }
    if !(spec.prior.is_finite() && spec.prior > 0.0 && spec.prior <= 1.0) {
        return Err(ClassDefect::Prior(spec.prior));
    }
    let cov = SMatrix::<f64, D, D>::from_fn(|r, c| spec.covariance[r][c]);
    let scale = cov.iter().fold(0.0_f64, |m, v| m.max(v.abs()));
    for r in 0..D {
        for c in 0..r {
            if (cov[(r, c)] - cov[(c, r)]).abs() > SYMMETRY_TOLERANCE * scale {
                return Err(ClassDefect::NotSymmetric);
            }
        }
    }
    for r in 0..D {
        if cov[(r, r)] <= 0.0 {
            return Err(ClassDefect::NotPositiveDefinite);
        }
    }
    let chol = cov.cholesky().ok_or(ClassDefect::NotPositiveDefinite)?;
    let l = chol.l();
    let mut log_det = 0.0;
    for r in 0..D {
        let pivot2 = l[(r, r)] * l[(r, r)];
        if pivot2 / cov[(r, r)] < MIN_PIVOT_RATIO {
            return Err(ClassDefect::NotPositiveDefinite);
        }
        log_det += 2.0 * l[(r, r)].ln();
    }
    let chol_inv = l.try_inverse().ok_or(ClassDefect::NotPositiveDefinite)?;
    if !log_det.is_finite() || !chol_inv.iter().all(|v| v.is_finite()) {
        return Err(ClassDefect::NotPositiveDefinite);
    }
    let mean = SVector::<f64, D>::from_column_slice(&spec.mean);
    // eq. 22 without its quadratic term
    let log_norm = -(D as f64) / 2.0 * LN_2PI - 0.5 * log_det + spec.prior.ln();
    Ok(Prepared { mean, chol_inv, log_norm, log_det, spec: *spec })
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn an_uncertain_estimate_has_a_flat_posterior_that_sharpens() {
        let sut = one_d(&[(2.18, 8.6e-4, 0.5), (2.33, 6.4e-4, 0.5)]);
        let x = [2.30];
        let sharp = sut.classify(&x);
        assert!(sharp.posteriors[1] > 0.99, "{:?}", sharp.posteriors);
        assert_eq!(sut.classify_with(&x, &[0.0]), sharp);
        let wide = sut.classify_with(&x, &[1.0]);
        assert!(wide.posteriors[1] < 0.6 && wide.posteriors[0] > 0.4, "{:?}", wide.posteriors);
        assert!(wide.mahalanobis2[0] < 0.1);
        let mut last = 0.5;
        for v in [1e-1, 1e-2, 1e-3, 1e-4, 1e-6] {
            let p = sut.classify_with(&x, &[v]).posteriors[1];
            assert!(p >= last, "sharpens as the variance shrinks: {p} after {last}");
            last = p;
        }
        assert!((last - sharp.posteriors[1]).abs() < 1e-3);
        let nan = sut.classify_with(&x, &[f64::NAN]);
        assert!(!nan.log_evidence.is_finite() && nan.instant_class(10.0) == shared::CLASS_UNKNOWN);
    }

    fn one_d(classes: &[(f64, f64, f64)]) -> GaussianBayes<1> {
        let specs: Vec<_> = classes
            .iter()
            .map(|&(m, v, p)| ClassSpec { mean: [m], covariance: [[v]], prior: p })
            .collect();
        GaussianBayes::new(&specs).unwrap()
    }

    /// eq. 20 evaluated directly in linear space with the textbook normal density.
    fn direct_posteriors_1d(classes: &[(f64, f64, f64)], x: f64) -> Vec<f64> {
        let joint: Vec<f64> = classes
            .iter()
            .map(|&(m, v, p)| {
                (-(x - m) * (x - m) / (2.0 * v)).exp() / (2.0 * std::f64::consts::PI * v).sqrt() * p
            })
            .collect();
        let total: f64 = joint.iter().sum();
        joint.iter().map(|j| j / total).collect()
    }

    const THREE: [(f64, f64, f64); 3] = [(0.0, 1.0, 0.5), (1.5, 0.25, 0.3), (-2.0, 4.0, 0.2)];

    #[test]
    fn posteriors_sum_to_one_and_match_direct_evaluation() {
        let sut = one_d(&THREE);
        for k in -40..=40 {
            let x = k as f64 * 0.1;
            let c = sut.classify(&[x]);
            let sum: f64 = c.posteriors().iter().sum();
            assert!((sum - 1.0).abs() < 1e-12, "x={x} sum={sum}");
            let direct = direct_posteriors_1d(&THREE, x);
            for (i, want) in direct.iter().enumerate() {
                assert!((c.posteriors[i] - want).abs() < 1e-12, "x={x} class {i}");
            }
        }
    }

    #[test]
    fn discriminant_is_log_density_plus_log_prior() {
        let sut = one_d(&THREE);
        let x = 0.7;
        for (i, &(m, v, p)) in THREE.iter().enumerate() {
            let direct = ((-(x - m) * (x - m) / (2.0 * v)).exp()
                / (2.0 * std::f64::consts::PI * v).sqrt()
                * p)
                .ln();
            assert!((sut.discriminant(i, &[x]) - direct).abs() < 1e-12);
            assert!((sut.mahalanobis2(i, &[x]) - (x - m) * (x - m) / v).abs() < 1e-12);
        }
    }

    #[test]
    fn one_density_underflowing_in_linear_space_leaves_the_others_exact() {
        // At x = 0 class 2's density is exp(−5000): 0 in f64.
        let classes = [(0.0, 1.0, 0.4), (0.5, 1.0, 0.4), (10.0, 0.01, 0.2)];
        let sut = one_d(&classes);
        let direct = direct_posteriors_1d(&classes, 0.0);
        assert_eq!(direct[2], 0.0, "the test needs an underflow");
        let c = sut.classify(&[0.0]);
        for (i, want) in direct.iter().enumerate() {
            assert!((c.posteriors[i] - want).abs() < 1e-12, "class {i}");
        }
        assert!((c.discriminants[2] - (-5000.0 + sut.prepared(2).log_norm)).abs() < 1e-9);
    }

    #[test]
    fn every_density_underflowing_still_gives_posteriors() {
        // At x = −60 every density is below 1e-308; linear-space eq. 20 is 0/0.
        let classes = [(0.0, 1.0, 0.5), (1.0, 1.0, 0.5)];
        let sut = one_d(&classes);
        assert!(direct_posteriors_1d(&classes, -60.0)[0].is_nan());
        let c = sut.classify(&[-60.0]);
        // Ratio p0/p1 = exp(−½(3600 − 3721)) = exp(60.5): evaluate eq. 20 on
        // the densities scaled by a common factor, which leaves it unchanged.
        let (g0, g1) = (-0.5 * 3600.0_f64, -0.5 * 3721.0_f64);
        let shift = g0;
        let (a, b) = ((g0 - shift).exp(), (g1 - shift).exp());
        assert!((c.posteriors[0] - a / (a + b)).abs() < 1e-12);
        assert!((c.posteriors[1] - b / (a + b)).abs() < 1e-12);
        assert!((c.posteriors().iter().sum::<f64>() - 1.0).abs() < 1e-12);
    }

    #[test]
    fn two_d_matches_direct_evaluation() {
        let specs = [
            ClassSpec { mean: [1.0, 2.0], covariance: [[0.5, 0.1], [0.1, 0.3]], prior: 0.6 },
            ClassSpec { mean: [1.5, 1.0], covariance: [[0.2, -0.05], [-0.05, 0.4]], prior: 0.4 },
        ];
        let sut = GaussianBayes::new(&specs).unwrap();
        let x = [1.2, 1.7];
        let direct: Vec<f64> = specs
            .iter()
            .map(|s| {
                let [[a, b], [_, d]] = s.covariance;
                let det = a * d - b * b;
                let (dx, dy) = (x[0] - s.mean[0], x[1] - s.mean[1]);
                let r2 = (d * dx * dx - 2.0 * b * dx * dy + a * dy * dy) / det;
                (-0.5 * r2).exp() / (2.0 * std::f64::consts::PI * det.sqrt()) * s.prior
            })
            .collect();
        let total: f64 = direct.iter().sum();
        let c = sut.classify(&x);
        for (i, joint) in direct.iter().enumerate() {
            assert!((c.posteriors[i] - joint / total).abs() < 1e-12);
        }
    }

    #[test]
    fn rejects_singular_indefinite_and_asymmetric_covariances() {
        let good = ClassSpec { mean: [0.0, 0.0], covariance: [[1.0, 0.0], [0.0, 1.0]], prior: 0.5 };
        let singular = ClassSpec { covariance: [[1.0, 1.0], [1.0, 1.0]], ..good };
        let indefinite = ClassSpec { covariance: [[1.0, 2.0], [2.0, 1.0]], ..good };
        let asymmetric = ClassSpec { covariance: [[1.0, 0.1], [0.2, 1.0]], ..good };
        for (bad, want) in [
            (singular, ClassDefect::NotPositiveDefinite),
            (indefinite, ClassDefect::NotPositiveDefinite),
            (asymmetric, ClassDefect::NotSymmetric),
        ] {
            let e = GaussianBayes::new(&[good, bad]).unwrap_err();
            assert_eq!(e, (Some(1), want));
        }
    }

    #[test]
    fn rejects_bad_priors() {
        let c = |p| ClassSpec { mean: [0.0], covariance: [[1.0]], prior: p };
        assert_eq!(
            GaussianBayes::new(&[c(0.0), c(1.0)]).unwrap_err(),
            (Some(0), ClassDefect::Prior(0.0))
        );
        assert!(matches!(
            GaussianBayes::new(&[c(0.5), c(0.6)]).unwrap_err(),
            (None, ClassDefect::PriorSum(_))
        ));
    }

    proptest::proptest! {
        #[test]
        fn posteriors_are_a_distribution_for_any_finite_input(x in -1e6f64..1e6) {
            let sut = one_d(&THREE);
            let c = sut.classify(&[x]);
            let sum: f64 = c.posteriors().iter().sum();
            proptest::prop_assert!((sum - 1.0).abs() < 1e-12);
            proptest::prop_assert!(c.posteriors().iter().all(|p| (0.0..=1.0).contains(p)));
            let largest = c.posteriors().iter().cloned().fold(0.0, f64::max);
            proptest::prop_assert_eq!(c.posteriors[c.map_class], largest);
        }
    }

    #[test]
    fn non_finite_input_gives_zero_posteriors_and_unknown() {
        let sut = one_d(&THREE);
        let c = sut.classify(&[f64::NAN]);
        assert!(c.posteriors().iter().all(|&p| p == 0.0));
        assert_eq!(c.instant_class(f64::INFINITY), shared::CLASS_UNKNOWN);
    }
}
