//! The Foxglove WebSocket protocol's `parameters` capability on top of the controller's
//! live-tuning service: the gains and torque limits appear in Foxglove's Parameters panel,
//! and a change made there is exactly a `msr-hil tune set`.
//!
//! `getParameters` and `setParameters` become [`TuningRequest`]s to
//! `msr-hil/<instance>/tuning` (the same request `msr-hil tune` sends), so a change goes
//! through the controller's validation, its cycle-boundary mailbox and its recorded
//! `tuning` event, and replays like any other. The requests run on a thread of their own
//! ([`TuningWorker`]): the controller may take up to its apply time-out to answer, and the
//! server's loop must keep streaming meanwhile. A parameter is one scalar of
//! [`PARAMS`] (`k2`, `k3[0]`, `limit[1]`, ...), typed `float64`.

use msr_shared::tuning::{PARAMS, TuningItem, TuningRequest, TuningResponse, op, status};
use serde_json::{Value, json};
use std::sync::mpsc::{Receiver, Sender, channel};
use std::thread::JoinHandle;
use std::time::Duration;

/// How long a parameter request waits for the controller to appear and to answer (plus
/// [`crate::live::tuning::ANSWER_SLACK`] for the answer).
pub const REQUEST_TIMEOUT: Duration = Duration::from_secs(2);

/// Status level of the protocol's `status` message.
pub mod level {
    /// Information.
    pub const INFO: u8 = 0;
    /// Warning.
    pub const WARNING: u8 = 1;
    /// Error.
    pub const ERROR: u8 = 2;
}

/// One client's parameter request, as the server's loop hands it to the worker.
#[derive(Debug, Clone, PartialEq)]
pub struct Job {
    /// The server's id of the client that asked.
    pub client: u64,
    /// The request's `id`, echoed in the answer's `parameterValues`.
    pub id: Option<String>,
    /// What to do.
    pub kind: JobKind,
}

/// What a [`Job`] asks.
#[derive(Debug, Clone, PartialEq)]
pub enum JobKind {
    /// `getParameters`: these names (empty: all).
    Get(Vec<String>),
    /// `setParameters`: these changes, one request, one cycle boundary.
    Set(Vec<(String, f64)>),
}

/// The protocol messages a finished [`Job`] sends back to its client.
#[derive(Debug, Clone, PartialEq)]
pub struct Answer {
    /// The client to send them to.
    pub client: u64,
    /// JSON text messages, in order (`status`, then `parameterValues`).
    pub messages: Vec<Value>,
}

/// A `status` message.
pub fn status_message(level: u8, message: &str) -> Value {
    json!({"op": "status", "level": level, "message": message, "id": "msr-hil-tuning"})
}

/// A `parameterValues` message.
pub fn parameter_values(parameters: Vec<Value>, id: Option<&str>) -> Value {
    let mut v = json!({"op": "parameterValues", "parameters": parameters});
    if let Some(id) = id {
        v["id"] = json!(id);
    }
    v
}

/// One parameter as the protocol writes it.
pub fn parameter(name: &str, value: f64) -> Value {
    json!({"name": name, "value": value, "type": "float64"})
}

/// The parameters named `names` (all of [`PARAMS`] when empty; unknown names are left
/// out, as the protocol has it) from a response's values.
fn named_values(names: &[String], r: &TuningResponse) -> Vec<Value> {
    PARAMS
        .iter()
        .zip(r.values)
        .filter(|(p, _)| names.is_empty() || names.iter().any(|n| n == *p))
        .map(|(p, v)| parameter(p, v))
        .collect()
}

/// Reads a `setParameters` message's parameters as changes; a value that is not a number
/// is refused here (the tuning service takes numbers), naming the parameter.
pub fn set_changes(msg: &Value) -> Result<Vec<(String, f64)>, String> {
    let mut out = Vec::new();
    for p in msg["parameters"].as_array().into_iter().flatten() {
        let name = p["name"]
            .as_str()
            .ok_or_else(|| format!("a parameter without a name: {p}"))?;
        let value = p["value"].as_f64().ok_or_else(|| {
            format!(
                "invalid value for {name}: {}; allowed: a number (the Parameters panel lists \
                 every entry of an array, e.g. k3[0])",
                p.get("value").unwrap_or(&Value::Null)
            )
        })?;
        out.push((name.to_string(), value));
    }
    if out.is_empty() {
        return Err("setParameters without parameters".into());
    }
    Ok(out)
}

/// The names of a `getParameters` or `subscribeParameterUpdates` message.
pub fn names_of(msg: &Value) -> Vec<String> {
    msg["parameterNames"]
        .as_array()
        .into_iter()
        .flatten()
        .filter_map(|n| n.as_str().map(str::to_string))
        .collect()
}

/// The parameters a recorded `tuning` event changed (`{"cycle": N, "changes": {...}}`),
/// for the clients subscribed to their updates, and its cycle.
pub fn tuning_event_changes(event: &Value) -> Option<(u64, Vec<(String, f64)>)> {
    if event["source"] != "controller" || event["kind"] != "tuning" {
        return None;
    }
    let changes = event["changes"]
        .as_object()?
        .iter()
        .filter_map(|(k, v)| Some((k.clone(), v.as_f64()?)))
        .collect();
    Some((event["cycle"].as_u64()?, changes))
}

/// Builds the tuning request of a set; too many items or an overlong name is refused here
/// with the tuning service's own limits.
fn set_request(changes: &[(String, f64)]) -> Result<TuningRequest, String> {
    let texts: Vec<String> = changes.iter().map(|(n, v)| format!("{n}={v}")).collect();
    // The same builder as `msr-hil tune set` (counts checked there).
    let mut req = crate::live::tuning::set_request(&texts).map_err(|e| format!("{e:#}"))?;
    // Exact values (the text round trip of f64 is exact, but do not depend on it).
    for (slot, (name, value)) in req.items.iter_mut().zip(changes) {
        *slot = TuningItem::new(name, *value);
    }
    Ok(req)
}

/// Answers one job with the tuning service of `instance`.
pub fn answer(instance: &str, job: &Job, timeout: Duration) -> Answer {
    let id = job.id.as_deref();
    // Without an answer from the controller there are no values to give: an empty
    // `parameterValues` still answers the request's id.
    let fail = |why: String| Answer {
        client: job.client,
        messages: vec![
            status_message(level::ERROR, &why),
            parameter_values(Vec::new(), id),
        ],
    };
    match &job.kind {
        JobKind::Get(names) => {
            let req = TuningRequest {
                op: op::GET,
                ..Default::default()
            };
            match crate::live::tuning::request(instance, &req, timeout) {
                Ok(r) => Answer {
                    client: job.client,
                    messages: vec![parameter_values(named_values(names, &r), id)],
                },
                Err(e) => fail(format!("cannot read the parameters: {e:#}")),
            }
        }
        JobKind::Set(changes) => {
            let names: Vec<String> = changes.iter().map(|(n, _)| n.clone()).collect();
            let listed = changes
                .iter()
                .map(|(n, v)| format!("{n} = {v}"))
                .collect::<Vec<_>>()
                .join(", ");
            let req = match set_request(changes) {
                Ok(r) => r,
                Err(why) => return fail(format!("refused {listed}, nothing changed: {why}")),
            };
            match crate::live::tuning::request(instance, &req, timeout) {
                Ok(r) if r.status == status::OK => Answer {
                    client: job.client,
                    messages: vec![
                        status_message(
                            level::INFO,
                            &format!("{listed}: applied at cycle {}", r.effective_cycle),
                        ),
                        parameter_values(named_values(&names, &r), id),
                    ],
                },
                Ok(r) => {
                    let what = if r.status == status::REJECTED {
                        "refused"
                    } else {
                        "not applied"
                    };
                    Answer {
                        client: job.client,
                        messages: vec![
                            status_message(
                                level::ERROR,
                                &format!("{what} {listed}, nothing changed: {}", r.message()),
                            ),
                            // The values in force, so the panel shows what holds.
                            parameter_values(named_values(&names, &r), id),
                        ],
                    }
                }
                Err(e) => fail(format!("{listed} not applied, nothing changed: {e:#}")),
            }
        }
    }
}

/// The thread that answers the parameter jobs of one server, one at a time.
#[derive(Debug)]
pub struct TuningWorker {
    jobs: Option<Sender<Job>>,
    answers: Receiver<Answer>,
    thread: Option<JoinHandle<()>>,
}

impl TuningWorker {
    /// Starts the worker for `instance`.
    pub fn start(instance: &str) -> std::io::Result<Self> {
        let (jobs, job_rx) = channel::<Job>();
        let (answer_tx, answers) = channel::<Answer>();
        let instance = instance.to_string();
        let thread = std::thread::Builder::new()
            .name("live-params".into())
            .spawn(move || {
                for job in job_rx {
                    if answer_tx
                        .send(answer(&instance, &job, REQUEST_TIMEOUT))
                        .is_err()
                    {
                        return;
                    }
                }
            })?;
        Ok(Self {
            jobs: Some(jobs),
            answers,
            thread: Some(thread),
        })
    }

    /// Queues a job.
    pub fn submit(&self, job: Job) {
        if let Some(j) = &self.jobs {
            let _ = j.send(job);
        }
    }

    /// A finished job's answer, if one is ready.
    pub fn try_answer(&self) -> Option<Answer> {
        self.answers.try_recv().ok()
    }
}

impl Drop for TuningWorker {
    fn drop(&mut self) {
        // Closing the queue ends the thread after the job in hand.
        self.jobs = None;
        if let Some(t) = self.thread.take() {
            let _ = t.join();
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn set_parameters_read_as_changes() {
        let m = json!({"op": "setParameters", "id": "a", "parameters": [
            {"name": "k2", "value": 0.8, "type": "float64"}, {"name": "limit[0]", "value": 40}]});
        assert_eq!(
            set_changes(&m).unwrap(),
            vec![("k2".to_string(), 0.8), ("limit[0]".to_string(), 40.0)]
        );
        let bad = json!({"parameters": [{"name": "k3", "value": [1, 2]}]});
        let e = set_changes(&bad).unwrap_err();
        assert!(
            e.contains("invalid value for k3") && e.contains("a number"),
            "{e}"
        );
        assert!(set_changes(&json!({"parameters": []})).is_err());
        let unset = json!({"parameters": [{"name": "k2"}]});
        assert!(set_changes(&unset).unwrap_err().contains("k2"));
    }

    #[test]
    fn values_and_events_follow_the_protocol() {
        let mut r = TuningResponse::default();
        r.values[1] = 0.9;
        let all = named_values(&[], &r);
        assert_eq!(all.len(), PARAMS.len());
        assert_eq!(
            all[1],
            json!({"name": "k2", "value": 0.9, "type": "float64"})
        );
        let some = named_values(&["k2".into(), "nope".into()], &r);
        assert_eq!(some, vec![parameter("k2", 0.9)]);
        let pv = parameter_values(some, Some("x"));
        assert_eq!(
            (pv["op"].as_str(), pv["id"].as_str()),
            (Some("parameterValues"), Some("x"))
        );
        let ev = json!({"source": "controller", "kind": "tuning", "cycle": 12,
            "changes": {"k2": 0.8}});
        assert_eq!(
            tuning_event_changes(&ev),
            Some((12, vec![("k2".to_string(), 0.8)]))
        );
        assert_eq!(tuning_event_changes(&json!({"kind": "start"})), None);
    }
}
