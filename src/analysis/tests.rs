//! Tests of the summary, report and figures against a synthetic run with known answers.

use super::testdata::{self as td, N, synthetic_run, t};
use super::*;
use msr_shared::config::LawKind;
use msr_shared::wire::ControllerStatus;
use std::path::PathBuf;

fn summary() -> Summary {
    Summary::from_run(&synthetic_run(ControllerStatus::AmplifierFault)).unwrap()
}

fn close(a: f64, b: f64, tol: f64) -> bool {
    (a - b).abs() <= tol
}

/// A fresh scratch folder under the system temp dir, removed by the caller.
fn scratch(name: &str) -> PathBuf {
    let d = std::env::temp_dir().join(format!("msr-analysis-{name}-{}", std::process::id()));
    let _ = std::fs::remove_dir_all(&d);
    d
}

#[test]
fn summary_values_match_the_synthetic_run() {
    let s = summary();
    assert_eq!(s.scenario, "synthetic");
    assert_eq!(s.mode, "realtime");
    assert_eq!(s.controller, "adaptive");
    assert_eq!(s.duration_s, t(N - 1));
    assert_eq!(s.planned_duration_s, 5.0);
    assert_eq!(s.control_rate_hz, 2000.0);
    let timed = (N - 5) as f64;
    assert!(close(
        s.achieved_control_rate_hz.unwrap(),
        (timed - 1.0) / t(N - 1),
        1e-9
    ));
    assert_eq!(s.cycles, N, "records plus the 5 dropped cycles");
    assert_eq!(s.first_contact_s, Some(0.75));
    assert_eq!(s.steady_window_start_s, 6143.0 / 2048.0);
    assert_eq!(s.contact_fraction_last_2s, 3073.0 / 4097.0);
    // Peaks over the last 2 s: the spikes, not the larger early one.
    assert!(
        close(s.em_peak_m.unwrap(), td::EM_SPIKE, 1e-15),
        "{:?}",
        s.em_peak_m
    );
    assert!(close(s.er1_peak_m.unwrap(), td::ER1_SPIKE, 1e-15));
    assert!(close(s.er2_peak_m.unwrap(), -td::ER2_SPIKE, 1e-15));
    // RMS is below the peak and above the sinusoid's floor.
    let em_rms = s.em_rms_m.unwrap();
    assert!(em_rms < td::EM_SPIKE && em_rms > 2.0e-6, "{em_rms}");
    assert!(s.em_final_m.unwrap().abs() <= 3.0e-6 + 1e-12);
    assert!(s.er1_final_m.unwrap().abs() <= 4.0e-6 + 1e-12);
    assert_eq!(s.theta_dk_final, td::THETA_DK_FINAL);
    assert_eq!(s.theta_dk_true, 0.005);
    assert_eq!(s.theta_r_final[9], 0.5 * 3.0e5 * (1.0 + t(N - 1) / 5.0));
    assert_eq!(s.theta_r_final[0], 0.5 * 7.5e5);
    assert_eq!(s.theta_r_true, msr_shared::constants::THETA_R_TRUE);
    assert_eq!(s.impact_force_peak_n, td::FORCE_PEAK);
    assert_eq!(s.torque_computed_peak_nm, [td::TAU1_PEAK, 30.25]);
    assert_eq!(s.torque_applied_peak_nm, [60.0, 15.0]);
    assert_eq!(s.amp_torque_peak_nm, [60.0, 15.0]);
    assert!(s.saturated_fraction > 0.1 && s.saturated_fraction < 0.9);
    assert_eq!(s.deadline_misses, (N - 1) / 4000);
    assert_eq!(s.final_status, "amplifier-fault");
    assert_eq!(s.safe_stop.as_deref(), Some("amplifier-fault"));
    // A run that safe-stopped has no steady state of its law.
    assert!(!s.steady_state_valid);
    assert!(
        s.steady_state_note
            .as_deref()
            .is_some_and(|n| n.contains("amplifier-fault")),
        "{:?}",
        s.steady_state_note
    );
    assert!(
        s.brief()
            .contains("steady-state figures below are NOT VALID")
    );
    let finished = Summary::from_run(&synthetic_run(ControllerStatus::Finished)).unwrap();
    assert!(
        finished.steady_state_valid,
        "{:?}",
        finished.steady_state_note
    );
    assert!(!finished.brief().contains("NOT VALID"));
    assert_eq!(s.amp_fault.as_deref(), Some("trip"));
    assert_eq!(s.amp_fault_s, Some(t(td::K_FAULT)));
    assert_eq!(s.dropped_messages, 5 + 2);
    assert_eq!(s.recorded_messages, N + N + (N - 5) + (N - 2) + 1);
    assert_eq!(s.topics["/msr/controller"].gaps, 5);
    assert_eq!(s.topics["/msr/plant"].gaps, 2);
}

#[test]
fn latency_percentiles_are_ordered_and_counted_once_per_command() {
    let l = summary().latency_ns;
    for (name, p) in [
        ("wake", l.wake_lateness),
        ("compute", l.compute),
        ("s2c", l.sensor_to_command),
        ("age", l.sample_age),
        ("transport", l.command_transport),
    ] {
        assert!(
            p.count > 0 && p.p50 <= p.p99 && p.p99 <= p.p999 && p.p999 <= p.max,
            "{name}: {p:?}"
        );
    }
    assert_eq!(l.wake_lateness.count, N - 5);
    assert_eq!(l.wake_lateness.max, td::WAKE_MAX as u64);
    // Uniform over 20.0..29.9 µs: the median is 24.95 µs (histogram error < 0.8 %).
    assert!(close(l.wake_lateness.p50 as f64, 24_950.0, 0.01 * 24_950.0));
    assert_eq!(l.compute.max, 5_490);
    // Plant truths k = 1..N carry commands (k−1)/2: 5120 distinct ones, each counted once.
    assert_eq!(l.sensor_to_command.count, N / 2);
    assert_eq!(l.sensor_to_command.max, td::S2C_MAX);
    assert!(l.sensor_to_command.p50 >= 40_000 && l.sensor_to_command.p50 <= 41_000);
    assert_eq!(l.command_transport.count, N / 2);
    assert_eq!(l.command_transport.p50, 1_500);
    assert_eq!(l.sample_age.max, 1_600);
}

#[test]
fn safe_stop_comes_from_events_when_the_status_is_clean() {
    let mut run = synthetic_run(ControllerStatus::Finished);
    assert_eq!(Summary::from_run(&run).unwrap().safe_stop, None);
    run.events.push(serde_json::json!({
        "source": "controller", "kind": "safe-stop", "reason": "plant-gone", "t_ns": 7
    }));
    let s = Summary::from_run(&run).unwrap();
    assert_eq!(s.final_status, "finished");
    assert_eq!(s.safe_stop.as_deref(), Some("plant-gone"));
}

#[test]
fn missing_scenario_or_data_is_named() {
    let mut run = synthetic_run(ControllerStatus::Finished);
    run.scenario = None;
    let e = Summary::from_run(&run).unwrap_err();
    assert!(matches!(e, AnalysisError::MissingScenario));
    assert!(e.to_string().contains("scenario"));

    let mut run = synthetic_run(ControllerStatus::Finished);
    run.plant.clear();
    let e = Summary::from_run(&run).unwrap_err().to_string();
    assert!(e.contains("plant truth"), "{e}");

    let mut run = synthetic_run(ControllerStatus::Finished);
    run.controller.clear();
    let e = Summary::from_run(&run).unwrap_err().to_string();
    assert!(e.contains("controller telemetry"), "{e}");
}

#[test]
fn summary_json_is_deterministic_and_has_every_key() {
    let a = summary().to_json_pretty().unwrap();
    let b = summary().to_json_pretty().unwrap();
    assert_eq!(a, b);
    let v: serde_json::Value = serde_json::from_str(&a).unwrap();
    for key in super::summary::REQUIRED_KEYS {
        assert!(v.get(key).is_some(), "missing key {key}");
    }
    for lat in ["wake_lateness", "compute", "sensor_to_command"] {
        for p in ["p50", "p99", "p999", "max"] {
            assert!(v["latency_ns"][lat][p].is_u64(), "latency_ns.{lat}.{p}");
        }
    }
    assert_eq!(v["torque_computed_peak_nm"].as_array().unwrap().len(), 2);
    // It reads back.
    let back: Summary = serde_json::from_str(&a).unwrap();
    assert_eq!(back.cycles, N);
    assert_eq!(back.safe_stop.as_deref(), Some("amplifier-fault"));
    assert_eq!(back.latency_ns, summary().latency_ns);
}

#[test]
fn no_contact_gives_null_first_contact() {
    let mut run = synthetic_run(ControllerStatus::Finished);
    for p in &mut run.plant {
        p.contact_force = 0.0;
    }
    let s = Summary::from_run(&run).unwrap();
    assert_eq!(s.first_contact_s, None);
    assert_eq!(s.contact_fraction_last_2s, 0.0);
    let v: serde_json::Value = serde_json::from_str(&s.to_json_pretty().unwrap()).unwrap();
    assert!(v["first_contact_s"].is_null());
}

#[test]
fn report_has_the_paper_values_latency_and_figure_links() {
    let r = report_markdown(&summary());
    for needle in [
        // One unit per row, from its largest value: here the paper's 0.212 mm.
        "| 8.00 µm |",
        "| 212.00 µm |",
        "5.77 µm",
        "2.72 µm",
        "7.00 µm",
        "5.00 µm",
        "| compute |",
        "| sensor to command applied |",
        "amplifier-fault",
        "(figures/fig04_errors.png)",
        "(figures/fig10_12_theta_r.png)",
        "(figures/latency_histogram.png)",
    ] {
        assert!(r.contains(needle), "report lacks {needle:?}:\n{r}");
    }
    assert_eq!(r, report_markdown(&summary()));
    // Every row of a table has as many cells as its header (a bare `|` inside a cell
    // would split it).
    let cells = |line: &str| line.replace("\\|", "").matches('|').count();
    let mut header: Option<usize> = None;
    for line in r.lines() {
        if line.starts_with('|') {
            let n = cells(line);
            match header {
                None => header = Some(n),
                Some(h) => assert_eq!(n, h, "malformed table row: {line}"),
            }
        } else {
            header = None;
        }
    }
    let b = summary().brief();
    for needle in [
        "|er1| 8.00 µm vs paper 212.00 µm",
        "|er2| 7.00 µm vs paper 5.77 µm",
        "|em| 5.00 µm vs paper 2.72 µm",
        "safe stop: amplifier-fault",
        "7 dropped",
    ] {
        assert!(b.contains(needle), "brief lacks {needle:?}:\n{b}");
    }
}

#[test]
fn decimation_keeps_the_envelope_and_bounds_the_size() {
    let n = 200_000;
    let pts: Vec<(f64, f64)> = (0..n)
        .map(|i| {
            let x = i as f64 * 1e-4;
            (x, (x * 37.0).sin() + if i == 123_457 { 5.0 } else { 0.0 })
        })
        .collect();
    let d = figures_decimate(&pts, 0.0, 20.0);
    assert!(d.len() <= 2 * figures::BUCKETS + 2, "{}", d.len());
    assert!(d.len() > figures::BUCKETS);
    assert!(d.windows(2).all(|w| w[0].0 <= w[1].0), "time order");
    let max = d.iter().map(|p| p.1).fold(f64::MIN, f64::max);
    let min = d.iter().map(|p| p.1).fold(f64::MAX, f64::min);
    assert_eq!(max, pts.iter().map(|p| p.1).fold(f64::MIN, f64::max));
    assert_eq!(min, pts.iter().map(|p| p.1).fold(f64::MAX, f64::min));
    // Short series and windows pass through unchanged (filtered to the window).
    assert_eq!(
        figures_decimate(&pts[..100], 0.0, 20.0),
        pts[..100].to_vec()
    );
    assert_eq!(figures_decimate(&pts, 0.99995, 1.00505).len(), 51);
}

fn figures_decimate(p: &[(f64, f64)], x0: f64, x1: f64) -> Vec<(f64, f64)> {
    figures::decimate(p.iter().copied(), x0, x1, figures::BUCKETS)
}

/// Walks the PNG chunks, checking each CRC; returns (width, height, IDAT bytes).
fn check_png(bytes: &[u8]) -> (u32, u32, usize) {
    fn crc32(data: &[u8]) -> u32 {
        let mut c = 0xFFFF_FFFFu32;
        for &b in data {
            c ^= b as u32;
            for _ in 0..8 {
                c = if c & 1 != 0 {
                    0xEDB8_8320 ^ (c >> 1)
                } else {
                    c >> 1
                };
            }
        }
        !c
    }
    let be = |b: &[u8]| u32::from_be_bytes([b[0], b[1], b[2], b[3]]);
    assert_eq!(&bytes[..8], b"\x89PNG\r\n\x1a\n", "PNG signature");
    let (mut i, mut w, mut h, mut idat, mut end) = (8, 0, 0, 0, false);
    while i + 12 <= bytes.len() {
        let len = be(&bytes[i..]) as usize;
        let kind = &bytes[i + 4..i + 8];
        let data = &bytes[i + 8..i + 8 + len];
        let crc = be(&bytes[i + 8 + len..]);
        assert_eq!(crc, crc32(&bytes[i + 4..i + 8 + len]), "CRC of {kind:?}");
        match kind {
            b"IHDR" => {
                w = be(data);
                h = be(&data[4..]);
            }
            b"IDAT" => idat += len,
            b"IEND" => end = true,
            _ => {}
        }
        i += 12 + len;
    }
    assert!(end, "IEND present");
    (w, h, idat)
}

/// Pixels with a clearly coloured (not grey) RGB value: only data lines are coloured;
/// text, axes and grid are grey or black.
fn coloured_pixels(buf: &[u8]) -> usize {
    buf.chunks_exact(3)
        .filter(|p| {
            let mx = p.iter().max().copied().unwrap_or(0) as i32;
            let mn = p.iter().min().copied().unwrap_or(0) as i32;
            mx - mn > 60
        })
        .count()
}

#[test]
fn figures_are_valid_non_blank_pngs() {
    let run = synthetic_run(ControllerStatus::AmplifierFault);
    let s = Summary::from_run(&run).unwrap();
    // MSR_ANALYSIS_FIG_DIR keeps the figures for a look.
    let keep = std::env::var_os("MSR_ANALYSIS_FIG_DIR").map(PathBuf::from);
    let dir = keep.clone().unwrap_or_else(|| scratch("figs"));
    let started = std::time::Instant::now();
    let paths = write_figures(&run, &s, &dir).unwrap();
    eprintln!(
        "{} figures of a {N}-sample run in {:?}",
        paths.len(),
        started.elapsed()
    );
    assert_eq!(paths.len(), FIGURES.len());
    for (p, f) in paths.iter().zip(FIGURES) {
        assert_eq!(p.file_name().unwrap().to_str().unwrap(), f.file);
        let bytes = std::fs::read(p).unwrap();
        let (w, h, idat) = check_png(&bytes);
        assert!(w >= 1200 && h >= 800, "{}: {w}×{h}", f.file);
        // A blank 1200×800 RGB image deflates to well under 10 kB.
        assert!(idat > 20_000, "{}: only {idat} bytes of image data", f.file);
    }
    if keep.is_none() {
        let _ = std::fs::remove_dir_all(&dir);
    }

    for (i, f) in FIGURES.iter().enumerate() {
        let (buf, (w, h)) = figures::render_to_buffer(&run, &s, i).unwrap();
        let total = (w * h) as usize;
        let non_white = buf
            .chunks_exact(3)
            .filter(|p| p.iter().any(|&c| c < 240))
            .count();
        assert!(
            non_white * 100 > total * 2,
            "{}: only {non_white} of {total} pixels drawn",
            f.file
        );
        let coloured = coloured_pixels(&buf);
        assert!(
            coloured > 2_000,
            "{}: only {coloured} coloured (data) pixels",
            f.file
        );
    }
}

#[test]
fn write_outputs_is_reproducible_and_handles_pd_runs() {
    let mut run = synthetic_run(ControllerStatus::Finished);
    // A PD run: the law code says so and the estimates never move.
    for c in &mut run.controller {
        c.law = LawKind::Pd.code();
        c.theta_dk = 0.0025;
        c.theta_r = [0.0; 10];
    }
    let (a, b) = (scratch("out-a"), scratch("out-b"));
    let analysis = Analysis::of_run(&run);
    let oa = write_outputs(&analysis, &a, &mut |_| {}).unwrap();
    let ob = write_outputs(&analysis, &b, &mut |_| {}).unwrap();
    assert!(
        oa.failed.is_empty() && !oa.summary_failed,
        "{:?}",
        oa.failed
    );
    let (sa, sb) = (oa.summary, ob.summary);
    assert_eq!(sa, sb);
    assert_eq!(sa.controller, "pd");
    for f in [SUMMARY_FILE, REPORT_FILE] {
        let (x, y) = (
            std::fs::read(a.join(f)).unwrap(),
            std::fs::read(b.join(f)).unwrap(),
        );
        assert!(!x.is_empty());
        assert_eq!(x, y, "{f} differs between two writes");
    }
    for f in FIGURES {
        assert!(a.join(FIGURES_DIR).join(f.file).is_file(), "{}", f.file);
    }
    let json = std::fs::read_to_string(a.join(SUMMARY_FILE)).unwrap();
    let back: Summary = serde_json::from_str(&json).unwrap();
    assert_eq!(back.controller, "pd");
    let _ = std::fs::remove_dir_all(&a);
    let _ = std::fs::remove_dir_all(&b);
}

#[test]
fn non_finite_values_round_trip_through_json() {
    let mut run = synthetic_run(ControllerStatus::InvalidOutput);
    if let Some(c) = run.controller.last_mut() {
        c.theta_dk = f64::NAN;
        c.theta_r[3] = f64::INFINITY;
        c.tau_computed = [f64::NAN, f64::NAN];
    }
    let s = Summary::from_run(&run).unwrap();
    // Non-finite torques do not count as peaks.
    assert_eq!(s.torque_computed_peak_nm, [td::TAU1_PEAK, 30.25]);
    assert_eq!(s.safe_stop.as_deref(), Some("invalid-output"));
    let json = s.to_json_pretty().unwrap();
    assert!(json.contains("\"theta_dk_final\": null"), "{json}");
    let back: Summary = serde_json::from_str(&json).unwrap();
    assert!(back.theta_dk_final.is_nan());
    assert!(back.theta_r_final[3].is_nan());
    assert_eq!(back.theta_r_final[0], s.theta_r_final[0]);
    // And the figures still draw.
    let dir = scratch("nan");
    assert_eq!(write_figures(&run, &s, &dir).unwrap().len(), FIGURES.len());
    let _ = std::fs::remove_dir_all(&dir);
}

/// One console line, one unit: chosen from the largest value on the line.
#[test]
fn a_line_of_lengths_keeps_one_unit() {
    let mut s = summary();
    s.er1_peak_m = Some(3.165e-3);
    s.er2_peak_m = Some(709.15e-6);
    s.em_peak_m = Some(46.575e-3);
    let b = s.brief();
    let line = b
        .lines()
        .find(|l| l.starts_with("steady state"))
        .expect("steady-state line");
    assert!(!line.contains("µm"), "{line}");
    for needle in [
        "|er1| 3.165 mm vs paper 0.212 mm",
        "|er2| 0.709 mm vs paper 0.00577 mm",
        "|em| 46.575 mm vs paper 0.00272 mm",
    ] {
        assert!(line.contains(needle), "{needle:?} in {line}");
    }
    // Below 1 mm everything is in µm.
    s.er1_peak_m = Some(13.1e-6);
    s.er2_peak_m = Some(22.99e-6);
    s.em_peak_m = Some(13.1e-6);
    let b = s.brief();
    let line = b.lines().find(|l| l.starts_with("steady state")).unwrap();
    assert!(!line.contains("mm"), "{line}");
    assert!(line.contains("|er1| 13.10 µm vs paper 212.00 µm"), "{line}");
    // The report's rows follow the same rule, each on its own.
    s.er1_final_m = Some(-2.5e-3);
    s.er2_final_m = Some(4.0e-6);
    let r = report_markdown(&s);
    let row = r
        .lines()
        .find(|l| l.starts_with("| final em / er1 / er2"))
        .unwrap();
    assert!(!row.contains("µm") && row.contains("-2.500 mm"), "{row}");
}

/// After SIGINT/SIGTERM the controller's last telemetry still says "running"; its stop
/// event says how it ended, and the summary, report and console say that.
#[test]
fn the_controller_stop_event_decides_the_final_status() {
    let mut run = synthetic_run(ControllerStatus::Running);
    let s = Summary::from_run(&run).unwrap();
    assert_eq!(s.final_status, "running");
    assert_eq!(s.safe_stop, None);
    run.events.push(serde_json::json!({
        "source": "controller", "kind": "stop", "status": "interrupted", "safe_stop": true,
        "detail": "interrupted by SIGINT/SIGTERM", "cycles": 100, "overruns": 0, "t_ns": 9
    }));
    let s = Summary::from_run(&run).unwrap();
    assert_eq!(s.final_status, "interrupted");
    assert_eq!(s.safe_stop.as_deref(), Some("interrupted"));
    assert!(
        s.brief().contains("safe stop: interrupted"),
        "{}",
        s.brief()
    );
    let r = report_markdown(&s);
    assert!(
        r.contains("| final controller status | interrupted |"),
        "{r}"
    );
    assert!(r.contains("| safe stop | interrupted |"), "{r}");
    // A normal end: the stop event says finished, no safe stop.
    let mut run = synthetic_run(ControllerStatus::Running);
    run.events.push(serde_json::json!({
        "source": "controller", "kind": "stop", "status": "finished", "safe_stop": false
    }));
    let s = Summary::from_run(&run).unwrap();
    assert_eq!(s.final_status, "finished");
    assert_eq!(s.safe_stop, None);
}

/// Feeds `run` to an analyzer topic by topic in `order` (0 sensor, 1 command, 2
/// controller, 3 plant, 4 events), each topic's messages in their own order.
fn analyse_topic_by_topic(
    run: &crate::recording::run_data::RunData,
    order: [usize; 5],
) -> Analysis {
    use crate::recording::run_data::Message;
    let mut a = Analyzer::new(run.scenario.clone());
    for k in order {
        match k {
            0 => run.sensor.iter().for_each(|m| a.push(Message::Sensor(m))),
            1 => run.command.iter().for_each(|m| a.push(Message::Command(m))),
            2 => run
                .controller
                .iter()
                .for_each(|m| a.push(Message::Controller(m))),
            3 => run.plant.iter().for_each(|m| a.push(Message::Plant(m))),
            _ => run.events.iter().for_each(|m| a.push(Message::Event(m))),
        }
    }
    a.finish()
}

/// Feeds `run` to an analyzer with the topics interleaved at random (seeded), each
/// topic's messages in their own order.
fn analyse_shuffled(run: &crate::recording::run_data::RunData, seed: u64) -> Analysis {
    use crate::recording::run_data::Message;
    let mut a = Analyzer::new(run.scenario.clone());
    let mut i = [0usize; 5];
    let lens = [
        run.sensor.len(),
        run.command.len(),
        run.controller.len(),
        run.plant.len(),
        run.events.len(),
    ];
    let mut x = seed | 1;
    while i != lens {
        // xorshift; runs of up to 64 messages of one topic.
        x ^= x << 13;
        x ^= x >> 7;
        x ^= x << 17;
        let k = (x % 5) as usize;
        for _ in 0..(x >> 58) + 1 {
            if i[k] == lens[k] {
                break;
            }
            match k {
                0 => a.push(Message::Sensor(&run.sensor[i[k]])),
                1 => a.push(Message::Command(&run.command[i[k]])),
                2 => a.push(Message::Controller(&run.controller[i[k]])),
                3 => a.push(Message::Plant(&run.plant[i[k]])),
                _ => a.push(Message::Event(&run.events[i[k]])),
            }
            i[k] += 1;
        }
    }
    a.finish()
}

/// The synthetic run with what the link faults and realtime do to the topics: frames
/// sent twice and out of order, cycles that read a frame again (stale) or a frame sent
/// after the read, plant truths nobody read, and a controller that read frames out of
/// order.
fn disordered_run() -> crate::recording::run_data::RunData {
    let mut run = synthetic_run(ControllerStatus::Finished);
    // Frames 100..200 each sent twice, the copy 2 µs later.
    let mut sensor = Vec::new();
    for f in &run.sensor {
        sensor.push(*f);
        if (100..200).contains(&f.header.seq) {
            let mut g = *f;
            g.header.stamp_ns += 2_000;
            sensor.push(g);
        }
    }
    // Frames 300..340 swapped pairwise, and frame 500 sent after its read.
    for k in (300..340).step_by(2) {
        sensor.swap(k + 100, k + 101);
    }
    run.sensor = sensor;
    if let Some(f) = run.sensor.iter_mut().find(|f| f.header.seq == 500) {
        f.header.stamp_ns += 10_000_000;
    }
    // Cycles 1000..1100 read the frame before (stale, every other one); cycles
    // 2000..2040 read frames in swapped pairs; frames 3000..3050 were never read.
    for c in &mut run.controller {
        let k = c.header.seq;
        if (1000..1100).contains(&k) && k % 2 == 1 {
            c.sensor_seq = k - 1;
        }
        if (2000..2040).contains(&k) {
            c.sensor_seq = if k.is_multiple_of(2) { k + 1 } else { k - 1 };
        }
        if (3000..3050).contains(&k) {
            c.sensor_seq = 3049;
        }
    }
    run
}

#[test]
fn the_analysis_does_not_depend_on_how_the_topics_are_interleaved() {
    for run in [
        synthetic_run(ControllerStatus::AmplifierFault),
        disordered_run(),
    ] {
        let merged = Analysis::of_run(&run);
        let s = Summary::from_analysis(&merged).unwrap();
        for order in [
            [0, 1, 2, 3, 4],
            [4, 3, 2, 1, 0],
            [2, 0, 4, 3, 1],
            [3, 2, 1, 0, 4],
        ] {
            let other = analyse_topic_by_topic(&run, order);
            assert!(merged.same_result(&other), "topic order {order:?}");
            assert_eq!(Summary::from_analysis(&other).unwrap(), s, "{order:?}");
        }
        for seed in [1, 42, 0xdead_beef] {
            let other = analyse_shuffled(&run, seed);
            assert!(merged.same_result(&other), "seed {seed}");
        }
        // Fed topic by topic, the queues hold a whole topic; in log order a few entries.
        let whole = analyse_topic_by_topic(&run, [3, 0, 1, 2, 4]).peak_retained();
        assert!(
            merged.peak_retained() < whole,
            "{} {whole}",
            merged.peak_retained()
        );
    }
}

#[test]
fn out_of_order_frames_and_reads_join_as_over_the_whole_run() {
    // What the joins must give, computed over the whole run at once: er samples for every
    // plant truth whose frame some cycle read; a timed cycle for every record.
    let run = disordered_run();
    let a = Analysis::of_run(&run);
    let read: std::collections::HashSet<u64> =
        run.controller.iter().map(|c| c.sensor_seq).collect();
    let matched_last_2s = run
        .plant
        .iter()
        .filter(|p| read.contains(&p.header.seq))
        .filter(|p| p.time_s >= Summary::from_analysis(&a).unwrap().steady_window_start_s)
        .count();
    assert_eq!(a.er_tail.len(), matched_last_2s);
    let head = run
        .plant
        .iter()
        .filter(|p| read.contains(&p.header.seq) && p.time_s <= run.plant[0].time_s + 2.0)
        .count();
    assert_eq!(a.er_head.len(), head);
    assert_eq!(a.timed.unwrap().count, run.controller.len() as u64);
    // Sensor transport, as over the whole run: once per frame read, at its first reader,
    // from the last copy of the frame sent, if that was sent before the read.
    let mut want = Vec::new();
    let mut seen = std::collections::HashSet::new();
    for c in &run.controller {
        if seen.insert(c.sensor_seq)
            && let Some(f) = run
                .sensor
                .iter()
                .rev()
                .find(|f| f.header.seq == c.sensor_seq)
            && f.header.stamp_ns != 0
            && f.header.stamp_ns <= c.read_ns
        {
            want.push(c.read_ns - f.header.stamp_ns);
        }
    }
    let l = &a.latencies;
    assert_eq!(l.sensor_transport.count(), want.len() as u64);
    let p = l.sensor_transport.percentiles();
    // The duplicated frames' later copies (2 µs later) are the ones that count.
    assert_eq!(*want.iter().min().unwrap(), 18_000);
    assert!(p.min >= 17_800 && p.min <= 18_000, "{p:?}");
    assert!(
        want.len() < run.controller.len() - 40,
        "frames read early are left out"
    );
}

/// A lockstep-like run of `cycles` cycles at 2 kHz, generated message by message (never
/// held), with stale reads, unread windows and duplicated frames now and then; fed to an
/// analyzer in log order.
fn analyse_generated(cycles: u64) -> Analysis {
    use crate::recording::run_data::Message;
    use msr_shared::wire::{Command, ControllerTelemetry, Header, PlantTruth, SensorFrame};
    let sc = td::scenario();
    let mut a = Analyzer::new(Some(sc));
    for k in 0..cycles {
        let t = k as f64 * 5e-4;
        let header = Header {
            seq: k,
            stamp_ns: 1_000_000 + k * 500_000,
        };
        let f = SensorFrame {
            header,
            plant_time_ns: k * 500_000,
            ..SensorFrame::default()
        };
        a.push(Message::Sensor(&f));
        if k % 1000 == 7 {
            a.push(Message::Sensor(&f));
        }
        a.push(Message::Plant(&PlantTruth {
            header,
            time_s: t,
            xm: 0.01 * (t * 0.37).sin(),
            xr: [0.2, (t * 1.3).cos()],
            contact_force: (t * 5.0).sin().max(0.0),
            command_seq: k.saturating_sub(1),
            command_applied_ns: header.stamp_ns,
            ..PlantTruth::default()
        }));
        // Every 500th window is not read; every 300th cycle reads the frame before.
        if k % 500 == 499 {
            continue;
        }
        let sensor_seq = if k % 300 == 299 { k - 1 } else { k };
        let h = Header {
            seq: k,
            stamp_ns: header.stamp_ns + 20_000,
        };
        a.push(Message::Command(&Command {
            header: h,
            sensor_seq,
            ..Command::default()
        }));
        a.push(Message::Controller(&ControllerTelemetry {
            header: h,
            sensor_seq,
            read_ns: header.stamp_ns + 10_000,
            xrd1: 0.2 + 1e-4 * t.sin(),
            theta_dk: t,
            tau_computed: [t.sin(), t.cos()],
            ..ControllerTelemetry::default()
        }));
    }
    a.finish()
}

#[test]
fn the_analysis_holds_bounded_state_whatever_the_run_length() {
    // 20 s and 500 s of plant time at 2 kHz: 40 000 and 1 000 000 cycles.
    let short = analyse_generated(40_000);
    let long = analyse_generated(1_000_000);
    assert_eq!(long.topics()["/msr/plant"].messages, 1_000_000);
    let (s, l) = (short.peak_retained(), long.peak_retained());
    // Past the first 2 s everything held is a ring of 2 s, an envelope of at most 2048
    // buckets, or a join queue of the window: the same for 20 s as for 500 s.
    // (An envelope holds between half and all of its buckets, so allow for that.)
    assert!(l <= 2 * s, "short {s}, long {l}");
    assert!(l < 150_000, "{l} samples held for a million cycles");
    // And the long run's figures still span it, at the envelope's resolution.
    let pts = long.envelopes.em.points();
    assert!(
        pts.len() >= super::stream::ENVELOPE_BUCKETS,
        "{}",
        pts.len()
    );
    assert!(pts.last().unwrap().0 > 499.0 && pts[0].0 < 1.0);
    let sum = Summary::from_analysis(&long).unwrap();
    assert_eq!(sum.duration_s, 999_999.0 * 5e-4);
    // Every 500th cycle was not run (a gap), the last one included.
    assert_eq!(sum.cycles, 1_000_000 - 1);
}

#[test]
fn drawable_ranges_are_finite_and_wide() {
    use figures::drawable;
    assert_eq!(drawable((0.0, 2.0)), (0.0, 2.0));
    for r in [
        (f64::NAN, 1.0),
        (0.0, f64::INFINITY),
        (f64::NEG_INFINITY, f64::INFINITY),
        (-f64::MAX, f64::MAX),
        (f64::INFINITY, f64::INFINITY),
        (3.0, 3.0),
        (1e300, 1e300),
        (5.0, 1.0),
    ] {
        let (lo, hi) = drawable(r);
        assert!(
            lo.is_finite() && hi.is_finite() && (hi - lo).is_finite() && hi > lo,
            "{r:?} -> {lo}, {hi}"
        );
    }
    let (lo, hi) = drawable((3.0, 3.0));
    assert!(lo < 3.0 && hi > 3.0);
}

/// The synthetic run with NaN and infinite values: plant time in some truths, numbers in
/// others, controller estimates. Everything non-finite is named, every figure draws.
#[test]
fn non_finite_values_are_named_and_every_figure_draws() {
    let mut run = synthetic_run(ControllerStatus::Finished);
    for p in run.plant.iter_mut().skip(100).take(10) {
        p.time_s = f64::INFINITY;
    }
    for p in run.plant.iter_mut().skip(3000).take(5) {
        p.xm = f64::NAN;
        p.contact_force = f64::INFINITY;
    }
    for c in run.controller.iter_mut().skip(4000).take(3) {
        c.theta_dk = f64::NEG_INFINITY;
        c.tau_computed = [f64::INFINITY, f64::NAN];
    }
    let s = Summary::from_run(&run).unwrap();
    let named: Vec<(&str, u64)> = s
        .non_finite
        .iter()
        .map(|f| (f.field.as_str(), f.messages))
        .collect();
    assert_eq!(
        named,
        [
            ("/msr/controller.theta_dk", 3),
            ("/msr/controller.tau_computed[0]", 3),
            ("/msr/controller.tau_computed[1]", 3),
            ("/msr/plant.time_s", 10),
            ("/msr/plant.xm", 5),
            ("/msr/plant.contact_force", 5),
        ]
    );
    // The timed figures skip what has no time; peaks skip what is not finite.
    assert_eq!(s.duration_s, t(N - 1));
    assert!(s.impact_force_peak_n.is_finite());
    assert!(s.torque_computed_peak_nm.iter().all(|v| v.is_finite()));
    let md = report_markdown(&s);
    assert!(md.contains("## Values that were not finite"), "{md}");
    assert!(md.contains("| `/msr/plant.time_s` | 10 | inf |"), "{md}");
    for i in 0..FIGURES.len() {
        figures::render_to_buffer(&run, &s, i).unwrap();
    }
    // A clean run's summary has no such key.
    let clean = Summary::from_run(&synthetic_run(ControllerStatus::Finished)).unwrap();
    assert!(clean.non_finite.is_empty());
    assert!(!clean.to_json_pretty().unwrap().contains("non_finite"));
}

/// Every plant time non-finite: a clear error, not a summary of nothing.
#[test]
fn a_run_without_a_finite_plant_time_is_refused_by_name() {
    for v in [f64::NAN, f64::INFINITY, f64::NEG_INFINITY] {
        let mut run = synthetic_run(ControllerStatus::Finished);
        for p in &mut run.plant {
            p.time_s = v;
        }
        let e = Summary::from_run(&run).unwrap_err().to_string();
        assert!(
            e.contains("/msr/plant.time_s is not finite")
                && e.contains(&format!("all {}", run.plant.len())),
            "{e}"
        );
    }
}

/// A summary of a healthy-looking steady contact: the synthetic run's, finished, in
/// contact throughout, with the errors, halves and Yd·θ̂dk given.
fn steady(er1: f64, er2: f64, em: f64, halves: [[f64; 2]; 3]) -> Summary {
    let mut s = Summary::from_run(&synthetic_run(ControllerStatus::Finished)).unwrap();
    s.contact_fraction_last_2s = 1.0;
    s.er1_peak_m = Some(er1);
    s.er2_peak_m = Some(er2);
    s.em_peak_m = Some(em);
    s.steady_halves_m = summary::SteadyHalves {
        er1: Some(halves[0]),
        er2: Some(halves[1]),
        em: Some(halves[2]),
    };
    s.yd_theta_dk_final_m = Some(0.149e-3);
    s
}

/// The comparison with the paper follows the numbers: each error's ratio to the paper's
/// value and whether it still shrinks decide what agrees, what differs as the model
/// explains and what differs unexplained; each line links the section that explains it.
#[test]
fn the_comparison_with_the_paper_is_derived_from_the_numbers() {
    use paper::{Comparison, Outcome, WHY_ER1_VANISHES, WHY_ER2_SLOW};
    let of = |s: &Summary| match Comparison::of(s) {
        Comparison::Errors(e) => e,
        other => panic!("not compared: {other:?}"),
    };
    // The paper run's shape: er1 far below the paper's, er2 3.5× and settled, em 4× and
    // shrinking.
    let s = steady(
        11.7e-6,
        20.4e-6,
        11.1e-6,
        [[4e-6, 4e-6], [17e-6, 17.2e-6], [5e-6, 3.8e-6]],
    );
    let e = of(&s);
    assert_eq!(
        e.iter().map(|e| (e.name, e.outcome)).collect::<Vec<_>>(),
        [
            ("er1", Outcome::DiffersAsExplained),
            ("er2", Outcome::DiffersAsExplained),
            ("em", Outcome::DiffersAsExplained),
        ]
    );
    assert!(
        e[0].why.contains("18× smaller") && e[0].why.contains("0.149 mm"),
        "{}",
        e[0].why
    );
    assert_eq!(e[0].section, Some(WHY_ER1_VANISHES));
    assert!(
        e[1].why.contains("3.5× the paper's") && e[1].why.contains("settled (mean |er2| +1 %"),
        "{}",
        e[1].why
    );
    assert_eq!(e[1].section, Some(WHY_ER2_SLOW));
    assert!(
        e[2].why.contains("still shrinking (mean |em| -24 %"),
        "{}",
        e[2].why
    );
    // The console says it beside the comparison, with the link; report.md as a list.
    let b = s.brief();
    let line = b
        .lines()
        .position(|l| l.starts_with("steady state"))
        .unwrap();
    let next: Vec<&str> = b.lines().skip(line + 1).take(3).collect();
    assert!(
        next[0].starts_with("  |er1| differs, as the model explains: "),
        "{b}"
    );
    assert!(
        next[1].contains("(see docs/model.md §5, \"why er2 converges slowly\")"),
        "{b}"
    );
    let md = report_markdown(&s);
    assert!(
        md.contains(&format!(
            "See [docs/model.md §5: why er2 converges slowly]({}).",
            WHY_ER2_SLOW.link()
        )),
        "{md}"
    );

    // Within a factor of 3: agrees, no reason needed.
    let e = of(&steady(
        100e-6,
        6e-6,
        2.0e-6,
        [[1e-6, 1e-6], [5e-6, 5e-6], [1e-6, 1e-6]],
    ));
    assert_eq!(e[1].outcome, Outcome::Agrees);
    assert!(
        e[1].why
            .starts_with("1.04× the paper's, within a factor of 3"),
        "{}",
        e[1].why
    );
    assert_eq!(e[2].outcome, Outcome::Agrees);
    assert_eq!(e[0].outcome, Outcome::Agrees, "{}", e[0].why);
    // Larger and not explained: er1 above the paper's, er2 and em growing.
    let e = of(&steady(
        1e-3,
        50e-6,
        50e-6,
        [[1e-6, 1e-6], [10e-6, 20e-6], [10e-6, 20e-6]],
    ));
    assert!(e.iter().all(|e| e.outcome == Outcome::Differs), "{e:?}");
    assert!(e[1].why.contains("GROWING"), "{}", e[1].why);

    // No steady state of the paper's kind: said instead of a comparison.
    let mut s = steady(1e-6, 1e-6, 1e-6, [[1.0, 1.0]; 3]);
    s.contact_fraction_last_2s = 0.33;
    assert!(
        matches!(Comparison::of(&s), Comparison::NotComparable(w) if w.contains("in contact 33 %"))
    );
    s.contact_fraction_last_2s = 1.0;
    s.controller = "pd".into();
    assert!(matches!(Comparison::of(&s), Comparison::NotComparable(w) if w.contains("law is pd")));
    let stopped = summary();
    let c = Comparison::of(&stopped);
    assert!(
        matches!(&c, Comparison::NotComparable(w) if w.contains("safe stop (amplifier-fault)")),
        "{c:?}"
    );
    assert!(
        stopped
            .brief()
            .contains("  not compared with the paper: no steady state")
    );
}

/// Every link of the comparison points to a heading of the model's documentation that
/// exists and carries the section number the text names.
#[test]
fn the_comparison_links_existing_sections_of_the_model_documentation() {
    use paper::{CONTACT_DAMPING, MODEL_DOC, WHY_ER1_VANISHES, WHY_ER2_SLOW};
    let path = std::path::Path::new(env!("CARGO_MANIFEST_DIR")).join(MODEL_DOC);
    let doc = std::fs::read_to_string(&path).unwrap_or_else(|e| {
        panic!(
            "{}: {e} (the model's documentation moved: update paper::MODEL_DOC)",
            path.display()
        )
    });
    // GitHub's and mdBook's anchor of a heading: lower case, spaces to '-', other
    // punctuation dropped.
    let anchors: Vec<(String, String)> = doc
        .lines()
        .filter(|l| l.starts_with('#'))
        .map(|l| {
            let title = l.trim_start_matches('#').trim().to_string();
            let anchor = title
                .to_lowercase()
                .chars()
                .filter_map(|c| match c {
                    ' ' => Some('-'),
                    c if c.is_alphanumeric() || c == '-' || c == '_' => Some(c),
                    _ => None,
                })
                .collect();
            (title, anchor)
        })
        .collect();
    for s in [WHY_ER2_SLOW, WHY_ER1_VANISHES, CONTACT_DAMPING] {
        let (title, _) = anchors
            .iter()
            .find(|(_, a)| a == s.anchor)
            .unwrap_or_else(|| panic!("{} has no heading #{}", MODEL_DOC, s.anchor));
        let number = s.number.trim_start_matches('§');
        let number = number.split(',').next().unwrap();
        assert!(
            title.starts_with(&format!("{number}.")),
            "{title} vs {}",
            s.number
        );
        assert!(s.link().starts_with(MODEL_DOC));
    }
    assert!(doc.contains("**Why er2 converges slowly.**"));
    assert!(doc.contains("11. The paper attributes its steady |er1| = 0.212 mm"));
}

/// A realtime run whose timing did not hold says so, with each count; a lockstep run or
/// a clean realtime run does not.
#[test]
fn a_degraded_realtime_run_is_named_with_every_reason() {
    use degraded::Degraded;
    let mut s = Summary::from_run(&synthetic_run(ControllerStatus::Finished)).unwrap();
    s.planned_duration_s = 10.0;
    s.cycles = 19_000;
    s.deadline_misses = 112;
    s.timing.old_window_reads = 30;
    s.timing.late_reads = 2;
    s.timing.late_commands = Some(1);
    s.latency_ns.wake_lateness.max = 19_500_000;
    s.latency_ns.period_jitter.max = 1_000;
    let d = Degraded::of(&s).expect("degraded");
    let t = d.text();
    for needle in [
        "1000 of 20000 planned cycles did not run",
        "112 deadlines missed",
        "32 reads gave no new sample (2 late, 30 old-window",
        "1 command acted late",
        "the loop stalled for up to 19.5 ms (39 periods",
        "run them in lockstep (`msr-hil run --mode lockstep",
    ] {
        assert!(t.contains(needle), "{needle:?} in {t}");
    }
    assert!(report_markdown(&s).contains(&format!("## Degraded timing\n\n**Warning:** {t}.")));
    // A run that stopped early lacks its cycles for that reason: not counted again.
    s.safe_stop = Some("stale-sensor".into());
    assert!(!Degraded::of(&s).unwrap().text().contains("did not run"));
    // Clean: nothing.
    let mut clean = s.clone();
    clean.safe_stop = None;
    clean.cycles = 19_999;
    clean.deadline_misses = 0;
    clean.timing = summary::TimingCounts::default();
    clean.latency_ns.wake_lateness.max = 400_000;
    assert_eq!(Degraded::of(&clean), None);
    assert!(!report_markdown(&clean).contains("Degraded"));
    clean.mode = "lockstep".into();
    clean.deadline_misses = 5;
    assert_eq!(
        Degraded::of(&clean),
        None,
        "lockstep has no real-time timing"
    );
}

/// An overridden run's report and console say so, by what and with which changes; the
/// summary keeps the record.
#[test]
fn an_overridden_run_says_so_in_report_console_and_summary() {
    let mut run = synthetic_run(ControllerStatus::Finished);
    let sc = run
        .scenario
        .as_ref()
        .unwrap()
        .overridden_by(
            "[controller.gains]\nk2 = 0.5\n",
            std::path::Path::new("k2.toml"),
        )
        .unwrap();
    run.scenario = Some(sc);
    let s = Summary::from_run(&run).unwrap();
    assert_eq!(s.scenario, "synthetic+k2");
    let over = s.overridden.as_ref().expect("recorded");
    assert_eq!(over.changes, ["controller.gains.k2 = 0.5"]);
    let md = report_markdown(&s);
    assert!(md.starts_with("# Run report: `synthetic+k2`"), "{md}");
    assert!(
        md.contains(
            "**Overridden:** this is not the `synthetic` scenario as defined: synthetic \
             overridden by k2.toml: controller.gains.k2 = 0.5."
        ),
        "{md}"
    );
    let b = s.brief();
    assert!(
        b.lines().nth(1)
            == Some("overridden: synthetic overridden by k2.toml: controller.gains.k2 = 0.5"),
        "{b}"
    );
    let json = s.to_json_pretty().unwrap();
    let back: Summary = serde_json::from_str(&json).unwrap();
    assert_eq!(back.overridden, s.overridden);
    // Not overridden: no such line, no such key.
    let plain = summary();
    assert!(!report_markdown(&plain).contains("Overridden"));
    assert!(!plain.to_json_pretty().unwrap().contains("overridden"));
}

#[test]
fn rt_of_finds_a_start_events_rt_object_or_an_rt_event_and_agrees_with_the_analysis() {
    use serde_json::json;
    let events = vec![
        json!({"source": "plant-daemon", "kind": "start", "rt": {"fifo_priority": 70}}),
        json!({"source": "controller", "kind": "start", "law": "adaptive"}),
        json!({"source": "controller", "kind": "rt", "cpu": 1, "fifo_priority": 80}),
        json!({"source": "controller", "kind": "rt", "cpu": 2, "fifo_priority": 1}),
    ];
    assert_eq!(stream::rt_of(&events, "plant-daemon")["fifo_priority"], 70);
    // The first report counts; a start event without an rt object is none.
    assert_eq!(stream::rt_of(&events, "controller")["cpu"], 1);
    assert!(stream::rt_of(&events[..2], "controller").is_null());
    assert!(stream::rt_of(&events, "bench").is_null());
    let run = crate::recording::run_data::RunData {
        events: events.clone(),
        ..Default::default()
    };
    let a = Analysis::of_run(&run);
    for source in ["plant-daemon", "controller", "bench"] {
        assert_eq!(
            a.rt_report(source),
            stream::rt_of(&events, source),
            "{source}"
        );
    }
}
