//! The injector's two fixed containers (no allocation after set-up).

/// A fixed first-in first-out queue of up to `N` values; what does not fit is counted as
/// lost.
#[derive(Debug, Clone, Copy)]
pub(super) struct Queue<T: Copy, const N: usize> {
    items: [T; N],
    len: usize,
    lost: u64,
}

impl<T: Copy, const N: usize> Queue<T, N> {
    pub(super) fn new(fill: T) -> Self {
        Self {
            items: [fill; N],
            len: 0,
            lost: 0,
        }
    }

    pub(super) fn push(&mut self, v: T) {
        if self.len < N {
            self.items[self.len] = v;
            self.len += 1;
        } else {
            self.lost += 1;
        }
    }

    pub(super) fn pop(&mut self) -> Option<T> {
        if self.len == 0 {
            return None;
        }
        let v = self.items[0];
        self.items.copy_within(1..self.len, 0);
        self.len -= 1;
        Some(v)
    }
}

/// Values kept by a [`Ring`]: the longest delay in cycles, plus the newest.
pub(super) const RING: usize = msr_shared::faults::MAX_DELAY_CYCLES as usize + 1;

/// A small ring of the last [`RING`] values.
#[derive(Debug, Clone, Copy)]
pub(super) struct Ring<T: Copy> {
    buf: [T; RING],
    head: usize,
    len: usize,
}

impl<T: Copy + Default> Ring<T> {
    pub(super) fn new() -> Self {
        Self {
            buf: [T::default(); RING],
            head: 0,
            len: 0,
        }
    }

    pub(super) fn push(&mut self, v: T) {
        self.buf[self.head] = v;
        self.head = (self.head + 1) % RING;
        self.len = (self.len + 1).min(RING);
    }

    /// The value pushed `back` pushes ago (0: the newest).
    pub(super) fn back(&self, back: usize) -> Option<T> {
        (back < self.len).then(|| self.buf[(self.head + RING - 1 - back) % RING])
    }

    /// Values held.
    pub(super) fn len(&self) -> usize {
        self.len
    }

    pub(super) fn clear(&mut self) {
        self.len = 0;
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn a_queue_keeps_order_and_counts_what_did_not_fit() {
        let mut q: Queue<u8, 2> = Queue::new(0);
        q.push(1);
        q.push(2);
        q.push(3);
        assert_eq!(
            (q.pop(), q.pop(), q.pop(), q.lost),
            (Some(1), Some(2), None, 1)
        );
    }

    #[test]
    fn a_ring_gives_the_value_pushed_so_many_pushes_ago() {
        let mut r: Ring<u64> = Ring::new();
        assert_eq!(r.back(0), None);
        for v in 0..(RING as u64 + 3) {
            r.push(v);
        }
        assert_eq!(r.len(), RING);
        assert_eq!(r.back(0), Some(RING as u64 + 2));
        assert_eq!(r.back(RING - 1), Some(3));
        assert_eq!(r.back(RING), None);
        r.clear();
        assert_eq!(r.back(0), None);
    }
}
