//! CDR encoding as ROS 2 uses it: XCDR1, little-endian, behind the 4-byte RTPS
//! encapsulation header `00 01 00 00`. Every primitive is aligned to its own size, counted
//! from the first byte after that header.

/// The encapsulation header of a little-endian plain CDR (XCDR1) payload.
pub const CDR_LE_HEADER: [u8; 4] = [0x00, 0x01, 0x00, 0x00];

/// Why a CDR payload could not be decoded.
#[derive(Debug, Clone, PartialEq, Eq, thiserror::Error)]
pub enum CdrError {
    /// The payload ended before a field.
    #[error(
        "CDR payload too short: field {field:?} needs {need} bytes at offset {offset}, \
         the payload has {len}"
    )]
    Short {
        /// Field being read.
        field: &'static str,
        /// Offset of the field (after alignment), from the payload start.
        offset: usize,
        /// Bytes the field needs.
        need: usize,
        /// Payload length.
        len: usize,
    },
    /// The encapsulation header is not little-endian plain CDR.
    #[error(
        "unsupported CDR encapsulation {0:02x?}: only little-endian XCDR1 (00 01 00 00) is \
         written and read"
    )]
    Encapsulation([u8; 4]),
}

/// Appends CDR-encoded fields to a reusable buffer.
#[derive(Debug, Default, Clone)]
pub struct CdrWriter {
    buf: Vec<u8>,
}

impl CdrWriter {
    /// An empty writer with room for `capacity` bytes.
    pub fn with_capacity(capacity: usize) -> Self {
        Self {
            buf: Vec::with_capacity(capacity),
        }
    }

    /// Starts a new payload: clears the buffer (keeping its allocation) and writes the
    /// encapsulation header.
    pub fn begin(&mut self) {
        self.buf.clear();
        self.buf.extend_from_slice(&CDR_LE_HEADER);
    }

    /// Pads with zeros so the next field starts at a multiple of `align` (a power of two)
    /// relative to the end of the encapsulation header.
    #[inline]
    fn align(&mut self, align: usize) {
        let pos = self.buf.len().saturating_sub(CDR_LE_HEADER.len());
        let pad = pos.wrapping_neg() & (align - 1);
        self.buf.resize(self.buf.len() + pad, 0);
    }

    /// Writes one primitive, aligned to its size.
    #[inline]
    pub fn put<const N: usize>(&mut self, bytes: [u8; N]) {
        self.align(N);
        self.buf.extend_from_slice(&bytes);
    }

    /// The payload so far, header included.
    pub fn bytes(&self) -> &[u8] {
        &self.buf
    }
}

/// Reads CDR-encoded fields from a payload.
#[derive(Debug, Clone)]
pub struct CdrReader<'a> {
    buf: &'a [u8],
    pos: usize,
}

impl<'a> CdrReader<'a> {
    /// A reader over `payload`, after checking its encapsulation header.
    pub fn new(payload: &'a [u8]) -> Result<Self, CdrError> {
        let Some(head) = payload.first_chunk::<4>() else {
            return Err(CdrError::Short {
                field: "encapsulation header",
                offset: 0,
                need: 4,
                len: payload.len(),
            });
        };
        // The options half (bytes 2..4) is ignored, as the RTPS spec asks.
        if head[..2] != CDR_LE_HEADER[..2] {
            return Err(CdrError::Encapsulation(*head));
        }
        Ok(Self {
            buf: payload,
            pos: CDR_LE_HEADER.len(),
        })
    }

    /// Reads one primitive of `N` bytes, aligned to its size.
    #[inline]
    pub fn take<const N: usize>(&mut self, field: &'static str) -> Result<[u8; N], CdrError> {
        let rel = self.pos - CDR_LE_HEADER.len();
        let start = self.pos + (rel.wrapping_neg() & (N - 1));
        match self
            .buf
            .get(start..start + N)
            .and_then(|s| <[u8; N]>::try_from(s).ok())
        {
            Some(b) => {
                self.pos = start + N;
                Ok(b)
            }
            None => Err(CdrError::Short {
                field,
                offset: start,
                need: N,
                len: self.buf.len(),
            }),
        }
    }

    /// Bytes not yet read.
    pub fn remaining(&self) -> usize {
        self.buf.len().saturating_sub(self.pos)
    }
}

/// The ROS 2 primitive types the wire structs use.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum RosType {
    /// `uint64`.
    Uint64,
    /// `int64`.
    Int64,
    /// `float64`.
    Float64,
    /// `uint32`.
    Uint32,
    /// `int16`.
    Int16,
    /// `uint16`.
    Uint16,
}

impl RosType {
    /// The type's name in a `.msg` definition.
    pub fn name(self) -> &'static str {
        match self {
            Self::Uint64 => "uint64",
            Self::Int64 => "int64",
            Self::Float64 => "float64",
            Self::Uint32 => "uint32",
            Self::Int16 => "int16",
            Self::Uint16 => "uint16",
        }
    }

    /// Encoded size (and CDR alignment), bytes.
    pub fn size(self) -> usize {
        match self {
            Self::Uint64 | Self::Int64 | Self::Float64 => 8,
            Self::Uint32 => 4,
            Self::Int16 | Self::Uint16 => 2,
        }
    }
}

/// A Rust primitive with a ROS 2 type and a CDR encoding.
pub trait CdrScalar: Copy {
    /// Its ROS 2 type.
    const ROS: RosType;
    /// Appends the value.
    fn write(self, w: &mut CdrWriter);
    /// Reads a value; `field` names it in errors.
    fn read(r: &mut CdrReader<'_>, field: &'static str) -> Result<Self, CdrError>;
    /// The value, if it is a floating-point one (which may be NaN or infinite).
    #[inline]
    fn float(self) -> Option<f64> {
        None
    }
}

macro_rules! scalar {
    ($t:ty, $ros:ident $(, $float:ident)?) => {
        impl CdrScalar for $t {
            const ROS: RosType = RosType::$ros;
            $(
                #[inline]
                fn $float(self) -> Option<f64> {
                    Some(self)
                }
            )?
            #[inline]
            fn write(self, w: &mut CdrWriter) {
                w.put(self.to_le_bytes());
            }
            #[inline]
            fn read(r: &mut CdrReader<'_>, field: &'static str) -> Result<Self, CdrError> {
                Ok(<$t>::from_le_bytes(r.take(field)?))
            }
        }
    };
}

scalar!(u64, Uint64);
scalar!(i64, Int64);
scalar!(f64, Float64, float);
scalar!(u32, Uint32);
scalar!(i16, Int16);
scalar!(u16, Uint16);

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn fields_are_aligned_after_the_header() {
        let mut w = CdrWriter::default();
        w.begin();
        5u16.write(&mut w);
        7u64.write(&mut w);
        (-3i16).write(&mut w);
        9u32.write(&mut w);
        let b = w.bytes();
        // header(4) u16@0..2, pad to 8, u64@8..16, i16@16..18, pad to 20, u32@20..24.
        assert_eq!(b.len(), 4 + 24);
        assert_eq!(&b[..4], &CDR_LE_HEADER);
        assert_eq!(&b[4..6], &[5, 0]);
        assert_eq!(&b[6..12], &[0; 6]);
        assert_eq!(&b[12..20], &7u64.to_le_bytes());
        assert_eq!(&b[20..22], &(-3i16).to_le_bytes());
        assert_eq!(&b[24..28], &9u32.to_le_bytes());

        let mut r = CdrReader::new(b).unwrap();
        assert_eq!(u16::read(&mut r, "a").unwrap(), 5);
        assert_eq!(u64::read(&mut r, "b").unwrap(), 7);
        assert_eq!(i16::read(&mut r, "c").unwrap(), -3);
        assert_eq!(u32::read(&mut r, "d").unwrap(), 9);
        assert_eq!(r.remaining(), 0);
        let e = u32::read(&mut r, "e").unwrap_err();
        assert!(matches!(e, CdrError::Short { field: "e", .. }), "{e}");
    }

    #[test]
    fn big_endian_and_short_payloads_are_rejected() {
        assert!(matches!(
            CdrReader::new(&[0, 0, 0, 0, 1, 2]),
            Err(CdrError::Encapsulation([0, 0, 0, 0]))
        ));
        assert!(matches!(
            CdrReader::new(&[0, 1]),
            Err(CdrError::Short { need: 4, .. })
        ));
    }
}
