//! [`RunWriter`]: writes `run.mcap` — the four numeric topics as `ros2msg`/`cdr`, events as
//! JSON, metadata records — in zstd chunks that are closed and flushed to the file at least
//! once per [`WriterOptions::flush_interval`], so a killed recorder loses at most that much.

use super::schemas::{
    CDR, CdrMessage, EVENT_SCHEMA, EVENT_SCHEMA_NAME, JSON, JSONSCHEMA, ROS2MSG, RecordedMessage,
};
use super::{McapWriteError, SCENARIO_METADATA, SCENARIO_TOML_KEY, TOPIC_COUNT, cdr::CdrWriter};
use crate::recording::run_data::topics;
use mcap::records::{MessageHeader, Metadata};
use msr_shared::Scenario;
use msr_shared::wire::{Command, ControllerTelemetry, LinkPassage, PlantTruth, SensorFrame};
use std::collections::BTreeMap;
use std::fs::File;
use std::io::BufWriter;
use std::path::{Path, PathBuf};
use std::time::{Duration, Instant};

/// How the chunks of a run file are compressed. Every MCAP reader (Foxglove, the `mcap`
/// CLI, Python's `mcap`) reads all three.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Default, clap::ValueEnum, serde::Serialize)]
#[serde(rename_all = "lowercase")]
pub enum Compression {
    /// zstd at [`WriterOptions::zstd_level`]: the smallest files (~9 MB for the 10 s paper
    /// run), ~6 µs of recorder CPU per control cycle.
    #[default]
    Zstd,
    /// LZ4: ~1.3x the size, about half the CPU.
    Lz4,
    /// Uncompressed (~18 MB for the 10 s paper run): the least CPU. In lockstep the
    /// recorder shares the two cores with the loop, so its CPU is the run's wall time.
    None,
}

impl Compression {
    /// The default for a time mode: zstd in realtime (the recorder has ~500 µs of idle
    /// core per cycle), none in lockstep (measured on the 10 s paper run: zstd makes the
    /// loop ~100 ms slower, lz4 ~40 ms).
    pub fn for_mode(mode: msr_shared::config::TimeMode) -> Self {
        match mode {
            msr_shared::config::TimeMode::Realtime => Compression::Zstd,
            msr_shared::config::TimeMode::Lockstep => Compression::None,
        }
    }

    /// The name used on the command line and in the MCAP chunk records' `compression`.
    pub fn name(self) -> &'static str {
        match self {
            Compression::Zstd => "zstd",
            Compression::Lz4 => "lz4",
            Compression::None => "none",
        }
    }
}

/// Tuning of a [`RunWriter`].
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct WriterOptions {
    /// A chunk is closed and the file flushed once this much time has passed since the last
    /// flush (checked on every write and by [`RunWriter::flush_if_due`]).
    pub flush_interval: Duration,
    /// A chunk is also closed once it holds this many uncompressed bytes.
    pub chunk_bytes: u64,
    /// Chunk compression.
    pub compression: Compression,
    /// zstd level (1 = fastest; 3 is zstd's default).
    pub zstd_level: u32,
}

impl Default for WriterOptions {
    fn default() -> Self {
        Self {
            flush_interval: Duration::from_secs(1),
            chunk_bytes: 4 << 20,
            compression: Compression::Zstd,
            zstd_level: 1,
        }
    }
}

/// What a finished file holds.
#[derive(Debug, Clone, PartialEq, Eq)]
pub struct WriteSummary {
    /// Messages written per topic (all five topics, zeros included).
    pub messages: BTreeMap<&'static str, u64>,
    /// Chunks in the file.
    pub chunks: u32,
    /// File size, bytes.
    pub bytes: u64,
}

/// Writes one run's MCAP file.
pub struct RunWriter {
    path: PathBuf,
    mcap: mcap::Writer<BufWriter<File>>,
    /// Channel id per slot of [`TOPICS`] (the link's: once it has a message).
    channels: [u16; TOPIC_COUNT],
    /// The link's channel is added with its first message: a run without link faults
    /// has none.
    link_channel: Option<u16>,
    counts: [u64; TOPIC_COUNT],
    buf: CdrWriter,
    opts: WriterOptions,
    last_flush: Instant,
    writes_since_check: u32,
}

impl std::fmt::Debug for RunWriter {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        f.debug_struct("RunWriter")
            .field("path", &self.path)
            .field("counts", &self.counts)
            .finish_non_exhaustive()
    }
}

/// The topics of `run.mcap`, in slot order: the four numeric topics then events.
pub const TOPICS: [&str; TOPIC_COUNT] = msr_shared::streams::TOPICS;
const EVENTS_SLOT: usize = msr_shared::streams::Stream::Events.slot();
const LINK_SLOT: usize = msr_shared::streams::Stream::Link.slot();
/// Writes between two looks at the clock inside [`RunWriter::write`].
const CLOCK_CHECK_EVERY: u32 = 128;

impl RunWriter {
    /// Creates (truncates) `path` with the default [`WriterOptions`] and writes the schemas
    /// and channels, flushed to the file at once.
    pub fn create(path: &Path) -> Result<Self, McapWriteError> {
        Self::create_with(path, WriterOptions::default())
    }

    /// Like [`RunWriter::create`], with explicit options.
    pub fn create_with(path: &Path, opts: WriterOptions) -> Result<Self, McapWriteError> {
        let file = File::create(path).map_err(|source| McapWriteError::Create {
            path: path.to_path_buf(),
            source,
        })?;
        let err = |source| McapWriteError::Write {
            path: path.to_path_buf(),
            cause: source,
        };
        let options = mcap::WriteOptions::new()
            .compression(match opts.compression {
                Compression::Zstd => Some(mcap::Compression::Zstd),
                Compression::Lz4 => Some(mcap::Compression::Lz4),
                Compression::None => None,
            })
            .compression_level(match opts.compression {
                Compression::Zstd => opts.zstd_level,
                // lz4's fastest; none ignores it.
                _ => 0,
            })
            // Compress on the recorder thread: no zstd worker threads on a 2-core box.
            .compression_threads(0)
            .chunk_size(Some(opts.chunk_bytes))
            .library(format!(
                "msr-hil/{} {}",
                env!("CARGO_PKG_VERSION"),
                mcap::LIBRARY_IDENTIFIER
            ));
        let mut mcap = options
            .create(BufWriter::with_capacity(256 << 10, file))
            .map_err(err)?;
        let mut channels = [0u16; TOPIC_COUNT];
        let none = BTreeMap::new();
        let numeric: [(&str, String); 4] = [
            (SensorFrame::SCHEMA_NAME, SensorFrame::schema()),
            (Command::SCHEMA_NAME, Command::schema()),
            (
                ControllerTelemetry::SCHEMA_NAME,
                ControllerTelemetry::schema(),
            ),
            (PlantTruth::SCHEMA_NAME, PlantTruth::schema()),
        ];
        for (i, (name, text)) in numeric.iter().enumerate() {
            let schema = mcap
                .add_schema(name, ROS2MSG, text.as_bytes())
                .map_err(err)?;
            channels[i] = mcap
                .add_channel(schema, TOPICS[i], CDR, &none)
                .map_err(err)?;
        }
        let schema = mcap
            .add_schema(EVENT_SCHEMA_NAME, JSONSCHEMA, EVENT_SCHEMA.as_bytes())
            .map_err(err)?;
        channels[EVENTS_SLOT] = mcap
            .add_channel(schema, topics::EVENTS, JSON, &none)
            .map_err(err)?;
        // The first chunk holds only schemas and channels, and reaches the file now.
        mcap.flush().map_err(err)?;
        Ok(Self {
            path: path.to_path_buf(),
            mcap,
            channels,
            link_channel: None,
            counts: [0; TOPIC_COUNT],
            buf: CdrWriter::with_capacity(1024),
            opts,
            last_flush: Instant::now(),
            writes_since_check: 0,
        })
    }

    /// The file being written.
    pub fn path(&self) -> &Path {
        &self.path
    }

    fn err(&self, source: mcap::McapError) -> McapWriteError {
        McapWriteError::Write {
            path: self.path.clone(),
            cause: source,
        }
    }

    /// Writes a metadata record `name` (it closes the current chunk, so write metadata at
    /// the start or the end of a run, not per message).
    pub fn write_metadata(
        &mut self,
        name: &str,
        entries: &BTreeMap<String, String>,
    ) -> Result<(), McapWriteError> {
        let record = Metadata {
            name: name.to_string(),
            metadata: entries.clone(),
        };
        self.mcap.write_metadata(&record).map_err(|e| self.err(e))
    }

    /// Writes the resolved scenario as metadata `scenario`, key `toml`.
    pub fn write_scenario(&mut self, scenario: &Scenario) -> Result<(), McapWriteError> {
        let m = BTreeMap::from([(SCENARIO_TOML_KEY.to_string(), scenario.to_toml())]);
        self.write_metadata(SCENARIO_METADATA, &m)
    }

    /// Writes one wire message on its topic: log and publish time are the header's
    /// `stamp_ns`, the MCAP sequence is the header `seq` (truncated to 32 bits).
    #[inline]
    pub fn write<T: RecordedMessage>(&mut self, msg: &T) -> Result<(), McapWriteError> {
        let h = msg.header();
        msg.encode(&mut self.buf);
        let slot = T::SLOT;
        if slot == LINK_SLOT && self.link_channel.is_none() {
            self.add_link_channel()?;
        }
        let header = MessageHeader {
            channel_id: self.channels[slot],
            sequence: h.seq as u32,
            log_time: h.stamp_ns,
            publish_time: h.stamp_ns,
        };
        self.mcap
            .write_to_known_channel(&header, self.buf.bytes())
            .map_err(|e| McapWriteError::Write {
                path: self.path.clone(),
                cause: e,
            })?;
        self.counts[slot] += 1;
        self.tick()
    }

    /// Adds the link's schema and channel (with its first message).
    #[cold]
    fn add_link_channel(&mut self) -> Result<(), McapWriteError> {
        let schema = self
            .mcap
            .add_schema(
                LinkPassage::SCHEMA_NAME,
                ROS2MSG,
                LinkPassage::schema().as_bytes(),
            )
            .map_err(|e| self.err(e))?;
        let id = self
            .mcap
            .add_channel(schema, TOPICS[LINK_SLOT], CDR, &BTreeMap::new())
            .map_err(|e| self.err(e))?;
        self.channels[LINK_SLOT] = id;
        self.link_channel = Some(id);
        Ok(())
    }

    /// Writes one JSON event (`json` should be a JSON object) at `log_time_ns`.
    pub fn write_event(
        &mut self,
        log_time_ns: u64,
        sequence: u32,
        json: &str,
    ) -> Result<(), McapWriteError> {
        let header = MessageHeader {
            channel_id: self.channels[EVENTS_SLOT],
            sequence,
            log_time: log_time_ns,
            publish_time: log_time_ns,
        };
        self.mcap
            .write_to_known_channel(&header, json.as_bytes())
            .map_err(|e| self.err(e))?;
        self.counts[EVENTS_SLOT] += 1;
        self.tick()
    }

    #[inline]
    fn tick(&mut self) -> Result<(), McapWriteError> {
        self.writes_since_check += 1;
        if self.writes_since_check >= CLOCK_CHECK_EVERY {
            self.flush_if_due()?;
        }
        Ok(())
    }

    /// Closes the chunk and flushes the file if [`WriterOptions::flush_interval`] has passed
    /// since the last flush. Returns whether it flushed. Call it when idle, too.
    pub fn flush_if_due(&mut self) -> Result<bool, McapWriteError> {
        self.writes_since_check = 0;
        if self.last_flush.elapsed() >= self.opts.flush_interval {
            self.flush()?;
            return Ok(true);
        }
        Ok(false)
    }

    /// Closes the current chunk and flushes everything written so far to the file.
    pub fn flush(&mut self) -> Result<(), McapWriteError> {
        self.last_flush = Instant::now();
        self.mcap.flush().map_err(|e| self.err(e))
    }

    /// Messages written so far, per slot of [`TOPICS`].
    pub fn counts(&self) -> [u64; TOPIC_COUNT] {
        self.counts
    }

    /// Writes the summary and footer, flushes and syncs the file.
    pub fn finish(mut self) -> Result<WriteSummary, McapWriteError> {
        let summary = self.mcap.finish().map_err(|e| self.err(e))?;
        let io_err = |path: &Path, e: std::io::Error| McapWriteError::Write {
            path: path.to_path_buf(),
            cause: mcap::McapError::Io(e),
        };
        let path = self.path.clone();
        let file = self
            .mcap
            .into_inner()
            .into_inner()
            .map_err(|e| io_err(&path, e.into_error()))?;
        file.sync_all().map_err(|e| io_err(&path, e))?;
        let bytes = file.metadata().map_err(|e| io_err(&path, e))?.len();
        Ok(WriteSummary {
            messages: TOPICS.iter().copied().zip(self.counts).collect(),
            chunks: summary.stats.map(|s| s.chunk_count).unwrap_or(0),
            bytes,
        })
    }
}
