//! Reading a log back: its frames in order, its summary, and what a damaged one still holds.

use super::error::LogError;
use super::schemas::*;
use mcap::records::Record;
use mcap::sans_io::linear_reader::{LinearReadEvent, LinearReader, LinearReaderOptions};
use serde_json::Value;
use std::collections::BTreeMap;
use std::io::{BufWriter, Seek, Write};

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

/// Whether the log has a summary (was finished). The footer's offsets are outside input:
/// they are checked here before the summary reader seeks by them.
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

/// The longest record (and decompressed chunk) a log may hold; the logger writes 1 MiB
/// chunks. The reader refuses a longer declared length instead of sizing a buffer for it.
pub(super) const MAX_CHUNK_BYTES: usize = 256 << 20;

/// How every log is read: chunks opened, each chunk's checksum checked before any of its
/// records is yielded (a chunk cut by a crash yields nothing), and no record longer than
/// `MAX_CHUNK_BYTES`.
fn read_options() -> LinearReaderOptions {
    LinearReaderOptions::default().with_prevalidate_chunk_crcs(true).with_record_length_limit(MAX_CHUNK_BYTES)
}

/// Calls `f` with every record of `bytes` in file order, until `f` returns false or the
/// reader meets an error (returned).
pub(super) fn for_each_record(bytes: &[u8], options: LinearReaderOptions, mut f: impl FnMut(Record<'_>) -> Result<bool, LogError>) -> Result<(), LogError> {
    let mut reader = LinearReader::new_with_options(options);
    let mut at = 0;
    while let Some(event) = reader.next_event() {
        match event? {
            LinearReadEvent::ReadRequest(want) => {
                let n = want.min(bytes.len() - at);
                reader.insert(n)[..n].copy_from_slice(&bytes[at..at + n]);
                reader.notify_read(n);
                at += n;
            }
            LinearReadEvent::Record { opcode, data } => {
                if !f(mcap::parse_record(opcode, data)?)? {
                    return Ok(());
                }
            }
        }
    }
    Ok(())
}

/// A channel as its declaration record gave it: topic, message encoding, schema name.
struct Declared {
    topic: String,
    encoding: String,
    schema: String,
}

/// Calls `f` with every message of the log in `bytes` and its channel, in file order, until
/// `f` returns false. A log without its summary (`finished` false: cut short by a crash)
/// reads to its last intact chunk; in a finished one, damage is an error.
fn for_each_message(
    bytes: &[u8],
    name: &str,
    finished: bool,
    mut f: impl FnMut(&Declared, &mcap::records::MessageHeader, &[u8]) -> Result<bool, LogError>,
) -> Result<(), LogError> {
    let mut schemas: BTreeMap<u16, String> = BTreeMap::new();
    let mut channels: BTreeMap<u16, Declared> = BTreeMap::new();
    let walked = for_each_record(bytes, read_options(), |r| match r {
        Record::Schema { header, .. } => {
            schemas.insert(header.id, header.name);
            Ok(true)
        }
        Record::Channel(c) => {
            let schema = schemas.get(&c.schema_id).cloned().unwrap_or_default();
            channels.insert(c.id, Declared { topic: c.topic, encoding: c.message_encoding, schema });
            Ok(true)
        }
        Record::Message { header, data } => match channels.get(&header.channel_id) {
            Some(ch) => f(ch, &header, &data),
            // Past a lost chunk of a cut log, what follows cannot be named: the log ends there.
            None if !finished => Ok(false),
            None => Err(LogError::File { path: name.into(), msg: format!("a message on channel {}, which no record declares", header.channel_id) }),
        },
        _ => Ok(true),
    });
    match walked {
        Err(LogError::Mcap(_)) if !finished => Ok(()),
        Err(LogError::Mcap(e)) => Err(LogError::File { path: name.into(), msg: e.to_string() }),
        other => other,
    }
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
    let mut without = 0;
    for_each_message(&bytes, &name, has_summary(&bytes), |ch, header, data| {
        let bad = |msg: String| LogError::File { path: name.clone(), msg: format!("topic {} at log time {} ns: {msg}", ch.topic, header.log_time) };
        if ch.encoding != "json" {
            without += 1;
            return Ok(true);
        }
        let v: Value = serde_json::from_slice(data).map_err(|e| bad(format!("body is not JSON: {e}")))?;
        let Some(wire) = v.get("vnt_wire") else {
            without += 1;
            return Ok(true);
        };
        let mut frame = base64_decode(wire.as_str().ok_or_else(|| bad("vnt_wire is not a string".into()))?).map_err(|e| bad(format!("vnt_wire: {e}")))?;
        if let Some(data) = v.get("data") {
            frame.extend(base64_decode(data.as_str().ok_or_else(|| bad("data is not a string".into()))?).map_err(|e| bad(format!("data: {e}")))?);
        }
        let type_name = messages::codec::type_name_of(&frame).ok_or_else(|| bad("vnt_wire is not a VNT wire frame".into()))?;
        f(Recorded { topic: ch.topic.clone(), log_time_ns: header.log_time, publish_time_ns: header.publish_time, type_name, wire: frame })
    })?;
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
    // Per input schema and channel: the output's, once a chunk showed it.
    let mut schemas: BTreeMap<u16, u16> = BTreeMap::new();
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
            Some((OP_METADATA, end)) => match mcap::parse_record(OP_METADATA, &bytes[pos + 9..end]) {
                Ok(Record::Metadata(m)) => w.write_metadata(&m).ok().map(|()| {
                    salvage.metadata += 1;
                    (end, None)
                }),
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
    w: &mut mcap::Writer<W>,
    schemas: &mut BTreeMap<u16, u16>,
    channels: &mut BTreeMap<u16, u16>,
) -> Result<u64, LogError> {
    // The chunk's records are read whole first, so a chunk that fails late adds nothing.
    let mut records: Vec<Record<'static>> = vec![];
    let options = read_options().with_skip_start_magic(true).with_skip_end_magic(true);
    for_each_record(record, options, |r| {
        records.push(r.into_owned());
        Ok(true)
    })?;
    let mut n = 0;
    for r in records {
        match r {
            Record::Schema { header, data } => {
                schemas.insert(header.id, w.add_schema(&header.name, &header.encoding, &data)?);
            }
            Record::Channel(c) => {
                // A schema declared in a lost chunk is left out (id 0: no schema).
                let schema = schemas.get(&c.schema_id).copied().unwrap_or(0);
                channels.insert(c.id, w.add_channel(schema, &c.topic, &c.message_encoding, &c.metadata)?);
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
    let name = path.display().to_string();
    let bytes = std::fs::read(path).map_err(|e| LogError::File { path: name.clone(), msg: e.to_string() })?;
    let finished = has_summary(&bytes);
    let mut counts: BTreeMap<(String, String), u64> = BTreeMap::new();
    let (mut start, mut end, mut n) = (u64::MAX, 0, 0);
    // Reading message by message also works on a file cut short by a crash.
    for_each_message(&bytes, &name, finished, |ch, header, _| {
        *counts.entry((ch.topic.clone(), ch.schema.clone())).or_default() += 1;
        start = start.min(header.log_time);
        end = end.max(header.log_time);
        n += 1;
        Ok(true)
    })?;
    Ok(LogInfo {
        messages: n,
        start_ns: if n == 0 { 0 } else { start },
        end_ns: end,
        channels: counts.into_iter().map(|((t, s), c)| (t, s, c)).collect(),
        finished,
    })
}
