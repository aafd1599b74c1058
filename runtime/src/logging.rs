//! One logging set-up for every binary: `tracing` to stderr, colour only on
//! a terminal, no time stamp when stderr is the journal (it stamps each
//! line), `RUST_LOG` filters. Levels: error = fatal or data lost, warn =
//! degraded but running, info = lifecycle, debug = periodic stats, trace =
//! per frame (filtered out by default, so it costs a branch).

use tracing_subscriber::EnvFilter;
use tracing_subscriber::fmt::MakeWriter;

/// Logs to stderr; `default_filter` (e.g. "info") unless `RUST_LOG` says
/// otherwise. Call once, first thing; a second call does nothing.
pub fn init(default_filter: &str) {
    init_to(default_filter, std::io::stderr, std::io::IsTerminal::is_terminal(&std::io::stderr()));
}

/// As [`init`], to `writer` (e.g. a ring the dashboard shows), with colour
/// if `ansi`. Returns false if a subscriber was already installed.
pub fn init_to<W>(default_filter: &str, writer: W, ansi: bool) -> bool
where
    W: for<'w> MakeWriter<'w> + Send + Sync + 'static,
{
    let filter =
        EnvFilter::try_from_default_env().unwrap_or_else(|_| EnvFilter::new(default_filter));
    let builder =
        tracing_subscriber::fmt().with_env_filter(filter).with_writer(writer).with_ansi(ansi);
    if crate::supervisor::stderr_is_journal() {
        builder.without_time().try_init().is_ok()
    } else {
        builder.try_init().is_ok()
    }
}
