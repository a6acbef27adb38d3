//! A test-only hook: `MSR_HIL_TEST_PAUSE_AT=<point>` makes the bench stop at that point of
//! its run and wait there until it is killed, so a test can SIGKILL the real process at a
//! chosen instant and look at what the run folder says (`tests/it/bench/run_folder_truth.rs`).
//!
//! The points are the ends of the run's phases as [`crate::bench::phases::Phases::mark`]
//! names them (`process spawn`, `processes run`, `recorder drain`, `summary`, `summary and
//! report files`, `figures`, `file finish`, `check file`, `publish`), the instants between
//! the files the run publishes ([`PUBLISHED_FIGURES`], [`PUBLISHED_REPORT`]), and, in the
//! recorder's writer thread, [`FILE_END`] (the bench's main thread runs on). At
//! the point the bench prints `msr-hil: test hook: paused at <point>` on stderr and sleeps.
//! Unset (the normal case), the hook costs one look at a cached variable per phase.

use std::sync::OnceLock;
use std::time::Duration;

/// The environment variable that names the point to pause at.
pub const ENV: &str = "MSR_HIL_TEST_PAUSE_AT";

/// The point after `figures/` has been moved into the run folder.
pub const PUBLISHED_FIGURES: &str = "published figures";
/// The point after `report.md` has been moved into the run folder.
pub const PUBLISHED_REPORT: &str = "published report";

/// The point in the recorder's writer thread before it writes the end of `run.mcap`
/// (summary section, footer).
pub const FILE_END: &str = "file end";

/// The line printed at the point (followed by the point's name).
pub const PAUSED: &str = "msr-hil: test hook: paused at ";

fn target() -> Option<&'static str> {
    static AT: OnceLock<Option<String>> = OnceLock::new();
    AT.get_or_init(|| std::env::var(ENV).ok().filter(|s| !s.is_empty()))
        .as_deref()
}

/// Reached `point`: when [`ENV`] names it, says so and waits there until killed.
pub fn reached(point: &str) {
    if target() != Some(point) {
        return;
    }
    eprintln!("{PAUSED}{point}");
    loop {
        std::thread::sleep(Duration::from_secs(3600));
    }
}
