//! The bench command: launching, supervising and stopping the processes.

pub mod attach;
pub mod external;
pub mod junit;
pub mod launch;
pub mod phases;
pub mod progress;
pub mod remote;
pub mod run;
pub mod timestamp;
