//! The cycle-by-cycle comparison shared by the open-loop replay ([`super::replay`]) and
//! the closed-loop re-simulation ([`super::resim`]): messages flattened to their scalars,
//! the first field that differs, and the controller cycles re-run through a cycle engine
//! with the recorded tuning, overruns and ticks.

use crate::recording::mcap_io::cdr::{CdrScalar, CdrWriter, RosType};
use crate::recording::mcap_io::schemas::{CdrMessage, FieldVisitor};
use crate::recording::run_data::RunData;
use anyhow::Context;
use controller::cycle::CycleEngine;
use msr_shared::Scenario;
use msr_shared::tuning::{TuningState, apply_changes};
use msr_shared::wire::{Command, ControllerTelemetry, SensorFrame};
use std::collections::BTreeMap;

/// One scalar of a flattened message.
#[derive(Debug, Clone, PartialEq)]
pub struct FieldValue {
    /// Field name with index, e.g. `tau_applied[0]`.
    pub name: String,
    /// The raw bits (little-endian bytes, zero-extended), compared for bit equality.
    pub bits: u64,
    /// The value as a number (for reporting).
    pub value: f64,
}

struct Flatten {
    out: Vec<FieldValue>,
    w: CdrWriter,
}

impl Flatten {
    fn push<T: CdrScalar>(&mut self, name: String, v: T) {
        self.w.begin();
        v.write(&mut self.w);
        let b = &self.w.bytes()[4..];
        let mut raw = [0u8; 8];
        raw[..b.len().min(8)].copy_from_slice(&b[..b.len().min(8)]);
        let bits = u64::from_le_bytes(raw);
        let value = match T::ROS {
            RosType::Float64 => f64::from_bits(bits),
            RosType::Uint64 => bits as f64,
            RosType::Int64 => bits as i64 as f64,
            RosType::Uint32 => bits as u32 as f64,
            RosType::Int16 => bits as u16 as i16 as f64,
            RosType::Uint16 => bits as u16 as f64,
        };
        self.out.push(FieldValue { name, bits, value });
    }
}

impl FieldVisitor for Flatten {
    fn scalar<T: CdrScalar>(&mut self, name: &'static str, v: &mut T) {
        self.push(name.to_string(), *v);
    }
    fn array<T: CdrScalar, const N: usize>(&mut self, name: &'static str, v: &mut [T; N]) {
        for (i, x) in v.iter().enumerate() {
            self.push(format!("{name}[{i}]"), *x);
        }
    }
}

/// Every scalar of a message, in schema order (header `seq` and `stamp_ns` first).
pub fn flatten<T: CdrMessage>(m: &T) -> Vec<FieldValue> {
    let mut f = Flatten {
        out: Vec::new(),
        w: CdrWriter::with_capacity(16),
    };
    let mut m = *m;
    m.visit_fields(&mut f);
    f.out
}

/// True for the fields that hold wall-clock (CLOCK_MONOTONIC) stamps or durations, which
/// differ between two runs of the same scenario: every field whose name ends in `_ns`.
pub fn is_wall_clock(name: &str) -> bool {
    name.split('[').next().is_some_and(|n| n.ends_with("_ns"))
}

/// A field that differs between a recorded and a replayed (or a second) message.
#[derive(Debug, Clone, PartialEq)]
pub struct FieldDiff {
    /// Field name.
    pub field: String,
    /// Value in the first message.
    pub a: f64,
    /// Value in the second message.
    pub b: f64,
}

/// The first field (schema order, wall-clock fields skipped) whose bits differ.
pub fn first_difference<T: CdrMessage>(a: &T, b: &T) -> Option<FieldDiff> {
    flatten(a)
        .into_iter()
        .zip(flatten(b))
        .find(|(x, y)| !is_wall_clock(&x.name) && x.bits != y.bits)
        .map(|(x, y)| FieldDiff {
            field: x.name,
            a: x.value,
            b: y.value,
        })
}

/// Where a replay first departs from the recording.
#[derive(Debug, Clone, PartialEq)]
pub struct Divergence {
    /// Controller cycle (telemetry `seq`).
    pub cycle: u64,
    /// Plant time of that cycle's frame, s.
    pub plant_time_s: f64,
    /// Topic of the differing message (`/msr/command` or `/msr/controller`).
    pub topic: &'static str,
    /// The field, recorded and replayed values.
    pub diff: FieldDiff,
}

impl std::fmt::Display for Divergence {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        write!(
            f,
            "cycle {} (plant time {:.4} s): {}.{} recorded {:e}, replayed {:e} (difference {:e})",
            self.cycle,
            self.plant_time_s,
            self.topic,
            self.diff.field,
            self.diff.a,
            self.diff.b,
            self.diff.b - self.diff.a
        )
    }
}
/// Recorded live-tuning changes: effective cycle → `(name, value)` list.
pub fn tuning_events(run: &RunData) -> BTreeMap<u64, Vec<(String, f64)>> {
    let mut m: BTreeMap<u64, Vec<(String, f64)>> = BTreeMap::new();
    for e in &run.events {
        if e["source"] == "controller" && e["kind"] == "tuning" {
            let (Some(cycle), Some(changes)) = (e["cycle"].as_u64(), e["changes"].as_object())
            else {
                continue;
            };
            let list = m.entry(cycle).or_default();
            for (k, v) in changes {
                if let Some(x) = v.as_f64() {
                    list.push((k.clone(), x));
                }
            }
        }
    }
    m
}

/// Re-runs recorded controller cycles through a cycle engine: before each, the live
/// tuning that took effect at it, its overruns and its tick (realtime: from its deadline);
/// after it, the loop's wall-clock fields taken from the record. Shared by the open-loop
/// replay and the closed-loop re-simulation ([`crate::tools::resim`]).
pub(crate) struct CycleReplayer {
    /// The controller under replay.
    pub engine: CycleEngine,
    tuning: BTreeMap<u64, Vec<(String, f64)>>,
    max_limit: [f64; 2],
    first_deadline: u64,
    period_ns: u64,
    /// Recorded tuning changes applied so far.
    pub tuning_applied: usize,
}

impl CycleReplayer {
    /// A fresh engine for `scenario`, replaying `run`'s cycles (its tuning too, unless not
    /// `apply_tuning`). `run.controller` must not be empty.
    pub fn new(run: &RunData, scenario: &Scenario, apply_tuning: bool) -> Self {
        Self {
            engine: CycleEngine::new(&scenario.controller, scenario.timing.control_period_s),
            tuning: if apply_tuning {
                tuning_events(run)
            } else {
                BTreeMap::new()
            },
            max_limit: scenario.controller.saturation_nm(),
            first_deadline: run.controller.first().map_or(0, |c| c.deadline_ns),
            period_ns: msr_shared::clock::secs_to_ns(scenario.timing.control_period_s).max(1),
            tuning_applied: 0,
        }
    }

    /// Runs cycle `i` (recorded as `rec`) on `frame`, whose read flags are set to the
    /// record's (the controller's own view of its read: a held read carries its flag, the
    /// recorded frame the first read's). Returns the command (its stamps left to the
    /// caller) and the telemetry.
    pub fn cycle(
        &mut self,
        i: usize,
        rec: &ControllerTelemetry,
        frame: &SensorFrame,
    ) -> anyhow::Result<(Command, ControllerTelemetry)> {
        let engine = &mut self.engine;
        if let Some(changes) = self.tuning.get(&engine.cycles()) {
            let state = TuningState {
                gains: engine.law().gains(),
                limit: engine.saturation(),
            };
            let list: Vec<(&str, f64)> = changes.iter().map(|(k, v)| (k.as_str(), *v)).collect();
            let next = apply_changes(&state, self.max_limit, &list)
                .with_context(|| format!("the recorded tuning at cycle {i} does not apply"))?;
            engine.law_mut().set_gains(&next.gains);
            engine.set_saturation(next.limit);
            self.tuning_applied += 1;
        }
        while engine.overruns() < rec.overruns {
            let _ = engine.note_overrun();
        }
        // Realtime: the controller's own ticks, from its deadlines (backward differences
        // are over ticks × T).
        if rec.deadline_ns != 0 && self.first_deadline != 0 {
            engine.set_tick(
                rec.deadline_ns.saturating_sub(self.first_deadline) / self.period_ns,
                rec.read_ns,
            );
        }
        let frame = SensorFrame {
            read_flags: rec.read_flags as u16,
            ..*frame
        };
        let mut c = Command::default();
        let mut t = ControllerTelemetry::default();
        engine.run(&frame, &mut c, &mut t);
        // Wall-clock fields belong to the loop: take the recorded ones.
        t.header.stamp_ns = rec.header.stamp_ns;
        t.read_ns = rec.read_ns;
        t.deadline_ns = rec.deadline_ns;
        t.wake_lateness_ns = rec.wake_lateness_ns;
        t.compute_ns = rec.compute_ns;
        t.command_sent_ns = rec.command_sent_ns;
        t.sample_age_ns = rec.sample_age_ns;
        Ok((c, t))
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn flatten_names_every_scalar_and_skips_only_stamps() {
        let t = ControllerTelemetry {
            tau_applied: [1.5, -2.0],
            status: 7,
            ..Default::default()
        };
        let f = flatten(&t);
        let tau = f
            .iter()
            .find(|x| x.name == "tau_applied[1]")
            .expect("field");
        assert_eq!((tau.value, tau.bits), (-2.0, (-2.0f64).to_bits()));
        assert_eq!(
            f.iter().find(|x| x.name == "status").map(|x| x.value),
            Some(7.0)
        );
        assert!(is_wall_clock("stamp_ns") && is_wall_clock("sensor_sample_ns"));
        assert!(!is_wall_clock("seq") && !is_wall_clock("tau_applied[0]"));
        let mut u = t;
        u.read_ns = 99;
        assert_eq!(first_difference(&t, &u), None, "stamps are not compared");
        u.tau_applied[1] = f64::from_bits((-2.0f64).to_bits() + 1);
        let d = first_difference(&t, &u).expect("one-ulp difference");
        assert_eq!(d.field, "tau_applied[1]");
        // -0.0 and 0.0 compare equal as numbers but not as bits.
        let z = ControllerTelemetry {
            em: -0.0,
            ..Default::default()
        };
        assert!(first_difference(&ControllerTelemetry::default(), &z).is_some());
    }
}
