//! The campaign as JUnit XML (`msr-hil faults --junit FILE`): one test case per entry,
//! failed where the response was not the one expected of its kind
//! ([`msr_shared::faults::Expected`]), where the run failed, or where its data are not
//! complete; the row's figures are the case's evidence.

use super::row::Row;
use crate::analysis::junit::{Case, Outcome, Suite};
use msr_shared::faults::{Expected, FaultKind, FaultTarget};

/// The campaign's rows as a JUnit suite started at `timestamp` (ISO 8601, UTC).
pub fn suite(rows: &[Row], timestamp: &str) -> Suite {
    Suite {
        name: "msr-hil faults".into(),
        timestamp: timestamp.into(),
        cases: rows.iter().map(case).collect(),
    }
}

/// The group of a kind: where it acts.
fn group(kind: Option<FaultKind>) -> &'static str {
    match kind.map(FaultKind::target) {
        Some(FaultTarget::Registers) => "registers",
        Some(FaultTarget::Link) => "link",
        Some(FaultTarget::Controller) => "controller",
        Some(FaultTarget::Bench) => "bench",
        Some(FaultTarget::Network) => "network",
        None => "unknown",
    }
}

fn failed(kind: &str, message: String) -> Outcome {
    Outcome::Failed {
        message,
        kind: kind.into(),
    }
}

/// How an entry came out against what is expected of its kind.
pub fn judge(r: &Row, expect: Option<Expected>) -> Outcome {
    if r.response.starts_with("the run failed") || r.response == "no data" {
        return failed("run-failed", r.response.clone());
    }
    if r.response.starts_with("missing") {
        return failed("data-missing", r.response.clone());
    }
    if !r.data_complete {
        return failed(
            "data-missing",
            format!("the data are not complete: {}", r.data),
        );
    }
    if r.response.contains("BEFORE the fault") {
        return failed("unexpected-response", r.response.clone());
    }
    match (expect, r.detected) {
        (None, _) => failed(
            "unknown-fault",
            format!("{:?} is not a fault of the catalogue", r.fault),
        ),
        (Some(Expected::Detected), false) => failed(
            "unexpected-response",
            format!("expected: {}; it {}", Expected::Detected.text(), r.response),
        ),
        (Some(Expected::RidesThrough), true) => failed(
            "unexpected-response",
            format!(
                "expected: {}; it ended: {}",
                Expected::RidesThrough.text(),
                r.response
            ),
        ),
        _ => Outcome::Passed,
    }
}

fn opt(v: Option<f64>, scale: f64, digits: usize, unit: &str) -> String {
    v.map_or("–".into(), |x| format!("{:.*} {unit}", digits, x * scale))
}

/// The row's figures, one per line.
pub fn evidence(r: &Row, expect: Option<Expected>) -> String {
    let latency = match (r.latency_ms, r.latency_cycles) {
        (Some(ms), Some(c)) => format!("{ms:.1} ms ({c:.0} cycles)"),
        _ => "–".into(),
    };
    [
        format!("fault: {} ({})", r.fault, r.mode),
        format!("expected: {}", expect.map_or("–", Expected::text)),
        format!("response: {}", r.response),
        format!("active at: {}", opt(r.active_s, 1.0, 4, "s")),
        format!(
            "detected: {}, latency {latency}",
            if r.detected { "yes" } else { "no" }
        ),
        format!("peak force: {}", opt(r.peak_force_n, 1.0, 1, "N")),
        format!(
            "peak force to detection: {}",
            opt(r.peak_force_to_detection_n, 1.0, 1, "N")
        ),
        format!(
            "peak |em| during: {}, after: {}",
            opt(r.em_peak_during_m, 1e3, 3, "mm"),
            opt(r.em_peak_after_m, 1e3, 3, "mm")
        ),
        format!("xm at the end: {}", opt(r.xm_end_m, 1e3, 1, "mm")),
        format!("safe stop: {}", r.safe_stop.as_deref().unwrap_or("none")),
        format!(
            "data complete: {}{}",
            if r.data_complete { "yes" } else { "NO" },
            if r.data.is_empty() {
                String::new()
            } else {
                format!(" ({})", r.data)
            }
        ),
        format!("run folder: {}", r.out),
    ]
    .join("\n")
}

fn case(r: &Row) -> Case {
    let kind = FaultKind::from_name(&r.fault);
    let expect = kind.map(|k| k.info().campaign.expect);
    Case {
        name: r.fault.clone(),
        classname: format!("msr-hil.faults.{}", group(kind)),
        time_s: 0.0,
        outcome: judge(r, expect),
        evidence: evidence(r, expect),
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    fn row(fault: &str, detected: bool, response: &str) -> Row {
        serde_json::from_value(serde_json::json!({
            "fault": fault, "mode": "lockstep", "active_s": 0.3, "detected": detected,
            "latency_cycles": if detected { Some(2.0) } else { None },
            "latency_ms": if detected { Some(1.0) } else { None },
            "response": response, "peak_force_n": 400.0, "peak_force_to_detection_n": null,
            "em_peak_during_m": 0.001, "em_peak_after_m": null, "xm_end_m": 0.202,
            "safe_stop": null, "data_complete": true, "data": "", "out": "/runs/x"
        }))
        .unwrap()
    }

    #[test]
    fn each_expectation_is_judged() {
        let stop = "controller safe stop (invalid-input)";
        let ride = "rode through (degradation measured)";
        let x = |r: &Row| {
            judge(
                r,
                FaultKind::from_name(&r.fault).map(|k| k.info().campaign.expect),
            )
        };
        assert_eq!(x(&row("lvdt-open", true, stop)), Outcome::Passed);
        assert!(
            matches!(x(&row("lvdt-open", false, ride)), Outcome::Failed { kind, .. } if kind == "unexpected-response")
        );
        assert_eq!(x(&row("lvdt-noise", false, ride)), Outcome::Passed);
        assert!(
            matches!(x(&row("lvdt-noise", true, stop)), Outcome::Failed { kind, .. } if kind == "unexpected-response")
        );
        assert_eq!(x(&row("amp-derate", true, stop)), Outcome::Passed);
        assert_eq!(x(&row("amp-derate", false, ride)), Outcome::Passed);
        let mut r = row("lvdt-open", true, stop);
        r.data_complete = false;
        r.data = "gaps: /msr/plant 3".into();
        assert!(
            matches!(x(&r), Outcome::Failed { kind, message } if kind == "data-missing" && message.contains("/msr/plant 3"))
        );
        let s = suite(
            &[row("lvdt-open", true, stop), row("lvdt-noise", true, stop)],
            "t",
        );
        assert_eq!((s.cases.len(), s.failures()), (2, 1));
        assert_eq!(s.cases[0].classname, "msr-hil.faults.registers");
        assert!(
            s.cases[1]
                .evidence
                .contains("response: controller safe stop (invalid-input)")
        );
    }
}
