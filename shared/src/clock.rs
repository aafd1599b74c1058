//! CLOCK_MONOTONIC, the one clock every process on the machine shares
//! (SPEC §6), in nanoseconds, and absolute-time sleeps on it so that periodic
//! schedules do not drift.

use std::io;

/// Now on CLOCK_MONOTONIC, in ns.
pub fn monotonic_ns() -> u64 {
    let mut ts = libc::timespec { tv_sec: 0, tv_nsec: 0 };
    // SAFETY: `ts` is a valid, writable timespec; CLOCK_MONOTONIC always exists on Linux.
    unsafe { libc::clock_gettime(libc::CLOCK_MONOTONIC, &mut ts) };
    ts.tv_sec as u64 * 1_000_000_000 + ts.tv_nsec as u64
}

/// Sleeps until CLOCK_MONOTONIC reads `deadline_ns` (clock_nanosleep with
/// TIMER_ABSTIME), so a loop scheduled on `t0 + k·period` never accumulates
/// the error of relative sleeps. Returns at once for a deadline in the past.
///
/// A signal interrupts the sleep with [`io::ErrorKind::Interrupted`], so
/// that a caller can see a shutdown request.
pub fn sleep_until_ns(deadline_ns: u64) -> io::Result<()> {
    let ts = libc::timespec {
        tv_sec: (deadline_ns / 1_000_000_000) as libc::time_t,
        tv_nsec: (deadline_ns % 1_000_000_000) as libc::c_long,
    };
    // SAFETY: `ts` is a valid timespec; the remainder pointer may be null with TIMER_ABSTIME.
    let rc = unsafe {
        libc::clock_nanosleep(libc::CLOCK_MONOTONIC, libc::TIMER_ABSTIME, &ts, std::ptr::null_mut())
    };
    match rc {
        0 => Ok(()),
        e => Err(io::Error::from_raw_os_error(e)),
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn monotonic_never_goes_back() {
        let mut last = monotonic_ns();
        for _ in 0..1000 {
            let now = monotonic_ns();
            assert!(now >= last);
            last = now;
        }
    }

    #[test]
    fn sleep_until_reaches_its_deadline() {
        let deadline = monotonic_ns() + 2_000_000;
        sleep_until_ns(deadline).unwrap();
        assert!(monotonic_ns() >= deadline);
    }

    #[test]
    fn sleep_until_past_deadline_returns() {
        sleep_until_ns(0).unwrap();
    }
}
