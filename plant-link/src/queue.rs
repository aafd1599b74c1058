//! The store-and-forward queue of events: a bounded JSON-lines file in the
//! instance's state directory (`mqtt-queue.jsonl`), so that neither a
//! broker outage nor a restart of the plant link loses an event.
//!
//! Lines, oldest first:
//! - an event: its published payload itself, a JSON object with `"seq": N`
//!   (N increasing by one per event, for good: a subscriber spots a QoS 1
//!   duplicate by a seq it has seen);
//! - `{"done":N}`: every event up to seq N is finished with (acknowledged by
//!   the broker, or dropped as the oldest of a full queue);
//! - after a compaction, a first line `{"done":N,"last":{…}}` that keeps
//!   the last event written (so that seq and the next event's `before` go
//!   on from it even when no event is left).
//!
//! Durability: an event is appended and `fdatasync`ed before it is sent
//! (one sync per event: events are rare, one per change of class or
//! state); `done` lines are written but not synced, so a crash can only
//! make an acknowledged event be sent once more (a QoS 1 duplicate, same
//! seq), never lose one. The file is compacted (rewritten to a temporary
//! file, synced, renamed over, directory synced) when it holds more
//! finished lines than live ones. A torn last line (power loss) is cut at
//! open; a line that is not JSON is skipped and counted.

use std::collections::VecDeque;
use std::fs::{File, OpenOptions};
use std::io::{Read, Write};
use std::path::{Path, PathBuf};

/// The queue file's name in the state directory.
pub const FILE_NAME: &str = "mqtt-queue.jsonl";

/// Compaction waits for at least this many finished lines.
const COMPACT_MIN: usize = 64;

/// One event waiting for its acknowledgement.
#[derive(Debug, Clone, PartialEq, Eq)]
pub struct Entry {
    /// Its number.
    pub seq: u64,
    /// Its payload (the line without its newline).
    pub payload: String,
    acked: bool,
}

/// A queue file that cannot be used.
#[derive(Debug, thiserror::Error)]
#[error("event queue {path}: cannot {what} ({source}); check that the state directory is writable")]
pub struct QueueError {
    /// The file.
    pub path: PathBuf,
    /// What was being done.
    pub what: &'static str,
    /// Why.
    #[source]
    pub source: std::io::Error,
}

/// What [`EventQueue::push`] did besides adding the event.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Default)]
pub struct Pushed {
    /// The event's seq.
    pub seq: u64,
    /// The queue was full: its oldest event was dropped.
    pub dropped_oldest: bool,
}

/// The on-disk queue of events not yet acknowledged by the broker.
#[derive(Debug)]
pub struct EventQueue {
    path: PathBuf,
    file: File,
    entries: VecDeque<Entry>,
    max: usize,
    /// Highest seq finished with (0: none).
    done: u64,
    next_seq: u64,
    /// The last event written, finished or not.
    last: Option<String>,
    /// Lines in the file now.
    lines: usize,
    /// A write failed: the file may end in a partial line; rewrite it whole.
    broken: bool,
    dropped: u64,
    skipped_lines: u64,
}

/// The largest `seq` (or `done`) a queue line may carry: the largest
/// integer a JSON reader anywhere reads exactly (2^53). A larger one is a
/// damaged line, skipped as not understood (the fuzzer's find: a `seq`
/// of 2^64 − 1 overflowed `next_seq`). At 1000 events a second it is
/// reached after 285 000 years.
pub const SEQ_MAX: u64 = 1 << 53;

fn seq_field(v: &serde_json::Value, key: &str) -> Option<u64> {
    v.get(key).and_then(serde_json::Value::as_u64).filter(|&s| s <= SEQ_MAX)
}

fn parse_line(line: &str) -> Option<serde_json::Value> {
    serde_json::from_str::<serde_json::Value>(line).ok().filter(serde_json::Value::is_object)
}

impl EventQueue {
    /// Opens (or creates) `path`, holding at most `max` events, with the
    /// events a previous run left in it.
    pub fn open(path: &Path, max: usize) -> Result<Self, QueueError> {
        let err = |what, source| QueueError { path: path.to_owned(), what, source };
        let mut file = OpenOptions::new()
            .read(true)
            .append(true)
            .create(true)
            .open(path)
            .map_err(|e| err("open it", e))?;
        let mut bytes = Vec::new();
        file.read_to_end(&mut bytes).map_err(|e| err("read it", e))?;
        // A torn last line (power loss mid-write) is cut.
        let whole = bytes.iter().rposition(|&b| b == b'\n').map_or(0, |i| i + 1);
        let mut q = Self {
            path: path.to_owned(),
            file,
            entries: VecDeque::new(),
            max: max.max(1),
            done: 0,
            next_seq: 1,
            last: None,
            lines: 0,
            broken: whole != bytes.len(),
            dropped: 0,
            skipped_lines: 0,
        };
        let text = String::from_utf8_lossy(&bytes[..whole]);
        let mut max_seq = 0;
        for line in text.lines().filter(|l| !l.trim().is_empty()) {
            q.lines += 1;
            let Some(v) = parse_line(line) else {
                q.skipped_lines += 1;
                continue;
            };
            if let Some(done) = seq_field(&v, "done") {
                q.done = q.done.max(done);
                if let Some(last) = v.get("last").filter(|l| l.is_object()) {
                    q.last = Some(last.to_string());
                }
                max_seq = max_seq.max(done);
            } else if let Some(seq) = seq_field(&v, "seq") {
                if seq > max_seq {
                    max_seq = seq;
                    q.last = Some(line.to_owned());
                    q.entries.push_back(Entry { seq, payload: line.to_owned(), acked: false });
                }
            } else {
                q.skipped_lines += 1;
            }
        }
        let done = q.done;
        q.entries.retain(|e| e.seq > done);
        while q.entries.len() > q.max {
            q.entries.pop_front();
            q.dropped += 1;
        }
        if let Some(front) = q.entries.front() {
            q.done = q.done.max(front.seq - 1);
        }
        q.next_seq = max_seq + 1;
        if q.broken || q.lines > q.entries.len() + 1 {
            q.compact()?;
        }
        Ok(q)
    }

    /// The next event's seq.
    pub fn next_seq(&self) -> u64 {
        self.next_seq
    }

    /// The last event written (finished or not), to go on from.
    pub fn last_event(&self) -> Option<&str> {
        self.last.as_deref()
    }

    /// The bound: events kept at most.
    pub fn max(&self) -> usize {
        self.max
    }

    /// Events waiting.
    pub fn len(&self) -> usize {
        self.entries.len()
    }

    /// Whether no event waits.
    pub fn is_empty(&self) -> bool {
        self.entries.is_empty()
    }

    /// Events dropped as the oldest of a full queue, since open.
    pub fn dropped(&self) -> u64 {
        self.dropped
    }

    /// Lines of the file that were not understood at open (skipped).
    pub fn skipped_lines(&self) -> u64 {
        self.skipped_lines
    }

    /// The waiting events from `seq` on, oldest first.
    pub fn from_seq(&self, seq: u64) -> impl Iterator<Item = &Entry> {
        let start = self.entries.partition_point(|e| e.seq < seq);
        self.entries.range(start..).filter(|e| !e.acked)
    }

    /// Adds the event `payload`, which must carry `"seq"` = [`Self::next_seq`],
    /// written and synced before this returns. A full queue drops its oldest
    /// event first. On a write error the event is still queued (in memory,
    /// and the file is rewritten at the next success).
    pub fn push(&mut self, payload: String) -> Result<Pushed, QueueError> {
        let seq = self.next_seq;
        self.next_seq += 1;
        let mut out = Pushed { seq, dropped_oldest: false };
        let mut finished = None;
        if self.entries.len() >= self.max
            && let Some(old) = self.entries.pop_front()
        {
            self.dropped += 1;
            out.dropped_oldest = true;
            self.done = self.done.max(old.seq);
            finished = Some(self.done);
        }
        self.last = Some(payload.clone());
        self.entries.push_back(Entry { seq, payload, acked: false });
        if self.broken {
            self.compact()?;
            return Ok(out);
        }
        let mut text = String::new();
        if let Some(done) = finished {
            text.push_str(&format!("{{\"done\":{done}}}\n"));
        }
        // serde_json writes no raw newline: one event, one line.
        text.push_str(self.entries.back().map(|e| e.payload.as_str()).unwrap_or_default());
        text.push('\n');
        self.write(text.as_bytes(), true)?;
        self.lines += 1 + usize::from(finished.is_some());
        self.maybe_compact()?;
        Ok(out)
    }

    /// The broker acknowledged event `seq`: it is finished with once every
    /// event before it is too. Returns whether it was waiting.
    pub fn ack(&mut self, seq: u64) -> Result<bool, QueueError> {
        let i = self.entries.partition_point(|e| e.seq < seq);
        match self.entries.get_mut(i) {
            Some(e) if e.seq == seq && !e.acked => e.acked = true,
            _ => return Ok(false),
        }
        let mut head = None;
        while self.entries.front().is_some_and(|e| e.acked) {
            head = self.entries.pop_front().map(|e| e.seq);
        }
        if let Some(h) = head {
            self.done = self.done.max(h);
            if self.broken {
                self.compact()?;
            } else {
                self.write(format!("{{\"done\":{h}}}\n").as_bytes(), false)?;
                self.lines += 1;
                self.maybe_compact()?;
            }
        }
        Ok(true)
    }

    fn write(&mut self, bytes: &[u8], sync: bool) -> Result<(), QueueError> {
        let r = self
            .file
            .write_all(bytes)
            .and_then(|()| if sync { self.file.sync_data() } else { Ok(()) });
        r.map_err(|source| {
            self.broken = true;
            QueueError { path: self.path.clone(), what: "write it", source }
        })
    }

    fn maybe_compact(&mut self) -> Result<(), QueueError> {
        let dead = self.lines.saturating_sub(self.entries.len() + 1);
        if dead >= COMPACT_MIN.max(self.entries.len()) {
            self.compact()?;
        }
        Ok(())
    }

    /// Rewrites the file as the header and the waiting events: temporary
    /// file, sync, rename, directory sync.
    fn compact(&mut self) -> Result<(), QueueError> {
        let err = |what, source| QueueError { path: self.path.clone(), what, source };
        let tmp = self.path.with_extension("jsonl.tmp");
        let mut text = format!("{{\"done\":{}", self.done);
        if let Some(last) = &self.last {
            text.push_str(",\"last\":");
            text.push_str(last);
        }
        text.push_str("}\n");
        for e in self.entries.iter().filter(|e| !e.acked) {
            text.push_str(&e.payload);
            text.push('\n');
        }
        let write = || -> std::io::Result<File> {
            let mut f = File::create(&tmp)?;
            f.write_all(text.as_bytes())?;
            f.sync_all()?;
            std::fs::rename(&tmp, &self.path)?;
            if let Some(dir) = self.path.parent() {
                File::open(dir)?.sync_all()?;
            }
            OpenOptions::new().append(true).open(&self.path)
        };
        let file = write().map_err(|e| {
            self.broken = true;
            err("rewrite it", e)
        })?;
        self.file = file;
        self.lines = 1 + self.entries.iter().filter(|e| !e.acked).count();
        self.broken = false;
        Ok(())
    }

    /// The file.
    pub fn path(&self) -> &Path {
        &self.path
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    fn ev(seq: u64) -> String {
        format!(
            "{{\"seq\":{seq},\"after\":{{\"class\":null,\"class_name\":null,\"state\":\"changing\"}}}}"
        )
    }

    fn seqs(q: &EventQueue) -> Vec<u64> {
        q.from_seq(0).map(|e| e.seq).collect()
    }

    fn push(q: &mut EventQueue) -> Pushed {
        let s = q.next_seq();
        q.push(ev(s)).unwrap()
    }

    #[test]
    fn events_survive_a_reopen_in_order() {
        let dir = tempfile::tempdir().unwrap();
        let path = dir.path().join(FILE_NAME);
        let mut sut = EventQueue::open(&path, 100).unwrap();
        for _ in 0..5 {
            push(&mut sut);
        }
        drop(sut);
        let sut = EventQueue::open(&path, 100).unwrap();
        assert_eq!(seqs(&sut), [1, 2, 3, 4, 5]);
        assert_eq!(sut.next_seq(), 6);
        assert_eq!(sut.from_seq(4).map(|e| e.seq).collect::<Vec<_>>(), [4, 5]);
        assert_eq!(sut.from_seq(3).next().unwrap().payload, ev(3));
    }

    #[test]
    fn a_seq_past_what_json_reads_exactly_is_a_damaged_line() {
        let dir = tempfile::tempdir().unwrap();
        let path = dir.path().join(FILE_NAME);
        let text = format!("{}\n{{\"seq\":{}}}\n{{\"done\":{}}}\n", ev(1), u64::MAX, SEQ_MAX + 1);
        std::fs::write(&path, text).unwrap();
        let mut sut = EventQueue::open(&path, 100).unwrap();
        assert_eq!((seqs(&sut), sut.next_seq(), sut.skipped_lines()), (vec![1], 2, 2));
        assert_eq!(push(&mut sut).seq, 2);
    }

    #[test]
    fn acked_events_are_removed_in_order_and_stay_removed() {
        let dir = tempfile::tempdir().unwrap();
        let path = dir.path().join(FILE_NAME);
        let mut sut = EventQueue::open(&path, 100).unwrap();
        for _ in 0..5 {
            push(&mut sut);
        }
        assert!(sut.ack(1).unwrap());
        // out of order: 3 is acknowledged but 2 is not, so 3 stays on disk
        assert!(sut.ack(3).unwrap());
        assert!(!sut.ack(3).unwrap(), "twice");
        assert!(!sut.ack(99).unwrap(), "unknown");
        assert_eq!(seqs(&sut), [2, 4, 5]);
        drop(sut);
        let mut sut = EventQueue::open(&path, 100).unwrap();
        assert_eq!(seqs(&sut), [2, 3, 4, 5], "3 is sent again: a duplicate, not a loss");
        sut.ack(2).unwrap();
        sut.ack(3).unwrap();
        drop(sut);
        let sut = EventQueue::open(&path, 100).unwrap();
        assert_eq!(seqs(&sut), [4, 5]);
    }

    #[test]
    fn a_full_queue_drops_its_oldest_and_counts() {
        let dir = tempfile::tempdir().unwrap();
        let path = dir.path().join(FILE_NAME);
        let mut sut = EventQueue::open(&path, 3).unwrap();
        let pushed: Vec<bool> = (0..5).map(|_| push(&mut sut).dropped_oldest).collect();
        assert_eq!(pushed, [false, false, false, true, true]);
        assert_eq!((seqs(&sut), sut.dropped()), (vec![3, 4, 5], 2));
        drop(sut);
        let sut = EventQueue::open(&path, 3).unwrap();
        assert_eq!(seqs(&sut), [3, 4, 5]);
        // a smaller bound at reopen keeps the newest
        drop(sut);
        let sut = EventQueue::open(&path, 2).unwrap();
        assert_eq!((seqs(&sut), sut.next_seq()), (vec![4, 5], 6));
    }

    #[test]
    fn seq_and_the_last_event_go_on_after_everything_was_acked_and_compacted() {
        let dir = tempfile::tempdir().unwrap();
        let path = dir.path().join(FILE_NAME);
        let mut sut = EventQueue::open(&path, 10_000).unwrap();
        for _ in 0..500 {
            let p = push(&mut sut);
            sut.ack(p.seq).unwrap();
        }
        assert!(sut.is_empty());
        drop(sut);
        let lines = std::fs::read_to_string(&path).unwrap().lines().count();
        assert!(lines <= 2 * COMPACT_MIN + 2, "compacted: {lines} lines");
        let sut = EventQueue::open(&path, 10_000).unwrap();
        assert_eq!((sut.len(), sut.next_seq()), (0, 501));
        let last: serde_json::Value = serde_json::from_str(sut.last_event().unwrap()).unwrap();
        assert_eq!(last, serde_json::from_str::<serde_json::Value>(&ev(500)).unwrap());
    }

    #[test]
    fn a_torn_last_line_is_cut_and_garbage_is_skipped() {
        let dir = tempfile::tempdir().unwrap();
        let path = dir.path().join(FILE_NAME);
        std::fs::write(&path, format!("{}\nnot json\n{}\n{{\"seq\":3,\"af", ev(1), ev(2))).unwrap();
        let mut sut = EventQueue::open(&path, 10).unwrap();
        assert_eq!((seqs(&sut), sut.skipped_lines(), sut.next_seq()), (vec![1, 2], 1, 3));
        push(&mut sut);
        drop(sut);
        let sut = EventQueue::open(&path, 10).unwrap();
        assert_eq!((seqs(&sut), sut.skipped_lines()), (vec![1, 2, 3], 0));
    }
}
