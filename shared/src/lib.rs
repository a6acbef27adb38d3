//! What every msr-hil process must agree on: the wire types that cross iceoryx2, the
//! service names, the sensor encodings of the emulated I/O board, the configuration types
//! and the physical constants of docs/model.md §4. Everything here is defined once; the plant
//! daemon, the controller and the bench all use it.

pub mod check;
pub mod clock;
pub mod config;
pub mod constants;
pub mod device;
pub mod encoding;
pub mod errors;
pub mod events;
pub mod faults;
pub mod histogram;
pub mod instance_lock;
pub mod keys;
pub mod kinematics;
pub mod overrides;
pub mod page_faults;
pub mod rng;
pub mod rt;
pub mod scenario_args;
pub mod schema;
pub mod seconds;
pub mod services;
pub mod states;
pub mod streams;
pub mod tuning;
pub mod wake;
pub mod wire;

pub use config::{ConfigError, Scenario};
