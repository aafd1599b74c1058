//! The one way a process loop sleeps: until one of its listeners has a
//! notification, its deadline passes or its tick is due, or a signal
//! comes, in a single `ppoll(2)` on the listeners' descriptors.
//!
//! ```text
//! Wait::on([frames, link])            the listeners to wake on
//!     .with_deadline(period + tol)    a wake without an event past this is a Deadline;
//!                                     it restarts at every event
//!     .with_tick(1 s)                 on absolute time: next = last + 1 s, never drifting
//! loop { let woke = wait.wait()?; … }
//! ```
//!
//! It is what an iceoryx2 `WaitSet` with the listeners attached does,
//! without the `WaitSet`'s costs on every wake (an `fcntl(F_GETFD)` per
//! ready descriptor, heap allocations, its deadline queue): nothing is
//! allocated in [`Wait::wait`]. The notification itself is left for the
//! port to consume (`Inlet::drain_events`), as with the `WaitSet`: the
//! descriptor stays readable until then.

use std::marker::PhantomData;
use std::time::Duration;

use iceoryx2::port::listener::Listener;
use iceoryx2::prelude::*;

/// Why [`Wait::wait`] returned. Several may be true at once.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Default)]
pub struct Woke {
    /// Bit `i` set: listener `i` has a notification.
    pub ready: u32,
    /// The deadline passed without an event (one per deadline period).
    pub deadline: bool,
    /// The tick is due.
    pub tick: bool,
    /// A signal interrupted the wait (look at the stop flag).
    pub interrupted: bool,
    /// When it woke (CLOCK_MONOTONIC, ns).
    pub now_ns: u64,
}

impl Woke {
    /// Whether listener `i` has a notification.
    pub fn is_ready(&self, i: usize) -> bool {
        self.ready & (1 << i) != 0
    }

    /// Whether any listener has one.
    pub fn any_ready(&self) -> bool {
        self.ready != 0
    }
}

/// The wait failed: a descriptor in error, or `ppoll` itself.
#[derive(Debug, thiserror::Error)]
#[error("waiting on the listeners: {0}; check /dev/shm and the process's file limits")]
pub struct WaitError(String);

#[derive(Debug, Clone, Copy)]
struct Period {
    every_ns: u64,
    next_ns: u64,
}

/// Listeners, a deadline and a tick, waited on together (see the module docs).
#[derive(Debug)]
pub struct Wait<'a, const N: usize> {
    fds: [libc::pollfd; N],
    deadline: Option<Period>,
    tick: Option<Period>,
    _listeners: PhantomData<&'a Listener<ipc::Service>>,
}

fn ns(d: Duration) -> u64 {
    u64::try_from(d.as_nanos()).unwrap_or(u64::MAX)
}

impl<'a, const N: usize> Wait<'a, N> {
    /// Waits on `listeners` only. By default, no deadline and no tick: a
    /// wait returns on an event or a signal.
    pub fn on(listeners: [&'a Listener<ipc::Service>; N]) -> Self {
        assert!(N <= 32, "at most 32 listeners");
        let fds = listeners.map(|l| libc::pollfd {
            // SAFETY: the descriptor belongs to the listener, which this
            // borrows for as long as the descriptor is used.
            fd: unsafe { l.file_descriptor().native_handle() },
            events: libc::POLLIN,
            revents: 0,
        });
        Self { fds, deadline: None, tick: None, _listeners: PhantomData }
    }

    /// A wake with no event for `after` is a [`Woke::deadline`]; the
    /// deadline starts again at every event (and at [`Wait::restart_deadline`]).
    pub fn with_deadline(mut self, after: Duration, now_ns: u64) -> Self {
        let every_ns = ns(after);
        self.deadline = Some(Period { every_ns, next_ns: now_ns.saturating_add(every_ns) });
        self
    }

    /// A [`Woke::tick`] every `every`, on absolute time from `now_ns`.
    pub fn with_tick(mut self, every: Duration, now_ns: u64) -> Self {
        let every_ns = ns(every).max(1);
        self.tick = Some(Period { every_ns, next_ns: now_ns.saturating_add(every_ns) });
        self
    }

    /// The deadline starts again from `now_ns` (work was done without a wait).
    pub fn restart_deadline(&mut self, now_ns: u64) {
        if let Some(d) = &mut self.deadline {
            d.next_ns = now_ns.saturating_add(d.every_ns);
        }
    }

    fn next_wake_ns(&self) -> Option<u64> {
        match (self.deadline, self.tick) {
            (None, None) => None,
            (Some(d), None) => Some(d.next_ns),
            (None, Some(t)) => Some(t.next_ns),
            (Some(d), Some(t)) => Some(d.next_ns.min(t.next_ns)),
        }
    }

    /// Blocks until an event, the deadline, the tick or a signal.
    pub fn wait(&mut self) -> Result<Woke, WaitError> {
        let left = self.next_wake_ns().map(|at| at.saturating_sub(shared::monotonic_ns()));
        self.wait_at_most(left)
    }

    /// Looks without blocking: what [`Wait::wait`] would return now (a
    /// loop with work still waiting sees its other events and the tick).
    pub fn poll(&mut self) -> Result<Woke, WaitError> {
        self.wait_at_most(Some(0))
    }

    /// One `ppoll` for at most `left_ns` (`None`: until an event or a signal).
    fn wait_at_most(&mut self, left_ns: Option<u64>) -> Result<Woke, WaitError> {
        let timeout = left_ns.map(|left| libc::timespec {
            tv_sec: (left / 1_000_000_000) as libc::time_t,
            tv_nsec: (left % 1_000_000_000) as libc::c_long,
        });
        let tp = timeout.as_ref().map_or(std::ptr::null(), |t| t as *const libc::timespec);
        for p in &mut self.fds {
            p.revents = 0;
        }
        // SAFETY: N valid pollfds, a valid timespec or null, no signal mask.
        let rc =
            unsafe { libc::ppoll(self.fds.as_mut_ptr(), N as libc::nfds_t, tp, std::ptr::null()) };
        let now_ns = shared::monotonic_ns();
        let mut woke = Woke { now_ns, ..Woke::default() };
        if rc < 0 {
            let e = std::io::Error::last_os_error();
            if e.kind() != std::io::ErrorKind::Interrupted {
                return Err(WaitError(format!("ppoll failed ({e})")));
            }
            woke.interrupted = true;
        }
        for (i, p) in self.fds.iter().enumerate() {
            if p.revents == 0 {
                continue;
            }
            // anything but "readable" (an error, a hang-up, a closed
            // descriptor) would wake it at once, forever: give up instead
            if p.revents != libc::POLLIN {
                return Err(WaitError(format!("listener {i}: revents {:#x}", p.revents)));
            }
            woke.ready |= 1 << i;
        }
        self.account(&mut woke);
        Ok(woke)
    }

    /// The deadline and the tick at `woke.now_ns`.
    fn account(&mut self, woke: &mut Woke) {
        let now = woke.now_ns;
        if let Some(d) = &mut self.deadline {
            if woke.any_ready() {
                d.next_ns = now.saturating_add(d.every_ns);
            } else if now >= d.next_ns {
                woke.deadline = true;
                // one miss per wake, the next a deadline later
                d.next_ns = d.next_ns.saturating_add(d.every_ns);
                if d.next_ns <= now {
                    d.next_ns = now.saturating_add(d.every_ns);
                }
            }
        }
        if let Some(t) = &mut self.tick
            && now >= t.next_ns
        {
            woke.tick = true;
            t.next_ns = t.next_ns.saturating_add(t.every_ns);
            if t.next_ns <= now {
                // behind by more than a tick (a stopped process): one tick, then on schedule
                t.next_ns = now.saturating_add(t.every_ns);
            }
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    fn sut(deadline_ms: u64, tick_ms: u64) -> Wait<'static, 0> {
        Wait::<0>::on([])
            .with_deadline(Duration::from_millis(deadline_ms), 0)
            .with_tick(Duration::from_millis(tick_ms), 0)
    }

    fn at(sut: &mut Wait<'static, 0>, ms: u64, ready: u32) -> Woke {
        let mut w = Woke { ready, now_ns: ms * 1_000_000, ..Woke::default() };
        sut.account(&mut w);
        w
    }

    #[test]
    fn a_deadline_passes_once_per_period_without_events() {
        let mut sut = sut(30, 1000);
        assert!(!at(&mut sut, 10, 0).deadline);
        assert!(at(&mut sut, 30, 0).deadline);
        assert!(!at(&mut sut, 45, 0).deadline);
        assert!(at(&mut sut, 60, 0).deadline);
    }

    #[test]
    fn an_event_restarts_the_deadline() {
        let mut sut = sut(30, 1000);
        assert!(!at(&mut sut, 25, 1).deadline);
        assert!(!at(&mut sut, 50, 0).deadline);
        assert!(at(&mut sut, 55, 0).deadline);
    }

    #[test]
    fn a_deadline_far_behind_counts_once_then_restarts_from_now() {
        let mut sut = sut(30, 1000);
        assert!(at(&mut sut, 500, 0).deadline);
        assert!(!at(&mut sut, 520, 0).deadline);
        assert!(at(&mut sut, 530, 0).deadline);
    }

    #[test]
    fn the_tick_keeps_absolute_time() {
        let mut sut = sut(10_000, 100);
        assert!(!at(&mut sut, 99, 0).tick);
        assert!(at(&mut sut, 103, 0).tick);
        // due at 200, not 203: no drift from a late wake
        assert!(at(&mut sut, 200, 0).tick);
        assert!(!at(&mut sut, 299, 0).tick);
    }

    #[test]
    fn without_deadline_or_tick_the_wait_has_no_timeout() {
        let sut = Wait::<0>::on([]);
        assert_eq!(sut.next_wake_ns(), None);
        let sut = sut.with_tick(Duration::from_millis(5), 1_000);
        assert_eq!(sut.next_wake_ns(), Some(5_001_000));
    }

    #[test]
    fn a_poll_returns_at_once_and_counts_no_deadline_before_its_time() {
        let mut sut = Wait::<0>::on([])
            .with_deadline(Duration::from_secs(3600), shared::monotonic_ns())
            .with_tick(Duration::from_secs(3600), shared::monotonic_ns());
        let w = sut.poll().unwrap();
        assert!(!w.deadline && !w.tick && !w.any_ready(), "{w:?}");
    }

    #[test]
    fn a_wait_returns_at_the_tick() {
        let mut sut = Wait::<0>::on([]).with_tick(Duration::from_millis(2), shared::monotonic_ns());
        let w = sut.wait().unwrap();
        assert!(w.tick || w.interrupted, "{w:?}");
    }
}
