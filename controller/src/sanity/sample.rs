//! The per-sample rules on the inputs: each register in its range, each step between two
//! samples within the speed limits, the elbow away from the singularity, every decoded
//! value finite. The measurement path calls them as it decodes; a sample that fails one is
//! discarded. Pure functions of their arguments, no allocation.

use super::InputFault;
use crate::law::Measurement;
use msr_shared::config::SafetyConfig;
use msr_shared::constants::RESOLVER_COUNTS_PER_REV;
use msr_shared::wire::SensorFrame;

/// The limits of the per-sample rules (`controller.safety`).
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct SampleRules {
    max_joint_speed: f64,
    max_mass_speed: f64,
    min_abs_sin_q2: f64,
}

impl SampleRules {
    /// The speed and singularity limits of `safety`.
    pub fn new(safety: &SafetyConfig) -> Self {
        Self {
            max_joint_speed: safety.max_joint_speed_rad_s,
            max_mass_speed: safety.max_mass_speed_m_s,
            min_abs_sin_q2: safety.min_abs_sin_q2,
        }
    }

    /// Every resolver register holds a count within one revolution.
    #[inline]
    pub fn registers(&self, frame: &SensorFrame) -> Result<(), InputFault> {
        for (i, &c) in frame.resolver_counts.iter().enumerate() {
            if c >= RESOLVER_COUNTS_PER_REV {
                return Err(InputFault::ResolverOutOfRange {
                    joint: i as u8 + 1,
                    counts: c,
                });
            }
        }
        Ok(())
    }

    /// The steps from `prev` to the unwrapped angles `q` and the position `xm` are within
    /// the speed limits over `dt_s` (a backward difference above a limit is a glitch).
    #[inline]
    pub fn motion(
        &self,
        prev: &Measurement,
        q: [f64; 2],
        xm: f64,
        dt_s: f64,
    ) -> Result<(), InputFault> {
        let max_joint_step_rad = self.max_joint_speed * dt_s;
        let max_mass_step_m = self.max_mass_speed * dt_s;
        for (i, (qi, pi)) in q.iter().zip(prev.q).enumerate() {
            let step = qi - pi;
            if step.abs() > max_joint_step_rad {
                return Err(InputFault::JointJump {
                    joint: i as u8 + 1,
                    step_rad: step,
                    limit_rad: max_joint_step_rad,
                });
            }
        }
        let step = xm - prev.xm;
        if step.abs() > max_mass_step_m {
            return Err(InputFault::MassJump {
                step_m: step,
                limit_m: max_mass_step_m,
            });
        }
        Ok(())
    }

    /// The decoded sample `m` is away from the elbow singularity and finite.
    #[inline]
    pub fn decoded(&self, m: &Measurement) -> Result<(), InputFault> {
        let abs_sin_q2 = m.q[1].sin().abs();
        if abs_sin_q2 < self.min_abs_sin_q2 {
            return Err(InputFault::NearSingular {
                q2: m.q[1],
                abs_sin_q2,
                limit: self.min_abs_sin_q2,
            });
        }
        if !(m.q[0].is_finite()
            && m.q[1].is_finite()
            && m.qdot[0].is_finite()
            && m.qdot[1].is_finite()
            && m.xm.is_finite()
            && m.xmdot.is_finite())
        {
            return Err(InputFault::NonFinite);
        }
        Ok(())
    }
}
