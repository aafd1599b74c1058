//! A small CSV reader for numeric estimate files: a header line, then one
//! record a line, comma-separated, no quoting. Errors name file, line and
//! column.

use std::io::BufRead;

use crate::error::CsvError;

/// Reads records line by line and picks named columns.
#[derive(Debug)]
pub struct CsvReader<R> {
    input: R,
    file: String,
    header: Vec<String>,
    line_no: usize,
    line: String,
    fields: Vec<(usize, usize)>,
}

impl<R: BufRead> CsvReader<R> {
    /// Reads the header; `file` names the input in errors.
    pub fn new(mut input: R, file: &str) -> Result<Self, CsvError> {
        let mut line = String::new();
        let n = input
            .read_line(&mut line)
            .map_err(|source| CsvError::Io { file: file.to_owned(), source })?;
        if n == 0 {
            return Err(CsvError::Field {
                file: file.to_owned(),
                line: 1,
                column: "(header)".to_owned(),
                message: "the file is empty; expected a header line".to_owned(),
            });
        }
        let header = line
            .trim_end_matches(['\n', '\r'])
            .trim_start_matches('\u{feff}')
            .split(',')
            .map(|s| s.trim().to_owned())
            .collect();
        Ok(Self { input, file: file.to_owned(), header, line_no: 1, line, fields: Vec::new() })
    }

    /// The index of column `name`, or an error naming it.
    pub fn column(&self, name: &str) -> Result<usize, CsvError> {
        self.find(name).ok_or_else(|| CsvError::Field {
            file: self.file.clone(),
            line: 1,
            column: name.to_owned(),
            message: format!("missing from the header (found: {})", self.header.join(",")),
        })
    }

    /// The index of column `name`, if present.
    pub fn find(&self, name: &str) -> Option<usize> {
        self.header.iter().position(|h| h == name)
    }

    /// Advances to the next non-empty record; false at the end.
    pub fn next_record(&mut self) -> Result<bool, CsvError> {
        loop {
            self.line.clear();
            let n = self
                .input
                .read_line(&mut self.line)
                .map_err(|source| CsvError::Io { file: self.file.clone(), source })?;
            if n == 0 {
                return Ok(false);
            }
            self.line_no += 1;
            let text = self.line.trim_end_matches(['\n', '\r']);
            if text.trim().is_empty() {
                continue;
            }
            self.fields.clear();
            let mut start = 0;
            for (i, b) in text.bytes().enumerate() {
                if b == b',' {
                    self.fields.push((start, i));
                    start = i + 1;
                }
            }
            self.fields.push((start, text.len()));
            return Ok(true);
        }
    }

    /// The current record's field in column `col` (by index), trimmed.
    pub fn field(&self, col: usize) -> Result<&str, CsvError> {
        match self.fields.get(col) {
            Some(&(a, b)) => Ok(self.line[a..b].trim()),
            None => Err(self.error(
                col,
                format!(
                    "missing: the line has {} fields, the header {}",
                    self.fields.len(),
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

    /// The current line number (1-based; the header is line 1).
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
        assert!(e.starts_with("f.csv:5: column r_ohm: missing"), "{e}");
        assert!(!sut.next_record().unwrap());
        let e = sut.column("class").unwrap_err().to_string();
        assert!(e.starts_with("f.csv:1: column class: missing from the header"), "{e}");
    }
}
