//! `--record`: the decoded frames as CSV in physical units, the input of
//! `estimator replay`. Header `seq,t_sample_ns,ph1_a,ph2_a,ib_a,pwm,rpm`.
//!
//! Off the frame path: the frame loop hands each frame to a
//! [`shared::LogThread`] (never waiting in real time; a full queue counts a
//! dropped row), which formats the lines and writes them whole into a
//! rotating [`shared::RotatingLog`] under the instance's disk budget. A
//! full disk pauses the record, counts the rows not written and resumes by
//! itself; it never stops acquisition.

use std::io::Write;
use std::path::Path;
use std::sync::Arc;

use shared::storage::LogOpenError;
use shared::{Frame, LogStats, LogThread, RotatingLog, StorageConfig};

/// The CSV header (without newline).
pub const HEADER: &str = shared::messages::FRAMES_CSV_HEADER;

/// Frames the queue to the writer holds: 20 s at 20 ms.
const QUEUE: usize = 1024;

/// Appends the CSV line of `f`. f64 Display is the shortest text that
/// reads back to the same value.
pub fn format_row(buf: &mut Vec<u8>, f: &Frame) {
    let _ = writeln!(
        buf,
        "{},{},{},{},{},{},{}",
        f.seq, f.stamps.sample_ns, f.ph1_a, f.ph2_a, f.ib_a, f.pwm, f.rpm
    );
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
        let thread = LogThread::spawn("frame-record", log, QUEUE, lossless, |f: &Frame, buf| {
            format_row(buf, f);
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
