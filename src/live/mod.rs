//! Live views of a running bench: the terminal dashboard ([`watch`]) and the Foxglove
//! WebSocket server ([`foxglove`], with its [`connection`]s and the [`parameters`] of the
//! controller's live tuning), and the bench's [`relay`] they read in realtime.
//!
//! Both read only the controller telemetry, the plant truth and the events, through
//! their own subscribers ([`Taps`]), never the sensor or command services of the hot
//! path. In a realtime bench run they subscribe to the relay's view services, never to a
//! port a real-time loop owns (a subscriber joining or leaving costs its publisher a
//! shared-memory mapping inside its next send); the views overflow safely, so a slow
//! viewer only loses its own samples. In lockstep (no relay) they subscribe to the
//! bench's services, where nothing is dropped, so the viewers drain their (large) buffers
//! continuously and never hold the writers.

pub mod connection;
pub mod foxglove;
pub mod parameters;
pub mod relay;
pub mod tuning;
pub mod watch;

use anyhow::{Context, bail};
use iceoryx2::port::subscriber::Subscriber;
use iceoryx2::prelude::*;
use msr_shared::services::{Ipc, PubSub, RECORDER_BUFFER, ServiceNames, create_node};
use msr_shared::wire::{ControllerStatus, ControllerTelemetry, EventRecord, PlantTruth};
use std::sync::atomic::{AtomicBool, Ordering};
use std::time::{Duration, Instant};

/// A viewer's subscribers on the telemetry, truth and events services of one instance.
pub struct Taps {
    _node: Node<Ipc>,
    controller_service: PubSub<ControllerTelemetry>,
    /// Controller telemetry.
    pub controller: Subscriber<Ipc, ControllerTelemetry, ()>,
    /// Plant truth.
    pub plant: Subscriber<Ipc, PlantTruth, ()>,
    /// Events.
    pub events: Subscriber<Ipc, EventRecord, ()>,
    seen_data: bool,
    relayed: bool,
}

impl std::fmt::Debug for Taps {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        f.debug_struct("Taps").finish_non_exhaustive()
    }
}

fn open_existing<T: std::fmt::Debug + ZeroCopySend + 'static>(
    node: &Node<Ipc>,
    name: &str,
) -> Option<PubSub<T>> {
    let sname = ServiceName::new(name).ok()?;
    // Open only (never create): whatever QoS the bench created the service with.
    node.service_builder(&sname)
        .publish_subscribe::<T>()
        .open()
        .ok()
}

fn sub<T: std::fmt::Debug + ZeroCopySend + 'static>(
    s: &PubSub<T>,
    name: &str,
) -> anyhow::Result<Subscriber<Ipc, T, ()>> {
    let max = s.static_config().subscriber_max_buffer_size();
    s.subscriber_builder()
        .buffer_size(RECORDER_BUFFER.min(max))
        .create()
        .map_err(|e| anyhow::anyhow!("cannot subscribe to {name}: {e:?}"))
}

/// The three services a viewer reads, found open.
type Services = (
    PubSub<ControllerTelemetry>,
    PubSub<PlantTruth>,
    PubSub<EventRecord>,
);

fn open_all(node: &Node<Ipc>, names: [&str; 3]) -> Option<Services> {
    Some((
        open_existing(node, names[0])?,
        open_existing(node, names[1])?,
        open_existing(node, names[2])?,
    ))
}

/// The view services of a relay that runs: open, with the relay's publisher on the
/// telemetry view (the relay creates it before the bench's services exist). A view
/// service without a publisher is not a relay's (its relay has gone, or only a viewer
/// holds it open): reading it would show nothing.
fn open_relay(node: &Node<Ipc>, names: [&str; 3]) -> Option<Services> {
    open_all(node, names).filter(|(c, _, _)| c.dynamic_config().number_of_publishers() > 0)
}

impl Taps {
    /// Subscribes to the services of `instance`, waiting up to `timeout` for the bench to
    /// create them (or until `stop` is set). `who` names the viewer's node.
    ///
    /// A realtime bench run's relay ([`relay`]) creates its view services and its
    /// publishers on them before the bench's own services exist: when they are there the
    /// viewer subscribes to them; when the bench's services are there and, looked for
    /// again after, no relay publishes on the view services, there is no relay (lockstep,
    /// or processes started by hand), and the viewer subscribes to the bench's services.
    pub fn open(
        instance: &str,
        who: &str,
        timeout: Duration,
        stop: &AtomicBool,
    ) -> anyhow::Result<Self> {
        Self::open_with(instance, who, timeout, |_| {
            std::thread::sleep(Duration::from_millis(50));
            !stop.load(Ordering::Relaxed)
        })
    }

    /// [`Taps::open`], with the wait between two looks left to `wait`: it gets the time
    /// waited so far, waits a little (say 50 ms) and returns false to give up (an
    /// interruption). A viewer uses it to show that it waits, and for what
    /// ([`Taps::looking_for`]).
    pub fn open_with(
        instance: &str,
        who: &str,
        timeout: Duration,
        mut wait: impl FnMut(Duration) -> bool,
    ) -> anyhow::Result<Self> {
        let names = ServiceNames::new(instance)?;
        let node = create_node(&format!("{who}-{}-{instance}", std::process::id()))?;
        let view = [
            names.view_controller_telemetry(),
            names.view_plant_truth(),
            names.view_events(),
        ];
        let view = [view[0].as_str(), view[1].as_str(), view[2].as_str()];
        let bench = [
            names.controller_telemetry(),
            names.plant_truth(),
            names.events(),
        ];
        let bench = [bench[0].as_str(), bench[1].as_str(), bench[2].as_str()];
        let start = Instant::now();
        loop {
            let found = match open_relay(&node, view) {
                Some(s) => Some((s, view)),
                None => open_all(&node, bench).map(|s| match open_relay(&node, view) {
                    Some(v) => (v, view),
                    None => (s, bench),
                }),
            };
            if let Some(((c, p, e), n)) = found {
                let controller = sub(&c, n[0])?;
                let plant = sub(&p, n[1])?;
                let events = sub(&e, n[2])?;
                return Ok(Self {
                    _node: node,
                    controller_service: c,
                    controller,
                    plant,
                    events,
                    seen_data: false,
                    relayed: n == view,
                });
            }
            if start.elapsed() > timeout {
                bail!(
                    "no bench instance {instance:?} found within {} s: start `msr-hil run \
                     --instance {instance}` first",
                    msr_shared::clock::secs_text(timeout.as_secs_f64())
                );
            }
            if !wait(start.elapsed()) {
                bail!("interrupted while waiting for the bench");
            }
        }
    }

    /// What [`Taps::open`] looks for, in words: the services of `instance` it subscribes to
    /// (`msr-hil/NAME/view/{controller-telemetry,plant-truth,events} ... or
    /// msr-hil/NAME/{...}`).
    pub fn looking_for(instance: &str) -> String {
        let n = match ServiceNames::new(instance) {
            Ok(n) => n,
            Err(e) => return format!("nothing: {e}"),
        };
        let group = |names: [String; 3]| {
            let prefix = names[2]
                .strip_suffix("events")
                .unwrap_or_default()
                .to_string();
            let leaves: Vec<&str> = names
                .iter()
                .map(|s| s.strip_prefix(prefix.as_str()).unwrap_or(s))
                .collect();
            format!("{prefix}{{{}}}", leaves.join(","))
        };
        format!(
            "{} (a realtime run's viewers' relay) or {}",
            group([
                n.view_controller_telemetry(),
                n.view_plant_truth(),
                n.view_events()
            ]),
            group([n.controller_telemetry(), n.plant_truth(), n.events()])
        )
    }

    /// True when the viewer reads the relay's view services (a realtime bench run), false
    /// when it reads the bench's own services.
    pub fn relayed(&self) -> bool {
        self.relayed
    }

    /// Drains every waiting sample into `sink`, in arrival order per service. Returns how
    /// many samples were read.
    pub fn drain(&mut self, sink: &mut impl TapSink) -> anyhow::Result<usize> {
        let mut n = 0;
        while let Some(s) = self.controller.receive().context("telemetry receive")? {
            sink.controller(s.payload());
            n += 1;
        }
        while let Some(s) = self.plant.receive().context("plant truth receive")? {
            sink.plant(s.payload());
            n += 1;
        }
        while let Some(s) = self.events.receive().context("events receive")? {
            sink.event(s.payload());
            n += 1;
        }
        if n > 0 {
            self.seen_data = true;
        }
        Ok(n)
    }

    /// True once data has flowed and the controller's telemetry publisher has gone (the
    /// relay drops its publisher when the controller's has gone).
    pub fn controller_gone(&self) -> bool {
        self.seen_data
            && self
                .controller_service
                .dynamic_config()
                .number_of_publishers()
                == 0
    }
}

/// Where [`Taps::drain`] delivers the samples.
pub trait TapSink {
    /// One controller telemetry record.
    fn controller(&mut self, t: &ControllerTelemetry);
    /// One plant truth.
    fn plant(&mut self, p: &PlantTruth);
    /// One event.
    fn event(&mut self, e: &EventRecord);
}

/// True for a telemetry status that ends the run (finished or a safe stop).
pub fn is_final(status: u32) -> bool {
    ControllerStatus::from_code(status)
        .is_some_and(|s| s == ControllerStatus::Finished || s.is_safe_stop())
}
