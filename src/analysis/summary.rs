//! The run summary (`summary.json`): a deterministic function of the recorded data.
//!
//! Errors use the plant **truth** (em = xmd − xm, er = xrd − xr with the true xm, xr);
//! estimates, torques and timing come from the controller telemetry. All values are SI
//! (m, s, N, N·m); latencies are integer nanoseconds.

use super::AnalysisError;
use super::latencies::Latencies;
use super::non_finite::NonFiniteField;
pub use super::page_faults::LoopPageFaults;
use super::stream::{Analysis, CtrlFacts, PlantFacts, realtime};
use crate::recording::run_data::RunData;
use msr_shared::Scenario;
use msr_shared::config::LawKind;
use msr_shared::histogram::Histogram;
use msr_shared::wire::{ControllerStatus, PlantTruth, amp};
use serde::{Deserialize, Serialize};
use std::collections::BTreeMap;

pub use super::STEADY_WINDOW_S;

/// The keys issue #4 requires in every `summary.json` (the summary has more).
pub const REQUIRED_KEYS: [&str; 20] = [
    "scenario",
    "mode",
    "controller",
    "duration_s",
    "control_rate_hz",
    "cycles",
    "first_contact_s",
    "contact_fraction_last_2s",
    "em_peak_m",
    "er1_peak_m",
    "er2_peak_m",
    "theta_dk_final",
    "impact_force_peak_n",
    "torque_computed_peak_nm",
    "torque_applied_peak_nm",
    "deadline_misses",
    "safe_stop",
    "recorded_messages",
    "dropped_messages",
    "latency_ns",
];

fn valid_by_default() -> bool {
    true
}

/// serde_json writes a non-finite `f64` as `null`; these read such a `null` back as NaN,
/// so a summary of a run whose law blew up (NaN estimates) still round-trips.
mod lenient {
    use serde::de::Error;
    use serde::{Deserialize, Deserializer};

    pub fn f64<'de, D: Deserializer<'de>>(d: D) -> Result<f64, D::Error> {
        Ok(Option::<f64>::deserialize(d)?.unwrap_or(f64::NAN))
    }

    pub fn array<'de, D: Deserializer<'de>, const N: usize>(d: D) -> Result<[f64; N], D::Error> {
        let v = Vec::<Option<f64>>::deserialize(d)?;
        if v.len() != N {
            return Err(D::Error::invalid_length(
                v.len(),
                &"an array of the fixed length",
            ));
        }
        Ok(std::array::from_fn(|i| v[i].unwrap_or(f64::NAN)))
    }
}

/// Percentiles of one latency, ns.
#[derive(Debug, Clone, Copy, Default, PartialEq, Serialize, Deserialize)]
pub struct LatencyStats {
    /// Samples counted.
    pub count: u64,
    /// Median, ns.
    pub p50: u64,
    /// 99th percentile, ns.
    pub p99: u64,
    /// 99.9th percentile, ns.
    pub p999: u64,
    /// Largest value, ns.
    pub max: u64,
    /// Mean, ns.
    pub mean: f64,
}

impl LatencyStats {
    fn of(h: &Histogram) -> Self {
        let p = h.percentiles();
        Self {
            count: p.count,
            p50: p.p50,
            p99: p.p99,
            p999: p.p999,
            max: p.max,
            mean: p.mean,
        }
    }
}

/// The latencies of the run, ns.
#[derive(Debug, Clone, Copy, Default, PartialEq, Serialize, Deserialize)]
pub struct LatencySummary {
    /// Controller wake lateness: actual wake − deadline (negative clamped to 0; 0 in
    /// lockstep).
    pub wake_lateness: LatencyStats,
    /// Controller compute time, read to command sent.
    pub compute: LatencyStats,
    /// Sensor sample to torque applied by the plant (`command_applied_ns −
    /// command_sample_ns`), once per distinct command.
    pub sensor_to_command: LatencyStats,
    /// Age of the sensor frame when the controller read it.
    pub sample_age: LatencyStats,
    /// Command pickup: the plant wake that took the command from the queue
    /// (`command_received_ns`) − its send stamp, once per distinct command. In realtime
    /// this includes the wait for the plant's next wake, so it can exceed
    /// `sensor_to_command`, whose end is the emulated substep that applied it.
    pub command_transport: LatencyStats,
    /// Sensor pickup: the controller's read (`read_ns`) − the frame's send stamp
    /// (`header.stamp_ns`), for the first cycle that used each frame. In realtime this
    /// includes the wait for the controller's next wake; the raw ping-pong of
    /// `msr-hil latency` gives the pure transport.
    #[serde(default)]
    pub sensor_transport: LatencyStats,
    /// Period jitter: |read − previous read − control period| over consecutive realtime
    /// cycles (empty in lockstep, which has no period).
    #[serde(default)]
    pub period_jitter: LatencyStats,
}

impl LatencySummary {
    /// The statistics of each of the run's latency histograms.
    fn of(lat: &Latencies) -> Self {
        LatencySummary {
            wake_lateness: LatencyStats::of(&lat.wake_lateness),
            compute: LatencyStats::of(&lat.compute),
            sensor_to_command: LatencyStats::of(&lat.sensor_to_command),
            sample_age: LatencyStats::of(&lat.sample_age),
            command_transport: LatencyStats::of(&lat.command_transport),
            sensor_transport: LatencyStats::of(&lat.sensor_transport),
            period_jitter: LatencyStats::of(&lat.period_jitter),
        }
    }
}

/// Message accounting of one topic.
#[derive(Debug, Clone, Copy, Default, PartialEq, Eq, Serialize, Deserialize)]
pub struct TopicCounts {
    /// Messages present.
    pub messages: u64,
    /// Messages missing (sequence gaps).
    pub gaps: u64,
}

/// The summary of one run (`summary.json`). Keys are stable; units are in the names.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct Summary {
    /// Scenario name.
    pub scenario: String,
    /// Time mode: "realtime" or "lockstep".
    pub mode: String,
    /// Control law that ran: "adaptive" or "pd" (from the telemetry).
    pub controller: String,
    /// Plant time covered by the recorded plant truth (last − first), s.
    #[serde(deserialize_with = "lenient::f64")]
    pub duration_s: f64,
    /// Run length the scenario asked for, s.
    #[serde(deserialize_with = "lenient::f64")]
    pub planned_duration_s: f64,
    /// Control rate the scenario asked for, Hz.
    #[serde(deserialize_with = "lenient::f64")]
    pub control_rate_hz: f64,
    /// Control cycles per second of plant time, from the telemetry (null with fewer than
    /// two timed cycles).
    pub achieved_control_rate_hz: Option<f64>,
    /// Control cycles run: telemetry records plus telemetry sequence gaps.
    pub cycles: u64,
    /// Plant time of the first plant truth with contact force > 0, s (null: no contact).
    pub first_contact_s: Option<f64>,
    /// Fraction of the plant truths of the last 2 s with contact force > 0.
    #[serde(deserialize_with = "lenient::f64")]
    pub contact_fraction_last_2s: f64,
    /// Start of the steady-state window (last plant time − 2 s, or the first plant time
    /// for a shorter run), s.
    #[serde(deserialize_with = "lenient::f64")]
    pub steady_window_start_s: f64,
    /// The steady-state figures describe the controller's steady state: the controller ran
    /// to the end of the run (it finished, no safe stop, no interrupt). False when it
    /// stopped early: the last 2 s are then of the unforced arm, and the figures below are
    /// not the law's ([`Self::steady_state_note`] says why).
    #[serde(default = "valid_by_default")]
    pub steady_state_valid: bool,
    /// Why the steady-state window is not valid, when it is not.
    #[serde(default)]
    pub steady_state_note: Option<String>,
    /// Peak |em| over the last 2 s (true em = xmd − xm), m.
    pub em_peak_m: Option<f64>,
    /// Peak |er1| over the last 2 s (xrd1 from telemetry − true xr1), m.
    pub er1_peak_m: Option<f64>,
    /// Peak |er2| over the last 2 s (xrd2 − true xr2), m.
    pub er2_peak_m: Option<f64>,
    /// RMS of em over the last 2 s, m.
    pub em_rms_m: Option<f64>,
    /// RMS of er1 over the last 2 s, m.
    pub er1_rms_m: Option<f64>,
    /// RMS of er2 over the last 2 s, m.
    pub er2_rms_m: Option<f64>,
    /// em at the last plant truth (signed), m.
    pub em_final_m: Option<f64>,
    /// er1 at the last matched sample (signed), m.
    pub er1_final_m: Option<f64>,
    /// er2 at the last matched sample (signed), m.
    pub er2_final_m: Option<f64>,
    /// θ̂dk of the last telemetry record.
    #[serde(deserialize_with = "lenient::f64")]
    pub theta_dk_final: f64,
    /// True θdk = ks/KI of the scenario's plant.
    #[serde(deserialize_with = "lenient::f64")]
    pub theta_dk_true: f64,
    /// θ̂r of the last telemetry record (column order of docs/model.md §2.8).
    #[serde(deserialize_with = "lenient::array")]
    pub theta_r_final: [f64; 10],
    /// True θr of the scenario's plant.
    #[serde(deserialize_with = "lenient::array")]
    pub theta_r_true: [f64; 10],
    /// Peak contact force on the mass, N.
    #[serde(deserialize_with = "lenient::f64")]
    pub impact_force_peak_n: f64,
    /// Peak |τ| computed by the law, before saturation, per joint, N·m.
    #[serde(deserialize_with = "lenient::array")]
    pub torque_computed_peak_nm: [f64; 2],
    /// Peak |τ| sent after saturation, per joint, N·m.
    #[serde(deserialize_with = "lenient::array")]
    pub torque_applied_peak_nm: [f64; 2],
    /// Peak |τ| the amplifiers delivered (plant truth), per joint, N·m.
    #[serde(deserialize_with = "lenient::array")]
    pub amp_torque_peak_nm: [f64; 2],
    /// Fraction of cycles whose applied torque differs from the computed one (any joint).
    #[serde(deserialize_with = "lenient::f64")]
    pub saturated_fraction: f64,
    /// Deadline overruns counted by the controller at the end of the run.
    pub deadline_misses: u64,
    /// How the controller ended: the status of its last stop event, else of the last
    /// telemetry record.
    pub final_status: String,
    /// Safe-stop reason: the status name of the controller's stop event if it was a safe
    /// stop, else a safe-stop status in the telemetry, or a reason from the events; null
    /// when the run ended without a safe stop.
    pub safe_stop: Option<String>,
    /// Plant time at which an amplifier first reported a latched fault, s.
    pub amp_fault_s: Option<f64>,
    /// What latched the first amplifier fault ("watchdog", "trip", "bad-command" or
    /// "fault").
    pub amp_fault: Option<String>,
    /// Messages recorded, all topics.
    pub recorded_messages: u64,
    /// Messages missing from sequence gaps, all topics.
    pub dropped_messages: u64,
    /// Per-topic accounting.
    pub topics: BTreeMap<String, TopicCounts>,
    /// Latencies, ns.
    pub latency_ns: LatencySummary,
    /// How the sensor and command timing went: every command and read counted.
    #[serde(default)]
    pub timing: TimingCounts,
    /// Set when the run's `run.mcap` holds less than this summary counts, saying why
    /// (writing the file failed: this summary covers every message the recorder
    /// received); absent for a finished recording, which holds exactly what it counts.
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub recording_incomplete: Option<String>,
    /// Page faults of the real-time loops after start-up.
    #[serde(default)]
    pub page_faults: LoopPageFaults,
    /// The fields whose recorded values were not all finite (NaN or infinite), in topic
    /// and schema order; absent when every value was finite. Those values are left out of
    /// the peaks and the figures; a plant truth whose plant time is not finite is left out
    /// of everything timed.
    #[serde(default, skip_serializing_if = "Vec::is_empty")]
    pub non_finite: Vec<NonFiniteField>,
    /// When `--config` files changed the scenario: its base, the files and each field
    /// they changed (the name `scenario` then reads `BASE+STEM`); absent otherwise.
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub overridden: Option<msr_shared::overrides::Overridden>,
    /// Mean |error| over the first and the second half of the steady-state window, m:
    /// whether the errors still shrink (see [`super::paper`]).
    #[serde(default)]
    pub steady_halves_m: SteadyHalves,
    /// Yd·θ̂dk at the end of the run, m: (xm − x0)·θ̂dk with the last xm and θ̂dk, the
    /// size the paper gives as its steady |er1| (docs/model.md §6, decision 11).
    #[serde(default)]
    pub yd_theta_dk_final_m: Option<f64>,
    /// Realtime: how ready the box was for real time when the run started (the one line
    /// of `msr-hil doctor`); absent in lockstep and in recordings without it.
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub box_readiness: Option<String>,
}

/// Mean |e| over the first and the second half of the steady-state window, m (null
/// where a half holds no finite sample).
#[derive(Debug, Clone, Copy, Default, PartialEq, Serialize, Deserialize)]
pub struct SteadyHalves {
    /// em = xmd − xm.
    pub em: Option<[f64; 2]>,
    /// er1 = xrd1 − xr1.
    pub er1: Option<[f64; 2]>,
    /// er2 = xrd2 − xr2.
    pub er2: Option<[f64; 2]>,
}

/// The counts behind the timing figures (docs/model.md §3.1): what was measured out of
/// what, and every read or command the bench could not serve at its own instant.
#[derive(Debug, Clone, Copy, Default, PartialEq, Eq, Serialize, Deserialize)]
pub struct TimingCounts {
    /// Commands the controller sent (command topic, plus its sequence gaps).
    pub commands_sent: u64,
    /// Distinct commands the plant truth shows acting: the count behind
    /// `latency_ns.sensor_to_command`.
    pub commands_applied: u64,
    /// Commands that came after the plant had integrated past their send instant and
    /// acted at the plant's present instant instead (plant stop event; null if absent).
    pub late_commands: Option<u64>,
    /// Commands the controller sent that never reached the plant (its queue overflowed
    /// while it was descheduled): they were recorded but never acted (plant stop event;
    /// null if absent).
    #[serde(default)]
    pub commands_lost: Option<u64>,
    /// Realtime: register windows the plant published (plant stop event).
    pub windows: Option<u64>,
    /// Realtime: windows no controller read.
    pub unread_windows: Option<u64>,
    /// Reads outside the plant's window (past its end, or before its start) of a window
    /// not read before (telemetry read flags). With `old_window_reads` they are every
    /// read that gave no new sample (or, for a first read past the end, an old one).
    pub late_reads: u64,
    /// Reads of a window read before: the plant had not prepared the next one yet, the
    /// cycle held as on a stale frame (telemetry read flags).
    pub old_window_reads: u64,
}

impl TimingCounts {
    fn of(a: &Analysis, commands_applied: u64, late_reads: u64, old_window_reads: u64) -> Self {
        let field = |name: &str| {
            a.events
                .plant_stop
                .as_ref()
                .and_then(|e| e.get(name))
                .and_then(|v| v.as_u64())
        };
        let rt_field = |name: &str| field(name).filter(|_| realtime(a));
        TimingCounts {
            commands_sent: a.commands_sent,
            commands_applied,
            late_commands: field("late_commands"),
            commands_lost: field("commands_lost"),
            windows: rt_field("windows"),
            unread_windows: rt_field("unread_windows"),
            late_reads,
            old_window_reads,
        }
    }
}

fn status_name(code: u32) -> String {
    ControllerStatus::from_code(code)
        .map(|s| s.name().to_string())
        .unwrap_or_else(|| format!("unknown-{code}"))
}

fn amp_fault_name(bits: u32) -> &'static str {
    if bits & amp::WATCHDOG != 0 {
        "watchdog"
    } else if bits & amp::TRIP != 0 {
        "trip"
    } else if bits & amp::BAD_COMMAND != 0 {
        "bad-command"
    } else {
        "fault"
    }
}

impl Summary {
    /// Computes the summary of a run held in memory (see [`Summary::from_analysis`]).
    pub fn from_run(run: &RunData) -> Result<Summary, AnalysisError> {
        Self::from_analysis(&Analysis::of_run(run))
    }

    /// Computes the summary of an analysed run. Fails when the run has no scenario, no
    /// plant truth or no controller telemetry, naming what is missing.
    pub fn from_analysis(a: &Analysis) -> Result<Summary, AnalysisError> {
        let (sc, p, c) = required_parts(a)?;
        let t_end = p.last_t;
        let window_start = (t_end - STEADY_WINDOW_S).max(p.first_t);

        let in_window = || a.plant_tail.iter().filter(|s| s.t >= window_start);
        let em = || in_window().map(|s| s.em);
        let er = || a.er_tail.iter().filter(|s| s.t >= window_start);
        // Yd = xm − x0 with the controller's x0 and the last true xm (xm = xmd − em).
        let yd_theta_dk_final_m = a
            .em_final
            .map(|em| (sc.controller.xmd - em - sc.controller.x0) * c.last.theta_dk)
            .filter(|v| v.is_finite());
        let (final_status, safe_stop) = how_it_ended(a, c);
        let steady_state_note = steady_state_note(safe_stop.as_deref(), &final_status);
        let ctrl_topic = a.topics.get(crate::recording::run_data::topics::CONTROLLER);
        let lat = &a.latencies;

        Ok(Summary {
            scenario: sc.name.clone(),
            mode: sc.mode.name().to_string(),
            controller: controller_name(a, c, sc),
            duration_s: t_end - p.first_t,
            planned_duration_s: sc.duration_s,
            control_rate_hz: sc.timing.control_rate_hz(),
            achieved_control_rate_hz: achieved_control_rate_hz(a),
            cycles: ctrl_topic.map_or(0, |t| t.messages + t.gaps),
            first_contact_s: p.first_contact_s,
            contact_fraction_last_2s: contact_fraction(a, window_start),
            steady_window_start_s: window_start,
            steady_state_valid: steady_state_note.is_none(),
            steady_state_note,
            em_peak_m: peak_abs_of(em()),
            er1_peak_m: peak_abs_of(er().map(|s| s.er1)),
            er2_peak_m: peak_abs_of(er().map(|s| s.er2)),
            em_rms_m: rms_of(em()),
            er1_rms_m: rms_of(er().map(|s| s.er1)),
            er2_rms_m: rms_of(er().map(|s| s.er2)),
            em_final_m: a.em_final,
            er1_final_m: a.er_final.map(|e| e.0),
            er2_final_m: a.er_final.map(|e| e.1),
            theta_dk_final: c.last.theta_dk,
            theta_dk_true: sc.plant.theta_dk_true(),
            theta_r_final: c.last.theta_r,
            theta_r_true: sc.plant.theta_r_true(),
            impact_force_peak_n: p.impact_force_peak,
            torque_computed_peak_nm: c.torque_computed_peak,
            torque_applied_peak_nm: c.torque_applied_peak,
            amp_torque_peak_nm: p.amp_torque_peak,
            saturated_fraction: c.saturated as f64 / c.records as f64,
            deadline_misses: c.last.overruns,
            final_status,
            safe_stop,
            amp_fault_s: p.amp_fault.map(|f| f.0),
            amp_fault: p.amp_fault.map(|f| amp_fault_name(f.1).to_string()),
            recorded_messages: a.topics.values().map(|t| t.messages).sum(),
            dropped_messages: a.topics.values().map(|t| t.gaps).sum(),
            topics: topic_counts(a),
            latency_ns: LatencySummary::of(lat),
            timing: TimingCounts::of(
                a,
                lat.sensor_to_command.count(),
                c.late_reads,
                c.old_window_reads,
            ),
            recording_incomplete: None,
            page_faults: a.events.page_faults,
            non_finite: a.non_finite.list(),
            overridden: sc.overridden.clone(),
            steady_halves_m: steady_halves(a, window_start, t_end),
            yd_theta_dk_final_m,
            box_readiness: a.events.box_readiness.clone(),
        })
    }

    /// The summary as pretty-printed JSON (the content of `summary.json`).
    pub fn to_json_pretty(&self) -> Result<String, AnalysisError> {
        Ok(serde_json::to_string_pretty(self)?)
    }
}

/// The scenario, the plant's facts and the controller's of `a`, or what is missing.
fn required_parts(a: &Analysis) -> Result<(&Scenario, &PlantFacts, &CtrlFacts), AnalysisError> {
    let sc = a.scenario.as_ref().ok_or(AnalysisError::MissingScenario)?;
    let Some(p) = &a.plant else {
        let untimed = a.non_finite.messages_of::<PlantTruth>("time_s");
        if untimed > 0 {
            return Err(AnalysisError::NoPlantTime { messages: untimed });
        }
        return Err(AnalysisError::MissingData {
            what: "plant truth (/msr/plant)",
        });
    };
    let Some(c) = &a.ctrl else {
        return Err(AnalysisError::MissingData {
            what: "controller telemetry (/msr/controller)",
        });
    };
    Ok((sc, p, c))
}

/// The fraction of the plant samples from `window_start` on that are in contact (0 when
/// there is none).
fn contact_fraction(a: &Analysis, window_start: f64) -> f64 {
    let in_window = || a.plant_tail.iter().filter(|s| s.t >= window_start);
    let n_window = in_window().count();
    if n_window == 0 {
        0.0
    } else {
        in_window().filter(|s| s.contact).count() as f64 / n_window as f64
    }
}

/// Mean |e| over each half of the steady-state window `window_start..=t_end`.
fn steady_halves(a: &Analysis, window_start: f64, t_end: f64) -> SteadyHalves {
    let in_window = || a.plant_tail.iter().filter(|s| s.t >= window_start);
    let er = || a.er_tail.iter().filter(|s| s.t >= window_start);
    let mid = window_start + 0.5 * (t_end - window_start);
    let halves = |first: Option<f64>, second: Option<f64>| first.zip(second).map(|(a, b)| [a, b]);
    SteadyHalves {
        em: halves(
            mean_abs_of(in_window().filter(|s| s.t < mid).map(|s| s.em)),
            mean_abs_of(in_window().filter(|s| s.t >= mid).map(|s| s.em)),
        ),
        er1: halves(
            mean_abs_of(er().filter(|s| s.t < mid).map(|s| s.er1)),
            mean_abs_of(er().filter(|s| s.t >= mid).map(|s| s.er1)),
        ),
        er2: halves(
            mean_abs_of(er().filter(|s| s.t < mid).map(|s| s.er2)),
            mean_abs_of(er().filter(|s| s.t >= mid).map(|s| s.er2)),
        ),
    }
}

/// Cycles per second of the controller's timed records (none with fewer than two).
fn achieved_control_rate_hz(a: &Analysis) -> Option<f64> {
    match a.timed {
        Some(t) if t.count >= 2 && t.last > t.first => {
            Some((t.count - 1) as f64 / (t.last - t.first))
        }
        _ => None,
    }
}

/// The controller's final status and its safe stop, if it made one.
///
/// The controller's stop event says how it ended: its last telemetry record was
/// published before an interrupt (SIGINT/SIGTERM) or a refinement (stale sensor → plant
/// gone) was decided, and would still say "running" or the earlier status.
fn how_it_ended(a: &Analysis, c: &CtrlFacts) -> (String, Option<String>) {
    let stop = a.events.controller_stop.as_ref();
    let final_status = stop
        .map(|(status, _)| status.clone())
        .unwrap_or_else(|| status_name(c.last.status));
    let safe_stop = match stop {
        Some((status, true)) => Some(status.clone()),
        _ => c
            .last_safe_stop
            .map(|st| st.name().to_string())
            .or_else(|| a.events.safe_stop.clone()),
    };
    (final_status, safe_stop)
}

/// Why the steady-state window is not the controller's steady state, if it is not.
///
/// The controller drove the whole window only if it finished: after a safe stop or an
/// interrupt the plant ran on with the arm unforced (|em| 41 mm was once reported as the
/// steady state of a run that had stopped 2 s before its end).
fn steady_state_note(safe_stop: Option<&str>, final_status: &str) -> Option<String> {
    match (safe_stop, final_status) {
        (Some(reason), _) => Some(format!(
            "the controller made a safe stop ({reason}) before the end: the window is of the unforced arm"
        )),
        (None, "finished") => None,
        (None, other) => Some(format!(
            "the controller did not finish (final status {other}): the window is not its steady state"
        )),
    }
}

/// Messages and gaps per recorded topic.
fn topic_counts(a: &Analysis) -> BTreeMap<String, TopicCounts> {
    a.topics
        .iter()
        .map(|(k, v)| {
            (
                k.to_string(),
                TopicCounts {
                    messages: v.messages,
                    gaps: v.gaps,
                },
            )
        })
        .collect()
}

/// The law the controller announced (a controller of the user's names its own); else the
/// one its telemetry's law code names, else the scenario's.
fn controller_name(a: &Analysis, c: &CtrlFacts, sc: &Scenario) -> String {
    match &a.events.announced_law {
        Some((law, _)) => law.clone(),
        None => LawKind::from_code(c.first_law)
            .map(LawKind::name)
            .unwrap_or(sc.controller.law.name())
            .to_string(),
    }
}

/// Largest |v|, ignoring non-finite values; `None` if there is none.
fn peak_abs_of(values: impl Iterator<Item = f64>) -> Option<f64> {
    values
        .filter(|v| v.is_finite())
        .map(f64::abs)
        .reduce(f64::max)
}

/// Mean |v|, ignoring non-finite values; `None` if there is none.
fn mean_abs_of(values: impl Iterator<Item = f64>) -> Option<f64> {
    let (mut sum, mut n) = (0.0, 0u64);
    for v in values.filter(|v| v.is_finite()) {
        sum += v.abs();
        n += 1;
    }
    (n > 0).then(|| sum / n as f64)
}

/// RMS, ignoring non-finite values; `None` if there is none.
fn rms_of(values: impl Iterator<Item = f64>) -> Option<f64> {
    let (mut sum, mut n) = (0.0, 0u64);
    for v in values.filter(|v| v.is_finite()) {
        sum += v * v;
        n += 1;
    }
    (n > 0).then(|| (sum / n as f64).sqrt())
}
