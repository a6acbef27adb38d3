//! The systemd readiness notification (`sd_notify(3)`), without libsystemd: one datagram
//! `READY=1` to the Unix socket named by `$NOTIFY_SOCKET`, a path or, starting with `@`,
//! an abstract socket (Linux). Without `$NOTIFY_SOCKET` (not started by systemd with
//! `Type=notify`) it does nothing.

use std::os::unix::net::UnixDatagram;

/// The environment variable systemd sets for a `Type=notify` service.
pub const NOTIFY_SOCKET: &str = "NOTIFY_SOCKET";

/// The readiness message.
pub const READY: &str = "READY=1";

/// Why the notification could not be sent.
#[derive(Debug, thiserror::Error)]
pub enum NotifyError {
    /// `$NOTIFY_SOCKET` is set but names no usable socket.
    #[error("{NOTIFY_SOCKET}={value:?} is not a socket path or an @abstract name")]
    BadAddress {
        /// The variable's value.
        value: String,
    },
    /// The socket could not be created or the datagram not sent.
    #[error("cannot send {message:?} to {NOTIFY_SOCKET}={value:?}: {source}")]
    Send {
        /// The message.
        message: String,
        /// The variable's value.
        value: String,
        /// The OS's reason.
        source: std::io::Error,
    },
}

/// Sends `READY=1` if `$NOTIFY_SOCKET` is set; `Ok(false)` if it is not.
pub fn ready() -> Result<bool, NotifyError> {
    notify(READY)
}

/// Sends `message` (newline-separated `KEY=VALUE` lines) to `$NOTIFY_SOCKET`, if set;
/// `Ok(false)` if it is not.
pub fn notify(message: &str) -> Result<bool, NotifyError> {
    match std::env::var_os(NOTIFY_SOCKET) {
        None => Ok(false),
        Some(v) => {
            let value = v.to_string_lossy().into_owned();
            send_to(&value, message).map(|()| true)
        }
    }
}

/// Sends `message` to the socket `address` (a path, or `@name` for an abstract socket).
pub fn send_to(address: &str, message: &str) -> Result<(), NotifyError> {
    let err = |source| NotifyError::Send {
        message: message.to_string(),
        value: address.to_string(),
        source,
    };
    let sock = UnixDatagram::unbound().map_err(err)?;
    if let Some(name) = address.strip_prefix('@') {
        use std::os::linux::net::SocketAddrExt;
        let addr =
            std::os::unix::net::SocketAddr::from_abstract_name(name.as_bytes()).map_err(|_| {
                NotifyError::BadAddress {
                    value: address.to_string(),
                }
            })?;
        sock.send_to_addr(message.as_bytes(), &addr).map_err(err)?;
    } else if address.starts_with('/') {
        sock.send_to(message.as_bytes(), address).map_err(err)?;
    } else {
        return Err(NotifyError::BadAddress {
            value: address.to_string(),
        });
    }
    Ok(())
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn ready_reaches_a_path_socket_and_an_abstract_one() {
        let dir = std::env::temp_dir().join(format!("msr-notify-{}", std::process::id()));
        std::fs::create_dir_all(&dir).unwrap();
        let path = dir.join("notify.sock");
        let _ = std::fs::remove_file(&path);
        let rx = UnixDatagram::bind(&path).unwrap();
        send_to(path.to_str().unwrap(), READY).unwrap();
        let mut buf = [0u8; 64];
        let n = rx.recv(&mut buf).unwrap();
        assert_eq!(&buf[..n], b"READY=1");
        let _ = std::fs::remove_dir_all(&dir);

        use std::os::linux::net::SocketAddrExt;
        let name = format!("msr-notify-test-{}", std::process::id());
        let addr = std::os::unix::net::SocketAddr::from_abstract_name(name.as_bytes()).unwrap();
        let rx = UnixDatagram::bind_addr(&addr).unwrap();
        send_to(&format!("@{name}"), READY).unwrap();
        let n = rx.recv(&mut buf).unwrap();
        assert_eq!(&buf[..n], b"READY=1");
    }

    #[test]
    fn a_relative_address_is_refused_by_name() {
        let e = send_to("notify.sock", READY).unwrap_err();
        assert!(e.to_string().contains("\"notify.sock\""), "{e}");
    }
}
