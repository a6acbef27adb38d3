//! `msr-hil doctor`: the box's readiness checks ([`crate::machine::readiness`]) printed
//! as text or JSON, and with `--measure` cyclictest's wake-up latency as one more check.

use crate::machine::readiness::{Finding, Readiness, RtTargets, Verdict, finding};

/// `msr-hil doctor`: how ready this box is for real-time runs.
#[derive(Debug, clap::Args)]
pub struct DoctorCli {
    /// The scenario whose real-time settings (`[rt.plant]`, `[rt.controller]`: cores,
    /// priorities, lock_memory, dma_latency) the checks are about.
    #[command(flatten)]
    pub scenario: msr_shared::scenario_args::ScenarioArgs,
    /// Also measure what the kernel costs: cyclictest for S seconds on the controller's
    /// core, priority and period (needs rt-tests), its wake-up lateness as a check.
    #[arg(long, value_name = msr_shared::seconds::VALUE_NAME, allow_negative_numbers = true,
          value_parser = MEASURE)]
    pub measure: Option<std::time::Duration>,
    /// Print the findings as JSON instead of text.
    #[arg(long)]
    pub json: bool,
}

/// `--measure`: from 1 s to an hour.
const MEASURE: msr_shared::seconds::Seconds = msr_shared::seconds::Seconds::between(1.0, 3600.0);

/// Runs `msr-hil doctor`: prints every check; exit 0 whatever it finds (a report, not a
/// gate), 2 when the scenario cannot be resolved.
pub fn main(cli: &DoctorCli) -> u8 {
    let scenario = match cli.scenario.choice().resolve() {
        Ok(s) => s,
        Err(e) => {
            eprintln!("msr-hil doctor: {e}");
            return 2;
        }
    };
    let mut r = Readiness::of_this_box(&RtTargets::of(&scenario.rt));
    if let Some(secs) = cli.measure.map(|d| d.as_secs_f64()) {
        let c = &scenario.rt.controller;
        let period_us = (scenario.timing.control_period_s * 1e6).round() as u64;
        r.findings
            .push(measured(secs, period_us, c.priority, c.cpu));
    }
    if cli.json {
        match serde_json::to_string_pretty(&r) {
            Ok(j) => println!("{j}"),
            Err(e) => {
                eprintln!("msr-hil doctor: {e}");
                return 1;
            }
        }
    } else {
        print!(
            "msr-hil doctor: how ready this box is for real-time runs of `{}`\n{}",
            scenario.name,
            r.text()
        );
    }
    0
}

/// cyclictest for `secs` at `period_us`, SCHED_FIFO `priority`, on `cpu`, as a finding.
fn measured(secs: f64, period_us: u64, priority: u8, cpu: Option<usize>) -> Finding {
    let why = "what the kernel and the box cost the loop: how late a SCHED_FIFO thread wakes for an absolute deadline at the controller's period (the controller's own wake lateness adds the bench's work to this)";
    let args = crate::tools::latency::cyclictest::args(secs, period_us, priority, cpu);
    // Its output goes to a folder of its own, removed after; doctor has no Ctrl-C handler
    // (Ctrl-C ends it, and cyclictest, a child of the bench, with it).
    let never = std::sync::atomic::AtomicBool::new(false);
    let dir = std::env::temp_dir().join(format!("msr-hil-doctor-{}", std::process::id()));
    let _ = std::fs::remove_dir_all(&dir);
    let result = std::fs::create_dir_all(&dir)
        .map_err(|e| crate::tools::latency::cyclictest::CyclictestError::Spawn(e.to_string()))
        .and_then(|()| crate::tools::latency::cyclictest::run(&args, &dir, &never));
    let _ = std::fs::remove_dir_all(&dir);
    match result {
        Ok(c) => {
            let p = c.hist.percentiles();
            let max_us = c.max_us;
            let verdict = if max_us <= 100 {
                Verdict::Ok
            } else if max_us <= 1000 {
                Verdict::Warn
            } else {
                Verdict::Bad
            };
            finding(
                "wake-up latency",
                verdict,
                format!(
                    "`{}`: p50 {:.0} µs, p99 {:.0} µs, max {max_us} µs over {} wake-ups",
                    c.command,
                    p.p50 as f64 / 1e3,
                    p.p99 as f64 / 1e3,
                    c.total + c.overflows
                ),
                why,
                if verdict == Verdict::Ok {
                    ""
                } else {
                    "the checks above: a PREEMPT_RT kernel first, then isolated cores and interrupts moved off them"
                },
            )
        }
        Err(e) => finding(
            "wake-up latency",
            Verdict::Info,
            format!("not measured: {e}"),
            why,
            "apt-get install rt-tests",
        ),
    }
}
