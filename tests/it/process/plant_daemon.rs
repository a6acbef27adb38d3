//! The real `plant-daemon` binary, driven over iceoryx2 from this test process (which
//! plays controller and recorder): frame order and stamps in both modes, lockstep
//! agreement with the pure model, the command watchdog, restart after SIGKILL, SIGTERM,
//! and refusal of bad configuration.
//!
//! The daemon is not a binary of this package; `cargo test --workspace` builds it for
//! plant-daemon's own tests (`plant-daemon/tests/binary.rs`). Each test uses its own
//! instance.

use crate::common;

use crate::common::{instance, signal, text, toml_file, wait_timeout as wait_exit};

use msr_shared::config::{Scenario, TimeMode};
use msr_shared::encoding::{angle_to_counts, position_to_lvdt};
use msr_shared::services::{
    BenchServices, Ipc, RECORDER_BUFFER, ServiceNames, create_node, publisher, subscriber,
};
use msr_shared::wire::{
    Command, EventRecord, Header, PlantTruth, SensorFrame, amp, board, cmd as cmdflag,
};
use plant_daemon::model::{PlantModel, State};
use std::process::{Child, Output};
use std::time::{Duration, Instant};

type Sub<T> = iceoryx2::port::subscriber::Subscriber<Ipc, T, ()>;
type Pub<T> = iceoryx2::port::publisher::Publisher<Ipc, T, ()>;

fn spawn(args: &[&str]) -> Child {
    common::spawn("plant-daemon", args)
}

fn run_to_end(args: &[&str]) -> Output {
    wait_exit(spawn(args), Duration::from_secs(20))
}

/// The test's side of the bench: controller and recorder ports. The sensor subscriber is
/// created before the command publisher, as the controller does.
struct Peer {
    _node: iceoryx2::prelude::Node<Ipc>,
    _services: BenchServices,
    sensor: Sub<SensorFrame>,
    truth: Sub<PlantTruth>,
    events: Sub<EventRecord>,
    command: Pub<Command>,
    sent: u64,
    event_log: Vec<serde_json::Value>,
}

impl Peer {
    fn open(inst: &str, mode: TimeMode) -> Self {
        let names = ServiceNames::new(inst).unwrap();
        let node = create_node(&format!("test-{inst}")).unwrap();
        let services = BenchServices::open(&node, &names, mode).unwrap();
        let sensor = subscriber(&services.sensor, RECORDER_BUFFER, "sensor").unwrap();
        let truth = subscriber(&services.plant_truth, RECORDER_BUFFER, "truth").unwrap();
        let events = subscriber(&services.events, 64, "events").unwrap();
        let command = publisher(&services.command, mode, "command").unwrap();
        Self {
            _node: node,
            _services: services,
            sensor,
            truth,
            events,
            command,
            sent: 0,
            event_log: Vec::new(),
        }
    }

    /// Sends a command computed from `frame`; returns it.
    fn send(&mut self, frame: &SensorFrame, torque: [f64; 2], enable: bool, flags: u32) -> Command {
        let now = msr_shared::clock::monotonic_ns();
        let c = Command {
            header: Header {
                seq: self.sent,
                stamp_ns: now,
            },
            sensor_seq: frame.header.seq,
            sensor_sample_ns: frame.sample_ns,
            read_ns: now,
            torque,
            enable: enable as u32,
            flags,
        };
        self.sent += 1;
        self.command.send_copy(c).expect("send command");
        c
    }

    /// Takes every queued frame, truth sample and event.
    fn drain(&mut self, frames: &mut Vec<SensorFrame>, truths: &mut Vec<PlantTruth>) {
        while let Ok(Some(s)) = self.sensor.receive() {
            frames.push(*s.payload());
        }
        while let Ok(Some(s)) = self.truth.receive() {
            truths.push(*s.payload());
        }
        self.poll_events();
    }

    /// Takes queued events. The subscriber must poll while the daemon is alive: iceoryx2
    /// connects a subscriber to a publisher only when the subscriber receives.
    fn poll_events(&mut self) {
        while let Ok(Some(s)) = self.events.receive() {
            let v = serde_json::from_str(s.payload().text()).expect("event is JSON");
            self.event_log.push(v);
        }
    }

    /// Every event received so far.
    fn events(&mut self) -> Vec<serde_json::Value> {
        self.poll_events();
        self.event_log.clone()
    }
}

/// Polls `sub` until a sample arrives or `timeout` passes.
fn recv<T: Copy + core::fmt::Debug + iceoryx2::prelude::ZeroCopySend>(
    sub: &Sub<T>,
    timeout: Duration,
) -> Option<T> {
    let start = Instant::now();
    loop {
        if let Ok(Some(s)) = sub.receive() {
            return Some(*s.payload());
        }
        if start.elapsed() > timeout {
            return None;
        }
        std::thread::yield_now();
    }
}

/// Runs a realtime plant to its end while `on_frame` may answer each frame.
fn collect_realtime(
    peer: &mut Peer,
    mut child: Child,
    timeout: Duration,
    mut on_frame: impl FnMut(&mut Peer, &SensorFrame),
) -> (Vec<SensorFrame>, Vec<PlantTruth>, Output) {
    let (mut frames, mut truths) = (Vec::new(), Vec::new());
    let start = Instant::now();
    loop {
        let seen = frames.len();
        peer.drain(&mut frames, &mut truths);
        for f in &frames[seen..] {
            on_frame(peer, f);
        }
        if child.try_wait().unwrap().is_some() {
            break;
        }
        if start.elapsed() > timeout {
            let _ = child.kill();
            panic!("realtime plant did not finish in {timeout:?}");
        }
        std::thread::sleep(Duration::from_micros(200));
    }
    peer.drain(&mut frames, &mut truths);
    let out = child.wait_with_output().unwrap();
    (frames, truths, out)
}

fn truth_state(t: &PlantTruth) -> State {
    [t.q[0], t.q[1], t.qdot[0], t.qdot[1], t.xm, t.xmdot]
}

#[test]
fn realtime_frames_are_ordered_and_stamped() {
    let _beside = crate::common::beside_others();
    let inst = instance("rt-order");
    let mut peer = Peer::open(&inst, TimeMode::Realtime);
    let child = spawn(&[
        "--no-rt",
        "--instance",
        &inst,
        "--mode",
        "realtime",
        "--duration",
        "0.3",
    ]);
    let (frames, truths, out) =
        collect_realtime(&mut peer, child, Duration::from_secs(20), |_, _| {});
    assert!(out.status.success(), "{}", text(&out));
    // 0.3 s at a 0.25 ms period is 1200 wakes; a loaded box wakes late (97 wakes were
    // seen beside two busy loops), never more often. By design there are at least the
    // first wake's frame (plant time 0) and the END_OF_RUN frame of the wake that passed
    // the end.
    assert!(
        frames.len() >= 2 && frames.len() <= 1201,
        "{} frames",
        frames.len()
    );
    assert_eq!(frames.len(), truths.len());
    let t0 = frames[0].sample_ns;
    for (i, (f, t)) in frames.iter().zip(&truths).enumerate() {
        assert_eq!(f.header.seq, i as u64, "frame sequence has a gap");
        assert_eq!(t.header.seq, f.header.seq, "truth and frame seq differ");
        assert_eq!(f.board_flags & board::LOCKSTEP, 0);
        assert_eq!(
            f.board_flags & board::END_OF_RUN != 0,
            i + 1 == frames.len(),
            "END_OF_RUN on frame {i}"
        );
        // The sample instant is t0 + plant time, and comes before the send.
        assert_eq!(f.sample_ns - t0, f.plant_time_ns, "frame {i}");
        assert!(
            f.header.stamp_ns >= f.sample_ns,
            "frame {i} sent before sampled"
        );
        assert!(
            t.header.stamp_ns >= f.header.stamp_ns,
            "truth {i} before its frame"
        );
        assert!((t.time_s * 1e9 - f.plant_time_ns as f64).abs() < 1.0);
        assert_eq!(t.command_seq, u64::MAX, "no command was sent");
        assert_eq!(t.amp_status, [0, 0]);
        if i > 0 {
            let p = &frames[i - 1];
            assert!(
                f.plant_time_ns > p.plant_time_ns,
                "plant time stalled at {i}"
            );
            assert!(f.header.stamp_ns > p.header.stamp_ns);
        }
    }
    assert_eq!(frames[0].plant_time_ns, 0);
    // The END_OF_RUN window starts at the end instant, 0.3 s; a plant that woke more than
    // half a period late starts it half a period before that wake instead, so that the
    // controller's next read is inside it: later than 0.3 s by less than the wake's
    // lateness (the wake that passed the end is at most one wake interval plus its
    // lateness after the previous one, which was before the end), whatever delayed the
    // plant after the wake.
    let last = frames.last().unwrap().plant_time_ns;
    let stdout = String::from_utf8_lossy(&out.stdout);
    let lateness_ns = stdout
        .split("worst lateness ")
        .nth(1)
        .and_then(|r| r.split(' ').next())
        .and_then(|v| v.parse::<f64>().ok())
        .map(|us| (us * 1e3) as u64)
        .unwrap_or_else(|| panic!("no worst lateness in the plant's summary: {stdout}"));
    assert!(
        last == 300_000_000 || (last > 300_000_000 && last - 300_000_000 <= lateness_ns),
        "END_OF_RUN frame at {last} ns, worst lateness {lateness_ns} ns"
    );
    let events = peer.events();
    let kinds: Vec<&str> = events.iter().map(|e| e["kind"].as_str().unwrap()).collect();
    assert_eq!(kinds, ["start", "page_faults", "stop"], "{events:?}");
    assert_eq!(events[0]["mode"], "realtime");
    assert!(
        events[0]["rt"].is_object(),
        "start event lacks the RT report"
    );
    assert_eq!(events[2]["reason"], "end");
}

#[test]
fn lockstep_matches_the_pure_model() {
    let _beside = crate::common::beside_others();
    let inst = instance("ls-model");
    let mut peer = Peer::open(&inst, TimeMode::Lockstep);
    let child = spawn(&[
        "--no-rt",
        "--instance",
        &inst,
        "--mode",
        "lockstep",
        "--duration",
        "0.05",
    ]);
    let sc = Scenario::default();
    let model = PlantModel::from_config(&sc.plant);
    let (h, n) = (sc.timing.substep_s, sc.timing.substeps_per_period());
    let cycles = 100u64;
    let mut s = model.initial_state().unwrap();
    let mut free = s;
    let wait = Duration::from_secs(10);
    let mut last_sent_ns = 0;
    for k in 0..=cycles {
        let f = recv(&peer.sensor, wait).unwrap_or_else(|| panic!("no frame {k}"));
        let t = recv(&peer.truth, wait).unwrap_or_else(|| panic!("no truth {k}"));
        peer.poll_events();
        assert_eq!((f.header.seq, t.header.seq), (k, k));
        assert_eq!(f.plant_time_ns, k * 500_000);
        assert_eq!(t.substeps, k * n as u64);
        assert!(f.board_flags & board::LOCKSTEP != 0);
        assert_eq!(f.board_flags & board::END_OF_RUN != 0, k == cycles);
        // The truth is the model's state at t_k, bit for bit (same code, same inputs).
        assert_eq!(truth_state(&t), s, "frame {k}");
        assert_eq!(
            f.resolver_counts,
            [angle_to_counts(s[0]), angle_to_counts(s[1])]
        );
        assert_eq!(f.lvdt_code, position_to_lvdt(s[4]));
        if k > 0 {
            // The command of frame k−1 is in force, with consistent stamps.
            assert_eq!(t.command_seq, k - 1);
            assert_eq!(t.command_sent_ns, last_sent_ns);
            assert!(t.command_received_ns >= t.command_sent_ns);
            assert!(t.command_applied_ns >= t.command_received_ns);
            assert!(t.header.stamp_ns >= t.command_applied_ns);
            assert_eq!(t.commands_received, k);
        }
        if k == cycles {
            peer.send(&f, [0.0; 2], false, cmdflag::FINAL);
            break;
        }
        // A torque pattern that moves the arm; joint 1 asks for more than the 240 N·m
        // amplifier limit for a few cycles, so the plant must clip.
        let kf = k as f64;
        let asked = [
            if (40..45).contains(&k) {
                300.0
            } else {
                30.0 * (0.2 * kf).sin()
            },
            4.0 * (0.15 * kf).cos(),
        ];
        let applied = [asked[0].clamp(-240.0, 240.0), asked[1]];
        if k > 0 && (41..46).contains(&k) {
            assert!(f.amp_status[0] & amp::LIMITING != 0, "no LIMITING at {k}");
        }
        last_sent_ns = peer.send(&f, asked, true, 0).header.stamp_ns;
        for _ in 0..n {
            s = model.rk4_step(&s, applied, h);
            free = model.rk4_step(&free, [0.0; 2], h);
        }
    }
    let out = wait_exit(child, Duration::from_secs(10));
    assert!(out.status.success(), "{}", text(&out));
    assert!(
        String::from_utf8_lossy(&out.stdout).contains("final received"),
        "{}",
        text(&out)
    );
    // The commands changed the motion, and the model predicted the change.
    assert!(
        (s[0] - free[0]).abs() > 1e-3,
        "torque did not move the arm: {s:?} vs {free:?}"
    );
}

#[test]
fn realtime_watchdog_trips_when_commands_stop() {
    let _beside = crate::common::beside_others();
    let inst = instance("rt-wd");
    let cfg = toml_file("rt-wd", "[devices]\nwatchdog_timeout_s = 0.1\n");
    let mut peer = Peer::open(&inst, TimeMode::Realtime);
    let child = spawn(&[
        "--no-rt",
        "--instance",
        &inst,
        "--mode",
        "realtime",
        "--duration",
        "0.6",
        "--config",
        cfg.path(),
    ]);
    // Answer every frame until 0.2 s of plant time, then fall silent.
    let (frames, truths, out) =
        collect_realtime(&mut peer, child, Duration::from_secs(20), |p, f| {
            if f.plant_time_ns < 200_000_000 {
                p.send(f, [2.0, 0.5], true, 0);
            }
        });
    assert!(out.status.success(), "{}", text(&out));
    assert_eq!(frames.len(), truths.len());
    // Commands act from the first substep at or after their send: never before it.
    let commanded: Vec<_> = truths
        .iter()
        .filter(|t| t.command_seq != u64::MAX)
        .collect();
    assert!(commanded.len() > 10, "few frames saw a command");
    // (`command_applied_ns` is 0 while the newest command has not driven a substep yet.)
    let mut applied = 0;
    for t in &commanded {
        assert!(t.command_received_ns >= t.command_sent_ns, "{t:?}");
        if t.command_applied_ns != 0 {
            applied += 1;
            assert!(
                t.command_applied_ns >= t.command_sent_ns,
                "acts before sent: {t:?}"
            );
            assert!(t.header.stamp_ns >= t.command_applied_ns, "{t:?}");
        }
    }
    assert!(
        applied * 2 > commanded.len(),
        "{applied} of {} applied",
        commanded.len()
    );
    let trip = frames
        .iter()
        .position(|f| f.board_flags & board::WATCHDOG_TRIPPED != 0)
        .expect("the watchdog never tripped");
    // Before the trip the amplifiers ran once enabled; from the trip on they are latched.
    assert!(
        frames[..trip]
            .iter()
            .any(|f| f.amp_status == [amp::ENABLED; 2]),
        "the amplifiers were never enabled"
    );
    for (f, t) in frames[trip..].iter().zip(&truths[trip..]) {
        assert!(f.board_flags & board::WATCHDOG_TRIPPED != 0, "flag cleared");
        assert_eq!(f.amp_status, [amp::FAULT | amp::WATCHDOG; 2]);
        assert_eq!(t.amp_status, f.amp_status);
        assert_eq!(
            t.board_flags & board::WATCHDOG_TRIPPED,
            board::WATCHDOG_TRIPPED
        );
        assert_eq!(t.tau_applied, [0.0, 0.0]);
    }
    // It tripped after the timeout since the last command, not before, and not much later
    // (a wake or two on this loaded box).
    // From the last command's send instant (the board's watchdog is fed when a command is
    // written) to the first frame that shows the trip, by its sample instant: realtime
    // frames are the plant's record of its windows, published after the fact.
    let last_tx = truths[trip].command_sent_ns;
    let silent = (frames[trip].sample_ns - last_tx) as f64 * 1e-9;
    assert!(
        (0.1..0.2).contains(&silent),
        "tripped after {silent} s of silence"
    );
    let events = peer.events();
    let wd: Vec<_> = events.iter().filter(|e| e["kind"] == "watchdog").collect();
    assert_eq!(wd.len(), 1, "{events:?}");
    assert!(wd[0]["silent_s"].as_f64().unwrap() >= 0.1);
}

#[test]
fn lockstep_watchdog_trips_and_the_run_completes() {
    let _beside = crate::common::beside_others();
    let inst = instance("ls-wd");
    let cfg = toml_file("ls-wd", "[devices]\nwatchdog_timeout_s = 0.1\n");
    let mut peer = Peer::open(&inst, TimeMode::Lockstep);
    let started = Instant::now();
    let child = spawn(&[
        "--no-rt",
        "--instance",
        &inst,
        "--mode",
        "lockstep",
        "--duration",
        "0.05",
        "--config",
        cfg.path(),
    ]);
    let sc = Scenario::default();
    let model = PlantModel::from_config(&sc.plant);
    let (h, n) = (sc.timing.substep_s, sc.timing.substeps_per_period());
    let mut s = model.initial_state().unwrap();
    let wait = Duration::from_secs(10);
    let silent_from = 20u64;
    for k in 0..=100u64 {
        let f = recv(&peer.sensor, wait).unwrap_or_else(|| panic!("no frame {k}"));
        let t = recv(&peer.truth, wait).unwrap_or_else(|| panic!("no truth {k}"));
        peer.poll_events();
        assert_eq!((f.header.seq, t.header.seq), (k, k));
        // Frame 20 goes out before the plant waits for its command; the trip shows from 21.
        let tripped = k > silent_from;
        assert_eq!(
            f.board_flags & board::WATCHDOG_TRIPPED != 0,
            tripped,
            "frame {k}"
        );
        if tripped {
            assert_eq!(f.amp_status, [amp::FAULT | amp::WATCHDOG; 2]);
            assert_eq!(t.tau_applied, [0.0, 0.0]);
        }
        // Still deterministic: commanded torque up to the silence, zero after it.
        assert_eq!(truth_state(&t), s, "frame {k}");
        let tau = if k < silent_from {
            peer.send(&f, [10.0, -1.0], true, 0);
            [10.0, -1.0]
        } else {
            [0.0, 0.0]
        };
        for _ in 0..n {
            s = model.rk4_step(&s, tau, h);
        }
    }
    let out = wait_exit(child, Duration::from_secs(10));
    assert!(out.status.success(), "{}", text(&out));
    // One timeout of 0.1 s, then no more waiting: the whole run is quick.
    assert!(started.elapsed() < Duration::from_secs(5));
    let events = peer.events();
    assert_eq!(
        events.iter().filter(|e| e["kind"] == "watchdog").count(),
        1,
        "{events:?}"
    );
}

/// Receives `n` frames (and any events) within 10 s.
fn some_frames(peer: &mut Peer, n: usize) -> Vec<SensorFrame> {
    let start = Instant::now();
    let mut got = Vec::new();
    while got.len() < n {
        assert!(
            start.elapsed() < Duration::from_secs(10),
            "no frames from the plant"
        );
        if let Some(f) = recv(&peer.sensor, Duration::from_millis(100)) {
            got.push(f);
        }
        peer.poll_events();
    }
    got
}

#[test]
fn restart_after_sigkill_and_clean_sigterm() {
    let _beside = crate::common::beside_others();
    let inst = instance("restart");
    let mut peer = Peer::open(&inst, TimeMode::Realtime);
    let args = [
        "--no-rt",
        "--instance",
        inst.as_str(),
        "--mode",
        "realtime",
        "--duration",
        "60",
    ];
    let mut first = spawn(&args);
    let got = some_frames(&mut peer, 20);
    assert!(
        got.windows(2)
            .all(|w| w[1].header.seq == w[0].header.seq + 1)
    );
    first.kill().unwrap(); // SIGKILL: no clean-up at all
    first.wait().unwrap();
    let (mut frames, mut truths) = (Vec::new(), Vec::new());
    peer.drain(&mut frames, &mut truths);

    let t_restart = msr_shared::clock::monotonic_ns();
    let second = spawn(&args);
    let got = some_frames(&mut peer, 20);
    assert!(
        got.iter().all(|f| f.sample_ns >= t_restart),
        "frames from before the restart"
    );
    assert_eq!(got[0].header.seq, 0, "the new daemon starts at frame 0");
    peer.drain(&mut frames, &mut truths);

    // SIGTERM: exit 0 with amplifiers off, a last END_OF_RUN frame and truth sample.
    assert!(signal(second.id() as i32, libc::SIGTERM));
    let out = wait_exit(second, Duration::from_secs(10));
    assert!(out.status.success(), "{}", text(&out));
    assert!(
        String::from_utf8_lossy(&out.stdout).contains("interrupted"),
        "{}",
        text(&out)
    );
    let (mut frames, mut truths) = (Vec::new(), Vec::new());
    peer.drain(&mut frames, &mut truths);
    let (f, t) = (frames.last().unwrap(), truths.last().unwrap());
    assert_eq!(f.header.seq, t.header.seq);
    assert!(f.board_flags & board::END_OF_RUN != 0);
    assert_eq!(t.amp_status, [0, 0]);
    let events = peer.events();
    let starts = events.iter().filter(|e| e["kind"] == "start").count();
    assert_eq!(starts, 2, "{events:?}");
    let stop = events
        .iter()
        .find(|e| e["kind"] == "stop")
        .unwrap_or_else(|| panic!("no stop event: {events:?}"));
    assert_eq!(stop["reason"], "signal");
}

#[test]
fn bad_configuration_is_refused_with_the_field_named() {
    let _beside = crate::common::beside_others();
    let check = |args: &[&str], needles: &[&str]| {
        let out = run_to_end(args);
        let err = String::from_utf8_lossy(&out.stderr);
        assert_eq!(out.status.code(), Some(2), "{args:?}: {}", text(&out));
        assert!(!err.contains("panicked"), "{err}");
        for n in needles {
            assert!(err.contains(n), "{args:?}: stderr lacks {n:?}: {err}");
        }
    };
    let malformed = toml_file("malformed", "[plant\nks = 1\n");
    check(
        &["--no-rt", "--scenario", malformed.path()],
        &["malformed.toml", "TOML parse error", "line 1"],
    );
    let ks = toml_file("ks", "[plant]\nks = -5.0\n");
    check(
        &["--no-rt", "--scenario", ks.path()],
        &["plant.ks", "[0, 10000000]"],
    );
    let torque = toml_file("torque", "[devices]\ntorque_limit_nm = [0.0, 20.0]\n");
    check(
        &["--no-rt", "--config", torque.path()],
        &["devices.torque_limit_nm[0]", "(0, 1000]"],
    );
    check(
        &["--no-rt", "--duration", "-2"],
        &["--duration", "[0.001, 86400]"],
    );
    check(
        &["--no-rt", "--mode", "fast"],
        &["--mode", "allowed: \"realtime\" or \"lockstep\""],
    );
    check(
        &["--no-rt", "--startup-timeout", "nan"],
        &["--startup-timeout", "(0, 3600]"],
    );
    check(
        &["--no-rt", "--instance", "a b"],
        &["instance", "[A-Za-z0-9_-]"],
    );

    let help = run_to_end(&["--help"]);
    assert!(help.status.success());
    let help = String::from_utf8_lossy(&help.stdout);
    assert!(
        help.contains("Exit codes") && help.contains("--startup-timeout"),
        "{help}"
    );
}

#[test]
fn lockstep_without_controller_exits_4() {
    let _beside = crate::common::beside_others();
    let inst = instance("no-peer");
    let started = Instant::now();
    let out = run_to_end(&[
        "--no-rt",
        "--instance",
        &inst,
        "--mode",
        "lockstep",
        "--startup-timeout",
        "0.3",
    ]);
    assert_eq!(out.status.code(), Some(4), "{}", text(&out));
    let err = String::from_utf8_lossy(&out.stderr);
    assert!(err.contains(&format!("msr-hil/{inst}/command")), "{err}");
    assert!(started.elapsed() < Duration::from_secs(5));
}
