//! Low-rate JSON events (start, RT settings, safe stops, faults, tuning) published on the
//! events service and recorded by the bench. Built outside the real-time path only.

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
