//! Live views of a running bench: the terminal dashboard ([`watch`]) and the Foxglove
//! WebSocket server ([`foxglove`]).
//!
//! Both read only the controller telemetry, the plant truth and the events, through
//! their own subscribers ([`Taps`]), never the sensor or command services of the hot
//! path. In realtime the services overflow safely, so a slow viewer only loses its own
//! samples; in lockstep nothing is dropped, so the viewers drain their (large) buffers
//! continuously and never hold the writers.

pub mod foxglove;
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

impl Taps {
    /// Subscribes to the services of `instance`, waiting up to `timeout` for the bench to
    /// create them (or until `stop` is set). `who` names the viewer's node.
    pub fn open(
        instance: &str,
        who: &str,
        timeout: Duration,
        stop: &AtomicBool,
    ) -> anyhow::Result<Self> {
        let names = ServiceNames::new(instance)?;
        let node = create_node(&format!("{who}-{}-{instance}", std::process::id()))?;
        let start = Instant::now();
        loop {
            let c = open_existing::<ControllerTelemetry>(&node, &names.controller_telemetry());
            let p = open_existing::<PlantTruth>(&node, &names.plant_truth());
            let e = open_existing::<EventRecord>(&node, &names.events());
            if let (Some(c), Some(p), Some(e)) = (c, p, e) {
                let controller = sub(&c, &names.controller_telemetry())?;
                let plant = sub(&p, &names.plant_truth())?;
                let events = sub(&e, &names.events())?;
                return Ok(Self {
                    _node: node,
                    controller_service: c,
                    controller,
                    plant,
                    events,
                    seen_data: false,
                });
            }
            if stop.load(Ordering::Relaxed) {
                bail!("interrupted while waiting for the bench");
            }
            if start.elapsed() > timeout {
                bail!(
                    "no bench instance {instance:?} found within {:.0} s: start `msr-hil run \
                     --instance {instance}` first",
                    timeout.as_secs_f64()
                );
            }
            std::thread::sleep(Duration::from_millis(50));
        }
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

    /// True once data has flowed and the controller's telemetry publisher has gone.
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
