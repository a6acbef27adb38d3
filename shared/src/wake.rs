//! The lockstep hand-off's wake-ups: how the plant (waiting for a command) and the
//! controller (waiting for a sensor frame) wait for each other without burning a core.
//!
//! Each waiter polls its subscriber, spinning for a while, then blocks on an iceoryx2
//! event service — a [`WakeListener`] on `msr-hil/<instance>/command-ready` (plant) or
//! `.../sensor-ready` (controller) — until the peer's [`Wake`] notifies it, for at most
//! [`MAX_BLOCK`] at a time, so that the caller still checks its stop flag and its timeout
//! (the plant's watchdog, the controller's `lockstep_timeout_s`) as before.
//!
//! * **Spin, adaptively** ([`Spin`]). A wait spins [`SPIN_NS`] before it blocks while the
//!   peer answers within the spin (a quiet peer answers within a few µs: blocking would
//!   add a wake-up, tens of µs on a VM, to every hand-off). Once a spinning wait has had to
//!   block (the peer was not running: a loaded box), the following waits block at once,
//!   and only every [`PROBE_EVERY`]th wait spins again to see whether the peer answers
//!   promptly once more. On a core shared with other work a spin that ends in a block
//!   is the waiter's whole share of the core spent for nothing, and the scheduler then
//!   runs the waiter, and the peer it would wake, last.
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
/// While the waits block at once (see [`Spin`]), every this many-th wait spins again.
pub const PROBE_EVERY: u32 = 8;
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

/// How long a wait spins before it blocks, adapted to how the peer answered (see the
/// module docs): [`SPIN_NS`] while the waits that spun found the peer's sample within the
/// spin, none after one that had to block, except every [`PROBE_EVERY`]th wait, which
/// spins again. Plain state, no system calls.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub struct Spin {
    /// The spin of the current wait, ns: [`SPIN_NS`] or 0.
    spin_ns: u64,
    /// Whether the current wait has blocked.
    blocked: bool,
    /// Waits without a spin since the last one with.
    unspun: u32,
}

impl Default for Spin {
    fn default() -> Self {
        Self::new()
    }
}

impl Spin {
    /// Spinning: the first wait assumes a prompt peer.
    pub const fn new() -> Self {
        Self {
            spin_ns: SPIN_NS,
            blocked: false,
            unspun: 0,
        }
    }

    /// The current wait's spin, ns.
    #[inline]
    pub const fn spin_ns(&self) -> u64 {
        self.spin_ns
    }

    /// The current wait blocks (its spin is over, or it has none).
    #[inline]
    pub fn block(&mut self) {
        self.blocked = true;
    }

    /// The current wait ended with the peer's sample: sets the next wait's spin.
    #[inline]
    pub fn answered(&mut self) {
        let (spun, blocked) = (self.spin_ns > 0, core::mem::take(&mut self.blocked));
        let spin = if spun {
            // A spinning wait that did not block: the peer answers promptly.
            self.unspun = 0;
            !blocked
        } else {
            self.unspun += 1;
            // Probe: spin again every PROBE_EVERY-th wait.
            self.unspun + 1 >= PROBE_EVERY
        };
        self.spin_ns = if spin { SPIN_NS } else { 0 };
    }
}

/// The waiting side of a wake service.
pub struct WakeListener {
    listener: Listener<Ipc>,
    service: EventFactory<Ipc>,
    /// The current wait's spin.
    spin: core::cell::Cell<Spin>,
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
            spin: core::cell::Cell::new(Spin::new()),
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

    /// The wait ended with the peer's sample: sets the next wait's spin (see [`Spin`]).
    #[inline]
    pub fn answered(&self) {
        let mut spin = self.spin.get();
        spin.answered();
        self.spin.set(spin);
    }

    /// One pause of a wait that found nothing after `waited_ns` of its `timeout_ns`: a
    /// spin while `waited_ns` is below the wait's spin ([`Spin`], set by
    /// [`Self::answered`]), else a block until the peer's notification, for at most
    /// [`MAX_BLOCK`] and never past the timeout, or a [`POLL_SLEEP`] when the peer has no
    /// notifier.
    #[inline]
    pub fn pause(&self, waited_ns: u64, timeout_ns: u64) {
        let mut spin = self.spin.get();
        if waited_ns < spin.spin_ns() {
            core::hint::spin_loop();
            return;
        }
        spin.block();
        self.spin.set(spin);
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

#[cfg(test)]
mod tests {
    use super::*;

    /// Runs one wait: `blocks` says whether it found nothing within its spin.
    fn wait(s: &mut Spin, blocks: bool) -> u64 {
        let spun = s.spin_ns();
        if blocks {
            s.block();
        }
        s.answered();
        spun
    }

    #[test]
    fn waits_spin_while_the_peer_answers_within_the_spin() {
        let mut s = Spin::new();
        for _ in 0..100 {
            assert_eq!(wait(&mut s, false), SPIN_NS);
        }
    }

    #[test]
    fn after_a_spin_that_blocks_only_every_eighth_wait_spins() {
        let mut s = Spin::new();
        assert_eq!(wait(&mut s, true), SPIN_NS);
        // The peer stays late: seven waits block at once, the eighth probes, and so on.
        let spins: Vec<u64> = (0..3 * PROBE_EVERY).map(|_| wait(&mut s, true)).collect();
        for (i, &spun) in spins.iter().enumerate() {
            let probe = (i as u32 + 1).is_multiple_of(PROBE_EVERY);
            assert_eq!(spun, if probe { SPIN_NS } else { 0 }, "wait {i}: {spins:?}");
        }
        // Blocking at once, a wait that happens to find the sample at its first poll
        // says nothing about the peer: the waits still block until the next probe.
        assert_eq!(wait(&mut s, false), 0);
    }

    #[test]
    fn a_probe_that_finds_the_peer_prompt_brings_the_spin_back() {
        let mut s = Spin::new();
        wait(&mut s, true);
        for _ in 1..PROBE_EVERY {
            assert_eq!(wait(&mut s, true), 0);
        }
        assert_eq!(wait(&mut s, false), SPIN_NS, "the probe");
        for _ in 0..10 {
            assert_eq!(wait(&mut s, false), SPIN_NS);
        }
    }
}
