//! The events of the bridge's outage window (`--outage AT:DUR`, the catalogue's
//! `network-outage` fault): the plant-side bridge says when the window opened and closed
//! as the plant daemon says it of its own faults (`kind = "fault"`, `state = "active" |
//! "cleared"`, `fault = "network-outage"`, `target = "network"`), stamped with the
//! window's exact edges (the first register window's instant plus AT, plus DUR), so the
//! campaign measures the detection latency from the cut itself.

use super::{Outage, SOURCE};
use msr_shared::events::EventWriter;
use msr_shared::faults::{FaultKind, FaultTarget};

/// Where a bridge is in its outage window.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
enum Phase {
    Before,
    Active,
    Cleared,
}

/// Watches the outage window and writes its two events, one each, in order.
#[derive(Debug)]
pub(crate) struct OutageEvents {
    outage: Option<Outage>,
    phase: Phase,
}

impl OutageEvents {
    /// A watch of `outage` (none: never an event).
    pub(crate) fn new(outage: Option<Outage>) -> Self {
        Self {
            outage,
            phase: Phase::Before,
        }
    }

    /// The next event due at `now_ns`, the outage's origin being `t0_ns` (the first
    /// register window; 0: none yet, nothing due). Call it until it returns `None`.
    pub(crate) fn next(
        &mut self,
        t0_ns: u64,
        now_ns: u64,
        side: &str,
        link: &str,
    ) -> Option<EventWriter> {
        let o = self.outage?;
        if t0_ns == 0 {
            return None;
        }
        let start = t0_ns + (o.at_s * 1e9) as u64;
        let end = start + (o.duration_s * 1e9) as u64;
        let (state, at) = match self.phase {
            Phase::Before if now_ns >= start => {
                self.phase = Phase::Active;
                ("active", start)
            }
            Phase::Active if now_ns >= end => {
                self.phase = Phase::Cleared;
                ("cleared", end)
            }
            _ => return None,
        };
        let kind = FaultKind::NetworkOutage;
        let mut w = EventWriter::at(SOURCE, "fault", at);
        w.str("state", state)
            .str("name", kind.name())
            .str("fault", kind.name())
            .str("target", FaultTarget::Network.name())
            .str("side", side)
            .str("link", link)
            .f64("outage_at_s", o.at_s)
            .f64("duration_s", o.duration_s);
        Some(w)
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn the_window_makes_one_active_and_one_cleared_event_at_its_edges() {
        let mut w = OutageEvents::new(Some(Outage {
            at_s: 1.0,
            duration_s: 0.25,
        }));
        let t0 = 5_000_000_000;
        assert!(
            w.next(0, t0 * 2, "plant", "bench").is_none(),
            "no origin yet"
        );
        assert!(w.next(t0, t0 + 999_000_000, "plant", "bench").is_none());
        let text = |e: EventWriter| {
            let r = e.finish();
            let v: serde_json::Value = serde_json::from_str(r.text()).unwrap();
            (v, r.header.stamp_ns)
        };
        let (a, stamp) = text(w.next(t0, t0 + 1_300_000_000, "plant", "bench").unwrap());
        assert_eq!(
            (a["kind"].as_str(), a["state"].as_str()),
            (Some("fault"), Some("active"))
        );
        assert_eq!(a["fault"], "network-outage");
        assert_eq!(a["t_ns"].as_u64(), Some(t0 + 1_000_000_000));
        assert_eq!(stamp, t0 + 1_000_000_000);
        // Both edges passed at once: the clearing comes at the next call, stamped at its edge.
        let (c, _) = text(w.next(t0, t0 + 1_300_000_000, "plant", "bench").unwrap());
        assert_eq!(c["state"], "cleared");
        assert_eq!(c["t_ns"].as_u64(), Some(t0 + 1_250_000_000));
        assert!(w.next(t0, t0 + 9_000_000_000, "plant", "bench").is_none());
        assert!(
            OutageEvents::new(None)
                .next(t0, t0 * 2, "plant", "bench")
                .is_none()
        );
    }
}
