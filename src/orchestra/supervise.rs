//! The supervision of one instance's processes, the same for every way the
//! launcher runs them (`fdi demo`, `fdi run --port`, a plant, the
//! benchmark): start them in order, restart one that exits with a backoff
//! (1 s doubling to 30 s, [`Backoff`]), hold one back until the path it
//! needs exists (acquisition's serial port), and say each of these on one
//! line.
//!
//! [`Supervisor`] is a state machine with two steps, [`Supervisor::start`]
//! and [`Supervisor::tick`], over anything that is a [`Child`]: the
//! launcher's are [`Proc`]s (OS processes); the tests drive it in-process
//! with scripted children. It never sleeps and never reads the clock: the
//! caller passes `now` and how to test a path, on its own schedule.

use std::fmt;
use std::path::{Path, PathBuf};
use std::time::Duration;

use super::procs::{Backoff, Proc};

/// A supervised process: something that can be started, and exit.
pub trait Child {
    /// Its name (`acquisition`, …).
    fn name(&self) -> &'static str;
    /// Starts it: the first time, or again after it exited.
    fn start(&mut self) -> anyhow::Result<()>;
    /// How it ended, if it has exited since it was last started.
    fn exited(&mut self) -> Option<String>;
    /// Blocks until it says it is ready: a line of its stdout starting with `prefix`.
    fn wait_ready(&mut self, prefix: &str) -> anyhow::Result<()>;
    /// Its log, named in the messages about it.
    fn log_path(&self) -> &Path;
}

impl Child for Proc {
    fn name(&self) -> &'static str {
        self.name
    }

    fn start(&mut self) -> anyhow::Result<()> {
        self.launch()
    }

    fn exited(&mut self) -> Option<String> {
        Proc::exited(self).map(|s| s.to_string())
    }

    fn wait_ready(&mut self, prefix: &str) -> anyhow::Result<()> {
        self.wait_line(prefix).map(drop)
    }

    fn log_path(&self) -> &Path {
        Proc::log_path(self)
    }
}

/// What to do when a member exits.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum OnExit {
    /// Start it again after its backoff (`fdi run`, a plant).
    Restart,
    /// Leave it down and go on (a benchmark's board-sim at the end of its scenario).
    Leave,
    /// The run has failed: [`Supervisor::failure`] says why (a demo).
    Fail,
}

/// One member's place in its life.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum Phase {
    /// Not started: the path it needs is missing.
    Waiting,
    /// Started and not seen to exit.
    Running,
    /// Exited; started again at the backoff's due time.
    Down,
    /// Exited and left down ([`OnExit::Leave`] or [`OnExit::Fail`]).
    Ended,
}

/// A supervised process and how to treat it.
#[derive(Debug)]
pub struct Member<C> {
    /// The process.
    pub child: C,
    on_exit: OnExit,
    /// Started only once this path exists.
    needs: Option<PathBuf>,
    /// Waits for this line on its stdout at its first start.
    ready: Option<&'static str>,
    phase: Phase,
    backoff: Backoff,
    /// Times it was started again.
    pub restarts: u32,
}

impl<C: Child> Member<C> {
    /// A member restarted when it exits, with nothing to wait for: the defaults.
    pub fn new(child: C) -> Self {
        Self {
            child,
            on_exit: OnExit::Restart,
            needs: None,
            ready: None,
            phase: Phase::Waiting,
            backoff: Backoff::default(),
            restarts: 0,
        }
    }

    /// What to do when it exits (default [`OnExit::Restart`]).
    pub fn on_exit(mut self, on_exit: OnExit) -> Self {
        self.on_exit = on_exit;
        self
    }

    /// Start it only once `path` exists, and start it then (default: at once).
    pub fn needs(mut self, path: impl Into<PathBuf>) -> Self {
        self.needs = Some(path.into());
        self
    }

    /// At its first start, wait for a stdout line starting with `prefix` (default: do not).
    pub fn ready_line(mut self, prefix: &'static str) -> Self {
        self.ready = Some(prefix);
        self
    }

    /// Where it is in its life.
    pub fn phase(&self) -> Phase {
        self.phase
    }
}

/// What happened to a member, one line each (the launcher prints them).
#[derive(Debug, Clone, PartialEq, Eq)]
pub enum Event {
    /// The path a member needs is missing; it starts when the path appears.
    Missing {
        /// The member.
        name: &'static str,
        /// The path.
        path: PathBuf,
    },
    /// The path is back; the member is started.
    Back {
        /// The member.
        name: &'static str,
        /// The path.
        path: PathBuf,
    },
    /// It exited.
    Exited {
        /// The member.
        name: &'static str,
        /// How.
        status: String,
        /// When it is started again; `None`: it is not.
        restart_in: Option<Duration>,
        /// Its log.
        log: PathBuf,
    },
    /// It was started again.
    Restarted {
        /// The member.
        name: &'static str,
        /// Restarts so far.
        restarts: u32,
    },
    /// Starting it failed; tried again after its backoff.
    StartFailed {
        /// The member.
        name: &'static str,
        /// Why.
        error: String,
    },
}

impl fmt::Display for Event {
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        match self {
            Self::Missing { name, path } => write!(
                f,
                "serial port {} is missing (adapter unplugged or wrong path?); {name} starts when it appears",
                path.display()
            ),
            Self::Back { name, path } => {
                write!(f, "serial port {} is back; {name} starts", path.display())
            }
            Self::Exited { name, status, restart_in: Some(d), log } => write!(
                f,
                "{name} exited ({status}); restarting it in {:.0} s (see {})",
                d.as_secs_f64(),
                log.display()
            ),
            Self::Exited { name, status, restart_in: None, log } => {
                write!(f, "{name} exited ({status}); see {}", log.display())
            }
            Self::Restarted { name, restarts } => {
                write!(f, "{name} restarted (restart {restarts})")
            }
            Self::StartFailed { name, error } => {
                write!(f, "starting {name} failed ({error}); trying again")
            }
        }
    }
}

/// One instance's processes, supervised.
#[derive(Debug)]
pub struct Supervisor<C> {
    members: Vec<Member<C>>,
    failure: Option<String>,
}

impl<C: Child> Supervisor<C> {
    /// The members, started in this order by [`Supervisor::start`].
    pub fn new(members: Vec<Member<C>>) -> Self {
        Self { members, failure: None }
    }

    /// Step one: starts every member in order, except one whose path is
    /// missing (reported as [`Event::Missing`]; [`Supervisor::tick`] starts
    /// it once the path exists). A member that cannot be started at all
    /// (no binary, not ready) is an error.
    pub fn start(
        &mut self,
        now_ns: u64,
        exists: impl Fn(&Path) -> bool,
        events: &mut Vec<Event>,
    ) -> anyhow::Result<()> {
        for m in &mut self.members {
            if let Some(path) = &m.needs
                && !exists(path)
            {
                events.push(Event::Missing { name: m.child.name(), path: path.clone() });
                continue;
            }
            m.child.start()?;
            if let Some(prefix) = m.ready {
                m.child.wait_ready(prefix)?;
            }
            m.phase = Phase::Running;
            m.backoff = Backoff::started(now_ns);
        }
        Ok(())
    }

    /// Step two, on the caller's schedule: notes what exited, starts again
    /// what is due, starts what waited for a path that is now there.
    pub fn tick(&mut self, now_ns: u64, exists: impl Fn(&Path) -> bool, events: &mut Vec<Event>) {
        for m in &mut self.members {
            let name = m.child.name();
            match m.phase {
                Phase::Ended => {}
                Phase::Waiting => {
                    let Some(path) = &m.needs else { continue };
                    if !exists(path) {
                        continue;
                    }
                    events.push(Event::Back { name, path: path.clone() });
                    match m.child.start() {
                        Ok(()) => {
                            m.phase = Phase::Running;
                            m.backoff = Backoff::started(now_ns);
                        }
                        Err(e) => events.push(Event::StartFailed { name, error: format!("{e:#}") }),
                    }
                }
                Phase::Down => {
                    if !m.backoff.due(now_ns) {
                        continue;
                    }
                    match m.child.start() {
                        Ok(()) => {
                            m.phase = Phase::Running;
                            m.restarts += 1;
                            events.push(Event::Restarted { name, restarts: m.restarts });
                        }
                        Err(e) => {
                            m.backoff.retry(now_ns);
                            events.push(Event::StartFailed { name, error: format!("{e:#}") });
                        }
                    }
                }
                Phase::Running => {
                    let Some(status) = m.child.exited() else { continue };
                    let log = m.child.log_path().to_owned();
                    let restart_in = match m.on_exit {
                        OnExit::Restart => {
                            m.phase = Phase::Down;
                            Some(m.backoff.exited(now_ns))
                        }
                        OnExit::Leave => {
                            m.phase = Phase::Ended;
                            None
                        }
                        OnExit::Fail => {
                            m.phase = Phase::Ended;
                            if self.failure.is_none() {
                                self.failure = Some(format!(
                                    "{name} exited ({status}); see {}",
                                    log.display()
                                ));
                            }
                            None
                        }
                    };
                    events.push(Event::Exited { name, status, restart_in, log });
                }
            }
        }
    }

    /// Why the run cannot go on: a member with [`OnExit::Fail`] exited.
    pub fn failure(&self) -> Option<&str> {
        self.failure.as_deref()
    }

    /// The members, in start order.
    pub fn members(&self) -> &[Member<C>] {
        &self.members
    }

    /// The members, in start order, to stop or measure.
    pub fn members_mut(&mut self) -> &mut [Member<C>] {
        &mut self.members
    }

    /// The member named `name`.
    pub fn get(&self, name: &str) -> Option<&Member<C>> {
        self.members.iter().find(|m| m.child.name() == name)
    }

    /// Restarts per member, in start order.
    pub fn restarts(&self) -> Vec<(&'static str, u32)> {
        self.members.iter().map(|m| (m.child.name(), m.restarts)).collect()
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use std::cell::RefCell;
    use std::collections::HashSet;

    /// A child whose exits and start failures the test scripts.
    #[derive(Debug)]
    struct Scripted {
        name: &'static str,
        log: PathBuf,
        starts: u32,
        running: bool,
        /// The next `start` fails this many times.
        failing_starts: u32,
        /// The next `exited` reports this.
        exit: Option<String>,
        readied: Vec<String>,
    }

    fn child(name: &'static str) -> Scripted {
        Scripted {
            name,
            log: PathBuf::from(format!("/state/{name}.log")),
            starts: 0,
            running: false,
            failing_starts: 0,
            exit: None,
            readied: Vec::new(),
        }
    }

    impl Child for Scripted {
        fn name(&self) -> &'static str {
            self.name
        }
        fn start(&mut self) -> anyhow::Result<()> {
            if self.failing_starts > 0 {
                self.failing_starts -= 1;
                anyhow::bail!("no such file");
            }
            self.starts += 1;
            self.running = true;
            Ok(())
        }
        fn exited(&mut self) -> Option<String> {
            let e = self.exit.take();
            if e.is_some() {
                self.running = false;
            }
            e
        }
        fn wait_ready(&mut self, prefix: &str) -> anyhow::Result<()> {
            self.readied.push(prefix.to_owned());
            Ok(())
        }
        fn log_path(&self) -> &Path {
            &self.log
        }
    }

    const S: u64 = 1_000_000_000;

    fn names(events: &[Event]) -> Vec<String> {
        events.iter().map(ToString::to_string).collect()
    }

    #[test]
    fn an_exited_process_is_restarted_with_a_doubling_backoff() {
        let mut sup = Supervisor::new(vec![Member::new(child("estimator"))]);
        let mut ev = Vec::new();
        sup.start(0, |_| true, &mut ev).unwrap();
        assert!(ev.is_empty());
        assert_eq!(sup.members()[0].phase(), Phase::Running);

        sup.members_mut()[0].child.exit = Some("signal: 9 (SIGKILL)".into());
        sup.tick(10 * S, |_| true, &mut ev);
        assert_eq!(
            names(&ev),
            [
                "estimator exited (signal: 9 (SIGKILL)); restarting it in 1 s (see /state/estimator.log)"
            ]
        );
        ev.clear();
        // Not before its second.
        sup.tick(10 * S + S / 2, |_| true, &mut ev);
        assert!(ev.is_empty());
        assert_eq!(sup.members()[0].phase(), Phase::Down);
        sup.tick(11 * S, |_| true, &mut ev);
        assert_eq!(names(&ev), ["estimator restarted (restart 1)"]);
        assert_eq!(sup.members()[0].child.starts, 2);

        // Exits again within the minute: 2 s.
        ev.clear();
        sup.members_mut()[0].child.exit = Some("exit status: 1".into());
        sup.tick(12 * S, |_| true, &mut ev);
        assert!(names(&ev)[0].contains("restarting it in 2 s"), "{ev:?}");
        sup.tick(14 * S, |_| true, &mut ev);
        assert_eq!(sup.restarts(), [("estimator", 2)]);
        assert!(sup.failure().is_none());
    }

    #[test]
    fn a_failed_restart_is_tried_again() {
        let mut sup = Supervisor::new(vec![Member::new(child("classifier"))]);
        let mut ev = Vec::new();
        sup.start(0, |_| true, &mut ev).unwrap();
        sup.members_mut()[0].child.exit = Some("exit status: 2".into());
        sup.tick(S, |_| true, &mut ev);
        sup.members_mut()[0].child.failing_starts = 1;
        ev.clear();
        sup.tick(2 * S, |_| true, &mut ev);
        assert_eq!(names(&ev), ["starting classifier failed (no such file); trying again"]);
        ev.clear();
        sup.tick(3 * S, |_| true, &mut ev);
        assert_eq!(names(&ev), ["classifier restarted (restart 1)"]);
    }

    #[test]
    fn a_member_waits_for_its_port_and_the_others_run() {
        let present: RefCell<HashSet<PathBuf>> = RefCell::new(HashSet::new());
        let exists = |p: &Path| present.borrow().contains(p);
        let mut sup = Supervisor::new(vec![
            Member::new(child("classifier")),
            Member::new(child("estimator")),
            Member::new(child("acquisition")).needs("/dev/ttyUSB7"),
        ]);
        let mut ev = Vec::new();
        sup.start(0, exists, &mut ev).unwrap();
        assert_eq!(
            names(&ev),
            [
                "serial port /dev/ttyUSB7 is missing (adapter unplugged or wrong path?); acquisition starts when it appears"
            ]
        );
        let phases: Vec<Phase> = sup.members().iter().map(Member::phase).collect();
        assert_eq!(phases, [Phase::Running, Phase::Running, Phase::Waiting]);
        ev.clear();
        sup.tick(S, exists, &mut ev);
        assert!(ev.is_empty(), "a missing port is said once: {ev:?}");

        present.borrow_mut().insert(PathBuf::from("/dev/ttyUSB7"));
        sup.tick(2 * S, exists, &mut ev);
        assert_eq!(names(&ev), ["serial port /dev/ttyUSB7 is back; acquisition starts"]);
        assert_eq!(sup.get("acquisition").unwrap().phase(), Phase::Running);
        assert_eq!(sup.get("acquisition").unwrap().restarts, 0, "a first start is no restart");
    }

    #[test]
    fn fail_ends_the_run_and_leave_goes_on() {
        let mut sup = Supervisor::new(vec![
            Member::new(child("board-sim")).on_exit(OnExit::Leave).ready_line("ready"),
            Member::new(child("acquisition")).on_exit(OnExit::Fail),
        ]);
        let mut ev = Vec::new();
        sup.start(0, |_| true, &mut ev).unwrap();
        assert_eq!(sup.members()[0].child.readied, ["ready"]);
        assert!(sup.members()[1].child.readied.is_empty());

        sup.members_mut()[0].child.exit = Some("exit status: 0".into());
        sup.tick(S, |_| true, &mut ev);
        assert_eq!(names(&ev), ["board-sim exited (exit status: 0); see /state/board-sim.log"]);
        assert!(sup.failure().is_none());
        sup.tick(100 * S, |_| true, &mut ev);
        assert_eq!(sup.members()[0].child.starts, 1, "left down");

        sup.members_mut()[1].child.exit = Some("exit status: 1".into());
        sup.tick(101 * S, |_| true, &mut ev);
        assert_eq!(
            sup.failure(),
            Some("acquisition exited (exit status: 1); see /state/acquisition.log")
        );
        assert_eq!(sup.members()[1].phase(), Phase::Ended);
    }

    #[test]
    fn a_process_that_cannot_start_at_all_is_an_error() {
        let mut c = child("estimator");
        c.failing_starts = 1;
        let mut sup = Supervisor::new(vec![Member::new(c)]);
        let err = sup.start(0, |_| true, &mut Vec::new()).unwrap_err();
        assert_eq!(err.to_string(), "no such file");
    }
}
