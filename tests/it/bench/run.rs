//! `msr-hil run` end to end: the built-in scenarios in lockstep, the recorded file, the
//! report regenerated from it, a child killed mid-run, and a bad scenario file.

use crate::common::*;
use std::path::Path;
use std::time::Duration;

fn f(v: &serde_json::Value, key: &str) -> f64 {
    v[key]
        .as_f64()
        .unwrap_or_else(|| panic!("summary key {key} missing or not a number: {v}"))
}

fn run_lockstep(test: &str, scenario: &str) -> (TempDir, std::path::PathBuf, std::process::Output) {
    let dir = temp_dir(test);
    let out = dir.join("run");
    let o = run_bench(&out, &["--scenario", scenario, "--mode", "lockstep"]);
    (dir, out, o)
}

#[test]
fn paper_lockstep_converges_records_everything_and_reports_reproducibly() {
    let _beside = crate::common::beside_others();
    let (_dir, out, o) = run_lockstep("bench-paper", "paper");
    assert!(o.status.success(), "msr-hil run failed:\n{}", text(&o));
    let s = summary(&out);
    for k in msr_hil::analysis::summary::REQUIRED_KEYS {
        assert!(s.get(k).is_some(), "summary.json lacks `{k}`: {s}");
    }
    for k in ["wake_lateness", "compute", "sensor_to_command"] {
        for p in ["p50", "p99", "p999", "max"] {
            assert!(
                s["latency_ns"][k][p].is_number(),
                "latency_ns.{k}.{p} missing: {s}"
            );
        }
    }
    assert_eq!(s["scenario"], "paper");
    assert_eq!(s["mode"], "lockstep");
    assert_eq!(s["controller"], "adaptive");
    assert_eq!(
        s["cycles"].as_u64(),
        Some(20_001),
        "frames k = 0..=20000, the last one being the end-of-run frame"
    );
    assert!(s["safe_stop"].is_null(), "{s}");
    assert_eq!(s["dropped_messages"].as_u64(), Some(0), "{s}");
    assert!(s["first_contact_s"].is_number());
    assert_eq!(f(&s, "contact_fraction_last_2s"), 1.0);
    assert!(f(&s, "em_peak_m") < 20e-6, "{s}");
    assert!(f(&s, "er1_peak_m") < 20e-6, "{s}");
    assert!(f(&s, "er2_peak_m") < 50e-6, "{s}");
    assert!(
        (f(&s, "theta_dk_final") - 0.005).abs() / 0.005 < 0.05,
        "{s}"
    );
    let applied = s["torque_applied_peak_nm"].as_array().unwrap();
    assert!(
        applied[0].as_f64().unwrap() <= 60.0 + 1e-9 && applied[1].as_f64().unwrap() <= 15.0 + 1e-9,
        "{s}"
    );

    // Every cycle is in the file.
    let rec = recording(&out);
    assert_eq!(rec.controller.len(), 20_001);
    assert_eq!(rec.plant.len(), 20_001);
    assert_eq!(rec.sensor.len(), 20_001);
    assert!(rec.command.len() >= 20_001);
    assert_eq!(rec.dropped_messages(), 0);
    assert!(rec.scenario.is_some());
    assert!(
        rec.events.iter().any(|e| e["kind"] == "start"),
        "start events recorded"
    );

    // Figures exist.
    for fig in [
        "fig04_errors.png",
        "fig08_xrd1_xr1_xm_force.png",
        "fig09_theta_dk.png",
        "latency_histogram.png",
    ] {
        let p = out.join("figures").join(fig);
        let bytes = std::fs::read(&p).unwrap_or_else(|e| panic!("{}: {e}", p.display()));
        assert!(
            bytes.starts_with(b"\x89PNG") && bytes.len() > 5_000,
            "{} is not a real PNG",
            p.display()
        );
    }
    // The paper's |er1| beside this run's, in the row's one unit.
    let report = std::fs::read_to_string(out.join("report.md")).unwrap();
    assert!(
        report.contains("212.00 µm") || report.contains("0.212 mm"),
        "{report}"
    );

    // `msr-hil report` on the MCAP alone reproduces the summary.
    let again = out.parent().unwrap().join("again");
    let o = run(
        "msr-hil",
        &[
            "report",
            out.join("run.mcap").to_str().unwrap(),
            "--out",
            again.to_str().unwrap(),
        ],
    );
    assert!(o.status.success(), "{}", text(&o));
    assert_eq!(
        summary(&again),
        s,
        "report from run.mcap differs from the run's summary"
    );
}

#[test]
fn pd_baseline_leaves_a_millimetre_bias() {
    let _beside = crate::common::beside_others();
    let (_dir, out, o) = run_lockstep("bench-pd", "pd-baseline");
    assert!(o.status.success(), "{}", text(&o));
    let s = summary(&out);
    assert_eq!(s["controller"], "pd");
    assert!(f(&s, "em_peak_m") > 0.5e-3, "{s}");
}

#[test]
fn bad_scenario_file_is_refused_with_the_field_named() {
    let _beside = crate::common::beside_others();
    let dir = temp_dir("bench-bad");
    let p = dir.join("bad.toml");
    std::fs::write(&p, "[controller.gains]\nk2 = -3.0\n").unwrap();
    let o = run(
        "msr-hil",
        &[
            "run",
            "--scenario",
            p.to_str().unwrap(),
            "--mode",
            "lockstep",
            "--quiet",
        ],
    );
    assert_eq!(o.status.code(), Some(2), "{}", text(&o));
    let t = text(&o);
    assert!(
        t.contains("controller.gains.k2") && t.contains("allowed"),
        "{t}"
    );
    assert!(!t.contains("panicked"), "{t}");
    std::fs::write(&p, "[plant]\nspring = 3.0\n").unwrap();
    let o = run(
        "msr-hil",
        &["run", "--scenario", p.to_str().unwrap(), "--quiet"],
    );
    assert_eq!(o.status.code(), Some(2));
    assert!(text(&o).contains("spring"), "{}", text(&o));
    let o = run(
        "msr-hil",
        &["run", "--scenario", "no-such-scenario", "--quiet"],
    );
    assert_eq!(o.status.code(), Some(2));
    assert!(text(&o).contains("paper-lossless"), "{}", text(&o));
}

#[test]
fn killed_controller_gives_a_clear_error_and_a_readable_file() {
    let _beside = crate::common::beside_others();
    let dir = temp_dir("bench-kill");
    let out = dir.join("run");
    let inst = instance("kill");
    let child = spawn_bench(&out, &["--duration", "6", "--instance", &inst]);
    let pid = poll(Duration::from_secs(5), Duration::from_millis(25), || {
        child_named(child.id(), "controller")
    })
    .expect("the controller never started");
    std::thread::sleep(Duration::from_millis(1500));
    // SAFETY: kill(2) on a pid we just found.
    unsafe { libc::kill(pid, libc::SIGKILL) };
    let o = wait_timeout(child, Duration::from_secs(60));
    let t = text(&o);
    assert_eq!(o.status.code(), Some(1), "{t}");
    assert!(
        t.contains("controller ended early: killed by signal 9 (SIGKILL)"),
        "{t}"
    );
    let rec = recording(&out);
    assert!(
        rec.controller.len() > 1000,
        "the cycles before the kill were recorded"
    );
    // The plant kept running after the kill and its watchdog disabled the amplifiers.
    let tripped = rec
        .plant
        .iter()
        .any(|p| p.board_flags & msr_shared::wire::board::WATCHDOG_TRIPPED != 0);
    assert!(
        tripped,
        "the plant watchdog should have tripped after the controller died"
    );
    assert!(out.join("summary.json").is_file());
}

/// The paper's exact loss-free model with the paper's gains does not settle: out of
/// contact the robot tip is a stiff position source near xmd and every collision is
/// almost perfectly elastic, so the mass keeps bouncing on the tip (docs/model.md §5: in
/// contact the fast pair decays at σ = 0.014 s⁻¹, a 70 s time constant). What the bench
/// finds, and this test pins: the run completes without a safe stop, the mass is still
/// bouncing in the last 2 s (many separate impacts, contact a minority of the time), and
/// the mass error stays millimetre-scale.
#[test]
fn paper_lossless_keeps_bouncing() {
    let _beside = crate::common::beside_others();
    let (_dir, out, o) = run_lockstep("bench-lossless", "paper-lossless");
    assert!(o.status.success(), "{}", text(&o));
    let s = summary(&out);
    assert!(s["safe_stop"].is_null(), "{s}");
    let frac = f(&s, "contact_fraction_last_2s");
    assert!(
        frac > 0.0 && frac < 0.5,
        "contact fraction over the last 2 s: {frac}"
    );
    assert!(f(&s, "em_peak_m") > 1e-3, "{s}");
    let rec = recording(&out);
    let t_end = rec.plant.last().unwrap().time_s;
    let last2: Vec<bool> = rec
        .plant
        .iter()
        .filter(|p| p.time_s >= t_end - 2.0)
        .map(|p| p.contact_force > 0.0)
        .collect();
    let impacts = last2.windows(2).filter(|w| !w[0] && w[1]).count();
    println!("paper-lossless: {impacts} impacts in the last 2 s, contact fraction {frac:.3}");
    assert!(
        impacts >= 10,
        "only {impacts} impacts in the last 2 s: the mass has stopped bouncing"
    );
}

/// A scenario file's `mode` and `duration_s` hold unless `--mode` / `--duration` are
/// given: `run` has no default of its own that shadows them.
#[test]
fn scenario_file_mode_and_duration_hold_unless_overridden() {
    let _beside = crate::common::beside_others();
    let dir = temp_dir("bench-scenario-mode");
    let p = dir.join("ls.toml");
    std::fs::write(
        &p,
        "name = \"ls\"\ndescription = \"lockstep by file\"\nmode = \"lockstep\"\nduration_s = 2.0\n",
    )
    .unwrap();
    let go = |out: &Path, extra: &[&str]| {
        let mut args = vec!["--scenario", p.to_str().unwrap()];
        args.extend_from_slice(extra);
        let o = run_bench(out, &args);
        assert!(o.status.success(), "{}", text(&o));
        o
    };
    let out = dir.join("plain");
    let o = go(&out, &[]);
    let s = summary(&out);
    assert_eq!(s["mode"], "lockstep", "{s}");
    assert_eq!(f(&s, "planned_duration_s"), 2.0, "{s}");
    assert!(
        String::from_utf8_lossy(&o.stdout).contains("lockstep"),
        "{}",
        text(&o)
    );
    let rec = recording(&out);
    assert_eq!(
        rec.scenario.as_ref().map(|s| s.mode),
        Some(msr_shared::config::TimeMode::Lockstep)
    );
    let start = rec
        .events
        .iter()
        .find(|e| e["source"] == "bench" && e["kind"] == "start")
        .expect("the bench's start event");
    assert_eq!(start["mode"], "lockstep", "{start}");
    // An option given overrides the file, and only that field.
    let out = dir.join("shorter");
    go(&out, &["--duration", "1"]);
    let s = summary(&out);
    assert_eq!(s["mode"], "lockstep", "{s}");
    assert_eq!(f(&s, "planned_duration_s"), 1.0, "{s}");
}

/// `--out` on a folder that holds files is refused (exit 2, naming the folder and
/// `--force`) and the folder is left as it was; `--force` writes into it.
#[test]
fn out_on_a_folder_with_files_is_refused_without_force() {
    let _beside = crate::common::beside_others();
    let dir = temp_dir("bench-out-exists");
    let out = dir.join("run");
    std::fs::create_dir_all(&out).unwrap();
    std::fs::write(out.join("notes.txt"), "mine").unwrap();
    let args = |force: bool| {
        let mut a = vec!["--mode", "lockstep", "--duration", "0.5"];
        if force {
            a.push("--force");
        }
        a
    };
    let o = run_bench(&out, &args(false));
    let t = text(&o);
    assert_eq!(o.status.code(), Some(2), "{t}");
    let err = String::from_utf8_lossy(&o.stderr);
    assert!(
        err.contains(out.to_str().unwrap()) && err.contains("--force") && err.contains("notes.txt"),
        "{t}"
    );
    assert!(!out.join("run.mcap").exists(), "nothing was written: {t}");
    assert!(
        !out.join("scenario.toml").exists(),
        "nothing was written: {t}"
    );
    // --force writes into it; then it holds a run, and that is refused in turn.
    let o = run_bench(&out, &args(true));
    assert!(o.status.success(), "{}", text(&o));
    assert!(out.join("run.mcap").is_file());
    assert_eq!(
        std::fs::read_to_string(out.join("notes.txt")).unwrap(),
        "mine"
    );
    let o = run_bench(&out, &args(false));
    assert_eq!(o.status.code(), Some(2), "{}", text(&o));
    assert!(text(&o).contains("run.mcap"), "{}", text(&o));
}

/// Automatic run folders are named to the second; a name that is taken gets `-2`, `-3`,
/// ... and the earlier folder is left alone. The taken names are made beforehand for
/// every second the test can take, so the outcome does not depend on timing.
#[test]
fn automatic_run_folders_never_overwrite_an_earlier_run() {
    let _beside = crate::common::beside_others();
    let dir = temp_dir("bench-auto-names");
    let runs = dir.join("runs");
    take_folder_names(&runs, "paper", "marker", "earlier run");
    let mut folders = Vec::new();
    for _ in 0..2 {
        let o = run_in(
            &dir,
            "msr-hil",
            &[
                "run",
                "--mode",
                "lockstep",
                "--duration",
                "0.3",
                "--no-rt",
                "--quiet",
            ],
        );
        assert!(o.status.success(), "{}", text(&o));
        let folder = suffixed_folder(&o, "run folder: ");
        assert!(dir.join(&folder).join("run.mcap").is_file(), "{folder}");
        assert!(!dir.join(&folder).join("marker").exists(), "{folder}");
        folders.push(folder);
    }
    assert_ne!(folders[0], folders[1]);
    assert_taken_folders_kept(&runs, "paper", "marker", "earlier run", "run.mcap");
}

/// The children's RT lines under `--no-rt` say what it means for the mode: lockstep's
/// results do not depend on RT scheduling (only its speed does); realtime's timing is
/// degraded. The plant prints its line at start-up, the controller with its exit line.
#[test]
fn no_rt_lines_say_what_it_means_for_the_mode() {
    let _beside = crate::common::beside_others();
    let dir = temp_dir("bench-no-rt-lines");
    for mode in ["lockstep", "realtime"] {
        let out = dir.join(mode);
        let o = run_bench(&out, &["--mode", mode, "--duration", "0.3"]);
        assert!(o.status.success(), "{}", text(&o));
        for log in ["plant-daemon.log", "controller.log"] {
            let p = out.join(log);
            let t = std::fs::read_to_string(&p)
                .unwrap_or_else(|e| panic!("cannot read {}: {e}", p.display()));
            let line = t
                .lines()
                .find(|l| l.contains("RT settings off (--no-rt)"))
                .unwrap_or_else(|| panic!("no --no-rt line in {}:\n{t}", p.display()));
            if mode == "lockstep" {
                assert!(
                    line.contains("only its speed, never its results")
                        && !line.contains("degraded"),
                    "{line}"
                );
            } else {
                assert!(line.contains("timing is degraded"), "{line}");
            }
        }
    }
    let _ = std::fs::remove_dir_all(&dir);
}

/// The bench's peak RSS (timings.json) of a lockstep run of `duration` s of the paper
/// scenario.
fn peak_rss_mb(test: &str, duration: &str) -> f64 {
    // The lockstep plant gives up on a command after the watchdog timeout of wall time
    // (0.25 s); on a loaded box a long run can meet such a stall, so it is raised here:
    // these runs must go to their end to say anything about memory.
    let (_dir, out, o) = run_with(
        test,
        "lockstep",
        duration,
        "[devices]\nwatchdog_timeout_s = 10.0\n",
    );
    assert!(o.status.success(), "{duration} s run failed:\n{}", text(&o));
    let timings: serde_json::Value =
        serde_json::from_str(&std::fs::read_to_string(out.join("timings.json")).unwrap()).unwrap();
    let s = summary(&out);
    assert_eq!(f(&s, "duration_s"), duration.parse::<f64>().unwrap());
    let _ = std::fs::remove_dir_all(out.parent().unwrap());
    f(&timings, "peak_rss_mb")
}

/// The bench's memory does not grow with the run's length (it used to keep every message
/// for the end-of-run analysis: ~1.8 MB per second of plant time, 3.4x from 40 s to
/// 160 s). Both runs are past the recorder's first lockstep hold (32 MB, ~19 s).
#[test]
fn peak_memory_does_not_grow_with_the_run_length() {
    let _beside = crate::common::beside_others();
    let short = peak_rss_mb("rss-40", "40");
    let long = peak_rss_mb("rss-160", "160");
    eprintln!("peak RSS of the bench: {short:.1} MB for 40 s, {long:.1} MB for 160 s");
    assert!(
        long < 1.6 * short,
        "peak RSS {long:.1} MB for 160 s of plant time vs {short:.1} MB for 40 s"
    );
}

/// A realtime run with `--config k2.toml` says what it is and where it ran: its folder
/// and summary are named `paper+k2`, report.md says what the file changed and carries the
/// box's readiness line of `msr-hil doctor`, and the console ends with the degraded-timing
/// warning exactly when the summary's timing is degraded.
#[test]
fn an_overridden_realtime_run_names_itself_and_the_box_it_ran_on() {
    let _beside = crate::common::beside_others();
    let dir = temp_dir("bench-explains-itself");
    std::fs::write(dir.join("k2.toml"), "[controller.gains]\nk2 = 0.5\n").unwrap();
    let o = run_in(
        &dir,
        "msr-hil",
        &[
            "run",
            "--mode",
            "realtime",
            "--duration",
            "0.3",
            "--no-rt",
            "--quiet",
            "--config",
            "k2.toml",
        ],
    );
    assert!(o.status.success(), "{}", text(&o));
    let folder = String::from_utf8_lossy(&o.stdout)
        .lines()
        .find_map(|l| l.strip_prefix("run folder: "))
        .unwrap_or_else(|| panic!("no run folder line: {}", text(&o)))
        .to_string();
    assert!(
        folder.starts_with("runs/") && folder.ends_with("-paper+k2"),
        "{folder}"
    );
    let out = dir.join(&folder);
    let s = summary(&out);
    assert_eq!(s["scenario"], "paper+k2", "{s}");
    assert_eq!(s["overridden"]["base"], "paper", "{s}");
    assert_eq!(
        s["overridden"]["changes"],
        serde_json::json!(["controller.gains.k2 = 0.5"]),
        "{s}"
    );
    let md = std::fs::read_to_string(out.join("report.md")).unwrap();
    assert!(md.starts_with("# Run report: `paper+k2`"), "{md}");
    assert!(
        md.contains("**Overridden:** this is not the `paper` scenario as defined: paper overridden by k2.toml: controller.gains.k2 = 0.5."),
        "{md}"
    );
    // The box's line, as `msr-hil doctor` gives it for this box now.
    let expected = msr_hil::doctor::Readiness::of_this_box(&msr_hil::doctor::RtTargets::of(
        &msr_shared::config::Scenario::builtin("paper").unwrap().rt,
    ))
    .line();
    assert!(
        md.contains(&format!(
            "The box at the start of the run (`msr-hil doctor`): {expected}."
        )),
        "{md}"
    );
    let sum: msr_hil::analysis::summary::Summary =
        serde_json::from_value(s.clone()).expect("summary.json reads back");
    let (stdout, stderr) = streams(&o);
    let warned = stderr.contains("WARNING: this realtime run's timing was DEGRADED");
    match msr_hil::analysis::degraded::Degraded::of(&sum) {
        Some(d) => {
            assert!(warned, "degraded ({d:?}) without a warning:\n{stderr}");
            assert!(md.contains("## Degraded timing"), "{md}");
            assert!(stderr.contains("--mode lockstep"), "{stderr}");
        }
        None => assert!(!warned && !md.contains("## Degraded"), "{stdout}\n{stderr}"),
    }
    let _ = std::fs::remove_dir_all(&dir);
}
