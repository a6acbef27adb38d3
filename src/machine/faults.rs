//! The executor of the process and timing faults ([`BenchFaults`], driven by the
//! `msr-hil run` supervisor). Live injection into a running bench and the campaign over
//! the whole catalogue are tools above the run ([`crate::tools::faults`]).
//!
//! The catalogue and its TOML form are in `msr_shared::faults`; sensor, amplifier and
//! link faults are applied by the plant daemon's injector, the compute overrun by the
//! controller. The bench executes, on its own clock (seconds since the controller was
//! started; with the plant's start-up of a few ms this is plant time in realtime):
//!
//! | kind | action | clearing |
//! | --- | --- | --- |
//! | `controller-kill`, `plant-kill` | SIGKILL | — (the other process keeps running) |
//! | `controller-stall`, `plant-stall` | SIGSTOP | SIGCONT after `duration_s` |
//! | `controller-restart` | SIGKILL | a fresh controller after `duration_s` (default 0.2 s) |
//! | `cpu-hog` | a busy thread pinned to `cpu` (default rt.controller.cpu) | after `duration_s` (default 1 s) |
//!
//! Every action and clearing is an event (`source = "bench"`, `kind = "fault"`,
//! `state = "active" | "cleared"`) in run.mcap. A process the bench killed on purpose is
//! not a reason to stop the run: the other one runs on (and shows its response).

use crate::machine::launch::ChildProc;
use crate::machine::recorder::RecorderHandle;
use msr_shared::Scenario;
use msr_shared::clock::monotonic_ns;
use msr_shared::faults::{FaultKind, FaultSpec, FaultStart, FaultTarget};
use serde_json::json;
use std::path::PathBuf;
use std::sync::Arc;
use std::sync::atomic::{AtomicBool, Ordering};
use std::time::{Duration, Instant};

/// Index of the plant daemon in the supervisor's children.
pub const PLANT: usize = 0;
/// Index of the controller in the supervisor's children.
pub const CONTROLLER: usize = 1;

#[derive(Debug)]
struct Pending {
    spec: FaultSpec,
    start: Duration,
    end: Option<Duration>,
    started: bool,
    cleared: bool,
    hog_stop: Option<Arc<AtomicBool>>,
}

/// How to start a fresh controller (for `controller-restart`).
#[derive(Debug, Clone)]
pub struct Respawn {
    /// The controller program.
    pub bin: crate::machine::launch::Program,
    /// Its arguments.
    pub args: Vec<String>,
    /// Log file of the restarted controller.
    pub log: PathBuf,
}

/// The process and timing faults of a run, executed by the supervisor.
#[derive(Debug)]
pub struct BenchFaults {
    faults: Vec<Pending>,
    t0: Instant,
    respawn: Option<Respawn>,
    default_cpu: usize,
    killed: [bool; 2],
}

/// The bench-executed faults of `sc` plus `extra`.
pub fn bench_specs(sc: &Scenario, extra: &[FaultSpec]) -> anyhow::Result<Vec<FaultSpec>> {
    let mut v: Vec<FaultSpec> = sc
        .faults
        .iter()
        .filter(|f| f.kind.target() == FaultTarget::Bench)
        .cloned()
        .collect();
    v.extend(extra.iter().cloned());
    Ok(v)
}

impl BenchFaults {
    /// An executor for `faults` (bench kinds only; others are ignored), clock starting now.
    pub fn new(faults: Vec<FaultSpec>, respawn: Option<Respawn>, default_cpu: usize) -> Self {
        let faults = faults
            .into_iter()
            .filter(|f| f.kind.target() == FaultTarget::Bench)
            .map(|spec| {
                let at = match spec.start {
                    FaultStart::At(t) => t,
                    _ => 0.0,
                } + spec.delay_s;
                let dur = match spec.kind {
                    FaultKind::ControllerRestart => Some(spec.duration_s.unwrap_or(0.2)),
                    FaultKind::CpuHog => Some(spec.duration_s.unwrap_or(1.0)),
                    FaultKind::ControllerStall | FaultKind::PlantStall => spec.duration_s,
                    _ => None,
                };
                Pending {
                    start: Duration::from_secs_f64(at),
                    end: dur.map(|d| Duration::from_secs_f64(at + d)),
                    spec,
                    started: false,
                    cleared: false,
                    hog_stop: None,
                }
            })
            .collect();
        Self {
            faults,
            t0: Instant::now(),
            respawn,
            default_cpu,
            killed: [false; 2],
        }
    }

    /// True when there is nothing to do.
    pub fn is_empty(&self) -> bool {
        self.faults.is_empty()
    }

    /// True if the bench killed child `i` on purpose (its death does not end the run).
    pub fn killed(&self, i: usize) -> bool {
        self.killed.get(i).copied().unwrap_or(false)
    }

    /// Runs what is due. `children[PLANT]`, `children[CONTROLLER]`. Returns the index of
    /// a child replaced by a fresh process (restart), if any.
    pub fn poll(&mut self, children: &mut [ChildProc], recorder: &RecorderHandle) -> Option<usize> {
        let now = self.t0.elapsed();
        let mut replaced = None;
        for f in &mut self.faults {
            if !f.started && now >= f.start {
                f.started = true;
                let target = match f.spec.kind {
                    FaultKind::PlantKill | FaultKind::PlantStall => PLANT,
                    _ => CONTROLLER,
                };
                let mut pid = None;
                if let Some(c) = children.get_mut(target) {
                    pid = Some(c.pid());
                    match f.spec.kind {
                        FaultKind::ControllerKill
                        | FaultKind::PlantKill
                        | FaultKind::ControllerRestart => {
                            self.killed[target] = true;
                            c.signal(libc::SIGKILL);
                        }
                        FaultKind::ControllerStall | FaultKind::PlantStall => {
                            c.signal(libc::SIGSTOP)
                        }
                        _ => {}
                    }
                }
                if f.spec.kind == FaultKind::CpuHog {
                    let cpu = f.spec.params.cpu.map_or(self.default_cpu, |c| c as usize);
                    f.hog_stop = Some(spawn_hog(cpu));
                }
                recorder.log_event(
                    json!({"source": "bench", "kind": "fault", "state": "active",
                    "name": f.spec.name, "fault": f.spec.kind.name(), "pid": pid,
                    "t_ns": monotonic_ns(), "bench_time_s": now.as_secs_f64(),
                    "duration_s": f.spec.duration_s}),
                );
            }
            if f.started
                && !f.cleared
                && let Some(end) = f.end
                && now >= end
            {
                f.cleared = true;
                let mut detail = serde_json::Value::Null;
                // Before the signal: a stalled child runs again only after this instant.
                let t_ns = monotonic_ns();
                match f.spec.kind {
                    FaultKind::ControllerStall => children[CONTROLLER].signal(libc::SIGCONT),
                    FaultKind::PlantStall => children[PLANT].signal(libc::SIGCONT),
                    FaultKind::CpuHog => {
                        if let Some(s) = f.hog_stop.take() {
                            s.store(true, Ordering::Relaxed);
                        }
                    }
                    FaultKind::ControllerRestart => {
                        if let Some(r) = &self.respawn {
                            // Reap the killed one first.
                            let _ = children[CONTROLLER].wait_for(Duration::from_secs(2));
                            match ChildProc::spawn_program("controller", &r.bin, &r.args, &r.log) {
                                Ok(c) => {
                                    detail = json!(c.pid());
                                    children[CONTROLLER] = c;
                                    self.killed[CONTROLLER] = false;
                                    replaced = Some(CONTROLLER);
                                }
                                Err(e) => detail = json!(e.to_string()),
                            }
                        }
                    }
                    _ => {}
                }
                recorder.log_event(
                    json!({"source": "bench", "kind": "fault", "state": "cleared",
                    "name": f.spec.name, "fault": f.spec.kind.name(), "t_ns": t_ns,
                    "bench_time_s": now.as_secs_f64(), "restarted": detail}),
                );
            }
        }
        replaced
    }

    /// Ends what is still running (a stalled child is continued, a hog stopped).
    pub fn finish(&mut self, children: &mut [ChildProc]) {
        for f in &mut self.faults {
            if f.started && !f.cleared {
                match f.spec.kind {
                    FaultKind::ControllerStall => children[CONTROLLER].signal(libc::SIGCONT),
                    FaultKind::PlantStall => children[PLANT].signal(libc::SIGCONT),
                    _ => {}
                }
                if let Some(s) = f.hog_stop.take() {
                    s.store(true, Ordering::Relaxed);
                }
            }
        }
    }
}

/// A thread pinned to `cpu`, busy until the flag is set (the CPU-hog fault). It spins in
/// slices of 1 ms and checks the flag between them; it is SCHED_OTHER, like any stray
/// process on a real RT box.
fn spawn_hog(cpu: usize) -> Arc<AtomicBool> {
    let stop = Arc::new(AtomicBool::new(false));
    let s = stop.clone();
    let _ = std::thread::Builder::new()
        .name("cpu-hog".into())
        .spawn(move || {
            // SAFETY: a zeroed cpu_set_t is valid; CPU_SET and sched_setaffinity(0, ...)
            // act on this thread only.
            unsafe {
                let mut set: libc::cpu_set_t = core::mem::zeroed();
                libc::CPU_SET(cpu, &mut set);
                libc::sched_setaffinity(0, core::mem::size_of::<libc::cpu_set_t>(), &set);
            }
            while !s.load(Ordering::Relaxed) {
                let end = Instant::now() + Duration::from_millis(1);
                while Instant::now() < end {
                    core::hint::spin_loop();
                }
            }
        });
    stop
}
/// The network faults of the run (the scenario's and the extra ones), with their
/// `faults[i]` field names. They cut the link to a remote controller: the plant-side
/// bridge executes them, never this supervisor.
pub fn network_faults<'a>(
    sc: &'a Scenario,
    extra: &'a [FaultSpec],
) -> Vec<(String, &'a FaultSpec)> {
    let declared = sc
        .faults
        .iter()
        .enumerate()
        .map(|(i, f)| (format!("faults[{i}]"), f));
    let extra = extra.iter().map(|f| ("an extra fault".to_string(), f));
    declared
        .chain(extra)
        .filter(|(_, f)| f.kind.target() == FaultTarget::Network)
        .collect()
}
