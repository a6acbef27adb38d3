//! Recordings attached to a standing plant daemon (`msr-hil run --attach`) and resets to
//! named states: real processes over real iceoryx2.
//!
//! One daemon serves three controller lifetimes in a row, each recorded by its own
//! `msr-hil run --attach`: one ends normally (`--duration`), one is SIGKILLed, one makes a
//! safe stop on a fault injected with `msr-hil fault`. Each recording must be complete:
//! the files, no message missing, the run from the enabling command on, and the ending
//! each lifetime had.

use crate::common;

use crate::common::{lenient_config, signal, text};
use msr_shared::Scenario;
use msr_shared::wire::{amp, cmd};
use std::path::Path;
use std::process::Output;
use std::time::Duration;

const SCENARIO: &str = "pd-baseline";

/// A named state at rest away from the mass (an equilibrium: the plant stays there
/// exactly), and one in contact at the set point (it moves off at once, unforced).
const STATES: &str = "[states.apart]\ndescription = \"tip back, mass at rest\"\n\
                      xr = [0.05, 0.45]\nxm = 0.202\n\
                      [states.contact]\ndescription = \"in contact at the set point\"\n\
                      xr = [0.23215, 0.370]\nxm = 0.232\n";

fn msr_hil(args: &[&str]) -> Output {
    common::run("msr-hil", args)
}

fn status(inst: &str) -> serde_json::Value {
    let o = msr_hil(&["status", "--instance", inst, "--json"]);
    assert_eq!(o.status.code(), Some(0), "{}", text(&o));
    let v: serde_json::Value = serde_json::from_slice(&o.stdout).expect("JSON");
    v[0].clone()
}

/// What the daemon and every controller of a test run with: realtime without RT
/// settings, its instance, [`SCENARIO`] and the lenient configuration with [`STATES`].
fn scenario_args<'a>(inst: &'a str, cfg: &'a str) -> Vec<&'a str> {
    common::realtime_args(inst, SCENARIO, cfg)
}

/// A controller's command line for `--controller`, its own options `extra` last.
fn controller_cmd(inst: &str, cfg: &str, extra: &str) -> String {
    format!(
        "exec {} {} {extra}",
        common::bin("controller").display(),
        scenario_args(inst, cfg).join(" ")
    )
}

/// A standing plant daemon on an instance of its own, once it answers (killed when
/// dropped, if still running).
struct Standing {
    inst: String,
    dir: common::TempDir,
    cfg: String,
    daemon: std::process::Child,
    _reap: common::Reap,
}

fn standing(test: &str) -> Standing {
    let inst = common::instance(test);
    let dir = common::temp_dir(test);
    let cfg = lenient_config(&dir, STATES);
    let mut args = vec!["--serve"];
    args.extend(scenario_args(&inst, &cfg));
    let daemon = common::spawn("plant-daemon", &args);
    let _reap = common::Reap(vec![daemon.id() as i32]);
    assert!(
        common::poll(Duration::from_secs(20), Duration::from_millis(200), || {
            let o = msr_hil(&["status", "--instance", &inst, "--json", "--timeout", "0.5"]);
            o.status.success().then_some(())
        })
        .is_some(),
        "the daemon never answered"
    );
    Standing {
        inst,
        dir,
        cfg,
        daemon,
        _reap,
    }
}

fn attach(inst: &str, out: &Path, controller: Option<&str>) -> std::process::Child {
    let mut args = vec![
        "run",
        "--quiet",
        "--attach",
        inst,
        "--out",
        out.to_str().unwrap(),
    ];
    if let Some(c) = controller {
        args.extend(["--controller", c]);
    }
    common::spawn("msr-hil", &args)
}

/// Waits for the attached recording `rec` into `dir` to end with one of the exit `codes`,
/// and checks it is complete: the files, and what they hold: the run from the
/// controller's first command on (its clears, disabled, then its enabling command), every
/// command numbered in turn, no message missing, the summary recomputed from the file
/// alike. Its output, summary and recording.
fn recorded(
    rec: std::process::Child,
    dir: &Path,
    codes: &[i32],
) -> (
    Output,
    serde_json::Value,
    msr_hil::recording::run_data::RunData,
) {
    let o = common::wait_timeout(rec, Duration::from_secs(60));
    assert!(
        o.status.code().is_some_and(|c| codes.contains(&c)),
        "exit code {:?}, not one of {codes:?}: {}",
        o.status.code(),
        text(&o)
    );
    for f in [
        "run.mcap",
        "summary.json",
        "report.md",
        "scenario.toml",
        "timings.json",
    ] {
        assert!(dir.join(f).is_file(), "{f} missing in {}", dir.display());
    }
    assert!(
        std::fs::read_dir(dir.join("figures")).unwrap().count() >= 5,
        "figures"
    );
    let s = common::summary(dir);
    assert_eq!(s["dropped_messages"], 0, "{s}");
    assert!(s["cycles"].as_u64() > Some(100), "{s}");
    let run = common::recording(dir);
    let first = run.command.iter().position(|c| c.enable != 0);
    let c0 = &run.command[first.expect("an enabling command")];
    assert!(
        run.command[..first.unwrap()]
            .iter()
            .all(|c| c.flags == cmd::CLEAR_FAULT && c.torque == [0.0; 2]),
        "before the enabling command only the controller's clears"
    );
    let f0 = run.sensor.first().expect("frames");
    assert_eq!(
        f0.header.seq, run.command[0].sensor_seq,
        "frames from the window its first command read"
    );
    for w in run.command.windows(2) {
        assert_eq!(
            w[1].header.seq,
            w[0].header.seq + 1,
            "every command has a number of its own, in turn"
        );
    }
    let t0 = run.plant.first().expect("truth");
    assert_eq!(
        t0.header.seq, c0.sensor_seq,
        "truth from the window the run read"
    );
    assert!(
        run.plant
            .windows(2)
            .all(|w| w[1].header.seq == w[0].header.seq + 1)
    );
    assert!(
        run.controller
            .iter()
            .all(|t| t.command_sent_ns >= c0.header.stamp_ns)
    );
    assert_eq!(
        run.events
            .iter()
            .filter(|e| e["source"] == "controller" && e["kind"] == "start")
            .count(),
        1,
        "one controller's start event"
    );
    // The file alone gives the same summary.
    let again = msr_hil::analysis::analyse_file(&dir.join("run.mcap")).unwrap();
    let s2 = msr_hil::analysis::summary::Summary::from_analysis(&again).unwrap();
    assert_eq!(s2.cycles, s["cycles"].as_u64().unwrap());
    (o, s, run)
}

/// The number of a recording's enabling command: it follows the clears.
fn first_seq(run: &msr_hil::recording::run_data::RunData) -> u64 {
    run.command
        .iter()
        .find(|c| c.enable != 0)
        .expect("an enabling command")
        .header
        .seq
}

#[test]
fn three_attached_recordings_of_one_standing_daemon() {
    let _beside = crate::common::beside_others();
    let d = standing("attach3");
    let (inst, dir, cfg) = (d.inst.as_str(), &d.dir, d.cfg.as_str());
    let st = status(inst);
    assert_eq!(st["controller_connected"], false, "{st}");

    // 1. Ends normally: a controller of 1 s started by the bench.
    let out1 = dir.join("run1");
    let rec = attach(
        inst,
        &out1,
        Some(&controller_cmd(inst, cfg, "--duration 1")),
    );
    let (_, s, run) = recorded(rec, &out1, &[0]);
    assert_eq!(first_seq(&run), 0);
    assert_eq!(s["final_status"], "finished", "{s}");
    assert!(s["safe_stop"].is_null(), "{s}");
    assert!(
        (2000..=2001).contains(&s["cycles"].as_u64().unwrap()),
        "--duration 1 at 2 kHz, and its stop cycle: {s}"
    );
    assert!(run.command.last().unwrap().flags & msr_shared::wire::cmd::FINAL != 0);
    // Its plant started where the daemon stood, not at the scenario's initial state: the
    // closed-loop re-simulation cannot rebuild that and refuses (it reported DIFFERS).
    let mcap = out1.join("run.mcap");
    let o = msr_hil(&["replay", "--closed-loop", mcap.to_str().unwrap()]);
    assert_eq!(o.status.code(), Some(2), "{}", text(&o));
    assert!(
        String::from_utf8_lossy(&o.stderr).contains("recorded attached to a standing plant daemon"),
        "{}",
        text(&o)
    );

    // 2. SIGKILLed: a controller started by hand; the recording ends when it is gone and
    // the watchdog has disabled the amplifiers.
    let out2 = dir.join("run2");
    let rec = attach(inst, &out2, None);
    std::thread::sleep(Duration::from_millis(500));
    let mut c = common::spawn("controller", &scenario_args(inst, cfg));
    assert!(
        common::poll(Duration::from_secs(20), Duration::from_millis(100), || {
            let s = status(inst);
            (s["controller_connected"] == true
                && s["amplifiers"] == serde_json::json!(["enabled", "enabled"]))
            .then_some(())
        })
        .is_some(),
        "controller 2 never drove"
    );
    let connected = status(inst);
    assert!(
        connected["controller"]
            .as_str()
            .unwrap_or("")
            .contains("controller (pid"),
        "{connected}"
    );
    assert!(
        connected["attached"].as_array().is_some_and(|a| a
            .iter()
            .any(|n| n.as_str().unwrap_or("").contains("recorder"))),
        "the attached recorder is listed: {connected}"
    );
    std::thread::sleep(Duration::from_millis(500));
    c.kill().unwrap();
    let _ = c.wait();
    // A failed run, as `msr-hil run` says of its killed controller.
    let (o, s, run) = recorded(rec, &out2, &[1]);
    assert!(
        text(&o).contains(KILLED_CONTROLLER) && text(&o).contains("the plant's watchdog"),
        "{}",
        text(&o)
    );
    assert_eq!(first_seq(&run), 0);
    assert!(s["final_status"] != "finished", "{s}");
    let last = run.plant.last().unwrap();
    for a in last.amp_status {
        assert_eq!(
            a & (amp::ENABLED | amp::FAULT | amp::WATCHDOG),
            amp::FAULT | amp::WATCHDOG,
            "the recording ends with the watchdog's latch: {a:#x}"
        );
    }
    let gone = status(inst);
    assert_eq!(gone["controller_connected"], false, "{gone}");
    assert!(gone["controller"].is_null(), "{gone}");

    // Run 3 starts from a known plant, not from wherever the unforced arm went after the
    // kill (an arm that straightened has its elbow near the singularity, which the next
    // controller refuses to drive: it stopped on its first cycles, sooner or later after
    // the kill depending on the box's load). `reset` returns the plant to its initial
    // state (at rest, the board as at start, the watchdog's latch cleared), then a short
    // amplifier trip latches the amplifiers again on the arm at rest, unpowered (it
    // does not move), for run 3's controller to clear.
    let r = msr_hil(&["reset", "--instance", inst]);
    assert_eq!(r.status.code(), Some(0), "reset: {}", text(&r));
    let f = msr_hil(&[
        "fault",
        "--instance",
        inst,
        "amp-trip",
        "--duration",
        "0.05",
    ]);
    assert_eq!(f.status.code(), Some(0), "amp-trip: {}", text(&f));
    assert!(
        common::poll(Duration::from_secs(10), Duration::from_millis(50), || {
            let s = status(inst);
            let latched = |a: &serde_json::Value| a.as_str().is_some_and(|a| a.contains("trip"));
            s["amplifiers"]
                .as_array()
                .is_some_and(|a| a.len() == 2 && a.iter().all(latched))
                .then_some(())
        })
        .is_some(),
        "the trip never latched the amplifiers: {}",
        status(inst)
    );

    // 3. Safe stop on an injected fault: the next controller clears the latches first
    // (its CLEAR_FAULT commands numbered 0.., its first cycle's after them).
    let out3 = dir.join("run3");
    let rec = attach(inst, &out3, Some(&controller_cmd(inst, cfg, "")));
    assert!(
        common::poll(Duration::from_secs(20), Duration::from_millis(100), || {
            (status(inst)["amplifiers"] == serde_json::json!(["enabled", "enabled"])).then_some(())
        })
        .is_some(),
        "controller 3 never drove"
    );
    std::thread::sleep(Duration::from_millis(300));
    // An amplifier trip: the latched status is in every window after it, so the
    // controller sees it at its next read however late that is (a sensor fault's jump is
    // in one sample, which a controller starved by a loaded box can read late, held
    // beside others, and ride through).
    let f = msr_hil(&["fault", "--instance", inst, "amp-trip"]);
    assert_eq!(
        f.status.code(),
        Some(0),
        "the fault is taken and answered: {}",
        text(&f)
    );
    // A safe stop is a failed run.
    let (o, s, run) = recorded(rec, &out3, &[1]);
    assert!(
        String::from_utf8_lossy(&o.stderr).contains("safe stop"),
        "{}",
        text(&o)
    );
    let cleared: Vec<_> = run
        .events
        .iter()
        .filter(|e| e["source"] == "controller" && e["kind"] == "clear-fault")
        .collect();
    assert_eq!(cleared.len(), 1, "{cleared:?}");
    assert_eq!(cleared[0]["cleared"], true);
    let n = cleared[0]["commands"].as_u64().unwrap();
    assert!(n >= 1);
    assert_eq!(
        first_seq(&run),
        n,
        "the first cycle's command follows the clears"
    );
    assert_eq!(run.command[0].header.seq, 0, "the clears are recorded: {n}");
    assert!(
        run.sensor[0].amp_status.iter().all(|a| a & amp::FAULT != 0),
        "the recording starts at the latched frame the clears answer"
    );
    assert_eq!(
        cleared[0]["amp_status_before"],
        serde_json::json!([amp::FAULT | amp::TRIP, amp::FAULT | amp::TRIP]),
        "the trip's latch, on a plant reset from the watchdog's: {cleared:?}"
    );
    // From the initial state the controller drives as in any run until the trip: it
    // stops on the amplifier fault, and the recording holds the fault.
    assert_eq!(s["safe_stop"], "amplifier-fault", "{s}");
    assert!(
        run.events.iter().any(|e| e["source"] == "plant-daemon"
            && e["kind"] == "fault"
            && e["fault"] == "amp-trip"
            && e["state"] == "active"),
        "the injected fault is in the recording: {:?}",
        run.events
    );
    // The daemon served through all three.
    let st = status(inst);
    assert_eq!(st["controllers_seen"], 3, "{st}");
    signal(d.daemon.id() as i32, libc::SIGTERM);
    let out = common::wait_timeout(d.daemon, Duration::from_secs(10));
    assert_eq!(out.status.code(), Some(0), "{}", text(&out));
}

/// What an attached run says of a controller that ended without ending its run.
const KILLED_CONTROLLER: &str = "the controller ended without ending its run (killed or crashed)";

/// The controller a `--controller` command started, SIGKILLed mid-recording: the
/// attached run fails (exit 1) as `msr-hil run` does when its controller is killed,
/// saying so; it exited 0.
#[test]
fn a_killed_controller_fails_the_attached_run() {
    let _beside = crate::common::beside_others();
    let d = standing("attach-ctrl-kill");
    let (inst, dir, cfg) = (d.inst.as_str(), &d.dir, d.cfg.as_str());
    let out = dir.join("run");
    let rec = attach(
        inst,
        &out,
        Some(&controller_cmd(inst, cfg, "--duration 60")),
    );
    let rec_pid = rec.id();
    wait_driven(inst, "attach-ctrl-kill");
    let ctrl = descendants_named(rec_pid, "controller");
    assert_eq!(ctrl.len(), 1, "{ctrl:?}");
    signal(ctrl[0], libc::SIGKILL);
    let (o, s, _) = recorded(rec, &out, &[1]);
    assert!(text(&o).contains(KILLED_CONTROLLER), "{}", text(&o));
    assert_eq!(s["final_status"], "running", "{s}");
}

#[test]
fn reset_sets_the_initial_or_a_named_state_exactly() {
    let _beside = crate::common::beside_others();
    let d = standing("states");
    let (inst, cfg) = (d.inst.as_str(), d.cfg.as_str());
    let mut sc = Scenario::resolve(SCENARIO).unwrap();
    sc = sc
        .with_overrides(&std::fs::read_to_string(cfg).unwrap(), "cfg")
        .unwrap();
    // The daemon's events, read directly: each reset event carries the state it set.
    let names = msr_shared::services::ServiceNames::new(inst).unwrap();
    let node = msr_shared::services::create_node(&format!("test-{inst}")).unwrap();
    let services = msr_shared::services::BenchServices::open(
        &node,
        &names,
        msr_shared::config::TimeMode::Realtime,
    )
    .unwrap();
    let events = msr_shared::services::subscriber(&services.events, 256, "events").unwrap();
    for (state, expected) in [
        (
            "apart",
            sc.states["apart"].resolve("apart", &sc.plant).unwrap(),
        ),
        (
            "contact",
            sc.states["contact"].resolve("contact", &sc.plant).unwrap(),
        ),
        ("initial", {
            let m = plant_daemon::model::PlantModel::from_config(&sc.plant);
            m.initial_state().unwrap()
        }),
    ] {
        let o = msr_hil(&["reset", "--instance", inst, "--state", state]);
        assert_eq!(o.status.code(), Some(0), "{state}: {}", text(&o));
        let ev = common::poll(Duration::from_secs(10), Duration::from_millis(20), || {
            while let Ok(Some(e)) = events.receive() {
                let text = e.payload().text().to_string();
                let v: serde_json::Value = serde_json::from_str(&text).unwrap();
                if v["source"] == "plant-daemon" && v["kind"] == "reset" && v["state"] == state {
                    return Some(text);
                }
            }
            None
        })
        .unwrap_or_else(|| panic!("no reset event for {state}"));
        // Read with Rust's exact parser (serde_json's default float parsing may be off by
        // an ulp): the event's numbers are the shortest text that reads back exactly.
        let field = |k: &str| -> f64 {
            let at = ev
                .find(&format!("\"{k}\":"))
                .unwrap_or_else(|| panic!("{k} in {ev}"))
                + k.len()
                + 3;
            let end = ev[at..].find([',', '}']).unwrap() + at;
            ev[at..end].parse().unwrap()
        };
        let got = [
            field("q1"),
            field("q2"),
            field("dq1"),
            field("dq2"),
            field("xm"),
            field("dxm"),
        ];
        assert_eq!(
            got, expected,
            "{state}: the state set, field by field ({ev})"
        );
    }
    // Unknown states and bad names: clear errors.
    let o = msr_hil(&["reset", "--instance", inst, "--state", "nope"]);
    assert_eq!(o.status.code(), Some(1), "{}", text(&o));
    assert!(
        String::from_utf8_lossy(&o.stderr).contains("its states: initial, apart, contact"),
        "{}",
        text(&o)
    );
    let o = msr_hil(&["reset", "--instance", inst, "--state", "a b"]);
    assert_eq!(o.status.code(), Some(2), "{}", text(&o));
    signal(d.daemon.id() as i32, libc::SIGTERM);
    let _ = common::wait_timeout(d.daemon, Duration::from_secs(10));
}

#[test]
fn attach_refuses_what_it_cannot_do() {
    let _beside = crate::common::beside_others();
    let inst = common::instance("attach-none");
    let o = msr_hil(&["run", "--attach", &inst, "--quiet"]);
    assert_eq!(o.status.code(), Some(2), "{}", text(&o));
    assert!(
        String::from_utf8_lossy(&o.stderr).contains("no plant daemon answers"),
        "{}",
        text(&o)
    );
    let o = msr_hil(&["run", "--attach", &inst, "--duration", "3"]);
    assert_eq!(o.status.code(), Some(2), "{}", text(&o));
    assert!(
        String::from_utf8_lossy(&o.stderr).contains("--duration"),
        "{}",
        text(&o)
    );
    // --controller without --attach is a controller of the user's in place of ours: one
    // that ends before it drives is a run that ended badly.
    let dir = common::temp_dir("attach-none");
    let out = dir.join("run");
    let o = msr_hil(&[
        "run",
        "--controller",
        "true",
        "--no-rt",
        "--out",
        out.to_str().unwrap(),
    ]);
    assert_eq!(o.status.code(), Some(1), "{}", text(&o));
}

/// The processes below `pid` (its children, theirs, ...).
fn descendants(pid: u32) -> Vec<i32> {
    let mut found = Vec::new();
    let mut todo = common::children_of(pid);
    while let Some(p) = todo.pop() {
        found.push(p);
        todo.extend(common::children_of(p as u32));
    }
    found
}

/// The processes below `pid` named `name`.
fn descendants_named(pid: u32, name: &str) -> Vec<i32> {
    descendants(pid)
        .into_iter()
        .filter(|&p| common::comm(p).as_deref() == Some(name))
        .collect()
}

/// Field `n` after the command name of `/proc/<pid>/stat` (0: state, 1: parent, 2: group).
fn stat_field(pid: i32, n: usize) -> Option<i32> {
    let stat = std::fs::read_to_string(format!("/proc/{pid}/stat")).ok()?;
    stat.rsplit_once(')')?
        .1
        .split_whitespace()
        .nth(n)?
        .parse()
        .ok()
}

/// The live processes (not zombies) of process group `pgid`.
fn in_group(pgid: i32) -> Vec<i32> {
    std::fs::read_dir("/proc")
        .unwrap()
        .flatten()
        .filter_map(|e| e.file_name().to_str()?.parse::<i32>().ok())
        .filter(|&p| stat_field(p, 2) == Some(pgid) && !common::exited(p))
        .collect()
}

/// Checks that nothing of the --controller command whose shell was `shell` runs: not the
/// shell, nothing below it, nothing in its process group (what is left is killed).
fn assert_nothing_left_of(shell: i32) {
    let mut left = in_group(shell);
    left.extend(descendants(shell as u32));
    if !common::exited(shell) {
        left.push(shell);
    }
    left.sort_unstable();
    left.dedup();
    let _reap = common::Reap(left.clone());
    assert!(
        left.is_empty(),
        "processes of the --controller command run on: {:?}",
        left.iter().map(|&p| common::comm(p)).collect::<Vec<_>>()
    );
}

/// Waits until the amplifiers of `inst` are enabled (a controller drives its plant).
fn wait_driven(inst: &str, what: &str) {
    assert!(
        common::poll(Duration::from_secs(30), Duration::from_millis(100), || {
            (status(inst)["amplifiers"] == serde_json::json!(["enabled", "enabled"])).then_some(())
        })
        .is_some(),
        "{what}: the controller never drove"
    );
    std::thread::sleep(Duration::from_millis(500));
}

/// What `kill` of the daemon leaves an attached recording: it ends (exit 1) naming the
/// daemon's end, with a complete run.mcap (footer and all) and its summary, and the
/// controller it started is gone.
fn daemon_dies_mid_recording(test: &str, sig: i32) {
    let d = standing(test);
    let (inst, dir, cfg) = (d.inst.as_str(), &d.dir, d.cfg.as_str());
    let out = dir.join("run");
    let rec = attach(
        inst,
        &out,
        Some(&controller_cmd(inst, cfg, "--duration 60")),
    );
    let rec_pid = rec.id();
    wait_driven(inst, test);
    let ctrl = descendants_named(rec_pid, "controller");
    assert_eq!(ctrl.len(), 1, "{ctrl:?}");
    let _reap = common::Reap(ctrl.clone());
    signal(d.daemon.id() as i32, sig);
    let o = common::wait_timeout(rec, Duration::from_secs(60));
    let t = text(&o);
    assert_eq!(o.status.code(), Some(1), "{t}");
    let stderr = String::from_utf8_lossy(&o.stderr);
    assert!(
        stderr.contains(&format!("the plant daemon of instance {inst:?}"))
            && stderr.contains("is gone")
            && stderr.contains("during the recording"),
        "the daemon's end is named: {t}"
    );
    // A finished file: read_run checks the footer and the end magic.
    let run = common::recording(&out);
    assert!(run.controller.len() > 100, "{t}");
    assert!(run.events.iter().any(|e| e["kind"] == "plant-daemon-gone"));
    assert!(out.join("summary.json").is_file(), "{t}");
    assert!(
        common::exited(ctrl[0]),
        "the controller the bench started ended with the recording"
    );
}

#[test]
fn a_daemon_killed_mid_recording_ends_the_attached_run() {
    let _beside = crate::common::beside_others();
    daemon_dies_mid_recording("daemon-kill", libc::SIGKILL);
}

#[test]
fn a_daemon_stopped_mid_recording_ends_the_attached_run() {
    let _beside = crate::common::beside_others();
    daemon_dies_mid_recording("daemon-term", libc::SIGTERM);
}

/// An idle attach (no controller yet) notices the daemon is gone and ends (exit 1),
/// naming it, instead of waiting for good.
#[test]
fn an_idle_attach_notices_its_daemon_is_gone() {
    let _beside = crate::common::beside_others();
    let d = standing("idle-gone");
    let out = d.dir.join("run");
    let rec = attach(&d.inst, &out, None);
    std::thread::sleep(Duration::from_secs(1));
    let mut daemon = d.daemon;
    daemon.kill().unwrap();
    let _ = daemon.wait();
    let o = common::wait_timeout(rec, Duration::from_secs(30));
    let t = text(&o);
    assert_eq!(o.status.code(), Some(1), "{t}");
    assert!(
        String::from_utf8_lossy(&o.stderr).contains("is gone")
            && String::from_utf8_lossy(&o.stderr).contains("nothing was recorded"),
        "{t}"
    );
}

/// A standing daemon driven by an attached run whose --controller is a compound
/// command (`controller ...; sleep 120`: not `exec`, so the shell stays the controller's
/// parent, then runs `sleep`), once it drives: the daemon, the attached run, its folder,
/// the controller's pid and its shell's (the leader of the command's group).
fn compound_attach(test: &str) -> (Standing, std::process::Child, std::path::PathBuf, i32, i32) {
    let d = standing(test);
    let out = d.dir.join("run");
    let cmd = format!(
        "{} {}; sleep 120",
        common::bin("controller").display(),
        scenario_args(&d.inst, &d.cfg).join(" ")
    );
    let rec = attach(&d.inst, &out, Some(&cmd));
    wait_driven(&d.inst, test);
    let ctrl = descendants_named(rec.id(), "controller");
    assert_eq!(ctrl.len(), 1, "{ctrl:?}");
    let shell = stat_field(ctrl[0], 1).expect("the controller's parent");
    (d, rec, out, ctrl[0], shell)
}

/// Ctrl-C of an attached run whose --controller is a compound command (`A; B`): the
/// whole command stops, not only its shell, so the controller stops driving the plant.
#[test]
fn ctrl_c_stops_a_compound_controller_command() {
    let _beside = crate::common::beside_others();
    let (d, rec, out, ctrl, shell) = compound_attach("compound-int");
    let inst = d.inst.as_str();
    let rec_pid = rec.id();
    let _reap = common::Reap(vec![ctrl]);
    signal(rec_pid as i32, libc::SIGINT);
    let o = common::wait_timeout(rec, Duration::from_secs(60));
    let t = text(&o);
    assert!(
        common::poll(Duration::from_secs(5), Duration::from_millis(50), || {
            common::exited(ctrl).then_some(())
        })
        .is_some(),
        "the controller of the compound command runs on after Ctrl-C: {t}"
    );
    assert_nothing_left_of(shell);
    let log = std::fs::read_to_string(out.join("controller.log")).unwrap_or_default();
    assert!(log.contains("SAFE STOP"), "it made its safe stop: {log}");
    assert!(
        common::poll(Duration::from_secs(10), Duration::from_millis(100), || {
            (status(inst)["controller_connected"] == false).then_some(())
        })
        .is_some(),
        "nothing drives the plant any more: {}",
        status(inst)
    );
    signal(d.daemon.id() as i32, libc::SIGTERM);
    let _ = common::wait_timeout(d.daemon, Duration::from_secs(10));
}

/// `kill -9` of an attached run: the controller its compound --controller command
/// started ends too (the group's guard), instead of driving the plant on.
#[test]
fn a_killed_attach_takes_its_compound_controller_command_with_it() {
    let _beside = crate::common::beside_others();
    let (d, mut rec, _out, ctrl, shell) = compound_attach("compound-kill");
    let _reap = common::Reap(vec![ctrl]);
    rec.kill().unwrap();
    let _ = rec.wait();
    assert!(
        common::poll(Duration::from_secs(10), Duration::from_millis(50), || {
            common::exited(ctrl).then_some(())
        })
        .is_some(),
        "the controller (pid {ctrl}) runs on after its bench was killed"
    );
    // Nothing of the command runs on: not its shell, not the `sleep` it would run next.
    std::thread::sleep(Duration::from_secs(2));
    assert_nothing_left_of(shell);
    signal(d.daemon.id() as i32, libc::SIGTERM);
    let _ = common::wait_timeout(d.daemon, Duration::from_secs(10));
}

/// A daemon that hangs mid-recording (SIGSTOP: alive, holding its instance, but no plant
/// time comes any more): the controller stops on its stale frames, and the end of the
/// run, which waits for plant time, is closed after its bounded wait (exit 1, named)
/// instead of waiting for good.
#[test]
fn a_hung_daemon_does_not_hang_the_attached_run() {
    let _beside = crate::common::beside_others();
    let d = standing("daemon-stop");
    let (inst, dir, cfg) = (d.inst.as_str(), &d.dir, d.cfg.as_str());
    let out = dir.join("run");
    let rec = attach(
        inst,
        &out,
        Some(&controller_cmd(inst, cfg, "--duration 60")),
    );
    wait_driven(inst, "daemon-stop");
    let daemon = d.daemon.id() as i32;
    signal(daemon, libc::SIGSTOP);
    let o = common::wait_timeout(rec, Duration::from_secs(60));
    signal(daemon, libc::SIGCONT);
    let t = text(&o);
    assert_eq!(o.status.code(), Some(1), "{t}");
    assert!(
        String::from_utf8_lossy(&o.stderr).contains("for plant time that did not come"),
        "{t}"
    );
    assert!(common::recording(&out).controller.len() > 100, "{t}");
    signal(daemon, libc::SIGTERM);
    let _ = common::wait_timeout(d.daemon, Duration::from_secs(10));
}
