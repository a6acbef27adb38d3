//! The faults of a re-simulated run ([`crate::tools::resim`]): which can be re-simulated and why
//! not the others, and the injector's recorded decisions, read from the plant's fault
//! events.
//!
//! The plant's injector says each activation and clearing with where it fell among the
//! plant's work (the truth record it followed, `truth_seq`; the sensor samples begun,
//! `samples`; the commands taken, `commands`), a live fault's parameters, and each value a
//! sensor tap held with the instant of the register it held (`state = "held"`,
//! `register_ns`). The re-simulation makes each decision at the same place, so the faults
//! act on the same samples and commands; the noise draws come from the run's seed in the
//! same order. In a what-if (other gains), the same faults start and end at the same
//! places and act on the registers and torques the other commands give.
//!
//! A link fault that holds windows or commands back (a delay, a reorder), or drops or
//! doubles commands, is re-simulated from what the plant said its link did (`/msr/link`,
//! see [`crate::tools::resim`]); a run recorded without that is refused.

use anyhow::{Context, bail};
use msr_shared::faults::{FaultKind, FaultSpec, FaultStart, FaultTarget};
use serde_json::Value;
use std::borrow::Cow;
use std::collections::BTreeMap;

/// Why a fault of `kind` cannot be re-simulated, or `None` if it can.
pub fn not_resimulable(kind: FaultKind) -> Option<&'static str> {
    use FaultKind::*;
    match kind {
        ControllerKill | PlantKill | ControllerRestart => Some(
            "a process was killed (and restarted): the re-simulation runs one plant and \
             one controller from start to end, and the state a restarted process started \
             from is not in the recording",
        ),
        NetworkOutage => Some(
            "what crossed the network between the hosts, and when, is the bridges', not in \
             the recording",
        ),
        _ => match kind.target() {
            FaultTarget::Registers
            | FaultTarget::Link
            | FaultTarget::Controller
            | FaultTarget::Bench => None,
            FaultTarget::Network => Some("a network fault is not in the recording"),
        },
    }
}

/// One recorded decision of the injector.
#[derive(Debug, Clone)]
pub struct Decision {
    /// The fault slot.
    pub slot: usize,
    /// Activation (with its start time and, for a live fault, its spec) or clearing.
    pub what: What,
    /// The seq of the truth record whose tick it followed.
    pub truth_seq: u64,
    /// Sensor samples begun before it.
    pub samples: u64,
    /// Commands taken before it.
    pub commands: u64,
    /// Commands that came to the link before it (absent from recordings that did not say
    /// it; they were taken as they came).
    pub arrivals: Option<u64>,
}

/// What a decision did.
#[derive(Debug, Clone)]
pub enum What {
    /// The slot became active at plant time `started_s`; `live`: the live fault's spec.
    Activate {
        /// Plant time of the activation, s.
        started_s: f64,
        /// The spec of a live fault (`None`: the declared fault of the slot).
        live: Option<FaultSpec>,
    },
    /// The slot was cleared.
    Clear,
}

/// Whether a fault of `kind` acts through the link in a way only the link's recorded
/// passages (`/msr/link`) say: which windows the controller got from the plant as it was
/// earlier, which commands reached the board.
pub fn needs_passages(kind: FaultKind) -> bool {
    use FaultKind::*;
    matches!(
        kind,
        SensorDelay
            | SensorReorder
            | CommandDrop
            | CommandDelay
            | CommandDuplicate
            | CommandReorder
    )
}

/// Every decision of a run, in the order they were made, and the held registers.
#[derive(Debug, Clone, Default)]
pub struct Decisions {
    /// Activations and clearings, in order.
    pub list: Vec<Decision>,
    /// Sample number (samples begun, the sample's own included) → the instants of the
    /// registers a tap held in it, ns.
    pub holds: BTreeMap<u64, Vec<u64>>,
    /// Sample number of a hold → the commands taken before it (the window was prepared
    /// then, from the plant as it was).
    pub hold_commands: BTreeMap<u64, u64>,
}

fn field(e: &Value, key: &str) -> anyhow::Result<u64> {
    e[key].as_u64().with_context(|| {
        format!(
            "a fault event has no {key:?} (where the injector decided it): the run was \
             recorded by a version that did not record the injector's decisions, so its \
             faults cannot be re-simulated; use the open-loop replay (without \
             --closed-loop). The event: {e}"
        )
    })
}

/// A live fault's spec, from its activation event (kind, duration, parameters).
fn live_spec(e: &Value, kind: FaultKind) -> FaultSpec {
    let mut params = kind.default_params();
    for (p, _) in kind.info().params {
        if let Some(v) = e[p.key].as_f64() {
            p.set(&mut params, v);
        }
    }
    FaultSpec {
        name: Cow::Borrowed(kind.info().live_name),
        kind,
        params,
        start: FaultStart::At(0.0),
        delay_s: 0.0,
        duration_s: e["duration_s"].as_f64(),
    }
}

impl Decisions {
    /// The decisions in `events` (the plant's `fault` events), checking each fault is one
    /// the re-simulation can make: a refusal names the fault and why. `passages`: the
    /// recorder took what the link did (a link fault that needs it cannot be re-simulated
    /// without).
    pub fn from_events(events: &[Value], passages: bool) -> anyhow::Result<Self> {
        let mut d = Decisions::default();
        for e in events {
            if e["source"] != "plant-daemon" || e["kind"] != "fault" {
                continue;
            }
            let state = e["state"].as_str().unwrap_or_default();
            if state == "refused" {
                continue;
            }
            let name = e["fault"].as_str().unwrap_or_default();
            let kind = FaultKind::from_name(name)
                .with_context(|| format!("a fault event names no known fault: {e}"))?;
            if let Some(why) = not_resimulable(kind) {
                bail!("the run injected {name}, which cannot be re-simulated: {why}");
            }
            if needs_passages(kind) && !passages {
                bail!(
                    "the run injected {name}, and its recording does not say what the link \
                     did (no /msr/link): it was recorded by a version that did not record \
                     it, so it cannot be re-simulated; use the open-loop replay (without \
                     --closed-loop)"
                );
            }
            let slot = field(e, "slot")? as usize;
            let samples = field(e, "samples")?;
            if state == "held" {
                d.holds
                    .entry(samples)
                    .or_default()
                    .push(field(e, "register_ns")?);
                d.hold_commands.insert(samples, field(e, "commands")?);
                continue;
            }
            let what = match state {
                "active" => What::Activate {
                    started_s: e["plant_time_s"]
                        .as_f64()
                        .with_context(|| format!("a fault activation has no plant_time_s: {e}"))?,
                    live: (e["live"] == true).then(|| live_spec(e, kind)),
                },
                "cleared" => What::Clear,
                other => {
                    bail!("a fault event of state {other:?} is not one the injector writes: {e}")
                }
            };
            d.list.push(Decision {
                slot,
                what,
                truth_seq: field(e, "truth_seq")?,
                samples,
                commands: field(e, "commands")?,
                arrivals: e["arrivals"].as_u64(),
            });
        }
        Ok(d)
    }
}

/// Refuses a run whose scenario declares a fault the re-simulation cannot make, naming
/// it and why.
pub fn check_declared(faults: &[FaultSpec]) -> anyhow::Result<()> {
    for f in faults {
        if let Some(why) = not_resimulable(f.kind) {
            bail!(
                "the run injected {} ({}), which cannot be re-simulated: {why}",
                f.kind.name(),
                f.name
            );
        }
    }
    Ok(())
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn every_kind_is_either_resimulable_or_says_why_not() {
        for k in msr_shared::faults::ALL_KINDS {
            if let Some(why) = not_resimulable(k) {
                assert!(why.len() > 20, "{k:?}");
            }
        }
        assert!(not_resimulable(FaultKind::LvdtNoise).is_none());
        assert!(not_resimulable(FaultKind::AmpTrip).is_none());
        assert!(not_resimulable(FaultKind::PlantKill).is_some());
    }

    #[test]
    fn decisions_are_read_with_where_they_fell() {
        let ev = |s: &str| serde_json::from_str::<Value>(s).unwrap();
        let events = [
            ev(
                r#"{"source":"plant-daemon","kind":"fault","state":"active","fault":"amp-gain","slot":8,"live":true,"plant_time_s":0.25,"duration_s":null,"gain":0.5,"truth_seq":500,"samples":501,"commands":499}"#,
            ),
            ev(
                r#"{"source":"plant-daemon","kind":"fault","state":"held","fault":"lvdt-stuck","slot":0,"register_ns":1000,"truth_seq":3,"samples":4,"commands":3}"#,
            ),
            ev(
                r#"{"source":"plant-daemon","kind":"fault","state":"cleared","fault":"amp-gain","slot":8,"live":true,"plant_time_s":0.5,"truth_seq":1000,"samples":1001,"commands":999}"#,
            ),
        ];
        let d = Decisions::from_events(&events, false).unwrap();
        assert_eq!(d.list.len(), 2);
        assert_eq!(
            (
                d.list[0].slot,
                d.list[0].truth_seq,
                d.list[0].samples,
                d.list[0].commands
            ),
            (8, 500, 501, 499)
        );
        let What::Activate {
            started_s,
            live: Some(spec),
        } = &d.list[0].what
        else {
            panic!("{:?}", d.list[0]);
        };
        assert_eq!(
            (*started_s, spec.params.gain, spec.kind),
            (0.25, 0.5, FaultKind::AmpGain)
        );
        assert_eq!((&d.holds[&4], d.hold_commands[&4]), (&vec![1000], 3));
        let old = [ev(
            r#"{"source":"plant-daemon","kind":"fault","state":"active","fault":"amp-gain","slot":0,"plant_time_s":0.25}"#,
        )];
        let e = Decisions::from_events(&old, false).unwrap_err().to_string();
        assert!(e.contains("did not record the injector's decisions"), "{e}");
        let kill = [ev(
            r#"{"source":"plant-daemon","kind":"fault","state":"active","fault":"plant-kill","slot":0}"#,
        )];
        let e = Decisions::from_events(&kill, false)
            .unwrap_err()
            .to_string();
        assert!(e.contains("plant-kill") && e.contains("killed"), "{e}");
        let delay = [ev(
            r#"{"source":"plant-daemon","kind":"fault","state":"active","fault":"command-delay","slot":0,"plant_time_s":0.25,"truth_seq":500,"samples":501,"commands":499}"#,
        )];
        let e = Decisions::from_events(&delay, false)
            .unwrap_err()
            .to_string();
        assert!(
            e.contains("command-delay") && e.contains("/msr/link"),
            "{e}"
        );
        assert_eq!(Decisions::from_events(&delay, true).unwrap().list.len(), 1);
    }
}
