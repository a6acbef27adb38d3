//! The raw iceoryx2 floor: a ping-pong between two processes with the bench's own message
//! types and services. The pinger (in `msr-hil latency`) publishes a [`SensorFrame`]; the
//! peer (`msr-hil ping-pong-peer`, a hidden subcommand) answers each frame with a
//! [`Command`] echoing its `seq`. Both wait by busy-polling briefly, then yielding, so the
//! figures are the pure transport (no timer, no wake-up) and neither side burns a core for
//! longer than the burst of pings (a few tens of milliseconds). The peer runs with the
//! controller's priority and core, the pinger with the plant's, as the bench does.
//!
//! Per ping, from CLOCK_MONOTONIC stamps (system-wide, so they compare across processes):
//! round trip = reply received − frame sent; sensor one-way = peer read − frame sent;
//! command one-way = reply received − reply sent.

use crate::machine::launch::ChildProc;
use anyhow::bail;
use iceoryx2::prelude::PortFactory;
use msr_shared::clock::monotonic_ns;
use msr_shared::config::{RtConfig, TimeMode};
use msr_shared::histogram::Histogram;
use msr_shared::services::{
    BenchServices, HOT_BUFFER, ServiceNames, create_node, publisher, subscriber,
};
use msr_shared::wire::{Command, Header, SensorFrame, board, cmd};
use std::path::Path;
use std::time::Duration;

/// Polls before a waiting side starts yielding.
const SPIN_POLLS: u32 = 20_000;
/// How long the peer waits for a frame before it gives up, ns.
const PEER_IDLE_TIMEOUT_NS: u64 = 10_000_000_000;
/// How long the pinger waits for one reply, ns.
const REPLY_TIMEOUT_NS: u64 = 1_000_000_000;
/// Pings sent before measuring (page faults, caches).
const WARM_UP: u64 = 500;

/// What the ping-pong measured, ns.
#[derive(Debug, Clone)]
pub struct PingPong {
    /// Round trips measured.
    pub count: u64,
    /// Frame sent → reply received.
    pub round_trip: Histogram,
    /// Frame sent → peer read it.
    pub sensor_one_way: Histogram,
    /// Reply sent → pinger read it.
    pub command_one_way: Histogram,
}

/// Waits, polling `poll` (spin, then yield), until it returns Some or `timeout_ns` passes.
#[inline]
fn wait_for<T>(timeout_ns: u64, mut poll: impl FnMut() -> Option<T>) -> Option<T> {
    let start = monotonic_ns();
    let mut polls = 0u32;
    loop {
        if let Some(v) = poll() {
            return Some(v);
        }
        polls = polls.saturating_add(1);
        if polls < SPIN_POLLS {
            core::hint::spin_loop();
        } else {
            if monotonic_ns() - start > timeout_ns {
                return None;
            }
            if polls < SPIN_POLLS * 2 {
                std::thread::yield_now();
            } else {
                std::thread::sleep(Duration::from_micros(100));
            }
        }
    }
}

/// The peer: answers every frame of `instance` with a command until an END_OF_RUN frame
/// or [`PEER_IDLE_TIMEOUT_NS`] without a frame, with the real-time settings `rt` (as the
/// controller's).
pub fn run_peer(instance: &str, rt: &RtConfig) -> anyhow::Result<u64> {
    let (report, _guard) = msr_shared::rt::apply(rt, true);
    eprintln!("ping-pong-peer: {}", report.line());
    let names = ServiceNames::new(instance)?;
    let node = create_node(&format!("ping-pong-peer-{instance}"))?;
    let services = BenchServices::open(&node, &names, TimeMode::Realtime)?;
    // Subscriber first: a pinger that sees our publisher knows our subscriber exists.
    let frames = subscriber(&services.sensor, HOT_BUFFER, &names.sensor())?;
    let replies = publisher(&services.command, TimeMode::Realtime, &names.command())?;
    let mut answered = 0u64;
    loop {
        let got = wait_for(PEER_IDLE_TIMEOUT_NS, || match frames.receive() {
            Ok(Some(s)) => Some(Ok((*s.payload(), monotonic_ns()))),
            Ok(None) => None,
            Err(e) => Some(Err(e)),
        });
        let (f, read) = match got {
            None => bail!("no ping for {} s", PEER_IDLE_TIMEOUT_NS / 1_000_000_000),
            Some(r) => r.map_err(|e| anyhow::anyhow!("receive failed: {e:?}"))?,
        };
        let last = f.board_flags & board::END_OF_RUN != 0;
        let c = Command {
            header: Header {
                seq: answered,
                stamp_ns: monotonic_ns(),
            },
            sensor_seq: f.header.seq,
            sensor_sample_ns: f.sample_ns,
            read_ns: read,
            flags: if last { cmd::FINAL } else { 0 },
            ..Command::default()
        };
        let sample = replies
            .loan_uninit()
            .map_err(|e| anyhow::anyhow!("loan failed: {e:?}"))?;
        sample
            .write_payload(c)
            .send()
            .map_err(|e| anyhow::anyhow!("send failed: {e:?}"))?;
        answered += 1;
        if last {
            return Ok(answered);
        }
    }
}

/// The peer's command-line arguments for `rt`.
fn rt_args(rt: &RtConfig) -> Vec<String> {
    let mut a = vec!["--priority".to_string(), rt.priority.to_string()];
    if let Some(c) = rt.cpu {
        a.extend(["--cpu".to_string(), c.to_string()]);
    }
    a
}

/// Runs `pings` round trips against a freshly spawned peer on a private instance: the
/// peer with the controller's real-time settings `peer_rt`, the pinger (a thread of its
/// own) with the plant's, `ping_rt`, so both legs run as the bench's do. The peer's output
/// goes to `log`.
pub fn measure(
    pings: u64,
    log: &Path,
    ping_rt: &RtConfig,
    peer_rt: &RtConfig,
) -> anyhow::Result<PingPong> {
    let ping_rt = ping_rt.clone();
    let peer_rt = peer_rt.clone();
    let log = log.to_path_buf();
    std::thread::Builder::new()
        .name("ping-pong".into())
        .spawn(move || measure_here(pings, &log, &ping_rt, &peer_rt))?
        .join()
        .map_err(|_| anyhow::anyhow!("the ping-pong thread panicked"))?
}

fn measure_here(
    pings: u64,
    log: &Path,
    ping_rt: &RtConfig,
    peer_rt: &RtConfig,
) -> anyhow::Result<PingPong> {
    let instance = format!(
        "pp{}-{}",
        std::process::id(),
        monotonic_ns() % 1_000_000_000
    );
    let names = ServiceNames::new(&instance)?;
    let node = create_node(&format!("ping-pong-{instance}"))?;
    let services = BenchServices::open(&node, &names, TimeMode::Realtime)?;
    let frames = publisher(&services.sensor, TimeMode::Realtime, &names.sensor())?;
    let replies = subscriber(&services.command, HOT_BUFFER, &names.command())?;
    let exe = std::env::current_exe()?;
    let mut args = vec![
        "ping-pong-peer".to_string(),
        "--instance".into(),
        instance.clone(),
    ];
    args.extend(rt_args(peer_rt));
    let mut peer = ChildProc::spawn("ping-pong-peer", &exe, &args, log)?;
    // Only now: the peer must not inherit this thread's CPU pinning.
    let (_report, _guard) = msr_shared::rt::apply(ping_rt, true);
    let result = pinger(pings, &services, &frames, &replies, &mut peer);
    // Tell the peer to stop, whatever happened.
    let end = SensorFrame {
        header: Header {
            seq: u64::MAX,
            stamp_ns: monotonic_ns(),
        },
        board_flags: board::END_OF_RUN,
        ..SensorFrame::default()
    };
    if let Ok(s) = frames.loan_uninit() {
        let _ = s.write_payload(end).send();
    }
    if peer.wait_for(Duration::from_secs(2)).is_none() {
        peer.stop(Duration::from_secs(1));
    }
    result
}

type Pub<T> = iceoryx2::port::publisher::Publisher<msr_shared::services::Ipc, T, ()>;
type Sub<T> = iceoryx2::port::subscriber::Subscriber<msr_shared::services::Ipc, T, ()>;

fn pinger(
    pings: u64,
    services: &BenchServices,
    frames: &Pub<SensorFrame>,
    replies: &Sub<Command>,
    peer: &mut ChildProc,
) -> anyhow::Result<PingPong> {
    // Wait for the peer's reply publisher (its subscriber was created before it).
    let deadline = monotonic_ns() + 10_000_000_000;
    while services.command.dynamic_config().number_of_publishers() == 0 {
        if let Some(st) = peer.poll() {
            bail!(
                "the ping-pong peer exited before it was ready: {}",
                crate::machine::launch::describe(&st)
            );
        }
        if monotonic_ns() > deadline {
            bail!("the ping-pong peer did not open its services within 10 s");
        }
        std::thread::sleep(Duration::from_millis(1));
    }
    let mut out = PingPong {
        count: 0,
        round_trip: Histogram::new(),
        sensor_one_way: Histogram::new(),
        command_one_way: Histogram::new(),
    };
    for seq in 0..WARM_UP + pings {
        let sent = monotonic_ns();
        let f = SensorFrame {
            header: Header {
                seq,
                stamp_ns: sent,
            },
            sample_ns: sent,
            ..SensorFrame::default()
        };
        frames
            .loan_uninit()
            .map_err(|e| anyhow::anyhow!("loan failed: {e:?}"))?
            .write_payload(f)
            .send()
            .map_err(|e| anyhow::anyhow!("send failed: {e:?}"))?;
        let reply = wait_for(REPLY_TIMEOUT_NS, || match replies.receive() {
            Ok(Some(s)) if s.payload().sensor_seq == seq => Some((*s.payload(), monotonic_ns())),
            _ => None,
        });
        let Some((c, got)) = reply else {
            bail!("no reply to ping {seq} within 1 s");
        };
        if seq >= WARM_UP {
            out.round_trip.record(got.saturating_sub(sent));
            out.sensor_one_way.record(c.read_ns.saturating_sub(sent));
            out.command_one_way
                .record(got.saturating_sub(c.header.stamp_ns));
            out.count += 1;
        }
    }
    Ok(out)
}
