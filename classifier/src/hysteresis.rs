//! Hysteresis on the instant decisions: a class (or "unknown") is reported
//! only once it has held for a number of consecutive estimates, so that one
//! noisy estimate never flips an alarm.
//!
//! A *prior* class (the one reported before a restart or before the
//! estimates went stale) is reported again at once if the first instant
//! class that names something (not "no class yet") agrees with it, and
//! forgotten if it does not: a warm start is
//! back at once, a changed motor waits for the hold like any new class.

use shared::CLASS_NONE;

/// Debounces instant classes into the reported class.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub struct Hysteresis {
    hold: u32,
    candidate: i32,
    run: u32,
    reported: i32,
    reported_for: u64,
    prior: i32,
}

impl Hysteresis {
    /// Reports a class once it has been the instant class `hold` times in a
    /// row (`hold` 0 is taken as 1: every estimate is reported at once).
    /// Until then the reported class is [`CLASS_NONE`].
    pub fn new(hold: u32) -> Self {
        Self {
            hold: hold.max(1),
            candidate: CLASS_NONE,
            run: 0,
            reported: CLASS_NONE,
            reported_for: 0,
            prior: CLASS_NONE,
        }
    }

    /// As [`Hysteresis::new`], with `prior` (a class or
    /// [`shared::CLASS_UNKNOWN`]; [`CLASS_NONE`] for none) confirmed by the
    /// first agreeing instant class.
    pub fn with_prior(hold: u32, prior: i32) -> Self {
        Self { prior, ..Self::new(hold) }
    }

    /// Stops reporting: the reported class becomes [`CLASS_NONE`] and the
    /// class reported until now becomes the prior (see the module docs).
    pub fn suspend(&mut self) {
        if self.reported != CLASS_NONE {
            self.prior = self.reported;
        }
        self.reported = CLASS_NONE;
        self.candidate = CLASS_NONE;
        self.run = 0;
        self.reported_for = 0;
    }

    /// The prior waiting for confirmation, or [`CLASS_NONE`].
    pub fn prior(&self) -> i32 {
        self.prior
    }

    /// Takes the next instant class (0.., or [`shared::CLASS_UNKNOWN`]) and
    /// returns the reported class.
    pub fn update(&mut self, instant: i32) -> i32 {
        // the prior waits for the first estimate that says something
        let prior = if instant == CLASS_NONE {
            self.prior
        } else {
            std::mem::replace(&mut self.prior, CLASS_NONE)
        };
        if prior != CLASS_NONE && instant == prior && self.reported == CLASS_NONE {
            self.candidate = instant;
            self.run = self.hold;
            self.reported = instant;
            self.reported_for = 1;
            return self.reported;
        }
        if instant == self.candidate {
            self.run = self.run.saturating_add(1);
        } else {
            self.candidate = instant;
            self.run = 1;
        }
        if self.run >= self.hold && self.reported != self.candidate {
            self.reported = self.candidate;
            self.reported_for = 0;
        }
        self.reported_for = self.reported_for.saturating_add(1);
        self.reported
    }

    /// The reported class.
    pub fn reported(&self) -> i32 {
        self.reported
    }

    /// Estimates since the reported class last changed (including the one
    /// that changed it).
    pub fn reported_for(&self) -> u64 {
        self.reported_for
    }

    /// The configured hold.
    pub fn hold(&self) -> u32 {
        self.hold
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use shared::CLASS_UNKNOWN;

    #[test]
    fn reports_none_until_a_class_has_held() {
        let mut sut = Hysteresis::new(3);
        assert_eq!(sut.update(1), CLASS_NONE);
        assert_eq!(sut.update(1), CLASS_NONE);
        assert_eq!(sut.update(1), 1);
    }

    #[test]
    fn holds_through_one_noisy_estimate() {
        let mut sut = Hysteresis::new(5);
        for _ in 0..5 {
            sut.update(0);
        }
        assert_eq!(sut.reported(), 0);
        assert_eq!(sut.update(3), 0);
        assert_eq!(sut.update(CLASS_UNKNOWN), 0);
        for _ in 0..10 {
            assert_eq!(sut.update(0), 0);
        }
    }

    #[test]
    fn changes_after_the_new_class_held_for_the_hold() {
        let mut sut = Hysteresis::new(4);
        for _ in 0..4 {
            sut.update(0);
        }
        for k in 1..4 {
            assert_eq!(sut.update(CLASS_UNKNOWN), 0, "after {k}");
        }
        assert_eq!(sut.update(CLASS_UNKNOWN), CLASS_UNKNOWN);
        assert_eq!(sut.reported_for(), 1);
    }

    #[test]
    fn a_prior_is_back_at_once_when_confirmed_and_forgotten_when_not() {
        let mut sut = Hysteresis::with_prior(5, 2);
        assert_eq!(sut.update(2), 2);
        let mut sut = Hysteresis::with_prior(3, 2);
        assert_eq!(sut.update(1), CLASS_NONE);
        assert_eq!(sut.update(2), CLASS_NONE, "the prior is gone after one disagreement");
        assert_eq!(sut.update(2), CLASS_NONE);
        assert_eq!(sut.update(2), 2);
        // "no class yet" neither confirms nor forgets it
        let mut sut = Hysteresis::with_prior(5, 2);
        assert_eq!(sut.update(CLASS_NONE), CLASS_NONE);
        assert_eq!(sut.update(CLASS_NONE), CLASS_NONE);
        assert_eq!(sut.prior(), 2);
        assert_eq!(sut.update(2), 2);
    }

    #[test]
    fn suspend_reports_none_and_keeps_the_class_as_prior() {
        let mut sut = Hysteresis::new(3);
        for _ in 0..3 {
            sut.update(4);
        }
        sut.suspend();
        assert_eq!(sut.reported(), CLASS_NONE);
        assert_eq!(sut.prior(), 4);
        assert_eq!(sut.update(4), 4);
    }

    #[test]
    fn hold_zero_and_one_report_at_once() {
        for hold in [0, 1] {
            let mut sut = Hysteresis::new(hold);
            assert_eq!(sut.update(2), 2);
            assert_eq!(sut.update(4), 4);
        }
    }
}
