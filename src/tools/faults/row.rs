//! One row of the campaign's table: what one fault run showed. The campaign fills it
//! ([`super::campaign`]), a shard stores it ([`super::shard`]), the JUnit report reads it
//! ([`super::junit`]).

use serde::{Deserialize, Serialize};

/// One row of the table.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct Row {
    /// Fault kind.
    pub fault: String,
    /// Mode of the run.
    pub mode: String,
    /// The fault as the run's scenario gave it: its start, duration and parameters
    /// (`start = 0.35, duration_s = 0.2, ...`; empty when the run gave none).
    #[serde(default)]
    pub params: String,
    /// Plant time of the activation, s.
    pub active_s: Option<f64>,
    /// The fault was detected (safe stop, watchdog trip or counted overruns).
    pub detected: bool,
    /// Detection latency, control cycles.
    pub latency_cycles: Option<f64>,
    /// Detection latency, ms.
    pub latency_ms: Option<f64>,
    /// What the system did.
    pub response: String,
    /// Peak contact force from the activation on, N (after a safe stop this includes the
    /// mass rebounding onto the unpowered arm).
    pub peak_force_n: Option<f64>,
    /// Peak contact force from the activation to the detection, N: what the fault did
    /// while the controller drove blind.
    pub peak_force_to_detection_n: Option<f64>,
    /// Peak |em| during the fault, m.
    pub em_peak_during_m: Option<f64>,
    /// Peak |em| after the fault cleared (to the end of the run), m.
    pub em_peak_after_m: Option<f64>,
    /// Mass position at the end of the run, m (x0 = 0.202: unforced rest).
    pub xm_end_m: Option<f64>,
    /// Safe-stop reason.
    pub safe_stop: Option<String>,
    /// run.mcap readable (after recover at worst) and gaps only where the fault makes them.
    pub data_complete: bool,
    /// Notes on the data (recovered, gaps per topic).
    pub data: String,
    /// The run folder.
    pub out: String,
}

impl Row {
    /// A row of `fault` in `mode` for the run folder `out`, with nothing measured yet.
    pub(crate) fn new(fault: &str, mode: &str, out: String) -> Self {
        Self {
            fault: fault.into(),
            mode: mode.into(),
            params: String::new(),
            active_s: None,
            detected: false,
            latency_cycles: None,
            latency_ms: None,
            response: String::new(),
            peak_force_n: None,
            peak_force_to_detection_n: None,
            em_peak_during_m: None,
            em_peak_after_m: None,
            xm_end_m: None,
            safe_stop: None,
            data_complete: false,
            data: String::new(),
            out,
        }
    }
}
