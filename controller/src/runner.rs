//! The controller process loop: real-time on an absolute-deadline timer, or lockstep,
//! driven by the plant's frames. Start-up (ports, RT settings, first frame) may allocate;
//! the loop itself only reads the clock, receives, runs the [`CycleEngine`] and sends.

use crate::cycle::{CycleEngine, StopDetail, Verdict};
use crate::ports::{Ports, WindowReader};
use msr_shared::Scenario;
use msr_shared::clock::{monotonic_ns, secs_to_ns, sleep_until_ns};
use msr_shared::config::TimeMode;
use msr_shared::histogram::{Histogram, Percentiles};
use msr_shared::rt::{self, RtReport};
use msr_shared::services::{ServiceError, ServiceNames};
use msr_shared::wire::{Command, ControllerStatus, ControllerTelemetry, SensorFrame, read};
use serde_json::json;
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
}

/// Runs the controller until the end of the run, a safe stop, or `stop` is set.
pub fn run(opts: &RunOptions, stop: &AtomicBool) -> Result<Outcome, RunError> {
    let sc = &opts.scenario;
    let mode = sc.mode;
    let names = ServiceNames::new(&opts.instance)?;
    let ports = Ports::open(&names, mode)?;
    // Live tuning: a non-RT thread (started before the RT settings, so it keeps
    // SCHED_OTHER and every CPU) serves requests and hands changes over the mailbox.
    let _tuning = start_tuning(&names, mode, &sc.controller, ports.tuning.clone());
    let (report, mut rt_guard) = if opts.realtime_settings {
        rt::apply(&sc.rt.controller, mode == TimeMode::Realtime)
    } else {
        rt::skip(mode == TimeMode::Realtime)
    };
    rt::prefault_stack::<{ 256 * 1024 }>();
    let period_ns = secs_to_ns(sc.timing.control_period_s);
    ports.event("start", start_fields(sc, &opts.instance));
    ports.event("rt", report.to_json());

    let mut engine = CycleEngine::new(&sc.controller, sc.timing.control_period_s);
    if let Some(n) = opts.max_cycles {
        engine.end_after(n);
    }
    let mut frame = SensorFrame::default();
    let mut hist = Hists::new();
    let mut reader = WindowReader::new();

    // Start-up: wait for the first frame (allocation-free from here on).
    let t0 = monotonic_ns();
    let limit = t0 + opts.startup_timeout.as_nanos() as u64;
    loop {
        let got = match mode {
            TimeMode::Lockstep => ports.newest_frame(&mut frame) > 0,
            TimeMode::Realtime => reader.read(&ports, &mut frame).is_some(),
        };
        if got {
            if mode == TimeMode::Realtime && latched(&frame) {
                // A standing plant whose last controller died (watchdog) or faulted: clear
                // the latches as a controller clears a real board's, then start; the
                // cycles' commands are numbered after the clears.
                let sent = clear_faults(&ports, &mut reader, &mut frame, limit, stop);
                engine.number_commands_from(sent);
            }
            reader.forget_last_read();
            break;
        }
        if stop.load(Ordering::Relaxed) {
            return Ok(finish(
                &ports,
                &engine,
                ControllerStatus::Interrupted,
                &frame,
                report,
                &hist,
            ));
        }
        if monotonic_ns() > limit {
            return Err(RunError::PlantNeverAppeared {
                instance: opts.instance.clone(),
                timeout_s: opts.startup_timeout.as_secs_f64(),
            });
        }
        std::thread::sleep(Duration::from_micros(200));
    }

    let mut lp = LoopState::new(&ports, &mut engine, &mut hist);
    let status = match mode {
        TimeMode::Realtime => realtime_loop(&mut lp, &mut reader, &mut frame, period_ns, stop),
        TimeMode::Lockstep => {
            let timeout_ns = secs_to_ns(sc.controller.safety.lockstep_timeout_s);
            lockstep_loop(&mut lp, &mut frame, timeout_ns, stop)
        }
    };
    // Off the real-time settings before the exit work and the teardown (see RtGuard).
    rt_guard.leave();
    Ok(finish(&ports, &engine, status, &frame, report, &hist))
}

/// A command number `seq` with zero torque and the amplifiers disabled, answering
/// `frame`, with `flags` (`CLEAR_FAULT`, `FINAL`), stamped now.
fn idle_command(seq: u64, frame: &SensorFrame, flags: u32) -> Command {
    let now = monotonic_ns();
    Command {
        header: msr_shared::wire::Header { seq, stamp_ns: now },
        sensor_seq: frame.header.seq,
        sensor_sample_ns: frame.sample_ns,
        read_ns: now,
        torque: [0.0; 2],
        enable: 0,
        flags,
    }
}

/// True if an amplifier of `frame` has its fault latch set.
fn latched(frame: &SensorFrame) -> bool {
    frame
        .amp_status
        .iter()
        .any(|s| s & msr_shared::wire::amp::FAULT != 0)
}

/// Start-up against a plant whose amplifiers are latched in fault (the previous controller
/// of a standing plant daemon died and its watchdog tripped, or an amplifier tripped):
/// sends `CLEAR_FAULT` with the amplifiers disabled and zero torque, as a controller does
/// on a real board before it enables, until a window shows the latches clear, `limit`
/// (CLOCK_MONOTONIC) passes or a signal comes. Publishes a `clear-fault` event. If the
/// latches stay, the first cycles see them and the run stops with `amplifier-fault`.
/// The commands are numbered 0, 1, ...; returns how many were sent (the number of the
/// first cycle's command: a plant, a recording or an analysis that keys commands by
/// number never takes a clear for the first real command).
fn clear_faults(
    ports: &Ports,
    reader: &mut WindowReader,
    frame: &mut SensorFrame,
    limit: u64,
    stop: &AtomicBool,
) -> u64 {
    let before = frame.amp_status;
    let mut sent = 0u64;
    while latched(frame) && monotonic_ns() < limit && !stop.load(Ordering::Relaxed) {
        ports.send_command(&idle_command(
            sent,
            frame,
            msr_shared::wire::cmd::CLEAR_FAULT,
        ));
        sent += 1;
        std::thread::sleep(Duration::from_millis(2));
        reader.forget_last_read();
        let _ = reader.read(ports, frame);
    }
    ports.event(
        "clear-fault",
        json!({"amp_status_before": before, "amp_status_after": frame.amp_status,
               "commands": sent, "cleared": !latched(frame)}),
    );
    sent
}

/// What the loop measures over the run, filled by [`LoopState::cycle`] (preallocated histograms:
/// recording never allocates).
#[derive(Debug)]
pub struct Hists {
    wake: Histogram,
    compute: Histogram,
    age: Histogram,
    telemetry_send: Histogram,
    late_reads: u64,
    old_window_reads: u64,
    /// Commands and telemetry iceoryx2 refused to send.
    send_errors: u64,
}

impl Hists {
    /// Empty histograms and counters.
    pub fn new() -> Self {
        Self {
            wake: Histogram::new(),
            compute: Histogram::new(),
            age: Histogram::new(),
            telemetry_send: Histogram::new(),
            late_reads: 0,
            old_window_reads: 0,
            send_errors: 0,
        }
    }

    /// Commands and telemetry iceoryx2 refused to send so far.
    pub fn send_errors(&self) -> u64 {
        self.send_errors
    }
}

impl Default for Hists {
    fn default() -> Self {
        Self::new()
    }
}

/// What the loop's cycles work on and keep between them: the ports, the engine, the
/// command and telemetry filled in place, and the run's histograms.
#[derive(Debug)]
pub struct LoopState<'a> {
    /// The process's ports.
    pub ports: &'a Ports,
    /// The cycle engine.
    pub engine: &'a mut CycleEngine,
    /// The command, filled and sent every cycle.
    pub command: Command,
    /// The telemetry record, filled and sent every cycle.
    pub telemetry: ControllerTelemetry,
    /// What the loop measures.
    pub hist: &'a mut Hists,
}

/// The instants of one cycle, CLOCK_MONOTONIC ns.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub struct Instants {
    /// When the frame was read.
    pub read_ns: u64,
    /// The cycle's deadline (0 in lockstep, which has none).
    pub deadline_ns: u64,
    /// Wake time minus deadline (0 in lockstep).
    pub lateness_ns: i64,
}

impl<'a> LoopState<'a> {
    /// The state of a loop on `ports` running `engine`, measuring into `hist`.
    pub fn new(ports: &'a Ports, engine: &'a mut CycleEngine, hist: &'a mut Hists) -> Self {
        Self {
            ports,
            engine,
            command: Command::default(),
            telemetry: ControllerTelemetry::default(),
            hist,
        }
    }

    /// One cycle's work once the frame is in `frame`: the live-tuning mailbox, the
    /// engine, the command and telemetry sent, their stamps and the histograms. Both loops
    /// run it; `controller/tests/no_alloc.rs` counts its allocations.
    #[inline]
    pub fn cycle(&mut self, frame: &SensorFrame, at: Instants) -> Verdict {
        let Instants {
            read_ns,
            deadline_ns,
            lateness_ns,
        } = at;
        let (ports, c, t, hist) = (
            self.ports,
            &mut self.command,
            &mut self.telemetry,
            &mut *self.hist,
        );
        ports.tuning.apply_pending(self.engine);
        crate::overrun::inject();
        let verdict = self.engine.run(frame, c, t);
        c.read_ns = read_ns;
        c.header.stamp_ns = monotonic_ns();
        if !ports.send_command(c) {
            hist.send_errors += 1;
        }
        let done = monotonic_ns();
        t.command_sent_ns = c.header.stamp_ns;
        let age = read_ns as i64 - frame.sample_ns as i64;
        t.read_ns = read_ns;
        t.deadline_ns = deadline_ns;
        t.wake_lateness_ns = lateness_ns;
        t.compute_ns = done - read_ns;
        t.sample_age_ns = age;
        t.header.stamp_ns = done;
        if !ports.send_telemetry(t) {
            hist.send_errors += 1;
        }
        hist.telemetry_send.record(monotonic_ns() - done);
        hist.wake.record_signed(lateness_ns);
        hist.compute.record(done - read_ns);
        hist.age.record_signed(age);
        verdict
    }
}

/// The realtime loop: at each deadline, read the registers of the wake instant from the
/// plant's window (as a board register read would), run the cycle, send.
fn realtime_loop(
    lp: &mut LoopState,
    reader: &mut WindowReader,
    frame: &mut SensorFrame,
    period_ns: u64,
    stop: &AtomicBool,
) -> ControllerStatus {
    let ports = lp.ports;
    let first = monotonic_ns() + period_ns;
    let mut deadline = first;
    loop {
        sleep_until_ns(deadline);
        let wake = monotonic_ns();
        if stop.load(Ordering::Relaxed) {
            return ControllerStatus::Interrupted;
        }
        let read_ns = reader.read(ports, frame).unwrap_or(wake);
        if frame.read_flags & read::OLD_WINDOW != 0 {
            lp.hist.old_window_reads += 1;
        } else if frame.read_flags & (read::LATE | read::EARLY) != 0 {
            lp.hist.late_reads += 1;
        }
        // The controller's own tick: backward differences are over ticks × T.
        lp.engine.set_tick((deadline - first) / period_ns, read_ns);
        let mut verdict = lp.cycle(
            frame,
            Instants {
                read_ns,
                deadline_ns: deadline,
                lateness_ns: wake as i64 - deadline as i64,
            },
        );
        let end = monotonic_ns();
        deadline += period_ns;
        if end > deadline {
            // Overran into the next period: count it, skip the deadlines already missed.
            if verdict == Verdict::Continue {
                verdict = lp.engine.note_overrun();
            }
            while deadline <= end {
                deadline += period_ns;
            }
        }
        if let Verdict::Stop(s) = verdict {
            return refine_stale(ports, s);
        }
    }
}

fn lockstep_loop(
    lp: &mut LoopState,
    frame: &mut SensorFrame,
    timeout_ns: u64,
    stop: &AtomicBool,
) -> ControllerStatus {
    let ports = lp.ports;
    // The first frame is already in `frame`.
    loop {
        let at = Instants {
            read_ns: monotonic_ns(),
            deadline_ns: 0,
            lateness_ns: 0,
        };
        if let Verdict::Stop(s) = lp.cycle(frame, at) {
            return s;
        }
        // Wait for the next frame: spin briefly while the plant answers within the spin (it
        // answers in microseconds when it runs), then block until the plant's wake-up (see
        // msr_shared::wake), so that a slow peer does not burn a core and a preempted one
        // gets it back at once.
        let last = frame.header.seq;
        let start = monotonic_ns();
        loop {
            if ports.newest_frame(frame) > 0 && frame.header.seq != last {
                ports.frame_answered();
                break;
            }
            if stop.load(Ordering::Relaxed) {
                return ControllerStatus::Interrupted;
            }
            let waited = monotonic_ns() - start;
            if waited > timeout_ns {
                return refine_stale(ports, ControllerStatus::StaleSensor);
            }
            ports.pause_for_frame(waited, timeout_ns);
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

/// A stale sensor whose publisher has gone is a vanished plant.
fn refine_stale(ports: &Ports, s: ControllerStatus) -> ControllerStatus {
    if s == ControllerStatus::StaleSensor {
        ports.cleanup_dead_nodes();
        if ports.sensor_publishers() == 0 {
            return ControllerStatus::PlantGone;
        }
    }
    s
}

/// Sends the safe-stop command (zero torque, disabled, FINAL) and the last telemetry,
/// publishes the stop event and returns the outcome.
fn finish(
    ports: &Ports,
    engine: &CycleEngine,
    status: ControllerStatus,
    frame: &SensorFrame,
    rt: RtReport,
    hist: &Hists,
) -> Outcome {
    // The engine already sent a FINAL command for the stops it decided; this one covers
    // interrupts and timeouts, and repeats the safe stop (same zero torque) otherwise.
    ports.send_command(&idle_command(
        engine.next_command_seq(),
        frame,
        msr_shared::wire::cmd::FINAL,
    ));
    let detail = engine.stop_detail();
    ports.event(
        "stop",
        json!({"status": status.name(), "safe_stop": status.is_safe_stop(), "detail": detail_text(status, detail),
               "cycles": engine.cycles(), "overruns": engine.overruns(),
               "late_reads": hist.late_reads, "old_window_reads": hist.old_window_reads,
               "send_errors": hist.send_errors,
               "telemetry_send_p999_ns": hist.telemetry_send.percentiles().p999,
               "telemetry_send_max_ns": hist.telemetry_send.percentiles().max}),
    );
    Outcome {
        status,
        detail,
        cycles: engine.cycles(),
        overruns: engine.overruns(),
        rt,
        wake_lateness: hist.wake.percentiles(),
        compute: hist.compute.percentiles(),
        sample_age: hist.age.percentiles(),
        telemetry_send: hist.telemetry_send.percentiles(),
        late_reads: hist.late_reads,
        old_window_reads: hist.old_window_reads,
        send_errors: hist.send_errors,
    }
}

/// The fields of the controller's start event. The RT settings obtained go in an event
/// of their own (`rt`), so that each fits its 480-byte record whatever the strings.
fn start_fields(sc: &Scenario, instance: &str) -> serde_json::Value {
    json!({"mode": sc.mode.name(), "law": sc.controller.law.name(), "rate_hz": sc.timing.control_rate_hz(),
           "instance": instance})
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
