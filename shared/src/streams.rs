//! The streams of the loop, one row each: the iceoryx2 service leaf
//! (`msr-hil/<instance>/<leaf>`), the wire type, its MCAP topic and slot in `run.mcap`, and
//! whether (and how) a bridge carries it to another host.
//!
//! Every place that handles streams reads this table: the service names
//! ([`crate::services::ServiceNames`]), the recorder and the MCAP writer (topics and
//! slots), the readers, and the bridge (which streams cross, which may be dropped). Each
//! matches on [`Stream`] without a catch-all, so adding a stream is one variant and one row
//! here, and the compiler names every place that must handle it.

/// A stream of the loop.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Hash, PartialOrd, Ord)]
pub enum Stream {
    /// Sensor frames: in lockstep what the controller reads; in realtime the plant's
    /// record of the reads (for the recorder).
    Sensor,
    /// Realtime register windows, plant → controller (not recorded in `run.mcap`).
    SensorWindow,
    /// Commands, controller → plant.
    Command,
    /// Controller telemetry.
    ControllerTelemetry,
    /// Plant truth.
    PlantTruth,
    /// Low-rate JSON events from every process.
    Events,
    /// What the plant's link did with each window and command while a link fault acted
    /// (for the closed-loop re-simulation).
    Link,
}

/// The side of the loop a bridged stream comes from.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum Origin {
    /// The plant daemon's side.
    Plant,
    /// The controller's side.
    Controller,
}

/// How a bridge carries a stream to another host.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub struct Bridging {
    /// The side whose publisher the bridge subscribes to (the plant's or the
    /// controller's; events cross from the controller's side).
    pub from: Origin,
    /// On the hot path of the loop: sent express (not batched) at the link's real-time
    /// priority.
    pub hot: bool,
    /// Dropped rather than queued when the link's queue is full: only the register
    /// windows, which the controller reads newest-first and nobody records. Every other
    /// bridged stream is recorded on the plant side, where a gap fails the run.
    pub droppable: bool,
    /// Its header `seq` counts the publisher's messages (every event record has `seq` 0),
    /// so duplicates can be told by it.
    pub counted: bool,
}

/// One row of the table.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub struct StreamInfo {
    /// Service leaf name: `msr-hil/<instance>/<leaf>` (and the link's key
    /// `msr-hil/<link>/<leaf>`).
    pub leaf: &'static str,
    /// The wire type's iceoryx2 type name (`#[type_name]` in [`crate::wire`]).
    pub wire_type: &'static str,
    /// Its topic in `run.mcap`, if it is recorded there.
    pub topic: Option<&'static str>,
    /// How a bridge carries it, if it crosses to another host (realtime only).
    pub bridging: Option<Bridging>,
}

/// The topics of `run.mcap` in slot order (the slot of a recorded stream is its index).
pub const RECORDED: [Stream; 6] = [
    Stream::Sensor,
    Stream::Command,
    Stream::ControllerTelemetry,
    Stream::PlantTruth,
    Stream::Events,
    Stream::Link,
];

impl Stream {
    /// Every stream.
    pub const ALL: [Stream; 7] = [
        Stream::Sensor,
        Stream::SensorWindow,
        Stream::Command,
        Stream::ControllerTelemetry,
        Stream::PlantTruth,
        Stream::Events,
        Stream::Link,
    ];

    /// The stream's row.
    pub const fn info(self) -> StreamInfo {
        match self {
            Stream::Sensor => StreamInfo {
                leaf: "sensor",
                wire_type: "msr::SensorFrame",
                topic: Some("/msr/sensor"),
                bridging: None,
            },
            Stream::SensorWindow => StreamInfo {
                leaf: "sensor-window",
                wire_type: "msr::SensorWindow",
                topic: None,
                bridging: Some(Bridging {
                    from: Origin::Plant,
                    hot: true,
                    droppable: true,
                    counted: true,
                }),
            },
            Stream::Command => StreamInfo {
                leaf: "command",
                wire_type: "msr::Command",
                topic: Some("/msr/command"),
                bridging: Some(Bridging {
                    from: Origin::Controller,
                    hot: true,
                    droppable: false,
                    counted: true,
                }),
            },
            Stream::ControllerTelemetry => StreamInfo {
                leaf: "controller-telemetry",
                wire_type: "msr::ControllerTelemetry",
                topic: Some("/msr/controller"),
                bridging: Some(Bridging {
                    from: Origin::Controller,
                    hot: false,
                    droppable: false,
                    counted: true,
                }),
            },
            Stream::PlantTruth => StreamInfo {
                leaf: "plant-truth",
                wire_type: "msr::PlantTruth",
                topic: Some("/msr/plant"),
                bridging: None,
            },
            Stream::Events => StreamInfo {
                leaf: "events",
                wire_type: "msr::EventRecord",
                topic: Some("/msr/events"),
                bridging: Some(Bridging {
                    from: Origin::Controller,
                    hot: false,
                    droppable: false,
                    counted: false,
                }),
            },
            Stream::Link => StreamInfo {
                leaf: "link",
                wire_type: "msr::LinkPassage",
                topic: Some("/msr/link"),
                bridging: None,
            },
        }
    }

    /// The service leaf name.
    pub const fn leaf(self) -> &'static str {
        self.info().leaf
    }

    /// The MCAP topic of a recorded stream (a compile-time error where it is used in a
    /// constant for a stream that is not recorded).
    pub const fn topic(self) -> &'static str {
        match self.info().topic {
            Some(t) => t,
            None => panic!("a stream that run.mcap does not record has no topic"),
        }
    }

    /// The slot of a recorded stream in `run.mcap` (its index in [`RECORDED`]).
    pub const fn slot(self) -> usize {
        let mut i = 0;
        while i < RECORDED.len() {
            if RECORDED[i] as u8 == self as u8 {
                return i;
            }
            i += 1;
        }
        panic!("a stream that run.mcap does not record has no slot")
    }
}

/// The topics of `run.mcap`, in slot order.
pub const TOPICS: [&str; RECORDED.len()] = {
    let mut t = [""; RECORDED.len()];
    let mut i = 0;
    while i < RECORDED.len() {
        t[i] = RECORDED[i].topic();
        i += 1;
    }
    t
};

/// A wire type and the stream it travels on.
pub trait OnStream {
    /// The stream.
    const STREAM: Stream;
}

impl OnStream for crate::wire::SensorFrame {
    const STREAM: Stream = Stream::Sensor;
}
impl OnStream for crate::wire::SensorWindow {
    const STREAM: Stream = Stream::SensorWindow;
}
impl OnStream for crate::wire::Command {
    const STREAM: Stream = Stream::Command;
}
impl OnStream for crate::wire::ControllerTelemetry {
    const STREAM: Stream = Stream::ControllerTelemetry;
}
impl OnStream for crate::wire::PlantTruth {
    const STREAM: Stream = Stream::PlantTruth;
}
impl OnStream for crate::wire::EventRecord {
    const STREAM: Stream = Stream::Events;
}
impl OnStream for crate::wire::LinkPassage {
    const STREAM: Stream = Stream::Link;
}

#[cfg(test)]
mod tests {
    use super::*;
    use iceoryx2::prelude::ZeroCopySend;

    /// Each row's wire type is the type that travels on it (its iceoryx2 type name).
    #[test]
    fn each_row_names_the_wire_type_that_travels_on_it() {
        fn name<T: OnStream + ZeroCopySend>() -> (Stream, String) {
            // SAFETY: type_name only returns the derive's constant string.
            (
                T::STREAM,
                unsafe { <T as ZeroCopySend>::type_name() }.to_string(),
            )
        }
        use crate::wire::*;
        let types = [
            name::<SensorFrame>(),
            name::<SensorWindow>(),
            name::<Command>(),
            name::<ControllerTelemetry>(),
            name::<PlantTruth>(),
            name::<EventRecord>(),
            name::<LinkPassage>(),
        ];
        for s in Stream::ALL {
            let (_, n) = types
                .iter()
                .find(|(t, _)| *t == s)
                .expect("a type per stream");
            assert_eq!(s.info().wire_type, n, "{s:?}");
        }
    }

    #[test]
    fn leaves_and_topics_are_unique_and_slots_are_the_recorded_order() {
        for (i, a) in Stream::ALL.iter().enumerate() {
            for b in &Stream::ALL[i + 1..] {
                assert_ne!(a.leaf(), b.leaf());
                if let (Some(x), Some(y)) = (a.info().topic, b.info().topic) {
                    assert_ne!(x, y);
                }
            }
        }
        for (i, s) in RECORDED.iter().enumerate() {
            assert_eq!(s.slot(), i);
            assert_eq!(TOPICS[i], s.topic());
        }
        let recorded: Vec<_> = Stream::ALL
            .into_iter()
            .filter(|s| s.info().topic.is_some())
            .collect();
        assert_eq!(recorded.len(), RECORDED.len(), "every topic has a slot");
    }
}
