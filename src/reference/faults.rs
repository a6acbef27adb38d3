//! The fault catalogue page: every kind of [`msr_shared::faults::CATALOGUE`] with its
//! target, parameters (defaults and ranges) and how the campaign runs it.

use super::{cell, generated_note};
use msr_shared::faults::{CATALOGUE, CampaignStart, FaultTarget, ParamValue};

fn target(t: FaultTarget) -> &'static str {
    match t {
        FaultTarget::Registers => "registers (plant daemon)",
        FaultTarget::Link => "link (plant daemon)",
        FaultTarget::Controller => "controller",
        FaultTarget::Bench => "bench (process, CPU)",
        FaultTarget::Network => "network (plant-side bridge)",
    }
}

fn campaign_start(s: CampaignStart) -> &'static str {
    match s {
        CampaignStart::AfterContact => "50 ms after first contact",
        CampaignStart::SteadyContact => "1.0 s, in steady contact",
        CampaignStart::BenchClock => "0.35 s on the bench's clock",
        CampaignStart::LinkClock => "0.35 s after the first register window (loopback link)",
    }
}

/// A parameter's default, as a scenario writes it.
fn value(p: &msr_shared::faults::Param, v: f64) -> String {
    match p.value {
        ParamValue::Rail => {
            if v != 0.0 {
                "\"high\"".into()
            } else {
                "\"low\"".into()
            }
        }
        ParamValue::Joint { .. } => format!("{}", v as i64),
        ParamValue::Number if p.key == "cpu" && v < 0.0 => "rt.controller.cpu".into(),
        ParamValue::Number => format!("{v}"),
    }
}

fn range(p: &msr_shared::faults::Param) -> String {
    match p.value {
        ParamValue::Rail => "\"high\" or \"low\"".into(),
        ParamValue::Joint { min: 0 } => "1, 2, or 0 = both".into(),
        ParamValue::Joint { .. } => "1 or 2".into(),
        ParamValue::Number => format!("[{}, {}]", p.lo, p.hi),
    }
}

/// The page.
pub fn page() -> String {
    let mut out = generated_note();
    out.push_str(
        "# Fault catalogue\n\n\
         Every fault kind, as a `[[faults]]` table names it (`kind = \"...\"`) and `msr-hil \
         fault` injects it. Each table also takes the common keys `name`, `start`, \
         `force_n`, `delay_s` and `duration_s` ([scenario keys](configuration.md#faults)). \
         What the controller does about each is in the [faults chapter](../faults.md).\n\n\
         | kind | target | parameters (default, allowed) | campaign start, duration |\n\
         | --- | --- | --- | --- |\n",
    );
    for e in &CATALOGUE {
        let params: Vec<String> = e
            .params
            .iter()
            .map(|(p, d)| format!("`{}` = {} ({})", p.key, value(p, *d), range(p)))
            .collect();
        let duration = match e.campaign.duration_s {
            Some(d) => format!("{d} s"),
            None => "to the end".into(),
        };
        out.push_str(&format!(
            "| [`{}`](#{}) | {} | {} | {}, {} |\n",
            e.name,
            e.name,
            target(e.target),
            if params.is_empty() {
                "—".into()
            } else {
                cell(&params.join("; "))
            },
            campaign_start(e.campaign.start),
            duration
        ));
    }
    out.push('\n');
    for e in &CATALOGUE {
        let doc: Vec<&str> = e.doc.lines().map(str::trim).collect();
        out.push_str(&format!("## {}\n\n{}\n\n", e.name, doc.join("\n").trim()));
    }
    out
}
