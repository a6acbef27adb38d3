//! The plant daemon as a standing device (`plant-daemon --serve`): it serves controller
//! after controller without an end of its own, and tells systemd when it is ready.
//!
//! This test process plays the recorder: it subscribes to the daemon's plant truth and
//! events (no command publisher, so it is no controller) and watches the plant through
//! three controller lifetimes in a row, each a real `controller` process.

use crate::common;

use crate::common::{instance, text};
use msr_shared::config::{Scenario, TimeMode};
use msr_shared::services::{
    BenchServices, Ipc, RECORDER_BUFFER, ServiceNames, create_node, subscriber,
};
use msr_shared::wire::{EventRecord, PlantTruth, amp};
use std::process::Child;
use std::time::{Duration, Instant};

type Sub<T> = iceoryx2::port::subscriber::Subscriber<Ipc, T, ()>;

/// What the test sees of the daemon: every truth sample's continuity, and its events.
struct Watch {
    _node: iceoryx2::prelude::Node<Ipc>,
    _services: BenchServices,
    truth: Sub<PlantTruth>,
    events: Sub<EventRecord>,
    /// Truth samples received.
    count: u64,
    /// The last truth sample.
    last: Option<PlantTruth>,
    /// A truth sample's plant time went back (the plant restarted).
    went_back: bool,
    /// An amplifier was seen enabled since [`Watch::forget_enabled`].
    enabled_seen: bool,
    log: Vec<serde_json::Value>,
}

impl Watch {
    fn open(inst: &str) -> Self {
        let names = ServiceNames::new(inst).unwrap();
        let node = create_node(&format!("test-{inst}")).unwrap();
        let services = BenchServices::open(&node, &names, TimeMode::Realtime).unwrap();
        let truth = subscriber(&services.plant_truth, RECORDER_BUFFER, "truth").unwrap();
        let events = subscriber(&services.events, 256, "events").unwrap();
        Self {
            _node: node,
            _services: services,
            truth,
            events,
            count: 0,
            last: None,
            went_back: false,
            enabled_seen: false,
            log: Vec::new(),
        }
    }

    /// Takes every queued truth sample and event.
    fn drain(&mut self) {
        while let Ok(Some(s)) = self.truth.receive() {
            let t = *s.payload();
            if let Some(l) = &self.last
                && t.time_s < l.time_s
            {
                self.went_back = true;
            }
            if t.amp_status.iter().any(|a| a & amp::ENABLED != 0) {
                self.enabled_seen = true;
            }
            self.count += 1;
            self.last = Some(t);
        }
        while let Ok(Some(s)) = self.events.receive() {
            let v = serde_json::from_str(s.payload().text()).expect("event is JSON");
            self.log.push(v);
        }
    }

    /// Drains for `d`.
    fn pump(&mut self, d: Duration) {
        let end = Instant::now() + d;
        while Instant::now() < end {
            self.drain();
            std::thread::sleep(Duration::from_millis(2));
        }
    }

    /// Drains until `f` holds or `timeout` passes; whether it held.
    fn pump_until(&mut self, timeout: Duration, mut f: impl FnMut(&Self) -> bool) -> bool {
        let end = Instant::now() + timeout;
        while Instant::now() < end {
            self.drain();
            if f(self) {
                return true;
            }
            std::thread::sleep(Duration::from_millis(2));
        }
        false
    }

    /// Drains while `child` runs (up to `timeout`); its output.
    fn pump_while(&mut self, mut child: Child, timeout: Duration) -> std::process::Output {
        let end = Instant::now() + timeout;
        while child.try_wait().expect("try_wait").is_none() {
            if Instant::now() > end {
                let _ = child.kill();
                let o = child.wait_with_output().unwrap();
                panic!("process did not end within {timeout:?}: {}", text(&o));
            }
            self.drain();
            std::thread::sleep(Duration::from_millis(2));
        }
        self.drain();
        child.wait_with_output().unwrap()
    }

    fn forget_enabled(&mut self) {
        self.enabled_seen = false;
    }

    fn last(&self) -> PlantTruth {
        self.last.expect("a truth sample")
    }

    /// The daemon publishes: new truth samples arrive within a second, plant time moving on.
    fn assert_publishing(&mut self, what: &str) {
        let (n, t) = (self.count, self.last().time_s);
        assert!(
            self.pump_until(Duration::from_secs(5), |w| w.count > n + 10
                && w.last().time_s > t),
            "{what}: the daemon stopped publishing ({n} truth samples, plant time {t} s)"
        );
    }

    fn events_where(&self, source: &str, kind: &str) -> Vec<serde_json::Value> {
        self.log
            .iter()
            .filter(|e| e["source"] == source && e["kind"] == kind)
            .cloned()
            .collect()
    }
}

/// The PD baseline (the adaptive law can go unstable through the stalls of this loaded
/// box) with [`common::lenient_config`]. Returns the overrides file.
fn lenient(dir: &std::path::Path) -> String {
    common::lenient_config(dir, "")
}

const SCENARIO: &str = "pd-baseline";

fn daemon_args<'a>(inst: &'a str, cfg: &'a str) -> Vec<&'a str> {
    let mut args = vec!["--serve"];
    args.extend(common::realtime_args(inst, SCENARIO, cfg));
    args
}

fn controller(inst: &str, cfg: &str, extra: &[&str]) -> Child {
    let mut args = common::realtime_args(inst, SCENARIO, cfg);
    args.extend_from_slice(extra);
    common::spawn("controller", &args)
}

fn alive(daemon: &mut Child) -> bool {
    daemon.try_wait().expect("try_wait").is_none()
}

fn signal(child: &Child, sig: i32) {
    // On a child this test started and has not reaped.
    common::signal(child.id() as i32, sig);
}

#[test]
fn a_serving_daemon_outlives_three_controllers_and_keeps_publishing() {
    let _one = common::one_at_a_time();
    let inst = instance("serve3");
    let dir = common::temp_dir("serve3");
    let cfg = lenient(&dir);
    let mut daemon = common::spawn("plant-daemon", &daemon_args(&inst, &cfg));
    let _reap = common::Reap(vec![daemon.id() as i32]);
    let mut w = Watch::open(&inst);
    assert!(
        w.pump_until(Duration::from_secs(20), |w| w.count > 20),
        "no truth from the serving daemon"
    );

    // At rest in the scenario's initial state, amplifiers disabled, before any controller.
    let sc = Scenario::resolve(SCENARIO).unwrap();
    let model = plant_daemon::model::PlantModel::from_config(&sc.plant);
    let s0 = model.initial_state().unwrap();
    let t = w.last();
    assert_eq!(t.q, [s0[0], s0[1]], "robot at its initial posture");
    assert_eq!(t.qdot, [0.0, 0.0], "robot at rest");
    assert_eq!((t.xm, t.xmdot), (s0[4], 0.0), "mass at rest at xm0");
    assert_eq!(t.amp_status, [0, 0], "amplifiers disabled, no fault");
    assert!(!w.enabled_seen);

    // 1. A controller that ends normally (--duration), and a second one refused meanwhile.
    let c1 = controller(&inst, &cfg, &["--duration", "1.0"]);
    assert!(
        w.pump_until(Duration::from_secs(20), |w| w.enabled_seen),
        "controller 1 never enabled the amplifiers"
    );
    let second = common::wait_timeout(controller(&inst, &cfg, &[]), Duration::from_secs(20));
    assert_eq!(second.status.code(), Some(2), "{}", text(&second));
    assert!(
        String::from_utf8_lossy(&second.stderr).contains("in use"),
        "{}",
        text(&second)
    );
    let o1 = w.pump_while(c1, Duration::from_secs(30));
    assert_eq!(o1.status.code(), Some(0), "{}", text(&o1));
    assert!(
        String::from_utf8_lossy(&o1.stdout).contains("(end of run)"),
        "{}",
        text(&o1)
    );
    assert!(
        alive(&mut daemon),
        "the daemon ended with its first controller"
    );
    w.assert_publishing("after controller 1");
    assert_eq!(
        w.last().amp_status,
        [0, 0],
        "controller 1 said goodbye: amplifiers disabled, no fault"
    );

    // The plant as controller 1 left it, back to its initial state (amplifiers are off).
    let o = msr_hil(&["reset", "--instance", &inst]);
    assert_eq!(o.status.code(), Some(0), "{}", text(&o));

    // 2. A controller killed with SIGKILL while it drives: the watchdog disables the
    // amplifiers (latched), the daemon serves on.
    w.forget_enabled();
    let mut c2 = controller(&inst, &cfg, &[]);
    assert!(
        w.pump_until(Duration::from_secs(20), |w| w.enabled_seen),
        "controller 2 never enabled the amplifiers"
    );
    w.pump(Duration::from_millis(500));
    if c2.try_wait().expect("try_wait").is_some() {
        let o = c2.wait_with_output().unwrap();
        panic!(
            "controller 2 ended before the test could kill it: {}",
            text(&o)
        );
    }
    c2.kill().expect("SIGKILL controller 2");
    let _ = c2.wait();
    assert!(
        w.pump_until(Duration::from_secs(5), |w| !w
            .events_where("plant-daemon", "watchdog")
            .is_empty()),
        "no watchdog trip after the controller was killed: {:?}",
        w.log
    );
    w.pump(Duration::from_millis(100));
    assert!(
        alive(&mut daemon),
        "the daemon ended with a killed controller"
    );
    w.assert_publishing("after controller 2 was killed");
    for s in w.last().amp_status {
        assert_eq!(
            s & (amp::ENABLED | amp::FAULT | amp::WATCHDOG),
            amp::FAULT | amp::WATCHDOG,
            "amplifiers latched by the watchdog: {s:#x}"
        );
    }

    // 3. The next controller finds the latched amplifiers and clears them; then it drives
    // and safe-stops on SIGTERM, or safe-stops on its own rules first: the killed
    // controller left the plant where the held torque took it until the watchdog tripped
    // (e.g. an elbow near its singularity, which the sanity check refuses to drive).
    // Either way a safe stop, which the daemon must outlive.
    w.forget_enabled();
    let stops = w.events_where("controller", "stop").len();
    let mut c3 = controller(&inst, &cfg, &[]);
    let mut ended = false;
    assert!(
        w.pump_until(Duration::from_secs(20), |w| w.enabled_seen
            || w.events_where("controller", "stop").len() > stops),
        "controller 3 neither drove nor stopped: {:?}",
        w.log
    );
    // The event comes on its own service: it may follow the first enabled truth sample.
    w.pump_until(Duration::from_secs(5), |w| {
        !w.events_where("controller", "clear-fault").is_empty()
    });
    let cleared = w.events_where("controller", "clear-fault");
    assert_eq!(cleared.len(), 1, "{cleared:?}");
    assert_eq!(cleared[0]["cleared"], true, "{cleared:?}");
    assert_eq!(
        cleared[0]["amp_status_before"],
        serde_json::json!([amp::FAULT | amp::WATCHDOG, amp::FAULT | amp::WATCHDOG]),
        "{cleared:?}"
    );
    if w.enabled_seen {
        w.pump(Duration::from_millis(500));
        ended = c3.try_wait().expect("try_wait").is_some();
        signal(&c3, libc::SIGTERM);
    }
    let o3 = w.pump_while(c3, Duration::from_secs(20));
    assert!(
        matches!(o3.status.code(), Some(13..=20))
            && String::from_utf8_lossy(&o3.stdout).contains("SAFE STOP"),
        "controller 3 did not safe-stop (ended before SIGTERM: {ended}): {}",
        text(&o3)
    );
    assert!(
        alive(&mut daemon),
        "the daemon ended with a safe-stopped controller"
    );
    w.assert_publishing("after controller 3's safe stop");
    assert_eq!(
        w.last().amp_status,
        [0, 0],
        "the safe stop disabled the amplifiers"
    );
    assert!(!w.went_back, "plant time went back: the plant restarted");
    let starts = w.events_where("plant-daemon", "start");
    assert!(starts.len() <= 1, "the daemon started again: {starts:?}");

    // SIGTERM ends the daemon cleanly.
    signal(&daemon, libc::SIGTERM);
    let out = common::wait_timeout(daemon, Duration::from_secs(10));
    assert_eq!(out.status.code(), Some(0), "{}", text(&out));
    assert!(
        String::from_utf8_lossy(&out.stdout).contains("interrupted"),
        "{}",
        text(&out)
    );
}

#[test]
fn the_daemon_sends_ready_to_notify_socket_once_its_services_are_up() {
    let _beside = crate::common::beside_others();
    use std::os::linux::net::SocketAddrExt;
    use std::os::unix::net::{SocketAddr, UnixDatagram};
    let inst = instance("notify");
    let name = format!("msr-hil-test-notify-{}", std::process::id());
    let addr = SocketAddr::from_abstract_name(name.as_bytes()).unwrap();
    let sock = UnixDatagram::bind_addr(&addr).expect("bind the fake NOTIFY_SOCKET");
    sock.set_read_timeout(Some(Duration::from_secs(20)))
        .unwrap();
    let daemon = std::process::Command::new(common::bin("plant-daemon"))
        .args(["--serve", "--no-rt", "--instance", &inst])
        .env("NOTIFY_SOCKET", format!("@{name}"))
        .stdin(std::process::Stdio::null())
        .stdout(std::process::Stdio::piped())
        .stderr(std::process::Stdio::piped())
        .spawn()
        .expect("start plant-daemon");
    let _reap = common::Reap(vec![daemon.id() as i32]);
    let mut buf = [0u8; 256];
    let n = sock.recv(&mut buf).expect("READY=1 within 20 s");
    let msg = String::from_utf8_lossy(&buf[..n]).to_string();
    assert!(msg.lines().any(|l| l == "READY=1"), "{msg:?}");
    // Ready means served: the plant's truth is there to subscribe to at once.
    let mut w = Watch::open(&inst);
    assert!(
        w.pump_until(Duration::from_secs(5), |w| w.count > 0),
        "READY=1 came but no truth sample followed"
    );
    signal(&daemon, libc::SIGTERM);
    let out = common::wait_timeout(daemon, Duration::from_secs(10));
    assert_eq!(out.status.code(), Some(0), "{}", text(&out));
}

#[test]
fn serve_is_refused_in_lockstep_and_with_a_duration() {
    let _beside = crate::common::beside_others();
    let o = common::run(
        "plant-daemon",
        &["--serve", "--no-rt", "--mode", "lockstep"],
    );
    assert_eq!(o.status.code(), Some(2), "{}", text(&o));
    assert!(
        String::from_utf8_lossy(&o.stderr).contains("realtime mode only"),
        "{}",
        text(&o)
    );
    let o = common::run("plant-daemon", &["--serve", "--duration", "3"]);
    assert_eq!(o.status.code(), Some(2), "{}", text(&o));
}

fn msr_hil(args: &[&str]) -> std::process::Output {
    common::run("msr-hil", args)
}

fn status_json(inst: &str) -> serde_json::Value {
    let o = msr_hil(&["status", "--instance", inst, "--json"]);
    assert_eq!(o.status.code(), Some(0), "{}", text(&o));
    let v: serde_json::Value = serde_json::from_slice(&o.stdout).expect("status --json is JSON");
    assert_eq!(v.as_array().map(Vec::len), Some(1), "{v}");
    v[0].clone()
}

#[test]
fn status_and_reset_of_a_standing_daemon() {
    let _one = common::one_at_a_time();
    let inst = instance("status");
    let dir = common::temp_dir("status");
    let cfg = lenient(&dir);
    // Nothing there yet: clear errors, exit 1.
    for cmd in ["status", "reset"] {
        let o = msr_hil(&[cmd, "--instance", &inst, "--timeout", "0.3"]);
        assert_eq!(o.status.code(), Some(1), "{cmd}: {}", text(&o));
        assert!(
            String::from_utf8_lossy(&o.stderr)
                .contains(&format!("no plant daemon answers on instance {inst:?}")),
            "{cmd}: {}",
            text(&o)
        );
    }

    let mut daemon = common::spawn("plant-daemon", &daemon_args(&inst, &cfg));
    let _reap = common::Reap(vec![daemon.id() as i32]);
    let mut w = Watch::open(&inst);
    assert!(
        w.pump_until(Duration::from_secs(20), |w| w.count > 20),
        "no truth from the serving daemon"
    );
    let s = status_json(&inst);
    assert_eq!(s["serving"], true, "{s}");
    // The scenario as the daemon resolved it: overridden by the lenient file, so named so.
    assert_eq!(s["scenario"], format!("{SCENARIO}+lenient"), "{s}");
    assert_eq!(s["mode"], "realtime", "{s}");
    assert_eq!(s["controller_connected"], false, "{s}");
    assert!(s["controller"].is_null(), "{s}");
    assert_eq!(
        s["amplifiers"],
        serde_json::json!(["disabled", "disabled"]),
        "{s}"
    );
    assert!(
        s["recorders"].as_u64() >= Some(1),
        "this test's truth subscriber: {s}"
    );
    assert!(
        s["plant"]
            .as_str()
            .unwrap_or("")
            .contains("plant-daemon (pid"),
        "{s}"
    );
    let listed = msr_hil(&["status"]);
    assert_eq!(listed.status.code(), Some(0), "{}", text(&listed));
    assert!(
        String::from_utf8_lossy(&listed.stdout).contains(&format!("instance {inst}: ")),
        "{}",
        text(&listed)
    );

    // A controller drives: status says so, and a reset is refused.
    let c = controller(&inst, &cfg, &[]);
    assert!(
        w.pump_until(Duration::from_secs(20), |w| w.enabled_seen),
        "the controller never enabled the amplifiers"
    );
    let s = status_json(&inst);
    assert_eq!(s["controller_connected"], true, "{s}");
    assert!(
        s["controller"]
            .as_str()
            .unwrap_or("")
            .contains("controller (pid"),
        "{s}"
    );
    assert_eq!(
        s["amplifiers"],
        serde_json::json!(["enabled", "enabled"]),
        "{s}"
    );
    let o = msr_hil(&["reset", "--instance", &inst]);
    assert_eq!(o.status.code(), Some(1), "{}", text(&o));
    assert!(
        String::from_utf8_lossy(&o.stderr).contains("refused: an amplifier is enabled"),
        "{}",
        text(&o)
    );
    signal(&c, libc::SIGTERM);
    let oc = w.pump_while(c, Duration::from_secs(20));
    assert!(
        matches!(oc.status.code(), Some(13..=20)),
        "a safe stop: {}",
        text(&oc)
    );
    w.pump(Duration::from_millis(300));
    let s = status_json(&inst);
    assert_eq!(s["controller_connected"], false, "{s}");
    assert_eq!(s["controllers_seen"], 1, "{s}");
    assert_eq!(
        s["amplifiers"],
        serde_json::json!(["disabled", "disabled"]),
        "{s}"
    );

    // The controller left the plant elsewhere; a reset returns it to the initial state.
    let sc = Scenario::resolve(SCENARIO).unwrap();
    let s0 = plant_daemon::model::PlantModel::from_config(&sc.plant)
        .initial_state()
        .unwrap();
    let before = w.last();
    assert_ne!(before.q, [s0[0], s0[1]], "the controller moved the robot");
    let o = msr_hil(&["reset", "--instance", &inst]);
    assert_eq!(o.status.code(), Some(0), "{}", text(&o));
    assert!(
        String::from_utf8_lossy(&o.stdout).contains("the plant is at its initial state"),
        "{}",
        text(&o)
    );
    assert!(
        w.pump_until(Duration::from_secs(5), |w| !w
            .events_where("plant-daemon", "reset")
            .is_empty()),
        "no reset event"
    );
    // The windows prepared before the reset are recorded first; then the plant rests.
    w.pump(Duration::from_millis(300));
    let t = w.last();
    assert_eq!(t.q, [s0[0], s0[1]], "q");
    assert_eq!(t.qdot, [s0[2], s0[3]], "qdot");
    assert_eq!(t.xm, s0[4], "xm");
    assert_eq!(t.xmdot, s0[5], "xmdot");
    assert_eq!(t.tau_commanded, [0.0, 0.0], "tau commanded");
    assert_eq!(t.tau_applied, [0.0, 0.0], "tau applied");
    assert_eq!(t.amp_status, [0, 0], "amplifiers disabled, no latch");
    assert_eq!(t.board_flags & msr_shared::wire::board::WATCHDOG_TRIPPED, 0);
    assert_eq!(t.contact_force, 0.0, "no contact at the initial state");
    assert!(
        t.time_s > before.time_s,
        "plant time goes on through a reset"
    );
    let s = status_json(&inst);
    assert_eq!(s["resets"], 1, "{s}");
    assert!(alive(&mut daemon));
    signal(&daemon, libc::SIGTERM);
    let out = common::wait_timeout(daemon, Duration::from_secs(10));
    assert_eq!(out.status.code(), Some(0), "{}", text(&out));
}
