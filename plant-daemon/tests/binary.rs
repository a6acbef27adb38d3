//! The `plant-daemon` binary's own command line. Having an integration test here also
//! makes `cargo test` build the binary (target/<profile>/plant-daemon), which the root
//! package's cross-process tests (tests/it/process/plant_daemon.rs) start.

use std::process::Command;

fn daemon() -> Command {
    Command::new(env!("CARGO_BIN_EXE_plant-daemon"))
}

#[test]
fn help_lists_every_option_and_exit_code() {
    let out = daemon().arg("--help").output().unwrap();
    assert!(out.status.success());
    let help = String::from_utf8_lossy(&out.stdout);
    for needle in [
        "--scenario",
        "--config",
        "--instance",
        "--mode",
        "--duration",
        "--no-rt",
        "--startup-timeout",
        "Exit codes:",
        "  0  ",
        "  2  ",
        "  3  ",
        "  4  ",
    ] {
        assert!(help.contains(needle), "--help lacks {needle:?}:\n{help}");
    }
}

#[test]
fn unknown_scenario_is_exit_2_with_the_choices() {
    let out = daemon()
        .args(["--no-rt", "--scenario", "no-such-scenario"])
        .output()
        .unwrap();
    assert_eq!(out.status.code(), Some(2));
    let err = String::from_utf8_lossy(&out.stderr);
    assert!(err.contains("paper, paper-lossless, pd-baseline"), "{err}");
}
