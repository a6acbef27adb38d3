//! The catalogue of fault kinds: the [`FaultKind`] enum and its [`CATALOGUE`] are written
//! from one list (the `catalogue!` invocation below), so a kind cannot be named without its
//! entry: its TOML name, wire code, target, the time modes it runs in, parameters with
//! their defaults, and the class the campaign (`msr-hil faults`) runs it in.

use super::params::{self, Param};
use crate::config::TimeMode;

/// Where a fault kind is executed.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum FaultTarget {
    /// The plant daemon's injector, on the registers: sensors and amplifiers.
    Registers,
    /// The plant daemon's injector, on the link: the frames it sends, the commands it
    /// receives.
    Link,
    /// The controller (forwarded by the plant over the fault service).
    Controller,
    /// The bench supervisor (processes, CPU hog).
    Bench,
    /// The network between the plant's host and a remote controller's: executed by the
    /// plant-side bridge of `msr-hil run --remote-controller` (its outage window); the
    /// plant daemon and the controller never act on it.
    Network,
}

impl FaultTarget {
    /// The name in the events (`target`): `plant` for both plant targets.
    pub fn name(self) -> &'static str {
        match self {
            Self::Registers | Self::Link => "plant",
            Self::Controller => "controller",
            Self::Bench => "bench",
            Self::Network => "network",
        }
    }

    /// True for the targets of the plant daemon's injector.
    pub fn is_plant(self) -> bool {
        matches!(self, Self::Registers | Self::Link)
    }

    /// True for the targets whose declared faults the plant daemon schedules (its own and
    /// the controller's, which it forwards); bench and network faults are executed
    /// elsewhere and take a time start only.
    pub fn scheduled_by_plant(self) -> bool {
        !matches!(self, Self::Bench | Self::Network)
    }

    /// The time modes a fault of this target is executed in, and why not the others (a
    /// scenario declaring it in another mode is refused with that reason): the plant's
    /// and the controller's faults act in both; the bench's act on the wall clock, which
    /// a lockstep run does not follow (it runs faster than real time, and a stalled or
    /// slowed process only pauses it); the network's need a remote controller, which
    /// runs in realtime.
    pub const fn modes(self) -> (&'static [TimeMode], &'static str) {
        match self {
            Self::Registers | Self::Link | Self::Controller => {
                (&[TimeMode::Realtime, TimeMode::Lockstep], "")
            }
            Self::Bench => (
                &[TimeMode::Realtime],
                "the bench executes process and CPU faults on the wall clock, which a \
                 lockstep run does not follow",
            ),
            Self::Network => (
                &[TimeMode::Realtime],
                "a network fault needs a remote controller, which runs in realtime",
            ),
        }
    }
}

/// When the campaign starts a fault.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum CampaignStart {
    /// It breaks a channel: 50 ms after first contact (≈ 0.30 s).
    AfterContact,
    /// It degrades rather than breaks (noise, bias, delays, gain): in steady contact, 1.0 s,
    /// because the paper run's approach overshoot takes the mass to the LVDT's rail (peak
    /// |em| ≈ 46 mm, the rail is 45.8 mm beyond xmd), where any disturbance can prolong the
    /// rail period past `lvdt_rail_max_cycles` and the rail rule, not the fault, would end
    /// the run.
    SteadyContact,
    /// A bench fault: 0.35 s after the controller started, on the bench's clock.
    BenchClock,
    /// A network fault: 0.35 s after the plant's first register window (≈ plant time,
    /// on the plant-side bridge's clock), with a loopback remote controller.
    LinkClock,
}

/// Which recorded topics may have sequence gaps because of the fault.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum ExpectedGaps {
    /// None.
    None,
    /// The sensor frames (dropped, delayed or reordered by the link).
    Sensor,
    /// Any topic (a stalled process, or a CPU hog that can starve the recorder).
    Any,
}

/// Which process's end a fault takes out of the recording: killed, it sends no stop event
/// and its last messages are whatever it had sent; cut off by a network outage, its last
/// messages and its stop are lost with the link. Every other process ends with its stop
/// event, and the campaign checks its streams up to it.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum LostEnd {
    /// None: every process ends with its stop event.
    None,
    /// The plant daemon's (killed).
    Plant,
    /// The (first) controller's (killed, or behind a lost link).
    Controller,
}

/// The response the campaign expects of a kind (the decided responses of the fault
/// table): what makes its entry pass or fail in `msr-hil faults --junit`.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum Expected {
    /// Detected: a controller safe stop, the plant watchdog's trip or counted overruns.
    Detected,
    /// Rides through: nothing detects it; the degradation is measured.
    RidesThrough,
    /// Either, depending on the run (the figures are measured, the response is not
    /// judged).
    Either,
}

impl Expected {
    /// In words, for a report.
    pub fn text(self) -> &'static str {
        match self {
            Self::Detected => "detected (safe stop, watchdog trip or counted overruns)",
            Self::RidesThrough => "rides through (nothing detects it)",
            Self::Either => "either rides through or is detected",
        }
    }
}

/// How the campaign runs a kind.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct CampaignClass {
    /// When it starts.
    pub start: CampaignStart,
    /// How long it lasts, s (`None`: to the end of the run).
    pub duration_s: Option<f64>,
    /// Extra `key = value` lines of its `[[faults]]` table.
    pub params: &'static str,
    /// Topics it may leave gaps in.
    pub gaps: ExpectedGaps,
    /// It is detected by the controller's counted deadline overruns.
    pub overruns: bool,
    /// The process whose end it takes out of the recording.
    pub lost_end: LostEnd,
    /// The response expected of it.
    pub expect: Expected,
}

impl CampaignClass {
    /// A fault that breaks a channel, for 1 s.
    pub const fn breaks(params: &'static str) -> Self {
        Self {
            start: CampaignStart::AfterContact,
            duration_s: Some(1.0),
            params,
            gaps: ExpectedGaps::None,
            overruns: false,
            lost_end: LostEnd::None,
            expect: Expected::Detected,
        }
    }
    /// A degradation, for 1 s: expected to ride through.
    pub const fn degrades(params: &'static str) -> Self {
        Self {
            start: CampaignStart::SteadyContact,
            expect: Expected::RidesThrough,
            ..Self::breaks(params)
        }
    }
    /// The same, expecting `expect`.
    pub const fn expect(self, expect: Expected) -> Self {
        Self { expect, ..self }
    }
    /// A bench fault lasting `duration_s`.
    pub const fn bench(duration_s: Option<f64>) -> Self {
        Self {
            start: CampaignStart::BenchClock,
            duration_s,
            ..Self::breaks("")
        }
    }
    /// A network fault lasting `duration_s` (run with a loopback remote controller).
    pub const fn network(duration_s: Option<f64>) -> Self {
        Self {
            start: CampaignStart::LinkClock,
            duration_s,
            ..Self::breaks("")
        }
    }
    /// The same, with gaps expected in `gaps`.
    pub const fn gaps(self, gaps: ExpectedGaps) -> Self {
        Self { gaps, ..self }
    }
    /// The same, taking `process`'s end out of the recording.
    pub const fn lost_end(self, process: LostEnd) -> Self {
        Self {
            lost_end: process,
            ..self
        }
    }
    /// The same, detected by counted overruns.
    pub const fn overruns(self) -> Self {
        Self {
            overruns: true,
            expect: Expected::Detected,
            ..self
        }
    }
}

/// One kind's entry in the catalogue.
#[derive(Debug, Clone, Copy)]
pub struct KindInfo {
    /// The kind.
    pub kind: FaultKind,
    /// Its TOML / command-line name.
    pub name: &'static str,
    /// What it does (its entry's doc comment, the text of [`FaultKind`]'s variant).
    pub doc: &'static str,
    /// The name of a live fault of this kind (`live:<name>`).
    pub live_name: &'static str,
    /// Where it is executed.
    pub target: FaultTarget,
    /// The time modes it runs in (its target's, [`FaultTarget::modes`]).
    pub modes: &'static [TimeMode],
    /// The TOML keys it takes beyond the common ones, with their defaults.
    pub params: &'static [(Param, f64)],
    /// How the campaign runs it.
    pub campaign: CampaignClass,
}

macro_rules! catalogue {
    ($( $(#[doc = $doc:literal])* $variant:ident = $code:literal, $name:literal,
        $target:ident, [$($param:ident = $default:expr),* $(,)?], $campaign:expr; )*) => {
        /// The kinds of fault, with their TOML names and wire codes; each kind's entry in
        /// [`CATALOGUE`] has its parameters (TOML keys, with defaults):
        #[derive(Debug, Clone, Copy, PartialEq, Eq, Hash, PartialOrd, Ord)]
        #[repr(u32)]
        pub enum FaultKind {
            $( $(#[doc = $doc])* $variant = $code, )*
        }

        const N_KINDS: usize = [$($code),*].len();

        /// The catalogue: one entry per kind, in catalogue order.
        pub static CATALOGUE: [KindInfo; N_KINDS] = [$(
            KindInfo {
                kind: FaultKind::$variant,
                name: $name,
                doc: concat!($($doc, "\n"),*),
                live_name: concat!("live:", $name),
                target: FaultTarget::$target,
                modes: FaultTarget::$target.modes().0,
                params: &[$((params::$param, $default)),*],
                campaign: $campaign,
            },
        )*];

        /// Every kind, in catalogue order.
        pub const ALL_KINDS: [FaultKind; N_KINDS] = [$(FaultKind::$variant),*];
    };
}

use CampaignClass as C;
use Expected::{Detected, Either};
use ExpectedGaps::{Any, Sensor};

catalogue! {
    /// `resolver-stuck`: the resolver count of `joint` (1 or 2) freezes at its value at
    /// activation.
    ResolverStuck = 1, "resolver-stuck", Registers, [JOINT = 1.0], C::breaks("joint = 1");
    /// `resolver-glitch`: one sample of `joint` reads `counts` more.
    ResolverGlitch = 2, "resolver-glitch", Registers, [JOINT = 1.0, COUNTS = 3000.0],
        C::breaks("joint = 1");
    /// `resolver-dropout`: the register of `joint` is no longer updated; with `every` = N
    /// (0 = never) it is refreshed once every N samples only.
    ResolverDropout = 3, "resolver-dropout", Registers, [JOINT = 1.0, EVERY = 0.0],
        C::breaks("joint = 2");
    /// `resolver-noise`: Gaussian noise of `sigma` counts on `joint`.
    ResolverNoise = 4, "resolver-noise", Registers, [JOINT = 1.0, SIGMA = 20.0],
        C::degrades("joint = 1\nsigma = 20");
    /// `resolver-reversed`: `joint` counts the wrong way from its value at activation.
    ResolverReversed = 5, "resolver-reversed", Registers, [JOINT = 1.0], C::breaks("joint = 1");
    /// `lvdt-stuck`: the LVDT code freezes at its value at activation.
    LvdtStuck = 10, "lvdt-stuck", Registers, [], C::breaks("");
    /// `lvdt-bias`: the LVDT reads `bias_m` plus `drift_m_s`·t more, t from activation.
    LvdtBias = 11, "lvdt-bias", Registers, [BIAS_M = 1e-3, DRIFT_M_S = 0.0],
        C::degrades("bias_m = 0.001\ndrift_m_s = 0.002").expect(Detected);
    /// `lvdt-noise`: a burst of Gaussian noise of `sigma` m.
    LvdtNoise = 12, "lvdt-noise", Registers, [SIGMA = 1e-4], C::degrades("sigma = 1e-4");
    /// `lvdt-open`: open circuit: the code jumps to a rail, `rail` = "high" or "low".
    LvdtOpen = 13, "lvdt-open", Registers, [RAIL = 1.0], C::breaks("");
    /// `lvdt-out-of-range`: the reading runs away at `rate_m_s` until it sits on the high
    /// rail (a mass beyond the ±50.8 mm span).
    LvdtOutOfRange = 14, "lvdt-out-of-range", Registers, [RATE_M_S = 0.5], C::breaks("");
    /// `amp-trip`: the amplifier of `joint` (1, 2, or 0 = both) latches a TRIP fault: zero
    /// torque, FAULT|TRIP bits, until cleared (the latch outlives the fault's duration, as
    /// on real hardware).
    AmpTrip = 20, "amp-trip", Registers, [AMP_JOINT = 0.0], C::breaks("");
    /// `amp-derate`: the torque `joint` (0 = both) delivers is limited to `limit_nm`.
    AmpDerate = 21, "amp-derate", Registers, [AMP_JOINT = 0.0, LIMIT_NM = 5.0],
        C::degrades("limit_nm = 5").expect(Either);
    /// `amp-gain`: `joint` (0 = both) delivers `gain` × τ + `offset_nm` while enabled.
    AmpGain = 22, "amp-gain", Registers, [AMP_JOINT = 0.0, GAIN = 0.8, OFFSET_NM = 0.0],
        C::degrades("gain = 0.7\noffset_nm = 0.5");
    /// `amp-delay`: the amplifiers act on the command of `cycles` commands ago.
    AmpDelay = 23, "amp-delay", Registers, [CYCLES = 4.0], C::degrades("cycles = 8");
    /// `sensor-drop`: each sensor frame is lost with `probability`.
    SensorDrop = 30, "sensor-drop", Link, [PROBABILITY = 1.0], C::breaks("").gaps(Sensor);
    /// `sensor-delay`: sensor frames reach the controller `cycles` frames late.
    SensorDelay = 31, "sensor-delay", Link, [CYCLES = 4.0],
        C::degrades("cycles = 8").gaps(Sensor).expect(Detected);
    /// `sensor-duplicate`: every sensor frame is sent twice.
    SensorDuplicate = 32, "sensor-duplicate", Link, [], C::degrades("");
    /// `sensor-reorder`: sensor frames are sent in swapped pairs.
    SensorReorder = 33, "sensor-reorder", Link, [], C::degrades("").gaps(Sensor);
    /// `command-drop`: each command is lost with `probability`.
    CommandDrop = 34, "command-drop", Link, [PROBABILITY = 1.0],
        C::degrades("probability = 0.5");
    /// `command-delay`: commands reach the amplifiers `cycles` commands late.
    CommandDelay = 35, "command-delay", Link, [CYCLES = 4.0], C::degrades("cycles = 8");
    /// `command-duplicate`: every command is delivered twice.
    CommandDuplicate = 36, "command-duplicate", Link, [], C::degrades("");
    /// `command-reorder`: commands are delivered in swapped pairs.
    CommandReorder = 37, "command-reorder", Link, [], C::degrades("");
    /// `controller-kill`: SIGKILL to the controller.
    ControllerKill = 40, "controller-kill", Bench, [], C::bench(None).lost_end(LostEnd::Controller);
    /// `plant-kill`: SIGKILL to the plant daemon.
    PlantKill = 41, "plant-kill", Bench, [], C::bench(None).lost_end(LostEnd::Plant);
    /// `controller-stall`: SIGSTOP to the controller, SIGCONT after `duration_s`.
    ControllerStall = 42, "controller-stall", Bench, [], C::bench(Some(0.5)).gaps(Any);
    /// `plant-stall`: SIGSTOP to the plant daemon, SIGCONT after `duration_s`.
    PlantStall = 43, "plant-stall", Bench, [], C::bench(Some(0.5)).gaps(Any);
    /// `controller-restart`: SIGKILL to the controller, then a fresh one after
    /// `duration_s` (default 0.2 s).
    ControllerRestart = 44, "controller-restart", Bench, [],
        C::bench(Some(0.1)).lost_end(LostEnd::Controller).expect(Either);
    /// `cpu-hog`: a busy thread pinned to `cpu` (default rt.controller.cpu) for
    /// `duration_s`.
    CpuHog = 50, "cpu-hog", Bench, [CPU = -1.0], C::bench(Some(1.0)).gaps(Any).overruns().expect(Either);
    /// `compute-overrun`: the controller busy-waits `us` µs in every cycle while active.
    ComputeOverrun = 51, "compute-overrun", Controller, [US = 800.0],
        C::degrades("us = 700").overruns();
    /// `network-outage`: every message between the plant's host and a remote controller's
    /// is dropped, both ways, from `start` (s after the plant's first register window)
    /// for `duration_s` (absent: to the end of the run). Needs `msr-hil run
    /// --remote-controller` (a run with its controller here is refused); the plant-side
    /// bridge executes it.
    NetworkOutage = 60, "network-outage", Network, [],
        C::network(Some(0.2)).lost_end(LostEnd::Controller);
}

impl FaultKind {
    /// This kind's catalogue entry.
    pub fn info(self) -> &'static KindInfo {
        // The catalogue has an entry for every variant (both are written by `catalogue!`),
        // so the search always finds one; the fallback is never taken.
        CATALOGUE
            .iter()
            .find(|e| e.kind == self)
            .unwrap_or(&CATALOGUE[0])
    }

    /// The TOML / command-line name.
    pub fn name(self) -> &'static str {
        self.info().name
    }

    /// The kind of a name.
    pub fn from_name(name: &str) -> Option<Self> {
        CATALOGUE.iter().find(|e| e.name == name).map(|e| e.kind)
    }

    /// The kind of a wire code.
    pub fn from_code(code: u32) -> Option<Self> {
        ALL_KINDS.iter().copied().find(|k| *k as u32 == code)
    }

    /// Where it is executed.
    pub fn target(self) -> FaultTarget {
        self.info().target
    }

    /// The TOML keys this kind takes, beyond the common ones.
    pub fn param_keys(self) -> impl Iterator<Item = &'static str> {
        self.info().params.iter().map(|(p, _)| p.key)
    }

    /// The defaults of this kind's parameters (the other fields stay zero).
    pub fn default_params(self) -> super::FaultParams {
        let mut p = super::FaultParams::default();
        for (param, default) in self.info().params {
            param.set(&mut p, *default);
        }
        p
    }
}
