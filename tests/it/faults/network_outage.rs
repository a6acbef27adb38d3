//! The catalogue's `network-outage` fault: refused without a remote controller, executed
//! by the plant-side bridge with one, and run by the campaign with the loopback remote
//! controller (`msr-hil run --remote-controller loopback`: the controller side on this
//! host, over Zenoh TCP on 127.0.0.1). No root needed.
#![cfg(feature = "remote")]

use crate::common;

use std::time::Duration;

const OUTAGE: &str =
    "[[faults]]\nkind = \"network-outage\"\nname = \"cut\"\nstart = 0.8\nduration_s = 0.3\n";

#[test]
fn a_network_outage_without_a_remote_controller_is_refused_before_anything_starts() {
    let _beside = crate::common::beside_others();
    let dir = common::temp_dir("net-refused");
    let cfg = dir.join("outage.toml");
    std::fs::write(&cfg, format!("[[faults]]\nkind = \"lvdt-stuck\"\n{OUTAGE}")).unwrap();
    let out = dir.join("run");
    let o = common::run_bench(
        &out,
        &["--scenario", "paper", "--config", cfg.to_str().unwrap()],
    );
    let text = common::text(&o);
    assert_eq!(o.status.code(), Some(2), "{text}");
    assert!(
        text.contains("faults[1] (network-outage \"cut\")")
            && text.contains("--remote-controller ENDPOINT")
            && text.contains("--remote-controller loopback"),
        "{text}"
    );
    assert!(!out.exists(), "a refused run made its folder");
    // Nor can it be injected live: no bench process executes it.
    let o = common::run(
        "msr-hil",
        &["fault", "--instance", "nobody-here", "network-outage"],
    );
    let text = common::text(&o);
    assert_eq!(o.status.code(), Some(2), "{text}");
    assert!(text.contains("plant-side bridge"), "{text}");
    // A lockstep run with a loopback remote controller: refused too.
    let o = common::run_bench(
        &out,
        &["--mode", "lockstep", "--remote-controller", "loopback"],
    );
    assert_eq!(o.status.code(), Some(2), "{}", common::text(&o));
}

/// A 2 s loopback run, the link cut from 0.8 s for 0.3 s: the controller (on its own
/// instance, behind two bridges) makes its stale safe stop ~50 ms into the outage, the
/// plant's watchdog disables the amplifiers, and the recording of everything before the
/// cut is complete and readable.
#[test]
fn a_loopback_run_with_an_outage_ends_in_the_stale_stop_with_a_complete_recording() {
    let _one = common::one_at_a_time();
    let dir = common::temp_dir("net-loopback");
    let cfg = dir.join("outage.toml");
    std::fs::write(&cfg, OUTAGE).unwrap();
    let out = dir.join("run");
    // RT settings as the scenario asks (the tests' bench is --no-rt: without SCHED_FIFO
    // the bridges' pollers are starved on this 2-core box and Zenoh drops commands).
    let mut c = std::process::Command::new(common::bin("msr-hil"));
    c.args(["run", "--quiet", "--out"])
        .arg(&out)
        .args(["--scenario", "paper", "--duration", "2", "--config"])
        .arg(&cfg)
        .args(["--remote-controller", "loopback", "--instance"])
        .arg(common::instance("netloop"))
        .stdin(std::process::Stdio::null())
        .stdout(std::process::Stdio::piped())
        .stderr(std::process::Stdio::piped());
    let o = common::wait_timeout(c.spawn().expect("msr-hil run"), Duration::from_secs(90));
    let text = common::text(&o);
    // A lost link is a run that ended badly (exit 1), not bad input.
    assert_eq!(o.status.code(), Some(1), "{text}");
    assert!(text.contains("linked after"), "{text}");
    let ctl_log = std::fs::read_to_string(out.join("controller.log")).unwrap_or_default();
    assert!(
        ctl_log.contains("SAFE STOP") && ctl_log.contains("no new sensor frame"),
        "the controller did not make its stale stop:\n{ctl_log}"
    );

    let rec = common::recording(&out);
    let exited = rec
        .events
        .iter()
        .find(|e| e["kind"] == "child-exited" && e["process"] == "controller")
        .expect("the controller's exit is recorded");
    assert_eq!(exited["status"], "exit code 13", "{exited}");
    // The bridge's fault events, at the window's edges, 0.3 s apart.
    let fault = |state: &str| {
        rec.events
            .iter()
            .find(|e| e["source"] == "bridge" && e["kind"] == "fault" && e["state"] == state)
            .unwrap_or_else(|| panic!("no {state} fault event: {:?}", rec.events))
            .clone()
    };
    let (on, off) = (fault("active"), fault("cleared"));
    assert_eq!(
        (
            on["fault"].as_str(),
            on["target"].as_str(),
            on["name"].as_str()
        ),
        (
            Some("network-outage"),
            Some("network"),
            Some("network-outage")
        )
    );
    let on_ns = on["t_ns"].as_u64().unwrap();
    let off_ns = off["t_ns"].as_u64().unwrap();
    assert_eq!(off_ns - on_ns, 300_000_000, "{on} {off}");
    // No plant or controller fault event: neither acted on it.
    assert!(
        !rec.events
            .iter()
            .any(|e| e["kind"] == "fault" && e["source"] != "bridge"),
        "{:?}",
        rec.events
    );
    // The controller's telemetry stops at the cut (within a few ms: what was in flight).
    let last_tel = rec.controller.last().expect("telemetry before the cut");
    assert!(
        last_tel.header.stamp_ns <= on_ns + 5_000_000,
        "telemetry {} ms after the cut",
        (last_tel.header.stamp_ns as f64 - on_ns as f64) / 1e6
    );
    assert!(
        rec.controller.len() > 1200,
        "only {} telemetry samples before the cut at 0.8 s",
        rec.controller.len()
    );
    // The plant: its watchdog tripped after the cut, and the amplifiers end disabled; its
    // record goes on to the run's end.
    let trip = rec
        .events
        .iter()
        .find(|e| e["source"] == "plant-daemon" && e["kind"] == "watchdog")
        .expect("no watchdog trip");
    assert!(trip["t_ns"].as_u64().unwrap() > on_ns, "{trip}");
    let last = rec.plant.last().expect("truth");
    assert!(
        last.time_s > 1.95,
        "the plant's record ends at {} s",
        last.time_s
    );
    assert_eq!(last.amp_status[0] & msr_shared::wire::amp::ENABLED, 0);
    assert_eq!(last.amp_status[1] & msr_shared::wire::amp::ENABLED, 0);
    // Complete: no sequence gaps on any topic (the outage cut the streams, it did not
    // punch holes in them), and the bridge counted what it dropped.
    let s = common::summary(&out);
    assert_eq!(s["dropped_messages"], 0, "{:#}", s["topics"]);
    let b = common::json_file(&out.join("bridge.json"));
    for leaf in ["sensor-window", "command", "controller-telemetry"] {
        assert!(
            b["streams"][leaf]["outage_dropped"].as_u64().unwrap_or(0) > 0,
            "{leaf}: {b:#}"
        );
    }
    assert_eq!(
        b["streams"]["command"]["received"].as_u64(),
        Some(rec.command.len() as u64),
        "{b:#}"
    );
    assert_eq!(b["outage"]["at_s"], 0.8, "{b:#}");
    println!(
        "loopback outage: {} telemetry, {} commands before the cut; lost to the outage: {} windows, {} commands, {} telemetry",
        rec.controller.len(),
        rec.command.len(),
        b["streams"]["sensor-window"]["outage_dropped"],
        b["streams"]["command"]["outage_dropped"],
        b["streams"]["controller-telemetry"]["outage_dropped"]
    );
}

/// The campaign's entry: `msr-hil faults --only network-outage` runs it with the loopback
/// remote controller; the row reports the stale stop (timed by the controller's log: its
/// stop telemetry was lost with the link) and the plant's watchdog.
#[test]
fn the_campaign_runs_the_network_outage_over_a_loopback_link() {
    let _one = common::one_at_a_time();
    let dir = common::temp_dir("net-campaign");
    let out = dir.join("campaign");
    let o = common::run(
        "msr-hil",
        &[
            "faults",
            "--only",
            "network-outage",
            "--rt",
            "--duration",
            "1.5",
            "--out",
            out.to_str().unwrap(),
        ],
    );
    let text = common::text(&o);
    let rows = common::json_file(&out.join("faults.json"));
    let r = &rows[0];
    assert_eq!(r["fault"], "network-outage", "{rows:#}");
    assert_eq!(r["mode"], "realtime");
    assert_eq!(r["detected"], true, "{r:#}\n{text}");
    let response = r["response"].as_str().unwrap();
    assert!(
        response.contains("controller safe stop (stale-sensor")
            && response.contains("plant watchdog"),
        "{response}"
    );
    // The stale rule: 100 cycles at 2 kHz after the last window (a few more on a loaded box).
    let ms = r["latency_ms"].as_f64().unwrap();
    assert!((45.0..150.0).contains(&ms), "latency {ms} ms: {r:#}");
    let active = r["active_s"].as_f64().unwrap();
    assert!((0.3..0.45).contains(&active), "activation at {active} s");
    assert!(
        r["safe_stop"]
            .as_str()
            .is_some_and(|s| s.contains("no new sensor frame")),
        "{r:#}"
    );
    assert_eq!(r["data_complete"], true, "{r:#}");
    assert_eq!(o.status.code(), Some(0), "{text}");
}
