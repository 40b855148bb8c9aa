//! Reading a log back: its frames in order, its summary, and what a damaged one still holds.

use super::error::LogError;
use super::schemas::*;
use serde_json::Value;
use std::collections::BTreeMap;
use std::io::{BufWriter, Seek, Write};
use std::sync::Arc;

/// One message of a log as it was on the wire: its topic, type and wire frame.
pub struct Recorded {
    pub topic: String,
    pub log_time_ns: u64,
    /// The message's own stamp (the MCAP publish time).
    pub publish_time_ns: u64,
    /// `WireMessage::NAME` of the frame.
    pub type_name: &'static str,
    /// The frame in the `messages::codec` format, payload included.
    pub wire: Vec<u8>,
}

/// Whether the log has a summary (was finished). mcap 0.9's `Summary::read` slices the
/// file at the footer's summary offset unchecked, so the offset is checked first.
pub(super) fn has_summary(bytes: &[u8]) -> bool {
    // Footer: opcode, length 20, summary start, summary offset start, CRC; then the magic.
    let Some(footer) = bytes.len().checked_sub(MCAP_MAGIC.len() + 29).map(|at| &bytes[at..]) else { return false };
    let word = |r: std::ops::Range<usize>| footer.get(r).and_then(|b| <[u8; 8]>::try_from(b).ok()).map(u64::from_le_bytes).unwrap_or(u64::MAX);
    // The summary runs from its start to the summary offsets (or the footer): both are
    // sliced unchecked by the reader.
    let (start, offsets, footer_at) = (word(9..17), word(17..25), (bytes.len() - MCAP_MAGIC.len() - 29) as u64);
    if footer[0] != 0x02 || start == 0 || start > footer_at || offsets == 0 || offsets < start || offsets > footer_at {
        return false;
    }
    guarded("the summary", || Ok(mcap::read::Summary::read(bytes).ok().flatten().is_some())).unwrap_or(false)
}

/// Runs a third-party parser on outside input: a panic in it becomes an error (what it
/// does on malformed files is not ours to vouch for).
pub(super) fn guarded<T>(what: &str, f: impl FnOnce() -> Result<T, LogError>) -> Result<T, LogError> {
    std::panic::catch_unwind(std::panic::AssertUnwindSafe(f)).unwrap_or_else(|p| {
        let msg = p.downcast_ref::<String>().cloned().or_else(|| p.downcast_ref::<&str>().map(|s| s.to_string())).unwrap_or_default();
        Err(LogError::File { path: String::new(), msg: format!("the mcap reader failed on {what}: {msg}") })
    })
}

/// The largest chunk a log may declare (uncompressed); the logger writes 1 MiB chunks.
pub(super) const MAX_CHUNK_BYTES: u64 = 256 << 20;

/// Refuses what would make the mcap reader allocate without bound: it sizes a buffer from
/// each record length inside a compressed chunk, so a forged length aborts the process.
/// Every such length must fit in its chunk's declared size, itself at most
/// `MAX_CHUNK_BYTES`. Top-level records are walked as far as they parse.
pub(super) fn check_chunks(bytes: &[u8]) -> Result<(), String> {
    let Ok(reader) = mcap::read::LinearReader::new_with_options(bytes, mcap::read::Options::IgnoreEndMagic.into()) else { return Ok(()) };
    for (i, r) in reader.enumerate() {
        match r {
            Ok(mcap::records::Record::Chunk { header, data }) => check_chunk(&header, &data).map_err(|e| format!("chunk {i}: {e}"))?,
            Ok(_) => {}
            Err(_) => break,
        }
    }
    Ok(())
}

pub(super) fn check_chunk(h: &mcap::records::ChunkHeader, data: &[u8]) -> Result<(), String> {
    if h.compression.is_empty() {
        return Ok(());
    }
    if h.uncompressed_size > MAX_CHUNK_BYTES {
        return Err(format!("declares {} bytes uncompressed, more than the {MAX_CHUNK_BYTES} a log may hold in a chunk", h.uncompressed_size));
    }
    // The reader decompresses the whole stream whatever the chunk declares, so this does too.
    let mut out = Vec::new();
    if h.compression == "lz4" {
        use std::io::Read;
        // A damaged stream yields what it can; its records are checked as far as they go.
        let _ = lz4_flex::frame::FrameDecoder::new(data).take(MAX_CHUNK_BYTES + 1).read_to_end(&mut out);
    }
    if out.len() as u64 > MAX_CHUNK_BYTES {
        return Err(format!("decompresses to more than {MAX_CHUNK_BYTES} bytes"));
    }
    let mut at = 0usize;
    while out.len().saturating_sub(at) >= 9 {
        let len = u64::from_le_bytes(out[at + 1..at + 9].try_into().map_err(|_| "record header")?);
        // What the reader will size a buffer for: what is there, or (a stream cut short)
        // what the chunk says it holds.
        let room = ((out.len() - at - 9) as u64).max(h.uncompressed_size);
        if len > room {
            return Err(format!("a record of {len} bytes in a chunk of {} ({} decompressed): a forged length", h.uncompressed_size, out.len()));
        }
        // The reader takes a message's 22-byte header off its length unchecked.
        if out[at] == 0x05 && len < 22 {
            return Err(format!("a message record of {len} bytes, shorter than a message header"));
        }
        at = at.saturating_add(9).saturating_add(len as usize);
    }
    Ok(())
}

/// Calls `f` with every recorded message of the log at `path` that carries its wire frame,
/// in file order, until `f` returns false; returns how many bodies had none (derived
/// messages, logs written before the wire frame was kept). A malformed body is an error
/// naming the file, the topic and the message's log time; a file cut short by a crash
/// reads to its last complete chunk.
pub fn for_each_recorded(path: &std::path::Path, f: impl FnMut(Recorded) -> Result<bool, LogError>) -> Result<u64, LogError> {
    guarded(&path.display().to_string(), || for_each_recorded_unguarded(path, f))
}

pub(super) fn for_each_recorded_unguarded(path: &std::path::Path, mut f: impl FnMut(Recorded) -> Result<bool, LogError>) -> Result<u64, LogError> {
    let name = path.display().to_string();
    let bytes = std::fs::read(path).map_err(|e| LogError::File { path: name.clone(), msg: e.to_string() })?;
    check_chunks(&bytes).map_err(|msg| LogError::File { path: name.clone(), msg })?;
    let finished = has_summary(&bytes);
    let mut without = 0;
    for m in mcap::MessageStream::new_with_options(&bytes, mcap::read::Options::IgnoreEndMagic.into())
        .map_err(|e| LogError::File { path: name.clone(), msg: e.to_string() })?
    {
        let m = match m {
            Ok(m) => m,
            Err(_) if !finished => break,
            Err(e) => return Err(LogError::File { path: name, msg: e.to_string() }),
        };
        let bad = |msg: String| LogError::File { path: name.clone(), msg: format!("topic {} at log time {} ns: {msg}", m.channel.topic, m.log_time) };
        if m.channel.message_encoding != "json" {
            without += 1;
            continue;
        }
        let v: Value = serde_json::from_slice(&m.data).map_err(|e| bad(format!("body is not JSON: {e}")))?;
        let Some(wire) = v.get("vnt_wire") else {
            without += 1;
            continue;
        };
        let mut frame = base64_decode(wire.as_str().ok_or_else(|| bad("vnt_wire is not a string".into()))?).map_err(|e| bad(format!("vnt_wire: {e}")))?;
        if let Some(data) = v.get("data") {
            frame.extend(base64_decode(data.as_str().ok_or_else(|| bad("data is not a string".into()))?).map_err(|e| bad(format!("data: {e}")))?);
        }
        let type_name = messages::codec::type_name_of(&frame).ok_or_else(|| bad("vnt_wire is not a VNT wire frame".into()))?;
        if !f(Recorded { topic: m.channel.topic.clone(), log_time_ns: m.log_time, publish_time_ns: m.publish_time, type_name, wire: frame })? {
            break;
        }
    }
    Ok(without)
}

/// Per-topic message counts and time range of a log.
#[derive(Debug, serde::Serialize)]
pub struct LogInfo {
    pub messages: u64,
    pub start_ns: u64,
    pub end_ns: u64,
    /// (topic, schema, count)
    pub channels: Vec<(String, String, u64)>,
    /// Whether the file has its summary (cleanly finished).
    pub finished: bool,
}

/// What `recover` salvaged from a damaged log.
#[derive(Debug, Clone, serde::Serialize)]
pub struct Salvage {
    /// Chunks that decoded with a good checksum, and their messages.
    pub chunks: u64,
    pub messages: u64,
    pub metadata: u64,
    /// Byte ranges that held no intact record (damaged or cut chunks), as `[start, end)`.
    pub damaged: Vec<(u64, u64)>,
}

pub(super) const MCAP_MAGIC: &[u8] = b"\x89MCAP0\r\n";
pub(super) const OP_CHUNK: u8 = 0x06;
pub(super) const OP_METADATA: u8 = 0x0C;

/// Salvages every intact chunk of a damaged or cut MCAP file `input` into a new, finished
/// file `output`: records are walked in order, and past a damaged one the reader
/// resynchronises on the next chunk whose checksum holds. Messages keep their channel,
/// sequence and times; metadata records are kept. `output` must not exist.
pub fn recover(input: &std::path::Path, output: &std::path::Path) -> Result<Salvage, LogError> {
    guarded(&input.display().to_string(), || recover_unguarded(input, output))
}

pub(super) fn recover_unguarded(input: &std::path::Path, output: &std::path::Path) -> Result<Salvage, LogError> {
    let file_err = |p: &std::path::Path, msg: String| LogError::File { path: p.display().to_string(), msg };
    let bytes = std::fs::read(input).map_err(|e| file_err(input, e.to_string()))?;
    if output.exists() {
        return Err(file_err(output, "exists: recover never writes over a file".into()));
    }
    let out = std::fs::File::create_new(output).map_err(|e| file_err(output, e.to_string()))?;
    let mut w = mcap::WriteOptions::new().profile("").compression(Some(mcap::Compression::Lz4)).create(BufWriter::new(out))?;
    let mut salvage = Salvage { chunks: 0, messages: 0, metadata: 0, damaged: vec![] };
    // Per input channel: the output channel, once its chunk showed it.
    let mut schemas: BTreeMap<u16, Arc<mcap::Schema<'static>>> = BTreeMap::new();
    let mut channels: BTreeMap<u16, u16> = BTreeMap::new();
    let mut pos = if bytes.starts_with(MCAP_MAGIC) { MCAP_MAGIC.len() } else { 0 };
    let mut bad_from: Option<usize> = None;
    let record_at = |at: usize| -> Option<(u8, usize)> {
        let op = *bytes.get(at)?;
        let len = u64::from_le_bytes(bytes.get(at + 1..at + 9)?.try_into().ok()?);
        let end = (at as u64).checked_add(9)?.checked_add(len)?;
        (end <= bytes.len() as u64).then_some((op, end as usize))
    };
    while pos < bytes.len() {
        let good = match record_at(pos) {
            Some((OP_CHUNK, end)) => salvage_chunk(&bytes[pos..end], &mut w, &mut schemas, &mut channels).ok().map(|n| (end, Some(n))),
            Some((OP_METADATA, end)) => match mcap::read::LinearReader::sans_magic(&bytes[pos..end]).next() {
                Some(Ok(mcap::records::Record::Metadata(m))) => {
                    w.write_metadata(&mcap::records::Metadata { name: m.name, metadata: m.metadata }).ok().map(|()| {
                        salvage.metadata += 1;
                        (end, None)
                    })
                }
                _ => None,
            },
            // Other records (indexes, statistics, the footer) are rebuilt by the writer;
            // they are stepped over only where the walk is in step, never resynchronised on.
            Some((op, end)) if bad_from.is_none() && (0x01..=0x0F).contains(&op) => Some((end, None)),
            _ => None,
        };
        match good {
            Some((end, n)) => {
                if let Some(b) = bad_from.take() {
                    salvage.damaged.push((b as u64, pos as u64));
                }
                if let Some(n) = n {
                    salvage.chunks += 1;
                    salvage.messages += n;
                }
                pos = end;
            }
            None => {
                bad_from.get_or_insert(pos);
                pos += 1;
            }
        }
    }
    // A trailing magic is not damage.
    if let Some(b) = bad_from {
        if !(bytes.len() - b == MCAP_MAGIC.len() && bytes[b..] == *MCAP_MAGIC) {
            salvage.damaged.push((b as u64, bytes.len() as u64));
        }
    }
    w.finish()?;
    Ok(salvage)
}

/// Copies one chunk record's messages; fails, writing nothing, unless the whole chunk
/// decodes (checksum included).
pub(super) fn salvage_chunk<W: Write + Seek>(
    record: &[u8],
    w: &mut mcap::Writer<'static, W>,
    schemas: &mut BTreeMap<u16, Arc<mcap::Schema<'static>>>,
    channels: &mut BTreeMap<u16, u16>,
) -> Result<u64, LogError> {
    use mcap::records::Record;
    let Some(Ok(Record::Chunk { header, data })) = mcap::read::LinearReader::sans_magic(record).next() else {
        return Err(LogError::File { path: String::new(), msg: "not a chunk".into() });
    };
    check_chunk(&header, &data).map_err(|msg| LogError::File { path: String::new(), msg })?;
    let records: Vec<Record> = mcap::read::ChunkReader::new(header, &data)?.collect::<Result<_, _>>()?;
    let mut n = 0;
    for r in records {
        match r {
            Record::Schema { header, data } => {
                schemas.insert(
                    header.id,
                    Arc::new(mcap::Schema { name: header.name, encoding: header.encoding, data: std::borrow::Cow::Owned(data.into_owned()) }),
                );
            }
            Record::Channel(c) => {
                let schema = schemas.get(&c.schema_id).cloned();
                let id = w.add_channel(&mcap::Channel { topic: c.topic, schema, message_encoding: c.message_encoding, metadata: c.metadata })?;
                channels.insert(c.id, id);
            }
            Record::Message { header, data } => {
                // A message whose channel was declared in a lost chunk cannot be named.
                let Some(&channel_id) = channels.get(&header.channel_id) else { continue };
                w.write_to_known_channel(&mcap::records::MessageHeader { channel_id, ..header }, &data)?;
                n += 1;
            }
            _ => {}
        }
    }
    Ok(n)
}

pub fn info(path: &std::path::Path) -> Result<LogInfo, LogError> {
    guarded(&path.display().to_string(), || info_unguarded(path))
}

pub(super) fn info_unguarded(path: &std::path::Path) -> Result<LogInfo, LogError> {
    let bytes = std::fs::read(path).map_err(|e| LogError::File { path: path.display().to_string(), msg: e.to_string() })?;
    check_chunks(&bytes).map_err(|msg| LogError::File { path: path.display().to_string(), msg })?;
    let finished = has_summary(&bytes);
    let mut counts: BTreeMap<(String, String), u64> = BTreeMap::new();
    let (mut start, mut end, mut n) = (u64::MAX, 0, 0);
    // Reading message by message also works on a file cut short by a crash.
    for m in mcap::MessageStream::new_with_options(&bytes, mcap::read::Options::IgnoreEndMagic.into())
        .map_err(|e| LogError::File { path: path.display().to_string(), msg: e.to_string() })?
    {
        let m = match m {
            Ok(m) => m,
            Err(_) if !finished => break,
            Err(e) => return Err(LogError::File { path: path.display().to_string(), msg: e.to_string() }),
        };
        let schema = m.channel.schema.as_ref().map(|s| s.name.clone()).unwrap_or_default();
        *counts.entry((m.channel.topic.clone(), schema)).or_default() += 1;
        start = start.min(m.log_time);
        end = end.max(m.log_time);
        n += 1;
    }
    Ok(LogInfo {
        messages: n,
        start_ns: if n == 0 { 0 } else { start },
        end_ns: end,
        channels: counts.into_iter().map(|((t, s), c)| (t, s, c)).collect(),
        finished,
    })
}
