//! Time series extracted once from a run and shared by the summary and the figures, so
//! both use exactly the same definitions of time and of the true errors.

use crate::run_data::RunData;
use msr_shared::wire::ControllerTelemetry;
use std::collections::HashMap;

/// Plant-truth series (one entry per plant truth) and the matched error series.
pub(crate) struct RunSeries {
    /// Plant time of every plant truth, s.
    pub t_plant: Vec<f64>,
    /// True em = xmd − xm at every plant truth, m.
    pub em: Vec<f64>,
    /// Plant time of the plant truths that have a controller cycle on the same sensor
    /// frame (plant truth `seq` = telemetry `sensor_seq`), s.
    pub t_er: Vec<f64>,
    /// True er1 = xrd1 (telemetry of that cycle) − xr1 (truth), m.
    pub er1: Vec<f64>,
    /// True er2 = xrd2 (scenario) − xr2 (truth), m.
    pub er2: Vec<f64>,
    /// Plant time of each telemetry record whose sensor frame is known, s.
    pub t_ctrl: Vec<f64>,
    /// Index into `run.controller` for each entry of `t_ctrl`.
    pub ctrl_idx: Vec<usize>,
}

impl RunSeries {
    /// Extracts the series. `xmd` and `xrd2` are the controller's set points.
    pub fn new(run: &RunData, xmd: f64, xrd2: f64) -> Self {
        // First occurrence wins in both maps (a stale frame reused by several cycles is
        // attributed to the first cycle that read it).
        let plant_by_seq = SeqIndex::new(run.plant.iter().map(|p| p.header.seq));
        let sensor_by_seq = SeqIndex::new(run.sensor.iter().map(|s| s.header.seq));
        let ctrl_by_sensor = SeqIndex::new(run.controller.iter().map(|c| c.sensor_seq));

        let n = run.plant.len();
        let mut s = RunSeries {
            t_plant: Vec::with_capacity(n),
            em: Vec::with_capacity(n),
            t_er: Vec::new(),
            er1: Vec::new(),
            er2: Vec::new(),
            t_ctrl: Vec::with_capacity(run.controller.len()),
            ctrl_idx: Vec::with_capacity(run.controller.len()),
        };
        for p in &run.plant {
            s.t_plant.push(p.time_s);
            s.em.push(xmd - p.xm);
            if let Some(ci) = ctrl_by_sensor.get(p.header.seq) {
                s.t_er.push(p.time_s);
                s.er1.push(run.controller[ci].xrd1 - p.xr[0]);
                s.er2.push(xrd2 - p.xr[1]);
            }
        }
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

    /// `(plant time, f(plant truth))` for every plant truth.
    pub fn plant<'a>(
        &'a self,
        run: &'a RunData,
        f: impl Fn(&msr_shared::wire::PlantTruth) -> f64 + Clone + 'a,
    ) -> impl Iterator<Item = (f64, f64)> + Clone + 'a {
        self.t_plant
            .iter()
            .zip(&run.plant)
            .map(move |(&t, p)| (t, f(p)))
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
        Self::build(seqs, false)
    }

    /// Indexes `seqs`; the last occurrence of a value wins.
    pub fn new_last_wins(seqs: impl Iterator<Item = u64> + Clone) -> Self {
        Self::build(seqs, true)
    }

    fn build(seqs: impl Iterator<Item = u64> + Clone, last_wins: bool) -> Self {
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
                if last_wins || *slot == u32::MAX {
                    *slot = i as u32;
                }
            }
            SeqIndex::Dense { base: lo, slots }
        } else {
            let mut m = HashMap::with_capacity(n);
            for (i, s) in seqs.enumerate() {
                if last_wins {
                    m.insert(s, i);
                } else {
                    m.entry(s).or_insert(i);
                }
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

/// Largest |v| over the samples with `t >= from`, ignoring non-finite values.
pub(crate) fn peak_abs_since(t: &[f64], v: &[f64], from: f64) -> Option<f64> {
    t.iter()
        .zip(v)
        .filter(|(t, v)| **t >= from && v.is_finite())
        .map(|(_, v)| v.abs())
        .reduce(f64::max)
}

/// RMS of v over the samples with `t >= from`, ignoring non-finite values.
pub(crate) fn rms_since(t: &[f64], v: &[f64], from: f64) -> Option<f64> {
    let (mut sum, mut n) = (0.0, 0u64);
    for (_, v) in t
        .iter()
        .zip(v)
        .filter(|(t, v)| **t >= from && v.is_finite())
    {
        sum += v * v;
        n += 1;
    }
    (n > 0).then(|| (sum / n as f64).sqrt())
}

/// Largest |x| over an iterator, ignoring non-finite values; 0 if there is none.
pub(crate) fn peak_abs(values: impl Iterator<Item = f64>) -> f64 {
    values
        .filter(|v| v.is_finite())
        .map(f64::abs)
        .fold(0.0, f64::max)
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
        let d = SeqIndex::new_last_wins(dense.iter().copied());
        let s = SeqIndex::new_last_wins(sparse.iter().copied());
        assert_eq!(d.get(6), Some(2));
        assert_eq!(s.get(6), Some(2));
        assert_eq!(s.get(1 << 40), Some(6));
    }
}
