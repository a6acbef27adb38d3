//! The parameters a fault kind may take: each one's TOML key, allowed range, how it is
//! read, and where it lives in [`FaultParams`] and in the wire array of a
//! [`super::FaultRequest`]. A kind lists the ones it takes, with its defaults, in its
//! catalogue entry ([`super::KindInfo::params`]).

/// Parameters of a fault, flat; each kind reads the ones its catalogue entry lists. A
/// field no entry of the kind lists keeps its zero value.
#[derive(Debug, Clone, Copy, PartialEq, Default)]
pub struct FaultParams {
    /// Joint 1 or 2; 0 = both (amplifier faults).
    pub joint: u8,
    /// Resolver glitch, counts.
    pub counts: f64,
    /// Dropout refresh interval, samples (0 = never).
    pub every: u32,
    /// Noise standard deviation (counts for a resolver, m for the LVDT).
    pub sigma: f64,
    /// LVDT bias, m.
    pub bias_m: f64,
    /// LVDT drift, m/s.
    pub drift_m_s: f64,
    /// LVDT open circuit on the high rail (else the low one).
    pub rail_high: bool,
    /// LVDT run-away rate, m/s.
    pub rate_m_s: f64,
    /// Derated torque limit, N·m.
    pub limit_nm: f64,
    /// Amplifier gain.
    pub gain: f64,
    /// Amplifier offset, N·m.
    pub offset_nm: f64,
    /// Delay, cycles.
    pub cycles: u32,
    /// Drop probability.
    pub probability: f64,
    /// Compute overrun, µs.
    pub us: f64,
    /// CPU of the hog (`None`: rt.controller.cpu).
    pub cpu: Option<u32>,
}

/// How a parameter's TOML value is read.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum ParamValue {
    /// A number (integer or float) in the range.
    Number,
    /// A joint: a whole number in the range; `min` = 0 allows 0 = both.
    Joint {
        /// The smallest joint allowed (0 for the amplifier faults).
        min: u8,
    },
    /// The string "high" (1) or "low" (0).
    Rail,
}

/// One fault parameter. Its value travels as an `f64` ([`Param::get`], [`Param::set`]).
#[derive(Clone, Copy)]
pub struct Param {
    /// The TOML key.
    pub key: &'static str,
    /// Smallest value allowed.
    pub lo: f64,
    /// Largest value allowed.
    pub hi: f64,
    /// How the TOML value is read.
    pub value: ParamValue,
    /// Index in the wire array ([`FaultParams::to_array`]).
    pub slot: usize,
    get: fn(&FaultParams) -> f64,
    set: fn(&mut FaultParams, f64),
}

impl core::fmt::Debug for Param {
    fn fmt(&self, f: &mut core::fmt::Formatter<'_>) -> core::fmt::Result {
        f.debug_struct("Param")
            .field("key", &self.key)
            .field("lo", &self.lo)
            .field("hi", &self.hi)
            .finish_non_exhaustive()
    }
}

impl Param {
    /// The value of this parameter in `p`.
    pub fn get(&self, p: &FaultParams) -> f64 {
        (self.get)(p)
    }
    /// Writes `v` into `p` (truncated for whole-number fields).
    pub fn set(&self, p: &mut FaultParams, v: f64) {
        (self.set)(p, v)
    }
}

macro_rules! param {
    ($name:ident, $key:literal, $slot:literal, $lo:expr, $hi:expr, $value:expr,
     |$p:ident| $get:expr, |$q:ident, $v:ident| $set:expr) => {
        #[doc = concat!("The `", $key, "` parameter.")]
        pub const $name: Param = Param {
            key: $key,
            lo: $lo,
            hi: $hi,
            value: $value,
            slot: $slot,
            get: |$p| $get,
            set: |$q, $v| $set,
        };
    };
}

use ParamValue::{Joint, Number, Rail};
param!(
    JOINT,
    "joint",
    0,
    0.0,
    2.0,
    Joint { min: 1 },
    |p| f64::from(p.joint),
    |p, v| p.joint = v as u8
);
param!(
    AMP_JOINT,
    "joint",
    0,
    0.0,
    2.0,
    Joint { min: 0 },
    |p| f64::from(p.joint),
    |p, v| p.joint = v as u8
);
param!(
    COUNTS,
    "counts",
    1,
    -300_000.0,
    300_000.0,
    Number,
    |p| p.counts,
    |p, v| p.counts = v
);
param!(
    EVERY,
    "every",
    2,
    0.0,
    1e6,
    Number,
    |p| f64::from(p.every),
    |p, v| p.every = v as u32
);
param!(SIGMA, "sigma", 3, 0.0, 1e5, Number, |p| p.sigma, |p, v| p
    .sigma =
    v);
param!(
    BIAS_M,
    "bias_m",
    4,
    -0.2,
    0.2,
    Number,
    |p| p.bias_m,
    |p, v| p.bias_m = v
);
param!(
    DRIFT_M_S,
    "drift_m_s",
    5,
    -10.0,
    10.0,
    Number,
    |p| p.drift_m_s,
    |p, v| p.drift_m_s = v
);
param!(
    RAIL,
    "rail",
    6,
    0.0,
    1.0,
    Rail,
    |p| if p.rail_high { 1.0 } else { 0.0 },
    |p, v| p.rail_high = v != 0.0
);
param!(
    RATE_M_S,
    "rate_m_s",
    7,
    1e-6,
    100.0,
    Number,
    |p| p.rate_m_s,
    |p, v| p.rate_m_s = v
);
param!(
    LIMIT_NM,
    "limit_nm",
    8,
    0.0,
    1000.0,
    Number,
    |p| p.limit_nm,
    |p, v| p.limit_nm = v
);
param!(GAIN, "gain", 9, -10.0, 10.0, Number, |p| p.gain, |p, v| p
    .gain =
    v);
param!(
    OFFSET_NM,
    "offset_nm",
    10,
    -1000.0,
    1000.0,
    Number,
    |p| p.offset_nm,
    |p, v| p.offset_nm = v
);
param!(
    CYCLES,
    "cycles",
    11,
    1.0,
    super::MAX_DELAY_CYCLES as f64,
    Number,
    |p| f64::from(p.cycles),
    |p, v| p.cycles = v as u32
);
param!(
    PROBABILITY,
    "probability",
    12,
    0.0,
    1.0,
    Number,
    |p| p.probability,
    |p, v| p.probability = v
);
param!(US, "us", 13, 0.0, 100_000.0, Number, |p| p.us, |p, v| p
    .us =
    v);
// −1 on the wire (and as a default): no CPU given, the hog takes rt.controller.cpu.
param!(
    CPU,
    "cpu",
    14,
    0.0,
    1023.0,
    Number,
    |p| p.cpu.map_or(-1.0, f64::from),
    |p, v| p.cpu = (v >= 0.0).then_some(v as u32)
);

/// Length of the wire array of a [`super::FaultRequest`].
pub const WIRE_LEN: usize = 15;

/// Every field of [`FaultParams`], in wire order (`PARAMS[i].slot == i`).
pub const PARAMS: [Param; WIRE_LEN] = [
    JOINT,
    COUNTS,
    EVERY,
    SIGMA,
    BIAS_M,
    DRIFT_M_S,
    RAIL,
    RATE_M_S,
    LIMIT_NM,
    GAIN,
    OFFSET_NM,
    CYCLES,
    PROBABILITY,
    US,
    CPU,
];

impl FaultParams {
    /// Packs the parameters for a [`super::FaultRequest`].
    pub fn to_array(&self) -> [f64; WIRE_LEN] {
        PARAMS.map(|p| p.get(self))
    }

    /// Unpacks [`FaultParams::to_array`].
    pub fn from_array(a: &[f64; WIRE_LEN]) -> Self {
        let mut p = Self::default();
        for (param, v) in PARAMS.iter().zip(a) {
            param.set(&mut p, *v);
        }
        p
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn every_field_has_its_own_wire_slot() {
        for (i, p) in PARAMS.iter().enumerate() {
            assert_eq!(p.slot, i, "{}", p.key);
        }
        let p = FaultParams {
            joint: 2,
            counts: 1.5,
            every: 3,
            sigma: 4.5,
            bias_m: 5.5,
            drift_m_s: 6.5,
            rail_high: true,
            rate_m_s: 7.5,
            limit_nm: 8.5,
            gain: 9.5,
            offset_nm: 10.5,
            cycles: 11,
            probability: 0.25,
            us: 13.5,
            cpu: Some(14),
        };
        assert_eq!(
            p.to_array(),
            [
                2.0, 1.5, 3.0, 4.5, 5.5, 6.5, 1.0, 7.5, 8.5, 9.5, 10.5, 11.0, 0.25, 13.5, 14.0
            ]
        );
        assert_eq!(FaultParams::from_array(&p.to_array()), p);
        let none = FaultParams::default();
        assert_eq!(none.to_array()[14], -1.0);
        assert_eq!(FaultParams::from_array(&none.to_array()), none);
    }
}
