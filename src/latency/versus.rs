//! `msr-hil latency --controller CMD`: a controller of the user's timed beside ours and
//! beside cyclictest in the same session. Our controller's run comes first (the main
//! table, `bench/`), the user's right after it at the same rate and duration
//! (`controller/`), then cyclictest: a second table gives the two controllers' figures
//! side by side with the OS floor, and `latency.json` gets them under `controllers`.

use super::BenchLatency;
use super::cyclictest::{Cyclictest, CyclictestError};
use anyhow::Context;
use msr_shared::histogram::Percentiles;
use serde_json::{Value, json};
use std::path::Path;

/// The run folder of the user's controller, in the output folder.
pub const THEIRS_DIR: &str = "controller";

fn us(ns: u64) -> String {
    format!("{:.1}", ns as f64 / 1e3)
}

/// The rows of the comparison: label, JSON key, and each controller's percentiles.
fn rows(b: &BenchLatency) -> [(&'static str, &'static str, Percentiles); 4] {
    [
        (
            "wake lateness",
            "wake_lateness",
            b.wake_lateness.percentiles(),
        ),
        ("compute", "compute", b.compute.percentiles()),
        (
            "sample age at read",
            "sample_age",
            b.sample_age.percentiles(),
        ),
        (
            "sensor to actuation",
            "sensor_to_actuation",
            b.sensor_to_actuation.percentiles(),
        ),
    ]
}

/// The controller the run announced (its start event's law), or what ran it.
fn law(b: &BenchLatency, fallback: &str) -> String {
    let l = &b.summary.controller;
    if l.is_empty() {
        fallback.to_string()
    } else {
        l.clone()
    }
}

/// The side-by-side table: ours (`ours`), the user's (`theirs`, started by `cmd`) and
/// cyclictest's wake latency beside the wake lateness.
pub fn table(
    ours: &BenchLatency,
    theirs: &BenchLatency,
    cmd: &str,
    cyc: &Result<Cyclictest, CyclictestError>,
) -> String {
    let (a, b) = (law(ours, "ours"), law(theirs, cmd));
    let mut t = format!(
        "controllers at {} Hz, one after the other in this session: ours ({a}) and `{cmd}` ({b})\n",
        ours.rate_hz
    );
    t.push_str(&format!(
        "{:<22} | {:>22} {:>8} {:>8} {:>8} | {:>22} {:>8} {:>8} {:>8}\n",
        "µs", "ours", "p50", "p99", "max", "under test", "p50", "p99", "max"
    ));
    for ((label, _, x), (_, _, y)) in rows(ours).iter().zip(rows(theirs).iter()) {
        t.push_str(&format!(
            "{label:<22} | {:>22} {:>8} {:>8} {:>8} | {:>22} {:>8} {:>8} {:>8}\n",
            a,
            us(x.p50),
            us(x.p99),
            us(x.max),
            b,
            us(y.p50),
            us(y.p99),
            us(y.max)
        ));
    }
    t.push_str(&format!(
        "{:<22} | {:>22} {:>26} | {:>22} {:>26}\n",
        "deadline misses", a, ours.summary.deadline_misses, b, theirs.summary.deadline_misses
    ));
    match cyc {
        Ok(c) => {
            let p = c.hist.percentiles();
            t.push_str(&format!(
                "cyclictest (same period, priority, core): wake latency p50 {} p99 {} max {} µs\n",
                us(p.p50),
                us(p.p99),
                us(p.max)
            ));
        }
        Err(e) => t.push_str(&format!("cyclictest: not measured ({e})\n")),
    }
    t
}

/// One controller's figures for `latency.json`.
fn figures(b: &BenchLatency, name: &str) -> Value {
    let mut v = json!({
        "law": law(b, name),
        "run_dir": b.run_dir.display().to_string(),
        "cycles": b.summary.cycles,
        "deadline_misses": b.summary.deadline_misses,
        "safe_stop": b.summary.safe_stop,
        "failures": b.failures,
    });
    for (_, key, p) in rows(b) {
        v[key] = json!(p);
    }
    v
}

/// Prints the table, appends it to `latency.md` and adds `controllers` to `latency.json`
/// (and its runs' failures to `failures`) in `out`; returns the JSON.
pub fn add(
    mut v: Value,
    out: &Path,
    ours: &BenchLatency,
    theirs: &BenchLatency,
    cmd: &str,
    cyc: &Result<Cyclictest, CyclictestError>,
) -> anyhow::Result<Value> {
    let t = table(ours, theirs, cmd, cyc);
    println!("{t}");
    v["controllers"] = json!({
        "command": cmd,
        "ours": figures(ours, "ours"),
        "under_test": figures(theirs, cmd),
    });
    if let Some(f) = v["failures"].as_array_mut() {
        f.extend(
            theirs
                .failures
                .iter()
                .map(|e| json!(format!("controller under test: {e}"))),
        );
    }
    let md = out.join(super::report::MD_FILE);
    let mut text = std::fs::read_to_string(&md).unwrap_or_default();
    text.push_str("\n## Controller under test beside ours\n\n```text\n");
    text.push_str(&t);
    text.push_str("```\n");
    std::fs::write(&md, text).with_context(|| format!("cannot write {}", md.display()))?;
    let path = out.join(super::report::JSON_FILE);
    std::fs::write(&path, serde_json::to_string_pretty(&v)? + "\n")
        .with_context(|| format!("cannot write {}", path.display()))?;
    Ok(v)
}
