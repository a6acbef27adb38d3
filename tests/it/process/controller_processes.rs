//! The real `plant-daemon` and `controller` binaries in closed loop over iceoryx2: the
//! paper's 10 s experiment in lockstep (adaptive law converges, PD keeps a spring-load
//! bias) and a few seconds in realtime (behaviour, not timing).

use crate::common::*;
use msr_shared::config::TimeMode;
use msr_shared::services::{BenchServices, RECORDER_BUFFER, ServiceNames, create_node, subscriber};
use msr_shared::wire::{ControllerStatus, ControllerTelemetry, PlantTruth};
use std::time::Duration;

/// What the test records of a run.
struct Recorded {
    truth: Vec<PlantTruth>,
    tel: Vec<ControllerTelemetry>,
    plant: std::process::Output,
    controller: std::process::Output,
}

fn run_pair(test: &str, scenario: &str, mode: TimeMode, duration: f64, extra: &[&str]) -> Recorded {
    let inst = instance(test);
    let names = ServiceNames::new(&inst).unwrap();
    let node = create_node(&format!("rec-{inst}")).unwrap();
    let services = BenchServices::open(&node, &names, mode).unwrap();
    let truth_sub = subscriber(&services.plant_truth, RECORDER_BUFFER, "truth").unwrap();
    let tel_sub = subscriber(&services.controller_telemetry, RECORDER_BUFFER, "tel").unwrap();
    let d = duration.to_string();
    let mut args = vec![
        "--scenario",
        scenario,
        "--instance",
        &inst,
        "--mode",
        mode.name(),
        "--duration",
        &d,
    ];
    args.extend_from_slice(extra);
    let plant = spawn("plant-daemon", &args);
    let mut cargs = vec![
        "--scenario",
        scenario,
        "--instance",
        &inst,
        "--mode",
        mode.name(),
    ];
    cargs.extend_from_slice(extra);
    let mut ctrl = spawn("controller", &cargs);
    let mut truth = Vec::new();
    let mut tel = Vec::new();
    let start = std::time::Instant::now();
    let mut plant = Some(plant);
    let mut plant_out = None;
    loop {
        while let Ok(Some(s)) = truth_sub.receive() {
            truth.push(*s.payload());
        }
        while let Ok(Some(s)) = tel_sub.receive() {
            tel.push(*s.payload());
        }
        if let Some(p) = plant.as_mut()
            && p.try_wait().unwrap().is_some()
        {
            plant_out = Some(plant.take().unwrap().wait_with_output().unwrap());
        }
        if plant_out.is_some() && ctrl.try_wait().unwrap().is_some() {
            break;
        }
        if start.elapsed() > Duration::from_secs_f64(duration * 3.0 + 60.0) {
            let _ = ctrl.kill();
            if let Some(mut p) = plant.take() {
                let _ = p.kill();
            }
            panic!("the pair did not finish in time");
        }
        std::thread::sleep(Duration::from_millis(1));
    }
    while let Ok(Some(s)) = truth_sub.receive() {
        truth.push(*s.payload());
    }
    while let Ok(Some(s)) = tel_sub.receive() {
        tel.push(*s.payload());
    }
    let controller = ctrl.wait_with_output().unwrap();
    Recorded {
        truth,
        tel,
        plant: plant_out.unwrap(),
        controller,
    }
}

/// Peak |em|, |er1|, |er2| over the last `window_s` of plant time, from the TRUE states
/// (plant truth) with xrd1 from the controller telemetry of the same cycle.
fn steady_errors(r: &Recorded, xmd: f64, xrd2: f64, window_s: f64) -> (f64, f64, f64, f64) {
    let t_end = r.truth.last().unwrap().time_s;
    let mut em: f64 = 0.0;
    let mut er1: f64 = 0.0;
    let mut er2: f64 = 0.0;
    let mut contact = 0usize;
    let mut n = 0usize;
    let by_seq: std::collections::HashMap<u64, &ControllerTelemetry> =
        r.tel.iter().map(|t| (t.sensor_seq, t)).collect();
    for p in r.truth.iter().filter(|p| p.time_s >= t_end - window_s) {
        let Some(t) = by_seq.get(&p.header.seq) else {
            continue;
        };
        em = em.max((xmd - p.xm).abs());
        er1 = er1.max((t.xrd1 - p.xr[0]).abs());
        er2 = er2.max((xrd2 - p.xr[1]).abs());
        n += 1;
        if p.contact_force > 0.0 {
            contact += 1;
        }
    }
    assert!(n > 100, "too few matched samples in the window: {n}");
    (em, er1, er2, contact as f64 / n as f64)
}

#[test]
fn lockstep_paper_experiment_converges_and_pd_keeps_a_bias() {
    let _beside = crate::common::beside_others();
    let r = run_pair("ls-paper", "paper", TimeMode::Lockstep, 10.0, &["--no-rt"]);
    assert!(r.plant.status.success(), "plant: {}", text(&r.plant));
    assert!(
        r.controller.status.success(),
        "controller: {}",
        text(&r.controller)
    );
    assert_eq!(
        r.tel.len(),
        20_001,
        "one telemetry sample per cycle, including the final one"
    );
    assert_eq!(
        r.truth.len(),
        20_001,
        "one truth sample per frame k = 0..=20000"
    );
    let last = r.tel.last().unwrap();
    assert_eq!(
        ControllerStatus::from_code(last.status),
        Some(ControllerStatus::Finished)
    );
    let first_contact = r
        .truth
        .iter()
        .find(|p| p.contact_force > 0.0)
        .map(|p| p.time_s);
    assert!(first_contact.is_some(), "the robot never reached the mass");
    let (em, er1, er2, contact) = steady_errors(&r, 0.232, 0.370, 2.0);
    println!(
        "paper lockstep: first contact {first_contact:?} s, last 2 s: |em| {em:.3e} |er1| {er1:.3e} |er2| {er2:.3e} contact {contact:.3}"
    );
    assert_eq!(contact, 1.0, "contact must be permanent over the last 2 s");
    assert!(em < 20e-6, "|em| = {em:e} m");
    assert!(er1 < 20e-6, "|er1| = {er1:e} m");
    assert!(er2 < 50e-6, "|er2| = {er2:e} m");
    let thdk = last.theta_dk;
    let truth = 1500.0 / 3.0e5;
    assert!(
        (thdk - truth).abs() / truth < 0.05,
        "θ̂dk = {thdk}, true {truth}"
    );

    let pd = run_pair(
        "ls-pd",
        "pd-baseline",
        TimeMode::Lockstep,
        10.0,
        &["--no-rt"],
    );
    assert!(
        pd.controller.status.success(),
        "controller: {}",
        text(&pd.controller)
    );
    let (em_pd, _, _, _) = steady_errors(&pd, 0.232, 0.370, 2.0);
    println!("pd lockstep: last 2 s |em| {em_pd:.3e}");
    assert!(
        em_pd > 0.5e-3,
        "the PD law should leave a millimetre-scale mass error, got {em_pd:e} m"
    );
}

#[test]
fn realtime_pair_runs_and_reaches_contact() {
    let _beside = crate::common::beside_others();
    let r = run_pair("rt-paper", "paper", TimeMode::Realtime, 3.0, &[]);
    assert!(r.plant.status.success(), "plant: {}", text(&r.plant));
    assert!(
        r.controller.status.success(),
        "controller: {}",
        text(&r.controller)
    );
    let out = text(&r.controller);
    assert!(
        out.contains("RT:"),
        "the controller must say what RT settings it got: {out}"
    );
    let cycles = r.tel.len();
    // 3 s at 2 kHz is 6000 cycles; allow for start-up and this VM's stalls, but the loop
    // must have run for most of the run.
    assert!(cycles > 4000, "only {cycles} cycles in a 3 s realtime run");
    assert!(
        r.tel.iter().all(|t| {
            let s = ControllerStatus::from_code(t.status);
            s == Some(ControllerStatus::Running) || s == Some(ControllerStatus::Finished)
        }),
        "no safe stop in a healthy realtime run"
    );
    // Stamps are monotonic and every cycle saw a sample no older than it.
    for w in r.tel.windows(2) {
        assert!(w[1].read_ns > w[0].read_ns && w[1].header.seq == w[0].header.seq + 1);
    }
    assert!(r.tel.iter().all(|t| t.sample_age_ns >= 0));
    assert!(
        r.truth.iter().any(|p| p.contact_force > 0.0),
        "the robot never reached the mass in realtime"
    );
}
