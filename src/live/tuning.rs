//! `msr-hil tune`: the client of the controller's live-tuning service.
//!
//! `tune set k2=0.8 alpha2=12 limit=40,10` sends one request with every change; the
//! controller validates them together (a refusal changes nothing), applies them at one
//! cycle boundary and answers with that cycle. `tune get` prints the values in force.

/// Prints a line to stdout, ignoring a closed pipe (`| head`) instead of panicking.
macro_rules! say {
    ($($t:tt)*) => {{
        use std::io::Write as _;
        let _ = writeln!(std::io::stdout(), $($t)*);
    }};
}

use anyhow::{Context, bail};
use iceoryx2::prelude::PortFactory;
use msr_shared::clock::secs_text;
use msr_shared::seconds::{Seconds, VALUE_NAME};
use msr_shared::services::{ServiceNames, create_node};
use msr_shared::tuning::{
    MAX_TUNING_ITEMS, PARAMS, TuningItem, TuningRequest, TuningResponse, check_each_once, op,
    open_tuning_service, parse_assignment, status,
};
use std::time::{Duration, Instant};

/// `--timeout`: up to an hour.
const TIMEOUT: Seconds = Seconds::positive(3600.0);

/// Command line of `msr-hil tune`.
#[derive(Debug, clap::Args)]
pub struct TuneCli {
    /// Bench instance of the running controller (`msr-hil run --instance NAME`).
    #[arg(long)]
    pub instance: String,
    /// Seconds to wait for the controller to appear, and then as long again for its
    /// answer.
    #[arg(long, value_name = VALUE_NAME, default_value = "10", allow_negative_numbers = true,
          value_parser = TIMEOUT)]
    pub timeout: Duration,
    /// What to do.
    #[command(subcommand)]
    pub action: TuneAction,
}

/// `tune` actions.
#[derive(Debug, clap::Subcommand)]
pub enum TuneAction {
    /// Print the gains and torque limits in force.
    Get,
    /// Change gains or lower the torque limits: `k2=0.8 alpha2=12 k3=185,170 limit=40,10`.
    /// Tunable: k1 k2 k3[0..2] alpha1 alpha2 alpha3 alpha[0..2] gamma gamma_r[0..10]
    /// limit[0..2]. Values are checked like the configuration; limits may only be lowered
    /// (or restored up to the configured maximum). A refused change changes nothing.
    Set {
        /// `name=value` assignments.
        #[arg(required = true)]
        assignments: Vec<String>,
    },
}

/// Sends one request to the controller of `instance` and waits for its answer.
pub fn request(
    instance: &str,
    req: &TuningRequest,
    timeout: Duration,
) -> anyhow::Result<TuningResponse> {
    let names = ServiceNames::new(instance)?;
    let node = create_node(&format!("tune-{}-{}", std::process::id(), instance))?;
    let service = open_tuning_service(&node, &names)?;
    let start = Instant::now();
    while service.dynamic_config().number_of_servers() == 0 {
        if start.elapsed() > timeout {
            bail!(
                "no controller serves live tuning on instance {instance:?} (waited {} s): \
                 is `msr-hil run --instance {instance}` running?",
                secs_text(timeout.as_secs_f64())
            );
        }
        std::thread::sleep(Duration::from_millis(20));
    }
    let client = service
        .client_builder()
        .create()
        .map_err(|e| anyhow::anyhow!("cannot create a tuning client: {e:?}"))?;
    let pending = client
        .send_copy(*req)
        .map_err(|e| anyhow::anyhow!("cannot send the tuning request: {e:?}"))?;
    // The answer has its own wait, from the request: a controller that took most of the
    // timeout to appear (a bench starting on a loaded box) still gets all of it to answer.
    let start = Instant::now();
    loop {
        match pending.receive() {
            Ok(Some(r)) => return Ok(*r.payload()),
            Ok(None) => {}
            Err(e) => bail!("cannot receive the tuning answer: {e:?}"),
        }
        if start.elapsed() > timeout + crate::live::tuning::ANSWER_SLACK {
            bail!(
                "the controller did not answer within {} s",
                secs_text(timeout.as_secs_f64())
            );
        }
        std::thread::sleep(Duration::from_millis(1));
    }
}

/// Extra wait for an answer beyond `--timeout` (the controller waits up to 5 s for its
/// loop to take a change).
pub const ANSWER_SLACK: Duration = Duration::from_secs(6);

/// Builds a set request from `name=value` texts.
pub fn set_request(assignments: &[String]) -> anyhow::Result<TuningRequest> {
    let mut items = Vec::new();
    for a in assignments {
        items.extend(parse_assignment(a)?);
    }
    if items.is_empty() || items.len() > MAX_TUNING_ITEMS {
        bail!(
            "a set takes 1 to {MAX_TUNING_ITEMS} values, got {}",
            items.len()
        );
    }
    check_each_once(items.iter().map(|(name, _)| name.as_str()))?;
    let mut req = TuningRequest {
        op: op::SET,
        count: items.len() as u32,
        ..Default::default()
    };
    for (slot, (name, value)) in req.items.iter_mut().zip(&items) {
        *slot = TuningItem::new(name, *value);
    }
    Ok(req)
}

/// The values of a response as `name = value` lines.
pub fn format_values(r: &TuningResponse) -> String {
    let mut s = String::new();
    for (name, v) in PARAMS.iter().zip(r.values) {
        s.push_str(&format!("{name:<12} = {v}\n"));
    }
    s.push_str(&format!(
        "(torque limits may be set up to {} and {} N·m)\n",
        r.max_limit[0], r.max_limit[1]
    ));
    s
}

/// Runs `msr-hil tune`; returns the process exit code (0 done, 1 refused or not applied,
/// 2 bad input or no controller).
pub fn main(cli: &TuneCli) -> u8 {
    match run(cli) {
        Ok(code) => code,
        Err(e) => {
            eprintln!("msr-hil tune: {e:#}");
            2
        }
    }
}

fn run(cli: &TuneCli) -> anyhow::Result<u8> {
    let timeout = cli.timeout;
    let req = match &cli.action {
        TuneAction::Get => TuningRequest {
            op: op::GET,
            ..Default::default()
        },
        TuneAction::Set { assignments } => set_request(assignments)?,
    };
    let r = request(&cli.instance, &req, timeout).context("live tuning")?;
    match (&cli.action, r.status) {
        (TuneAction::Get, status::OK) => {
            say!("cycle {}", r.effective_cycle);
            say!("{}", format_values(&r).trim_end());
            Ok(0)
        }
        (TuneAction::Set { .. }, status::OK) => {
            say!("applied at cycle {}", r.effective_cycle);
            say!("{}", format_values(&r).trim_end());
            Ok(0)
        }
        (_, status::REJECTED) => {
            eprintln!("msr-hil tune: refused, nothing changed: {}", r.message());
            Ok(1)
        }
        _ => {
            eprintln!(
                "msr-hil tune: not applied, nothing changed: {}",
                r.message()
            );
            Ok(1)
        }
    }
}

#[cfg(test)]
mod tests {
    use super::set_request;

    /// `tune set k2=0.5 k2=0.6` is refused before anything is sent, naming the parameter
    /// (the controller kept the last value without a word).
    #[test]
    fn a_set_naming_a_parameter_twice_is_refused() {
        let set = |a: &[&str]| set_request(&a.iter().map(|s| s.to_string()).collect::<Vec<_>>());
        for (args, twice) in [
            (&["k2=0.5", "k2=0.6"][..], "k2"),
            (&["k3=185,170", "k3[1]=160"], "k3[1]"),
            (&["limit=40,10", "limit[0]=30"], "limit[0]"),
        ] {
            let e = set(args).unwrap_err().to_string();
            assert!(
                e.contains(&format!("{twice} is given twice")),
                "{args:?}: {e}"
            );
        }
        assert_eq!(set(&["k2=0.5", "k1=0.2"]).unwrap().count, 2);
    }
}
