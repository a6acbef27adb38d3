//! Low-rate JSON events (start, RT settings, safe stops, faults, tuning) published on the
//! events service and recorded by the bench. [`event`] builds one with serde_json and
//! allocates: use it outside the real-time loops (the plant's start and stop events).
//! Inside them (a fault's activation, clearing or refusal, the watchdog trip, a reset)
//! events are written straight into the fixed record by
//! [`EventWriter`], which allocates nothing (`plant-daemon/tests/no_alloc.rs`).

use crate::clock::monotonic_ns;
use crate::wire::EventRecord;
use serde_json::{Map, Value, json};

/// Builds an event record: `{"source":…, "kind":…, "t_ns":…, …fields}`.
pub fn event(source: &str, kind: &str, fields: Value) -> EventRecord {
    let mut obj = Map::new();
    obj.insert("source".into(), json!(source));
    obj.insert("kind".into(), json!(kind));
    let now = monotonic_ns();
    obj.insert("t_ns".into(), json!(now));
    if let Value::Object(f) = fields {
        obj.extend(f);
    }
    let mut e = EventRecord::new(&Value::Object(obj).to_string());
    e.header.stamp_ns = now;
    e
}

/// Builds an event's JSON text straight into an [`EventRecord`]'s fixed buffer, without
/// allocating: for events raised inside a real-time loop (fault transitions, a watchdog
/// trip). The text is the same object [`event`] makes (`source`, `kind`, `t_ns`, then the
/// fields). Should the fields not fit the record, they are dropped and the event says
/// `"truncated": true`, so the text is always whole JSON.
#[derive(Debug)]
pub struct EventWriter {
    rec: EventRecord,
    len: usize,
    base: usize,
    overflow: bool,
}

impl core::fmt::Write for EventWriter {
    fn write_str(&mut self, s: &str) -> core::fmt::Result {
        let b = s.as_bytes();
        // Keep room for the closing brace and a `,"truncated":true`.
        let room = crate::wire::EVENT_TEXT_LEN - 20;
        if self.overflow || self.len + b.len() > room {
            self.overflow = true;
            return Ok(());
        }
        self.rec.text[self.len..self.len + b.len()].copy_from_slice(b);
        self.len += b.len();
        Ok(())
    }
}

impl EventWriter {
    /// Starts `{"source":…,"kind":…,"t_ns":…` (`source` and `kind` are the program's
    /// own names: plain ASCII, not escaped).
    pub fn new(source: &str, kind: &str) -> Self {
        Self::at(source, kind, monotonic_ns())
    }

    /// [`EventWriter::new`] for an event of the instant `now` (CLOCK_MONOTONIC, ns), its
    /// `t_ns` and header stamp: for a transition noticed a little after it happened (the
    /// bridge's outage window, whose edges are known exactly).
    pub fn at(source: &str, kind: &str, now: u64) -> Self {
        use core::fmt::Write as _;
        let mut w = Self {
            rec: EventRecord::default(),
            len: 0,
            base: 0,
            overflow: false,
        };
        w.rec.header.stamp_ns = now;
        let _ = write!(
            w,
            "{{\"source\":\"{source}\",\"kind\":\"{kind}\",\"t_ns\":{now}"
        );
        w.base = w.len;
        w
    }

    fn key(&mut self, key: &str) {
        use core::fmt::Write as _;
        let _ = write!(self, ",\"{key}\":");
    }

    /// A string field, JSON-escaped.
    pub fn str(&mut self, key: &str, v: &str) -> &mut Self {
        use core::fmt::Write as _;
        self.key(key);
        let _ = self.write_str("\"");
        for c in v.chars() {
            let _ = match c {
                '"' => self.write_str("\\\""),
                '\\' => self.write_str("\\\\"),
                c if (c as u32) < 0x20 => write!(self, "\\u{:04x}", c as u32),
                c => self.write_char(c),
            };
        }
        let _ = self.write_str("\"");
        self
    }

    /// An unsigned integer field.
    pub fn u64(&mut self, key: &str, v: u64) -> &mut Self {
        use core::fmt::Write as _;
        self.key(key);
        let _ = write!(self, "{v}");
        self
    }

    /// A number field (`null` if not finite, as serde_json writes it).
    pub fn f64(&mut self, key: &str, v: f64) -> &mut Self {
        use core::fmt::Write as _;
        self.key(key);
        let _ = if v.is_finite() {
            write!(self, "{v:?}")
        } else {
            self.write_str("null")
        };
        self
    }

    /// A number field or `null`.
    pub fn opt_f64(&mut self, key: &str, v: Option<f64>) -> &mut Self {
        match v {
            Some(x) => self.f64(key, x),
            None => {
                use core::fmt::Write as _;
                self.key(key);
                let _ = self.write_str("null");
                self
            }
        }
    }

    /// A boolean field.
    pub fn bool(&mut self, key: &str, v: bool) -> &mut Self {
        use core::fmt::Write as _;
        self.key(key);
        let _ = self.write_str(if v { "true" } else { "false" });
        self
    }

    /// Closes the object and returns the record.
    pub fn finish(mut self) -> EventRecord {
        if self.overflow {
            self.len = self.base;
            let t = b",\"truncated\":true";
            self.rec.text[self.len..self.len + t.len()].copy_from_slice(t);
            self.len += t.len();
        }
        self.rec.text[self.len] = b'}';
        self.rec.len = (self.len + 1) as u32;
        self.rec
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn the_fixed_writer_makes_the_same_json_as_event() {
        let mut w = EventWriter::new("plant-daemon", "fault");
        w.str("name", "odd \"name\"\\\n")
            .u64("slot", 3)
            .f64("plant_time_s", 0.000_012_5)
            .opt_f64("duration_s", None)
            .bool("live", true)
            .f64("nan", f64::NAN);
        let e = w.finish();
        let v: serde_json::Value = serde_json::from_str(e.text()).expect("whole JSON");
        assert_eq!(v["source"], "plant-daemon");
        assert_eq!(v["kind"], "fault");
        assert_eq!(v["name"], "odd \"name\"\\\n");
        assert_eq!(v["slot"], 3);
        assert_eq!(v["plant_time_s"], 0.000_012_5);
        assert!(v["duration_s"].is_null() && v["nan"].is_null());
        assert_eq!(v["live"], true);
        assert_eq!(v["t_ns"].as_u64(), Some(e.header.stamp_ns));
        // Too long for the record: the fields go, the JSON stays whole and says so.
        let mut w = EventWriter::new("plant-daemon", "fault");
        w.str("name", &"x".repeat(600));
        let v: serde_json::Value = serde_json::from_str(w.finish().text()).expect("whole JSON");
        assert_eq!(v["truncated"], true);
        assert!(v.get("name").is_none());
    }
}
