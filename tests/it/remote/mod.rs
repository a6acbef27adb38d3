//! The remote controller over Zenoh: across network namespaces, and who may link a bridge.

mod controller;
mod security;
