//! Live tuning inside the controller process.
//!
//! Two halves, joined by a lock-free single-slot [`TuningMailbox`] (atomics only):
//!
//! * a non-real-time thread ([`TuningServer`]) serves the iceoryx2 request-response
//!   service `msr-hil/<instance>/tuning`: it validates a change with the configuration's
//!   checks ([`msr_shared::tuning::apply_changes`]), posts the whole new state into the
//!   mailbox, waits for the loop's acknowledgement, answers with the cycle at which the
//!   change took effect and publishes a `tuning` event (recorded in `run.mcap`);
//! * the real-time loop calls [`TuningMailbox::apply_pending`] at the start of every
//!   cycle: one atomic load when nothing waits; otherwise it copies the values, sets the
//!   gains and the saturation on the [`CycleEngine`] and publishes the cycle number. No
//!   allocation, lock, log or IO.

use crate::cycle::CycleEngine;
use msr_shared::clock::monotonic_ns;
use msr_shared::config::{LawKind, TimeMode};
use msr_shared::events::event;
use msr_shared::services::{BenchServices, ServiceError, ServiceNames, create_node, publisher};
use msr_shared::tuning::{
    PARAM_COUNT, PARAMS, TuningRequest, TuningResponse, TuningState, apply_changes, op,
    open_tuning_service, status,
};
use serde_json::{Map, Value, json};
use std::sync::Arc;
use std::sync::atomic::{AtomicBool, AtomicU32, AtomicU64, Ordering};
use std::thread::JoinHandle;
use std::time::Duration;

const EMPTY: u32 = 0;
const READY: u32 = 1;
const TAKING: u32 = 2;
const APPLIED: u32 = 3;

/// How long the server waits for the loop to take a change before withdrawing it.
pub const APPLY_TIMEOUT: Duration = Duration::from_secs(5);

/// A single-slot mailbox from the tuning thread to the real-time loop.
///
/// Protocol (one writer, one reader): the writer stores the values while the slot is
/// `EMPTY`, then publishes `READY` (release). The loop claims `READY → TAKING` (acquire),
/// copies and applies, stores the cycle, then publishes `APPLIED` (release). The writer
/// takes the acknowledgement `APPLIED → EMPTY`, or withdraws an untaken change
/// `READY → EMPTY`; a claimed change cannot be withdrawn.
#[derive(Debug)]
pub struct TuningMailbox {
    state: AtomicU32,
    values: [AtomicU64; PARAM_COUNT],
    applied_cycle: AtomicU64,
    cycles: AtomicU64,
}

impl Default for TuningMailbox {
    fn default() -> Self {
        Self::new()
    }
}

impl TuningMailbox {
    /// An empty mailbox.
    pub fn new() -> Self {
        Self {
            state: AtomicU32::new(EMPTY),
            values: std::array::from_fn(|_| AtomicU64::new(0)),
            applied_cycle: AtomicU64::new(0),
            cycles: AtomicU64::new(0),
        }
    }

    /// Real-time side, at a cycle boundary: applies a waiting change to `engine` and
    /// returns true, or returns false at the cost of two relaxed atomic operations.
    /// Allocation-free and lock-free.
    #[inline]
    pub fn apply_pending(&self, engine: &mut CycleEngine) -> bool {
        self.cycles.store(engine.cycles(), Ordering::Relaxed);
        if self.state.load(Ordering::Relaxed) != READY {
            return false;
        }
        if self
            .state
            .compare_exchange(READY, TAKING, Ordering::Acquire, Ordering::Relaxed)
            .is_err()
        {
            return false;
        }
        let mut v = [0.0; PARAM_COUNT];
        for (x, a) in v.iter_mut().zip(&self.values) {
            *x = f64::from_bits(a.load(Ordering::Relaxed));
        }
        let s = TuningState::from_values(&v);
        engine.law_mut().set_gains(&s.gains);
        // Validated by the server against the same maximum; a refusal cannot happen.
        let _ = engine.set_saturation(s.limit);
        self.applied_cycle.store(engine.cycles(), Ordering::Relaxed);
        self.state.store(APPLIED, Ordering::Release);
        true
    }

    /// Non-RT side: posts a validated state. False if a change is still in flight.
    pub fn post(&self, s: &TuningState) -> bool {
        if self.state.load(Ordering::Acquire) != EMPTY {
            return false;
        }
        for (a, x) in self.values.iter().zip(s.to_values()) {
            a.store(x.to_bits(), Ordering::Relaxed);
        }
        self.state.store(READY, Ordering::Release);
        true
    }

    /// Non-RT side: the cycle at which the posted change took effect, once applied (the
    /// slot is then empty again).
    pub fn take_ack(&self) -> Option<u64> {
        self.state
            .compare_exchange(APPLIED, EMPTY, Ordering::Acquire, Ordering::Relaxed)
            .ok()
            .map(|_| self.applied_cycle.load(Ordering::Relaxed))
    }

    /// Non-RT side: withdraws a change the loop has not claimed. True if withdrawn.
    pub fn withdraw(&self) -> bool {
        self.state
            .compare_exchange(READY, EMPTY, Ordering::AcqRel, Ordering::Relaxed)
            .is_ok()
    }

    /// Cycles the loop had run at its last look at the mailbox.
    pub fn cycles(&self) -> u64 {
        self.cycles.load(Ordering::Relaxed)
    }
}

/// The tuning thread; stops (and is joined) on drop.
#[derive(Debug)]
pub struct TuningServer {
    done: Arc<AtomicBool>,
    handle: Option<JoinHandle<()>>,
}

impl Drop for TuningServer {
    fn drop(&mut self) {
        self.done.store(true, Ordering::Relaxed);
        if let Some(h) = self.handle.take() {
            let _ = h.join();
        }
    }
}

struct Served {
    names: ServiceNames,
    /// The law the loop runs: a law whose [`LawInfo::tunes_gains`] is false takes only
    /// torque-limit changes.
    ///
    /// [`LawInfo::tunes_gains`]: msr_shared::config::LawInfo::tunes_gains
    law: LawKind,
    mode: TimeMode,
    state: TuningState,
    max_limit: [f64; 2],
    mailbox: Arc<TuningMailbox>,
    done: Arc<AtomicBool>,
}

impl TuningServer {
    /// Starts the tuning thread for `instance`: it opens its own iceoryx2 node, the
    /// tuning service and an events publisher (an error there ends only the thread, with
    /// a message on stderr; the control loop never depends on it).
    pub fn spawn(
        names: &ServiceNames,
        mode: TimeMode,
        law: LawKind,
        initial: TuningState,
        max_limit: [f64; 2],
        mailbox: Arc<TuningMailbox>,
    ) -> std::io::Result<Self> {
        let done = Arc::new(AtomicBool::new(false));
        let served = Served {
            names: names.clone(),
            law,
            mode,
            state: initial,
            max_limit,
            mailbox,
            done: done.clone(),
        };
        let handle = std::thread::Builder::new()
            .name("tuning".into())
            .spawn(move || {
                if let Err(e) = serve(served) {
                    eprintln!("controller: live tuning unavailable: {e}");
                }
            })?;
        Ok(Self {
            done,
            handle: Some(handle),
        })
    }
}

fn serve(mut s: Served) -> Result<(), ServiceError> {
    let node = create_node(&format!("controller-tuning-{}", s.names.instance()))?;
    let service = open_tuning_service(&node, &s.names)?;
    let server = service
        .server_builder()
        .create()
        .map_err(|e| ServiceError::Port {
            port: "server",
            service: s.names.tuning(),
            reason: format!("{e:?}"),
        })?;
    let services = BenchServices::open(&node, &s.names, s.mode)?;
    let events = publisher(&services.events, s.mode, &s.names.events())?;
    let mut seq = 0u64;
    while !s.done.load(Ordering::Relaxed) {
        let req = match server.receive() {
            Ok(Some(r)) => r,
            Ok(None) => {
                std::thread::sleep(Duration::from_millis(5));
                continue;
            }
            Err(_) => {
                std::thread::sleep(Duration::from_millis(20));
                continue;
            }
        };
        let (mut resp, ev) = handle(&mut s, req.payload());
        resp.header.seq = seq;
        seq += 1;
        resp.header.stamp_ns = monotonic_ns();
        let _ = req.send_copy(resp);
        if let Some(ev) = ev
            && let Ok(sample) = events.loan_uninit()
        {
            let _ = sample.write_payload(ev).send();
        }
    }
    Ok(())
}

/// Why a change names a gain the running law does not use, if it does: taking it would
/// record and read back a change that changes nothing.
fn unused_gain(law: LawKind, changes: &[(&str, f64)]) -> Option<String> {
    if law.info().tunes_gains {
        return None;
    }
    let (name, _) = changes.iter().find(|(n, _)| !n.starts_with("limit"))?;
    Some(format!(
        "{name}: the {law} law does not use controller.gains (its gains are [controller.{law}] \
         in the scenario, not tuned live); on this run only limit[0] and limit[1] can be tuned",
        law = law.name()
    ))
}

fn handle(
    s: &mut Served,
    req: &TuningRequest,
) -> (TuningResponse, Option<msr_shared::wire::EventRecord>) {
    let mut r = TuningResponse {
        max_limit: s.max_limit,
        ..Default::default()
    };
    if req.op == op::GET {
        r.values = s.state.to_values();
        r.effective_cycle = s.mailbox.cycles();
        r.set_message("current values");
        return (r, None);
    }
    let n = (req.count as usize).min(req.items.len());
    let changes: Vec<(&str, f64)> = req.items[..n].iter().map(|i| (i.name(), i.value)).collect();
    let refuse = |r: &mut TuningResponse, st: u32, why: String, s: &Served| {
        r.status = st;
        r.values = s.state.to_values();
        r.set_message(&why);
    };
    if req.op != op::SET {
        refuse(
            &mut r,
            status::REJECTED,
            format!("unknown op {}", req.op),
            s,
        );
        return (r, None);
    }
    if let Some(why) = unused_gain(s.law, &changes) {
        refuse(&mut r, status::REJECTED, why, s);
        return (r, None);
    }
    let next = match apply_changes(&s.state, s.max_limit, &changes) {
        Ok(n) => n,
        Err(e) => {
            refuse(&mut r, status::REJECTED, e.to_string(), s);
            return (r, None);
        }
    };
    // The change is recorded as one event: refuse a change whose event would not fit.
    let changed = changed_values(&s.state, &next);
    let probe = event(
        "controller",
        "tuning",
        json!({"cycle": u64::MAX, "changes": Value::Object(changed.clone())}),
    );
    if probe.len as usize >= msr_shared::wire::EVENT_TEXT_LEN {
        let why = format!(
            "{} changes do not fit in one recorded event; split them into several sets",
            changed.len()
        );
        refuse(&mut r, status::REJECTED, why, s);
        return (r, None);
    }
    if !s.mailbox.post(&next) {
        refuse(
            &mut r,
            status::NOT_APPLIED,
            "a change is still in flight".into(),
            s,
        );
        return (r, None);
    }
    let deadline = monotonic_ns() + APPLY_TIMEOUT.as_nanos() as u64;
    let cycle = loop {
        if let Some(c) = s.mailbox.take_ack() {
            break Some(c);
        }
        if (s.done.load(Ordering::Relaxed) || monotonic_ns() > deadline) && s.mailbox.withdraw() {
            break None;
        }
        std::thread::sleep(Duration::from_micros(200));
    };
    let Some(cycle) = cycle else {
        refuse(
            &mut r,
            status::NOT_APPLIED,
            "the control loop did not take the change (it is not running); nothing changed".into(),
            s,
        );
        return (r, None);
    };
    s.state = next;
    r.values = next.to_values();
    r.effective_cycle = cycle;
    r.set_message(&format!("applied at cycle {cycle}"));
    let ev = event(
        "controller",
        "tuning",
        json!({"cycle": cycle, "changes": Value::Object(changed)}),
    );
    (r, Some(ev))
}

/// The parameters whose bits differ between two states, with their new values.
fn changed_values(before: &TuningState, after: &TuningState) -> Map<String, Value> {
    let (b, a) = (before.to_values(), after.to_values());
    let mut changed = Map::new();
    for i in 0..PARAM_COUNT {
        if b[i].to_bits() != a[i].to_bits() {
            changed.insert(PARAMS[i].to_string(), json!(a[i]));
        }
    }
    changed
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn a_law_that_ignores_the_gains_takes_only_torque_limits() {
        assert_eq!(unused_gain(LawKind::Adaptive, &[("k2", 0.8)]), None);
        assert_eq!(unused_gain(LawKind::Pd, &[("limit[0]", 40.0)]), None);
        let why = unused_gain(LawKind::Pd, &[("limit[1]", 10.0), ("k3[0]", 150.0)])
            .expect("a PD run ignores k3");
        assert!(why.starts_with("k3[0]: the pd law"), "{why}");
        assert!(why.contains("[controller.pd]"), "{why}");
        assert!(why.contains("only limit[0] and limit[1]"), "{why}");
    }
}
