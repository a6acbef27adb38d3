//! The `controller` command line: parse, load the scenario, run, exit code. The
//! `controller` binary and `msr-hil` (which runs as the controller when started under
//! that name, see `msr-hil`'s launcher) both call [`main_from`].

use crate::runner::{self, RunError, RunOptions, detail_text};
use clap::Parser;
use msr_shared::Scenario;
use msr_shared::instance_lock::{InstanceLock, Role};
use msr_shared::scenario_args::{ScenarioArgs, ScenarioChoice};
use std::process::ExitCode;
use std::sync::Arc;
use std::sync::atomic::{AtomicBool, Ordering};
use std::time::Duration;

/// Exit code: the SIGINT/SIGTERM handler could not be installed.
pub const EXIT_NO_SIGNAL_HANDLER: u8 = 5;

const EXIT_HELP: &str = "\
Exit codes:
   0  the run ended (the plant sent its end-of-run frame, or --duration passed)
   2  bad command line or configuration (the message names the field), or the instance
      is in use (another controller, or a bench, holds its controller)
   3  iceoryx2 failure (cannot open the bench's services)
   4  the plant never sent a frame (start-up timeout)
   5  the SIGINT/SIGTERM handler could not be installed (nothing was started)
  13  safe stop: stale sensor frames (no new sequence number for safety.stale_cycles)
  14  safe stop: a sensor reading failed its sanity check
  15  safe stop: the computed torque was not finite
  16  safe stop: the plant vanished
  17  safe stop: too many deadline overruns (overrun_policy = \"safe-stop\")
  18  safe stop: SIGINT or SIGTERM
  19  safe stop: the amplifiers latched a fault (e.g. the plant's watchdog tripped)
  20  safe stop: the resolvers and the LVDT disagree (controller.safety.cross_check)
Every safe stop sends zero torque with the amplifiers disabled before exiting.";

/// The MSR controller: reads the I/O board's registers from the plant daemon over
/// iceoryx2, runs the paper's adaptive law (or the PD baseline), saturates and writes the
/// torque command, every control period.
#[derive(Debug, Parser)]
#[command(name = "controller", version, about, after_help = EXIT_HELP)]
struct Cli {
    #[command(flatten)]
    scenario: ScenarioArgs,
    /// Bench instance name; must match the plant daemon's.
    #[arg(long, default_value = "default")]
    instance: String,
    /// Control rate in Hz (overrides timing.control_period_s), 10 to 20000.
    #[arg(long)]
    rate: Option<f64>,
    /// Do not apply SCHED_FIFO, mlockall, CPU affinity or cpu_dma_latency.
    #[arg(long)]
    no_rt: bool,
    /// Seconds to wait for the plant's first frame.
    #[arg(long, default_value_t = 30.0)]
    startup_timeout: f64,
    /// End the run after this many seconds of control cycles (zero torque, amplifiers
    /// disabled, exit 0), for a standing plant daemon (`plant-daemon --serve`), which
    /// sends no end of run. Default: run until the plant's end-of-run frame.
    #[arg(long, value_name = "SECONDS", allow_negative_numbers = true)]
    duration: Option<f64>,
}

fn load(cli: &Cli) -> anyhow::Result<Scenario> {
    let sc = ScenarioChoice {
        rate_hz: cli.rate,
        ..cli.scenario.choice()
    }
    .resolve()?;
    if !(cli.startup_timeout.is_finite() && cli.startup_timeout > 0.0) {
        anyhow::bail!(
            "invalid value for `--startup-timeout`: {}; allowed: a positive number of seconds",
            cli.startup_timeout
        );
    }
    if let Some(d) = cli.duration
        && !(d.is_finite() && d > 0.0 && d <= MAX_DURATION_S)
    {
        anyhow::bail!(
            "invalid value for `--duration`: {d}; allowed: a number of seconds in (0, {MAX_DURATION_S}]"
        );
    }
    Ok(sc)
}

/// Longest `--duration` accepted, s (a week).
pub const MAX_DURATION_S: f64 = 604_800.0;

/// Runs the controller process with the command line `args` (the first item is the
/// program name) and returns its exit code (see `controller --help`).
pub fn main_from<I, T>(args: I) -> ExitCode
where
    I: IntoIterator<Item = T>,
    T: Into<std::ffi::OsString> + Clone,
{
    let cli: Cli = match msr_shared::errors::parse_args(args, 2) {
        Ok(c) => c,
        Err(code) => return code,
    };
    let scenario = match load(&cli) {
        Ok(s) => s,
        Err(e) => {
            eprintln!("controller: {}", msr_shared::errors::chain_text(e.as_ref()));
            return ExitCode::from(2);
        }
    };
    // The instance's controller is this process's (or its bench's, inherited) before it
    // opens any service: a second controller on an instance in use is refused here.
    let _lock = match InstanceLock::process(&cli.instance, Role::Controller) {
        Ok(l) => l,
        Err(e) => {
            eprintln!("controller: {}", msr_shared::errors::chain_text(&e));
            return ExitCode::from(2);
        }
    };
    let stop = Arc::new(AtomicBool::new(false));
    {
        let stop = stop.clone();
        if let Err(e) = ctrlc::set_handler(move || stop.store(true, Ordering::SeqCst)) {
            eprintln!("controller: cannot install the SIGINT/SIGTERM handler: {e}");
            return ExitCode::from(EXIT_NO_SIGNAL_HANDLER);
        }
    }
    let opts = RunOptions {
        instance: cli.instance.clone(),
        realtime_settings: !cli.no_rt,
        startup_timeout: Duration::from_secs_f64(cli.startup_timeout),
        max_cycles: cli
            .duration
            .map(|d| (d / scenario.timing.control_period_s).round().max(1.0) as u64),
        scenario,
    };
    println!(
        "controller: instance {:?}, {} mode, {} law, {:.0} Hz, scenario {}",
        opts.instance,
        opts.scenario.mode.name(),
        opts.scenario.controller.law.name(),
        opts.scenario.timing.control_rate_hz(),
        opts.scenario.name
    );
    // Injected compute overruns (fault `compute-overrun`): a non-RT listener thread.
    crate::overrun::listen(&opts.instance);
    match runner::run(&opts, &stop) {
        Ok(o) => {
            println!("controller: RT: {}", o.rt.line());
            println!(
                "controller: {} after {} cycles ({}), {} overruns; wake lateness p50 {:.1} µs p99 {:.1} µs max {:.1} µs; compute p50 {:.1} µs max {:.1} µs; telemetry send p99 {:.1} µs p99.9 {:.1} µs max {:.1} µs; sample age p50 {:.1} µs; {} late / {} old-window reads; {} send errors",
                if o.status.is_safe_stop() {
                    "SAFE STOP"
                } else {
                    "stopped"
                },
                o.cycles,
                detail_text(o.status, o.detail),
                o.overruns,
                o.wake_lateness.p50 as f64 / 1e3,
                o.wake_lateness.p99 as f64 / 1e3,
                o.wake_lateness.max as f64 / 1e3,
                o.compute.p50 as f64 / 1e3,
                o.compute.max as f64 / 1e3,
                o.telemetry_send.p99 as f64 / 1e3,
                o.telemetry_send.p999 as f64 / 1e3,
                o.telemetry_send.max as f64 / 1e3,
                o.sample_age.p50 as f64 / 1e3,
                o.late_reads,
                o.old_window_reads,
                o.send_errors,
            );
            ExitCode::from(o.status.exit_code() as u8)
        }
        Err(e @ RunError::PlantNeverAppeared { .. }) => {
            eprintln!("controller: {e}");
            ExitCode::from(4)
        }
        Err(e) => {
            eprintln!("controller: {e}");
            ExitCode::from(3)
        }
    }
}
