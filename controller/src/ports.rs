//! The controller's iceoryx2 ports, created once at start-up. The sensor subscriber is
//! created before the command publisher, so a plant waiting in lockstep for a command
//! publisher knows our subscriber already exists.

use iceoryx2::node::Node;
use iceoryx2::port::publisher::Publisher;
use iceoryx2::port::subscriber::Subscriber;
use iceoryx2::prelude::PortFactory;
use msr_shared::config::TimeMode;
use msr_shared::events::event;
use msr_shared::services::{
    BenchServices, HOT_BUFFER, Ipc, ServiceError, ServiceNames, create_node, publisher, subscriber,
};
use msr_shared::wire::{Command, ControllerTelemetry, EventRecord, SensorFrame};
use std::sync::Arc;

/// Every port the controller uses.
pub struct Ports {
    /// The iceoryx2 node (kept alive for the ports' lifetime).
    pub node: Node<Ipc>,
    /// The services.
    pub services: BenchServices,
    sensor: Subscriber<Ipc, SensorFrame, ()>,
    command: Publisher<Ipc, Command, ()>,
    telemetry: Publisher<Ipc, ControllerTelemetry, ()>,
    events: Publisher<Ipc, EventRecord, ()>,
    /// The live-tuning mailbox the loop checks at every cycle boundary (see
    /// [`crate::tuning`]); the tuning thread holds the other end.
    pub tuning: Arc<crate::tuning::TuningMailbox>,
}

impl core::fmt::Debug for Ports {
    fn fmt(&self, f: &mut core::fmt::Formatter<'_>) -> core::fmt::Result {
        f.debug_struct("Ports")
            .field("services", &self.services)
            .finish()
    }
}

impl Ports {
    /// Opens the services of `names` for `mode` and creates the ports.
    pub fn open(names: &ServiceNames, mode: TimeMode) -> Result<Self, ServiceError> {
        let node = create_node(&format!("controller-{}", names.instance()))?;
        let services = BenchServices::open(&node, names, mode)?;
        let sensor = subscriber(&services.sensor, HOT_BUFFER, &names.sensor())?;
        let telemetry = publisher(
            &services.controller_telemetry,
            mode,
            &names.controller_telemetry(),
        )?;
        let events = publisher(&services.events, mode, &names.events())?;
        let command = publisher(&services.command, mode, &names.command())?;
        Ok(Self {
            node,
            services,
            sensor,
            command,
            telemetry,
            events,
            tuning: Arc::new(crate::tuning::TuningMailbox::new()),
        })
    }

    /// Copies the newest sensor frame waiting into `into`, discarding older ones.
    /// Returns how many frames were waiting (0: `into` is unchanged). Never allocates.
    #[inline]
    pub fn newest_frame(&self, into: &mut SensorFrame) -> usize {
        let mut n = 0;
        while let Ok(Some(sample)) = self.sensor.receive() {
            *into = *sample.payload();
            n += 1;
        }
        n
    }

    /// Sends a command. Returns false if iceoryx2 refused.
    #[inline]
    pub fn send_command(&self, c: &Command) -> bool {
        match self.command.loan_uninit() {
            Ok(s) => s.write_payload(*c).send().is_ok(),
            Err(_) => false,
        }
    }

    /// Sends a telemetry sample. Returns false if iceoryx2 refused.
    #[inline]
    pub fn send_telemetry(&self, t: &ControllerTelemetry) -> bool {
        match self.telemetry.loan_uninit() {
            Ok(s) => s.write_payload(*t).send().is_ok(),
            Err(_) => false,
        }
    }

    /// Publishes a JSON event (start-up and shutdown only: it allocates).
    pub fn event(&self, kind: &str, fields: serde_json::Value) {
        let e = event("controller", kind, fields);
        if let Ok(s) = self.events.loan_uninit() {
            let _ = s.write_payload(e).send();
        }
    }

    /// Number of live publishers on the sensor service (0: the plant has gone).
    pub fn sensor_publishers(&self) -> usize {
        self.services.sensor.dynamic_config().number_of_publishers()
    }

    /// Removes resources of dead nodes (a SIGKILLed plant) so the publisher count is true.
    pub fn cleanup_dead_nodes(&self) {
        let _ = self.node.try_cleanup_dead_nodes();
    }
}
