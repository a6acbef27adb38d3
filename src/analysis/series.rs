//! Time series extracted once from a run and shared by the summary and the figures, so
//! both use exactly the same definitions of time and of the true errors.

use crate::run_data::RunData;
use msr_shared::wire::ControllerTelemetry;
use std::collections::BTreeMap;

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
        let mut plant_by_seq: BTreeMap<u64, usize> = BTreeMap::new();
        for (i, p) in run.plant.iter().enumerate() {
            plant_by_seq.entry(p.header.seq).or_insert(i);
        }
        let mut sensor_time: BTreeMap<u64, f64> = BTreeMap::new();
        for s in &run.sensor {
            sensor_time
                .entry(s.header.seq)
                .or_insert(s.plant_time_ns as f64 * 1e-9);
        }
        let mut ctrl_by_sensor: BTreeMap<u64, usize> = BTreeMap::new();
        for (i, c) in run.controller.iter().enumerate() {
            ctrl_by_sensor.entry(c.sensor_seq).or_insert(i);
        }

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
            if let Some(&ci) = ctrl_by_sensor.get(&p.header.seq) {
                s.t_er.push(p.time_s);
                s.er1.push(run.controller[ci].xrd1 - p.xr[0]);
                s.er2.push(xrd2 - p.xr[1]);
            }
        }
        for (i, c) in run.controller.iter().enumerate() {
            let t = plant_by_seq
                .get(&c.sensor_seq)
                .map(|&pi| run.plant[pi].time_s)
                .or_else(|| sensor_time.get(&c.sensor_seq).copied());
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
        f: impl Fn(&ControllerTelemetry) -> f64 + 'a,
    ) -> impl Iterator<Item = (f64, f64)> + 'a {
        self.t_ctrl
            .iter()
            .zip(&self.ctrl_idx)
            .map(move |(&t, &i)| (t, f(&run.controller[i])))
    }

    /// `(plant time, f(plant truth))` for every plant truth.
    pub fn plant<'a>(
        &'a self,
        run: &'a RunData,
        f: impl Fn(&msr_shared::wire::PlantTruth) -> f64 + 'a,
    ) -> impl Iterator<Item = (f64, f64)> + 'a {
        self.t_plant
            .iter()
            .zip(&run.plant)
            .map(move |(&t, p)| (t, f(p)))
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
