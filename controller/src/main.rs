//! `controller`: the hard-real-time controller process. See `controller --help`.

fn main() -> std::process::ExitCode {
    controller::cli::main_from(std::env::args_os())
}
