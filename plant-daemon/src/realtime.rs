//! The realtime loop: the board a real controller would read, on CLOCK_MONOTONIC.
//!
//! Plant time 0 is the loop's start instant `t0`. The loop never integrates on a grid of
//! its own wakes; it keeps the plant *committed* up to the last instant that is certain
//! and serves every read from a look-ahead (docs/model.md §3.1):
//!
//! 1. **Commands act at their send instant.** Each command taken from the queue acts at
//!    its send stamp (`header.stamp_ns − t0`) plus `devices.amp_delay_s`: the plant
//!    integrates to that instant with the torque in force and splits the substep there
//!    ([`crate::plant::Plant::receive_at`]). A command sent before the instant the plant
//!    is already committed to (it came more than [`COMMIT_LAG_NS`] late) acts at the
//!    committed instant instead and is counted (`late_commands`): never before it was
//!    sent, never rewriting the past.
//! 2. **Registers at the read instant.** After each command (and whenever the window in
//!    force would run out within half a control period) the plant integrates a copy of
//!    itself ahead with the torque now held ([`crate::plant::ahead`]) and publishes a
//!    [`SensorWindow`]: the registers a board would latch at the read instants of the
//!    next two control periods, 1 µs apart (coarser only when two periods exceed
//!    `WINDOW_ENTRIES` µs; see [`window_geometry`]). The controller's read picks the
//!    entry of its own read stamp. Since the controller reads before it sends again, the
//!    window is exact for its next read.
//! 3. **Computed where it is read.** The controller reads once a period, so most of those
//!    instants are never read. While the forecast of its next read holds
//!    ([`crate::forecast`]: a periodic controller, no link fault on the windows), the
//!    published window holds only the entries from the earliest instant its next read can
//!    come ([`BAND_BEFORE_NS`] before the forecast) to [`BAND_SLACK_NS`] past the plant's
//!    first wake after it ([`band`]); from there, while no command has come, each wake
//!    continues the window ([`crate::plant::Plant::fill_ahead`]: the same look-ahead, the
//!    same sample) to a wake and the slack past the present, and publishes it again under
//!    the same `seq`. Every entry published is the one the whole window would hold, bit
//!    for bit; a read before the first entry published ([`read::EARLY`]) or after the
//!    last ([`read::LATE`]) is no new sample, and puts the plant back to whole windows
//!    until the forecast has held again for a while. The first entry of the geometry is
//!    always computed, for the record of a window nobody reads.
//! 4. **Recorded as read.** Each command names the window it was computed from and its
//!    read instant; the plant then publishes that read as a [`SensorFrame`] (the entry the
//!    controller got, read flags included) and a [`PlantTruth`] of the same instant, both
//!    with the window's `seq`. A window nobody read is recorded at its first entry
//!    ([`read::UNREAD`]), so truth stays one per window, in order, without gaps; the frame
//!    is recorded as often as the sensor link delivered the window (a dropped window is
//!    a gap on the sensor topic, a duplicated one is there twice).
//! 5. **Honest when it cannot.** A window read twice (the plant had not taken the last
//!    command yet when the controller read again: it woke too late to prepare the next
//!    window) is an old-window read (`old_window_reads`), one outside its entries a late
//!    read (`late_reads`), named as the controller and the report name them; the
//!    controller takes either as no new sample and holds, as on a stale frame
//!    ([`read::HELD`]).
//! 6. When no command came for [`COMMIT_LAG_NS`], the plant commits to the grid instant
//!    that long ago (the controller is gone or stalled; a watchdog trip in that span
//!    happens at its deadline).
//!
//! The loop wakes every `min(timing.plant_period_s, T/4)` on absolute deadlines. After
//! `duration_s` of plant time it publishes a window with END_OF_RUN, waits up to
//! [`crate::session::FINAL_WAIT_S`] for the controller's FINAL command and returns.
//!
//! Serving (`--serve`) it has no end: between controllers it goes on committing and
//! publishing windows as above (a board's registers are there whether anyone reads them),
//! and a new controller's commands act as any other's. Only a signal ends it.

use crate::forecast::ReadForecast;
use crate::plant::LookAhead;
use crate::seam::FaultSeam;
use crate::session::{FINAL_WAIT_S, Session};
use msr_shared::clock::{monotonic_ns, secs_to_ns, sleep_until_ns};
use msr_shared::faults::MAX_DELAY_CYCLES;
use msr_shared::wire::{
    Command, PlantTruth, RegisterEntry, SensorFrame, SensorWindow, board, cmd, read,
    window_geometry,
};

/// A command picked up more than this long after it was sent, once the plant committed
/// past it, is late (see the module documentation), ns.
pub const COMMIT_LAG_NS: u64 = 10_000_000;

/// Windows kept for the record and for the link faults (a sensor delay of up to
/// `MAX_DELAY_CYCLES` windows).
pub const RING: usize = MAX_DELAY_CYCLES as usize + 2;

/// A window's entries start this long before the forecast read (reads came up to 9 µs
/// before it on a loaded box), ns.
pub const BAND_BEFORE_NS: u64 = 30_000;

/// A window's entries reach this long past the plant's next wake (its own lateness), ns.
pub const BAND_SLACK_NS: u64 = 50_000;

/// One window as published, and what became of it.
struct Slot {
    /// The window as published: the entries computed, from `first + lo`.
    window: SensorWindow,
    /// Plant time of the geometry's first read instant, ns.
    first_ns: u64,
    /// Its registers.
    first: RegisterEntry,
    /// The true state at it.
    start_truth: PlantTruth,
    /// The geometry's index of the window's first entry.
    lo: usize,
    /// Plant time past the geometry's last read instant, ns.
    end_ns: u64,
    /// The `seq` of the last command the plant had taken when it prepared the window.
    last_command: u64,
    /// How often the sensor link delivered it (0: dropped, 2: duplicated); its record
    /// frame is published as often, so link faults show in the recording as they acted.
    sent: u8,
    /// CLOCK_MONOTONIC at its (first) publication, ns.
    published_ns: u64,
    /// The entries the forecast of its read said it can reach, when it was prepared
    /// (plant instants, from and past; used or not).
    expected: Option<(u64, u64)>,
}

impl Slot {
    fn new() -> Self {
        Self {
            window: SensorWindow::default(),
            first_ns: 0,
            first: RegisterEntry::default(),
            start_truth: PlantTruth::default(),
            lo: 0,
            end_ns: 0,
            last_command: u64::MAX,
            sent: 0,
            published_ns: 0,
            expected: None,
        }
    }

    /// The geometry's index past the window's last entry.
    fn hi(&self) -> usize {
        self.lo + self.window.len as usize
    }
}

/// The record of windows, oldest unrecorded first.
struct Windows {
    slots: Box<[Slot]>,
    /// seq of the next window to publish.
    next: u64,
    /// seq of the oldest window not yet recorded (frame + truth).
    next_record: u64,
    step_ns: u64,
    len: u32,
    /// The look-ahead of the newest window.
    ahead: Box<LookAhead>,
    forecast: ReadForecast,
}

impl Windows {
    fn new<F: FaultSeam>(s: &Session<'_, F>, period_ns: u64) -> Self {
        let (step_ns, len) = window_geometry(period_ns);
        Self {
            slots: (0..RING).map(|_| Slot::new()).collect(),
            next: 0,
            next_record: 0,
            step_ns,
            len,
            ahead: Box::new(s.plant.new_look_ahead()),
            forecast: ReadForecast::new(period_ns),
        }
    }

    /// Window `seq`, while it is in the ring: published, and its slot not yet reused
    /// (while window `next` is being prepared, its slot still holds `next − RING`).
    fn slot(&self, seq: u64) -> Option<&Slot> {
        (seq < self.next && seq + RING as u64 >= self.next)
            .then(|| &self.slots[(seq % RING as u64) as usize])
    }

    /// The geometry's index of the first entry at or after plant instant `t_ns` of a
    /// window whose first read instant is `first_ns`.
    fn index_at(&self, first_ns: u64, t_ns: u64) -> usize {
        t_ns.saturating_sub(first_ns).div_ceil(self.step_ns) as usize
    }
}

/// What the loop keeps between wakes.
struct Rt {
    t0: u64,
    w: Windows,
    /// seq of the last command taken (u64::MAX: none yet).
    last_command: u64,
    /// The send instant of the last command, plant ns.
    last_command_plant_ns: u64,
    /// The plant instant and truth of the last record.
    last_record: Option<(u64, PlantTruth)>,
    /// The plant's wake period, ns.
    wake_ns: u64,
    /// The plant's next wake, plant ns.
    next_wake_ns: u64,
}

impl Rt {
    fn plant_ns(&self, mono: u64) -> u64 {
        mono.saturating_sub(self.t0)
    }

    /// How far a window's entries must reach now: past the plant's next wake (on its
    /// grid of deadlines, however late this wake was), and its slack.
    fn reach(&self) -> u64 {
        self.next_wake_ns + BAND_SLACK_NS
    }
}

/// The entries of a window of `len` read instants `step_ns` apart from plant instant
/// `start_ns` that a read can reach, with the next read forecast at plant instant
/// `forecast_ns` and the plant's wakes at `next_wake_ns` and every `wake_ns` after: from
/// [`BAND_BEFORE_NS`] before the forecast to [`BAND_SLACK_NS`] past the first wake at or
/// after it (from that wake on, the plant continues the window while no command has come).
/// The geometry's indices, `lo..hi`, at least one entry.
pub fn band(
    forecast_ns: u64,
    start_ns: u64,
    next_wake_ns: u64,
    wake_ns: u64,
    step_ns: u64,
    len: usize,
) -> (usize, usize) {
    let index = |t: u64| t.saturating_sub(start_ns).div_ceil(step_ns.max(1)) as usize;
    let lo = index(forecast_ns.saturating_sub(BAND_BEFORE_NS)).min(len.saturating_sub(1));
    let wakes = forecast_ns
        .saturating_sub(next_wake_ns)
        .div_ceil(wake_ns.max(1));
    let hi = index(next_wake_ns + wakes * wake_ns + BAND_SLACK_NS);
    (lo, hi.clamp(lo + 1, len.max(1)))
}

/// Prepares and publishes the next window from plant instant `from_ns` (rounded down to
/// the entry spacing, and not before the committed instant), through the sensor link.
/// `after_command`: it follows a command just taken, so the forecast of the controller's
/// next read may say where its entries are needed (see the module documentation).
fn publish_window<F: FaultSeam>(
    s: &mut Session<'_, F>,
    rt: &mut Rt,
    from_ns: u64,
    flags: u32,
    after_command: bool,
) {
    let seq = rt.w.next;
    let step = rt.w.step_ns;
    let start = (from_ns / step * step).max(s.plant.time_ns().div_ceil(step) * step);
    // Evict (record as unread) the window this one replaces in the ring.
    if seq >= RING as u64 - 1 {
        record_up_to(s, rt, seq + 1 - RING as u64, None, false);
    }
    let len = rt.w.len as usize;
    s.plant.begin_sample();
    let (truth, first) = s
        .plant
        .look_ahead(&mut rt.w.ahead, start, step, len, flags, seq);
    // The entries a read can reach: from the forecast read on, to a wake and the slack
    // past it; all of them when there is no forecast to go by.
    let expected =
        rt.w.forecast
            .earliest()
            .map(|f| band(f, start, rt.next_wake_ns, rt.wake_ns, step, len));
    // (Not while the last record is past the start: a window recorded unread is recorded
    // at that instant, which may be before the entries.)
    let band = expected.filter(|_| {
        rt.w.forecast.trusted()
            && after_command
            && flags == 0
            && s.plant.link().delivers_as_sent()
            && rt.last_record.is_none_or(|(t, _)| t <= start)
    });
    let (lo, hi) = band.unwrap_or((0, len));
    let i = (seq % RING as u64) as usize;
    let slot = &mut rt.w.slots[i];
    let entries = &mut slot.window.entries;
    if lo == 0 {
        entries[0] = first;
        s.plant
            .fill_ahead(&mut rt.w.ahead, 1, hi, &mut entries[..], 0);
    } else {
        s.plant
            .fill_ahead(&mut rt.w.ahead, lo, hi, &mut entries[..], lo);
    }
    slot.window.header.seq = seq;
    slot.window.header.stamp_ns = 0;
    slot.window.start_ns = rt.t0 + start + lo as u64 * step;
    slot.window.start_plant_ns = start + lo as u64 * step;
    slot.window.step_ns = step;
    slot.window.len = (hi - lo) as u32;
    slot.first_ns = start;
    slot.first = first;
    slot.start_truth = truth;
    slot.lo = lo;
    slot.end_ns = start + len as u64 * step;
    slot.last_command = rt.last_command;
    slot.sent = 0;
    slot.expected = expected.map(|(a, b)| (start + a as u64 * step, start + b as u64 * step));
    rt.w.next += 1;
    s.summary.windows += 1;
    if hi - lo < len {
        s.summary.partial_windows += 1;
    }

    // The sensor link (fault injection may drop, delay, duplicate or reorder windows):
    // it names the windows to send.
    let mut out = [u64::MAX; 4];
    let mut n = 0;
    s.plant.link().window(&slot.window, &mut |q| {
        if n < out.len() {
            out[n] = q;
            n += 1;
        }
    });
    for &q in &out[..n] {
        let ok =
            rt.w.slot(q)
                .is_some_and(|sl| s.ports.publish_window(&sl.window));
        if ok {
            let i = (q % RING as u64) as usize;
            rt.w.slots[i].sent = rt.w.slots[i].sent.saturating_add(1);
        } else {
            s.summary.send_errors += 1;
        }
    }
    rt.w.slots[i].published_ns = monotonic_ns();
    s.publish_passages();
}

/// No command came since the newest window: while its entries reach less than the
/// plant's next wake and the slack, continues it (the same look-ahead, the same sample) a
/// wake further and publishes it again under its `seq`, for a read later than the
/// forecast one. A window the link did not send is not sent now either.
fn continue_window<F: FaultSeam>(s: &mut Session<'_, F>, rt: &mut Rt) {
    let Some(seq) = rt.w.next.checked_sub(1) else {
        return;
    };
    let i = (seq % RING as u64) as usize;
    let (len, need) = (rt.w.len as usize, rt.reach());
    let slot = &rt.w.slots[i];
    let reached = slot.window.start_plant_ns + u64::from(slot.window.len) * rt.w.step_ns;
    if slot.hi() >= len || slot.last_command != rt.last_command || reached >= need {
        return;
    }
    let hi = rt.w.index_at(slot.first_ns, need + rt.wake_ns).min(len);
    let (from, lo) = (slot.hi(), slot.lo);
    let slot = &mut rt.w.slots[i];
    if !s
        .plant
        .fill_ahead(&mut rt.w.ahead, from, hi, &mut slot.window.entries[..], lo)
    {
        return;
    }
    slot.window.len = (hi - lo) as u32;
    s.summary.window_extensions += 1;
    if slot.sent > 0 && !s.ports.publish_window(&slot.window) {
        s.summary.send_errors += 1;
    }
}

/// Records (frame + truth, in order) every window before `upto`, unread, and then window
/// `upto` itself if `read` says the controller read it: a command's read instant
/// (CLOCK_MONOTONIC) and the sample instant of the frame it was computed from (see
/// [`record`]). `again_ok`: a second command from the same read, the controller's
/// goodbye, is not a late read.
fn record_up_to<F: FaultSeam>(
    s: &mut Session<'_, F>,
    rt: &mut Rt,
    upto: u64,
    read: Option<Read>,
    again_ok: bool,
) {
    while rt.w.next_record < upto.min(rt.w.next) {
        let seq = rt.w.next_record;
        record(s, rt, seq, None);
    }
    if let Some(read) = read {
        if upto == rt.w.next_record && upto < rt.w.next {
            record(s, rt, upto, Some(read));
        } else if upto < rt.w.next_record && !again_ok {
            // Read again (or after it was recorded): the controller got an old window.
            s.summary.old_window_reads += 1;
        }
    }
}

/// A command's account of the read it was computed from.
#[derive(Debug, Clone, Copy)]
struct Read {
    /// When the controller read (`Command::read_ns`).
    at_ns: u64,
    /// The sample instant of the frame it used (`Command::sensor_sample_ns`).
    sample_ns: u64,
}

impl Read {
    fn of(c: &Command) -> Self {
        Read {
            at_ns: c.read_ns,
            sample_ns: c.sensor_sample_ns,
        }
    }

    /// The entry of `window` the controller used, and the instant it was read at. The
    /// entry for the command's read instant, unless that is not the frame the command
    /// names: a held command (its read gave no new sample, so it repeats the frame of an
    /// earlier read) whose first command never reached the plant; then the entry of the
    /// frame's own sample instant, read then.
    fn pick(self, window: &msr_shared::wire::SensorWindow) -> Option<(SensorFrame, u64)> {
        match window.pick(self.at_ns) {
            Some(f) if f.sample_ns == self.sample_ns => Some((f, self.at_ns)),
            _ => window.pick(self.sample_ns).map(|f| (f, self.sample_ns)),
        }
    }
}

/// Records window `seq`: read as `read` says, or unread.
fn record<F: FaultSeam>(s: &mut Session<'_, F>, rt: &mut Rt, seq: u64, read: Option<Read>) {
    rt.w.next_record = seq + 1;
    let Some(slot) = rt.w.slot(seq) else {
        return;
    };
    let (frame, truth) = match read.and_then(|r| r.pick(&slot.window)) {
        Some((mut frame, r)) => {
            if frame.read_flags & (read::LATE | read::EARLY) != 0 {
                s.summary.late_reads += 1;
            }
            // Prepared before the plant took the command sent just before this read: the
            // plant woke too late, the read saw the torque before that command.
            if slot.last_command != rt.last_command {
                s.summary.old_window_reads += 1;
                frame.read_flags |= read::OLD_WINDOW;
            }
            let truth = s.plant.truth_ahead(&rt.w.ahead, rt.plant_ns(r), seq);
            (frame, truth)
        }
        None => {
            s.summary.unread_windows += 1;
            // At its first entry; but a window prepared while the controller was still
            // reading the one before (the read came after this window's first entry) is
            // recorded at that read's instant, so the record's time never goes back.
            let frame = match rt.last_record {
                Some((t, tr)) if t > slot.first_ns => {
                    let mut truth = tr;
                    truth.header.seq = seq;
                    (slot.window.pick(rt.t0 + t).unwrap_or_default(), truth)
                }
                _ => {
                    let e = &slot.first;
                    let frame = SensorFrame {
                        header: slot.window.header,
                        sample_ns: rt.t0 + slot.first_ns,
                        plant_time_ns: slot.first_ns,
                        resolver_counts: e.resolver_counts,
                        amp_status: [u32::from(e.amp_status[0]), u32::from(e.amp_status[1])],
                        board_flags: e.board_flags,
                        lvdt_code: e.lvdt_code,
                        read_flags: 0,
                    };
                    let mut truth = slot.start_truth;
                    truth.header.seq = seq;
                    (frame, truth)
                }
            };
            let (mut frame, truth) = frame;
            frame.read_flags = read::UNREAD;
            (frame, truth)
        }
    };
    rt.last_record = Some((frame.plant_time_ns.max(truth_ns(&truth)), truth));
    for _ in 0..slot.sent {
        if !s.ports.publish_frame(frame) {
            s.summary.send_errors += 1;
        }
    }
    if !s.ports.publish_truth(truth) {
        s.summary.send_errors += 1;
    }
    s.summary.frames += 1;
    s.after_truth(&truth);
}

/// Takes every queued command: records the read it was computed from, then lets it act
/// at its send instant. True if there was any.
fn take_commands<F: FaultSeam>(s: &mut Session<'_, F>, rt: &mut Rt) -> bool {
    let mut any = false;
    loop {
        let c: Command = match s.ports.next_command() {
            Ok(Some(c)) => c,
            Ok(None) => return any,
            Err(_) => {
                s.summary.receive_errors += 1;
                return any;
            }
        };
        // Stamped as it leaves the queue.
        let received = monotonic_ns();
        any = true;
        let goodbye = c.flags & cmd::FINAL != 0;
        judge_forecast(rt, &c);
        record_up_to(s, rt, c.sensor_seq, Some(Read::of(&c)), goodbye);
        let t0 = rt.t0;
        // A stamp from the future (another clock) counts as sent now.
        s.take_command(&c, received, |x| {
            x.header.stamp_ns.min(received).saturating_sub(t0)
        });
        // Commit to the send instant: nothing before it can change any more.
        let send = c.header.stamp_ns.min(received).saturating_sub(t0);
        s.plant.advance_to(send);
        rt.last_command = c.header.seq;
        rt.last_command_plant_ns = send;
        report_trip(s, rt);
    }
}

/// Whether the read command `c` was computed from came where the forecast of the newest
/// window said: a read after that window was published must have read it, among the
/// entries the forecast expected. Then the read is the forecast's next datum.
fn judge_forecast(rt: &mut Rt, c: &Command) {
    let read_ns = rt.plant_ns(c.read_ns);
    if let Some(newest) = rt.w.next.checked_sub(1).and_then(|q| rt.w.slot(q))
        && c.read_ns >= newest.published_ns
    {
        let hit = c.sensor_seq == newest.window.header.seq
            && newest
                .expected
                .is_none_or(|(from, past)| (from..past).contains(&read_ns));
        rt.w.forecast.judge(hit);
    }
    rt.w.forecast.note(c.header.seq, read_ns);
}

/// The plant instant of a truth sample, ns.
fn truth_ns(t: &PlantTruth) -> u64 {
    (t.time_s * 1e9).round() as u64
}

fn report_trip<F: FaultSeam>(s: &mut Session<'_, F>, rt: &Rt) {
    if let Some(trip) = s.plant.take_watchdog_trip() {
        let silent = trip.saturating_sub(rt.last_command_plant_ns.min(trip));
        s.watchdog_event(silent as f64 * 1e-9);
    }
}

/// Runs the realtime loop to the end of the scenario or a signal.
pub fn run<F: FaultSeam>(s: &mut Session<'_, F>) -> Result<(), crate::session::NoPeer> {
    // `--wait-for-controller`: the clock starts with the controller (a signal meanwhile
    // ends the run at its first instant, below).
    if s.wait_for_controller_first {
        s.wait_for_controller()?;
    }
    let sc = &s.scenario;
    let period_ns = secs_to_ns(sc.timing.control_period_s).max(1);
    let wake_ns = secs_to_ns(sc.timing.plant_period_s)
        .min(period_ns / 4)
        .max(1);
    // A standing device (`--serve`) has no end of run.
    let end_ns = if s.serve {
        u64::MAX
    } else {
        secs_to_ns(sc.duration_s)
    };
    let h_ns = s.plant.substep_ns();
    let t0 = monotonic_ns();
    s.plant.set_clock_origin(t0);
    let mut rt = Rt {
        t0,
        w: Windows::new(s, period_ns),
        last_command: u64::MAX,
        last_command_plant_ns: 0,
        last_record: None,
        wake_ns,
        next_wake_ns: wake_ns,
    };
    publish_window(s, &mut rt, 0, 0, false);
    let mut deadline = t0 + wake_ns;
    let mut last_wake = t0;
    // The test hook fires halfway through the run's plant time (a standing device: never).
    s.page_fault_hook = msr_shared::page_faults::PageFaultHook::from_env(end_ns / 2);
    s.summary.start_loop();

    loop {
        if s.stopping() {
            s.summary.interrupted = true;
            s.plant.disable_amplifiers();
            finish(s, &mut rt, last_wake);
            return Ok(());
        }
        sleep_until_ns(deadline);
        let now = monotonic_ns();
        // Late against this wake's deadline, or against the previous wake: a stall inside
        // the last iteration (SIGSTOP, a preempted publish) pushes the deadline past the
        // skipped wakes and would otherwise hide; it delayed every frame all the same.
        let lateness = now
            .saturating_sub(deadline)
            .max(now.saturating_sub(last_wake).saturating_sub(wake_ns));
        last_wake = now;
        s.summary.max_lateness_ns = s.summary.max_lateness_ns.max(lateness);
        if lateness > wake_ns {
            s.summary.overruns += 1;
        }
        let mut took = take_commands(s, &mut rt);
        // `msr-hil reset` (the device thread's request: one atomic load when none).
        if let Some((force, state)) = s.device.take_reset() {
            took |= reset(s, force, state);
        }
        let now_plant = rt.plant_ns(monotonic_ns());
        s.page_fault_hook.tick(now_plant);
        // No command for a while: commit up to the grid instant COMMIT_LAG ago.
        if now_plant > s.plant.time_ns() + COMMIT_LAG_NS {
            let to = (now_plant - COMMIT_LAG_NS) / h_ns * h_ns;
            s.plant.advance_to(to.min(end_ns));
            report_trip(s, &rt);
        }
        if now_plant >= end_ns {
            // Every command sent before the end has acted; the run ends at its plant time.
            s.plant.advance_to(end_ns);
            report_trip(s, &rt);
            break;
        }
        let newest_end = rt.w.slot(rt.w.next - 1).map_or(0, |sl| sl.end_ns);
        rt.next_wake_ns = rt.plant_ns(deadline + wake_ns);
        if took || newest_end < now_plant + period_ns / 2 + wake_ns {
            publish_window(s, &mut rt, now_plant, 0, took);
        } else {
            continue_window(s, &mut rt);
        }

        deadline += wake_ns;
        let now = monotonic_ns();
        if deadline <= now {
            // Missed wakes are skipped, not replayed.
            deadline += (now - deadline) / wake_ns * wake_ns + wake_ns;
        }
    }
    finish(s, &mut rt, last_wake);
    Ok(())
}

/// A reset request: refused while an amplifier is enabled unless `force`; else the plant
/// returns to its initial state, or to named state `state` (its index in the scenario's
/// `[states]`; see [`crate::plant::Plant::reset_to`]) and a `reset` event is published.
/// True if it was reset (a new window is then due). Allocation-free.
fn reset<F: FaultSeam>(s: &mut Session<'_, F>, force: bool, state: Option<usize>) -> bool {
    let enabled = s.plant.amplifier_enabled();
    if enabled && !force {
        s.device.answer_reset(false);
        return false;
    }
    s.plant.reset_to(state);
    let mut w = msr_shared::events::EventWriter::new(crate::SOURCE, "reset");
    w.f64("plant_time_s", s.plant.time_s())
        .str(
            "state",
            state
                .and_then(|i| s.scenario.states.keys().nth(i))
                .map_or(msr_shared::states::INITIAL, String::as_str),
        )
        .bool("forced", force)
        .bool("amplifiers_were_enabled", enabled);
    // The state it was set to, exactly (the plant moves on from it at once).
    let x = *s.plant.state();
    w.f64("q1", x[0])
        .f64("q2", x[1])
        .f64("dq1", x[2])
        .f64("dq2", x[3])
        .f64("xm", x[4])
        .f64("dxm", x[5]);
    let e = w.finish();
    if !s.ports.publish_event(e) {
        s.summary.send_errors += 1;
    }
    s.device.answer_reset(true);
    true
}

/// The end (of the run, or a signal): a window with END_OF_RUN from the present plant
/// instant, the wait for the controller's FINAL command, and the record of every window
/// left. `wake` is the instant (CLOCK_MONOTONIC) of the wake that reached the end.
fn finish<F: FaultSeam>(s: &mut Session<'_, F>, rt: &mut Rt, wake: u64) {
    let at = if s.summary.interrupted {
        rt.plant_ns(monotonic_ns())
    } else {
        // From the end instant, unless the plant woke so late that reads are already
        // past it: then from half a period before that wake, so the controller's next
        // read is inside. The wake's instant, not a later read of the clock: how late it
        // was is the run's counted lateness (`max_lateness_ns`), so the window starts
        // less than that past the end, whatever delayed the work after the wake.
        let half = secs_to_ns(s.scenario.timing.control_period_s) / 2;
        s.plant
            .time_ns()
            .max(rt.plant_ns(wake).saturating_sub(half))
    };
    publish_window(s, rt, at, board::END_OF_RUN, false);
    if !s.summary.interrupted && s.ports.command_publishers() > 0 {
        let deadline = monotonic_ns() + secs_to_ns(FINAL_WAIT_S);
        while !s.summary.final_received && !s.stopping() && monotonic_ns() < deadline {
            if !take_commands(s, rt) {
                std::thread::sleep(std::time::Duration::from_micros(200));
            }
        }
    }
    let end = rt.w.next;
    record_up_to(s, rt, end, None, false);
}

#[cfg(test)]
mod tests {
    use super::*;

    /// A window of 1000 entries 1 µs apart from t = 10 ms, its entries' counts their index.
    fn window() -> msr_shared::wire::SensorWindow {
        let mut w = msr_shared::wire::SensorWindow {
            start_ns: 10_000_000,
            step_ns: 1_000,
            len: 1_000,
            ..Default::default()
        };
        for (i, e) in w.entries.iter_mut().enumerate() {
            e.resolver_counts = [i as u32, 0];
        }
        w
    }

    #[test]
    fn a_command_is_recorded_at_the_entry_of_its_read() {
        let w = window();
        let fresh = Read {
            at_ns: 10_250_400,
            sample_ns: 10_250_000,
        };
        let (f, at) = fresh.pick(&w).unwrap();
        assert_eq!(
            (f.resolver_counts[0], f.read_flags, at),
            (250, 0, 10_250_400)
        );
    }

    /// A held command repeats the frame of an earlier read, with its own (later) read
    /// instant: when the plant sees it first (the fresh command was lost), it records the
    /// frame the controller used, not the entry of the held read.
    #[test]
    fn a_held_command_is_recorded_at_the_frame_it_names() {
        let w = window();
        // Read past the window's end: the last entry, flagged late; the frame it
        // repeats was sampled at entry 250.
        let held = Read {
            at_ns: 11_500_000,
            sample_ns: 10_250_000,
        };
        assert_eq!(w.pick(held.at_ns).unwrap().resolver_counts[0], 999);
        let (f, at) = held.pick(&w).unwrap();
        assert_eq!(
            (f.resolver_counts[0], f.read_flags, at),
            (250, 0, 10_250_000)
        );
        assert_eq!(f.sample_ns, held.sample_ns);
        // Inside the window, later than the frame's sample.
        let held = Read {
            at_ns: 10_700_000,
            sample_ns: 10_250_000,
        };
        assert_eq!(held.pick(&w).unwrap().0.resolver_counts[0], 250);
    }
}
