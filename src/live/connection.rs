//! One client of the Foxglove live server: its WebSocket (non-blocking), its
//! subscriptions, and the close handshake in both directions.
//!
//! A close the client starts is answered (tungstenite queues the reply as it reads the
//! client's close frame; the server flushes it and then drops the connection), so the
//! client's `close()` ends at once with the client's code. A close the server starts (the
//! run ended, or the server stops) sends a close frame and waits a bounded time
//! ([`CLOSE_WAIT`]) for the client's reply before it drops the connection.

use super::parameters::{Job, JobKind, names_of, set_changes, status_message};
use serde_json::Value;
use std::collections::{HashMap, HashSet};
use std::io::ErrorKind;
use std::net::TcpStream;
use std::time::{Duration, Instant};
use tungstenite::protocol::CloseFrame;
use tungstenite::protocol::frame::coding::CloseCode;
use tungstenite::{Message, WebSocket};

/// How long a closing connection may take to complete the close handshake.
pub const CLOSE_WAIT: Duration = Duration::from_secs(2);

/// Where a connection is.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum State {
    /// Serving.
    Open,
    /// A close frame went out or came in; flushing and waiting for the handshake to end.
    Closing(Instant),
    /// Done: drop it.
    Gone,
}

/// The outcome of queueing one message frame.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum Queued {
    /// Queued (or already on its way).
    Sent,
    /// Not queued: the client's send backlog is full (it reads too slowly).
    BacklogFull,
    /// Not queued: the connection is closing or broken.
    Closed,
}

/// One connected client.
pub struct Connection {
    /// The server's id of this client (for parameter answers).
    pub id: u64,
    ws: WebSocket<TcpStream>,
    /// Subscription id → channel id.
    pub subs: HashMap<u32, u32>,
    /// Parameter names whose updates the client subscribed to.
    pub param_subs: HashSet<String>,
    /// Where the connection is.
    pub state: State,
}

impl std::fmt::Debug for Connection {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        f.debug_struct("Connection")
            .field("id", &self.id)
            .field("state", &self.state)
            .finish_non_exhaustive()
    }
}

fn would_block(e: &tungstenite::Error) -> bool {
    matches!(e, tungstenite::Error::Io(io) if io.kind() == ErrorKind::WouldBlock)
}

impl Connection {
    /// A connection on a WebSocket that completed its handshake (set non-blocking).
    pub fn new(id: u64, ws: WebSocket<TcpStream>) -> Self {
        Self {
            id,
            ws,
            subs: HashMap::new(),
            param_subs: HashSet::new(),
            state: State::Open,
        }
    }

    /// True while the client is served.
    pub fn is_open(&self) -> bool {
        self.state == State::Open
    }

    /// Queues a JSON text message (control messages: never dropped for a full backlog
    /// unless the connection breaks).
    pub fn send_json(&mut self, v: &Value) {
        if self.is_open() {
            match self.ws.write(Message::text(v.to_string())) {
                Ok(()) => {}
                Err(e) if would_block(&e) => {}
                Err(tungstenite::Error::WriteBufferFull(_)) => {}
                Err(_) => self.state = State::Gone,
            }
        }
    }

    /// Queues a binary message frame.
    pub fn send_frame(&mut self, frame: Vec<u8>) -> Queued {
        if !self.is_open() {
            return Queued::Closed;
        }
        match self.ws.write(Message::binary(frame)) {
            Ok(()) => Queued::Sent,
            Err(e) if would_block(&e) => Queued::Sent,
            Err(tungstenite::Error::WriteBufferFull(_)) => Queued::BacklogFull,
            Err(_) => {
                self.state = State::Gone;
                Queued::Closed
            }
        }
    }

    /// Reads what the client sent; returns its parameter requests. Answers a close.
    pub fn poll_read(&mut self, known_channel: impl Fn(u64) -> bool) -> Vec<Job> {
        let mut jobs = Vec::new();
        loop {
            match self.ws.read() {
                Ok(Message::Text(t)) if self.is_open() => {
                    self.handle_text(t.as_str(), &known_channel, &mut jobs)
                }
                Ok(Message::Close(_)) => {
                    // tungstenite has queued the reply: flush it, then drop the socket.
                    if self.is_open() {
                        self.state = State::Closing(Instant::now());
                    }
                    self.flush();
                }
                Ok(_) => {}
                Err(e) if would_block(&e) => break,
                Err(_) => {
                    // ConnectionClosed (handshake done), or a broken connection.
                    self.state = State::Gone;
                    break;
                }
            }
        }
        jobs
    }

    fn handle_text(
        &mut self,
        text: &str,
        known_channel: &impl Fn(u64) -> bool,
        jobs: &mut Vec<Job>,
    ) {
        let Ok(v) = serde_json::from_str::<Value>(text) else {
            self.send_json(&status_message(
                super::parameters::level::WARNING,
                &format!("not a JSON message: {text:.80}"),
            ));
            return;
        };
        let id = v["id"].as_str().map(str::to_string);
        match v["op"].as_str() {
            Some("subscribe") => {
                for s in v["subscriptions"].as_array().into_iter().flatten() {
                    if let (Some(id), Some(ch)) = (s["id"].as_u64(), s["channelId"].as_u64())
                        && known_channel(ch)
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
            Some("getParameters") => jobs.push(Job {
                client: self.id,
                id,
                kind: JobKind::Get(names_of(&v)),
            }),
            Some("setParameters") => match set_changes(&v) {
                Ok(changes) => jobs.push(Job {
                    client: self.id,
                    id,
                    kind: JobKind::Set(changes),
                }),
                Err(why) => {
                    self.send_json(&status_message(
                        super::parameters::level::ERROR,
                        &format!("refused, nothing changed: {why}"),
                    ));
                    self.send_json(&super::parameters::parameter_values(
                        Vec::new(),
                        id.as_deref(),
                    ));
                }
            },
            Some("subscribeParameterUpdates") => self.param_subs.extend(names_of(&v)),
            Some("unsubscribeParameterUpdates") => {
                for n in names_of(&v) {
                    self.param_subs.remove(&n);
                }
            }
            other => self.send_json(&status_message(
                super::parameters::level::WARNING,
                &format!(
                    "unsupported operation {}: this server has the capabilities parameters \
                     and parametersSubscribe",
                    other.unwrap_or("(none)")
                ),
            )),
        }
    }

    /// Writes what is queued. A broken connection is marked gone.
    pub fn flush(&mut self) {
        match self.ws.flush() {
            Ok(()) => {}
            Err(e) if would_block(&e) => {}
            // Broken, or (after a close) ConnectionClosed: the handshake is over.
            Err(_) => self.state = State::Gone,
        }
    }

    /// Starts the server's close (code 1000 with `reason`, or 1001 "going away").
    pub fn start_close(&mut self, going_away: bool, reason: &str) {
        if self.is_open() {
            let code = if going_away {
                CloseCode::Away
            } else {
                CloseCode::Normal
            };
            let _ = self.ws.close(Some(CloseFrame {
                code,
                reason: reason.to_string().into(),
            }));
            self.state = State::Closing(Instant::now());
            self.flush();
        }
    }

    /// Moves a closing connection on: flushes, reads the client's reply, gives up after
    /// [`CLOSE_WAIT`].
    pub fn progress_close(&mut self) {
        if let State::Closing(since) = self.state {
            self.flush();
            let _ = self.poll_read(|_| false);
            if matches!(self.state, State::Closing(_)) && since.elapsed() > CLOSE_WAIT {
                self.state = State::Gone;
            }
        }
    }
}
