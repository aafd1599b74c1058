//! The diagnosis side: [`Reporter`] turns the instance's diagnoses into
//! state and event records. It is a plain state machine over the
//! diagnoses, the link reports and the clock, all passed in; it never
//! waits and allocates only for a record.
//!
//! - An event for every change of what is reported ([`Reported`]: the class
//!   and the state), with the before and the after.
//! - A state at once on such a change; otherwise at most once per
//!   `state_interval`, the latest diagnosis at the end of each interval in
//!   which one arrived.
//! - When no diagnosis at all comes for [`SILENCE`] (the classifier is
//!   gone: it sends heartbeats while it runs), the plant link itself reports
//!   `stale`.

use std::time::SystemTime;

use shared::{Diagnosis, LinkHealth};

use crate::payload::{EventRecord, LinkView, Reported, StateRecord};

/// No diagnosis for this long (ns): the classifier is gone, the state is
/// reported `stale` (the classifier's own heartbeats come once a second).
pub const SILENCE: u64 = 5_000_000_000;
/// A link report older than this (ns) says `connected: false` (acquisition
/// reports once a second).
pub const LINK_STALE: u64 = 3_000_000_000;

/// What one step produced.
#[derive(Debug, Default, Clone, PartialEq)]
pub struct Output {
    /// A change, to queue.
    pub event: Option<EventRecord>,
    /// A state, to publish.
    pub state: Option<StateRecord>,
}

/// The diagnosis side's state.
#[derive(Debug)]
pub struct Reporter {
    interval_ns: u64,
    period_s: f64,
    /// What was last reported (for the next event's `before`).
    last: Option<Reported>,
    /// The latest diagnosis, and when it came.
    latest: Option<(Diagnosis, u64)>,
    /// When a state was last published.
    last_state_ns: Option<u64>,
    /// A diagnosis came since the last state.
    pending: bool,
    /// [`SILENCE`] passed without a diagnosis: `stale` is reported.
    silent: bool,
    /// The latest link report, and when it came.
    link: Option<(LinkHealth, u64)>,
}

impl Reporter {
    /// A reporter that publishes the state at most every `interval_ns`;
    /// `last`: what was last reported before (the queue file's last
    /// event), `period_s`: the frame period.
    pub fn new(interval_ns: u64, period_s: f64, last: Option<Reported>) -> Self {
        Self {
            interval_ns,
            period_s,
            last,
            latest: None,
            last_state_ns: None,
            pending: false,
            silent: false,
            link: None,
        }
    }

    /// A diagnosis arrived at `now_ns` (CLOCK_MONOTONIC), `wall` (UTC).
    pub fn on_diagnosis(&mut self, d: &Diagnosis, now_ns: u64, wall: SystemTime) -> Output {
        self.latest = Some((*d, now_ns));
        self.silent = false;
        self.report(Reported::of(d), now_ns, wall)
    }

    /// A link report arrived at `now_ns`.
    pub fn on_link(&mut self, h: &LinkHealth, now_ns: u64) {
        self.link = Some((*h, now_ns));
    }

    /// Time passed: the state at the end of an interval, or `stale` after
    /// [`SILENCE`]. Call at [`Reporter::deadline`] (or later).
    pub fn on_tick(&mut self, now_ns: u64, wall: SystemTime) -> Output {
        if let Some((_, at)) = self.latest
            && !self.silent
            && now_ns.saturating_sub(at) >= SILENCE
        {
            self.silent = true;
            return self.report(Reported::STALE, now_ns, wall);
        }
        if self.pending && self.last_state_ns.is_some_and(|t| now_ns >= t + self.interval_ns) {
            return Output { event: None, state: Some(self.state(now_ns, wall)) };
        }
        Output::default()
    }

    /// Stopping: the latest state now if it has not been sent (the end
    /// of a run must not leave the plant an interval behind).
    pub fn flush(&mut self, now_ns: u64, wall: SystemTime) -> Output {
        if self.pending {
            return Output { event: None, state: Some(self.state(now_ns, wall)) };
        }
        Output::default()
    }

    /// When [`Reporter::on_tick`] has something to do next, if ever.
    pub fn deadline(&self) -> Option<u64> {
        let state =
            self.pending.then(|| self.last_state_ns.map(|t| t + self.interval_ns)).flatten();
        let silence = match self.latest {
            Some((_, at)) if !self.silent => Some(at + SILENCE),
            _ => None,
        };
        match (state, silence) {
            (Some(a), Some(b)) => Some(a.min(b)),
            (a, b) => a.or(b),
        }
    }

    fn report(&mut self, now: Reported, now_ns: u64, wall: SystemTime) -> Output {
        let mut out = Output::default();
        if self.last != Some(now) {
            let (r_ohm, ke, motor_time_s) = self.values();
            out.event = Some(EventRecord {
                before: self.last,
                after: now,
                r_ohm,
                ke_v_per_rpm: ke,
                motor_time_s,
                time: wall,
            });
            self.last = Some(now);
            out.state = Some(self.state(now_ns, wall));
        } else if self.last_state_ns.is_none_or(|t| now_ns >= t + self.interval_ns) {
            out.state = Some(self.state(now_ns, wall));
        } else {
            self.pending = true;
        }
        out
    }

    fn values(&self) -> (f64, f64, Option<f64>) {
        match &self.latest {
            Some((d, _)) => (
                d.motor.r_ohm,
                d.motor.ke_v_per_rpm,
                // Rounded to the µs: 1999 × 0.02 is 39.98, not 39.980000000000004.
                (!d.is_heartbeat() && !self.silent)
                    .then_some((d.seq as f64 * self.period_s * 1e6).round() / 1e6),
            ),
            None => (f64::NAN, f64::NAN, None),
        }
    }

    fn state(&mut self, now_ns: u64, wall: SystemTime) -> StateRecord {
        self.pending = false;
        self.last_state_ns = Some(now_ns);
        let (r_ohm, ke_v_per_rpm, motor_time_s) = self.values();
        let m = self.latest.map_or(shared::MotorState::UNKNOWN, |(d, _)| d.motor);
        let why = match &self.latest {
            Some((d, _)) if !self.silent => shared::why::text(d.why),
            _ => "",
        };
        let posteriors = match &self.latest {
            Some((d, _)) if !self.silent => {
                let n = (d.n_classes as usize).min(shared::MAX_CLASSES);
                d.posteriors[..n].to_vec()
            }
            _ => Vec::new(),
        };
        StateRecord {
            reported: if self.silent {
                Reported::STALE
            } else {
                self.last.unwrap_or(Reported::STALE)
            },
            posteriors,
            r_ohm,
            ke_v_per_rpm,
            delta_r_ohm: m.delta_r_ohm,
            delta_r_sd: m.delta_r_sd,
            delta_i_a: m.delta_i_a,
            delta_i_sd: m.delta_i_sd,
            why,
            link: self.link.map(|(h, at)| {
                let d = self.latest.map(|(d, _)| d).unwrap_or_default();
                LinkView::of(&h, &d, now_ns.saturating_sub(at) < LINK_STALE)
            }),
            motor_time_s,
            time: wall,
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use shared::DiagnosisState;

    const MS: u64 = 1_000_000;
    const WALL: SystemTime = SystemTime::UNIX_EPOCH;

    fn diag(seq: u64, class: i32, state: DiagnosisState) -> Diagnosis {
        let mut d = Diagnosis {
            seq,
            reported_class: class,
            state: state as u8,
            n_classes: 2,
            motor: shared::MotorState { r_ohm: 2.2, ..Default::default() },
            ..Diagnosis::default()
        };
        d.stamps.sample_ns = 1 + seq;
        d.posteriors[0] = 0.9;
        d.posteriors[1] = 0.1;
        d
    }

    fn ok(seq: u64, class: i32) -> Diagnosis {
        diag(seq, class, DiagnosisState::Ok)
    }

    #[test]
    fn events_only_on_a_change_of_class_or_state() {
        let mut sut = Reporter::new(1000 * MS, 0.02, None);
        let mut events = Vec::new();
        let stream = [
            diag(0, shared::CLASS_NONE, DiagnosisState::Changing),
            diag(1, shared::CLASS_NONE, DiagnosisState::Changing),
            ok(2, 0),
            ok(3, 0),
            ok(4, 0),
            ok(5, 1),
            diag(6, shared::CLASS_UNKNOWN, DiagnosisState::Unknown),
            diag(7, shared::CLASS_UNKNOWN, DiagnosisState::Unknown),
            ok(8, 1),
        ];
        for (i, d) in stream.iter().enumerate() {
            if let Some(e) = sut.on_diagnosis(d, i as u64 * MS, WALL).event {
                events.push((e.before, e.after));
            }
        }
        let r = |class, state| Reported { class, state };
        use DiagnosisState::*;
        assert_eq!(
            events,
            [
                (None, r(None, Changing)),
                (Some(r(None, Changing)), r(Some(0), Ok)),
                (Some(r(Some(0), Ok)), r(Some(1), Ok)),
                (Some(r(Some(1), Ok)), r(None, Unknown)),
                (Some(r(None, Unknown)), r(Some(1), Ok)),
            ]
        );
    }

    #[test]
    fn a_restart_goes_on_from_the_last_event() {
        let last = Reported { class: Some(0), state: DiagnosisState::Ok };
        let mut sut = Reporter::new(1000 * MS, 0.02, Some(last));
        assert_eq!(sut.on_diagnosis(&ok(0, 0), 0, WALL).event, None);
        let e = sut.on_diagnosis(&ok(1, 2), MS, WALL).event.unwrap();
        assert_eq!(e.before, Some(last));
    }

    #[test]
    fn state_at_most_once_per_interval_and_at_once_on_a_change() {
        let mut sut = Reporter::new(100 * MS, 0.02, None);
        let mut states = Vec::new();
        // One diagnosis a ms for 350 ms, one class change at 250 ms.
        for t in 0..350u64 {
            let d = if t < 250 { ok(t, 0) } else { ok(t, 1) };
            if let Some(s) = sut.on_diagnosis(&d, t * MS, WALL).state {
                states.push((t, s.reported.class));
            }
            if sut.deadline().is_some_and(|dl| dl <= t * MS)
                && let Some(s) = sut.on_tick(t * MS, WALL).state
            {
                states.push((t, s.reported.class));
            }
        }
        assert_eq!(
            states,
            [(0, Some(0)), (100, Some(0)), (200, Some(0)), (250, Some(1))],
            "the interval restarts at a change"
        );
        // The latest of an interval goes out at its end even if nothing follows.
        assert_eq!(sut.deadline(), Some(350 * MS));
        let s = sut.on_tick(350 * MS, WALL).state.unwrap();
        assert_eq!(s.motor_time_s, Some(349.0 * 0.02));
        assert_eq!(sut.on_tick(351 * MS, WALL), Output::default());
    }

    #[test]
    fn a_stop_sends_the_latest_state_not_yet_sent() {
        let mut sut = Reporter::new(100 * MS, 0.02, None);
        assert!(sut.on_diagnosis(&ok(0, 0), 0, WALL).state.is_some());
        assert!(sut.on_diagnosis(&ok(1, 0), MS, WALL).state.is_none(), "rate-limited");
        let s = sut.flush(2 * MS, WALL).state.expect("the latest at the stop");
        assert_eq!(s.motor_time_s, Some(0.02));
        assert_eq!(sut.flush(3 * MS, WALL), Output::default(), "once");
    }

    #[test]
    fn silence_is_reported_stale_once() {
        let mut sut = Reporter::new(100 * MS, 0.02, None);
        sut.on_diagnosis(&ok(0, 0), 0, WALL);
        assert_eq!(sut.deadline(), Some(SILENCE));
        let out = sut.on_tick(SILENCE, WALL);
        let e = out.event.unwrap();
        assert_eq!(e.after, Reported::STALE);
        let s = out.state.unwrap();
        assert_eq!((s.reported, s.posteriors.len(), s.motor_time_s), (Reported::STALE, 0, None));
        assert_eq!(sut.on_tick(2 * SILENCE, WALL), Output::default());
        assert_eq!(sut.deadline(), None);
        // back
        let e = sut.on_diagnosis(&ok(9, 0), 3 * SILENCE, WALL).event.unwrap();
        assert_eq!(e.before, Some(Reported::STALE));
    }

    #[test]
    fn link_goes_into_the_state_and_ages() {
        let mut sut = Reporter::new(100 * MS, 0.02, None);
        sut.on_link(&LinkHealth { connected: 1, frames_good: 5, ..LinkHealth::default() }, 0);
        let s = sut.on_diagnosis(&ok(0, 0), MS, WALL).state.unwrap();
        assert_eq!(s.link.map(|l| (l.connected, l.frames_good)), Some((true, 5)));
        let s = sut.on_diagnosis(&ok(1, 1), LINK_STALE, WALL).state.unwrap();
        assert_eq!(s.link.map(|l| l.connected), Some(false));
    }

    #[test]
    fn the_state_carries_the_size_of_the_departure_and_why() {
        let mut sut = Reporter::new(100 * MS, 0.02, None);
        let mut d = diag(0, shared::CLASS_UNKNOWN, DiagnosisState::Unknown);
        d.why = shared::why::BETWEEN;
        d.motor.delta_r_ohm = 0.61;
        d.motor.delta_r_sd = 0.02;
        d.motor.delta_i_a = 0.003;
        d.motor.delta_i_sd = 0.01;
        let s = sut.on_diagnosis(&d, 0, WALL).state.unwrap();
        assert_eq!(
            (s.delta_r_ohm, s.delta_r_sd, s.delta_i_a, s.delta_i_sd),
            (0.61, 0.02, 0.003, 0.01)
        );
        assert_eq!(s.why, "between classes");
        // the plant link's own stale says no why of the classifier's
        let s = sut.on_tick(SILENCE, WALL).state.unwrap();
        assert_eq!((s.reported, s.why), (Reported::STALE, ""));
        assert_eq!(s.delta_r_ohm, 0.61, "the last size known");
    }

    #[test]
    fn a_heartbeat_has_no_motor_time() {
        let mut sut = Reporter::new(100 * MS, 0.02, None);
        let mut h = diag(7, shared::CLASS_NONE, DiagnosisState::Stale);
        h.stamps = shared::Stamps::default();
        let s = sut.on_diagnosis(&h, 0, WALL).state.unwrap();
        assert_eq!((s.reported, s.motor_time_s), (Reported::STALE, None));
    }
}
