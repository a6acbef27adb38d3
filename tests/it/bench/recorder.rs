//! The recorder against real iceoryx2 services: everything published after `start` is in
//! the file, its analysis is the file's, gaps are counted, and how fast it writes
//! (printed, not asserted).

use msr_hil::analysis::analyse_file;
use msr_hil::mcap_io::read_run;
use msr_hil::recorder::{Recorder, RecorderHandle, StartOptions};
use msr_hil::run_data::{RunData, topics};
use msr_shared::Scenario;
use msr_shared::config::TimeMode;
use msr_shared::services::{BenchServices, Ipc, ServiceNames, create_node, publisher};
use msr_shared::wire::{
    Command, ControllerStatus, ControllerTelemetry, EventRecord, Header, PlantTruth, SensorFrame,
};
use msr_testkit::temp_dir::TempDir;
use std::collections::BTreeMap;
use std::time::{Duration, Instant};

type Pub<T> = iceoryx2::port::publisher::Publisher<Ipc, T, ()>;

fn names(tag: &str) -> ServiceNames {
    ServiceNames::new(&format!("rec-{tag}-{}", std::process::id())).unwrap()
}

/// A fresh folder for one test, removed when dropped (kept if the test fails).
fn out_dir(tag: &str) -> TempDir {
    TempDir::new(&format!("msr-recorder-{}-{tag}", std::process::id())).unwrap()
}

/// The four numeric publishers and the events publisher of one instance.
struct Pubs {
    sensor: Pub<SensorFrame>,
    command: Pub<Command>,
    controller: Pub<ControllerTelemetry>,
    plant: Pub<PlantTruth>,
    events: Pub<EventRecord>,
    _services: BenchServices,
    _node: iceoryx2::node::Node<Ipc>,
}

impl Pubs {
    fn new(names: &ServiceNames, mode: TimeMode) -> Self {
        let node = create_node(&format!("test-pub-{}", names.instance())).unwrap();
        let s = BenchServices::open(&node, names, mode).unwrap();
        Self {
            sensor: publisher(&s.sensor, mode, "sensor").unwrap(),
            command: publisher(&s.command, mode, "command").unwrap(),
            controller: publisher(&s.controller_telemetry, mode, "controller").unwrap(),
            plant: publisher(&s.plant_truth, mode, "plant").unwrap(),
            events: publisher(&s.events, mode, "events").unwrap(),
            _services: s,
            _node: node,
        }
    }

    /// Publishes cycle `seq` on the four numeric topics, with plausible values.
    fn cycle(&self, seq: u64) {
        let h = Header {
            seq,
            stamp_ns: 1_000_000_000 + seq * 500_000,
        };
        let t = seq as f64 * 5e-4;
        let s = SensorFrame {
            header: h,
            sample_ns: h.stamp_ns - 1000,
            plant_time_ns: seq * 500_000,
            resolver_counts: [(seq % 614_400) as u32, 1234],
            amp_status: [1, 1],
            board_flags: 4,
            lvdt_code: (seq % 30_000) as i16 - 15_000,
            read_flags: 0,
        };
        let c = Command {
            header: h,
            sensor_seq: seq,
            sensor_sample_ns: s.sample_ns,
            read_ns: h.stamp_ns - 500,
            torque: [t.sin() * 40.0, t.cos() * 10.0],
            enable: 1,
            flags: 0,
        };
        let k = ControllerTelemetry {
            header: h,
            sensor_seq: seq,
            em: -0.003,
            contact: 1.0,
            er: [2e-4, -5e-5],
            overruns: 2,
            status: ControllerStatus::Running as u32,
            q: [t.sin(), t.cos()],
            theta_r: [t; 10],
            ..Default::default()
        };
        let p = PlantTruth {
            header: h,
            time_s: t,
            q: [t.sin(), t.cos()],
            energy: 1.0 / (1.0 + t),
            ..Default::default()
        };
        self.sensor.send_copy(s).unwrap();
        self.command.send_copy(c).unwrap();
        self.controller.send_copy(k).unwrap();
        self.plant.send_copy(p).unwrap();
    }
}

fn start(names: &ServiceNames, mode: TimeMode, path: &std::path::Path) -> RecorderHandle {
    let run = BTreeMap::from([
        ("mode".to_string(), mode.name().to_string()),
        ("instance".to_string(), names.instance().to_string()),
    ]);
    let how = StartOptions {
        run,
        ..StartOptions::default()
    };
    Recorder::start(names, mode, path, &Scenario::default(), how).unwrap()
}

fn wait_for(rec: &RecorderHandle, cycles: u64) {
    let t0 = Instant::now();
    while rec.live().cycles < cycles && t0.elapsed() < Duration::from_secs(20) {
        std::thread::sleep(Duration::from_millis(2));
    }
}

#[test]
fn everything_published_after_start_is_recorded() {
    let _beside = crate::common::beside_others();
    let names = names("all");
    let dir = out_dir("all");
    let path = dir.join("run.mcap");
    let rec = start(&names, TimeMode::Lockstep, &path);
    let pubs = Pubs::new(&names, TimeMode::Lockstep);
    let n = 5000;
    for seq in 0..n {
        pubs.cycle(seq);
    }
    for i in 0..3 {
        let mut e = msr_shared::events::event("test", "tick", serde_json::json!({"i": i}));
        e.header.seq = i;
        // The first has a header stamp; the others only their JSON `t_ns`.
        e.header.stamp_ns = if i == 0 { 42 } else { 0 };
        pubs.events.send_copy(e).unwrap();
    }
    rec.log_event(serde_json::json!({"source": "bench", "kind": "child-exited", "code": 0}));
    wait_for(&rec, n);
    let live = rec.live();
    assert_eq!(live.cycles, n);
    assert!(live.contact);
    assert_eq!(live.em_abs_m, 0.003);
    assert_eq!(live.er_abs_m, [2e-4, 5e-5]);
    assert_eq!(live.overruns, 2);
    assert_eq!(live.status, Some(ControllerStatus::Running));
    assert_eq!(live.safe_stop, None);
    assert_eq!(live.gaps, 0);
    assert!(!live.write_failed);

    let (stats, analysis) = rec.stop_with_analysis().unwrap();
    for t in [
        topics::SENSOR,
        topics::COMMAND,
        topics::CONTROLLER,
        topics::PLANT,
    ] {
        assert_eq!(stats.topics[t].messages, n, "{t}");
        assert_eq!(stats.topics[t].gaps, 0, "{t}");
    }
    assert_eq!(stats.topics[topics::EVENTS].messages, 4);
    assert_eq!(stats.bench_events, 1);
    assert_eq!(stats.dropped(), 0);
    assert_eq!(stats.receive_errors, 0);

    let run: RunData = read_run(&path).unwrap();
    // The analysis the recorder made as the messages came (what the bench reports) is
    // exactly that of the file, and of the file held in memory.
    let analysis = analysis.expect("the analysis is on by default");
    assert_eq!(analysis.topics()[topics::SENSOR].messages, n);
    let from_file = analyse_file(&path).unwrap();
    assert!(
        analysis.same_result(&from_file),
        "the recorder's analysis differs from the file's"
    );
    assert!(analysis.same_result(&msr_hil::analysis::Analysis::of_run(&run)));
    assert_eq!(run.sensor.len() as u64, n);
    assert_eq!(run.command.len() as u64, n);
    assert_eq!(run.controller.len() as u64, n);
    assert_eq!(run.plant.len() as u64, n);
    assert!(
        run.sensor
            .iter()
            .enumerate()
            .all(|(i, s)| s.header.seq == i as u64)
    );
    assert_eq!(run.controller[77].em, -0.003);
    assert_eq!(run.plant[4000].time_s, 4000.0 * 5e-4);
    assert_eq!(run.dropped_messages(), 0);
    assert_eq!(run.events.len(), 4);
    assert!(run.events.iter().any(|e| e["kind"] == "child-exited"));
    assert_eq!(
        run.events.iter().filter(|e| e["source"] == "test").count(),
        3
    );
    assert_eq!(run.scenario, Some(Scenario::default()));
    assert_eq!(run.metadata["run"]["instance"], names.instance());
    // Event log times: the header stamp, else the event's own t_ns, never 0.
    let bytes = std::fs::read(&path).unwrap();
    let times: Vec<(u64, serde_json::Value)> = mcap::MessageStream::new(&bytes)
        .unwrap()
        .map(Result::unwrap)
        .filter(|m| m.channel.topic == topics::EVENTS)
        .map(|m| (m.log_time, serde_json::from_slice(&m.data).unwrap()))
        .collect();
    assert_eq!(times.len(), 4);
    for (t, e) in &times {
        match e["i"].as_u64() {
            Some(0) => assert_eq!(*t, 42),
            Some(_) => assert_eq!(Some(*t), e["t_ns"].as_u64()),
            None => assert!(*t > 0, "{e}"),
        }
    }
    drop(pubs);
}

/// The two other paths through the recorder: in lockstep past the hold limit (the writer
/// and the analysis are handed the messages in several batches), and with the analysis
/// off. The file is complete and in order either way, and the analysis is the file's.
#[test]
fn lockstep_past_the_hold_limit_and_without_analysis_record_everything() {
    let _beside = crate::common::beside_others();
    for (tag, analyse) in [("hold", true), ("noanalysis", false)] {
        let names = names(tag);
        let dir = out_dir(tag);
        let path = dir.join("run.mcap");
        let options = msr_hil::recorder::RecorderOptions {
            lockstep_hold_bytes: 64 << 10,
            analyse,
            ..Default::default()
        };
        let rec = Recorder::start_with(
            &names,
            TimeMode::Lockstep,
            &path,
            msr_hil::mcap_io::MetadataMap::new(),
            options,
        )
        .unwrap();
        let pubs = Pubs::new(&names, TimeMode::Lockstep);
        let n = 3000;
        for seq in 0..n {
            pubs.cycle(seq);
            if seq % 500 == 0 {
                // Let the recorder take several passes, some past the limit.
                wait_for(&rec, seq + 1);
            }
        }
        wait_for(&rec, n);
        let (stats, analysis) = rec.stop_with_analysis().unwrap();
        assert_eq!(stats.topics[topics::PLANT].messages, n, "{tag}");
        let run = read_run(&path).unwrap();
        assert_eq!(run.controller.len() as u64, n, "{tag}");
        assert!(
            run.plant
                .iter()
                .enumerate()
                .all(|(i, p)| p.header.seq == i as u64),
            "{tag}: plant truth out of order"
        );
        match analysis {
            Some(a) => assert!(
                a.same_result(&analyse_file(&path).unwrap()),
                "{tag}: the analysis differs from the file's"
            ),
            None => assert!(!analyse, "{tag}: an analysis came back with it off"),
        }
        drop(pubs);
    }
}

#[test]
fn sequence_gaps_are_counted_live_and_in_the_file() {
    let _beside = crate::common::beside_others();
    let names = names("gaps");
    let dir = out_dir("gaps");
    let path = dir.join("run.mcap");
    let rec = start(&names, TimeMode::Lockstep, &path);
    let pubs = Pubs::new(&names, TimeMode::Lockstep);
    // 0..10, then 15..20: 5 missing on the sensor topic only.
    for seq in 0..10 {
        pubs.cycle(seq);
    }
    for seq in 15..20 {
        pubs.sensor
            .send_copy(SensorFrame {
                header: Header { seq, stamp_ns: seq },
                ..Default::default()
            })
            .unwrap();
    }
    let t0 = Instant::now();
    while rec.live().messages < 45 && t0.elapsed() < Duration::from_secs(20) {
        std::thread::sleep(Duration::from_millis(2));
    }
    assert_eq!(rec.live().gaps, 5);
    let (stats, analysis) = rec.stop_with_analysis().unwrap();
    assert_eq!(stats.topics[topics::SENSOR].messages, 15);
    assert_eq!(stats.topics[topics::SENSOR].gaps, 5);
    assert_eq!(stats.topics[topics::COMMAND].gaps, 0);
    assert_eq!(stats.dropped(), 5);
    let run = read_run(&path).unwrap();
    assert_eq!(run.stats()[topics::SENSOR].gaps, 5);
    assert_eq!(run.dropped_messages(), 5);
    let analysis = analysis.unwrap();
    assert_eq!(analysis.topics()[topics::SENSOR].gaps, 5);
    assert!(
        analysis.same_result(&analyse_file(&path).unwrap()),
        "the recorder's analysis differs from the file's"
    );
    drop(pubs);
}

#[test]
fn a_safe_stop_status_shows_in_the_live_snapshot() {
    let _beside = crate::common::beside_others();
    let names = names("stop");
    let dir = out_dir("stop");
    let rec = start(&names, TimeMode::Realtime, &dir.join("run.mcap"));
    let pubs = Pubs::new(&names, TimeMode::Realtime);
    pubs.cycle(0);
    let t = ControllerTelemetry {
        header: Header {
            seq: 1,
            stamp_ns: 2,
        },
        status: ControllerStatus::StaleSensor as u32,
        ..Default::default()
    };
    pubs.controller.send_copy(t).unwrap();
    let t = ControllerTelemetry {
        header: Header {
            seq: 2,
            stamp_ns: 3,
        },
        status: ControllerStatus::Interrupted as u32,
        ..Default::default()
    };
    pubs.controller.send_copy(t).unwrap();
    wait_for(&rec, 3);
    let live = rec.live();
    assert_eq!(live.status, Some(ControllerStatus::Interrupted));
    assert_eq!(live.safe_stop, Some(ControllerStatus::StaleSensor));
    assert!(!live.contact);
    rec.stop().unwrap();
    drop(pubs);
}

/// Lockstep with the RT settings on: the receiving thread asks for SCHED_FIFO one above the
/// loop's priorities (81 for the default 70 and 80), and says what it got; without them,
/// or in realtime, it asks for nothing.
#[test]
fn lockstep_with_rt_puts_the_receiving_thread_above_the_loop() {
    let _beside = crate::common::beside_others();
    let sc = Scenario::default();
    assert_eq!(msr_hil::recorder::lockstep_fifo_priority(&sc), Some(81));
    let dir = out_dir("fifo");
    for (mode, rt, asked) in [
        (TimeMode::Lockstep, true, true),
        (TimeMode::Lockstep, false, false),
        (TimeMode::Realtime, true, false),
    ] {
        let names = names(&format!("fifo-{}-{rt}", mode.name()));
        let path = dir.path().join(format!("{}-{rt}.mcap", mode.name()));
        let how = StartOptions {
            rt,
            ..StartOptions::default()
        };
        let rec = Recorder::start(&names, mode, &path, &sc, how).unwrap();
        match rec.lockstep_fifo() {
            None => assert!(!asked, "{mode:?} rt={rt}: not asked for"),
            Some(got) => {
                assert!(asked, "{mode:?} rt={rt}: asked for {got:?}");
                // SAFETY: getuid has no preconditions.
                if unsafe { libc::getuid() } == 0 {
                    assert_eq!(got, Ok(81));
                } else if let Err(e) = got {
                    assert!(!e.is_empty());
                }
            }
        }
        rec.stop().unwrap();
    }
}

#[test]
fn a_bad_output_path_fails_at_start() {
    let _beside = crate::common::beside_others();
    let names = names("badpath");
    let e = Recorder::start(
        &names,
        TimeMode::Realtime,
        std::path::Path::new("/nonexistent-dir/run.mcap"),
        &Scenario::default(),
        StartOptions::default(),
    )
    .unwrap_err();
    assert!(e.to_string().contains("/nonexistent-dir/run.mcap"), "{e}");
}

/// Paced at 10 kHz per topic for 2 s in realtime mode (safe overflow: a slow recorder
/// would lose samples): nothing is lost.
#[test]
fn keeps_up_with_four_topics_at_10_khz() {
    let _beside = crate::common::beside_others();
    let names = names("10k");
    let dir = out_dir("10k");
    let rec = start(&names, TimeMode::Realtime, &dir.join("run.mcap"));
    let pubs = Pubs::new(&names, TimeMode::Realtime);
    let t0 = Instant::now();
    let mut seq = 0u64;
    while t0.elapsed() < Duration::from_secs(2) {
        // 10 cycles per ms.
        let due = (t0.elapsed().as_secs_f64() * 10_000.0) as u64;
        while seq < due {
            pubs.cycle(seq);
            seq += 1;
        }
        std::thread::sleep(Duration::from_micros(500));
    }
    let stats = rec.stop().unwrap();
    eprintln!(
        "10 kHz paced: {} cycles, {} messages recorded, {} gaps, {:.1} MB",
        seq,
        stats.messages(),
        stats.dropped(),
        stats.bytes as f64 / 1e6
    );
    assert_eq!(stats.topics[topics::CONTROLLER].messages, seq);
    assert_eq!(stats.dropped(), 0);
    drop(pubs);
}

/// How fast the recorder drains and writes (lockstep backpressure: the publisher waits for
/// the recorder, so the rate is the recorder's). Printed, not asserted.
#[test]
fn recorder_throughput() {
    let _beside = crate::common::beside_others();
    let names = names("rate");
    let dir = out_dir("rate");
    let path = dir.join("run.mcap");
    let rec = start(&names, TimeMode::Lockstep, &path);
    let pubs = Pubs::new(&names, TimeMode::Lockstep);
    let n = 100_000u64;
    let t0 = Instant::now();
    for seq in 0..n {
        pubs.cycle(seq);
    }
    let published = t0.elapsed();
    let stats = rec.stop().unwrap();
    let total = t0.elapsed();
    assert_eq!(stats.messages(), 4 * n);
    assert_eq!(stats.dropped(), 0);
    eprintln!(
        "recorder: {} messages in {:.3} s (publishing took {:.3} s): {:.0} k msg/s, \
         {:.1} MB on disk ({} chunks)",
        4 * n,
        total.as_secs_f64(),
        published.as_secs_f64(),
        4.0 * n as f64 / total.as_secs_f64() / 1e3,
        stats.bytes as f64 / 1e6,
        stats.chunks
    );
    let t = Instant::now();
    let run = read_run(&path).unwrap();
    eprintln!(
        "read_run: {} messages in {:.3} s",
        run.recorded_messages(),
        t.elapsed().as_secs_f64()
    );
    drop(pubs);
}
