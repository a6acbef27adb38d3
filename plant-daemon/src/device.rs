//! The daemon's device service (`msr-hil/<instance>/device`, [`msr_shared::device`]): a
//! non-real-time thread answers `msr-hil status` and `msr-hil reset`.
//!
//! The plant loop and the thread share [`DeviceShared`], atomics only: the loop stores
//! what it last published (plant time, amplifier status, board flags, active faults) with
//! relaxed stores after each truth sample, and takes a reset request with one atomic load
//! per wake ([`DeviceShared::take_reset`]); neither side allocates, locks or blocks the
//! other. The thread counts the controller (command publishers) and the recorders and
//! viewers (subscribers) from the services' own records.

use iceoryx2::prelude::PortFactory as _;
use msr_shared::clock::monotonic_ns;
use msr_shared::config::TimeMode;
use msr_shared::device::{
    DEVICE_EVENTS, DeviceRequest, DeviceResponse, op, open_device_service, status,
};
use msr_shared::services::{BenchServices, Ipc, ServiceError, ServiceNames, create_node};
use msr_shared::wire::{ControllerTelemetry, EventRecord, PlantTruth};
use std::sync::Arc;
use std::sync::atomic::{AtomicBool, AtomicU32, AtomicU64, Ordering};
use std::thread::JoinHandle;
use std::time::{Duration, Instant};

pub use msr_shared::device::RESET_TIMEOUT;

const NO_REQUEST: u32 = 0;
/// A request is pending (bit 0); bit 1 forces it; bits 8.. hold the named state's index
/// plus one (0: the initial state).
const RESET: u32 = 1;
const FORCED: u32 = 2;
const STATE_SHIFT: u32 = 8;
const ANSWER_NONE: u32 = 0;
const ANSWER_DONE: u32 = 1;
const ANSWER_REFUSED: u32 = 2;

/// What the plant loop shares with the device thread.
#[derive(Debug, Default)]
pub struct DeviceShared {
    plant_time_ns: AtomicU64,
    amp_status: [AtomicU32; 2],
    board_flags: AtomicU32,
    active_faults: AtomicU64,
    watchdog_trips: AtomicU64,
    resets: AtomicU64,
    request: AtomicU32,
    answer: AtomicU32,
}

impl DeviceShared {
    /// Loop side: the truth sample just published (relaxed stores, no allocation).
    #[inline]
    pub fn note(&self, t: &PlantTruth) {
        self.plant_time_ns
            .store((t.time_s * 1e9).round() as u64, Ordering::Relaxed);
        self.amp_status[0].store(t.amp_status[0], Ordering::Relaxed);
        self.amp_status[1].store(t.amp_status[1], Ordering::Relaxed);
        self.board_flags.store(t.board_flags, Ordering::Relaxed);
        self.active_faults.store(t.active_faults, Ordering::Relaxed);
    }

    /// Loop side: a watchdog trip.
    pub fn note_trip(&self) {
        self.watchdog_trips.fetch_add(1, Ordering::Relaxed);
    }

    /// Loop side: a pending reset request, `Some((force, state))` (`state`: the index of
    /// a named state of the scenario, `None` for the initial state); one atomic load when
    /// there is none.
    #[inline]
    pub fn take_reset(&self) -> Option<(bool, Option<usize>)> {
        match self.request.load(Ordering::Acquire) {
            NO_REQUEST => None,
            r => {
                self.request.store(NO_REQUEST, Ordering::Release);
                let state = (r >> STATE_SHIFT).checked_sub(1).map(|i| i as usize);
                Some((r & FORCED != 0, state))
            }
        }
    }

    /// Loop side: the reset was done (`true`) or refused (an amplifier is enabled).
    pub fn answer_reset(&self, done: bool) {
        if done {
            self.resets.fetch_add(1, Ordering::Relaxed);
        }
        let a = if done { ANSWER_DONE } else { ANSWER_REFUSED };
        self.answer.store(a, Ordering::Release);
    }

    /// Thread side: posts a reset and waits for the loop's answer (`None`: not taken
    /// within `timeout`, withdrawn).
    fn reset(&self, force: bool, state: Option<usize>, timeout: Duration) -> Option<bool> {
        self.answer.store(ANSWER_NONE, Ordering::Release);
        let index = state.map_or(0, |i| i as u32 + 1);
        let r = RESET | if force { FORCED } else { 0 } | (index << STATE_SHIFT);
        self.request.store(r, Ordering::Release);
        let start = Instant::now();
        loop {
            match self.answer.swap(ANSWER_NONE, Ordering::AcqRel) {
                ANSWER_DONE => return Some(true),
                ANSWER_REFUSED => return Some(false),
                _ => {}
            }
            if start.elapsed() > timeout
                && self
                    .request
                    .compare_exchange(r, NO_REQUEST, Ordering::AcqRel, Ordering::Relaxed)
                    .is_ok()
            {
                return None;
            }
            std::thread::sleep(Duration::from_micros(500));
        }
    }
}

/// The device thread; stops (and is joined) on drop.
#[derive(Debug)]
pub struct DeviceServer {
    done: Arc<AtomicBool>,
    handle: Option<JoinHandle<()>>,
}

impl Drop for DeviceServer {
    fn drop(&mut self) {
        self.done.store(true, Ordering::Relaxed);
        if let Some(h) = self.handle.take() {
            let _ = h.join();
        }
    }
}

/// What the thread knows of its daemon.
#[derive(Debug, Clone)]
pub struct DeviceInfo {
    /// The instance's names.
    pub names: ServiceNames,
    /// Time mode.
    pub mode: TimeMode,
    /// Serving as a standing device (`--serve`).
    pub serving: bool,
    /// Scenario name.
    pub scenario: String,
    /// The scenario's named states, in name order (their index is what the loop gets).
    pub states: Vec<String>,
    /// CLOCK_MONOTONIC of the daemon's start, ns.
    pub started_ns: u64,
}

impl DeviceServer {
    /// Starts the device thread (its own iceoryx2 node; an error ends only the thread,
    /// with a message on stderr: the plant loop never depends on it).
    pub fn spawn(info: DeviceInfo, shared: Arc<DeviceShared>) -> std::io::Result<Self> {
        let done = Arc::new(AtomicBool::new(false));
        let d = done.clone();
        let handle = std::thread::Builder::new()
            .name("device".into())
            .spawn(move || {
                if let Err(e) = serve(&info, &shared, &d) {
                    eprintln!("plant-daemon: status and reset unavailable: {e}");
                }
            })?;
        Ok(Self {
            done,
            handle: Some(handle),
        })
    }
}

/// The view services a viewer reads, opened (never created: a view service exists only
/// where a relay runs, which is how viewers tell a realtime bench from a lockstep one).
struct Views {
    services: [Option<ViewService>; 3],
    /// A subscriber of the view events: the last events for `msr-hil status`.
    events: Option<iceoryx2::port::subscriber::Subscriber<Ipc, EventRecord, ()>>,
    last: std::collections::VecDeque<String>,
}

enum ViewService {
    Telemetry(msr_shared::services::PubSub<ControllerTelemetry>),
    Truth(msr_shared::services::PubSub<PlantTruth>),
    Events(msr_shared::services::PubSub<EventRecord>),
}

impl ViewService {
    fn subscribers(&self, ids: &mut Vec<iceoryx2::identifiers::UniqueNodeId>) {
        let mut each =
            |d: &iceoryx2::service::dynamic_config::publish_subscribe::SubscriberDetails| {
                ids.push(d.node_id);
                iceoryx2::prelude::CallbackProgression::Continue
            };
        match self {
            Self::Telemetry(s) => s.dynamic_config().list_subscribers(&mut each),
            Self::Truth(s) => s.dynamic_config().list_subscribers(&mut each),
            Self::Events(s) => s.dynamic_config().list_subscribers(&mut each),
        }
    }
}

fn open_existing<T: core::fmt::Debug + iceoryx2::prelude::ZeroCopySend + 'static>(
    node: &iceoryx2::prelude::Node<Ipc>,
    name: &str,
) -> Option<msr_shared::services::PubSub<T>> {
    let sname = iceoryx2::prelude::ServiceName::new(name).ok()?;
    node.service_builder(&sname)
        .publish_subscribe::<T>()
        .open()
        .ok()
}

impl Views {
    fn new() -> Self {
        Self {
            services: [None, None, None],
            events: None,
            last: std::collections::VecDeque::new(),
        }
    }

    /// Opens the view services that exist now and were not open yet.
    fn open(&mut self, node: &iceoryx2::prelude::Node<Ipc>, names: &ServiceNames) {
        if self.services[0].is_none() {
            self.services[0] =
                open_existing(node, &names.view_controller_telemetry()).map(ViewService::Telemetry);
        }
        if self.services[1].is_none() {
            self.services[1] =
                open_existing(node, &names.view_plant_truth()).map(ViewService::Truth);
        }
        if self.services[2].is_none()
            && let Some(s) = open_existing::<EventRecord>(node, &names.view_events())
        {
            self.events = s.subscriber_builder().buffer_size(64).create().ok();
            self.services[2] = Some(ViewService::Events(s));
        }
    }

    /// Takes the view events that came, keeping the last [`DEVICE_EVENTS`] as lines.
    fn drain(&mut self) {
        let Some(sub) = &self.events else { return };
        while let Ok(Some(e)) = sub.receive() {
            let line = event_line(e.payload().text());
            if self.last.len() == DEVICE_EVENTS {
                self.last.pop_front();
            }
            self.last.push_back(line);
        }
    }

    /// The nodes of the view services' subscribers (this thread's own among them: its
    /// node is left out by name later).
    fn subscribers(&self, ids: &mut Vec<iceoryx2::identifiers::UniqueNodeId>) {
        for s in self.services.iter().flatten() {
            s.subscribers(ids);
        }
    }
}

/// One event as a short line: `12.345 s plant-daemon watchdog silent_s=0.25 ...`.
pub fn event_line(text: &str) -> String {
    let Ok(serde_json::Value::Object(m)) = serde_json::from_str::<serde_json::Value>(text) else {
        return text.chars().take(160).collect();
    };
    let s = |k: &str| m.get(k).and_then(|v| v.as_str()).unwrap_or("?");
    let mut line = format!("{} {}", s("source"), s("kind"));
    for (k, v) in &m {
        if matches!(k.as_str(), "source" | "kind" | "t_ns" | "rt") || v.is_object() {
            continue;
        }
        let v = match v {
            serde_json::Value::String(x) => x.clone(),
            serde_json::Value::Number(x) => x.to_string(),
            other => other.to_string(),
        };
        line.push_str(&format!(" {k}={v}"));
        if line.len() > 160 {
            break;
        }
    }
    let mut n = line.len().min(180);
    while !line.is_char_boundary(n) {
        n -= 1;
    }
    line.truncate(n);
    line
}

/// The prefix of the viewers' relay's node name ([`crate::relay`]): the relay is part of
/// the bench (or of this daemon), not a recorder or viewer of its own.
const RELAY_NODE: &str = "msr-hil-relay-";

/// The alive iceoryx2 nodes (id, `name (pid N)`) other than this thread's own and the
/// viewers' relays.
fn attached_nodes(
    node: &iceoryx2::prelude::Node<Ipc>,
) -> Vec<(iceoryx2::identifiers::UniqueNodeId, String)> {
    use iceoryx2::node::NodeView as _;
    let mut out = Vec::new();
    let _ = iceoryx2::prelude::Node::<Ipc>::list(node.config(), |state| {
        if let iceoryx2::prelude::NodeState::Alive(v) = state
            && v.id() != node.id()
            && let Some(d) = v.details()
            && !d.name().as_str().starts_with(RELAY_NODE)
        {
            out.push((
                *v.id(),
                format!("{} (pid {})", d.name().as_str(), d.process_id().value()),
            ));
        }
        iceoryx2::prelude::CallbackProgression::Continue
    });
    out
}

/// How many controllers have come (command publishers appearing), counted by the thread.
#[derive(Debug, Default)]
struct Controllers {
    seen: u64,
    connected: bool,
}

impl Controllers {
    /// The command service has `publishers` now: a controller that was not there before
    /// is a new one.
    fn note(&mut self, publishers: usize) {
        if publishers > 0 && !self.connected {
            self.seen += 1;
        }
        self.connected = publishers > 0;
    }
}

/// The device thread's end of the service: the server, the bench services it counts
/// participants of, and its node (declared last: dropped after the ports).
struct Endpoint {
    server: iceoryx2::port::server::Server<Ipc, DeviceRequest, (), DeviceResponse, ()>,
    _service: msr_shared::device::DeviceService,
    services: BenchServices,
    node: iceoryx2::prelude::Node<Ipc>,
}

impl Endpoint {
    fn open(info: &DeviceInfo) -> Result<Self, ServiceError> {
        let names = &info.names;
        let node = create_node(&format!("plant-daemon-device-{}", names.instance()))?;
        let service = open_device_service(&node, names)?;
        let server = service
            .server_builder()
            .create()
            .map_err(|e| ServiceError::Port {
                port: "server",
                service: names.device(),
                reason: format!("{e:?}"),
            })?;
        let services = BenchServices::open(&node, names, info.mode)?;
        Ok(Self {
            server,
            _service: service,
            services,
            node,
        })
    }

    /// Who is attached: the recorders (the nodes of the truth's subscribers) and the
    /// viewers (those of the view services' subscribers), by name; the relays are the
    /// bench's own and left out.
    fn attached(&self, views: &Views) -> (Vec<String>, Vec<String>) {
        let nodes = attached_nodes(&self.node);
        let known = |id: &iceoryx2::identifiers::UniqueNodeId| {
            nodes
                .iter()
                .find(|(n, _)| n == id)
                .map(|(_, name)| name.clone())
        };
        let mut truth_ids = Vec::new();
        self.services
            .plant_truth
            .dynamic_config()
            .list_subscribers(|d| {
                truth_ids.push(d.node_id);
                iceoryx2::prelude::CallbackProgression::Continue
            });
        let recorders: Vec<String> = truth_ids.iter().filter_map(known).collect();
        let mut view_ids = Vec::new();
        views.subscribers(&mut view_ids);
        let mut viewers: Vec<String> = view_ids.iter().filter_map(known).collect();
        viewers.sort();
        viewers.dedup();
        (recorders, viewers)
    }

    fn command_publishers(&self) -> usize {
        self.services
            .command
            .dynamic_config()
            .number_of_publishers()
    }
}

fn serve(info: &DeviceInfo, shared: &DeviceShared, done: &AtomicBool) -> Result<(), ServiceError> {
    let end = Endpoint::open(info)?;
    let mut views = Views::new();
    let mut seq = 0u64;
    let mut controllers = Controllers::default();
    let mut cleaned = Instant::now();
    while !done.load(Ordering::Relaxed) {
        // A controller killed with SIGKILL leaves its publisher in the command service's
        // records until someone removes its dead node: this thread does, twice a second,
        // so that status sees it gone (and the next controller as a new one).
        if cleaned.elapsed() > Duration::from_millis(500) {
            cleaned = Instant::now();
            let _ = end.node.try_cleanup_dead_nodes();
        }
        controllers.note(end.command_publishers());
        views.open(&end.node, &info.names);
        views.drain();
        let req = match end.server.receive() {
            Ok(Some(r)) => r,
            Ok(None) | Err(_) => {
                std::thread::sleep(Duration::from_millis(5));
                continue;
            }
        };
        let mut r = answer(req.payload(), info, shared);
        let (recorders, viewers) = end.attached(&views);
        fill_status(&mut r, info, shared, &end, &controllers);
        r.truth_subscribers = recorders.len() as u32;
        r.view_subscribers = viewers.len() as u32;
        let mut attached = recorders.clone();
        attached.extend(viewers.iter().filter(|v| !recorders.contains(v)).cloned());
        r.set_attached(&attached.join(", "));
        r.set_events(&views.last.iter().cloned().collect::<Vec<_>>().join("\n"));
        r.header.seq = seq;
        seq += 1;
        r.header.stamp_ns = monotonic_ns();
        let _ = req.send_copy(r);
    }
    Ok(())
}

/// The answer to request `q`: status, a reset (refused by a run's plant, or for a state
/// the scenario does not name; else posted to the loop), or an unknown operation refused.
fn answer(q: &DeviceRequest, info: &DeviceInfo, shared: &DeviceShared) -> DeviceResponse {
    let names = &info.names;
    let mut r = DeviceResponse::default();
    match q.op {
        op::STATUS => r.set_message("status"),
        op::RESET if !info.serving => {
            r.status = status::REFUSED;
            r.set_message(&format!(
                "instance {:?} is a run's plant (msr-hil run, or plant-daemon without \
                 --serve), not a standing device: reset is for plant-daemon --serve; \
                 a run starts at its initial state",
                names.instance()
            ));
        }
        op::RESET => {
            let wanted = q.state_name();
            let index = wanted.map(|n| info.states.iter().position(|s| s == n));
            match index {
                Some(None) => {
                    r.status = status::REFUSED;
                    r.set_message(&format!(
                        "refused: scenario {:?} names no state {:?}; its states: {}",
                        info.scenario,
                        wanted.unwrap_or(""),
                        std::iter::once(msr_shared::states::INITIAL)
                            .chain(info.states.iter().map(String::as_str))
                            .collect::<Vec<_>>()
                            .join(", ")
                    ));
                }
                Some(Some(i)) => reset_answer(&mut r, shared, q.force != 0, Some(i), wanted),
                None => reset_answer(&mut r, shared, q.force != 0, None, None),
            }
        }
        other => {
            r.status = status::REFUSED;
            r.set_message(&format!("unknown request {other}"));
        }
    }
    r
}

/// The daemon's state in every answer: process, mode, uptime, what the loop last
/// published, the controllers and the counters.
fn fill_status(
    r: &mut DeviceResponse,
    info: &DeviceInfo,
    shared: &DeviceShared,
    end: &Endpoint,
    controllers: &Controllers,
) {
    r.serving = u32::from(info.serving);
    r.pid = std::process::id();
    r.mode = match info.mode {
        TimeMode::Realtime => 0,
        TimeMode::Lockstep => 1,
    };
    r.uptime_s = monotonic_ns().saturating_sub(info.started_ns) as f64 * 1e-9;
    r.plant_time_s = shared.plant_time_ns.load(Ordering::Relaxed) as f64 * 1e-9;
    r.amp_status = [
        shared.amp_status[0].load(Ordering::Relaxed),
        shared.amp_status[1].load(Ordering::Relaxed),
    ];
    r.board_flags = shared.board_flags.load(Ordering::Relaxed);
    r.active_faults = shared.active_faults.load(Ordering::Relaxed);
    r.command_publishers = end.command_publishers() as u32;
    r.watchdog_trips = shared.watchdog_trips.load(Ordering::Relaxed);
    r.resets = shared.resets.load(Ordering::Relaxed);
    r.controllers_seen = controllers.seen;
    r.set_scenario(&info.scenario);
}

/// Posts a reset to `state` and fills the answer.
fn reset_answer(
    r: &mut DeviceResponse,
    shared: &DeviceShared,
    force: bool,
    state: Option<usize>,
    name: Option<&str>,
) {
    let what = match name {
        Some(n) => format!("the plant is in state {n:?}"),
        None => "the plant is at its initial state".to_string(),
    };
    match shared.reset(force, state, RESET_TIMEOUT) {
        Some(true) => r.set_message(&what),
        Some(false) => {
            r.status = status::REFUSED;
            r.set_message(
                "refused: an amplifier is enabled (a controller drives the plant); \
                 stop the controller first, or reset with --force",
            );
        }
        None => {
            r.status = status::NOT_APPLIED;
            r.set_message(&format!(
                "the plant loop did not take the reset within {} s; nothing changed",
                RESET_TIMEOUT.as_secs()
            ));
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn a_reset_is_answered_by_the_loop_or_withdrawn() {
        let s = Arc::new(DeviceShared::default());
        assert_eq!(s.take_reset(), None);
        // No loop: withdrawn after the timeout, and the loop then finds nothing.
        assert_eq!(s.reset(false, None, Duration::from_millis(20)), None);
        assert_eq!(s.take_reset(), None);
        // A loop that refuses, then one that resets.
        for (force, done, state) in [(false, false, None), (true, true, Some(3))] {
            let l = s.clone();
            let lp = std::thread::spawn(move || {
                loop {
                    if let Some(f) = l.take_reset() {
                        assert_eq!(f, (force, state));
                        l.answer_reset(done);
                        return;
                    }
                    std::thread::sleep(Duration::from_millis(1));
                }
            });
            assert_eq!(s.reset(force, state, Duration::from_secs(5)), Some(done));
            lp.join().unwrap();
        }
        assert_eq!(s.resets.load(Ordering::Relaxed), 1);
    }
}
