//! acquisition's settings: the `[link]` and `[scaling]` tables of the
//! config file, and what the command line overrides.

use runtime::Realtime;
use serde::Deserialize;
use shared::Scaling;

/// The `[link]` table. Every field has a default, stated on it.
#[derive(Debug, Clone, PartialEq, Deserialize)]
#[serde(default, deny_unknown_fields)]
pub struct LinkConfig {
    /// Serial device. By default, none: `--port` must name it.
    pub port: Option<String>,
    /// Line rate. By default, 19200 (SPEC §2).
    pub baud: u32,
    /// Frame period asked of the board (ms), 1–255. By default, 20.
    pub period_ms: u8,
    /// How late after its slot a frame may end before the slot counts as a
    /// deadline miss (ms). By default, 10.
    pub miss_tolerance_ms: f64,
    /// Consecutive misses after which the request is sent again (and again
    /// after as many more). By default, 25 (half a second at 20 ms).
    pub rerequest_after_misses: u32,
    /// First wait before reopening a vanished port (ms); doubles per
    /// failure. By default, 100.
    pub reopen_backoff_min_ms: u64,
    /// Longest wait between reopen attempts (ms). By default, 2000.
    pub reopen_backoff_max_ms: u64,
    /// Ask the driver for ASYNC_LOW_LATENCY. By default, true.
    pub low_latency: bool,
    /// Real-time set-up of the process (`[link.realtime]`). By default, none.
    pub realtime: Realtime,
}

impl Default for LinkConfig {
    fn default() -> Self {
        Self {
            port: None,
            baud: shared::BAUD,
            period_ms: shared::protocol::DEFAULT_PERIOD_MS,
            miss_tolerance_ms: 10.0,
            rerequest_after_misses: 25,
            reopen_backoff_min_ms: 100,
            reopen_backoff_max_ms: 2000,
            low_latency: true,
            realtime: Realtime::default(),
        }
    }
}

/// A setting that cannot work, with what to fix.
#[derive(Debug, thiserror::Error)]
#[error("[link] {0}")]
pub struct LinkConfigError(pub String);

impl LinkConfig {
    /// Checks the ranges.
    pub fn validate(&self) -> Result<(), LinkConfigError> {
        if self.period_ms == 0 {
            return Err(LinkConfigError("period_ms must be 1–255".into()));
        }
        if self.baud == 0 {
            return Err(LinkConfigError("baud must be positive".into()));
        }
        if !(self.miss_tolerance_ms.is_finite() && self.miss_tolerance_ms >= 0.0) {
            return Err(LinkConfigError("miss_tolerance_ms must be a non-negative number".into()));
        }
        if self.rerequest_after_misses == 0 {
            return Err(LinkConfigError("rerequest_after_misses must be at least 1".into()));
        }
        self.realtime
            .validate("link.realtime")
            .map_err(|e| LinkConfigError(format!("realtime: {}", e.message)))?;
        if self.reopen_backoff_min_ms == 0
            || self.reopen_backoff_max_ms < self.reopen_backoff_min_ms
        {
            return Err(LinkConfigError(
                "reopen_backoff_min_ms must be ≥ 1 and ≤ reopen_backoff_max_ms".into(),
            ));
        }
        Ok(())
    }
}

/// Everything an acquisition run needs.
#[derive(Debug, Clone, PartialEq)]
pub struct AcqConfig {
    /// Serial device (a pseudo-terminal's link works the same).
    pub port: String,
    /// `[link]`.
    pub link: LinkConfig,
    /// `[scaling]`.
    pub scaling: Scaling,
    /// Instance name. By default, `motor0`.
    pub instance: String,
    /// Back-pressure instead of discarding for a full subscriber (fast runs). By default, false.
    pub lossless: bool,
    /// CSV file of the decoded frames. By default, none.
    pub record: Option<std::path::PathBuf>,
    /// The instance's state directory (the record's disk budget).
    pub state_dir: std::path::PathBuf,
    /// `[storage]`.
    pub storage: runtime::StorageConfig,
    /// Stop after this many valid frames (tests, recordings). By default, none.
    pub max_frames: Option<u64>,
    /// Before the first request, wait for this many subscribers of the
    /// frames (lossless runs, so none misses the first frames). By default, 0.
    pub wait_subscribers: usize,
}
