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
//! [`Plant::fill_window`] integrates a copy of the plant ahead and writes the registers a
//! real board would latch at each read instant of a window (cubic Hermite interpolation
//! of the positions between pieces, from the exact states and velocities at their ends),
//! so the controller can read the sample of the instant it reads.

use crate::devices::{CommandRegisters, IoBoard, SensorRegisters};
use crate::model::{ModelError, PlantModel, State};
use crate::seam::{NoFaults, RegisterTaps};
use msr_shared::clock::secs_to_ns;
use msr_shared::config::Scenario;
use msr_shared::kinematics::tip_position;
use msr_shared::wire::{Command, Header, PlantTruth, RegisterEntry, SensorFrame};

/// Commands written but not yet acting (an amplifier delay longer than a control period
/// keeps several in flight). One more is applied at once, counted in
/// [`Plant::late_commands`].
pub const MAX_PENDING: usize = 128;

/// The command in force and its stamps, for [`PlantTruth`].
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
struct CommandStamps {
    seq: u64,
    sample_ns: u64,
    sent_ns: u64,
    received_ns: u64,
    applied_ns: u64,
}

impl Default for CommandStamps {
    fn default() -> Self {
        Self {
            seq: u64::MAX,
            sample_ns: 0,
            sent_ns: 0,
            received_ns: 0,
            applied_ns: 0,
        }
    }
}

/// A command through the taps, waiting for its instant.
#[derive(Debug, Clone, Copy, Default)]
struct Pending {
    regs: CommandRegisters,
    /// Plant time it acts, ns.
    act_ns: u64,
    stamps: CommandStamps,
}

/// What can change as plant time passes: the state and the board, the commands in
/// flight and the stamps of the one in force. The plant integrates a copy of it to look
/// ahead; it holds no heap memory, so the copy is cheap and allocation-free.
#[derive(Debug, Clone)]
struct Sim {
    x: State,
    t_ns: u64,
    pieces: u64,
    board: IoBoard,
    pending: [Pending; MAX_PENDING],
    n_pending: usize,
    tau_applied: [f64; 2],
    cmd: CommandStamps,
    /// Plant time of a watchdog trip not yet reported, ns.
    trip_ns: Option<u64>,
}

/// Integration constants.
#[derive(Debug, Clone, Copy)]
struct Steps {
    h_ns: u64,
    h: f64,
    /// CLOCK_MONOTONIC of plant time 0, ns (for the stamps in [`PlantTruth`]).
    t0_mono: u64,
}

impl Sim {
    /// Applies what is due at the current instant: commands whose instant has come, and a
    /// watchdog whose deadline has come.
    #[inline]
    fn events(&mut self, st: &Steps) {
        while self.n_pending > 0 && self.pending[0].act_ns <= self.t_ns {
            let p = self.pending[0];
            self.pending.copy_within(1..self.n_pending, 0);
            self.n_pending -= 1;
            self.board.write_command(&p.regs, p.act_ns);
            self.cmd = p.stamps;
            self.cmd.applied_ns = st.t0_mono + p.act_ns;
        }
        if let Some(d) = self.board.watchdog().deadline_ns()
            && d <= self.t_ns
        {
            self.board.trip_watchdog();
            self.trip_ns = Some(d);
            self.tau_applied = [0.0; 2];
        }
    }

    /// The next instant something changes after `t_ns`: a command or a watchdog trip.
    #[inline]
    fn next_event_ns(&self) -> u64 {
        let mut t = u64::MAX;
        if self.n_pending > 0 {
            t = self.pending[0].act_ns;
        }
        if let Some(d) = self.board.watchdog().deadline_ns() {
            t = t.min(d);
        }
        t
    }

    /// Integrates one piece: to the next grid instant, event or `target_ns`, whichever is
    /// first. Returns the torque held over it.
    #[inline]
    fn piece<H: RegisterTaps>(
        &mut self,
        model: &PlantModel,
        st: &Steps,
        taps: &mut H,
        target_ns: u64,
    ) -> [f64; 2] {
        let grid_next = (self.t_ns / st.h_ns + 1) * st.h_ns;
        let next = grid_next
            .min(target_ns)
            .min(self.next_event_ns().max(self.t_ns + 1));
        let full = next - self.t_ns == st.h_ns;
        let dt = if full {
            st.h
        } else {
            (next - self.t_ns) as f64 * 1e-9
        };
        let mut tau = self.board.torque_piece(dt, full);
        taps.torque(self.t_ns as f64 * 1e-9, self.board.enabled(), &mut tau);
        self.tau_applied = tau;
        self.x = model.rk4_step(&self.x, tau, dt);
        self.t_ns = next;
        self.pieces += 1;
        tau
    }

    /// Integrates to `target_ns` (no-op if it is not ahead), applying the events due on
    /// the way, and those due at `target_ns` itself.
    #[inline]
    fn run_to<H: RegisterTaps>(
        &mut self,
        model: &PlantModel,
        st: &Steps,
        taps: &mut H,
        target_ns: u64,
    ) {
        self.events(st);
        while self.t_ns < target_ns {
            self.piece(model, st, taps, target_ns);
            self.events(st);
        }
    }
}

/// The plant: model, state, I/O board and fault layer `F` (see [`crate::seam`]; the plant
/// itself calls only its [`RegisterTaps`]).
#[derive(Debug, Clone)]
pub struct Plant<F: RegisterTaps = NoFaults> {
    model: PlantModel,
    st: Steps,
    sim: Sim,
    faults: F,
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
                x,
                t_ns: 0,
                pieces: 0,
                board,
                pending: [Pending::default(); MAX_PENDING],
                n_pending: 0,
                tau_applied: [0.0; 2],
                cmd: CommandStamps::default(),
                trip_ns: None,
            },
            faults,
            amp_delay_ns: secs_to_ns(scenario.devices.amp_delay_s),
            commands_received: 0,
            late_commands: 0,
            last_regs: SensorRegisters::default(),
        })
    }

    /// Sets the CLOCK_MONOTONIC instant of plant time 0 (realtime: the loop's start), so
    /// that `command_applied_ns` in [`PlantTruth`] is on the system clock.
    pub fn set_clock_origin(&mut self, t0_mono_ns: u64) {
        self.st.t0_mono = t0_mono_ns;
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
        self.faults.command(received_mono_ns, &mut regs);
        self.commands_received += 1;
        let late = send_ns < self.sim.t_ns;
        if late {
            self.late_commands += 1;
        }
        let mut act_ns = send_ns.max(self.sim.t_ns) + self.amp_delay_ns;
        // Commands act in the order they were written.
        if self.sim.n_pending > 0 {
            act_ns = act_ns.max(self.sim.pending[self.sim.n_pending - 1].act_ns);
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
        if self.sim.n_pending == MAX_PENDING {
            // Full (a delay of more than MAX_PENDING periods): the oldest acts now.
            let now = self.sim.t_ns;
            self.sim.pending[0].act_ns = now;
            self.late_commands += 1;
            let (st, model) = (self.st, self.model);
            self.sim.run_to(&model, &st, &mut self.faults, now);
        }
        self.sim.pending[self.sim.n_pending] = p;
        self.sim.n_pending += 1;
        // A command that acts now takes effect at once (it is visible in the next truth).
        let (st, model) = (self.st, self.model);
        self.sim.events(&st);
        let _ = model;
        late
    }

    /// Takes one command received at `received_mono_ns`, acting at the present plant
    /// instant (lockstep with ideal timing: the command of tick k acts at tick k).
    pub fn receive(&mut self, command: &Command, received_mono_ns: u64) {
        let now = self.sim.t_ns;
        self.receive_at(command, now, received_mono_ns);
    }

    /// Integrates to plant time `target_ns` (whole substeps, split where a command or a
    /// watchdog trip falls). Nothing happens if the plant is there already.
    #[inline]
    pub fn advance_to(&mut self, target_ns: u64) {
        let (st, model) = (self.st, self.model);
        self.sim.run_to(&model, &st, &mut self.faults, target_ns);
    }

    /// Integrates `n` whole substeps from the present instant.
    #[inline]
    pub fn advance(&mut self, n: u64) {
        let target = self.sim.t_ns + n * self.st.h_ns;
        self.advance_to(target);
    }

    /// The plant time of a watchdog trip the plant integrated through since the last
    /// call, ns (the daemon reports it as an event).
    pub fn take_watchdog_trip(&mut self) -> Option<u64> {
        self.sim.trip_ns.take()
    }

    /// The plant-time instant the watchdog trips unless a command comes first.
    pub fn watchdog_deadline_ns(&self) -> Option<u64> {
        self.sim.board.watchdog().deadline_ns()
    }

    /// Trips the watchdog now (lockstep: the frame's command never came); true if it was
    /// not tripped before. From then on the amplifiers deliver 0.
    pub fn trip_watchdog(&mut self) -> bool {
        self.sim.tau_applied = [0.0; 2];
        self.sim.board.trip_watchdog()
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
        self.sim.x = state
            .and_then(|i| self.named.get(i).copied())
            .unwrap_or(self.initial.0);
        self.sim.board = self.initial.1.clone();
        self.sim.n_pending = 0;
        self.sim.tau_applied = [0.0; 2];
        self.sim.cmd = CommandStamps::default();
        self.sim.trip_ns = None;
    }

    /// Whether an amplifier is enabled (driving torque).
    pub fn amplifier_enabled(&self) -> bool {
        self.sim.board.amplifiers().iter().any(|a| a.is_enabled())
    }

    /// Disables both amplifiers (shutdown); the torque drops to 0 at once, and commands
    /// still in flight are dropped.
    pub fn disable_amplifiers(&mut self) {
        self.sim.board.disable_amplifiers();
        self.sim.n_pending = 0;
        self.sim.tau_applied = [0.0; 2];
    }

    /// The taps' once-per-tick look at the amplifiers (after
    /// [`crate::seam::Scheduler::tick`]).
    pub fn tap_amplifiers(&mut self) {
        let t = self.time_s();
        self.faults.amplifiers(t, self.sim.board.amplifiers_mut());
    }

    /// Latches the sensor registers from the current state, through the taps, and returns
    /// the frame (`header.stamp_ns` is left 0 for the publisher to set at send).
    /// `extra_flags` are the daemon's board flags (LOCKSTEP, END_OF_RUN).
    pub fn sensor_frame(&mut self, seq: u64, sample_ns: u64, extra_flags: u32) -> SensorFrame {
        let t = self.time_s();
        self.sim.board.begin_sample();
        self.faults.begin_sample();
        let mut regs = self.sim.board.latch(&self.sim.x, extra_flags);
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

    /// A new sensor sample for [`Plant::fill_window`] (one per window): draws the LVDT
    /// noise and advances the taps' per-sample state.
    pub fn begin_sample(&mut self) {
        self.sim.board.begin_sample();
        self.faults.begin_sample();
    }

    /// Writes the registers a board would latch at plant instants `start_ns + i·step_ns`
    /// into `out[i]`, integrating a copy of the plant ahead with the commands already
    /// received (the committed plant does not move). `extra_flags` are the daemon's board
    /// flags. Returns the true state at `start_ns` as a truth sample with `seq`.
    /// `start_ns` must not be before the present instant (it is clamped to it).
    ///
    /// The look-ahead runs on the substep grid from the present instant, whatever
    /// `start_ns` is, so the registers of an instant depend only on the committed plant and
    /// that instant: a window of one entry at instant t (a re-simulation) gives the same
    /// registers as any window that holds t.
    pub fn fill_window(
        &mut self,
        start_ns: u64,
        step_ns: u64,
        out: &mut [RegisterEntry],
        extra_flags: u32,
        seq: u64,
    ) -> PlantTruth {
        let (st, model) = (self.st, self.model);
        let step_ns = step_ns.max(1);
        let start_ns = start_ns.max(self.sim.t_ns);
        let start_truth = self.truth_at(start_ns, seq);
        let mut sim = self.sim.clone();
        // To the last grid instant at or before the start (or stay at the present one).
        sim.run_to(&model, &st, &mut self.faults, start_ns / st.h_ns * st.h_ns);
        let n = out.len();
        let end = start_ns + n as u64 * step_ns;
        let mut i = 0;
        while i < n {
            // The piece from the current instant; every entry inside it is interpolated.
            let (t_a, x_a) = (sim.t_ns, sim.x);
            let board = sim.board.clone();
            if start_ns + i as u64 * step_ns == t_a {
                out[i] = self.entry(&board, [x_a[0], x_a[1]], x_a[4], t_a, extra_flags);
                i += 1;
                continue;
            }
            sim.piece(&model, &st, &mut self.faults, end);
            let (t_b, x_b) = (sim.t_ns, sim.x);
            let span = (t_b - t_a) as f64 * 1e-9;
            while i < n {
                let e = start_ns + i as u64 * step_ns;
                if e >= t_b {
                    break;
                }
                let s = (e - t_a) as f64 * 1e-9 / span;
                let q = [
                    hermite(x_a[0], x_a[2], x_b[0], x_b[2], s, span),
                    hermite(x_a[1], x_a[3], x_b[1], x_b[3], s, span),
                ];
                let xm = hermite(x_a[4], x_a[5], x_b[4], x_b[5], s, span);
                out[i] = self.entry(&board, q, xm, e, extra_flags);
                i += 1;
            }
            sim.events(&st);
        }
        start_truth
    }

    #[inline]
    fn entry(
        &mut self,
        board: &IoBoard,
        q: [f64; 2],
        xm: f64,
        t_ns: u64,
        extra_flags: u32,
    ) -> RegisterEntry {
        let mut regs = board.latch_positions(q, xm, extra_flags);
        self.faults.sensors(t_ns as f64 * 1e-9, &mut regs);
        RegisterEntry {
            resolver_counts: regs.resolver_counts,
            lvdt_code: regs.lvdt_code,
            amp_status: [regs.amp_status[0] as u8, regs.amp_status[1] as u8],
            board_flags: regs.board_flags,
        }
    }

    /// The true state at plant instant `t_ns` (not before the present one: clamped) as a
    /// truth sample with `seq`, from a copy of the plant integrated ahead exactly (RK4
    /// pieces, not interpolated). The committed plant does not move.
    pub fn truth_at(&mut self, t_ns: u64, seq: u64) -> PlantTruth {
        let (st, model) = (self.st, self.model);
        if t_ns <= self.sim.t_ns {
            return self.truth(seq);
        }
        let mut sim = self.sim.clone();
        sim.run_to(&model, &st, &mut self.faults, t_ns);
        self.truth_of(&sim, seq)
    }

    /// The true state for the recorder, with `seq` of the frame latched at the same tick
    /// (`header.stamp_ns` left 0). Status and flags are the true amplifier status and the
    /// flags of the last latched frame. `tau_applied` is the torque delivered over the last
    /// piece (0 once the amplifiers are off); `command_applied_ns` is 0 while the command
    /// in force has not acted yet.
    pub fn truth(&self, seq: u64) -> PlantTruth {
        self.truth_of(&self.sim, seq)
    }

    fn truth_of(&self, sim: &Sim, seq: u64) -> PlantTruth {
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
        &self.sim.x
    }

    /// The I/O board.
    pub fn board(&self) -> &IoBoard {
        &self.sim.board
    }

    /// The fault layer.
    pub fn faults(&self) -> &F {
        &self.faults
    }

    /// The fault layer, mutably (the daemon drives its scheduler and link).
    pub fn faults_mut(&mut self) -> &mut F {
        &mut self.faults
    }

    /// Integration pieces so far: whole substeps, plus one more for each split.
    pub fn substeps(&self) -> u64 {
        self.sim.pieces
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
        self.sim.t_ns as f64 * 1e-9
    }

    /// Plant time, ns.
    pub fn time_ns(&self) -> u64 {
        self.sim.t_ns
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
        self.sim.n_pending
    }
}

/// Cubic Hermite interpolation at fraction `s` of a piece of length `span` (s) between
/// positions `p0`, `p1` with velocities `v0`, `v1`.
#[inline]
fn hermite(p0: f64, v0: f64, p1: f64, v1: f64, s: f64, span: f64) -> f64 {
    let s2 = s * s;
    let s3 = s2 * s;
    let h00 = 2.0 * s3 - 3.0 * s2 + 1.0;
    let h10 = s3 - 2.0 * s2 + s;
    let h01 = -2.0 * s3 + 3.0 * s2;
    let h11 = s3 - s2;
    h00 * p0 + h10 * span * v0 + h01 * p1 + h11 * span * v1
}

#[cfg(test)]
mod tests;
