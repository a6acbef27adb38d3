//! The fault injector: the fault layer of the seam ([`crate::seam`]) that applies the
//! scenario's `[[faults]]` (see `msr_shared::faults` for the catalogue) and live requests
//! from `msr-hil fault`.
//!
//! It owns no port, and is split along the seam it fills:
//!
//! * [`schedule`]: when each fault starts and ends, the live requests, and the events and
//!   controller requests that say so ([`Scheduler`]);
//! * [`taps`]: what an active fault does at the registers: sensor and amplifier faults
//!   ([`RegisterTaps`]);
//! * [`link`]: what an active link fault does to what travels: windows or frames out,
//!   commands in ([`Link`]).
//!
//! The three share the table of slots (declared faults first, then the live ones). The
//! sensor taps' noise draws come from one seeded generator, in one sequence whatever mix
//! of faults a scenario declares, one draw per active noise fault per sample; the link's
//! drop draws from a second one, so how the link's draws fall between the samples in
//! time never changes a noise draw (a re-simulation draws the same noise).
//!
//! Every activation and clearing is said with where it fell among the plant's work (the
//! truth record it followed, the samples begun and the commands taken before it), and
//! every value a sensor tap holds with the instant of the register it held: what a
//! closed-loop re-simulation ([`replay`]) needs to make the same decisions again.
//!
//! [`Scheduler`]: crate::seam::Scheduler
//! [`RegisterTaps`]: crate::seam::RegisterTaps
//! [`Link`]: crate::seam::Link

pub mod link;
mod queue;
pub mod replay;
pub mod schedule;
pub mod taps;

use msr_shared::faults::{FaultKind, FaultSpec, LIVE_SLOTS};
use msr_shared::rng::Rng;
use msr_shared::wire::MAX_FAULT_SLOTS;

/// Where a slot is in its life.
#[derive(Debug, Clone, Copy, PartialEq)]
enum State {
    Waiting,
    Active,
    Done,
}

/// One fault: its spec, where it is in its life, and its state at the registers.
#[derive(Debug, Clone)]
struct Slot {
    spec: FaultSpec,
    live: bool,
    state: State,
    /// Plant time at which the start condition was met (before `delay_s`).
    armed_s: Option<f64>,
    started_s: f64,
    tap: taps::TapSlot,
}

impl Slot {
    /// A slot for `spec` in `state`, with no per-sample state yet.
    fn new(spec: FaultSpec, live: bool, state: State) -> Self {
        Self {
            spec,
            live,
            state,
            armed_s: None,
            started_s: 0.0,
            tap: taps::TapSlot::default(),
        }
    }
}

/// The fault injector. See the module documentation.
#[derive(Clone)]
pub struct FaultInjector {
    slots: Vec<Slot>,
    declared: usize,
    active: u64,
    first_contact_s: Option<f64>,
    time_s: f64,
    rng: Rng,
    /// The link's drop draws.
    link_rng: Rng,
    /// Where the injector is among the plant's work: samples begun, commands taken, the
    /// seq of the last truth ticked.
    counts: schedule::Counts,
    /// Re-simulation: decisions come from the recording, not the triggers.
    replaying: bool,
    taps: taps::TapState,
    link: link::LinkState,
    /// Re-simulation: the recorded passages the link replays.
    replay_link: replay::ReplayLink,
    outbox: schedule::Outbox,
}

impl core::fmt::Debug for FaultInjector {
    fn fmt(&self, f: &mut core::fmt::Formatter<'_>) -> core::fmt::Result {
        f.debug_struct("FaultInjector")
            .field("faults", &self.slots.len())
            .field("active", &format_args!("{:#x}", self.active))
            .finish_non_exhaustive()
    }
}

impl FaultInjector {
    /// An injector for the declared `faults` (slots 0..). `seed` seeds the noise and drop
    /// draws. Live requests come in through [`crate::seam::Scheduler::request`].
    pub fn new(faults: &[FaultSpec], seed: u64) -> Self {
        let mut slots = Vec::with_capacity(MAX_FAULT_SLOTS);
        for f in faults.iter().take(MAX_FAULT_SLOTS - LIVE_SLOTS) {
            // Bench and network faults are executed by the bench and the bridge.
            let state = if !f.kind.target().scheduled_by_plant() {
                State::Done
            } else {
                State::Waiting
            };
            slots.push(Slot::new(f.clone(), false, state));
        }
        Self {
            declared: slots.len(),
            slots,
            active: 0,
            first_contact_s: None,
            time_s: 0.0,
            rng: Rng::new(seed ^ 0xfa17_5eed),
            link_rng: Rng::new(seed ^ 0x11_4c_d7_0b),
            counts: schedule::Counts::default(),
            replaying: false,
            taps: taps::TapState::new(),
            link: link::LinkState::new(),
            replay_link: replay::ReplayLink::new(),
            outbox: schedule::Outbox::new(),
        }
    }

    /// The spec of a slot.
    pub fn spec(&self, slot: usize) -> Option<&FaultSpec> {
        self.slots.get(slot).map(|s| &s.spec)
    }

    fn is_active(&self, i: usize) -> bool {
        self.active & (1u64 << i) != 0
    }

    /// The first active slot of one of `kinds`.
    fn first_active(&self, kinds: &[FaultKind]) -> Option<usize> {
        (0..self.slots.len())
            .find(|&i| self.is_active(i) && kinds.contains(&self.slots[i].spec.kind))
    }
}

#[cfg(test)]
pub(crate) mod tests {
    use super::*;
    use crate::seam::{RegisterTaps, Scheduler};
    use msr_shared::faults::{FaultParams, FaultStart};
    use msr_shared::wire::PlantTruth;

    pub(crate) fn spec(kind: FaultKind, start: FaultStart, d: Option<f64>) -> FaultSpec {
        FaultSpec::new(kind, start, d)
    }

    pub(crate) fn truth(t: f64, force: f64) -> PlantTruth {
        PlantTruth {
            time_s: t,
            contact_force: force,
            ..Default::default()
        }
    }

    /// An injector with one fault of `kind`, active from the first tick.
    pub(crate) fn active(kind: FaultKind, params: impl FnOnce(&mut FaultParams)) -> FaultInjector {
        let mut s = spec(kind, FaultStart::At(0.0), None);
        params(&mut s.params);
        let mut f = FaultInjector::new(&[s], 7);
        f.tick(&truth(0.0, 0.0));
        assert_eq!(f.active_faults(), 1);
        f
    }
}
