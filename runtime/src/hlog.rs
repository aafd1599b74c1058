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
use hdrhistogram::serialization::interval_log::{IntervalLogWriterBuilder, Tag};
use hdrhistogram::serialization::{Serializer, V2Serializer};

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
    serializer: Deflate,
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
        let mut serializer = Deflate::new();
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

/// The cookie of a compressed V2 histogram (hdrhistogram's
/// `V2_COMPRESSED_COOKIE`, not public there).
const V2_COMPRESSED_COOKIE: u32 = 0x1c84_9304 | 0x10;

/// hdrhistogram's compressed V2 format (cookie, length, zlib of the V2
/// encoding), byte for byte what its `V2DeflateSerializer` writes and every
/// HdrHistogram tool reads, but with one zlib stream kept and reset per
/// histogram: hdrhistogram's makes a new compressor for each, about 150 µs
/// apiece, most of the classifier's once-a-second cost.
struct Deflate {
    v2: V2Serializer,
    raw: Vec<u8>,
    out: Vec<u8>,
    zlib: flate2::Compress,
}

impl Deflate {
    fn new() -> Self {
        Self {
            v2: V2Serializer::new(),
            raw: Vec::new(),
            out: Vec::new(),
            zlib: flate2::Compress::new(flate2::Compression::default(), true),
        }
    }
}

impl Serializer for Deflate {
    type SerializeError = std::io::Error;

    fn serialize<T: hdrhistogram::Counter, W: std::io::Write>(
        &mut self,
        h: &Histogram<T>,
        writer: &mut W,
    ) -> Result<usize, std::io::Error> {
        self.raw.clear();
        self.v2.serialize(h, &mut self.raw).map_err(|e| std::io::Error::other(format!("{e:?}")))?;
        self.out.clear();
        self.out.extend_from_slice(&V2_COMPRESSED_COOKIE.to_be_bytes());
        self.out.extend_from_slice(&[0; 4]);
        self.zlib.reset();
        loop {
            self.out.reserve(self.raw.len() / 2 + 64);
            let done = self.zlib.total_in() as usize;
            let status = self
                .zlib
                .compress_vec(&self.raw[done..], &mut self.out, flate2::FlushCompress::Finish)
                .map_err(std::io::Error::other)?;
            if status == flate2::Status::StreamEnd {
                break;
            }
        }
        let len = u32::try_from(self.out.len() - 8).map_err(std::io::Error::other)?;
        self.out[4..8].copy_from_slice(&len.to_be_bytes());
        writer.write_all(&self.out)?;
        Ok(self.out.len())
    }
}

fn begin<'a, 'b>(
    out: &'a mut Vec<u8>,
    serializer: &'b mut Deflate,
    start: SystemTime,
) -> Option<hdrhistogram::serialization::interval_log::IntervalLogWriter<'a, 'b, Vec<u8>, Deflate>>
{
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
    fn histograms_are_written_as_hdrhistogram_writes_them() {
        let mut h = Histogram::<u64>::new_with_bounds(1, 60_000_000_000, 3).unwrap();
        let mut ours = Deflate::new();
        let mut theirs = hdrhistogram::serialization::V2DeflateSerializer::new();
        for round in 0..3u64 {
            for k in 0..500 {
                h.record(1 + k * k * 997 + round * 13).unwrap();
            }
            let (mut a, mut b) = (Vec::new(), Vec::new());
            ours.serialize(&h, &mut a).unwrap();
            theirs.serialize(&h, &mut b).unwrap();
            assert_eq!(a, b, "round {round}: the same bytes as hdrhistogram's serializer");
            let back: Histogram<u64> = hdrhistogram::serialization::Deserializer::new()
                .deserialize(&mut a.as_slice())
                .unwrap();
            assert_eq!(back, h);
        }
    }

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
