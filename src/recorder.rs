//! The recorder: subscribes to every service and writes run.mcap off the real-time path.
