//! [`Diagnoser`]: one [`Estimate`] in, one [`Diagnosis`] out — the model,
//! the unknown bound and the hysteresis, without any I/O.

use shared::{Diagnosis, Estimate, MAX_CLASSES};

use crate::bayes::Classification;
use crate::hysteresis::Hysteresis;
use crate::model::Model;

/// Turns estimates into diagnoses. Allocates nothing per estimate.
#[derive(Debug, Clone)]
pub struct Diagnoser {
    model: Model,
    bound: f64,
    hysteresis: Hysteresis,
    first_sample_ns: u64,
}

impl Diagnoser {
    /// `bound`: the squared Mahalanobis distance past which an estimate is
    /// unknown; `hold`: the hysteresis in estimates.
    pub fn new(model: Model, bound: f64, hold: u32) -> Self {
        Self { model, bound, hysteresis: Hysteresis::new(hold), first_sample_ns: 0 }
    }

    /// Classifies `e`. The diagnosis carries `e`'s seq and stamps;
    /// `stamps.diagnosis_published_ns` is left for the publisher to set.
    pub fn diagnose(&mut self, e: &Estimate) -> (Diagnosis, Classification) {
        if self.first_sample_ns == 0 {
            self.first_sample_ns = e.stamps.sample_ns;
        }
        let c = self.model.classify(e.r_ohm, e.ke_v_per_rpm);
        let instant = c.instant_class(self.bound);
        let reported = self.hysteresis.update(instant);
        let mut posteriors = [0.0; MAX_CLASSES];
        posteriors.copy_from_slice(&c.posteriors);
        let d = Diagnosis {
            seq: e.seq,
            stamps: e.stamps,
            r_ohm: e.r_ohm,
            ke_v_per_rpm: e.ke_v_per_rpm,
            n_classes: c.n_classes as u32,
            reported_class: reported,
            instant_class: instant,
            _pad: 0,
            posteriors,
            mahalanobis2: c.mahalanobis2,
        };
        (d, c)
    }

    /// Seconds from the first estimate's sample instant to `sample_ns`;
    /// NaN if either is missing.
    pub fn motor_time_s(&self, sample_ns: u64) -> f64 {
        if self.first_sample_ns == 0 || sample_ns == 0 {
            f64::NAN
        } else {
            (sample_ns as i128 - self.first_sample_ns as i128) as f64 / 1e9
        }
    }

    /// The model.
    pub fn model(&self) -> &Model {
        &self.model
    }

    /// The unknown bound on r².
    pub fn bound(&self) -> f64 {
        self.bound
    }

    /// The hysteresis state.
    pub fn hysteresis(&self) -> &Hysteresis {
        &self.hysteresis
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use shared::{CLASS_NONE, CLASS_UNKNOWN, Stamps};

    fn estimate(seq: u64, r: f64) -> Estimate {
        Estimate {
            seq,
            stamps: Stamps { sample_ns: 5_000_000_000 + seq * 20_000_000, ..Stamps::default() },
            r_ohm: r,
            ke_v_per_rpm: 0.0295,
            ..Estimate::default()
        }
    }

    #[test]
    fn copies_seq_and_stamps_and_debounces() {
        let mut sut = Diagnoser::new(Model::paper(), 10.828, 3);
        let mut reported = Vec::new();
        for (k, r) in [2.1819, 2.1819, 2.1819, 2.3264, 2.1819, 9.0, 9.0, 9.0].iter().enumerate() {
            let e = estimate(k as u64, *r);
            let (d, _) = sut.diagnose(&e);
            assert_eq!(d.seq, e.seq);
            assert_eq!(d.stamps, e.stamps);
            assert_eq!(d.n_classes, 5);
            reported.push(d.reported_class);
        }
        assert_eq!(reported, [CLASS_NONE, CLASS_NONE, 0, 0, 0, 0, 0, CLASS_UNKNOWN]);
        assert!((sut.motor_time_s(5_000_000_000 + 7 * 20_000_000) - 0.14).abs() < 1e-12);
    }
}
