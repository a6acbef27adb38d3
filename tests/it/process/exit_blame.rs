//! Whose doing a run's end was, as `msr-hil run` says it: a controller stopped with
//! SIGSTOP, which the bench has to kill, is said to be killed by the bench (not to have
//! ended early), alone (the loopback bridges it then stops end as asked); a Ctrl-C that
//! comes before the children handle it is said to be the interrupt (not a child killed by
//! SIGINT), and ends every child at once.

use crate::common::*;
use std::os::unix::process::CommandExt;
use std::path::Path;
use std::time::{Duration, Instant};

/// A 3 s realtime run (`extra` options added) whose controller is SIGSTOPped 1 s into
/// its loop and never continued: the plant runs to its end (its watchdog trips), and the
/// bench must then kill the controller. Returns the output.
fn run_with_a_stopped_controller(test: &str, out: &Path, extra: &[&str]) -> std::process::Output {
    let inst = instance(test);
    let mut args = vec!["--mode", "realtime", "--duration", "3", "--instance", &inst];
    args.extend(extra);
    let bench = spawn_bench(out, &args);
    let ctrl = poll(Duration::from_secs(60), Duration::from_millis(20), || {
        child_named(bench.id(), "controller")
            .filter(|_| child_named(bench.id(), "plant-daemon").is_some())
    })
    .expect("the controller never started");
    let _reap = Reap(vec![ctrl]);
    // Its loop running (the recording has its first chunk), then a second of it.
    poll(Duration::from_secs(60), Duration::from_millis(20), || {
        out.join("run.mcap").is_file().then_some(())
    })
    .expect("no recording");
    std::thread::sleep(Duration::from_secs(1));
    assert!(
        signal(ctrl, libc::SIGSTOP),
        "the controller ended before its SIGSTOP"
    );
    wait_timeout(bench, Duration::from_secs(120))
}

/// What a run whose controller was stopped says: exit 1, the bench killed the stopped
/// controller, and no child is said to have ended early or to have been killed otherwise.
fn assert_the_bench_killed_the_stopped_controller(o: &std::process::Output) {
    let t = text(o);
    assert_eq!(o.status.code(), Some(1), "{t}");
    assert!(
        t.contains("the bench killed controller (SIGKILL): asked to end ")
            && t.contains("(it was stopped: SIGSTOP)"),
        "{t}"
    );
    assert!(!t.contains("ended early"), "{t}");
    assert!(!t.contains("killed by signal"), "{t}");
    assert_eq!(
        t.matches("the bench killed").count(),
        1,
        "only the stopped controller had to be killed: {t}"
    );
}

#[test]
fn a_stopped_controller_is_said_to_be_killed_by_the_bench() {
    let _beside = crate::common::beside_others();
    let tmp = temp_dir("blame-stop");
    let out = tmp.join("run");
    let o = run_with_a_stopped_controller("blame-stop", &out, &[]);
    assert_the_bench_killed_the_stopped_controller(&o);
    let s = summary(&out);
    assert_eq!(s["amp_fault"], "watchdog", "{s}");
}

/// With a loopback remote controller the bench also stops both bridges once the run is
/// over; they end as asked, and are not said to be killed: the stopped controller is the
/// one it killed, and its link was not lost.
#[test]
fn a_stopped_loopback_controller_is_the_only_one_said_to_be_killed() {
    let _beside = crate::common::beside_others();
    let tmp = temp_dir("blame-loop");
    let out = tmp.join("run");
    let o = run_with_a_stopped_controller("blame-loop", &out, &["--remote-controller", "loopback"]);
    assert_the_bench_killed_the_stopped_controller(&o);
    let t = text(&o);
    assert!(!t.contains("the link to it was lost"), "{t}");
    for l in t.lines().filter(|l| l.contains("bridge")) {
        assert!(!l.contains("killed") && !l.contains("early"), "{l}\n{t}");
    }
}

/// Ctrl-C (SIGINT to the process group, as a terminal sends it) 10 ms after the plant
/// daemon was started, before it handles the signal: the run is said to be interrupted,
/// no child to have ended early or to have been killed by SIGINT, and the bench asks every
/// child to end at once (no child is left to be stopped 2 s later).
#[test]
fn an_early_ctrl_c_is_said_to_be_the_interrupt() {
    let _beside = crate::common::beside_others();
    let tmp = temp_dir("blame-int");
    let out = tmp.join("run");
    let inst = instance("blame-int");
    let mut c = bench_command(
        &bin("msr-hil"),
        &out,
        &[
            "--mode",
            "realtime",
            "--duration",
            "30",
            "--instance",
            &inst,
        ],
    );
    c.stdout(std::process::Stdio::piped())
        .stderr(std::process::Stdio::piped())
        .process_group(0);
    let bench = c.spawn().expect("cannot start msr-hil");
    let pid = bench.id();
    let plant = poll(Duration::from_secs(60), Duration::from_millis(1), || {
        child_named(pid, "plant-daemon")
    })
    .expect("the plant daemon never started");
    let _reap = Reap(vec![plant]);
    std::thread::sleep(Duration::from_millis(10));
    let sent = Instant::now();
    // SAFETY: kill(2) on the process group of the child this test started.
    unsafe { libc::kill(-(pid as i32), libc::SIGINT) };
    let o = wait_timeout(bench, Duration::from_secs(60));
    println!(
        "the bench ended {:.0} ms after Ctrl-C",
        sent.elapsed().as_secs_f64() * 1e3
    );
    let t = text(&o);
    assert_eq!(o.status.code(), Some(1), "{t}");
    assert!(t.contains("interrupted by Ctrl-C"), "{t}");
    assert!(!t.contains("killed by signal"), "{t}");
    assert!(!t.contains("ended early"), "{t}");
    let rec = recording(&out);
    let kinds: Vec<&str> = rec
        .events
        .iter()
        .filter(|e| e["source"] == "bench")
        .filter_map(|e| e["kind"].as_str())
        .collect();
    assert!(kinds.contains(&"interrupt"), "{kinds:?}");
    assert!(
        !kinds.contains(&"stopping-child"),
        "a child was left to be stopped after the run's end: {kinds:?}"
    );
}
