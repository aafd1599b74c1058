//! Allocation-free formatting of CSV fields into a reused byte buffer.
//!
//! [`push_fixed`] writes the bytes of `format!("{v:.d$}")` by integer
//! arithmetic: the exact value of the binary float, rounded half to even
//! at `d` decimals, as std does, at a tenth of std's cost. The diagnosis
//! log formats some 20 numbers a row with it (on its writer thread).

use std::io::Write;

use shared::{CLASS_NONE, CLASS_UNKNOWN};

/// A class as the CSV files write it: its number, `unknown` or `none`.
pub fn class_label(class: i32) -> ClassLabel {
    ClassLabel(class)
}

/// [`class_label`]'s `Display`.
#[derive(Debug, Clone, Copy)]
pub struct ClassLabel(i32);

impl core::fmt::Display for ClassLabel {
    fn fmt(&self, f: &mut core::fmt::Formatter<'_>) -> core::fmt::Result {
        match self.0 {
            CLASS_UNKNOWN => f.write_str("unknown"),
            CLASS_NONE => f.write_str("none"),
            c => write!(f, "{c}"),
        }
    }
}

/// [`class_label`] appended to `buf`, the same bytes as its `Display`.
pub fn push_class(buf: &mut Vec<u8>, class: i32) {
    match class {
        CLASS_UNKNOWN => buf.extend_from_slice(b"unknown"),
        CLASS_NONE => buf.extend_from_slice(b"none"),
        c => buf.extend_from_slice(itoa::Buffer::new().format(c).as_bytes()),
    }
}

/// An integer, as `{}` writes it.
pub fn push_int(buf: &mut Vec<u8>, v: impl itoa::Integer) {
    buf.extend_from_slice(itoa::Buffer::new().format(v).as_bytes());
}

/// A probability: 6 decimals from 1e-4 up, else 3 significant digits in
/// scientific notation (so 1e-30 does not print as 0.000000).
pub fn push_prob(buf: &mut Vec<u8>, p: f64) {
    if p == 0.0 || p >= 1e-4 {
        push_fixed(buf, p, 6);
    } else {
        // Writing into a Vec<u8> cannot fail.
        let _ = write!(buf, "{p:.3e}");
    }
}

/// A squared Mahalanobis distance: 4 decimals below 1e6, else scientific.
pub fn push_r2(buf: &mut Vec<u8>, r2: f64) {
    if r2 < 1e6 {
        push_fixed(buf, r2, 4);
    } else {
        let _ = write!(buf, "{r2:.4e}");
    }
}

/// Most decimals [`push_fixed`] takes.
pub const MAX_DECIMALS: usize = 9;

const POW10: [u64; MAX_DECIMALS + 1] =
    [1, 10, 100, 1_000, 10_000, 100_000, 1_000_000, 10_000_000, 100_000_000, 1_000_000_000];

/// `v` with `decimals` (≤ [`MAX_DECIMALS`]) decimals: the bytes of
/// `write!(buf, "{v:.decimals$}")`. Values whose scaled magnitude passes
/// 2⁶⁴, NaN and the infinities go through std.
pub fn push_fixed(buf: &mut Vec<u8>, v: f64, decimals: usize) {
    let Some(n) = scaled(v, decimals) else {
        let _ = write!(buf, "{v:.decimals$}");
        return;
    };
    if v.is_sign_negative() {
        // std keeps the sign of a negative value that rounds to zero, and of -0.0
        buf.push(b'-');
    }
    let p = POW10[decimals];
    push_int(buf, n / p);
    if decimals > 0 {
        let mut frac = n % p;
        let mut digits = [b'0'; MAX_DECIMALS];
        for d in digits[..decimals].iter_mut().rev() {
            *d = b'0' + (frac % 10) as u8;
            frac /= 10;
        }
        buf.push(b'.');
        buf.extend_from_slice(&digits[..decimals]);
    }
}

/// |v| × 10^decimals rounded half to even, exactly; `None` if it is not
/// finite or does not fit a u64.
fn scaled(v: f64, decimals: usize) -> Option<u64> {
    if !v.is_finite() || decimals > MAX_DECIMALS {
        return None;
    }
    let bits = v.to_bits();
    let biased = ((bits >> 52) & 0x7ff) as i32;
    let fraction = bits & ((1 << 52) - 1);
    // |v| = m · 2^e exactly
    let (m, e) = if biased == 0 { (fraction, -1074) } else { (fraction | 1 << 52, biased - 1075) };
    // < 2^53 · 10^9 < 2^83
    let x = u128::from(m) * u128::from(POW10[decimals]);
    let n = if e >= 0 {
        if e > 40 {
            return None;
        }
        x << e
    } else {
        let s = e.unsigned_abs();
        if s >= 128 {
            // x < 2^83, less than half of 2^s: rounds to 0
            0
        } else {
            let q = x >> s;
            let r = x & ((1u128 << s) - 1);
            let half = 1u128 << (s - 1);
            if r > half || (r == half && q & 1 == 1) { q + 1 } else { q }
        }
    };
    u64::try_from(n).ok()
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn formats_small_probabilities_readably() {
        let mut buf = Vec::new();
        for p in [1.0, 0.25, 1e-30, 0.0] {
            push_prob(&mut buf, p);
            buf.push(b',');
        }
        assert_eq!(String::from_utf8(buf).unwrap(), "1.000000,0.250000,1.000e-30,0.000000,");
        assert_eq!(class_label(-1).to_string(), "unknown");
        assert_eq!(class_label(-2).to_string(), "none");
        assert_eq!(class_label(3).to_string(), "3");
        for c in [-2, -1, 0, 7, 123] {
            let mut buf = Vec::new();
            push_class(&mut buf, c);
            assert_eq!(String::from_utf8(buf).unwrap(), class_label(c).to_string());
        }
    }

    fn std_fixed(v: f64, d: usize) -> String {
        format!("{v:.d$}")
    }

    fn ours(v: f64, d: usize) -> String {
        let mut buf = Vec::new();
        push_fixed(&mut buf, v, d);
        String::from_utf8(buf).unwrap()
    }

    #[test]
    fn fixed_is_std_on_ties_signs_and_edges() {
        let values = [
            0.0,
            -0.0,
            0.5,
            1.5,
            2.5,
            -2.5,
            0.25,
            0.75,
            1.125,
            0.0005,
            -0.0000004,
            2.1819,
            0.02950000,
            f64::MIN_POSITIVE,
            5e-324,
            -5e-324,
            1e-5,
            999_999.999_95,
            1.8446744073709552e19,
            1.8446744073709552e10,
            1e15,
            4503599627370497.5,
            9_007_199_254_740_993.0,
            f64::MAX,
            f64::NAN,
            f64::INFINITY,
            f64::NEG_INFINITY,
        ];
        for v in values {
            for d in 0..=MAX_DECIMALS {
                assert_eq!(ours(v, d), std_fixed(v, d), "{v:e} at {d} decimals");
            }
        }
        // every tie k/2^j at the decimals where it is one
        for j in 1..12 {
            for k in 0..3000u64 {
                let v = (2 * k + 1) as f64 / f64::from(1u32 << j);
                for d in 0..=MAX_DECIMALS {
                    assert_eq!(ours(v, d), std_fixed(v, d), "{v:e} at {d} decimals");
                    assert_eq!(ours(-v, d), std_fixed(-v, d), "{:e} at {d} decimals", -v);
                }
            }
        }
    }

    proptest::proptest! {
        #![proptest_config(proptest::prelude::ProptestConfig::with_cases(20_000))]

        #[test]
        fn fixed_is_std_for_any_bits(bits in proptest::num::u64::ANY, d in 0..=MAX_DECIMALS) {
            let v = f64::from_bits(bits);
            proptest::prop_assert_eq!(ours(v, d), std_fixed(v, d));
        }

        #[test]
        fn fixed_is_std_in_the_logs_ranges(v in -1e7f64..1e7, d in 0..=MAX_DECIMALS) {
            proptest::prop_assert_eq!(ours(v, d), std_fixed(v, d));
        }

        #[test]
        fn fixed_is_std_near_zero(v in -1e-3f64..1e-3, d in 0..=MAX_DECIMALS) {
            proptest::prop_assert_eq!(ours(v, d), std_fixed(v, d));
        }

        #[test]
        fn prob_and_r2_are_std(p in proptest::num::f64::ANY) {
            let mut buf = Vec::new();
            push_prob(&mut buf, p);
            let want = if p == 0.0 || p >= 1e-4 { format!("{p:.6}") } else { format!("{p:.3e}") };
            proptest::prop_assert_eq!(String::from_utf8(buf).unwrap(), want);
            let mut buf = Vec::new();
            push_r2(&mut buf, p);
            let want = if p < 1e6 { format!("{p:.4}") } else { format!("{p:.4e}") };
            proptest::prop_assert_eq!(String::from_utf8(buf).unwrap(), want);
        }
    }
}
