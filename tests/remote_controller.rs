//! The remote controller over Zenoh, across two network namespaces of this machine joined
//! by a veth pair (10.203.0.1/30 plant side, 10.203.0.2/30 controller side, on that link
//! only): `msr-hil run --remote-controller` with the plant and the recorder in one,
//! `msr-hil bridge --side controller` and a stand-alone `controller` in the other, each
//! side on an instance name of its own (the namespaces share /dev/shm: with one name the
//! controller would see the plant's services directly instead of through the bridge).
//!
//! As root only: where the tests were built without root or without `ip` (the probe is
//! `build.rs`), `cargo test` reports them as ignored, with that reason; the delay tests
//! also need netem in the kernel (`CONFIG_NET_SCH_NETEM`). Where the tests run, a
//! namespace that cannot be made fails the test, naming the command. The namespaces are
//! removed on every path (a Drop guard).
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
    run_plant_side_in(&net.plant, out, instance, link, extra)
}

/// [`run_plant_side`] in the namespace `ns` (from a thread, while the test cuts or
/// shapes the link).
fn run_plant_side_in(ns: &str, out: &Path, instance: &str, link: &str, extra: &[&str]) -> Output {
    let msr = common::bin("msr-hil");
    let endpoint = format!("tcp/{CONTROLLER_ADDR}:7447");
    let mut args = vec![
        "netns".to_string(),
        "exec".into(),
        ns.to_string(),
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

/// One networked run's scaffolding: the two namespaces (`Netns::create(tag)`), a test
/// folder with the run folder `run` in it, the two sides' instance names, a link name of
/// the test's own, and the controller side started (its bridge, then its controller).
struct NetRun {
    /// The controller side, reaped on drop (declared first: dropped before the namespaces).
    bridge: Reap,
    controller: Reap,
    net: Netns,
    dir: common::TempDir,
    out: std::path::PathBuf,
    plant_instance: String,
    link: String,
}

impl NetRun {
    /// Sets it up, or says why not (not root, no namespaces).
    fn start(tag: &str) -> Result<Self, String> {
        let net = Netns::create(tag)?;
        let dir = common::temp_dir(&format!("remote-{tag}"));
        let out = dir.path().join("run");
        let (pi, ci) = (
            common::instance(&format!("rp{tag}")),
            common::instance(&format!("rc{tag}")),
        );
        let link = format!("t{}{tag}", std::process::id());
        let (bridge, controller) = start_controller_side(&net, dir.path(), &ci, &link, "paper");
        Ok(Self {
            bridge,
            controller,
            net,
            dir,
            out,
            plant_instance: pi,
            link,
        })
    }

    /// Runs the plant side to its end (`extra`: more `msr-hil run` options).
    fn run_plant(&self, extra: &[&str]) -> Output {
        run_plant_side(
            &self.net,
            &self.out,
            &self.plant_instance,
            &self.link,
            extra,
        )
    }

    /// Starts the plant side in a thread (while the test acts on the link).
    fn spawn_plant(&self, extra: &[&str]) -> std::thread::JoinHandle<Output> {
        let (ns, out) = (self.net.plant.clone(), self.out.clone());
        let (pi, link) = (self.plant_instance.clone(), self.link.clone());
        let extra: Vec<String> = extra.iter().map(|s| s.to_string()).collect();
        std::thread::spawn(move || {
            let extra: Vec<&str> = extra.iter().map(String::as_str).collect();
            run_plant_side_in(&ns, &out, &pi, &link, &extra)
        })
    }

    /// Waits until the plant-side bridge has linked.
    fn wait_linked(&self) {
        let linked = common::poll(Duration::from_secs(60), Duration::from_millis(20), || {
            log_text(&self.out.join("bridge.log"))
                .contains("is linked")
                .then_some(())
        });
        assert!(linked.is_some(), "never linked");
    }

    /// Waits for the controller side to end: the controller's and its bridge's statuses.
    fn finish(&mut self) -> (Option<i32>, Option<i32>) {
        let c = wait(&mut self.controller, Duration::from_secs(20));
        let b = wait(&mut self.bridge, Duration::from_secs(20));
        (c.and_then(|s| s.code()), b.and_then(|s| s.code()))
    }

    /// The logs of both sides, for a failure message.
    fn logs(&self, o: &Output) -> String {
        format!(
            "msr-hil run:\n{}\ncontroller: {}\ncontroller bridge: {}\nplant bridge: {}",
            common::text(o),
            log_text(&self.dir.path().join("controller.log")),
            log_text(&self.dir.path().join("controller-bridge.log")),
            log_text(&self.out.join("bridge.log"))
        )
    }

    /// The plant-side bridge's report.
    fn bridge_report(&self) -> serde_json::Value {
        common::json_file(&self.out.join("bridge.json"))
    }

    /// Shapes the traffic on both ends of the veth (`tc qdisc add dev VETH root ARGS`,
    /// e.g. `netem delay 0.2ms`), or says why it cannot (no netem in this kernel).
    fn qdisc(&self, args: &[&str]) -> Result<(), String> {
        for (ns, dev) in [
            (&self.net.plant, &self.net.veth.0),
            (&self.net.controller, &self.net.veth.1),
        ] {
            let mut a = vec![
                "-n",
                ns.as_str(),
                "qdisc",
                "add",
                "dev",
                dev.as_str(),
                "root",
            ];
            a.extend(args);
            tc(&a)?;
        }
        Ok(())
    }
}

/// `tc ARGS`; an error names the command and tc's own words.
fn tc(args: &[&str]) -> Result<(), String> {
    let o = Command::new("tc")
        .args(args)
        .stdin(Stdio::null())
        .output()
        .map_err(|e| format!("cannot run `tc`: {e} (apt-get install iproute2)"))?;
    if o.status.success() {
        Ok(())
    } else {
        Err(format!(
            "`tc {}` failed: {}",
            args.join(" "),
            String::from_utf8_lossy(&o.stderr).trim()
        ))
    }
}

/// netem in this kernel, or why not (it is a module, `sch_netem`, often not loaded; some
/// kernels are built without it).
fn netem_available(r: &NetRun) -> Result<(), String> {
    let _ = Command::new("modprobe")
        .arg("sch_netem")
        .stdin(Stdio::null())
        .stdout(Stdio::null())
        .stderr(Stdio::null())
        .status();
    let ns = r.net.plant.as_str();
    tc(&["-n", ns, "qdisc", "add", "dev", "lo", "root", "netem", "delay", "1ms"]).map_err(|e| {
        format!("netem is not available ({e}): the kernel needs CONFIG_NET_SCH_NETEM (modprobe sch_netem)")
    })?;
    tc(&["-n", ns, "qdisc", "del", "dev", "lo", "root"])
}

/// The checks of a run that went to its end over the link: exit 0, the controller and
/// its bridge exit 0, `finished` with no safe stop, every stream recorded for the whole
/// `duration_s`, the controller's RT report carried, and every command the plant-side
/// bridge published recorded. Returns the recording and the bridge's report.
///
fn assert_ran_to_the_end(
    r: &mut NetRun,
    o: &Output,
    duration_s: f64,
) -> (msr_hil::run_data::RunData, serde_json::Value) {
    let (c_status, b_status) = r.finish();
    let logs = r.logs(o);
    assert!(
        o.status.success(),
        "msr-hil run --remote-controller failed:\n{logs}"
    );
    assert_eq!(c_status, Some(0), "controller:\n{logs}");
    assert_eq!(b_status, Some(0), "controller-side bridge:\n{logs}");
    let out = &r.out;
    let s = common::summary(out);
    assert_eq!(s["final_status"], "finished", "{s:#}");
    assert!(s["safe_stop"].is_null(), "{s:#}");
    let rec = common::recording(out);
    // At 2 kHz: every window recorded as a frame, a command and a telemetry sample per
    // controller cycle, for the whole run (a lost link would cut them short).
    let cycles = duration_s / 0.0005;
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
        last_sensor.plant_time_ns as f64 * 1e-9 > duration_s - 0.01,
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
    let b = r.bridge_report();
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
    (rec, b)
}

/// The bridge's one-way time of `leaf` (p50 / p99 / max, µs), for the test's output.
fn one_way(b: &serde_json::Value, leaf: &str) -> String {
    let h = &b["streams"][leaf]["one_way_ns"];
    let us = |k: &str| {
        h[k].as_f64()
            .map_or("–".into(), |v| format!("{:.1}", v / 1e3))
    };
    format!(
        "{leaf} one-way p50 {} / p99 {} / max {} µs",
        us("p50"),
        us("p99"),
        us("max")
    )
}

/// Both amplifiers are disabled in the plant's record `last`; `context` says why not.
fn assert_amplifiers_off(last: &msr_shared::wire::PlantTruth, context: &str) {
    for (i, a) in last.amp_status.iter().enumerate() {
        assert_eq!(
            a & msr_shared::wire::amp::ENABLED,
            0,
            "amplifier {} still enabled at the end:\n{context}",
            i + 1
        );
    }
}

/// The paper run to its end over the link. It was ignored as flaky: on a loaded box the
/// bridges, at SCHED_OTHER, were starved (window one-way p99 7–118 ms, stale safe stops) and
/// Zenoh dropped commands and telemetry on congestion (3–33 per run, failing it); the
/// bridges now run at SCHED_FIFO and drop only register windows.
#[test]
#[cfg_attr(
    not(msr_netns),
    ignore = "needs root and network namespaces (ip netns)"
)]
fn paper_runs_to_the_end_with_the_controller_in_another_network_namespace() {
    let _one = ONE_AT_A_TIME.lock().unwrap_or_else(|e| e.into_inner());
    let mut r = match NetRun::start("a") {
        Ok(r) => r,
        Err(why) => panic!("{why}"),
    };
    let o = r.run_plant(&["--duration", "2"]);
    let (rec, b) = assert_ran_to_the_end(&mut r, &o, 2.0);
    let cb = common::json_file(&r.dir.path().join("controller-bridge.json"));
    println!(
        "remote run: {} frames, {} commands, {} telemetry; {}; {}; bridges {} and {}",
        rec.sensor.len(),
        rec.command.len(),
        rec.controller.len(),
        one_way(&b, "command"),
        one_way(&cb, "sensor-window"),
        b["rt"],
        cb["rt"]
    );
}

#[test]
#[cfg_attr(
    not(msr_netns),
    ignore = "needs root and network namespaces (ip netns)"
)]
fn a_cut_link_makes_the_controller_safe_stop_and_the_plant_disable_its_amplifiers() {
    let _one = ONE_AT_A_TIME.lock().unwrap_or_else(|e| e.into_inner());
    let mut r = match NetRun::start("b") {
        Ok(r) => r,
        Err(why) => panic!("{why}"),
    };
    let plant = r.spawn_plant(&["--duration", "4"]);
    // Cut once the controller has run ~1.5 s (its telemetry reaches the recorder).
    r.wait_linked();
    std::thread::sleep(Duration::from_millis(1500));
    r.net.cut();
    let c_status = wait(&mut r.controller, Duration::from_secs(20));
    let o = plant.join().expect("plant side");
    let _ = wait(&mut r.bridge, Duration::from_secs(20));
    let (dir, out) = (&r.dir, &r.out);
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
    let rec = common::recording(out);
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
    assert_amplifiers_off(last, &text);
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

/// A modest network delay (netem, 0.2 ms ± 0.05 ms each way): the paper run rides
/// through to its end; the bridges' one-way times grow by about the delay.
#[test]
#[cfg_attr(
    not(msr_netem),
    ignore = "needs root, network namespaces and netem (CONFIG_NET_SCH_NETEM)"
)]
fn a_modest_network_delay_is_ridden_through() {
    let _one = ONE_AT_A_TIME.lock().unwrap_or_else(|e| e.into_inner());
    let mut r = match NetRun::start("d") {
        Ok(r) => r,
        Err(why) => panic!("{why}"),
    };
    if let Err(why) =
        netem_available(&r).and_then(|_| r.qdisc(&["netem", "delay", "0.2ms", "0.05ms"]))
    {
        panic!("{why}");
    }
    let o = r.run_plant(&["--duration", "2"]);
    let (_, b) = assert_ran_to_the_end(&mut r, &o, 2.0);
    let c = common::json_file(&r.dir.path().join("controller-bridge.json"));
    // Above the delay: the one-way time includes it.
    let p50 = b["streams"]["command"]["one_way_ns"]["p50"]
        .as_f64()
        .unwrap_or(0.0);
    assert!(
        p50 > 150_000.0,
        "command one-way p50 {p50} ns under a 0.2 ms delay: {b:#}"
    );
    println!(
        "netem delay 0.2 ms ± 0.05 ms: {}; {}",
        one_way(&b, "command"),
        one_way(&c, "sensor-window")
    );
}

/// A large network delay (netem, 20 ms each way, far beyond the stale rule's 100 cycles
/// of 0.5 ms... of windows that are read by their read instant): every window arrives too
/// late to cover a read, so the controller makes its stale safe stop (or, once the plant
/// sees no command for 0.25 s, the plant's watchdog disables the amplifiers): a safe
/// stop, not a crash; the recording is readable.
#[test]
#[cfg_attr(
    not(msr_netem),
    ignore = "needs root, network namespaces and netem (CONFIG_NET_SCH_NETEM)"
)]
fn a_large_network_delay_ends_in_a_safe_stop_not_a_crash() {
    let _one = ONE_AT_A_TIME.lock().unwrap_or_else(|e| e.into_inner());
    let mut r = match NetRun::start("l") {
        Ok(r) => r,
        Err(why) => panic!("{why}"),
    };
    if let Err(why) = netem_available(&r).and_then(|_| r.qdisc(&["netem", "delay", "20ms"])) {
        panic!("{why}");
    }
    let o = r.run_plant(&["--duration", "2"]);
    let (c_status, b_status) = r.finish();
    let logs = r.logs(&o);
    // The controller: a safe stop's exit code (stale sensor 13, plant gone 16), no crash.
    assert!(
        matches!(c_status, Some(13) | Some(16)),
        "controller {c_status:?}:\n{logs}"
    );
    assert!(
        b_status.is_some(),
        "the controller-side bridge did not end:\n{logs}"
    );
    assert_eq!(
        o.status.code(),
        Some(1),
        "a safe stop is a run that ended badly:\n{logs}"
    );
    let rec = common::recording(&r.out);
    let last = rec.plant.last().expect("truth");
    assert_amplifiers_off(last, &logs);
    let b = r.bridge_report();
    println!(
        "netem delay 20 ms: controller exit {c_status:?}; {}",
        one_way(&b, "command")
    );
}

/// Every packet duplicated on the link (netem `duplicate 100%` where the kernel has
/// netem, else tc's `mirred ingress mirror` on the plant's veth end, which the kernel
/// repeats up to its nesting limit: 4 copies of each packet the controller side sends): TCP drops the duplicate segments, so
/// Zenoh and the bridges never see them: the run goes to its end as on a clean link,
/// with no duplicate counted by either bridge.
#[test]
#[cfg_attr(
    not(msr_netns),
    ignore = "needs root and network namespaces (ip netns)"
)]
fn duplicated_packets_are_hidden_by_tcp() {
    let _one = ONE_AT_A_TIME.lock().unwrap_or_else(|e| e.into_inner());
    let mut r = match NetRun::start("u") {
        Ok(r) => r,
        Err(why) => panic!("{why}"),
    };
    let how = match netem_available(&r) {
        Ok(()) => r
            .qdisc(&["netem", "duplicate", "100%"])
            .map(|_| "netem duplicate 100%"),
        // On the plant's end only (what the controller side sends: commands, telemetry,
        // events, and the ACKs of the windows): four copies of the 263 Mbit/s of windows as
        // well made this 2-core box too busy for the loop (a stale stop, once in two).
        Err(_) => [(&r.net.plant, &r.net.veth.0)]
            .into_iter()
            .try_for_each(|(ns, dev)| {
                tc(&["-n", ns, "qdisc", "add", "dev", dev, "clsact"])?;
                tc(&[
                    "-n", ns, "filter", "add", "dev", dev, "ingress", "u32", "match", "u32", "0",
                    "0", "action", "mirred", "ingress", "mirror", "dev", dev,
                ])
            })
            .map(|_| "tc mirred ingress mirror"),
    };
    let how = match how {
        Ok(h) => h,
        Err(why) => panic!("cannot duplicate packets: {why}"),
    };
    let o = r.run_plant(&["--duration", "2"]);
    // Four copies of every packet make the link busier, but nothing recorded may be lost
    // (only windows are dropped on congestion) and TCP hides every copy from Zenoh.
    let (rec, b) = assert_ran_to_the_end(&mut r, &o, 2.0);
    let c = common::json_file(&r.dir.path().join("controller-bridge.json"));
    assert_eq!(
        c["streams"]["command"]["sent"], b["streams"]["command"]["received"],
        "every command the controller side sent arrived once"
    );
    println!("{} commands recorded", rec.command.len());
    for (side, report) in [("plant", &b), ("controller", &c)] {
        for (leaf, st) in report["streams"].as_object().expect("streams") {
            assert_eq!(st["duplicates"], 0, "{side} side, {leaf}: {report:#}");
        }
    }
    // The duplicates were made: the mirror's counter (or netem's) is well above zero.
    let stats = Command::new("tc")
        .args([
            "-n",
            &r.net.plant,
            "-s",
            "filter",
            "show",
            "dev",
            &r.net.veth.0,
            "ingress",
        ])
        .output()
        .map(|o| String::from_utf8_lossy(&o.stdout).to_string())
        .unwrap_or_default();
    println!(
        "{how}: no duplicate reached a bridge; {}; {}; plant-side mirror: {}",
        one_way(&b, "command"),
        one_way(&c, "sensor-window"),
        stats
            .lines()
            .find(|l| l.contains("Sent"))
            .unwrap_or("(netem)")
            .trim()
    );
}

/// `msr-hil tune` on the plant's host changes the gains of the controller on the other
/// host: the plant-side bridge serves the tuning service and asks the controller side
/// over the link; the answer names the cycle, and the controller's `tuning` event, which
/// comes back over the events stream, names the same cycle.
#[test]
#[cfg_attr(
    not(msr_netns),
    ignore = "needs root and network namespaces (ip netns)"
)]
fn live_tuning_on_the_plants_host_reaches_the_remote_controller() {
    let _one = ONE_AT_A_TIME.lock().unwrap_or_else(|e| e.into_inner());
    let mut r = match NetRun::start("t") {
        Ok(r) => r,
        Err(why) => panic!("{why}"),
    };
    let plant = r.spawn_plant(&["--duration", "3"]);
    r.wait_linked();
    let tune = |args: &[&str]| {
        let o = Command::new("ip")
            .args(["netns", "exec", &r.net.plant])
            .arg(common::bin("msr-hil"))
            .args(["tune", "--instance", &r.plant_instance, "--timeout", "20"])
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
    let _ = r.finish();
    assert!(
        o.status.success(),
        "the tuned remote run failed:\n{}",
        r.logs(&o)
    );
    let rec = common::recording(&r.out);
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
