//! The fault campaign spread out: `msr-hil faults --jobs 2` and two shards merged with
//! `--merge` give the table of a sequential run, entry for entry (lockstep entries are
//! deterministic, so every figure must match, detection latencies included); a merge
//! with a shard missing says which entries and exits 1; bad shards are refused.

use crate::common::*;
use std::path::Path;

/// Lockstep entries of each class the campaign detects differently: the cross-check, the
/// amplifier status, a slow degradation.
const ENTRIES: &str = "resolver-stuck,lvdt-stuck,amp-trip,lvdt-bias";

fn faults(dir: &Path, args: &[&str]) -> std::process::Output {
    let mut a = vec!["faults", "--duration", "1.5"];
    a.extend_from_slice(args);
    run_in(dir, "msr-hil", &a)
}

/// The rows of a campaign folder's faults.json, without the run folder paths (which
/// differ by construction).
fn rows(dir: &Path) -> Vec<serde_json::Value> {
    let v = json_file(&dir.join("faults.json"));
    v.as_array()
        .expect("faults.json is an array")
        .iter()
        .map(|r| {
            let mut r = r.clone();
            r.as_object_mut().expect("row").remove("out");
            r
        })
        .collect()
}

#[test]
fn parallel_and_sharded_campaigns_give_the_sequential_table() {
    let _beside = crate::common::beside_others();
    let tmp = temp_dir("shards");
    let d = tmp.path();
    let o = faults(d, &["--only", ENTRIES, "--out", "seq"]);
    assert!(o.status.success(), "{}", text(&o));
    let seq = rows(&d.join("seq"));
    assert_eq!(seq.len(), 4, "{seq:?}");
    // Each entry detected its fault (the table is not a table of failed runs).
    for r in &seq {
        assert_eq!(r["detected"], true, "{r}");
        assert!(r["latency_cycles"].as_f64().is_some(), "{r}");
    }

    let o = faults(d, &["--only", ENTRIES, "--jobs", "2", "--out", "par"]);
    assert!(o.status.success(), "{}", text(&o));
    assert_eq!(
        rows(&d.join("par")),
        seq,
        "--jobs 2 differs from the sequential run"
    );

    for k in ["1/2", "2/2"] {
        let out = format!("shard{}", &k[..1]);
        let o = faults(d, &["--only", ENTRIES, "--shard", k, "--out", &out]);
        assert!(o.status.success(), "{}", text(&o));
    }
    // Round-robin over catalogue order (resolver-stuck, lvdt-stuck, lvdt-bias, amp-trip):
    // shard 1 holds entries 1 and 3.
    let s1: Vec<_> = rows(&d.join("shard1"))
        .iter()
        .map(|r| r["fault"].as_str().unwrap_or("").to_string())
        .collect();
    assert_eq!(s1, ["resolver-stuck", "lvdt-bias"]);
    let o = run_in(
        d,
        "msr-hil",
        &["faults", "--merge", "shard2", "shard1", "--out", "merged"],
    );
    assert!(o.status.success(), "{}", text(&o));
    assert_eq!(rows(&d.join("merged")), seq, "the merged shards differ");
    assert_eq!(
        std::fs::read_to_string(d.join("merged/faults.md")).unwrap(),
        std::fs::read_to_string(d.join("seq/faults.md")).unwrap()
    );

    // A shard missing: the merge names what is missing and fails.
    let o = run_in(
        d,
        "msr-hil",
        &["faults", "--merge", "shard1", "--out", "half"],
    );
    assert_eq!(o.status.code(), Some(1), "{}", text(&o));
    let t = text(&o);
    assert!(
        t.contains("2 of 4 entries are in none of the merged folders: lvdt-stuck, amp-trip"),
        "{t}"
    );
    // The same entry twice: refused.
    let o = run_in(
        d,
        "msr-hil",
        &["faults", "--merge", "shard1", "merged", "--out", "twice"],
    );
    assert_eq!(o.status.code(), Some(2), "{}", text(&o));
    assert!(text(&o).contains("is in both"), "{}", text(&o));
    // Shards of another campaign (other entry length): refused.
    let o = faults(d, &["--only", "amp-trip", "--out", "other"]);
    assert!(o.status.success(), "{}", text(&o));
    let o = run_in(
        d,
        "msr-hil",
        &["faults", "--merge", "shard1", "other", "--out", "mixed"],
    );
    assert_eq!(o.status.code(), Some(2), "{}", text(&o));
    assert!(text(&o).contains("different campaigns"), "{}", text(&o));
}

#[test]
fn bad_shards_and_entries_are_refused() {
    let _beside = crate::common::beside_others();
    let tmp = temp_dir("bad-shards");
    for (args, want) in [
        (&["--shard", "0/3"][..], "K/N"),
        (&["--shard", "4/3"][..], "K/N"),
        (&["--shard", "two"][..], "K/N"),
        (&["--jobs", "0"][..], "--jobs"),
        (
            &["--only", "no-such-fault"][..],
            "unknown fault \"no-such-fault\"",
        ),
        (&["--merge", "nowhere"][..], "campaign.json"),
    ] {
        let mut a = vec!["faults"];
        a.extend_from_slice(args);
        let o = run_in(tmp.path(), "msr-hil", &a);
        assert_eq!(o.status.code(), Some(2), "{args:?}: {}", text(&o));
        assert!(text(&o).contains(want), "{args:?}: {}", text(&o));
    }
}

/// Every lockstep entry of the catalogue, comma-separated.
fn lockstep_entries() -> String {
    msr_hil::faults::campaign::entries()
        .iter()
        .filter(|e| e.mode == msr_shared::config::TimeMode::Lockstep)
        .map(|e| e.kind.name())
        .collect::<Vec<_>>()
        .join(",")
}

/// All the lockstep entries at once (`--jobs 14`, and more jobs than entries): on this
/// 2-core box the entries' controllers and recorders starve each other of the CPU, which
/// tripped lockstep's wall-clock watchdog (an amplifier fault at the second cycle) and left
/// recordings without a stream (a controller whose publishers came and went between two
/// passes of its recorder). The table must still be the sequential one, row for row.
#[test]
fn every_lockstep_entry_at_once_gives_the_sequential_table() {
    let _beside = crate::common::beside_others();
    let tmp = temp_dir("jobs-all");
    let d = tmp.path();
    let only = lockstep_entries();
    let o = faults(d, &["--only", &only, "--out", "seq"]);
    assert!(o.status.success(), "{}", text(&o));
    let seq = rows(&d.join("seq"));
    assert_eq!(seq.len(), only.split(',').count());
    for r in &seq {
        assert_eq!(r["data_complete"], true, "{r}");
    }
    for jobs in ["14", "64"] {
        let out = format!("jobs{jobs}");
        let o = faults(d, &["--only", &only, "--jobs", jobs, "--out", &out]);
        assert!(o.status.success(), "--jobs {jobs}: {}", text(&o));
        let par = rows(&d.join(&out));
        for (a, b) in seq.iter().zip(&par) {
            assert_eq!(
                a, b,
                "--jobs {jobs}: the row differs from the sequential run"
            );
        }
        assert_eq!(par.len(), seq.len());
        let again = text(&o)
            .lines()
            .filter(|l| l.contains("running it again"))
            .count();
        println!("--jobs {jobs}: {again} entries run again alone");
    }
}

/// The row of an entry is computed from what is in its recording: an entry whose
/// recording lacks the controller's streams (its publishers were never seen by the
/// recorder: no sequence gap anywhere) says so and its data are not complete; it said
/// `yes (no gaps)`.
#[test]
fn an_entry_whose_recording_lacks_a_stream_says_so() {
    let _beside = crate::common::beside_others();
    use msr_hil::faults::campaign::{evaluate, evaluate_run, markdown};
    use msr_shared::config::TimeMode;
    use msr_shared::faults::FaultKind;
    let tmp = temp_dir("lacks-stream");
    let o = faults(tmp.path(), &["--only", "lvdt-open", "--out", "one"]);
    assert!(o.status.success(), "{}", text(&o));
    let dir = tmp.path().join("one/lvdt-open");
    let whole = evaluate(FaultKind::LvdtOpen, TimeMode::Lockstep, &dir);
    assert!(whole.data_complete, "{whole:?}");
    let mut run = recording(&dir);
    run.command.clear();
    run.controller.clear();
    run.events.retain(|e| e["source"] != "controller");
    let row = evaluate_run(
        FaultKind::LvdtOpen,
        TimeMode::Lockstep,
        &dir,
        Some(run),
        String::new(),
    );
    assert!(!row.data_complete, "{row:?}");
    for want in [
        "/msr/command: no message recorded",
        "/msr/controller: no message recorded",
        "no stop event of the controller",
    ] {
        assert!(row.data.contains(want), "{want}: {}", row.data);
    }
    let md = markdown(&[row]);
    assert!(
        md.contains("| NO (no gaps; /msr/command: no message recorded"),
        "{md}"
    );
    // A stream whose last messages are missing: no gap either.
    let mut run = recording(&dir);
    let n = run.plant.len() - 10;
    run.plant.truncate(n);
    let row = evaluate_run(
        FaultKind::LvdtOpen,
        TimeMode::Lockstep,
        &dir,
        Some(run),
        String::new(),
    );
    assert!(!row.data_complete, "{row:?}");
    assert!(
        row.data.contains(&format!("/msr/plant: {n} recorded")),
        "{}",
        row.data
    );
}

/// Ctrl-C in the middle of a campaign (SIGINT to its process group, as a terminal sends
/// it): the campaign exits 1 and says it was interrupted; the entry it cut says so, its
/// data not complete, and the entry it never ran has a row that says that. It exited 0,
/// with the cut entry's row saying `data complete yes` and no row for the rest.
#[test]
fn an_interrupted_campaign_says_so_and_marks_the_entry_it_cut() {
    let _beside = crate::common::beside_others();
    use std::os::unix::process::CommandExt;
    let tmp = temp_dir("faults-ctrl-c");
    let d = tmp.path();
    let mut c = std::process::Command::new(bin("msr-hil"));
    c.args([
        "faults",
        "--duration",
        "5",
        "--only",
        "sensor-duplicate,command-drop,command-delay",
        "--out",
        "c",
    ])
    .current_dir(d)
    .stdin(std::process::Stdio::null())
    .stdout(std::process::Stdio::piped())
    .stderr(std::process::Stdio::piped())
    .process_group(0);
    let child = c.spawn().expect("cannot start msr-hil faults");
    let pid = child.id() as i32;
    let second = d.join("c/command-drop/run.mcap");
    poll(
        std::time::Duration::from_secs(120),
        std::time::Duration::from_millis(50),
        || second.exists().then_some(()),
    )
    .expect("the second entry never started");
    std::thread::sleep(std::time::Duration::from_secs(1));
    // SAFETY: kill(2) on the process group of the child this test started.
    unsafe { libc::kill(-pid, libc::SIGINT) };
    let o = wait_timeout(child, std::time::Duration::from_secs(60));
    let t = text(&o);
    assert_eq!(o.status.code(), Some(1), "{t}");
    assert!(
        t.contains("interrupted by Ctrl-C: 1 of 3 entries ran to their end; cut short: command-drop; not run: 1"),
        "{t}"
    );
    let rows = json_file(&d.join("c/faults.json"));
    let rows = rows.as_array().expect("rows");
    assert_eq!(rows.len(), 3, "{rows:?}");
    assert_eq!(rows[0]["data_complete"], true, "{}", rows[0]);
    assert_eq!(rows[1]["data_complete"], false, "{}", rows[1]);
    let data = rows[1]["data"].as_str().unwrap();
    assert!(
        data.starts_with("INTERRUPTED by Ctrl-C: the run was cut short after "),
        "{data}"
    );
    assert_eq!(rows[2]["data_complete"], false, "{}", rows[2]);
    assert!(
        rows[2]["response"]
            .as_str()
            .unwrap()
            .starts_with("not run: the campaign was interrupted"),
        "{}",
        rows[2]
    );
    let md = std::fs::read_to_string(d.join("c/faults.md")).unwrap();
    assert!(md.contains("| NO (INTERRUPTED by Ctrl-C"), "{md}");
}

/// The rows of a campaign folder's faults.json as text, by fault: each row's lines (one
/// field a line, as written), the run folder's line left out. Text, not parsed values:
/// a number the merge read back inexactly and wrote one digit shorter parses back to the
/// same (inexact) value, so only the text shows it.
fn row_texts(dir: &Path) -> Vec<(String, Vec<String>)> {
    let text = std::fs::read_to_string(dir.join("faults.json")).unwrap();
    let mut rows = Vec::new();
    let mut cur: Option<Vec<String>> = None;
    for line in text.lines() {
        match line.trim_end() {
            "  {" => cur = Some(Vec::new()),
            "  }" | "  }," => {
                let fields = cur.take().expect("a row");
                let fault = fields
                    .iter()
                    .find_map(|l| l.trim().strip_prefix("\"fault\": "))
                    .expect("a fault field")
                    .trim_end_matches(',')
                    .to_string();
                rows.push((fault, fields));
            }
            l => {
                if let Some(f) = cur.as_mut()
                    && !l.trim_start().starts_with("\"out\":")
                {
                    f.push(l.trim_end_matches(',').to_string());
                }
            }
        }
    }
    rows
}

/// `--merge` of two shards changes nothing: over every lockstep entry of the catalogue,
/// each field of the merged faults.json is, character for character, what the shard that
/// ran the entry wrote (the shards run one after the other: together, the sequential
/// campaign, whose lockstep rows are deterministic). Peak forces such as
/// 923.3201978307939 N came back as 923.320197830794: serde_json's default float parser
/// does not round-trip every number; its `float_roundtrip` feature does.
#[test]
fn a_merge_of_the_lockstep_catalogue_changes_no_figure() {
    let _beside = crate::common::beside_others();
    let tmp = temp_dir("merge-all");
    let d = tmp.path();
    let lockstep = lockstep_entries();
    for k in ["1/2", "2/2"] {
        let out = format!("shard{}", &k[..1]);
        let o = run_in(
            d,
            "msr-hil",
            &[
                "faults", "--only", &lockstep, "--shard", k, "--jobs", "2", "--out", &out,
            ],
        );
        assert!(o.status.success(), "{}", text(&o));
    }
    let o = run_in(
        d,
        "msr-hil",
        &["faults", "--merge", "shard1", "shard2", "--out", "merged"],
    );
    assert!(o.status.success(), "{}", text(&o));
    let mut ran: Vec<(String, Vec<String>)> = row_texts(&d.join("shard1"));
    ran.extend(row_texts(&d.join("shard2")));
    let merged = row_texts(&d.join("merged"));
    let names: Vec<&str> = lockstep.split(',').collect();
    assert_eq!(merged.len(), names.len(), "{merged:?}");
    let mut changed = Vec::new();
    for (name, (fault, fields)) in names.iter().zip(&merged) {
        assert_eq!(*fault, format!("\"{name}\""), "catalogue order");
        let (_, want) = ran
            .iter()
            .find(|(f, _)| f == fault)
            .unwrap_or_else(|| panic!("{fault} is in no shard"));
        assert_eq!(fields.len(), want.len(), "{fault}: {fields:?} vs {want:?}");
        for (got, want) in fields.iter().zip(want) {
            if got != want {
                changed.push(format!("{fault}: {} became {}", want.trim(), got.trim()));
            }
        }
    }
    assert!(
        changed.is_empty(),
        "the merge changed:\n{}",
        changed.join("\n")
    );
}

/// A campaign run with `--force` into the folder of an earlier one removes that one's
/// tables before its first entry: killed midway (SIGKILL, no table of its own yet), it
/// leaves no table that describes runs the folder no longer holds. The earlier table
/// stayed beside the new entries.
#[test]
fn a_forced_campaign_leaves_no_earlier_table_beside_its_entries() {
    let _beside = crate::common::beside_others();
    let tmp = temp_dir("faults-force");
    let d = tmp.path();
    let o = faults(d, &["--only", "sensor-duplicate", "--out", "c"]);
    assert!(o.status.success(), "{}", text(&o));
    assert!(d.join("c/faults.json").is_file() && d.join("c/faults.md").is_file());
    let child = std::process::Command::new(bin("msr-hil"))
        .args([
            "faults",
            "--duration",
            "30",
            "--only",
            "sensor-duplicate",
            "--out",
            "c",
            "--force",
        ])
        .current_dir(d)
        .stdin(std::process::Stdio::null())
        .stdout(std::process::Stdio::null())
        .stderr(std::process::Stdio::null())
        .spawn()
        .expect("cannot start msr-hil faults");
    let entry = d.join("c/sensor-duplicate");
    // Its entry has started over the earlier one's folder (its scenario.toml rewritten).
    let before = std::fs::metadata(entry.join("scenario.toml"))
        .and_then(|m| m.modified())
        .ok();
    let started = poll(
        std::time::Duration::from_secs(120),
        std::time::Duration::from_millis(20),
        || {
            let now = std::fs::metadata(entry.join("scenario.toml"))
                .and_then(|m| m.modified())
                .ok();
            (now.is_some() && now != before).then_some(())
        },
    );
    let _ = signal(child.id() as i32, libc::SIGKILL);
    let o = wait_timeout(child, std::time::Duration::from_secs(30));
    assert!(started.is_some(), "the entry never started: {}", text(&o));
    for t in ["faults.json", "faults.md"] {
        assert!(
            !d.join("c").join(t).exists(),
            "{t} of the earlier campaign is left"
        );
    }
}
