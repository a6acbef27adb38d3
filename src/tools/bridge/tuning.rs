//! Live tuning over the link: `msr-hil tune`, and the live server's parameters, on the
//! plant's host reach a controller on its own host.
//!
//! Tuning is a request and its answer (iceoryx2 request-response inside a host), so it
//! crosses the link as a Zenoh query rather than a stream:
//! - the **plant side** serves the instance's tuning service while the controller side is
//!   linked (so, as locally, "no controller serves live tuning" when none is), and asks
//!   each request of the far side as a query on `msr-hil/<link>/tuning`;
//! - the **controller side** answers that query: it sends the request to its local
//!   controller as an iceoryx2 client and replies with the controller's answer, bytes as
//!   they are ([`super::wire_bytes`]).
//!
//! The controller's `tuning` event reaches the recorder over the events stream, as every
//! event does. A request whose answer does not come back within [`ANSWER_TIMEOUT`] is not
//! answered here either: the client says the controller did not answer, since the change
//! may or may not have been taken (`msr-hil tune get` tells).

use super::Shared;
use super::keys::Keys;
use super::link_error;
use super::wire_bytes::{as_bytes, read};
use iceoryx2::prelude::PortFactory as _;
use msr_shared::services::{ServiceNames, create_node};
use msr_shared::tuning::{TuningRequest, TuningResponse, open_tuning_service, status};
use std::sync::atomic::Ordering;
use std::sync::{Arc, mpsc};
use std::time::{Duration, Instant};
use zenoh::Wait;

/// How long the plant side waits for the answer to one request: the controller side may
/// wait [`SERVER_WAIT`] for its controller's tuning server, the controller up to 5 s for
/// its loop to take a change, and the link adds its round trip.
pub const ANSWER_TIMEOUT: Duration = Duration::from_secs(10);
/// How long the controller side waits for its controller's tuning server before it
/// refuses a request (the link is up once the controller publishes commands; its tuning
/// thread may start a moment later, and a local `msr-hil tune` waits for it too).
pub const SERVER_WAIT: Duration = Duration::from_secs(3);
/// Pause between two polls of the local tuning service when no request came.
const POLL: Duration = Duration::from_millis(5);

/// The plant side: serves the local tuning service while the far side is linked, until
/// `shared.stop`. An error (no iceoryx2 node or service) ends only this thread, and says so.
pub(super) fn plant_side(
    session: zenoh::Session,
    keys: Keys,
    names: ServiceNames,
    shared: Arc<Shared>,
) -> anyhow::Result<std::thread::JoinHandle<()>> {
    std::thread::Builder::new()
        .name("bridge-tuning".into())
        .spawn(move || {
            if let Err(e) = serve_plant_side(&session, &keys, &names, &shared) {
                eprintln!(
                    "msr-hil bridge: live tuning is not carried: {}",
                    msr_shared::errors::chain_text(e.as_ref())
                );
            }
        })
        .map_err(|e| anyhow::anyhow!("cannot start the bridge's tuning thread: {e}"))
}

fn serve_plant_side(
    session: &zenoh::Session,
    keys: &Keys,
    names: &ServiceNames,
    shared: &Shared,
) -> anyhow::Result<()> {
    let node = create_node(&format!("bridge-tuning-{}", names.instance()))?;
    let service = open_tuning_service(&node, names)?;
    let mut server = None;
    while !shared.stop.load(Ordering::Relaxed) {
        let linked = shared.linked.load(Ordering::Relaxed);
        if !linked {
            server = None;
        } else if server.is_none() {
            server = Some(
                service
                    .server_builder()
                    .create()
                    .map_err(|e| anyhow::anyhow!("cannot serve {}: {e:?}", names.tuning()))?,
            );
        }
        let Some(srv) = &server else {
            std::thread::sleep(POLL);
            continue;
        };
        match srv.receive() {
            Ok(Some(active)) => {
                if let Some(resp) = ask_far_side(session, keys, active.payload()) {
                    let _ = active.send_copy(resp);
                }
            }
            Ok(None) => std::thread::sleep(POLL),
            Err(_) => std::thread::sleep(4 * POLL),
        }
    }
    Ok(())
}

/// Asks the controller side; its answer, or a refusal it sent, or `None` when nothing
/// came back in time.
fn ask_far_side(
    session: &zenoh::Session,
    keys: &Keys,
    req: &TuningRequest,
) -> Option<TuningResponse> {
    let replies = session
        .get(keys.tuning())
        .payload(as_bytes(req).to_vec())
        .timeout(ANSWER_TIMEOUT)
        .wait()
        .ok()?;
    while let Ok(reply) = replies.recv() {
        match reply.result() {
            Ok(sample) => {
                if let Some(r) = read::<TuningResponse>(&sample.payload().to_bytes()) {
                    return Some(r);
                }
            }
            Err(e) => {
                let mut r = TuningResponse {
                    status: status::NOT_APPLIED,
                    ..Default::default()
                };
                r.set_message(&String::from_utf8_lossy(&e.payload().to_bytes()));
                return Some(r);
            }
        }
    }
    None
}

/// The controller side: answers the plant side's tuning queries from the local
/// controller until the returned guard is dropped (the queryable) and `stop` is set.
pub(super) fn controller_side(
    session: &zenoh::Session,
    keys: &Keys,
    names: &ServiceNames,
    shared: Arc<Shared>,
) -> anyhow::Result<(zenoh::query::Queryable<()>, std::thread::JoinHandle<()>)> {
    let (tx, rx) = mpsc::channel::<zenoh::query::Query>();
    let queryable = session
        .declare_queryable(keys.tuning())
        .callback(move |q| {
            let _ = tx.send(q);
        })
        .wait()
        .map_err(link_error::zerr(format!(
            "cannot answer on {}",
            keys.tuning()
        )))?;
    let node = create_node(&format!("bridge-tuning-{}", names.instance()))?;
    let service = open_tuning_service(&node, names)?;
    let name = names.tuning();
    let h = std::thread::Builder::new()
        .name("bridge-tuning".into())
        .spawn(move || {
            let _node = node;
            let mut client = None;
            while !shared.stop.load(Ordering::Relaxed) {
                let Ok(q) = rx.recv_timeout(Duration::from_millis(20)) else {
                    continue;
                };
                let Some(req) = q
                    .payload()
                    .and_then(|p| read::<TuningRequest>(&p.to_bytes()))
                else {
                    let _ = q
                        .reply_err("the tuning request is not of this build's layout")
                        .wait();
                    continue;
                };
                let asked = Instant::now();
                while service.dynamic_config().number_of_servers() == 0
                    && asked.elapsed() < SERVER_WAIT
                {
                    std::thread::sleep(POLL);
                }
                if service.dynamic_config().number_of_servers() == 0 {
                    let _ = q
                        .reply_err(format!(
                            "no controller serves live tuning on {name} on the controller's host"
                        ))
                        .wait();
                    continue;
                }
                if client.is_none() {
                    client = service.client_builder().create().ok();
                }
                let Some(c) = &client else {
                    let _ = q
                        .reply_err("the bridge cannot create a tuning client")
                        .wait();
                    continue;
                };
                let Ok(pending) = c.send_copy(req) else {
                    let _ = q.reply_err("the bridge cannot send the request").wait();
                    continue;
                };
                while asked.elapsed() < ANSWER_TIMEOUT {
                    match pending.receive() {
                        Ok(Some(r)) => {
                            let _ = q
                                .reply(q.key_expr().clone(), as_bytes(r.payload()).to_vec())
                                .wait();
                            break;
                        }
                        Ok(None) => std::thread::sleep(Duration::from_millis(1)),
                        Err(_) => break,
                    }
                }
            }
        })
        .map_err(|e| anyhow::anyhow!("cannot start the bridge's tuning thread: {e}"))?;
    Ok((queryable, h))
}
