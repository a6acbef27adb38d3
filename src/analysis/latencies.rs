//! The latency histograms the analysis fills as the run's messages come ([`super::stream`])
//! and the summary and the latency figure read.

use msr_shared::histogram::Histogram;

/// The latency histograms of a run (shared with the latency figure).
#[derive(Clone, Debug)]
pub(crate) struct Latencies {
    pub wake_lateness: Histogram,
    pub compute: Histogram,
    pub sensor_to_command: Histogram,
    pub sample_age: Histogram,
    pub command_transport: Histogram,
    pub sensor_transport: Histogram,
    pub period_jitter: Histogram,
    /// Wake-lateness samples that were negative (early) and clamped to 0.
    pub early_wakes: u64,
}

impl Latencies {
    /// Empty histograms.
    pub(crate) fn new() -> Self {
        Latencies {
            wake_lateness: Histogram::new(),
            compute: Histogram::new(),
            sensor_to_command: Histogram::new(),
            sample_age: Histogram::new(),
            command_transport: Histogram::new(),
            sensor_transport: Histogram::new(),
            period_jitter: Histogram::new(),
            early_wakes: 0,
        }
    }
}
