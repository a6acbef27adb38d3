//! `msr-hil` alone runs the whole bench: copied into an empty folder, with no
//! `plant-daemon` or `controller` binary anywhere near it, `msr-hil run` starts both as
//! separate processes (itself, under their names) and records a complete run. This is
//! what makes the README's first command, `cargo run --release -- run`, work on a clean
//! target directory, where cargo builds only `msr-hil`.

use crate::common;

use std::process::Command;

#[test]
fn msr_hil_alone_runs_plant_and_controller_as_separate_processes() {
    let _beside = crate::common::beside_others();
    let dir = common::temp_dir("standalone");
    let exe = dir.join("msr-hil");
    std::fs::copy(common::bin("msr-hil"), &exe).expect("copy msr-hil");
    assert!(!dir.join("plant-daemon").exists() && !dir.join("controller").exists());
    let out = dir.join("run");
    let inst = common::instance("standalone");
    let o = common::bench_command(
        &exe,
        &out,
        &[
            "--mode",
            "lockstep",
            "--duration",
            "0.5",
            "--instance",
            &inst,
        ],
    )
    .env_remove("MSR_HIL_BIN_DIR")
    .current_dir(&dir)
    .output()
    .expect("run msr-hil");
    assert!(
        o.status.success(),
        "msr-hil run failed: {}",
        common::text(&o)
    );

    // Both programs ran to their normal end, each in its own process.
    let plant = std::fs::read_to_string(out.join("plant-daemon.log")).expect("plant log");
    let ctrl = std::fs::read_to_string(out.join("controller.log")).expect("controller log");
    assert!(
        plant.contains("plant-daemon: finished: 1001 frames"),
        "{plant}"
    );
    assert!(
        ctrl.contains("stopped after 1001 cycles (end of run)"),
        "{ctrl}"
    );
    let run = common::recording(&out);
    let pids: Vec<u64> = run
        .events
        .iter()
        .filter(|e| e["kind"] == "child-started")
        .filter_map(|e| e["pid"].as_u64())
        .collect();
    assert_eq!(pids.len(), 2, "two children started: {pids:?}");
    assert_ne!(pids[0], pids[1]);
    assert!(!pids.contains(&u64::from(std::process::id())));
    assert_eq!(run.controller.len(), 1001, "every cycle recorded");
}

#[test]
fn the_plant_and_controller_names_select_their_programs() {
    let _beside = crate::common::beside_others();
    // `msr-hil` started under another program's name is that program: its --help.
    let dir = common::temp_dir("multicall");
    for (name, needle) in [
        ("plant-daemon", "Emulates the MSR test bed"),
        ("controller", "Hard-real-time controller process"),
    ] {
        let link = dir.join(name);
        std::os::unix::fs::symlink(common::bin("msr-hil"), &link).expect("symlink");
        let o = Command::new(&link).arg("--help").output().expect("run");
        let help = String::from_utf8_lossy(&o.stdout);
        assert!(
            o.status.success() && help.contains(needle),
            "{name}: {help}"
        );
        assert!(help.contains("Exit codes"), "{name}: {help}");
    }
}
