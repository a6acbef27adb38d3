//! `controller`: the hard-real-time controller process. See `controller --help`.

#![forbid(unsafe_code)]

fn main() -> std::process::ExitCode {
    controller::cli::main_from(std::env::args_os())
}
