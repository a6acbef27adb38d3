//! The viewers' relay: it lives in the plant daemon's crate ([`plant_daemon::relay`]),
//! since a standing plant daemon (`plant-daemon --serve`) runs one of its own; the bench
//! starts one per realtime run.

pub use plant_daemon::relay::*;
