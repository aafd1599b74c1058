//! What `fdi commission` watches while the motor runs: every frame (the
//! identification is a batch fit over all of them) and the estimator's
//! estimates (the progress line), until the motor has run the asked time.

use std::time::Duration;

use estimator::Observation;
use shared::{Estimate, Frame, Inlet, topic};

use crate::orchestra::run::{Node, Scenario, Watch};

/// The longest wait for an estimate: the run's end rule is looked at this often.
const WAIT: Duration = Duration::from_millis(50);

/// The frames of a commissioning run and its last estimate. Its memory is
/// allocated at the start, for the frames the run needs.
#[derive(Debug)]
pub struct CommissionWatch {
    frames: Inlet<Frame>,
    estimates: Inlet<Estimate>,
    /// The frames taken, in order, as the estimator takes them.
    pub observations: Vec<Observation>,
    /// Frames the motor must run (motor time / period).
    pub needed: usize,
    /// The last estimate.
    pub last: Option<Estimate>,
    /// Frames since the last progress line.
    since_progress: usize,
    progress_every: usize,
    label: String,
    period_s: f64,
}

impl CommissionWatch {
    /// Subscribes to the frames and estimates of `instance`, for `needed`
    /// frames `period_s` apart; a progress line on stderr every tenth of them.
    pub fn open(node: &Node, instance: &str, needed: usize, period_s: f64) -> anyhow::Result<Self> {
        Ok(Self {
            frames: Inlet::open(node, instance, topic::FRAMES)?,
            estimates: Inlet::open(node, instance, topic::ESTIMATES)?,
            observations: Vec::with_capacity(needed),
            needed,
            last: None,
            since_progress: 0,
            progress_every: (needed / 10).max(1),
            label: instance.to_owned(),
            period_s,
        })
    }

    /// Motor time the frames taken cover (s).
    pub fn motor_time_s(&self) -> f64 {
        self.observations.len() as f64 * self.period_s
    }

    fn take(&mut self) -> anyhow::Result<usize> {
        while let Some(f) = self.frames.receive()? {
            if self.observations.len() < self.needed {
                self.observations.push(Observation::from(&*f));
                self.since_progress += 1;
            }
        }
        let mut n = 0;
        while let Some(e) = self.estimates.receive()? {
            self.last = Some(*e);
            n += 1;
        }
        if self.since_progress >= self.progress_every {
            self.since_progress = 0;
            eprintln!("{}", self.progress());
        }
        Ok(n)
    }

    /// The progress line: motor time, frames, the estimate as it stands.
    pub fn progress(&self) -> String {
        let mut s = format!(
            "fdi commission {}: {:.0} of {:.0} s of motor time ({} frames)",
            self.label,
            self.motor_time_s(),
            self.needed as f64 * self.period_s,
            self.observations.len()
        );
        if let Some(e) = &self.last {
            let m = &e.motor;
            s += &format!(
                "; R̂ {:.4} Ω, K̂_E {:.5} V/rpm, Ī {:.3} A, speed {:.0} rpm",
                m.r_ohm, m.ke_v_per_rpm, m.i_mean_a, m.rpm_mean
            );
        }
        s
    }
}

impl Watch for CommissionWatch {
    fn wait(&mut self, _next_ns: u64) -> anyhow::Result<usize> {
        self.estimates.wait(WAIT)?;
        self.take()
    }

    fn scenario(&self) -> Scenario {
        let done = self.observations.len() >= self.needed;
        Scenario { begun: !self.observations.is_empty(), sent_all: done, done }
    }

    fn drain(&mut self) -> anyhow::Result<()> {
        self.take().map(drop)
    }
}
