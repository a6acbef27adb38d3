//! The injected compute overrun (fault `compute-overrun`): a non-real-time thread reads
//! fault requests from the instance's fault service into two atomics, and the loop's
//! [`inject`] busy-waits that long at the start of each cycle while the fault is active.
//! The loop side is two relaxed atomic loads when idle: no allocation, lock or syscall
//! beyond the clock.

use msr_shared::clock::{monotonic_ns, secs_to_ns};
use msr_shared::faults::{FaultKind, FaultRequest};
use msr_shared::services::{create_node, open_fault_service};
use std::sync::atomic::{AtomicU64, Ordering};
use std::time::Duration;

/// Busy time per cycle while active, ns.
static OVERRUN_NS: AtomicU64 = AtomicU64::new(0);
/// CLOCK_MONOTONIC end of the fault, ns (0: inactive).
static UNTIL_NS: AtomicU64 = AtomicU64::new(0);

/// Called by the loop once per cycle: busy-waits the injected overrun, if one is active.
#[inline]
pub fn inject() {
    let until = UNTIL_NS.load(Ordering::Relaxed);
    if until == 0 {
        return;
    }
    let now = monotonic_ns();
    if now >= until {
        return;
    }
    let end = now + OVERRUN_NS.load(Ordering::Relaxed);
    while monotonic_ns() < end {
        core::hint::spin_loop();
    }
}

/// Activates an overrun of `us` µs per cycle for `duration_s` (≤ 0: until cleared).
pub fn set(us: f64, duration_s: f64) {
    OVERRUN_NS.store((us.max(0.0) * 1e3) as u64, Ordering::Relaxed);
    let until = if duration_s > 0.0 {
        monotonic_ns() + secs_to_ns(duration_s)
    } else {
        u64::MAX
    };
    UNTIL_NS.store(until, Ordering::Relaxed);
}

/// Clears the overrun.
pub fn clear() {
    UNTIL_NS.store(0, Ordering::Relaxed);
}

/// True while an overrun is active.
pub fn active() -> bool {
    let u = UNTIL_NS.load(Ordering::Relaxed);
    u != 0 && monotonic_ns() < u
}

/// Applies one request (other kinds are ignored).
pub fn apply(r: &FaultRequest) {
    if FaultKind::from_code(r.kind) != Some(FaultKind::ComputeOverrun) {
        return;
    }
    if r.activate != 0 {
        set(
            msr_shared::faults::FaultParams::from_array(&r.params).us,
            r.duration_s,
        );
    } else {
        clear();
    }
}

/// Starts the listener thread on `instance`'s fault service. Start it before the RT
/// settings, so it keeps SCHED_OTHER. Returns false (with a warning) if it cannot start;
/// the controller runs without the hook then.
pub fn listen(instance: &str) -> bool {
    let instance = instance.to_string();
    let spawned = std::thread::Builder::new()
        .name("fault-listener".into())
        .spawn(move || {
            let node = match create_node(&format!("controller-faults-{instance}")) {
                Ok(n) => n,
                Err(e) => {
                    eprintln!("controller: fault injection unavailable: {e}");
                    return;
                }
            };
            let sub = match open_fault_service(&node, &instance)
                .ok()
                .and_then(|s| s.subscriber_builder().buffer_size(16).create().ok())
            {
                Some(s) => s,
                None => {
                    eprintln!("controller: fault injection unavailable: no fault service");
                    return;
                }
            };
            loop {
                while let Ok(Some(s)) = sub.receive() {
                    apply(s.payload());
                }
                std::thread::sleep(Duration::from_millis(2));
            }
        });
    spawned.is_ok()
}

#[cfg(test)]
mod tests {
    use super::*;
    use msr_shared::faults::{FaultSpec, FaultStart};

    #[test]
    fn a_request_sets_and_clears_the_overrun() {
        let mut s = FaultSpec::new(FaultKind::ComputeOverrun, FaultStart::At(0.0), Some(5.0));
        s.params.us = 300.0;
        let mut r = FaultRequest::activate(&s);
        apply(&r);
        assert!(active());
        let t0 = monotonic_ns();
        inject();
        assert!(monotonic_ns() - t0 >= 300_000);
        r.activate = 0;
        apply(&r);
        assert!(!active());
        let t0 = monotonic_ns();
        inject();
        assert!(monotonic_ns() - t0 < 300_000);
    }
}
