//! The min/max envelope of a series over a run of unknown length (the whole-run series of
//! the figures, [`super::stream`]): bounded memory, exact extremes per bucket.

/// Time buckets per series of a figure after decimation (two points each).
pub const BUCKETS: usize = 1200;
/// Time buckets of a whole-run envelope, at most (at least half of them are in use once
/// a series outgrows [`ENVELOPE_RAW`] samples).
pub const ENVELOPE_BUCKETS: usize = 2048;
/// Samples an envelope keeps as they are before it starts bucketing.
pub const ENVELOPE_RAW: usize = 2 * BUCKETS;

/// A min/max envelope of one series over a time range not known in advance. Keeps the
/// first [`ENVELOPE_RAW`] samples as they are; then buckets them by time, keeping each
/// bucket's lowest and highest sample, and merges neighbouring buckets pairwise (doubling
/// their width) whenever the series outgrows [`ENVELOPE_BUCKETS`]. Non-finite samples
/// are dropped (the figures never draw them).
#[derive(Debug, Clone, Default, PartialEq)]
pub(crate) struct Envelope {
    raw: Vec<(f64, f64)>,
    x0: f64,
    width: f64,
    buckets: Vec<Option<[(f64, f64); 2]>>,
}

fn merge(a: Option<[(f64, f64); 2]>, b: Option<[(f64, f64); 2]>) -> Option<[(f64, f64); 2]> {
    match (a, b) {
        (Some([alo, ahi]), Some([blo, bhi])) => Some([
            if blo.1 < alo.1 { blo } else { alo },
            if bhi.1 > ahi.1 { bhi } else { ahi },
        ]),
        (a, None) => a,
        (None, b) => b,
    }
}

impl Envelope {
    /// Adds a sample.
    #[inline]
    pub(crate) fn push(&mut self, x: f64, y: f64) {
        if !(x.is_finite() && y.is_finite()) {
            return;
        }
        if self.buckets.is_empty() {
            self.raw.push((x, y));
            if self.raw.len() > ENVELOPE_RAW {
                self.start_buckets();
            }
            return;
        }
        self.bucket(x, y);
    }

    fn start_buckets(&mut self) {
        let raw = std::mem::take(&mut self.raw);
        let lo = raw.iter().map(|p| p.0).fold(f64::INFINITY, f64::min);
        let hi = raw.iter().map(|p| p.0).fold(f64::NEG_INFINITY, f64::max);
        self.x0 = lo;
        // The samples so far fill half the buckets: room to grow before the first merge.
        self.width = (hi - lo).max(1e-9) / (ENVELOPE_BUCKETS / 2) as f64;
        self.buckets = vec![None; ENVELOPE_BUCKETS];
        for (x, y) in raw {
            self.bucket(x, y);
        }
    }

    #[inline]
    fn bucket(&mut self, x: f64, y: f64) {
        let mut i = ((x - self.x0) / self.width).max(0.0);
        while i >= ENVELOPE_BUCKETS as f64 {
            let n = ENVELOPE_BUCKETS / 2;
            for j in 0..n {
                self.buckets[j] = merge(self.buckets[2 * j], self.buckets[2 * j + 1]);
            }
            self.buckets[n..].fill(None);
            self.width *= 2.0;
            i = ((x - self.x0) / self.width).max(0.0);
        }
        let b = &mut self.buckets[i as usize];
        *b = merge(*b, Some([(x, y), (x, y)]));
    }

    /// The envelope as points in time order: every sample while there are few, else each
    /// bucket's lowest and highest sample.
    pub(crate) fn points(&self) -> Vec<(f64, f64)> {
        if self.buckets.is_empty() {
            return self.raw.clone();
        }
        let mut out = Vec::with_capacity(2 * ENVELOPE_BUCKETS);
        for [lo, hi] in self.buckets.iter().flatten().copied() {
            if lo == hi {
                out.push(lo);
            } else if lo.0 <= hi.0 {
                out.extend([lo, hi]);
            } else {
                out.extend([hi, lo]);
            }
        }
        out
    }

    /// Samples or buckets held.
    pub(crate) fn retained(&self) -> usize {
        self.raw.len() + self.buckets.iter().flatten().count()
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn an_envelope_keeps_the_extremes_of_every_stretch() {
        // A million samples of a noisy sine with a few spikes.
        let n = 1_000_000usize;
        let y = |i: usize| {
            let x = i as f64 * 1e-4;
            let spike = if i.is_multiple_of(99_991) { 5.0 } else { 0.0 };
            (x * 3.0).sin() + ((i * 7919) % 1000) as f64 * 1e-4 + spike
        };
        let mut e = Envelope::default();
        for i in 0..n {
            e.push(i as f64 * 1e-4, y(i));
        }
        let pts = e.points();
        assert!(pts.len() <= 2 * ENVELOPE_BUCKETS, "{}", pts.len());
        assert!(pts.len() >= ENVELOPE_BUCKETS, "{}", pts.len());
        assert!(pts.windows(2).all(|w| w[0].0 <= w[1].0), "time order");
        // Over any stretch of the final bucket grid, the envelope's min and max are the
        // samples' min and max.
        let width = e.width;
        for b in (0..ENVELOPE_BUCKETS).step_by(97) {
            let (lo, hi) = (e.x0 + b as f64 * width, e.x0 + (b + 1) as f64 * width);
            let inside = |x: f64| x >= lo && x < hi;
            let raw = (0..n).filter(|&i| inside(i as f64 * 1e-4)).map(y);
            let (rmin, rmax) = raw.fold((f64::INFINITY, f64::NEG_INFINITY), |(a, b), v| {
                (a.min(v), b.max(v))
            });
            let got = pts.iter().filter(|p| inside(p.0)).map(|p| p.1);
            let (gmin, gmax) = got.fold((f64::INFINITY, f64::NEG_INFINITY), |(a, b), v| {
                (a.min(v), b.max(v))
            });
            assert_eq!((gmin, gmax), (rmin, rmax), "bucket {b}");
        }
        let top = pts.iter().map(|p| p.1).fold(f64::NEG_INFINITY, f64::max);
        assert!(top > 5.0, "the spikes are kept: {top}");
        // Few samples stay as they are.
        let mut small = Envelope::default();
        for i in 0..100 {
            small.push(i as f64, i as f64);
        }
        small.push(f64::NAN, 1.0);
        assert_eq!(small.points().len(), 100);
    }
}
