//! The lockstep hand-off blocks while the peer does not answer: with the real
//! `plant-daemon` and `controller` in a lockstep run, one of them is stopped (SIGSTOP) for
//! half a second, and the other, waiting for it, must neither burn its core nor wake up
//! thousands of times (a waiter that spins, yields or polls every 50 µs does; one blocked
//! on the peer's wake-up, see `msr_shared::wake`, wakes only at its 10 ms re-checks). After
//! SIGCONT the run goes on. Behaviour only: CPU time and wake-ups of the waiting thread,
//! never wall time.

use crate::common::*;
use std::time::{Duration, Instant};

/// CPU time of the main thread of `pid` (the loop runs there), ns: the first field of
/// /proc/<pid>/task/<pid>/schedstat, or utime + stime of its stat in clock ticks.
fn cpu_ns(pid: i32) -> u64 {
    let task = format!("/proc/{pid}/task/{pid}");
    if let Ok(s) = std::fs::read_to_string(format!("{task}/schedstat"))
        && let Some(ns) = s.split_whitespace().next().and_then(|v| v.parse().ok())
    {
        return ns;
    }
    let stat = std::fs::read_to_string(format!("{task}/stat")).expect("stat of a live process");
    // "pid (comm) state ..." — utime and stime are fields 14 and 15, 12 and 13 after ')'.
    let rest: Vec<u64> = stat
        .rsplit_once(')')
        .unwrap()
        .1
        .split_whitespace()
        .skip(1)
        .map(|v| v.parse().unwrap_or(0))
        .collect();
    // SAFETY: sysconf has no preconditions.
    let tick = unsafe { libc::sysconf(libc::_SC_CLK_TCK) } as u64;
    (rest[11] + rest[12]) * 1_000_000_000 / tick
}

/// Voluntary context switches of the main thread of `pid` (each block or sleep is one).
fn wakeups(pid: i32) -> u64 {
    let status = std::fs::read_to_string(format!("/proc/{pid}/task/{pid}/status"))
        .expect("status of a live process");
    status
        .lines()
        .find_map(|l| l.strip_prefix("voluntary_ctxt_switches:"))
        .and_then(|v| v.trim().parse().ok())
        .expect("voluntary_ctxt_switches")
}

fn signal(pid: i32, sig: i32) {
    // SAFETY: kill(2) on a child this test started.
    assert_eq!(unsafe { libc::kill(pid, sig) }, 0, "kill({pid}, {sig})");
}

/// Stops `stopped` for half a second and returns what `waiter`'s main thread used
/// meanwhile: (CPU ns, voluntary switches, wall ns).
fn stall(stopped: i32, waiter: i32) -> (u64, u64, u64) {
    signal(stopped, libc::SIGSTOP);
    // Past the waiter's brief spin: from here on it only waits.
    std::thread::sleep(Duration::from_millis(100));
    let (c0, w0, t0) = (cpu_ns(waiter), wakeups(waiter), Instant::now());
    std::thread::sleep(Duration::from_millis(500));
    let (c1, w1, wall) = (cpu_ns(waiter), wakeups(waiter), t0.elapsed());
    signal(stopped, libc::SIGCONT);
    (c1 - c0, w1 - w0, wall.as_nanos() as u64)
}

#[test]
fn a_lockstep_waiter_blocks_while_its_peer_is_stopped() {
    let _beside = crate::common::beside_others();
    let dir = temp_dir("ls-wait");
    let cfg = dir.join("config.toml");
    // Long enough timeouts that neither the plant's watchdog nor the controller's stale
    // rule fires during the stalls: the waiter must still be waiting.
    std::fs::write(
        &cfg,
        "[devices]\nwatchdog_timeout_s = 20.0\n[controller.safety]\nlockstep_timeout_s = 20.0\n",
    )
    .unwrap();
    let cfg = cfg.to_str().unwrap();
    let inst = instance("ls-wait");
    let common = ["--no-rt", "--instance", &inst, "--mode", "lockstep"];
    let mut pargs = common.to_vec();
    pargs.extend(["--duration", "3600", "--config", cfg]);
    let plant = spawn("plant-daemon", &pargs);
    let mut cargs = common.to_vec();
    cargs.extend(["--config", cfg]);
    let ctrl = spawn("controller", &cargs);
    let (p, c) = (plant.id() as i32, ctrl.id() as i32);
    let _reap = Reap(vec![p, c]);

    // The loop runs once the plant's main thread keeps using CPU.
    let running = poll(Duration::from_secs(60), Duration::from_millis(50), || {
        assert!(!exited(p) && !exited(c), "a process ended before the test");
        let a = cpu_ns(p);
        std::thread::sleep(Duration::from_millis(100));
        (cpu_ns(p) - a > 10_000_000).then_some(())
    });
    assert!(running.is_some(), "the lockstep loop never got going");

    for (name, stopped, waiter) in [("plant", c, p), ("controller", p, c)] {
        let (cpu, woke, wall) = stall(stopped, waiter);
        let share = cpu as f64 / wall as f64;
        println!(
            "{name} waiting: {:.2} ms CPU, {woke} wake-ups in {:.0} ms ({:.2} %)",
            cpu as f64 / 1e6,
            wall as f64 / 1e6,
            100.0 * share
        );
        // A waiter polling every 50 µs uses ~7 % of its core and wakes ~9 times per ms;
        // a blocked one ~0.1 % and once per 10 ms.
        assert!(
            share < 0.02,
            "the {name} burnt {:.1} % of a core waiting for a stopped peer",
            100.0 * share
        );
        let per_ms = woke as f64 / (wall as f64 / 1e6);
        assert!(
            per_ms < 0.5,
            "the {name} woke {woke} times ({per_ms:.1} per ms) waiting for a stopped peer"
        );
        // The run goes on after SIGCONT: the waiter computes again.
        let a = cpu_ns(waiter);
        std::thread::sleep(Duration::from_millis(300));
        assert!(!exited(p) && !exited(c), "the run ended after the stall");
        assert!(
            cpu_ns(waiter) - a > 5_000_000,
            "the {name} did not resume after SIGCONT"
        );
    }

    signal(p, libc::SIGTERM);
    let out = wait_timeout(plant, Duration::from_secs(30));
    let cout = wait_timeout(ctrl, Duration::from_secs(30));
    assert!(out.status.success(), "{}", text(&out));
    assert!(
        String::from_utf8_lossy(&out.stdout).contains("watchdog quiet"),
        "the watchdog tripped: {}",
        text(&out)
    );
    // The controller stops at the plant's last frame (END_OF_RUN after its SIGTERM).
    assert!(cout.status.success(), "{}", text(&cout));
}
