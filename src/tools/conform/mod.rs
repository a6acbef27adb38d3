//! `msr-hil conform`: whether a controller keeps the bench's contract. A short battery of
//! runs of the bench's own run machinery, against a controller of the user's
//! (`--controller CMD`) or ours, each rule judged from the runs' recordings
//! ([`rules`]):
//!
//! - `lockstep/`: the scenario in lockstep: starts and stops cleanly, one finite command
//!   per fresh read, the torque limits (the scenario's; the approach reaches them), the
//!   stop at the plant's end;
//! - `realtime/`: in realtime with the scenario's RT settings: the watchdog fed, the
//!   period kept (against what the box sustained meanwhile: [`sleeper`]);
//! - `latched/`: attached to a standing plant daemon whose amplifiers an `amp-trip`
//!   latched ([`latched`]): the latches cleared before driving;
//! - `plant-kill/`, `sensor-drop/`: the catalogue's faults as the campaign injects them:
//!   the stop when the plant goes away and when the sensor goes stale.
//!
//! One line per rule, PASS or FAIL with its evidence, and `conform.json`. Exit 0 when
//! every rule passes, 1 when one fails, 2 for bad input.

pub mod latched;
pub mod rules;
pub mod sleeper;

use crate::machine::run::{RunArgs, out_folder};
use crate::tools::faults::campaign::{Entry, entries, overrides};
use crate::tools::run;
use anyhow::{Context, bail};
use msr_shared::Scenario;
use msr_shared::clock::secs_to_ns;
use msr_shared::config::TimeMode;
use msr_shared::faults::FaultKind;
use msr_shared::scenario_args::ScenarioArgs;
use rules::Verdict;
use sleeper::Sleeper;
use std::path::{Path, PathBuf};
use std::sync::atomic::{AtomicBool, Ordering};

/// Seconds of each run.
pub const RUN_S: f64 = 1.0;
/// The folder of the run against latched amplifiers (see [`latched`]).
pub const LATCHED_DIR: &str = "latched";
/// The file of the verdicts in the output folder.
pub const JSON_FILE: &str = "conform.json";

/// Arguments of `msr-hil conform`.
#[derive(Debug, Clone, clap::Args)]
pub struct ConformCli {
    /// The controller under test: a shell command that starts it on the client library
    /// (as `msr-hil run --controller`) [default: ours].
    #[arg(long, value_name = "CMD")]
    pub controller: Option<String>,
    /// Built-in scenario or scenario .toml file the runs use.
    #[arg(long, default_value = "pd-baseline")]
    pub scenario: String,
    /// Output folder [default: a new runs/<UTC timestamp>-conform/ in the current
    /// directory, with -2, -3, ... appended if taken]. An existing folder that holds files
    /// is refused unless --force.
    #[arg(long)]
    pub out: Option<PathBuf>,
    /// Write into an --out folder that already holds files (replacing the runs in it).
    #[arg(long)]
    pub force: bool,
}

/// One run of the battery.
struct Case {
    /// Its folder in the output folder.
    name: &'static str,
    mode: TimeMode,
    /// Scenario overrides (TOML).
    overrides: String,
    /// Whether the children apply the scenario's RT settings.
    rt: bool,
    /// Whether the box's own sleeper runs beside it (the run `keeps its period` judges).
    box_reference: bool,
}

/// The catalogue entry of `kind`, as the campaign runs it.
fn entry(kind: FaultKind) -> anyhow::Result<Entry> {
    entries()
        .into_iter()
        .find(|e| e.kind == kind)
        .with_context(|| format!("the fault catalogue has no {}", kind.name()))
}

fn cases() -> anyhow::Result<Vec<Case>> {
    let fault = |kind| -> anyhow::Result<Case> {
        let e = entry(kind)?;
        Ok(Case {
            name: kind.name(),
            mode: e.mode,
            overrides: overrides(&e),
            rt: false,
            box_reference: false,
        })
    };
    Ok(vec![
        Case {
            name: "lockstep",
            mode: TimeMode::Lockstep,
            overrides: String::new(),
            rt: false,
            box_reference: false,
        },
        Case {
            name: "realtime",
            mode: TimeMode::Realtime,
            overrides: String::new(),
            rt: true,
            box_reference: true,
        },
        fault(FaultKind::PlantKill)?,
        fault(FaultKind::SensorDrop)?,
    ])
}

/// What the battery found.
#[derive(Debug, Clone)]
pub struct Outcome {
    /// The output folder.
    pub out: PathBuf,
    /// Each rule's verdict, in [`rules::ALL`] order.
    pub verdicts: Vec<Verdict>,
}

/// Runs the battery and judges it; prints one line per rule. `Err`: bad input, or a
/// run that could not be made at all.
pub fn conform(cli: &ConformCli, interrupt: &AtomicBool) -> anyhow::Result<Outcome> {
    if let Some(cmd) = &cli.controller {
        crate::machine::external::check(cmd)?;
    }
    let sc = Scenario::resolve(&cli.scenario)?;
    if cli.controller.is_none() {
        sc.check_own_controller()?;
    }
    let out = out_folder(cli.out.as_deref(), "conform", None, cli.force)?;
    println!(
        "conform: {} on {} into {}",
        cli.controller.as_deref().unwrap_or("our controller"),
        sc.name,
        out.display()
    );
    let mut recs = Vec::new();
    let mut reference = None;
    for case in cases()? {
        if interrupt.load(Ordering::Relaxed) {
            bail!("interrupted by Ctrl-C before the {} run", case.name);
        }
        println!("conform: {} run ({}) ...", case.name, case.mode.name());
        let sleeper = case.box_reference.then(|| {
            Sleeper::start(
                secs_to_ns(sc.timing.control_period_s).max(1),
                &sc.rt.controller,
                case.rt,
            )
        });
        let rec = run_case(cli, &case, &out, interrupt);
        if let Some(s) = sleeper {
            // Over the controller's loop: its first deadline to its last.
            let deadlines = rec.as_ref().ok().map(|r| {
                let d = r
                    .controller
                    .iter()
                    .map(|t| t.deadline_ns)
                    .filter(|&d| d > 0);
                (d.clone().min().unwrap_or(0), d.max().unwrap_or(0))
            });
            let (from, to) = deadlines.unwrap_or((0, 0));
            reference = Some(s.finish(from, to));
        }
        recs.push(rec?);
    }
    let reference = reference.context("the battery has a realtime run")?;
    println!("conform: latched run (realtime, attached to a standing plant daemon) ...");
    let dir = out.join(LATCHED_DIR);
    latched::run_latched(
        &cli.scenario,
        cli.controller.as_deref(),
        &dir,
        cli.force,
        RUN_S,
        interrupt,
    )?;
    let latched =
        crate::recording::mcap_io::reader::read_run(&dir.join("run.mcap")).with_context(|| {
            format!(
                "the latched run left no readable {}/run.mcap",
                dir.display()
            )
        })?;
    let [lockstep, realtime, plant_kill, sensor_drop] =
        <[_; 4]>::try_from(recs).map_err(|_| anyhow::anyhow!("the battery has four runs"))?;
    let period_s = realtime
        .scenario
        .as_ref()
        .map_or(sc.timing.control_period_s, |s| s.timing.control_period_s);
    let limit = lockstep
        .scenario
        .as_ref()
        .map_or(sc.controller.saturation_nm(), |s| {
            s.controller.saturation_nm()
        });
    let verdicts = vec![
        rules::starts_and_stops(&lockstep),
        rules::one_finite_command(&lockstep),
        rules::torque_limits(&lockstep, limit),
        rules::watchdog(&realtime),
        rules::clears_latches(&latched),
        rules::stops(&lockstep, rules::STOPS_AT_END),
        rules::stops(&plant_kill, rules::STOPS_PLANT_GONE),
        rules::stops(&sensor_drop, rules::STOPS_STALE),
        rules::keeps_period(&realtime, period_s, &reference),
    ];
    for v in &verdicts {
        println!("{}", v.line());
    }
    let failed = verdicts.iter().filter(|v| !v.pass).count();
    println!(
        "conform: {} of {} rules pass{}",
        verdicts.len() - failed,
        verdicts.len(),
        if failed == 0 { "" } else { "; FAILED" }
    );
    let path = out.join(JSON_FILE);
    let json = serde_json::json!({
        "controller": cli.controller,
        "scenario": sc.name,
        "pass": failed == 0,
        "rules": verdicts,
        "box_reference": {
            "period_ns": reference.period_ns,
            "periods": reference.periods,
            "overruns": reference.overruns,
            "p99_wake_lateness_ns": reference.p99_lateness_ns,
            "max_wake_lateness_ns": reference.max_lateness_ns,
            "scheduling": reference.scheduling,
        },
    });
    std::fs::write(&path, serde_json::to_string_pretty(&json)? + "\n")
        .with_context(|| format!("cannot write {}", path.display()))?;
    Ok(Outcome { out, verdicts })
}

/// Runs one case into `out/<name>` and reads its recording back. A run that ends badly
/// (a safe stop, a killed child) is what some cases are for: only a run that left no
/// recording is an error.
fn run_case(
    cli: &ConformCli,
    case: &Case,
    out: &Path,
    interrupt: &AtomicBool,
) -> anyhow::Result<crate::recording::run_data::RunData> {
    let dir = out.join(case.name);
    let cfg = out.join(format!("{}.toml", case.name));
    std::fs::write(&cfg, &case.overrides)
        .with_context(|| format!("cannot write {}", cfg.display()))?;
    let args = RunArgs {
        scenario: ScenarioArgs::of(&cli.scenario, Some(cfg), Some(case.mode)),
        duration: Some(RUN_S),
        out: Some(dir.clone()),
        instance: Some(format!("conform{}-{}", std::process::id(), case.name)),
        no_rt: !case.rt,
        force: cli.force,
        controller_cmd: cli.controller.clone(),
        ..Default::default()
    };
    let outcome = run(&args, interrupt)?;
    for f in &outcome.failures {
        println!("conform: {}: {f}", case.name);
    }
    let mcap = dir.join("run.mcap");
    crate::recording::mcap_io::reader::read_run(&mcap)
        .with_context(|| format!("the {} run left no readable {}", case.name, mcap.display()))
}

/// Runs `msr-hil conform`; returns the exit code: 0 every rule passes, 1 one fails, 2 bad
/// input.
pub fn main(cli: &ConformCli, interrupt: &AtomicBool) -> u8 {
    match conform(cli, interrupt) {
        Ok(o) if o.verdicts.iter().all(|v| v.pass) => 0,
        Ok(_) => 1,
        Err(e) => {
            eprintln!(
                "msr-hil conform: {}",
                msr_shared::errors::chain_text(e.as_ref())
            );
            2
        }
    }
}
