//! The realtime loop: plant time follows CLOCK_MONOTONIC.
//!
//! Plant time 0 is the loop's start instant `t0`; substep `i` covers
//! `[t0 + i h, t0 + (i+1) h)`. The loop sleeps to absolute deadlines every
//! `timing.plant_period_s`
//! (`min(timing.plant_period_s, timing.control_period_s)`: at least once per control
//! period) and at each wake:
//!
//! 1. drains the command queue in arrival order. Each command takes effect at the first
//!    substep that starts at or after its send stamp (`header.stamp_ns`), as on the real
//!    board where the amplifier sees a command as soon as it is written: the substeps
//!    before it are integrated with the torque in force so far. A command stamped before
//!    the substeps already integrated takes effect at the next one; a command whose
//!    substep is not yet due (sent during the last, unfinished substep) is held, with the
//!    queue behind it, until the next wake. So a command never acts before it was sent.
//!    `command_applied_ns` is that substep's start instant on the plant's clock,
//!    `command_received_ns` the instant this wake took it from the queue;
//! 2. if the watchdog's deadline (last command + timeout) has passed and no command is
//!    held, integrates up to the substep that starts at the deadline and trips it there
//!    (amplifiers latched, event), so the torque stops at the emulated instant of the trip
//!    rather than at the wake;
//! 3. integrates the remaining substeps up to the wall clock (`floor((now − t0)/h)`);
//! 4. latches the registers and publishes the frame and its truth sample; the frame's
//!    `sample_ns` is the instant the latched state belongs to, `t0 + plant time`.
//!
//! Frame 0, the initial state, is published at `t0` itself.
//!
//! After `duration_s` of plant time it publishes the last frame with END_OF_RUN, waits
//! up to [`crate::daemon::FINAL_WAIT_S`] for the controller's FINAL command and returns.

use crate::daemon::Session;
use crate::devices::RegisterHook;
use msr_shared::clock::{monotonic_ns, secs_to_ns, sleep_until_ns};
use msr_shared::wire::board;

/// Maps plant substeps to CLOCK_MONOTONIC.
#[derive(Debug, Clone, Copy)]
struct Grid {
    t0_ns: u64,
    h_ns: f64,
}

impl Grid {
    /// The start instant of substep `i`.
    #[inline]
    fn instant(&self, i: u64) -> u64 {
        self.t0_ns + (i as f64 * self.h_ns).round() as u64
    }
    /// The number of whole substeps that end at or before `t_ns`.
    #[inline]
    fn completed_by(&self, t_ns: u64) -> u64 {
        (t_ns.saturating_sub(self.t0_ns) as f64 / self.h_ns).floor() as u64
    }
    /// The first substep that starts at or after `t_ns`.
    #[inline]
    fn first_after(&self, t_ns: u64) -> u64 {
        (t_ns.saturating_sub(self.t0_ns) as f64 / self.h_ns).ceil() as u64
    }
}

/// Runs the realtime loop to the end of the scenario or a signal.
pub fn run<H: RegisterHook>(s: &mut Session<'_, H>) {
    let sc = &s.opts.scenario;
    // Never wake less often than the controller: a slower plant would hand it the same
    // frame twice (zero backward-difference velocity, then a jump) at high control rates.
    let period_ns = secs_to_ns(sc.timing.plant_period_s.min(sc.timing.control_period_s)).max(1);
    let end = (sc.duration_s / sc.timing.substep_s).round() as u64;
    let grid = Grid {
        t0_ns: monotonic_ns(),
        h_ns: sc.timing.substep_s * 1e9,
    };
    let mut last_command_ns = grid.t0_ns;
    // A command taken from the queue whose substep is not due yet, and when it was taken.
    let mut held: Option<(msr_shared::wire::Command, u64)> = None;
    s.publish_tick(grid.t0_ns, 0);
    let mut deadline = grid.t0_ns + period_ns;

    loop {
        if s.stopping() {
            s.shut_down(0);
            return;
        }
        sleep_until_ns(deadline);
        let now = monotonic_ns();
        let lateness = now.saturating_sub(deadline);
        s.summary.max_lateness_ns = s.summary.max_lateness_ns.max(lateness);
        if lateness > period_ns {
            s.summary.overruns += 1;
        }
        let target = grid.completed_by(now).min(end);

        // 1. Commands, each from the substep after it was sent.
        loop {
            let (c, received_ns) = match held.take() {
                Some(h) => h,
                None => match s.ports.next_command() {
                    // Stamped as it leaves the queue: a command sent during this wake,
                    // after `now`, must not look received before it was sent.
                    Ok(Some(c)) => (c, monotonic_ns()),
                    Ok(None) => break,
                    Err(_) => {
                        s.summary.receive_errors += 1;
                        break;
                    }
                },
            };
            // A stamp from the future (another clock) counts as sent now.
            let sent = c.header.stamp_ns.min(now);
            let at = grid.first_after(sent).max(s.plant.substeps());
            if at > target {
                held = Some((c, received_ns));
                break;
            }
            let n = at - s.plant.substeps();
            s.plant.advance(n, grid.instant(s.plant.substeps()));
            s.take_command(&c, received_ns);
            last_command_ns = received_ns;
        }
        // 2. Watchdog, at the substep where its deadline falls.
        if let Some(trip_ns) = s.plant.watchdog_deadline_ns()
            && now > trip_ns
            && held.is_none()
        {
            let at = grid.first_after(trip_ns).clamp(s.plant.substeps(), target);
            let n = at - s.plant.substeps();
            s.plant.advance(n, grid.instant(s.plant.substeps()));
            if s.plant.poll_watchdog(now) {
                s.watchdog_event(now.saturating_sub(last_command_ns) as f64 * 1e-9);
            }
        }
        // 3. Up to the wall clock.
        let n = target - s.plant.substeps();
        s.plant.advance(n, grid.instant(s.plant.substeps()));
        // 4. Latch and publish.
        let done = s.plant.substeps() >= end;
        let flags = if done { board::END_OF_RUN } else { 0 };
        let sample_ns = grid.instant(s.plant.substeps());
        s.publish_tick(sample_ns, flags);
        if done {
            break;
        }

        deadline += period_ns;
        let now = monotonic_ns();
        if deadline <= now {
            // Missed wakes are skipped, not replayed: the next wake integrates them anyway.
            deadline += (now - deadline) / period_ns * period_ns + period_ns;
        }
    }
    if let Some((c, received_ns)) = held {
        // Too late to act on the plant, but it may be the controller's FINAL.
        s.take_command(&c, received_ns);
    }
    s.wait_final();
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn grid_maps_substeps_to_the_clock() {
        let g = Grid {
            t0_ns: 1_000_000,
            h_ns: 50_000.0,
        };
        assert_eq!(g.instant(0), 1_000_000);
        assert_eq!(g.instant(3), 1_150_000);
        assert_eq!(g.completed_by(1_149_999), 2);
        assert_eq!(g.completed_by(1_150_000), 3);
        assert_eq!(g.completed_by(0), 0);
        assert_eq!(g.first_after(1_100_001), 3);
        assert_eq!(g.first_after(1_100_000), 2);
        assert_eq!(g.first_after(5), 0);
    }
}
