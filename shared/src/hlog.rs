//! The latency histograms as an HdrHistogram interval log (`latency.hlog`),
//! one tagged histogram per stage per second, written whole-line into a
//! rotating [`crate::RotatingLog`]: every file, rotated or current, starts
//! with the same header (comment, `#[StartTime]`, `#[BaseTime]`, legend),
//! so each one reads on its own in any HdrHistogram tool.

use std::path::Path;
use std::time::{Duration, SystemTime};

use crate::storage::LogOpenError;
use crate::{RotatingLog, StorageConfig};
use hdrhistogram::Histogram;
use hdrhistogram::serialization::V2DeflateSerializer;
use hdrhistogram::serialization::interval_log::{IntervalLogWriterBuilder, Tag};

/// Tags of the stages, in [`crate::latency::STAGES`] order.
pub const TAGS: [&str; 8] = [
    "wire",
    "acquisition",
    "hop-frames",
    "estimator",
    "hop-estimates",
    "classifier",
    "end-to-end",
    "hop-diagnosis",
];

/// The `.hlog` writer.
pub struct Hlog {
    log: RotatingLog,
    start: SystemTime,
    serializer: V2DeflateSerializer,
    scratch: Vec<u8>,
    header_len: usize,
}

impl std::fmt::Debug for Hlog {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        f.debug_struct("Hlog").field("log", &self.log).field("start", &self.start).finish()
    }
}

const COMMENT: &str = "fdi latency per stage [ns]; tags name the stages";

impl Hlog {
    /// Opens `path` under the instance's budget; intervals are timed from now.
    pub fn open(
        path: &Path,
        storage: StorageConfig,
        state_dir: &Path,
    ) -> Result<Self, LogOpenError> {
        let start = SystemTime::now();
        let mut serializer = V2DeflateSerializer::new();
        let mut scratch = Vec::new();
        begin(&mut scratch, &mut serializer, start);
        let header = String::from_utf8_lossy(&scratch).trim_end_matches('\n').to_owned();
        let header_len = scratch.len();
        // Each run's intervals count from its own start: a new file per run.
        let log = RotatingLog::open_new_file("latency log", path, &header, storage, state_dir)?;
        Ok(Self { log, start, serializer, scratch, header_len })
    }

    /// Writes one interval: every non-empty histogram of `hists` (in
    /// [`TAGS`] order) from `start` (since the log began) for `length`.
    pub fn write_interval(&mut self, hists: &[Histogram<u64>], start: Duration, length: Duration) {
        self.scratch.clear();
        let mut rows = 0;
        {
            let Some(mut w) = begin(&mut self.scratch, &mut self.serializer, self.start) else {
                return;
            };
            for (h, tag) in hists.iter().zip(TAGS) {
                if !h.is_empty() && w.write_histogram(h, start, length, Tag::new(tag)).is_ok() {
                    rows += 1;
                }
            }
        }
        if rows > 0 && self.scratch.len() > self.header_len {
            self.log.write_rows(&self.scratch[self.header_len..], rows);
        }
    }
}

/// The histograms tagged `tag` in the interval log `path` whose intervals
/// start in `[from, to)` (times since the log began), added up; `None` if
/// the file cannot be read or holds no such interval.
pub fn read_tag(path: &Path, tag: &str, from: Duration, to: Duration) -> Option<Histogram<u64>> {
    use hdrhistogram::serialization::Deserializer;
    use hdrhistogram::serialization::interval_log::{IntervalLogIterator, LogEntry};
    let text = std::fs::read(path).ok()?;
    let mut total: Option<Histogram<u64>> = None;
    let mut de = Deserializer::new();
    for entry in IntervalLogIterator::new(&text) {
        let Ok(LogEntry::Interval(i)) = entry else { continue };
        if i.tag().map(|t| t.as_str()) != Some(tag) {
            continue;
        }
        let start = i.start_timestamp();
        if start < from || start >= to {
            continue;
        }
        use base64::Engine as _;
        let encoded = i.encoded_histogram();
        let Ok(bytes) = base64::engine::general_purpose::STANDARD.decode(encoded) else { continue };
        let Ok(h) = de.deserialize::<u64, _>(&mut bytes.as_slice()) else { continue };
        match &mut total {
            Some(t) => {
                let _ = t.add(&h);
            }
            None => {
                let mut t = Histogram::<u64>::new_with_bounds(1, 60_000_000_000, 3).ok()?;
                let _ = t.add(&h);
                total = Some(t);
            }
        }
    }
    total
}

fn begin<'a, 'b>(
    out: &'a mut Vec<u8>,
    serializer: &'b mut V2DeflateSerializer,
    start: SystemTime,
) -> Option<
    hdrhistogram::serialization::interval_log::IntervalLogWriter<
        'a,
        'b,
        Vec<u8>,
        V2DeflateSerializer,
    >,
> {
    IntervalLogWriterBuilder::new()
        .add_comment(COMMENT)
        .with_start_time(start)
        .with_base_time(start)
        .begin_log_with(out, serializer)
        .ok()
}

#[cfg(test)]
mod tests {
    use super::*;
    use hdrhistogram::serialization::interval_log::{IntervalLogIterator, LogEntry};

    #[test]
    fn every_file_reads_as_an_interval_log() {
        let dir = std::env::temp_dir().join(format!("fdi-hlog-{}", std::process::id()));
        let _ = std::fs::remove_dir_all(&dir);
        std::fs::create_dir_all(&dir).unwrap();
        let storage = StorageConfig { max_bytes: 64 * 4096, file_bytes: 4096 };
        let mut sut = Hlog::open(&dir.join("latency.hlog"), storage, &dir).unwrap();
        let mut h = Histogram::<u64>::new_with_bounds(1, 60_000_000_000, 3).unwrap();
        for k in 0..200u64 {
            h.reset();
            h.record(1_000 + k * 37).unwrap();
            h.record(6_000_000 + k).unwrap();
            sut.write_interval(
                std::slice::from_ref(&h),
                Duration::from_secs(k),
                Duration::from_secs(1),
            );
        }
        let mut files = 0;
        let mut intervals = 0;
        for e in std::fs::read_dir(&dir).unwrap().flatten() {
            let text = std::fs::read(e.path()).unwrap();
            files += 1;
            for entry in IntervalLogIterator::new(&text) {
                if let LogEntry::Interval(i) = entry.expect("a well-formed hlog") {
                    assert_eq!(i.tag().map(|t| t.as_str().to_owned()), Some("wire".to_owned()));
                    intervals += 1;
                }
            }
        }
        assert!(files > 1, "it rotated");
        assert!(intervals > 0);
        std::fs::remove_dir_all(&dir).unwrap();
    }
}
