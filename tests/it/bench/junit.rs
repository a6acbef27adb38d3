//! `msr-hil run --junit` and `msr-hil faults --junit` write JUnit XML that a real JUnit
//! reader takes: Python's junitparser, installed by the test into a virtual environment
//! of its own (in CARGO_TARGET_TMPDIR).

use crate::common::*;
use serde_json::Value;
use std::path::{Path, PathBuf};
use std::process::Command;

/// A Python with junitparser: a venv made (once) in the target's temporary folder.
fn junit_python() -> PathBuf {
    let venv = Path::new(env!("CARGO_TARGET_TMPDIR")).join("junit-venv");
    let python = venv.join("bin/python");
    let has = |p: &Path| {
        Command::new(p)
            .args(["-c", "import junitparser"])
            .output()
            .is_ok_and(|o| o.status.success())
    };
    if !has(&python) {
        let o = Command::new("python3")
            .args(["-m", "venv", "--clear"])
            .arg(&venv)
            .output()
            .expect("python3 runs");
        assert!(o.status.success(), "python3 -m venv: {}", text(&o));
        let o = Command::new(&python)
            .args(["-m", "pip", "install", "--quiet", "junitparser"])
            .output()
            .expect("pip runs");
        assert!(o.status.success(), "pip install junitparser: {}", text(&o));
    }
    python
}

/// The file as junitparser reads it: `{"tests", "failures", "skipped", "cases": [{"name",
/// "classname", "result": passed|failure|skipped|error, "message", "type", "text",
/// "out"}]}`.
fn read_junit(python: &Path, file: &Path) -> Value {
    let script = r#"
import json, sys
from junitparser import JUnitXml, Failure, Skipped, Error
xml = JUnitXml.fromfile(sys.argv[1])
cases = []
tests = failures = skipped = 0
for suite in xml:
    tests += suite.tests; failures += suite.failures; skipped += suite.skipped
    for c in suite:
        r = c.result[0] if c.result else None
        kind = ("passed" if r is None else "failure" if isinstance(r, Failure)
                else "skipped" if isinstance(r, Skipped) else "error")
        cases.append({"name": c.name, "classname": c.classname, "result": kind,
                      "message": r.message if r is not None else None,
                      "type": r.type if r is not None else None,
                      "text": r.text if r is not None else None,
                      "out": c.system_out})
print(json.dumps({"tests": tests, "failures": failures, "skipped": skipped, "cases": cases}))
"#;
    let o = Command::new(python)
        .args(["-c", script])
        .arg(file)
        .output()
        .expect("python runs");
    assert!(
        o.status.success(),
        "junitparser read {}: {}",
        file.display(),
        text(&o)
    );
    serde_json::from_slice(&o.stdout).expect("the reader's JSON")
}

fn case<'a>(j: &'a Value, name: &str) -> &'a Value {
    j["cases"]
        .as_array()
        .unwrap()
        .iter()
        .find(|c| c["name"] == name)
        .unwrap_or_else(|| panic!("no test case {name:?} in {j}"))
}

#[test]
#[cfg_attr(
    not(msr_python),
    ignore = "needs python3 with venv (junitparser is installed into one)"
)]
fn a_runs_checks_are_junit_a_reader_takes() {
    let _beside = crate::common::beside_others();
    let python = junit_python();
    let dir = temp_dir("junit-run");
    // A clean lockstep run: every check passes.
    let file = dir.join("run.xml");
    let out = dir.join("clean");
    let o = run_bench(
        &out,
        &[
            "--mode",
            "lockstep",
            "--duration",
            "0.5",
            "--junit",
            file.to_str().unwrap(),
        ],
    );
    assert!(o.status.success(), "{}", text(&o));
    let j = read_junit(&python, &file);
    let s = summary(&out);
    let topics = s["topics"].as_object().unwrap();
    assert_eq!(j["tests"].as_u64(), Some(4 + topics.len() as u64), "{j}");
    assert_eq!(
        (j["failures"].as_u64(), j["skipped"].as_u64()),
        (Some(0), Some(0)),
        "{j}"
    );
    for name in ["run", "safe stop", "dropped messages", "deadline misses"] {
        assert_eq!(case(&j, name)["result"], "passed", "{j}");
        assert_eq!(case(&j, name)["classname"], "msr-hil.run");
    }
    for t in topics.keys() {
        assert_eq!(case(&j, &format!("gaps in {t}"))["result"], "passed", "{j}");
    }
    let out_text = case(&j, "dropped messages")["out"]
        .as_str()
        .unwrap()
        .to_string();
    assert!(
        out_text.contains(&format!("recorded: {}", s["recorded_messages"])),
        "{out_text}"
    );

    // A run whose controller makes a safe stop (an open LVDT): that check fails, with why.
    let cfg = dir.join("open.toml");
    std::fs::write(&cfg, "[[faults]]\nkind = \"lvdt-open\"\nstart = 0.5\n").unwrap();
    let file = dir.join("stop.xml");
    let o = run_bench(
        &dir.join("stop"),
        &[
            "--mode",
            "lockstep",
            "--duration",
            "1",
            "--config",
            cfg.to_str().unwrap(),
            "--junit",
            file.to_str().unwrap(),
        ],
    );
    let t = text(&o);
    let j = read_junit(&python, &file);
    let c = case(&j, "safe stop");
    assert_eq!(c["result"], "failure", "{j}\n{t}");
    assert_eq!(c["type"], "safe-stop");
    assert!(
        c["message"].as_str().unwrap().contains("invalid-input"),
        "{c}"
    );
    assert!(
        c["text"]
            .as_str()
            .unwrap()
            .contains("final status: invalid-input"),
        "{c}"
    );
    assert!(j["failures"].as_u64() >= Some(1));

    // A file in folders not made yet is written, its folders made.
    let deep = dir.join("not/made/yet/run.xml");
    let o = run_bench(
        &dir.join("deep"),
        &[
            "--mode",
            "lockstep",
            "--duration",
            "0.2",
            "--junit",
            deep.to_str().unwrap(),
        ],
    );
    assert!(o.status.success(), "{}", text(&o));
    assert!(read_junit(&python, &deep)["tests"].as_u64() >= Some(4));

    // A file that cannot be written (a file stands where its folder would be) is refused
    // before the run, naming why.
    std::fs::write(dir.join("blocker"), "a file").unwrap();
    let o = run_bench(
        &dir.join("never"),
        &[
            "--mode",
            "lockstep",
            "--junit",
            dir.join("blocker/run.xml").to_str().unwrap(),
        ],
    );
    assert_eq!(o.status.code(), Some(2), "{}", text(&o));
    assert!(text(&o).contains("is a file, not a folder"), "{}", text(&o));
    assert!(!dir.join("never").join("run.mcap").exists());
    let _ = std::fs::remove_dir_all(&dir);
}

#[test]
#[cfg_attr(
    not(msr_python),
    ignore = "needs python3 with venv (junitparser is installed into one)"
)]
fn a_campaign_is_junit_one_case_per_entry_failed_where_unexpected() {
    let _beside = crate::common::beside_others();
    let python = junit_python();
    let dir = temp_dir("junit-faults");
    let camp = dir.join("camp");
    let file = dir.join("faults.xml");
    let o = run(
        "msr-hil",
        &[
            "faults",
            "--only",
            "lvdt-open,lvdt-noise",
            "--out",
            camp.to_str().unwrap(),
            "--junit",
            file.to_str().unwrap(),
        ],
    );
    assert!(o.status.success(), "{}", text(&o));
    let j = read_junit(&python, &file);
    assert_eq!(j["tests"], 2, "{j}");
    let rows: Vec<Value> =
        serde_json::from_str(&std::fs::read_to_string(camp.join("faults.json")).unwrap()).unwrap();
    for row in &rows {
        let name = row["fault"].as_str().unwrap();
        let expected = if name == "lvdt-open" {
            "detected"
        } else {
            "rides through"
        };
        let c = case(&j, name);
        assert_eq!(c["classname"], "msr-hil.faults.registers");
        assert_eq!(c["result"], "passed", "{c}\n{row}");
        let out = c["out"].as_str().unwrap();
        assert!(out.contains(&format!("expected: {expected}")), "{out}");
        assert!(
            out.contains(&format!("response: {}", row["response"].as_str().unwrap())),
            "{out}"
        );
        assert!(out.contains(&format!("run folder: {}", row["out"].as_str().unwrap())));
    }

    // The same campaign with lvdt-noise's row showing a safe stop (a degradation that
    // should ride through): merged, its case fails with the row's evidence.
    let mut rows = rows;
    let noise = rows
        .iter_mut()
        .find(|r| r["fault"] == "lvdt-noise")
        .unwrap();
    noise["detected"] = true.into();
    noise["response"] = "controller safe stop (sensor-mismatch)".into();
    noise["latency_ms"] = 12.5.into();
    noise["latency_cycles"] = 25.0.into();
    std::fs::write(
        camp.join("faults.json"),
        serde_json::to_string_pretty(&rows).unwrap(),
    )
    .unwrap();
    let file = dir.join("merged.xml");
    let o = run(
        "msr-hil",
        &[
            "faults",
            "--merge",
            camp.to_str().unwrap(),
            "--out",
            dir.join("merged").to_str().unwrap(),
            "--junit",
            file.to_str().unwrap(),
        ],
    );
    assert!(o.status.success(), "{}", text(&o));
    let j = read_junit(&python, &file);
    assert_eq!(
        (j["tests"].as_u64(), j["failures"].as_u64()),
        (Some(2), Some(1)),
        "{j}"
    );
    assert_eq!(case(&j, "lvdt-open")["result"], "passed");
    let c = case(&j, "lvdt-noise");
    assert_eq!(c["result"], "failure", "{c}");
    assert_eq!(c["type"], "unexpected-response");
    let m = c["message"].as_str().unwrap();
    assert!(
        m.contains("rides through") && m.contains("sensor-mismatch"),
        "{m}"
    );
    let ev = c["text"].as_str().unwrap();
    assert!(
        ev.contains("detected: yes, latency 12.5 ms (25 cycles)"),
        "{ev}"
    );
    let _ = std::fs::remove_dir_all(&dir);
}
