//! `--record`: the decoded frames as CSV in physical units, the input of
//! `estimator replay`. Header `seq,t_sample_ns,ph1_a,ph2_a,ib_a,pwm,rpm`.
//!
//! Lines are formatted into a buffer that only ever holds whole lines, and
//! the buffer goes to the file in one write(2) (O_APPEND) at least once a
//! second: a crash loses at most the last second, never leaves half a line.

use std::fs::{File, OpenOptions};
use std::io::{self, Write};
use std::path::{Path, PathBuf};

use shared::Frame;

/// The CSV header.
pub const HEADER: &str = "seq,t_sample_ns,ph1_a,ph2_a,ib_a,pwm,rpm\n";

const CAPACITY: usize = 64 * 1024;
const MAX_LINE: usize = 160;

/// Writes frames as CSV lines.
#[derive(Debug)]
pub struct Recorder {
    file: File,
    path: PathBuf,
    buf: Vec<u8>,
}

impl Recorder {
    /// Creates (or truncates) `path` and writes the header.
    pub fn create(path: &Path) -> io::Result<Self> {
        let mut file = OpenOptions::new().create(true).write(true).truncate(true).open(path)?;
        file.write_all(HEADER.as_bytes())?;
        let file = OpenOptions::new().append(true).open(path)?;
        Ok(Self { file, path: path.to_owned(), buf: Vec::with_capacity(CAPACITY) })
    }

    /// The file.
    pub fn path(&self) -> &Path {
        &self.path
    }

    /// Adds one frame; writes the buffer out first if it is nearly full.
    pub fn push(&mut self, f: &Frame) -> io::Result<()> {
        if self.buf.len() + MAX_LINE > CAPACITY {
            self.flush()?;
        }
        // f64 Display is the shortest text that reads back to the same value.
        writeln!(
            self.buf,
            "{},{},{},{},{},{},{}",
            f.seq, f.stamps.sample_ns, f.ph1_a, f.ph2_a, f.ib_a, f.pwm, f.rpm
        )
    }

    /// Writes the whole lines held, in one write(2).
    pub fn flush(&mut self) -> io::Result<()> {
        if !self.buf.is_empty() {
            self.file.write_all(&self.buf)?;
            self.buf.clear();
        }
        Ok(())
    }
}

impl Drop for Recorder {
    fn drop(&mut self) {
        let _ = self.flush();
    }
}
