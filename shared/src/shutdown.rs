//! SIGINT / SIGTERM as a flag that every process loop checks.
//!
//! Installed without `SA_RESTART`, so a blocking read or an absolute-time
//! sleep returns early with `EINTR` and the loop sees the request at once
//! instead of after its next timeout.

use std::sync::atomic::{AtomicBool, AtomicI32, Ordering};

static REQUESTED: AtomicBool = AtomicBool::new(false);
static SIGNAL: AtomicI32 = AtomicI32::new(0);

extern "C" fn on_signal(sig: libc::c_int) {
    SIGNAL.store(sig, Ordering::SeqCst);
    REQUESTED.store(true, Ordering::SeqCst);
}

/// Installs the handler for SIGINT and SIGTERM. Call once, before the loop.
pub fn install() -> std::io::Result<()> {
    for sig in [libc::SIGINT, libc::SIGTERM] {
        install_handler(sig, on_signal)?;
    }
    Ok(())
}

/// Installs `handler` for signal `sig` (through `nix`), without
/// `SA_RESTART` (see the module docs). The handler must be
/// async-signal-safe: store to an atomic, nothing else.
pub fn install_handler(sig: i32, handler: extern "C" fn(libc::c_int)) -> std::io::Result<()> {
    use nix::sys::signal::{SaFlags, SigAction, SigHandler, SigSet, Signal, sigaction};
    let sig = Signal::try_from(sig).map_err(std::io::Error::from)?;
    let action = SigAction::new(SigHandler::Handler(handler), SaFlags::empty(), SigSet::empty());
    // SAFETY: the handlers given here only store to atomics (async-signal-safe).
    unsafe { sigaction(sig, &action) }.map(drop).map_err(std::io::Error::from)
}

/// True once SIGINT or SIGTERM has arrived (or [`request`] was called).
pub fn requested() -> bool {
    REQUESTED.load(Ordering::SeqCst)
}

/// The signal number that asked for the shutdown, 0 if none or by [`request`].
pub fn signal() -> i32 {
    SIGNAL.load(Ordering::SeqCst)
}

/// Asks the loops of this process to stop, as a signal would.
pub fn request() {
    REQUESTED.store(true, Ordering::SeqCst);
}
