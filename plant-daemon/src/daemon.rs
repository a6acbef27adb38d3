//! The plant-daemon process: fallible, allocating set-up (node, services, ports, RT
//! settings, start event), then one of the two loops — [`crate::realtime`] or
//! [`crate::lockstep`] — and a clean stop.
//!
//! After set-up the loops neither allocate (beyond iceoryx2's one `Rc` per loan, see
//! [`crate::ports`]), lock, log nor touch a file. Events are published only at start, at a
//! watchdog trip and at stop.

use crate::devices::{NoFaults, RegisterHook};
use crate::model::ModelError;
use crate::plant::Plant;
use crate::ports::Ports;
use iceoryx2::prelude::{LogLevel, Node, set_log_level_from_env_or};
use msr_shared::clock::monotonic_ns;
use msr_shared::config::{ConfigError, Scenario, TimeMode};
use msr_shared::events::event;
use msr_shared::services::{Ipc, ServiceError, ServiceNames, create_node};
use msr_shared::wire::{EVENT_TEXT_LEN, board, cmd};
use serde_json::json;
use std::sync::atomic::{AtomicBool, Ordering};
use std::time::Duration;

/// The `source` of this process's events and the name of its iceoryx2 node.
pub const SOURCE: &str = "plant-daemon";

/// How long the daemon waits for the controller's [`cmd::FINAL`] command after the
/// END_OF_RUN frame, s.
pub const FINAL_WAIT_S: f64 = 0.5;

/// Exit code: normal end, or stopped by SIGINT/SIGTERM.
pub const EXIT_OK: u8 = 0;
/// Exit code: bad configuration or command line.
pub const EXIT_CONFIG: u8 = 2;
/// Exit code: iceoryx2 failure.
pub const EXIT_IPC: u8 = 3;
/// Exit code: lockstep peer (controller) never appeared.
pub const EXIT_NO_PEER: u8 = 4;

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
        "no controller appeared on {service:?} within {} s (lockstep waits for a command publisher; start the controller, or raise --startup-timeout)", msr_shared::clock::secs_text(*.timeout_s)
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
    /// Lockstep: how long to wait for the controller's command publisher, s.
    pub startup_timeout_s: f64,
    /// Serve as a standing device (`--serve`, realtime): no end of run; controllers come
    /// and go, each finding the plant as the last one left it.
    pub serve: bool,
}

/// How a run ended and what it did, for the stop event and the exit line.
#[derive(Debug, Clone, Copy, PartialEq, Default)]
pub struct RunSummary {
    /// Stopped by SIGINT/SIGTERM.
    pub interrupted: bool,
    /// Sensor frames published.
    pub frames: u64,
    /// Substeps integrated.
    pub substeps: u64,
    /// Plant time reached, s.
    pub plant_time_s: f64,
    /// Commands received.
    pub commands: u64,
    /// The controller's FINAL command arrived.
    pub final_received: bool,
    /// The watchdog tripped.
    pub watchdog_tripped: bool,
    /// Realtime: wakes later than one plant period.
    pub overruns: u64,
    /// Realtime: worst wake lateness, ns.
    pub max_lateness_ns: u64,
    /// Lockstep: stale commands ignored (computed from an older frame).
    pub stale_commands: u64,
    /// Commands that came after the plant had integrated past their send instant (acted
    /// at the plant's present instant instead; see [`crate::plant::Plant::receive_at`]).
    pub late_commands: u64,
    /// Realtime: register windows published.
    pub windows: u64,
    /// Realtime: windows no controller read (superseded before a read).
    pub unread_windows: u64,
    /// Realtime: reads the plant could not serve with a sample of their instant: a
    /// window read again because the plant had not taken the last command yet (it woke
    /// too late to prepare the next window), or a read past the window's end.
    pub late_windows: u64,
    /// Samples that could not be published.
    pub send_errors: u64,
    /// Failed receives.
    pub receive_errors: u64,
}

impl RunSummary {
    /// One line for the exit message.
    pub fn line(&self) -> String {
        format!(
            "{}: {} frames, {} substeps, plant time {:.4} s, {} commands (final {}, {} late), watchdog {}, {} overruns, worst lateness {:.1} µs, {} stale, {} windows ({} unread, {} late reads), {} send / {} receive errors",
            if self.interrupted {
                "interrupted"
            } else {
                "finished"
            },
            self.frames,
            self.substeps,
            self.plant_time_s,
            self.commands,
            if self.final_received {
                "received"
            } else {
                "not received"
            },
            self.late_commands,
            if self.watchdog_tripped {
                "TRIPPED"
            } else {
                "quiet"
            },
            self.overruns,
            self.max_lateness_ns as f64 / 1e3,
            self.stale_commands,
            self.windows,
            self.unread_windows,
            self.late_windows,
            self.send_errors,
            self.receive_errors,
        )
    }
}

/// The state of a running daemon, shared by the two loops; `H` is the register hook.
pub struct Session<'a, H: RegisterHook = NoFaults> {
    /// The run's options.
    pub opts: &'a RunOptions,
    /// The ports (declared before the node, so they are dropped first).
    pub ports: Ports,
    /// The iceoryx2 node.
    pub node: Node<Ipc>,
    /// The emulated plant.
    pub plant: Plant<H>,
    /// Set by SIGINT/SIGTERM.
    pub stop: &'a AtomicBool,
    /// Sequence number of the next frame (and truth sample).
    pub seq: u64,
    /// Counters.
    pub summary: RunSummary,
    /// What the device thread (status, reset) sees of the loop.
    pub device: &'a crate::device::DeviceShared,
}

impl<H: RegisterHook> core::fmt::Debug for Session<'_, H> {
    fn fmt(&self, f: &mut core::fmt::Formatter<'_>) -> core::fmt::Result {
        f.debug_struct("Session")
            .field("seq", &self.seq)
            .field("summary", &self.summary)
            .finish_non_exhaustive()
    }
}

impl<H: RegisterHook> Session<'_, H> {
    /// True once SIGINT/SIGTERM arrived.
    #[inline]
    pub fn stopping(&self) -> bool {
        self.stop.load(Ordering::Relaxed)
    }

    /// Latches and publishes frame `self.seq` and its truth sample, then advances `seq`.
    /// `sample_ns` is the instant the sample represents; `flags` the daemon's board flags.
    #[inline]
    pub fn publish_tick(&mut self, sample_ns: u64, flags: u32) {
        let frame = self.plant.sensor_frame(self.seq, sample_ns, flags);
        let ports = &self.ports;
        let mut errors = 0;
        self.plant.hook_mut().link_frame(frame, &mut |f| {
            if !ports.publish_frame(f) {
                errors += 1;
            }
        });
        self.summary.send_errors += errors;
        let truth = self.plant.truth(self.seq);
        if !self.ports.publish_truth(truth) {
            self.summary.send_errors += 1;
        }
        self.after_truth(&truth);
        self.seq += 1;
        self.summary.frames += 1;
    }

    /// After a truth sample is published: fault triggers see it, the hook looks at the
    /// amplifiers, transitions become events.
    #[inline]
    pub fn after_truth(&mut self, truth: &msr_shared::wire::PlantTruth) {
        self.device.note(truth);
        self.plant.hook_mut().tick(truth);
        self.plant.hook_amplifiers();
        while let Some(e) = self.plant.hook_mut().next_event() {
            if !self.ports.publish_event(e) {
                self.summary.send_errors += 1;
            }
        }
    }

    /// Publishes a watchdog-trip event (formatted into the fixed record: no allocation).
    pub fn watchdog_event(&mut self, silent_s: f64) {
        self.summary.watchdog_tripped = true;
        self.device.note_trip();
        let mut w = msr_shared::events::EventWriter::new(SOURCE, "watchdog");
        w.u64("frame", self.seq)
            .f64("plant_time_s", self.plant.time_s())
            .f64("silent_s", silent_s)
            .f64("timeout_s", self.opts.scenario.devices.watchdog_timeout_s)
            .str("mode", self.opts.scenario.mode.name());
        let e = w.finish();
        if !self.ports.publish_event(e) {
            self.summary.send_errors += 1;
        }
    }

    /// Waits up to [`FINAL_WAIT_S`] for the controller's FINAL command (after the
    /// END_OF_RUN frame). Commands that arrive meanwhile act at the present instant.
    pub fn wait_final(&mut self) {
        if self.ports.command_publishers() == 0 {
            // Nobody is there to say goodbye.
            return;
        }
        let deadline = monotonic_ns() + msr_shared::clock::secs_to_ns(FINAL_WAIT_S);
        while !self.summary.final_received && !self.stopping() && monotonic_ns() < deadline {
            if !self.drain_commands() {
                std::thread::sleep(Duration::from_micros(500));
            }
        }
    }

    /// Applies every queued command in arrival order, each at the present instant; true
    /// if there was any.
    pub fn drain_commands(&mut self) -> bool {
        let mut any = false;
        loop {
            match self.ports.next_command() {
                Ok(Some(c)) => {
                    any = true;
                    let now = self.plant.time_ns();
                    self.take_command(&c, monotonic_ns(), |_| now);
                }
                Ok(None) => return any,
                Err(_) => {
                    self.summary.receive_errors += 1;
                    return any;
                }
            }
        }
    }

    /// Hands one command to the plant and notes a FINAL one. `send_ns` gives the plant
    /// time each command (after the link, which may delay it) was written at.
    #[inline]
    pub fn take_command(
        &mut self,
        c: &msr_shared::wire::Command,
        received_ns: u64,
        send_ns: impl Fn(&msr_shared::wire::Command) -> u64,
    ) {
        // The link in (fault injection may drop, delay, duplicate or reorder it).
        let mut out = [msr_shared::wire::Command::default(); 4];
        let mut n = 0;
        self.plant.hook_mut().link_command(c, &mut |x| {
            if n < out.len() {
                out[n] = x;
                n += 1;
            }
        });
        for x in &out[..n] {
            self.plant.receive_at(x, send_ns(x), received_ns);
            if x.flags & cmd::FINAL != 0 {
                self.summary.final_received = true;
            }
        }
    }

    /// Ctrl-C/SIGTERM: disable the amplifiers and publish a last frame (END_OF_RUN, so a
    /// controller stops cleanly) and truth sample.
    pub fn shut_down(&mut self, extra_flags: u32) {
        self.summary.interrupted = true;
        self.plant.disable_amplifiers();
        self.publish_tick(monotonic_ns(), extra_flags | board::END_OF_RUN);
    }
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
    run_with_hook(opts, stop, NoFaults)
}

/// [`run`] with a register hook between the model and the registers (the seam where
/// fault injection plugs in, see [`crate::devices`]).
pub fn run_with_hook<H: RegisterHook>(
    opts: &RunOptions,
    stop: &AtomicBool,
    hook: H,
) -> Result<RunSummary, DaemonError> {
    // iceoryx2 logs to stderr; keep it to errors unless IOX2_LOG_LEVEL asks for more.
    set_log_level_from_env_or(LogLevel::Error);
    let names = ServiceNames::new(&opts.instance)?;
    let plant = Plant::with_hook(&opts.scenario, hook)?;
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
        opts,
        ports,
        node,
        plant,
        stop,
        seq: 0,
        summary: RunSummary::default(),
        device: &device,
    };
    publish_start(&mut s, &report);
    // Every service is up: tell systemd (Type=notify), if it started us.
    if let Err(e) = crate::sd_notify::ready() {
        eprintln!("plant-daemon: warning: readiness notification failed: {e}");
    }

    let ran = match opts.scenario.mode {
        TimeMode::Realtime => {
            crate::realtime::run(&mut s);
            Ok(())
        }
        TimeMode::Lockstep => crate::lockstep::run(&mut s),
    };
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

fn publish_start<H: RegisterHook>(s: &mut Session<'_, H>, report: &msr_shared::rt::RtReport) {
    let sc = &s.opts.scenario;
    let fields = json!({
        "mode": sc.mode.name(),
        "instance": s.opts.instance,
        "scenario": sc.name,
        "duration_s": sc.duration_s,
        "cycles": sc.cycles(),
        "serve": s.opts.serve,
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
                json!({"mode": sc.mode.name(), "instance": s.opts.instance, "scenario": sc.name,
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

fn publish_stop<H: RegisterHook>(s: &mut Session<'_, H>) {
    let m = &s.summary;
    let e = event(
        SOURCE,
        "stop",
        json!({
            "reason": if m.interrupted { "signal" } else { "end" },
            "frames": m.frames,
            "plant_time_s": s.plant.time_s(),
            "commands": s.plant.commands_received(),
            "final_received": m.final_received,
            "watchdog_tripped": m.watchdog_tripped,
            "overruns": m.overruns,
            "max_lateness_ns": m.max_lateness_ns,
            "stale_commands": m.stale_commands,
            "late_commands": m.late_commands,
            "windows": m.windows,
            "unread_windows": m.unread_windows,
            "late_windows": m.late_windows,
            "send_errors": m.send_errors,
            "receive_errors": m.receive_errors,
        }),
    );
    // Best effort: the process is leaving.
    let _ = s.ports.publish_event(e);
}
