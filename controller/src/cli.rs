//! The `controller` command line: parse, load the scenario, run, exit code. The
//! `controller` binary and `msr-hil` (which runs as the controller when started under
//! that name, see `msr-hil`'s launcher) both call [`main_from`].

use crate::runner::{self, RunError, RunOptions, detail_text};
use clap::Parser;
use msr_shared::Scenario;
use msr_shared::instance_lock::{InstanceLock, Role};
use msr_shared::scenario_args::{ScenarioArgs, ScenarioChoice};
use msr_shared::seconds::{Seconds, VALUE_NAME};
use msr_shared::wire::ControllerStatus;
use std::process::ExitCode;
use std::sync::Arc;
use std::sync::atomic::{AtomicBool, Ordering};
use std::time::Duration;

/// How the controller process ends: its exit code and the line `controller --help` prints
/// for it ([`Exit::help`]). Safe stops take their codes from [`ControllerStatus::exit_code`].
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum Exit {
    /// The run ended (the plant's end-of-run frame, or `--duration` passed).
    Finished,
    /// Bad command line or configuration, or the instance in use.
    Usage,
    /// iceoryx2 failure.
    Service,
    /// The plant never sent a frame.
    NoPlant,
    /// The SIGINT/SIGTERM handler could not be installed.
    NoSignalHandler,
    /// A safe stop with this final status.
    SafeStop(ControllerStatus),
}

impl Exit {
    /// The process exit code.
    pub fn code(self) -> u8 {
        match self {
            Self::Finished => 0,
            Self::Usage => 2,
            Self::Service => 3,
            Self::NoPlant => 4,
            Self::NoSignalHandler => 5,
            Self::SafeStop(s) => s.exit_code() as u8,
        }
    }

    /// What the code means, for `--help` (empty for the statuses that are no exit).
    pub fn text(self) -> &'static str {
        match self {
            Self::Finished => {
                "the run ended (the plant sent its end-of-run frame, or --duration passed)"
            }
            Self::Usage => {
                "bad command line or configuration (the message names the field), or the instance\n      is in use (another controller, or a bench, holds its controller)"
            }
            Self::Service => "iceoryx2 failure (cannot open the bench's services)",
            Self::NoPlant => "the plant never sent a frame (start-up timeout)",
            Self::NoSignalHandler => {
                "the SIGINT/SIGTERM handler could not be installed (nothing was started)"
            }
            Self::SafeStop(s) => match s {
                ControllerStatus::Starting
                | ControllerStatus::Running
                | ControllerStatus::Finished => "",
                ControllerStatus::StaleSensor => {
                    "safe stop: stale sensor frames (no new sequence number for safety.stale_cycles)"
                }
                ControllerStatus::InvalidInput => {
                    "safe stop: a sensor reading failed its sanity check"
                }
                ControllerStatus::InvalidOutput => "safe stop: the computed torque was not finite",
                ControllerStatus::PlantGone => "safe stop: the plant vanished",
                ControllerStatus::Overruns => {
                    "safe stop: too many deadline overruns (overrun_policy = \"safe-stop\")"
                }
                ControllerStatus::Interrupted => "safe stop: SIGINT or SIGTERM",
                ControllerStatus::AmplifierFault => {
                    "safe stop: the amplifiers latched a fault (e.g. the plant's watchdog tripped)"
                }
                ControllerStatus::SensorMismatch => {
                    "safe stop: the resolvers and the LVDT disagree (controller.safety.cross_check)"
                }
            },
        }
    }

    /// Every exit, in code order.
    pub fn all() -> impl Iterator<Item = Exit> {
        [
            Self::Finished,
            Self::Usage,
            Self::Service,
            Self::NoPlant,
            Self::NoSignalHandler,
        ]
        .into_iter()
        .chain(
            ControllerStatus::ALL
                .into_iter()
                .filter(|s| s.is_safe_stop())
                .map(Self::SafeStop),
        )
    }

    /// The `Exit codes:` section of `--help`.
    pub fn help() -> String {
        let mut h = String::from("Exit codes:\n");
        for e in Self::all() {
            h.push_str(&format!("  {:>2}  {}\n", e.code(), e.text()));
        }
        h.push_str(
            "Every safe stop sends zero torque with the amplifiers disabled before exiting.",
        );
        h
    }
}

impl From<Exit> for ExitCode {
    fn from(e: Exit) -> Self {
        ExitCode::from(e.code())
    }
}

/// The controller's command line, as `controller --help` shows it (for the generated
/// reference pages).
pub fn command() -> clap::Command {
    <Cli as clap::CommandFactory>::command()
}

/// The MSR controller: reads the I/O board's registers from the plant daemon over
/// iceoryx2, runs the paper's adaptive law (or the PD baseline), saturates and writes the
/// torque command, every control period.
#[derive(Debug, Parser)]
#[command(name = "controller", version, about, after_help = Exit::help())]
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
    #[arg(long, value_name = VALUE_NAME, default_value = "30", allow_negative_numbers = true,
          value_parser = STARTUP_TIMEOUT)]
    startup_timeout: Duration,
    /// End the run after this many seconds of control cycles (zero torque, amplifiers
    /// disabled, exit 0), for a standing plant daemon (`plant-daemon --serve`), which
    /// sends no end of run. Default: run until the plant's end-of-run frame.
    #[arg(long, value_name = VALUE_NAME, allow_negative_numbers = true, value_parser = DURATION)]
    duration: Option<Duration>,
}

/// `--startup-timeout`: up to an hour.
const STARTUP_TIMEOUT: Seconds = Seconds::positive(3600.0);
/// `--duration`: up to a week.
const DURATION: Seconds = Seconds::positive(604_800.0);

fn load(cli: &Cli) -> anyhow::Result<Scenario> {
    let sc = ScenarioChoice {
        rate_hz: cli.rate,
        ..cli.scenario.choice()
    }
    .resolve()?;
    // The controller table is ours to read: a table of another controller is refused
    // here, naming what is not ours.
    sc.check_own_controller()?;
    Ok(sc)
}

/// Runs the controller process with the command line `args` (the first item is the
/// program name) and returns its exit code (see `controller --help`).
pub fn main_from<I, T>(args: I) -> ExitCode
where
    I: IntoIterator<Item = T>,
    T: Into<std::ffi::OsString> + Clone,
{
    let cli: Cli = match msr_shared::errors::parse_args(args, Exit::Usage.code()) {
        Ok(c) => c,
        Err(code) => return code,
    };
    let scenario = match load(&cli) {
        Ok(s) => s,
        Err(e) => {
            eprintln!("controller: {}", msr_shared::errors::chain_text(e.as_ref()));
            return Exit::Usage.into();
        }
    };
    // The instance's controller is this process's (or its bench's, inherited) before it
    // opens any service: a second controller on an instance in use is refused here.
    let _lock = match InstanceLock::process(&cli.instance, Role::Controller) {
        Ok(l) => l,
        Err(e) => {
            eprintln!("controller: {}", msr_shared::errors::chain_text(&e));
            return Exit::Usage.into();
        }
    };
    let stop = Arc::new(AtomicBool::new(false));
    {
        let stop = stop.clone();
        if let Err(e) = ctrlc::set_handler(move || stop.store(true, Ordering::SeqCst)) {
            eprintln!("controller: cannot install the SIGINT/SIGTERM handler: {e}");
            return Exit::NoSignalHandler.into();
        }
    }
    let opts = RunOptions {
        instance: cli.instance.clone(),
        realtime_settings: !cli.no_rt,
        startup_timeout: cli.startup_timeout,
        max_cycles: cli.duration.map(|d| {
            (d.as_secs_f64() / scenario.timing.control_period_s)
                .round()
                .max(1.0) as u64
        }),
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
                "controller: {} after {} cycles ({}), {} overruns; wake lateness p50 {:.1} µs p99 {:.1} µs max {:.1} µs; compute p50 {:.1} µs max {:.1} µs; telemetry send p99 {:.1} µs p99.9 {:.1} µs max {:.1} µs; sample age p50 {:.1} µs; {} late / {} old-window reads; {} send errors; page faults in the loop {}",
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
                o.page_faults
                    .map_or("not measured".to_string(), |p| format!(
                        "{} minor / {} major",
                        p.minor, p.major
                    )),
            );
            if o.status.is_safe_stop() {
                Exit::SafeStop(o.status).into()
            } else {
                Exit::Finished.into()
            }
        }
        Err(e @ RunError::PlantNeverAppeared { .. }) => {
            eprintln!("controller: {e}");
            Exit::NoPlant.into()
        }
        Err(e) => {
            eprintln!("controller: {e}");
            Exit::Service.into()
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    /// Every duration option parses through `Seconds` (shown as `<SECONDS>`), and the
    /// only bare number is the rate.
    #[test]
    fn every_duration_option_is_checked() {
        use clap::CommandFactory;
        let d = msr_shared::seconds::checked_durations(&Cli::command(), &["--rate"]).unwrap();
        assert_eq!(d.len(), 2, "{d:?}");
    }

    #[test]
    fn help_lists_every_exit_code_once_in_order() {
        let codes: Vec<u8> = Exit::all().map(Exit::code).collect();
        assert_eq!(codes, [0, 2, 3, 4, 5, 13, 14, 15, 16, 17, 18, 19, 20]);
        let help = Exit::help();
        for e in Exit::all() {
            assert!(!e.text().is_empty(), "{e:?}");
            let line = format!("  {:>2}  {}", e.code(), e.text());
            assert_eq!(help.matches(&line).count(), 1, "{line}");
        }
    }
}
