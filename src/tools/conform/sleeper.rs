//! What the box itself sustains, measured beside the controller under test: a thread of
//! `msr-hil conform` that does nothing but sleep to the absolute deadlines of the control
//! period (the client library's period timer), with the controller's scheduling (its
//! SCHED_FIFO priority on its CPU, from the scenario), for as long as the realtime run
//! lasts. A wake past the next deadline is an overrun of a cycle that did no work: the
//! box's, not a controller's. `keeps its period` counts the controller's overruns beyond
//! these, over the same span of time ([`super::rules::keeps_period`]).

use msr_client::helpers::PeriodTimer;
use msr_shared::clock::monotonic_ns;
use msr_shared::config::RtConfig;
use std::sync::Arc;
use std::sync::atomic::{AtomicBool, Ordering};
use std::thread::JoinHandle;

/// Periods the sleeper keeps room for before it starts (it allocates nothing while it
/// runs): 60 s at 2 kHz.
const CAPACITY: usize = 120_000;

/// One period of the sleeper: its deadline, when it woke, whether it woke past the next
/// deadline.
#[derive(Debug, Clone, Copy)]
struct Wake {
    deadline_ns: u64,
    wake_ns: u64,
    overran: bool,
}

/// The running sleeper; [`Sleeper::finish`] stops it.
pub struct Sleeper {
    stop: Arc<AtomicBool>,
    handle: JoinHandle<(Vec<Wake>, String)>,
    period_ns: u64,
}

/// What the sleeper found over a span of time.
#[derive(Debug, Clone, PartialEq)]
pub struct BoxPeriods {
    /// The period, ns.
    pub period_ns: u64,
    /// Periods whose deadline fell in the span.
    pub periods: u64,
    /// Of those, the ones it woke past the next deadline.
    pub overruns: u64,
    /// The 99th percentile of its wake lateness, ns.
    pub p99_lateness_ns: u64,
    /// Its largest wake lateness, ns.
    pub max_lateness_ns: u64,
    /// The scheduling it got (the RT report's line).
    pub scheduling: String,
}

impl Sleeper {
    /// Starts sleeping to deadlines `period_ns` apart with the scheduling of `rt`
    /// (priority and CPU; `apply` false: none, as a `--no-rt` controller).
    pub fn start(period_ns: u64, rt: &RtConfig, apply: bool) -> Self {
        let stop = Arc::new(AtomicBool::new(false));
        let flag = stop.clone();
        // Its priority and CPU only: memory locking and cpu_dma_latency are the process's.
        let cfg = RtConfig {
            lock_memory: false,
            dma_latency: false,
            ..rt.clone()
        };
        let handle = std::thread::spawn(move || {
            let (report, _guard) = if apply {
                msr_shared::rt::apply(&cfg, true)
            } else {
                msr_shared::rt::skip(true)
            };
            let mut wakes = Vec::with_capacity(CAPACITY);
            let mut timer = PeriodTimer::start(period_ns);
            while !flag.load(Ordering::Relaxed) && wakes.len() < CAPACITY {
                let tick = timer.wait();
                let overran = timer.end_cycle(monotonic_ns());
                wakes.push(Wake {
                    deadline_ns: tick.deadline_ns,
                    wake_ns: tick.wake_ns,
                    overran,
                });
            }
            (wakes, report.line())
        });
        Self {
            stop,
            handle,
            period_ns,
        }
    }

    /// Stops the sleeper; what it found between `from_ns` and `to_ns` (CLOCK_MONOTONIC).
    pub fn finish(self, from_ns: u64, to_ns: u64) -> BoxPeriods {
        self.stop.store(true, Ordering::Relaxed);
        let (wakes, scheduling) = self
            .handle
            .join()
            .unwrap_or_else(|_| (Vec::new(), "the sleeper thread panicked".into()));
        periods_within(&wakes, self.period_ns, from_ns, to_ns, scheduling)
    }
}

fn periods_within(
    wakes: &[Wake],
    period_ns: u64,
    from_ns: u64,
    to_ns: u64,
    scheduling: String,
) -> BoxPeriods {
    let span: Vec<&Wake> = wakes
        .iter()
        .filter(|w| (from_ns..=to_ns).contains(&w.deadline_ns))
        .collect();
    let mut late: Vec<u64> = span
        .iter()
        .map(|w| w.wake_ns.saturating_sub(w.deadline_ns))
        .collect();
    late.sort_unstable();
    let p99 = late
        .get((late.len() * 99 / 100).min(late.len().saturating_sub(1)))
        .copied()
        .unwrap_or(0);
    BoxPeriods {
        period_ns,
        periods: span.len() as u64,
        overruns: span.iter().filter(|w| w.overran).count() as u64,
        p99_lateness_ns: p99,
        max_lateness_ns: late.last().copied().unwrap_or(0),
        scheduling,
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn only_the_span_counts() {
        let w = |d: u64, late: u64| Wake {
            deadline_ns: d,
            wake_ns: d + late,
            overran: late > 500,
        };
        let wakes = [w(0, 900), w(500, 10), w(1000, 20), w(1500, 700), w(2000, 5)];
        let b = periods_within(&wakes, 500, 400, 1600, "x".into());
        assert_eq!((b.periods, b.overruns, b.max_lateness_ns), (3, 1, 700));
        assert_eq!(b.p99_lateness_ns, 700);
    }

    /// A real sleeper on this box: it counts the periods of its span and says how it was
    /// scheduled.
    #[test]
    fn a_sleeper_counts_its_periods() {
        let s = Sleeper::start(1_000_000, &RtConfig::default(), false);
        let from = monotonic_ns();
        std::thread::sleep(std::time::Duration::from_millis(50));
        let b = s.finish(from, monotonic_ns());
        assert!(b.periods >= 1, "{b:?}");
        assert!(b.overruns <= b.periods, "{b:?}");
        assert!(b.scheduling.contains("--no-rt"), "{b:?}");
    }
}
