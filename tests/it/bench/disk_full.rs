//! A full disk under `--out`: the failure is said at once with its cause and the file, the
//! run is stopped (SIGTERM, the controller's safe stop), `msr-hil run` exits 1, and what
//! can still be written is (else printed), with no file left cut short. On a small tmpfs,
//! which needs root: built without root (the probe is `build.rs`), the tests are reported
//! as ignored, with that reason; as root, a tmpfs that cannot be mounted fails the test.

use crate::common;

use std::path::{Path, PathBuf};
use std::process::Command;

/// A small tmpfs mounted for one test, unmounted when dropped.
struct Tmpfs {
    dir: PathBuf,
}

impl Tmpfs {
    /// Mounts a tmpfs of `size` (e.g. "2m"); a mount that fails fails the test, naming why.
    fn mount(test: &str, size: &str) -> Tmpfs {
        // The guard is dropped at once: the tmpfs's own Drop removes the folder.
        let dir = common::temp_dir(test).join("fs");
        std::fs::create_dir_all(&dir).expect("mount point");
        let o = Command::new("mount")
            .args(["-t", "tmpfs", "-o", &format!("size={size}"), "tmpfs"])
            .arg(&dir)
            .output()
            .unwrap_or_else(|e| panic!("{test}: cannot run mount ({e})"));
        assert!(
            o.status.success(),
            "{test}: cannot mount a {size} tmpfs on {} ({})",
            dir.display(),
            String::from_utf8_lossy(&o.stderr).trim()
        );
        Tmpfs { dir }
    }
}

impl Drop for Tmpfs {
    fn drop(&mut self) {
        let _ = Command::new("umount").arg(&self.dir).status();
        if let Some(p) = self.dir.parent() {
            let _ = std::fs::remove_dir_all(p);
        }
    }
}

/// The summary the run gave: summary.json if it could be written, else the JSON the bench
/// printed after "summary (summary.json could not be written):".
fn summary_of(dir: &Path, stdout: &str) -> serde_json::Value {
    if let Ok(text) = std::fs::read_to_string(dir.join("summary.json")) {
        return serde_json::from_str(&text).expect("summary.json is JSON");
    }
    let (_, json) = stdout
        .split_once("summary (summary.json could not be written):\n")
        .unwrap_or_else(|| panic!("no summary.json and no summary printed:\n{stdout}"));
    // The JSON object ends at the first line that is exactly "}".
    let end = json.find("\n}").expect("end of the printed summary") + 2;
    serde_json::from_str(&json[..end]).expect("the printed summary is JSON")
}

/// The summary of a run whose run.mcap could not be finished says so, naming the file:
/// it counts more than the file holds.
fn assert_says_incomplete(s: &serde_json::Value, dir: &Path) {
    let why = s["recording_incomplete"].as_str().unwrap_or_default();
    assert!(
        why.contains(&dir.join("run.mcap").display().to_string()) && why.contains("recover"),
        "{s}"
    );
}

/// No file of the run folder is left empty (cut short by the full disk), run.mcap aside.
fn assert_nothing_cut_short(dir: &Path) {
    for dir in [dir.to_path_buf(), dir.join("figures")] {
        let Ok(entries) = std::fs::read_dir(&dir) else {
            continue;
        };
        for e in entries.flatten() {
            let meta = e.metadata().unwrap();
            if meta.is_file() && e.file_name() != "run.mcap" {
                assert!(meta.len() > 0, "{} was left empty", e.path().display());
            }
        }
    }
}

#[test]
#[cfg_attr(not(msr_root), ignore = "needs root (mounts a tmpfs)")]
fn a_full_disk_is_said_at_once_and_the_run_stopped() {
    let _beside = crate::common::beside_others();
    // Realtime writes as it goes: uncompressed, its first flush (after 1 s) is ~1.8 MB,
    // more than the 1 MB. A realtime run without RT settings on a loaded box sometimes
    // safe-stops on its own before that; such a run says nothing about a full disk, so
    // it is run again (at most three times).
    let mut attempt = 0;
    let (fs, out, stdout, stderr, code) = loop {
        attempt += 1;
        let fs = Tmpfs::mount(&format!("diskfull-rt{attempt}"), "1m");
        let out = fs.dir.join("run");
        let o = common::bench_command(
            &common::bin("msr-hil"),
            &out,
            &[
                "--mode",
                "realtime",
                "--duration",
                "10",
                "--compression",
                "none",
            ],
        )
        .output()
        .unwrap();
        let stdout = String::from_utf8_lossy(&o.stdout).into_owned();
        let stderr = String::from_utf8_lossy(&o.stderr).into_owned();
        if stderr.contains("recording failed") || attempt == 3 {
            break (fs, out, stdout, stderr, o.status.code());
        }
        eprintln!("attempt {attempt} ended before the disk was full:\n{stderr}");
    };
    assert_eq!(code, Some(1), "{stdout}\n{stderr}");
    // The first thing said is the failure, with the OS's reason and the file.
    let first = stderr.lines().next().unwrap_or_default();
    assert!(
        first.contains("recording failed")
            && first.contains("No space left on device")
            && first.contains(&out.join("run.mcap").display().to_string()),
        "{stderr}"
    );
    assert!(stderr.contains("msr-hil recover"), "{stderr}");
    // The run was stopped, not run to its end: SIGTERM to both, so the controller made
    // its safe stop ("interrupted"), or ended as usual on the plant's last frame.
    let s = summary_of(&out, &stdout);
    let duration = s["duration_s"].as_f64().unwrap();
    assert!(
        duration < 9.0,
        "the run went on for {duration} s of plant time"
    );
    let status = s["final_status"].as_str().unwrap();
    assert!(status == "interrupted" || status == "finished", "{s}");
    assert_says_incomplete(&s, &out);
    assert!(s["recorded_messages"].as_u64().unwrap() > 1000, "{s}");
    assert_nothing_cut_short(&out);
    // What reached the disk is salvaged by `msr-hil recover`.
    let fixed_dir = common::temp_dir("diskfull-rt-fixed");
    let fixed = fixed_dir.join("fixed.mcap");
    let r = common::run(
        "msr-hil",
        &[
            "recover",
            &out.join("run.mcap").display().to_string(),
            "-o",
            &fixed.display().to_string(),
        ],
    );
    assert!(r.status.success(), "{}", String::from_utf8_lossy(&r.stderr));
    let recovered = msr_hil::mcap_io::read_run(&fixed).unwrap();
    assert!(recovered.plant.len() > 100, "{}", recovered.plant.len());
    drop(fs);
}

#[test]
#[cfg_attr(not(msr_root), ignore = "needs root (mounts a tmpfs)")]
fn a_full_disk_at_the_end_of_a_lockstep_run_and_at_the_start() {
    let _beside = crate::common::beside_others();
    let fs = Tmpfs::mount("diskfull-ls", "2m");
    // Lockstep writes after the loop (18 MB uncompressed for 10 s): the run is whole, the
    // file is not.
    let out = fs.dir.join("run");
    let o = common::bench_command(
        &common::bin("msr-hil"),
        &out,
        &["--mode", "lockstep", "--duration", "10"],
    )
    .output()
    .unwrap();
    let (stdout, stderr) = (
        String::from_utf8_lossy(&o.stdout),
        String::from_utf8_lossy(&o.stderr),
    );
    assert_eq!(o.status.code(), Some(1), "{stdout}\n{stderr}");
    assert!(
        stderr.contains("No space left on device")
            && stderr.contains(&out.join("run.mcap").display().to_string()),
        "{stderr}"
    );
    assert!(
        !stderr.contains("I/O error from writing, or reading a compression stream"),
        "{stderr}"
    );
    let s = summary_of(&out, &stdout);
    assert_eq!(s["duration_s"].as_f64().unwrap(), 10.0, "{s}");
    assert_eq!(s["final_status"], "finished", "{s}");
    assert_says_incomplete(&s, &out);
    assert_nothing_cut_short(&out);

    // Full before the run starts: said, exit 1 (not 2, bad input), no child started.
    let _ = std::fs::remove_dir_all(&out);
    std::fs::write(fs.dir.join("filler"), vec![0u8; 4 << 20]).unwrap_err();
    let out = fs.dir.join("run2");
    let o = common::bench_command(&common::bin("msr-hil"), &out, &["--mode", "lockstep"])
        .output()
        .unwrap();
    let stderr = String::from_utf8_lossy(&o.stderr);
    assert_eq!(o.status.code(), Some(1), "{stderr}");
    assert!(stderr.contains("No space left on device"), "{stderr}");
    assert!(!out.join("plant-daemon.log").exists());
}
