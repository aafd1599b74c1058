//! acquisition's settings: the `[link]` table ([`LinkConfig`]), and what
//! an acquisition run needs ([`AcqConfig`]), resolved from the instance's
//! configuration and its command line by [`resolve`].

use std::path::{Path, PathBuf};

use runtime::args::AcquisitionArgs;
use runtime::config::Table;
use runtime::{ConfigError, ConfigFile, Realtime};
use serde::{Deserialize, Serialize};
use shared::Scaling;

/// The serial line and its supervision. Read by acquisition; `period_ms`,
/// the instance's frame period, by its other processes too.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize, schemars::JsonSchema)]
#[serde(default, deny_unknown_fields)]
pub struct LinkConfig {
    /// serial device, required here or by --port (which wins); set it in the
    /// instance's own file (/etc/fdi/INSTANCE.toml), by its name under
    /// /dev/serial/by-id/.
    #[schemars(example = "/dev/serial/by-id/usb-FTDI_…-if00-port0")]
    pub port: Option<String>,
    /// bit/s, line rate (8N1); --baud wins.
    pub baud: u32,
    /// ms, frame period asked of the board, 1–255; --period-ms wins.
    pub period_ms: u8,
    /// ms, how late after its slot a frame may end before the slot counts as
    /// a deadline miss.
    pub miss_tolerance_ms: f64,
    /// frames, consecutive misses after which the request is sent again (and
    /// again after as many more).
    pub rerequest_after_misses: u32,
    /// ms, first wait before reopening a vanished port; doubles per failure.
    pub reopen_backoff_min_ms: u64,
    /// ms, longest wait between reopen attempts.
    pub reopen_backoff_max_ms: u64,
    /// ask the driver for ASYNC_LOW_LATENCY (an FTDI adapter otherwise holds
    /// bytes up to 16 ms).
    pub low_latency: bool,
    /// put the port in the kernel's RS-485 mode (TIOCSRS485) at every open:
    /// for a UART whose transceiver's direction is driven from RTS (an
    /// industrial PC's own RS-485 port); USB adapters switch in hardware and
    /// refuse it. false: no RS-485 ioctl at all.
    pub rs485: bool,
    /// RS-485 mode: RTS active while sending.
    pub rs485_rts_on_send: bool,
    /// RS-485 mode: RTS active after sending.
    pub rs485_rts_after_send: bool,
    /// ms, RS-485 mode: RTS set this long before the first byte is sent.
    pub rs485_delay_before_send_ms: u32,
    /// ms, RS-485 mode: RTS held this long after the last byte is sent.
    pub rs485_delay_after_send_ms: u32,
    /// real time of acquisition's frame thread.
    pub realtime: Realtime,
}

impl LinkConfig {
    /// The RS-485 settings to apply at open, or `None` (`rs485 = false`).
    pub fn rs485(&self) -> Option<crate::transport::Rs485> {
        self.rs485.then_some(crate::transport::Rs485 {
            rts_on_send: self.rs485_rts_on_send,
            rts_after_send: self.rs485_rts_after_send,
            delay_before_send_ms: self.rs485_delay_before_send_ms,
            delay_after_send_ms: self.rs485_delay_after_send_ms,
        })
    }
}

impl Default for LinkConfig {
    fn default() -> Self {
        Self {
            port: None,
            baud: shared::BAUD,
            period_ms: shared::protocol::DEFAULT_PERIOD_MS,
            miss_tolerance_ms: 10.0,
            // half a second at the default period
            rerequest_after_misses: 25,
            reopen_backoff_min_ms: 100,
            reopen_backoff_max_ms: 2000,
            low_latency: true,
            rs485: false,
            rs485_rts_on_send: true,
            rs485_rts_after_send: false,
            rs485_delay_before_send_ms: 0,
            rs485_delay_after_send_ms: 0,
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

impl Table for LinkConfig {
    const NAME: &'static str = "link";

    fn validate(&self) -> Result<(), String> {
        LinkConfig::validate(self).map_err(|e| e.0)
    }
}

/// Everything an acquisition run needs ([`resolve`] makes it).
#[derive(Debug, Clone, PartialEq)]
pub struct AcqConfig {
    /// Serial device (a pseudo-terminal's link works the same): `[link]
    /// port`, or `--port`.
    pub port: String,
    /// `[link]`, the flags that map to its keys applied.
    pub link: LinkConfig,
    /// `[scaling]`.
    pub scaling: Scaling,
    /// Instance name.
    pub instance: String,
    /// Back-pressure instead of discarding for a full subscriber (fast runs).
    pub lossless: bool,
    /// CSV file of the decoded frames, if asked for.
    pub record: Option<PathBuf>,
    /// The instance's state directory (the record's disk budget).
    pub state_dir: PathBuf,
    /// `[storage]`.
    pub storage: runtime::StorageConfig,
    /// Stop after this many valid frames (tests, recordings), if given.
    pub max_frames: Option<u64>,
    /// Before the first request, wait for this many subscribers of the
    /// frames (lossless runs, so none misses the first frames).
    pub wait_subscribers: usize,
}

/// Why acquisition's settings cannot be used.
#[derive(Debug, thiserror::Error)]
pub enum ResolveError {
    /// A table, a key or a flag that maps to one.
    #[error(transparent)]
    Config(#[from] ConfigError),
    /// Neither `[link] port` nor `--port`.
    #[error("no serial port: give --port <device> or set port in the [link] table")]
    NoPort,
}

/// The flags of `args` that map to `[link]` keys, as the last layer of `file`.
fn with_flags(file: &ConfigFile, args: &AcquisitionArgs) -> ConfigFile {
    let mut file = file.clone();
    if let Some(port) = &args.port {
        file.set_flag("link", "port", port.as_str(), "--port");
    }
    if let Some(baud) = args.baud {
        file.set_flag("link", "baud", baud, "--baud");
    }
    if let Some(period_ms) = args.period_ms {
        file.set_flag("link", "period_ms", period_ms, "--period-ms");
    }
    file
}

/// acquisition's settings for an instance: `[link]` (with `--port`,
/// `--baud` and `--period-ms` over it), `[scaling]` and `[storage]` of
/// `file`, checked, and the rest of `args`; `state_dir` is the instance's
/// (`runtime::state::resolve`). What the process runs on, and what `fdi
/// check` and the launcher check before any process starts.
pub fn resolve(
    file: &ConfigFile,
    args: &AcquisitionArgs,
    state_dir: &Path,
) -> Result<AcqConfig, ResolveError> {
    let file = with_flags(file, args);
    let link: LinkConfig = file.get()?;
    let scaling: Scaling = file.get()?;
    let storage = file.storage()?;
    let port = link.port.clone().ok_or(ResolveError::NoPort)?;
    Ok(AcqConfig {
        port,
        link,
        scaling,
        instance: args.common.instance.clone(),
        lossless: args.common.lossless,
        record: args.record.clone(),
        state_dir: state_dir.to_owned(),
        storage,
        max_frames: args.max_frames,
        wait_subscribers: args.wait_subscribers,
    })
}

#[cfg(test)]
mod tests {
    use super::*;
    use runtime::args::Common;

    fn file(text: &str) -> ConfigFile {
        ConfigFile::parse(Path::new("/etc/fdi/m1.toml"), text).unwrap()
    }

    fn args() -> AcquisitionArgs {
        AcquisitionArgs { common: Common::for_instance("m1"), ..AcquisitionArgs::default() }
    }

    fn sut(text: &str, args: &AcquisitionArgs) -> Result<AcqConfig, String> {
        resolve(&file(text), args, Path::new("/state/m1")).map_err(|e| e.to_string())
    }

    #[test]
    fn the_file_gives_the_port_and_every_other_key_its_default() {
        let c = sut("[link]\nport = \"/dev/ttyS1\"\n", &args()).unwrap();
        assert_eq!(c.port, "/dev/ttyS1");
        assert_eq!(c.link, LinkConfig { port: Some("/dev/ttyS1".into()), ..Default::default() });
        assert_eq!(c.link.period_ms, shared::protocol::DEFAULT_PERIOD_MS);
        assert_eq!(c.scaling, Scaling::default());
        assert_eq!((c.instance.as_str(), c.state_dir.as_path()), ("m1", Path::new("/state/m1")));
    }

    #[test]
    fn flags_win_over_the_file() {
        let a = AcquisitionArgs {
            port: Some("/dev/ttyUSB9".into()),
            baud: Some(9600),
            period_ms: Some(10),
            max_frames: Some(5),
            ..args()
        };
        let c = sut("[link]\nport = \"/dev/ttyS1\"\nbaud = 38400\nperiod_ms = 25\n", &a).unwrap();
        assert_eq!((c.port.as_str(), c.link.baud, c.link.period_ms), ("/dev/ttyUSB9", 9600, 10));
        assert_eq!(c.max_frames, Some(5));
    }

    #[test]
    fn no_port_anywhere_says_where_to_give_one() {
        let e = sut("", &args()).unwrap_err();
        assert!(e.contains("--port") && e.contains("[link]"), "{e}");
    }

    #[test]
    fn a_bad_value_names_its_file_or_its_flag() {
        let e = sut("[link]\nport = \"p\"\nperiod_ms = 0\n", &args()).unwrap_err();
        assert_eq!(e, "config file /etc/fdi/m1.toml: [link] period_ms must be 1–255");
        let a = AcquisitionArgs { period_ms: Some(0), ..args() };
        let e = sut("[link]\nport = \"p\"\n", &a).unwrap_err();
        assert!(e.starts_with("flag --period-ms: [link] period_ms"), "{e}");
        let e = sut("[link]\nport = \"p\"\nbuad = 1\n", &args()).unwrap_err();
        assert!(e.contains("m1.toml") && e.contains("buad"), "{e}");
        let e = sut("[link]\nport = \"p\"\n[scaling]\nrpm_per_count = 0.0\n", &args()).unwrap_err();
        assert!(e.contains("[scaling] rpm_per_count"), "{e}");
    }

    #[test]
    fn the_table_documents_every_key() {
        let doc = runtime::config::schema::TableDoc::of::<LinkConfig>();
        assert!(!doc.doc.is_empty());
        for (key, k) in doc.flat() {
            assert!(!k.doc.is_empty(), "[link] {key} has no doc");
            assert!(k.default.is_some() || k.example.is_some(), "[link] {key}: no example");
        }
    }
}
