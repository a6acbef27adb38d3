//! The outputs of `msr-hil latency`: the side-by-side table with what its columns mean and
//! a verdict (console and `latency.md`, which also holds how ready the box is, as
//! `msr-hil doctor` says), `latency.json` and `latency.png` (log-scale histograms drawn
//! with the analysis figures' helpers).

use super::cyclictest::{Cyclictest, CyclictestError};
use super::pingpong::PingPong;
use super::{BenchLatency, LatencyArgs, periods_for_rate, rt_warnings};
use crate::analysis::figures::{
    BLUE, DrawResult, FONT, GREEN, GlyphText, ORANGE, PURPLE, RED, draw_histogram_stack,
    register_font,
};
use anyhow::Context;
use msr_shared::histogram::{Histogram, Percentiles};
use plotters::prelude::*;
use serde_json::{Value, json};
use std::path::Path;

/// File names in the output folder.
pub const JSON_FILE: &str = "latency.json";
/// See [`JSON_FILE`].
pub const PNG_FILE: &str = "latency.png";
/// See [`JSON_FILE`]: the table, its legend, the verdict and the box's readiness.
pub const MD_FILE: &str = "latency.md";

/// The machine the figures come from.
pub fn machine() -> Value {
    let cpu = std::fs::read_to_string("/proc/cpuinfo")
        .ok()
        .and_then(|t| {
            t.lines()
                .find(|l| l.starts_with("model name"))
                .and_then(|l| l.split_once(':'))
                .map(|(_, v)| v.trim().to_string())
        })
        .unwrap_or_else(|| "unknown".into());
    let (kernel, preempt_rt) = msr_shared::rt::kernel_info();
    json!({
        "nproc": std::thread::available_parallelism().map(|n| n.get()).unwrap_or(0),
        "cpu_model": cpu,
        "kernel": kernel,
        "preempt_rt": preempt_rt,
    })
}

fn ratio(a: u64, b: u64) -> Option<f64> {
    (b > 0).then(|| a as f64 / b as f64)
}

/// The floor of the sample age: a read gets the entry at or before its instant, so on an
/// entry spacing `d` the age is uniform over `[0, d)` (realtime; the spacing of
/// `msr_shared::wire::window_geometry` at this rate).
fn spacing_floor(rate_hz: f64) -> Percentiles {
    let period_ns = (1e9 / rate_hz).round() as u64;
    let (step, _) = msr_shared::wire::window_geometry(period_ns);
    let at = |q: f64| (q * step as f64) as u64;
    Percentiles {
        count: 0,
        min: 0,
        p50: at(0.5),
        p99: at(0.99),
        p999: at(0.999),
        max: step,
        mean: step as f64 / 2.0,
    }
}

/// The floor of sensor to actuation: what the controller itself spends (its compute) plus
/// what any transport costs (the raw round trip), added percentile by percentile.
fn sum_floor(a: &Percentiles, b: &Percentiles) -> Percentiles {
    Percentiles {
        count: a.count.min(b.count),
        min: a.min + b.min,
        p50: a.p50 + b.p50,
        p99: a.p99 + b.p99,
        p999: a.p999 + b.p999,
        max: a.max + b.max,
        mean: a.mean + b.mean,
    }
}

fn us(ns: u64) -> String {
    format!("{:.1}", ns as f64 / 1e3)
}

/// One row of the comparison: a bench figure and its floor.
struct Row {
    key: &'static str,
    label: &'static str,
    bench: Percentiles,
    reference_key: &'static str,
    reference: Option<Percentiles>,
}

/// The comparison of one `msr-hil latency` invocation.
pub struct Report {
    json: Value,
    rows: Vec<Row>,
    bench_only: Vec<(&'static str, &'static str, Percentiles)>,
    warnings: Vec<String>,
    plots: Vec<(&'static str, Histogram)>,
    legend: Vec<String>,
    verdict: String,
    readiness: crate::machine::readiness::Readiness,
    page_faults: crate::analysis::LoopPageFaults,
}

/// What the table's columns and rows mean, at `rate_hz`: one line each, printed beside
/// the table.
pub fn legend(rate_hz: f64) -> Vec<String> {
    let (period_s, plant_period_s) = periods_for_rate(rate_hz);
    // The realtime plant wakes every min(plant period, T/4) and takes commands then.
    let wake_us = plant_period_s.min(period_s / 4.0) * 1e6;
    vec![
        "p50, p99, p99.9, max: percentiles of the bench's measurement; reference: the floor \
         the box itself sets for it, measured alone (or derived), in the same units"
            .into(),
        "×p50, ×p99: the bench's percentile divided by the reference's (1.0: the bench adds \
         nothing to what the box costs; 2.0: it takes twice the floor)"
            .into(),
        "wake lateness: how late the controller wakes for its deadline; reference \
         cyclictest at the same period, priority and core"
            .into(),
        "sample age at read: how old the sample a read gets is; reference the spacing of the \
         plant's window entries (a read gets the entry at or before its instant)"
            .into(),
        "sensor to actuation: from the sample's instant to the plant applying the torque \
         computed from it; reference the controller's compute plus a raw iceoryx2 round trip"
            .into(),
        format!(
            "command IPC (sent→pickup): from the controller's send to the plant taking the \
             command off its queue, which it does when it wakes, every {wake_us:.0} µs at \
             this rate: mostly the wait for that wake, not transport; its reference is a \
             one-way transfer to a receiver that waits for it, so a large ×p50 here is \
             expected and harmless (sensor to actuation is what the loop feels)"
        ),
        "compute, period jitter: the bench's own, no reference (compute: from the read to \
         the end of the cycle, the law, the command's send and the telemetry, so it can \
         exceed sensor to actuation, which ends at the command's send stamp; period \
         jitter: how far each period is from nominal)"
            .into(),
    ]
}

/// The verdict of a single-rate run: whether the box sustained `rate_hz` (every cycle
/// ran, no overrun, no safe stop, no failure), and if not, why.
pub fn verdict(b: &BenchLatency) -> (bool, String) {
    let s = &b.summary;
    let expected = (s.planned_duration_s * b.rate_hz).round() as u64;
    let mut why = Vec::new();
    if s.cycles + 1 < expected {
        why.push(format!("{} of {expected} cycles ran", s.cycles));
    }
    if s.deadline_misses > 0 {
        why.push(format!("{} deadline overruns", s.deadline_misses));
    }
    if let Some(stop) = &s.safe_stop {
        why.push(format!("safe stop ({stop})"));
    }
    if !b.failures.is_empty() {
        why.push(format!("failures: {}", b.failures.join("; ")));
    }
    if why.is_empty() {
        (
            true,
            format!(
                "verdict: this box SUSTAINED {} Hz for {} s (every cycle ran, no deadline \
                 overrun, no safe stop)",
                b.rate_hz, s.planned_duration_s
            ),
        )
    } else {
        (
            false,
            format!(
                "verdict: this box did NOT sustain {} Hz: {}; `msr-hil latency --sweep` finds \
                 the highest rate it sustains, `msr-hil doctor` what it lacks",
                b.rate_hz,
                why.join(", ")
            ),
        )
    }
}

/// The report's warnings: the bench run's real-time warnings, the command's own
/// `failures`, and why a reference (cyclictest, the ping-pong) was not measured.
fn report_warnings(
    b: &BenchLatency,
    cyc: &Result<Cyclictest, CyclictestError>,
    pp: &anyhow::Result<PingPong>,
    failures: &[String],
) -> Vec<String> {
    let mut warnings = rt_warnings(b);
    warnings.extend(failures.iter().cloned());
    if let Err(e) = cyc {
        warnings.push(format!("OS reference: {e}"));
    }
    if let Err(e) = pp {
        warnings.push(format!(
            "IPC reference: {}",
            msr_shared::errors::chain_text(e.as_ref())
        ));
    }
    warnings
}

/// The table's rows: each bench measurement beside the floor the box sets for it (none
/// where that reference was not measured).
fn comparison_rows(
    rate_hz: f64,
    b: &BenchLatency,
    cyc_ok: Option<&Cyclictest>,
    pp_ok: Option<&PingPong>,
) -> Vec<Row> {
    vec![
        Row {
            key: "wake_lateness",
            label: "wake lateness",
            bench: b.wake_lateness.percentiles(),
            reference_key: "cyclictest",
            reference: cyc_ok.map(|c| c.hist.percentiles()),
        },
        Row {
            key: "sample_age",
            label: "sample age at read",
            bench: b.sample_age.percentiles(),
            reference_key: "window_entry_spacing",
            reference: Some(spacing_floor(rate_hz)),
        },
        Row {
            key: "sensor_to_actuation",
            label: "sensor to actuation",
            bench: b.sensor_to_actuation.percentiles(),
            reference_key: "compute+ping_pong_round_trip",
            reference: pp_ok
                .map(|p| sum_floor(&b.compute.percentiles(), &p.round_trip.percentiles())),
        },
        Row {
            key: "command_ipc",
            label: "command IPC (sent→pickup)",
            bench: b.command_ipc.percentiles(),
            reference_key: "ping_pong_command_one_way",
            reference: pp_ok.map(|p| p.command_one_way.percentiles()),
        },
    ]
}

/// The table's rows without a reference: (key, label, percentiles).
fn bench_only_rows(b: &BenchLatency) -> Vec<(&'static str, &'static str, Percentiles)> {
    vec![
        ("compute", "compute", b.compute.percentiles()),
        (
            "period_jitter",
            "period jitter",
            b.period_jitter.percentiles(),
        ),
    ]
}

/// The histograms of `latency.png`, top to bottom, with their titles (the references'
/// where they were measured).
fn plots(
    b: &BenchLatency,
    cyc_ok: Option<&Cyclictest>,
    pp_ok: Option<&PingPong>,
) -> Vec<(&'static str, Histogram)> {
    let mut plots: Vec<(&'static str, Histogram)> = vec![(
        "bench wake lateness (actual wake − deadline)",
        b.wake_lateness.clone(),
    )];
    if let Some(c) = cyc_ok {
        plots.push((
            "cyclictest wake latency (same interval, priority, core)",
            c.hist.clone(),
        ));
    }
    plots.push((
        "bench sensor to actuation (sample to torque applied by the plant)",
        b.sensor_to_actuation.clone(),
    ));
    if let Some(p) = pp_ok {
        plots.push(("raw iceoryx2 ping-pong round trip", p.round_trip.clone()));
    }
    plots.push((
        "bench sample age at read (read instant − sample instant)",
        b.sample_age.clone(),
    ));
    plots.push((
        "bench command IPC (command sent to plant pickup)",
        b.command_ipc.clone(),
    ));
    plots
}

/// `latency.json`'s `comparison`: each row's bench and reference percentiles and their
/// ratios.
fn comparison_json(rows: &[Row]) -> Vec<Value> {
    rows.iter()
        .map(|r| {
            json!({
                "metric": r.key,
                "bench": r.bench,
                "reference": r.reference_key,
                "reference_ns": r.reference,
                "ratio_p50": r.reference.and_then(|x| ratio(r.bench.p50, x.p50)),
                "ratio_p99": r.reference.and_then(|x| ratio(r.bench.p99, x.p99)),
                "ratio_max": r.reference.and_then(|x| ratio(r.bench.max, x.max)),
            })
        })
        .collect()
}

/// `latency.json`'s `bench`: the run's counts and every measurement's percentiles.
fn bench_json(b: &BenchLatency) -> Value {
    let s = &b.summary;
    json!({
        "cycles": s.cycles,
        "overruns": s.deadline_misses,
        "timing": s.timing,
        "page_faults": s.page_faults,
        "safe_stop": s.safe_stop,
        "dropped_messages": s.dropped_messages,
        "wake_lateness": b.wake_lateness.percentiles(),
        "compute": b.compute.percentiles(),
        "sample_age": b.sample_age.percentiles(),
        "sensor_to_actuation": b.sensor_to_actuation.percentiles(),
        "sensor_ipc": b.sensor_ipc.percentiles(),
        "command_ipc": b.command_ipc.percentiles(),
        "period_jitter": b.period_jitter.percentiles(),
    })
}

/// `latency.json`'s `cyclictest`: the OS reference, or why it is missing.
fn cyclictest_json(cyc: &Result<Cyclictest, CyclictestError>) -> Value {
    match cyc {
        Ok(c) => json!({"available": true, "command": c.command, "total": c.total,
            "min_us": c.min_us, "avg_us": c.avg_us, "max_us": c.max_us,
            "overflows": c.overflows, "latency": c.hist.percentiles()}),
        Err(e) => json!({"available": false, "error": e.to_string()}),
    }
}

/// `latency.json`'s `ping_pong`: the IPC reference, or why it is missing.
fn ping_pong_json(pp: &anyhow::Result<PingPong>) -> Value {
    match pp {
        Ok(p) => json!({"available": true, "count": p.count,
            "round_trip": p.round_trip.percentiles(),
            "sensor_one_way": p.sensor_one_way.percentiles(),
            "command_one_way": p.command_one_way.percentiles()}),
        Err(e) => {
            json!({"available": false, "error": msr_shared::errors::chain_text(e.as_ref())})
        }
    }
}

impl Report {
    /// Puts the three measurements together; `failures` are the command's own, beside
    /// the bench run's (Ctrl-C).
    pub fn new(
        args: &LatencyArgs,
        rate_hz: f64,
        b: &BenchLatency,
        cyc: &Result<Cyclictest, CyclictestError>,
        pp: &anyhow::Result<PingPong>,
        failures: &[String],
        readiness: crate::machine::readiness::Readiness,
    ) -> Self {
        let warnings = report_warnings(b, cyc, pp, failures);
        let (cyc_ok, pp_ok) = (cyc.as_ref().ok(), pp.as_ref().ok());
        let rows = comparison_rows(rate_hz, b, cyc_ok, pp_ok);
        let s = &b.summary;
        let (sustained, verdict) = verdict(b);
        let legend = legend(rate_hz);
        let json = json!({
            "machine": machine(),
            "verdict": {"sustained": sustained, "text": verdict},
            "legend": legend,
            "box_readiness": {"line": readiness.line(), "worst": readiness.worst(),
                "checks": readiness},
            "rate_hz": rate_hz,
            "duration_s": args.duration_s,
            "run_dir": b.run_dir.display().to_string(),
            "warnings": warnings,
            "failures": b.failures.iter().chain(failures).collect::<Vec<_>>(),
            "rt": {"controller": b.rt_controller, "plant": b.rt_plant},
            "bench": bench_json(b),
            "cyclictest": cyclictest_json(cyc),
            "ping_pong": ping_pong_json(pp),
            "comparison": comparison_json(&rows),
            "units": "ns (percentile objects); ratios are bench / reference",
        });
        Report {
            page_faults: s.page_faults,
            json,
            rows,
            bench_only: bench_only_rows(b),
            warnings,
            plots: plots(b, cyc_ok, pp_ok),
            legend,
            verdict,
            readiness,
        }
    }

    /// `latency.md`: the verdict, the table with its legend, the warnings and how ready
    /// the box is (`msr-hil doctor`'s checks).
    pub fn markdown(&self) -> String {
        let mut o = format!("# Latency report\n\n**{}.**\n\n", capital(&self.verdict));
        o.push_str("```text\n");
        o.push_str(&self.table());
        o.push_str("\n```\n\nWhat the columns and rows mean:\n\n");
        for l in &self.legend {
            o.push_str(&format!("- {l}.\n"));
        }
        if !self.warnings.is_empty() {
            o.push_str("\n## Warnings\n\n");
            for w in &self.warnings {
                o.push_str(&format!("- {w}\n"));
            }
        }
        o.push_str("\n## How ready this box is for real time (`msr-hil doctor`)\n\n");
        o.push_str(&self.readiness.markdown());
        o
    }

    /// The table as text.
    pub fn table(&self) -> String {
        let mut t = String::new();
        t.push_str(&format!(
            "{:<27} {:>9} {:>9} {:>9} {:>9} | {:<26} {:>8} {:>8} {:>8} | {:>7} {:>7}\n",
            "bench (µs)",
            "p50",
            "p99",
            "p99.9",
            "max",
            "reference (µs)",
            "p50",
            "p99",
            "max",
            "×p50",
            "×p99"
        ));
        for r in &self.rows {
            let b = &r.bench;
            t.push_str(&format!(
                "{:<27} {:>9} {:>9} {:>9} {:>9} | ",
                r.label,
                us(b.p50),
                us(b.p99),
                us(b.p999),
                us(b.max)
            ));
            match r.reference {
                Some(x) => t.push_str(&format!(
                    "{:<26} {:>8} {:>8} {:>8} | {:>7} {:>7}\n",
                    r.reference_key,
                    us(x.p50),
                    us(x.p99),
                    us(x.max),
                    ratio(b.p50, x.p50).map_or("-".into(), |v| format!("{v:.1}")),
                    ratio(b.p99, x.p99).map_or("-".into(), |v| format!("{v:.1}")),
                )),
                None => t.push_str(&format!("{:<26} (not measured)\n", r.reference_key)),
            }
        }
        for (_, label, b) in &self.bench_only {
            t.push_str(&format!(
                "{:<27} {:>9} {:>9} {:>9} {:>9} |\n",
                label,
                us(b.p50),
                us(b.p99),
                us(b.p999),
                us(b.max)
            ));
        }
        let bench = &self.json["bench"];
        let tc = &bench["timing"];
        t.push_str(&format!(
            "{:<27} {} (after start-up; the goal is 0)\n",
            "page faults in the loops",
            self.page_faults.text()
        ));
        t.push_str(&format!(
            "cycles {}, deadline overruns {}; sensor to actuation from {} of {} commands; \
             {} late commands, {} late reads, {} old-window reads",
            bench["cycles"],
            bench["overruns"],
            tc["commands_applied"],
            tc["commands_sent"],
            tc["late_commands"],
            tc["late_reads"],
            tc["old_window_reads"]
        ));
        t
    }

    /// Prints warnings, the table, what its columns mean, the box's line and the verdict
    /// (last, where it is seen).
    pub fn print(&self) {
        for w in &self.warnings {
            println!("WARNING: {w}");
        }
        println!("{}", self.table());
        for l in &self.legend {
            println!("  {l}");
        }
        println!("box (msr-hil doctor): {}", self.readiness.line());
        println!("{}", self.verdict);
    }

    /// Writes `latency.json`, `latency.md` and `latency.png` into `out`; returns the JSON.
    pub fn write(&self, out: &Path) -> anyhow::Result<Value> {
        let path = out.join(JSON_FILE);
        let mut text = serde_json::to_string_pretty(&self.json)?;
        text.push('\n');
        std::fs::write(&path, text).with_context(|| format!("cannot write {}", path.display()))?;
        let md = out.join(MD_FILE);
        std::fs::write(&md, self.markdown())
            .with_context(|| format!("cannot write {}", md.display()))?;
        let png = out.join(PNG_FILE);
        draw_png(&png, &self.plots)?;
        println!(
            "wrote {}, {} and {}",
            path.display(),
            md.display(),
            png.display()
        );
        Ok(self.json.clone())
    }
}

/// `text` with its first letter upper case.
fn capital(text: &str) -> String {
    let mut c = text.chars();
    c.next()
        .map(|f| f.to_uppercase().chain(c).collect())
        .unwrap_or_default()
}

/// Draws the histograms stacked, log-log, into `path`.
pub fn draw_png(path: &Path, plots: &[(&str, Histogram)]) -> anyhow::Result<()> {
    register_font()?;
    let colors = [BLUE, PURPLE, GREEN, ORANGE, RED, BLUE];
    let series: Vec<(&str, &Histogram, RGBColor)> = plots
        .iter()
        .zip(colors.iter().cycle())
        .map(|((n, h), c)| (*n, h, *c))
        .collect();
    let height = 220 * series.len().max(1) as u32 + 80;
    let draw = || -> DrawResult {
        let root = GlyphText(BitMapBackend::new(path, (1300, height))).into_drawing_area();
        root.fill(&WHITE).map_err(|e| e.to_string())?;
        let body = root
            .titled("msr-hil latency: bench vs OS and IPC floors", (FONT, 28))
            .map_err(|e| e.to_string())?;
        draw_histogram_stack(&body, &series)?;
        root.present().map_err(|e| e.to_string())
    };
    draw().map_err(|m| anyhow::anyhow!("cannot draw {}: {m}", path.display()))
}

/// One rate of the sweep.
pub struct SweepRow {
    rate_hz: f64,
    json: Value,
    sustained: bool,
}

impl SweepRow {
    /// The row of a completed bench run: sustained when it ran every cycle without an
    /// overrun, a safe stop or a failure.
    pub fn of(b: &BenchLatency, warnings: Vec<String>) -> Self {
        let s = &b.summary;
        let expected = (s.planned_duration_s * b.rate_hz).round() as u64;
        let (sustained, _) = verdict(b);
        SweepRow {
            rate_hz: b.rate_hz,
            sustained,
            json: json!({
                "rate_hz": b.rate_hz,
                "cycles": s.cycles,
                "expected_cycles": expected,
                "overruns": s.deadline_misses,
                "timing": s.timing,
                "safe_stop": s.safe_stop,
                "failures": b.failures,
                "sustained": sustained,
                "wake_lateness": b.wake_lateness.percentiles(),
                "compute": b.compute.percentiles(),
                "sensor_to_actuation": b.sensor_to_actuation.percentiles(),
                "period_jitter": b.period_jitter.percentiles(),
                "warnings": warnings,
                "run_dir": b.run_dir.display().to_string(),
            }),
        }
    }

    /// The row in a few words, for the progress line: rate, overruns, wake p99, verdict.
    pub fn brief(&self) -> String {
        let j = &self.json;
        if let Some(e) = j["error"].as_str() {
            return format!("{} Hz FAILED: {e}", self.rate_hz);
        }
        let wake = j["wake_lateness"]["p99"].as_u64().map_or("-".into(), us);
        format!(
            "{} Hz: {} cycles, {} overruns, wake p99 {wake}, {}",
            self.rate_hz,
            j["cycles"],
            j["overruns"],
            if self.sustained {
                "sustained"
            } else {
                "not sustained"
            }
        )
    }

    /// The row of a rate whose run could not be made.
    pub fn failed(rate_hz: f64, error: String) -> Self {
        SweepRow {
            rate_hz,
            sustained: false,
            json: json!({"rate_hz": rate_hz, "sustained": false, "error": error}),
        }
    }
}

/// The sweep's outputs.
pub struct SweepReport {
    json: Value,
    rows: Vec<SweepRow>,
    readiness: crate::machine::readiness::Readiness,
}

impl SweepReport {
    /// Puts the rows together; `failures` say what stopped the sweep early (Ctrl-C).
    pub fn new(
        args: &LatencyArgs,
        rows: Vec<SweepRow>,
        failures: Vec<String>,
        readiness: crate::machine::readiness::Readiness,
    ) -> Self {
        // The highest rate such that it and every lower rate ran clean.
        let mut best = None;
        for r in &rows {
            if r.sustained {
                best = Some(r.rate_hz);
            } else {
                break;
            }
        }
        let json = json!({
            "machine": machine(),
            "duration_s": args.duration_s,
            "sweep": rows.iter().map(|r| r.json.clone()).collect::<Vec<_>>(),
            "highest_rate_without_overruns_hz": best,
            "failures": failures,
            "box_readiness": {"line": readiness.line(), "worst": readiness.worst(),
                "checks": readiness},
            "units": "ns (percentile objects)",
        });
        SweepReport {
            json,
            rows,
            readiness,
        }
    }

    /// Prints the sweep table.
    pub fn print(&self) {
        println!(
            "{:>8} {:>9} {:>9} {:>10} {:>10} {:>10}  verdict",
            "rate Hz", "cycles", "overruns", "wake p99", "wake max", "s→a p99"
        );
        for r in &self.rows {
            let j = &r.json;
            let p = |k: &str, q: &str| j[k][q].as_u64().map_or("-".into(), us);
            println!(
                "{:>8} {:>9} {:>9} {:>10} {:>10} {:>10}  {}",
                r.rate_hz,
                j["cycles"],
                j["overruns"],
                p("wake_lateness", "p99"),
                p("wake_lateness", "max"),
                p("sensor_to_actuation", "p99"),
                if r.sustained {
                    "sustained".to_string()
                } else {
                    j["error"]
                        .as_str()
                        .map(|e| format!("FAILED: {e}"))
                        .unwrap_or_else(|| "not sustained".into())
                }
            );
        }
        match self.json["highest_rate_without_overruns_hz"].as_f64() {
            Some(r) => println!("highest rate without overruns: {r} Hz"),
            None => println!("no rate ran without overruns"),
        }
        println!("box (msr-hil doctor): {}", self.readiness.line());
    }

    /// Writes `latency.json`; returns it.
    pub fn write(&self, out: &Path) -> anyhow::Result<Value> {
        let path = out.join(JSON_FILE);
        let mut text = serde_json::to_string_pretty(&self.json)?;
        text.push('\n');
        std::fs::write(&path, text).with_context(|| format!("cannot write {}", path.display()))?;
        println!("wrote {}", path.display());
        Ok(self.json.clone())
    }
}
