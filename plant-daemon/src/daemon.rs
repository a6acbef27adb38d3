//! The plant-daemon process: fallible, allocating set-up (node, services, ports, RT
//! settings, start event), then dispatch to one of the two loops — [`crate::realtime`]
//! or [`crate::lockstep`], which drive the [`Session`] — and a clean stop.
//!
//! After set-up the loops neither allocate (beyond iceoryx2's one `Rc` per loan, see
//! [`crate::ports`]), lock, log nor touch a file (see [`crate::session`]).

use crate::model::ModelError;
use crate::plant::Plant;
use crate::ports::Ports;
use crate::seam::{FaultSeam, NoFaults};
use iceoryx2::prelude::{LogLevel, set_log_level_from_env_or};
use msr_shared::clock::monotonic_ns;
use msr_shared::config::{ConfigError, Scenario, TimeMode};
use msr_shared::events::event;
use msr_shared::page_faults::PageFaultHook;
use msr_shared::services::{ServiceError, ServiceNames, create_node};
use msr_shared::wire::EVENT_TEXT_LEN;
use serde_json::json;
use std::sync::atomic::AtomicBool;

pub use crate::SOURCE;
pub use crate::session::{FINAL_WAIT_S, RunSummary, Session};

/// How the daemon ends: each exit code once, with what it means (`plant-daemon --help`
/// prints [`Exit::help`]).
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum Exit {
    /// Normal end, or stopped by SIGINT/SIGTERM.
    Ok,
    /// Bad configuration or command line, or the instance in use.
    Config,
    /// iceoryx2 failure.
    Ipc,
    /// Lockstep: the peer (controller) never appeared.
    NoPeer,
}

impl Exit {
    /// Every exit, in code order.
    pub const ALL: [Exit; 4] = [Exit::Ok, Exit::Config, Exit::Ipc, Exit::NoPeer];

    /// The process exit code.
    pub const fn code(self) -> u8 {
        match self {
            Self::Ok => 0,
            Self::Config => 2,
            Self::Ipc => 3,
            Self::NoPeer => 4,
        }
    }

    /// What the code means, for `--help`.
    pub fn text(self) -> &'static str {
        match self {
            Self::Ok => {
                "the run ended (scenario duration reached; never with --serve), or SIGINT/SIGTERM\n     stopped it cleanly (amplifiers disabled, a last END_OF_RUN frame and truth sample\n     published)"
            }
            Self::Config => {
                "bad configuration or command line: the message names the field and the allowed range;\n     or the instance is in use (another plant daemon, or a bench, holds its plant)"
            }
            Self::Ipc => "iceoryx2 failure: a node, service or port could not be created",
            Self::NoPeer => {
                "no controller published on the command service within --startup-timeout (lockstep, or\n     realtime with --wait-for-controller)"
            }
        }
    }

    /// The `--help` text of the exit codes.
    pub fn help() -> String {
        let mut h = String::from("Exit codes:");
        for e in Self::ALL {
            h.push_str(&format!("\n  {}  {}", e.code(), e.text()));
        }
        h
    }
}

/// Exit code: normal end, or stopped by SIGINT/SIGTERM ([`Exit::Ok`]).
pub const EXIT_OK: u8 = Exit::Ok.code();
/// Exit code: bad configuration or command line ([`Exit::Config`]).
pub const EXIT_CONFIG: u8 = Exit::Config.code();
/// Exit code: iceoryx2 failure ([`Exit::Ipc`]).
pub const EXIT_IPC: u8 = Exit::Ipc.code();
/// Exit code: lockstep peer (controller) never appeared ([`Exit::NoPeer`]).
pub const EXIT_NO_PEER: u8 = Exit::NoPeer.code();

/// Why the daemon could not run.
#[derive(Debug, thiserror::Error)]
pub enum DaemonError {
    /// The scenario or an override is invalid.
    #[error(transparent)]
    Config(#[from] ConfigError),
    /// A command-line value is invalid.
    #[error("invalid value for `{flag}`: {value}; allowed: {allowed}")]
    Cli {
        /// The flag, e.g. `--startup-timeout`.
        flag: &'static str,
        /// The value given.
        value: String,
        /// What is allowed.
        allowed: String,
    },
    /// The plant cannot be set up from the scenario.
    #[error(transparent)]
    Model(#[from] ModelError),
    /// iceoryx2 refused a node, service or port (or the instance name is bad).
    #[error(transparent)]
    Service(#[from] ServiceError),
    /// Lockstep: no controller published commands in time.
    #[error(
        "no controller appeared on {service:?} within {} s (lockstep, and realtime with --wait-for-controller, wait for a command publisher; start the controller, or raise --startup-timeout)", msr_shared::clock::secs_text(*.timeout_s)
    )]
    NoPeer {
        /// The command service.
        service: String,
        /// The wait, s.
        timeout_s: f64,
    },
}

impl DaemonError {
    /// The process exit code for this error (see `plant-daemon --help`).
    pub fn exit_code(&self) -> u8 {
        match self {
            Self::Config(_) | Self::Cli { .. } | Self::Model(_) => EXIT_CONFIG,
            Self::Service(ServiceError::BadInstance(_)) => EXIT_CONFIG,
            Self::Service(_) => EXIT_IPC,
            Self::NoPeer { .. } => EXIT_NO_PEER,
        }
    }
}

/// Everything a run needs, resolved and validated (see [`crate::cli::Cli::resolve`]).
#[derive(Debug, Clone, PartialEq)]
pub struct RunOptions {
    /// The scenario, with CLI overrides applied and validated.
    pub scenario: Scenario,
    /// Bench instance name (part of every service name).
    pub instance: String,
    /// Apply the scenario's RT settings (false: `--no-rt`).
    pub rt: bool,
    /// How long to wait for the controller's command publisher, s (lockstep, and
    /// realtime with [`Self::wait_for_controller`]).
    pub startup_timeout_s: f64,
    /// Realtime: start the clock once the controller's command publisher is there.
    pub wait_for_controller: bool,
    /// Serve as a standing device (`--serve`, realtime): no end of run; controllers come
    /// and go, each finding the plant as the last one left it.
    pub serve: bool,
}

/// Applies the RT settings (unless `--no-rt`) and returns the report and the guard that
/// keeps /dev/cpu_dma_latency held.
fn apply_rt(opts: &RunOptions) -> (msr_shared::rt::RtReport, msr_shared::rt::RtGuard) {
    let realtime = opts.scenario.mode == TimeMode::Realtime;
    let (report, guard) = if opts.rt {
        msr_shared::rt::apply(&opts.scenario.rt.plant, realtime)
    } else {
        msr_shared::rt::skip(realtime)
    };
    msr_shared::rt::prefault_stack::<{ 256 * 1024 }>();
    (report, guard)
}

/// Runs the daemon to the end of the scenario (or until `stop` is set by a signal).
/// Prints the RT report line at start-up; returns what the run did.
pub fn run(opts: &RunOptions, stop: &AtomicBool) -> Result<RunSummary, DaemonError> {
    run_with_faults(opts, stop, NoFaults)
}

/// [`run`] with fault layer `faults` in the seam between the model, the registers and the
/// link (see [`crate::seam`]).
pub fn run_with_faults<F: FaultSeam>(
    opts: &RunOptions,
    stop: &AtomicBool,
    faults: F,
) -> Result<RunSummary, DaemonError> {
    // iceoryx2 logs to stderr; keep it to errors unless IOX2_LOG_LEVEL asks for more.
    set_log_level_from_env_or(LogLevel::Error);
    let names = ServiceNames::new(&opts.instance)?;
    let plant = Plant::with_faults(&opts.scenario, faults)?;
    // A standing device has no bench beside it: it runs the viewers' relay itself (before
    // its own services exist, see crate::relay), so `msr-hil watch`, `live` and `fault`
    // read it as they read a realtime bench run.
    let _relay = if opts.serve {
        Some(
            crate::relay::Relay::start(&names).map_err(|e| ServiceError::Service {
                service: names.view_events(),
                reason: format!("{e:#}"),
            })?,
        )
    } else {
        None
    };
    let node = create_node(SOURCE)?;
    let ports = Ports::open(&node, &names, opts.scenario.mode)?;
    // Status and reset: a thread of its own, started before the RT settings so that it
    // keeps SCHED_OTHER (see crate::device).
    let device = std::sync::Arc::new(crate::device::DeviceShared::default());
    let _device_server = match crate::device::DeviceServer::spawn(
        crate::device::DeviceInfo {
            names: names.clone(),
            mode: opts.scenario.mode,
            serving: opts.serve,
            scenario: opts.scenario.name.clone(),
            states: opts.scenario.states.keys().cloned().collect(),
            started_ns: monotonic_ns(),
        },
        device.clone(),
    ) {
        Ok(d) => Some(d),
        Err(e) => {
            eprintln!("plant-daemon: warning: no status and reset service: {e}");
            None
        }
    };
    let (report, mut rt_guard) = apply_rt(opts);
    let length = if opts.serve {
        "serving (no end; controllers come and go)".to_string()
    } else {
        format!("{} s", opts.scenario.duration_s)
    };
    println!(
        "plant-daemon: instance {:?}, scenario {:?}, {} mode, {length}; RT: {}",
        opts.instance,
        opts.scenario.name,
        opts.scenario.mode.name(),
        report.line()
    );

    let mut s = Session {
        scenario: &opts.scenario,
        serve: opts.serve,
        startup_timeout_s: opts.startup_timeout_s,
        wait_for_controller_first: opts.wait_for_controller,
        ports,
        node,
        plant,
        stop,
        seq: 0,
        summary: RunSummary::default(),
        device: &device,
        page_fault_hook: PageFaultHook::OFF,
    };
    publish_start(&mut s, opts, &report);
    // Every service is up: tell systemd (Type=notify), if it started us.
    if let Err(e) = crate::sd_notify::ready() {
        eprintln!("plant-daemon: warning: readiness notification failed: {e}");
    }

    let ran = match opts.scenario.mode {
        TimeMode::Realtime => crate::realtime::run(&mut s),
        TimeMode::Lockstep => crate::lockstep::run(&mut s),
    }
    .map_err(|e| DaemonError::NoPeer {
        service: e.service,
        timeout_s: e.timeout_s,
    });
    s.summary.end_loop();
    // Off the real-time settings before anything is torn down (see RtGuard).
    rt_guard.leave();
    ran?;

    s.summary.substeps = s.plant.substeps();
    s.summary.late_commands = s.plant.late_commands();
    s.summary.plant_time_s = s.plant.time_s();
    s.summary.commands = s.plant.commands_received();
    publish_stop(&mut s);
    Ok(s.summary)
}

fn publish_start<F: FaultSeam>(
    s: &mut Session<'_, F>,
    opts: &RunOptions,
    report: &msr_shared::rt::RtReport,
) {
    let sc = &opts.scenario;
    let fields = json!({
        "mode": sc.mode.name(),
        "instance": opts.instance,
        "scenario": sc.name,
        "duration_s": sc.duration_s,
        "cycles": sc.cycles(),
        "serve": opts.serve,
        "rt": report.to_json(),
    });
    let e = event(SOURCE, "start", fields);
    // The record holds 480 bytes; should the RT report not fit, send it on its own.
    let events = if (e.len as usize) < EVENT_TEXT_LEN {
        vec![e]
    } else {
        vec![
            event(
                SOURCE,
                "start",
                json!({"mode": sc.mode.name(), "instance": opts.instance, "scenario": sc.name,
                       "duration_s": sc.duration_s, "cycles": sc.cycles()}),
            ),
            event(SOURCE, "rt", report.to_json()),
        ]
    };
    for e in events {
        if !s.ports.publish_event(e) {
            s.summary.send_errors += 1;
        }
    }
}

fn publish_stop<F: FaultSeam>(s: &mut Session<'_, F>) {
    let m = &s.summary;
    let e = event(
        SOURCE,
        "stop",
        json!({
            "reason": if m.interrupted { "signal" } else { "end" },
            "frames": m.frames,
            "plant_time_s": s.plant.time_s(),
            "commands": s.plant.commands_received(),
            "commands_lost": m.commands_lost,
            "final_received": m.final_received,
            "watchdog_tripped": m.watchdog_tripped,
            "overruns": m.overruns,
            "max_lateness_ns": m.max_lateness_ns,
            "stale_commands": m.stale_commands,
            "late_commands": m.late_commands,
            "windows": m.windows,
            "unread_windows": m.unread_windows,
            "partial_windows": m.partial_windows,
            "window_extensions": m.window_extensions,
            "late_reads": m.late_reads,
            "old_window_reads": m.old_window_reads,
            "send_errors": m.send_errors,
            "receive_errors": m.receive_errors,
        }),
    );
    // Best effort: the process is leaving. The loop's page faults go just before.
    if let Some(p) = m.page_faults {
        let f = event(
            SOURCE,
            msr_shared::page_faults::EVENT_KIND,
            json!({"minor": p.minor, "major": p.major}),
        );
        let _ = s.ports.publish_event(f);
    }
    let _ = s.ports.publish_event(e);
}
