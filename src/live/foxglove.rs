//! A live stream of a running bench for the Foxglove app: the Foxglove WebSocket protocol
//! (subprotocol `foxglove.websocket.v1`) on a loopback port.
//!
//! On connect a client gets `serverInfo` and an `advertise` of three channels with the
//! same schemas and encodings as `run.mcap` (`ros2msg`/`cdr` for `/msr/controller` and
//! `/msr/plant`, JSON for `/msr/events`); after `subscribe` it receives binary message
//! frames: opcode `0x01`, u32 subscription id, u64 timestamp (the header's
//! CLOCK_MONOTONIC stamp, as in the MCAP), payload. `unsubscribe` stops a subscription.
//! One thread serves every client with non-blocking sockets; a client that cannot keep up
//! loses messages (its write buffer is bounded), the bench never waits for it.
//!
//! The server has the protocol's `parameters` and `parametersSubscribe` capabilities: the
//! gains and torque limits of the running controller, read and changed through its
//! live-tuning service ([`super::parameters`]). Close handshakes are answered
//! ([`super::connection`]).

/// Prints a line to stdout, ignoring a closed pipe (`| head`) instead of panicking.
macro_rules! say {
    ($($t:tt)*) => {{
        use std::io::Write as _;
        let _ = writeln!(std::io::stdout(), $($t)*);
    }};
}

use super::connection::{Connection, Queued, State};
use super::parameters::{TuningWorker, parameter, parameter_values};
use super::{TapSink, Taps, is_final};
use crate::recording::mcap_io::cdr::CdrWriter;
use crate::recording::mcap_io::schemas::{
    CDR, CdrMessage, EVENT_SCHEMA, EVENT_SCHEMA_NAME, JSON, JSONSCHEMA, ROS2MSG,
};
use crate::recording::run_data::topics;
use anyhow::Context;
use msr_shared::seconds::{Seconds, VALUE_NAME};
use msr_shared::wire::{ControllerTelemetry, EventRecord, PlantTruth};
use serde_json::{Value, json};
use std::net::{Ipv4Addr, SocketAddr, TcpListener, TcpStream};
use std::sync::Arc;
use std::sync::atomic::{AtomicBool, Ordering};
use std::thread::JoinHandle;
use std::time::{Duration, Instant};
use tungstenite::Message;
use tungstenite::handshake::server::{ErrorResponse, Request, Response};
use tungstenite::protocol::WebSocketConfig;

/// The WebSocket subprotocol of the Foxglove WebSocket protocol.
pub const SUBPROTOCOL: &str = "foxglove.websocket.v1";
/// Opcode of a binary message-data frame.
pub const OP_MESSAGE_DATA: u8 = 0x01;
/// Channel ids advertised: controller telemetry, plant truth, events.
pub const CHANNELS: [(u32, &str); 3] = [
    (1, topics::CONTROLLER),
    (2, topics::PLANT),
    (3, topics::EVENTS),
];
/// Largest write backlog per client before messages are dropped, bytes.
pub const MAX_CLIENT_BACKLOG: usize = 16 << 20;

/// Command line of `msr-hil live`.
#[derive(Debug, clap::Args)]
pub struct LiveCli {
    /// Bench instance to stream (`msr-hil run --instance NAME`).
    #[arg(long)]
    pub instance: String,
    /// Loopback TCP port for the Foxglove WebSocket (open ws://127.0.0.1:PORT in Foxglove).
    #[arg(long, default_value_t = 8765)]
    pub port: u16,
    /// Seconds to wait for the bench instance to appear (its services); the server
    /// announces its address once the bench is found.
    #[arg(long, value_name = VALUE_NAME, default_value = "30", allow_negative_numbers = true,
          value_parser = WAIT)]
    pub wait: Duration,
}

/// `live --wait`: up to a day.
const WAIT: Seconds = Seconds::positive(86_400.0);

/// The capabilities the server advertises in `serverInfo`.
pub const CAPABILITIES: [&str; 2] = ["parameters", "parametersSubscribe"];

/// The `advertise` message of the three channels.
pub fn advertise() -> Value {
    let ch = |id: u32, topic: &str, enc: &str, name: &str, schema: String, senc: &str| {
        json!({"id": id, "topic": topic, "encoding": enc, "schemaName": name,
               "schema": schema, "schemaEncoding": senc})
    };
    json!({"op": "advertise", "channels": [
        ch(1, topics::CONTROLLER, CDR, ControllerTelemetry::SCHEMA_NAME,
           ControllerTelemetry::schema(), ROS2MSG),
        ch(2, topics::PLANT, CDR, PlantTruth::SCHEMA_NAME, PlantTruth::schema(), ROS2MSG),
        ch(3, topics::EVENTS, JSON, EVENT_SCHEMA_NAME, EVENT_SCHEMA.to_string(), JSONSCHEMA),
    ]})
}

/// A binary message-data frame.
pub fn message_frame(subscription: u32, timestamp_ns: u64, payload: &[u8]) -> Vec<u8> {
    let mut f = Vec::with_capacity(13 + payload.len());
    f.push(OP_MESSAGE_DATA);
    f.extend_from_slice(&subscription.to_le_bytes());
    f.extend_from_slice(&timestamp_ns.to_le_bytes());
    f.extend_from_slice(payload);
    f
}

/// Counters of a serving session.
#[derive(Debug, Clone, Copy, Default, PartialEq, Eq)]
pub struct LiveStats {
    /// Clients that connected.
    pub clients: u64,
    /// Message frames queued to clients.
    pub sent: u64,
    /// Message frames not sent because a client's send backlog
    /// ([`MAX_CLIENT_BACKLOG`]) was full: it read more slowly than the bench produced.
    pub dropped: u64,
    /// Parameter requests (get and set) answered.
    pub parameter_requests: u64,
    /// CPU time of the serving thread (draining the bench's services, encoding, sending),
    /// ns: what the live view costs the box, beside the client's own.
    pub cpu_ns: u64,
}

impl LiveStats {
    /// The counters as a sentence: `2 client(s), 1234 messages sent, 0 messages dropped
    /// (...)`.
    pub fn text(&self) -> String {
        format!(
            "{} client(s), {} messages sent, {} messages dropped (not sent because a \
             client's {} MiB send backlog was full: it read too slowly), {} parameter \
             request(s); server thread CPU {} ms",
            self.clients,
            self.sent,
            self.dropped,
            MAX_CLIENT_BACKLOG >> 20,
            self.parameter_requests,
            self.cpu_ns / 1_000_000
        )
    }
}

struct Fanout<'a> {
    clients: &'a mut Vec<Connection>,
    buf: CdrWriter,
    stats: &'a mut LiveStats,
    ended: bool,
}

impl Fanout<'_> {
    fn send(&mut self, channel: u32, stamp: u64, payload: &[u8]) {
        for c in self.clients.iter_mut() {
            let ids: Vec<u32> = c
                .subs
                .iter()
                .filter(|(_, ch)| **ch == channel)
                .map(|(id, _)| *id)
                .collect();
            for id in ids {
                match c.send_frame(message_frame(id, stamp, payload)) {
                    Queued::Sent => self.stats.sent += 1,
                    Queued::BacklogFull => self.stats.dropped += 1,
                    Queued::Closed => {}
                }
            }
        }
    }
    fn wanted(&self, channel: u32) -> bool {
        self.clients
            .iter()
            .any(|c| c.is_open() && c.subs.values().any(|ch| *ch == channel))
    }
}

impl TapSink for Fanout<'_> {
    fn controller(&mut self, t: &ControllerTelemetry) {
        if is_final(t.status) {
            self.ended = true;
        }
        if self.wanted(1) {
            t.encode(&mut self.buf);
            let b = std::mem::take(&mut self.buf);
            self.send(1, t.header.stamp_ns, b.bytes());
            self.buf = b;
        }
    }
    fn plant(&mut self, p: &PlantTruth) {
        if self.wanted(2) {
            p.encode(&mut self.buf);
            let b = std::mem::take(&mut self.buf);
            self.send(2, p.header.stamp_ns, b.bytes());
            self.buf = b;
        }
    }
    fn event(&mut self, e: &EventRecord) {
        // A tuning change (from Foxglove or `msr-hil tune`): tell the clients subscribed to
        // those parameters' updates.
        if let Ok(v) = serde_json::from_str::<Value>(e.text())
            && let Some((_, changes)) = super::parameters::tuning_event_changes(&v)
        {
            for c in self.clients.iter_mut().filter(|c| c.is_open()) {
                let mine: Vec<Value> = changes
                    .iter()
                    .filter(|(n, _)| c.param_subs.contains(n))
                    .map(|(n, v)| parameter(n, *v))
                    .collect();
                if !mine.is_empty() {
                    c.send_json(&parameter_values(mine, None));
                }
            }
        }
        if self.wanted(3) {
            self.send(3, e.header.stamp_ns, e.text().as_bytes());
        }
    }
}

/// The `serverInfo` message.
pub fn server_info(instance: &str) -> Value {
    json!({"op": "serverInfo", "name": format!("msr-hil {instance}"),
        "capabilities": CAPABILITIES, "supportedEncodings": [],
        "metadata": {"instance": instance},
        "sessionId": format!("{instance}-{}", msr_shared::clock::monotonic_ns())})
}

fn handshake(stream: TcpStream, instance: &str, id: u64) -> anyhow::Result<Connection> {
    stream.set_nonblocking(false)?;
    stream.set_read_timeout(Some(Duration::from_secs(2)))?;
    stream.set_nodelay(true)?;
    let callback = |req: &Request, mut resp: Response| -> Result<Response, ErrorResponse> {
        let offered = req
            .headers()
            .get_all("Sec-WebSocket-Protocol")
            .iter()
            .filter_map(|v| v.to_str().ok())
            .any(|v| v.split(',').any(|p| p.trim() == SUBPROTOCOL));
        if offered {
            resp.headers_mut().insert(
                "Sec-WebSocket-Protocol",
                tungstenite::http::HeaderValue::from_static(SUBPROTOCOL),
            );
        }
        Ok(resp)
    };
    let config = WebSocketConfig::default().max_write_buffer_size(MAX_CLIENT_BACKLOG);
    let mut ws = tungstenite::accept_hdr_with_config(stream, callback, Some(config))
        .map_err(|e| anyhow::anyhow!("WebSocket handshake failed: {e}"))?;
    ws.get_mut().set_read_timeout(None)?;
    ws.send(Message::text(server_info(instance).to_string()))?;
    ws.send(Message::text(advertise().to_string()))?;
    ws.get_mut().set_nonblocking(true)?;
    Ok(Connection::new(id, ws))
}

/// Binds the loopback port (127.0.0.1 only).
pub fn bind(port: u16) -> anyhow::Result<TcpListener> {
    let addr = SocketAddr::from((Ipv4Addr::LOCALHOST, port));
    let l = TcpListener::bind(addr).with_context(|| format!("cannot listen on {addr}"))?;
    l.set_nonblocking(true)?;
    Ok(l)
}

/// How a serving session ends.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum EndOn {
    /// When `stop` is set (the bench's own server: the bench stops it after the run).
    Stop,
    /// When the run ends (its final status, or its controller gone), or `stop` is set.
    RunEnd,
}

/// Serves `listener` with the data of `taps` (bench `instance`) until `end` says so.
/// `subscribed` is set once a client has subscribed to a channel. The clients are closed
/// with code 1000 when the run ended, 1001 ("going away") when the server was stopped
/// otherwise.
pub fn serve(
    listener: TcpListener,
    mut taps: Taps,
    instance: &str,
    stop: &AtomicBool,
    end: EndOn,
    subscribed: &AtomicBool,
) -> anyhow::Result<LiveStats> {
    let cpu0 = msr_shared::clock::thread_cpu_ns();
    let mut clients: Vec<Connection> = Vec::new();
    let mut stats = LiveStats::default();
    let mut buf = CdrWriter::with_capacity(1024);
    let mut ended_at: Option<Instant> = None;
    let mut next_id = 1u64;
    let worker = TuningWorker::start(instance).context("cannot start the parameters thread")?;
    let known = |ch: u64| CHANNELS.iter().any(|c| u64::from(c.0) == ch);
    while !stop.load(Ordering::Relaxed) {
        loop {
            match listener.accept() {
                Ok((s, _)) => match handshake(s, instance, next_id) {
                    Ok(c) => {
                        next_id += 1;
                        stats.clients += 1;
                        clients.push(c);
                    }
                    Err(e) => eprintln!(
                        "msr-hil live: {}",
                        msr_shared::errors::chain_text(e.as_ref())
                    ),
                },
                Err(e) if e.kind() == std::io::ErrorKind::WouldBlock => break,
                Err(e) => {
                    eprintln!("msr-hil live: accept failed: {e}");
                    break;
                }
            }
        }
        for c in clients.iter_mut() {
            if c.is_open() {
                for job in c.poll_read(known) {
                    worker.submit(job);
                }
            } else {
                c.progress_close();
            }
            if !c.subs.is_empty() {
                subscribed.store(true, Ordering::Relaxed);
            }
        }
        while let Some(a) = worker.try_answer() {
            stats.parameter_requests += 1;
            if let Some(c) = clients.iter_mut().find(|c| c.id == a.client) {
                for m in &a.messages {
                    c.send_json(m);
                }
            }
        }
        let mut fan = Fanout {
            clients: &mut clients,
            buf: std::mem::take(&mut buf),
            stats: &mut stats,
            ended: false,
        };
        taps.drain(&mut fan)?;
        let ended = fan.ended;
        buf = fan.buf;
        for c in clients.iter_mut() {
            c.flush();
        }
        clients.retain(|c| c.state != State::Gone);
        if (ended || taps.controller_gone()) && ended_at.is_none() {
            ended_at = Some(Instant::now());
        }
        // Half a second for the last samples of the run to come through.
        if end == EndOn::RunEnd
            && ended_at.is_some_and(|t| t.elapsed() > Duration::from_millis(500))
        {
            break;
        }
        std::thread::sleep(Duration::from_millis(5));
    }
    // Whatever is queued goes out before the close frame.
    let reason = if ended_at.is_some() {
        "the run has ended"
    } else {
        "the server is stopping"
    };
    for c in clients.iter_mut() {
        c.start_close(ended_at.is_none(), reason);
    }
    while clients.iter().any(|c| c.state != State::Gone) {
        for c in clients.iter_mut() {
            c.progress_close();
        }
        clients.retain(|c| c.state != State::Gone);
        std::thread::sleep(Duration::from_millis(2));
    }
    stats.cpu_ns = msr_shared::clock::thread_cpu_ns().saturating_sub(cpu0);
    Ok(stats)
}

/// A live server on its own thread (`msr-hil run --live PORT`); stops on drop.
#[derive(Debug)]
pub struct LiveServer {
    stop: Arc<AtomicBool>,
    subscribed: Arc<AtomicBool>,
    handle: Option<JoinHandle<anyhow::Result<LiveStats>>>,
    /// The bound address.
    pub addr: SocketAddr,
}

impl LiveServer {
    /// Binds `port` on 127.0.0.1 now (so a busy port is reported at once) and serves
    /// `instance` from a thread, which subscribes before this returns (the bench's
    /// services exist: the recorder created them).
    pub fn spawn(instance: &str, listener: TcpListener) -> anyhow::Result<Self> {
        let addr = listener.local_addr()?;
        let stop = Arc::new(AtomicBool::new(false));
        let subscribed = Arc::new(AtomicBool::new(false));
        let (s, sub, inst) = (stop.clone(), subscribed.clone(), instance.to_string());
        let (ready_tx, ready_rx) = std::sync::mpsc::channel::<Result<(), String>>();
        let handle = std::thread::Builder::new().name("live".into()).spawn(
            move || -> anyhow::Result<LiveStats> {
                let taps = match Taps::open(&inst, "live", Duration::from_secs(5), &s) {
                    Ok(t) => {
                        let _ = ready_tx.send(Ok(()));
                        t
                    }
                    Err(e) => {
                        let _ = ready_tx.send(Err(format!("{e:#}")));
                        return Err(e);
                    }
                };
                serve(listener, taps, &inst, &s, EndOn::Stop, &sub)
            },
        )?;
        match ready_rx.recv() {
            Ok(Ok(())) => {}
            Ok(Err(e)) => anyhow::bail!("the live server cannot subscribe: {e}"),
            Err(_) => anyhow::bail!("the live server thread ended before it subscribed"),
        }
        Ok(Self {
            stop,
            subscribed,
            handle: Some(handle),
            addr,
        })
    }

    /// Waits up to `timeout` for a client to subscribe to a channel (or until `interrupt`
    /// is set). True when one did.
    pub fn wait_for_subscriber(&self, timeout: Duration, interrupt: &AtomicBool) -> bool {
        let start = Instant::now();
        while start.elapsed() < timeout && !interrupt.load(Ordering::Relaxed) {
            if self.subscribed.load(Ordering::Relaxed) {
                return true;
            }
            std::thread::sleep(Duration::from_millis(10));
        }
        self.subscribed.load(Ordering::Relaxed)
    }

    /// Stops the server (its clients get close code 1000, "the run has ended") and
    /// returns its counters.
    pub fn stop(mut self) -> anyhow::Result<LiveStats> {
        self.stop.store(true, Ordering::Relaxed);
        match self.handle.take().map(|h| h.join()) {
            Some(Ok(r)) => r,
            Some(Err(_)) => anyhow::bail!("the live server thread panicked"),
            None => Ok(LiveStats::default()),
        }
    }
}

impl Drop for LiveServer {
    fn drop(&mut self) {
        self.stop.store(true, Ordering::Relaxed);
        if let Some(h) = self.handle.take() {
            let _ = h.join();
        }
    }
}

/// `msr-hil live` entry point. Returns the exit code.
pub fn main(cli: &LiveCli, stop: Arc<AtomicBool>) -> u8 {
    let r = (|| -> anyhow::Result<LiveStats> {
        // The port first, so a busy one is said at once; announced once the bench is found.
        let l = bind(cli.port)?;
        say!(
            "live: waiting up to {} s for bench instance {:?} (`msr-hil run --instance {}`)...",
            msr_shared::clock::secs_text(cli.wait.as_secs_f64()),
            cli.instance,
            cli.instance
        );
        let taps = Taps::open(&cli.instance, "live", cli.wait, &stop)?;
        say!(
            "live: Foxglove WebSocket on ws://{}, streaming bench instance {:?} ({}); Ctrl-C \
             to stop",
            l.local_addr()?,
            cli.instance,
            if taps.relayed() {
                "realtime, through the viewers' relay"
            } else {
                "its own services"
            }
        );
        let never = AtomicBool::new(false);
        serve(l, taps, &cli.instance, &stop, EndOn::RunEnd, &never)
    })();
    match r {
        Ok(s) => {
            let why = if stop.load(Ordering::Relaxed) {
                "interrupted"
            } else {
                "the run has ended"
            };
            say!("live: stopped ({why}); {}", s.text());
            0
        }
        Err(e) => {
            eprintln!(
                "msr-hil live: {}",
                msr_shared::errors::chain_text(e.as_ref())
            );
            2
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn frames_and_advertise_follow_the_protocol() {
        let f = message_frame(5, 0x0102_0304_0506_0708, &[9, 9]);
        assert_eq!(f[0], OP_MESSAGE_DATA);
        assert_eq!(&f[1..5], &5u32.to_le_bytes());
        assert_eq!(&f[5..13], &0x0102_0304_0506_0708u64.to_le_bytes());
        assert_eq!(&f[13..], &[9, 9]);
        let a = advertise();
        let ch = a["channels"].as_array().expect("channels");
        assert_eq!(ch.len(), CHANNELS.len());
        for (c, (id, topic)) in ch.iter().zip(CHANNELS) {
            assert_eq!(
                (c["id"].as_u64(), c["topic"].as_str()),
                (Some(id as u64), Some(topic))
            );
        }
        assert_eq!(ch[1]["schema"], PlantTruth::schema());
        let info = server_info("x");
        assert_eq!(
            info["capabilities"],
            json!(["parameters", "parametersSubscribe"])
        );
        assert!(
            LiveStats::default()
                .text()
                .contains("0 messages dropped (not sent because")
        );
    }
}
