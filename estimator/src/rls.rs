//! Recursive least squares with exponential forgetting (paper eq. 16–18) and
//! the guards that keep it healthy on real data.
//!
//! [`Rls`] estimates θ in y = φᵀθ + e over `N` parameters on nalgebra's
//! statically sized matrices; [`Rls::update`] allocates nothing. It is built
//! from [`RlsSettings`], the RLS keys of `[estimator]`, whose `Default` holds
//! every default.
//!
//! The guards are described on [`Rls`].

use core::fmt;

use nalgebra::{Cholesky, SMatrix, SVector};
use schemars::JsonSchema;
use serde::{Deserialize, Serialize};

/// Why settings cannot make an [`Rls`].
#[derive(Debug, Clone, PartialEq, thiserror::Error)]
pub enum RlsSettingsError {
    /// λ outside (0, 1].
    #[error(
        "forgetting factor {0} is outside (0, 1]; use e.g. 0.9999 (a memory of 10 000 samples)"
    )]
    ForgettingFactor(f64),
    /// A diagonal entry of P0 that is not a positive finite number.
    #[error(
        "initial covariance entry {index} is {value}; every entry of P0 must be positive and finite"
    )]
    InitialCovariance {
        /// Which entry.
        index: usize,
        /// Its value.
        value: f64,
    },
    /// An entry of θ0 that is not finite.
    #[error("initial estimate entry {index} is {value}; θ0 must be finite")]
    InitialEstimate {
        /// Which entry.
        index: usize,
        /// Its value.
        value: f64,
    },
    /// A guard threshold that is negative or NaN.
    #[error("{name} is {value}; it must be ≥ 0 (0 turns that guard off)")]
    Threshold {
        /// The setting.
        name: &'static str,
        /// Its value.
        value: f64,
    },
    /// An excitation window shorter than one sample.
    #[error("excitation window {0} is shorter than 1 sample; use e.g. 500")]
    Window(f64),
    /// A trace bound that is not above zero.
    #[error("trace bound {0} must be > 0 (f64::INFINITY turns the clamp off)")]
    MaxTrace(f64),
}

/// Everything an [`Rls`] is made from: the RLS keys of `[estimator]`
/// (flattened into [`crate::EstimatorConfig`]). `Default` gives the
/// defaults for the paper's problem (N = 2, θ = [R Ω, K_E V/rpm]); for
/// other N, the same per entry.
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize, JsonSchema)]
// The bound: serde's derive would ask `Self: Default` in words it cannot
// write for a const generic; the impl below holds for every N.
#[serde(default, bound(deserialize = ""))]
pub struct RlsSettings<const N: usize> {
    /// λ, in (0, 1]: the forgetting factor, a memory of 1/(1 − λ) frames.
    pub forgetting_factor: f64,
    /// [Ω², (V/rpm)²], diagonal of the initial covariance P0 (the default is
    /// far wider than any real motor's spread).
    #[serde(deserialize_with = "numbers")]
    #[schemars(with = "Vec<f64>")]
    pub p0_diag: SVector<f64, N>,
    /// [Ω, V/rpm], initial estimate θ0 = [R, K_E].
    #[serde(deserialize_with = "numbers")]
    #[schemars(with = "Vec<f64>")]
    pub theta0: SVector<f64, N>,
    /// 0–1, excitation (det of the normalised windowed information matrix,
    /// 1 − ρ² for two parameters) below which no update is made; 0 turns
    /// the guard off.
    pub min_excitation: f64,
    /// frames, length of the excitation window, 1/(1 − μ).
    pub excitation_window: f64,
    /// floor on φᵀPφ below which no update is made (its steady state is
    /// about N·(1 − λ)); 0 turns the guard off.
    pub min_information: f64,
    /// bound on trace(P); not set: 10 × trace(P0); inf turns the clamp off.
    #[schemars(example = 1000.1)]
    pub max_trace: Option<f64>,
}

/// An `SVector<f64, N>` from a TOML array of N numbers (nalgebra's own
/// would say "expected a matrix array" of a wrong length).
fn numbers<'de, D: serde::Deserializer<'de>, const N: usize>(
    d: D,
) -> Result<SVector<f64, N>, D::Error> {
    struct Numbers<const N: usize>;
    impl<'de, const N: usize> serde::de::Visitor<'de> for Numbers<N> {
        type Value = SVector<f64, N>;
        fn expecting(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
            write!(f, "an array of {N} numbers")
        }
        fn visit_seq<A: serde::de::SeqAccess<'de>>(
            self,
            mut seq: A,
        ) -> Result<Self::Value, A::Error> {
            let mut v = SVector::<f64, N>::zeros();
            for i in 0..N {
                v[i] = seq
                    .next_element()?
                    .ok_or_else(|| serde::de::Error::invalid_length(i, &self))?;
            }
            if seq.next_element::<serde::de::IgnoredAny>()?.is_some() {
                return Err(serde::de::Error::invalid_length(N + 1, &self));
            }
            Ok(v)
        }
    }
    d.deserialize_seq(Numbers::<N>)
}

impl<const N: usize> Default for RlsSettings<N> {
    fn default() -> Self {
        // for the motor: σ_R = 10 Ω, σ_KE = 0.1 V/rpm, far wider than any real one
        let mut p0_diag = SVector::<f64, N>::repeat(0.01);
        if N > 0 {
            p0_diag[0] = 100.0;
        }
        Self {
            // a memory of 10 000 frames (200 s at 20 ms)
            forgetting_factor: 0.9999,
            p0_diag,
            theta0: SVector::zeros(),
            // only regressors that stay in one direction to a part in a
            // thousand trip it
            min_excitation: 1e-6,
            // 10 s at 20 ms
            excitation_window: 500.0,
            // far below the steady state, N·(1 − λ) = 2e-4 at the default λ
            min_information: 1e-9,
            // 10 × trace(P0)
            max_trace: None,
        }
    }
}

impl<const N: usize> RlsSettings<N> {
    /// Settings with every guard off: the plain recursion of eq. 16–18
    /// (P is still symmetrised and reset if it stops being positive
    /// definite, which exact arithmetic never does).
    pub fn unguarded() -> Self {
        Self {
            min_excitation: 0.0,
            min_information: 0.0,
            max_trace: Some(f64::INFINITY),
            ..Self::default()
        }
    }

    /// Checks every value.
    pub fn validate(&self) -> Result<(), RlsSettingsError> {
        let l = self.forgetting_factor;
        if !(l > 0.0 && l <= 1.0) {
            return Err(RlsSettingsError::ForgettingFactor(l));
        }
        for (index, &value) in self.p0_diag.iter().enumerate() {
            if !(value > 0.0 && value.is_finite()) {
                return Err(RlsSettingsError::InitialCovariance { index, value });
            }
        }
        for (index, &value) in self.theta0.iter().enumerate() {
            if !value.is_finite() {
                return Err(RlsSettingsError::InitialEstimate { index, value });
            }
        }
        for (name, value) in
            [("min_excitation", self.min_excitation), ("min_information", self.min_information)]
        {
            if value.is_nan() || value < 0.0 {
                return Err(RlsSettingsError::Threshold { name, value });
            }
        }
        if self.excitation_window.is_nan() || self.excitation_window < 1.0 {
            return Err(RlsSettingsError::Window(self.excitation_window));
        }
        if let Some(t) = self.max_trace
            && (t.is_nan() || t <= 0.0)
        {
            return Err(RlsSettingsError::MaxTrace(t));
        }
        Ok(())
    }

    /// The trace bound in force: [`RlsSettings::max_trace`] or its default.
    pub fn trace_bound(&self) -> f64 {
        self.max_trace.unwrap_or(10.0 * self.p0_diag.sum())
    }
}

/// What [`Rls::update`] did with a sample.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum Outcome {
    /// θ and P were updated.
    Updated,
    /// Withheld: the windowed excitation is below the minimum.
    SkippedLowExcitation,
    /// Withheld: φᵀPφ is below the floor.
    SkippedLowInformation,
    /// Withheld: φ or y is not finite.
    RejectedNonFinite,
}

impl Outcome {
    /// True for [`Outcome::Updated`].
    pub fn updated(self) -> bool {
        self == Self::Updated
    }
}

/// The result of one [`Rls::update`].
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct UpdateReport {
    /// What was done.
    pub outcome: Outcome,
    /// A-priori prediction error y − φᵀθ̂(t−1) (eq. 16's bracket).
    pub prediction_error: f64,
    /// The excitation measure after this sample (see the module docs), 0–1.
    pub excitation: f64,
    /// φᵀP(t−1)φ.
    pub information: f64,
    /// P was reset to P0 by the positive-definiteness guard.
    pub covariance_reset: bool,
    /// trace(P) was clamped.
    pub trace_clamped: bool,
}

/// Guard events and updates since the [`Rls`] was made.
#[derive(Debug, Clone, Copy, Default, PartialEq, Eq)]
pub struct RlsCounters {
    /// Updates made.
    pub updates: u64,
    /// Updates withheld for too little excitation or information.
    pub skipped_low_excitation: u64,
    /// Samples rejected as not finite.
    pub rejected_non_finite: u64,
    /// Times P was reset to P0 (command or guard).
    pub covariance_resets: u64,
    /// Times trace(P) was clamped.
    pub trace_clamps: u64,
}

/// The state an [`Rls`] can be resumed from (see [`crate::Checkpoint`]).
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct RlsState<const N: usize> {
    /// θ̂.
    pub theta: SVector<f64, N>,
    /// P.
    pub p: SMatrix<f64, N, N>,
    /// The excitation window S.
    pub window: SMatrix<f64, N, N>,
    /// Updates made over the estimate's whole life, across restarts.
    pub lifetime_updates: u64,
}

impl<const N: usize> RlsState<N> {
    /// Checks that an [`Rls`] can resume from this state: everything finite,
    /// P symmetric (to rounding) and positive definite, the window's
    /// diagonal not negative.
    pub fn check(&self) -> Result<(), RlsStateError> {
        if !all_finite(&self.theta) {
            return Err(RlsStateError::NotFinite("theta"));
        }
        if !all_finite(&self.p) {
            return Err(RlsStateError::NotFinite("P"));
        }
        if !all_finite(&self.window) {
            return Err(RlsStateError::NotFinite("the excitation window"));
        }
        let scale = self.p.amax().max(f64::MIN_POSITIVE);
        if (self.p - self.p.transpose()).amax() > 1e-9 * scale {
            return Err(RlsStateError::NotSymmetric);
        }
        // The matrix restore() stores, halved first so that huge entries
        // cannot overflow to infinity in the sum.
        let sym = self.p * 0.5 + self.p.transpose() * 0.5;
        if !all_finite(&sym) || !positive_definite(&sym) {
            return Err(RlsStateError::NotPositiveDefinite);
        }
        if (0..N).any(|i| self.window[(i, i)] < 0.0) {
            return Err(RlsStateError::BadWindow);
        }
        Ok(())
    }
}

/// Why an [`RlsState`] cannot be resumed from.
#[derive(Debug, Clone, PartialEq, Eq, thiserror::Error)]
pub enum RlsStateError {
    /// A value is NaN or infinite.
    #[error("{0} has a value that is not finite")]
    NotFinite(&'static str),
    /// P is not symmetric.
    #[error("P is not symmetric")]
    NotSymmetric,
    /// P is not positive definite.
    #[error("P is not positive definite")]
    NotPositiveDefinite,
    /// The window has a negative diagonal entry.
    #[error("the excitation window has a negative diagonal entry")]
    BadWindow,
}

/// Recursive least squares over `N` parameters (paper eq. 16–18) with
/// forgetting and guards.
///
/// # Guards
///
/// - **Excitation.** An update is withheld when the regressors seen over a
///   short window do not span every direction of θ: with a constant φ (the
///   motor holding one duty) each update shrinks P along φ but divides it by
///   λ in the other directions, so P would grow without bound ("wind up").
///   The measure ([`UpdateReport::excitation`]) is det C, where C is the
///   windowed information matrix S = Σ μᵏ φφᵀ (μ = 1 − 1/window) scaled to
///   unit diagonal: 1 when the regressors are uncorrelated over the window,
///   0 when they all point one way (for N = 2 it is 1 − ρ², ρ the uncentred
///   correlation of φ₁ and φ₂). It does not depend on the units of φ. An
///   update is also withheld when φᵀPφ, the information the frame carries
///   relative to what is known, is below a floor (φ ≈ 0 carries nothing but
///   would still apply forgetting). Either way the frame counts as
///   [`RlsCounters::skipped_low_excitation`].
/// - **Symmetric, positive definite P.** P is symmetrised after every update
///   (rounding in eq. 18 breaks symmetry) and checked for positive
///   definiteness (a Cholesky factorisation; for N = 2 its closed form); a P that is not finite or not positive definite is reset
///   to P0 ([`RlsCounters::covariance_resets`]), and θ keeps its last
///   finite value.
/// - **Bounded trace.** A trace(P) above the bound scales P down to it
///   ([`RlsCounters::trace_clamps`]): the gain stays bounded even if the
///   excitation guard is off or the data are excited only by noise.
/// - **Reset on command.** [`Rls::reset_covariance`] sets P back to P0.
#[derive(Clone, Copy, PartialEq)]
pub struct Rls<const N: usize> {
    settings: RlsSettings<N>,
    p0: SMatrix<f64, N, N>,
    theta: SVector<f64, N>,
    p: SMatrix<f64, N, N>,
    window: SMatrix<f64, N, N>,
    window_decay: f64,
    trace_bound: f64,
    lifetime_updates: u64,
    counters: RlsCounters,
}

impl<const N: usize> fmt::Debug for Rls<N> {
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        f.debug_struct("Rls")
            .field("theta", &self.theta.as_slice())
            .field("p", &self.p.as_slice())
            .field("counters", &self.counters)
            .finish_non_exhaustive()
    }
}

fn all_finite<const R: usize, const C: usize>(m: &SMatrix<f64, R, C>) -> bool {
    m.iter().all(|v| v.is_finite())
}

/// Whether the symmetric `p` is positive definite (a Cholesky factorisation exists).
fn positive_definite<const N: usize>(p: &SMatrix<f64, N, N>) -> bool {
    if N == 2 {
        let (a, b, d) = (p[(0, 0)], p[(0, 1)], p[(1, 1)]);
        return a > 0.0 && a * d - b * b > 0.0;
    }
    Cholesky::new(*p).is_some()
}

/// det of `s` scaled to unit diagonal, by Cholesky: the product of the
/// squared pivots. 0 for a singular or indefinite `s`.
fn normalised_det<const N: usize>(s: &SMatrix<f64, N, N>) -> f64 {
    if N == 2 {
        // 1 − ρ², without the general path's factorisation
        let (a, b, d) = (s[(0, 0)], s[(0, 1)], s[(1, 1)]);
        if !(a > 0.0 && d > 0.0 && a.is_finite() && d.is_finite()) {
            return 0.0;
        }
        return (1.0 - b * b / (a * d)).clamp(0.0, 1.0);
    }
    let mut scale = SVector::<f64, N>::zeros();
    for i in 0..N {
        let d = s[(i, i)];
        if !(d > 0.0 && d.is_finite()) {
            return 0.0;
        }
        scale[i] = 1.0 / d.sqrt();
    }
    let c = s.component_mul(&(scale * scale.transpose()));
    match Cholesky::new(c) {
        Some(chol) => {
            let l = chol.l_dirty();
            (0..N).map(|i| l[(i, i)] * l[(i, i)]).product::<f64>().min(1.0)
        }
        None => 0.0,
    }
}

impl<const N: usize> Rls<N> {
    /// An estimator at θ0, P0, with an empty excitation window.
    pub fn new(settings: RlsSettings<N>) -> Result<Self, RlsSettingsError> {
        settings.validate()?;
        let p0 = SMatrix::from_diagonal(&settings.p0_diag);
        Ok(Self {
            settings,
            p0,
            theta: settings.theta0,
            p: p0,
            window: SMatrix::zeros(),
            window_decay: 1.0 - 1.0 / settings.excitation_window,
            trace_bound: settings.trace_bound(),
            lifetime_updates: 0,
            counters: RlsCounters::default(),
        })
    }

    /// What [`Rls::update`] would see of a sample, changing nothing: the
    /// a-priori prediction error e = y − φᵀθ̂ and the information φᵀPφ
    /// (Var e = σ²(1 + φᵀPφ)). For a gate that decides before the update.
    pub fn innovation(&self, phi: &SVector<f64, N>, y: f64) -> (f64, f64) {
        (y - phi.dot(&self.theta), phi.dot(&(self.p * phi)))
    }

    /// One sample: regressor φ(t), output y(t). Allocates nothing.
    pub fn update(&mut self, phi: &SVector<f64, N>, y: f64) -> UpdateReport {
        let prediction_error = y - phi.dot(&self.theta);
        let mut report = UpdateReport {
            outcome: Outcome::Updated,
            prediction_error,
            excitation: 0.0,
            information: 0.0,
            covariance_reset: false,
            trace_clamped: false,
        };
        if !(all_finite(phi) && y.is_finite()) {
            self.counters.rejected_non_finite += 1;
            report.outcome = Outcome::RejectedNonFinite;
            report.excitation = normalised_det(&self.window);
            return report;
        }

        self.window = self.window * self.window_decay + phi * phi.transpose();
        report.excitation = normalised_det(&self.window);
        let p_phi = self.p * phi;
        let information = phi.dot(&p_phi);
        report.information = information;
        if report.excitation < self.settings.min_excitation {
            self.counters.skipped_low_excitation += 1;
            report.outcome = Outcome::SkippedLowExcitation;
            return report;
        }
        // a NaN φᵀPφ (P overflowed) is withheld too
        if information.is_nan() || information < self.settings.min_information {
            self.counters.skipped_low_excitation += 1;
            report.outcome = Outcome::SkippedLowInformation;
            return report;
        }

        let lambda = self.settings.forgetting_factor;
        let denominator = lambda + information;
        // eq. 17: L(t) = P(t−1)φ / (λ + φᵀP(t−1)φ)
        let gain = p_phi / denominator;
        // eq. 16: θ(t) = θ(t−1) + L(t)[y − φᵀθ(t−1)]
        let theta = self.theta + gain * prediction_error;
        // eq. 18: P(t) = [P − Pφφᵀ P / (λ + φᵀPφ)] / λ, with Pφφᵀ P / (…) = L (Pφ)ᵀ
        let p = (self.p - gain * p_phi.transpose()) / lambda;
        let mut p = (p + p.transpose()) * 0.5;

        if all_finite(&theta) {
            self.theta = theta;
        }
        if !all_finite(&p) || !positive_definite(&p) {
            p = self.p0;
            self.counters.covariance_resets += 1;
            report.covariance_reset = true;
        }
        let trace = p.trace();
        if trace > self.trace_bound {
            p *= self.trace_bound / trace;
            self.counters.trace_clamps += 1;
            report.trace_clamped = true;
        }
        self.p = p;
        self.counters.updates += 1;
        self.lifetime_updates += 1;
        report
    }

    /// Sets P back to P0 (θ̂ stays): for a change the estimate should follow
    /// at once rather than with the memory 1/(1 − λ).
    pub fn reset_covariance(&mut self) {
        self.p = self.p0;
        self.counters.covariance_resets += 1;
    }

    /// Adds `add` to P's diagonal (θ̂ stays): P ← P + diag(add), for a
    /// change known to move some parameters by up to √add and the others
    /// little or not at all. Where a whole reset to P0 shares the step among
    /// parameters by their prior variances, this puts it where the change
    /// is expected. Counted as a reset; the trace bound holds.
    pub fn reopen(&mut self, add: &SVector<f64, N>) {
        for i in 0..N {
            self.p[(i, i)] += add[i].max(0.0);
        }
        let trace = self.p.trace();
        if trace > self.trace_bound {
            self.p *= self.trace_bound / trace;
            self.counters.trace_clamps += 1;
        }
        self.counters.covariance_resets += 1;
    }

    /// P0 (diagonal).
    pub fn p0_diag(&self) -> SVector<f64, N> {
        self.p0.diagonal()
    }

    /// θ̂.
    pub fn theta(&self) -> &SVector<f64, N> {
        &self.theta
    }

    /// P.
    pub fn covariance(&self) -> &SMatrix<f64, N, N> {
        &self.p
    }

    /// The excitation measure of the current window (see the module docs).
    pub fn excitation(&self) -> f64 {
        normalised_det(&self.window)
    }

    /// The settings it was made with.
    pub fn settings(&self) -> &RlsSettings<N> {
        &self.settings
    }

    /// Guard events and updates since it was made.
    pub fn counters(&self) -> &RlsCounters {
        &self.counters
    }

    /// What [`Rls::restore`] needs to resume.
    pub fn state(&self) -> RlsState<N> {
        RlsState {
            theta: self.theta,
            p: self.p,
            window: self.window,
            lifetime_updates: self.lifetime_updates,
        }
    }

    /// Resumes from `state` (counters are not part of it and stay as they
    /// are). A state that fails a check changes nothing.
    pub fn restore(&mut self, state: &RlsState<N>) -> Result<(), RlsStateError> {
        state.check()?;
        self.theta = state.theta;
        self.p = state.p * 0.5 + state.p.transpose() * 0.5;
        self.window = state.window;
        self.lifetime_updates = state.lifetime_updates;
        Ok(())
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use nalgebra::{Matrix2, Vector2};
    use rand::{Rng, SeedableRng};
    use rand_chacha::ChaCha8Rng;
    use rand_distr::{Distribution, Normal};

    const THETA: Vector2<f64> = Vector2::new(2.2, 0.04);

    fn regressor(rng: &mut ChaCha8Rng) -> Vector2<f64> {
        Vector2::new(rng.random_range(0.5..3.0), rng.random_range(150.0..900.0))
    }

    /// θ̂ of the exponentially weighted batch problem with P0 as prior:
    /// (λᴺP0⁻¹ + Σ λᴺ⁻ᵗφφᵀ)⁻¹ (λᴺP0⁻¹θ0 + Σ λᴺ⁻ᵗφy); eq. 15 for λ = 1 and P0⁻¹ → 0.
    fn weighted_batch(
        data: &[(Vector2<f64>, f64)],
        lambda: f64,
        settings: &RlsSettings<2>,
    ) -> Vector2<f64> {
        let n = data.len() as i32;
        let prior = Matrix2::from_diagonal(&settings.p0_diag.map(|v| 1.0 / v));
        let mut a = prior * lambda.powi(n);
        let mut b = a * settings.theta0;
        for (t, (phi, y)) in data.iter().enumerate() {
            let w = lambda.powi(n - 1 - t as i32);
            a += phi * phi.transpose() * w;
            b += phi * (*y * w);
        }
        a.lu().solve(&b).unwrap()
    }

    fn noisy_data(n: usize, sigma: f64, seed: u64) -> Vec<(Vector2<f64>, f64)> {
        let mut rng = ChaCha8Rng::seed_from_u64(seed);
        let noise = Normal::new(0.0, sigma).unwrap();
        (0..n)
            .map(|_| {
                let phi = regressor(&mut rng);
                (phi, phi.dot(&THETA) + noise.sample(&mut rng))
            })
            .collect()
    }

    #[test]
    fn recovers_theta_from_noise_free_data_to_1e_6() {
        let mut sut = Rls::new(RlsSettings::<2>::default()).unwrap();
        let mut rng = ChaCha8Rng::seed_from_u64(1);
        for _ in 0..50_000 {
            let phi = regressor(&mut rng);
            sut.update(&phi, phi.dot(&THETA));
        }
        let err = sut.theta() - THETA;
        assert!(err.abs().max() < 1e-6, "θ̂ = {:?}", sut.theta());
        assert!(sut.counters().updates > 49_000);
    }

    #[test]
    fn with_lambda_one_equals_batch_least_squares() {
        let settings = RlsSettings { forgetting_factor: 1.0, ..RlsSettings::unguarded() };
        let data = noisy_data(2_000, 0.1, 2);
        let mut sut = Rls::new(settings).unwrap();
        for (phi, y) in &data {
            sut.update(phi, *y);
        }
        let batch = weighted_batch(&data, 1.0, &settings);
        let rel = (sut.theta() - batch).component_div(&batch).abs().max();
        assert!(rel < 1e-9, "rls {:?} batch {:?}", sut.theta(), batch);

        // and with a vague prior, eq. 15 itself
        let vague = RlsSettings { p0_diag: Vector2::new(1e6, 1e2), ..settings };
        let mut sut = Rls::new(vague).unwrap();
        for (phi, y) in &data {
            sut.update(phi, *y);
        }
        let (mut a, mut b) = (Matrix2::zeros(), Vector2::zeros());
        for (phi, y) in &data {
            a += phi * phi.transpose();
            b += phi * *y;
        }
        let eq15 = a.lu().solve(&b).unwrap();
        let rel = (sut.theta() - eq15).component_div(&eq15).abs().max();
        assert!(rel < 1e-6, "rls {:?} eq. 15 {:?}", sut.theta(), eq15);
    }

    #[test]
    fn with_lambda_below_one_equals_exponentially_weighted_batch() {
        let lambda = 0.98;
        let settings = RlsSettings { forgetting_factor: lambda, ..RlsSettings::unguarded() };
        let data = noisy_data(300, 0.2, 3);
        let mut sut = Rls::new(settings).unwrap();
        for (phi, y) in &data {
            sut.update(phi, *y);
        }
        let batch = weighted_batch(&data, lambda, &settings);
        let rel = (sut.theta() - batch).component_div(&batch).abs().max();
        assert!(rel < 1e-9, "rls {:?} batch {:?}", sut.theta(), batch);
    }

    #[test]
    fn steady_state_spread_matches_theory_within_factor_two() {
        // Cov θ̂ ≈ σ² (1 − λ)/(1 + λ) R⁻¹, R = E[φφᵀ], for stationary white noise.
        let (lambda, sigma) = (0.99, 0.1);
        let data = noisy_data(100_000, sigma, 4);
        let mut sut =
            Rls::new(RlsSettings { forgetting_factor: lambda, ..Default::default() }).unwrap();
        let mut estimates = Vec::with_capacity(data.len());
        for (t, (phi, y)) in data.iter().enumerate() {
            sut.update(phi, *y);
            if t >= 2_000 {
                estimates.push(*sut.theta());
            }
        }
        let n = estimates.len() as f64;
        let mean = estimates.iter().sum::<Vector2<f64>>() / n;
        let var =
            estimates.iter().map(|e| (e - mean).component_mul(&(e - mean))).sum::<Vector2<f64>>()
                / n;
        let r = data.iter().map(|(phi, _)| phi * phi.transpose()).sum::<Matrix2<f64>>()
            / data.len() as f64;
        let theory =
            r.try_inverse().unwrap().diagonal() * sigma * sigma * (1.0 - lambda) / (1.0 + lambda);
        for i in 0..2 {
            let ratio = var[i] / theory[i];
            assert!((0.5..2.0).contains(&ratio), "param {i}: var {} theory {}", var[i], theory[i]);
        }
        assert!((mean - THETA).abs().max() < 1e-2);
    }

    #[test]
    fn follows_a_step_in_r_with_time_constant_one_over_one_minus_lambda() {
        // One run's error curve wanders by ~15 % (1/√memory, amplified by the
        // correlation of ī and ω); the mean over runs is λⁿ.
        let lambda = 0.995; // τ = 1/(1 − λ) = 200 frames
        let (runs, after) = (16, 600);
        let mut mean_error = vec![0.0; after + 1];
        for seed in 0..runs {
            let mut sut =
                Rls::new(RlsSettings { forgetting_factor: lambda, ..Default::default() }).unwrap();
            let mut rng = ChaCha8Rng::seed_from_u64(100 + seed);
            for _ in 0..3_000 {
                let phi = regressor(&mut rng);
                sut.update(&phi, phi.dot(&THETA));
            }
            let stepped = Vector2::new(THETA[0] + 1.0, THETA[1]);
            for e in mean_error.iter_mut().skip(1) {
                let phi = regressor(&mut rng);
                sut.update(&phi, phi.dot(&stepped));
                *e += (stepped[0] - sut.theta()[0]) / runs as f64;
            }
        }
        let crossed = mean_error.iter().skip(1).position(|e| *e < (-1.0f64).exp()).unwrap() + 1;
        let tau = 1.0 / (1.0 - lambda);
        let k = crossed as f64;
        assert!((0.9 * tau..1.1 * tau).contains(&k), "1/e after {k} frames, τ = {tau}");
        assert!(mean_error[after] < 0.1);
    }

    #[test]
    fn guards_keep_p_finite_over_a_million_frames_without_excitation() {
        let constant = Vector2::new(1.5, 600.0);
        let mut sut = Rls::new(RlsSettings::<2>::default()).unwrap();
        let mut rng = ChaCha8Rng::seed_from_u64(6);
        for _ in 0..2_000 {
            let phi = regressor(&mut rng);
            sut.update(&phi, phi.dot(&THETA));
        }
        for k in 0..1_000_000u32 {
            // the motor holds one duty, then (last tenth) stands still with φ = 0
            let phi = if k < 900_000 { constant } else { Vector2::zeros() };
            sut.update(&phi, phi.dot(&THETA));
            let p = sut.covariance();
            if k % 1000 == 0 {
                assert!(all_finite(p) && Cholesky::new(*p).is_some(), "frame {k}: P = {p:?}");
                assert!(p.trace() <= sut.settings().trace_bound() * (1.0 + 1e-12));
            }
        }
        assert!(sut.counters().skipped_low_excitation > 990_000, "{:?}", sut.counters());
        assert!(all_finite(sut.theta()));
        let residual = constant.dot(sut.theta()) - constant.dot(&THETA);
        assert!(residual.abs() < 1e-5, "{residual} {:?}", sut.counters());

        assert_eq!(sut.counters().covariance_resets, 0);

        // Without the guards P winds up (λ^-k) until rounding breaks its
        // positive definiteness and the last-resort reset has to step in.
        let mut unguarded = Rls::new(RlsSettings::unguarded()).unwrap();
        for _ in 0..400_000 {
            unguarded.update(&constant, constant.dot(&THETA));
        }
        assert!(unguarded.counters().covariance_resets > 0, "{:?}", unguarded.counters());
    }

    #[test]
    fn trace_clamp_bounds_p_when_excitation_guard_is_off() {
        let mut sut = Rls::new(RlsSettings::<2> {
            min_excitation: 0.0,
            max_trace: Some(50.0),
            ..Default::default()
        })
        .unwrap();
        // P0 has trace 100.01 > 50: the first update clamps.
        let phi = Vector2::new(1.0, 500.0);
        for _ in 0..100_000 {
            sut.update(&phi, 3.0);
            assert!(sut.covariance().trace() <= 50.0 * (1.0 + 1e-12));
        }
        assert!(sut.counters().trace_clamps > 0);
    }

    #[test]
    fn symmetric_after_every_update() {
        let mut sut = Rls::new(RlsSettings::<2>::default()).unwrap();
        let mut rng = ChaCha8Rng::seed_from_u64(7);
        for _ in 0..10_000 {
            let phi = regressor(&mut rng);
            sut.update(&phi, phi.dot(&THETA));
            let p = sut.covariance();
            assert_eq!(p[(0, 1)], p[(1, 0)]);
        }
    }

    #[test]
    fn rejects_non_finite_samples_without_touching_state() {
        let mut sut = Rls::new(RlsSettings::<2>::default()).unwrap();
        let before = sut.state();
        let r = sut.update(&Vector2::new(f64::NAN, 1.0), 1.0);
        assert_eq!(r.outcome, Outcome::RejectedNonFinite);
        let r = sut.update(&Vector2::new(1.0, 1.0), f64::INFINITY);
        assert_eq!(r.outcome, Outcome::RejectedNonFinite);
        assert_eq!(sut.state(), before);
        assert_eq!(sut.counters().rejected_non_finite, 2);
    }

    #[test]
    fn first_sample_is_withheld_for_lack_of_excitation() {
        let mut sut = Rls::new(RlsSettings::<2>::default()).unwrap();
        let r = sut.update(&Vector2::new(1.0, 500.0), 22.0);
        assert_eq!(r.outcome, Outcome::SkippedLowExcitation);
        let r = sut.update(&Vector2::new(2.0, 300.0), 16.4);
        assert_eq!(r.outcome, Outcome::Updated);
        assert!(r.excitation > 0.0 && r.excitation <= 1.0);
    }

    #[test]
    fn excitation_measure_is_one_minus_rho_squared_and_unit_free() {
        let mut s = Matrix2::new(4.0, 1.0, 1.0, 1.0);
        let rho2 = 1.0 / 4.0;
        assert!((normalised_det(&s) - (1.0 - rho2)).abs() < 1e-12);
        s[(1, 1)] *= 1e6;
        s[(0, 1)] *= 1e3;
        s[(1, 0)] *= 1e3;
        assert!((normalised_det(&s) - (1.0 - rho2)).abs() < 1e-12);
        assert_eq!(normalised_det(&Matrix2::zeros()), 0.0);
        // the general (Cholesky) path agrees on a block-diagonal 3 × 3
        let s3 = nalgebra::Matrix3::new(4.0, 1.0, 0.0, 1.0, 1.0, 0.0, 0.0, 0.0, 9.0);
        assert!((normalised_det(&s3) - (1.0 - rho2)).abs() < 1e-12);
    }

    #[test]
    fn reset_covariance_restores_p0_and_counts() {
        let mut sut = Rls::new(RlsSettings::<2>::default()).unwrap();
        let mut rng = ChaCha8Rng::seed_from_u64(8);
        for _ in 0..100 {
            let phi = regressor(&mut rng);
            sut.update(&phi, phi.dot(&THETA));
        }
        sut.reset_covariance();
        assert_eq!(*sut.covariance(), Matrix2::from_diagonal(&Vector2::new(100.0, 0.01)));
        assert_eq!(sut.counters().covariance_resets, 1);
    }

    #[test]
    fn restore_rejects_indefinite_p_and_keeps_state() {
        let mut sut = Rls::new(RlsSettings::<2>::default()).unwrap();
        let before = sut.state();
        let mut bad = before;
        bad.p = Matrix2::new(1.0, 2.0, 2.0, 1.0);
        assert_eq!(sut.restore(&bad), Err(RlsStateError::NotPositiveDefinite));
        bad.p = Matrix2::new(1.0, 0.5, 0.0, 1.0);
        assert_eq!(sut.restore(&bad), Err(RlsStateError::NotSymmetric));
        // found by fuzzing: (P + Pᵀ) overflowed to ∞ for entries near f64::MAX
        bad.p = Matrix2::new(1e308, 0.0, 0.0, 1e-2);
        assert!(sut.restore(&bad).is_ok());
        assert!(sut.state().p.iter().all(|v| v.is_finite()));
        assert_eq!(sut.restore(&before), Ok(()));
        assert_eq!(sut.state(), before);
    }

    #[test]
    fn settings_reject_bad_values() {
        let d = RlsSettings::<2>::default();
        for bad in [
            RlsSettings { forgetting_factor: 1.5, ..d },
            RlsSettings { forgetting_factor: 0.0, ..d },
            RlsSettings { p0_diag: Vector2::new(1.0, -1.0), ..d },
            RlsSettings { min_excitation: f64::NAN, ..d },
            RlsSettings { excitation_window: 0.5, ..d },
            RlsSettings { max_trace: Some(0.0), ..d },
        ] {
            assert!(Rls::new(bad).is_err(), "{bad:?}");
        }
        let e = Rls::new(RlsSettings { forgetting_factor: 2.0, ..d }).unwrap_err().to_string();
        assert!(e.contains("0.9999"), "{e}");
    }

    #[test]
    fn works_for_other_parameter_counts() {
        let theta = SVector::<f64, 3>::new(1.0, -2.0, 0.5);
        let settings = RlsSettings::<3> { p0_diag: SVector::repeat(100.0), ..Default::default() };
        let mut sut = Rls::new(settings).unwrap();
        let mut rng = ChaCha8Rng::seed_from_u64(9);
        for _ in 0..20_000 {
            let phi = SVector::<f64, 3>::from_fn(|_, _| rng.random_range(-1.0..1.0));
            sut.update(&phi, phi.dot(&theta));
        }
        assert!((sut.theta() - theta).abs().max() < 1e-6);
    }
}
