//! `msr-hil fault --instance NAME <kind> [key=value ...] [--duration S] [--clear]`: live
//! injection into a running bench. The request goes out on the instance's fault service
//! (`msr_shared::faults::FaultRequest`); the plant daemon applies sensor, amplifier and
//! link faults at its next tick (and records the activation as an event), the controller
//! applies `compute-overrun` at its next cycle. Process and CPU faults are the bench
//! supervisor's and are declared in the scenario instead.
//!
//! The plant answers every request with a `fault` event that echoes the request's stamp
//! (`request_ns`): `active` (or `cleared`), or `refused` with its reason, e.g. when all its
//! live slots hold active faults. The command waits for that answer, read like a viewer
//! reads the events ([`crate::live::Taps`]: the relay in realtime), and says what it was:
//! only a fault the plant took is reported as injected.

use crate::live::{TapSink, Taps};
use anyhow::{Context, bail};
use iceoryx2::prelude::PortFactory;
use msr_shared::faults::{FaultRequest, FaultSpec, FaultTarget};
use msr_shared::seconds::{Seconds, VALUE_NAME};
use msr_shared::services::{ServiceNames, create_node, open_fault_service};
use msr_shared::wire::{ControllerTelemetry, EventRecord, PlantTruth};
use serde_json::Value;
use std::sync::atomic::AtomicBool;
use std::time::{Duration, Instant};

/// `--duration` of a live fault: up to a day.
const DURATION: Seconds = Seconds::positive(86_400.0);

/// How long `msr-hil fault` waits for the plant's answer.
pub const ANSWER_TIMEOUT: Duration = Duration::from_secs(2);

/// What became of a request.
#[derive(Debug, Clone, PartialEq, Eq)]
pub enum Answer {
    /// The plant took it (activated, or cleared): the line for the user.
    Taken(String),
    /// The plant refused it, or did not answer: why, for the user.
    NotTaken(String),
}

/// Collects the plant's answers to one request.
struct Answers {
    request_ns: u64,
    got: Vec<Value>,
}

impl TapSink for Answers {
    fn controller(&mut self, _: &ControllerTelemetry) {}
    fn plant(&mut self, _: &PlantTruth) {}
    fn event(&mut self, e: &EventRecord) {
        if let Ok(v) = serde_json::from_str::<Value>(e.text())
            && v["source"] == "plant-daemon"
            && v["kind"] == "fault"
            && v["request_ns"].as_u64() == Some(self.request_ns)
        {
            self.got.push(v);
        }
    }
}

/// Arguments of `msr-hil fault`.
#[derive(Debug, Clone, clap::Args)]
pub struct FaultCli {
    /// Bench instance (see the run's `instance` in run.mcap or `msr-hil run --instance`).
    #[arg(long)]
    pub instance: String,
    /// Fault kind, e.g. lvdt-open, resolver-stuck, amp-trip, sensor-delay, compute-overrun.
    pub kind: String,
    /// Parameters as key=value, e.g. joint=2 cycles=8 us=600: the kind's own, each once
    /// (a live fault starts when the plant takes it: no start, delay_s or force_n; its
    /// length is --duration).
    pub params: Vec<String>,
    /// How long, s (default: permanent, until --clear).
    #[arg(long, value_name = VALUE_NAME, allow_negative_numbers = true, value_parser = DURATION)]
    pub duration: Option<Duration>,
    /// Clear every active fault of this kind instead.
    #[arg(long)]
    pub clear: bool,
}

/// Builds the spec from the command line (validated like a `[[faults]]` table).
pub fn spec_of(cli: &FaultCli) -> anyhow::Result<FaultSpec> {
    let mut t = toml::Table::new();
    t.insert("kind".into(), toml::Value::String(cli.kind.clone()));
    let mut given = Vec::new();
    for p in &cli.params {
        let Some((k, v)) = p.split_once('=') else {
            bail!("invalid parameter {p:?}: write key=value, e.g. joint=2");
        };
        if t.contains_key(k) {
            bail!("{k} is given twice; allowed: each parameter once");
        }
        given.push(k.to_string());
        let value = if let Ok(i) = v.parse::<i64>() {
            toml::Value::Integer(i)
        } else if let Ok(x) = v.parse::<f64>() {
            toml::Value::Float(x)
        } else {
            toml::Value::String(v.to_string())
        };
        t.insert(k.to_string(), value);
    }
    if let Some(d) = cli.duration {
        t.insert("duration_s".into(), toml::Value::Float(d.as_secs_f64()));
    }
    let spec = FaultSpec::from_table(0, &t).map_err(|e| {
        anyhow::anyhow!(
            "{}",
            e.to_string()
                .replace("faults[0].", "")
                .replace("`kind`", "the kind")
        )
    })?;
    // The table's other keys (name, start, force_n, delay_s, duration_s) say what a live
    // fault does not do, or what --duration says.
    if let Some(k) = given
        .iter()
        .find(|k| !spec.kind.param_keys().any(|p| p == k.as_str()))
    {
        let keys: Vec<&str> = spec.kind.param_keys().collect();
        bail!(
            "{k} is not a parameter of a live {}: a live fault starts when the plant takes it \
             (at once), is named {}, and lasts --duration S; allowed: {}",
            spec.kind.name(),
            spec.kind.info().live_name,
            if keys.is_empty() {
                "no parameters".to_string()
            } else {
                keys.join(", ")
            }
        );
    }
    if spec.kind.target() == FaultTarget::Network {
        bail!(
            "{} is executed by the plant-side bridge of a run with a remote controller: declare it in the scenario's [[faults]] (start = a time in s) or give `msr-hil run --remote-controller ENDPOINT --network-outage AT:DUR`",
            spec.kind.name()
        );
    }
    if spec.kind.target() == FaultTarget::Bench {
        bail!(
            "{} is executed by the bench supervisor: declare it in the scenario's [[faults]] (start = a time in s)",
            spec.kind.name()
        );
    }
    Ok(spec)
}

/// Sends the request and waits for the plant's answer (up to [`ANSWER_TIMEOUT`]).
/// Errors: bad input, no bench listening, iceoryx2 failures.
pub fn send(cli: &FaultCli) -> anyhow::Result<Answer> {
    let spec = spec_of(cli)?;
    let names = ServiceNames::new(&cli.instance)?;
    let node = create_node(&format!("fault-cli-{}", std::process::id()))?;
    let service = open_fault_service(&node, names.instance())?;
    let publisher = service
        .publisher_builder()
        .create()
        .map_err(|e| anyhow::anyhow!("cannot create a publisher on the fault service: {e:?}"))?;
    if service.dynamic_config().number_of_subscribers() == 0 {
        bail!(
            "no plant daemon or controller listens on instance {:?} (is the bench running?)",
            cli.instance
        );
    }
    // Subscribed before the request goes out, so the answer cannot be missed.
    let taps = Taps::open(
        &cli.instance,
        "fault",
        ANSWER_TIMEOUT,
        &AtomicBool::new(false),
    );
    let mut r = FaultRequest::activate(&spec);
    if cli.clear {
        r.activate = 0;
    }
    r.header.stamp_ns = msr_shared::clock::monotonic_ns();
    publisher
        .loan_uninit()
        .map_err(|e| anyhow::anyhow!("cannot loan a sample: {e:?}"))?
        .write_payload(r)
        .send()
        .map_err(|e| anyhow::anyhow!("cannot send: {e:?}"))
        .context("sending the fault request")?;
    let what = format!("{} on instance {:?}", spec.kind.name(), cli.instance);
    let mut taps = match taps {
        Ok(t) => t,
        Err(e) => {
            return Ok(Answer::NotTaken(format!(
                "sent {what}, but cannot read the plant's answer ({}): it may not have taken it",
                msr_shared::errors::chain_text(e.as_ref())
            )));
        }
    };
    let mut answers = Answers {
        request_ns: r.header.stamp_ns,
        got: Vec::new(),
    };
    let start = Instant::now();
    while answers.got.is_empty() && start.elapsed() < ANSWER_TIMEOUT {
        std::thread::sleep(Duration::from_millis(1));
        taps.drain(&mut answers)?;
    }
    // A clear answers once per fault cleared: take the ones that follow at once.
    std::thread::sleep(Duration::from_millis(20));
    taps.drain(&mut answers)?;
    Ok(answer(cli, &spec, &what, &answers.got))
}

/// The user's line for the plant's `answers` to a request for `spec`.
fn answer(cli: &FaultCli, spec: &FaultSpec, what: &str, answers: &[Value]) -> Answer {
    let Some(first) = answers.first() else {
        return Answer::NotTaken(format!(
            "sent {what}, but the plant did not answer within {} s: it may not have taken it",
            ANSWER_TIMEOUT.as_secs_f64()
        ));
    };
    let state = first["state"].as_str().unwrap_or("");
    match state {
        "active" => Answer::Taken(format!(
            "injected {what}{} (slot {}, plant time {:.3} s)",
            spec.duration_s
                .map(|d| format!(" for {d} s"))
                .unwrap_or_default(),
            first["slot"],
            first["plant_time_s"].as_f64().unwrap_or(f64::NAN)
        )),
        "cleared" => {
            let n = answers.iter().filter(|a| a["state"] == "cleared").count();
            Answer::Taken(format!(
                "cleared {what} ({n} fault{})",
                if n == 1 { "" } else { "s" }
            ))
        }
        _ => {
            let reason = first["reason"].as_str().unwrap_or("no reason given");
            Answer::NotTaken(if cli.clear {
                format!("nothing cleared: {reason} ({what})")
            } else {
                format!(
                    "the plant refused {what}: {reason} (it has {} live slots; `msr-hil fault \
                     --instance {} KIND --clear` clears every active fault of a kind)",
                    first["live_slots"], cli.instance
                )
            })
        }
    }
}

/// The kinds `msr-hil fault` accepts.
pub fn live_kinds() -> Vec<&'static str> {
    msr_shared::faults::ALL_KINDS
        .iter()
        .filter(|k| k.target().scheduled_by_plant())
        .map(|k| k.name())
        .collect()
}

#[cfg(test)]
mod tests {
    use super::*;

    fn cli(kind: &str, params: &[&str], duration: Option<f64>) -> FaultCli {
        FaultCli {
            instance: "x".into(),
            kind: kind.into(),
            params: params.iter().map(|p| p.to_string()).collect(),
            duration: duration.map(Duration::from_secs_f64),
            clear: false,
        }
    }

    /// A live fault takes its kind's parameters, each once: a start (`start=first-contact`
    /// was accepted and ignored, the fault started at once), a delay, a name or a
    /// duration given as a parameter is refused naming it and what is allowed, and so is
    /// a parameter given twice.
    #[test]
    fn a_live_fault_refuses_what_it_would_ignore() {
        let s = spec_of(&cli("resolver-stuck", &["joint=2"], Some(0.5))).unwrap();
        assert_eq!((s.params.joint, s.duration_s), (2, Some(0.5)));
        for (kind, params, needle) in [
            (
                "lvdt-open",
                &["start=first-contact"][..],
                "start is not a parameter of a live lvdt-open",
            ),
            (
                "amp-trip",
                &["start=contact-force", "force_n=40"],
                "is not a parameter of a live amp-trip",
            ),
            (
                "resolver-stuck",
                &["delay_s=0.5"],
                "delay_s is not a parameter",
            ),
            ("resolver-stuck", &["name=x"], "name is not a parameter"),
            (
                "resolver-stuck",
                &["duration_s=1"],
                "lasts --duration S; allowed: joint",
            ),
            (
                "resolver-stuck",
                &["joint=1", "joint=2"],
                "joint is given twice",
            ),
            ("resolver-stuck", &["kind=lvdt-open"], "kind is given twice"),
        ] {
            let e = spec_of(&cli(kind, params, None)).unwrap_err().to_string();
            assert!(e.contains(needle), "{kind} {params:?}: {e}");
        }
    }
}
