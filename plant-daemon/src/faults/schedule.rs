//! When faults start and end: the plant daemon is the scheduler of every declared fault,
//! and takes the live requests of `msr-hil fault`.
//!
//! After each published tick [`Scheduler::tick`] sees the truth just published; a fault
//! whose start has come (plant time, first contact, contact force above a value, plus
//! `delay_s`) is activated there and acts from the next tick on; one with a duration is
//! cleared when plant time reaches its end. Each activation and clearing queues an event
//! (`kind = "fault"`, `state = "active" | "cleared"`), written into its fixed record
//! without allocating (`msr_shared::events::EventWriter`) and published by the daemon.
//! Bit `slot` of `PlantTruth::active_faults` is set while a fault is active.
//!
//! The daemon receives the live requests ([`FaultRequest`] on `msr-hil/<instance>/faults`)
//! after each tick and hands them to [`Scheduler::request`]; they take the slots after the
//! declared faults, up to [`LIVE_SLOTS`] of them; once that many exist a finished one is
//! reused. Every live request is answered by an event that echoes its `header.stamp_ns` as
//! `request_ns` (`msr-hil fault` waits for it): `active` or `cleared`, or
//! `state = "refused"` with a `reason` when it was not taken (all [`LIVE_SLOTS`] live slots
//! hold active faults, or a clear found no active fault of that kind). Controller faults
//! (`compute-overrun`) are queued for the controller ([`Scheduler::next_forward`]) and the
//! daemon sends them on the same service; bench and network faults are left to the bench
//! and the bridge.

use super::queue::Queue;
use super::{FaultInjector, Slot, State};
use crate::seam::Scheduler;
use msr_shared::faults::{FaultKind, FaultRequest, FaultSpec, FaultStart, FaultTarget, LIVE_SLOTS};
use msr_shared::wire::{EventRecord, PlantTruth};

/// Why a live request was not taken.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub(super) enum Refusal {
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
pub(super) enum Note {
    /// The slot became active.
    Active(u8),
    /// The slot was cleared.
    Cleared(u8),
    /// A live request of this kind was not taken.
    Refused(FaultKind, Refusal),
    /// The slot's sensor tap took the value it holds from the register of this plant
    /// instant, ns.
    Held(u8, u64),
}

/// Where the injector is among the plant's work, for the record of each decision (a
/// re-simulation makes it at the same place).
#[derive(Debug, Clone, Copy, PartialEq, Default)]
pub(super) struct Counts {
    /// Sensor samples begun ([`crate::seam::RegisterTaps::begin_sample`]).
    pub(super) samples: u64,
    /// Commands the taps saw ([`crate::seam::RegisterTaps::command`]).
    pub(super) commands: u64,
    /// Commands that came to the link ([`crate::seam::Link::command`]; the board takes
    /// fewer or more of them under a command link fault).
    pub(super) arrivals: u64,
    /// The seq of the last truth ticked (0 before the first).
    pub(super) truth_seq: u64,
}

/// An event waiting to be published: what, at which plant time, the stamp of the live
/// request it answers (0: none), and where it fell among the plant's work.
#[derive(Debug, Clone, Copy, PartialEq)]
pub(super) struct Queued {
    note: Note,
    time_s: f64,
    request_ns: u64,
    at: Counts,
}

impl Queued {
    pub(super) const EMPTY: Self = Self {
        note: Note::Active(0),
        time_s: 0.0,
        request_ns: 0,
        at: Counts {
            samples: 0,
            commands: 0,
            arrivals: 0,
            truth_seq: 0,
        },
    };
}

/// Events one tick may queue.
pub(super) const EVENT_QUEUE: usize = 32;
/// Requests for the controller one tick may queue (a declared controller fault starting
/// or ending is one).
pub(super) const FORWARD_QUEUE: usize = 16;
/// `FaultRequest::reserved` of a request the injector forwarded to the controller.
const FORWARDED: u64 = 1;

/// The scheduler's own state: the events and forwards it has to say.
#[derive(Debug, Clone, Copy)]
pub(super) struct Outbox {
    events: Queue<Queued, EVENT_QUEUE>,
    /// Requests for the controller, waiting for the daemon to send them.
    forwards: Queue<FaultRequest, FORWARD_QUEUE>,
}

impl Outbox {
    pub(super) fn new() -> Self {
        Self {
            events: Queue::new(Queued::EMPTY),
            forwards: Queue::new(FaultRequest::default()),
        }
    }
}

impl FaultInjector {
    pub(super) fn queue(&mut self, note: Note, request_ns: u64) {
        if self.replaying {
            return;
        }
        self.outbox.events.push(Queued {
            note,
            time_s: self.time_s,
            request_ns,
            at: self.counts,
        });
    }

    /// Queues `spec`'s activation (or clearing) for the controller; the daemon sends it
    /// ([`Scheduler::next_forward`]).
    fn forward(&mut self, spec: &FaultSpec, activate: bool) {
        let mut r = FaultRequest::activate(spec);
        r.activate = u32::from(activate);
        r.reserved = FORWARDED;
        self.outbox.forwards.push(r);
    }

    /// Activates slot `i`; `request_ns`: the live request it answers (0: none).
    pub(super) fn activate(&mut self, i: usize, request_ns: u64) {
        let t = self.time_s;
        let s = &mut self.slots[i];
        s.state = State::Active;
        s.started_s = t;
        s.tap.activated();
        self.active |= 1u64 << i;
        self.link.activated(s.spec.kind);
        // A live controller fault went to the controller directly; a declared one is sent.
        if s.spec.kind.target() == FaultTarget::Controller && !s.live {
            let spec = s.spec.clone();
            self.forward(&spec, true);
        }
        self.queue(Note::Active(i as u8), request_ns);
    }

    /// Clears slot `i`; `request_ns`: the live request it answers (0: none).
    pub(super) fn clear(&mut self, i: usize, request_ns: u64) {
        let s = &mut self.slots[i];
        s.state = State::Done;
        self.active &= !(1u64 << i);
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
}

/// Where a decision fell among the plant's work (see [`Counts`]).
fn decided_at(w: &mut msr_shared::events::EventWriter, at: &Counts) {
    w.u64("truth_seq", at.truth_seq)
        .u64("samples", at.samples)
        .u64("commands", at.commands)
        .u64("arrivals", at.arrivals);
}

impl Scheduler for FaultInjector {
    fn tick(&mut self, truth: &PlantTruth) {
        self.time_s = truth.time_s;
        self.counts.truth_seq = truth.header.seq;
        if self.replaying {
            return;
        }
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
        self.outbox.forwards.pop()
    }

    fn next_event(&mut self) -> Option<EventRecord> {
        let q = self.outbox.events.pop()?;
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
                decided_at(&mut w, &q.at);
                // A live fault's parameters are in no scenario: said here.
                if s.live && matches!(q.note, Note::Active(_)) {
                    for (p, _) in s.spec.kind.info().params {
                        w.f64(p.key, p.get(&s.spec.params));
                    }
                }
            }
            Note::Held(slot, t_ns) => {
                w.str("state", "held")
                    .str("fault", self.slots[slot as usize].spec.kind.name())
                    .u64("slot", u64::from(slot))
                    .u64("register_ns", t_ns);
                decided_at(&mut w, &q.at);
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
}

#[cfg(test)]
mod tests {
    use super::super::tests::{spec, truth};
    use super::*;
    use crate::seam::RegisterTaps;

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
}
