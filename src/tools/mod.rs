//! The tools: commands built on the run machinery or on recordings. Attaching to a
//! standing plant daemon ([`attach`]), the remote controller ([`remote`], [`bridge`]),
//! the fault campaign and live injection ([`faults`]), the latency report ([`latency`]),
//! open-loop replay and closed-loop re-simulation ([`replay`], [`resim`]), the box's
//! readiness ([`doctor`]), a controller's conformance to the contract ([`conform`]) and the device service's clients ([`device`]).

pub mod attach;
#[cfg(feature = "remote")]
pub mod bridge;
pub mod compare;
pub mod conform;
pub mod cycles;
pub mod device;
pub mod doctor;
pub mod faults;
pub mod latency;
pub mod remote;
pub mod replay;
pub mod resim;
pub mod resim_faults;

use crate::machine::run::{RunArgs, RunOutcome};
use std::sync::atomic::AtomicBool;

/// Runs the bench as `msr-hil run` does: attached to a standing plant daemon (`--attach`,
/// [`attach`]), with its controller behind a link (`--remote-controller`, [`remote`]), or
/// with processes of its own ([`crate::machine::run::run`]). `interrupt` is set by the
/// Ctrl-C handler.
pub fn run(args: &RunArgs, interrupt: &AtomicBool) -> anyhow::Result<RunOutcome> {
    if args.attach.is_some() {
        return attach::run(args, crate::machine::phases::Phases::new(), interrupt);
    }
    match args.remote {
        Some(_) => remote::run(args, interrupt),
        None => crate::machine::run::run(args, interrupt),
    }
}
