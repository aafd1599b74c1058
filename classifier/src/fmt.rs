//! Allocation-free formatting of CSV fields into a reused byte buffer.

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

/// A probability: 6 decimals from 1e-4 up, else 3 significant digits in
/// scientific notation (so 1e-30 does not print as 0.000000).
pub fn push_prob(buf: &mut Vec<u8>, p: f64) {
    // Writing into a Vec<u8> cannot fail.
    let _ = if p == 0.0 || p >= 1e-4 { write!(buf, "{p:.6}") } else { write!(buf, "{p:.3e}") };
}

/// A squared Mahalanobis distance: 4 decimals below 1e6, else scientific.
pub fn push_r2(buf: &mut Vec<u8>, r2: f64) {
    let _ = if r2 < 1e6 { write!(buf, "{r2:.4}") } else { write!(buf, "{r2:.4e}") };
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
    }
}
