//! CLOCK_MONOTONIC stamps and absolute-deadline sleeps. CLOCK_MONOTONIC is system-wide,
//! so stamps taken in different processes compare directly.

/// CLOCK_MONOTONIC now, in ns.
#[inline]
pub fn monotonic_ns() -> u64 {
    clock_ns(libc::CLOCK_MONOTONIC)
}

/// A duration in seconds for a message, as precise as it was given, to the microsecond:
/// `0.25` → "0.25", `2.0` → "2", `0.1 + 0.2` → "0.3" (never "0" for a sub-second timeout).
pub fn secs_text(s: f64) -> String {
    let us = (s * 1e6).round() / 1e6;
    if us == 0.0 && s != 0.0 {
        // Below a microsecond: say so rather than "0".
        return format!("{s:e}");
    }
    format!("{us}")
}

/// CPU time the calling thread has used, ns (CLOCK_THREAD_CPUTIME_ID).
pub fn thread_cpu_ns() -> u64 {
    clock_ns(libc::CLOCK_THREAD_CPUTIME_ID)
}

fn clock_ns(clock: libc::clockid_t) -> u64 {
    let mut ts = libc::timespec {
        tv_sec: 0,
        tv_nsec: 0,
    };
    // SAFETY: `ts` is a valid, writable timespec; both clocks always exist on Linux.
    unsafe { libc::clock_gettime(clock, &mut ts) };
    ts.tv_sec as u64 * 1_000_000_000 + ts.tv_nsec as u64
}

/// Sleeps until CLOCK_MONOTONIC reaches `deadline_ns` (clock_nanosleep with
/// TIMER_ABSTIME), resuming after signals. Returns at once if the deadline has passed.
#[inline]
pub fn sleep_until_ns(deadline_ns: u64) {
    let ts = libc::timespec {
        tv_sec: (deadline_ns / 1_000_000_000) as libc::time_t,
        tv_nsec: (deadline_ns % 1_000_000_000) as libc::c_long,
    };
    loop {
        // SAFETY: `ts` is a valid timespec; the remaining-time pointer may be null with
        // TIMER_ABSTIME.
        let r = unsafe {
            libc::clock_nanosleep(
                libc::CLOCK_MONOTONIC,
                libc::TIMER_ABSTIME,
                &ts,
                core::ptr::null_mut(),
            )
        };
        if r != libc::EINTR {
            break;
        }
    }
}

/// Seconds to whole nanoseconds (rounded).
#[inline]
pub fn secs_to_ns(s: f64) -> u64 {
    (s * 1e9).round().max(0.0) as u64
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn seconds_keep_their_precision() {
        assert_eq!(secs_text(0.25), "0.25");
        assert_eq!(secs_text(2.0), "2");
        assert_eq!(secs_text(30.0), "30");
        assert_eq!(secs_text(0.1 + 0.2), "0.3");
        assert_eq!(secs_text(0.0005), "0.0005");
        assert_eq!(secs_text(1e-9), "1e-9");
    }

    #[test]
    fn monotonic_and_sleep_reaches_deadline() {
        let a = monotonic_ns();
        let d = a + 2_000_000;
        sleep_until_ns(d);
        let b = monotonic_ns();
        assert!(b >= d, "woke before the deadline");
        assert_eq!(secs_to_ns(0.0005), 500_000);
    }
}
