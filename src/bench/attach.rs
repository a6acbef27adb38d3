//! `msr-hil run --attach NAME [--controller CMD]`: records one controller's run against a
//! standing plant daemon (`plant-daemon --serve --instance NAME`), with the same files as
//! a run of its own (run.mcap, summary.json, report.md, figures/, scenario.toml,
//! timings.json).
//!
//! The bench starts no plant: it asks the daemon (device service) that it serves, reads the
//! scenario the daemon serves (`<locks dir>/NAME.scenario.toml`, written by the daemon),
//! starts the recorder with its gate ([`crate::recording_gate`]) and waits. The run is
//! from the command that enables the amplifiers to the controller's stop (its stop event,
//! the amplifiers disabled again, or its process gone). The controller is the user's,
//! started by hand (`controller --instance NAME ...`), or `--controller CMD` starts one
//! (`sh -c CMD`, output in the run folder's controller.log; Ctrl-C sends it SIGTERM, so
//! it makes its safe stop and the run ends as usual). Without `--controller`, Ctrl-C ends
//! the recording; the user's controller runs on. `msr-hil fault` and `msr-hil tune` work
//! against the instance as against any bench (the daemon's fault service, the
//! controller's tuning service), and what they do is in the recording (their events).

use crate::bench::phases::Phases;
use crate::bench::run::{Attached, Recording, RunArgs, RunOutcome, out_folder, write_scenario};
use crate::recording_gate::Phase;
use anyhow::{Context, bail};
use msr_shared::Scenario;
use msr_shared::device::{DeviceRequest, op};
use msr_shared::instance_lock::{Role, held_roles, scenario_file};
use msr_shared::services::ServiceNames;
use serde_json::json;
use std::sync::atomic::{AtomicBool, Ordering};
use std::time::{Duration, Instant};

/// How often the bench looks whether the user's controller still holds its role.
const LOOK_EVERY: Duration = Duration::from_millis(100);

/// The scenario a standing daemon serves, after checking that one serves `instance`.
pub fn served_scenario(instance: &str) -> anyhow::Result<Scenario> {
    let status = crate::device::request(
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
    for (set, flag) in [
        (args.duration.is_some(), "--duration"),
        (args.timing_from.is_some(), "--timing-from"),
        (args.instance.is_some(), "--instance"),
        (args.record_windows, "--record-windows"),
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
    let out_dir = out_folder(args.out.as_deref(), &sc.name, None, args.force)?;
    if args.force {
        crate::bench::run::clear_claims(&out_dir);
    }
    write_scenario(&out_dir, &sc)?;
    let mut rec = Recording::start(
        &sc,
        &names,
        &instance,
        out_dir.clone(),
        args,
        phases,
        interrupt,
        Attached::Yes,
    )?;
    let mut child = match &args.controller_cmd {
        Some(cmd) => {
            let log = out_dir.join("controller.log");
            let file = std::fs::File::create(&log)
                .with_context(|| format!("cannot create {}", log.display()))?;
            let c = std::process::Command::new("sh")
                .arg("-c")
                .arg(cmd)
                .stdin(std::process::Stdio::null())
                .stdout(file.try_clone()?)
                .stderr(file)
                .spawn()
                .with_context(|| format!("cannot start --controller {cmd:?}"))?;
            rec.recorder.log_event(
                json!({"source": "bench", "kind": "child-started", "process": "controller",
                       "command": cmd, "pid": c.id()}),
            );
            Some(c)
        }
        None => None,
    };
    let say = |line: &str| {
        if args.progress {
            println!("{line}");
        }
    };
    say(&format!(
        "attached to instance {instance:?} (scenario {}): waiting for a controller to enable \
         the amplifiers{} (Ctrl-C {})",
        sc.name,
        if child.is_some() {
            ""
        } else {
            " (start one: `controller --instance NAME`)"
        },
        if child.is_some() {
            "stops the controller"
        } else {
            "ends the recording"
        }
    ));
    let mut phase = Phase::Waiting;
    let mut interrupted = false;
    let mut child_status = None;
    let mut last_look = Instant::now();
    let started = Instant::now();
    loop {
        let now = rec.recorder.live().attach;
        if now != phase {
            match now {
                Phase::Recording => say(&format!(
                    "recording: the controller enabled the amplifiers ({:.1} s after attaching)",
                    started.elapsed().as_secs_f64()
                )),
                Phase::Ending => say("the controller stopped: recording its last messages"),
                _ => {}
            }
            phase = now;
        }
        if phase == Phase::Closed {
            break;
        }
        if interrupt.load(Ordering::Relaxed) && !interrupted {
            interrupted = true;
            rec.recorder
                .log_event(json!({"source": "bench", "kind": "interrupt"}));
            rec.failures.push("interrupted by Ctrl-C".into());
            match &child {
                Some(c) if child_status.is_none() => {
                    // SAFETY: kill(2) on the child this process started and has not reaped.
                    unsafe { libc::kill(c.id() as i32, libc::SIGTERM) };
                }
                _ => rec.recorder.end_attached(false),
            }
        }
        if let Some(c) = &mut child
            && child_status.is_none()
            && let Ok(Some(st)) = c.try_wait()
        {
            child_status = Some(st);
            rec.recorder.log_event(
                json!({"source": "bench", "kind": "child-exited", "process": "controller",
                       "status": crate::bench::launch::describe(&st), "success": st.success()}),
            );
            if phase == Phase::Waiting {
                rec.failures.push(format!(
                    "the --controller command ended ({}) before it enabled the amplifiers: \
                     nothing was recorded (see {})",
                    crate::bench::launch::describe(&st),
                    out_dir.join("controller.log").display()
                ));
            }
            rec.recorder.end_attached(true);
        }
        // A controller started by hand: gone when nothing holds the instance's controller
        // role any more (a SIGKILL included: the kernel drops its lock).
        if child.is_none() && phase == Phase::Recording && last_look.elapsed() > LOOK_EVERY {
            last_look = Instant::now();
            let holds = held_roles().is_ok_and(|r| {
                r.iter()
                    .any(|h| h.instance == instance && h.role == Role::Controller)
            });
            if !holds {
                rec.recorder.end_attached(true);
            }
        }
        std::thread::sleep(Duration::from_millis(10));
    }
    if let Some(mut c) = child {
        // The run is over; the controller ends with it (its stop came first).
        let deadline = Instant::now() + Duration::from_secs(5);
        while child_status.is_none() && Instant::now() < deadline {
            child_status = c.try_wait().ok().flatten();
            std::thread::sleep(Duration::from_millis(20));
        }
        if child_status.is_none() {
            let _ = c.kill();
            let _ = c.wait();
            rec.failures
                .push("the --controller command did not end with its run: killed".into());
        }
    }
    if phase == Phase::Closed && rec.recorder.live().cycles == 0 && !interrupted {
        rec.failures
            .push("no controller cycle was recorded".to_string());
    } else if interrupted && rec.recorder.live().cycles == 0 {
        rec.failures.push(
            "interrupted before a controller enabled the amplifiers: nothing was recorded"
                .to_string(),
        );
    }
    rec.phases.mark(crate::bench::phases::LOOP_PHASE);
    rec.finish()
}
