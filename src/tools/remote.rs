//! A run whose controller is behind a Zenoh link (`msr-hil run --remote-controller`):
//! the checks of the remote options and of the network faults ([`plan`]), and the start
//! of the plant-side bridge ([`start_bridge`]). With `--remote-controller loopback` the
//! run also starts the controller side on this host: `msr-hil bridge --side controller`
//! and a stand-alone `controller` on an instance of their own, linked to the plant-side
//! bridge over Zenoh TCP on 127.0.0.1, so the whole networked path is real and a network
//! fault can be injected without root or a second machine.
//!
//! Between hosts the link is mutual TLS (`--remote-tls DIR`, the plant side's credentials
//! from `msr-hil bridge --make-credentials`); plain TCP beyond loopback only with
//! `--remote-insecure` (see [`crate::tools::bridge::security`]).
//!
//! The network fault (`network-outage`, target [`msr_shared::faults::FaultTarget::Network`]) is executed by
//! the plant-side bridge, as its outage window (`msr-hil bridge --outage AT:DUR`); the
//! plant daemon and the controller never act on it, and a run without a remote
//! controller refuses it before anything starts.

use crate::machine::faults::network_faults;
use crate::machine::launch::{ChildProc, Program, describe};
use crate::machine::run::{
    ControllerLink, LINK_CHILD, LOOPBACK, LinkStart, Linked, Remote, RunArgs, RunOutcome,
    refuse_network_faults,
};
use anyhow::bail;
use msr_shared::Scenario;
use msr_shared::config::TimeMode;
use msr_shared::faults::{FaultKind, FaultSpec, FaultStart};
use msr_shared::seconds::Seconds;
use msr_shared::services::ServiceNames;
use std::path::{Path, PathBuf};
use std::sync::atomic::{AtomicBool, Ordering};
use std::time::{Duration, Instant};

/// `--remote-timeout`: how long to wait for the controller side, up to a day.
pub const REMOTE_TIMEOUT: Seconds = Seconds::positive(86_400.0);

/// The flags of the link's security on `msr-hil run` and `msr-hil latency`.
#[cfg(feature = "remote")]
pub const REMOTE_FLAGS: crate::tools::bridge::security::Flags =
    crate::tools::bridge::security::Flags {
        tls: "--remote-tls",
        insecure: "--remote-insecure",
    };

/// The plant-side bridge's report in a run folder (`msr-hil bridge --stats`).
pub const BRIDGE_FILE: &str = "bridge.json";
/// The loopback controller-side bridge's report in the run folder.
pub const FAR_BRIDGE_FILE: &str = "controller-bridge.json";

/// The plant-side bridge's name among the children (it sets its own SCHED_FIFO, below the
/// loops', unless `--no-rt`; the supervisor's SCHED_FIFO check skips it: a link child).
pub const BRIDGE_CHILD: &str = LINK_CHILD;
/// The loopback controller-side bridge's name among the children (starts with
/// [`BRIDGE_CHILD`]: the same).
pub const FAR_BRIDGE_CHILD: &str = "bridge (controller side)";

/// A checked remote controller: what [`start_bridge`] starts.
#[derive(Debug, Clone)]
pub struct Plan {
    /// The options as given.
    pub remote: Remote,
    /// The plant-side bridge's endpoint (loopback: `tcp/127.0.0.1:PORT`).
    pub endpoint: String,
    /// The plant-side bridge listens (else it connects).
    pub listen: bool,
    /// The bridge's outage window, `AT:DUR` (from a `network-outage` fault or
    /// `--network-outage`).
    pub outage: Option<String>,
    /// Loopback: the controller side runs here, listening on this port.
    pub loopback_port: Option<u16>,
    /// The bridges run at SCHED_OTHER (`--no-rt`), else at their SCHED_FIFO priority.
    pub no_rt: bool,
    /// How the link is secured (`mutual-tls`, `loopback-tcp`, `insecure-tcp`).
    pub security: &'static str,
}

impl Plan {
    /// Whether the controller side runs on this host.
    pub fn loopback(&self) -> bool {
        self.loopback_port.is_some()
    }
}

/// Checks the remote-controller options and the network faults of a run (before anything
/// starts: an error here is bad input, exit 2). `Ok(None)`: the controller runs here (and
/// there is no network fault).
pub fn plan(sc: &Scenario, args: &RunArgs) -> anyhow::Result<Option<Plan>> {
    let net = network_faults(sc, &args.faults);
    let Some(r) = &args.remote else {
        refuse_network_faults(&net)?;
        return Ok(None);
    };
    if sc.mode != TimeMode::Realtime {
        bail!(
            "--remote-controller runs realtime only (the bridge carries the register windows, commands, telemetry and events; lockstep's hand-off is not carried over a network); drop --mode lockstep or the scenario's mode = \"lockstep\""
        );
    }
    let loopback = r.endpoint == LOOPBACK;
    if loopback && r.listen {
        bail!(
            "--remote-listen with --remote-controller {LOOPBACK}: the loopback link is set up by the run itself; drop --remote-listen"
        );
    }
    if !loopback {
        check_endpoint(&r.endpoint)?;
    }
    let security = check_security(r, loopback)?;
    check_link(&r.link)?;
    REMOTE_TIMEOUT.check("--remote-timeout", r.timeout_s)?;
    // The bench's process faults act on the children it holds: behind a real link the
    // controller is not one of them; in loopback it is, but not restartable.
    let bench = sc.faults.iter().chain(&args.faults);
    for f in bench {
        let on_controller = matches!(
            f.kind,
            FaultKind::ControllerKill | FaultKind::ControllerStall | FaultKind::ControllerRestart
        );
        if on_controller && (!loopback || f.kind == FaultKind::ControllerRestart) {
            bail!(
                "{} acts on the controller process, which this run does not hold (--remote-controller {}); allowed with a remote controller: the plant's, link, CPU and network faults{}",
                f.kind.name(),
                r.endpoint,
                if loopback {
                    ", controller-kill and controller-stall"
                } else {
                    ""
                }
            );
        }
    }
    let outage = outage_window(sc, r, &net)?;
    if let Some(o) = &outage {
        check_outage(o)?;
    }
    let loopback_port = if loopback { Some(free_port()?) } else { None };
    Ok(Some(Plan {
        endpoint: match loopback_port {
            Some(p) if r.tls.is_some() => format!("tls/127.0.0.1:{p}"),
            Some(p) => format!("tcp/127.0.0.1:{p}"),
            None => r.endpoint.clone(),
        },
        security,
        listen: r.listen,
        outage,
        loopback_port,
        no_rt: args.no_rt,
        remote: r.clone(),
    }))
}

/// The bridge's outage window, `AT:DUR`: the one network fault (start + delay; a fault
/// without `duration_s` lasts past the run's end) or `--network-outage`; never both.
fn outage_window(
    sc: &Scenario,
    r: &Remote,
    net: &[(String, &FaultSpec)],
) -> anyhow::Result<Option<String>> {
    if net.len() > 1 {
        bail!(
            "{} and {} are both network-outage faults; allowed: one per run (the bridge has one outage window)",
            net[0].0,
            net[1].0
        );
    }
    match (net.first(), &r.outage) {
        (Some((field, _)), Some(o)) => bail!(
            "--network-outage {o} and {field} (network-outage) are two outages; allowed: one per run: drop --network-outage or the fault"
        ),
        (None, o) => Ok(o.clone()),
        (Some((field, f)), None) => {
            let at = match f.start {
                FaultStart::At(t) => t,
                // The table refuses other starts for a network fault.
                _ => bail!("{field}.start: a network-outage starts at a time in s"),
            } + f.delay_s;
            let dur = match f.duration_s {
                Some(d) if d > 0.0 => d,
                Some(d) => bail!(
                    "invalid value for `{field}.duration_s`: {d}; allowed: a positive number of seconds for network-outage (absent: to the end of the run)"
                ),
                // To the end of the run: past it.
                None => (sc.duration_s - at).max(0.0) + 60.0,
            };
            Ok(Some(format!("{at}:{dur}")))
        }
    }
}

/// Checks a `--remote-controller` endpoint (`tcp/HOST:PORT`).
#[cfg(feature = "remote")]
pub(crate) fn check_endpoint(e: &str) -> anyhow::Result<()> {
    crate::tools::bridge::link::check_endpoint(e).map_err(|err| {
        anyhow::anyhow!(
            "{err} (or `--remote-controller {LOOPBACK}`: the controller side on this host)"
        )
    })
}

/// The link's security for the plant side (and in loopback the controller side): its
/// mode's name; refused as a bridge refuses it, naming `run`'s flags.
#[cfg(feature = "remote")]
fn check_security(r: &Remote, loopback: bool) -> anyhow::Result<&'static str> {
    use crate::tools::bridge::Side;
    use crate::tools::bridge::security::Security;
    if loopback {
        if r.insecure {
            bail!(
                "--remote-insecure with --remote-controller {LOOPBACK}: the loopback link never leaves this host; drop --remote-insecure"
            );
        }
        if let Some(dir) = &r.tls {
            // Both sides run here: both folders are needed.
            for side in [Side::Plant, Side::Controller] {
                crate::tools::bridge::security::Credentials::load(dir, side)?;
            }
            return Ok("mutual-tls");
        }
        return Ok("loopback-tcp");
    }
    let s = Security::choose(
        std::slice::from_ref(&r.endpoint),
        r.tls.as_deref(),
        r.insecure,
        Side::Plant,
        REMOTE_FLAGS,
    )?;
    Ok(s.name())
}

#[cfg(not(feature = "remote"))]
fn check_security(r: &Remote, _: bool) -> anyhow::Result<&'static str> {
    check_endpoint(&r.endpoint).map(|_| "")
}

/// Checks a link name (`--remote-link`).
#[cfg(feature = "remote")]
pub(crate) fn check_link(link: &str) -> anyhow::Result<()> {
    crate::tools::bridge::keys::Keys::new(link)?;
    Ok(())
}

#[cfg(feature = "remote")]
fn check_outage(o: &str) -> anyhow::Result<()> {
    crate::tools::bridge::Outage::parse(o)?;
    Ok(())
}

/// Without the `remote` feature there is no bridge to run.
#[cfg(not(feature = "remote"))]
pub(crate) fn check_endpoint(_: &str) -> anyhow::Result<()> {
    bail!(
        "--remote-controller: this msr-hil was built without the `remote` feature (Zenoh); build it with default features"
    )
}

#[cfg(not(feature = "remote"))]
pub(crate) fn check_link(link: &str) -> anyhow::Result<()> {
    check_endpoint(link)
}

#[cfg(not(feature = "remote"))]
fn check_outage(o: &str) -> anyhow::Result<()> {
    check_endpoint(o)
}

/// A TCP port of 127.0.0.1 free now (the kernel's pick), for the loopback link.
fn free_port() -> anyhow::Result<u16> {
    let l = std::net::TcpListener::bind(("127.0.0.1", 0)).map_err(|e| {
        anyhow::anyhow!("--remote-controller {LOOPBACK}: no free TCP port on 127.0.0.1: {e}")
    })?;
    Ok(l.local_addr()?.port())
}

/// The far instance of a loopback run: the controller side's own services (the two
/// sides share /dev/shm; with one name the controller would reach the plant's services
/// directly instead of through the bridges).
pub fn far_instance(instance: &str) -> String {
    format!("{}-far", &instance[..instance.len().min(60)])
}

/// What the controller side of a loopback run needs: the controller program and its
/// arguments (those of a local run: scenario, instance, RT flag).
#[derive(Debug)]
pub struct LocalController<'a> {
    /// The controller program (its lock fd, the plant instance's, is not passed on).
    pub bin: &'a Program,
    /// Its arguments for the plant's instance (`--instance` is replaced by the far one).
    pub args: &'a [String],
}

/// Runs the bench with its controller behind a Zenoh link (`args.remote`): the run
/// machinery checks and starts the link through [`BridgeLink`].
pub fn run(args: &RunArgs, interrupt: &AtomicBool) -> anyhow::Result<RunOutcome> {
    crate::machine::run::run_linked(args, &mut BridgeLink::default(), interrupt)
}

/// The plant-side bridge as the run's [`ControllerLink`]: checked by [`plan`], started by
/// [`start_bridge`].
#[derive(Debug, Default)]
pub struct BridgeLink {
    plan: Option<Plan>,
}

impl ControllerLink for BridgeLink {
    fn check(&mut self, sc: &Scenario, args: &RunArgs) -> anyhow::Result<()> {
        self.plan = plan(sc, args)?;
        Ok(())
    }

    fn start(&mut self, at: LinkStart<'_>) -> Result<Linked, String> {
        let Some(r) = &self.plan else {
            return Err("--remote-controller: no remote controller was asked for".into());
        };
        let here = LocalController {
            bin: at.controller,
            args: at.controller_args,
        };
        let children = start_bridge(
            r,
            at.instance,
            at.names,
            at.out_dir,
            at.lock_fd,
            here,
            at.interrupt,
        )?;
        Ok(Linked {
            children,
            event: serde_json::json!({"source": "bench", "kind": "remote-linked",
                "endpoint": r.endpoint, "link": r.remote.link, "loopback": r.loopback(),
                "security": r.security}),
        })
    }
}

/// Starts the plant-side bridge (`msr-hil bridge --side plant`, its output in
/// `bridge.log`, its report in [`BRIDGE_FILE`]), in loopback first the controller side,
/// and waits until the controller side is linked: the bridge then publishes the
/// controller's commands here. Returns the children to supervise in the order
/// [loopback controller, plant-side bridge, loopback controller-side bridge], so that
/// the controller follows the plant (the bench faults' index). `Err`: why not (the
/// bridge's own last line when it gave up).
pub fn start_bridge(
    r: &Plan,
    instance: &str,
    names: &ServiceNames,
    out_dir: &Path,
    lock_fd: Option<std::os::fd::RawFd>,
    controller: LocalController<'_>,
    interrupt: &AtomicBool,
) -> Result<Vec<ChildProc>, String> {
    let exe = std::env::current_exe().map_err(|e| format!("cannot find msr-hil itself: {e}"))?;
    let mut far = Vec::new();
    if let Some(port) = r.loopback_port {
        far = start_far_side(
            &exe, port, instance, &r.remote, r.no_rt, out_dir, controller,
        )?;
    }
    let log = out_dir.join("bridge.log");
    let prog = Program {
        path: exe,
        lock_fd,
        ..Program::default()
    };
    let child = ChildProc::spawn_program(
        BRIDGE_CHILD,
        &prog,
        &plant_side_args(r, instance, out_dir),
        &log,
    )
    .map_err(|e| e.to_string());
    let mut child = match child {
        Ok(c) => c,
        Err(e) => {
            stop_far(&mut far);
            return Err(e);
        }
    };
    let wait = Waiting {
        shown: if r.loopback() {
            format!("{LOOPBACK} ({})", r.endpoint)
        } else {
            r.endpoint.clone()
        },
        log,
        out_dir,
        timeout_s: r.remote.timeout_s,
        interrupt,
    };
    announce(r, &wait.shown);
    match wait.until_linked(instance, names, &mut child, &mut far) {
        Ok(()) => {
            // The controller first (it follows the plant among the children), the
            // controller-side bridge last.
            let mut out = Vec::new();
            let mut far = far.into_iter();
            out.extend(far.next());
            out.push(child);
            out.extend(far);
            Ok(out)
        }
        Err(e) => {
            child.stop(Duration::from_secs(2));
            stop_far(&mut far);
            Err(e)
        }
    }
}

/// Stops the loopback controller side's processes.
fn stop_far(far: &mut [ChildProc]) {
    for c in far.iter_mut() {
        c.stop(Duration::from_secs(2));
    }
}

/// The plant-side bridge's command line for `r`.
fn plant_side_args(r: &Plan, instance: &str, out_dir: &Path) -> Vec<String> {
    let mut a = vec![
        "bridge".to_string(),
        "--side".into(),
        "plant".into(),
        "--instance".into(),
        instance.to_string(),
        "--link".into(),
        r.remote.link.clone(),
        if r.listen { "--listen" } else { "--connect" }.into(),
        r.endpoint.clone(),
        "--peer-timeout".into(),
        r.remote.timeout_s.to_string(),
        "--stats".into(),
        out_dir.join(BRIDGE_FILE).display().to_string(),
    ];
    if let Some(o) = &r.outage {
        a.push("--outage".into());
        a.push(o.clone());
    }
    a.extend(security_args(&r.remote));
    if r.no_rt {
        a.push("--no-rt".into());
    }
    a
}

/// Says how the run waits for the controller side on `shown` (and warns of plain TCP).
fn announce(r: &Plan, shown: &str) {
    if r.security == "insecure-tcp" {
        eprintln!(
            "warning: --remote-insecure: the link to {shown} is plain TCP, neither authenticated nor encrypted: anyone who reaches it can link as the controller side and send the plant commands (recorded in {BRIDGE_FILE} and the run's events); use --remote-tls"
        );
    }
    println!(
        "remote controller: waiting up to {} s for the controller side on {shown} (link {:?}, {})",
        msr_shared::clock::secs_text(r.remote.timeout_s),
        r.remote.link,
        r.security
    );
}

/// The wait for the controller side to link.
struct Waiting<'a> {
    /// The endpoint as the messages name it.
    shown: String,
    /// The plant-side bridge's log.
    log: PathBuf,
    out_dir: &'a Path,
    timeout_s: f64,
    interrupt: &'a AtomicBool,
}

impl Waiting<'_> {
    /// Waits until the controller side publishes commands on `names` (the bridge does
    /// once it is linked); `Err`: the bridge or the loopback side ended, Ctrl-C, or the
    /// timeout, said as the run's failure (the caller stops the children).
    fn until_linked(
        &self,
        instance: &str,
        names: &ServiceNames,
        child: &mut ChildProc,
        far: &mut [ChildProc],
    ) -> Result<(), String> {
        use iceoryx2::prelude::PortFactory as _;
        let node = msr_shared::services::create_node(&format!("bench-remote-{instance}"))
            .map_err(|e| e.to_string())?;
        let command = msr_shared::services::open::<msr_shared::wire::Command>(
            &node,
            &names.command(),
            TimeMode::Realtime,
            0,
        )
        .map_err(|e| e.to_string())?;
        let shown = &self.shown;
        let t = Instant::now();
        loop {
            if command.dynamic_config().number_of_publishers() > 0 {
                println!(
                    "remote controller: linked after {:.1} s; starting the plant",
                    t.elapsed().as_secs_f64()
                );
                return Ok(());
            }
            if let Some(st) = child.poll() {
                return Err(format!(
                    "no remote controller: the plant-side bridge ended ({}) before a controller side linked on {shown}: {} (see {})",
                    describe(&st),
                    self.last_bridge_line(),
                    self.log.display()
                ));
            }
            if let Some((name, st)) = far.iter_mut().find_map(|c| c.poll().map(|s| (c.name, s))) {
                return Err(format!(
                    "no remote controller: the loopback {name} ended ({}) before it linked (see {} and {})",
                    describe(&st),
                    self.out_dir.join("controller.log").display(),
                    self.out_dir.join("controller-bridge.log").display()
                ));
            }
            if self.interrupt.load(Ordering::Relaxed) {
                return Err("interrupted by Ctrl-C while waiting for the remote controller; the run did not start".into());
            }
            if t.elapsed().as_secs_f64() > self.timeout_s + 5.0 {
                return Err(format!(
                    "no remote controller linked on {shown} within {} s",
                    msr_shared::clock::secs_text(self.timeout_s)
                ));
            }
            std::thread::sleep(Duration::from_millis(5));
        }
    }

    /// The plant-side bridge's own last word: its last `msr-hil bridge:` or FAILED line.
    fn last_bridge_line(&self) -> String {
        let text = std::fs::read_to_string(&self.log).unwrap_or_default();
        text.lines()
            .rev()
            .find(|l| l.contains("msr-hil bridge:") || l.contains("FAILED"))
            .unwrap_or("")
            .trim()
            .to_string()
    }
}

/// A bridge's security options for `r`: `--tls DIR` or `--insecure` (or nothing: loopback).
fn security_args(r: &Remote) -> Vec<String> {
    match (&r.tls, r.insecure) {
        (Some(d), _) => vec!["--tls".into(), d.display().to_string()],
        (None, true) => vec!["--insecure".into()],
        (None, false) => vec![],
    }
}

/// Loopback: the controller side on this host, on the far instance: its bridge listening
/// on 127.0.0.1:`port` (it creates the controller's instance services, so it goes first)
/// and the controller (logs `controller-bridge.log`, `controller.log`; the bridge's report
/// [`FAR_BRIDGE_FILE`]). Returns [controller, bridge].
fn start_far_side(
    exe: &Path,
    port: u16,
    instance: &str,
    r: &Remote,
    no_rt: bool,
    out_dir: &Path,
    controller: LocalController<'_>,
) -> Result<Vec<ChildProc>, String> {
    let far = far_instance(instance);
    let prog = Program {
        path: exe.to_path_buf(),
        ..Program::default()
    };
    let timeout = r.timeout_s.to_string();
    let scheme = if r.tls.is_some() { "tls" } else { "tcp" };
    let a: Vec<String> = [
        "bridge",
        "--side",
        "controller",
        "--instance",
        &far,
        "--link",
        &r.link,
        "--listen",
        &format!("{scheme}/127.0.0.1:{port}"),
        "--peer-timeout",
        &timeout,
        "--stats",
        &out_dir.join(FAR_BRIDGE_FILE).display().to_string(),
    ]
    .iter()
    .map(|s| s.to_string())
    .chain(security_args(r))
    .chain(no_rt.then(|| "--no-rt".to_string()))
    .collect();
    let log = out_dir.join("controller-bridge.log");
    let mut bridge =
        ChildProc::spawn_program(FAR_BRIDGE_CHILD, &prog, &a, &log).map_err(|e| e.to_string())?;
    // The bridge has created the far instance's services once it waits for the plant side.
    let t = Instant::now();
    loop {
        let text = std::fs::read_to_string(&log).unwrap_or_default();
        if text.contains("waiting for the plant side") {
            break;
        }
        if let Some(st) = bridge.poll() {
            return Err(format!(
                "the loopback controller-side bridge ended ({}) at start: {} (see {})",
                describe(&st),
                text.lines().last().unwrap_or("").trim(),
                log.display()
            ));
        }
        if t.elapsed().as_secs_f64() > r.timeout_s {
            bridge.stop(Duration::from_secs(2));
            return Err(format!(
                "the loopback controller-side bridge did not start within {} s (see {})",
                msr_shared::clock::secs_text(r.timeout_s),
                log.display()
            ));
        }
        std::thread::sleep(Duration::from_millis(5));
    }
    let mut args = controller.args.to_vec();
    if let Some(i) = args.iter().position(|a| a == "--instance")
        && i + 1 < args.len()
    {
        args[i + 1] = far.clone();
    }
    args.extend(["--startup-timeout".to_string(), timeout]);
    let bin = Program {
        lock_fd: None,
        ..controller.bin.clone()
    };
    match ChildProc::spawn_program("controller", &bin, &args, &out_dir.join("controller.log")) {
        Ok(c) => Ok(vec![c, bridge]),
        Err(e) => {
            bridge.stop(Duration::from_secs(2));
            Err(e.to_string())
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    fn paper_with(faults: &str) -> Scenario {
        Scenario::builtin("paper")
            .unwrap()
            .with_overrides(faults, "test")
            .unwrap()
    }

    /// A remote controller behind `endpoint`; plain TCP beyond loopback as asked for.
    #[cfg(feature = "remote")]
    fn remote(endpoint: &str) -> Option<Remote> {
        Some(Remote {
            endpoint: endpoint.into(),
            link: "bench".into(),
            timeout_s: 30.0,
            insecure: endpoint.starts_with("tcp/10."),
            ..Default::default()
        })
    }

    #[cfg(feature = "remote")]
    #[test]
    fn plain_tcp_to_another_host_is_refused_unless_asked_for_naming_runs_flags() {
        let mut args = RunArgs {
            remote: remote("tcp/10.0.0.2:7447"),
            ..Default::default()
        };
        let p = plan(&paper_with(""), &args).unwrap().unwrap();
        assert_eq!(p.security, "insecure-tcp");
        args.remote.as_mut().unwrap().insecure = false;
        let e = plan(&paper_with(""), &args).unwrap_err().to_string();
        assert!(
            e.contains("tcp/10.0.0.2:7447 is not a loopback address")
                && e.contains("--remote-tls DIR")
                && e.contains("tls/10.0.0.2:7447")
                && e.contains("--remote-insecure"),
            "{e}"
        );
        // Loopback stays plain TCP on 127.0.0.1, and refuses --remote-insecure.
        let lo = RunArgs {
            remote: remote(LOOPBACK),
            ..Default::default()
        };
        assert_eq!(
            plan(&paper_with(""), &lo).unwrap().unwrap().security,
            "loopback-tcp"
        );
        let mut lo_insecure = lo.clone();
        lo_insecure.remote.as_mut().unwrap().insecure = true;
        assert!(plan(&paper_with(""), &lo_insecure).is_err());
    }

    #[test]
    fn a_network_outage_without_a_remote_controller_is_refused_naming_the_fault() {
        let sc = paper_with(
            "[[faults]]\nkind = \"lvdt-stuck\"\n[[faults]]\nkind = \"network-outage\"\nname = \"cut\"\nstart = 0.5\nduration_s = 0.2\n",
        );
        let e = plan(&sc, &RunArgs::default()).unwrap_err().to_string();
        assert!(
            e.contains("faults[1] (network-outage \"cut\")")
                && e.contains("--remote-controller ENDPOINT")
                && e.contains("--remote-controller loopback"),
            "{e}"
        );
        // Without a network fault, no remote: nothing to plan.
        assert!(
            plan(&paper_with(""), &RunArgs::default())
                .unwrap()
                .is_none()
        );
    }

    #[cfg(feature = "remote")]
    #[test]
    fn the_fault_becomes_the_bridge_outage_and_network_outage_is_its_sugar() {
        let sc = paper_with(
            "[[faults]]\nkind = \"network-outage\"\nstart = 0.5\ndelay_s = 0.25\nduration_s = 0.2\n",
        );
        let args = RunArgs {
            remote: remote("tcp/10.0.0.2:7447"),
            ..Default::default()
        };
        let p = plan(&sc, &args).unwrap().unwrap();
        assert_eq!(p.outage.as_deref(), Some("0.75:0.2"));
        assert!(!p.loopback());
        // The same outage given on the command line, with the fault too: refused.
        let mut both = args.clone();
        both.remote.as_mut().unwrap().outage = Some("1:0.2".into());
        let e = plan(&sc, &both).unwrap_err().to_string();
        assert!(e.contains("two outages"), "{e}");
        // Alone, --network-outage is the window.
        let p = plan(&paper_with(""), &both).unwrap().unwrap();
        assert_eq!(p.outage.as_deref(), Some("1:0.2"));
        // Without a duration: past the run's end (10 s).
        let sc = paper_with("[[faults]]\nkind = \"network-outage\"\nstart = 2\n");
        let p = plan(&sc, &args).unwrap().unwrap();
        assert_eq!(p.outage.as_deref(), Some("2:68"));
        // Two network faults: refused, naming both.
        let sc = paper_with(
            "[[faults]]\nkind = \"network-outage\"\nstart = 1\n[[faults]]\nkind = \"network-outage\"\nstart = 2\n",
        );
        let e = plan(&sc, &args).unwrap_err().to_string();
        assert!(e.contains("faults[0] and faults[1]"), "{e}");
    }

    #[cfg(feature = "remote")]
    #[test]
    fn loopback_picks_a_local_port_and_controller_faults_need_the_controller_here() {
        let args = RunArgs {
            remote: remote(LOOPBACK),
            ..Default::default()
        };
        let p = plan(&paper_with(""), &args).unwrap().unwrap();
        assert!(p.loopback());
        assert!(p.endpoint.starts_with("tcp/127.0.0.1:"), "{}", p.endpoint);
        let kill = paper_with("[[faults]]\nkind = \"controller-kill\"\nstart = 1\n");
        assert!(plan(&kill, &args).is_ok());
        let e = plan(
            &kill,
            &RunArgs {
                remote: remote("tcp/10.0.0.2:7447"),
                ..Default::default()
            },
        )
        .unwrap_err()
        .to_string();
        assert!(
            e.contains("controller-kill acts on the controller process"),
            "{e}"
        );
        let restart = paper_with("[[faults]]\nkind = \"controller-restart\"\nstart = 1\n");
        assert!(plan(&restart, &args).is_err());
        let e = plan(
            &paper_with(""),
            &RunArgs {
                remote: remote("10.0.0.2:7447"),
                ..Default::default()
            },
        )
        .unwrap_err()
        .to_string();
        assert!(
            e.contains("not a tls/ or tcp/ endpoint") && e.contains("loopback"),
            "{e}"
        );
        assert_eq!(far_instance("bench1"), "bench1-far");
    }
}
