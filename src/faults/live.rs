//! `msr-hil fault --instance NAME <kind> [key=value ...] [--duration S] [--clear]`: live
//! injection into a running bench. The request goes out on the instance's fault service
//! (`msr_shared::faults::FaultRequest`); the plant daemon applies sensor, amplifier and
//! link faults at its next tick (and records the activation as an event), the controller
//! applies `compute-overrun` at its next cycle. Process and CPU faults are the bench
//! supervisor's and are declared in the scenario instead.

use anyhow::{Context, bail};
use iceoryx2::prelude::PortFactory;
use msr_shared::faults::{FaultRequest, FaultSpec, FaultTarget, open_fault_service};
use msr_shared::services::{ServiceNames, create_node};
use std::time::Duration;

/// Arguments of `msr-hil fault`.
#[derive(Debug, Clone, clap::Args)]
pub struct FaultCli {
    /// Bench instance (see the run's `instance` in run.mcap or `msr-hil run --instance`).
    #[arg(long)]
    pub instance: String,
    /// Fault kind, e.g. lvdt-open, resolver-stuck, amp-trip, sensor-delay, compute-overrun.
    pub kind: String,
    /// Parameters as key=value, e.g. joint=2 cycles=8 us=600.
    pub params: Vec<String>,
    /// How long, s (default: permanent, until --clear).
    #[arg(long)]
    pub duration: Option<f64>,
    /// Clear every active fault of this kind instead.
    #[arg(long)]
    pub clear: bool,
}

/// Builds the spec from the command line (validated like a `[[faults]]` table).
pub fn spec_of(cli: &FaultCli) -> anyhow::Result<FaultSpec> {
    let mut t = toml::Table::new();
    t.insert("kind".into(), toml::Value::String(cli.kind.clone()));
    for p in &cli.params {
        let Some((k, v)) = p.split_once('=') else {
            bail!("invalid parameter {p:?}: write key=value, e.g. joint=2");
        };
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
        t.insert("duration_s".into(), toml::Value::Float(d));
    }
    let spec = FaultSpec::from_table(0, &t).map_err(|e| {
        anyhow::anyhow!(
            "{}",
            e.to_string()
                .replace("faults[0].", "")
                .replace("`kind`", "the kind")
        )
    })?;
    if spec.kind.target() == FaultTarget::Bench {
        bail!(
            "{} is executed by the bench supervisor: declare it in the scenario's [[faults]] (start = a time in s)",
            spec.kind.name()
        );
    }
    Ok(spec)
}

/// Sends the request; returns a line for the user.
pub fn send(cli: &FaultCli) -> anyhow::Result<String> {
    let spec = spec_of(cli)?;
    let names = ServiceNames::new(&cli.instance)?;
    let node = create_node(&format!("fault-cli-{}", std::process::id()))?;
    let service = open_fault_service(&node, names.instance())?;
    let publisher = service
        .publisher_builder()
        .create()
        .map_err(|e| anyhow::anyhow!("cannot create a publisher on the fault service: {e:?}"))?;
    let mut r = FaultRequest::activate(&spec);
    if cli.clear {
        r.activate = 0;
    }
    r.header.stamp_ns = msr_shared::clock::monotonic_ns();
    let listeners = service.dynamic_config().number_of_subscribers();
    publisher
        .loan_uninit()
        .map_err(|e| anyhow::anyhow!("cannot loan a sample: {e:?}"))?
        .write_payload(r)
        .send()
        .map_err(|e| anyhow::anyhow!("cannot send: {e:?}"))
        .context("sending the fault request")?;
    // Give the subscribers' next poll a moment before the publisher goes away.
    std::thread::sleep(Duration::from_millis(20));
    if listeners == 0 {
        bail!(
            "no plant daemon or controller listens on instance {:?} (is the bench running?)",
            cli.instance
        );
    }
    Ok(format!(
        "{} {} on instance {:?}{}",
        if cli.clear { "cleared" } else { "injected" },
        spec.kind.name(),
        cli.instance,
        spec.duration_s
            .filter(|_| !cli.clear)
            .map(|d| format!(" for {d} s"))
            .unwrap_or_default()
    ))
}

/// The kinds `msr-hil fault` accepts.
pub fn live_kinds() -> Vec<&'static str> {
    msr_shared::faults::ALL_KINDS
        .iter()
        .filter(|k| k.target() != FaultTarget::Bench)
        .map(|k| k.name())
        .collect()
}
