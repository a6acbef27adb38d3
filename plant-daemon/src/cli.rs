//! The command line of `plant-daemon` and its resolution into [`RunOptions`].

use crate::daemon::{self, DaemonError, EXIT_CONFIG, EXIT_OK, RunOptions};
use clap::Parser;
use msr_shared::config::DURATION_S;
use msr_shared::config::TimeMode;
use msr_shared::instance_lock::{InstanceLock, Role};
use msr_shared::scenario_args::{ScenarioArgs, ScenarioChoice};
use msr_shared::seconds::{Seconds, VALUE_NAME};
use std::process::ExitCode;
use std::sync::Arc;
use std::sync::atomic::{AtomicBool, Ordering};
use std::time::Duration;

/// `--startup-timeout`: up to an hour.
pub const STARTUP_TIMEOUT: Seconds = Seconds::positive(3600.0);

/// Emulates the MSR test bed (two-link direct-drive robot, mass–spring, impact,
/// amplifiers, resolvers, LVDT, command watchdog) and serves it over iceoryx2.
#[derive(Debug, Clone, PartialEq, Parser)]
#[command(name = "plant-daemon", version, after_help = daemon::Exit::help())]
pub struct Cli {
    /// `--scenario`, `--config`, `--mode`.
    #[command(flatten)]
    pub scenario: ScenarioArgs,

    /// Bench instance: part of every service name (msr-hil/<instance>/...), so benches and
    /// tests on one box do not collide. 1 to 64 characters from [A-Za-z0-9_-].
    #[arg(long, value_name = "NAME", default_value = "default")]
    pub instance: String,

    /// Run length in seconds of plant time; overrides the scenario's `duration_s`.
    #[arg(long, value_name = VALUE_NAME, allow_negative_numbers = true,
          value_parser = DURATION_S)]
    pub duration: Option<Duration>,

    /// Serve as a standing device (realtime only): run with no end, the robot and mass at
    /// rest in the scenario's initial state, amplifiers disabled until a controller
    /// enables them, the watchdog armed by that enable. Controllers come and go (one at a
    /// time); each finds the plant as the last one left it. Ends on SIGINT/SIGTERM.
    /// Sends READY=1 to $NOTIFY_SOCKET once its services are up (systemd Type=notify).
    #[arg(long, conflicts_with = "duration")]
    pub serve: bool,

    /// Skip the real-time set-up (SCHED_FIFO, mlockall, CPU affinity, cpu_dma_latency).
    #[arg(long)]
    pub no_rt: bool,

    /// How long to wait for the controller's command publisher before giving up with exit
    /// code 4, in seconds of wall time (lockstep, and realtime with
    /// `--wait-for-controller`).
    #[arg(long, value_name = VALUE_NAME, default_value = "30", allow_negative_numbers = true,
          value_parser = STARTUP_TIMEOUT)]
    pub startup_timeout: Duration,

    /// Realtime: start the plant's clock only once a controller's command publisher is
    /// there (up to `--startup-timeout`), so the scenario begins with the controller, not
    /// when the plant starts (`msr-hil run` passes it). Without it the plant runs from its
    /// start, as a board powered before its controller.
    #[arg(long, conflicts_with = "serve")]
    pub wait_for_controller: bool,
}

impl Cli {
    /// Loads the scenario, applies `--config`, `--mode` and `--duration`, and validates
    /// everything once.
    pub fn resolve(&self) -> Result<RunOptions, DaemonError> {
        let scenario = ScenarioChoice {
            duration_s: self.duration.map(|d| d.as_secs_f64()),
            ..self.scenario.choice()
        }
        .resolve()?;
        msr_shared::services::validate_instance(&self.instance)?;
        if self.serve && scenario.mode != TimeMode::Realtime {
            return Err(DaemonError::Cli {
                flag: "--serve",
                value: format!("with {} mode", scenario.mode.name()),
                allowed: "realtime mode only (`--mode realtime`, or a scenario whose mode is \
                          realtime): a lockstep plant advances only with its controller's \
                          commands, so it cannot stand between controllers"
                    .into(),
            });
        }
        Ok(RunOptions {
            scenario,
            instance: self.instance.clone(),
            rt: !self.no_rt,
            startup_timeout_s: self.startup_timeout.as_secs_f64(),
            wait_for_controller: self.wait_for_controller,
            serve: self.serve,
        })
    }
}

/// Runs the plant daemon with the command line `args` (the first item is the program
/// name) and returns its exit code (see `plant-daemon --help`). The `plant-daemon` binary
/// and `msr-hil` (started under that name by its launcher) both call this.
pub fn main_from<I, T>(args: I) -> ExitCode
where
    I: IntoIterator<Item = T>,
    T: Into<std::ffi::OsString> + Clone,
{
    let cli: Cli = match msr_shared::errors::parse_args(args, EXIT_CONFIG) {
        Ok(c) => c,
        Err(code) => return code,
    };
    let opts = match cli.resolve() {
        Ok(o) => o,
        Err(e) => {
            eprintln!("plant-daemon: {e}");
            return ExitCode::from(e.exit_code());
        }
    };
    // The instance's plant is this process's (or its bench's, inherited) before it opens
    // any service: a second plant daemon on an instance in use is refused here.
    let _lock = match InstanceLock::process(&opts.instance, Role::Plant) {
        Ok(l) => l,
        Err(e) => {
            eprintln!("plant-daemon: {e}");
            return ExitCode::from(EXIT_CONFIG);
        }
    };
    // A standing device says what it serves, for `msr-hil run --attach` (its runs are
    // recorded with this scenario); removed at a clean exit, replaced by the next daemon.
    let scenario_file = if opts.serve {
        msr_shared::instance_lock::scenario_file(&opts.instance)
            .ok()
            .filter(|p| match std::fs::write(p, opts.scenario.to_toml()) {
                Ok(()) => true,
                Err(e) => {
                    eprintln!(
                        "plant-daemon: warning: cannot write {} ({e}): msr-hil run --attach \
                         will not find the scenario",
                        p.display()
                    );
                    false
                }
            })
    } else {
        None
    };
    let stop = Arc::new(AtomicBool::new(false));
    let flag = Arc::clone(&stop);
    if let Err(e) = ctrlc::set_handler(move || flag.store(true, Ordering::Relaxed)) {
        eprintln!(
            "plant-daemon: warning: no SIGINT/SIGTERM handler ({e}); a signal will kill the process uncleanly"
        );
    }
    let faults =
        crate::faults::FaultInjector::new(&opts.scenario.faults, opts.scenario.devices.noise_seed);
    let ran = daemon::run_with_faults(&opts, &stop, faults);
    if let Some(p) = scenario_file {
        let _ = std::fs::remove_file(p);
    }
    match ran {
        Ok(summary) => {
            println!("plant-daemon: {}", summary.line());
            ExitCode::from(EXIT_OK)
        }
        Err(e) => {
            eprintln!("plant-daemon: {e}");
            ExitCode::from(e.exit_code())
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::daemon::EXIT_CONFIG;
    use msr_shared::config::Scenario;

    fn parse(args: &[&str]) -> Cli {
        Cli::try_parse_from(std::iter::once("plant-daemon").chain(args.iter().copied())).unwrap()
    }

    #[test]
    fn defaults_are_the_paper_scenario() {
        let o = parse(&[]).resolve().unwrap();
        assert_eq!(o.scenario, Scenario::default());
        assert_eq!(o.instance, "default");
        assert!(o.rt);
        assert_eq!(o.startup_timeout_s, 30.0);
    }

    #[test]
    fn flags_override_the_scenario() {
        let o = parse(&[
            "--scenario",
            "paper-lossless",
            "--mode",
            "lockstep",
            "--duration",
            "0.25",
            "--no-rt",
            "--instance",
            "t-1",
            "--startup-timeout",
            "2",
        ])
        .resolve()
        .unwrap();
        assert!(o.scenario.plant.lossless);
        assert_eq!(o.scenario.mode, TimeMode::Lockstep);
        assert_eq!(o.scenario.duration_s, 0.25);
        assert_eq!(o.scenario.cycles(), 500);
        assert!(!o.rt);
        assert_eq!(o.instance, "t-1");
        assert_eq!(o.startup_timeout_s, 2.0);
    }

    #[test]
    fn overrides_file_is_merged_and_validated() {
        let dir = msr_testkit::temp_dir::TempDir::new(&format!("plant-cli-{}", std::process::id()))
            .unwrap();
        let good = dir.join("good.toml");
        std::fs::write(&good, "[devices]\nwatchdog_timeout_s = 0.1\n").unwrap();
        let o = parse(&["--config", good.to_str().unwrap()])
            .resolve()
            .unwrap();
        assert_eq!(o.scenario.devices.watchdog_timeout_s, 0.1);
        assert_eq!(o.scenario.plant, Scenario::default().plant);

        let bad = dir.join("bad.toml");
        std::fs::write(&bad, "[devices]\nwatchdog_timeout_s = 100.0\n").unwrap();
        let e = parse(&["--config", bad.to_str().unwrap()])
            .resolve()
            .unwrap_err();
        assert_eq!(e.exit_code(), EXIT_CONFIG);
        let msg = e.to_string();
        assert!(
            msg.contains("devices.watchdog_timeout_s") && msg.contains("[0.001, 60]"),
            "{msg}"
        );

        let e = parse(&["--config", dir.join("missing.toml").to_str().unwrap()])
            .resolve()
            .unwrap_err();
        assert_eq!(e.exit_code(), EXIT_CONFIG);
        assert!(e.to_string().contains("missing.toml"), "{e}");
    }

    #[test]
    fn bad_values_name_the_field() {
        for (flag, bad) in [
            ("--duration", "-1"),
            ("--duration", "1e20"),
            ("--startup-timeout", "0"),
            ("--startup-timeout", "1e20"),
        ] {
            let e = Cli::try_parse_from(["plant-daemon", flag, bad]).unwrap_err();
            assert!(e.use_stderr(), "{flag} {bad}: bad input");
            assert!(
                e.to_string()
                    .contains(&format!("invalid value for `{flag}`: {bad}; allowed: ")),
                "{e}"
            );
        }
        let e = parse(&["--instance", "a/b"]).resolve().unwrap_err();
        assert_eq!(e.exit_code(), EXIT_CONFIG);
        let e = parse(&["--scenario", "nope"]).resolve().unwrap_err();
        assert!(e.to_string().contains("paper-lossless"), "{e}");
        assert!(Cli::try_parse_from(["plant-daemon", "--mode", "fast"]).is_err());
    }

    /// Every duration option parses through `Seconds` (shown as `<SECONDS>`); there is
    /// no bare number option.
    #[test]
    fn every_duration_option_is_checked() {
        use clap::CommandFactory;
        let d = msr_shared::seconds::checked_durations(&Cli::command(), &[]).unwrap();
        assert_eq!(d.len(), 2, "{d:?}");
    }

    #[test]
    fn help_documents_every_option_and_exit_code() {
        use clap::CommandFactory;
        let help = Cli::command().render_long_help().to_string();
        for needle in [
            "--scenario",
            "--config",
            "--instance",
            "--mode",
            "--duration",
            "--no-rt",
            "--startup-timeout",
            "Exit codes",
            "  3  iceoryx2",
            "  4  no controller published",
        ] {
            assert!(help.contains(needle), "help lacks {needle:?}:\n{help}");
        }
    }

    /// Every exit code is in `--help` once, in order, and the error kinds map onto them.
    #[test]
    fn exit_codes_are_listed_once_in_order() {
        let help = daemon::Exit::help();
        let mut at = 0;
        for e in daemon::Exit::ALL {
            let line = format!("\n  {}  ", e.code());
            assert_eq!(help.matches(&line).count(), 1, "{line:?} in:\n{help}");
            let i = help.find(&line).unwrap();
            assert!(i >= at, "{e:?} out of order:\n{help}");
            at = i;
        }
        let codes: Vec<u8> = daemon::Exit::ALL.iter().map(|e| e.code()).collect();
        assert!(codes.windows(2).all(|w| w[0] < w[1]), "{codes:?}");
    }
}
