//! Reading what a recording holds, finished or cut short by a crash, and turning a cut-short
//! one into a finished file.
//!
//! A recording that was not finished (the process was killed, the disk filled up) has no
//! summary and no footer, so index-based readers refuse it. Its data section is still a
//! sequence of complete records, possibly followed by the head of one more: MCAP records are
//! framed as opcode (1 byte), length (u64 little-endian), body. [`scan_recording`] walks that
//! framing from the start, reads every record whose bytes are all there, decompresses each
//! chunk and checks its CRC, and stops at the first record that is cut short or damaged. A
//! chunk's messages are handed out only once the whole chunk has read cleanly, so what comes
//! out is exactly the messages of the complete chunks, in file order.

use std::borrow::Cow;
use std::collections::BTreeMap;
use std::fmt;
use std::io::Write;
use std::path::{Path, PathBuf};
use std::sync::Arc;

use firmware_sim::SimTime;
use mcap::read::{ChannelAccumulator, ChunkReader};
use mcap::records::{Header, Metadata, Record};
use mcap::write::NoSeek;

use super::RecordError;
use super::output::{commit, create_partial, prepare_output};

/// Opcode and length in front of every record's body.
const RECORD_PREFIX: usize = 9;

/// Name of the Metadata record [`recover_recording`] appends with what it recovered.
pub const RECOVERY_METADATA: &str = "hilbench_recovery";

/// One complete chunk found by [`scan_recording`].
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub struct ChunkSpan {
    /// Byte offset of the Chunk record in the file.
    pub offset: u64,
    /// Length of the whole record (opcode and length prefix included), bytes.
    pub length: u64,
    /// Earliest log time of its messages (from the chunk header).
    pub message_start_time: SimTime,
    /// Latest log time of its messages (from the chunk header).
    pub message_end_time: SimTime,
    /// Messages in it (0 for the chunk of schemas and channels a hilbench recording
    /// starts with).
    pub messages: u64,
    /// Uncompressed size of its records (from the chunk header), bytes.
    pub uncompressed_size: u64,
}

/// How the file ends, after the last record [`scan_recording`] could read.
#[derive(Debug, Clone, PartialEq, Eq)]
#[non_exhaustive]
pub enum RecordingTail {
    /// Data end, summary, footer and closing magic are there: the file was finished.
    Finished,
    /// The data section is complete up to a Data End record, but the summary or footer after
    /// it is not (the writer was stopped while finishing). Every message was read.
    SummaryIncomplete,
    /// The file ends exactly after a complete record, without Data End (the writer was
    /// stopped between two records).
    BetweenRecords,
    /// The record at `offset` is cut short: its opcode and declared body length, and the body
    /// bytes present. A chunk that was being written when the process died looks like this.
    Truncated {
        /// Byte offset of the record.
        offset: u64,
        /// Its opcode (`None` when even the opcode/length prefix is incomplete).
        opcode: Option<u8>,
        /// Declared body length (`None` with an incomplete prefix).
        declared: Option<u64>,
        /// Body bytes present.
        available: u64,
    },
    /// The record at `offset` is all there but cannot be read (bad chunk CRC, undecodable
    /// compression, malformed record); nothing after it was read.
    Damaged {
        /// Byte offset of the record.
        offset: u64,
        /// What was wrong.
        reason: String,
    },
}

impl fmt::Display for RecordingTail {
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        match self {
            RecordingTail::Finished => f.write_str("finished"),
            RecordingTail::SummaryIncomplete => f.write_str("data complete, summary incomplete"),
            RecordingTail::BetweenRecords => f.write_str("ends between records, not finished"),
            RecordingTail::Truncated {
                offset,
                opcode,
                declared,
                available,
            } => match (opcode, declared) {
                (Some(op), Some(len)) => write!(
                    f,
                    "record 0x{op:02x} at byte {offset} cut short ({available} of {len} bytes)"
                ),
                _ => write!(f, "record prefix at byte {offset} cut short"),
            },
            RecordingTail::Damaged { offset, reason } => {
                write!(f, "damaged record at byte {offset}: {reason}")
            }
        }
    }
}

/// What [`scan_recording`] read.
#[derive(Debug, Clone)]
pub struct Recovery {
    /// The Header record (profile, library), when it was read.
    pub header: Option<Header>,
    /// Every channel seen, by id, with its schema.
    pub channels: BTreeMap<u16, Arc<mcap::Channel<'static>>>,
    /// Metadata records in file order (`hilbench` first in a hilbench recording).
    pub metadata: Vec<Metadata>,
    /// The complete chunks, in file order.
    pub chunks: Vec<ChunkSpan>,
    /// Messages read (in complete chunks, and any outside chunks).
    pub messages: u64,
    /// Messages read per topic.
    pub per_topic: BTreeMap<String, u64>,
    /// Latest log time among the messages read.
    pub end_time: Option<SimTime>,
    /// Length of the readable prefix: the end of the last record read, bytes.
    pub readable_bytes: u64,
    /// Length of the input, bytes.
    pub total_bytes: u64,
    /// How the file ends.
    pub tail: RecordingTail,
}

impl Recovery {
    /// True when the file was finished ([`RecordingTail::Finished`]).
    pub fn finished(&self) -> bool {
        self.tail == RecordingTail::Finished
    }

    /// Messages read on `topic`.
    pub fn messages_on(&self, topic: &str) -> u64 {
        self.per_topic.get(topic).copied().unwrap_or(0)
    }
}

impl Recovery {
    /// Nothing read yet of a file of `total_bytes`: just past the magic.
    fn empty(total_bytes: u64) -> Self {
        Recovery {
            header: None,
            channels: BTreeMap::new(),
            metadata: Vec::new(),
            chunks: Vec::new(),
            messages: 0,
            per_topic: BTreeMap::new(),
            end_time: None,
            readable_bytes: mcap::MAGIC.len() as u64,
            total_bytes,
            tail: RecordingTail::BetweenRecords,
        }
    }
}

/// Reads `bytes`, an MCAP recording finished or not, up to its last complete chunk, calling
/// `on_message` for every message read, in file order. Stops at the first record that is cut
/// short or damaged and says so in [`Recovery::tail`]; a damaged chunk gives no messages at
/// all. Chunk CRCs are checked.
///
/// Errors only when `bytes` does not start with the MCAP magic.
pub fn scan_recording(
    bytes: &[u8],
    mut on_message: impl FnMut(&mcap::Message<'static>),
) -> Result<Recovery, RecordError> {
    if bytes.len() < mcap::MAGIC.len() || !bytes.starts_with(mcap::MAGIC) {
        return Err(RecordError::NotMcap {
            path: PathBuf::from("<memory>"),
            reason: "no MCAP magic at the start".to_string(),
        });
    }
    let mut acc = ChannelAccumulator::<'static>::default();
    let mut rec = Recovery::empty(bytes.len() as u64);
    let mut chunk_messages = Vec::new();
    let mut pos = mcap::MAGIC.len();
    loop {
        if pos == bytes.len() {
            rec.tail = RecordingTail::BetweenRecords;
            break;
        }
        let damaged = |reason: String| RecordingTail::Damaged {
            offset: pos as u64,
            reason,
        };
        let (opcode, end) = match next_record(bytes, pos) {
            Ok(next) => next,
            Err(tail) => {
                rec.tail = tail;
                break;
            }
        };
        let body = &bytes[pos + RECORD_PREFIX..end];
        let record = match mcap::parse_record(opcode, body) {
            Ok(r) => r,
            Err(e) => {
                rec.tail = damaged(e.to_string());
                break;
            }
        };
        let outcome = match record {
            Record::Header(h) => {
                rec.header = Some(h);
                Ok(())
            }
            Record::Schema { header, data } => acc
                .add_schema(header, Cow::Owned(data.into_owned()))
                .map_err(|e| e.to_string()),
            Record::Channel(c) => add_channel(&mut acc, &mut rec, c),
            Record::Message { header, data } => message(&acc, header, data).map(|m| {
                count(&mut rec, &m);
                on_message(&m);
            }),
            Record::Chunk { header, data } => {
                let span = ChunkSpan {
                    offset: pos as u64,
                    length: (end - pos) as u64,
                    message_start_time: SimTime::from_nanos(header.message_start_time),
                    message_end_time: SimTime::from_nanos(header.message_end_time),
                    messages: 0,
                    uncompressed_size: header.uncompressed_size,
                };
                chunk_messages.clear();
                read_chunk(&mut acc, &mut rec, header, &data, &mut chunk_messages)
                    .map(|()| {
                        rec.chunks.push(ChunkSpan {
                            messages: chunk_messages.len() as u64,
                            ..span
                        });
                        for m in &chunk_messages {
                            count(&mut rec, m);
                            on_message(m);
                        }
                    })
                    .map_err(|e| format!("chunk: {e}"))
            }
            Record::Metadata(m) => {
                rec.metadata.push(m);
                Ok(())
            }
            Record::DataEnd(_) => {
                rec.readable_bytes = end as u64;
                rec.tail = if mcap::read::footer(bytes).is_ok() {
                    RecordingTail::Finished
                } else {
                    RecordingTail::SummaryIncomplete
                };
                break;
            }
            // Indexes, attachments, unknown records: nothing to recover from them.
            _ => Ok(()),
        };
        if let Err(reason) = outcome {
            rec.tail = damaged(reason);
            break;
        }
        pos = end;
        rec.readable_bytes = end as u64;
    }
    Ok(rec)
}

/// Reads the recording at `from` (finished or not), and writes what [`scan_recording`] finds
/// in it as a finished, indexed MCAP file at `to`: the original header, every channel and
/// schema with its id, the metadata records, every message of every complete chunk, and a
/// Metadata record [`RECOVERY_METADATA`] saying what was recovered (`source`,
/// `source_bytes`, `readable_bytes`, `chunks`, `messages`, `tail`). `to` is checked with
/// [`prepare_output`](super::prepare_output) (it may not be `from`) and written through a
/// partial file as a recording is.
pub fn recover_recording(from: &Path, to: &Path) -> Result<Recovery, RecordError> {
    let bytes = std::fs::read(from).map_err(|source| RecordError::Read {
        path: from.to_path_buf(),
        source,
    })?;
    let scanned = scan_recording(&bytes, |_| {}).map_err(|e| match e {
        RecordError::NotMcap { reason, .. } => RecordError::NotMcap {
            path: from.to_path_buf(),
            reason,
        },
        e => e,
    })?;
    let plan = prepare_output(to, &[from])?;
    let out = create_partial(&plan)?;
    let header = scanned.header.clone().unwrap_or(Header {
        profile: String::new(),
        library: String::new(),
    });
    let mut writer = mcap::WriteOptions::new()
        .profile(header.profile)
        .library(header.library)
        .compression(Some(mcap::Compression::Zstd))
        .compression_level(1)
        .compression_threads(0)
        .disable_seeking(true)
        .create(NoSeek::new(out))
        .map_err(|e| unfinished(&plan, e.into()))?;
    let written = copy_into(&mut writer, &bytes, &scanned, from)
        .and_then(|()| writer.finish().map(drop).map_err(RecordError::from));
    if let Err(e) = written {
        drop(writer.into_inner());
        return Err(unfinished(&plan, e));
    }
    let mut file = writer.into_inner().into_inner();
    file.flush().map_err(|e| unfinished(&plan, e.into()))?;
    commit(&plan, &mut file)?;
    Ok(scanned)
}

/// The second pass of [`recover_recording`]: channels, metadata, messages, the recovery
/// record.
fn copy_into<W: Write>(
    writer: &mut mcap::Writer<NoSeek<W>>,
    bytes: &[u8],
    scanned: &Recovery,
    from: &Path,
) -> Result<(), RecordError> {
    let mut schema_ids = BTreeMap::new();
    for ch in scanned.channels.values() {
        let schema_id = match &ch.schema {
            Some(s) => *schema_ids.entry(s.id).or_insert(writer.add_schema_with_id(
                s.id,
                &s.name,
                &s.encoding,
                &s.data,
            )?),
            None => 0,
        };
        writer.add_channel_with_id(
            ch.id,
            schema_id,
            &ch.topic,
            &ch.message_encoding,
            &ch.metadata,
        )?;
    }
    for m in &scanned.metadata {
        writer.write_metadata(m)?;
    }
    let mut failed = None;
    scan_recording(bytes, |m| {
        if failed.is_none() {
            let header = mcap::records::MessageHeader {
                channel_id: m.channel.id,
                sequence: m.sequence,
                log_time: m.log_time,
                publish_time: m.publish_time,
            };
            if let Err(e) = writer.write_to_known_channel(&header, &m.data) {
                failed = Some(e);
            }
        }
    })?;
    if let Some(e) = failed {
        return Err(e.into());
    }
    let mut info = BTreeMap::new();
    info.insert("source".to_string(), from.display().to_string());
    info.insert("source_bytes".to_string(), scanned.total_bytes.to_string());
    info.insert(
        "readable_bytes".to_string(),
        scanned.readable_bytes.to_string(),
    );
    info.insert("chunks".to_string(), scanned.chunks.len().to_string());
    info.insert("messages".to_string(), scanned.messages.to_string());
    info.insert("tail".to_string(), scanned.tail.to_string());
    writer.write_metadata(&Metadata {
        name: RECOVERY_METADATA.to_string(),
        metadata: info,
    })?;
    Ok(())
}

fn unfinished(plan: &super::OutputPlan, e: RecordError) -> RecordError {
    RecordError::Unfinished {
        target: plan.target().to_path_buf(),
        partial: plan.partial().to_path_buf(),
        error: Box::new(e),
    }
}

/// Opcode and declared body length at the start of `rest`, if the prefix is all there.
/// The opcode and the end offset of the record at `pos`, or how the file is cut short there.
fn next_record(bytes: &[u8], pos: usize) -> Result<(u8, usize), RecordingTail> {
    let rest = &bytes[pos..];
    let Some((opcode, declared)) = prefix(rest) else {
        return Err(RecordingTail::Truncated {
            offset: pos as u64,
            opcode: None,
            declared: None,
            available: 0,
        });
    };
    let available = (rest.len() - RECORD_PREFIX) as u64;
    if declared > available {
        return Err(RecordingTail::Truncated {
            offset: pos as u64,
            opcode: Some(opcode),
            declared: Some(declared),
            available,
        });
    }
    // declared <= available < usize::MAX, so this fits.
    Ok((opcode, pos + RECORD_PREFIX + declared as usize))
}

fn prefix(rest: &[u8]) -> Option<(u8, u64)> {
    let p = rest.get(..RECORD_PREFIX)?;
    let mut len = [0u8; 8];
    len.copy_from_slice(&p[1..]);
    Some((p[0], u64::from_le_bytes(len)))
}

fn add_channel(
    acc: &mut ChannelAccumulator<'static>,
    rec: &mut Recovery,
    c: mcap::records::Channel,
) -> Result<(), String> {
    let id = c.id;
    acc.add_channel(c).map_err(|e| e.to_string())?;
    if let Some(ch) = acc.get(id) {
        rec.channels.insert(id, ch);
    }
    Ok(())
}

fn message(
    acc: &ChannelAccumulator<'static>,
    header: mcap::records::MessageHeader,
    data: Cow<'_, [u8]>,
) -> Result<mcap::Message<'static>, String> {
    let channel = acc
        .get(header.channel_id)
        .ok_or_else(|| format!("message on unknown channel {}", header.channel_id))?;
    Ok(mcap::Message {
        channel,
        sequence: header.sequence,
        log_time: header.log_time,
        publish_time: header.publish_time,
        data: Cow::Owned(data.into_owned()),
    })
}

/// Decompresses one chunk (checking its CRC) into `out`; schemas and channels inside it go
/// to `acc`. On an error `out` holds a part of the chunk and must be discarded.
fn read_chunk(
    acc: &mut ChannelAccumulator<'static>,
    rec: &mut Recovery,
    header: mcap::records::ChunkHeader,
    data: &[u8],
    out: &mut Vec<mcap::Message<'static>>,
) -> Result<(), String> {
    let reader = ChunkReader::new(header, data).map_err(|e| e.to_string())?;
    for record in reader {
        match record.map_err(|e| e.to_string())? {
            Record::Schema { header, data } => acc
                .add_schema(header, Cow::Owned(data.into_owned()))
                .map_err(|e| e.to_string())?,
            Record::Channel(c) => add_channel(acc, rec, c)?,
            Record::Message { header, data } => out.push(message(acc, header, data)?),
            _ => {}
        }
    }
    Ok(())
}

fn count(rec: &mut Recovery, m: &mcap::Message<'static>) {
    rec.messages += 1;
    *rec.per_topic.entry(m.channel.topic.clone()).or_insert(0) += 1;
    let t = SimTime::from_nanos(m.log_time);
    rec.end_time = Some(rec.end_time.map_or(t, |e| e.max(t)));
}
