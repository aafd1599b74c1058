//! `estimator replay`: the same [`MotorEstimator`] offline, over a recording
//! in acquisition's CSV format, one output row per input row.
//!
//! Input header: `seq,t_sample_ns,ph1_a,ph2_a,ib_a,pwm,rpm`. Columns are
//! found by name, so extra or reordered columns are fine; `seq`, `ib_a`,
//! `pwm` and `rpm` are required. Output header: [`OUTPUT_HEADER`].

use std::fs::File;
use std::io::{self, BufRead, BufReader, BufWriter, Write};
use std::path::{Path, PathBuf};

use shared::EstimatorCounters;

use crate::model::{MotorEstimator, Observation};

/// The header acquisition writes.
pub const INPUT_HEADER: &str = shared::messages::FRAMES_CSV_HEADER;

/// The header replay writes: θ̂, the diagonal of P, the a-priori prediction
/// error (V), the excitation measure and whether the row updated θ̂.
pub const OUTPUT_HEADER: &str = "seq,r_ohm,ke_v_per_rpm,p_rr,p_kk,prediction_error_v,excitation,updated,\
r20_ohm,r20_norm_ohm,i_mean_a,winding_c,r_var,r20_var,r20_norm_var,ke_var,i_mean_var,since_change,changes";

/// A replay that cannot go on; each names the file and, for bad data, the
/// line (1 = header) and column (1-based).
#[derive(Debug, thiserror::Error)]
pub enum ReplayError {
    /// The input could not be opened.
    #[error("{path}: cannot open it ({source})")]
    Open {
        /// The file.
        path: PathBuf,
        /// Why.
        source: io::Error,
    },
    /// The input could not be read.
    #[error("{path}: line {line}: cannot read it ({source})")]
    Read {
        /// The file.
        path: PathBuf,
        /// The line.
        line: u64,
        /// Why.
        source: io::Error,
    },
    /// The input has no header.
    #[error("{path}: line 1: no header; expected `{INPUT_HEADER}`")]
    Empty {
        /// The file.
        path: PathBuf,
    },
    /// The header lacks a required column.
    #[error("{path}: line 1: no column `{column}` in the header; expected `{INPUT_HEADER}`")]
    MissingColumn {
        /// The file.
        path: PathBuf,
        /// The column's name.
        column: &'static str,
    },
    /// A row with too few fields.
    #[error(
        "{path}: line {line}: column {column} ({name}) is missing: the row has {found} fields, the header {expected}"
    )]
    MissingField {
        /// The file.
        path: PathBuf,
        /// The line.
        line: u64,
        /// The first missing column (1-based).
        column: usize,
        /// Its name.
        name: &'static str,
        /// Fields in the row.
        found: usize,
        /// Fields in the header.
        expected: usize,
    },
    /// A field that is not a (finite) number.
    #[error(
        "{path}: line {line}: column {column} ({name}): {text:?} is not {what}; fix or remove the line"
    )]
    BadNumber {
        /// The file.
        path: PathBuf,
        /// The line.
        line: u64,
        /// The column (1-based).
        column: usize,
        /// Its name.
        name: &'static str,
        /// The field's text.
        text: String,
        /// What was expected.
        what: &'static str,
    },
    /// The output could not be written.
    #[error("{path}: cannot write it ({source})")]
    Write {
        /// The file.
        path: PathBuf,
        /// Why.
        source: io::Error,
    },
}

/// What a replay did.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Default)]
pub struct ReplaySummary {
    /// Rows read and written.
    pub rows: u64,
    /// The estimator's counters at the end.
    pub counters: EstimatorCounters,
}

const REQUIRED: [&str; 4] = ["seq", "ib_a", "pwm", "rpm"];

/// Replays `input` (acquisition's CSV, header [`INPUT_HEADER`]; columns
/// found by name, `seq`, `ib_a`, `pwm`, `rpm` required) into `output`
/// (created or truncated; header [`OUTPUT_HEADER`], one row per input row).
pub fn replay_files(
    input: &Path,
    output: &Path,
    estimator: &mut MotorEstimator,
) -> Result<ReplaySummary, ReplayError> {
    let reader =
        File::open(input).map_err(|source| ReplayError::Open { path: input.to_owned(), source })?;
    let writer = File::create(output)
        .map_err(|source| ReplayError::Write { path: output.to_owned(), source })?;
    replay(
        BufReader::with_capacity(1 << 20, reader),
        input,
        BufWriter::with_capacity(1 << 20, writer),
        output,
        estimator,
    )
}

/// Replays CSV from `input` into `output`; the paths only name them in errors.
pub fn replay<R: BufRead, W: Write>(
    mut input: R,
    input_path: &Path,
    mut output: W,
    output_path: &Path,
    estimator: &mut MotorEstimator,
) -> Result<ReplaySummary, ReplayError> {
    let write_err = |source| ReplayError::Write { path: output_path.to_owned(), source };
    let mut line = Vec::with_capacity(256);
    let mut line_no: u64 = 0;
    let mut read_line = |line: &mut Vec<u8>, line_no: &mut u64| -> Result<bool, ReplayError> {
        line.clear();
        *line_no += 1;
        let n = input.read_until(b'\n', line).map_err(|source| ReplayError::Read {
            path: input_path.to_owned(),
            line: *line_no,
            source,
        })?;
        while matches!(line.last(), Some(b'\n' | b'\r')) {
            line.pop();
        }
        Ok(n > 0)
    };

    if !read_line(&mut line, &mut line_no)? {
        return Err(ReplayError::Empty { path: input_path.to_owned() });
    }
    let header: Vec<&[u8]> = line.split(|&b| b == b',').map(|f| f.trim_ascii()).collect();
    let mut index = [0usize; 4];
    for (slot, name) in index.iter_mut().zip(REQUIRED) {
        *slot = header
            .iter()
            .position(|h| *h == name.as_bytes())
            .ok_or(ReplayError::MissingColumn { path: input_path.to_owned(), column: name })?;
    }
    let width = header.len();
    let last_needed = *index.iter().max().unwrap_or(&0);
    // column index → which of REQUIRED (or none)
    let mut role = vec![usize::MAX; width];
    for (k, &i) in index.iter().enumerate() {
        role[i] = k;
    }

    output.write_all(OUTPUT_HEADER.as_bytes()).map_err(write_err)?;
    output.write_all(b"\n").map_err(write_err)?;
    let mut text: Vec<u8> = Vec::with_capacity(160);
    let mut floats = ryu::Buffer::new();
    let mut ints = itoa::Buffer::new();
    let mut rows = 0u64;
    loop {
        if !read_line(&mut line, &mut line_no)? {
            break;
        }
        if line.iter().all(u8::is_ascii_whitespace) {
            continue;
        }
        let mut fields: [&[u8]; 4] = [&[]; 4];
        let mut count = 0usize;
        for (i, f) in line.split(|&b| b == b',').enumerate() {
            if let Some(&k) = role.get(i)
                && k != usize::MAX
            {
                fields[k] = f;
            }
            count = i + 1;
        }
        if count <= last_needed {
            let (k, &col) = index
                .iter()
                .enumerate()
                .filter(|(_, c)| **c >= count)
                .min_by_key(|(_, c)| **c)
                .unwrap_or((0, &0));
            return Err(ReplayError::MissingField {
                path: input_path.to_owned(),
                line: line_no,
                column: col + 1,
                name: REQUIRED[k],
                found: count,
                expected: width,
            });
        }
        let bad = |k: usize, what: &'static str| ReplayError::BadNumber {
            path: input_path.to_owned(),
            line: line_no,
            column: index[k] + 1,
            name: REQUIRED[k],
            text: String::from_utf8_lossy(fields[k]).into_owned(),
            what,
        };
        let seq = std::str::from_utf8(fields[0].trim_ascii())
            .ok()
            .and_then(|s| s.parse::<u64>().ok())
            .ok_or_else(|| bad(0, "a sequence number"))?;
        let value = |k: usize| -> Result<f64, ReplayError> {
            std::str::from_utf8(fields[k].trim_ascii())
                .ok()
                .and_then(|s| s.parse::<f64>().ok())
                .filter(|v| v.is_finite())
                .ok_or_else(|| bad(k, "a finite number"))
        };
        let obs = Observation { seq, ib_a: value(1)?, pwm: value(2)?, rpm: value(3)? };
        let e = estimator.step(obs);

        // ryu / itoa: shortest round-trip text, several times faster than `{}`
        text.clear();
        text.extend_from_slice(ints.format(e.seq).as_bytes());
        for v in
            [e.r_ohm, e.ke_v_per_rpm, e.p_diag[0], e.p_diag[1], e.prediction_error_v, e.excitation]
        {
            text.push(b',');
            text.extend_from_slice(floats.format(v).as_bytes());
        }
        text.extend_from_slice(if e.updated != 0 { b",1" } else { b",0" });
        for v in [
            e.r20_ohm,
            e.r20_norm_ohm,
            e.i_mean_a,
            e.winding_c,
            e.r_var,
            e.r20_var,
            e.r20_norm_var,
            e.ke_var,
            e.i_mean_var,
        ] {
            text.push(b',');
            text.extend_from_slice(floats.format(v).as_bytes());
        }
        text.push(b',');
        if e.since_change != u64::MAX {
            text.extend_from_slice(ints.format(e.since_change).as_bytes());
        }
        text.push(b',');
        let changes = e.counters.changes_detected + e.counters.load_changes_detected;
        text.extend_from_slice(ints.format(changes).as_bytes());
        text.push(b'\n');
        output.write_all(&text).map_err(write_err)?;
        rows += 1;
    }
    output.flush().map_err(write_err)?;
    Ok(ReplaySummary { rows, counters: *estimator.counters() })
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::model::ModelSettings;
    use crate::rls::RlsSettings;

    fn run(input: &str) -> Result<(ReplaySummary, String), ReplayError> {
        let model = ModelSettings { thermal: None, ..ModelSettings::default() };
        let mut est = MotorEstimator::new(RlsSettings::default(), model).unwrap();
        let mut out = Vec::new();
        let s = replay(
            input.as_bytes(),
            Path::new("in.csv"),
            &mut out,
            Path::new("out.csv"),
            &mut est,
        )?;
        Ok((s, String::from_utf8(out).unwrap()))
    }

    fn rows(n: u64) -> String {
        let mut s = format!("{INPUT_HEADER}\n");
        for k in 0..n {
            let pwm = 0.3 + 0.05 * (k % 11) as f64;
            let ibar = 0.5 + 0.3 * (k % 7) as f64;
            let rpm = (pwm * 24.0 - 2.2 * ibar) / 0.04;
            s += &format!("{k},{},0.1,-0.1,{},{pwm},{rpm}\n", k * 20_000_000, ibar * pwm);
        }
        s
    }

    #[test]
    fn writes_one_row_per_frame_and_converges() {
        let (summary, out) = run(&rows(3000)).unwrap();
        assert_eq!(summary.rows, 3000);
        let lines: Vec<&str> = out.lines().collect();
        assert_eq!(lines[0], OUTPUT_HEADER);
        assert_eq!(lines.len(), 3001);
        let last: Vec<&str> = lines[3000].split(',').collect();
        assert_eq!(last[0], "2999");
        let r: f64 = last[1].parse().unwrap();
        assert!((r - 2.2).abs() < 1e-4, "{r}");
        assert_eq!(last[7], "1");
    }

    #[test]
    fn finds_columns_by_name_and_tolerates_crlf_and_trailing_blank() {
        let input = "pwm,rpm,seq,ib_a\r\n0.5,200,0,0.5\r\n0.6,250,1,0.6\r\n\n";
        let (s, out) = run(input).unwrap();
        assert_eq!(s.rows, 2);
        assert_eq!(out.lines().count(), 3);
    }

    #[test]
    fn missing_column_names_file_line_and_column() {
        let e = run("seq,t_sample_ns,ph1_a,ph2_a,ib_a,rpm\n").unwrap_err().to_string();
        assert!(e.starts_with("in.csv: line 1: no column `pwm`"), "{e}");
        assert!(!e.contains('\n'));
    }

    #[test]
    fn unparseable_number_names_file_line_and_column() {
        let input = format!("{INPUT_HEADER}\n0,0,0,0,0.5,0.5,200\n1,0,0,0,0.5,abc,200\n");
        let e = run(&input).unwrap_err().to_string();
        assert!(e.starts_with("in.csv: line 3: column 6 (pwm): \"abc\""), "{e}");
        let input = format!("{INPUT_HEADER}\n0,0,0,0,0.5,NaN,200\n");
        assert!(run(&input).unwrap_err().to_string().contains("column 6 (pwm)"));
        let input = format!("{INPUT_HEADER}\n-1,0,0,0,0.5,0.5,200\n");
        assert!(run(&input).unwrap_err().to_string().contains("line 2: column 1 (seq)"));
    }

    #[test]
    fn short_row_names_the_missing_column() {
        let input = format!("{INPUT_HEADER}\n0,0,0,0,0.5\n");
        let e = run(&input).unwrap_err().to_string();
        assert!(e.starts_with("in.csv: line 2: column 6 (pwm) is missing"), "{e}");
    }

    #[test]
    fn empty_input_is_an_error() {
        assert!(matches!(run(""), Err(ReplayError::Empty { .. })));
    }

    #[test]
    fn counts_low_pwm_and_gaps() {
        let input =
            format!("{INPUT_HEADER}\n0,0,0,0,0.5,0.5,200\n1,0,0,0,0,0.01,0\n5,0,0,0,0.5,0.5,200\n");
        let (s, out) = run(&input).unwrap();
        assert_eq!((s.counters.skipped_low_pwm, s.counters.lost_frames), (1, 3));
        assert!(out.lines().nth(2).unwrap().ends_with(",0"));
    }
}
