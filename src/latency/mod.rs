//! `msr-hil latency`: the bench measures its own timing, side by side with the OS floor
//! (cyclictest) and the raw IPC floor (an iceoryx2 ping-pong with the bench's types).
//!
//! One invocation runs, one after the other so they do not disturb each other:
//!
//! 1. the bench in realtime (`bench::run::run`) at `--rate` for `--duration`, with the
//!    scenario's priorities and affinity; every latency is computed from the stamps in
//!    the recorded `run.mcap` (see [`crate::analysis::LatencySummary`]);
//! 2. cyclictest on the controller's interval, priority and core ([`cyclictest`]);
//! 3. the ping-pong ([`pingpong`]).
//!
//! It prints one table, writes `latency.json` and `latency.png` (log-scale histograms).
//! Ctrl-C (SIGINT or SIGTERM) stops the whole command: the phase that runs is stopped,
//! the ones after it do not start, the table and `latency.json` say what was not
//! measured and why, and the command fails (exit 1); its children (the bench's processes,
//! cyclictest, the ping-pong peer) end with it, however it ends.
//! The one-way bench IPC figures (sensor: frame sent → controller read; command: command
//! sent → plant pickup) include, in realtime, the wait for the reader's next wake; the
//! ping-pong gives the pure transport. `--sweep` runs the bench at 1, 2, 5, 10 and 20 kHz
//! and reports the highest rate without a deadline overrun.

pub mod cyclictest;
pub mod pingpong;
pub mod report;
pub mod versus;

use crate::analysis::summary::Summary;
use crate::bench::run::{RunArgs, out_folder, run};
use anyhow::{Context, bail};
use msr_shared::Scenario;
use msr_shared::config::TimeMode;
use msr_shared::histogram::Histogram;
use msr_shared::seconds::Seconds;
use serde_json::Value;
use std::path::{Path, PathBuf};
use std::sync::atomic::{AtomicBool, Ordering};

/// Rates of `--sweep`, Hz.
pub const SWEEP_RATES_HZ: [f64; 5] = [1_000.0, 2_000.0, 5_000.0, 10_000.0, 20_000.0];
/// Largest realtime plant wake-up period, s: the plant publishes at least this often, and
/// at least once per control period.
pub const MAX_PLANT_PERIOD_S: f64 = 0.25e-3;
/// Round trips of the ping-pong.
pub const PINGS: u64 = 20_000;
/// The failure an interrupted `msr-hil latency` reports (in `latency.json`'s `failures`).
pub const INTERRUPTED: &str =
    "interrupted by Ctrl-C: the measurement did not run to its end (what was not measured says so)";
/// Most round trips `--pings` asks for.
pub const MAX_PINGS: u64 = 100_000_000;
/// `--duration`: each bench run and cyclictest, up to an hour.
pub const DURATION: Seconds = Seconds::positive(3600.0);

/// Options of `msr-hil latency`.
#[derive(Debug, Clone)]
pub struct LatencyArgs {
    /// Scenario (built-in name or file).
    pub scenario: String,
    /// Seconds per bench run (and of cyclictest).
    pub duration_s: f64,
    /// Control rate, Hz (None: the scenario's).
    pub rate_hz: Option<f64>,
    /// Run the rate sweep instead of the single comparison.
    pub sweep: bool,
    /// Output folder (`None`: a new `runs/<UTC timestamp>-latency[-N]`, see
    /// [`crate::bench::run::out_folder`]). Refused if it already holds files, unless
    /// [`Self::force`].
    pub out: Option<PathBuf>,
    /// Write into `out` even when it already holds files (an earlier measurement's are
    /// replaced).
    pub force: bool,
    /// Ping-pong round trips.
    pub pings: u64,
    /// Measure the networked loop: the controller behind a Zenoh endpoint (see
    /// `msr-hil run --remote-controller`), beside a raw Zenoh ping-pong over the same link.
    pub remote: Option<crate::bench::run::Remote>,
    /// A controller of the user's to time beside ours (`--controller CMD`, see
    /// [`versus`]).
    pub controller: Option<String>,
}

/// The latencies of one bench run.
#[derive(Debug, Clone)]
pub struct BenchLatency {
    /// The run folder.
    pub run_dir: PathBuf,
    /// Control rate, Hz.
    pub rate_hz: f64,
    /// The run summary.
    pub summary: Summary,
    /// Histograms from the recorded stamps.
    pub wake_lateness: Histogram,
    /// Compute time.
    pub compute: Histogram,
    /// Sample age at read.
    pub sample_age: Histogram,
    /// Sensor sample → command applied by the plant.
    pub sensor_to_actuation: Histogram,
    /// Frame sent → controller read.
    pub sensor_ipc: Histogram,
    /// Command sent → plant pickup.
    pub command_ipc: Histogram,
    /// |period − nominal|.
    pub period_jitter: Histogram,
    /// The controller's and the plant's RT reports (the `rt` objects of their start
    /// events), Null when absent.
    pub rt_controller: Value,
    /// See `rt_controller`.
    pub rt_plant: Value,
    /// What went wrong in the run (it still finalised its files).
    pub failures: Vec<String>,
}

/// The period and plant wake-up period of a control rate, s.
pub fn periods_for_rate(rate_hz: f64) -> (f64, f64) {
    let t = 1.0 / rate_hz;
    (t, t.min(MAX_PLANT_PERIOD_S))
}

/// The `rt` report a process put in its events: a `start` event with an `rt` object, or
/// an `rt` event of its own (the controller always sends one; the plant daemon when the
/// report does not fit its start event).
pub fn rt_of(events: &[Value], source: &str) -> Value {
    events
        .iter()
        .filter(|e| e.get("source").and_then(Value::as_str) == Some(source))
        .find_map(|e| match e.get("kind").and_then(Value::as_str) {
            Some("start") => e.get("rt").filter(|r| r.is_object()).cloned(),
            Some("rt") => Some(e.clone()),
            _ => None,
        })
        .unwrap_or(Value::Null)
}

/// Refuses a control rate the bench cannot be asked for.
fn check_rate(rate_hz: f64) -> anyhow::Result<()> {
    if !(rate_hz.is_finite() && (10.0..=20_000.0).contains(&rate_hz)) {
        bail!("invalid value for `--rate`: {rate_hz}; allowed: 10 to 20000 Hz");
    }
    Ok(())
}

/// Runs the bench once in realtime at `rate_hz` for `duration_s` into `dir` (which may
/// hold an earlier run only with `force`), with our controller or `controller` (a
/// command, as `msr-hil run --controller`).
#[allow(clippy::too_many_arguments)]
pub fn bench_run(
    scenario: &str,
    rate_hz: f64,
    duration_s: f64,
    dir: &Path,
    force: bool,
    remote: Option<&crate::bench::run::Remote>,
    controller: Option<&str>,
    interrupt: &AtomicBool,
) -> anyhow::Result<BenchLatency> {
    check_rate(rate_hz)?;
    std::fs::create_dir_all(dir).with_context(|| format!("cannot create {}", dir.display()))?;
    let (period, plant_period) = periods_for_rate(rate_hz);
    let overrides = dir.join("rate.toml");
    std::fs::write(
        &overrides,
        format!("[timing]\ncontrol_period_s = {period:e}\nplant_period_s = {plant_period:e}\n"),
    )
    .with_context(|| format!("cannot write {}", overrides.display()))?;
    let args = RunArgs {
        scenario: msr_shared::scenario_args::ScenarioArgs::of(
            scenario,
            Some(overrides),
            Some(TimeMode::Realtime),
        ),
        duration: Some(duration_s),
        out: Some(dir.to_path_buf()),
        force,
        remote: remote.cloned(),
        controller_cmd: controller.map(str::to_string),
        ..Default::default()
    };
    let outcome = run(&args, interrupt)?;
    let mcap = dir.join("run.mcap");
    let data = crate::analysis::analyse_file(&mcap)
        .with_context(|| format!("cannot read {}", mcap.display()))?;
    let summary = match outcome.summary {
        Some(s) => s,
        None => Summary::from_analysis(&data).with_context(|| {
            format!(
                "the run in {} gave no summary: {:?}",
                dir.display(),
                outcome.failures
            )
        })?,
    };
    let l = data.latencies.clone();
    Ok(BenchLatency {
        run_dir: dir.to_path_buf(),
        rate_hz,
        summary,
        wake_lateness: l.wake_lateness,
        compute: l.compute,
        sample_age: l.sample_age,
        sensor_to_actuation: l.sensor_to_command,
        sensor_ipc: l.sensor_transport,
        command_ipc: l.command_transport,
        period_jitter: l.period_jitter,
        rt_controller: data.rt_report("controller"),
        rt_plant: data.rt_report("plant-daemon"),
        failures: outcome.failures,
    })
}

/// Plain warnings about the timing conditions: non-PREEMPT_RT kernel, no SCHED_FIFO.
pub fn rt_warnings(b: &BenchLatency) -> Vec<String> {
    let mut w = Vec::new();
    let (kernel, preempt_rt) = msr_shared::rt::kernel_info();
    if !preempt_rt {
        w.push(format!(
            "the kernel {kernel} is NOT PREEMPT_RT: wake-up latency has ms-scale outliers"
        ));
    }
    for (name, rt) in [
        ("controller", &b.rt_controller),
        ("plant-daemon", &b.rt_plant),
    ] {
        if rt.is_null() {
            w.push(format!("{name}: no RT report in run.mcap"));
            continue;
        }
        match rt.get("fifo_priority").and_then(Value::as_u64) {
            Some(p) => {
                if rt.get("cpu").is_none_or(Value::is_null) {
                    w.push(format!("{name}: SCHED_FIFO {p} but not pinned to a CPU"));
                }
            }
            None => {
                let why = rt
                    .get("fifo_error")
                    .and_then(Value::as_str)
                    .unwrap_or("not asked for");
                w.push(format!("{name} did NOT get SCHED_FIFO ({why})"));
            }
        }
    }
    for f in &b.failures {
        w.push(format!("bench run: {f}"));
    }
    w
}

/// Runs `msr-hil latency` (the comparison, or the sweep) and writes its outputs into the
/// folder that [`crate::bench::run::out_folder`] chooses, as `msr-hil run` does.
pub fn run_latency(args: &LatencyArgs, interrupt: &AtomicBool) -> anyhow::Result<Value> {
    DURATION.check("--duration", args.duration_s)?;
    if !(1..=MAX_PINGS).contains(&args.pings) {
        bail!(
            "invalid value for `--pings`: {}; allowed: 1 to {MAX_PINGS} round trips",
            args.pings
        );
    }
    if let (true, Some(r)) = (args.sweep, args.rate_hz) {
        bail!(
            "`--sweep` runs its own rates (1, 2, 5, 10 and 20 kHz) and takes no `--rate` (got \
             {r}); allowed: `--sweep` alone, or `--rate HZ` without `--sweep` for one rate"
        );
    }
    let sc = Scenario::resolve(&args.scenario)?;
    let rate = args.rate_hz.unwrap_or(sc.timing.control_rate_hz());
    if !args.sweep {
        check_rate(rate)?;
    }
    if args.sweep && args.remote.is_some() {
        bail!(
            "`--sweep` runs the local bench only; allowed: `--remote-controller ENDPOINT` without `--sweep`"
        );
    }
    if let Some(r) = &args.remote
        && r.endpoint == crate::bench::remote::LOOPBACK
    {
        bail!(
            "`--remote-controller loopback` is for `msr-hil run`; allowed here: --remote-controller tls/HOST:PORT, a controller-side bridge that answers the raw ping-pong before its run"
        );
    }
    if let Some(cmd) = &args.controller {
        crate::bench::external::check(cmd)?;
        if args.sweep || args.remote.is_some() {
            bail!(
                "`--controller` times a controller of yours beside ours at one rate on this box; allowed: `--controller CMD` without `--sweep` and `--remote-controller`"
            );
        }
    }
    if let Some(r) = &args.remote {
        crate::bench::remote::check_endpoint(&r.endpoint)?;
        crate::bench::remote::check_link(&r.link)?;
    }
    // Only now that the command line is known to be good, so a refused one leaves nothing.
    let made = args.out.as_ref().is_none_or(|d| !d.exists());
    let out = out_folder(args.out.as_deref(), "latency", None, args.force)?;
    println!("latency: output folder {}", out.display());
    let readiness = crate::doctor::Readiness::of_this_box(&crate::doctor::RtTargets::of(&sc.rt));
    if args.sweep {
        return sweep(args, &out, interrupt, readiness);
    }
    // The raw Zenoh ping-pong first: the controller-side bridge answers it while it waits
    // for the run (it ends with its controller).
    let network = match args.remote.as_ref().map(|r| network_ping(r, args.pings)) {
        Some(Ok(rtt)) => Some(rtt),
        Some(Err(e)) => {
            // Nothing was measured: a folder made for it goes (only if it is empty).
            if made {
                let _ = std::fs::remove_dir(&out);
            }
            return Err(e);
        }
        None => None,
    };
    println!(
        "latency: bench in realtime at {rate} Hz for {} s ...",
        args.duration_s
    );
    let bench = bench_run(
        &args.scenario,
        rate,
        args.duration_s,
        &out.join("bench"),
        args.force,
        args.remote.as_ref(),
        None,
        interrupt,
    )?;
    let interrupted = || interrupt.load(Ordering::Relaxed);
    // A controller of the user's: timed right after ours, in the same session.
    let theirs = match &args.controller {
        Some(cmd) if !interrupted() => {
            println!(
                "latency: {cmd} in realtime at {rate} Hz for {} s ...",
                args.duration_s
            );
            Some(bench_run(
                &args.scenario,
                rate,
                args.duration_s,
                &out.join(versus::THEIRS_DIR),
                args.force,
                None,
                Some(cmd),
                interrupt,
            )?)
        }
        _ => None,
    };
    let interval_us = (1e6 / rate).round() as u64;
    let cfg = &sc.rt.controller;
    let cargs = cyclictest::args(args.duration_s, interval_us, cfg.priority, cfg.cpu);
    let cyc = if interrupted() {
        Err(cyclictest::CyclictestError::Interrupted)
    } else {
        println!("latency: cyclictest {} ...", cargs.join(" "));
        cyclictest::run(&cargs, &out, interrupt)
    };
    let pp = if interrupted() {
        Err(anyhow::anyhow!(
            "interrupted by Ctrl-C before it ran; not measured"
        ))
    } else {
        println!(
            "latency: iceoryx2 ping-pong, {} round trips ...",
            args.pings
        );
        pingpong::measure(
            args.pings,
            &out.join("ping-pong-peer.log"),
            &sc.rt.plant,
            &sc.rt.controller,
        )
        .context("the raw iceoryx2 ping-pong failed")
    };
    let failures: Vec<String> = if interrupted() {
        vec![INTERRUPTED.to_string()]
    } else {
        Vec::new()
    };
    let rep = report::Report::new(args, rate, &bench, &cyc, &pp, &failures, readiness);
    rep.print();
    let mut v = rep.write(&out)?;
    if let (Some(t), Some(cmd)) = (&theirs, &args.controller) {
        v = versus::add(v, &out, &bench, t, cmd, &cyc)?;
    }
    match network {
        Some(rtt) => add_network(v, &out, &bench, &rtt),
        None => Ok(v),
    }
}

/// The raw Zenoh ping-pong of `--remote-controller`: round trips, ns.
#[cfg(feature = "remote")]
fn network_ping(r: &crate::bench::run::Remote, pings: u64) -> anyhow::Result<Histogram> {
    if r.listen {
        bail!(
            "`msr-hil latency --remote-controller` connects to the controller side (its ping-pong too); `--remote-listen` is for `msr-hil run`"
        );
    }
    println!(
        "latency: Zenoh ping-pong with the controller-side bridge on {}, {pings} round trips ...",
        r.endpoint
    );
    let security = crate::bridge::security::Security::choose(
        std::slice::from_ref(&r.endpoint),
        r.tls.as_deref(),
        r.insecure,
        crate::bridge::Side::Plant,
        crate::bench::remote::REMOTE_FLAGS,
    )?;
    crate::bridge::ping_pong(&r.endpoint, &r.link, &security, pings, r.timeout_s)
        .context("the raw Zenoh ping-pong failed")
}

#[cfg(not(feature = "remote"))]
fn network_ping(_: &crate::bench::run::Remote, _: u64) -> anyhow::Result<Histogram> {
    bail!("--remote-controller: this msr-hil was built without the `remote` feature (Zenoh)")
}

/// Adds the networked loop's figures to latency.json (`network`) and prints them: the
/// bench's sample age and sensor to actuation are in the table already (measured the same
/// way as locally); here the raw Zenoh round trip and the bridges' one-way times.
fn add_network(
    mut v: Value,
    out: &Path,
    bench: &BenchLatency,
    rtt: &Histogram,
) -> anyhow::Result<Value> {
    let us = |ns: u64| ns as f64 / 1e3;
    let p = rtt.percentiles();
    let bridge_file = bench.run_dir.join(crate::bench::run::BRIDGE_FILE);
    let bridge: Value = std::fs::read_to_string(&bridge_file)
        .ok()
        .and_then(|t| serde_json::from_str(&t).ok())
        .unwrap_or(Value::Null);
    println!(
        "network (Zenoh over the link): ping-pong round trip p50 {:.1} µs, p99 {:.1} µs, max {:.1} µs ({} round trips; one way ~ half)",
        us(p.p50),
        us(p.p99),
        us(p.max),
        p.count
    );
    for leaf in ["command", "controller-telemetry"] {
        if let Some(o) = bridge["streams"][leaf]["one_way_ns"].as_object() {
            let g = |k: &str| o.get(k).and_then(Value::as_u64).unwrap_or(0);
            println!(
                "network: {leaf} through both bridges (controller's send stamp to the plant-side publish, one clock): p50 {:.1} µs, p99 {:.1} µs, max {:.1} µs",
                us(g("p50")),
                us(g("p99")),
                us(g("max"))
            );
        }
    }
    v["network"] = serde_json::json!({
        "zenoh_round_trip_ns": p,
        "bridge": bridge,
    });
    let path = out.join("latency.json");
    std::fs::write(&path, serde_json::to_string_pretty(&v)? + "\n")
        .with_context(|| format!("cannot write {}", path.display()))?;
    Ok(v)
}

fn sweep(
    args: &LatencyArgs,
    out: &Path,
    interrupt: &AtomicBool,
    readiness: crate::doctor::Readiness,
) -> anyhow::Result<Value> {
    let mut rows = Vec::new();
    let steps = crate::bench::progress::Steps::new(SWEEP_RATES_HZ.len(), "rates");
    for rate in SWEEP_RATES_HZ {
        if interrupt.load(std::sync::atomic::Ordering::Relaxed) {
            break;
        }
        steps.start(&format!("{rate} Hz"));
        steps.suspend(|| println!("latency sweep: {rate} Hz for {} s ...", args.duration_s));
        let dir = out.join(format!("sweep-{}hz", rate as u64));
        let row = match bench_run(
            &args.scenario,
            rate,
            args.duration_s,
            &dir,
            args.force,
            None,
            None,
            interrupt,
        ) {
            Ok(b) => report::SweepRow::of(&b, rt_warnings(&b)),
            Err(e) => report::SweepRow::failed(rate, msr_shared::errors::chain_text(e.as_ref())),
        };
        steps.done(&row.brief());
        rows.push(row);
    }
    steps.finish();
    let mut failures = Vec::new();
    if interrupt.load(Ordering::Relaxed) {
        println!("latency sweep: {INTERRUPTED}");
        failures.push(format!(
            "{INTERRUPTED}: {} of {} rates measured",
            rows.len(),
            SWEEP_RATES_HZ.len()
        ));
    }
    let rep = report::SweepReport::new(args, rows, failures, readiness);
    rep.print();
    rep.write(out)
}

#[cfg(test)]
mod tests {
    use super::*;
    use serde_json::json;

    #[test]
    fn rt_reports_are_found_in_start_or_rt_events() {
        let events = vec![
            json!({"source": "plant-daemon", "kind": "start", "rt": {"fifo_priority": 70}}),
            json!({"source": "controller", "kind": "start", "law": "adaptive"}),
            json!({"source": "controller", "kind": "rt", "cpu": 1, "fifo_priority": 80}),
        ];
        let rt_of = |events: &[serde_json::Value], source: &str| {
            let run = crate::run_data::RunData {
                events: events.to_vec(),
                ..Default::default()
            };
            crate::analysis::Analysis::of_run(&run).rt_report(source)
        };
        assert_eq!(rt_of(&events, "plant-daemon")["fifo_priority"], 70);
        assert_eq!(rt_of(&events, "controller")["fifo_priority"], 80);
        assert!(rt_of(&events[..2], "controller").is_null());
    }

    #[test]
    fn plant_period_never_exceeds_the_control_period() {
        assert_eq!(periods_for_rate(2_000.0), (0.5e-3, 0.25e-3));
        let (t, p) = periods_for_rate(10_000.0);
        assert!((t - 1e-4).abs() < 1e-15 && p == t);
    }
}
