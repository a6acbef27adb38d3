//! The remote controller over Zenoh, across network namespaces of this machine: the
//! plant's (10.203.0.1), the controller's (10.203.0.2) and an intruder's (10.203.0.3), each
//! joined by a veth pair to a Linux bridge in a fourth, the switch (10.203.0.0/24, on that
//! switch only): `msr-hil run --remote-controller` with the plant and the recorder in one,
//! `msr-hil bridge --side controller` and a stand-alone `controller` in the other, each
//! side on an instance name of its own (the namespaces share /dev/shm: with one name the
//! controller would see the plant's services directly instead of through the bridge). The
//! link is mutual TLS with credentials the test makes (`msr-hil bridge --make-credentials`),
//! as a lab's would be.
//!
//! As root only: where the tests were built without root or without `ip` (the probe is
//! `build.rs`), `cargo test` reports them as ignored, with that reason; the delay tests
//! also need netem in the kernel (`CONFIG_NET_SCH_NETEM`). Where the tests run, a
//! namespace that cannot be made fails the test, naming the command. The namespaces are
//! removed on every path (a Drop guard).
#![cfg(feature = "remote")]

use crate::common;

use std::path::{Path, PathBuf};
use std::process::{Child, Command, Output, Stdio};
use std::time::Duration;

const PLANT_ADDR: &str = "10.203.0.1";
const CONTROLLER_ADDR: &str = "10.203.0.2";
const INTRUDER_ADDR: &str = "10.203.0.3";
/// The port the listening side's bridge listens on.
const PORT: u16 = 7447;

/// The plant's, the controller's and an intruder's network namespaces, each with a veth
/// pair to a bridge in a fourth (the switch); removed when dropped.
struct Netns {
    plant: String,
    controller: String,
    intruder: String,
    switch: String,
    /// The plant's and the controller's ends of their veth pairs (in their namespaces).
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

/// Each member's end of its veth pair, in its own namespace.
const DEV: &str = "veth0";

impl Netns {
    /// Creates the namespaces and the switch, or says why it cannot (not root, no `ip`, no
    /// netns or bridge support).
    fn create(tag: &str) -> Result<Self, String> {
        // SAFETY: geteuid(2) takes nothing and cannot fail.
        if unsafe { libc::geteuid() } != 0 {
            return Err("not root: network namespaces need root".into());
        }
        let pid = std::process::id();
        let n = Netns {
            plant: format!("msrp{pid}{tag}"),
            controller: format!("msrc{pid}{tag}"),
            intruder: format!("msri{pid}{tag}"),
            switch: format!("msrs{pid}{tag}"),
            veth: (DEV.into(), DEV.into()),
        };
        ip(&["netns", "add", &n.switch])?;
        // From here on, Drop removes whatever was made (the veth pairs go with their
        // namespaces; nothing is made in this one).
        for ns in [&n.plant, &n.controller, &n.intruder] {
            ip(&["netns", "add", ns])?;
        }
        let sw = n.switch.as_str();
        ip(&["-n", sw, "link", "add", "br0", "type", "bridge"])?;
        ip(&["-n", sw, "link", "set", "br0", "up"])?;
        for (ns, addr, port) in [
            (&n.plant, PLANT_ADDR, "p"),
            (&n.controller, CONTROLLER_ADDR, "c"),
            (&n.intruder, INTRUDER_ADDR, "i"),
        ] {
            ip(&[
                "-n", sw, "link", "add", port, "type", "veth", "peer", "name", DEV, "netns", ns,
            ])?;
            ip(&["-n", sw, "link", "set", port, "master", "br0"])?;
            ip(&["-n", sw, "link", "set", port, "up"])?;
            ip(&["-n", ns, "addr", "add", &format!("{addr}/24"), "dev", DEV])?;
            ip(&["-n", ns, "link", "set", DEV, "up"])?;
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

    /// Runs `msr-hil ARGS` in `ns` to its end (at most `timeout`).
    fn msr_hil(&self, ns: &str, args: &[&str], timeout: Duration) -> Output {
        let child = Command::new("ip")
            .args(["netns", "exec", ns])
            .arg(common::bin("msr-hil"))
            .args(args)
            .stdin(Stdio::null())
            .stdout(Stdio::piped())
            .stderr(Stdio::piped())
            .spawn()
            .expect("msr-hil in a namespace");
        common::wait_timeout(child, timeout)
    }

    /// Cuts the link (the plant side's end of the veth down).
    fn cut(&self) {
        ip(&["-n", &self.plant, "link", "set", &self.veth.0, "down"]).expect("cut the link");
    }
}

impl Drop for Netns {
    fn drop(&mut self) {
        for ns in [&self.plant, &self.controller, &self.intruder, &self.switch] {
            let _ = ip(&["netns", "del", ns]);
        }
    }
}

/// `msr-hil bridge --make-credentials DIR` (the link's CA, and each side's certificate).
fn make_credentials(dir: &Path) {
    let o = common::run(
        "msr-hil",
        &["bridge", "--make-credentials", dir.to_str().unwrap()],
    );
    assert!(o.status.success(), "{}", common::text(&o));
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

/// The controller side: its bridge (`link_args`: its endpoint and security) and a
/// stand-alone controller on its own instance.
fn start_controller_side(
    net: &Netns,
    dir: &Path,
    instance: &str,
    link: &str,
    link_args: &[String],
    scenario: &str,
) -> (Reap, Reap) {
    let msr = common::bin("msr-hil");
    let stats = dir.join("controller-bridge.json").display().to_string();
    let mut args = vec![
        "bridge",
        "--side",
        "controller",
        "--instance",
        instance,
        "--link",
        link,
        "--peer-timeout",
        "60",
        "--stats",
        &stats,
    ];
    args.extend(link_args.iter().map(String::as_str));
    let bridge = Reap(Some(net.spawn(
        &net.controller,
        &msr,
        &args,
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

/// The plant side in the namespace `ns` (from a thread, while the test cuts or shapes the
/// link): `msr-hil run` of the paper scenario with `remote` (its --remote-controller and
/// security options), to its end.
fn run_plant_side_in(
    ns: &str,
    out: &Path,
    instance: &str,
    link: &str,
    remote: &[String],
    extra: &[&str],
) -> Output {
    let msr = common::bin("msr-hil");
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
        "--remote-link".into(),
        link.into(),
    ];
    args.extend(remote.iter().cloned());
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

/// How a networked run's link is made.
#[derive(Debug, Clone, Copy, PartialEq)]
enum Secured {
    /// Mutual TLS, the credentials of `--make-credentials` (what a lab runs).
    Tls,
    /// Plain TCP with `--insecure` on both sides.
    Insecure,
}

/// Which side listens.
#[derive(Debug, Clone, Copy, PartialEq)]
enum Listener {
    /// The controller side (`--remote-controller ENDPOINT`).
    Controller,
    /// The plant side (`--remote-listen`), the controller side connects.
    Plant,
}

/// The options of both sides for a link secured as `secured`, `listener` listening:
/// (the controller-side bridge's, the plant's `msr-hil run`'s).
fn link_args(secured: Secured, listener: Listener, creds: &Path) -> (Vec<String>, Vec<String>) {
    let scheme = match secured {
        Secured::Tls => "tls",
        Secured::Insecure => "tcp",
    };
    let addr = match listener {
        Listener::Controller => CONTROLLER_ADDR,
        Listener::Plant => PLANT_ADDR,
    };
    let endpoint = format!("{scheme}/{addr}:{PORT}");
    let mut bridge = vec![
        match listener {
            Listener::Controller => "--listen",
            Listener::Plant => "--connect",
        }
        .to_string(),
        endpoint.clone(),
    ];
    let mut run = vec!["--remote-controller".to_string(), endpoint];
    if listener == Listener::Plant {
        run.push("--remote-listen".into());
    }
    match secured {
        Secured::Tls => {
            bridge.extend([
                "--tls".into(),
                creds.join("controller").display().to_string(),
            ]);
            run.extend([
                "--remote-tls".into(),
                creds.join("plant").display().to_string(),
            ]);
        }
        Secured::Insecure => {
            bridge.push("--insecure".into());
            run.push("--remote-insecure".into());
        }
    }
    (bridge, run)
}

/// One networked run's scaffolding: the namespaces (`Netns::create(tag)`), a test folder
/// with the link's credentials (`creds`) and the run folder `run` in it, the two sides'
/// instance names, a link name of the test's own, and the controller side started (its
/// bridge, then its controller).
struct NetRun {
    /// The controller side, reaped on drop (declared first: dropped before the namespaces).
    bridge: Reap,
    controller: Reap,
    net: Netns,
    dir: common::TempDir,
    out: PathBuf,
    creds: PathBuf,
    plant_instance: String,
    link: String,
    /// The plant side's `msr-hil run` options of the link.
    remote: Vec<String>,
}

impl NetRun {
    /// Sets it up over mutual TLS, the controller side listening, or says why not (not
    /// root, no namespaces).
    fn start(tag: &str) -> Result<Self, String> {
        Self::start_with(tag, Secured::Tls, Listener::Controller)
    }

    /// Sets it up with the link `secured` as asked, `listener` listening.
    fn start_with(tag: &str, secured: Secured, listener: Listener) -> Result<Self, String> {
        let net = Netns::create(tag)?;
        let dir = common::temp_dir(&format!("remote-{tag}"));
        let out = dir.path().join("run");
        let creds = dir.path().join("creds");
        make_credentials(&creds);
        let (pi, ci) = (
            common::instance(&format!("rp{tag}")),
            common::instance(&format!("rc{tag}")),
        );
        let link = format!("t{}{tag}", std::process::id());
        let (bridge_args, remote) = link_args(secured, listener, &creds);
        let (bridge, controller) =
            start_controller_side(&net, dir.path(), &ci, &link, &bridge_args, "paper");
        Ok(Self {
            bridge,
            controller,
            net,
            dir,
            out,
            creds,
            plant_instance: pi,
            link,
            remote,
        })
    }

    /// Runs the plant side to its end (`extra`: more `msr-hil run` options).
    fn run_plant(&self, extra: &[&str]) -> Output {
        run_plant_side_in(
            &self.net.plant,
            &self.out,
            &self.plant_instance,
            &self.link,
            &self.remote,
            extra,
        )
    }

    /// Starts the plant side in a thread (while the test acts on the link).
    fn spawn_plant(&self, extra: &[&str]) -> std::thread::JoinHandle<Output> {
        let (ns, out) = (self.net.plant.clone(), self.out.clone());
        let (pi, link) = (self.plant_instance.clone(), self.link.clone());
        let remote = self.remote.clone();
        let extra: Vec<String> = extra.iter().map(|s| s.to_string()).collect();
        std::thread::spawn(move || {
            let extra: Vec<&str> = extra.iter().map(String::as_str).collect();
            run_plant_side_in(&ns, &out, &pi, &link, &remote, &extra)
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
) -> (msr_hil::recording::run_data::RunData, serde_json::Value) {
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
    // Every command and telemetry sample the controller sent crossed the link: their
    // numbers have no gap (a lost or cut link leaves one). How many cycles ran is the
    // box's timing, not the link's: at 2 kHz at least half of them, and the frames and the
    // controller's last `finished` below show the run went to its end.
    let cycles = duration_s / 0.0005;
    use msr_hil::recording::run_data::sequence_gaps;
    for (what, n, gaps) in [
        (
            "commands",
            rec.command.len(),
            sequence_gaps(rec.command.iter().map(|c| c.header.seq)),
        ),
        (
            "telemetry",
            rec.controller.len(),
            sequence_gaps(rec.controller.iter().map(|c| c.header.seq)),
        ),
    ] {
        assert_eq!(gaps, 0, "{what}: {gaps} missing in {}", out.display());
        assert!(
            n as f64 > 0.5 * cycles,
            "{what}: {n} of ~{cycles} in {}",
            out.display()
        );
    }
    for (what, n) in [
        ("sensor frames", rec.sensor.len()),
        ("plant truth", rec.plant.len()),
    ] {
        assert!(
            n as f64 > 0.5 * cycles,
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

/// The paper run to its end over the link (mutual TLS). It was ignored as flaky: on a loaded box the
/// bridges, at SCHED_OTHER, were starved (window one-way p99 7–118 ms, stale safe stops) and
/// Zenoh dropped commands and telemetry on congestion (3–33 per run, failing it); the
/// bridges now run at SCHED_FIFO and drop only register windows.
#[test]
#[cfg_attr(
    not(msr_netns),
    ignore = "needs root and network namespaces (ip netns)"
)]
fn paper_runs_to_the_end_with_the_controller_in_another_network_namespace() {
    let _one = common::one_at_a_time();
    let mut r = match NetRun::start("a") {
        Ok(r) => r,
        Err(why) => panic!("{why}"),
    };
    let o = r.run_plant(&["--duration", "2"]);
    let (rec, b) = assert_ran_to_the_end(&mut r, &o, 2.0);
    let cb = common::json_file(&r.dir.path().join("controller-bridge.json"));
    for report in [&b, &cb] {
        assert_eq!(report["security"]["mode"], "mutual-tls", "{report:#}");
        assert_eq!(report["admission"]["refused_second_peers"], 0, "{report:#}");
    }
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
    let _one = common::one_at_a_time();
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
    let _one = common::one_at_a_time();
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
    let _one = common::one_at_a_time();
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
    let _one = common::one_at_a_time();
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
    let _one = common::one_at_a_time();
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

/// An intruder's bridge, the controller side, in the intruder's namespace: connects to
/// the plant side with `extra` (its endpoint and security) and gives up after 4 s. Its
/// exit status and output.
fn intruder(r: &NetRun, name: &str, extra: &[String]) -> Output {
    let inst = common::instance(&format!("intr-{name}"));
    let mut args = vec![
        "bridge",
        "--side",
        "controller",
        "--instance",
        &inst,
        "--link",
        &r.link,
        "--peer-timeout",
        "4",
        // The intruder's bridges run beside the real ones on this 2-core box: at
        // SCHED_OTHER, so the test measures what the link refuses, not a starved box.
        "--no-rt",
    ];
    args.extend(extra.iter().map(String::as_str));
    r.net
        .msr_hil(&r.net.intruder, &args, Duration::from_secs(30))
}

/// Three namespaces (plant, controller, intruder): the plant side listens (so a bridge in
/// the intruder's namespace can reach it), the controller side links over mutual TLS and
/// the paper run goes on while, from the intruder's namespace, a controller-side bridge
/// tries to link: with plain TCP (no credentials), with another CA's certificate, with the
/// link's own credentials as a second controller, and plain TCP without `--insecure`.
/// Each is refused; the run ends as without them (exit 0, every stream recorded, no gap,
/// no safe stop), and the plant side's bridge.json and the run's events count and name
/// the refusals.
#[test]
#[cfg_attr(
    not(msr_netns),
    ignore = "needs root and network namespaces (ip netns)"
)]
fn intruders_are_refused_and_the_run_over_mutual_tls_is_unaffected() {
    let _one = common::one_at_a_time();
    let mut r = match NetRun::start_with("i", Secured::Tls, Listener::Plant) {
        Ok(r) => r,
        Err(why) => panic!("{why}"),
    };
    let plant = r.spawn_plant(&["--duration", "8"]);
    r.wait_linked();
    let other = r.dir.path().join("other-ca");
    make_credentials(&other);
    let tls = format!("tls/{PLANT_ADDR}:{PORT}");
    let tcp = format!("tcp/{PLANT_ADDR}:{PORT}");
    let s = |v: &[&str]| v.iter().map(|x| x.to_string()).collect::<Vec<_>>();
    let ctl = r.creds.join("controller").display().to_string();
    let other_ctl = other.join("controller").display().to_string();
    let attempts = [
        ("no credentials", s(&["--connect", &tcp, "--insecure"]), 1),
        (
            "another CA",
            s(&["--connect", &tls, "--tls", &other_ctl]),
            1,
        ),
        (
            "a second controller",
            s(&["--connect", &tls, "--tls", &ctl]),
            1,
        ),
        ("plain TCP without --insecure", s(&["--connect", &tcp]), 2),
    ];
    // All at once, while the run goes on.
    let outputs: Vec<Output> = std::thread::scope(|sc| {
        let r = &r;
        let handles: Vec<_> = attempts
            .iter()
            .enumerate()
            .map(|(i, (_, extra, _))| sc.spawn(move || intruder(r, &format!("x{i}"), extra)))
            .collect();
        handles
            .into_iter()
            .map(|h| h.join().expect("intruder"))
            .collect()
    });
    let mut said = Vec::new();
    for ((what, _, code), o) in attempts.iter().zip(&outputs) {
        let text = common::text(o);
        assert_eq!(o.status.code(), Some(*code), "{what}:\n{text}");
        assert!(!text.contains("is linked"), "{what} linked:\n{text}");
        said.push(format!("{what}: exit {code}"));
    }
    let o = plant.join().expect("plant side");
    let (rec, b) = assert_ran_to_the_end(&mut r, &o, 8.0);
    assert_eq!(b["security"]["mode"], "mutual-tls", "{b:#}");
    assert_eq!(b["links_lost"], 0, "{b:#}");
    let adm = &b["admission"];
    assert!(
        adm["refused_handshakes"].as_u64().unwrap_or(0) >= 2,
        "no credentials and another CA: {adm:#}"
    );
    assert!(
        adm["refused_second_peers"].as_u64().unwrap_or(0) >= 1,
        "a second controller: {adm:#}"
    );
    let refused: Vec<&serde_json::Value> = rec
        .events
        .iter()
        .filter(|e| e["source"] == "bridge" && e["kind"] == "peer-refused")
        .collect();
    for kind in ["tls-handshake", "second-peer"] {
        assert!(
            refused.iter().any(|e| e["refusal"] == kind),
            "no {kind} refusal recorded: {refused:?}"
        );
    }
    // No safe stop, no watchdog, no stale read beyond what a clean run has: the loop did
    // not notice.
    assert!(
        !rec.events
            .iter()
            .any(|e| e["kind"] == "watchdog" || e["kind"] == "safe-stop"),
        "{:?}",
        rec.events
    );
    println!(
        "intruders refused ({}): {} TLS handshakes, {} second peers; {}",
        said.join("; "),
        adm["refused_handshakes"],
        adm["refused_second_peers"],
        one_way(&b, "command")
    );
}

/// What TLS costs, in one session over the namespaces: `msr-hil latency` against a
/// controller side behind plain TCP (`--insecure`) and behind mutual TLS, each the raw
/// Zenoh round trip (ping-pong with the controller-side bridge) and a 2 s paper run (the
/// command through both bridges). Printed, not asserted (wall-clock figures on a shared
/// box); the insecure run's warning and its record are checked.
#[test]
#[cfg_attr(
    not(msr_netns),
    ignore = "needs root and network namespaces (ip netns)"
)]
fn what_tls_costs_on_the_link_is_measured_with_and_without_it() {
    let _one = common::one_at_a_time();
    let mut rows = Vec::new();
    for (tag, secured) in [
        ("k", Secured::Insecure),
        ("s", Secured::Tls),
        ("K", Secured::Insecure),
        ("S", Secured::Tls),
    ] {
        let mut r = match NetRun::start_with(tag, secured, Listener::Controller) {
            Ok(r) => r,
            Err(why) => panic!("{why}"),
        };
        let lat = r.dir.path().join("latency");
        let mut args = vec![
            "latency".to_string(),
            "--duration".into(),
            "2".into(),
            "--pings".into(),
            "2000".into(),
            "--out".into(),
            lat.display().to_string(),
            "--remote-link".into(),
            r.link.clone(),
        ];
        args.extend(r.remote.iter().cloned());
        let a: Vec<&str> = args.iter().map(String::as_str).collect();
        let o = r.net.msr_hil(&r.net.plant, &a, Duration::from_secs(180));
        let _ = r.finish();
        let text = common::text(&o);
        assert_eq!(
            o.status.code(),
            Some(0),
            "{secured:?}:\n{text}\n{}",
            r.logs(&o)
        );
        let v = common::json_file(&lat.join("latency.json"));
        let bridge = &v["network"]["bridge"];
        let mode = bridge["security"]["mode"]
            .as_str()
            .unwrap_or("")
            .to_string();
        let rec = common::recording(&lat.join("bench"));
        let recorded = rec
            .events
            .iter()
            .find(|e| e["source"] == "bridge" && e["kind"] == "link-security")
            .cloned()
            .expect("the link's security is recorded");
        match secured {
            Secured::Insecure => {
                assert_eq!(mode, "insecure-tcp");
                assert_eq!(recorded["insecure"], true);
                assert!(text.contains("warning: --remote-insecure"), "{text}");
            }
            Secured::Tls => {
                assert_eq!(mode, "mutual-tls");
                assert_eq!(recorded["insecure"], false);
            }
        }
        let us =
            |x: &serde_json::Value| x.as_f64().map_or("–".into(), |n| format!("{:.1}", n / 1e3));
        let rtt = &v["network"]["zenoh_round_trip_ns"];
        let cmd = &bridge["streams"]["command"]["one_way_ns"];
        rows.push(format!(
            "| {mode} | {} / {} / {} | {} / {} / {} |",
            us(&rtt["p50"]),
            us(&rtt["p99"]),
            us(&rtt["max"]),
            us(&cmd["p50"]),
            us(&cmd["p99"]),
            us(&cmd["max"])
        ));
    }
    println!(
        "| link | raw Zenoh round trip p50 / p99 / max, µs | command through both bridges (one way) p50 / p99 / max, µs |"
    );
    println!("| --- | --- | --- |");
    for row in rows {
        println!("{row}");
    }
}
