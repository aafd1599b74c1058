//! A CSV reader for numeric estimate files, on the `csv` crate: a header
//! record, then one record a line, comma-separated; a field may be quoted
//! (RFC 4180); fields and names are trimmed; blank lines are skipped; a
//! UTF-8 BOM is dropped. Errors name file, line and column, in one line.
//!
//! The line is the file's own (blank lines counted): the `csv` crate's
//! record positions count records rather than lines, so the reader counts
//! the newlines it passes on to it (a few kilobytes ahead at most).

use std::cell::RefCell;
use std::collections::VecDeque;
use std::io::Read;
use std::rc::Rc;

use csv::ByteRecord;

/// Where the newlines read so far are, for the line of a byte offset.
#[derive(Debug, Default)]
struct Newlines {
    /// Bytes passed on.
    read: u64,
    /// Offsets of the newlines passed on but not yet before a record.
    ahead: VecDeque<u64>,
    /// Runs of line ends (`\r`, `\n`) passed on, `[start, end)`, not yet before a record.
    runs: VecDeque<(u64, u64)>,
    /// Where the run of line ends being read began.
    open_run: Option<u64>,
    /// Newlines before the last record asked about.
    before: usize,
    /// A `\r` whose next byte has not been seen yet.
    pending_cr: Option<u64>,
}

impl Newlines {
    fn note(&mut self, bytes: &[u8]) {
        for (i, &b) in bytes.iter().enumerate() {
            let at = self.read + i as u64;
            // A line ends at `\n`, `\r\n` or a `\r` alone (as the csv
            // crate reads it): a `\r` counts once the next byte shows it is
            // not the first half of `\r\n`.
            if let Some(cr) = self.pending_cr.take()
                && b != b'\n'
            {
                self.ahead.push_back(cr);
            }
            if b == b'\n' || b == b'\r' {
                self.open_run.get_or_insert(at);
                if b == b'\n' {
                    self.ahead.push_back(at);
                } else {
                    self.pending_cr = Some(at);
                }
            } else if let Some(start) = self.open_run.take() {
                self.runs.push_back((start, at));
            }
        }
        self.read += bytes.len() as u64;
    }

    /// The 1-based line of the record `csv` says starts at byte `start`.
    /// That may be the first line end after the record before (blank lines
    /// are skipped without a record): the record's text begins after the
    /// run of line ends `start` is in. Offsets must not go back.
    fn line_of(&mut self, start: u64) -> usize {
        while self.runs.front().is_some_and(|&(_, end)| end <= start) {
            self.runs.pop_front();
        }
        let text_start = match self.runs.front() {
            Some(&(a, end)) if a <= start => end,
            _ => start,
        };
        while self.ahead.front().is_some_and(|&o| o < text_start) {
            self.ahead.pop_front();
            self.before += 1;
        }
        self.before + 1
    }
}

/// The input, noting its newlines.
#[derive(Debug)]
struct Counted<R> {
    inner: R,
    newlines: Rc<RefCell<Newlines>>,
}

impl<R: Read> Read for Counted<R> {
    fn read(&mut self, buf: &mut [u8]) -> std::io::Result<usize> {
        let n = self.inner.read(buf)?;
        self.newlines.borrow_mut().note(&buf[..n]);
        Ok(n)
    }
}

use crate::error::CsvError;

/// Reads records one by one and picks named columns.
#[derive(Debug)]
pub struct CsvReader<R> {
    reader: csv::Reader<Counted<R>>,
    newlines: Rc<RefCell<Newlines>>,
    file: String,
    header: Vec<String>,
    header_line: usize,
    line_no: usize,
    record: ByteRecord,
}

fn io_error(file: &str, e: csv::Error) -> CsvError {
    let source = match e.into_kind() {
        csv::ErrorKind::Io(e) => e,
        other => std::io::Error::new(std::io::ErrorKind::InvalidData, format!("{other:?}")),
    };
    CsvError::Io { file: file.to_owned(), source }
}

/// Whether `r` is a line of white space only.
fn is_blank(r: &ByteRecord) -> bool {
    r.len() == 1 && String::from_utf8_lossy(&r[0]).trim().is_empty()
}

impl<R: Read> CsvReader<R> {
    /// Reads the header; `file` names the input in errors.
    pub fn new(input: R, file: &str) -> Result<Self, CsvError> {
        let newlines = Rc::new(RefCell::new(Newlines::default()));
        let reader = csv::ReaderBuilder::new()
            .has_headers(false)
            .flexible(true)
            .from_reader(Counted { inner: input, newlines: newlines.clone() });
        let mut sut = Self {
            reader,
            newlines,
            file: file.to_owned(),
            header: Vec::new(),
            header_line: 1,
            line_no: 1,
            record: ByteRecord::new(),
        };
        if !sut.read()? {
            return Err(CsvError::Field {
                file: file.to_owned(),
                line: 1,
                column: "(header)".to_owned(),
                message: "the file is empty; expected a header line".to_owned(),
            });
        }
        sut.header = sut
            .record
            .iter()
            .map(|f| String::from_utf8_lossy(f).trim_start_matches('\u{feff}').trim().to_owned())
            .collect();
        sut.header_line = sut.line_no;
        Ok(sut)
    }

    /// The next record that is not blank into `self.record`; false at the end.
    fn read(&mut self) -> Result<bool, CsvError> {
        loop {
            let more = self
                .reader
                .read_byte_record(&mut self.record)
                .map_err(|e| io_error(&self.file, e))?;
            if !more {
                return Ok(false);
            }
            if let Some(p) = self.record.position() {
                self.line_no = self.newlines.borrow_mut().line_of(p.byte());
            }
            if !is_blank(&self.record) {
                return Ok(true);
            }
        }
    }

    /// The index of column `name`, or an error naming it.
    pub fn column(&self, name: &str) -> Result<usize, CsvError> {
        self.find(name).ok_or_else(|| CsvError::Field {
            file: self.file.clone(),
            line: self.header_line,
            column: name.to_owned(),
            message: format!("missing from the header (found: {})", self.header.join(",")),
        })
    }

    /// The index of column `name`, if present.
    pub fn find(&self, name: &str) -> Option<usize> {
        self.header.iter().position(|h| h == name)
    }

    /// Advances to the next non-blank record; false at the end.
    pub fn next_record(&mut self) -> Result<bool, CsvError> {
        self.read()
    }

    /// The current record's field in column `col` (by index), trimmed.
    pub fn field(&self, col: usize) -> Result<&str, CsvError> {
        match self.record.get(col) {
            Some(f) => std::str::from_utf8(f)
                .map(str::trim)
                .map_err(|_| self.error(col, "is not UTF-8 text".to_owned())),
            None => Err(self.error(
                col,
                format!(
                    "missing: the line has {} fields, the header {}",
                    self.record.len(),
                    self.header.len()
                ),
            )),
        }
    }

    /// The current record's field in column `col` as a finite number.
    pub fn number(&self, col: usize) -> Result<f64, CsvError> {
        let s = self.field(col)?;
        match s.parse::<f64>() {
            Ok(v) if v.is_finite() => Ok(v),
            _ => Err(self.error(col, format!("{s:?} is not a finite number"))),
        }
    }

    /// An error about column `col` of the current line.
    pub fn error(&self, col: usize, message: String) -> CsvError {
        CsvError::Field {
            file: self.file.clone(),
            line: self.line_no,
            column: self.header.get(col).cloned().unwrap_or_else(|| format!("#{}", col + 1)),
            message,
        }
    }

    /// The current line number (1-based; the header is line 1): where the
    /// current record starts.
    pub fn line_no(&self) -> usize {
        self.line_no
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    proptest::proptest! {
        #[test]
        fn does_not_panic_on_random_bytes(
            bytes in proptest::collection::vec(proptest::num::u8::ANY, 0..400)
        ) {
            if let Ok(mut sut) = CsvReader::new(&bytes[..], "f.csv") {
                let col = sut.find("r_ohm").unwrap_or(0);
                while let Ok(true) = sut.next_record() {
                    let _ = sut.number(col);
                    let _ = sut.field(col + 3);
                }
            }
        }
    }

    proptest::proptest! {
        #[test]
        fn lines_are_the_files_own(
            lines in proptest::collection::vec((0usize..5, proptest::bool::ANY), 0..60)
        ) {
            let kinds = ["", "  ", "1,2", "3", "\"4\",5"];
            let mut text = String::from("a,b\n");
            let mut want = Vec::new();
            for (k, (kind, crlf)) in lines.iter().enumerate() {
                text.push_str(kinds[*kind]);
                text.push_str(if *crlf { "\r\n" } else { "\n" });
                if *kind >= 2 {
                    want.push(k + 2);
                }
            }
            let mut sut = CsvReader::new(text.as_bytes(), "f.csv").unwrap();
            let mut got = Vec::new();
            while sut.next_record().unwrap() {
                got.push(sut.line_no());
            }
            proptest::prop_assert_eq!(got, want);
        }
    }

    /// A reader that hands out a few bytes a read.
    struct Trickle<'a>(&'a [u8], usize);

    impl Read for Trickle<'_> {
        fn read(&mut self, buf: &mut [u8]) -> std::io::Result<usize> {
            self.1 = self.1 % 13 + 1;
            let n = self.1.min(buf.len()).min(self.0.len());
            buf[..n].copy_from_slice(&self.0[..n]);
            self.0 = &self.0[n..];
            Ok(n)
        }
    }

    #[test]
    fn a_lone_carriage_return_ends_a_line() {
        let text = "a,b\r1,2\r\n3,4\r5,6\n";
        let mut sut = CsvReader::new(Box::new(text.as_bytes()) as Box<dyn Read>, "f").unwrap();
        let mut got = Vec::new();
        while sut.next_record().unwrap() {
            got.push(sut.line_no());
        }
        assert_eq!(got, [2, 3, 4]);
        // The fuzzer's find: a header ended by a lone `\r`, then a bad byte.
        let crash: &[u8] = b"seq,r_ohm,ke_v_per_rpm,p_rr,p_kr_ohm\r\x8a2.2\r\n2.5\r\n,1e-3,1e-9\n2,2.3264,0.0297,1e-3,1e-9\n3,3.5,0.04,1e-3,1e-9\n\n4, 2.9 ,0.03,0,0\n";
        if let Ok(mut sut) = CsvReader::new(Box::new(crash) as Box<dyn Read>, "f") {
            while let Ok(true) = sut.next_record() {
                assert!(sut.line_no() >= 2, "a record is never on the header's line");
            }
        }
    }

    #[test]
    fn lines_hold_across_reads_and_buffers() {
        let kinds = ["", "  ", "1,2", "3", "", "\"4\",5", "\r"];
        let mut text = String::from("a,b\r\n");
        let mut want = Vec::new();
        // A lone `\r` ends a line (as the csv crate reads it): "\r" then
        // "\r\n" is two line ends, "\r" then "\n" one.
        let mut line = 2;
        for k in 0..20_000usize {
            let kind = (k * 7919) % kinds.len();
            text.push_str(kinds[kind]);
            let crlf = k % 3 == 0;
            text.push_str(if crlf { "\r\n" } else { "\n" });
            if [2, 3, 5].contains(&kind) {
                want.push(line);
            }
            line += if kinds[kind] == "\r" && crlf { 2 } else { 1 };
        }
        for trickle in [false, true] {
            let mut sut = if trickle {
                CsvReader::new(Box::new(Trickle(text.as_bytes(), 0)) as Box<dyn Read>, "f")
            } else {
                CsvReader::new(Box::new(text.as_bytes()) as Box<dyn Read>, "f")
            }
            .unwrap();
            let mut got = Vec::new();
            while sut.next_record().unwrap() {
                got.push(sut.line_no());
            }
            assert_eq!(got, want, "trickle {trickle}");
        }
    }

    #[test]
    fn picks_columns_and_names_bad_fields() {
        let text = "seq,r_ohm,ke_v_per_rpm\r\n0,2.18,0.03\n\n1,abc,0.03\n2\n";
        let mut sut = CsvReader::new(text.as_bytes(), "f.csv").unwrap();
        let r = sut.column("r_ohm").unwrap();
        assert!(sut.next_record().unwrap());
        assert_eq!(sut.number(r).unwrap(), 2.18);
        assert!(sut.next_record().unwrap());
        let e = sut.number(r).unwrap_err().to_string();
        assert_eq!(e, "f.csv:4: column r_ohm: \"abc\" is not a finite number");
        assert!(sut.next_record().unwrap());
        let e = sut.number(r).unwrap_err().to_string();
        assert_eq!(e, "f.csv:5: column r_ohm: missing: the line has 1 fields, the header 3");
        assert!(!sut.next_record().unwrap());
        let e = sut.column("class").unwrap_err().to_string();
        assert_eq!(
            e,
            "f.csv:1: column class: missing from the header (found: seq,r_ohm,ke_v_per_rpm)"
        );
    }

    #[test]
    fn what_the_hand_written_reader_accepted_still_reads() {
        // BOM, spaces around names and fields, CRLF, blank and white lines,
        // a trailing newline or none, extra fields past the header's
        let text = "\u{feff} seq , r_ohm \r\n 0 , 2.18 \r\n   \r\n\t\n1,2.19,extra\n2,  -3e-1";
        let mut sut = CsvReader::new(text.as_bytes(), "f.csv").unwrap();
        assert_eq!(sut.column("seq").unwrap(), 0);
        let r = sut.column("r_ohm").unwrap();
        let mut got = Vec::new();
        while sut.next_record().unwrap() {
            got.push((sut.line_no(), sut.field(0).unwrap().to_owned(), sut.number(r).unwrap()));
        }
        assert_eq!(
            got,
            [(2, "0".to_owned(), 2.18), (5, "1".to_owned(), 2.19), (6, "2".to_owned(), -0.3)]
        );
    }

    #[test]
    fn quoted_fields_are_read_as_csv() {
        let text = "\"seq\",\"r_ohm\"\n\"0\",\"2.18\"\n";
        let mut sut = CsvReader::new(text.as_bytes(), "f.csv").unwrap();
        let r = sut.column("r_ohm").unwrap();
        assert!(sut.next_record().unwrap());
        assert_eq!(sut.number(r).unwrap(), 2.18);
    }

    #[test]
    fn empty_file_and_bad_bytes_are_one_line_errors() {
        let e = CsvReader::new(&b""[..], "f.csv").unwrap_err().to_string();
        assert_eq!(e, "f.csv:1: column (header): the file is empty; expected a header line");
        let mut sut = CsvReader::new(&b"r_ohm\n\xff\xfe\n"[..], "f.csv").unwrap();
        assert!(sut.next_record().unwrap());
        let e = sut.number(0).unwrap_err().to_string();
        assert_eq!(e, "f.csv:2: column r_ohm: is not UTF-8 text");
        assert_eq!(e.lines().count(), 1);
    }
}
