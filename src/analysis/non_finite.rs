//! Values of a recording that are not finite (NaN, +inf, −inf): counted per field as the
//! analysis takes the messages, left out of the figures and the peaks, and named in the
//! summary (`non_finite`) and the report, so a corrupt or hostile recording says what in
//! it could not be used instead of drawing nonsense or never finishing.
//!
//! Every floating-point field of every numeric topic is looked at, through the one field
//! list of each wire type
//! ([`crate::recording::mcap_io::schemas::CdrMessage::visit_fields`]), so a field added to a wire type
//! is covered without a change here.

use crate::recording::mcap_io::cdr::CdrScalar;
use crate::recording::mcap_io::schemas::{FieldVisitor, RecordedMessage};
use serde::{Deserialize, Serialize};

/// One field of a recorded topic whose values were not all finite.
#[derive(Debug, Clone, PartialEq, Eq, Serialize, Deserialize)]
pub struct NonFiniteField {
    /// The topic and field as Foxglove and PlotJuggler name it, e.g. `/msr/plant.xm`,
    /// `/msr/controller.theta_r[4]`.
    pub field: String,
    /// Messages in which it was NaN or infinite.
    pub messages: u64,
    /// The first such value: `NaN`, `inf` or `-inf`.
    pub first_value: String,
    /// The sequence number (header `seq`) of the first such message.
    pub first_seq: u64,
}

impl NonFiniteField {
    /// `/msr/plant.xm (2001 messages, the first NaN at seq 0)`.
    pub fn text(&self) -> String {
        format!(
            "{} ({} message{}, the first {} at seq {})",
            self.field,
            self.messages,
            if self.messages == 1 { "" } else { "s" },
            self.first_value,
            self.first_seq
        )
    }
}

/// The warning both `msr-hil run` and `msr-hil report` print about the run file `mcap`
/// when it holds such values: which fields, and that they are left out.
pub fn warning_text(mcap: &std::path::Path, list: &[NonFiniteField]) -> String {
    format!(
        "{} holds values that are not finite (NaN or infinite), left out of the peaks and \
         the figures: {}",
        mcap.display(),
        list_text(list)
    )
}

/// The fields of `list` as one line: `a (…), b (…)`.
pub fn list_text(list: &[NonFiniteField]) -> String {
    list.iter()
        .map(NonFiniteField::text)
        .collect::<Vec<_>>()
        .join(", ")
}

/// One field (or array element) seen not finite: where it sits in the schemas, so the
/// list comes out in one order whatever the order the topics were fed in.
#[derive(Debug, Clone, PartialEq, Eq)]
struct Entry {
    slot: usize,
    ordinal: usize,
    index: Option<usize>,
    topic: &'static str,
    name: &'static str,
    messages: u64,
    first_value: &'static str,
    first_seq: u64,
}

/// The tally of non-finite values of a run, per field (at most one entry per field of the
/// wire types: bounded).
#[derive(Debug, Clone, Default, PartialEq, Eq)]
pub(crate) struct NonFinite {
    entries: Vec<Entry>,
}

fn value_text(v: f64) -> &'static str {
    if v.is_nan() {
        "NaN"
    } else if v > 0.0 {
        "inf"
    } else {
        "-inf"
    }
}

struct Check<'a> {
    tally: &'a mut NonFinite,
    topic: &'static str,
    slot: usize,
    seq: u64,
    ordinal: usize,
}

impl Check<'_> {
    #[inline]
    fn one<T: CdrScalar>(&mut self, name: &'static str, index: Option<usize>, v: T) {
        let Some(v) = v.float().filter(|v| !v.is_finite()) else {
            return;
        };
        let (slot, ordinal) = (self.slot, self.ordinal);
        match self
            .tally
            .entries
            .iter_mut()
            .find(|e| e.slot == slot && e.ordinal == ordinal && e.index == index)
        {
            Some(e) => e.messages += 1,
            None => self.tally.entries.push(Entry {
                slot,
                ordinal,
                index,
                topic: self.topic,
                name,
                messages: 1,
                first_value: value_text(v),
                first_seq: self.seq,
            }),
        }
    }
}

impl FieldVisitor for Check<'_> {
    #[inline]
    fn scalar<T: CdrScalar>(&mut self, name: &'static str, v: &mut T) {
        self.one(name, None, *v);
        self.ordinal += 1;
    }
    #[inline]
    fn array<T: CdrScalar, const N: usize>(&mut self, name: &'static str, v: &mut [T; N]) {
        for (i, x) in v.iter().enumerate() {
            self.one(name, Some(i), *x);
        }
        self.ordinal += 1;
    }
}

impl NonFinite {
    /// Looks at every floating-point field of one message.
    #[inline]
    pub(crate) fn check<T: RecordedMessage>(&mut self, m: &T) {
        let mut m = *m;
        let seq = m.header().seq;
        m.visit_fields(&mut Check {
            tally: self,
            topic: T::TOPIC,
            slot: T::SLOT,
            seq,
            ordinal: 0,
        });
    }

    /// The fields seen not finite, in topic and schema order.
    pub(crate) fn list(&self) -> Vec<NonFiniteField> {
        let mut e: Vec<&Entry> = self.entries.iter().collect();
        e.sort_by_key(|e| (e.slot, e.ordinal, e.index));
        e.into_iter()
            .map(|e| NonFiniteField {
                field: match e.index {
                    Some(i) => format!("{}.{}[{i}]", e.topic, e.name),
                    None => format!("{}.{}", e.topic, e.name),
                },
                messages: e.messages,
                first_value: e.first_value.to_string(),
                first_seq: e.first_seq,
            })
            .collect()
    }

    /// Messages of `T`'s topic whose field `name` was not finite.
    pub(crate) fn messages_of<T: RecordedMessage>(&self, name: &str) -> u64 {
        self.entries
            .iter()
            .filter(|e| e.slot == T::SLOT && e.name == name)
            .map(|e| e.messages)
            .max()
            .unwrap_or(0)
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use msr_shared::wire::{ControllerTelemetry, Header, PlantTruth};

    #[test]
    fn every_float_field_is_looked_at_and_listed_in_schema_order() {
        let mut t = NonFinite::default();
        let mut c = ControllerTelemetry {
            header: Header {
                seq: 7,
                stamp_ns: 0,
            },
            ..Default::default()
        };
        c.theta_r[4] = f64::INFINITY;
        c.em = f64::NAN;
        t.check(&c);
        c.header.seq = 8;
        t.check(&c);
        let p = PlantTruth {
            header: Header {
                seq: 3,
                stamp_ns: 0,
            },
            xm: f64::NEG_INFINITY,
            ..Default::default()
        };
        t.check(&p);
        t.check(&PlantTruth::default());
        let l = t.list();
        let names: Vec<&str> = l.iter().map(|f| f.field.as_str()).collect();
        assert_eq!(
            names,
            [
                "/msr/controller.em",
                "/msr/controller.theta_r[4]",
                "/msr/plant.xm"
            ]
        );
        assert_eq!(l[0].messages, 2);
        assert_eq!((l[0].first_value.as_str(), l[0].first_seq), ("NaN", 7));
        assert_eq!(l[1].first_value, "inf");
        assert_eq!((l[2].first_value.as_str(), l[2].first_seq), ("-inf", 3));
        assert_eq!(
            l[2].text(),
            "/msr/plant.xm (1 message, the first -inf at seq 3)"
        );
        assert_eq!(t.messages_of::<PlantTruth>("xm"), 1);
        assert_eq!(t.messages_of::<PlantTruth>("time_s"), 0);
    }
}
