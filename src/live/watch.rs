//! `msr-hil watch`: a dashboard of a running bench. On a terminal it is a full-screen
//! ratatui view ([`view`]) that fits the window and redraws on resize, with sparklines of
//! |em| and of the contact force; it quits on `q` or Ctrl-C. With `--plain`, or when stdout
//! is not a terminal, it prints one short line per refresh ([`plain`]). Either way it says
//! what it waits for until the bench is there, and ends by itself when the run ends.
//!
//! The state ([`state::Dashboard`]) is fed by the samples and knows nothing of drawing;
//! the view is a pure function of it.

pub mod plain;
pub mod state;
mod terminal;
pub mod view;

/// Prints a line to stdout, ignoring a closed pipe (`| head`) instead of panicking.
macro_rules! say {
    ($($t:tt)*) => {{
        use std::io::Write as _;
        let _ = writeln!(std::io::stdout(), $($t)*);
    }};
}

use super::Taps;
use msr_shared::seconds::{Seconds, VALUE_NAME};
use plain::PlainLines;
use state::{Dashboard, Phase};
use std::io::{IsTerminal, Write};
use std::sync::Arc;
use std::sync::atomic::{AtomicBool, Ordering};
use std::time::{Duration, Instant};
use terminal::{Input, Screen};

/// Command line of `msr-hil watch`.
#[derive(Debug, clap::Args)]
pub struct WatchCli {
    /// Bench instance to watch (`msr-hil run --instance NAME`).
    #[arg(long)]
    pub instance: String,
    /// Refresh period, s (0.02 to 10).
    #[arg(long, value_name = VALUE_NAME, default_value = "0.2", allow_negative_numbers = true,
          value_parser = INTERVAL)]
    pub interval: Duration,
    /// One short line per refresh instead of the full-screen dashboard (the default when
    /// stdout is not a terminal).
    #[arg(long)]
    pub plain: bool,
    /// Seconds to wait for the bench to appear.
    #[arg(long, value_name = VALUE_NAME, default_value = "30", allow_negative_numbers = true,
          value_parser = WAIT)]
    pub wait: Duration,
}

/// `--interval`.
const INTERVAL: Seconds = Seconds::between(0.02, 10.0);
/// `--wait`: up to a day.
const WAIT: Seconds = Seconds::up_to(86_400.0);
/// The shortest wait for the bench (`--wait 0` looks once, this long).
const MIN_WAIT: Duration = Duration::from_millis(100);

/// How long the viewer keeps reading after the run has ended (the last samples).
const TAIL: Duration = Duration::from_millis(300);
/// The loop's pause between two drains (the lockstep bench's buffers are drained
/// continuously).
const TICK: Duration = Duration::from_millis(10);

/// Why the viewer stopped.
enum End {
    /// The run ended.
    RunEnded,
    /// Ctrl-C, SIGTERM, or `q`.
    Interrupted,
    /// stdout was closed (`| head`).
    Closed,
}

fn checked(cli: &WatchCli) -> anyhow::Result<Duration> {
    msr_shared::services::ServiceNames::new(&cli.instance)?;
    Ok(cli.interval)
}

/// Tracks the end of the run: a final status or the controller's publisher gone, then
/// [`TAIL`] more of reading.
#[derive(Default)]
struct Ending(Option<Instant>);

impl Ending {
    /// True once the end has been seen.
    fn started(&self) -> bool {
        self.0.is_some()
    }

    /// True once the tail after the end has been read.
    fn over(&mut self, d: &Dashboard, taps: &Taps) -> bool {
        if self.0.is_none() && (d.ended() || taps.controller_gone()) {
            self.0 = Some(Instant::now());
        }
        self.0.is_some_and(|t| t.elapsed() > TAIL)
    }
}

/// The plain viewer: a line when it starts waiting, then one line per refresh.
fn run_plain(cli: &WatchCli, stop: &AtomicBool) -> anyhow::Result<End> {
    let period = checked(cli)?;
    let timeout = cli.wait.max(MIN_WAIT);
    let mut said = false;
    let mut taps = Taps::open_with(&cli.instance, "watch", timeout, |_| {
        if !said {
            said = true;
            say!(
                "watch: waiting up to {} s for bench instance {:?}: looking for {}",
                msr_shared::clock::secs_text(timeout.as_secs_f64()),
                cli.instance,
                Taps::looking_for(&cli.instance)
            );
        }
        std::thread::sleep(Duration::from_millis(50));
        !stop.load(Ordering::Relaxed)
    })?;
    let mut d = Dashboard::new(
        &cli.instance,
        Phase::Watching {
            relayed: taps.relayed(),
        },
    );
    let start = Instant::now();
    let mut lines = PlainLines::default();
    let mut last = Instant::now();
    let mut out = std::io::stdout();
    let mut ending = Ending::default();
    loop {
        d.set_clock(start.elapsed());
        taps.drain(&mut d)?;
        let over = ending.over(&d, &taps);
        let quit = stop.load(Ordering::Relaxed);
        if last.elapsed() >= period || over || quit {
            d.refresh(last.elapsed().as_secs_f64());
            last = Instant::now();
            // After the end, a window without samples or new events repeats the last line.
            let idle = d
                .window
                .is_some_and(|w| w.ctrl_hz == 0.0 && w.plant_hz == 0.0)
                && !lines.has_new_events(&d);
            if !(ending.started() && idle) {
                let mut text = lines.line(&d);
                text.push('\n');
                if out
                    .write_all(text.as_bytes())
                    .and_then(|_| out.flush())
                    .is_err()
                {
                    return Ok(End::Closed);
                }
            }
        }
        if over {
            return Ok(End::RunEnded);
        }
        if quit {
            return Ok(End::Interrupted);
        }
        std::thread::sleep(TICK);
    }
}

/// The full-screen viewer. Returns why it stopped and the dashboard as it was last.
fn run_screen(cli: &WatchCli, stop: &AtomicBool) -> anyhow::Result<(End, Dashboard)> {
    let period = checked(cli)?;
    let timeout = cli.wait.max(MIN_WAIT);
    let mut screen = Screen::enter()?;
    let mut d = Dashboard::new(
        &cli.instance,
        Phase::Waiting {
            waited: Duration::ZERO,
            timeout,
            looking_for: Taps::looking_for(&cli.instance),
        },
    );
    // The waiting screen, redrawn at each look until the bench is there.
    let mut failed: Option<std::io::Error> = None;
    let mut quit_key = false;
    let opened = Taps::open_with(&cli.instance, "watch", timeout, |waited| {
        if let Phase::Waiting { waited: w, .. } = &mut d.phase {
            *w = waited;
        }
        let step = screen
            .terminal
            .draw(|f| view::render(f, &d))
            .and_then(|_| terminal::poll_input(Duration::from_millis(50)));
        match step {
            Ok(Some(Input::Quit)) => quit_key = true,
            Ok(_) => {}
            Err(e) => failed = Some(e),
        }
        !(quit_key || failed.is_some() || stop.load(Ordering::Relaxed))
    });
    if let Some(e) = failed {
        return Err(anyhow::Error::new(e).context("terminal"));
    }
    let mut taps = match opened {
        Ok(t) => t,
        Err(_) if quit_key => return Ok((End::Interrupted, d)),
        Err(e) => return Err(e),
    };
    d.phase = Phase::Watching {
        relayed: taps.relayed(),
    };
    let start = Instant::now();
    let mut last = Instant::now();
    let mut ending = Ending::default();
    let mut redraw = true;
    loop {
        d.set_clock(start.elapsed());
        taps.drain(&mut d)?;
        let over = ending.over(&d, &taps);
        let input = terminal::poll_input(TICK)?;
        let quit = input == Some(Input::Quit) || stop.load(Ordering::Relaxed);
        // At the end the figures of the last full window stay (the tail has few samples).
        if last.elapsed() >= period && !over {
            d.refresh(last.elapsed().as_secs_f64());
            last = Instant::now();
            redraw = true;
        }
        if over {
            d.phase = Phase::Ended;
        }
        if redraw || input == Some(Input::Resized) {
            screen.terminal.draw(|f| view::render(f, &d))?;
            redraw = false;
        }
        if over {
            return Ok((End::RunEnded, d));
        }
        if quit {
            return Ok((End::Interrupted, d));
        }
    }
}

/// Runs the viewer until the run ends or it is interrupted (`stop` set, or `q`). Returns
/// the exit code.
pub fn run(cli: &WatchCli, stop: &AtomicBool) -> anyhow::Result<u8> {
    let end = if cli.plain || !std::io::stdout().is_terminal() {
        run_plain(cli, stop)?
    } else {
        // The screen is given back by now: the last figures stay in the scrollback.
        let (end, d) = run_screen(cli, stop)?;
        if !matches!(d.phase, Phase::Waiting { .. }) {
            let mut lines = PlainLines::default();
            let seen = d.events_seen;
            lines.skip_events(seen);
            say!("{}", lines.line(&d));
        }
        end
    };
    match end {
        End::RunEnded => say!("watch: the run has ended"),
        End::Interrupted => say!("watch: interrupted"),
        End::Closed => {}
    }
    Ok(0)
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
