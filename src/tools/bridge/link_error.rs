//! The errors of the Zenoh side of a bridge.

/// Errors of the Zenoh side.
#[derive(Debug, thiserror::Error)]
pub enum LinkError {
    /// An endpoint that is not `tls/HOST:PORT` or `tcp/HOST:PORT`.
    #[error(
        "invalid Zenoh endpoint {endpoint:?}: {reason}; allowed: tls/HOST:PORT (mutual TLS, e.g. tls/10.203.0.1:7447) or tcp/HOST:PORT (plain TCP: on loopback, or with --insecure)"
    )]
    Endpoint {
        /// What was given.
        endpoint: String,
        /// Why it is refused.
        reason: String,
    },
    /// The link name is not usable in a key expression.
    #[error("invalid --link {0:?}: use 1 to 64 characters from [A-Za-z0-9_-]")]
    Name(String),
    /// Zenoh refused to open the session or a port.
    #[error("Zenoh: {what}: {reason}")]
    Zenoh {
        /// What was being done.
        what: String,
        /// Zenoh's reason.
        reason: String,
    },
}

/// Maps a Zenoh error to [`LinkError::Zenoh`].
pub fn zerr(what: impl Into<String>) -> impl FnOnce(zenoh::Error) -> LinkError {
    let what = what.into();
    move |e| LinkError::Zenoh {
        what,
        reason: e.to_string(),
    }
}
