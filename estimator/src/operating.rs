//! The operating point of the drive, frame by frame: the speed's mean over
//! the load channel's memory and its acceleration over a short window.
//!
//! The healthy motor's mean current depends on both
//! ([`crate::HealthyCurrent`]): friction on the speed, inertia on the
//! acceleration. The acceleration is the slope of the speed over the last
//! [`ACCEL_FRAMES`] frames taken: the speed byte is quantised (4 rpm per
//! count at the protocol's scaling, 200 rpm/s from one frame to the next at
//! 20 ms), and over 25 frames the difference of two speeds telescopes the
//! frame-to-frame steps into one, so the quantisation's share falls to
//! 8 rpm/s while a ramp's acceleration is seen within half a second.

/// Frames over which the acceleration is taken (0.5 s at 20 ms).
pub const ACCEL_FRAMES: usize = 25;

/// A running mean that starts as the plain average of what it has seen and
/// becomes exponential with a memory of `memory` samples (so its first
/// values are not pulled towards 0).
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct RunningMean {
    mean: f64,
    n: f64,
    memory: f64,
}

impl RunningMean {
    /// Empty, with a memory of `memory` samples (≥ 1).
    pub fn new(memory: f64) -> Self {
        Self { mean: f64::NAN, n: 0.0, memory: memory.max(1.0) }
    }

    /// Takes `x`: mean += (x − mean)/min(n, memory).
    pub fn push(&mut self, x: f64) {
        self.n = (self.n + 1.0).min(self.memory);
        if self.mean.is_nan() {
            self.mean = x;
        } else {
            self.mean += (x - self.mean) / self.n;
        }
    }

    /// The mean (NaN before the first sample).
    pub fn mean(&self) -> f64 {
        self.mean
    }
}

/// Speed and acceleration of the frames taken. Fixed size: allocates nothing.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct OperatingPoint {
    /// (seq, rpm) of the last frames taken, a ring.
    ring: [(u64, f64); ACCEL_FRAMES + 1],
    head: usize,
    len: usize,
    period_s: f64,
    speed: RunningMean,
    accel: RunningMean,
}

impl OperatingPoint {
    /// Means over `memory` frames, frames `period_s` apart.
    pub fn new(memory: f64, period_s: f64) -> Self {
        Self {
            ring: [(0, 0.0); ACCEL_FRAMES + 1],
            head: 0,
            len: 0,
            period_s,
            speed: RunningMean::new(memory),
            accel: RunningMean::new(memory),
        }
    }

    /// Takes frame `seq` at `rpm`; returns the acceleration (rpm/s) over
    /// the window up to it (0 until two frames are in it).
    pub fn push(&mut self, seq: u64, rpm: f64) -> f64 {
        let n = self.ring.len();
        self.ring[self.head] = (seq, rpm);
        self.head = (self.head + 1) % n;
        self.len = (self.len + 1).min(n);
        let (old_seq, old_rpm) = self.ring[(self.head + n - self.len) % n];
        // a frame sequence that went back (acquisition restarted) has no slope
        let dt = seq.saturating_sub(old_seq) as f64 * self.period_s;
        let accel = if dt > 0.0 { (rpm - old_rpm) / dt } else { 0.0 };
        self.speed.push(rpm);
        self.accel.push(accel);
        accel
    }

    /// Mean speed over the memory (rpm; NaN before the first frame).
    pub fn rpm_mean(&self) -> f64 {
        self.speed.mean()
    }

    /// Mean acceleration over the memory (rpm/s; NaN before the first frame).
    pub fn accel_mean(&self) -> f64 {
        self.accel.mean()
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn a_ramp_shows_its_slope_and_a_steady_speed_none() {
        let mut sut = OperatingPoint::new(500.0, 0.02);
        let mut last = 0.0;
        for k in 0..100u64 {
            // 30 rpm/s, quantised to 4 rpm as on the wire
            last = sut.push(k, (300.0 + 30.0 * k as f64 * 0.02).div_euclid(4.0) * 4.0);
        }
        assert!((last - 30.0).abs() < 8.0 / 0.5, "{last}");
        let mut sut = OperatingPoint::new(500.0, 0.02);
        for k in 0..100u64 {
            last = sut.push(k, 360.0);
        }
        assert_eq!(last, 0.0);
        assert_eq!(sut.rpm_mean(), 360.0);
    }

    #[test]
    fn a_gap_counts_its_periods_and_a_restart_has_no_slope() {
        let mut sut = OperatingPoint::new(500.0, 0.02);
        sut.push(0, 100.0);
        // 10 frames lost: 10 rpm over 0.2 s
        assert!((sut.push(10, 110.0) - 50.0).abs() < 1e-9);
        assert_eq!(sut.push(0, 500.0), 0.0);
    }

    #[test]
    fn the_running_mean_starts_as_an_average() {
        let mut m = RunningMean::new(100.0);
        m.push(2.0);
        m.push(4.0);
        assert_eq!(m.mean(), 3.0);
    }
}
