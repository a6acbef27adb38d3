//! `msr-hil run` and signals: Ctrl-C (SIGINT) of the bench is reported as what the
//! controller did (an interrupted safe stop).

mod common;

use common::*;
use std::path::Path;
use std::process::Child;
use std::time::{Duration, Instant};

/// The child pids of `pid` (its main thread's children: the bench spawns from there).
fn children_of(pid: u32) -> Vec<i32> {
    std::fs::read_to_string(format!("/proc/{pid}/task/{pid}/children"))
        .unwrap_or_default()
        .split_whitespace()
        .filter_map(|p| p.parse().ok())
        .collect()
}

/// The executable name of `pid` (`/proc/<pid>/comm`), if it still runs.
fn comm(pid: i32) -> Option<String> {
    std::fs::read_to_string(format!("/proc/{pid}/comm"))
        .ok()
        .map(|s| s.trim().to_string())
}

/// Starts a 30 s realtime run and waits until its recording exists and both children
/// run (and have had a second to get going). Returns the bench and the children's pids
/// (plant-daemon, controller).
fn start_bench(test: &str, out: &Path) -> (Child, i32, i32) {
    let inst = instance(test);
    let mut bench = spawn(
        "msr-hil",
        &[
            "run",
            "--mode",
            "realtime",
            "--duration",
            "30",
            "--no-rt",
            "--quiet",
            "--instance",
            &inst,
            "--out",
            out.to_str().unwrap(),
        ],
    );
    let t0 = Instant::now();
    loop {
        if let Ok(Some(st)) = bench.try_wait() {
            let o = bench.wait_with_output().unwrap();
            panic!("the bench ended before the test: {st:?}\n{}", text(&o));
        }
        let kids = children_of(bench.id());
        let plant = kids
            .iter()
            .copied()
            .find(|&p| comm(p).as_deref() == Some("plant-daemon"));
        let ctrl = kids
            .iter()
            .copied()
            .find(|&p| comm(p).as_deref() == Some("controller"));
        if let (Some(p), Some(c)) = (plant, ctrl)
            && out.join("run.mcap").is_file()
        {
            // Both are up; let the loop run for a while.
            std::thread::sleep(Duration::from_millis(1500));
            return (bench, p, c);
        }
        assert!(
            t0.elapsed() < Duration::from_secs(60),
            "the children never started (children of the bench: {kids:?})"
        );
        std::thread::sleep(Duration::from_millis(50));
    }
}

fn summary(dir: &Path) -> serde_json::Value {
    let text = std::fs::read_to_string(dir.join("summary.json")).expect("summary.json");
    serde_json::from_str(&text).expect("summary.json is JSON")
}

/// Ctrl-C: the controller safe-stops (interrupted); the console, summary.json and
/// report.md say so instead of "safe stop: none" and "running".
#[test]
fn ctrl_c_is_reported_as_the_controllers_interrupted_safe_stop() {
    let dir = temp_dir("sig-int");
    let out = dir.join("run");
    let (bench, _plant, _ctrl) = start_bench("sigint", &out);
    // SAFETY: kill(2) on the child we started.
    unsafe { libc::kill(bench.id() as i32, libc::SIGINT) };
    let o = wait_timeout(bench, Duration::from_secs(60));
    let t = text(&o);
    assert_eq!(o.status.code(), Some(1), "{t}");
    let log = std::fs::read_to_string(out.join("controller.log")).unwrap_or_default();
    assert!(log.contains("SAFE STOP"), "{log}");
    let stdout = String::from_utf8_lossy(&o.stdout);
    assert!(stdout.contains("safe stop: interrupted"), "{t}");
    assert!(!stdout.contains("safe stop: none"), "{t}");
    let s = summary(&out);
    assert_eq!(s["final_status"], "interrupted", "{s}");
    assert_eq!(s["safe_stop"], "interrupted", "{s}");
    let report = std::fs::read_to_string(out.join("report.md")).unwrap();
    assert!(
        report.contains("| final controller status | interrupted |"),
        "{report}"
    );
    assert!(report.contains("| safe stop | interrupted |"), "{report}");
}
