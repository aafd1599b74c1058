//! The diagnosis log: one CSV line per diagnosis, appended as it is made.
//!
//! Columns: `seq,motor_time_s,r_ohm,ke_v_per_rpm,class,p0,…,p{n−1},latency_us,instant_class,nearest_class,min_mahalanobis2,sample_ns`.
//!
//! - `class`: the reported class (after hysteresis): its number, `unknown`
//!   (the nearest class is past the χ² bound), or `none` (no class has held
//!   long enough yet, at the start of a run). `instant_class`: this
//!   estimate's own decision, a number or `unknown`.
//! - `motor_time_s`: seconds since the sample instant (`stamps.sample_ns`)
//!   of the first estimate this classifier run received; it restarts at 0
//!   when a run appends to an existing log. `sample_ns` is the absolute
//!   CLOCK_MONOTONIC sample instant, for joining with other records.
//! - `latency_us`: sample instant to diagnosis published, end to end (SPEC §6).
//! - Empty `motor_time_s` / `latency_us` where a stamp is missing (0).
//!
//! Crash safety: the file is opened `O_APPEND` and each line is formatted
//! into one reused buffer and handed to the kernel with a single `write(2)`
//! as soon as it is made, so a crashed process leaves whole lines (a power
//! loss may still cut the last one). On open, a last line without its
//! newline is cut back to the previous newline, with a warning, and an
//! existing file is appended to only if its header is this model's.

use std::fs::{File, OpenOptions};
use std::io::Write;
use std::os::unix::fs::FileExt;
use std::path::{Path, PathBuf};

use shared::Diagnosis;

use crate::error::LogError;
use crate::fmt::{class_label, push_prob, push_r2};

/// What [`DiagnosisLog::open`] found.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Default)]
pub struct OpenReport {
    /// The file existed with data and is appended to.
    pub appended: bool,
    /// Bytes of a torn last line cut off.
    pub truncated_bytes: u64,
}

/// An open diagnosis log.
#[derive(Debug)]
pub struct DiagnosisLog {
    file: File,
    path: PathBuf,
    buf: Vec<u8>,
    n_classes: usize,
    rows: u64,
}

/// The header line (without newline) for a model of `n_classes` classes.
pub fn header(n_classes: usize) -> String {
    let mut h = String::from("seq,motor_time_s,r_ohm,ke_v_per_rpm,class");
    for i in 0..n_classes {
        h.push_str(&format!(",p{i}"));
    }
    h.push_str(",latency_us,instant_class,nearest_class,min_mahalanobis2,sample_ns");
    h
}

impl DiagnosisLog {
    /// Opens (creating) `path` for appending; repairs a torn last line and
    /// writes the header if the file is new or empty.
    pub fn open(path: &Path, n_classes: usize) -> Result<(Self, OpenReport), LogError> {
        let io = |what| move |source| LogError::Io { path: path.to_owned(), what, source };
        let file = OpenOptions::new()
            .read(true)
            .append(true)
            .create(true)
            .open(path)
            .map_err(io("open it"))?;
        let mut report = OpenReport::default();
        let len = file.metadata().map_err(io("stat it"))?.len();
        let mut keep = len;
        if len > 0 {
            let mut last = [0u8; 1];
            file.read_exact_at(&mut last, len - 1).map_err(io("read it"))?;
            if last[0] != b'\n' {
                keep = last_newline_end(&file, len).map_err(io("read it"))?;
                file.set_len(keep).map_err(io("truncate its torn last line"))?;
                report.truncated_bytes = len - keep;
            }
        }
        let expected = header(n_classes);
        let mut sut =
            Self { file, path: path.to_owned(), buf: Vec::with_capacity(512), n_classes, rows: 0 };
        if keep == 0 {
            sut.buf.extend_from_slice(expected.as_bytes());
            sut.buf.push(b'\n');
            sut.flush_line()?;
        } else {
            let mut head = vec![0u8; (keep as usize).min(4096)];
            sut.file.read_exact_at(&mut head, 0).map_err(io("read its header"))?;
            let first = head.split(|&b| b == b'\n').next().unwrap_or_default();
            let found = String::from_utf8_lossy(first).trim_end_matches('\r').to_owned();
            if found != expected {
                return Err(LogError::Header { path: path.to_owned(), found, expected });
            }
            report.appended = true;
        }
        Ok((sut, report))
    }

    /// Appends one line for `d`. `motor_time_s`: NaN if unknown.
    pub fn append(&mut self, d: &Diagnosis, motor_time_s: f64) -> Result<(), LogError> {
        let n = self.n_classes.min(d.n_classes as usize);
        let buf = &mut self.buf;
        buf.clear();
        let _ = write!(buf, "{},", d.seq);
        if motor_time_s.is_finite() {
            let _ = write!(buf, "{motor_time_s:.3}");
        }
        let _ =
            write!(buf, ",{:.6},{:.8},{}", d.r_ohm, d.ke_v_per_rpm, class_label(d.reported_class));
        for i in 0..self.n_classes {
            buf.push(b',');
            if i < n {
                push_prob(buf, d.posteriors[i]);
            }
        }
        buf.push(b',');
        let s = &d.stamps;
        if s.sample_ns != 0 && s.diagnosis_published_ns >= s.sample_ns {
            let _ = write!(buf, "{:.1}", (s.diagnosis_published_ns - s.sample_ns) as f64 / 1e3);
        }
        let nearest = nearest(d, n);
        let _ = write!(buf, ",{},{},", class_label(d.instant_class), nearest);
        push_r2(buf, if n > 0 { d.mahalanobis2[nearest] } else { f64::NAN });
        let _ = writeln!(buf, ",{}", s.sample_ns);
        self.flush_line()?;
        self.rows += 1;
        Ok(())
    }

    fn flush_line(&mut self) -> Result<(), LogError> {
        // One write(2) on an O_APPEND file: the line lands whole or not at all
        // (barring a full disk).
        self.file.write_all(&self.buf).map_err(|source| LogError::Io {
            path: self.path.clone(),
            what: "append to it",
            source,
        })
    }

    /// Asks the kernel to put the written lines on disk (fdatasync).
    pub fn sync(&self) -> Result<(), LogError> {
        self.file.sync_data().map_err(|source| LogError::Io {
            path: self.path.clone(),
            what: "sync it",
            source,
        })
    }

    /// Lines appended by this run (not counting the header).
    pub fn rows(&self) -> u64 {
        self.rows
    }

    /// The file.
    pub fn path(&self) -> &Path {
        &self.path
    }
}

fn nearest(d: &Diagnosis, n: usize) -> usize {
    let mut best = 0;
    for i in 1..n {
        if d.mahalanobis2[i] < d.mahalanobis2[best] {
            best = i;
        }
    }
    best
}

/// The length of `file` up to and including its last newline (0 if none).
fn last_newline_end(file: &File, len: u64) -> std::io::Result<u64> {
    let mut chunk = vec![0u8; 64 * 1024];
    let mut end = len;
    while end > 0 {
        let start = end.saturating_sub(chunk.len() as u64);
        let part = &mut chunk[..(end - start) as usize];
        file.read_exact_at(part, start)?;
        if let Some(i) = part.iter().rposition(|&b| b == b'\n') {
            return Ok(start + i as u64 + 1);
        }
        end = start;
    }
    Ok(0)
}

#[cfg(test)]
mod tests {
    use super::*;
    use shared::{CLASS_NONE, CLASS_UNKNOWN, Stamps};

    fn diagnosis(seq: u64, reported: i32) -> Diagnosis {
        let mut d = Diagnosis {
            seq,
            stamps: Stamps {
                sample_ns: 1_000_000_000 + seq * 20_000_000,
                diagnosis_published_ns: 1_000_000_000 + seq * 20_000_000 + 6_500_000,
                ..Stamps::default()
            },
            r_ohm: 2.18,
            ke_v_per_rpm: 0.0295,
            n_classes: 5,
            reported_class: reported,
            instant_class: 0,
            ..Diagnosis::default()
        };
        d.posteriors[..5].copy_from_slice(&[0.99, 0.01, 1e-20, 0.0, 0.0]);
        d.mahalanobis2[..5].copy_from_slice(&[0.1, 30.0, 80.0, 200.0, 300.0]);
        d
    }

    fn rows(text: &str) -> Vec<Vec<String>> {
        text.lines().map(|l| l.split(',').map(str::to_owned).collect()).collect()
    }

    #[test]
    fn writes_header_once_and_whole_lines() {
        let dir = tempfile::tempdir().unwrap();
        let path = dir.path().join("d.csv");
        {
            let (mut sut, report) = DiagnosisLog::open(&path, 5).unwrap();
            assert!(!report.appended);
            sut.append(&diagnosis(0, CLASS_NONE), 0.0).unwrap();
            sut.append(&diagnosis(1, 0), 0.02).unwrap();
        }
        {
            let (mut sut, report) = DiagnosisLog::open(&path, 5).unwrap();
            assert!(report.appended);
            sut.append(&diagnosis(2, CLASS_UNKNOWN), f64::NAN).unwrap();
        }
        let text = std::fs::read_to_string(&path).unwrap();
        let r = rows(&text);
        assert_eq!(r.len(), 4);
        assert!(
            text.starts_with(
                "seq,motor_time_s,r_ohm,ke_v_per_rpm,class,p0,p1,p2,p3,p4,latency_us,"
            )
        );
        assert!(r.iter().all(|row| row.len() == r[0].len()));
        assert_eq!(r[1][4], "none");
        assert_eq!(r[2][4], "0");
        assert_eq!(r[3][4], "unknown");
        assert_eq!(r[2][10], "6500.0");
        assert_eq!(r[3][1], "");
        assert_eq!(r[1][7], "1.000e-20");
    }

    #[test]
    fn survives_a_torn_last_line() {
        let dir = tempfile::tempdir().unwrap();
        let path = dir.path().join("d.csv");
        {
            let (mut sut, _) = DiagnosisLog::open(&path, 5).unwrap();
            sut.append(&diagnosis(0, 0), 0.0).unwrap();
        }
        // a crash in the middle of a line (as a foreign writer might leave it)
        let mut f = OpenOptions::new().append(true).open(&path).unwrap();
        f.write_all(b"1,0.020,2.18").unwrap();
        drop(f);
        let (mut sut, report) = DiagnosisLog::open(&path, 5).unwrap();
        assert_eq!(report.truncated_bytes, 12);
        sut.append(&diagnosis(2, 0), 0.04).unwrap();
        let text = std::fs::read_to_string(&path).unwrap();
        let r = rows(&text);
        assert_eq!(r.len(), 3);
        assert_eq!(r[1][0], "0");
        assert_eq!(r[2][0], "2");
        assert!(r.iter().all(|row| row.len() == r[0].len()));
        assert!(text.ends_with('\n'));
    }

    #[test]
    fn torn_header_is_rewritten() {
        let dir = tempfile::tempdir().unwrap();
        let path = dir.path().join("d.csv");
        std::fs::write(&path, "seq,motor_ti").unwrap();
        let (_, report) = DiagnosisLog::open(&path, 5).unwrap();
        assert_eq!(report.truncated_bytes, 12);
        assert_eq!(std::fs::read_to_string(&path).unwrap(), format!("{}\n", header(5)));
    }

    #[test]
    fn other_header_is_refused() {
        let dir = tempfile::tempdir().unwrap();
        let path = dir.path().join("d.csv");
        std::fs::write(&path, format!("{}\n", header(3))).unwrap();
        let e = DiagnosisLog::open(&path, 5).unwrap_err().to_string();
        assert!(e.contains("header") && e.contains("another --log"), "{e}");
    }
}
