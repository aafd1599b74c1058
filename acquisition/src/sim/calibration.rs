//! Checking the `paper` profile against Table 4 (SPEC §5): the
//! exponentially weighted least-squares estimate of θ = [R, K_E] computed
//! from decoded frames, and its steady-state statistics.
//!
//! [`Ewls`] is the batch solution θ_n = (Σ λ^{n−k} φ_k φ_kᵀ)⁻¹ Σ λ^{n−k} φ_k y_k
//! (paper eq. 15 with forgetting), kept as running sums: the reference the
//! recursive form (eq. 16–18) converges to, without its initial covariance.

use shared::{FrameDecoder, Scaling};

use super::board::Board;
use super::profile::Profile;
use super::scenario::Scenario;

/// Default pwm below which a frame carries no information (SPEC §3).
pub const PWM_MIN: f64 = 0.05;

/// Exponentially weighted least squares of y = R ī + K_E ω.
#[derive(Debug, Clone, Copy)]
pub struct Ewls {
    lambda: f64,
    a: [[f64; 2]; 2],
    b: [f64; 2],
    n: u64,
}

impl Ewls {
    /// Empty sums with forgetting factor `lambda`.
    pub fn new(lambda: f64) -> Self {
        Self { lambda, a: [[0.0; 2]; 2], b: [0.0; 2], n: 0 }
    }

    /// Adds one observation φ = [ī, ω], y = v̄.
    pub fn add(&mut self, phi: [f64; 2], y: f64) {
        let l = self.lambda;
        for i in 0..2 {
            for j in 0..2 {
                self.a[i][j] = l * self.a[i][j] + phi[i] * phi[j];
            }
            self.b[i] = l * self.b[i] + phi[i] * y;
        }
        self.n += 1;
    }

    /// Adds a frame in physical units: ī = i_b / pwm (eq. 4), v̄ = pwm · V_supply.
    /// Frames under [`PWM_MIN`] are left out. Returns whether it was used.
    pub fn add_frame(&mut self, ib_a: f64, pwm: f64, rpm: f64, v_supply: f64) -> bool {
        if pwm < PWM_MIN {
            return false;
        }
        self.add([ib_a / pwm, rpm], pwm * v_supply);
        true
    }

    /// θ = [R, K_E], once the sums are invertible.
    pub fn theta(&self) -> Option<[f64; 2]> {
        let [[a, b], [c, d]] = self.a;
        let det = a * d - b * c;
        if self.n < 2 || det.abs() <= 1e-12 * (a * d).abs() {
            return None;
        }
        Some([(d * self.b[0] - b * self.b[1]) / det, (a * self.b[1] - c * self.b[0]) / det])
    }
}

/// Mean and variance of a series.
#[derive(Debug, Clone, Copy, Default, PartialEq)]
pub struct Stats {
    /// Samples.
    pub n: u64,
    /// Mean.
    pub mean: f64,
    /// Variance (population).
    pub var: f64,
}

/// Running mean and variance (Welford).
#[derive(Debug, Clone, Copy, Default)]
pub struct Welford {
    n: u64,
    mean: f64,
    m2: f64,
}

impl Welford {
    /// Adds a sample.
    pub fn add(&mut self, x: f64) {
        self.n += 1;
        let d = x - self.mean;
        self.mean += d / self.n as f64;
        self.m2 += d * (x - self.mean);
    }

    /// The statistics so far.
    pub fn stats(&self) -> Stats {
        Stats {
            n: self.n,
            mean: self.mean,
            var: if self.n > 0 { self.m2 / self.n as f64 } else { 0.0 },
        }
    }
}

/// Steady-state statistics of R̂ and K̂_E for one class.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct ClassStats {
    /// The class.
    pub class: u32,
    /// R̂ (Ω).
    pub r: Stats,
    /// K̂_E (V/rpm).
    pub ke: Stats,
}

/// Accumulates the EWLS estimate over decoded frames and its statistics
/// from `steady_from_s` on.
#[derive(Debug, Clone)]
pub struct SteadyState {
    ewls: Ewls,
    scaling: Scaling,
    v_supply: f64,
    steady_from_frame: u64,
    frames: u64,
    r: Welford,
    ke: Welford,
}

impl SteadyState {
    /// λ = `lambda`, V_supply = `v_supply`, statistics from frame `steady_from_frame`.
    pub fn new(lambda: f64, v_supply: f64, steady_from_frame: u64) -> Self {
        Self {
            ewls: Ewls::new(lambda),
            scaling: Scaling::default(),
            v_supply,
            steady_from_frame,
            frames: 0,
            r: Welford::default(),
            ke: Welford::default(),
        }
    }

    /// Adds one decoded frame.
    pub fn add(&mut self, raw: &shared::RawFrame) {
        let s = self.scaling.to_physical(raw);
        self.ewls.add_frame(s.ib_a, s.pwm, s.rpm, self.v_supply);
        if self.frames >= self.steady_from_frame
            && let Some([r, ke]) = self.ewls.theta()
        {
            self.r.add(r);
            self.ke.add(ke);
        }
        self.frames += 1;
    }

    /// Frames added.
    pub fn frames(&self) -> u64 {
        self.frames
    }

    /// The statistics of `class`.
    pub fn stats(&self, class: u32) -> ClassStats {
        ClassStats { class, r: self.r.stats(), ke: self.ke.stats() }
    }
}

/// Runs `class` for `seconds` of motor time on `profile` in-process (board →
/// bytes → decoder → EWLS), statistics from `steady_from_s`.
pub fn run_class(
    profile: &Profile,
    class: u32,
    seconds: f64,
    steady_from_s: f64,
    seed: u64,
) -> ClassStats {
    let mut board = Board::new(profile.clone(), Scenario::constant(class, seconds), seed, 20);
    let steady_from = (steady_from_s / board.period_s()) as u64;
    let mut ss = SteadyState::new(0.9999, profile.supply_v, steady_from);
    ss.scaling = profile.scaling;
    let mut dec = FrameDecoder::new();
    while let Some(f) = board.next_frame() {
        dec.feed(&f.bytes, |_, raw| ss.add(&raw));
    }
    ss.stats(class)
}

/// Table 4 of the paper (SPEC §4): per class, mean R (Ω) and variance (Ω²).
pub use shared::paper::TABLE4_R as TABLE_4;

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn ewls_recovers_exact_parameters() {
        let mut sut = Ewls::new(0.9999);
        for k in 0..100 {
            let i = 1.0 + 0.3 * ((k * 7 % 11) as f64);
            let w = 300.0 + 5.0 * ((k * 3 % 13) as f64);
            sut.add([i, w], 2.2 * i + 0.03 * w);
        }
        let [r, ke] = sut.theta().unwrap();
        assert!((r - 2.2).abs() < 1e-9 && (ke - 0.03).abs() < 1e-11, "{r} {ke}");
    }
}
