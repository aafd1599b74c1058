//! [`Observation`]: what the model and the gate take of a frame.

use shared::Frame;

/// One frame's worth of what the model needs (a [`Frame`] or a CSV row).
#[derive(Debug, Clone, Copy, PartialEq, Default)]
pub struct Observation {
    /// Acquisition's sequence number.
    pub seq: u64,
    /// Bridge current i_b (A).
    pub ib_a: f64,
    /// PWM duty, 0–1.
    pub pwm: f64,
    /// Rotor speed (rpm).
    pub rpm: f64,
}

impl From<&Frame> for Observation {
    fn from(f: &Frame) -> Self {
        Self { seq: f.seq, ib_a: f.ib_a, pwm: f.pwm, rpm: f.rpm }
    }
}
