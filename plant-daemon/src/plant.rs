//! The emulated test bed as one pure struct: the model, its state, the I/O board and the
//! fault layer's register taps. It has no clock and no IO; the daemon's loops feed it commands
//! and instants and publish what it latches, so a whole closed loop also runs in a unit
//! test.
//!
//! # Time
//!
//! Plant time is kept in whole nanoseconds. The RK4 substeps lie on a fixed grid (`i·h`),
//! and the torque is held between two commands, so the state at any instant after the
//! last command is fixed: the plant can integrate ahead of the wall clock without
//! guessing. A command acts at an instant of its own (its send instant plus the
//! configured amplifier delay, [`Plant::receive_at`]), and the substep it falls in is
//! split there: integrated with the old torque up to that instant and with the new one
//! from it. A watchdog trip splits the substep at its deadline the same way. With every
//! command acting on a grid instant (lockstep, ideal timing), nothing is split and the
//! plant integrates exactly docs/model.md §3's substeps.
//!
//! [`ahead`]: the look-ahead that writes the registers a real board would latch at the
//! read instants of a window, so the controller can read the sample of the instant it
//! reads; [`sim`]: what it and the committed plant integrate.

pub mod ahead;
mod sim;

pub use ahead::LookAhead;
pub use sim::MAX_PENDING;

use crate::devices::{CommandRegisters, IoBoard, SensorRegisters};
use crate::model::{ModelError, PlantModel, State};
use crate::seam::{Link, NoFaults, RegisterTaps};
use msr_shared::clock::secs_to_ns;
use msr_shared::config::Scenario;
use msr_shared::kinematics::tip_position;
use msr_shared::wire::{Command, Header, PlantTruth, SensorFrame};
use sim::{CommandStamps, Cursor, InFlight, Motion, Pending, Steps};

/// The committed plant: its motion and the commands in flight.
#[derive(Debug, Clone)]
struct Sim {
    m: Motion,
    q: InFlight,
}

/// The plant: model, state, I/O board and fault layer `F` (see [`crate::seam`]; the plant
/// itself calls only its [`RegisterTaps`]).
#[derive(Debug, Clone)]
pub struct Plant<F: RegisterTaps = NoFaults> {
    model: PlantModel,
    st: Steps,
    sim: Sim,
    faults: F,
    /// Counts every change of the committed plant or of its taps: a look-ahead holds while
    /// it is the count it began with.
    epoch: u64,
    amp_delay_ns: u64,
    commands_received: u64,
    late_commands: u64,
    last_regs: SensorRegisters,
    /// The initial state and board, for [`Plant::reset`].
    initial: (State, IoBoard),
    /// The scenario's named states (`[states.NAME]`), in name order, for
    /// [`Plant::reset_to`].
    named: Vec<State>,
}

impl Plant<NoFaults> {
    /// The plant of `scenario` at its initial state, without fault injection.
    pub fn new(scenario: &Scenario) -> Result<Self, ModelError> {
        Self::with_faults(scenario, NoFaults)
    }
}

impl<F: RegisterTaps> Plant<F> {
    /// The plant of `scenario` at its initial state, with fault layer `faults`.
    pub fn with_faults(scenario: &Scenario, faults: F) -> Result<Self, ModelError> {
        let model = PlantModel::from_config(&scenario.plant);
        let x = model.initial_state()?;
        let h_ns = secs_to_ns(scenario.timing.substep_s).max(1);
        let board = IoBoard::new(&scenario.devices, scenario.timing.substep_s);
        let named = scenario
            .states
            .iter()
            .map(|(name, st)| st.resolve(name, &scenario.plant))
            .collect::<Result<Vec<_>, _>>()?;
        Ok(Self {
            initial: (x, board.clone()),
            named,
            model,
            st: Steps {
                h_ns,
                h: scenario.timing.substep_s,
                t0_mono: 0,
            },
            sim: Sim {
                m: Motion {
                    x,
                    t_ns: 0,
                    pieces: 0,
                    board,
                    tau_applied: [0.0; 2],
                    cmd: CommandStamps::default(),
                    trip_ns: None,
                },
                q: InFlight::new(),
            },
            faults,
            epoch: 0,
            amp_delay_ns: secs_to_ns(scenario.devices.amp_delay_s),
            commands_received: 0,
            late_commands: 0,
            last_regs: SensorRegisters::default(),
        })
    }

    /// Sets the CLOCK_MONOTONIC instant of plant time 0 (realtime: the loop's start), so
    /// that `command_applied_ns` in [`PlantTruth`] is on the system clock.
    pub fn set_clock_origin(&mut self, t0_mono_ns: u64) {
        self.changed();
        self.st.t0_mono = t0_mono_ns;
    }

    /// Something a look-ahead depends on changed (see [`LookAhead::holds`]).
    #[inline]
    fn changed(&mut self) {
        self.epoch = self.epoch.wrapping_add(1);
    }

    /// Takes one command written at plant time `send_ns` and received at
    /// `received_mono_ns` (CLOCK_MONOTONIC). It goes through the taps at once and acts at
    /// `send_ns` + the amplifier delay. A command written before the instant the plant has
    /// already integrated to (it came too late: a controller overrun, or a stall of the
    /// plant) cannot change the past: it acts at the plant's present instant instead, plus
    /// the delay, and is counted in [`Plant::late_commands`]. Returns whether it was late.
    /// So a command never acts before it was sent.
    pub fn receive_at(&mut self, command: &Command, send_ns: u64, received_mono_ns: u64) -> bool {
        let mut regs = CommandRegisters {
            torque: command.torque,
            enable: command.enable != 0,
            flags: command.flags,
        };
        self.changed();
        self.faults.command(received_mono_ns, &mut regs);
        self.commands_received += 1;
        let late = send_ns < self.sim.m.t_ns;
        if late {
            self.late_commands += 1;
        }
        let mut act_ns = send_ns.max(self.sim.m.t_ns) + self.amp_delay_ns;
        // Commands act in the order they were written.
        if let Some(last) = self.sim.q.last() {
            act_ns = act_ns.max(last.act_ns);
        }
        let p = Pending {
            regs,
            act_ns,
            stamps: CommandStamps {
                seq: command.header.seq,
                sample_ns: command.sensor_sample_ns,
                sent_ns: command.header.stamp_ns,
                received_ns: received_mono_ns,
                applied_ns: 0,
            },
        };
        let (st, model) = (self.st, self.model);
        if self.sim.q.len() == MAX_PENDING {
            // Full (a delay of more than MAX_PENDING periods): the oldest acts now.
            let now = self.sim.m.t_ns;
            if let Some(oldest) = self.sim.q.front_mut() {
                oldest.act_ns = now;
            }
            self.late_commands += 1;
            self.sim
                .m
                .run_to(&mut self.sim.q, &model, &st, &mut self.faults, now);
        }
        self.sim.q.push(p);
        // A command that acts now takes effect at once (it is visible in the next truth).
        self.sim.m.events(&mut self.sim.q, &st);
        late
    }

    /// Takes one command received at `received_mono_ns`, acting at the present plant
    /// instant (lockstep with ideal timing: the command of tick k acts at tick k).
    pub fn receive(&mut self, command: &Command, received_mono_ns: u64) {
        let now = self.sim.m.t_ns;
        self.receive_at(command, now, received_mono_ns);
    }

    /// Integrates to plant time `target_ns` (whole substeps, split where a command or a
    /// watchdog trip falls). Nothing happens if the plant is there already.
    #[inline]
    pub fn advance_to(&mut self, target_ns: u64) {
        self.changed();
        let (st, model) = (self.st, self.model);
        self.sim
            .m
            .run_to(&mut self.sim.q, &model, &st, &mut self.faults, target_ns);
    }

    /// Integrates `n` whole substeps from the present instant.
    #[inline]
    pub fn advance(&mut self, n: u64) {
        let target = self.sim.m.t_ns + n * self.st.h_ns;
        self.advance_to(target);
    }

    /// The plant time of a watchdog trip the plant integrated through since the last
    /// call, ns (the daemon reports it as an event).
    pub fn take_watchdog_trip(&mut self) -> Option<u64> {
        self.sim.m.trip_ns.take()
    }

    /// The plant-time instant the watchdog trips unless a command comes first.
    pub fn watchdog_deadline_ns(&self) -> Option<u64> {
        self.sim.m.board.watchdog().deadline_ns()
    }

    /// Trips the watchdog now (lockstep: the frame's command never came); true if it was
    /// not tripped before. From then on the amplifiers deliver 0.
    pub fn trip_watchdog(&mut self) -> bool {
        self.changed();
        self.sim.m.tau_applied = [0.0; 2];
        self.sim.m.board.trip_watchdog()
    }

    /// Returns the plant to its initial state at the present plant instant (`msr-hil
    /// reset` of a standing daemon): the robot and mass at rest where the scenario starts
    /// them, the board as at start-up (amplifiers disabled, latches and watchdog cleared,
    /// the LVDT noise generator at its seed), no command in flight or in force. Plant
    /// time and the counters go on. Allocation-free (plain copies).
    pub fn reset(&mut self) {
        self.reset_to(None);
    }

    /// [`Plant::reset`] to named state `state` (its index in the scenario's
    /// `[states.NAME]`, in name order; `None` or an index past them: the initial state)
    /// instead of the initial state: the robot and mass exactly at its q, q̇, xm, ẋm.
    pub fn reset_to(&mut self, state: Option<usize>) {
        self.changed();
        let m = &mut self.sim.m;
        m.x = state
            .and_then(|i| self.named.get(i).copied())
            .unwrap_or(self.initial.0);
        m.board = self.initial.1.clone();
        m.tau_applied = [0.0; 2];
        m.cmd = CommandStamps::default();
        m.trip_ns = None;
        self.sim.q.clear();
    }

    /// Whether an amplifier is enabled (driving torque).
    pub fn amplifier_enabled(&self) -> bool {
        self.sim.m.board.amplifiers().iter().any(|a| a.is_enabled())
    }

    /// Disables both amplifiers (shutdown); the torque drops to 0 at once, and commands
    /// still in flight are dropped.
    pub fn disable_amplifiers(&mut self) {
        self.changed();
        self.sim.m.board.disable_amplifiers();
        self.sim.q.clear();
        self.sim.m.tau_applied = [0.0; 2];
    }

    /// The taps' once-per-tick look at the amplifiers (after
    /// [`crate::seam::Scheduler::tick`]).
    pub fn tap_amplifiers(&mut self) {
        self.changed();
        let t = self.time_s();
        self.faults.amplifiers(t, self.sim.m.board.amplifiers_mut());
    }

    /// Latches the sensor registers from the current state, through the taps, and returns
    /// the frame (`header.stamp_ns` is left 0 for the publisher to set at send).
    /// `extra_flags` are the daemon's board flags (LOCKSTEP, END_OF_RUN).
    pub fn sensor_frame(&mut self, seq: u64, sample_ns: u64, extra_flags: u32) -> SensorFrame {
        self.changed();
        let t = self.time_s();
        self.sim.m.board.begin_sample();
        self.faults.begin_sample();
        let mut regs = self.sim.m.board.latch(&self.sim.m.x, extra_flags);
        self.faults.sensors(t, &mut regs);
        self.last_regs = regs;
        SensorFrame {
            header: Header { seq, stamp_ns: 0 },
            sample_ns,
            plant_time_ns: self.time_ns(),
            resolver_counts: regs.resolver_counts,
            amp_status: regs.amp_status,
            board_flags: regs.board_flags,
            lvdt_code: regs.lvdt_code,
            read_flags: 0,
        }
    }

    /// A new sensor sample for a register window ([`Plant::look_ahead`]; one per
    /// window): draws the LVDT noise and advances the taps' per-sample state.
    pub fn begin_sample(&mut self) {
        self.changed();
        self.sim.m.board.begin_sample();
        self.faults.begin_sample();
    }

    /// The true state at plant instant `t_ns` (not before the present one: clamped) as a
    /// truth sample with `seq`, from a copy of the plant's motion integrated ahead exactly
    /// (RK4 pieces, not interpolated). The committed plant does not move.
    pub fn truth_at(&mut self, t_ns: u64, seq: u64) -> PlantTruth {
        let (st, model) = (self.st, self.model);
        if t_ns <= self.sim.m.t_ns {
            return self.truth(seq);
        }
        let mut m = self.sim.m.clone();
        let mut due = Cursor {
            queue: &self.sim.q,
            at: 0,
        };
        m.run_to(&mut due, &model, &st, &mut self.faults, t_ns);
        self.truth_of(&m, seq)
    }

    /// The true state for the recorder, with `seq` of the frame latched at the same tick
    /// (`header.stamp_ns` left 0). Status and flags are the true amplifier status and the
    /// flags of the last latched frame. `tau_applied` is the torque delivered over the last
    /// piece (0 once the amplifiers are off); `command_applied_ns` is 0 while the command
    /// in force has not acted yet.
    pub fn truth(&self, seq: u64) -> PlantTruth {
        self.truth_of(&self.sim.m, seq)
    }

    fn truth_of(&self, sim: &Motion, seq: u64) -> PlantTruth {
        let s = &sim.x;
        let c = self.model.contact(s);
        let amps = sim.board.amplifiers();
        let enabled = sim.board.enabled();
        let tau_applied = [
            if enabled[0] { sim.tau_applied[0] } else { 0.0 },
            if enabled[1] { sim.tau_applied[1] } else { 0.0 },
        ];
        PlantTruth {
            header: Header { seq, stamp_ns: 0 },
            time_s: sim.t_ns as f64 * 1e-9,
            substeps: sim.pieces,
            q: [s[0], s[1]],
            qdot: [s[2], s[3]],
            xm: s[4],
            xmdot: s[5],
            xr: tip_position([s[0], s[1]], self.model.l1, self.model.l2),
            contact_force: c.force,
            penetration: c.penetration,
            energy: self.model.energy(s),
            tau_commanded: [amps[0].commanded_nm(), amps[1].commanded_nm()],
            tau_applied,
            amp_status: [amps[0].status(), amps[1].status()],
            board_flags: self.last_regs.board_flags | sim.board.board_flags(),
            reserved: 0,
            active_faults: self.faults.active_faults(),
            command_seq: sim.cmd.seq,
            command_sample_ns: sim.cmd.sample_ns,
            command_applied_ns: sim.cmd.applied_ns,
            command_received_ns: sim.cmd.received_ns,
            command_sent_ns: sim.cmd.sent_ns,
            commands_received: self.commands_received,
            theta_dk: self.model.ks / self.model.ki,
        }
    }

    /// The model.
    pub fn model(&self) -> &PlantModel {
        &self.model
    }

    /// The current state.
    pub fn state(&self) -> &State {
        &self.sim.m.x
    }

    /// The I/O board.
    pub fn board(&self) -> &IoBoard {
        &self.sim.m.board
    }

    /// The fault layer.
    pub fn faults(&self) -> &F {
        &self.faults
    }

    /// The fault layer, mutably (the daemon drives its scheduler). Counts as a change of
    /// the plant (a look-ahead begun before no longer holds): use [`Plant::link`] for the
    /// link.
    pub fn faults_mut(&mut self) -> &mut F {
        self.changed();
        &mut self.faults
    }

    /// The fault layer's link (what travels does not change the plant).
    pub fn link(&mut self) -> &mut dyn Link
    where
        F: Link,
    {
        &mut self.faults
    }

    /// Integration pieces so far: whole substeps, plus one more for each split.
    pub fn substeps(&self) -> u64 {
        self.sim.m.pieces
    }

    /// The substep length h, s.
    pub fn substep_s(&self) -> f64 {
        self.st.h
    }

    /// The substep length h, ns.
    pub fn substep_ns(&self) -> u64 {
        self.st.h_ns
    }

    /// Plant time, s.
    pub fn time_s(&self) -> f64 {
        self.sim.m.t_ns as f64 * 1e-9
    }

    /// Plant time, ns.
    pub fn time_ns(&self) -> u64 {
        self.sim.m.t_ns
    }

    /// Commands received so far.
    pub fn commands_received(&self) -> u64 {
        self.commands_received
    }

    /// Commands that came after the plant had integrated past their send instant (they
    /// acted at the plant's present instant instead).
    pub fn late_commands(&self) -> u64 {
        self.late_commands
    }

    /// Commands received but not acting yet (amplifier delay).
    pub fn pending_commands(&self) -> usize {
        self.sim.q.len()
    }
}

#[cfg(test)]
mod reference;
#[cfg(test)]
mod tests;
