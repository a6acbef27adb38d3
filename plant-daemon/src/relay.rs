//! The viewers' relay of a realtime run: a thread of the bench (or of a standing plant
//! daemon, `plant-daemon --serve`, whose controllers come and go) that republishes the
//! controller telemetry, the plant truth and the events on view services
//! (`msr-hil/<instance>/view/...`, [`open_view`]) for `msr-hil watch` and `msr-hil live`.
//!
//! iceoryx2 connects a new subscriber inside the publisher's next send, and drops a
//! leaving one there too: a viewer subscribed to the controller's telemetry port made the
//! controller map its receive queue inside a cycle (measured by `tests/it/live/subscriber_churn.rs`:
//! 0.2–0.4 ms per join, in a 0.5 ms period). The relay subscribes once, before the
//! children start, so the loops' publishers never see a subscriber come or go; viewers
//! come and go on the relay's publishers, in this non-real-time thread. It creates its
//! view services before the bench's own services exist, which is how a viewer tells a
//! realtime bench (use the view services) from a lockstep one or processes started by hand
//! (no relay: subscribe directly, see msr-hil's `live::Taps::open`).
//!
//! Lockstep has no relay: it has no deadlines, so a viewer joining costs speed, never
//! results, and a relay draining three services beside the two spinning processes would
//! slow every run.

use anyhow::Context;
use iceoryx2::port::publisher::Publisher;
use iceoryx2::port::subscriber::Subscriber;
use iceoryx2::prelude::*;
use msr_shared::config::TimeMode;
use msr_shared::services::{
    Ipc, PubSub, RECORDER_BUFFER, ServiceNames, create_node, open, open_view, publisher, subscriber,
};
use msr_shared::wire::{ControllerTelemetry, EventRecord, PlantTruth};
use std::fmt::Debug;
use std::sync::Arc;
use std::sync::atomic::{AtomicBool, Ordering};
use std::thread::JoinHandle;
use std::time::Duration;

/// How often the relay drains its subscribers: at 20 kHz a 16 384-sample buffer holds
/// 0.8 s, so 1 ms is far inside it, and viewers refresh at most every 20 ms.
pub const POLL: Duration = Duration::from_millis(1);

/// What the relay forwarded.
#[derive(Debug, Clone, Copy, Default, PartialEq, Eq)]
pub struct RelayStats {
    /// Samples received from the bench's services and republished (every one, whether a
    /// viewer was there or not).
    pub relayed: u64,
}

/// The running relay; [`Relay::stop`] ends it (dropping it, too).
#[derive(Debug)]
pub struct Relay {
    stop: Arc<AtomicBool>,
    thread: Option<JoinHandle<anyhow::Result<RelayStats>>>,
}

/// One relayed service: the bench's service, the relay's subscriber to it, the view
/// service and the relay's publisher on it.
struct Link<T: Debug + ZeroCopySend + Copy + 'static> {
    source: PubSub<T>,
    sub: Subscriber<Ipc, T, ()>,
    view: PubSub<T>,
    view_name: String,
    publisher: Option<Publisher<Ipc, T, ()>>,
    seen: bool,
}

impl<T: Debug + ZeroCopySend + Copy + 'static> Link<T> {
    /// The view service `view_name` must exist already (see [`Relay::start`]).
    fn new(node: &Node<Ipc>, name: &str, view_name: String) -> anyhow::Result<Self> {
        let view = open_view::<T>(node, &view_name)?;
        let publisher = Some(publisher(&view, TimeMode::Realtime, &view_name)?);
        let source = open::<T>(node, name, TimeMode::Realtime, 0)?;
        let sub = subscriber(&source, RECORDER_BUFFER, name)?;
        Ok(Self {
            source,
            sub,
            view,
            view_name,
            publisher,
            seen: false,
        })
    }

    /// Forwards every waiting sample. With `mirror`, the view publisher follows the
    /// bench's: once data has flowed and the bench's last publisher has gone (the
    /// controller ended), the relay drops its own after forwarding what was left, so a
    /// viewer sees the publisher go as it did before; it comes back with a new one (a
    /// restarted controller).
    fn forward(&mut self, mirror: bool) -> anyhow::Result<u64> {
        let gone = mirror && self.source.dynamic_config().number_of_publishers() == 0;
        if mirror && !gone && self.publisher.is_none() {
            self.publisher = Some(publisher(&self.view, TimeMode::Realtime, &self.view_name)?);
        }
        let mut n = 0;
        while let Some(s) = self
            .sub
            .receive()
            .map_err(|e| anyhow::anyhow!("the relay cannot receive: {e:?}"))?
        {
            n += 1;
            if let Some(p) = &self.publisher
                && let Ok(out) = p.loan_uninit()
            {
                // A full or absent viewer only loses its own sample (safe overflow).
                let _ = out.write_payload(*s.payload()).send();
            }
        }
        self.seen |= n > 0;
        if gone && self.seen {
            self.publisher = None;
        }
        Ok(n)
    }
}

impl Relay {
    /// Creates the view services of `names`, subscribes to the bench's telemetry, truth
    /// and events services (creating them with the realtime QoS if they do not exist yet)
    /// and relays until [`Relay::stop`]. Call it before anything else creates the bench's
    /// services (see the module documentation).
    pub fn start(names: &ServiceNames) -> anyhow::Result<Self> {
        let stop = Arc::new(AtomicBool::new(false));
        let flag = stop.clone();
        let names = names.clone();
        // iceoryx2's ports stay on the thread that made them; it says when it subscribed.
        let (ready_tx, ready_rx) = std::sync::mpsc::channel::<Result<(), String>>();
        let thread = std::thread::Builder::new()
            .name("view-relay".into())
            .spawn(move || -> anyhow::Result<RelayStats> {
                let ports = (|| -> anyhow::Result<_> {
                    let node = create_node(&format!("msr-hil-relay-{}", names.instance()))?;
                    // The view services first: they exist before the bench's services do.
                    let views = (
                        open_view::<ControllerTelemetry>(
                            &node,
                            &names.view_controller_telemetry(),
                        )?,
                        open_view::<PlantTruth>(&node, &names.view_plant_truth())?,
                        open_view::<EventRecord>(&node, &names.view_events())?,
                    );
                    let links = (
                        Link::<ControllerTelemetry>::new(
                            &node,
                            &names.controller_telemetry(),
                            names.view_controller_telemetry(),
                        )?,
                        Link::<PlantTruth>::new(
                            &node,
                            &names.plant_truth(),
                            names.view_plant_truth(),
                        )?,
                        Link::<EventRecord>::new(&node, &names.events(), names.view_events())?,
                    );
                    Ok((links, views, node))
                })();
                let ((mut ctrl, mut plant, mut events), _views, _node) = match ports {
                    Ok(p) => {
                        let _ = ready_tx.send(Ok(()));
                        p
                    }
                    Err(e) => {
                        let _ = ready_tx.send(Err(format!("{e:#}")));
                        return Err(e);
                    }
                };
                let mut stats = RelayStats::default();
                loop {
                    let stopping = flag.load(Ordering::Relaxed);
                    stats.relayed += ctrl.forward(true)?;
                    stats.relayed += plant.forward(false)?;
                    stats.relayed += events.forward(false)?;
                    if stopping {
                        return Ok(stats);
                    }
                    std::thread::sleep(POLL);
                }
            })
            .context("cannot start the viewers' relay thread")?;
        match ready_rx.recv() {
            Ok(Ok(())) => Ok(Self {
                stop,
                thread: Some(thread),
            }),
            Ok(Err(e)) => anyhow::bail!("the viewers' relay cannot start: {e}"),
            Err(_) => anyhow::bail!("the viewers' relay thread ended before it subscribed"),
        }
    }

    /// Forwards what is left and ends the relay; says what it forwarded.
    pub fn stop(mut self) -> anyhow::Result<RelayStats> {
        self.stop.store(true, Ordering::Relaxed);
        match self.thread.take().map(JoinHandle::join) {
            Some(Ok(r)) => r,
            Some(Err(_)) => anyhow::bail!("the viewers' relay thread panicked"),
            None => Ok(RelayStats::default()),
        }
    }
}

impl Drop for Relay {
    fn drop(&mut self) {
        self.stop.store(true, Ordering::Relaxed);
        if let Some(h) = self.thread.take() {
            let _ = h.join();
        }
    }
}
