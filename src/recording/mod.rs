//! The recording layer: what a run's files are and how they are read and written. The
//! decoded run ([`run_data`]), `run.mcap` I/O and recovery ([`mcap_io`]), the gate of an
//! attached recording ([`gate`]) and the debug recording of every register window
//! ([`window_log`]). Nothing here knows about processes, analysis or the command line.

pub mod gate;
pub mod mcap_io;
pub mod run_data;
pub mod window_log;
