//! What the line does to the board's frames: the link faults of a scenario
//! (bit errors at a rate, dropped or inserted bytes, silence, disconnect).
//! Its randomness is its own stream, so the motor's frames are the same
//! with or without link faults.

use rand::{Rng, SeedableRng};
use rand_chacha::ChaCha8Rng;
use shared::{FRAME_LEN, link_fault};

use super::scenario::{LinkFault, LinkFaultKind, Scenario};

/// Longest impaired frame: 11 bytes plus the most a fault inserts.
pub const MAX_IMPAIRED: usize = FRAME_LEN + 32;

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
