//! `classifier classify`: posteriors of every row of a features CSV, offline.
//!
//! Output columns: `class` (the instant decision: MAP class, or `unknown`
//! past the bound), `p0` … `p{n−1}`, then `map_class`, `nearest_class`,
//! `min_mahalanobis2`, the model's feature columns as read, and
//! `reported_class` (the class after hysteresis: a number, `unknown` or
//! `none`) when a hold is given. One row per input row.

use std::io::{BufRead, Write};
use std::path::Path;

use crate::csvio::CsvReader;
use crate::error::{CsvError, OfflineError};
use crate::fmt::{class_label, push_prob, push_r2};
use crate::hysteresis::Hysteresis;
use crate::model::Model;

/// Classifies every row of `input` into `out`; returns the number of rows.
/// `bound`: the unknown bound on r²; `hold`: apply hysteresis and add a
/// `reported_class` column. The names only label errors.
pub fn classify_stream<R: BufRead, W: Write>(
    model: &Model,
    input: R,
    input_name: &str,
    out: &mut W,
    output_name: &Path,
    bound: f64,
    hold: Option<u32>,
) -> Result<u64, OfflineError> {
    let werr = |source| OfflineError::Write { path: output_name.to_owned(), source };
    let mut csv = CsvReader::new(input, input_name)?;
    // each feature's column, or its fallback's in an older file
    let used: Vec<&'static str> = model
        .features()
        .iter()
        .map(|f| match f.fallback() {
            Some(alt) if csv.column(f.column()).is_err() && csv.column(alt.column()).is_ok() => {
                alt.column()
            }
            _ => f.column(),
        })
        .collect();
    let cols: Vec<usize> =
        used.iter().map(|name| csv.column(name)).collect::<Result<_, CsvError>>()?;
    let n = model.n_classes();
    let mut line: Vec<u8> = Vec::with_capacity(256);
    line.extend_from_slice(b"class");
    for i in 0..n {
        let _ = write!(line, ",p{i}");
    }
    line.extend_from_slice(b",map_class,nearest_class,min_mahalanobis2");
    for name in &used {
        let _ = write!(line, ",{name}");
    }
    if hold.is_some() {
        line.extend_from_slice(b",reported_class");
    }
    line.push(b'\n');
    out.write_all(&line).map_err(werr)?;
    let mut hysteresis = hold.map(Hysteresis::new);
    let mut rows = 0;
    while csv.next_record()? {
        let mut x = [0.0; 2];
        for (k, &c) in cols.iter().enumerate() {
            x[k] = csv.number(c)?;
        }
        let c = model.classify_values(&x, &[0.0; 2]);
        let instant = c.instant_class(bound);
        line.clear();
        let _ = write!(line, "{}", class_label(instant));
        for &p in c.posteriors() {
            line.push(b',');
            push_prob(&mut line, p);
        }
        let _ = write!(line, ",{},{},", c.map_class, c.nearest_class);
        push_r2(&mut line, c.min_mahalanobis2());
        for &v in &x[..model.dim()] {
            let _ = write!(line, ",{v}");
        }
        if let Some(h) = hysteresis.as_mut() {
            let _ = write!(line, ",{}", class_label(h.update(instant)));
        }
        line.push(b'\n');
        out.write_all(&line).map_err(werr)?;
        rows += 1;
    }
    out.flush().map_err(werr)?;
    Ok(rows)
}

/// [`classify_stream`] from file `input` to file `output`.
pub fn classify_file(
    model: &Model,
    input: &Path,
    output: &Path,
    bound: f64,
    hold: Option<u32>,
) -> Result<u64, OfflineError> {
    let name = input.display().to_string();
    let f =
        std::fs::File::open(input).map_err(|source| CsvError::Io { file: name.clone(), source })?;
    let o = std::fs::File::create(output)
        .map_err(|source| OfflineError::Write { path: output.to_owned(), source })?;
    let mut w = std::io::BufWriter::new(o);
    classify_stream(model, std::io::BufReader::new(f), &name, &mut w, output, bound, hold)
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn one_row_per_input_row_with_header() {
        let model = Model::paper();
        let input = "seq,r_ohm\n0,2.1819\n1,2.3264\n2,9.0\n";
        let mut out = Vec::new();
        let rows = classify_stream(
            &model,
            input.as_bytes(),
            "in.csv",
            &mut out,
            Path::new("o"),
            10.828,
            Some(1),
        )
        .unwrap();
        assert_eq!(rows, 3);
        let text = String::from_utf8(out).unwrap();
        let lines: Vec<&str> = text.lines().collect();
        assert_eq!(
            lines[0],
            "class,p0,p1,p2,p3,p4,map_class,nearest_class,min_mahalanobis2,r_ohm,reported_class"
        );
        assert!(lines[1].starts_with("0,"), "{}", lines[1]);
        assert!(lines[2].starts_with("1,"), "{}", lines[2]);
        assert!(lines[3].starts_with("unknown,"), "{}", lines[3]);
        assert!(lines[3].ends_with(",unknown"), "{}", lines[3]);
    }

    #[test]
    fn bad_number_names_file_line_column() {
        let mut out = Vec::new();
        let e = classify_stream(
            &Model::paper(),
            "r_ohm\n2.1\n\n2.2x\n".as_bytes(),
            "in.csv",
            &mut out,
            Path::new("o"),
            10.0,
            None,
        )
        .unwrap_err()
        .to_string();
        assert_eq!(e, "in.csv:4: column r_ohm: \"2.2x\" is not a finite number");
    }
}
