//! The key expressions of one link and the liveliness tokens that say which side is there.

use super::link_error::LinkError;

/// A layout as its liveliness token carries it (`:` is not allowed in a key chunk).
pub fn token_layout(layout: &str) -> String {
    layout.replace(':', "_")
}

/// The key expressions of one link: `msr-hil/<link>/...`.
#[derive(Debug, Clone)]
pub struct Keys {
    link: String,
}

impl Keys {
    /// Keys of link `link` (checked like an instance name).
    pub fn new(link: &str) -> Result<Self, LinkError> {
        msr_shared::services::validate_instance(link)
            .map_err(|_| LinkError::Name(link.to_string()))?;
        Ok(Self {
            link: link.to_string(),
        })
    }
    /// The link name.
    pub fn link(&self) -> &str {
        &self.link
    }
    /// Every key of the link, `msr-hil/<link>/**`: all the far side may touch.
    pub fn all(&self) -> String {
        format!("msr-hil/{}/**", self.link)
    }
    /// The key of stream `leaf` (a service leaf name, e.g. `command`).
    pub fn data(&self, leaf: &str) -> String {
        format!("msr-hil/{}/{leaf}", self.link)
    }
    /// The liveliness token of side `side` (`plant` or `controller`), carrying the layout
    /// both must agree on (see [`super::wire_bytes::layout_id`]).
    pub fn alive(&self, side: &str, layout: &str) -> String {
        format!(
            "msr-hil/{}/alive/{side}/{}",
            self.link,
            token_layout(layout)
        )
    }
    /// Every liveliness token of side `side`, whatever its layout.
    pub fn alive_any(&self, side: &str) -> String {
        format!("msr-hil/{}/alive/{side}/*", self.link)
    }
    /// The queries of live tuning ([`super::tuning`]).
    pub fn tuning(&self) -> String {
        format!("msr-hil/{}/tuning", self.link)
    }
    /// The raw ping-pong of `msr-hil latency --remote` (ping and pong keys).
    pub fn ping(&self) -> (String, String) {
        (
            format!("msr-hil/{}/ping", self.link),
            format!("msr-hil/{}/pong", self.link),
        )
    }
}
