//! The gate of an attached recording (`msr-hil run --attach`): which of a standing plant
//! daemon's messages belong to one controller's run.
//!
//! The recorder subscribes while the daemon serves with no controller (or with one that
//! has not enabled the amplifiers yet). Its receiving thread offers every message to the
//! [`Gate`], which holds them (the last [`HOLD`]) until a controller's command enables an
//! amplifier: that command starts the run. Of what was held, what belongs to the run is
//! passed on to the file and the analysis as if it had just arrived:
//!
//! * commands from the enabling one on, and before it the controller's own since its
//!   start event (its `CLEAR_FAULT`s against latched amplifiers: what it did before it
//!   drove is part of its run);
//! * sensor frames from the window the first of those commands was computed from (its
//!   `sensor_seq`: a latched start shows as latched), plant truth from the window the
//!   enabling command was computed from (the realtime plant records a read when it takes
//!   the command, so that frame comes after the command: it is let through when it comes);
//! * controller telemetry of that command's cycle and after (`command_sent_ns` at or after
//!   the command's send stamp);
//! * events since the controller's start event (its `start`, `rt`, `clear-fault`), and
//!   the bench's own.
//!
//! The run ends when the controller stops: its `stop` event, the amplifiers disabled again
//! (a FINAL command, a safe stop, a watchdog trip of a controller that died), or the bench
//! saying so ([`Gate::end`]: the controller's process is gone, or Ctrl-C). From that
//! trigger the gate passes [`TAIL_S`] more of plant time (the last frames, the stop
//! event), and until the amplifiers are off or the stop event came (at most the watchdog's
//! timeout + [`END_WAIT_S`]); then it closes and drops everything after.

use crate::recording::run_data::Message;
use msr_shared::wire::{
    Command, ControllerTelemetry, LinkPassage, PlantTruth, SensorFrame, amp, cmd as cmd_flags,
};
use std::collections::VecDeque;

/// Messages held before the run starts (all topics; ~1.5 s of a serving plant with no
/// controller, more than the recorder's pass takes to see the enabling command).
pub const HOLD: usize = 16_384;
/// Plant time passed on after the end trigger, s.
pub const TAIL_S: f64 = 0.05;
/// After the end trigger, the longest wait (beyond the watchdog's timeout) for the
/// amplifiers to go off or the controller's stop event, s.
pub const END_WAIT_S: f64 = 0.5;

/// Where the gate is (also [`crate::machine::recorder::LiveStats::attach`]).
#[derive(Debug, Clone, Copy, PartialEq, Eq, Default)]
pub enum Phase {
    /// No attached recording (a normal run).
    #[default]
    Off,
    /// Waiting for a controller to enable the amplifiers.
    Waiting,
    /// Recording the run.
    Recording,
    /// The controller stopped: the last messages.
    Ending,
    /// The run is over; nothing more is recorded.
    Closed,
}

impl Phase {
    /// As a number (for an atomic).
    pub fn code(self) -> u32 {
        self as u32
    }

    /// From [`Phase::code`].
    pub fn from_code(c: u32) -> Self {
        match c {
            1 => Self::Waiting,
            2 => Self::Recording,
            3 => Self::Ending,
            4 => Self::Closed,
            _ => Self::Off,
        }
    }
}

/// A message owned by the gate, with its publisher (the recorder counts sequence gaps
/// per publisher).
#[derive(Debug, Clone)]
pub enum Owned {
    /// A sensor frame.
    Sensor(u128, SensorFrame),
    /// A command.
    Command(u128, Command),
    /// Controller telemetry.
    Controller(u128, ControllerTelemetry),
    /// Plant truth.
    Plant(u128, PlantTruth),
    /// A link passage.
    Link(u128, LinkPassage),
    /// An event: log time, sequence, JSON text; `bench`: one the bench logged itself.
    Event {
        /// The publisher (0 for the bench's own).
        publisher: u128,
        /// Log time, ns.
        log_time: u64,
        /// Sequence number.
        seq: u32,
        /// JSON text.
        text: String,
        /// Logged by the bench (always passed).
        bench: bool,
    },
}

/// The start of the run: the enabling command.
#[derive(Debug, Clone, Copy)]
struct Start {
    sensor_seq: u64,
    stamp_ns: u64,
}

/// See the module documentation.
#[derive(Debug)]
pub struct Gate {
    phase: Phase,
    held: VecDeque<Owned>,
    start: Option<Start>,
    /// The controller's first command since its start event, when it came before the
    /// enabling one (its clears): commands and sensor frames are recorded from it.
    lead: Option<Start>,
    seen_enabled: bool,
    enabled_now: bool,
    stop_event: bool,
    trigger_t: Option<f64>,
    last_t: f64,
    watchdog_s: f64,
    /// Why the run ended, once it has (for the bench's event).
    reason: Option<&'static str>,
}

fn event_is(text: &str, source: &str, kind: &str) -> bool {
    serde_json::from_str::<serde_json::Value>(text)
        .is_ok_and(|v| v["source"] == source && v["kind"] == kind)
}

impl Gate {
    /// A gate waiting for a run on a plant whose watchdog trips after `watchdog_s`.
    pub fn new(watchdog_s: f64) -> Self {
        Self {
            phase: Phase::Waiting,
            held: VecDeque::new(),
            start: None,
            lead: None,
            seen_enabled: false,
            enabled_now: false,
            stop_event: false,
            trigger_t: None,
            last_t: 0.0,
            watchdog_s,
            reason: None,
        }
    }

    /// Where the gate is.
    pub fn phase(&self) -> Phase {
        self.phase
    }

    /// Why the run ended (`stop event`, `amplifiers disabled`, or the bench's reason).
    pub fn reason(&self) -> Option<&'static str> {
        self.reason
    }

    /// The bench ends the run (the controller's process is gone, Ctrl-C): `why` is said.
    pub fn end(&mut self, why: &'static str) {
        match self.phase {
            Phase::Waiting => {
                self.phase = Phase::Closed;
                self.reason = Some(why);
                self.held.clear();
            }
            Phase::Recording => self.trigger(why),
            _ => {}
        }
    }

    /// The bench closes the run now, without its last messages (the plant daemon is gone,
    /// or the plant time the end waits for stopped coming): `why` is said.
    pub fn close(&mut self, why: &'static str) {
        if self.phase != Phase::Closed {
            self.phase = Phase::Closed;
            self.reason = Some(why);
            self.held.clear();
        }
    }

    fn trigger(&mut self, why: &'static str) {
        if self.trigger_t.is_none() {
            self.trigger_t = Some(self.last_t);
            self.reason = Some(why);
            self.phase = Phase::Ending;
        }
    }

    /// Offers one message; `pass` gets every message that belongs to the run, in order
    /// (held ones first, when the run starts with this one).
    pub fn offer(&mut self, m: Owned, pass: &mut impl FnMut(Owned)) {
        match self.phase {
            Phase::Off => pass(m),
            Phase::Closed => {}
            Phase::Waiting => {
                let starts = matches!(&m, Owned::Command(_, c)
                    if c.enable != 0 && c.flags & cmd_flags::FINAL == 0);
                if let Owned::Command(_, c) = &m
                    && starts
                {
                    self.start = Some(Start {
                        sensor_seq: c.sensor_seq,
                        stamp_ns: c.header.stamp_ns,
                    });
                    self.phase = Phase::Recording;
                    self.release(pass);
                    self.see(m, pass);
                    return;
                }
                if self.held.len() == HOLD {
                    self.held.pop_front();
                }
                self.held.push_back(m);
            }
            Phase::Recording | Phase::Ending => self.see(m, pass),
        }
    }

    /// The run has started: passes what was held and belongs to it.
    fn release(&mut self, pass: &mut impl FnMut(Owned)) {
        let held = std::mem::take(&mut self.held);
        // Events from the controller's start on (its start, rt and clear-fault events).
        let from = held
            .iter()
            .rev()
            .find_map(|m| match m {
                Owned::Event { log_time, text, .. } if event_is(text, "controller", "start") => {
                    Some(*log_time)
                }
                _ => None,
            })
            .or(self.start.map(|s| s.stamp_ns))
            .unwrap_or(0);
        // The controller's commands before the enabling one (since its start event).
        self.lead = held.iter().find_map(|m| match m {
            Owned::Command(_, c)
                if c.header.stamp_ns >= from && c.flags & cmd_flags::FINAL == 0 =>
            {
                Some(Start {
                    sensor_seq: c.sensor_seq,
                    stamp_ns: c.header.stamp_ns,
                })
            }
            _ => None,
        });
        for m in held {
            match &m {
                Owned::Command(_, c) if c.header.stamp_ns < from => {}
                Owned::Event {
                    log_time, bench, ..
                } if !bench && *log_time < from => {}
                _ => self.see(m, pass),
            }
        }
    }

    /// A message of the run (or after its end): passed unless it came before the start,
    /// or after the gate closed; watches for the end.
    fn see(&mut self, m: Owned, pass: &mut impl FnMut(Owned)) {
        let Some(start) = self.start else { return };
        if self.phase == Phase::Closed {
            return;
        }
        let lead = self.lead.unwrap_or(start);
        let keep = match &m {
            Owned::Sensor(_, f) => f.header.seq >= lead.sensor_seq.min(start.sensor_seq),
            Owned::Plant(_, p) => {
                let keep = p.header.seq >= start.sensor_seq;
                if keep {
                    self.last_t = self.last_t.max(p.time_s);
                    self.enabled_now = p.amp_status.iter().any(|a| a & amp::ENABLED != 0);
                    if self.enabled_now {
                        self.seen_enabled = true;
                    } else if self.seen_enabled {
                        self.trigger("amplifiers disabled");
                    }
                }
                keep
            }
            Owned::Controller(_, t) => t.command_sent_ns >= start.stamp_ns,
            Owned::Command(_, c) => c.header.stamp_ns >= lead.stamp_ns.min(start.stamp_ns),
            Owned::Link(_, l) => l.header.stamp_ns >= lead.stamp_ns.min(start.stamp_ns),
            Owned::Event { text, .. } => {
                if event_is(text, "controller", "stop") {
                    self.stop_event = true;
                    self.trigger("the controller's stop event");
                }
                true
            }
        };
        if keep {
            pass(m);
        }
        if let Some(t0) = self.trigger_t {
            let t = self.last_t;
            let settled = self.stop_event || !self.enabled_now;
            if t >= t0 + TAIL_S && (settled || t >= t0 + self.watchdog_s + END_WAIT_S) {
                self.phase = Phase::Closed;
            }
        }
    }
}

/// The message as the analysis takes it (events are parsed by the caller).
pub fn numeric(m: &Owned) -> Option<Message<'_>> {
    match m {
        Owned::Sensor(_, x) => Some(Message::Sensor(x)),
        Owned::Command(_, x) => Some(Message::Command(x)),
        Owned::Controller(_, x) => Some(Message::Controller(x)),
        Owned::Plant(_, x) => Some(Message::Plant(x)),
        Owned::Link(_, x) => Some(Message::Link(x)),
        Owned::Event { .. } => None,
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use msr_shared::wire::Header;

    fn truth(seq: u64, t: f64, enabled: bool) -> Owned {
        Owned::Plant(
            1,
            PlantTruth {
                header: Header { seq, stamp_ns: 0 },
                time_s: t,
                amp_status: if enabled { [amp::ENABLED; 2] } else { [0; 2] },
                ..Default::default()
            },
        )
    }

    fn command(seq: u64, sensor_seq: u64, stamp: u64, enable: bool) -> Owned {
        Owned::Command(
            2,
            Command {
                header: Header {
                    seq,
                    stamp_ns: stamp,
                },
                sensor_seq,
                enable: u32::from(enable),
                ..Default::default()
            },
        )
    }

    fn event(t: u64, source: &str, kind: &str) -> Owned {
        Owned::Event {
            publisher: 3,
            log_time: t,
            seq: 0,
            text: format!("{{\"source\":\"{source}\",\"kind\":\"{kind}\"}}"),
            bench: false,
        }
    }

    fn what(m: &Owned) -> String {
        match m {
            Owned::Sensor(_, f) => format!("sensor {}", f.header.seq),
            Owned::Command(_, c) => format!("command {}", c.header.seq),
            Owned::Controller(_, c) => format!("telemetry {}", c.header.seq),
            Owned::Plant(_, p) => format!("truth {}", p.header.seq),
            Owned::Link(_, l) => format!("link {}", l.header.seq),
            Owned::Event { text, .. } => text.clone(),
        }
    }

    #[test]
    fn a_run_is_the_controllers_start_to_its_stop() {
        let mut g = Gate::new(0.25);
        let mut out = Vec::new();
        let mut pass = |m: Owned| out.push(what(&m));
        let ev = |t, k| event(t, "controller", k);
        // Before: a truth nobody read, an older controller's stop, this one's start, a
        // clear (disabled) command.
        g.offer(truth(9, 1.0, false), &mut pass);
        g.offer(event(50, "controller", "stop"), &mut pass);
        g.offer(ev(100, "start"), &mut pass);
        g.offer(command(0, 10, 150, false), &mut pass);
        g.offer(truth(10, 1.001, false), &mut pass);
        assert_eq!(g.phase(), Phase::Waiting);
        // The enabling command, computed from window 10.
        g.offer(command(1, 10, 200, true), &mut pass);
        assert_eq!(g.phase(), Phase::Recording);
        g.offer(truth(11, 1.002, true), &mut pass);
        g.offer(truth(12, 1.003, false), &mut pass);
        assert_eq!(g.phase(), Phase::Ending);
        assert_eq!(g.reason(), Some("amplifiers disabled"));
        g.offer(ev(300, "stop"), &mut pass);
        g.offer(truth(13, 1.2, false), &mut pass);
        assert_eq!(g.phase(), Phase::Closed);
        g.offer(truth(14, 1.3, false), &mut pass);
        assert_eq!(
            out,
            [
                "{\"source\":\"controller\",\"kind\":\"start\"}",
                "command 0",
                "truth 10",
                "command 1",
                "truth 11",
                "truth 12",
                "{\"source\":\"controller\",\"kind\":\"stop\"}",
                "truth 13",
            ]
        );
    }

    fn frame(seq: u64, latched: bool) -> Owned {
        Owned::Sensor(
            1,
            SensorFrame {
                header: Header { seq, stamp_ns: 0 },
                amp_status: if latched { [amp::FAULT; 2] } else { [0; 2] },
                ..Default::default()
            },
        )
    }

    /// A controller that starts against latched amplifiers: its clears and the latched
    /// frame they answer are the run's (so the recording shows it cleared before it
    /// drove); what came before its start event is not.
    #[test]
    fn a_latched_start_is_recorded_from_the_clears() {
        let mut g = Gate::new(0.25);
        let mut out = Vec::new();
        let mut pass = |m: Owned| out.push(what(&m));
        g.offer(frame(8, true), &mut pass);
        g.offer(command(5, 8, 50, false), &mut pass);
        g.offer(event(100, "controller", "start"), &mut pass);
        g.offer(frame(9, true), &mut pass);
        let mut clear = command(0, 9, 150, false);
        if let Owned::Command(_, c) = &mut clear {
            c.flags = cmd_flags::CLEAR_FAULT;
        }
        g.offer(clear, &mut pass);
        g.offer(truth(9, 1.0, false), &mut pass);
        g.offer(frame(10, false), &mut pass);
        g.offer(truth(10, 1.001, false), &mut pass);
        assert_eq!(g.phase(), Phase::Waiting);
        g.offer(command(1, 10, 200, true), &mut pass);
        g.offer(frame(11, false), &mut pass);
        assert_eq!(
            out,
            [
                "{\"source\":\"controller\",\"kind\":\"start\"}",
                "sensor 9",
                "command 0",
                "sensor 10",
                "truth 10",
                "command 1",
                "sensor 11",
            ]
        );
    }

    #[test]
    fn a_dead_controller_ends_at_the_watchdog_or_the_wait() {
        let mut g = Gate::new(0.25);
        let mut n = 0;
        let mut pass = |_: Owned| n += 1;
        g.offer(command(0, 5, 10, true), &mut pass);
        g.offer(truth(5, 1.0, true), &mut pass);
        g.end("the controller's process is gone");
        assert_eq!(g.phase(), Phase::Ending);
        // Still enabled (the watchdog has not tripped): it waits.
        g.offer(truth(6, 1.1, true), &mut pass);
        assert_eq!(g.phase(), Phase::Ending);
        // The watchdog trips: the amplifiers are off, the tail passed.
        g.offer(truth(7, 1.26, false), &mut pass);
        assert_eq!(g.phase(), Phase::Closed);
        assert_eq!(g.reason(), Some("the controller's process is gone"));
        // Ended while waiting: nothing recorded.
        let mut g = Gate::new(0.25);
        g.offer(truth(1, 0.1, false), &mut |_| panic!("nothing passes"));
        g.end("interrupted");
        assert_eq!(g.phase(), Phase::Closed);
    }

    #[test]
    fn a_close_ends_the_run_at_once_whatever_the_phase() {
        // Ending without plant time to end it (the daemon is gone): closed now.
        let mut g = Gate::new(0.25);
        let mut n = 0;
        let mut pass = |_: Owned| n += 1;
        g.offer(command(0, 5, 10, true), &mut pass);
        g.offer(truth(5, 1.0, true), &mut pass);
        g.offer(event(20, "controller", "stop"), &mut pass);
        assert_eq!(g.phase(), Phase::Ending);
        g.close("the plant daemon is gone");
        assert_eq!(g.phase(), Phase::Closed);
        assert_eq!(g.reason(), Some("the plant daemon is gone"));
        g.offer(truth(6, 1.1, false), &mut pass);
        assert_eq!(n, 3, "nothing passes after the close");
        // Waiting, or recording: closed too; a later close keeps the first reason.
        let mut g = Gate::new(0.25);
        g.close("the plant daemon is gone");
        g.close("no plant time came to end the run");
        assert_eq!(g.phase(), Phase::Closed);
        assert_eq!(g.reason(), Some("the plant daemon is gone"));
        let mut g = Gate::new(0.25);
        g.offer(command(0, 5, 10, true), &mut |_| {});
        assert_eq!(g.phase(), Phase::Recording);
        g.close("no plant time came to end the run");
        assert_eq!(g.phase(), Phase::Closed);
    }
}
