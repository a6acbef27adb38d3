//! The iceoryx2 side of a bridge: the bridged streams, and for each a local source
//! (a subscriber whose samples go out as bytes) or sink (a publisher that writes the
//! bytes that came in into a loaned sample), opened with the bench's QoS
//! ([`msr_shared::services`]) so the plant daemon and the controller see the bridge as
//! they would see each other.

use super::wire_bytes::{Bridged, as_bytes, write_into};
use iceoryx2::node::Node;
use iceoryx2::port::publisher::Publisher;
use iceoryx2::port::subscriber::Subscriber;
use iceoryx2::prelude::PortFactory as _;
use msr_shared::config::TimeMode;
use msr_shared::services::{
    Ipc, RECORDER_BUFFER, ServiceError, ServiceNames, open, open_window, publisher, subscriber,
};
use msr_shared::streams::{Bridging, Origin, Stream};
use msr_shared::wire::{Command, ControllerTelemetry, EventRecord, SensorWindow};

/// The two ends of a link.
#[derive(Debug, Clone, Copy, PartialEq, Eq, clap::ValueEnum)]
pub enum Side {
    /// Next to the plant daemon and the recorder: carries the controller's streams in.
    Plant,
    /// Next to the controller: carries the plant's register windows in.
    Controller,
}

impl Side {
    /// The name of the side (`plant`, `controller`).
    pub fn name(self) -> &'static str {
        match self {
            Side::Plant => "plant",
            Side::Controller => "controller",
        }
    }
    /// The other side.
    pub fn other(self) -> Side {
        match self {
            Side::Plant => Side::Controller,
            Side::Controller => Side::Plant,
        }
    }
}

/// One bridged stream: its row of [`msr_shared::streams`] and the side its publisher is
/// on.
#[derive(Debug, Clone, Copy)]
pub struct BridgedStream {
    /// The stream.
    pub stream: Stream,
    /// Where the stream's own publisher (the plant daemon or the controller) runs.
    pub from: Side,
    /// How the link carries it (express and at real-time priority when `hot`; dropped
    /// rather than queued when `droppable`; duplicates told by `seq` when `counted`).
    pub how: Bridging,
}

impl BridgedStream {
    /// Service leaf name (`msr-hil/<instance>/<leaf>`, and the Zenoh key
    /// `msr-hil/<link>/<leaf>`).
    pub const fn leaf(&self) -> &'static str {
        self.stream.leaf()
    }
}

/// How many streams a bridge carries.
pub const BRIDGED: usize = count_bridged();

const fn count_bridged() -> usize {
    let mut n = 0;
    let mut i = 0;
    while i < Stream::ALL.len() {
        if Stream::ALL[i].info().bridging.is_some() {
            n += 1;
        }
        i += 1;
    }
    n
}

/// Every bridged stream, in the table's order: the rows of [`msr_shared::streams`] that
/// have a [`msr_shared::streams::Bridging`]. Realtime only: the controller reads the
/// plant's register windows (the sensor frames on `sensor` are the plant's record of
/// those reads, for the recorder beside it), and sends commands, telemetry and its events
/// back. Lockstep's hand-off wake-ups (`sensor-ready`, `command-ready`) are not bridged: a
/// lockstep loop over a network would run at the network's round trip, and lockstep needs
/// no real box.
pub const STREAMS: [BridgedStream; BRIDGED] = {
    let mut out = [BridgedStream {
        stream: Stream::Sensor,
        from: Side::Plant,
        how: Bridging {
            from: Origin::Plant,
            hot: false,
            droppable: false,
            counted: false,
        },
    }; BRIDGED];
    let (mut i, mut n) = (0, 0);
    while i < Stream::ALL.len() {
        let s = Stream::ALL[i];
        if let Some(b) = s.info().bridging {
            out[n] = BridgedStream {
                stream: s,
                from: match b.from {
                    Origin::Plant => Side::Plant,
                    Origin::Controller => Side::Controller,
                },
                how: b,
            };
            n += 1;
        }
        i += 1;
    }
    out
};

/// The index in [`STREAMS`] of `stream` (a bridged stream).
pub const fn index_of(stream: Stream) -> usize {
    let mut i = 0;
    while i < STREAMS.len() {
        if STREAMS[i].stream as u8 == stream as u8 {
            return i;
        }
        i += 1;
    }
    panic!("not a bridged stream")
}

/// The error for a stream the table does not bridge.
fn not_bridged(stream: Stream) -> ServiceError {
    ServiceError::Service {
        service: stream.leaf().to_string(),
        reason: "the bridge does not carry this stream".into(),
    }
}

/// A local subscriber whose samples go out.
pub trait Source {
    /// Hands every waiting sample's bytes to `f`; returns how many.
    fn drain(&self, f: &mut dyn FnMut(&[u8])) -> usize;
    /// Publishers on the service (the local peer's, when it runs).
    fn publishers(&self) -> usize;
}

/// A local publisher that sends what came in.
pub trait Sink {
    /// Publishes one message from its bytes. False: wrong length or iceoryx2 refused.
    fn publish(&self, bytes: &[u8]) -> bool;
}

struct Sub<T: Bridged> {
    sub: Subscriber<Ipc, T, ()>,
    service: msr_shared::services::PubSub<T>,
}

impl<T: Bridged> Source for Sub<T> {
    fn drain(&self, f: &mut dyn FnMut(&[u8])) -> usize {
        let mut n = 0;
        while let Ok(Some(s)) = self.sub.receive() {
            f(as_bytes(s.payload()));
            n += 1;
        }
        n
    }
    fn publishers(&self) -> usize {
        self.service.dynamic_config().number_of_publishers()
    }
}

impl<T: Bridged> Sink for Publisher<Ipc, T, ()> {
    fn publish(&self, bytes: &[u8]) -> bool {
        let Ok(mut s) = self.loan_uninit() else {
            return false;
        };
        if !write_into(bytes, s.payload_mut()) {
            return false;
        }
        // SAFETY: write_into wrote every byte of the payload (a bit pattern every wire
        // type accepts).
        let s = unsafe { s.assume_init() };
        s.send().is_ok()
    }
}

fn source<T: Bridged>(
    service: msr_shared::services::PubSub<T>,
    buffer: usize,
    name: &str,
) -> Result<Box<dyn Source>, ServiceError> {
    let sub = subscriber(&service, buffer, name)?;
    Ok(Box::new(Sub { sub, service }))
}

fn sink<T: Bridged>(
    service: &msr_shared::services::PubSub<T>,
    name: &str,
) -> Result<Box<dyn Sink>, ServiceError> {
    Ok(Box::new(publisher(service, TimeMode::Realtime, name)?))
}

/// Opens the local subscriber of `stream` (a stream whose publisher is on this side).
pub fn open_source(
    node: &Node<Ipc>,
    names: &ServiceNames,
    stream: &BridgedStream,
) -> Result<Box<dyn Source>, ServiceError> {
    let rt = TimeMode::Realtime;
    let n = names.stream(stream.stream);
    match stream.stream {
        Stream::SensorWindow => source(
            open_window(node, &n)?,
            msr_shared::services::WINDOW_LOG_BUFFER,
            &n,
        ),
        Stream::Command => source(open::<Command>(node, &n, rt, 0)?, RECORDER_BUFFER, &n),
        Stream::ControllerTelemetry => source(
            open::<ControllerTelemetry>(node, &n, rt, 0)?,
            RECORDER_BUFFER,
            &n,
        ),
        Stream::Events => source(open::<EventRecord>(node, &n, rt, 0)?, RECORDER_BUFFER, &n),
        s @ (Stream::Sensor | Stream::PlantTruth | Stream::Link) => Err(not_bridged(s)),
    }
}

/// Opens the local publisher of `stream` (a stream whose publisher is on the far side).
pub fn open_sink(
    node: &Node<Ipc>,
    names: &ServiceNames,
    stream: &BridgedStream,
) -> Result<Box<dyn Sink>, ServiceError> {
    let rt = TimeMode::Realtime;
    let n = names.stream(stream.stream);
    match stream.stream {
        Stream::SensorWindow => sink::<SensorWindow>(&open_window(node, &n)?, &n),
        Stream::Command => sink::<Command>(&open(node, &n, rt, 0)?, &n),
        Stream::ControllerTelemetry => sink::<ControllerTelemetry>(&open(node, &n, rt, 0)?, &n),
        Stream::Events => sink::<EventRecord>(&open(node, &n, rt, 0)?, &n),
        s @ (Stream::Sensor | Stream::PlantTruth | Stream::Link) => Err(not_bridged(s)),
    }
}

/// The controller side's stand-in for the plant's sensor publisher: while the plant side
/// is linked the controller sees a sensor publisher, so its plant-gone rule reads a lost
/// link (once Zenoh closes it) as a vanished plant.
pub fn open_plant_presence(
    node: &Node<Ipc>,
    names: &ServiceNames,
) -> Result<Box<dyn core::any::Any>, ServiceError> {
    let n = names.sensor();
    let service = open::<msr_shared::wire::SensorFrame>(node, &n, TimeMode::Realtime, 1)?;
    Ok(Box::new(publisher(&service, TimeMode::Realtime, &n)?))
}
