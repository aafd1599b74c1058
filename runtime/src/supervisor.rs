//! The service manager's side of a process: `READY=1` once its inputs and
//! outputs are connected, `WATCHDOG=1` from its own main loop, `STOPPING=1`
//! on the way out (sd_notify(3), through the `sd-notify` crate).
//!
//! Outside systemd (`NOTIFY_SOCKET` unset) every call does nothing. Under a
//! unit with `WatchdogSec=`, systemd sets `WATCHDOG_USEC`; the loop calls
//! [`Watchdog::tick`] on every wake and a ping goes out once half that time
//! has passed since the last (sd_watchdog_enabled(3) recommends half). The
//! ping comes from the loop itself, never from a helper thread: a process
//! that is stopped, deadlocked or stuck in a step stops pinging, and
//! systemd kills and restarts it. Every FDI loop wakes at least once a
//! second, so any `WatchdogSec=` of 2 s or more is kept.
//!
//! A ping costs one datagram; the crate opens a socket and formats a short
//! string for it, once every `WATCHDOG_USEC / 2` (seconds), not per frame.

/// Whether stderr is connected to the journal (systemd sets
/// `JOURNAL_STREAM=<dev>:<inode>` of the stream it gives the unit): the
/// journal stamps every line itself, so the log lines need no time of
/// their own there.
pub fn stderr_is_journal() -> bool {
    let Some(v) = std::env::var_os("JOURNAL_STREAM") else { return false };
    let v = v.to_string_lossy();
    let Some((dev, ino)) = v.split_once(':') else { return false };
    let (Ok(dev), Ok(ino)) = (dev.parse::<u64>(), ino.parse::<u64>()) else { return false };
    // SAFETY: fstat writes one stat into `st`, which outlives the call.
    let mut st: libc::stat = unsafe { std::mem::zeroed() };
    if unsafe { libc::fstat(2, &mut st) } != 0 {
        return false;
    }
    st.st_dev == dev && st.st_ino == ino
}

/// Tells the service manager the process is ready (`READY=1`, plus a status
/// line shown by `systemctl status`). Failures are logged, never fatal.
pub fn ready(status: &str) {
    notify(&[sd_notify::NotifyState::Ready, sd_notify::NotifyState::Status(status)]);
}

/// Tells the service manager the process is stopping (`STOPPING=1`).
pub fn stopping() {
    notify(&[sd_notify::NotifyState::Stopping]);
}

fn notify(states: &[sd_notify::NotifyState]) {
    if let Err(e) = sd_notify::notify(false, states) {
        tracing::warn!(
            "sd_notify to $NOTIFY_SOCKET failed ({e}); systemd may think the process hangs"
        );
    }
}

/// The watchdog pings of one main loop.
#[derive(Debug, Clone, Copy)]
pub struct Watchdog {
    /// Time between pings (ns): half of `WATCHDOG_USEC`; `None` when no
    /// watchdog is asked.
    interval_ns: Option<u64>,
    next_ns: u64,
}

impl Watchdog {
    /// The watchdog systemd asks for (`WATCHDOG_USEC`, for this pid), or none.
    pub fn from_env() -> Self {
        let mut usec = 0u64;
        let enabled = sd_notify::watchdog_enabled(false, &mut usec) && usec > 0;
        let interval_ns = enabled.then(|| usec.saturating_mul(1000) / 2);
        Self { interval_ns, next_ns: 0 }
    }

    /// Pings if one is due at `now_ns` (CLOCK_MONOTONIC). Call on every wake
    /// of the main loop.
    pub fn tick(&mut self, now_ns: u64) {
        let Some(interval) = self.interval_ns else { return };
        if now_ns >= self.next_ns {
            self.next_ns = now_ns.saturating_add(interval);
            notify(&[sd_notify::NotifyState::Watchdog]);
        }
    }
}
