//! Model files: `classifier::Model::from_toml`. A model that parses
//! classifies any (R, K_E) without panicking, with posteriors in [0, 1] or
//! NaN (never ±∞), and `to_toml()` parses back to the same model.
#![no_main]

use classifier::Model;
use libfuzzer_sys::fuzz_target;

fn check(m: &Model, r: f64, ke: f64) {
    let c = m.classify(r, ke);
    assert_eq!(c.posteriors().len(), m.n_classes());
    for &p in c.posteriors() {
        assert!(p.is_nan() || (0.0..=1.0).contains(&p), "posterior {p} at ({r}, {ke})");
    }
    assert!(c.map_class < m.n_classes() && c.nearest_class < m.n_classes());
    let _ = c.instant_class(m.chi2_bound(0.999));
    let _ = c.min_mahalanobis2();
}

fuzz_target!(|data: &[u8]| {
    let Ok(text) = std::str::from_utf8(data) else { return };
    let m = match Model::from_toml(text, "fuzz") {
        Ok(m) => m,
        Err(e) => {
            let _ = e.to_string();
            return;
        }
    };
    assert!((1..=2).contains(&m.dim()));
    assert!((1..=shared::MAX_CLASSES).contains(&m.n_classes()));
    let mut points = vec![
        (0.0, 0.0),
        (2.2, 0.04),
        (-1.0, -1.0),
        (1e300, -1e300),
        (f64::MAX, f64::MAX),
        (f64::NAN, 0.0),
        (0.0, f64::NAN),
        (f64::INFINITY, f64::NEG_INFINITY),
    ];
    for i in 0..m.n_classes() {
        let v = m.class(i);
        let _ = m.class_name(i);
        points.push((v.mean[0], v.mean[1]));
        points.push((v.mean[0] + v.covariance[0][0].sqrt(), v.mean[1] - v.covariance[1][1].sqrt()));
    }
    for (r, ke) in points {
        check(&m, r, ke);
    }
    let text = m.to_toml();
    match Model::from_toml(&text, "fuzz") {
        Ok(back) => assert_eq!(back, m, "to_toml() does not parse back to the same model:\n{text}"),
        Err(e) => panic!("to_toml() does not parse back: {e}\n{text}"),
    }
});
