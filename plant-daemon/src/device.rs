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
use msr_shared::device::{DeviceRequest, DeviceResponse, op, open_device_service, status};
use msr_shared::services::{BenchServices, ServiceError, ServiceNames, create_node, open_view};
use msr_shared::wire::{ControllerTelemetry, EventRecord, PlantTruth};
use std::sync::Arc;
use std::sync::atomic::{AtomicBool, AtomicU32, AtomicU64, Ordering};
use std::thread::JoinHandle;
use std::time::{Duration, Instant};

pub use msr_shared::device::RESET_TIMEOUT;

const NO_REQUEST: u32 = 0;
const RESET: u32 = 1;
const RESET_FORCED: u32 = 2;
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

    /// Loop side: a pending reset request, `Some(force)`; one atomic load when there is
    /// none.
    #[inline]
    pub fn take_reset(&self) -> Option<bool> {
        match self.request.load(Ordering::Acquire) {
            NO_REQUEST => None,
            r => {
                self.request.store(NO_REQUEST, Ordering::Release);
                Some(r == RESET_FORCED)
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
    fn reset(&self, force: bool, timeout: Duration) -> Option<bool> {
        self.answer.store(ANSWER_NONE, Ordering::Release);
        let r = if force { RESET_FORCED } else { RESET };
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

fn serve(info: &DeviceInfo, shared: &DeviceShared, done: &AtomicBool) -> Result<(), ServiceError> {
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
    let views = (
        open_view::<ControllerTelemetry>(&node, &names.view_controller_telemetry())?,
        open_view::<PlantTruth>(&node, &names.view_plant_truth())?,
        open_view::<EventRecord>(&node, &names.view_events())?,
    );
    let mut seq = 0u64;
    let mut controllers_seen = 0u64;
    let mut connected = false;
    while !done.load(Ordering::Relaxed) {
        let publishers = services.command.dynamic_config().number_of_publishers() as u32;
        if publishers > 0 && !connected {
            controllers_seen += 1;
        }
        connected = publishers > 0;
        let req = match server.receive() {
            Ok(Some(r)) => r,
            Ok(None) | Err(_) => {
                std::thread::sleep(Duration::from_millis(5));
                continue;
            }
        };
        let q: DeviceRequest = *req.payload();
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
            op::RESET => match shared.reset(q.force != 0, RESET_TIMEOUT) {
                Some(true) => r.set_message("the plant is at its initial state"),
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
            },
            other => {
                r.status = status::REFUSED;
                r.set_message(&format!("unknown request {other}"));
            }
        }
        let view_subscribers = views.0.dynamic_config().number_of_subscribers()
            + views.1.dynamic_config().number_of_subscribers()
            + views.2.dynamic_config().number_of_subscribers();
        r.header.seq = seq;
        seq += 1;
        r.header.stamp_ns = monotonic_ns();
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
        r.command_publishers = services.command.dynamic_config().number_of_publishers() as u32;
        r.truth_subscribers = services
            .plant_truth
            .dynamic_config()
            .number_of_subscribers() as u32;
        r.view_subscribers = view_subscribers as u32;
        r.watchdog_trips = shared.watchdog_trips.load(Ordering::Relaxed);
        r.resets = shared.resets.load(Ordering::Relaxed);
        r.controllers_seen = controllers_seen;
        r.set_scenario(&info.scenario);
        let _ = req.send_copy(r);
    }
    Ok(())
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn a_reset_is_answered_by_the_loop_or_withdrawn() {
        let s = Arc::new(DeviceShared::default());
        assert_eq!(s.take_reset(), None);
        // No loop: withdrawn after the timeout, and the loop then finds nothing.
        assert_eq!(s.reset(false, Duration::from_millis(20)), None);
        assert_eq!(s.take_reset(), None);
        // A loop that refuses, then one that resets.
        for (force, done) in [(false, false), (true, true)] {
            let l = s.clone();
            let lp = std::thread::spawn(move || {
                loop {
                    if let Some(f) = l.take_reset() {
                        assert_eq!(f, force);
                        l.answer_reset(done);
                        return;
                    }
                    std::thread::sleep(Duration::from_millis(1));
                }
            });
            assert_eq!(s.reset(force, Duration::from_secs(5)), Some(done));
            lp.join().unwrap();
        }
        assert_eq!(s.resets.load(Ordering::Relaxed), 1);
    }
}
