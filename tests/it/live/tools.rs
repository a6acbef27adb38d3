//! Live tuning, the live views and replay against real processes (lockstep runs).

use crate::common::{
    free_port, instance, poll, recording, run, run_bench, signal, spawn, spawn_bench, streams,
    temp_dir, wait_timeout,
};
use msr_hil::mcap_io::reader::read_run;
use msr_hil::mcap_io::schemas::CdrMessage;
use msr_shared::wire::ControllerTelemetry;
use std::io::Read;
use std::net::TcpListener;
use std::time::{Duration, Instant};
use tungstenite::Message;
use tungstenite::client::IntoClientRequest;

fn tune(inst: &str, args: &[&str]) -> (i32, String, String) {
    let mut a = vec!["tune", "--instance", inst];
    a.extend_from_slice(args);
    let o = run("msr-hil", &a);
    let (out, err) = streams(&o);
    (o.status.code().unwrap_or(-1), out, err)
}

/// The cycle of a `tune set` answer's `applied at cycle N`.
fn applied_cycle(set_out: &str) -> u64 {
    set_out
        .lines()
        .find_map(|l| l.strip_prefix("applied at cycle "))
        .and_then(|c| c.trim().parse().ok())
        .unwrap_or_else(|| panic!("no ack cycle in {set_out}"))
}

fn value_of(get_out: &str, name: &str) -> f64 {
    get_out
        .lines()
        .find_map(|l| {
            let (n, v) = l.split_once('=')?;
            (n.trim() == name).then(|| v.trim().parse::<f64>().ok())?
        })
        .unwrap_or_else(|| panic!("no {name} in:\n{get_out}"))
}

type Ws = tungstenite::WebSocket<tungstenite::stream::MaybeTlsStream<std::net::TcpStream>>;

fn connect_foxglove(port: u16) -> Ws {
    let start = Instant::now();
    loop {
        let mut req = format!("ws://127.0.0.1:{port}")
            .into_client_request()
            .expect("request");
        req.headers_mut().insert(
            "Sec-WebSocket-Protocol",
            "foxglove.websocket.v1".parse().expect("header"),
        );
        match tungstenite::connect(req) {
            Ok((ws, resp)) => {
                assert_eq!(
                    resp.headers()
                        .get("Sec-WebSocket-Protocol")
                        .and_then(|v| v.to_str().ok()),
                    Some("foxglove.websocket.v1"),
                    "the server must accept the Foxglove subprotocol"
                );
                if let tungstenite::stream::MaybeTlsStream::Plain(s) = ws.get_ref() {
                    s.set_read_timeout(Some(Duration::from_secs(10)))
                        .expect("timeout");
                }
                return ws;
            }
            Err(e) => {
                assert!(
                    start.elapsed() < Duration::from_secs(20),
                    "cannot connect to the live server: {e}"
                );
                std::thread::sleep(Duration::from_millis(50));
            }
        }
    }
}

fn read_json(ws: &mut Ws) -> serde_json::Value {
    loop {
        match ws.read().expect("read") {
            Message::Text(t) => return serde_json::from_str(t.as_str()).expect("json"),
            Message::Binary(_) => continue,
            _ => continue,
        }
    }
}

/// The Foxglove handshake: serverInfo, advertise with the MCAP's schemas, then binary
/// message frames for a subscription. Returns a decoded telemetry record.
fn foxglove_session(port: u16) -> ControllerTelemetry {
    let mut ws = connect_foxglove(port);
    let info = read_json(&mut ws);
    assert_eq!(info["op"], "serverInfo", "{info}");
    let adv = read_json(&mut ws);
    assert_eq!(adv["op"], "advertise", "{adv}");
    let channels = adv["channels"].as_array().expect("channels");
    let ctrl = channels
        .iter()
        .find(|c| c["topic"] == "/msr/controller")
        .expect("controller channel");
    assert_eq!(ctrl["encoding"], "cdr");
    assert_eq!(ctrl["schemaEncoding"], "ros2msg");
    assert_eq!(ctrl["schemaName"], "msr_hil/msg/ControllerTelemetry");
    assert!(
        ctrl["schema"]
            .as_str()
            .unwrap_or("")
            .contains("float64[2] tau_applied"),
        "{ctrl}"
    );
    assert!(channels.iter().any(|c| c["topic"] == "/msr/plant"));
    let channel = ctrl["id"].as_u64().expect("id");
    let sub = serde_json::json!({"op": "subscribe",
        "subscriptions": [{"id": 7, "channelId": channel}]});
    ws.send(Message::text(sub.to_string())).expect("subscribe");
    let start = Instant::now();
    let t = loop {
        assert!(
            start.elapsed() < Duration::from_secs(15),
            "no message frame"
        );
        if let Message::Binary(b) = ws.read().expect("read frame") {
            assert_eq!(b[0], 0x01, "opcode");
            assert_eq!(u32::from_le_bytes(b[1..5].try_into().unwrap()), 7);
            let stamp = u64::from_le_bytes(b[5..13].try_into().unwrap());
            let t = ControllerTelemetry::decode(&b[13..]).expect("CDR telemetry");
            assert_eq!(stamp, t.header.stamp_ns, "frame timestamp = header stamp");
            break t;
        }
    };
    let unsub = serde_json::json!({"op": "unsubscribe", "subscriptionIds": [7]});
    ws.send(Message::text(unsub.to_string()))
        .expect("unsubscribe");
    let _ = ws.close(None);
    t
}

/// The plain lines of `msr-hil watch`: at least three with telemetry, each short (the
/// figures in at most 200 characters, then the new events, briefly), with the run's figures.
fn check_watch_lines(out: &str) {
    let dash: Vec<&str> = out.lines().filter(|l| l.contains(" cycle ")).collect();
    assert!(
        dash.len() >= 3,
        "the dashboard printed {} lines:\n{out}",
        dash.len()
    );
    for l in &dash {
        let figures = l.split("  events: ").next().unwrap_or_default();
        assert!(figures.chars().count() <= 200, "long line: {l}");
        assert!(l.chars().count() <= 350, "long line: {l}");
        assert!(l.starts_with("t ") && l.contains(" s  cycle "), "{l}");
    }
    assert!(
        dash.iter()
            .any(|l| l.contains("faults 0x0") && l.contains("contact yes")),
        "{out}"
    );
}

/// The tuning events of a run, in order.
fn tuning_events(data: &msr_hil::run_data::RunData) -> Vec<&serde_json::Value> {
    data.events
        .iter()
        .filter(|e| e["kind"] == "tuning")
        .collect()
}

/// Every cycle from `cycle` on (by cycle number) applied torques within `limit`.
fn assert_torque_within_from(data: &msr_hil::run_data::RunData, cycle: u64, limit: [f64; 2]) {
    let after: Vec<_> = data
        .controller
        .iter()
        .filter(|t| t.header.seq >= cycle)
        .collect();
    assert!(!after.is_empty(), "no telemetry after cycle {cycle}");
    if let Some(t) = after
        .iter()
        .find(|t| t.tau_applied[0].abs() > limit[0] || t.tau_applied[1].abs() > limit[1])
    {
        panic!(
            "cycle {} (tuned at {cycle}) applied {:?} above {limit:?}, status {}",
            t.header.seq, t.tau_applied, t.status
        );
    }
}

#[test]
fn live_tuning_views_and_replay_against_a_lockstep_run() {
    let _beside = crate::common::beside_others();
    let inst = instance("tune");
    let dir = temp_dir("tune");
    let out = dir.join("run");
    let port = free_port();
    let port_s = port.to_string();
    // A long lockstep run, stopped with Ctrl-C once the checks are done.
    let bench = spawn_bench(
        &out,
        &[
            "--mode",
            "lockstep",
            "--duration",
            "600",
            "--instance",
            &inst,
            "--live",
            &port_s,
            "--live-wait",
            "0",
        ],
    );
    let watch = spawn(
        "msr-hil",
        &["watch", "--instance", &inst, "--interval", "0.1"],
    );

    let (code, got, err) = tune(&inst, &["get"]);
    assert_eq!(code, 0, "{got}{err}");
    assert_eq!(value_of(&got, "k2"), 0.9);
    assert_eq!(value_of(&got, "limit[0]"), 60.0);

    // A live Foxglove client while the run is going.
    let t = foxglove_session(port);
    // A real telemetry sample of the running controller (seq 0 is a valid first cycle, so
    // check the decoded status and torque instead).
    assert_eq!(
        msr_shared::wire::ControllerStatus::from_code(t.status),
        Some(msr_shared::wire::ControllerStatus::Running),
        "{t:?}"
    );
    assert!(t.tau_applied[0].is_finite() && t.tau_applied[1].is_finite());

    // The plain dashboard names at most 3 new events per line (the rest are counted): let
    // the start-up events go out in their own refreshes (0.1 s) before the first change.
    std::thread::sleep(Duration::from_millis(300));
    let (code, got, err) = tune(&inst, &["set", "k3=300,170"]);
    assert_eq!(code, 0, "{got}{err}");
    let cycle = applied_cycle(&got);
    assert!(cycle > 0);
    assert_eq!(value_of(&got, "k3[0]"), 300.0);

    // Refusals change nothing.
    for (args, why) in [
        (vec!["set", "k9=1"], "unknown parameter \"k9\""),
        (vec!["set", "k2=NaN"], "controller.gains.k2"),
        (vec!["set", "k2=1e9"], "controller.gains.k2"),
        (
            vec!["set", "limit=70,15"],
            "not raised above the configured maximum",
        ),
        (vec!["set", "k2=0.5", "limit[1]=16"], "limit[1]"),
    ] {
        let (code, got, err) = tune(&inst, &args);
        assert_eq!(code, 1, "{args:?} must be refused: {got}{err}");
        assert!(err.contains(why), "{args:?}: {err}");
        assert!(err.contains("nothing changed"), "{err}");
    }
    let (code, got, err) = tune(&inst, &["get"]);
    assert_eq!(code, 0, "{got}{err}");
    assert_eq!(value_of(&got, "k2"), 0.9, "a refused change changed k2");
    assert_eq!(value_of(&got, "k3[0]"), 300.0);
    assert_eq!(
        value_of(&got, "limit[1]"),
        15.0,
        "a refused change changed limit[1]"
    );

    // Lowering the torque limits live is accepted.
    let (code, got, err) = tune(&inst, &["set", "limit=40,10"]);
    assert_eq!(code, 0, "{got}{err}");
    assert_eq!(value_of(&got, "limit[0]"), 40.0);

    // The checks above can take less than the dashboards need for three refreshes (0.1 s
    // each, the early one finding the bench on its next look), and on a loaded box less
    // than the run needs to reach contact (0.30 s of plant time): give them a second, and
    // the run 0.6 s of plant time (as `msr-hil status` reports it).
    std::thread::sleep(Duration::from_secs(1));
    let plant_time = poll(Duration::from_secs(60), Duration::from_millis(100), || {
        let o = run("msr-hil", &["status", "--instance", &inst, "--json"]);
        let v: serde_json::Value = serde_json::from_slice(&o.stdout).ok()?;
        let t = v[0]["plant_time_s"].as_f64()?;
        (t >= 0.6).then_some(t)
    });
    assert!(
        plant_time.is_some(),
        "the run never reached 0.6 s of plant time"
    );
    signal(bench.id() as i32, libc::SIGINT);
    let bench_out = wait_timeout(bench, Duration::from_secs(60));
    let (bout, berr) = streams(&bench_out);
    assert_eq!(bench_out.status.code(), Some(1), "{bout}\n{berr}");
    assert!(berr.contains("msr-hil: interrupted by Ctrl-C"), "{berr}");
    assert!(
        !berr.contains("missing messages") && !berr.contains("live server"),
        "the viewers must not cost the recorder a message: {berr}"
    );
    assert!(bout.contains(&format!("ws://127.0.0.1:{port}")), "{bout}");
    // The live server has let go of its port.
    assert!(
        TcpListener::bind(("127.0.0.1", port)).is_ok(),
        "port still held"
    );
    // The dashboards end by themselves with the run. Stdout a pipe, the one started without
    // `--plain` prints plain lines too.
    let w = wait_timeout(watch, Duration::from_secs(20));
    let (wout, werr) = streams(&w);
    assert!(w.status.success(), "{wout}\n{werr}");
    assert!(wout.contains("watch: the run has ended"), "{wout}");
    check_watch_lines(&wout);

    // Both changes are events in run.mcap, at the acknowledged cycle.
    let mcap = out.join("run.mcap");
    let data = recording(&out);
    let tunings = tuning_events(&data);
    assert_eq!(tunings.len(), 2, "{tunings:?}");
    assert_eq!(tunings[0]["cycle"].as_u64(), Some(cycle));
    assert_eq!(tunings[0]["changes"]["k3[0]"].as_f64(), Some(300.0));
    assert_eq!(tunings[1]["changes"]["limit[0]"].as_f64(), Some(40.0));
    // From that cycle on, the law ran with the new gain: the applied torque stayed in the
    // lowered limits after the second change.
    let c2 = tunings[1]["cycle"].as_u64().expect("cycle");
    assert_torque_within_from(&data, c2, [40.0, 10.0]);

    // Replay with the recorded tuning matches bit for bit ...
    let mcap_s = mcap.display().to_string();
    let r = run("msr-hil", &["replay", &mcap_s]);
    let (rout, rerr) = streams(&r);
    assert!(r.status.success(), "{rout}\n{rerr}");
    assert!(rout.contains("match the recording bit for bit"), "{rout}");
    assert!(
        rout.contains("2 recorded tuning change(s) applied"),
        "{rout}"
    );
    // ... and without it the first difference is exactly the tuned cycle.
    let r = run("msr-hil", &["replay", &mcap_s, "--ignore-tuning"]);
    let (rout, rerr) = streams(&r);
    assert_eq!(r.status.code(), Some(1), "{rout}\n{rerr}");
    assert!(
        rout.contains(&format!("first at cycle {cycle} ")),
        "expected the first difference at cycle {cycle}:\n{rout}"
    );
}

fn lockstep_run(inst: &str, out: &std::path::Path) {
    let o = run_bench(
        out,
        &["--mode", "lockstep", "--duration", "3", "--instance", inst],
    );
    let (a, b) = streams(&o);
    assert!(o.status.success(), "{a}\n{b}");
}

#[test]
fn lockstep_runs_are_identical_and_replay_detects_a_gain_change() {
    let _beside = crate::common::beside_others();
    let dir = temp_dir("replay");
    let (a_dir, b_dir) = (dir.join("a"), dir.join("b"));
    lockstep_run(&instance("rep-a"), &a_dir);
    lockstep_run(&instance("rep-b"), &b_dir);
    let a = recording(&a_dir);
    let b = recording(&b_dir);
    assert_eq!(a.controller.len(), 6001);
    // Every numeric field of every message on every numeric topic, except the *_ns stamps.
    assert_eq!(msr_hil::replay::compare_runs(&a, &b), None);
    // The comparison does see a one-bit change in a non-stamp field.
    let mut c = b.clone();
    c.plant[4000].xm = f64::from_bits(c.plant[4000].xm.to_bits() ^ 1);
    let d = msr_hil::replay::compare_runs(&a, &c).expect("difference");
    assert_eq!(
        (d.0.as_str(), d.1, d.2.field.as_str()),
        ("/msr/plant", 4000, "xm")
    );
    // But the wall-clock stamps do differ between the runs.
    assert_ne!(a.controller[10].read_ns, b.controller[10].read_ns);

    // In-process replay matches bit for bit.
    let sc = a.scenario.clone().expect("scenario");
    let o = msr_hil::replay::replay(&a, &sc, true).expect("replay");
    assert_eq!((o.cycles, o.differing_cycles, o.first), (6001, 0, None));

    // A what-if with k3[0] doubled differs from the first cycle (k3 multiplies rr in F),
    // and writes the replayed MCAP and the comparison figures.
    let over = dir.join("whatif.toml");
    std::fs::write(&over, "[controller.gains]\nk3 = [370.0, 170.0]\n").expect("toml");
    let wdir = dir.join("whatif");
    let r = run(
        "msr-hil",
        &[
            "replay",
            &a_dir.join("run.mcap").display().to_string(),
            "--config",
            &over.display().to_string(),
            "--out",
            &wdir.display().to_string(),
        ],
    );
    let (rout, rerr) = streams(&r);
    assert!(r.status.success(), "{rout}\n{rerr}");
    assert!(rout.contains("first at cycle 0 "), "{rout}");
    assert!(rout.contains("/msr/controller.force[0]"), "{rout}");
    let w = read_run(&wdir.join("replay.mcap")).expect("replay.mcap");
    assert_eq!(w.controller.len(), 6001);
    assert_eq!(
        w.scenario.expect("scenario").controller.gains.k3,
        [370.0, 170.0]
    );
    assert_ne!(w.controller[0].force[0], a.controller[0].force[0]);
    for f in msr_hil::analysis::compare::COMPARISON_FIGURES {
        let mut png = [0u8; 8];
        std::fs::File::open(wdir.join("figures").join(f))
            .and_then(|mut h| h.read_exact(&mut png))
            .expect("figure");
        assert_eq!(&png[1..4], b"PNG", "{f}");
    }
}

#[test]
fn live_tuning_works_in_realtime_and_the_run_replays_exactly() {
    let _beside = crate::common::beside_others();
    let inst = instance("tune-rt");
    let dir = temp_dir("tune-rt");
    let out = dir.join("run");
    let bench = spawn_bench(
        &out,
        &["--mode", "realtime", "--duration", "4", "--instance", &inst],
    );
    let (code, got, err) = tune(&inst, &["set", "k2=0.7", "limit=50,12"]);
    assert_eq!(code, 0, "{got}{err}");
    let cycle = applied_cycle(&got);
    let (code, got, err) = tune(&inst, &["set", "limit=50,21"]);
    assert_eq!(
        code, 1,
        "raising above the configured 15 N·m must be refused: {got}{err}"
    );
    let b = wait_timeout(bench, Duration::from_secs(60));
    let (bout, berr) = streams(&b);
    assert!(bout.contains("run folder"), "{bout}\n{berr}");
    let data = recording(&out);
    let ev = tuning_events(&data);
    assert_eq!(ev.len(), 1, "{ev:?}");
    assert_eq!(ev[0]["cycle"].as_u64(), Some(cycle));
    assert_eq!(ev[0]["changes"]["k2"].as_f64(), Some(0.7));
    // The saturation in force from that cycle on is the lowered one, also on cycles that
    // held the last command for want of a fresh frame.
    assert_torque_within_from(&data, cycle, [50.0, 12.0]);
    // A realtime run replays exactly too (held frames and overruns are reproduced).
    let sc = data.scenario.clone().expect("scenario");
    let o = msr_hil::replay::replay(&data, &sc, true).expect("replay");
    assert_eq!((o.tuning_applied, o.first), (1, None));
}

/// A sub-second timeout is printed as given, not rounded to "0 s" (`tune --timeout`,
/// `watch --wait`).
#[test]
fn sub_second_timeouts_print_as_given() {
    let _beside = crate::common::beside_others();
    let inst = instance("nobody-home");
    let (code, _, err) = tune(&inst, &["--timeout", "0.25", "get"]);
    assert_ne!(code, 0, "{err}");
    assert!(err.contains("waited 0.25 s"), "{err}");
    let o = run("msr-hil", &["watch", "--instance", &inst, "--wait", "0.3"]);
    let (_, err) = streams(&o);
    assert_eq!(o.status.code(), Some(2), "{err}");
    assert!(err.contains("within 0.3 s"), "{err}");
}

/// Starts `msr-hil watch --plain` on `inst`, then 300 ms later a lockstep bench of
/// `duration` s; returns the dashboard's stdout once both ended, after checking that the
/// bench succeeded and the dashboard showed the run ([`check_watch_lines`]) and its end.
fn early_dashboard_of_a_lockstep_run(inst: &str, test: &str, duration: &str) -> String {
    let dir = temp_dir(test);
    let out = dir.join("run");
    let watch = spawn(
        "msr-hil",
        &["watch", "--instance", inst, "--plain", "--interval", "0.1"],
    );
    std::thread::sleep(Duration::from_millis(300));
    let bench = run_bench(
        &out,
        &[
            "--mode",
            "lockstep",
            "--duration",
            duration,
            "--instance",
            inst,
        ],
    );
    assert!(
        bench.status.success(),
        "{}",
        String::from_utf8_lossy(&bench.stderr)
    );
    let w = wait_timeout(watch, Duration::from_secs(20));
    let (wout, werr) = streams(&w);
    assert!(w.status.success(), "{wout}\n{werr}");
    assert!(wout.contains("watch: the run has ended"), "{wout}");
    check_watch_lines(&wout);
    wout
}

/// A dashboard started before a lockstep bench says what it waits for, then shows the run
/// and sees it end. (Session 6 saw such a dashboard subscribe to view services that no
/// relay published on and show "no data yet" until killed; see the next test.)
#[test]
fn a_dashboard_started_before_a_lockstep_bench_shows_it() {
    let _beside = crate::common::beside_others();
    let inst = instance("early");
    let wout = early_dashboard_of_a_lockstep_run(&inst, "early", "60");
    let first = wout.lines().next().unwrap_or_default();
    assert!(
        first.starts_with("watch: waiting up to 30 s for bench instance")
            && first.contains(&format!(
                "msr-hil/{inst}/{{controller-telemetry,plant-truth,events}}"
            )),
        "the early dashboard did not say what it waited for: {first}"
    );
    assert_eq!(
        wout.matches("waiting up to").count(),
        1,
        "said once: {wout}"
    );
}

/// View services that no relay publishes on (here held open by this test, as a Foxglove
/// server left open after a realtime run of the same instance would hold them) do not
/// capture a dashboard: it reads the lockstep bench's own services and shows the run.
/// Before the fix it subscribed to the empty views and printed "no data yet" until killed.
#[test]
fn a_dashboard_reads_the_bench_when_no_relay_publishes_on_the_views() {
    let _beside = crate::common::beside_others();
    use msr_shared::services::{ServiceNames, create_node, open_view};
    use msr_shared::wire::{EventRecord, PlantTruth};
    let inst = instance("orphan-views");
    let names = ServiceNames::new(&inst).unwrap();
    let node = create_node(&format!("test-orphan-views-{}", std::process::id())).unwrap();
    let _views = (
        open_view::<ControllerTelemetry>(&node, &names.view_controller_telemetry()).unwrap(),
        open_view::<PlantTruth>(&node, &names.view_plant_truth()).unwrap(),
        open_view::<EventRecord>(&node, &names.view_events()).unwrap(),
    );
    early_dashboard_of_a_lockstep_run(&inst, "orphan-views", "20");
}
