//! Who may link: the bridge's transport, its authentication and what the far side may
//! touch.
//!
//! - **Between hosts, mutual TLS** ([`Security::Tls`]): Zenoh's TLS transport (TLS 1.3,
//!   rustls) with a client certificate on both ends, both signed by the link's own CA
//!   (`msr-hil bridge --make-credentials`, [`super::credentials`]). The listening side
//!   checks the connecting side's certificate against that CA alone; the connecting side
//!   checks the listener's chain (Zenoh adds the public web roots to that check, and checks
//!   no host name, so that a lab need not name its hosts' addresses in the certificates).
//!   What pins the far side is the access control below: it admits only the far side's
//!   certificate common name, `msr-hil <side> <link id>`, which only this link's CA has
//!   signed (a public CA issues host names, never a name with spaces).
//! - **On loopback, plain TCP** ([`Security::Loopback`]): every endpoint on 127.0.0.0/8,
//!   `::1` or `localhost` (what `--remote-controller loopback` uses).
//! - **Plain TCP beyond loopback only when asked** ([`Security::Insecure`], `--insecure`):
//!   refused otherwise, naming what to give instead.
//!
//! In every mode the session admits one peer (Zenoh's `transport/unicast/max_sessions` =
//! 1, see [`super::admission`] for the count of refusals), and its access control
//! (`access_control`, default deny) lets that peer publish, subscribe, query, reply and
//! declare liveliness only under the link's own keys, `msr-hil/<link>/**`, both ways.

use super::Side;
use super::keys::Keys;
use super::link_error::LinkError;
use std::net::IpAddr;
use std::os::unix::fs::MetadataExt;
use std::path::{Path, PathBuf};

/// The link's CA certificate, in the credentials folder and in each side's folder.
pub const CA_FILE: &str = "ca.pem";
/// A side's certificate (signed by the link's CA; common name `msr-hil <side> <link id>`).
pub const CERT_FILE: &str = "cert.pem";
/// A side's private key (PKCS#8 PEM, owner-only).
pub const KEY_FILE: &str = "key.pem";
/// A side's identity: its side, the link id, its and its far side's common names.
pub const IDENTITY_FILE: &str = "link.json";

/// The common name of `side`'s certificate for link id `id`.
pub fn common_name(side: Side, id: &str) -> String {
    format!("msr-hil {} {id}", side.name())
}

/// The flags a command gives for the security options, so that a refusal names the flags
/// of the command that was run (`msr-hil bridge`: `--tls`, `--insecure`; `msr-hil run`:
/// `--remote-tls`, `--remote-insecure`).
#[derive(Debug, Clone, Copy)]
pub struct Flags {
    /// The credentials folder's flag.
    pub tls: &'static str,
    /// The flag that allows plain TCP beyond loopback.
    pub insecure: &'static str,
}

/// `msr-hil bridge`'s flags.
pub const BRIDGE_FLAGS: Flags = Flags {
    tls: "--tls",
    insecure: "--insecure",
};

/// Refusals of the security options (bad input: exit 2).
#[derive(Debug, thiserror::Error)]
pub enum SecurityError {
    /// Plain TCP to or from an address beyond this host, not asked for.
    #[error(
        "{endpoint} is not a loopback address, and plain TCP there has no authentication or encryption: anyone who reaches it could link as the far side (feed the controller register windows, or send the plant commands). Give {tls} DIR (the side's credentials, written once by `msr-hil bridge --make-credentials DIR`) with tls/{addr}, or {insecure} to link without authentication (a warning, recorded in bridge.json and the run's events)"
    )]
    PlainBeyondLoopback {
        /// The endpoint.
        endpoint: String,
        /// Its HOST:PORT.
        addr: String,
        /// The credentials flag.
        tls: &'static str,
        /// The insecure flag.
        insecure: &'static str,
    },
    /// A TLS endpoint without credentials.
    #[error(
        "{endpoint} is a TLS endpoint and needs the side's credentials: give {tls} DIR (written once by `msr-hil bridge --make-credentials DIR`)"
    )]
    TlsWithoutCredentials {
        /// The endpoint.
        endpoint: String,
        /// The credentials flag.
        tls: &'static str,
    },
    /// Credentials with a plain TCP endpoint.
    #[error(
        "with {tls} every endpoint is tls/HOST:PORT (mutual TLS); got {endpoint}: write tls/{addr}"
    )]
    TcpWithCredentials {
        /// The endpoint.
        endpoint: String,
        /// Its HOST:PORT.
        addr: String,
        /// The credentials flag.
        tls: &'static str,
    },
    /// Both the credentials and the insecure flag.
    #[error(
        "{tls} and {insecure} together: give one (mutual TLS, or plain TCP without authentication)"
    )]
    Both {
        /// The credentials flag.
        tls: &'static str,
        /// The insecure flag.
        insecure: &'static str,
    },
    /// A credentials folder that cannot be used.
    #[error("credentials {}: {reason}", path.display())]
    Credentials {
        /// The file or folder.
        path: PathBuf,
        /// What is wrong and what to do.
        reason: String,
    },
}

/// One side's credentials, checked: the files exist, the key is owner-only, and they are
/// this side's.
#[derive(Debug, Clone)]
pub struct Credentials {
    /// The side's folder (absolute).
    pub dir: PathBuf,
    /// The link id the credentials were made for.
    pub link_id: String,
    /// This side's certificate common name.
    pub common_name: String,
    /// The far side's certificate common name: the one peer the access control admits.
    pub peer_common_name: String,
}

impl Credentials {
    /// Loads `side`'s credentials from `dir`: the side's folder (`DIR/plant`) or the
    /// folder `--make-credentials` wrote (then its `plant/` or `controller/`).
    pub fn load(dir: &Path, side: Side) -> Result<Self, SecurityError> {
        let err = |path: &Path, reason: String| SecurityError::Credentials {
            path: path.to_path_buf(),
            reason,
        };
        let side_dir = if dir.join(IDENTITY_FILE).is_file() {
            dir.to_path_buf()
        } else if dir.join(side.name()).join(IDENTITY_FILE).is_file() {
            dir.join(side.name())
        } else {
            return Err(err(
                dir,
                format!(
                    "no {IDENTITY_FILE} here nor in {}/: give the folder `msr-hil bridge --make-credentials DIR` wrote (DIR or DIR/{})",
                    side.name(),
                    side.name()
                ),
            ));
        };
        let side_dir = side_dir
            .canonicalize()
            .map_err(|e| err(&side_dir, e.to_string()))?;
        let id_path = side_dir.join(IDENTITY_FILE);
        let text = std::fs::read_to_string(&id_path).map_err(|e| err(&id_path, e.to_string()))?;
        let v: serde_json::Value = serde_json::from_str(&text).map_err(|e| {
            err(
                &id_path,
                format!("not the JSON --make-credentials writes: {e}"),
            )
        })?;
        let field = |k: &str| {
            v[k].as_str().map(str::to_string).ok_or_else(|| {
                err(
                    &id_path,
                    format!("no \"{k}\"; make the credentials again with --make-credentials"),
                )
            })
        };
        let theirs = field("side")?;
        if theirs != side.name() {
            return Err(err(
                &side_dir,
                format!(
                    "these are the {theirs} side's credentials, and this is the {} side: give the {} folder",
                    side.name(),
                    side.name()
                ),
            ));
        }
        let link_id = field("link_id")?;
        let c = Self {
            dir: side_dir,
            common_name: common_name(side, &link_id),
            peer_common_name: common_name(side.other(), &link_id),
            link_id,
        };
        for f in [CA_FILE, CERT_FILE, KEY_FILE] {
            let p = c.dir.join(f);
            if !p.is_file() {
                return Err(err(
                    &p,
                    "missing; make the credentials again with --make-credentials".into(),
                ));
            }
        }
        let key = c.key();
        let mode = std::fs::metadata(&key)
            .map_err(|e| err(&key, e.to_string()))?
            .mode();
        if mode & 0o077 != 0 {
            return Err(err(
                &key,
                format!(
                    "the private key is readable by others (mode {:03o}); allowed: owner-only: chmod 600 {}",
                    mode & 0o777,
                    key.display()
                ),
            ));
        }
        Ok(c)
    }
    /// The link's CA certificate.
    pub fn ca(&self) -> PathBuf {
        self.dir.join(CA_FILE)
    }
    /// This side's certificate.
    pub fn cert(&self) -> PathBuf {
        self.dir.join(CERT_FILE)
    }
    /// This side's private key.
    pub fn key(&self) -> PathBuf {
        self.dir.join(KEY_FILE)
    }
}

/// How a bridge's link is secured.
#[derive(Debug, Clone)]
pub enum Security {
    /// Plain TCP, every endpoint on loopback.
    Loopback,
    /// Mutual TLS with these credentials.
    Tls(Credentials),
    /// Plain TCP beyond loopback, asked for (`--insecure`).
    Insecure,
}

/// The `HOST:PORT` of an endpoint (`tcp/HOST:PORT`, `tls/HOST:PORT`).
fn addr_of(endpoint: &str) -> &str {
    endpoint.split_once('/').map_or(endpoint, |(_, a)| a)
}

/// Whether an endpoint's host is this host only: 127.0.0.0/8, `::1` or `localhost`
/// (`0.0.0.0` and `::` are every address, not loopback).
pub fn is_loopback(endpoint: &str) -> bool {
    let addr = addr_of(endpoint);
    let host = addr.rsplit_once(':').map_or(addr, |(h, _)| h);
    let host = host.trim_start_matches('[').trim_end_matches(']');
    host.eq_ignore_ascii_case("localhost")
        || host.parse::<IpAddr>().is_ok_and(|ip| ip.is_loopback())
}

impl Security {
    /// Chooses the link's security from the endpoints and the options: mutual TLS with
    /// `tls` (every endpoint `tls/`), plain TCP on loopback, or plain TCP beyond it when
    /// `insecure`; anything else is refused, naming what to give.
    pub fn choose(
        endpoints: &[String],
        tls: Option<&Path>,
        insecure: bool,
        side: Side,
        flags: Flags,
    ) -> Result<Self, SecurityError> {
        if tls.is_some() && insecure {
            return Err(SecurityError::Both {
                tls: flags.tls,
                insecure: flags.insecure,
            });
        }
        if let Some(dir) = tls {
            if let Some(e) = endpoints.iter().find(|e| !e.starts_with("tls/")) {
                return Err(SecurityError::TcpWithCredentials {
                    endpoint: e.clone(),
                    addr: addr_of(e).to_string(),
                    tls: flags.tls,
                });
            }
            return Ok(Self::Tls(Credentials::load(dir, side)?));
        }
        if let Some(e) = endpoints.iter().find(|e| e.starts_with("tls/")) {
            return Err(SecurityError::TlsWithoutCredentials {
                endpoint: e.clone(),
                tls: flags.tls,
            });
        }
        match endpoints.iter().find(|e| !is_loopback(e)) {
            None => Ok(Self::Loopback),
            Some(_) if insecure => Ok(Self::Insecure),
            Some(e) => Err(SecurityError::PlainBeyondLoopback {
                endpoint: e.clone(),
                addr: addr_of(e).to_string(),
                tls: flags.tls,
                insecure: flags.insecure,
            }),
        }
    }

    /// The mode's name, as `bridge.json` and the events say it.
    pub fn name(&self) -> &'static str {
        match self {
            Self::Loopback => "loopback-tcp",
            Self::Tls(_) => "mutual-tls",
            Self::Insecure => "insecure-tcp",
        }
    }

    /// The warning `--insecure` prints, or `None`.
    pub fn warning(&self, endpoints: &str) -> Option<String> {
        matches!(self, Self::Insecure).then(|| {
            format!(
                "warning: --insecure: the link ({endpoints}) is plain TCP beyond this host, neither authenticated nor encrypted: anyone who reaches it can link as the far side (feed the controller register windows, or send the plant commands); use mutual TLS (`msr-hil bridge --make-credentials DIR`, then --tls) on any network a stranger can reach"
            )
        })
    }

    /// What `bridge.json` records (`security`).
    pub fn report(&self) -> serde_json::Value {
        let c = match self {
            Self::Tls(c) => Some(c),
            _ => None,
        };
        serde_json::json!({
            "mode": self.name(),
            "transport": if c.is_some() { "tls" } else { "tcp" },
            "authenticated": c.is_some(),
            "encrypted": c.is_some(),
            "insecure": matches!(self, Self::Insecure),
            "credentials": c.map(|c| c.dir.display().to_string()),
            "common_name": c.map(|c| c.common_name.clone()),
            "peer_common_name": c.map(|c| c.peer_common_name.clone()),
            "max_peers": MAX_PEERS,
        })
    }

    /// Sets the session's TLS (mutual TLS mode), its one peer and its access control.
    pub(super) fn apply(&self, c: &mut zenoh::Config, keys: &Keys) -> Result<(), LinkError> {
        let mut set = |k: &str, v: String| {
            c.insert_json5(k, &v).map_err(|e| LinkError::Zenoh {
                what: format!("config {k} = {v}"),
                reason: e.to_string(),
            })
        };
        let path = |p: PathBuf| serde_json::Value::String(p.display().to_string()).to_string();
        if let Self::Tls(cr) = self {
            set("transport/link/tls/root_ca_certificate", path(cr.ca()))?;
            for end in ["listen", "connect"] {
                set(
                    &format!("transport/link/tls/{end}_certificate"),
                    path(cr.cert()),
                )?;
                set(
                    &format!("transport/link/tls/{end}_private_key"),
                    path(cr.key()),
                )?;
            }
            set("transport/link/tls/enable_mtls", "true".into())?;
            // The far side is pinned by its certificate's common name (the access control
            // below), not by the host name in the endpoint: a lab's addresses need not be
            // known when the credentials are made.
            set("transport/link/tls/verify_name_on_connect", "false".into())?;
        }
        set("transport/unicast/max_sessions", MAX_PEERS.to_string())?;
        set("access_control", self.access_control(keys).to_string())
    }

    /// The access control: default deny; the far side (by its certificate's common name in
    /// mutual TLS; the one peer otherwise) may do everything under the link's keys, both
    /// ways, and nothing else.
    fn access_control(&self, keys: &Keys) -> serde_json::Value {
        let mut subject = serde_json::json!({"id": "far-side"});
        if let Self::Tls(c) = self {
            subject["cert_common_names"] = serde_json::json!([c.peer_common_name]);
        }
        serde_json::json!({
            "enabled": true,
            "default_permission": "deny",
            "rules": [{
                "id": "the-link",
                "messages": [
                    "put", "delete", "declare_subscriber", "query", "declare_queryable",
                    "reply", "liveliness_token", "declare_liveliness_subscriber",
                    "liveliness_query"
                ],
                "flows": ["ingress", "egress"],
                "permission": "allow",
                "key_exprs": [keys.all()],
            }],
            "subjects": [subject],
            "policies": [{"rules": ["the-link"], "subjects": ["far-side"]}],
        })
    }
}

/// Peers a bridge's session admits at once: the far side.
pub const MAX_PEERS: usize = 1;

#[cfg(test)]
mod tests {
    use super::*;

    fn choose(endpoints: &[&str], tls: Option<&Path>, insecure: bool) -> Result<Security, String> {
        let e: Vec<String> = endpoints.iter().map(|s| s.to_string()).collect();
        Security::choose(&e, tls, insecure, Side::Plant, BRIDGE_FLAGS).map_err(|e| e.to_string())
    }

    #[test]
    fn loopback_is_this_host_only() {
        for e in [
            "tcp/127.0.0.1:7447",
            "tcp/127.8.9.1:1",
            "tcp/[::1]:7447",
            "tcp/localhost:7447",
        ] {
            assert!(is_loopback(e), "{e}");
        }
        for e in [
            "tcp/0.0.0.0:7447",
            "tcp/[::]:7447",
            "tcp/10.203.0.2:7447",
            "tcp/robot:7447",
        ] {
            assert!(!is_loopback(e), "{e}");
        }
    }

    #[test]
    fn plain_tcp_beyond_loopback_is_refused_unless_insecure_and_names_what_to_give() {
        assert!(matches!(
            choose(&["tcp/127.0.0.1:7447"], None, false),
            Ok(Security::Loopback)
        ));
        let e = choose(&["tcp/127.0.0.1:1", "tcp/10.203.0.2:7447"], None, false).unwrap_err();
        assert!(
            e.contains("tcp/10.203.0.2:7447 is not a loopback address")
                && e.contains("--tls DIR")
                && e.contains("tls/10.203.0.2:7447")
                && e.contains("--make-credentials")
                && e.contains("--insecure"),
            "{e}"
        );
        assert!(matches!(
            choose(&["tcp/10.203.0.2:7447"], None, true),
            Ok(Security::Insecure)
        ));
        let e = choose(&["tls/10.203.0.2:7447"], None, false).unwrap_err();
        assert!(
            e.contains("needs the side's credentials: give --tls DIR"),
            "{e}"
        );
        let e = choose(&["tcp/10.203.0.2:7447"], Some(Path::new("/nowhere")), false).unwrap_err();
        assert!(e.contains("write tls/10.203.0.2:7447"), "{e}");
        let e = choose(&["tls/10.203.0.2:7447"], Some(Path::new("/nowhere")), true).unwrap_err();
        assert!(e.contains("--tls and --insecure together"), "{e}");
        let e = choose(&["tls/10.203.0.2:7447"], Some(Path::new("/nowhere")), false).unwrap_err();
        assert!(e.contains("no link.json here"), "{e}");
    }

    #[test]
    fn the_access_control_admits_the_far_sides_common_name_under_the_links_keys_only() {
        let keys = Keys::new("l1").unwrap();
        let c = Credentials {
            dir: PathBuf::from("/c"),
            link_id: "ab".into(),
            common_name: common_name(Side::Plant, "ab"),
            peer_common_name: common_name(Side::Controller, "ab"),
        };
        let acl = Security::Tls(c).access_control(&keys);
        assert_eq!(acl["default_permission"], "deny");
        assert_eq!(
            acl["rules"][0]["key_exprs"],
            serde_json::json!(["msr-hil/l1/**"])
        );
        assert_eq!(
            acl["subjects"][0]["cert_common_names"],
            serde_json::json!(["msr-hil controller ab"])
        );
        // Zenoh takes it (its own parser and validation).
        let mut z = zenoh::Config::default();
        Security::Loopback.apply(&mut z, &keys).unwrap();
    }
}
