//! The fault-injection seam: three narrow traits, each for one job, between the true
//! values the board computes and the world.
//!
//! ```text
//!  Command ─[Link::command]─► CommandRegisters ─[command]─► amplifiers ─[amplifiers]
//!                                                  torque per piece ─[torque]─► model
//!  model state ─► resolvers, LVDT, status ─► SensorRegisters ─[begin_sample, sensors]─►
//!        lockstep: SensorFrame ─[Link::frame]─► out    realtime: SensorWindow ─[Link::window]─► out
//!  truth published ─[Scheduler::tick]─► faults start and end ─► events, requests for the controller
//! ```
//!
//! * [`RegisterTaps`]: the board always computes the *true* register values first; a tap
//!   sees each by `&mut` and may change it before it goes on (the command as the
//!   amplifiers will see it, the amplifiers themselves, the torque the model integrates,
//!   the sensor registers as the controller will read them). The plant calls them.
//! * [`Link`]: what travels between the plant and the controller, typed as it travels:
//!   the register window in realtime, the sensor frame in lockstep, and the command; a
//!   link may drop, delay, duplicate or reorder them. The loops call it.
//! * [`Scheduler`]: when faults start and end (it sees each truth sample published and
//!   the live requests), and what it has to say about it (events, requests forwarded to
//!   the controller). The session calls it.
//!
//! The fault injector ([`crate::faults::FaultInjector`]) implements all three; every
//! method has a do-nothing default and [`NoFaults`] is the seam with nothing in it. The
//! seam is a generic parameter (no `dyn`, no allocation).

use crate::devices::{Amplifier, CommandRegisters, SensorRegisters};
use msr_shared::faults::FaultRequest;
use msr_shared::wire::{
    Command, EventRecord, LinkPassage, PlantTruth, SensorFrame, SensorWindow, board,
};

/// Taps on the registers, called by the plant.
pub trait RegisterTaps {
    /// Sees (and may change) a command before the amplifiers act on it.
    fn command(&mut self, now_ns: u64, regs: &mut CommandRegisters) {
        let _ = (now_ns, regs);
    }
    /// Sees (and may change) the amplifiers once per published tick, right after
    /// [`Scheduler::tick`] (an injected trip latches here), on the board's committed
    /// state.
    fn amplifiers(&mut self, plant_time_s: f64, amps: &mut [Amplifier; 2]) {
        let _ = (plant_time_s, amps);
    }
    /// Sees (and may change) the torque the model integrates over the next piece of a
    /// substep; `enabled` says which amplifiers drive torque. Called while the plant
    /// integrates ahead as well as when it commits, so it must depend only on the state
    /// the scheduler left as of the last tick, not change it.
    fn torque(&mut self, plant_time_s: f64, enabled: [bool; 2], tau: &mut [f64; 2]) {
        let _ = (plant_time_s, enabled, tau);
    }
    /// A new sensor sample begins: once per lockstep frame and once per realtime register
    /// window, before its registers go through [`RegisterTaps::sensors`]. Per-sample state
    /// (a noise draw, a dropout's refresh count, a one-off glitch) advances here, so every
    /// entry of one window is one sample's worth.
    fn begin_sample(&mut self) {}
    /// Sees (and may change) the sensor registers before they are published: once per
    /// lockstep frame, once per entry of a realtime window, in time order, the window's
    /// first entry first. Whatever a tap holds from one register to the next (a stuck
    /// value) it takes at the sample's first register; every later register of the sample
    /// depends only on that and its own instant, so the plant may skip entries of a window
    /// no read can reach (see [`crate::plant::Plant::fill_window`]).
    fn sensors(&mut self, plant_time_s: f64, regs: &mut SensorRegisters) {
        let _ = (plant_time_s, regs);
    }
    /// The fault slots whose taps are in force, one bit each, for
    /// `PlantTruth::active_faults`.
    fn active_faults(&self) -> u64 {
        0
    }
}

/// The link between the plant and the controller, called by the loops: `emit` sends.
pub trait Link {
    /// Realtime: register window `window` is ready; `emit(seq)` sends the window of that
    /// `seq` (this one, or one the link held back that is still in the plant's ring). The
    /// default sends it as it is.
    fn window(&mut self, window: &SensorWindow, emit: &mut dyn FnMut(u64)) {
        emit(window.header.seq);
    }
    /// Whether the link now delivers every window once, as it was sent, in order (no
    /// fault acting on windows). Only then does the controller read the newest window
    /// where the plant expects it, and the plant computes only the entries from there
    /// (see [`crate::realtime`]); otherwise it computes every entry. The default: yes.
    fn delivers_as_sent(&self) -> bool {
        true
    }
    /// Lockstep: frame `frame` is latched; the default sends it as it is.
    fn frame(&mut self, frame: SensorFrame, emit: &mut dyn FnMut(SensorFrame)) {
        emit(frame);
    }
    /// Either mode: command `c` came in; `emit` hands a command to the board. The
    /// default passes `c` on.
    fn command(&mut self, c: &Command, emit: &mut dyn FnMut(Command)) {
        emit(*c);
    }
    /// Realtime: a passage to publish (what the link did with a window or a command while
    /// a link fault acted), drained after each window and each command. The default:
    /// none.
    fn next_passage(&mut self) -> Option<LinkPassage> {
        None
    }
}

/// When faults start and end, called by the session after each truth sample.
pub trait Scheduler {
    /// Sees the truth just published, once per tick (fault triggers are evaluated here).
    fn tick(&mut self, truth: &PlantTruth) {
        let _ = truth;
    }
    /// A live fault request from the instance's fault service (`msr-hil fault`), received
    /// by the daemon after each tick; the default ignores it.
    fn request(&mut self, r: &FaultRequest) {
        let _ = r;
    }
    /// An event to publish (fault activations and clearings), drained after each tick.
    fn next_event(&mut self) -> Option<EventRecord> {
        None
    }
    /// A fault request for the controller (a declared `compute-overrun` starting or
    /// ending), which the daemon sends on the fault service; drained after each tick.
    fn next_forward(&mut self) -> Option<FaultRequest> {
        None
    }
}

/// The whole seam: what the daemon's loops are generic over.
pub trait FaultSeam: RegisterTaps + Link + Scheduler {}

impl<T: RegisterTaps + Link + Scheduler> FaultSeam for T {}

/// The seam with nothing in it: true registers, a perfect link, no faults.
#[derive(Debug, Clone, Copy, Default)]
pub struct NoFaults;

impl RegisterTaps for NoFaults {}
impl Link for NoFaults {}
impl Scheduler for NoFaults {}

/// True for the window that ends the run (its board flags say END_OF_RUN): a link lets
/// it pass, so a run can always end.
pub fn ends_the_run(window: &SensorWindow) -> bool {
    window.len > 0 && window.entries[0].board_flags & board::END_OF_RUN != 0
}
