//! What the line does to the board's frames: the link faults of a scenario
//! (bit errors at a rate, dropped or inserted bytes, silence, disconnect,
//! and corruptions the checksum cannot see).
//! Its randomness is its own stream, so the motor's frames are the same
//! with or without link faults.

use rand::{Rng, SeedableRng};
use rand_chacha::ChaCha8Rng;
use shared::{FRAME_LEN, link_fault};

use super::scenario::{LinkFault, LinkFaultKind, Scenario};

/// Longest impaired frame: 11 bytes plus the most a fault inserts.
pub const MAX_IMPAIRED: usize = FRAME_LEN + 32;

/// Bit positions that may change in each of bytes 1–8 with every code
/// still ≤ 1023: in the high bytes of the codes (1, 3, 5) only bits 0 and 1.
const FREE_BITS: [u8; 8] = [0x03, 0xFF, 0x03, 0xFF, 0x03, 0xFF, 0xFF, 0xFF];

/// Every corruption of bytes 1–8 of `frame` that keeps the checksum and the
/// code range, as (byte i, byte j, bit b) with i < j, each once: bit b
/// flipped in both bytes, 0→1 in one and 1→0 in the other (the sum is
/// unchanged), or, for bit 7, in any direction (±128 ± 128 ≡ 0 mod 256).
fn sum_keeping_choices(frame: &[u8]) -> impl Iterator<Item = (usize, usize, u32)> + '_ {
    (0..8u32).flat_map(move |b| {
        (1..=8usize).flat_map(move |i| {
            (i + 1..=8).filter_map(move |j| {
                let mask = 1u8 << b;
                let free = FREE_BITS[i - 1] & FREE_BITS[j - 1] & mask != 0;
                let opposite = (frame[i] ^ frame[j]) & mask != 0;
                (free && (opposite || b == 7)).then_some((i, j, b))
            })
        })
    })
}

/// What goes on the line for one frame.
#[derive(Debug, Clone, Copy, PartialEq)]
pub enum LinkAction {
    /// Send `bytes[..len]`.
    Send,
    /// Send nothing; the board stays up.
    Silence,
    /// The line is down (the pseudo-terminal is closed) until `until_s`.
    Disconnect {
        /// Motor time the line comes back (s).
        until_s: f64,
    },
}

/// One frame after the link.
#[derive(Debug, Clone, Copy)]
pub struct Impaired {
    /// The bytes to send.
    pub bytes: [u8; MAX_IMPAIRED],
    /// How many of them.
    pub len: usize,
    /// [`link_fault`] bits of what was done.
    pub flags: u32,
    /// Send, or not.
    pub action: LinkAction,
}

impl Impaired {
    /// The bytes to send.
    pub fn as_slice(&self) -> &[u8] {
        &self.bytes[..self.len]
    }
}

/// Applies a scenario's link faults frame by frame.
#[derive(Debug, Clone)]
pub struct Link {
    faults: Vec<LinkFault>,
    period_s: f64,
    rng: ChaCha8Rng,
}

impl Link {
    /// The link of `scenario`, randomness from `seed`.
    pub fn new(scenario: &Scenario, seed: u64, period_s: f64) -> Self {
        Self {
            faults: scenario.link.clone(),
            period_s,
            rng: ChaCha8Rng::seed_from_u64(seed ^ 0x4C49_4E4B_4641_554C),
        }
    }

    /// What happens to the frame sampled at motor time `t`.
    pub fn impair(&mut self, t: f64, frame: &[u8; FRAME_LEN]) -> Impaired {
        let mut out = Impaired {
            bytes: [0; MAX_IMPAIRED],
            len: FRAME_LEN,
            flags: 0,
            action: LinkAction::Send,
        };
        out.bytes[..FRAME_LEN].copy_from_slice(frame);
        for i in 0..self.faults.len() {
            let f = self.faults[i];
            let (from, to) = f.span(self.period_s);
            // An instant fault hits the one frame whose slot holds it.
            let active = match f.kind {
                LinkFaultKind::Drop | LinkFaultKind::Insert => {
                    t <= from && from < t + self.period_s
                }
                _ => from <= t && t < to,
            };
            if !active {
                continue;
            }
            match f.kind {
                LinkFaultKind::Disconnect => {
                    out.flags |= link_fault::DISCONNECT;
                    out.action = LinkAction::Disconnect { until_s: to };
                }
                LinkFaultKind::Silence => {
                    out.flags |= link_fault::SILENCE;
                    if out.action == LinkAction::Send {
                        out.action = LinkAction::Silence;
                    }
                }
                LinkFaultKind::BitErrors => {
                    let ber = f.ber.unwrap_or(0.0);
                    for b in &mut out.bytes[..out.len] {
                        // Each of the 8 data bits flips with probability ber.
                        for bit in 0..8 {
                            if self.rng.random::<f64>() < ber {
                                *b ^= 1 << bit;
                                out.flags |= link_fault::BIT_ERROR;
                            }
                        }
                    }
                }
                LinkFaultKind::Drop => {
                    let n = (f.bytes.unwrap_or(1) as usize).min(out.len);
                    let at = self.rng.random_range(0..=out.len - n);
                    out.bytes.copy_within(at + n..out.len, at);
                    out.len -= n;
                    out.flags |= link_fault::DROPPED_BYTE;
                }
                LinkFaultKind::Insert => {
                    let n = (f.bytes.unwrap_or(1) as usize).min(MAX_IMPAIRED - out.len);
                    let at = self.rng.random_range(0..=out.len);
                    out.bytes.copy_within(at..out.len, at + n);
                    for b in &mut out.bytes[at..at + n] {
                        *b = self.rng.random();
                    }
                    out.len += n;
                    out.flags |= link_fault::INSERTED_BYTE;
                }
                LinkFaultKind::SumKeeping => {
                    // One draw per frame, hit or not, so the stream does not
                    // depend on the content.
                    let hit = self.rng.random::<f64>() < f.rate.unwrap_or(0.0);
                    // Bytes 1–8 at their frame positions: a frame an earlier
                    // fault made shorter than that is left alone.
                    if !hit || out.len < FRAME_LEN - 2 {
                        continue;
                    }
                    let data = &out.bytes[..FRAME_LEN - 2];
                    let n = sum_keeping_choices(data).count();
                    if n == 0 {
                        continue;
                    }
                    let k = self.rng.random_range(0..n);
                    let pick = sum_keeping_choices(data).nth(k);
                    if let Some((i, j, b)) = pick {
                        out.bytes[i] ^= 1 << b;
                        out.bytes[j] ^= 1 << b;
                        out.flags |= link_fault::SUM_KEPT;
                    }
                }
            }
        }
        out
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    fn scenario(link: &str) -> Scenario {
        Scenario::parse(&format!("duration_s = 100\n{link}"), "t").unwrap()
    }

    #[test]
    fn drop_and_insert_change_the_length_of_one_frame() {
        let s = scenario(
            "[[link]]\nkind = \"drop\"\nat_s = 1.0\nbytes = 2\n[[link]]\nkind = \"insert\"\nat_s = 2.0\nbytes = 3\n",
        );
        let mut sut = Link::new(&s, 1, 0.02);
        let frame = [7u8; FRAME_LEN];
        let lens: Vec<usize> = (0..200).map(|k| sut.impair(k as f64 * 0.02, &frame).len).collect();
        assert_eq!(lens.iter().filter(|&&l| l == 9).count(), 1);
        assert_eq!(lens.iter().filter(|&&l| l == 14).count(), 1);
        assert_eq!(lens.iter().filter(|&&l| l == 11).count(), 198);
    }

    #[test]
    fn bit_errors_flip_at_about_the_rate() {
        let s = scenario("[[link]]\nkind = \"bit_errors\"\nfrom_s = 0\nto_s = 100\nber = 0.01\n");
        let mut sut = Link::new(&s, 2, 0.02);
        let frame = [0u8; FRAME_LEN];
        let flipped: u32 = (0..5000)
            .map(|k| {
                sut.impair(k as f64 * 0.02, &frame)
                    .as_slice()
                    .iter()
                    .map(|b| b.count_ones())
                    .sum::<u32>()
            })
            .sum();
        let expect = 5000.0 * 88.0 * 0.01;
        assert!((f64::from(flipped) - expect).abs() < 0.1 * expect, "{flipped} vs {expect}");
    }

    /// Frames of realistic content: a running motor, and random valid codes.
    fn valid_frames(n: usize, seed: u64) -> Vec<[u8; FRAME_LEN]> {
        let mut rng = ChaCha8Rng::seed_from_u64(seed);
        let mut out =
            vec![shared::RawFrame { ph1: 530, ph2: 490, ib: 60, pwm: 140, rpm: 90 }.encode()];
        out.extend(
            std::iter::repeat_with(|| {
                shared::RawFrame {
                    ph1: rng.random_range(0..=1023),
                    ph2: rng.random_range(0..=1023),
                    ib: rng.random_range(0..=1023),
                    pwm: rng.random(),
                    rpm: rng.random(),
                }
                .encode()
            })
            .take(n - 1),
        );
        out
    }

    #[test]
    fn sum_keeping_corrupts_two_bits_and_the_frame_still_decodes() {
        let s = scenario("[[link]]\nkind = \"sum_keeping\"\nfrom_s = 0\nto_s = 100\nrate = 1\n");
        let mut sut = Link::new(&s, 4, 0.02);
        let frames = valid_frames(50, 5);
        for k in 0..2000 {
            let frame = frames[k % frames.len()];
            let out = sut.impair(k as f64 * 0.02, &frame);
            assert_eq!(out.flags, link_fault::SUM_KEPT);
            assert_eq!(out.len, FRAME_LEN);
            let mut got = [0u8; FRAME_LEN];
            got.copy_from_slice(out.as_slice());
            assert_ne!(got, frame);
            let flipped: u32 = got.iter().zip(&frame).map(|(a, b)| (a ^ b).count_ones()).sum();
            assert_eq!(flipped, 2, "{frame:02x?} -> {got:02x?}");
            assert!(shared::protocol::RawFrame::decode(&got).is_ok(), "{frame:02x?} -> {got:02x?}");
            assert_eq!([got[0], got[9], got[10]], [frame[0], frame[9], frame[10]]);
        }
    }

    #[test]
    fn sum_keeping_picks_every_valid_choice_and_no_other() {
        let frame = shared::RawFrame { ph1: 530, ph2: 490, ib: 60, pwm: 140, rpm: 90 }.encode();
        let choices: Vec<_> = sum_keeping_choices(&frame[..9]).collect();
        // Brute force over all pairs of single-bit flips in bytes 1–8.
        let mut want = Vec::new();
        for b in 0..8 {
            for i in 1..=8 {
                for j in i + 1..=8 {
                    let mut f = frame;
                    f[i] ^= 1 << b;
                    f[j] ^= 1 << b;
                    if shared::protocol::RawFrame::decode(&f).is_ok() {
                        want.push((i, j, b));
                    }
                }
            }
        }
        assert_eq!(choices, want);
        let s = scenario("[[link]]\nkind = \"sum_keeping\"\nfrom_s = 0\nto_s = 100\nrate = 1\n");
        let mut sut = Link::new(&s, 6, 0.02);
        let mut seen = vec![0u32; choices.len()];
        let draws = 200 * choices.len();
        for _ in 0..draws {
            let out = sut.impair(1.0, &frame);
            let diff: Vec<usize> = (0..FRAME_LEN).filter(|&n| out.bytes[n] != frame[n]).collect();
            let b = (out.bytes[diff[0]] ^ frame[diff[0]]).trailing_zeros();
            let at = choices.iter().position(|&c| c == (diff[0], diff[1], b)).unwrap();
            seen[at] += 1;
        }
        // Uniform: each about 200 times.
        assert!(seen.iter().all(|&c| (140..=260).contains(&c)), "{seen:?}");
    }

    #[test]
    fn sum_keeping_hits_frames_at_about_the_rate() {
        let s =
            scenario("[[link]]\nkind = \"sum_keeping\"\nfrom_s = 0\nto_s = 1000\nrate = 0.01\n");
        let mut sut = Link::new(&s, 7, 0.02);
        let frames = valid_frames(20, 8);
        let hit = (0..20_000)
            .filter(|&k| {
                let frame = frames[k % frames.len()];
                let out = sut.impair(k as f64 * 0.02, &frame);
                let hit = out.flags & link_fault::SUM_KEPT != 0;
                assert_eq!(hit, out.as_slice() != frame);
                hit
            })
            .count();
        assert!((160..=240).contains(&hit), "{hit} vs 200");
    }

    #[test]
    fn sum_keeping_is_the_same_for_the_same_seed() {
        let s = scenario("[[link]]\nkind = \"sum_keeping\"\nfrom_s = 0\nto_s = 100\nrate = 0.3\n");
        let frames = valid_frames(10, 9);
        let run = |seed| {
            let mut sut = Link::new(&s, seed, 0.02);
            (0..500).map(|k| sut.impair(k as f64 * 0.02, &frames[k % 10]).bytes).collect::<Vec<_>>()
        };
        assert_eq!(run(10), run(10));
        assert_ne!(run(10), run(11));
    }

    #[test]
    fn scenario_rejects_sum_keeping_without_a_rate_in_0_to_1() {
        for rate in ["", "rate = 1.01\n", "rate = -1\n"] {
            let text = format!(
                "duration_s = 100\n[[link]]\nkind = \"sum_keeping\"\nfrom_s = 0\nto_s = 1\n{rate}"
            );
            let e = Scenario::parse(&text, "t").unwrap_err();
            assert!(e.to_string().contains("[[link]] #1: sum_keeping needs rate in 0–1"), "{e}");
        }
    }

    #[test]
    fn silence_and_disconnect_cover_their_interval() {
        let s = scenario(
            "[[link]]\nkind = \"silence\"\nfrom_s = 1\nto_s = 2\n[[link]]\nkind = \"disconnect\"\nfrom_s = 3\nto_s = 4\n",
        );
        let mut sut = Link::new(&s, 3, 0.02);
        let f = [0u8; FRAME_LEN];
        assert_eq!(sut.impair(0.5, &f).action, LinkAction::Send);
        assert_eq!(sut.impair(1.5, &f).action, LinkAction::Silence);
        assert_eq!(sut.impair(3.5, &f).action, LinkAction::Disconnect { until_s: 4.0 });
        assert_eq!(sut.impair(4.0, &f).action, LinkAction::Send);
    }
}
