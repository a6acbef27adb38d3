//! Where the wall-clock time of a run went: named phases, measured with `Instant`,
//! written to `timings.json` in the run folder and summed up in one line.
//!
//! Wall-clock figures are kept out of `summary.json` on purpose: the summary is computed
//! from `run.mcap` alone and `msr-hil report` reproduces it exactly; these do not repeat.

use serde::Serialize;
use std::time::{Duration, Instant};

/// The phase that holds the loop (start-up, the loop, exit of both processes).
pub const LOOP_PHASE: &str = "processes run";

/// One measured phase.
#[derive(Debug, Clone, Serialize, PartialEq)]
pub struct Phase {
    /// What the bench was doing.
    pub name: &'static str,
    /// How long it took, s.
    pub seconds: f64,
}

/// A stopwatch that splits a run into consecutive phases.
#[derive(Debug, Clone)]
pub struct Phases {
    start: Instant,
    last: Instant,
    phases: Vec<Phase>,
}

/// The phases of a run as written to `timings.json`.
#[derive(Debug, Clone, Serialize, PartialEq)]
pub struct Timings {
    /// Plant time simulated, s.
    pub plant_time_s: f64,
    /// Wall-clock time of the whole run, s.
    pub wall_s: f64,
    /// Plant time over wall time (the "× real time" figure).
    pub speed_vs_real_time: f64,
    /// The phases, in order; they add up to `wall_s`.
    pub phases: Vec<Phase>,
    /// Wall time of the loop alone, s: from the first sensor frame sent to the last (see
    /// `Analysis::loop_wall_s`; part of the phase "processes run"), 0 if unknown.
    pub loop_s: f64,
    /// Plant time over the loop's wall time (0 if unknown).
    pub loop_speed_vs_real_time: f64,
    /// CPU time of the recorder's receiving thread, s (0 if unknown).
    pub recorder_cpu_s: f64,
    /// CPU time of the recorder's writer thread, s (0 if unknown).
    pub writer_cpu_s: f64,
    /// CPU time of the recorder's analysis thread, s (0 if unknown).
    pub analysis_cpu_s: f64,
    /// Peak resident memory of the bench process (`msr-hil`, not its children) so far,
    /// MB (getrusage `ru_maxrss`, the kernel's VmHWM; 0 if unknown).
    pub peak_rss_mb: f64,
}

impl Default for Phases {
    fn default() -> Self {
        Self::new()
    }
}

impl Phases {
    /// Starts the stopwatch now.
    pub fn new() -> Self {
        let now = Instant::now();
        Self {
            start: now,
            last: now,
            phases: Vec::new(),
        }
    }

    /// Ends the current phase, naming it (a point of the test-only pause hook, see
    /// [`crate::machine::pause_hook`]).
    pub fn mark(&mut self, name: &'static str) {
        let now = Instant::now();
        self.phases.push(Phase {
            name,
            seconds: (now - self.last).as_secs_f64(),
        });
        self.last = now;
        crate::machine::pause_hook::reached(name);
    }

    /// Time since the start.
    pub fn elapsed(&self) -> Duration {
        self.start.elapsed()
    }

    /// The phases so far, for `plant_time_s` of simulated time, with the CPU time of the
    /// recorder's receiving, writer and analysis threads (s) and the peak RSS now.
    pub fn timings(&self, plant_time_s: f64, recorder_cpu_s: [f64; 3]) -> Timings {
        let wall_s = (self.last - self.start).as_secs_f64();
        Timings {
            plant_time_s,
            wall_s,
            speed_vs_real_time: if wall_s > 0.0 {
                plant_time_s / wall_s
            } else {
                0.0
            },
            phases: self.phases.clone(),
            loop_s: 0.0,
            loop_speed_vs_real_time: 0.0,
            recorder_cpu_s: recorder_cpu_s[0],
            writer_cpu_s: recorder_cpu_s[1],
            analysis_cpu_s: recorder_cpu_s[2],
            peak_rss_mb: peak_rss_kb() as f64 / 1024.0,
        }
    }
}

/// Peak resident set size of this process so far, kB (0 if unknown).
pub fn peak_rss_kb() -> u64 {
    // SAFETY: libc::rusage is plain old data; all zeroes is a valid value.
    let mut u: libc::rusage = unsafe { std::mem::zeroed() };
    // SAFETY: getrusage fills the struct it is given.
    if unsafe { libc::getrusage(libc::RUSAGE_SELF, &mut u) } != 0 {
        return 0;
    }
    u64::try_from(u.ru_maxrss).unwrap_or(0)
}

impl Timings {
    /// Sets the loop's wall time, s (see [`Timings::loop_s`]).
    pub fn with_loop(mut self, loop_s: Option<f64>) -> Self {
        if let Some(l) = loop_s.filter(|l| *l > 0.0) {
            self.loop_s = l;
            self.loop_speed_vs_real_time = self.plant_time_s / l;
        }
        self
    }

    /// One line for a person: total, speed, the phases in milliseconds and the loop.
    pub fn line(&self) -> String {
        let parts: Vec<String> = self
            .phases
            .iter()
            .map(|p| {
                let mut part = format!("{} {:.0} ms", p.name, p.seconds * 1e3);
                if p.name == LOOP_PHASE && self.loop_s > 0.0 {
                    part += &format!(
                        " (the loop {:.0} ms of it, {:.1}x real time)",
                        self.loop_s * 1e3,
                        self.loop_speed_vs_real_time
                    );
                }
                part
            })
            .collect();
        format!(
            "wall time {:.3} s for {:.1} s of plant time ({:.1}x real time): {}; recorder CPU {:.0} ms receiving, {:.0} ms writing, {:.0} ms analysing; peak RSS {:.0} MB",
            self.wall_s,
            self.plant_time_s,
            self.speed_vs_real_time,
            parts.join(", "),
            self.recorder_cpu_s * 1e3,
            self.writer_cpu_s * 1e3,
            self.analysis_cpu_s * 1e3,
            self.peak_rss_mb
        )
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn phases_add_up_to_the_wall_time() {
        let mut p = Phases::new();
        std::thread::sleep(Duration::from_millis(2));
        p.mark("a");
        p.mark("b");
        let t = p.timings(10.0, [0.5, 0.25, 0.125]);
        assert_eq!(t.phases.len(), 2);
        assert_eq!(t.phases[0].name, "a");
        assert!(t.phases[0].seconds >= 0.002);
        let sum: f64 = t.phases.iter().map(|p| p.seconds).sum();
        assert!((sum - t.wall_s).abs() < 1e-9, "{sum} vs {}", t.wall_s);
        assert!(t.speed_vs_real_time > 0.0);
        assert!(t.line().contains("a "), "{}", t.line());
        assert!(t.peak_rss_mb > 0.0, "{t:?}");
        assert_eq!(t.loop_s, 0.0);
        assert!(!t.line().contains("the loop"), "{}", t.line());
        let t = t.with_loop(Some(0.125));
        assert_eq!(t.loop_s, 0.125);
        assert_eq!(t.loop_speed_vs_real_time, 80.0);
        // Not in the line without its phase; beside it when there.
        assert!(!t.line().contains("the loop"), "{}", t.line());
        let mut p = Phases::new();
        p.mark("a");
        p.mark(LOOP_PHASE);
        p.mark("b");
        let t = p.timings(10.0, [0.0; 3]).with_loop(Some(0.125));
        assert!(
            t.line()
                .contains("processes run 0 ms (the loop 125 ms of it, 80.0x real time), b "),
            "{}",
            t.line()
        );
    }
}
