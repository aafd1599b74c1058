//! The one config file: `runtime::ConfigFile::parse`, then every table taken
//! out with its real type and checked as the processes do.
//!
//! - `[link]` → `acquisition::master::LinkConfig`, `.validate()`
//! - `[scaling]` → `shared::Scaling`, `.validate()`, then the conversions
//! - `[motor]` + `[estimator]` (with `[link] period_ms` and `[scaling]`) →
//!   `estimator::resolve`; its `RunOptions` must make a `MotorEstimator`, which then
//!   runs a few frames, and its checkpoint (with the run's identity) must
//!   decode to the same
//! - `[classifier]` (with `[link] period_ms` and `[storage]`) →
//!   `classifier::resolve` (with the model forced to the built-in `paper`
//!   by its flag: the fuzzer must not open files it names)
//! - `[storage]` → `runtime::StorageConfig`, `.validate()`
//! - `[board_sim]` → `acquisition::sim::BoardSimConfig`, through the resolver
//!   (`ConfigFile::get`: schema, values, `validate`)
#![no_main]

use std::path::Path;

use acquisition::master::LinkConfig;
use acquisition::sim::BoardSimConfig;
use estimator::{Checkpoint, MotorEstimator, Observation, RunOptions};
use libfuzzer_sys::fuzz_target;
use shared::{RawFrame, Scaling};
use runtime::{ConfigFile, StorageConfig};

fn scaling(s: &Scaling) {
    if s.validate().is_err() {
        return;
    }
    for raw in [
        RawFrame::default(),
        RawFrame { ph1: 1023, ph2: 1023, ib: 1023, pwm: 255, rpm: 255 },
        RawFrame { ph1: 512, ph2: 511, ib: 100, pwm: 128, rpm: 75 },
    ] {
        let _ = s.to_physical(&raw);
    }
    for x in [0.0, -1.0, 1.0, 1e300, -1e300, f64::NAN, f64::INFINITY, f64::NEG_INFINITY] {
        assert!(s.phase_code(x) <= 1023);
        assert!(s.bridge_code(x) <= 1023);
        let _ = (s.pwm_byte(x), s.rpm_byte(x));
    }
}

fn estimator(file: &ConfigFile) {
    let args = runtime::args::EstimatorArgs::default();
    // The state directory is only joined to, never touched, by resolve.
    let state_dir = Path::new("/nonexistent/fdi-fuzz-state");
    let opts: RunOptions = match estimator::resolve(file, &args, state_dir) {
        Ok(o) => o,
        Err(e) => {
            let _ = e.to_string();
            return;
        }
    };
    let id = opts.identity();
    let mut est =
        MotorEstimator::new(opts.settings).expect("resolved settings build a MotorEstimator");
    for k in 0..24u64 {
        let pwm = 0.3 + 0.05 * (k % 11) as f64;
        let ibar = 0.5 + 0.3 * (k % 7) as f64;
        est.step(Observation {
            seq: k,
            ib_a: ibar * pwm,
            pwm,
            rpm: (pwm * 24.0 - 2.2 * ibar) / 0.04,
        });
    }
    let cp = est.checkpoint();
    let text = cp.encode(&id);
    match Checkpoint::<2>::decode(Path::new("fuzz.ckpt"), &text) {
        Ok((back, back_id)) => {
            assert_eq!(back, cp, "checkpoint of a live estimator changed on the way");
            // resolve checks [scaling]: every identity number is finite,
            // so == is the right test.
            assert_eq!(back_id, id, "identity changed on the way");
        }
        Err(e) => panic!("checkpoint of a live estimator does not decode: {e}\n{text}"),
    }
}

fn classifier(file: &ConfigFile) {
    let args = runtime::args::ClassifierArgs {
        model: Some("paper".to_owned()),
        ..runtime::args::ClassifierArgs::default()
    };
    // The state directory is only joined to, never touched, by resolve.
    let state_dir = Path::new("/nonexistent/fdi-fuzz-state");
    match classifier::resolve(file, &args, state_dir) {
        Ok(s) => {
            assert!(s.config.hold_estimates >= 1);
            assert!(!s.unknown_bound.is_nan());
        }
        Err(e) => {
            let _ = e.to_string();
        }
    }
}

fuzz_target!(|data: &[u8]| {
    let Ok(text) = std::str::from_utf8(data) else { return };
    let file = match ConfigFile::parse(Path::new("fuzz.toml"), text) {
        Ok(f) => f,
        Err(e) => {
            let _ = e.to_string();
            return;
        }
    };
    if let Ok(link) = file.table::<LinkConfig>("link") {
        let _ = link.validate().map_err(|e| e.to_string());
    }
    if let Ok(s) = file.table::<Scaling>("scaling") {
        scaling(&s);
    }
    estimator(&file);
    classifier(&file);
    if let Ok(s) = file.table::<StorageConfig>("storage") {
        let _ = s.validate().map_err(|e| e.to_string());
    }
    let _ = file.get::<BoardSimConfig>().map_err(|e| e.to_string());
});
