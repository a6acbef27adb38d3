//! The bench's processes: the plant daemon and controller binaries, instances, signals,
//! exit causes, users, sockets.

mod controller_processes;
mod exit_blame;
mod instance;
mod listening_sockets;
mod lockstep_wait;
mod plant_daemon;
mod signals;
mod standalone;
mod users;
