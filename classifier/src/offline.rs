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
use crate::fmt::{push_class, push_int, push_prob, push_r2};
use crate::hysteresis::Hysteresis;
use crate::model::Model;

/// Classifies every row of `input` into `out`; returns the number of rows.
/// `bound`: the unknown bound on r²; `hold`: apply hysteresis and add a
/// `reported_class` column. The names only label errors. Rows are written
/// by the `csv` crate (each field is a number or a label: never quoted).
pub fn classify_stream<R: BufRead, W: Write>(
    model: &Model,
    input: R,
    input_name: &str,
    out: &mut W,
    output_name: &Path,
    bound: f64,
    hold: Option<u32>,
) -> Result<u64, OfflineError> {
    let werr = |e: csv::Error| OfflineError::Write {
        path: output_name.to_owned(),
        source: match e.into_kind() {
            csv::ErrorKind::Io(e) => e,
            other => std::io::Error::other(format!("{other:?}")),
        },
    };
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
    let mut w = csv::WriterBuilder::new().has_headers(false).from_writer(&mut *out);
    let mut header: Vec<String> = vec!["class".to_owned()];
    header.extend((0..n).map(|i| format!("p{i}")));
    header.extend(["map_class", "nearest_class", "min_mahalanobis2"].map(str::to_owned));
    header.extend(used.iter().map(|name| (*name).to_owned()));
    if hold.is_some() {
        header.push("reported_class".to_owned());
    }
    w.write_record(&header).map_err(werr)?;
    let mut hysteresis = hold.map(Hysteresis::new);
    let mut field: Vec<u8> = Vec::with_capacity(32);
    let mut rows = 0;
    while csv.next_record()? {
        let mut x = [0.0; 2];
        for (k, &c) in cols.iter().enumerate() {
            x[k] = csv.number(c)?;
        }
        let c = model.classify_values(&x, &[0.0; 2]);
        let instant = c.instant_class(bound);
        let mut put = |w: &mut csv::Writer<_>, f: &dyn Fn(&mut Vec<u8>)| {
            field.clear();
            f(&mut field);
            w.write_field(&field)
        };
        put(&mut w, &|b| push_class(b, instant)).map_err(werr)?;
        for &p in c.posteriors() {
            put(&mut w, &|b| push_prob(b, p)).map_err(werr)?;
        }
        put(&mut w, &|b| push_int(b, c.map_class)).map_err(werr)?;
        put(&mut w, &|b| push_int(b, c.nearest_class)).map_err(werr)?;
        put(&mut w, &|b| push_r2(b, c.min_mahalanobis2())).map_err(werr)?;
        for &v in &x[..model.dim()] {
            put(&mut w, &|b| {
                let _ = write!(b, "{v}");
            })
            .map_err(werr)?;
        }
        if let Some(h) = hysteresis.as_mut() {
            let reported = h.update(instant);
            put(&mut w, &|b| push_class(b, reported)).map_err(werr)?;
        }
        w.write_record(None::<&[u8]>).map_err(werr)?;
        rows += 1;
    }
    w.flush().map_err(|source| OfflineError::Write { path: output_name.to_owned(), source })?;
    drop(w);
    out.flush().map_err(|source| OfflineError::Write { path: output_name.to_owned(), source })?;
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
    fn output_bytes_are_those_of_the_hand_written_writer() {
        // as the writer before the csv crate wrote them
        let want = "class,p0,p1,p2,p3,p4,map_class,nearest_class,min_mahalanobis2,r_ohm,reported_class\n\
            0,1.000000,1.002e-7,2.809e-14,1.950e-61,2.808e-73,0,0,0.0000,2.1819,none\n\
            1,4.931e-6,0.999596,0.000399,3.284e-26,1.256e-52,1,1,0.0000,2.3264,none\n\
            unknown,0.000000,0.000000,0.000000,0.000000,1.000000,4,4,13332.2438,9,none\n\
            2,1.216e-18,1.064e-5,0.999989,8.338e-8,1.760e-37,2,2,0.1920,2.45,none\n\
            unknown,0.000000,0.000000,7.733e-207,0.000000,1.000000,4,4,3723.3884,0.001,none\n";
        let input = "seq,r_ohm\n0,2.1819\n1,2.3264\n\n2,9.0\n3,2.45\n4,1e-3\n";
        let mut out = Vec::new();
        let model = Model::paper();
        let bound = model.chi2_bound(0.999);
        classify_stream(
            &model,
            input.as_bytes(),
            "g.csv",
            &mut out,
            Path::new("o"),
            bound,
            Some(2),
        )
        .unwrap();
        assert_eq!(String::from_utf8(out).unwrap(), want);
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
