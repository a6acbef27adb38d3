//! `msr-client`: the controller's side of the msr-hil contract, implemented once.
//!
//! A controller opens its bench instance ([`Client::open`], or from the environment the
//! bench sets, [`Settings::from_env`]), waits for the plant ([`Client::wait_for_plant`]:
//! latched amplifiers are cleared first), and then, every cycle, waits for its period
//! ([`Client::wait_period`]), reads the registers at the read instant ([`Client::read`],
//! or [`Client::read_checked`] with the contract's stop rules applied), sends the stamped
//! command ([`Client::send`]) and its telemetry ([`Client::send_telemetry`]), until it
//! stops ([`Client::finish`]: the FINAL command, zero torque, amplifiers disabled). Our
//! own controller runs on this crate; C, C++ and Python controllers use the same code
//! through its C ABI ([`ffi`], header `include/msr_client.h`).

pub mod client;
pub mod ffi;
pub mod helpers;
pub mod ports;
pub mod reader;
pub mod rules;
pub mod settings;

pub use client::{Checked, Client, Counts, Read, Start};
pub use settings::Settings;

use msr_shared::services::ServiceError;

/// The version of the contract (the services, the wire types and the rules): a
/// controller built against another version is refused at open. Bumped on any change a
/// controller could notice.
pub const CONTRACT_VERSION: u32 = 1;

/// What can go wrong outside a cycle.
#[derive(Debug, thiserror::Error)]
pub enum ClientError {
    /// The instance or an iceoryx2 service or port could not be opened.
    #[error(transparent)]
    Service(#[from] ServiceError),
    /// Another controller (or a bench) holds the instance's controller role.
    #[error(transparent)]
    Lock(#[from] msr_shared::instance_lock::LockError),
    /// No frame came from the plant in time.
    #[error(
        "no sensor frame from the plant on instance {instance:?} within {} s: is plant-daemon running with the same --instance and --mode?",
        msr_shared::clock::secs_text(*.timeout_s)
    )]
    PlantNeverAppeared {
        /// Instance.
        instance: String,
        /// Timeout, s.
        timeout_s: f64,
    },
    /// A setting (the environment, the scenario file, an argument) is not usable.
    #[error("{what}: {why}")]
    Setting {
        /// What is wrong.
        what: String,
        /// Why, and what is allowed.
        why: String,
    },
}
