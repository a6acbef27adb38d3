//! Live tools: tuning, the live views and replay, Foxglove's own client, the terminal
//! dashboard, viewers joining a run.

mod foxglove_client;
mod subscriber_churn;
mod tools;
mod watch_terminal;
