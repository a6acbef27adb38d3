//! Reading and writing `run.mcap`: `ros2msg` schemas with CDR messages for the four numeric
//! topics (they plot directly in Foxglove and PlotJuggler), JSON events, metadata records
//! (the resolved scenario, run facts), and the recovery of a file a killed writer left.
//!
//! - [`writer::RunWriter`] writes a run, flushing a closed chunk at least once a second;
//! - [`reader::read_run`] decodes a run back into [`crate::recording::run_data::RunData`];
//! - [`recover::recover`] salvages a file without footer into a valid one.

pub mod cdr;
pub mod reader;
pub mod recover;
pub mod schemas;
pub mod writer;

#[cfg(test)]
mod tests;

pub use reader::{read_run, verify_counts};
pub use recover::{RecoverReport, recover};
pub use schemas::{CdrMessage, RecordedMessage};
pub use writer::{Compression, RunWriter, WriteSummary, WriterOptions};

use std::collections::BTreeMap;
use std::path::PathBuf;

/// Number of topics in `run.mcap` (the numeric topics and events).
pub const TOPIC_COUNT: usize = msr_shared::streams::RECORDED.len();
/// Metadata record holding the resolved scenario.
pub const SCENARIO_METADATA: &str = "scenario";
/// Key of the scenario TOML in [`SCENARIO_METADATA`].
pub const SCENARIO_TOML_KEY: &str = "toml";
/// Metadata record with the run's facts (mode, instance, start time, ...).
pub const RUN_METADATA: &str = "run";
/// Key in [`RUN_METADATA`], `"true"`: the recorder took the link's passages (topic
/// `/msr/link`, present only if a link fault acted), so a run without them had none.
pub const LINK_RECORDED_KEY: &str = "link_recorded";

/// Metadata records: name → key → value.
pub type MetadataMap = BTreeMap<String, BTreeMap<String, String>>;

/// The metadata record for a scenario (`scenario` → `toml` → its TOML), to pass to the
/// recorder with the other records.
pub fn scenario_metadata(scenario: &msr_shared::Scenario) -> (String, BTreeMap<String, String>) {
    (
        SCENARIO_METADATA.to_string(),
        BTreeMap::from([(SCENARIO_TOML_KEY.to_string(), scenario.to_toml())]),
    )
}

/// Why a run file could not be written.
#[derive(Debug, thiserror::Error)]
pub enum McapWriteError {
    /// The file could not be created.
    #[error("cannot create {}: {source}", path.display())]
    Create {
        /// The file.
        path: PathBuf,
        /// The OS error.
        source: std::io::Error,
    },
    /// Writing failed (disk full, I/O error, ...). The message names the OS's reason
    /// (e.g. `No space left on device (os error 28)`), not only mcap's wrapper of it.
    #[error("writing {} failed: {}", path.display(), mcap_cause(cause))]
    Write {
        /// The file.
        path: PathBuf,
        /// The MCAP writer's error (in the message, not chained again).
        cause: mcap::McapError,
    },
}

/// What an mcap error says, down to the OS error under its I/O wrapper ("I/O error from
/// writing, or reading a compression stream" alone does not say the disk is full).
pub fn mcap_cause(e: &mcap::McapError) -> String {
    match e {
        mcap::McapError::Io(io) => io.to_string(),
        other => msr_shared::errors::chain_text(other),
    }
}

/// Why a run file could not be read.
#[derive(Debug, thiserror::Error)]
pub enum McapReadError {
    /// The file could not be opened or read.
    #[error("cannot read {}: {source}", path.display())]
    Open {
        /// The file.
        path: PathBuf,
        /// The OS error.
        source: std::io::Error,
    },
    /// The file does not start with the MCAP magic.
    #[error("{} is not an MCAP file (it does not start with the MCAP magic bytes)", path.display())]
    NotMcap {
        /// The file.
        path: PathBuf,
    },
    /// The file has no footer: the writer did not finish it.
    #[error(
        "{} is truncated ({detail}): the recorder was probably killed before it finished the \
         file; salvage it with `msr-hil recover {} -o <fixed.mcap>`",
        path.display(),
        path.display()
    )]
    Truncated {
        /// The file.
        path: PathBuf,
        /// What is missing.
        detail: String,
    },
    /// The file is damaged (bad CRC, bad record, failed decompression).
    #[error("{} is damaged: {source}; try `msr-hil recover {} -o <fixed.mcap>`", path.display(), path.display())]
    Corrupt {
        /// The file.
        path: PathBuf,
        /// The MCAP reader's error.
        source: mcap::McapError,
    },
    /// A known topic uses a schema or encoding this bench does not read.
    #[error("{}: topic {topic} is recorded as {found}; this bench reads {expected}", path.display())]
    WrongSchema {
        /// The file.
        path: PathBuf,
        /// The topic.
        topic: String,
        /// What the file has: schema name, schema encoding, message encoding.
        found: String,
        /// What the bench expects.
        expected: String,
    },
    /// A message failed to decode.
    #[error("{}: message {index} of {topic} does not decode: {source}", path.display())]
    Decode {
        /// The file.
        path: PathBuf,
        /// The topic.
        topic: &'static str,
        /// Index of the message within its topic.
        index: usize,
        /// The CDR error.
        source: cdr::CdrError,
    },
    /// The file's statistics do not count the messages the recorder wrote.
    #[error("{}: {detail}; the file does not hold what was recorded", path.display())]
    Mismatch {
        /// The file.
        path: PathBuf,
        /// Which count differs.
        detail: String,
    },
    /// The scenario metadata record comes after the first message: the analysis, which
    /// reads the file once, needs it first (msr-hil writes it first).
    #[error(
        "{}: its `scenario` metadata record comes after the first message; the analysis \
         reads the file once and needs it before (msr-hil's recorder writes it first)",
        path.display()
    )]
    ScenarioAfterMessages {
        /// The file.
        path: PathBuf,
    },
    /// The recorded scenario does not parse.
    #[error("{}: the recorded scenario is invalid: {source}", path.display())]
    Scenario {
        /// The file.
        path: PathBuf,
        /// The configuration error.
        source: msr_shared::ConfigError,
    },
}

/// Why a file could not be recovered.
#[derive(Debug, thiserror::Error)]
pub enum RecoverError {
    /// The input could not be read.
    #[error("cannot read {}: {source}", path.display())]
    Open {
        /// The file.
        path: PathBuf,
        /// The OS error.
        source: std::io::Error,
    },
    /// The input is not MCAP at all.
    #[error(
        "{} is not an MCAP file (it does not start with the MCAP magic bytes); nothing to recover",
        path.display()
    )]
    NotMcap {
        /// The file.
        path: PathBuf,
    },
    /// Nothing in the input could be recovered: no message survived (or there never was
    /// one). No output is left behind.
    #[error(
        "{} holds no message that can be recovered ({detail}); nothing written",
        path.display()
    )]
    NoMessages {
        /// The input.
        path: PathBuf,
        /// What the input did hold.
        detail: String,
    },
    /// Output and input are the same file.
    #[error("refusing to overwrite the input {}: give another output path", path.display())]
    SameFile {
        /// The file.
        path: PathBuf,
    },
    /// The output could not be written.
    #[error(transparent)]
    Write(#[from] McapWriteError),
}
