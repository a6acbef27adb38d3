//! The MCAP topics and schemas page, from the schema list of [`crate::recording::mcap_io::schemas`].

use super::generated_note;
use crate::recording::mcap_io::schemas::{self, RecordedMessage};
use msr_shared::wire::{Command, ControllerTelemetry, LinkPassage, PlantTruth, SensorFrame};

fn topic<T: RecordedMessage>(what: &str) -> String {
    format!(
        "## `{}`\n\n{what}\n\nSchema `{}` (`{}`), messages `{}`:\n\n```text\n{}```\n\n",
        T::TOPIC,
        T::SCHEMA_NAME,
        schemas::ROS2MSG,
        schemas::CDR,
        T::schema()
    )
}

/// The page.
pub fn page() -> String {
    let mut out = generated_note();
    out.push_str(
        "# MCAP topics and schemas\n\n\
         `run.mcap` holds one topic per service. The numeric topics are `ros2msg` schemas \
         with CDR messages, so Foxglove and PlotJuggler plot every field directly \
         (`/msr/controller.em`, `/msr/plant.q[0]`); the header is flattened into the first \
         two fields, `seq` and `stamp_ns` (CLOCK_MONOTONIC, ns). Field meanings and units are \
         those of the wire types (`shared/src/wire.rs`).\n\n",
    );
    out.push_str(&topic::<SensorFrame>(
        "The registers the controller read: one frame per read, at its instant.",
    ));
    out.push_str(&topic::<Command>(
        "The controller's commands, each naming the frame and read instant it came from.",
    ));
    out.push_str(&topic::<ControllerTelemetry>(
        "The controller's internals, once per cycle.",
    ));
    out.push_str(&topic::<PlantTruth>(
        "The plant's true state at each read instant.",
    ));
    out.push_str(&topic::<LinkPassage>(
        "What the plant's link did while a link fault acted (the closed-loop re-simulation \
         replays it): one message per register window (`direction` 0) and per command \
         (`direction` 1), the `seq`s it sent on (`sent` of `sent_seq`: none when it dropped or \
         held the item back), and where that fell among the plant's work. A run without link \
         faults has no such topic.",
    ));
    out.push_str(&format!(
        "## `{}`\n\nLow-rate events (start, RT settings, faults, tuning, safe stops, exits) as \
         JSON, schema `{}` (`{}`), messages `{}`:\n\n```json\n{}\n```\n\n",
        crate::recording::run_data::topics::EVENTS,
        schemas::EVENT_SCHEMA_NAME,
        schemas::JSONSCHEMA,
        schemas::JSON,
        schemas::EVENT_SCHEMA
    ));
    out.push_str(&format!(
        "## `{}` (in `{}`)\n\nOnly with `msr-hil run --record-windows`: every register \
         window the plant prepared, schema `{}` (`ros2msg`, CDR):\n\n```text\n{}```\n",
        crate::recording::window_log::TOPIC,
        crate::recording::window_log::FILE,
        crate::recording::window_log::SCHEMA_NAME,
        crate::recording::window_log::SCHEMA
    ));
    out
}
