//! `msr-hil latency` end to end (short), and the closed loop in lockstep at 1, 5 and
//! 10 kHz. No timing in pass/fail: the measurements must exist and be consistent
//! (monotonic stamps, every cycle in the histograms, ordered percentiles, all keys).

use crate::common::*;
use serde_json::Value;
use std::time::{Duration, Instant};

fn ordered(p: &Value, what: &str) {
    let g = |k: &str| {
        p[k].as_u64()
            .unwrap_or_else(|| panic!("{what}.{k} missing: {p}"))
    };
    assert!(g("count") > 0, "{what}: no samples: {p}");
    assert!(
        g("min") <= g("p50")
            && g("p50") <= g("p99")
            && g("p99") <= g("p999")
            && g("p999") <= g("max"),
        "{what}: percentiles out of order: {p}"
    );
}

#[test]
fn latency_command_measures_bench_os_and_ipc() {
    let _beside = crate::common::beside_others();
    let dir = temp_dir("latency-cmd");
    let out = dir.join("lat");
    let o = run(
        "msr-hil",
        &[
            "latency",
            // Timing does not depend on the law; the PD baseline keeps this test about
            // the measurements (the adaptive law's safety rules are tested elsewhere).
            "--scenario",
            "pd-baseline",
            "--duration",
            "2",
            "--pings",
            "2000",
            "--out",
            out.to_str().unwrap(),
        ],
    );
    let t = text(&o);
    assert!(o.status.success(), "msr-hil latency failed:\n{t}");
    for row in [
        "wake lateness",
        "sensor to actuation",
        "cyclictest",
        "ping_pong_round_trip",
    ] {
        assert!(t.contains(row), "table lacks {row:?}:\n{t}");
    }
    let j = json_file(&out.join("latency.json"));
    for k in [
        "machine",
        "rate_hz",
        "duration_s",
        "warnings",
        "rt",
        "bench",
        "cyclictest",
        "ping_pong",
        "comparison",
        "failures",
    ] {
        assert!(!j[k].is_null(), "latency.json lacks {k}: {j}");
    }
    for k in ["nproc", "cpu_model", "kernel", "preempt_rt"] {
        assert!(!j["machine"][k].is_null(), "machine.{k} missing");
    }
    // The kernel's RT status is stated plainly when it is not PREEMPT_RT.
    if j["machine"]["preempt_rt"] == false {
        assert!(t.contains("NOT PREEMPT_RT"), "{t}");
    }
    let b = &j["bench"];
    for k in [
        "wake_lateness",
        "compute",
        "sample_age",
        "sensor_to_actuation",
        "command_ipc",
        "period_jitter",
    ] {
        ordered(&b[k], k);
    }
    // Ping-pong: every round trip counted, one-way legs no longer than the round trip.
    let pp = &j["ping_pong"];
    assert_eq!(pp["available"], true, "{pp}");
    assert_eq!(pp["count"], 2000);
    for k in ["round_trip", "sensor_one_way", "command_one_way"] {
        ordered(&pp[k], k);
        assert_eq!(pp[k]["count"], 2000);
    }
    assert!(pp["sensor_one_way"]["min"].as_u64() <= pp["round_trip"]["min"].as_u64());
    // cyclictest is part of the project's setup; when present it must have run.
    if std::process::Command::new("cyclictest")
        .arg("--help")
        .output()
        .is_ok()
    {
        assert_eq!(j["cyclictest"]["available"], true, "{}", j["cyclictest"]);
        ordered(&j["cyclictest"]["latency"], "cyclictest");
    } else {
        assert!(t.contains("cyclictest is not installed"), "{t}");
    }
    assert_eq!(j["comparison"].as_array().map(Vec::len), Some(4));
    // Sample age and sensor to actuation are compared with their floors, and the counts
    // behind them are given: every command sent, how many the plant shows acting.
    let metrics: Vec<&str> = j["comparison"]
        .as_array()
        .unwrap()
        .iter()
        .map(|r| r["metric"].as_str().unwrap())
        .collect();
    assert_eq!(
        metrics,
        [
            "wake_lateness",
            "sample_age",
            "sensor_to_actuation",
            "command_ipc"
        ]
    );
    let tc = &b["timing"];
    let (sent, applied) = (
        tc["commands_sent"].as_u64().unwrap(),
        tc["commands_applied"].as_u64().unwrap(),
    );
    assert!(applied > 0 && applied <= sent, "{tc}");
    assert_eq!(b["sensor_to_actuation"]["count"].as_u64(), Some(applied));
    assert!(t.contains("sensor to actuation from"), "{t}");
    // The loops' page faults after start-up: in the JSON and a row of the table.
    let pf = &b["page_faults"];
    let n = |who: &str, k: &str| {
        pf[who][k]
            .as_u64()
            .unwrap_or_else(|| panic!("latency.json bench.page_faults.{who}.{k}: {pf}"))
    };
    let row = format!(
        "page faults in the loops    controller {} minor / {} major, plant {} minor / {} major",
        n("controller", "minor"),
        n("controller", "major"),
        n("plant", "minor"),
        n("plant", "major")
    );
    assert!(t.contains(&row), "table lacks {row:?}:\n{t}");

    // The histograms count every recorded cycle, and the stamps are monotonic.
    let run = recording(&out.join("bench"));
    assert_eq!(
        b["wake_lateness"]["count"].as_u64(),
        Some(run.controller.len() as u64)
    );
    assert_eq!(
        b["compute"]["count"].as_u64(),
        Some(run.controller.len() as u64)
    );
    assert_eq!(b["cycles"].as_u64(), Some(run.controller.len() as u64));
    for w in run.controller.windows(2) {
        assert!(w[1].header.seq > w[0].header.seq);
        assert!(
            w[1].read_ns > w[0].read_ns,
            "controller reads not monotonic"
        );
        assert!(w[1].deadline_ns > w[0].deadline_ns);
    }
    for w in run.sensor.windows(2) {
        assert!(
            w[1].sample_ns >= w[0].sample_ns,
            "sample stamps not monotonic"
        );
    }
    for c in &run.controller {
        assert!(c.read_ns + c.compute_ns >= c.read_ns && c.header.stamp_ns >= c.read_ns);
    }
    for p in &run.plant {
        if p.command_seq != u64::MAX && p.command_applied_ns != 0 {
            // A command never acts before its sample, nor before it was sent. (Its pickup
            // stamp is the plant wake that drained it, which may precede the send.)
            assert!(p.command_applied_ns >= p.command_sample_ns);
            assert!(p.command_applied_ns >= p.command_sent_ns);
        }
    }
    let png = std::fs::read(out.join("latency.png")).expect("latency.png");
    assert_eq!(&png[1..4], b"PNG");

    // The columns are explained beside the table, the run gets a verdict (last), and the
    // box's readiness is given: a line on the console, a section of latency.md.
    let stdout = String::from_utf8_lossy(&o.stdout);
    for needle in [
        "  ×p50, ×p99: the bench's percentile divided by the reference's",
        "  command IPC (sent→pickup): from the controller's send to the plant taking the command off its queue",
        "box (msr-hil doctor): ",
    ] {
        assert!(stdout.contains(needle), "{needle:?} in:\n{stdout}");
    }
    let verdict = j["verdict"]["text"].as_str().expect("verdict.text");
    let overruns = b["overruns"].as_u64().unwrap();
    let rate = j["rate_hz"].as_f64().unwrap();
    if j["verdict"]["sustained"] == true {
        assert!(
            verdict.starts_with(&format!("verdict: this box SUSTAINED {rate} Hz")),
            "{verdict}"
        );
        assert_eq!(overruns, 0, "{verdict}");
    } else {
        assert!(
            verdict.starts_with(&format!("verdict: this box did NOT sustain {rate} Hz: ")),
            "{verdict}"
        );
        if overruns > 0 {
            assert!(
                verdict.contains(&format!("{overruns} deadline overruns")),
                "{verdict}"
            );
        }
    }
    assert!(stdout.contains(verdict), "{stdout}");
    let box_line = j["box_readiness"]["line"]
        .as_str()
        .expect("box_readiness.line");
    assert!(
        stdout.contains(&format!("box (msr-hil doctor): {box_line}")),
        "{stdout}"
    );
    if j["machine"]["preempt_rt"] == false {
        assert!(
            box_line.starts_with("not ready for hard real time"),
            "{box_line}"
        );
        assert_eq!(j["box_readiness"]["worst"], "bad");
    }
    let md = std::fs::read_to_string(out.join("latency.md")).expect("latency.md");
    assert!(
        md.starts_with("# Latency report\n\n**Verdict: this box "),
        "{md}"
    );
    for needle in [
        "```text\nbench (µs)",
        "What the columns and rows mean:",
        "- command IPC (sent→pickup): ",
        "## How ready this box is for real time (`msr-hil doctor`)",
        "| check | verdict | found | why it matters | fix |",
    ] {
        assert!(md.contains(needle), "{needle:?} in:\n{md}");
    }
}

fn lockstep_at(rate_hz: u32) {
    let t = 1.0 / rate_hz as f64;
    let config = format!(
        "[timing]\ncontrol_period_s = {t:e}\nplant_period_s = {:e}\n",
        t.min(0.25e-3)
    );
    let (_dir, out, o) = run_with(&format!("rate-{rate_hz}"), "lockstep", "1", &config);
    assert!(o.status.success(), "{rate_hz} Hz: {}", text(&o));
    let s = summary(&out);
    assert_eq!(s["control_rate_hz"].as_f64(), Some(rate_hz as f64));
    assert_eq!(s["safe_stop"], Value::Null, "{s}");
    assert_eq!(s["dropped_messages"], 0);
    // One cycle per control period, frame 0 to the end-of-run frame.
    assert_eq!(s["cycles"].as_u64(), Some(rate_hz as u64 + 1), "{s}");
    let contact = s["first_contact_s"].as_f64().expect("contact reached");
    assert!(contact > 0.0 && contact < 1.0, "{s}");
    let rate = s["achieved_control_rate_hz"].as_f64().unwrap();
    assert!((rate - rate_hz as f64).abs() < 1e-6 * rate_hz as f64, "{s}");
}

#[test]
fn lockstep_closed_loop_at_1_khz() {
    let _beside = crate::common::beside_others();
    lockstep_at(1_000);
}

#[test]
fn lockstep_closed_loop_at_5_khz() {
    let _beside = crate::common::beside_others();
    lockstep_at(5_000);
}

#[test]
fn lockstep_closed_loop_at_10_khz() {
    let _beside = crate::common::beside_others();
    lockstep_at(10_000);
}

/// The long options `msr-hil <cmd> --help` defines (its option lines, not its prose).
fn defined_flags(cmd: &str) -> Vec<String> {
    let o = run("msr-hil", &[cmd, "--help"]);
    assert!(o.status.success(), "{}", text(&o));
    String::from_utf8_lossy(&o.stdout)
        .lines()
        .map(str::trim_start)
        .filter(|l| l.starts_with('-'))
        .flat_map(|l| {
            l.split_whitespace()
                .take_while(|w| w.starts_with('-'))
                .map(|w| w.trim_end_matches(',').to_string())
                .collect::<Vec<_>>()
        })
        .filter(|w| w.starts_with("--"))
        .collect()
}

/// The `--flags` a message names.
fn named_flags(message: &str) -> Vec<String> {
    message
        .split(|c: char| !(c.is_ascii_alphanumeric() || c == '-'))
        .filter(|w| w.starts_with("--") && w.len() > 2)
        .map(str::to_string)
        .collect()
}

/// A short `msr-hil latency` (about 3 s, cyclictest's second included).
const SHORT_LATENCY: [&str; 7] = [
    "latency",
    "--scenario",
    "pd-baseline",
    "--duration",
    "0.3",
    "--pings",
    "200",
];

/// `msr-hil latency` on its automatic folder, twice, in a second whose name is taken:
/// like `msr-hil run`, each gets its own `-N` folder and the earlier ones are left alone.
/// The taken names are made beforehand for every second the test can take.
#[test]
fn latency_folders_of_the_same_second_get_their_own_names() {
    let _beside = crate::common::beside_others();
    let dir = temp_dir("latency-auto-names");
    let runs = dir.join("runs");
    take_folder_names(&runs, "latency", "bench/run.mcap", "earlier run");
    let mut folders = Vec::new();
    for _ in 0..2 {
        let o = run_in(&dir, "msr-hil", &SHORT_LATENCY);
        let t = text(&o);
        // 1: the bench run went wrong on this noisy box, its files still written; 2
        // (refused, e.g. a taken folder) is what this test is about.
        assert!(matches!(o.status.code(), Some(0 | 1)), "{t}");
        let folder = suffixed_folder(&o, "latency: output folder ");
        assert!(dir.join(&folder).join("latency.json").is_file(), "{t}");
        folders.push(folder);
    }
    assert_ne!(folders[0], folders[1]);
    assert_taken_folders_kept(
        &runs,
        "latency",
        "bench/run.mcap",
        "earlier run",
        "latency.json",
    );
}

/// `--out` on a folder that holds an earlier measurement is refused (exit 2), naming the
/// folder and only flags `msr-hil latency` has, and nothing is written; `--force` writes
/// over it.
#[test]
fn latency_out_on_a_folder_with_files_is_refused_naming_real_flags() {
    let _beside = crate::common::beside_others();
    let dir = temp_dir("latency-out-exists");
    let out = dir.join("lat");
    std::fs::create_dir_all(out.join("bench")).unwrap();
    std::fs::write(out.join("bench").join("run.mcap"), "earlier run").unwrap();
    std::fs::write(out.join("latency.json"), "{}").unwrap();
    let args = |force: bool| {
        let mut a = SHORT_LATENCY.to_vec();
        a.extend(["--out", out.to_str().unwrap()]);
        if force {
            a.push("--force");
        }
        a
    };
    let o = run("msr-hil", &args(false));
    let t = text(&o);
    assert_eq!(o.status.code(), Some(2), "{t}");
    let err = String::from_utf8_lossy(&o.stderr);
    assert!(err.contains(out.to_str().unwrap()), "{t}");
    let defined = defined_flags("latency");
    let named = named_flags(&err);
    assert!(named.iter().any(|f| f == "--force"), "{t}");
    for f in &named {
        assert!(
            defined.contains(f),
            "the message names {f}, which `msr-hil latency` does not have ({defined:?}): {t}"
        );
    }
    assert_eq!(
        std::fs::read_to_string(out.join("latency.json")).unwrap(),
        "{}"
    );
    assert_eq!(
        std::fs::read_to_string(out.join("bench").join("run.mcap")).unwrap(),
        "earlier run"
    );
    assert!(
        !out.join("ping-pong-peer.log").exists(),
        "nothing was written"
    );
    // --force writes over it.
    let o = run("msr-hil", &args(true));
    assert!(matches!(o.status.code(), Some(0 | 1)), "{}", text(&o));
    assert!(json_file(&out.join("latency.json"))["rate_hz"].is_number());
    assert!(!recording(&out.join("bench")).controller.is_empty());
}

/// `--sweep` with `--rate` is refused (exit 2) before anything runs, naming both flags
/// and what is allowed, instead of sweeping its own rates and ignoring `--rate`.
#[test]
fn latency_sweep_refuses_a_rate() {
    let _beside = crate::common::beside_others();
    let dir = temp_dir("latency-sweep-rate");
    let out = dir.join("lat");
    let o = run(
        "msr-hil",
        &[
            "latency",
            "--sweep",
            "--rate",
            "5000",
            "--duration",
            "0.3",
            "--out",
            out.to_str().unwrap(),
        ],
    );
    let t = text(&o);
    assert_eq!(o.status.code(), Some(2), "{t}");
    let err = String::from_utf8_lossy(&o.stderr);
    assert!(
        err.contains("--sweep") && err.contains("--rate") && err.contains("5000"),
        "{t}"
    );
    let defined = defined_flags("latency");
    for f in named_flags(&err) {
        assert!(defined.contains(&f), "the message names {f}: {t}");
    }
    assert!(!out.exists(), "a refused command leaves no folder: {t}");
}

/// Starts `msr-hil latency` (PD baseline, `duration` s per phase, a short ping-pong) into
/// `out`, its output captured.
fn spawn_latency(out: &std::path::Path, duration: &str) -> std::process::Child {
    spawn(
        "msr-hil",
        &[
            "latency",
            "--scenario",
            "pd-baseline",
            "--duration",
            duration,
            "--pings",
            "500",
            "--out",
            out.to_str().unwrap(),
        ],
    )
}

/// Waits until `latency` runs a child named `name` (for a second already); its pid.
fn child_running(latency: &mut std::process::Child, name: &str) -> i32 {
    let id = latency.id();
    let found = poll(Duration::from_secs(120), Duration::from_millis(20), || {
        if let Ok(Some(st)) = latency.try_wait() {
            panic!("msr-hil latency ended ({st:?}) before it ran {name}");
        }
        child_named(id, name)
    })
    .unwrap_or_else(|| panic!("msr-hil latency never ran {name}: {:?}", children_of(id)));
    std::thread::sleep(Duration::from_secs(1));
    found
}

/// Ctrl-C while cyclictest runs: cyclictest is stopped, nothing after it runs, and the
/// command ends non-zero with a report that says the OS reference was not measured, not
/// with a complete-looking one.
#[test]
#[cfg_attr(
    not(msr_cyclictest),
    ignore = "needs cyclictest (apt-get install rt-tests)"
)]
fn ctrl_c_during_cyclictest_stops_it_and_the_command() {
    let _beside = crate::common::beside_others();
    let dir = temp_dir("latency-int-cyc");
    let out = dir.join("lat");
    let mut latency = spawn_latency(&out, "6");
    let cyc = child_running(&mut latency, "cyclictest");
    let _reap = Reap(vec![cyc]);
    let sent = Instant::now();
    assert!(signal(latency.id() as i32, libc::SIGINT));
    let o = wait_timeout(latency, Duration::from_secs(60));
    let t = text(&o);
    println!(
        "msr-hil latency ended {:.2} s after Ctrl-C during cyclictest",
        sent.elapsed().as_secs_f64()
    );
    assert_eq!(o.status.code(), Some(1), "{t}");
    assert!(exited(cyc), "cyclictest runs on after its command ended");
    assert!(t.contains("interrupted"), "{t}");
    assert!(
        !t.contains("iceoryx2 ping-pong, "),
        "nothing runs after Ctrl-C: {t}"
    );
    let j = json_file(&out.join("latency.json"));
    assert_eq!(j["cyclictest"]["available"], false, "{j}");
    assert!(
        j["cyclictest"]["error"]
            .as_str()
            .unwrap_or("")
            .contains("interrupted"),
        "{j}"
    );
    assert_eq!(j["ping_pong"]["available"], false, "{j}");
    assert!(
        j["failures"].as_array().is_some_and(|f| f
            .iter()
            .any(|f| f.as_str().unwrap_or("").contains("interrupted"))),
        "{j}"
    );
}

/// SIGTERM during the bench phase stops the whole command (exit 1): cyclictest and the
/// ping-pong never start.
#[test]
fn sigterm_during_the_bench_phase_stops_the_whole_command() {
    let _beside = crate::common::beside_others();
    let dir = temp_dir("latency-term-bench");
    let out = dir.join("lat");
    let mut latency = spawn_latency(&out, "30");
    let ctrl = child_running(&mut latency, "controller");
    let _reap = Reap(vec![ctrl]);
    let sent = Instant::now();
    assert!(signal(latency.id() as i32, libc::SIGTERM));
    let o = wait_timeout(latency, Duration::from_secs(25));
    let t = text(&o);
    println!(
        "msr-hil latency ended {:.2} s after SIGTERM in the bench phase",
        sent.elapsed().as_secs_f64()
    );
    assert_eq!(o.status.code(), Some(1), "{t}");
    assert!(
        !t.contains("latency: cyclictest "),
        "cyclictest did not start: {t}"
    );
    assert!(
        !t.contains("iceoryx2 ping-pong, "),
        "the ping-pong did not start: {t}"
    );
    let j = json_file(&out.join("latency.json"));
    for k in ["cyclictest", "ping_pong"] {
        assert_eq!(j[k]["available"], false, "{k}: {j}");
        assert!(
            j[k]["error"].as_str().unwrap_or("").contains("interrupted"),
            "{k}: {j}"
        );
    }
}

/// `kill -9` of `msr-hil latency` while cyclictest runs: cyclictest goes with it
/// (PR_SET_PDEATHSIG) instead of running on to its end, orphaned.
#[test]
#[cfg_attr(
    not(msr_cyclictest),
    ignore = "needs cyclictest (apt-get install rt-tests)"
)]
fn a_killed_latency_command_takes_cyclictest_with_it() {
    let _beside = crate::common::beside_others();
    let dir = temp_dir("latency-kill-cyc");
    let out = dir.join("lat");
    let mut latency = spawn_latency(&out, "12");
    let cyc = child_running(&mut latency, "cyclictest");
    let _reap = Reap(vec![cyc]);
    assert!(signal(latency.id() as i32, libc::SIGKILL));
    let _ = latency.wait();
    let killed = Instant::now();
    assert!(
        poll(Duration::from_secs(5), Duration::from_millis(20), || {
            exited(cyc).then_some(())
        })
        .is_some(),
        "cyclictest (pid {cyc}) still runs 5 s after its command was killed"
    );
    println!(
        "cyclictest ended {:.0} ms after msr-hil latency was killed",
        killed.elapsed().as_secs_f64() * 1e3
    );
}
