//! The state of a running daemon that both loops ([`crate::realtime`],
//! [`crate::lockstep`]) drive: the plant, the ports, the counters, and the steps they
//! share (publish a tick, take a command, wait for FINAL, shut down). Below the loops and
//! above the plant and the ports; [`crate::daemon`] sets it up and dispatches to a loop.
//!
//! Nothing here allocates, locks or logs after set-up, beyond iceoryx2's one small `Rc`
//! per loaned sample (see [`crate::ports`]). Events are published at start and stop (by
//! the daemon, formatted with `serde_json`), and inside the loops at a watchdog trip, a
//! reset and each fault transition, written into their fixed records
//! (`msr_shared::events::EventWriter`) without allocating.

use crate::SOURCE;
use crate::plant::Plant;
use crate::ports::Ports;
use crate::seam::{FaultSeam, NoFaults};
use iceoryx2::prelude::Node;
use msr_shared::clock::monotonic_ns;
use msr_shared::config::Scenario;
use msr_shared::page_faults::{LoopFaults, PageFaultHook, PageFaults};
use msr_shared::services::Ipc;
use msr_shared::wire::{board, cmd};
use std::sync::atomic::{AtomicBool, Ordering};
use std::time::Duration;

/// How long the daemon waits for the controller's [`cmd::FINAL`] command after the
/// END_OF_RUN frame, s.
pub const FINAL_WAIT_S: f64 = 0.5;

/// How a run ended and what it did, for the stop event and the exit line.
#[derive(Debug, Clone, Copy, PartialEq, Default)]
pub struct RunSummary {
    /// Stopped by SIGINT/SIGTERM.
    pub interrupted: bool,
    /// Sensor frames published.
    pub frames: u64,
    /// Substeps integrated.
    pub substeps: u64,
    /// Plant time reached, s.
    pub plant_time_s: f64,
    /// Commands received.
    pub commands: u64,
    /// Commands the controller sent that never reached the plant: gaps in their numbers
    /// (its queue overflowed while the plant was descheduled). A new controller's numbers
    /// start again at 0, which is no gap.
    pub commands_lost: u64,
    /// The number of the last command taken from the queue.
    last_command_seq: Option<u64>,
    /// The controller's FINAL command arrived.
    pub final_received: bool,
    /// The watchdog tripped.
    pub watchdog_tripped: bool,
    /// Realtime: wakes later than one plant period.
    pub overruns: u64,
    /// Realtime: worst wake lateness, ns.
    pub max_lateness_ns: u64,
    /// Lockstep: stale commands ignored (computed from an older frame).
    pub stale_commands: u64,
    /// Commands that came after the plant had integrated past their send instant (acted
    /// at the plant's present instant instead; see [`Plant::receive_at`]).
    pub late_commands: u64,
    /// Realtime: register windows published.
    pub windows: u64,
    /// Realtime: windows no controller read (superseded before a read).
    pub unread_windows: u64,
    /// Realtime: windows published with the entries from the forecast read on only (see
    /// `crate::realtime`).
    pub partial_windows: u64,
    /// Realtime: windows continued and published again for a read later than forecast.
    pub window_extensions: u64,
    /// Realtime: reads outside the window's entries (the controller's and the report's
    /// "late reads").
    pub late_reads: u64,
    /// Realtime: reads of a window prepared before the plant took the last command (it
    /// woke too late to prepare the next window), or of a window read before (the
    /// controller's and the report's "old-window reads").
    pub old_window_reads: u64,
    /// Samples that could not be published.
    pub send_errors: u64,
    /// Failed receives.
    pub receive_errors: u64,
    /// Page faults of the loop's thread after start-up (`None` if the loop never ran).
    pub page_faults: Option<PageFaults>,
    loop_faults: LoopFaults,
}

impl RunSummary {
    /// Notes the number of a command taken from the queue: a jump forward is commands
    /// lost on the way, a number that does not go forward a new controller.
    pub fn note_command_seq(&mut self, seq: u64) {
        if let Some(last) = self.last_command_seq
            && seq > last
        {
            self.commands_lost += seq - last - 1;
        }
        self.last_command_seq = Some(seq);
    }

    /// The loop starts: its page faults count from here.
    pub fn start_loop(&mut self) {
        self.loop_faults.start();
    }

    /// The loop ended (on its thread, before the RT settings are left): its page faults.
    pub fn end_loop(&mut self) {
        self.loop_faults.end();
        self.page_faults = self.loop_faults.taken();
    }

    /// One line for the exit message.
    pub fn line(&self) -> String {
        format!(
            "{}: {} frames, {} substeps, plant time {:.4} s, {} commands (final {}, {} late, {} lost), watchdog {}, {} overruns, worst lateness {:.1} µs, {} stale, {} windows ({} unread, {} partial, {} continued; {} late / {} old-window reads), {} send / {} receive errors, page faults in the loop {}",
            if self.interrupted {
                "interrupted"
            } else {
                "finished"
            },
            self.frames,
            self.substeps,
            self.plant_time_s,
            self.commands,
            if self.final_received {
                "received"
            } else {
                "not received"
            },
            self.late_commands,
            self.commands_lost,
            if self.watchdog_tripped {
                "TRIPPED"
            } else {
                "quiet"
            },
            self.overruns,
            self.max_lateness_ns as f64 / 1e3,
            self.stale_commands,
            self.windows,
            self.unread_windows,
            self.partial_windows,
            self.window_extensions,
            self.late_reads,
            self.old_window_reads,
            self.send_errors,
            self.receive_errors,
            self.page_faults
                .map_or("not measured".to_string(), |p| format!(
                    "{} minor / {} major",
                    p.minor, p.major
                )),
        )
    }
}

/// The state of a running daemon, shared by the two loops; `F` is the fault layer.
pub struct Session<'a, F: FaultSeam = NoFaults> {
    /// The scenario, with CLI overrides applied and validated.
    pub scenario: &'a Scenario,
    /// Serve as a standing device (`--serve`, realtime): no end of run.
    pub serve: bool,
    /// How long to wait for the controller's command publisher, s (lockstep; realtime
    /// with [`Self::wait_for_controller_first`]).
    pub startup_timeout_s: f64,
    /// Realtime: start the plant's clock only once the controller's command publisher is
    /// there (`--wait-for-controller`), so the scenario begins with the controller.
    pub wait_for_controller_first: bool,
    /// The ports (declared before the node, so they are dropped first).
    pub ports: Ports,
    /// The iceoryx2 node.
    pub node: Node<Ipc>,
    /// The emulated plant.
    pub plant: Plant<F>,
    /// Set by SIGINT/SIGTERM.
    pub stop: &'a AtomicBool,
    /// Sequence number of the next frame (and truth sample).
    pub seq: u64,
    /// Counters.
    pub summary: RunSummary,
    /// What the device thread (status, reset) sees of the loop.
    pub device: &'a crate::device::DeviceShared,
    /// The page-fault test hook (off unless `MSR_HIL_TEST_PAGE_FAULTS` asks, see
    /// [`msr_shared::page_faults::TEST_HOOK_ENV`]); each loop arms it with its own clock.
    pub page_fault_hook: PageFaultHook,
}

impl<F: FaultSeam> core::fmt::Debug for Session<'_, F> {
    fn fmt(&self, f: &mut core::fmt::Formatter<'_>) -> core::fmt::Result {
        f.debug_struct("Session")
            .field("seq", &self.seq)
            .field("summary", &self.summary)
            .finish_non_exhaustive()
    }
}

impl<F: FaultSeam> Session<'_, F> {
    /// True once SIGINT/SIGTERM arrived.
    #[inline]
    pub fn stopping(&self) -> bool {
        self.stop.load(Ordering::Relaxed)
    }

    /// Latches and publishes frame `self.seq` and its truth sample, then advances `seq`.
    /// `sample_ns` is the instant the sample represents; `flags` the daemon's board flags.
    #[inline]
    pub fn publish_tick(&mut self, sample_ns: u64, flags: u32) {
        let frame = self.plant.sensor_frame(self.seq, sample_ns, flags);
        let ports = &self.ports;
        let mut errors = 0;
        self.plant.link().frame(frame, &mut |f| {
            if !ports.publish_frame(f) {
                errors += 1;
            }
        });
        self.summary.send_errors += errors;
        let truth = self.plant.truth(self.seq);
        if !self.ports.publish_truth(truth) {
            self.summary.send_errors += 1;
        }
        self.after_truth(&truth);
        self.seq += 1;
        self.summary.frames += 1;
    }

    /// After a truth sample is published: fault triggers see it, the taps look at the
    /// amplifiers, transitions become events.
    #[inline]
    pub fn after_truth(&mut self, truth: &msr_shared::wire::PlantTruth) {
        self.device.note(truth);
        self.plant.faults_mut().tick(truth);
        self.fault_requests();
        self.plant.tap_amplifiers();
        while let Some(e) = self.plant.faults_mut().next_event() {
            if !self.ports.publish_event(e) {
                self.summary.send_errors += 1;
            }
        }
    }

    /// Hands the live fault requests that arrived (up to 4 a tick) to the scheduler and sends
    /// the requests it forwards to the controller (see `crate::faults`).
    fn fault_requests(&mut self) {
        for _ in 0..4 {
            match self.ports.next_fault_request() {
                Ok(Some(r)) => self.plant.faults_mut().request(&r),
                Ok(None) => break,
                Err(_) => {
                    self.summary.receive_errors += 1;
                    break;
                }
            }
        }
        while let Some(r) = self.plant.faults_mut().next_forward() {
            if !self.ports.forward_fault(r) {
                self.summary.send_errors += 1;
            }
        }
    }

    /// Publishes a watchdog-trip event (formatted into the fixed record: no allocation).
    pub fn watchdog_event(&mut self, silent_s: f64) {
        self.summary.watchdog_tripped = true;
        self.device.note_trip();
        let mut w = msr_shared::events::EventWriter::new(SOURCE, "watchdog");
        w.u64("frame", self.seq)
            .f64("plant_time_s", self.plant.time_s())
            .f64("silent_s", silent_s)
            .f64("timeout_s", self.scenario.devices.watchdog_timeout_s)
            .str("mode", self.scenario.mode.name());
        let e = w.finish();
        if !self.ports.publish_event(e) {
            self.summary.send_errors += 1;
        }
    }

    /// Waits until the command service has a publisher (the controller is there), or the
    /// startup timeout passes. False if a signal arrived first.
    pub fn wait_for_controller(&mut self) -> Result<bool, NoPeer> {
        let deadline = monotonic_ns() + msr_shared::clock::secs_to_ns(self.startup_timeout_s);
        while self.ports.command_publishers() == 0 {
            if self.stopping() {
                return Ok(false);
            }
            if monotonic_ns() >= deadline {
                return Err(NoPeer {
                    service: self.ports.services.names.command(),
                    timeout_s: self.startup_timeout_s,
                });
            }
            std::thread::sleep(Duration::from_millis(1));
        }
        Ok(true)
    }

    /// Waits up to [`FINAL_WAIT_S`] for the controller's FINAL command (after the
    /// END_OF_RUN frame). Commands that arrive meanwhile act at the present instant.
    pub fn wait_final(&mut self) {
        if self.ports.command_publishers() == 0 {
            // Nobody is there to say goodbye.
            return;
        }
        let deadline = monotonic_ns() + msr_shared::clock::secs_to_ns(FINAL_WAIT_S);
        while !self.summary.final_received && !self.stopping() && monotonic_ns() < deadline {
            if !self.drain_commands() {
                std::thread::sleep(Duration::from_micros(500));
            }
        }
    }

    /// Applies every queued command in arrival order, each at the present instant; true
    /// if there was any.
    pub fn drain_commands(&mut self) -> bool {
        let mut any = false;
        loop {
            match self.ports.next_command() {
                Ok(Some(c)) => {
                    any = true;
                    let now = self.plant.time_ns();
                    self.take_command(&c, monotonic_ns(), |_| now);
                }
                Ok(None) => return any,
                Err(_) => {
                    self.summary.receive_errors += 1;
                    return any;
                }
            }
        }
    }

    /// Hands one command to the plant and notes a FINAL one. `send_ns` gives the plant
    /// time each command (after the link, which may delay it) was written at.
    #[inline]
    pub fn take_command(
        &mut self,
        c: &msr_shared::wire::Command,
        received_ns: u64,
        send_ns: impl Fn(&msr_shared::wire::Command) -> u64,
    ) {
        // Counted as they leave the queue, before the fault link (whose drops are the
        // fault's own).
        self.summary.note_command_seq(c.header.seq);
        // The link in (fault injection may drop, delay, duplicate or reorder it).
        let mut out = [msr_shared::wire::Command::default(); 4];
        let mut n = 0;
        self.plant.link().command(c, &mut |x| {
            if n < out.len() {
                out[n] = x;
                n += 1;
            }
        });
        for x in &out[..n] {
            self.plant.receive_at(x, send_ns(x), received_ns);
            if x.flags & cmd::FINAL != 0 {
                self.summary.final_received = true;
            }
        }
        self.publish_passages();
    }

    /// Publishes what the link said it did (see [`crate::seam::Link::next_passage`]).
    #[inline]
    pub fn publish_passages(&mut self) {
        while let Some(p) = self.plant.link().next_passage() {
            if !self.ports.publish_passage(p) {
                self.summary.send_errors += 1;
            }
        }
    }

    /// Ctrl-C/SIGTERM: disable the amplifiers and publish a last frame (END_OF_RUN, so a
    /// controller stops cleanly) and truth sample.
    pub fn shut_down(&mut self, extra_flags: u32) {
        self.summary.interrupted = true;
        self.plant.disable_amplifiers();
        self.publish_tick(monotonic_ns(), extra_flags | board::END_OF_RUN);
    }
}

#[cfg(test)]
mod tests {
    use super::RunSummary;

    #[test]
    fn gaps_in_the_command_numbers_are_lost_commands_and_a_restart_is_none() {
        let mut s = RunSummary::default();
        for seq in [0, 1, 2, 5, 6, 10] {
            s.note_command_seq(seq);
        }
        assert_eq!(s.commands_lost, 2 + 3);
        // A new controller numbers from 0 again; a repeated number is no gap either.
        for seq in [0, 1, 1, 2, 4] {
            s.note_command_seq(seq);
        }
        assert_eq!(s.commands_lost, 5 + 1);
    }

    /// The exit line names the reads as the controller's line and the report do: late
    /// and old-window reads, each with its own count.
    #[test]
    fn the_exit_line_names_late_and_old_window_reads_as_the_controller_does() {
        let s = RunSummary {
            windows: 2000,
            unread_windows: 4,
            late_reads: 30,
            old_window_reads: 123,
            ..RunSummary::default()
        };
        let line = s.line();
        assert!(
            line.contains(
                "2000 windows (4 unread, 0 partial, 0 continued; 30 late / 123 old-window reads)"
            ),
            "{line}"
        );
    }
}

/// No controller published commands within the startup timeout.
#[derive(Debug, Clone, PartialEq)]
pub struct NoPeer {
    /// The command service.
    pub service: String,
    /// The wait, s.
    pub timeout_s: f64,
}
