//! The χ² distribution's quantile, for the bound past which an estimate is
//! an unknown fault: with x ~ N(μ, Σ) of d features, r² ~ χ²(d).

/// Regularised lower incomplete gamma P(a, x) (Numerical Recipes §6.2:
/// series below a + 1, Lentz's continued fraction above).
fn gamma_p(a: f64, x: f64) -> f64 {
    if x <= 0.0 {
        return 0.0;
    }
    let ln_prefactor = a * x.ln() - x - libm::lgamma(a);
    if x < a + 1.0 {
        let (mut ap, mut del) = (a, 1.0 / a);
        let mut sum = del;
        for _ in 0..1000 {
            ap += 1.0;
            del *= x / ap;
            sum += del;
            if del.abs() < sum.abs() * 1e-16 {
                break;
            }
        }
        (sum.ln() + ln_prefactor).exp()
    } else {
        const TINY: f64 = 1e-300;
        let mut b = x + 1.0 - a;
        let mut c = 1.0 / TINY;
        let mut d = 1.0 / b;
        let mut h = d;
        for i in 1..1000 {
            let an = -(i as f64) * (i as f64 - a);
            b += 2.0;
            d = an * d + b;
            if d.abs() < TINY {
                d = TINY;
            }
            c = b + an / c;
            if c.abs() < TINY {
                c = TINY;
            }
            d = 1.0 / d;
            let del = d * c;
            h *= del;
            if (del - 1.0).abs() < 1e-16 {
                break;
            }
        }
        1.0 - (h.ln() + ln_prefactor).exp()
    }
}

/// CDF of χ²(dof) at x.
pub fn chi2_cdf(x: f64, dof: u32) -> f64 {
    gamma_p(dof as f64 / 2.0, x / 2.0)
}

/// The p-quantile of χ²(dof): the x with P(χ² ≤ x) = p. `p` in (0, 1),
/// `dof` ≥ 1; returns +∞ for p ≥ 1 and 0 for p ≤ 0.
///
/// For p = 0.999: 10.828 at 1 degree of freedom, 13.816 at 2.
pub fn chi2_quantile(p: f64, dof: u32) -> f64 {
    if p.is_nan() {
        return f64::NAN;
    }
    if p >= 1.0 {
        return f64::INFINITY;
    }
    if p <= 0.0 || dof == 0 {
        return 0.0;
    }
    if dof == 2 {
        // closed form: CDF = 1 − e^(−x/2)
        return -2.0 * (-p).ln_1p();
    }
    let (mut lo, mut hi) = (0.0_f64, dof as f64 + 10.0);
    while chi2_cdf(hi, dof) < p {
        hi *= 2.0;
    }
    for _ in 0..200 {
        let mid = 0.5 * (lo + hi);
        if chi2_cdf(mid, dof) < p {
            lo = mid;
        } else {
            hi = mid;
        }
        if hi - lo <= 1e-13 * hi {
            break;
        }
    }
    0.5 * (lo + hi)
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn matches_tabulated_quantiles() {
        // Abramowitz & Stegun table 26.8 / any χ² table.
        for (p, dof, want) in [
            (0.999, 1, 10.827_566),
            (0.999, 2, 13.815_511),
            (0.99, 1, 6.634_897),
            (0.95, 3, 7.814_728),
            (0.5, 4, 3.356_694),
        ] {
            let got = chi2_quantile(p, dof);
            assert!((got - want).abs() < 1e-5, "p={p} dof={dof}: {got} vs {want}");
        }
    }

    #[test]
    fn cdf_inverts_quantile() {
        for dof in 1..=4 {
            for p in [0.1, 0.5, 0.9, 0.999, 0.999_999] {
                let x = chi2_quantile(p, dof);
                assert!((chi2_cdf(x, dof) - p).abs() < 1e-10, "dof {dof} p {p}");
            }
        }
    }

    #[test]
    fn edges() {
        assert_eq!(chi2_quantile(1.0, 1), f64::INFINITY);
        assert_eq!(chi2_quantile(0.0, 1), 0.0);
    }
}
