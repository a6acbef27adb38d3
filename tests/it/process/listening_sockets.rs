//! Nothing the bench opens listens beyond this host: every long-lived process (the bench
//! `msr-hil run` with its live view, the plant daemon, the controller, both bridges of a
//! loopback remote controller, `msr-hil live`, a standing `plant-daemon --serve` with a
//! recording attached to it) is sampled while it runs, its sockets read from
//! `/proc/<pid>/fd` and matched against `/proc/<pid>/net/{tcp,tcp6,udp,udp6}`, and every
//! TCP socket in LISTEN and every bound UDP socket must be on a loopback address. A
//! bridge listens beyond loopback only where its `--listen` says so (the network
//! namespace tests, `tests/it/remote/controller.rs`). No root needed.

use crate::common;

use std::collections::{BTreeSet, HashSet};
use std::net::{IpAddr, Ipv4Addr, Ipv6Addr};
use std::process::{Child, Command, Stdio};
use std::time::{Duration, Instant};

/// One listening socket of a process.
#[derive(Debug, Clone, PartialEq, Eq, PartialOrd, Ord)]
struct Listening {
    /// The process: its program and subcommand (e.g. `msr-hil bridge --side controller`).
    process: String,
    proto: &'static str,
    addr: IpAddr,
    port: u16,
}

/// `/proc/net/tcp`'s hex address: IPv4 as one little-endian word, IPv6 as four.
fn parse_addr(hex: &str) -> Option<(IpAddr, u16)> {
    let (a, p) = hex.split_once(':')?;
    let port = u16::from_str_radix(p, 16).ok()?;
    let word = |s: &str| u32::from_str_radix(s, 16).ok().map(u32::from_be);
    let addr = match a.len() {
        8 => IpAddr::V4(Ipv4Addr::from(word(a)?.to_be_bytes())),
        32 => {
            let mut b = [0u8; 16];
            for i in 0..4 {
                b[i * 4..i * 4 + 4].copy_from_slice(&word(&a[i * 8..i * 8 + 8])?.to_be_bytes());
            }
            IpAddr::V6(Ipv6Addr::from(b))
        }
        _ => return None,
    };
    Some((addr, port))
}

/// Whether `a` is this host only (IPv4-mapped loopback counts).
fn loopback(a: &IpAddr) -> bool {
    match a {
        IpAddr::V4(v) => v.is_loopback(),
        IpAddr::V6(v) => v.is_loopback() || v.to_ipv4_mapped().is_some_and(|m| m.is_loopback()),
    }
}

/// The program and subcommand of `pid`.
fn describe(pid: i32) -> String {
    let cmd = std::fs::read(format!("/proc/{pid}/cmdline")).unwrap_or_default();
    let args: Vec<String> = cmd
        .split(|b| *b == 0)
        .filter(|a| !a.is_empty())
        .map(|a| String::from_utf8_lossy(a).to_string())
        .collect();
    let prog = args
        .first()
        .map(|a| a.rsplit('/').next().unwrap_or(a).to_string())
        .unwrap_or_default();
    let mut d = prog;
    if let Some(sub) = args.get(1).filter(|a| !a.starts_with('-')) {
        d += &format!(" {sub}");
    }
    if let Some(i) = args.iter().position(|a| a == "--side") {
        d += &format!(" --side {}", args.get(i + 1).map_or("", String::as_str));
    }
    if args.iter().any(|a| a == "--serve") {
        d += " --serve";
    }
    d
}

/// The listening sockets of `pid` now.
fn listening(pid: i32) -> Vec<Listening> {
    let mut inodes = HashSet::new();
    if let Ok(fds) = std::fs::read_dir(format!("/proc/{pid}/fd")) {
        for fd in fds.flatten() {
            if let Ok(t) = std::fs::read_link(fd.path()) {
                let t = t.display().to_string();
                if let Some(n) = t.strip_prefix("socket:[").and_then(|r| r.strip_suffix(']')) {
                    inodes.extend(n.parse::<u64>().ok());
                }
            }
        }
    }
    let mut out = Vec::new();
    for (file, proto) in [
        ("tcp", "tcp"),
        ("tcp6", "tcp"),
        ("udp", "udp"),
        ("udp6", "udp"),
    ] {
        let table = std::fs::read_to_string(format!("/proc/{pid}/net/{file}")).unwrap_or_default();
        for line in table.lines().skip(1) {
            let f: Vec<&str> = line.split_whitespace().collect();
            if f.len() < 10 {
                continue;
            }
            let inode: u64 = f[9].parse().unwrap_or(0);
            // TCP: LISTEN (0A); UDP: any bound socket (07, unconnected).
            let listens = if proto == "tcp" {
                f[3] == "0A"
            } else {
                f[3] == "07"
            };
            if listens
                && inodes.contains(&inode)
                && let Some((addr, port)) = parse_addr(f[1])
            {
                out.push(Listening {
                    process: describe(pid),
                    proto,
                    addr,
                    port,
                });
            }
        }
    }
    out
}

/// `pid` and every descendant (all threads' children).
fn tree(pid: i32) -> Vec<i32> {
    let mut all = vec![pid];
    let mut i = 0;
    while i < all.len() {
        let p = all[i];
        if let Ok(tasks) = std::fs::read_dir(format!("/proc/{p}/task")) {
            for t in tasks.flatten() {
                let kids = std::fs::read_to_string(t.path().join("children")).unwrap_or_default();
                all.extend(
                    kids.split_whitespace()
                        .filter_map(|k| k.parse::<i32>().ok()),
                );
            }
        }
        i += 1;
    }
    all.sort_unstable();
    all.dedup();
    all
}

/// Samples the sockets of the trees of `roots` every 100 ms while the first root runs (at
/// most `timeout`, at least once); returns every listening socket seen and every process
/// seen.
fn sample(roots: &mut [&mut Child], timeout: Duration) -> (BTreeSet<Listening>, BTreeSet<String>) {
    let (mut seen, mut procs) = (BTreeSet::new(), BTreeSet::new());
    let t = Instant::now();
    loop {
        for c in roots.iter_mut() {
            if c.try_wait().ok().flatten().is_some() {
                continue;
            }
            for p in tree(c.id() as i32) {
                procs.insert(describe(p));
                seen.extend(listening(p));
            }
        }
        let first_done = roots[0].try_wait().ok().flatten().is_some();
        if first_done || t.elapsed() > timeout {
            break;
        }
        std::thread::sleep(Duration::from_millis(100));
    }
    (seen, procs)
}

fn spawn(program: &str, args: &[&str]) -> Child {
    Command::new(common::bin(program))
        .args(args)
        .stdin(Stdio::null())
        .stdout(Stdio::null())
        .stderr(Stdio::null())
        .spawn()
        .unwrap_or_else(|e| panic!("cannot start {program}: {e}"))
}

fn assert_all_loopback(seen: &BTreeSet<Listening>) {
    for l in seen {
        assert!(
            loopback(&l.addr),
            "{} listens on {}:{} ({}), beyond this host: {seen:#?}",
            l.process,
            l.addr,
            l.port,
            l.proto
        );
    }
}

fn print(seen: &BTreeSet<Listening>, procs: &BTreeSet<String>) {
    for l in seen {
        println!("{:<40} {} {}:{}", l.process, l.proto, l.addr, l.port);
    }
    let listeners: BTreeSet<&str> = seen.iter().map(|l| l.process.as_str()).collect();
    for p in procs.iter().filter(|p| !listeners.contains(p.as_str())) {
        println!("{p:<40} (no listening socket)");
    }
}

#[test]
fn no_parser_surprise() {
    let _beside = crate::common::beside_others();
    assert_eq!(
        parse_addr("0100007F:1F90"),
        Some((IpAddr::V4(Ipv4Addr::LOCALHOST), 8080))
    );
    assert_eq!(
        parse_addr("00000000000000000000000001000000:1D1F"),
        Some((IpAddr::V6(Ipv6Addr::LOCALHOST), 7455))
    );
}

/// A loopback remote-controller run with its live view (`msr-hil run --live`), and
/// `msr-hil live` on the same instance: the bench, the plant daemon, the controller and
/// both bridges, and the two Foxglove servers. RT settings as the scenario asks (the
/// bridges' pollers at SCHED_OTHER are starved on this 2-core box).
#[cfg(feature = "remote")]
#[test]
fn the_bench_its_processes_bridges_and_live_tools_listen_on_loopback_only() {
    let _one = common::one_at_a_time();
    let inst = common::instance("sockets");
    let dir = common::temp_dir("sockets");
    let out = dir.join("run");
    let (live1, live2) = (common::free_port(), common::free_port());
    let (p1, p2) = (live1.to_string(), live2.to_string());
    let mut run = spawn(
        "msr-hil",
        &[
            "run",
            "--quiet",
            "--scenario",
            "paper",
            "--duration",
            "5",
            "--out",
            out.to_str().unwrap(),
            "--instance",
            &inst,
            "--live",
            &p1,
            "--remote-controller",
            "loopback",
        ],
    );
    let mut live = spawn("msr-hil", &["live", "--instance", &inst, "--port", &p2]);
    let _reap = common::Reap(vec![run.id() as i32, live.id() as i32]);
    let (seen, procs) = sample(&mut [&mut run, &mut live], Duration::from_secs(90));
    common::signal(live.id() as i32, libc::SIGINT);
    let _ = live.wait();
    print(&seen, &procs);
    assert_all_loopback(&seen);
    let has = |process: &str, port: Option<u16>| {
        seen.iter()
            .any(|l| l.process == process && port.is_none_or(|p| p == l.port))
    };
    assert!(
        has("msr-hil run", Some(live1)),
        "the run's live view: {seen:#?}"
    );
    assert!(has("msr-hil live", Some(live2)), "msr-hil live: {seen:#?}");
    assert!(
        has("msr-hil bridge --side controller", None),
        "the loopback controller-side bridge listens (on 127.0.0.1): {seen:#?}"
    );
    // The processes that listen on nothing at all.
    for quiet in ["plant-daemon", "controller", "msr-hil bridge --side plant"] {
        assert!(procs.contains(quiet), "{quiet} was not seen: {procs:?}");
        assert!(!has(quiet, None), "{quiet} listens: {seen:#?}");
    }
    assert!(
        run.wait().map(|s| s.success()).unwrap_or(false),
        "the run failed"
    );
}

/// A standing plant daemon (`plant-daemon --serve`) and a recording attached to it with a
/// controller (`msr-hil run --attach --controller`): none listens on anything.
#[test]
fn a_standing_daemon_and_an_attached_recording_listen_on_nothing() {
    let _one = common::one_at_a_time();
    let inst = common::instance("sockets-serve");
    let dir = common::temp_dir("sockets-serve");
    let cfg = common::lenient_config(&dir, "");
    let mut dargs = vec!["--serve"];
    dargs.extend(common::realtime_args(&inst, "paper", &cfg));
    let mut daemon = spawn("plant-daemon", &dargs);
    let _reap = common::Reap(vec![daemon.id() as i32]);
    let up = common::poll(Duration::from_secs(20), Duration::from_millis(200), || {
        let o = common::run(
            "msr-hil",
            &["status", "--instance", &inst, "--json", "--timeout", "0.5"],
        );
        o.status.success().then_some(())
    });
    assert!(up.is_some(), "the daemon never answered");
    let controller = format!(
        "exec {} {} --duration 3",
        common::bin("controller").display(),
        common::realtime_args(&inst, "paper", &cfg).join(" ")
    );
    let out = dir.join("attached");
    let mut rec = spawn(
        "msr-hil",
        &[
            "run",
            "--quiet",
            "--attach",
            &inst,
            "--out",
            out.to_str().unwrap(),
            "--controller",
            &controller,
        ],
    );
    let _reap_rec = common::Reap(vec![rec.id() as i32]);
    let (seen, procs) = sample(&mut [&mut rec, &mut daemon], Duration::from_secs(60));
    common::signal(daemon.id() as i32, libc::SIGTERM);
    let _ = daemon.wait();
    print(&seen, &procs);
    for p in ["plant-daemon --serve", "controller", "msr-hil run"] {
        assert!(procs.contains(p), "{p} was not seen: {procs:?}");
    }
    assert_all_loopback(&seen);
    assert!(seen.is_empty(), "{seen:#?}");
}
