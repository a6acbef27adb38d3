//! Live tuning: the request-response payloads of the tuning service
//! ([`crate::services::ServiceNames::tuning`]), the table of tunable parameters, and the
//! validation every change goes through (the same checks as the configuration).
//!
//! A tunable *state* is the law's [`Gains`] plus the saturation level in force. It is
//! flattened into [`PARAM_COUNT`] scalars named in [`PARAMS`] (`k1`, `k3[0]`, ...,
//! `limit[1]`), so a request is a fixed list of `name = value` items and a response
//! carries the whole state. Nothing here allocates except error messages and parsing of
//! command-line text, which happen outside the real-time path.

use crate::config::{ConfigError, Gains};
use crate::services::{Ipc, MAX_NODES, ServiceError, ServiceNames};
use crate::wire::Header;
use iceoryx2::prelude::*;

/// Bytes of a parameter name in a [`TuningItem`].
pub const PARAM_NAME_LEN: usize = 24;
/// Items a [`TuningRequest`] can carry.
pub const MAX_TUNING_ITEMS: usize = 24;
/// Bytes of the text in a [`TuningResponse`].
pub const TUNING_MESSAGE_LEN: usize = 256;
/// Number of tunable scalars.
pub const PARAM_COUNT: usize = 22;
/// Clients the tuning service admits at once.
pub const MAX_TUNING_CLIENTS: usize = 4;

/// Every tunable scalar, in slot order: the gains of [`Gains`] then the torque limit.
pub const PARAMS: [&str; PARAM_COUNT] = [
    "k1",
    "k2",
    "k3[0]",
    "k3[1]",
    "alpha1",
    "alpha2",
    "alpha3",
    "alpha[0]",
    "alpha[1]",
    "gamma",
    "gamma_r[0]",
    "gamma_r[1]",
    "gamma_r[2]",
    "gamma_r[3]",
    "gamma_r[4]",
    "gamma_r[5]",
    "gamma_r[6]",
    "gamma_r[7]",
    "gamma_r[8]",
    "gamma_r[9]",
    "limit[0]",
    "limit[1]",
];

/// Parameters that are arrays: `name=a,b` on the command line sets every entry.
pub const ARRAY_PARAMS: [(&str, usize); 5] = [
    ("k3", 2),
    ("alpha", 2),
    ("gamma_r", 10),
    ("limit", 2),
    ("torque_limit", 2),
];

/// Request operations ([`TuningRequest::op`]).
pub mod op {
    /// Read the state in force.
    pub const GET: u32 = 0;
    /// Change the listed parameters.
    pub const SET: u32 = 1;
}

/// Response status codes ([`TuningResponse::status`]).
pub mod status {
    /// Done: for a set, the change took effect at `effective_cycle`.
    pub const OK: u32 = 0;
    /// Refused by validation; nothing changed. The message says why.
    pub const REJECTED: u32 = 1;
    /// Valid, but the control loop did not take it (it has stopped); nothing changed.
    pub const NOT_APPLIED: u32 = 2;
}

/// One `name = value` item of a request.
#[repr(C)]
#[derive(Debug, Clone, Copy, Default, PartialEq, ZeroCopySend)]
#[type_name("msr::TuningItem")]
pub struct TuningItem {
    /// UTF-8 parameter name, zero-padded (see [`PARAMS`]).
    pub name: [u8; PARAM_NAME_LEN],
    /// New value.
    pub value: f64,
}

impl TuningItem {
    /// An item; a name longer than [`PARAM_NAME_LEN`] is truncated (and then unknown).
    pub fn new(name: &str, value: f64) -> Self {
        let mut n = [0u8; PARAM_NAME_LEN];
        let b = name.as_bytes();
        let len = b.len().min(PARAM_NAME_LEN);
        n[..len].copy_from_slice(&b[..len]);
        Self { name: n, value }
    }

    /// The name (up to the first zero byte).
    pub fn name(&self) -> &str {
        let end = self
            .name
            .iter()
            .position(|&c| c == 0)
            .unwrap_or(PARAM_NAME_LEN);
        core::str::from_utf8(&self.name[..end]).unwrap_or("<invalid utf-8>")
    }
}

/// A tuning request (client → controller).
#[repr(C)]
#[derive(Debug, Clone, Copy, Default, PartialEq, ZeroCopySend)]
#[type_name("msr::TuningRequest")]
pub struct TuningRequest {
    /// Header.
    pub header: Header,
    /// [`op`] code.
    pub op: u32,
    /// Valid entries in `items`.
    pub count: u32,
    /// The changes (for [`op::SET`]).
    pub items: [TuningItem; MAX_TUNING_ITEMS],
}

/// The controller's answer.
#[repr(C)]
#[derive(Debug, Clone, Copy, ZeroCopySend)]
#[type_name("msr::TuningResponse")]
pub struct TuningResponse {
    /// Header.
    pub header: Header,
    /// [`status`] code.
    pub status: u32,
    /// Valid bytes in `message`.
    pub len: u32,
    /// For an accepted set: the controller cycle (telemetry `seq`) of the first cycle
    /// computed with the new values. For a get: the cycles run so far.
    pub effective_cycle: u64,
    /// The state in force after the request, slot order of [`PARAMS`].
    pub values: [f64; PARAM_COUNT],
    /// The configured maximum of the torque limit (raising above it is refused), N·m.
    pub max_limit: [f64; 2],
    /// UTF-8 text: why a change was refused, or a short confirmation.
    pub message: [u8; TUNING_MESSAGE_LEN],
}

impl Default for TuningResponse {
    fn default() -> Self {
        Self {
            header: Header::default(),
            status: status::OK,
            len: 0,
            effective_cycle: 0,
            values: [0.0; PARAM_COUNT],
            max_limit: [0.0; 2],
            message: [0; TUNING_MESSAGE_LEN],
        }
    }
}

impl TuningResponse {
    /// Sets the message, truncated at a character boundary to fit.
    pub fn set_message(&mut self, text: &str) {
        let mut n = text.len().min(TUNING_MESSAGE_LEN);
        while !text.is_char_boundary(n) {
            n -= 1;
        }
        self.message = [0; TUNING_MESSAGE_LEN];
        self.message[..n].copy_from_slice(&text.as_bytes()[..n]);
        self.len = n as u32;
    }

    /// The message.
    pub fn message(&self) -> &str {
        let n = (self.len as usize).min(TUNING_MESSAGE_LEN);
        core::str::from_utf8(&self.message[..n]).unwrap_or("<invalid utf-8>")
    }
}

/// What live tuning can change: the gains and the saturation level in force.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct TuningState {
    /// The law's gains.
    pub gains: Gains,
    /// Saturation level per joint, N·m.
    pub limit: [f64; 2],
}

impl TuningState {
    /// The state as scalars in [`PARAMS`] order.
    pub fn to_values(&self) -> [f64; PARAM_COUNT] {
        let g = &self.gains;
        let mut v = [0.0; PARAM_COUNT];
        v[0] = g.k1;
        v[1] = g.k2;
        v[2..4].copy_from_slice(&g.k3);
        v[4] = g.alpha1;
        v[5] = g.alpha2;
        v[6] = g.alpha3;
        v[7..9].copy_from_slice(&g.alpha);
        v[9] = g.gamma;
        v[10..20].copy_from_slice(&g.gamma_r);
        v[20..22].copy_from_slice(&self.limit);
        v
    }

    /// The state from scalars in [`PARAMS`] order. Allocation-free.
    #[inline]
    pub fn from_values(v: &[f64; PARAM_COUNT]) -> Self {
        let mut gamma_r = [0.0; 10];
        gamma_r.copy_from_slice(&v[10..20]);
        Self {
            gains: Gains {
                k1: v[0],
                k2: v[1],
                k3: [v[2], v[3]],
                alpha1: v[4],
                alpha2: v[5],
                alpha3: v[6],
                alpha: [v[7], v[8]],
                gamma: v[9],
                gamma_r,
            },
            limit: [v[20], v[21]],
        }
    }
}

/// Why a tuning change was refused. Nothing changes when a change is refused.
#[derive(Debug, Clone, PartialEq, thiserror::Error)]
pub enum TuningError {
    /// No such parameter.
    #[error("unknown parameter {name:?}; tunable: {known}")]
    UnknownParameter {
        /// Name asked for.
        name: String,
        /// What exists.
        known: String,
    },
    /// A gain failed the configuration's check.
    #[error(transparent)]
    Invalid(#[from] ConfigError),
    /// A torque limit is not finite and positive, or above the configured maximum.
    #[error(
        "invalid value for `limit[{joint}]`: {value}; allowed: a finite number in (0, {max}] \
         (limits can be lowered live, not raised above the configured maximum)"
    )]
    Limit {
        /// Joint index.
        joint: usize,
        /// Value asked for.
        value: f64,
        /// Configured maximum, N·m.
        max: f64,
    },
    /// A `name=value` text does not parse.
    #[error("cannot parse {text:?}: {why}")]
    Syntax {
        /// The text.
        text: String,
        /// What is wrong.
        why: String,
    },
    /// Nothing to change, or too many items.
    #[error("a set needs 1 to {MAX_TUNING_ITEMS} parameters, got {0}")]
    Count(usize),
    /// A parameter given twice in one set (which value was meant is not known).
    #[error("{name} is given twice in one set; allowed: each parameter once")]
    Twice {
        /// The parameter, as the second mention names it.
        name: String,
    },
}

/// Refuses a set that names a parameter twice (`k2=0.5 k2=0.6`, or `k3=1,2 k3[1]=3`):
/// the error names it. Names that are not parameters are left to the caller. Allocates
/// only for the error.
pub fn check_each_once<'a>(names: impl IntoIterator<Item = &'a str>) -> Result<(), TuningError> {
    let mut seen = [false; PARAM_COUNT];
    for name in names {
        if let Some(i) = param_index(name) {
            if seen[i] {
                return Err(TuningError::Twice {
                    name: name.trim().to_string(),
                });
            }
            seen[i] = true;
        }
    }
    Ok(())
}

/// The slot of a parameter name (`torque_limit[i]` is an alias of `limit[i]`).
pub fn param_index(name: &str) -> Option<usize> {
    let name = name.trim();
    let alias;
    let name = if let Some(rest) = name.strip_prefix("torque_limit") {
        alias = format!("limit{rest}");
        alias.as_str()
    } else {
        name
    };
    PARAMS.iter().position(|p| *p == name)
}

/// Applies `changes` to `state`, validating the result with [`Gains::validate`] and the
/// limits against `max_limit`. Returns the new state, or why it was refused.
pub fn apply_changes(
    state: &TuningState,
    max_limit: [f64; 2],
    changes: &[(&str, f64)],
) -> Result<TuningState, TuningError> {
    if changes.is_empty() || changes.len() > MAX_TUNING_ITEMS {
        return Err(TuningError::Count(changes.len()));
    }
    check_each_once(changes.iter().map(|(name, _)| *name))?;
    let mut v = state.to_values();
    for (name, value) in changes {
        let i = param_index(name).ok_or_else(|| TuningError::UnknownParameter {
            name: name.to_string(),
            known: PARAMS.join(", "),
        })?;
        v[i] = *value;
    }
    let next = TuningState::from_values(&v);
    next.gains.validate()?;
    for (j, (&l, &max)) in next.limit.iter().zip(&max_limit).enumerate() {
        if !(l.is_finite() && l > 0.0 && l <= max) {
            return Err(TuningError::Limit {
                joint: j,
                value: l,
                max,
            });
        }
    }
    Ok(next)
}

/// Parses one command-line assignment: `k2=0.8`, `k3[1]=150`, `k3=185,170`,
/// `limit=40,10`. Values may be any Rust float text (`NaN` parses and is then refused by
/// validation).
pub fn parse_assignment(text: &str) -> Result<Vec<(String, f64)>, TuningError> {
    let syntax = |why: &str| TuningError::Syntax {
        text: text.to_string(),
        why: why.to_string(),
    };
    let (name, values) = text
        .split_once('=')
        .ok_or_else(|| syntax("expected name=value"))?;
    let name = name.trim();
    let parsed: Vec<f64> = values
        .split(',')
        .map(|s| s.trim().parse::<f64>())
        .collect::<Result<_, _>>()
        .map_err(|e| syntax(&format!("not a number ({e})")))?;
    if let Some((base, n)) = ARRAY_PARAMS.iter().find(|(b, _)| *b == name) {
        if parsed.len() != *n {
            return Err(syntax(&format!("{base} takes {n} comma-separated values")));
        }
        return Ok(parsed
            .iter()
            .enumerate()
            .map(|(i, v)| (format!("{base}[{i}]"), *v))
            .collect());
    }
    if parsed.len() != 1 {
        return Err(syntax("takes one value"));
    }
    Ok(vec![(name.to_string(), parsed[0])])
}

/// The request-response service type of live tuning.
pub type TuningService = iceoryx2::service::port_factory::request_response::PortFactory<
    Ipc,
    TuningRequest,
    (),
    TuningResponse,
    (),
>;

/// Opens (or creates) the tuning service of `names` (the controller is its one server).
pub fn open_tuning_service(
    node: &Node<Ipc>,
    names: &ServiceNames,
) -> Result<TuningService, ServiceError> {
    let name = names.tuning();
    let err = |reason: String| ServiceError::Service {
        service: name.clone(),
        reason,
    };
    let sname = ServiceName::new(&name).map_err(|e| err(format!("{e:?}")))?;
    node.service_builder(&sname)
        .request_response::<TuningRequest, TuningResponse>()
        .max_servers(1)
        .max_clients(MAX_TUNING_CLIENTS)
        .max_nodes(MAX_NODES)
        .open_or_create()
        .map_err(|e| err(format!("{e:?}")))
}

#[cfg(test)]
mod tests {
    use super::*;

    fn state() -> TuningState {
        TuningState {
            gains: Gains::default(),
            limit: [60.0, 15.0],
        }
    }

    #[test]
    fn values_round_trip_and_names_are_unique() {
        let s = state();
        assert_eq!(TuningState::from_values(&s.to_values()), s);
        let mut names = std::collections::HashSet::new();
        assert!(PARAMS.iter().all(|p| names.insert(*p)));
        assert_eq!(param_index("k2"), Some(1));
        assert_eq!(param_index("torque_limit[1]"), Some(21));
        assert_eq!(TuningItem::new("alpha2", 1.0).name(), "alpha2");
    }

    #[test]
    fn changes_are_validated_like_the_configuration() {
        let s = state();
        let max = [240.0, 20.0];
        let n = apply_changes(&s, max, &[("k2", 0.8), ("alpha2", 12.0)]).unwrap();
        assert_eq!((n.gains.k2, n.gains.alpha2), (0.8, 12.0));
        let e = apply_changes(&s, max, &[("k9", 1.0)]).unwrap_err();
        assert!(matches!(e, TuningError::UnknownParameter { .. }), "{e}");
        let e = apply_changes(&s, max, &[("k2", f64::NAN)]).unwrap_err();
        assert!(e.to_string().contains("controller.gains.k2"), "{e}");
        let e = apply_changes(&s, max, &[("k2", 1e9)]).unwrap_err();
        assert!(e.to_string().contains("[0, 100]"), "{e}");
        let n = apply_changes(&s, max, &[("limit[0]", 40.0), ("limit[1]", 10.0)]).unwrap();
        assert_eq!(n.limit, [40.0, 10.0]);
        let e = apply_changes(&s, max, &[("limit[1]", 25.0)]).unwrap_err();
        assert!(e.to_string().contains("(0, 20]"), "{e}");
        assert!(apply_changes(&s, max, &[]).is_err());
    }

    /// A parameter named twice in one set is refused, naming it (the last value was
    /// kept without a word), also through an alias or an array's element.
    #[test]
    fn a_parameter_named_twice_is_refused() {
        let s = state();
        let max = [240.0, 20.0];
        for changes in [
            &[("k2", 0.5), ("k2", 0.6)][..],
            &[("k3[1]", 150.0), ("alpha1", 40.0), ("k3[1]", 160.0)],
            &[("limit[0]", 40.0), ("torque_limit[0]", 30.0)],
        ] {
            let e = apply_changes(&s, max, changes).unwrap_err();
            assert!(matches!(e, TuningError::Twice { .. }), "{changes:?}: {e}");
            let second = changes.last().unwrap().0;
            assert_eq!(
                e.to_string(),
                format!("{second} is given twice in one set; allowed: each parameter once")
            );
        }
        assert!(check_each_once(["k2", "k1", "nope", "nope"]).is_ok());
    }

    #[test]
    fn assignments_parse() {
        assert_eq!(
            parse_assignment("k2=0.8").unwrap(),
            vec![("k2".into(), 0.8)]
        );
        let l = parse_assignment("limit=40,10").unwrap();
        assert_eq!(
            l,
            vec![("limit[0]".into(), 40.0), ("limit[1]".into(), 10.0)]
        );
        assert!(parse_assignment("limit=40").is_err());
        assert!(parse_assignment("k2").is_err());
        assert!(parse_assignment("k2=abc").is_err());
        assert!(parse_assignment("k2=NaN").unwrap()[0].1.is_nan());
    }

    #[test]
    fn response_message_truncates() {
        let mut r = TuningResponse::default();
        r.set_message(&"é".repeat(300));
        assert!(r.message().len() <= TUNING_MESSAGE_LEN);
        assert!(r.message().chars().all(|c| c == 'é'));
    }
}
