//! Realtime I/O end to end: a recorded realtime run re-simulates closed loop bit for bit
//! (`msr-hil replay --closed-loop`), a what-if with other gains reacts, and lockstep with
//! a timing model acts at the modelled instants. Behaviour only: no wall-clock bounds.

use crate::common;

use crate::common::{recording, run, run_bench, temp_dir, text};
use msr_shared::wire::read;

#[test]
fn a_realtime_run_re_simulates_closed_loop_bit_for_bit() {
    let _beside = crate::common::beside_others();
    let dir = temp_dir("resim");
    let out = dir.join("run");
    let o = run_bench(&out, &["--mode", "realtime", "--duration", "1.0"]);
    assert!(o.status.code().is_some_and(|c| c <= 1), "{}", text(&o));
    let mcap = out.join("run.mcap");
    let mcap_s = mcap.to_str().unwrap();

    // What the controller read is in the recording: its read instant, the window entry
    // it got (sample age under the entry spacing for reads inside a window), and the
    // instant it sent.
    let rec = recording(&out);
    // How many cycles the controller ran and how many of its reads found a new window is
    // the box's timing (a read held on a late wake is the board behaving right; `msr-hil
    // latency` reports it), not asserted here. What the bench guarantees is asserted:
    // every read is in the recording, and the re-simulation replays every cycle and
    // compares every read the plant recorded.
    assert!(rec.controller.len() > 1, "{} cycles", rec.controller.len());
    for t in rec.controller.iter().skip(1) {
        assert!(t.command_sent_ns >= t.read_ns, "sent before read: {t:?}");
        if t.read_flags == 0 {
            assert!((0..1_000).contains(&t.sample_age_ns), "{}", t.sample_age_ns);
        }
    }
    let fresh = rec.controller.iter().filter(|t| t.read_flags == 0).count();
    assert!(
        fresh > 0,
        "no fresh read in {} cycles",
        rec.controller.len()
    );
    // Every command acted at its send instant or later, never before.
    for p in &rec.plant {
        if p.command_seq != u64::MAX && p.command_applied_ns != 0 {
            assert!(p.command_applied_ns >= p.command_sent_ns, "{p:?}");
        }
    }
    // Every cycle that took a new sample (not held) read a window the plant recorded as
    // read: the window its command names.
    let read_windows: std::collections::HashSet<u64> = rec
        .sensor
        .iter()
        .filter(|f| f.read_flags & read::UNREAD == 0)
        .map(|f| f.header.seq)
        .collect();
    let sampled: Vec<_> = rec
        .controller
        .iter()
        .filter(|t| t.read_flags as u16 & read::HELD == 0)
        .collect();
    for t in &sampled {
        assert!(
            read_windows.contains(&t.sensor_seq),
            "cycle {} read window {}, which the recording does not hold as read",
            t.header.seq,
            t.sensor_seq
        );
    }

    let r = run("msr-hil", &["replay", "--closed-loop", mcap_s]);
    let t = text(&r);
    assert_eq!(r.status.code(), Some(0), "{t}");
    assert!(t.contains("match the recording bit for bit"), "{t}");
    // Every cycle re-simulated, and the plant truth of every read compared.
    assert!(
        t.contains(&format!(
            ": {} cycles at the recorded read and send instants, {} plant truth records compared",
            rec.controller.len(),
            sampled.len()
        )),
        "{} cycles, {} reads: {t}",
        rec.controller.len(),
        sampled.len()
    );

    // The same timing, other gains: the robot reacts, the run differs, the what-if is
    // written with its figures.
    let cfg = dir.join("whatif.toml");
    std::fs::write(&cfg, "[controller.gains]\nk2 = 0.2\n").unwrap();
    let whatif = dir.join("whatif");
    let r = run(
        "msr-hil",
        &[
            "replay",
            "--closed-loop",
            mcap_s,
            "--config",
            cfg.to_str().unwrap(),
            "--out",
            whatif.to_str().unwrap(),
        ],
    );
    let t = text(&r);
    assert_eq!(r.status.code(), Some(0), "{t}");
    assert!(t.contains("DIFFERS in"), "{t}");
    let w = msr_hil::recording::mcap_io::reader::read_run(&whatif.join("resim.mcap"))
        .expect("resim.mcap");
    assert_eq!(w.controller.len(), rec.controller.len());
    assert!(!w.plant.is_empty());
    let moved = w.plant.iter().zip(&rec.plant).any(|(a, b)| a.q != b.q);
    assert!(
        moved,
        "the re-simulated robot did not react to the other gains"
    );
    assert!(whatif.join("figures").read_dir().unwrap().count() > 0);
    // Its outcome is printed beside the recorded run's, the what-if named for its file.
    assert!(
        t.contains("outcome, recorded run beside the what-if one:"),
        "{t}"
    );
    let line = |name: &str| {
        t.lines()
            .find(|l| l.trim_start().starts_with(name))
            .unwrap_or_else(|| panic!("no {name:?} line: {t}"))
            .to_string()
    };
    let names = line("scenario");
    assert!(
        names.contains(" paper ") && names.trim_end().ends_with("paper+whatif"),
        "{names}"
    );
    for row in ["steady |er2|", "peak force", "θ̂dk at the end", "safe stop"] {
        let l = line(row);
        assert_eq!(
            l.split("   ").filter(|c| !c.trim().is_empty()).count(),
            3,
            "{l}"
        );
    }
    assert!(t.contains("msr-hil report "), "the next step is named: {t}");
    assert_eq!(
        w.scenario.as_ref().map(|s| s.name.as_str()),
        Some("paper+whatif")
    );

    // A lockstep run is refused with the reason and what to do instead.
    let ls = dir.join("ls");
    let o = run_bench(&ls, &["--mode", "lockstep", "--duration", "0.2"]);
    assert_eq!(o.status.code(), Some(0), "{}", text(&o));
    let r = run(
        "msr-hil",
        &[
            "replay",
            "--closed-loop",
            ls.join("run.mcap").to_str().unwrap(),
        ],
    );
    assert_eq!(r.status.code(), Some(2));
    assert!(text(&r).contains("for realtime runs"), "{}", text(&r));
}

#[test]
fn lockstep_with_a_timing_model_reads_and_acts_at_the_modelled_instants() {
    let _beside = crate::common::beside_others();
    let dir = temp_dir("timing-model");
    let cfg = dir.join("delays.toml");
    std::fs::write(
        &cfg,
        "[timing]\nread_delay_s = 30e-6\ncompute_delay_s = 45e-6\n",
    )
    .unwrap();
    let out = dir.join("run");
    let o = run_bench(
        &out,
        &[
            "--mode",
            "lockstep",
            "--duration",
            "0.3",
            "--config",
            cfg.to_str().unwrap(),
        ],
    );
    assert_eq!(o.status.code(), Some(0), "{}", text(&o));
    let rec = recording(&out);
    // Frame k is latched 30 µs after tick k.
    for f in &rec.sensor {
        assert_eq!(f.plant_time_ns, f.header.seq * 500_000 + 30_000, "{f:?}");
    }
    // Truth k is of the read instant too; between two reads the plant integrated ten
    // substeps, two of them split: at the read instant (30 µs, the plant commits there)
    // and where the command acts (75 µs).
    for w in rec.plant.windows(2).skip(2) {
        let k = w[1].header.seq;
        assert!((w[1].time_s * 1e9 - (k * 500_000 + 30_000) as f64).abs() < 1.0);
        assert_eq!(w[1].substeps - w[0].substeps, 12, "truth {k}");
        assert_eq!(w[1].command_seq, k - 1, "truth {k}");
    }
    // Each period checked against the plant model integrated by hand: from truth k (the
    // state at the read, t_k + 30 µs, the previous command's torque in force) to the
    // grid (20 µs), on to the action at t_k + 75 µs (25 µs), then the new torque: 25 µs,
    // eight whole substeps, and 30 µs to the next read. Bit for bit.
    let sc = rec.scenario.clone().unwrap();
    let m = plant_daemon::model::PlantModel::from_config(&sc.plant);
    let state =
        |p: &msr_shared::wire::PlantTruth| [p.q[0], p.q[1], p.qdot[0], p.qdot[1], p.xm, p.xmdot];
    let mut hand_checked = 0;
    // Only periods where the torque changes test the split.
    for w in rec
        .plant
        .windows(2)
        .skip(5)
        .filter(|w| w[0].tau_applied != w[1].tau_applied)
        .take(200)
    {
        let (old, new) = (w[0].tau_applied, w[1].tau_applied);
        let mut x = state(&w[0]);
        x = m.rk4_step(&x, old, 20e-6);
        x = m.rk4_step(&x, old, 25e-6);
        x = m.rk4_step(&x, new, 25e-6);
        for _ in 0..8 {
            x = m.rk4_step(&x, new, 50e-6);
        }
        x = m.rk4_step(&x, new, 30e-6);
        assert_eq!(x, state(&w[1]), "period {}", w[0].header.seq);
        hand_checked += 1;
    }
    assert!(
        hand_checked >= 100,
        "{hand_checked} periods with a torque change"
    );
    // And it differs from ideal timing, deterministically.
    let ideal = dir.join("ideal");
    let o = run_bench(&ideal, &["--mode", "lockstep", "--duration", "0.3"]);
    assert_eq!(o.status.code(), Some(0));
    let a = recording(&ideal);
    assert!(msr_hil::tools::replay::compare_runs(&a, &rec).is_some());
    let again = dir.join("again");
    let o = run_bench(
        &again,
        &[
            "--mode",
            "lockstep",
            "--duration",
            "0.3",
            "--config",
            cfg.to_str().unwrap(),
        ],
    );
    assert_eq!(o.status.code(), Some(0));
    assert_eq!(
        msr_hil::tools::replay::compare_runs(&rec, &recording(&again)),
        None
    );
}

#[test]
fn lockstep_draws_per_cycle_delays_from_a_measured_latency_json() {
    let _beside = crate::common::beside_others();
    let dir = temp_dir("timing-from");
    // The shape `msr-hil latency` writes (ns), with a wide read-delay tail.
    let lat = dir.join("latency.json");
    let q = |min: u64, p50: u64, p99: u64, p999: u64, max: u64| {
        serde_json::json!({"count": 20000, "min": min, "p50": p50, "p99": p99, "p999": p999,
                           "max": max, "mean": p50 as f64})
    };
    let j = serde_json::json!({"bench": {
        "wake_lateness": q(5_000, 18_000, 40_000, 200_000, 900_000),
        "sample_age": q(0, 500, 990, 999, 1_000),
        "sensor_to_actuation": q(1_500, 2_500, 5_000, 9_000, 60_000),
    }});
    std::fs::write(&lat, serde_json::to_string(&j).unwrap()).unwrap();
    let lat_s = lat.to_str().unwrap();
    let go = |name: &str| {
        let out = dir.join(name);
        let o = run_bench(
            &out,
            &[
                "--mode",
                "lockstep",
                "--duration",
                "0.5",
                "--timing-from",
                lat_s,
            ],
        );
        assert_eq!(o.status.code(), Some(0), "{}", text(&o));
        out
    };
    let a = go("a");
    let rec = recording(&a);
    let delays: Vec<u64> = rec
        .sensor
        .iter()
        .map(|f| f.plant_time_ns - f.header.seq * 500_000)
        .collect();
    assert!(
        delays.iter().all(|&d| (5_000..=499_998).contains(&d)),
        "{delays:?}"
    );
    let distinct: std::collections::HashSet<_> = delays.iter().collect();
    assert!(distinct.len() > 900, "delays are not drawn per cycle");
    let mut sorted = delays.clone();
    sorted.sort_unstable();
    let median = sorted[sorted.len() / 2];
    assert!(
        (12_000..26_000).contains(&median),
        "median read delay {median} ns"
    );
    // The resolved model is in the run's scenario.toml, and the run is reproducible.
    let toml = std::fs::read_to_string(a.join("scenario.toml")).unwrap();
    assert!(toml.contains("[timing.delay_model]"), "{toml}");
    let b = go("b");
    assert_eq!(
        msr_hil::tools::replay::compare_runs(&rec, &recording(&b)),
        None
    );
    // Realtime has its own timing: refused, saying what to do.
    let o = run_bench(
        &dir.join("rt"),
        &[
            "--mode",
            "realtime",
            "--duration",
            "0.5",
            "--timing-from",
            lat_s,
        ],
    );
    assert_eq!(o.status.code(), Some(2));
    assert!(text(&o).contains("--mode lockstep"), "{}", text(&o));
}

#[test]
fn a_stalled_plant_makes_late_reads_that_are_held_and_counted() {
    let _beside = crate::common::beside_others();
    // SIGSTOP of the plant for 40 ms (80 control periods, under the 100-cycle stale
    // rule): the controller's reads run past the plant's last window; each is no new
    // sample, held, flagged and counted, and the run goes on. Judged over the stall as it
    // happened (the bench's fault events: stamped after its SIGSTOP and before its
    // SIGCONT), so how late a loaded box makes either signal changes nothing asserted.
    let (_dir, out, o) = common::run_with(
        "stall-reads",
        "realtime",
        "1.2",
        "[[faults]]\nkind = \"plant-stall\"\nstart = 0.6\nduration_s = 0.04\n",
    );
    let s = common::summary(&out);
    let rec = recording(&out);
    let at = |state: &str| {
        rec.events
            .iter()
            .find(|e| e["source"] == "bench" && e["kind"] == "fault" && e["state"] == state)
            .and_then(|e| e["t_ns"].as_u64())
            .unwrap_or_else(|| panic!("no {state} event of the stall: {}", text(&o)))
    };
    let (stopped, resumed) = (at("active"), at("cleared"));
    let period = 500_000u64;
    assert!(resumed > stopped, "{stopped} {resumed}");
    // The last window published before the stop reaches two periods ahead (its entries,
    // continued to the slack past a wake): a read a period past that has no new window.
    let gap: Vec<_> = rec
        .controller
        .iter()
        .filter(|c| c.read_ns > stopped + 3 * period && c.read_ns < resumed)
        .collect();
    assert!(
        !gap.is_empty(),
        "no read in the stall ({} ms): {}",
        (resumed - stopped) / 1_000_000,
        text(&o)
    );
    let none_new = (read::LATE | read::EARLY | read::OLD_WINDOW | read::HELD) as u32;
    for (i, c) in gap.iter().enumerate() {
        assert!(
            c.read_flags & none_new != 0,
            "a new sample in the stall: {c:?}"
        );
        // Past the window's end the first read gets its last entry (late, not held);
        // every later one is held.
        if i > 0 {
            assert!(c.read_flags as u16 & read::HELD != 0, "not held: {c:?}");
        }
        // No sample newer than the last window's reach: the age grows with the stall.
        assert!(
            c.sample_age_ns >= (c.read_ns - stopped - 3 * period) as i64,
            "sample age {} ns at {} ns into the stall: {c:?}",
            c.sample_age_ns,
            c.read_ns - stopped
        );
    }
    // Every read without a new sample is counted (late or old-window), once: at least
    // the stall's, and at least every held one.
    let t = &s["timing"];
    let counted = t["late_reads"].as_u64().unwrap() + t["old_window_reads"].as_u64().unwrap();
    let flagged = rec
        .controller
        .iter()
        .filter(|c| c.read_flags as u16 & read::HELD != 0)
        .count() as u64;
    assert!(
        counted >= gap.len() as u64 && flagged <= counted,
        "{} reads in the stall, {flagged} held, {counted} counted: {t}",
        gap.len()
    );
    // The run goes on unless the reads were held for the stale rule's 100 cycles in a
    // row (a stall the box made longer than 50 ms): then it is the stale-sensor stop.
    let mut longest = 0;
    let mut run = 0;
    for c in &rec.controller {
        run = if c.read_flags as u16 & read::HELD != 0 {
            run + 1
        } else {
            0
        };
        longest = longest.max(run);
    }
    if longest < 99 {
        assert!(
            s["safe_stop"].is_null(),
            "{longest} held in a row: {}",
            text(&o)
        );
    } else {
        assert_eq!(s["safe_stop"], "stale-sensor", "{longest} held in a row");
    }
    let report = std::fs::read_to_string(out.join("report.md")).unwrap();
    assert!(report.contains("late reads"), "{report}");
    // The plant's own figures include the stall: it woke last before the stop and next
    // after the SIGCONT, so its worst lateness is at least the stall less one wake.
    let stop = rec
        .events
        .iter()
        .find(|e| e["source"] == "plant-daemon" && e["kind"] == "stop")
        .expect("the plant's stop event");
    let late = stop["max_lateness_ns"].as_u64().unwrap();
    assert!(
        late + period >= resumed - stopped,
        "a {} ns stall, worst plant lateness {late} ns: {stop}",
        resumed - stopped
    );
    assert!(stop["overruns"].as_u64().unwrap() >= 1, "{stop}");
}

#[test]
fn record_windows_keeps_every_window_and_each_read_is_its_entry() {
    let _beside = crate::common::beside_others();
    let dir = temp_dir("record-windows");
    let out = dir.join("run");
    let o = run_bench(
        &out,
        &[
            "--mode",
            "realtime",
            "--duration",
            "0.6",
            "--record-windows",
        ],
    );
    let t = text(&o);
    assert!(o.status.code().is_some_and(|c| c <= 1), "{t}");
    assert!(t.contains("register windows in"), "{t}");
    let bytes = std::fs::read(out.join("windows.mcap")).expect("windows.mcap");
    // Decode /msr/sensor_window (CDR, the schema of msr_hil::recording::window_log::SCHEMA).
    let mut windows = std::collections::HashMap::new();
    for m in mcap::MessageStream::new(&bytes).expect("an MCAP file") {
        let m = m.expect("a whole message");
        assert_eq!(m.channel.topic, msr_hil::recording::window_log::TOPIC);
        let b = &m.data[4..];
        let mut pos = 0usize;
        let mut take = |n: usize| {
            pos = pos.div_ceil(n) * n;
            let s = &b[pos..pos + n];
            pos += n;
            s.to_vec()
        };
        let u64v = |v: Vec<u8>| u64::from_le_bytes(v.try_into().unwrap());
        let u32v = |v: Vec<u8>| u32::from_le_bytes(v.try_into().unwrap());
        let seq = u64v(take(8));
        let _stamp = u64v(take(8));
        let start = u64v(take(8));
        let _start_plant = u64v(take(8));
        let step = u64v(take(8));
        let len = u32v(take(4)) as usize;
        let mut r1 = Vec::new();
        assert_eq!(u32v(take(4)) as usize, len);
        for _ in 0..len {
            r1.push(u32v(take(4)));
        }
        let mut r2 = Vec::new();
        assert_eq!(u32v(take(4)) as usize, len);
        for _ in 0..len {
            r2.push(u32v(take(4)));
        }
        let mut lvdt = Vec::new();
        assert_eq!(u32v(take(4)) as usize, len);
        for _ in 0..len {
            lvdt.push(i16::from_le_bytes(take(2).try_into().unwrap()));
        }
        windows.insert(seq, (start, step, r1, r2, lvdt));
    }
    let rec = recording(&out);
    assert!(
        windows.len() as u64 >= rec.sensor.last().unwrap().header.seq,
        "windows missing"
    );
    // Every read the plant recorded is the entry of its instant in the window it read.
    let mut checked = 0;
    for f in rec
        .sensor
        .iter()
        .filter(|f| f.read_flags & read::UNREAD == 0)
    {
        let (start, step, r1, r2, lvdt) = &windows[&f.header.seq];
        let i = ((f.sample_ns - start) / step) as usize;
        assert_eq!([r1[i], r2[i]], f.resolver_counts, "window {}", f.header.seq);
        assert_eq!(lvdt[i], f.lvdt_code);
        checked += 1;
    }
    assert!(checked > 500, "{checked} reads checked");
    // Lockstep has no windows: refused, saying why.
    let o = run_bench(
        &dir.join("ls"),
        &[
            "--mode",
            "lockstep",
            "--duration",
            "0.2",
            "--record-windows",
        ],
    );
    assert_eq!(o.status.code(), Some(2));
    assert!(text(&o).contains("lockstep run has none"), "{}", text(&o));
}

#[test]
fn a_plant_that_wakes_late_at_the_end_still_ends_the_run() {
    let _beside = crate::common::beside_others();
    // The plant stalls across its end (40 ms from 0.98 s of a 1 s run): when it wakes,
    // its last window starts at the end instant, which the controller's reads are past.
    // The end of the run must still reach the controller: it finishes, no safe stop.
    let (_dir, out, o) = common::run_with(
        "late-end",
        "realtime",
        "1.0",
        "[[faults]]\nkind = \"plant-stall\"\nstart = 0.98\nduration_s = 0.04\n",
    );
    let s = common::summary(&out);
    assert_eq!(s["final_status"], "finished", "{}", text(&o));
    assert!(s["safe_stop"].is_null(), "{}", text(&o));
}
