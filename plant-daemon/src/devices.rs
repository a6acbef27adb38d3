//! The emulated I/O board between the plant model and the registers the controller sees:
//! two torque-mode amplifiers, two resolvers, an LVDT and a command watchdog.
//!
//! The board always computes the *true* register values; the fault-injection seam
//! ([`crate::seam`]) sits between them and the world.

use crate::model::State;
use msr_shared::clock::secs_to_ns;
use msr_shared::config::DeviceConfig;
use msr_shared::encoding::{angle_to_counts, position_to_lvdt};
use msr_shared::rng::Rng;
use msr_shared::wire::{amp, board, cmd};

/// The command registers as written by the controller (one [`msr_shared::wire::Command`]).
#[derive(Debug, Clone, Copy, PartialEq, Default)]
pub struct CommandRegisters {
    /// Torque command per joint, N·m.
    pub torque: [f64; 2],
    /// Enable request (`Command::enable != 0`).
    pub enable: bool,
    /// Flags, see [`msr_shared::wire::cmd`].
    pub flags: u32,
}

/// The sensor registers of one latch: what the controller reads.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Default)]
pub struct SensorRegisters {
    /// Raw resolver counts, joint 1 then joint 2.
    pub resolver_counts: [u32; 2],
    /// LVDT ADC code.
    pub lvdt_code: i16,
    /// Amplifier status bits, see [`msr_shared::wire::amp`].
    pub amp_status: [u32; 2],
    /// Board flags, see [`msr_shared::wire::board`].
    pub board_flags: u32,
}

/// Fault causes that set the latch.
const CAUSE_BITS: u32 = amp::WATCHDOG | amp::TRIP | amp::BAD_COMMAND;

/// A torque-mode amplifier: clips to its limit, follows the command through an optional
/// first-order lag, and latches faults until cleared.
///
/// * Enable: the amplifier drives torque only while the last command asked for it and no
///   fault is latched; otherwise it delivers exactly 0 at once (the bridge opens).
/// * Fault latch: a cause bit of [`amp::WATCHDOG`], [`amp::TRIP`] or [`amp::BAD_COMMAND`]
///   (a non-finite torque) disables the amplifier until a command with
///   [`cmd::CLEAR_FAULT`] and `enable == 0` clears it.
/// * Bandwidth: with `f > 0` the delivered torque follows the clipped command as
///   `τ ← τ + a (τ_cmd − τ)` once per substep, `a = 1 − exp(−2π f h)` (the exact
///   discretisation of a first-order lag driven by a held command), and is held over the
///   substep; `f = 0` is an ideal amplifier.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Amplifier {
    limit: f64,
    bandwidth_hz: f64,
    gain: f64,
    enabled: bool,
    latch: u32,
    commanded: f64,
    target: f64,
    limiting: bool,
    output: f64,
}

impl Amplifier {
    /// An amplifier with torque limit `limit_nm`, bandwidth `bandwidth_hz` (0 = ideal),
    /// updated once per `substep_s`. Starts disabled with no fault.
    pub fn new(limit_nm: f64, bandwidth_hz: f64, substep_s: f64) -> Self {
        let gain = if bandwidth_hz > 0.0 {
            1.0 - (-core::f64::consts::TAU * bandwidth_hz * substep_s).exp()
        } else {
            1.0
        };
        Self {
            limit: limit_nm,
            bandwidth_hz,
            gain,
            enabled: false,
            latch: 0,
            commanded: 0.0,
            target: 0.0,
            limiting: false,
            output: 0.0,
        }
    }

    /// Applies one command: clears the latch if asked (only with `enable == false`),
    /// latches [`amp::BAD_COMMAND`] on a non-finite torque, then enables or disables.
    pub fn command(&mut self, torque: f64, enable: bool, clear_fault: bool) {
        if clear_fault && !enable {
            self.latch = 0;
        }
        self.commanded = torque;
        if torque.is_finite() {
            self.target = torque.clamp(-self.limit, self.limit);
            self.limiting = torque.abs() > self.limit;
        } else {
            self.target = 0.0;
            self.limiting = false;
            self.latch |= amp::BAD_COMMAND;
        }
        self.set_enabled(enable);
    }

    /// Latches a fault with `cause` (cause bits of [`amp`]) and disables the amplifier.
    pub fn latch_fault(&mut self, cause: u32) {
        self.latch |= cause & CAUSE_BITS;
        self.set_enabled(false);
    }

    /// Disables the amplifier without latching a fault.
    pub fn disable(&mut self) {
        self.set_enabled(false);
    }

    fn set_enabled(&mut self, enable: bool) {
        self.enabled = enable && self.latch == 0;
        if !self.enabled {
            self.output = 0.0;
        }
    }

    /// Advances the amplifier by one substep and returns the torque it delivers over it.
    #[inline]
    pub fn substep(&mut self) -> f64 {
        if self.enabled {
            self.output += self.gain * (self.target - self.output);
        } else {
            self.output = 0.0;
        }
        self.output
    }

    /// Advances the amplifier by a piece of `dt_s` (a substep split at a command or a
    /// watchdog trip; `dt_s` = the substep gives [`Amplifier::substep`] exactly) and
    /// returns the torque it delivers over it.
    #[inline]
    pub fn step(&mut self, dt_s: f64, full_substep: bool) -> f64 {
        if full_substep || self.bandwidth_hz <= 0.0 {
            return self.substep();
        }
        if self.enabled {
            let gain = 1.0 - (-core::f64::consts::TAU * self.bandwidth_hz * dt_s).exp();
            self.output += gain * (self.target - self.output);
        } else {
            self.output = 0.0;
        }
        self.output
    }

    /// The torque delivered over the last substep, N·m.
    pub fn output_nm(&self) -> f64 {
        self.output
    }

    /// The torque last commanded (as received, before clipping), N·m.
    pub fn commanded_nm(&self) -> f64 {
        self.commanded
    }

    /// The torque limit, N·m.
    pub fn limit_nm(&self) -> f64 {
        self.limit
    }

    /// True while the amplifier drives torque.
    pub fn is_enabled(&self) -> bool {
        self.enabled
    }

    /// The latched fault causes (0: no fault).
    pub fn fault_causes(&self) -> u32 {
        self.latch
    }

    /// Status bits as the board reports them, see [`amp`].
    pub fn status(&self) -> u32 {
        let mut s = self.latch;
        if self.latch != 0 {
            s |= amp::FAULT;
        }
        if self.enabled {
            s |= amp::ENABLED;
            if self.limiting {
                s |= amp::LIMITING;
            }
        }
        s
    }
}

/// The command watchdog.
///
/// It arms once a command has enabled the amplifiers, and trips when no fresh command has
/// arrived for the timeout. The default, `DEFAULT_WATCHDOG_TIMEOUT_S` = 0.25 s, is long on
/// purpose: this VM stalls whole processes for up to ~100 ms now and then, and a watchdog
/// that fires on such a stall would stop healthy runs; 0.25 s rides out the stall with
/// margin and still stops the arm within a quarter second of a controller dying. A
/// [`cmd::FINAL`] command disarms it: the controller has said goodbye and disabled the
/// amplifiers, so silence after it is expected.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub struct Watchdog {
    timeout_ns: u64,
    armed: bool,
    tripped: bool,
    last_ns: u64,
}

impl Watchdog {
    /// A disarmed watchdog with a timeout of `timeout_s`.
    pub fn new(timeout_s: f64) -> Self {
        Self {
            timeout_ns: secs_to_ns(timeout_s),
            armed: false,
            tripped: false,
            last_ns: 0,
        }
    }

    /// A fresh command arrived at `now_ns`; `arm` when it enabled the amplifiers.
    pub fn feed(&mut self, now_ns: u64, arm: bool) {
        self.last_ns = now_ns;
        self.armed |= arm;
    }

    /// Disarms (after a final command or a cleared trip).
    pub fn disarm(&mut self) {
        self.armed = false;
    }

    /// Checks the timeout at `now_ns`; true exactly once, when it trips.
    pub fn poll(&mut self, now_ns: u64) -> bool {
        if self.armed && !self.tripped && now_ns.saturating_sub(self.last_ns) > self.timeout_ns {
            self.tripped = true;
            return true;
        }
        false
    }

    /// The instant it will trip unless fed: `Some` while armed and not tripped.
    pub fn deadline_ns(&self) -> Option<u64> {
        (self.armed && !self.tripped).then(|| self.last_ns.saturating_add(self.timeout_ns))
    }

    /// Trips now (lockstep: the command of the frame did not come); true if it was not
    /// tripped before.
    pub fn trip(&mut self) -> bool {
        let fresh = !self.tripped;
        self.tripped = true;
        fresh
    }

    /// Clears a trip and disarms (the amplifiers' latches were cleared).
    pub fn reset(&mut self) {
        self.tripped = false;
        self.armed = false;
    }

    /// True once armed (a command enabled the amplifiers).
    pub fn is_armed(&self) -> bool {
        self.armed
    }

    /// True after a trip, until reset.
    pub fn is_tripped(&self) -> bool {
        self.tripped
    }

    /// The timeout, ns.
    pub fn timeout_ns(&self) -> u64 {
        self.timeout_ns
    }
}

/// The I/O board: two amplifiers, the resolvers, the LVDT and the watchdog.
#[derive(Debug, Clone)]
pub struct IoBoard {
    amps: [Amplifier; 2],
    watchdog: Watchdog,
    lvdt_noise_m: f64,
    rng: Rng,
    /// The LVDT noise of the current sample, m.
    noise_m: f64,
}

impl IoBoard {
    /// A board configured by `devices`, with amplifiers updated once per `substep_s`.
    pub fn new(devices: &DeviceConfig, substep_s: f64) -> Self {
        let amp = |i: usize| {
            Amplifier::new(
                devices.torque_limit_nm[i],
                devices.amp_bandwidth_hz,
                substep_s,
            )
        };
        Self {
            amps: [amp(0), amp(1)],
            watchdog: Watchdog::new(devices.watchdog_timeout_s),
            lvdt_noise_m: devices.lvdt_noise_m,
            rng: Rng::new(devices.noise_seed),
            noise_m: 0.0,
        }
    }

    /// Writes one command (already through the taps) received at `now_ns`. A
    /// [`cmd::FINAL`] command disables both amplifiers and disarms the watchdog.
    pub fn write_command(&mut self, regs: &CommandRegisters, now_ns: u64) {
        let final_cmd = regs.flags & cmd::FINAL != 0;
        let enable = regs.enable && !final_cmd;
        let clear = regs.flags & cmd::CLEAR_FAULT != 0;
        for (a, &t) in self.amps.iter_mut().zip(regs.torque.iter()) {
            a.command(t, enable, clear);
        }
        if clear
            && !enable
            && self
                .amps
                .iter()
                .all(|a| a.fault_causes() & amp::WATCHDOG == 0)
        {
            self.watchdog.reset();
        }
        self.watchdog.feed(now_ns, enable);
        if final_cmd {
            self.watchdog.disarm();
        }
    }

    /// Checks the watchdog at `now_ns`; on a trip latches both amplifiers with
    /// [`amp::WATCHDOG`] and returns true (once).
    pub fn poll_watchdog(&mut self, now_ns: u64) -> bool {
        let tripped = self.watchdog.poll(now_ns);
        if tripped {
            self.latch_watchdog();
        }
        tripped
    }

    /// Trips the watchdog now (lockstep timeout): latches both amplifiers with
    /// [`amp::WATCHDOG`]; true if it was not tripped before.
    pub fn trip_watchdog(&mut self) -> bool {
        let fresh = self.watchdog.trip();
        self.latch_watchdog();
        fresh
    }

    fn latch_watchdog(&mut self) {
        for a in &mut self.amps {
            a.latch_fault(amp::WATCHDOG);
        }
    }

    /// Disables both amplifiers (shutdown), without latching a fault.
    pub fn disable_amplifiers(&mut self) {
        for a in &mut self.amps {
            a.disable();
        }
    }

    /// The two amplifiers.
    pub fn amplifiers(&self) -> &[Amplifier; 2] {
        &self.amps
    }

    /// The two amplifiers, mutably (for the register taps).
    pub fn amplifiers_mut(&mut self) -> &mut [Amplifier; 2] {
        &mut self.amps
    }

    /// The watchdog.
    pub fn watchdog(&self) -> &Watchdog {
        &self.watchdog
    }

    /// Advances both amplifiers one substep; the torques they deliver over it.
    #[inline]
    pub fn torque_substep(&mut self) -> [f64; 2] {
        [self.amps[0].substep(), self.amps[1].substep()]
    }

    /// Advances both amplifiers by a piece of `dt_s` (see [`Amplifier::step`]).
    #[inline]
    pub fn torque_piece(&mut self, dt_s: f64, full_substep: bool) -> [f64; 2] {
        [
            self.amps[0].step(dt_s, full_substep),
            self.amps[1].step(dt_s, full_substep),
        ]
    }

    /// Which amplifiers drive torque.
    #[inline]
    pub fn enabled(&self) -> [bool; 2] {
        [self.amps[0].is_enabled(), self.amps[1].is_enabled()]
    }

    /// Board flags that come from the board itself ([`board::WATCHDOG_TRIPPED`]).
    pub fn board_flags(&self) -> u32 {
        if self.watchdog.is_tripped() {
            board::WATCHDOG_TRIPPED
        } else {
            0
        }
    }

    /// A new sensor sample begins: draws its LVDT noise when noise is configured (one
    /// draw per lockstep frame, one per realtime window).
    pub fn begin_sample(&mut self) {
        self.noise_m = if self.lvdt_noise_m > 0.0 {
            self.lvdt_noise_m * self.rng.normal()
        } else {
            0.0
        };
    }

    /// Latches the true sensor registers of the current sample (see
    /// [`IoBoard::begin_sample`]) for `state`; `extra_flags` are the daemon's board flags
    /// ([`board::LOCKSTEP`], [`board::END_OF_RUN`]).
    #[inline]
    pub fn latch(&self, state: &State, extra_flags: u32) -> SensorRegisters {
        self.latch_positions([state[0], state[1]], state[4], extra_flags)
    }

    /// [`IoBoard::latch`] from the joint angles `q` and the mass position `xm` alone.
    #[inline]
    pub fn latch_positions(&self, q: [f64; 2], xm: f64, extra_flags: u32) -> SensorRegisters {
        self.latch_status(extra_flags).positions(q, xm)
    }

    /// What a latch takes from the board itself (amplifier status, board flags and the
    /// sample's noise), for latching many positions of one board state: a register window
    /// latches every read instant of a piece from the board at the piece's start.
    #[inline]
    pub fn latch_status(&self, extra_flags: u32) -> BoardLatch {
        BoardLatch {
            amp_status: [self.amps[0].status(), self.amps[1].status()],
            board_flags: self.board_flags() | extra_flags,
            noise_m: self.noise_m,
        }
    }
}

/// The board's part of a latch ([`IoBoard::latch_status`]).
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct BoardLatch {
    amp_status: [u32; 2],
    board_flags: u32,
    noise_m: f64,
}

impl BoardLatch {
    /// The registers of the joint angles `q` and the mass position `xm`.
    #[inline]
    pub fn positions(&self, q: [f64; 2], xm: f64) -> SensorRegisters {
        SensorRegisters {
            resolver_counts: [angle_to_counts(q[0]), angle_to_counts(q[1])],
            lvdt_code: position_to_lvdt(xm + self.noise_m),
            amp_status: self.amp_status,
            board_flags: self.board_flags,
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use msr_shared::encoding::{LVDT_M_PER_LSB, RESOLVER_RAD_PER_COUNT, lvdt_to_position};

    const H: f64 = 50e-6;

    #[test]
    fn amplifier_clips_enables_and_reports() {
        let mut a = Amplifier::new(20.0, 0.0, H);
        assert_eq!(a.status(), 0);
        a.command(5.0, false, false);
        assert_eq!(a.substep(), 0.0, "disabled amplifier drives torque");
        a.command(5.0, true, false);
        assert_eq!(a.substep(), 5.0);
        assert_eq!(a.status(), amp::ENABLED);
        a.command(-30.0, true, false);
        assert_eq!(a.substep(), -20.0);
        assert_eq!(a.status(), amp::ENABLED | amp::LIMITING);
        assert_eq!(a.commanded_nm(), -30.0);
        a.command(-30.0, false, false);
        assert_eq!(a.output_nm(), 0.0, "disable must cut torque at once");
        assert_eq!(a.status(), 0);
    }

    #[test]
    fn non_finite_command_latches_until_cleared_with_enable_off() {
        for bad in [f64::NAN, f64::INFINITY, f64::NEG_INFINITY] {
            let mut a = Amplifier::new(240.0, 0.0, H);
            a.command(3.0, true, false);
            a.substep();
            a.command(bad, true, false);
            assert_eq!(a.substep(), 0.0);
            assert_eq!(a.status(), amp::FAULT | amp::BAD_COMMAND);
            // A good command does not clear the latch, nor does CLEAR_FAULT with enable=1.
            a.command(3.0, true, false);
            assert_eq!(a.substep(), 0.0);
            a.command(3.0, true, true);
            assert_eq!(a.substep(), 0.0);
            assert!(a.status() & amp::FAULT != 0);
            a.command(0.0, false, true);
            assert_eq!(a.status(), 0);
            a.command(3.0, true, false);
            assert_eq!(a.substep(), 3.0);
        }
    }

    #[test]
    fn bandwidth_is_a_first_order_lag() {
        let f = 200.0;
        let mut a = Amplifier::new(240.0, f, H);
        a.command(10.0, true, false);
        // After one time constant 1/(2πf) the output reaches 1 − 1/e of the step.
        let tc = 1.0 / (core::f64::consts::TAU * f);
        let n = (tc / H).round() as usize;
        let mut out = 0.0;
        for _ in 0..n {
            out = a.substep();
        }
        let want = 10.0 * (1.0 - (-(n as f64) * H / tc).exp());
        assert!((out - want).abs() < 1e-12, "{out} vs {want}");
        assert!((out / 10.0 - (1.0 - (-1.0f64).exp())).abs() < 0.05);
        // Disabling cuts the torque at once, whatever the lag.
        a.command(10.0, false, false);
        assert_eq!(a.substep(), 0.0);
    }

    #[test]
    fn watchdog_arms_on_enable_and_trips_once() {
        let cfg = DeviceConfig {
            watchdog_timeout_s: 0.25,
            ..DeviceConfig::default()
        };
        let mut b = IoBoard::new(&cfg, H);
        let ms = 1_000_000u64;
        // Disabled commands do not arm it.
        b.write_command(&CommandRegisters::default(), 0);
        assert!(!b.poll_watchdog(10_000 * ms));
        let on = CommandRegisters {
            torque: [1.0, 0.5],
            enable: true,
            flags: 0,
        };
        assert_eq!(b.watchdog().deadline_ns(), None);
        b.write_command(&on, 10_000 * ms);
        assert!(b.watchdog().is_armed());
        assert_eq!(b.watchdog().deadline_ns(), Some(10_250 * ms));
        assert!(
            !b.poll_watchdog(10_250 * ms),
            "tripped at exactly the timeout"
        );
        b.write_command(&on, 10_200 * ms);
        assert!(
            !b.poll_watchdog(10_400 * ms),
            "a fresh command did not feed it"
        );
        assert!(b.poll_watchdog(10_451 * ms));
        assert!(!b.poll_watchdog(10_452 * ms), "tripped twice");
        assert_eq!(b.watchdog().deadline_ns(), None);
        for a in b.amplifiers() {
            assert_eq!(a.status(), amp::FAULT | amp::WATCHDOG);
        }
        assert_eq!(b.board_flags(), board::WATCHDOG_TRIPPED);
        // A latched amplifier ignores enabled commands.
        b.write_command(&on, 10_460 * ms);
        assert_eq!(b.torque_substep(), [0.0, 0.0]);
        // CLEAR_FAULT with enable = 0 clears the latches and the board flag.
        let clear = CommandRegisters {
            torque: [0.0; 2],
            enable: false,
            flags: cmd::CLEAR_FAULT,
        };
        b.write_command(&clear, 10_470 * ms);
        assert_eq!(b.board_flags(), 0);
        assert_eq!(b.amplifiers()[0].status(), 0);
        b.write_command(&on, 10_480 * ms);
        assert_eq!(b.torque_substep(), [1.0, 0.5]);
    }

    #[test]
    fn final_command_disables_and_disarms() {
        let mut b = IoBoard::new(&DeviceConfig::default(), H);
        let on = CommandRegisters {
            torque: [1.0, 0.5],
            enable: true,
            flags: 0,
        };
        b.write_command(&on, 0);
        let fin = CommandRegisters {
            flags: cmd::FINAL,
            ..on
        };
        b.write_command(&fin, 1_000);
        assert_eq!(b.torque_substep(), [0.0, 0.0]);
        assert!(!b.poll_watchdog(10_000_000_000));
        assert_eq!(b.board_flags(), 0);
    }

    #[test]
    fn lockstep_trip_latches_both_amplifiers() {
        let mut b = IoBoard::new(&DeviceConfig::default(), H);
        assert!(b.trip_watchdog());
        assert!(!b.trip_watchdog());
        for a in b.amplifiers() {
            assert_eq!(a.status(), amp::FAULT | amp::WATCHDOG);
        }
    }

    #[test]
    fn sensors_encode_the_state() {
        let b = IoBoard::new(&DeviceConfig::default(), H);
        let s = [2.3672822837163388, -1.626232880406169, 0.0, 0.0, 0.232, 0.0];
        let r = b.latch(&s, board::LOCKSTEP);
        assert_eq!(r.resolver_counts[0], angle_to_counts(s[0]));
        assert_eq!(r.resolver_counts[1], angle_to_counts(s[1]));
        // q2 < 0 wraps to the top of the count range.
        assert!(r.resolver_counts[1] > 614_400 / 2);
        let q1 = r.resolver_counts[0] as f64 * RESOLVER_RAD_PER_COUNT;
        assert!((q1 - s[0]).abs() <= 0.5 * RESOLVER_RAD_PER_COUNT);
        assert!((lvdt_to_position(r.lvdt_code) - 0.232).abs() <= 0.5 * LVDT_M_PER_LSB);
        assert_eq!(r.board_flags, board::LOCKSTEP);
        assert_eq!(r.amp_status, [0, 0]);
    }

    #[test]
    fn lvdt_noise_is_seeded_and_has_the_configured_spread() {
        let cfg = DeviceConfig {
            lvdt_noise_m: 20e-6,
            noise_seed: 42,
            ..DeviceConfig::default()
        };
        let (mut a, mut b) = (IoBoard::new(&cfg, H), IoBoard::new(&cfg, H));
        let s = [0.0, 0.0, 0.0, 0.0, 0.232, 0.0];
        let n = 5_000;
        let (mut sum, mut sq) = (0.0, 0.0);
        for _ in 0..n {
            a.begin_sample();
            b.begin_sample();
            let ra = a.latch(&s, 0);
            assert_eq!(ra, b.latch(&s, 0), "same seed, different noise");
            let e = lvdt_to_position(ra.lvdt_code) - 0.232;
            sum += e;
            sq += e * e;
        }
        let mean = sum / n as f64;
        let sd = (sq / n as f64 - mean * mean).sqrt();
        assert!(mean.abs() < 2e-6, "mean {mean}");
        assert!((sd - 20e-6).abs() < 2e-6, "sd {sd}");
        // No noise configured: the code is exact every time.
        let mut quiet = IoBoard::new(&DeviceConfig::default(), H);
        let c0 = quiet.latch(&s, 0).lvdt_code;
        assert!((0..100).all(|_| {
            quiet.begin_sample();
            quiet.latch(&s, 0).lvdt_code == c0
        }));
        // One sample, one draw: latching again without a new sample gives the same code.
        a.begin_sample();
        assert_eq!(a.latch(&s, 0), a.latch(&s, 0));
    }
}
