//! msr-hil, the bench: launches the plant daemon and the controller, records every
//! service to MCAP, computes the run summary and draws the paper's figures, and hosts the
//! tools (recover, report, ...).

pub mod analysis;
pub mod live;
pub mod machine;
pub mod recording;
pub mod reference;
pub mod tools;
