//! One control cycle, without IO or clock: sensor frame in, command and telemetry out.
//!
//! The engine owns the measurement path and the control law, applies the safety rules
//! (stale frames, invalid inputs, non-finite torque, amplifier faults, end of run) and
//! fills preallocated `Command` and `ControllerTelemetry` values in place. It never
//! allocates, locks, logs or touches a file, so the process loop around it stays
//! real-time; the loop adds only the clock and the iceoryx2 ports.

use crate::law::{Adaptation, ControlLaw, LawOutput, Measurement};
use crate::measurement::MeasurementPath;
use crate::sanity::{InputFault, Sanity};
use crate::saturation::saturate;
use msr_client::rules::{Freshness, Seen, frame_stop};
use msr_shared::config::{ControllerConfig, OverrunPolicy, SafetyConfig};
use msr_shared::wire::{Command, ControllerStatus, ControllerTelemetry, SensorFrame, cmd};

/// What the loop should do after a cycle.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum Verdict {
    /// Keep running.
    Continue,
    /// Stop with this final status; the command already holds the safe stop.
    Stop(ControllerStatus),
}

/// Why the last cycle stopped, with detail for the exit message.
#[derive(Debug, Clone, Copy, PartialEq)]
pub enum StopDetail {
    /// No detail.
    None,
    /// The input fault that failed the sanity check.
    Input(InputFault),
    /// The torque that was not finite.
    Output([f64; 2]),
    /// Amplifier status words at the time.
    Amplifier([u32; 2]),
    /// Cycles without a new frame.
    Stale(u32),
    /// Overruns counted.
    Overruns(u64),
}

/// The per-cycle engine.
#[derive(Debug)]
pub struct CycleEngine {
    meas: MeasurementPath,
    law: ControlLaw,
    safety: SafetyConfig,
    saturation: [f64; 2],
    max_saturation: [f64; 2],
    /// New frame, held or stale: the contract's rule ([`msr_client::rules`]).
    freshness: Freshness,
    sanity: Sanity,
    cycle: u64,
    /// The controller tick and read instant of this cycle, when the loop keeps ticks
    /// ([`Self::set_tick`]).
    tick: Option<(u64, u64)>,
    overruns: u64,
    commands: u64,
    last_output: LawOutput,
    /// What telemetry reports as the adaptation of a law that does not adapt.
    not_adapted: Adaptation,
    last_applied: [f64; 2],
    last_meas: Measurement,
    detail: StopDetail,
    /// The run ends (as at END_OF_RUN) once this many cycles have run (`--duration`).
    end_cycle: Option<u64>,
}

impl CycleEngine {
    /// An engine for `cfg` at control period `period_s`. Allocates nothing afterwards.
    pub fn new(cfg: &ControllerConfig, period_s: f64) -> Self {
        Self {
            meas: MeasurementPath::new(&cfg.safety, period_s),
            law: ControlLaw::new(cfg, period_s),
            safety: cfg.safety.clone(),
            saturation: cfg.saturation_nm(),
            max_saturation: cfg.saturation_nm(),
            freshness: Freshness::new(cfg.safety.stale_cycles),
            sanity: Sanity::new(cfg, period_s),
            cycle: 0,
            tick: None,
            overruns: 0,
            commands: 0,
            last_output: LawOutput::ZERO,
            not_adapted: Adaptation::not_adapted(cfg),
            last_applied: [0.0; 2],
            last_meas: Measurement::default(),
            detail: StopDetail::None,
            end_cycle: None,
        }
    }

    /// Ends the run after `cycles` cycles, as at the plant's END_OF_RUN (a FINAL command
    /// with zero torque and the amplifiers disabled, status `finished`): the end of a run
    /// against a standing plant daemon (`plant-daemon --serve`), which sends none.
    pub fn end_after(&mut self, cycles: u64) {
        self.end_cycle = Some(cycles);
    }

    /// Numbers the commands from `seq` on (the controller sent `seq` commands of its own
    /// before the first cycle, the `CLEAR_FAULT`s of a latched start): every command on
    /// the wire has a number of its own.
    pub fn number_commands_from(&mut self, seq: u64) {
        self.commands = seq;
    }

    /// The control law (for tuning and replay).
    pub fn law(&self) -> &ControlLaw {
        &self.law
    }

    /// Mutable access to the control law (tuning applies gains at a cycle boundary).
    pub fn law_mut(&mut self) -> &mut ControlLaw {
        &mut self.law
    }

    /// The saturation level in force, N·m.
    pub fn saturation(&self) -> [f64; 2] {
        self.saturation
    }

    /// Lowers (or restores up to the configured maximum) the saturation level. Returns
    /// false, changing nothing, if any entry is not finite, not positive, or above the
    /// configured maximum.
    pub fn set_saturation(&mut self, limit: [f64; 2]) -> bool {
        let ok = (0..2)
            .all(|i| limit[i].is_finite() && limit[i] > 0.0 && limit[i] <= self.max_saturation[i]);
        if ok {
            self.saturation = limit;
            // A cycle without a fresh frame holds the last torque: it must not hold one
            // above the limit now in force.
            for (t, l) in self.last_applied.iter_mut().zip(limit) {
                *t = t.clamp(-l, l);
            }
        }
        ok
    }

    /// The controller tick of the next cycle (the number of control periods since the
    /// loop's first deadline) and its read instant (realtime). Backward differences are
    /// taken over the ticks between two samples times T, the jump checks over at least the
    /// time between the two reads (docs/model.md §3.4); without it every cycle is one tick
    /// after the last.
    #[inline]
    pub fn set_tick(&mut self, tick: u64, read_ns: u64) {
        self.tick = Some((tick, read_ns));
    }

    /// Cycles run so far.
    pub fn cycles(&self) -> u64 {
        self.cycle
    }

    /// Sequence number the next command will carry.
    pub fn next_command_seq(&self) -> u64 {
        self.commands
    }

    /// Overruns counted so far.
    pub fn overruns(&self) -> u64 {
        self.overruns
    }

    /// Detail of the stop, if the last verdict was a stop.
    pub fn stop_detail(&self) -> StopDetail {
        self.detail
    }

    /// Counts one deadline overrun; returns a stop verdict if the policy says so.
    pub fn note_overrun(&mut self) -> Verdict {
        self.overruns += 1;
        if self.safety.overrun_policy == OverrunPolicy::SafeStop
            && self.overruns > self.safety.max_overruns
        {
            self.detail = StopDetail::Overruns(self.overruns);
            Verdict::Stop(ControllerStatus::Overruns)
        } else {
            Verdict::Continue
        }
    }

    /// Runs one cycle on `frame` (the newest frame available, possibly the same as last
    /// cycle's). Fills `command` and `tel` completely except the timing fields
    /// (`header.stamp_ns`, `read_ns`, `deadline_ns`, `wake_lateness_ns`, `compute_ns`,
    /// `sample_age_ns`), which belong to the loop.
    pub fn run(
        &mut self,
        frame: &SensorFrame,
        command: &mut Command,
        tel: &mut ControllerTelemetry,
    ) -> Verdict {
        let verdict = if self.end_cycle.is_some_and(|n| self.cycle >= n) {
            Verdict::Stop(ControllerStatus::Finished)
        } else {
            match self.freshness.observe(frame.header.seq) {
                Seen::Fresh => self.fresh_cycle(frame),
                // Hold: no new sample, so no new information; keep the last command.
                Seen::Held(_) => Verdict::Continue,
                Seen::Stale(n) => {
                    self.detail = StopDetail::Stale(n);
                    Verdict::Stop(ControllerStatus::StaleSensor)
                }
            }
        };
        self.fill(frame, verdict, command, tel);
        self.cycle += 1;
        verdict
    }

    fn fresh_cycle(&mut self, frame: &SensorFrame) -> Verdict {
        // The end of the run; a latched amplifier fault after we have been driving means
        // the hardware has stopped us: stop too, and say so.
        if let Some(s) = frame_stop(frame, self.commands > 0) {
            if s == ControllerStatus::AmplifierFault {
                self.detail = StopDetail::Amplifier(frame.amp_status);
            }
            return Verdict::Stop(s);
        }
        let m = match self.tick {
            Some((t, read_ns)) => self.meas.update_at(frame, t, read_ns),
            None => self.meas.update(frame),
        };
        let m = match m {
            Ok(m) => m,
            Err(e) => {
                self.detail = StopDetail::Input(e);
                return Verdict::Stop(ControllerStatus::InvalidInput);
            }
        };
        // The sanity rules' clock is the instant the registers were read (a realtime
        // board latches then): on a loaded box that is up to milliseconds after the
        // tick, and positions stamped with the tick instead make the mass seem to
        // accelerate (hundreds of newtons of implied force, a false cross-check stop).
        // Lockstep reads are on the tick.
        let t_s = match self.tick {
            Some((_, read_ns)) if read_ns != 0 => read_ns as f64 * 1e-9,
            Some((t, _)) => t as f64 * self.meas.period_s(),
            None => self.cycle as f64 * self.meas.period_s(),
        };
        if let Err(e) = self.sanity.check(frame, &m, t_s, self.commands > 0) {
            self.detail = StopDetail::Input(e);
            let status = match e {
                InputFault::SensorMismatch { .. } => ControllerStatus::SensorMismatch,
                _ => ControllerStatus::InvalidInput,
            };
            return Verdict::Stop(status);
        }
        let out = self.law.step(&m);
        if !(out.tau[0].is_finite() && out.tau[1].is_finite()) {
            self.detail = StopDetail::Output(out.tau);
            self.last_output = out;
            return Verdict::Stop(ControllerStatus::InvalidOutput);
        }
        let (applied, _limited) = saturate(out.tau, self.saturation);
        self.last_output = out;
        self.last_applied = applied;
        self.last_meas = m;
        Verdict::Continue
    }

    fn fill(
        &mut self,
        frame: &SensorFrame,
        verdict: Verdict,
        c: &mut Command,
        t: &mut ControllerTelemetry,
    ) {
        let status = match verdict {
            Verdict::Continue => ControllerStatus::Running,
            Verdict::Stop(s) => s,
        };
        let stopping = matches!(verdict, Verdict::Stop(_));
        if stopping {
            self.last_applied = [0.0; 2];
        }
        c.header.seq = self.commands;
        c.sensor_seq = frame.header.seq;
        c.sensor_sample_ns = frame.sample_ns;
        c.torque = self.last_applied;
        c.enable = u32::from(!stopping);
        c.flags = if stopping { cmd::FINAL } else { 0 };
        self.commands += 1;

        let o = &self.last_output;
        let m = &self.last_meas;
        t.header.seq = self.cycle;
        t.sensor_seq = frame.header.seq;
        t.sensor_sample_ns = frame.sample_ns;
        t.read_flags = u32::from(frame.read_flags);
        t.overruns = self.overruns;
        t.status = status as u32;
        t.law = self.law.kind().code();
        t.q = m.q;
        t.qdot = m.qdot;
        t.xm = m.xm;
        t.xmdot = m.xmdot;
        t.em = o.em;
        let a = o.adaptation.unwrap_or(self.not_adapted);
        t.ef = a.ef;
        t.ef_dot = a.ef_dot;
        t.eta_m = a.eta_m;
        t.xrd1 = o.xrd1;
        t.xrd1_dot = o.xrd1_dot;
        t.xr = o.xr;
        t.er = o.er;
        t.rr = o.rr;
        t.theta_dk = a.theta_dk;
        t.theta_r = a.theta_r;
        t.contact = o.contact;
        t.force = o.force;
        t.tau_computed = o.tau;
        t.tau_applied = self.last_applied;
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use msr_shared::Scenario;
    use msr_shared::encoding::{angle_to_counts, position_to_lvdt};
    use msr_shared::wire::{amp, board};

    fn frame(seq: u64, q: [f64; 2], xm: f64, period_ns: u64) -> SensorFrame {
        SensorFrame {
            header: msr_shared::wire::Header { seq, stamp_ns: seq },
            sample_ns: seq,
            plant_time_ns: seq * period_ns,
            resolver_counts: [angle_to_counts(q[0]), angle_to_counts(q[1])],
            amp_status: [amp::ENABLED; 2],
            board_flags: board::LOCKSTEP,
            lvdt_code: position_to_lvdt(xm),
            read_flags: 0,
        }
    }

    /// In realtime the registers are latched when read, which on a loaded box is up to
    /// milliseconds after the tick: the sanity rules must time the samples by the read
    /// instant. A mass coasting at 0.3 m/s well ahead of a still arm, read later and later
    /// (15 µs × k² after tick k: 1.5 ms by cycle 10), implies no force when the samples
    /// carry their read instants; stamped with the ticks it seems pushed by ~70 N with the
    /// tip nowhere near it, and the cross-check stops the run (as 5 of 48 healthy loaded
    /// realtime runs did, on a jittered impact).
    #[test]
    fn late_reads_are_timed_by_their_read_instant() {
        let sc = Scenario::builtin("paper").unwrap();
        let period = sc.timing.control_period_s;
        let period_ns = msr_shared::clock::secs_to_ns(period);
        let q = [2.3672822837163388, -1.9];
        let x0 = sc.controller.x0;
        let t0_ns: u64 = 1_000_000_000;
        let run = |stamp_reads: bool| {
            let mut e = CycleEngine::new(&sc.controller, period);
            let (mut c, mut t) = (Command::default(), ControllerTelemetry::default());
            for k in 0..12u64 {
                let read_ns = t0_ns + k * period_ns + 15_000 * k * k;
                let xm = x0 + 0.3 * (read_ns - t0_ns) as f64 * 1e-9;
                e.set_tick(k, if stamp_reads { read_ns } else { 0 });
                let mut f = frame(k, q, xm, period_ns);
                f.board_flags = 0;
                let v = e.run(&f, &mut c, &mut t);
                if v != Verdict::Continue {
                    return Err((k, v, t.status));
                }
            }
            Ok(())
        };
        assert_eq!(
            run(true),
            Ok(()),
            "a coasting mass read late stopped the run"
        );
        // The control: the same samples stamped with their ticks look like a push.
        let Err((_, _, status)) = run(false) else {
            panic!("tick-stamped late reads passed: the test shows nothing");
        };
        assert_eq!(status, ControllerStatus::SensorMismatch as u32);
    }

    /// Lowering the torque limit takes effect at once, also on a cycle that holds the last
    /// command because no fresh frame came (seen in a loaded realtime run: the held torque
    /// still had the old limit).
    #[test]
    fn a_lowered_limit_also_caps_a_held_command() {
        let sc = Scenario::builtin("paper").unwrap();
        let period = sc.timing.control_period_s;
        let period_ns = msr_shared::clock::secs_to_ns(period);
        let mut e = CycleEngine::new(&sc.controller, period);
        let (mut c, mut t) = (Command::default(), ControllerTelemetry::default());
        // The paper's start: far from the set point, so the law saturates at once.
        let q0 = [2.3672822837163388, -1.9];
        for k in 0..3 {
            let q = [q0[0] + 1e-4 * k as f64, q0[1]];
            assert_eq!(
                e.run(&frame(k, q, 0.2, period_ns), &mut c, &mut t),
                Verdict::Continue
            );
        }
        let limit = sc.controller.saturation_nm();
        assert!(
            c.torque[0].abs() > 0.5 * limit[0],
            "saturated start: {:?}",
            c.torque
        );
        let lower = [0.25 * limit[0], 0.25 * limit[1]];
        assert!(e.set_saturation(lower));
        // The same frame again: a held cycle.
        let q = [q0[0] + 2e-4, q0[1]];
        assert_eq!(
            e.run(&frame(2, q, 0.2, period_ns), &mut c, &mut t),
            Verdict::Continue
        );
        for i in 0..2 {
            assert!(
                c.torque[i].abs() <= lower[i],
                "held {:?} above {lower:?}",
                c.torque
            );
            assert_eq!(t.tau_applied[i], c.torque[i]);
        }
    }
}
