//! `latency.hlog`: the instance's latency histograms, one interval a
//! second, written by [`runtime::hlog::Hlog`] on a thread of their own.
//!
//! Serialising and compressing an interval takes about a millisecond (the
//! deflate state is set up afresh for each histogram inside
//! `hdrhistogram`), far too long for the thread that handles frames: a
//! frame arriving meanwhile would wait for it. So the frame thread swaps
//! the interval's histograms for an empty set and hands the full one over;
//! the writer writes it, empties it and hands it back. Two sets take turns;
//! nothing is allocated after the start, and the frame thread neither
//! waits nor wakes for it more than once a second.

use std::path::Path;
use std::sync::mpsc::{Receiver, SyncSender, TrySendError};
use std::thread::JoinHandle;
use std::time::Duration;

use hdrhistogram::Histogram;
use runtime::StorageConfig;
use runtime::hlog::Hlog;
use runtime::storage::LogOpenError;

/// One interval for the writer.
struct Interval {
    hists: Vec<Histogram<u64>>,
    start: Duration,
    length: Duration,
}

/// The writer thread of `latency.hlog`.
#[derive(Debug)]
pub struct LatencyLog {
    tx: Option<SyncSender<Interval>>,
    back: Receiver<Vec<Histogram<u64>>>,
    spare: Option<Vec<Histogram<u64>>>,
    handle: Option<JoinHandle<()>>,
    opened_ns: u64,
    skipped: u64,
}

impl std::fmt::Debug for Interval {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        f.debug_struct("Interval").field("start", &self.start).finish_non_exhaustive()
    }
}

impl LatencyLog {
    /// Opens `path` (a new file per run, see [`Hlog::open`]) at `now_ns`
    /// and starts its writer. `like`: the interval histograms, whose empty
    /// copy is the second set.
    pub fn open(
        path: &Path,
        storage: StorageConfig,
        state_dir: &Path,
        like: &[Histogram<u64>],
        now_ns: u64,
    ) -> Result<Self, LogOpenError> {
        let mut hlog = Hlog::open(path, storage, state_dir)?;
        let mut spare: Vec<Histogram<u64>> = like.to_vec();
        spare.iter_mut().for_each(Histogram::reset);
        let (tx, rx) = std::sync::mpsc::sync_channel::<Interval>(1);
        let (back_tx, back) = std::sync::mpsc::sync_channel(2);
        let handle = std::thread::Builder::new()
            .name("latency-log".to_owned())
            .spawn(move || {
                // SIGINT / SIGTERM interrupt the frame thread's wait, not this one.
                let mut signals = nix::sys::signal::SigSet::empty();
                signals.add(nix::sys::signal::Signal::SIGINT);
                signals.add(nix::sys::signal::Signal::SIGTERM);
                let _ = signals.thread_block();
                while let Ok(mut iv) = rx.recv() {
                    hlog.write_interval(&iv.hists, iv.start, iv.length);
                    iv.hists.iter_mut().for_each(Histogram::reset);
                    if back_tx.send(iv.hists).is_err() {
                        break;
                    }
                }
            })
            .map_err(|e| {
                tracing::warn!("latency log: cannot start its writer thread ({e})");
                e
            });
        Ok(Self {
            tx: Some(tx),
            back,
            spare: Some(spare),
            handle: handle.ok(),
            opened_ns: now_ns,
            skipped: 0,
        })
    }

    /// Hands the interval `from_ns`..`to_ns` over to the writer: `interval`
    /// is swapped for an empty set. If the writer still holds the other set
    /// (a disk stalled for over a second), the interval is emptied in place
    /// and not written; returns whether it was handed over.
    pub fn write(&mut self, interval: &mut Vec<Histogram<u64>>, from_ns: u64, to_ns: u64) -> bool {
        let empty = self.spare.take().or_else(|| self.back.try_recv().ok());
        let (Some(empty), Some(tx)) = (empty, &self.tx) else {
            interval.iter_mut().for_each(Histogram::reset);
            self.skipped += 1;
            return false;
        };
        let hists = std::mem::replace(interval, empty);
        let iv = Interval {
            hists,
            start: Duration::from_nanos(from_ns.saturating_sub(self.opened_ns)),
            length: Duration::from_nanos(to_ns.saturating_sub(from_ns)),
        };
        match tx.try_send(iv) {
            Ok(()) => true,
            Err(TrySendError::Full(mut iv) | TrySendError::Disconnected(mut iv)) => {
                iv.hists.iter_mut().for_each(Histogram::reset);
                self.spare = Some(iv.hists);
                self.skipped += 1;
                false
            }
        }
    }

    /// Intervals not written because the writer was behind.
    pub fn skipped(&self) -> u64 {
        self.skipped
    }

    /// Writes what was handed over and stops the writer.
    pub fn finish(mut self) {
        self.stop();
    }

    fn stop(&mut self) {
        self.tx = None;
        if let Some(h) = self.handle.take() {
            let _ = h.join();
        }
    }
}

impl Drop for LatencyLog {
    fn drop(&mut self) {
        self.stop();
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use hdrhistogram::serialization::interval_log::{IntervalLogIterator, LogEntry};

    #[test]
    fn intervals_handed_over_are_written_and_the_sets_take_turns() {
        let dir = tempfile::tempdir().unwrap();
        let mut latency = runtime::latency::Latency::new(20_000_000);
        let path = dir.path().join("latency.hlog");
        let mut sut =
            LatencyLog::open(&path, StorageConfig::default(), dir.path(), &latency.interval, 0)
                .unwrap();
        let mut written = 0;
        for k in 0..5u64 {
            let mut st = [1_000u64; 7];
            st[runtime::latency::E2E] = 6_000_000 + k;
            latency.record(&st);
            // the writer may still hold the other set: then this one is skipped
            for _ in 0..200 {
                if sut.spare.is_some() {
                    break;
                }
                match sut.back.try_recv() {
                    Ok(s) => sut.spare = Some(s),
                    Err(_) => std::thread::sleep(Duration::from_millis(5)),
                }
            }
            written += u64::from(sut.write(
                &mut latency.interval,
                k * 1_000_000_000,
                (k + 1) * 1_000_000_000,
            ));
            assert!(latency.interval.iter().all(Histogram::is_empty), "a fresh set");
        }
        assert_eq!(written + sut.skipped(), 5);
        sut.finish();
        let text = std::fs::read(&path).unwrap();
        let mut intervals = 0;
        for entry in IntervalLogIterator::new(&text) {
            if let LogEntry::Interval(_) = entry.expect("a well-formed hlog") {
                intervals += 1;
            }
        }
        // 7 stages a written interval
        assert_eq!(intervals, written * 7);
        assert!(written >= 1);
    }
}
