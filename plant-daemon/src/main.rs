//! `plant-daemon`: emulates the MSR test bed over iceoryx2. See `plant-daemon --help`.

use clap::Parser;
use plant_daemon::cli::Cli;
use plant_daemon::daemon::{self, EXIT_OK};
use std::process::ExitCode;
use std::sync::Arc;
use std::sync::atomic::{AtomicBool, Ordering};

fn main() -> ExitCode {
    let cli = Cli::try_parse().unwrap_or_else(|e| e.exit());
    let opts = match cli.resolve() {
        Ok(o) => o,
        Err(e) => {
            eprintln!("plant-daemon: {e}");
            return ExitCode::from(e.exit_code());
        }
    };
    let stop = Arc::new(AtomicBool::new(false));
    let flag = Arc::clone(&stop);
    if let Err(e) = ctrlc::set_handler(move || flag.store(true, Ordering::Relaxed)) {
        eprintln!(
            "plant-daemon: warning: no SIGINT/SIGTERM handler ({e}); a signal will kill the process uncleanly"
        );
    }
    let hook = match plant_daemon::faults::injector_for(&opts) {
        Ok(h) => h,
        Err(e) => {
            eprintln!("plant-daemon: {e}");
            return ExitCode::from(e.exit_code());
        }
    };
    match daemon::run_with_hook(&opts, &stop, hook) {
        Ok(summary) => {
            println!("plant-daemon: {}", summary.line());
            ExitCode::from(EXIT_OK)
        }
        Err(e) => {
            eprintln!("plant-daemon: {e}");
            ExitCode::from(e.exit_code())
        }
    }
}
