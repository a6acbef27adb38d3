//! The run of `msr-hil conform` that starts the controller against latched amplifiers: a
//! standing plant daemon (`plant-daemon --serve`) of an instance of its own, an
//! `amp-trip` injected into it live (as `msr-hil fault` does) so its amplifiers latch,
//! then `msr-hil run --attach` with the controller under test for [`super::RUN_S`]
//! seconds, ended as Ctrl-C ends it. The daemon is stopped however the run ends.

use crate::machine::run::RunArgs;
use crate::tools::faults::live::{FaultCli, send};
use crate::tools::run;
use anyhow::{Context, bail};
use std::path::Path;
use std::process::{Child, Command, Stdio};
use std::sync::atomic::{AtomicBool, Ordering};
use std::time::{Duration, Instant};

/// How long the daemon has to answer the fault, s.
const DAEMON_TIMEOUT: Duration = Duration::from_secs(20);

/// Ends the standing daemon when dropped (SIGTERM, then SIGKILL after 5 s).
struct Daemon(Child);

impl Drop for Daemon {
    fn drop(&mut self) {
        let pid = self.0.id() as i32;
        // SAFETY: kill(2) on the daemon this run started.
        unsafe { libc::kill(pid, libc::SIGTERM) };
        let until = Instant::now() + Duration::from_secs(5);
        while Instant::now() < until {
            if let Ok(Some(_)) = self.0.try_wait() {
                return;
            }
            std::thread::sleep(Duration::from_millis(50));
        }
        let _ = self.0.kill();
        let _ = self.0.wait();
    }
}

/// Runs `cmd` (None: ours) against a standing daemon of `scenario` whose amplifiers are
/// latched, into `dir`; `interrupt` (Ctrl-C) ends it early.
pub fn run_latched(
    scenario: &str,
    cmd: Option<&str>,
    dir: &Path,
    force: bool,
    run_s: f64,
    interrupt: &AtomicBool,
) -> anyhow::Result<()> {
    let instance = format!("conform{}-latched", std::process::id());
    std::fs::create_dir_all(dir).with_context(|| format!("cannot create {}", dir.display()))?;
    let log = dir.with_extension("plant-daemon.log");
    let out =
        std::fs::File::create(&log).with_context(|| format!("cannot create {}", log.display()))?;
    let err = out.try_clone()?;
    let bin = crate::machine::launch::sibling("plant-daemon")?;
    let daemon = Command::new(&bin)
        .args([
            "--serve",
            "--no-rt",
            "--mode",
            "realtime",
            "--instance",
            &instance,
        ])
        .args(["--scenario", scenario])
        .stdin(Stdio::null())
        .stdout(out)
        .stderr(err)
        .spawn()
        .with_context(|| format!("cannot start {}", bin.display()))?;
    let _daemon = Daemon(daemon);
    let fault = FaultCli {
        instance: instance.clone(),
        kind: "amp-trip".into(),
        params: Vec::new(),
        duration: Some(Duration::from_millis(50)),
        clear: false,
    };
    let since = Instant::now();
    loop {
        match send(&fault) {
            Ok(_) => break,
            Err(_) if since.elapsed() < DAEMON_TIMEOUT && !interrupt.load(Ordering::Relaxed) => {
                std::thread::sleep(Duration::from_millis(200))
            }
            Err(e) => {
                return Err(e.context(format!(
                    "the standing plant daemon did not take the amp-trip (its log: {})",
                    log.display()
                )));
            }
        }
    }
    // The trip latches at the daemon's next step; its 50 ms are long over after this.
    std::thread::sleep(Duration::from_millis(300));
    // An attached run starts the command as it is: the controller is told its run here.
    let controller = match cmd {
        Some(cmd) => {
            let sc = msr_shared::Scenario::resolve(scenario)?;
            let file = std::path::absolute(dir.with_extension("scenario.toml"))?;
            std::fs::write(&file, sc.to_toml())
                .with_context(|| format!("cannot write {}", file.display()))?;
            let told = crate::machine::external::Told {
                instance: &instance,
                mode: msr_shared::config::TimeMode::Realtime,
                scenario: &file,
                no_rt: true,
            };
            let env: Vec<String> = crate::machine::external::environment(&told)
                .into_iter()
                .map(|(k, v)| format!("{k}={}", shell_quote(&v)))
                .collect();
            format!("{} {cmd}", env.join(" "))
        }
        None => format!(
            "exec {} --no-rt --mode realtime --instance {instance} --scenario {}",
            shell_quote(
                &crate::machine::launch::sibling("controller")?
                    .display()
                    .to_string()
            ),
            shell_quote(scenario)
        ),
    };
    let args = RunArgs {
        attach: Some(instance),
        out: Some(dir.to_path_buf()),
        force,
        controller_cmd: Some(controller),
        ..Default::default()
    };
    // The attached run lasts until it is interrupted: its own flag, set after `run_s`
    // (or at once on Ctrl-C).
    let stop = AtomicBool::new(false);
    let outcome = std::thread::scope(|s| {
        let h = s.spawn(|| run(&args, &stop));
        let until = Instant::now() + Duration::from_secs_f64(run_s);
        while Instant::now() < until && !interrupt.load(Ordering::Relaxed) && !h.is_finished() {
            std::thread::sleep(Duration::from_millis(20));
        }
        stop.store(true, Ordering::Relaxed);
        h.join()
    });
    match outcome {
        Ok(r) => r.map(|_| ()),
        Err(_) => bail!("the attached run panicked"),
    }
}

/// `s` as one word of `sh`.
fn shell_quote(s: &str) -> String {
    format!("'{}'", s.replace('\'', "'\\''"))
}
