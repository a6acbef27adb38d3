//! `msr-hil report` on hostile or corrupt recordings: a real run's `run.mcap`, rewritten
//! with the project's writer so that numbers of `/msr/plant` and `/msr/controller` are NaN
//! or infinite (plant time included). Each must end promptly with a clear message or a
//! report naming the values that were not finite: never a panic, never a loop.

use crate::common;

use crate::common::{TempDir, temp_dir, text};
use msr_hil::mcap_io::writer::RunWriter;
use msr_hil::run_data::RunData;
use msr_shared::wire::{ControllerTelemetry, PlantTruth};
use std::path::{Path, PathBuf};
use std::process::{Command, Stdio};
use std::sync::OnceLock;
use std::time::{Duration, Instant};

/// The longest a report of a 1 s run may take here before it counts as a hang (a report
/// of such a run takes well under a second; this box is loaded).
const PROMPT: Duration = Duration::from_secs(60);

/// One real 1 s lockstep run, recorded once for every test of this file.
fn base() -> &'static (TempDir, RunData) {
    static BASE: OnceLock<(TempDir, RunData)> = OnceLock::new();
    BASE.get_or_init(|| {
        let (dir, out, o) = common::run_with("hostile-base", "lockstep", "1", "");
        assert!(o.status.success(), "{}", text(&o));
        let run = common::recording(&out);
        (dir, run)
    })
}

/// Writes `run` as a run file `path` with the project's writer.
fn write(run: &RunData, path: &Path) {
    let mut w = RunWriter::create(path).unwrap();
    w.write_scenario(run.scenario.as_ref().unwrap()).unwrap();
    for m in &run.sensor {
        w.write(m).unwrap();
    }
    for m in &run.command {
        w.write(m).unwrap();
    }
    for m in &run.controller {
        w.write(m).unwrap();
    }
    for m in &run.plant {
        w.write(m).unwrap();
    }
    for (i, e) in run.events.iter().enumerate() {
        w.write_event(e["t_ns"].as_u64().unwrap_or(0), i as u32, &e.to_string())
            .unwrap();
    }
    w.finish().unwrap();
}

/// Every number of a plant truth set to `v`, plant time too when `time`.
fn poison_plant(p: &mut PlantTruth, v: f64, time: bool) {
    if time {
        p.time_s = v;
    }
    p.q = [v; 2];
    p.qdot = [v; 2];
    p.xm = v;
    p.xmdot = v;
    p.xr = [v; 2];
    p.contact_force = v;
    p.penetration = v;
    p.energy = v;
    p.tau_commanded = [v; 2];
    p.tau_applied = [v; 2];
}

/// Every number of a controller telemetry record set to `v`.
fn poison_controller(c: &mut ControllerTelemetry, v: f64) {
    c.q = [v; 2];
    c.qdot = [v; 2];
    c.xm = v;
    c.xmdot = v;
    c.em = v;
    c.ef = v;
    c.ef_dot = v;
    c.eta_m = v;
    c.xrd1 = v;
    c.xrd1_dot = v;
    c.xr = [v; 2];
    c.er = [v; 2];
    c.rr = [v; 2];
    c.theta_dk = v;
    c.theta_r = [v; 10];
    c.contact = v;
    c.tau_computed = [v; 2];
    c.tau_applied = [v; 2];
}

/// A hostile copy of the base run, made by `poison`, in `<temp>/<name>/run.mcap`.
fn hostile(name: &str, poison: impl FnOnce(&mut RunData)) -> (TempDir, PathBuf) {
    let mut run = base().1.clone();
    poison(&mut run);
    let dir = temp_dir(name);
    let path = dir.join("run.mcap");
    write(&run, &path);
    (dir, path)
}

/// `msr-hil report PATH --out OUT`, killed if it overstays [`PROMPT`]: its output and how
/// long it took.
fn report(path: &Path, out: &Path) -> (std::process::Output, Duration) {
    let start = Instant::now();
    let child = Command::new(common::bin("msr-hil"))
        .args([
            "report",
            path.to_str().unwrap(),
            "--out",
            out.to_str().unwrap(),
        ])
        .stdin(Stdio::null())
        .stdout(Stdio::piped())
        .stderr(Stdio::piped())
        .spawn()
        .unwrap();
    let o = common::wait_timeout(child, PROMPT);
    (o, start.elapsed())
}

/// The report of a hostile recording: prompt, no panic, and either a clear error naming
/// the non-finite values or a report (summary, report.md) that names them.
fn check(name: &str, path: &Path, out: &Path, fields: &[&str]) {
    let (o, took) = report(path, out);
    let t = text(&o);
    eprintln!("{name}: msr-hil report took {:.2} s", took.as_secs_f64());
    assert!(!t.contains("panicked"), "{name}: {t}");
    assert!(o.status.code().is_some(), "{name}: ended by a signal: {t}");
    let stderr = String::from_utf8_lossy(&o.stderr);
    assert!(
        stderr.contains("not finite"),
        "{name}: the non-finite values are named: {t}"
    );
    for f in fields {
        assert!(stderr.contains(f), "{name}: {f} is named: {t}");
    }
    if o.status.success() {
        let report = std::fs::read_to_string(out.join("report.md")).unwrap();
        assert!(report.contains("not finite"), "{name}: {report}");
        for f in fields {
            assert!(report.contains(f), "{name}: {f} in report.md: {report}");
        }
        let s = common::summary(out);
        let nf = s["non_finite"].as_array().expect("summary.non_finite");
        for f in fields {
            assert!(
                nf.iter().any(|e| e["field"]
                    .as_str()
                    .is_some_and(|n| n == *f || n.starts_with(&format!("{f}[")))
                    && e["messages"].as_u64() > Some(0)),
                "{name}: {f} in summary.non_finite: {s}"
            );
        }
        for fig in msr_hil::analysis::FIGURES {
            assert!(out.join("figures").join(fig.file).is_file(), "{}", fig.file);
        }
    }
}

#[test]
fn nan_plant_numbers_are_named_not_a_panic() {
    let _beside = crate::common::beside_others();
    let (dir, path) = hostile("hostile-nan", |r| {
        for p in &mut r.plant {
            poison_plant(p, f64::NAN, false);
        }
    });
    check(
        "NaN plant",
        &path,
        &dir.join("out"),
        &["/msr/plant.xm", "/msr/plant.contact_force"],
    );
}

#[test]
fn infinite_plant_and_controller_numbers_end_promptly() {
    let _beside = crate::common::beside_others();
    let (dir, path) = hostile("hostile-inf", |r| {
        for p in &mut r.plant {
            poison_plant(p, f64::INFINITY, false);
        }
        for c in &mut r.controller {
            poison_controller(c, f64::INFINITY);
        }
    });
    check(
        "+inf plant and controller",
        &path,
        &dir.join("out"),
        &[
            "/msr/plant.xm",
            "/msr/controller.theta_dk",
            "/msr/controller.tau_computed",
        ],
    );
}

#[test]
fn a_few_non_finite_samples_among_good_ones_are_named() {
    let _beside = crate::common::beside_others();
    let (dir, path) = hostile("hostile-few", |r| {
        let n = r.plant.len();
        for p in r.plant.iter_mut().skip(n / 2).take(3) {
            poison_plant(p, f64::NEG_INFINITY, false);
        }
        let n = r.controller.len();
        for c in r.controller.iter_mut().skip(n / 3).take(2) {
            c.em = f64::NAN;
            c.theta_r[4] = f64::INFINITY;
        }
    });
    check(
        "a few",
        &path,
        &dir.join("out"),
        &[
            "/msr/plant.xm",
            "/msr/controller.em",
            "/msr/controller.theta_r",
        ],
    );
}

/// Plant time `v` in every plant truth, and every other plant and controller number `v`.
fn everything(name: &str, v: f64) {
    let (dir, path) = hostile(&format!("hostile-all-{name}"), |r| {
        for p in &mut r.plant {
            poison_plant(p, v, true);
        }
        for c in &mut r.controller {
            poison_controller(c, v);
        }
    });
    check(
        &format!("everything {name}"),
        &path,
        &dir.join("out"),
        &["/msr/plant.time_s"],
    );
}

#[test]
fn nan_plant_time_and_numbers_are_named() {
    let _beside = crate::common::beside_others();
    everything("nan", f64::NAN);
}

#[test]
fn infinite_plant_time_and_numbers_are_named() {
    let _beside = crate::common::beside_others();
    everything("inf", f64::INFINITY);
}

#[test]
fn negative_infinite_plant_time_and_numbers_are_named() {
    let _beside = crate::common::beside_others();
    everything("-inf", f64::NEG_INFINITY);
}

/// Finite but absurd numbers (a plant time of 1e300 s, values of ±f64::MAX): a report,
/// promptly, with nothing called non-finite.
#[test]
fn huge_finite_values_end_promptly() {
    let _beside = crate::common::beside_others();
    let (dir, path) = hostile("hostile-huge", |r| {
        let n = r.plant.len();
        for p in r.plant.iter_mut().skip(n / 2).take(3) {
            p.time_s = 1e300;
            poison_plant(p, f64::MAX, false);
        }
        for c in r.controller.iter_mut().step_by(7) {
            poison_controller(c, -f64::MAX);
        }
    });
    let out = dir.join("out");
    let (o, took) = report(&path, &out);
    eprintln!("huge: msr-hil report took {:.2} s", took.as_secs_f64());
    assert!(o.status.success(), "{}", text(&o));
    assert!(!text(&o).contains("not finite"), "{}", text(&o));
    assert!(common::summary(&out)["non_finite"].is_null());
}
