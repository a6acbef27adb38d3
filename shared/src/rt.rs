//! Real-time setup that reports what it got: SCHED_FIFO, mlockall, CPU affinity and
//! /dev/cpu_dma_latency, each tried and reported on its own, and whether the kernel is
//! PREEMPT_RT. Nothing here fails the process: a bench on a non-RT box still runs, it
//! just says plainly that it is degraded.

use crate::config::RtConfig;
use serde::Serialize;
use std::fs::File;
use std::io::Write;

/// What the process actually got.
#[derive(Debug, Clone, Serialize, PartialEq)]
pub struct RtReport {
    /// SCHED_FIFO priority obtained, or None (SCHED_OTHER).
    pub fifo_priority: Option<u8>,
    /// Why SCHED_FIFO was not obtained, if asked for.
    pub fifo_error: Option<String>,
    /// mlockall succeeded.
    pub memory_locked: bool,
    /// Why mlockall failed, if asked for.
    pub mlock_error: Option<String>,
    /// CPU pinned to.
    pub cpu: Option<usize>,
    /// Why pinning failed, if asked for.
    pub cpu_error: Option<String>,
    /// /dev/cpu_dma_latency held at 0.
    pub dma_latency_held: bool,
    /// Kernel release.
    pub kernel: String,
    /// The kernel is PREEMPT_RT.
    pub preempt_rt: bool,
    /// The run is realtime, its timing the box's (false: lockstep, whose results never
    /// depend on timing).
    pub realtime: bool,
    /// No RT setting was asked for (`--no-rt`, see [`skip`]).
    pub no_rt: bool,
}

impl RtReport {
    /// One line for the start-up message. Under `--no-rt` it says what that means for
    /// this mode: in realtime the timing is degraded (SCHED_OTHER, whatever the kernel);
    /// in lockstep RT scheduling would change only the speed, never the results.
    pub fn line(&self) -> String {
        let rt_kernel = if self.preempt_rt {
            "PREEMPT_RT"
        } else {
            "not PREEMPT_RT"
        };
        if self.no_rt {
            return if self.realtime {
                format!(
                    "RT settings off (--no-rt): SCHED_OTHER, memory not locked, not pinned, \
                     cpu_dma_latency not held; kernel {} {rt_kernel}: timing is degraded \
                     (expect ms-scale wake-up outliers)",
                    self.kernel
                )
            } else {
                format!(
                    "RT settings off (--no-rt); lockstep: RT scheduling changes only its speed, \
                     never its results; kernel {} {rt_kernel}",
                    self.kernel
                )
            };
        }
        let sched = match (self.fifo_priority, &self.fifo_error) {
            (Some(p), _) => format!("SCHED_FIFO {p}"),
            (None, Some(e)) if e == NOT_IN_LOCKSTEP => "SCHED_OTHER (lockstep)".to_string(),
            (None, Some(e)) => format!("SCHED_OTHER (SCHED_FIFO refused: {e})"),
            (None, None) => "SCHED_OTHER".to_string(),
        };
        let mem = match (self.memory_locked, &self.mlock_error) {
            (true, _) => "memory locked".to_string(),
            (false, Some(e)) if e == NOT_IN_LOCKSTEP => "memory not locked (lockstep)".to_string(),
            (false, Some(e)) => format!("memory NOT locked ({e})"),
            (false, None) => "memory not locked".to_string(),
        };
        let cpu = match (self.cpu, &self.cpu_error) {
            (Some(c), _) => format!("pinned to CPU {c}"),
            (None, Some(e)) if e == NOT_IN_LOCKSTEP => "not pinned (lockstep)".to_string(),
            (None, Some(e)) => format!("not pinned ({e})"),
            (None, None) => "not pinned".to_string(),
        };
        let dma = if self.dma_latency_held {
            "cpu_dma_latency 0"
        } else {
            "cpu_dma_latency not held"
        };
        let kernel = if self.preempt_rt {
            format!("kernel {} PREEMPT_RT", self.kernel)
        } else if !self.realtime {
            // Lockstep has no deadlines: there is no timing to degrade.
            format!("kernel {}", self.kernel)
        } else {
            format!(
                "kernel {} is NOT PREEMPT_RT: timing is degraded (expect ms-scale wake-up outliers)",
                self.kernel
            )
        };
        format!("{sched}, {mem}, {cpu}, {dma}; {kernel}")
    }

    /// The report as a JSON object.
    pub fn to_json(&self) -> serde_json::Value {
        serde_json::to_value(self).unwrap_or(serde_json::Value::Null)
    }
}

/// Keeps /dev/cpu_dma_latency open (the request lasts while the file is open) and
/// undoes the RT settings when the process leaves its loop ([`RtGuard::leave`], also on
/// drop): SCHED_OTHER again and memory unlocked, so that the exit-time teardown of the
/// process's (locked, shared) memory does not run at SCHED_FIFO priority on a pinned core
/// that another bench's plant may share.
#[derive(Debug)]
pub struct RtGuard {
    dma: Option<File>,
    fifo: bool,
    locked: bool,
}

impl RtGuard {
    /// Back to SCHED_OTHER, memory unlocked, /dev/cpu_dma_latency released. Idempotent.
    pub fn leave(&mut self) {
        if self.fifo {
            self.fifo = false;
            set_other(0);
        }
        if self.locked {
            self.locked = false;
            // SAFETY: plain syscall without arguments.
            unsafe { libc::munlockall() };
        }
        self.dma = None;
    }
}

impl Drop for RtGuard {
    fn drop(&mut self) {
        self.leave();
    }
}

/// The kernel release and whether it is PREEMPT_RT.
pub fn kernel_info() -> (String, bool) {
    let release = std::fs::read_to_string("/proc/sys/kernel/osrelease")
        .unwrap_or_default()
        .trim()
        .to_string();
    let version = std::fs::read_to_string("/proc/sys/kernel/version").unwrap_or_default();
    let rt_flag = std::fs::read_to_string("/sys/kernel/realtime")
        .map(|s| s.trim() == "1")
        .unwrap_or(false);
    let rt = rt_flag || version.contains("PREEMPT_RT") || version.contains("PREEMPT RT");
    (release, rt)
}

fn errno() -> String {
    std::io::Error::last_os_error().to_string()
}

/// What the report says of each setting lockstep leaves alone. Lockstep has no deadlines;
/// both peers keep their cores busy (each waits for the other a few µs, spinning, see
/// [`crate::wake`]), so the scheduler must be free to place the recorder (measured on the
/// 10 s paper run: pinned to cores 0 and 1 the loop was ~40 % slower), and
/// mlockall(MCL_FUTURE) of both processes and their shared memory cost ~80 ms of start-up.
/// SCHED_FIFO it does use (see [`apply`]).
pub const NOT_IN_LOCKSTEP: &str = "not used in lockstep";
/// What an RT report of a lockstep process said of SCHED_FIFO before lockstep used it
/// (kept to read older recordings).
pub const LOCKSTEP_FIFO: &str = NOT_IN_LOCKSTEP;
/// [`NOT_IN_LOCKSTEP`], for mlockall.
pub const LOCKSTEP_MLOCK: &str = NOT_IN_LOCKSTEP;
/// [`NOT_IN_LOCKSTEP`], for the CPU affinity.
pub const LOCKSTEP_CPU: &str = NOT_IN_LOCKSTEP;

/// Applies `cfg` to the calling thread/process. Never fails; the report says what was
/// obtained. `realtime` false (lockstep) applies SCHED_FIFO only: the scheduler must stay
/// free to place the recorder (no pinning), and locking memory only costs start-up time.
/// SCHED_FIFO is what keeps a lockstep loop fast on a busy box: its two processes hand
/// each cycle to each other within microseconds, and at SCHED_OTHER every other runnable
/// task (a build, the box's own daemons) can take a core from the one whose turn it is
/// (measured, `paper` 10 s beside two helpers' builds: loop 0.45–1.38 s at SCHED_OTHER,
/// 0.12–0.14 s at SCHED_FIFO). The recorder's receiving thread runs one priority above
/// (`msr-hil`'s recorder), so the loop never starves it.
pub fn apply(cfg: &RtConfig, realtime: bool) -> (RtReport, RtGuard) {
    let mut r = nothing(realtime);
    if cfg.lock_memory && !realtime {
        r.mlock_error = Some(LOCKSTEP_MLOCK.into());
    } else if cfg.lock_memory {
        // SAFETY: plain syscall with constant flags.
        if unsafe { libc::mlockall(libc::MCL_CURRENT | libc::MCL_FUTURE) } == 0 {
            r.memory_locked = true;
        } else {
            r.mlock_error = Some(errno());
        }
    }
    if cfg.cpu.is_some() && !realtime {
        r.cpu_error = Some(LOCKSTEP_CPU.into());
    } else if let Some(cpu) = cfg.cpu {
        let ncpu = std::thread::available_parallelism()
            .map(|n| n.get())
            .unwrap_or(1);
        if cpu >= ncpu {
            r.cpu_error = Some(format!("CPU {cpu} does not exist (this box has {ncpu})"));
        } else {
            // SAFETY: `set` is a valid, zeroed cpu_set_t; pid 0 is the calling thread.
            let ok = unsafe {
                let mut set: libc::cpu_set_t = core::mem::zeroed();
                libc::CPU_SET(cpu, &mut set);
                libc::sched_setaffinity(0, core::mem::size_of::<libc::cpu_set_t>(), &set) == 0
            };
            if ok {
                r.cpu = Some(cpu)
            } else {
                r.cpu_error = Some(errno())
            }
        }
    }
    if cfg.priority > 0 {
        match set_fifo(0, cfg.priority) {
            Ok(()) => r.fifo_priority = Some(cfg.priority),
            Err(e) => r.fifo_error = Some(e),
        }
    }
    let mut dma = None;
    if cfg.dma_latency
        && realtime
        && let Ok(mut f) = File::options().write(true).open("/dev/cpu_dma_latency")
        && f.write_all(&0i32.to_ne_bytes()).is_ok()
    {
        r.dma_latency_held = true;
        dma = Some(f);
    }
    let guard = RtGuard {
        dma,
        fifo: r.fifo_priority.is_some(),
        locked: r.memory_locked,
    };
    (r, guard)
}

/// Puts thread `tid` (0: the calling thread) on SCHED_FIFO at `priority` (1–99), or says
/// why not (the OS's reason: e.g. no CAP_SYS_NICE and no rtprio limit).
pub fn set_fifo(tid: i32, priority: u8) -> Result<(), String> {
    let p = libc::sched_param {
        sched_priority: i32::from(priority),
    };
    // SAFETY: valid sched_param; `tid` is 0 (the caller) or a thread id of this process.
    match unsafe { libc::sched_setscheduler(tid, libc::SCHED_FIFO, &p) } {
        0 => Ok(()),
        _ => Err(errno()),
    }
}

/// Puts thread `tid` (0: the calling thread) back on SCHED_OTHER. Never fails (leaving
/// SCHED_FIFO needs no privilege).
pub fn set_other(tid: i32) {
    let p = libc::sched_param { sched_priority: 0 };
    // SAFETY: valid sched_param; `tid` is 0 (the caller) or a thread id of this process.
    unsafe { libc::sched_setscheduler(tid, libc::SCHED_OTHER, &p) };
}

/// A report of nothing obtained, for a run that is `realtime` or not.
fn nothing(realtime: bool) -> RtReport {
    let (kernel, preempt_rt) = kernel_info();
    RtReport {
        fifo_priority: None,
        fifo_error: None,
        memory_locked: false,
        mlock_error: None,
        cpu: None,
        cpu_error: None,
        dma_latency_held: false,
        kernel,
        preempt_rt,
        realtime,
        no_rt: false,
    }
}

/// What `--no-rt` gives: nothing asked for, nothing applied, and a report that says so
/// and what it means for a run that is `realtime` or lockstep (see [`RtReport::line`]).
pub fn skip(realtime: bool) -> (RtReport, RtGuard) {
    let r = RtReport {
        no_rt: true,
        ..nothing(realtime)
    };
    let guard = RtGuard {
        dma: None,
        fifo: false,
        locked: false,
    };
    (r, guard)
}

/// Pre-faults `bytes` of stack so that the real-time loop never takes a page fault on
/// its stack after mlockall.
#[inline(never)]
pub fn prefault_stack<const N: usize>() {
    let mut buf = [0u8; N];
    // Keep the writes.
    std::hint::black_box(&mut buf);
}

#[cfg(test)]
mod tests {
    use super::*;

    /// The guard puts the thread back on SCHED_OTHER when the loop ends (where SCHED_FIFO
    /// was granted at all: root or CAP_SYS_NICE).
    #[test]
    fn leaving_drops_fifo_priority() {
        let cfg = RtConfig {
            priority: 10,
            cpu: None,
            lock_memory: false,
            dma_latency: false,
        };
        // On a thread of its own: the policy is per thread.
        std::thread::spawn(move || {
            let (r, mut guard) = apply(&cfg, true);
            // SAFETY: plain syscall on the calling thread.
            let policy = || unsafe { libc::sched_getscheduler(0) };
            if r.fifo_priority.is_none() {
                eprintln!("SCHED_FIFO not granted here ({:?}): skipped", r.fifo_error);
                return;
            }
            assert_eq!(policy(), libc::SCHED_FIFO);
            guard.leave();
            assert_eq!(policy(), libc::SCHED_OTHER);
            guard.leave();
            assert_eq!(policy(), libc::SCHED_OTHER);
        })
        .join()
        .unwrap();
    }

    #[test]
    fn report_says_what_it_got() {
        let cfg = RtConfig {
            priority: 0,
            cpu: Some(9999),
            lock_memory: false,
            dma_latency: false,
        };
        let (r, _g) = apply(&cfg, true);
        assert_eq!(r.fifo_priority, None);
        assert!(r.cpu_error.as_deref().unwrap().contains("does not exist"));
        let line = r.line();
        assert!(
            line.contains("SCHED_OTHER") && line.contains("kernel"),
            "{line}"
        );
    }

    #[test]
    fn lockstep_applies_only_sched_fifo_and_says_so() {
        let cfg = RtConfig {
            priority: 10,
            cpu: Some(0),
            lock_memory: true,
            dma_latency: true,
        };
        // On a thread of its own: the policy is per thread.
        let r = std::thread::spawn(move || {
            // SAFETY: sched_getscheduler(0) only reads the calling thread's policy.
            let policy = || unsafe { libc::sched_getscheduler(0) };
            let (r, mut guard) = apply(&cfg, false);
            match r.fifo_priority {
                Some(p) => {
                    assert_eq!(p, 10);
                    assert_eq!(policy(), libc::SCHED_FIFO);
                }
                None => {
                    eprintln!("SCHED_FIFO not granted here ({:?})", r.fifo_error);
                    assert_ne!(r.fifo_error.as_deref(), Some(NOT_IN_LOCKSTEP));
                }
            }
            guard.leave();
            assert_eq!(policy(), libc::SCHED_OTHER);
            r
        })
        .join()
        .unwrap();
        assert!(!r.memory_locked && !r.dma_latency_held && r.cpu.is_none());
        assert_eq!(r.mlock_error.as_deref(), Some(NOT_IN_LOCKSTEP));
        assert_eq!(r.cpu_error.as_deref(), Some(NOT_IN_LOCKSTEP));
        let line = r.line();
        assert!(
            line.contains(", memory not locked (lockstep), not pinned (lockstep)"),
            "{line}"
        );
        if r.fifo_priority.is_some() {
            assert!(line.starts_with("SCHED_FIFO 10, "), "{line}");
        }
        // Lockstep has no timing to degrade, PREEMPT_RT or not.
        let r = RtReport {
            preempt_rt: false,
            ..r
        };
        let line = r.line();
        assert!(!line.contains("degraded"), "{line}");
        assert!(line.ends_with(&format!("; kernel {}", r.kernel)), "{line}");
        // A realtime run without PREEMPT_RT is degraded, and says so.
        let rt = RtReport {
            fifo_error: None,
            mlock_error: None,
            cpu_error: None,
            realtime: true,
            ..r
        };
        assert!(rt.line().contains("timing is degraded"), "{}", rt.line());
    }

    #[test]
    fn no_rt_says_what_it_means_for_the_mode() {
        // SAFETY: sched_getscheduler(0) only reads the calling thread's policy.
        let before = unsafe { libc::sched_getscheduler(0) };
        for preempt_rt in [false, true] {
            let (r, _g) = skip(false);
            let lockstep = RtReport { preempt_rt, ..r };
            let line = lockstep.line();
            assert!(
                line.starts_with("RT settings off (--no-rt); lockstep:")
                    && line.contains("only its speed, never its results")
                    && !line.contains("degraded"),
                "{line}"
            );
            let (r, _g) = skip(true);
            let realtime = RtReport { preempt_rt, ..r };
            let line = realtime.line();
            // SCHED_OTHER degrades realtime timing on any kernel.
            assert!(
                line.starts_with("RT settings off (--no-rt): SCHED_OTHER")
                    && line.contains("timing is degraded"),
                "{line}"
            );
            assert!(realtime.no_rt && realtime.realtime && !lockstep.realtime);
            assert_eq!(realtime.to_json()["no_rt"], true);
        }
        // SAFETY: as above.
        assert_eq!(unsafe { libc::sched_getscheduler(0) }, before);
    }
}
