//! The live progress bar of `msr-hil run` (drawn on stderr only when it is a terminal).

use crate::recorder::LiveStats;
use indicatif::{ProgressBar, ProgressDrawTarget, ProgressStyle};
use msr_shared::Scenario;

/// A progress bar over the run's control cycles.
#[derive(Debug)]
pub struct Progress {
    bar: ProgressBar,
}

impl Progress {
    /// A bar for `sc`'s number of cycles.
    pub fn new(sc: &Scenario) -> Self {
        let bar =
            ProgressBar::with_draw_target(Some(sc.cycles()), ProgressDrawTarget::stderr_with_hz(8));
        let style = ProgressStyle::with_template(
            "{spinner} [{elapsed_precise}] {bar:30} {pos}/{len} cycles  {msg}",
        )
        .unwrap_or_else(|_| ProgressStyle::default_bar());
        bar.set_style(style);
        Self { bar }
    }

    /// Shows the latest figures.
    pub fn update(&self, live: &LiveStats) {
        self.bar.set_position(live.cycles);
        self.bar.set_message(message(live));
    }

    /// Prints a line above the bar (the bar is drawn again below it).
    pub fn println(&self, line: &str) {
        self.bar.println(line);
    }

    /// Leaves the final state on screen.
    pub fn finish(&self, live: &LiveStats) {
        self.update(live);
        self.bar.finish();
    }
}

/// The live figures as one line.
pub fn message(l: &LiveStats) -> String {
    format!(
        "t = {:6.3} s  contact {}  |em| = {:8.1} µm  |er| = ({:7.1}, {:7.1}) µm  overruns {}",
        l.plant_time_s,
        if l.contact { "yes" } else { "no " },
        l.em_abs_m * 1e6,
        l.er_abs_m[0] * 1e6,
        l.er_abs_m[1] * 1e6,
        l.overruns
    )
}
