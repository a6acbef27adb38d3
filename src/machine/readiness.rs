//! How ready this box is for real-time runs: one line of every realtime run's report, a
//! section of every `msr-hil latency` report, and `msr-hil doctor` ([`crate::tools::doctor`]).
//!
//! Each check reads what decides real-time behaviour (the kernel's preemption model, the
//! clock source, CPU frequency scaling, SMT siblings and isolation of the real-time cores,
//! the interrupts that may land on them, RT throttling, swap, transparent huge pages, the
//! memlock and rtprio limits, `/dev/cpu_dma_latency`) and says what it found, why it
//! matters and how to fix it, as LinuxCNC's latency test does for its own. Nothing is
//! changed; everything is read from `/proc` and `/sys` under a root folder (`/` on a real
//! box, a made-up tree in the tests).

use serde::Serialize;
use std::fmt::Write as _;
use std::path::{Path, PathBuf};

/// How a check came out.
#[derive(Debug, Clone, Copy, PartialEq, Eq, PartialOrd, Ord, Serialize)]
#[serde(rename_all = "lowercase")]
pub enum Verdict {
    /// As a real-time box should be.
    Ok,
    /// Nothing to fix: what the box does, said for the record.
    Info,
    /// Costs timing (outliers, jitter) but runs work.
    Warn,
    /// Hard real time is not possible this way.
    Bad,
}

impl Verdict {
    fn label(self) -> &'static str {
        match self {
            Verdict::Ok => "ok",
            Verdict::Info => "info",
            Verdict::Warn => "WARN",
            Verdict::Bad => "BAD",
        }
    }
}

/// One check's outcome.
#[derive(Debug, Clone, PartialEq, Serialize)]
pub struct Finding {
    /// The check's short name (`kernel`, `clock source`, ...).
    pub check: &'static str,
    /// How it came out.
    pub verdict: Verdict,
    /// What was found.
    pub found: String,
    /// Why it matters for the loop.
    pub why: String,
    /// How to fix it (empty when there is nothing to fix).
    pub fix: String,
}

/// The real-time cores and priorities the checks are about (the scenario's `[rt.*]`).
#[derive(Debug, Clone, PartialEq)]
pub struct RtTargets {
    /// (role, CPU) of each pinned real-time process, e.g. ("plant", 0).
    pub cpus: Vec<(&'static str, usize)>,
    /// The highest SCHED_FIFO priority asked for (0: none).
    pub max_priority: u8,
    /// Some process asks for mlockall.
    pub lock_memory: bool,
    /// Some process asks to hold `/dev/cpu_dma_latency`.
    pub dma_latency: bool,
}

impl RtTargets {
    /// The targets of a scenario's real-time settings.
    pub fn of(rt: &msr_shared::config::RtSettings) -> Self {
        let both = [("plant", &rt.plant), ("controller", &rt.controller)];
        Self {
            cpus: both
                .iter()
                .filter_map(|(role, c)| c.cpu.map(|cpu| (*role, cpu)))
                .collect(),
            max_priority: both.iter().map(|(_, c)| c.priority).max().unwrap_or(0),
            lock_memory: both.iter().any(|(_, c)| c.lock_memory),
            dma_latency: both.iter().any(|(_, c)| c.dma_latency),
        }
    }

    fn cpu_list(&self) -> String {
        if self.cpus.is_empty() {
            return "none pinned".into();
        }
        self.cpus
            .iter()
            .map(|(role, cpu)| format!("{cpu} ({role})"))
            .collect::<Vec<_>>()
            .join(", ")
    }
}

/// Every check's outcome.
#[derive(Debug, Clone, PartialEq, Serialize)]
pub struct Readiness {
    /// The real-time cores the checks looked at, e.g. "0 (plant), 1 (controller)".
    pub rt_cpus: String,
    /// One finding per check, in a fixed order.
    pub findings: Vec<Finding>,
}

impl Readiness {
    /// Reads this box (`/`).
    pub fn of_this_box(targets: &RtTargets) -> Self {
        Self::probe(Path::new("/"), targets)
    }

    /// Reads the box whose `/proc` and `/sys` stand under `root`.
    pub fn probe(root: &Path, targets: &RtTargets) -> Self {
        let b = Box_ {
            root: root.to_path_buf(),
        };
        let findings = vec![
            kernel(&b),
            cpus(&b, targets),
            clock_source(&b),
            governor(&b, targets),
            smt(&b, targets),
            isolation(&b, targets),
            irqs(&b, targets),
            rt_throttling(&b),
            swap(&b, targets),
            huge_pages(&b),
            memlock(&b, targets),
            rtprio(&b, targets),
            dma_latency(&b, targets),
        ];
        Self {
            rt_cpus: targets.cpu_list(),
            findings,
        }
    }

    /// The worst verdict.
    pub fn worst(&self) -> Verdict {
        self.findings
            .iter()
            .map(|f| f.verdict)
            .max()
            .unwrap_or(Verdict::Ok)
    }

    fn count(&self, v: Verdict) -> usize {
        self.findings.iter().filter(|f| f.verdict == v).count()
    }

    /// One line: the verdict, the counts, what fails (for a run's report).
    pub fn line(&self) -> String {
        let problems: Vec<String> = self
            .findings
            .iter()
            .filter(|f| f.verdict >= Verdict::Warn)
            .map(|f| format!("{} ({})", f.check, f.verdict.label()))
            .collect();
        let head = match self.worst() {
            Verdict::Bad => "not ready for hard real time",
            Verdict::Warn => "real time with degraded timing",
            Verdict::Ok | Verdict::Info => "ready for real time",
        };
        let mut s = format!(
            "{head}: {} bad, {} warn, {} ok of {} checks",
            self.count(Verdict::Bad),
            self.count(Verdict::Warn),
            self.count(Verdict::Ok) + self.count(Verdict::Info),
            self.findings.len()
        );
        if !problems.is_empty() {
            let _ = write!(s, " ({})", problems.join(", "));
        }
        s.push_str("; `msr-hil doctor` says why and how to fix each");
        s
    }

    /// The checks as terminal text: one block per check.
    pub fn text(&self) -> String {
        let mut s = format!("real-time cores: {}\n\n", self.rt_cpus);
        for f in &self.findings {
            let _ = writeln!(s, "{:<5} {:<17} {}", f.verdict.label(), f.check, f.found);
            let _ = writeln!(s, "      why: {}", f.why);
            if !f.fix.is_empty() {
                let _ = writeln!(s, "      fix: {}", f.fix);
            }
        }
        let _ = write!(s, "\n{}\n", self.line());
        s
    }

    /// The checks as a markdown table (for report.md and latency.md).
    pub fn markdown(&self) -> String {
        let mut s = format!(
            "Real-time cores: {}. {}.\n\n| check | verdict | found | why it matters | fix |\n| --- | --- | --- | --- | --- |\n",
            self.rt_cpus,
            self.line()
        );
        for f in &self.findings {
            let cell = |t: &str| t.replace('|', "\\|");
            let _ = writeln!(
                s,
                "| {} | {} | {} | {} | {} |",
                f.check,
                f.verdict.label(),
                cell(&f.found),
                cell(&f.why),
                cell(&f.fix)
            );
        }
        s
    }
}

/// The box being read: every path is under `root`.
struct Box_ {
    root: PathBuf,
}

impl Box_ {
    fn read(&self, path: &str) -> Option<String> {
        std::fs::read_to_string(self.root.join(path.trim_start_matches('/')))
            .ok()
            .map(|s| s.trim().to_string())
    }

    fn exists(&self, path: &str) -> bool {
        self.root.join(path.trim_start_matches('/')).exists()
    }

    fn list(&self, path: &str) -> Vec<String> {
        let mut v: Vec<String> = std::fs::read_dir(self.root.join(path.trim_start_matches('/')))
            .map(|d| {
                d.filter_map(|e| e.ok())
                    .map(|e| e.file_name().to_string_lossy().into_owned())
                    .collect()
            })
            .unwrap_or_default();
        v.sort();
        v
    }

    /// The online CPUs (`/sys/devices/system/cpu/online`).
    fn online(&self) -> Vec<usize> {
        self.read("sys/devices/system/cpu/online")
            .map(|s| parse_cpu_list(&s))
            .unwrap_or_default()
    }

    /// The boot command line's words.
    fn cmdline(&self) -> Vec<String> {
        self.read("proc/cmdline")
            .unwrap_or_default()
            .split_whitespace()
            .take_while(|w| *w != "--")
            .map(str::to_string)
            .collect()
    }

    fn cmdline_value(&self, key: &str) -> Option<String> {
        let prefix = format!("{key}=");
        self.cmdline()
            .iter()
            .find_map(|w| w.strip_prefix(&prefix).map(str::to_string))
    }

    /// The effective capability set (`CapEff` of `/proc/self/status`).
    fn has_capability(&self, bit: u32) -> bool {
        self.read("proc/self/status")
            .and_then(|s| {
                s.lines()
                    .find_map(|l| l.strip_prefix("CapEff:"))
                    .and_then(|h| u64::from_str_radix(h.trim(), 16).ok())
            })
            .is_some_and(|caps| caps & (1 << bit) != 0)
    }

    /// The soft limit of `/proc/self/limits`' line `name` (None: unlimited or unknown).
    fn limit(&self, name: &str) -> Limit {
        let Some(text) = self.read("proc/self/limits") else {
            return Limit::Unknown;
        };
        let Some(rest) = text.lines().find_map(|l| l.strip_prefix(name)) else {
            return Limit::Unknown;
        };
        match rest.split_whitespace().next() {
            Some("unlimited") => Limit::Unlimited,
            Some(v) => v.parse().map(Limit::Value).unwrap_or(Limit::Unknown),
            None => Limit::Unknown,
        }
    }
}

#[derive(Debug, Clone, Copy, PartialEq)]
enum Limit {
    Unlimited,
    Value(u64),
    Unknown,
}

const CAP_IPC_LOCK: u32 = 14;
const CAP_SYS_NICE: u32 = 23;

/// Parses a CPU list such as `0-3,6,8-9`.
pub fn parse_cpu_list(s: &str) -> Vec<usize> {
    let mut v = Vec::new();
    for part in s.trim().split(',').filter(|p| !p.is_empty()) {
        match part.split_once('-') {
            Some((a, b)) => {
                if let (Ok(a), Ok(b)) = (a.trim().parse::<usize>(), b.trim().parse::<usize>()) {
                    v.extend(a..=b);
                }
            }
            None => {
                if let Ok(c) = part.trim().parse() {
                    v.push(c);
                }
            }
        }
    }
    v
}

pub(crate) fn finding(
    check: &'static str,
    verdict: Verdict,
    found: String,
    why: &str,
    fix: &str,
) -> Finding {
    Finding {
        check,
        verdict,
        found,
        why: why.into(),
        fix: fix.into(),
    }
}

fn kernel(b: &Box_) -> Finding {
    let release = b.read("proc/sys/kernel/osrelease").unwrap_or_default();
    let version = b.read("proc/sys/kernel/version").unwrap_or_default();
    let rt = b.read("sys/kernel/realtime").is_some_and(|s| s == "1")
        || version.contains("PREEMPT_RT")
        || version.contains("PREEMPT RT");
    if rt {
        return finding(
            "kernel",
            Verdict::Ok,
            format!("{release}: PREEMPT_RT"),
            "a fully preemptible kernel bounds how late a SCHED_FIFO thread wakes (tens of µs on good hardware)",
            "",
        );
    }
    let model = if let Some(m) = b.cmdline_value("preempt") {
        format!("preemption model `{m}` (boot option preempt={m})")
    } else if version.contains("PREEMPT_DYNAMIC") || version.contains("PREEMPT ") {
        "preemptible, not real-time".into()
    } else {
        "not preemptible".into()
    };
    finding(
        "kernel",
        Verdict::Bad,
        format!("{release}: NOT PREEMPT_RT, {model}"),
        "without PREEMPT_RT, kernel work (interrupt handlers, softirqs, locks held in the kernel) is not preempted by the real-time threads: wake-ups are late by milliseconds now and then and no worst case is bounded; `msr-hil latency` measures it beside cyclictest. Runs still work; lockstep runs are unaffected",
        "boot a PREEMPT_RT kernel (Debian: apt-get install linux-image-rt-amd64; mainline 6.12+ with CONFIG_PREEMPT_RT=y) and compare with `msr-hil latency`",
    )
}

fn cpus(b: &Box_, t: &RtTargets) -> Finding {
    let online = b.online();
    let missing: Vec<String> = t
        .cpus
        .iter()
        .filter(|(_, c)| !online.contains(c))
        .map(|(r, c)| format!("{c} ({r})"))
        .collect();
    let found = format!("{} online CPUs ({})", online.len(), cpu_ranges(&online));
    if !missing.is_empty() {
        return finding(
            "CPUs",
            Verdict::Bad,
            format!("{found}; not online: {}", missing.join(", ")),
            "a process pinned to a CPU that does not exist is not pinned at all",
            "set [rt.plant] cpu and [rt.controller] cpu to online CPUs in the scenario",
        );
    }
    let free = online
        .iter()
        .filter(|c| !t.cpus.iter().any(|(_, p)| p == *c))
        .count();
    if free == 0 && !t.cpus.is_empty() {
        return finding(
            "CPUs",
            Verdict::Warn,
            format!("{found}, every one a real-time core"),
            "the recorder, the OS and everything else run on the real-time cores, between the loops' cycles",
            "a box with a core beyond the real-time ones (3 or more for plant + controller)",
        );
    }
    finding(
        "CPUs",
        Verdict::Ok,
        format!("{found}, {free} beside the real-time cores"),
        "the recorder and the OS have a core of their own",
        "",
    )
}

fn cpu_ranges(cpus: &[usize]) -> String {
    let mut out: Vec<String> = Vec::new();
    let mut i = 0;
    while i < cpus.len() {
        let mut j = i;
        while j + 1 < cpus.len() && cpus[j + 1] == cpus[j] + 1 {
            j += 1;
        }
        out.push(if i == j {
            cpus[i].to_string()
        } else {
            format!("{}-{}", cpus[i], cpus[j])
        });
        i = j + 1;
    }
    out.join(",")
}

fn clock_source(b: &Box_) -> Finding {
    let cs = b
        .read("sys/devices/system/clocksource/clocksource0/current_clocksource")
        .unwrap_or_else(|| "unknown".into());
    let why = "CLOCK_MONOTONIC is read several times per cycle: a clock source read through the vDSO (tsc, kvm-clock, arch_sys_counter) costs tens of ns, hpet or acpi_pm a system call of µs";
    let (verdict, fix) = match cs.as_str() {
        "tsc" | "arch_sys_counter" => (Verdict::Ok, ""),
        "kvm-clock" | "hyperv_clocksource_tsc_page" | "xen" => (
            Verdict::Info,
            "on a virtual machine: tsc where the host offers an invariant TSC (clocksource=tsc on the kernel command line)",
        ),
        "unknown" => (Verdict::Info, ""),
        _ => (
            Verdict::Warn,
            "echo tsc > /sys/devices/system/clocksource/clocksource0/current_clocksource (if available_clocksource lists it), or clocksource=tsc tsc=reliable on the kernel command line",
        ),
    };
    finding("clock source", verdict, cs, why, fix)
}

fn governor(b: &Box_, t: &RtTargets) -> Finding {
    let cpus: Vec<usize> = if t.cpus.is_empty() {
        b.online()
    } else {
        t.cpus.iter().map(|(_, c)| *c).collect()
    };
    let govs: Vec<(usize, String)> = cpus
        .iter()
        .filter_map(|c| {
            b.read(&format!(
                "sys/devices/system/cpu/cpu{c}/cpufreq/scaling_governor"
            ))
            .map(|g| (*c, g))
        })
        .collect();
    let why = "a governor that lowers the clock when a core idles makes each cycle's first microseconds slow, and the change of frequency itself stalls the core";
    if govs.is_empty() {
        return finding(
            "CPU frequency",
            Verdict::Info,
            "no cpufreq governor exposed (a virtual machine, or no frequency scaling driver): the frequency is fixed or the host's".into(),
            why,
            "",
        );
    }
    let slow: Vec<String> = govs
        .iter()
        .filter(|(_, g)| g != "performance")
        .map(|(c, g)| format!("cpu{c} {g}"))
        .collect();
    let found = govs
        .iter()
        .map(|(c, g)| format!("cpu{c} {g}"))
        .collect::<Vec<_>>()
        .join(", ");
    if slow.is_empty() {
        finding("CPU frequency", Verdict::Ok, found, why, "")
    } else {
        finding(
            "CPU frequency",
            Verdict::Warn,
            found,
            why,
            "echo performance | tee /sys/devices/system/cpu/cpu*/cpufreq/scaling_governor (or cpupower frequency-set -g performance)",
        )
    }
}

fn smt(b: &Box_, t: &RtTargets) -> Finding {
    let online = b.online();
    let why = "two hardware threads of one core share its execution units and caches: whatever runs on the sibling slows the real-time thread unpredictably";
    let mut shared = Vec::new();
    for (role, cpu) in &t.cpus {
        let siblings = b
            .read(&format!(
                "sys/devices/system/cpu/cpu{cpu}/topology/thread_siblings_list"
            ))
            .map(|s| parse_cpu_list(&s))
            .unwrap_or_default();
        for s in siblings {
            if s != *cpu && online.contains(&s) {
                shared.push(format!("cpu{cpu} ({role}) with cpu{s}"));
            }
        }
    }
    if t.cpus.is_empty() {
        return finding(
            "SMT",
            Verdict::Info,
            "no real-time core pinned".into(),
            why,
            "",
        );
    }
    if shared.is_empty() {
        let smt = b.read("sys/devices/system/cpu/smt/active");
        let found = match smt.as_deref() {
            Some("1") => "SMT on, but no real-time core has an online sibling".to_string(),
            _ => "no real-time core shares its physical core".to_string(),
        };
        finding("SMT", Verdict::Ok, found, why, "")
    } else {
        finding(
            "SMT",
            Verdict::Warn,
            format!("sharing a physical core: {}", shared.join(", ")),
            why,
            "echo off > /sys/devices/system/cpu/smt/control (or nosmt on the kernel command line), or take the siblings offline",
        )
    }
}

fn isolation(b: &Box_, t: &RtTargets) -> Finding {
    let isolated = b
        .read("sys/devices/system/cpu/isolated")
        .map(|s| parse_cpu_list(&s))
        .unwrap_or_default();
    let nohz = b
        .read("sys/devices/system/cpu/nohz_full")
        .map(|s| parse_cpu_list(&s))
        .unwrap_or_default();
    let why = "without isolcpus (or a cpuset), the scheduler places other tasks on the real-time cores; they run whenever the loop sleeps and can hold kernel locks it needs; nohz_full also stops the periodic tick there";
    if t.cpus.is_empty() {
        return finding(
            "isolation",
            Verdict::Info,
            "no real-time core pinned".into(),
            why,
            "",
        );
    }
    let not_isolated: Vec<String> = t
        .cpus
        .iter()
        .filter(|(_, c)| !isolated.contains(c))
        .map(|(r, c)| format!("cpu{c} ({r})"))
        .collect();
    let found = format!(
        "isolated: {}; nohz_full: {}",
        if isolated.is_empty() {
            "none".into()
        } else {
            cpu_ranges(&isolated)
        },
        if nohz.is_empty() {
            "none".into()
        } else {
            cpu_ranges(&nohz)
        }
    );
    if not_isolated.is_empty() {
        finding("isolation", Verdict::Ok, found, why, "")
    } else {
        finding(
            "isolation",
            Verdict::Warn,
            format!(
                "{found}; shared with other tasks: {}",
                not_isolated.join(", ")
            ),
            why,
            "isolcpus=LIST nohz_full=LIST rcu_nocbs=LIST on the kernel command line (the real-time cores), on a box with a core left for the rest",
        )
    }
}

fn irqs(b: &Box_, t: &RtTargets) -> Finding {
    let why = "an interrupt handled on a real-time core delays the loop by the handler's time (and on a kernel without PREEMPT_RT, its softirq work as well)";
    if t.cpus.is_empty() {
        return finding(
            "IRQ affinity",
            Verdict::Info,
            "no real-time core pinned".into(),
            why,
            "",
        );
    }
    let mut on_rt = Vec::new();
    let mut total = 0;
    for irq in b.list("proc/irq") {
        if irq.parse::<u32>().is_err() {
            continue;
        }
        total += 1;
        let Some(aff) = b.read(&format!("proc/irq/{irq}/smp_affinity_list")) else {
            continue;
        };
        let aff = parse_cpu_list(&aff);
        if t.cpus.iter().any(|(_, c)| aff.contains(c)) {
            on_rt.push(irq);
        }
    }
    if on_rt.is_empty() {
        finding(
            "IRQ affinity",
            Verdict::Ok,
            format!("none of {total} interrupts may be handled on the real-time cores"),
            why,
            "",
        )
    } else {
        let shown: Vec<&str> = on_rt.iter().take(8).map(String::as_str).collect();
        let more = if on_rt.len() > shown.len() {
            format!(", ... ({} in all)", on_rt.len())
        } else {
            String::new()
        };
        finding(
            "IRQ affinity",
            Verdict::Warn,
            format!(
                "{} of {total} interrupts may be handled on the real-time cores (IRQ {}{more})",
                on_rt.len(),
                shown.join(", ")
            ),
            why,
            "echo OTHER_CPUS > /proc/irq/N/smp_affinity_list for each, or irqaffinity=OTHER_CPUS on the kernel command line (and stop irqbalance, or ban the cores in it)",
        )
    }
}

fn rt_throttling(b: &Box_) -> Finding {
    let runtime = b
        .read("proc/sys/kernel/sched_rt_runtime_us")
        .and_then(|s| s.parse::<i64>().ok());
    let period = b
        .read("proc/sys/kernel/sched_rt_period_us")
        .and_then(|s| s.parse::<i64>().ok());
    let why = "RT throttling takes the CPU away from SCHED_FIFO threads once they have run for sched_rt_runtime_us of each sched_rt_period_us: a guard against a runaway real-time loop; the bench's loops sleep every cycle and never reach it";
    match (runtime, period) {
        (Some(-1), _) => finding(
            "RT throttling",
            Verdict::Info,
            "off (sched_rt_runtime_us = -1)".into(),
            why,
            "a runaway SCHED_FIFO thread can now hold its core forever; 950000 restores the guard",
        ),
        (Some(r), Some(p)) if r >= p => finding(
            "RT throttling",
            Verdict::Info,
            format!("off in effect: runtime {r} µs of a {p} µs period"),
            why,
            "a runaway SCHED_FIFO thread can now hold its core forever; sysctl kernel.sched_rt_runtime_us=950000 restores the guard",
        ),
        (Some(r), Some(p)) if r * 100 >= p * 90 => finding(
            "RT throttling",
            Verdict::Ok,
            format!("SCHED_FIFO threads may use {r} µs of each {p} µs"),
            why,
            "",
        ),
        (Some(r), Some(p)) => finding(
            "RT throttling",
            Verdict::Warn,
            format!("SCHED_FIFO threads may use only {r} µs of each {p} µs"),
            why,
            "sysctl kernel.sched_rt_runtime_us=950000",
        ),
        _ => finding(
            "RT throttling",
            Verdict::Info,
            "not readable".into(),
            why,
            "",
        ),
    }
}

fn swap(b: &Box_, t: &RtTargets) -> Finding {
    let active = b
        .read("proc/swaps")
        .map(|s| s.lines().skip(1).filter(|l| !l.trim().is_empty()).count())
        .unwrap_or(0);
    let why = "a page of the loop swapped out costs a disk read (ms) when it is next touched; mlockall keeps the bench's own pages in memory";
    if active == 0 {
        finding("swap", Verdict::Ok, "no swap".into(), why, "")
    } else if t.lock_memory {
        finding(
            "swap",
            Verdict::Info,
            format!(
                "{active} swap area(s) active; the real-time processes lock their memory (mlockall)"
            ),
            why,
            "",
        )
    } else {
        finding(
            "swap",
            Verdict::Warn,
            format!("{active} swap area(s) active and lock_memory is off"),
            why,
            "set lock_memory = true in [rt.plant] and [rt.controller], or swapoff -a",
        )
    }
}

fn huge_pages(b: &Box_) -> Finding {
    let selected = |s: &str| {
        s.split_whitespace()
            .find(|w| w.starts_with('['))
            .map(|w| w.trim_matches(['[', ']']).to_string())
    };
    let enabled = b
        .read("sys/kernel/mm/transparent_hugepage/enabled")
        .and_then(|s| selected(&s));
    let defrag = b
        .read("sys/kernel/mm/transparent_hugepage/defrag")
        .and_then(|s| selected(&s));
    let why = "with transparent huge pages always on, the kernel may stop a thread to compact memory for a huge page, and khugepaged merges pages in the background: stalls of ms";
    match enabled.as_deref() {
        None => finding(
            "huge pages",
            Verdict::Info,
            "transparent huge pages not configurable here".into(),
            why,
            "",
        ),
        Some("always") => finding(
            "huge pages",
            Verdict::Warn,
            format!(
                "transparent huge pages: always (defrag: {})",
                defrag.as_deref().unwrap_or("?")
            ),
            why,
            "echo madvise > /sys/kernel/mm/transparent_hugepage/enabled (or never; transparent_hugepage=madvise on the kernel command line)",
        ),
        Some(e) => finding(
            "huge pages",
            Verdict::Ok,
            format!(
                "transparent huge pages: {e} (defrag: {})",
                defrag.as_deref().unwrap_or("?")
            ),
            why,
            "",
        ),
    }
}

fn memlock(b: &Box_, t: &RtTargets) -> Finding {
    let why = "mlockall(MCL_CURRENT | MCL_FUTURE) keeps every page of the real-time processes (and their iceoryx2 shared memory) in RAM, so the loop never waits for a page fault; it needs CAP_IPC_LOCK or a memlock limit above the processes' size";
    let cap = b.has_capability(CAP_IPC_LOCK);
    let limit = b.limit("Max locked memory");
    let limit_text = match limit {
        Limit::Unlimited => "unlimited".to_string(),
        Limit::Value(v) => format!("{} KiB", v / 1024),
        Limit::Unknown => "unknown".to_string(),
    };
    if !t.lock_memory {
        return finding(
            "memlock",
            Verdict::Warn,
            format!("lock_memory is off in the scenario (limit {limit_text})"),
            why,
            "set lock_memory = true in [rt.plant] and [rt.controller]",
        );
    }
    if cap || limit == Limit::Unlimited {
        let who = if cap {
            "CAP_IPC_LOCK (no limit applies)".to_string()
        } else {
            "memlock limit unlimited".to_string()
        };
        return finding("memlock", Verdict::Ok, who, why, "");
    }
    finding(
        "memlock",
        Verdict::Bad,
        format!(
            "no CAP_IPC_LOCK and a memlock limit of {limit_text}: mlockall of a bench process (hundreds of MB with its shared memory) fails"
        ),
        why,
        "run as root, or give the user `USER - memlock unlimited` in /etc/security/limits.conf (LimitMEMLOCK=infinity in a systemd unit)",
    )
}

fn rtprio(b: &Box_, t: &RtTargets) -> Finding {
    let why = "SCHED_FIFO puts the loops above every ordinary task; it needs CAP_SYS_NICE or an rtprio limit at least the priority asked for";
    if t.max_priority == 0 {
        return finding(
            "rtprio",
            Verdict::Warn,
            "no SCHED_FIFO priority asked for in the scenario".into(),
            why,
            "set priority in [rt.plant] and [rt.controller] (defaults 70 and 80)",
        );
    }
    if b.has_capability(CAP_SYS_NICE) {
        return finding(
            "rtprio",
            Verdict::Ok,
            format!(
                "CAP_SYS_NICE: SCHED_FIFO up to 99 (asked for up to {})",
                t.max_priority
            ),
            why,
            "",
        );
    }
    match b.limit("Max realtime priority") {
        Limit::Unlimited => finding(
            "rtprio",
            Verdict::Ok,
            "rtprio limit unlimited".into(),
            why,
            "",
        ),
        Limit::Value(v) if v >= u64::from(t.max_priority) => finding(
            "rtprio",
            Verdict::Ok,
            format!("rtprio limit {v} (asked for up to {})", t.max_priority),
            why,
            "",
        ),
        l => finding(
            "rtprio",
            Verdict::Bad,
            format!(
                "no CAP_SYS_NICE and an rtprio limit of {}: SCHED_FIFO {} is refused, the loops run at SCHED_OTHER",
                match l {
                    Limit::Value(v) => v.to_string(),
                    _ => "unknown".into(),
                },
                t.max_priority
            ),
            why,
            "run as root, or give the user `USER - rtprio 99` in /etc/security/limits.conf (LimitRTPRIO=99 in a systemd unit)",
        ),
    }
}

fn dma_latency(b: &Box_, t: &RtTargets) -> Finding {
    let states: Vec<String> = b
        .list("sys/devices/system/cpu/cpu0/cpuidle")
        .into_iter()
        .filter(|s| s.starts_with("state"))
        .filter_map(|s| {
            let name = b.read(&format!("sys/devices/system/cpu/cpu0/cpuidle/{s}/name"))?;
            let lat = b.read(&format!("sys/devices/system/cpu/cpu0/cpuidle/{s}/latency"))?;
            Some(format!("{name} {lat} µs"))
        })
        .collect();
    let idle = if states.is_empty() {
        "no cpuidle states exposed".to_string()
    } else {
        format!("idle states: {}", states.join(", "))
    };
    let why = "a core in a deep idle state takes its exit latency (up to hundreds of µs) to wake for the next cycle; holding /dev/cpu_dma_latency at 0 keeps the cores out of those states while a run lasts";
    let present = b.exists("dev/cpu_dma_latency");
    if !t.dma_latency {
        return finding(
            "cpu_dma_latency",
            Verdict::Warn,
            format!("dma_latency is off in the scenario; {idle}"),
            why,
            "set dma_latency = true in [rt.plant] and [rt.controller]",
        );
    }
    if !present {
        return finding(
            "cpu_dma_latency",
            Verdict::Info,
            format!("/dev/cpu_dma_latency is absent; {idle}"),
            why,
            "",
        );
    }
    let writable = std::fs::OpenOptions::new()
        .write(true)
        .open(b.root.join("dev/cpu_dma_latency"))
        .is_ok();
    if writable {
        finding(
            "cpu_dma_latency",
            Verdict::Ok,
            format!("writable: the processes hold it at 0 µs while running; {idle}"),
            why,
            "",
        )
    } else {
        finding(
            "cpu_dma_latency",
            Verdict::Warn,
            format!("/dev/cpu_dma_latency is not writable by this user; {idle}"),
            why,
            "run as root, or a udev rule giving the bench's group write access to /dev/cpu_dma_latency",
        )
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    /// A made-up box: `files` are (path under the root, content), in a folder of its own
    /// (the tests run in parallel: one shared folder let one test remove another's box).
    fn made_up(files: &[(&str, &str)]) -> msr_testkit::temp_dir::TempDir {
        static BOXES: std::sync::atomic::AtomicUsize = std::sync::atomic::AtomicUsize::new(0);
        let n = BOXES.fetch_add(1, std::sync::atomic::Ordering::Relaxed);
        let name = format!("msr-hil-doctor-box-{}-{n}", std::process::id());
        let d = msr_testkit::temp_dir::TempDir::new(&name).unwrap();
        for (p, text) in files {
            let path = d.path().join(p);
            std::fs::create_dir_all(path.parent().unwrap()).unwrap();
            std::fs::write(path, text).unwrap();
        }
        d
    }

    fn targets() -> RtTargets {
        RtTargets::of(&msr_shared::config::RtSettings::default())
    }

    fn get<'a>(r: &'a Readiness, check: &str) -> &'a Finding {
        r.findings.iter().find(|f| f.check == check).unwrap()
    }

    /// A good real-time box: 4 CPUs, 0-1 isolated, PREEMPT_RT, tsc, performance, no SMT
    /// siblings online, no interrupt on 0-1, no swap, THP madvise, root.
    fn good() -> Vec<(&'static str, &'static str)> {
        vec![
            ("proc/sys/kernel/osrelease", "6.12.0-rt"),
            ("proc/sys/kernel/version", "#1 SMP PREEMPT_RT Thu"),
            ("proc/cmdline", "root=/dev/sda isolcpus=0,1 nohz_full=0,1"),
            ("sys/devices/system/cpu/online", "0-3"),
            ("sys/devices/system/cpu/isolated", "0-1"),
            ("sys/devices/system/cpu/nohz_full", "0-1"),
            (
                "sys/devices/system/clocksource/clocksource0/current_clocksource",
                "tsc",
            ),
            (
                "sys/devices/system/cpu/cpu0/cpufreq/scaling_governor",
                "performance",
            ),
            (
                "sys/devices/system/cpu/cpu1/cpufreq/scaling_governor",
                "performance",
            ),
            (
                "sys/devices/system/cpu/cpu0/topology/thread_siblings_list",
                "0",
            ),
            (
                "sys/devices/system/cpu/cpu1/topology/thread_siblings_list",
                "1",
            ),
            ("proc/irq/5/smp_affinity_list", "2-3"),
            ("proc/irq/9/smp_affinity_list", "2"),
            ("proc/sys/kernel/sched_rt_runtime_us", "950000"),
            ("proc/sys/kernel/sched_rt_period_us", "1000000"),
            ("proc/swaps", "Filename Type Size Used Priority\n"),
            (
                "sys/kernel/mm/transparent_hugepage/enabled",
                "always [madvise] never",
            ),
            (
                "sys/kernel/mm/transparent_hugepage/defrag",
                "always defer [madvise] never",
            ),
            ("proc/self/status", "Name: x\nCapEff:\t000001ffffffffff\n"),
            (
                "proc/self/limits",
                "Max locked memory         65536  65536  bytes\nMax realtime priority     0 0\n",
            ),
            ("dev/cpu_dma_latency", ""),
        ]
    }

    #[test]
    fn a_good_box_is_ready() {
        let d = made_up(&good());
        let r = Readiness::probe(d.path(), &targets());
        for f in &r.findings {
            assert!(f.verdict <= Verdict::Info, "{f:?}");
        }
        assert!(r.line().starts_with("ready for real time"), "{}", r.line());
    }

    #[test]
    fn each_condition_is_found_and_named() {
        let mut files = good();
        let bad: &[(&str, &str)] = &[
            ("proc/sys/kernel/version", "#1 SMP PREEMPT_DYNAMIC Tue"),
            ("proc/cmdline", "quiet preempt=none -- --init isolcpus=0"),
            ("sys/devices/system/cpu/online", "0-1"),
            ("sys/devices/system/cpu/isolated", ""),
            (
                "sys/devices/system/clocksource/clocksource0/current_clocksource",
                "hpet",
            ),
            (
                "sys/devices/system/cpu/cpu1/cpufreq/scaling_governor",
                "powersave",
            ),
            (
                "sys/devices/system/cpu/cpu1/topology/thread_siblings_list",
                "0-1",
            ),
            ("proc/irq/9/smp_affinity_list", "0-1"),
            ("proc/sys/kernel/sched_rt_runtime_us", "500000"),
            (
                "sys/kernel/mm/transparent_hugepage/enabled",
                "[always] madvise never",
            ),
            ("proc/self/status", "CapEff:\t0000000000000000\n"),
        ];
        for (p, t) in bad {
            files.retain(|(q, _)| q != p);
            files.push((p, t));
        }
        let d = made_up(&files);
        let r = Readiness::probe(d.path(), &targets());
        let k = get(&r, "kernel");
        assert_eq!(k.verdict, Verdict::Bad);
        assert!(k.found.contains("NOT PREEMPT_RT"), "{k:?}");
        // The words after `--` are the init's, not the kernel's.
        assert!(k.found.contains("preempt=none"), "{k:?}");
        assert_eq!(get(&r, "CPUs").verdict, Verdict::Warn);
        assert_eq!(get(&r, "clock source").verdict, Verdict::Warn);
        let g = get(&r, "CPU frequency");
        assert_eq!(g.verdict, Verdict::Warn);
        assert!(g.found.contains("cpu1 powersave"), "{g:?}");
        let s = get(&r, "SMT");
        assert_eq!(s.verdict, Verdict::Warn);
        assert!(s.found.contains("cpu1 (controller) with cpu0"), "{s:?}");
        let i = get(&r, "isolation");
        assert_eq!(i.verdict, Verdict::Warn, "{i:?}");
        let q = get(&r, "IRQ affinity");
        assert_eq!(q.verdict, Verdict::Warn);
        assert!(q.found.starts_with("1 of 2 interrupts"), "{q:?}");
        assert_eq!(get(&r, "RT throttling").verdict, Verdict::Warn);
        assert_eq!(get(&r, "huge pages").verdict, Verdict::Warn);
        // No capability and a 64 KiB memlock limit, an rtprio limit of 0.
        let m = get(&r, "memlock");
        assert_eq!(m.verdict, Verdict::Bad);
        assert!(m.found.contains("64 KiB"), "{m:?}");
        let p = get(&r, "rtprio");
        assert_eq!(p.verdict, Verdict::Bad);
        assert!(p.found.contains("rtprio limit of 0"), "{p:?}");
        assert!(
            r.line().starts_with("not ready for hard real time: 3 bad"),
            "{}",
            r.line()
        );
        // Every finding that is not ok says how to fix it.
        for f in &r.findings {
            if f.verdict >= Verdict::Warn {
                assert!(!f.fix.is_empty(), "{f:?}");
            }
        }
    }

    #[test]
    fn cpu_lists_parse() {
        assert_eq!(parse_cpu_list("0-3,6,8-9"), vec![0, 1, 2, 3, 6, 8, 9]);
        assert_eq!(parse_cpu_list(""), Vec::<usize>::new());
        assert_eq!(cpu_ranges(&[0, 1, 2, 5, 7, 8]), "0-2,5,7-8");
    }

    #[test]
    fn this_box_is_read_without_error() {
        let r = Readiness::of_this_box(&targets());
        assert_eq!(r.findings.len(), 13);
        assert!(!r.text().is_empty());
    }
}
