//! A controller of the user's under test (`msr-hil run --controller CMD`, the campaign's
//! and the latency report's `--controller`): started in place of ours as `sh -c CMD`, in
//! a process group of its own (the stop and the process faults signal the whole group),
//! with the instance's controller lock inherited, and told its run in the environment the
//! client library reads ([`msr_client::settings`]): the instance, the time mode, the
//! run's resolved scenario file, and whether real-time settings are off. Everything else
//! of the run is unchanged.

use crate::machine::launch::Program;
use msr_client::settings::{ENV_INSTANCE, ENV_MODE, ENV_NO_RT, ENV_SCENARIO};
use msr_shared::config::TimeMode;
use std::os::fd::RawFd;
use std::path::{Path, PathBuf};

/// The shell that runs `CMD`.
pub const SHELL: &str = "/bin/sh";

/// What the run tells the controller it starts.
#[derive(Debug, Clone, PartialEq, Eq)]
pub struct Told<'a> {
    /// Bench instance.
    pub instance: &'a str,
    /// Time mode.
    pub mode: TimeMode,
    /// The run's resolved scenario file.
    pub scenario: &'a Path,
    /// The run is without real-time settings (`--no-rt`, or lockstep with `--live`).
    pub no_rt: bool,
}

/// The environment of a controller started for `told`. The scenario file's path is
/// absolute (a relative `--out` made it relative to the bench's directory, which the
/// controller need not share).
pub fn environment(told: &Told<'_>) -> Vec<(String, String)> {
    let scenario = std::path::absolute(told.scenario).unwrap_or_else(|_| told.scenario.into());
    vec![
        (ENV_INSTANCE.into(), told.instance.into()),
        (ENV_MODE.into(), told.mode.name().into()),
        (ENV_SCENARIO.into(), scenario.display().to_string()),
        (ENV_NO_RT.into(), if told.no_rt { "1" } else { "0" }.into()),
    ]
}

/// The program and arguments that start `cmd` as the run's controller, holding the
/// controller lock `lock_fd`.
pub fn program(cmd: &str, told: &Told<'_>, lock_fd: Option<RawFd>) -> (Program, Vec<String>) {
    let prog = Program {
        path: PathBuf::from(SHELL),
        lock_fd,
        env: environment(told),
        group: true,
        ..Program::default()
    };
    (prog, vec!["-c".into(), cmd.into()])
}

/// The run metadata entry that holds the `--controller` command of a run.
pub const METADATA_KEY: &str = "controller_command";

/// The run metadata entry that holds the command that started an attached run's
/// controller (ours or not: judged by the law it announced).
pub const ATTACHED_KEY: &str = "attached_controller_command";

/// The controller of the user's a recording was made with: the `--controller` command
/// (run metadata), or, in a recording without it (an attached run, an older recording),
/// the law its controller announced when that law is not one of ours. `None`: our
/// controller.
pub fn recorded_foreign(run: &crate::recording::run_data::RunData) -> Option<String> {
    if let Some(cmd) = run
        .metadata
        .get(crate::recording::mcap_io::RUN_METADATA)
        .and_then(|m| m.get(METADATA_KEY))
    {
        return Some(format!("`{cmd}`"));
    }
    let law = run
        .events
        .iter()
        .find(|e| e["source"] == "controller" && e["kind"] == "start")?
        .get("law")?
        .as_str()?;
    let ours = msr_shared::config::LawKind::ALL
        .iter()
        .any(|l| l.name() == law);
    (!ours).then(|| format!("the law {law:?}"))
}

/// Checks a `--controller` command: not empty.
pub fn check(cmd: &str) -> anyhow::Result<()> {
    if cmd.trim().is_empty() {
        anyhow::bail!(
            "invalid value for `--controller`: an empty command; allowed: a shell command that starts a controller on the client library, e.g. \"./my_controller\" or \"python3 my_controller.py\""
        );
    }
    Ok(())
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn the_controller_is_told_its_run_in_the_environment() {
        let told = Told {
            instance: "b1",
            mode: TimeMode::Lockstep,
            scenario: Path::new("/r/scenario.toml"),
            no_rt: true,
        };
        let (p, a) = program("./ctl --x", &told, Some(7));
        assert_eq!(a, ["-c", "./ctl --x"]);
        assert!(p.group);
        assert_eq!(p.lock_fd, Some(7));
        let env: std::collections::BTreeMap<_, _> = p.env.into_iter().collect();
        assert_eq!(env["MSR_HIL_INSTANCE"], "b1");
        assert_eq!(env["MSR_HIL_MODE"], "lockstep");
        assert_eq!(env["MSR_HIL_SCENARIO"], "/r/scenario.toml");
        assert_eq!(env["MSR_HIL_NO_RT"], "1");
        let relative = Told {
            scenario: Path::new("runs/r1/scenario.toml"),
            ..told
        };
        let env: std::collections::BTreeMap<_, _> = environment(&relative).into_iter().collect();
        let cwd = std::env::current_dir().unwrap();
        assert_eq!(
            env["MSR_HIL_SCENARIO"],
            cwd.join("runs/r1/scenario.toml").display().to_string(),
            "absolute whatever the bench's directory"
        );
        assert!(
            check("  ")
                .unwrap_err()
                .to_string()
                .contains("--controller")
        );
    }
}
