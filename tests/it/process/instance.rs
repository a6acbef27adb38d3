//! An instance name is owned: a second `msr-hil run` (or a stand-alone plant daemon or
//! controller) on an instance in use is refused at start with exit 2 and leaves the
//! running bench alone; the instance a bench killed with SIGKILL held is free for the next
//! bench once its children have ended.

use crate::common::*;
use std::path::Path;
use std::process::Child;
use std::time::Duration;

/// Starts a bench on `inst` (`extra`: mode, duration) and waits until both its children
/// run. Returns the bench and the children's pids (plant-daemon, controller).
fn start(inst: &str, out: &Path, extra: &[&str]) -> (Child, i32, i32) {
    let mut args = vec!["--instance", inst];
    args.extend_from_slice(extra);
    let mut bench = spawn_bench(out, &args);
    let id = bench.id();
    let up = poll(Duration::from_secs(60), Duration::from_millis(20), || {
        if let Ok(Some(st)) = bench.try_wait() {
            return Some(Err(st));
        }
        let plant = child_named(id, "plant-daemon")?;
        let ctrl = child_named(id, "controller")?;
        Some(Ok((plant, ctrl)))
    });
    match up {
        Some(Ok((p, c))) => (bench, p, c),
        Some(Err(st)) => {
            let o = bench.wait_with_output().unwrap();
            panic!("the bench ended before the test: {st:?}\n{}", text(&o));
        }
        None => panic!("the children never started"),
    }
}

/// A complete lockstep run of `seconds` at 2 kHz: the right number of cycles, one
/// controller's telemetry (sequence numbers 0, 1, 2, ...), nothing dropped.
fn assert_complete(out: &Path, seconds: u64) {
    let s = summary(out);
    let cycles = seconds * 2000 + 1;
    assert_eq!(s["cycles"], cycles, "{s}");
    assert_eq!(s["dropped_messages"], 0, "{s}");
    assert!(s["safe_stop"].is_null(), "{s}");
    let rec = recording(out);
    assert_eq!(rec.controller.len() as u64, cycles);
    assert!(
        rec.controller
            .iter()
            .enumerate()
            .all(|(i, t)| t.header.seq == i as u64),
        "the telemetry of more than one controller"
    );
}

#[test]
fn a_second_bench_plant_or_controller_on_a_running_instance_is_refused() {
    let _beside = crate::common::beside_others();
    let dir = temp_dir("inst-owned");
    let inst = instance("owned");
    let first_out = dir.join("first");
    // Lockstep, 40 s of plant time: several seconds of wall time, deterministic counts.
    // A watchdog of 5 s: on a loaded box a process can stall past the default 0.25 s,
    // and a tripped amplifier is not what this test is about.
    let cfg = dir.join("watchdog.toml");
    std::fs::write(&cfg, "[devices]\nwatchdog_timeout_s = 5.0\n").unwrap();
    let (mut first, _, _) = start(
        &inst,
        &first_out,
        &[
            "--mode",
            "lockstep",
            "--duration",
            "40",
            "--config",
            cfg.to_str().unwrap(),
        ],
    );
    let _reap = Reap(children_of(first.id()).into_iter().collect());

    let second_out = dir.join("second");
    let o = run_bench(
        &second_out,
        &["--mode", "lockstep", "--duration", "1", "--instance", &inst],
    );
    let t = text(&o);
    assert_eq!(o.status.code(), Some(2), "{t}");
    assert!(
        t.contains(&format!("bench instance {inst:?} is in use"))
            && t.contains(&format!("msr-hil run (pid {})", first.id()))
            && t.contains("--instance"),
        "{t}"
    );
    assert!(!t.contains("panicked"), "{t}");
    assert!(!second_out.exists(), "the refused bench made a run folder");

    for (prog, role) in [("plant-daemon", "plant"), ("controller", "controller")] {
        let o = run(
            prog,
            &["--no-rt", "--mode", "lockstep", "--instance", &inst],
        );
        let t = text(&o);
        assert_eq!(o.status.code(), Some(2), "{prog}: {t}");
        assert!(
            t.contains(&format!(
                "its {role} is held by msr-hil run (pid {})",
                first.id()
            )),
            "{prog}: {t}"
        );
    }
    assert!(
        first.try_wait().unwrap().is_none(),
        "the first bench ended before the others were refused: the test proves nothing"
    );

    // The first bench never saw them.
    let o = wait_timeout(first, Duration::from_secs(300));
    assert!(o.status.success(), "{}", text(&o));
    assert_complete(&first_out, 40);
}

#[test]
fn the_instance_of_a_bench_killed_with_sigkill_is_free_for_the_next_bench() {
    let _beside = crate::common::beside_others();
    let dir = temp_dir("inst-killed");
    let inst = instance("inst-killed");
    let (mut bench, plant, ctrl) = start(
        &inst,
        &dir.join("first"),
        &["--mode", "realtime", "--duration", "30"],
    );
    let _reap = Reap(vec![plant, ctrl]);
    std::thread::sleep(Duration::from_millis(500));
    bench.kill().unwrap(); // SIGKILL: the bench cleans nothing up
    bench.wait().unwrap();

    // At once: the children are still stopping (they got SIGTERM when the bench died).
    let out = dir.join("next");
    let o = run_bench(
        &out,
        &["--mode", "lockstep", "--duration", "1", "--instance", &inst],
    );
    assert!(o.status.success(), "{}", text(&o));
    assert_complete(&out, 1);
    assert!(exited(plant) && exited(ctrl));
}

/// The children of a killed bench hold its instance until they end: a new bench waits for
/// them, and when one does not end (here: stopped with SIGSTOP) it is refused, naming
/// them; once they are gone it starts.
#[test]
fn a_new_bench_waits_for_the_children_a_killed_bench_left() {
    let _beside = crate::common::beside_others();
    let dir = temp_dir("inst-orphans");
    let inst = instance("orphans");
    let (mut bench, plant, ctrl) = start(
        &inst,
        &dir.join("first"),
        &["--mode", "realtime", "--duration", "30"],
    );
    let _reap = Reap(vec![plant, ctrl]);
    // SAFETY: kill(2) on the plant daemon the test's bench started.
    unsafe { libc::kill(plant, libc::SIGSTOP) };
    bench.kill().unwrap();
    bench.wait().unwrap();

    let o = run_bench(
        &dir.join("refused"),
        &["--mode", "lockstep", "--duration", "1", "--instance", &inst],
    );
    let t = text(&o);
    assert_eq!(o.status.code(), Some(2), "{t}");
    assert!(
        t.contains(&format!(
            "processes left by msr-hil run (pid {})",
            bench.id()
        )) && t.contains("which is gone")
            && t.contains("fuser -v"),
        "{t}"
    );

    // Let it go on: it takes the SIGTERM it got when the bench died, and ends.
    // SAFETY: as above.
    unsafe { libc::kill(plant, libc::SIGCONT) };
    let out = dir.join("next");
    let o = run_bench(
        &out,
        &["--mode", "lockstep", "--duration", "1", "--instance", &inst],
    );
    assert!(o.status.success(), "{}", text(&o));
    assert_complete(&out, 1);
    assert!(exited(plant) && exited(ctrl));
}
