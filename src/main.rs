//! `msr-hil`: the bench's command line. See `msr-hil --help`.

use clap::{Parser, Subcommand};
use msr_hil::machine::run::{RunArgs, print_outcome};
use msr_hil::tools::run;
use msr_shared::config::{BUILTIN_SCENARIOS, DURATION_S};
use msr_shared::seconds::VALUE_NAME;
use std::path::PathBuf;
use std::process::ExitCode;
use std::sync::Arc;
use std::sync::atomic::{AtomicBool, Ordering};
use std::time::Duration;

/// Hardware-in-the-loop bench for the Dupree et al. (2008) robot / mass–spring impact
/// experiment: an emulated plant and a hard-real-time controller over iceoryx2, recorded
/// to MCAP and shown as the paper's figures.
#[derive(Debug, Parser)]
#[command(version, about, after_help = Exit::help())]
struct Cli {
    #[command(subcommand)]
    command: Cmd,
}

#[derive(Debug, Subcommand)]
enum Cmd {
    /// Launch plant-daemon and controller, record everything, write summary and figures.
    Run(RunCli),
    /// List the built-in scenarios, or print the JSON Schema of a scenario file.
    Scenarios {
        /// Print the JSON Schema (draft 2020-12) of a scenario TOML file instead, for an
        /// editor to validate and complete scenario files (taplo, Even Better TOML).
        #[arg(long)]
        schema: bool,
    },
    /// Regenerate summary.json, report.md and figures/ from a run.mcap alone.
    Report {
        /// The run.mcap file.
        mcap: PathBuf,
        /// Output folder (default: the folder of the MCAP file).
        #[arg(long, short)]
        out: Option<PathBuf>,
    },
    /// Live tuning of a running controller: `tune --instance NAME set k2=0.8 limit=40,10`, `tune --instance NAME get`.
    Tune(msr_hil::live::tuning::TuneCli),
    /// Replay a run.mcap offline (open loop) through the controller and compare bit for bit.
    ///
    /// Feeds the recorded sensor frames, in the order the controller used them, through the
    /// controller's cycle engine and compares every command and telemetry field with the
    /// recording, bit for bit (wall-clock `*_ns` stamps excepted). A lockstep run must match
    /// exactly; otherwise it names the first cycle that differs and by how much (exit 1).
    /// With --config (what-if gains) it writes replay.mcap and figures of recorded vs
    /// replayed errors and torques.
    ///
    /// The replay is OPEN LOOP: the recorded frames do not react to the replayed torques,
    /// so a what-if shows what the controller would have commanded on the same
    /// measurements, not how the robot would have moved.
    Replay(msr_hil::tools::replay::ReplayCli),
    /// Put two finished runs side by side: every summary figure of each with the difference,
    /// their configuration overrides, and the paper's figures with both runs overlaid.
    ///
    /// Writes compare.md (the table) and the overlaid figures into --out. A run folder
    /// that is missing or unfinished is refused (exit 2).
    Compare(msr_hil::tools::compare::CompareCli),
    /// Terminal dashboard of a running bench (figures, sparklines of |em| and contact force, events; q quits).
    Watch(msr_hil::live::watch::WatchCli),
    /// Foxglove WebSocket live stream of a running bench on a loopback port.
    Live(msr_hil::live::foxglove::LiveCli),
    /// Inject a fault into a running bench: `fault --instance NAME lvdt-open --duration 1`.
    Fault(msr_hil::tools::faults::live::FaultCli),
    /// Run the fault catalogue, one short run each, and write the table (faults.md/json).
    Faults(msr_hil::tools::faults::campaign::CampaignCli),
    /// Check a controller against the bench's contract: a short battery of lockstep and
    /// realtime runs, one line per rule, PASS or FAIL with its evidence (exit 0 when every
    /// rule passes, 1 when one fails, 2 for bad input).
    Conform(msr_hil::tools::conform::ConformCli),
    /// List this user's bench instances on this box: each plant daemon's uptime, plant
    /// time, controller, amplifiers, faults, recorders and viewers (exit 1 if --instance
    /// is given and no plant daemon answers there).
    Status(msr_hil::tools::device::StatusCli),
    /// Return a standing plant daemon's plant (`plant-daemon --serve`) to its initial
    /// state; refused while an amplifier is enabled unless --force (exit 1 when refused or
    /// when no daemon answers).
    Reset(msr_hil::tools::device::ResetCli),
    /// Rescue what a killed writer left in an MCAP file into a valid one.
    Recover {
        /// The broken MCAP file.
        broken: PathBuf,
        /// Where to write the repaired file (refused if it exists, unless --force).
        #[arg(short, long)]
        output: PathBuf,
        /// Write over an existing output file.
        #[arg(long)]
        force: bool,
    },
    /// Carry one bench instance's loop over Zenoh: the plant side (beside plant-daemon and
    /// the recorder; `run --remote-controller` starts it) or the controller side (beside
    /// the controller, whose instance services it creates).
    #[cfg(feature = "remote")]
    Bridge(msr_hil::tools::bridge::BridgeCli),
    /// Measure the bench's latencies side by side with cyclictest and a raw iceoryx2
    /// ping-pong; writes latency.json and latency.png.
    Latency(LatencyCli),
    /// The book's reference pages (for the project's own development).
    #[command(hide = true, subcommand)]
    Docs(DocsCmd),
    /// How ready this box is for real-time runs: PREEMPT_RT, clock source, CPU frequency,
    /// SMT, isolation, IRQ affinity, RT throttling, swap, huge pages, memlock, rtprio,
    /// cpu_dma_latency; each with what it found, why it matters and how to fix it (exit 0
    /// whatever it finds).
    Doctor(msr_hil::tools::doctor::DoctorCli),
    /// The peer of the raw ping-pong of `msr-hil latency` (internal).
    #[command(hide = true)]
    PingPongPeer {
        /// Instance of the ping-pong services.
        #[arg(long)]
        instance: String,
        /// SCHED_FIFO priority (0: SCHED_OTHER).
        #[arg(long, default_value_t = 0)]
        priority: u8,
        /// CPU to pin to.
        #[arg(long)]
        cpu: Option<usize>,
    },
}

/// `msr-hil docs`: the reference pages generated from the code.
#[derive(Debug, Subcommand)]
enum DocsCmd {
    /// Write the reference pages (docs/src/reference/ of the checkout).
    Generate {
        /// Folder to write them to.
        #[arg(long, default_value = msr_hil::reference::DIR)]
        out: PathBuf,
    },
    /// Compare the committed pages with what the code generates (exit 1 if one differs).
    Check {
        /// Folder of the committed pages.
        #[arg(long, default_value = msr_hil::reference::DIR)]
        dir: PathBuf,
    },
    /// Parse a command line of msr-hil, plant-daemon or controller without running it
    /// (exit 0 if it parses, 2 with the parser's message if not): the book's examples that
    /// cannot run are checked with it.
    Parse {
        /// The program: msr-hil, plant-daemon or controller.
        program: String,
        /// Its arguments.
        #[arg(trailing_var_arg = true, allow_hyphen_values = true)]
        args: Vec<String>,
    },
}

#[derive(Debug, clap::Args)]
struct LatencyCli {
    /// Seconds of each bench run and of cyclictest (default 10; 60 per rate with --sweep).
    #[arg(long, value_name = VALUE_NAME, allow_negative_numbers = true,
          value_parser = msr_hil::tools::latency::DURATION)]
    duration: Option<Duration>,
    /// Control rate, Hz (default: the scenario's, 2000). Not with --sweep.
    #[arg(long)]
    rate: Option<f64>,
    /// Run the bench at 1, 2, 5, 10 and 20 kHz and report the highest rate without overruns
    /// (refuses --rate: the sweep's rates are its own).
    #[arg(long)]
    sweep: bool,
    /// Output folder [default: a new runs/<UTC timestamp>-latency/ in the current
    /// directory, with -2, -3, ... appended if that name is taken]. An existing folder that
    /// holds files is refused unless --force.
    #[arg(long)]
    out: Option<PathBuf>,
    /// Write into an --out folder that already holds files (replacing the measurement in
    /// it).
    #[arg(long)]
    force: bool,
    /// Built-in scenario or scenario .toml file.
    #[arg(long, default_value = "paper")]
    scenario: String,
    /// Round trips of the raw ping-pong.
    #[arg(long, default_value_t = msr_hil::tools::latency::PINGS,
          value_parser = clap::value_parser!(u64).range(1..=msr_hil::tools::latency::MAX_PINGS))]
    pings: u64,
    /// Measure the networked loop: the controller behind this Zenoh endpoint
    /// (tls/HOST:PORT with --remote-tls, where `msr-hil bridge --side controller --listen`
    /// runs beside it), and a raw Zenoh ping-pong with that bridge over the same link.
    #[arg(long, value_name = "ENDPOINT")]
    remote_controller: Option<String>,
    /// Also time a controller of yours (a shell command that starts it on the client
    /// library, as `msr-hil run --controller`): run right after ours at the same rate and
    /// duration, a second table gives both beside cyclictest. Not with --sweep or
    /// --remote-controller.
    #[arg(long, value_name = "CMD")]
    controller: Option<String>,
    /// With --remote-controller: the link name, the --link of the controller-side bridge.
    #[arg(
        long,
        value_name = "NAME",
        default_value = "bench",
        requires = "remote_controller"
    )]
    remote_link: String,
    /// With --remote-controller: mutual TLS with the plant side's credentials in DIR
    /// (written by `msr-hil bridge --make-credentials`); the endpoint is tls/HOST:PORT.
    #[arg(long, value_name = "DIR", requires = "remote_controller")]
    remote_tls: Option<PathBuf>,
    /// With --remote-controller: plain TCP beyond loopback, without authentication (a
    /// warning, recorded).
    #[arg(long, requires = "remote_controller")]
    remote_insecure: bool,
}

#[derive(Debug, clap::Args)]
struct RunCli {
    #[command(flatten)]
    scenario: msr_shared::scenario_args::ScenarioArgs,
    /// Run length in seconds (default: the scenario's, 10 s for the built-ins).
    #[arg(long, value_name = VALUE_NAME, allow_negative_numbers = true, value_parser = DURATION_S)]
    duration: Option<Duration>,
    /// Output folder [default: a new runs/<UTC timestamp>-<scenario>/ in the current
    /// directory, with -2, -3, ... appended if that name is taken]. An existing folder that
    /// holds files is refused unless --force.
    #[arg(long)]
    out: Option<PathBuf>,
    /// Write into an --out folder that already holds files (replacing the run in it).
    #[arg(long)]
    force: bool,
    /// Lockstep with the timing of a real box: per-cycle read and compute delays drawn
    /// (seeded by devices.noise_seed) from the latency.json `msr-hil latency` wrote.
    #[arg(long, value_name = "LATENCY_JSON")]
    timing_from: Option<PathBuf>,
    /// Bench instance name for the iceoryx2 services (default: unique per run).
    #[arg(long)]
    instance: Option<String>,
    /// Do not ask for SCHED_FIFO, mlockall, CPU affinity or cpu_dma_latency.
    #[arg(long)]
    no_rt: bool,
    /// No progress bar.
    #[arg(long)]
    quiet: bool,
    /// Also serve a Foxglove WebSocket live stream on 127.0.0.1:PORT during the run
    /// (parameters: the gains and torque limits, as `msr-hil tune`).
    #[arg(long, value_name = "PORT")]
    live: Option<u16>,
    /// With --live: seconds to wait for a Foxglove client to subscribe before the run
    /// starts, so it sees the run from its first cycle (0: start at once) [default: 30].
    #[arg(long, value_name = VALUE_NAME, requires = "live", allow_negative_numbers = true,
          value_parser = msr_hil::machine::run::LIVE_WAIT)]
    live_wait: Option<Duration>,
    /// Debug (realtime): also record every register window the plant prepared, in
    /// windows.mcap (the entries it computed, up to 16 KiB per window; run.mcap keeps the
    /// entries the controller read).
    #[arg(long)]
    record_windows: bool,
    /// Chunk compression of run.mcap [default: zstd in realtime, none in lockstep, where
    /// the recorder's CPU is the run's wall time].
    #[arg(long, value_enum)]
    compression: Option<msr_hil::recording::mcap_io::Compression>,
    /// Record a run against the standing plant daemon of instance NAME (`plant-daemon
    /// --serve --instance NAME`) instead of starting processes: from the controller's
    /// command that enables the amplifiers to its stop, with its scenario. The controller
    /// is started by hand, or by --controller. Not with --scenario, --config, --mode,
    /// --duration, --timing-from, --instance, --record-windows or --remote-controller (and
    /// its --remote-listen, --network-outage).
    #[arg(long, value_name = "NAME")]
    attach: Option<String>,
    /// Run CMD as the controller under test in place of ours: a controller on the client
    /// library (C, C++, Python; client/include/msr_client.h, python/), started with
    /// `sh -c CMD` in a process group of its own, its output in the run folder's
    /// controller.log, told its run in MSR_HIL_INSTANCE, MSR_HIL_MODE, MSR_HIL_SCENARIO
    /// (the run's scenario.toml) and MSR_HIL_NO_RT. The recording, summary, figures and
    /// process faults are as for ours. With --attach: the command that starts the
    /// attached run's controller, e.g. "controller --instance bench1 --duration 5".
    #[arg(long, value_name = "CMD", conflicts_with = "remote_controller")]
    controller: Option<String>,
    /// Run no controller here: the plant and the recorder run here, and a plant-side bridge
    /// carries the loop over Zenoh to a controller on another host, behind ENDPOINT
    /// (tls/HOST:PORT with --remote-tls; tcp/HOST:PORT only with --remote-insecure), where
    /// `msr-hil bridge --side controller --listen ENDPOINT` runs beside the controller.
    /// `loopback`: the run starts the controller side on this host too (its bridge and a
    /// controller on an instance of their own, over 127.0.0.1). Realtime only.
    #[arg(long, value_name = "ENDPOINT")]
    remote_controller: Option<String>,
    /// With --remote-controller: listen on ENDPOINT (the controller side connects to it)
    /// instead of connecting to it.
    #[arg(long, requires = "remote_controller")]
    remote_listen: bool,
    /// With --remote-controller: the link name, the --link of both bridges.
    #[arg(
        long,
        value_name = "NAME",
        default_value = "bench",
        requires = "remote_controller"
    )]
    remote_link: String,
    /// With --remote-controller: seconds to wait for the controller side to link before
    /// the run is given up (exit 1).
    #[arg(long, value_name = VALUE_NAME, default_value = "30", requires = "remote_controller",
          allow_negative_numbers = true, value_parser = msr_hil::tools::remote::REMOTE_TIMEOUT)]
    remote_timeout: Duration,
    /// With --remote-controller: a network outage, every message both ways dropped for DUR
    /// seconds from AT seconds after the plant's first register window (the fault
    /// `network-outage` with start = AT, duration_s = DUR).
    #[arg(long, value_name = "AT:DUR", requires = "remote_controller")]
    network_outage: Option<String>,
    /// With --remote-controller: mutual TLS with the plant side's credentials in DIR
    /// (DIR/plant of `msr-hil bridge --make-credentials DIR`, or DIR); the endpoint is
    /// tls/HOST:PORT. With `loopback`: DIR itself (both sides run here).
    #[arg(long, value_name = "DIR", requires = "remote_controller")]
    remote_tls: Option<PathBuf>,
    /// With --remote-controller: allow plain TCP (no authentication, no encryption) to a
    /// controller side beyond loopback; prints a warning, recorded in bridge.json and the
    /// run's events.
    #[arg(long, requires = "remote_controller")]
    remote_insecure: bool,
    /// Also write the run's checks as JUnit XML to FILE, for CI: the run itself, safe
    /// stop, dropped messages, gaps per topic and deadline misses, each failed when it
    /// did not hold, with its figures.
    #[arg(long, value_name = "FILE")]
    junit: Option<PathBuf>,
}

/// A flag set by Ctrl-C / SIGTERM.
fn interrupt_flag() -> Arc<AtomicBool> {
    let flag = Arc::new(AtomicBool::new(false));
    let f = flag.clone();
    let _ = ctrlc::set_handler(move || f.store(true, Ordering::SeqCst));
    flag
}

/// The bench's own exit codes (`msr-hil --help` prints them from [`Exit::help`]); `tune`,
/// `status`, `reset`, `replay`, `watch` and `live` document theirs in their own help.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
enum Exit {
    /// Success.
    Success,
    /// The run ended badly.
    Failed,
    /// Bad input.
    BadInput,
}

impl Exit {
    const ALL: [Exit; 3] = [Exit::Success, Exit::Failed, Exit::BadInput];

    fn code(self) -> u8 {
        match self {
            Self::Success => 0,
            Self::Failed => 1,
            Self::BadInput => 2,
        }
    }

    fn text(self) -> &'static str {
        match self {
            Self::Success => "success",
            Self::Failed => {
                "the run ended badly (a child died or exited early, a safe stop,\nmissing data, a file of the run folder could not be written, e.g. a full disk) — the files\nare still finalised where they can be"
            }
            Self::BadInput => {
                "bad command line, scenario or input file, or an\n--out folder that already holds files (without --force)"
            }
        }
    }

    /// The `Exit codes:` paragraph of `--help`.
    fn help() -> String {
        let items: Vec<String> = Self::ALL
            .iter()
            .map(|e| format!("{} {}", e.code(), e.text()))
            .collect();
        format!("Exit codes: {}.", items.join("; "))
    }
}

impl From<Exit> for ExitCode {
    fn from(e: Exit) -> Self {
        ExitCode::from(e.code())
    }
}

/// Prints `msr-hil <what>: <error chain>` and returns `exit`.
fn fail(what: &str, e: &anyhow::Error, exit: Exit) -> ExitCode {
    eprintln!("{what}: {}", msr_shared::errors::chain_text(e.as_ref()));
    exit.into()
}

fn main() -> ExitCode {
    if let Some(code) = multicall() {
        return code;
    }
    let cli: Cli = match msr_shared::errors::parse_args(std::env::args_os(), Exit::BadInput.code())
    {
        Ok(c) => c,
        Err(code) => return code,
    };
    match cli.command {
        Cmd::Fault(f) => fault(&f),
        Cmd::Faults(c) => faults(&c),
        Cmd::Conform(c) => ExitCode::from(msr_hil::tools::conform::main(&c, &interrupt_flag())),
        Cmd::Scenarios { schema } => scenarios(schema),
        Cmd::Run(r) => run_bench(r),
        Cmd::Report { mcap, out } => report(&mcap, out),
        Cmd::Latency(l) => latency(l),
        Cmd::Doctor(d) => ExitCode::from(msr_hil::tools::doctor::main(&d)),
        #[cfg(feature = "remote")]
        Cmd::Bridge(b) => ExitCode::from(msr_hil::tools::bridge::main(&b)),
        Cmd::PingPongPeer {
            instance,
            priority,
            cpu,
        } => ping_pong_peer(&instance, priority, cpu),
        Cmd::Tune(t) => ExitCode::from(msr_hil::live::tuning::main(&t)),
        Cmd::Status(s) => ExitCode::from(msr_hil::tools::device::status_main(&s)),
        Cmd::Reset(r) => ExitCode::from(msr_hil::tools::device::reset_main(&r)),
        Cmd::Replay(r) => ExitCode::from(msr_hil::tools::replay::main(&r)),
        Cmd::Compare(c) => ExitCode::from(msr_hil::tools::compare::main(&c)),
        Cmd::Watch(w) => ExitCode::from(msr_hil::live::watch::main(&w, interrupt_flag())),
        Cmd::Live(l) => ExitCode::from(msr_hil::live::foxglove::main(&l, interrupt_flag())),
        Cmd::Recover {
            broken,
            output,
            force,
        } => recover(&broken, &output, force),
        Cmd::Docs(d) => docs(&d),
    }
}

/// The sources of the reference pages: the three command lines and exit enums.
fn reference_sources() -> msr_hil::reference::Sources {
    use clap::CommandFactory;
    use msr_hil::reference::ExitTable;
    let text = |t: &str| t.split_whitespace().collect::<Vec<_>>().join(" ");
    msr_hil::reference::Sources {
        msr_hil: Cli::command(),
        plant_daemon: <plant_daemon::cli::Cli as CommandFactory>::command(),
        controller: controller::cli::command(),
        exits: vec![
            ExitTable {
                binary: "msr-hil",
                codes: Exit::ALL
                    .iter()
                    .map(|e| (e.code(), text(e.text())))
                    .collect(),
            },
            ExitTable {
                binary: "plant-daemon",
                codes: plant_daemon::daemon::Exit::ALL
                    .iter()
                    .map(|e| (e.code(), text(e.text())))
                    .collect(),
            },
            ExitTable {
                binary: "controller",
                codes: controller::cli::Exit::all()
                    .map(|e| (e.code(), text(e.text())))
                    .collect(),
            },
        ],
    }
}

/// `msr-hil docs parse PROGRAM ARGS...`: whether the command line parses.
fn parse_only(program: &str, args: &[String]) -> ExitCode {
    let src = reference_sources();
    let cmd = match program {
        "msr-hil" => src.msr_hil,
        "plant-daemon" => src.plant_daemon,
        "controller" => src.controller,
        other => {
            eprintln!(
                "msr-hil docs parse: unknown program {other:?}; allowed: msr-hil, plant-daemon, controller"
            );
            return Exit::BadInput.into();
        }
    };
    let argv = std::iter::once(program.to_string()).chain(args.iter().cloned());
    match cmd.try_get_matches_from(argv) {
        Ok(_) => Exit::Success.into(),
        Err(e)
            if matches!(
                e.kind(),
                clap::error::ErrorKind::DisplayHelp | clap::error::ErrorKind::DisplayVersion
            ) =>
        {
            Exit::Success.into()
        }
        Err(e) => {
            eprintln!("{e}");
            Exit::BadInput.into()
        }
    }
}

/// `msr-hil docs generate|check`.
fn docs(d: &DocsCmd) -> ExitCode {
    if let DocsCmd::Parse { program, args } = d {
        return parse_only(program, args);
    }
    let pages = msr_hil::reference::pages(reference_sources());
    match d {
        DocsCmd::Parse { .. } => Exit::Success.into(),
        DocsCmd::Generate { out } => match msr_hil::reference::write(&pages, out) {
            Ok(()) => {
                println!("wrote {} pages to {}", pages.len(), out.display());
                Exit::Success.into()
            }
            Err(e) => {
                eprintln!("msr-hil docs: cannot write {}: {e}", out.display());
                Exit::Failed.into()
            }
        },
        DocsCmd::Check { dir } => {
            let stale = msr_hil::reference::check(&pages, dir);
            if stale.is_empty() {
                println!("{} reference pages match the code", pages.len());
                return Exit::Success.into();
            }
            for s in &stale {
                eprintln!("{s}");
            }
            eprintln!(
                "msr-hil docs: {} reference page(s) differ from the code: regenerate them with `{}`",
                stale.len(),
                msr_hil::reference::REGENERATE
            );
            Exit::Failed.into()
        }
    }
}

/// Started under the name `plant-daemon` or `controller` (the bench's launcher does that),
/// msr-hil is that program, in this process of its own: its exit code.
fn multicall() -> Option<ExitCode> {
    let arg0 = std::env::args_os().next()?;
    match msr_hil::machine::launch::multicall_name(&arg0) {
        Some("plant-daemon") => {
            msr_hil::machine::launch::set_process_name(c"plant-daemon");
            Some(plant_daemon::cli::main_from(std::env::args_os()))
        }
        Some("controller") => {
            msr_hil::machine::launch::set_process_name(c"controller");
            Some(controller::cli::main_from(std::env::args_os()))
        }
        _ => None,
    }
}

/// `msr-hil fault`: one live fault request.
fn fault(f: &msr_hil::tools::faults::live::FaultCli) -> ExitCode {
    match msr_hil::tools::faults::live::send(f) {
        Ok(msr_hil::tools::faults::live::Answer::Taken(line)) => {
            println!("{line}");
            Exit::Success.into()
        }
        Ok(msr_hil::tools::faults::live::Answer::NotTaken(why)) => {
            eprintln!("msr-hil fault: {why}");
            Exit::Failed.into()
        }
        Err(e) => fail("msr-hil fault", &e, Exit::BadInput),
    }
}

/// `msr-hil faults`: the fault campaign.
fn faults(c: &msr_hil::tools::faults::campaign::CampaignCli) -> ExitCode {
    let interrupt = interrupt_flag();
    match msr_hil::tools::faults::campaign::run_campaign(c, &interrupt) {
        Ok(rows) if rows.iter().all(|r| r.data_complete) => Exit::Success.into(),
        Ok(_) => Exit::Failed.into(),
        Err(e) => fail("msr-hil faults", &e, Exit::BadInput),
    }
}

/// `msr-hil scenarios`: the built-in scenarios, one line each, or the scenario schema.
fn scenarios(schema: bool) -> ExitCode {
    if schema {
        println!("{}", msr_hil::reference::schema_text());
        return Exit::Success.into();
    }
    for name in BUILTIN_SCENARIOS {
        if let Ok(s) = msr_shared::Scenario::builtin(name) {
            println!("{name:<16} {}", s.description);
        }
    }
    Exit::Success.into()
}

/// `msr-hil run`: one bench run.
fn run_bench(r: RunCli) -> ExitCode {
    if let Some(path) = &r.junit
        && let Err(e) = msr_hil::analysis::junit::check_file(path)
    {
        eprintln!("msr-hil: {e}");
        return Exit::BadInput.into();
    }
    let junit = r.junit.clone();
    let started = msr_hil::machine::timestamp::now_iso();
    let interrupt = interrupt_flag();
    let args = RunArgs {
        scenario: r.scenario,
        timing_from: r.timing_from,
        duration: r.duration.map(|d| d.as_secs_f64()),
        out: r.out,
        force: r.force,
        instance: r.instance,
        no_rt: r.no_rt,
        progress: !r.quiet,
        live_port: r.live,
        live_wait: r.live_wait,
        record_windows: r.record_windows,
        compression: r.compression,
        attach: r.attach,
        controller_cmd: r.controller,
        remote: r
            .remote_controller
            .map(|endpoint| msr_hil::machine::run::Remote {
                endpoint,
                listen: r.remote_listen,
                link: r.remote_link,
                timeout_s: r.remote_timeout.as_secs_f64(),
                outage: r.network_outage,
                tls: r.remote_tls,
                insecure: r.remote_insecure,
            }),
        ..Default::default()
    };
    match run(&args, &interrupt) {
        Ok(o) => {
            print_outcome(&o);
            if let Some(path) = &junit {
                match msr_hil::machine::junit::suite(&o, &started).write(path) {
                    Ok(()) => println!("wrote {}", path.display()),
                    Err(e) => {
                        eprintln!("msr-hil: {e}");
                        return Exit::Failed.into();
                    }
                }
            }
            if o.failures.is_empty() {
                Exit::Success.into()
            } else {
                Exit::Failed.into()
            }
        }
        Err(e) => {
            eprintln!("msr-hil: {}", msr_shared::errors::chain_text(e.as_ref()));
            // The run folder could not be written (a full disk): the run failed;
            // anything else before the run is bad input.
            if e.downcast_ref::<msr_hil::machine::run::OutputFailed>()
                .is_some()
            {
                Exit::Failed.into()
            } else {
                Exit::BadInput.into()
            }
        }
    }
}

/// `msr-hil report`: summary, report and figures from a run.mcap alone.
fn report(mcap: &std::path::Path, out: Option<PathBuf>) -> ExitCode {
    let out = out.unwrap_or_else(|| {
        mcap.parent()
            .map(|p| p.to_path_buf())
            .unwrap_or_else(|| PathBuf::from("."))
    });
    let result = msr_hil::analysis::analyse_file(mcap)
        .map_err(anyhow::Error::from)
        .and_then(|a| {
            msr_hil::analysis::write_outputs(&a, &out, &mut |_| {}).map_err(anyhow::Error::from)
        });
    if let Ok(o) = &result
        && !o.summary.non_finite.is_empty()
    {
        eprintln!(
            "msr-hil report: WARNING: {}",
            msr_hil::analysis::non_finite::warning_text(mcap, &o.summary.non_finite)
        );
    }
    match result {
        Ok(o) if o.failed.is_empty() => {
            println!(
                "wrote {}/summary.json, report.md and figures/",
                out.display()
            );
            Exit::Success.into()
        }
        Ok(o) => {
            for e in &o.failed {
                eprintln!("msr-hil report: {e}");
            }
            if o.summary_failed
                && let Ok(json) = o.summary.to_json_pretty()
            {
                println!("summary (summary.json could not be written):\n{json}");
            }
            Exit::Failed.into()
        }
        Err(e) => fail("msr-hil report", &e, Exit::BadInput),
    }
}

/// `msr-hil latency`: the bench against cyclictest and raw IPC.
fn latency(l: LatencyCli) -> ExitCode {
    let interrupt = interrupt_flag();
    let args = msr_hil::tools::latency::LatencyArgs {
        scenario: l.scenario,
        duration_s: l
            .duration
            .map_or(if l.sweep { 60.0 } else { 10.0 }, |d| d.as_secs_f64()),
        rate_hz: l.rate,
        sweep: l.sweep,
        out: l.out,
        force: l.force,
        pings: l.pings,
        controller: l.controller,
        remote: l
            .remote_controller
            .map(|endpoint| msr_hil::machine::run::Remote {
                endpoint,
                listen: false,
                link: l.remote_link,
                timeout_s: 30.0,
                outage: None,
                tls: l.remote_tls,
                insecure: l.remote_insecure,
            }),
    };
    match msr_hil::tools::latency::run_latency(&args, &interrupt) {
        // The bench run went wrong (a safe stop, a child died): the figures are
        // written, but they do not describe a whole run.
        Ok(v) if v["failures"].as_array().is_some_and(|f| !f.is_empty()) => Exit::Failed.into(),
        Ok(_) => Exit::Success.into(),
        Err(e) => fail("msr-hil latency", &e, Exit::BadInput),
    }
}

/// `msr-hil ping-pong-peer`: the far end of the raw IPC measurement.
fn ping_pong_peer(instance: &str, priority: u8, cpu: Option<usize>) -> ExitCode {
    match msr_hil::tools::latency::pingpong::run_peer(
        instance,
        &msr_shared::config::RtConfig {
            priority,
            cpu,
            lock_memory: true,
            dma_latency: false,
        },
    ) {
        Ok(_) => Exit::Success.into(),
        Err(e) => fail("msr-hil ping-pong-peer", &e, Exit::Failed),
    }
}

/// `msr-hil recover`: rescue what a killed writer left (never over an existing file
/// without `force`).
fn recover(broken: &std::path::Path, output: &std::path::Path, force: bool) -> ExitCode {
    if output.exists() && !force {
        eprintln!(
            "msr-hil recover: {} exists: choose another -o, or pass --force to write over it",
            output.display()
        );
        return Exit::BadInput.into();
    }
    match msr_hil::recording::mcap_io::recover::recover(broken, output) {
        Ok(r) => {
            print!("{r}");
            println!(
                "{}",
                msr_hil::recording::mcap_io::recover::next_step(output)
            );
            Exit::Success.into()
        }
        Err(e) => {
            eprintln!("msr-hil recover: {}", msr_shared::errors::chain_text(&e));
            Exit::BadInput.into()
        }
    }
}

#[cfg(test)]
mod tests {
    use super::Cli;
    use clap::CommandFactory;

    /// Every duration option of every subcommand parses through `Seconds` (shown as
    /// `<SECONDS>`, so `tests/it/bench/bad_input.rs` finds each in `--help`); the only bare
    /// numbers are rates.
    #[test]
    fn every_duration_option_is_checked() {
        let d = msr_shared::seconds::checked_durations(&Cli::command(), &["--rate"]).unwrap();
        assert_eq!(d.len(), 14, "{d:?}");
    }
}
