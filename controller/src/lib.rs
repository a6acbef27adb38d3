//! The controller: the paper's adaptive Lyapunov-based impact controller (and a PD
//! baseline) as pure structs, the measurement path of the I/O board, and the
//! hard-real-time loop that runs them as a separate process.

#![forbid(unsafe_code)]

pub mod law;
pub mod measurement;
pub mod sanity;
pub mod saturation;

pub mod cli;
pub mod cycle;
pub mod overrun;
pub mod runner;
pub mod tuning;
