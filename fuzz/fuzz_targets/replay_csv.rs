//! Frame recordings: `estimator::replay` of the input as acquisition's CSV
//! (header `seq,t_sample_ns,ph1_a,ph2_a,ib_a,pwm,rpm`) through a
//! `MotorEstimator` made from `estimator::Settings::default()`, as
//! `estimator replay` does, into `std::io::sink()`. One frame counted per
//! row written.
#![no_main]

use std::path::Path;

use estimator::MotorEstimator;
use libfuzzer_sys::fuzz_target;

fuzz_target!(|data: &[u8]| {
    let mut est = MotorEstimator::new(estimator::Settings::default()).expect("default settings");
    match estimator::replay(
        data,
        Path::new("fuzz.csv"),
        std::io::sink(),
        Path::new("sink"),
        &mut est,
    ) {
        Ok(summary) => {
            assert_eq!(summary.counters, *est.counters());
            assert_eq!(summary.counters.frames, summary.rows);
        }
        Err(e) => {
            let _ = e.to_string();
        }
    }
});
