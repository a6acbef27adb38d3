//! The fault injector: the [`RegisterHook`] that applies the scenario's `[[faults]]`
//! (see `msr_shared::faults` for the catalogue) and live requests from `msr-hil fault`.
//!
//! # Scheduling
//!
//! The plant daemon is the scheduler of every declared fault. After each published tick
//! [`RegisterHook::tick`] sees the truth just published; a fault whose start has come
//! (plant time, first contact, contact force above a value, plus `delay_s`) is activated
//! there and acts from the next tick on; one with a duration is cleared when plant time
//! reaches its end. Each activation and clearing queues an event (`kind = "fault"`,
//! `state = "active" | "cleared"`), written into its fixed record without allocating
//! (`msr_shared::events::EventWriter`) and published by the daemon. Bit `slot` of
//! `PlantTruth::active_faults` is set while a fault is active.
//!
//! The injector owns no port: it is rules on the register and link hooks. The daemon
//! receives the live requests ([`FaultRequest`] on `msr-hil/<instance>/faults`) after
//! each tick and hands them to [`RegisterHook::request`]; they take the slots after the declared faults, up
//! to [`LIVE_SLOTS`] of them; once that many exist a finished one is reused. Every live
//! request is answered by an event that echoes its `header.stamp_ns` as `request_ns`
//! (`msr-hil fault` waits for it): `active` or `cleared`, or `state = "refused"` with a
//! `reason` when it was not taken (all [`LIVE_SLOTS`] live slots hold active faults, or a
//! clear found no active fault of that kind).
//! Controller faults (`compute-overrun`) are queued for the controller
//! ([`RegisterHook::next_forward`]) and the daemon sends them on the same service; bench
//! faults (process, CPU hog) are left to the bench.
//!
//! # Semantics at the registers
//!
//! Sensor faults change the latched registers (the frame still carries a fresh sequence
//! number: the I/O board keeps running, its channel lies). Amplifier faults act on the
//! command (delay), the amplifiers (trip) or the delivered torque (derating, gain,
//! offset). Link faults act where the plant owns the link: on the frames it publishes
//! and on the commands it receives. One link fault per direction acts at a time (the
//! lowest active slot); the last frame (END_OF_RUN) and the controller's FINAL command
//! always pass, so a run can always end. In lockstep, a lost frame or command is a
//! missed exchange and trips the watchdog (the lockstep handshake is the link); the
//! campaign runs link faults in realtime.

use crate::devices::{Amplifier, CommandRegisters, RegisterHook, SensorRegisters};
use msr_shared::encoding::{counts_step, lvdt_to_position, position_to_lvdt, wrap_counts};
use msr_shared::faults::{
    FaultKind, FaultRequest, FaultSpec, FaultStart, FaultTarget, LIVE_SLOTS, MAX_DELAY_CYCLES,
};
use msr_shared::rng::Rng;
use msr_shared::wire::{
    Command, EventRecord, MAX_FAULT_SLOTS, PlantTruth, SensorFrame, amp, board, cmd,
};

const RING: usize = MAX_DELAY_CYCLES as usize + 1;

/// Why a live request was not taken.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
enum Refusal {
    /// Every live slot holds an active fault.
    SlotsFull,
    /// A clear request, and no fault of its kind is active.
    NothingToClear,
}

impl Refusal {
    fn reason(self) -> &'static str {
        match self {
            Refusal::SlotsFull => "all live fault slots hold active faults: clear one first",
            Refusal::NothingToClear => "no active fault of this kind to clear",
        }
    }
}

/// What a queued event says.
#[derive(Debug, Clone, Copy, PartialEq)]
enum Note {
    /// The slot became active.
    Active(u8),
    /// The slot was cleared.
    Cleared(u8),
    /// A live request of this kind was not taken.
    Refused(FaultKind, Refusal),
}

/// An event waiting to be published: what, at which plant time, and the stamp of the live
/// request it answers (0: none).
#[derive(Debug, Clone, Copy, PartialEq)]
struct Queued {
    note: Note,
    time_s: f64,
    request_ns: u64,
}

impl Queued {
    const EMPTY: Self = Self {
        note: Note::Active(0),
        time_s: 0.0,
        request_ns: 0,
    };
}
const EVENT_QUEUE: usize = 32;
/// Requests for the controller one tick may queue (a declared controller fault starting
/// or ending is one).
const FORWARD_QUEUE: usize = 16;
/// `FaultRequest::reserved` of a request the injector forwarded to the controller.
const FORWARDED: u64 = 1;

#[derive(Debug, Clone, Copy, PartialEq)]
enum State {
    Waiting,
    Active,
    Done,
}

#[derive(Debug, Clone)]
struct Slot {
    spec: FaultSpec,
    live: bool,
    state: State,
    /// Plant time at which the start condition was met (before `delay_s`).
    armed_s: Option<f64>,
    started_s: f64,
    /// Register value held at activation (stuck, dropout, reversed), once latched.
    hold: Option<i64>,
    samples: u32,
    /// One-shot action done (glitch, trip).
    done_once: bool,
    /// This sample's noise draw (noise faults), in standard deviations.
    noise: f64,
    /// This sample carries the one-off glitch.
    glitch_now: bool,
    /// The dropout refreshes its held value at this sample's first register.
    refresh: bool,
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
            hold: None,
            samples: 0,
            done_once: false,
            noise: 0.0,
            glitch_now: false,
            refresh: false,
        }
    }
}

/// A fixed first-in first-out queue of up to `N` values (no allocation); what does not
/// fit is counted as lost.
#[derive(Debug, Clone, Copy)]
struct Queue<T: Copy, const N: usize> {
    items: [T; N],
    len: usize,
    lost: u64,
}

impl<T: Copy, const N: usize> Queue<T, N> {
    fn new(fill: T) -> Self {
        Self {
            items: [fill; N],
            len: 0,
            lost: 0,
        }
    }
    fn push(&mut self, v: T) {
        if self.len < N {
            self.items[self.len] = v;
            self.len += 1;
        } else {
            self.lost += 1;
        }
    }
    fn pop(&mut self) -> Option<T> {
        if self.len == 0 {
            return None;
        }
        let v = self.items[0];
        self.items.copy_within(1..self.len, 0);
        self.len -= 1;
        Some(v)
    }
}

/// A small ring of the last `RING` values.
#[derive(Debug, Clone, Copy)]
struct Ring<T: Copy> {
    buf: [T; RING],
    head: usize,
    len: usize,
}

impl<T: Copy + Default> Ring<T> {
    fn new() -> Self {
        Self {
            buf: [T::default(); RING],
            head: 0,
            len: 0,
        }
    }
    fn push(&mut self, v: T) {
        self.buf[self.head] = v;
        self.head = (self.head + 1) % RING;
        self.len = (self.len + 1).min(RING);
    }
    /// The value pushed `back` pushes ago (0: the newest).
    fn back(&self, back: usize) -> Option<T> {
        (back < self.len).then(|| self.buf[(self.head + RING - 1 - back) % RING])
    }
    fn clear(&mut self) {
        self.len = 0;
    }
}

/// The fault-injection hook. See the module documentation.
pub struct FaultInjector {
    slots: Vec<Slot>,
    declared: usize,
    active: u64,
    first_contact_s: Option<f64>,
    time_s: f64,
    rng: Rng,
    torques: Ring<[f64; 2]>,
    frames: Ring<SensorFrame>,
    commands: Ring<Command>,
    frame_delay_slot: Option<usize>,
    command_delay_slot: Option<usize>,
    held_frame: Option<SensorFrame>,
    held_command: Option<Command>,
    events: Queue<Queued, EVENT_QUEUE>,
    /// Requests for the controller, waiting for the daemon to send them.
    forwards: Queue<FaultRequest, FORWARD_QUEUE>,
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
    /// draws. Live requests come in through [`RegisterHook::request`].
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
            torques: Ring::new(),
            frames: Ring::new(),
            commands: Ring::new(),
            frame_delay_slot: None,
            command_delay_slot: None,
            held_frame: None,
            held_command: None,
            events: Queue::new(Queued::EMPTY),
            forwards: Queue::new(FaultRequest::default()),
        }
    }

    /// The spec of a slot.
    pub fn spec(&self, slot: usize) -> Option<&FaultSpec> {
        self.slots.get(slot).map(|s| &s.spec)
    }

    fn queue(&mut self, note: Note, request_ns: u64) {
        self.events.push(Queued {
            note,
            time_s: self.time_s,
            request_ns,
        });
    }

    /// Queues `spec`'s activation (or clearing) for the controller; the daemon sends it
    /// ([`RegisterHook::next_forward`]).
    fn forward(&mut self, spec: &FaultSpec, activate: bool) {
        let mut r = FaultRequest::activate(spec);
        r.activate = u32::from(activate);
        r.reserved = FORWARDED;
        self.forwards.push(r);
    }

    /// Activates slot `i`; `request_ns`: the live request it answers (0: none).
    fn activate(&mut self, i: usize, request_ns: u64) {
        let t = self.time_s;
        let s = &mut self.slots[i];
        s.state = State::Active;
        s.started_s = t;
        s.hold = None;
        s.samples = 0;
        s.done_once = false;
        self.active |= 1u64 << i;
        match s.spec.kind {
            FaultKind::SensorDelay => {
                self.frames.clear();
                self.frame_delay_slot = Some(i);
            }
            FaultKind::CommandDelay => {
                self.commands.clear();
                self.command_delay_slot = Some(i);
            }
            _ => {}
        }
        // A live controller fault went to the controller directly; a declared one is sent.
        if s.spec.kind.target() == FaultTarget::Controller && !s.live {
            let spec = s.spec.clone();
            self.forward(&spec, true);
        }
        self.queue(Note::Active(i as u8), request_ns);
    }

    /// Clears slot `i`; `request_ns`: the live request it answers (0: none).
    fn clear(&mut self, i: usize, request_ns: u64) {
        let s = &mut self.slots[i];
        s.state = State::Done;
        self.active &= !(1u64 << i);
        if self.frame_delay_slot == Some(i) {
            self.frame_delay_slot = None;
        }
        if self.command_delay_slot == Some(i) {
            self.command_delay_slot = None;
        }
        if s.spec.kind.target() == FaultTarget::Controller && !s.live {
            let spec = s.spec.clone();
            self.forward(&spec, false);
        }
        self.queue(Note::Cleared(i as u8), request_ns);
    }

    /// Takes one live request: activates it in a free live slot, or clears the active
    /// faults of its kind; answers with events (see the module documentation). Allocates
    /// nothing (`plant-daemon/tests/no_alloc.rs`).
    pub fn take_request(&mut self, r: &FaultRequest) {
        let Some(kind) = FaultKind::from_code(r.kind) else {
            return;
        };
        // Bench and network faults are not ours; our own forwarded requests come back here.
        if !kind.target().scheduled_by_plant() || r.reserved == FORWARDED {
            return;
        }
        let request_ns = r.header.stamp_ns;
        if r.activate == 0 {
            let mut cleared = false;
            for i in 0..self.slots.len() {
                if self.slots[i].spec.kind == kind && self.slots[i].state == State::Active {
                    self.clear(i, request_ns);
                    cleared = true;
                }
            }
            if !cleared {
                self.queue(Note::Refused(kind, Refusal::NothingToClear), request_ns);
            }
            return;
        }
        // A free live slot: a new one while there is room, else a finished one. The spec's
        // name is the catalogue's (`live:<kind>`): no allocation.
        let fresh = self.slots.len() < self.declared + LIVE_SLOTS
            && self.slots.len() < self.slots.capacity();
        let reuse = if fresh {
            None
        } else {
            let Some(i) =
                (self.declared..self.slots.len()).find(|&i| self.slots[i].state == State::Done)
            else {
                self.queue(Note::Refused(kind, Refusal::SlotsFull), request_ns);
                return;
            };
            Some(i)
        };
        let Some(spec) = r.spec() else {
            return;
        };
        let idx = match reuse {
            Some(i) => {
                self.slots[i].spec = spec;
                i
            }
            None => {
                // Within the capacity reserved at set-up: no reallocation.
                self.slots.push(Slot::new(spec, true, State::Waiting));
                self.slots.len() - 1
            }
        };
        self.activate(idx, request_ns);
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

fn joints(j: u8) -> core::ops::Range<usize> {
    match j {
        1 => 0..1,
        2 => 1..2,
        _ => 0..2,
    }
}

const LINK_FRAME_KINDS: [FaultKind; 4] = [
    FaultKind::SensorDrop,
    FaultKind::SensorDelay,
    FaultKind::SensorDuplicate,
    FaultKind::SensorReorder,
];
const LINK_COMMAND_KINDS: [FaultKind; 4] = [
    FaultKind::CommandDrop,
    FaultKind::CommandDelay,
    FaultKind::CommandDuplicate,
    FaultKind::CommandReorder,
];

impl RegisterHook for FaultInjector {
    fn tick(&mut self, truth: &PlantTruth) {
        self.time_s = truth.time_s;
        if self.first_contact_s.is_none() && truth.contact_force > 0.0 {
            self.first_contact_s = Some(truth.time_s);
        }
        for i in 0..self.slots.len() {
            let s = &mut self.slots[i];
            match s.state {
                State::Waiting => {
                    if s.armed_s.is_none() {
                        s.armed_s = match s.spec.start {
                            FaultStart::At(t) => Some(t),
                            FaultStart::FirstContact => self.first_contact_s,
                            FaultStart::ContactForce(f) => {
                                (truth.contact_force > f).then_some(truth.time_s)
                            }
                        };
                    }
                    if let Some(a) = s.armed_s
                        && truth.time_s >= a + s.spec.delay_s
                    {
                        self.activate(i, 0);
                    }
                }
                State::Active => {
                    if let Some(d) = s.spec.duration_s
                        && truth.time_s >= s.started_s + d
                    {
                        self.clear(i, 0);
                    }
                }
                State::Done => {}
            }
        }
    }

    fn request(&mut self, r: &FaultRequest) {
        self.take_request(r);
    }

    fn next_forward(&mut self) -> Option<FaultRequest> {
        self.forwards.pop()
    }

    fn next_event(&mut self) -> Option<EventRecord> {
        let q = self.events.pop()?;
        // Formatted into the fixed record: this runs inside the plant's loop.
        let mut w = msr_shared::events::EventWriter::new(crate::SOURCE, "fault");
        match q.note {
            Note::Active(slot) | Note::Cleared(slot) => {
                let s = &self.slots[slot as usize];
                let state = if matches!(q.note, Note::Active(_)) {
                    "active"
                } else {
                    "cleared"
                };
                w.str("state", state)
                    .str("name", &s.spec.name)
                    .str("fault", s.spec.kind.name())
                    .u64("slot", u64::from(slot))
                    .bool("live", s.live)
                    .f64("plant_time_s", q.time_s)
                    .opt_f64("duration_s", s.spec.duration_s)
                    .str("target", s.spec.kind.target().name());
            }
            Note::Refused(kind, why) => {
                w.str("state", "refused")
                    .str("fault", kind.name())
                    .bool("live", true)
                    .f64("plant_time_s", q.time_s)
                    .str("reason", why.reason())
                    .u64("live_slots", LIVE_SLOTS as u64)
                    .str("target", kind.target().name());
            }
        }
        if q.request_ns != 0 {
            w.u64("request_ns", q.request_ns);
        }
        Some(w.finish())
    }

    fn command(&mut self, _now_ns: u64, regs: &mut CommandRegisters) {
        self.torques.push(regs.torque);
        if let Some(i) = self.first_active(&[FaultKind::AmpDelay]) {
            let n = self.slots[i].spec.params.cycles as usize;
            // Until n commands have been seen, the oldest one known acts.
            let back = n.min(self.torques.len.saturating_sub(1));
            if let Some(t) = self.torques.back(back) {
                regs.torque = t;
            }
        }
    }

    fn amplifiers(&mut self, _plant_time_s: f64, amps: &mut [Amplifier; 2]) {
        for i in 0..self.slots.len() {
            if self.is_active(i)
                && self.slots[i].spec.kind == FaultKind::AmpTrip
                && !self.slots[i].done_once
            {
                self.slots[i].done_once = true;
                for j in joints(self.slots[i].spec.params.joint) {
                    amps[j].latch_fault(amp::TRIP);
                }
            }
        }
    }

    fn torque(&mut self, _plant_time_s: f64, enabled: [bool; 2], tau: &mut [f64; 2]) {
        if self.active == 0 {
            return;
        }
        for i in 0..self.slots.len() {
            if !self.is_active(i) {
                continue;
            }
            let p = &self.slots[i].spec.params;
            match self.slots[i].spec.kind {
                FaultKind::AmpDerate => {
                    for j in joints(p.joint) {
                        tau[j] = tau[j].clamp(-p.limit_nm, p.limit_nm);
                    }
                }
                FaultKind::AmpGain => {
                    for j in joints(p.joint) {
                        if enabled[j] {
                            tau[j] = p.gain * tau[j] + p.offset_nm;
                        }
                    }
                }
                _ => {}
            }
        }
    }

    fn begin_sample(&mut self) {
        if self.active == 0 {
            return;
        }
        for i in 0..self.slots.len() {
            if !self.is_active(i) {
                continue;
            }
            let kind = self.slots[i].spec.kind;
            let every = self.slots[i].spec.params.every;
            let noise = match kind {
                FaultKind::ResolverNoise | FaultKind::LvdtNoise => self.rng.normal(),
                _ => 0.0,
            };
            let s = &mut self.slots[i];
            s.samples = s.samples.wrapping_add(1);
            s.noise = noise;
            s.glitch_now = kind == FaultKind::ResolverGlitch && !s.done_once;
            if s.glitch_now {
                s.done_once = true;
            }
            s.refresh = s.hold.is_none() || (every > 0 && s.samples.is_multiple_of(every));
        }
    }

    fn sensors(&mut self, plant_time_s: f64, regs: &mut SensorRegisters) {
        if self.active == 0 {
            return;
        }
        for i in 0..self.slots.len() {
            if !self.is_active(i) {
                continue;
            }
            let p = self.slots[i].spec.params;
            let kind = self.slots[i].spec.kind;
            let j = usize::from(p.joint.clamp(1, 2) - 1);
            let dt = plant_time_s - self.slots[i].started_s;
            let s = &mut self.slots[i];
            match kind {
                FaultKind::ResolverStuck => {
                    let h = *s.hold.get_or_insert(i64::from(regs.resolver_counts[j]));
                    regs.resolver_counts[j] = h as u32;
                }
                FaultKind::ResolverGlitch if s.glitch_now => {
                    regs.resolver_counts[j] =
                        wrap_counts(i64::from(regs.resolver_counts[j]) + p.counts as i64);
                }
                FaultKind::ResolverDropout => {
                    if s.refresh {
                        s.refresh = false;
                        s.hold = Some(i64::from(regs.resolver_counts[j]));
                    }
                    regs.resolver_counts[j] = s.hold.unwrap_or_default() as u32;
                }
                FaultKind::ResolverNoise => {
                    let n = (p.sigma * s.noise).round() as i64;
                    regs.resolver_counts[j] = wrap_counts(i64::from(regs.resolver_counts[j]) + n);
                }
                FaultKind::ResolverReversed => {
                    let h = *s.hold.get_or_insert(i64::from(regs.resolver_counts[j]));
                    // The same distance from the value at activation, the other way.
                    let d = counts_step(i64::from(regs.resolver_counts[j]), h);
                    regs.resolver_counts[j] = wrap_counts(h - d);
                }
                FaultKind::LvdtStuck => {
                    let h = *s.hold.get_or_insert(i64::from(regs.lvdt_code));
                    regs.lvdt_code = h as i16;
                }
                FaultKind::LvdtBias => {
                    let x = lvdt_to_position(regs.lvdt_code) + p.bias_m + p.drift_m_s * dt;
                    regs.lvdt_code = position_to_lvdt(x);
                }
                FaultKind::LvdtNoise => {
                    let x = lvdt_to_position(regs.lvdt_code) + p.sigma * s.noise;
                    regs.lvdt_code = position_to_lvdt(x);
                }
                FaultKind::LvdtOpen => {
                    regs.lvdt_code = if p.rail_high { i16::MAX } else { i16::MIN };
                }
                FaultKind::LvdtOutOfRange => {
                    let x = lvdt_to_position(regs.lvdt_code) + p.rate_m_s * dt.max(0.0);
                    regs.lvdt_code = position_to_lvdt(x);
                }
                _ => {}
            }
        }
    }

    fn link_frame(&mut self, frame: SensorFrame, emit: &mut dyn FnMut(SensorFrame)) {
        let last = frame.board_flags & board::END_OF_RUN != 0;
        let Some(i) = self.first_active(&LINK_FRAME_KINDS).filter(|_| !last) else {
            if let Some(h) = self.held_frame.take() {
                emit(h);
            }
            emit(frame);
            return;
        };
        let p = self.slots[i].spec.params;
        match self.slots[i].spec.kind {
            FaultKind::SensorDrop => {
                if self.rng.uniform() >= p.probability {
                    emit(frame);
                }
            }
            FaultKind::SensorDelay => {
                self.frames.push(frame);
                if let Some(f) = self.frames.back(p.cycles as usize) {
                    emit(f);
                }
            }
            FaultKind::SensorDuplicate => {
                emit(frame);
                emit(frame);
            }
            FaultKind::SensorReorder => match self.held_frame.take() {
                Some(h) => {
                    emit(frame);
                    emit(h);
                }
                None => self.held_frame = Some(frame),
            },
            _ => emit(frame),
        }
    }

    fn link_command(&mut self, c: &Command, emit: &mut dyn FnMut(Command)) {
        let last = c.flags & cmd::FINAL != 0;
        let Some(i) = self.first_active(&LINK_COMMAND_KINDS).filter(|_| !last) else {
            if let Some(h) = self.held_command.take() {
                emit(h);
            }
            emit(*c);
            return;
        };
        let p = self.slots[i].spec.params;
        match self.slots[i].spec.kind {
            FaultKind::CommandDrop => {
                if self.rng.uniform() >= p.probability {
                    emit(*c);
                }
            }
            FaultKind::CommandDelay => {
                self.commands.push(*c);
                if let Some(d) = self.commands.back(p.cycles as usize) {
                    emit(d);
                }
            }
            FaultKind::CommandDuplicate => {
                emit(*c);
                emit(*c);
            }
            FaultKind::CommandReorder => match self.held_command.take() {
                Some(h) => {
                    emit(*c);
                    emit(h);
                }
                None => self.held_command = Some(*c),
            },
            _ => emit(*c),
        }
    }

    fn active_faults(&self) -> u64 {
        self.active
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use msr_shared::faults::FaultParams;

    fn spec(kind: FaultKind, start: FaultStart, d: Option<f64>) -> FaultSpec {
        FaultSpec::new(kind, start, d)
    }

    fn truth(t: f64, force: f64) -> PlantTruth {
        PlantTruth {
            time_s: t,
            contact_force: force,
            ..Default::default()
        }
    }

    fn events_of(f: &mut FaultInjector) -> Vec<serde_json::Value> {
        std::iter::from_fn(|| f.next_event())
            .map(|e| serde_json::from_str(e.text()).expect("whole JSON"))
            .collect()
    }

    /// Live requests take the slots after the declared faults; one while all
    /// [`LIVE_SLOTS`] hold active faults is refused with an event, and so is a clear with
    /// nothing to clear; every answer echoes its request's stamp.
    #[test]
    fn a_live_request_without_a_free_slot_is_refused_with_an_event() {
        let declared = [spec(FaultKind::LvdtStuck, FaultStart::At(100.0), None)];
        let mut f = FaultInjector::new(&declared, 1);
        let request = |kind: FaultKind, stamp: u64, activate: bool| {
            let mut r = FaultRequest::activate(&spec(kind, FaultStart::At(0.0), None));
            r.header.stamp_ns = stamp;
            r.activate = u32::from(activate);
            r
        };
        for k in 0..LIVE_SLOTS as u64 {
            f.take_request(&request(FaultKind::AmpGain, 100 + k, true));
        }
        let ev = events_of(&mut f);
        assert_eq!(ev.len(), LIVE_SLOTS);
        for (k, e) in ev.iter().enumerate() {
            assert_eq!(e["state"], "active", "{e}");
            assert_eq!(e["slot"], 1 + k as u64, "after the one declared fault: {e}");
            assert_eq!(e["request_ns"], 100 + k as u64, "{e}");
        }
        assert_eq!(f.active_faults(), 0b1_1111_1110);
        // The ninth: not taken, and said so.
        f.take_request(&request(FaultKind::ResolverStuck, 200, true));
        assert_eq!(f.active_faults(), 0b1_1111_1110, "nothing more active");
        let ev = events_of(&mut f);
        assert_eq!(ev.len(), 1, "{ev:?}");
        assert_eq!(ev[0]["state"], "refused");
        assert_eq!(ev[0]["fault"], "resolver-stuck");
        assert_eq!(ev[0]["request_ns"], 200);
        assert!(
            ev[0]["reason"].as_str().unwrap().contains("slots"),
            "{}",
            ev[0]
        );
        // Cleared, the slots are free again; a clear with nothing to clear is refused.
        f.take_request(&request(FaultKind::AmpGain, 300, false));
        let ev = events_of(&mut f);
        assert_eq!(ev.len(), LIVE_SLOTS);
        assert!(
            ev.iter()
                .all(|e| e["state"] == "cleared" && e["request_ns"] == 300)
        );
        f.take_request(&request(FaultKind::AmpGain, 400, false));
        let ev = events_of(&mut f);
        assert_eq!((ev.len(), &ev[0]["state"]), (1, &"refused".into()));
        assert_eq!(ev[0]["request_ns"], 400);
        f.take_request(&request(FaultKind::ResolverStuck, 500, true));
        let ev = events_of(&mut f);
        assert_eq!(
            (&ev[0]["state"], &ev[0]["slot"]),
            (&"active".into(), &1.into())
        );
    }

    #[test]
    fn triggers_activate_and_clear_with_events() {
        let mut f = FaultInjector::new(
            &[
                spec(FaultKind::LvdtStuck, FaultStart::At(0.1), Some(0.2)),
                spec(FaultKind::AmpTrip, FaultStart::FirstContact, None),
                FaultSpec {
                    delay_s: 0.05,
                    ..spec(
                        FaultKind::LvdtOpen,
                        FaultStart::ContactForce(50.0),
                        Some(0.1),
                    )
                },
                spec(FaultKind::PlantKill, FaultStart::At(0.0), None),
            ],
            1,
        );
        f.tick(&truth(0.05, 0.0));
        assert_eq!(f.active_faults(), 0);
        f.tick(&truth(0.1, 0.0));
        assert_eq!(f.active_faults(), 0b1);
        f.tick(&truth(0.2, 10.0));
        assert_eq!(f.active_faults(), 0b11, "first contact");
        f.tick(&truth(0.25, 60.0));
        assert_eq!(f.active_faults(), 0b11, "force armed, delay pending");
        f.tick(&truth(0.31, 0.0));
        assert_eq!(
            f.active_faults(),
            0b110,
            "stuck cleared, open after its delay"
        );
        f.tick(&truth(0.42, 0.0));
        assert_eq!(
            f.active_faults(),
            0b010,
            "bench faults never act in the plant"
        );
        let mut ev = Vec::new();
        while let Some(e) = f.next_event() {
            ev.push(serde_json::from_str::<serde_json::Value>(e.text()).unwrap());
        }
        let states: Vec<_> = ev
            .iter()
            .map(|e| {
                format!(
                    "{}:{}",
                    e["fault"].as_str().unwrap(),
                    e["state"].as_str().unwrap()
                )
            })
            .collect();
        assert_eq!(
            states,
            [
                "lvdt-stuck:active",
                "amp-trip:active",
                "lvdt-stuck:cleared",
                "lvdt-open:active",
                "lvdt-open:cleared"
            ]
        );
        assert_eq!(ev[0]["kind"], "fault");
    }

    fn active(kind: FaultKind, params: impl FnOnce(&mut FaultParams)) -> FaultInjector {
        let mut s = spec(kind, FaultStart::At(0.0), None);
        params(&mut s.params);
        let mut f = FaultInjector::new(&[s], 7);
        f.tick(&truth(0.0, 0.0));
        assert_eq!(f.active_faults(), 1);
        f
    }

    fn regs(c1: u32, code: i16) -> SensorRegisters {
        SensorRegisters {
            resolver_counts: [c1, 5000],
            lvdt_code: code,
            ..Default::default()
        }
    }

    #[test]
    fn sensor_faults_change_the_registers() {
        let mut f = active(FaultKind::ResolverStuck, |_| {});
        let mut r = regs(100, 0);
        f.begin_sample();
        f.sensors(0.0, &mut r);
        let mut r = regs(150, 0);
        f.begin_sample();
        f.sensors(0.001, &mut r);
        assert_eq!(r.resolver_counts, [100, 5000]);

        let mut f = active(FaultKind::ResolverGlitch, |p| p.counts = -200.0);
        let mut r = regs(100, 0);
        f.begin_sample();
        f.sensors(0.0, &mut r);
        assert_eq!(r.resolver_counts[0], 614_300, "wraps");
        let mut r = regs(101, 0);
        f.begin_sample();
        f.sensors(0.0, &mut r);
        assert_eq!(r.resolver_counts[0], 101, "one sample only");

        let mut f = active(FaultKind::ResolverReversed, |p| p.joint = 2);
        let mut r = regs(0, 0);
        f.begin_sample();
        f.sensors(0.0, &mut r);
        let mut r = regs(0, 0);
        r.resolver_counts[1] = 5010;
        f.begin_sample();
        f.sensors(0.0, &mut r);
        assert_eq!(r.resolver_counts[1], 4990);

        let mut f = active(FaultKind::ResolverDropout, |p| p.every = 3);
        let seen: Vec<u32> = (0..7)
            .map(|k| {
                let mut r = regs(k, 0);
                f.begin_sample();
                f.sensors(0.0, &mut r);
                r.resolver_counts[0]
            })
            .collect();
        assert_eq!(seen, [0, 0, 2, 2, 2, 5, 5]);

        let mut f = active(FaultKind::LvdtOpen, |p| p.rail_high = false);
        let mut r = regs(0, 123);
        f.begin_sample();
        f.sensors(0.0, &mut r);
        assert_eq!(r.lvdt_code, i16::MIN);

        let mut f = active(FaultKind::LvdtBias, |p| {
            p.bias_m = 1e-3;
            p.drift_m_s = 0.01
        });
        let mut r = regs(0, 0);
        f.begin_sample();
        f.sensors(1.0, &mut r);
        let x = lvdt_to_position(r.lvdt_code) - lvdt_to_position(0);
        assert!((x - 0.011).abs() < 2e-6, "{x}");

        let mut f = active(FaultKind::LvdtOutOfRange, |_| {});
        let mut r = regs(0, 0);
        f.begin_sample();
        f.sensors(1.0, &mut r);
        assert_eq!(r.lvdt_code, i16::MAX);

        // One sample is one window's worth of registers: every register of the glitched
        // sample is glitched, the next sample is not; a dropout holds its first register.
        let mut f = active(FaultKind::ResolverGlitch, |p| p.counts = 7.0);
        f.begin_sample();
        for c in [100, 103, 109] {
            let mut r = regs(c, 0);
            f.sensors(0.0, &mut r);
            assert_eq!(r.resolver_counts[0], c + 7);
        }
        f.begin_sample();
        let mut r = regs(120, 0);
        f.sensors(0.0, &mut r);
        assert_eq!(r.resolver_counts[0], 120);
        let mut f = active(FaultKind::ResolverDropout, |p| p.every = 0);
        f.begin_sample();
        for c in [40, 41, 42] {
            let mut r = regs(c, 0);
            f.sensors(0.0, &mut r);
            assert_eq!(r.resolver_counts[0], 40);
        }
    }

    #[test]
    fn amplifier_faults_act_on_command_torque_and_latch() {
        let mut f = active(FaultKind::AmpDelay, |p| p.cycles = 2);
        let out: Vec<f64> = (1..=5)
            .map(|k| {
                let mut c = CommandRegisters {
                    torque: [k as f64, 0.0],
                    enable: true,
                    flags: 0,
                };
                f.command(0, &mut c);
                c.torque[0]
            })
            .collect();
        assert_eq!(out, [1.0, 1.0, 1.0, 2.0, 3.0]);

        let mut f = active(FaultKind::AmpTrip, |p| p.joint = 2);
        let mut amps = [
            Amplifier::new(60.0, 0.0, 5e-5),
            Amplifier::new(15.0, 0.0, 5e-5),
        ];
        for a in &mut amps {
            a.command(1.0, true, false);
        }
        f.amplifiers(0.0, &mut amps);
        assert!(amps[0].is_enabled());
        assert_eq!(amps[1].status(), amp::FAULT | amp::TRIP);

        let mut f = active(FaultKind::AmpGain, |p| {
            p.gain = 0.5;
            p.offset_nm = 1.0
        });
        f.amplifiers(0.0, &mut amps);
        let mut tau = [10.0, 4.0];
        f.torque(0.0, [amps[0].is_enabled(), amps[1].is_enabled()], &mut tau);
        assert_eq!(tau, [6.0, 4.0], "a disabled amplifier delivers no offset");

        let mut f = active(FaultKind::AmpDerate, |p| p.limit_nm = 3.0);
        let mut tau = [10.0, -4.0];
        f.torque(0.0, [true; 2], &mut tau);
        assert_eq!(tau, [3.0, -3.0]);
    }

    fn frame(seq: u64) -> SensorFrame {
        SensorFrame {
            header: msr_shared::wire::Header { seq, stamp_ns: 0 },
            ..Default::default()
        }
    }

    fn link(f: &mut FaultInjector, seqs: impl IntoIterator<Item = u64>) -> Vec<u64> {
        let mut out = Vec::new();
        for s in seqs {
            f.link_frame(frame(s), &mut |x| out.push(x.header.seq));
        }
        out
    }

    #[test]
    fn link_faults_drop_delay_duplicate_and_reorder() {
        let mut f = active(FaultKind::SensorDrop, |_| {});
        assert!(link(&mut f, 0..5).is_empty());
        let mut f = active(FaultKind::SensorDelay, |p| p.cycles = 2);
        assert_eq!(link(&mut f, 0..5), [0, 1, 2]);
        let mut f = active(FaultKind::SensorDuplicate, |_| {});
        assert_eq!(link(&mut f, 0..2), [0, 0, 1, 1]);
        let mut f = active(FaultKind::SensorReorder, |_| {});
        assert_eq!(link(&mut f, 0..5), [1, 0, 3, 2]);
        let mut end = frame(9);
        end.board_flags = board::END_OF_RUN;
        let mut out = Vec::new();
        f.link_frame(end, &mut |x| out.push(x.header.seq));
        assert_eq!(out, [4, 9], "the last frame flushes and passes");

        let mut f = active(FaultKind::CommandDrop, |_| {});
        let mut n = 0;
        let c = Command::default();
        f.link_command(&c, &mut |_| n += 1);
        assert_eq!(n, 0);
        let fin = Command {
            flags: cmd::FINAL,
            ..c
        };
        f.link_command(&fin, &mut |_| n += 1);
        assert_eq!(n, 1, "FINAL always passes");
    }
}
