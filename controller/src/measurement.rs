//! The measurement path of the I/O board (docs/model.md §3): resolver counts to unwrapped joint
//! angles, LVDT code to mass position, backward-difference velocities (zero at the first
//! sample). It applies the per-sample input rules of [`crate::sanity`] as it decodes
//! ([`SampleRules`]); the rules themselves, and every multi-sample one (the LVDT rail
//! among them: a railed code decodes as the rail position here), live there.
//!
//! No allocation, no IO. A sample that fails a check is discarded: the path keeps the
//! last good sample as its reference, so the caller can decide (normally a safe stop).

use crate::law::Measurement;
use crate::sanity::{InputFault, SampleRules};
use msr_client::helpers::{decode, inverse_interval, unwrap};
use msr_shared::config::SafetyConfig;
use msr_shared::wire::SensorFrame;

/// Decodes sensor frames into [`Measurement`]s with backward-difference velocities.
#[derive(Debug, Clone, PartialEq)]
pub struct MeasurementPath {
    period_s: f64,
    rules: SampleRules,
    last: Option<Measurement>,
    /// The controller tick of `last`.
    last_tick: u64,
    /// The controller's read instant of `last`, ns (0: not known).
    last_read_ns: u64,
}

impl MeasurementPath {
    /// A path for control period `period_s` with the speed and singularity limits of
    /// `safety` (a backward difference above a speed limit is treated as a glitch).
    pub fn new(safety: &SafetyConfig, period_s: f64) -> Self {
        Self {
            period_s,
            rules: SampleRules::new(safety),
            last: None,
            last_tick: 0,
            last_read_ns: 0,
        }
    }

    /// Decodes `frame`, read at controller tick `tick`: q from the resolver counts,
    /// unwrapped to within ±π of the previous sample; xm from the LVDT code; q̇ and ẋm as
    /// backward differences (zero at the first sample) over `n·T`, where `n` is the number
    /// of the controller's own ticks since the previous sample (1 unless a cycle was
    /// skipped or held) and T the nominal control period: the real controller had no
    /// other clock, so the jitter of the read instants shows up as velocity error, as it
    /// did on the bed (docs/model.md §3.4). The sample's own time stamps are not used.
    /// On a fault the frame is discarded and the previous good sample stays the
    /// reference.
    ///
    /// The joint- and mass-jump checks are a plausibility test of the motion between two
    /// reads, so they allow for the time that really passed on the controller's own clock:
    /// their interval is the larger of `n·T` and the interval between the two read stamps
    /// `read_ns` (0: not known, `n·T` alone). A read that comes late therefore cannot
    /// make a healthy motion look like a glitch; its velocity is still over `n·T`.
    #[inline]
    pub fn update_at(
        &mut self,
        frame: &SensorFrame,
        tick: u64,
        read_ns: u64,
    ) -> Result<Measurement, InputFault> {
        self.rules.registers(frame)?;
        let (raw, xm) = decode(frame);
        let m = match self.last {
            None => Measurement {
                q: raw,
                qdot: [0.0; 2],
                xm,
                xmdot: 0.0,
            },
            Some(prev) => {
                let n = tick.saturating_sub(self.last_tick).max(1);
                let dt = n as f64 * self.period_s;
                let read_dt = if read_ns != 0 && self.last_read_ns != 0 {
                    read_ns.saturating_sub(self.last_read_ns) as f64 * 1e-9
                } else {
                    0.0
                };
                let q = unwrap(raw, prev.q);
                self.rules.motion(&prev, q, xm, dt.max(read_dt))?;
                let inv_t = inverse_interval(n, self.period_s);
                Measurement {
                    q,
                    qdot: [(q[0] - prev.q[0]) * inv_t, (q[1] - prev.q[1]) * inv_t],
                    xm,
                    xmdot: (xm - prev.xm) * inv_t,
                }
            }
        };
        self.rules.decoded(&m)?;
        self.last = Some(m);
        self.last_tick = tick;
        self.last_read_ns = read_ns;
        Ok(m)
    }

    /// [`MeasurementPath::update_at`] one tick after the previous sample (lockstep, and
    /// every cycle that follows the one before).
    #[inline]
    pub fn update(&mut self, frame: &SensorFrame) -> Result<Measurement, InputFault> {
        let tick = self.last_tick + 1;
        self.update_at(frame, tick, 0)
    }

    /// Forgets the previous sample: the next frame is a first sample again (zero
    /// velocities, no jump check).
    pub fn reset(&mut self) {
        self.last = None;
    }

    /// The last accepted measurement, if any.
    pub fn last(&self) -> Option<Measurement> {
        self.last
    }

    /// The control period used by the backward differences, s.
    pub fn period_s(&self) -> f64 {
        self.period_s
    }
}

#[cfg(test)]
#[allow(clippy::needless_range_loop)] // index-based math reads like the equations
mod tests {
    use super::*;
    use core::f64::consts::PI;
    use msr_shared::constants::RESOLVER_COUNTS_PER_REV;
    use msr_shared::encoding::{
        LVDT_M_PER_LSB, RESOLVER_RAD_PER_COUNT, angle_to_counts, counts_to_angle, position_to_lvdt,
        quantize_angle,
    };

    const T: f64 = 0.5e-3;

    fn frame(q: [f64; 2], xm: f64) -> SensorFrame {
        SensorFrame {
            resolver_counts: q.map(angle_to_counts),
            lvdt_code: position_to_lvdt(xm),
            ..SensorFrame::default()
        }
    }

    fn path() -> MeasurementPath {
        MeasurementPath::new(&SafetyConfig::default(), T)
    }

    #[test]
    fn first_sample_is_quantised_with_zero_velocity() {
        let mut p = path();
        let q = [2.3672822837163388, -1.626232880406169];
        let m = p.update(&frame(q, 0.202)).expect("valid");
        for i in 0..2 {
            assert!((m.q[i] - quantize_angle(q[i])).abs() < 1e-12);
            assert!((m.q[i] - q[i]).abs() <= 0.5 * RESOLVER_RAD_PER_COUNT + 1e-15);
        }
        let xq = 0.227 + LVDT_M_PER_LSB * ((0.202 - 0.227) / LVDT_M_PER_LSB + 0.5).floor();
        assert!((m.xm - xq).abs() < 1e-15);
        assert_eq!((m.qdot, m.xmdot), ([0.0; 2], 0.0));
        assert_eq!(p.last(), Some(m));
    }

    #[test]
    fn backward_differences_are_count_steps_over_t() {
        let mut p = path();
        let q0 = [2.0, -1.7];
        p.update(&frame(q0, 0.21)).expect("valid");
        // Move by exactly 7 and −3 counts and 11 LSB.
        let q1 = [
            q0[0] + 7.0 * RESOLVER_RAD_PER_COUNT,
            q0[1] - 3.0 * RESOLVER_RAD_PER_COUNT,
        ];
        let m = p
            .update(&frame(q1, 0.21 + 11.0 * LVDT_M_PER_LSB))
            .expect("valid");
        assert!((m.qdot[0] - 7.0 * RESOLVER_RAD_PER_COUNT / T).abs() < 1e-9);
        assert!((m.qdot[1] + 3.0 * RESOLVER_RAD_PER_COUNT / T).abs() < 1e-9);
        assert!((m.xmdot - 11.0 * LVDT_M_PER_LSB / T).abs() < 1e-9);
        // One count per period is the velocity resolution, 0.02 rad/s.
        assert!((RESOLVER_RAD_PER_COUNT / T - 0.02045).abs() < 1e-4);
        // A sub-count motion reads as no motion.
        let q2 = [q1[0] + 0.2 * RESOLVER_RAD_PER_COUNT, q1[1]];
        let m2 = p
            .update(&frame(q2, 0.21 + 11.0 * LVDT_M_PER_LSB))
            .expect("valid");
        assert_eq!(m2.qdot[0], 0.0);
        assert_eq!(m2.xmdot, 0.0);
    }

    #[test]
    fn differences_are_over_the_controllers_own_ticks_not_the_sample_stamps() {
        // The sample stamps say 1.3 periods apart (read-time jitter): the controller does
        // not know that, it divides by T.
        let q0 = [2.0, -1.7];
        let q1 = [q0[0] + 50.0 * RESOLVER_RAD_PER_COUNT, q0[1]];
        let at = |q, t_ns| SensorFrame {
            plant_time_ns: t_ns,
            ..frame(q, 0.21)
        };
        let t = (T * 1e9) as u64;
        let mut p = path();
        p.update_at(&at(q0, 10 * t), 10, 0).expect("valid");
        let m = p
            .update_at(&at(q1, 10 * t + 13 * t / 10), 11, 0)
            .expect("valid");
        let step = quantize_angle(q1[0]) - quantize_angle(q0[0]);
        assert!(
            (m.qdot[0] - step / T).abs() < 1e-6,
            "{} vs {}",
            m.qdot[0],
            step / T
        );
        // Two ticks apart (a skipped cycle): over 2T, and the jump limit is twice as wide.
        let limit = SafetyConfig::default().max_joint_speed_rad_s * T;
        let q2 = [q1[0] + 1.5 * limit, q1[1]];
        let m = p
            .update_at(&at(q2, 0), 13, 0)
            .expect("plausible over two ticks");
        let step = quantize_angle(q2[0]) - quantize_angle(q1[0]);
        assert!((m.qdot[0] - step / (2.0 * T)).abs() < 1e-6);
        let q3 = [q2[0] + 1.5 * limit, q2[1]];
        assert!(matches!(
            p.update_at(&at(q3, 0), 14, 0),
            Err(InputFault::JointJump { joint: 1, .. })
        ));
        // The same step one tick later but read 1.6 periods after the last good read (a
        // late wake): plausible on the controller's own clock, and still differenced over T.
        let mut p = path();
        p.update_at(&at(q1, 0), 20, 1_000_000).expect("valid");
        let read = 1_000_000 + 16 * t / 10;
        let m = p
            .update_at(&at(q2, 0), 21, read)
            .expect("plausible on the read clock");
        let step = quantize_angle(q2[0]) - quantize_angle(q1[0]);
        assert!((m.qdot[0] - step / T).abs() < 1e-6);
    }

    #[test]
    fn wrap_around_at_pi_and_at_zero_counts_is_continuous() {
        // Joint 1 crosses +π (counts wrap from ~307 200 past the half revolution, decoded
        // angle jumps from +π to −π); joint 2 crosses 0 (counts wrap 0 → 614 399).
        let mut p = path();
        let q0 = [PI - 2.0 * RESOLVER_RAD_PER_COUNT, -PI / 2.0];
        let m0 = p.update(&frame(q0, 0.21)).expect("valid");
        let q1 = [PI + 3.0 * RESOLVER_RAD_PER_COUNT, -PI / 2.0];
        let f1 = frame(q1, 0.21);
        assert!(
            counts_to_angle(f1.resolver_counts[0]) < 0.0,
            "decoded angle wrapped"
        );
        let m1 = p.update(&f1).expect("valid");
        assert!(
            (m1.q[0] - quantize_angle(q1[0])).abs() < 1e-9,
            "{} vs {}",
            m1.q[0],
            q1[0]
        );
        assert!((m1.qdot[0] - 5.0 * RESOLVER_RAD_PER_COUNT / T).abs() < 1e-6);
        assert!(m1.q[0] > m0.q[0]);
        // And back down across the wrap.
        let m2 = p.update(&frame(q0, 0.21)).expect("valid");
        assert!((m2.qdot[0] + 5.0 * RESOLVER_RAD_PER_COUNT / T).abs() < 1e-6);
        // Counts wrapping past zero: the raw register goes 1 → 614 399.
        let mut p = path();
        let a = [RESOLVER_RAD_PER_COUNT, -1.7];
        p.update(&frame(a, 0.21)).expect("valid");
        let b = [-RESOLVER_RAD_PER_COUNT, -1.7];
        assert_eq!(
            frame(b, 0.21).resolver_counts[0],
            RESOLVER_COUNTS_PER_REV - 1
        );
        let m = p.update(&frame(b, 0.21)).expect("valid");
        assert!((m.qdot[0] + 2.0 * RESOLVER_RAD_PER_COUNT / T).abs() < 1e-6);
    }

    /// The rail is a rule of its own ([`crate::sanity::RailRule`], consecutive cycles,
    /// laws that use the LVDT only): the path decodes a railed code as the rail position.
    #[test]
    fn lvdt_rail_decodes_as_its_position() {
        let mut p = path();
        let mut f = frame([2.0, -1.7], 0.21);
        f.lvdt_code = 32_766;
        assert!(p.update(&f).is_ok());
        f.lvdt_code = 32_767;
        let m = p.update(&f).expect("rail decoded");
        assert!((m.xm - (0.227 + 32_767.0 * LVDT_M_PER_LSB)).abs() < 1e-15);
        assert!((m.xmdot - LVDT_M_PER_LSB / T).abs() < 1e-9);
    }

    #[test]
    fn joint_and_mass_jumps_are_faults_and_are_discarded() {
        let mut p = path();
        let q0 = [2.0, -1.7];
        let good = p.update(&frame(q0, 0.21)).expect("valid");
        // Limit: 20 rad/s × 0.5 ms = 0.01 rad per period.
        let e = p.update(&frame([2.0, -1.7 + 0.0102], 0.21)).unwrap_err();
        match e {
            InputFault::JointJump {
                joint,
                step_rad,
                limit_rad,
            } => {
                assert_eq!(joint, 2);
                assert!((step_rad - 0.0102).abs() < 2.0 * RESOLVER_RAD_PER_COUNT);
                assert!((limit_rad - 0.01).abs() < 1e-15);
            }
            other => panic!("{other:?}"),
        }
        let msg = e.to_string();
        assert!(msg.contains("joint 2") && msg.contains("0.010000"), "{msg}");
        assert_eq!(p.last(), Some(good), "fault must not move the reference");
        // Just under the limit is accepted.
        assert!(p.update(&frame([2.0 + 0.0099, -1.7], 0.21)).is_ok());
        // Mass: 5 m/s × 0.5 ms = 2.5 mm per period.
        let e = p.update(&frame([2.0 + 0.0099, -1.7], 0.2126)).unwrap_err();
        assert!(matches!(e, InputFault::MassJump { .. }), "{e}");
        assert!(e.to_string().contains("0.002500"), "{e}");
        // After reset the same jump is a first sample.
        p.reset();
        let m = p
            .update(&frame([2.0 + 0.0099, -1.7], 0.2126))
            .expect("valid");
        assert_eq!((m.qdot, m.xmdot), ([0.0; 2], 0.0));
    }

    #[test]
    fn resolver_out_of_range_and_near_singular_are_faults() {
        let mut p = path();
        let mut f = frame([2.0, -1.7], 0.21);
        f.resolver_counts[1] = RESOLVER_COUNTS_PER_REV;
        assert_eq!(
            p.update(&f).unwrap_err(),
            InputFault::ResolverOutOfRange {
                joint: 2,
                counts: RESOLVER_COUNTS_PER_REV
            }
        );
        let e = p.update(&frame([2.0, -0.04], 0.21)).unwrap_err();
        assert!(matches!(e, InputFault::NearSingular { .. }), "{e}");
        assert!(e.to_string().contains("0.05"), "{e}");
        assert!(p.update(&frame([2.0, -0.06], 0.21)).is_ok());
    }
}
