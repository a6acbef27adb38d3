//! `msr-hil replay --closed-loop`: re-simulation of a recorded realtime run, closed loop.
//!
//! Given the instants a realtime run read its sensors at and sent its commands at, the
//! plant is deterministic (docs/model.md §3.6): the registers of a read are those of the
//! plant's look-ahead at the read instant, from the commands already taken, and each
//! command acts at its send instant. So the recorded read and send instants (controller
//! telemetry `read_ns`, `sensor_sample_ns`, `command_sent_ns`, `read_flags`) are fed, in
//! one process, to the plant model and the controller's cycle engine, each command the
//! engine computes goes back to the plant at its recorded send instant, and every
//! register, plant truth, command and telemetry record is compared bit for bit with the
//! recording (wall-clock fields excepted). The first cycle and field that differ are
//! named.
//!
//! With other gains (`--config`) it is a closed-loop what-if: the same controller timing,
//! and the robot reacts to the other commands.
//!
//! A run with faults re-simulates too: the plant carries a fault injector that makes the
//! recorded decisions at the recorded places ([`crate::tools::resim_faults`]); a fault that
//! cannot be re-simulated is refused, named, with the reason. Under a link fault the
//! recording says what the link did (`/msr/link`): each command the link handed the board
//! is handed it again, by position (the commands that came), and a window the link held
//! back is read from the plant as it was when the window was prepared (after the
//! commands that had come then), not as it is when the controller read it.

use crate::recording::run_data::{RunData, topics};
use crate::tools::cycles::{CycleReplayer, Divergence, FieldDiff, first_difference};
use crate::tools::resim_faults::{Decisions, What};
use anyhow::{Context, bail};
use msr_shared::Scenario;
use msr_shared::clock::secs_to_ns;
use msr_shared::config::TimeMode;
use msr_shared::wire::{
    Command, ControllerTelemetry, PlantTruth, RegisterEntry, SensorFrame, board, passage, read,
    window_geometry,
};
use plant_daemon::faults::FaultInjector;
use plant_daemon::plant::Plant;
use std::collections::{BTreeMap, HashMap};

/// Windows a re-simulation keeps the plant of, as they were prepared: as many as the
/// plant keeps for the link to send late.
const PREPARED_KEPT: u64 = plant_daemon::realtime::RING as u64;

/// The plant of a re-simulation: with the injector making the recorded decisions.
type ResimPlant = Plant<FaultInjector>;

/// What a closed-loop re-simulation found.
#[derive(Debug, Clone)]
pub struct ResimOutcome {
    /// Cycles re-simulated.
    pub cycles: u64,
    /// Cycles where a register, truth, command or telemetry record differs.
    pub differing_cycles: u64,
    /// Plant truth records compared (those of the reads the plant recorded).
    pub truths_compared: u64,
    /// The first difference.
    pub first: Option<Divergence>,
    /// Recorded tuning changes applied.
    pub tuning_applied: usize,
    /// The re-simulated run: the frames read, the truth at each read, the commands and
    /// telemetry (with the recorded wall-clock stamps), and the scenario.
    pub replayed: RunData,
}

/// Why a run cannot be re-simulated, said before anything is computed.
fn check(run: &RunData, sc: &Scenario) -> anyhow::Result<()> {
    let attached = run
        .metadata
        .get(crate::recording::mcap_io::RUN_METADATA)
        .and_then(|m| m.get("attached"));
    if attached.is_some_and(|a| a == "true") {
        bail!(
            "the run was recorded attached to a standing plant daemon (`msr-hil run \
             --attach`): its plant started where the daemon's stood, not at the scenario's \
             initial state, so a closed-loop re-simulation cannot rebuild it; use the \
             open-loop replay (without --closed-loop)"
        );
    }
    if sc.mode != TimeMode::Realtime {
        bail!(
            "closed-loop re-simulation is for realtime runs; a lockstep run is already \
             deterministic: run it again (`msr-hil run --config <run>/scenario.toml`)"
        );
    }
    crate::tools::resim_faults::check_declared(&sc.faults)?;
    if run.controller.is_empty() {
        bail!("the run has no controller telemetry (/msr/controller): nothing to re-simulate");
    }
    if run.controller.iter().any(|t| t.command_sent_ns == 0) {
        bail!(
            "the telemetry has no command send instants (command_sent_ns): the recording \
             is from a version before realtime I/O; it cannot be re-simulated"
        );
    }
    Ok(())
}

/// The recorded messages by seq (the first of each).
struct Recorded<'a> {
    frames: HashMap<u64, &'a SensorFrame>,
    truths: HashMap<u64, &'a PlantTruth>,
    /// Command seq → the CLOCK_MONOTONIC instant it acted at.
    applied: HashMap<u64, u64>,
    commands: HashMap<u64, &'a Command>,
}

impl<'a> Recorded<'a> {
    fn new(run: &'a RunData) -> Self {
        let mut frames = HashMap::with_capacity(run.sensor.len());
        for f in &run.sensor {
            frames.entry(f.header.seq).or_insert(f);
        }
        let mut truths = HashMap::with_capacity(run.plant.len());
        let mut applied = HashMap::with_capacity(run.plant.len());
        for p in &run.plant {
            truths.entry(p.header.seq).or_insert(p);
            if p.command_seq != u64::MAX && p.command_applied_ns != 0 {
                applied.entry(p.command_seq).or_insert(p.command_applied_ns);
            }
        }
        let mut commands = HashMap::with_capacity(run.command.len());
        for c in &run.command {
            commands.entry(c.header.seq).or_insert(c);
        }
        Self {
            frames,
            truths,
            applied,
            commands,
        }
    }
}

/// Whether the recorder took the link's passages (a run without any then had none).
fn link_recorded(run: &RunData) -> bool {
    use crate::recording::mcap_io::{LINK_RECORDED_KEY, RUN_METADATA};
    !run.link.is_empty()
        || run
            .metadata
            .get(RUN_METADATA)
            .and_then(|m| m.get(LINK_RECORDED_KEY))
            .is_some_and(|v| v == "true")
}

/// The plant's clock origin (CLOCK_MONOTONIC of plant time 0), from the first frame.
fn clock_origin(run: &RunData) -> anyhow::Result<u64> {
    let first_frame = run.sensor.first().context(
        "the run has no sensor frames (/msr/sensor): the plant's clock origin is unknown",
    )?;
    first_frame
        .sample_ns
        .checked_sub(first_frame.plant_time_ns)
        .context("the first sensor frame's sample instant is before its plant time")
}

/// The re-simulated plant side: the plant, the plant as it was before it took the last
/// command (a read the plant prepared too late was served from it), and where the
/// injector's recorded decisions are.
struct PlantSide {
    plant: ResimPlant,
    before_last: ResimPlant,
    decisions: Decisions,
    next_decision: usize,
    windows_begun: u64,
    /// Commands the board took (after the link).
    commands_taken: u64,
    /// Commands that came to the link.
    arrivals: u64,
    /// Window seq → the commands that had come to the link when the plant prepared it
    /// (the windows a sensor link fault passed; the others are read from the plant as it
    /// is).
    prepared_after: BTreeMap<u64, u64>,
    /// Window seq → the plant as it was when the window was prepared (those of
    /// `prepared_after`, the last [`PREPARED_KEPT`]).
    prepared: BTreeMap<u64, ResimPlant>,
    t0: u64,
    step: u64,
}

impl PlantSide {
    fn new(run: &RunData, scenario: &Scenario, t0: u64) -> anyhow::Result<Self> {
        let mut faults = FaultInjector::replaying(&scenario.faults, scenario.devices.noise_seed);
        faults.replay_passages(&run.link);
        let mut plant = Plant::with_faults(scenario, faults)?;
        plant.set_clock_origin(t0);
        let period_ns = secs_to_ns(scenario.timing.control_period_s).max(1);
        Ok(Self {
            before_last: plant.clone(),
            plant,
            decisions: Decisions::from_events(&run.events, link_recorded(run))?,
            next_decision: 0,
            windows_begun: 0,
            commands_taken: 0,
            arrivals: 0,
            prepared_after: run
                .link
                .iter()
                .filter(|p| p.direction == passage::WINDOW)
                .map(|p| (p.item, p.arrivals))
                .collect(),
            prepared: BTreeMap::new(),
            t0,
            step: window_geometry(period_ns).0,
        })
    }

    /// Begins one more window's sample (one noise draw, and sensor-tap sample, per
    /// window, in publication order) on both plants, and takes the registers the taps
    /// held in it at their recorded instants.
    fn begin_window(&mut self) {
        for p in [&mut self.plant, &mut self.before_last] {
            p.begin_sample();
        }
        self.windows_begun += 1;
        let holds = self.decisions.holds.get(&self.windows_begun).cloned();
        for at in holds.unwrap_or_default() {
            let at = at.max(self.plant.time_ns());
            let mut one = [RegisterEntry::default(); 1];
            for p in [&mut self.plant, &mut self.before_last] {
                p.fill_window(at, self.step, &mut one, 0, self.windows_begun - 1);
            }
        }
        let seq = self.windows_begun - 1;
        if self.prepared_after.contains_key(&seq) {
            self.prepared.insert(seq, self.plant.clone());
            self.prepared = self.prepared.split_off(&seq.saturating_sub(PREPARED_KEPT));
        }
    }

    /// Makes the recorded decisions that came before where the re-simulation is now:
    /// each once the commands it followed are taken and, with `before_truth`, only those
    /// made before that truth record. With `begin`, windows are begun up to a decision's
    /// place; without, a decision made after more samples than are begun waits.
    fn decide(&mut self, before_truth: Option<u64>, begin: bool) -> anyhow::Result<()> {
        while let Some(d) = self.decisions.list.get(self.next_decision) {
            // After the commands that had come (a link may have held some back).
            let later = d
                .arrivals
                .map_or(d.commands > self.commands_taken, |a| a > self.arrivals);
            if later
                || before_truth.is_some_and(|s| d.truth_seq >= s)
                || (!begin && d.samples > self.windows_begun)
            {
                return Ok(());
            }
            let d = d.clone();
            while self.windows_begun < d.samples {
                self.begin_window();
            }
            let f = self.plant.faults_mut();
            match d.what {
                What::Activate { started_s, live } => f
                    .replay_activate(d.slot, live, started_s)
                    .with_context(|| format!("the recorded activation of slot {}", d.slot))?,
                What::Clear => f.replay_clear(d.slot),
            }
            // The amplifier taps' look, as after each tick (a trip latches there).
            self.plant.tap_amplifiers();
            self.next_decision += 1;
        }
        Ok(())
    }

    /// The registers and the truth of read `rec` (not held), as the plant recorded the
    /// read `recorded`.
    fn read(
        &mut self,
        rec: &ControllerTelemetry,
        recorded: Option<&SensorFrame>,
        recorded_truth: Option<&PlantTruth>,
    ) -> anyhow::Result<(SensorFrame, PlantTruth)> {
        let seq = rec.sensor_seq;
        while self.windows_begun <= seq {
            self.decide(Some(seq), false)?;
            self.begin_window();
        }
        let at = rec.sensor_sample_ns.saturating_sub(self.t0);
        let extra = recorded.map_or(0, |f| f.board_flags & board::END_OF_RUN);
        let late_window = recorded.is_some_and(|f| f.read_flags & read::OLD_WINDOW != 0);
        let mut one = [RegisterEntry::default(); 1];
        // A window the link passed: from the plant as it was prepared.
        let source = if let Some(p) = self.prepared.get_mut(&seq) {
            p
        } else if late_window {
            &mut self.before_last
        } else {
            &mut self.plant
        };
        source.fill_window(at, self.step, &mut one, extra, seq);
        let e = one[0];
        let frame = SensorFrame {
            header: msr_shared::wire::Header {
                seq,
                stamp_ns: recorded.map_or(0, |f| f.header.stamp_ns),
            },
            sample_ns: rec.sensor_sample_ns,
            plant_time_ns: at,
            resolver_counts: e.resolver_counts,
            amp_status: [u32::from(e.amp_status[0]), u32::from(e.amp_status[1])],
            board_flags: e.board_flags,
            lvdt_code: e.lvdt_code,
            read_flags: recorded.map_or(0, |f| f.read_flags),
        };
        // Decisions of the windows recorded before this one came before its truth.
        self.decide(Some(seq), true)?;
        // The truth of the read instant, as the plant recorded it: before it took the
        // command computed from this read.
        // A plant that had committed past the read (no command for a while: it commits
        // to a grid instant) recorded the committed instant: it is committed there here
        // too.
        let mut read_plant = rec.read_ns.saturating_sub(self.t0);
        if let Some(t) = recorded_truth {
            let committed = (t.time_s * 1e9).round() as u64;
            if committed > read_plant && committed.is_multiple_of(self.plant.substep_ns()) {
                self.plant.advance_to(committed);
                read_plant = committed;
            }
        }
        let truth = self.plant.truth_at(read_plant, seq);
        Ok((frame, truth))
    }

    /// Command `c` comes to the plant, sent at plant instant `send`, received at
    /// `received_mono` (after the decisions made before it was taken). The link hands the
    /// board what it handed it in the recording, each command at `send_of` it.
    fn take(
        &mut self,
        c: &Command,
        send: u64,
        received_mono: u64,
        send_of: impl Fn(&Command) -> u64,
    ) -> anyhow::Result<()> {
        self.decide(None, true)?;
        // The windows the plant prepared before this command came.
        while let Some(q) = self
            .prepared_after
            .range(self.windows_begun..)
            .next()
            .filter(|(_, a)| **a <= self.arrivals)
            .map(|(q, _)| *q)
        {
            while self.windows_begun <= q {
                self.begin_window();
            }
        }
        // A window whose tap held a register was prepared before this command: from the
        // plant as it is now.
        while let Some(n) = self
            .decisions
            .hold_commands
            .range(self.windows_begun + 1..)
            .next()
            .filter(|(_, c)| **c <= self.commands_taken)
            .map(|(n, _)| *n)
        {
            while self.windows_begun < n {
                self.begin_window();
            }
        }
        self.before_last = self.plant.clone();
        let mut handed = Vec::with_capacity(2);
        self.plant.link().command(c, &mut |x| handed.push(x));
        let mut until = send;
        for x in &handed {
            let at = send_of(x);
            until = until.max(at);
            self.plant.receive_at(x, at, received_mono);
        }
        self.plant.advance_to(until);
        self.arrivals += 1;
        self.commands_taken = self.plant.faults().commands_seen();
        Ok(())
    }
}

/// The first difference of each topic of one cycle, in the order they are found.
type CycleDiffs = Vec<(&'static str, FieldDiff)>;

/// Re-simulates `run` closed loop with `scenario` (the recorded one, or a what-if).
/// `recorded` is the scenario the run was made with (its plant and devices are what the
/// registers are compared against).
pub fn resimulate(
    run: &RunData,
    scenario: &Scenario,
    apply_tuning: bool,
) -> anyhow::Result<ResimOutcome> {
    let recorded_sc = run
        .scenario
        .as_ref()
        .context("the recording has no scenario metadata")?;
    check(run, recorded_sc)?;
    let t0 = clock_origin(run)?;
    let amp_delay_ns = secs_to_ns(scenario.devices.amp_delay_s);
    let rec_by_seq = Recorded::new(run);
    let mut side = PlantSide::new(run, scenario, t0)?;
    let mut cycles = CycleReplayer::new(run, scenario, apply_tuning);
    let mut frame = SensorFrame::default();
    let mut out = RunData {
        scenario: Some(scenario.clone()),
        metadata: BTreeMap::new(),
        ..Default::default()
    };
    let mut first: Option<Divergence> = None;
    let mut differing = 0u64;
    let mut truths_compared = 0u64;

    for (i, rec) in run.controller.iter().enumerate() {
        let plant_time_s = rec.sensor_sample_ns.saturating_sub(t0) as f64 * 1e-9;
        let mut diffs: CycleDiffs = Vec::new();
        if rec.read_flags as u16 & read::HELD == 0 {
            let seq = rec.sensor_seq;
            let recorded = rec_by_seq.frames.get(&seq).copied();
            let was_read = recorded.is_some_and(|f| f.read_flags & read::UNREAD == 0);
            let recorded_truth = rec_by_seq.truths.get(&seq).copied().filter(|_| was_read);
            let (f, mut truth) = side.read(rec, recorded, recorded_truth)?;
            frame = f;
            if let Some(f) = recorded
                && let Some(d) = first_difference(f, &frame)
            {
                diffs.push((topics::SENSOR, d));
            }
            if let Some(t) = recorded_truth {
                truth.header.stamp_ns = t.header.stamp_ns;
                truths_compared += 1;
                if let Some(d) = first_difference(t, &truth) {
                    diffs.push((topics::PLANT, d));
                }
            }
            out.sensor.push(frame);
            out.plant.push(truth);
        }

        let (mut c, t) = cycles.cycle(i, rec, &frame)?;
        c.read_ns = rec.read_ns;
        c.header.stamp_ns = rec.command_sent_ns;
        if let Some(rc) = rec_by_seq.commands.get(&c.header.seq)
            && let Some(d) = first_difference(*rc, &c)
        {
            diffs.push((topics::COMMAND, d));
        }
        if let Some(d) = first_difference(rec, &t) {
            diffs.push((topics::CONTROLLER, d));
        }

        // A command goes to the plant at its recorded instant: its send stamp, or later
        // if the recording shows it acted later (a late command, or one the link held).
        let send_of = |x: &Command| {
            let send = x.header.stamp_ns.saturating_sub(t0);
            rec_by_seq.applied.get(&x.header.seq).map_or(send, |a| {
                send.max(a.saturating_sub(t0).saturating_sub(amp_delay_ns))
            })
        };
        let send = rec.command_sent_ns.saturating_sub(t0);
        side.take(&c, send, rec.command_sent_ns, send_of)?;

        if !diffs.is_empty() {
            differing += 1;
            if first.is_none() {
                let (topic, diff) = diffs.swap_remove(0);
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
    Ok(ResimOutcome {
        cycles: run.controller.len() as u64,
        differing_cycles: differing,
        truths_compared,
        first,
        tuning_applied: cycles.tuning_applied,
        replayed: out,
    })
}
