//! What the frame's checks cannot see, and how often that happens on a
//! given line.
//!
//! A data frame (SPEC §2) is rejected if SOT, EOT, the 8-bit sum or a
//! code's range fails. Some corruptions pass all four: the sum of bytes
//! 1–8 mod 256 is blind to two flips of the same bit position in two bytes
//! in opposite directions (+2ᵇ − 2ᵇ), to a flip in a data byte matched by
//! the same flip in the checksum byte, and to two flips of bit 7 in either
//! direction (±128 ± 128 ≡ 0). The range check catches a flip in bits 2–7
//! of a code's high byte (bytes 1, 3, 5); a flip in SOT or EOT is seen.
//! So of a frame's 88 bits, 34 cannot change unseen, and 54 can, in
//! cancelling combinations.
//!
//! With independent bit errors at rate p, [`escape_probability`] is the
//! chance that a frame is altered and still passes every check (each
//! usable bit's flip direction taken as even odds: a 0 becomes 1 as often
//! as the reverse). The leading term is ≈ 88.5 p² (≈ 2.3 % of the frames
//! with two flips): 9·10⁻⁵ per frame at p = 10⁻³, 4·10⁻³ at p = 10⁻².
//!
//! The rate of *detected* errors shows p: a frame fails with probability
//! 1 − (1 − p)⁸⁸ ([`ber_from_frame_errors`] inverts it). [`LineQuality`]
//! follows that rate over the link health reports and turns it into the
//! rate of undetected frames.

use crate::messages::LinkHealth;
use crate::protocol::FRAME_LEN;

/// Bits of one data frame on the wire (data bits; start and stop bits are
/// framing and a flip there is a framing error, seen).
pub const FRAME_BITS: u32 = 8 * FRAME_LEN as u32;

/// Bits that a flip cannot change unseen: SOT and EOT (8 each) and bits
/// 2–7 of the three codes' high bytes (6 each).
pub const SEEN_BITS: u32 = 8 + 8 + 3 * 6;

/// Usable bits of each byte that the checksum covers (bytes 1–9): a flip
/// of one of these is seen only through the sum.
const BLIND_MASKS: [u8; 9] = [0x03, 0xFF, 0x03, 0xFF, 0x03, 0xFF, 0xFF, 0xFF, 0xFF];

/// The chance that a frame with independent bit errors at rate `p` is
/// altered and passes every check of the protocol (module docs). 0 for
/// p ≤ 0; allocates nothing (a 256-state distribution on the stack).
///
/// The state is the checksum's syndrome (Σ Δ bytes 1–8 − Δ byte 9) mod 256;
/// each usable bit moves it by ±2ᵇ with probability p/2 each. A frame
/// passes when no seen bit flipped and the syndrome is 0; minus the frame
/// with no flip at all.
pub fn escape_probability(p: f64) -> f64 {
    if p.is_nan() || p <= 0.0 {
        return 0.0;
    }
    let p = p.min(0.5);
    let mut dist = [0.0f64; 256];
    dist[0] = 1.0;
    let mut next = [0.0f64; 256];
    for mask in BLIND_MASKS {
        for b in 0..8 {
            if mask & (1 << b) == 0 {
                continue;
            }
            let step = 1usize << b;
            for (s, n) in next.iter_mut().enumerate() {
                *n = (1.0 - p) * dist[s]
                    + 0.5 * p * (dist[(s + 256 - step) % 256] + dist[(s + step) % 256]);
            }
            dist = next;
        }
    }
    let usable = f64::from(FRAME_BITS - SEEN_BITS);
    let clean = (1.0 - p).powf(usable);
    ((dist[0] - clean) * (1.0 - p).powi(SEEN_BITS as i32)).max(0.0)
}

/// The bit-error rate that makes a share `fer` of frames fail:
/// p = 1 − (1 − fer)^(1/88) (the few that escape left out).
pub fn ber_from_frame_errors(fer: f64) -> f64 {
    if fer.is_nan() || fer <= 0.0 {
        return 0.0;
    }
    1.0 - (1.0 - fer.min(1.0 - 1e-12)).powf(1.0 / f64::from(FRAME_BITS))
}

/// How [`LineQuality`] weighs the reports.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct LineQualitySettings {
    /// Time constant of the rates, in frames the board sent: the estimate
    /// follows a change of the line within about this many frames. By
    /// default, 3000 (60 s at 20 ms). Counted in frames, not seconds, so a
    /// fast run (frames as fast as the pipeline takes them) weighs them alike.
    pub window_frames: f64,
    /// Error-free frames assumed before the first report: a start-up with
    /// few frames is not called bad on the first errors. By default, 500
    /// (10 s at 20 ms).
    pub prior_frames: f64,
}

impl Default for LineQualitySettings {
    fn default() -> Self {
        Self { window_frames: 3000.0, prior_frames: 500.0 }
    }
}

/// The line's bit-error rate and undetected-frame rate, from the detected
/// errors in acquisition's link health reports: exponentially weighted
/// sums of the frames the board sent (bytes / 11) and of those that did not
/// decode (sent − good).
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct LineQuality {
    s: LineQualitySettings,
    sent: f64,
    failed: f64,
    last: Option<(u64, u64)>,
    ber: f64,
    undetected: f64,
}

impl LineQuality {
    /// No report yet: the prior of clean frames.
    pub fn new(s: LineQualitySettings) -> Self {
        Self { s, sent: s.prior_frames, failed: 0.0, last: None, ber: 0.0, undetected: 0.0 }
    }

    /// Takes one link health report. Counters that went back (acquisition
    /// restarted) start a new baseline.
    pub fn on_link(&mut self, h: &LinkHealth) {
        let now = (h.bytes, h.frames_good);
        let Some((bytes0, good0)) = self.last.replace(now) else { return };
        if h.bytes < bytes0 || h.frames_good < good0 {
            return;
        }
        let sent = (h.bytes - bytes0) as f64 / FRAME_LEN as f64;
        let failed = (sent - (h.frames_good - good0) as f64).max(0.0);
        let keep = (-sent / self.s.window_frames).exp();
        self.sent = self.sent * keep + sent;
        self.failed = self.failed * keep + failed;
        let fer = if self.sent > 0.0 { self.failed / self.sent } else { 0.0 };
        self.ber = ber_from_frame_errors(fer);
        self.undetected = escape_probability(self.ber);
    }

    /// Estimated bit-error rate.
    pub fn ber(&self) -> f64 {
        self.ber
    }

    /// Estimated frames per frame sent that are altered yet pass every check.
    pub fn undetected_per_frame(&self) -> f64 {
        self.undetected
    }
}

impl Default for LineQuality {
    fn default() -> Self {
        Self::new(LineQualitySettings::default())
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::protocol::RawFrame;

    /// Monte Carlo over random valid frames: the share of altered frames
    /// that still decode.
    fn simulated_escape(p: f64, frames: u32, seed: u64) -> f64 {
        let mut x = seed;
        let mut rnd = move || {
            // xorshift64*: good enough for a bit-flip count
            x ^= x >> 12;
            x ^= x << 25;
            x ^= x >> 27;
            (x.wrapping_mul(0x2545_F491_4F6C_DD1D) >> 11) as f64 / (1u64 << 53) as f64
        };
        let mut escaped = 0u32;
        for _ in 0..frames {
            let raw = RawFrame {
                ph1: (rnd() * 1024.0) as u16,
                ph2: (rnd() * 1024.0) as u16,
                ib: (rnd() * 1024.0) as u16,
                pwm: (rnd() * 256.0) as u8,
                rpm: (rnd() * 256.0) as u8,
            };
            let good = raw.encode();
            let mut b = good;
            for byte in &mut b {
                for bit in 0..8 {
                    if rnd() < p {
                        *byte ^= 1 << bit;
                    }
                }
            }
            if b != good && RawFrame::decode(&b).is_ok() {
                escaped += 1;
            }
        }
        f64::from(escaped) / f64::from(frames)
    }

    #[test]
    fn the_escape_probability_matches_flipping_bits_of_real_frames() {
        for (p, frames) in [(1e-2, 400_000), (3e-2, 200_000)] {
            let model = escape_probability(p);
            let mc = simulated_escape(p, frames, 7);
            assert!((mc - model).abs() < 0.15 * model, "p = {p}: model {model:e}, frames {mc:e}");
        }
        // the leading term 88.5 p² (1 − p)⁸⁶ at small p
        let p: f64 = 1e-4;
        let lead = 88.5 * p * p * (1.0 - p).powi(86);
        assert!((escape_probability(p) - lead).abs() < 0.05 * lead);
        assert_eq!(escape_probability(0.0), 0.0);
    }

    #[test]
    fn the_frame_error_rate_inverts_to_the_bit_error_rate() {
        for p in [1e-4, 1e-3, 1e-2] {
            let fer = 1.0 - (1.0f64 - p).powi(88);
            assert!((ber_from_frame_errors(fer) - p).abs() < 1e-9);
        }
        assert_eq!(ber_from_frame_errors(0.0), 0.0);
    }

    fn report(t_s: u64, sent: u64, good: u64) -> LinkHealth {
        LinkHealth {
            t_ns: t_s * 1_000_000_000,
            bytes: sent * FRAME_LEN as u64,
            frames_good: good,
            ..LinkHealth::default()
        }
    }

    #[test]
    fn line_quality_follows_the_detected_errors_and_recovers() {
        let mut sut = LineQuality::default();
        sut.on_link(&report(0, 0, 0));
        // BER 1e-2: 58.7 % of frames fail
        let fer = 1.0 - 0.99f64.powi(88);
        let (mut sent, mut good) = (0u64, 0u64);
        for t in 1..=300 {
            sent += 50;
            good += (50.0 * (1.0 - fer)).round() as u64;
            sut.on_link(&report(t, sent, good));
        }
        assert!((sut.ber() - 1e-2).abs() < 1e-3, "{}", sut.ber());
        assert!(sut.undetected_per_frame() > 3e-3);
        // a clean line for five windows
        for t in 301..=600 {
            sent += 50;
            good += 50;
            sut.on_link(&report(t, sent, good));
        }
        assert!(sut.ber() < 1e-4 && sut.undetected_per_frame() < 1e-6, "{}", sut.ber());
        // a restart of acquisition (counters back to 0) is a new baseline
        sut.on_link(&report(601, 10, 10));
        sut.on_link(&report(602, 60, 60));
        assert!(sut.ber() < 1e-4);
    }

    #[test]
    fn the_prior_keeps_a_few_early_errors_from_calling_the_line_bad() {
        let mut sut = LineQuality::default();
        sut.on_link(&report(0, 0, 0));
        sut.on_link(&report(1, 50, 40));
        // 10 of 50 failed would be p = 2.5e-3 alone; with the prior, far less
        assert!(sut.ber() < 5e-4, "{}", sut.ber());
    }
}
