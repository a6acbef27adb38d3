//! Fault injection tools above the run: live injection into a running bench ([`live`],
//! `msr-hil fault`) and the campaign over the whole catalogue ([`campaign`], `msr-hil
//! faults`), with its table ([`row`]), its shards ([`shard`]), its completeness checks ([`complete`]) and its
//! JUnit report ([`junit`]). The process and timing faults of one run are executed by the
//! run machinery ([`crate::machine::faults`]).

pub mod campaign;
pub mod complete;
pub mod junit;
pub mod live;
pub mod row;
pub mod shard;
