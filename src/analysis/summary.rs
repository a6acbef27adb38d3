//! The run summary (`summary.json`): a deterministic function of the recorded data.
//!
//! Errors use the plant **truth** (em = xmd − xm, er = xrd − xr with the true xm, xr);
//! estimates, torques and timing come from the controller telemetry. All values are SI
//! (m, s, N, N·m); latencies are integer nanoseconds.

use super::AnalysisError;
use super::series::{RunSeries, SeqIndex, peak_abs, peak_abs_since, rms_since};
use crate::run_data::RunData;
use msr_shared::config::TimeMode;
use msr_shared::histogram::Histogram;
use msr_shared::wire::{ControllerStatus, amp, law, read};
use serde::{Deserialize, Serialize};
use std::collections::BTreeMap;

/// Length of the steady-state window at the end of the run, s.
pub const STEADY_WINDOW_S: f64 = 2.0;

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
    fn from_run(run: &RunData, commands_applied: u64) -> Self {
        let plant_stop = run.events.iter().rev().find(|e| {
            e.get("source").and_then(|v| v.as_str()) == Some("plant-daemon")
                && e.get("kind").and_then(|v| v.as_str()) == Some("stop")
        });
        let field = |name: &str| {
            plant_stop
                .and_then(|e| e.get(name))
                .and_then(|v| v.as_u64())
        };
        let realtime = run
            .scenario
            .as_ref()
            .is_some_and(|s| s.mode == TimeMode::Realtime);
        let rt_field = |name: &str| field(name).filter(|_| realtime);
        let flags = |bit: u16, not: u16| {
            run.controller
                .iter()
                .filter(|c| {
                    c.read_flags & u32::from(bit) != 0 && c.read_flags & u32::from(not) == 0
                })
                .count() as u64
        };
        TimingCounts {
            commands_sent: run.command.len() as u64
                + crate::run_data::sequence_gaps(run.command.iter().map(|c| c.header.seq)),
            commands_applied,
            late_commands: field("late_commands"),
            windows: rt_field("windows"),
            unread_windows: rt_field("unread_windows"),
            late_reads: flags(read::LATE | read::EARLY, read::OLD_WINDOW),
            old_window_reads: flags(read::OLD_WINDOW, 0),
        }
    }
}

/// The latency histograms of a run (shared with the latency figure).
#[derive(Clone)]
pub(crate) struct Latencies {
    pub wake_lateness: Histogram,
    pub compute: Histogram,
    pub sensor_to_command: Histogram,
    pub sample_age: Histogram,
    pub command_transport: Histogram,
    pub sensor_transport: Histogram,
    pub period_jitter: Histogram,
    /// Wake-lateness samples that were negative (early) and clamped to 0.
    pub early_wakes: u64,
}

impl Latencies {
    pub fn from_run(run: &RunData) -> Self {
        let mut l = Latencies {
            wake_lateness: Histogram::new(),
            compute: Histogram::new(),
            sensor_to_command: Histogram::new(),
            sample_age: Histogram::new(),
            command_transport: Histogram::new(),
            sensor_transport: Histogram::new(),
            period_jitter: Histogram::new(),
            early_wakes: 0,
        };
        let period_ns = run
            .scenario
            .as_ref()
            .map(|sc| msr_shared::clock::secs_to_ns(sc.timing.control_period_s) as i64);
        // The last frame sent with a sequence number gives its send time (a duplicated
        // frame is sent again later); each frame is counted once, at its first reader.
        let frame_sent = SeqIndex::new_last_wins(run.sensor.iter().map(|f| f.header.seq));
        let first_reader = SeqIndex::new(run.controller.iter().map(|c| c.sensor_seq));
        let mut prev: Option<&msr_shared::wire::ControllerTelemetry> = None;
        for (i, c) in run.controller.iter().enumerate() {
            if c.wake_lateness_ns < 0 {
                l.early_wakes += 1;
            }
            l.wake_lateness.record_signed(c.wake_lateness_ns);
            l.compute.record(c.compute_ns);
            l.sample_age.record_signed(c.sample_age_ns);
            // A frame sent after the read is the plant's record of a realtime read from its
            // window, not a transport: only frames sent before the read count.
            if first_reader.get(c.sensor_seq) == Some(i)
                && let Some(sent) = frame_sent
                    .get(c.sensor_seq)
                    .map(|f| run.sensor[f].header.stamp_ns)
                && sent != 0
                && sent <= c.read_ns
            {
                l.sensor_transport.record(c.read_ns.saturating_sub(sent));
            }
            // Consecutive realtime cycles (deadline set) give one period each.
            if let (Some(p), Some(t)) = (prev, period_ns)
                && c.deadline_ns != 0
                && p.deadline_ns != 0
                && c.header.seq == p.header.seq + 1
            {
                let actual = c.read_ns as i64 - p.read_ns as i64;
                l.period_jitter.record((actual - t).unsigned_abs());
            }
            prev = Some(c);
        }
        let first_apply = SeqIndex::new(run.plant.iter().map(|p| p.command_seq));
        for (i, p) in run.plant.iter().enumerate() {
            if p.command_seq == u64::MAX || p.command_applied_ns == 0 {
                continue;
            }
            if first_apply.get(p.command_seq) == Some(i) {
                l.sensor_to_command
                    .record(p.command_applied_ns.saturating_sub(p.command_sample_ns));
                if p.command_received_ns != 0 && p.command_sent_ns != 0 {
                    l.command_transport
                        .record(p.command_received_ns.saturating_sub(p.command_sent_ns));
                }
            }
        }
        l
    }
}

fn law_name(code: u32) -> Option<&'static str> {
    match code {
        law::ADAPTIVE => Some("adaptive"),
        law::PD => Some("pd"),
        _ => None,
    }
}

fn status_name(code: u32) -> String {
    ControllerStatus::from_code(code)
        .map(|s| s.name().to_string())
        .unwrap_or_else(|| format!("unknown-{code}"))
}

/// The last stop event of the controller (`{"source": "controller", "kind": "stop",
/// "status": ..., "safe_stop": ...}`): its status name and whether it was a safe stop.
fn controller_stop_event(events: &[serde_json::Value]) -> Option<(&str, bool)> {
    events.iter().rev().find_map(|e| {
        if e.get("source")?.as_str()? != "controller" || e.get("kind")?.as_str()? != "stop" {
            return None;
        }
        let status = e.get("status")?.as_str()?;
        let safe = e
            .get("safe_stop")
            .and_then(serde_json::Value::as_bool)
            .unwrap_or(false);
        Some((status, safe))
    })
}

/// A safe-stop reason from the events: an event whose `kind` is `safe_stop`/`safe-stop`
/// (any case), taking its `reason` (or `status`) string, else the kind itself.
fn safe_stop_from_events(events: &[serde_json::Value]) -> Option<String> {
    events.iter().find_map(|e| {
        let kind = e.get("kind")?.as_str()?;
        let k = kind.to_ascii_lowercase().replace('-', "_");
        if k != "safe_stop" && k != "safestop" {
            return None;
        }
        let reason = ["reason", "status"]
            .iter()
            .find_map(|f| e.get(*f).and_then(|v| v.as_str()));
        Some(reason.unwrap_or(kind).to_string())
    })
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
    /// Computes the summary of a run. Fails when the run has no scenario, no plant truth
    /// or no controller telemetry, naming what is missing.
    pub fn from_run(run: &RunData) -> Result<Summary, AnalysisError> {
        let sc = run
            .scenario
            .as_ref()
            .ok_or(AnalysisError::MissingScenario)?;
        let s = RunSeries::new(run, sc.controller.xmd, sc.controller.xrd2);
        Self::from_parts(run, &s, &Latencies::from_run(run))
    }

    /// [`Summary::from_run`] with the run's series (made with the scenario's set points)
    /// and latency histograms given, so the figures can share them.
    pub(crate) fn from_parts(
        run: &RunData,
        s: &RunSeries,
        lat: &Latencies,
    ) -> Result<Summary, AnalysisError> {
        let sc = run
            .scenario
            .as_ref()
            .ok_or(AnalysisError::MissingScenario)?;
        let (Some(first_p), Some(last_p)) = (run.plant.first(), run.plant.last()) else {
            return Err(AnalysisError::MissingData {
                what: "plant truth (/msr/plant)",
            });
        };
        let (Some(first_c), Some(last_c)) = (run.controller.first(), run.controller.last()) else {
            return Err(AnalysisError::MissingData {
                what: "controller telemetry (/msr/controller)",
            });
        };
        let t_end = last_p.time_s;
        let window_start = (t_end - STEADY_WINDOW_S).max(first_p.time_s);

        let in_window: Vec<_> = run
            .plant
            .iter()
            .filter(|p| p.time_s >= window_start)
            .collect();
        let contact_fraction_last_2s = if in_window.is_empty() {
            0.0
        } else {
            in_window.iter().filter(|p| p.contact_force > 0.0).count() as f64
                / in_window.len() as f64
        };

        let achieved_control_rate_hz = match (s.t_ctrl.first(), s.t_ctrl.last()) {
            (Some(a), Some(b)) if s.t_ctrl.len() >= 2 && b > a => {
                Some((s.t_ctrl.len() - 1) as f64 / (b - a))
            }
            _ => None,
        };

        let torque_peak = |f: fn(&msr_shared::wire::ControllerTelemetry) -> [f64; 2]| {
            [0, 1].map(|j| peak_abs(run.controller.iter().map(|c| f(c)[j])))
        };
        let saturated = run
            .controller
            .iter()
            .filter(|c| c.tau_applied != c.tau_computed)
            .count();

        // The controller's stop event says how it ended: its last telemetry record was
        // published before an interrupt (SIGINT/SIGTERM) or a refinement (stale sensor →
        // plant gone) was decided, and would still say "running" or the earlier status.
        let stop = controller_stop_event(&run.events);
        let final_status = stop
            .map(|(status, _)| status.to_string())
            .unwrap_or_else(|| status_name(last_c.status));
        let safe_stop = match stop {
            Some((status, true)) => Some(status.to_string()),
            _ => run
                .controller
                .iter()
                .rev()
                .find_map(|c| {
                    ControllerStatus::from_code(c.status)
                        .filter(|st| st.is_safe_stop())
                        .map(|st| st.name().to_string())
                })
                .or_else(|| safe_stop_from_events(&run.events)),
        };

        let amp_fault = run.plant.iter().find_map(|p| {
            let bits = p.amp_status[0] | p.amp_status[1];
            (bits & amp::FAULT != 0).then(|| (p.time_s, amp_fault_name(bits).to_string()))
        });

        let topics = run
            .stats()
            .into_iter()
            .map(|(k, v)| {
                (
                    k.to_string(),
                    TopicCounts {
                        messages: v.messages,
                        gaps: v.gaps,
                    },
                )
            })
            .collect();

        let controller = law_name(first_c.law)
            .unwrap_or(sc.controller.law.name())
            .to_string();

        Ok(Summary {
            scenario: sc.name.clone(),
            mode: sc.mode.name().to_string(),
            controller,
            duration_s: t_end - first_p.time_s,
            planned_duration_s: sc.duration_s,
            control_rate_hz: sc.timing.control_rate_hz(),
            achieved_control_rate_hz,
            cycles: run.controller.len() as u64
                + crate::run_data::sequence_gaps(run.controller.iter().map(|c| c.header.seq)),
            first_contact_s: run
                .plant
                .iter()
                .find(|p| p.contact_force > 0.0)
                .map(|p| p.time_s),
            contact_fraction_last_2s,
            steady_window_start_s: window_start,
            em_peak_m: peak_abs_since(&s.t_plant, &s.em, window_start),
            er1_peak_m: peak_abs_since(&s.t_er, &s.er1, window_start),
            er2_peak_m: peak_abs_since(&s.t_er, &s.er2, window_start),
            em_rms_m: rms_since(&s.t_plant, &s.em, window_start),
            er1_rms_m: rms_since(&s.t_er, &s.er1, window_start),
            er2_rms_m: rms_since(&s.t_er, &s.er2, window_start),
            em_final_m: s.em.last().copied(),
            er1_final_m: s.er1.last().copied(),
            er2_final_m: s.er2.last().copied(),
            theta_dk_final: last_c.theta_dk,
            theta_dk_true: sc.plant.theta_dk_true(),
            theta_r_final: last_c.theta_r,
            theta_r_true: sc.plant.theta_r_true(),
            impact_force_peak_n: peak_abs(run.plant.iter().map(|p| p.contact_force)),
            torque_computed_peak_nm: torque_peak(|c| c.tau_computed),
            torque_applied_peak_nm: torque_peak(|c| c.tau_applied),
            amp_torque_peak_nm: [0, 1]
                .map(|j| peak_abs(run.plant.iter().map(|p| p.tau_applied[j]))),
            saturated_fraction: saturated as f64 / run.controller.len() as f64,
            deadline_misses: last_c.overruns,
            final_status,
            safe_stop,
            amp_fault_s: amp_fault.as_ref().map(|a| a.0),
            amp_fault: amp_fault.map(|a| a.1),
            recorded_messages: run.recorded_messages(),
            dropped_messages: run.dropped_messages(),
            topics,
            latency_ns: LatencySummary {
                wake_lateness: LatencyStats::of(&lat.wake_lateness),
                compute: LatencyStats::of(&lat.compute),
                sensor_to_command: LatencyStats::of(&lat.sensor_to_command),
                sample_age: LatencyStats::of(&lat.sample_age),
                command_transport: LatencyStats::of(&lat.command_transport),
                sensor_transport: LatencyStats::of(&lat.sensor_transport),
                period_jitter: LatencyStats::of(&lat.period_jitter),
            },
            timing: TimingCounts::from_run(run, lat.sensor_to_command.count()),
        })
    }

    /// The summary as pretty-printed JSON (the content of `summary.json`).
    pub fn to_json_pretty(&self) -> Result<String, AnalysisError> {
        Ok(serde_json::to_string_pretty(self)?)
    }
}
