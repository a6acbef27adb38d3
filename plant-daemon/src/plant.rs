//! The emulated test bed as one pure struct: the model, its state, the I/O board and the
//! fault-injection hook. It has no clock and no IO; the daemon's loops feed it commands
//! and wall-clock stamps and publish what it latches, so a whole closed loop also runs in
//! a unit test.

use crate::devices::{CommandRegisters, IoBoard, NoFaults, RegisterHook, SensorRegisters};
use crate::model::{ModelError, PlantModel, State};
use msr_shared::config::Scenario;
use msr_shared::kinematics::tip_position;
use msr_shared::wire::{Command, Header, PlantTruth, SensorFrame};

/// The command in force and its stamps, for [`PlantTruth`].
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
struct CommandStamps {
    seq: u64,
    sample_ns: u64,
    sent_ns: u64,
    received_ns: u64,
    applied_ns: u64,
    /// Received but not yet integrated with.
    pending: bool,
}

impl Default for CommandStamps {
    fn default() -> Self {
        Self {
            seq: u64::MAX,
            sample_ns: 0,
            sent_ns: 0,
            received_ns: 0,
            applied_ns: 0,
            pending: false,
        }
    }
}

/// The plant: model, state, I/O board and hook `H` (see [`crate::devices`]).
#[derive(Debug, Clone)]
pub struct Plant<H: RegisterHook = NoFaults> {
    model: PlantModel,
    state: State,
    h: f64,
    substeps: u64,
    board: IoBoard,
    hook: H,
    tau_applied: [f64; 2],
    cmd: CommandStamps,
    commands_received: u64,
    last_regs: SensorRegisters,
}

impl Plant<NoFaults> {
    /// The plant of `scenario` at its initial state, without fault injection.
    pub fn new(scenario: &Scenario) -> Result<Self, ModelError> {
        Self::with_hook(scenario, NoFaults)
    }
}

impl<H: RegisterHook> Plant<H> {
    /// The plant of `scenario` at its initial state, with register hook `hook`.
    pub fn with_hook(scenario: &Scenario, hook: H) -> Result<Self, ModelError> {
        let model = PlantModel::from_config(&scenario.plant);
        let state = model.initial_state()?;
        let h = scenario.timing.substep_s;
        Ok(Self {
            model,
            state,
            h,
            substeps: 0,
            board: IoBoard::new(&scenario.devices, h),
            hook,
            tau_applied: [0.0; 2],
            cmd: CommandStamps::default(),
            commands_received: 0,
            last_regs: SensorRegisters::default(),
        })
    }

    /// Takes one command received at `received_ns` (CLOCK_MONOTONIC). It goes through the
    /// hook to the amplifiers at once and drives every later substep.
    pub fn receive(&mut self, command: &Command, received_ns: u64) {
        let mut regs = CommandRegisters {
            torque: command.torque,
            enable: command.enable != 0,
            flags: command.flags,
        };
        self.hook.command(received_ns, &mut regs);
        self.board.write_command(&regs, received_ns);
        self.commands_received += 1;
        self.cmd = CommandStamps {
            seq: command.header.seq,
            sample_ns: command.sensor_sample_ns,
            sent_ns: command.header.stamp_ns,
            received_ns,
            applied_ns: 0,
            pending: true,
        };
    }

    /// Integrates `n` substeps with the amplifiers' torque (held over each substep).
    /// `first_use_ns` is the CLOCK_MONOTONIC stamp recorded as `command_applied_ns` when
    /// these are the first substeps integrated with the command in force.
    #[inline]
    pub fn advance(&mut self, n: u64, first_use_ns: u64) {
        if n == 0 {
            return;
        }
        if self.cmd.pending {
            self.cmd.pending = false;
            self.cmd.applied_ns = first_use_ns;
        }
        for _ in 0..n {
            let t = self.time_s();
            self.hook.amplifiers(t, self.board.amplifiers_mut());
            let mut tau = self.board.torque_substep();
            self.hook.torque(t, &mut tau);
            self.tau_applied = tau;
            self.state = self.model.rk4_step(&self.state, tau, self.h);
            self.substeps += 1;
        }
    }

    /// Checks the watchdog at `now_ns`; true when it trips (once). From then on the
    /// amplifiers deliver 0.
    pub fn poll_watchdog(&mut self, now_ns: u64) -> bool {
        let tripped = self.board.poll_watchdog(now_ns);
        if tripped {
            self.tau_applied = [0.0; 2];
        }
        tripped
    }

    /// The CLOCK_MONOTONIC instant the watchdog trips unless a command comes first.
    pub fn watchdog_deadline_ns(&self) -> Option<u64> {
        self.board.watchdog().deadline_ns()
    }

    /// Trips the watchdog now (lockstep: the frame's command never came); true if it was
    /// not tripped before. From then on the amplifiers deliver 0.
    pub fn trip_watchdog(&mut self) -> bool {
        self.tau_applied = [0.0; 2];
        self.board.trip_watchdog()
    }

    /// Disables both amplifiers (shutdown); the torque drops to 0 at once.
    pub fn disable_amplifiers(&mut self) {
        self.board.disable_amplifiers();
        self.tau_applied = [0.0; 2];
    }

    /// Latches the sensor registers from the current state, through the hook, and returns
    /// the frame (`header.stamp_ns` is left 0 for the publisher to set at send).
    /// `extra_flags` are the daemon's board flags (LOCKSTEP, END_OF_RUN).
    pub fn sensor_frame(&mut self, seq: u64, sample_ns: u64, extra_flags: u32) -> SensorFrame {
        let t = self.time_s();
        let mut regs = self.board.latch(&self.state, extra_flags);
        self.hook.sensors(t, &mut regs);
        self.last_regs = regs;
        SensorFrame {
            header: Header { seq, stamp_ns: 0 },
            sample_ns,
            plant_time_ns: self.time_ns(),
            resolver_counts: regs.resolver_counts,
            amp_status: regs.amp_status,
            board_flags: regs.board_flags,
            lvdt_code: regs.lvdt_code,
            reserved: 0,
        }
    }

    /// The true state for the recorder, with `seq` of the frame latched at the same tick
    /// (`header.stamp_ns` left 0). Status and flags are the true amplifier status and the
    /// flags of the last latched frame. `tau_applied` is the torque delivered over the last
    /// substep (0 once the amplifiers are off); `command_applied_ns` is 0 while the command
    /// in force has not driven a substep yet.
    pub fn truth(&self, seq: u64) -> PlantTruth {
        let s = &self.state;
        let c = self.model.contact(s);
        let amps = self.board.amplifiers();
        PlantTruth {
            header: Header { seq, stamp_ns: 0 },
            time_s: self.time_s(),
            substeps: self.substeps,
            q: [s[0], s[1]],
            qdot: [s[2], s[3]],
            xm: s[4],
            xmdot: s[5],
            xr: tip_position([s[0], s[1]], self.model.l1, self.model.l2),
            contact_force: c.force,
            penetration: c.penetration,
            energy: self.model.energy(s),
            tau_commanded: [amps[0].commanded_nm(), amps[1].commanded_nm()],
            tau_applied: self.tau_applied,
            amp_status: [amps[0].status(), amps[1].status()],
            board_flags: self.last_regs.board_flags,
            reserved: 0,
            active_faults: self.hook.active_faults(),
            command_seq: self.cmd.seq,
            command_sample_ns: self.cmd.sample_ns,
            command_applied_ns: self.cmd.applied_ns,
            command_received_ns: self.cmd.received_ns,
            command_sent_ns: self.cmd.sent_ns,
            commands_received: self.commands_received,
        }
    }

    /// The model.
    pub fn model(&self) -> &PlantModel {
        &self.model
    }

    /// The current state.
    pub fn state(&self) -> &State {
        &self.state
    }

    /// The I/O board.
    pub fn board(&self) -> &IoBoard {
        &self.board
    }

    /// The hook.
    pub fn hook(&self) -> &H {
        &self.hook
    }

    /// The hook, mutably (the daemon drives its tick, events and link).
    pub fn hook_mut(&mut self) -> &mut H {
        &mut self.hook
    }

    /// Substeps integrated so far.
    pub fn substeps(&self) -> u64 {
        self.substeps
    }

    /// The substep length h, s.
    pub fn substep_s(&self) -> f64 {
        self.h
    }

    /// Plant time, s.
    pub fn time_s(&self) -> f64 {
        self.substeps as f64 * self.h
    }

    /// Plant time, whole ns.
    pub fn time_ns(&self) -> u64 {
        (self.substeps as f64 * self.h * 1e9).round() as u64
    }

    /// Commands received so far.
    pub fn commands_received(&self) -> u64 {
        self.commands_received
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use msr_shared::wire::{amp, board, cmd};

    fn command(seq: u64, torque: [f64; 2], enable: bool) -> Command {
        Command {
            header: Header {
                seq,
                stamp_ns: 1000 + seq,
            },
            sensor_seq: seq,
            sensor_sample_ns: 500 + seq,
            read_ns: 700 + seq,
            torque,
            enable: enable as u32,
            flags: 0,
        }
    }

    #[test]
    fn zoh_torque_matches_the_model() {
        let sc = Scenario::default();
        let mut p = Plant::new(&sc).unwrap();
        let m = *p.model();
        let mut s = m.initial_state().unwrap();
        let n = sc.timing.substeps_per_period() as u64;
        for k in 0..20u64 {
            let tau = [5.0 * (k as f64 * 0.3).sin(), -2.0 + 0.1 * k as f64];
            p.receive(&command(k, tau, true), 10_000 + k);
            p.advance(n, 20_000 + k);
            for _ in 0..n {
                s = m.rk4_step(&s, tau, sc.timing.substep_s);
            }
            assert_eq!(p.state(), &s, "step {k}");
            let t = p.truth(k);
            assert_eq!(t.tau_applied, tau);
            assert_eq!(t.command_seq, k);
            assert_eq!(t.command_applied_ns, 20_000 + k);
            assert_eq!(t.command_received_ns, 10_000 + k);
            assert_eq!(t.command_sent_ns, 1000 + k);
            assert_eq!(t.command_sample_ns, 500 + k);
        }
        assert_eq!(p.substeps(), 200);
        assert_eq!(p.time_ns(), 10_000_000);
        assert_eq!(p.commands_received(), 20);
    }

    #[test]
    fn applied_stamp_is_the_first_integration_only() {
        let mut p = Plant::new(&Scenario::default()).unwrap();
        assert_eq!(p.truth(0).command_seq, u64::MAX);
        p.receive(&command(0, [1.0, 0.0], true), 5);
        p.advance(0, 6);
        assert_eq!(
            p.truth(0).command_applied_ns,
            0,
            "stamped without integrating"
        );
        p.advance(3, 7);
        p.advance(3, 8);
        assert_eq!(p.truth(0).command_applied_ns, 7);
    }

    #[test]
    fn frame_and_truth_agree() {
        let mut p = Plant::new(&Scenario::default()).unwrap();
        p.receive(&command(0, [300.0, 1.0], true), 5);
        p.advance(10, 6);
        let f = p.sensor_frame(7, 123, board::LOCKSTEP | board::END_OF_RUN);
        let t = p.truth(7);
        assert_eq!(f.header.seq, 7);
        assert_eq!(t.header.seq, 7);
        assert_eq!(f.sample_ns, 123);
        assert_eq!(f.plant_time_ns, 500_000);
        assert_eq!(f.amp_status, t.amp_status);
        assert_eq!(f.board_flags, t.board_flags);
        assert_eq!(f.amp_status[0], amp::ENABLED | amp::LIMITING);
        assert_eq!(t.tau_applied, [240.0, 1.0]);
        assert_eq!(t.tau_commanded, [300.0, 1.0]);
        assert_eq!(
            f.resolver_counts[0],
            msr_shared::encoding::angle_to_counts(t.q[0])
        );
        let e = p.model().energy(p.state());
        assert_eq!(t.energy, e);
    }

    #[test]
    fn watchdog_trip_stops_the_torque() {
        let mut p = Plant::new(&Scenario::default()).unwrap();
        p.receive(&command(0, [10.0, 2.0], true), 0);
        p.advance(10, 0);
        assert!(!p.poll_watchdog(200_000_000));
        assert_eq!(p.watchdog_deadline_ns(), Some(250_000_000));
        assert!(p.poll_watchdog(260_000_000));
        assert_eq!(
            p.truth(1).tau_applied,
            [0.0, 0.0],
            "truth still shows torque"
        );
        p.advance(10, 0);
        let t = p.truth(1);
        assert_eq!(t.tau_applied, [0.0, 0.0]);
        assert_eq!(t.amp_status, [amp::FAULT | amp::WATCHDOG; 2]);
        let f = p.sensor_frame(1, 0, 0);
        assert_eq!(f.board_flags, board::WATCHDOG_TRIPPED);
        // A latched amplifier ignores further commands.
        p.receive(&command(2, [10.0, 2.0], true), 270_000_000);
        p.advance(1, 0);
        assert_eq!(p.truth(2).tau_applied, [0.0, 0.0]);
        let mut clear = command(3, [0.0; 2], false);
        clear.flags = cmd::CLEAR_FAULT;
        p.receive(&clear, 280_000_000);
        assert_eq!(p.sensor_frame(3, 0, 0).board_flags, 0);
    }

    /// A hook that exercises every tap of the seam.
    #[derive(Default)]
    struct Probe {
        commands: u32,
        substeps: u32,
    }

    impl RegisterHook for Probe {
        fn command(&mut self, _now_ns: u64, regs: &mut CommandRegisters) {
            self.commands += 1;
            regs.torque[1] = 0.0;
        }
        fn amplifiers(&mut self, t: f64, amps: &mut [crate::devices::Amplifier; 2]) {
            if t >= 0.25e-3 {
                amps[0].latch_fault(amp::TRIP);
            }
        }
        fn torque(&mut self, _t: f64, _tau: &mut [f64; 2]) {
            self.substeps += 1;
        }
        fn sensors(&mut self, _t: f64, regs: &mut SensorRegisters) {
            regs.lvdt_code = i16::MAX;
        }
        fn active_faults(&self) -> u64 {
            0b101
        }
    }

    #[test]
    fn the_hook_sits_between_model_and_registers() {
        let mut p = Plant::with_hook(&Scenario::default(), Probe::default()).unwrap();
        p.receive(&command(0, [10.0, 2.0], true), 0);
        p.advance(5, 0);
        assert_eq!(p.truth(0).tau_applied, [10.0, 0.0]);
        p.advance(5, 0);
        let t = p.truth(0);
        assert_eq!(t.tau_applied, [0.0, 0.0]);
        assert_eq!(t.amp_status[0], amp::FAULT | amp::TRIP);
        assert_eq!(t.active_faults, 0b101);
        assert_eq!(p.sensor_frame(0, 0, 0).lvdt_code, i16::MAX);
        assert_eq!((p.hook().commands, p.hook().substeps), (1, 10));
    }
}
