//! [`read_run`]: decodes a finished `run.mcap` back into [`RunData`]; [`stream_run`]: hands
//! its records to a [`RunSink`] one at a time instead, in memory bounded by one chunk.
//!
//! The file is read in [`FEED`]-byte pieces and walked once, record by record (chunks
//! decompressed and CRC-checked on the way); messages are decoded straight from the
//! record buffer, without a copy per message.

use super::schemas::{CDR, CdrMessage, EVENT_SCHEMA_NAME, JSON, ROS2MSG, RecordedMessage};
use super::{McapReadError, SCENARIO_METADATA, SCENARIO_TOML_KEY};
use crate::recording::run_data::{Message, RunData, topics};
use mcap::records::{Record, op};
use mcap::sans_io::{
    LinearReadEvent, LinearReader, LinearReaderOptions, SummaryReadEvent, SummaryReader,
    SummaryReaderOptions,
};
use msr_shared::Scenario;
use msr_shared::wire::{Command, ControllerTelemetry, LinkPassage, PlantTruth, SensorFrame};
use std::collections::{BTreeMap, HashMap};
use std::path::{Path, PathBuf};

/// Largest record the reader accepts (a corrupt length must not allocate without bound).
pub const RECORD_LIMIT: usize = 256 << 20;
/// Bytes handed to the MCAP reader at a time.
pub const FEED: usize = 1 << 20;
/// Size of a message record's header: channel id, sequence, log time, publish time.
const MESSAGE_HEADER_LEN: usize = 2 + 4 + 8 + 8;

/// What a channel carries.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
enum Kind {
    Sensor,
    Command,
    Controller,
    Plant,
    Events,
    Link,
    /// A topic this bench does not know: skipped.
    Other,
}

/// What [`stream_run`] hands the records of a run file to, in file order.
pub trait RunSink {
    /// A metadata record.
    fn metadata(
        &mut self,
        name: String,
        entries: BTreeMap<String, String>,
    ) -> Result<(), McapReadError>;
    /// A message of one of the five topics (messages of other topics are skipped).
    fn message(&mut self, m: Message<'_>) -> Result<(), McapReadError>;
}

impl RunSink for RunData {
    fn metadata(
        &mut self,
        name: String,
        entries: BTreeMap<String, String>,
    ) -> Result<(), McapReadError> {
        self.metadata.insert(name, entries);
        Ok(())
    }

    fn message(&mut self, m: Message<'_>) -> Result<(), McapReadError> {
        self.push_message(m);
        Ok(())
    }
}

/// Reads and decodes every message of a finished run file.
///
/// A file without footer (the writer was killed) is reported as
/// [`McapReadError::Truncated`], suggesting `msr-hil recover`.
pub fn read_run(path: &Path) -> Result<RunData, McapReadError> {
    let mut run = RunData::default();
    stream_run(path, &mut run)?;
    run.scenario = scenario_from_metadata(&run.metadata, path)?;
    Ok(run)
}

/// Reads a finished run file and hands every metadata record and message to `sink`, in
/// file order, holding no more than a chunk of it in memory. Checks first that the file
/// is complete (start magic, footer and end magic), as [`read_run`] does.
pub fn stream_run(path: &Path, sink: &mut dyn RunSink) -> Result<(), McapReadError> {
    use std::io::{Read, Seek, SeekFrom};
    let open_err = |source| McapReadError::Open {
        path: path.to_path_buf(),
        source,
    };
    let mut file = std::fs::File::open(path).map_err(open_err)?;
    check_file_complete(&mut file, path)?;
    file.seek(SeekFrom::Start(0)).map_err(open_err)?;
    walk(
        &mut |buf: &mut [u8]| {
            let mut got = 0;
            // Fill the piece (a short read is not the end of the file).
            while got < buf.len() {
                match file.read(&mut buf[got..]) {
                    Ok(0) => break,
                    Ok(n) => got += n,
                    Err(e) if e.kind() == std::io::ErrorKind::Interrupted => {}
                    Err(e) => return Err(open_err(e)),
                }
            }
            Ok(got)
        },
        path,
        sink,
    )
}

/// Feeds the MCAP reader from `read` (which fills the buffer it is given, short only at
/// the end) and hands the records to `sink`.
fn walk(
    read: &mut dyn FnMut(&mut [u8]) -> Result<usize, McapReadError>,
    path: &Path,
    sink: &mut dyn RunSink,
) -> Result<(), McapReadError> {
    let mut dec = RunDecoder::new(path, sink);
    let mut reader = LinearReader::new_with_options(
        LinearReaderOptions::default()
            .with_validate_chunk_crcs(true)
            .with_record_length_limit(RECORD_LIMIT),
    );
    while let Some(event) = reader.next_event() {
        match event.map_err(|source| dec.corrupt(source))? {
            LinearReadEvent::ReadRequest(need) => {
                let n = read(reader.insert(need.max(FEED)))?;
                reader.notify_read(n);
            }
            LinearReadEvent::Record { opcode, data } => dec.record(opcode, data)?,
        }
    }
    Ok(())
}

/// Checks the start magic and that the file ends with a footer and the end magic, reading
/// only those.
fn check_file_complete(file: &mut std::fs::File, path: &Path) -> Result<(), McapReadError> {
    use std::io::{Read, Seek, SeekFrom};
    let open_err = |source| McapReadError::Open {
        path: path.to_path_buf(),
        source,
    };
    let len = file.metadata().map_err(open_err)?.len();
    // The first magic and the last footer-and-magic are all `check_complete` looks at.
    const FOOTER_AND_MAGIC: u64 = 1 + 8 + 8 + 8 + 4 + 8;
    let mut ends = vec![0u8; (len.min(8)) as usize];
    file.read_exact(&mut ends).map_err(open_err)?;
    if len >= 8 + FOOTER_AND_MAGIC {
        let mut tail = vec![0u8; FOOTER_AND_MAGIC as usize];
        file.seek(SeekFrom::Start(len - FOOTER_AND_MAGIC))
            .map_err(open_err)?;
        file.read_exact(&mut tail).map_err(open_err)?;
        ends.extend_from_slice(&tail);
    }
    check_complete(&ends, path)
}

/// Checks a finished run file against what the recorder wrote, without decoding it: the
/// file is complete (magic, footer), its summary section parses, and its statistics count
/// exactly `expected` messages on each topic of [`crate::recording::run_data::topics`] (keyed by topic
/// name). Far cheaper than [`read_run`]; the bench uses it when it already holds the run
/// in memory.
pub fn verify_counts(
    path: &Path,
    expected: &BTreeMap<&'static str, u64>,
) -> Result<(), McapReadError> {
    use std::io::{Read, Seek};
    let open_err = |source| McapReadError::Open {
        path: path.to_path_buf(),
        source,
    };
    let mismatch = |detail: String| McapReadError::Mismatch {
        path: path.to_path_buf(),
        detail,
    };
    let mut file = std::fs::File::open(path).map_err(open_err)?;
    let len = file.metadata().map_err(open_err)?.len();
    check_file_complete(&mut file, path)?;
    // The summary section, read where the footer points, by mcap's own summary reader.
    let mut reader =
        SummaryReader::new_with_options(SummaryReaderOptions::default().with_file_size(len));
    let corrupt = |source| McapReadError::Corrupt {
        path: path.to_path_buf(),
        source,
    };
    while let Some(event) = reader.next_event() {
        match event.map_err(corrupt)? {
            SummaryReadEvent::ReadRequest(n) => {
                let got = file.read(reader.insert(n)).map_err(open_err)?;
                reader.notify_read(got);
            }
            SummaryReadEvent::SeekRequest(to) => {
                let pos = file.seek(to).map_err(open_err)?;
                reader.notify_seeked(pos);
            }
        }
    }
    let summary = reader
        .finish()
        .ok_or_else(|| mismatch("it has no summary section".into()))?;
    let stats = summary
        .stats
        .ok_or_else(|| mismatch("it has no statistics record".into()))?;
    for (&topic, &want) in expected {
        let got: u64 = summary
            .channels
            .iter()
            .filter(|(_, ch)| ch.topic == topic)
            .map(|(id, _)| stats.channel_message_counts.get(id).copied().unwrap_or(0))
            .sum();
        if got != want {
            return Err(mismatch(format!(
                "{topic} has {got} messages, the recorder wrote {want}"
            )));
        }
    }
    Ok(())
}

/// Decodes a whole run file held in memory; `path` names it in errors.
pub fn decode_run(data: &[u8], path: &Path) -> Result<RunData, McapReadError> {
    check_complete(data, path)?;
    let mut run = RunData::default();
    let mut pos = 0usize;
    walk(
        &mut |buf: &mut [u8]| {
            let n = buf.len().min(data.len() - pos);
            buf[..n].copy_from_slice(&data[pos..pos + n]);
            pos += n;
            Ok(n)
        },
        path,
        &mut run,
    )?;
    run.scenario = scenario_from_metadata(&run.metadata, path)?;
    Ok(run)
}

/// Checks the start magic and that the file ends with a footer and the end magic.
fn check_complete(data: &[u8], path: &Path) -> Result<(), McapReadError> {
    if !data.starts_with(mcap::MAGIC) {
        return Err(McapReadError::NotMcap {
            path: path.to_path_buf(),
        });
    }
    let truncated = |detail: &str| McapReadError::Truncated {
        path: path.to_path_buf(),
        detail: detail.to_string(),
    };
    if !data.ends_with(mcap::MAGIC) || data.len() < 2 * mcap::MAGIC.len() {
        return Err(truncated("no end magic"));
    }
    mcap::read::footer(data).map_err(|_| truncated("no footer before the end magic"))?;
    Ok(())
}

struct RunDecoder<'s> {
    path: PathBuf,
    sink: &'s mut dyn RunSink,
    /// Messages decoded per kind (sensor, command, controller, plant), for errors.
    counts: [usize; 4],
    /// Link passages decoded, for errors.
    link_count: usize,
    /// Schema id → (name, encoding).
    schemas: HashMap<u16, (String, String)>,
    channels: HashMap<u16, Kind>,
}

fn expected(kind: Kind) -> Option<(&'static str, &'static str, &'static str)> {
    // (topic, schema name, message encoding)
    match kind {
        Kind::Sensor => Some((SensorFrame::TOPIC, SensorFrame::SCHEMA_NAME, CDR)),
        Kind::Command => Some((Command::TOPIC, Command::SCHEMA_NAME, CDR)),
        Kind::Controller => Some((
            ControllerTelemetry::TOPIC,
            ControllerTelemetry::SCHEMA_NAME,
            CDR,
        )),
        Kind::Plant => Some((PlantTruth::TOPIC, PlantTruth::SCHEMA_NAME, CDR)),
        Kind::Events => Some((topics::EVENTS, EVENT_SCHEMA_NAME, JSON)),
        Kind::Link => Some((LinkPassage::TOPIC, LinkPassage::SCHEMA_NAME, CDR)),
        Kind::Other => None,
    }
}

impl<'s> RunDecoder<'s> {
    fn new(path: &Path, sink: &'s mut dyn RunSink) -> Self {
        Self {
            path: path.to_path_buf(),
            sink,
            counts: [0; 4],
            link_count: 0,
            schemas: HashMap::new(),
            channels: HashMap::new(),
        }
    }

    fn corrupt(&self, source: mcap::McapError) -> McapReadError {
        McapReadError::Corrupt {
            path: self.path.clone(),
            source,
        }
    }

    fn record(&mut self, opcode: u8, body: &[u8]) -> Result<(), McapReadError> {
        match opcode {
            op::MESSAGE => self.message(body),
            op::SCHEMA | op::CHANNEL | op::METADATA => {
                match mcap::parse_record(opcode, body).map_err(|e| self.corrupt(e))? {
                    Record::Schema { header, .. } => {
                        self.schemas
                            .insert(header.id, (header.name, header.encoding));
                    }
                    Record::Channel(ch) => self.channel(ch)?,
                    Record::Metadata(m) => self.sink.metadata(m.name, m.metadata)?,
                    _ => {}
                }
                Ok(())
            }
            _ => Ok(()),
        }
    }

    fn channel(&mut self, ch: mcap::records::Channel) -> Result<(), McapReadError> {
        let kind = match ch.topic.as_str() {
            topics::SENSOR => Kind::Sensor,
            topics::COMMAND => Kind::Command,
            topics::CONTROLLER => Kind::Controller,
            topics::PLANT => Kind::Plant,
            topics::EVENTS => Kind::Events,
            topics::LINK => Kind::Link,
            _ => Kind::Other,
        };
        if let Some((_, schema, encoding)) = expected(kind) {
            let (found, found_enc) = self.schemas.get(&ch.schema_id).cloned().unwrap_or_default();
            let ok = if kind == Kind::Events {
                ch.message_encoding == JSON
            } else {
                ch.message_encoding == encoding && found == schema && found_enc == ROS2MSG
            };
            if !ok {
                let schema_enc = if kind == Kind::Events { "any" } else { ROS2MSG };
                return Err(McapReadError::WrongSchema {
                    path: self.path.clone(),
                    found: format!(
                        "schema {found:?} ({}) with {} messages",
                        if found_enc.is_empty() {
                            "none"
                        } else {
                            &found_enc
                        },
                        ch.message_encoding
                    ),
                    expected: format!("schema {schema:?} ({schema_enc}) with {encoding} messages"),
                    topic: ch.topic,
                });
            }
        }
        self.channels.insert(ch.id, kind);
        Ok(())
    }

    fn message(&mut self, body: &[u8]) -> Result<(), McapReadError> {
        if body.len() < MESSAGE_HEADER_LEN {
            return Err(self.corrupt(mcap::McapError::UnexpectedEoc));
        }
        let channel_id = u16::from_le_bytes([body[0], body[1]]);
        let payload = &body[MESSAGE_HEADER_LEN..];
        let Some(&kind) = self.channels.get(&channel_id) else {
            let seq = u32::from_le_bytes([body[2], body[3], body[4], body[5]]);
            return Err(self.corrupt(mcap::McapError::UnknownChannel(seq, channel_id)));
        };
        fn decode<T: RecordedMessage>(
            payload: &[u8],
            path: &Path,
            index: &mut usize,
        ) -> Result<T, McapReadError> {
            let m = T::decode(payload).map_err(|source| McapReadError::Decode {
                path: path.to_path_buf(),
                topic: T::TOPIC,
                index: *index,
                source,
            })?;
            *index += 1;
            Ok(m)
        }
        let (path, c) = (&self.path, &mut self.counts);
        match kind {
            Kind::Sensor => {
                let m: SensorFrame = decode(payload, path, &mut c[0])?;
                self.sink.message(Message::Sensor(&m))
            }
            Kind::Command => {
                let m: Command = decode(payload, path, &mut c[1])?;
                self.sink.message(Message::Command(&m))
            }
            Kind::Controller => {
                let m: ControllerTelemetry = decode(payload, path, &mut c[2])?;
                self.sink.message(Message::Controller(&m))
            }
            Kind::Plant => {
                let m: PlantTruth = decode(payload, path, &mut c[3])?;
                self.sink.message(Message::Plant(&m))
            }
            Kind::Events => self.sink.message(Message::Event(&parse_event(payload))),
            Kind::Link => {
                let m: LinkPassage = decode(payload, path, &mut self.link_count)?;
                self.sink.message(Message::Link(&m))
            }
            Kind::Other => Ok(()),
        }
    }
}

/// The scenario recorded in metadata record [`SCENARIO_METADATA`] of the file at `path`
/// (`None` if the record is absent).
pub fn scenario_from_metadata(
    metadata: &BTreeMap<String, BTreeMap<String, String>>,
    path: &Path,
) -> Result<Option<Scenario>, McapReadError> {
    let Some(text) = metadata
        .get(SCENARIO_METADATA)
        .and_then(|m| m.get(SCENARIO_TOML_KEY))
    else {
        return Ok(None);
    };
    let origin = format!("{} (metadata {SCENARIO_METADATA:?})", path.display());
    Scenario::from_toml_str(text, &origin)
        .map(Some)
        .map_err(|source| McapReadError::Scenario {
            path: path.to_path_buf(),
            source,
        })
}

/// An event payload as JSON; a payload that is not JSON (e.g. truncated to fit an event
/// record) is kept as a JSON string holding its text.
pub fn parse_event(payload: &[u8]) -> serde_json::Value {
    serde_json::from_slice(payload)
        .unwrap_or_else(|_| serde_json::Value::String(String::from_utf8_lossy(payload).into()))
}
