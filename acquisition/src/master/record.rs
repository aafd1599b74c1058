//! `--record`: the decoded frames as CSV in physical units, the input of
//! `estimator replay`. Header `seq,t_sample_ns,ph1_a,ph2_a,ib_a,pwm,rpm`.
//!
//! Off the frame path: the frame loop hands each frame to a
//! [`runtime::LogThread`] (never waiting in real time; a full queue counts a
//! dropped row), which formats the lines with the `csv` crate
//! ([`RowFormatter`]) and writes them whole into a
//! rotating [`runtime::RotatingLog`] under the instance's disk budget. A
//! full disk pauses the record, counts the rows not written and resumes by
//! itself; it never stops acquisition.

use std::io::Write;
use std::path::Path;
use std::sync::Arc;

use runtime::storage::LogOpenError;
use runtime::{LogStats, LogThread, RotatingLog, StorageConfig};
use shared::Frame;

/// The CSV header (without newline).
pub const HEADER: &str = shared::messages::FRAMES_CSV_HEADER;

/// Frames the queue to the writer holds: 20 s at 20 ms.
const QUEUE: usize = 1024;

/// Formats frames as rows of the record with the `csv` crate: the field
/// separators, quoting (never needed: every field is a number) and line
/// ends are the crate's; each number is the same text as always, an
/// integer in decimal and an f64 as its `Display` (the shortest text that
/// reads back to the same value, never an exponent), so a record stays
/// byte for byte what `estimator replay` and older records have.
///
/// The writer and the scratch for a number live as long as the formatter,
/// so a row allocates nothing once they have grown.
#[derive(Debug)]
pub struct RowFormatter {
    csv: csv::Writer<Pending>,
    field: Vec<u8>,
}

/// What the csv writer flushed and the row buffer has not taken yet.
/// (`csv::Writer` lends its inner writer only by shared reference.)
#[derive(Debug, Default)]
struct Pending(std::cell::RefCell<Vec<u8>>);

impl Write for Pending {
    fn write(&mut self, bytes: &[u8]) -> std::io::Result<usize> {
        self.0.get_mut().extend_from_slice(bytes);
        Ok(bytes.len())
    }

    fn flush(&mut self) -> std::io::Result<()> {
        Ok(())
    }
}

impl Default for RowFormatter {
    fn default() -> Self {
        Self::new()
    }
}

impl RowFormatter {
    /// A formatter with no header of its own (the record's file has it).
    pub fn new() -> Self {
        let csv = csv::WriterBuilder::new()
            .has_headers(false)
            .terminator(csv::Terminator::Any(b'\n'))
            .quote_style(csv::QuoteStyle::Necessary)
            .buffer_capacity(256)
            .from_writer(Pending(std::cell::RefCell::new(Vec::with_capacity(256))));
        Self { csv, field: Vec::with_capacity(64) }
    }

    /// Appends the CSV line of `f` (with its newline) to `buf`.
    pub fn append(&mut self, buf: &mut Vec<u8>, f: &Frame) {
        self.field(f.seq);
        self.field(f.stamps.sample_ns);
        for v in [f.ph1_a, f.ph2_a, f.ib_a, f.pwm, f.rpm] {
            self.field(v);
        }
        // Writing into a Vec cannot fail.
        let _ = self.csv.write_record(None::<&[u8]>);
        let _ = self.csv.flush();
        let mut row = self.csv.get_ref().0.borrow_mut();
        buf.extend_from_slice(&row);
        row.clear();
    }

    /// One field: `v`'s `Display` text.
    fn field(&mut self, v: impl std::fmt::Display) {
        self.field.clear();
        let _ = write!(self.field, "{v}");
        let _ = self.csv.write_field(&self.field);
    }
}

/// A record that cannot be started.
#[derive(Debug, thiserror::Error)]
pub enum RecordError {
    /// The file cannot be opened (a wrong path, not a full disk).
    #[error(transparent)]
    Open(#[from] LogOpenError),
    /// The writer thread cannot be started.
    #[error("frame record: cannot start its writer thread ({0})")]
    Thread(std::io::Error),
}

/// The frame record and its writer thread.
#[derive(Debug)]
pub struct Recorder {
    thread: LogThread<Frame>,
}

impl Recorder {
    /// Opens `path` (appending to a record with the same header, repairing
    /// a torn last line) and starts the writer. `lossless`: wait for room
    /// in the queue instead of dropping (fast runs).
    pub fn open(
        path: &Path,
        storage: StorageConfig,
        state_dir: &Path,
        lossless: bool,
    ) -> Result<Self, RecordError> {
        let log = RotatingLog::open("frame record", path, HEADER, storage, state_dir)?;
        let mut rows = RowFormatter::new();
        let thread =
            LogThread::spawn("frame-record", log, QUEUE, lossless, move |f: &Frame, buf| {
                rows.append(buf, f);
                1
            })
            .map_err(RecordError::Thread)?;
        Ok(Self { thread })
    }

    /// Hands one frame to the writer (never waits in real time).
    pub fn push(&self, f: &Frame) {
        self.thread.send(*f);
    }

    /// The record's counters.
    pub fn stats(&self) -> &Arc<LogStats> {
        self.thread.stats()
    }

    /// Writes what is queued, syncs, stops the writer.
    pub fn finish(self) {
        self.thread.finish();
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use shared::{RawCodes, Stamps};

    /// What the record wrote by hand before the `csv` crate.
    fn by_hand(buf: &mut Vec<u8>, f: &Frame) {
        let _ = writeln!(
            buf,
            "{},{},{},{},{},{},{}",
            f.seq, f.stamps.sample_ns, f.ph1_a, f.ph2_a, f.ib_a, f.pwm, f.rpm
        );
    }

    fn frame(seq: u64, sample_ns: u64, v: [f64; 5]) -> Frame {
        Frame {
            seq,
            stamps: Stamps { sample_ns, ..Stamps::default() },
            raw: RawCodes::default(),
            ph1_a: v[0],
            ph2_a: v[1],
            ib_a: v[2],
            pwm: v[3],
            rpm: v[4],
        }
    }

    #[test]
    fn rows_are_byte_for_byte_the_hand_written_ones() {
        let sc = shared::Scaling::default();
        let mut frames = Vec::new();
        // Every code the scaling can produce, in every column.
        for code in 0..=1023u16 {
            let raw = shared::RawFrame {
                ph1: code,
                ph2: 1023 - code,
                ib: code,
                pwm: (code % 256) as u8,
                rpm: (code / 4) as u8,
            };
            let s = sc.to_physical(&raw);
            frames.push(frame(
                u64::from(code),
                1_000_000_007 * u64::from(code),
                [s.ph1_a, s.ph2_a, s.ib_a, s.pwm, s.rpm],
            ));
        }
        // And the odd ones: no exponent, negative zero, non-finite, extremes.
        let odd = [
            0.0,
            -0.0,
            1.0,
            -1.0,
            0.1,
            1e-7,
            1e21,
            -1e-300,
            f64::MAX,
            f64::MIN_POSITIVE,
            f64::NAN,
            f64::INFINITY,
            f64::NEG_INFINITY,
            0.30000000000000004,
        ];
        for (i, &v) in odd.iter().enumerate() {
            frames.push(frame(u64::MAX - i as u64, u64::MAX, [v, -v, v, v, v]));
        }
        let mut fmt = RowFormatter::new();
        let (mut ours, mut theirs) = (Vec::new(), Vec::new());
        for f in &frames {
            fmt.append(&mut ours, f);
            by_hand(&mut theirs, f);
        }
        assert_eq!(String::from_utf8(ours).unwrap(), String::from_utf8(theirs).unwrap());
    }

    #[test]
    fn a_record_reads_back_under_its_header() {
        let mut buf = format!("{HEADER}\n").into_bytes();
        let mut fmt = RowFormatter::default();
        for k in 0..3u64 {
            fmt.append(&mut buf, &frame(k, 5_729_166 + k, [0.02, -10.24, 0.5, 0.2, 1020.0]));
        }
        let mut r = csv::Reader::from_reader(buf.as_slice());
        assert_eq!(r.headers().unwrap().iter().collect::<Vec<_>>().join(","), HEADER);
        let rows: Vec<csv::StringRecord> = r.records().map(Result::unwrap).collect();
        assert_eq!(rows.len(), 3);
        assert_eq!(&rows[2][0], "2");
        assert_eq!(&rows[2][1], "5729168");
        assert_eq!(&rows[2][3], "-10.24");
        assert_eq!(rows[2][6].parse::<f64>().unwrap(), 1020.0);
    }
}
