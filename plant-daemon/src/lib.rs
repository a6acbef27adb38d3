//! The plant daemon: a pure model of the robot, mass–spring and impact (docs/model.md §1), the
//! emulated devices of the test bed, and the process loop that serves them over iceoryx2.
//!
//! * [`model`]: the equations of motion and RK4, pure functions.
//! * [`devices`]: amplifiers, resolvers, LVDT, watchdog.
//! * [`seam`]: the fault-injection seam: register taps, the link, the scheduler.
//! * [`faults`]: the fault injector (what fills the [`seam`]) for `[[faults]]` and live
//!   requests.
//! * [`plant`]: model + state + board as one pure struct the loops drive.
//! * [`daemon`]: the process (set-up, start and stop events, dispatch to a loop).
//! * [`realtime`], [`lockstep`]: the two loops, which drive a [`session::Session`];
//!   [`forecast`]: where the controller's next read can come (realtime).
//! * [`session`]: the running daemon's state and the steps both loops share.
//! * [`ports`]: the iceoryx2 ports (the fault service's too: the injector has none).
//! * [`device`]: the status and reset service (`msr-hil status`, `msr-hil reset`).
//! * [`sd_notify`]: the readiness notification to systemd (`Type=notify`).
//! * [`relay`]: the viewers' relay (view services for `watch`, `live`, `fault`), run by a
//!   realtime bench and by a standing daemon.
//! * [`cli`]: the command line.

// One unsafe block only: the register window's copy into its loaned sample
// (`ports::Ports::publish_window`), allowed there.
#![deny(unsafe_code)]

pub mod cli;
pub mod daemon;
pub mod device;
pub mod devices;
pub mod faults;
pub mod forecast;
pub mod lockstep;
pub mod model;
pub mod plant;
pub mod ports;
pub mod realtime;
pub mod relay;
pub mod sd_notify;
pub mod seam;
pub mod session;

/// The `source` of this process's events and the name of its iceoryx2 node.
pub const SOURCE: &str = "plant-daemon";
