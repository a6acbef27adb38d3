//! The controller's iceoryx2 ports, created once at start-up. The sensor subscriber (and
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
use msr_shared::wire::{
    Command, ControllerTelemetry, EventRecord, SensorFrame, SensorWindow, read,
};
use std::sync::Arc;

/// Every port the controller uses.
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
            tuning: Arc::new(crate::tuning::TuningMailbox::new()),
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

    /// Realtime: takes the newest register window waiting into `reader` (held in shared
    /// memory, not copied). Never allocates.
    #[inline]
    pub fn newest_window(&self, reader: &mut WindowReader) {
        if let Some(window) = &self.window {
            while let Ok(Some(sample)) = window.receive() {
                reader.newest = Some(sample);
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

/// The controller's side of the realtime register window: holds the newest window (in
/// shared memory) and reads the entry of a read instant from it, as a board register read
/// would return the value of that instant.
#[derive(Default)]
pub struct WindowReader {
    newest: Option<Sample<Ipc, SensorWindow, ()>>,
    last_seq: Option<u64>,
}

impl core::fmt::Debug for WindowReader {
    fn fmt(&self, f: &mut core::fmt::Formatter<'_>) -> core::fmt::Result {
        f.debug_struct("WindowReader")
            .field("has_window", &self.newest.is_some())
            .field("last_seq", &self.last_seq)
            .finish()
    }
}

impl WindowReader {
    /// A reader with no window yet.
    pub fn new() -> Self {
        Self::default()
    }

    /// Forgets which window was read last (the start-up wait only looks for a window; the
    /// first cycle's read is then a first read, even of the same window).
    pub fn forget_last_read(&mut self) {
        self.last_seq = None;
    }

    /// Reads the registers of the present instant from the newest window into `into` (see
    /// [`SensorWindow::pick`]) and returns that read instant (CLOCK_MONOTONIC, taken once
    /// the newest window is in hand, as a board's register read returns the value of the
    /// moment it is read). When the bench cannot give a sample of this instant, the read is
    /// no new sample: `into` keeps the previous frame (so the cycle holds, as on a stale
    /// frame, and the next backward difference spans the ticks since) with the read flag
    /// that says why: [`read::OLD_WINDOW`] for a window read before (the plant has not
    /// prepared the next one yet), [`read::LATE`] for a read past the window's end. A
    /// window that says END_OF_RUN is always taken, late or not. `None`, `into`
    /// unchanged, while no window has come.
    #[inline]
    pub fn read(&mut self, ports: &Ports, into: &mut SensorFrame) -> Option<u64> {
        ports.newest_window(self);
        let read_ns = msr_shared::clock::monotonic_ns();
        let frame = self
            .newest
            .as_ref()
            .and_then(|w| w.payload().pick(read_ns))?;
        let again = self.last_seq == Some(frame.header.seq);
        let off = frame.read_flags & (read::LATE | read::EARLY) != 0;
        // The end of the run is news whenever it is read: a plant that woke late at its
        // end publishes the last window from the end instant, which a read may be past.
        let end = frame.board_flags & msr_shared::wire::board::END_OF_RUN != 0 && !again;
        if self.last_seq.is_some() && (again || off) && !end {
            into.read_flags =
                frame.read_flags | read::HELD | if again { read::OLD_WINDOW } else { 0 };
            return Some(read_ns);
        }
        self.last_seq = Some(frame.header.seq);
        *into = frame;
        Some(read_ns)
    }
}
