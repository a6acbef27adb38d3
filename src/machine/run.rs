//! `msr-hil run`: one run of the bench, end to end.
//!
//! Order matters: in realtime the viewers' relay creates its view services first (see
//! [`crate::live::relay`]); the recorder subscribes before any child starts (so nothing is
//! missed), then the plant, then the controller. The run ends when the plant has published its
//! end-of-run frame and both children have exited, or early when a child dies, the user
//! presses Ctrl-C, the wall-clock limit passes, or writing `run.mcap` fails (a full disk:
//! said at once, and the children are stopped as on Ctrl-C). Every path finalises
//! `run.mcap`; the summary, report and figures are drawn meanwhile from the recorder's
//! analysis of the messages it wrote (computed as they came, in bounded memory), in
//! [`UNFINISHED_DIR`], and moved into the run folder only once the finished file counts
//! the same messages (`msr-hil report run.mcap` computes the same files from the file
//! alone): a kill at any instant leaves no summary, report or figure that the folder's
//! run.mcap does not bear out.

use crate::analysis::{self, summary::Summary};
use crate::machine::launch::{ChildProc, describe, program, wait_any};
use crate::machine::phases::{Phases, Timings};
use crate::machine::recorder::{Recorder, StartOptions};
use crate::machine::timestamp::now_stamp;
use crate::recording::mcap_io::reader::verify_counts;
use anyhow::{Context, bail};
use msr_shared::Scenario;
use msr_shared::config::{DURATION_S, TimeMode};
use msr_shared::instance_lock::{InstanceLock, Role};
use msr_shared::scenario_args::{ScenarioArgs, ScenarioChoice};
use msr_shared::seconds::Seconds;
use msr_shared::services::ServiceNames;
use serde_json::json;
use std::collections::BTreeMap;
use std::path::{Path, PathBuf};
use std::sync::atomic::{AtomicBool, Ordering};
use std::time::{Duration, Instant};

/// Options of one run.
#[derive(Debug, Clone, Default)]
pub struct RunArgs {
    /// The scenario, its overrides file and the time mode override (`--scenario`,
    /// `--config`, `--mode`, as every binary takes them).
    pub scenario: ScenarioArgs,
    /// A latency.json whose measured delays become the lockstep timing model.
    pub timing_from: Option<PathBuf>,
    /// Duration override, s.
    pub duration: Option<f64>,
    /// Output folder (default: a new `runs/<timestamp>-<scenario>[-N]` in the current
    /// directory). Refused if it already holds files, unless [`Self::force`].
    pub out: Option<PathBuf>,
    /// Write into `out` even when it already holds files (an earlier run's are replaced).
    pub force: bool,
    /// Bench instance name (default: unique per run).
    pub instance: Option<String>,
    /// Skip SCHED_FIFO / mlockall / affinity in the children.
    pub no_rt: bool,
    /// Show a progress bar.
    pub progress: bool,
    /// Extra arguments for the plant daemon.
    pub plant_args: Vec<String>,
    /// Extra arguments for the controller.
    pub controller_args: Vec<String>,
    /// Process and timing faults for the supervisor to execute, besides the scenario's
    /// (see [`crate::machine::faults`]).
    pub faults: Vec<msr_shared::faults::FaultSpec>,
    /// Serve a Foxglove WebSocket live stream on 127.0.0.1:PORT during the run.
    pub live_port: Option<u16>,
    /// With [`Self::live_port`]: how long to wait for a client to subscribe before the
    /// processes start (`None`: [`LIVE_WAIT_DEFAULT`]; 0: start at once).
    pub live_wait: Option<Duration>,
    /// Debug: record every register window the realtime plant prepared in
    /// `windows.mcap` (see [`crate::recording::window_log`]).
    pub record_windows: bool,
    /// Chunk compression of run.mcap (`None`: zstd in realtime, none in lockstep).
    pub compression: Option<crate::recording::mcap_io::Compression>,
    /// Record a run against the standing plant daemon of this instance (`--attach`,
    /// see [`crate::tools::attach`]) instead of starting processes of its own.
    pub attach: Option<String>,
    /// A shell command that starts the controller under test in place of ours
    /// (`--controller`, see [`crate::machine::external`]); with [`Self::attach`], the
    /// controller of the attached run.
    pub controller_cmd: Option<String>,
    /// Run no controller here: a plant-side bridge carries the loop to a controller
    /// behind a Zenoh endpoint (see [`crate::tools::bridge`]).
    pub remote: Option<Remote>,
}

/// A controller on another host, behind a Zenoh endpoint (`msr-hil run
/// --remote-controller`).
#[derive(Debug, Clone, Default)]
pub struct Remote {
    /// The endpoint, `tcp/HOST:PORT`, or [`LOOPBACK`]: the controller side on this host.
    pub endpoint: String,
    /// Listen on the endpoint (the controller side connects) instead of connecting to it.
    pub listen: bool,
    /// The link name (both sides' `--link`).
    pub link: String,
    /// Seconds to wait for the controller side.
    pub timeout_s: f64,
    /// A network outage for the bridge, `AT:DUR` (`--network-outage`): the same as a
    /// `network-outage` fault with `start = AT`, `duration_s = DUR`.
    pub outage: Option<String>,
    /// Mutual TLS with these credentials (`--remote-tls DIR`: the plant side's folder, or
    /// the folder `--make-credentials` wrote; in loopback that folder, for both sides).
    pub tls: Option<PathBuf>,
    /// Plain TCP beyond loopback, without authentication (`--remote-insecure`).
    pub insecure: bool,
}

/// `--remote-controller loopback`: the controller side runs on this host, linked over
/// Zenoh TCP on 127.0.0.1 (a free port).
pub const LOOPBACK: &str = "loopback";

/// Refuses the network faults `net` of a run whose controller is here (bad input, exit 2).
pub fn refuse_network_faults(
    net: &[(String, &msr_shared::faults::FaultSpec)],
) -> anyhow::Result<()> {
    if let Some((field, f)) = net.first() {
        anyhow::bail!(
            "{field} ({} \"{}\") cuts the link between the plant's host and a remote controller's, and this run has its controller here: it needs `--remote-controller ENDPOINT` (a controller side behind tcp/HOST:PORT) or `--remote-controller {}` (the controller side on this host, over Zenoh on 127.0.0.1)",
            f.kind.name(),
            f.name,
            LOOPBACK
        );
    }
    Ok(())
}

/// The start of a controller-side link's children: a child whose name starts with it is
/// the link's (a bridge, with its own priority below the loops'), not a loop, and the
/// SCHED_FIFO check skips it.
pub const LINK_CHILD: &str = "bridge";

/// What carries the loop to a controller that is not a child of this run
/// (`--remote-controller`). The remote tool implements it ([`crate::tools::remote`]) and
/// hands it to [`run_linked`]; the run asks it to check, then to start, at its moments.
pub trait ControllerLink {
    /// Checks the link's options against the resolved scenario and the run's faults,
    /// before anything starts (an error is bad input, exit 2).
    fn check(&mut self, sc: &Scenario, args: &RunArgs) -> anyhow::Result<()>;
    /// Starts the link once the recorder runs and before the plant: returns what the run
    /// supervises besides the plant, or why the link did not come up.
    fn start(&mut self, at: LinkStart<'_>) -> Result<Linked, String>;
}

/// What a link is started with: the run's instance and folder, and the controller this
/// run would have started (a loopback link starts it on the far side).
#[derive(Debug)]
pub struct LinkStart<'a> {
    /// The run's instance.
    pub instance: &'a str,
    /// Its service names.
    pub names: &'a ServiceNames,
    /// The run folder.
    pub out_dir: &'a Path,
    /// The controller role's lock, for a child that holds it.
    pub lock_fd: Option<std::os::fd::RawFd>,
    /// The controller program of a local run.
    pub controller: &'a crate::machine::launch::Program,
    /// Its arguments for this run's instance.
    pub controller_args: &'a [String],
    /// Set by the Ctrl-C handler.
    pub interrupt: &'a AtomicBool,
}

/// A started link: its children, in the order the run supervises them after the plant
/// (a controller among them follows the plant, the bench faults' index), and the event
/// that says it linked.
#[derive(Debug)]
pub struct Linked {
    /// The link's processes (and a loopback controller).
    pub children: Vec<ChildProc>,
    /// The `remote-linked` event for run.mcap.
    pub event: serde_json::Value,
}

/// Default of `--live-wait`: how long a run with `--live` waits for a Foxglove client to
/// subscribe before it starts its processes (a 10 s lockstep run is over in 0.2 s, before
/// anyone could connect; then the client sees the run from its first cycle).
pub const LIVE_WAIT_DEFAULT: Duration = Duration::from_secs(30);
/// `--live-wait`: 0 (start at once) to an hour.
pub const LIVE_WAIT: Seconds = Seconds::up_to(3600.0);

/// How a run ended.
#[derive(Debug)]
pub struct RunOutcome {
    /// The run folder.
    pub out_dir: PathBuf,
    /// The summary (also in summary.json, unless `summary_unsaved`).
    pub summary: Option<Summary>,
    /// summary.json could not be written (a full disk): [`print_outcome`] prints it.
    pub summary_unsaved: bool,
    /// What went wrong, if anything (the run still finalised its files).
    pub failures: Vec<String>,
    /// What the run did not get but still ran without (a child without SCHED_FIFO or
    /// locked memory in realtime): printed, but not a failure.
    pub warnings: Vec<String>,
    /// Where the wall-clock time went.
    pub timings: Timings,
}

/// Writing into the run folder failed (a full disk, a read-only folder) before the run
/// could start: the run ended badly (exit 1), it is not bad input (exit 2).
#[derive(Debug, thiserror::Error)]
#[error("{0}")]
pub struct OutputFailed(pub String);

/// Resolves the scenario of a run from its arguments.
pub fn resolve_scenario(args: &RunArgs) -> anyhow::Result<Scenario> {
    if let Some(d) = args.duration {
        DURATION_S.check("--duration", d)?;
    }
    let mut sc = ScenarioChoice {
        duration_s: args.duration,
        ..args.scenario.choice()
    }
    .resolve()?;
    if let Some(path) = &args.timing_from {
        if sc.mode != TimeMode::Lockstep {
            bail!(
                "--timing-from gives lockstep the timing of a real box; this run is {}: add --mode lockstep",
                sc.mode.name()
            );
        }
        let text = std::fs::read_to_string(path)
            .with_context(|| format!("cannot read --timing-from {}", path.display()))?;
        let j: serde_json::Value = serde_json::from_str(&text).with_context(|| {
            format!(
                "--timing-from {}: not JSON (a latency.json of `msr-hil latency` is)",
                path.display()
            )
        })?;
        let m = msr_shared::config::DelayModel::from_latency_json(&j, sc.devices.noise_seed)
            .map_err(|e| {
                anyhow::anyhow!(
                    "--timing-from {}: {e} (expected the latency.json `msr-hil latency` writes)",
                    path.display()
                )
            })?;
        sc.timing.read_delay_s = 0.0;
        sc.timing.compute_delay_s = 0.0;
        sc.timing.delay_model = Some(m);
        sc.validate()?;
    }
    Ok(sc)
}

/// Where automatic run folders go: `runs/` in the current directory.
pub const RUNS_DIR: &str = "runs";

/// Creates a new, empty folder `parent/name`, or `parent/name-2`, `-3`, ... if that is
/// taken: several runs started in the same second (their names are to the second) each
/// get their own. `create_dir` is atomic, so concurrent benches never share one.
pub fn new_run_folder(parent: &Path, name: &str) -> anyhow::Result<PathBuf> {
    std::fs::create_dir_all(parent)
        .with_context(|| format!("cannot create {}", parent.display()))?;
    for n in 1..=10_000u32 {
        let dir = if n == 1 {
            parent.join(name)
        } else {
            parent.join(format!("{name}-{n}"))
        };
        match std::fs::create_dir(&dir) {
            Ok(()) => return Ok(dir),
            Err(e) if e.kind() == std::io::ErrorKind::AlreadyExists => continue,
            Err(e) => {
                return Err(e)
                    .with_context(|| format!("cannot create the run folder {}", dir.display()));
            }
        }
    }
    bail!(
        "cannot find a free run folder name for {} in {}",
        name,
        parent.display()
    )
}

/// Refuses an `--out` folder that already holds files (a run, or any command's output,
/// never replaces another unless `force`). `own` is a file of this run's own inputs that
/// may already be there (its `--config`, which `msr-hil latency` writes into the run
/// folder it then passes).
pub fn check_out_dir(dir: &Path, own: Option<&Path>, force: bool) -> anyhow::Result<()> {
    if force {
        return Ok(());
    }
    let entries = match std::fs::read_dir(dir) {
        Ok(e) => e,
        Err(e) if e.kind() == std::io::ErrorKind::NotFound => return Ok(()),
        Err(e) if e.kind() == std::io::ErrorKind::NotADirectory => {
            bail!("--out {} is a file, not a folder", dir.display())
        }
        Err(e) => return Err(e).with_context(|| format!("cannot read {}", dir.display())),
    };
    let own = own.and_then(|p| p.canonicalize().ok());
    let mut found: Vec<String> = entries
        .flatten()
        .filter(|e| own.is_none() || e.path().canonicalize().ok() != own)
        .map(|e| e.file_name().to_string_lossy().into_owned())
        .collect();
    if found.is_empty() {
        return Ok(());
    }
    // An earlier run's recording first: that is what would be lost.
    found.sort_by_key(|n| (n != "run.mcap", n.clone()));
    let more = found.len().saturating_sub(4);
    found.truncate(4);
    bail!(
        "the output folder {} already holds files ({}{}): what a command writes never \
         replaces an earlier output; choose another --out, or pass --force to write over it",
        dir.display(),
        found.join(", "),
        if more > 0 {
            format!(", and {more} more")
        } else {
            String::new()
        }
    )
}

/// The output folder of a command that writes a run folder (`msr-hil run`, `faults`,
/// `latency`), created: `out` when given, refused while it holds files (see
/// [`check_out_dir`], whose `own` and `force` these are); else a new
/// `runs/<UTC timestamp>-<name>` in the current directory, with `-2`, `-3`, ... appended
/// when that name is taken ([`new_run_folder`]).
pub fn out_folder(
    out: Option<&Path>,
    name: &str,
    own: Option<&Path>,
    force: bool,
) -> anyhow::Result<PathBuf> {
    match out {
        Some(dir) => {
            check_out_dir(dir, own, force)?;
            std::fs::create_dir_all(dir)
                .with_context(|| format!("cannot create the run folder {}", dir.display()))?;
            Ok(dir.to_path_buf())
        }
        None => new_run_folder(Path::new(RUNS_DIR), &format!("{}-{name}", now_stamp())),
    }
}

/// The file in the run folder with the wall-clock phases of the run.
pub const TIMINGS_FILE: &str = "timings.json";

/// Writes the run's resolved scenario into `out_dir/scenario.toml`; its path.
pub(crate) fn write_scenario(out_dir: &Path, sc: &Scenario) -> anyhow::Result<PathBuf> {
    let path = out_dir.join("scenario.toml");
    std::fs::write(&path, sc.to_toml())
        .map_err(|e| OutputFailed(format!("cannot write {}: {e}", path.display())))?;
    Ok(path)
}

fn default_instance() -> String {
    let ns = msr_shared::clock::monotonic_ns();
    format!("run{}-{}", std::process::id(), ns % 1_000_000_000)
}

/// Runs the bench with processes of its own, the controller among them (`args.remote`
/// is for [`run_linked`]). `interrupt` is set by the Ctrl-C handler.
pub fn run(args: &RunArgs, interrupt: &AtomicBool) -> anyhow::Result<RunOutcome> {
    if args.remote.is_some() {
        bail!("a run with a remote controller needs its link: start it with the remote tool");
    }
    run_with(args, None, interrupt)
}

/// Runs the bench with its controller behind `link` (`args.remote`).
pub fn run_linked(
    args: &RunArgs,
    link: &mut dyn ControllerLink,
    interrupt: &AtomicBool,
) -> anyhow::Result<RunOutcome> {
    run_with(args, Some(link), interrupt)
}

fn run_with(
    args: &RunArgs,
    mut link: Option<&mut dyn ControllerLink>,
    interrupt: &AtomicBool,
) -> anyhow::Result<RunOutcome> {
    let phases = Phases::new();
    let sc = resolve_scenario(args)?;
    match &args.controller_cmd {
        Some(cmd) => super::external::check(cmd)?,
        // Our own controller (not another build of it): its table is checked here, so a
        // mistake in it is said before anything starts.
        None if std::env::var_os("MSR_HIL_BIN_DIR").is_none() => sc.check_own_controller()?,
        None => {}
    }
    // A remote controller and the network faults, checked (a network fault without one
    // is refused here).
    match link.as_deref_mut() {
        Some(l) => l.check(&sc, args)?,
        None => refuse_network_faults(&crate::machine::faults::network_faults(&sc, &args.faults))?,
    }
    let live = live_listener(args)?;
    let bench = prepare(&sc, args)?;
    // Its parts by name, as the run uses them.
    let (instance, names, lock, out_dir) = (bench.instance, bench.names, bench.lock, bench.out_dir);
    let mut rec = Recording::start(
        &sc,
        &names,
        &instance,
        out_dir.clone(),
        args,
        live,
        phases,
        interrupt,
        Attached::No,
    )?;
    let (pargs, mut cargs) = child_args(&sc, args, &bench.scenario_path, &instance);
    let mut ctrl_bin = bench.ctrl_bin.clone();
    if let Some(cmd) = &args.controller_cmd {
        // A controller of the user's in place of ours: told its run in the environment.
        let told = super::external::Told {
            instance: &instance,
            mode: sc.mode,
            scenario: &bench.scenario_path,
            no_rt: !loop_rt(&sc, args),
        };
        (ctrl_bin, cargs) = super::external::program(cmd, &told, ctrl_bin.lock_fd);
    }
    let bench_faults = crate::machine::faults::bench_specs(&sc, &args.faults)?;

    let mut failures = std::mem::take(&mut rec.failures);
    let mut phases = std::mem::take(&mut rec.phases);
    let recorder = &rec.recorder;
    let mcap_path = rec.mcap_path.clone();
    let mut children: Vec<ChildProc> = Vec::new();
    // A remote controller: the plant-side bridge first, and the plant only once the
    // controller side is linked (the plant's loop starts at once, the controller waits).
    let mut bridge: Vec<ChildProc> = Vec::new();
    if failures.is_empty()
        && let Some(l) = link
    {
        let at = LinkStart {
            instance: &instance,
            names: &names,
            out_dir: &out_dir,
            lock_fd: lock.fd_for(Role::Controller),
            controller: &bench.ctrl_bin,
            controller_args: &cargs,
            interrupt,
        };
        match l.start(at) {
            Ok(linked) => {
                recorder.log_event(linked.event);
                bridge = linked.children;
            }
            Err(e) => failures.push(e),
        }
    }
    spawn_child(
        &mut children,
        &mut failures,
        "plant-daemon",
        &bench.plant_bin,
        &pargs,
        &out_dir,
    );
    if args.remote.is_none() {
        spawn_child(
            &mut children,
            &mut failures,
            "controller",
            &ctrl_bin,
            &cargs,
            &out_dir,
        );
    }
    children.extend(bridge);
    for c in &children {
        recorder.log_event(
            json!({"source": "bench", "kind": "child-started", "process": c.name, "pid": c.pid()}),
        );
    }

    phases.mark("process spawn");
    if failures.is_empty() {
        let respawn = args
            .remote
            .is_none()
            .then(|| crate::machine::faults::Respawn {
                bin: ctrl_bin.clone(),
                args: cargs.clone(),
                log: out_dir.join("controller-restarted.log"),
            });
        let cpu = sc.rt.controller.cpu.unwrap_or(1);
        let said = supervise(
            &sc,
            &mcap_path,
            &mut children,
            recorder,
            Supervision {
                interrupt,
                progress: args.progress,
                rt_check: rt_expected(&sc, args.no_rt),
                faults: crate::machine::faults::BenchFaults::new(bench_faults, respawn, cpu),
            },
            &mut failures,
        );
        // A loopback controller, the bench's child, whose death is said already (killed
        // by the bench, a fault or a signal): that, not a lost link, ended its telemetry.
        if said.contains(&"controller") {
            rec.controller = ControllerSeen::Said;
        }
    }
    for c in &mut children {
        if c.poll().is_none() {
            c.stop(Duration::from_secs(3));
        }
    }
    phases.mark(crate::machine::phases::LOOP_PHASE);
    rec.failures = failures;
    rec.phases = phases;
    rec.finish()
}

/// What a run of its own holds before it records: its instance (both roles held, for
/// the children to inherit), the two programs, its folder and the scenario file in it.
struct Bench {
    instance: String,
    names: ServiceNames,
    lock: InstanceLock,
    plant_bin: crate::machine::launch::Program,
    ctrl_bin: crate::machine::launch::Program,
    out_dir: PathBuf,
    scenario_path: PathBuf,
}

/// Takes the run's instance, finds the programs, makes the run folder and writes `sc`
/// into it.
fn prepare(sc: &Scenario, args: &RunArgs) -> anyhow::Result<Bench> {
    let instance = args.instance.clone().unwrap_or_else(default_instance);
    let names = ServiceNames::new(&instance)?;
    // The instance is ours before anything touches its services (or makes a run folder):
    // a second bench on it is refused here, and the children inherit the two roles.
    let lock = InstanceLock::bench(&instance, "msr-hil run")?;
    let mut plant_bin = program("plant-daemon")?;
    plant_bin.lock_fd = lock.fd_for(Role::Plant);
    let mut ctrl_bin = program("controller")?;
    ctrl_bin.lock_fd = lock.fd_for(Role::Controller);
    let out_dir = out_folder(
        args.out.as_deref(),
        &sc.name,
        args.scenario.config.as_deref(),
        args.force,
    )?;
    if args.force {
        clear_claims(&out_dir);
    }
    let scenario_path = write_scenario(&out_dir, sc)?;
    Ok(Bench {
        instance,
        names,
        lock,
        plant_bin,
        ctrl_bin,
        out_dir,
        scenario_path,
    })
}

/// The command lines of the plant daemon and the controller: the run's scenario file and
/// instance, `--no-rt` unless the loop runs with RT settings, in realtime the plant's
/// `--wait-for-controller`, then each one's extras.
fn child_args(
    sc: &Scenario,
    args: &RunArgs,
    scenario_path: &Path,
    instance: &str,
) -> (Vec<String>, Vec<String>) {
    let mut common = vec![
        "--scenario".to_string(),
        scenario_path.display().to_string(),
        "--instance".into(),
        instance.to_string(),
    ];
    if !loop_rt(sc, args) {
        common.push("--no-rt".into());
    }
    let mut pargs = common.clone();
    // Realtime: the scenario begins when the controller is there (a controller that takes
    // a second to start, as Python with NumPy does, would otherwise find its plant a
    // second into the scenario).
    if sc.mode == TimeMode::Realtime {
        pargs.extend([
            "--wait-for-controller".into(),
            "--startup-timeout".into(),
            REALTIME_START_S.to_string(),
        ]);
    }
    pargs.extend(args.plant_args.iter().cloned());
    let mut cargs = common;
    cargs.extend(args.controller_args.iter().cloned());
    (pargs, cargs)
}

/// Starts child `name` (its output in `out_dir/NAME.log`) unless the run has failed
/// already; a failure to start is the run's.
fn spawn_child(
    children: &mut Vec<ChildProc>,
    failures: &mut Vec<String>,
    name: &'static str,
    bin: &crate::machine::launch::Program,
    args: &[String],
    out_dir: &Path,
) {
    if !failures.is_empty() {
        return;
    }
    match ChildProc::spawn_program(name, bin, args, &out_dir.join(format!("{name}.log"))) {
        Ok(c) => children.push(c),
        Err(e) => failures.push(e.to_string()),
    }
}

/// Whether the children and the recorder apply their RT settings: unless `--no-rt`, and
/// not for a lockstep run with `--live`, which runs SCHED_OTHER: at SCHED_FIFO its loop
/// would keep both cores from the live clients, which then could not keep up.
fn loop_rt(sc: &Scenario, args: &RunArgs) -> bool {
    let lockstep_live = sc.mode == TimeMode::Lockstep && args.live_port.is_some();
    !(args.no_rt || lockstep_live)
}

/// Whether a recording is of a run of its own (`msr-hil run`) or attached to a standing
/// plant daemon (`msr-hil run --attach`, see [`crate::tools::attach`]).
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub(crate) enum Attached {
    /// A run of its own: everything from the start is recorded.
    No,
    /// Attached: one controller's run is recorded (see [`crate::recording::gate`]).
    Yes,
}

/// What records a run, normal or attached: the recorder and, around it, the window log,
/// the live server and (realtime, not attached: the daemon has its own) the viewers'
/// relay. [`Recording::finish`] ends them and writes the run's files from the analysis.
pub(crate) struct Recording {
    /// The run folder.
    pub out_dir: PathBuf,
    /// Its run.mcap.
    pub mcap_path: PathBuf,
    /// The recorder.
    pub recorder: crate::machine::recorder::RecorderHandle,
    window_log: Option<crate::recording::window_log::WindowLog>,
    live: Option<crate::live::foxglove::LiveServer>,
    relay: Option<crate::live::relay::Relay>,
    /// Where the wall time went.
    pub phases: Phases,
    /// What went wrong so far.
    pub failures: Vec<String>,
    /// Which real-time warnings the run ends with.
    rt_warnings: RtWarnings,
    /// Who ran the controller: what its telemetry ending unfinished means.
    pub controller: ControllerSeen,
}

/// How the bench knows of the controller of a recording, and so what its telemetry
/// ending neither finished nor with a safe stop means ([`unfinished_controller`]).
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub(crate) enum ControllerSeen {
    /// A child of the bench: its end is its exit status (said when it ends).
    Child,
    /// Behind a bridge: the link to it was lost.
    Remote,
    /// Attached, and the recording ended on the controller's end (its process gone):
    /// it ended without ending its run.
    Attached,
    /// Its end is said otherwise: the bench ended the recording itself (Ctrl-C, the
    /// daemon gone, ...) and the controller may run on, or the bench stopped it.
    Said,
}

/// The failure of a run whose controller's telemetry ends neither finished nor with a
/// safe stop (it died: a SIGKILL, a crash, a lost link), for a controller the bench sees
/// only through its telemetry; the same rule for `run` and `run --attach`. None for a
/// controller that is the bench's child: its exit status says it (see `Watch`).
pub(crate) fn unfinished_controller(s: &Summary, seen: ControllerSeen) -> Option<String> {
    if s.safe_stop.is_some() || s.final_status == "finished" {
        return None;
    }
    let watchdog = if s.amp_fault.as_deref() == Some("watchdog") {
        "; the plant's watchdog disabled the amplifiers"
    } else {
        ""
    };
    match seen {
        ControllerSeen::Child | ControllerSeen::Said => None,
        ControllerSeen::Remote => Some(format!(
            "the remote controller's telemetry ends with status {:?}, not finished: the link to it was lost (see bridge.log; the controller makes its own stale safe stop, and the plant's watchdog disables the amplifiers)",
            s.final_status
        )),
        ControllerSeen::Attached => Some(format!(
            "the controller ended without ending its run (killed or crashed): its telemetry ends with status {:?}, neither finished nor a safe stop{watchdog}",
            s.final_status
        )),
    }
}

/// Which real-time warnings a recording ends with, decided once at its start.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
enum RtWarnings {
    /// None: `--no-rt`, a lockstep run with `--live` (SCHED_OTHER by design), or an
    /// attached run (the daemon and the controller have their own settings).
    None,
    /// Realtime: a child without SCHED_FIFO or locked memory ([`rt_warnings`]).
    Realtime,
    /// Lockstep at SCHED_FIFO: a process without it ([`lockstep_fifo_warnings`]).
    LockstepFifo,
}

impl RtWarnings {
    /// The warnings of a recording of `sc` with `args`.
    fn of(sc: &Scenario, args: &RunArgs, attached: Attached) -> Self {
        if attached == Attached::Yes {
            Self::None
        } else if rt_expected(sc, args.no_rt) {
            Self::Realtime
        } else if sc.mode == TimeMode::Lockstep && loop_rt(sc, args) {
            Self::LockstepFifo
        } else {
            Self::None
        }
    }
}

impl Recording {
    /// Starts recording instance `names` into `out_dir/run.mcap` (the scenario already
    /// written there): relay, recorder, window log and live server (on `live`, the
    /// `--live` port [`live_listener`] bound before the folder was made), in that order.
    #[allow(clippy::too_many_arguments)]
    pub(crate) fn start(
        sc: &Scenario,
        names: &ServiceNames,
        instance: &str,
        out_dir: PathBuf,
        args: &RunArgs,
        live: Option<std::net::TcpListener>,
        mut phases: Phases,
        interrupt: &AtomicBool,
        attached: Attached,
    ) -> anyhow::Result<Self> {
        let mut meta = BTreeMap::new();
        meta.insert("instance".to_string(), instance.to_string());
        if attached == Attached::Yes {
            meta.insert("attached".to_string(), "true".to_string());
        }
        meta.insert("mode".to_string(), sc.mode.name().to_string());
        meta.insert("scenario".to_string(), sc.name.clone());
        // An attached run's command is whatever starts its controller, often ours: it is
        // kept under its own key, and replay judges such a run by the law its controller
        // announced (see `external::recorded_foreign`).
        if let Some(cmd) = &args.controller_cmd {
            let key = match attached {
                Attached::Yes => super::external::ATTACHED_KEY,
                Attached::No => super::external::METADATA_KEY,
            };
            meta.insert(key.to_string(), cmd.clone());
        }
        meta.insert("started_utc".to_string(), now_stamp());
        let compression = args
            .compression
            .unwrap_or(crate::recording::mcap_io::Compression::for_mode(sc.mode));
        meta.insert("compression".to_string(), compression.name().to_string());
        let mcap_path = out_dir.join("run.mcap");
        phases.mark("setup");
        // Realtime: the viewers' relay first, so that its view services exist before the
        // bench's services do (how a viewer knows to read them, see crate::live::relay).
        let relay = if sc.mode == TimeMode::Realtime && attached == Attached::No {
            Some(crate::live::relay::Relay::start(names)?)
        } else {
            None
        };
        let how = StartOptions {
            run: meta,
            compression: Some(compression),
            rt: loop_rt(sc, args),
            attach_watchdog_s: (attached == Attached::Yes).then_some(sc.devices.watchdog_timeout_s),
        };
        let recorder =
            Recorder::start(names, sc.mode, &mcap_path, sc, how).map_err(|e| match e {
                crate::machine::recorder::RecorderError::File(f) => OutputFailed(format!(
                    "cannot start the recorder on {}: {f}",
                    mcap_path.display()
                ))
                .into(),
                e => anyhow::Error::new(e).context(format!(
                    "cannot start the recorder on {}",
                    mcap_path.display()
                )),
            })?;
        recorder.log_event(
            json!({"source": "bench", "kind": "start", "scenario": sc.name, "mode": sc.mode.name(),
        "duration_s": sc.duration_s, "instance": instance, "attached": attached == Attached::Yes,
        "out": out_dir.display().to_string()}),
        );
        if sc.mode == TimeMode::Realtime {
            log_box_readiness(sc, &recorder);
        }

        // The window log, too, subscribes before the children start.
        let window_log = if args.record_windows {
            if sc.mode != TimeMode::Realtime {
                bail!(
                    "--record-windows records the realtime plant's register windows; a lockstep run has none (its frames are all in run.mcap)"
                );
            }
            Some(crate::recording::window_log::WindowLog::start(
                names,
                &out_dir.join(crate::recording::window_log::FILE),
            )?)
        } else {
            None
        };
        phases.mark("recorder start");
        let mut failures = Vec::new();
        // The live stream subscribes like the recorder, before the children start.
        let live = start_live(
            sc,
            args,
            live,
            instance,
            &recorder,
            interrupt,
            &mut failures,
        )?;
        if live.is_some() {
            phases.mark("live client wait");
        }
        Ok(Self {
            out_dir,
            mcap_path,
            recorder,
            window_log,
            live,
            relay,
            phases,
            failures,
            rt_warnings: RtWarnings::of(sc, args, attached),
            controller: match attached {
                Attached::Yes => ControllerSeen::Attached,
                Attached::No if args.remote.is_some() => ControllerSeen::Remote,
                Attached::No => ControllerSeen::Child,
            },
        })
    }

    /// Ends the recording (window log, live server, relay, recorder), writes the summary,
    /// report, figures and timings from its analysis and checks run.mcap against it; its
    /// warnings are those [`RtWarnings::of`] chose at the start.
    pub(crate) fn finish(self) -> anyhow::Result<RunOutcome> {
        let Recording {
            out_dir,
            mcap_path,
            recorder,
            window_log,
            live,
            relay,
            mut phases,
            mut failures,
            rt_warnings: warn,
            controller,
        } = self;
        stop_extras(window_log, live, relay, &out_dir, &mut failures);
        let recorder_fifo = recorder.lockstep_fifo();
        let (finishing, analysis) = recorder
            .stop_receiving()
            .context("the recorder failed to finalise run.mcap")?;
        phases.mark("recorder drain");
        // The recorder analysed what it wrote as it came: the summary, report and figures
        // are drawn from that while its writer thread finishes run.mcap, into the staging
        // folder, and moved into the run folder only once the file is finished and its
        // statistics count the same messages per topic (a cheap read of its summary
        // section): at no instant does the folder describe more than its run.mcap holds.
        let analysis = analysis.context("the recorder kept no analysis of the run")?;
        let loop_s = analysis.loop_wall_s();
        let staging = out_dir.join(UNFINISHED_DIR);
        let _ = std::fs::remove_dir_all(&staging);
        let mut summary_unsaved = false;
        let summary =
            match analysis::write_outputs(&analysis, &staging, &mut |name| phases.mark(name)) {
                Ok(o) => {
                    summary_unsaved = o.summary_failed;
                    let (from, to) = (staging.display().to_string(), out_dir.display().to_string());
                    failures.extend(o.failed.iter().map(|e| e.to_string().replace(&from, &to)));
                    Some(o.summary)
                }
                Err(e) => {
                    failures.push(format!("cannot compute the summary: {e}"));
                    None
                }
            };
        let (stats, finished) = finish_file(
            finishing,
            &analysis,
            &mcap_path,
            &mut phases,
            &mut failures,
            summary.is_some().then_some(summary_unsaved),
        )?;
        let summary = match summary {
            Some(s) if !finished => Some(restage_incomplete(s, &staging, &mcap_path)),
            s => s,
        };
        publish(&staging, &out_dir, &mut failures);
        phases.mark("publish");
        if stats.dropped() > 0 {
            failures.push(format!(
                "the recorder counted {} missing messages (sequence gaps)",
                stats.dropped()
            ));
        }
        // A controller seen only through its telemetry (remote, attached) whose telemetry
        // stops before it finished, without a safe stop: it is gone.
        if let Some(s) = &summary
            && let Some(f) = unfinished_controller(s, controller)
        {
            failures.push(f);
        }
        if let Some(s) = &summary
            && let Some(reason) = &s.safe_stop
        {
            let msg = format!("the controller made a safe stop: {reason}");
            if !failures.contains(&msg) {
                failures.push(msg);
            }
        }
        let timings = phases
            .timings(
                summary.as_ref().map_or(0.0, |s| s.duration_s),
                [
                    stats.cpu.as_secs_f64(),
                    stats.write_cpu.as_secs_f64(),
                    stats.analysis_cpu.as_secs_f64(),
                ],
            )
            .with_loop(loop_s);
        write_timings(&out_dir, &timings, &mut failures);
        // The first RT report of each child, as the start events that carried them.
        let reports = || -> Vec<serde_json::Value> {
            analysis
                .events
                .rt_reports
                .iter()
                .map(|(source, rt)| json!({"source": source, "kind": "start", "rt": rt}))
                .collect()
        };
        let warnings = match warn {
            RtWarnings::Realtime => rt_warnings(&reports()),
            RtWarnings::LockstepFifo => lockstep_fifo_warnings(&reports(), recorder_fifo.as_ref()),
            RtWarnings::None => Vec::new(),
        };
        Ok(RunOutcome {
            out_dir,
            summary,
            summary_unsaved,
            failures,
            warnings,
            timings,
        })
    }
}

/// Records how ready this box is for real time (`msr-hil doctor`'s line and verdict) as
/// a bench event, for the run's report.
fn log_box_readiness(sc: &Scenario, recorder: &crate::machine::recorder::RecorderHandle) {
    use crate::machine::readiness::{Readiness, RtTargets};
    let r = Readiness::of_this_box(&RtTargets::of(&sc.rt));
    recorder.log_event(json!({"source": "bench",
        "kind": crate::analysis::stream::BOX_READINESS_EVENT,
        "line": r.line(), "worst": r.worst()}));
}

/// Whether the children were asked for the real-time settings: realtime without
/// `--no-rt` (lockstep uses none, see [`msr_shared::rt::NOT_IN_LOCKSTEP`]).
fn rt_expected(sc: &Scenario, no_rt: bool) -> bool {
    sc.mode == TimeMode::Realtime && !no_rt
}

/// One warning per child that did not get SCHED_FIFO or locked memory, with the reason
/// its RT report (in the recorded events) gives: in the logs alone a user would miss that
/// the figures are of a process the scheduler could preempt at will.
pub fn rt_warnings(events: &[serde_json::Value]) -> Vec<String> {
    let mut out = Vec::new();
    for source in ["plant-daemon", "controller"] {
        let rt = crate::analysis::stream::rt_of(events, source);
        if !rt.is_object() {
            continue;
        }
        let why = |key: &str| rt[key].as_str().unwrap_or("no reason given").to_string();
        let mut missing = Vec::new();
        if rt["fifo_priority"].is_null() {
            missing.push(format!("SCHED_FIFO ({})", why("fifo_error")));
        }
        if rt["memory_locked"] == false {
            missing.push(format!("locked memory ({})", why("mlock_error")));
        }
        if !missing.is_empty() {
            out.push(format!(
                "warning: {source} ran without {}: its timing is not real-time (run as root, or give your user an rtprio and memlock limit, e.g. in /etc/security/limits.conf)",
                missing.join(" and without ")
            ));
        }
    }
    out
}

/// Lockstep: one warning per process asked for SCHED_FIFO that did not get it (the
/// children from their RT reports, the recorder's receiving thread from `recorder`): the
/// results are the same, but the loop is slower on a busy box.
pub fn lockstep_fifo_warnings(
    events: &[serde_json::Value],
    recorder: Option<&Result<u8, String>>,
) -> Vec<String> {
    let hint = "lockstep results are unchanged, but the loop is slower on a busy box \
                (run as root, or give your user an rtprio limit)";
    let mut out = Vec::new();
    for source in ["plant-daemon", "controller"] {
        let rt = crate::analysis::stream::rt_of(events, source);
        if rt.is_object() && rt["fifo_priority"].is_null() && !rt["fifo_error"].is_null() {
            let why = rt["fifo_error"].as_str().unwrap_or("no reason given");
            out.push(format!(
                "warning: {source} ran without SCHED_FIFO ({why}): {hint}"
            ));
        }
    }
    if let Some(Err(why)) = recorder {
        out.push(format!(
            "warning: the recorder ran without SCHED_FIFO ({why}): {hint}"
        ));
    }
    out
}

/// The scheduling policy of the main thread of `pid` (where the plant's and the
/// controller's loops run), if it still runs.
fn sched_policy(pid: u32) -> Option<i32> {
    // SAFETY: sched_getscheduler(2) reads the policy of a pid; -1 if it is gone.
    let p = unsafe { libc::sched_getscheduler(pid as libc::pid_t) };
    (p >= 0).then_some(p)
}

/// How a failure to write run.mcap starts, in [`RunOutcome::failures`].
const RECORDING_FAILED: &str = "recording failed";

/// The failure of writing run.mcap, for a person: the cause (naming the file and the
/// OS's reason), what the bench did, and what is left.
fn write_failure_message(cause: &str, mcap: &Path, stopped: bool) -> String {
    format!(
        "{RECORDING_FAILED}: {cause}{}; {} is incomplete: `msr-hil recover {} -o FIXED.mcap` \
         salvages what reached the disk",
        if stopped {
            "; the run was stopped (SIGTERM: the controller made a safe stop)"
        } else {
            ""
        },
        mcap.display(),
        mcap.display()
    )
}

/// With `--live`: its port, bound before the run makes its folder (a busy port is refused
/// with nothing written).
pub(crate) fn live_listener(args: &RunArgs) -> anyhow::Result<Option<std::net::TcpListener>> {
    args.live_port
        .map(|p| crate::live::foxglove::bind(p).context("--live"))
        .transpose()
}

/// With `--live`: the Foxglove server, and (unless `--live-wait 0`) the wait for a client
/// to subscribe before the run starts; Ctrl-C during the wait is a failure (the run does
/// not start).
fn start_live(
    sc: &Scenario,
    args: &RunArgs,
    listener: Option<std::net::TcpListener>,
    instance: &str,
    recorder: &crate::machine::recorder::RecorderHandle,
    interrupt: &AtomicBool,
    failures: &mut Vec<String>,
) -> anyhow::Result<Option<crate::live::foxglove::LiveServer>> {
    let Some(listener) = listener else {
        return Ok(None);
    };
    let l = crate::live::foxglove::LiveServer::spawn(instance, listener)?;
    recorder.log_event(json!({"source": "bench", "kind": "live", "addr": l.addr.to_string()}));
    let wait = args.live_wait.unwrap_or(LIVE_WAIT_DEFAULT);
    if sc.mode == TimeMode::Lockstep && !args.no_rt {
        println!(
            "live: lockstep with --live runs SCHED_OTHER, so the live clients keep up with the \
             loop"
        );
    }
    if wait.is_zero() {
        println!("live: Foxglove WebSocket on ws://{}", l.addr);
        return Ok(Some(l));
    }
    println!(
        "live: Foxglove WebSocket on ws://{}; waiting up to {} s for a client to subscribe \
         before the run starts (--live-wait 0 starts at once; Ctrl-C cancels)",
        l.addr,
        msr_shared::clock::secs_text(wait.as_secs_f64())
    );
    let t = Instant::now();
    if l.wait_for_subscriber(wait, interrupt) {
        println!(
            "live: a client subscribed after {:.1} s; starting the run",
            t.elapsed().as_secs_f64()
        );
    } else if interrupt.load(Ordering::Relaxed) {
        failures.push(
            "interrupted by Ctrl-C while waiting for a live client; the run did not start"
                .to_string(),
        );
    } else {
        println!(
            "live: no client subscribed within {} s; starting the run without one (it \
             streams to whoever joins)",
            msr_shared::clock::secs_text(wait.as_secs_f64())
        );
    }
    Ok(Some(l))
}

/// Stops what recorded beside the recorder (the window log, the live server, the
/// viewers' relay); what failed is a failure of the run.
fn stop_extras(
    window_log: Option<crate::recording::window_log::WindowLog>,
    live: Option<crate::live::foxglove::LiveServer>,
    relay: Option<crate::live::relay::Relay>,
    out_dir: &Path,
    failures: &mut Vec<String>,
) {
    if let Some(w) = window_log {
        match w.stop() {
            Ok(st) => println!(
                "windows: {} register windows in {} ({} missing: the log did not keep up)",
                st.windows,
                out_dir.join(crate::recording::window_log::FILE).display(),
                st.gaps
            ),
            Err(e) => failures.push(format!("the window log failed: {e:#}")),
        }
    }
    if let Some(l) = live {
        match l.stop() {
            Ok(st) => println!("live: stopped; {}", st.text()),
            Err(e) => failures.push(format!(
                "the live server failed: {}",
                msr_shared::errors::chain_text(e.as_ref())
            )),
        }
    }
    if let Some(r) = relay
        && let Err(e) = r.stop()
    {
        failures.push(format!(
            "the viewers' relay failed: {}",
            msr_shared::errors::chain_text(e.as_ref())
        ));
    }
}

/// Waits for the writer to finish run.mcap and checks that the file counts the messages
/// the analysis saw. When finishing fails, the failure comes first (with what is left)
/// and the counts are those received; `summary_unsaved` is `None` without a summary, else
/// whether summary.json could not be written. Also returns whether the file is finished.
fn finish_file(
    finishing: crate::machine::recorder::FileFinishing,
    analysis: &crate::analysis::Analysis,
    mcap_path: &Path,
    phases: &mut Phases,
    failures: &mut Vec<String>,
    summary_unsaved: Option<bool>,
) -> anyhow::Result<(crate::machine::recorder::RecorderStats, bool)> {
    let counted = finishing.counted().clone();
    Ok(match finishing.finish() {
        Ok(stats) => {
            phases.mark("file finish");
            let expected = analysis
                .topics()
                .iter()
                .map(|(&t, s)| (t, s.messages))
                .collect();
            verify_counts(mcap_path, &expected)
                .with_context(|| format!("cannot check {}", mcap_path.display()))?;
            phases.mark("check file");
            (stats, true)
        }
        Err(e) => {
            phases.mark("file finish");
            // Said during the run if a write failed then; a lockstep run writes at its
            // end, so this may be the first word of it.
            if !failures.iter().any(|f| f.starts_with(RECORDING_FAILED)) {
                let cause = match &e {
                    crate::machine::recorder::RecorderError::File(f) => f.to_string(),
                    e => e.to_string(),
                };
                // First: the files that could not be written after it are its consequence.
                failures.insert(0, write_failure_message(&cause, mcap_path, false));
            }
            if let Some(unsaved) = summary_unsaved {
                failures.push(if unsaved {
                    "the summary of every message the recorder received (more than run.mcap \
                     holds) could not be saved either: it is printed above"
                        .to_string()
                } else {
                    "summary.json, report.md and figures/ cover every message the recorder \
                     received, more than run.mcap holds"
                        .to_string()
                });
            }
            (counted, false)
        }
    })
}

/// The folder of a run folder where the summary, report and figures are drawn until
/// run.mcap is finished (then they are moved out of it, [`publish`]); a run killed before
/// that leaves them there, never beside an unfinished recording.
pub const UNFINISHED_DIR: &str = ".unfinished";

/// The files of a run folder that describe its recording, in the order [`publish`] moves
/// them in (the summary last), and the wall-clock timings.
pub const RUN_CLAIMS: [&str; 4] = [
    analysis::FIGURES_DIR,
    analysis::REPORT_FILE,
    analysis::SUMMARY_FILE,
    TIMINGS_FILE,
];

/// Removes what an earlier run left in `out_dir` that describes a recording (its summary,
/// report, figures, timings and staging folder), so that a run with `--force` never has
/// the old run's claims beside its own recording.
pub(crate) fn clear_claims(out_dir: &Path) {
    for name in RUN_CLAIMS.iter().chain(&[UNFINISHED_DIR]) {
        let p = out_dir.join(name);
        let _ = std::fs::remove_dir_all(&p).or_else(|_| std::fs::remove_file(&p));
    }
}

/// run.mcap could not be finished (a full disk): the staged summary and report say so
/// before they are published ([`Summary::recording_incomplete`]).
fn restage_incomplete(mut s: Summary, staging: &Path, mcap: &Path) -> Summary {
    s.recording_incomplete = Some(format!(
        "writing {} failed, so it holds less than this summary, which covers every message \
         the recorder received (`msr-hil recover` salvages what reached the disk)",
        mcap.display()
    ));
    for (file, text) in [
        (
            analysis::SUMMARY_FILE,
            s.to_json_pretty().ok().map(|j| j + "\n"),
        ),
        (analysis::REPORT_FILE, Some(analysis::report_markdown(&s))),
    ] {
        let p = staging.join(file);
        if let Some(t) = text
            && p.exists()
            && std::fs::write(&p, t).is_err()
        {
            let _ = std::fs::remove_file(&p);
        }
    }
    s
}

/// Moves what is staged in `staging` (figures, report, summary: [`RUN_CLAIMS`]) into
/// `out_dir`, each with one rename, and removes `staging`; a file that cannot be moved is
/// a failure of the run.
fn publish(staging: &Path, out_dir: &Path, failures: &mut Vec<String>) {
    for name in &RUN_CLAIMS[..3] {
        let (from, to) = (staging.join(name), out_dir.join(name));
        if !from.exists() {
            continue;
        }
        if to.is_dir() {
            let _ = std::fs::remove_dir_all(&to);
        }
        if let Err(e) = std::fs::rename(&from, &to) {
            failures.push(format!(
                "cannot move {} to {}: {e}",
                from.display(),
                to.display()
            ));
        }
        if *name == analysis::FIGURES_DIR {
            crate::machine::pause_hook::reached(crate::machine::pause_hook::PUBLISHED_FIGURES);
        } else if *name == analysis::REPORT_FILE {
            crate::machine::pause_hook::reached(crate::machine::pause_hook::PUBLISHED_REPORT);
        }
    }
    let _ = std::fs::remove_dir_all(staging);
}

/// Writes the run's wall-clock phases into [`TIMINGS_FILE`] (none left half-written).
fn write_timings(out_dir: &Path, timings: &Timings, failures: &mut Vec<String>) {
    let timings_path = out_dir.join(TIMINGS_FILE);
    let text = serde_json::to_string_pretty(timings).unwrap_or_default() + "\n";
    if let Err(e) = std::fs::write(&timings_path, text) {
        let _ = std::fs::remove_file(&timings_path);
        failures.push(format!("cannot write {}: {e}", timings_path.display()));
    }
}

/// Realtime: how long the plant waits for the controller to appear before its clock
/// starts (the plant's `--startup-timeout`), s; past it the plant ends, exit 4.
const REALTIME_START_S: f64 = 30.0;

/// How long a run may take, wall clock, before the supervisor ends it.
fn wall_limit(sc: &Scenario) -> Duration {
    match sc.mode {
        // The controller's start (up to REALTIME_START_S), the run, and slack.
        TimeMode::Realtime => Duration::from_secs_f64(REALTIME_START_S + sc.duration_s + 15.0),
        // Lockstep normally runs far faster than real time; allow real time plus slack.
        TimeMode::Lockstep => Duration::from_secs_f64(sc.duration_s * 2.0 + 60.0),
    }
}

/// How the supervisor runs.
struct Supervision<'a> {
    /// Set by Ctrl-C.
    interrupt: &'a AtomicBool,
    /// Draw the progress bar.
    progress: bool,
    /// Check, once the loop runs, that the children got SCHED_FIFO.
    rt_check: bool,
    /// The process and timing faults to execute (cleared at the end).
    faults: crate::machine::faults::BenchFaults,
}

/// Watches the children until all have ended: executes the bench's faults, says at once
/// what goes wrong, and ends the run on a child's end, Ctrl-C, the wall-clock limit or a
/// failed write.
fn supervise(
    sc: &Scenario,
    mcap: &Path,
    children: &mut [ChildProc],
    recorder: &crate::machine::recorder::RecorderHandle,
    how: Supervision<'_>,
    failures: &mut Vec<String>,
) -> Vec<&'static str> {
    let Supervision {
        interrupt,
        progress,
        mut rt_check,
        mut faults,
    } = how;
    let mut w = Watch {
        reported: vec![false; children.len()],
        asked: vec![None; children.len()],
        said: Vec::new(),
        children,
        recorder,
        failures,
        bar: progress.then(|| super::progress::Progress::new(sc)),
        stopping_since: None,
        ending: String::new(),
        interrupted: false,
        interrupt,
    };
    let start = Instant::now();
    let limit = wall_limit(sc);
    let mut write_failed = false;
    loop {
        if let Some(b) = &w.bar {
            b.update(&recorder.live());
        }
        // The controller's first cycle: both children have applied their RT settings.
        if rt_check && recorder.live().cycles > 0 {
            rt_check = false;
            w.warn_without_fifo();
        }
        // A failed write (a full disk) is said at once and ends the run as Ctrl-C does:
        // SIGTERM, so the controller makes its safe stop and the plant ends.
        if !write_failed && let Some(e) = recorder.write_error() {
            write_failed = true;
            w.write_failed(&e, mcap);
        }
        if let Some(i) = faults.poll(w.children, recorder) {
            w.reported[i] = false;
            w.asked[i] = None;
        }
        // Ctrl-C first: the terminal's SIGINT reaches the children too, and one that dies
        // of it is the interrupt's doing, not a child that ended early.
        if interrupt.load(Ordering::Relaxed) {
            w.interrupted();
        }
        if w.poll_children(&faults) {
            break;
        }
        if start.elapsed() > limit && w.stopping_since.is_none() {
            w.failures.push(format!(
                "the run did not end within {} s of wall-clock time",
                msr_shared::clock::secs_text(limit.as_secs_f64())
            ));
            w.terminate_all("the run's wall-clock limit");
        }
        w.stop_stragglers();
        wait_any(w.children, Duration::from_millis(20));
    }
    if let Some(b) = &w.bar {
        b.finish(&recorder.live());
    }
    faults.finish(w.children);
    w.said
}

/// The supervisor's view of a run in progress.
struct Watch<'a> {
    children: &'a mut [ChildProc],
    recorder: &'a crate::machine::recorder::RecorderHandle,
    failures: &'a mut Vec<String>,
    bar: Option<super::progress::Progress>,
    /// Per child: its end has been logged (cleared when a fault restarts it).
    reported: Vec<bool>,
    /// Per child: the bench asked it to end, why, and whether it had to kill it (cleared
    /// when a fault restarts it): its end is then the bench's doing, said as such.
    asked: Vec<Option<Asked>>,
    /// The children whose death is said as a failure (killed by a fault, by the bench or
    /// by a signal from elsewhere).
    said: Vec<&'static str>,
    /// When the run began to end (a child ended, Ctrl-C, the limit, a failed write).
    stopping_since: Option<Instant>,
    /// What began the run's end (a child's end, Ctrl-C, ...), for what is said of the
    /// children the bench then stops.
    ending: String,
    /// Ctrl-C has been handled.
    interrupted: bool,
    /// Set by Ctrl-C.
    interrupt: &'a AtomicBool,
}

/// What the bench did to end a child.
#[derive(Debug, Clone, PartialEq)]
struct Asked {
    /// When it sent SIGTERM, as "on Ctrl-C" or "2 s after plant-daemon ended (exit code 0)".
    why: String,
    /// It then had to send SIGKILL; whether the child was stopped (SIGSTOP) at that time.
    killed: Option<bool>,
}

/// How long a child the bench asks to end (SIGTERM) has before it is killed (SIGKILL).
const TERM_GRACE: Duration = Duration::from_secs(3);

/// Whether process `pid` is stopped (SIGSTOP, or traced): state `T` or `t` in its stat.
fn is_stopped(pid: u32) -> bool {
    std::fs::read_to_string(format!("/proc/{pid}/stat")).is_ok_and(|s| {
        s.rsplit_once(')')
            .and_then(|(_, rest)| rest.split_whitespace().next())
            .is_some_and(|st| st == "T" || st == "t")
    })
}

impl Watch<'_> {
    /// Prints `line` for the user, above the progress bar if there is one.
    fn say(&self, line: &str) {
        match &self.bar {
            Some(b) => b.println(line),
            None => eprintln!("{line}"),
        }
    }

    /// Begins ending the run on `cause` (Ctrl-C, ...): SIGTERM to every child still
    /// running (the controller makes its safe stop), each noted as asked to end.
    fn terminate_all(&mut self, cause: &str) {
        for (i, c) in self.children.iter_mut().enumerate() {
            if c.poll().is_none() {
                c.signal(libc::SIGTERM);
                self.asked[i].get_or_insert(Asked {
                    why: format!("on {cause}"),
                    killed: None,
                });
            }
        }
        self.begin_end(cause);
    }

    /// Notes that the run began to end now, on `cause` (unless it had already).
    fn begin_end(&mut self, cause: &str) {
        if self.stopping_since.is_none() {
            self.stopping_since = Some(Instant::now());
            self.ending = cause.to_string();
        }
    }

    /// Ctrl-C (once): said, logged, and every child asked to end, whatever else is
    /// ending the run already.
    fn interrupted(&mut self) {
        if !self.interrupted {
            self.interrupted = true;
            self.failures.push("interrupted by Ctrl-C".into());
            self.recorder
                .log_event(json!({"source": "bench", "kind": "interrupt"}));
            self.terminate_all("Ctrl-C");
        }
    }

    /// Whether a child that died of SIGINT died of the user's Ctrl-C (the bench never
    /// sends SIGINT; the terminal sends it to the bench as well, whose handler may set the
    /// flag a moment after the child died).
    fn sigint_was_ctrl_c(&self) -> bool {
        let t = Instant::now();
        while !self.interrupt.load(Ordering::Relaxed) {
            if t.elapsed() > Duration::from_millis(200) {
                return false;
            }
            std::thread::sleep(Duration::from_millis(5));
        }
        true
    }

    /// Says at once which child runs without SCHED_FIFO (the reasons follow at the end).
    fn warn_without_fifo(&self) {
        for c in self
            .children
            .iter()
            .filter(|c| !c.name.starts_with(LINK_CHILD))
        {
            if let Some(p) = sched_policy(c.pid())
                && p != libc::SCHED_FIFO
            {
                self.say(&format!(
                    "msr-hil: warning: {} (pid {}) runs without SCHED_FIFO: its timing is not real-time",
                    c.name,
                    c.pid()
                ));
            }
        }
    }

    /// Writing run.mcap failed with `e`: said, logged, a failure, and the run ends.
    fn write_failed(&mut self, e: &str, mcap: &Path) {
        let msg = format!(
            "{RECORDING_FAILED}: {e}; stopping the run (SIGTERM: the controller makes a \
             safe stop)"
        );
        self.say(&format!("msr-hil: {msg}"));
        self.recorder
            .log_event(json!({"source": "bench", "kind": "write-failed", "error": e}));
        self.failures.push(write_failure_message(e, mcap, true));
        self.terminate_all("a failed write of run.mcap");
    }

    /// Logs each child's end once, as a failure unless it succeeded, a fault killed it on
    /// purpose, or the bench asked it to end (then what the bench did is said, if it had to
    /// kill it), and begins the run's end at the first. True when every child ended.
    fn poll_children(&mut self, faults: &crate::machine::faults::BenchFaults) -> bool {
        use std::os::unix::process::ExitStatusExt;
        let mut all_done = true;
        for i in 0..self.children.len() {
            let st = match self.children[i].poll() {
                None => {
                    all_done = false;
                    continue;
                }
                Some(st) if !self.reported[i] => st,
                Some(_) => continue,
            };
            self.reported[i] = true;
            let name = self.children[i].name;
            let ok = st.success();
            // The terminal's SIGINT killed it, or the controller made its interrupted
            // safe stop on it, before the bench's own handler had said Ctrl-C.
            let on_sigint = st.signal() == Some(libc::SIGINT)
                || st.code() == Some(msr_shared::wire::ControllerStatus::Interrupted.exit_code());
            let by_ctrl_c = self.asked[i].is_none() && on_sigint && self.sigint_was_ctrl_c();
            let asked = self.asked[i].clone();
            self.recorder.log_event(
                json!({"source": "bench", "kind": "child-exited", "process": name,
                "status": describe(&st), "success": ok,
                "asked_to_end": asked.as_ref().map(|a| a.why.clone()),
                "killed_by_bench": asked.as_ref().is_some_and(|a| a.killed.is_some()),
                "t_ns": msr_shared::clock::monotonic_ns()}),
            );
            if faults.killed(i) {
                // Killed on purpose (fault injection): the other one runs on.
                self.said.push(name);
                self.failures.push(format!(
                    "{name} was killed by an injected fault: {}",
                    describe(&st)
                ));
                continue;
            }
            match (asked, by_ctrl_c) {
                (
                    Some(Asked {
                        why,
                        killed: Some(stopped),
                    }),
                    _,
                ) => {
                    self.said.push(name);
                    self.failures.push(format!(
                        "the bench killed {name} (SIGKILL): asked to end {why}, it did not \
                         within {} s of SIGTERM{}",
                        TERM_GRACE.as_secs(),
                        if stopped {
                            " (it was stopped: SIGSTOP)"
                        } else {
                            ""
                        }
                    ));
                }
                // It ended as asked: why the bench asked is the failure, if any.
                (Some(_), _) => {}
                (None, true) => self.interrupted(),
                (None, false) => {
                    if !ok {
                        // Killed (not a stop of its own, as a stale safe stop is): its
                        // death, not a lost link, is why its telemetry ends.
                        if st.signal().is_some() {
                            self.said.push(name);
                        }
                        // A controller's safe stop is said from its telemetry; any
                        // other early end with what the child said last.
                        let safe_stop = name == "controller"
                            && msr_shared::wire::ControllerStatus::ALL
                                .iter()
                                .any(|c| c.is_safe_stop() && Some(c.exit_code()) == st.code());
                        let said = match self.children[i].last_words().filter(|_| !safe_stop) {
                            Some(w) => format!(
                                "; its last words: \"{w}\" (in {})",
                                self.children[i].stderr_path().display()
                            ),
                            None => String::new(),
                        };
                        self.failures
                            .push(format!("{name} ended early: {}{said}", describe(&st)));
                    }
                }
            }
            self.begin_end(&format!("{name} ended ({})", describe(&st)));
        }
        all_done
    }

    /// Once the run has been ending for 2 s, stops the children still running: one child
    /// ended gives the other a moment to end by itself (the plant's end-of-run frame stops
    /// the controller; a controller safe stop makes the plant's watchdog trip). SIGTERM,
    /// then SIGKILL after [`TERM_GRACE`], each noted as the bench's doing.
    fn stop_stragglers(&mut self) {
        let Some(t) = self.stopping_since else {
            return;
        };
        if t.elapsed() <= Duration::from_secs(2) {
            return;
        }
        let why = format!("{} s after {}", t.elapsed().as_secs(), self.ending);
        for i in 0..self.children.len() {
            let c = &mut self.children[i];
            if c.poll().is_some() {
                continue;
            }
            self.recorder
                .log_event(json!({"source": "bench", "kind": "stopping-child", "process": c.name}));
            if self.asked[i].is_none() {
                c.signal(libc::SIGTERM);
            }
            let asked = self.asked[i].get_or_insert(Asked {
                why: why.clone(),
                killed: None,
            });
            if c.wait_for(TERM_GRACE).is_none() {
                asked.killed = Some(is_stopped(c.pid()));
                c.signal(libc::SIGKILL);
                c.wait_for(Duration::from_secs(5));
            }
            // What a shell command left running besides (its group).
            c.end_group();
        }
    }
}

/// Prints the run's outcome for a person (the whole summary, too, when summary.json
/// could not be written).
pub fn print_outcome(o: &RunOutcome) {
    println!("run folder: {}", o.out_dir.display());
    if let Some(s) = &o.summary {
        println!("{}", s.brief());
        if o.summary_unsaved
            && let Ok(json) = s.to_json_pretty()
        {
            println!("summary (summary.json could not be written):\n{json}");
        }
    }
    println!("{}", o.timings.line());
    for w in &o.warnings {
        eprintln!("msr-hil: {w}");
    }
    for f in &o.failures {
        eprintln!("msr-hil: {f}");
    }
    // The files that are there (a full disk may have left some out).
    let files: Vec<String> = ["run.mcap", "summary.json", "report.md", "figures"]
        .iter()
        .map(|f| o.out_dir.join(f))
        .filter(|p| p.is_file() || std::fs::read_dir(p).is_ok_and(|mut d| d.next().is_some()))
        .map(|p| p.display().to_string())
        .collect();
    println!("files: {}", files.join(" "));
    for w in closing_warnings(o) {
        eprintln!("msr-hil: {w}");
    }
}

/// The warnings a run ends with, last on its console where they are seen: values that
/// are not finite in its recording, and degraded timing
/// ([`crate::analysis::degraded::Degraded`]).
pub fn closing_warnings(o: &RunOutcome) -> Vec<String> {
    let mut out = Vec::new();
    if let Some(s) = &o.summary {
        if !s.non_finite.is_empty() {
            out.push(format!(
                "WARNING: {}",
                crate::analysis::non_finite::warning_text(
                    &o.out_dir.join("run.mcap"),
                    &s.non_finite
                )
            ));
        }
        if let Some(d) = crate::analysis::degraded::Degraded::of(s) {
            out.push(format!("WARNING: {}", d.text()));
        }
    }
    out
}

#[cfg(test)]
mod tests {
    use super::*;

    /// A folder path for one test (not yet created: the functions under test create
    /// it), removed when dropped.
    fn temp(tag: &str) -> msr_testkit::temp_dir::TempDir {
        let d = msr_testkit::temp_dir::TempDir::new(&format!(
            "msr-hil-run-{}-{tag}",
            std::process::id()
        ))
        .unwrap();
        std::fs::remove_dir(d.path()).unwrap();
        d
    }

    #[test]
    fn a_child_without_sched_fifo_or_locked_memory_is_warned_of_with_its_reason() {
        let ev = vec![
            json!({"source": "plant-daemon", "kind": "start",
                   "rt": {"fifo_priority": 70, "memory_locked": true}}),
            json!({"source": "controller", "kind": "rt", "fifo_priority": null,
                   "fifo_error": "Operation not permitted (os error 1)", "memory_locked": true}),
        ];
        let w = rt_warnings(&ev);
        assert_eq!(w.len(), 1, "{w:?}");
        assert!(
            w[0].contains("controller ran without SCHED_FIFO (Operation not permitted")
                && !w[0].contains("locked memory"),
            "{w:?}"
        );
        assert!(rt_warnings(&ev[..1]).is_empty());
        let ev = [
            json!({"source": "plant-daemon", "kind": "rt", "fifo_priority": 70,
                         "memory_locked": false, "mlock_error": "Cannot allocate memory"}),
        ];
        let w = rt_warnings(&ev);
        assert!(
            w.len() == 1 && w[0].contains("plant-daemon ran without locked memory (Cannot"),
            "{w:?}"
        );
    }

    #[test]
    fn run_folders_of_the_same_second_get_a_suffix() {
        let d = temp("names");
        let a = new_run_folder(&d, "20261213-120000-paper").unwrap();
        let b = new_run_folder(&d, "20261213-120000-paper").unwrap();
        let c = new_run_folder(&d, "20261213-120000-paper").unwrap();
        assert_eq!(a, d.join("20261213-120000-paper"));
        assert_eq!(b, d.join("20261213-120000-paper-2"));
        assert_eq!(c, d.join("20261213-120000-paper-3"));
        assert!(a.is_dir() && b.is_dir() && c.is_dir());
    }

    #[test]
    fn an_out_folder_with_files_is_refused_unless_forced() {
        let d = temp("out");
        // Missing or empty: fine.
        check_out_dir(&d, None, false).unwrap();
        std::fs::create_dir_all(&d).unwrap();
        check_out_dir(&d, None, false).unwrap();
        // Only the run's own --config file in it: fine.
        let cfg = d.join("rate.toml");
        std::fs::write(&cfg, "").unwrap();
        check_out_dir(&d, Some(&cfg), false).unwrap();
        // Anything else: refused, naming the folder, the files and --force.
        std::fs::write(d.join("run.mcap"), "").unwrap();
        let e = check_out_dir(&d, Some(&cfg), false)
            .unwrap_err()
            .to_string();
        assert!(
            e.contains(&d.display().to_string()) && e.contains("run.mcap") && e.contains("--force"),
            "{e}"
        );
        check_out_dir(&d, None, true).unwrap();
    }
}
