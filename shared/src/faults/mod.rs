//! The fault catalogue ([`CATALOGUE`]: one entry per kind, with its name, code, target,
//! parameters and defaults, and its campaign class), typed, validated fault specifications
//! parsed from a scenario's `[[faults]]` tables, and the [`FaultRequest`] wire type for
//! live injection.
//!
//! # Adding a kind
//!
//! One entry in `catalogue.rs` (the enum variant and its [`KindInfo`] are written there
//! once), and its behaviour where it acts: the plant's injector (`plant_daemon::faults`),
//! the controller, or the bench (`msr_hil::faults`). The campaign runs it from its entry;
//! the tests check that every kind parses, round-trips and has a campaign class.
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
//!   (`msr-hil run`), which owns the child processes, on the wall clock. They take a
//!   time start only, and a lockstep scenario refuses them (see [`FaultTarget::modes`]);
//! * the **network** fault (`network-outage`) is executed by the plant-side bridge of a
//!   run with a remote controller (`msr-hil run --remote-controller`): it drops what
//!   crosses the link. It takes a time start only; the plant daemon and the controller
//!   never act on it, and a run without a remote controller refuses it.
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

mod catalogue;
// One parameter a line: the table of params.rs reads as a table.
#[rustfmt::skip::macros(param)]
mod params;
pub(crate) mod table;

pub use catalogue::{
    ALL_KINDS, CATALOGUE, CampaignClass, CampaignStart, Expected, ExpectedGaps, FaultKind,
    FaultTarget, KindInfo, LostEnd,
};
pub use params::{FaultParams, PARAMS, Param, ParamValue, WIRE_LEN};
pub use table::parse_faults;

use crate::wire::Header;
use iceoryx2::prelude::ZeroCopySend;
use std::borrow::Cow;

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
    /// Display name (default: the kind's name; a live fault's: `live:<kind>`). Borrowed
    /// from the catalogue unless the scenario names it, so making a live fault's spec in
    /// the plant's loop does not allocate.
    pub name: Cow<'static, str>,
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
            name: Cow::Borrowed(kind.name()),
            kind,
            params: kind.default_params(),
            start,
            delay_s: 0.0,
            duration_s,
        }
    }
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
    pub params: [f64; WIRE_LEN],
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

    /// The spec this request describes (named `live:<kind>`), if the kind is known. Does
    /// not allocate (the name is the catalogue's), for the plant's loop.
    pub fn spec(&self) -> Option<FaultSpec> {
        let kind = FaultKind::from_code(self.kind)?;
        Some(FaultSpec {
            name: Cow::Borrowed(kind.info().live_name),
            kind,
            params: FaultParams::from_array(&self.params),
            start: FaultStart::At(0.0),
            delay_s: 0.0,
            duration_s: (self.duration_s > 0.0).then_some(self.duration_s),
        })
    }
}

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
        assert_eq!(seen.len(), CATALOGUE.len());
        for (e, k) in CATALOGUE.iter().zip(ALL_KINDS) {
            assert_eq!(e.kind, k);
            assert_eq!(k.info().kind, k);
            assert_eq!(e.live_name, format!("live:{}", e.name));
            let mut keys: Vec<_> = k.param_keys().collect();
            keys.sort();
            keys.dedup();
            assert_eq!(keys.len(), e.params.len(), "{}: a key twice", e.name);
        }
        assert_eq!(FaultKind::PlantKill.target(), FaultTarget::Bench);
        assert_eq!(FaultKind::CpuHog.target(), FaultTarget::Bench);
        assert_eq!(FaultKind::ComputeOverrun.target(), FaultTarget::Controller);
        assert_eq!(FaultKind::CommandReorder.target(), FaultTarget::Link);
        assert_eq!(FaultKind::LvdtOpen.target(), FaultTarget::Registers);
        assert_eq!(FaultKind::NetworkOutage.target(), FaultTarget::Network);
        assert!(!FaultTarget::Network.scheduled_by_plant());
        assert!(!FaultTarget::Bench.scheduled_by_plant());
        assert!(FaultTarget::Controller.scheduled_by_plant());
    }

    /// Every kind's defaults are within its parameters' ranges (or the CPU's "none"), and
    /// every kind's spec, defaults or not, round-trips through its `[[faults]]` table.
    #[test]
    fn every_kind_round_trips_through_its_table() {
        for e in &CATALOGUE {
            for (p, d) in e.params {
                let none = p.key == "cpu" && *d == -1.0;
                assert!(none || (p.lo..=p.hi).contains(d), "{}.{}", e.name, p.key);
            }
            let start = if !e.target.scheduled_by_plant() {
                FaultStart::At(0.35)
            } else {
                FaultStart::ContactForce(12.5)
            };
            let mut s = FaultSpec::new(e.kind, start, Some(0.25));
            let back = FaultSpec::from_table(0, &s.to_table()).unwrap();
            assert_eq!(back, s, "{}", e.name);
            for (p, _) in e.params {
                let v = if p.value == ParamValue::Rail {
                    0.0
                } else {
                    p.hi
                };
                p.set(&mut s.params, v);
            }
            s.name = "renamed".into();
            s.delay_s = 0.125;
            let back = FaultSpec::from_table(3, &s.to_table()).unwrap();
            assert_eq!(back, s, "{}", e.name);
            let r = FaultRequest::activate(&s).spec().unwrap();
            assert_eq!((r.kind, r.params), (s.kind, s.params), "{}", e.name);
        }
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
        for (table, field) in [
            ("kind = \"lvdt-open\"\nrail = \"middle\"", "rail"),
            ("kind = \"lvdt-open\"\njoint = 1", "joint"),
            ("kind = \"sensor-delay\"\ncycles = 1000", "cycles"),
            ("kind = \"plant-kill\"\nstart = \"first-contact\"", "start"),
            (
                "kind = \"network-outage\"\nstart = \"first-contact\"",
                "start",
            ),
            ("kind = \"resolver-stuck\"\njoint = 0", "joint"),
            ("kind = \"amp-trip\"\nstart = \"contact-force\"", "force_n"),
        ] {
            let m = e(table);
            assert!(m.contains(&format!("faults[1].{field}")), "{table}: {m}");
        }
    }

    #[test]
    fn requests_carry_the_spec() {
        let mut s = FaultSpec::new(FaultKind::AmpGain, FaultStart::At(0.0), Some(1.5));
        s.params.gain = 0.5;
        s.params.joint = 2;
        let r = FaultRequest::activate(&s);
        let back = r.spec().unwrap();
        assert_eq!(back.name, "live:amp-gain");
        assert_eq!(back.kind, s.kind);
        assert_eq!(back.params, s.params);
        assert_eq!(back.duration_s, Some(1.5));
    }
}
