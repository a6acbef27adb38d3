//! Register faults: sensor faults change the latched registers (the frame still carries a
//! fresh sequence number: the I/O board keeps running, its channel lies); amplifier faults
//! act on the command (delay), the amplifiers (trip) or the delivered torque (derating,
//! gain, offset).

use super::FaultInjector;
use super::queue::Ring;
use crate::devices::{Amplifier, CommandRegisters, SensorRegisters};
use crate::seam::RegisterTaps;
use msr_shared::encoding::{counts_step, lvdt_to_position, position_to_lvdt, wrap_counts};
use msr_shared::faults::FaultKind;
use msr_shared::wire::amp;

/// A slot's state at the registers, from its activation on.
#[derive(Debug, Clone, Copy, Default)]
pub(super) struct TapSlot {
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

impl TapSlot {
    /// The slot became active: nothing held, no sample seen, its one-shot not done.
    pub(super) fn activated(&mut self) {
        self.hold = None;
        self.samples = 0;
        self.done_once = false;
    }
}

/// The commanded torques seen (for the amplifier delay).
#[derive(Debug, Clone, Copy)]
pub(super) struct TapState {
    torques: Ring<[f64; 2]>,
}

impl TapState {
    pub(super) fn new() -> Self {
        Self {
            torques: Ring::new(),
        }
    }
}

fn joints(j: u8) -> core::ops::Range<usize> {
    match j {
        1 => 0..1,
        2 => 1..2,
        _ => 0..2,
    }
}

impl RegisterTaps for FaultInjector {
    fn command(&mut self, _now_ns: u64, regs: &mut CommandRegisters) {
        self.counts.commands += 1;
        self.taps.torques.push(regs.torque);
        if let Some(i) = self.first_active(&[FaultKind::AmpDelay]) {
            let n = self.slots[i].spec.params.cycles as usize;
            let torques = &self.taps.torques;
            // Until n commands have been seen, the oldest one known acts.
            let back = n.min(torques.len().saturating_sub(1));
            if let Some(t) = torques.back(back) {
                regs.torque = t;
            }
        }
    }

    fn amplifiers(&mut self, _plant_time_s: f64, amps: &mut [Amplifier; 2]) {
        for i in 0..self.slots.len() {
            let s = &mut self.slots[i];
            if self.active & (1u64 << i) != 0
                && s.spec.kind == FaultKind::AmpTrip
                && !s.tap.done_once
            {
                s.tap.done_once = true;
                for j in joints(s.spec.params.joint) {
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
        self.counts.samples += 1;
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
            let s = &mut self.slots[i].tap;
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
            let s = &mut self.slots[i].tap;
            let takes_hold = match kind {
                FaultKind::ResolverDropout => s.refresh,
                FaultKind::ResolverStuck | FaultKind::ResolverReversed | FaultKind::LvdtStuck => {
                    s.hold.is_none()
                }
                _ => false,
            };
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
            if takes_hold {
                // The instant of the register held: a re-simulation holds the same one.
                let t_ns = (plant_time_s * 1e9).round() as u64;
                self.queue(super::schedule::Note::Held(i as u8, t_ns), 0);
            }
        }
    }

    fn active_faults(&self) -> u64 {
        self.active
    }
}

#[cfg(test)]
mod tests {
    use super::super::tests::active;
    use super::*;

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
}
