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
//!
//! The link replays the recorded passages of the commands ([`LinkPassage`], see
//! [`super::link`]): for the command that came n-th, it hands the board the commands the
//! recording says it sent on then, by their `seq`, from the commands that came last (so
//! in a what-if, with other gains, the same positions carry the other commands), and a
//! command without a passage as it is. Which window a read got is the controller's
//! telemetry; where each window was prepared is its passage, which the re-simulation
//! reads itself.

use super::queue::Ring;
use super::{FaultInjector, Slot, State};
use msr_shared::faults::FaultSpec;
use msr_shared::wire::{Command, LinkPassage, MAX_FAULT_SLOTS, passage};
use std::collections::BTreeMap;
use std::sync::Arc;

/// The re-simulation's link: the recorded passages of the commands, and the commands
/// that came last.
#[derive(Debug, Clone)]
pub(super) struct ReplayLink {
    /// Arrival number (commands that came before) → its passage.
    commands: Arc<BTreeMap<u64, LinkPassage>>,
    recent: Ring<Command>,
}

impl ReplayLink {
    pub(super) fn new() -> Self {
        Self {
            commands: Arc::default(),
            recent: Ring::new(),
        }
    }
}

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

    /// The recorded passages of the run (those of the commands are replayed by the
    /// link; see the module documentation).
    pub fn replay_passages<'a>(&mut self, passages: impl IntoIterator<Item = &'a LinkPassage>) {
        let commands = passages
            .into_iter()
            .filter(|p| p.direction == passage::COMMAND)
            .map(|p| (p.arrivals, *p))
            .collect();
        self.replay_link.commands = Arc::new(commands);
    }

    /// Replay: command `c` came; hands on what the recording says (see the module
    /// documentation).
    pub(super) fn replay_command(&mut self, c: &Command, emit: &mut dyn FnMut(Command)) {
        let arrival = self.counts.arrivals;
        self.counts.arrivals += 1;
        let r = &mut self.replay_link;
        r.recent.push(*c);
        let Some(p) = r.commands.get(&arrival) else {
            return emit(*c);
        };
        for &seq in p.sent_on() {
            if let Some(x) = (0..r.recent.len())
                .filter_map(|b| r.recent.back(b))
                .find(|x| x.header.seq == seq)
            {
                emit(x);
            }
        }
    }

    /// Commands that came to the link so far.
    pub fn commands_arrived(&self) -> u64 {
        self.counts.arrivals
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
