//! The join of the frames acquisition published with board-sim's truth
//! ([`TruthJoin`]), in constant memory: the lab's way of knowing, for each
//! diagnosis, the class and the resistance the motor truly had.

use std::collections::VecDeque;

use shared::Truth;

/// Frames whose truth is kept for their diagnosis: a diagnosis follows its
/// frame by at most two subscriber buffers.
const RING: usize = 4 * shared::ipc::SUBSCRIBER_BUFFER;

/// How far back a frame's truth is looked for among the pending truths.
const JOIN_DEPTH: usize = 256;

/// A frame joined with its truth: seq, motor time (s), true class,
/// sample instant (ns), true R (Ω).
type Joined = (u64, f64, u32, u64, f64);

/// The join of the frames acquisition published with board-sim's truth,
/// in constant memory: a frame's truth is the next pending truth with the
/// same bytes (frames lost on the line leave truths nobody matches, and a
/// frame altered on the line matches none).
#[derive(Debug)]
pub struct TruthJoin {
    pending: VecDeque<Truth>,
    /// Per frame seq % RING: (seq, motor time, true class, true sample instant).
    ring: Vec<Option<Joined>>,
    /// The highest frame seq seen.
    pub max_frame_seq: Option<u64>,
    /// The scenario's last frame has come through acquisition.
    pub last_frame_seen: bool,
    /// board-sim has sent the scenario's last frame (its truth has come).
    pub last_frame_sent: bool,
    /// The seq of the last truth (a simulated run has begun).
    pub last_truth: Option<u64>,
    /// Truths taken.
    pub truths: u64,
    /// Frames taken.
    pub frames: u64,
    /// Frames without a truth (lost or altered on the line).
    pub unmatched: u64,
}

impl Default for TruthJoin {
    fn default() -> Self {
        Self::new()
    }
}

impl TruthJoin {
    /// Nothing joined yet.
    pub fn new() -> Self {
        Self {
            pending: VecDeque::with_capacity(RING),
            ring: vec![None; RING],
            max_frame_seq: None,
            last_frame_seen: false,
            last_frame_sent: false,
            last_truth: None,
            truths: 0,
            frames: 0,
            unmatched: 0,
        }
    }

    /// Step: a truth from board-sim.
    pub fn truth(&mut self, t: Truth) {
        self.last_truth = Some(t.seq);
        if t.seq + 1 == t.total_frames {
            self.last_frame_sent = true;
        }
        if self.pending.len() == RING {
            // Truths nobody matched (frames lost on the line).
            self.pending.pop_front();
        }
        self.pending.push_back(t);
        self.truths += 1;
    }

    /// Step: frame `seq` with these bytes. Returns whether a pending truth
    /// matched; if not, the caller may take the truths that came since and
    /// call it again, then [`TruthJoin::unmatched`].
    pub fn frame(&mut self, seq: u64, bytes: &[u8; shared::protocol::FRAME_LEN]) -> bool {
        let Some(i) = self.pending.iter().take(JOIN_DEPTH).position(|t| &t.frame == bytes) else {
            return false;
        };
        let t = self.pending[i];
        self.pending.drain(..=i);
        if t.seq + 1 == t.total_frames {
            self.last_frame_seen = true;
        }
        self.ring[seq as usize % RING] = Some((seq, t.motor_time_s, t.class, t.sample_ns, t.r_ohm));
        self.seen(seq);
        true
    }

    /// Step: frame `seq` has no truth (lost or altered on the line).
    pub fn unmatched(&mut self, seq: u64) {
        self.ring[seq as usize % RING] = None;
        self.unmatched += 1;
        self.seen(seq);
    }

    fn seen(&mut self, seq: u64) {
        self.frames += 1;
        self.max_frame_seq = Some(self.max_frame_seq.map_or(seq, |m| m.max(seq)));
    }

    /// The truth of frame `seq`: (motor time, true class, true sample instant).
    pub fn truth_of(&self, seq: u64) -> Option<(f64, u32, u64, f64)> {
        self.ring[seq as usize % RING].filter(|e| e.0 == seq).map(|e| (e.1, e.2, e.3, e.4))
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    fn truth(seq: u64, total: u64, byte: u8) -> Truth {
        let mut frame = [0u8; shared::protocol::FRAME_LEN];
        frame[1] = byte;
        Truth {
            seq,
            total_frames: total,
            motor_time_s: seq as f64 * 0.02,
            class: 2,
            sample_ns: 1000 + seq,
            r_ohm: 2.0 + seq as f64,
            frame,
            ..Truth::default()
        }
    }

    #[test]
    fn a_frame_joins_the_next_truth_with_its_bytes_and_lost_frames_leave_theirs() {
        let mut j = TruthJoin::new();
        for s in 0..4 {
            j.truth(truth(s, 4, s as u8));
        }
        // Frame 0 arrived; truth 1's frame was lost on the line; then truth 2's.
        assert!(j.frame(0, &truth(0, 4, 0).frame));
        assert!(j.frame(1, &truth(2, 4, 2).frame));
        assert_eq!(j.truth_of(0), Some((0.0, 2, 1000, 2.0)));
        assert_eq!(j.truth_of(1), Some((0.04, 2, 1002, 4.0)));
        assert!(!j.last_frame_seen);
        // A frame altered on the line matches no truth.
        assert!(!j.frame(2, &truth(9, 4, 99).frame));
        j.unmatched(2);
        assert_eq!(j.truth_of(2), None);
        assert!(j.frame(3, &truth(3, 4, 3).frame));
        assert!(j.last_frame_seen, "truth 3 is the scenario's last");
        assert_eq!((j.truths, j.frames, j.unmatched, j.max_frame_seq), (4, 4, 1, Some(3)));
        // The ring keeps only the recent frames: an old seq's slot belongs to a new one.
        let old = 3 + RING as u64;
        j.truth(truth(old, 1000, 7));
        assert!(j.frame(old, &truth(old, 1000, 7).frame));
        assert_eq!(j.truth_of(3), None);
    }

    #[test]
    fn pending_truths_are_bounded() {
        let mut j = TruthJoin::new();
        for s in 0..(3 * RING as u64) {
            j.truth(truth(s, u64::MAX, (s % 251) as u8));
        }
        assert_eq!(j.pending.len(), RING);
        assert_eq!(j.pending.front().map(|t| t.seq), Some(2 * RING as u64));
    }
}
