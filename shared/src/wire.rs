//! The payloads that cross iceoryx2. All are `#[repr(C)]`, `Copy`, fixed size and carry an
//! explicit `type_name`, so any process (or language) with the same layout can read them.
//! Every payload starts with a [`Header`]: a per-publisher sequence number and the
//! CLOCK_MONOTONIC time of publication, which is system-wide, so every latency can be
//! computed from the data itself.

use iceoryx2::prelude::ZeroCopySend;

/// Common header: sequence number (starts at 0 and increases by one per sample of this
/// publisher) and the CLOCK_MONOTONIC stamp at which the sample was sent, in ns.
#[repr(C)]
#[derive(Debug, Clone, Copy, Default, PartialEq, Eq, ZeroCopySend)]
#[type_name("msr::Header")]
pub struct Header {
    /// Sequence number of this publisher's samples.
    pub seq: u64,
    /// CLOCK_MONOTONIC at send, ns.
    pub stamp_ns: u64,
}

/// Amplifier status bits ([`SensorFrame::amp_status`], [`PlantTruth::amp_status`]).
pub mod amp {
    /// The amplifier is enabled and drives torque.
    pub const ENABLED: u32 = 1 << 0;
    /// The fault latch is set; the amplifier outputs zero until cleared.
    pub const FAULT: u32 = 1 << 1;
    /// The commanded torque exceeded the amplifier limit and was clipped.
    pub const LIMITING: u32 = 1 << 2;
    /// The fault was latched by the command watchdog.
    pub const WATCHDOG: u32 = 1 << 3;
    /// The fault was latched by a trip (over-current, injected trip).
    pub const TRIP: u32 = 1 << 4;
    /// The fault was latched because a command was not finite.
    pub const BAD_COMMAND: u32 = 1 << 5;
}

/// Flags of the I/O board in [`SensorFrame::board_flags`].
pub mod board {
    /// This is the last frame of the run: the controller should stop cleanly.
    pub const END_OF_RUN: u32 = 1 << 0;
    /// The command watchdog has tripped (amplifiers latched in fault).
    pub const WATCHDOG_TRIPPED: u32 = 1 << 1;
    /// The plant runs in lockstep: it waits for the command of this frame.
    pub const LOCKSTEP: u32 = 1 << 2;
}

/// What the real I/O board gives the controller, once per plant tick.
#[repr(C)]
#[derive(Debug, Clone, Copy, Default, PartialEq, ZeroCopySend)]
#[type_name("msr::SensorFrame")]
pub struct SensorFrame {
    /// Header; `seq` is the frame number.
    pub header: Header,
    /// CLOCK_MONOTONIC at which the registers were latched, ns.
    pub sample_ns: u64,
    /// Simulated plant time of the sample, ns.
    pub plant_time_ns: u64,
    /// Raw resolver counts (0..614 400), joint 1 then joint 2.
    pub resolver_counts: [u32; 2],
    /// Amplifier status bits, see [`amp`].
    pub amp_status: [u32; 2],
    /// Board flags, see [`board`].
    pub board_flags: u32,
    /// LVDT ADC code (signed 16-bit, −32768..=32767).
    pub lvdt_code: i16,
    /// How the read went, see [`read`] (0 in lockstep and for a read inside the window).
    pub read_flags: u16,
}

/// Flags of a read from a [`SensorWindow`] ([`SensorFrame::read_flags`],
/// [`ControllerTelemetry::read_flags`]).
pub mod read {
    /// The read instant was after the window's last entry: the last entry was returned
    /// (the plant could not prepare far enough ahead; counted as a late read).
    pub const LATE: u16 = 1 << 0;
    /// The read instant was before the window's first entry: the first entry was returned
    /// (the plant computed the entries from where it expected the read; counted as a late
    /// read).
    pub const EARLY: u16 = 1 << 1;
    /// The same window was read again: no new window came since the last read (the plant
    /// has not taken the last command yet); the controller treats it as a stale frame.
    pub const OLD_WINDOW: u16 = 1 << 2;
    /// Recorded frames only: no controller read this window; the frame holds its first
    /// entry.
    pub const UNREAD: u16 = 1 << 3;
    /// The read gave no new sample (a window read before, or a read outside the window
    /// after a first read): the controller kept its previous frame and held.
    pub const HELD: u16 = 1 << 4;
}

/// Entries of a [`SensorWindow`].
pub const WINDOW_ENTRIES: usize = 1024;

/// The registers of one read instant in a [`SensorWindow`].
#[repr(C)]
#[derive(Debug, Clone, Copy, Default, PartialEq, Eq, ZeroCopySend)]
#[type_name("msr::RegisterEntry")]
pub struct RegisterEntry {
    /// Raw resolver counts, joint 1 then joint 2.
    pub resolver_counts: [u32; 2],
    /// LVDT ADC code.
    pub lvdt_code: i16,
    /// Amplifier status bits ([`amp`]), joint 1 then joint 2 (every bit fits a byte).
    pub amp_status: [u8; 2],
    /// Board flags, see [`board`].
    pub board_flags: u32,
}

/// The registers as a real board would give them at any read instant of a span ahead:
/// realtime mode's sensor path (docs/model.md §3.1). After each command the plant
/// integrates ahead with the torque now in force and publishes, for read instants
/// `start_ns + i·step_ns` (`i < len`), the registers the board would latch at that
/// instant, quantisation and sensor faults applied. The controller's read picks the
/// entry of its own CLOCK_MONOTONIC read stamp ([`SensorWindow::pick`]). The window is
/// exact as long as no later command acts before the read, which holds for the
/// controller's next read by construction (it reads before it sends again).
///
/// The span is a part of the plant's look-ahead ([`window_geometry`]): all of it, or,
/// while the plant can forecast the controller's next read, the read instants from just
/// before that read on (the others are not computed, and not in the window). The plant
/// may publish a window again under the same `seq` with more entries (the same start and
/// sample, continued for a read later than forecast): a reader takes the newest.
#[repr(C)]
#[derive(Debug, Clone, Copy, ZeroCopySend)]
#[type_name("msr::SensorWindow")]
pub struct SensorWindow {
    /// Header; `seq` numbers the windows and is the `SensorFrame::header.seq` of a read
    /// from this window.
    pub header: Header,
    /// CLOCK_MONOTONIC of entry 0, ns.
    pub start_ns: u64,
    /// Plant time of entry 0, ns.
    pub start_plant_ns: u64,
    /// Spacing of the entries, ns (≥ 1).
    pub step_ns: u64,
    /// Valid entries (1..=[`WINDOW_ENTRIES`]); the rest of `entries` is not part of the
    /// window and is never to be read.
    pub len: u32,
    /// Reserved, zero.
    pub reserved: u32,
    /// The registers per read instant.
    pub entries: [RegisterEntry; WINDOW_ENTRIES],
}

impl Default for SensorWindow {
    fn default() -> Self {
        Self {
            header: Header::default(),
            start_ns: 0,
            start_plant_ns: 0,
            step_ns: 1,
            len: 0,
            reserved: 0,
            entries: [RegisterEntry::default(); WINDOW_ENTRIES],
        }
    }
}

/// The entry spacing and count of a window covering two control periods of `period_ns`:
/// 1 µs while that fits [`WINDOW_ENTRIES`], else the next whole µs that does. The plant
/// prepares its windows on this geometry; a re-simulation and the latency report use
/// its spacing (a read's sample age is uniform over one spacing).
pub fn window_geometry(period_ns: u64) -> (u64, u32) {
    let span = 2 * period_ns.max(1);
    let step = span.div_ceil(WINDOW_ENTRIES as u64).div_ceil(1_000).max(1) * 1_000;
    let len = span.div_ceil(step).min(WINDOW_ENTRIES as u64) as u32;
    (step, len.max(1))
}

impl SensorWindow {
    /// The index of the entry for read instant `read_ns` and the [`read`] flags: the
    /// entry at or before `read_ns`, clamped to the window (flag [`read::LATE`] past its
    /// end, [`read::EARLY`] before its start). `None` for an empty window.
    #[inline]
    pub fn index(&self, read_ns: u64) -> Option<(usize, u16)> {
        let len = (self.len as usize).min(WINDOW_ENTRIES);
        if len == 0 {
            return None;
        }
        if read_ns < self.start_ns {
            return Some((0, read::EARLY));
        }
        let i = ((read_ns - self.start_ns) / self.step_ns.max(1)) as usize;
        if i >= len {
            Some((len - 1, read::LATE))
        } else {
            Some((i, 0))
        }
    }

    /// The CLOCK_MONOTONIC instant just after the last entry's span, ns.
    #[inline]
    pub fn end_ns(&self) -> u64 {
        self.start_ns + u64::from(self.len) * self.step_ns
    }

    /// The frame a read at `read_ns` gets: the registers of [`Self::index`]'s entry, with
    /// `header.seq` = this window's seq, `header.stamp_ns` = its publication stamp,
    /// `sample_ns` and `plant_time_ns` of the entry. `None` for an empty window.
    #[inline]
    pub fn pick(&self, read_ns: u64) -> Option<SensorFrame> {
        let (i, flags) = self.index(read_ns)?;
        let e = &self.entries[i];
        let offset = i as u64 * self.step_ns;
        Some(SensorFrame {
            header: self.header,
            sample_ns: self.start_ns + offset,
            plant_time_ns: self.start_plant_ns + offset,
            resolver_counts: e.resolver_counts,
            amp_status: [u32::from(e.amp_status[0]), u32::from(e.amp_status[1])],
            board_flags: e.board_flags,
            lvdt_code: e.lvdt_code,
            read_flags: flags,
        })
    }
}

/// Flags of a [`Command`].
pub mod cmd {
    /// Ask the amplifiers to clear a latched fault (honoured only with `enable == 0`).
    pub const CLEAR_FAULT: u32 = 1 << 0;
    /// The controller has stopped (safe stop or end of run); this is its last command.
    pub const FINAL: u32 = 1 << 1;
}

/// The controller's command to the amplifiers.
#[repr(C)]
#[derive(Debug, Clone, Copy, Default, PartialEq, ZeroCopySend)]
#[type_name("msr::Command")]
pub struct Command {
    /// Header; `seq` is the controller's command number.
    pub header: Header,
    /// `seq` of the sensor frame this command was computed from.
    pub sensor_seq: u64,
    /// `sample_ns` of that frame.
    pub sensor_sample_ns: u64,
    /// CLOCK_MONOTONIC at which the controller read the frame, ns.
    pub read_ns: u64,
    /// Torque command after saturation, N·m.
    pub torque: [f64; 2],
    /// 1 to enable the amplifiers, 0 to disable.
    pub enable: u32,
    /// Flags, see [`cmd`].
    pub flags: u32,
}

/// Controller status codes ([`ControllerTelemetry::status`]); also the safe-stop reasons.
#[repr(u32)]
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum ControllerStatus {
    /// Waiting for the first sensor frame.
    Starting = 0,
    /// Running normally.
    Running = 1,
    /// Stopped cleanly at the end of the run.
    Finished = 2,
    /// Safe stop: no new sensor frame for too many cycles.
    StaleSensor = 3,
    /// Safe stop: a sensor reading failed its sanity check.
    InvalidInput = 4,
    /// Safe stop: the computed torque was not finite.
    InvalidOutput = 5,
    /// Safe stop: the plant process vanished.
    PlantGone = 6,
    /// Safe stop: too many deadline overruns.
    Overruns = 7,
    /// Safe stop: Ctrl-C or SIGTERM.
    Interrupted = 8,
    /// Safe stop: the amplifiers reported a latched fault.
    AmplifierFault = 9,
    /// Safe stop: the resolvers and the LVDT disagree (the cross-check).
    SensorMismatch = 10,
}

impl ControllerStatus {
    /// Every status, in code order.
    pub const ALL: [ControllerStatus; 11] = [
        Self::Starting,
        Self::Running,
        Self::Finished,
        Self::StaleSensor,
        Self::InvalidInput,
        Self::InvalidOutput,
        Self::PlantGone,
        Self::Overruns,
        Self::Interrupted,
        Self::AmplifierFault,
        Self::SensorMismatch,
    ];

    /// The status for a code, if known.
    pub fn from_code(code: u32) -> Option<Self> {
        Self::ALL.get(code as usize).copied()
    }

    /// Short machine-readable name.
    pub fn name(self) -> &'static str {
        match self {
            Self::Starting => "starting",
            Self::Running => "running",
            Self::Finished => "finished",
            Self::StaleSensor => "stale-sensor",
            Self::InvalidInput => "invalid-input",
            Self::InvalidOutput => "invalid-output",
            Self::PlantGone => "plant-gone",
            Self::Overruns => "overruns",
            Self::Interrupted => "interrupted",
            Self::AmplifierFault => "amplifier-fault",
            Self::SensorMismatch => "sensor-mismatch",
        }
    }

    /// True for the statuses that end the loop with a safe stop.
    pub fn is_safe_stop(self) -> bool {
        !matches!(self, Self::Starting | Self::Running | Self::Finished)
    }

    /// Process exit code for this final status (documented in `controller --help`).
    pub fn exit_code(self) -> i32 {
        match self {
            Self::Starting | Self::Running | Self::Finished => 0,
            other => 10 + other as i32,
        }
    }
}

/// Controller internals for one cycle. Only the recorder and the tools read these.
#[repr(C)]
#[derive(Debug, Clone, Copy, Default, PartialEq, ZeroCopySend)]
#[type_name("msr::ControllerTelemetry")]
pub struct ControllerTelemetry {
    /// Header; `seq` is the cycle number.
    pub header: Header,
    /// `seq` of the sensor frame used this cycle.
    pub sensor_seq: u64,
    /// `sample_ns` of that frame.
    pub sensor_sample_ns: u64,
    /// CLOCK_MONOTONIC when the cycle started reading, ns.
    pub read_ns: u64,
    /// Deadline of this cycle (realtime) or 0 (lockstep), ns.
    pub deadline_ns: u64,
    /// Wake lateness: actual wake − deadline, ns (0 in lockstep).
    pub wake_lateness_ns: i64,
    /// Compute time from read to command sent, ns.
    pub compute_ns: u64,
    /// `header.stamp_ns` of the command sent this cycle (its send instant), ns.
    pub command_sent_ns: u64,
    /// How the read went, see [`read`].
    pub read_flags: u32,
    /// Reserved, zero.
    pub reserved: u32,
    /// Sample age at read: read − sample, ns.
    pub sample_age_ns: i64,
    /// Overruns counted so far.
    pub overruns: u64,
    /// [`ControllerStatus`] code.
    pub status: u32,
    /// The law that ran: [`crate::config::LawKind::code`].
    pub law: u32,
    /// Measured joint angles, rad.
    pub q: [f64; 2],
    /// Backward-difference joint velocities, rad/s.
    pub qdot: [f64; 2],
    /// Measured mass position, m.
    pub xm: f64,
    /// Backward-difference mass velocity, m/s.
    pub xmdot: f64,
    /// Mass error em = xmd − xm, m.
    pub em: f64,
    /// Filter state ef.
    pub ef: f64,
    /// Filter derivative ėf.
    pub ef_dot: f64,
    /// Filtered mass error ηm.
    pub eta_m: f64,
    /// Desired tip trajectory xrd1, m.
    pub xrd1: f64,
    /// Its derivative ẋrd1, m/s.
    pub xrd1_dot: f64,
    /// Measured tip position xr, m.
    pub xr: [f64; 2],
    /// Tip error er = xrd − xr, m.
    pub er: [f64; 2],
    /// Filtered tip error rr.
    pub rr: [f64; 2],
    /// θ̂dk before this cycle's update.
    pub theta_dk: f64,
    /// θ̂r before this cycle's update.
    pub theta_r: [f64; 10],
    /// Measured contact flag Λ (0 or 1).
    pub contact: f64,
    /// Task-space force F, N.
    pub force: [f64; 2],
    /// Torque computed by the law, before saturation, N·m.
    pub tau_computed: [f64; 2],
    /// Torque sent after saturation, N·m.
    pub tau_applied: [f64; 2],
}

/// Bits of [`PlantTruth::active_faults`] are owned by the fault-injection layer; this is
/// the number of distinct fault slots.
pub const MAX_FAULT_SLOTS: usize = 64;

/// The plant's true state for one published tick. Only the recorder and tools read it.
#[repr(C)]
#[derive(Debug, Clone, Copy, Default, PartialEq, ZeroCopySend)]
#[type_name("msr::PlantTruth")]
pub struct PlantTruth {
    /// Header; `seq` matches the sensor frame published at the same tick.
    pub header: Header,
    /// Simulated time, s.
    pub time_s: f64,
    /// Substeps integrated so far.
    pub substeps: u64,
    /// True joint angles, rad.
    pub q: [f64; 2],
    /// True joint velocities, rad/s.
    pub qdot: [f64; 2],
    /// True mass position, m.
    pub xm: f64,
    /// True mass velocity, m/s.
    pub xmdot: f64,
    /// True tip position, m.
    pub xr: [f64; 2],
    /// Contact force Fm on the mass, N.
    pub contact_force: f64,
    /// Penetration δ = xr1 − xm, m (negative: no contact).
    pub penetration: f64,
    /// Total mechanical energy (kinetic + spring + contact), J.
    pub energy: f64,
    /// Torque the amplifiers were commanded (last command received), N·m.
    pub tau_commanded: [f64; 2],
    /// Torque the amplifiers actually deliver, N·m.
    pub tau_applied: [f64; 2],
    /// Amplifier status bits, see [`amp`].
    pub amp_status: [u32; 2],
    /// Board flags, see [`board`].
    pub board_flags: u32,
    /// Reserved, zero.
    pub reserved: u32,
    /// Active fault slots, one bit per fault of the scenario.
    pub active_faults: u64,
    /// `seq` of the command in force (u64::MAX before the first).
    pub command_seq: u64,
    /// `sensor_sample_ns` of the command in force, ns.
    pub command_sample_ns: u64,
    /// CLOCK_MONOTONIC at which the plant first applied the command in force, ns.
    pub command_applied_ns: u64,
    /// CLOCK_MONOTONIC at which the plant received the command in force, ns.
    pub command_received_ns: u64,
    /// `header.stamp_ns` of the command in force (its send time), ns.
    pub command_sent_ns: u64,
    /// Commands received so far.
    pub commands_received: u64,
    /// The true θdk = ks/KI of the plant model, the value the controller's θ̂dk
    /// (`ControllerTelemetry::theta_dk`) estimates: constant over a run, recorded with
    /// the truth so that a viewer can plot the estimate against it (Fig. 9).
    pub theta_dk: f64,
}

/// Which way a [`LinkPassage`] went.
pub mod passage {
    /// A register window, plant → controller: `item` is its `seq`.
    pub const WINDOW: u32 = 0;
    /// A command, controller → plant: `item` is its `seq`.
    pub const COMMAND: u32 = 1;
}

/// Items a [`LinkPassage`] names as sent on: the link sends at most two for one (a
/// duplicate, or one it held back and this one).
pub const PASSAGE_SENT: usize = 2;

/// What the plant's link did with one register window or one command (realtime) while a
/// link fault acted on its direction, or when it sent on one it had held back: the items
/// it sent on, and where that fell among the plant's work. A closed-loop re-simulation
/// makes the same decisions at the same places. Written only then: a run without link
/// faults has none.
#[repr(C)]
#[derive(Debug, Clone, Copy, Default, PartialEq, Eq, ZeroCopySend)]
#[type_name("msr::LinkPassage")]
pub struct LinkPassage {
    /// Header (`seq` counts the plant's passages).
    pub header: Header,
    /// [`passage::WINDOW`] or [`passage::COMMAND`].
    pub direction: u32,
    /// How many items it sent on: the first `sent` of `sent_seq` (0: none, it dropped or
    /// held back this one).
    pub sent: u32,
    /// The `seq` of the window published or of the command that came.
    pub item: u64,
    /// Commands that came to the link before it (a command: before this one).
    pub arrivals: u64,
    /// Commands the board took before it.
    pub commands: u64,
    /// Sensor samples begun (a window: its own included).
    pub samples: u64,
    /// The `seq` of the last truth record the faults saw.
    pub truth_seq: u64,
    /// The `seq`s of the items sent on, in the order they were sent.
    pub sent_seq: [u64; PASSAGE_SENT],
}

impl LinkPassage {
    /// The items sent on.
    pub fn sent_on(&self) -> &[u64] {
        &self.sent_seq[..(self.sent as usize).min(PASSAGE_SENT)]
    }
}

/// Size of the text in an [`EventRecord`].
pub const EVENT_TEXT_LEN: usize = 480;

/// A low-rate event (start, RT settings obtained, safe stop, fault activation) as a
/// fixed-size JSON text. The loops write theirs with `events::EventWriter`, which does not
/// allocate.
#[repr(C)]
#[derive(Debug, Clone, Copy, ZeroCopySend)]
#[type_name("msr::EventRecord")]
pub struct EventRecord {
    /// Header.
    pub header: Header,
    /// Length of the valid bytes in `text`.
    pub len: u32,
    /// Reserved, zero.
    pub reserved: u32,
    /// UTF-8 JSON object, truncated to fit.
    pub text: [u8; EVENT_TEXT_LEN],
}

impl Default for EventRecord {
    fn default() -> Self {
        Self {
            header: Header::default(),
            len: 0,
            reserved: 0,
            text: [0; EVENT_TEXT_LEN],
        }
    }
}

impl EventRecord {
    /// An event holding `text`, truncated at a character boundary to fit.
    pub fn new(text: &str) -> Self {
        let mut e = Self::default();
        let mut n = text.len().min(EVENT_TEXT_LEN);
        while !text.is_char_boundary(n) {
            n -= 1;
        }
        e.text[..n].copy_from_slice(&text.as_bytes()[..n]);
        e.len = n as u32;
        e
    }

    /// The event text.
    pub fn text(&self) -> &str {
        let n = (self.len as usize).min(EVENT_TEXT_LEN);
        core::str::from_utf8(&self.text[..n]).unwrap_or("<invalid utf-8>")
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn payload_sizes_are_fixed_and_aligned() {
        assert_eq!(core::mem::size_of::<Header>(), 16);
        assert_eq!(core::mem::size_of::<SensorFrame>() % 8, 0);
        assert_eq!(core::mem::size_of::<Command>() % 8, 0);
        assert_eq!(core::mem::size_of::<ControllerTelemetry>() % 8, 0);
        assert_eq!(core::mem::size_of::<PlantTruth>() % 8, 0);
        assert_eq!(core::mem::size_of::<LinkPassage>() % 8, 0);
        assert_eq!(
            // SAFETY: type_name only returns the derive's constant string.
            unsafe { <SensorFrame as ZeroCopySend>::type_name() },
            "msr::SensorFrame"
        );
        assert_eq!(core::mem::size_of::<RegisterEntry>(), 16);
        assert_eq!(core::mem::size_of::<SensorWindow>() % 8, 0);
    }

    #[test]
    fn a_read_picks_the_entry_of_its_instant() {
        let mut w = SensorWindow {
            header: Header {
                seq: 9,
                stamp_ns: 5,
            },
            start_ns: 1_000,
            start_plant_ns: 400,
            step_ns: 10,
            len: 3,
            ..SensorWindow::default()
        };
        for (i, e) in w.entries.iter_mut().enumerate().take(3) {
            e.resolver_counts = [i as u32, 7];
            e.amp_status = [amp::ENABLED as u8, 0];
        }
        let f = w.pick(1_015).unwrap();
        assert_eq!(
            (f.resolver_counts[0], f.sample_ns, f.plant_time_ns),
            (1, 1_010, 410)
        );
        assert_eq!(
            (f.header.seq, f.read_flags, f.amp_status[0]),
            (9, 0, amp::ENABLED)
        );
        assert_eq!(w.pick(1_000).unwrap().resolver_counts[0], 0);
        let late = w.pick(1_030).unwrap();
        assert_eq!((late.resolver_counts[0], late.read_flags), (2, read::LATE));
        let early = w.pick(999).unwrap();
        assert_eq!(
            (early.resolver_counts[0], early.read_flags),
            (0, read::EARLY)
        );
        assert_eq!(w.end_ns(), 1_030);
        w.len = 0;
        assert!(w.pick(1_000).is_none());
    }

    #[test]
    fn windows_cover_two_periods_at_one_microsecond_while_they_fit() {
        assert_eq!(window_geometry(500_000), (1_000, 1_000));
        assert_eq!(window_geometry(100_000), (1_000, 200));
        assert_eq!(window_geometry(1_000_000), (2_000, 1_000));
        assert_eq!(window_geometry(100_000_000), (196_000, 1_021));
        let (step, len) = window_geometry(512_000);
        assert_eq!((step, len), (1_000, 1_024));
    }

    #[test]
    fn status_codes_round_trip_and_exit_codes_are_distinct() {
        let mut codes = std::collections::HashSet::new();
        for s in ControllerStatus::ALL {
            assert_eq!(ControllerStatus::from_code(s as u32), Some(s));
            if s.is_safe_stop() {
                assert!(codes.insert(s.exit_code()));
                assert!(s.exit_code() > 10);
            }
        }
    }

    #[test]
    fn event_text_truncates_on_char_boundary() {
        let long = "é".repeat(400);
        let e = EventRecord::new(&long);
        assert!(e.text().len() <= EVENT_TEXT_LEN);
        assert!(e.text().chars().all(|c| c == 'é'));
    }
}
