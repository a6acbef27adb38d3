//! The bench's integration tests, one test binary with a module per subject: real
//! processes (`msr-hil`, `plant-daemon`, `controller`) over real iceoryx2, real MCAP files.
//! Run one subject with `cargo test --release --test it SUBJECT::` (e.g. `faults::`).
//!
//! The tests of every module run as threads of this one process: a test's names (instance,
//! temporary folder) are its own across the binary ([`common::instance`],
//! [`common::temp_dir`]), and the few tests that need the machine to themselves take it
//! ([`common::one_at_a_time`]) while every other holds [`common::beside_others`].

mod common;

mod bench;
mod byoc;
mod docs;
mod faults;
mod live;
mod process;
mod remote;
mod resim_faults;
mod standing;
mod timing;
