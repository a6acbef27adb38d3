//! The fault catalogue: typed, validated fault specifications parsed from a scenario's
//! `[[faults]]` tables, and the [`FaultRequest`] wire type for live injection.
//!
//! # Where each fault acts
//!
//! The controller never sees a fault as anything but its effect on the registers and on
//! the timing, as on a real bench:
//!
//! * **plant** faults (sensor, amplifier, link) are applied by the plant daemon's fault
//!   injector between the true register values and the world (see
//!   `plant_daemon::devices`), and the plant daemon is the scheduler of every declared
//!   fault: it evaluates the triggers against its true state at every published tick;
//! * the **controller** fault (`compute-overrun`) is forwarded by the plant daemon (or
//!   sent by `msr-hil fault`) over the instance's fault service as a [`FaultRequest`]; the
//!   controller reads it on a non-real-time thread and its loop busy-waits at the next
//!   cycle boundary;
//! * **bench** faults (process and CPU-hog faults) are executed by the bench supervisor
//!   (`msr-hil run`), which owns the child processes. They take a time start only.
//!
//! # A `[[faults]]` table
//!
//! ```toml
//! [[faults]]
//! kind = "resolver-stuck"    # see FaultKind for the names
//! joint = 1                  # kind-specific parameters, see FaultKind
//! start = "first-contact"    # a time in s, "first-contact", or "contact-force" + force_n
//! delay_s = 0.05             # optional, after the start condition
//! duration_s = 1.0           # optional; absent = permanent
//! name = "stuck-q1"          # optional, defaults to the kind
//! ```
//!
//! Several faults may overlap; each has its own slot (its index in the list, one bit of
//! `PlantTruth::active_faults`). Live faults take the slots after the declared ones.

use crate::check::{ConfigError, check_range};
use crate::wire::Header;
use iceoryx2::prelude::ZeroCopySend;

/// The kinds of fault, with their TOML names. Parameters (TOML keys, with defaults):
#[derive(Debug, Clone, Copy, PartialEq, Eq, Hash, PartialOrd, Ord)]
#[repr(u32)]
pub enum FaultKind {
    /// `resolver-stuck`: the resolver count of `joint` (1 or 2, default 1) freezes at its
    /// value at activation.
    ResolverStuck = 1,
    /// `resolver-glitch`: one sample of `joint` reads `counts` (default 3000) more.
    ResolverGlitch = 2,
    /// `resolver-dropout`: the register of `joint` is no longer updated; with `every` = N
    /// (default 0 = never) it is refreshed once every N samples only.
    ResolverDropout = 3,
    /// `resolver-noise`: Gaussian noise of `sigma` counts (default 20) on `joint`.
    ResolverNoise = 4,
    /// `resolver-reversed`: `joint` counts the wrong way from its value at activation.
    ResolverReversed = 5,
    /// `lvdt-stuck`: the LVDT code freezes at its value at activation.
    LvdtStuck = 10,
    /// `lvdt-bias`: the LVDT reads `bias_m` (default 1e-3) plus `drift_m_s`·t (default 0)
    /// more, t from activation.
    LvdtBias = 11,
    /// `lvdt-noise`: a burst of Gaussian noise of `sigma` m (default 1e-4).
    LvdtNoise = 12,
    /// `lvdt-open`: open circuit: the code jumps to a rail, `rail` = "high" (default) or
    /// "low".
    LvdtOpen = 13,
    /// `lvdt-out-of-range`: the reading runs away at `rate_m_s` (default 0.5 m/s) until it
    /// sits on the high rail (a mass beyond the ±50.8 mm span).
    LvdtOutOfRange = 14,
    /// `amp-trip`: the amplifier of `joint` (1, 2, or 0 = both, default 0) latches a
    /// TRIP fault: zero torque, FAULT|TRIP bits, until cleared (the latch outlives the
    /// fault's duration, as on real hardware).
    AmpTrip = 20,
    /// `amp-derate`: the torque `joint` (default 0 = both) delivers is limited to
    /// `limit_nm` (default 5).
    AmpDerate = 21,
    /// `amp-gain`: `joint` (default 0 = both) delivers `gain` (default 0.8) × τ +
    /// `offset_nm` (default 0) while enabled.
    AmpGain = 22,
    /// `amp-delay`: the amplifiers act on the command of `cycles` (default 4) commands ago.
    AmpDelay = 23,
    /// `sensor-drop`: each sensor frame is lost with `probability` (default 1).
    SensorDrop = 30,
    /// `sensor-delay`: sensor frames reach the controller `cycles` (default 4) frames late.
    SensorDelay = 31,
    /// `sensor-duplicate`: every sensor frame is sent twice.
    SensorDuplicate = 32,
    /// `sensor-reorder`: sensor frames are sent in swapped pairs.
    SensorReorder = 33,
    /// `command-drop`: each command is lost with `probability` (default 1).
    CommandDrop = 34,
    /// `command-delay`: commands reach the amplifiers `cycles` (default 4) commands late.
    CommandDelay = 35,
    /// `command-duplicate`: every command is delivered twice.
    CommandDuplicate = 36,
    /// `command-reorder`: commands are delivered in swapped pairs.
    CommandReorder = 37,
    /// `controller-kill`: SIGKILL to the controller.
    ControllerKill = 40,
    /// `plant-kill`: SIGKILL to the plant daemon.
    PlantKill = 41,
    /// `controller-stall`: SIGSTOP to the controller, SIGCONT after `duration_s`.
    ControllerStall = 42,
    /// `plant-stall`: SIGSTOP to the plant daemon, SIGCONT after `duration_s`.
    PlantStall = 43,
    /// `controller-restart`: SIGKILL to the controller, then a fresh one after
    /// `duration_s` (default 0.2 s).
    ControllerRestart = 44,
    /// `cpu-hog`: a busy thread pinned to `cpu` (default rt.controller.cpu) for
    /// `duration_s`.
    CpuHog = 50,
    /// `compute-overrun`: the controller busy-waits `us` µs (default 800) in every cycle
    /// while active.
    ComputeOverrun = 51,
}

/// Where a fault kind is executed.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum FaultTarget {
    /// The plant daemon's injector (sensors, amplifiers, link).
    Plant,
    /// The controller (forwarded by the plant over the fault service).
    Controller,
    /// The bench supervisor (processes, CPU hog).
    Bench,
}

/// Every kind, in catalogue order.
pub const ALL_KINDS: [FaultKind; 29] = {
    use FaultKind::*;
    [
        ResolverStuck,
        ResolverGlitch,
        ResolverDropout,
        ResolverNoise,
        ResolverReversed,
        LvdtStuck,
        LvdtBias,
        LvdtNoise,
        LvdtOpen,
        LvdtOutOfRange,
        AmpTrip,
        AmpDerate,
        AmpGain,
        AmpDelay,
        SensorDrop,
        SensorDelay,
        SensorDuplicate,
        SensorReorder,
        CommandDrop,
        CommandDelay,
        CommandDuplicate,
        CommandReorder,
        ControllerKill,
        PlantKill,
        ControllerStall,
        PlantStall,
        ControllerRestart,
        CpuHog,
        ComputeOverrun,
    ]
};

impl FaultKind {
    /// The TOML / command-line name.
    pub fn name(self) -> &'static str {
        use FaultKind::*;
        match self {
            ResolverStuck => "resolver-stuck",
            ResolverGlitch => "resolver-glitch",
            ResolverDropout => "resolver-dropout",
            ResolverNoise => "resolver-noise",
            ResolverReversed => "resolver-reversed",
            LvdtStuck => "lvdt-stuck",
            LvdtBias => "lvdt-bias",
            LvdtNoise => "lvdt-noise",
            LvdtOpen => "lvdt-open",
            LvdtOutOfRange => "lvdt-out-of-range",
            AmpTrip => "amp-trip",
            AmpDerate => "amp-derate",
            AmpGain => "amp-gain",
            AmpDelay => "amp-delay",
            SensorDrop => "sensor-drop",
            SensorDelay => "sensor-delay",
            SensorDuplicate => "sensor-duplicate",
            SensorReorder => "sensor-reorder",
            CommandDrop => "command-drop",
            CommandDelay => "command-delay",
            CommandDuplicate => "command-duplicate",
            CommandReorder => "command-reorder",
            ControllerKill => "controller-kill",
            PlantKill => "plant-kill",
            ControllerStall => "controller-stall",
            PlantStall => "plant-stall",
            ControllerRestart => "controller-restart",
            CpuHog => "cpu-hog",
            ComputeOverrun => "compute-overrun",
        }
    }

    /// The kind of a name.
    pub fn from_name(name: &str) -> Option<Self> {
        ALL_KINDS.iter().copied().find(|k| k.name() == name)
    }

    /// The kind of a wire code.
    pub fn from_code(code: u32) -> Option<Self> {
        ALL_KINDS.iter().copied().find(|k| *k as u32 == code)
    }

    /// Where it is executed.
    pub fn target(self) -> FaultTarget {
        match self as u32 {
            40..=50 => FaultTarget::Bench,
            51 => FaultTarget::Controller,
            _ => FaultTarget::Plant,
        }
    }

    /// The TOML keys this kind takes, beyond the common ones.
    pub fn params(self) -> &'static [&'static str] {
        use FaultKind::*;
        match self {
            ResolverStuck | ResolverReversed => &["joint"],
            ResolverGlitch => &["joint", "counts"],
            ResolverDropout => &["joint", "every"],
            ResolverNoise => &["joint", "sigma"],
            LvdtStuck | SensorDuplicate | SensorReorder | CommandDuplicate | CommandReorder => &[],
            LvdtBias => &["bias_m", "drift_m_s"],
            LvdtNoise => &["sigma"],
            LvdtOpen => &["rail"],
            LvdtOutOfRange => &["rate_m_s"],
            AmpTrip => &["joint"],
            AmpDerate => &["joint", "limit_nm"],
            AmpGain => &["joint", "gain", "offset_nm"],
            AmpDelay | SensorDelay | CommandDelay => &["cycles"],
            SensorDrop | CommandDrop => &["probability"],
            ControllerKill | PlantKill | ControllerStall | PlantStall | ControllerRestart => &[],
            CpuHog => &["cpu"],
            ComputeOverrun => &["us"],
        }
    }

    /// The defaults of this kind's parameters.
    pub fn default_params(self) -> FaultParams {
        use FaultKind::*;
        let mut p = FaultParams::default();
        match self {
            ResolverGlitch => p.counts = 3000.0,
            ResolverNoise => p.sigma = 20.0,
            LvdtNoise => p.sigma = 1e-4,
            LvdtBias => p.bias_m = 1e-3,
            ResolverStuck | ResolverDropout | ResolverReversed => p.joint = 1,
            _ => {}
        }
        p
    }
}

/// Parameters of a fault, flat; each kind reads the ones it lists in
/// [`FaultKind::params`].
#[derive(Debug, Clone, Copy, PartialEq)]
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
    /// CPU of the hog (`None`: rt.controller.cpu, else 1).
    pub cpu: Option<u32>,
}

impl Default for FaultParams {
    fn default() -> Self {
        Self {
            joint: 0,
            counts: 0.0,
            every: 0,
            sigma: 0.0,
            bias_m: 0.0,
            drift_m_s: 0.0,
            rail_high: true,
            rate_m_s: 0.5,
            limit_nm: 5.0,
            gain: 0.8,
            offset_nm: 0.0,
            cycles: 4,
            probability: 1.0,
            us: 800.0,
            cpu: None,
        }
    }
}

impl FaultParams {
    /// Packs the parameters for a [`FaultRequest`].
    pub fn to_array(&self) -> [f64; 15] {
        [
            f64::from(self.joint),
            self.counts,
            f64::from(self.every),
            self.sigma,
            self.bias_m,
            self.drift_m_s,
            if self.rail_high { 1.0 } else { 0.0 },
            self.rate_m_s,
            self.limit_nm,
            self.gain,
            self.offset_nm,
            f64::from(self.cycles),
            self.probability,
            self.us,
            self.cpu.map_or(-1.0, f64::from),
        ]
    }

    /// Unpacks [`FaultParams::to_array`].
    pub fn from_array(a: &[f64; 15]) -> Self {
        Self {
            joint: a[0] as u8,
            counts: a[1],
            every: a[2] as u32,
            sigma: a[3],
            bias_m: a[4],
            drift_m_s: a[5],
            rail_high: a[6] != 0.0,
            rate_m_s: a[7],
            limit_nm: a[8],
            gain: a[9],
            offset_nm: a[10],
            cycles: a[11] as u32,
            probability: a[12],
            us: a[13],
            cpu: (a[14] >= 0.0).then_some(a[14] as u32),
        }
    }
}

/// When a fault starts.
#[derive(Debug, Clone, Copy, PartialEq)]
pub enum FaultStart {
    /// At this plant time, s (bench faults: this long after the controller started).
    At(f64),
    /// At the first plant tick with contact force > 0.
    FirstContact,
    /// At the first plant tick with contact force above this, N.
    ContactForce(f64),
}

/// Longest fault delay in cycles (the injectors' ring buffers are this deep).
pub const MAX_DELAY_CYCLES: u32 = 64;

/// One validated fault.
#[derive(Debug, Clone, PartialEq)]
pub struct FaultSpec {
    /// Display name (default: the kind's name).
    pub name: String,
    /// What.
    pub kind: FaultKind,
    /// Its parameters.
    pub params: FaultParams,
    /// When.
    pub start: FaultStart,
    /// Extra delay after the start condition, s.
    pub delay_s: f64,
    /// How long; `None`: permanent.
    pub duration_s: Option<f64>,
}

impl FaultSpec {
    /// A fault of `kind` with its default parameters, at `start`, for `duration_s`.
    pub fn new(kind: FaultKind, start: FaultStart, duration_s: Option<f64>) -> Self {
        Self {
            name: kind.name().to_string(),
            kind,
            params: kind.default_params(),
            start,
            delay_s: 0.0,
            duration_s,
        }
    }

    /// Parses and validates `faults[index]`; errors name the field, e.g. `faults[2].kind`.
    pub fn from_table(index: usize, t: &toml::Table) -> Result<Self, ConfigError> {
        let field = |k: &str| format!("faults[{index}].{k}");
        let bad = |k: &str, v: &dyn std::fmt::Display, allowed: &str| ConfigError::Invalid {
            field: field(k),
            value: v.to_string(),
            allowed: allowed.to_string(),
        };
        let kind_v = t
            .get("kind")
            .ok_or_else(|| bad("kind", &"(missing)", "a fault kind name"))?;
        let names = ALL_KINDS
            .iter()
            .map(|k| k.name())
            .collect::<Vec<_>>()
            .join(", ");
        let kind = kind_v
            .as_str()
            .and_then(FaultKind::from_name)
            .ok_or_else(|| bad("kind", kind_v, &names))?;
        let common = ["kind", "name", "start", "force_n", "delay_s", "duration_s"];
        for k in t.keys() {
            if !common.contains(&k.as_str()) && !kind.params().contains(&k.as_str()) {
                return Err(bad(
                    k,
                    &t[k],
                    &format!(
                        "a key of {}: {}",
                        kind.name(),
                        common
                            .iter()
                            .chain(kind.params())
                            .copied()
                            .collect::<Vec<_>>()
                            .join(", ")
                    ),
                ));
            }
        }
        let num = |k: &str, lo: f64, hi: f64| -> Result<Option<f64>, ConfigError> {
            match t.get(k) {
                None => Ok(None),
                Some(v) => {
                    let x = v
                        .as_float()
                        .or_else(|| v.as_integer().map(|i| i as f64))
                        .ok_or_else(|| bad(k, v, "a number"))?;
                    check_range(&field(k), x, lo, hi)?;
                    Ok(Some(x))
                }
            }
        };
        let mut p = kind.default_params();
        if let Some(j) = num("joint", 0.0, 2.0)? {
            let ok = j.fract() == 0.0 && (j >= 1.0 || kind.name().starts_with("amp"));
            if !ok {
                return Err(bad("joint", &j, "1 or 2 (amplifier faults also 0 = both)"));
            }
            p.joint = j as u8;
        }
        if let Some(x) = num("counts", -300_000.0, 300_000.0)? {
            p.counts = x;
        }
        if let Some(x) = num("every", 0.0, 1e6)? {
            p.every = x as u32;
        }
        if let Some(x) = num("sigma", 0.0, 1e5)? {
            p.sigma = x;
        }
        if let Some(x) = num("bias_m", -0.2, 0.2)? {
            p.bias_m = x;
        }
        if let Some(x) = num("drift_m_s", -10.0, 10.0)? {
            p.drift_m_s = x;
        }
        if let Some(v) = t.get("rail") {
            p.rail_high = match v.as_str() {
                Some("high") => true,
                Some("low") => false,
                _ => return Err(bad("rail", v, "\"high\" or \"low\"")),
            };
        }
        if let Some(x) = num("rate_m_s", 1e-6, 100.0)? {
            p.rate_m_s = x;
        }
        if let Some(x) = num("limit_nm", 0.0, 1000.0)? {
            p.limit_nm = x;
        }
        if let Some(x) = num("gain", -10.0, 10.0)? {
            p.gain = x;
        }
        if let Some(x) = num("offset_nm", -1000.0, 1000.0)? {
            p.offset_nm = x;
        }
        if let Some(x) = num("cycles", 1.0, f64::from(MAX_DELAY_CYCLES))? {
            p.cycles = x as u32;
        }
        if let Some(x) = num("probability", 0.0, 1.0)? {
            p.probability = x;
        }
        if let Some(x) = num("us", 0.0, 100_000.0)? {
            p.us = x;
        }
        if let Some(x) = num("cpu", 0.0, 1023.0)? {
            p.cpu = Some(x as u32);
        }
        let start = match t.get("start") {
            None => FaultStart::At(0.0),
            Some(v) => match (
                v.as_str(),
                v.as_float().or(v.as_integer().map(|i| i as f64)),
            ) {
                (Some("first-contact"), _) => FaultStart::FirstContact,
                (Some("contact-force"), _) => {
                    FaultStart::ContactForce(num("force_n", 0.0, 1e6)?.ok_or_else(|| {
                        bad(
                            "force_n",
                            &"(missing)",
                            "a force in N for start = \"contact-force\"",
                        )
                    })?)
                }
                (None, Some(x)) => {
                    check_range(&field("start"), x, 0.0, 86_400.0)?;
                    FaultStart::At(x)
                }
                _ => {
                    return Err(bad(
                        "start",
                        v,
                        "a time in s, \"first-contact\" or \"contact-force\"",
                    ));
                }
            },
        };
        if t.contains_key("force_n") && !matches!(start, FaultStart::ContactForce(_)) {
            return Err(bad(
                "force_n",
                &t["force_n"],
                "only with start = \"contact-force\"",
            ));
        }
        if kind.target() == FaultTarget::Bench && !matches!(start, FaultStart::At(_)) {
            return Err(bad(
                "start",
                &t["start"],
                "a time in s (process and CPU faults are executed by the bench on its clock)",
            ));
        }
        let delay_s = num("delay_s", 0.0, 86_400.0)?.unwrap_or(0.0);
        let duration_s = num("duration_s", 0.0, 86_400.0)?;
        let name = match t.get("name") {
            None => kind.name().to_string(),
            Some(v) => v
                .as_str()
                .filter(|s| !s.is_empty() && s.len() <= 48)
                .ok_or_else(|| bad("name", v, "a string of 1 to 48 characters"))?
                .to_string(),
        };
        Ok(Self {
            name,
            kind,
            params: p,
            start,
            delay_s,
            duration_s,
        })
    }
}

/// Parses and validates a scenario's `[[faults]]` list. At most
/// [`crate::wire::MAX_FAULT_SLOTS`] − [`LIVE_SLOTS`] may be declared.
pub fn parse_faults(tables: &[toml::Table]) -> Result<Vec<FaultSpec>, ConfigError> {
    let max = crate::wire::MAX_FAULT_SLOTS - LIVE_SLOTS;
    if tables.len() > max {
        return Err(ConfigError::Invalid {
            field: "faults".into(),
            value: format!("{} faults", tables.len()),
            allowed: format!("at most {max}"),
        });
    }
    tables
        .iter()
        .enumerate()
        .map(|(i, t)| FaultSpec::from_table(i, t))
        .collect()
}

/// Slots for live faults (`msr-hil fault`): they take the slots right after the declared
/// faults (bits `declared..declared + LIVE_SLOTS` of `PlantTruth::active_faults`), not the
/// last ones. A request while all of them hold active faults is refused (the plant says so
/// in an event, `state = "refused"`).
pub const LIVE_SLOTS: usize = 8;

/// A live fault request (`msr-hil fault`, or the plant forwarding a controller fault).
#[repr(C)]
#[derive(Debug, Clone, Copy, Default, PartialEq, ZeroCopySend)]
#[type_name("msr::FaultRequest")]
pub struct FaultRequest {
    /// Header.
    pub header: Header,
    /// [`FaultKind`] code.
    pub kind: u32,
    /// 1: activate; 0: clear every active fault of this kind.
    pub activate: u32,
    /// Duration, s; ≤ 0: permanent (until cleared).
    pub duration_s: f64,
    /// [`FaultParams::to_array`].
    pub params: [f64; 15],
    /// Padding, zero.
    pub reserved: u64,
}

impl FaultRequest {
    /// A request to activate `spec` now (its start is ignored).
    pub fn activate(spec: &FaultSpec) -> Self {
        Self {
            header: Header::default(),
            kind: spec.kind as u32,
            activate: 1,
            duration_s: spec.duration_s.unwrap_or(0.0),
            params: spec.params.to_array(),
            reserved: 0,
        }
    }

    /// The spec this request describes (named `live:<kind>`), if the kind is known.
    pub fn spec(&self) -> Option<FaultSpec> {
        self.spec_named(String::new())
    }

    /// [`Self::spec`], its name written into `name` (cleared first): with a buffer of
    /// capacity [`LIVE_NAME_CAPACITY`] this does not allocate, for the plant's loop.
    pub fn spec_named(&self, mut name: String) -> Option<FaultSpec> {
        let kind = FaultKind::from_code(self.kind)?;
        name.clear();
        name.push_str("live:");
        name.push_str(kind.name());
        Some(FaultSpec {
            name,
            kind,
            params: FaultParams::from_array(&self.params),
            start: FaultStart::At(0.0),
            delay_s: 0.0,
            duration_s: (self.duration_s > 0.0).then_some(self.duration_s),
        })
    }
}

/// Capacity of a live fault's name buffer: `live:` and the longest kind name fit.
pub const LIVE_NAME_CAPACITY: usize = 48;

#[cfg(test)]
mod tests {
    use super::*;

    fn table(s: &str) -> toml::Table {
        toml::from_str(s).unwrap()
    }

    #[test]
    fn kinds_round_trip_names_and_codes() {
        let mut seen = std::collections::BTreeSet::new();
        for k in &ALL_KINDS {
            assert!(seen.insert(*k), "{k:?} listed twice");
            assert_eq!(FaultKind::from_name(k.name()), Some(*k));
            assert_eq!(FaultKind::from_code(*k as u32), Some(*k));
        }
        assert_eq!(seen.len(), 29);
        assert_eq!(FaultKind::PlantKill.target(), FaultTarget::Bench);
        assert_eq!(FaultKind::CpuHog.target(), FaultTarget::Bench);
        assert_eq!(FaultKind::ComputeOverrun.target(), FaultTarget::Controller);
        assert_eq!(FaultKind::CommandReorder.target(), FaultTarget::Plant);
    }

    #[test]
    fn a_table_parses_with_defaults_and_triggers() {
        let f = FaultSpec::from_table(
            0,
            &table("kind = \"resolver-glitch\"\njoint = 2\nstart = \"first-contact\"\nduration_s = 0.5\n"),
        )
        .unwrap();
        assert_eq!(f.kind, FaultKind::ResolverGlitch);
        assert_eq!(f.params.joint, 2);
        assert_eq!(f.params.counts, 3000.0);
        assert_eq!(f.start, FaultStart::FirstContact);
        assert_eq!(f.duration_s, Some(0.5));
        let f = FaultSpec::from_table(
            1,
            &table("kind = \"amp-trip\"\nstart = \"contact-force\"\nforce_n = 40\n"),
        )
        .unwrap();
        assert_eq!(f.start, FaultStart::ContactForce(40.0));
        assert_eq!(f.duration_s, None);
        let f =
            FaultSpec::from_table(2, &table("kind = \"controller-kill\"\nstart = 1\n")).unwrap();
        assert_eq!(f.start, FaultStart::At(1.0));
    }

    #[test]
    fn errors_name_the_field() {
        let e = |s: &str| {
            parse_faults(&[table("kind = \"lvdt-stuck\""), table(s)])
                .unwrap_err()
                .to_string()
        };
        let m = e("kind = \"nope\"");
        assert!(
            m.contains("faults[1].kind") && m.contains("resolver-stuck"),
            "{m}"
        );
        let m = e("kind = \"lvdt-open\"\nrail = \"middle\"");
        assert!(m.contains("faults[1].rail"), "{m}");
        let m = e("kind = \"lvdt-open\"\njoint = 1");
        assert!(m.contains("faults[1].joint"), "{m}");
        let m = e("kind = \"sensor-delay\"\ncycles = 1000");
        assert!(m.contains("faults[1].cycles"), "{m}");
        let m = e("kind = \"plant-kill\"\nstart = \"first-contact\"");
        assert!(m.contains("faults[1].start"), "{m}");
        let m = e("kind = \"resolver-stuck\"\njoint = 0");
        assert!(m.contains("faults[1].joint"), "{m}");
        let m = e("kind = \"amp-trip\"\nstart = \"contact-force\"");
        assert!(m.contains("faults[1].force_n"), "{m}");
    }

    #[test]
    fn requests_carry_the_spec() {
        let mut s = FaultSpec::new(FaultKind::AmpGain, FaultStart::At(0.0), Some(1.5));
        s.params.gain = 0.5;
        s.params.joint = 2;
        let r = FaultRequest::activate(&s);
        let back = r.spec().unwrap();
        assert_eq!(back.kind, s.kind);
        assert_eq!(back.params, s.params);
        assert_eq!(back.duration_s, Some(1.5));
    }
}
