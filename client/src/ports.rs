//! A controller's iceoryx2 ports, created once at start-up. The sensor subscriber (and
//! in lockstep the frame wake-up listener and the command notifier, see
//! [`msr_shared::wake`]) are created before the command publisher, so a plant waiting in
//! lockstep for a command publisher knows they already exist.

use iceoryx2::node::Node;
use iceoryx2::port::publisher::Publisher;
use iceoryx2::port::subscriber::Subscriber;
use iceoryx2::prelude::PortFactory;
use iceoryx2::sample::Sample;
use msr_shared::config::TimeMode;
use msr_shared::events::event;
use msr_shared::services::{
    BenchServices, HOT_BUFFER, Ipc, ServiceError, ServiceNames, WINDOW_BUFFER, create_node,
    publisher, subscriber,
};
use msr_shared::wake::{Wake, WakeListener};
use msr_shared::wire::{Command, ControllerTelemetry, EventRecord, SensorFrame, SensorWindow};

/// Every port a controller uses.
pub struct Ports {
    /// The iceoryx2 node (kept alive for the ports' lifetime).
    pub node: Node<Ipc>,
    /// The services.
    pub services: BenchServices,
    /// Lockstep: the plant's frames.
    sensor: Option<Subscriber<Ipc, SensorFrame, ()>>,
    /// Realtime: the plant's register windows.
    window: Option<Subscriber<Ipc, SensorWindow, ()>>,
    /// Lockstep: the plant's wake-up after each frame.
    frame_ready: Option<WakeListener>,
    /// Lockstep: wakes the plant after each command.
    command_ready: Option<Wake>,
    command: Publisher<Ipc, Command, ()>,
    telemetry: Publisher<Ipc, ControllerTelemetry, ()>,
    events: Publisher<Ipc, EventRecord, ()>,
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
        // Realtime reads registers from the plant's windows; the frames on the sensor
        // service are then the plant's record of those reads, for the recorder only.
        let (sensor, window, frame_ready, command_ready) = match mode {
            TimeMode::Lockstep => (
                Some(subscriber(&services.sensor, HOT_BUFFER, &names.sensor())?),
                None,
                Some(WakeListener::open(&node, &names.sensor_ready())?),
                Some(Wake::open(&node, &names.command_ready())?),
            ),
            TimeMode::Realtime => (
                None,
                Some(subscriber(
                    &services.window,
                    WINDOW_BUFFER,
                    &names.sensor_window(),
                )?),
                None,
                None,
            ),
        };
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
            window,
            frame_ready,
            command_ready,
            command,
            telemetry,
            events,
        })
    }

    /// Copies the newest sensor frame waiting into `into`, discarding older ones.
    /// Returns how many frames were waiting (0: `into` is unchanged). Never allocates.
    #[inline]
    pub fn newest_frame(&self, into: &mut SensorFrame) -> usize {
        let Some(sensor) = &self.sensor else {
            return 0;
        };
        let mut n = 0;
        while let Ok(Some(sample)) = sensor.receive() {
            *into = *sample.payload();
            n += 1;
        }
        n
    }

    /// Realtime: hands each register window waiting to `take`, oldest first (held in
    /// shared memory, not copied: a reader keeps the newest, releasing the one before
    /// as the next comes). Never allocates.
    #[inline]
    pub fn newest_window(&self, mut take: impl FnMut(Sample<Ipc, SensorWindow, ()>)) {
        if let Some(window) = &self.window {
            while let Ok(Some(sample)) = window.receive() {
                take(sample);
            }
        }
    }

    /// Sends a command (in lockstep, then wakes the plant if it is blocked waiting for
    /// it). Returns false if iceoryx2 refused the send.
    #[inline]
    pub fn send_command(&self, c: &Command) -> bool {
        let sent = match self.command.loan_uninit() {
            Ok(s) => s.write_payload(*c).send().is_ok(),
            Err(_) => false,
        };
        if let Some(w) = &self.command_ready {
            w.notify();
        }
        sent
    }

    /// Lockstep: one pause of the wait for the next frame, `waited_ns` into a wait of at
    /// most `timeout_ns` (see [`msr_shared::wake::WakeListener::pause`]): spin, then block
    /// until the plant's wake-up. Never allocates.
    #[inline]
    pub fn pause_for_frame(&self, waited_ns: u64, timeout_ns: u64) {
        msr_shared::wake::pause(self.frame_ready.as_ref(), waited_ns, timeout_ns);
    }

    /// Lockstep: the frame waited for came (see
    /// [`msr_shared::wake::WakeListener::answered`]: the next wait's spin).
    #[inline]
    pub fn frame_answered(&self) {
        if let Some(l) = &self.frame_ready {
            l.answered();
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
