//! `msr-hil run --attach NAME [--controller CMD]`: records one controller's run against a
//! standing plant daemon (`plant-daemon --serve --instance NAME`), with the same files as
//! a run of its own (run.mcap, summary.json, report.md, figures/, scenario.toml,
//! timings.json).
//!
//! The bench starts no plant: it asks the daemon (device service) that it serves, reads the
//! scenario the daemon serves (`<locks dir>/NAME.scenario.toml`, written by the daemon),
//! starts the recorder with its gate ([`crate::recording::gate`]) and waits. The run is
//! from the command that enables the amplifiers to the controller's stop (its stop event,
//! the amplifiers disabled again, or its process gone). The controller is the user's,
//! started by hand (`controller --instance NAME ...`), or `--controller CMD` starts one
//! (`sh -c CMD` in a process group of its own, output in the run folder's controller.log;
//! Ctrl-C sends the whole group SIGTERM, so the controller makes its safe stop and the run
//! ends as usual, and whatever the command started ends with the bench, however the bench
//! ends: [`ChildProc::spawn_shell`]). Without `--controller`, Ctrl-C ends the recording;
//! the user's controller runs on. `msr-hil fault` and `msr-hil tune` work against the
//! instance as against any bench (the daemon's fault service, the controller's tuning
//! service), and what they do is in the recording (their events).
//!
//! The daemon is watched too (its instance's plant role, held by the pid that holds it
//! at the start): when it is gone, killed or stopped, the recording ends at once with what
//! it has, and the run fails naming the daemon's end. An end that waits for plant time
//! that no longer comes is also cut short ([`ending_limit`]).

use crate::machine::launch::ChildProc;
use crate::machine::phases::Phases;
use crate::machine::run::{
    Attached, ControllerSeen, Recording, RunArgs, RunOutcome, live_listener, out_folder,
    write_scenario,
};
use crate::recording::gate::Phase;
use anyhow::{Context, bail};
use msr_shared::Scenario;
use msr_shared::device::{DeviceRequest, op};
use msr_shared::instance_lock::{Role, held_roles, scenario_file};
use msr_shared::services::ServiceNames;
use serde_json::json;
use std::sync::atomic::{AtomicBool, Ordering};
use std::time::{Duration, Instant};

/// How often the bench looks whether the user's controller and the daemon still hold
/// their roles.
const LOOK_EVERY: Duration = Duration::from_millis(100);
/// Beyond the gate's own wait ([`crate::recording::gate`]: the watchdog's timeout, the
/// tail and the end wait, all in plant time), the wall time the end of an attached run may
/// take before the bench closes it: plant time that stopped coming (a daemon that hangs)
/// never keeps the bench waiting for good.
const ENDING_SLACK_S: f64 = 2.0;

/// The wall time from the end trigger after which the bench closes the gate itself.
fn ending_limit(sc: &Scenario) -> Duration {
    Duration::from_secs_f64(
        sc.devices.watchdog_timeout_s
            + crate::recording::gate::TAIL_S
            + crate::recording::gate::END_WAIT_S
            + ENDING_SLACK_S,
    )
}

/// The pid holding the plant role of `instance`, if one does (`None`: the lock folder
/// could not be read).
fn plant_holder(instance: &str) -> Option<Option<i32>> {
    held_roles().ok().map(|r| {
        r.iter()
            .find(|h| h.instance == instance && h.role == Role::Plant)
            .map(|h| h.pid)
    })
}

/// The scenario a standing daemon serves, after checking that one serves `instance`.
pub fn served_scenario(instance: &str) -> anyhow::Result<Scenario> {
    let status = crate::tools::device::request(
        instance,
        DeviceRequest {
            op: op::STATUS,
            ..Default::default()
        },
        Duration::from_secs(2),
    )?;
    if status.serving == 0 {
        bail!(
            "instance {instance:?} is a run's plant (msr-hil run, or plant-daemon without \
             --serve), not a standing device: --attach records against `plant-daemon --serve \
             --instance {instance}`"
        );
    }
    let path = scenario_file(instance)?;
    Scenario::load(&path).with_context(|| {
        format!(
            "the standing daemon of instance {instance:?} (pid {}) left no readable scenario \
             at {}",
            status.pid,
            path.display()
        )
    })
}

/// The options a run of its own takes that an attached one does not (the daemon and the
/// controller have theirs): refused, naming them.
fn check_options(args: &RunArgs) -> anyhow::Result<()> {
    let mut given = args.scenario.given();
    let remote = args.remote.as_ref();
    for (set, flag) in [
        (args.duration.is_some(), "--duration"),
        (args.timing_from.is_some(), "--timing-from"),
        (args.instance.is_some(), "--instance"),
        (args.record_windows, "--record-windows"),
        (remote.is_some(), "--remote-controller"),
        (remote.is_some_and(|r| r.listen), "--remote-listen"),
        (
            remote.is_some_and(|r| r.outage.is_some()),
            "--network-outage",
        ),
    ] {
        if set {
            given.push(flag);
        }
    }
    if !given.is_empty() {
        bail!(
            "--attach records the standing daemon's own scenario and the controller's own \
             run: {} cannot be given with it (give them to `plant-daemon --serve` and to the \
             controller; its run length: `controller --duration S`)",
            given.join(", ")
        );
    }
    Ok(())
}

/// Runs `msr-hil run --attach`. `interrupt` is set by Ctrl-C.
pub fn run(args: &RunArgs, phases: Phases, interrupt: &AtomicBool) -> anyhow::Result<RunOutcome> {
    let instance = args.attach.clone().unwrap_or_default();
    let names = ServiceNames::new(&instance)?;
    check_options(args)?;
    let sc = served_scenario(&instance)?;
    let live = live_listener(args)?;
    let out_dir = out_folder(args.out.as_deref(), &sc.name, None, args.force)?;
    if args.force {
        crate::machine::run::clear_claims(&out_dir);
    }
    write_scenario(&out_dir, &sc)?;
    let mut rec = Recording::start(
        &sc,
        &names,
        &instance,
        out_dir.clone(),
        args,
        live,
        phases,
        interrupt,
        Attached::Yes,
    )?;
    // The daemon that answered, as the instance lock knows it.
    let daemon = plant_holder(&instance).flatten();
    let child = match &args.controller_cmd {
        Some(cmd) => Some(start_controller(&rec, cmd, &out_dir)?),
        None => None,
    };
    let mut w = Watch {
        instance: &instance,
        sc: &sc,
        out_dir: &out_dir,
        progress: args.progress,
        daemon,
        child,
        phase: Phase::Waiting,
        interrupted: false,
        daemon_gone: false,
        ending_since: None,
        overdue: false,
        child_status: None,
    };
    w.say(&format!(
        "attached to instance {instance:?} (scenario {}): waiting for a controller to enable \
         the amplifiers{} (Ctrl-C {})",
        sc.name,
        if w.child.is_some() {
            ""
        } else {
            " (start one: `controller --instance NAME`)"
        },
        if w.child.is_some() {
            "stops the controller"
        } else {
            "ends the recording"
        }
    ));
    w.until_closed(&mut rec, interrupt);
    w.end_controller(&mut rec);
    w.say_nothing_recorded(&mut rec);
    rec.phases.mark(crate::machine::phases::LOOP_PHASE);
    rec.finish()
}

/// Starts `--controller CMD` (`sh -c CMD` in a process group of its own, its output in
/// the run folder's controller.log) and records that it started.
fn start_controller(
    rec: &Recording,
    cmd: &str,
    out_dir: &std::path::Path,
) -> anyhow::Result<ChildProc> {
    let log = out_dir.join("controller.log");
    let c = ChildProc::spawn_shell("controller", cmd, &log)
        .with_context(|| format!("cannot start --controller {cmd:?}"))?;
    rec.recorder.log_event(
        json!({"source": "bench", "kind": "child-started", "process": "controller",
               "command": cmd, "pid": c.pid()}),
    );
    Ok(c)
}

/// What the bench watches while an attached run records: the gate's phase, the daemon,
/// Ctrl-C and the controller (a `--controller` child, or the one started by hand).
struct Watch<'a> {
    instance: &'a str,
    sc: &'a Scenario,
    out_dir: &'a std::path::Path,
    progress: bool,
    /// The daemon's pid when the bench attached.
    daemon: Option<i32>,
    /// The `--controller` command's process.
    child: Option<ChildProc>,
    phase: Phase,
    interrupted: bool,
    daemon_gone: bool,
    ending_since: Option<Instant>,
    overdue: bool,
    child_status: Option<std::process::ExitStatus>,
}

impl Watch<'_> {
    fn say(&self, line: &str) {
        if self.progress {
            println!("{line}");
        }
    }

    /// Watches until the gate is closed.
    fn until_closed(&mut self, rec: &mut Recording, interrupt: &AtomicBool) {
        let mut last_look = Instant::now();
        let started = Instant::now();
        loop {
            self.follow_phase(rec, started);
            if self.phase == Phase::Closed {
                break;
            }
            self.cut_a_long_ending(rec);
            let look = last_look.elapsed() > LOOK_EVERY;
            if look {
                self.look_at_daemon(rec);
            }
            if interrupt.load(Ordering::Relaxed) && !self.interrupted {
                self.on_interrupt(rec);
            }
            self.poll_child(rec);
            if look {
                self.look_at_hand_controller(rec);
                last_look = Instant::now();
            }
            std::thread::sleep(Duration::from_millis(10));
        }
    }

    /// Takes the gate's phase, saying when the recording starts and ends.
    fn follow_phase(&mut self, rec: &Recording, started: Instant) {
        let now = rec.recorder.live().attach;
        if now != self.phase {
            match now {
                Phase::Recording => self.say(&format!(
                    "recording: the controller enabled the amplifiers ({:.1} s after attaching)",
                    started.elapsed().as_secs_f64()
                )),
                Phase::Ending if !self.daemon_gone => {
                    self.say("the controller stopped: recording its last messages")
                }
                _ => {}
            }
            self.phase = now;
        }
    }

    /// Closes the gate when its end waits longer than [`ending_limit`].
    fn cut_a_long_ending(&mut self, rec: &mut Recording) {
        if self.phase == Phase::Ending
            && !self.overdue
            && self.ending_since.get_or_insert_with(Instant::now).elapsed() > ending_limit(self.sc)
        {
            self.overdue = true;
            rec.failures.push(format!(
                "the end of the run waited {} s for plant time that did not come: the \
                 recording was closed with what it had",
                msr_shared::clock::secs_text(ending_limit(self.sc).as_secs_f64())
            ));
            rec.recorder.close_attached(false);
        }
    }

    /// The daemon: gone when no process, or another one, holds the instance's plant.
    fn look_at_daemon(&mut self, rec: &mut Recording) {
        if self.daemon_gone {
            return;
        }
        let (instance, daemon) = (self.instance, self.daemon);
        let holder = plant_holder(instance);
        let Some(h) = holder else { return };
        if !(h.is_none() || (daemon.is_some() && h != daemon)) {
            return;
        }
        self.daemon_gone = true;
        let who = match daemon {
            Some(pid) => format!("the plant daemon of instance {instance:?} (pid {pid})"),
            None => format!("the plant daemon of instance {instance:?}"),
        };
        rec.recorder
            .log_event(json!({"source": "bench", "kind": "plant-daemon-gone", "pid": daemon}));
        rec.failures.push(if self.phase == Phase::Waiting {
            format!("{who} is gone (it ended or was killed) before a controller enabled the amplifiers: nothing was recorded")
        } else {
            format!("{who} is gone (it ended or was killed) during the recording: the recording ends with its last messages")
        });
        self.say(&format!("{who} is gone: ending the recording"));
        rec.recorder.close_attached(true);
        // The bench ends the recording, not the controller.
        rec.controller = ControllerSeen::Said;
        // Nothing is left for the controller to drive.
        if let Some(c) = &mut self.child
            && self.child_status.is_none()
        {
            c.signal(libc::SIGTERM);
        }
    }

    /// Ctrl-C: stops the `--controller` command (its safe stop ends the run), or ends
    /// the recording of a controller started by hand.
    fn on_interrupt(&mut self, rec: &mut Recording) {
        self.interrupted = true;
        rec.recorder
            .log_event(json!({"source": "bench", "kind": "interrupt"}));
        rec.failures.push("interrupted by Ctrl-C".into());
        rec.controller = ControllerSeen::Said;
        match &mut self.child {
            // The whole group: a compound command's controller too.
            Some(c) if self.child_status.is_none() => c.signal(libc::SIGTERM),
            _ => rec.recorder.end_attached(false),
        }
    }

    /// The `--controller` command: its end ends the recording.
    fn poll_child(&mut self, rec: &mut Recording) {
        let Some(c) = &mut self.child else { return };
        if self.child_status.is_some() {
            return;
        }
        let Some(st) = c.poll() else { return };
        self.child_status = Some(st);
        rec.recorder.log_event(
            json!({"source": "bench", "kind": "child-exited", "process": "controller",
                   "status": crate::machine::launch::describe(&st), "success": st.success()}),
        );
        if self.phase == Phase::Waiting {
            rec.failures.push(format!(
                "the --controller command ended ({}) before it enabled the amplifiers: \
                 nothing was recorded (see {})",
                crate::machine::launch::describe(&st),
                self.out_dir.join("controller.log").display()
            ));
        }
        rec.recorder.end_attached(true);
    }

    /// A controller started by hand: gone when nothing holds the instance's controller
    /// role any more (a SIGKILL included: the kernel drops its lock).
    fn look_at_hand_controller(&mut self, rec: &mut Recording) {
        if self.child.is_some() || self.phase != Phase::Recording {
            return;
        }
        let holds = held_roles().is_ok_and(|r| {
            r.iter()
                .any(|h| h.instance == self.instance && h.role == Role::Controller)
        });
        if !holds {
            rec.recorder.end_attached(true);
        }
    }

    /// The run is over: the `--controller` command ends with it (its stop came first),
    /// and what it started besides.
    fn end_controller(&mut self, rec: &mut Recording) {
        let Some(mut c) = self.child.take() else {
            return;
        };
        if self.child_status.is_none() && c.wait_for(Duration::from_secs(5)).is_none() {
            c.stop(Duration::from_secs(2));
            rec.failures
                .push("the --controller command did not end with its run: killed".into());
        }
        // What the command started besides (a compound command's other processes).
        if c.end_group() {
            rec.recorder
                .log_event(json!({"source": "bench", "kind": "group-stopped",
                "process": "controller", "why": "processes the --controller command \
                 started ran on after it ended"}));
        }
    }

    /// A run that recorded no controller cycle fails, saying so.
    fn say_nothing_recorded(&self, rec: &mut Recording) {
        if self.phase == Phase::Closed && rec.recorder.live().cycles == 0 && !self.interrupted {
            rec.failures
                .push("no controller cycle was recorded".to_string());
        } else if self.interrupted && rec.recorder.live().cycles == 0 {
            rec.failures.push(
                "interrupted before a controller enabled the amplifiers: nothing was recorded"
                    .to_string(),
            );
        }
    }
}
