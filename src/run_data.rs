//! A decoded run: every recorded message of `run.mcap`, in log order, as the wire types
//! themselves. The recorder writes it, the MCAP reader rebuilds it, and the analysis
//! (summary, report, figures, replay) reads only this.

use msr_shared::Scenario;
use msr_shared::wire::{Command, ControllerTelemetry, PlantTruth, SensorFrame};
use std::collections::BTreeMap;

/// Topic names in `run.mcap`, one per service.
pub mod topics {
    /// Sensor frames.
    pub const SENSOR: &str = "/msr/sensor";
    /// Commands.
    pub const COMMAND: &str = "/msr/command";
    /// Controller telemetry.
    pub const CONTROLLER: &str = "/msr/controller";
    /// Plant truth.
    pub const PLANT: &str = "/msr/plant";
    /// JSON events.
    pub const EVENTS: &str = "/msr/events";
}

/// Per-topic message accounting.
#[derive(Debug, Clone, Copy, Default, PartialEq, Eq, serde::Serialize)]
pub struct TopicStats {
    /// Messages present.
    pub messages: u64,
    /// Messages missing, from gaps in the header sequence numbers.
    pub gaps: u64,
}

/// Everything a run recorded.
#[derive(Debug, Clone, Default, PartialEq)]
pub struct RunData {
    /// The resolved scenario the run used (from the MCAP metadata), if present.
    pub scenario: Option<Scenario>,
    /// Every metadata record: name → key → value (including the raw `scenario` TOML, key
    /// `toml`, and the `run` record with mode, instance and start time).
    pub metadata: BTreeMap<String, BTreeMap<String, String>>,
    /// Sensor frames.
    pub sensor: Vec<SensorFrame>,
    /// Commands.
    pub command: Vec<Command>,
    /// Controller telemetry, one per cycle.
    pub controller: Vec<ControllerTelemetry>,
    /// Plant truth, one per published plant tick.
    pub plant: Vec<PlantTruth>,
    /// Events as JSON objects, in order.
    pub events: Vec<serde_json::Value>,
}

/// Counts the messages missing from a sequence of header `seq` values (a restart of the
/// publisher, i.e. a `seq` that goes backwards, starts a new count).
pub fn sequence_gaps(seqs: impl IntoIterator<Item = u64>) -> u64 {
    let mut gaps = 0;
    let mut last: Option<u64> = None;
    for s in seqs {
        if let Some(l) = last
            && s > l + 1
        {
            gaps += s - l - 1;
        }
        last = Some(s);
    }
    gaps
}

/// A numeric wire type that has its own list in [`RunData`].
pub trait Captured: Copy {
    /// The list of this type in `run`.
    fn list(run: &mut RunData) -> &mut Vec<Self>;
}

macro_rules! captured {
    ($t:ty, $field:ident) => {
        impl Captured for $t {
            #[inline]
            fn list(run: &mut RunData) -> &mut Vec<Self> {
                &mut run.$field
            }
        }
    };
}
captured!(SensorFrame, sensor);
captured!(Command, command);
captured!(ControllerTelemetry, controller);
captured!(PlantTruth, plant);

impl RunData {
    /// Appends a numeric message to its list.
    #[inline]
    pub fn push<T: Captured>(&mut self, m: &T) {
        T::list(self).push(*m);
    }

    /// Accounting for every numeric topic.
    pub fn stats(&self) -> BTreeMap<&'static str, TopicStats> {
        let mut m = BTreeMap::new();
        let st = |n: usize, g: u64| TopicStats {
            messages: n as u64,
            gaps: g,
        };
        m.insert(
            topics::SENSOR,
            st(
                self.sensor.len(),
                sequence_gaps(self.sensor.iter().map(|x| x.header.seq)),
            ),
        );
        m.insert(
            topics::COMMAND,
            st(
                self.command.len(),
                sequence_gaps(self.command.iter().map(|x| x.header.seq)),
            ),
        );
        m.insert(
            topics::CONTROLLER,
            st(
                self.controller.len(),
                sequence_gaps(self.controller.iter().map(|x| x.header.seq)),
            ),
        );
        m.insert(
            topics::PLANT,
            st(
                self.plant.len(),
                sequence_gaps(self.plant.iter().map(|x| x.header.seq)),
            ),
        );
        m.insert(topics::EVENTS, st(self.events.len(), 0));
        m
    }

    /// Total messages recorded.
    pub fn recorded_messages(&self) -> u64 {
        self.stats().values().map(|s| s.messages).sum()
    }

    /// Total messages missing (sequence gaps).
    pub fn dropped_messages(&self) -> u64 {
        self.stats().values().map(|s| s.gaps).sum()
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn gaps_are_counted() {
        assert_eq!(sequence_gaps([0, 1, 2, 3]), 0);
        assert_eq!(sequence_gaps([0, 2, 3, 7]), 4);
        assert_eq!(sequence_gaps([5, 6, 0, 1]), 0);
    }
}
