//! The bridged payloads as bytes: every wire type is `#[repr(C)]`, `Copy`, fixed size,
//! made of integers and floats only (every bit pattern is a valid value) and without
//! padding (its fields fill it, see `shared/src/wire.rs`), so a bridge sends the sample's
//! bytes as they are and the far side writes them into a loaned sample of the same type.
//! The handshake ([`layout_id`]) makes both sides agree on the sizes first.
//!
//! A register window is sent only as far as it is valid: its fields and its first `len`
//! entries (the plant publishes the entries a read can reach, a few of the 1024); the far
//! side writes those and zeroes the rest, which is never read.

use iceoryx2::prelude::ZeroCopySend;
use msr_shared::tuning::{TuningRequest, TuningResponse};
use msr_shared::wire::{Command, ControllerTelemetry, EventRecord, Header, SensorWindow};

/// A payload the bridge carries: one of the wire types, with its [`Header`].
pub trait Bridged: Copy + core::fmt::Debug + ZeroCopySend + 'static {
    /// The header (sequence number and send stamp).
    fn header(&self) -> &Header;
    /// How many of its leading bytes are sent: all of them, but for a register window.
    fn wire_len(&self) -> usize {
        size_of::<Self>()
    }
    /// Whether `bytes` has the length a message of this type is sent with.
    fn wire_len_of(bytes: &[u8]) -> bool {
        bytes.len() == size_of::<Self>()
    }
}

/// The bytes of a register window before its entries.
const WINDOW_FIXED: usize = core::mem::offset_of!(SensorWindow, entries);

/// The bytes a window of `len` valid entries is sent with, if `len` is a valid count.
fn window_len(len: u32) -> Option<usize> {
    (1..=msr_shared::wire::WINDOW_ENTRIES as u32)
        .contains(&len)
        .then(|| WINDOW_FIXED + len as usize * size_of::<msr_shared::wire::RegisterEntry>())
}

impl Bridged for SensorWindow {
    fn header(&self) -> &Header {
        &self.header
    }
    fn wire_len(&self) -> usize {
        window_len(self.len).unwrap_or(size_of::<Self>())
    }
    fn wire_len_of(bytes: &[u8]) -> bool {
        let at = core::mem::offset_of!(SensorWindow, len);
        let Some(len) = bytes.get(at..at + 4) else {
            return false;
        };
        let len = u32::from_ne_bytes([len[0], len[1], len[2], len[3]]);
        bytes.len() == window_len(len).unwrap_or(size_of::<Self>())
    }
}

macro_rules! bridged {
    ($($t:ty),*) => {$(
        impl Bridged for $t {
            fn header(&self) -> &Header {
                &self.header
            }
        }
    )*};
}
bridged!(
    Command,
    ControllerTelemetry,
    EventRecord,
    TuningRequest,
    TuningResponse
);

/// The bytes of `v`, as the bridge sends them (its first [`Bridged::wire_len`]).
pub fn as_bytes<T: Bridged>(v: &T) -> &[u8] {
    let len = v.wire_len().min(size_of::<T>());
    // SAFETY: `T` is one of the wire types: `#[repr(C)]`, no padding (every byte of it is
    // a byte of an initialised integer or float field), so its memory is `size_of::<T>()`
    // initialised bytes that live as long as `v`, of which `len` are taken.
    unsafe { core::slice::from_raw_parts((v as *const T).cast::<u8>(), len) }
}

/// The header of a message in `bytes` (the first 16 bytes of every wire type), if it is
/// long enough.
pub fn header_of(bytes: &[u8]) -> Option<Header> {
    if bytes.len() < size_of::<Header>() {
        return None;
    }
    let u = |i: usize| u64::from_ne_bytes(bytes[i..i + 8].try_into().unwrap_or([0; 8]));
    Some(Header {
        seq: u(0),
        stamp_ns: u(8),
    })
}

/// Writes `bytes` (one `T`, as [`as_bytes`] gave them) into `into`, the bytes not sent
/// zeroed. False if the length is not the one a `T` is sent with (then `into` is
/// untouched).
pub fn write_into<T: Bridged>(bytes: &[u8], into: &mut core::mem::MaybeUninit<T>) -> bool {
    if !T::wire_len_of(bytes) || bytes.len() > size_of::<T>() {
        return false;
    }
    let to = into.as_mut_ptr().cast::<u8>();
    // SAFETY: `into` has room for `size_of::<T>()` bytes, `bytes` holds at most that many,
    // and the two do not overlap (one is the caller's slice, the other a loaned sample);
    // the rest of `into` is zeroed, so all `size_of::<T>()` bytes are written. Every bit
    // pattern is a valid `T` (integers and floats only), so the caller may take `into` as
    // initialised.
    unsafe {
        core::ptr::copy_nonoverlapping(bytes.as_ptr(), to, bytes.len());
        core::ptr::write_bytes(to.add(bytes.len()), 0, size_of::<T>() - bytes.len());
    };
    true
}

/// A `T` from `bytes` (one `T`, as [`as_bytes`] gave them), or `None` for a wrong length.
pub fn read<T: Bridged>(bytes: &[u8]) -> Option<T> {
    let mut v = core::mem::MaybeUninit::<T>::uninit();
    if !write_into(bytes, &mut v) {
        return None;
    }
    // SAFETY: write_into wrote all `size_of::<T>()` bytes of `v`, and every bit pattern
    // is a valid `T` (integers and floats only).
    Some(unsafe { v.assume_init() })
}

/// What both sides of a link must agree on: the sizes of the bridged types, in one
/// string (sent in the liveliness handshake; a mismatch is refused, naming both).
pub fn layout_id() -> String {
    format!(
        "v3:window={}+partial:command={}:telemetry={}:event={}:tuning={}+{}",
        size_of::<SensorWindow>(),
        size_of::<Command>(),
        size_of::<ControllerTelemetry>(),
        size_of::<EventRecord>(),
        size_of::<TuningRequest>(),
        size_of::<TuningResponse>()
    )
}

/// Drops duplicates and stale reorderings of one stream by its header: a message whose
/// `seq` is below the last one taken is dropped, unless it is far below it
/// ([`Dedup::NEW_PUBLISHER`]: a restarted publisher, whose count starts again at 0). One
/// with the same `seq` is taken only if it was sent later (a later `stamp_ns`): a new
/// version of that message (the plant's continued register window, published again under
/// its `seq`), where a copy made by the network has the same stamp.
#[derive(Debug, Default, Clone)]
pub struct Dedup {
    last: Option<Header>,
}

impl Dedup {
    /// A `seq` this far below the last one taken starts a new count (a new publisher).
    pub const NEW_PUBLISHER: u64 = 1_024;

    /// Whether to take the message with header `h` (and remember it if so).
    pub fn take(&mut self, h: Header) -> bool {
        let ok = match self.last {
            None => true,
            Some(l) => {
                h.seq > l.seq
                    || (h.seq == l.seq && h.stamp_ns > l.stamp_ns)
                    || l.seq - h.seq > Self::NEW_PUBLISHER
            }
        };
        if ok {
            self.last = Some(h);
        }
        ok
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn a_command_survives_the_bytes_and_a_wrong_length_is_refused() {
        let mut c = Command::default();
        c.header.seq = 7;
        c.header.stamp_ns = 123;
        c.torque = [1.5, -2.25];
        c.enable = 3;
        let b = as_bytes(&c).to_vec();
        assert_eq!(b.len(), size_of::<Command>());
        assert_eq!(header_of(&b), Some(c.header));
        let mut out = core::mem::MaybeUninit::<Command>::uninit();
        assert!(write_into(&b, &mut out));
        // SAFETY: write_into returned true: every byte was written.
        let back = unsafe { out.assume_init() };
        assert_eq!(back, c);
        let mut out = core::mem::MaybeUninit::<Command>::uninit();
        assert!(!write_into(&b[1..], &mut out));
        assert_eq!(header_of(&b[..8]), None);
    }

    #[test]
    fn a_window_is_sent_as_far_as_it_is_valid_and_the_rest_arrives_zeroed() {
        use msr_shared::wire::{RegisterEntry, WINDOW_ENTRIES};
        let mut w = SensorWindow {
            start_ns: 5,
            start_plant_ns: 6,
            step_ns: 1_000,
            len: 3,
            ..Default::default()
        };
        w.header.seq = 9;
        for (i, e) in w.entries.iter_mut().enumerate() {
            e.resolver_counts = [i as u32, 2 * i as u32];
        }
        let b = as_bytes(&w).to_vec();
        assert_eq!(b.len(), WINDOW_FIXED + 3 * size_of::<RegisterEntry>());
        let back = read::<SensorWindow>(&b).expect("a valid partial window");
        assert_eq!(back.header, w.header);
        assert_eq!(
            (back.start_ns, back.start_plant_ns, back.step_ns, back.len),
            (5, 6, 1_000, 3)
        );
        assert_eq!(back.entries[..3], w.entries[..3]);
        assert!(
            back.entries[3..]
                .iter()
                .all(|e| *e == RegisterEntry::default())
        );
        assert!(
            read::<SensorWindow>(&b[..b.len() - 1]).is_none(),
            "short of its len"
        );
        let mut more = b.clone();
        more.extend_from_slice(&[0; 16]);
        assert!(read::<SensorWindow>(&more).is_none(), "longer than its len");
        w.len = WINDOW_ENTRIES as u32;
        assert_eq!(
            as_bytes(&w).len(),
            size_of::<SensorWindow>(),
            "a whole window"
        );
        assert!(read::<SensorWindow>(as_bytes(&w)).is_some());
        w.len = 0;
        let b = as_bytes(&w).to_vec();
        assert_eq!(
            b.len(),
            size_of::<SensorWindow>(),
            "an invalid len is sent whole"
        );
        assert!(read::<SensorWindow>(&b).is_some());
    }

    #[test]
    fn duplicates_and_reorderings_are_dropped_and_a_restart_is_taken() {
        let h = |seq, stamp_ns| Header { seq, stamp_ns };
        let mut d = Dedup::default();
        assert!(d.take(h(0, 10)));
        assert!(d.take(h(1, 20)));
        assert!(!d.take(h(1, 20)), "duplicate");
        assert!(d.take(h(1, 25)), "a later version under the same seq");
        assert!(!d.take(h(1, 20)), "an older version, reordered");
        assert!(d.take(h(3, 30)));
        assert!(!d.take(h(2, 40)), "late reordering");
        assert!(d.take(h(5000, 50)));
        assert!(d.take(h(0, 60)), "a new publisher starts at 0");
    }

    #[test]
    fn the_wire_types_have_no_padding() {
        // The sum of the fields' sizes, by hand from shared/src/wire.rs: a field added
        // with padding would make as_bytes read uninitialised bytes.
        assert_eq!(size_of::<Header>(), 16);
        assert_eq!(size_of::<Command>(), 16 + 8 * 3 + 16 + 4 + 4);
        assert_eq!(
            size_of::<EventRecord>(),
            16 + 4 + 4 + msr_shared::wire::EVENT_TEXT_LEN
        );
        assert_eq!(
            size_of::<ControllerTelemetry>(),
            16 + 7 * 8 + 8 + 8 + 8 + 8 + 2 * 16 + 8 * 8 + 3 * 16 + 8 + 80 + 8 + 3 * 16
        );
        assert_eq!(
            size_of::<SensorWindow>(),
            16 + 8 * 3 + 4 + 4 + 16 * msr_shared::wire::WINDOW_ENTRIES
        );
        use msr_shared::tuning::{
            MAX_TUNING_ITEMS, PARAM_COUNT, PARAM_NAME_LEN, TUNING_MESSAGE_LEN, TuningItem,
        };
        assert_eq!(size_of::<TuningItem>(), PARAM_NAME_LEN + 8);
        assert_eq!(
            size_of::<TuningRequest>(),
            16 + 4 + 4 + MAX_TUNING_ITEMS * size_of::<TuningItem>()
        );
        assert_eq!(
            size_of::<TuningResponse>(),
            16 + 4 + 4 + 8 + PARAM_COUNT * 8 + 2 * 8 + TUNING_MESSAGE_LEN
        );
    }

    #[test]
    fn a_tuning_answer_survives_the_bytes_and_a_short_one_is_refused() {
        let mut r = TuningResponse {
            status: 2,
            effective_cycle: 99,
            ..Default::default()
        };
        r.values[3] = 0.8;
        r.set_message("applied at cycle 99");
        let b = as_bytes(&r).to_vec();
        let back = read::<TuningResponse>(&b).expect("same length");
        assert_eq!(back.status, 2);
        assert_eq!(back.effective_cycle, 99);
        assert_eq!(back.values[3], 0.8);
        assert_eq!(back.message(), "applied at cycle 99");
        assert!(read::<TuningResponse>(&b[1..]).is_none());
        assert!(read::<TuningRequest>(&b).is_none(), "another type's length");
    }
}
