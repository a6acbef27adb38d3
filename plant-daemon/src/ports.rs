//! The daemon's iceoryx2 ports, opened through `msr_shared::services` so that the QoS
//! matches every other participant: publishers of sensor frames, plant truth, events and
//! link passages,
//! the subscriber of commands, and both ends of the fault service (live requests in, the
//! controller's faults out, for the injector of `crate::faults`); in lockstep also the two wake-up ports of the hand-off
//! (see `msr_shared::wake`): the command listener and the frame notifier.
//!
//! Publishing stamps `header.stamp_ns` with CLOCK_MONOTONIC just before the send. In
//! iceoryx2 0.10 every loan allocates one small internal `Rc` (see DESIGN.md); `send` and
//! `receive` do not allocate. That one allocation per loaned sample is iceoryx2's; the
//! plant's own per-command work allocates nothing (`plant-daemon/tests/no_alloc.rs`).

use iceoryx2::port::ReceiveError;
use iceoryx2::port::publisher::Publisher;
use iceoryx2::port::subscriber::Subscriber;
use iceoryx2::prelude::*;
use msr_shared::clock::monotonic_ns;
use msr_shared::config::TimeMode;
use msr_shared::faults::FaultRequest;
use msr_shared::services::{
    BenchServices, COMMAND_BUFFER, Ipc, PubSub, ServiceError, ServiceNames, fault_service_name,
    open_fault_service, publisher, subscriber,
};
use msr_shared::wake::{Wake, WakeListener};
use msr_shared::wire::{
    Command, EventRecord, Header, LinkPassage, PlantTruth, SensorFrame, SensorWindow,
};

/// A payload with a [`Header`] the publisher stamps at send.
pub trait Stamped {
    /// The header.
    fn header_mut(&mut self) -> &mut Header;
}

impl Stamped for SensorFrame {
    fn header_mut(&mut self) -> &mut Header {
        &mut self.header
    }
}

impl Stamped for PlantTruth {
    fn header_mut(&mut self) -> &mut Header {
        &mut self.header
    }
}

impl Stamped for FaultRequest {
    fn header_mut(&mut self) -> &mut Header {
        &mut self.header
    }
}

impl Stamped for EventRecord {
    fn header_mut(&mut self) -> &mut Header {
        &mut self.header
    }
}

impl Stamped for LinkPassage {
    fn header_mut(&mut self) -> &mut Header {
        &mut self.header
    }
}

/// Loans a sample, stamps `header.stamp_ns` now and sends `value`. False on any failure
/// (the loops count failures; they never stop on one).
#[inline]
pub fn send<T>(publisher: &Publisher<Ipc, T, ()>, mut value: T) -> bool
where
    T: Stamped + core::fmt::Debug + ZeroCopySend + 'static,
{
    match publisher.loan_uninit() {
        Ok(sample) => {
            value.header_mut().stamp_ns = monotonic_ns();
            sample.write_payload(value).send().is_ok()
        }
        Err(_) => false,
    }
}

/// The ports of one daemon.
pub struct Ports {
    /// The services (kept open for the ports' lifetime).
    pub services: BenchServices,
    /// Sensor frames, plant → controller (lockstep) and recorder (both modes).
    pub sensor: Publisher<Ipc, SensorFrame, ()>,
    /// Register windows, plant → controller (realtime).
    pub window: Publisher<Ipc, SensorWindow, ()>,
    /// Plant truth, plant → recorder.
    pub truth: Publisher<Ipc, PlantTruth, ()>,
    /// Events.
    pub events: Publisher<Ipc, EventRecord, ()>,
    /// The link's passages while a link fault acts, plant → recorder.
    pub link: Publisher<Ipc, LinkPassage, ()>,
    /// Commands, controller → plant ([`COMMAND_BUFFER`] deep).
    pub commands: Subscriber<Ipc, Command, ()>,
    /// Live fault requests (`msr-hil fault`), and the plant's own forwards coming back.
    fault_requests: Subscriber<Ipc, FaultRequest, ()>,
    /// Fault requests the plant forwards to the controller.
    fault_forward: Publisher<Ipc, FaultRequest, ()>,
    /// The fault service (kept open for its ports' lifetime).
    _faults: PubSub<FaultRequest>,
    /// Lockstep: the controller's wake-up after each command.
    command_ready: Option<WakeListener>,
    /// Lockstep: wakes the controller after each frame.
    frame_ready: Option<Wake>,
}

impl core::fmt::Debug for Ports {
    fn fmt(&self, f: &mut core::fmt::Formatter<'_>) -> core::fmt::Result {
        f.debug_struct("Ports")
            .field("services", &self.services)
            .finish_non_exhaustive()
    }
}

impl Ports {
    /// Opens the services of `names` for `mode` and creates the daemon's ports.
    pub fn open(
        node: &Node<Ipc>,
        names: &ServiceNames,
        mode: TimeMode,
    ) -> Result<Self, ServiceError> {
        let services = BenchServices::open(node, names, mode)?;
        let sensor = publisher(&services.sensor, mode, &names.sensor())?;
        let window = publisher(&services.window, TimeMode::Realtime, &names.sensor_window())?;
        let truth = publisher(&services.plant_truth, mode, &names.plant_truth())?;
        let events = publisher(&services.events, mode, &names.events())?;
        let link = publisher(&services.link, mode, &names.link())?;
        let commands = subscriber(&services.command, COMMAND_BUFFER, &names.command())?;
        let faults = open_fault_service(node, names.instance())?;
        let fault_name = fault_service_name(names.instance());
        let fault_requests = subscriber(&faults, 16, &fault_name)?;
        let fault_forward =
            faults
                .publisher_builder()
                .create()
                .map_err(|e| ServiceError::Port {
                    port: "publisher",
                    service: fault_name,
                    reason: format!("{e:?}"),
                })?;
        let (command_ready, frame_ready) = match mode {
            TimeMode::Lockstep => (
                Some(WakeListener::open(node, &names.command_ready())?),
                Some(Wake::open(node, &names.sensor_ready())?),
            ),
            TimeMode::Realtime => (None, None),
        };
        Ok(Self {
            services,
            sensor,
            window,
            truth,
            events,
            link,
            commands,
            fault_requests,
            fault_forward,
            _faults: faults,
            command_ready,
            frame_ready,
        })
    }

    /// Publishes a sensor frame (in lockstep, then wakes the controller if it is blocked
    /// waiting for it); false if the send failed.
    #[inline]
    pub fn publish_frame(&self, frame: SensorFrame) -> bool {
        let sent = send(&self.sensor, frame);
        if let Some(w) = &self.frame_ready {
            w.notify();
        }
        sent
    }

    /// Lockstep: one pause of the wait for a command, `waited_ns` into a wait of at most
    /// `timeout_ns` (see `msr_shared::wake::WakeListener::pause`): spin, then block until
    /// the controller's wake-up. Never allocates.
    #[inline]
    pub fn pause_for_command(&self, waited_ns: u64, timeout_ns: u64) {
        msr_shared::wake::pause(self.command_ready.as_ref(), waited_ns, timeout_ns);
    }

    /// Lockstep: the command waited for came (see
    /// `msr_shared::wake::WakeListener::answered`: the next wait's spin).
    #[inline]
    pub fn command_answered(&self) {
        if let Some(l) = &self.command_ready {
            l.answered();
        }
    }

    /// Publishes a register window, stamping `header.stamp_ns` now: copied once, straight
    /// into the loaned shared-memory sample (16 KiB, never on the stack). False on failure.
    #[inline]
    #[allow(unsafe_code)]
    pub fn publish_window(&self, window: &SensorWindow) -> bool {
        match self.window.loan_uninit() {
            Ok(mut sample) => {
                let dst = sample.payload_mut().as_mut_ptr();
                // SAFETY: `dst` points to one properly aligned, writable SensorWindow in
                // the loaned sample; `window` is a valid one and the two do not overlap.
                // After the copy every byte is initialised.
                let sample = unsafe {
                    core::ptr::copy_nonoverlapping(window as *const SensorWindow, dst, 1);
                    (*dst).header.stamp_ns = monotonic_ns();
                    sample.assume_init()
                };
                sample.send().is_ok()
            }
            Err(_) => false,
        }
    }

    /// Publishes a truth sample; false on failure.
    #[inline]
    pub fn publish_truth(&self, truth: PlantTruth) -> bool {
        send(&self.truth, truth)
    }

    /// Publishes an event; false on failure.
    pub fn publish_event(&self, event: EventRecord) -> bool {
        send(&self.events, event)
    }

    /// Publishes a link passage; false on failure.
    pub fn publish_passage(&self, p: LinkPassage) -> bool {
        send(&self.link, p)
    }

    /// The next command in arrival order, copied out of shared memory.
    #[inline]
    pub fn next_command(&self) -> Result<Option<Command>, ReceiveError> {
        Ok(self.commands.receive()?.map(|sample| *sample.payload()))
    }

    /// The next live fault request, copied out of shared memory.
    #[inline]
    pub fn next_fault_request(&self) -> Result<Option<FaultRequest>, ReceiveError> {
        Ok(self
            .fault_requests
            .receive()?
            .map(|sample| *sample.payload()))
    }

    /// Sends a fault request to the controller, stamped now; false on failure.
    pub fn forward_fault(&self, request: FaultRequest) -> bool {
        send(&self.fault_forward, request)
    }

    /// How many publishers the command service has (lockstep waits for the controller's).
    pub fn command_publishers(&self) -> usize {
        self.services
            .command
            .dynamic_config()
            .number_of_publishers()
    }
}
