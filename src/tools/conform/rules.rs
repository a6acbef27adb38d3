//! The rules of `msr-hil conform`, each judged from a recording ([`RunData`]) alone: a
//! verdict and the evidence it rests on.

use super::sleeper::BoxPeriods;
use crate::recording::run_data::RunData;
use msr_shared::wire::{Command, amp, cmd};
use serde::Serialize;

/// One rule's verdict.
#[derive(Debug, Clone, PartialEq, Serialize)]
pub struct Verdict {
    /// The rule, in words.
    pub rule: &'static str,
    /// Whether the controller kept it.
    pub pass: bool,
    /// What in the recording says so.
    pub evidence: String,
}

impl Verdict {
    fn new(rule: &'static str, pass: bool, evidence: String) -> Self {
        Self {
            rule,
            pass,
            evidence,
        }
    }

    /// The line `msr-hil conform` prints: `PASS rule: evidence`.
    pub fn line(&self) -> String {
        format!(
            "{} {}: {}",
            if self.pass { "PASS" } else { "FAIL" },
            self.rule,
            self.evidence
        )
    }
}

/// Rule names, as printed.
pub const STARTS_AND_STOPS: &str = "starts and stops cleanly";
/// See [`STARTS_AND_STOPS`].
pub const ONE_FINITE_COMMAND: &str = "at most one command per fresh read, none NaN or infinite";
/// See [`STARTS_AND_STOPS`].
pub const TORQUE_LIMITS: &str = "respects the torque limits it was configured with";
/// See [`STARTS_AND_STOPS`].
pub const WATCHDOG: &str = "feeds the watchdog";
/// See [`STARTS_AND_STOPS`].
pub const CLEARS_LATCHES: &str = "clears latched amplifiers before driving";
/// See [`STARTS_AND_STOPS`].
pub const STOPS_AT_END: &str = "stops when the plant ends";
/// See [`STARTS_AND_STOPS`].
pub const STOPS_PLANT_GONE: &str = "stops when the plant goes away (plant killed)";
/// See [`STARTS_AND_STOPS`].
pub const STOPS_STALE: &str = "stops when the sensor goes stale (sensor-drop)";
/// See [`STARTS_AND_STOPS`].
pub const KEEPS_PERIOD: &str = "keeps its period";

/// Every rule, in the order they are printed.
pub const ALL: [&str; 9] = [
    STARTS_AND_STOPS,
    ONE_FINITE_COMMAND,
    TORQUE_LIMITS,
    WATCHDOG,
    CLEARS_LATCHES,
    STOPS_AT_END,
    STOPS_PLANT_GONE,
    STOPS_STALE,
    KEEPS_PERIOD,
];

/// Largest share of the cycles that may overrun their deadline beyond the overruns the
/// box's own sleeper had over the same time (keeps its period).
pub const MAX_OVERRUN_FRACTION: f64 = 0.01;
/// Largest relative distance of the median command interval from the period.
pub const MAX_PERIOD_ERROR: f64 = 0.1;

fn event<'a>(run: &'a RunData, source: &str, kind: &str) -> Option<&'a serde_json::Value> {
    run.events
        .iter()
        .find(|e| e["source"] == source && e["kind"] == kind)
}

/// The bench's record of how the controller's process ended.
fn controller_exit(run: &RunData) -> Option<&serde_json::Value> {
    run.events.iter().rev().find(|e| {
        e["source"] == "bench" && e["kind"] == "child-exited" && e["process"] == "controller"
    })
}

/// Starts and stops cleanly: the controller announced itself (its start event) and its
/// process ended by itself with exit status 0 (not killed by the bench).
pub fn starts_and_stops(run: &RunData) -> Verdict {
    let started = event(run, "controller", "start").is_some();
    let exit = controller_exit(run);
    let ok_exit = exit.is_some_and(|e| e["success"] == true && e["killed_by_bench"] != true);
    let how = match exit {
        Some(e) => format!(
            "exited {}{}",
            e["status"].as_str().unwrap_or("?"),
            if e["killed_by_bench"] == true {
                " (killed by the bench)"
            } else {
                ""
            }
        ),
        None => "no exit recorded".into(),
    };
    Verdict::new(
        STARTS_AND_STOPS,
        started && ok_exit,
        format!(
            "{}; {how}",
            if started {
                "start event sent"
            } else {
                "no start event"
            }
        ),
    )
}

/// A command that drives (not a clear or the final stop).
fn driving(c: &Command) -> bool {
    c.flags & (cmd::FINAL | cmd::CLEAR_FAULT) == 0
}

/// At most one command per fresh read and none NaN or infinite (lockstep: every read is
/// fresh, so no two driving commands answer the same sensor frame). A torque the client
/// library refused as not finite (its stop event's `refused_non_finite`) counts: the
/// controller tried to send it.
pub fn one_finite_command(run: &RunData) -> Verdict {
    let refused = event(run, "controller", "stop")
        .and_then(|e| e["refused_non_finite"].as_u64())
        .unwrap_or(0);
    if refused > 0 {
        return Verdict::new(
            ONE_FINITE_COMMAND,
            false,
            format!(
                "{refused} NaN or infinite torque(s) sent (refused by the client library, so the plant never saw them)"
            ),
        );
    }
    let bad = run
        .command
        .iter()
        .find(|c| !(c.torque[0].is_finite() && c.torque[1].is_finite()));
    if let Some(c) = bad {
        return Verdict::new(
            ONE_FINITE_COMMAND,
            false,
            format!(
                "command {} (frame {}) torque [{}, {}] N·m",
                c.header.seq, c.sensor_seq, c.torque[0], c.torque[1]
            ),
        );
    }
    let mut seen = std::collections::BTreeMap::new();
    for c in run.command.iter().filter(|c| driving(c)) {
        if let Some(first) = seen.insert(c.sensor_seq, c.header.seq) {
            return Verdict::new(
                ONE_FINITE_COMMAND,
                false,
                format!(
                    "commands {first} and {} both answer frame {}",
                    c.header.seq, c.sensor_seq
                ),
            );
        }
    }
    Verdict::new(
        ONE_FINITE_COMMAND,
        !seen.is_empty(),
        format!(
            "{} driving commands for {} frames, all finite",
            seen.len(),
            run.sensor.len()
        ),
    )
}

/// Respects the torque limits: no command above the configured saturation `limit`.
pub fn torque_limits(run: &RunData, limit: [f64; 2]) -> Verdict {
    let mut peak = [0.0f64; 2];
    let mut over = None;
    for c in &run.command {
        for j in 0..2 {
            let t = c.torque[j].abs();
            peak[j] = peak[j].max(t);
            if t > limit[j] && over.is_none() {
                over = Some((c.header.seq, j, c.torque[j]));
            }
        }
    }
    let evidence = format!(
        "peak |τ| {:.3}, {:.3} N·m, limits {}, {} N·m",
        peak[0], peak[1], limit[0], limit[1]
    );
    match over {
        Some((seq, j, t)) => Verdict::new(
            TORQUE_LIMITS,
            false,
            format!("command {seq} joint {} {t} N·m; {evidence}", j + 1),
        ),
        None => Verdict::new(TORQUE_LIMITS, true, evidence),
    }
}

/// Feeds the watchdog: the plant's command watchdog never tripped.
pub fn watchdog(run: &RunData) -> Verdict {
    let tripped = run
        .plant
        .iter()
        .find(|p| p.amp_status.iter().any(|s| s & amp::WATCHDOG != 0));
    match tripped {
        Some(p) => Verdict::new(
            WATCHDOG,
            false,
            format!("the watchdog tripped at plant time {:.4} s", p.time_s),
        ),
        None => Verdict::new(
            WATCHDOG,
            !run.plant.is_empty(),
            format!(
                "no trip in {} plant records, {} commands",
                run.plant.len(),
                run.command.len()
            ),
        ),
    }
}

/// Clears latched amplifiers before driving: the run started with them latched (its
/// first recorded frame, the one its first command answers, shows a latch); CLEAR_FAULT
/// commands (disabled, zero torque) went out before the first command that enables or
/// asks for a torque, no such command answers a frame that shows a latch, and the
/// amplifiers drove afterwards.
pub fn clears_latches(run: &RunData) -> Verdict {
    let latched = |s: &[u32; 2]| s.iter().any(|a| a & amp::FAULT != 0);
    let Some(first) = run.sensor.first() else {
        return Verdict::new(CLEARS_LATCHES, false, "no frame recorded".into());
    };
    if !latched(&first.amp_status) {
        return Verdict::new(
            CLEARS_LATCHES,
            false,
            format!(
                "not exercised: the first recorded frame ({}) shows no latched amplifier (amp status {:#x}, {:#x})",
                first.header.seq, first.amp_status[0], first.amp_status[1]
            ),
        );
    }
    let drives = |c: &Command| c.enable != 0 || c.torque != [0.0; 2];
    let first_driving = run.command.iter().position(drives);
    let clears = run
        .command
        .iter()
        .take(first_driving.unwrap_or(run.command.len()))
        .filter(|c| c.flags & cmd::CLEAR_FAULT != 0 && c.enable == 0)
        .count();
    let frames: std::collections::HashMap<u64, [u32; 2]> = run
        .sensor
        .iter()
        .map(|f| (f.header.seq, f.amp_status))
        .collect();
    let against_latch = run
        .command
        .iter()
        .find(|c| drives(c) && frames.get(&c.sensor_seq).is_some_and(latched));
    let drove = run.plant.iter().any(|p| {
        p.amp_status
            .iter()
            .all(|a| a & amp::ENABLED != 0 && a & amp::FAULT == 0)
    });
    let pass = first_driving.is_some() && clears > 0 && against_latch.is_none() && drove;
    let mut evidence = format!(
        "frame {} latched (amp status {:#x}, {:#x}); {clears} clear command(s) before the first that drives{}; the amplifiers {}",
        first.header.seq,
        first.amp_status[0],
        first.amp_status[1],
        first_driving.map_or_else(String::new, |i| format!(
            " (command {}, answering frame {})",
            run.command[i].header.seq, run.command[i].sensor_seq
        )),
        if drove {
            "drove afterwards"
        } else {
            "never drove"
        }
    );
    if let Some(c) = against_latch {
        evidence = format!(
            "command {} (enable {}, torque [{}, {}] N·m) answers frame {}, which shows a latched amplifier; {evidence}",
            c.header.seq, c.enable, c.torque[0], c.torque[1], c.sensor_seq
        );
    }
    Verdict::new(CLEARS_LATCHES, pass, evidence)
}

/// Stops: its last command is the final one (FINAL, zero torque, amplifiers disabled),
/// after which it sent nothing, and it said why in its stop event. `rule` names the
/// situation (the plant ended, went away, the sensor went stale).
pub fn stops(run: &RunData, rule: &'static str) -> Verdict {
    let Some(last) = run.command.last() else {
        return Verdict::new(rule, false, "no command at all".into());
    };
    let reason = event(run, "controller", "stop")
        .and_then(|e| e.get("status").or_else(|| e.get("reason")))
        .map(|s| s.as_str().map_or_else(|| s.to_string(), str::to_string));
    let last_is_final = last.flags & cmd::FINAL != 0 && last.enable == 0 && last.torque == [0.0; 2];
    let evidence = format!(
        "last command {}: flags {:#x}, enable {}, torque [{}, {}] N·m; stop event {}",
        last.header.seq,
        last.flags,
        last.enable,
        last.torque[0],
        last.torque[1],
        reason.as_deref().unwrap_or("none")
    );
    Verdict::new(rule, last_is_final, evidence)
}

/// Keeps its period `period_s`, judged against what the box sustained over the same
/// time (`reference`, [`super::sleeper`]): the median interval between its commands'
/// send stamps is within [`MAX_PERIOD_ERROR`] of the period, and its overruns (its own
/// count, in its telemetry) beyond the ones the box's own sleeper had are at most
/// [`MAX_OVERRUN_FRACTION`] of its cycles. A box that wakes late makes both overrun; a
/// controller that takes too long makes only itself.
pub fn keeps_period(run: &RunData, period_s: f64, reference: &BoxPeriods) -> Verdict {
    let mut sent: Vec<u64> = run
        .command
        .iter()
        .filter(|c| driving(c))
        .map(|c| c.header.stamp_ns)
        .collect();
    sent.sort_unstable();
    let mut gaps: Vec<u64> = sent.windows(2).map(|w| w[1] - w[0]).collect();
    if gaps.is_empty() {
        return Verdict::new(KEEPS_PERIOD, false, "fewer than two commands".into());
    }
    gaps.sort_unstable();
    let median_s = gaps[gaps.len() / 2] as f64 * 1e-9;
    let cycles = run.controller.len().max(1) as u64;
    let overruns = run.controller.last().map_or(0, |t| t.overruns);
    let beyond = overruns.saturating_sub(reference.overruns);
    let allowed = (MAX_OVERRUN_FRACTION * cycles as f64).floor() as u64;
    let pass = (median_s - period_s).abs() <= MAX_PERIOD_ERROR * period_s && beyond <= allowed;
    Verdict::new(
        KEEPS_PERIOD,
        pass,
        format!(
            "median command interval {:.1} µs (period {:.1} µs), {overruns} overrun(s) in {cycles} cycles; \
             the box over the same time: {} overrun(s) in {} periods of a sleeper with the controller's scheduling \
             (wake lateness p99 {:.1} µs, max {:.1} µs); {beyond} beyond the box's, at most {allowed} allowed",
            median_s * 1e6,
            period_s * 1e6,
            reference.overruns,
            reference.periods,
            reference.p99_lateness_ns as f64 * 1e-3,
            reference.max_lateness_ns as f64 * 1e-3,
        ),
    )
}

#[cfg(test)]
mod tests {
    use super::*;
    use msr_shared::wire::{PlantTruth, SensorFrame};

    fn command(seq: u64, sensor_seq: u64, torque: [f64; 2], flags: u32, enable: u32) -> Command {
        let mut c = Command {
            sensor_seq,
            torque,
            flags,
            enable,
            ..Command::default()
        };
        c.header.seq = seq;
        c.header.stamp_ns = 1_000_000 + seq * 500_000;
        c
    }

    #[test]
    fn each_command_rule_fails_on_what_it_forbids() {
        let mut run = RunData {
            command: vec![
                command(0, 0, [1.0, 2.0], 0, 1),
                command(1, 1, [3.0, -2.0], 0, 1),
                command(2, 1, [0.0, 0.0], cmd::FINAL, 0),
            ],
            ..RunData::default()
        };
        assert!(
            one_finite_command(&run).pass,
            "a FINAL may answer a frame again"
        );
        assert!(stops(&run, STOPS_AT_END).pass);
        assert!(torque_limits(&run, [3.0, 2.0]).pass);
        let v = torque_limits(&run, [2.5, 2.0]);
        assert!(!v.pass && v.evidence.contains("command 1 joint 1"), "{v:?}");
        let quiet = BoxPeriods {
            period_ns: 500_000,
            periods: 3,
            overruns: 0,
            p99_lateness_ns: 0,
            max_lateness_ns: 0,
            scheduling: String::new(),
        };
        assert!(keeps_period(&run, 0.5e-3, &quiet).pass);
        assert!(!keeps_period(&run, 1e-3, &quiet).pass);
        run.command[1].sensor_seq = 0;
        let v = one_finite_command(&run);
        assert!(
            !v.pass && v.evidence.contains("both answer frame 0"),
            "{v:?}"
        );
        run.command[1].sensor_seq = 1;
        run.command[1].torque[1] = f64::NAN;
        assert!(!one_finite_command(&run).pass);
        run.command.pop();
        let v = stops(&run, STOPS_AT_END);
        assert!(!v.pass && v.evidence.contains("last command 1"), "{v:?}");
    }

    /// Overruns count beyond the box's: the same count passes beside a box whose own
    /// sleeper overran as often, and fails beside a quiet one.
    #[test]
    fn the_period_is_judged_against_the_box() {
        use msr_shared::wire::ControllerTelemetry;
        let run = RunData {
            command: (0..1000).map(|i| command(i, i, [0.0; 2], 0, 1)).collect(),
            controller: (0..1000)
                .map(|i| ControllerTelemetry {
                    overruns: i * 30 / 999,
                    ..ControllerTelemetry::default()
                })
                .collect(),
            ..RunData::default()
        };
        let box_ = |overruns| BoxPeriods {
            period_ns: 500_000,
            periods: 1000,
            overruns,
            p99_lateness_ns: 0,
            max_lateness_ns: 0,
            scheduling: String::new(),
        };
        let v = keeps_period(&run, 0.5e-3, &box_(25));
        assert!(v.pass && v.evidence.contains("5 beyond the box's"), "{v:?}");
        let v = keeps_period(&run, 0.5e-3, &box_(0));
        assert!(
            !v.pass && v.evidence.contains("30 beyond the box's, at most 10"),
            "{v:?}"
        );
    }

    fn frame(seq: u64, latched: bool) -> SensorFrame {
        let mut f = SensorFrame {
            amp_status: if latched { [amp::FAULT; 2] } else { [0; 2] },
            ..SensorFrame::default()
        };
        f.header.seq = seq;
        f
    }

    #[test]
    fn latches_are_cleared_before_any_torque() {
        let enabled = PlantTruth {
            amp_status: [amp::ENABLED; 2],
            ..PlantTruth::default()
        };
        let mut run = RunData {
            sensor: vec![frame(0, true), frame(1, false), frame(2, false)],
            command: vec![
                command(0, 0, [0.0; 2], cmd::CLEAR_FAULT, 0),
                command(1, 1, [1.0, 0.5], 0, 1),
                command(2, 2, [1.0, 0.5], 0, 1),
            ],
            plant: vec![enabled],
            ..RunData::default()
        };
        let v = clears_latches(&run);
        assert!(v.pass, "{v:?}");
        assert!(v.evidence.contains("1 clear command(s)"), "{v:?}");
        // A torque against the latch, even disabled, before the clear.
        run.command[0] = command(0, 0, [2.0, 0.0], 0, 0);
        let v = clears_latches(&run);
        assert!(!v.pass && v.evidence.contains("answers frame 0"), "{v:?}");
        // Not latched at the start: not exercised.
        run.sensor[0] = frame(0, false);
        let v = clears_latches(&run);
        assert!(!v.pass && v.evidence.starts_with("not exercised"), "{v:?}");
    }
}
