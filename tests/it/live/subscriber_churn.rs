//! Viewers joining and leaving a realtime run, measured.
//!
//! iceoryx2 connects a new subscriber inside the publisher's next `send` (and a leaving
//! one is dropped there too), so a viewer (`msr-hil watch`, `msr-hil live`) that
//! subscribed to a service the real-time loops publish would make them map or unmap
//! shared memory inside a cycle. This measures the controller's cycle with and without 20
//! viewers attaching and detaching during a 10 s realtime run, three times each,
//! alternating, with the real-time settings of the scenario (SCHED_FIFO, mlockall,
//! pinning: run it as root):
//!
//! ```text
//! cargo test --release -p msr-hil --test it live::subscriber_churn -- --ignored --nocapture
//! ```
//!
//! It prints, per run: the load average before it; the compute time (the telemetry's
//! `compute_ns`: read to command sent); read to command stamp (`command_sent_ns - read_ns`); the telemetry send after the command, which
//! `compute_ns` does not cover and where a viewer's subscriber is connected when it
//! subscribes to the loop's own port (p99.9 and max, from the controller's stop event);
//! the worst wake lateness, overruns and old-window reads (the plant's loop late with its
//! window). The first cycle is start-up and left out of the figures (its compute time is
//! printed on its own).
//!
//! Since viewers of a realtime run read the bench's relay (`msr-hil`'s `live::relay`),
//! the last test checks that they never subscribe to the loops' ports. Timing is only printed, never asserted (a shared VM is noisy); the test
//! asserts behaviour: every run completes and every viewer received telemetry.

use crate::common;

use crate::common::{bin, instance, recording, temp_dir, text};
use iceoryx2::prelude::*;
use msr_shared::services::{Ipc, ServiceNames, create_node};
use msr_shared::wire::{ControllerTelemetry, EventRecord, PlantTruth};
use std::io::{BufRead, BufReader};
use std::path::Path;
use std::process::{Child, Command, Stdio};
use std::sync::mpsc;
use std::time::{Duration, Instant};

/// Viewers attached and detached per churn run.
const VIEWERS: usize = 20;
/// Run length, s.
const DURATION_S: f64 = 10.0;

fn loadavg() -> String {
    std::fs::read_to_string("/proc/loadavg")
        .unwrap_or_default()
        .split_whitespace()
        .take(3)
        .collect::<Vec<_>>()
        .join(" ")
}

/// The realtime bench with the scenario's real-time settings (no `--no-rt`).
fn start_bench(out: &Path, inst: &str) -> Child {
    Command::new(bin("msr-hil"))
        .args([
            "run",
            "--quiet",
            "--scenario",
            "paper",
            "--mode",
            "realtime",
        ])
        .args(["--duration", &DURATION_S.to_string(), "--instance", inst])
        .arg("--out")
        .arg(out)
        .stdin(Stdio::null())
        .stdout(Stdio::piped())
        .stderr(Stdio::piped())
        .spawn()
        .expect("cannot start msr-hil run")
}

/// A running `msr-hil watch` whose output lines are watched for telemetry.
struct Viewer {
    child: Child,
    data: mpsc::Receiver<()>,
    reader: Option<std::thread::JoinHandle<()>>,
}

impl Viewer {
    fn start(inst: &str) -> Self {
        let mut child = Command::new(bin("msr-hil"))
            .args(["watch", "--instance", inst, "--plain", "--interval", "0.05"])
            .stdin(Stdio::null())
            .stdout(Stdio::piped())
            .stderr(Stdio::null())
            .spawn()
            .expect("cannot start msr-hil watch");
        let (tx, data) = mpsc::channel();
        let stdout = child.stdout.take().expect("stdout");
        let reader = std::thread::spawn(move || {
            for line in BufReader::new(stdout).lines().map_while(Result::ok) {
                if line.contains(" cycle ") {
                    let _ = tx.send(());
                }
            }
        });
        Self {
            child,
            data,
            reader: Some(reader),
        }
    }

    /// Whether it shows telemetry within `patience`.
    fn shows_data(&self, patience: Duration) -> bool {
        self.data.recv_timeout(patience).is_ok()
    }
}

impl Drop for Viewer {
    fn drop(&mut self) {
        // SAFETY: kill(2) on the test's own child, not yet reaped.
        unsafe { libc::kill(self.child.id() as i32, libc::SIGINT) };
        let _ = self.child.wait();
        if let Some(r) = self.reader.take() {
            let _ = r.join();
        }
    }
}

/// One viewer, kept until it has shown telemetry (at most `patience`), then interrupted.
/// True if it showed telemetry.
fn one_viewer(inst: &str, patience: Duration) -> bool {
    Viewer::start(inst).shows_data(patience)
}

/// Percentile `q` (0..=1) of `v`, sorted in place.
fn pct(v: &mut [u64], q: f64) -> u64 {
    v.sort_unstable();
    v[((v.len() - 1) as f64 * q).round() as usize]
}

/// Runs the bench once, with `viewers` viewers churning; prints its figures. Returns how
/// many viewers received telemetry.
fn measure(tag: &str, viewers: usize) -> usize {
    let dir = temp_dir(tag);
    let out = dir.join("run");
    let inst = instance(tag);
    let load = loadavg();
    let bench = start_bench(&out, &inst);
    let start = Instant::now();
    let mut received = 0;
    // Spread the viewers over 1..8 s of the 10 s run.
    for i in 0..viewers {
        let at = Duration::from_secs_f64(1.0 + 7.0 * i as f64 / viewers as f64);
        if let Some(wait) = at.checked_sub(start.elapsed()) {
            std::thread::sleep(wait);
        }
        if one_viewer(&inst, Duration::from_secs(3)) {
            received += 1;
        }
    }
    let o = common::wait_timeout(bench, Duration::from_secs(120));
    assert!(o.status.success(), "the run failed: {}", text(&o));

    let run = recording(&out);
    // The first cycle is start-up, not the loop: its first sends take up to tens of ms
    // (printed on its own).
    let first = run
        .controller
        .iter()
        .find(|t| t.header.seq == 0)
        .map_or(0, |t| t.compute_ns);
    let tel: Vec<_> = run
        .controller
        .iter()
        .filter(|t| t.read_ns > 0 && t.header.seq > 0)
        .collect();
    assert!(tel.len() > 1000, "{} telemetry records", tel.len());
    let mut compute: Vec<u64> = tel.iter().map(|t| t.compute_ns).collect();
    let mut to_cmd: Vec<u64> = tel
        .iter()
        .map(|t| t.command_sent_ns.saturating_sub(t.read_ns))
        .collect();
    let wake_max = tel.iter().map(|t| t.wake_lateness_ns).max().unwrap_or(0);
    let stop = run
        .events
        .iter()
        .find(|e| e["source"] == "controller" && e["kind"] == "stop")
        .cloned()
        .unwrap_or_default();
    let us = |ns: u64| ns as f64 / 1e3;
    println!(
        "{tag:>8}: load {load}; {} cycles, {} overruns, {} old-window reads; compute p99 {:.1} max {:.1} µs; \
         read→command p99 {:.1} max {:.1} µs; telemetry send p99.9 {:.1} max {:.1} µs; wake lateness max {:.1} µs; \
         first cycle's compute {:.1} µs; viewers with data {received}/{viewers}",
        stop["cycles"],
        stop["overruns"],
        stop["old_window_reads"],
        us(pct(&mut compute, 0.99)),
        us(pct(&mut compute, 1.0)),
        us(pct(&mut to_cmd, 0.99)),
        us(pct(&mut to_cmd, 1.0)),
        us(stop["telemetry_send_p999_ns"].as_u64().unwrap_or(0)),
        us(stop["telemetry_send_max_ns"].as_u64().unwrap_or(0)),
        wake_max as f64 / 1e3,
        us(first),
    );
    let _ = std::fs::remove_dir_all(&dir);
    received
}

/// The measurement of the module documentation: its figures are printed, not asserted (a
/// shared box is noisy); what it asserts is that every run completes and every one of the
/// [`VIEWERS`] viewers of each churn run receives telemetry. That viewers cannot disturb
/// the loops' ports is `a_realtime_viewer_reads_the_relay_not_the_loops_ports`.
#[test]
#[ignore = "a 2-minute measurement: run with --ignored --nocapture (see the module documentation)"]
fn measures_the_loop_with_20_viewers_churning_and_each_gets_telemetry() {
    let _beside = crate::common::beside_others();
    for rep in 1..=3 {
        measure(&format!("quiet{rep}"), 0);
        let got = measure(&format!("churn{rep}"), VIEWERS);
        assert_eq!(got, VIEWERS, "every viewer must receive telemetry");
    }
}

/// Subscribers of the three services a viewer reads, under `names`.
fn subscribers(node: &Node<Ipc>, names: [String; 3]) -> Option<[usize; 3]> {
    fn count<T: std::fmt::Debug + ZeroCopySend + 'static>(
        node: &Node<Ipc>,
        name: &str,
    ) -> Option<usize> {
        let s = node
            .service_builder(&ServiceName::new(name).ok()?)
            .publish_subscribe::<T>()
            .open()
            .ok()?;
        Some(s.dynamic_config().number_of_subscribers())
    }
    Some([
        count::<ControllerTelemetry>(node, &names[0])?,
        count::<PlantTruth>(node, &names[1])?,
        count::<EventRecord>(node, &names[2])?,
    ])
}

/// A viewer of a realtime run subscribes to the bench's relay, never to the telemetry,
/// truth or events ports the real-time loops publish on: while it watches, those keep the
/// subscribers they had before it came (the recorder and the relay), and the view services
/// have one more.
#[test]
fn a_realtime_viewer_reads_the_relay_not_the_loops_ports() {
    let _beside = crate::common::beside_others();
    let dir = temp_dir("relay");
    let out = dir.join("run");
    let inst = instance("relay");
    let bench = common::spawn_bench(
        &out,
        &["--mode", "realtime", "--duration", "8", "--instance", &inst],
    );
    let n = ServiceNames::new(&inst).unwrap();
    let own = [n.controller_telemetry(), n.plant_truth(), n.events()];
    let view = [
        n.view_controller_telemetry(),
        n.view_plant_truth(),
        n.view_events(),
    ];
    let node = create_node(&format!("churn-test-{}", std::process::id())).unwrap();
    // The controller is running once its telemetry service has a publisher.
    let up = common::poll(Duration::from_secs(20), Duration::from_millis(20), || {
        let s = node
            .service_builder(&ServiceName::new(&own[0]).ok()?)
            .publish_subscribe::<ControllerTelemetry>()
            .open()
            .ok()?;
        (s.dynamic_config().number_of_publishers() > 0).then_some(())
    });
    assert!(up.is_some(), "the controller did not start");
    let own_before = subscribers(&node, own.clone()).expect("the bench's services");
    // The plant daemon's status thread subscribes to the view events (the last events of
    // `msr-hil status`) at its first look after start: wait for it, so it is counted before.
    let view_before = common::poll(Duration::from_secs(10), Duration::from_millis(20), || {
        subscribers(&node, view.clone()).filter(|c| c[2] >= 1)
    })
    .expect("the relay's view services, with the plant's status reader on the events");
    let viewer = Viewer::start(&inst);
    assert!(
        viewer.shows_data(Duration::from_secs(5)),
        "the viewer received no telemetry"
    );
    let own_during = subscribers(&node, own).expect("the bench's services");
    let view_during = subscribers(&node, view).expect("the relay's view services");
    drop(viewer);
    assert_eq!(
        own_during, own_before,
        "a viewer subscribed to a port a real-time loop publishes on"
    );
    assert_eq!(
        view_during,
        view_before.map(|n| n + 1),
        "the viewer is not on the view services"
    );
    let o = common::wait_timeout(bench, Duration::from_secs(60));
    assert!(o.status.success(), "the run failed: {}", text(&o));
    let _ = std::fs::remove_dir_all(&dir);
}
