//! What a run folder says about its recording is true at every instant a `kill -9` can
//! come: a lockstep run is SIGKILLed at each point of its end (the loop, the drain, the
//! summary, the report, the figures, the file's end, the publishing of each file), chosen
//! with the test-only pause hook (`MSR_HIL_TEST_PAUSE_AT`, `src/pause_hook.rs`), and
//! whatever summary.json, report.md and figures/ the folder then holds must be what
//! `msr-hil report` computes from its run.mcap alone: a finished file counting the same
//! messages.

use crate::common::*;
use std::io::{BufRead, BufReader};
use std::path::Path;
use std::sync::mpsc;
use std::time::{Duration, Instant};

/// The points of a run's end, in order (see `msr_hil::pause_hook`).
const POINTS: [&str; 12] = [
    "process spawn",
    "processes run",
    "recorder drain",
    "summary",
    "summary and report files",
    "figures",
    msr_hil::pause_hook::FILE_END,
    "file finish",
    "check file",
    msr_hil::pause_hook::PUBLISHED_FIGURES,
    msr_hil::pause_hook::PUBLISHED_REPORT,
    "publish",
];

/// The files of a run folder that describe its recording.
const CLAIMS: [&str; 3] = ["summary.json", "report.md", "figures"];

/// Starts a lockstep run into `out` that pauses at `point`, waits until it says so, and
/// kills it with SIGKILL; at [`msr_hil::pause_hook::FILE_END`] (the writer thread pauses,
/// the main thread runs on) it first gives the main thread up to 10 s to write whatever it
/// writes without the finished file. Returns what the bench printed.
fn kill_at(point: &str, out: &Path, extra: &[&str]) -> String {
    let mut args = vec!["--mode", "lockstep", "--duration", "4"];
    args.extend(extra);
    let mut c = bench_command(&bin("msr-hil"), out, &args);
    c.env(msr_hil::pause_hook::ENV, point)
        .stdout(std::process::Stdio::null())
        .stderr(std::process::Stdio::piped());
    let mut bench = c.spawn().expect("cannot start msr-hil");
    let _reap = Reap(vec![bench.id() as i32]);
    let stderr = bench.stderr.take().expect("piped");
    let (tx, rx) = mpsc::channel();
    std::thread::spawn(move || {
        for line in BufReader::new(stderr).lines().map_while(Result::ok) {
            let _ = tx.send(line);
        }
    });
    let mut said = String::new();
    let deadline = Instant::now() + Duration::from_secs(120);
    let paused = format!("{}{point}", msr_hil::pause_hook::PAUSED);
    loop {
        match rx.recv_timeout(Duration::from_millis(100)) {
            Ok(line) => {
                said += &line;
                said.push('\n');
                if line == paused {
                    break;
                }
            }
            Err(mpsc::RecvTimeoutError::Timeout) => {}
            Err(mpsc::RecvTimeoutError::Disconnected) => {
                let _ = bench.wait();
                panic!("the bench ended without pausing at {point:?}:\n{said}");
            }
        }
        assert!(
            Instant::now() < deadline,
            "the bench did not pause at {point:?} within 120 s:\n{said}"
        );
    }
    if point == msr_hil::pause_hook::FILE_END {
        let _ = poll(Duration::from_secs(10), Duration::from_millis(50), || {
            CLAIMS.iter().all(|f| out.join(f).exists()).then_some(())
        });
    }
    let children = children_of(bench.id());
    // SAFETY: kill(2) on the child this test started.
    unsafe { libc::kill(bench.id() as i32, libc::SIGKILL) };
    let _ = bench.wait();
    // Its children get SIGTERM from the kernel; let them go before the folder is read.
    let _ = poll(Duration::from_secs(10), Duration::from_millis(20), || {
        children.iter().all(|&p| exited(p)).then_some(())
    });
    said
}

/// The claims `out` holds, each checked against what `msr-hil report` computes from
/// `out/run.mcap` into `check` (an error per claim that is not true).
fn false_claims(out: &Path, check: &Path) -> Vec<String> {
    let held: Vec<&str> = CLAIMS
        .iter()
        .copied()
        .filter(|f| out.join(f).exists())
        .collect();
    if held.is_empty() {
        return Vec::new();
    }
    let mcap = out.join("run.mcap");
    let o = run(
        "msr-hil",
        &[
            "report",
            mcap.to_str().unwrap(),
            "--out",
            check.to_str().unwrap(),
        ],
    );
    if !o.status.success() {
        return vec![format!(
            "the folder holds {} but its run.mcap is not a finished recording (`msr-hil \
             report` fails: {})",
            held.join(", "),
            text(&o).trim()
        )];
    }
    let mut wrong = Vec::new();
    for f in held {
        let (a, b) = (out.join(f), check.join(f));
        let same = match f {
            "summary.json" => json_file(&a) == json_file(&b),
            "report.md" => std::fs::read(&a).ok() == std::fs::read(&b).ok(),
            _ => {
                let names = |d: &Path| {
                    let mut v: Vec<_> = std::fs::read_dir(d)
                        .map(|r| r.flatten().map(|e| e.file_name()).collect())
                        .unwrap_or_default();
                    v.sort();
                    v
                };
                let (na, nb) = (names(&a), names(&b));
                na == nb
                    && na
                        .iter()
                        .all(|n| std::fs::read(a.join(n)).ok() == std::fs::read(b.join(n)).ok())
            }
        };
        if !same {
            wrong.push(format!(
                "{f} differs from what run.mcap holds (`msr-hil report`: {})",
                b.display()
            ));
        }
    }
    wrong
}

/// SIGKILL at every point of a lockstep run's end: the folder never holds a summary,
/// report or figure that its run.mcap does not bear out (a finished file, the same
/// figures), and once the run is past publishing it holds all three.
#[test]
fn a_run_killed_at_any_point_of_its_end_claims_nothing_its_recording_lacks() {
    let _beside = crate::common::beside_others();
    let dir = temp_dir("truth-kill");
    let mut failures = Vec::new();
    for (i, point) in POINTS.iter().enumerate() {
        let out = dir.join(format!("run-{i}"));
        let said = kill_at(point, &out, &[]);
        let wrong = false_claims(&out, &dir.join(format!("check-{i}")));
        let held: Vec<&str> = CLAIMS
            .iter()
            .copied()
            .filter(|f| out.join(f).exists())
            .collect();
        println!("killed at {point:?}: the folder holds {held:?}");
        for w in wrong {
            failures.push(format!("killed at {point:?}: {w}\n{said}"));
        }
        // Past publishing, every claim is there.
        if *point == "publish" && held.len() != CLAIMS.len() {
            failures.push(format!(
                "killed at {point:?}, after publishing: the folder holds only {held:?}"
            ));
        }
    }
    assert!(failures.is_empty(), "{}", failures.join("\n\n"));
}

/// `--force` over an earlier run's folder: the earlier run's summary, report, figures and
/// timings are gone before the new run records, so a new run killed during its loop does
/// not leave them beside its own, unfinished recording.
#[test]
fn a_forced_run_killed_in_its_loop_leaves_no_claim_of_the_run_it_replaced() {
    let _beside = crate::common::beside_others();
    let dir = temp_dir("truth-force");
    let out = dir.join("run");
    let o = run_bench(&out, &["--mode", "lockstep", "--duration", "1"]);
    assert!(o.status.success(), "{}", text(&o));
    assert!(CLAIMS.iter().all(|f| out.join(f).exists()));
    let said = kill_at("process spawn", &out, &["--force"]);
    let wrong = false_claims(&out, &dir.join("check"));
    assert!(wrong.is_empty(), "{}\n{said}", wrong.join("\n"));
    for f in CLAIMS.iter().chain(&["timings.json"]) {
        assert!(
            !out.join(f).exists(),
            "{f} of the replaced run is still there"
        );
    }
}
