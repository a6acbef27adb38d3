//! Fault injection: each class with the real processes, the campaign and its shards, the
//! network outage.

mod campaign_shards;
mod injection;
mod network_outage;
