//! Helpers for the tests of every msr-hil crate, and for nothing else: a dev-dependency
//! only, so no program of the bench is built with them.
//!
//! - [`temp_dir`]: a test's temporary folder, removed when its guard is dropped and kept
//!   (its path printed) when the test fails;
//! - [`alloc_count`]: an allocator that counts a thread's allocations, for the tests that
//!   prove a real-time path allocates nothing.

pub mod alloc_count;
pub mod temp_dir;
