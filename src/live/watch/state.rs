//! What `msr-hil watch` knows about the bench it watches, updated from the samples and
//! independent of how it is drawn (the full-screen [`view`](super::view) and the
//! [`plain`](super::plain) line both read a [`Dashboard`]). Memory is bounded: the last
//! few events and fixed-size histories for the sparklines.

use crate::live::{TapSink, is_final};
use msr_shared::wire::{ControllerTelemetry, EventRecord, PlantTruth};
use std::collections::VecDeque;
use std::time::Duration;

/// Width of one sparkline bin, of the viewer's clock.
pub const HISTORY_BIN: Duration = Duration::from_millis(50);
/// [`HISTORY_BIN`] in seconds.
pub const HISTORY_BIN_S: f64 = 0.05;
/// Bins kept per history: [`HISTORY_BINS`] × [`HISTORY_BIN`] = 10 s.
pub const HISTORY_BINS: usize = 200;
/// Events kept for the dashboard.
pub const EVENTS_KEPT: usize = 8;
/// Longest event summary, characters.
pub const EVENT_SUMMARY_CHARS: usize = 120;

/// The peak of a value per [`HISTORY_BIN_S`] bin over the last [`HISTORY_BINS`] bins of the
/// viewer's clock, oldest first. A bin with no sample is `None` (drawn as a gap). Fixed
/// capacity: it never grows after construction.
#[derive(Debug, Clone)]
pub struct History {
    bins: VecDeque<Option<f64>>,
    /// Index (time / bin width) of the newest bin.
    newest: Option<u64>,
}

impl Default for History {
    fn default() -> Self {
        Self {
            bins: VecDeque::with_capacity(HISTORY_BINS),
            newest: None,
        }
    }
}

impl History {
    fn bin_of(at: Duration) -> u64 {
        (at.as_nanos() / HISTORY_BIN.as_nanos()) as u64
    }

    /// Moves the newest bin up to the clock `at`, with empty bins for the time that had no
    /// sample, so the sparkline scrolls when the samples stop. Does nothing before the
    /// first sample or for a clock that went back.
    pub fn advance(&mut self, at: Duration) {
        let Some(newest) = self.newest else { return };
        let bin = Self::bin_of(at);
        if bin <= newest {
            return;
        }
        let steps = bin - newest;
        if steps as usize >= HISTORY_BINS {
            self.bins.clear();
        }
        for _ in 0..steps.min(HISTORY_BINS as u64) {
            if self.bins.len() == HISTORY_BINS {
                self.bins.pop_front();
            }
            self.bins.push_back(None);
        }
        self.newest = Some(bin);
    }

    /// Takes one sample `v` (a magnitude, ≥ 0) seen at the viewer's clock `at`. A
    /// non-finite value is ignored.
    pub fn record(&mut self, at: Duration, v: f64) {
        if !v.is_finite() {
            return;
        }
        if self.newest.is_none() {
            self.newest = Some(Self::bin_of(at));
            self.bins.push_back(None);
        }
        self.advance(at);
        if let Some(last) = self.bins.back_mut() {
            *last = Some(last.map_or(v, |p| p.max(v)));
        }
    }

    /// The bins, oldest first.
    pub fn bins(&self) -> impl DoubleEndedIterator<Item = Option<f64>> + ExactSizeIterator + '_ {
        self.bins.iter().copied()
    }

    /// Number of bins held (at most [`HISTORY_BINS`]).
    pub fn len(&self) -> usize {
        self.bins.len()
    }

    /// True before the first sample.
    pub fn is_empty(&self) -> bool {
        self.bins.is_empty()
    }

    /// The largest value held, if any.
    pub fn peak(&self) -> Option<f64> {
        self.bins.iter().flatten().copied().reduce(f64::max)
    }
}

/// Where the viewer is in its life.
#[derive(Debug, Clone, PartialEq)]
pub enum Phase {
    /// The bench's services are not there yet.
    Waiting {
        /// Time waited so far.
        waited: Duration,
        /// How long it waits in all (`--wait`).
        timeout: Duration,
        /// What it looks for, in words (the service names).
        looking_for: String,
    },
    /// Subscribed to the bench.
    Watching {
        /// Reading the realtime run's viewers' relay (true) or the bench's own services.
        relayed: bool,
    },
    /// The run has ended (a final status, or the controller's publisher has gone).
    Ended,
}

/// Rates and worst times over the last refresh window.
#[derive(Debug, Clone, Copy, Default, PartialEq)]
pub struct Window {
    /// Telemetry records per second.
    pub ctrl_hz: f64,
    /// Plant truths per second.
    pub plant_hz: f64,
    /// Worst wake lateness, ns.
    pub worst_lateness_ns: i64,
    /// Worst compute time, ns.
    pub worst_compute_ns: u64,
}

/// Counts since the last refresh.
#[derive(Debug, Clone, Copy, Default)]
struct Counts {
    ctrl: u64,
    plant: u64,
    worst_lateness_ns: Option<i64>,
    worst_compute_ns: u64,
}

/// What the dashboard shows, updated from the samples.
#[derive(Debug, Clone)]
pub struct Dashboard {
    /// The bench instance watched.
    pub instance: String,
    /// Waiting, watching or ended.
    pub phase: Phase,
    /// Last controller telemetry.
    pub ctrl: Option<ControllerTelemetry>,
    /// Last plant truth.
    pub plant: Option<PlantTruth>,
    /// Rates and worst times of the last completed refresh window (none before the first).
    pub window: Option<Window>,
    counts: Counts,
    /// Summaries of the last [`EVENTS_KEPT`] events, oldest first.
    pub events: VecDeque<String>,
    /// Events seen in all.
    pub events_seen: u64,
    /// |em| per bin, m.
    pub em_history: History,
    /// Contact force per bin, N.
    pub force_history: History,
    /// The viewer's clock (time since it started), set before each drain.
    clock: Duration,
}

impl Dashboard {
    /// An empty dashboard for `instance`, in `phase`.
    pub fn new(instance: &str, phase: Phase) -> Self {
        Self {
            instance: instance.to_string(),
            phase,
            ctrl: None,
            plant: None,
            window: None,
            counts: Counts::default(),
            events: VecDeque::with_capacity(EVENTS_KEPT),
            events_seen: 0,
            em_history: History::default(),
            force_history: History::default(),
            clock: Duration::ZERO,
        }
    }

    /// Sets the viewer's clock the next samples are binned at.
    pub fn set_clock(&mut self, now: Duration) {
        self.clock = now;
    }

    /// True once a final status has been seen or the phase is [`Phase::Ended`].
    pub fn ended(&self) -> bool {
        self.phase == Phase::Ended || self.ctrl.is_some_and(|c| is_final(c.status))
    }

    /// Takes one telemetry record.
    pub fn on_ctrl(&mut self, t: &ControllerTelemetry) {
        self.ctrl = Some(*t);
        self.counts.ctrl += 1;
        self.counts.worst_lateness_ns = Some(
            self.counts
                .worst_lateness_ns
                .map_or(t.wake_lateness_ns, |w| w.max(t.wake_lateness_ns)),
        );
        self.counts.worst_compute_ns = self.counts.worst_compute_ns.max(t.compute_ns);
        self.em_history.record(self.clock, t.em.abs());
    }

    /// Takes one plant truth.
    pub fn on_plant(&mut self, p: &PlantTruth) {
        self.plant = Some(*p);
        self.counts.plant += 1;
        self.force_history.record(self.clock, p.contact_force.abs());
    }

    /// Takes one event's JSON text.
    pub fn on_event(&mut self, text: &str) {
        if self.events.len() == EVENTS_KEPT {
            self.events.pop_front();
        }
        self.events.push_back(summarize_event(text));
        self.events_seen += 1;
    }

    /// Closes the refresh window of `dt` seconds: its rates and worst times become
    /// [`Dashboard::window`], and the histories scroll to the clock.
    pub fn refresh(&mut self, dt: f64) {
        let rate = |n: u64| n as f64 / dt.max(1e-3);
        self.window = Some(Window {
            ctrl_hz: rate(self.counts.ctrl),
            plant_hz: rate(self.counts.plant),
            worst_lateness_ns: self.counts.worst_lateness_ns.unwrap_or(0),
            worst_compute_ns: self.counts.worst_compute_ns,
        });
        self.counts = Counts::default();
        self.em_history.advance(self.clock);
        self.force_history.advance(self.clock);
    }

    /// The events seen after the first `seen` (of [`Dashboard::events_seen`]): how many of
    /// those are no longer kept, and the kept ones, oldest first.
    pub fn events_after(&self, seen: u64) -> (u64, impl Iterator<Item = &str>) {
        let new = self.events_seen.saturating_sub(seen);
        let kept = (new as usize).min(self.events.len());
        let lost = new - kept as u64;
        let skip = self.events.len() - kept;
        (lost, self.events.iter().skip(skip).map(String::as_str))
    }
}

impl TapSink for Dashboard {
    fn controller(&mut self, t: &ControllerTelemetry) {
        self.on_ctrl(t);
    }
    fn plant(&mut self, p: &PlantTruth) {
        self.on_plant(p);
    }
    fn event(&mut self, e: &EventRecord) {
        self.on_event(e.text());
    }
}

/// A short summary of an event's JSON (`{"source":…,"kind":…,"t_ns":…,…}`): `source kind`
/// and its other fields as `key=value` (without `t_ns`), cut at
/// [`EVENT_SUMMARY_CHARS`] characters. Text that is not such JSON is cut as it is.
pub fn summarize_event(text: &str) -> String {
    let mut s = match serde_json::from_str::<serde_json::Value>(text) {
        Ok(serde_json::Value::Object(m)) => {
            let word = |k: &str| match m.get(k) {
                Some(serde_json::Value::String(s)) => s.clone(),
                Some(v) => v.to_string(),
                None => String::new(),
            };
            let mut s = format!("{} {}", word("source"), word("kind"))
                .trim()
                .to_string();
            for (k, v) in &m {
                if matches!(k.as_str(), "source" | "kind" | "t_ns") {
                    continue;
                }
                let v = match v {
                    serde_json::Value::String(s) => s.clone(),
                    v => v.to_string(),
                };
                s.push_str(&format!(" {k}={v}"));
                if s.chars().count() > EVENT_SUMMARY_CHARS {
                    break;
                }
            }
            s
        }
        _ => text.trim().to_string(),
    };
    if s.chars().count() > EVENT_SUMMARY_CHARS {
        s = s.chars().take(EVENT_SUMMARY_CHARS - 1).collect();
        s.push('…');
    }
    s
}

#[cfg(test)]
mod tests {
    use super::*;

    fn at(s: f64) -> Duration {
        Duration::from_nanos((s * 1e9).round() as u64)
    }

    #[test]
    fn the_bin_constants_agree() {
        assert_eq!(HISTORY_BIN.as_secs_f64(), HISTORY_BIN_S);
    }

    #[test]
    fn history_keeps_the_peak_per_bin_and_is_bounded() {
        let mut h = History::default();
        assert!(h.is_empty() && h.peak().is_none());
        h.record(at(0.0), 1.0);
        h.record(at(0.01), 3.0);
        h.record(at(0.02), 2.0);
        assert_eq!(h.bins().collect::<Vec<_>>(), vec![Some(3.0)]);
        // Two bins later: one gap, then the new bin.
        h.record(at(0.12), 5.0);
        assert_eq!(
            h.bins().collect::<Vec<_>>(),
            vec![Some(3.0), None, Some(5.0)]
        );
        // Far more than the capacity, one sample per bin: never more than HISTORY_BINS.
        for i in 0..(3 * HISTORY_BINS) {
            h.record(at(1.0 + i as f64 * HISTORY_BIN_S), i as f64);
            assert!(h.len() <= HISTORY_BINS);
        }
        assert_eq!(h.len(), HISTORY_BINS);
        assert_eq!(h.bins().last(), Some(Some((3 * HISTORY_BINS - 1) as f64)));
        assert_eq!(h.peak(), Some((3 * HISTORY_BINS - 1) as f64));
        // NaN is ignored.
        h.record(at(100.0), f64::NAN);
        assert_eq!(h.peak(), Some((3 * HISTORY_BINS - 1) as f64));
    }

    #[test]
    fn history_scrolls_with_empty_bins_when_samples_stop() {
        let mut h = History::default();
        h.advance(at(5.0));
        assert!(h.is_empty(), "nothing before the first sample");
        h.record(at(1.0), 2.0);
        h.advance(at(1.2));
        assert_eq!(
            h.bins().collect::<Vec<_>>(),
            vec![Some(2.0), None, None, None, None]
        );
        // A jump past the whole horizon leaves only gaps, still bounded.
        h.advance(at(100.0));
        assert_eq!(h.len(), HISTORY_BINS);
        assert_eq!(h.peak(), None);
        // A clock that went back changes nothing.
        h.advance(at(50.0));
        assert_eq!(h.len(), HISTORY_BINS);
    }

    #[test]
    fn refresh_computes_rates_and_resets_the_window() {
        let mut d = Dashboard::new("x", Phase::Watching { relayed: true });
        let t = ControllerTelemetry {
            wake_lateness_ns: -5_000,
            compute_ns: 7_000,
            em: -0.002,
            ..Default::default()
        };
        for _ in 0..10 {
            d.on_ctrl(&t);
        }
        d.on_plant(&PlantTruth {
            contact_force: 4.0,
            ..Default::default()
        });
        d.refresh(0.5);
        let w = d.window.unwrap();
        assert_eq!((w.ctrl_hz, w.plant_hz), (20.0, 2.0));
        // All wakes early: the worst is the least early, not 0.
        assert_eq!((w.worst_lateness_ns, w.worst_compute_ns), (-5_000, 7_000));
        assert_eq!(d.em_history.peak(), Some(0.002));
        assert_eq!(d.force_history.peak(), Some(4.0));
        d.refresh(0.5);
        assert_eq!(d.window.unwrap(), Window::default());
    }

    #[test]
    fn events_are_summarized_bounded_and_counted() {
        let mut d = Dashboard::new("x", Phase::Watching { relayed: false });
        let long = format!(
            r#"{{"source":"controller","kind":"tuning","t_ns":123,"cycle":42,"changes":{{"k2":0.8}},"note":"{}"}}"#,
            "x".repeat(400)
        );
        d.on_event(&long);
        assert!(
            d.events[0].starts_with("controller tuning "),
            "{}",
            d.events[0]
        );
        assert!(d.events[0].contains("cycle=42"), "{}", d.events[0]);
        assert!(!d.events[0].contains("t_ns"));
        assert_eq!(d.events[0].chars().count(), EVENT_SUMMARY_CHARS);
        for i in 0..20 {
            d.on_event(&format!(r#"{{"source":"plant","kind":"k{i}"}}"#));
        }
        assert_eq!(d.events.len(), EVENTS_KEPT);
        assert_eq!(d.events_seen, 21);
        let (lost, new) = d.events_after(18);
        assert_eq!(lost, 0);
        assert_eq!(
            new.collect::<Vec<_>>(),
            ["plant k17", "plant k18", "plant k19"]
        );
        let (lost, new) = d.events_after(0);
        assert_eq!(lost, 21 - EVENTS_KEPT as u64);
        assert_eq!(new.count(), EVENTS_KEPT);
        assert_eq!(d.events_after(21).1.count(), 0);
        assert_eq!(summarize_event("not json"), "not json");
    }
}
