//! Fault injection with the real processes, one test per class (sensor, amplifier, link,
//! process, timing): each declares `[[faults]]` in a scenario override, runs `msr-hil run`,
//! and checks from run.mcap that the fault was activated and recorded, detected, and
//! answered as documented (docs/src/faults.md). Bounds are in control cycles, or
//! generous wall-clock bounds where the response is a timeout.

use crate::common::*;
use msr_hil::recording::run_data::RunData;
use msr_shared::wire::{ControllerStatus, amp};
use std::time::Duration;

/// Plant time of the first fault event in `state`, and the event.
fn fault_event(run: &RunData, state: &str) -> Option<serde_json::Value> {
    run.events
        .iter()
        .find(|e| e["kind"] == "fault" && e["state"] == state)
        .cloned()
}

/// The first controller cycle (telemetry seq) with a safe-stop status, and the status.
fn safe_stop(run: &RunData) -> Option<(u64, ControllerStatus)> {
    run.controller.iter().find_map(|c| {
        let s = ControllerStatus::from_code(c.status)?;
        s.is_safe_stop().then_some((c.header.seq, s))
    })
}

const LOCKSTEP_AT_CONTACT: &str = "start = \"first-contact\"\ndelay_s = 0.05\nduration_s = 0.5\n";

#[test]
fn sensor_faults_are_detected_within_bounded_cycles_and_recorded() {
    let _beside = crate::common::beside_others();
    // Stuck resolver while the arm pushes the mass: the measured tip leaves the mass the
    // LVDT shows still pushed, and the cross-check stops within a few cycles.
    let (_dir, out, o) = run_with(
        "fault-resolver-stuck",
        "lockstep",
        "1.5",
        &format!("[[faults]]\nkind = \"resolver-stuck\"\njoint = 1\n{LOCKSTEP_AT_CONTACT}"),
    );
    assert_eq!(
        o.status.code(),
        Some(1),
        "a safe stop is a failed run:\n{}",
        text(&o)
    );
    let run = recording(&out);
    let on = fault_event(&run, "active").expect("activation event recorded");
    assert_eq!(on["fault"], "resolver-stuck");
    assert_eq!(on["source"], "plant-daemon");
    let t_on = on["plant_time_s"].as_f64().unwrap();
    let k_on = (t_on / 0.5e-3).round() as u64;
    let (k_stop, status) = safe_stop(&run).expect("the controller safe-stopped");
    assert_eq!(status, ControllerStatus::SensorMismatch);
    assert!(
        k_stop > k_on && k_stop <= k_on + 20,
        "stuck resolver detected at cycle {k_stop}, fault active from {k_on}"
    );
    // The active bit is in the plant truth while the fault is on, and the fault clears.
    assert!(run.plant.iter().any(|p| p.active_faults == 1));
    assert!(run.plant.first().unwrap().active_faults == 0);
    assert!(fault_event(&run, "cleared").is_some(), "clearing recorded");
    let s = summary(&out);
    assert_eq!(s["safe_stop"], "sensor-mismatch", "{s}");
    let log = std::fs::read_to_string(out.join("controller.log")).unwrap();
    assert!(log.contains("resolvers and LVDT disagree"), "{log}");

    // A dropped-out elbow resolver barely moves the tip along X1, so the cross-check is
    // slow there; the frozen rule catches it through the base joint and the mass.
    let (_dir, out, _) = run_with(
        "fault-resolver-dropout",
        "lockstep",
        "1.5",
        &format!("[[faults]]\nkind = \"resolver-dropout\"\njoint = 2\n{LOCKSTEP_AT_CONTACT}"),
    );
    let run = recording(&out);
    let k_on = (fault_event(&run, "active").unwrap()["plant_time_s"]
        .as_f64()
        .unwrap()
        / 0.5e-3)
        .round() as u64;
    let (k_stop, status) = safe_stop(&run).unwrap();
    assert_eq!(status, ControllerStatus::InvalidInput);
    assert!(k_stop > k_on && k_stop <= k_on + 45, "{k_stop} vs {k_on}");
    let log = std::fs::read_to_string(out.join("controller.log")).unwrap();
    assert!(log.contains("resolver 2 register frozen"), "{log}");

    // Open-circuit LVDT: caught by the mass-speed check on the very next frame.
    let (_dir, out, _) = run_with(
        "fault-lvdt-open",
        "lockstep",
        "1.5",
        &format!("[[faults]]\nkind = \"lvdt-open\"\n{LOCKSTEP_AT_CONTACT}"),
    );
    let run = recording(&out);
    let t_on = fault_event(&run, "active").unwrap()["plant_time_s"]
        .as_f64()
        .unwrap();
    let k_on = (t_on / 0.5e-3).round() as u64;
    let (k_stop, status) = safe_stop(&run).unwrap();
    assert_eq!(status, ControllerStatus::InvalidInput);
    assert!(k_stop > k_on && k_stop <= k_on + 3, "{k_stop} vs {k_on}");
    // The controller saw the rail: the frame it stopped on holds it.
    let f = run
        .sensor
        .iter()
        .find(|f| f.header.seq == run.controller[k_stop as usize].sensor_seq);
    assert_eq!(f.map(|f| f.lvdt_code), Some(i16::MAX));
}

/// Issue 12's target: a reversed resolver (the measured tip retreats while the arm
/// advances) is caught by the cross-check within 20 cycles, before the contact force
/// reaches 1000 N (it reached 5772 N when only the singularity check caught it, after
/// 1222 cycles).
#[test]
fn a_reversed_resolver_is_caught_by_the_cross_check_before_the_force_builds() {
    let _beside = crate::common::beside_others();
    let (_dir, out, o) = run_with(
        "fault-resolver-reversed",
        "lockstep",
        "1.5",
        &format!("[[faults]]\nkind = \"resolver-reversed\"\njoint = 1\n{LOCKSTEP_AT_CONTACT}"),
    );
    assert_eq!(o.status.code(), Some(1), "{}", text(&o));
    let run = recording(&out);
    let t_on = fault_event(&run, "active").unwrap()["plant_time_s"]
        .as_f64()
        .unwrap();
    let k_on = (t_on / 0.5e-3).round() as u64;
    let (k_stop, status) = safe_stop(&run).unwrap();
    assert_eq!(status, ControllerStatus::SensorMismatch);
    assert!(k_stop > k_on && k_stop <= k_on + 20, "{k_stop} vs {k_on}");
    let t_stop = t_on + (k_stop - k_on) as f64 * 0.5e-3;
    let peak = run
        .plant
        .iter()
        .filter(|p| p.time_s >= t_on && p.time_s <= t_stop + 0.01)
        .map(|p| p.contact_force)
        .fold(0.0, f64::max);
    assert!(peak < 1000.0, "peak contact force {peak} N up to the stop");
}

#[test]
fn an_amplifier_trip_is_seen_in_the_status_bits_and_stops_the_controller() {
    let _beside = crate::common::beside_others();
    let (_dir, out, o) = run_with(
        "fault-amp-trip",
        "lockstep",
        "1.5",
        "[[faults]]\nkind = \"amp-trip\"\njoint = 2\nstart = \"contact-force\"\nforce_n = 50\n",
    );
    assert_eq!(o.status.code(), Some(1));
    let run = recording(&out);
    let on = fault_event(&run, "active").expect("activation");
    let k_on = (on["plant_time_s"].as_f64().unwrap() / 0.5e-3).round() as u64;
    // The first frame with the trip bits, on joint 2 only.
    let f = run
        .sensor
        .iter()
        .find(|f| f.amp_status[1] & amp::TRIP != 0)
        .expect("TRIP bit reported");
    assert!(f.amp_status[1] & amp::FAULT != 0);
    assert_eq!(f.amp_status[0] & amp::FAULT, 0, "joint 1 not tripped");
    let (k_stop, status) = safe_stop(&run).unwrap();
    assert_eq!(status, ControllerStatus::AmplifierFault);
    assert!(k_stop <= k_on + 2, "{k_stop} vs {k_on}");
    // The tripped amplifier delivers nothing from then on.
    assert!(
        run.plant
            .iter()
            .filter(|p| p.header.seq > f.header.seq)
            .all(|p| p.tau_applied[1] == 0.0)
    );
    let peak_force = run
        .plant
        .iter()
        .map(|p| p.contact_force)
        .fold(0.0, f64::max);
    assert!(peak_force > 50.0, "started on contact force > 50 N");
}

#[test]
fn link_faults_lost_frames_stop_the_controller_and_duplicates_ride_through() {
    let _beside = crate::common::beside_others();
    // All frames lost for 1 s: the controller's stale rule (100 cycles), not plant-gone.
    let (_dir, out, o) = run_with(
        "fault-sensor-drop",
        "realtime",
        "2.0",
        "[[faults]]\nkind = \"sensor-drop\"\nstart = 0.5\nduration_s = 1.0\n",
    );
    assert_eq!(o.status.code(), Some(1));
    let run = recording(&out);
    let (_, status) = safe_stop(&run).expect("safe stop");
    assert_eq!(status, ControllerStatus::StaleSensor);
    let stop = run
        .events
        .iter()
        .find(|e| e["source"] == "controller" && e["kind"] == "stop")
        .unwrap();
    assert_eq!(stop["status"], "stale-sensor", "the plant is alive: {stop}");
    let gaps = run.stats()[msr_hil::recording::run_data::topics::SENSOR].gaps;
    assert!(gaps > 1000, "the lost frames show as sensor gaps: {gaps}");
    assert_eq!(
        run.stats()[msr_hil::recording::run_data::topics::PLANT].gaps,
        0
    );
    assert!(summary(&out)["safe_stop"].is_string());

    // Every frame twice, in steady contact (the approach overshoot of the paper run sits
    // at the LVDT's rail, where any disturbance can trip the rail rule): the controller
    // sees each sequence number once as fresh and the repeat as not new; the loop runs on.
    let (_dir, out, o) = run_with(
        "fault-sensor-dup",
        "realtime",
        "1.5",
        "[[faults]]\nkind = \"sensor-duplicate\"\nstart = 0.8\nduration_s = 0.5\n",
    );
    let run = recording(&out);
    assert!(fault_event(&run, "active").is_some());
    assert!(safe_stop(&run).is_none(), "{}", text(&o));
    assert!(summary(&out)["safe_stop"].is_null());
    assert!(run.plant.last().unwrap().time_s > 1.45, "ran to the end");
    let seqs: Vec<u64> = run.sensor.iter().map(|f| f.header.seq).collect();
    assert!(seqs.windows(2).any(|w| w[0] == w[1]), "duplicates recorded");
}

#[test]
fn process_faults_killed_controller_trips_the_watchdog_killed_plant_stops_the_controller() {
    let _beside = crate::common::beside_others();
    let (_dir, out, o) = run_with(
        "fault-ctrl-kill",
        "realtime",
        "2.5",
        "[[faults]]\nkind = \"controller-kill\"\nstart = 0.6\n",
    );
    assert_eq!(o.status.code(), Some(1));
    assert!(
        text(&o).contains("killed by an injected fault"),
        "{}",
        text(&o)
    );
    let run = recording(&out);
    let kill = fault_event(&run, "active").expect("kill event");
    assert_eq!(kill["source"], "bench");
    let wd = run
        .events
        .iter()
        .find(|e| e["kind"] == "watchdog")
        .expect("the plant's watchdog tripped");
    let silent = wd["silent_s"].as_f64().unwrap();
    assert!(
        (0.25..0.6).contains(&silent),
        "tripped after {silent} s of silence (timeout 0.25 s)"
    );
    // The plant ran on to the end with the amplifiers latched and no torque.
    let t_trip = wd["plant_time_s"].as_f64().unwrap();
    let last = run.plant.last().unwrap();
    assert!(last.time_s > 2.4, "the plant kept running: {}", last.time_s);
    let after: Vec<_> = run
        .plant
        .iter()
        .filter(|p| p.time_s > t_trip + 0.01)
        .collect();
    assert!(after.len() > 1000);
    assert!(after.iter().all(|p| p.tau_applied == [0.0, 0.0]));
    assert!(after.iter().all(|p| p.amp_status[0] & amp::WATCHDOG != 0));
    // Unforced, the mass heads back toward x0: its spring force points there and it
    // ends closer to x0 than its farthest excursion after the trip.
    let x0 = 0.202;
    let far = after.iter().map(|p| (p.xm - x0).abs()).fold(0.0, f64::max);
    assert!(
        (last.xm - x0).abs() < far,
        "xm end {} vs farthest {far}",
        last.xm
    );
    assert!(summary(&out)["amp_fault"] == "watchdog");

    // Killed plant: the controller safe-stops (stale frames refined to plant-gone, exit 16)
    // and the bench still writes a readable run.mcap and the summary.
    let (_dir, out, o) = run_with(
        "fault-plant-kill",
        "realtime",
        "2.0",
        "[[faults]]\nkind = \"plant-kill\"\nstart = 0.6\n",
    );
    assert_eq!(o.status.code(), Some(1));
    let all = text(&o);
    assert!(
        all.contains("plant-daemon was killed by an injected fault"),
        "{all}"
    );
    let log = std::fs::read_to_string(out.join("controller.log")).unwrap();
    assert!(
        log.contains("SAFE STOP") && log.contains("the plant vanished"),
        "{log}"
    );
    let run = recording(&out);
    let stop = run
        .events
        .iter()
        .find(|e| e["source"] == "controller" && e["kind"] == "stop")
        .expect("controller stop event");
    assert_eq!(stop["status"], "plant-gone");
    assert!(
        run.events.iter().any(|e| e["kind"] == "child-exited"
            && e["process"] == "controller"
            && e["status"] == "exit code 16"),
        "controller exit code 16 recorded"
    );
    assert!(out.join("summary.json").is_file());

    // Stalled controller (SIGSTOP 0.5 s): the watchdog trips during the stall; after
    // SIGCONT the controller sees the latched amplifiers and safe-stops (exit 19).
    let (_dir, out, _) = run_with(
        "fault-ctrl-stall",
        "realtime",
        "2.0",
        "[[faults]]\nkind = \"controller-stall\"\nstart = 0.6\nduration_s = 0.5\n",
    );
    let run = recording(&out);
    assert!(fault_event(&run, "cleared").is_some(), "SIGCONT recorded");
    assert!(run.events.iter().any(|e| e["kind"] == "watchdog"));
    let (_, status) = safe_stop(&run).expect("safe stop after the stall");
    assert_eq!(status, ControllerStatus::AmplifierFault);
    assert!(run.events.iter().any(|e| e["kind"] == "child-exited"
        && e["process"] == "controller"
        && e["status"] == "exit code 19"));
}

#[test]
fn timing_faults_overruns_are_counted_and_the_loop_keeps_running() {
    let _beside = crate::common::beside_others();
    let (_dir, out, o) = run_with(
        "fault-overrun",
        "realtime",
        "2.0",
        "[[faults]]\nkind = \"compute-overrun\"\nus = 700\nstart = 0.8\nduration_s = 0.5\n",
    );
    let run = recording(&out);
    let on = fault_event(&run, "active").expect("activation");
    assert_eq!(on["fault"], "compute-overrun");
    assert!(fault_event(&run, "cleared").is_some());
    let slow = run
        .controller
        .iter()
        .filter(|c| c.compute_ns >= 700_000)
        .count();
    assert!(slow > 100, "{slow} cycles took the injected 700 µs");
    let overruns = run.controller.last().unwrap().overruns;
    assert!(overruns > 100, "overruns counted: {overruns}");
    // With the default policy (count) the loop rides it out to the end of the run.
    assert!(safe_stop(&run).is_none(), "{}", text(&o));
    assert!(run.plant.last().unwrap().time_s > 1.9);
    assert_eq!(summary(&out)["deadline_misses"].as_u64(), Some(overruns));
}

#[test]
fn live_injection_into_a_running_bench_is_applied_and_recorded() {
    let _beside = crate::common::beside_others();
    let dir = temp_dir("fault-live");
    let out = dir.join("run");
    let inst = instance("live");
    let mut bench = spawn_bench(
        &out,
        &[
            "--scenario",
            "paper",
            "--mode",
            "realtime",
            "--duration",
            "2.5",
            "--instance",
            &inst,
        ],
    );
    let sent = live_fault(
        &inst,
        &["lvdt-open", "rail=low", "--duration", "0.2"],
        Duration::from_secs(2),
    );
    let st = bench.wait().unwrap();
    assert!(sent.is_some(), "msr-hil fault never reached the bench");
    assert_eq!(st.code(), Some(1), "the safe stop makes the run fail");
    let data = recording(&out);
    let on = fault_event(&data, "active").expect("live activation recorded");
    assert_eq!(on["live"], true);
    assert_eq!(on["fault"], "lvdt-open");
    assert!(
        data.plant.iter().any(|p| p.active_faults != 0),
        "slot bit in the truth"
    );
    assert!(
        data.sensor.iter().any(|f| f.lvdt_code == i16::MIN),
        "low rail latched"
    );
    let (_, status) = safe_stop(&data).expect("safe stop");
    assert_eq!(status, ControllerStatus::InvalidInput);
    // A bad live request is refused with the field named.
    let o = run(
        "msr-hil",
        &["fault", "--instance", &inst, "lvdt-open", "rail=middle"],
    );
    assert_eq!(o.status.code(), Some(2));
    assert!(text(&o).contains("rail"), "{}", text(&o));
}

/// A live fault while all 8 live slots hold active faults is not taken, and `msr-hil
/// fault` says so (exit 1, naming the reason and `--clear`) instead of "injected"; the
/// plant records the refusal. Cleared, the slots take faults again; a clear with nothing
/// to clear says so too.
#[test]
fn a_ninth_live_fault_is_refused_and_the_user_told() {
    let _beside = crate::common::beside_others();
    let dir = temp_dir("fault-live-full");
    let out = dir.join("run");
    let inst = instance("livefull");
    let mut bench = spawn_bench(
        &out,
        &[
            "--scenario",
            "paper",
            "--mode",
            "realtime",
            "--duration",
            "5",
            "--instance",
            &inst,
        ],
    );
    // A fault that changes nothing: unity gain, no offset.
    let fault = |extra: &[&str]| {
        let mut a = vec!["fault", "--instance", &inst, "amp-gain", "gain=1"];
        a.extend_from_slice(extra);
        run("msr-hil", &a)
    };
    let first = live_fault(&inst, &["amp-gain", "gain=1"], Duration::from_secs(5))
        .expect("msr-hil fault never reached the bench");
    assert!(
        String::from_utf8_lossy(&first.stdout).contains("injected amp-gain"),
        "{}",
        text(&first)
    );
    for _ in 1..8 {
        let o = fault(&[]);
        assert!(o.status.success(), "{}", text(&o));
    }
    let o = fault(&[]);
    let t = text(&o);
    assert_eq!(o.status.code(), Some(1), "{t}");
    assert!(!t.contains("injected"), "{t}");
    assert!(
        t.contains("refused") && t.contains("slots") && t.contains("--clear"),
        "{t}"
    );
    let o = fault(&["--clear"]);
    assert!(o.status.success(), "{}", text(&o));
    assert!(
        String::from_utf8_lossy(&o.stdout).contains("cleared amp-gain"),
        "{}",
        text(&o)
    );
    let o = fault(&[]);
    assert!(
        o.status.success(),
        "a cleared slot is free again: {}",
        text(&o)
    );
    let o = fault(&["--clear"]);
    assert!(o.status.success(), "{}", text(&o));
    let o = fault(&["--clear"]);
    assert_eq!(o.status.code(), Some(1), "{}", text(&o));
    assert!(text(&o).contains("nothing cleared"), "{}", text(&o));
    let st = bench.wait().unwrap();
    assert!(st.success(), "harmless faults leave the run whole");
    let data = recording(&out);
    let refused: Vec<_> = data
        .events
        .iter()
        .filter(|e| e["kind"] == "fault" && e["state"] == "refused")
        .collect();
    assert_eq!(
        refused.len(),
        2,
        "the ninth and the empty clear: {refused:?}"
    );
    assert_eq!(refused[0]["fault"], "amp-gain");
    assert!(refused[0]["request_ns"].is_u64());
    let _ = std::fs::remove_dir_all(&dir);
}
