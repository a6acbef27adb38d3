//! The lockstep hand-off's wake-ups: how the plant (waiting for a command) and the
//! controller (waiting for a sensor frame) wait for each other without burning a core.
//!
//! Each waiter polls its subscriber, spinning for a while, then blocks on an iceoryx2
//! event service — a [`WakeListener`] on `msr-hil/<instance>/command-ready` (plant) or
//! `.../sensor-ready` (controller) — until the peer's [`Wake`] notifies it, for at most
//! [`MAX_BLOCK`] at a time, so that the caller still checks its stop flag and its timeout
//! (the plant's watchdog, the controller's `lockstep_timeout_s`) as before.
//!
//! * **Spin.** [`SPIN_NS`] while the peer answers promptly (a quiet peer answers within a
//!   few µs: blocking would add a wake-up, tens of µs on a VM, to every hand-off), only
//!   [`SPIN_MIN_NS`] after an answer that came later than that (the peer was not running:
//!   spinning then only spends the waiter's share of a loaded core). The answer time is the
//!   peer's send stamp minus the wait's start ([`WakeListener::answered`]).
//! * **Notify.** The peer notifies after every sample it sends. While the waiter has not
//!   taken the previous notification that is a few atomics in shared memory: iceoryx2's
//!   event keeps a notified/idle state there and writes to the listener's socket only when
//!   the listener has taken the last one. A notification never gets lost between the
//!   waiter's last poll and its block (the socket keeps it).
//! * **Block.** `ppoll` on the listener's socket, then iceoryx2's non-blocking `try_wait`
//!   to take the notification ([`WakeListener::block`]).
//! * **Missing notifications** (a peer without a notifier, a dead peer) only cost a
//!   [`MAX_BLOCK`] per wait; a waiter whose peer has no notifier at all polls every
//!   [`POLL_SLEEP`] instead, as the wait did before it could block.
//!
//! After start-up neither side allocates: `notify`, the waits and the notifier count only
//! touch shared memory and make system calls (`controller/tests/no_alloc.rs` counts them).

use crate::services::{Ipc, MAX_NODES, MAX_PUBLISHERS, ServiceError};
use core::time::Duration;
use iceoryx2::port::listener::Listener;
use iceoryx2::port::notifier::Notifier;
use iceoryx2::prelude::*;
use iceoryx2::service::port_factory::event::PortFactory as EventFactory;

/// How long a waiter polls its subscriber, spinning, before it blocks, ns, while its peer
/// answers promptly: a quiet peer answers within this (the paper's cycle is ~5 µs for both
/// sides together).
pub const SPIN_NS: u64 = 20_000;
/// The spin before a block while the peer answers late (see [`WakeListener::answered`]), ns.
pub const SPIN_MIN_NS: u64 = 1_000;
/// The longest single block: a blocked waiter re-checks its stop flag and its timeout at
/// least this often.
pub const MAX_BLOCK: Duration = Duration::from_millis(10);
/// Sleep between polls while the peer has no notifier on the wake service.
pub const POLL_SLEEP: Duration = Duration::from_micros(50);
/// Listeners per wake service: the waiter, and one spare for a restarting one.
const MAX_LISTENERS: usize = 2;

/// Opens (or creates) the event service `name` with the bench's limits.
fn open(node: &Node<Ipc>, name: &str) -> Result<EventFactory<Ipc>, ServiceError> {
    let err = |reason: String| ServiceError::Service {
        service: name.to_string(),
        reason,
    };
    let sname = ServiceName::new(name).map_err(|e| err(format!("{e:?}")))?;
    node.service_builder(&sname)
        .event()
        .max_notifiers(MAX_PUBLISHERS)
        .max_listeners(MAX_LISTENERS)
        .max_nodes(MAX_NODES)
        .open_or_create()
        .map_err(|e| err(format!("{e:?}")))
}

/// The notifying side of a wake service (the peer that sends the samples).
pub struct Wake {
    notifier: Notifier<Ipc>,
    _service: EventFactory<Ipc>,
}

impl core::fmt::Debug for Wake {
    fn fmt(&self, f: &mut core::fmt::Formatter<'_>) -> core::fmt::Result {
        f.debug_struct("Wake").finish_non_exhaustive()
    }
}

impl Wake {
    /// Opens the wake service `name` and creates its notifier.
    pub fn open(node: &Node<Ipc>, name: &str) -> Result<Self, ServiceError> {
        let service = open(node, name)?;
        let notifier = service
            .notifier_builder()
            .create()
            .map_err(|e| ServiceError::Port {
                port: "notifier",
                service: name.to_string(),
                reason: format!("{e:?}"),
            })?;
        Ok(Self {
            notifier,
            _service: service,
        })
    }

    /// Wakes the waiter, if it is blocked (call it after each sample sent). While the
    /// waiter has not taken the previous notification, this only touches shared memory;
    /// otherwise it also writes one byte to the waiter's socket. False if iceoryx2
    /// refused (the waiter then finds the sample at its next poll, within [`MAX_BLOCK`]).
    #[inline]
    pub fn notify(&self) -> bool {
        self.notifier.notify().is_ok()
    }
}

/// The waiting side of a wake service.
pub struct WakeListener {
    listener: Listener<Ipc>,
    service: EventFactory<Ipc>,
    /// The spin of the next wait, ns ([`SPIN_MIN_NS`] or [`SPIN_NS`]).
    spin_ns: core::cell::Cell<u64>,
}

impl core::fmt::Debug for WakeListener {
    fn fmt(&self, f: &mut core::fmt::Formatter<'_>) -> core::fmt::Result {
        f.debug_struct("WakeListener").finish_non_exhaustive()
    }
}

impl WakeListener {
    /// Opens the wake service `name` and creates its listener.
    pub fn open(node: &Node<Ipc>, name: &str) -> Result<Self, ServiceError> {
        let service = open(node, name)?;
        let listener = service
            .listener_builder()
            .create()
            .map_err(|e| ServiceError::Port {
                port: "listener",
                service: name.to_string(),
                reason: format!("{e:?}"),
            })?;
        Ok(Self {
            listener,
            service,
            spin_ns: core::cell::Cell::new(SPIN_NS),
        })
    }

    /// Whether any peer has a notifier on this service.
    #[inline]
    pub fn peer_notifies(&self) -> bool {
        self.service.dynamic_config().number_of_notifiers() > 0
    }

    /// Blocks until a notification comes or `max` passes, and takes the notifications
    /// (returns early on one that came before: the caller then polls again). An error or
    /// a signal (EINTR) ends the block too. Three system calls for a wake-up: `ppoll` on
    /// the listener's socket, and the non-blocking receives of `try_wait` (iceoryx2's own
    /// `timed_wait` switches the socket between blocking and not, and sets its timeout,
    /// every time: seven).
    #[inline]
    pub fn block(&self, max: Duration) {
        let ts = libc::timespec {
            tv_sec: max.as_secs() as libc::time_t,
            tv_nsec: max.subsec_nanos() as libc::c_long,
        };
        // SAFETY: the descriptor is the listener's own, alive as long as `self`, and is
        // only polled here (neither stored nor closed).
        let fd = unsafe { self.listener.file_descriptor().native_handle() };
        let mut pfd = libc::pollfd {
            fd,
            events: libc::POLLIN,
            revents: 0,
        };
        // SAFETY: one valid pollfd, a valid timeout, no signal mask change.
        unsafe { libc::ppoll(&mut pfd, 1, &ts, core::ptr::null()) };
        self.take();
    }

    /// Takes any pending notifications without blocking; returns how many there were.
    #[inline]
    pub fn take(&self) -> u64 {
        self.listener.try_wait(|_| {}).unwrap_or(0)
    }

    /// After a wait that ended with the peer's sample: `answer_ns` is how long after the
    /// wait began the peer sent it (its send stamp minus the wait's start). A peer that
    /// answered within [`SPIN_NS`] was running, and the next wait spins that long before
    /// it blocks; one that took longer was not (preempted: a loaded box), and the next
    /// wait spins only [`SPIN_MIN_NS`], so that the waiter does not spend its share of
    /// the core spinning for a peer that cannot answer.
    #[inline]
    pub fn answered(&self, answer_ns: u64) {
        self.spin_ns.set(if answer_ns <= SPIN_NS {
            SPIN_NS
        } else {
            SPIN_MIN_NS
        });
    }

    /// One pause of a wait that found nothing after `waited_ns` of its `timeout_ns`: a
    /// spin while `waited_ns` is below the spin [`Self::answered`] set, else a block until
    /// the peer's notification, for at most [`MAX_BLOCK`] and never past the timeout, or a
    /// [`POLL_SLEEP`] when the peer has no notifier.
    #[inline]
    pub fn pause(&self, waited_ns: u64, timeout_ns: u64) {
        if waited_ns < self.spin_ns.get() {
            core::hint::spin_loop();
            return;
        }
        if !self.peer_notifies() {
            std::thread::sleep(POLL_SLEEP);
            return;
        }
        let left = timeout_ns.saturating_sub(waited_ns);
        self.block(Duration::from_nanos(left.min(MAX_BLOCK.as_nanos() as u64)));
    }
}

/// [`WakeListener::pause`] where the waiter may have no listener (ports opened for
/// realtime, which has no hand-off): without one, spin [`SPIN_NS`], then poll every
/// [`POLL_SLEEP`].
#[inline]
pub fn pause(listener: Option<&WakeListener>, waited_ns: u64, timeout_ns: u64) {
    match listener {
        Some(l) => l.pause(waited_ns, timeout_ns),
        None if waited_ns < SPIN_NS => core::hint::spin_loop(),
        None => std::thread::sleep(POLL_SLEEP),
    }
}
