//! `msr-hil run` and what it writes: the run folder, the recording, the report, bad input,
//! a full disk, JUnit.

mod bad_input;
mod disk_full;
mod hostile_recordings;
mod junit;
mod recorder;
mod run;
mod run_folder_truth;
