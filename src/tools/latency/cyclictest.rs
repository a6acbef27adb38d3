//! The OS reference: cyclictest (rt-tests) on the controller's interval, priority and core,
//! and a parser of its `-q -h<N>` output (histogram of 1 µs buckets plus the summary
//! lines).
//!
//! Samples above the histogram limit are counted by cyclictest as overflows without their
//! value; they are recorded at the reported maximum, an upper bound, so the percentiles
//! never understate the tail.
//!
//! cyclictest is a child of the bench like any other ([`ChildProc`]): it ends when the
//! bench dies, and Ctrl-C stops it (a cyclictest cut short is not a measurement).

use crate::machine::launch::{ChildProc, LaunchError, wait_any};
use msr_shared::histogram::Histogram;
use std::path::Path;
use std::sync::atomic::{AtomicBool, Ordering};
use std::time::Duration;

/// Histogram limit passed to cyclictest (`-h`), µs.
pub const HIST_MAX_US: u64 = 20_000;
/// File of cyclictest's output (the histogram and its summary) in the output folder.
pub const OUTPUT_FILE: &str = "cyclictest.txt";
/// File of cyclictest's error output in the output folder.
pub const LOG_FILE: &str = "cyclictest.log";

/// Why cyclictest gave no figures.
#[derive(Debug, thiserror::Error)]
pub enum CyclictestError {
    /// The binary is not installed.
    #[error("cyclictest is not installed (apt-get install rt-tests); the OS reference is skipped")]
    Missing,
    /// It could not be started.
    #[error("cannot start cyclictest: {0}")]
    Spawn(String),
    /// Ctrl-C (SIGINT or SIGTERM) came before or while it ran: it was stopped.
    #[error("interrupted by Ctrl-C: cyclictest did not run to its end; not measured")]
    Interrupted,
    /// It exited with an error.
    #[error("cyclictest failed ({status}): {stderr}")]
    Failed {
        /// Exit status.
        status: String,
        /// Its error output.
        stderr: String,
    },
    /// Its output had no histogram or summary.
    #[error("cannot parse the cyclictest output: {0}")]
    Parse(String),
}

/// Parsed cyclictest output (one thread).
#[derive(Debug, Clone)]
pub struct Cyclictest {
    /// The command line that ran.
    pub command: String,
    /// Wake latency of every cycle, ns (1 µs resolution; overflows at `max_us`).
    pub hist: Histogram,
    /// Cycles in the histogram buckets (cyclictest's `# Total`, which leaves out the
    /// overflows).
    pub total: u64,
    /// Reported minimum, µs.
    pub min_us: u64,
    /// Reported average, µs.
    pub avg_us: u64,
    /// Reported maximum, µs.
    pub max_us: u64,
    /// Samples above the histogram limit.
    pub overflows: u64,
}

/// The arguments for a run of `duration_s` at `interval_us`, SCHED_FIFO `priority` (0:
/// none) on `cpu`.
pub fn args(duration_s: f64, interval_us: u64, priority: u8, cpu: Option<usize>) -> Vec<String> {
    let mut a = vec!["-q".to_string(), "-m".into()];
    if priority > 0 {
        a.push(format!("-p{priority}"));
    }
    if let Some(c) = cpu {
        a.push(format!("-a{c}"));
    }
    a.push(format!("-i{}", interval_us.max(1)));
    a.push(format!("-D{}", duration_s.ceil().max(1.0) as u64));
    a.push(format!("-h{HIST_MAX_US}"));
    a
}

/// Runs cyclictest with `args`, its output in `dir` ([`OUTPUT_FILE`], [`LOG_FILE`]), and
/// parses it. `interrupt` (Ctrl-C) stops it: [`CyclictestError::Interrupted`].
pub fn run(
    args: &[String],
    dir: &Path,
    interrupt: &AtomicBool,
) -> Result<Cyclictest, CyclictestError> {
    let command = format!("cyclictest {}", args.join(" "));
    if interrupt.load(Ordering::Relaxed) {
        return Err(CyclictestError::Interrupted);
    }
    let (out, log) = (dir.join(OUTPUT_FILE), dir.join(LOG_FILE));
    let mut child =
        match ChildProc::spawn_split("cyclictest", Path::new("cyclictest"), args, &out, &log) {
            Ok(c) => c,
            Err(LaunchError::Spawn { source, .. })
                if source.kind() == std::io::ErrorKind::NotFound =>
            {
                return Err(CyclictestError::Missing);
            }
            Err(e) => return Err(CyclictestError::Spawn(e.to_string())),
        };
    let status = loop {
        if let Some(st) = child.poll() {
            break st;
        }
        if interrupt.load(Ordering::Relaxed) {
            child.stop(Duration::from_secs(2));
            return Err(CyclictestError::Interrupted);
        }
        wait_any(std::slice::from_ref(&child), Duration::from_millis(50));
    };
    // A Ctrl-C at the terminal reaches cyclictest too, which then ends early, cleanly.
    if interrupt.load(Ordering::Relaxed) {
        return Err(CyclictestError::Interrupted);
    }
    let read = |p: &Path| std::fs::read_to_string(p).unwrap_or_default();
    if !status.success() {
        return Err(CyclictestError::Failed {
            status: crate::machine::launch::describe(&status),
            stderr: read(&log).trim().to_string(),
        });
    }
    let mut c = parse(&read(&out))?;
    c.command = command;
    Ok(c)
}

fn summary_value(line: &str, key: &str) -> Option<u64> {
    let rest = line.strip_prefix(key)?;
    rest.split_whitespace().next()?.parse().ok()
}

/// Parses the output of `cyclictest -q -h<N>` for one thread.
pub fn parse(text: &str) -> Result<Cyclictest, CyclictestError> {
    let mut hist = Histogram::new();
    let (mut total, mut min_us, mut avg_us, mut max_us, mut overflows) =
        (None, None, None, None, None);
    let mut buckets = 0u64;
    for line in text.lines() {
        let line = line.trim();
        if let Some(rest) = line.strip_prefix('#') {
            let rest = rest.trim();
            total = total.or(summary_value(rest, "Total:"));
            min_us = min_us.or(summary_value(rest, "Min Latencies:"));
            avg_us = avg_us.or(summary_value(rest, "Avg Latencies:"));
            max_us = max_us.or(summary_value(rest, "Max Latencies:"));
            overflows = overflows.or(summary_value(rest, "Histogram Overflows:"));
            continue;
        }
        let mut cols = line.split_whitespace();
        let (Some(us), Some(count)) = (cols.next(), cols.next()) else {
            continue;
        };
        let (Ok(us), Ok(count)) = (us.parse::<u64>(), count.parse::<u64>()) else {
            continue;
        };
        buckets += 1;
        for _ in 0..count {
            hist.record(us * 1_000);
        }
    }
    let (Some(total), Some(min_us), Some(avg_us), Some(max_us)) = (total, min_us, avg_us, max_us)
    else {
        return Err(CyclictestError::Parse(
            "missing the '# Total / Min / Avg / Max Latencies' lines (was -q -h given?)".into(),
        ));
    };
    if buckets == 0 {
        return Err(CyclictestError::Parse("no histogram lines".into()));
    }
    let overflows = overflows.unwrap_or(0);
    for _ in 0..overflows {
        hist.record(max_us * 1_000);
    }
    Ok(Cyclictest {
        command: String::new(),
        hist,
        total,
        min_us,
        avg_us,
        max_us,
        overflows,
    })
}

#[cfg(test)]
mod tests {
    use super::*;

    const SAMPLE: &str = include_str!("../../../tests/data/cyclictest_sample.txt");

    #[test]
    fn parses_a_captured_output() {
        let c = parse(SAMPLE).unwrap();
        assert_eq!(c.total, 3975);
        assert_eq!(
            (c.min_us, c.avg_us, c.max_us, c.overflows),
            (15, 33, 6118, 7)
        );
        // Every cycle is in the histogram: the buckets (# Total) plus the overflows.
        assert_eq!(c.hist.count(), c.total + c.overflows);
        let p = c.hist.percentiles();
        assert_eq!(p.min, 15_000);
        assert_eq!(p.max, 6_118_000);
        assert!(p.min <= p.p50 && p.p50 <= p.p99 && p.p99 <= p.p999 && p.p999 <= p.max);
        assert!((25_000..=40_000).contains(&p.p50), "{p:?}");
    }

    #[test]
    fn refuses_output_without_summary() {
        assert!(matches!(
            parse("000001 000004\n"),
            Err(CyclictestError::Parse(_))
        ));
        assert!(matches!(parse(""), Err(CyclictestError::Parse(_))));
    }

    #[test]
    fn args_follow_the_controller() {
        let a = args(2.5, 500, 80, Some(1));
        assert_eq!(a, ["-q", "-m", "-p80", "-a1", "-i500", "-D3", "-h20000"]);
        assert!(!args(1.0, 100, 0, None).iter().any(|s| s.starts_with("-p")));
    }
}
