//! The device service of a plant daemon, `msr-hil/<instance>/device`
//! ([`crate::services::ServiceNames::device`]): what `msr-hil status` asks every daemon
//! on the box, and how `msr-hil reset` returns a standing daemon's plant to its initial
//! state. Request-response; the daemon's non-real-time device thread is the one server.

use crate::services::{Ipc, MAX_NODES, ServiceError, ServiceNames};
use crate::wire::Header;
use iceoryx2::prelude::*;

/// Bytes of the text in a [`DeviceResponse`].
pub const DEVICE_MESSAGE_LEN: usize = 256;
/// Bytes of the scenario name in a [`DeviceResponse`].
pub const SCENARIO_NAME_LEN: usize = 64;
/// How long the daemon's device thread waits for the plant loop to take a reset.
pub const RESET_TIMEOUT: core::time::Duration = core::time::Duration::from_secs(2);
/// Extra wait of a client for an answer beyond its own timeout (a reset may take the
/// daemon [`RESET_TIMEOUT`]).
pub const ANSWER_SLACK: core::time::Duration = core::time::Duration::from_secs(3);
/// Clients the device service admits at once.
pub const MAX_DEVICE_CLIENTS: usize = 4;
/// Bytes of the last events in a [`DeviceResponse`] (one line each, newest last).
pub const DEVICE_EVENTS_LEN: usize = 1024;
/// Bytes of the list of attached recorders and viewers in a [`DeviceResponse`].
pub const DEVICE_ATTACHED_LEN: usize = 256;
/// Events a [`DeviceResponse`] carries at most.
pub const DEVICE_EVENTS: usize = 5;

/// Request operations ([`DeviceRequest::op`]).
pub mod op {
    /// The daemon's status.
    pub const STATUS: u32 = 0;
    /// Return the plant to its initial state (refused while an amplifier is enabled,
    /// unless `force`).
    pub const RESET: u32 = 1;
}

/// Response status codes ([`DeviceResponse::status`]).
pub mod status {
    /// Done (a reset: the plant is at its initial state).
    pub const OK: u32 = 0;
    /// Refused; nothing changed. The message says why.
    pub const REFUSED: u32 = 1;
    /// The plant loop did not take the request in time; nothing changed.
    pub const NOT_APPLIED: u32 = 2;
}

/// A request (client → plant daemon).
#[repr(C)]
#[derive(Debug, Clone, Copy, Default, PartialEq, ZeroCopySend)]
#[type_name("msr::DeviceRequest")]
pub struct DeviceRequest {
    /// Header.
    pub header: Header,
    /// [`op`] code.
    pub op: u32,
    /// Reset even while an amplifier is enabled (1) or not (0).
    pub force: u32,
    /// The state a reset returns to: a name of the scenario's `[states.NAME]`, zero-padded
    /// (empty, or `initial`: the initial state).
    pub state: [u8; crate::states::MAX_STATE_NAME],
}

impl DeviceRequest {
    /// A reset to `state` (`None`: the initial state), forced or not. A name longer than
    /// [`crate::states::MAX_STATE_NAME`] is refused by [`crate::states::validate_name`]
    /// before it gets here; it is cut to fit.
    pub fn reset(state: Option<&str>, force: bool) -> Self {
        let mut r = Self {
            op: op::RESET,
            force: u32::from(force),
            ..Default::default()
        };
        if let Some(name) = state {
            put(&mut r.state, name);
        }
        r
    }

    /// The state a reset asks for (`None`: the initial state).
    pub fn state_name(&self) -> Option<&str> {
        let n = self
            .state
            .iter()
            .position(|&c| c == 0)
            .unwrap_or(self.state.len());
        match get(&self.state, n) {
            "" | crate::states::INITIAL => None,
            s => Some(s),
        }
    }
}

/// The daemon's answer: its status after the request.
#[repr(C)]
#[derive(Debug, Clone, Copy, ZeroCopySend)]
#[type_name("msr::DeviceResponse")]
pub struct DeviceResponse {
    /// Header.
    pub header: Header,
    /// [`status`] code.
    pub status: u32,
    /// The daemon serves as a standing device (`--serve`): 1, else 0 (a run's plant).
    pub serving: u32,
    /// Its pid.
    pub pid: u32,
    /// 0 realtime, 1 lockstep.
    pub mode: u32,
    /// Seconds since the daemon started.
    pub uptime_s: f64,
    /// Plant time, s.
    pub plant_time_s: f64,
    /// Amplifier status words ([`crate::wire::amp`]).
    pub amp_status: [u32; 2],
    /// Board flags of the last sample ([`crate::wire::board`]).
    pub board_flags: u32,
    /// Publishers on the command service (a controller connected: ≥ 1).
    pub command_publishers: u32,
    /// Active fault slots ([`crate::wire::PlantTruth::active_faults`]).
    pub active_faults: u64,
    /// Subscribers of the plant truth (recorders).
    pub truth_subscribers: u32,
    /// Subscribers of the viewers' copies (`view/...`: `watch`, `live`).
    pub view_subscribers: u32,
    /// Watchdog trips since the daemon started.
    pub watchdog_trips: u64,
    /// Resets since the daemon started.
    pub resets: u64,
    /// Controllers seen connecting since the daemon started.
    pub controllers_seen: u64,
    /// UTF-8 scenario name, zero-padded.
    pub scenario: [u8; SCENARIO_NAME_LEN],
    /// Bytes of `message` in use.
    pub len: u32,
    /// Padding.
    pub reserved: u32,
    /// UTF-8 message (why a request was refused, or what was done).
    pub message: [u8; DEVICE_MESSAGE_LEN],
    /// Bytes of `events` in use.
    pub events_len: u32,
    /// Bytes of `attached` in use.
    pub attached_len: u32,
    /// The last few events the daemon's viewers got ([`DEVICE_EVENTS`] at most), one
    /// line each (`plant time / source kind / a few fields`), oldest first.
    pub events: [u8; DEVICE_EVENTS_LEN],
    /// The recorders and viewers attached, by their iceoryx2 node names, comma-separated.
    pub attached: [u8; DEVICE_ATTACHED_LEN],
}

impl Default for DeviceResponse {
    fn default() -> Self {
        Self {
            header: Header::default(),
            status: status::OK,
            serving: 0,
            pid: 0,
            mode: 0,
            uptime_s: 0.0,
            plant_time_s: 0.0,
            amp_status: [0; 2],
            board_flags: 0,
            command_publishers: 0,
            active_faults: 0,
            truth_subscribers: 0,
            view_subscribers: 0,
            watchdog_trips: 0,
            resets: 0,
            controllers_seen: 0,
            scenario: [0; SCENARIO_NAME_LEN],
            len: 0,
            reserved: 0,
            message: [0; DEVICE_MESSAGE_LEN],
            events_len: 0,
            attached_len: 0,
            events: [0; DEVICE_EVENTS_LEN],
            attached: [0; DEVICE_ATTACHED_LEN],
        }
    }
}

fn put(dst: &mut [u8], text: &str) -> usize {
    let mut n = text.len().min(dst.len());
    while !text.is_char_boundary(n) {
        n -= 1;
    }
    dst.fill(0);
    dst[..n].copy_from_slice(&text.as_bytes()[..n]);
    n
}

fn get(src: &[u8], n: usize) -> &str {
    let n = n.min(src.len());
    core::str::from_utf8(&src[..n]).unwrap_or("<invalid utf-8>")
}

impl DeviceResponse {
    /// Sets the message, truncated at a character boundary to fit.
    pub fn set_message(&mut self, text: &str) {
        self.len = put(&mut self.message, text) as u32;
    }

    /// The message.
    pub fn message(&self) -> &str {
        get(&self.message, self.len as usize)
    }

    /// Sets the last events (one line each), truncated to fit.
    pub fn set_events(&mut self, text: &str) {
        self.events_len = put(&mut self.events, text) as u32;
    }

    /// The last events, one per line.
    pub fn events(&self) -> &str {
        get(&self.events, self.events_len as usize)
    }

    /// Sets the attached recorders and viewers, truncated to fit.
    pub fn set_attached(&mut self, text: &str) {
        self.attached_len = put(&mut self.attached, text) as u32;
    }

    /// The attached recorders and viewers, comma-separated.
    pub fn attached(&self) -> &str {
        get(&self.attached, self.attached_len as usize)
    }

    /// Sets the scenario name, truncated to fit.
    pub fn set_scenario(&mut self, name: &str) {
        put(&mut self.scenario, name);
    }

    /// The scenario name.
    pub fn scenario(&self) -> &str {
        let n = self
            .scenario
            .iter()
            .position(|&c| c == 0)
            .unwrap_or(SCENARIO_NAME_LEN);
        get(&self.scenario, n)
    }
}

/// The port factory of the device service.
pub type DeviceService = iceoryx2::service::port_factory::request_response::PortFactory<
    Ipc,
    DeviceRequest,
    (),
    DeviceResponse,
    (),
>;

/// Opens (or creates) the device service of `names` (the plant daemon is its one server).
pub fn open_device_service(
    node: &Node<Ipc>,
    names: &ServiceNames,
) -> Result<DeviceService, ServiceError> {
    let name = names.device();
    let err = |reason: String| ServiceError::Service {
        service: name.clone(),
        reason,
    };
    let sname = ServiceName::new(&name).map_err(|e| err(format!("{e:?}")))?;
    node.service_builder(&sname)
        .request_response::<DeviceRequest, DeviceResponse>()
        .max_servers(1)
        .max_clients(MAX_DEVICE_CLIENTS)
        .max_nodes(MAX_NODES)
        .open_or_create()
        .map_err(|e| err(format!("{e:?}")))
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn texts_round_trip_and_truncate_at_a_character_boundary() {
        let mut r = DeviceResponse::default();
        r.set_message("reset done");
        assert_eq!(r.message(), "reset done");
        r.set_scenario("paper");
        assert_eq!(r.scenario(), "paper");
        let long = "é".repeat(DEVICE_MESSAGE_LEN);
        r.set_message(&long);
        assert_eq!(r.message().len(), DEVICE_MESSAGE_LEN);
        assert!(r.message().chars().all(|c| c == 'é'));
        let q = DeviceRequest::reset(Some("contact"), true);
        assert_eq!(
            (q.op, q.force, q.state_name()),
            (op::RESET, 1, Some("contact"))
        );
        assert_eq!(
            DeviceRequest::reset(Some("initial"), false).state_name(),
            None
        );
        assert_eq!(DeviceRequest::reset(None, false).state_name(), None);
    }
}
