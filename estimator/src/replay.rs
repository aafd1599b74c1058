//! `estimator replay`: the same [`MotorEstimator`] offline, over a recording
//! in acquisition's CSV format, one output row per input row.
//!
//! Input header: `seq,t_sample_ns,ph1_a,ph2_a,ib_a,pwm,rpm`. Columns are
//! found by name, so extra or reordered columns are fine; `seq`, `ib_a`,
//! `pwm` and `rpm` are required. Output header: [`OUTPUT_HEADER`]. Both
//! sides go through the `csv` crate (quoted fields, CRLF and blank lines
//! are read as CSV reads them); the numbers are parsed and formatted here
//! (ryu / itoa), so the output is the same text for the same input.

use std::fs::File;
use std::io::{self, Read, Write};
use std::path::{Path, PathBuf};
use std::time::Instant;

use runtime::args::EstimatorArgs;
use shared::{Estimate, EstimatorCounters};

use crate::model::MotorEstimator;
use crate::observation::Observation;

/// The header acquisition writes.
pub const INPUT_HEADER: &str = shared::messages::FRAMES_CSV_HEADER;

/// The header replay writes: θ̂, the diagonal of P, the a-priori prediction
/// error (V), the excitation measure and whether the row updated θ̂.
pub const OUTPUT_HEADER: &str = "seq,r_ohm,ke_v_per_rpm,p_rr,p_kk,prediction_error_v,excitation,updated,\
r20_ohm,r20_norm_ohm,i_mean_a,winding_c,r_var,r20_var,r20_norm_var,ke_var,i_mean_var,since_change,changes,gate,\
delta_r_ohm,delta_r_sd,delta_i_a,delta_i_sd,rpm_mean";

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

/// Read and write buffers (each side).
const BUFFER: usize = 1 << 20;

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
    replay(reader, input, writer, output, estimator)
}

/// The input side: records of the frames CSV, with their line numbers.
struct Rows<'p, R: Read> {
    csv: csv::Reader<R>,
    path: &'p Path,
    /// Line of the last record read (1 = the first line).
    line: u64,
}

impl<R: Read> Rows<'_, R> {
    /// Reads the next record that is not a blank line into `record`;
    /// false at the end.
    fn next(&mut self, record: &mut csv::ByteRecord) -> Result<bool, ReplayError> {
        loop {
            match self.csv.read_byte_record(record) {
                Ok(false) => return Ok(false),
                Ok(true) => {
                    self.line = record.position().map_or(self.line + 1, csv::Position::line);
                    // a line of blanks only (the csv crate skips empty lines itself)
                    if record.len() == 1 && record[0].trim_ascii().is_empty() {
                        continue;
                    }
                    return Ok(true);
                }
                Err(e) => {
                    let line = e.position().map_or(self.line + 1, csv::Position::line);
                    let source = match e.into_kind() {
                        csv::ErrorKind::Io(e) => e,
                        other => io::Error::new(io::ErrorKind::InvalidData, format!("{other:?}")),
                    };
                    return Err(ReplayError::Read { path: self.path.to_owned(), line, source });
                }
            }
        }
    }
}

/// Where the [`REQUIRED`] columns are, from the header.
struct Columns {
    /// Column of each of [`REQUIRED`].
    index: [usize; 4],
    /// Fields in the header.
    width: usize,
}

impl Columns {
    fn of(header: &csv::ByteRecord, path: &Path) -> Result<Self, ReplayError> {
        let mut index = [0usize; 4];
        for (slot, name) in index.iter_mut().zip(REQUIRED) {
            *slot = header
                .iter()
                .position(|h| h.trim_ascii() == name.as_bytes())
                .ok_or(ReplayError::MissingColumn { path: path.to_owned(), column: name })?;
        }
        Ok(Self { index, width: header.len() })
    }

    /// The observation in `record`, line `line` of `path`.
    fn observation(
        &self,
        record: &csv::ByteRecord,
        line: u64,
        path: &Path,
    ) -> Result<Observation, ReplayError> {
        let index = &self.index;
        let count = record.len();
        if let Some((k, &col)) =
            index.iter().enumerate().filter(|(_, c)| **c >= count).min_by_key(|(_, c)| **c)
        {
            return Err(ReplayError::MissingField {
                path: path.to_owned(),
                line,
                column: col + 1,
                name: REQUIRED[k],
                found: count,
                expected: self.width,
            });
        }
        let field = |k: usize| &record[index[k]];
        let bad = |k: usize, what: &'static str| ReplayError::BadNumber {
            path: path.to_owned(),
            line,
            column: index[k] + 1,
            name: REQUIRED[k],
            text: String::from_utf8_lossy(field(k)).into_owned(),
            what,
        };
        let text = |k: usize| std::str::from_utf8(field(k).trim_ascii()).ok();
        let seq = text(0)
            .and_then(|s| s.parse::<u64>().ok())
            .ok_or_else(|| bad(0, "a sequence number"))?;
        let value = |k: usize| -> Result<f64, ReplayError> {
            text(k)
                .and_then(|s| s.parse::<f64>().ok())
                .filter(|v| v.is_finite())
                .ok_or_else(|| bad(k, "a finite number"))
        };
        Ok(Observation { seq, ib_a: value(1)?, pwm: value(2)?, rpm: value(3)? })
    }
}

/// Number formatters: ryu / itoa give the shortest round-trip text, several
/// times faster than `{}`.
#[derive(Default)]
struct Numbers {
    floats: ryu::Buffer,
    ints: itoa::Buffer,
}

impl Numbers {
    /// `e` as a row of [`OUTPUT_HEADER`], into `row`.
    fn row(&mut self, row: &mut csv::ByteRecord, e: &Estimate) {
        row.clear();
        row.push_field(self.ints.format(e.seq).as_bytes());
        for v in [
            e.motor.r_ohm,
            e.motor.ke_v_per_rpm,
            e.p_diag[0],
            e.p_diag[1],
            e.prediction_error_v,
            e.excitation,
        ] {
            row.push_field(self.floats.format(v).as_bytes());
        }
        row.push_field(if e.updated != 0 { b"1" } else { b"0" });
        for v in [
            e.r20_ohm,
            e.motor.r20_norm_ohm,
            e.motor.i_mean_a,
            e.motor.winding_c,
            e.r_var,
            e.r20_var,
            e.r20_norm_var,
            e.ke_var,
            e.i_mean_var,
        ] {
            row.push_field(self.floats.format(v).as_bytes());
        }
        // none before the first change
        match e.motor.since_change {
            u64::MAX => row.push_field(b""),
            n => row.push_field(self.ints.format(n).as_bytes()),
        }
        let changes = e.counters.changes_detected + e.counters.load_changes_detected;
        row.push_field(self.ints.format(changes).as_bytes());
        row.push_field(self.ints.format(e.gate).as_bytes());
        let m = &e.motor;
        for v in [m.delta_r_ohm, m.delta_r_sd, m.delta_i_a, m.delta_i_sd, m.rpm_mean] {
            row.push_field(self.floats.format(v).as_bytes());
        }
    }
}

/// Replays CSV from `input` into `output`; the paths only name them in errors.
pub fn replay<R: Read, W: Write>(
    input: R,
    input_path: &Path,
    output: W,
    output_path: &Path,
    estimator: &mut MotorEstimator,
) -> Result<ReplaySummary, ReplayError> {
    let write_err =
        |e: csv::Error| ReplayError::Write { path: output_path.to_owned(), source: e.into() };
    let mut rows = Rows {
        // The header is read as a record (for its line number); rows may
        // be longer or shorter than it (a short one is an error below,
        // naming the column it lacks).
        csv: csv::ReaderBuilder::new()
            .has_headers(false)
            .flexible(true)
            .buffer_capacity(BUFFER)
            .from_reader(input),
        path: input_path,
        line: 0,
    };
    let mut record = csv::ByteRecord::with_capacity(256, 8);
    if !rows.next(&mut record)? {
        return Err(ReplayError::Empty { path: input_path.to_owned() });
    }
    let columns = Columns::of(&record, input_path)?;

    // numbers (ryu, itoa) never need quotes
    let mut out = csv::WriterBuilder::new()
        .quote_style(csv::QuoteStyle::Never)
        .buffer_capacity(BUFFER)
        .from_writer(output);
    out.write_record(OUTPUT_HEADER.split(',')).map_err(write_err)?;
    let mut row = csv::ByteRecord::with_capacity(320, 19);
    let mut numbers = Numbers::default();
    let mut rows_done = 0u64;
    while rows.next(&mut record)? {
        let e = estimator.step(columns.observation(&record, rows.line, input_path)?);
        numbers.row(&mut row, &e);
        out.write_byte_record(&row).map_err(write_err)?;
        rows_done += 1;
    }
    out.flush().map_err(|source| ReplayError::Write { path: output_path.to_owned(), source })?;
    Ok(ReplaySummary { rows: rows_done, counters: *estimator.counters() })
}

/// `estimator replay`: the estimator of `args`'s configuration (as
/// [`crate::resolve`] makes it for a live run) over `input` into `output`,
/// with one line of what it did.
pub fn replay_main(args: &EstimatorArgs, input: &Path, output: &Path) -> anyhow::Result<()> {
    let file = runtime::config::load_for(&args.common.instance, args.common.config.as_deref())?;
    // A replay keeps no state: the state directory is only joined to.
    let opts = crate::config::resolve(&file, args, &std::env::temp_dir())?;
    let mut est = MotorEstimator::new(opts.settings)?;
    let start = Instant::now();
    let summary = replay_files(input, output, &mut est)?;
    let secs = start.elapsed().as_secs_f64();
    let c = summary.counters;
    tracing::info!(
        rows = summary.rows,
        updates = c.updates,
        skipped_low_pwm = c.skipped_low_pwm,
        skipped_low_excitation = c.skipped_low_excitation,
        lost_frames = c.lost_frames,
        covariance_resets = c.covariance_resets,
        trace_clamps = c.trace_clamps,
        seconds = secs,
        frames_per_s = summary.rows as f64 / secs.max(1e-9),
        "replay done"
    );
    Ok(())
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::model::{MotorSettings, Settings};

    fn run(input: &str) -> Result<(ReplaySummary, String), ReplayError> {
        let motor = MotorSettings { thermal_model: false, ..MotorSettings::default() };
        let mut est = MotorEstimator::new(Settings { motor, ..Settings::default() }).unwrap();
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
    fn line_numbers_count_blank_lines_and_crlf() {
        let input =
            format!("{INPUT_HEADER}\r\n0,0,0,0,0.5,0.5,200\r\n\r\n   \n1,0,0,0,0.5,x,200\n");
        let e = run(&input).unwrap_err().to_string();
        assert!(
            e.starts_with("in.csv: line 5: column 6 (pwm): \"x\" is not a finite number"),
            "{e}"
        );
    }

    #[test]
    fn quoted_fields_are_read_as_csv() {
        let input = format!("{INPUT_HEADER}\n\"0\",0,0,0,\"0.5\",0.5,200\n");
        let (s, _) = run(&input).unwrap();
        assert_eq!(s.rows, 1);
    }

    #[test]
    fn output_is_the_same_text_as_before_the_csv_crate() {
        // written by the hand-made writer this replaced (ryu and itoa
        // text, `\n` ends, no quotes, an empty since_change before a change)
        let input = format!(
            "{INPUT_HEADER}\n0,0,0.1,-0.1,0.25,0.5,225\n1,20000000,0.1,-0.1,0.6,0.6,280\n\
             2,40000000,0.1,-0.1,0,0.01,0\n5,100000000,0.1,-0.1,1.2,0.8,412\n"
        );
        // (frame 1 jumps from frame 0 further than a motor can: the gate
        // holds it out, column `gate` = 1)
        let expect = [
            "0,0.0,0.0,100.0,0.01,12.0,0.0,0,NaN,NaN,0.49505930810511095,NaN,NaN,NaN,NaN,NaN,NaN,,0,0",
            "1,0.0,0.0,100.0,0.01,14.399999999999999,0.0,0,NaN,NaN,0.49505930810511095,NaN,NaN,NaN,NaN,NaN,NaN,,0,1",
            "2,0.0,0.0,100.0,0.01,0.0,0.0,0,NaN,NaN,0.49505930810511095,NaN,NaN,NaN,NaN,NaN,NaN,,0,0",
            "5,1.4973173843383407,0.04112631748982643,88.31103903876058,0.0011750952148295612,19.200000000000003,0.03134570126320302,1,NaN,NaN,0.9955377398845064,NaN,NaN,NaN,NaN,NaN,NaN,,0,0",
        ];
        let (_, out) = run(&input).unwrap();
        let mut lines = out.lines();
        assert_eq!(lines.next(), Some(OUTPUT_HEADER));
        // the columns of then, each as it was; those appended since follow
        let then: Vec<String> =
            lines.map(|l| l.split(',').take(20).collect::<Vec<_>>().join(",")).collect();
        assert_eq!(then, expect);
        assert!(out.ends_with('\n') && !out.contains('"'));
    }

    #[test]
    fn a_read_error_names_the_file_and_line() {
        struct Broken(Option<Vec<u8>>);
        impl Read for Broken {
            fn read(&mut self, buf: &mut [u8]) -> io::Result<usize> {
                match self.0.take() {
                    Some(head) => {
                        buf[..head.len()].copy_from_slice(&head);
                        Ok(head.len())
                    }
                    None => Err(io::Error::other("device gone")),
                }
            }
        }
        let head = format!("{INPUT_HEADER}\n0,0,0,0,0.5,0.5,200\n").into_bytes();
        let motor = MotorSettings { thermal_model: false, ..MotorSettings::default() };
        let mut est = MotorEstimator::new(Settings { motor, ..Settings::default() }).unwrap();
        let e =
            replay(Broken(Some(head)), Path::new("in.csv"), io::sink(), Path::new("o"), &mut est)
                .unwrap_err()
                .to_string();
        assert_eq!(e, "in.csv: line 3: cannot read it (device gone)");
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
        // the gate's column: not gated
        assert_eq!(out.lines().nth(2).unwrap().split(',').nth(19), Some("0"));
    }
}
