//! `msr-hil bridge`: carries one bench instance's loop between the local iceoryx2
//! services and Zenoh, so the plant daemon and the controller run on two hosts and still
//! see only their local services (iceoryx2 inside a host, Zenoh between hosts).
//!
//! Two sides ([`Side`]): the *plant* side runs next to the plant daemon and the recorder
//! (`msr-hil run --remote-controller` starts it); the *controller* side next to the
//! controller, whose instance services it creates. The plant's register windows go to the
//! controller; its commands, telemetry and events come back ([`ports::STREAMS`]), and
//! live tuning requests go out as Zenoh queries ([`tuning`]). Each
//! message is the wire type's bytes as they are ([`wire_bytes`]), header and all, so the
//! send stamps are the original publisher's: on one box (two network namespaces) every
//! latency is computed from the data as it is locally; two real hosts need their
//! CLOCK_MONOTONIC apart by far less than a control period, see docs/src/remote.md.
//!
//! How the link protects both ends is the bench's own rules: the bridge adds no timing of
//! its own. A cut link stops the windows (the controller reads past its last window,
//! holds, and makes its stale safe stop after `safety.stale_cycles`) and the commands (the
//! plant's watchdog disables the amplifiers after `devices.watchdog_timeout_s`); once Zenoh
//! closes the link ([`link::LEASE_MS`]) the controller side withdraws its stand-in
//! sensor publisher (a later stale stop reads as plant-gone) and the plant side its
//! command publisher (the plant's status shows no controller, and its end does not wait for
//! one). A duplicated or reordered message ([`wire_bytes::Dedup`]) is dropped and
//! counted; a delayed one arrives late and is treated by the loop as any late read or
//! command.
//!
//! Who may link is [`security`]'s: mutual TLS between hosts (credentials from
//! `--make-credentials`, [`credentials`]), plain TCP on loopback, plain TCP beyond it only
//! with `--insecure`; one peer per side, counted when refused ([`admission`]), and the far
//! side touches only the link's own keys.

pub mod admission;
pub mod credentials;
pub mod keys;
pub mod link;
pub mod link_error;
pub mod ports;
pub mod security;
pub mod tuning;
pub mod wire_bytes;

use anyhow::{Context, bail};
use keys::Keys;
use msr_shared::clock::monotonic_ns;
use msr_shared::histogram::Histogram;
use msr_shared::seconds::{Seconds, VALUE_NAME};
use msr_shared::services::{ServiceNames, create_node};
use msr_shared::streams::Stream;
pub use ports::Side;
use ports::{STREAMS, Sink, Source};
use security::Security;
use serde_json::json;
use std::path::PathBuf;
use std::sync::atomic::{AtomicBool, AtomicU64, AtomicUsize, Ordering};
use std::sync::{Arc, Mutex, mpsc};
use std::time::{Duration, Instant};
use wire_bytes::{Dedup, header_of, layout_id};
use zenoh::Wait;
use zenoh::sample::SampleKind;

/// `--peer-timeout` (default 30 s): up to a day.
const PEER_TIMEOUT: Seconds = Seconds::positive(86_400.0);
/// The start of an outage (`AT` of `--outage AT:DUR`), s after the first window.
const OUTAGE_AT: Seconds = Seconds::up_to(86_400.0);
/// The length of an outage (`DUR` of `--outage AT:DUR`).
const OUTAGE_DURATION: Seconds = Seconds::positive(86_400.0);
/// Default of `--poll-us`: the pause between two polls of the local subscribers when
/// nothing came, µs (iceoryx2 subscribers have no wake-up in realtime; the loops they
/// serve never wait for one).
pub const POLL_US: u64 = 50;
/// After its local peer (the plant daemon or the controller) has gone, a bridge keeps
/// carrying what is in flight this long, then ends.
pub const LINGER: Duration = Duration::from_millis(300);
/// Events a bridge keeps while the far side is not linked yet.
pub const EARLY_EVENTS: usize = 64;
/// Source name of the bridge's own events.
pub const SOURCE: &str = "bridge";

/// Options of one bridge.
#[derive(Debug, Clone, clap::Args)]
pub struct BridgeCli {
    /// Which end this is: plant (next to plant-daemon and the recorder) or controller
    /// (next to the controller; creates its instance services).
    #[arg(long, value_enum, required_unless_present = "make_credentials")]
    pub side: Option<Side>,
    /// The local bench instance (its iceoryx2 services, msr-hil/<instance>/...); the two
    /// sides' instances need not be the same.
    #[arg(long, required_unless_present = "make_credentials")]
    pub instance: Option<String>,
    /// Write the link's credentials into DIR (new or empty) and exit: a CA, and for each
    /// side a folder (DIR/plant, DIR/controller) with the CA's certificate, the side's
    /// certificate and its private key (owner-only); prints the lines to pass on each host.
    #[arg(long, value_name = "DIR", conflicts_with_all = ["side", "instance", "tls", "insecure"])]
    pub make_credentials: Option<PathBuf>,
    /// Mutual TLS with the side's credentials in DIR (DIR/plant or DIR/controller of
    /// --make-credentials, or DIR itself, and the side's folder is taken); every endpoint
    /// is then tls/HOST:PORT. Needed for any endpoint beyond loopback unless --insecure.
    #[arg(long, value_name = "DIR")]
    pub tls: Option<PathBuf>,
    /// Allow plain TCP (no authentication, no encryption) to or from an address beyond
    /// loopback: prints a warning, recorded in the report (--stats) and the run's events.
    #[arg(long)]
    pub insecure: bool,
    /// The link name: both sides use the Zenoh keys msr-hil/<link>/... .
    #[arg(long, default_value = "bench")]
    pub link: String,
    /// Listen for the far side on this Zenoh endpoint, tls/HOST:PORT (with --tls) or
    /// tcp/HOST:PORT (loopback, or --insecure) (repeatable).
    #[arg(long, value_name = "ENDPOINT")]
    pub listen: Vec<String>,
    /// Connect to the far side's endpoint, tls/HOST:PORT or tcp/HOST:PORT (repeatable;
    /// retried until it answers or --peer-timeout passes).
    #[arg(long, value_name = "ENDPOINT")]
    pub connect: Vec<String>,
    /// Seconds to wait for the far side before giving up (exit 1).
    #[arg(long, default_value = "30", value_name = VALUE_NAME,
          allow_negative_numbers = true, value_parser = PEER_TIMEOUT)]
    pub peer_timeout: Duration,
    /// Pause between two polls of the local services when nothing came, µs (1..=10000).
    #[arg(long, default_value_t = POLL_US, value_name = "US")]
    pub poll_us: u64,
    /// Write the bridge's counts and one-way times as JSON to FILE when it ends.
    #[arg(long, value_name = "FILE")]
    pub stats: Option<PathBuf>,
    /// A network outage: drop every message both ways for DUR seconds from AT seconds
    /// after the first register window (a fault of the link, not of either process).
    #[arg(long, value_name = "AT:DUR")]
    pub outage: Option<String>,
    /// SCHED_FIFO priority of the bridge's threads (Zenoh's included), 1..=99: the bridge
    /// is on the loop's path, like a board's driver, so it runs above ordinary work and
    /// below the plant (70) and the controller (80).
    #[arg(long, default_value_t = RT_PRIORITY, value_name = "N")]
    pub rt_priority: u8,
    /// Run at SCHED_OTHER (the bridge's timing then depends on what else runs).
    #[arg(long)]
    pub no_rt: bool,
}

/// Default of `--rt-priority`.
pub const RT_PRIORITY: u8 = 60;

/// A window of the link's time in which every message is dropped.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Outage {
    /// Start, s after the first register window.
    pub at_s: f64,
    /// Length, s.
    pub duration_s: f64,
}

impl Outage {
    /// Parses `AT:DUR` (seconds, AT >= 0, DUR > 0).
    pub fn parse(s: &str) -> anyhow::Result<Self> {
        let bad = || {
            anyhow::anyhow!(
                "invalid --outage {s:?}; allowed: AT:DUR in seconds, AT >= 0 and DUR > 0, e.g. 1.0:0.2"
            )
        };
        let (a, d) = s.split_once(':').ok_or_else(bad)?;
        let at_s: f64 = a.trim().parse().map_err(|_| bad())?;
        let duration_s: f64 = d.trim().parse().map_err(|_| bad())?;
        if !(OUTAGE_AT.contains(at_s) && OUTAGE_DURATION.contains(duration_s)) {
            return Err(bad());
        }
        Ok(Self { at_s, duration_s })
    }
}

// The outage window's fault events.
mod outage;

/// Counts of one stream on one side.
#[derive(Debug, Default)]
struct StreamStats {
    /// Sent out (this side has the stream's publisher).
    sent: u64,
    /// Received and published locally.
    received: u64,
    /// Received twice or out of order, dropped.
    duplicates: u64,
    /// Dropped by the outage window.
    outage_dropped: u64,
    /// Of the wrong size or refused by iceoryx2.
    errors: u64,
    /// Received: now − the original publisher's send stamp, ns (one clock: one box).
    one_way: Option<Histogram>,
}

/// What a bridge did, shared by its two threads.
struct Shared {
    stop: AtomicBool,
    /// The first register window's instant (0: none yet), the outage's origin.
    first_window_ns: AtomicU64,
    /// The local peer's publishers on its stream (see `local_peer`).
    local_publishers: AtomicUsize,
    /// The far side is linked: until then the out thread keeps the events it reads (the
    /// controller's start and RT report come before the plant side links).
    linked: AtomicBool,
    stats: Mutex<Vec<StreamStats>>,
    outage: Option<Outage>,
}

impl Shared {
    fn in_outage(&self, now: u64) -> bool {
        let Some(o) = self.outage else {
            return false;
        };
        let t0 = self.first_window_ns.load(Ordering::Relaxed);
        if t0 == 0 {
            return false;
        }
        let t = now.saturating_sub(t0) as f64 * 1e-9;
        t >= o.at_s && t < o.at_s + o.duration_s
    }
    /// Whether a message of `stream` at `now` passes the link (both ways, one rule): the
    /// first register window starts the outage's clock, and inside the outage window
    /// every message is dropped and counted.
    fn admit(&self, stream: usize, now: u64) -> bool {
        if stream == 0 && self.first_window_ns.load(Ordering::Relaxed) == 0 {
            self.first_window_ns.store(now, Ordering::Relaxed);
        }
        if self.in_outage(now) {
            self.note(stream, |s| s.outage_dropped += 1);
            return false;
        }
        true
    }
    fn note(&self, stream: usize, f: impl FnOnce(&mut StreamStats)) {
        if let Ok(mut s) = self.stats.lock() {
            f(&mut s[stream]);
        }
    }
}

/// The stream whose publisher count says whether the local peer runs: the plant's
/// windows on the plant side, the controller's commands on the controller side.
fn local_peer(side: Side) -> usize {
    match side {
        Side::Plant => 0,
        Side::Controller => 1,
    }
}

/// Messages from Zenoh's callbacks to the bridge's main thread.
enum In {
    Data(usize, zenoh::bytes::ZBytes),
    /// The far side's liveliness token came (true) or went; its key.
    Peer(bool, String),
}

/// Options of [`run`], checked.
#[derive(Debug, Clone)]
pub struct BridgeArgs {
    /// The end.
    pub side: Side,
    /// Local instance.
    pub instance: String,
    /// Link name.
    pub link: String,
    /// Endpoints to listen on.
    pub listen: Vec<String>,
    /// Endpoints to connect to.
    pub connect: Vec<String>,
    /// Wait for the far side, s.
    pub peer_timeout_s: f64,
    /// Poll pause, µs.
    pub poll_us: u64,
    /// Stats file.
    pub stats: Option<PathBuf>,
    /// Outage window.
    pub outage: Option<Outage>,
    /// SCHED_FIFO priority, or `None` (`--no-rt`).
    pub rt_priority: Option<u8>,
    /// How the link is secured.
    pub security: Security,
}

impl BridgeArgs {
    /// Checks the command line.
    pub fn from_cli(c: &BridgeCli) -> anyhow::Result<Self> {
        let (Some(side), Some(instance)) = (c.side, c.instance.clone()) else {
            bail!("the bridge needs --side and --instance (or --make-credentials DIR)");
        };
        if c.listen.is_empty() && c.connect.is_empty() {
            bail!(
                "the bridge needs a Zenoh endpoint: --listen tls/HOST:PORT (wait for the far side) or --connect tls/HOST:PORT (reach it), with --tls DIR; tcp/HOST:PORT on loopback"
            );
        }
        let endpoints: Vec<String> = c.listen.iter().chain(&c.connect).cloned().collect();
        for e in &endpoints {
            link::check_endpoint(e)?;
        }
        let security = Security::choose(
            &endpoints,
            c.tls.as_deref(),
            c.insecure,
            side,
            security::BRIDGE_FLAGS,
        )?;
        Keys::new(&c.link)?;
        ServiceNames::new(&instance)?;
        if !(1..=10_000).contains(&c.poll_us) {
            bail!(
                "invalid value for `--poll-us`: {}; allowed: 1 to 10000",
                c.poll_us
            );
        }
        Ok(Self {
            side,
            instance,
            link: c.link.clone(),
            listen: c.listen.clone(),
            connect: c.connect.clone(),
            peer_timeout_s: c.peer_timeout.as_secs_f64(),
            poll_us: c.poll_us,
            stats: c.stats.clone(),
            outage: c.outage.as_deref().map(Outage::parse).transpose()?,
            rt_priority: if c.no_rt {
                None
            } else if (1..=99).contains(&c.rt_priority) {
                Some(c.rt_priority)
            } else {
                bail!(
                    "invalid value for `--rt-priority`: {}; allowed: 1 to 99 (or --no-rt)",
                    c.rt_priority
                );
            },
            security,
        })
    }
}

/// `msr-hil bridge`: exit 0 when the local peer came and went (or on SIGINT/SIGTERM), 1
/// when the link failed (no far side within `--peer-timeout`, a far side of another
/// build), 2 on bad input.
pub fn main(c: &BridgeCli) -> u8 {
    if let Some(dir) = &c.make_credentials {
        return match credentials::make(dir) {
            Ok(m) => {
                println!("{}", m.lines());
                0
            }
            Err(e) => {
                eprintln!("msr-hil bridge: {e}");
                if matches!(e, credentials::MakeError::NotEmpty(_)) {
                    2
                } else {
                    1
                }
            }
        };
    }
    let args = match BridgeArgs::from_cli(c) {
        Ok(a) => a,
        Err(e) => {
            eprintln!(
                "msr-hil bridge: {}",
                msr_shared::errors::chain_text(e.as_ref())
            );
            return 2;
        }
    };
    // The bridge plays the far role on this host: the controller on the plant's host, the
    // plant on the controller's (inherited from `msr-hil run`, which holds both).
    let role = match args.side {
        Side::Plant => msr_shared::instance_lock::Role::Controller,
        Side::Controller => msr_shared::instance_lock::Role::Plant,
    };
    let _lock = match msr_shared::instance_lock::InstanceLock::process(&args.instance, role) {
        Ok(l) => l,
        Err(e) => {
            eprintln!("msr-hil bridge: {}", msr_shared::errors::chain_text(&e));
            return 2;
        }
    };
    let stop = Arc::new(AtomicBool::new(false));
    {
        let s = stop.clone();
        let _ = ctrlc::set_handler(move || s.store(true, Ordering::SeqCst));
    }
    match run(&args, &stop) {
        Ok(report) => {
            println!("{}", report_line(&report));
            if let Some(p) = &args.stats
                && let Err(e) = std::fs::write(
                    p,
                    serde_json::to_string_pretty(&report).unwrap_or_default() + "\n",
                )
            {
                eprintln!("msr-hil bridge: cannot write {}: {e}", p.display());
                return 1;
            }
            if report["failure"].is_string() { 1 } else { 0 }
        }
        Err(e) => {
            eprintln!(
                "msr-hil bridge: {}",
                msr_shared::errors::chain_text(e.as_ref())
            );
            if e.downcast_ref::<link_error::LinkError>()
                .is_some_and(|l| matches!(l, link_error::LinkError::Endpoint { .. }))
            {
                2
            } else {
                1
            }
        }
    }
}

/// One line of what the bridge carried.
pub fn report_line(r: &serde_json::Value) -> String {
    let mut parts = Vec::new();
    if let Some(streams) = r["streams"].as_object() {
        for (leaf, s) in streams {
            let n = s["sent"].as_u64().unwrap_or(0) + s["received"].as_u64().unwrap_or(0);
            let mut t = format!("{leaf} {n}");
            if let Some(p99) = s["one_way_ns"]["p99"].as_u64() {
                t += &format!(" (p99 one-way {:.1} µs)", p99 as f64 / 1e3);
            }
            let d = s["duplicates"].as_u64().unwrap_or(0);
            if d > 0 {
                t += &format!(", {d} duplicates dropped");
            }
            let o = s["outage_dropped"].as_u64().unwrap_or(0);
            if o > 0 {
                t += &format!(", {o} lost to the outage");
            }
            parts.push(t);
        }
    }
    format!(
        "bridge ({} side, link {}): {}{}",
        r["side"].as_str().unwrap_or("?"),
        r["link"].as_str().unwrap_or("?"),
        parts.join("; "),
        r["failure"]
            .as_str()
            .map(|f| format!("; FAILED: {f}"))
            .unwrap_or_default()
    )
}

/// Runs a bridge until its local peer has come and gone, `stop` is set, or the far side
/// does not come within the peer timeout (then the report's `failure` says so). Returns
/// the report (also what `--stats` writes).
pub fn run(args: &BridgeArgs, stop: &AtomicBool) -> anyhow::Result<serde_json::Value> {
    let keys = Keys::new(&args.link)?;
    let names = ServiceNames::new(&args.instance)?;
    let side = args.side;
    // A short timer slack, so the poll pause is the pause asked for.
    // SAFETY: prctl(PR_SET_TIMERSLACK) takes a plain integer and touches no memory.
    unsafe { libc::prctl(libc::PR_SET_TIMERSLACK, 1_000 as libc::c_ulong) };
    let rt = take_rt(args.rt_priority);
    // Before the session: Zenoh's refusals are counted from its first listener on.
    let counting = admission::install();
    let session = link::open(&args.listen, &args.connect, &args.security, &keys)?;
    let shared = Arc::new(Shared::new(side, args.outage));
    let (tx, rx) = mpsc::channel::<In>();
    let zenoh_in = ZenohIn::declare(&session, &keys, side, tx)?;
    let out = start_out_thread(&session, &keys, &names, &shared, side, args.poll_us)?;
    // Live tuning: a query over the link (see `tuning`).
    let (_tuning_queryable, tuning_thread) = match side {
        Side::Plant => (
            None,
            tuning::plant_side(session.clone(), keys.clone(), names.clone(), shared.clone())?,
        ),
        Side::Controller => {
            let (q, h) = tuning::controller_side(&session, &keys, &names, shared.clone())?;
            (Some(q), h)
        }
    };
    let mut local = Local::open(args, &keys, &names)?;
    if let Some(w) = args.security.warning(&local.endpoints) {
        eprintln!("msr-hil bridge: {w}");
    }
    local.emit_security(&args.security);
    // The plant side is there at once; the controller side once its controller is.
    if side == Side::Plant {
        local.declare_token(&session)?;
    }
    println!(
        "bridge: {} side of link {:?}, instance {:?}, {}, {}, {rt}; waiting for the {} side",
        side.name(),
        keys.link(),
        names.instance(),
        local.endpoints,
        security_text(&args.security),
        side.other().name()
    );
    let served = local.serve(&rx, &session, &shared, stop);
    shared.stop.store(true, Ordering::Relaxed);
    drop(local.token.take());
    drop(local.presence.take());
    let _ = out.join();
    let _ = tuning_thread.join();
    drop(zenoh_in);
    let _ = session.close().wait();
    served?;
    let mut r = report(args, &keys, &names, &rt, &local, &shared)?;
    r["admission"] = admission_report(counting);
    Ok(r)
}

/// How the link is secured, for the bridge's first line.
fn security_text(s: &Security) -> String {
    match s {
        Security::Tls(c) => format!(
            "mutual TLS as {:?} (admits {:?} only)",
            c.common_name, c.peer_common_name
        ),
        Security::Loopback => "plain TCP on loopback".into(),
        Security::Insecure => "INSECURE plain TCP (--insecure)".into(),
    }
}

/// The report's `admission`: the peers and TLS handshakes the session refused.
fn admission_report(counting: bool) -> serde_json::Value {
    let (second, handshakes) = admission::counts();
    json!({
        "max_peers": security::MAX_PEERS,
        "counted": counting,
        "refused_second_peers": second,
        "refused_handshakes": handshakes,
        "refusals": admission::refusals(0).iter().map(|r| json!({
            "kind": r.kind.name(),
            "detail": r.detail,
            "at_ns": r.at_ns,
        })).collect::<Vec<_>>(),
    })
}

/// Puts the calling thread on SCHED_FIFO at `priority` (`None`: `--no-rt`), before any
/// other thread starts: every thread of the bridge, Zenoh's runtime included, inherits
/// the policy. Returns what the bridge got, for its first line and its report.
fn take_rt(priority: Option<u8>) -> String {
    match priority {
        Some(p) => match msr_shared::rt::set_fifo(0, p) {
            Ok(()) => format!("SCHED_FIFO {p}"),
            Err(why) => format!(
                "SCHED_OTHER: SCHED_FIFO {p} refused ({why}); the link's timing depends on what else runs"
            ),
        },
        None => "SCHED_OTHER (--no-rt)".to_string(),
    }
}

impl Shared {
    fn new(side: Side, outage: Option<Outage>) -> Self {
        Self {
            stop: AtomicBool::new(false),
            first_window_ns: AtomicU64::new(0),
            local_publishers: AtomicUsize::new(0),
            linked: AtomicBool::new(false),
            stats: Mutex::new(
                STREAMS
                    .iter()
                    .map(|s| StreamStats {
                        one_way: (s.from != side).then(Histogram::new),
                        ..Default::default()
                    })
                    .collect(),
            ),
            outage,
        }
    }
}

/// Zenoh → here: the subscribers of the far side's streams and of its liveliness, all
/// into one channel, and (controller side) the echo of `msr-hil latency`'s ping-pong.
/// Dropping it undeclares them.
struct ZenohIn {
    _streams: Vec<zenoh::pubsub::Subscriber<()>>,
    _echo: Option<zenoh::pubsub::Subscriber<()>>,
    _liveliness: zenoh::pubsub::Subscriber<()>,
}

impl ZenohIn {
    fn declare(
        session: &zenoh::Session,
        keys: &Keys,
        side: Side,
        tx: mpsc::Sender<In>,
    ) -> anyhow::Result<Self> {
        let mut streams = Vec::new();
        for (i, s) in STREAMS.iter().enumerate().filter(|(_, s)| s.from != side) {
            let tx = tx.clone();
            streams.push(
                session
                    .declare_subscriber(keys.data(s.leaf()))
                    .callback(move |sample| {
                        let _ = tx.send(In::Data(i, sample.payload().clone()));
                    })
                    .wait()
                    .map_err(link_error::zerr(format!(
                        "cannot subscribe to {}",
                        keys.data(s.leaf())
                    )))?,
            );
        }
        // The controller side answers the raw ping-pong of `msr-hil latency
        // --remote-controller` (each ping's bytes back on the pong key, from Zenoh's own
        // callback).
        let echo = if side == Side::Controller {
            let (ping, pong) = keys.ping();
            let back = link::publisher(session, pong, true, true)?;
            Some(
                session
                    .declare_subscriber(ping.clone())
                    .callback(move |sample| {
                        let _ = back.put(sample.payload().clone()).wait();
                    })
                    .wait()
                    .map_err(link_error::zerr(format!("cannot subscribe to {ping}")))?,
            )
        } else {
            None
        };
        let liveliness = session
            .liveliness()
            .declare_subscriber(keys.alive_any(side.other().name()))
            .history(true)
            .callback(move |sample| {
                let _ = tx.send(In::Peer(
                    sample.kind() == SampleKind::Put,
                    sample.key_expr().to_string(),
                ));
            })
            .wait()
            .map_err(link_error::zerr("cannot watch the far side's liveliness"))?;
        Ok(Self {
            _streams: streams,
            _echo: echo,
            _liveliness: liveliness,
        })
    }
}

/// Here → Zenoh: starts the out thread, which polls the local subscribers, once it has
/// opened them.
fn start_out_thread(
    session: &zenoh::Session,
    keys: &Keys,
    names: &ServiceNames,
    shared: &Arc<Shared>,
    side: Side,
    poll_us: u64,
) -> anyhow::Result<std::thread::JoinHandle<()>> {
    let session = session.clone();
    let keys = keys.clone();
    let names = names.clone();
    let shared = shared.clone();
    let poll = Duration::from_micros(poll_us);
    let (ready_tx, ready_rx) = mpsc::channel::<Result<(), String>>();
    let h = std::thread::Builder::new()
        .name("bridge-out".into())
        .spawn(move || out_loop(side, &session, &keys, &names, &shared, poll, ready_tx))
        .context("cannot start the bridge's out thread")?;
    match ready_rx.recv() {
        Ok(Ok(())) => Ok(h),
        Ok(Err(e)) => bail!("{e}"),
        Err(_) => bail!("the bridge's out thread ended at start"),
    }
}

/// The bridge's local end, on its main thread: the publishers of what comes in, its own
/// events (plant side), and the state of the link (the far side, the local peer).
struct Local {
    side: Side,
    keys: Keys,
    names: ServiceNames,
    layout: String,
    endpoints: String,
    peer_timeout_s: f64,
    node: iceoryx2::node::Node<msr_shared::services::Ipc>,
    /// One per stream; `None` for a stream this side sends, and for the plant side's
    /// commands while no controller is linked (the plant counts command publishers as
    /// controllers).
    sinks: Vec<Option<Box<dyn Sink>>>,
    own_events: Option<Box<dyn Sink>>,
    event_seq: u64,
    outage_events: outage::OutageEvents,
    /// Controller side: the stand-in sensor publisher while the plant side is linked.
    presence: Option<Box<dyn core::any::Any>>,
    token: Option<zenoh::liveliness::LivelinessToken>,
    peer_up: bool,
    /// Plant side: the controller's FINAL command came through (its run is over, so the
    /// far side's going next is the session's end, not a lost link).
    far_final: bool,
    peer_seen_ns: Option<u64>,
    peer_lost: u64,
    linked_after_s: Option<f64>,
    dedup: Vec<Dedup>,
    started: Instant,
    local_seen: bool,
    local_gone: Option<Instant>,
    failure: Option<String>,
    /// The refusals ([`admission`]) already said (printed, and an event each).
    refusals_said: usize,
    security: &'static str,
}

impl Local {
    fn open(args: &BridgeArgs, keys: &Keys, names: &ServiceNames) -> anyhow::Result<Self> {
        let side = args.side;
        let node = create_node(&format!("bridge-{}-{}", side.name(), names.instance()))?;
        let mut sinks: Vec<Option<Box<dyn Sink>>> = Vec::new();
        for s in STREAMS.iter() {
            let now = s.from != side && !(side == Side::Plant && s.stream == Stream::Command);
            sinks.push(if now {
                Some(ports::open_sink(&node, names, s)?)
            } else {
                None
            });
        }
        let own_events = match side {
            Side::Plant => Some(ports::open_sink(
                &node,
                names,
                &STREAMS[ports::index_of(Stream::Events)],
            )?),
            Side::Controller => None,
        };
        let endpoints = args
            .listen
            .iter()
            .map(|e| format!("listening on {e}"))
            .chain(args.connect.iter().map(|e| format!("connecting to {e}")))
            .collect::<Vec<_>>()
            .join(", ");
        Ok(Self {
            side,
            keys: keys.clone(),
            names: names.clone(),
            layout: layout_id(),
            endpoints,
            peer_timeout_s: args.peer_timeout_s,
            node,
            sinks,
            own_events,
            event_seq: 0,
            outage_events: outage::OutageEvents::new(args.outage),
            presence: None,
            token: None,
            peer_up: false,
            far_final: false,
            peer_seen_ns: None,
            peer_lost: 0,
            linked_after_s: None,
            dedup: vec![Dedup::default(); STREAMS.len()],
            started: Instant::now(),
            local_seen: false,
            local_gone: None,
            failure: None,
            refusals_said: 0,
            security: args.security.name(),
        })
    }

    /// Tells the far side this side is there (and its layout).
    fn declare_token(&mut self, session: &zenoh::Session) -> anyhow::Result<()> {
        self.token = Some(
            session
                .liveliness()
                .declare_token(self.keys.alive(self.side.name(), &self.layout))
                .wait()
                .map_err(link_error::zerr("cannot declare the bridge's liveliness"))?,
        );
        Ok(())
    }

    /// Publishes one of the bridge's own events (plant side: to the recorder).
    fn emit(&mut self, w: msr_shared::events::EventWriter) {
        if let Some(p) = &self.own_events {
            let mut e = w.finish();
            e.header.seq = self.event_seq;
            self.event_seq += 1;
            let _ = p.publish(wire_bytes::as_bytes(&e));
        }
    }

    fn link_event(&self, kind: &str, detail: &str) -> msr_shared::events::EventWriter {
        let mut w = msr_shared::events::EventWriter::new(SOURCE, kind);
        w.str("side", self.side.name())
            .str("link", self.keys.link())
            .str("detail", detail)
            .str("security", self.security);
        w
    }

    /// The link's security, as an event at start (`link-security`; `insecure` true when
    /// --insecure let plain TCP beyond loopback).
    fn emit_security(&mut self, s: &Security) {
        let peer = match s {
            Security::Tls(c) => c.peer_common_name.clone(),
            _ => String::new(),
        };
        let mut w = self.link_event("link-security", &self.endpoints.clone());
        w.bool("insecure", matches!(s, Security::Insecure))
            .str("peer_common_name", &peer);
        self.emit(w);
    }

    /// Says each refusal [`admission`] counted since the last call: a line, and an event
    /// (`peer-refused`: `refusal` = `second-peer` | `tls-handshake`, Zenoh's `detail`).
    fn say_refusals(&mut self) {
        for r in admission::refusals(self.refusals_said) {
            self.refusals_said += 1;
            let what = match r.kind {
                admission::Kind::SecondPeer => format!(
                    "a second peer (Zenoh id {}): this side has its one peer{}",
                    r.detail,
                    if self.peer_up { ", linked" } else { "" }
                ),
                admission::Kind::Handshake => {
                    format!("a peer without this link's credentials (TLS: {})", r.detail)
                }
            };
            println!("bridge: refused {what}");
            let (second, handshakes) = admission::counts();
            let mut w = self.link_event("peer-refused", &r.detail);
            w.str("refusal", r.kind.name())
                .bool("linked", self.peer_up)
                .u64("refused_second_peers", second)
                .u64("refused_handshakes", handshakes);
            self.emit(w);
        }
    }

    /// The main loop: what comes in, the far side and the local peer, until the local
    /// peer has come and gone, `stop`, or a failure (kept in `self.failure`).
    fn serve(
        &mut self,
        rx: &mpsc::Receiver<In>,
        session: &zenoh::Session,
        shared: &Shared,
        stop: &AtomicBool,
    ) -> anyhow::Result<()> {
        while !stop.load(Ordering::Relaxed) {
            match rx.recv_timeout(Duration::from_millis(20)) {
                Ok(In::Data(i, bytes)) => self.on_data(shared, i, &bytes.to_bytes()),
                Ok(In::Peer(up, key)) => {
                    let stopping = stop.load(Ordering::Relaxed);
                    self.on_peer(shared, up, &key, stopping)?;
                    if self.failure.is_some() || (stopping && !up) {
                        break;
                    }
                }
                Err(mpsc::RecvTimeoutError::Timeout) => {}
                Err(mpsc::RecvTimeoutError::Disconnected) => break,
            }
            // The outage window's edges, as fault events (plant side: to the recorder).
            let t0 = shared.first_window_ns.load(Ordering::Relaxed);
            while let Some(w) =
                self.outage_events
                    .next(t0, monotonic_ns(), self.side.name(), self.keys.link())
            {
                self.emit(w);
            }
            self.say_refusals();
            if self.local_peer_done(session, shared)? {
                break;
            }
            if let Some(f) = self.timed_out() {
                self.failure = Some(f);
                break;
            }
        }
        Ok(())
    }

    /// A message of stream `i` from the far side: admitted, checked, deduplicated,
    /// published here and counted.
    fn on_data(&mut self, shared: &Shared, i: usize, b: &[u8]) {
        let now = monotonic_ns();
        if !shared.admit(i, now) {
            return;
        }
        let Some(h) = header_of(b) else {
            shared.note(i, |s| s.errors += 1);
            return;
        };
        if STREAMS[i].how.counted && !self.dedup[i].take(h) {
            shared.note(i, |s| s.duplicates += 1);
            return;
        }
        if self.side == Side::Plant
            && STREAMS[i].stream == Stream::Command
            && wire_bytes::read::<msr_shared::wire::Command>(b)
                .is_some_and(|c| c.flags & msr_shared::wire::cmd::FINAL != 0)
        {
            self.far_final = true;
        }
        let ok = self.sinks[i].as_ref().is_some_and(|p| p.publish(b));
        shared.note(i, |s| {
            if ok {
                s.received += 1;
                if let Some(hist) = &mut s.one_way {
                    hist.record(now.saturating_sub(h.stamp_ns));
                }
            } else {
                s.errors += 1;
            }
        });
    }

    /// The far side's liveliness token came (`up`) or went; `stopping`: this bridge is
    /// being stopped (SIGINT/SIGTERM).
    fn on_peer(
        &mut self,
        shared: &Shared,
        up: bool,
        key: &str,
        stopping: bool,
    ) -> anyhow::Result<()> {
        let far = self.side.other();
        let layout = keys::token_layout(&self.layout);
        if up && key != self.keys.alive(far.name(), &self.layout) {
            self.failure = Some(format!(
                "the {} side is of another build: its layout is {:?}, this side's {layout:?}; run the same msr-hil on both hosts",
                far.name(),
                key.rsplit('/').next().unwrap_or(key),
            ));
            return Ok(());
        }
        if up && !self.peer_up {
            self.peer_up = true;
            self.far_final = false;
            shared.linked.store(true, Ordering::Relaxed);
            if self.peer_seen_ns.is_none() {
                self.peer_seen_ns = Some(monotonic_ns());
                self.linked_after_s = Some(self.started.elapsed().as_secs_f64());
            }
            println!("bridge: the {} side is linked ({key})", far.name());
            self.emit(self.link_event("link-up", key));
            match self.side {
                Side::Plant => {
                    let i = ports::index_of(Stream::Command);
                    self.sinks[i] = Some(ports::open_sink(&self.node, &self.names, &STREAMS[i])?);
                }
                Side::Controller => {
                    self.presence = Some(ports::open_plant_presence(&self.node, &self.names)?);
                }
            }
        } else if !up && self.peer_up {
            self.peer_up = false;
            shared.linked.store(false, Ordering::Relaxed);
            // The far side's going ends the session, not the link, when both were
            // stopped together, or (plant side) after the controller's last command.
            if stopping {
                println!(
                    "bridge: the {} side ended as this one stops ({key})",
                    far.name()
                );
            } else if self.far_final {
                println!(
                    "bridge: the {} side ended after its controller's last (FINAL) command ({key})",
                    far.name()
                );
                self.emit(self.link_event("link-end", key));
            } else {
                self.peer_lost += 1;
                println!("bridge: the {} side's link is gone ({key})", far.name());
                self.emit(self.link_event("link-lost", key));
            }
            match self.side {
                Side::Plant => self.sinks[1] = None,
                Side::Controller => self.presence = None,
            }
        }
        Ok(())
    }

    /// The local peer: seen (the controller side then tells the far side it is there),
    /// or gone for [`LINGER`] (true: the bridge's work is done).
    fn local_peer_done(
        &mut self,
        session: &zenoh::Session,
        shared: &Shared,
    ) -> anyhow::Result<bool> {
        if shared.local_publishers.load(Ordering::Relaxed) > 0 {
            if !self.local_seen && self.side == Side::Controller {
                self.declare_token(session)?;
            }
            self.local_seen = true;
            self.local_gone = None;
        } else if self.local_seen {
            let t = *self.local_gone.get_or_insert_with(Instant::now);
            return Ok(t.elapsed() >= LINGER);
        }
        Ok(false)
    }

    /// The failure of a far side that never came within the peer timeout.
    fn timed_out(&self) -> Option<String> {
        if self.peer_seen_ns.is_some()
            || self.started.elapsed().as_secs_f64() <= self.peer_timeout_s
        {
            return None;
        }
        let far = self.side.other();
        Some(format!(
            "no {} side answered within {} s ({}): is `msr-hil {}` running there on the same --link {:?}, and the endpoint reachable?",
            far.name(),
            msr_shared::clock::secs_text(self.peer_timeout_s),
            self.endpoints,
            match far {
                Side::Controller => "bridge --side controller",
                Side::Plant => "run --remote-controller",
            },
            self.keys.link()
        ))
    }
}

/// The bridge's report: per stream its counts and one-way times, and the link's story.
fn report(
    args: &BridgeArgs,
    keys: &Keys,
    names: &ServiceNames,
    rt: &str,
    local: &Local,
    shared: &Shared,
) -> anyhow::Result<serde_json::Value> {
    let stats = shared
        .stats
        .lock()
        .map_err(|_| anyhow::anyhow!("stats lock"))?;
    let mut streams = serde_json::Map::new();
    for (s, st) in STREAMS.iter().zip(stats.iter()) {
        streams.insert(
            s.leaf().to_string(),
            json!({
                "direction": if s.from == args.side { "out" } else { "in" },
                "sent": st.sent,
                "received": st.received,
                "duplicates": st.duplicates,
                "outage_dropped": st.outage_dropped,
                "errors": st.errors,
                "one_way_ns": st.one_way.as_ref().filter(|h| h.count() > 0).map(|h| h.percentiles()),
            }),
        );
    }
    Ok(json!({
        "side": args.side.name(),
        "link": keys.link(),
        "instance": names.instance(),
        "layout": local.layout,
        "rt": rt,
        "linked_after_s": local.linked_after_s,
        "links_lost": local.peer_lost,
        "outage": args.outage.map(|o| json!({"at_s": o.at_s, "duration_s": o.duration_s})),
        "security": args.security.report(),
        "streams": streams,
        "failure": local.failure,
    }))
}

/// One outgoing stream: its index in [`STREAMS`], local subscriber and Zenoh publisher.
type Out = (usize, Box<dyn Source>, zenoh::pubsub::Publisher<'static>);

/// The out thread: polls the local subscribers of this side's streams and puts each
/// message on its Zenoh key; counts the local peer's publishers for the main thread.
fn out_loop(
    side: Side,
    session: &zenoh::Session,
    keys: &Keys,
    names: &ServiceNames,
    shared: &Shared,
    poll: Duration,
    ready: mpsc::Sender<Result<(), String>>,
) {
    let setup = || -> anyhow::Result<_> {
        let node = create_node(&format!("bridge-{}-out-{}", side.name(), names.instance()))?;
        let mut outs = Vec::new();
        for (i, s) in STREAMS.iter().enumerate().filter(|(_, s)| s.from == side) {
            let src = ports::open_source(&node, names, s)?;
            let p = link::publisher(session, keys.data(s.leaf()), s.how.hot, s.how.droppable)?;
            outs.push((i, src, p));
        }
        Ok((node, outs))
    };
    let (_node, outs): (_, Vec<Out>) = match setup() {
        Ok(x) => {
            let _ = ready.send(Ok(()));
            x
        }
        Err(e) => {
            let _ = ready.send(Err(msr_shared::errors::chain_text(e.as_ref())));
            return;
        }
    };
    let peer = local_peer(side);
    let mut last_count = Instant::now() - Duration::from_secs(1);
    // Events read before the far side linked, sent once it has (at most EARLY_EVENTS).
    let mut early: Vec<Vec<u8>> = Vec::new();
    let events = Some(ports::index_of(Stream::Events));
    while !shared.stop.load(Ordering::Relaxed) {
        let mut any = 0;
        let linked = shared.linked.load(Ordering::Relaxed);
        if linked
            && !early.is_empty()
            && let Some((i, _, p)) = outs.iter().find(|(i, _, _)| Some(*i) == events)
        {
            for b in early.drain(..) {
                let ok = p.put(b).wait().is_ok();
                shared.note(*i, |s| if ok { s.sent += 1 } else { s.errors += 1 });
            }
        }
        for (i, src, p) in &outs {
            if !linked && Some(*i) == events {
                any += src.drain(&mut |b| {
                    if early.len() < EARLY_EVENTS {
                        early.push(b.to_vec());
                    }
                });
                continue;
            }
            any += src.drain(&mut |b| {
                if !shared.admit(*i, monotonic_ns()) {
                    return;
                }
                let ok = p.put(b).wait().is_ok();
                shared.note(*i, |s| if ok { s.sent += 1 } else { s.errors += 1 });
            });
        }
        if last_count.elapsed() >= Duration::from_millis(5) {
            last_count = Instant::now();
            if let Some((_, src, _)) = outs.iter().find(|(i, _, _)| *i == peer) {
                shared
                    .local_publishers
                    .store(src.publishers(), Ordering::Relaxed);
            }
        }
        if any == 0 {
            std::thread::sleep(poll);
        }
    }
}

/// The raw Zenoh ping-pong over a link: `pings` round trips of a command-sized message
/// to the controller-side bridge behind `endpoint` (which echoes them), one at a time,
/// secured as the plant side's link (`security`; the bridge admits it as its one peer
/// while it waits for the plant side).
/// Returns the round-trip times, ns. Waits up to `timeout_s` for the first answer.
pub fn ping_pong(
    endpoint: &str,
    link_name: &str,
    security: &Security,
    pings: u64,
    timeout_s: f64,
) -> anyhow::Result<Histogram> {
    let keys = Keys::new(link_name)?;
    let session = link::open(&[], &[endpoint.to_string()], security, &keys)?;
    let (ping, pong) = keys.ping();
    let p = link::publisher(&session, ping, true, true)?;
    let (tx, rx) = mpsc::channel::<u64>();
    let _sub = session
        .declare_subscriber(pong.clone())
        .callback(move |sample| {
            let b = sample.payload().to_bytes();
            if let Some(h) = header_of(&b) {
                let _ = tx.send(h.seq);
            }
        })
        .wait()
        .map_err(link_error::zerr(format!("cannot subscribe to {pong}")))?;
    let mut msg = msr_shared::wire::Command::default();
    let send = |seq: u64, msg: &mut msr_shared::wire::Command| {
        msg.header.seq = seq;
        msg.header.stamp_ns = monotonic_ns();
        p.put(wire_bytes::as_bytes(msg)).wait().is_ok()
    };
    // The first answer: the far side is there (retried every 100 ms).
    let t = Instant::now();
    let mut seq = u64::MAX / 2;
    loop {
        send(seq, &mut msg);
        if let Ok(s) = rx.recv_timeout(Duration::from_millis(100))
            && s == seq
        {
            break;
        }
        if t.elapsed().as_secs_f64() > timeout_s {
            bail!(
                "no controller-side bridge answered the ping on {endpoint} (link {link_name:?}) within {} s",
                msr_shared::clock::secs_text(timeout_s)
            );
        }
        seq += 1;
    }
    while rx.try_recv().is_ok() {}
    let mut h = Histogram::new();
    let mut lost = 0u64;
    for i in 0..pings {
        let t0 = monotonic_ns();
        if !send(i, &mut msg) {
            lost += 1;
            continue;
        }
        loop {
            match rx.recv_timeout(Duration::from_secs(1)) {
                Ok(s) if s == i => {
                    h.record(monotonic_ns() - t0);
                    break;
                }
                Ok(_) => {}
                Err(_) => {
                    lost += 1;
                    break;
                }
            }
        }
    }
    if lost > 0 {
        eprintln!("msr-hil latency: {lost} of {pings} Zenoh pings got no answer within 1 s");
    }
    let _ = session.close().wait();
    Ok(h)
}

#[cfg(test)]
mod tests {
    use super::*;

    /// Every stream but the windows is recorded on the plant side, where a gap fails the
    /// run: only the windows may be dropped on congestion.
    #[test]
    fn only_the_register_windows_may_be_dropped_on_congestion() {
        let droppable: Vec<_> = STREAMS
            .iter()
            .filter(|s| s.how.droppable)
            .map(|s| s.leaf())
            .collect();
        assert_eq!(droppable, ["sensor-window"]);
    }

    #[test]
    fn a_bad_rt_priority_is_refused_naming_what_is_allowed() {
        use clap::Parser;
        #[derive(clap::Parser)]
        struct Cli {
            #[command(flatten)]
            b: BridgeCli,
        }
        let parse = |extra: &[&str]| {
            let mut a = vec!["x", "--side", "plant", "--instance", "i", "--listen"];
            a.push("tcp/127.0.0.1:7447");
            a.extend_from_slice(extra);
            BridgeArgs::from_cli(&Cli::parse_from(a).b)
        };
        assert_eq!(parse(&[]).unwrap().rt_priority, Some(RT_PRIORITY));
        assert_eq!(parse(&["--no-rt"]).unwrap().rt_priority, None);
        let e = parse(&["--rt-priority", "0"]).unwrap_err().to_string();
        assert!(e.contains("allowed: 1 to 99"), "{e}");
    }

    #[test]
    fn outages_are_parsed_and_bad_ones_name_what_is_allowed() {
        assert_eq!(
            Outage::parse("1:0.25").unwrap(),
            Outage {
                at_s: 1.0,
                duration_s: 0.25
            }
        );
        for bad in ["1", "x:1", "1:0", "-1:1", "1:inf"] {
            let e = Outage::parse(bad).unwrap_err().to_string();
            assert!(e.contains("allowed: AT:DUR"), "{bad}: {e}");
        }
    }
}
