//! The fault campaign spread out: `msr-hil faults --jobs 2` and two shards merged with
//! `--merge` give the table of a sequential run, entry for entry (lockstep entries are
//! deterministic, so every figure must match, detection latencies included); a merge
//! with a shard missing says which entries and exits 1; bad shards are refused.

mod common;

use common::*;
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
