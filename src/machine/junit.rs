//! A run's checks as JUnit XML (`msr-hil run --junit FILE`): the run itself (it ended
//! without failures), no safe stop, no dropped messages, no sequence gaps per topic, no
//! deadline misses; each with its figures as evidence.

use super::run::RunOutcome;
use crate::analysis::Summary;
use crate::analysis::junit::{Case, Outcome, Suite};

/// The checks of `o` as a JUnit suite started at `timestamp` (ISO 8601, UTC).
pub fn suite(o: &RunOutcome, timestamp: &str) -> Suite {
    let scenario = o.summary.as_ref().map_or("run", |s| s.scenario.as_str());
    let mut cases = vec![run_case(o)];
    match &o.summary {
        Some(s) => cases.extend(summary_cases(s)),
        None => {
            let why = "no summary: the run ended before its data could be analysed";
            for name in ["safe stop", "dropped messages", "deadline misses"] {
                cases.push(case(name, Outcome::Skipped(why.into()), String::new()));
            }
        }
    }
    Suite {
        name: format!("msr-hil run {scenario}"),
        timestamp: timestamp.into(),
        cases,
    }
}

fn case(name: &str, outcome: Outcome, evidence: String) -> Case {
    Case {
        name: name.into(),
        classname: "msr-hil.run".into(),
        time_s: 0.0,
        outcome,
        evidence,
    }
}

fn failed(kind: &str, message: String) -> Outcome {
    Outcome::Failed {
        message,
        kind: kind.into(),
    }
}

fn run_case(o: &RunOutcome) -> Case {
    let outcome = if o.failures.is_empty() {
        Outcome::Passed
    } else {
        failed("run-failed", o.failures.join("; "))
    };
    let mut ev = vec![format!("run folder: {}", o.out_dir.display())];
    ev.extend(o.failures.iter().map(|f| format!("failure: {f}")));
    ev.extend(o.warnings.iter().map(|w| format!("warning: {w}")));
    let mut c = case("run", outcome, ev.join("\n"));
    c.time_s = o.timings.wall_s;
    c
}

fn summary_cases(s: &Summary) -> Vec<Case> {
    let mut cases = Vec::new();
    let stop_ev = format!(
        "final status: {}\nsafe stop: {}{}",
        s.final_status,
        s.safe_stop.as_deref().unwrap_or("none"),
        s.steady_state_note
            .as_ref()
            .map_or(String::new(), |n| format!("\nsteady state: {n}"))
    );
    cases.push(case(
        "safe stop",
        match &s.safe_stop {
            None => Outcome::Passed,
            Some(r) => failed("safe-stop", format!("the controller made a safe stop: {r}")),
        },
        stop_ev,
    ));
    let topics: Vec<String> = s
        .topics
        .iter()
        .map(|(t, c)| format!("{t}: {} messages, {} gaps", c.messages, c.gaps))
        .collect();
    cases.push(case(
        "dropped messages",
        if s.dropped_messages == 0 {
            Outcome::Passed
        } else {
            failed(
                "dropped-messages",
                format!(
                    "{} of {} messages missing from the recording",
                    s.dropped_messages,
                    s.recorded_messages + s.dropped_messages
                ),
            )
        },
        format!(
            "recorded: {}, dropped: {}\n{}",
            s.recorded_messages,
            s.dropped_messages,
            topics.join("\n")
        ),
    ));
    for (topic, c) in &s.topics {
        cases.push(case(
            &format!("gaps in {topic}"),
            if c.gaps == 0 {
                Outcome::Passed
            } else {
                failed(
                    "gaps",
                    format!(
                        "{} sequence gaps in {topic} ({} messages)",
                        c.gaps, c.messages
                    ),
                )
            },
            format!("{topic}: {} messages, {} gaps", c.messages, c.gaps),
        ));
    }
    let w = &s.latency_ns.wake_lateness;
    cases.push(case(
        "deadline misses",
        if s.deadline_misses == 0 {
            Outcome::Passed
        } else {
            failed(
                "deadline-misses",
                format!("{} of {} cycles missed their deadline", s.deadline_misses, s.cycles),
            )
        },
        format!(
            "mode: {}\ncycles: {}\ndeadline misses: {}\nwake lateness p99 {:.1} µs, max {:.1} µs\npage faults in the loops: {}",
            s.mode,
            s.cycles,
            s.deadline_misses,
            w.p99 as f64 / 1e3,
            w.max as f64 / 1e3,
            s.page_faults.text()
        ),
    ));
    cases
}
