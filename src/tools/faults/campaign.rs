//! `msr-hil faults [--only NAME,...] [--shard K/N] [--jobs N] [--out DIR]`: the whole fault
//! catalogue, one short run each, and a table of what the system did (`faults.md`,
//! `faults.json`); `--merge DIR...` joins shards' tables (see [`super::shard`]).
//!
//! Sensor and amplifier faults run in lockstep (deterministic); link, process and timing
//! faults in realtime (they are about time). Faults that break a channel start 50 ms
//! after first contact (≈ 0.30 s), degradations ([`degradation`]) in steady contact at
//! 1.0 s, bench-side ones 0.35 s after the controller started; each lasts 1 s (stalls
//! 0.5 s, restart 0.1 s) in a 2.5 s run. The network outage runs realtime over a loopback
//! remote controller (`--remote-controller loopback`), 0.35 s after the first register
//! window for 0.2 s; its controller's stop, lost with the link, is read from the
//! controller's exit code and log in the run folder.
//!
//! Per run, from run.mcap alone: the activation (the first fault event), the detection
//! (the first safe-stop telemetry, plant watchdog trip or counted overrun at or after the
//! activation) and its latency, the response, the peak contact force from the activation
//! on, peak |em| (true em = xmd − xm) during the fault and after it, the safe-stop reason,
//! and whether the data are complete: run.mcap readable (after `recover` at worst) and
//! sequence gaps only where the fault makes them (dropped sensor frames; any topic under
//! a CPU hog, which can starve the recorder).

use super::row::Row;
use super::shard::{CampaignHeader, Shard};
use crate::machine::run::RunArgs;
use crate::recording::run_data::RunData;
use crate::tools::run;
use anyhow::Context;
use msr_shared::config::{DURATION_S, TimeMode};
use msr_shared::faults::{
    CATALOGUE, CampaignClass, CampaignStart, ExpectedGaps, FaultKind, FaultTarget,
};
use msr_shared::scenario_args::ScenarioArgs;
use msr_shared::seconds::VALUE_NAME;
use msr_shared::wire::{ControllerStatus, ControllerTelemetry, PlantTruth};
use std::path::{Path, PathBuf};
use std::sync::Mutex;
use std::sync::atomic::{AtomicBool, AtomicUsize, Ordering};
use std::time::Duration;

/// Arguments of `msr-hil faults`.
#[derive(Debug, Clone, clap::Args)]
pub struct CampaignCli {
    /// Run only these entries (fault kind names, comma-separated, e.g. lvdt-open,amp-trip).
    #[arg(long, value_delimiter = ',')]
    pub only: Vec<String>,
    /// Run one shard of the entries: the K-th of N (1 <= K <= N), every N-th entry from
    /// the K-th; merge the shards' folders with --merge.
    #[arg(long, value_name = "K/N")]
    pub shard: Option<Shard>,
    /// Lockstep entries run N at a time, each its own bench instance (the results are
    /// those of a sequential run: lockstep is deterministic); realtime entries always run
    /// one at a time, after them, with nothing of the campaign beside them.
    #[arg(long, default_value_t = 1, value_name = "N",
          value_parser = clap::value_parser!(u32).range(1..=64))]
    pub jobs: u32,
    /// Join the tables of these campaign folders (shards of one campaign) into one, in
    /// catalogue order, in --out; runs nothing. Exit 1 if an entry is in none of them.
    #[arg(long, num_args = 1.., value_name = "DIR",
          conflicts_with_all = ["only", "shard", "jobs", "rt", "duration"])]
    pub merge: Vec<PathBuf>,
    /// Output folder [default: a new runs/<UTC timestamp>-faults/ in the current directory,
    /// with -2, -3, ... appended if taken]. An existing folder that holds files is refused
    /// unless --force.
    #[arg(long)]
    pub out: Option<PathBuf>,
    /// Write into an --out folder that already holds files (replacing the runs in it).
    #[arg(long)]
    pub force: bool,
    /// Apply the scenario's RT settings in the children (default: --no-rt).
    #[arg(long)]
    pub rt: bool,
    /// Run length of each entry, s.
    #[arg(long, value_name = VALUE_NAME, default_value = "2.5", allow_negative_numbers = true,
          value_parser = DURATION_S)]
    pub duration: Duration,
    /// Run the campaign against CMD as the controller under test (see `msr-hil run
    /// --controller`); the network faults, whose link starts our controller at its far
    /// end, are left out.
    #[arg(long, value_name = "CMD", conflicts_with = "merge")]
    pub controller: Option<String>,
    /// Also write the campaign (or the merged one) as JUnit XML to FILE, for CI: one test
    /// case per entry, failed where the response is not the one expected of its kind,
    /// the run failed or its data are not complete; the row's figures as its output.
    #[arg(long, value_name = "FILE")]
    pub junit: Option<PathBuf>,
}

/// One entry of the campaign: a kind of the catalogue, run as its campaign class says.
#[derive(Debug, Clone)]
pub struct Entry {
    /// The fault.
    pub kind: FaultKind,
    /// The mode it runs in.
    pub mode: TimeMode,
    /// How the campaign runs it (from the catalogue).
    pub class: CampaignClass,
}

/// The mode a fault of `target` runs in: register faults in lockstep (deterministic),
/// link, timing and process faults in realtime (they are about time).
pub fn mode_of(target: FaultTarget) -> TimeMode {
    match target {
        FaultTarget::Registers => TimeMode::Lockstep,
        FaultTarget::Link | FaultTarget::Controller | FaultTarget::Bench | FaultTarget::Network => {
            TimeMode::Realtime
        }
    }
}

/// The catalogue as a campaign, in catalogue order.
pub fn entries() -> Vec<Entry> {
    CATALOGUE
        .iter()
        .map(|e| Entry {
            kind: e.kind,
            mode: mode_of(e.target),
            class: e.campaign,
        })
        .collect()
}

/// Faults that degrade rather than break: started in steady contact (see
/// [`CampaignStart::SteadyContact`]).
pub fn degradation(kind: FaultKind) -> bool {
    kind.info().campaign.start == CampaignStart::SteadyContact
}

/// The scenario overrides of an entry: its `[[faults]]` table.
pub fn overrides(e: &Entry) -> String {
    let start = match e.class.start {
        CampaignStart::BenchClock | CampaignStart::LinkClock => "0.35",
        CampaignStart::SteadyContact => "1.0",
        CampaignStart::AfterContact => "\"first-contact\"\ndelay_s = 0.05",
    };
    let mut s = format!(
        "[[faults]]\nkind = \"{}\"\nstart = {start}\n",
        e.kind.name()
    );
    if let Some(d) = e.class.duration_s {
        s.push_str(&format!("duration_s = {d}\n"));
    }
    if !e.class.params.is_empty() {
        s.push_str(e.class.params);
        s.push('\n');
    }
    if e.mode == TimeMode::Lockstep {
        s.push_str(&format!(
            "# lockstep: plant time stands still while the plant waits, so its watchdog guards\n\
             # the wall clock only; at the most allowed, a controller slowed by a busy box\n\
             # never trips it\n[devices]\nwatchdog_timeout_s = {LOCKSTEP_WATCHDOG_S:.1}\n"
        ));
    }
    s
}

/// The plant's command watchdog in a lockstep entry, s (the most `devices.watchdog_timeout_s`
/// allows). In lockstep plant time stands still while the plant waits for a command, so the
/// watchdog is a guard on the wall clock only, against a controller that stopped answering;
/// at the default 0.25 s a controller merely starved of the CPU (by the entries beside it
/// with `--jobs`, or by other load) tripped it and the entry ended on an amplifier fault at
/// its second cycle instead of showing its fault. A controller that dies is seen by the
/// bench, which ends the run.
pub const LOCKSTEP_WATCHDOG_S: f64 = 60.0;

/// Plant time of a CLOCK_MONOTONIC stamp, from the plant truth stamps.
fn plant_time_of(run: &RunData, t_ns: u64) -> Option<f64> {
    let i = run.plant.partition_point(|p| p.header.stamp_ns < t_ns);
    run.plant.get(i).or(run.plant.last()).map(|p| p.time_s)
}

/// Plant time of the controller's safe stop `t` (its first safe-stop telemetry).
///
/// In lockstep it is a step of the run: the plant time of frame `t.sensor_seq + 1`, the end
/// of the period over which the stop command (computed from frame `t.sensor_seq`) acts, the
/// same in every run of the entry. The telemetry's CLOCK_MONOTONIC stamp is not: it is
/// taken after the command's send, and the plant, woken by that send, may publish frame
/// `sensor_seq + 1` before the controller stamps it or after (one cycle apart, depending on
/// which of the two processes the scheduler runs first). In realtime the stamp is the
/// instant (mapped through the plant truth stamps).
fn stop_time(run: &RunData, t: &ControllerTelemetry, lockstep: bool) -> Option<f64> {
    if !lockstep {
        return plant_time_of(run, t.header.stamp_ns);
    }
    let next = t.sensor_seq + 1;
    let i = run.plant.partition_point(|p| p.header.seq < next);
    run.plant.get(i).or(run.plant.last()).map(|p| p.time_s)
}

fn event_time(run: &RunData, e: &serde_json::Value) -> Option<f64> {
    e.get("plant_time_s").and_then(|v| v.as_f64()).or_else(|| {
        e.get("t_ns")
            .and_then(|v| v.as_u64())
            .and_then(|t| plant_time_of(run, t))
    })
}

/// Evaluates one finished run: the recording in `dir` (its run.mcap, or what `recover`
/// salvages of it).
pub fn evaluate(kind: FaultKind, mode: TimeMode, dir: &Path) -> Row {
    let (run, data) = read_or_recover(dir);
    evaluate_run(kind, mode, dir, run, data)
}

/// Evaluates the recording `run` of the entry `kind` run in `mode` into `dir` (`None`: not
/// readable), `data` the notes on how it was read.
pub fn evaluate_run(
    kind: FaultKind,
    mode: TimeMode,
    dir: &Path,
    run: Option<RunData>,
    data: String,
) -> Row {
    let mut row = Row {
        data,
        ..Row::new(kind.name(), mode.name(), dir.display().to_string())
    };
    let Some(run) = run else {
        row.data.push_str("run.mcap unreadable");
        row.response = "no data".into();
        return row;
    };
    let sc = run.scenario.clone().unwrap_or_default();
    row.params = fault_params(&sc);
    let fault = FaultTimes::of(&run);
    row.active_s = fault.active_s;
    let found = Detections::find(&run, dir, &fault, kind, mode, sc.timing.control_period_s);
    found.fill(&mut row, sc.timing.control_period_s);
    if fault.active_s.is_none() {
        // Nothing to detect, ride through or measure: the run ended first (a short
        // --duration), or the fault's start never came.
        let end = run.plant.last().map_or(0.0, |p| p.time_s);
        row.response = format!(
            "NEVER ACTIVATED: the run ended at {end:.3} s of plant time, before the fault started{}",
            found
                .early
                .as_ref()
                .map(|e| format!(" ({e} in the run)"))
                .unwrap_or_default()
        );
    }
    if let Some(a) = fault.active_s {
        peaks(
            &mut row,
            &run,
            a,
            fault.cleared_s,
            found.first(),
            sc.controller.xmd,
        );
    }
    row.xm_end_m = run.plant.last().map(|p| p.xm);
    row.safe_stop = safe_stop_detail(&run, dir);
    check_data(
        &mut row,
        &run,
        &kind.info().campaign,
        mode == TimeMode::Lockstep,
    );
    row
}

/// The scenario's faults as `faults.md` shows them: each one's fields as `key = value`
/// (TOML), its kind (the row's name) left out; several faults joined by `; `.
pub fn fault_params(sc: &msr_shared::config::Scenario) -> String {
    let table = toml::Table::try_from(sc).unwrap_or_default();
    let Some(toml::Value::Array(faults)) = table.get("faults") else {
        return String::new();
    };
    faults
        .iter()
        .filter_map(toml::Value::as_table)
        .map(|f| {
            let kind = f.get("kind").and_then(toml::Value::as_str);
            // When first (start, delay, duration), then the kind's own, by name.
            const WHEN: [&str; 3] = ["start", "delay_s", "duration_s"];
            let mut fields: Vec<(&String, &toml::Value)> = f
                .iter()
                .filter(|(k, v)| *k != "kind" && !(*k == "name" && v.as_str() == kind))
                .collect();
            fields.sort_by_key(|(k, _)| WHEN.iter().position(|w| w == k).unwrap_or(WHEN.len()));
            fields
                .iter()
                .map(|(k, v)| format!("{k} = {v}"))
                .collect::<Vec<_>>()
                .join(", ")
        })
        .collect::<Vec<_>>()
        .join("; ")
}

/// The run in `dir`, from run.mcap or, if that cannot be read, from the file `recover`
/// makes of it; and the data note so far (`recovered; ` then).
fn read_or_recover(dir: &Path) -> (Option<RunData>, String) {
    let mcap = dir.join("run.mcap");
    match crate::recording::mcap_io::reader::read_run(&mcap) {
        Ok(r) => (Some(r), String::new()),
        Err(_) => {
            let fixed = dir.join("run-recovered.mcap");
            let run = crate::recording::mcap_io::recover::recover(&mcap, &fixed)
                .ok()
                .and_then(|_| crate::recording::mcap_io::reader::read_run(&fixed).ok());
            (run, "recovered; ".into())
        }
    }
}

fn is_fault(e: &serde_json::Value, state: &str) -> bool {
    e["kind"] == "fault" && e["state"] == state
}

/// When the run's (first) fault became active and was cleared.
struct FaultTimes {
    /// Plant time of the activation, s.
    active_s: Option<f64>,
    /// Plant time of the clearing, s.
    cleared_s: Option<f64>,
    /// CLOCK_MONOTONIC of the activation event, ns.
    active_ns: Option<u64>,
}

impl FaultTimes {
    fn of(run: &RunData) -> Self {
        let active = run.events.iter().find(|e| is_fault(e, "active"));
        Self {
            active_s: active.and_then(|e| event_time(run, e)),
            cleared_s: run
                .events
                .iter()
                .find(|e| is_fault(e, "cleared"))
                .and_then(|e| event_time(run, e)),
            active_ns: active.and_then(|e| e["t_ns"].as_u64()),
        }
    }
}

/// One detection candidate.
struct Detection {
    /// Plant time, s.
    plant_s: f64,
    /// CLOCK_MONOTONIC, ns.
    mono_ns: u64,
    /// What detected it.
    what: String,
}

/// What detected the fault, earliest first, and a safe stop that came before it.
struct Detections {
    /// At or after the activation, by latency.
    after: Vec<Detection>,
    /// A controller safe stop before the activation: the run's, not the fault's.
    early: Option<String>,
    /// Latencies, s, of `after`.
    latency_s: Vec<f64>,
}

impl Detections {
    /// The candidates of `run`: the controller's first safe stop, the plant watchdog's
    /// trip, and for timing faults the first counted overrun. Latencies are in plant time
    /// in lockstep (it runs faster than the wall clock) and in monotonic time in realtime
    /// (a dead plant has no plant time).
    fn find(
        run: &RunData,
        dir: &Path,
        fault: &FaultTimes,
        kind: FaultKind,
        mode: TimeMode,
        period: f64,
    ) -> Self {
        let lockstep = mode == TimeMode::Lockstep;
        // Behind a lost link the controller's stop cannot reach the recorder; anywhere else
        // its absence is a hole in the recording (said by the data check).
        let lost = match kind.target() {
            FaultTarget::Network => "its stop telemetry was lost with the link",
            _ => "no stop telemetry of it is in the recording",
        };
        let stop =
            safe_stop_detection(run, lockstep).or_else(|| exit_detection(run, dir, period, lost));
        let mut det: Vec<Detection> = [stop, watchdog_detection(run)]
            .into_iter()
            .flatten()
            .collect();
        if kind.info().campaign.overruns
            && let Some(t0) = fault.active_ns
        {
            det.extend(overrun_detection(run, t0));
        }
        let after = |d: &Detection| match (lockstep, fault.active_s, fault.active_ns) {
            (true, Some(a), _) => d.plant_s >= a - period,
            (false, _, Some(m)) => d.mono_ns >= m,
            _ => false,
        };
        let early = det
            .iter()
            .find(|d| d.what.starts_with("controller safe stop") && !after(d))
            .map(|d| d.what.clone());
        det.retain(after);
        let latency = |d: &Detection| match (lockstep, fault.active_s, fault.active_ns) {
            (true, Some(a), _) => (d.plant_s - a).max(0.0),
            (false, _, Some(m)) => d.mono_ns.saturating_sub(m) as f64 * 1e-9,
            _ => 0.0,
        };
        det.sort_by(|a, b| latency(a).total_cmp(&latency(b)));
        Self {
            latency_s: det.iter().map(latency).collect(),
            after: det,
            early,
        }
    }

    fn first(&self) -> Option<&Detection> {
        self.after.first()
    }

    /// Writes detection, latency and response into `row`.
    fn fill(&self, row: &mut Row, period: f64) {
        if let Some(&lat) = self.latency_s.first() {
            row.detected = true;
            row.latency_ms = Some(lat * 1e3);
            row.latency_cycles = Some((lat / period).round());
        }
        row.response = if let Some(e) = &self.early {
            format!("{e} BEFORE the fault (the run, not the fault)")
        } else if self.after.is_empty() {
            "rode through (degradation measured)".into()
        } else {
            self.after
                .iter()
                .map(|d| d.what.as_str())
                .collect::<Vec<_>>()
                .join("; ")
        };
    }
}

/// The controller's first safe-stop telemetry, named by its stop event (which carries
/// the refined status, e.g. plant-gone after stale-sensor).
fn safe_stop_detection(run: &RunData, lockstep: bool) -> Option<Detection> {
    let t = run
        .controller
        .iter()
        .find(|c| ControllerStatus::from_code(c.status).is_some_and(|s| s.is_safe_stop()))?;
    let name = run
        .events
        .iter()
        .find(|e| e["source"] == "controller" && e["kind"] == "stop")
        .and_then(|e| e["status"].as_str().map(str::to_string))
        .unwrap_or_else(|| {
            ControllerStatus::from_code(t.status)
                .map_or("?", |s| s.name())
                .to_string()
        });
    Some(Detection {
        plant_s: stop_time(run, t, lockstep)?,
        mono_ns: t.header.stamp_ns,
        what: format!("controller safe stop ({name})"),
    })
}

/// A controller safe stop known only by the controller's exit status (a safe stop's
/// code, 10 + its status), when its stop telemetry never reached the recorder: a
/// controller behind a lost link (loopback remote controller), whose last messages the
/// outage dropped (`lost` says why it is not there). Timed by the cycle its log (`controller.log` in `dir`: `SAFE STOP after
/// N cycles`) names, from the last telemetry recorded (cycle k at its stamp, + (N − k)
/// periods); without that line, by the bench's `child-exited` event (a little after).
fn exit_detection(run: &RunData, dir: &Path, period: f64, lost: &str) -> Option<Detection> {
    let e = run.events.iter().find(|e| {
        e["source"] == "bench" && e["kind"] == "child-exited" && e["process"] == "controller"
    })?;
    let code: u32 = e["status"]
        .as_str()?
        .strip_prefix("exit code ")?
        .parse()
        .ok()?;
    let status = ControllerStatus::from_code(code.checked_sub(10)?)?;
    if !status.is_safe_stop() {
        return None;
    }
    let logged = std::fs::read_to_string(dir.join("controller.log"))
        .ok()
        .and_then(|t| {
            t.lines().find_map(|l| {
                l.split("SAFE STOP after ")
                    .nth(1)?
                    .split(' ')
                    .next()?
                    .parse::<u64>()
                    .ok()
            })
        });
    let (t, how) = match (logged, run.controller.last()) {
        (Some(n), Some(last)) if n >= last.header.seq => (
            last.header.stamp_ns + ((n - last.header.seq) as f64 * period * 1e9) as u64,
            format!("at cycle {n} by controller.log"),
        ),
        _ => (e["t_ns"].as_u64()?, "at its exit".to_string()),
    };
    Some(Detection {
        plant_s: plant_time_of(run, t)?,
        mono_ns: t,
        what: format!(
            "controller safe stop ({}, exit code {code}, {how}: {lost})",
            status.name()
        ),
    })
}

/// The plant watchdog's trip event.
fn watchdog_detection(run: &RunData) -> Option<Detection> {
    let e = run
        .events
        .iter()
        .find(|e| e["kind"] == "watchdog" && e["source"] == "plant-daemon")?;
    Some(Detection {
        plant_s: event_time(run, e)?,
        mono_ns: e["t_ns"].as_u64().unwrap_or(0),
        what: "plant watchdog disabled the amplifiers".into(),
    })
}

/// The first overrun the controller counted after the activation at `t0` (monotonic ns),
/// with how many it counted from then on.
fn overrun_detection(run: &RunData, t0: u64) -> Option<Detection> {
    let before = run
        .controller
        .iter()
        .take_while(|c| c.header.stamp_ns < t0)
        .last()
        .map_or(0, |c| c.overruns);
    let c = run.controller.iter().find(|c| c.overruns > before)?;
    let n = run.controller.last().map_or(0, |l| l.overruns) - before;
    Some(Detection {
        plant_s: plant_time_of(run, c.header.stamp_ns)?,
        mono_ns: c.header.stamp_ns,
        what: format!("{n} deadline overruns counted"),
    })
}

/// The largest value of `f` over the plant samples with plant time in `[lo, hi]`.
fn peak_over(run: &RunData, lo: f64, hi: f64, f: impl Fn(&PlantTruth) -> f64) -> Option<f64> {
    run.plant
        .iter()
        .filter(|p| p.time_s >= lo && p.time_s <= hi)
        .map(f)
        .fold(None, |m: Option<f64>, v| Some(m.map_or(v, |m| m.max(v))))
}

/// Peak |em| during and after the fault (active at `a`, cleared at `cleared`), peak
/// contact force from the activation on and to the detection `det`.
fn peaks(
    row: &mut Row,
    run: &RunData,
    a: f64,
    cleared: Option<f64>,
    det: Option<&Detection>,
    xmd: f64,
) {
    let end = run.plant.last().map_or(0.0, |p| p.time_s);
    let em = |p: &PlantTruth| (xmd - p.xm).abs();
    row.em_peak_during_m = peak_over(run, a, cleared.unwrap_or(end), em);
    row.em_peak_after_m = cleared.and_then(|c| peak_over(run, c, end, em));
    row.peak_force_n = peak_over(run, a, f64::INFINITY, |p| p.contact_force);
    if let Some(d) = det {
        row.peak_force_to_detection_n = peak_over(run, a, d.plant_s, |p| p.contact_force);
    }
}

/// The controller's safe-stop detail (its stop event), else the summary's.
fn safe_stop_detail(run: &RunData, dir: &Path) -> Option<String> {
    run.events
        .iter()
        .find(|e| e["source"] == "controller" && e["kind"] == "stop" && e["safe_stop"] == true)
        .and_then(|e| e["detail"].as_str().map(str::to_string))
        .or_else(|| {
            std::fs::read_to_string(dir.join("summary.json"))
                .ok()
                .and_then(|t| serde_json::from_str::<serde_json::Value>(&t).ok())
                .and_then(|s| s["safe_stop"].as_str().map(str::to_string))
        })
        .or_else(|| {
            // A controller behind a lost link: its stop event was lost with it; its own
            // log (loopback: in the run folder) says why it stopped.
            let log = std::fs::read_to_string(dir.join("controller.log")).ok()?;
            let rest = log
                .lines()
                .find_map(|l| l.split("SAFE STOP after ").nth(1))?;
            let detail = rest.split_once(" cycles (")?.1.split_once("),")?.0;
            Some(format!("{detail} (from controller.log)"))
        })
}

/// Notes the sequence gaps per topic in `row.data`, and what the recording lacks (see
/// [`super::complete`]); the data are complete if every stream of every process is there,
/// from its first message to its last, with gaps only where the fault (`class`) makes them.
fn check_data(row: &mut Row, run: &RunData, class: &CampaignClass, lockstep: bool) {
    let stats = run.stats();
    let gaps: Vec<String> = stats
        .iter()
        .filter(|(_, s)| s.gaps > 0)
        .map(|(t, s)| format!("{t}: {} gaps", s.gaps))
        .collect();
    let allowed = |topic: &str| match class.gaps {
        ExpectedGaps::None => false,
        ExpectedGaps::Sensor => topic == crate::recording::run_data::topics::SENSOR,
        ExpectedGaps::Any => true,
    };
    let unexpected = stats.iter().any(|(t, s)| s.gaps > 0 && !allowed(t));
    let missing = super::complete::missing(run, class, lockstep);
    row.data_complete = !run.plant.is_empty() && !unexpected && missing.is_empty();
    if gaps.is_empty() {
        row.data.push_str("no gaps");
    } else {
        row.data.push_str(&gaps.join(", "));
    }
    for m in missing {
        row.data.push_str("; ");
        row.data.push_str(&m);
    }
}

/// One entry's result in a few words, for the progress line: the fault, what the system
/// did and the detection latency.
pub fn row_brief(r: &Row) -> String {
    let latency = r
        .latency_ms
        .map_or(String::new(), |ms| format!(" after {ms:.1} ms"));
    format!(
        "{}: {}{latency}{}",
        r.fault,
        r.response,
        if r.data_complete {
            ""
        } else {
            " (data NOT complete)"
        }
    )
}

fn opt(v: Option<f64>, scale: f64, digits: usize) -> String {
    v.map_or("–".into(), |x| format!("{:.*}", digits, x * scale))
}

/// A force cell: `–` when not measured, `0 (no contact)` when the mass was never pushed.
fn force(v: Option<f64>) -> String {
    match v {
        Some(0.0) => "0 (no contact)".into(),
        v => opt(v, 1.0, 0),
    }
}

/// What each column of `faults.md` means, printed under the table.
pub const LEGEND: &[&str] = &[
    "**parameters**: the fault as the entry's run gave it (`start`: plant time in s or the \
     event it waits for, `delay_s` after that, `duration_s`: how long, absent for a permanent \
     fault; the rest are the kind's own)",
    "**active at (s)**: plant time at which the fault became active, as the run recorded it",
    "**detected**: the bench saw the fault's effect: a safe stop, a watchdog trip or counted \
     overruns; **latency**: from the activation to that detection, in control cycles and ms",
    "**response**: what the system did; *rode through* means nothing stopped the run and the \
     degradation is in the columns that follow",
    "**peak force**: the largest contact force from the activation to the end of the run \
     (after a safe stop this includes the mass rebounding onto the unpowered arm)",
    "**to detection**: the largest contact force from the activation to the detection, what \
     the fault did while the controller drove blind; `–` where nothing was detected",
    "**peak |em| during / after**: the largest mass-position error while the fault was \
     active, and after it cleared (`–`: permanent, or never cleared)",
    "**xm end**: the mass position at the end of the run (202 mm is its unforced rest)",
    "**safe stop**: the controller's reason, if it stopped; **data complete**: run.mcap could \
     be read (recovered at worst) with gaps only where the fault makes them",
    "`–`: not measured or does not apply",
];

/// The table as Markdown, its legend under it.
pub fn markdown(rows: &[Row]) -> String {
    let mut s = String::from(
        "| fault | mode | parameters | active at (s) | detected | latency (cycles) | latency (ms) | response | peak force (N) | to detection (N) | peak \\|em\\| during (mm) | peak \\|em\\| after (mm) | xm end (mm) | safe stop | data complete |\n| --- | --- | --- | --- | --- | --- | --- | --- | --- | --- | --- | --- | --- | --- | --- |\n",
    );
    for r in rows {
        s.push_str(&format!(
            "| {} | {} | {} | {} | {} | {} | {} | {} | {} | {} | {} | {} | {} | {} | {} ({}) |\n",
            r.fault,
            r.mode,
            if r.params.is_empty() {
                "–".to_string()
            } else {
                r.params.replace('|', "\\|")
            },
            opt(r.active_s, 1.0, 3),
            if r.detected { "yes" } else { "no" },
            opt(r.latency_cycles, 1.0, 0),
            opt(r.latency_ms, 1.0, 1),
            r.response.replace('|', "\\|"),
            force(r.peak_force_n),
            if r.detected {
                force(r.peak_force_to_detection_n)
            } else {
                "–".into()
            },
            opt(r.em_peak_during_m, 1e3, 3),
            opt(r.em_peak_after_m, 1e3, 3),
            opt(r.xm_end_m, 1e3, 1),
            r.safe_stop.as_deref().unwrap_or("none").replace('|', "\\|"),
            if r.data_complete { "yes" } else { "NO" },
            r.data
        ));
    }
    s.push_str("\nWhat the columns mean:\n\n");
    for l in LEGEND {
        s.push_str(&format!("- {l}.\n"));
    }
    s
}

/// Runs the campaign (or, with `--merge`, joins shard tables); returns the rows (also
/// written to `faults.md` and `faults.json`).
pub fn run_campaign(cli: &CampaignCli, interrupt: &AtomicBool) -> anyhow::Result<Vec<Row>> {
    if let Some(path) = &cli.junit {
        crate::analysis::junit::check_file(path)?;
    }
    let started = crate::machine::timestamp::now_iso();
    let rows = if cli.merge.is_empty() {
        run_selected(cli, interrupt)?
    } else {
        merge_tables(cli)?
    };
    if let Some(path) = &cli.junit {
        super::junit::suite(&rows, &started).write(path)?;
        println!("wrote {}", path.display());
    }
    Ok(rows)
}

/// Runs the entries `--only` and `--shard` select.
fn run_selected(cli: &CampaignCli, interrupt: &AtomicBool) -> anyhow::Result<Vec<Row>> {
    let mut list = selected(&cli.only)?;
    if cli.controller.is_some() {
        let before = list.len();
        list.retain(|e| e.kind.target() != FaultTarget::Network);
        if list.len() < before {
            eprintln!(
                "faults: --controller: the network faults are left out (their link starts our controller at its far end)"
            );
        }
    }
    let shard = cli.shard.unwrap_or(Shard::ALL);
    let picked: Vec<&Entry> = shard
        .pick(list.len())
        .into_iter()
        .map(|i| &list[i])
        .collect();
    let out = crate::machine::run::out_folder(cli.out.as_deref(), "faults", None, cli.force)?;
    clear_tables(&out);
    CampaignHeader {
        entries: list.iter().map(|e| e.kind.name().to_string()).collect(),
        shard,
        duration_s: cli.duration.as_secs_f64(),
        rt: cli.rt,
    }
    .write(&out)?;
    if shard != Shard::ALL {
        eprintln!(
            "faults: shard {shard}: {} of {} entries",
            picked.len(),
            list.len()
        );
    }
    let rows = run_entries(&picked, cli, &out, interrupt)?;
    write_tables(&out, &rows)?;
    if interrupt.load(Ordering::Relaxed) {
        eprintln!("msr-hil faults: {}", interrupted_line(&rows));
    }
    Ok(rows)
}

/// What an interrupted campaign ran, for the user: how many entries ran to their end,
/// which Ctrl-C cut short and how many it kept from running.
fn interrupted_line(rows: &[Row]) -> String {
    let cut: Vec<&str> = rows
        .iter()
        .filter(|r| r.interrupted() && r.response != NOT_RUN)
        .map(|r| r.fault.as_str())
        .collect();
    let not_run = rows.iter().filter(|r| r.response == NOT_RUN).count();
    format!(
        "interrupted by Ctrl-C: {} of {} entries ran to their end; cut short: {}; not run: {not_run} \
         (their rows say so; the table is not the campaign's)",
        rows.len() - cut.len() - not_run,
        rows.len(),
        if cut.is_empty() {
            "none".to_string()
        } else {
            cut.join(", ")
        }
    )
}

/// The catalogue's entries, or those named in `only` (in catalogue order).
fn selected(only: &[String]) -> anyhow::Result<Vec<Entry>> {
    let all = entries();
    if let Some(bad) = only
        .iter()
        .find(|o| !all.iter().any(|e| e.kind.name() == o.as_str()))
    {
        anyhow::bail!(
            "unknown fault {bad:?} in --only; the campaign has: {}",
            all.iter()
                .map(|e| e.kind.name())
                .collect::<Vec<_>>()
                .join(", ")
        );
    }
    Ok(all
        .into_iter()
        .filter(|e| only.is_empty() || only.iter().any(|o| o == e.kind.name()))
        .collect())
}

/// Runs `picked` and returns their rows in the order given: lockstep entries `--jobs` at
/// a time, then the realtime ones one after another (alone, since they are about time).
fn run_entries(
    picked: &[&Entry],
    cli: &CampaignCli,
    out: &Path,
    interrupt: &AtomicBool,
) -> anyhow::Result<Vec<Row>> {
    for e in picked {
        let cfg = out.join(format!("{}.toml", e.kind.name()));
        std::fs::write(&cfg, overrides(e))
            .with_context(|| format!("cannot write {}", cfg.display()))?;
    }
    let steps = crate::machine::progress::Steps::new(picked.len(), "faults");
    let jobs = cli.jobs.max(1) as usize;
    let rows: Mutex<Vec<Option<Row>>> = Mutex::new(vec![None; picked.len()]);
    let (parallel, serial): (Vec<usize>, Vec<usize>) =
        (0..picked.len()).partition(|&i| jobs > 1 && picked[i].mode == TimeMode::Lockstep);
    let next = AtomicUsize::new(0);
    let worker = || {
        loop {
            let k = next.fetch_add(1, Ordering::Relaxed);
            let Some(&i) = parallel.get(k) else { break };
            if interrupt.load(Ordering::Relaxed) {
                break;
            }
            let row = run_entry(picked[i], cli, out, &steps, interrupt, 1);
            if let Ok(mut r) = rows.lock() {
                r[i] = Some(row);
            }
        }
    };
    std::thread::scope(|s| {
        for _ in 0..jobs.min(parallel.len()) {
            s.spawn(worker);
        }
    });
    for i in serial {
        if interrupt.load(Ordering::Relaxed) {
            break;
        }
        let row = run_entry(picked[i], cli, out, &steps, interrupt, 1);
        if let Ok(mut r) = rows.lock() {
            r[i] = Some(row);
        }
    }
    // A lockstep entry is deterministic: one whose recording came out incomplete (its
    // recorder starved of the CPU beside the other entries, say) is run again, alone, and
    // its row is the second run's.
    let mut rows = rows
        .into_inner()
        .map_err(|_| anyhow::anyhow!("a campaign worker panicked"))?;
    for (i, slot) in rows.iter_mut().enumerate() {
        let e = picked[i];
        if interrupt.load(Ordering::Relaxed) || e.mode != TimeMode::Lockstep {
            continue;
        }
        if let Some(r) = slot
            .as_ref()
            .filter(|r| !r.data_complete && !r.interrupted())
        {
            let why = format!(
                "faults: {}: its recording came out incomplete ({}); running it again, alone",
                e.kind.name(),
                r.data
            );
            steps.println(&why);
            steps.one_more();
            *slot = Some(run_entry(e, cli, out, &steps, interrupt, 2));
        }
    }
    steps.finish();
    // The entries an interrupt kept from running: rows that say so.
    Ok(rows
        .into_iter()
        .enumerate()
        .map(|(i, r)| r.unwrap_or_else(|| not_run(picked[i])))
        .collect())
}

/// The row of an entry the campaign did not run: it was interrupted first.
fn not_run(e: &Entry) -> Row {
    Row {
        response: NOT_RUN.into(),
        data: "not run".into(),
        ..Row::new(e.kind.name(), e.mode.name(), String::new())
    }
}

/// The response of an entry an interrupted campaign did not run.
pub const NOT_RUN: &str = "not run: the campaign was interrupted (Ctrl-C) before it";

/// How the data note of an entry whose run Ctrl-C cut short begins.
pub const CUT: &str = "INTERRUPTED by Ctrl-C";

impl Row {
    /// Ctrl-C cut this entry's run short, or kept it from running.
    pub fn interrupted(&self) -> bool {
        self.response == NOT_RUN || self.data.contains(CUT)
    }
}

/// Runs one entry (its `attempt`-th run) in its own instance and evaluates it; `steps`
/// shows it. An entry whose run Ctrl-C cut short says so in its data note ([`CUT`]), its
/// data not complete.
fn run_entry(
    e: &Entry,
    cli: &CampaignCli,
    out: &Path,
    steps: &crate::machine::progress::Steps,
    interrupt: &AtomicBool,
    attempt: u32,
) -> Row {
    let dir = out.join(e.kind.name());
    let instance = match attempt {
        1 => format!("faults{}-{}", std::process::id(), e.kind.name()),
        n => format!("faults{}-{}-{n}", std::process::id(), e.kind.name()),
    };
    let args = RunArgs {
        scenario: ScenarioArgs::of(
            "paper",
            Some(out.join(format!("{}.toml", e.kind.name()))),
            Some(e.mode),
        ),
        duration: Some(cli.duration.as_secs_f64()),
        out: Some(dir.clone()),
        instance: Some(instance),
        no_rt: !cli.rt,
        // A second run replaces the first's folder.
        force: cli.force || attempt > 1,
        controller_cmd: cli.controller.clone(),
        ..Default::default()
    };
    // A network fault cuts the link to a remote controller: the controller side runs on
    // this host, over Zenoh on 127.0.0.1 (`--remote-controller loopback`).
    let args = if e.kind.target() == FaultTarget::Network {
        RunArgs {
            remote: Some(crate::machine::run::Remote {
                endpoint: crate::machine::run::LOOPBACK.into(),
                link: "bench".into(),
                timeout_s: 30.0,
                ..Default::default()
            }),
            ..args
        }
    } else {
        args
    };
    let what = format!("{} ({})", e.kind.name(), e.mode.name());
    if !steps.drawn() {
        eprintln!("faults: {what}");
    }
    steps.start(&what);
    let (mut row, plant_s) = match run(&args, interrupt) {
        Ok(o) => (
            evaluate(e.kind, e.mode, &dir),
            o.summary.map(|s| s.duration_s),
        ),
        Err(err) => {
            let mut r = evaluate(e.kind, e.mode, &dir);
            r.response = format!(
                "the run failed: {}",
                msr_shared::errors::chain_text(err.as_ref())
            );
            (r, None)
        }
    };
    if interrupt.load(Ordering::Relaxed) {
        row.data_complete = false;
        row.data = format!(
            "{CUT}: the run was cut short{}; {}",
            plant_s.map_or(String::new(), |t| format!(
                " after {t:.2} s of its {} s",
                msr_shared::clock::secs_text(cli.duration.as_secs_f64())
            )),
            row.data
        );
    }
    steps.done(&row_brief(&row));
    row
}

/// The tables of the campaign folder, which describe its entries' runs.
const TABLES: [&str; 2] = ["faults.md", "faults.json"];

/// Removes the tables an earlier campaign left in `out` (`--force`), so that none is ever
/// beside entries it does not describe; the new ones are written at the end.
fn clear_tables(out: &Path) {
    for t in TABLES {
        let _ = std::fs::remove_file(out.join(t));
    }
}

/// Writes `faults.md` and `faults.json` into `out` and prints the table.
fn write_tables(out: &Path, rows: &[Row]) -> anyhow::Result<()> {
    let md = markdown(rows);
    let md_path = out.join(TABLES[0]);
    std::fs::write(&md_path, &md).with_context(|| format!("cannot write {}", md_path.display()))?;
    let json_path = out.join(TABLES[1]);
    std::fs::write(&json_path, serde_json::to_string_pretty(rows)?)
        .with_context(|| format!("cannot write {}", json_path.display()))?;
    println!("{md}");
    println!("{}", wrote_tables(&md_path, &json_path));
    Ok(())
}

/// The line that says where the tables went: both paths as they are.
fn wrote_tables(md: &Path, json: &Path) -> String {
    format!("wrote {} and {}", md.display(), json.display())
}

/// `--merge DIR...`: the shards' tables as one, in `--out`. An entry in none of the
/// folders makes a row marked missing (and `data_complete` false, so exit 1).
fn merge_tables(cli: &CampaignCli) -> anyhow::Result<Vec<Row>> {
    let merged = super::shard::merge(&cli.merge)?;
    let out = crate::machine::run::out_folder(cli.out.as_deref(), "faults", None, cli.force)?;
    clear_tables(&out);
    merged.header.write(&out)?;
    let mut rows = merged.rows;
    if !merged.missing.is_empty() {
        eprintln!(
            "faults: {} of {} entries are in none of the merged folders: {}",
            merged.missing.len(),
            merged.header.entries.len(),
            merged.missing.join(", ")
        );
        // Keep catalogue order: a missing entry's row where it belongs.
        let order = &merged.header.entries;
        for name in &merged.missing {
            rows.push(missing_row(name));
        }
        rows.sort_by_key(|r| order.iter().position(|e| *e == r.fault));
    }
    write_tables(&out, &rows)?;
    Ok(rows)
}

fn missing_row(name: &str) -> Row {
    Row {
        response: "missing: in none of the merged folders".into(),
        data: "not run".into(),
        ..Row::new(name, "", String::new())
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use msr_shared::faults::ALL_KINDS;
    use msr_shared::wire::Header;

    /// The line names both tables with their folder, as they were written.
    #[test]
    fn the_tables_line_names_both_paths_with_their_folder() {
        let out = Path::new("ci");
        let line = wrote_tables(&out.join(TABLES[0]), &out.join(TABLES[1]));
        assert_eq!(line, "wrote ci/faults.md and ci/faults.json");
    }

    /// Ten plant truth samples of a 2 kHz lockstep run, sample k at plant time k × T and
    /// sent at wall time 1 ms + 5 µs × k, and the controller's stop computed from frame 4
    /// but stamped (`done`, after its command's send) only after the plant had already
    /// sent frame 5: the scheduler ran the woken plant first.
    fn raced_stop() -> (RunData, ControllerTelemetry) {
        let run = RunData {
            plant: (0..10u64)
                .map(|k| PlantTruth {
                    header: Header {
                        seq: k,
                        stamp_ns: 1_000_000 + 5_000 * k,
                    },
                    time_s: k as f64 * 0.5e-3,
                    ..PlantTruth::default()
                })
                .collect(),
            ..RunData::default()
        };
        let t = ControllerTelemetry {
            header: Header {
                seq: 4,
                stamp_ns: run.plant[5].header.stamp_ns + 1_000,
            },
            sensor_seq: 4,
            ..ControllerTelemetry::default()
        };
        (run, t)
    }

    /// A lockstep stop is timed by the step it was computed at (frame 4: the stop acts
    /// until frame 5), not by the wall clock, which would put it one cycle later in a run
    /// where the plant got the core first.
    #[test]
    fn a_lockstep_stop_is_timed_by_its_frame_not_the_wall_clock() {
        let (run, t) = raced_stop();
        assert_eq!(stop_time(&run, &t, true), Some(5.0 * 0.5e-3));
        // The same telemetry stamped before the plant's frame 5: the same time.
        let mut early = t;
        early.header.stamp_ns = run.plant[5].header.stamp_ns - 1_000;
        assert_eq!(stop_time(&run, &early, true), Some(5.0 * 0.5e-3));
        // Realtime keeps the instant: the first plant sample at or after the stamp.
        assert_eq!(stop_time(&run, &t, false), Some(6.0 * 0.5e-3));
        assert_eq!(stop_time(&run, &early, false), Some(5.0 * 0.5e-3));
        // A stop on the last frame: the run's last plant time.
        let mut last = t;
        last.sensor_seq = 9;
        assert_eq!(stop_time(&run, &last, true), Some(9.0 * 0.5e-3));
    }

    /// Every fault kind of the catalogue has exactly one campaign entry: a kind added to
    /// the catalogue and forgotten here fails this test.
    #[test]
    fn the_campaign_runs_every_fault_kind_once() {
        let list = entries();
        for k in ALL_KINDS {
            let n = list.iter().filter(|e| e.kind == k).count();
            assert_eq!(n, 1, "{} has {n} campaign entries", k.name());
        }
        assert_eq!(list.len(), ALL_KINDS.len());
        // Every entry's [[faults]] table is a valid fault list of the paper scenario.
        let paper = msr_shared::Scenario::builtin("paper").unwrap();
        for e in &list {
            let text = overrides(e);
            let sc = paper
                .with_overrides(&text, "campaign")
                .unwrap_or_else(|err| {
                    panic!("{}: {err}\n{text}", e.kind.name());
                });
            assert_eq!(sc.faults.len(), 1, "{text}");
            assert_eq!(sc.faults[0].kind, e.kind, "{text}");
            assert_eq!(sc.faults[0].duration_s, e.class.duration_s, "{text}");
        }
    }

    /// faults.md says what each entry's fault was (start, duration, parameters) and when
    /// it became active, explains its columns under the table, and writes no force "to
    /// detection" where nothing was detected, and "no contact" where the mass was never
    /// pushed.
    #[test]
    fn the_fault_table_gives_each_faults_parameters_and_explains_its_columns() {
        let paper = msr_shared::Scenario::builtin("paper").unwrap();
        let entry = |kind: &str| {
            entries()
                .into_iter()
                .find(|e| e.kind.name() == kind)
                .unwrap()
        };
        let stall = paper
            .with_overrides(&overrides(&entry("plant-stall")), "campaign")
            .unwrap();
        assert_eq!(fault_params(&stall), "start = 0.35, duration_s = 0.5");
        let delay = paper
            .with_overrides(&overrides(&entry("sensor-delay")), "campaign")
            .unwrap();
        assert_eq!(
            fault_params(&delay),
            "start = 1.0, duration_s = 1.0, cycles = 8",
            "when first, then the kind's own parameters"
        );
        assert_eq!(fault_params(&paper), "");

        let mut detected = Row::new("plant-stall", "realtime", String::new());
        detected.params = fault_params(&stall);
        detected.active_s = Some(0.3502);
        detected.detected = true;
        detected.peak_force_n = Some(0.0);
        detected.peak_force_to_detection_n = Some(0.0);
        let mut missed = Row::new("sensor-delay", "realtime", String::new());
        missed.response = "rode through (degradation measured)".into();
        missed.peak_force_n = Some(120.4);
        let md = markdown(&[detected, missed]);
        let lines: Vec<&str> = md.lines().collect();
        assert!(
            lines[0].starts_with("| fault | mode | parameters | active at (s) | detected |"),
            "{md}"
        );
        assert!(
            lines[2].starts_with(
                "| plant-stall | realtime | start = 0.35, duration_s = 0.5 | 0.350 | yes | – | – |  | 0 (no contact) | 0 (no contact) |"
            ),
            "{}",
            lines[2]
        );
        assert!(
            lines[3].starts_with("| sensor-delay | realtime | – | – | no | – | – | rode through (degradation measured) | 120 | – |"),
            "{}",
            lines[3]
        );
        assert!(
            md.contains("\nWhat the columns mean:\n\n- **parameters**: "),
            "{md}"
        );
        assert!(md.contains("- **to detection**: "), "{md}");
        // Every column of the header is explained.
        for col in [
            "parameters",
            "active at",
            "detected",
            "response",
            "peak force",
            "to detection",
            "xm end",
            "safe stop",
            "data complete",
        ] {
            assert!(
                md.contains(&format!("**{col}")),
                "{col} not explained:\n{md}"
            );
        }
    }
}
