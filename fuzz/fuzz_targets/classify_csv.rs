//! Feature CSVs: the classifier's `CsvReader` (header, records, fields,
//! numbers), and `classify_stream` of the input through the built-in paper
//! model and a 2-feature model with its columns in the other order. One
//! output line per row plus the header.
#![no_main]

use std::path::Path;
use std::sync::OnceLock;

use classifier::{ClassEntry, CsvReader, Feature, Model, classify_stream};
use libfuzzer_sys::fuzz_target;

fn models() -> &'static [(Model, f64, Option<u32>); 2] {
    static MODELS: OnceLock<[(Model, f64, Option<u32>); 2]> = OnceLock::new();
    MODELS.get_or_init(|| {
        let entry = |mean: [f64; 2], prior: f64| ClassEntry {
            name: None,
            prior: Some(prior),
            mean: mean.to_vec(),
            covariance: vec![vec![7.6e-9, 1e-10], vec![1e-10, 8.6e-4]],
            samples: None,
        };
        let two = Model::from_entries(
            "ke-r",
            &[Feature::Ke, Feature::R],
            &[entry([0.0295, 2.18], 0.25), entry([0.0297, 2.33], 0.75)],
        )
        .expect("a valid 2-feature model");
        let paper = Model::paper();
        let bound = paper.chi2_bound(0.999);
        [(paper, bound, Some(3)), (two, f64::INFINITY, None)]
    })
}

fuzz_target!(|data: &[u8]| {
    if let Ok(mut csv) = CsvReader::new(data, "fuzz") {
        let _ = csv.column("r_ohm").map_err(|e| e.to_string());
        let _ = csv.find("ke_v_per_rpm");
        let mut records = 0;
        while let Ok(true) = csv.next_record() {
            assert!(csv.line_no() >= 2);
            for col in 0..4 {
                let _ = csv.field(col);
                if let Ok(v) = csv.number(col) {
                    assert!(v.is_finite());
                }
            }
            let _ = csv.error(9, String::new()).to_string();
            records += 1;
        }
        let _ = records;
    }
    for (model, bound, hold) in models() {
        let mut out = Vec::new();
        match classify_stream(model, data, "fuzz", &mut out, Path::new("out.csv"), *bound, *hold) {
            Ok(rows) => {
                let lines = out.iter().filter(|&&b| b == b'\n').count() as u64;
                assert_eq!(lines, rows + 1, "{rows} rows but {lines} lines written");
                assert!(out.ends_with(b"\n"));
            }
            Err(e) => {
                let _ = e.to_string();
            }
        }
    }
});
