//! The count of peers a bridge refused.
//!
//! A bridge's session admits one peer ([`super::security::MAX_PEERS`], Zenoh's
//! `transport/unicast/max_sessions`); with mutual TLS its listener also refuses a TLS
//! handshake without a certificate of the link's CA. Zenoh refuses both inside its
//! transport and reports them only as log events, so the bridge listens to exactly those
//! two (a `tracing` subscriber interested in their two call sites and nothing else, so
//! every other log call of Zenoh stays a cached "not interested"):
//!
//! - [`Kind::SecondPeer`]: `zenoh_transport::unicast::manager`, "Max transports reached
//!   (1). Denying new transport with peer: ZID" — a peer that passed the TLS handshake
//!   (or plain TCP) while the session had its peer;
//! - [`Kind::Handshake`]: `zenoh_link_tls::unicast`, a TLS accept error ("peer sent no
//!   certificates", "invalid peer certificate: UnknownIssuer", a plain-TCP peer's
//!   "corrupt message", ...).
//!
//! Those texts are Zenoh 1.10's (`Cargo.lock` pins it); the tests that refuse a second
//! peer and a peer without credentials fail if they change.

use std::sync::Mutex;
use std::sync::atomic::{AtomicU64, Ordering};
use tracing::subscriber::Interest;
use tracing::{Event, Metadata, field};

/// What was refused.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum Kind {
    /// A second session while the bridge had its peer.
    SecondPeer,
    /// A TLS handshake (no certificate, another CA's, not TLS at all).
    Handshake,
}

impl Kind {
    /// The name in `bridge.json` and the events.
    pub fn name(self) -> &'static str {
        match self {
            Kind::SecondPeer => "second-peer",
            Kind::Handshake => "tls-handshake",
        }
    }
}

/// One refusal.
#[derive(Debug, Clone)]
pub struct Refusal {
    /// What.
    pub kind: Kind,
    /// Zenoh's words (the peer's ZID, or the TLS error).
    pub detail: String,
    /// When, CLOCK_MONOTONIC ns.
    pub at_ns: u64,
}

/// Refusals kept with their detail (the counts go on).
pub const KEPT: usize = 32;

static SECOND_PEERS: AtomicU64 = AtomicU64::new(0);
static HANDSHAKES: AtomicU64 = AtomicU64::new(0);
static KEPT_REFUSALS: Mutex<Vec<Refusal>> = Mutex::new(Vec::new());

/// The counts so far: (second peers, TLS handshakes).
pub fn counts() -> (u64, u64) {
    (
        SECOND_PEERS.load(Ordering::Relaxed),
        HANDSHAKES.load(Ordering::Relaxed),
    )
}

/// The refusals kept so far (at most [`KEPT`]), from index `from` on.
pub fn refusals(from: usize) -> Vec<Refusal> {
    KEPT_REFUSALS
        .lock()
        .map(|v| v.get(from..).unwrap_or_default().to_vec())
        .unwrap_or_default()
}

/// Starts counting (once per process; false when another subscriber was there first, and
/// the counts stay 0).
pub fn install() -> bool {
    static INSTALLED: std::sync::OnceLock<bool> = std::sync::OnceLock::new();
    *INSTALLED.get_or_init(|| tracing::subscriber::set_global_default(Watch).is_ok())
}

const TRANSPORT_TARGET: &str = "zenoh_transport::unicast::manager";
const SECOND_PEER_TEXT: &str = "Max transports reached";
const TLS_TARGET: &str = "zenoh_link_tls::unicast";
const TLS_HINT: &str = ". Hint: increase the system open file limit.";

/// Which of the two call sites `m` is.
fn watched(m: &Metadata<'_>) -> Option<Kind> {
    if !m.is_event() {
        return None;
    }
    match (m.target(), *m.level()) {
        (TRANSPORT_TARGET, tracing::Level::TRACE) => Some(Kind::SecondPeer),
        (TLS_TARGET, tracing::Level::WARN) => Some(Kind::Handshake),
        _ => None,
    }
}

/// Classifies an event's message of a watched call site (`None`: another message there).
fn classify(kind: Kind, message: &str) -> Option<String> {
    match kind {
        // "... with peer: ZID at FILE:LINE." (Zenoh's error carries where it was made).
        Kind::SecondPeer => message.starts_with(SECOND_PEER_TEXT).then(|| {
            let zid = message.rsplit("peer: ").next().unwrap_or(message);
            zid.split(" at ").next().unwrap_or(zid).trim().to_string()
        }),
        Kind::Handshake => message.strip_suffix(TLS_HINT).map(str::to_string),
    }
}

fn note(kind: Kind, detail: String) {
    match kind {
        Kind::SecondPeer => SECOND_PEERS.fetch_add(1, Ordering::Relaxed),
        Kind::Handshake => HANDSHAKES.fetch_add(1, Ordering::Relaxed),
    };
    if let Ok(mut v) = KEPT_REFUSALS.lock()
        && v.len() < KEPT
    {
        v.push(Refusal {
            kind,
            detail,
            at_ns: msr_shared::clock::monotonic_ns(),
        });
    }
}

/// The message field of an event.
struct Message(String);
impl field::Visit for Message {
    fn record_debug(&mut self, f: &field::Field, value: &dyn std::fmt::Debug) {
        if f.name() == "message" {
            self.0 = format!("{value:?}");
        }
    }
}

/// The subscriber: interested in the two call sites only.
struct Watch;

impl tracing::Subscriber for Watch {
    fn register_callsite(&self, m: &'static Metadata<'static>) -> Interest {
        if watched(m).is_some() {
            Interest::always()
        } else {
            Interest::never()
        }
    }
    fn enabled(&self, m: &Metadata<'_>) -> bool {
        watched(m).is_some()
    }
    fn max_level_hint(&self) -> Option<tracing::level_filters::LevelFilter> {
        // The second-peer call site is at TRACE.
        Some(tracing::level_filters::LevelFilter::TRACE)
    }
    fn new_span(&self, _: &tracing::span::Attributes<'_>) -> tracing::span::Id {
        // Never called: no span's call site is of interest.
        tracing::span::Id::from_u64(1)
    }
    fn record(&self, _: &tracing::span::Id, _: &tracing::span::Record<'_>) {}
    fn record_follows_from(&self, _: &tracing::span::Id, _: &tracing::span::Id) {}
    fn event(&self, e: &Event<'_>) {
        let Some(kind) = watched(e.metadata()) else {
            return;
        };
        let mut m = Message(String::new());
        e.record(&mut m);
        if let Some(detail) = classify(kind, &m.0) {
            note(kind, detail);
        }
    }
    fn enter(&self, _: &tracing::span::Id) {}
    fn exit(&self, _: &tracing::span::Id) {}
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn zenohs_two_refusal_messages_are_told_apart_from_the_others() {
        assert_eq!(
            classify(
                Kind::SecondPeer,
                "Max transports reached (1). Denying new transport with peer: 7a1e2f at /x/zenoh-transport-1.10.2/src/unicast/manager.rs:629."
            )
            .as_deref(),
            Some("7a1e2f")
        );
        assert_eq!(
            classify(Kind::SecondPeer, "Closing link for preventing DoS"),
            None
        );
        assert_eq!(
            classify(
                Kind::Handshake,
                "peer sent no certificates. Hint: increase the system open file limit."
            )
            .as_deref(),
            Some("peer sent no certificates")
        );
        assert_eq!(
            classify(Kind::Handshake, "Error getting client cert common name: x"),
            None
        );
    }
}
