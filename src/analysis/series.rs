//! Time series of a run held in memory, for the comparison figures of `msr-hil replay`
//! (the bench's own summary and figures use [`super::stream`], in bounded memory).

use crate::recording::run_data::RunData;
use msr_shared::wire::ControllerTelemetry;
use std::collections::HashMap;

/// The plant time of each controller cycle of a run held in memory.
pub(crate) struct RunSeries {
    /// Plant time of each telemetry record whose sensor frame is known, s.
    pub t_ctrl: Vec<f64>,
    /// Index into `run.controller` for each entry of `t_ctrl`.
    pub ctrl_idx: Vec<usize>,
}

impl RunSeries {
    /// The plant time of each cycle: that of the (first) plant truth of its frame, else
    /// the frame's own (as [`super::stream`] does for the bench's figures).
    pub fn new(run: &RunData) -> Self {
        let plant_by_seq = SeqIndex::new(run.plant.iter().map(|p| p.header.seq));
        let sensor_by_seq = SeqIndex::new(run.sensor.iter().map(|s| s.header.seq));
        let mut s = RunSeries {
            t_ctrl: Vec::with_capacity(run.controller.len()),
            ctrl_idx: Vec::with_capacity(run.controller.len()),
        };
        for (i, c) in run.controller.iter().enumerate() {
            let t = plant_by_seq
                .get(c.sensor_seq)
                .map(|pi| run.plant[pi].time_s)
                .or_else(|| {
                    sensor_by_seq
                        .get(c.sensor_seq)
                        .map(|si| run.sensor[si].plant_time_ns as f64 * 1e-9)
                });
            if let Some(t) = t {
                s.t_ctrl.push(t);
                s.ctrl_idx.push(i);
            }
        }
        s
    }

    /// `(plant time, f(telemetry))` for every telemetry record with a known time.
    pub fn ctrl<'a>(
        &'a self,
        run: &'a RunData,
        f: impl Fn(&ControllerTelemetry) -> f64 + Clone + 'a,
    ) -> impl Iterator<Item = (f64, f64)> + Clone + 'a {
        self.t_ctrl
            .iter()
            .zip(&self.ctrl_idx)
            .map(move |(&t, &i)| (t, f(&run.controller[i])))
    }
}

/// First index of each sequence number in a list of them. A run's sequence numbers are
/// nearly contiguous, so the index is a dense table over their range; a sparse or huge
/// range (a restarted publisher, a corrupt value) falls back to a hash map. Both give the
/// same answers.
pub(crate) enum SeqIndex {
    /// `slots[seq - base]` is the first index, or `u32::MAX`.
    Dense { base: u64, slots: Vec<u32> },
    /// seq → first index.
    Sparse(HashMap<u64, usize>),
}

impl SeqIndex {
    /// Indexes `seqs`; the first occurrence of a value wins.
    pub fn new(seqs: impl Iterator<Item = u64> + Clone) -> Self {
        let (mut lo, mut hi, mut n) = (u64::MAX, 0u64, 0usize);
        for s in seqs.clone() {
            lo = lo.min(s);
            hi = hi.max(s);
            n += 1;
        }
        let span = hi.wrapping_sub(lo).saturating_add(1);
        let dense = n > 0 && n < u32::MAX as usize && span <= 4 * n as u64 + 64;
        if dense {
            let mut slots = vec![u32::MAX; span as usize];
            for (i, s) in seqs.enumerate() {
                let slot = &mut slots[(s - lo) as usize];
                if *slot == u32::MAX {
                    *slot = i as u32;
                }
            }
            SeqIndex::Dense { base: lo, slots }
        } else {
            let mut m = HashMap::with_capacity(n);
            for (i, s) in seqs.enumerate() {
                m.entry(s).or_insert(i);
            }
            SeqIndex::Sparse(m)
        }
    }

    /// The first index holding `seq`.
    #[inline]
    pub fn get(&self, seq: u64) -> Option<usize> {
        match self {
            SeqIndex::Dense { base, slots } => {
                let i = seq.checked_sub(*base)?;
                let v = *slots.get(usize::try_from(i).ok()?)?;
                (v != u32::MAX).then_some(v as usize)
            }
            SeqIndex::Sparse(m) => m.get(&seq).copied(),
        }
    }
}

#[cfg(test)]
mod tests {
    use super::SeqIndex;

    #[test]
    fn seq_index_dense_and_sparse_agree_and_keep_the_first() {
        let dense = [5u64, 6, 6, 8, 7, 9];
        let sparse = [5u64, 6, 6, 8, 7, 9, 1 << 40];
        let d = SeqIndex::new(dense.iter().copied());
        let s = SeqIndex::new(sparse.iter().copied());
        assert!(matches!(d, SeqIndex::Dense { .. }));
        assert!(matches!(s, SeqIndex::Sparse(_)));
        for q in [0u64, 4, 5, 6, 7, 8, 9, 10, 1 << 40, u64::MAX] {
            let first = dense.iter().position(|&x| x == q);
            assert_eq!(d.get(q), first, "dense {q}");
            let first = sparse.iter().position(|&x| x == q);
            assert_eq!(s.get(q), first, "sparse {q}");
        }
        assert_eq!(SeqIndex::new(std::iter::empty()).get(0), None);
    }
}
