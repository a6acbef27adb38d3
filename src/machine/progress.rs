//! The live progress bar of `msr-hil run` (drawn on stderr only when it is a terminal).

use crate::machine::recorder::LiveStats;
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

    /// Prints `line` on stderr, above the bar when one is drawn.
    pub fn println(&self, line: &str) {
        if self.bar.is_hidden() {
            eprintln!("{line}");
        } else {
            self.bar.println(line);
        }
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

/// Progress over the entries of a long command (`msr-hil faults`, `msr-hil latency
/// --sweep`): entry n of N, elapsed time, the entry now running and the last result. Drawn
/// on stderr only when it is a terminal; in a pipe it draws nothing and [`Steps::println`]
/// prints plain lines.
#[derive(Debug)]
pub struct Steps {
    bar: ProgressBar,
}

impl Steps {
    /// A bar over `n` entries, each counted as one `unit` (e.g. "faults", "rates").
    pub fn new(n: usize, unit: &str) -> Self {
        let bar =
            ProgressBar::with_draw_target(Some(n as u64), ProgressDrawTarget::stderr_with_hz(4));
        let template = format!(
            "{{spinner}} [{{elapsed_precise}}] {{bar:20}} {{pos}}/{{len}} {unit}  now {{prefix}}  last: {{msg}}"
        );
        let style = ProgressStyle::with_template(&template)
            .unwrap_or_else(|_| ProgressStyle::default_bar());
        bar.set_style(style);
        bar.set_message("–");
        if !bar.is_hidden() {
            // Elapsed time moves while one entry runs for seconds.
            bar.enable_steady_tick(std::time::Duration::from_millis(250));
        }
        Self { bar }
    }

    /// Whether the bar is drawn (stderr is a terminal).
    pub fn drawn(&self) -> bool {
        !self.bar.is_hidden()
    }

    /// Entry `name` starts.
    pub fn start(&self, name: &str) {
        self.bar.set_prefix(name.to_string());
    }

    /// One entry more to run (an entry run again).
    pub fn one_more(&self) {
        self.bar.inc_length(1);
    }

    /// The running entry ended with `result`: counts it and shows the result.
    pub fn done(&self, result: &str) {
        self.bar.inc(1);
        self.bar.set_message(result.to_string());
    }

    /// Prints `line` on stderr, above the bar when one is drawn.
    pub fn println(&self, line: &str) {
        if self.bar.is_hidden() {
            eprintln!("{line}");
        } else {
            self.bar.println(line);
        }
    }

    /// Runs `f` (which prints on stdout) with the bar cleared, then redraws it.
    pub fn suspend<R>(&self, f: impl FnOnce() -> R) -> R {
        self.bar.suspend(f)
    }

    /// Removes the bar (the command's own output follows).
    pub fn finish(&self) {
        self.bar.finish_and_clear();
    }
}
