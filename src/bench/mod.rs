//! The bench command: launching, supervising and stopping the processes.

pub mod launch;
pub mod progress;
pub mod run;
pub mod timestamp;
