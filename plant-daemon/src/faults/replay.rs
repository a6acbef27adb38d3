//! The injector in a closed-loop re-simulation (`msr-hil replay --closed-loop`): its
//! faults start and end where the recording says they did, not where its triggers would
//! put them, and it says nothing (no events, no requests for the controller).
//!
//! The recording's fault events say where each decision fell among the plant's work
//! (`truth_seq`, `samples`, `commands`: see [`super::schedule`]); the re-simulation makes
//! it at the same place with [`FaultInjector::replay_activate`] and
//! [`FaultInjector::replay_clear`]. A sensor tap's held value is taken from the register
//! of the recorded instant (`register_ns` of a `held` event) when the re-simulation
//! computes that register first in its sample.

use super::{FaultInjector, Slot, State};
use msr_shared::faults::FaultSpec;
use msr_shared::wire::MAX_FAULT_SLOTS;

/// A recorded decision the re-simulation cannot make.
#[derive(Debug, Clone, PartialEq, thiserror::Error)]
pub enum ReplayError {
    /// The slot is past the slots an injector has.
    #[error("fault slot {0} is past the {MAX_FAULT_SLOTS} slots of the injector")]
    NoSuchSlot(usize),
    /// A live fault's slot, and no spec to put in it.
    #[error("fault slot {0} is not a declared fault and its event names no live fault")]
    Unknown(usize),
}

impl FaultInjector {
    /// An injector for the declared `faults` (as [`FaultInjector::new`], `seed` the run's)
    /// whose faults start and end only by [`FaultInjector::replay_activate`] and
    /// [`FaultInjector::replay_clear`].
    pub fn replaying(faults: &[FaultSpec], seed: u64) -> Self {
        let mut f = Self::new(faults, seed);
        f.replaying = true;
        f
    }

    /// Activates slot `slot` as the recording says, at plant time `started_s` (the
    /// `plant_time_s` of its event). `live`: the spec of a live fault, which takes the
    /// slot (a declared slot keeps its own).
    pub fn replay_activate(
        &mut self,
        slot: usize,
        live: Option<FaultSpec>,
        started_s: f64,
    ) -> Result<(), ReplayError> {
        if slot >= MAX_FAULT_SLOTS {
            return Err(ReplayError::NoSuchSlot(slot));
        }
        match live {
            Some(spec) => {
                while self.slots.len() <= slot {
                    self.slots.push(Slot::new(spec.clone(), true, State::Done));
                }
                self.slots[slot] = Slot::new(spec, true, State::Waiting);
            }
            None if slot >= self.slots.len() => return Err(ReplayError::Unknown(slot)),
            None => {}
        }
        self.time_s = started_s;
        self.activate(slot, 0);
        Ok(())
    }

    /// Clears slot `slot` as the recording says (nothing if it is not active).
    pub fn replay_clear(&mut self, slot: usize) {
        if self.is_active(slot) {
            self.clear(slot, 0);
        }
    }

    /// Sensor samples begun so far.
    pub fn samples_begun(&self) -> u64 {
        self.counts.samples
    }

    /// Commands the taps have seen so far.
    pub fn commands_seen(&self) -> u64 {
        self.counts.commands
    }
}
