//! Whether a campaign entry's recording holds every stream of every process that ran,
//! from its first message to its last, as the processes' own stop events count them.
//!
//! Sequence gaps show only what is missing between two recorded messages of a stream; a
//! stream the recorder never received (a publisher that came and went while the recorder
//! was starved of the CPU: iceoryx2 hands nothing to a subscriber that never looked while
//! the publisher lived), or whose first or last messages it lost, has none. So:
//!
//! * the plant daemon's truth samples run from seq 0 to the `frames` its stop event counts
//!   (and so do its sensor frames, unless the fault acts on them), and in lockstep its stop
//!   is the end of the run (`reason: end`), not a signal;
//! * each controller's telemetry runs from seq 0 to the `cycles` its stop event counts, and
//!   its commands from seq 0 to its FINAL command;
//! * each process's start and stop events are there.
//!
//! A process whose end the fault takes out of the recording ([`LostEnd`]) is checked up to
//! where it was cut; under a fault that may starve the recorder ([`ExpectedGaps::Any`])
//! only the presence of each stream and of the stop events is.

use crate::recording::run_data::{RunData, topics};
use msr_shared::faults::{CampaignClass, ExpectedGaps, LostEnd};
use msr_shared::wire::cmd;

/// One publisher's run of a stream, split where the sequence number starts again (a new
/// controller): its first and last sequence number, messages, and the last one's flags.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
struct Segment {
    first: u64,
    last: u64,
    count: u64,
    last_flags: u32,
}

fn segments(items: impl Iterator<Item = (u64, u32)>) -> Vec<Segment> {
    let mut v: Vec<Segment> = Vec::new();
    for (seq, flags) in items {
        match v.last_mut() {
            Some(s) if seq > s.last => {
                s.last = seq;
                s.count += 1;
                s.last_flags = flags;
            }
            _ => v.push(Segment {
                first: seq,
                last: seq,
                count: 1,
                last_flags: flags,
            }),
        }
    }
    v
}

/// The events of `source` of `kind`.
fn events<'a>(
    run: &'a RunData,
    source: &'a str,
    kind: &'a str,
) -> impl Iterator<Item = &'a serde_json::Value> + 'a {
    run.events
        .iter()
        .filter(move |e| e["source"] == source && e["kind"] == kind)
}

/// What the recording of an entry run with `class` (in lockstep if `lockstep`) lacks, one
/// sentence each; empty when it is complete.
pub fn missing(run: &RunData, class: &CampaignClass, lockstep: bool) -> Vec<String> {
    let mut out = Vec::new();
    let loose = class.gaps == ExpectedGaps::Any;
    for (topic, n) in [
        (topics::SENSOR, run.sensor.len()),
        (topics::COMMAND, run.command.len()),
        (topics::CONTROLLER, run.controller.len()),
        (topics::PLANT, run.plant.len()),
    ] {
        if n == 0 {
            out.push(format!("{topic}: no message recorded"));
        }
    }
    for source in ["plant-daemon", "controller"] {
        if events(run, source, "start").next().is_none() {
            out.push(format!("no start event of the {source}"));
        }
    }
    plant(run, class, lockstep, loose, &mut out);
    controllers(run, class, loose, &mut out);
    out
}

/// The plant daemon's streams, to the frames its stop event counts.
fn plant(run: &RunData, class: &CampaignClass, lockstep: bool, loose: bool, out: &mut Vec<String>) {
    let Some(stop) = events(run, "plant-daemon", "stop").last() else {
        if class.lost_end != LostEnd::Plant {
            out.push(
                "no stop event of the plant daemon: the end of its streams is not in the \
                 recording"
                    .into(),
            );
        }
        return;
    };
    if lockstep && stop["reason"] != "end" {
        out.push(format!(
            "the plant daemon stopped before the end of the run (its stop: {})",
            stop["reason"]
        ));
    }
    let Some(frames) = stop["frames"].as_u64().filter(|_| !loose) else {
        return;
    };
    let span = |topic: &str, first: Option<u64>, max: Option<u64>, count: Option<usize>| {
        let whole = first == Some(0)
            && max == frames.checked_sub(1)
            && count.is_none_or(|c| c as u64 == frames);
        (!whole && frames > 0).then(|| {
            format!(
                "{topic}: {} recorded of the plant daemon's {frames} (seq {} to {})",
                count.map_or("not every message".to_string(), |c| c.to_string()),
                first.map_or("–".into(), |f| f.to_string()),
                max.map_or("–".into(), |m| m.to_string()),
            )
        })
    };
    let seqs = |v: &mut dyn Iterator<Item = u64>| {
        let (mut first, mut max) = (None, None);
        for s in v {
            first.get_or_insert(s);
            max = Some(max.map_or(s, |m: u64| m.max(s)));
        }
        (first, max)
    };
    let (first, max) = seqs(&mut run.plant.iter().map(|p| p.header.seq));
    out.extend(span(topics::PLANT, first, max, Some(run.plant.len())));
    // Frames the fault drops, delays or repeats are not all there, nor in order.
    if class.gaps == ExpectedGaps::None {
        let (first, max) = seqs(&mut run.sensor.iter().map(|f| f.header.seq));
        out.extend(span(topics::SENSOR, first, max, None));
    }
}

/// Each controller's streams: telemetry to the cycles its stop event counts, commands to
/// its FINAL command.
fn controllers(run: &RunData, class: &CampaignClass, loose: bool, out: &mut Vec<String>) {
    let telemetry = segments(run.controller.iter().map(|t| (t.header.seq, 0)));
    let commands = segments(run.command.iter().map(|c| (c.header.seq, c.flags)));
    let stops: Vec<&serde_json::Value> = events(run, "controller", "stop").collect();
    let lost = usize::from(class.lost_end == LostEnd::Controller);
    let ran = telemetry.len().max(1);
    if stops.len() + lost < ran {
        out.push(format!(
            "no stop event of the controller{}: the end of its streams is not in the \
             recording",
            if ran > 1 {
                format!(" ({} of {ran} controllers stopped)", stops.len())
            } else {
                String::new()
            }
        ));
    }
    if loose {
        return;
    }
    for (topic, segs) in [
        (topics::CONTROLLER, &telemetry),
        (topics::COMMAND, &commands),
    ] {
        if let Some(s) = segs.iter().find(|s| s.first != 0) {
            out.push(format!(
                "{topic}: a controller's first {} messages are missing",
                s.first
            ));
        }
    }
    // The controllers that stopped are the last ones.
    for (seg, stop) in telemetry.iter().rev().zip(stops.iter().rev()) {
        if let Some(cycles) = stop["cycles"].as_u64()
            && (seg.count != cycles || seg.last.checked_add(1) != Some(cycles))
        {
            out.push(format!(
                "{}: {} recorded of the controller's {cycles} cycles",
                topics::CONTROLLER,
                seg.count
            ));
        }
    }
    for seg in commands.iter().rev().take(stops.len()) {
        if seg.last_flags & cmd::FINAL == 0 {
            out.push(format!(
                "{}: the controller's last command (FINAL) is not in the recording",
                topics::COMMAND
            ));
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use msr_shared::faults::FaultKind;
    use msr_shared::wire::{Command, ControllerTelemetry, Header, PlantTruth, SensorFrame};
    use serde_json::json;

    /// A whole lockstep run of `frames` frames whose controller ran `cycles` cycles and
    /// stopped: what every stream and event of a complete recording holds.
    fn whole(frames: u64, cycles: u64) -> RunData {
        let h = |seq| Header { seq, stamp_ns: 0 };
        let mut commands: Vec<Command> = (0..=cycles)
            .map(|k| Command {
                header: h(k),
                ..Command::default()
            })
            .collect();
        if let Some(c) = commands.last_mut() {
            c.flags = cmd::FINAL;
        }
        RunData {
            sensor: (0..frames)
                .map(|k| SensorFrame {
                    header: h(k),
                    ..SensorFrame::default()
                })
                .collect(),
            plant: (0..frames)
                .map(|k| PlantTruth {
                    header: h(k),
                    ..PlantTruth::default()
                })
                .collect(),
            controller: (0..cycles)
                .map(|k| ControllerTelemetry {
                    header: h(k),
                    ..ControllerTelemetry::default()
                })
                .collect(),
            command: commands,
            events: vec![
                json!({"source": "plant-daemon", "kind": "start"}),
                json!({"source": "controller", "kind": "start"}),
                json!({"source": "controller", "kind": "stop", "cycles": cycles}),
                json!({"source": "plant-daemon", "kind": "stop", "frames": frames, "reason": "end"}),
            ],
            ..RunData::default()
        }
    }

    fn class(kind: FaultKind) -> CampaignClass {
        kind.info().campaign
    }

    #[test]
    fn a_whole_recording_lacks_nothing() {
        let run = whole(100, 40);
        assert_eq!(
            missing(&run, &class(FaultKind::LvdtOpen), true),
            Vec::<String>::new()
        );
    }

    /// The controller's publishers came and went while the recorder was starved: its
    /// commands, telemetry and events are all absent, without a single sequence gap.
    #[test]
    fn a_stream_never_received_is_said() {
        let mut run = whole(100, 40);
        run.command.clear();
        run.controller.clear();
        run.events.retain(|e| e["source"] != "controller");
        assert_eq!(crate::recording::run_data::sequence_gaps([0, 1, 2]), 0);
        let m = missing(&run, &class(FaultKind::LvdtOpen), true);
        for want in [
            "/msr/command: no message recorded",
            "/msr/controller: no message recorded",
            "no start event of the controller",
            "no stop event of the controller",
        ] {
            assert!(m.iter().any(|s| s.starts_with(want)), "{want}: {m:?}");
        }
    }

    /// Lost first or last messages leave no gap either.
    #[test]
    fn a_stream_cut_at_its_start_or_end_is_said() {
        let mut run = whole(100, 40);
        run.plant.drain(..3);
        let m = missing(&run, &class(FaultKind::LvdtOpen), true);
        assert_eq!(
            m,
            ["/msr/plant: 97 recorded of the plant daemon's 100 (seq 3 to 99)"],
            "{m:?}"
        );
        let mut run = whole(100, 40);
        run.controller.truncate(30);
        run.command.truncate(30);
        let m = missing(&run, &class(FaultKind::LvdtOpen), true);
        assert_eq!(
            m,
            [
                "/msr/controller: 30 recorded of the controller's 40 cycles",
                "/msr/command: the controller's last command (FINAL) is not in the recording"
            ],
            "{m:?}"
        );
        let mut run = whole(100, 40);
        run.sensor.truncate(90);
        let m = missing(&run, &class(FaultKind::LvdtOpen), true);
        assert_eq!(
            m,
            ["/msr/sensor: not every message recorded of the plant daemon's 100 (seq 0 to 89)"]
        );
    }

    /// A lockstep plant the bench stopped before its last frame did not run the entry.
    #[test]
    fn a_lockstep_plant_stopped_by_a_signal_did_not_run_the_entry() {
        let mut run = whole(100, 40);
        run.events[3]["reason"] = json!("signal");
        let m = missing(&run, &class(FaultKind::LvdtOpen), true);
        assert_eq!(
            m,
            ["the plant daemon stopped before the end of the run (its stop: \"signal\")"]
        );
        // Realtime: the bench ends the plant 2 s after the controller's safe stop.
        assert!(missing(&run, &class(FaultKind::SensorDrop), false).is_empty());
    }

    /// A killed controller's end is not asked for, nor a killed plant's; a restarted
    /// controller's second run is checked to its stop.
    #[test]
    fn a_process_the_fault_kills_is_checked_up_to_its_kill() {
        let mut run = whole(100, 40);
        run.events
            .retain(|e| !(e["source"] == "controller" && e["kind"] == "stop"));
        run.command.truncate(35);
        run.controller.truncate(34);
        assert!(missing(&run, &class(FaultKind::ControllerKill), false).is_empty());
        assert!(!missing(&run, &class(FaultKind::SensorDuplicate), false).is_empty());
        // Restart: the first controller killed at cycle 30, a second one ran 20 cycles.
        let mut run = whole(100, 20);
        let first = whole(100, 30);
        let mut cmds: Vec<Command> = first.command[..30].to_vec();
        cmds.extend(run.command.iter().copied());
        let mut tel = first.controller[..30].to_vec();
        tel.extend(run.controller.iter().copied());
        (run.command, run.controller) = (cmds, tel);
        assert!(missing(&run, &class(FaultKind::ControllerRestart), false).is_empty());
        run.controller.pop();
        assert_eq!(
            missing(&run, &class(FaultKind::ControllerRestart), false),
            ["/msr/controller: 19 recorded of the controller's 20 cycles"]
        );
        // A killed plant.
        let mut run = whole(100, 40);
        run.events
            .retain(|e| !(e["source"] == "plant-daemon" && e["kind"] == "stop"));
        assert!(missing(&run, &class(FaultKind::PlantKill), false).is_empty());
        assert_eq!(
            missing(&run, &class(FaultKind::PlantStall), false),
            ["no stop event of the plant daemon: the end of its streams is not in the recording"]
        );
    }
}
