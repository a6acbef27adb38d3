//! Whether a realtime run's timing was degraded: cycles that did not run, deadlines
//! missed, reads that gave no new sample, commands that could not act at their instant, a
//! stall. Such a run still records honestly, but its errors and figures carry the box's
//! timing as well as the controller's: gains are compared in lockstep, which is
//! deterministic.

use super::summary::Summary;

/// Cycles a healthy realtime run may lack against its plan (duration × rate): the first
/// and the last period.
pub const MISSING_CYCLES_OK: u64 = 2;

/// What to do instead, said with every degraded verdict.
pub const LOCKSTEP_HINT: &str = "to compare gains, run them in lockstep (`msr-hil run --mode \
     lockstep ...`, deterministic and the same on any box); `msr-hil doctor` says what this \
     box lacks for real time";

/// `1 deadline missed`, `3 deadlines missed`.
fn plural(n: u64, one: &str, many: &str) -> String {
    format!("{n} {}", if n == 1 { one } else { many })
}

/// A degraded realtime run: what went wrong with its timing.
#[derive(Debug, Clone, PartialEq, Eq)]
pub struct Degraded {
    /// Each thing that went wrong, with its count.
    pub reasons: Vec<String>,
}

impl Degraded {
    /// The verdict of `s`: `None` for a lockstep run or a realtime run whose timing held.
    pub fn of(s: &Summary) -> Option<Degraded> {
        if s.mode != "realtime" {
            return None;
        }
        let mut reasons = Vec::new();
        let planned = (s.planned_duration_s * s.control_rate_hz).round() as u64;
        // A run that stopped early lacks its cycles for that reason (said on its own).
        let ran_to_end = s.safe_stop.is_none() && s.final_status == "finished";
        if ran_to_end && s.cycles + MISSING_CYCLES_OK < planned {
            reasons.push(format!(
                "{} of {planned} planned cycles did not run",
                planned - s.cycles
            ));
        }
        if s.deadline_misses > 0 {
            reasons.push(plural(
                s.deadline_misses,
                "deadline missed",
                "deadlines missed",
            ));
        }
        let t = &s.timing;
        let held = t.late_reads + t.old_window_reads;
        if held > 0 {
            reasons.push(format!(
                "{} no new sample ({} late, {} old-window: the cycle held its last command)",
                plural(held, "read gave", "reads gave"),
                t.late_reads,
                t.old_window_reads
            ));
        }
        if let Some(n) = t.late_commands.filter(|&n| n > 0) {
            reasons.push(format!(
                "{} late (at the plant's present, not at the send instant)",
                plural(n, "command acted", "commands acted")
            ));
        }
        if let Some(n) = t.commands_lost.filter(|&n| n > 0) {
            reasons.push(plural(
                n,
                "command never reached the plant",
                "commands never reached the plant",
            ));
        }
        let period_ns = if s.control_rate_hz > 0.0 {
            1e9 / s.control_rate_hz
        } else {
            f64::INFINITY
        };
        // A stall: a wake later than a whole period, or a read that far off its period.
        let l = &s.latency_ns;
        let stall = l.wake_lateness.max.max(l.period_jitter.max);
        if stall as f64 > period_ns {
            reasons.push(format!(
                "the loop stalled for up to {:.1} ms ({:.0} periods; wake lateness max {:.1} ms, period jitter max {:.1} ms)",
                stall as f64 / 1e6,
                stall as f64 / period_ns,
                l.wake_lateness.max as f64 / 1e6,
                l.period_jitter.max as f64 / 1e6
            ));
        }
        (!reasons.is_empty()).then_some(Degraded { reasons })
    }

    /// One paragraph: what went wrong, what it means, what to do.
    pub fn text(&self) -> String {
        format!(
            "this realtime run's timing was DEGRADED: {}. Its errors and figures carry the \
             box's timing as well as the controller's; {LOCKSTEP_HINT}",
            self.reasons.join("; ")
        )
    }
}
