//! Estimator checkpoints: `estimator::Checkpoint::<2>::decode`, on the
//! input as given and on the input with a correct `fnv1a64` line appended
//! (else the checksum would stop the fuzzer at the first line).
//!
//! A decoded checkpoint (with its `Identity`) encodes to a text that decodes
//! to an equal value (NaN identity numbers compare equal to NaN: decode does
//! not refuse them, and `{:e}` writes every NaN as `NaN`), and a fresh
//! estimator resumes from it ("the same checks a resume makes") with a
//! finite P.
#![no_main]

use std::path::Path;

use estimator::{Checkpoint, Identity, MotorEstimator, Observation};
use libfuzzer_sys::fuzz_target;
use runtime::storage::fnv1a64;

fn same_number(a: f64, b: f64) -> bool {
    a == b || (a.is_nan() && b.is_nan())
}

fn same_identity(a: &Identity, b: &Identity) -> bool {
    a.instance == b.instance
        && a.model == b.model
        && same_number(a.v_supply, b.v_supply)
        && a.scaling.iter().zip(&b.scaling).all(|(x, y)| same_number(*x, *y))
}

fn check(text: &str) {
    let path = Path::new("fuzz.ckpt");
    let (cp, id) = match Checkpoint::<2>::decode(path, text) {
        Ok(v) => v,
        Err(e) => {
            let _ = e.to_string();
            return;
        }
    };
    let again = cp.encode(&id);
    match Checkpoint::<2>::decode(path, &again) {
        Ok((back, back_id)) => {
            assert_eq!(back, cp, "encode() does not decode to an equal checkpoint:\n{again}");
            assert!(same_identity(&back_id, &id), "identity changed: {id:?} -> {back_id:?}");
        }
        Err(e) => panic!("encode() of a decoded checkpoint does not decode: {e}\n{again}"),
    }
    let run = Identity::new("motor0", 24.0, &shared::Scaling::default());
    let _ = id.mismatch(&run);
    let mut est = MotorEstimator::new(estimator::Settings::default()).expect("default settings");
    est.resume(&cp).expect("a decoded checkpoint resumes");
    assert_eq!(*est.rls().theta(), cp.state.theta);
    let p = est.rls().covariance();
    assert!(p.iter().all(|v| v.is_finite()), "resumed P is not finite: {p:?} from\n{text}");
    for k in 0..4u64 {
        let pwm = 0.4 + 0.1 * k as f64;
        est.step(Observation { seq: k, ib_a: 0.8 * pwm, pwm, rpm: 300.0 + 50.0 * k as f64 });
    }
}

fuzz_target!(|data: &[u8]| {
    let Ok(text) = std::str::from_utf8(data) else { return };
    check(text);
    let mut body = text.to_owned();
    if !body.is_empty() && !body.ends_with('\n') {
        body.push('\n');
    }
    let sum = fnv1a64(body.as_bytes());
    body.push_str(&format!("fnv1a64 {sum:016x}\n"));
    check(&body);
});
