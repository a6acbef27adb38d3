//! `msr-hil watch`: a terminal dashboard of a running bench, redrawn several times a
//! second with plain ANSI escapes on a terminal, or printed as one plain line per refresh
//! when the output is not a terminal. Ends on Ctrl-C or when the run ends.

/// Prints a line to stdout, ignoring a closed pipe (`| head`) instead of panicking.
macro_rules! say {
    ($($t:tt)*) => {{
        use std::io::Write as _;
        let _ = writeln!(std::io::stdout(), $($t)*);
    }};
}

use super::{TapSink, Taps, is_final};
use msr_shared::wire::EventRecord;
use msr_shared::wire::{ControllerStatus, ControllerTelemetry, PlantTruth};
use std::io::Write;
use std::sync::Arc;
use std::sync::atomic::{AtomicBool, Ordering};
use std::time::{Duration, Instant};

/// Command line of `msr-hil watch`.
#[derive(Debug, clap::Args)]
pub struct WatchCli {
    /// Bench instance to watch (`msr-hil run --instance NAME`).
    #[arg(long)]
    pub instance: String,
    /// Refresh period, s.
    #[arg(long, default_value_t = 0.2)]
    pub interval: f64,
    /// Plain lines even on a terminal.
    #[arg(long)]
    pub plain: bool,
    /// Seconds to wait for the bench to appear.
    #[arg(long, default_value_t = 30.0)]
    pub wait: f64,
}

/// What the dashboard shows, updated from the samples.
#[derive(Debug, Clone, Default)]
pub struct Dashboard {
    /// Last controller telemetry.
    pub ctrl: Option<ControllerTelemetry>,
    /// Last plant truth.
    pub plant: Option<PlantTruth>,
    /// Telemetry records since the last refresh.
    pub ctrl_count: u64,
    /// Plant truths since the last refresh.
    pub plant_count: u64,
    /// Worst wake lateness since the last refresh, ns.
    pub worst_lateness_ns: i64,
    /// Worst compute time since the last refresh, ns.
    pub worst_compute_ns: u64,
    /// Last few event texts.
    pub events: Vec<String>,
    /// A final status (finished or safe stop) has been seen.
    pub ended: bool,
}

impl TapSink for Dashboard {
    fn controller(&mut self, t: &ControllerTelemetry) {
        if is_final(t.status) {
            self.ended = true;
        }
        self.on_ctrl(t);
    }
    fn plant(&mut self, p: &PlantTruth) {
        self.on_plant(p);
    }
    fn event(&mut self, e: &EventRecord) {
        self.on_event(e.text());
    }
}

impl Dashboard {
    /// Takes one telemetry record.
    pub fn on_ctrl(&mut self, t: &ControllerTelemetry) {
        self.ctrl = Some(*t);
        self.ctrl_count += 1;
        self.worst_lateness_ns = self.worst_lateness_ns.max(t.wake_lateness_ns);
        self.worst_compute_ns = self.worst_compute_ns.max(t.compute_ns);
    }

    /// Takes one plant truth.
    pub fn on_plant(&mut self, p: &PlantTruth) {
        self.plant = Some(*p);
        self.plant_count += 1;
    }

    /// Takes one event text.
    pub fn on_event(&mut self, text: &str) {
        self.events.push(text.to_string());
        if self.events.len() > 4 {
            self.events.remove(0);
        }
    }

    /// The dashboard lines for a window of `dt` seconds; resets the window counters.
    pub fn render(&mut self, dt: f64) -> Vec<String> {
        let mut l = Vec::new();
        let rate = |n: u64| n as f64 / dt.max(1e-3);
        l.push(format!(
            "rates: controller {:.0} Hz  plant {:.0} Hz   worst wake lateness {:.1} µs  worst compute {:.1} µs",
            rate(self.ctrl_count),
            rate(self.plant_count),
            self.worst_lateness_ns as f64 / 1e3,
            self.worst_compute_ns as f64 / 1e3
        ));
        match &self.ctrl {
            Some(c) => {
                let st = ControllerStatus::from_code(c.status)
                    .map(|s| s.name())
                    .unwrap_or("?");
                l.push(format!(
                    "controller: cycle {}  status {st}  overruns {}  contact {}",
                    c.header.seq,
                    c.overruns,
                    if c.contact > 0.5 { "yes" } else { "no" }
                ));
                l.push(format!(
                    "errors: em {:+.3} mm  er1 {:+.3} mm  er2 {:+.3} mm",
                    c.em * 1e3,
                    c.er[0] * 1e3,
                    c.er[1] * 1e3
                ));
                l.push(format!(
                    "torques: applied {:+8.2} {:+8.2} N·m   computed {:+9.2} {:+9.2} N·m",
                    c.tau_applied[0], c.tau_applied[1], c.tau_computed[0], c.tau_computed[1]
                ));
            }
            None => l.push("controller: no telemetry yet".into()),
        }
        match &self.plant {
            Some(p) => l.push(format!(
                "plant: t {:.3} s  contact force {:.2} N  active faults {:#x}  amp status {:#x} {:#x}",
                p.time_s, p.contact_force, p.active_faults, p.amp_status[0], p.amp_status[1]
            )),
            None => l.push("plant: no truth yet".into()),
        }
        for e in &self.events {
            l.push(format!("event: {e}"));
        }
        self.ctrl_count = 0;
        self.plant_count = 0;
        self.worst_lateness_ns = 0;
        self.worst_compute_ns = 0;
        l
    }
}

fn is_tty() -> bool {
    // SAFETY: isatty only inspects the file descriptor.
    unsafe { libc::isatty(1) == 1 }
}

/// Runs the dashboard until `stop` is set or the run ends. Returns the exit code.
pub fn run(cli: &WatchCli, stop: &AtomicBool) -> anyhow::Result<u8> {
    if !(cli.interval.is_finite() && (0.02..=10.0).contains(&cli.interval)) {
        anyhow::bail!(
            "invalid value for `--interval`: {}; allowed: 0.02 to 10 s",
            cli.interval
        );
    }
    let mut taps = Taps::open(
        &cli.instance,
        "watch",
        Duration::from_secs_f64(cli.wait.max(0.1)),
        stop,
    )?;
    let ansi = !cli.plain && is_tty();
    let mut d = Dashboard::default();
    let period = Duration::from_secs_f64(cli.interval);
    let mut last = Instant::now();
    let mut out = std::io::stdout();
    let mut ended_at: Option<Instant> = None;
    loop {
        taps.drain(&mut d)?;
        if (d.ended || taps.controller_gone()) && ended_at.is_none() {
            ended_at = Some(Instant::now());
        }
        let finishing = ended_at.is_some_and(|t| t.elapsed() > Duration::from_millis(300));
        let quit = stop.load(Ordering::Relaxed);
        if last.elapsed() >= period || finishing || quit {
            let dt = last.elapsed().as_secs_f64();
            last = Instant::now();
            let lines = d.render(dt);
            let text = if ansi {
                let mut s = format!("\x1b[H\x1b[2Jmsr-hil watch — instance {}\n", cli.instance);
                for l in &lines {
                    s.push_str(l);
                    s.push('\n');
                }
                s
            } else {
                format!("{}\n", lines.join(" | "))
            };
            // A closed pipe ends the viewer quietly.
            if out
                .write_all(text.as_bytes())
                .and_then(|_| out.flush())
                .is_err()
            {
                return Ok(0);
            }
        }
        if finishing {
            say!("watch: the run has ended");
            return Ok(0);
        }
        if quit {
            say!("watch: interrupted");
            return Ok(0);
        }
        std::thread::sleep(Duration::from_millis(10));
    }
}

/// `msr-hil watch` entry point: installs no signal handler itself (the caller passes the
/// flag its Ctrl-C handler sets). Returns the exit code.
pub fn main(cli: &WatchCli, stop: Arc<AtomicBool>) -> u8 {
    match run(cli, &stop) {
        Ok(c) => c,
        Err(e) => {
            eprintln!(
                "msr-hil watch: {}",
                msr_shared::errors::chain_text(e.as_ref())
            );
            2
        }
    }
}
