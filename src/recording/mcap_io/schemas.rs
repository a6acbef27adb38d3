//! `ros2msg` schemas and CDR codecs for the wire types, from one field list per type.
//!
//! Each wire type lists its fields once, in [`CdrMessage::visit_fields`]; the schema text,
//! the encoder and the decoder all walk that list, so they cannot disagree on names, types
//! or order. The list destructures the struct without `..`, so adding a field to a wire
//! type fails to compile until it is listed here. The header is flattened into the first
//! two fields, `seq` and `stamp_ns`, so every field is a primitive or a fixed array that
//! Foxglove and PlotJuggler plot directly (`/msr/controller.em`, `.q[0]`).

use super::cdr::{CdrError, CdrReader, CdrScalar, CdrWriter, RosType};
use msr_shared::streams::OnStream;
use msr_shared::wire::{
    Command, ControllerTelemetry, Header, LinkPassage, PlantTruth, SensorFrame,
};

/// Schema encoding of the numeric channels.
pub const ROS2MSG: &str = "ros2msg";
/// Message encoding of the numeric channels.
pub const CDR: &str = "cdr";
/// Schema name of the events channel.
pub const EVENT_SCHEMA_NAME: &str = "msr_hil/Event";
/// Schema encoding of the events channel.
pub const JSONSCHEMA: &str = "jsonschema";
/// Message encoding of the events channel.
pub const JSON: &str = "json";
/// JSON schema of an event: an object with at least a source and a kind.
pub const EVENT_SCHEMA: &str = r#"{
  "title": "msr_hil/Event",
  "description": "A low-rate bench event (start, RT settings, safe stop, fault, child exit)",
  "type": "object",
  "properties": {
    "source": { "type": "string", "description": "process that logged it" },
    "kind": { "type": "string", "description": "what happened" },
    "t_ns": { "type": "integer", "description": "CLOCK_MONOTONIC, ns" }
  },
  "additionalProperties": true
}"#;

/// One field of a schema: ROS type, fixed array length (if an array) and name.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub struct FieldDef {
    /// Field name.
    pub name: &'static str,
    /// Element type.
    pub ty: RosType,
    /// Fixed array length, or `None` for a scalar.
    pub len: Option<usize>,
}

impl FieldDef {
    /// The field's line in a `.msg` definition, e.g. `float64[2] q`.
    pub fn msg_line(&self) -> String {
        match self.len {
            Some(n) => format!("{}[{n}] {}", self.ty.name(), self.name),
            None => format!("{} {}", self.ty.name(), self.name),
        }
    }
}

/// Walks the fields of a message, in schema order.
pub trait FieldVisitor {
    /// A primitive field.
    fn scalar<T: CdrScalar>(&mut self, name: &'static str, v: &mut T);
    /// A fixed-length array field.
    fn array<T: CdrScalar, const N: usize>(&mut self, name: &'static str, v: &mut [T; N]);
}

/// A field type a [`FieldVisitor`] can visit: a primitive or a fixed array of primitives.
pub trait CdrField {
    /// Visits this field under `name`.
    fn visit<V: FieldVisitor>(&mut self, name: &'static str, v: &mut V);
}

impl<T: CdrScalar> CdrField for T {
    #[inline]
    fn visit<V: FieldVisitor>(&mut self, name: &'static str, v: &mut V) {
        v.scalar(name, self);
    }
}

impl<T: CdrScalar, const N: usize> CdrField for [T; N] {
    #[inline]
    fn visit<V: FieldVisitor>(&mut self, name: &'static str, v: &mut V) {
        v.array(name, self);
    }
}

struct Encoder<'a>(&'a mut CdrWriter);

impl FieldVisitor for Encoder<'_> {
    #[inline]
    fn scalar<T: CdrScalar>(&mut self, _: &'static str, v: &mut T) {
        v.write(self.0);
    }
    #[inline]
    fn array<T: CdrScalar, const N: usize>(&mut self, _: &'static str, v: &mut [T; N]) {
        for x in v.iter() {
            x.write(self.0);
        }
    }
}

struct Decoder<'a, 'b> {
    r: &'a mut CdrReader<'b>,
    err: Option<CdrError>,
}

impl FieldVisitor for Decoder<'_, '_> {
    #[inline]
    fn scalar<T: CdrScalar>(&mut self, name: &'static str, v: &mut T) {
        if self.err.is_none() {
            match T::read(self.r, name) {
                Ok(x) => *v = x,
                Err(e) => self.err = Some(e),
            }
        }
    }
    #[inline]
    fn array<T: CdrScalar, const N: usize>(&mut self, name: &'static str, v: &mut [T; N]) {
        for x in v.iter_mut() {
            self.scalar(name, x);
        }
    }
}

struct Collector(Vec<FieldDef>);

impl FieldVisitor for Collector {
    fn scalar<T: CdrScalar>(&mut self, name: &'static str, _: &mut T) {
        self.0.push(FieldDef {
            name,
            ty: T::ROS,
            len: None,
        });
    }
    fn array<T: CdrScalar, const N: usize>(&mut self, name: &'static str, _: &mut [T; N]) {
        self.0.push(FieldDef {
            name,
            ty: T::ROS,
            len: Some(N),
        });
    }
}

/// A message with a `ros2msg` schema and a CDR codec derived from its field list.
pub trait CdrMessage: Copy + Default {
    /// Package-qualified ROS 2 type name, e.g. `msr_hil/msg/SensorFrame`.
    const SCHEMA_NAME: &'static str;

    /// Visits every field, in schema order.
    fn visit_fields<V: FieldVisitor>(&mut self, v: &mut V);

    /// Encodes the message into `w` (which is cleared first), header included.
    #[inline]
    fn encode(&self, w: &mut CdrWriter) {
        w.begin();
        let mut m = *self;
        m.visit_fields(&mut Encoder(w));
    }

    /// Decodes a CDR payload. Trailing bytes (padding) are ignored.
    #[inline]
    fn decode(payload: &[u8]) -> Result<Self, CdrError> {
        let mut r = CdrReader::new(payload)?;
        let mut m = Self::default();
        let mut d = Decoder {
            r: &mut r,
            err: None,
        };
        m.visit_fields(&mut d);
        match d.err {
            Some(e) => Err(e),
            None => Ok(m),
        }
    }

    /// The field list, in schema order.
    fn fields() -> Vec<FieldDef> {
        let mut c = Collector(Vec::new());
        Self::default().visit_fields(&mut c);
        c.0
    }

    /// The `ros2msg` schema text: one `type name` line per field.
    fn schema() -> String {
        let mut s = String::new();
        for f in Self::fields() {
            s.push_str(&f.msg_line());
            s.push('\n');
        }
        s
    }
}

/// A wire type recorded on its own topic of `run.mcap`.
pub trait RecordedMessage: CdrMessage {
    /// Topic name (see [`topics`]).
    const TOPIC: &'static str;
    /// Index of the topic in [`super::writer::TOPICS`].
    const SLOT: usize;
    /// The message header.
    fn header(&self) -> Header;
}

#[inline]
fn visit_header<V: FieldVisitor>(h: &mut Header, v: &mut V) {
    let Header { seq, stamp_ns } = h;
    v.scalar("seq", seq);
    v.scalar("stamp_ns", stamp_ns);
}

macro_rules! cdr_message {
    ($ty:ident, { $($field:ident),* $(,)? }) => {
        impl CdrMessage for $ty {
            const SCHEMA_NAME: &'static str = concat!("msr_hil/msg/", stringify!($ty));
            #[inline]
            fn visit_fields<V: FieldVisitor>(&mut self, v: &mut V) {
                let $ty { header, $($field),* } = self;
                visit_header(header, v);
                $( CdrField::visit($field, stringify!($field), v); )*
            }
        }
        impl RecordedMessage for $ty {
            const TOPIC: &'static str = <$ty as OnStream>::STREAM.topic();
            const SLOT: usize = <$ty as OnStream>::STREAM.slot();
            #[inline]
            fn header(&self) -> Header {
                self.header
            }
        }
    };
}

cdr_message!(SensorFrame, {
    sample_ns,
    plant_time_ns,
    resolver_counts,
    amp_status,
    board_flags,
    lvdt_code,
    read_flags,
});

cdr_message!(Command, {
    sensor_seq,
    sensor_sample_ns,
    read_ns,
    torque,
    enable,
    flags,
});

cdr_message!(ControllerTelemetry, {
    sensor_seq,
    sensor_sample_ns,
    read_ns,
    deadline_ns,
    wake_lateness_ns,
    compute_ns,
    command_sent_ns,
    read_flags,
    reserved,
    sample_age_ns,
    overruns,
    status,
    law,
    q,
    qdot,
    xm,
    xmdot,
    em,
    ef,
    ef_dot,
    eta_m,
    xrd1,
    xrd1_dot,
    xr,
    er,
    rr,
    theta_dk,
    theta_r,
    contact,
    force,
    tau_computed,
    tau_applied,
});

cdr_message!(PlantTruth, {
    time_s,
    substeps,
    q,
    qdot,
    xm,
    xmdot,
    xr,
    contact_force,
    penetration,
    energy,
    tau_commanded,
    tau_applied,
    amp_status,
    board_flags,
    reserved,
    active_faults,
    command_seq,
    command_sample_ns,
    command_applied_ns,
    command_received_ns,
    command_sent_ns,
    commands_received,
    theta_dk,
});

cdr_message!(LinkPassage, {
    direction,
    sent,
    item,
    arrivals,
    commands,
    samples,
    truth_seq,
    sent_seq,
});

#[cfg(test)]
pub(crate) mod tests {
    use super::*;

    /// A deterministic, non-trivial bit pattern per call (odd multiplier: all bits move).
    pub(crate) struct Fill(pub u64);

    impl Fill {
        fn next(&mut self) -> u64 {
            self.0 = self
                .0
                .wrapping_mul(6364136223846793005)
                .wrapping_add(1442695040888963407);
            self.0 ^ (self.0 >> 29)
        }
    }

    /// Fills every field with distinct values: f64 from arbitrary finite bits, negative ints.
    impl FieldVisitor for Fill {
        fn scalar<T: CdrScalar>(&mut self, _: &'static str, v: &mut T) {
            let bits = self.next();
            let mut w = CdrWriter::default();
            w.begin();
            // Build the value from raw little-endian bytes of the right size.
            let bytes = bits.to_le_bytes();
            match T::ROS.size() {
                8 => w.put(bytes),
                4 => w.put([bytes[0], bytes[1], bytes[2], bytes[3]]),
                _ => w.put([bytes[0], bytes[1]]),
            }
            let mut r = CdrReader::new(w.bytes()).unwrap();
            *v = T::read(&mut r, "fill").unwrap();
        }
        fn array<T: CdrScalar, const N: usize>(&mut self, name: &'static str, v: &mut [T; N]) {
            for x in v.iter_mut() {
                self.scalar(name, x);
            }
        }
    }

    /// A message with every field set to a distinct pseudo-random value.
    pub(crate) fn filled<T: CdrMessage>(seed: u64) -> T {
        let mut m = T::default();
        m.visit_fields(&mut Fill(seed));
        m
    }

    fn size_from_schema(fields: &[FieldDef]) -> usize {
        let mut pos = 0usize;
        for f in fields {
            let s = f.ty.size();
            pos = pos.div_ceil(s) * s;
            pos += s * f.len.unwrap_or(1);
        }
        4 + pos
    }

    fn bits_equal<T: CdrMessage>(a: &T, b: &T) -> bool {
        let (mut wa, mut wb) = (CdrWriter::default(), CdrWriter::default());
        a.encode(&mut wa);
        b.encode(&mut wb);
        wa.bytes() == wb.bytes()
    }

    fn round_trip<T: CdrMessage + PartialEq + std::fmt::Debug>(expected_fields: usize) {
        let m: T = filled(0x5eed ^ T::SCHEMA_NAME.len() as u64);
        assert_ne!(m, T::default());
        let mut w = CdrWriter::default();
        m.encode(&mut w);
        let back = T::decode(w.bytes()).unwrap();
        assert!(bits_equal(&m, &back), "{}", T::SCHEMA_NAME);
        // Bit-exact through re-encoding (NaN payloads included); field by field with
        // PartialEq when no field happens to be NaN.
        if !format!("{m:?}").contains("NaN") {
            assert_eq!(m, back);
        }
        let fields = T::fields();
        assert_eq!(fields.len(), expected_fields, "{}", T::SCHEMA_NAME);
        assert_eq!(
            w.bytes().len(),
            size_from_schema(&fields),
            "{}",
            T::SCHEMA_NAME
        );
        // A truncated payload is an error, not a silently defaulted field.
        let e = T::decode(&w.bytes()[..w.bytes().len() - 1]).unwrap_err();
        assert!(matches!(e, CdrError::Short { .. }), "{e}");
    }

    #[test]
    fn all_wire_types_round_trip_bit_exact() {
        // Header (2) + listed fields.
        round_trip::<SensorFrame>(2 + 7);
        round_trip::<Command>(2 + 6);
        round_trip::<ControllerTelemetry>(2 + 32);
        round_trip::<PlantTruth>(2 + 23);
    }

    #[test]
    fn nan_and_extreme_values_survive() {
        let mut t: ControllerTelemetry = filled(3);
        t.em = f64::from_bits(0x7ff8_0000_dead_beef);
        t.wake_lateness_ns = i64::MIN;
        t.theta_r[9] = -0.0;
        let mut w = CdrWriter::default();
        t.encode(&mut w);
        let b = ControllerTelemetry::decode(w.bytes()).unwrap();
        assert_eq!(b.em.to_bits(), 0x7ff8_0000_dead_beef);
        assert_eq!(b.wake_lateness_ns, i64::MIN);
        assert_eq!(b.theta_r[9].to_bits(), (-0.0f64).to_bits());
    }

    #[test]
    fn schema_text_lists_flattened_ros_fields() {
        let s = SensorFrame::schema();
        let lines: Vec<&str> = s.lines().collect();
        assert_eq!(
            lines,
            [
                "uint64 seq",
                "uint64 stamp_ns",
                "uint64 sample_ns",
                "uint64 plant_time_ns",
                "uint32[2] resolver_counts",
                "uint32[2] amp_status",
                "uint32 board_flags",
                "int16 lvdt_code",
                "uint16 read_flags",
            ]
        );
        assert_eq!(SensorFrame::SCHEMA_NAME, "msr_hil/msg/SensorFrame");
        let t = ControllerTelemetry::schema();
        assert!(t.contains("\nfloat64[10] theta_r\n"), "{t}");
        assert!(t.contains("\nint64 wake_lateness_ns\n"), "{t}");
        assert!(PlantTruth::schema().contains("\nfloat64[2] tau_applied\n"));
        assert_eq!(Command::TOPIC, crate::recording::run_data::topics::COMMAND);
        for (slot, topic) in [
            (SensorFrame::SLOT, SensorFrame::TOPIC),
            (Command::SLOT, Command::TOPIC),
            (ControllerTelemetry::SLOT, ControllerTelemetry::TOPIC),
            (PlantTruth::SLOT, PlantTruth::TOPIC),
        ] {
            assert_eq!(super::super::writer::TOPICS[slot], topic);
        }
        // Every field name is a valid ROS 2 field name.
        for f in ControllerTelemetry::fields()
            .into_iter()
            .chain(PlantTruth::fields())
            .chain(Command::fields())
        {
            let ok = f
                .name
                .chars()
                .next()
                .is_some_and(|c| c.is_ascii_lowercase())
                && f.name
                    .chars()
                    .all(|c| c.is_ascii_lowercase() || c.is_ascii_digit() || c == '_');
            assert!(ok, "{}", f.name);
        }
        let _: serde_json::Value = serde_json::from_str(EVENT_SCHEMA).unwrap();
    }
}
