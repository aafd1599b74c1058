//! When to wake for the next frame: once the frames come at the period,
//! the loop sleeps on absolute time until shortly before the next frame's
//! last byte is due, instead of waking for every byte.
//!
//! The board sends frame k from t₀ + k·period, one character every 10/baud
//! (SPEC §2), so a frame's last byte is due one period after the last one.
//! [`Pacer`] predicts that instant from the stamps of the frames so far and
//! keeps a lead before it:
//!
//! - **Off** (at start, after a request, a deadline miss, a lost port, or
//!   frames coming faster than the period, as in a fast run): the loop waits
//!   readable and reads what comes, as often as it comes. Nothing is
//!   predicted.
//! - **Engaged** once [`ENGAGE_AFTER`] intervals in a row between frames were
//!   one period (± a quarter). Then, per frame: one absolute sleep to
//!   `predicted − lead`, one read of what has arrived (the frame but its
//!   last byte or so), and a wait readable for the rest, so the last byte's
//!   stamp is still the read that brought it. Steady state: two wake-ups.
//!
//! The prediction is the last frame's plus the board's period as measured
//! (the mean interval between honest stamps: the board's clock is not
//! ours), and follows the earliest honest stamps: a stamp can be late (the
//! wake-up came late) but never early, so an earlier stamp than predicted
//! moves the prediction to it at once, a later one only by an eighth of the
//! difference (a late board, a late wake-up).
//!
//! The lead is half a character (the timer wake falls between the frame's
//! last two bytes) plus what the wake-ups have shown they need: if the
//! frame is already complete at the timer wake, its stamp is only an upper
//! bound of its last byte, and the lead doubles (up to [`Pacer::lead_max`]);
//! at every other timer wake it shrinks back by a sixteenth of its excess
//! (a time constant of 16 frames). [`LATE_WAKES_TO_DISENGAGE`] such wakes in
//! a row mean the prediction is wrong (the board's schedule moved earlier):
//! the pacer turns off and measures again. Nothing here allocates or
//! reads a clock: the caller passes the times.
//!
//! Why not termios VMIN = 11 instead: measured on a pseudo-terminal at the
//! board's pace, poll(2) and read(2) then return once per frame, but the
//! kernel still wakes the waiting thread at every byte that arrives (the
//! line discipline wakes its readers on each receive, and the wait re-checks
//! VMIN): 2199 context switches for 200 frames, as many as reading byte by
//! byte. Sleeping on the clock keeps the thread off the line's wait queue
//! until the last byte is near: two wake-ups a frame.

/// Consecutive intervals of one period (± a quarter) before sleeping on the
/// prediction.
pub const ENGAGE_AFTER: u32 = 4;

/// Timer wakes in a row that found their frame complete, after which the
/// prediction is taken for wrong (the board's schedule moved earlier) and
/// the pacer measures again from honest stamps.
pub const LATE_WAKES_TO_DISENGAGE: u32 = 3;

/// What the loop should do next on an open line.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum Plan {
    /// Wait readable (until the deadline or the next report).
    Wait,
    /// Sleep until this instant (CLOCK_MONOTONIC ns), then read what has
    /// arrived and tell [`Pacer::after_timer_wake`].
    SleepUntil(u64),
}

/// The frame-arrival predictor and the wake-up lead.
#[derive(Debug, Clone, Copy)]
pub struct Pacer {
    period_ns: u64,
    lead_ns: u64,
    lead_base: u64,
    lead_max: u64,
    /// The last frame's stamp, while frames keep coming.
    last_ns: Option<u64>,
    /// Whether that stamp was honest (not a timer wake's upper bound).
    last_honest: bool,
    /// The board's period as measured (its clock is not ours): the mean
    /// interval between honest stamps of consecutive frames.
    board_period_ns: u64,
    /// Intervals of one period in a row.
    regular: u32,
    /// `Some(predicted last byte of the next frame)` while engaged.
    predicted: Option<u64>,
    /// True between the timer wake and the frame's completion.
    woken: bool,
    /// Timer wakes in a row that found the frame complete.
    late_in_row: u32,
    /// Counters: timer wakes, and those that found the frame complete.
    timer_wakes: u64,
    late_wakes: u64,
}

impl Pacer {
    /// A pacer for frames every `period_ns`, characters every `char_ns`.
    pub fn new(period_ns: u64, char_ns: u64) -> Self {
        let lead_base = char_ns / 2;
        let lead_max = (8 * char_ns).min(period_ns / 4).max(lead_base);
        Self {
            period_ns,
            board_period_ns: period_ns,
            last_honest: false,
            lead_ns: lead_base,
            lead_base,
            lead_max,
            last_ns: None,
            regular: 0,
            predicted: None,
            woken: false,
            late_in_row: 0,
            timer_wakes: 0,
            late_wakes: 0,
        }
    }

    /// Whether the loop sleeps on the prediction.
    pub fn engaged(&self) -> bool {
        self.predicted.is_some()
    }

    /// The lead before the predicted last byte (ns).
    pub fn lead_ns(&self) -> u64 {
        self.lead_ns
    }

    /// The most the lead grows to: 8 characters, at most a quarter period.
    pub fn lead_max(&self) -> u64 {
        self.lead_max
    }

    /// The board's period as measured (ns).
    pub fn board_period_ns(&self) -> u64 {
        self.board_period_ns
    }

    /// The predicted last byte of the next frame, while engaged.
    pub fn predicted(&self) -> Option<u64> {
        self.predicted
    }

    /// Timer wakes so far, and how many found their frame already complete
    /// (its stamp an upper bound).
    pub fn wakes(&self) -> (u64, u64) {
        (self.timer_wakes, self.late_wakes)
    }

    /// What to do next, on an open line.
    pub fn plan(&self) -> Plan {
        match self.predicted {
            Some(p) if !self.woken => Plan::SleepUntil(p.saturating_sub(self.lead_ns)),
            _ => Plan::Wait,
        }
    }

    /// Back to waiting for every byte, and to measuring the intervals from
    /// scratch: the schedule is unknown (a request, a miss, a lost port).
    pub fn disengage(&mut self) {
        self.last_ns = None;
        self.last_honest = false;
        self.late_in_row = 0;
        self.regular = 0;
        self.predicted = None;
        self.woken = false;
    }

    /// A frame was completed by the read at `t_ns`. `honest`: that read
    /// followed a wait for readable (not the timer wake, which may have come
    /// after the last byte).
    pub fn on_frame(&mut self, t_ns: u64, honest: bool) {
        let nominal = self.period_ns;
        let interval = self.last_ns.map(|l| t_ns.saturating_sub(l));
        match interval {
            Some(i) if i.abs_diff(nominal) <= nominal / 4 => {
                self.regular += 1;
                if honest && self.last_honest {
                    // The stamps' lateness differences average out; a board
                    // clock 1 % off would otherwise leave the prediction behind.
                    let d = (i as i64 - self.board_period_ns as i64) / 32;
                    self.board_period_ns = self.board_period_ns.saturating_add_signed(d);
                }
            }
            _ => self.regular = 0,
        }
        self.last_ns = Some(t_ns);
        self.last_honest = honest;
        self.woken = false;
        let period = self.board_period_ns;
        match self.predicted {
            Some(_) if interval.is_some_and(|i| i < nominal / 2) => {
                // Frames faster than the period (a backlog, a fast run).
                let last = self.last_ns;
                self.disengage();
                (self.last_ns, self.last_honest) = (last, honest);
            }
            Some(p) if honest => {
                self.late_in_row = 0;
                self.predicted =
                    Some(if t_ns <= p { t_ns + period } else { p + period + (t_ns - p) / 8 });
            }
            Some(p) => {
                // Complete at the timer wake: the last byte came at or before
                // t_ns, how long before is unknown. Wake earlier next time.
                self.late_wakes += 1;
                self.late_in_row += 1;
                self.lead_ns = (self.lead_ns * 2).min(self.lead_max);
                self.predicted = Some(p.min(t_ns) + period);
                if self.late_in_row >= LATE_WAKES_TO_DISENGAGE {
                    self.disengage();
                }
            }
            None if self.regular >= ENGAGE_AFTER => {
                self.predicted = Some(t_ns + period);
                self.lead_ns = self.lead_base;
            }
            None => {}
        }
    }

    /// The timer wake's read is done: `completed` whether it completed a
    /// frame (then [`Pacer::on_frame`] was told, with `honest` false).
    pub fn after_timer_wake(&mut self, completed: bool) {
        self.timer_wakes += 1;
        if completed {
            return;
        }
        self.woken = true;
        // In time: the lead shrinks back towards half a character.
        self.lead_ns -= (self.lead_ns - self.lead_base) / 16;
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    const P: u64 = 20_000_000;
    const C: u64 = 520_833;

    fn engaged_at(t: u64) -> Pacer {
        let mut p = Pacer::new(P, C);
        for k in 0..=u64::from(ENGAGE_AFTER) {
            assert!(!p.engaged());
            p.on_frame(t + k * P, true);
        }
        p
    }

    #[test]
    fn engages_after_regular_intervals_only() {
        let p = engaged_at(1_000_000_000);
        assert!(p.engaged());
        let last = 1_000_000_000 + u64::from(ENGAGE_AFTER) * P;
        assert_eq!(p.plan(), Plan::SleepUntil(last + P - C / 2));
        // Back to back (a fast run): never.
        let mut q = Pacer::new(P, C);
        for k in 0..100 {
            q.on_frame(1_000_000 + k * 57_000, true);
        }
        assert!(!q.engaged());
        assert_eq!(q.plan(), Plan::Wait);
        // Half the period: never.
        let mut q = Pacer::new(P, C);
        for k in 0..100 {
            q.on_frame(1_000_000 + k * P / 2, true);
        }
        assert!(!q.engaged());
    }

    #[test]
    fn a_late_wake_grows_the_lead_and_it_shrinks_back_slowly() {
        let mut p = engaged_at(0);
        let base = p.lead_ns();
        assert_eq!(base, C / 2);
        let Plan::SleepUntil(w) = p.plan() else { panic!() };
        // The frame was complete at the wake: an upper bound.
        p.on_frame(w + 1000, false);
        p.after_timer_wake(true);
        assert_eq!(p.lead_ns(), 2 * base);
        assert_eq!(p.wakes(), (1, 1));
        // In time: back by a sixteenth of the excess, not at once.
        let Plan::SleepUntil(w) = p.plan() else { panic!() };
        p.after_timer_wake(false);
        assert_eq!(p.plan(), Plan::Wait);
        assert_eq!(p.lead_ns(), 2 * base - base / 16);
        p.on_frame(w + p.lead_ns(), true);
        for _ in 0..200 {
            p.after_timer_wake(false);
        }
        assert!(p.lead_ns() < base + 16, "{}", p.lead_ns());
        assert!(p.lead_ns() >= base);
        // Never past its bound.
        for _ in 0..100 {
            p.on_frame(p.predicted().unwrap(), false);
            p.on_frame(p.predicted().unwrap(), true);
        }
        assert_eq!(p.lead_ns(), p.lead_max());
        assert_eq!(p.lead_max(), 8 * C);
        // Three late wakes in a row: the prediction is wrong, measure again.
        for _ in 0..LATE_WAKES_TO_DISENGAGE {
            assert!(p.engaged());
            p.on_frame(p.predicted().unwrap(), false);
        }
        assert!(!p.engaged());
        assert_eq!(p.plan(), Plan::Wait);
    }

    #[test]
    fn the_boards_own_period_is_learned() {
        // A board whose clock runs 1 % slow: 20.2 ms a frame.
        let mut p = Pacer::new(P, C);
        let b = P + P / 100;
        for k in 0..400 {
            p.on_frame(k * b, true);
        }
        assert!(p.board_period_ns().abs_diff(b) < 100, "{}", p.board_period_ns());
        // And the prediction is the board's next frame.
        assert!(p.predicted().unwrap().abs_diff(400 * b) < 1000, "{:?}", p.predicted());
    }

    #[test]
    fn the_prediction_follows_the_earliest_stamps() {
        let mut p = engaged_at(0);
        let pred = p.predicted().unwrap();
        // 400 µs earlier than predicted: taken at once.
        p.on_frame(pred - 400_000, true);
        // (The interval also tells the board's period, by a 32nd.)
        assert_eq!(p.board_period_ns(), P - 400_000 / 32);
        assert_eq!(p.predicted(), Some(pred - 400_000 + p.board_period_ns()));
        // 800 µs late (a late wake-up): an eighth of it.
        let pred = p.predicted().unwrap();
        p.on_frame(pred + 800_000, true);
        assert_eq!(p.predicted(), Some(pred + p.board_period_ns() + 100_000));
        // Frames faster than the period: off, and measuring again.
        let t = pred + 800_000;
        p.on_frame(t + 1_000_000, true);
        assert!(!p.engaged());
        assert_eq!(p.plan(), Plan::Wait);
        p.disengage();
        assert!(!p.engaged());
    }
}
