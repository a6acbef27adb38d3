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

/// Prints a line to stdout, ignoring a closed pipe (`| head`) instead of panicking.
macro_rules! say {
    ($($t:tt)*) => {{
        use std::io::Write as _;
        let _ = writeln!(std::io::stdout(), $($t)*);
    }};
}

use super::{TapSink, Taps, is_final};
use crate::mcap_io::cdr::CdrWriter;
use crate::mcap_io::schemas::{
    CDR, CdrMessage, EVENT_SCHEMA, EVENT_SCHEMA_NAME, JSON, JSONSCHEMA, ROS2MSG,
};
use crate::run_data::topics;
use anyhow::Context;
use msr_shared::wire::{ControllerTelemetry, EventRecord, PlantTruth};
use serde_json::{Value, json};
use std::collections::HashMap;
use std::net::{Ipv4Addr, SocketAddr, TcpListener, TcpStream};
use std::sync::Arc;
use std::sync::atomic::{AtomicBool, Ordering};
use std::thread::JoinHandle;
use std::time::{Duration, Instant};
use tungstenite::handshake::server::{ErrorResponse, Request, Response};
use tungstenite::protocol::WebSocketConfig;
use tungstenite::{Message, WebSocket};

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
    /// Seconds to wait for the bench to appear.
    #[arg(long, default_value_t = 30.0)]
    pub wait: f64,
}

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

struct Client {
    ws: WebSocket<TcpStream>,
    /// subscription id → channel id
    subs: HashMap<u32, u32>,
    alive: bool,
}

impl Client {
    fn write(&mut self, m: Message) -> bool {
        match self.ws.write(m) {
            Ok(()) => true,
            Err(tungstenite::Error::Io(e)) if e.kind() == std::io::ErrorKind::WouldBlock => true,
            Err(tungstenite::Error::WriteBufferFull(_)) => false,
            Err(_) => {
                self.alive = false;
                false
            }
        }
    }

    fn handle_text(&mut self, text: &str) {
        let Ok(v) = serde_json::from_str::<Value>(text) else {
            return;
        };
        match v["op"].as_str() {
            Some("subscribe") => {
                for s in v["subscriptions"].as_array().into_iter().flatten() {
                    if let (Some(id), Some(ch)) = (s["id"].as_u64(), s["channelId"].as_u64())
                        && CHANNELS.iter().any(|c| u64::from(c.0) == ch)
                    {
                        self.subs.insert(id as u32, ch as u32);
                    }
                }
            }
            Some("unsubscribe") => {
                for id in v["subscriptionIds"].as_array().into_iter().flatten() {
                    if let Some(id) = id.as_u64() {
                        self.subs.remove(&(id as u32));
                    }
                }
            }
            _ => {}
        }
    }

    fn poll_read(&mut self) {
        loop {
            match self.ws.read() {
                Ok(Message::Text(t)) => self.handle_text(t.as_str()),
                Ok(Message::Close(_)) => {
                    self.alive = false;
                    return;
                }
                Ok(_) => {}
                Err(tungstenite::Error::Io(e)) if e.kind() == std::io::ErrorKind::WouldBlock => {
                    return;
                }
                Err(_) => {
                    self.alive = false;
                    return;
                }
            }
        }
    }
}

/// Counters of a serving session.
#[derive(Debug, Clone, Copy, Default, PartialEq, Eq)]
pub struct LiveStats {
    /// Clients that connected.
    pub clients: u64,
    /// Message frames queued to clients.
    pub sent: u64,
    /// Message frames dropped because a client's backlog was full.
    pub dropped: u64,
}

struct Fanout<'a> {
    clients: &'a mut Vec<Client>,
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
                if c.write(Message::binary(message_frame(id, stamp, payload))) {
                    self.stats.sent += 1;
                } else {
                    self.stats.dropped += 1;
                }
            }
        }
    }
    fn wanted(&self, channel: u32) -> bool {
        self.clients
            .iter()
            .any(|c| c.subs.values().any(|ch| *ch == channel))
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
        if self.wanted(3) {
            self.send(3, e.header.stamp_ns, e.text().as_bytes());
        }
    }
}

fn handshake(stream: TcpStream, instance: &str) -> anyhow::Result<Client> {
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
    let info = json!({"op": "serverInfo", "name": format!("msr-hil {instance}"),
        "capabilities": [], "supportedEncodings": [], "metadata": {"instance": instance},
        "sessionId": format!("{instance}-{}", msr_shared::clock::monotonic_ns())});
    ws.send(Message::text(info.to_string()))?;
    ws.send(Message::text(advertise().to_string()))?;
    ws.get_mut().set_nonblocking(true)?;
    Ok(Client {
        ws,
        subs: HashMap::new(),
        alive: true,
    })
}

/// Binds the loopback port (127.0.0.1 only).
pub fn bind(port: u16) -> anyhow::Result<TcpListener> {
    let addr = SocketAddr::from((Ipv4Addr::LOCALHOST, port));
    let l = TcpListener::bind(addr).with_context(|| format!("cannot listen on {addr}"))?;
    l.set_nonblocking(true)?;
    Ok(l)
}

/// Serves `listener` with the data of `instance` until `stop` is set, or (with
/// `exit_on_end`) until the run ends.
pub fn serve(
    listener: TcpListener,
    instance: &str,
    stop: &AtomicBool,
    exit_on_end: bool,
    wait: Duration,
) -> anyhow::Result<LiveStats> {
    let mut taps = Taps::open(instance, "live", wait, stop)?;
    let mut clients: Vec<Client> = Vec::new();
    let mut stats = LiveStats::default();
    let mut buf = CdrWriter::with_capacity(1024);
    let mut ended_at: Option<Instant> = None;
    while !stop.load(Ordering::Relaxed) {
        loop {
            match listener.accept() {
                Ok((s, _)) => match handshake(s, instance) {
                    Ok(c) => {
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
            c.poll_read();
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
            match c.ws.flush() {
                Ok(()) => {}
                Err(tungstenite::Error::Io(e)) if e.kind() == std::io::ErrorKind::WouldBlock => {}
                Err(_) => c.alive = false,
            }
        }
        clients.retain(|c| c.alive);
        if (ended || taps.controller_gone()) && ended_at.is_none() {
            ended_at = Some(Instant::now());
        }
        if exit_on_end && ended_at.is_some_and(|t| t.elapsed() > Duration::from_millis(500)) {
            break;
        }
        std::thread::sleep(Duration::from_millis(5));
    }
    for c in clients.iter_mut() {
        let _ = c.ws.close(None);
        let _ = c.ws.flush();
    }
    Ok(stats)
}

/// A live server on its own thread (`msr-hil run --live PORT`); stops on drop.
#[derive(Debug)]
pub struct LiveServer {
    stop: Arc<AtomicBool>,
    handle: Option<JoinHandle<anyhow::Result<LiveStats>>>,
    /// The bound address.
    pub addr: SocketAddr,
}

impl LiveServer {
    /// Binds `port` on 127.0.0.1 now (so a busy port is reported at once) and serves
    /// `instance` from a thread.
    pub fn spawn(instance: &str, port: u16) -> anyhow::Result<Self> {
        let listener = bind(port)?;
        let addr = listener.local_addr()?;
        let stop = Arc::new(AtomicBool::new(false));
        let (s, inst) = (stop.clone(), instance.to_string());
        let handle = std::thread::Builder::new()
            .name("live".into())
            .spawn(move || serve(listener, &inst, &s, false, Duration::from_secs(30)))?;
        Ok(Self {
            stop,
            handle: Some(handle),
            addr,
        })
    }

    /// Stops the server and returns its counters.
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
    let r = bind(cli.port).and_then(|l| {
        say!(
            "live: Foxglove WebSocket on ws://{} (instance {})",
            l.local_addr()?,
            cli.instance
        );
        serve(
            l,
            &cli.instance,
            &stop,
            true,
            Duration::from_secs_f64(cli.wait.max(0.1)),
        )
    });
    match r {
        Ok(s) => {
            say!(
                "live: stopped; {} client(s), {} messages sent, {} dropped",
                s.clients,
                s.sent,
                s.dropped
            );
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
    }
}
