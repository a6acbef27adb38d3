//! The Zenoh side of a bridge: the session (a peer that listens on or connects to the
//! given TCP or TLS endpoints, no multicast scouting: it talks only to the endpoints it is
//! given, secured as [`super::security`] says), the key expressions of one link, and the
//! liveliness tokens that say which side is there.

use super::keys::Keys;
use super::link_error::{LinkError, zerr};
use super::security::Security;
use std::str::FromStr;
use zenoh::Wait;

/// How long a Zenoh session waits for a silent peer before it closes the link, ms. Zenoh's
/// default is 10 s; a bench wants a cut link said within a second (the controller's stale
/// rule and the plant's watchdog act far earlier, on their own).
pub const LEASE_MS: u64 = 1_000;

/// Batches in the link's transmit queue of priority Data (the telemetry and the events;
/// Zenoh allows 1..=16, default 2).
pub const DATA_QUEUE_BATCHES: usize = 16;

/// Checks an endpoint: `tls/HOST:PORT` or `tcp/HOST:PORT`, parsed by Zenoh.
pub fn check_endpoint(e: &str) -> Result<(), LinkError> {
    let bad = |reason: &str| LinkError::Endpoint {
        endpoint: e.to_string(),
        reason: reason.to_string(),
    };
    let Some(addr) = e.strip_prefix("tcp/").or_else(|| e.strip_prefix("tls/")) else {
        return Err(bad("not a tls/ or tcp/ endpoint"));
    };
    let Some((host, port)) = addr.rsplit_once(':') else {
        return Err(bad("no :PORT"));
    };
    if host.is_empty() {
        return Err(bad("no HOST"));
    }
    match port.parse::<u16>() {
        Ok(p) if p > 0 => {}
        _ => return Err(bad("PORT is not a number in 1..=65535")),
    }
    zenoh::config::EndPoint::from_str(e).map_err(|z| bad(&z.to_string()))?;
    Ok(())
}

/// The Zenoh configuration of a bridge: a peer listening on `listen` and connecting to
/// `connect` (retrying until the far side is there), nothing else (no multicast or gossip
/// scouting, no default listener), the shorter [`LEASE_MS`]; secured as `security` says
/// (TLS, one peer, the link's keys only: [`Security::apply`]).
pub fn config(
    listen: &[String],
    connect: &[String],
    security: &Security,
    keys: &Keys,
) -> Result<zenoh::Config, LinkError> {
    for e in listen.iter().chain(connect) {
        check_endpoint(e)?;
    }
    let mut c = zenoh::Config::default();
    let json = |v: &[String]| serde_json::to_string(v).unwrap_or_else(|_| "[]".into());
    let set = |c: &mut zenoh::Config, k: &str, v: &str| {
        c.insert_json5(k, v).map_err(|e| LinkError::Zenoh {
            what: format!("config {k} = {v}"),
            reason: e.to_string(),
        })
    };
    set(&mut c, "mode", "\"peer\"")?;
    set(&mut c, "listen/endpoints", &json(listen))?;
    set(&mut c, "connect/endpoints", &json(connect))?;
    set(&mut c, "scouting/multicast/enabled", "false")?;
    set(&mut c, "scouting/gossip/enabled", "false")?;
    set(&mut c, "transport/link/tx/lease", &LEASE_MS.to_string())?;
    // The telemetry and the events (priority Data, batched) get the deepest queue Zenoh
    // allows, so a transmit task starved for a few ms on a loaded box does not hold their
    // sender. The real-time priority (the windows, the commands) keeps Zenoh's 2 batches:
    // a window is 16 KB and goes express, one per batch, and a deeper queue only makes
    // the controller read older windows (16 batches measured 12.9 ms p99 one-way at load 8).
    set(
        &mut c,
        "transport/link/tx/queue/size/data",
        &DATA_QUEUE_BATCHES.to_string(),
    )?;
    security.apply(&mut c, keys)?;
    Ok(c)
}

/// Opens the session.
pub fn open(
    listen: &[String],
    connect: &[String],
    security: &Security,
    keys: &Keys,
) -> Result<zenoh::Session, LinkError> {
    let c = config(listen, connect, security, keys)?;
    let what = match (listen, connect) {
        (l, []) => format!("cannot listen on {}", l.join(", ")),
        ([], c) => format!("cannot open a session to connect to {}", c.join(", ")),
        (l, c) => format!(
            "cannot listen on {} and connect to {}",
            l.join(", "),
            c.join(", ")
        ),
    };
    zenoh::open(c).wait().map_err(zerr(what))
}

/// Declares a publisher on `key` with the bridge's QoS: `hot` (the loop's path: express,
/// not batched, at the real-time priority) or batched at the Data priority; `droppable`
/// messages are dropped when Zenoh's queue is full, the others wait for room.
pub fn publisher(
    session: &zenoh::Session,
    key: String,
    hot: bool,
    droppable: bool,
) -> Result<zenoh::pubsub::Publisher<'static>, LinkError> {
    use zenoh::qos::{CongestionControl, Priority};
    let what = format!("cannot publish on {key}");
    session
        .declare_publisher(key)
        .congestion_control(if droppable {
            CongestionControl::Drop
        } else {
            CongestionControl::Block
        })
        .priority(if hot {
            Priority::RealTime
        } else {
            Priority::Data
        })
        .express(hot)
        .wait()
        .map_err(zerr(what))
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn endpoints_are_checked_naming_what_is_allowed() {
        assert!(check_endpoint("tcp/10.203.0.1:7447").is_ok());
        assert!(check_endpoint("tls/10.203.0.1:7447").is_ok());
        assert!(check_endpoint("tcp/localhost:7447").is_ok());
        for bad in [
            "10.203.0.1:7447",
            "udp/10.203.0.1:7447",
            "tcp/10.203.0.1",
            "tcp/:7447",
            "tcp/10.203.0.1:0",
            "tcp/10.203.0.1:99999",
        ] {
            let e = check_endpoint(bad).unwrap_err().to_string();
            assert!(
                e.contains("allowed: tls/HOST:PORT") && e.contains("tcp/HOST:PORT"),
                "{bad}: {e}"
            );
        }
        assert!(Keys::new("a/b").is_err());
        let k = Keys::new("l1").unwrap();
        assert_eq!(k.data("command"), "msr-hil/l1/command");
    }
}
