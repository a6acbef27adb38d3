//! Probes what this machine offers the tests that need more than a Rust toolchain, and
//! tells the tests by `cfg`, so that a test that cannot run here is reported by
//! `cargo test` as *ignored, with its reason* (`#[cfg_attr(not(msr_node), ignore = "needs
//! node ...")]`) instead of passing without checking anything:
//!
//! - `msr_node`: `node` and `npm` run (Foxglove's own client, `tests/it/live/foxglove_client.rs`,
//!   which the test installs from its lock file itself);
//! - `msr_root`: the build runs as root (another user's bench, a tmpfs for the full-disk
//!   tests, network namespaces);
//! - `msr_netns`: root and `ip` (iproute2): the remote-controller tests' namespaces;
//! - `msr_netem`: the kernel has netem (`CONFIG_NET_SCH_NETEM`), for the delay tests;
//! - `msr_cyclictest`: `cyclictest` (rt-tests) runs, for the tests of how `msr-hil
//!   latency` stops it.
//! - `msr_cc`: a C compiler (`cc`), for the C controller examples (`tests/it/byoc.rs`);
//! - `msr_python`: `python3` with `venv` and `ctypes`, for the Python package and its
//!   examples (`tests/it/byoc.rs`, which installs them into a virtual environment of its own).
//!
//! The bench itself (the library and the binaries) reads none of these.

use std::path::{Path, PathBuf};
use std::process::{Command, Stdio};

fn main() {
    println!("cargo::rerun-if-changed=build.rs");
    println!("cargo::rerun-if-env-changed=PATH");
    for name in [
        "msr_node",
        "msr_root",
        "msr_netns",
        "msr_netem",
        "msr_cyclictest",
        "msr_cc",
        "msr_python",
    ] {
        println!("cargo::rustc-check-cfg=cfg({name})");
    }

    let node = on_path("node");
    let npm = on_path("npm");
    for p in node.iter().chain(npm.iter()) {
        // Installing node later changes these (and so reruns the probe).
        println!("cargo::rerun-if-changed={}", p.display());
    }
    if node.is_some()
        && npm.is_some()
        && runs("node", &["--version"])
        && runs("npm", &["--version"])
    {
        println!("cargo::rustc-cfg=msr_node");
    }

    if let Some(p) = on_path("cyclictest") {
        println!("cargo::rerun-if-changed={}", p.display());
        if runs("cyclictest", &["--help"]) {
            println!("cargo::rustc-cfg=msr_cyclictest");
        }
    }
    if runs("cc", &["--version"]) {
        println!("cargo::rustc-cfg=msr_cc");
    }
    if runs(
        "python3",
        &[
            "-c",
            "import venv, ctypes, sys; assert sys.version_info >= (3, 9)",
        ],
    ) {
        println!("cargo::rustc-cfg=msr_python");
    }

    let root = effective_uid() == Some(0);
    if root {
        println!("cargo::rustc-cfg=msr_root");
    }
    let netns = root && runs("ip", &["-V"]);
    if netns {
        println!("cargo::rustc-cfg=msr_netns");
    }
    if netns && has_netem() {
        println!("cargo::rustc-cfg=msr_netem");
    }
}

/// The first executable `name` on `PATH`.
fn on_path(name: &str) -> Option<PathBuf> {
    let path = std::env::var_os("PATH")?;
    std::env::split_paths(&path)
        .map(|d| d.join(name))
        .find(|p| p.is_file())
}

/// True when `program args` starts and exits 0.
fn runs(program: &str, args: &[&str]) -> bool {
    Command::new(program)
        .args(args)
        .stdin(Stdio::null())
        .stdout(Stdio::null())
        .stderr(Stdio::null())
        .status()
        .is_ok_and(|s| s.success())
}

/// The effective uid, from `/proc/self/status` (`Uid: real effective saved fs`).
fn effective_uid() -> Option<u32> {
    let status = std::fs::read_to_string("/proc/self/status").ok()?;
    let line = status.lines().find(|l| l.starts_with("Uid:"))?;
    line.split_whitespace().nth(2)?.parse().ok()
}

/// True when netem is loaded, or the kernel's configuration builds it in or as a module
/// (`/proc/config.gz`, else `/boot/config-RELEASE`).
fn has_netem() -> bool {
    if Path::new("/sys/module/sch_netem").exists() {
        return true;
    }
    let config = Command::new("sh")
        .args([
            "-c",
            "zcat /proc/config.gz 2>/dev/null || cat /boot/config-$(uname -r) 2>/dev/null",
        ])
        .stdin(Stdio::null())
        .stderr(Stdio::null())
        .output();
    config.is_ok_and(|o| {
        String::from_utf8_lossy(&o.stdout)
            .lines()
            .any(|l| l == "CONFIG_NET_SCH_NETEM=y" || l == "CONFIG_NET_SCH_NETEM=m")
    })
}
