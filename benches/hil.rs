//! Benchmarks (divan): `cargo build --release --workspace && cargo bench --bench hil`.
//!
//! * `law_step`: one step of the adaptive law on measurements taken in contact from a
//!   closed-loop run of the pure model (real time per step: the control period, 500 µs);
//! * `adaptive_law_step`: the adaptive law's own step (compute and update) on the same
//!   measurement, and `measurement_update`: one sensor frame decoded (resolvers, LVDT,
//!   filtered rates) into the law's measurement;
//! * `plant_substep`: one RK4 substep of the plant model in contact (real time: 50 µs);
//! * `register_window`: the realtime plant's look-ahead for one command at 2, 5 and
//!   10 kHz: a copy of the plant in contact begun ahead and the registers of the 1 µs
//!   read instants the controller's next read can reach (about 140, 105 and 90 of 1000,
//!   400 and 200 entries, with the plant's wakes at every phase against the read); one
//!   window is prepared per control period;
//!   `register_window_whole`: every entry (when the plant has no forecast of the read);
//! * `read_truth`: the truth the plant records at a read, from the look-ahead, and
//!   `read_truth_committed` integrated from the committed instant;
//! * `mcap_write` and `mcap_read`: a run.mcap of 20 000 cycles (80 000 messages, the
//!   default writer options: zstd chunks) written and read back, in messages per second;
//!   the frames carry a closed loop's resolver and LVDT codes and torques, the rest of
//!   each message is zero (so these compress better than a real run's);
//! * `lockstep_processes`: the real plant-daemon and controller binaries in lockstep over
//!   iceoryx2, without the recorder, for 1 s and 10 s of plant time (2 001 and 20 001
//!   cycles); the difference of the two divided by 18 000 is one full cycle through both
//!   processes without start-up;
//! * `lockstep_experiment_10s`: `msr-hil run --mode lockstep --no-rt --quiet` of the
//!   paper's 10 s experiment end to end (recorder, run.mcap, summary, report, figures);
//!   each run's `timings.json` says where its time went.
//!
//! The process benchmarks need the release binaries next to the bench executable
//! (`cargo build --release --workspace`); without them they say so and measure nothing.

use controller::law::{ControlLaw, Measurement};
use msr_shared::Scenario;
use plant_daemon::model::{PlantModel, State};
use std::path::PathBuf;
use std::process::{Command, Stdio};

fn main() {
    divan::main();
}

/// A closed loop of the pure law and model (docs/model.md §3 scheme, no sensors), run for
/// `t_s` of plant time; returns the law, the model, the state and its measurement.
fn closed_loop(t_s: f64) -> (ControlLaw, PlantModel, State, Measurement) {
    let sc = Scenario::resolve("paper").expect("paper scenario");
    let period = sc.timing.control_period_s;
    let h = sc.timing.substep_s;
    let n = sc.timing.substeps_per_period();
    let model = PlantModel::from_config(&sc.plant);
    let mut law = ControlLaw::new(&sc.controller, period);
    let mut s = model.initial_state().expect("initial state");
    let mut prev = s;
    let mut m = Measurement::default();
    for _ in 0..(t_s / period).round() as u64 {
        m = Measurement {
            q: [s[0], s[1]],
            qdot: [(s[0] - prev[0]) / period, (s[1] - prev[1]) / period],
            xm: s[4],
            xmdot: (s[4] - prev[4]) / period,
        };
        let out = law.step(&m);
        let lim = sc.devices.torque_limit_nm;
        let tau = [
            out.tau[0].clamp(-lim[0], lim[0]),
            out.tau[1].clamp(-lim[1], lim[1]),
        ];
        prev = s;
        for _ in 0..n {
            s = model.rk4_step(&s, tau, h);
        }
    }
    (law, model, s, m)
}

#[divan::bench]
fn law_step(bencher: divan::Bencher) {
    let (law, model, s, m) = closed_loop(1.0);
    assert!(
        model.contact_force(&s) > 0.0,
        "the bench state must be in contact"
    );
    bencher
        .with_inputs(|| law.clone())
        .bench_local_refs(|law| law.step(divan::black_box(&m)));
}

#[divan::bench]
fn adaptive_law_step(bencher: divan::Bencher) {
    let (_, model, s, m) = closed_loop(1.0);
    assert!(
        model.contact_force(&s) > 0.0,
        "the bench state must be in contact"
    );
    let sc = Scenario::resolve("paper").expect("paper scenario");
    let law = controller::law::AdaptiveLaw::new(&sc.controller, sc.timing.control_period_s);
    bencher
        .with_inputs(|| law.clone())
        .bench_local_refs(|law| law.step(divan::black_box(&m)).tau);
}

#[divan::bench]
fn measurement_update(bencher: divan::Bencher) {
    use msr_shared::encoding::{angle_to_counts, position_to_lvdt};
    let (_, _, s, _) = closed_loop(1.0);
    let sc = Scenario::resolve("paper").expect("paper scenario");
    let frame = msr_shared::wire::SensorFrame {
        resolver_counts: [angle_to_counts(s[0]), angle_to_counts(s[1])],
        lvdt_code: position_to_lvdt(s[4]),
        ..Default::default()
    };
    let mut path = controller::measurement::MeasurementPath::new(
        &sc.controller.safety,
        sc.timing.control_period_s,
    );
    path.update(&frame).expect("a valid frame");
    bencher.bench_local(|| path.update(divan::black_box(&frame)).map(|m| m.qdot));
}

#[divan::bench]
fn plant_substep(bencher: divan::Bencher) {
    let (law, model, s, m) = closed_loop(1.0);
    let mut law = law;
    let tau = law.step(&m).tau;
    let h = Scenario::resolve("paper")
        .map(|sc| sc.timing.substep_s)
        .unwrap_or(50e-6);
    bencher.bench(|| model.rk4_step(divan::black_box(&s), divan::black_box(tau), h));
}

/// The paper's plant in contact (its saturated push for 0.5 s) at control rate `rate_hz`,
/// a look-ahead for it, and the window geometry.
fn plant_in_contact(
    rate_hz: u32,
) -> (
    plant_daemon::plant::Plant,
    plant_daemon::plant::LookAhead,
    u64,
    usize,
    u64,
) {
    use msr_shared::wire::{Command, Header};
    let mut sc = Scenario::resolve("paper").expect("paper scenario");
    sc.timing.control_period_s = 1.0 / f64::from(rate_hz);
    let period_ns = msr_shared::clock::secs_to_ns(sc.timing.control_period_s);
    let (step, len) = msr_shared::wire::window_geometry(period_ns);
    let mut plant = plant_daemon::plant::Plant::new(&sc).expect("plant");
    let push = Command {
        header: Header::default(),
        torque: [60.0, -15.0],
        enable: 1,
        ..Command::default()
    };
    plant.receive(&push, 0);
    plant.advance_to(500_000_000 + 17_300);
    let la = plant.new_look_ahead();
    (plant, la, step, len as usize, period_ns)
}

/// What the realtime plant does per command at 2, 5 and 10 kHz: a new sample, the
/// look-ahead begun 40 µs ahead (the truth at its start, entry 0), and the entries the
/// controller's next read can reach, the read forecast 0.8 periods into the window (where
/// it falls at 2 kHz on a quiet box) and the plant waking every quarter period, its next
/// wake 1/8 to 8/8 of that after the window's start in turn (the phase of the plant's
/// wakes against the controller's reads is arbitrary).
#[divan::bench(args = [2_000, 5_000, 10_000])]
fn register_window(bencher: divan::Bencher, rate_hz: u32) {
    use msr_shared::wire::{RegisterEntry, WINDOW_ENTRIES};
    let (mut plant, mut la, step, len, period_ns) = plant_in_contact(rate_hz);
    let mut out = vec![RegisterEntry::default(); WINDOW_ENTRIES];
    let wake = period_ns / 4;
    let mut phase = 0u64;
    bencher.bench_local(|| {
        phase = phase % 8 + 1;
        plant.begin_sample();
        let start = plant.time_ns() + 40_000;
        let (t, first) = plant.look_ahead(&mut la, start, step, len, 0, 0);
        let (lo, hi) = plant_daemon::realtime::band(
            start + period_ns * 4 / 5,
            start,
            start + wake * phase / 8,
            wake,
            step,
            len,
        );
        plant.fill_ahead(&mut la, lo, hi, &mut out, lo);
        divan::black_box((t.q, first, out[hi - lo - 1]));
    });
}

/// Every entry of the window (no forecast to go by: the first windows, a link fault on
/// the windows, a controller that is not periodic).
#[divan::bench(args = [2_000, 5_000, 10_000])]
fn register_window_whole(bencher: divan::Bencher, rate_hz: u32) {
    use msr_shared::wire::{RegisterEntry, WINDOW_ENTRIES};
    let (mut plant, mut la, step, len, _) = plant_in_contact(rate_hz);
    let mut out = vec![RegisterEntry::default(); WINDOW_ENTRIES];
    bencher.bench_local(|| {
        plant.begin_sample();
        let start = plant.time_ns() + 40_000;
        let (t, first) = plant.look_ahead(&mut la, start, step, len, 0, 0);
        out[0] = first;
        plant.fill_ahead(&mut la, 1, len, &mut out, 0);
        divan::black_box((t.q, out[len - 1]));
    });
}

/// The truth the plant records for a read 0.8 periods into the window at 2 kHz: from the
/// look-ahead's piece that holds the read, and (`_committed`) integrated from the
/// committed instant, as when the look-ahead no longer holds.
#[divan::bench]
fn read_truth(bencher: divan::Bencher) {
    let (mut plant, mut la, step, len, period_ns) = plant_in_contact(2_000);
    let mut out = vec![msr_shared::wire::RegisterEntry::default(); len];
    let start = plant.time_ns() + 40_000;
    plant.look_ahead(&mut la, start, step, len, 0, 0);
    plant.fill_ahead(&mut la, 1, len, &mut out, 0);
    let read = start + period_ns * 4 / 5 + 317;
    bencher.bench_local(|| divan::black_box(plant.truth_ahead(&la, read, 0).q));
}

/// See [`read_truth`].
#[divan::bench]
fn read_truth_committed(bencher: divan::Bencher) {
    let (mut plant, _, _, _, period_ns) = plant_in_contact(2_000);
    let read = plant.time_ns() + 40_000 + period_ns * 4 / 5 + 317;
    bencher.bench_local(|| divan::black_box(plant.truth_at(read, 0).q));
}

/// Cycles of the recording the MCAP benchmarks write and read.
const MCAP_CYCLES: usize = 20_000;

/// A run of [`MCAP_CYCLES`] cycles, one frame of each recorded stream per cycle: the
/// paper's closed loop (the pure law and model) sampled into the sensor frames and
/// commands, the other fields zero.
fn mcap_sample_run() -> msr_hil::run_data::RunData {
    use msr_shared::encoding::{angle_to_counts, position_to_lvdt};
    use msr_shared::wire::{Command, ControllerTelemetry, Header, PlantTruth, SensorFrame};
    let sc = Scenario::resolve("paper").expect("paper scenario");
    let period = sc.timing.control_period_s;
    let model = PlantModel::from_config(&sc.plant);
    let mut law = ControlLaw::new(&sc.controller, period);
    let mut s = model.initial_state().expect("initial state");
    let mut run = msr_hil::run_data::RunData::default();
    for i in 0..MCAP_CYCLES {
        let header = Header {
            seq: i as u64,
            stamp_ns: 1_000_000_000 + i as u64 * 500_000,
        };
        let m = Measurement {
            q: [s[0], s[1]],
            xm: s[4],
            ..Measurement::default()
        };
        let lim = sc.devices.torque_limit_nm;
        let out = law.step(&m).tau;
        let tau = [out[0].clamp(-lim[0], lim[0]), out[1].clamp(-lim[1], lim[1])];
        for _ in 0..sc.timing.substeps_per_period() {
            s = model.rk4_step(&s, tau, sc.timing.substep_s);
        }
        run.sensor.push(SensorFrame {
            header,
            resolver_counts: [angle_to_counts(s[0]), angle_to_counts(s[1])],
            lvdt_code: position_to_lvdt(s[4]),
            ..SensorFrame::default()
        });
        run.command.push(Command {
            header,
            torque: tau,
            enable: 1,
            ..Command::default()
        });
        run.controller.push(ControllerTelemetry {
            header,
            ..ControllerTelemetry::default()
        });
        run.plant.push(PlantTruth {
            header,
            ..PlantTruth::default()
        });
    }
    run
}

/// Writes `run` to `path` as the recorder does (scenario, run metadata, the four streams
/// interleaved cycle by cycle).
fn mcap_write_run(path: &std::path::Path, run: &msr_hil::run_data::RunData) {
    use msr_hil::mcap_io::{RUN_METADATA, RunWriter};
    let mut w = RunWriter::create(path).expect("create run.mcap");
    w.write_scenario(&Scenario::resolve("paper").expect("paper scenario"))
        .expect("scenario");
    let meta = [("mode", "lockstep"), ("instance", "bench")]
        .into_iter()
        .map(|(k, v)| (k.to_string(), v.to_string()))
        .collect();
    w.write_metadata(RUN_METADATA, &meta).expect("metadata");
    for i in 0..run.sensor.len() {
        w.write(&run.sensor[i]).expect("sensor");
        w.write(&run.command[i]).expect("command");
        w.write(&run.controller[i]).expect("telemetry");
        w.write(&run.plant[i]).expect("plant");
    }
    w.finish().expect("finish");
}

/// A folder of this process's for the MCAP benchmarks' files.
fn mcap_dir() -> PathBuf {
    let d = std::env::temp_dir().join(format!("msr-hil-bench-mcap-{}", std::process::id()));
    std::fs::create_dir_all(&d).expect("bench folder");
    d
}

#[divan::bench(sample_count = 10, sample_size = 1)]
fn mcap_write(bencher: divan::Bencher) {
    let run = mcap_sample_run();
    let path = mcap_dir().join("write.mcap");
    bencher
        .counter(divan::counter::ItemsCount::new(4 * MCAP_CYCLES))
        .bench_local(|| mcap_write_run(&path, &run));
    let _ = std::fs::remove_dir_all(path.parent().expect("folder"));
}

#[divan::bench(sample_count = 10, sample_size = 1)]
fn mcap_read(bencher: divan::Bencher) {
    let path = mcap_dir().join("read.mcap");
    mcap_write_run(&path, &mcap_sample_run());
    bencher
        .counter(divan::counter::ItemsCount::new(4 * MCAP_CYCLES))
        .bench_local(|| {
            let got = msr_hil::mcap_io::read_run(&path).expect("read run.mcap");
            assert_eq!(got.controller.len(), MCAP_CYCLES);
        });
    let _ = std::fs::remove_dir_all(path.parent().expect("folder"));
}

fn bin(name: &str) -> Option<PathBuf> {
    let exe = std::env::current_exe().ok()?;
    let p = exe.parent()?.parent()?.join(name);
    if p.is_file() {
        Some(p)
    } else {
        eprintln!(
            "{} is missing: run `cargo build --release --workspace` first",
            p.display()
        );
        None
    }
}

fn run_quiet(cmd: &mut Command) {
    let st = cmd
        .stdin(Stdio::null())
        .stdout(Stdio::null())
        .stderr(Stdio::null())
        .status();
    assert!(matches!(st, Ok(s) if s.success()), "{cmd:?} failed: {st:?}");
}

#[divan::bench(args = [1, 10], sample_count = 10, sample_size = 1)]
fn lockstep_processes(bencher: divan::Bencher, seconds: u32) {
    let (Some(plant), Some(ctrl)) = (bin("plant-daemon"), bin("controller")) else {
        return;
    };
    let mut run = 0u32;
    bencher
        .counter(divan::counter::ItemsCount::new(seconds as usize * 2000 + 1))
        .bench_local(|| {
            run += 1;
            let instance = format!("bench{}-{seconds}-{run}", std::process::id());
            let common = ["--mode", "lockstep", "--no-rt", "--instance", &instance];
            let mut p = Command::new(&plant)
                .args(common)
                .args(["--duration", &seconds.to_string()])
                .stdin(Stdio::null())
                .stdout(Stdio::null())
                .stderr(Stdio::null())
                .spawn()
                .expect("spawn plant-daemon");
            run_quiet(Command::new(&ctrl).args(common));
            let st = p.wait().expect("plant-daemon");
            assert!(st.success(), "plant-daemon: {st}");
        });
}

#[divan::bench(sample_count = 15, sample_size = 1)]
fn lockstep_experiment_10s(bencher: divan::Bencher) {
    let Some(hil) = bin("msr-hil") else {
        return;
    };
    let root = std::env::temp_dir().join(format!("msr-hil-bench-{}", std::process::id()));
    let mut run = 0u32;
    bencher
        .with_inputs(|| {
            // A new run folder each time, as for a user; the previous one is removed
            // outside the timed part.
            let _ = std::fs::remove_dir_all(&root);
            run += 1;
            root.join(format!("run{run}"))
        })
        .bench_local_values(|out| {
            run_quiet(Command::new(&hil).args([
                "run",
                "--mode",
                "lockstep",
                "--no-rt",
                "--quiet",
                "--out",
                out.to_str().unwrap_or("/tmp/msr-hil-bench"),
            ]));
        });
    let _ = std::fs::remove_dir_all(&root);
}
