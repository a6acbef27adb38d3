//! [`recover`]: turns the file a killed writer left (no summary, no footer, maybe a torn
//! last chunk) into a valid MCAP with every schema, channel, metadata record and message
//! that survived.
//!
//! The input is walked record by record. A complete chunk is decompressed and its CRC
//! checked before any of its records is kept; a complete chunk that fails is skipped and
//! counted. The torn last chunk (the MCAP writer streams a chunk to the file behind a
//! placeholder header, so a kill leaves a prefix of its compressed data) is decompressed
//! as far as its data goes, and the complete records in that prefix are kept too: they are
//! reported separately, since no CRC covers them. Works on any MCAP file, not only runs.

use super::reader::RECORD_LIMIT;
use super::writer::WriterOptions;
use super::{McapWriteError, RecoverError};
use mcap::records::{Record, op};
use mcap::sans_io::{LinearReadEvent, LinearReader, LinearReaderOptions};
use std::collections::{BTreeMap, HashMap};
use std::fmt;
use std::fs::File;
use std::io::BufWriter;
use std::path::{Path, PathBuf};

/// What [`recover`] salvaged.
#[derive(Debug, Clone, Default, PartialEq, Eq)]
pub struct RecoverReport {
    /// Messages recovered per topic.
    pub messages: BTreeMap<String, u64>,
    /// Complete chunks recovered (CRC checked).
    pub chunks: u64,
    /// Complete chunks skipped because their CRC or decompression failed.
    pub damaged_chunks: u64,
    /// Messages the damaged chunks held, when the input says for every one of them (the
    /// message index records written after each chunk, or the chunk indexes of the
    /// summary section); `None` when at least one damaged chunk's count is unknown.
    pub damaged_chunk_messages: Option<u64>,
    /// Messages the input's own statistics record counts (a complete input only).
    pub expected_messages: Option<u64>,
    /// Messages salvaged from the torn last chunk (included in [`Self::messages`]).
    pub partial_chunk_messages: u64,
    /// Metadata records recovered.
    pub metadata: u64,
    /// Messages dropped because their channel was never seen.
    pub orphan_messages: u64,
    /// Records skipped because they did not parse or conflicted with an earlier one.
    pub skipped_records: u64,
    /// The input already had its data end record (it was complete).
    pub was_complete: bool,
    /// The input ended inside a record: the rest of that record is lost.
    pub tail_lost: bool,
    /// Bytes of the torn last record present in the input (what could be decompressed
    /// of them is salvaged; the rest, and everything the writer had not yet written, is
    /// lost).
    pub torn_bytes: u64,
    /// Size of the input, bytes.
    pub input_bytes: u64,
}

impl RecoverReport {
    /// All messages recovered.
    pub fn total_messages(&self) -> u64 {
        self.messages.values().sum()
    }

    /// Messages of the records present that could not be recovered (damaged chunks,
    /// messages without their channel), when that is known: from the input's statistics
    /// if it is complete, else from the damaged chunks' message counts. What a killed
    /// writer never wrote (the torn tail's rest) is not counted: nothing says how much.
    pub fn lost_messages(&self) -> Option<u64> {
        match self.expected_messages {
            Some(n) => Some(n.saturating_sub(self.total_messages())),
            None => self
                .damaged_chunk_messages
                .map(|n| n + self.orphan_messages),
        }
    }

    /// Of [`Self::lost_messages`], those in the damaged chunks.
    fn lost_in_damaged_chunks(&self) -> Option<u64> {
        match self.expected_messages {
            Some(_) => self
                .lost_messages()
                .map(|n| n.saturating_sub(self.orphan_messages)),
            None => self.damaged_chunk_messages,
        }
    }
}

impl fmt::Display for RecoverReport {
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        writeln!(
            f,
            "recovered {} messages from {} complete chunks ({} metadata records)",
            self.total_messages(),
            self.chunks,
            self.metadata
        )?;
        for (topic, n) in &self.messages {
            writeln!(f, "  {topic:<24} {n}")?;
        }
        let intact = self.damaged_chunks == 0
            && self.orphan_messages + self.skipped_records == 0
            && self.lost_messages().unwrap_or(0) == 0;
        if self.was_complete && intact {
            writeln!(f, "the input was complete: nothing was lost")?;
        } else if self.was_complete {
            writeln!(
                f,
                "the input was complete (summary and footer), but damaged:"
            )?;
        } else if self.tail_lost {
            writeln!(
                f,
                "the input ends inside a record ({} bytes of it present): {} messages salvaged \
                 from it (no CRC covers them), the rest of the tail is lost",
                self.torn_bytes, self.partial_chunk_messages
            )?;
        } else {
            writeln!(
                f,
                "the input ends after a complete record (no summary or footer): its last \
                 record is whole"
            )?;
        }
        if self.damaged_chunks > 0 {
            let chunks = plural(self.damaged_chunks, "damaged chunk");
            match self.lost_in_damaged_chunks() {
                Some(n) => writeln!(
                    f,
                    "{n} messages lost in {chunks} (CRC or decompression failed), skipped"
                )?,
                None => writeln!(
                    f,
                    "an unknown number of messages lost in {chunks} (CRC or decompression \
                     failed; no index counts their messages), skipped"
                )?,
            }
        }
        if self.damaged_chunks == 0
            && let Some(n) = self.lost_messages()
            && n > self.orphan_messages
        {
            writeln!(
                f,
                "{} messages its statistics count are not in its chunks",
                n - self.orphan_messages
            )?;
        }
        if self.orphan_messages + self.skipped_records > 0 {
            writeln!(
                f,
                "{} messages without channel and {} bad records skipped",
                self.orphan_messages, self.skipped_records
            )?;
        }
        writeln!(f, "lost: {}", self.lost_text())
    }
}

impl RecoverReport {
    /// How many messages were lost, in words: a count where the input says, "an unknown
    /// number" where it cannot (what a killed writer had not yet written is never
    /// counted: nothing in the file records it).
    pub fn lost_text(&self) -> String {
        let never_written = "an unknown number the writer had not yet written when it \
                             stopped (nothing in the file counts them)";
        match (self.was_complete, self.lost_messages()) {
            (true, Some(0)) if self.skipped_records == 0 => "none".into(),
            (true, Some(n)) => plural(n, "message"),
            (true, None) => "an unknown number of messages (no index counts those of the \
                             damaged chunks)"
                .into(),
            (false, Some(0)) => format!("{never_written}; none of the records present"),
            (false, Some(n)) => format!(
                "{} of the records present, and {never_written}",
                plural(n, "message")
            ),
            (false, None) => format!(
                "an unknown number of messages of the damaged records present, and \
                 {never_written}"
            ),
        }
    }
}

/// What to do with a recovered file `fixed`: its report.
pub fn next_step(fixed: &Path) -> String {
    format!(
        "next: `msr-hil report {}` writes its summary, report and figures",
        fixed.display()
    )
}

const OPCODE_LEN: usize = 9;

/// Salvages `broken` into a new, valid MCAP file `fixed`.
pub fn recover(broken: &Path, fixed: &Path) -> Result<RecoverReport, RecoverError> {
    if let (Ok(a), Ok(b)) = (broken.canonicalize(), fixed.canonicalize())
        && a == b
    {
        return Err(RecoverError::SameFile {
            path: fixed.to_path_buf(),
        });
    }
    let data = std::fs::read(broken).map_err(|source| RecoverError::Open {
        path: broken.to_path_buf(),
        source,
    })?;
    if !data.starts_with(mcap::MAGIC) {
        return Err(RecoverError::NotMcap {
            path: broken.to_path_buf(),
        });
    }
    let profile = header_profile(&data).unwrap_or_default();
    let mut out = Salvage::create(fixed, &profile)?;
    out.report.input_bytes = data.len() as u64;
    let mut pos = mcap::MAGIC.len();
    let mut damaged: Vec<DamagedChunk> = Vec::new();
    // The damaged chunk whose message index records are being read.
    let mut counting: Option<usize> = None;
    while pos < data.len() {
        let rest = &data[pos..];
        let Some((&opcode, len)) = rest.split_first().filter(|_| rest.len() >= OPCODE_LEN) else {
            out.report.tail_lost = true;
            break;
        };
        let len = u64::from_le_bytes(len[..8].try_into().unwrap_or([0xff; 8]));
        let available = (rest.len() - OPCODE_LEN) as u64;
        if len > available {
            out.report.tail_lost = true;
            if opcode == op::CHUNK {
                out.torn_chunk(&rest[OPCODE_LEN..])?;
            }
            break;
        }
        let end = OPCODE_LEN + len as usize;
        let body = &rest[OPCODE_LEN..end];
        if opcode != op::MESSAGE_INDEX {
            // Message index records follow their chunk: any other record ends that run.
            counting = None;
        }
        match opcode {
            // A damaged chunk (not kept): its message indexes, next, may count its messages.
            op::CHUNK if !out.chunk(&rest[..end])? => {
                damaged.push(DamagedChunk {
                    offset: pos as u64,
                    indexed: None,
                });
                counting = Some(damaged.len() - 1);
            }
            op::CHUNK => {}
            op::MESSAGE_INDEX => {
                if let Some(i) = counting
                    && let Ok(Record::MessageIndex(m)) = mcap::parse_record(opcode, body)
                {
                    *damaged[i].indexed.get_or_insert(0) += m.records.len() as u64;
                }
            }
            op::DATA_END | op::FOOTER => {
                out.report.was_complete = true;
                pos += end;
                break;
            }
            op::SCHEMA | op::CHANNEL | op::MESSAGE | op::METADATA => {
                match mcap::parse_record(opcode, body) {
                    Ok(r) => out.commit(r.into_owned(), false)?,
                    Err(_) => out.report.skipped_records += 1,
                }
            }
            // Header (already read), indexes, statistics: rebuilt by the writer.
            _ => {}
        }
        pos += end;
    }
    if out.report.tail_lost {
        out.report.torn_bytes = (data.len() - pos.min(data.len())) as u64;
    }
    // A complete input has its summary section: its statistics count every message, and
    // its chunk indexes say which damaged chunks had no message at all.
    let summary = if out.report.was_complete {
        mcap::Summary::read(&data).ok().flatten()
    } else {
        None
    };
    if let Some(s) = &summary {
        out.report.expected_messages = s.stats.as_ref().map(|st| st.message_count);
        for d in damaged.iter_mut().filter(|d| d.indexed.is_none()) {
            if s.chunk_indexes
                .iter()
                .any(|ci| ci.chunk_start_offset == d.offset && ci.message_index_offsets.is_empty())
            {
                d.indexed = Some(0);
            }
        }
    }
    out.report.damaged_chunk_messages = damaged.iter().map(|d| d.indexed).sum();
    let report = out.finish()?;
    if report.total_messages() == 0 {
        // An empty output would only look like a rescue.
        let _ = std::fs::remove_file(fixed);
        return Err(RecoverError::NoMessages {
            path: broken.to_path_buf(),
            detail: no_message_detail(&report),
        });
    }
    Ok(report)
}

/// A damaged chunk: where it starts and the messages its message index records count.
struct DamagedChunk {
    offset: u64,
    indexed: Option<u64>,
}

/// "1 damaged chunk", "2 damaged chunks".
fn plural(n: u64, what: &str) -> String {
    if n == 1 {
        format!("1 {what}")
    } else {
        format!("{n} {what}s")
    }
}

/// What an input without a recoverable message held, for the error.
fn no_message_detail(r: &RecoverReport) -> String {
    let mut parts = vec![format!("{} bytes", r.input_bytes)];
    if r.chunks > 0 {
        parts.push(format!(
            "{} without messages",
            plural(r.chunks, "complete chunk")
        ));
    }
    if r.damaged_chunks > 0 {
        parts.push(plural(r.damaged_chunks, "damaged chunk"));
    }
    if r.metadata > 0 {
        parts.push(plural(r.metadata, "metadata record"));
    }
    if r.orphan_messages > 0 {
        parts.push(format!("{} messages without channel", r.orphan_messages));
    }
    if r.tail_lost {
        parts.push(format!("a torn last record of {} bytes", r.torn_bytes));
    }
    parts.join(", ")
}

fn header_profile(data: &[u8]) -> Option<String> {
    let rest = data.get(mcap::MAGIC.len()..)?;
    if *rest.first()? != op::HEADER {
        return None;
    }
    let len = u64::from_le_bytes(rest.get(1..OPCODE_LEN)?.try_into().ok()?) as usize;
    match mcap::parse_record(
        op::HEADER,
        rest.get(OPCODE_LEN..OPCODE_LEN.checked_add(len)?)?,
    ) {
        Ok(Record::Header(h)) => Some(h.profile),
        _ => None,
    }
}

/// Reads the records of one chunk record (`bytes` = opcode, length and body). Returns the
/// records read before the first error, and that error.
fn chunk_records(bytes: &[u8]) -> (Vec<Record<'static>>, Option<mcap::McapError>) {
    let mut reader = LinearReader::new_with_options(
        LinearReaderOptions::default()
            .with_skip_start_magic(true)
            .with_skip_end_magic(true)
            .with_validate_chunk_crcs(true)
            .with_record_length_limit(RECORD_LIMIT),
    );
    let mut records = Vec::new();
    let mut fed = false;
    while let Some(event) = reader.next_event() {
        match event {
            Err(e) => return (records, Some(e)),
            Ok(LinearReadEvent::ReadRequest(_)) => {
                let n = if fed { 0 } else { bytes.len() };
                reader.insert(n).copy_from_slice(&bytes[..n]);
                reader.notify_read(n);
                fed = true;
            }
            Ok(LinearReadEvent::Record { opcode, data }) => {
                match mcap::parse_record(opcode, data) {
                    Ok(r) => records.push(r.into_owned()),
                    Err(e) => return (records, Some(e)),
                }
            }
        }
    }
    (records, None)
}

struct Salvage {
    path: PathBuf,
    writer: mcap::Writer<BufWriter<File>>,
    /// Input schema ids known to the output.
    schemas: HashMap<u16, ()>,
    /// Input channel id → topic, for the channels written to the output.
    channels: HashMap<u16, String>,
    report: RecoverReport,
}

impl Salvage {
    fn create(path: &Path, profile: &str) -> Result<Self, McapWriteError> {
        let file = File::create(path).map_err(|source| McapWriteError::Create {
            path: path.to_path_buf(),
            source,
        })?;
        let o = WriterOptions::default();
        let writer = mcap::WriteOptions::new()
            .compression(Some(mcap::Compression::Zstd))
            .compression_level(o.zstd_level)
            .compression_threads(0)
            .chunk_size(Some(o.chunk_bytes))
            .profile(profile)
            .library(format!(
                "msr-hil/{} recover {}",
                env!("CARGO_PKG_VERSION"),
                mcap::LIBRARY_IDENTIFIER
            ))
            .create(BufWriter::with_capacity(256 << 10, file))
            .map_err(|source| McapWriteError::Write {
                path: path.to_path_buf(),
                cause: source,
            })?;
        Ok(Self {
            path: path.to_path_buf(),
            writer,
            schemas: HashMap::new(),
            channels: HashMap::new(),
            report: RecoverReport::default(),
        })
    }

    fn write_err(&self, source: mcap::McapError) -> RecoverError {
        RecoverError::Write(McapWriteError::Write {
            path: self.path.clone(),
            cause: source,
        })
    }

    /// A complete chunk record: kept only if it decompresses and its CRC matches.
    /// Returns whether it was kept (false: damaged, skipped and counted).
    fn chunk(&mut self, bytes: &[u8]) -> Result<bool, RecoverError> {
        let (records, err) = chunk_records(bytes);
        if err.is_some() {
            self.report.damaged_chunks += 1;
            return Ok(false);
        }
        self.report.chunks += 1;
        for r in records {
            self.commit(r, false)?;
        }
        Ok(true)
    }

    /// The torn last chunk: `body` is what remains of the record after opcode and length.
    /// Rebuilds a chunk record around the compressed bytes present (no CRC, open-ended
    /// uncompressed size) and keeps every record that decompresses completely.
    fn torn_chunk(&mut self, body: &[u8]) -> Result<(), RecoverError> {
        const FIXED: usize = 8 + 8 + 8 + 4 + 4;
        let Some(head) = body.get(..FIXED) else {
            return Ok(());
        };
        let comp_len = u32::from_le_bytes([head[28], head[29], head[30], head[31]]) as usize;
        let Some(compression) = body.get(FIXED..FIXED + comp_len) else {
            return Ok(());
        };
        let header_len = FIXED + comp_len + 8;
        let Some(size) = body.get(FIXED + comp_len..header_len) else {
            return Ok(());
        };
        let compressed_size = u64::from_le_bytes(size.try_into().unwrap_or([0xff; 8]));
        let present = &body[header_len..];
        let n = present
            .len()
            .min(usize::try_from(compressed_size).unwrap_or(usize::MAX));
        let mut rec = Vec::with_capacity(OPCODE_LEN + header_len + n);
        rec.push(op::CHUNK);
        rec.extend_from_slice(&((header_len + n) as u64).to_le_bytes());
        rec.extend_from_slice(&head[..16]); // message start and end time
        rec.extend_from_slice(&(u64::MAX >> 1).to_le_bytes()); // uncompressed size: open
        rec.extend_from_slice(&0u32.to_le_bytes()); // no CRC
        rec.extend_from_slice(&(comp_len as u32).to_le_bytes());
        rec.extend_from_slice(compression);
        rec.extend_from_slice(&(n as u64).to_le_bytes());
        rec.extend_from_slice(&present[..n]);
        let (records, _) = chunk_records(&rec);
        for r in records {
            self.commit(r, true)?;
        }
        Ok(())
    }

    fn commit(&mut self, record: Record<'static>, torn: bool) -> Result<(), RecoverError> {
        match record {
            Record::Schema { header, data } => {
                match self.writer.add_schema_with_id(
                    header.id,
                    &header.name,
                    &header.encoding,
                    &data,
                ) {
                    Ok(_) => {
                        self.schemas.insert(header.id, ());
                    }
                    Err(
                        mcap::McapError::ConflictingSchemas(_) | mcap::McapError::InvalidSchemaId,
                    ) => self.report.skipped_records += 1,
                    Err(e) => return Err(self.write_err(e)),
                }
            }
            Record::Channel(ch) => {
                let schema_id = if self.schemas.contains_key(&ch.schema_id) {
                    ch.schema_id
                } else {
                    0
                };
                match self.writer.add_channel_with_id(
                    ch.id,
                    schema_id,
                    &ch.topic,
                    &ch.message_encoding,
                    &ch.metadata,
                ) {
                    Ok(_) => {
                        self.channels.insert(ch.id, ch.topic);
                    }
                    Err(mcap::McapError::ConflictingChannels(_)) => {
                        self.report.skipped_records += 1
                    }
                    Err(e) => return Err(self.write_err(e)),
                }
            }
            Record::Message { header, data } => {
                let Some(topic) = self.channels.get(&header.channel_id) else {
                    self.report.orphan_messages += 1;
                    return Ok(());
                };
                *self.report.messages.entry(topic.clone()).or_insert(0) += 1;
                if torn {
                    self.report.partial_chunk_messages += 1;
                }
                self.writer
                    .write_to_known_channel(&header, &data)
                    .map_err(|e| self.write_err(e))?;
            }
            Record::Metadata(m) => {
                self.writer
                    .write_metadata(&m)
                    .map_err(|e| self.write_err(e))?;
                self.report.metadata += 1;
            }
            _ => {}
        }
        Ok(())
    }

    fn finish(mut self) -> Result<RecoverReport, RecoverError> {
        self.writer.finish().map_err(|e| self.write_err(e))?;
        let path = self.path.clone();
        let io = |e: std::io::Error| {
            RecoverError::Write(McapWriteError::Write {
                path: path.clone(),
                cause: mcap::McapError::Io(e),
            })
        };
        let file = self
            .writer
            .into_inner()
            .into_inner()
            .map_err(|e| io(e.into_error()))?;
        file.sync_all().map_err(io)?;
        Ok(self.report)
    }
}
