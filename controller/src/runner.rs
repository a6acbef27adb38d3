//! The controller process loop: real-time on an absolute-deadline timer, or lockstep,
//! driven by the plant's frames, on the client library's I/O path ([`msr_client`]: the
//! one implementation of the controller's side of the contract). Start-up (ports, RT
//! settings, first frame) may allocate; the loop itself only reads the clock, receives,
//! runs the [`CycleEngine`] and sends.

use crate::cycle::{CycleEngine, StopDetail, Verdict};
use msr_client::{Client, ClientError, Read, Settings, Start};
use msr_shared::Scenario;
use msr_shared::clock::monotonic_ns;
use msr_shared::config::TimeMode;
use msr_shared::histogram::{Histogram, Percentiles};
use msr_shared::page_faults::{PageFaultHook, PageFaults};
use msr_shared::rt::{self, RtReport};
use msr_shared::services::{ServiceError, ServiceNames};
use msr_shared::wire::{Command, ControllerStatus, ControllerTelemetry};
use serde_json::json;
use std::sync::Arc;
use std::sync::atomic::{AtomicBool, Ordering};
use std::time::Duration;

/// How to run.
#[derive(Debug, Clone)]
pub struct RunOptions {
    /// The resolved scenario (mode, timing, controller, RT settings).
    pub scenario: Scenario,
    /// Bench instance name.
    pub instance: String,
    /// Apply the scenario's RT settings (SCHED_FIFO, mlockall, affinity, DMA latency).
    pub realtime_settings: bool,
    /// How long to wait for the plant's first frame.
    pub startup_timeout: Duration,
    /// End the run after this many cycles (`--duration`; `None`: at the plant's
    /// END_OF_RUN frame).
    pub max_cycles: Option<u64>,
}

/// Errors that end the process before or outside the control loop.
#[derive(Debug, thiserror::Error)]
pub enum RunError {
    /// The bench instance or an iceoryx2 service could not be opened.
    #[error(transparent)]
    Service(#[from] ServiceError),
    /// The client library refused a setting.
    #[error(transparent)]
    Client(ClientError),
    /// No sensor frame arrived in time.
    #[error(
        "no sensor frame from the plant on instance {instance:?} within {} s: is plant-daemon running with the same --instance and --mode?", msr_shared::clock::secs_text(*.timeout_s)
    )]
    PlantNeverAppeared {
        /// Instance.
        instance: String,
        /// Timeout, s.
        timeout_s: f64,
    },
}

impl From<ClientError> for RunError {
    fn from(e: ClientError) -> Self {
        match e {
            ClientError::Service(e) => Self::Service(e),
            ClientError::PlantNeverAppeared {
                instance,
                timeout_s,
            } => Self::PlantNeverAppeared {
                instance,
                timeout_s,
            },
            e => Self::Client(e),
        }
    }
}

/// What the run ended with.
#[derive(Debug, Clone)]
pub struct Outcome {
    /// Final status.
    pub status: ControllerStatus,
    /// Detail of a safe stop.
    pub detail: StopDetail,
    /// Cycles run.
    pub cycles: u64,
    /// Deadline overruns.
    pub overruns: u64,
    /// What the process got.
    pub rt: RtReport,
    /// Wake lateness, ns.
    pub wake_lateness: Percentiles,
    /// Compute time (read → command sent), ns.
    pub compute: Percentiles,
    /// Sample age at read, ns.
    pub sample_age: Percentiles,
    /// The telemetry send after the command (outside `compute`), ns: where iceoryx2
    /// connects a viewer's new subscriber.
    pub telemetry_send: Percentiles,
    /// Realtime reads past the end of the plant's window (an old sample).
    pub late_reads: u64,
    /// Realtime reads of a window read before (the plant had not prepared the next one:
    /// held as a stale frame).
    pub old_window_reads: u64,
    /// Commands and telemetry records iceoryx2 refused to send.
    pub send_errors: u64,
    /// Page faults of the loop's thread from the plant's first frame to the end of the
    /// loop (`None` if the loop never ran).
    pub page_faults: Option<PageFaults>,
}

/// Runs the controller until the end of the run, a safe stop, or `stop` is set.
pub fn run(opts: &RunOptions, stop: &AtomicBool) -> Result<Outcome, RunError> {
    let sc = &opts.scenario;
    let mode = sc.mode;
    let names = ServiceNames::new(&opts.instance)?;
    let mut client = Client::open(Settings::of_scenario(sc, &opts.instance))?;
    let mailbox = Arc::new(crate::tuning::TuningMailbox::new());
    // Live tuning: a non-RT thread (started before the RT settings, so it keeps
    // SCHED_OTHER and every CPU) serves requests and hands changes over the mailbox.
    let _tuning = start_tuning(&names, mode, &sc.controller, mailbox.clone());
    let (report, mut rt_guard) = if opts.realtime_settings {
        rt::apply(&sc.rt.controller, mode == TimeMode::Realtime)
    } else {
        rt::skip(mode == TimeMode::Realtime)
    };
    rt::prefault_stack::<{ 256 * 1024 }>();
    client.event("start", start_fields(sc, &opts.instance));
    client.event("rt", report.to_json());

    let mut engine = CycleEngine::new(&sc.controller, sc.timing.control_period_s);
    if let Some(n) = opts.max_cycles {
        engine.end_after(n);
    }
    let mut hist = Hists::new();

    // Start-up: wait for the first frame (allocation-free from here on). A standing
    // plant whose last controller died (watchdog) or faulted has its latches cleared
    // first, as a controller clears a real board's; the cycles' commands are numbered
    // after the clears.
    match client.wait_for_plant(opts.startup_timeout, stop) {
        Ok(Start::Ready { clears }) => engine.number_commands_from(clears),
        Ok(Start::Interrupted) => {
            return Ok(finish(
                &mut client,
                &engine,
                ControllerStatus::Interrupted,
                report,
                &hist,
            ));
        }
        Err(e) => return Err(e.into()),
    }

    let half_run = opts.max_cycles.unwrap_or(sc.cycles()) / 2;
    let mut lp = LoopState::new(&mut client, &mailbox, &mut engine, &mut hist);
    lp.page_fault_hook = PageFaultHook::from_env(half_run);
    let status = match mode {
        TimeMode::Realtime => realtime_loop(&mut lp, stop),
        TimeMode::Lockstep => lockstep_loop(&mut lp, stop),
    };
    client.end_loop();
    // Off the real-time settings before the exit work and the teardown (see RtGuard).
    rt_guard.leave();
    Ok(finish(&mut client, &engine, status, report, &hist))
}

/// What the loop measures over the run, filled by [`LoopState::cycle`] (preallocated histograms:
/// recording never allocates).
#[derive(Debug)]
pub struct Hists {
    wake: Histogram,
    compute: Histogram,
    age: Histogram,
    telemetry_send: Histogram,
}

impl Hists {
    /// Empty histograms.
    pub fn new() -> Self {
        Self {
            wake: Histogram::new(),
            compute: Histogram::new(),
            age: Histogram::new(),
            telemetry_send: Histogram::new(),
        }
    }
}

impl Default for Hists {
    fn default() -> Self {
        Self::new()
    }
}

/// What the loop's cycles work on and keep between them: the client, the live-tuning
/// mailbox, the engine, the command and telemetry filled in place, and the run's
/// histograms.
#[derive(Debug)]
pub struct LoopState<'a> {
    /// The process's connection to its instance.
    pub client: &'a mut Client,
    /// The live-tuning mailbox the loop checks at every cycle boundary (see
    /// [`crate::tuning`]); the tuning thread holds the other end.
    pub tuning: &'a crate::tuning::TuningMailbox,
    /// The cycle engine.
    pub engine: &'a mut CycleEngine,
    /// The command, filled and sent every cycle.
    pub command: Command,
    /// The telemetry record, filled and sent every cycle.
    pub telemetry: ControllerTelemetry,
    /// What the loop measures.
    pub hist: &'a mut Hists,
    /// The page-fault test hook (off unless `MSR_HIL_TEST_PAGE_FAULTS` asks, see
    /// [`msr_shared::page_faults::TEST_HOOK_ENV`]), fired by cycle number.
    pub page_fault_hook: PageFaultHook,
}

impl<'a> LoopState<'a> {
    /// The state of a loop on `client` running `engine`, its gains changed through
    /// `tuning`, measuring into `hist`.
    pub fn new(
        client: &'a mut Client,
        tuning: &'a crate::tuning::TuningMailbox,
        engine: &'a mut CycleEngine,
        hist: &'a mut Hists,
    ) -> Self {
        Self {
            client,
            tuning,
            engine,
            command: Command::default(),
            telemetry: ControllerTelemetry::default(),
            hist,
            page_fault_hook: PageFaultHook::OFF,
        }
    }

    /// One cycle's work once the client has read its frame: the live-tuning mailbox, the
    /// engine, the command and telemetry sent (stamped by the client), and the
    /// histograms. Both loops run it; `controller/tests/no_alloc.rs` counts its
    /// allocations.
    #[inline]
    pub fn cycle(&mut self) -> Verdict {
        let (client, c, t, hist) = (
            &mut *self.client,
            &mut self.command,
            &mut self.telemetry,
            &mut *self.hist,
        );
        self.tuning.apply_pending(self.engine);
        crate::overrun::inject();
        self.page_fault_hook.tick(self.engine.cycles());
        let verdict = self.engine.run(client.frame(), c, t);
        client.send(c);
        client.send_telemetry(t);
        let sent = monotonic_ns();
        hist.telemetry_send.record(sent - t.header.stamp_ns);
        hist.wake.record_signed(t.wake_lateness_ns);
        hist.compute.record(t.compute_ns);
        hist.age.record_signed(t.sample_age_ns);
        verdict
    }
}

/// The realtime loop: at each deadline, read the registers of the wake instant from the
/// plant's window (as a board register read would), run the cycle, send.
fn realtime_loop(lp: &mut LoopState, stop: &AtomicBool) -> ControllerStatus {
    loop {
        let tick = lp.client.wait_period();
        if stop.load(Ordering::Relaxed) {
            return ControllerStatus::Interrupted;
        }
        lp.client.read(stop);
        // The controller's own tick: backward differences are over ticks × T.
        lp.engine.set_tick(tick.index, lp.client.read_ns());
        let mut verdict = lp.cycle();
        if lp.client.end_cycle(monotonic_ns()) && verdict == Verdict::Continue {
            // Overran into the next period: counted, the deadlines missed skipped.
            verdict = lp.engine.note_overrun();
        }
        if let Verdict::Stop(s) = verdict {
            return lp.client.refine_stale(s);
        }
    }
}

/// The lockstep loop: the first frame, found by the wait for the plant, is the first
/// cycle's; then each cycle waits for the plant's next frame (see [`Client::read`]).
fn lockstep_loop(lp: &mut LoopState, stop: &AtomicBool) -> ControllerStatus {
    loop {
        match lp.client.read(stop) {
            Read::Frame | Read::NoWindow => {}
            Read::Interrupted => return ControllerStatus::Interrupted,
            Read::Timeout => return lp.client.refine_stale(ControllerStatus::StaleSensor),
        }
        if let Verdict::Stop(s) = lp.cycle() {
            return s;
        }
    }
}

/// Starts the live-tuning thread (see [`crate::tuning`]); without it the loop still runs.
fn start_tuning(
    names: &ServiceNames,
    mode: TimeMode,
    cfg: &msr_shared::config::ControllerConfig,
    mailbox: std::sync::Arc<crate::tuning::TuningMailbox>,
) -> Option<crate::tuning::TuningServer> {
    let initial = msr_shared::tuning::TuningState {
        gains: cfg.gains,
        limit: cfg.saturation_nm(),
    };
    let max = cfg.saturation_nm();
    match crate::tuning::TuningServer::spawn(names, mode, cfg.law, initial, max, mailbox) {
        Ok(s) => Some(s),
        Err(e) => {
            eprintln!("controller: live tuning unavailable: cannot start its thread: {e}");
            None
        }
    }
}

/// Sends the safe-stop command (zero torque, disabled, FINAL), publishes the stop event
/// and returns the outcome.
fn finish(
    client: &mut Client,
    engine: &CycleEngine,
    status: ControllerStatus,
    rt: RtReport,
    hist: &Hists,
) -> Outcome {
    // The engine already sent a FINAL command for the stops it decided; this one covers
    // interrupts and timeouts, and repeats the safe stop (same zero torque) otherwise.
    let detail = engine.stop_detail();
    let tsend = hist.telemetry_send.percentiles();
    client.finish(
        status,
        &detail_text(status, detail),
        engine.cycles(),
        engine.overruns(),
        json!({"telemetry_send_p999_ns": tsend.p999, "telemetry_send_max_ns": tsend.max}),
    );
    let n = client.counts();
    Outcome {
        status,
        detail,
        cycles: engine.cycles(),
        overruns: engine.overruns(),
        rt,
        wake_lateness: hist.wake.percentiles(),
        compute: hist.compute.percentiles(),
        sample_age: hist.age.percentiles(),
        telemetry_send: tsend,
        late_reads: n.late_reads,
        old_window_reads: n.old_window_reads,
        send_errors: n.send_errors,
        page_faults: client.page_faults(),
    }
}

/// The fields of the controller's start event. The RT settings obtained go in an event
/// of their own (`rt`), so that each fits its 480-byte record whatever the strings.
fn start_fields(sc: &Scenario, instance: &str) -> serde_json::Value {
    let law = sc.controller.law.info();
    json!({"mode": sc.mode.name(), "law": law.name, "rate_hz": sc.timing.control_rate_hz(),
           "instance": instance, "uses_lvdt": law.uses_lvdt, "adapts": law.adapts})
}

/// A human-readable reason for a final status.
pub fn detail_text(status: ControllerStatus, detail: StopDetail) -> String {
    let what = match status {
        ControllerStatus::Finished => "end of run".to_string(),
        ControllerStatus::StaleSensor => "no new sensor frame".to_string(),
        ControllerStatus::InvalidInput => "a sensor reading failed its sanity check".to_string(),
        ControllerStatus::InvalidOutput => "the computed torque was not finite".to_string(),
        ControllerStatus::PlantGone => "the plant vanished (no sensor publisher)".to_string(),
        ControllerStatus::Overruns => "too many deadline overruns".to_string(),
        ControllerStatus::Interrupted => "interrupted by SIGINT/SIGTERM".to_string(),
        ControllerStatus::AmplifierFault => "the amplifiers latched a fault".to_string(),
        ControllerStatus::SensorMismatch => "the sensors disagree".to_string(),
        s => s.name().to_string(),
    };
    match detail {
        StopDetail::None => what,
        StopDetail::Input(e) => format!("{what}: {e}"),
        StopDetail::Output(t) => format!("{what}: tau = [{}, {}]", t[0], t[1]),
        StopDetail::Amplifier(s) => format!("{what}: status words {:#x}, {:#x}", s[0], s[1]),
        StopDetail::Stale(n) => format!("{what} for {n} cycles"),
        StopDetail::Overruns(n) => format!("{what}: {n}"),
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use msr_shared::events::event;

    #[test]
    fn start_event_fits_its_record_in_the_worst_case() {
        let sc = Scenario::builtin("paper").unwrap();
        let report = RtReport {
            fifo_priority: None,
            fifo_error: Some(rt::LOCKSTEP_FIFO.into()),
            memory_locked: false,
            mlock_error: Some("Cannot allocate memory (os error 12)".into()),
            cpu: None,
            cpu_error: Some("CPU 1023 does not exist (this box has 2)".into()),
            dma_latency_held: false,
            kernel: "6.18.44-fc-v1607-a-rather-long-vendor-suffix".into(),
            preempt_rt: false,
            realtime: false,
            no_rt: false,
        };
        let e = event("controller", "start", start_fields(&sc, &"x".repeat(64)));
        let v: serde_json::Value =
            serde_json::from_str(e.text()).expect("the start event is whole JSON");
        assert_eq!(v["law"], "adaptive");
        let e = event("controller", "rt", report.to_json());
        let v: serde_json::Value =
            serde_json::from_str(e.text()).expect("the rt event is whole JSON");
        assert_eq!(v["cpu_error"], "CPU 1023 does not exist (this box has 2)");
    }
}
