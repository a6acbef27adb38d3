//! The plain form of `msr-hil watch` (`--plain`, or stdout not a terminal): one short line
//! per refresh with the key figures, and the events that are new since the line before,
//! briefly.

use super::state::Dashboard;
use msr_shared::wire::ControllerStatus;
use std::fmt::Write as _;

/// At most this many new events are named on one line; the rest are counted.
pub const EVENTS_PER_LINE: usize = 3;
/// Longest event summary on a plain line, characters.
pub const EVENT_CHARS: usize = 32;

/// The name of a telemetry status code.
pub fn status_name(code: u32) -> &'static str {
    ControllerStatus::from_code(code)
        .map(|s| s.name())
        .unwrap_or("?")
}

/// Writes lines for successive refreshes, remembering which events it has printed.
#[derive(Debug, Default)]
pub struct PlainLines {
    events_printed: u64,
}

impl PlainLines {
    /// True if `d` has events this writer has not printed.
    pub fn has_new_events(&self, d: &Dashboard) -> bool {
        d.events_seen > self.events_printed
    }

    /// Counts the first `seen` events as printed already.
    pub fn skip_events(&mut self, seen: u64) {
        self.events_printed = self.events_printed.max(seen);
    }

    /// The line for the dashboard's state now: the figures of the last refresh window,
    /// then the events seen since the previous line.
    pub fn line(&mut self, d: &Dashboard) -> String {
        let mut s = String::with_capacity(200);
        match (&d.ctrl, &d.plant) {
            (None, None) => {
                let _ = write!(s, "bench {:?}: no data yet", d.instance);
            }
            (c, p) => {
                if let Some(p) = p {
                    let _ = write!(s, "t {:.3} s  ", p.time_s);
                }
                if let Some(c) = c {
                    let _ = write!(s, "cycle {} {}  ", c.header.seq, status_name(c.status));
                }
                if let Some(w) = &d.window {
                    let _ = write!(
                        s,
                        "ctrl {:.0} Hz  plant {:.0} Hz  late {:.1} µs  compute {:.1} µs  ",
                        w.ctrl_hz,
                        w.plant_hz,
                        w.worst_lateness_ns as f64 / 1e3,
                        w.worst_compute_ns as f64 / 1e3
                    );
                }
                if let Some(c) = c {
                    let _ = write!(
                        s,
                        "overruns {}  em {:+.3} mm  contact {}  ",
                        c.overruns,
                        c.em * 1e3,
                        if c.contact > 0.5 { "yes" } else { "no" }
                    );
                }
                if let Some(p) = p {
                    let _ = write!(
                        s,
                        "force {:.2} N  faults {:#x}",
                        p.contact_force, p.active_faults
                    );
                }
            }
        }
        let (lost, new) = d.events_after(self.events_printed);
        let mut named = 0;
        let mut more = lost;
        for e in new {
            if named == EVENTS_PER_LINE {
                more += 1;
                continue;
            }
            s.push_str(if named == 0 { "  events: " } else { "; " });
            if e.chars().count() > EVENT_CHARS {
                s.extend(e.chars().take(EVENT_CHARS - 1));
                s.push('…');
            } else {
                s.push_str(e);
            }
            named += 1;
        }
        if more > 0 {
            let _ = write!(
                s,
                "{}+{more} more",
                if named == 0 { "  events: " } else { " " }
            );
        }
        self.events_printed = d.events_seen;
        s.trim_end().to_string()
    }
}

#[cfg(test)]
mod tests {
    use super::super::state::{EVENTS_KEPT, Phase};
    use super::*;
    use msr_shared::wire::{ControllerTelemetry, PlantTruth};

    /// A dashboard as it is in a run: telemetry, plant truth, a refresh window.
    fn busy() -> Dashboard {
        let mut d = Dashboard::new("bench1", Phase::Watching { relayed: true });
        let mut t = ControllerTelemetry {
            status: ControllerStatus::Running as u32,
            overruns: 12_345,
            em: -0.012_345,
            contact: 1.0,
            wake_lateness_ns: 123_456_789,
            compute_ns: 98_765_432,
            ..Default::default()
        };
        t.header.seq = 123_456_789;
        d.on_ctrl(&t);
        d.on_plant(&PlantTruth {
            time_s: 12_345.678,
            contact_force: -1234.56,
            active_faults: u64::MAX,
            ..Default::default()
        });
        d.refresh(0.000_1);
        d
    }

    #[test]
    fn the_line_is_short_and_has_the_key_figures() {
        let d = busy();
        let mut p = PlainLines::default();
        let l = p.line(&d);
        // Wide figures everywhere, still one short line.
        assert!(l.chars().count() <= 200, "{} chars: {l}", l.chars().count());
        assert!(!l.contains('\n'));
        for want in [
            "t 12345.678 s",
            "cycle 123456789 running",
            "ctrl 1000 Hz",
            "late 123456.8 µs",
            "compute 98765.4 µs",
            "overruns 12345",
            "em -12.345 mm",
            "contact yes",
            "force -1234.56 N",
            "faults 0xffffffffffffffff",
        ] {
            assert!(l.contains(want), "{want:?} missing from {l}");
        }
        assert!(!l.contains("events"), "{l}");
    }

    #[test]
    fn only_new_events_are_printed_briefly() {
        let mut d = busy();
        let mut p = PlainLines::default();
        let long = format!(
            r#"{{"source":"controller","kind":"tuning","t_ns":1,"changes":{{"{}":1}}}}"#,
            "k".repeat(1500)
        );
        d.on_event(&long);
        d.on_event(r#"{"source":"plant","kind":"fault","name":"drop"}"#);
        let l = p.line(&d);
        assert!(l.contains("  events: controller tuning"), "{l}");
        assert!(l.contains("; plant fault name=drop"), "{l}");
        assert!(l.chars().count() <= 200 + 2 * (EVENT_CHARS + 2) + 10, "{l}");
        assert!(
            !l.contains(&"k".repeat(EVENT_CHARS)),
            "the event was not cut: {l}"
        );
        // Printed once: the next line has no events.
        let l = p.line(&d);
        assert!(!l.contains("events"), "{l}");
        // More new events than a line names, some of them no longer kept: counted.
        for i in 0..(EVENTS_KEPT + 4) {
            d.on_event(&format!(r#"{{"source":"plant","kind":"k{i}"}}"#));
        }
        let l = p.line(&d);
        let events = l.split("  events: ").nth(1).expect(&l);
        assert_eq!(events.matches("plant k").count(), EVENTS_PER_LINE, "{l}");
        let more = EVENTS_KEPT + 4 - EVENTS_PER_LINE;
        assert!(events.ends_with(&format!(" +{more} more")), "{l}");
        // The events named are the oldest kept ones that are new.
        assert!(events.starts_with("plant k4; plant k5; plant k6"), "{l}");
    }

    #[test]
    fn before_any_data_it_says_so() {
        let d = Dashboard::new("b", Phase::Watching { relayed: false });
        assert_eq!(PlainLines::default().line(&d), "bench \"b\": no data yet");
    }
}
