//! The lockstep loop: the plant advances exactly one control period per command, so a
//! run is deterministic and reproduces docs/model.md §3 step for step.
//!
//! It first waits (wall clock, up to `--startup-timeout`) for the command service to have
//! a publisher: the controller creates its sensor subscriber before its command
//! publisher, so frame 0 then reaches it. Then for `k = 0..=cycles`:
//!
//! 1. latch the registers from the state at the read instant `t_k + d_r` and publish
//!    frame `k` (board flag LOCKSTEP; END_OF_RUN when `k == cycles`) and truth sample `k`
//!    of that instant;
//! 2. wait for the command with `sensor_seq == k` (stale ones are ignored): a short spin
//!    while the controller answers within it, then blocked until the controller's wake-up
//!    (`msr_shared::wake`; the frame's publish wakes the controller the same way);
//! 3. the command acts at `t_k + d_r + d_c` (plus `devices.amp_delay_s`): integrate to
//!    `t_{k+1}`, the substep where it acts split at that instant.
//!
//! `d_r = timing.read_delay_s` and `d_c = timing.compute_delay_s` are the timing model:
//! both 0 (the default) is ideal timing, read and act at the tick, exactly docs/model.md
//! §3's substeps; otherwise a campaign runs faster than real time with the read delay
//! and compute time of a real box.
//!
//! If the command does not come within `devices.watchdog_timeout_s` of wall time, the
//! watchdog trips (amplifiers latched, event published, dead nodes cleaned up so a dead
//! controller's subscriber cannot stall the publishers) and the plant runs on with zero
//! torque without waiting, still taking any command that arrives (a latched amplifier
//! ignores it, a CLEAR_FAULT clears it), so the run and its recording complete. The same
//! free run follows the controller's FINAL command. After END_OF_RUN the loop waits
//! briefly for FINAL. In lockstep the wait itself is the watchdog: it is on from frame 0,
//! whether or not the amplifiers were ever enabled.

use crate::seam::FaultSeam;
use crate::session::Session;
use msr_shared::clock::{monotonic_ns, secs_to_ns};
use msr_shared::wire::{board, cmd};

/// What waiting for the command of frame `k` gave.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
enum Wait {
    /// The command came and was applied.
    Got,
    /// No command within the timeout.
    Timeout,
    /// A signal arrived.
    Stop,
}

/// The timing model's delays, cycle by cycle: the fixed ones, or draws from
/// `timing.delay_model` (seeded), cut so that the command acts within its period.
struct Delays {
    fixed: (u64, u64),
    model: Option<(msr_shared::config::DelayModel, msr_shared::rng::Rng)>,
    period_ns: u64,
}

impl Delays {
    fn new(t: &msr_shared::config::TimingConfig, period_ns: u64) -> Self {
        Self {
            fixed: (secs_to_ns(t.read_delay_s), secs_to_ns(t.compute_delay_s)),
            model: t
                .delay_model
                .clone()
                .map(|m| (m.clone(), msr_shared::rng::Rng::new(m.seed))),
            period_ns,
        }
    }

    /// The read delay and the compute delay of the next cycle, ns.
    fn next(&mut self) -> (u64, u64) {
        let Some((m, rng)) = &mut self.model else {
            return self.fixed;
        };
        use msr_shared::config::DelayModel;
        let read = secs_to_ns(DelayModel::at(&m.read_delay_s, rng.uniform()));
        let compute = secs_to_ns(DelayModel::at(&m.compute_delay_s, rng.uniform()));
        let read = read.min(self.period_ns.saturating_sub(2));
        let compute = compute.min(self.period_ns - read - 1);
        (read, compute)
    }
}

/// Waits for the command computed from frame `k` and applies it.
fn wait_command<F: FaultSeam>(
    s: &mut Session<'_, F>,
    k: u64,
    timeout_ns: u64,
    act_ns: u64,
) -> Wait {
    let t0 = monotonic_ns();
    loop {
        loop {
            match s.ports.next_command() {
                Ok(Some(c)) if c.sensor_seq == k || c.flags & cmd::FINAL != 0 => {
                    let now = monotonic_ns();
                    s.ports.command_answered();
                    // The applied stamp is on the wall clock: plant time 0 maps to now.
                    let origin = now.saturating_sub(s.plant.time_ns());
                    s.plant.set_clock_origin(origin);
                    s.take_command(&c, now, |_| act_ns);
                    return Wait::Got;
                }
                Ok(Some(_)) => s.summary.stale_commands += 1,
                Ok(None) => break,
                Err(_) => {
                    s.summary.receive_errors += 1;
                    break;
                }
            }
        }
        if s.stopping() {
            return Wait::Stop;
        }
        let waited = monotonic_ns().saturating_sub(t0);
        if waited > timeout_ns {
            return Wait::Timeout;
        }
        s.ports.pause_for_command(waited, timeout_ns);
    }
}

/// Runs the lockstep loop: to the end of the scenario or a signal. Fails only when the
/// controller never appears.
pub fn run<F: FaultSeam>(s: &mut Session<'_, F>) -> Result<(), crate::session::NoPeer> {
    if !s.wait_for_controller()? {
        s.shut_down(board::LOCKSTEP);
        return Ok(());
    }
    let sc = &s.scenario;
    let cycles = sc.cycles();
    let period_ns = u64::from(sc.timing.substeps_per_period()) * s.plant.substep_ns();
    let mut delays = Delays::new(&sc.timing, period_ns);
    let timeout_ns = secs_to_ns(sc.devices.watchdog_timeout_s);
    let mut free_run = false;
    s.page_fault_hook = msr_shared::page_faults::PageFaultHook::from_env(cycles / 2);
    s.summary.start_loop();

    for k in 0..=cycles {
        if s.stopping() {
            s.shut_down(board::LOCKSTEP);
            return Ok(());
        }
        s.page_fault_hook.tick(k);
        let tick = k * period_ns;
        let (read_delay_ns, compute_ns) = delays.next();
        s.plant.advance_to(tick + read_delay_ns);
        let flags = board::LOCKSTEP | if k == cycles { board::END_OF_RUN } else { 0 };
        s.publish_tick(monotonic_ns(), flags);
        if k == cycles {
            break;
        }
        if free_run {
            s.drain_commands();
        } else {
            match wait_command(s, k, timeout_ns, tick + read_delay_ns + compute_ns) {
                Wait::Got => free_run = s.summary.final_received,
                Wait::Timeout => {
                    if s.plant.trip_watchdog() {
                        s.watchdog_event(timeout_ns as f64 * 1e-9);
                    }
                    // A dead controller's subscriber must not make every later send wait
                    // for the backpressure give-up.
                    let _ = s.node.try_cleanup_dead_nodes();
                    free_run = true;
                }
                Wait::Stop => {
                    s.shut_down(board::LOCKSTEP);
                    return Ok(());
                }
            }
        }
        s.plant.advance_to(tick + period_ns);
        if s.plant.take_watchdog_trip().is_some() {
            s.watchdog_event(timeout_ns as f64 * 1e-9);
        }
    }
    s.wait_final();
    Ok(())
}
