//! `msr-hil replay --closed-loop`: re-simulation of a recorded realtime run, closed loop.
//!
//! Given the instants a realtime run read its sensors at and sent its commands at, the
//! plant is deterministic (docs/model.md §3.6): the registers of a read are those of the
//! plant's look-ahead at the read instant, from the commands already taken, and each
//! command acts at its send instant. So the recorded read and send instants (controller
//! telemetry `read_ns`, `sensor_sample_ns`, `command_sent_ns`, `read_flags`) are fed, in
//! one process, to the plant model and the controller's cycle engine, each command the
//! engine computes goes back to the plant at its recorded send instant, and every
//! register, plant truth, command and telemetry record is compared bit for bit with the
//! recording (wall-clock fields excepted). The first cycle and field that differ are
//! named.
//!
//! With other gains (`--config`) it is a closed-loop what-if: the same controller timing,
//! and the robot reacts to the other commands.

use crate::recording::run_data::{RunData, topics};
use crate::tools::cycles::{CycleReplayer, Divergence, first_difference};
use anyhow::{Context, bail};
use msr_shared::Scenario;
use msr_shared::clock::secs_to_ns;
use msr_shared::config::TimeMode;
use msr_shared::wire::{
    Command, PlantTruth, RegisterEntry, SensorFrame, board, read, window_geometry,
};
use plant_daemon::plant::Plant;
use std::collections::{BTreeMap, HashMap};

/// What a closed-loop re-simulation found.
#[derive(Debug, Clone)]
pub struct ResimOutcome {
    /// Cycles re-simulated.
    pub cycles: u64,
    /// Cycles where a register, truth, command or telemetry record differs.
    pub differing_cycles: u64,
    /// Plant truth records compared (those of the reads the plant recorded).
    pub truths_compared: u64,
    /// The first difference.
    pub first: Option<Divergence>,
    /// Recorded tuning changes applied.
    pub tuning_applied: usize,
    /// The re-simulated run: the frames read, the truth at each read, the commands and
    /// telemetry (with the recorded wall-clock stamps), and the scenario.
    pub replayed: RunData,
}

/// Why a run cannot be re-simulated, said before anything is computed.
fn check(run: &RunData, sc: &Scenario) -> anyhow::Result<()> {
    let attached = run
        .metadata
        .get(crate::recording::mcap_io::RUN_METADATA)
        .and_then(|m| m.get("attached"));
    if attached.is_some_and(|a| a == "true") {
        bail!(
            "the run was recorded attached to a standing plant daemon (`msr-hil run \
             --attach`): its plant started where the daemon's stood, not at the scenario's \
             initial state, so a closed-loop re-simulation cannot rebuild it; use the \
             open-loop replay (without --closed-loop)"
        );
    }
    if sc.mode != TimeMode::Realtime {
        bail!(
            "closed-loop re-simulation is for realtime runs; a lockstep run is already \
             deterministic: run it again (`msr-hil run --config <run>/scenario.toml`)"
        );
    }
    if !sc.faults.is_empty() {
        bail!(
            "the run injected faults ({}); closed-loop re-simulation does not replay fault \
             injection yet: use the open-loop replay (without --closed-loop)",
            sc.faults.len()
        );
    }
    if run.controller.is_empty() {
        bail!("the run has no controller telemetry (/msr/controller): nothing to re-simulate");
    }
    if run.controller.iter().any(|t| t.command_sent_ns == 0) {
        bail!(
            "the telemetry has no command send instants (command_sent_ns): the recording \
             is from a version before realtime I/O; it cannot be re-simulated"
        );
    }
    Ok(())
}

/// Re-simulates `run` closed loop with `scenario` (the recorded one, or a what-if).
/// `recorded` is the scenario the run was made with (its plant and devices are what the
/// registers are compared against).
pub fn resimulate(
    run: &RunData,
    scenario: &Scenario,
    apply_tuning: bool,
) -> anyhow::Result<ResimOutcome> {
    let recorded_sc = run
        .scenario
        .as_ref()
        .context("the recording has no scenario metadata")?;
    check(run, recorded_sc)?;
    let first_frame = run.sensor.first().context(
        "the run has no sensor frames (/msr/sensor): the plant's clock origin is unknown",
    )?;
    let t0 = first_frame
        .sample_ns
        .checked_sub(first_frame.plant_time_ns)
        .context("the first sensor frame's sample instant is before its plant time")?;
    let period_ns = secs_to_ns(scenario.timing.control_period_s).max(1);
    let (step, _) = window_geometry(period_ns);
    let amp_delay_ns = secs_to_ns(scenario.devices.amp_delay_s);

    let mut frames: HashMap<u64, &SensorFrame> = HashMap::with_capacity(run.sensor.len());
    for f in &run.sensor {
        frames.entry(f.header.seq).or_insert(f);
    }
    let mut truths: HashMap<u64, &PlantTruth> = HashMap::with_capacity(run.plant.len());
    let mut applied: HashMap<u64, u64> = HashMap::with_capacity(run.plant.len());
    for p in &run.plant {
        truths.entry(p.header.seq).or_insert(p);
        if p.command_seq != u64::MAX && p.command_applied_ns != 0 {
            applied.entry(p.command_seq).or_insert(p.command_applied_ns);
        }
    }
    let mut commands: HashMap<u64, &Command> = HashMap::with_capacity(run.command.len());
    for c in &run.command {
        commands.entry(c.header.seq).or_insert(c);
    }

    let mut plant = Plant::new(scenario)?;
    plant.set_clock_origin(t0);
    // The plant before it took the last command: a read the plant prepared too late was
    // served from it.
    let mut before_last = plant.clone();
    let mut cycles = CycleReplayer::new(run, scenario, apply_tuning);
    let mut windows_begun = 0u64;
    let mut frame = SensorFrame::default();
    let mut out = RunData {
        scenario: Some(scenario.clone()),
        metadata: BTreeMap::new(),
        ..Default::default()
    };
    let mut first: Option<Divergence> = None;
    let mut differing = 0u64;
    let mut truths_compared = 0u64;

    for (i, rec) in run.controller.iter().enumerate() {
        let plant_time_s = rec.sensor_sample_ns.saturating_sub(t0) as f64 * 1e-9;
        let mut diffs: Vec<(&'static str, crate::tools::cycles::FieldDiff)> = Vec::new();
        let held = rec.read_flags as u16 & read::HELD != 0;
        if !held {
            let seq = rec.sensor_seq;
            let recorded = frames.get(&seq).copied();
            // One noise draw (and sensor-hook sample) per window, in publication order.
            while windows_begun <= seq {
                plant.begin_sample();
                before_last.begin_sample();
                windows_begun += 1;
            }
            let at = rec.sensor_sample_ns.saturating_sub(t0);
            let extra = recorded.map_or(0, |f| f.board_flags & board::END_OF_RUN);
            let late_window = recorded.is_some_and(|f| f.read_flags & read::OLD_WINDOW != 0);
            let mut one = [RegisterEntry::default(); 1];
            let source = if late_window {
                &mut before_last
            } else {
                &mut plant
            };
            source.fill_window(at, step, &mut one, extra, seq);
            let e = one[0];
            frame = SensorFrame {
                header: msr_shared::wire::Header {
                    seq,
                    stamp_ns: recorded.map_or(0, |f| f.header.stamp_ns),
                },
                sample_ns: rec.sensor_sample_ns,
                plant_time_ns: at,
                resolver_counts: e.resolver_counts,
                amp_status: [u32::from(e.amp_status[0]), u32::from(e.amp_status[1])],
                board_flags: e.board_flags,
                lvdt_code: e.lvdt_code,
                read_flags: recorded.map_or(0, |f| f.read_flags),
            };
            if let Some(f) = recorded
                && let Some(d) = first_difference(f, &frame)
            {
                diffs.push((topics::SENSOR, d));
            }
            // The truth of the read instant, as the plant recorded it: before it took the
            // command computed from this read.
            let read_plant = rec.read_ns.saturating_sub(t0);
            let mut truth = plant.truth_at(read_plant, seq);
            let was_read = recorded.is_some_and(|f| f.read_flags & read::UNREAD == 0);
            if let Some(t) = truths.get(&seq).filter(|_| was_read) {
                truth.header.stamp_ns = t.header.stamp_ns;
                truths_compared += 1;
                if let Some(d) = first_difference(*t, &truth) {
                    diffs.push((topics::PLANT, d));
                }
            }
            out.sensor.push(frame);
            out.plant.push(truth);
        }

        let (mut c, t) = cycles.cycle(i, rec, &frame)?;
        c.read_ns = rec.read_ns;
        c.header.stamp_ns = rec.command_sent_ns;
        if let Some(rc) = commands.get(&c.header.seq)
            && let Some(d) = first_difference(*rc, &c)
        {
            diffs.push((topics::COMMAND, d));
        }
        if let Some(d) = first_difference(rec, &t) {
            diffs.push((topics::CONTROLLER, d));
        }

        // The command goes to the plant at its recorded instant: its send stamp, or later
        // if the recording shows it acted later (a late command).
        let mut send = rec.command_sent_ns.saturating_sub(t0);
        if let Some(a) = applied.get(&c.header.seq) {
            send = send.max(a.saturating_sub(t0).saturating_sub(amp_delay_ns));
        }
        before_last = plant.clone();
        plant.receive_at(&c, send, rec.command_sent_ns);
        plant.advance_to(send);

        if !diffs.is_empty() {
            differing += 1;
            if first.is_none() {
                let (topic, diff) = diffs.swap_remove(0);
                first = Some(Divergence {
                    cycle: i as u64,
                    plant_time_s,
                    topic,
                    diff,
                });
            }
        }
        out.command.push(c);
        out.controller.push(t);
    }
    Ok(ResimOutcome {
        cycles: run.controller.len() as u64,
        differing_cycles: differing,
        truths_compared,
        first,
        tuning_applied: cycles.tuning_applied,
        replayed: out,
    })
}
