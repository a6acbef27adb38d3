//! msr-hil, the bench: launches the plant daemon and the controller, records every
//! service to MCAP, computes the run summary and draws the paper's figures, and hosts the
//! tools (recover, report, ...).

pub mod analysis;
pub mod bench;
#[cfg(feature = "remote")]
pub mod bridge;
pub mod compare;
pub mod conform;
pub mod device;
pub mod doctor;
pub mod faults;
pub mod junit;
pub mod latency;
pub mod live;
pub mod mcap_io;
pub mod pause_hook;
pub mod recorder;
pub mod recording_gate;
pub mod reference;
pub mod replay;
pub mod resim;
pub mod resim_faults;
pub mod run_data;
pub mod tuning;
pub mod window_log;
