//! What every controller needs besides the I/O: decoding the registers to radians and
//! metres, the backward difference over n·T, and the absolute-deadline period timer. Our
//! controller's measurement path and loop use these same functions.

use msr_shared::clock::{monotonic_ns, sleep_until_ns};
use msr_shared::encoding::{counts_to_angle, lvdt_to_position, unwrap_near};
use msr_shared::wire::SensorFrame;

/// The registers of `frame` decoded: joint angles (rad, in (−π, π], not unwrapped) and
/// the mass position (m).
#[inline]
pub fn decode(frame: &SensorFrame) -> ([f64; 2], f64) {
    (
        frame.resolver_counts.map(counts_to_angle),
        lvdt_to_position(frame.lvdt_code),
    )
}

/// Joint angles `raw` (as decoded) unwrapped to within ±π of the previous sample `prev`.
#[inline]
pub fn unwrap(raw: [f64; 2], prev: [f64; 2]) -> [f64; 2] {
    [unwrap_near(raw[0], prev[0]), unwrap_near(raw[1], prev[1])]
}

/// The reciprocal of the backward difference's interval `n·T`: `ticks` control periods
/// (at least 1) of `period_s`. One period is `T` itself (no multiplication), so the
/// result is bit for bit `1/T` on every cycle that follows the one before.
#[inline]
pub fn inverse_interval(ticks: u64, period_s: f64) -> f64 {
    let n = ticks.max(1);
    let dt = if n == 1 {
        period_s
    } else {
        n as f64 * period_s
    };
    1.0 / dt
}

/// The backward difference `(x − prev) · (1 / (n·T))` over `ticks` periods of `period_s`
/// (see [`inverse_interval`]): the arithmetic our measurement path does, in this order.
#[inline]
pub fn backward_difference(x: f64, prev: f64, ticks: u64, period_s: f64) -> f64 {
    (x - prev) * inverse_interval(ticks, period_s)
}

/// One wake of a [`PeriodTimer`].
#[repr(C)]
#[derive(Debug, Clone, Copy, PartialEq, Eq, Default)]
pub struct Tick {
    /// Control periods since the timer's first deadline (the backward differences' clock).
    pub index: u64,
    /// This cycle's deadline, CLOCK_MONOTONIC ns.
    pub deadline_ns: u64,
    /// When the sleep returned, CLOCK_MONOTONIC ns.
    pub wake_ns: u64,
}

impl Tick {
    /// Wake time minus deadline, ns.
    pub fn lateness_ns(&self) -> i64 {
        self.wake_ns as i64 - self.deadline_ns as i64
    }
}

/// The absolute-deadline period timer: deadlines `first + k·T` on CLOCK_MONOTONIC
/// (clock_nanosleep, TIMER_ABSTIME), never drifting; a cycle that ends past the next
/// deadline is an overrun and the deadlines already missed are skipped. Plain data (C
/// may hold one by value).
#[repr(C)]
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub struct PeriodTimer {
    period_ns: u64,
    first_ns: u64,
    next_ns: u64,
    overruns: u64,
}

impl PeriodTimer {
    /// A timer of period `period_ns` whose first deadline is one period from now.
    pub fn start(period_ns: u64) -> Self {
        let first = monotonic_ns() + period_ns;
        Self {
            period_ns: period_ns.max(1),
            first_ns: first,
            next_ns: first,
            overruns: 0,
        }
    }

    /// Sleeps until the next deadline and says which it was.
    #[inline]
    pub fn wait(&mut self) -> Tick {
        sleep_until_ns(self.next_ns);
        Tick {
            index: (self.next_ns - self.first_ns) / self.period_ns,
            deadline_ns: self.next_ns,
            wake_ns: monotonic_ns(),
        }
    }

    /// Ends the cycle of the last [`Self::wait`] at `end_ns`: the next deadline is one
    /// period on; if `end_ns` is already past it, the cycle overran: it is counted, the
    /// deadlines already missed are skipped, and the result is true.
    #[inline]
    pub fn end_cycle(&mut self, end_ns: u64) -> bool {
        self.next_ns += self.period_ns;
        if end_ns <= self.next_ns {
            return false;
        }
        while self.next_ns <= end_ns {
            self.next_ns += self.period_ns;
        }
        self.overruns += 1;
        true
    }

    /// Overruns counted so far.
    pub fn overruns(&self) -> u64 {
        self.overruns
    }

    /// The period, ns.
    pub fn period_ns(&self) -> u64 {
        self.period_ns
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn one_period_divides_by_t_itself_and_more_by_n_t() {
        let t = 0.5e-3;
        assert_eq!(inverse_interval(1, t), 1.0 / t);
        assert_eq!(inverse_interval(0, t), 1.0 / t);
        assert_eq!(inverse_interval(3, t), 1.0 / (3.0 * t));
        assert_eq!(backward_difference(2.0, 1.5, 1, t), (2.0 - 1.5) * (1.0 / t));
    }

    #[test]
    fn a_late_cycle_skips_the_missed_deadlines() {
        let mut timer = PeriodTimer::start(1_000_000);
        let a = timer.wait();
        assert_eq!(a.index, 0);
        assert!(!timer.end_cycle(a.deadline_ns + 10));
        let b = timer.wait();
        assert_eq!(b.index, 1);
        // Ends 2.5 periods after its deadline: deadlines 2 and 3 are gone.
        assert!(timer.end_cycle(b.deadline_ns + 2_500_000));
        assert_eq!(timer.overruns(), 1);
        let c = timer.wait();
        assert_eq!(c.index, 4);
    }
}
