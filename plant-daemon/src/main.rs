//! `plant-daemon`: emulates the MSR test bed over iceoryx2. See `plant-daemon --help`.

#![forbid(unsafe_code)]

fn main() -> std::process::ExitCode {
    plant_daemon::cli::main_from(std::env::args_os())
}
