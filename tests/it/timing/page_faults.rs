//! The page faults of the real-time loops are counted and reported: the test hook
//! (`MSR_HIL_TEST_PAGE_FAULTS`) makes both loops touch new pages halfway through the run,
//! and the counts reach `summary.json`, `report.md`, the console and the programs' logs.

use crate::common::*;

/// Pages the hook touches in each loop: each one a minor fault at least.
const PAGES: u64 = 300;

fn faults(v: &serde_json::Value, who: &str) -> (u64, u64) {
    let p = &v["page_faults"][who];
    let n = |k: &str| {
        p[k].as_u64()
            .unwrap_or_else(|| panic!("summary.json page_faults.{who}.{k} missing: {v}"))
    };
    (n("minor"), n("major"))
}

#[test]
fn the_loops_count_the_page_faults_a_test_hook_provokes() {
    let _beside = crate::common::beside_others();
    let dir = temp_dir("page-faults-hook");
    for mode in ["lockstep", "realtime"] {
        let out = dir.join(mode);
        let inst = instance(&format!("pf-{mode}"));
        let o = bench_command(
            &bin("msr-hil"),
            &out,
            &["--mode", mode, "--duration", "1", "--instance", &inst],
        )
        .env("MSR_HIL_TEST_PAGE_FAULTS", PAGES.to_string())
        .output()
        .expect("msr-hil runs");
        let t = text(&o);
        // A realtime run on a loaded box may end degraded (exit 1); its files are written.
        assert!(o.status.code().is_some_and(|c| c <= 1), "{t}");
        let s = summary(&out);
        for who in ["controller", "plant"] {
            let (minor, _) = faults(&s, who);
            assert!(
                minor >= PAGES,
                "{mode}: {who} took {minor} minor faults with the hook of {PAGES} pages:\n{s}"
            );
        }
        let c = faults(&s, "controller");
        let p = faults(&s, "plant");
        let line = format!(
            "controller {} minor / {} major, plant {} minor / {} major",
            c.0, c.1, p.0, p.1
        );
        assert!(
            t.contains(&format!("page faults {line}")),
            "{mode}: console lacks {line:?}:\n{t}"
        );
        let md = std::fs::read_to_string(out.join("report.md")).unwrap();
        assert!(
            md.contains(&line),
            "{mode}: report.md lacks {line:?}:\n{md}"
        );
        let log = std::fs::read_to_string(out.join("controller.log")).unwrap();
        assert!(
            log.contains(&format!(
                "page faults in the loop {} minor / {} major",
                c.0, c.1
            )),
            "{log}"
        );
        let log = std::fs::read_to_string(out.join("plant-daemon.log")).unwrap();
        assert!(
            log.contains(&format!(
                "page faults in the loop {} minor / {} major",
                p.0, p.1
            )),
            "{log}"
        );
    }
    let _ = std::fs::remove_dir_all(&dir);
}

/// Without the hook the counts are still there (measured, whatever they are), and a
/// summary written before they were counted reads back with them unknown.
#[test]
fn a_run_without_the_hook_reports_its_counts_and_old_summaries_read() {
    let _beside = crate::common::beside_others();
    let dir = temp_dir("page-faults-plain");
    let out = dir.join("run");
    let o = run_bench(&out, &["--mode", "lockstep", "--duration", "0.5"]);
    assert!(o.status.success(), "{}", text(&o));
    let s = summary(&out);
    let (c, p) = (faults(&s, "controller"), faults(&s, "plant"));
    // Far from the hook's: the counter counts this thread only, and only the loop.
    assert!(c.0 < PAGES && p.0 < PAGES, "{s}");
    let mut v = s.clone();
    v.as_object_mut().unwrap().remove("page_faults");
    let back: msr_hil::analysis::Summary = serde_json::from_value(v).expect("reads back");
    assert_eq!(
        back.page_faults,
        msr_hil::analysis::LoopPageFaults::default()
    );
    let _ = std::fs::remove_dir_all(&dir);
}
