//! [`Client`]: the controller's side of the contract, once. Open the instance's ports,
//! wait for the plant (clearing latched amplifiers in realtime), read the registers at
//! the read instant, send the stamped command and the telemetry, stop with a FINAL
//! command. Start-up and the stop allocate; a cycle (wait, read, send, telemetry) does
//! not, beyond iceoryx2's loan.

use crate::ClientError;
use crate::helpers::{PeriodTimer, Tick};
use crate::ports::Ports;
use crate::reader::WindowReader;
use crate::rules::{Freshness, Seen, frame_stop, latched};
use crate::settings::Settings;
use msr_shared::clock::{monotonic_ns, secs_to_ns};
use msr_shared::config::TimeMode;
use msr_shared::page_faults::{self, LoopFaults, PageFaults};
use msr_shared::services::ServiceNames;
use msr_shared::wire::{
    Command, ControllerStatus, ControllerTelemetry, Header, SensorFrame, cmd, read,
};
use serde_json::json;
use std::sync::atomic::{AtomicBool, Ordering};
use std::time::Duration;

/// How the wait for the plant ended ([`Client::wait_for_plant`]).
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum Start {
    /// The plant is there; `clears` CLEAR_FAULT commands went out first (realtime, a
    /// standing plant whose amplifiers were latched).
    Ready {
        /// CLEAR_FAULT commands sent (numbered 0, 1, ...; the cycles' commands follow).
        clears: u64,
    },
    /// A signal (or the caller's stop flag) came first.
    Interrupted,
}

/// What one read gave ([`Client::read`]).
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum Read {
    /// A frame: new, or (realtime) the previous one held, its read flags saying why
    /// ([`read::HELD`], [`read::OLD_WINDOW`], [`read::LATE`]).
    Frame,
    /// Realtime: no window has come yet; the frame is unchanged.
    NoWindow,
    /// Lockstep: no new frame within `controller.safety.lockstep_timeout_s`.
    Timeout,
    /// Lockstep: the stop flag was set during the wait.
    Interrupted,
}

/// What a cycle's read means under the contract's rules ([`Client::read_checked`]).
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum Checked {
    /// A new frame: compute and send.
    Fresh,
    /// No new frame (a held read): send the last command again, or nothing new.
    Held,
    /// Stop: the frame, the plant or a signal says so; send the FINAL command
    /// ([`Client::finish`]) with this status.
    Stop(ControllerStatus),
}

/// What the client counted over the run.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Default)]
pub struct Counts {
    /// Realtime reads past the end of the plant's window.
    pub late_reads: u64,
    /// Realtime reads of a window read before.
    pub old_window_reads: u64,
    /// Commands and telemetry records iceoryx2 refused.
    pub send_errors: u64,
    /// Commands sent (CLEAR_FAULTs, cycles and the FINAL one).
    pub commands: u64,
    /// Telemetry records sent (one per cycle).
    pub telemetry: u64,
    /// Deadline overruns of the period timer.
    pub overruns: u64,
}

/// One controller's connection to its bench instance.
pub struct Client {
    ports: Ports,
    reader: WindowReader,
    settings: Settings,
    frame: SensorFrame,
    read_ns: u64,
    /// Lockstep: the frame the wait for the plant found is the first cycle's.
    first_pending: bool,
    last_command_ns: u64,
    tick: Option<Tick>,
    timer: Option<PeriodTimer>,
    cycle_open: bool,
    freshness: Freshness,
    counts: Counts,
    /// A frame was read since the last command: a stop decided on it gets a stop cycle.
    unanswered: bool,
    finished: bool,
    /// The page faults of the loop's thread, from the plant's first frame on.
    loop_faults: LoopFaults,
}

impl core::fmt::Debug for Client {
    fn fmt(&self, f: &mut core::fmt::Formatter<'_>) -> core::fmt::Result {
        f.debug_struct("Client")
            .field("settings", &self.settings.instance)
            .field("mode", &self.settings.mode)
            .field("counts", &self.counts)
            .finish()
    }
}

impl Client {
    /// Opens the ports of `settings.instance` for `settings.mode`.
    pub fn open(settings: Settings) -> Result<Self, ClientError> {
        let names = ServiceNames::new(&settings.instance)?;
        let ports = Ports::open(&names, settings.mode)?;
        Ok(Self {
            ports,
            reader: WindowReader::new(),
            freshness: Freshness::new(settings.stale_cycles),
            settings,
            frame: SensorFrame::default(),
            read_ns: 0,
            first_pending: false,
            last_command_ns: 0,
            tick: None,
            timer: None,
            cycle_open: false,
            counts: Counts::default(),
            unanswered: false,
            finished: false,
            loop_faults: LoopFaults::default(),
        })
    }

    /// The settings the client runs with.
    pub fn settings(&self) -> &Settings {
        &self.settings
    }

    /// The time mode.
    pub fn mode(&self) -> TimeMode {
        self.settings.mode
    }

    /// The ports (for the plant's publisher count and the iceoryx2 node).
    pub fn ports(&self) -> &Ports {
        &self.ports
    }

    /// The frame of the last read.
    #[inline]
    pub fn frame(&self) -> &SensorFrame {
        &self.frame
    }

    /// The instant of the last read, CLOCK_MONOTONIC ns.
    #[inline]
    pub fn read_ns(&self) -> u64 {
        self.read_ns
    }

    /// The tick of the last [`Self::wait_period`] (realtime), if any.
    #[inline]
    pub fn tick(&self) -> Option<Tick> {
        self.tick
    }

    /// What the client counted so far.
    pub fn counts(&self) -> Counts {
        let mut c = self.counts;
        c.overruns = self.timer.map_or(0, |t| t.overruns());
        c
    }

    /// The number the next command will carry.
    pub fn next_command_seq(&self) -> u64 {
        self.counts.commands
    }

    /// Publishes a JSON event from `controller` (start-up and the stop only: it
    /// allocates).
    pub fn event(&self, kind: &str, fields: serde_json::Value) {
        self.ports.event(kind, fields);
    }

    /// Waits up to `timeout` for the plant's first frame (lockstep) or register window
    /// (realtime). In realtime a plant whose amplifiers are latched in fault (a standing
    /// plant whose last controller died and whose watchdog tripped) gets CLEAR_FAULT
    /// commands first, as a controller clears a real board's latches before it enables
    /// ([`Self::clear_faults`]). Checks `stop` (and the signal flag) between tries.
    pub fn wait_for_plant(
        &mut self,
        timeout: Duration,
        stop: &AtomicBool,
    ) -> Result<Start, ClientError> {
        let limit = monotonic_ns() + timeout.as_nanos() as u64;
        loop {
            let got = match self.settings.mode {
                TimeMode::Lockstep => self.ports.newest_frame(&mut self.frame) > 0,
                TimeMode::Realtime => self.reader.read(&self.ports, &mut self.frame).is_some(),
            };
            if got {
                let mut clears = 0;
                if self.settings.mode == TimeMode::Realtime && latched(&self.frame) {
                    clears = self.clear_faults(limit, stop);
                }
                self.reader.forget_last_read();
                self.first_pending = self.settings.mode == TimeMode::Lockstep;
                // Start-up is over: the loop's page faults count from here.
                self.loop_faults.start();
                return Ok(Start::Ready { clears });
            }
            if stopped(stop) {
                return Ok(Start::Interrupted);
            }
            if monotonic_ns() > limit {
                return Err(ClientError::PlantNeverAppeared {
                    instance: self.settings.instance.clone(),
                    timeout_s: timeout.as_secs_f64(),
                });
            }
            std::thread::sleep(Duration::from_micros(200));
        }
    }

    /// Start-up against a plant whose amplifiers are latched in fault: sends `CLEAR_FAULT`
    /// with the amplifiers disabled and zero torque until a window shows the latches
    /// clear, `limit_ns` (CLOCK_MONOTONIC) passes or `stop` is set. Publishes a
    /// `clear-fault` event. Returns how many commands it sent (numbered from the next
    /// command number on, so a recording never takes a clear for a cycle's command).
    pub fn clear_faults(&mut self, limit_ns: u64, stop: &AtomicBool) -> u64 {
        let before = self.frame.amp_status;
        let mut sent = 0u64;
        while latched(&self.frame) && monotonic_ns() < limit_ns && !stopped(stop) {
            self.send_idle(cmd::CLEAR_FAULT);
            sent += 1;
            std::thread::sleep(Duration::from_millis(2));
            self.reader.forget_last_read();
            let _ = self.reader.read(&self.ports, &mut self.frame);
        }
        self.ports.event(
            "clear-fault",
            json!({"amp_status_before": before, "amp_status_after": self.frame.amp_status,
                   "commands": sent, "cleared": !latched(&self.frame)}),
        );
        sent
    }

    /// Realtime: ends the previous cycle (if [`Self::end_cycle`] did not) and sleeps to
    /// the next absolute deadline of the period timer, started at the first call (its
    /// first deadline one period on). Lockstep: returns at once (the plant paces the
    /// loop; the tick has no deadline).
    #[inline]
    pub fn wait_period(&mut self) -> Tick {
        if self.settings.mode == TimeMode::Lockstep {
            return Tick {
                index: self.counts.telemetry,
                deadline_ns: 0,
                wake_ns: monotonic_ns(),
            };
        }
        if self.cycle_open {
            self.end_cycle(monotonic_ns());
        }
        let period_ns = secs_to_ns(self.settings.period_s);
        let timer = self
            .timer
            .get_or_insert_with(|| PeriodTimer::start(period_ns));
        let tick = timer.wait();
        self.tick = Some(tick);
        self.cycle_open = true;
        tick
    }

    /// Realtime: ends the cycle of the last [`Self::wait_period`] at `end_ns`; true if it
    /// overran into the next period (counted; the deadlines missed are skipped).
    #[inline]
    pub fn end_cycle(&mut self, end_ns: u64) -> bool {
        self.cycle_open = false;
        self.timer.as_mut().is_some_and(|t| t.end_cycle(end_ns))
    }

    /// Reads the registers. Lockstep: the first frame (found by the wait for the plant)
    /// or the next new one, waiting for it: a short spin, then blocked on the plant's
    /// wake-up, up to `controller.safety.lockstep_timeout_s`, checking `stop`. Realtime:
    /// the entry of this instant from the newest window ([`WindowReader::read`]: held
    /// reads keep the previous frame with the flag that says why), never waiting.
    #[inline]
    pub fn read(&mut self, stop: &AtomicBool) -> Read {
        match self.settings.mode {
            TimeMode::Lockstep => {
                if !self.first_pending {
                    let last = self.frame.header.seq;
                    let timeout_ns = secs_to_ns(self.settings.lockstep_timeout_s);
                    let start = monotonic_ns();
                    loop {
                        if self.ports.newest_frame(&mut self.frame) > 0
                            && self.frame.header.seq != last
                        {
                            self.ports.frame_answered();
                            break;
                        }
                        if stopped(stop) {
                            return Read::Interrupted;
                        }
                        let waited = monotonic_ns() - start;
                        if waited > timeout_ns {
                            return Read::Timeout;
                        }
                        self.ports.pause_for_frame(waited, timeout_ns);
                    }
                }
                self.first_pending = false;
                self.read_ns = monotonic_ns();
                Read::Frame
            }
            TimeMode::Realtime => match self.reader.read(&self.ports, &mut self.frame) {
                Some(at) => {
                    self.read_ns = at;
                    let f = self.frame.read_flags;
                    if f & read::OLD_WINDOW != 0 {
                        self.counts.old_window_reads += 1;
                    } else if f & (read::LATE | read::EARLY) != 0 {
                        self.counts.late_reads += 1;
                    }
                    Read::Frame
                }
                None => {
                    self.read_ns = self.tick.map_or_else(monotonic_ns, |t| t.wake_ns);
                    Read::NoWindow
                }
            },
        }
    }

    /// [`Self::read`] with the contract's rules applied, for a controller that does not
    /// keep them itself: a new frame is [`Checked::Fresh`] unless it ends the run (end of
    /// run, an amplifier fault after the first command); the same frame again is
    /// [`Checked::Held`] up to `controller.safety.stale_cycles` in a row, then a stale
    /// sensor; a stale sensor whose plant has gone is [`ControllerStatus::PlantGone`].
    #[inline]
    pub fn read_checked(&mut self, stop: &AtomicBool) -> Checked {
        if stopped(stop) {
            return Checked::Stop(ControllerStatus::Interrupted);
        }
        let r = self.read(stop);
        self.unanswered = r == Read::Frame;
        let seen = match r {
            Read::Interrupted => return Checked::Stop(ControllerStatus::Interrupted),
            Read::Timeout => Seen::Stale(self.settings.stale_cycles),
            Read::NoWindow => self.freshness.observe(u64::MAX),
            Read::Frame => self.freshness.observe(self.frame.header.seq),
        };
        match seen {
            Seen::Fresh => match frame_stop(&self.frame, self.counts.commands > 0) {
                Some(s) => Checked::Stop(s),
                None => Checked::Fresh,
            },
            Seen::Held(_) => Checked::Held,
            Seen::Stale(_) => Checked::Stop(self.refine_stale(ControllerStatus::StaleSensor)),
        }
    }

    /// A stale sensor whose publisher has gone is a vanished plant.
    pub fn refine_stale(&self, s: ControllerStatus) -> ControllerStatus {
        if s == ControllerStatus::StaleSensor && self.plant_gone() {
            return ControllerStatus::PlantGone;
        }
        s
    }

    /// True if the plant has gone: no live publisher on the sensor service (after the
    /// records of dead nodes, a SIGKILLed plant's, are cleaned up).
    pub fn plant_gone(&self) -> bool {
        self.ports.cleanup_dead_nodes();
        self.ports.sensor_publishers() == 0
    }

    /// Sends `c` as this cycle's command: numbered (commands count from 0, CLEAR_FAULTs
    /// included), answering the last read frame (`sensor_seq`, `sensor_sample_ns`), with
    /// the read instant and the send stamp (CLOCK_MONOTONIC, taken just before the send);
    /// in lockstep it then wakes the plant. The torque, `enable` and `flags` are the
    /// caller's. Returns false if iceoryx2 refused the send (counted).
    #[inline]
    pub fn send(&mut self, c: &mut Command) -> bool {
        self.unanswered = false;
        c.header.seq = self.counts.commands;
        c.sensor_seq = self.frame.header.seq;
        c.sensor_sample_ns = self.frame.sample_ns;
        c.read_ns = self.read_ns;
        c.header.stamp_ns = monotonic_ns();
        self.put(c)
    }

    fn put(&mut self, c: &Command) -> bool {
        let ok = self.ports.send_command(c);
        self.counts.commands += 1;
        self.last_command_ns = c.header.stamp_ns;
        if !ok {
            self.counts.send_errors += 1;
        }
        ok
    }

    /// Sends a command with zero torque and the amplifiers disabled, with `flags`
    /// (`CLEAR_FAULT`, `FINAL`), answering the last frame, read and stamped now.
    pub fn send_idle(&mut self, flags: u32) -> bool {
        let now = monotonic_ns();
        let c = Command {
            header: Header {
                seq: self.counts.commands,
                stamp_ns: now,
            },
            sensor_seq: self.frame.header.seq,
            sensor_sample_ns: self.frame.sample_ns,
            read_ns: now,
            torque: [0.0; 2],
            enable: 0,
            flags,
        };
        self.put(&c)
    }

    /// Sends `t` as this cycle's telemetry, after the command: numbered by cycle, with the
    /// frame it answers, the read flags and the cycle's instants filled in (read, deadline
    /// and wake lateness in realtime, the command's send stamp, compute time = now − read,
    /// sample age = read − sample). The rest is the caller's. Returns false if iceoryx2
    /// refused (counted).
    #[inline]
    pub fn send_telemetry(&mut self, t: &mut ControllerTelemetry) -> bool {
        let done = monotonic_ns();
        t.header.seq = self.counts.telemetry;
        t.sensor_seq = self.frame.header.seq;
        t.sensor_sample_ns = self.frame.sample_ns;
        t.read_flags = u32::from(self.frame.read_flags);
        t.command_sent_ns = self.last_command_ns;
        t.read_ns = self.read_ns;
        let (deadline, lateness) = match (self.settings.mode, self.tick) {
            (TimeMode::Realtime, Some(k)) => (k.deadline_ns, k.lateness_ns()),
            _ => (0, 0),
        };
        t.deadline_ns = deadline;
        t.wake_lateness_ns = lateness;
        t.compute_ns = done - self.read_ns;
        t.sample_age_ns = self.read_ns as i64 - self.frame.sample_ns as i64;
        t.header.stamp_ns = done;
        self.counts.telemetry += 1;
        let ok = self.ports.send_telemetry(t);
        if !ok {
            self.counts.send_errors += 1;
        }
        ok
    }

    /// The cycle of a stop decided on a frame read ([`Self::read_checked`] gave a stop
    /// after reading one): answers it as our controller's cycle engine answers the frame it
    /// stops on, with a FINAL command (zero torque, amplifiers disabled) and the telemetry
    /// record `t` with `status` and no torque applied. Nothing when no frame was read
    /// since the last command (a signal, a lockstep timeout). Then [`Self::finish`].
    pub fn stop_cycle(&mut self, status: ControllerStatus, t: &mut ControllerTelemetry) {
        if !self.unanswered || self.finished {
            return;
        }
        let mut c = Command {
            flags: cmd::FINAL,
            ..Command::default()
        };
        self.send(&mut c);
        t.status = status as u32;
        t.tau_applied = [0.0; 2];
        self.send_telemetry(t);
    }

    /// The stop: sends the FINAL command (zero torque, amplifiers disabled) and publishes
    /// the `stop` event with `status`, `detail` and the counts, plus the caller's
    /// `extra` fields. The FINAL command goes out however the run ended (a controller
    /// that already sent one repeats the same safe stop). Idempotent: a second call sends
    /// nothing.
    pub fn finish(
        &mut self,
        status: ControllerStatus,
        detail: &str,
        cycles: u64,
        overruns: u64,
        extra: serde_json::Value,
    ) {
        if self.finished {
            return;
        }
        self.finished = true;
        self.send_idle(cmd::FINAL);
        self.loop_faults.end();
        if let Some(p) = self.loop_faults.taken() {
            self.ports.event(
                page_faults::EVENT_KIND,
                json!({"minor": p.minor, "major": p.major}),
            );
        }
        let c = self.counts;
        let mut fields = json!({"status": status.name(), "safe_stop": status.is_safe_stop(),
            "detail": detail, "cycles": cycles, "overruns": overruns,
            "late_reads": c.late_reads, "old_window_reads": c.old_window_reads,
            "send_errors": c.send_errors});
        if let (Some(f), serde_json::Value::Object(x)) = (fields.as_object_mut(), extra) {
            f.extend(x);
        }
        self.ports.event("stop", fields);
    }

    /// The loop ended (call on the loop's thread, before leaving the real-time settings):
    /// its page faults since the plant's first frame are taken here. [`Self::finish`]
    /// takes them itself when this was not called.
    pub fn end_loop(&mut self) {
        self.loop_faults.end();
    }

    /// The page faults the loop's thread took from the plant's first frame to the end of
    /// the loop (`None` before the end, or if the plant never came).
    pub fn page_faults(&self) -> Option<PageFaults> {
        self.loop_faults.taken()
    }

    /// True once [`Self::finish`] ran.
    pub fn is_finished(&self) -> bool {
        self.finished
    }
}

/// The process-wide stop flag the client's signal handler sets (SIGINT, SIGTERM), see
/// [`install_signal_handler`]; every wait of the client checks it besides its caller's.
pub static SIGNALLED: AtomicBool = AtomicBool::new(false);

/// Installs a SIGINT/SIGTERM handler that sets [`SIGNALLED`] (once per process; later
/// calls and a process that has a handler of its own installed by the same means keep
/// theirs). Returns false if none could be installed.
pub fn install_signal_handler() -> bool {
    static ONCE: std::sync::OnceLock<bool> = std::sync::OnceLock::new();
    *ONCE.get_or_init(|| ctrlc::set_handler(|| SIGNALLED.store(true, Ordering::SeqCst)).is_ok())
}

#[inline]
fn stopped(stop: &AtomicBool) -> bool {
    stop.load(Ordering::Relaxed) || SIGNALLED.load(Ordering::Relaxed)
}
