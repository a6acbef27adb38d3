//! Where the controller's next read can come, from its last reads: the realtime plant
//! computes a window's registers only from there on ([`crate::realtime`]).
//!
//! A periodic controller reads at its deadline plus its wake lateness, one command per
//! period. Each of its last [`HISTORY`] reads, moved on by the periods between its command
//! and the next one, is a deadline plus that read's lateness; the earliest of them is the
//! next deadline plus the least recent lateness, which no read of a periodic controller
//! comes before (a skipped deadline only moves it earlier). So the forecast is that
//! earliest instant. It is trusted only after [`TRUST`] reads in a row that came where it
//! said (the entries it expected, see [`crate::realtime::band`]), and not at all for a
//! controller that is not periodic: a read before those entries or after them, or a read
//! that found no new window although one was there, starts the count again.

/// Reads the forecast looks back on.
pub const HISTORY: usize = 8;

/// Reads in a row that must come where the forecast said before it is trusted (16 ms at
/// 2 kHz: on a loaded box, where reads scatter, the plant stays with whole windows).
pub const TRUST: u32 = 32;

/// The forecast of the next read; see the module documentation.
#[derive(Debug, Clone)]
pub struct ReadForecast {
    period_ns: u64,
    /// (command seq, read instant) of the last reads, plant ns.
    reads: [(u64, u64); HISTORY],
    len: usize,
    head: usize,
    last_seq: Option<u64>,
    hits: u32,
}

impl ReadForecast {
    /// A forecast for a controller of period `period_ns`, with no reads yet.
    pub fn new(period_ns: u64) -> Self {
        Self {
            period_ns: period_ns.max(1),
            reads: [(0, 0); HISTORY],
            len: 0,
            head: 0,
            last_seq: None,
            hits: 0,
        }
    }

    /// Command `seq` came, computed from a read at plant instant `read_ns`. A command
    /// numbered below the last one is a new controller: the reads before are forgotten.
    pub fn note(&mut self, seq: u64, read_ns: u64) {
        match self.last_seq {
            Some(last) if seq < last => self.forget(),
            Some(last) if seq == last => return,
            _ => {}
        }
        self.reads[self.head] = (seq, read_ns);
        self.head = (self.head + 1) % HISTORY;
        self.len = (self.len + 1).min(HISTORY);
        self.last_seq = Some(seq);
    }

    /// Whether the read of the last command came where the forecast said (`true`), or
    /// before it, or found no new window when there was one (`false`).
    pub fn judge(&mut self, hit: bool) {
        self.hits = if hit { self.hits.saturating_add(1) } else { 0 };
    }

    /// No read before this plant instant (`None`: no forecast yet).
    pub fn earliest(&self) -> Option<u64> {
        let last = self.last_seq?;
        if self.len < HISTORY {
            return None;
        }
        self.reads[..self.len]
            .iter()
            .map(|&(seq, r)| r + (last + 1 - seq) * self.period_ns)
            .min()
    }

    /// Whether the last [`TRUST`] reads came where the forecast said.
    pub fn trusted(&self) -> bool {
        self.hits >= TRUST && self.earliest().is_some()
    }

    fn forget(&mut self) {
        self.len = 0;
        self.head = 0;
        self.hits = 0;
        self.last_seq = None;
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    const T: u64 = 500_000;

    #[test]
    fn the_next_read_is_no_earlier_than_the_deadline_plus_the_least_recent_lateness() {
        let mut f = ReadForecast::new(T);
        let late = [20_000, 3_000, 150_000, 9_000, 40_000, 5_000, 70_000, 12_000];
        for (k, l) in late.iter().enumerate() {
            assert_eq!(f.earliest(), None, "no forecast before {HISTORY} reads");
            f.note(k as u64, 1_000_000 + k as u64 * T + l);
        }
        assert_eq!(f.earliest(), Some(1_000_000 + 8 * T + 3_000));
        assert!(!f.trusted(), "not trusted yet");
        for _ in 0..TRUST {
            f.judge(true);
        }
        assert!(f.trusted());
        // A skipped deadline (two periods between commands k and k+1 are one seq apart)
        // only moves the forecast earlier.
        f.note(8, 1_000_000 + 9 * T + 4_000);
        assert!(f.earliest().unwrap() <= 1_000_000 + 10 * T + 4_000);
        // One miss and it is not trusted until TRUST reads in a row came where it said.
        f.judge(false);
        assert!(!f.trusted());
        for _ in 0..TRUST - 1 {
            f.judge(true);
        }
        assert!(!f.trusted());
        f.judge(true);
        assert!(f.trusted());
        // A repeated command number is the same read; a lower one is a new controller.
        let before = f.earliest();
        f.note(8, 1);
        assert_eq!(f.earliest(), before);
        f.note(0, 7 * T);
        assert_eq!((f.earliest(), f.trusted()), (None, false));
    }
}
