//! Realtime runs with faults re-simulate closed loop bit for bit (`msr-hil replay
//! --closed-loop`), declared or injected live, and a what-if replays the same fault; a
//! fault that cannot be re-simulated is refused, named. `msr-hil compare` puts two runs
//! side by side. `msr-hil run --junit` into the run's own new folder. Behaviour only: no
//! wall-clock bounds.

use crate::common::*;
use std::path::Path;
use std::time::Duration;

/// The faults of a realtime run that re-simulate (every register fault, every link fault,
/// the controller's overrun, the bench's stalls and hog).
const RESIMULABLE: [&str; 26] = [
    "resolver-stuck",
    "resolver-glitch",
    "resolver-dropout",
    "resolver-noise",
    "resolver-reversed",
    "lvdt-stuck",
    "lvdt-bias",
    "lvdt-noise",
    "lvdt-open",
    "lvdt-out-of-range",
    "amp-trip",
    "amp-derate",
    "amp-gain",
    "amp-delay",
    "sensor-drop",
    "sensor-delay",
    "sensor-duplicate",
    "sensor-reorder",
    "command-drop",
    "command-delay",
    "command-duplicate",
    "command-reorder",
    "compute-overrun",
    "plant-stall",
    "controller-stall",
    "cpu-hog",
];

/// `msr-hil replay --closed-loop` of `run`: exit code and output.
fn resim(run: &Path, extra: &[&str]) -> (Option<i32>, String) {
    let mcap = run.join("run.mcap");
    let mut args = vec!["replay", "--closed-loop", mcap.to_str().unwrap()];
    args.extend_from_slice(extra);
    let o = crate::common::run("msr-hil", &args);
    (o.status.code(), text(&o))
}

/// One realtime run per fault kind (active from 0.3 s for 0.3 s of a 1 s run; a stall
/// 40 ms; a sensor delay of one window, half the commands dropped), each
/// re-simulated: every kind must match bit for bit (registers, plant truth at each read,
/// commands and telemetry, every cycle); the kinds that do not are named with their first
/// difference.
#[test]
fn a_realtime_run_with_each_resimulable_fault_re_simulates_bit_for_bit() {
    let _beside = crate::common::beside_others();
    let mut differ = Vec::new();
    let mut faulty_cycles = 0;
    for kind in RESIMULABLE {
        // A stall under the controller's stale limit, so the loop goes on after it.
        let duration = if kind.ends_with("-stall") { 0.04 } else { 0.3 };
        // A window one late is still read inside its entries (later ones only late, held);
        // half the commands dropped (all of them trips the watchdog).
        let params = match kind {
            "sensor-delay" => "cycles = 1\n",
            "command-drop" => "probability = 0.5\n",
            _ => "",
        };
        let (_dir, out, o) = run_with(
            &format!("resim-{kind}"),
            "realtime",
            "1.0",
            &format!(
                "[[faults]]\nkind = \"{kind}\"\nstart = 0.3\nduration_s = {duration}\n{params}"
            ),
        );
        assert!(
            o.status.code().is_some_and(|c| c <= 1),
            "{kind}: {}",
            text(&o)
        );
        let rec = recording(&out);
        faulty_cycles += rec.plant.iter().filter(|p| p.active_faults != 0).count();
        let (code, t) = resim(&out, &[]);
        if code != Some(0) || !t.contains("match the recording bit for bit") {
            differ.push(format!("{kind}: exit {code:?}: {t}"));
        }
    }
    assert!(differ.is_empty(), "{}", differ.join("\n"));
    assert!(
        faulty_cycles > 1000,
        "{faulty_cycles} truth records with a fault in force"
    );
}

/// A what-if replays the same fault against the other gains: the fault acts in the
/// re-simulated plant at the same place, and the robot reacts to the other commands.
#[test]
fn a_what_if_replays_the_same_fault_against_other_gains() {
    let _beside = crate::common::beside_others();
    let (dir, out, o) = run_with(
        "resim-whatif-fault",
        "realtime",
        "1.0",
        "[[faults]]\nkind = \"amp-gain\"\nstart = 0.3\nduration_s = 0.4\ngain = 0.5\n",
    );
    assert!(o.status.code().is_some_and(|c| c <= 1), "{}", text(&o));
    let rec = recording(&out);
    let cfg = dir.join("k2.toml");
    std::fs::write(&cfg, "[controller.gains]\nk2 = 0.2\n").unwrap();
    let whatif = dir.join("whatif");
    let (code, t) = resim(
        &out,
        &[
            "--config",
            cfg.to_str().unwrap(),
            "--out",
            whatif.to_str().unwrap(),
        ],
    );
    assert_eq!(code, Some(0), "{t}");
    assert!(t.contains("DIFFERS in"), "{t}");
    let w = msr_hil::recording::mcap_io::reader::read_run(&whatif.join("resim.mcap")).unwrap();
    let active = |r: &msr_hil::recording::run_data::RunData| -> Vec<u64> {
        r.plant
            .iter()
            .filter(|p| p.active_faults != 0)
            .map(|p| p.header.seq)
            .collect()
    };
    let (a, b) = (active(&rec), active(&w));
    assert!(!b.is_empty(), "the fault never acted in the what-if");
    // The recorded reads with the fault in force are the what-if's.
    let recorded_read: Vec<u64> = a.iter().filter(|s| b.contains(s)).copied().collect();
    assert_eq!(
        recorded_read, b,
        "the fault acts on other windows in the what-if"
    );
    assert!(
        w.plant.iter().zip(&rec.plant).any(|(x, y)| x.q != y.q),
        "the robot did not react to the other gains"
    );
}

/// The truth records of `r` by `seq`: the command in force at each read, how many the
/// board had taken, and the faults in force.
fn commands_in_force(
    r: &msr_hil::recording::run_data::RunData,
) -> std::collections::BTreeMap<u64, (u64, u64, u64)> {
    r.plant
        .iter()
        .map(|p| {
            let c = (p.command_seq, p.commands_received, p.active_faults);
            (p.header.seq, c)
        })
        .collect()
}

/// A what-if of a run with a link fault that holds commands or windows back replays what
/// the link did at the same places: every read sees the same command in force (the one
/// the link had handed the board, by its number) after as many taken as in the recording,
/// with the fault in force at the same reads, and only the values differ, as the other
/// gains make them.
#[test]
fn a_what_if_replays_what_the_link_did_against_other_gains() {
    let _beside = crate::common::beside_others();
    for (kind, params) in [
        ("command-delay", "cycles = 3\n"),
        ("sensor-delay", "cycles = 1\n"),
    ] {
        let (dir, out, o) = run_with(
            &format!("resim-whatif-{kind}"),
            "realtime",
            "1.0",
            &format!("[[faults]]\nkind = \"{kind}\"\nstart = 0.3\nduration_s = 0.3\n{params}"),
        );
        assert!(
            o.status.code().is_some_and(|c| c <= 1),
            "{kind}: {}",
            text(&o)
        );
        let rec = recording(&out);
        assert!(!rec.link.is_empty(), "{kind}: no link passages recorded");
        let cfg = dir.join("k2.toml");
        std::fs::write(&cfg, "[controller.gains]\nk2 = 0.2\n").unwrap();
        let whatif = dir.join("whatif");
        let (code, t) = resim(
            &out,
            &[
                "--config",
                cfg.to_str().unwrap(),
                "--out",
                whatif.to_str().unwrap(),
            ],
        );
        assert_eq!(code, Some(0), "{kind}: {t}");
        assert!(t.contains("DIFFERS in"), "{kind}: {t}");
        let w = msr_hil::recording::mcap_io::reader::read_run(&whatif.join("resim.mcap")).unwrap();
        let (recorded, replayed) = (commands_in_force(&rec), commands_in_force(&w));
        let faulty: Vec<u64> = rec
            .plant
            .iter()
            .filter(|p| p.active_faults != 0)
            .map(|p| p.header.seq)
            .collect();
        let mut compared = 0;
        for (seq, r) in &replayed {
            if let Some(x) = recorded.get(seq)
                && faulty.contains(seq)
            {
                assert_eq!(
                    r, x,
                    "{kind}: window {seq}: (command in force, taken, faults)"
                );
                compared += 1;
            }
        }
        assert!(
            compared > 100,
            "{kind}: {compared} reads under the fault compared"
        );
        // The link held them back: each passed on one that came earlier.
        let held = rec
            .link
            .iter()
            .filter(|l| l.sent_on().first().is_some_and(|&s| s < l.item))
            .count();
        assert!(
            held > 100,
            "{kind}: {held} passages sent on an earlier item"
        );
        assert!(
            w.plant.iter().zip(&rec.plant).any(|(x, y)| x.q != y.q),
            "{kind}: the robot did not react to the other gains"
        );
    }
}

/// A fault injected live with `msr-hil fault` during a realtime run re-simulates bit for
/// bit too (its parameters are in its event).
#[test]
fn a_live_fault_re_simulates_bit_for_bit() {
    let _beside = crate::common::beside_others();
    let dir = temp_dir("resim-live");
    let out = dir.join("run");
    let inst = instance("resim-live");
    let mut bench = spawn_bench(
        &out,
        &[
            "--scenario",
            "paper",
            "--mode",
            "realtime",
            "--duration",
            "2.0",
            "--instance",
            &inst,
        ],
    );
    let sent = live_fault(
        &inst,
        &["lvdt-noise", "sigma=2e-4", "--duration", "0.3"],
        Duration::from_secs(3),
    );
    let st = bench.wait().unwrap();
    assert!(sent.is_some(), "msr-hil fault never reached the bench");
    assert!(st.code().is_some_and(|c| c <= 1));
    let rec = recording(&out);
    assert!(
        rec.events
            .iter()
            .any(|e| e["kind"] == "fault" && e["live"] == true && e["sigma"] == 2e-4),
        "the live fault's parameters are recorded"
    );
    let (code, t) = resim(&out, &[]);
    assert_eq!(code, Some(0), "{t}");
    assert!(t.contains("match the recording bit for bit"), "{t}");
}

/// A fault whose effect is not in the recording is refused before anything is computed,
/// naming the fault and why (exit 2): a process killed and restarted, and a network
/// outage (a run of a remote controller; here its scenario, declared in a copy of a
/// recorded run).
#[test]
fn a_fault_that_cannot_be_re_simulated_is_refused_naming_it() {
    use msr_hil::recording::mcap_io::{RUN_METADATA, RunWriter};
    let _beside = crate::common::beside_others();
    let (dir, out, o) = run_with(
        "resim-refused",
        "realtime",
        "0.6",
        "[[faults]]\nkind = \"controller-restart\"\nstart = 0.2\nduration_s = 0.1\n",
    );
    assert!(o.status.code().is_some_and(|c| c <= 1), "{}", text(&o));
    let (code, t) = resim(&out, &[]);
    assert_eq!(code, Some(2), "{t}");
    assert!(
        t.contains("controller-restart") && t.contains("cannot be re-simulated"),
        "{t}"
    );
    assert!(t.contains("a process was killed (and restarted)"), "{t}");

    // The same run, its scenario declaring a network outage.
    let mut rec = recording(&out);
    let mut sc = rec.scenario.take().expect("the recorded scenario");
    sc.faults = vec![msr_shared::faults::FaultSpec::new(
        msr_shared::faults::FaultKind::NetworkOutage,
        msr_shared::faults::FaultStart::At(0.2),
        Some(0.1),
    )];
    let cut = dir.join("cut");
    std::fs::create_dir_all(&cut).unwrap();
    let mut w = RunWriter::create(&cut.join("run.mcap")).unwrap();
    w.write_scenario(&sc).unwrap();
    w.write_metadata(RUN_METADATA, &rec.metadata[RUN_METADATA])
        .unwrap();
    rec.sensor.iter().for_each(|m| w.write(m).unwrap());
    rec.command.iter().for_each(|m| w.write(m).unwrap());
    rec.controller.iter().for_each(|m| w.write(m).unwrap());
    rec.plant.iter().for_each(|m| w.write(m).unwrap());
    w.finish().unwrap();
    let (code, t) = resim(&cut, &[]);
    assert_eq!(code, Some(2), "{t}");
    assert!(
        t.contains("network-outage") && t.contains("cannot be re-simulated"),
        "{t}"
    );
    assert!(t.contains("between the hosts"), "{t}");
}

/// Is `path` a PNG that decodes, of a plot's size?
fn png_size(path: &Path) -> (u32, u32) {
    let f = std::fs::File::open(path).unwrap_or_else(|e| panic!("{}: {e}", path.display()));
    let mut r = png::Decoder::new(std::io::BufReader::new(f))
        .read_info()
        .unwrap_or_else(|e| panic!("{} is not a PNG: {e}", path.display()));
    let mut buf = vec![0; r.output_buffer_size()];
    let info = r
        .next_frame(&mut buf)
        .unwrap_or_else(|e| panic!("{}: {e}", path.display()));
    (info.width, info.height)
}

/// Two lockstep runs with different k2 side by side: the table shows each run's value of
/// each summary figure and the difference, and what each run overrode; the overlaid
/// figures are PNGs. A missing or unfinished run folder is refused (exit 2), and so is an
/// output folder that holds files, unless --force.
#[test]
fn compare_puts_two_runs_with_different_gains_side_by_side() {
    let _beside = crate::common::beside_others();
    let dir = temp_dir("compare");
    let go = |name: &str, k2: &str| {
        let cfg = dir.join(format!("{name}.toml"));
        std::fs::write(&cfg, format!("[controller.gains]\nk2 = {k2}\n")).unwrap();
        let out = dir.join(name);
        let o = run_bench(
            &out,
            &[
                "--mode",
                "lockstep",
                "--duration",
                "1.0",
                "--config",
                cfg.to_str().unwrap(),
            ],
        );
        assert_eq!(o.status.code(), Some(0), "{}", text(&o));
        out
    };
    let (a, b) = (go("ka", "0.5"), go("kb", "0.2"));
    let cmp = dir.join("cmp");
    let args = [
        "compare",
        a.to_str().unwrap(),
        b.to_str().unwrap(),
        "--out",
        cmp.to_str().unwrap(),
    ];
    let o = crate::common::run("msr-hil", &args);
    let t = text(&o);
    assert_eq!(o.status.code(), Some(0), "{t}");
    let (sa, sb) = (summary(&a), summary(&b));
    // Each row: figure, A, B, B − A.
    let cells = |l: &str| -> Vec<String> {
        l.trim_matches('|')
            .split(" | ")
            .map(|c| c.trim().to_string())
            .collect()
    };
    let rows: Vec<Vec<String>> = t
        .lines()
        .filter(|l| l.starts_with("| "))
        .map(cells)
        .collect();
    let numbers = sa
        .as_object()
        .unwrap()
        .iter()
        .filter_map(|(k, v)| Some((k, v.as_f64()?, sb[k].as_f64()?)));
    let mut differing = 0;
    for (name, va, vb) in numbers {
        let row = rows
            .iter()
            .find(|r| r[0] == *name)
            .unwrap_or_else(|| panic!("no row {name}: {t}"));
        assert_eq!(row[1].parse::<f64>().ok(), Some(va), "{row:?}");
        assert_eq!(row[2].parse::<f64>().ok(), Some(vb), "{row:?}");
        let d = if vb == va {
            0.0
        } else {
            row[3].parse::<f64>().unwrap()
        };
        assert_eq!(d, vb - va, "{row:?}");
        differing += usize::from(va != vb);
    }
    assert!(differing > 0, "the gains made no difference: {t}");
    assert!(t.contains("controller.gains.k2 = 0.5"), "{t}");
    assert!(t.contains("controller.gains.k2 = 0.2"), "{t}");
    let md = std::fs::read_to_string(cmp.join("compare.md")).unwrap();
    assert!(
        t.contains(md.trim_end()),
        "the table printed is compare.md: {md}"
    );
    let figs: Vec<_> = std::fs::read_dir(&cmp)
        .unwrap()
        .flatten()
        .map(|e| e.path())
        .filter(|p| p.extension().is_some_and(|x| x == "png"))
        .collect();
    assert_eq!(figs.len(), 5, "{figs:?}");
    for f in &figs {
        let (w, h) = png_size(f);
        assert!(w >= 800 && h >= 600, "{}: {w}x{h}", f.display());
    }
    // The output folder is not written over without --force.
    let o = crate::common::run("msr-hil", &args);
    assert_eq!(o.status.code(), Some(2), "{}", text(&o));
    assert!(text(&o).contains("already holds files"), "{}", text(&o));
    let mut forced = args.to_vec();
    forced.push("--force");
    assert_eq!(
        crate::common::run("msr-hil", &forced).status.code(),
        Some(0)
    );
    // A folder that is not there, and one whose run did not finish.
    let missing = dir.join("nope");
    let o = crate::common::run(
        "msr-hil",
        &["compare", a.to_str().unwrap(), missing.to_str().unwrap()],
    );
    assert_eq!(o.status.code(), Some(2));
    assert!(text(&o).contains("no such run folder"), "{}", text(&o));
    let unfinished = dir.join("unfinished");
    std::fs::create_dir_all(unfinished.join(".unfinished")).unwrap();
    std::fs::copy(a.join("run.mcap"), unfinished.join("run.mcap")).unwrap();
    let o = crate::common::run(
        "msr-hil",
        &["compare", unfinished.to_str().unwrap(), b.to_str().unwrap()],
    );
    assert_eq!(o.status.code(), Some(2));
    assert!(text(&o).contains("not a finished run"), "{}", text(&o));
}

/// `msr-hil run --junit ci/run.xml --out ci`: the JUnit file goes into the run's own
/// folder, which the run makes.
#[test]
fn junit_into_the_runs_own_new_folder_is_written() {
    let _beside = crate::common::beside_others();
    let dir = temp_dir("junit-own-folder");
    let o = run_in(
        dir.path(),
        "msr-hil",
        &[
            "run",
            "--no-rt",
            "--quiet",
            "--mode",
            "lockstep",
            "--duration",
            "0.2",
            "--junit",
            "ci/run.xml",
            "--out",
            "ci",
        ],
    );
    assert_eq!(o.status.code(), Some(0), "{}", text(&o));
    let xml = std::fs::read_to_string(dir.join("ci/run.xml")).expect("ci/run.xml");
    assert!(
        xml.starts_with("<?xml") && xml.contains("<testsuites"),
        "{xml}"
    );
    assert!(dir.join("ci/run.mcap").is_file());
}
