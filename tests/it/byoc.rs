//! Controllers of the user's on the client library (`client/`, `examples/`): built as a
//! user builds them and run through `msr-hil run --controller CMD` like ours.

use crate::common::*;
use msr_hil::recording::run_data::RunData;
use std::path::{Path, PathBuf};
use std::process::Command;

/// The folder of the client library the examples link (`libmsr_client.so`, built with
/// the workspace). `cargo build` puts it in the target folder; `cargo test` builds it only
/// into `deps/` (it is a dependency of the tests there, not a product of the build): the
/// newer of the two is put where `cargo build` would, so the examples link what this test
/// run built.
fn lib_dir() -> PathBuf {
    let dir = bin_dir();
    let lib = dir.join("libmsr_client.so");
    let built = dir.join("deps").join("libmsr_client.so");
    static PLACED: std::sync::Once = std::sync::Once::new();
    PLACED.call_once(|| {
        let modified = |p: &Path| std::fs::metadata(p).and_then(|m| m.modified()).ok();
        if let Some(b) = modified(&built)
            && modified(&lib).is_none_or(|l| l < b)
        {
            // Through a temporary name: another test binary never sees half a file.
            let tmp = dir.join(format!("libmsr_client.so.{}", std::process::id()));
            std::fs::copy(&built, &tmp).expect("copy the client library");
            std::fs::rename(&tmp, &lib).expect("place the client library");
        }
    });
    assert!(
        lib.is_file(),
        "{} is missing: run the tests with `cargo test --release --workspace` so the client library is built",
        lib.display()
    );
    dir
}

/// The repository root.
fn root() -> PathBuf {
    PathBuf::from(env!("CARGO_MANIFEST_DIR"))
}

/// Builds `examples/NAME.c` with `cc` as its header comment says, into `dir`.
fn build_c(name: &str, dir: &Path) -> PathBuf {
    let out = dir.join(name);
    let lib = lib_dir();
    let o = Command::new("cc")
        .args([
            "-O2",
            "-Wall",
            "-Wextra",
            "-Werror",
            "-ffp-contract=off",
            "-I",
        ])
        .arg(root().join("client/include"))
        .arg(root().join(format!("examples/{name}.c")))
        .arg("-L")
        .arg(&lib)
        .arg("-lmsr_client")
        .arg(format!("-Wl,-rpath,{}", lib.display()))
        .args(["-lm", "-o"])
        .arg(&out)
        .output()
        .expect("cc runs");
    assert!(o.status.success(), "cc {name}.c failed:\n{}", text(&o));
    out
}

/// A lockstep run of `scenario` into `dir/tag`, with `--controller CMD` if given; the
/// run's folder and recording.
fn lockstep_run(dir: &Path, tag: &str, scenario: &str, cmd: Option<&str>) -> (PathBuf, RunData) {
    let out = dir.join(tag);
    let inst = instance(tag);
    let mut args = vec![
        "--scenario",
        scenario,
        "--mode",
        "lockstep",
        "--instance",
        &inst,
    ];
    if let Some(c) = cmd {
        args.extend(["--controller", c]);
    }
    let o = run_bench(&out, &args);
    assert_eq!(o.status.code(), Some(0), "{tag}: {}", text(&o));
    let rec = recording(&out);
    (out, rec)
}

/// The largest difference between the torques two recordings commanded, command by
/// command (both must have the same commands, by number).
fn max_torque_difference(ours: &RunData, theirs: &RunData) -> f64 {
    assert_eq!(
        ours.command.len(),
        theirs.command.len(),
        "the same number of commands"
    );
    let mut worst = 0.0f64;
    for (a, b) in ours.command.iter().zip(&theirs.command) {
        assert_eq!(a.header.seq, b.header.seq);
        assert_eq!(
            a.sensor_seq, b.sensor_seq,
            "command {} answers the same frame",
            a.header.seq
        );
        assert_eq!(
            (a.enable, a.flags),
            (b.enable, b.flags),
            "command {}",
            a.header.seq
        );
        for j in 0..2 {
            worst = worst.max((a.torque[j] - b.torque[j]).abs());
        }
    }
    worst
}

/// Runs pd-baseline in lockstep with ours and with `cmd` in `dir`; asserts every command's
/// torque of `cmd`'s run equals ours to 1e-12 N·m (printing the largest difference under
/// `label`), one telemetry record a cycle each; returns `cmd`'s run folder and recording.
fn assert_pd_equals_ours(dir: &Path, label: &str, cmd: &str) -> (PathBuf, RunData) {
    let (_, ours) = lockstep_run(dir, "ours", "pd-baseline", None);
    let (out, theirs) = lockstep_run(dir, label, "pd-baseline", Some(cmd));
    assert!(
        ours.command.len() > 19_000,
        "a whole run: {}",
        ours.command.len()
    );
    let worst = max_torque_difference(&ours, &theirs);
    println!(
        "{label} PD vs ours: {} commands, largest torque difference {worst:e} N·m",
        ours.command.len()
    );
    assert!(
        worst <= 1e-12,
        "{label} PD torque differs from ours by {worst:e} N·m"
    );
    assert_eq!(ours.controller.len(), theirs.controller.len());
    let registers = |r: &RunData| -> Vec<_> {
        r.sensor
            .iter()
            .map(|f| (f.header.seq, f.resolver_counts, f.lvdt_code, f.amp_status))
            .collect()
    };
    assert_eq!(
        registers(&ours),
        registers(&theirs),
        "the plant moved the same"
    );
    (out, theirs)
}

#[test]
#[cfg_attr(not(msr_cc), ignore = "needs a C compiler (cc)")]
fn the_c_pd_example_commands_our_pd_torques_at_every_cycle() {
    let _beside = crate::common::beside_others();
    let dir = temp_dir("byoc-c-pd");
    let exe = build_c("pd", &dir);
    let (out, theirs) = assert_pd_equals_ours(&dir, "C", exe.to_str().unwrap());
    let start = theirs
        .events
        .iter()
        .find(|e| e["source"] == "controller" && e["kind"] == "start")
        .expect("the library's start event");
    assert_eq!(start["law"], "pd-c");
    assert_eq!(summary(&out)["final_status"], "finished");
}

/// In realtime the scenario begins when the controller is there: a controller that takes
/// 1.5 s to start (longer than the 1 s run) still runs the whole run, where a plant that
/// started its clock at its own start would have ended before the controller came.
#[test]
#[cfg_attr(not(msr_cc), ignore = "needs a C compiler (cc)")]
fn a_slow_starting_controller_gets_the_whole_realtime_run() {
    let _beside = crate::common::beside_others();
    let dir = temp_dir("byoc-slow-start");
    let exe = build_c("pd", &dir);
    let out = dir.join("run");
    let cmd = format!("sleep 1.5; exec {}", exe.display());
    let inst = instance("byoc-slow-start");
    let o = run_bench(
        &out,
        &[
            "--scenario",
            "pd-baseline",
            "--duration",
            "1",
            "--instance",
            &inst,
            "--controller",
            &cmd,
        ],
    );
    assert_eq!(o.status.code(), Some(0), "{}", text(&o));
    let s = summary(&out);
    assert_eq!(s["final_status"], "finished", "{s:#}");
    // Before the plant waited for its controller, this controller came after the 1 s
    // run had ended and ran no cycle; now the run's cycles are its (most of the 2000: the
    // box may lose some to its timing, never the 1.5 s start).
    let cycles = s["cycles"].as_u64().unwrap_or(0);
    assert!(cycles >= 1000, "{cycles} of 2000 cycles ran: {s:#}");
}

/// The header's structs have the layout of the Rust types they are generated from: a C
/// program prints each size and offset, compared with Rust's.
#[test]
#[cfg_attr(not(msr_cc), ignore = "needs a C compiler (cc)")]
fn the_header_layout_is_the_rust_layout() {
    let _beside = crate::common::beside_others();
    use core::mem::{offset_of, size_of};
    use msr_client::ffi::{MsrCounts, MsrOpenOptions};
    use msr_client::helpers::{PeriodTimer, Tick};
    use msr_shared::wire::{ControllerTelemetry, Header, SensorFrame};
    let dir = temp_dir("byoc-layout");
    let src = dir.join("layout.c");
    let fields: &[(&str, &str, usize)] = &[
        ("MsrHeader", "stamp_ns", offset_of!(Header, stamp_ns)),
        (
            "MsrSensorFrame",
            "sample_ns",
            offset_of!(SensorFrame, sample_ns),
        ),
        (
            "MsrSensorFrame",
            "resolver_counts",
            offset_of!(SensorFrame, resolver_counts),
        ),
        (
            "MsrSensorFrame",
            "amp_status",
            offset_of!(SensorFrame, amp_status),
        ),
        (
            "MsrSensorFrame",
            "board_flags",
            offset_of!(SensorFrame, board_flags),
        ),
        (
            "MsrSensorFrame",
            "lvdt_code",
            offset_of!(SensorFrame, lvdt_code),
        ),
        (
            "MsrSensorFrame",
            "read_flags",
            offset_of!(SensorFrame, read_flags),
        ),
        (
            "MsrControllerTelemetry",
            "read_flags",
            offset_of!(ControllerTelemetry, read_flags),
        ),
        (
            "MsrControllerTelemetry",
            "status",
            offset_of!(ControllerTelemetry, status),
        ),
        (
            "MsrControllerTelemetry",
            "q",
            offset_of!(ControllerTelemetry, q),
        ),
        (
            "MsrControllerTelemetry",
            "theta_r",
            offset_of!(ControllerTelemetry, theta_r),
        ),
        (
            "MsrControllerTelemetry",
            "tau_applied",
            offset_of!(ControllerTelemetry, tau_applied),
        ),
        ("MsrOpenOptions", "law", offset_of!(MsrOpenOptions, law)),
        (
            "MsrOpenOptions",
            "adapts",
            offset_of!(MsrOpenOptions, adapts),
        ),
        ("MsrCounts", "overruns", offset_of!(MsrCounts, overruns)),
        ("MsrTick", "wake_ns", offset_of!(Tick, wake_ns)),
    ];
    let sizes: &[(&str, usize)] = &[
        ("MsrHeader", size_of::<Header>()),
        ("MsrSensorFrame", size_of::<SensorFrame>()),
        ("MsrControllerTelemetry", size_of::<ControllerTelemetry>()),
        ("MsrOpenOptions", size_of::<MsrOpenOptions>()),
        ("MsrCounts", size_of::<MsrCounts>()),
        ("MsrTick", size_of::<Tick>()),
        ("MsrPeriodTimer", size_of::<PeriodTimer>()),
    ];
    let mut c = String::from("#include <msr_client.h>\n#include <stdio.h>\nint main(void) {\n");
    let mut want = String::new();
    for (t, n) in sizes {
        c += &format!("  printf(\"{t} %zu\\n\", sizeof({t}));\n");
        want += &format!("{t} {n}\n");
    }
    for (t, f, n) in fields {
        c += &format!("  printf(\"{t}.{f} %zu\\n\", offsetof({t}, {f}));\n");
        want += &format!("{t}.{f} {n}\n");
    }
    c += "  return 0;\n}\n";
    std::fs::write(&src, c).unwrap();
    let exe = dir.join("layout");
    let o = Command::new("cc")
        .args(["-Wall", "-Werror", "-I"])
        .arg(root().join("client/include"))
        .arg(&src)
        .arg("-o")
        .arg(&exe)
        .output()
        .expect("cc runs");
    assert!(o.status.success(), "{}", text(&o));
    let o = Command::new(&exe).output().expect("layout runs");
    assert_eq!(String::from_utf8_lossy(&o.stdout), want);
}

/// A virtual environment in `dir` with the Python package installed from the repository
/// (its C library the one built with the workspace): its python.
fn python_with_package(dir: &Path) -> PathBuf {
    let venv = dir.join("venv");
    let o = Command::new("python3")
        .args(["-m", "venv"])
        .arg(&venv)
        .output()
        .expect("python3 runs");
    assert!(o.status.success(), "python3 -m venv: {}", text(&o));
    let python = venv.join("bin/python");
    // From a copy of its own: the build writes into the package's folder (build/), which
    // two tests installing at once would share.
    let src = dir.join("python-src");
    let o = Command::new("cp")
        .arg("-r")
        .arg(root().join("python"))
        .arg(&src)
        .output()
        .expect("cp runs");
    assert!(o.status.success(), "cp -r python: {}", text(&o));
    // The package's build copies the library in (pip fetches setuptools for the build).
    let o = Command::new(&python)
        .args(["-m", "pip", "install", "--quiet"])
        .arg(&src)
        .env("MSR_CLIENT_LIB", lib_dir().join("libmsr_client.so"))
        .output()
        .expect("pip runs");
    assert!(o.status.success(), "pip install ./python: {}", text(&o));
    python
}

#[test]
#[cfg_attr(not(msr_python), ignore = "needs python3 with venv and ctypes")]
fn the_python_pd_example_commands_our_pd_torques_at_every_cycle() {
    let _beside = crate::common::beside_others();
    let dir = temp_dir("byoc-py-pd");
    let python = python_with_package(&dir);
    let cmd = format!(
        "{} {}",
        python.display(),
        root().join("examples/pd.py").display()
    );
    let (out, _) = assert_pd_equals_ours(&dir, "Python", &cmd);
    assert_eq!(summary(&out)["controller"], "pd-py", "the law it announced");
}

/// A controller's configuration is the controller's: a law and a table our controller
/// does not know reach the controller under test untouched (in the run's scenario file,
/// read by the library), while a run of ours refuses them before it starts.
#[test]
#[cfg_attr(not(msr_cc), ignore = "needs a C compiler (cc)")]
fn a_law_of_the_users_is_passed_through_to_its_controller() {
    let _beside = crate::common::beside_others();
    let dir = temp_dir("byoc-config");
    let exe = build_c("pd", &dir);
    let cfg = dir.join("pdff.toml");
    std::fs::write(
        &cfg,
        "[controller]\nlaw = \"pdff\"\n[controller.pdff]\nkff = [0.5, 0.25]\n",
    )
    .unwrap();
    let inst = instance("cfg-ours");
    let o = run_bench(
        &dir.join("ours"),
        &[
            "--scenario",
            "pd-baseline",
            "--mode",
            "lockstep",
            "--duration",
            "0.5",
            "--instance",
            &inst,
            "--config",
            cfg.to_str().unwrap(),
        ],
    );
    assert_eq!(o.status.code(), Some(2), "{}", text(&o));
    assert!(
        text(&o).contains("unknown variant `pdff`") && text(&o).contains("--controller"),
        "{}",
        text(&o)
    );
    let inst = instance("cfg-c");
    let out = dir.join("c");
    let o = run_bench(
        &out,
        &[
            "--scenario",
            "pd-baseline",
            "--mode",
            "lockstep",
            "--duration",
            "0.5",
            "--instance",
            &inst,
            "--config",
            cfg.to_str().unwrap(),
            "--controller",
            exe.to_str().unwrap(),
        ],
    );
    assert_eq!(o.status.code(), Some(0), "{}", text(&o));
    let written = std::fs::read_to_string(out.join("scenario.toml")).unwrap();
    let t: toml::Table = toml::from_str(&written).unwrap();
    assert_eq!(t["controller"]["law"].as_str(), Some("pdff"));
    assert_eq!(t["controller"]["pdff"]["kff"][1].as_float(), Some(0.25));
    let s = summary(&out);
    assert_eq!(s["controller"], "pd-c");
    assert_eq!(s["final_status"], "finished");
}

/// The fault campaign runs against a controller of the user's and gives the same table:
/// a killed plant is the C controller's safe stop (the library's plant-gone rule).
#[test]
#[cfg_attr(not(msr_cc), ignore = "needs a C compiler (cc)")]
fn the_campaign_runs_against_a_controller_of_the_users() {
    let _beside = crate::common::beside_others();
    let dir = temp_dir("byoc-faults");
    let exe = build_c("pd", &dir);
    let out = dir.join("faults");
    let o = Command::new(bin("msr-hil"))
        .args(["faults", "--only", "plant-kill", "--out"])
        .arg(&out)
        .args(["--controller", exe.to_str().unwrap()])
        .output()
        .expect("msr-hil faults runs");
    assert_eq!(o.status.code(), Some(0), "{}", text(&o));
    let table = std::fs::read_to_string(out.join("faults.md")).unwrap();
    let row = table
        .lines()
        .find(|l| l.starts_with("| plant-kill |"))
        .unwrap_or_else(|| panic!("no plant-kill row:\n{table}"));
    assert!(row.contains("controller safe stop (plant-gone)"), "{row}");
    let start = recording(&out.join("plant-kill"))
        .events
        .into_iter()
        .find(|e| e["source"] == "controller" && e["kind"] == "start");
    assert_eq!(start.expect("a start event")["law"], "pd-c");
}

/// The paper's adaptive law in Python on NumPy (`examples/adaptive.py`) against ours on
/// the paper scenario in lockstep: the plant's joint angles agree to 1e-9 rad at every
/// cycle up to the first contact, and the steady-state mean |em| (the plant's truth, the
/// last 2 s) is within 10 % of ours.
#[test]
#[cfg_attr(not(msr_python), ignore = "needs python3 with venv and ctypes")]
fn the_python_adaptive_example_follows_our_adaptive_law() {
    let _beside = crate::common::beside_others();
    let dir = temp_dir("byoc-py-adaptive");
    let python = python_with_package(&dir);
    install_numpy(&python);
    let cmd = format!(
        "{} {}",
        python.display(),
        root().join("examples/adaptive.py").display()
    );
    let (_, ours) = lockstep_run(&dir, "ours", "paper", None);
    let (out, theirs) = lockstep_run(&dir, "python", "paper", Some(&cmd));
    assert_eq!(summary(&out)["controller"], "adaptive-py");
    let contact = |r: &RunData| {
        r.plant
            .iter()
            .position(|p| p.contact_force > 0.0)
            .expect("the tip reaches the mass")
    };
    let first = contact(&ours);
    assert_eq!(first, contact(&theirs), "first contact at the same cycle");
    assert!(first > 100, "contact after some approach: cycle {first}");
    let mut worst = 0.0f64;
    for (a, b) in ours.plant[..=first].iter().zip(&theirs.plant[..=first]) {
        assert_eq!(a.header.seq, b.header.seq);
        for j in 0..2 {
            worst = worst.max((a.q[j] - b.q[j]).abs());
        }
    }
    println!(
        "Python adaptive vs ours: {} cycles up to first contact, largest joint angle difference {worst:e} rad",
        first + 1
    );
    assert!(
        worst <= 1e-9,
        "joint angles differ by {worst:e} rad before contact"
    );
    let steady = |r: &RunData| {
        let xmd = r.scenario.as_ref().expect("scenario").controller.xmd;
        let end = r.plant.last().expect("plant truth").time_s;
        let window: Vec<f64> = r
            .plant
            .iter()
            .filter(|p| p.time_s >= end - 2.0)
            .map(|p| (xmd - p.xm).abs())
            .collect();
        window.iter().sum::<f64>() / window.len() as f64
    };
    let (a, b) = (steady(&ours), steady(&theirs));
    println!("steady-state mean |em|: ours {a:e} m, Python {b:e} m");
    assert!(
        (b - a).abs() <= 0.1 * a,
        "steady-state mean |em| {b:e} m vs ours {a:e} m"
    );
}

/// Installs NumPy into the virtual environment of `python` (from the package index, as
/// the package's build fetches setuptools).
fn install_numpy(python: &Path) {
    let o = Command::new(python)
        .args(["-m", "pip", "install", "--quiet", "numpy"])
        .output()
        .expect("pip runs");
    assert!(o.status.success(), "pip install numpy: {}", text(&o));
}

/// The command of the Python example `rel` (a path under `examples/`) in `python`.
fn python_cmd(python: &Path, rel: &str) -> String {
    format!(
        "{} {}",
        python.display(),
        root().join("examples").join(rel).display()
    )
}

/// `msr-hil latency --controller CMD` times the user's controller right after ours in
/// the same session; its table names both.
#[test]
#[cfg_attr(not(msr_python), ignore = "needs python3 with venv and ctypes")]
fn latency_times_a_controller_of_the_users_beside_ours() {
    let _beside = crate::common::one_at_a_time();
    let dir = temp_dir("byoc-latency");
    let python = python_with_package(&dir);
    let cmd = python_cmd(&python, "pd.py");
    let out = dir.join("lat");
    let o = Command::new(bin("msr-hil"))
        .args(["latency", "--scenario", "pd-baseline", "--duration", "1"])
        .args(["--pings", "1000", "--controller", &cmd, "--out"])
        .arg(&out)
        .output()
        .expect("msr-hil latency runs");
    let t = text(&o);
    assert!(o.status.success(), "msr-hil latency --controller:\n{t}");
    let table = t
        .lines()
        .skip_while(|l| !l.starts_with("controllers at "))
        .take(7)
        .collect::<Vec<_>>()
        .join("\n");
    assert!(
        table.contains("pd-py") && table.contains("| ") && table.contains("pd "),
        "the table names both controllers:\n{t}"
    );
    for row in [
        "wake lateness",
        "compute",
        "sensor to actuation",
        "deadline misses",
    ] {
        assert!(table.contains(row), "no {row} row:\n{table}");
    }
    let j = json_file(&out.join("latency.json"));
    let c = &j["controllers"];
    assert_eq!(c["command"], cmd.as_str());
    assert_eq!(c["ours"]["law"], "pd");
    assert_eq!(c["under_test"]["law"], "pd-py");
    assert!(
        c["under_test"]["compute"]["count"].as_u64() > Some(1000),
        "{c}"
    );
    assert!(summary(&out.join("controller"))["controller"] == "pd-py");
    let md = std::fs::read_to_string(out.join("latency.md")).unwrap();
    assert!(md.contains("Controller under test beside ours"), "{md}");
}

/// `msr-hil replay` refuses a run of a controller of the user's: it would replay our law.
#[test]
#[cfg_attr(not(msr_cc), ignore = "needs a C compiler (cc)")]
fn replay_refuses_a_run_of_a_controller_of_the_users() {
    let _beside = crate::common::beside_others();
    let dir = temp_dir("byoc-replay");
    let exe = build_c("pd", &dir);
    let out = dir.join("c");
    let inst = instance("replay-c");
    let o = run_bench(
        &out,
        &[
            "--scenario",
            "pd-baseline",
            "--mode",
            "lockstep",
            "--duration",
            "0.2",
            "--instance",
            &inst,
            "--controller",
            exe.to_str().unwrap(),
        ],
    );
    assert_eq!(o.status.code(), Some(0), "{}", text(&o));
    let o = run(
        "msr-hil",
        &["replay", out.join("run.mcap").to_str().unwrap()],
    );
    let t = text(&o);
    assert_eq!(o.status.code(), Some(2), "{t}");
    assert!(
        t.contains("recorded with a controller of your own") && t.contains(exe.to_str().unwrap()),
        "{t}"
    );
    assert!(!t.contains("DIFFERS"), "refused before replaying: {t}");
}

/// The scenario schema accepts the `[controller]` table of a controller of the user's
/// that `msr-hil run --controller` takes, and still refuses a bad table of ours.
#[test]
fn the_scenario_schema_accepts_a_foreign_controller_table() {
    let _beside = crate::common::beside_others();
    let o = run("msr-hil", &["scenarios", "--schema"]);
    assert!(o.status.success(), "{}", text(&o));
    let schema: serde_json::Value = serde_json::from_slice(&o.stdout).unwrap();
    let v = jsonschema::validator_for(&schema).expect("the schema compiles");
    let doc = |t: &str| serde_json::to_value(toml::from_str::<toml::Value>(t).unwrap()).unwrap();
    let foreign =
        "[controller]\nlaw = \"pdff\"\nxmd = 0.23\n[controller.pdff]\nkff = [0.5, 0.25]\n";
    let errors: Vec<String> = v
        .iter_errors(&doc(foreign))
        .map(|e| e.to_string())
        .collect();
    assert!(errors.is_empty(), "{errors:?}");
    for bad in [
        "[controller]\nlaw = \"pd\"\nnope = 1\n",
        "[controller]\nnope = 1\n",
        "[controller.gains]\nk2 = -3.0\n",
    ] {
        assert!(!v.is_valid(&doc(bad)), "{bad:?} should be refused");
    }
}

/// The battery of `msr-hil conform` against `cmd` (None: ours) into `dir/tag`: its exit
/// code and every rule's line, by rule.
fn conform(dir: &Path, tag: &str, cmd: Option<&str>) -> (i32, Vec<(bool, String)>) {
    let mut c = Command::new(bin("msr-hil"));
    c.args(["conform", "--out"]).arg(dir.join(tag));
    if let Some(cmd) = cmd {
        c.args(["--controller", cmd]);
    }
    let o = c.output().expect("msr-hil conform runs");
    let t = text(&o);
    println!("{tag}:\n{t}");
    let lines: Vec<(bool, String)> = msr_hil::tools::conform::rules::ALL
        .iter()
        .map(|rule| {
            let line = t
                .lines()
                .find(|l| {
                    (l.starts_with("PASS ") || l.starts_with("FAIL "))
                        && l[5..].starts_with(&format!("{rule}:"))
                })
                .unwrap_or_else(|| panic!("{tag}: no line for {rule:?}:\n{t}"));
            (line.starts_with("PASS "), line.to_string())
        })
        .collect();
    (o.status.code().unwrap_or(-1), lines)
}

/// Our controller keeps every rule of the contract (the latched run is exercised: its
/// recording starts at a latched frame; the period is judged against the box's own
/// sleeper); each broken example breaks exactly the rule it is written to break and keeps
/// every other.
#[test]
#[cfg_attr(not(msr_python), ignore = "needs python3 with venv and ctypes")]
fn conform_passes_ours_and_fails_each_broken_controller_on_its_rule() {
    let _beside = crate::common::beside_others();
    use msr_hil::tools::conform::rules::{
        ALL, CLEARS_LATCHES, KEEPS_PERIOD, ONE_FINITE_COMMAND, STOPS_AT_END, TORQUE_LIMITS,
    };
    let dir = temp_dir("byoc-conform");
    let (code, lines) = conform(&dir, "ours", None);
    for (pass, line) in &lines {
        assert!(pass, "ours: {line}");
    }
    assert_eq!(code, 0);
    let line = |rule: &str| &lines[ALL.iter().position(|r| *r == rule).unwrap()].1;
    assert!(
        line(CLEARS_LATCHES).contains("latched (amp status"),
        "{}",
        line(CLEARS_LATCHES)
    );
    assert!(
        line(KEEPS_PERIOD).contains("the box over the same time"),
        "{}",
        line(KEEPS_PERIOD)
    );
    let python = python_with_package(&dir);
    for (file, broken) in [
        ("nan_once.py", ONE_FINITE_COMMAND),
        ("no_stop_at_end.py", STOPS_AT_END),
        ("no_limit.py", TORQUE_LIMITS),
        ("slow.py", KEEPS_PERIOD),
    ] {
        let cmd = python_cmd(&python, &format!("broken/{file}"));
        let (code, lines) = conform(&dir, file, Some(&cmd));
        for ((pass, line), rule) in lines.iter().zip(ALL) {
            assert_eq!(*pass, rule != broken, "{file}: {line}");
        }
        assert_eq!(code, 1, "{file}");
    }
}

/// Bad input to `msr-hil conform` is refused with exit 2 before anything runs.
#[test]
fn conform_refuses_bad_input() {
    let _beside = crate::common::beside_others();
    let dir = temp_dir("byoc-conform-bad");
    let out = dir.join("c");
    let o = run(
        "msr-hil",
        &[
            "conform",
            "--controller",
            " ",
            "--out",
            out.to_str().unwrap(),
        ],
    );
    assert_eq!(o.status.code(), Some(2), "{}", text(&o));
    assert!(text(&o).contains("--controller"), "{}", text(&o));
    let o = run(
        "msr-hil",
        &[
            "conform",
            "--scenario",
            "nope",
            "--out",
            out.to_str().unwrap(),
        ],
    );
    assert_eq!(o.status.code(), Some(2), "{}", text(&o));
    assert!(!out.exists(), "nothing made for bad input");
}
