//! Several users on one box: each user's benches keep their iceoryx2 records in a folder
//! of their own (`/dev/shm/msr-hil-<uid>/`) with a prefix of their own, so a bench that
//! root ran first does not lock other users out, and two users may even use the same
//! instance name at once. A user who cannot use a folder is told so; a process without
//! SCHED_FIFO says so on the bench's console.
//!
//! The other user is `nobody` (uid 65534): the test, run as root, starts the bench with
//! that uid (no account to create). Built without root (the probe is `build.rs`), the
//! tests are reported as ignored, with that reason.

use crate::common::*;
use std::os::unix::process::CommandExt;
use std::path::Path;
use std::process::{Command, Output, Stdio};

const OTHER_UID: u32 = 65534;

fn is_root() -> bool {
    // SAFETY: geteuid(2) takes nothing and cannot fail.
    unsafe { libc::geteuid() == 0 }
}

/// `msr-hil run --quiet --out OUT EXTRA...` as uid [`OTHER_UID`] with RLIMIT_RTPRIO 0
/// (SCHED_FIFO refused, whatever the test's own limits).
fn as_other_user(out: &Path, extra: &[&str]) -> Command {
    let mut c = Command::new(bin("msr-hil"));
    c.args(["run", "--quiet", "--out"])
        .arg(out)
        .args(extra)
        .stdin(Stdio::null())
        .env("HOME", out.parent().unwrap())
        .env_remove(msr_shared::services::IOX2_ROOT_ENV)
        .uid(OTHER_UID)
        .gid(OTHER_UID);
    // SAFETY: setrlimit(2) is async-signal-safe; the closure allocates nothing.
    unsafe {
        c.pre_exec(|| {
            let zero = libc::rlimit {
                rlim_cur: 0,
                rlim_max: 0,
            };
            if libc::setrlimit(libc::RLIMIT_RTPRIO, &zero) != 0 {
                return Err(std::io::Error::last_os_error());
            }
            Ok(())
        });
    }
    c
}

/// A folder the other user may write, removed (by root) when dropped.
fn other_users_dir(test: &str) -> TempDir {
    let d = temp_dir(test);
    std::os::unix::fs::chown(d.path(), Some(OTHER_UID), Some(OTHER_UID)).unwrap();
    d
}

fn output(mut c: Command) -> Output {
    c.output().expect("cannot start msr-hil")
}

#[test]
#[cfg_attr(
    not(msr_root),
    ignore = "needs root (starts the bench as another user)"
)]
fn another_user_runs_a_bench_beside_roots_on_the_same_instance_name() {
    let _beside = crate::common::beside_others();
    assert!(
        is_root(),
        "built as root, run as another user: rebuild the tests"
    );
    // Root's folder exists (as after any bench root ran).
    let root_setup = msr_shared::services::iox2_setup().expect("root's iceoryx2 folder");
    assert!(Path::new(&root_setup.root).is_dir());

    let dir = other_users_dir("users-two");
    let inst = instance("users");
    let theirs = dir.join("theirs");
    let mut c = as_other_user(
        &theirs,
        &[
            "--no-rt",
            "--mode",
            "lockstep",
            "--duration",
            "10",
            "--instance",
            &inst,
        ],
    );
    let child = c
        .stdout(Stdio::piped())
        .stderr(Stdio::piped())
        .spawn()
        .unwrap();
    // Root, same instance name, at the same time: a bench of its own.
    let mine = dir.join("mine");
    let o = run_bench(
        &mine,
        &["--mode", "lockstep", "--duration", "2", "--instance", &inst],
    );
    assert!(o.status.success(), "root's bench: {}", text(&o));
    let o = wait_timeout(child, std::time::Duration::from_secs(300));
    assert!(o.status.success(), "the other user's bench: {}", text(&o));
    assert_eq!(summary(&mine)["cycles"], 4001);
    assert_eq!(summary(&theirs)["cycles"], 20001);
    assert_eq!(summary(&theirs)["dropped_messages"], 0);
    let folder = format!("/dev/shm/msr-hil-{OTHER_UID}/");
    if Path::new("/dev/shm").is_dir() {
        use std::os::unix::fs::MetadataExt;
        let m = std::fs::metadata(&folder).unwrap();
        assert_eq!(m.uid(), OTHER_UID, "{folder} is the other user's");
    }
}

#[test]
#[cfg_attr(
    not(msr_root),
    ignore = "needs root (starts the bench as another user)"
)]
fn a_folder_the_user_cannot_use_is_named_with_what_to_do() {
    let _beside = crate::common::beside_others();
    assert!(
        is_root(),
        "built as root, run as another user: rebuild the tests"
    );
    let root_folder = &msr_shared::services::iox2_setup().unwrap().root;
    let dir = other_users_dir("users-foreign");
    let mut c = as_other_user(&dir.join("run"), &["--no-rt", "--duration", "0.5"]);
    c.env(msr_shared::services::IOX2_ROOT_ENV, root_folder);
    let o = output(c);
    let t = text(&o);
    assert_eq!(o.status.code(), Some(2), "{t}");
    assert!(
        t.contains(&format!("MSR_HIL_IOX2_ROOT={root_folder} belongs to uid 0"))
            && t.contains(&format!("uid {OTHER_UID}"))
            && t.contains("unset MSR_HIL_IOX2_ROOT"),
        "{t}"
    );
    assert!(
        !t.contains("InternalError") && !t.contains("panicked"),
        "{t}"
    );
}

#[test]
#[cfg_attr(
    not(msr_root),
    ignore = "needs root (starts the bench as another user)"
)]
fn a_child_without_sched_fifo_says_so_on_the_console() {
    let _beside = crate::common::beside_others();
    assert!(
        is_root(),
        "built as root, run as another user: rebuild the tests"
    );
    let dir = other_users_dir("users-rt");
    let out = dir.join("run");
    let o = output(as_other_user(
        &out,
        &["--mode", "realtime", "--duration", "0.5"],
    ));
    let t = text(&o);
    // Exit 1 is a realtime run that ended badly on a noisy box; the files are written.
    assert!(o.status.code().is_some_and(|c| c <= 1), "{t}");
    let err = String::from_utf8_lossy(&o.stderr);
    for child in ["plant-daemon", "controller"] {
        assert!(
            err.contains(&format!(
                "warning: {child} ran without SCHED_FIFO (Operation not permitted"
            )),
            "{child}: {err}"
        );
    }
    assert!(err.contains("runs without SCHED_FIFO"), "{err}");

    // A bench that got SCHED_FIFO (root's) warns of nothing.
    let mine = dir.join("mine");
    let o = Command::new(bin("msr-hil"))
        .args([
            "run",
            "--quiet",
            "--mode",
            "realtime",
            "--duration",
            "0.5",
            "--out",
        ])
        .arg(&mine)
        .stdin(Stdio::null())
        .output()
        .unwrap();
    let t = text(&o);
    assert!(o.status.code().is_some_and(|c| c <= 1), "{t}");
    let log = std::fs::read_to_string(mine.join("controller.log")).unwrap();
    if log.contains("RT: SCHED_FIFO") {
        assert!(!t.contains("controller ran without"), "{t}");
        assert!(!t.contains("controller (pid"), "{t}");
    } else {
        println!("root's controller got no SCHED_FIFO here either: {log}");
    }
}
