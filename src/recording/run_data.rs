//! A decoded run: every recorded message of `run.mcap`, in log order, as the wire types
//! themselves. The recorder writes it, the MCAP reader rebuilds it, and the analysis
//! (summary, report, figures, replay) reads only this.

use msr_shared::Scenario;
use msr_shared::wire::{Command, ControllerTelemetry, LinkPassage, PlantTruth, SensorFrame};
use std::collections::BTreeMap;

/// Topic names in `run.mcap`, one per service.
pub mod topics {
    use msr_shared::streams::Stream;
    /// Sensor frames.
    pub const SENSOR: &str = Stream::Sensor.topic();
    /// Commands.
    pub const COMMAND: &str = Stream::Command.topic();
    /// Controller telemetry.
    pub const CONTROLLER: &str = Stream::ControllerTelemetry.topic();
    /// Plant truth.
    pub const PLANT: &str = Stream::PlantTruth.topic();
    /// JSON events.
    pub const EVENTS: &str = Stream::Events.topic();
    /// The link's passages while a link fault acted.
    pub const LINK: &str = Stream::Link.topic();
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
    /// What the plant's link did while a link fault acted (none without link faults).
    pub link: Vec<LinkPassage>,
}

/// Counts the messages missing from a sequence of header `seq` values (a restart of the
/// publisher, i.e. a `seq` that goes backwards, starts a new count).
pub fn sequence_gaps(seqs: impl IntoIterator<Item = u64>) -> u64 {
    let mut t = SeqTally::default();
    for s in seqs {
        t.note(s);
    }
    t.gaps
}

/// [`TopicStats`] of one topic, counted one message at a time: the streaming form of
/// [`sequence_gaps`] (a `seq` that goes backwards starts a new count).
#[derive(Debug, Clone, Copy, Default, PartialEq, Eq)]
pub struct SeqTally {
    /// Messages counted.
    pub messages: u64,
    /// Messages missing before them.
    pub gaps: u64,
    last: Option<u64>,
}

impl SeqTally {
    /// Counts a message with header `seq`.
    #[inline]
    pub fn note(&mut self, seq: u64) {
        self.messages += 1;
        if let Some(l) = self.last
            && seq > l.saturating_add(1)
        {
            self.gaps += seq - l - 1;
        }
        self.last = Some(seq);
    }

    /// The counts.
    pub fn stats(&self) -> TopicStats {
        TopicStats {
            messages: self.messages,
            gaps: self.gaps,
        }
    }
}

/// One recorded message, borrowed: what the analysis takes, in each topic's own order.
#[derive(Debug, Clone, Copy)]
pub enum Message<'a> {
    /// A sensor frame.
    Sensor(&'a SensorFrame),
    /// A command.
    Command(&'a Command),
    /// Controller telemetry.
    Controller(&'a ControllerTelemetry),
    /// Plant truth.
    Plant(&'a PlantTruth),
    /// An event (a JSON object, or a string holding a payload that is not JSON).
    Event(&'a serde_json::Value),
    /// A link passage.
    Link(&'a LinkPassage),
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
captured!(LinkPassage, link);

impl RunData {
    /// Appends any message to its list.
    pub fn push_message(&mut self, m: Message<'_>) {
        match m {
            Message::Sensor(x) => self.sensor.push(*x),
            Message::Command(x) => self.command.push(*x),
            Message::Controller(x) => self.controller.push(*x),
            Message::Plant(x) => self.plant.push(*x),
            Message::Event(e) => self.events.push(e.clone()),
            Message::Link(x) => self.link.push(*x),
        }
    }

    /// Every message in log order: the numeric topics merged by header stamp (ties in
    /// topic order, each topic in its own order), then the events, which carry no header
    /// stamp here. The analysis gives the same result for any interleaving.
    pub fn for_each_message(&self, mut f: impl FnMut(Message<'_>)) {
        let mut i = [0usize; 5];
        loop {
            let heads = [
                self.sensor.get(i[0]).map(|m| m.header.stamp_ns),
                self.command.get(i[1]).map(|m| m.header.stamp_ns),
                self.controller.get(i[2]).map(|m| m.header.stamp_ns),
                self.plant.get(i[3]).map(|m| m.header.stamp_ns),
                self.link.get(i[4]).map(|m| m.header.stamp_ns),
            ];
            let Some((k, _)) = heads
                .iter()
                .enumerate()
                .filter_map(|(k, t)| t.map(|t| (k, t)))
                .min_by_key(|&(k, t)| (t, k))
            else {
                break;
            };
            match k {
                0 => f(Message::Sensor(&self.sensor[i[0]])),
                1 => f(Message::Command(&self.command[i[1]])),
                2 => f(Message::Controller(&self.controller[i[2]])),
                3 => f(Message::Plant(&self.plant[i[3]])),
                _ => f(Message::Link(&self.link[i[4]])),
            }
            i[k] += 1;
        }
        for e in &self.events {
            f(Message::Event(e));
        }
    }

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
        m.insert(
            topics::LINK,
            st(
                self.link.len(),
                sequence_gaps(self.link.iter().map(|x| x.header.seq)),
            ),
        );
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
