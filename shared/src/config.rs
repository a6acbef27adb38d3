//! Typed configuration, validated once at load with errors that name the field and the
//! allowed range.
//!
//! One TOML document, a *scenario*, configures a whole run: the plant and its devices,
//! the controller, timing and real-time settings. The bench writes the resolved scenario
//! into the run folder and hands the same file to both processes, so they can never
//! disagree. Every table and field has a default (docs/model.md §2–§4), so a file need only
//! name what it changes; unknown fields are refused.

use crate::check::invalid;
pub use crate::check::{ConfigError, check_pos, check_range};
use crate::constants::*;
use crate::keys;
pub use crate::plant_config::PlantConfig;
use crate::seconds::Seconds;
use serde::{Deserialize, Serialize};
use std::path::Path;

/// How plant time relates to wall-clock time.
#[derive(
    Debug, Clone, Copy, PartialEq, Eq, Serialize, Deserialize, Default, schemars::JsonSchema,
)]
#[serde(rename_all = "lowercase")]
pub enum TimeMode {
    /// The plant follows the wall clock; the controller runs on its own timer.
    #[default]
    Realtime,
    /// The plant advances exactly one control period per command; deterministic.
    Lockstep,
}

impl TimeMode {
    /// Lower-case name.
    pub fn name(self) -> &'static str {
        match self {
            Self::Realtime => "realtime",
            Self::Lockstep => "lockstep",
        }
    }
}

impl std::str::FromStr for TimeMode {
    type Err = ConfigError;
    fn from_str(s: &str) -> Result<Self, Self::Err> {
        match s {
            "realtime" => Ok(Self::Realtime),
            "lockstep" => Ok(Self::Lockstep),
            other => Err(invalid(
                "mode",
                format!("{other:?}"),
                "\"realtime\" or \"lockstep\"",
            )),
        }
    }
}

/// Timing shared by both processes.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize, schemars::JsonSchema)]
#[serde(deny_unknown_fields, default)]
pub struct TimingConfig {
    /// Control period T, s (0.5 ms = 2 kHz).
    pub control_period_s: f64,
    /// Plant RK4 substep h, s (50 µs). The control period must be a whole multiple of it.
    pub substep_s: f64,
    /// Realtime only: the plant's longest sleep between wakes, s (it also wakes at least
    /// four times per control period; see docs/model.md §3.1).
    pub plant_period_s: f64,
    /// Lockstep timing model: the controller reads this long after each tick, s (0:
    /// ideal timing, the read is at the tick). Must leave room for `compute_delay_s`
    /// within the period.
    pub read_delay_s: f64,
    /// Lockstep timing model: the command acts this long after the read, s (the
    /// controller's compute and send time; 0: ideal timing).
    pub compute_delay_s: f64,
    /// Lockstep timing model with per-cycle delays drawn (seeded) from measured
    /// distributions instead of the fixed `read_delay_s` and `compute_delay_s`
    /// (`msr-hil run --timing-from latency.json` fills it from a measurement).
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub delay_model: Option<DelayModel>,
}

/// Per-cycle delays of the lockstep timing model: each cycle's read delay and compute
/// delay are drawn from distributions given by their quantiles (min, p50, p99, p99.9,
/// max), linear between them, with a seeded generator, so a run is reproducible. A draw
/// that would not leave the command acting within its period is cut to fit.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize, schemars::JsonSchema)]
#[serde(deny_unknown_fields)]
pub struct DelayModel {
    /// Seed of the draws.
    #[serde(default = "one")]
    pub seed: u64,
    /// Read delay after the tick, s: [min, p50, p99, p99.9, max].
    pub read_delay_s: [f64; 5],
    /// Action after the read, s: [min, p50, p99, p99.9, max].
    pub compute_delay_s: [f64; 5],
}

fn one() -> u64 {
    1
}

/// The cumulative probabilities of [`DelayModel`]'s quantiles.
pub const DELAY_QUANTILES: [f64; 5] = [0.0, 0.5, 0.99, 0.999, 1.0];

impl DelayModel {
    /// The delay at probability `u` in [0, 1] of quantiles `q` (linear between them), s.
    pub fn at(q: &[f64; 5], u: f64) -> f64 {
        let u = u.clamp(0.0, 1.0);
        for i in 1..5 {
            if u <= DELAY_QUANTILES[i] {
                let (p0, p1) = (DELAY_QUANTILES[i - 1], DELAY_QUANTILES[i]);
                return q[i - 1] + (q[i] - q[i - 1]) * (u - p0) / (p1 - p0);
            }
        }
        q[4]
    }

    /// The model of a `latency.json` written by `msr-hil latency`: the read delay is the
    /// bench's wake lateness plus its sample age at read, the compute delay its sensor to
    /// actuation (read to action), both at their measured quantiles.
    pub fn from_latency_json(j: &serde_json::Value, seed: u64) -> Result<Self, String> {
        let q = |key: &str| -> Result<[f64; 5], String> {
            let o = &j["bench"][key];
            let mut out = [0.0; 5];
            for (slot, name) in out.iter_mut().zip(["min", "p50", "p99", "p999", "max"]) {
                *slot = o[name]
                    .as_f64()
                    .ok_or_else(|| format!("bench.{key}.{name} is missing or not a number"))?
                    * 1e-9;
            }
            Ok(out)
        };
        let wake = q("wake_lateness")?;
        let age = q("sample_age")?;
        let mut read = [0.0; 5];
        for i in 0..5 {
            read[i] = wake[i] + age[i];
        }
        let m = Self {
            seed,
            read_delay_s: read,
            compute_delay_s: q("sensor_to_actuation")?,
        };
        m.validate().map_err(|e| e.to_string())?;
        Ok(m)
    }

    fn validate(&self) -> Result<(), ConfigError> {
        for (key, q) in [
            (&keys::DELAY_READ, &self.read_delay_s),
            (&keys::DELAY_COMPUTE, &self.compute_delay_s),
        ] {
            for (i, &v) in q.iter().enumerate() {
                // The quantiles are named as one key (the array), not per element.
                key.check(v)?;
                if i > 0 && v < q[i - 1] {
                    return Err(invalid(key.path, format!("{q:?}"), key.also));
                }
            }
        }
        Ok(())
    }
}

impl Default for TimingConfig {
    fn default() -> Self {
        Self {
            control_period_s: DEFAULT_CONTROL_PERIOD_S,
            substep_s: DEFAULT_SUBSTEP_S,
            plant_period_s: 0.25e-3,
            read_delay_s: 0.0,
            compute_delay_s: 0.0,
            delay_model: None,
        }
    }
}

impl TimingConfig {
    /// Plant substeps per control period.
    pub fn substeps_per_period(&self) -> u32 {
        (self.control_period_s / self.substep_s).round() as u32
    }
    /// Control rate, Hz.
    pub fn control_rate_hz(&self) -> f64 {
        1.0 / self.control_period_s
    }
    fn validate(&self) -> Result<(), ConfigError> {
        keys::CONTROL_PERIOD.check(self.control_period_s)?;
        keys::SUBSTEP.check(self.substep_s)?;
        keys::PLANT_PERIOD.check(self.plant_period_s)?;
        check_range(
            keys::READ_DELAY.path,
            self.read_delay_s,
            0.0,
            self.control_period_s,
        )?;
        check_range(
            keys::COMPUTE_DELAY.path,
            self.compute_delay_s,
            0.0,
            self.control_period_s,
        )?;
        if let Some(m) = &self.delay_model {
            m.validate()?;
            if self.read_delay_s != 0.0 || self.compute_delay_s != 0.0 {
                return Err(invalid(
                    "timing.delay_model",
                    "set",
                    "either timing.delay_model or the fixed timing.read_delay_s / timing.compute_delay_s, not both",
                ));
            }
        }
        if self.read_delay_s + self.compute_delay_s >= self.control_period_s {
            return Err(invalid(
                keys::COMPUTE_DELAY.path,
                self.compute_delay_s,
                &format!(
                    "< timing.control_period_s − timing.read_delay_s = {} s (the command must act within its period)",
                    self.control_period_s - self.read_delay_s
                ),
            ));
        }
        let n = self.control_period_s / self.substep_s;
        if n < 0.999 || (n - n.round()).abs() > 1e-6 {
            return Err(invalid(
                keys::SUBSTEP.path,
                self.substep_s,
                &format!(
                    "a divisor of timing.control_period_s = {} s (a whole number of substeps per period)",
                    self.control_period_s
                ),
            ));
        }
        Ok(())
    }
}

/// The emulated devices (amplifiers, LVDT, watchdog).
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize, schemars::JsonSchema)]
#[serde(deny_unknown_fields, default)]
pub struct DeviceConfig {
    /// Amplifier torque limits (base, elbow), N·m.
    pub torque_limit_nm: [f64; 2],
    /// First-order torque bandwidth of the amplifiers, Hz; 0 = ideal (instant) torque.
    pub amp_bandwidth_hz: f64,
    /// LVDT noise standard deviation, m; 0 = none.
    pub lvdt_noise_m: f64,
    /// Seed of the sensor-noise generator.
    pub noise_seed: u64,
    /// Command watchdog: disable and latch the amplifiers when no fresh command has
    /// arrived for this long, s. Default 0.25 s (see [`DEFAULT_WATCHDOG_TIMEOUT_S`]).
    pub watchdog_timeout_s: f64,
    /// Amplifier/DAC delay, s: a command acts this long after its send instant
    /// (0..=0.01; default 0, the command acts at the instant it is written).
    pub amp_delay_s: f64,
}

impl Default for DeviceConfig {
    fn default() -> Self {
        Self {
            torque_limit_nm: MOTOR_TORQUE_LIMIT_NM,
            amp_bandwidth_hz: 0.0,
            lvdt_noise_m: 0.0,
            noise_seed: 1,
            watchdog_timeout_s: DEFAULT_WATCHDOG_TIMEOUT_S,
            amp_delay_s: 0.0,
        }
    }
}

impl DeviceConfig {
    fn validate(&self) -> Result<(), ConfigError> {
        keys::DEV_TORQUE_LIMIT.check_each(&self.torque_limit_nm)?;
        keys::AMP_BANDWIDTH.check(self.amp_bandwidth_hz)?;
        keys::LVDT_NOISE.check(self.lvdt_noise_m)?;
        keys::AMP_DELAY.check(self.amp_delay_s)?;
        keys::WATCHDOG.check(self.watchdog_timeout_s)?;
        Ok(())
    }
}

/// Which control law the controller runs, and the one table of what each law is: its
/// name (scenario `controller.law`, summaries), its telemetry code
/// ([`crate::wire::ControllerTelemetry::law`]), what it needs measured and whether it
/// adapts estimates. Adding a law adds a variant and its row in [`LawKind::info`] (the
/// compiler asks for it) and its implementation in `controller/src/law/`.
#[derive(
    Debug, Clone, Copy, PartialEq, Eq, Serialize, Deserialize, Default, schemars::JsonSchema,
)]
#[serde(rename_all = "lowercase")]
#[repr(u32)]
pub enum LawKind {
    /// The paper's adaptive Lyapunov-based law (docs/model.md §2).
    #[default]
    Adaptive = 0,
    /// Task-space PD set-point baseline F = Kp(xd − xr) − Kd ẋr, its gains in
    /// `[controller.pd]` ([`PdConfig`]).
    Pd = 1,
}

/// What a law is, beyond its computation: see [`LawKind::info`].
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub struct LawInfo {
    /// Lower-case name, as in a scenario's `controller.law` and a summary's `controller`.
    pub name: &'static str,
    /// Whether the law uses the LVDT's mass position for control. Only then do the
    /// mass-side input rules (the LVDT rail, the resolver/LVDT cross-check, a frozen
    /// register judged by the contact coupling) stop a run: the PD baseline's approach
    /// pushes the mass past the LVDT's range for a while.
    pub uses_lvdt: bool,
    /// Whether the law adapts estimates (θ̂dk, θ̂r) and runs the mass-error filter; a law
    /// that does not reports the configured initial estimates and a zero filter.
    pub adapts: bool,
    /// Whether live tuning's gains (`controller.gains`, [`crate::tuning::PARAMS`]) drive
    /// the law. Where they do not, the controller refuses a live change of them (only the
    /// torque limits are tuned), rather than take a change that changes nothing.
    pub tunes_gains: bool,
}

impl LawKind {
    /// Every law, in code order.
    pub const ALL: [LawKind; 2] = [LawKind::Adaptive, LawKind::Pd];

    /// The law's row of the table.
    pub const fn info(self) -> LawInfo {
        match self {
            Self::Adaptive => LawInfo {
                name: "adaptive",
                uses_lvdt: true,
                adapts: true,
                tunes_gains: true,
            },
            Self::Pd => LawInfo {
                name: "pd",
                uses_lvdt: false,
                adapts: false,
                tunes_gains: false,
            },
        }
    }

    /// Lower-case name.
    pub const fn name(self) -> &'static str {
        self.info().name
    }

    /// The code in telemetry (`ControllerTelemetry::law`); recorded files keep it.
    pub const fn code(self) -> u32 {
        self as u32
    }

    /// The law of telemetry code `code`, if any.
    pub fn from_code(code: u32) -> Option<Self> {
        Self::ALL.into_iter().find(|k| k.code() == code)
    }

    /// The law named `name` (as [`LawKind::name`] gives it), if any.
    pub fn from_name(name: &str) -> Option<Self> {
        Self::ALL.into_iter().find(|k| k.name() == name)
    }
}

/// The paper's gains (35) and adaptation gains (36).
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize, schemars::JsonSchema)]
#[serde(deny_unknown_fields, default)]
pub struct Gains {
    /// k1.
    pub k1: f64,
    /// k2.
    pub k2: f64,
    /// k3 = diag(k3[0], k3[1]).
    pub k3: [f64; 2],
    /// α1.
    pub alpha1: f64,
    /// α2.
    pub alpha2: f64,
    /// α3.
    pub alpha3: f64,
    /// α = diag(α[0], α[1]).
    pub alpha: [f64; 2],
    /// Γ.
    pub gamma: f64,
    /// Γr = diag(...), 10 entries.
    pub gamma_r: [f64; 10],
}

impl Default for Gains {
    fn default() -> Self {
        Self {
            k1: 0.18,
            k2: 0.9,
            k3: [185.0, 170.0],
            alpha1: 45.0,
            alpha2: 8.0,
            alpha3: 0.01,
            alpha: [60.0, 90.0],
            gamma: 90.0,
            gamma_r: [
                4.01e12, 1.2e7, 0.2, 3.3e12, 6e6, 0.1, 2.4e11, 7e5, 0.1, 2.35e11,
            ],
        }
    }
}

impl Gains {
    /// Validates every gain (also used for live tuning).
    pub fn validate(&self) -> Result<(), ConfigError> {
        keys::GAIN_K1.check(self.k1)?;
        keys::GAIN_K2.check(self.k2)?;
        for i in 0..2 {
            keys::GAIN_K3.check_at(i, self.k3[i])?;
            keys::GAIN_ALPHA.check_at(i, self.alpha[i])?;
        }
        keys::GAIN_ALPHA1.check(self.alpha1)?;
        keys::GAIN_ALPHA2.check(self.alpha2)?;
        keys::GAIN_ALPHA3.check(self.alpha3)?;
        keys::GAIN_GAMMA.check(self.gamma)?;
        keys::GAIN_GAMMA_R.check_each(&self.gamma_r)?;
        Ok(())
    }
}

/// The PD baseline's gains (`[controller.pd]`): `F = Kp (xd − xr) − Kd ẋr`, Kp and Kd
/// diagonal. The defaults are those the baseline has always run with, the paper's gains
/// seen as a PD law: Kp = k3·α (element-wise) and Kd = k3 of [`Gains::default`], i.e.
/// Kp = (11 100, 15 300) N/m, Kd = (185, 170) N·s/m.
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize, schemars::JsonSchema)]
#[serde(deny_unknown_fields, default)]
pub struct PdConfig {
    /// Kp = diag(kp[0], kp[1]), N/m, each in [0, 1e9].
    pub kp: [f64; 2],
    /// Kd = diag(kd[0], kd[1]), N·s/m, each in (0, 1e5].
    pub kd: [f64; 2],
}

impl Default for PdConfig {
    fn default() -> Self {
        let g = Gains::default();
        Self {
            kp: [g.k3[0] * g.alpha[0], g.k3[1] * g.alpha[1]],
            kd: g.k3,
        }
    }
}

impl PdConfig {
    fn validate(&self) -> Result<(), ConfigError> {
        for i in 0..2 {
            keys::PD_KP.check_at(i, self.kp[i])?;
            keys::PD_KD.check_at(i, self.kd[i])?;
        }
        Ok(())
    }
}

/// What the controller does when deadlines are overrun.
#[derive(
    Debug, Clone, Copy, PartialEq, Eq, Serialize, Deserialize, Default, schemars::JsonSchema,
)]
#[serde(rename_all = "kebab-case")]
pub enum OverrunPolicy {
    /// Count overruns and keep running.
    #[default]
    Count,
    /// Safe stop once `max_overruns` is exceeded.
    SafeStop,
}

/// Input sanity checks and stop conditions of the controller.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize, schemars::JsonSchema)]
#[serde(deny_unknown_fields, default)]
pub struct SafetyConfig {
    /// Safe stop after this many consecutive cycles without a new sensor frame (realtime).
    pub stale_cycles: u32,
    /// Lockstep: safe stop when no frame arrives for this long (wall clock), s.
    pub lockstep_timeout_s: f64,
    /// Largest believable joint speed, rad/s (a larger backward difference is a glitch).
    pub max_joint_speed_rad_s: f64,
    /// Largest believable mass speed, m/s.
    pub max_mass_speed_m_s: f64,
    /// Smallest |sin q2| accepted (distance from the elbow singularity).
    pub min_abs_sin_q2: f64,
    /// Consecutive cycles an LVDT reading may sit on a rail (the mass beyond the sensor's
    /// ±50.8 mm range) before the adaptive law safe-stops. A jump onto a rail (open
    /// circuit) is caught at once by the mass-speed check. The PD law does not use xm and
    /// ignores the rail. Default 400 (0.2 s at 2 kHz): the paper run's impact overshoot
    /// reaches the top rail (about 46 mm past xmd against 45.8 mm of range) for tens of
    /// milliseconds in realtime runs, and that must not stop the experiment.
    pub lvdt_rail_max_cycles: u32,
    /// Overrun handling.
    pub overrun_policy: OverrunPolicy,
    /// With `safe-stop`, the number of overruns tolerated.
    pub max_overruns: u64,
    /// The cross-check of the resolvers against the LVDT (adaptive law only).
    pub cross_check: CrossCheckConfig,
}

/// The cross-check of the tip position from the resolvers against the mass position from
/// the LVDT (docs/model.md §9). The contact force the mass's own motion implies, from a
/// nominal model of the mass and spring, says whether something is pushing it; when it is,
/// the measured tip must be at the mass, within `max_gap_m` behind it; it may never be
/// more than `max_penetration_m` inside it. A disagreement for `cycles` consecutive fresh
/// frames is a safe stop (`sensor-mismatch`).
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize, schemars::JsonSchema)]
#[serde(deny_unknown_fields, default)]
pub struct CrossCheckConfig {
    /// Run the cross-check.
    pub enabled: bool,
    /// Nominal mass of the test article, kg (default 2.0, the bench's mass).
    pub mass_kg: f64,
    /// Nominal spring stiffness, N/m (default 1500).
    pub spring_n_per_m: f64,
    /// Implied force above which the mass counts as pushed, N (default 20; the spring
    /// holds 45 N at the set point).
    pub push_force_n: f64,
    /// Largest gap between the measured tip and the mass while the mass is pushed, m
    /// (default 1 mm).
    pub max_gap_m: f64,
    /// Largest measured penetration of the tip into the mass, m (default 5 mm, about
    /// 1500 N of contact force at the bench's stiffness).
    pub max_penetration_m: f64,
    /// Consecutive fresh frames of disagreement before the safe stop (default 4).
    pub cycles: u32,
}

impl Default for CrossCheckConfig {
    fn default() -> Self {
        Self {
            enabled: true,
            mass_kg: M_KG,
            spring_n_per_m: KS_N_PER_M,
            push_force_n: 20.0,
            max_gap_m: 1e-3,
            max_penetration_m: 5e-3,
            cycles: 4,
        }
    }
}

impl CrossCheckConfig {
    fn validate(&self) -> Result<(), ConfigError> {
        keys::CROSS_CHECK_MASS.check(self.mass_kg)?;
        keys::CROSS_CHECK_SPRING.check(self.spring_n_per_m)?;
        keys::CROSS_CHECK_PUSH.check(self.push_force_n)?;
        keys::CROSS_CHECK_GAP.check(self.max_gap_m)?;
        keys::CROSS_CHECK_PENETRATION.check(self.max_penetration_m)?;
        keys::CROSS_CHECK_CYCLES.check_int(u64::from(self.cycles))
    }
}

impl Default for SafetyConfig {
    fn default() -> Self {
        Self {
            stale_cycles: 100,
            lockstep_timeout_s: 2.0,
            max_joint_speed_rad_s: 20.0,
            max_mass_speed_m_s: 5.0,
            min_abs_sin_q2: 0.05,
            lvdt_rail_max_cycles: 400,
            overrun_policy: OverrunPolicy::Count,
            max_overruns: 100,
            cross_check: CrossCheckConfig::default(),
        }
    }
}

impl SafetyConfig {
    fn validate(&self) -> Result<(), ConfigError> {
        keys::STALE_CYCLES.check_int(u64::from(self.stale_cycles))?;
        keys::LOCKSTEP_TIMEOUT.check(self.lockstep_timeout_s)?;
        keys::MAX_JOINT_SPEED.check(self.max_joint_speed_rad_s)?;
        keys::MAX_MASS_SPEED.check(self.max_mass_speed_m_s)?;
        keys::MIN_ABS_SIN_Q2.check(self.min_abs_sin_q2)?;
        keys::LVDT_RAIL_CYCLES.check_int(u64::from(self.lvdt_rail_max_cycles))?;
        self.cross_check.validate()
    }
}

/// The controller: law, each law's gains, set points, estimates, limits, safety. The
/// adaptive law's configuration is `gains` and the estimates' fields; the PD law's is
/// `pd`; the set points, link lengths, limits and safety are every law's.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize, schemars::JsonSchema)]
#[serde(deny_unknown_fields, default)]
pub struct ControllerConfig {
    /// Which law.
    pub law: LawKind,
    /// The adaptive law's gains (also what live tuning sets).
    pub gains: Gains,
    /// The PD law's gains.
    pub pd: PdConfig,
    /// Mass set point xmd, m.
    pub xmd: f64,
    /// Tip set point along X2, m.
    pub xrd2: f64,
    /// Known spring rest position, m.
    pub x0: f64,
    /// Known link lengths, m.
    pub l1: f64,
    /// Known link 2 length, m.
    pub l2: f64,
    /// Initial θ̂dk.
    pub theta_dk0: f64,
    /// Projection bounds of θ̂dk.
    pub theta_dk_bounds: [f64; 2],
    /// Boundary-layer width of the smooth projection (R7).
    pub theta_dk_layer: f64,
    /// Initial θ̂r (default: 0.5 × the true θr of docs/model.md §4).
    pub theta_r0: [f64; 10],
    /// Lower box bounds of θ̂r.
    pub theta_r_lo: [f64; 10],
    /// Upper box bounds of θ̂r (default: 20 × the true θr).
    pub theta_r_hi: [f64; 10],
    /// Initial filter state ef(0).
    pub ef0: f64,
    /// Include ∂proj/∂θ̂dk in (38).
    pub use_projection_derivative: bool,
    /// Run the adaptive updates (false freezes the estimates).
    pub adapt: bool,
    /// Motor torque limits, N·m.
    pub torque_limit_nm: [f64; 2],
    /// Tighter artificial limit, N·m, or none.
    pub artificial_limit_nm: Option<[f64; 2]>,
    /// Input checks and stop conditions.
    pub safety: SafetyConfig,
}

impl Default for ControllerConfig {
    fn default() -> Self {
        let thr = THETA_R_TRUE;
        Self {
            law: LawKind::Adaptive,
            gains: Gains::default(),
            pd: PdConfig::default(),
            xmd: XMD_M,
            xrd2: XRD2_M,
            x0: X0_M,
            l1: L1_M,
            l2: L2_M,
            theta_dk0: 0.5 * THETA_DK_TRUE,
            theta_dk_bounds: [0.0, 0.05],
            theta_dk_layer: 0.001,
            theta_r0: thr.map(|t| 0.5 * t),
            theta_r_lo: [0.0; 10],
            theta_r_hi: thr.map(|t| 20.0 * t),
            ef0: 0.0,
            use_projection_derivative: true,
            adapt: true,
            torque_limit_nm: MOTOR_TORQUE_LIMIT_NM,
            artificial_limit_nm: Some(ARTIFICIAL_TORQUE_LIMIT_NM),
            safety: SafetyConfig::default(),
        }
    }
}

impl ControllerConfig {
    /// The saturation level per joint: min(motor limit, artificial limit).
    pub fn saturation_nm(&self) -> [f64; 2] {
        match self.artificial_limit_nm {
            Some(a) => [
                self.torque_limit_nm[0].min(a[0]),
                self.torque_limit_nm[1].min(a[1]),
            ],
            None => self.torque_limit_nm,
        }
    }
    fn validate(&self) -> Result<(), ConfigError> {
        self.gains.validate()?;
        self.pd.validate()?;
        keys::XMD.check(self.xmd)?;
        keys::XRD2.check(self.xrd2)?;
        keys::CTRL_X0.check(self.x0)?;
        keys::CTRL_L1.check(self.l1)?;
        keys::CTRL_L2.check(self.l2)?;
        let [lo, hi] = self.theta_dk_bounds;
        if !(lo.is_finite() && hi.is_finite() && lo < hi) {
            return Err(invalid(
                keys::THETA_DK_BOUNDS.path,
                format!("{:?}", self.theta_dk_bounds),
                "[lo, hi] with lo < hi, finite",
            ));
        }
        check_range(
            keys::THETA_DK_LAYER.path,
            self.theta_dk_layer,
            0.0,
            (hi - lo) / 2.0,
        )?;
        check_range(keys::THETA_DK0.path, self.theta_dk0, lo, hi)?;
        for i in 0..10 {
            let (l, h) = (self.theta_r_lo[i], self.theta_r_hi[i]);
            if !(l.is_finite() && h.is_finite() && l <= h) {
                return Err(invalid(
                    &format!("controller.theta_r_lo[{i}] / theta_r_hi[{i}]"),
                    format!("[{l}, {h}]"),
                    "finite bounds with lo ≤ hi",
                ));
            }
            check_range(
                &format!("{}[{i}]", keys::THETA_R0.path),
                self.theta_r0[i],
                l,
                h,
            )?;
        }
        keys::EF0.check(self.ef0)?;
        for i in 0..2 {
            keys::CTRL_TORQUE_LIMIT.check_at(i, self.torque_limit_nm[i])?;
            if let Some(a) = self.artificial_limit_nm {
                keys::ARTIFICIAL_LIMIT.check_at(i, a[i])?;
            }
        }
        self.safety.validate()
    }
}

/// Real-time settings of one process.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize, Default, schemars::JsonSchema)]
#[serde(deny_unknown_fields, default)]
pub struct RtConfig {
    /// SCHED_FIFO priority 1–99; 0 keeps SCHED_OTHER. Both modes: in lockstep it keeps the
    /// loop's hand-offs fast on a busy box, and the recorder's receiving thread runs one
    /// above the higher of the two so the loop cannot starve it (see [`crate::rt::apply`]).
    pub priority: u8,
    /// CPU to pin to, or none.
    pub cpu: Option<usize>,
    /// mlockall(MCL_CURRENT | MCL_FUTURE).
    pub lock_memory: bool,
    /// Hold /dev/cpu_dma_latency at 0 µs while running.
    pub dma_latency: bool,
}

impl RtConfig {
    /// Validates the settings of the table `field` (`rt.plant` or `rt.controller`), each
    /// key as [`keys::RT_PLANT_PRIORITY`] and [`keys::RT_PLANT_CPU`] declare it.
    fn validate(&self, field: &str) -> Result<(), ConfigError> {
        let priority = keys::RT_PLANT_PRIORITY;
        priority.check_int_named(&priority.in_section(field), u64::from(self.priority))?;
        if let Some(c) = self.cpu {
            let cpu = keys::RT_PLANT_CPU;
            cpu.check_int_named(&cpu.in_section(field), c as u64)?;
        }
        Ok(())
    }
}

/// Real-time settings of both processes.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize, schemars::JsonSchema)]
#[serde(deny_unknown_fields, default)]
pub struct RtSettings {
    /// The plant daemon.
    pub plant: RtConfig,
    /// The controller.
    pub controller: RtConfig,
}

impl Default for RtSettings {
    fn default() -> Self {
        Self {
            plant: RtConfig {
                priority: 70,
                cpu: Some(0),
                lock_memory: true,
                dma_latency: true,
            },
            controller: RtConfig {
                priority: 80,
                cpu: Some(1),
                lock_memory: true,
                dma_latency: true,
            },
        }
    }
}

/// A whole run's configuration.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize, schemars::JsonSchema)]
#[serde(deny_unknown_fields, default)]
pub struct Scenario {
    /// Short name.
    pub name: String,
    /// One line shown by `msr-hil scenarios`.
    pub description: String,
    /// Time mode.
    pub mode: TimeMode,
    /// Run length, s.
    pub duration_s: f64,
    /// Timing.
    pub timing: TimingConfig,
    /// Plant.
    pub plant: PlantConfig,
    /// Devices.
    pub devices: DeviceConfig,
    /// Controller: our controller's configuration. When the `[controller]` table is not
    /// ours (a law or a field our controller does not read: a controller of the user's),
    /// this holds only what the bench reads of it (set points, link lengths, limits; the
    /// defaults where those do not parse) and [`Scenario::controller_table`] the table.
    pub controller: ControllerConfig,
    /// A `[controller]` table that is not our controller's, as given (over our defaults):
    /// passed through untouched in the run's scenario file to the controller under test,
    /// which reads and checks it itself. `None` when the table is ours.
    #[serde(skip)]
    pub controller_table: Option<toml::Table>,
    /// Why the `[controller]` table is not ours (the parse error our controller gives),
    /// with [`Scenario::controller_table`].
    #[serde(skip)]
    pub controller_error: Option<String>,
    /// Real-time settings.
    pub rt: RtSettings,
    /// Named plant states a standing daemon can be reset to (`[states.NAME]`, see
    /// [`crate::states`]).
    #[serde(skip_serializing_if = "std::collections::BTreeMap::is_empty")]
    pub states: std::collections::BTreeMap<String, crate::states::NamedState>,
    /// Scripted faults (`[[faults]]` tables, see `crate::faults`), parsed and validated
    /// at load; written back as tables.
    #[serde(with = "crate::faults::table::serde_faults")]
    #[schemars(schema_with = "crate::schema::faults_schema")]
    pub faults: Vec<crate::faults::FaultSpec>,
    /// Set when `--config` files changed this scenario: its base, the files and what they
    /// changed (see [`crate::overrides`]); absent for a scenario as defined. Written by
    /// the bench into a run's scenario, never set by hand: not in the schema.
    #[serde(skip_serializing_if = "Option::is_none")]
    #[schemars(skip)]
    pub overridden: Option<crate::overridden::Overridden>,
}

impl Default for Scenario {
    fn default() -> Self {
        Self {
            name: "paper".into(),
            description: "The paper's experiment: docs/model.md §4 plant with bench dissipation, paper gains, adaptive law, limit (60, 15) N·m".into(),
            mode: TimeMode::Realtime,
            duration_s: 10.0,
            timing: TimingConfig::default(),
            plant: PlantConfig::default(),
            devices: DeviceConfig::default(),
            controller: ControllerConfig::default(),
            controller_table: None,
            controller_error: None,
            rt: RtSettings::default(),
            states: std::collections::BTreeMap::new(),
            faults: Vec::new(),
            overridden: None,
        }
    }
}

/// The range of a run's length, `duration_s` (and of every option that sets it), s: the
/// key's own range ([`keys::DURATION`]).
pub const DURATION_S: Seconds = match keys::DURATION.allowed {
    keys::Allowed::Range(lo, hi) => Seconds::between(lo, hi),
    _ => panic!("duration_s is a range"),
};

/// Names of the built-in scenarios, in display order.
pub const BUILTIN_SCENARIOS: [&str; 3] = ["paper", "paper-lossless", "pd-baseline"];

impl Scenario {
    /// A built-in scenario by name.
    pub fn builtin(name: &str) -> Result<Self, ConfigError> {
        let mut s = Scenario::default();
        match name {
            "paper" => {}
            "paper-lossless" => {
                s.name = name.into();
                s.description = "The paper's exact loss-free model (no contact or mass damping): the mass is allowed to bounce".into();
                s.plant.lossless = true;
            }
            "pd-baseline" => {
                s.name = name.into();
                s.description = "Task-space PD set-point law ([controller.pd]; by default Kp = k3·α, Kd = k3 of the paper's gains) on the paper plant: leaves a spring-load bias".into();
                s.controller.law = LawKind::Pd;
            }
            other => {
                return Err(ConfigError::UnknownScenario {
                    name: other.into(),
                    known: BUILTIN_SCENARIOS.join(", "),
                });
            }
        }
        Ok(s)
    }

    /// Parses and validates a scenario from TOML text. Fields not given take their
    /// defaults (those of the `paper` scenario): the text is merged onto the default
    /// scenario exactly as overrides are ([`Scenario::with_overrides`]), so a table that
    /// names some of its fields keeps the defaults of the others.
    pub fn from_toml_str(text: &str, origin: &str) -> Result<Self, ConfigError> {
        Scenario::default().with_overrides(text, origin)
    }

    /// The scenario of `table` whose `[controller]` table is not ours (`error`: why our
    /// parse refused it): the rest parsed as usual, the controller table kept for the
    /// controller under test ([`Scenario::controller_table`]). `error` itself when the
    /// rest does not parse either (the fault is not, or not only, in the controller
    /// table).
    fn with_foreign_controller(mut table: toml::Table, error: &str) -> Result<Self, String> {
        let Some(toml::Value::Table(given)) = table.remove("controller") else {
            return Err(error.to_string());
        };
        let mut s: Scenario = table.try_into().map_err(|_| error.to_string())?;
        let ours = toml::Table::try_from(ControllerConfig::default()).map_err(|e| e.to_string())?;
        // What the bench reads of it: each field of ours that parses as ours.
        let mut common = ours.clone();
        for (k, v) in &given {
            if !ours.contains_key(k) {
                continue;
            }
            let mut t = common.clone();
            t.insert(k.clone(), v.clone());
            if t.clone().try_into::<ControllerConfig>().is_ok() {
                common = t;
            }
        }
        s.controller = common
            .try_into()
            .map_err(|e: toml::de::Error| e.to_string())?;
        let mut passed = ours;
        merge(&mut passed, given);
        s.controller_table = Some(passed);
        s.controller_error = Some(error.to_string());
        Ok(s)
    }

    /// Checks that the `[controller]` table is our controller's: the error our
    /// controller gives for it otherwise (for a run of ours, refused before it starts).
    pub fn check_own_controller(&self) -> Result<(), ConfigError> {
        match &self.controller_error {
            Some(e) => Err(ConfigError::Parse {
                origin: format!("scenario {:?}", self.name),
                message: format!(
                    "{e}\n(the [controller] table is not this controller's; a controller of your own reads its own table: `msr-hil run --controller CMD`)"
                ),
            }),
            None => Ok(()),
        }
    }

    /// The scenario as a TOML table, a passed-through controller table in it.
    fn to_table(&self) -> Result<toml::Table, toml::ser::Error> {
        let mut t = toml::Table::try_from(self)?;
        if let Some(c) = &self.controller_table {
            t.insert("controller".into(), toml::Value::Table(c.clone()));
        }
        Ok(t)
    }

    /// Loads a built-in scenario by name, or a TOML file when `name_or_path` ends in
    /// `.toml` or names an existing file.
    pub fn resolve(name_or_path: &str) -> Result<Self, ConfigError> {
        if name_or_path.ends_with(".toml") || Path::new(name_or_path).is_file() {
            Self::load(Path::new(name_or_path))
        } else {
            Self::builtin(name_or_path)
        }
    }

    /// Loads a scenario file.
    pub fn load(path: &Path) -> Result<Self, ConfigError> {
        let text = std::fs::read_to_string(path).map_err(|e| ConfigError::Io {
            path: path.display().to_string(),
            message: e.to_string(),
        })?;
        Self::from_toml_str(&text, &path.display().to_string())
    }

    /// Applies a partial TOML document of overrides on top of this scenario (tables merge
    /// recursively, values replace) and validates the result. This is how every scenario
    /// is read (a scenario file is overrides of the default scenario): a field a table
    /// does not name keeps this scenario's value, and an array of another length than
    /// its field's is refused, naming the field and the length.
    pub fn with_overrides(&self, text: &str, origin: &str) -> Result<Self, ConfigError> {
        let parse_err = |e: &dyn std::fmt::Display| ConfigError::Parse {
            origin: origin.into(),
            message: e.to_string().trim_end().to_string(),
        };
        let base = self.to_table().map_err(|e| parse_err(&e))?;
        let mut merged = base.clone();
        let over: toml::Table = toml::from_str(text).map_err(|e| parse_err(&e))?;
        merge(&mut merged, over.clone());
        let s: Scenario = match merged.clone().try_into() {
            Ok(s) => s,
            Err(e) => {
                // An array of another length than its field's: named as such (a shorter
                // one, which cannot be read even leniently, by the reader's own error).
                if let Some(wrong) = array_lengths(&over, &merged) {
                    return Err(wrong);
                }
                if first_length_mismatch(&over, &base, "").is_some() {
                    return Err(parse_err(&e));
                }
                // Not ours as a whole: perhaps a controller table of another controller,
                // passed through; the rest is still ours and checked as ours.
                Self::with_foreign_controller(merged, e.to_string().trim_end())
                    .map_err(|m| parse_err(&m))?
            }
        };
        s.validate()?;
        Ok(s)
    }

    /// The scenario as TOML (round-trips through [`Scenario::from_toml_str`]).
    pub fn to_toml(&self) -> String {
        let text = match &self.controller_table {
            None => toml::to_string(self),
            Some(_) => self.to_table().and_then(|t| toml::to_string(&t)),
        };
        text.unwrap_or_else(|e| format!("# cannot serialise scenario: {e}\n"))
    }

    /// Validates every field.
    pub fn validate(&self) -> Result<(), ConfigError> {
        use crate::overridden::{MAX_NAME_LEN, NAME_PUNCTUATION};
        if self.name.is_empty()
            || self.name.len() > MAX_NAME_LEN
            || !self
                .name
                .chars()
                .all(|c| c.is_ascii_alphanumeric() || NAME_PUNCTUATION.contains(c))
        {
            return Err(invalid(
                keys::NAME.path,
                format!("{:?}", self.name),
                &keys::NAME.allowed_text(),
            ));
        }
        keys::DURATION.check(self.duration_s)?;
        self.timing.validate()?;
        self.plant.validate()?;
        self.devices.validate()?;
        self.controller.validate()?;
        self.rt.plant.validate("rt.plant")?;
        self.rt.controller.validate("rt.controller")?;
        crate::states::validate_states(&self.states, &self.plant)?;
        // The faults were validated as they were parsed (see `faults::parse_faults`), all
        // but their mode, which the scenario's own may change after.
        for (i, f) in self.faults.iter().enumerate() {
            let info = f.kind.info();
            if !info.modes.contains(&self.mode) {
                let modes: Vec<&str> = info.modes.iter().map(|m| m.name()).collect();
                return Err(invalid(
                    &format!("faults[{i}].kind"),
                    format!("{} in a {} run", info.name, self.mode.name()),
                    &format!(
                        "a fault of {} mode only ({}): run it with --mode {} (or mode = \"{}\" in the scenario)",
                        modes.join(" or "),
                        info.target.modes().1,
                        modes[0],
                        modes[0]
                    ),
                ));
            }
        }
        Ok(())
    }

    /// Number of control cycles in the run.
    pub fn cycles(&self) -> u64 {
        (self.duration_s / self.timing.control_period_s).round() as u64
    }
}

/// The error of an array in `over` whose length is not its field's, if that is what
/// refused the `merged` document. The strict reading (from a table) refuses an array
/// longer than its field without saying the length; the lenient one (from TOML text)
/// drops the elements past it, so the lengths a scenario's arrays must have are those
/// of the leniently read scenario, written back.
fn array_lengths(over: &toml::Table, merged: &toml::Table) -> Option<ConfigError> {
    let text = toml::to_string(merged).ok()?;
    let lenient: Scenario = toml::from_str(&text).ok()?;
    let shape = toml::Table::try_from(&lenient).ok()?;
    first_length_mismatch(over, &shape, "")
}

/// The first array of values (not of tables) in `over` whose length differs from the
/// array at the same place in `shape`, as the error naming its field.
fn first_length_mismatch(over: &toml::Table, shape: &toml::Table, at: &str) -> Option<ConfigError> {
    for (k, v) in over {
        let field = if at.is_empty() {
            k.clone()
        } else {
            format!("{at}.{k}")
        };
        match (v, shape.get(k)) {
            (toml::Value::Table(o), Some(toml::Value::Table(s))) => {
                if let Some(e) = first_length_mismatch(o, s, &field) {
                    return Some(e);
                }
            }
            (toml::Value::Array(o), Some(toml::Value::Array(s)))
                if o.len() != s.len() && !o.iter().chain(s).any(toml::Value::is_table) =>
            {
                return Some(invalid(
                    &field,
                    format!("{v} ({} elements)", o.len()),
                    &format!("an array of exactly {} elements", s.len()),
                ));
            }
            _ => {}
        }
    }
    None
}

fn merge(base: &mut toml::Table, over: toml::Table) {
    for (k, v) in over {
        match (base.get_mut(&k), v) {
            (Some(toml::Value::Table(b)), toml::Value::Table(o)) => merge(b, o),
            (_, v) => {
                base.insert(k, v);
            }
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    /// A `[controller]` table our controller does not read (a law of the user's, a field
    /// of its own) is kept for the controller under test, untouched, while the rest of
    /// the scenario and the set points the bench reads parse as usual; our controller's
    /// check gives the error it would.
    #[test]
    fn a_controller_table_that_is_not_ours_is_passed_through() {
        let text = "mode = \"lockstep\"\n[controller]\nlaw = \"pdff\"\nxmd = 0.24\n[controller.pdff]\nkff = [1.5, 2]\n";
        let s = Scenario::from_toml_str(text, "t.toml").expect("passed through");
        assert_eq!(s.mode, TimeMode::Lockstep);
        assert_eq!(s.controller.xmd, 0.24);
        let table = s.controller_table.as_ref().expect("kept");
        assert_eq!(table["law"].as_str(), Some("pdff"));
        assert_eq!(table["pdff"]["kff"][0].as_float(), Some(1.5));
        let e = s.check_own_controller().unwrap_err().to_string();
        assert!(
            e.contains("unknown variant `pdff`") && e.contains("--controller"),
            "{e}"
        );
        // Written and read back, and through overrides, it stays the same.
        let back = Scenario::from_toml_str(&s.to_toml(), "back").unwrap();
        assert_eq!(back.controller_table, s.controller_table);
        let over = s
            .with_overrides("[controller.pdff]\nkff = [3, 4]\n", "o")
            .unwrap();
        let t = over.controller_table.unwrap();
        assert_eq!(t["pdff"]["kff"][0].as_integer(), Some(3));
        assert_eq!(t["law"].as_str(), Some("pdff"));
        // A fault elsewhere is still the error it was.
        let e = Scenario::from_toml_str("[plant]\nspring = 3.0\n[controller]\nlaw = \"x\"\n", "t")
            .unwrap_err()
            .to_string();
        assert!(e.contains("spring") || e.contains("x"), "{e}");
        // Ours: nothing kept, our checks as before.
        let ours = Scenario::from_toml_str("[controller]\nlaw = \"pd\"\n", "t").unwrap();
        assert!(ours.controller_table.is_none());
        assert!(ours.check_own_controller().is_ok());
    }

    /// The law table is the one place a law's name and code live: every name is the one
    /// serde reads in a scenario, and the codes are those recorded files carry.
    #[test]
    fn law_table_names_and_codes_are_unique_and_match_the_scenario_format() {
        #[derive(Deserialize)]
        struct L {
            law: LawKind,
        }
        for (i, k) in LawKind::ALL.into_iter().enumerate() {
            assert_eq!(k.code(), i as u32, "{k:?}: codes in order, as recorded");
            assert_eq!(LawKind::from_code(k.code()), Some(k));
            assert_eq!(LawKind::from_name(k.name()), Some(k));
            let l: L = toml::from_str(&format!("law = \"{}\"", k.name())).unwrap();
            assert_eq!(l.law, k);
        }
        assert_eq!((LawKind::Adaptive.code(), LawKind::Pd.code()), (0, 1));
        assert_eq!(LawKind::from_code(LawKind::ALL.len() as u32), None);
        assert_eq!(LawKind::from_name("PD"), None);
    }

    #[test]
    fn builtins_validate_and_round_trip() {
        for name in BUILTIN_SCENARIOS {
            let s = Scenario::builtin(name).unwrap();
            s.validate().unwrap();
            let back = Scenario::from_toml_str(&s.to_toml(), "test").unwrap();
            assert_eq!(back, s, "{name}");
        }
        assert!(
            Scenario::builtin("paper-lossless")
                .unwrap()
                .plant
                .effective_contact_damping()
                == 0.0
        );
        assert_eq!(
            Scenario::builtin("pd-baseline").unwrap().controller.law,
            LawKind::Pd
        );
    }

    #[test]
    fn defaults_match_model() {
        let s = Scenario::default();
        assert_eq!(s.plant.theta_r_true(), THETA_R_TRUE);
        assert_eq!(s.timing.substeps_per_period(), 10);
        assert_eq!(s.controller.saturation_nm(), [60.0, 15.0]);
        assert_eq!(s.cycles(), 20_000);
    }

    #[test]
    fn errors_name_the_field_and_range() {
        let e = Scenario::from_toml_str("[plant]\nks = -5.0\n", "x.toml")
            .unwrap_err()
            .to_string();
        assert!(e.contains("plant.ks") && e.contains("[0, 10000000]"), "{e}");
        let e = Scenario::from_toml_str("[plant]\nkss = 5.0\n", "x.toml")
            .unwrap_err()
            .to_string();
        assert!(e.contains("kss") && e.contains("x.toml"), "{e}");
        let e = Scenario::from_toml_str("[timing]\nsubstep_s = 0.00007\n", "x.toml")
            .unwrap_err()
            .to_string();
        assert!(e.contains("timing.substep_s"), "{e}");
        let e = Scenario::from_toml_str("mode = \"fast\"\n", "x.toml")
            .unwrap_err()
            .to_string();
        assert!(e.contains("mode"), "{e}");
        let e = Scenario::from_toml_str("[controller.safety.cross_check]\ncycles = 0\n", "x.toml")
            .unwrap_err()
            .to_string();
        assert!(
            e.contains("controller.safety.cross_check.cycles") && e.contains("[1, 100000]"),
            "{e}"
        );
        let s = Scenario::from_toml_str(
            "[controller.safety.cross_check]\nenabled = false\nmax_gap_m = 0.002\n",
            "x.toml",
        )
        .unwrap();
        assert!(!s.controller.safety.cross_check.enabled);
        assert_eq!(s.controller.safety.cross_check.max_gap_m, 0.002);
        let e = Scenario::builtin("nope").unwrap_err().to_string();
        assert!(e.contains("paper-lossless"), "{e}");
    }

    /// The PD law's own table: its defaults are the paper's gains seen as a PD law (what
    /// the baseline always ran with), it is read from `[controller.pd]`, and a bad value is
    /// refused naming the field and the range.
    #[test]
    fn pd_gains_have_their_own_table_checked_by_field() {
        let d = ControllerConfig::default();
        assert_eq!(d.pd.kp, [185.0 * 60.0, 170.0 * 90.0]);
        assert_eq!(d.pd.kd, [185.0, 170.0]);
        let s = Scenario::from_toml_str(
            "[controller]\nlaw = \"pd\"\n[controller.pd]\nkp = [5000.0, 6000.0]\n",
            "x.toml",
        )
        .unwrap();
        assert_eq!(s.controller.pd.kp, [5000.0, 6000.0]);
        assert_eq!(s.controller.pd.kd, d.pd.kd);
        assert_eq!(s.controller.gains, d.gains, "the adaptive law's gains stay");
        for (text, field, allowed) in [
            ("kd = [185.0, 0.0]", "controller.pd.kd[1]", "(0, 100000]"),
            (
                "kp = [-1.0, 15300.0]",
                "controller.pd.kp[0]",
                "[0, 1000000000]",
            ),
        ] {
            let e = Scenario::from_toml_str(&format!("[controller.pd]\n{text}\n"), "x.toml")
                .unwrap_err()
                .to_string();
            assert!(e.contains(field) && e.contains(allowed), "{e}");
        }
        // A field our PD law does not have: a table of another controller, refused by
        // our controller's check (passed through to a controller of the user's).
        let e = Scenario::from_toml_str("[controller.pd]\nki = [1.0, 1.0]\n", "x.toml")
            .unwrap()
            .check_own_controller()
            .unwrap_err()
            .to_string();
        assert!(e.contains("ki"), "{e}");
    }

    /// Every table of the scenario, by its dotted path ("" for the top level), in `t`.
    fn tables<'a>(t: &'a toml::Table, at: &str, out: &mut Vec<(String, &'a toml::Table)>) {
        out.push((at.to_string(), t));
        for (k, v) in t {
            if let toml::Value::Table(sub) = v {
                let path = if at.is_empty() {
                    k.clone()
                } else {
                    format!("{at}.{k}")
                };
                tables(sub, &path, out);
            }
        }
    }

    /// A document that names, of table `path`, only `key = value` (or nothing).
    fn partial(path: &str, key: Option<(&str, &toml::Value)>) -> String {
        let head = if path.is_empty() {
            String::new()
        } else {
            format!("[{path}]\n")
        };
        match key {
            Some((k, v)) => format!("{head}{k} = {v}\n"),
            None => head,
        }
    }

    /// A table that names some of its fields keeps the defaults of the others, in a
    /// scenario file as in overrides, for every table of the configuration: a document
    /// naming one field with its default value (or a table with no field) gives exactly
    /// the scenario it was read onto. (`[rt.controller]` with `cpu = 1` alone once read as
    /// priority 0, no memory lock, no cpu_dma_latency in a scenario file.)
    #[test]
    fn a_partial_table_keeps_every_default_it_does_not_name() {
        let mut checked = 0;
        for name in BUILTIN_SCENARIOS {
            let base = Scenario::builtin(name).unwrap();
            let table = toml::Table::try_from(&base).unwrap();
            let mut all = Vec::new();
            tables(&table, "", &mut all);
            assert!(all.len() >= 12, "{all:?}");
            for (path, t) in all {
                let leaves = t.iter().filter(|(_, v)| !v.is_table());
                for key in leaves.map(Some).chain([None]) {
                    let doc = partial(&path, key.map(|(k, v)| (k.as_str(), v)));
                    let over = base.with_overrides(&doc, "o.toml");
                    assert_eq!(over.as_ref(), Ok(&base), "{name}, overrides:\n{doc}");
                    if name == "paper" {
                        let file = Scenario::from_toml_str(&doc, "s.toml");
                        assert_eq!(file.as_ref(), Ok(&base), "scenario file:\n{doc}");
                    }
                    checked += 1;
                }
            }
        }
        assert!(checked >= 280, "{checked} documents");
        let s = Scenario::from_toml_str("[rt.controller]\ncpu = 0\n", "s.toml").unwrap();
        let d = RtSettings::default().controller;
        assert_eq!(s.rt.controller, RtConfig { cpu: Some(0), ..d });
        let s = Scenario::from_toml_str("[rt.plant]\npriority = 50\n", "s.toml").unwrap();
        assert_eq!(s.rt.plant.cpu, RtSettings::default().plant.cpu);
    }

    /// Every array of the configuration (and the optional ones, when given) is read at its
    /// length only: one element more or fewer is refused, in a scenario file as in
    /// overrides, naming the field and the length (a scenario file once dropped the
    /// elements past the length without a word).
    #[test]
    fn an_array_of_another_length_is_refused_naming_field_and_length() {
        let base = Scenario {
            states: [("s".to_string(), crate::states::NamedState::default())].into(),
            ..Scenario::default()
        };
        let mut arrays: Vec<(String, String, Vec<toml::Value>)> = Vec::new();
        let table = toml::Table::try_from(&base).unwrap();
        let mut all = Vec::new();
        tables(&table, "", &mut all);
        for (path, t) in all {
            for (k, v) in t {
                // Every array but the `[[faults]]` list (empty in the defaults).
                if let toml::Value::Array(a) = v
                    && !a.is_empty()
                    && !a.iter().any(toml::Value::is_table)
                {
                    arrays.push((path.clone(), k.clone(), a.clone()));
                }
            }
        }
        // The optional arrays, absent from the defaults.
        let two = vec![toml::Value::Float(1.0), toml::Value::Float(2.0)];
        let five: Vec<toml::Value> = (0..5)
            .map(|i| toml::Value::Float(i as f64 * 1e-5))
            .collect();
        for (path, k, a) in [
            ("controller", "artificial_limit_nm", &two),
            ("timing.delay_model", "read_delay_s", &five),
            ("timing.delay_model", "compute_delay_s", &five),
            ("states.s", "xr", &two),
            ("states.s", "q", &two),
            ("states.s", "dq", &two),
        ] {
            arrays.push((path.into(), k.into(), a.clone()));
        }
        assert!(arrays.len() >= 19, "{arrays:?}");
        for (path, k, a) in &arrays {
            let n = a.len();
            let mut longer = a.clone();
            longer.push(a[0].clone());
            for other in [longer, a[..n - 1].to_vec()] {
                let v = toml::Value::Array(other.clone());
                // Whatever else the table needs to be read (the delay model's other array).
                let rest = if path == "timing.delay_model" {
                    let o = if k == "read_delay_s" {
                        "compute"
                    } else {
                        "read"
                    };
                    format!("{o}_delay_s = {}\n", toml::Value::Array(five.clone()))
                } else {
                    String::new()
                };
                let doc = format!("[{path}]\n{k} = {v}\n{rest}");
                for e in [
                    Scenario::from_toml_str(&doc, "s.toml").unwrap_err(),
                    Scenario::default()
                        .with_overrides(&doc, "o.toml")
                        .unwrap_err(),
                ] {
                    let e = e.to_string();
                    let field = format!("{path}.{k}");
                    let length = if other.len() > n {
                        format!("exactly {n} elements")
                    } else {
                        format!("of length {n}")
                    };
                    assert!(
                        e.contains(&field) && e.contains(&length),
                        "{doc}: {e} (wanted {field:?}, {length:?})"
                    );
                }
            }
        }
    }

    /// A fault declared in a mode its catalogue entry does not run in is refused, naming
    /// the fault, the mode and the mode to use; every kind is declared in both modes (the
    /// bench's process and CPU faults were once accepted in lockstep and not injected at
    /// their time: the bench's clock is the wall clock, which lockstep does not follow).
    #[test]
    fn a_fault_is_refused_in_a_mode_it_does_not_run_in() {
        use crate::faults::{CATALOGUE, FaultTarget};
        let mut refused = Vec::new();
        for e in &CATALOGUE {
            for mode in [TimeMode::Realtime, TimeMode::Lockstep] {
                let doc = format!(
                    "mode = \"{}\"\n[[faults]]\nkind = \"{}\"\nstart = 0.5\n",
                    mode.name(),
                    e.name
                );
                match Scenario::from_toml_str(&doc, "s.toml") {
                    Ok(s) => assert!(e.modes.contains(&mode), "{doc} accepted: {s:?}"),
                    Err(err) => {
                        assert!(!e.modes.contains(&mode), "{doc}: {err}");
                        let m = err.to_string();
                        for n in [
                            "`faults[0].kind`",
                            &format!("{} in a {} run", e.name, mode.name()),
                            "realtime mode only",
                            "--mode realtime",
                        ] {
                            assert!(m.contains(n), "{doc}: {m} lacks {n:?}");
                        }
                        refused.push(e.kind);
                    }
                }
            }
            let bench_or_network = matches!(e.target, FaultTarget::Bench | FaultTarget::Network);
            assert_eq!(
                e.modes,
                if bench_or_network {
                    &[TimeMode::Realtime][..]
                } else {
                    &[TimeMode::Realtime, TimeMode::Lockstep][..]
                },
                "{}",
                e.name
            );
        }
        assert_eq!(
            refused.len(),
            7,
            "the six bench faults and the network's: {refused:?}"
        );
        // The mode that decides is the resolved one: --mode after the file.
        let lockstep =
            Scenario::from_toml_str("[[faults]]\nkind = \"cpu-hog\"\nstart = 0.5\n", "s.toml")
                .unwrap()
                .with_overrides("mode = \"lockstep\"\n", "o.toml");
        assert!(lockstep.is_err());
    }

    #[test]
    fn overrides_merge() {
        let s = Scenario::default()
            .with_overrides("[controller.gains]\nk2 = 0.8\n", "o.toml")
            .unwrap();
        assert_eq!(s.controller.gains.k2, 0.8);
        assert_eq!(s.controller.gains.k1, 0.18);
        assert!(
            Scenario::default()
                .with_overrides("[controller.gains]\nk2 = -1.0\n", "o.toml")
                .is_err()
        );
    }
}
