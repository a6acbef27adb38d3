//! First occurrences of sequence numbers in one topic, over a sliding window: how the
//! streaming analysis ([`super::stream`]) decides, from a topic alone, whether a key is new
//! and when no new occurrence of it can come any more.

/// How far (in sequence numbers) a key may come after the largest key its topic has
/// shown and still count as new: 64× the link faults' largest reordering.
pub const JOIN_WINDOW: u64 = 4096;
/// Largest span of keys a join map keeps behind its own topic's newest key, and the
/// longest a join queue gets (a partner topic that lags further, or never comes, is
/// treated as absent for the oldest entries).
pub const MAX_KEY_SPAN: u64 = 16 * JOIN_WINDOW;

/// Whether a key is new in its topic (see the module documentation).
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub(crate) enum Seen {
    /// Not seen before: the first occurrence.
    First,
    /// Seen before, within the window.
    Again,
    /// [`JOIN_WINDOW`] or more below the largest key seen (or the sentinel `u64::MAX`):
    /// too old to join anything.
    Stale,
}

/// First occurrences of the keys of one topic, over a sliding window of
/// [`JOIN_WINDOW`] keys below the largest key seen.
pub(crate) struct FirstSeen {
    top: Option<u64>,
    bits: Box<[u64]>,
}

impl FirstSeen {
    pub(crate) fn new() -> Self {
        Self {
            top: None,
            bits: vec![0u64; (JOIN_WINDOW / 64) as usize].into_boxed_slice(),
        }
    }

    #[inline]
    fn slot(k: u64) -> (usize, u64) {
        let i = k % JOIN_WINDOW;
        ((i / 64) as usize, 1u64 << (i % 64))
    }

    #[inline]
    fn set(&mut self, k: u64) {
        let (w, b) = Self::slot(k);
        self.bits[w] |= b;
    }

    /// Notes key `k` and says whether it is new.
    #[inline]
    pub(crate) fn note(&mut self, k: u64) -> Seen {
        if k == u64::MAX {
            return Seen::Stale;
        }
        match self.top {
            Some(t) if k <= t => {
                if k.saturating_add(JOIN_WINDOW) <= t {
                    return Seen::Stale;
                }
                let (w, b) = Self::slot(k);
                if self.bits[w] & b != 0 {
                    Seen::Again
                } else {
                    self.bits[w] |= b;
                    Seen::First
                }
            }
            _ => {
                // A new largest key: the keys it passes leave the window.
                match self.top {
                    Some(t) if k - t < JOIN_WINDOW => {
                        for j in t + 1..=k {
                            let (w, b) = Self::slot(j);
                            self.bits[w] &= !b;
                        }
                    }
                    _ => self.bits.fill(0),
                }
                self.top = Some(k);
                self.set(k);
                Seen::First
            }
        }
    }

    /// Whether key `k` can no longer be new: the topic is [`JOIN_WINDOW`] past it.
    #[inline]
    pub(crate) fn settled(&self, k: u64) -> bool {
        self.top.is_some_and(|t| k.saturating_add(JOIN_WINDOW) <= t)
    }

    /// The smallest key that can still be new (0 before any key).
    pub(crate) fn lowest_open(&self) -> u64 {
        self.top.map_or(0, |t| t.saturating_sub(JOIN_WINDOW - 1))
    }

    /// The smallest key a join map of this topic's keys keeps ([`MAX_KEY_SPAN`]).
    pub(crate) fn lowest_kept(&self) -> u64 {
        self.top.map_or(0, |t| t.saturating_sub(MAX_KEY_SPAN))
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn first_seen_keeps_a_window_below_the_largest_key() {
        let mut f = FirstSeen::new();
        assert_eq!(f.note(10), Seen::First);
        assert_eq!(f.note(10), Seen::Again);
        assert_eq!(f.note(12), Seen::First);
        assert_eq!(f.note(11), Seen::First, "a key passed over is still new");
        assert_eq!(f.note(11), Seen::Again);
        assert!(!f.settled(12));
        assert_eq!(f.note(12 + JOIN_WINDOW), Seen::First);
        assert!(f.settled(12));
        assert!(!f.settled(13));
        assert_eq!(f.note(12), Seen::Stale);
        assert_eq!(
            f.note(13),
            Seen::First,
            "13 was never seen and is in the window"
        );
        assert_eq!(f.note(u64::MAX), Seen::Stale);
        // A jump past the whole window forgets everything below it.
        assert_eq!(f.note(10 * JOIN_WINDOW), Seen::First);
        assert_eq!(f.note(10 * JOIN_WINDOW - 1), Seen::First);
    }
}
