//! The remote controller over Zenoh, across two network namespaces of this machine joined
//! by a veth pair (10.203.0.1/30 plant side, 10.203.0.2/30 controller side, on that link
//! only): `msr-hil run --remote-controller` with the plant and the recorder in one,
//! `msr-hil bridge --side controller` and a stand-alone `controller` in the other, each
//! side on an instance name of its own (the namespaces share /dev/shm: with one name the
//! controller would see the plant's services directly instead of through the bridge).
//!
//! As root only: without root, or where `ip netns add` fails, each test says why and
//! returns (skipped). The namespaces are removed on every path (a Drop guard).
#![cfg(feature = "remote")]

mod common;

use std::path::Path;
use std::process::{Child, Command, Output, Stdio};
use std::time::Duration;

/// One networked bench at a time: each brings two bridges polling every 50 µs, and two at
/// once on this 2-core box starve each other's controller into a stale-sensor stop.
static ONE_AT_A_TIME: std::sync::Mutex<()> = std::sync::Mutex::new(());

const PLANT_ADDR: &str = "10.203.0.1";
const CONTROLLER_ADDR: &str = "10.203.0.2";

/// Two network namespaces joined by a veth pair; removed when dropped.
struct Netns {
    plant: String,
    controller: String,
    veth: (String, String),
}

fn ip(args: &[&str]) -> Result<(), String> {
    let o = Command::new("ip")
        .args(args)
        .stdin(Stdio::null())
        .output()
        .map_err(|e| format!("cannot run `ip`: {e} (apt-get install iproute2)"))?;
    if o.status.success() {
        Ok(())
    } else {
        Err(format!(
            "`ip {}` failed: {}",
            args.join(" "),
            String::from_utf8_lossy(&o.stderr).trim()
        ))
    }
}

impl Netns {
    /// Creates the pair, or says why it cannot (not root, no `ip`, no netns support).
    fn create(tag: &str) -> Result<Self, String> {
        // SAFETY: geteuid(2) takes nothing and cannot fail.
        if unsafe { libc::geteuid() } != 0 {
            return Err("not root: network namespaces need root".into());
        }
        let pid = std::process::id();
        let n = Netns {
            plant: format!("msrp{pid}{tag}"),
            controller: format!("msrc{pid}{tag}"),
            // Interface names: at most 15 bytes.
            veth: (format!("mvp{pid}{tag}"), format!("mvc{pid}{tag}")),
        };
        ip(&["netns", "add", &n.plant])?;
        // From here on, Drop removes whatever was made.
        ip(&["netns", "add", &n.controller])?;
        ip(&[
            "link", "add", &n.veth.0, "type", "veth", "peer", "name", &n.veth.1,
        ])?;
        ip(&["link", "set", &n.veth.0, "netns", &n.plant])?;
        ip(&["link", "set", &n.veth.1, "netns", &n.controller])?;
        for (ns, dev, addr) in [
            (&n.plant, &n.veth.0, PLANT_ADDR),
            (&n.controller, &n.veth.1, CONTROLLER_ADDR),
        ] {
            ip(&["-n", ns, "addr", "add", &format!("{addr}/30"), "dev", dev])?;
            ip(&["-n", ns, "link", "set", dev, "up"])?;
            ip(&["-n", ns, "link", "set", "lo", "up"])?;
        }
        Ok(n)
    }

    /// `ip netns exec NS PROGRAM ARGS...`, output captured.
    fn spawn(&self, ns: &str, program: &Path, args: &[&str], log: &Path) -> Child {
        let out = std::fs::File::create(log).expect("log file");
        let err = out.try_clone().expect("log file");
        Command::new("ip")
            .args(["netns", "exec", ns])
            .arg(program)
            .args(args)
            .stdin(Stdio::null())
            .stdout(out)
            .stderr(err)
            .spawn()
            .unwrap_or_else(|e| panic!("cannot start {}: {e}", program.display()))
    }

    /// Cuts the link (the plant side's end of the veth down).
    fn cut(&self) {
        ip(&["-n", &self.plant, "link", "set", &self.veth.0, "down"]).expect("cut the link");
    }
}

impl Drop for Netns {
    fn drop(&mut self) {
        // Deleting a namespace deletes the veth end in it, and so the pair.
        for ns in [&self.plant, &self.controller] {
            let _ = ip(&["netns", "del", ns]);
        }
        let _ = ip(&["link", "del", &self.veth.0]);
    }
}

/// Kills a child left running when a test fails.
struct Reap(Option<Child>);
impl Drop for Reap {
    fn drop(&mut self) {
        if let Some(c) = &mut self.0
            && c.try_wait().ok().flatten().is_none()
        {
            let _ = c.kill();
            let _ = c.wait();
        }
    }
}

fn wait(child: &mut Reap, timeout: Duration) -> Option<std::process::ExitStatus> {
    let c = child.0.as_mut()?;
    common::poll(timeout, Duration::from_millis(20), || {
        c.try_wait().ok().flatten()
    })
}

fn log_text(p: &Path) -> String {
    std::fs::read_to_string(p).unwrap_or_default()
}

/// The controller side: its bridge (listening on the controller address) and a
/// stand-alone controller on its own instance.
fn start_controller_side(
    net: &Netns,
    dir: &Path,
    instance: &str,
    link: &str,
    scenario: &str,
) -> (Reap, Reap) {
    let msr = common::bin("msr-hil");
    let endpoint = format!("tcp/{CONTROLLER_ADDR}:7447");
    let bridge = Reap(Some(net.spawn(
        &net.controller,
        &msr,
        &[
            "bridge",
            "--side",
            "controller",
            "--instance",
            instance,
            "--link",
            link,
            "--listen",
            &endpoint,
            "--peer-timeout",
            "60",
            "--stats",
            &dir.join("controller-bridge.json").display().to_string(),
        ],
        &dir.join("controller-bridge.log"),
    )));
    // The bridge creates the controller's instance services first.
    let ready = common::poll(Duration::from_secs(20), Duration::from_millis(20), || {
        log_text(&dir.join("controller-bridge.log"))
            .contains("waiting for the plant side")
            .then_some(())
    });
    assert!(
        ready.is_some(),
        "the controller-side bridge did not start: {}",
        log_text(&dir.join("controller-bridge.log"))
    );
    let controller = Reap(Some(net.spawn(
        &net.controller,
        &common::bin("controller"),
        &[
            "--scenario",
            scenario,
            "--instance",
            instance,
            "--mode",
            "realtime",
            "--startup-timeout",
            "60",
        ],
        &dir.join("controller.log"),
    )));
    (bridge, controller)
}

fn run_plant_side(net: &Netns, out: &Path, instance: &str, link: &str, extra: &[&str]) -> Output {
    let msr = common::bin("msr-hil");
    let endpoint = format!("tcp/{CONTROLLER_ADDR}:7447");
    let mut args = vec![
        "netns".to_string(),
        "exec".into(),
        net.plant.clone(),
        msr.display().to_string(),
        "run".into(),
        "--scenario".into(),
        "paper".into(),
        "--mode".into(),
        "realtime".into(),
        "--instance".into(),
        instance.into(),
        "--out".into(),
        out.display().to_string(),
        "--quiet".into(),
        "--remote-controller".into(),
        endpoint,
        "--remote-link".into(),
        link.into(),
    ];
    args.extend(extra.iter().map(|s| s.to_string()));
    let child = Command::new("ip")
        .args(&args)
        .stdin(Stdio::null())
        .stdout(Stdio::piped())
        .stderr(Stdio::piped())
        .spawn()
        .expect("start msr-hil run");
    common::wait_timeout(child, Duration::from_secs(120))
}

fn skip(why: &str) {
    println!("SKIPPED: {why}");
}

/// The paper run to its end over the link. It was ignored as flaky: on a loaded box the
/// bridges, at SCHED_OTHER, were starved (window one-way p99 7–118 ms, stale safe stops) and
/// Zenoh dropped commands and telemetry on congestion (3–33 per run, failing it); the
/// bridges now run at SCHED_FIFO and drop only register windows.
#[test]
fn paper_runs_to_the_end_with_the_controller_in_another_network_namespace() {
    let _one = ONE_AT_A_TIME.lock().unwrap_or_else(|e| e.into_inner());
    let net = match Netns::create("a") {
        Ok(n) => n,
        Err(why) => return skip(&why),
    };
    let dir = common::temp_dir("remote-ok");
    let out = dir.path().join("run");
    let (pi, ci) = (common::instance("rplant"), common::instance("rctl"));
    let link = format!("t{}a", std::process::id());
    let (mut bridge, mut controller) = start_controller_side(&net, dir.path(), &ci, &link, "paper");
    let o = run_plant_side(&net, &out, &pi, &link, &["--duration", "2"]);
    let text = common::text(&o);
    let c_status = wait(&mut controller, Duration::from_secs(20));
    let b_status = wait(&mut bridge, Duration::from_secs(20));
    let ctl_log = log_text(&dir.path().join("controller.log"));
    let cb_log = log_text(&dir.path().join("controller-bridge.log"));
    assert!(
        o.status.success(),
        "msr-hil run --remote-controller failed:\n{text}\ncontroller: {ctl_log}\ncontroller bridge: {cb_log}\nplant bridge: {}",
        log_text(&out.join("bridge.log"))
    );
    assert_eq!(
        c_status.map(|s| s.code()),
        Some(Some(0)),
        "controller: {ctl_log}"
    );
    assert_eq!(
        b_status.map(|s| s.code()),
        Some(Some(0)),
        "bridge: {cb_log}"
    );

    let s = common::summary(&out);
    assert_eq!(s["final_status"], "finished", "{s:#}");
    assert!(s["safe_stop"].is_null(), "{s:#}");
    let rec = common::recording(&out);
    // 2 s at 2 kHz: every window recorded as a frame, a command and a telemetry sample
    // per controller cycle, for the whole run (a lost link would cut them short).
    let cycles = 2.0 / 0.0005;
    for (what, n) in [
        ("sensor frames", rec.sensor.len()),
        ("commands", rec.command.len()),
        ("telemetry", rec.controller.len()),
        ("plant truth", rec.plant.len()),
    ] {
        assert!(
            n as f64 > 0.97 * cycles,
            "{what}: {n} of ~{cycles} in {}",
            out.display()
        );
    }
    let last_tel = rec.controller.last().expect("telemetry");
    let last_sensor = rec.sensor.last().expect("frames");
    assert!(
        last_sensor.plant_time_ns as f64 * 1e-9 > 1.99,
        "the frames end at {} s",
        last_sensor.plant_time_ns as f64 * 1e-9
    );
    assert_eq!(
        last_tel.status,
        msr_shared::wire::ControllerStatus::Finished as u32,
        "the controller's last telemetry is not `finished`"
    );
    // The controller's start-up events (its RT report) came before the plant side
    // linked: the controller-side bridge kept them until it had.
    assert!(
        rec.events
            .iter()
            .any(|e| e["source"] == "controller" && e["kind"] == "rt"),
        "the controller's RT report is not in the recording: {:?}",
        rec.events
            .iter()
            .map(|e| (&e["source"], &e["kind"]))
            .collect::<Vec<_>>()
    );
    // Every controller message came through the bridges: the controller's own instance
    // is another one, so nothing else could have carried it.
    let b = common::json_file(&out.join("bridge.json"));
    assert!(b["failure"].is_null(), "{b:#}");
    assert_eq!(
        b["streams"]["command"]["received"].as_u64(),
        Some(rec.command.len() as u64),
        "{b:#}"
    );
    assert!(
        b["streams"]["sensor-window"]["sent"].as_u64().unwrap_or(0) >= rec.sensor.len() as u64 / 2,
        "{b:#}"
    );
    println!(
        "remote run: {} frames, {} commands, {} telemetry; bridge: {}",
        rec.sensor.len(),
        rec.command.len(),
        rec.controller.len(),
        text.lines()
            .find(|l| l.starts_with("p99 latency"))
            .unwrap_or("")
    );
    let cb = common::json_file(&dir.path().join("controller-bridge.json"));
    println!(
        "one-way p50/p99 ns: command {} / {} (plant-side bridge), window {} / {} (controller-side bridge); bridges {} and {}",
        b["streams"]["command"]["one_way_ns"]["p50"],
        b["streams"]["command"]["one_way_ns"]["p99"],
        cb["streams"]["sensor-window"]["one_way_ns"]["p50"],
        cb["streams"]["sensor-window"]["one_way_ns"]["p99"],
        b["rt"],
        cb["rt"]
    );
}

#[test]
fn a_cut_link_makes_the_controller_safe_stop_and_the_plant_disable_its_amplifiers() {
    let _one = ONE_AT_A_TIME.lock().unwrap_or_else(|e| e.into_inner());
    let net = match Netns::create("b") {
        Ok(n) => n,
        Err(why) => return skip(&why),
    };
    let dir = common::temp_dir("remote-cut");
    let out = dir.path().join("run");
    let (pi, ci) = (common::instance("cplant"), common::instance("cctl"));
    let link = format!("t{}b", std::process::id());
    let (mut bridge, mut controller) = start_controller_side(&net, dir.path(), &ci, &link, "paper");
    let plant = {
        let net_plant = net.plant.clone();
        let out = out.clone();
        let (pi, link) = (pi.clone(), link.clone());
        std::thread::spawn(move || {
            let net = Netns {
                plant: net_plant,
                controller: String::new(),
                veth: (String::new(), String::new()),
            };
            let o = run_plant_side(&net, &out, &pi, &link, &["--duration", "4"]);
            // Not ours to remove.
            std::mem::forget(net);
            o
        })
    };
    // Cut once the controller has run ~1 s (its telemetry reaches the recorder).
    let cycling = common::poll(Duration::from_secs(60), Duration::from_millis(20), || {
        log_text(&out.join("bridge.log"))
            .contains("is linked")
            .then_some(())
    });
    assert!(cycling.is_some(), "never linked");
    std::thread::sleep(Duration::from_millis(1500));
    net.cut();
    let c_status = wait(&mut controller, Duration::from_secs(20));
    let o = plant.join().expect("plant side");
    let _ = wait(&mut bridge, Duration::from_secs(20));
    let text = common::text(&o);
    let ctl_log = log_text(&dir.path().join("controller.log"));
    // The controller: a stale-sensor safe stop (exit 13), or plant-gone (16) if Zenoh
    // closed the link first; either sends zero torque with the amplifiers disabled.
    let code = c_status.and_then(|s| s.code());
    assert!(
        matches!(code, Some(13) | Some(16)),
        "controller exit {code:?}: {ctl_log}"
    );
    // The plant: its watchdog tripped (no command for devices.watchdog_timeout_s) and
    // disabled the amplifiers; the run went on to its end and was recorded.
    let rec = common::recording(&out);
    let trip = rec
        .events
        .iter()
        .find(|e| e["source"] == "plant-daemon" && e["kind"] == "watchdog");
    assert!(trip.is_some(), "no watchdog trip recorded:\n{text}");
    let last = rec.plant.last().expect("truth");
    assert!(
        last.time_s > 3.9,
        "the plant's record ends at {} s",
        last.time_s
    );
    assert_eq!(
        last.amp_status[0] & msr_shared::wire::amp::ENABLED,
        0,
        "amplifier 1 still enabled at the end"
    );
    assert_eq!(last.amp_status[1] & msr_shared::wire::amp::ENABLED, 0);
    assert!(
        rec.events
            .iter()
            .any(|e| e["source"] == "bridge" && e["kind"] == "link-lost"),
        "the plant-side bridge did not record the lost link"
    );
    assert!(
        !o.status.success(),
        "a cut link is a run that ended badly:\n{text}"
    );
    println!(
        "cut link: controller exit {code:?}; {}",
        text.lines().last().unwrap_or("")
    );
}

/// `msr-hil tune` on the plant's host changes the gains of the controller on the other
/// host: the plant-side bridge serves the tuning service and asks the controller side
/// over the link; the answer names the cycle, and the controller's `tuning` event, which
/// comes back over the events stream, names the same cycle.
#[test]
fn live_tuning_on_the_plants_host_reaches_the_remote_controller() {
    let _one = ONE_AT_A_TIME.lock().unwrap_or_else(|e| e.into_inner());
    let net = match Netns::create("t") {
        Ok(n) => n,
        Err(why) => return skip(&why),
    };
    let dir = common::temp_dir("remote-tune");
    let out = dir.path().join("run");
    let (pi, ci) = (common::instance("tplant"), common::instance("tctl"));
    let link = format!("t{}t", std::process::id());
    let (mut bridge, mut controller) = start_controller_side(&net, dir.path(), &ci, &link, "paper");
    let plant = {
        let net_plant = net.plant.clone();
        let out = out.clone();
        let (pi, link) = (pi.clone(), link.clone());
        std::thread::spawn(move || {
            let net = Netns {
                plant: net_plant,
                controller: String::new(),
                veth: (String::new(), String::new()),
            };
            let o = run_plant_side(&net, &out, &pi, &link, &["--duration", "3"]);
            std::mem::forget(net);
            o
        })
    };
    let linked = common::poll(Duration::from_secs(60), Duration::from_millis(20), || {
        log_text(&out.join("bridge.log"))
            .contains("is linked")
            .then_some(())
    });
    assert!(linked.is_some(), "never linked");
    let tune = |args: &[&str]| {
        let o = Command::new("ip")
            .args(["netns", "exec", &net.plant])
            .arg(common::bin("msr-hil"))
            .args(["tune", "--instance", &pi, "--timeout", "20"])
            .args(args)
            .stdin(Stdio::null())
            .output()
            .expect("run msr-hil tune");
        (o.status.code(), common::text(&o))
    };
    let (code, set_text) = tune(&["set", "k2=0.8"]);
    assert_eq!(code, Some(0), "tune set over the link:\n{set_text}");
    let cycle: u64 = set_text
        .lines()
        .find_map(|l| l.split("applied at cycle ").nth(1))
        .and_then(|c| c.trim().parse().ok())
        .unwrap_or_else(|| panic!("no cycle in:\n{set_text}"));
    let (code, get_text) = tune(&["get"]);
    assert_eq!(code, Some(0), "tune get over the link:\n{get_text}");
    assert!(
        get_text
            .lines()
            .any(|l| l.split_whitespace().collect::<Vec<_>>() == ["k2", "=", "0.8"]),
        "k2 is not 0.8 in:\n{get_text}"
    );
    let (code, bad_text) = tune(&["set", "k2=-1"]);
    assert_eq!(code, Some(1), "a refused change over the link:\n{bad_text}");
    assert!(bad_text.contains("controller.gains.k2"), "{bad_text}");

    let o = plant.join().expect("plant side");
    let _ = wait(&mut controller, Duration::from_secs(20));
    let _ = wait(&mut bridge, Duration::from_secs(20));
    assert!(
        o.status.success(),
        "the tuned remote run failed:\n{}\ncontroller: {}",
        common::text(&o),
        log_text(&dir.path().join("controller.log"))
    );
    let rec = common::recording(&out);
    let events: Vec<_> = rec
        .events
        .iter()
        .filter(|e| e["source"] == "controller" && e["kind"] == "tuning")
        .collect();
    assert!(
        events.iter().any(|e| e["cycle"].as_u64() == Some(cycle)),
        "no recorded tuning event names cycle {cycle}: {events:?}"
    );
    println!(
        "remote tuning: applied at cycle {cycle}; {} tuning events",
        events.len()
    );
}
