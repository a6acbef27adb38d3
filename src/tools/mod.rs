//! The tools: commands built on the run machinery or on recordings. Attaching to a
//! standing plant daemon ([`attach`]), the remote controller ([`remote`], [`bridge`]),
//! the fault campaign and live injection ([`faults`]), the latency report ([`latency`]),
//! open-loop replay and closed-loop re-simulation ([`replay`], [`resim`]), the box's
//! readiness ([`doctor`]) and the device service's clients ([`device`]).

pub mod attach;
pub mod cycles;
#[cfg(feature = "remote")]
pub mod bridge;
pub mod device;
pub mod doctor;
pub mod faults;
pub mod latency;
pub mod remote;
pub mod replay;
pub mod resim;
