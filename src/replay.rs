//! `msr-hil replay`: deterministic, open-loop replay of a recorded run.
//!
//! The recorded sensor frames are fed, in the order the controller used them (telemetry
//! `sensor_seq`, so a realtime run's held frames are held again), through a fresh
//! [`controller::cycle::CycleEngine`] built from the recorded scenario (plus optional
//! overrides), and every command and telemetry record it produces is compared field by
//! field, bit for bit, with the recorded one (wall-clock `*_ns` fields excepted). Recorded
//! live-tuning events are applied at the cycle they took effect (unless told not to), and
//! recorded overruns are re-counted, so a lockstep run, tuned or not, replays exactly.
//!
//! The replay is open loop: the frames are the recorded ones and do not react to other
//! torques, so with other gains (`--config`) it shows what the controller would have
//! commanded on the same measurements, not how the plant would have moved.

/// Prints a line to stdout, ignoring a closed pipe (`| head`) instead of panicking.
macro_rules! say {
    ($($t:tt)*) => {{
        use std::io::Write as _;
        let _ = writeln!(std::io::stdout(), $($t)*);
    }};
}

use crate::mcap_io::cdr::{CdrScalar, CdrWriter, RosType};
use crate::mcap_io::schemas::{CdrMessage, FieldVisitor};
use crate::run_data::RunData;
use anyhow::{Context, bail};
use controller::cycle::CycleEngine;
use msr_shared::Scenario;
use msr_shared::tuning::{TuningState, apply_changes};
use msr_shared::wire::{Command, ControllerTelemetry, SensorFrame};
use std::collections::{BTreeMap, HashMap};
use std::path::{Path, PathBuf};

/// One scalar of a flattened message.
#[derive(Debug, Clone, PartialEq)]
pub struct FieldValue {
    /// Field name with index, e.g. `tau_applied[0]`.
    pub name: String,
    /// The raw bits (little-endian bytes, zero-extended), compared for bit equality.
    pub bits: u64,
    /// The value as a number (for reporting).
    pub value: f64,
}

struct Flatten {
    out: Vec<FieldValue>,
    w: CdrWriter,
}

impl Flatten {
    fn push<T: CdrScalar>(&mut self, name: String, v: T) {
        self.w.begin();
        v.write(&mut self.w);
        let b = &self.w.bytes()[4..];
        let mut raw = [0u8; 8];
        raw[..b.len().min(8)].copy_from_slice(&b[..b.len().min(8)]);
        let bits = u64::from_le_bytes(raw);
        let value = match T::ROS {
            RosType::Float64 => f64::from_bits(bits),
            RosType::Uint64 => bits as f64,
            RosType::Int64 => bits as i64 as f64,
            RosType::Uint32 => bits as u32 as f64,
            RosType::Int16 => bits as u16 as i16 as f64,
            RosType::Uint16 => bits as u16 as f64,
        };
        self.out.push(FieldValue { name, bits, value });
    }
}

impl FieldVisitor for Flatten {
    fn scalar<T: CdrScalar>(&mut self, name: &'static str, v: &mut T) {
        self.push(name.to_string(), *v);
    }
    fn array<T: CdrScalar, const N: usize>(&mut self, name: &'static str, v: &mut [T; N]) {
        for (i, x) in v.iter().enumerate() {
            self.push(format!("{name}[{i}]"), *x);
        }
    }
}

/// Every scalar of a message, in schema order (header `seq` and `stamp_ns` first).
pub fn flatten<T: CdrMessage>(m: &T) -> Vec<FieldValue> {
    let mut f = Flatten {
        out: Vec::new(),
        w: CdrWriter::with_capacity(16),
    };
    let mut m = *m;
    m.visit_fields(&mut f);
    f.out
}

/// True for the fields that hold wall-clock (CLOCK_MONOTONIC) stamps or durations, which
/// differ between two runs of the same scenario: every field whose name ends in `_ns`.
pub fn is_wall_clock(name: &str) -> bool {
    name.split('[').next().is_some_and(|n| n.ends_with("_ns"))
}

/// A field that differs between a recorded and a replayed (or a second) message.
#[derive(Debug, Clone, PartialEq)]
pub struct FieldDiff {
    /// Field name.
    pub field: String,
    /// Value in the first message.
    pub a: f64,
    /// Value in the second message.
    pub b: f64,
}

/// The first field (schema order, wall-clock fields skipped) whose bits differ.
pub fn first_difference<T: CdrMessage>(a: &T, b: &T) -> Option<FieldDiff> {
    flatten(a)
        .into_iter()
        .zip(flatten(b))
        .find(|(x, y)| !is_wall_clock(&x.name) && x.bits != y.bits)
        .map(|(x, y)| FieldDiff {
            field: x.name,
            a: x.value,
            b: y.value,
        })
}

/// Where a replay first departs from the recording.
#[derive(Debug, Clone, PartialEq)]
pub struct Divergence {
    /// Controller cycle (telemetry `seq`).
    pub cycle: u64,
    /// Plant time of that cycle's frame, s.
    pub plant_time_s: f64,
    /// Topic of the differing message (`/msr/command` or `/msr/controller`).
    pub topic: &'static str,
    /// The field, recorded and replayed values.
    pub diff: FieldDiff,
}

impl std::fmt::Display for Divergence {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        write!(
            f,
            "cycle {} (plant time {:.4} s): {}.{} recorded {:e}, replayed {:e} (difference {:e})",
            self.cycle,
            self.plant_time_s,
            self.topic,
            self.diff.field,
            self.diff.a,
            self.diff.b,
            self.diff.b - self.diff.a
        )
    }
}

/// What a replay found.
#[derive(Debug, Clone)]
pub struct ReplayOutcome {
    /// Cycles replayed.
    pub cycles: u64,
    /// Cycles whose command or telemetry differ from the recording.
    pub differing_cycles: u64,
    /// The first difference, if any.
    pub first: Option<Divergence>,
    /// Recorded tuning changes applied.
    pub tuning_applied: usize,
    /// The replayed run: the recorded sensor frames, the replayed commands and telemetry
    /// (with the recorded wall-clock stamps), and the scenario used.
    pub replayed: RunData,
}

/// Recorded live-tuning changes: effective cycle → `(name, value)` list.
pub fn tuning_events(run: &RunData) -> BTreeMap<u64, Vec<(String, f64)>> {
    let mut m: BTreeMap<u64, Vec<(String, f64)>> = BTreeMap::new();
    for e in &run.events {
        if e["source"] == "controller" && e["kind"] == "tuning" {
            let (Some(cycle), Some(changes)) = (e["cycle"].as_u64(), e["changes"].as_object())
            else {
                continue;
            };
            let list = m.entry(cycle).or_default();
            for (k, v) in changes {
                if let Some(x) = v.as_f64() {
                    list.push((k.clone(), x));
                }
            }
        }
    }
    m
}

/// Re-runs recorded controller cycles through a cycle engine: before each, the live
/// tuning that took effect at it, its overruns and its tick (realtime: from its deadline);
/// after it, the loop's wall-clock fields taken from the record. Shared by the open-loop
/// replay and the closed-loop re-simulation ([`crate::resim`]).
pub(crate) struct CycleReplayer {
    /// The controller under replay.
    pub engine: CycleEngine,
    tuning: BTreeMap<u64, Vec<(String, f64)>>,
    max_limit: [f64; 2],
    first_deadline: u64,
    period_ns: u64,
    /// Recorded tuning changes applied so far.
    pub tuning_applied: usize,
}

impl CycleReplayer {
    /// A fresh engine for `scenario`, replaying `run`'s cycles (its tuning too, unless not
    /// `apply_tuning`). `run.controller` must not be empty.
    pub fn new(run: &RunData, scenario: &Scenario, apply_tuning: bool) -> Self {
        Self {
            engine: CycleEngine::new(&scenario.controller, scenario.timing.control_period_s),
            tuning: if apply_tuning {
                tuning_events(run)
            } else {
                BTreeMap::new()
            },
            max_limit: scenario.controller.saturation_nm(),
            first_deadline: run.controller.first().map_or(0, |c| c.deadline_ns),
            period_ns: msr_shared::clock::secs_to_ns(scenario.timing.control_period_s).max(1),
            tuning_applied: 0,
        }
    }

    /// Runs cycle `i` (recorded as `rec`) on `frame`, whose read flags are set to the
    /// record's (the controller's own view of its read: a held read carries its flag, the
    /// recorded frame the first read's). Returns the command (its stamps left to the
    /// caller) and the telemetry.
    pub fn cycle(
        &mut self,
        i: usize,
        rec: &ControllerTelemetry,
        frame: &SensorFrame,
    ) -> anyhow::Result<(Command, ControllerTelemetry)> {
        let engine = &mut self.engine;
        if let Some(changes) = self.tuning.get(&engine.cycles()) {
            let state = TuningState {
                gains: engine.law().gains(),
                limit: engine.saturation(),
            };
            let list: Vec<(&str, f64)> = changes.iter().map(|(k, v)| (k.as_str(), *v)).collect();
            let next = apply_changes(&state, self.max_limit, &list)
                .with_context(|| format!("the recorded tuning at cycle {i} does not apply"))?;
            engine.law_mut().set_gains(&next.gains);
            engine.set_saturation(next.limit);
            self.tuning_applied += 1;
        }
        while engine.overruns() < rec.overruns {
            let _ = engine.note_overrun();
        }
        // Realtime: the controller's own ticks, from its deadlines (backward differences
        // are over ticks × T).
        if rec.deadline_ns != 0 && self.first_deadline != 0 {
            engine.set_tick(
                rec.deadline_ns.saturating_sub(self.first_deadline) / self.period_ns,
                rec.read_ns,
            );
        }
        let frame = SensorFrame {
            read_flags: rec.read_flags as u16,
            ..*frame
        };
        let mut c = Command::default();
        let mut t = ControllerTelemetry::default();
        engine.run(&frame, &mut c, &mut t);
        // Wall-clock fields belong to the loop: take the recorded ones.
        t.header.stamp_ns = rec.header.stamp_ns;
        t.read_ns = rec.read_ns;
        t.deadline_ns = rec.deadline_ns;
        t.wake_lateness_ns = rec.wake_lateness_ns;
        t.compute_ns = rec.compute_ns;
        t.command_sent_ns = rec.command_sent_ns;
        t.sample_age_ns = rec.sample_age_ns;
        Ok((c, t))
    }
}

/// Replays `run` through a controller configured by `scenario`. With `apply_tuning`,
/// recorded tuning events are applied at their effective cycles.
pub fn replay(
    run: &RunData,
    scenario: &Scenario,
    apply_tuning: bool,
) -> anyhow::Result<ReplayOutcome> {
    if run.controller.is_empty() {
        bail!("the run has no controller telemetry (/msr/controller): nothing to replay");
    }
    let mut frames: HashMap<u64, &SensorFrame> = HashMap::with_capacity(run.sensor.len());
    for f in &run.sensor {
        frames.entry(f.header.seq).or_insert(f);
    }
    let mut commands: HashMap<u64, &Command> = HashMap::with_capacity(run.command.len());
    for c in &run.command {
        commands.entry(c.header.seq).or_insert(c);
    }
    let mut cycles = CycleReplayer::new(run, scenario, apply_tuning);
    let mut out = RunData {
        scenario: Some(scenario.clone()),
        metadata: BTreeMap::new(),
        sensor: run.sensor.clone(),
        ..Default::default()
    };
    let mut first: Option<Divergence> = None;
    let mut differing = 0u64;
    for (i, rec) in run.controller.iter().enumerate() {
        if rec.header.seq != i as u64 {
            bail!(
                "telemetry record {i} has cycle {} (records are missing): an exact replay \
                 needs every cycle",
                rec.header.seq
            );
        }
        let Some(frame) = frames.get(&rec.sensor_seq) else {
            bail!(
                "cycle {i} used sensor frame {} which is not in the recording",
                rec.sensor_seq
            );
        };
        let (mut c, t) = cycles.cycle(i, rec, frame)?;
        let rec_cmd = commands.get(&c.header.seq).copied();
        if let Some(rc) = rec_cmd {
            c.header.stamp_ns = rc.header.stamp_ns;
            c.read_ns = rc.read_ns;
        }
        let plant_time_s = frame.plant_time_ns as f64 * 1e-9;
        let d_cmd = match rec_cmd {
            Some(rc) => first_difference(rc, &c),
            None => Some(FieldDiff {
                field: "(command missing from the recording)".into(),
                a: f64::NAN,
                b: c.header.seq as f64,
            }),
        };
        let d = d_cmd
            .map(|d| ("/msr/command", d))
            .or_else(|| first_difference(rec, &t).map(|d| ("/msr/controller", d)));
        if let Some((topic, diff)) = d {
            differing += 1;
            if first.is_none() {
                first = Some(Divergence {
                    cycle: i as u64,
                    plant_time_s,
                    topic,
                    diff,
                });
            }
        }
        out.command.push(c);
        out.controller.push(t);
    }
    Ok(ReplayOutcome {
        cycles: run.controller.len() as u64,
        differing_cycles: differing,
        first,
        tuning_applied: cycles.tuning_applied,
        replayed: out,
    })
}

/// Compares two recordings of the same scenario message by message on every topic but
/// the events, skipping wall-clock fields. Returns the first difference found, as
/// `(topic, index, diff)`, or a length mismatch.
pub fn compare_runs(a: &RunData, b: &RunData) -> Option<(String, usize, FieldDiff)> {
    fn cmp<T: CdrMessage>(topic: &str, x: &[T], y: &[T]) -> Option<(String, usize, FieldDiff)> {
        for (i, (p, q)) in x.iter().zip(y).enumerate() {
            if let Some(d) = first_difference(p, q) {
                return Some((topic.to_string(), i, d));
            }
        }
        (x.len() != y.len()).then(|| {
            (
                topic.to_string(),
                x.len().min(y.len()),
                FieldDiff {
                    field: "(message count)".into(),
                    a: x.len() as f64,
                    b: y.len() as f64,
                },
            )
        })
    }
    use crate::run_data::topics;
    cmp(topics::SENSOR, &a.sensor, &b.sensor)
        .or_else(|| cmp(topics::COMMAND, &a.command, &b.command))
        .or_else(|| cmp(topics::CONTROLLER, &a.controller, &b.controller))
        .or_else(|| cmp(topics::PLANT, &a.plant, &b.plant))
}

/// Command line of `msr-hil replay`.
#[derive(Debug, clap::Args)]
pub struct ReplayCli {
    /// The run.mcap to replay.
    pub mcap: PathBuf,
    /// A TOML file of overrides on top of the recorded scenario (what-if gains).
    #[arg(long)]
    pub config: Option<PathBuf>,
    /// Output folder for replay.mcap and figures (default: `<run folder>/replay`, or
    /// `<run folder>/resim` with --closed-loop). A folder that already holds files is
    /// refused unless --force.
    #[arg(long)]
    pub out: Option<PathBuf>,
    /// Write into an output folder that already holds files (replacing what is in it).
    #[arg(long)]
    pub force: bool,
    /// Do not apply the recorded live-tuning changes.
    #[arg(long)]
    pub ignore_tuning: bool,
    /// Re-simulate a realtime run closed loop: the plant model and the controller in one
    /// process, at the recorded read and send instants; with --config a closed-loop
    /// what-if (the robot reacts to the other commands).
    #[arg(long)]
    pub closed_loop: bool,
}

/// Writes the replayed run as an MCAP: recorded frames, replayed commands and telemetry.
pub fn write_replay_mcap(path: &Path, o: &ReplayOutcome, source: &Path) -> anyhow::Result<()> {
    let mut w = crate::mcap_io::RunWriter::create(path)?;
    if let Some(sc) = &o.replayed.scenario {
        w.write_scenario(sc)?;
    }
    let meta = BTreeMap::from([
        ("replay_of".to_string(), source.display().to_string()),
        ("mode".to_string(), "replay (open loop)".to_string()),
    ]);
    w.write_metadata(crate::mcap_io::RUN_METADATA, &meta)?;
    write_run_messages(&mut w, &o.replayed)?;
    w.finish()?;
    Ok(())
}

/// Writes the sensor frames, commands, telemetry and plant truth of `r`.
fn write_run_messages(w: &mut crate::mcap_io::RunWriter, r: &RunData) -> anyhow::Result<()> {
    for f in &r.sensor {
        w.write(f)?;
    }
    for (c, t) in r.command.iter().zip(&r.controller) {
        w.write(c)?;
        w.write(t)?;
    }
    for p in &r.plant {
        w.write(p)?;
    }
    Ok(())
}

/// Runs `msr-hil replay`; returns the exit code (0 match or what-if written, 1 the replay
/// differs from the recording without --config, 2 error).
pub fn main(cli: &ReplayCli) -> u8 {
    match run_cli(cli) {
        Ok(code) => code,
        Err(e) => {
            eprintln!(
                "msr-hil replay: {}",
                msr_shared::errors::chain_text(e.as_ref())
            );
            2
        }
    }
}

/// The folder the replay writes into, if it writes: `--out`, or `<run folder>/<leaf>`
/// (`replay`, open loop, with --config; `resim`, closed loop, with --config or --out).
fn out_dir(cli: &ReplayCli) -> Option<PathBuf> {
    let (writes, leaf) = if cli.closed_loop {
        (cli.config.is_some() || cli.out.is_some(), "resim")
    } else {
        (cli.config.is_some(), "replay")
    };
    writes.then(|| {
        cli.out.clone().unwrap_or_else(|| {
            cli.mcap
                .parent()
                .map_or_else(|| PathBuf::from(leaf), |p| p.join(leaf))
        })
    })
}

fn run_cli(cli: &ReplayCli) -> anyhow::Result<u8> {
    // Refused before anything is read or computed.
    if let Some(out) = out_dir(cli) {
        crate::bench::run::check_out_dir(&out, None, cli.force)?;
    }
    let run = crate::mcap_io::reader::read_run(&cli.mcap)?;
    if let Some(theirs) = crate::bench::external::recorded_foreign(&run) {
        bail!(
            "{} was recorded with a controller of your own ({theirs}, `msr-hil run --controller`): replay re-runs our controller's law, which is not the one that ran, so every cycle would differ; replay is for runs of our controller",
            cli.mcap.display()
        );
    }
    let mut sc = run
        .scenario
        .clone()
        .context("the recording has no scenario metadata: cannot rebuild the controller")?;
    if let Some(p) = &cli.config {
        let text = std::fs::read_to_string(p)
            .with_context(|| format!("cannot read --config {}", p.display()))?;
        sc = sc.overridden_by(&text, p)?;
    }
    let mode = run
        .metadata
        .get(crate::mcap_io::RUN_METADATA)
        .and_then(|m| m.get("mode"))
        .cloned()
        .unwrap_or_else(|| sc.mode.name().to_string());
    if cli.closed_loop {
        return closed_loop_cli(cli, &run, &sc);
    }
    let o = replay(&run, &sc, !cli.ignore_tuning)?;
    say!(
        "replay (open loop) of {} ({mode} run): {} cycles, {} recorded tuning change(s) applied",
        cli.mcap.display(),
        o.cycles,
        o.tuning_applied
    );
    match &o.first {
        None => say!(
            "commands and telemetry match the recording bit for bit ({} cycles; wall-clock stamps excepted)",
            o.cycles
        ),
        Some(d) => say!(
            "DIFFERS in {} of {} cycles; first at {d}",
            o.differing_cycles,
            o.cycles
        ),
    }
    let Some(out) = out_dir(cli) else {
        return Ok(if o.first.is_some() { 1 } else { 0 });
    };
    std::fs::create_dir_all(&out).with_context(|| format!("cannot create {}", out.display()))?;
    let mcap = out.join("replay.mcap");
    write_replay_mcap(&mcap, &o, &cli.mcap)?;
    let figs = crate::analysis::compare::write_comparison(
        &run,
        &o.replayed,
        ["recorded", "replayed"],
        &format!("{} (open-loop replay)", sc.name),
        &out.join(crate::analysis::FIGURES_DIR),
    )?;
    say!("wrote {}", mcap.display());
    for f in figs {
        say!("wrote {}", f.display());
    }
    Ok(0)
}

/// `msr-hil replay --closed-loop`.
fn closed_loop_cli(cli: &ReplayCli, run: &RunData, sc: &Scenario) -> anyhow::Result<u8> {
    let o = crate::resim::resimulate(run, sc, !cli.ignore_tuning)?;
    say!(
        "closed-loop re-simulation of {}: {} cycles at the recorded read and send instants, \
         {} plant truth records compared, {} recorded tuning change(s) applied",
        cli.mcap.display(),
        o.cycles,
        o.truths_compared,
        o.tuning_applied
    );
    match &o.first {
        None => say!(
            "registers, plant truth, commands and telemetry match the recording bit for bit \
             ({} cycles; wall-clock stamps excepted)",
            o.cycles
        ),
        Some(d) => say!(
            "DIFFERS in {} of {} cycles; first at {d}",
            o.differing_cycles,
            o.cycles
        ),
    }
    let Some(out) = out_dir(cli) else {
        return Ok(if o.first.is_some() { 1 } else { 0 });
    };
    std::fs::create_dir_all(&out).with_context(|| format!("cannot create {}", out.display()))?;
    let mcap = out.join("resim.mcap");
    let mut w = crate::mcap_io::RunWriter::create(&mcap)?;
    w.write_scenario(sc)?;
    let meta = BTreeMap::from([
        ("replay_of".to_string(), cli.mcap.display().to_string()),
        ("mode".to_string(), "closed-loop re-simulation".to_string()),
    ]);
    w.write_metadata(crate::mcap_io::RUN_METADATA, &meta)?;
    write_run_messages(&mut w, &o.replayed)?;
    w.finish()?;
    let figs = crate::analysis::compare::write_comparison(
        run,
        &o.replayed,
        ["recorded", "re-simulated"],
        &format!("{} (closed-loop re-simulation)", sc.name),
        &out.join(crate::analysis::FIGURES_DIR),
    )?;
    say!("wrote {}", mcap.display());
    for f in figs {
        say!("wrote {}", f.display());
    }
    print_outcomes(run, &mcap, cli.config.is_some());
    Ok(if cli.config.is_none() && o.first.is_some() {
        1
    } else {
        0
    })
}

/// Prints the re-simulation's outcome (`resim`, the file just written) beside the
/// recorded run's: the summary figures of each. A run that cannot be summarised is said,
/// not an error: the re-simulation itself is written.
fn print_outcomes(recorded: &RunData, resim: &std::path::Path, what_if: bool) {
    use crate::analysis::summary::Summary;
    let recorded = Summary::from_run(recorded).map_err(|e| e.to_string());
    let resimulated = crate::analysis::analyse_file(resim)
        .map_err(|e| e.to_string())
        .and_then(|a| Summary::from_analysis(&a).map_err(|e| e.to_string()));
    let label = if what_if { "what-if" } else { "re-simulated" };
    match (recorded, resimulated) {
        (Ok(a), Ok(b)) => {
            say!("outcome, recorded run beside the {label} one:");
            let table = crate::analysis::side_by_side::side_by_side(&a, &b, ["recorded", label]);
            say!("{}", table.trim_end());
            say!(
                "(`msr-hil report {}` writes the {label} run's report and figures)",
                resim.display()
            );
        }
        (a, b) => {
            for (name, r) in [("recorded", a), (label, b)] {
                if let Err(e) = r {
                    say!("outcome: the {name} run cannot be summarised: {e}");
                }
            }
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn flatten_names_every_scalar_and_skips_only_stamps() {
        let t = ControllerTelemetry {
            tau_applied: [1.5, -2.0],
            status: 7,
            ..Default::default()
        };
        let f = flatten(&t);
        let tau = f
            .iter()
            .find(|x| x.name == "tau_applied[1]")
            .expect("field");
        assert_eq!((tau.value, tau.bits), (-2.0, (-2.0f64).to_bits()));
        assert_eq!(
            f.iter().find(|x| x.name == "status").map(|x| x.value),
            Some(7.0)
        );
        assert!(is_wall_clock("stamp_ns") && is_wall_clock("sensor_sample_ns"));
        assert!(!is_wall_clock("seq") && !is_wall_clock("tau_applied[0]"));
        let mut u = t;
        u.read_ns = 99;
        assert_eq!(first_difference(&t, &u), None, "stamps are not compared");
        u.tau_applied[1] = f64::from_bits((-2.0f64).to_bits() + 1);
        let d = first_difference(&t, &u).expect("one-ulp difference");
        assert_eq!(d.field, "tau_applied[1]");
        // -0.0 and 0.0 compare equal as numbers but not as bits.
        let z = ControllerTelemetry {
            em: -0.0,
            ..Default::default()
        };
        assert!(first_difference(&ControllerTelemetry::default(), &z).is_some());
    }
}
