//! The run machinery: one `msr-hil run` from start to end. Launching and supervising the
//! processes ([`launch`], [`run`], [`external`]), the recorder threads ([`recorder`]), the
//! run's phases and progress ([`phases`], [`progress`], [`timestamp`]), the process and
//! timing faults it executes ([`faults`]), its JUnit report ([`junit`]) and the test hook
//! that pauses it ([`pause_hook`]).

pub mod external;
pub mod faults;
pub mod junit;
pub mod launch;
pub mod pause_hook;
pub mod phases;
pub mod progress;
pub mod readiness;
pub mod recorder;
pub mod run;
pub mod timestamp;
