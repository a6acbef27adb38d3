//! The run analysis as a stream: [`Analyzer`] takes a run's messages one at a time and
//! keeps only what the summary and the figures need, in memory that does not grow with
//! the run's length.
//!
//! * Counts, peaks, first and last values, latency histograms: a few numbers each.
//! * The steady-state window (the last [`STEADY_WINDOW_S`]) and the first 2 s (Fig. 5):
//!   every sample, in rings bounded by the control rate, not by the run's length.
//! * The whole-run series of the figures: min/max envelopes of at most
//!   [`ENVELOPE_BUCKETS`] time buckets each ([`Envelope`]), whose bucket width doubles
//!   as the run goes on, so the drawn envelope stays exact at the figure's resolution.
//! * The joins between topics by sequence number (a plant truth and the controller cycle
//!   that read its frame, a cycle and the plant time of its frame, a frame's send stamp
//!   and its first reader): each side waits in a queue until its partner comes or cannot
//!   come any more.
//!
//! **The result depends only on each topic's own order, not on how the topics are
//! interleaved**, so the bench (fed in the order the recorder received the messages) and
//! `msr-hil report` (fed in the file's order) compute the same summary and figures. That
//! holds because whether a partner "cannot come any more" is decided by its own topic
//! alone: a key counts as first seen only while it lies within [`JOIN_WINDOW`] of the
//! largest key that topic has shown ([`super::first_seen`]); once the topic is past `key +
//! JOIN_WINDOW`, nothing more can join that key. Sequence numbers run in order, give or
//! take the link faults' reordering (at most
//! [`msr_shared::faults::MAX_DELAY_CYCLES`] = 64), so in every bench run the joins are
//! the same as over the whole run at once. What the queues and maps hold is bounded by
//! the window plus how far one topic runs ahead of another in the feed (a few messages
//! when fed in log order); [`MAX_KEY_SPAN`] caps it even for a topic that never comes.

use super::STEADY_WINDOW_S;
pub(crate) use super::envelope::Envelope;
use super::first_seen::{FirstSeen, Seen};
use super::latencies::Latencies;
pub(crate) use super::non_finite::NonFinite;
use crate::recording::run_data::{Message, SeqTally, TopicStats, topics};
use msr_shared::Scenario;
use msr_shared::config::TimeMode;
use msr_shared::histogram::Histogram;
use msr_shared::wire::{
    Command, ControllerStatus, ControllerTelemetry, PlantTruth, SensorFrame, amp, read,
};
use std::collections::{BTreeMap, HashMap, VecDeque};

pub use super::envelope::{ENVELOPE_BUCKETS, ENVELOPE_RAW};

/// The `kind` of the bench event that records, at a realtime run's start, how ready the
/// box is for real time (`{"source": "bench", "kind": BOX_READINESS_EVENT, "line": ...}`,
/// the one line of `msr-hil doctor`).
pub const BOX_READINESS_EVENT: &str = "box-readiness";
pub use super::first_seen::{JOIN_WINDOW, MAX_KEY_SPAN};
/// Most samples one 2 s ring keeps (a plant clock that stops would otherwise keep
/// everything in "the last 2 s"): 2 s at 64 kHz.
pub const RING_CAP: usize = 1 << 17;
/// Messages between two evictions of the join maps.
const EVICT_EVERY: u32 = 1024;

/// The controller's values the figures draw, per cycle.
#[derive(Debug, Clone, Copy)]
struct CtrlValues {
    tau_c: [f64; 2],
    tau_a: [f64; 2],
    xrd1: f64,
    theta_dk: f64,
    theta_r: [f64; 10],
}

/// The figures' series, as envelopes over the whole run.
#[derive(Debug, Clone, Default, PartialEq)]
pub(crate) struct Envelopes {
    pub em: Envelope,
    pub er1: Envelope,
    pub er2: Envelope,
    pub tau_c: [Envelope; 2],
    pub tau_a: [Envelope; 2],
    pub xrd1: Envelope,
    pub theta_dk: Envelope,
    pub theta_r: [Envelope; 10],
    pub xr1: Envelope,
    pub xm: Envelope,
    pub force: Envelope,
}

impl Envelopes {
    fn ctrl(&mut self, t: f64, v: &CtrlValues) {
        for j in 0..2 {
            self.tau_c[j].push(t, v.tau_c[j]);
            self.tau_a[j].push(t, v.tau_a[j]);
        }
        self.xrd1.push(t, v.xrd1);
        self.theta_dk.push(t, v.theta_dk);
        for (e, &v) in self.theta_r.iter_mut().zip(&v.theta_r) {
            e.push(t, v);
        }
    }

    fn all(&self) -> impl Iterator<Item = &Envelope> {
        [&self.em, &self.er1, &self.er2, &self.xrd1, &self.theta_dk]
            .into_iter()
            .chain(&self.tau_c)
            .chain(&self.tau_a)
            .chain(&self.theta_r)
            .chain([&self.xr1, &self.xm, &self.force])
    }
}

/// One plant truth in the 2 s rings: plant time, em, and whether it was in contact.
#[derive(Debug, Clone, Copy, PartialEq)]
pub(crate) struct PlantSample {
    pub t: f64,
    pub em: f64,
    pub contact: bool,
}

/// One matched tip-error sample: plant time, er1, er2.
#[derive(Debug, Clone, Copy, PartialEq)]
pub(crate) struct ErSample {
    pub t: f64,
    pub er1: f64,
    pub er2: f64,
}

/// What the plant truth showed over the run.
#[derive(Debug, Clone, Copy, Default, PartialEq)]
pub(crate) struct PlantFacts {
    pub first_t: f64,
    pub last_t: f64,
    pub first_contact_s: Option<f64>,
    pub impact_force_peak: f64,
    pub amp_torque_peak: [f64; 2],
    /// Plant time and fault bits of the first latched amplifier fault.
    pub amp_fault: Option<(f64, u32)>,
}

/// What the controller telemetry showed over the run.
#[derive(Debug, Clone, Copy, Default, PartialEq)]
pub(crate) struct CtrlFacts {
    pub records: u64,
    pub first_law: u32,
    pub last: LastCycle,
    /// The last safe-stop status any record showed.
    pub last_safe_stop: Option<ControllerStatus>,
    pub torque_computed_peak: [f64; 2],
    pub torque_applied_peak: [f64; 2],
    pub saturated: u64,
    pub late_reads: u64,
    pub old_window_reads: u64,
}

/// The fields of the last telemetry record the summary reports.
#[derive(Debug, Clone, Copy, Default, PartialEq)]
pub(crate) struct LastCycle {
    pub theta_dk: f64,
    pub theta_r: [f64; 10],
    pub overruns: u64,
    pub status: u32,
}

/// What the events said.
#[derive(Debug, Clone, Default, PartialEq)]
pub(crate) struct EventFacts {
    pub count: u64,
    /// The last controller stop event: its status and whether it was a safe stop.
    pub controller_stop: Option<(String, bool)>,
    /// The first safe-stop event's reason.
    pub safe_stop: Option<String>,
    /// The last plant-daemon stop event.
    pub plant_stop: Option<serde_json::Value>,
    /// What the controller announced of its law in its first start event: the law's
    /// name and whether it adapts estimates (`None`: not said, as in older recordings).
    pub announced_law: Option<(String, Option<bool>)>,
    /// The first RT report of each source: the `rt` object of its start event, or its
    /// `rt` event.
    pub rt_reports: BTreeMap<String, serde_json::Value>,
    /// The bench's box-readiness line (`msr-hil doctor`'s), recorded at a realtime run's
    /// start.
    pub box_readiness: Option<String>,
    /// The page faults the real-time loops reported (their last `page_faults` events).
    pub page_faults: super::page_faults::LoopPageFaults,
}

/// Timed controller cycles (those whose frame's plant time is known): count, first and
/// last plant time.
#[derive(Debug, Clone, Copy, Default, PartialEq)]
pub(crate) struct Timed {
    pub count: u64,
    pub first: f64,
    pub last: f64,
}

/// The analysis of a finished run: everything [`super::Summary`] and the figures are
/// computed from, in bounded memory. Made by [`Analyzer::finish`].
#[derive(Debug, Clone)]
pub struct Analysis {
    pub(crate) scenario: Option<Scenario>,
    pub(crate) topics: BTreeMap<&'static str, TopicStats>,
    pub(crate) plant: Option<PlantFacts>,
    pub(crate) ctrl: Option<CtrlFacts>,
    pub(crate) events: EventFacts,
    pub(crate) commands_sent: u64,
    pub(crate) timed: Option<Timed>,
    pub(crate) em_final: Option<f64>,
    pub(crate) er_final: Option<(f64, f64)>,
    /// Plant samples of the last 2 s (and up to [`RING_CAP`]), in order.
    pub(crate) plant_tail: VecDeque<PlantSample>,
    /// Matched error samples of the last 2 s, in order.
    pub(crate) er_tail: VecDeque<ErSample>,
    /// Plant samples of the first 2 s.
    pub(crate) plant_head: Vec<PlantSample>,
    /// Matched error samples of the first 2 s.
    pub(crate) er_head: Vec<ErSample>,
    pub(crate) envelopes: Envelopes,
    pub(crate) latencies: Latencies,
    /// Most samples, keys and queue entries the analyzer held at once.
    pub(crate) peak_retained: usize,
    /// CLOCK_MONOTONIC send stamps of the first and the last sensor frame, ns.
    pub(crate) frame_stamps: Option<(u64, u64)>,
    /// The values that were not finite, per field. A plant truth whose plant time is not
    /// finite has no place in time: it is counted here and in its topic, and left out of
    /// everything timed (facts, rings, envelopes, joins); other non-finite values are
    /// left out of the peaks and the figures.
    pub(crate) non_finite: NonFinite,
}

impl Analysis {
    /// The analysis of a run held in memory (its messages in log order).
    pub fn of_run(run: &crate::recording::run_data::RunData) -> Analysis {
        let mut a = Analyzer::new(run.scenario.clone());
        run.for_each_message(|m| a.push(m));
        a.finish()
    }

    /// Wall time from the first sensor frame's send to the last one's, s: the plant's loop
    /// (in lockstep the whole run of both processes, without their start-up and exit).
    /// None without two frames.
    pub fn loop_wall_s(&self) -> Option<f64> {
        self.frame_stamps
            .filter(|(first, last)| last > first)
            .map(|(first, last)| (last - first) as f64 * 1e-9)
    }

    /// Messages and sequence gaps per topic.
    pub fn topics(&self) -> &BTreeMap<&'static str, TopicStats> {
        &self.topics
    }

    /// The scenario the run used, if it was recorded.
    pub fn scenario(&self) -> Option<&Scenario> {
        self.scenario.as_ref()
    }

    /// The first RT report of `source` ("controller", "plant-daemon"): the `rt` object of
    /// its start event or its `rt` event; `Null` if it sent none.
    pub fn rt_report(&self, source: &str) -> serde_json::Value {
        self.events
            .rt_reports
            .get(source)
            .cloned()
            .unwrap_or(serde_json::Value::Null)
    }

    /// Whether two analyses give the same summary and figures: equal in everything but
    /// [`Analysis::peak_retained`] (which depends on how the topics were interleaved).
    pub fn same_result(&self, other: &Analysis) -> bool {
        let hist = |a: &Histogram, b: &Histogram| {
            a.percentiles() == b.percentiles() && a.buckets() == b.buckets()
        };
        let (l, m) = (&self.latencies, &other.latencies);
        self.scenario == other.scenario
            && self.topics == other.topics
            && self.plant == other.plant
            && self.ctrl == other.ctrl
            && self.events == other.events
            && self.commands_sent == other.commands_sent
            && self.timed == other.timed
            && self.em_final == other.em_final
            && self.er_final == other.er_final
            && self.plant_tail == other.plant_tail
            && self.er_tail == other.er_tail
            && self.plant_head == other.plant_head
            && self.er_head == other.er_head
            && self.envelopes == other.envelopes
            && hist(&l.wake_lateness, &m.wake_lateness)
            && hist(&l.compute, &m.compute)
            && hist(&l.sensor_to_command, &m.sensor_to_command)
            && hist(&l.sample_age, &m.sample_age)
            && hist(&l.command_transport, &m.command_transport)
            && hist(&l.sensor_transport, &m.sensor_transport)
            && hist(&l.period_jitter, &m.period_jitter)
            && l.early_wakes == m.early_wakes
            && self.non_finite == other.non_finite
    }

    /// The most samples, keys and queue entries the analyzer held at any time while it
    /// took the run: bounded whatever the run's length (the tests check it).
    pub fn peak_retained(&self) -> usize {
        self.peak_retained
    }
}

struct PlantWait {
    seq: u64,
    t: f64,
    xr1: f64,
    er2: f64,
}

struct CtrlWait {
    key: u64,
    values: CtrlValues,
}

/// Takes a run's messages one at a time ([`Analyzer::push`]), each topic in its own order
/// and the topics interleaved in any way, and gives the [`Analysis`]. See the module
/// documentation.
pub struct Analyzer {
    a: Analysis,
    xmd: f64,
    xrd2: f64,
    period_ns: Option<i64>,
    tallies: [SeqTally; 4],
    // First occurrences per topic: plant seq, controller sensor_seq, sensor seq, and the
    // plant's command_seq.
    plant_seen: FirstSeen,
    ctrl_seen: FirstSeen,
    sensor_seen: FirstSeen,
    applied_seen: FirstSeen,
    /// First reader of each frame: sensor seq → its xrd1.
    first_reader: HashMap<u64, f64>,
    /// First plant truth of each seq: its plant time.
    plant_time: HashMap<u64, f64>,
    /// First sensor frame of each seq: its plant time.
    frame_time: HashMap<u64, f64>,
    /// Last sensor frame of each seq: its send stamp.
    frame_sent: HashMap<u64, u64>,
    /// Plant truths waiting for the first reader of their frame.
    plant_wait: VecDeque<PlantWait>,
    /// Cycles waiting for the plant time of their frame.
    ctrl_wait: VecDeque<CtrlWait>,
    /// First readers waiting for the last send stamp of their frame: (seq, read_ns).
    read_wait: VecDeque<(u64, u64)>,
    /// The previous cycle, for the period jitter: (seq, deadline_ns, read_ns).
    prev_cycle: Option<(u64, u64, u64)>,
    since_evict: u32,
}

impl Analyzer {
    /// An analyzer for a run of `scenario` (`None`: not recorded; the summary then fails
    /// with [`super::AnalysisError::MissingScenario`], the figures use the paper's set
    /// points).
    pub fn new(scenario: Option<Scenario>) -> Self {
        let (xmd, xrd2) = match &scenario {
            Some(sc) => (sc.controller.xmd, sc.controller.xrd2),
            None => (msr_shared::constants::XMD_M, msr_shared::constants::XRD2_M),
        };
        let period_ns = scenario
            .as_ref()
            .map(|sc| msr_shared::clock::secs_to_ns(sc.timing.control_period_s) as i64);
        Self {
            a: Analysis {
                scenario,
                topics: BTreeMap::new(),
                plant: None,
                ctrl: None,
                events: EventFacts::default(),
                commands_sent: 0,
                timed: None,
                em_final: None,
                er_final: None,
                plant_tail: VecDeque::new(),
                er_tail: VecDeque::new(),
                plant_head: Vec::new(),
                er_head: Vec::new(),
                envelopes: Envelopes::default(),
                latencies: Latencies::new(),
                peak_retained: 0,
                frame_stamps: None,
                non_finite: NonFinite::default(),
            },
            xmd,
            xrd2,
            period_ns,
            tallies: [SeqTally::default(); 4],
            plant_seen: FirstSeen::new(),
            ctrl_seen: FirstSeen::new(),
            sensor_seen: FirstSeen::new(),
            applied_seen: FirstSeen::new(),
            first_reader: HashMap::new(),
            plant_time: HashMap::new(),
            frame_time: HashMap::new(),
            frame_sent: HashMap::new(),
            plant_wait: VecDeque::new(),
            ctrl_wait: VecDeque::new(),
            read_wait: VecDeque::new(),
            prev_cycle: None,
            since_evict: 0,
        }
    }

    /// Takes one message.
    pub fn push(&mut self, m: Message<'_>) {
        match m {
            Message::Sensor(f) => self.sensor(f),
            Message::Command(c) => self.command(c),
            Message::Controller(c) => self.controller(c),
            Message::Plant(p) => self.plant(p),
            Message::Event(e) => self.event(e),
            // For the re-simulation; nothing the analysis reports.
            Message::Link(_) => {}
        }
        self.resolve(false);
        self.since_evict += 1;
        if self.since_evict >= EVICT_EVERY {
            self.since_evict = 0;
            self.evict();
            self.a.peak_retained = self.a.peak_retained.max(self.retained());
        }
    }

    /// Samples, keys and queue entries held now.
    pub fn retained(&self) -> usize {
        let a = &self.a;
        a.plant_tail.len()
            + a.er_tail.len()
            + a.plant_head.len()
            + a.er_head.len()
            + a.envelopes.all().map(Envelope::retained).sum::<usize>()
            + self.first_reader.len()
            + self.plant_time.len()
            + self.frame_time.len()
            + self.frame_sent.len()
            + self.plant_wait.len()
            + self.ctrl_wait.len()
            + self.read_wait.len()
    }

    /// Resolves everything still waiting (every topic has ended) and gives the analysis.
    pub fn finish(mut self) -> Analysis {
        self.a.peak_retained = self.a.peak_retained.max(self.retained());
        self.resolve(true);
        let names = [
            topics::SENSOR,
            topics::COMMAND,
            topics::CONTROLLER,
            topics::PLANT,
        ];
        for (name, t) in names.iter().zip(&self.tallies) {
            self.a.topics.insert(name, t.stats());
        }
        self.a.topics.insert(
            topics::EVENTS,
            TopicStats {
                messages: self.a.events.count,
                gaps: 0,
            },
        );
        let c = self.tallies[1].stats();
        self.a.commands_sent = c.messages + c.gaps;
        self.a
    }

    fn sensor(&mut self, f: &SensorFrame) {
        self.tallies[0].note(f.header.seq);
        self.a.non_finite.check(f);
        let stamp = f.header.stamp_ns;
        let (first, last) = self.a.frame_stamps.get_or_insert((stamp, stamp));
        *first = (*first).min(stamp);
        *last = (*last).max(stamp);
        let seq = f.header.seq;
        match self.sensor_seen.note(seq) {
            Seen::First => {
                self.frame_time.insert(seq, f.plant_time_ns as f64 * 1e-9);
                self.frame_sent.insert(seq, f.header.stamp_ns);
            }
            Seen::Again => {
                self.frame_sent.insert(seq, f.header.stamp_ns);
            }
            Seen::Stale => {}
        }
    }

    fn command(&mut self, c: &Command) {
        self.tallies[1].note(c.header.seq);
        self.a.non_finite.check(c);
    }

    fn plant(&mut self, p: &PlantTruth) {
        self.tallies[3].note(p.header.seq);
        self.a.non_finite.check(p);
        // Sensor to command, once per distinct command (its first plant truth).
        let first_apply = self.applied_seen.note(p.command_seq) == Seen::First;
        if first_apply && p.command_seq != u64::MAX && p.command_applied_ns != 0 {
            let l = &mut self.a.latencies;
            l.sensor_to_command
                .record(p.command_applied_ns.saturating_sub(p.command_sample_ns));
            if p.command_received_ns != 0 && p.command_sent_ns != 0 {
                l.command_transport
                    .record(p.command_received_ns.saturating_sub(p.command_sent_ns));
            }
        }
        let t = p.time_s;
        if !t.is_finite() {
            // No place in time (counted in `non_finite`); its frame's cycles take the
            // frame's own plant time.
            self.plant_seen.note(p.header.seq);
            return;
        }
        let contact = p.contact_force > 0.0;
        let facts = self.a.plant.get_or_insert(PlantFacts {
            first_t: t,
            ..PlantFacts::default()
        });
        facts.last_t = t;
        if contact && facts.first_contact_s.is_none() {
            facts.first_contact_s = Some(t);
        }
        peak(&mut facts.impact_force_peak, p.contact_force);
        for j in 0..2 {
            peak(&mut facts.amp_torque_peak[j], p.tau_applied[j]);
        }
        let bits = p.amp_status[0] | p.amp_status[1];
        if bits & amp::FAULT != 0 && facts.amp_fault.is_none() {
            facts.amp_fault = Some((t, bits));
        }
        let t0 = facts.first_t;
        let em = self.xmd - p.xm;
        self.a.em_final = Some(em);
        let s = PlantSample { t, em, contact };
        if t >= t0 && t <= t0 + 2.0 && self.a.plant_head.len() < RING_CAP {
            self.a.plant_head.push(s);
        }
        ring_push(&mut self.a.plant_tail, s, |s| s.t);
        let e = &mut self.a.envelopes;
        e.em.push(t, em);
        e.xr1.push(t, p.xr[0]);
        e.xm.push(t, p.xm);
        e.force.push(t, p.contact_force);
        // Joins: this truth's plant time for the cycles that read its frame, and its
        // true tip position for the first of them.
        let seq = p.header.seq;
        let seen = self.plant_seen.note(seq);
        if seen == Seen::First {
            self.plant_time.insert(seq, t);
        }
        if seen != Seen::Stale {
            self.plant_wait.push_back(PlantWait {
                seq,
                t,
                xr1: p.xr[0],
                er2: self.xrd2 - p.xr[1],
            });
        }
    }

    fn controller(&mut self, c: &ControllerTelemetry) {
        self.tallies[2].note(c.header.seq);
        self.a.non_finite.check(c);
        let facts = self.a.ctrl.get_or_insert(CtrlFacts {
            first_law: c.law,
            ..CtrlFacts::default()
        });
        facts.records += 1;
        facts.last = LastCycle {
            theta_dk: c.theta_dk,
            theta_r: c.theta_r,
            overruns: c.overruns,
            status: c.status,
        };
        if let Some(s) = ControllerStatus::from_code(c.status).filter(|s| s.is_safe_stop()) {
            facts.last_safe_stop = Some(s);
        }
        for j in 0..2 {
            peak(&mut facts.torque_computed_peak[j], c.tau_computed[j]);
            peak(&mut facts.torque_applied_peak[j], c.tau_applied[j]);
        }
        if c.tau_applied != c.tau_computed {
            facts.saturated += 1;
        }
        let flag = |bit: u16| c.read_flags & u32::from(bit) != 0;
        if flag(read::LATE | read::EARLY) && !flag(read::OLD_WINDOW) {
            facts.late_reads += 1;
        }
        if flag(read::OLD_WINDOW) {
            facts.old_window_reads += 1;
        }
        let l = &mut self.a.latencies;
        if c.wake_lateness_ns < 0 {
            l.early_wakes += 1;
        }
        l.wake_lateness.record_signed(c.wake_lateness_ns);
        l.compute.record(c.compute_ns);
        l.sample_age.record_signed(c.sample_age_ns);
        // Consecutive realtime cycles (deadline set) give one period each.
        if let (Some((seq, deadline, read_ns)), Some(t)) = (self.prev_cycle, self.period_ns)
            && c.deadline_ns != 0
            && deadline != 0
            && seq.checked_add(1) == Some(c.header.seq)
        {
            let actual = c.read_ns as i64 - read_ns as i64;
            l.period_jitter.record((actual - t).unsigned_abs());
        }
        self.prev_cycle = Some((c.header.seq, c.deadline_ns, c.read_ns));
        let key = c.sensor_seq;
        let seen = self.ctrl_seen.note(key);
        if seen == Seen::First {
            self.first_reader.insert(key, c.xrd1);
            self.read_wait.push_back((key, c.read_ns));
        }
        if seen != Seen::Stale {
            self.ctrl_wait.push_back(CtrlWait {
                key,
                values: CtrlValues {
                    tau_c: c.tau_computed,
                    tau_a: c.tau_applied,
                    xrd1: c.xrd1,
                    theta_dk: c.theta_dk,
                    theta_r: c.theta_r,
                },
            });
        }
    }

    fn event(&mut self, e: &serde_json::Value) {
        let f = &mut self.a.events;
        f.count += 1;
        let s = |k: &str| e.get(k).and_then(serde_json::Value::as_str);
        if s("source") == Some("controller")
            && s("kind") == Some("stop")
            && let Some(status) = s("status")
        {
            let safe = e
                .get("safe_stop")
                .and_then(serde_json::Value::as_bool)
                .unwrap_or(false);
            f.controller_stop = Some((status.to_string(), safe));
        }
        if s("source") == Some("controller")
            && s("kind") == Some("start")
            && f.announced_law.is_none()
            && let Some(law) = s("law")
        {
            let adapts = e.get("adapts").and_then(serde_json::Value::as_bool);
            f.announced_law = Some((law.to_string(), adapts));
        }
        if s("source") == Some("plant-daemon") && s("kind") == Some("stop") {
            f.plant_stop = Some(e.clone());
        }
        if s("source") == Some("bench")
            && s("kind") == Some(BOX_READINESS_EVENT)
            && let Some(line) = s("line")
        {
            f.box_readiness = Some(line.to_string());
        }
        if s("kind") == Some(msr_shared::page_faults::EVENT_KIND) {
            let n = |k: &str| e.get(k).and_then(serde_json::Value::as_u64);
            if let (Some(minor), Some(major)) = (n("minor"), n("major")) {
                let p = Some(msr_shared::page_faults::PageFaults { minor, major });
                match s("source") {
                    Some("controller") => f.page_faults.controller = p,
                    Some("plant-daemon") => f.page_faults.plant = p,
                    _ => {}
                }
            }
        }
        if let Some(source) = s("source")
            && !f.rt_reports.contains_key(source)
            && let Some(r) = rt_report_in(e)
        {
            f.rt_reports.insert(source.to_string(), r);
        }
        if f.safe_stop.is_none()
            && let Some(kind) = s("kind")
        {
            let k = kind.to_ascii_lowercase().replace('-', "_");
            if k == "safe_stop" || k == "safestop" {
                let reason = s("reason").or_else(|| s("status")).unwrap_or(kind);
                f.safe_stop = Some(reason.to_string());
            }
        }
    }

    /// Emits every queue entry at the front whose join is decided (`end`: all of them).
    fn resolve(&mut self, end: bool) {
        let cap = MAX_KEY_SPAN as usize;
        // Plant truths: matched with the first reader of their frame, or never.
        while let Some(w) = self.plant_wait.front() {
            let xrd1 = match self.first_reader.get(&w.seq) {
                Some(&x) => Some(x),
                None if end || self.ctrl_seen.settled(w.seq) || self.plant_wait.len() > cap => None,
                None => break,
            };
            let w = self.plant_wait.pop_front().expect("a front entry");
            if let Some(xrd1) = xrd1 {
                self.emit_er(ErSample {
                    t: w.t,
                    er1: xrd1 - w.xr1,
                    er2: w.er2,
                });
            }
        }
        // Cycles: the plant time of their frame's truth, else of the frame itself.
        while let Some(w) = self.ctrl_wait.front() {
            let over = end || self.ctrl_wait.len() > cap;
            let t = match self.plant_time.get(&w.key) {
                Some(&t) => Some(t),
                None if over || self.plant_seen.settled(w.key) => {
                    match self.frame_time.get(&w.key) {
                        Some(&t) => Some(t),
                        None if over || self.sensor_seen.settled(w.key) => None,
                        None => break,
                    }
                }
                None => break,
            };
            let w = self.ctrl_wait.pop_front().expect("a front entry");
            if let Some(t) = t {
                self.emit_ctrl(t, &w.values);
            }
        }
        // First readers: the last send stamp of their frame; only frames sent before the
        // read are a transport (a later one is the plant's record of a realtime read).
        while let Some(&(key, read_ns)) = self.read_wait.front() {
            if !(end || self.sensor_seen.settled(key) || self.read_wait.len() > cap) {
                break;
            }
            self.read_wait.pop_front();
            if let Some(&sent) = self.frame_sent.get(&key)
                && sent != 0
                && sent <= read_ns
            {
                self.a
                    .latencies
                    .sensor_transport
                    .record(read_ns.saturating_sub(sent));
            }
        }
    }

    fn emit_er(&mut self, s: ErSample) {
        let a = &mut self.a;
        a.er_final = Some((s.er1, s.er2));
        if let Some(p) = &a.plant
            && s.t >= p.first_t
            && s.t <= p.first_t + 2.0
            && a.er_head.len() < RING_CAP
        {
            a.er_head.push(s);
        }
        ring_push(&mut a.er_tail, s, |s| s.t);
        a.envelopes.er1.push(s.t, s.er1);
        a.envelopes.er2.push(s.t, s.er2);
    }

    fn emit_ctrl(&mut self, t: f64, v: &CtrlValues) {
        let timed = self.a.timed.get_or_insert(Timed {
            count: 0,
            first: t,
            last: t,
        });
        timed.count += 1;
        timed.last = t;
        self.a.envelopes.ctrl(t, v);
    }

    /// Drops the join entries nothing can ask for any more: below both the smallest key
    /// still new to the topic that asks, and the smallest key waiting in its queue (and
    /// never more than [`MAX_KEY_SPAN`] behind the newest key of their own topic).
    fn evict(&mut self) {
        fn keep_from<V>(m: &mut HashMap<u64, V>, lo: u64) {
            if m.keys().any(|&k| k < lo) {
                m.retain(|&k, _| k >= lo);
            }
        }
        let min = |it: &mut dyn Iterator<Item = u64>| it.min().unwrap_or(u64::MAX);
        let plant_lo = min(&mut self.plant_wait.iter().map(|w| w.seq))
            .min(self.plant_seen.lowest_open())
            .max(self.ctrl_seen.lowest_kept());
        keep_from(&mut self.first_reader, plant_lo);
        let ctrl_lo =
            min(&mut self.ctrl_wait.iter().map(|w| w.key)).min(self.ctrl_seen.lowest_open());
        keep_from(
            &mut self.plant_time,
            ctrl_lo.max(self.plant_seen.lowest_kept()),
        );
        keep_from(
            &mut self.frame_time,
            ctrl_lo.max(self.sensor_seen.lowest_kept()),
        );
        let read_lo = min(&mut self.read_wait.iter().map(|w| w.0))
            .min(self.ctrl_seen.lowest_open())
            .max(self.sensor_seen.lowest_kept());
        keep_from(&mut self.frame_sent, read_lo);
    }
}

/// Largest |v| so far, ignoring non-finite values.
#[inline]
fn peak(p: &mut f64, v: f64) {
    if v.is_finite() {
        *p = p.max(v.abs());
    }
}

/// Appends `s` to a ring of the last [`STEADY_WINDOW_S`] (by `t` of the newest sample)
/// holding at most [`RING_CAP`] samples.
#[inline]
fn ring_push<T>(ring: &mut VecDeque<T>, s: T, t: impl Fn(&T) -> f64) {
    let from = t(&s) - STEADY_WINDOW_S;
    ring.push_back(s);
    while ring.len() > RING_CAP || ring.front().is_some_and(|f| t(f) < from) {
        ring.pop_front();
    }
}

/// Whether the scenario of an analysis ran in realtime.
pub(crate) fn realtime(a: &Analysis) -> bool {
    a.scenario
        .as_ref()
        .is_some_and(|s| s.mode == TimeMode::Realtime)
}

/// The RT report an event carries: the `rt` object of a `start` event, or an `rt` event
/// itself (the controller always sends one; the plant daemon when the report does not fit
/// its start event).
pub fn rt_report_in(e: &serde_json::Value) -> Option<serde_json::Value> {
    match e.get("kind").and_then(serde_json::Value::as_str) {
        Some("start") => e.get("rt").filter(|r| r.is_object()).cloned(),
        Some("rt") => Some(e.clone()),
        _ => None,
    }
}

/// The first RT report `source` put in `events` ([`rt_report_in`]); `Null` if it sent none.
pub fn rt_of(events: &[serde_json::Value], source: &str) -> serde_json::Value {
    events
        .iter()
        .filter(|e| e.get("source").and_then(serde_json::Value::as_str) == Some(source))
        .find_map(rt_report_in)
        .unwrap_or(serde_json::Value::Null)
}
